"""Where a training step's time goes: ``python -m bench.train_profile --task walk --body myolegs --frames 3000
[--preset cpu] [--stage 1] [-- KEY=VALUE ...]``

Builds the task's :class:`~sms.training.Trainer` as ``python -m sms.train`` does (``--preset cpu``: the
``+experiment=cpu`` learner; any further Hydra overrides after ``--``), trains ``--frames`` frames of one stage
in a scratch run directory (the first ``--warmup`` frames are not counted: env construction, the first
updates), and times each part of every batch with the thread's CPU clock, by wrapping the methods that do it
(the total, ``cpu_s``, is the process's CPU time: ``other_threads_cpu_s`` of it ran on other threads, such as
MuJoCo Warp's CPU kernels, and is in no part's share):

* ``update``: :meth:`Trainer.update` (``sample``: the replay buffer's ``sample`` with its relabelling;
  ``learn``: the agent's losses, backward, optimiser steps and target update; ``actor_forward`` is not apart);
* ``extend``: storing the batch in the replay buffer;
* ``collect``: everything else of a collection segment (the env steps, the policy's forward, TensorDict
  plumbing), with ``env_step`` (the TorchRL env's ``_step``) and ``physics`` (dm_control's ``Physics.step``:
  MuJoCo itself) inside it;
* ``other``: episode statistics, the progress report and logging, the stage's end checkpoint.

``--if-known KEY=VALUE`` (repeatable) applies an override only where the revision's config has the key, and
lists the others under ``dropped_overrides``: with ``bench.revisions`` a new option (``optim.precision``) runs
on the revisions that have it, while an older one runs its only behaviour.

One JSON line, figure ``train_profile``: frames, updates, cpu_s, ``frames_per_cpu_s`` and every part's share of
the CPU time (``share.*``; the shares of ``sample``/``learn`` are parts of ``update``, ``env_step``/``physics`` of
``collect``).  ``python -m bench.revisions --bench train_profile --figure train_profile --revs OLD,. -- --task walk
--body myolegs --preset cpu`` prints two revisions side by side (``frames_per_cpu_s_vs_previous``).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Sequence


class _Clock:
    """CPU seconds of the wrapped calls, by part; nested calls of the same part count once."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.depth: dict[str, int] = defaultdict(int)
        self.on = False

    def wrap(self, owner, name: str, part: str) -> None:
        fn = getattr(owner, name)
        clock = self

        def timed(*args, **kwargs):
            if not clock.on or clock.depth[part]:
                return fn(*args, **kwargs)
            clock.depth[part] += 1
            t0 = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                clock.seconds[part] += time.thread_time() - t0
                clock.depth[part] -= 1

        setattr(owner, name, timed)


def _known(overrides: Sequence[str], args: Sequence[str]) -> tuple[list[str], list[str]]:
    """``overrides`` split into those naming a key of this revision's composed config and those that do not
    (``--if-known``: a key added after an old revision is dropped there, which then runs its only behaviour)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module("sms.conf", version_base=None):
        cfg = compose("config", overrides=list(args))
    missing = object()
    known, dropped = [], []
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        (known if o.startswith("+") or OmegaConf.select(cfg, key, default=missing) is not missing
         else dropped).append(o)
    return known, dropped


def measure(task: str, body: str | None, frames: int, warmup: int, stage: int, preset: str | None,
            overrides: Sequence[str], if_known: Sequence[str] = ()) -> dict:
    import sms  # noqa: F401  (first: it loads triton before EGL, see sms/_preload.py)
    import torch
    from dm_control.mujoco import Physics
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed
    from sms.curricula import Curriculum
    from sms.envs.torchrl import ComposerEnv
    from sms.training import Trainer

    torch.set_num_threads(1)
    clock = _Clock()
    clock.wrap(Physics, "step", "physics")
    clock.wrap(ComposerEnv, "_step", "env_step")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        args = [f"+task={task}", f"run_dir={run_dir}", f"collector.total_frames={frames + warmup}",
                "logger.progress_bar=false", f"checkpoint.interval={10 * (frames + warmup)}",
                "checkpoint.save_buffer=false", *([f"body={body}"] if body else []),
                *([f"+experiment={preset}"] if preset else []), *overrides]
        register_configs()
        known, dropped = _known(if_known, args)
        args += known
        with initialize_config_module("sms.conf", version_base=None):
            cfg = to_typed(compose("config", overrides=args))
        curriculum = Curriculum.from_dict(dict(task=cfg.curriculum.task, stages=cfg.curriculum.stages))
        trainer = Trainer(cfg, curriculum, run_dir, stage=stage)
        clock.wrap(trainer, "update", "update")
        clock.wrap(trainer.buffer, "sample", "sample")
        clock.wrap(trainer.agent, "update", "learn")
        clock.wrap(trainer.buffer, "extend", "extend")
        clock.wrap(trainer, "_report", "report")
        clock.wrap(trainer, "save_checkpoint", "report")
        learn = trainer._learn
        counted = {"frames": 0, "updates0": 0, "t0": 0.0, "wall0": 0.0}

        def learn_and_count(data, *a, **kw):
            if not clock.on and trainer.frames + data.numel() > warmup:
                clock.on = True  # (from the batch after the warm-up)
                counted.update(frames=trainer.frames, updates0=trainer.updates, t0=time.thread_time(),
                               p0=time.process_time(), wall0=time.perf_counter())
                clock.seconds.clear()
            t0 = time.thread_time()
            try:
                return learn(data, *a, **kw)
            finally:
                clock.seconds["learn_call"] += time.thread_time() - t0 if clock.on else 0.0

        trainer._learn = learn_and_count
        try:
            trainer.run()
        finally:
            trainer.close()
        thread_cpu = time.thread_time() - counted["t0"]
        cpu = time.process_time() - counted["p0"]  # (every thread: MuJoCo Warp's CPU kernels run on others)
        wall = time.perf_counter() - counted["wall0"]
        n = trainer.frames - counted["frames"]
        updates = trainer.updates - counted["updates0"]
    s = clock.seconds
    collect = max(0.0, thread_cpu - s["learn_call"] - s["report"])
    parts = {
        "update": s["update"], "sample": s["sample"], "learn": s["learn"], "extend": s["extend"],
        "collect": collect, "env_step": s["env_step"], "physics": s["physics"],
        "other": max(0.0, s["learn_call"] - s["update"] - s["extend"]) + s["report"],
    }
    return {"figure": "train_profile", "task": task, "body": body or "default", "preset": preset or "none",
            "stage": stage, "dropped_overrides": dropped, "frames": n, "updates": updates, "cpu_s": round(cpu, 3),
            "other_threads_cpu_s": round(max(0.0, cpu - thread_cpu), 3), "wall_s": round(wall, 3),
            "frames_per_cpu_s": round(n / max(cpu, 1e-9), 2), "frames_per_s": round(n / max(wall, 1e-9), 2),
            "share": {k: round(v / max(cpu, 1e-9), 4) for k, v in parts.items()}}


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, overrides = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(prog="python -m bench.train_profile", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="walk")
    p.add_argument("--body", default=None)
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--frames", type=int, default=3000, help="frames measured (after --warmup)")
    p.add_argument("--warmup", type=int, default=500, help="frames before the measurement starts")
    p.add_argument("--preset", default=None, help="an experiment preset (+experiment=NAME), e.g. cpu")
    p.add_argument("--if-known", action="append", default=[], metavar="KEY=VALUE",
                   help="a Hydra override applied only where this revision's config has the key (repeatable; "
                        "listed under dropped_overrides where it has not: with bench.revisions, an option newer "
                        "than an old revision)")
    args = p.parse_args(argv)
    if args.frames < 1 or args.warmup < 0:
        p.error("--frames must be at least 1 and --warmup at least 0")
    with contextlib.redirect_stdout(sys.stderr):  # (the trainer's summary lines; stdout is the JSON)
        result = measure(args.task, args.body, args.frames, args.warmup, args.stage, args.preset, overrides,
                         args.if_known)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
