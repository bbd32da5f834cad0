"""The figure every evaluation writes, whatever the task: its reward terms over the episodes.

``episodes.png`` (in the run directory, by ``python -m sms.evaluate``): one panel
per reward term, the term at each control step of every evaluated episode (thin
lines) and their mean (thick line), plus a panel with each episode's return,
successful episodes in green.  For ``reach`` the ``distance`` panel is minus the
fingertip-target distance in metres, so a trained policy's line rises towards 0.
Tasks with their own report (``walk``, ``manip``, ``bike``) write their figures
beside it.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np


def episodes_figure(traces: Sequence[dict[str, Any]], control_timestep: float, path: str | Path,
                    title: str = "") -> str:
    """Write the figure to ``path`` atomically and return its path.

    ``traces``: one ``{"terms": {term: [value at each step]}, "return": float, "success": float}``
    per episode (what :func:`sms.evaluate.evaluate` collects with ``traces=[]``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    terms = list(traces[0]["terms"]) if traces else []
    returns = [float(tr["return"]) for tr in traces]
    successes = [float(tr["success"]) for tr in traces]
    panels = len(terms) + 1
    cols = min(3, panels)
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    flat = axes.ravel()
    for ax, term in zip(flat, terms):
        series = [np.asarray(tr["terms"][term], dtype=float) for tr in traces]
        for s in series:
            ax.plot(np.arange(len(s)) * control_timestep, s, color="0.6", lw=0.6)
        n = min(len(s) for s in series)
        if n:
            ax.plot(np.arange(n) * control_timestep, np.mean([s[:n] for s in series], axis=0), color="C0", lw=2,
                    label="mean")
        ax.set(title=term, xlabel="time (s)", ylabel="term value")
    ax = flat[len(terms)]
    colours = ["tab:green" if s > 0.5 else "tab:red" for s in successes]
    ax.bar(np.arange(len(returns)), returns, color=colours)
    ax.set(title=f"return (success {np.mean(successes):.0%} in green)", xlabel="episode", ylabel="return")
    for extra in flat[panels:]:
        extra.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return str(path)
