"""Render the README's pictures with the project itself: the ``sms_human`` body and every task at its start.

    MUJOCO_GL=egl python scripts/render_figures.py [--out docs/figures] [--only body,reach,...] [--size 640x480]

Writes ``body.png`` (``sms_human`` in its reference pose) and ``task_<name>.png``
for each task of the registry (``reach``, ``walk``, ``manip``, ``bike``): the
task's composer environment at stage 1 on its default body, just after
``reset()``, seen from a third-person free camera.  Rendering is kept cheap
for CPUs: no shadows, reflections or multisampling, tendons (the muscles) drawn
only on the body picture, the eye cameras switched off.  Each picture is written atomically.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import sms  # noqa: E402,F401  (loads triton before Mesa's EGL: see the README's known pitfall)
from sms.registry import cli_error  # noqa: E402

#: camera of each picture: azimuth and elevation in degrees, a zoom factor on the scene's extent, and whether
#: the tendons (muscles) are drawn (on the full body they cost no measurable time for one 640x480 frame)
VIEWS = {
    "body": dict(azimuth=150.0, elevation=-8.0, zoom=0.85, tendons=True),  # the muscles are the point here
    "reach": dict(azimuth=120.0, elevation=-15.0, zoom=1.3),
    "walk": dict(azimuth=150.0, elevation=-12.0, zoom=1.0),
    "manip": dict(azimuth=300.0, elevation=-20.0, zoom=0.9),
    "bike": dict(azimuth=110.0, elevation=-12.0, zoom=0.85),
}
#: the eyes are not needed for a third-person picture (their 224x224 renders and blur cost seconds)
NO_EYES = {"vision_left": {"enabled": False}, "vision_right": {"enabled": False}}


def _scene_option(tendons: bool = False):
    import mujoco
    from dm_control.mujoco import wrapper

    option = wrapper.MjvOption()
    option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = tendons
    return option


def picture(physics, view: dict, size: tuple[int, int], focus=None) -> np.ndarray:
    """An RGB image of everything but the floor, from a free camera (``size`` = width, height)."""
    import mujoco
    from dm_control.mujoco import MovableCamera

    width, height = size
    model = physics.model
    model.vis.quality.offsamples = 0  # before the first render context: no multisampling
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    physics.forward()
    solid = model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
    points = np.asarray(physics.data.geom_xpos)[solid]
    if focus is not None:
        points = np.asarray(focus, dtype=float).reshape(-1, 3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    extent = float(np.max(hi - lo))
    fovy = np.deg2rad(float(model.vis.global_.fovy))
    distance = view["zoom"] * (0.65 * extent / np.tan(fovy / 2) + 0.25)
    camera = MovableCamera(physics, height=height, width=width)
    camera.set_pose(lookat=0.5 * (lo + hi), distance=distance, azimuth=view["azimuth"], elevation=view["elevation"])
    return camera.render(scene_option=_scene_option(view.get("tendons", False)),
                         render_flag_overrides={"shadow": False, "reflection": False})


def body_env(body: str = "sms_human"):
    """The body standing in its reference pose on the floor."""
    from sms.demo import passive_environment

    env = passive_environment(body, seconds=0.02)
    env.reset()
    return env, None


def task_env(task: str):
    """``task``'s environment at stage 1 on its default body, just after ``reset()``; and what the camera frames."""
    from sms.envs.tasks import build_composer_env, get_task

    body = get_task(task).default_body
    env = build_composer_env(task, stage=1, body=body, seed=0, senses=NO_EYES)
    env.reset()
    physics = env.physics
    focus = None
    if task == "reach":  # the arm hangs from a fixed shoulder: frame the arm and the target, not the floor
        walker = env.task.walker
        shoulder = physics.bind(walker.mjcf_model.find("body", "scapula_r")).xpos
        tip = physics.bind(env.task._tip).xpos
        focus = np.stack([shoulder, tip, env.task._target_pos])
    return env, focus


def render(name: str, out: Path, size: tuple[int, int]) -> Path:
    """Render picture ``name`` (``body`` or a task name) into ``out``; returns the PNG's path."""
    from sms.demo import write_png

    env, focus = body_env() if name == "body" else task_env(name)  # (env keeps its physics alive)
    image = picture(env.physics, VIEWS.get(name, VIEWS["body"]), size, focus=focus)
    path = out / ("body.png" if name == "body" else f"task_{name}.png")
    write_png(path, image)
    return path


def names() -> list[str]:
    from sms.envs.tasks import task_names

    return ["body", *task_names()]


def main(argv: list[str] | None = None) -> list[Path]:
    class Parser(argparse.ArgumentParser):
        def error(self, message):
            cli_error(message)

    parser = Parser(prog="scripts/render_figures.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/figures", help="directory of the PNGs (created)")
    parser.add_argument("--only", default=None, help="comma-separated pictures (default: all): " + ", ".join(names()))
    parser.add_argument("--size", default="640x480", help="WIDTHxHEIGHT in pixels")
    args = parser.parse_args(argv)
    valid = names()
    chosen = valid if args.only is None else [n.strip() for n in args.only.split(",") if n.strip()]
    for n in chosen:
        if n not in valid:
            cli_error(f"unknown picture {n!r}; valid choices: {', '.join(valid)}")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
        assert 16 <= width <= 4096 and 16 <= height <= 4096
    except (ValueError, AssertionError):
        cli_error(f"--size must be WIDTHxHEIGHT between 16 and 4096, got {args.size!r}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for n in chosen:
        start = time.perf_counter()
        path = render(n, out, (width, height))
        print(f"{path}  ({path.stat().st_size // 1024} kB, {time.perf_counter() - start:.1f} s)")
        written.append(path)
    return written


if __name__ == "__main__":
    main(sys.argv[1:])
