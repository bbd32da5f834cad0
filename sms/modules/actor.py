"""The hierarchical actor (group and unit action networks) and the action refinement.

``HierarchicalActorNet`` encodes each sense, runs a shared trunk and two heads:

* the group action network: loc/scale of K tanh-normal group actions in [-1, 1];
* the unit action network: loc/scale of N tanh-normal adjustment weights in [-1, 1].

``make_probabilistic_actor`` wraps it in a TorchRL ``ProbabilisticActor`` whose
distribution is a tensordict ``CompositeDistribution`` over ``("action", "group")``
and ``("action", "unit")``.  ``ActionRefinement`` then maps both to the applied
excitation::

    excitation_i = clip(a_G[g(i)] * (1 + A * w_i), 0, 1)

with ``g`` the unit -> group index and ``A`` the refinement amplitude (a buffer,
set from the stage schedule with :meth:`ActionRefinement.set_amplitude`).

Group actions live in [-1, 1], and the clip maps the negative half to zero
excitation.  Resting muscles are silent, so the centre of the action space — where
a tanh-normal policy puts its mass and where SAC's entropy bonus pulls it (the
squashing Jacobian makes actions near a bound expensive in entropy) — must be
rest, not 50 % co-contraction of every muscle.  With [0, 1] group actions, SAC
on the reach task kept every muscle near 0.5 activation and never learned to hold
still (measured: mean squared activation stayed at 0.3 for 10,000 frames).
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import CompositeDistribution, NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.modules import ProbabilisticActor, TanhNormal

from sms.modules.encoders import EncoderConfig, NestedKey, make_encoder, mlp
from sms.modules.precision import full_precision

GROUP_ACTION_KEY = ("action", "group")
UNIT_ACTION_KEY = ("action", "unit")
EXCITATION_KEY = ("action", "excitation")
GROUP_LOW, GROUP_HIGH = -1.0, 1.0  # clip(., 0, 1) in the refinement: the negative half is rest
UNIT_LOW, UNIT_HIGH = -1.0, 1.0


class HierarchicalActorNet(nn.Module):
    """Sense encoders (an encoder layout, :data:`sms.modules.encoders.LAYOUTS`) -> shared trunk
    -> (group head, unit head).

    ``forward(*entries)`` returns a TensorDict ``{group: {loc, scale}, unit: {loc, scale}}``;
    :meth:`distribution_params` the same four tensors (the loss calls it directly).
    """

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_groups: int, n_units: int,
                 *, trunk: Sequence[int], head: Sequence[int], encoders: Mapping[str, EncoderConfig],
                 default_encoder: EncoderConfig, activation: type[nn.Module], layout: str = "per_sense"):
        super().__init__()
        self.encoder = make_encoder(layout, keys, shapes, encoders, default_encoder, activation)
        self.trunk = mlp(self.encoder.out_features, trunk, None, activation)
        self.group_head = mlp(self.trunk.out_features, head, 2 * n_groups, activation)
        self.unit_head = mlp(self.trunk.out_features, head, 2 * n_units, activation)
        self.param_extractor = NormalParamExtractor()

    def features(self, *entries: torch.Tensor) -> torch.Tensor:
        return self.trunk(self.encoder(*entries))

    def distribution_params(self, *entries: torch.Tensor, unit: bool = True) -> tuple[torch.Tensor, ...]:
        """``(group loc, group scale, unit loc, unit scale)``; without ``unit`` the unit head is not
        run and its two entries are ``None`` (while ``A = 0`` the loss has no use for them)."""
        with full_precision(self.features(*entries)) as h:  # (the heads in float32 under optim.precision)
            g_loc, g_scale = self.param_extractor(self.group_head(h))
            if not unit:
                return g_loc, g_scale, None, None
            u_loc, u_scale = self.param_extractor(self.unit_head(h))
        return g_loc, g_scale, u_loc, u_scale

    def forward(self, *entries: torch.Tensor) -> TensorDict:
        g_loc, g_scale, u_loc, u_scale = self.distribution_params(*entries)
        batch = g_loc.shape[:-1]
        # one nested output instead of four tensors: TensorDictModule converts each
        # output with TensorDict.from_any, which costs more per tensor than this.
        return TensorDict(group=TensorDict(loc=g_loc, scale=g_scale, batch_size=batch),
                          unit=TensorDict(loc=u_loc, scale=u_scale, batch_size=batch), batch_size=batch)


def make_probabilistic_actor(net: HierarchicalActorNet, in_keys: Sequence[NestedKey], n_groups: int,
                             n_units: int) -> ProbabilisticActor:
    """The ProbabilisticActor sampling ``("action","group")`` and ``("action","unit")`` from ``net``.

    Distribution order matters: the group head is sampled first, so with K = N
    it consumes the random stream exactly as a flat SAC actor would.
    """
    module = TensorDictModule(
        net,
        in_keys=list(in_keys),
        out_keys=["params"],
    )
    spec = Composite({
        GROUP_ACTION_KEY: Bounded(GROUP_LOW, GROUP_HIGH, shape=(n_groups,)),
        UNIT_ACTION_KEY: Bounded(UNIT_LOW, UNIT_HIGH, shape=(n_units,)),
    })
    return ProbabilisticActor(
        module,
        in_keys=["params"],
        out_keys=[GROUP_ACTION_KEY, UNIT_ACTION_KEY],
        spec=spec,
        distribution_class=CompositeDistribution,
        distribution_kwargs={
            "distribution_map": {"group": TanhNormal, "unit": TanhNormal},
            "name_map": {"group": GROUP_ACTION_KEY, "unit": UNIT_ACTION_KEY},
            "extra_kwargs": {
                "group": {"low": GROUP_LOW, "high": GROUP_HIGH},
                "unit": {"low": UNIT_LOW, "high": UNIT_HIGH},
            },
        },
        return_log_prob=False,
    )


def direct_actor_net(actor_network: ProbabilisticActor):
    """``(net, in_keys)`` of an actor that :func:`make_probabilistic_actor` built (a net with
    ``distribution_params`` under tanh-normal heads on [-1, 1]), whose distribution a caller may then draw
    from directly (:func:`tanh_normal_rsample`); ``None`` for any other actor (the caller goes through
    TorchRL's modules)."""
    try:
        module, dist_module = actor_network.module[0], actor_network.module[-1]
        net = module.module
    except (AttributeError, IndexError, TypeError):
        return None
    if not hasattr(net, "distribution_params"):
        return None
    kwargs = getattr(dist_module, "distribution_kwargs", None) or {}
    extra = kwargs.get("extra_kwargs") or {}
    if kwargs.get("distribution_map") != {"group": TanhNormal, "unit": TanhNormal} or any(
            ((extra.get(h) or {}).get("low"), (extra.get(h) or {}).get("high")) != (-1.0, 1.0)
            for h in ("group", "unit")):
        return None
    return net, list(module.in_keys)


_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_LOG_2 = math.log(2.0)


def tanh_normal_rsample(loc: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparametrised draw of ``TanhNormal(loc, scale)`` on [-1, 1] and its log-probability (summed
    over the last dimension): what TorchRL's ``TanhNormal.rsample_and_log_prob`` returns, from the
    same random stream (one standard normal per element), without building distribution objects.

    ``u = loc + eps * scale``, ``a = tanh(u)`` clipped inside +-1 (by the float resolution, as TorchRL's
    safe tanh; here a straight-through clip, so the gradient is ``1 - tanh(u)^2`` where TorchRL's is
    ``1 - a^2``: the two differ only where the clip acts, ``|u| > 8``), and
    ``log p(a) = sum(-eps^2 / 2 - log scale - log sqrt(2 pi) - log(1 - tanh(u)^2))`` with the
    log-Jacobian written as ``2 (log 2 - u - softplus(-2u))`` (``torch.distributions.TanhTransform``).
    (TorchRL's safe tanh is a Python ``autograd.Function``, whose call costs ~0.3 ms on a CPU.)
    """
    eps = torch.randn_like(loc)
    pre = loc + eps * scale
    log_prob = -0.5 * eps.square() - scale.log() - _LOG_SQRT_2PI - 2.0 * (_LOG_2 - pre - F.softplus(-2.0 * pre))
    action = pre.tanh()
    lim = 1.0 - torch.finfo(action.dtype).resolution
    return action + (action.clamp(-lim, lim) - action).detach(), log_prob.sum(-1)


def _sigmoid_level(a: torch.Tensor) -> torch.Tensor:
    # MyoSuite's action normalisation, 1 / (1 + exp(-5 (a - 0.5))): smooth, a = 0 gives 7.6 %
    return torch.sigmoid(5.0 * (a - 0.5))


def _identity_level(a: torch.Tensor) -> torch.Tensor:
    return a


#: how a group action in [-1, 1] becomes the group's excitation level before refinement:
#: ``clip`` (identity; the final clip maps the negative half to rest) or ``sigmoid`` (smooth, no dead zone).
#: Module-level functions, not lambdas: the policy is pickled into collector workers.
GROUP_ACTIVATIONS = {"clip": _identity_level, "sigmoid": _sigmoid_level}


def _read_amplitude(module: "ActionRefinement", incompatible_keys) -> None:
    module.amplitude_value = float(module.amplitude)  # (a state dict was loaded: once, not per update)


class ActionRefinement(TensorDictModuleBase):
    """``excitation_i = clip(a_G[g(i)] * (1 + A * w_i), 0, 1)``, batched, with no loop over units.

    ``group_index`` (LongTensor of length N, values in [0, K)) and the amplitude
    ``A`` are buffers: both are saved in ``state_dict`` and travel with the
    policy weights to collector workers.
    """

    def __init__(self, group_index: torch.Tensor, amplitude: float = 0.0, *,
                 group_key: NestedKey = GROUP_ACTION_KEY, unit_key: NestedKey = UNIT_ACTION_KEY,
                 out_key: NestedKey = EXCITATION_KEY, activation: str = "clip"):
        super().__init__()
        if activation not in GROUP_ACTIVATIONS:
            raise ValueError(f"unknown group activation {activation!r}; valid choices: "
                             f"{', '.join(GROUP_ACTIVATIONS)}")
        self.activation = activation
        self._level = GROUP_ACTIVATIONS[activation]
        group_index = torch.as_tensor(group_index)
        if group_index.ndim != 1 or group_index.dtype != torch.long:
            raise ValueError("group_index must be a 1-D LongTensor (unit -> group)")
        if group_index.numel() and group_index.min() < 0:
            raise ValueError("group_index must be non-negative")
        self.in_keys = [group_key, unit_key]
        self.out_keys = [out_key]
        self.register_buffer("group_index", group_index.clone())
        self.register_buffer("amplitude", torch.tensor(0.0))
        self.set_amplitude(amplitude)
        self.register_load_state_dict_post_hook(_read_amplitude)

    @property
    def n_units(self) -> int:
        return self.group_index.numel()

    def set_amplitude(self, amplitude: float) -> None:
        """Set ``A`` in place (the buffer object is kept, so shared copies see it)."""
        amplitude = float(amplitude)
        if not amplitude >= 0.0:
            raise ValueError(f"refinement amplitude must be >= 0, got {amplitude}")
        self.amplitude.fill_(amplitude)
        self.amplitude_value = amplitude

    @property
    def amplitude_value(self) -> float:
        """``A`` as a Python float, kept beside the buffer (set by :meth:`set_amplitude` and by loading a state
        dict): the loss reads it every update without waiting for the buffer's device."""
        return self.__dict__["_amplitude_value"]

    @amplitude_value.setter
    def amplitude_value(self, value: float) -> None:
        self.__dict__["_amplitude_value"] = float(value)

    def refine_groups(self, group_action: torch.Tensor) -> torch.Tensor:
        """The excitation with ``A = 0`` (the unit head has no effect): ``clip(level(a_G)[g], 0, 1)``."""
        return self._level(group_action).index_select(-1, self.group_index).clamp(0.0, 1.0)

    def refine(self, group_action: torch.Tensor, unit_weight: torch.Tensor) -> torch.Tensor:
        unit_group = self._level(group_action).index_select(-1, self.group_index)
        return (unit_group * (1.0 + self.amplitude * unit_weight)).clamp(0.0, 1.0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        exc = self.refine(tensordict.get(self.in_keys[0]), tensordict.get(self.in_keys[1]))
        tensordict.set(self.out_keys[0], exc)
        return tensordict
