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


class QPlan:
    """The two halves of a :class:`~sms.modules.critic.QNet`'s forward over given parameters.

    ``encode(p, e, entries) -> (features, stacked)`` (the critic's encoder; ``None`` for heads
    that read a shared encoder's features) and ``head(p, e, features, stacked, action) -> (E, *batch)``
    (the Q values).  Splitting them lets a loss encode the observations once and ask the
    critics about two actions (the replayed one and the policy's).
    """

    def __init__(self, encode: EncoderPlan | None, head: Plan, action_transform):
        self.encode, self._head, self.action_transform = encode, head, action_transform

    def head(self, p: Params, e: int | None, features: Tensor, stacked: bool, action: Tensor) -> Tensor:
        if self.action_transform is not None:
            action = self.action_transform(action)
        x, stacked = _join([(features, stacked), (action, False)], e)
        return self._head(p, e, x, stacked)[0].squeeze(-1)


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
    except Unsupported:
        return None
    if _module_keys(root, ()) - (ek | hk):  # a parameter or buffer the plan would ignore
        return None
    return QPlan(encode, head, module.action_transform)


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
