"""The update's arithmetic precision (``optim.precision``): float32, or bfloat16 matrix products.

With ``bfloat16`` the losses' forward runs under ``torch.autocast`` (:func:`update_autocast`), so the
matrix products of the sense encoders, the actor's trunk and the critics' first layers run in bfloat16
(a core with AVX-512 BF16 or AMX does them 2-3x faster than float32; so does a GPU), and their backward
follows.  What a small rounding error would bias stays in float32 (:func:`full_precision`): the actor's
heads (the distributions' locations and scales, so the log-probabilities), the critics' first layer over the
action's columns (the actor's gradient dQ/da goes through them) and their layers after the first (so the Q
values and the TD targets: at bfloat16's 8 bits a Q of 150 is rounded to 0.5-1), the losses, the parameters,
their gradients and the optimiser's state.  The policy acting in the environment
is float32 either way.
"""
from __future__ import annotations

import contextlib

import torch

#: ``optim.precision`` -> the autocast dtype of the update's matrix products (None: float32 throughout)
PRECISIONS: dict[str, "torch.dtype | None"] = {"float32": None, "bfloat16": torch.bfloat16}


def update_autocast(device_type: str, precision: str):
    """The context of one update's forward: autocast to the precision's dtype, or nothing for float32."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid choices: {', '.join(PRECISIONS)}")
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device_type, dtype=dtype)


@contextlib.contextmanager
def full_precision(x: torch.Tensor):
    """Compute in float32 whatever runs inside, when an autocast region is active on ``x``'s device;
    yields ``x`` as float32 (``x`` itself when nothing is to change)."""
    device_type = x.device.type
    if not torch.is_autocast_enabled(device_type):
        yield x
        return
    with torch.autocast(device_type=device_type, enabled=False):
        yield x.float()
