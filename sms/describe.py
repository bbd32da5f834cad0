"""Describe a body: ``python -m sms.describe body=<name> [xml=PATH]``.

Prints one JSON object: counts (bodies, joints, muscle-tendon units, touch
sensors, cameras), the shape of every sense's observation, and each muscle with
its body region.  ``xml=PATH`` also writes the converted (PyMJCF) MJCF there.
A body is a registered name (see ``sms.envs.body.body_names()``) or the path of
a MuJoCo XML file with muscle actuators.
"""
from __future__ import annotations

import collections
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from sms.registry import cli_error

DEFAULT_BODY = "sms_human"


def describe(body: str) -> tuple[dict[str, Any], Any]:
    """The description of ``body`` and its walker (built on a floor, compiled once)."""
    from dm_control import mjcf

    from sms.envs.arenas import FloorArena
    from sms.envs.senses import SENSES
    from sms.envs.walker import MuscleWalker

    walker = MuscleWalker(body=body)
    arena = FloorArena()
    arena.attach_walker(walker)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    walker.reinitialize_pose(physics)
    model = walker.mjcf_model
    regions = walker.muscle_regions
    counts = {
        "bodies": len(model.find_all("body")),
        "joints": len(walker.joints) + int(walker.is_free),  # with the root free joint, as MuJoCo counts
        "dofs": (len(physics.bind(walker.joints).qvel) if walker.joints else 0) + 6 * int(walker.is_free),
        "muscle_tendon_units": len(walker.actuators),
        "tendons": len(model.find_all("tendon")),
        "touch_sensors": len(walker.touch_sensors),
        "cameras": len(model.find_all("camera")),
    }
    shapes = walker.sense_shapes(physics)
    description = {
        "body": body,
        "free": walker.is_free,
        "counts": counts,
        "senses": {name: {"group": SENSES.get(name).group, "shape": list(shape)} for name, shape in shapes.items()},
        "regions": dict(collections.Counter(regions)),
        "muscles": [{"name": n, "region": r} for n, r in zip(walker.muscle_names, regions)],
    }
    return description, walker


def main(argv: Sequence[str] | None = None) -> int:
    from sms import cli

    args = cli.parse("sms.describe", argv, (
        cli.common("body", DEFAULT_BODY),
        cli.Key("xml", cli.REQUIRED, "also write the converted (PyMJCF) MJCF of the body to this path")),
        synopsis="[body=<name or XML path>] [xml=PATH]", doc=__doc__)
    from sms.envs.body import BodyError
    from sms.envs.body.convert import write_atomic

    try:
        description, walker = describe(args["body"])
    except BodyError as exc:
        cli_error(str(exc))
    xml = args.get("xml")
    if xml:
        from sms.envs.body import load_body

        try:
            write_atomic(Path(xml), load_body(args["body"]).converted.xml())
        except OSError as exc:
            cli_error(f"cannot write {xml!r}: {exc.strerror or exc}")
        description["xml"] = str(Path(xml))
    print(json.dumps(description))
    return 0


if __name__ == "__main__":
    sys.exit(main())
