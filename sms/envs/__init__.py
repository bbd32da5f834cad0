"""Bodies, senses, arenas, tasks and the TorchRL/gymnasium bridges."""
