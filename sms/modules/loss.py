"""SAC over the hierarchical (group, unit) action, reusing TorchRL's ``SACLoss`` machinery.

Entropy treatment
-----------------
The policy is a product of two tanh-normal heads given the state,
``pi(a_G, w | s) = pi_G(a_G | s) * pi_U(w | s)``, and the critics see the
refined excitation ``e(a_G, w)``, a deterministic function of both.  This is
plain SAC on the latent action ``(a_G, w)``, so the log-probability of *both*
heads belongs in the soft value, the actor loss and the temperature loss:
dropping the unit head's term (as a well-known implementation does, with -N as
target entropy) leaves the unit head without any entropy regularisation and
gives the group head a target entropy of the wrong dimension.

We keep one temperature per head (``log_alpha`` has shape ``(2,)``: group,
unit) and one target entropy per head (defaults ``-K`` and ``-N``).  With a
single temperature, the N-dimensional unit head (N >> K) would dominate the
entropy constraint and the group head could collapse or blow up unnoticed;
per-head constraints keep each head's exploration calibrated to its own
dimension (the Lagrangian of two entropy constraints gives two temperatures).

While the refinement amplitude is ``A = 0`` the unit head cannot affect the
excitation, so ``w`` is a dummy variable: its entropy would only add a
state-dependent bonus unrelated to behaviour and perturb the shared trunk.
The loss therefore treats the unit head as inert while ``A = 0``: it is not
sampled for the targets, its log-probability is left out of the actor loss and
of the soft value, and its temperature is not updated (``entropy_unit`` is
reported as NaN).  With ``K = N``, ``g = identity`` and ``A = 0`` every output
and gradient is then that of TorchRL's ``SACLoss`` on the group head alone.

The unit head's entropy is phased in with ``A``
------------------------------------------------
Once ``A > 0`` the unit head's terms enter the soft value and the actor loss
with the weight ``u = min(1, A / A_max)`` (``A_max``: ``amplitude_max``, the
agent's ``refinement_max``): the soft value is ``Q - alpha_G log pi_G - u alpha_U
log pi_U`` and the actor loss ``alpha_G log pi_G + u alpha_U log pi_U - Q``.
Switching the term on in full at the first ``A > 0`` is a shock: the untrained
unit head (tanh-normal, pre-tanh std 1) has ~0.67 nat of entropy per dimension,
~300 nats for the 448 units of ``sms_human``, so with ``init_alpha = 0.1`` every
soft target jumps by ~30 at once (~3,000 in value at ``gamma = 0.99``) against
rewards of order 1, and the unit temperature, frozen at ``init_alpha`` while
``A = 0``, then needs ~15k Adam steps at 3e-4 to come down a hundredfold
(``log(100) / 3e-4``).  With the weight, the
first step of walk's stage 2 (A = 0.25 x 50 / 100,000 frames, A_max = 0.5)
moves the targets by ``u alpha_U H_U`` = 2.5e-4 x 0.1 x 300 = 0.0075, and the
targets follow the schedule's ramp instead of a step (a schedule that jumps A by
``dA`` moves them by ``dA / A_max`` times the full term, no more).  The weight is
linear in ``A`` because the unit head's only other signal is linear in it too:
``e = clip(a_G (1 + A w))``, so ``dQ/dw = A a_G dQ/de`` and the unit head's actor
objective ``u alpha_U log pi_U(w) - Q`` is ``A`` times one that does not depend on ``A``
(to first order in ``A``): the unit policy it learns at small ``A`` is the one it
keeps as ``A`` grows, and the trunk's gradient from the unit head grows with ``A``
rather than appearing at full size.  The unit temperature stays frozen while
``A = 0`` (its head has no signal then) and adapts at its full rate from the first
``A > 0`` (its loss is not weighted): an unweighted dual step is what lets it track
the target entropy ``-N`` while ``u`` is still small.  (Keeping it adapting while
``A = 0`` would drive it to ``min_alpha``: nothing but entropy acts on the head then.)
``amplitude_max=None`` gives the weight 1 for every ``A > 0`` (the step).

Output: ``loss_actor``, ``loss_qvalue``, ``loss_alpha`` (sum over heads) and,
for logging, ``alpha_group``, ``alpha_unit``, ``entropy_group``, ``entropy_unit`` and
``unit_weight`` (``u`` above).

The update path
---------------
TorchRL's ``SACLoss`` supplies the parameter sets (``actor_network_params``, the stacked
``qvalue_network_params`` and their targets, ``log_alpha``), the keys and the value
estimator's discount; the computation is sms's own, on plain tensors taken out of the batch
once.  The actor net is called directly (its parameters *are* ``actor_network_params``), both
heads are sampled with :func:`~sms.modules.actor.tanh_normal_rsample` (TorchRL's
``TanhNormal`` draw, same random stream), and the twin critics run as one batched forward
over the stacked parameters (:mod:`sms.modules.functional`) instead of ``vmap`` over
``to_module`` swaps.  The critics' encoding of the observations is computed once and
serves the TD loss and, detached, the actor loss (the critic parameters are the same in
both; only the action differs), so an update encodes ``s`` once per network.  The
results equal ``SACLoss``'s (``tests/test_modules.py::test_flat_case_equals_torchrl_sac``);
a critic holding a module the batched forward does not know falls back to TorchRL's vmap path.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams, dispatch
from tensordict.utils import NestedKey, unravel_key
from torch import Tensor, nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives import SACLoss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

from sms.modules.actor import (EXCITATION_KEY, GROUP_ACTION_KEY, UNIT_ACTION_KEY, ActionRefinement, direct_actor_net,
                              tanh_normal_rsample)
from sms.modules.critic import CRITIC_FEATURES_KEY
from sms.modules.functional import compile_plain_encoder, compile_qnet


@dataclass
class _Context:
    """Read once per loss evaluation: whether the unit head acts (``A > 0``), its entropy weight ``u``,
    the temperatures, the priority weights of the batch (or ``None``)."""

    active: bool
    unit_weight: float
    alpha: Tensor
    weights: Tensor | None


def _direct_actor(actor_network: ProbabilisticActor, params: TensorDictParams):
    """``(net, in_keys)`` when the loss may call the actor's net directly: sms's hierarchical actor
    (:func:`~sms.modules.actor.direct_actor_net`) whose parameters are the loss's own; else ``None``."""
    direct = direct_actor_net(actor_network)
    if direct is None:
        return None
    net = direct[0]
    own = list(net.parameters()) + list(net.buffers())
    theirs = list(params.values(True, True))
    if len(own) != len(theirs) or any(a is not b for a, b in zip(sorted(own, key=id), sorted(theirs, key=id))):
        return None
    return direct


class HierarchicalSACLoss(SACLoss):
    """SAC (v2, twin Q) for a group/unit actor followed by an :class:`ActionRefinement`.

    Args:
        actor_network: the ``ProbabilisticActor`` sampling ``("action","group")``
            and ``("action","unit")`` (see :func:`sms.modules.actor.make_probabilistic_actor`).
        qvalue_network: one Q ``TensorDictModule`` over the excitation, or a list of
            independently initialised ones (one per Q net).
        refinement: the refinement module shared with the collector policy; the
            loss reads its amplitude, so ``set_amplitude`` is seen here at once.

    Keyword Args:
        target_entropy_group / target_entropy_unit: per-head target entropies;
            ``None`` means ``-K`` / ``-N``.
        amplitude_max: ``A_max`` of the unit head's entropy weight ``min(1, A / A_max)``
            (module docstring); ``None``: weight 1 as soon as ``A > 0``.
        critic_encoder: the critics' shared encoder (``model/critic=twin_q_shared``), a
            ``TensorDictModule`` from the critic entries to ``"critic_features"``, which the
            Q networks then read; trained by the critic loss, with its own target copy
            (``critic_encoder_params``, ``target_critic_encoder_params``).  ``None``: each Q
            network encodes the observations itself.
        alpha_init, min_alpha, max_alpha, fixed_alpha, num_qvalue_nets,
        loss_function, delay_qvalue, reduction: as in ``SACLoss`` (alpha per head).
    """

    @dataclass
    class _AcceptedKeys(SACLoss._AcceptedKeys):
        """SAC keys; ``action`` is the excitation that the critics see."""

        action: NestedKey = EXCITATION_KEY
        group_action: NestedKey = GROUP_ACTION_KEY
        unit_action: NestedKey = UNIT_ACTION_KEY

    default_keys = _AcceptedKeys
    critic_encoder: TensorDictModule
    critic_encoder_params: TensorDictParams
    target_critic_encoder_params: TensorDictParams

    def __init__(self, actor_network: ProbabilisticActor, qvalue_network, refinement: ActionRefinement, *,
                 target_entropy_group: float | None = None, target_entropy_unit: float | None = None,
                 amplitude_max: float | None = None, alpha_init: float = 1.0, min_alpha: float | None = None,
                 max_alpha: float | None = None, fixed_alpha: bool = False, num_qvalue_nets: int = 2,
                 loss_function: str = "l2", critic_encoder: TensorDictModule | None = None,
                 delay_qvalue: bool = True, reduction: str | None = None, deactivate_vmap: bool = False):
        spec = actor_network.spec
        n_groups = spec[GROUP_ACTION_KEY].shape[-1]
        n_units = spec[UNIT_ACTION_KEY].shape[-1]
        if refinement.n_units != n_units:
            raise ValueError(f"refinement maps {refinement.n_units} units, the unit head has {n_units}")
        if amplitude_max is not None and not amplitude_max >= 0.0:
            raise ValueError(f"amplitude_max must be >= 0 or None, got {amplitude_max}")
        super().__init__(
            actor_network, qvalue_network, num_qvalue_nets=num_qvalue_nets, loss_function=loss_function,
            alpha_init=alpha_init, min_alpha=min_alpha, max_alpha=max_alpha, fixed_alpha=fixed_alpha,
            target_entropy=0.0, delay_actor=False, delay_qvalue=delay_qvalue, reduction=reduction,
            deactivate_vmap=deactivate_vmap, scalar_output_mode="exclude" if reduction == "none" else None,
        )
        if critic_encoder is not None:
            self.convert_to_functional(critic_encoder, "critic_encoder", create_target_params=self.delay_qvalue)
            self._in_keys = None
        self.set_keys(action=EXCITATION_KEY, log_prob=None)
        self.n_groups, self.n_units = n_groups, n_units
        self.refinement = refinement
        self.amplitude_max = None if amplitude_max is None else float(amplitude_max)
        device = self.alpha_init.device
        targets = torch.tensor([
            -float(n_groups) if target_entropy_group is None else float(target_entropy_group),
            -float(n_units) if target_entropy_unit is None else float(target_entropy_unit),
        ], device=device)
        del self._target_entropy  # SACLoss keeps a lazy float here
        self.register_buffer("_target_entropy", targets)
        log_alpha = torch.full((2,), math.log(alpha_init), device=device)
        if fixed_alpha:
            self.log_alpha = log_alpha  # replaces SACLoss's scalar buffer
        else:
            self.log_alpha = nn.Parameter(log_alpha)
        self._bind_direct_paths()

    def _bind_direct_paths(self) -> None:
        """The direct paths (module docstring); ``None`` where TorchRL's functional calls serve instead.

        The actor net and a shared critic encoder are called as modules, so their parameters must be
        the very tensors of ``actor_network_params`` / ``critic_encoder_params`` that the optimisers
        hold: they are bound to the modules here (a no-op after construction; after a deep copy,
        which copies a ``TensorDictParams`` without the memo, it re-binds the copy's own)."""
        self.actor_network_params.to_module(self.actor_network)
        if self.shared_critic_encoder:
            self.critic_encoder_params.to_module(self.critic_encoder)
        self._erase_cache()
        self.__dict__["_actor_direct"] = _direct_actor(self.actor_network, self.actor_network_params)
        self.__dict__["_q_plan"] = compile_qnet(self.qvalue_network)
        self.__dict__["_encoder_plan"] = (compile_plain_encoder(self.critic_encoder) if self.shared_critic_encoder
                                          else None)

    def __deepcopy__(self, memo):
        self.__dict__["__deepcopy__"] = None  # the default deep copy, then re-bind the copy's parameters
        try:
            new = copy.deepcopy(self, memo)
        finally:
            del self.__dict__["__deepcopy__"]
        del new.__dict__["__deepcopy__"]
        new._bind_direct_paths()
        return new

    # ---- keys and buffers -------------------------------------------------------------
    @property
    def target_entropy(self) -> Tensor:
        """Target entropies ``(group, unit)``."""
        return self._target_entropy

    @property
    def shared_critic_encoder(self) -> bool:
        """Whether the critics share one encoder (``critic_encoder``)."""
        return "critic_encoder" in self.__dict__

    def _critic_obs_keys(self) -> list[NestedKey]:
        if self.shared_critic_encoder:
            return list(self.critic_encoder.in_keys)
        return [k for k in self.qvalue_network.in_keys if k != EXCITATION_KEY]

    def _set_in_keys(self):
        critic_obs = self._critic_obs_keys()
        keys = {
            EXCITATION_KEY,
            *(("next", getattr(self.tensor_keys, k)) for k in ("reward", "done", "terminated")),
            *self.actor_network.in_keys,
            *critic_obs,
            *(("next", k) for k in self.actor_network.in_keys),
            *(("next", k) for k in critic_obs),
        }
        self._in_keys = sorted({unravel_key(k) for k in keys}, key=str)

    @property
    def out_keys(self):
        if self._out_keys is None:
            self._out_keys = ["loss_actor", "loss_qvalue", "loss_alpha", "alpha_group", "alpha_unit",
                              "entropy_group", "entropy_unit", "unit_weight"]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def unit_active(self) -> bool:
        """Whether the unit head affects the excitation (``A > 0``)."""
        return self.refinement.amplitude_value > 0.0

    def unit_weight(self) -> float:
        """Weight ``u`` of the unit head's entropy in the soft value and the actor loss:
        0 while ``A = 0``, then ``min(1, A / A_max)`` (1 without ``amplitude_max``)."""
        amplitude = self.refinement.amplitude_value
        if amplitude <= 0.0:
            return 0.0
        if not self.amplitude_max:  # None, or 0 (which never lets A above 0 in an agent)
            return 1.0
        return min(1.0, amplitude / self.amplitude_max)

    def _context(self, tensordict: TensorDictBase) -> _Context:
        """What every part of one loss evaluation reads, read once."""
        weight = self.unit_weight()
        return _Context(weight > 0.0, weight, self._alpha, self._maybe_get_priority_weight(tensordict))

    def load_state_dict(self, *args, **kwargs):
        out = super().load_state_dict(*args, **kwargs)
        self._erase_cache()  # the cached parameter maps of the direct critic path
        return out

    # ---- sampling ---------------------------------------------------------------------
    def _draw(self, tensordict: TensorDictBase, with_unit: bool):
        """Sample (group, unit) with reparametrisation; returns excitation and per-head log-probs.

        The group head is always drawn first, so with K = N the random stream is
        consumed exactly as by a flat SAC actor.  Without ``with_unit`` the unit
        head is neither run nor drawn and the excitation is ``clip(level(a_G)[g], 0, 1)`` — the
        same map the policy's refinement applies, so the critics are always asked
        about excitations the env could have received.
        """
        direct = self.__dict__["_actor_direct"]
        if direct is not None:
            net, keys = direct
            g_loc, g_scale, u_loc, u_scale = net.distribution_params(*(tensordict.get(k) for k in keys),
                                                                     unit=with_unit)
            group, lp_group = tanh_normal_rsample(g_loc, g_scale)
            if with_unit:
                unit, lp_unit = tanh_normal_rsample(u_loc, u_scale)
        else:
            with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(
                self.actor_network, preserve_module_state=False
            ):
                dist = self.actor_network.get_dist(tensordict)
            group, lp_group = rsample_and_log_prob(dist.dists[self.tensor_keys.group_action])
            if with_unit:
                unit, lp_unit = rsample_and_log_prob(dist.dists[self.tensor_keys.unit_action])
        if with_unit:
            return self.refinement.refine(group, unit), lp_group, lp_unit
        return self.refinement.refine_groups(group), lp_group, None  # same map as the policy applies

    # ---- critics ----------------------------------------------------------------------
    def _param_map(self, which: str) -> dict:
        """Key -> tensor of the critics' parameters: ``online``, ``detached`` or ``target``
        (``encoder_target``: the shared encoder's target copy); cached, cleared with the loss's cache."""
        cache = self.__dict__.setdefault("_cache_sms_params", {})
        out = cache.get(which)
        if out is None:
            if which == "detached":
                out = {k: v.detach() for k, v in self._param_map("online").items()}
            else:
                td = {"online": self.qvalue_network_params, "target": self.target_qvalue_network_params,
                      "encoder_target": getattr(self, "target_critic_encoder_params", None)}[which]
                out = dict(td.items(True, True))
            cache[which] = out
        return out

    def _critic_features(self, tensordict: TensorDictBase, which: str):
        """The critics' encoding of the observations in ``tensordict`` with the ``online`` or ``target``
        parameters: ``(features, stacked)`` (stacked: one per critic, leading dim), or ``None`` where
        the critics run through TorchRL's functional path, which encodes inside each call."""
        entries = [tensordict.get(k) for k in self._critic_obs_keys()]
        if self.shared_critic_encoder:
            if which == "online":
                return self.critic_encoder.module(*entries), False
            plan = self.__dict__["_encoder_plan"]
            if plan is not None:
                return plan(self._param_map("encoder_target"), None, entries)
            with self.target_critic_encoder_params.to_module(self.critic_encoder):
                return self.critic_encoder.module(*entries), False
        plan = self.__dict__["_q_plan"]
        if plan is None:
            return None
        return plan.encode(self._param_map(which), self.num_qvalue_nets, entries)

    def _features_part(self, features, which: str):
        """The critics' first layer over ``features`` alone with the ``which`` parameters (``(values,
        stacked)``, :meth:`~sms.modules.functional.QPlan.features_part`), or None where the plan does not
        split its first layer."""
        plan = self.__dict__["_q_plan"]
        if plan is None or not plan.split or features is None:
            return None
        return plan.features_part(self._param_map(which), self.num_qvalue_nets, *features)

    def _q(self, tensordict: TensorDictBase, features, action: Tensor, which: str, partial=None) -> Tensor:
        """Q of every critic, ``(num_qvalue_nets, *batch)``, for ``action`` in the states of ``tensordict``
        encoded as ``features`` (from :meth:`_critic_features`) with the ``which`` parameters; ``partial``:
        :meth:`_features_part` of those features with those parameters' values, when the caller has it."""
        plan = self.__dict__["_q_plan"]
        if plan is not None:
            y, stacked = features
            return plan.head(self._param_map(which), self.num_qvalue_nets, y, stacked, action, partial)
        params = {"online": self.qvalue_network_params, "target": self.target_qvalue_network_params,
                  "detached": self._cached_detached_qvalue_params}[which]
        if self.shared_critic_encoder:
            td_q = TensorDict({CRITIC_FEATURES_KEY: features[0]}, batch_size=tensordict.batch_size)
        else:
            td_q = tensordict.select(*self._critic_obs_keys(), strict=False)
        td_q.set(self.tensor_keys.action, action)
        td_q = self._vmap_qnetworkN0(td_q, params)
        return td_q.get(self.tensor_keys.state_action_value).squeeze(-1).float()  # (optim.precision)

    @staticmethod
    def _detached(features):
        return None if features is None else (features[0].detach(), features[1])

    # ---- losses -----------------------------------------------------------------------
    def actor_loss(self, tensordict: TensorDictBase, features=None, ctx: _Context | None = None,
                   partial=None) -> tuple[Tensor, dict[str, Tensor]]:
        """The actor loss; ``features``: the critics' encoding of ``tensordict``'s observations when the
        caller has it (the TD loss computes it), else it is computed here; ``partial``: the critics' first
        layer over those features (the TD loss's, detached: :meth:`_features_part`), when the caller has it."""
        ctx = self._context(tensordict) if ctx is None else ctx
        excitation, lp_group, lp_unit = self._draw(tensordict, ctx.active)
        if features is None:
            with torch.no_grad():
                features = self._critic_features(tensordict, "online")
        min_q = self._q(tensordict, self._detached(features), excitation, "detached", partial).min(0)[0]
        alpha = ctx.alpha
        loss_actor = alpha[0] * lp_group - min_q
        if ctx.active:
            loss_actor = loss_actor + ctx.unit_weight * alpha[1] * lp_unit
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=ctx.weights)
        return loss_actor, {"log_prob_group": lp_group.detach(),
                            "log_prob_unit": None if lp_unit is None else lp_unit.detach()}

    def _compute_target_v2(self, tensordict: TensorDictBase, ctx: _Context | None = None) -> Tensor:
        """The soft TD(0) target ``r + gamma (1 - terminated) min_i (Q'_i - alpha log pi)`` at the next state."""
        ctx = self._context(tensordict) if ctx is None else ctx
        with torch.no_grad():
            next_td = tensordict.get("next")
            excitation, lp_group, lp_unit = self._draw(next_td, ctx.active)
            q = self._q(next_td, self._critic_features(next_td, "target"), excitation, "target")
            alpha = ctx.alpha
            entropy_bonus = alpha[0] * lp_group
            if ctx.active:
                entropy_bonus = entropy_bonus + ctx.unit_weight * alpha[1] * lp_unit
            next_value = (q - entropy_bonus).min(0)[0].unsqueeze(-1)
            keys = self.value_estimator.tensor_keys
            if (not isinstance(self.value_estimator, TD0Estimator) or self.value_estimator.average_rewards
                    or keys.steps_to_next_obs in tensordict.keys()):  # let the estimator do its own sums
                tensordict = tensordict.clone(False)
                tensordict.set(("next", keys.value), next_value)
                return self.value_estimator.value_estimate(tensordict).squeeze(-1)
            reward = next_td.get(keys.reward)
            terminated = next_td.get(keys.terminated, None)
            if terminated is None:
                terminated = next_td.get(keys.done)
            gamma = self.value_estimator.gamma
            if gamma.device != reward.device:
                gamma = gamma.to(reward.device)
            return (reward + gamma * (~terminated).int() * next_value.view_as(reward)).squeeze(-1)

    def qvalue_v2_loss(self, tensordict: TensorDictBase, features=None,
                       ctx: _Context | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """The twin critics' TD loss; the metadata holds ``td_error``, ``features`` (the critics'
        encoding of the observations, for :meth:`actor_loss`) and ``partial`` (their first layer over those
        features, detached, or None: :meth:`_features_part`)."""
        ctx = self._context(tensordict) if ctx is None else ctx
        target_value = self._compute_target_v2(tensordict, ctx)
        if features is None:
            features = self._critic_features(tensordict, "online")
        partial = self._features_part(features, "online")
        pred_val = self._q(tensordict, features, tensordict.get(self.tensor_keys.action), "online", partial)
        td_error = abs(pred_val - target_value)
        loss_qval = distance_loss(pred_val, target_value.expand_as(pred_val),
                                  loss_function=self.loss_function).sum(0)
        loss_qval = self._reduce_loss(loss_qval, tensordict=tensordict, weights=ctx.weights)
        return loss_qval, {"td_error": td_error.detach().max(0)[0], "features": features,
                           "partial": self._detached(partial)}

    def alpha_loss(self, log_prob_group: Tensor, log_prob_unit: Tensor | None = None) -> Tensor:
        """Temperature loss, summed over the heads; the unit head counts only when given (``A > 0``),
        unweighted by ``unit_weight`` (module docstring).

        Log-probabilities are detached samples' scores, shape ``(*batch,)``.
        """
        loss = -self.log_alpha[0] * (log_prob_group + self.target_entropy[0])
        if log_prob_unit is not None:
            loss = loss - self.log_alpha[1] * (log_prob_unit + self.target_entropy[1])
        return loss

    def critic_loss(self, tensordict: TensorDictBase) -> TensorDictBase:
        """:meth:`forward`'s critic half alone (``optim.actor_delay_frames``: the critics learn, the actor and
        temperatures wait): the TD loss, the priorities and the temperatures, without drawing actions at the
        batch's states or evaluating the critics on them, so no actor or temperature loss is built."""
        ctx = self._context(tensordict)
        loss_qvalue, value_metadata = self.qvalue_v2_loss(tensordict, ctx=ctx)
        tensordict.set(self.tensor_keys.priority, value_metadata["td_error"])
        out = {"loss_qvalue": loss_qvalue}
        if self.reduction == "none":
            return TensorDict(out, batch_size=tensordict.batch_size)
        alpha = ctx.alpha
        out.update(alpha_group=alpha[0], alpha_unit=alpha[1], unit_weight=torch.full_like(loss_qvalue, ctx.unit_weight))
        return TensorDict(out, batch_size=[])

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        ctx = self._context(tensordict)
        loss_qvalue, value_metadata = self.qvalue_v2_loss(tensordict, ctx=ctx)
        loss_actor, meta = self.actor_loss(tensordict, value_metadata["features"], ctx, value_metadata["partial"])
        lp_group, lp_unit = meta["log_prob_group"], meta["log_prob_unit"]
        loss_alpha = self._reduce_loss(self.alpha_loss(lp_group, lp_unit), tensordict=tensordict,
                                       weights=ctx.weights)
        tensordict.set(self.tensor_keys.priority, value_metadata["td_error"])
        if loss_actor.shape != loss_qvalue.shape:
            raise RuntimeError(f"Losses shape mismatch: {loss_actor.shape}, {loss_qvalue.shape}")
        out = {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_alpha": loss_alpha}
        if self.reduction == "none":
            return TensorDict(out, batch_size=tensordict.batch_size)
        alpha = ctx.alpha
        entropy_unit = -lp_unit.mean() if lp_unit is not None else torch.full_like(loss_alpha, float("nan"))
        out.update(alpha_group=alpha[0], alpha_unit=alpha[1], entropy_group=-lp_group.mean(),
                   entropy_unit=entropy_unit, unit_weight=torch.full_like(loss_alpha, ctx.unit_weight))
        return TensorDict(out, batch_size=[])
