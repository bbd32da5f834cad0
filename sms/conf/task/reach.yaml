# @package _global_
# reach: the right arm (myoarm_r, 63 muscles) reaches random targets with the index fingertip.
defaults:
  - override /body: myoarm_r
  - override /curriculum: reach

task:
  name: reach          # task registry name
  time_limit: null     # episode length in s (null: the task's 1.0 s)
  options: {}          # Reach constructor options (e.g. fingertip_site)

collector:
  total_frames: 40000        # per stage, unless the stage's advance.frames is smaller
  init_random_frames: 2000   # random excitations before the policy acts
  frames_per_batch: 50       # one episode's worth of frames between update rounds
