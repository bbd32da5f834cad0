# @package _global_
# Many worlds at once on one GPU: `+experiment=many_worlds device=cuda` (MuJoCo Warp, env.backend=warp).
# A large-batch SAC regime after FastSAC's defaults (Seo et al. 2025, "FastTD3: Simple, Fast, and Capable
# Reinforcement Learning for Humanoid Control", arXiv:2505.22642; repository younggyoseo/FastTD3,
# fast_sac/hyperparams.py): 1,024-4,096 parallel environments, a batch of 32,768 transitions, 2 gradient
# updates per step of all environments, learning rate 3e-4, gamma 0.99 and a target update rate
# tau = 0.1.  Here a "step" of the collector is one control step of every world (frames_per_batch =
# num_worlds), so 2 updates a step is utd_ratio = 2 / num_worlds; tau = 0.1 is target_update_polyak = 0.9.
# The hierarchical loss is unchanged.  Not yet run on a GPU here (issue 20: bench/device_check.sh).
env:
  backend: warp
  num_worlds: 4096
  reset_bank: 1024               # starts sampled once, copied in on the device (host resets: ~3 ms a world)
collector:
  frames_per_batch: 4096         # one control step of every world between update rounds
  init_random_frames: 40960      # ten steps of every world with random excitations
optim:
  batch_size: 32768
  utd_ratio: 0.00048828125       # 2 updates per 4,096 frames
  lr: 3.0e-4
  gamma: 0.99
  target_update_polyak: 0.9      # tau = 0.1
replay_buffer:
  size: 4194304                  # 1,024 steps of every world
  device: ${device}              # in memory on the learner's device (walk on myolegs: ~4.5 kB a transition, 19 GB
                                 # at this size; refused before any work where it does not fit in 80 % of the free
                                 # memory, naming the size that does)
checkpoint:
  interval: 4194304              # frames between checkpoints
  save_buffer: false             # the networks only: a 19 GB buffer twice on a 64 GB disk does not fit (a resumed
                                 # run refills its buffer; checkpoint.save_buffer=true keeps it)
