"""Shared test set-up: headless EGL rendering, quiet logs, small thread pools."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from sms._preload import preload_triton  # noqa: E402

preload_triton()  # before any test module imports dm_control (EGL): see sms/_preload.py

import torch  # noqa: E402

torch.set_num_threads(1)

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.fixture
def run_notebook(monkeypatch):
    """``run_notebook(name, params)`` executes ``notebooks/<name>.ipynb`` in a fresh kernel; the
    notebooks read their parameters from ``SMS_*`` environment variables, which the kernel inherits
    (set for the test only)."""

    def run(name: str, params: dict[str, str]):
        import nbformat
        from nbclient import NotebookClient

        for key, value in {"MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", **params}.items():
            monkeypatch.setenv(key, str(value))
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        NotebookClient(nb, timeout=600, kernel_name="python3").execute()
        return nb

    return run
