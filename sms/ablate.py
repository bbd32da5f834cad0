"""Grouping ablations: one table and one plot from the run directories of a sweep.

Read a sweep made with Hydra's multirun::

    python -m sms.train -m task=reach grouping=none,anatomical,dynsyn,random seed=0,1,2
    python -m sms.ablate multirun/reach/default          # -> ablation.md, ablation.csv, ablation.png

or run the sweep and read it in one command (each run: stage 1 of the task, a frame budget)::

    python -m sms.ablate runs/ablation run=true strategies=[none,anatomical,dynsyn] seeds=[0,1,2] frames=20000

(``key=value`` as for every entry point, :mod:`sms.cli`; ``--help`` lists the keys; any key of the training
config, e.g. ``optim.lr=1e-3`` or ``experiment=cpu``, is handed to every run of ``run=true``.)

A run directory is any directory below the given one holding ``config.yaml`` and
``history.json`` (what :class:`sms.training.Trainer` writes); directory names do not
matter.  Runs are grouped by the grouping strategy of their ``config.yaml`` (a
``grouping.file`` counts as ``file:<name>``) and its ``seed``; the table has, per strategy, mean ± SD over seeds of
the final training success and return (last logged window of 20 episodes), the
deterministic evaluation success when the run has an ``eval.json`` (``eval_episodes=``)
or a ``metrics.json`` (``python -m sms.evaluate RUN_DIR``), and the
frames to reach a success threshold (default: flat SAC's final success, i.e. the
``none`` runs' mean, at least 0.05); the plot has the success and return curves
against frames, mean ± SD shaded.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sms.registry import cli_error

#: strategies of an ablation and their Hydra overrides; ``{k}`` is the common number of groups
ABLATION: dict[str, list[str]] = {
    "none": ["grouping=none"],
    "anatomical": ["grouping=anatomical", "grouping.params.k={k}"],
    "dynsyn": ["grouping=dynsyn", "grouping.params.k={k}"],
    "dynsyn+anatomy": ["grouping=dynsyn+anatomy", "grouping.params.k={k}"],
    "synergy": ["grouping=synergy", "grouping.params.k={k}"],
    "random": ["grouping=random", "grouping.params.like=dynsyn", "grouping.params.like_params.k={k}"],
}
FLAT = "none"
MIN_THRESHOLD = 0.05  # one success in the 20-episode window


# ------------------------------------------------------------------ reading
@dataclass
class Run:
    path: Path
    strategy: str
    seed: int
    k: int | None
    frames: np.ndarray  # logged frames
    success: np.ndarray  # training success (last 20 episodes) at those frames
    ret: np.ndarray  # training return (last 20 episodes)
    eval: dict[str, Any] = field(default_factory=dict)

    @property
    def final_success(self) -> float:
        return float(self.success[-1]) if len(self.success) else math.nan

    @property
    def final_return(self) -> float:
        return float(self.ret[-1]) if len(self.ret) else math.nan

    def frames_to(self, threshold: float) -> float:
        hit = np.flatnonzero(self.success >= threshold)
        return float(self.frames[hit[0]]) if hit.size else math.nan


def _strategy_of(cfg: dict) -> str:
    g = cfg.get("grouping") or {}
    if g.get("file"):
        return f"file:{Path(g['file']).name}"
    return str(g.get("name", "?"))


def _k_of(run_dir: Path) -> int | None:
    """Number of groups: from ``done`` (written by :func:`run_sweep`), else the newest checkpoint's grouping."""
    from sms.training import latest_checkpoint

    done = run_dir / "done"
    if done.is_file():
        k = json.loads(done.read_text()).get("k")
        if k is not None:
            return int(k)
    ck = latest_checkpoint(run_dir)
    if ck is None:
        return None
    from sms.training.checkpoint import read_state

    gi = read_state(ck).get("grouping")
    return None if gi is None else int(gi.max()) + 1


#: the deterministic evaluation of a run: :func:`run_sweep`'s, else ``python -m sms.evaluate RUN_DIR``'s
EVAL_FILES = ("eval.json", "metrics.json")


def read_run(run_dir: Path) -> Run:
    """One run directory; a malformed ``config.yaml``/``history.json``/evaluation is a ``ValueError`` naming it."""
    import yaml

    ev = next((run_dir / f for f in EVAL_FILES if (run_dir / f).is_file()), None)
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
        history = json.loads((run_dir / "history.json").read_text())
        evaluation = json.loads(ev.read_text()) if ev else {}
        if not isinstance(cfg, dict) or not isinstance(history, list) or not isinstance(evaluation, dict):
            raise ValueError("not a run's config, history and evaluation")
        seed = int(cfg.get("seed", 0))
    except (ValueError, TypeError, yaml.YAMLError) as exc:
        raise ValueError(f"{run_dir}: unreadable run directory ({' '.join(str(exc).split())})") from None
    # rows logged before the first finished episode have no success yet
    rows = [r for r in history if isinstance(r, dict) and r.get("episode_success") is not None]
    return Run(run_dir, _strategy_of(cfg), seed, _k_of(run_dir),
               np.asarray([r["frames"] for r in rows], dtype=float),
               np.asarray([r["episode_success"] for r in rows], dtype=float),
               np.asarray([r.get("episode_return", math.nan) for r in rows], dtype=float),
               evaluation)


def find_runs(root: Path) -> list[Run]:
    dirs = sorted({p.parent for p in root.rglob("history.json") if (p.parent / "config.yaml").is_file()})
    return [read_run(d) for d in dirs]


def duplicates(runs: Sequence[Run]) -> list[str]:
    """``strategy seed s: n runs`` for each strategy and seed that more than one run directory holds
    (two sweeps with other settings below one directory: their rows would mix)."""
    import collections

    count = collections.Counter((r.strategy, r.seed) for r in runs)
    return [f"{s} seed {seed}: {n} runs" for (s, seed), n in sorted(count.items()) if n > 1]


# ---------------------------------------------------------------- the table
def _mean_sd(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def default_threshold(runs: Sequence[Run]) -> float:
    """Flat SAC's final success (mean over its seeds), at least :data:`MIN_THRESHOLD`."""
    flat = [r.final_success for r in runs if r.strategy == FLAT]
    mean = _mean_sd(flat)[0] if flat else math.nan
    return MIN_THRESHOLD if math.isnan(mean) else max(MIN_THRESHOLD, mean)


def summarize(runs: Sequence[Run], threshold: float) -> list[dict[str, Any]]:
    """One row per strategy (in :data:`ABLATION` order, then the others)."""
    order = {s: i for i, s in enumerate(ABLATION)}
    rows = []
    for strategy in sorted({r.strategy for r in runs}, key=lambda s: (order.get(s, len(order)), s)):
        rs = [r for r in runs if r.strategy == strategy]
        ks = sorted({r.k for r in rs if r.k is not None})
        reach = [r.frames_to(threshold) for r in rs]
        row = {
            "strategy": strategy,
            "K": "/".join(map(str, ks)) or "?",
            "seeds": len(rs),
            "frames": int(min(r.frames[-1] for r in rs if len(r.frames))) if any(len(r.frames) for r in rs) else 0,
            "final_success": _mean_sd([r.final_success for r in rs]),
            "final_return": _mean_sd([r.final_return for r in rs]),
            "eval_success": _mean_sd([r.eval.get("success", math.nan) for r in rs]),
            "frames_to_threshold": _mean_sd(reach),
            "reached": sum(not math.isnan(x) for x in reach),
        }
        rows.append(row)
    return rows


def _fmt(ms: tuple[float, float], digits: int = 2) -> str:
    m, s = ms
    return "—" if math.isnan(m) else f"{m:.{digits}f} ± {s:.{digits}f}"


def table_markdown(rows: Sequence[dict[str, Any]], threshold: float) -> str:
    head = ["strategy", "K", "seeds", "frames", "final success", "final return", "eval success",
            f"frames to success ≥ {threshold:.2f}", "reached"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["strategy"], r["K"], str(r["seeds"]), str(r["frames"]), _fmt(r["final_success"]),
            _fmt(r["final_return"], 1), _fmt(r["eval_success"]), _fmt(r["frames_to_threshold"], 0),
            f"{r['reached']}/{r['seeds']}"]) + " |")
    return "\n".join(lines)


def write_csv(rows: Sequence[dict[str, Any]], path: Path, threshold: float) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["strategy", "K", "seeds", "frames", "final_success_mean", "final_success_sd", "final_return_mean",
                    "final_return_sd", "eval_success_mean", "eval_success_sd", "threshold",
                    "frames_to_threshold_mean", "frames_to_threshold_sd", "reached"])
        for r in rows:
            w.writerow([r["strategy"], r["K"], r["seeds"], r["frames"], *r["final_success"], *r["final_return"],
                        *r["eval_success"], threshold, *r["frames_to_threshold"], r["reached"]])


def plot_curves(runs: Sequence[Run], path: Path, threshold: float, title: str = "") -> Path:
    """Success and return against frames: mean ± SD over seeds per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    strategies = [r["strategy"] for r in summarize(runs, threshold)]
    end = max((r.frames[-1] for r in runs if len(r.frames)), default=1.0)
    grid = np.linspace(0, end, 100)
    for strategy in strategies:
        rs = [r for r in runs if r.strategy == strategy and len(r.frames)]
        if not rs:  # no finished episode yet
            continue
        for ax, attr in zip(axes, ("success", "ret")):
            curves = np.stack([np.where((grid >= r.frames[0]) & (grid <= r.frames[-1]),
                                        np.interp(grid, r.frames, getattr(r, attr)), np.nan) for r in rs])
            with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
                __import__("warnings").simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(curves, 0)  # SD over seeds as in the table (ddof=1; 0 for one seed)
                sd = np.where((~np.isnan(curves)).sum(0) > 1, np.nanstd(curves, 0, ddof=1), 0.0)
            (line,) = ax.plot(grid, mean, label=f"{strategy} ({len(rs)})")
            ax.fill_between(grid, mean - sd, mean + sd, color=line.get_color(), alpha=0.2, lw=0)
    axes[0].axhline(threshold, color="grey", ls="--", lw=0.8)
    axes[0].set(xlabel="frames", ylabel="training success (last 20 episodes)", ylim=(-0.05, 1.05), title=title)
    axes[1].set(xlabel="frames", ylabel="episode return (last 20 episodes)")
    axes[0].legend(fontsize=7, title="strategy (seeds)", title_fontsize=7)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def report(root: Path, out: Path | None = None, threshold: float | None = None) -> dict[str, Any]:
    """Read the runs below ``root``; write ``ablation.{md,csv,png}`` into ``out`` (default ``root``)."""
    runs = find_runs(root)
    if not runs:
        raise FileNotFoundError(f"no run directories (config.yaml + history.json) below {root}")
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    thr = default_threshold(runs) if threshold is None else float(threshold)
    rows = summarize(runs, thr)
    md = table_markdown(rows, thr)
    (out / "ablation.md").write_text(md + "\n")
    write_csv(rows, out / "ablation.csv", thr)
    plot = plot_curves(runs, out / "ablation.png", thr, title=root.name)
    return {"rows": rows, "threshold": thr, "markdown": md, "table": out / "ablation.md", "plot": plot,
            "runs": len(runs), "duplicates": duplicates(runs)}


# ------------------------------------------------------------------ running
def run_sweep(out: Path, strategies: Sequence[str], seeds: Sequence[int], frames: int, k: int = 20,
              overrides: Sequence[str] = (), eval_episodes: int = 0, task: str = "reach", threads: int | None = None,
              log=print) -> list[Path]:
    """Train stage 1 of ``task`` for each strategy x seed into ``out/<strategy>/seed_<s>``, ``frames`` each.

    Runs already ``done`` are kept; a run another process has ``claimed`` is skipped
    (so two processes can share a sweep; wait for its ``done`` before reading).
    """
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from sms.config import register_configs, to_typed
    from sms.curricula import Curriculum
    from sms.train import normalize_overrides
    from sms.training import Trainer, make_environment

    if threads:  # the learner's torch threads (without: the config's `threads`, 1; the Trainer sets them)
        overrides = [*overrides, f"threads={int(threads)}"]
    register_configs()
    dirs = []
    for strategy in strategies:
        for seed in seeds:
            run_dir = out / strategy / f"seed_{seed}"
            if (run_dir / "done").is_file():
                log(f"{strategy} seed {seed}: done before, kept")
                dirs.append(run_dir)
                continue
            run_dir.mkdir(parents=True, exist_ok=True)
            try:  # several processes may share one sweep: each run is claimed by one
                os.close(os.open(run_dir / "claimed", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                log(f"{strategy} seed {seed}: claimed by another process, skipped")
                dirs.append(run_dir)
                continue
            ov = [o.format(k=k) for o in ABLATION[strategy]]
            with initialize_config_module("sms.conf", version_base=None):
                cfg = compose("config", overrides=[f"+task={task}", *ov, f"seed={seed}", f"run_dir={run_dir}",
                                                   "logger.progress_bar=false", "checkpoint.save_buffer=false",
                                                   f"checkpoint.interval={10 * frames}",
                                                   *normalize_overrides(list(overrides))])
            typed = to_typed(cfg)
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
            stages = [dict(s) for s in typed.curriculum.stages[:1]]
            stages[0]["advance"] = dict(stages[0].get("advance", {}), frames=int(frames))
            curriculum = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=stages))
            t0 = time.perf_counter()
            trainer = Trainer(typed, curriculum, run_dir, stage=1)
            summary = trainer.run()["stage1"]
            result = {"train_success": summary.get("success"), "frames": trainer.frames,
                      "wall_s": round(time.perf_counter() - t0, 1), "k": trainer.grouping.k}
            if eval_episodes:
                from sms.evaluate import evaluate

                env = make_environment(typed, curriculum.stage(1), typed.seed + 12345, trainer.visual_encoder)
                ev = evaluate(trainer.agent.actor, env, episodes=eval_episodes)
                env.close()
                result.update(success=ev["success"], ret=ev["return"], episodes=eval_episodes)
                (run_dir / "eval.json").write_text(json.dumps(result))
            (run_dir / "done").write_text(json.dumps(result))
            log(f"{strategy} seed {seed}: {json.dumps(result)}")
            dirs.append(run_dir)
    return dirs


def _training_key(name: str) -> bool:
    """Whether ``name`` (``optim.lr``, ``seed``, ``experiment``) is a key of the training config, which
    ``sms.ablate`` hands to every run of the sweep."""
    from sms.config import TrainConfig

    root = name.split(".", 1)[0]
    return root in {f.name for f in dataclasses.fields(TrainConfig)} or root in ("experiment", "hydra")


def _keys():
    from sms import cli

    return (
        cli.Key("dir", cli.REQUIRED, "the sweep directory to read (with run=true: to train into first); a bare path "
                "is dir="),
        cli.Key("run", False, "train the sweep first: stage 1 of task, one run per strategy and seed", bool),
        cli.Key("strategies", list(ABLATION), "the strategies of the sweep, from: " + ", ".join(ABLATION), list,
                _strategies_check),
        cli.Key("seeds", [0, 1, 2], "the training seeds", list, _seeds_check),
        cli.Key("frames", 20_000, "frame budget of each run", int, cli.positive),
        cli.Key("grouping.params.k", 20, "number of groups of every grouped strategy", int, cli.positive),
        cli.common("task", "reach", help="the task (its stage 1 is trained)"),
        cli.Key("eval_episodes", 0, "deterministic evaluation episodes after each run", int),
        cli.common("threads", cli.REQUIRED, help="torch threads of each run's learner (default: the training "
                   "config's threads, 1)"),
        cli.Key("threshold", cli.REQUIRED, "success threshold of 'frames to threshold' (default: flat SAC's final "
                f"success, at least {MIN_THRESHOLD})", float),
        cli.common("out", help="where the table and plot go (default: the sweep directory)"),
    )


def _strategies_check(name: str, value: list) -> str | None:
    bad = [s for s in value if s not in ABLATION]
    return f"unknown strategy {bad[0]!r}; valid choices: {', '.join(ABLATION)}" if bad else None


def _seeds_check(name: str, value: list) -> str | None:
    if all(isinstance(v, int) and not isinstance(v, bool) for v in value) and value:
        return None
    return f"seeds takes a list of integers, e.g. seeds=[0,1,2], got {value!r}"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sms import cli

    args = cli.parse("sms.ablate", argv, _keys(), doc=__doc__, positional="dir",
                     rest=lambda name, value, token: _training_key(name),
                     synopsis="SWEEP_DIR [out=DIR] [threshold=X]\n       python -m sms.ablate SWEEP_DIR run=true "
                              "[strategies=[none,dynsyn]] [seeds=[0,1,2]] [frames=20000] [grouping.params.k=20] "
                              "[task=reach] [eval_episodes=0] [threads=N] [TRAINING_KEY=VALUE ...]")
    if "dir" not in args:
        cli_error("the sweep directory is required: python -m sms.ablate SWEEP_DIR (or dir=SWEEP_DIR)")
    root = Path(args["dir"])
    overrides = args["_rest"]
    if overrides and not args["run"]:
        cli_error(f"{overrides[0]!r} is a training key: it applies to the runs of run=true only")
    if args["run"]:
        _check_training_overrides(args["task"], overrides)
        run_sweep(root, args["strategies"], args["seeds"], args["frames"], args["grouping.params.k"], overrides,
                  args["eval_episodes"], args["task"], args.get("threads"))
    elif not root.exists():
        cli_error(f"sweep directory {str(root)!r} does not exist")
    elif not root.is_dir():
        cli_error(f"{str(root)!r} is not a directory (give the sweep directory, e.g. multirun/reach/default)")
    try:
        result = report(root, args.get("out"), args.get("threshold"))
    except (FileNotFoundError, ValueError) as exc:
        cli_error(str(exc))
    for line in result["duplicates"]:
        print(f"warning: {line} below {root} (rows mix them)", file=sys.stderr)
    print(result["markdown"])
    print(f"threshold {result['threshold']:.3f}; table: {result['table']}, plot: {result['plot']}")
    return result


def _check_training_overrides(task: str, overrides: Sequence[str]) -> None:
    """The runs' training keys, composed once before any run: a bad one is one line and exit 2 (as in
    ``sms.train``)."""
    from hydra import compose, initialize_config_module
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from sms.config import register_configs, to_typed, validate
    from sms.train import _bad_input_types, _one_line, _valid_keys_hint, normalize_overrides

    register_configs()
    try:
        with initialize_config_module("sms.conf", version_base=None):
            cfg = compose("config", overrides=normalize_overrides([f"task={task}", *overrides, "run_dir=null"]))
        validate(to_typed(cfg))
    except (HydraException, OmegaConfBaseException, *_bad_input_types()) as exc:
        cli_error("a training key of the sweep: " + _one_line(exc) + _valid_keys_hint(exc))


if __name__ == "__main__":
    main()
