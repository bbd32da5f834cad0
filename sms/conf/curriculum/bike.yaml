# Stages of the bike task, in order. A stage overrides reward weights, constraints (numbers) and switches (true/false)
# (see sms/envs/tasks/bike.py), schedules the refinement amplitude A, and advances after
# `frames` or once `metric` passes `threshold`.
task: bike
stages:
  - name: seated_balance                         # hold the start pose, feet fixed to the pedals
    # static_activation: the muscles start at the activations that hold the start pose at rest (static
    # optimisation; the welds carry what they can): zero activation slumps past the tracking bound in 0.4 s;
    # postural_tone: those activations are added to the policy's excitation all episode
    reward_weights: {tracking: 1.0, upper_body: 0.5, hands: 0.5, cadence: 0.2, effort: 0.05}
    constraints: {cadence: 0.0}
    switches: {saddle_weld: true, hand_weld: true, foot_weld: true, random_phase: true, static_activation: true,
               postural_tone: true}
    refinement: {start: 0.0, max: 0.0}           # group actions only
    advance: {frames: 200000, metric: success, threshold: 0.8, window: 20}
  - name: slow_pedalling                         # 40 rpm, feet still fixed to the pedals
    reward_weights: {tracking: 1.0, upper_body: 0.5, hands: 0.5, cadence: 0.5, effort: 0.05}
    constraints: {cadence: 40.0}
    switches: {saddle_weld: true, hand_weld: true, foot_weld: true, random_phase: true, static_activation: true,
               postural_tone: true}
    refinement: {start: 0.0, max: 0.3, ramp_start: 0, ramp_frames: 100000}
    advance: {frames: 500000, metric: success, threshold: 0.8, window: 20}
  - name: full_cadence                           # 75 rpm, hands hold the grips and feet press the pedals by contact only
    reward_weights: {tracking: 1.0, upper_body: 0.5, hands: 0.5, cadence: 0.5, effort: 0.05}
    constraints: {cadence: 75.0}
    switches: {saddle_weld: true, hand_weld: false, foot_weld: false, random_phase: true}
    refinement: {start: 0.3, max: 0.5, ramp_start: 0, ramp_frames: 100000}
    advance: {frames: 1000000, metric: success, threshold: 0.8, window: 20}
