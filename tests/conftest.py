"""Shared test set-up: headless EGL rendering, quiet logs, small thread pools."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from sms._preload import preload_triton  # noqa: E402

preload_triton()  # before any test module imports dm_control (EGL): see sms/_preload.py

import torch  # noqa: E402

torch.set_num_threads(1)
