"""The Q critics: Q(observation [+ privileged state], excitation).

The critics have their own encoders (no weights shared with the actor), so the actor
and critic losses move disjoint parameter sets.  Twin critics are independently
initialised; the loss stacks their parameters (TorchRL's layout) and runs both in one
batched forward (:mod:`sms.modules.functional`).  :data:`CRITICS` (``model.critic.name``)
says whether the twin critics share one encoder:

* ``twin_q``: each critic has its own encoder (TorchRL's and the SAC paper's layout);
* ``twin_q_shared``: one encoder for both critics, with a Q head each (stable-baselines3
  shares its critics' features extractor the same way).  The encoder is trained by the
  critic loss only (the sum of both critics' TD errors): the actor loss asks the critics
  with detached parameters, as ``SACLoss`` does, so the actor cannot reshape the critics'
  features to raise its own Q.  It has its own target copy, Polyak-averaged with the heads.
  The actor keeps its own encoder.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from sms.modules.actor import EXCITATION_KEY
from sms.modules.encoders import EncoderConfig, NestedKey, make_encoder, mlp
from sms.registry import Registry

STATE_ACTION_VALUE_KEY = "state_action_value"
#: where a shared critic encoder's features go when the critics run through TorchRL's functional path
CRITIC_FEATURES_KEY = "critic_features"


class QNet(nn.Module):
    """``forward(*entries, excitation) -> (*batch, 1)``; with ``features`` (an int) a head over a
    shared encoder's features instead: ``forward(features, excitation)``."""

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *,
                 hidden: Sequence[int], encoders: Mapping[str, EncoderConfig],
                 default_encoder: EncoderConfig, activation: type[nn.Module], layout: str = "per_sense",
                 features: int | None = None):
        super().__init__()
        if features is None:
            self.encoder = make_encoder(layout, keys, shapes, encoders, default_encoder, activation)
            width = self.encoder.out_features
        else:
            self.encoder, width = None, int(features)
        self.features_width = width  # the head's first inputs are the features, then the excitation
        self.head = mlp(width + n_units, hidden, 1, activation)
        #: optional parameter-free map applied to the action input (the flat reference sets the
        #: policy's action -> excitation map here, so a plain SACLoss asks about applied excitations)
        self.action_transform = None

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        *entries, excitation = inputs
        if self.action_transform is not None:
            excitation = self.action_transform(excitation)
        features = entries[0] if self.encoder is None else self.encoder(*entries)
        return self.head(torch.cat([features, excitation], dim=-1))


def make_qvalue(keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *,
                hidden: Sequence[int], encoders: Mapping[str, EncoderConfig], default_encoder: EncoderConfig,
                activation: type[nn.Module], action_key: NestedKey = EXCITATION_KEY,
                layout: str = "per_sense") -> TensorDictModule:
    """One Q network as a TensorDictModule writing ``"state_action_value"``."""
    net = QNet(keys, shapes, n_units, hidden=hidden, encoders=encoders, default_encoder=default_encoder,
               activation=activation, layout=layout)
    return TensorDictModule(net, in_keys=[*keys, action_key], out_keys=[STATE_ACTION_VALUE_KEY])


@dataclass
class Critics:
    """What a :data:`CRITICS` entry builds: the Q networks (one per twin) and, when they share it,
    the encoder (a TensorDictModule from the critic entries to :data:`CRITIC_FEATURES_KEY`)."""

    qvalues: list[TensorDictModule]
    encoder: TensorDictModule | None = None


CriticFactory = Callable[..., Critics]
#: critic layouts (``model.critic.name``)
CRITICS: Registry[CriticFactory] = Registry("critic")


@CRITICS.register("twin_q")
def twin_q(keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *, num: int,
           hidden: Sequence[int], encoders: Mapping[str, EncoderConfig], default_encoder: EncoderConfig,
           activation: type[nn.Module], layout: str = "per_sense") -> Critics:
    """``num`` critics, each with its own encoder."""
    return Critics([make_qvalue(keys, shapes, n_units, hidden=hidden, encoders=encoders,
                                default_encoder=default_encoder, activation=activation, layout=layout)
                    for _ in range(num)])


@CRITICS.register("twin_q_shared")
def twin_q_shared(keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *, num: int,
                  hidden: Sequence[int], encoders: Mapping[str, EncoderConfig], default_encoder: EncoderConfig,
                  activation: type[nn.Module], layout: str = "per_sense") -> Critics:
    """One encoder, ``num`` Q heads over its features (trained by the critic loss only)."""
    encoder = make_encoder(layout, keys, shapes, encoders, default_encoder, activation)
    heads = [TensorDictModule(QNet(keys, shapes, n_units, hidden=hidden, encoders=encoders,
                                   default_encoder=default_encoder, activation=activation,
                                   features=encoder.out_features),
                              in_keys=[CRITIC_FEATURES_KEY, EXCITATION_KEY], out_keys=[STATE_ACTION_VALUE_KEY])
             for _ in range(num)]
    return Critics(heads, TensorDictModule(encoder, in_keys=list(keys), out_keys=[CRITIC_FEATURES_KEY]))
