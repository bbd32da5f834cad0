"""Sense encoders and the encoder layouts that feed a trunk or a Q head.

An *encoder layout* (:data:`LAYOUTS`) decides how the entries a network sees
(``("observation", <sense>)``, or privileged ``("state", <name>)`` for the critics)
become one feature vector:

* ``per_sense`` (:class:`MultiEncoder`): every entry gets its own encoder, built from the
  entry's spec by a factory in :data:`ENCODERS`, and the encodings are concatenated;
* ``concat`` (:class:`ConcatEncoder`): the entries are flattened and concatenated, the
  input transform (symlog, standardize) applies to the concatenation, and one MLP
  encodes it: one matrix product per layer instead of one per sense;
* ``per_sense_fused`` (:class:`FusedSenseEncoder`): the ``per_sense`` networks (an MLP per
  sense) computed as one batched matrix product per layer for all senses.

A layout has the signature ``layout(keys, shapes, encoders, default, activation) -> nn.Module``
and returns a module called with the entries as positional tensors (in the order of
``keys``), with ``keys`` and ``out_features`` attributes and an ``entry_widths()`` method: per entry,
its flattened input width and its own encoding width (``None`` where the entries share one encoding,
``concat``).  A per-entry factory of
:data:`ENCODERS` has the signature::

    factory(in_shape: torch.Size, cfg: EncoderConfig, activation: type[nn.Module]) -> nn.Module

and returns a module mapping ``(*batch, *in_shape)`` to ``(*batch, out_features)``
with an ``out_features`` attribute.  Adding an encoder (e.g. the frozen vision
encoder) or a layout is one registered factory plus one YAML file.
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from sms.config import EncoderConfig  # how one entry is encoded (the schema of model.encoder)
from sms.registry import Registry

NestedKey = str | tuple[str, ...]

ACTIVATIONS: Registry[type[nn.Module]] = Registry("activation")
for _name, _cls in {
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "tanh": nn.Tanh,
    "silu": nn.SiLU,
    "gelu": nn.GELU,
    "leaky_relu": nn.LeakyReLU,
}.items():
    ACTIVATIONS.register(_name, _cls)


EncoderFactory = Callable[[torch.Size, EncoderConfig, type[nn.Module]], nn.Module]
ENCODERS: Registry[EncoderFactory] = Registry("encoder")


def mlp(in_features: int, hidden: Sequence[int], out_features: int | None,
        activation: type[nn.Module], final_activation: bool = False) -> nn.Sequential:
    """Linear layers of sizes ``hidden`` (each followed by ``activation``), then an optional output layer."""
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), activation()]
        width = h
    if out_features is not None:
        layers.append(nn.Linear(width, out_features))
        if final_activation:
            layers.append(activation())
        width = out_features
    net = nn.Sequential(*layers)
    net.out_features = width
    return net


class _Flatten(nn.Module):
    """Flattens the trailing feature dimensions of one entry (none for vectors)."""

    def __init__(self, in_shape: torch.Size):
        super().__init__()
        self.n_dims = len(in_shape)
        self.out_features = int(in_shape.numel())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.n_dims == 1:
            return x
        if self.n_dims == 0:
            return x.unsqueeze(-1)
        return x.flatten(-self.n_dims)


class Symlog(nn.Module):
    """``sign(x) * log(1 + |x|)``: senses span metres, radians and kilonewtons (muscle forces reach
    ~2 kN while lengths are ~0.2 m); symlog brings them to one scale without running statistics,
    and is the identity near zero, so small signals (a 2 cm target offset) pass unchanged."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sign(x) * torch.log1p(x.abs())


class Standardize(nn.Module):
    """``(x - mean) / std``, clipped to +-``clip``, with statistics fitted once on sample inputs.

    Symlog equalises orders of magnitude but not spreads: a 3 cm target offset stays
    ~0.03 beside joint angles of ~1 and forces of ~5 after symlog, and the networks
    are slow to pick it up.  The statistics are *fitted once* (``fit``) on inputs from
    a short random-excitation rollout before the networks are copied into the loss
    (so actor, critics and target critics share them), then stay fixed: stored
    transitions never change meaning.  They are buffers, saved in checkpoints.
    Unfitted, the module is the identity.
    """

    def __init__(self, n_features: int, clip: float = 10.0, min_std: float = 1e-2):
        super().__init__()
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self.clip, self.min_std = float(clip), float(min_std)

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.numel()).to(self.mean)
        finite = torch.isfinite(x).all(-1)
        x = x[finite]
        if x.shape[0] < 2:
            raise ValueError("Standardize.fit needs at least 2 finite samples")
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0).clamp_min(self.min_std))
        self.fitted.fill_(True)

    def forward(self, x: torch.Tensor, slots: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` standardised; ``slots``: ``x`` holds only the features at these positions of the layout."""
        mean, std = (self.mean, self.std) if slots is None else (self.mean[slots], self.std[slots])
        return ((x - mean) / std).clamp(-self.clip, self.clip)


def transform_at(transform: nn.Module, x: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
    """``transform`` (an input transform of :data:`INPUT_TRANSFORMS`, over a wider layout) applied to the
    features of that layout at ``slots`` only: every layer is elementwise, and a :class:`Standardize`
    reads its statistics at ``slots``."""
    for layer in _flat_layers([transform]):
        if isinstance(layer, Standardize):
            x = layer(x, slots)
        elif isinstance(layer, (Symlog, nn.Identity)):
            x = layer(x)
        else:
            raise TypeError(f"transform_at: {type(layer).__name__} is not an elementwise input transform")
    return x


def _symlog_standardize(n: int) -> nn.Module:
    return nn.Sequential(Symlog(), Standardize(n))


# name -> factory(n_features) of the input transform of the mlp encoder
INPUT_TRANSFORMS: dict[str, Callable[[int], nn.Module]] = {
    "symlog": lambda n: Symlog(),
    "none": lambda n: nn.Identity(),
    "standardize": _symlog_standardize,  # symlog, then z-score with statistics fitted once
}


@torch.no_grad()
def fit_standardizers(module: nn.Module, inputs: Sequence[torch.Tensor]) -> int:
    """Fit every :class:`Standardize` of the encoders (any layout) ``module`` holds on ``inputs``
    (one tensor per entry, in the encoder's key order); returns how many were fitted."""
    return sum(enc.fit_standardizers(inputs) for enc in module.modules()
               if isinstance(enc, (MultiEncoder, ConcatEncoder, FusedSenseEncoder)))


@torch.no_grad()
def _fit_first_standardize(module: nn.Module, x: torch.Tensor) -> int:
    """Run ``x`` through ``module``'s layers up to its first :class:`Standardize` and fit that one on it."""
    layers = list(module) if isinstance(module, nn.Sequential) else [module]
    for layer in _flat_layers(layers):
        if isinstance(layer, Standardize):
            layer.fit(x)
            return 1
        x = layer(x)
    return 0


def _flat_layers(layers):
    for layer in layers:
        if isinstance(layer, nn.Sequential):
            yield from _flat_layers(list(layer))
        else:
            yield layer


@ENCODERS.register("mlp")
def mlp_encoder(in_shape: torch.Size, cfg: EncoderConfig, activation: type[nn.Module]) -> nn.Module:
    """Flatten, transform the input (symlog, standardize or none), then an MLP ending in ``activation`` (bounded-below features)."""
    flat = _Flatten(in_shape)
    if cfg.input_transform not in INPUT_TRANSFORMS:
        raise ValueError(f"unknown input_transform {cfg.input_transform!r}; valid choices: "
                         f"{', '.join(INPUT_TRANSFORMS)}")
    net = mlp(flat.out_features, cfg.hidden_sizes, cfg.out_features, activation, final_activation=True)
    seq = nn.Sequential(flat, INPUT_TRANSFORMS[cfg.input_transform](flat.out_features), net)
    seq.out_features = net.out_features
    return seq


@ENCODERS.register("identity")
def identity_encoder(in_shape: torch.Size, cfg: EncoderConfig, activation: type[nn.Module]) -> nn.Module:
    """The raw entry, flattened: for small senses that need no encoding of their own."""
    return _Flatten(in_shape)


def encoder_config_for(key: NestedKey, encoders: Mapping[str, EncoderConfig],
                       default: EncoderConfig) -> EncoderConfig:
    """The config of the entry ``key``: ``encoders`` is looked up by the dotted key
    (``"state.com"``), then by the last name (``"joint_pos"``), else ``default``."""
    key = (key,) if isinstance(key, str) else tuple(key)
    for name in (".".join(key), key[-1]):
        if name in encoders:
            return encoders[name]
    return default


class MultiEncoder(nn.Module):
    """Layout ``per_sense``: encodes each entry with its own encoder and concatenates the encodings.

    Called with the entries as positional tensors, in the order of ``keys``.
    """

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size],
                 encoders: Mapping[str, EncoderConfig], default: EncoderConfig,
                 activation: type[nn.Module]):
        super().__init__()
        if not keys:
            raise ValueError("MultiEncoder needs at least one input entry")
        self.keys = list(keys)
        self.encoders = nn.ModuleList(
            ENCODERS.get(encoder_config_for(k, encoders, default).name)(
                torch.Size(s), encoder_config_for(k, encoders, default), activation)
            for k, s in zip(keys, shapes)
        )
        self.out_features = sum(e.out_features for e in self.encoders)
        self._in_widths = [int(torch.Size(s).numel()) for s in shapes]

    def entry_widths(self) -> list[tuple[int, int | None]]:
        """(flattened input width, encoding width) of each entry, in key order."""
        return [(n, e.out_features) for n, e in zip(self._in_widths, self.encoders)]

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if len(self.encoders) == 1:
            return self.encoders[0](inputs[0])
        return torch.cat([enc(x) for enc, x in zip(self.encoders, inputs)], dim=-1)

    def fit_standardizers(self, inputs: Sequence[torch.Tensor]) -> int:
        return sum(_fit_first_standardize(enc, x) for enc, x in zip(self.encoders, inputs))


class ConcatEncoder(nn.Module):
    """Layout ``concat``: flatten every entry, concatenate, transform, then one MLP.

    The input transform of ``default`` (symlog, standardize or none) is applied to the
    concatenation: both are per feature, so this equals transforming each sense first.
    The MLP (``default.hidden_sizes`` then ``default.out_features``, each followed by
    ``activation``) sees every sense at once, so its first layer is one matrix product
    over all features instead of one small product per sense (7 for reach).  Entries
    must be vectors or small arrays (images reach the networks as a frozen CNN's
    features, :class:`sms.modules.vision.VisionFeatures`); per-sense overrides
    (``encoders``) belong to the ``per_sense`` layout and are refused here.
    """

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size],
                 encoders: Mapping[str, EncoderConfig], default: EncoderConfig,
                 activation: type[nn.Module]):
        super().__init__()
        _vector_entries_only("concat", keys, shapes, encoders, default)
        self.keys = list(keys)
        self.flatten = nn.ModuleList(_Flatten(torch.Size(s)) for s in shapes)
        n = sum(f.out_features for f in self.flatten)
        self.transform = INPUT_TRANSFORMS[default.input_transform](n)
        self.net = mlp(n, default.hidden_sizes, default.out_features, activation, final_activation=True)
        self.out_features = self.net.out_features

    def entry_widths(self) -> list[tuple[int, int | None]]:
        """(flattened input width, ``None``: one encoding of all entries) of each entry, in key order."""
        return [(f.out_features, None) for f in self.flatten]

    def concatenated(self, *inputs: torch.Tensor) -> torch.Tensor:
        xs = [x if f.n_dims == 1 else f(x) for f, x in zip(self.flatten, inputs)]  # vectors need no flattening
        return xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.net(self.transform(self.concatenated(*inputs)))

    def fit_standardizers(self, inputs: Sequence[torch.Tensor]) -> int:
        return _fit_first_standardize(self.transform, self.concatenated(*inputs))


def _vector_entries_only(layout: str, keys, shapes, encoders, default) -> None:
    """The checks of the layouts that encode every entry alike: no per-sense overrides, no images."""
    if not keys:
        raise ValueError(f"the {layout} layout needs at least one input entry")
    overridden = [k for k in keys if encoder_config_for(k, encoders, default) is not default]
    if overridden:
        raise ValueError(f"per-sense encoder overrides {overridden} need the per_sense layout; "
                         f"the {layout} layout encodes every entry alike")
    images = [k for k, s in zip(keys, shapes) if len(s) == 3 and s[-1] == 3]
    if images:
        raise ValueError(f"the {layout} layout takes vector entries, not images {images}; encode images with "
                         f"a frozen visual backbone (model/encoder=efficientnet_lite0: VisionFeatures turns "
                         f"them into feature vectors) or use the per_sense layout")
    if default.input_transform not in INPUT_TRANSFORMS:
        raise ValueError(f"unknown input_transform {default.input_transform!r}; valid choices: "
                         f"{', '.join(INPUT_TRANSFORMS)}")


class FusedSenseEncoder(nn.Module):
    """Layout ``per_sense_fused``: the ``per_sense`` networks — one MLP per sense (``default.hidden_sizes`` then
    ``default.out_features``, each layer followed by ``activation``), the encodings concatenated in key
    order — computed as one batched matrix product per layer for all senses instead of one per sense.

    The senses are zero-padded to the widest one (one ``index_select`` of their concatenation), the
    input transform applies per feature as in ``per_sense``, and layer ``j`` holds the weights of all
    senses stacked, ``(S, in_j, out_j)`` (``layers``: weight, bias of each layer in turn).  Each sense's
    block is initialised as its own ``nn.Linear`` would be (fan-in of the sense), the padded rows of
    the first layer are zeros and stay zeros (their inputs are zeros, so their gradients are too):
    the function and its initial distribution are those of ``per_sense``, with the padding's unused
    weights on top.  Entries must be vectors or small arrays; per-sense overrides are refused.
    """

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size],
                 encoders: Mapping[str, EncoderConfig], default: EncoderConfig,
                 activation: type[nn.Module]):
        super().__init__()
        _vector_entries_only("per_sense_fused", keys, shapes, encoders, default)
        self.keys = list(keys)
        self.flatten = nn.ModuleList(_Flatten(torch.Size(s)) for s in shapes)
        sizes = [f.out_features for f in self.flatten]
        self.n_senses, self.width = len(sizes), max(sizes)
        total, index, offset = sum(sizes), [], 0
        for n in sizes:  # sense i occupies slots [i * width, i * width + n); the rest read a zero column
            index += list(range(offset, offset + n)) + [total] * (self.width - n)
            offset += n
        self.register_buffer("index", torch.tensor(index), persistent=False)
        # the padded slot of each real feature: the input transform runs on these alone (elementwise, and the
        # padded slots' zeros would become zeros: symlog(0) = 0, and a fitted z-score has mean 0 there, whose
        # output the first layer's zero rows ignore either way), 447 features instead of 800 for walk's senses
        slots = [i * self.width + j for i, n in enumerate(sizes) for j in range(n)]
        self.register_buffer("slots", torch.tensor(slots), persistent=False)
        self.transform = INPUT_TRANSFORMS[default.input_transform](self.n_senses * self.width)
        self.layers = nn.ParameterList()
        outs = [*default.hidden_sizes, default.out_features]
        for j, out in enumerate(outs):
            fan_ins = sizes if j == 0 else [outs[j - 1]] * len(sizes)
            rows = self.width if j == 0 else outs[j - 1]
            weight = torch.zeros(len(sizes), rows, out)
            bias = torch.zeros(len(sizes), out)
            for i, fan_in in enumerate(fan_ins):
                lin = nn.Linear(fan_in, out)
                weight[i, :fan_in] = lin.weight.data.t()
                bias[i] = lin.bias.data
            self.layers.append(nn.Parameter(weight))
            self.layers.append(nn.Parameter(bias))
        self.activation = activation()
        self.out_features = self.n_senses * outs[-1]

    def entry_widths(self) -> list[tuple[int, int | None]]:
        """(flattened input width, encoding width) of each entry, in key order."""
        return [(f.out_features, self.out_features // self.n_senses) for f in self.flatten]

    def concatenated(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The entries flattened side by side, unpadded: ``(*batch, sum of widths)``."""
        xs = [x if f.n_dims == 1 else f(x) for f, x in zip(self.flatten, inputs)]
        return xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1)

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        """Concatenated features (:meth:`concatenated`) zero-padded, each sense to the widest: ``(*batch, S * width)``."""
        return F.pad(x, (0, 1)).index_select(-1, self.index)

    def padded(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The entries side by side, each zero-padded to the widest: ``(*batch, S * width)``."""
        return self.pad(self.concatenated(*inputs))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        x = self.pad(transform_at(self.transform, self.concatenated(*inputs), self.slots))
        batch = x.shape[:-1]
        x = x.reshape(-1, self.n_senses, self.width).transpose(0, 1)  # (S, B, width)
        for j in range(0, len(self.layers), 2):
            x = self.activation(torch.baddbmm(self.layers[j + 1].unsqueeze(1), x, self.layers[j]))
        return x.transpose(0, 1).reshape(*batch, self.out_features)

    def fit_standardizers(self, inputs: Sequence[torch.Tensor]) -> int:
        return _fit_first_standardize(self.transform, self.padded(*inputs))


LayoutFactory = Callable[[Sequence[NestedKey], Sequence[torch.Size], Mapping[str, EncoderConfig], EncoderConfig,
                          type[nn.Module]], nn.Module]
#: encoder layouts (``model.encoder.layout``): how the entries of one network become its features
LAYOUTS: Registry[LayoutFactory] = Registry("encoder layout")
LAYOUTS.register("per_sense", MultiEncoder)
LAYOUTS.register("concat", ConcatEncoder)
LAYOUTS.register("per_sense_fused", FusedSenseEncoder)


def make_encoder(layout: str, keys: Sequence[NestedKey], shapes: Sequence[torch.Size],
                 encoders: Mapping[str, EncoderConfig], default: EncoderConfig,
                 activation: type[nn.Module]) -> nn.Module:
    """The encoder of one network in ``layout`` (a key of :data:`LAYOUTS`)."""
    return LAYOUTS.get(layout)(keys, shapes, encoders, default, activation)

