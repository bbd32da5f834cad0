"""How does simulation throughput scale, with workers and with the body's size?

    python -m bench.scaling [--steps 300] [--reps 5] [--bodies myoarm_r,myolegs,myofullbody,sms_human,synthetic1266]
                            [--physics-steps 100] [--no-diagnostic]

* ``env_throughput``: env steps per second of ``make_env("reach", num_envs=1)`` against
  ``make_env("reach", num_envs=2)`` (a ``ParallelEnv``, one process per env), each
  driven by random excitations as a collector would (``rand_action`` then
  ``step_and_maybe_reset``; episodes end and reset as usual).  An env step of the
  parallel env counts as 2 frames.  Target on 2 cores: ``parallel / single >= 1.8``.
  ``make_env`` uses TorchRL's default transport (shared-memory buffers; ``parallel_transport``).
  Diagnostics: both transports explicitly, ``ParallelEnv(use_buffers=True)`` (the parent
  spin-polls shared-memory flags for the workers' answers) and ``use_buffers=False``
  (workers answer through pipes, which the parent blocks on); the CPU seconds per wall
  second of the parent and of each worker (Linux ``/proc``) in each variant, and the
  machine's 1-minute load average (on a shared machine the workers get what is left).
* ``physics_vs_units``: ms per physics step (2 ms of simulated time; raw
  ``mujoco.mj_step`` on the compiled model, random excitations held for a 10-substep
  control step, started from the task's initial pose) against the number of
  muscle-tendon units of each body.  ``synthetic1266`` (a body of this benchmark only, not
  of the body registry): ``sms_human`` with each muscle-tendon unit split into 2 or 3
  parallel copies (1,266 units: the paper's count), built with ``mujoco.MjSpec`` from the
  compiled walker's MJCF (same arena, skeleton, tendons and initial state): every copy is
  an actuator on the same tendon with the unit's parameters and its force scaled by
  1/copies, driven by the same excitation as its unit, so the dynamics are the base
  body's (``max_qpos_gap_to_base``: final-state difference) at 1,266 units.
  ``loglog_exponent``: slope of the least-squares fit of log(ms per step) on log(units)
  over all points; ``synthetic_exponent_vs_base``: the same between ``sms_human`` and
  its split copy (same skeleton, only the units change).  Target: at most 1 (no faster
  than linear).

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

#: bodies of this benchmark only: name -> (base body, muscle-tendon units after splitting each unit into copies)
SYNTHETIC = {"synthetic1266": ("sms_human", 1266)}


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (Linux ``/proc``; None elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class Collector:
    """Random excitations through ``rand_action`` and ``step_and_maybe_reset``, as a collector loop does."""

    def __init__(self, env, steps: int):
        self.env, self.steps = env, steps
        self.frames_per_step = max(1, env.batch_size.numel())
        self._td = env.reset()

        self.parent_cpu: list[float] = []  # CPU seconds of this (parent) process per wall second, per block
        self.worker_cpu: list[float] = []  # CPU seconds of each worker process per wall second (mean), per block

    def _worker_pids(self) -> list[int]:
        return [w.pid for w in getattr(self.env, "_workers", None) or [] if getattr(w, "pid", None)]

    def _workers_cpu(self) -> float | None:
        values = [_cpu_seconds(pid) for pid in self._worker_pids()]
        return None if not values or None in values else sum(values)

    def block(self) -> float:
        env, td = self.env, self._td
        w0 = self._workers_cpu()
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(self.steps):
            env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        dt = time.perf_counter() - t0
        self.parent_cpu.append((time.process_time() - c0) / dt)
        w1 = self._workers_cpu()
        if w0 is not None and w1 is not None:
            self.worker_cpu.append((w1 - w0) / dt / len(self._worker_pids()))
        self._td = td
        return dt


def throughput_figure(steps: int, reps: int, seed: int = 0, with_no_buffers: bool = True) -> dict:
    from torchrl.envs import ParallelEnv

    from sms.envs.torchrl import EnvFactory, make_env

    envs = {"single": make_env("reach", num_envs=1, seed=seed), "parallel": make_env("reach", num_envs=2, seed=seed)}
    if with_no_buffers:
        for name, buffers in (("parallel_buffers", True), ("parallel_no_buffers", False)):
            envs[name] = ParallelEnv(2, EnvFactory("reach", seed=seed), use_buffers=buffers)
            envs[name].set_seed(seed)
    transport = "shared-memory buffers" if envs["parallel"]._use_buffers else "pipes"
    try:
        collectors = {k: Collector(env, steps) for k, env in envs.items()}
        times = interleaved({k: c.block for k, c in collectors.items()}, reps)
    finally:
        for env in envs.values():
            env.close()
    rate = {k: [collectors[k].frames_per_step * steps / s for s in v] for k, v in times.items()}
    diagnostic = {}
    if with_no_buffers:
        for m in ("buffers", "no_buffers"):
            diagnostic[f"parallel2_{m}_steps_per_s"] = round(median(rate[f"parallel_{m}"]), 1)
            diagnostic[f"parallel2_{m}_over_single"] = round(paired_ratio(rate[f"parallel_{m}"], rate["single"]), 3)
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
        "parallel_transport": transport,
        **diagnostic,
        "parent_cpu_per_wall_s": {k: round(median(c.parent_cpu), 2) for k, c in collectors.items()},
        "worker_cpu_per_wall_s": {k: round(median(c.worker_cpu), 2) for k, c in collectors.items() if c.worker_cpu},
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }


class _Units:
    """What :func:`physics_figure` reads from a body's env: its unit count (and ``close``)."""

    def __init__(self, n_units: int, close):
        self.n_units, self.close = n_units, close


def split_units_spec(spec, n_target: int):
    """Split the muscle actuators of ``spec`` into parallel copies, ``n_target`` actuators in all.

    Unit i gets ``c_i`` copies (``n_target // N`` or one more, the extra ones spread over the
    list): the original keeps its place, ``c_i - 1`` duplicates (same transmission, dynamics,
    gain and bias parameters) are appended, and the force of each of the ``c_i`` is the
    unit's divided by ``c_i``.  Returns, per actuator of the result, the index of its unit.
    """
    import mujoco
    import numpy as np

    muscles = [a for a in spec.actuators if a.dyntype == mujoco.mjtDyn.mjDYN_MUSCLE]
    n = len(muscles)
    if n != len(spec.actuators) or not n <= n_target:
        raise ValueError(f"need only muscle actuators and at most {n_target} of them, got {n} of "
                         f"{len(spec.actuators)} actuators")
    base, extra = divmod(n_target, n)
    copies = [base + (1 if (i * extra) // n != ((i + 1) * extra) // n else 0) for i in range(n)]
    fields = ("trntype", "target", "dyntype", "dynprm", "gaintype", "gainprm", "biastype", "biasprm",
              "ctrllimited", "ctrlrange", "forcelimited", "forcerange", "actlimited", "actrange", "actdim",
              "actearly", "lengthrange", "gear", "cranklength", "group", "inheritrange")
    source = list(range(n))
    for i, (act, c) in enumerate(zip(muscles, copies)):
        for prm in (act.gainprm, act.biasprm):  # muscle gain and bias: [range0, range1, force, scale, ...]
            if prm[2] <= 0:
                raise ValueError(f"{act.name}: force {prm[2]} is not explicit; cannot scale it by 1/copies")
            prm[2] = prm[2] / c
        for k in range(1, c):
            dup = spec.add_actuator()
            for f in fields:
                setattr(dup, f, getattr(act, f))
            dup.name = f"{act.name}__copy{k}"
            source.append(i)
    return np.asarray(source)


class SyntheticLayers:
    """``raw`` over the split-unit copy of a body, from the base env's initial state, as :class:`Layers` does."""

    def __init__(self, name: str, steps: int, seed: int = 0):
        import mujoco
        import numpy as np

        from bench.env_overhead import StateSnapshot, random_excitations

        base_body, n_target = SYNTHETIC[name]
        base = build_env(base_body, [], seed)
        base.reset()
        root = base.composer_env.task.root_entity.mjcf_model
        spec = mujoco.MjSpec.from_string(root.to_xml_string(), assets=root.get_assets())
        self.source = split_units_spec(spec, n_target)
        self.model = spec.compile()
        self.model.opt.timestep = base.physics.model.opt.timestep
        bd = base.physics.data.ptr
        self.raw_data = mujoco.MjData(self.model)
        d = self.raw_data
        d.time, d.qpos[:], d.qvel[:] = bd.time, bd.qpos, bd.qvel
        if self.model.na != len(self.source) or self.model.nu != len(self.source):
            raise RuntimeError(f"{name}: expected one activation per actuator, got na={self.model.na}, "
                               f"nu={self.model.nu}, {len(self.source)} actuators")
        d.act[:] = bd.act[self.source]
        d.mocap_pos[:], d.mocap_quat[:] = bd.mocap_pos, bd.mocap_quat
        mujoco.mj_forward(self.model, d)
        self.snapshot = StateSnapshot(self.model, d)
        self.steps = steps
        # the base body's random excitations (same seed as its Layers), each copy driven like its unit
        self.actions = random_excitations(steps, base.n_units, seed)[:, self.source]
        self.base_force = float(base.physics.model.actuator_gainprm[:, 2].sum())
        self.force_total = float(self.model.actuator_gainprm[:, 2].sum())
        self.env = _Units(len(self.source), base.close)
        self.final_qpos: dict[str, np.ndarray] = {}

    raw = Layers.raw  # the same loop over this model, data, snapshot and actions


def loglog_exponent(units: Sequence[float], ms: Sequence[float]) -> float:
    """Least-squares slope of log(ms) on log(units)."""
    import numpy as np

    return float(np.polyfit(np.log(units), np.log(ms), 1)[0])


def physics_figure(bodies: Sequence[str], steps: int, reps: int, seed: int = 0) -> dict:
    layers = {body: SyntheticLayers(body, steps, seed) if body in SYNTHETIC else Layers(build_env(body, [], seed), steps, seed)
              for body in bodies}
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
        if body in SYNTHETIC:
            base_body = SYNTHETIC[body][0]
            points[-1].update(base=base_body, force_total_over_base=round(lay.force_total / lay.base_force, 6))
            if base_body in layers:
                base_q = layers[base_body].final_qpos["raw"]
                points[-1]["max_qpos_gap_to_base"] = float(abs(lay.final_qpos["raw"] - base_q).max())
    for lay in layers.values():
        lay.env.close()
    points.sort(key=lambda p: p["n_units"])
    fit = {}
    if len({p["n_units"] for p in points}) >= 2:
        fit["loglog_exponent"] = round(loglog_exponent([p["n_units"] for p in points],
                                                       [p["ms_per_physics_step"] for p in points]), 3)
    by_body = {p["body"]: p for p in points}
    for name, (base_body, _) in SYNTHETIC.items():
        if name in by_body and base_body in by_body:
            a, b = by_body[base_body], by_body[name]
            fit["synthetic_exponent_vs_base"] = round(loglog_exponent(
                [a["n_units"], b["n_units"]], [a["ms_per_physics_step"], b["ms_per_physics_step"]]), 3)
    if fit:
        fit["target_exponent_max"] = 1.0
    return {
        "figure": "physics_vs_units",
        "physics_timestep_s": 0.002,
        "steps": steps * SUBSTEPS,
        "reps": reps,
        "stat": "median over interleaved repetitions (ms per physics step); *_min: fastest",
        "points": points,
        **fit,
    }


def main(argv: Sequence[str] | None = None) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=300, help="env steps per timed block of the throughput figure")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions")
    p.add_argument("--bodies", default=",".join([*BODIES, *SYNTHETIC]),
                   help="comma-separated bodies of the physics figure")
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
    unknown = sorted(set(bodies) - set(BODIES) - set(SYNTHETIC))
    if unknown:
        p.error(f"unknown bodies {unknown}; valid choices: {', '.join([*BODIES, *SYNTHETIC])}")
    print(json.dumps(throughput_figure(args.steps, args.reps, args.seed, not args.no_diagnostic)), flush=True)
    print(json.dumps(physics_figure(bodies, args.physics_steps, args.reps, args.seed)), flush=True)


if __name__ == "__main__":
    main()
