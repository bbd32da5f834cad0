# Stages of the walk task, in order: stricter pose tracking and more coordination at each stage.
# A stage overrides reward weights and constraints (see sms/envs/tasks/walk.py), schedules the
# refinement amplitude A, and advances after `frames` or once `metric` passes `threshold`.
# Non-critical joints (fingers, wrists, forearm rotation, eyes, jaw) keep a limited range in every stage.
task: walk
stages:
  - name: stand                                  # stand quietly and balance, from a pose the muscles hold at rest
    reward_weights: {keypoints: 1.0, joint_pose: 0.5, root_velocity: 0.0, upright: 0.5, effort: 0.5, alive: 0.5}
    constraints: {playback: 0.0, init_phase_max: 0.05, keypoint_scale: 0.20, joint_scale: 0.6,
                  max_keypoint_error: 0.35, tolerance: 0.10, noncritical_range: 0.1}
    # the reference is the body's quiet standing pose, not a clip frame (a late double support, rear foot on
    # its toes, which no activation holds still); the muscles start at its static-optimisation activations
    # and keep them as a postural tone under the policy's excitation (exciting nothing holds the stance)
    switches: {quiet_stance: true, static_activation: true, postural_tone: true}
    refinement: {start: 0.0, max: 0.0}           # group actions only
    advance: {frames: 200000, metric: success, threshold: 0.8, window: 50}
  - name: walk_relaxed                           # the reference plays; tracking tolerances are loose
    reward_weights: {keypoints: 1.0, joint_pose: 0.5, root_velocity: 0.5, upright: 0.3, effort: 0.3, alive: 0.3}
    # keypoints relative to the pelvis (the body's, the reference's): a body that lags the walking reference is
    # judged on its pose, root_velocity rewards its progress (in the world frame it is 0.30 m behind in 0.3-0.5 s)
    constraints: {playback: 1.0, init_phase_max: 1.0, keypoint_scale: 0.15, joint_scale: 0.5,
                  max_keypoint_error: 0.30, tolerance: 0.10, noncritical_range: 0.1, keypoint_frame: 1,
                  initiation_time: 1.0, initiation_phase: 0.2}
    # start where stage 1 ended, in the quiet stance, still, with its tone, and walk into the clip over 1 s (a gait
    # initiation, from the left foot's mid-swing): from the clip's moving start at a random phase, every episode of
    # the stand policy's continuation ended by tracking within 1.1 s (117,450 frames; RESULTS.md appendix "walk")
    switches: {gait_initiation: true, static_activation: true, postural_tone: true}
    refinement: {start: 0.0, max: 0.25, ramp_start: 0, ramp_frames: 100000}
    advance: {frames: 1000000, metric: success, threshold: 0.8, window: 50}
  - name: walk_strict                            # strict keypoint and joint tracking: multi-joint coordination
    reward_weights: {keypoints: 2.0, joint_pose: 1.0, root_velocity: 0.5, upright: 0.2, effort: 0.3, alive: 0.1}
    constraints: {playback: 1.0, init_phase_max: 1.0, keypoint_scale: 0.08, joint_scale: 0.3,
                  max_keypoint_error: 0.15, tolerance: 0.05, noncritical_range: 0.1}
    refinement: {start: 0.25, max: 0.5, ramp_start: 0, ramp_frames: 200000}
    advance: {frames: 2000000, metric: success, threshold: 0.9, window: 50}
