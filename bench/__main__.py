"""``python -m bench``: list the benchmarks; ``python -m bench.<name> --help`` for each.

``python -m bench all [--quick] [--out runs/bench/bench_results.jsonl] [--only name,...]`` runs the
measurements of issue 8 in sequence, each benchmark in its own process (one torch
thread for the learners), and collects every JSON line they print into ``--out``
(written when all have run; a benchmark that fails adds a ``bench_error`` line and
the command exits 1).  ``--quick``: CI-scale budgets (seconds to a few minutes per
benchmark: the figures exist and are sane, the numbers are not meant to be read).

1. ``env_overhead``: env step of ``reach`` and of ``walk`` (``sms_human``) against raw ``mj_step``, per-sense cost;
2. ``vision``: render, foveation and encoder cost per step;
3. ``learner``: hierarchical update against flat SAC and TorchRL's SACLoss; each encoder layout against its
   plain-PyTorch floor;
4. ``sb3_throughput``: training frames/s against stable-baselines3's SAC;
5. ``scaling``: 1 vs 2 workers, physics cost against units (up to ``synthetic1266``);
6. ``memory``: replay bytes per transition of every task, peak RSS of a training run;
7. ``threads``: training frames/s at 1 and 2 learner threads, idle and with a busy core beside it;
8. ``warp``: MuJoCo Warp's world-steps/s and control steps/s against the number of worlds, beside C MuJoCo.
"""
from __future__ import annotations

import argparse
import json
import os
import pkgutil
import subprocess
import sys
import time
from pathlib import Path

#: benchmark -> list of argument lists (one process each), full and quick
PLAN: dict[str, dict[str, list[list[str]]]] = {
    "env_overhead": {
        "full": [["--steps", "200", "--reps", "5", "--profile", "10"],
                 ["--task", "walk", "--body", "sms_human", "--steps", "100", "--reps", "5", "--profile", "15",
                  "--no-senses"]],
        "quick": [["--steps", "5", "--reps", "1", "--senses", "joint_pos"],
                  ["--task", "walk", "--body", "myolegs", "--steps", "5", "--reps", "1", "--no-senses"]],
    },
    "vision": {
        "full": [[]],
        "quick": [["--steps", "2", "--reps", "1", "--threads", "1", "--envs", "1"]],
    },
    "learner": {
        "full": [["--threads", "1", "--profile", "10"]],
        "quick": [["--threads", "1", "--batch", "32", "--updates", "2", "--reps", "1", "--layouts", "default"]],
    },
    "sb3_throughput": {
        "full": [["--threads", "1"]],
        "quick": [["--threads", "1", "--learning-starts", "50", "--frames", "50", "--batch", "16", "--reps", "1"]],
    },
    "scaling": {
        "full": [[]],
        "quick": [["--steps", "5", "--reps", "1", "--physics-steps", "2", "--no-diagnostic",
                   "--bodies", "myolegs,sms_human,synthetic1266"]],
    },
    "memory": {
        "full": [["--threads", "1"]],
        "quick": [["--threads", "1", "--tasks", "reach", "--transitions", "20", "--rss-frames", "100"]],
    },
    "threads": {
        "full": [[]],
        "quick": [["--seconds", "5", "--threads", "1"]],
    },
    "warp": {
        "full": [["--worlds", "1,4,16", "--steps", "5"]],
        "quick": [["--tasks", "reach", "--worlds", "1,2", "--steps", "1"]],
    },
}


def benchmarks() -> list[str]:
    return [m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if not m.name.startswith("_")]


def run_all(out: Path, quick: bool, only: list[str]) -> int:
    mode = "quick" if quick else "full"
    lines: list[str] = []
    failed = 0
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH", "")) if p)
    for name in only:
        for args in PLAN[name][mode]:
            cmd = [sys.executable, "-m", f"bench.{name}", *args]
            print(f"[bench all] {' '.join(['python', *cmd[1:]])}", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            wall = time.perf_counter() - t0
            figures = []
            for line in proc.stdout.splitlines():
                try:
                    record = json.loads(line)
                except ValueError:
                    continue
                if isinstance(record, dict) and "figure" in record:
                    record.setdefault("benchmark", name)
                    figures.append(json.dumps(record))
            lines += figures
            print(f"[bench all]   {len(figures)} figure(s) in {wall:.0f} s, exit {proc.returncode}",
                  file=sys.stderr, flush=True)
            if proc.returncode != 0 or not figures:
                failed += 1
                tail = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()][-3:]
                lines.append(json.dumps({"figure": "bench_error", "benchmark": name, "args": args,
                                         "returncode": proc.returncode, "stderr_tail": tail}))
                print("[bench all]   " + " | ".join(tail), file=sys.stderr, flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text("".join(f"{line}\n" for line in lines))
    os.replace(tmp, out)
    print(f"[bench all] {len(lines)} line(s) -> {out}", file=sys.stderr, flush=True)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        for name in benchmarks():
            print(f"python -m bench.{name}")
        print("python -m bench all [--quick] [--out runs/bench/bench_results.jsonl] [--only name,...]")
        return 0
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=["all"], help="run every measurement in sequence")
    p.add_argument("--quick", action="store_true", help="CI-scale budgets")
    p.add_argument("--out", default="runs/bench/bench_results.jsonl", help="where the JSON lines go")
    p.add_argument("--only", default=None, help=f"comma-separated subset of: {', '.join(PLAN)}")
    args = p.parse_args(argv)
    only = list(PLAN) if args.only is None else [n for n in args.only.split(",") if n]
    unknown = sorted(set(only) - set(PLAN))
    if unknown or not only:
        p.error(f"unknown benchmarks {unknown or only}; valid choices: {', '.join(PLAN)}")
    return run_all(Path(args.out), args.quick, only)


if __name__ == "__main__":
    sys.exit(main())
