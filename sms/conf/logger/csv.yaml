# TorchRL CSV logger: one file per scalar under <run_dir>/logs.
backend: csv
log_interval: 1000     # frames between log lines
progress_bar: true     # tqdm bar with frames/s and ETA
