"""Kinematic replay of a task's motion reference: the sanity check of the whole measurement chain.

    python -m sms.evaluate task=walk policy=reference [episodes=3] [stage=2] [out=DIR] [video=PATH|none]
        [task.options.cadence_scale=1.22]

At every control step the physics is set to the reference frame (joint angles,
pelvis pose, velocities) and forwarded (no integration: contacts and touch
sensors are computed for the pose), then the task records what it records for
a trained policy.  The measured speed and cycle must be the clip's and the
tracking errors about zero.  ``task.options.NAME=VALUE`` builds the task with
that option (the value parsed as every command-line value is, :mod:`sms.cli`: ``1.22`` is a number).  Prints one JSON object and writes
``metrics.json``, the task's figures and ``episode.mp4`` (the first episode; ``video=`` as
for a trained policy) into ``out`` (default ``runs/<task>/reference``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sms import compat
from sms.registry import cli_error


def replay_reference(task: str = "walk", episodes: int = 1, stage: int | None = None, body: str | None = None,
                     seed: int = 0, out_dir: Path | None = None, frames: list | None = None,
                     duration: float | None = None, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Replay the reference of ``task`` kinematically for ``episodes`` episodes of its time limit.

    ``options``: the task's build options (e.g. ``{"cadence_scale": 1.22}`` for ``walk``)."""
    from sms.envs.tasks import build_composer_env, get_task
    from sms.curricula import load_curriculum

    get_task(task)
    if stage is None:  # the first stage in which the clip plays at real time (not a stance, nor walks out of one)
        cur = load_curriculum(task)
        stage = next((i + 1 for i, s in enumerate(cur.stages) if s.constraints.get("playback", 1.0) == 1.0
                      and not (s.switches.get("quiet_stance") or s.switches.get("gait_initiation"))), 1)
    env = build_composer_env(task, stage=stage, body=body, seed=seed, **(options or {}))
    t_task = env.task
    from sms.evaluation import evaluator_for

    evaluator = evaluator_for(task)
    if not hasattr(t_task, "set_reference_state") or evaluator is None:
        cli_error(f"task {task!r} has no motion reference to replay (policy=reference needs e.g. walk)")
    dt = t_task.control_timestep
    n_steps = int(round((duration or compat.time_limit(env)) / dt))
    records, terms = [], {k: 0.0 for k in t_task.reward_terms}
    for ep in range(episodes):
        env.reset()
        physics = env.physics  # composer may rebuild the physics at a reset
        t0 = t_task.reference_time
        rec = []
        for k in range(1, n_steps + 1):
            t_task.replay_to(physics, t0 + k * dt)
            rec.append(evaluator.record(t_task, physics))
            for name, fn in t_task.reward_terms.items():
                terms[name] += float(fn(t_task, physics))
            if frames is not None and ep == 0:
                frames.append(_render(env, t_task))
        records.append(rec)
    result = {"policy": "reference", "task": task, "stage": stage, "episodes": episodes, "control_timestep": dt,
              "reward_terms": {k: v / max(1, episodes * n_steps) for k, v in terms.items()},
              "task_metrics": evaluator.metrics(t_task, records, out_dir)}
    env.close()
    return result


def _render(env, task) -> np.ndarray:
    """A side view that follows the pelvis."""
    from dm_control.mujoco.engine import MovableCamera

    physics = env.physics
    cam = MovableCamera(physics, height=240, width=320)
    pelvis = np.array(physics.bind(task.pelvis_body).xpos)
    cam.set_pose(lookat=[pelvis[0], pelvis[1], 0.9], distance=3.0, azimuth=90.0, elevation=-10.0)
    return cam.render()


def main_reference(task: str, episodes: int = 1, stage: int | None = None, out: str | Path | None = None,
                   video: str | Path | None = None, options: dict[str, Any] | None = None,
                   body: str | None = None) -> None:
    """``python -m sms.evaluate task=... policy=reference``: replay, then write ``metrics.json`` (and the
    task's figures) into ``out`` (default ``runs/<task>/reference``) and the first episode's video to
    ``video`` (None: no video; ``sms.evaluate`` checks the path and defaults it to ``out/episode.mp4``),
    on ``body`` (None: the task's default); ``options``: the task's build options, values parsed (the command
    line's Hydra grammar)."""
    from sms.envs.reference import ReferenceError
    from sms.evaluation import write_metrics
    from sms.registry import UnknownOptionError

    out_dir = Path(out) if out else Path("runs") / task / "reference"
    frames: list | None = [] if video is not None else None
    opts = dict(options or {})
    taken = sorted(set(opts) & {"body", "stage", "seed"})
    if taken:
        cli_error(f"task.options.{taken[0]} is not a task option (body=NAME and stage=N are arguments of "
                  "their own; the replay's seed is 0)")
    try:
        result = replay_reference(task, episodes=episodes, stage=stage, body=body, out_dir=out_dir, frames=frames,
                                  options=opts)
    except (ReferenceError, UnknownOptionError) as exc:
        cli_error(str(exc))
    except TypeError as exc:  # an option the task's builder does not take; any other TypeError is a bug
        if "unexpected keyword argument" not in str(exc):
            raise
        cli_error(f"task {task!r} has no option {str(exc).split('argument')[-1].strip()}")
    except ValueError as exc:
        cli_error(str(exc).splitlines()[0])
    if frames:
        from sms.evaluation.video import write_video

        result["video"] = str(write_video(video, frames, fps=int(round(1 / result["control_timestep"]))))
    write_metrics(result, out_dir)
