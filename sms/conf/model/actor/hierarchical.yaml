# Hierarchical actor: group action network (K tanh-normal actions) + unit action network
# (N adjustment weights), then refinement e_i = clip(a_G[g(i)] * (1 + A w_i), 0, 1).
name: hierarchical
hidden_sizes: []             # hidden layers of each head after the trunk ([]: linear heads)
trunk_size: 256              # width of the shared trunk over the sense encodings
trunk_layers: 2              # depth of the shared trunk
activation: relu             # relu, elu, tanh, silu (the actor's; the critics' is model.critic.activation)
init_alpha: 0.1              # initial entropy temperature of each head
target_entropy_group: null   # null: -K
target_entropy_unit: null    # null: -N
refinement_max: 0.5          # largest refinement amplitude A a stage schedule may reach; the unit head's entropy is weighted A / refinement_max
init_excitation: null          # median group action of the untrained policy, in (-1, 1); its clip to [0, 1] is the excitation, below 0 rest with a margin (null: about 0, rest)
init_scale: null               # pre-tanh std of the untrained policy's group actions (null: 1.0)
group_activation: clip        # group action -> excitation level: clip (identity, negative half = rest) or sigmoid (MyoSuite: 1/(1+exp(-5(a-0.5))))
