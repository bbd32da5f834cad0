seed: 0
device: cpu
threads: 1
name: rest
run_dir: null
body:
  name: myofullbody
  senses: {}
task:
  name: bike
  time_limit: null
  options:
    mode: road
    bicycle: {}
    pedalling: {}
env:
  num_envs: 1
  parallel: true
  backend: composer
  num_worlds: 1
collector:
  total_frames: 28750
  init_random_frames: 0
  frames_per_batch: 50
  max_frames_per_traj: -1
  max_seconds: 2400.0
  backend: local
  workers: 2
  launcher: mp
  dist_backend: gloo
  tcp_port: null
optim:
  utd_ratio: 0.5
  batch_size: 128
  lr: 0.0003
  gamma: 0.99
  target_update_polyak: 0.995
  weight_decay: 0.0
  max_grad_norm: null
  actor_delay_frames: 10000
replay_buffer:
  size: 1000000
  prefetch: 0
  device: null
model:
  actor:
    name: hierarchical
    hidden_sizes: []
    trunk_size: 128
    trunk_layers: 2
    activation: relu
    init_alpha: 0.01
    target_entropy_group: null
    target_entropy_unit: null
    refinement_max: 0.5
    init_excitation: -0.3
    init_scale: 0.1
    group_activation: clip
  critic:
    name: twin_q_shared
    hidden_sizes:
    - 128
    - 128
    activation: relu
  encoder:
    name: mlp
    layout: per_sense_fused
    hidden_sizes: []
    out_features: 64
    params: {}
    input_transform: standardize
    calibration_frames: 1000
grouping:
  name: anatomical
  params:
    k: null
  file: null
curriculum:
  task: bike
  stages:
  - name: seated_balance
    reward_weights:
      tracking: 1.0
      upper_body: 0.5
      hands: 0.5
      cadence: 0.2
      effort: 0.05
    constraints:
      cadence: 0.0
    switches:
      saddle_weld: true
      hand_weld: true
      foot_weld: true
      random_phase: true
      static_activation: true
      postural_tone: true
    refinement:
      start: 0.0
      max: 0.0
    advance:
      frames: 200000
      metric: success
      threshold: 0.8
      window: 20
  - name: slow_pedalling
    reward_weights:
      tracking: 1.0
      upper_body: 0.5
      hands: 0.5
      cadence: 0.5
      effort: 0.05
    constraints:
      cadence: 40.0
    switches:
      saddle_weld: true
      hand_weld: true
      foot_weld: true
      random_phase: true
      static_activation: true
      postural_tone: true
    refinement:
      start: 0.0
      max: 0.3
      ramp_start: 0
      ramp_frames: 100000
    advance:
      frames: 500000
      metric: success
      threshold: 0.8
      window: 20
  - name: full_cadence
    reward_weights:
      tracking: 1.0
      upper_body: 0.5
      hands: 0.5
      cadence: 0.5
      effort: 0.05
    constraints:
      cadence: 75.0
    switches:
      saddle_weld: true
      hand_weld: false
      foot_weld: false
      random_phase: true
    refinement:
      start: 0.3
      max: 0.5
      ramp_start: 0
      ramp_frames: 100000
    advance:
      frames: 1000000
      metric: success
      threshold: 0.8
      window: 20
logger:
  backend: csv
  log_interval: 1000
  progress_bar: false
  project: sms
  offline: false
checkpoint:
  interval: 10000
  save_buffer: true
  load_buffer: true
  keep: 2
stage: 1
