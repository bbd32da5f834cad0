# Per-sense MLP encoders feeding the shared trunk.
name: mlp
hidden_sizes: [64]           # hidden layers of each sense encoder
out_features: 64             # encoding width of each sense
