"""``python -m sms.zoo list [markdown=true]`` | ``python -m sms.zoo publish RUN_DIR name=NAME [episodes=10]
[replace=true why=TEXT] [video=PATH] [description=TEXT]``

A command, then ``key=value`` as for every entry point (:mod:`sms.cli`; ``python -m sms.zoo publish --help`` lists
the keys).  ``list`` prints the table of the zoo's entries (:func:`sms.zoo.format_table`).  ``publish`` evaluates
the latest checkpoint of a training run (deterministic, ``episodes`` episodes, the run's seed, at the checkpoint's stage,
as ``python -m sms.evaluate RUN_DIR`` does), then writes ``sms/zoo/<task>/<NAME>/`` (weights, config, manifest;
:mod:`sms.zoo`) into a temporary folder renamed into place.  It refuses, with one line and exit code 2 and nothing
written, a run whose config does not resolve, a checkpoint that does not load, an evaluation that fails or gives
a non-finite return, a bad name, and a name that exists (unless ``replace=true``, which keeps the old entry's
evaluation in the new manifest's ``history`` with ``why``).
"""
from __future__ import annotations

import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from sms.registry import cli_error


def _strict(value: Any) -> Any:
    """``value`` with every non-finite float as None (strict JSON: a metric without episodes is NaN here)."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if hasattr(value, "item") and getattr(value, "size", 1) == 1:  # (a numpy or torch scalar)
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _typed_config(run_dir: Path):
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from sms.config import to_typed, validate
    from sms.curricula import Curriculum

    path = run_dir / "config.yaml"
    if not path.is_file():
        cli_error(f"{run_dir} is not a run directory (no config.yaml)")
    try:
        raw = OmegaConf.load(path)
        cfg = to_typed(raw)
        validate(cfg)
        Curriculum.from_dict(dict(task=cfg.curriculum.task, stages=cfg.curriculum.stages))
    except (OmegaConfBaseException, ValueError, TypeError, AttributeError) as e:
        cli_error(f"{path} does not resolve to a training config ({' '.join(str(e).split())[:200]})")
    return raw, cfg


def publish(run_dir: Path, name: str, episodes: int = 10, replace: bool = False, why: str | None = None,
            video: Path | None = None, description: str = "", root: Path | None = None) -> Path:
    """Evaluate ``run_dir``'s latest checkpoint and write the zoo entry ``<task>/<name>`` under ``root``
    (default: the package's zoo); returns its folder.  Bad input: one line and exit 2, nothing written."""
    import torch

    from sms import zoo
    from sms.evaluate import build_policy, evaluate
    from sms.training import latest_checkpoint
    from sms.training.checkpoint import read_state

    root = Path(root or zoo.ZOO_DIR)
    run_dir = Path(run_dir)
    if not zoo.NAME_RE.match(name):
        cli_error(f"name={name!r} must be lower-case letters, digits, '_', '-' or '.' (e.g. stand_cpu)")
    if episodes < 1:
        cli_error("--episodes must be at least 1")
    raw, cfg = _typed_config(run_dir)
    task = cfg.task.name
    target = root / task / name
    if target.exists() and not replace:
        cli_error(f"zoo entry {task}/{name} exists; choose another name= or pass replace=true why='...'")
    if replace and target.exists() and not why:
        cli_error("replace=true needs why='...': the reason is kept in the manifest's history")
    ck = latest_checkpoint(run_dir)
    if ck is None:
        cli_error(f"no usable checkpoint in {run_dir}/checkpoints (none, or all partial/corrupted)")
    try:
        state = read_state(ck)
        kept = zoo.policy_state(state)
    except (ValueError, KeyError) as e:
        cli_error(f"checkpoint {ck} is unusable ({e})")
    stage_no, stage_frames = int(state["stage"]), int(state["stage_frames"])
    torch.manual_seed(cfg.seed)
    _, agent, env = build_policy(cfg, kept["loss"], stage_no, stage_frames, f"checkpoint {ck}")
    traces: list = []
    frames: list | None = [] if video is not None else None
    try:
        result = evaluate(agent.actor, env, episodes=episodes, frames=frames, render_episodes=1, traces=traces)
    except Exception as e:  # noqa: BLE001 - a policy or env that fails to run is a refusal, not a traceback
        env.close()
        cli_error(f"the evaluation of {ck} failed ({type(e).__name__}: {' '.join(str(e).split())[:200]})")
    dt = env.task.control_timestep
    env.close()
    returns = [float(t["return"]) for t in traces]
    if not all(math.isfinite(r) for r in returns):
        cli_error(f"the evaluation of {ck} gave a non-finite return ({returns}): not published")
    invocations = _read_jsonl(run_dir / "invocations.jsonl")
    parent = json.loads((run_dir / "parent.json").read_text()) if (run_dir / "parent.json").is_file() else None
    cost = state.get("cost", {"wall_s": float("nan"), "cpu_s": float("nan")})
    frames_total, cpu_total = int(state["frames"]), float(cost["cpu_s"])
    lineage = {"entries": [], "frames": frames_total, "cpu_s": cpu_total}
    if parent is not None:
        up = parent.get("lineage") or {"entries": [], "frames": parent["frames"], "cpu_s": parent["cpu_s"]}
        lineage = {"entries": [*up.get("entries", []), parent["entry"]],
                   "frames": int(up.get("frames", parent["frames"])) + frames_total,
                   "cpu_s": float(up.get("cpu_s", parent["cpu_s"])) + cpu_total}
    history: list = []
    if target.exists():
        old = json.loads((target / zoo.MANIFEST).read_text())
        history = [*old.get("history", []), {k: old.get(k) for k in ("published", "commits", "frames",
                                                                        "weights_sha256", "evaluation")}
                   | {"replaced_because": why}]
    evaluation = {"deterministic": True, "episodes": episodes, "seed": cfg.seed + 10_000, "returns": returns,
                  **{k: result[k] for k in ("return", "success", "length", "reward_terms", "endings")},
                  "task_metrics": result.get("task_metrics", {})}
    # (the task's figures written by evaluate are left out: the entry keeps numbers)
    manifest = {
        "name": f"{task}/{name}", "task": task, "stage": stage_no,
        "stage_name": cfg.curriculum.stages[stage_no - 1]["name"], "stage_frames": stage_frames,
        "body": str(cfg.body.name), "seed": cfg.seed,
        "commits": sorted({i["commit"] for i in invocations if i.get("commit")}),
        "commands": [" ".join(i["argv"]) for i in invocations],
        "frames": frames_total, "updates": int(state["updates"]),
        "wall_s": float(cost["wall_s"]), "cpu_s": cpu_total,
        "hardware": sorted({i["hardware"] for i in invocations if i.get("hardware")}),
        "parent": parent, "lineage": lineage, "weights_sha256": None,
        "evaluation": evaluation, "control_timestep": dt,
        "published": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "history": history,
        "description": description, "checkpoint": ck.name,
    }
    tmp = root / task / f".tmp-{name}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        torch.save(kept, tmp / zoo.WEIGHTS)
        manifest["weights_sha256"] = zoo.sha256(tmp / zoo.WEIGHTS)
        from omegaconf import OmegaConf

        stored = OmegaConf.create(OmegaConf.to_container(raw, resolve=True))
        stored.run_dir = None  # (where it trained on its machine: a run from the entry picks its own)
        (tmp / zoo.CONFIG).write_text(OmegaConf.to_yaml(stored))
        (tmp / zoo.MANIFEST).write_text(json.dumps(_strict(manifest), indent=1, default=float, allow_nan=False) + "\n")
        size = sum(f.stat().st_size for f in tmp.iterdir())
        if size > zoo.MAX_ENTRY_BYTES:
            cli_error(f"the entry would be {size / 2**20:.1f} MB, over the zoo's {zoo.MAX_ENTRY_BYTES / 2**20:.0f} MB "
                      f"per entry: not published")
        if frames:
            from sms.evaluation.video import write_video

            write_video(Path(video), frames, fps=int(round(1 / dt)))
        old = root / task / f".old-{name}"
        if target.exists():
            target.replace(old)
        tmp.replace(target)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _keys(command: str):
    from sms import cli

    if command == "list":
        return (cli.Key("markdown", False, "as a Markdown table (the README's)", bool),)
    return (
        cli.common("run_dir", help="the training run whose latest checkpoint is published; a bare path is run_dir="),
        cli.Key("name", cli.REQUIRED, "the entry's name within its task: sms/zoo/<task>/<name>"),
        cli.Key("episodes", 10, "deterministic evaluation episodes recorded in the manifest", int, cli.positive),
        cli.Key("replace", False, "replace an existing entry of that name (its evaluation kept in history)", bool),
        cli.Key("why", cli.REQUIRED, "why an existing entry is replaced (kept in its history; free text)", text=True),
        cli.Key("video", cli.REQUIRED, "a video of the first evaluation episode (.mp4 or .gif)"),
        cli.Key("description", "", "what the policy does, in a line (free text)", text=True),
        cli.Key("zoo_dir", cli.REQUIRED, "the zoo to publish into (default: the package's sms/zoo)"),
    )


def main(argv: list[str] | None = None) -> None:
    from sms import cli

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__.replace("``", ""))
        raise SystemExit(0)
    if not argv or argv[0] not in ("list", "publish"):
        cli_error(f"unknown command {argv[0] if argv else '(none)'!r}; valid choices: list, publish")
    command, rest = argv[0], argv[1:]
    synopsis = {"list": "list [markdown=true]",
                "publish": "publish RUN_DIR name=NAME [episodes=10] [replace=true why=TEXT] [video=PATH] "
                           "[description=TEXT]"}[command]
    args = cli.parse(f"sms.zoo {command}", rest, _keys(command), synopsis=synopsis, doc=__doc__,
                     positional="run_dir" if command == "publish" else None)
    if command == "list":
        from sms import zoo

        print(zoo.format_table(markdown=args["markdown"]))
        return
    for key in ("run_dir", "name"):
        if key not in args:
            cli_error(f"publish needs {key}=: {synopsis}")
    video = Path(args["video"]) if "video" in args else None
    if video is not None and video.suffix.lower() not in (".mp4", ".gif"):
        cli_error(f"video must end in .mp4 or .gif, got {str(video)!r}")
    target = publish(Path(args["run_dir"]), args["name"], episodes=args["episodes"], replace=args["replace"],
                     why=args.get("why"), video=video, description=args["description"],
                     root=Path(args["zoo_dir"]) if "zoo_dir" in args else None)
    m = json.loads((target / "manifest.json").read_text())
    print(json.dumps({"entry": m["name"], "path": str(target), "return": m["evaluation"]["return"],
                      "length": m["evaluation"]["length"], "success": m["evaluation"]["success"],
                      "frames": m["frames"], "cpu_s": round(m["cpu_s"], 1)}))


if __name__ == "__main__":
    main()
