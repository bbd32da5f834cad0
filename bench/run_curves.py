"""Learning curves of a run from its CSV logs: episode length and return, success, why episodes end, reward terms.

    python -m bench.run_curves RUN_DIR [--out PNG]
    python -m bench.run_curves RUN_DIR RUN_DIR ... --labels A,B,... [--since-first] [--out PNG]   (runs side by side)

Reads ``RUN_DIR/logs/train/scalars/`` (TorchRL's CSV logger, ``logger=csv``: one ``step,value``
file per scalar; ``episode_end/<reason>`` are the shares of the last 20 episodes that ended each
way, ``reward_terms/<term>`` the per-step mean of each term in the last batch) and draws four
panels against frames.  Prints one JSON line: the path of the figure and, for the last logged
row, every episode metric and ending share.  Works on a run that is still going or was stopped.
With several runs (a before and an after, say), one figure overlays their episode length, return,
success and ``effort`` term, one line per run, and the JSON line has each run's last row.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def read_scalars(run_dir: Path) -> dict[str, list[tuple[float, float]]]:
    """name -> [(frames, value), ...] of every CSV scalar of the run."""
    root = run_dir / "logs" / "train" / "scalars"
    if not root.is_dir():
        raise FileNotFoundError(f"{root} does not exist: is {run_dir} a run directory with logger=csv?")
    out = {}
    for path in sorted(root.rglob("*.csv")):
        with open(path, newline="") as f:
            rows = [(float(r[0]), float(r[1])) for r in csv.reader(f) if len(r) == 2]
        out[path.relative_to(root).with_suffix("").as_posix()] = rows
    return out


def plot(scalars: dict, out: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    panels = [(ax[0, 0], ["episode_length"], "episode length (steps)"),
              (ax[0, 1], ["episode_return", "episode_success"], "return / success"),
              (ax[1, 0], sorted(k for k in scalars if k.startswith("episode_end/")), "share of endings (last 20)"),
              (ax[1, 1], sorted(k for k in scalars if k.startswith("reward_terms/")), "reward term per step")]
    for a, names, label in panels:
        for name in names:
            rows = scalars.get(name)
            if rows:
                a.plot([r[0] for r in rows], [r[1] for r in rows], label=name.split("/")[-1], lw=1)
        a.set_ylabel(label)
        if len(names) > 1:
            a.legend(fontsize=7)
    for a in ax[1]:
        a.set_xlabel("frames")
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


#: what the comparison figure overlays: (scalar, axis label)
COMPARED = (("episode_length", "episode length (steps)"), ("episode_return", "episode return"),
            ("episode_success", "success (last 20)"), ("reward_terms/effort", "effort term per step"))


def plot_compare(runs: dict[str, dict], out: Path, since_first: bool = False) -> Path:
    """One panel per :data:`COMPARED` scalar, one line per run (``label -> scalars``); ``since_first``: each
    run's frames counted from its own first logged row (runs continued from different checkpoints)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for a, (name, label) in zip(ax.ravel(), COMPARED):
        for run, scalars in runs.items():
            rows = scalars.get(name)
            if rows:
                x0 = _first(scalars) if since_first else 0.0
                a.plot([r[0] - x0 for r in rows], [r[1] for r in rows], label=run, lw=1)
        a.set_ylabel(label)
    ax[0, 0].legend(fontsize=7)
    for a in ax[1]:
        a.set_xlabel("frames since each run's first log" if since_first else "frames")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _last(scalars: dict) -> dict:
    return {k: rows[-1][1] for k, rows in scalars.items()
            if rows and (k.startswith("episode_") or k in ("frames", "updates", "stage"))}


def _first(scalars: dict) -> float:
    return min((rows[0][0] for rows in scalars.values() if rows), default=0)


def _frames(scalars: dict) -> float:
    return max((rows[-1][0] for rows in scalars.values() if rows), default=0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path, nargs="+")
    p.add_argument("--out", type=Path, default=None,
                   help="figure path (default: RUN_DIR/curves.png; with several runs, the first's compare.png)")
    p.add_argument("--labels", default=None, help="comma-separated legend labels, one per run (default: run names)")
    p.add_argument("--since-first", action="store_true",
                   help="with several runs: count each run's frames from its own first logged row (runs continued "
                        "from different checkpoints start together)")
    args = p.parse_args(argv)
    dirs = args.run_dir
    labels = args.labels.split(",") if args.labels else [d.name for d in dirs]
    if len(labels) != len(dirs) or len(set(labels)) != len(labels):
        print(f"error: --labels needs {len(dirs)} distinct comma-separated labels, one per run, got {args.labels!r}",
              file=sys.stderr)
        return 2
    try:
        runs = {label: read_scalars(d) for label, d in zip(labels, dirs)}
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if len(dirs) == 1:
        scalars = runs[labels[0]]
        out = plot(scalars, args.out or dirs[0] / "curves.png", f"{dirs[0].parent.name}/{dirs[0].name}")
        print(json.dumps({"figure": "run_curves", "path": str(out), "frames": _frames(scalars),
                          "last": _last(scalars)}))
        return 0
    out = plot_compare(runs, args.out or dirs[0] / "compare.png", since_first=args.since_first)
    print(json.dumps({"figure": "run_curves", "path": str(out),
                      "runs": {k: {"frames": _frames(v), "last": _last(v)} for k, v in runs.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
