"""What does the TorchRL env cost on top of the physics?

    python -m bench.env_overhead [--task reach|walk|passive] [--body myoarm_r|myolegs|myofullbody|sms_human]
                                 [--steps 200] [--reps 5] [--senses a,b | --no-senses] [--profile 0]

One control step (20 ms, 10 physics substeps) of five layers over the same compiled
model, from the same state, with the same random excitations:

* ``raw``: ``data.ctrl[:] = a; mujoco.mj_step(model, data, 10)`` on a copy of the env's ``MjData``;
* ``physics``: ``physics.set_control(a)`` and 10 times ``physics.step()`` (dm_control's wrapper:
  ``mj_step2`` + ``mj_step1`` per substep, inside its invalid-state check), as composer does;
* ``composer``: ``composer.Environment.step(a)`` (task hooks, fault checks, observation updater);
* ``bridge``: ``ComposerEnv._step(td)`` (the composer step plus the conversion to a tensordict);
* ``torchrl``: ``ComposerEnv.step_and_maybe_reset(td)``, what a collector calls per frame
  (``EnvBase.step``'s checks and ``step_mdp`` on top of the bridge).

Every non-vision sense the body offers is on.  ``--task``: ``reach`` (default on
``myoarm_r``), ``walk`` (the walk task with its reward terms, reference observables and
termination checks; default body ``sms_human``) or ``passive`` (default on the other
bodies: :class:`sms.demo.PassiveTask`, no reward, no observables of its own).  Walk's
termination thresholds are moved out of reach (``fall_height`` -1e9, ``max_keypoint_error``
1e9: random excitations make the body fall) so that no episode ends inside a timed block;
the checks still run every step.  Layers run in
interleaved repetitions (the order rotates); each figure is the median over
repetitions of ms per control step, ratios are the median of the per-repetition
ratios (``*_min`` fields: the same from the fastest repetition of each layer).
Target: ``torchrl / raw <= 1.05``.

Then each sense alone (and all of them) against no sense at all, in the same
interleaved way, two ways: ``step`` (the torchrl layer: the difference drowns in the
physics' own spread) and ``observe`` (the observation path of a control step alone,
without physics: composer's observation updater, 10 updates and the read-out, plus
the bridge's conversion to a tensordict).  ``*_extra_ms`` is the median of the
per-repetition differences to ``none`` (for ``reach``, ``none`` keeps the task's
``target`` observable).
``--profile N`` adds cProfile's view of the torchrl layer: self time per package and
the N functions of most self time (cProfile inflates Python calls, so the split
is an upper bound of the Python overhead).

``--parts`` adds :func:`parts_figure`: each piece of Python work of a step (task hooks,
observation updater, the bridge's conversion) timed alone, in microseconds.

One JSON line per figure: ``env_step_overhead``, ``sense_cost`` and, with
``--profile``, ``env_step_profile``, with ``--parts``, ``env_step_parts``.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from typing import Callable, Sequence

import numpy as np

BODIES = ("myoarm_r", "myolegs", "myofullbody", "sms_human")
TASKS = ("reach", "walk", "passive")
DEFAULT_BODY = {"reach": "myoarm_r", "walk": "sms_human", "passive": "sms_human"}
#: walk's termination thresholds out of reach: the checks run, no episode ends in a timed block
WALK_NO_END = {"fall_height": -1e9, "max_keypoint_error": 1e9}
CONTROL_TIMESTEP = 0.02  # s
SUBSTEPS = 10  # physics steps of 2 ms per control step
NO_TIME_LIMIT = 1e9  # s: no episode ends inside a timed block


# ---------------------------------------------------------------------------- envs
def _passive_task_class():
    from sms.demo import PassiveTask

    class BridgedPassiveTask(PassiveTask):
        """:class:`PassiveTask` plus what :class:`ComposerEnv` reads from a task (no reward terms, no faults)."""

        reward_terms: dict = {}
        privileged_observables: tuple = ()
        fault = None
        failed = False
        kernel = None  # no reward kernel: no ("reward_inputs", ...) keys

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.last_terms: dict = {}
            self.last_inputs: dict = {}

        def success(self, physics) -> float:
            return 0.0

        def step_success(self, physics) -> float:
            return 0.0

    return BridgedPassiveTask


def non_vision_senses() -> list[str]:
    from sms.envs.senses import SENSES

    return [n for n in SENSES.names() if SENSES.get(n).group != "vision"]


def default_task(body: str) -> str:
    return "reach" if body == "myoarm_r" else "passive"


def build_env(body: str, senses_on: Sequence[str], seed: int = 0, task: str | None = None):
    """A :class:`ComposerEnv` on ``body`` with exactly ``senses_on`` (those the body offers) switched on.

    ``task`` (default :func:`default_task`): ``reach`` (its ``target`` observable stays on),
    ``walk`` (its ``phase``/``reference`` observables stay on; terminations out of reach:
    :data:`WALK_NO_END`) or ``passive`` (on the floor).  No time limit.
    """
    from sms.envs.senses import SENSES
    from sms.envs.torchrl import ComposerEnv, EnvFactory

    task = task or default_task(body)
    switches = {n: {"enabled": n in senses_on} for n in SENSES.names()}
    if task in ("reach", "walk"):
        factory = EnvFactory(task, body=body, seed=seed, overrides={"senses": switches, "time_limit": NO_TIME_LIMIT})
        env = factory()
        if task == "walk":  # (no postural tone: the raw layer applies the excitation as it is)
            env.task.apply_stage({}, WALK_NO_END, {"postural_tone": False})
    else:
        from dm_control import composer

        from sms.envs.arenas import FloorArena
        from sms.envs.walker import MuscleWalker

        walker = MuscleWalker(body=body, senses=switches)
        arena = FloorArena()
        arena.attach_walker(walker)
        task = _passive_task_class()(walker, arena, senses=list(senses_on), control_timestep=CONTROL_TIMESTEP)
        walker.set_control_substeps(SUBSTEPS)
        env = ComposerEnv(composer.Environment(task, time_limit=NO_TIME_LIMIT, random_state=seed,
                                               raise_exception_on_physics_error=False,
                                               strip_singleton_obs_buffer_dim=True))
    env.set_seed(seed)
    substeps = env.composer_env.task.physics_steps_per_control_step
    if substeps != SUBSTEPS:
        raise RuntimeError(f"expected {SUBSTEPS} substeps per control step, the task has {substeps}")
    return env


def offered_senses(env) -> list[str]:
    """The walker senses in ``env``'s observations (the task's own observables left out)."""
    from sms.envs.senses import SENSES

    return [k[1] for k in env.observation_spec.keys(True, True)
            if isinstance(k, tuple) and k[0] == "observation" and k[1] in SENSES]


# ------------------------------------------------------------------------ timing
#: what a timed block reads: ``cpu`` (this thread's CPU time: a descheduled thread on a shared
#: machine does not count; the layers are single-threaded) or ``wall`` (``time.perf_counter``)
CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.thread_time, "wall": time.perf_counter}
_clock = ["cpu"]


def set_clock(name: str) -> None:
    if name not in CLOCKS:
        raise ValueError(f"unknown clock {name!r}; valid choices: {', '.join(CLOCKS)}")
    _clock[0] = name


def clock() -> float:
    return CLOCKS[_clock[0]]()


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def interleaved(blocks: dict[str, Callable[[], float]], reps: int, warmup: bool = True) -> dict[str, list[float]]:
    """Run every block once per repetition, rotating the order; ``block()`` returns its seconds."""
    names = list(blocks)
    if warmup:
        for name in names:
            blocks[name]()
    times: dict[str, list[float]] = {n: [] for n in names}
    for rep in range(reps):
        k = rep % len(names)
        for name in names[k:] + names[:k]:
            times[name].append(blocks[name]())
    return times


def paired_ratio(num: Sequence[float], den: Sequence[float]) -> float:
    """Median over repetitions of ``num[r] / den[r]``."""
    return median([a / b for a, b in zip(num, den, strict=True)])


def random_excitations(steps: int, n_units: int, seed: int) -> np.ndarray:
    """Uniform excitations in [0, 1], float32-exact (the TorchRL layer sends float32)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 1.0, size=(steps, n_units)).astype(np.float32).astype(np.float64)


class StateSnapshot:
    """The full integration state of one ``MjData``, to start every block from the same state."""

    def __init__(self, model, data):
        import mujoco

        self._spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state = np.empty(mujoco.mj_stateSize(model, self._spec))
        mujoco.mj_getState(model, data, self._state, self._spec)

    def restore(self, model, data) -> None:
        import mujoco

        mujoco.mj_setState(model, data, self._state, self._spec)
        mujoco.mj_forward(model, data)


class Layers:
    """The raw / physics / composer / bridge / torchrl step loops over one env, each from the same snapshot."""

    def __init__(self, env, steps: int, seed: int = 0):
        import copy

        import torch

        from sms.envs.torchrl import ACTION_KEY

        self.env, self.steps = env, steps
        self.cenv = env.composer_env
        self._td = env.reset()
        physics = self.cenv.physics
        self.model, self.data = physics.model.ptr, physics.data.ptr
        self.raw_data = copy.copy(self.data)
        self.snapshot = StateSnapshot(self.model, self.data)
        self.actions = random_excitations(steps, env.n_units, seed)
        self.torch_actions = [torch.as_tensor(a, dtype=torch.float32) for a in self.actions]
        self._action_key = ACTION_KEY
        self.end_time = self.data.time + steps * SUBSTEPS * self.model.opt.timestep
        self.blocks_with_episode_end = 0  # blocks of the env layers where an episode ended (should stay 0)
        self.final_qpos: dict[str, np.ndarray] = {}

    def raw(self) -> float:
        import mujoco

        model, data = self.model, self.raw_data
        self.snapshot.restore(model, data)
        ctrl = data.ctrl
        t0 = clock()
        for a in self.actions:
            ctrl[:] = a
            mujoco.mj_step(model, data, SUBSTEPS)
        dt = clock() - t0
        self.final_qpos["raw"] = data.qpos.copy()
        return dt

    def physics(self) -> float:
        physics = self.cenv.physics
        self.snapshot.restore(self.model, self.data)
        set_control, step = physics.set_control, physics.step
        t0 = clock()
        for a in self.actions:
            set_control(a)
            for _ in range(SUBSTEPS):
                step()
        dt = clock() - t0
        self._finish("physics")
        return dt

    def composer(self) -> float:
        self.snapshot.restore(self.model, self.data)
        step = self.cenv.step
        t0 = clock()
        for a in self.actions:
            step(a)
        dt = clock() - t0
        self._finish("composer")
        return dt

    def bridge(self) -> float:
        self.snapshot.restore(self.model, self.data)
        td, key, step = self._td, self._action_key, self.env._step
        t0 = clock()
        for a in self.torch_actions:
            td.set(key, a)
            step(td)
        dt = clock() - t0
        self._finish("bridge")
        return dt

    def torchrl(self, profiler=None) -> float:
        """The TorchRL layer (``profiler``: a ``cProfile.Profile`` to run over the timed loop only)."""
        self.snapshot.restore(self.model, self.data)
        td, key, step = self._td, self._action_key, self.env.step_and_maybe_reset
        if profiler is not None:
            profiler.enable()
        t0 = clock()
        for a in self.torch_actions:
            td.set(key, a)
            _, td = step(td)
        dt = clock() - t0
        if profiler is not None:
            profiler.disable()
        self._td = td
        self._finish("torchrl")
        return dt

    def observe(self) -> float:
        """The observation path of ``steps`` control steps, without physics: composer's updater
        (schedule, one update per substep, read-out) and the bridge's conversion to a tensordict."""
        updater, convert = self.cenv._observation_updater, self.env._observation_td
        t0 = clock()
        for _ in range(self.steps):
            updater.prepare_for_next_control_step()
            for _ in range(SUBSTEPS):
                updater.update()
            convert(updater.get_observation(), False)
        return clock() - t0

    def _finish(self, layer: str) -> None:
        """Keep the final state; count a block whose episode ended (a reset puts the clock back)."""
        self.final_qpos[layer] = self.data.qpos.copy()
        if abs(self.data.time - self.end_time) > 1e-9:
            self.blocks_with_episode_end += 1

    def max_trajectory_gap(self) -> float:
        """Largest |qpos difference| between the layers' final states (0: the same simulation)."""
        ref = self.final_qpos["raw"]
        return float(max(np.abs(q - ref).max() for q in self.final_qpos.values()))


def ms(seconds: Sequence[float], steps: int) -> list[float]:
    return [1e3 * s / steps for s in seconds]


# ------------------------------------------------------------------------ figures
def overhead_figure(body: str, steps: int, reps: int, seed: int = 0,
                    task: str | None = None) -> tuple[dict, "Layers"]:
    task = task or default_task(body)
    env = build_env(body, non_vision_senses(), seed, task)
    layers = Layers(env, steps, seed)
    times = interleaved({"raw": layers.raw, "physics": layers.physics, "composer": layers.composer,
                         "bridge": layers.bridge, "torchrl": layers.torchrl}, reps)
    t = {k: ms(v, steps) for k, v in times.items()}
    figure = {
        "figure": "env_step_overhead",
        "body": body,
        "task": task,
        "n_units": env.n_units,
        "senses": offered_senses(env),
        "substeps": SUBSTEPS,
        "steps": steps,
        "reps": reps,
        "stat": "median over interleaved repetitions; ratios: median of per-repetition ratios; *_min: fastest",
        "clock": _clock[0],
        "raw_ms": round(median(t["raw"]), 4),
        "physics_ms": round(median(t["physics"]), 4),
        "composer_ms": round(median(t["composer"]), 4),
        "bridge_ms": round(median(t["bridge"]), 4),
        "torchrl_ms": round(median(t["torchrl"]), 4),
        "raw_ms_min": round(min(t["raw"]), 4),
        "torchrl_ms_min": round(min(t["torchrl"]), 4),
        "physics_over_raw": round(paired_ratio(t["physics"], t["raw"]), 3),
        "composer_over_physics": round(paired_ratio(t["composer"], t["physics"]), 3),
        "bridge_over_composer": round(paired_ratio(t["bridge"], t["composer"]), 3),
        "torchrl_over_bridge": round(paired_ratio(t["torchrl"], t["bridge"]), 3),
        "torchrl_over_raw": round(paired_ratio(t["torchrl"], t["raw"]), 3),
        "torchrl_over_raw_min": round(min(t["torchrl"]) / min(t["raw"]), 3),
        "target_torchrl_over_raw": 1.05,
        "max_trajectory_gap": layers.max_trajectory_gap(),
        "blocks_with_episode_end": layers.blocks_with_episode_end,
    }
    return figure, layers


def sense_figure(body: str, senses: Sequence[str], steps: int, reps: int, seed: int = 0,
                 task: str | None = None) -> dict:
    configs = {"none": [], **{s: [s] for s in senses}, "all": list(senses)}
    layers = {name: Layers(build_env(body, on, seed, task), steps, seed) for name, on in configs.items()}
    blocks = {}
    for name, lay in layers.items():
        blocks[("step", name)] = lay.torchrl
        blocks[("observe", name)] = lay.observe
    times = interleaved(blocks, reps)
    t = {k: ms(v, steps) for k, v in times.items()}

    def extra(kind: str, name: str) -> float:
        return round(median([a - b for a, b in zip(t[kind, name], t[kind, "none"], strict=True)]), 4)

    def row(name: str) -> dict:
        return {"step_ms": round(median(t["step", name]), 4), "step_extra_ms": extra("step", name),
                "observe_ms": round(median(t["observe", name]), 4), "observe_extra_ms": extra("observe", name)}

    per_sense = {s: {"dim": int(layers[s].env.observation_spec["observation", s].shape.numel()), **row(s)}
                 for s in senses}
    for lay in layers.values():
        lay.env.close()
    return {
        "figure": "sense_cost",
        "clock": _clock[0],
        "body": body,
        "task": task or default_task(body),
        "steps": steps,
        "reps": reps,
        "stat": ("median over interleaved repetitions; *_extra_ms: median of per-repetition (config - none); "
                 "step: torchrl layer, observe: observation path alone (no physics)"),
        "none": row("none"),
        "all": row("all"),
        "senses": per_sense,
    }


def profile_figure(layers: "Layers", top: int, task: str) -> dict:
    """cProfile of the torchrl layer: self time per package and the ``top`` functions of most self time."""
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    layers.torchrl(profiler)
    stats = pstats.Stats(profiler).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    total = sum(v[2] for v in stats.values())
    by_package: dict[str, float] = {}
    rows = []
    for (file, line, name), (_, calls, tottime, cumtime, _) in stats.items():
        package = _package(file, name)
        by_package[package] = by_package.get(package, 0.0) + tottime
        rows.append((tottime, calls, cumtime, f"{_short(file)}:{line}({name})"))
    rows.sort(reverse=True)
    steps = layers.steps
    return {
        "figure": "env_step_profile",
        "body": layers.env.composer_env.task.walker.body,
        "task": task,
        "layer": "torchrl",
        "steps": steps,
        "profiled_ms_per_step": round(1e3 * total / steps, 4),
        "self_ms_per_step_by_package": {k: round(1e3 * v / steps, 4)
                                        for k, v in sorted(by_package.items(), key=lambda kv: -kv[1])},
        "top_self_time": [{"function": f, "calls_per_step": round(c / steps, 2),
                           "self_ms_per_step": round(1e3 * t / steps, 4), "cum_ms_per_step": round(1e3 * cum / steps, 4)}
                          for t, c, cum, f in rows[:top]],
    }


def parts_figure(layers: "Layers", task_name: str, calls: int = 200, reps: int = 5) -> dict:
    """Microseconds of each piece of Python work in a control step, timed alone on the env's live state
    (``calls`` calls per repetition, the fastest of ``reps``; this thread's CPU time).

    ``task_before_step`` / ``task_after_step`` / ``task_reward``: the task's hooks (``after_step`` includes
    the fault check and the termination test); ``step_outcome``: the bridge's reading of a timestep (with
    ``success``); ``observation_updater``: composer's schedule, one update per substep and the read-out;
    ``conversion``: the bridge's observation tensordict (its reset form, without reward and done).
    """
    from sms.envs.tasks.base import step_outcome

    cenv, env = layers.cenv, layers.env
    task, physics, rng = cenv.task, cenv.physics, cenv.random_state
    updater = cenv._observation_updater
    layers.snapshot.restore(layers.model, layers.data)
    action = layers.actions[0]
    timestep = cenv.step(action)
    observation = updater.get_observation()
    substeps = task.physics_steps_per_control_step

    def observe():
        updater.prepare_for_next_control_step()
        for _ in range(substeps):
            updater.update()
        return updater.get_observation()

    pieces = {
        "task_before_step": lambda: task.before_step(physics, action, rng),
        "task_after_step": lambda: task.after_step(physics, rng),
        "task_reward": lambda: task.get_reward(physics),
        "step_outcome": lambda: step_outcome(task, timestep, physics),
        "observation_updater": observe,
        "conversion": lambda: env._observation_td(observation, False),
    }
    us = {}
    for name, fn in pieces.items():
        fn()
        best = float("inf")
        for _ in range(reps):
            t0 = time.thread_time()
            for _ in range(calls):
                fn()
            best = min(best, (time.thread_time() - t0) / calls)
        us[name] = round(1e6 * best, 2)
    return {"figure": "env_step_parts", "body": task.walker.body, "task": task_name, "calls": calls, "reps": reps,
            "stat": "fastest of reps, us per call, thread CPU time", "us": us, "total_us": round(sum(us.values()), 2)}


def _package(file: str, name: str) -> str:
    if file == "~":  # a builtin: name like "<built-in method mujoco._functions.mj_step>"
        for pkg in ("mujoco", "torch", "numpy"):
            if pkg in name:
                return f"{pkg} (native)"
        return "python builtins"
    path = file.replace(os.sep, "/")
    for pkg in ("dm_control", "torchrl", "tensordict", "torch", "numpy", "mujoco", "dm_env", "sms", "bench"):
        if f"/{pkg}/" in path:
            return pkg
    return "other python"


def _short(file: str) -> str:
    parts = file.replace(os.sep, "/").split("/")
    return "/".join(parts[-3:])


def main(argv: Sequence[str] | None = None) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=None, choices=TASKS,
                   help="reach, walk or passive (default: reach on myoarm_r, passive on the other bodies)")
    p.add_argument("--body", default=None, choices=BODIES,
                   help="default: myoarm_r, or sms_human with --task walk/passive")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed block")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--senses", default=None,
                   help="comma-separated senses of the per-sense figure (default: every one the body offers)")
    p.add_argument("--no-senses", action="store_true", help="skip the per-sense figure")
    p.add_argument("--parts", action="store_true",
                   help="also time each piece of Python work of a step alone (env_step_parts, us)")
    p.add_argument("--clock", default="cpu", choices=tuple(CLOCKS),
                   help="cpu: this thread's CPU time (default; robust on a shared machine), wall: perf_counter")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="also profile the torchrl layer and list the N functions of most self time")
    args = p.parse_args(argv)
    if args.body is None:
        args.body = DEFAULT_BODY[args.task or "reach"]
    if args.task is None:
        args.task = default_task(args.body)

    import torch

    import sms  # noqa: F401 - native library load order (sms/_preload.py)

    torch.set_num_threads(1)
    set_clock(args.clock)
    figure, layers = overhead_figure(args.body, args.steps, args.reps, args.seed, args.task)
    print(json.dumps(figure), flush=True)
    if args.profile:
        print(json.dumps(profile_figure(layers, args.profile, args.task)), flush=True)
    if args.parts:
        print(json.dumps(parts_figure(layers, args.task)), flush=True)
    layers.env.close()
    if not args.no_senses:
        senses = figure["senses"] if args.senses is None else [s for s in args.senses.split(",") if s]
        missing = sorted(set(senses) - set(figure["senses"]))
        if missing:
            p.error(f"{args.body} does not offer {missing}; it offers {', '.join(figure['senses'])}")
        print(json.dumps(sense_figure(args.body, senses, args.steps, args.reps, args.seed, args.task)), flush=True)


if __name__ == "__main__":
    main()
