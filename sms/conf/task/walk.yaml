# @package _global_
# walk: the whole body (sms_human) tracks a human walking reference (DeepMimic clip retargeted by IK).
defaults:
  - override /body: sms_human
  - override /curriculum: walk

task:
  name: walk           # task registry name
  time_limit: null     # episode length in s (null: the task's 4.0 s, three strides)
  options: {}          # Walk options, e.g. {reference: path/to/reference.npz} (default: the pybullet walking clip),
                       # {cadence_scale: 1.22}: the reference plays 1.22x faster (0.98 m/s, 1.27 s -> 1.19 m/s, 1.04 s; 0.25-4)

collector:
  total_frames: null         # cap on each stage: it ends at min(this, its advance.frames) (null: the curriculum's budgets)
  init_random_frames: 0      # no random excitations: the first data is the resting policy on stage 1's postural tone
  frames_per_batch: 50       # frames collected between rounds of updates

# Start from rest and let the critics learn before the actor moves (issue 21; RESULTS.md "walk" and its appendix): with the
# default start (median group action 0, pre-tanh std 1, alpha 0.1, 2,000 random frames) the actor left its
# initialisation within a few hundred updates of an untrained critic and co-contracted (effort 0.15-0.37,
# episodes 50-75 steps after 33-55k frames); with these, 125-133 steps at 31-35k frames, effort 0.002-0.05
# (the postural tone alone: 138), and stage 1 reaches its success threshold at 194,450 frames (the policy
# stands the 4 s, 3.4 cm from the stance).  Sizes of the networks are left to the run (CPU runs shrink them).
optim:
  actor_delay_frames: 10000  # the critics learn alone from the first 10,000 frames
model:
  actor:
    init_excitation: -0.3    # the untrained policy rests (a group is excited 0.1 % of the time)...
    init_scale: 0.1          # ...with little exploration
    init_alpha: 0.01
