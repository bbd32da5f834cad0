"""Many bodies at once: MuJoCo Warp's world-steps/s against C MuJoCo on the same machine.

    python -m bench.warp [--tasks reach,walk,bike,manip] [--worlds 1,4,16] [--steps 5] [--device cpu]

For each task (its default body; walk on ``myolegs``; manip without its eyes) and each number of worlds N,
side by side in one process, from the same reset states:

* ``warp_physics``: ``WarpPhysics.step`` alone (N worlds, one control step = the task's substeps):
  world-steps/s (physics substeps of all worlds per second) and control steps/s (N control steps per step);
* ``warp_env``: :class:`sms.envs.warp.WarpEnv`'s TorchRL ``step`` (physics, senses, reward kernel, done
  flags): control steps/s over all worlds;
* ``c_physics``: C MuJoCo's ``mj_step2`` + ``mj_step1`` per substep on one world (dm_control's step), and
  ``composer_env``: the composer backend's TorchRL ``step`` on one world (one CPU core each; N of them
  in N processes would scale at best N times on N cores).

``warp_env / composer_env`` is the ratio of control steps/s of N warp worlds to one composer env.  On a
CPU warp device the kernels run on the CPU (correct, ~10x slower than C MuJoCo per world there): the
numbers that matter come from a GPU (``bench/device_check.sh``).  The first warp env of a scene compiles
kernels (kept in warp's cache); every figure is timed after one warm-up step.  One JSON line
(``warp_scaling``) with every figure.
"""
from __future__ import annotations

import argparse
import json
import os
import time

from bench.env_overhead import WALK_NO_END

SCENES = {  # task -> (body, options)
    "reach": (None, {}),
    "walk": ("myolegs", {}),
    "bike": (None, {}),
    "manip": (None, {"senses": {"vision_left": {"enabled": False}, "vision_right": {"enabled": False}}}),
}
#: termination thresholds out of reach (bench.env_overhead's for walk): no episode ends in a timed block
NO_END = {"walk": WALK_NO_END}


def _rate(fn, steps: int, sync=None) -> float:
    """Calls of ``fn`` per second; ``sync`` (the device's synchronise) before the clock starts and before it
    stops, so that a GPU's queued kernels count (without it a CUDA figure is the rate of enqueueing)."""
    fn()  # warm-up (compiles on the first call of a scene)
    if sync is not None:
        sync()
    t = time.perf_counter()
    for _ in range(steps):
        fn()
    if sync is not None:
        sync()
    return steps / (time.perf_counter() - t)


def device_sync(device: str):
    """The synchronise of warp ``device`` (and torch's, whose tensors the env steps), or None on a CPU."""
    if not str(device).startswith("cuda"):
        return None
    import torch
    import warp as wp

    def sync():
        wp.synchronize_device(device)
        torch.cuda.synchronize(device)

    return sync


def measure(task: str, worlds: list[int], steps: int, device: str, reset_bank: int = 0,
            body: str | None = None) -> list[dict]:
    """The rows of ``task`` (on ``body``; default :data:`SCENES`'s) at each number of ``worlds``."""
    import mujoco
    import torch
    from tensordict import TensorDict

    from sms.envs.torchrl import make_env
    from sms.envs.warp import make_warp_env

    default_body, options = SCENES[task]
    body = body or default_body
    stage = 1
    if task in NO_END:
        import dataclasses

        from sms.envs.tasks import resolve_stage

        stage = dataclasses.asdict(resolve_stage(task, 1))
        stage["constraints"] = {**stage["constraints"], **NO_END[task]}
    comp = make_env(task, stage=stage, body=body, seed=0, **options)
    td = comp.reset()
    n_units = comp.n_units
    gen = torch.Generator().manual_seed(0)
    action = torch.rand(n_units, generator=gen) * 0.3

    def composer_step():
        td["action", "excitation"] = action
        comp.step(td)

    composer_rate = _rate(composer_step, steps)
    m, d = comp.physics.model.ptr, mujoco.MjData(comp.physics.model.ptr)
    mujoco.mj_copyData(d, m, comp.physics.data.ptr)
    substeps = int(comp.task.physics_steps_per_control_step)

    def c_step():
        d.ctrl[:] = action.numpy()
        for _ in range(substeps):
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)

    c_rate = _rate(c_step, steps)
    rows = []
    for n in worlds:
        env = make_warp_env(task, stage=stage, body=body, num_worlds=n, seed=0, device=device,
                            reset_bank=reset_bank, **options)
        wtd = env.reset()
        acts = action.expand(n, -1).clone().to(env.device)

        def warp_step():
            wtd["action", "excitation"] = acts
            env.step(wtd)

        def physics_step():
            env.physics.step(substeps)

        sync = device_sync(device)
        env_rate = _rate(warp_step, steps, sync)
        phys_rate = _rate(physics_step, steps, sync)
        reset_rate = _rate(env.reset, 2, sync)  # (every world: the host path's worst case, a bank's one copy)
        first = torch.zeros(n, 1, dtype=torch.bool, device=env.device)
        first[0] = True

        def reset_one():  # world 0 only (a fresh request each time: TorchRL's reset takes "_reset" out of it)
            env.reset(TensorDict({"_reset": first.clone()}, batch_size=[n], device=env.device))

        one_rate = _rate(reset_one, 2, sync)
        rows.append({
            "task": task, "body": body or "default", "worlds": n, "substeps": substeps, "device": device,
            "warp_physics_world_steps_per_s": phys_rate * n * substeps,
            "warp_physics_control_steps_per_s": phys_rate * n,
            "warp_env_control_steps_per_s": env_rate * n,
            "c_physics_world_steps_per_s": c_rate * substeps,
            "composer_env_control_steps_per_s": composer_rate,
            "warp_env_over_composer_env": env_rate * n / composer_rate,
            # a reset of every world against a reset of one, on the same worlds: a bank's cost does not grow with
            # the number of reset worlds (the physics' forward after a reset is of every world either way)
            "reset_bank": reset_bank, "warp_env_full_reset_ms": 1e3 / reset_rate,
            "warp_env_one_world_reset_ms": 1e3 / one_rate, "full_over_one_world_reset": one_rate / reset_rate,
            # how the step and the reset ran: "replayed" (recorded graphs), or "launched (why)" where warp could
            # not record them (a fallback is slower: it must be seen)
            "capture": env.physics.capture_state,
        })
        env.close()
    comp.close()
    return rows


def main(argv=None) -> dict:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import sms  # noqa: F401  (preloads triton before EGL)

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="reach,walk,bike,manip", help="comma-separated, from: " + ", ".join(SCENES))
    p.add_argument("--worlds", default="1,4,16", help="comma-separated numbers of worlds")
    p.add_argument("--steps", type=int, default=5, help="timed control steps per figure")
    p.add_argument("--device", default="cpu", help="warp device: cpu, cuda or cuda:N")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--reset-bank", type=int, default=0,
                   help="env.reset_bank of the warp envs (0: host resets, one world at a time)")
    args = p.parse_args(argv)
    from sms.registry import cli_error

    tasks = [t for t in args.tasks.split(",") if t]
    bad = [t for t in tasks if t not in SCENES]
    if bad:
        cli_error(f"unknown task(s) {bad} for --tasks; valid choices: {', '.join(SCENES)}")
    try:
        worlds = [int(w) for w in args.worlds.split(",") if w]
    except ValueError:
        cli_error(f"--worlds must be comma-separated whole numbers, got {args.worlds!r}")
    if not worlds or min(worlds) < 1 or args.steps < 1:
        cli_error("--worlds must be at least 1 each and --steps at least 1")
    if args.reset_bank < 0:
        cli_error(f"--reset-bank must be 0 (host resets) or more, got {args.reset_bank}")
    from sms.envs.warp import INSTALL_HINT, warp_installed

    if not warp_installed():
        cli_error(f"MuJoCo Warp is not installed: {INSTALL_HINT}")
    import torch

    torch.set_num_threads(args.threads)
    rows = []
    for task in tasks:
        rows.extend(measure(task, worlds, args.steps, args.device, args.reset_bank))
    print(f"{'task':6s} {'N':>5s} {'warp phys world-steps/s':>24s} {'warp env ctrl/s':>16s} "
          f"{'C world-steps/s':>16s} {'composer ctrl/s':>16s} {'warp/composer':>14s}  graphs (step, reset)")
    for r in rows:
        print(f"{r['task']:6s} {r['worlds']:5d} {r['warp_physics_world_steps_per_s']:24.0f} "
              f"{r['warp_env_control_steps_per_s']:16.1f} {r['c_physics_world_steps_per_s']:16.0f} "
              f"{r['composer_env_control_steps_per_s']:16.1f} {r['warp_env_over_composer_env']:14.2f}  "
              f"{r['capture']['step']}, {r['capture']['reset']}")
    out = {"figure": "warp_scaling", "rows": rows}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
