# One process steps the environments (env.num_envs of them: a ParallelEnv above 1) and learns.
backend: local
