"""Before/after of code changes in one run: one benchmark over several git revisions of ``sms``.

    python -m bench.revisions --revs 150559d,68e49e3,. [--rounds 3] [--bench env_overhead] \\
        -- --task walk --steps 100 --reps 3 --no-senses

Every revision (``.``: the working tree as it is) is checked out into a temporary git
worktree; its ``sms`` is imported from there, while the benchmark's code is this
checkout's ``bench/`` for all of them, so every revision runs the same measurement.
The revisions run one process at a time, in rotating order, for ``--rounds`` rounds,
so that a slow spell of a shared machine hits all of them alike; within each process
the benchmark's own ratios (``torchrl_over_raw``: the env step over raw ``mj_step`` of
the same physics) are measured side by side, so they can be compared across processes.

One JSON line, figure ``revisions``: per revision (in the order given) the median over
rounds of each number of the benchmark's ``--figure`` (default ``env_step_overhead``;
one level of nesting flattened, e.g. ``us.conversion`` of ``env_step_parts``), and
``*_vs_previous``: the ratio of those medians to the previous revision's (below 1: the
change made that number smaller).  Each process's figure is also echoed to stderr as it
arrives.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

ROOT = Path(__file__).resolve().parent.parent
#: numbers of a figure that are its settings, not measurements
SETTINGS = {"steps", "reps", "calls", "substeps", "n_units", "units", "joints", "batch", "updates", "threads",
            "seed", "max_trajectory_gap", "blocks_with_episode_end"}


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, stdout=subprocess.PIPE, text=True).stdout.strip()


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    bench_args: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, bench_args = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--revs", required=True, help="comma-separated git revisions; '.' is the working tree")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--bench", default="env_overhead", help="the benchmark module under bench/")
    p.add_argument("--figure", default="env_step_overhead", help="the figure whose numbers are compared")
    args = p.parse_args(argv)
    revs = [r for r in args.revs.split(",") if r]
    if not revs:
        p.error("--revs names no revision")
    resolved = {}
    for rev in revs:
        if rev == ".":
            resolved[rev] = "working tree"
            continue
        try:
            resolved[rev] = _git("rev-parse", "--short", rev)
        except subprocess.CalledProcessError:
            p.error(f"unknown git revision {rev!r}")
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a killed run still removes its worktrees
    tmp = Path(tempfile.mkdtemp(prefix="sms_revisions_"))
    trees: dict[str, Path] = {}
    try:
        shutil.copytree(ROOT / "bench", tmp / "bench_code" / "bench")  # this checkout's bench, for every revision
        for k, rev in enumerate(revs):
            if rev == ".":
                trees[rev] = ROOT
            else:
                trees[rev] = tmp / f"rev{k}"
                _git("worktree", "add", "--detach", "--quiet", str(trees[rev]), rev)
        records: dict[str, list[dict]] = {r: [] for r in revs}
        for round_ in range(args.rounds):
            k = round_ % len(revs)
            for rev in revs[k:] + revs[:k]:
                env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
                           PYTHONPATH=os.pathsep.join([str(tmp / "bench_code"), str(trees[rev])]))
                cmd = [sys.executable, "-m", f"bench.{args.bench}", *bench_args]
                print(f"[revisions] round {round_ + 1}/{args.rounds} {rev}", file=sys.stderr, flush=True)
                proc = subprocess.run(cmd, cwd=tmp / "bench_code", env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True)
                if proc.returncode != 0:
                    print(proc.stderr[-3000:], file=sys.stderr)
                    print(f"bench.{args.bench} failed on {rev} (exit {proc.returncode})", file=sys.stderr)
                    return 1
                for line in proc.stdout.splitlines():
                    if line.startswith("{"):
                        record = json.loads(line)
                        if record.get("figure") == args.figure:
                            records[rev].append(record)
                            print(f"[revisions] {rev}: {json.dumps(record)}", file=sys.stderr, flush=True)
    finally:
        for rev, tree in trees.items():
            if tree != ROOT:
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        shutil.rmtree(tmp, ignore_errors=True)
    def numbers(record: dict) -> dict:  # numeric leaves, one level of nesting flattened ("us.conversion")
        out = {}
        for k, v in record.items():
            items = v.items() if isinstance(v, dict) else [(None, v)]
            for sub, x in items:
                if isinstance(x, (int, float)) and not isinstance(x, bool) and k not in SETTINGS:
                    out[k if sub is None else f"{k}.{sub}"] = x
        return out

    records = {rev: [numbers(r) for r in recs] for rev, recs in records.items()}
    keys = sorted({k for recs in records.values() for r in recs for k in r})
    rows, previous = [], None
    for rev in revs:
        med = {k: round(statistics.median(r[k] for r in records[rev] if k in r), 4)
               for k in keys if any(k in r for r in records[rev])}
        row = {"rev": rev, "commit": resolved[rev], "rounds": len(records[rev]), **med}
        if previous is not None:
            row.update({f"{k}_vs_previous": round(v / previous[k], 3) for k, v in med.items()
                        if k in previous and previous[k]})
        rows.append(row)
        previous = med
    print(json.dumps({"figure": "revisions", "bench": args.bench, "bench_args": bench_args, "of_figure": args.figure,
                      "stat": "median over rounds (one process per revision and round, rotating order)",
                      "revisions": rows}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
