# @package _global_
# The CPU-sized learner: `+experiment=cpu`.  Every walk, bike and manip run in RESULTS.md and every zoo entry
# of those tasks used these six keys (one core, 31-51 frames/s on walk myolegs): half an update per frame of
# 128 transitions, 128-unit actor trunk and critic layers (the defaults: 1 update of 256 on 256 units), and
# inputs standardised by statistics of the first frames (symlog otherwise); reach's own defaults are these.  Walk stage 1 reaches its success
# threshold with them at 194,450 frames (RESULTS.md "walk"). Against the published MyoLegs SAC settings (MyoSuite's
# SAR tutorial: [400, 300] networks, batch 256, lr 1e-3, gamma 0.98, tau 0.02, one update per frame) on walk
# stage 1 from scratch (RESULTS.md "The learner on the stand stage"): in full they cost 4-5x the CPU per frame and
# co-contracted (69.5 steps deterministic at 29,750 frames, these keys: the tone's 138); their lr, gamma and tau
# alone on these sizes stood 201 steps at 200,000 frames without the stage's rule (success 0.72), these keys
# 201 steps at 100,000 and the rule at 160,250 frames, 1,118 CPU s (seed 0). So these stay walk's learner.
threads: 1
optim:
  utd_ratio: 0.5
  batch_size: 128
model:
  actor:
    trunk_size: 128
  critic:
    hidden_sizes: [128, 128]
  encoder:
    input_transform: standardize
