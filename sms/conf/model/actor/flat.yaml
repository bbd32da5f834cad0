# Flat SAC: one tanh-normal action per muscle-tendon unit (K = N, A = 0).
name: flat
hidden_sizes: []             # hidden layers of the head after the trunk ([]: linear)
trunk_size: 256              # width of the shared trunk over the sense encodings
trunk_layers: 2              # depth of the shared trunk
activation: relu             # relu, elu, tanh, silu (the actor's; the critics' is model.critic.activation)
init_alpha: 0.1              # initial entropy temperature
target_entropy_group: null   # null: -N
target_entropy_unit: null    # stays null: no unit head acts in flat SAC (anything else is refused)
refinement_max: 0.0          # stays 0: flat SAC has no refinement (anything else is refused)
init_excitation: null          # median group action of the untrained policy, in (-1, 1); its clip to [0, 1] is the excitation, below 0 rest with a margin (null: about 0, rest)
init_scale: null               # pre-tanh std of the untrained policy's group actions (null: 1.0)
group_activation: clip        # group action -> excitation level: clip (identity, negative half = rest) or sigmoid (MyoSuite: 1/(1+exp(-5(a-0.5))))
