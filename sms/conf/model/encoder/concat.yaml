# One MLP over all senses (sms.modules.encoders.ConcatEncoder): each sense flattened, the senses
# concatenated, the input transform applied to the concatenation (per feature, as per sense), then
# hidden_sizes and out_features: one matrix product per layer instead of one per sense. The cheapest
# layout (0.56-0.72x mlp.yaml's update, `python -m bench.learner`), but on reach stage 1 it learned worse:
# deterministic success after 30,000 frames 0.14 and 0.24 (out_features 256 and 128, with twin_q_shared)
# against 0.44 +- 0.29 for mlp.yaml (issue 21, `python -m bench.layout_learning`): the 3-d target is a few inputs among ~330.
name: mlp
layout: concat               # concat: one MLP over all senses; per_sense: one MLP per sense (mlp.yaml)
hidden_sizes: []             # hidden layers before the encoding ([]: one layer, senses -> out_features)
out_features: 256            # encoding width (all senses together)
input_transform: symlog      # symlog, standardize (symlog then a z-score fitted once) or none, as in mlp.yaml
calibration_frames: 1000     # frames of the random-excitation rollout that fits standardize
