"""The MuJoCo Warp backend: many worlds of one task stepped at once, with the composer backend's keys.

    env = sms.make_env("walk", body="myolegs", backend="warp", num_worlds=8, device="cpu")

:mod:`~sms.envs.warp.physics` is the adapter to ``warp`` / ``mujoco_warp``; :mod:`~sms.envs.warp.senses`
reads the walker's senses from the batched data; :mod:`~sms.envs.warp.tasks` measures each task's reward
inputs and observables; :mod:`~sms.envs.warp.env` is the TorchRL env.  Importing this package does not
import warp (only building an env does).
"""
from sms.envs.warp.physics import INSTALL_HINT, WarpUnavailable, check_model, warp_installed

__all__ = ["INSTALL_HINT", "WarpEnv", "WarpUnavailable", "check_model", "make_warp_env", "warp_installed"]


def __getattr__(name):
    if name in ("WarpEnv", "make_warp_env"):
        from sms.envs.warp import env

        return getattr(env, name)
    raise AttributeError(name)
