"""What does the hierarchy cost the learner?

    python -m bench.learner [--units 63] [--groups 45] [--batch 128] [--updates 50] [--reps 5] [--threads 1]
                            [--layouts default,per_sense,...] [--profile 0]

One SAC update (``Agent.update``: the losses, one backward, the Adam steps of actor,
critics and temperatures, the soft target update) on a fixed replay batch, for

* ``hier_a0``: the hierarchical agent with K = ``--groups`` groups, amplitude A = 0;
* ``hier_a05``: the same agent at A = 0.5 (both heads sampled and entropy-regularised);
* ``flat``: the same agent class with K = N (grouping ``none``), A = 0: flat SAC;
* ``torchrl_sac``: TorchRL's own ``SACLoss`` on the networks of a flat agent
  (:func:`sms.modules.reference.flat_sac_reference`), updated the same way;
* ``hier_a0_critic_only``: ``hier_a0``'s update in the critic-only phase (``optim.actor_delay_frames``:
  ``Agent.update(critic_only=True)``, the critics' loss alone); ``critic_only_over_hier_a0`` is its ratio.

Networks have the default :class:`sms.config.ModelConfig` sizes; the observations
are laid out like ``reach`` (joint angles and velocities of ``--joints`` joints, the
four muscle senses of N units, a 3-d target).  Configurations run in interleaved
repetitions (the order rotates); figures are medians over repetitions of ms per
update, ratios the median of per-repetition ratios (``*_min``: fastest repetition).
Target: ``hier / flat <= 1.05``.

``learner_floor``: for each encoder layout of ``--layouts`` (:data:`LAYOUTS`: ``default`` is the
layout ``python -m sms.train`` selects by default; ``per_sense`` the per-sense encoders of before),
sms's update against a *plain-PyTorch floor* of the same networks and the same SAC update
(:class:`PlainSAC`: plain modules and tensors, no tensordict or TorchRL, built with exactly
the agent's parameter count, and equal to its loss given its weights): ``<layout>_floor``
computes it as sms's loss does (stacked twin critics, the critics' encoding of ``s`` shared by
the TD and the actor loss), ``<layout>_floor_loop`` as stable-baselines3 and CleanRL write it
(a loop over the critics, each call encoding again).  ``sms_over_floor`` is the ratio to the
first; target ``<= 1.2``.  Both run at A = 0 with K = ``--groups``, interleaved with the rest.

``--profile N`` adds where the time goes: the phases of
an update (loss forward, backward, optimiser steps, target update; interleaved as
above, the first repetition a warm-up) and the N functions that ``hier_a05`` calls more
often than ``flat`` (cProfile's exact counts), ranked by the profiled time of the extra calls.

``--sb3`` (instead of the figures above): ``learner_vs_sb3``, flat sms SAC (K = N, A = 0) against stable-baselines3's
``SAC.train`` (the networks of :mod:`bench.sb3_throughput`, one shared critic features
extractor as sb3 builds it) on a filled buffer, at the default sizes and at tiny ones
(``TINY``: what is left is each framework's fixed cost per update).

One JSON line per figure: ``learner_update``, ``learner_floor`` and, with ``--profile``,
``learner_phases``; with ``--sb3`` only ``learner_vs_sb3``.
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

    def __init__(self, agent, batch, updates: int, critic_only: bool = False):
        self.agent, self.batch, self.updates, self.critic_only = agent, batch, updates, critic_only
        self.optimizers = agent.optimizers()
        self.n_params = sum(p.numel() for opt in self.optimizers.values()
                            for g in opt.param_groups for p in g["params"] if p.requires_grad)

        self.phases: list[dict[str, float]] = []  # seconds per phase, one entry per phase_block

    def phase_block(self) -> float:
        """``updates`` updates as :meth:`Agent.update` does them (no clipping), timing each phase."""
        loss, updater = self.agent.loss, self.agent.target_updater
        optimizers = [o for k, o in self.optimizers.items() if k == "critic" or not self.critic_only]
        acc = dict.fromkeys(PHASES, 0.0)
        for _ in range(self.updates):
            batch = self.batch.clone()
            t0 = clock()
            losses = loss.critic_loss(batch) if self.critic_only else loss(batch)
            t1 = clock()
            total = sum(losses[k] for k in ("loss_actor", "loss_qvalue", "loss_alpha") if k in losses.keys())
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
            self.agent.update(batch, self.optimizers, critic_only=self.critic_only)
            total += clock() - t0
        return total


def build_learners(n_units: int, n_groups: int, n_joints: int, batch: int, updates: int, seed: int = 0):
    import torch

    from sms.config import ModelConfig, with_overrides
    from sms.modules import Agent, make_agent
    from sms.modules.reference import flat_sac_reference

    cfg = with_overrides(ModelConfig(), {"critic.name": "twin_q"})  # (TorchRL's SACLoss has no shared critic encoder)
    spec = observation_spec(n_units, n_joints)

    def agent(groups: int, amplitude: float):
        torch.manual_seed(seed)
        a = make_agent(spec, n_units, block_index(n_units, groups), cfg)
        a.set_refinement_amplitude(amplitude)
        return a

    flat_twin = agent(n_units, 0.0)
    ref, updater = flat_sac_reference(flat_twin)
    # Agent.update / Agent.optimizers only use loss (and its parameter sets) and target_updater
    torchrl_sac = Agent(actor=ref.actor_network, loss=ref, target_updater=updater, refinement=None, config=cfg,
                        refinement_max=0.0, tau=flat_twin.tau)
    agents = {
        "hier_a0": (agent(n_groups, 0.0), n_groups),
        "hier_a05": (agent(n_groups, 0.5), n_groups),
        "flat": (agent(n_units, 0.0), n_units),
        "torchrl_sac": (torchrl_sac, n_units),
    }
    out = {name: Learner(a, replay_batch(spec, n_units, k, batch, seed), updates) for name, (a, k) in agents.items()}
    out["hier_a0_critic_only"] = Learner(agent(n_groups, 0.0), replay_batch(spec, n_units, n_groups, batch, seed),
                                         updates, critic_only=True)
    return out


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
        "critic_only_over_hier_a0": round(paired_ratio(t["hier_a0_critic_only"], t["hier_a0"]), 3),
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


# ------------------------------------------------------------------ the plain-PyTorch floor
#: layouts timed by ``learner_floor``: name -> ``model.*`` overrides of ModelConfig (``default``: the layout that
#: ``python -m sms.train`` composes by default, :func:`hydra_default_layout`)
def _layout(layout: str, hidden: list[int], out: int, critic: str) -> dict:
    return {"encoder.layout": layout, "encoder.hidden_sizes": hidden, "encoder.out_features": out, "critic.name": critic}


LAYOUTS: dict[str, dict] = {
    "default": {},
    "per_sense": _layout("per_sense", [64], 64, "twin_q"),
    "per_sense_shared": _layout("per_sense", [64], 64, "twin_q_shared"),
    "per_sense_fused": _layout("per_sense_fused", [64], 64, "twin_q"),
    "per_sense_fused_shared": _layout("per_sense_fused", [64], 64, "twin_q_shared"),
    "per_sense_fused_shared_1layer": _layout("per_sense_fused", [], 64, "twin_q_shared"),
    "concat256": _layout("concat", [], 256, "twin_q"),
    "concat256_shared": _layout("concat", [], 256, "twin_q_shared"),
    "concat128_shared": _layout("concat", [], 128, "twin_q_shared"),
}


def hydra_default_layout() -> dict:
    """``model.*`` overrides of the encoder layout and critic that sms's Hydra config selects by default
    (``sms/conf/config.yaml``: ``model/encoder``, ``model/critic``); sizes of the rest stay ModelConfig's."""
    from hydra import compose, initialize_config_module

    from sms.config import register_configs

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        model = compose("config").model
    return {"encoder.layout": model.encoder.layout, "encoder.hidden_sizes": list(model.encoder.hidden_sizes),
            "encoder.out_features": int(model.encoder.out_features), "critic.name": model.critic.name}


def layout_config(name: str):
    from sms.config import ModelConfig, with_overrides

    return with_overrides(ModelConfig(), hydra_default_layout() if name == "default" else LAYOUTS[name])


def _floor_modules():
    """The floor's plain torch modules (built on first use: torch is imported inside ``main``)."""
    import math

    import torch
    import torch.nn.functional as F
    from torch import nn

    class Transform(nn.Module):
        """symlog, symlog then a z-score (``standardize``: fixed statistics) or nothing."""

        def __init__(self, kind: str, n: int):
            super().__init__()
            self.kind = kind
            if kind == "standardize":
                self.register_buffer("mean", torch.zeros(n))
                self.register_buffer("std", torch.ones(n))

        def forward(self, x):
            if self.kind == "none":
                return x
            x = torch.sign(x) * torch.log1p(x.abs())
            return x if self.kind == "symlog" else ((x - self.mean) / self.std).clamp(-10.0, 10.0)

    def mlp(n_in, hidden, n_out, final_relu):
        layers, width = [], n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        if n_out is not None:
            layers.append(nn.Linear(width, n_out))
            if final_relu:
                layers.append(nn.ReLU())
            width = n_out
        net = nn.Sequential(*layers)
        net.width = width
        return net

    class Fused(nn.Module):
        """per_sense_fused: the per-sense MLPs as one batched product per layer (the senses zero-padded to the
        widest); with ``e``, E copies stacked (the critics), called with their parameter list."""

        def __init__(self, sizes, transform, hidden, out, e=None):
            super().__init__()
            self.s, self.w, self.e = len(sizes), max(sizes), e
            index, offset = [], 0
            for n in sizes:
                index += list(range(offset, offset + n)) + [sum(sizes)] * (self.w - n)
                offset += n
            self.index = torch.tensor(index)
            self.t = Transform(transform, self.s * self.w)
            self.wb, rows = nn.ParameterList(), self.w
            for o in [*hidden, out]:
                lead = (self.s,) if e is None else (e, self.s)
                self.wb.append(nn.Parameter(torch.randn(*lead, rows, o) * rows ** -0.5))
                self.wb.append(nn.Parameter(torch.zeros(*lead, o)))
                rows = o
            self.width = self.s * out

        def forward(self, xs, params=None):
            params = list(self.wb) if params is None else params
            x = self.t(F.pad(torch.cat(xs, -1), (0, 1)).index_select(-1, self.index))
            b = x.shape[0]
            x = x.view(b, self.s, self.w).transpose(0, 1)  # (S, B, width)
            if self.e is None:
                for i in range(0, len(params), 2):
                    x = torch.relu(torch.baddbmm(params[i + 1].unsqueeze(1), x, params[i]))
                return x.transpose(0, 1).reshape(b, self.width)
            es = self.e * self.s
            x = x.unsqueeze(0).expand(self.e, *x.shape).reshape(es, b, self.w)
            for i in range(0, len(params), 2):
                w = params[i]
                x = torch.relu(torch.baddbmm(params[i + 1].reshape(es, 1, -1), x, w.reshape(es, *w.shape[2:])))
            return x.view(self.e, self.s, b, -1).transpose(1, 2).reshape(self.e, b, self.width)

    class Encoder(nn.Module):
        """per_sense: an MLP per sense, encodings concatenated; concat: one MLP over the concatenated senses;
        per_sense_fused: the per-sense MLPs in one batched product per layer."""

        def __init__(self, layout, sizes, transform, hidden, out):
            super().__init__()
            self.per_sense = layout == "per_sense"
            groups = [[n] for n in sizes] if self.per_sense else [list(sizes)]
            self.t = nn.ModuleList(Transform(transform, sum(g)) for g in groups)
            self.nets = nn.ModuleList(mlp(sum(g), hidden, out, True) for g in groups)
            self.width = out * len(groups)

        def forward(self, xs):
            if self.per_sense:
                return torch.cat([n(t(x)) for n, t, x in zip(self.nets, self.t, xs)], -1)
            return self.nets[0](self.t[0](torch.cat(xs, -1)))

    def make_encoder(layout, sizes, transform, hidden, out):
        return Fused(sizes, transform, hidden, out) if layout == "per_sense_fused" else \
            Encoder(layout, sizes, transform, hidden, out)

    class Actor(nn.Module):
        def __init__(self, enc, trunk, k, n):
            super().__init__()
            self.enc = enc
            self.trunk = mlp(enc.width, trunk, None, False)
            self.group, self.unit = nn.Linear(self.trunk.width, 2 * k), nn.Linear(self.trunk.width, 2 * n)
            self.bias = math.log(math.expm1(1.0 - 0.01))  # softplus(0 + bias) + 0.01 = 1

        def _loc_scale(self, y):
            loc, s = y.chunk(2, -1)
            return loc, (F.softplus(s + self.bias) + 0.01).clamp_min(1e-4)

        def forward(self, xs, unit: bool):
            h = self.trunk(self.enc(xs))
            return self._loc_scale(self.group(h)), (self._loc_scale(self.unit(h)) if unit else None)

    def sample(loc, scale):
        """A tanh-normal draw on [-1, 1] and its log-probability (clipped inside +-1 straight through, as sms)."""
        eps = torch.randn_like(loc)
        u = loc + eps * scale
        lp = -0.5 * eps.square() - scale.log() - 0.5 * math.log(2 * math.pi) \
            - 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        a, lim = torch.tanh(u), 1.0 - torch.finfo(u.dtype).resolution
        return a + (a.clamp(-lim, lim) - a).detach(), lp.sum(-1)

    def stacked_linear(x, w, b, stacked):
        """E linear layers, weights (E, out, in): one product for all E (a shared input: side by side)."""
        e, out, n_in = w.shape
        if not stacked:
            return F.linear(x, w.reshape(e * out, n_in), b.reshape(e * out)).unflatten(-1, (e, out)).movedim(-2, 0)
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))

    class StackedMLP(nn.Module):
        """E MLPs with stacked parameters; ``forward(x, params, stacked)`` with the given parameter list."""

        def __init__(self, e, n_in, hidden, n_out, final_relu):
            super().__init__()
            sizes = [n_in, *hidden, n_out]
            self.wb = nn.ParameterList()  # weight, bias of each layer in turn (nn.Linear's order)
            for a, b in zip(sizes[:-1], sizes[1:]):
                layers = [nn.Linear(a, b) for _ in range(e)]
                self.wb.append(torch.stack([lin.weight.data for lin in layers]))
                self.wb.append(torch.stack([lin.bias.data for lin in layers]))
            self.final_relu = final_relu

        def forward(self, x, params, stacked):
            n = len(self.wb) // 2
            for i in range(n):
                x = stacked_linear(x, params[2 * i], params[2 * i + 1], stacked)
                stacked = True
                if i < n - 1 or self.final_relu:
                    x = torch.relu(x)
            return x

    class StackedCritics(nn.Module):
        """E critics with stacked parameters in one forward, given their parameter list (online, detached or
        target); ``shared``: one encoder (a plain module) and E heads."""

        def __init__(self, e, layout, sizes, transform, hidden, out, head, n, shared):
            super().__init__()
            self.e, self.shared = e, shared
            if shared:
                self.enc = make_encoder(layout, sizes, transform, hidden, out)
                width = self.enc.width
            elif layout == "per_sense_fused":
                self.layout, self.t = layout, nn.ModuleList()
                self.nets = nn.ModuleList([Fused(sizes, transform, hidden, out, e)])
                width = self.nets[0].width
            else:
                self.layout = layout
                groups = [[m] for m in sizes] if layout == "per_sense" else [list(sizes)]
                self.t = nn.ModuleList(Transform(transform, sum(g)) for g in groups)
                self.nets = nn.ModuleList(StackedMLP(e, sum(g), hidden, out, True) for g in groups)
                width = out * len(groups)
            self.head = StackedMLP(e, width + n, head, 1, False)
            self.n_enc = len(list(self.enc.parameters())) if shared else sum(len(m.wb) for m in self.nets)

        def encode(self, xs, params, enc=None):
            """Features ``(E, B, F)``; ``(B, F)`` from the shared encoder ``enc`` (the online or target copy)."""
            if self.shared:
                return enc(xs), False
            if self.layout == "per_sense_fused":
                return self.nets[0](xs, params[:self.n_enc]), True
            if self.layout == "concat":
                return self.nets[0](self.t[0](torch.cat(xs, -1)), params[:self.n_enc], False), True
            ys, i = [], 0
            for net, t, x in zip(self.nets, self.t, xs):
                k = len(net.wb)
                ys.append(net(t(x), params[i:i + k], False))
                i += k
            return torch.cat(ys, -1), True

        def q(self, feats, stacked, action, params):
            a = action.expand(self.e, *action.shape) if stacked else action
            return self.head(torch.cat([feats, a], -1), params[self.n_enc:], stacked).squeeze(-1)

    class LoopCritics(nn.Module):
        """E critics as separate modules, called one after the other (shared: one encoder, E heads)."""

        def __init__(self, e, layout, sizes, transform, hidden, out, head, n, shared):
            super().__init__()
            self.shared = shared
            self.encs = nn.ModuleList(make_encoder(layout, sizes, transform, hidden, out)
                                      for _ in range(1 if shared else e))
            self.heads = nn.ModuleList(mlp(self.encs[0].width + n, head, 1, False) for _ in range(e))

        def forward(self, xs, action):
            feats = [self.encs[0](xs)] * len(self.heads) if self.shared else [enc(xs) for enc in self.encs]
            return torch.stack([h(torch.cat([f, action], -1)).squeeze(-1) for h, f in zip(self.heads, feats)])

    return make_encoder, Actor, sample, StackedCritics, LoopCritics


class PlainSAC:
    """sms's agent in plain PyTorch: the same networks (encoder layout and sizes, twin critics, a shared
    critic encoder or not) and the same update (soft TD(0) targets from the target critics, the actor loss
    on detached critics, one temperature per head, one backward, fused Adam for actor / critics /
    temperatures, Polyak targets with one ``_foreach_lerp_``) on plain tensors: no tensordict, no TorchRL.

    ``loop=False``: computed the way sms's loss computes it (the twin critics' parameters stacked, one
    batched product per layer; the critics' encoding of ``s`` computed once for the TD loss and, detached,
    for the actor loss).  ``loop=True``: the twin critics as separate modules called in a loop and each
    critic call encoding again, the actor's Q with the critics' parameters switched out of the graph
    (``requires_grad_(False)``), as stable-baselines3 and CleanRL write it.
    """

    def __init__(self, cfg, sizes: Sequence[int], n_units: int, group_index, amplitude: float = 0.0, *,
                 loop: bool = False, seed: int = 0, gamma: float = 0.99, tau: float = 0.005, num_qvalue_nets: int = 2):
        import copy
        import math

        import torch
        from torch import nn

        make_encoder, Actor, self._sample, StackedCritics, LoopCritics = _floor_modules()
        torch.manual_seed(seed)
        k = int(group_index.max()) + 1
        self.gi, self.amplitude, self.loop = group_index, float(amplitude), loop
        a, c, e = cfg.actor, cfg.critic, cfg.encoder
        self.weight_u = 0.0 if amplitude <= 0 else (min(1.0, amplitude / a.refinement_max) if a.refinement_max
                                                    else 1.0)
        enc = (e.layout, list(sizes), e.input_transform, list(e.hidden_sizes), e.out_features)
        self.actor = Actor(make_encoder(*enc), [a.trunk_size] * a.trunk_layers, k, n_units)
        critics = LoopCritics if loop else StackedCritics
        self.critic = critics(num_qvalue_nets, *enc, list(c.hidden_sizes), n_units, c.name == "twin_q_shared")
        self.target = copy.deepcopy(self.critic)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.cparams, self.tparams = list(self.critic.parameters()), list(self.target.parameters())
        self.detached = [p.detach() for p in self.cparams]
        self.log_alpha = nn.Parameter(torch.full((2,), math.log(a.init_alpha)))
        self.target_entropy = torch.tensor([-float(k), -float(n_units)])
        self.gamma, self.tau = gamma, tau
        self.optimizers = [torch.optim.Adam(ps, lr=3e-4, fused=True)
                           for ps in (list(self.actor.parameters()), self.cparams, [self.log_alpha])]
        self.n_params = sum(p.numel() for o in self.optimizers for g in o.param_groups for p in g["params"])

    def _draw(self, obs, active: bool):
        g, u = self.actor(obs, active)
        group, lp = self._sample(*g)
        level = group.index_select(-1, self.gi)
        if not active:
            return level.clamp(0.0, 1.0), lp, None
        unit, lp_u = self._sample(*u)
        return (level * (1.0 + self.amplitude * unit)).clamp(0.0, 1.0), lp, lp_u

    def losses(self, b):
        """``(actor, critic, temperature)`` losses of the batch ``b`` (dict of tensors, see :func:`plain_batch`)."""
        import torch

        active = self.amplitude > 0
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            e, lp, lp_u = self._draw(b["next_obs"], active)
            bonus = alpha[0] * lp + (self.weight_u * alpha[1] * lp_u if active else 0.0)
            if self.loop:
                q_next = self.target(b["next_obs"], e)
            else:
                f, s = self.target.encode(b["next_obs"], self.tparams, getattr(self.target, "enc", None))
                q_next = self.target.q(f, s, e, self.tparams)
            next_value = (q_next - bonus).min(0)[0].unsqueeze(-1)
            y = (b["reward"] + self.gamma * (~b["terminated"]).int() * next_value).squeeze(-1)
        if self.loop:
            pred = self.critic(b["obs"], b["excitation"])
        else:
            f, s = self.critic.encode(b["obs"], self.cparams, getattr(self.critic, "enc", None))
            pred = self.critic.q(f, s, b["excitation"], self.cparams)
        loss_q = (pred - y).square().sum(0).mean()
        e, lp, lp_u = self._draw(b["obs"], active)
        if self.loop:
            for p in self.cparams:
                p.requires_grad_(False)
            q_pi = self.critic(b["obs"], e)
            for p in self.cparams:
                p.requires_grad_(True)
        else:
            q_pi = self.critic.q(f.detach(), s, e, self.detached)
        loss_a = alpha[0] * lp - q_pi.min(0)[0]
        loss_al = -self.log_alpha[0] * (lp.detach() + self.target_entropy[0])
        if active:
            loss_a = loss_a + self.weight_u * alpha[1] * lp_u
            loss_al = loss_al - self.log_alpha[1] * (lp_u.detach() + self.target_entropy[1])
        return loss_a.mean(), loss_q, loss_al.mean()

    def update(self, b) -> None:
        import torch

        loss_a, loss_q, loss_al = self.losses(b)
        for opt in self.optimizers:
            opt.zero_grad(set_to_none=True)
        (loss_a + loss_q + loss_al).backward()
        for opt in self.optimizers:
            opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.tparams, self.cparams, self.tau)

    def pairs(self, agent) -> list[tuple]:
        """``(floor tensor, agent tensor)`` for every weight of an sms agent of the same networks (actor,
        critics, target critics, temperatures), in parameter order; stacked variant only."""
        loss = agent.loss
        online = list(loss.qvalue_network_params.values(True, True))
        target = list(loss.target_qvalue_network_params.values(True, True))
        if loss.shared_critic_encoder:  # the floor registers the shared encoder before the heads
            online = list(loss.critic_encoder_params.values(True, True)) + online
            target = list(loss.target_critic_encoder_params.values(True, True)) + target
        params = [p for p in online if p.requires_grad]
        tparams = [t for t, p in zip(target, online) if p.requires_grad]
        actor = list(agent.probabilistic_actor.module[0].module.parameters())
        out = []
        for mine, theirs in ((list(self.actor.parameters()), actor), (self.cparams, params), (self.tparams, tparams)):
            if len(mine) != len(theirs):
                raise ValueError(f"{len(mine)} parameters against sms's {len(theirs)}")
            out += list(zip(mine, theirs, strict=True))
        return out + [(self.log_alpha, loss.log_alpha)]

    def load_agent(self, agent) -> None:
        """Copy an sms agent's weights into this floor (every shape checked): then :meth:`losses` equals
        the agent's loss for the same random stream and :meth:`update` its update (``tests/test_bench.py``)."""
        import torch

        with torch.no_grad():
            for a, b in self.pairs(agent):
                a.copy_(b.reshape(a.shape))


def plain_batch(batch, actor_keys) -> dict:
    """The tensors of a replay batch (a TensorDict) that :class:`PlainSAC` reads, taken out once."""
    return {"obs": [batch.get(k) for k in actor_keys], "next_obs": [batch.get(("next", *k)) for k in actor_keys],
            "excitation": batch.get(("action", "excitation")), "reward": batch.get(("next", "reward")),
            "terminated": batch.get(("next", "terminated"))}


class FloorLearner:
    """A :class:`PlainSAC` timed like :class:`Learner` (its batch's tensors taken out outside the clock)."""

    def __init__(self, floor: PlainSAC, batch, actor_keys, updates: int):
        self.floor, self.updates = floor, updates
        self.batch = plain_batch(batch, actor_keys)
        self.n_params = floor.n_params

    def block(self) -> float:
        total = 0.0
        for _ in range(self.updates):
            t0 = clock()
            self.floor.update(self.batch)
            total += clock() - t0
        return total


def floor_learners(layouts: Sequence[str], n_units: int, n_groups: int, n_joints: int, batch: int, updates: int,
                   amplitude: float = 0.0, seed: int = 0) -> dict:
    """Per layout: ``<layout>`` (sms's :meth:`Agent.update`), ``<layout>_floor`` and ``<layout>_floor_loop``
    (:class:`PlainSAC`), on the same batch; each floor has exactly its sms agent's parameter count."""
    import torch

    from sms.modules import make_agent

    spec = observation_spec(n_units, n_joints)
    data = replay_batch(spec, n_units, n_groups, batch, seed)
    gi = block_index(n_units, n_groups)
    out = {}
    for name in layouts:
        cfg = layout_config(name)
        torch.manual_seed(seed)
        agent = make_agent(spec, n_units, gi, cfg)
        agent.set_refinement_amplitude(amplitude)
        keys = list(agent.probabilistic_actor.module[0].in_keys)
        sizes = [int(spec[k].shape[-1]) for k in keys]
        out[name] = Learner(agent, data, updates)
        for suffix, loop in (("_floor", False), ("_floor_loop", True)):
            floor = PlainSAC(cfg, sizes, n_units, gi, agent.refinement_amplitude, loop=loop, seed=seed)
            if floor.n_params != out[name].n_params:
                raise RuntimeError(f"{name}{suffix}: {floor.n_params} parameters, sms's agent has "
                                   f"{out[name].n_params}: not the same networks")
            out[name + suffix] = FloorLearner(floor, data, keys, updates)
    return out


def floor_figure(args) -> dict:
    """sms's update against the plain-PyTorch floor of the same networks, per layout (``--layouts``)."""
    import torch

    layouts = [s for s in args.layouts.split(",") if s]
    learners = floor_learners(layouts, args.units, args.groups, args.joints, args.batch, args.updates,
                              seed=args.seed)
    times = interleaved({name: lrn.block for name, lrn in learners.items()}, args.reps)
    t = {k: [1e3 * s / args.updates for s in v] for k, v in times.items()}
    return {
        "figure": "learner_floor",
        "units": args.units, "groups": args.groups, "joints": args.joints, "batch": args.batch,
        "updates": args.updates, "reps": args.reps, "threads": torch.get_num_threads(), "clock": _clock[0],
        "amplitude": 0.0,
        "layouts": {k: hydra_default_layout() if k == "default" else LAYOUTS[k] for k in layouts},
        "stat": "median over interleaved repetitions of ms per update; ratios: median of per-repetition ratios",
        "ms": {k: round(median(v), 3) for k, v in t.items()},
        "ms_min": {k: round(min(v), 3) for k, v in t.items()},
        "params": {k: learners[k].n_params for k in layouts},
        "sms_over_floor": {k: round(paired_ratio(t[k], t[k + "_floor"]), 3) for k in layouts},
        "sms_over_floor_loop": {k: round(paired_ratio(t[k], t[k + "_floor_loop"]), 3) for k in layouts},
        "over_per_sense": {k: round(paired_ratio(t[k], t["per_sense"]), 3) for k in layouts if "per_sense" in t},
        "target_sms_over_floor": 1.2,
    }


# ------------------------------------------------------------------ stable-baselines3
TINY = {"critic.hidden_sizes": [8, 8], "actor.trunk_size": 8, "encoder.hidden_sizes": [4], "encoder.out_features": 4}  # overhead probe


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

    hidden, trunk = sizes.get("encoder.hidden_sizes", [64])[0], [sizes.get("actor.trunk_size", 256)] * 2
    model = SAC("MultiInputPolicy", Spaces(), learning_rate=3e-4, buffer_size=4 * batch, learning_starts=0,
                batch_size=batch, tau=0.005, gamma=0.99, ent_coef="auto_1.0", device="cpu", seed=seed, verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=trunk, qf=list(sizes.get("critic.hidden_sizes", [256, 256]))),
                                   n_critics=2, features_extractor_class=sense_encoders_class(),
                                   features_extractor_kwargs=dict(hidden=hidden, out=sizes.get("encoder.out_features", 64)),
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

    from sms.config import ModelConfig, with_overrides
    from sms.modules import make_agent

    spec = observation_spec(args.units, args.joints)
    blocks = {}
    for name, sizes in (("", {}), ("tiny_", TINY)):
        torch.manual_seed(args.seed)
        agent = make_agent(spec, args.units, block_index(args.units, args.units),  # the layout measured before
                           with_overrides(ModelConfig(), {**sizes, "encoder.layout": "per_sense",
                                                          "critic.name": "twin_q"}))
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
    p.add_argument("--batch", type=int, default=128, help="transitions per update (reach's optim.batch_size)")
    p.add_argument("--updates", type=int, default=50, help="updates per timed block")
    p.add_argument("--reps", type=int, default=5, help="interleaved repetitions")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="also time the phases of an update and list N functions hier_a05 calls more than flat")
    p.add_argument("--clock", default="cpu", choices=tuple(CLOCKS),
                   help="cpu: this thread's CPU time (default; one torch thread), wall: perf_counter")
    p.add_argument("--layouts", default=",".join(LAYOUTS),
                   help="encoder layouts of learner_floor, from: " + ", ".join(LAYOUTS) + " ('' : none)")
    p.add_argument("--sb3", action="store_true",
                   help="instead: flat sms SAC against stable-baselines3's SAC.train (same and tiny sizes)")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    set_clock(args.clock if args.threads == 1 else "wall")  # a thread's CPU time misses the other threads' work
    if args.sb3:
        print(json.dumps(sb3_figure(args)), flush=True)
        return
    unknown = [s for s in args.layouts.split(",") if s and s not in LAYOUTS]
    if unknown:
        p.error(f"unknown layouts {unknown}; valid choices: {', '.join(LAYOUTS)}")
    learners = build_learners(args.units, args.groups, args.joints, args.batch, args.updates, args.seed)
    print(json.dumps(update_figure(learners, args)), flush=True)
    if args.layouts:
        print(json.dumps(floor_figure(args)), flush=True)
    if args.profile:
        print(json.dumps(phase_figure(learners, args.reps, args.profile)), flush=True)


if __name__ == "__main__":
    main()
