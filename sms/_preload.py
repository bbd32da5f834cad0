"""Load order of native libraries that would otherwise crash the process.

CUDA builds of torch ship ``triton``, whose ``libtriton`` bundles its own LLVM;
Mesa's EGL driver (headless rendering, ``MUJOCO_GL=egl``) loads the system LLVM.
When EGL is loaded first, a later ``import triton`` (which tensordict triggers
through ``torch._dynamo``) segfaults.  Loading triton first is safe both ways, so
the packages of ``sms`` that lead to dm_control call :func:`preload_triton`.
"""
from __future__ import annotations

import importlib.util


def preload_triton() -> None:
    """Import triton now if it is installed (CPU-only torch builds don't have it)."""
    if importlib.util.find_spec("triton") is not None:
        import triton  # noqa: F401
