# TorchRL TensorBoard logger under <run_dir>/logs (needs the tensorboard package).
backend: tensorboard
log_interval: 1000     # frames between log lines
progress_bar: true     # tqdm bar with frames/s and ETA
