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
Target: ``hier / flat <= 1.05``.  ``--profile N`` adds where the time goes: the phases of
an update (loss forward, backward, optimiser steps, target update; interleaved as
above, the first repetition a warm-up) and the N functions that ``hier_a05`` calls more
often than ``flat`` (cProfile's exact counts), ranked by the profiled time of the extra calls.

``--sb3`` (instead of the figures above): ``learner_vs_sb3``, flat sms SAC (K = N, A = 0) against stable-baselines3's
``SAC.train`` (the networks of :mod:`bench.sb3_throughput`, one shared critic features
extractor as sb3 builds it) on a filled buffer, at the default sizes and at tiny ones
(``TINY``: what is left is each framework's fixed cost per update).

One JSON line per figure: ``learner_update`` and, with ``--profile``, ``learner_phases``; with
``--sb3`` only ``learner_vs_sb3``.
"""
from __future__ import annotations

import argparse
import json
from typing import Sequence

from bench.env_overhead import CLOCKS, _clock, clock, interleaved, median, paired_ratio, set_clock

JOINT_SENSES = ("joint_pos", "joint_vel")
MUSCLE_SENSES = ("muscle_length", "muscle_velocity", "muscle_force", "muscle_activation")
PHASES = ("forward", "backward", "optimizers", "target_update")  # of one update, as Agent.update does it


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

        self.phases: list[dict[str, float]] = []  # seconds per phase, one entry per phase_block

    def phase_block(self) -> float:
        """``updates`` updates as :meth:`Agent.update` does them (no clipping), timing each phase."""
        loss, optimizers, updater = self.agent.loss, self.optimizers.values(), self.agent.target_updater
        acc = dict.fromkeys(PHASES, 0.0)
        for _ in range(self.updates):
            batch = self.batch.clone()
            t0 = clock()
            losses = loss(batch)
            t1 = clock()
            total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
            for opt in optimizers:
                opt.zero_grad(set_to_none=True)
            total.backward()
            t2 = clock()
            for opt in optimizers:
                opt.step()
            t3 = clock()
            updater.step()
            t4 = clock()
            for ph, dt in zip(PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                acc[ph] += dt
        self.phases.append(acc)
        return sum(acc.values())

    def block(self) -> float:
        """Seconds of ``updates`` updates (the batch copy made outside the clock, as a sampler would)."""
        total = 0.0
        for _ in range(self.updates):
            batch = self.batch.clone()
            t0 = clock()
            self.agent.update(batch, self.optimizers)
            total += clock() - t0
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
    import torch

    times = interleaved({name: lrn.block for name, lrn in learners.items()}, args.reps)
    t = {k: [1e3 * s / args.updates for s in v] for k, v in times.items()}
    return {
        "figure": "learner_update",
        "units": args.units,
        "groups": args.groups,
        "joints": args.joints,
        "batch": args.batch,
        "updates": args.updates,
        "reps": args.reps,
        "threads": torch.get_num_threads(),
        "clock": _clock[0],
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


def phase_figure(learners: dict, reps: int, top: int) -> dict:
    """Where an update's time goes: its phases per configuration, and what ``hier_a05`` calls more than ``flat``."""
    interleaved({name: lrn.phase_block for name, lrn in learners.items()}, reps)  # each keeps its phase split
    out = {
        "figure": "learner_phases",
        "updates": next(iter(learners.values())).updates,
        "reps": reps,
        "stat": "median over interleaved repetitions of ms per update in each phase",
        "ms": {name: {ph: round(median([1e3 * r[ph] / lrn.updates for r in lrn.phases[1:]]), 3) for ph in PHASES}
               for name, lrn in learners.items()},
    }
    hier, flat = (_calls_per_update(learners[name]) for name in ("hier_a05", "flat"))
    extra = []
    for f, (calls, cum) in hier.items():
        d = calls - flat.get(f, (0.0, 0.0))[0]
        if d > 0:
            extra.append((d * cum / calls, d, f))
    extra.sort(reverse=True)
    out["extra_calls_hier_a05_vs_flat"] = {
        "stat": "calls per update that hier_a05 makes beyond flat, ranked by their profiled cumulative ms",
        "top": [{"function": f, "extra_calls": round(d, 1), "est_ms": round(1e3 * est, 3)} for est, d, f in extra[:top]],
    }
    return out


def _calls_per_update(learner: "Learner") -> dict[str, tuple[float, float]]:
    """cProfile of one update: function -> (calls, cumulative seconds); the counts are exact."""
    import cProfile
    import pstats

    from bench.env_overhead import _short

    updates, learner.updates = learner.updates, 1
    profiler = cProfile.Profile()
    profiler.enable()
    learner.block()
    profiler.disable()
    learner.updates = updates
    return {f"{_short(file)}:{line}({fn})": (float(v[1]), v[3]) for (file, line, fn), v in pstats.Stats(profiler).stats.items()}


# ------------------------------------------------------------------ stable-baselines3
TINY = {"critic_hidden": [8, 8], "trunk_size": 8, "encoder_hidden": [4], "encoder_out": 4}  # overhead probe


def sb3_model(n_units: int, n_joints: int, batch: int, sizes: dict, seed: int = 0):
    """stable-baselines3's ``SAC`` with sms's network structure (:mod:`bench.sb3_throughput`), its replay
    buffer filled with ``4 * batch`` random transitions of observations laid out like :func:`observation_spec`."""
    import gymnasium
    import numpy as np
    from stable_baselines3 import SAC

    from bench.sb3_throughput import sense_encoders_class

    shapes = {**{k: (n_joints,) for k in JOINT_SENSES}, **{k: (n_units,) for k in MUSCLE_SENSES}, "target": (3,)}

    class Spaces(gymnasium.Env):  # spaces only: the learner is timed on a filled buffer, never stepped
        observation_space = gymnasium.spaces.Dict(
            {k: gymnasium.spaces.Box(-np.inf, np.inf, s, np.float32) for k, s in shapes.items()})
        action_space = gymnasium.spaces.Box(0.0, 1.0, (n_units,), np.float32)

        def reset(self, *, seed=None, options=None):
            return {k: np.zeros(s, np.float32) for k, s in shapes.items()}, {}

        def step(self, action):
            return self.reset()[0], 0.0, False, False, {}

    hidden, trunk = sizes.get("encoder_hidden", [64])[0], [sizes.get("trunk_size", 256)] * 2
    model = SAC("MultiInputPolicy", Spaces(), learning_rate=3e-4, buffer_size=4 * batch, learning_starts=0,
                batch_size=batch, tau=0.005, gamma=0.99, ent_coef="auto_1.0", device="cpu", seed=seed, verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=trunk, qf=list(sizes.get("critic_hidden", [256, 256]))),
                                   n_critics=2, features_extractor_class=sense_encoders_class(),
                                   features_extractor_kwargs=dict(hidden=hidden, out=sizes.get("encoder_out", 64)),
                                   share_features_extractor=False))
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, []))  # train() records its losses: a logger that writes nowhere
    rng = np.random.default_rng(seed)
    for _ in range(4 * batch):
        obs = {k: rng.standard_normal((1, *s)).astype(np.float32) for k, s in shapes.items()}
        nxt = {k: rng.standard_normal((1, *s)).astype(np.float32) for k, s in shapes.items()}
        model.replay_buffer.add(obs, nxt, rng.uniform(0, 1, (1, n_units)).astype(np.float32),
                                rng.standard_normal(1).astype(np.float32), np.zeros(1), [{}])
    return model


class SB3Learner:
    def __init__(self, model, batch: int, updates: int):
        self.model, self.batch, self.updates = model, batch, updates

    def block(self) -> float:
        t0 = clock()
        self.model.train(gradient_steps=self.updates, batch_size=self.batch)
        return clock() - t0


def sb3_figure(args) -> dict:
    """One update of flat sms SAC against stable-baselines3's ``SAC.train`` at the same sizes, and at tiny
    sizes (``TINY``: the compute is negligible, what is left is each framework's fixed cost per update)."""
    import torch

    from sms.modules import AgentConfig, make_agent

    spec = observation_spec(args.units, args.joints)
    blocks = {}
    for name, sizes in (("", {}), ("tiny_", TINY)):
        torch.manual_seed(args.seed)
        agent = make_agent(spec, args.units, block_index(args.units, args.units), AgentConfig(**sizes))
        blocks[f"{name}sms_flat"] = Learner(agent, replay_batch(spec, args.units, args.units, args.batch, args.seed),
                                            args.updates).block
        blocks[f"{name}sb3"] = SB3Learner(sb3_model(args.units, args.joints, args.batch, sizes, args.seed),
                                          args.batch, args.updates).block
    times = interleaved(blocks, args.reps)
    t = {k: [1e3 * s / args.updates for s in v] for k, v in times.items()}
    return {
        "figure": "learner_vs_sb3",
        "units": args.units, "joints": args.joints, "batch": args.batch, "updates": args.updates, "reps": args.reps,
        "threads": torch.get_num_threads(), "clock": _clock[0], "tiny_sizes": TINY,
        "stat": "median over interleaved repetitions of ms per update; ratios: median of per-repetition ratios",
        "ms": {k: round(median(v), 3) for k, v in t.items()},
        "sms_flat_over_sb3": round(paired_ratio(t["sms_flat"], t["sb3"]), 3),
        "tiny_sms_flat_over_sb3": round(paired_ratio(t["tiny_sms_flat"], t["tiny_sb3"]), 3),
    }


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
                   help="also time the phases of an update and list N functions hier_a05 calls more than flat")
    p.add_argument("--clock", default="cpu", choices=tuple(CLOCKS),
                   help="cpu: this thread's CPU time (default; one torch thread), wall: perf_counter")
    p.add_argument("--sb3", action="store_true",
                   help="instead: flat sms SAC against stable-baselines3's SAC.train (same and tiny sizes)")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    set_clock(args.clock if args.threads == 1 else "wall")  # a thread's CPU time misses the other threads' work
    if args.sb3:
        print(json.dumps(sb3_figure(args)), flush=True)
        return
    learners = build_learners(args.units, args.groups, args.joints, args.batch, args.updates, args.seed)
    print(json.dumps(update_figure(learners, args)), flush=True)
    if args.profile:
        print(json.dumps(phase_figure(learners, args.reps, args.profile)), flush=True)


if __name__ == "__main__":
    main()
