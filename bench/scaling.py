"""How does simulation throughput scale, with workers and with the body's size?

    python -m bench.scaling [--steps 300] [--reps 5] [--bodies myoarm_r,myolegs,myofullbody,sms_human]
                            [--physics-steps 100] [--no-diagnostic]

* ``env_throughput``: env steps per second of ``make_env("reach", num_envs=1)`` against
  ``make_env("reach", num_envs=2)`` (a ``ParallelEnv``, one process per env), each
  driven by random excitations as a collector would (``rand_action`` then
  ``step_and_maybe_reset``; episodes end and reset as usual).  An env step of the
  parallel env counts as 2 frames.  Target on 2 cores: ``parallel / single >= 1.8``.
  Diagnostics: the same with ``ParallelEnv(use_buffers=False)`` (workers answer through
  pipes, which the parent blocks on, instead of shared-memory flags, which it
  spin-polls), and the parent process's CPU seconds per wall second in each variant.
* ``physics_vs_units``: ms per physics step (2 ms of simulated time; raw
  ``mujoco.mj_step`` on the compiled model, random excitations held for a 10-substep
  control step, started from the task's initial pose) against the number of
  muscle-tendon units of each body.

Both figures run in interleaved repetitions (the order rotates) and report medians
over repetitions (ratios: median of per-repetition ratios; ``*_min``: fastest).
One JSON line per figure.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from typing import Sequence

from bench.env_overhead import BODIES, SUBSTEPS, Layers, build_env, interleaved, median, paired_ratio


class Collector:
    """Random excitations through ``rand_action`` and ``step_and_maybe_reset``, as a collector loop does."""

    def __init__(self, env, steps: int):
        self.env, self.steps = env, steps
        self.frames_per_step = max(1, env.batch_size.numel())
        self._td = env.reset()

        self.parent_cpu: list[float] = []  # CPU seconds of this (parent) process per wall second, per block

    def block(self) -> float:
        env, td = self.env, self._td
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(self.steps):
            env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        dt = time.perf_counter() - t0
        self.parent_cpu.append((time.process_time() - c0) / dt)
        self._td = td
        return dt


def throughput_figure(steps: int, reps: int, seed: int = 0, with_no_buffers: bool = True) -> dict:
    from sms.envs.torchrl import make_env

    from torchrl.envs import ParallelEnv

    from sms.envs.torchrl import EnvFactory, make_env

    envs = {"single": make_env("reach", num_envs=1, seed=seed), "parallel": make_env("reach", num_envs=2, seed=seed)}
    if with_no_buffers:
        envs["parallel_no_buffers"] = ParallelEnv(2, EnvFactory("reach", seed=seed), use_buffers=False)
        envs["parallel_no_buffers"].set_seed(seed)
    try:
        collectors = {k: Collector(env, steps) for k, env in envs.items()}
        times = interleaved({k: c.block for k, c in collectors.items()}, reps)
    finally:
        for env in envs.values():
            env.close()
    rate = {k: [collectors[k].frames_per_step * steps / s for s in v] for k, v in times.items()}
    diagnostic = {}
    if with_no_buffers:
        diagnostic = {
            "parallel2_no_buffers_steps_per_s": round(median(rate["parallel_no_buffers"]), 1),
            "parallel2_no_buffers_over_single": round(paired_ratio(rate["parallel_no_buffers"], rate["single"]), 3),
        }
    return {
        "figure": "env_throughput",
        "task": "reach",
        "body": "myoarm_r",
        "steps": steps,
        "reps": reps,
        "cpus": os.cpu_count(),
        "stat": "median over interleaved repetitions; ratios: median of per-repetition ratios; *_best: fastest",
        "single_steps_per_s": round(median(rate["single"]), 1),
        "parallel2_steps_per_s": round(median(rate["parallel"]), 1),
        "parallel2_over_single": round(paired_ratio(rate["parallel"], rate["single"]), 3),
        "parallel2_over_single_best": round(max(rate["parallel"]) / max(rate["single"]), 3),
        "target_parallel2_over_single": 1.8,
        **diagnostic,
        "parent_cpu_per_wall_s": {k: round(median(c.parent_cpu), 2) for k, c in collectors.items()},
    }


def physics_figure(bodies: Sequence[str], steps: int, reps: int, seed: int = 0) -> dict:
    layers = {body: Layers(build_env(body, [], seed), steps, seed) for body in bodies}
    times = interleaved({body: lay.raw for body, lay in layers.items()}, reps)
    points = []
    for body, lay in layers.items():
        per_step = [1e3 * s / (steps * SUBSTEPS) for s in times[body]]
        m = lay.model
        points.append({
            "body": body,
            "n_units": lay.env.n_units,
            "nq": int(m.nq), "nv": int(m.nv), "ntendon": int(m.ntendon), "ngeom": int(m.ngeom),
            "ms_per_physics_step": round(median(per_step), 4),
            "ms_per_physics_step_min": round(min(per_step), 4),
            "us_per_unit": round(1e3 * median(per_step) / lay.env.n_units, 3),
            "contacts_at_end": int(lay.raw_data.ncon),
        })
        lay.env.close()
    return {
        "figure": "physics_vs_units",
        "physics_timestep_s": 0.002,
        "steps": steps * SUBSTEPS,
        "reps": reps,
        "stat": "median over interleaved repetitions (ms per physics step); *_min: fastest",
        "points": sorted(points, key=lambda p: p["n_units"]),
    }


def main(argv: Sequence[str] | None = None) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=300, help="env steps per timed block of the throughput figure")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions")
    p.add_argument("--bodies", default=",".join(BODIES), help="comma-separated bodies of the physics figure")
    p.add_argument("--physics-steps", type=int, default=100,
                   help="control steps (10 physics steps each) per timed block of the physics figure")
    p.add_argument("--no-diagnostic", action="store_true",
                   help="skip the ParallelEnv(use_buffers=False) variant of the throughput figure")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    import torch

    import sms  # noqa: F401 - native library load order (sms/_preload.py)

    torch.set_num_threads(1)
    bodies = [b for b in args.bodies.split(",") if b]
    unknown = sorted(set(bodies) - set(BODIES))
    if unknown:
        p.error(f"unknown bodies {unknown}; valid choices: {', '.join(BODIES)}")
    print(json.dumps(throughput_figure(args.steps, args.reps, args.seed, not args.no_diagnostic)), flush=True)
    print(json.dumps(physics_figure(bodies, args.physics_steps, args.reps, args.seed)), flush=True)


if __name__ == "__main__":
    main()
