"""``make_agent``: the hierarchical SAC agent (policy, loss, target updater) sized from specs.

Keys: observations ``("observation", <sense>)``, privileged critic-only state
``("state", <name>)``; actions ``("action", "group")`` (K), ``("action", "unit")``
(N) and ``("action", "excitation")`` (N, in [0, 1]) which the env applies.
Flat SAC is ``group_index = arange(N)`` (grouping ``none``) with amplitude 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from tensordict.utils import unravel_key
from torchrl.data import Composite
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import SoftUpdate

from sms.modules.actor import (
    EXCITATION_KEY,
    GROUP_ACTION_KEY,
    UNIT_ACTION_KEY,
    ActionRefinement,
    HierarchicalActorNet,
    make_probabilistic_actor,
)
from sms.modules.critic import CRITICS
from sms.config import EncoderConfig, ModelConfig
from sms.modules.encoders import ACTIVATIONS, LAYOUTS, NestedKey, fit_standardizers
from sms.modules.loss import HierarchicalSACLoss
from sms.modules.precision import update_autocast

OBSERVATION = "observation"
STATE = "state"


@dataclass
class Agent:
    """What the trainer needs: the policy, the loss, the target updater."""

    actor: TensorDictSequential  # ProbabilisticActor + ActionRefinement; writes ("action","excitation")
    loss: HierarchicalSACLoss
    target_updater: SoftUpdate
    refinement: ActionRefinement
    config: ModelConfig  # what it was built from
    refinement_max: float  # cap on the amplitude A (0 for the flat actor)
    tau: float  # Polyak factor of the target critics

    @property
    def probabilistic_actor(self) -> ProbabilisticActor:
        return self.actor[0]

    @property
    def refinement_amplitude(self) -> float:
        return self.refinement.amplitude_value

    def set_refinement_amplitude(self, amplitude: float) -> float:
        """Set A from the stage schedule, capped at :attr:`refinement_max`; returns the A applied."""
        if not float(amplitude) >= 0.0:
            raise ValueError(f"refinement amplitude must be >= 0, got {amplitude}")
        applied = min(float(amplitude), self.refinement_max)
        self.refinement.set_amplitude(applied)
        return applied

    def optimizers(self, lr: float = 3e-4, *, weight_decay: float = 0.0, critic_lr: float | None = None,
                   alpha_lr: float | None = None) -> dict[str, torch.optim.Optimizer]:
        """Adam for ``actor`` (encoders, trunk, both heads), ``critic`` (twin Qs), ``alpha`` (both temperatures).

        ``weight_decay`` applies to the networks, never to the temperatures.
        """
        critic = list(self.loss.qvalue_network_params.values(True, True))
        if getattr(self.loss, "shared_critic_encoder", False):  # learns from the critic loss
            critic += list(self.loss.critic_encoder_params.values(True, True))
        opts = {
            "actor": _adam(list(self.loss.actor_network_params.values(True, True)), lr=lr, weight_decay=weight_decay),
            "critic": _adam(critic, lr=lr if critic_lr is None else critic_lr, weight_decay=weight_decay),
        }
        if isinstance(self.loss.log_alpha, torch.nn.Parameter):
            opts["alpha"] = _adam([self.loss.log_alpha], lr=lr if alpha_lr is None else alpha_lr)
        return opts

    def update(self, batch: TensorDictBase, optimizers: dict[str, torch.optim.Optimizer],
               max_grad_norm: float | None = None, critic_only: bool = False,
               precision: str = "float32") -> TensorDictBase:
        """One SAC update on a (relabelled) batch: losses, one backward, optimiser steps, target update.

        A single backward of the summed losses is exact: each loss moves only its own parameters.
        ``max_grad_norm`` clips the gradient norm of each optimiser's parameters.  ``critic_only``:
        only the critics learn (actor and temperatures stay as they are; ``optim.actor_delay_frames``), and
        only their loss is computed (:meth:`HierarchicalSACLoss.critic_loss`).  ``precision``
        (``optim.precision``): ``bfloat16`` runs the losses' forward, so their matrix products and the
        backward of those, under autocast (:mod:`sms.modules.precision`); the losses stay float32.
        """
        with update_autocast(self.loss.log_alpha.device.type, precision):  # (the learner's device)
            if critic_only:
                losses = self.loss.critic_loss(batch)
                total = losses["loss_qvalue"]
                optimizers = {k: o for k, o in optimizers.items() if k == "critic"}
            else:
                losses = self.loss(batch)
                total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in optimizers.values():
            if max_grad_norm is not None:
                for group in opt.param_groups:
                    torch.nn.utils.clip_grad_norm_(group["params"], max_grad_norm)
            opt.step()
        self.target_updater.step()
        return losses.detach()


class PolyakUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` (``target = lerp(target, source, tau)`` for every target parameter set of
    the loss) as one ``torch._foreach_lerp_`` over the parameter lists gathered once, instead of
    building detached TensorDicts of both sets on every step (0.3 ms an update at reach's sizes)."""

    def _pairs(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        pairs = self.__dict__.get("_pairs_val")
        if pairs is None:
            sources, targets = [], []
            for key, source in self._sources.items(True, True):
                key = (key,) if isinstance(key, str) else key
                sources.append(source)
                targets.append(self._targets.get(("target_" + key[0], *key[1:])))
            pairs = self.__dict__["_pairs_val"] = (sources, targets)
        return pairs

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step()")
        sources, targets = self._pairs()
        with torch.no_grad():
            torch._foreach_lerp_(targets, sources, 1.0 - self.eps)


def _adam(params, **kwargs) -> torch.optim.Optimizer:
    """Adam, fused (one kernel over all of an optimiser's tensors) where PyTorch has it for the parameters'
    device (CPU and CUDA): the same update rule as the per-tensor loop, equal to it up to float rounding.
    On one CPU thread at the default sizes (reach's senses, batch 256) the optimiser phase of an update
    took 2.4 ms instead of 6.4, the whole update 0.91x (``Learner.phase_block`` of ``bench.learner``)."""
    try:
        return torch.optim.Adam(params, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):  # a device or dtype without the fused kernel
        return torch.optim.Adam(params, **kwargs)


def set_initial_excitation(net: HierarchicalActorNet, n_groups: int, excitation: float) -> None:
    """Bias the group head so that the initial policy's median group action is ``excitation``.

    The group action is ``tanh(u)`` in [-1, 1] with ``u ~ N(loc, scale)`` and the
    excitation its clip to [0, 1], so ``loc = atanh(e)``.  Without this the median
    is already about 0 (rest); a small positive ``e`` gives a tonic drive, and a
    negative one rest with a margin: with ``init_scale`` s a group is excited with
    probability ``Phi(atanh(e) / s)`` (e = -0.3, s = 0.1: 0.1 %), so the untrained
    policy's episodes show what resting (or a task's postural tone alone) does.
    """
    if not -1.0 < excitation < 1.0:
        raise ValueError(f"init_excitation must lie in (-1, 1) (the median group action; below 0: rest), "
                         f"got {excitation}")
    last = [m for m in net.group_head.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias[:n_groups] = float(torch.atanh(torch.tensor(excitation)))


def set_initial_scale(net: HierarchicalActorNet, n_groups: int, scale: float) -> None:
    """Bias the group head so that the initial policy's pre-tanh standard deviation is ``scale``.

    The default (1.0) makes an untrained policy drive every muscle with ``max(0, tanh(u))``,
    ``u ~ N(0, 1)``: a mean excitation of ~0.3 on every unit, a violent co-contraction
    that throws the body far from where the task starts.  A smaller ``scale`` starts
    exploration near rest; SAC's temperature still sets the entropy it converges to.
    """
    if not scale > 0.0:
        raise ValueError(f"init_scale must be > 0, got {scale}")

    def softplus_inv(y: float) -> float:
        y = torch.tensor(float(y), dtype=torch.float64)
        return float(y + torch.log(-torch.expm1(-y)))

    shift = softplus_inv(scale) - softplus_inv(1.0)  # NormalParamExtractor: softplus(x + b), softplus(b) = 1
    last = [m for m in net.group_head.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias[n_groups:] = shift
        last.weight[n_groups:] *= 0.1  # the scale starts (nearly) state-independent


def layout_of_state_dict(state_dict) -> tuple[str | None, str]:
    """``(encoder layout, critic)`` that a :class:`HierarchicalSACLoss` ``state_dict`` was saved with, read
    from its keys (``None``: no layout recognised): what a checkpoint needs to be loaded into."""
    keys = list(state_dict)
    critic = "twin_q_shared" if any(k.startswith("critic_encoder_params.") for k in keys) else "twin_q"
    actor = [k for k in keys if k.startswith("actor_network_params.")]
    layout = ("concat" if any(".encoder.net." in k for k in actor) else
              "per_sense_fused" if any(".encoder.layers." in k for k in actor) else
              "per_sense" if any(".encoder.encoders." in k for k in actor) else None)
    return layout, critic


def spec_entries(spec: Composite | None, root: str) -> dict[tuple, torch.Size]:
    """Leaves of ``spec`` under ``root`` (``"observation"`` or ``"state"``) -> per-sample feature shape.

    ``spec`` may hold ``root`` as a sub-spec (an env's ``observation_spec``) or be
    that sub-spec itself; batch dimensions of ``spec`` are dropped.
    """
    if spec is None:
        return {}
    batch_dims = len(spec.shape)
    sub = spec[root] if root in spec.keys() else spec
    return {
        unravel_key((root, key)): leaf.shape[batch_dims:]
        for key, leaf in sub.items(include_nested=True, leaves_only=True)
    }


def _resolve(keys: Sequence[NestedKey] | None, available: dict[tuple, torch.Size], default: list[tuple],
             what: str) -> list[tuple]:
    if keys is None:
        return default
    out = []
    for k in keys:
        key = (OBSERVATION, k) if isinstance(k, str) else unravel_key(tuple(k))
        if key not in available:
            raise KeyError(f"{what} key {key} is not in the specs; available: {sorted(available)}")
        out.append(key)
    if not out:
        raise ValueError(f"no {what} keys given")
    return out


def make_agent(observation_spec: Composite, n_units: int, group_index: torch.Tensor, model: ModelConfig | None = None,
               state_spec: Composite | None = None, actor_keys: Sequence[NestedKey] | None = None,
               critic_keys: Sequence[NestedKey] | None = None, *,
               encoders: Mapping[str, EncoderConfig] | None = None, gamma: float = 0.99, tau: float = 0.005,
               num_qvalue_nets: int = 2, loss_function: str = "l2",
               device: torch.device | str | None = None,
               input_samples: TensorDictBase | None = None) -> Agent:
    """Build the hierarchical SAC agent.

    Args:
        observation_spec: the env's observation spec (entries ``("observation", sense)``,
            optionally ``("state", name)``), or the observation sub-spec itself.
        n_units: N, the number of muscle-tendon units (the excitation size).
        group_index: LongTensor (N,) unit -> group, using every group of ``0..K-1``
            (``arange(N)`` for ``model.actor.name == "flat"``, whose refinement amplitude stays 0).
        model: the networks (:class:`sms.config.ModelConfig`, the schema of ``model.*``; default: its
            defaults, the reference layout of two layers per sense and critics with their own encoders).
        state_spec: privileged critic-only state (or taken from ``observation_spec["state"]``).
        actor_keys: entries the actor sees (sense names or full keys); default: all observations.
        critic_keys: entries the critics see; default: all observations and all state.
        encoders: per-entry encoder overrides (``"touch"``, ``"state.com"`` -> :class:`EncoderConfig`;
            the ``per_sense`` layout only); the others use ``model.encoder``.
        gamma, tau: discount and Polyak factor of the target critics (``optim.gamma``,
            ``1 - optim.target_update_polyak``).
        num_qvalue_nets, loss_function: critics and their regression loss (``l2``, ``l1``, ``smooth_l1``).
        input_samples: observations (batch of any shape) on which the encoders' ``standardize``
            input transforms are fitted once, before the networks are copied into the loss.
            Without it those transforms stay the identity until a state_dict is loaded.
    """
    model = ModelConfig() if model is None else model
    a, c, e = model.actor, model.critic, model.encoder
    LAYOUTS.get(e.layout), CRITICS.get(c.name)  # an unknown name lists the valid ones
    encoders = dict(encoders or {})
    refinement_max = 0.0 if a.name == "flat" else float(a.refinement_max)
    group_index = torch.as_tensor(group_index, dtype=torch.long)
    if group_index.shape != (n_units,):
        raise ValueError(f"group_index has shape {tuple(group_index.shape)}, expected ({n_units},)")
    n_groups = int(group_index.max()) + 1
    if torch.unique(group_index).numel() != n_groups or int(group_index.min()) != 0:
        raise ValueError("group_index must use every group 0..K-1")

    if state_spec is None and STATE in observation_spec.keys():
        state_spec = observation_spec[STATE]
    if OBSERVATION in observation_spec.keys():
        observation_spec = observation_spec[OBSERVATION]
    obs = spec_entries(observation_spec, OBSERVATION)
    state = spec_entries(state_spec, STATE)
    available = {**obs, **state}
    if not obs:
        raise ValueError("observation_spec holds no ('observation', ...) entries")
    actor_keys = _resolve(actor_keys, available, list(obs), "actor")
    critic_keys = _resolve(critic_keys, available, list(obs) + list(state), "critic")
    activation, critic_activation = ACTIVATIONS.get(a.activation), ACTIVATIONS.get(c.activation)

    net = HierarchicalActorNet(
        actor_keys, [available[k] for k in actor_keys], n_groups, n_units, trunk=[a.trunk_size] * a.trunk_layers,
        head=list(a.hidden_sizes), encoders=encoders, default_encoder=e, activation=activation, layout=e.layout,
    )
    if a.init_excitation is not None:
        set_initial_excitation(net, n_groups, a.init_excitation)
    if a.init_scale is not None:
        set_initial_scale(net, n_groups, a.init_scale)
    prob_actor = make_probabilistic_actor(net, actor_keys, n_groups, n_units)
    refinement = ActionRefinement(group_index, activation=a.group_activation)
    critics = CRITICS.get(c.name)(
        critic_keys, [available[k] for k in critic_keys], n_units, num=num_qvalue_nets, hidden=list(c.hidden_sizes),
        encoders=encoders, default_encoder=e, activation=critic_activation, layout=e.layout)
    qvalues, critic_encoder = critics.qvalues, critics.encoder
    if input_samples is not None:
        flat = input_samples.reshape(-1)
        fit_standardizers(net, [flat.get(k) for k in actor_keys])
        for q in qvalues + ([critic_encoder] if critic_encoder is not None else []):
            fit_standardizers(q, [flat.get(k) for k in critic_keys])
    if device is not None:
        prob_actor, refinement = prob_actor.to(device), refinement.to(device)
        qvalues = [q.to(device) for q in qvalues]
        critic_encoder = None if critic_encoder is None else critic_encoder.to(device)
    loss = HierarchicalSACLoss(
        prob_actor, qvalues, refinement, target_entropy_group=a.target_entropy_group,
        target_entropy_unit=a.target_entropy_unit, amplitude_max=refinement_max, alpha_init=a.init_alpha,
        num_qvalue_nets=num_qvalue_nets, loss_function=loss_function, critic_encoder=critic_encoder,
    )
    loss.make_value_estimator(gamma=gamma)
    target_updater = PolyakUpdate(loss, tau=tau)
    # the collector policy writes the three actions only (no distribution parameters in the replay buffer)
    actor = TensorDictSequential(prob_actor, refinement,
                                 selected_out_keys=[GROUP_ACTION_KEY, UNIT_ACTION_KEY, EXCITATION_KEY])
    return Agent(actor=actor, loss=loss, target_updater=target_updater, refinement=refinement, config=model,
                 refinement_max=refinement_max, tau=float(tau))
