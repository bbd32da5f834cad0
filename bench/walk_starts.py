"""How long a walk policy lasts from each kind of start: the gait initiation, and the clip at random phases.

    python -m bench.walk_starts [--entry walk/progress3] [--episodes 10] [--threads 1]

Loads a zoo entry (its config, weights and stage, as ``python -m sms.evaluate zoo=...`` does) and runs its
deterministic policy for ``--episodes`` episodes from each start:

* ``gait_initiation``: the stage as the entry was trained (if its stage walks out of the stance);
* ``clip``: a uniformly random phase of the clip with the clip's joint and pelvis velocities (reference state
  initialisation, ``gait_initiation=false``), the static activation of the start pose;
* ``clip_pelvis_velocity``: the same with the joints still (KINESIS's start: only the pelvis moves);
* ``clip_still``: the same with no velocity at all;
* ``clip_reference_activation``: the clip's velocities, the start lowered onto the floor and its activations
  solved against the reference's acceleration (``reference_activation``).

The two velocity variants have no switch of their own: this bench zeroes the velocities at the end of each
episode's initialisation (a wrapper of ``Walk.initialize_episode`` for the run), before the first observation.
One JSON line (``walk_starts``): per start, mean episode length (steps), return and how the episodes ended.
"""
from __future__ import annotations

import argparse
import contextlib
import json

import numpy as np


@contextlib.contextmanager
def _velocities(kind: str):
    """``Walk.initialize_episode`` followed by zeroing the joints' velocities (``pelvis``) or every velocity
    (``none``) of a start from the clip; ``full`` changes nothing."""
    from sms.envs.tasks.walk import Walk

    original = Walk.initialize_episode

    def initialize_episode(self, physics, random_state):
        original(self, physics, random_state)
        if kind == "full" or self.switches.get("gait_initiation"):
            return
        walker = self._walker
        physics.bind([walker.joints[i] for i in self._all_joint_idx]).qvel = 0.0
        if kind == "none" and walker.is_free:
            walker.set_velocity(physics, velocity=np.zeros(3), angular_velocity=np.zeros(3))
        physics.forward()

    Walk.initialize_episode = initialize_episode
    try:
        yield
    finally:
        Walk.initialize_episode = original


#: start name -> (switches changed on the entry's stage, velocities kept)
STARTS = {
    "gait_initiation": ({}, "full"),
    "clip": ({"gait_initiation": False}, "full"),
    "clip_pelvis_velocity": ({"gait_initiation": False}, "pelvis"),
    "clip_still": ({"gait_initiation": False}, "none"),
    "clip_reference_activation": ({"gait_initiation": False, "reference_activation": True}, "full"),
}


def measure(entry: str, episodes: int) -> dict:
    import sms  # noqa: F401  (before dm_control)
    from sms.evaluate import evaluate, load_entry

    _, agent, env = load_entry(entry)
    task = env.task
    switches = dict(task.switches)
    out = {}
    for name, (changed, velocities) in STARTS.items():
        if name == "gait_initiation" and not switches.get("gait_initiation"):
            continue
        task.apply_stage({}, {}, {**switches, **changed})
        with _velocities(velocities):
            r = evaluate(agent.actor, env, episodes=episodes, deterministic=True)
        out[name] = {"length": r["length"], "return": r["return"], "endings": r["endings"]}
    task.apply_stage({}, {}, switches)
    env.close()
    return {"figure": "walk_starts", "entry": entry, "episodes": episodes, "starts": out}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--entry", default="walk/progress3", help="a walk zoo entry")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    print(json.dumps(measure(args.entry, args.episodes)), flush=True)


if __name__ == "__main__":
    main()
