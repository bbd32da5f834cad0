"""Forwards of sms's networks over given parameters, without swapping them into the modules.

TorchRL's ``SACLoss`` keeps the twin critics' parameters stacked (one leading dimension,
``num_qvalue_nets``) and runs a critic with ``torch.vmap`` over a functional call that swaps
each parameter set into the module (``TensorDict.to_module``) on every call.  At the sizes sms
trains on a CPU that swap, and vmap's per-operator dispatch, cost about as much as the maths.
A *plan* does the same computation from the parameters directly:

* **stacked** (``E`` = the leading size of the parameters): each ``nn.Linear`` is one batched
  matrix product for all ``E`` critics (``baddbmm``); the first one, whose input is shared by
  the critics, is one ``linear`` against the ``E`` weight matrices side by side;
* **plain** (``E = None``): the module's maths with the given tensors (a target encoder).

A plan is compiled once from a module tree of the kinds sms builds (``nn.Sequential``,
``nn.Linear``, the activations, :class:`~sms.modules.encoders.Symlog`,
:class:`~sms.modules.encoders.Standardize`, the layouts of :data:`~sms.modules.encoders.LAYOUTS`,
:class:`~sms.modules.critic.QNet`, ``TensorDictModule``).  Any other module holding
parameters or buffers makes :func:`compile_qnet` return ``None`` and the loss falls back to
TorchRL's vmap path, so a new encoder is correct before it is fast.  Parameters are looked up
by the keys of ``TensorDict.from_module`` (tuples of attribute names).
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sms.modules.precision import full_precision

Key = tuple[str, ...]
Params = Mapping[Key, Tensor]
#: plan(params, E, x, stacked) -> (y, stacked): ``stacked`` says whether ``x`` has the leading E dimension
Plan = Callable[[Params, "int | None", Tensor, bool], "tuple[Tensor, bool]"]


class Unsupported(Exception):
    """A module a plan cannot express (the caller falls back to a functional call)."""


def _linear(prefix: Key, module: nn.Linear) -> tuple[Plan, set[Key]]:
    wk, bk = prefix + ("weight",), prefix + ("bias",)
    has_bias = module.bias is not None

    def plan(p: Params, e: int | None, x: Tensor, stacked: bool) -> tuple[Tensor, bool]:
        w = p[wk]
        b = p[bk] if has_bias else None
        if e is None:
            return F.linear(x, w, b), False
        out, inp = w.shape[-2], w.shape[-1]
        if not stacked:  # one product against the E weight matrices side by side
            y = F.linear(x, w.reshape(e * out, inp), None if b is None else b.reshape(e * out))
            return y.unflatten(-1, (e, out)).movedim(-2, 0), True
        xb = x.reshape(e, -1, inp)
        wt = w.transpose(1, 2)
        y = torch.bmm(xb, wt) if b is None else torch.baddbmm(b.unsqueeze(1), xb, wt)
        return y.view(*x.shape[:-1], out), True

    return plan, {wk} | ({bk} if has_bias else set())


def _standardize(prefix: Key, module: nn.Module, slots: "Callable[[], Tensor] | None" = None) -> tuple[Plan, set[Key]]:
    mk, sk = prefix + ("mean",), prefix + ("std",)
    clip = module.clip

    def plan(p: Params, e: int | None, x: Tensor, stacked: bool) -> tuple[Tensor, bool]:
        mean, std = p[mk], p[sk]
        if slots is not None:  # (the features at these slots of the statistics' layout)
            at = slots()
            mean, std = mean.index_select(-1, at), std.index_select(-1, at)
        if e is not None:
            if not stacked:
                x, stacked = x.unsqueeze(0), True
            shape = (e,) + (1,) * (x.dim() - 2) + (mean.shape[-1],)
            mean, std = mean.view(shape), std.view(shape)
        return ((x - mean) / std).clamp(-clip, clip), stacked

    return plan, {mk, sk, prefix + ("fitted",)}


def _stateless(module: nn.Module) -> tuple[Plan, set[Key]]:
    forward = module.forward  # (no hooks on these: their forward is the whole call)

    def plan(p: Params, e: int | None, x: Tensor, stacked: bool) -> tuple[Tensor, bool]:
        return forward(x), stacked

    return plan, set()


def _sequential(prefix: Key, module: nn.Sequential, slots: "Callable[[], Tensor] | None" = None) -> tuple[Plan, set[Key]]:
    parts = [compile_module(child, prefix + (name,), slots) for name, child in module.named_children()]
    plans = [pl for pl, _ in parts]
    keys = set().union(*(k for _, k in parts)) if parts else set()

    def plan(p: Params, e: int | None, x: Tensor, stacked: bool) -> tuple[Tensor, bool]:
        for pl in plans:
            x, stacked = pl(p, e, x, stacked)
        return x, stacked

    return plan, keys


def _stateless_types() -> tuple[type, ...]:
    from sms.modules.encoders import ACTIVATIONS, Symlog, _Flatten

    return (nn.Identity, Symlog, _Flatten, *(ACTIVATIONS.get(n) for n in ACTIVATIONS.names()))


def compile_module(module: nn.Module, prefix: Key = (), slots: "Callable[[], Tensor] | None" = None
                   ) -> tuple[Plan, set[Key]]:
    """The plan of one single-input module and the parameter/buffer keys it reads; ``slots`` (read at each
    call: the module's buffer, wherever it has moved): an input transform applied to the features at these
    slots of its layout only (:func:`~sms.modules.encoders.transform_at`)."""
    from sms.modules.encoders import Standardize

    if isinstance(module, nn.Linear):
        if slots is not None:
            raise Unsupported("a Linear over a subset of its inputs")
        return _linear(prefix, module)
    if isinstance(module, Standardize):
        return _standardize(prefix, module, slots)
    if isinstance(module, nn.Sequential):
        return _sequential(prefix, module, slots)
    if isinstance(module, _stateless_types()):
        return _stateless(module)
    raise Unsupported(type(module).__name__)


def _join(values: Sequence[tuple[Tensor, bool]], e: int | None) -> tuple[Tensor, bool]:
    """Concatenate features along the last dimension, broadcasting unstacked ones to the E stack."""
    if len(values) == 1:
        return values[0]
    if e is not None and any(s for _, s in values):
        return torch.cat([y if s else y.expand(e, *y.shape) for y, s in values], dim=-1), True
    return torch.cat([y for y, _ in values], dim=-1), False


EncoderPlan = Callable[[Params, "int | None", Sequence[Tensor]], "tuple[Tensor, bool]"]


def compile_encoder(module: nn.Module, prefix: Key = ()) -> tuple[EncoderPlan, set[Key]]:
    """The plan of a layout of :data:`~sms.modules.encoders.LAYOUTS` (called with one tensor per entry)."""
    from sms.modules.encoders import ConcatEncoder, FusedSenseEncoder, MultiEncoder

    if isinstance(module, MultiEncoder):
        parts = [compile_module(enc, prefix + ("encoders", str(i))) for i, enc in enumerate(module.encoders)]
        plans = [pl for pl, _ in parts]
        keys = set().union(*(k for _, k in parts))

        def multi(p: Params, e: int | None, xs: Sequence[Tensor]) -> tuple[Tensor, bool]:
            return _join([pl(p, e, x, False) for pl, x in zip(plans, xs)], e)

        return multi, keys
    if isinstance(module, ConcatEncoder):
        transform, tk = compile_module(module.transform, prefix + ("transform",))
        net, nk = compile_module(module.net, prefix + ("net",))

        def concat(p: Params, e: int | None, xs: Sequence[Tensor]) -> tuple[Tensor, bool]:
            x, stacked = transform(p, e, module.concatenated(*xs), False)
            return net(p, e, x, stacked)

        return concat, tk | nk
    if isinstance(module, FusedSenseEncoder):
        return _fused(module, prefix)
    raise Unsupported(type(module).__name__)


def _fused(module: nn.Module, prefix: Key) -> tuple[EncoderPlan, set[Key]]:
    """:class:`~sms.modules.encoders.FusedSenseEncoder`: one batched product per layer over (critic, sense)."""
    transform, tk = compile_module(module.transform, prefix + ("transform",), lambda: module.slots)
    if not isinstance(module.activation, _stateless_types()):
        raise Unsupported(type(module.activation).__name__)
    act = module.activation.forward
    n_layers = len(module.layers) // 2
    wks = [prefix + ("layers", str(2 * j)) for j in range(n_layers)]
    bks = [prefix + ("layers", str(2 * j + 1)) for j in range(n_layers)]
    senses, width, out = module.n_senses, module.width, module.out_features

    def fused(p: Params, e: int | None, xs: Sequence[Tensor]) -> tuple[Tensor, bool]:
        x, stacked = transform(p, e, module.concatenated(*xs), False)
        x = module.pad(x)
        batch = x.shape[1:-1] if stacked else x.shape[:-1]
        x = x.reshape(-1, senses, width).transpose(0, 1) if not stacked else \
            x.reshape(e, -1, senses, width).transpose(1, 2).reshape(e * senses, -1, width)
        for wk, bk in zip(wks, bks):
            w, b = p[wk], p[bk]
            if e is None:
                x = act(torch.baddbmm(b.unsqueeze(1), x, w))
                continue
            if not stacked:  # the critics share the input: one copy of it per critic
                x, stacked = x.unsqueeze(0).expand(e, *x.shape).reshape(e * senses, *x.shape[1:]), True
            x = act(torch.baddbmm(b.reshape(e * senses, 1, -1), x, w.reshape(e * senses, *w.shape[2:])))
        if e is None:
            return x.transpose(0, 1).reshape(*batch, out), False
        return x.view(e, senses, -1, x.shape[-1]).transpose(1, 2).reshape(e, *batch, out), True

    return fused, tk | set(wks) | set(bks) | {prefix + ("index",), prefix + ("slots",)}  # (constants of the module)


def _module_keys(module: nn.Module, prefix: Key) -> set[Key]:
    names = [n for n, _ in module.named_parameters()] + [n for n, _ in module.named_buffers()]
    return {prefix + tuple(n.split(".")) for n in names}


def _columns_product(w: Tensor, e: int | None, x: Tensor, stacked: bool) -> tuple[Tensor, bool]:
    """``W x`` without a bias for a block of columns ``w`` of a head's first ``nn.Linear`` (a view of its
    weight: ``(out, cols)``, or ``(E, out, cols)`` stacked), read in place (no copy of the block)."""
    if e is None:
        return F.linear(x, w), False
    if not stacked:  # the critics share the input: one batched product against the E blocks
        return torch.matmul(x.unsqueeze(0), w.transpose(1, 2)), True
    return torch.bmm(x.reshape(e, -1, x.shape[-1]), w.transpose(1, 2)).view(*x.shape[:-1], w.shape[-2]), True


class QPlan:
    """The two halves of a :class:`~sms.modules.critic.QNet`'s forward over given parameters.

    ``encode(p, e, entries) -> (features, stacked)`` (the critic's encoder; ``None`` for heads
    that read a shared encoder's features) and ``head(p, e, features, stacked, action) -> (E, *batch)``
    (the Q values).  Splitting them lets a loss encode the observations once and ask the
    critics about two actions (the replayed one and the policy's).

    The head's first layer is applied in two parts, ``W_f features + b`` (:meth:`features_part`) and
    ``W_a action``, so that a loss asking the same critics about two actions in the same states computes
    the larger, features part once (the TD loss's, detached, for the actor loss; walk on ``myolegs``:
    640 feature columns against 80 action ones) and differentiates the actor loss through the action's
    columns only.  The sum is the concatenated product's, in another order of additions.
    """

    def __init__(self, encode: EncoderPlan | None, head: Plan, action_transform, first: Key | None = None,
                 n_features: int | None = None, rest: Plan | None = None):
        self.encode, self._head, self.action_transform = encode, head, action_transform
        self.split = first is not None
        if self.split:
            self._weight, self._bias, self._rest, self._n_features = first + ("weight",), first + ("bias",), rest, n_features
            self._last: tuple | None = None  # (weight, its version, grad mode, its two blocks)

    def _blocks(self, p: Params) -> tuple[Tensor, Tensor]:
        """The first layer's weight as (features columns, action columns): the last ``split`` is reused while
        the same weight, unchanged, is asked for in the same grad mode (the TD loss's :meth:`features_part`,
        then its :meth:`head`), so the backward joins the two blocks' gradients (a ``cat``) instead of filling
        a zero weight-sized gradient per block."""
        w = p[self._weight]
        last = self._last
        if last is None or last[0] is not w or last[1] != w._version or last[2] != torch.is_grad_enabled():
            blocks = w.split([self._n_features, w.shape[-1] - self._n_features], dim=-1)
            last = self._last = (w, w._version, torch.is_grad_enabled(), blocks)
        return last[3]

    def features_part(self, p: Params, e: int | None, features: Tensor, stacked: bool) -> tuple[Tensor, bool]:
        """``W_f features + b`` of the head's first layer (``(E, *batch, width)`` stacked, or ``(*batch,
        width)`` when ``e`` is None); only with :attr:`split`."""
        y, stacked = _columns_product(self._blocks(p)[0], e, features, stacked)
        b = p[self._bias]
        return y + (b if e is None else b.view(e, *(1,) * (y.dim() - 2), b.shape[-1])), stacked

    def head(self, p: Params, e: int | None, features: Tensor, stacked: bool, action: Tensor,
             partial: "tuple[Tensor, bool] | None" = None) -> Tensor:
        """Q of every critic for ``action``; ``partial``: :meth:`features_part` of these ``features`` with
        these parameters' values, when the caller has it (``features`` is then not read)."""
        if self.action_transform is not None:
            action = self.action_transform(action)
        if not self.split:
            x, stacked = _join([(features, stacked), (action, False)], e)
            return self._head(p, e, x, stacked)[0].squeeze(-1).float()
        y, stacked = self.features_part(p, e, features, stacked) if partial is None else partial
        with full_precision(action) as a:  # (under optim.precision the action's columns stay float32: dQ/da)
            ya, _ = _columns_product(self._blocks(p)[1], e, a, False)
        with full_precision(y + ya) as x:  # (and the layers after the first)
            return self._rest(p, e, x, stacked)[0].squeeze(-1)


def compile_qnet(module: nn.Module) -> QPlan | None:
    """The :class:`QPlan` of a Q ``TensorDictModule`` (or a bare :class:`~sms.modules.critic.QNet`),
    or ``None`` when it holds a module a plan cannot express (or a parameter no plan reads)."""
    from tensordict.nn import TensorDictModuleBase

    from sms.modules.critic import QNet

    prefix: Key = ()
    root = module
    if isinstance(module, TensorDictModuleBase) and hasattr(module, "module"):
        prefix, module = ("module",), module.module
    if not isinstance(module, QNet):
        return None
    try:
        encode, ek = (None, set()) if module.encoder is None else compile_encoder(module.encoder,
                                                                                 prefix + ("encoder",))
        head, hk = compile_module(module.head, prefix + ("head",))
        split = {}
        children = list(module.head.named_children())
        if children and isinstance(children[0][1], nn.Linear) and children[0][1].bias is not None:
            name, first = children[0]
            n_features = module.features_width
            if 0 < n_features < first.in_features:
                tail = nn.Sequential()
                for n, child in children[1:]:
                    tail.add_module(n, child)
                rest, _ = compile_module(tail, prefix + ("head",))
                split = dict(first=prefix + ("head", name), n_features=n_features, rest=rest)
    except Unsupported:
        return None
    if _module_keys(root, ()) - (ek | hk):  # a parameter or buffer the plan would ignore
        return None
    return QPlan(encode, head, module.action_transform, **split)


def compile_plain_encoder(module: nn.Module) -> EncoderPlan | None:
    """The plan of an encoder layout (a bare module, or a ``TensorDictModule`` around one) over
    plain parameters (its target copy), or ``None`` when it cannot be expressed."""
    from tensordict.nn import TensorDictModuleBase

    prefix: Key = ()
    root = module
    if isinstance(module, TensorDictModuleBase) and hasattr(module, "module"):
        prefix, module = ("module",), module.module
    try:
        encode, keys = compile_encoder(module, prefix)
    except Unsupported:
        return None
    if _module_keys(root, ()) - keys:
        return None
    return encode
