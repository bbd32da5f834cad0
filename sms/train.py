"""``python -m sms.train +task=<name> [+stage=N] [group=option ...] [key=value ...]``

Runs every stage of the task's curriculum in order, or only stage N (continuing
from the latest checkpoint and replay buffer of the same run directory when there
is one).  Hydra is kept thin: the config becomes a typed
:class:`~sms.config.TrainConfig` and plain constructors do the rest.

Without ``+task`` the embedded default is a short ``reach`` training (both
stages, 100 s of wall-clock each) into ``runs/reach/quickstart``.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

from sms.registry import cli_error

#: the embedded default of ``python -m sms.train`` (no task given): both reach stages, 100 s each
DEFAULT_OVERRIDES = ["+task=reach", "name=quickstart", "collector.max_seconds=100"]

_GROUPS = ("task", "body", "grouping", "curriculum", "logger", "model/actor", "model/critic", "model/encoder")


def _options(group: str) -> list[str]:
    from importlib.resources import files

    root = files("sms.conf")
    for part in group.split("/"):
        root = root / part
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def validate_overrides(argv: list[str]) -> None:
    """Reject unknown config-group options and a bad stage with one clear line (exit 2)."""
    from sms.curricula import load_curriculum

    task, stage = None, None
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+~")
        if key in _GROUPS:
            valid = _options(key)
            for v in value.split(","):
                if v not in valid:
                    cli_error(f"unknown {key} {v!r}; valid choices: {', '.join(valid)}")
            if key == "task":
                task = value.split(",")[0]
        elif key == "stage":
            stage = value
        elif key == "body.name":
            from sms.envs.body import body_names

            if value not in body_names() and not Path(value).is_file():
                cli_error(f"unknown body {value!r} (not a registry name nor a file); valid choices: "
                          f"{', '.join(body_names())}")
    if stage is not None:
        if task is None:
            cli_error("+stage needs a task: add +task=<name>; valid choices: " + ", ".join(_options("task")))
        for s in stage.split(","):
            try:
                n = int(s)
            except ValueError:
                cli_error(f"stage must be an integer, got {s!r}")
            try:
                load_curriculum(task).stage(n)
            except ValueError as e:
                cli_error(str(e))


def _main(cfg) -> None:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from sms.config import to_typed
    from sms.curricula import Curriculum
    from sms.trainer import Trainer

    stage = cfg.get("stage")
    typed = to_typed(cfg)
    run_dir = Path(typed.run_dir or HydraConfig.get().runtime.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = run_dir / ".config.yaml.tmp"
    tmp.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    tmp.replace(run_dir / "config.yaml")
    curriculum = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    trainer = Trainer(typed, curriculum, run_dir, stage=None if stage is None else int(stage))
    summary = trainer.run()
    logging.getLogger("sms.train").info("done: %s", summary)
    print({"run_dir": str(run_dir), "frames": trainer.frames, "updates": trainer.updates, **summary})


def main(argv: list[str] | None = None) -> None:
    import hydra

    from sms.config import register_configs

    argv = list(sys.argv[1:] if argv is None else argv)
    if not any(a.lstrip("+").startswith("task=") for a in argv) and not any(a.startswith("--") for a in argv):
        argv = DEFAULT_OVERRIDES + argv
    validate_overrides(argv)
    register_configs()
    sys.argv = [sys.argv[0]] + argv
    hydra.main(config_path="conf", config_name="config", version_base=None)(_main)()


if __name__ == "__main__":
    main()
