"""sms: human sensory-musculoskeletal modelling and control.

Heavy imports (MuJoCo, dm_control, torch) happen lazily, so ``import sms`` is cheap
and has no side effects.
"""
from __future__ import annotations

from sms._preload import preload_triton

# Not a convenience: triton must be loaded before Mesa's EGL (dm_control rendering) or the
# process segfaults later, whichever sms module is imported first (see sms/_preload.py).
preload_triton()

__version__ = "0.1.0"

__all__ = ["make_env", "__version__"]


def make_env(*args, **kwargs):
    """Build a TorchRL environment for a task; see :func:`sms.envs.torchrl.make_env`."""
    from sms.envs.torchrl import make_env as _make_env

    return _make_env(*args, **kwargs)
