"""The Q critic: Q(observation [+ privileged state], excitation).

The critic has its own encoders (no weights shared with the actor), so the
actor and critic losses move disjoint parameter sets.  Twin critics are two
independently initialised copies, stacked by the loss and run with vmap.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from sms.modules.actor import EXCITATION_KEY
from sms.modules.encoders import EncoderConfig, MultiEncoder, NestedKey, mlp

STATE_ACTION_VALUE_KEY = "state_action_value"


class QNet(nn.Module):
    """``forward(*entries, excitation) -> (*batch, 1)``."""

    def __init__(self, keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *,
                 hidden: Sequence[int], encoders: Mapping[str, EncoderConfig],
                 default_encoder: EncoderConfig, activation: type[nn.Module]):
        super().__init__()
        self.encoder = MultiEncoder(keys, shapes, encoders, default_encoder, activation)
        self.head = mlp(self.encoder.out_features + n_units, hidden, 1, activation)
        #: optional parameter-free map applied to the action input (the flat reference sets the
        #: policy's action -> excitation map here, so a plain SACLoss asks about applied excitations)
        self.action_transform = None

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        *entries, excitation = inputs
        if self.action_transform is not None:
            excitation = self.action_transform(excitation)
        return self.head(torch.cat([self.encoder(*entries), excitation], dim=-1))


def make_qvalue(keys: Sequence[NestedKey], shapes: Sequence[torch.Size], n_units: int, *,
                hidden: Sequence[int], encoders: Mapping[str, EncoderConfig], default_encoder: EncoderConfig,
                activation: type[nn.Module], action_key: NestedKey = EXCITATION_KEY) -> TensorDictModule:
    """One Q network as a TensorDictModule writing ``"state_action_value"``."""
    net = QNet(keys, shapes, n_units, hidden=hidden, encoders=encoders, default_encoder=default_encoder,
               activation=activation)
    return TensorDictModule(net, in_keys=[*keys, action_key], out_keys=[STATE_ACTION_VALUE_KEY])
