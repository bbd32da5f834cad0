"""What does the hierarchy cost the learner?

    python -m bench.learner [--units 63] [--groups 45] [--batch 256] [--updates 50] [--reps 5] [--threads 1]
                            [--profile 0]

One SAC update (``Agent.update``: the losses, one backward, the Adam steps of actor,
critics and temperatures, the soft target update) on a fixed replay batch, for

* ``hier_a0``: the hierarchical agent with K = ``--groups`` groups, amplitude A = 0;
* ``hier_a05``: the same agent at A = 0.5 (both heads sampled and entropy-regularised);
* ``flat``: the same agent class with K = N (grouping ``none``), A = 0: flat SAC;
* ``torchrl_sac``: TorchRL's own ``SACLoss`` on the networks of a flat agent
  (:func:`sms.modules.reference.flat_sac_reference`), updated the same way.

Networks have the default :class:`sms.modules.AgentConfig` sizes; the observations
are laid out like ``reach`` (joint angles and velocities of ``--joints`` joints, the
four muscle senses of N units, a 3-d target).  Configurations run in interleaved
repetitions (the order rotates); figures are medians over repetitions of ms per
update, ratios the median of per-repetition ratios (``*_min``: fastest repetition).
Target: ``hier / flat <= 1.05``.  ``--profile N`` adds cProfile's view of one block of
``hier_a05`` and ``flat`` updates (self time per package, top N functions, and the N
functions whose self time differs most between the two).

One JSON line per figure: ``learner_update`` and, with ``--profile``, ``learner_profile``.
"""
from __future__ import annotations

import argparse
import json
import time
from typing import Sequence

from bench.env_overhead import interleaved, median, paired_ratio

JOINT_SENSES = ("joint_pos", "joint_vel")
MUSCLE_SENSES = ("muscle_length", "muscle_velocity", "muscle_force", "muscle_activation")


def observation_spec(n_units: int, n_joints: int):
    from torchrl.data import Composite, Unbounded

    senses = {s: Unbounded((n_joints,)) for s in JOINT_SENSES}
    senses |= {s: Unbounded((n_units,)) for s in MUSCLE_SENSES}
    senses["target"] = Unbounded((3,))
    return Composite(observation=Composite(senses))


def block_index(n_units: int, n_groups: int):
    """Unit -> group in contiguous blocks, every group used (``n_groups <= n_units``)."""
    import torch

    if not 1 <= n_groups <= n_units:
        raise ValueError(f"need 1 <= groups <= units, got {n_groups} groups for {n_units} units")
    return torch.arange(n_units) * n_groups // n_units


def replay_batch(spec, n_units: int, n_groups: int, batch: int, seed: int = 0):
    """A batch as the replay buffer gives it: observations, the three actions, next observations, reward, done."""
    import torch
    from tensordict import TensorDict

    torch.manual_seed(seed)
    data = spec.rand((batch,))
    data["action"] = TensorDict(excitation=torch.rand(batch, n_units), group=torch.rand(batch, n_groups),
                                unit=2 * torch.rand(batch, n_units) - 1, batch_size=[batch])
    nxt = spec.rand((batch,))
    nxt.update({"reward": torch.randn(batch, 1), "done": torch.zeros(batch, 1, dtype=torch.bool),
                "terminated": torch.zeros(batch, 1, dtype=torch.bool)})
    data["next"] = nxt
    return data


class Learner:
    """One configuration: an :class:`~sms.modules.Agent` (or a stand-in around a ``SACLoss``) and its optimisers."""

    def __init__(self, agent, batch, updates: int):
        self.agent, self.batch, self.updates = agent, batch, updates
        self.optimizers = agent.optimizers()
        self.n_params = sum(p.numel() for opt in self.optimizers.values()
                            for g in opt.param_groups for p in g["params"])

    def block(self) -> float:
        """Seconds of ``updates`` updates (the batch copy made outside the clock, as a sampler would)."""
        total = 0.0
        for _ in range(self.updates):
            batch = self.batch.clone()
            t0 = time.perf_counter()
            self.agent.update(batch, self.optimizers)
            total += time.perf_counter() - t0
        return total


def build_learners(n_units: int, n_groups: int, n_joints: int, batch: int, updates: int, seed: int = 0):
    import torch

    from sms.modules import Agent, AgentConfig, make_agent
    from sms.modules.reference import flat_sac_reference

    cfg = AgentConfig()
    spec = observation_spec(n_units, n_joints)

    def agent(groups: int, amplitude: float):
        torch.manual_seed(seed)
        a = make_agent(spec, n_units, block_index(n_units, groups), cfg)
        a.set_refinement_amplitude(amplitude)
        return a

    flat_twin = agent(n_units, 0.0)
    ref, updater = flat_sac_reference(flat_twin)
    # Agent.update / Agent.optimizers only use loss (and its parameter sets) and target_updater
    torchrl_sac = Agent(actor=ref.actor_network, loss=ref, target_updater=updater, refinement=None, config=cfg)
    agents = {
        "hier_a0": (agent(n_groups, 0.0), n_groups),
        "hier_a05": (agent(n_groups, 0.5), n_groups),
        "flat": (agent(n_units, 0.0), n_units),
        "torchrl_sac": (torchrl_sac, n_units),
    }
    return {name: Learner(a, replay_batch(spec, n_units, k, batch, seed), updates) for name, (a, k) in agents.items()}


def update_figure(learners: dict, args) -> dict:
    times = interleaved({name: lrn.block for name, lrn in learners.items()}, args.reps)
    t = {k: [1e3 * s / args.updates for s in v] for k, v in times.items()}
    import torch

    return {
        "figure": "learner_update",
        "units": args.units,
        "groups": args.groups,
        "joints": args.joints,
        "batch": args.batch,
        "updates": args.updates,
        "reps": args.reps,
        "threads": torch.get_num_threads(),
        "stat": "median over interleaved repetitions; ratios: median of per-repetition ratios; *_min: fastest",
        "ms": {k: round(median(v), 3) for k, v in t.items()},
        "ms_min": {k: round(min(v), 3) for k, v in t.items()},
        "params": {k: lrn.n_params for k, lrn in learners.items()},
        "hier_a0_over_flat": round(paired_ratio(t["hier_a0"], t["flat"]), 3),
        "hier_a05_over_flat": round(paired_ratio(t["hier_a05"], t["flat"]), 3),
        "flat_over_torchrl_sac": round(paired_ratio(t["flat"], t["torchrl_sac"]), 3),
        "hier_a0_over_torchrl_sac": round(paired_ratio(t["hier_a0"], t["torchrl_sac"]), 3),
        "hier_a05_over_torchrl_sac": round(paired_ratio(t["hier_a05"], t["torchrl_sac"]), 3),
        "hier_a0_over_flat_min": round(min(t["hier_a0"]) / min(t["flat"]), 3),
        "hier_a05_over_flat_min": round(min(t["hier_a05"]) / min(t["flat"]), 3),
        "target_hier_over_flat": 1.05,
    }


def profile_figure(learners: dict, names: Sequence[str], top: int) -> dict:
    import cProfile
    import pstats

    from bench.env_overhead import _package, _short

    out = {"figure": "learner_profile", "updates": None, "configs": {}}
    self_ms: dict[str, dict[str, float]] = {}
    for name in names:
        lrn = learners[name]
        profiler = cProfile.Profile()
        profiler.enable()
        lrn.block()
        profiler.disable()
        stats = pstats.Stats(profiler).stats
        n = lrn.updates
        by_package: dict[str, float] = {}
        rows = []
        for (file, line, fn), (_, calls, tottime, cumtime, _) in stats.items():
            pkg = _package(file, fn)
            by_package[pkg] = by_package.get(pkg, 0.0) + tottime
            rows.append((tottime, calls, cumtime, f"{_short(file)}:{line}({fn})"))
        rows.sort(reverse=True)
        self_ms[name] = {f: 1e3 * tt / n for tt, _, _, f in rows}
        out["updates"] = n
        out["configs"][name] = {
            "profiled_ms_per_update": round(1e3 * sum(v[2] for v in stats.values()) / n, 3),
            "self_ms_per_update_by_package": {k: round(1e3 * v / n, 3)
                                              for k, v in sorted(by_package.items(), key=lambda kv: -kv[1])},
            "top_self_time": [{"function": f, "calls_per_update": round(c / n, 1),
                               "self_ms": round(1e3 * tt / n, 3), "cum_ms": round(1e3 * cum / n, 3)}
                              for tt, c, cum, f in rows[:top]],
        }
    first, second = names[0], names[1]
    diff = {f: self_ms[first].get(f, 0.0) - self_ms[second].get(f, 0.0) for f in {*self_ms[first], *self_ms[second]}}
    out[f"largest_self_ms_{first}_minus_{second}"] = [
        {"function": f, "ms": round(d, 3)} for f, d in sorted(diff.items(), key=lambda kv: -abs(kv[1]))[:top]
    ]
    return out


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--units", type=int, default=63, help="N, muscle-tendon units (myoarm_r: 63)")
    p.add_argument("--groups", type=int, default=45, help="K, groups of the hierarchical agent")
    p.add_argument("--joints", type=int, default=38, help="joint dimensions of the observations (myoarm_r: 38)")
    p.add_argument("--batch", type=int, default=256, help="transitions per update")
    p.add_argument("--updates", type=int, default=50, help="updates per timed block")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="also profile hier_a05 and flat and list the N functions of most self time")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    learners = build_learners(args.units, args.groups, args.joints, args.batch, args.updates, args.seed)
    print(json.dumps(update_figure(learners, args)), flush=True)
    if args.profile:
        print(json.dumps(profile_figure(learners, ["hier_a05", "flat"], args.profile)), flush=True)


if __name__ == "__main__":
    main()
