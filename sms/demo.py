"""A passive look at a body: ``python -m sms.demo [body=sms_human] [out=PATH] [seconds=1]``.

Builds a composer environment over the walker on the floor, simulates
``seconds`` with zero excitation, prints one JSON object (the body's
description, as ``python -m sms.describe`` prints it, plus what the simulation
did) and writes a PNG of the body from a third-person free camera: in the
reference pose at the start (left) and at the end (right).
"""
from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

import sms.envs  # noqa: F401  (first: dm_control's composer without the warning filter it sets; sms/_preload.py)
from dm_control import composer  # noqa: E402
from sms.registry import cli_error

DEFAULT_OUT = "outputs/demo.png"
CONTROL_TIMESTEP = 0.02  # s
PHYSICS_TIMESTEP = 0.002  # s: 10 substeps per control step
IMAGE_SIZE = (480, 640)  # height, width


def passive_environment(body: str, seconds: float, seed: int = 0):
    """A composer environment where ``body`` stands on the floor with zero excitation."""
    from sms.envs.arenas import FloorArena
    from sms.envs.walker import MuscleWalker

    substeps = int(round(CONTROL_TIMESTEP / PHYSICS_TIMESTEP))
    walker = MuscleWalker(body=body, substeps=substeps)
    arena = FloorArena()
    arena.attach_walker(walker)
    task = PassiveTask(walker, arena)
    return composer.Environment(task, time_limit=seconds, random_state=seed,
                                raise_exception_on_physics_error=False,
                                strip_singleton_obs_buffer_dim=True)


class PassiveTask(composer.Task):
    """Stand in the reference pose and let the body go: no excitation, no reward."""

    def __init__(self, walker, arena, senses=None, control_timestep: float = CONTROL_TIMESTEP):
        """``senses``: names of the senses to switch on (None: the proprioception group)."""
        self._walker, self._arena = walker, arena
        self.set_timesteps(control_timestep=control_timestep, physics_timestep=PHYSICS_TIMESTEP)
        if senses is None:
            walker.observables.enable_group("proprioception")
        else:
            walker.observables.enable_senses(senses)

    @property
    def root_entity(self):
        return self._arena

    @property
    def walker(self):
        return self._walker

    def initialize_episode(self, physics, random_state):
        self._walker.reinitialize_pose(physics, random_state)

    def get_reward(self, physics):
        return 0.0


def picture(physics, walker, size=IMAGE_SIZE) -> np.ndarray:
    """RGB image of ``walker`` from a free camera in front of it, shadows and reflections off."""
    from dm_control.mujoco import MovableCamera

    lookat = physics.bind(walker.root_body).xpos.copy() if walker.root_body is not None else np.zeros(3)
    geoms = physics.bind(walker.mjcf_model.find_all("geom")).xpos
    extent = float(np.ptp(geoms, axis=0).max()) if len(geoms) else 1.0
    lookat = 0.5 * (geoms.min(axis=0) + geoms.max(axis=0)) if len(geoms) else lookat
    camera = MovableCamera(physics, height=size[0], width=size[1])
    camera.set_pose(lookat=lookat, distance=max(1.2, 1.6 * extent), azimuth=150.0, elevation=-15.0)
    return camera.render(render_flag_overrides={"shadow": False, "reflection": False})


def write_png(path: Path, image: np.ndarray) -> None:
    import imageio.v3 as iio

    from sms.envs.body.convert import write_atomic

    buffer = io.BytesIO()
    iio.imwrite(buffer, image, extension=".png")
    write_atomic(path, buffer.getvalue())


def main(argv: Sequence[str] | None = None) -> int:
    from sms import cli

    args = cli.parse("sms.demo", argv, (
        cli.common("body", "sms_human"), cli.common("out", DEFAULT_OUT, help="the PNG written"),
        cli.Key("seconds", 1.0, "simulated seconds with zero excitation", float)),
        synopsis="[body=sms_human] [out=PATH] [seconds=1]", doc=__doc__)
    from sms.describe import describe
    from sms.envs.body import BodyError

    seconds = args["seconds"]
    if not seconds > 0:
        cli_error(f"seconds must be > 0, got {seconds}")
    try:
        description, _ = describe(args["body"])
        env = passive_environment(args["body"], seconds)
    except BodyError as exc:
        cli_error(str(exc))
    walker = env.task.walker
    zeros = np.zeros(env.action_spec().shape)
    start = time.perf_counter()
    timestep, steps = env.reset(), 0
    first = picture(env.physics, walker)
    while not timestep.last():
        timestep = env.step(zeros)
        steps += 1
    wall = time.perf_counter() - start
    physics = env.physics
    root_height = float(physics.bind(walker.root_body).xpos[2]) if walker.root_body is not None else None
    out = Path(args["out"])
    try:
        write_png(out, np.concatenate([first, picture(physics, walker)], axis=1))
    except OSError as exc:
        cli_error(f"cannot write {str(out)!r}: {exc.strerror or exc}")
    description["demo"] = {
        "seconds": round(physics.data.time, 6),
        "control_steps": steps,
        "wall_seconds": round(wall, 3),
        "root_height": root_height,
        "picture": str(out),
    }
    print(json.dumps(description))
    return 0


if __name__ == "__main__":
    sys.exit(main())
