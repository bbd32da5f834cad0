# Stages of the reach task, in order. A stage overrides reward weights and constraints,
# schedules the refinement amplitude A, and advances after `frames` or once `metric` passes.
task: reach
stages:
  - name: near                                   # targets near the start pose
    reward_weights: {distance: 10.0, effort: 0.1, bonus: 1.0}
    constraints: {target_radius: 0.06, target_min: 0.0, tolerance: 0.03}
    refinement: {start: 0.0, max: 0.0}           # group actions only
    advance: {frames: 100000, metric: success, threshold: 0.8, window: 50}
  - name: far                                    # targets farther away, unit refinement switched on
    reward_weights: {distance: 10.0, effort: 0.1, bonus: 1.0}
    constraints: {target_radius: 0.15, target_min: 0.04, tolerance: 0.03}
    refinement: {start: 0.0, max: 0.5, ramp_start: 0, ramp_frames: 20000}
    advance: {frames: 200000, metric: success, threshold: 0.8, window: 50}
