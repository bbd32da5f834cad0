seed: 0
device: cpu
threads: 1
name: progress4
run_dir: null
init_from: zoo:walk/progress3
resume: auto
body:
  name: myolegs
  senses: {}
task:
  name: walk
  time_limit: null
  options: {}
env:
  num_envs: 1
  parallel: true
  backend: composer
  num_worlds: 1
  deterministic: false
  reset_bank: 0
collector:
  total_frames: null
  init_random_frames: 0
  frames_per_batch: 50
  max_frames_per_traj: -1
  max_seconds: 8000.0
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
  task: walk
  stages:
  - name: stand
    reward_weights:
      keypoints: 1.0
      joint_pose: 0.5
      root_velocity: 0.0
      upright: 0.5
      effort: 0.5
      alive: 0.5
    constraints:
      playback: 0.0
      init_phase_max: 0.05
      keypoint_scale: 0.2
      joint_scale: 0.6
      max_keypoint_error: 0.35
      tolerance: 0.1
      noncritical_range: 0.1
    switches:
      quiet_stance: true
      static_activation: true
      postural_tone: true
    refinement:
      start: 0.0
      max: 0.0
    advance:
      frames: 200000
      metric: success
      threshold: 0.8
      window: 50
  - name: walk_relaxed
    reward_weights:
      keypoints: 1.0
      joint_pose: 0.5
      root_velocity: 0.5
      upright: 0.3
      effort: 0.3
      alive: 0.3
      root_position: 0.5
    constraints:
      playback: 1.0
      init_phase_max: 1.0
      keypoint_scale: 0.15
      joint_scale: 0.5
      max_keypoint_error: 0.4
      tolerance: 0.1
      noncritical_range: 0.1
      keypoint_frame: 1
      initiation_time: 1.0
      initiation_phase: 0.2
      max_root_error: 0.5
    switches:
      gait_initiation: true
      static_activation: true
      postural_tone: true
      reference_in_world: true
    refinement:
      start: 0.0
      max: 0.25
      ramp_start: 0
      ramp_frames: 100000
    advance:
      frames: 1000000
      metric: success
      threshold: 0.8
      window: 50
  - name: walk_strict
    reward_weights:
      keypoints: 2.0
      joint_pose: 1.0
      root_velocity: 0.5
      upright: 0.2
      effort: 0.3
      alive: 0.1
    constraints:
      playback: 1.0
      init_phase_max: 1.0
      keypoint_scale: 0.08
      joint_scale: 0.3
      max_keypoint_error: 0.15
      tolerance: 0.05
      noncritical_range: 0.1
    refinement:
      start: 0.25
      max: 0.5
      ramp_start: 0
      ramp_frames: 200000
    advance:
      frames: 2000000
      metric: success
      threshold: 0.9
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
stage: 2
