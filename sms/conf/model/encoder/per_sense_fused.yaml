# The default encoders: one MLP per sense (as mlp.yaml), computed as one batched matrix product per layer
# for all senses (sms.modules.encoders.FusedSenseEncoder), with one layer per sense instead of mlp.yaml's two.
# Measured (the numbers live here; RESULTS.md "reach" has the default learner's runs): with model/critic=twin_q_shared one update at
# bench.learner's sizes takes 0.75x the time of mlp.yaml with twin_q on the same code (`python -m bench.learner`,
# over_per_sense), and reach stage 1 learned at least as well: deterministic success after 30,000 frames
# 0.68 +- 0.08 (2 seeds) against 0.44 +- 0.29 for the two-layer per-sense encoders with twin_q (4 runs: mlp and
# its fused twin, `python -m bench.layout_learning`); one MLP over all senses (concat.yaml) learned worse.
name: mlp
layout: per_sense_fused      # per_sense_fused; per_sense (mlp.yaml: one product per sense); concat (concat.yaml)
hidden_sizes: []             # hidden layers of each sense encoder ([]: one layer, sense -> out_features)
out_features: 64             # encoding width of each sense
input_transform: symlog      # symlog, standardize (symlog then a z-score fitted once) or none, as in mlp.yaml
calibration_frames: 1000     # frames of the random-excitation rollout that fits standardize
