# Twin Q critics sharing one encoder (model.encoder's layout and sizes), a Q head each, as
# stable-baselines3 shares its critics' features extractor: the default. The shared encoder learns from
# the critic loss only (the sum of both critics' TD errors; the actor loss asks the critics with detached
# parameters, so the actor cannot reshape the critics' features to raise its Q) and has its own target
# copy; the actor keeps its own encoder. Measured on reach stage 1 (issue 21, `python -m bench.layout_learning`): learned as well
# as twin_q (deterministic success after 30,000 frames 0.52 +- 0.08 over 4 runs against 0.44 +- 0.29),
# each update 7-13 % cheaper (`python -m bench.learner`, `python -m bench.layout_learning`).
name: twin_q_shared          # twin_q_shared or twin_q (an encoder per critic: twin_q.yaml)
hidden_sizes: [256, 256]     # MLP of each Q head after the shared encoder
activation: relu             # relu, elu, tanh, silu: the critics' own (the actor's is model.actor.activation)
