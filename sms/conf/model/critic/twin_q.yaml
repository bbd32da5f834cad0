# Twin Q critics over the observation (+ privileged state) and the final excitation.
name: twin_q
hidden_sizes: [256, 256]     # MLP after the encoders
activation: relu             # relu, elu, tanh, silu
