# Root config of `python -m sms.train +task=<name> [+stage=N] [group=option ...] [key=value ...]`.
# Every key is validated against the dataclasses in sms/config.py.
defaults:
  - train_schema
  - body: sms_human
  - model/actor: hierarchical
  - model/critic: twin_q_shared     # the twin critics share one encoder (twin_q: one each; RESULTS.md, issue 21)
  - model/encoder: per_sense_fused  # an MLP layer per sense, all senses in one product (mlp: two, one product each)
  - grouping: anatomical
  - curriculum: reach
  - logger: csv
  - collector: local
  - _self_

seed: 0              # seeds torch, numpy and the environments
device: cpu          # the learner's device (cpu, cuda, cuda:N): networks, updates and the collector's policy; envs step on CPUs
threads: 1           # the learner's torch threads (1: fastest for these networks, and no spinning against other load; bench/threads.py)
name: default        # experiment name: the run directory is runs/<task>/<name>
run_dir: ${hydra:runtime.output_dir}  # where config, logs, checkpoints and replay buffer go
init_from: null      # zoo:<task>/<name> (python -m sms.zoo list): a new run starts from that entry's networks and
                     # temperatures with an empty buffer, and records it as its parent (a run directory that has a
                     # checkpoint continues that instead); the entry's task and body must be this run's
resume: auto         # a run directory holding a run continues it; a changed key that changes the learning (not a
                     # budget, logger, checkpoint interval, threads or device) is refused in one line unless `force`,
                     # which continues with the change and records it in the run's config_changes.jsonl

env:
  num_envs: 1        # environments per collector (a ParallelEnv above 1; composer backend)
  parallel: true     # processes (ParallelEnv) or one process (SerialEnv) when num_envs > 1
  backend: composer  # composer (C MuJoCo, one world per env) or warp (MuJoCo Warp: num_worlds at once on `device`)
  num_worlds: 1      # warp: worlds stepped at once in one batched env (composer: must be 1)
  deterministic: false  # warp: MuJoCo Warp's deterministic execution (opt.deterministic = DeterminismType.ALL: stable
                        # contact order, canonical constraint rows, order-invariant atomics): on a GPU the same
                        # run twice gives the same bits, at some speed; on a CPU's one thread it changes nothing
  reset_bank: 0         # warp: 0 resets each reset world on the host, one at a time (the composer task's own
                        # initialize_episode, ~3 ms a world); N > 0 samples N starts that way once per env build
                        # and copies a uniformly drawn one into each reset world on the device (the starts are
                        # then those N: size it above the episodes' variety, e.g. 1024 for thousands of worlds)

collector:
  total_frames: null         # cap on every stage: it ends at min(this, its advance.frames), in whole batches (null: advance.frames)
  init_random_frames: 1000   # random excitations before the policy acts (first stage of a run only)
  frames_per_batch: 50       # frames collected between rounds of updates
  max_frames_per_traj: -1    # -1: episodes end only by the task
  max_seconds: null          # wall-clock budget of each stage in seconds (null: frames only)

optim:
  utd_ratio: 1.0             # gradient updates per collected frame
  batch_size: 256            # transitions per update
  lr: 3.0e-4                 # Adam learning rate (actor, critics, temperatures)
  gamma: 0.99                # discount
  target_update_polyak: 0.995  # soft target update coefficient
  weight_decay: 0.0          # Adam weight decay
  max_grad_norm: null        # gradient clipping norm (null: none)
  actor_delay_frames: 0      # frames of the experiment before the actor and temperatures are first updated; the critics
                             # learn from the untrained policy's data meanwhile (an early critic's action gradient is noise)

replay_buffer:
  size: 1000000              # capacity in transitions, shared by all stages
  prefetch: 0                # batches sampled ahead in a background thread
  device: null               # null: a sparse memmap on disk; cpu, cuda[:N]: in memory on that device

checkpoint:
  interval: 10000            # frames between checkpoints (plus one at the end of each stage)
  save_buffer: true          # include the replay buffer (needed to continue with +stage=N)
  load_buffer: true          # continue with the checkpoint's replay buffer (false: its networks, optimisers and
                             # counters, with an empty buffer: e.g. a buffer an older sms wrote)
  keep: 2                    # newest checkpoints kept (a corrupted newest falls back to the previous)

hydra:
  run:
    dir: runs/${task.name}/${name}
  sweep:               # python -m sms.train -m ...: one run directory per combination
    dir: multirun/${task.name}/${name}
    # each run's overrides (grouping=dynsyn,seed=1,task=reach); long ones shortened with a hash (sms.train.sweep_subdir)
    subdir: ${sms_sweep_subdir:${hydra.overrides.task},${hydra.job.config.override_dirname.exclude_keys}}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [stage, name]
