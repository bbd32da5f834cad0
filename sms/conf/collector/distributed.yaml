# TorchRL's DistributedCollector (torch.distributed): `workers` collector processes, each stepping its own
# environment with a copy of the policy whose weights the learner (rank 0) sends after every round of updates.
backend: distributed
workers: 2            # collector processes (each env gets seed, seed + 1, ...)
launcher: mp          # how workers start: mp (processes on this machine) or submitit (a Slurm cluster)
dist_backend: gloo    # torch.distributed backend (gloo: CPU, over TCP; loopback on one machine)
tcp_port: null        # rank-0 rendezvous port (null: a free port of this machine)
