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


def make_env(task: str, *args, backend: str = "composer", num_worlds: int = 1, **kwargs):
    """A TorchRL environment for a task.

    ``backend="composer"`` (the default): :func:`sms.envs.torchrl.make_env` (C MuJoCo, one world per env,
    ``num_envs`` processes).  ``backend="warp"``: :func:`sms.envs.warp.make_warp_env`, one env of
    ``num_worlds`` worlds stepped at once by MuJoCo Warp on ``device`` (``batch_size=[num_worlds]``, the
    same keys and specs).
    """
    from sms.envs.torchrl import ENV_BACKENDS

    if backend not in ENV_BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid choices: {', '.join(ENV_BACKENDS)}")
    if backend == "warp":
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError(f"num_envs must be 1 with backend='warp' (its worlds are num_worlds), "
                             f"got {kwargs['num_envs']}")
        kwargs.pop("num_envs", None)
        from sms.envs.warp import make_warp_env

        return make_warp_env(task, *args, num_worlds=num_worlds, **kwargs)
    if num_worlds != 1:
        raise ValueError(f"num_worlds is an option of backend='warp' (composer: num_envs), got {num_worlds}")
    from sms.envs.torchrl import make_env as _make_env

    return _make_env(task, *args, **kwargs)
