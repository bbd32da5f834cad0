# @package _global_
# bike: the whole body (myofullbody, 416 muscles) pedals an upright bicycle along a synthetic pedalling reference.
defaults:
  - override /body: myofullbody
  - override /curriculum: bike

task:
  name: bike           # task registry name
  time_limit: null     # episode length in s (null: the task's 4.0 s)
  options:
    mode: road         # road: the bicycle rolls forward; trainer: it stays put and the rear wheel spins
    bicycle: {}        # BicycleGeometry overrides (e.g. {sprocket_teeth: 18, wheel_radius: 0.33})
    pedalling: {}      # PedallingConfig overrides (e.g. {knee_extension: 38, pelvis_pitch: 30}); the stage's cadence constraint sets the clock
    # The bike fit (crank from the legs, Too & Williams 2018; saddle from the most extended knee, 40 deg) is
    # overridden by +task.options.crank_length=0.17 (m, 0.1-0.2) and +task.options.saddle_height=0.68 (m, 0.5-1.0).

collector:
  total_frames: null         # cap on each stage: it ends at min(this, its advance.frames) (null: the curriculum's budgets)
  init_random_frames: 0      # no random excitations: the first data is the resting policy on the postural tone
  frames_per_batch: 50       # frames between update rounds (a quarter of a 4 s episode)

# Start from rest and let the critics learn before the actor moves, as walk (issue 21, RESULTS.md appendix "bike"): with
# 5,000 random frames and no critic-only phase the policy co-contracted (effort 0.3-0.55) and did worse than
# exciting nothing (stage 1: 64 steps against 178); with these, 190-196 training steps of 200 at 24-26k frames,
# 70-80 % of the episodes at the time limit.
optim:
  actor_delay_frames: 10000  # the critics learn alone from the first 10,000 frames
model:
  actor:
    init_excitation: -0.3    # the untrained policy rests (a group is excited 0.1 % of the time)...
    init_scale: 0.1          # ...with little exploration
    init_alpha: 0.01
