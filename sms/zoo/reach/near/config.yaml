seed: 0
device: cpu
threads: 1
name: zoo
run_dir: null
body:
  name: myoarm_r
  senses: {}
task:
  name: reach
  time_limit: null
  options: {}
env:
  num_envs: 1
  parallel: true
  backend: composer
  num_worlds: 1
collector:
  total_frames: null
  init_random_frames: 500
  frames_per_batch: 50
  max_frames_per_traj: -1
  max_seconds: 1200.0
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
  actor_delay_frames: 0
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
    init_excitation: null
    init_scale: 0.3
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
  task: reach
  stages:
  - name: near
    reward_weights:
      distance: 10.0
      effort: 0.1
      bonus: 1.0
    constraints:
      target_radius: 0.06
      target_min: 0.0
      tolerance: 0.03
    refinement:
      start: 0.0
      max: 0.0
    advance:
      frames: 100000
      metric: success
      threshold: 0.8
      window: 50
  - name: far
    reward_weights:
      distance: 10.0
      effort: 0.1
      bonus: 1.0
    constraints:
      target_radius: 0.15
      target_min: 0.04
      tolerance: 0.03
    refinement:
      start: 0.0
      max: 0.5
      ramp_start: 0
      ramp_frames: 20000
    advance:
      frames: 200000
      metric: success
      threshold: 0.8
      window: 50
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
