"""``python -m sms.train +task=<name> [+stage=N] [group=option ...] [key=value ...]``

(``task=``, ``stage=`` and ``experiment=`` without the ``+`` mean the same: :func:`normalize_overrides`.)

Runs every stage of the task's curriculum in order, or only stage N (continuing
from the latest checkpoint and replay buffer of the same run directory when there
is one).  Hydra is kept thin: the config becomes a typed
:class:`~sms.config.TrainConfig` and plain constructors do the rest.

With ``-m`` (Hydra's multirun) every combination of comma-separated values is one
run, in ``multirun/<task>/<name>/<its overrides>`` (see :func:`sweep_subdir`);
``python -m sms.ablate multirun/<task>/<name>`` makes the table and plot of it.

With no arguments at all the embedded default is a short ``reach`` training (both
stages, 100 s of wall-clock each) into ``runs/reach/quickstart``; arguments without
``+task`` are refused (one line, exit 2) rather than applied to that default.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

from sms.conf import options as _conf_options
from sms.registry import cli_error

#: the embedded default of ``python -m sms.train`` (no task given): both reach stages, 100 s each
DEFAULT_OVERRIDES = ["+task=reach", "name=quickstart", "collector.max_seconds=100"]

_GROUPS = ("task", "body", "grouping", "curriculum", "logger", "collector", "model/actor", "model/critic",
           "model/encoder", "experiment")


#: the longest run directory name of a sweep spelled out in full (see :func:`sweep_subdir`)
SUBDIR_MAX = 96
#: overrides a shortened sweep run directory name still shows
SUBDIR_SHOWN = ("task", "grouping", "seed")


def sweep_subdir(overrides, exclude=()) -> str:
    """The directory of one multirun run below the sweep directory (``hydra.sweep.subdir``).

    Its overrides, sorted, as Hydra's ``override_dirname`` (``grouping=dynsyn,seed=1,task=reach``)
    without the keys in ``exclude`` (``stage``, ``name``: stage 2 of a sweep continues its
    stage-1 runs).  When that is longer than :data:`SUBDIR_MAX` characters or holds a path, only
    the task, grouping and seed overrides are spelled out, followed by ``~`` and a hash of all of
    them, so the name stays short, unique, and the same when the same command runs again.
    """
    import hashlib

    skip = {str(k).lstrip("+~") for k in exclude} | {"run_dir"}
    pairs = (str(o).split("=", 1) for o in overrides if "=" in str(o))
    items = sorted(f"{key.lstrip('+~')}={value}" for key, value in pairs if key.lstrip("+~") not in skip)
    full = ",".join(items)
    if full and len(full) <= SUBDIR_MAX and "/" not in full:
        return full
    shown = [i for i in items if i.split("=", 1)[0].split(".")[0] in SUBDIR_SHOWN]
    short = ",".join(shown).replace("/", "_")[:SUBDIR_MAX]
    return f"{short}~{hashlib.sha1(full.encode()).hexdigest()[:8]}"


def register_resolvers() -> None:
    """The ``sms_sweep_subdir`` resolver of ``hydra.sweep.subdir`` (idempotent)."""
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("sms_sweep_subdir", lambda overrides, exclude=(): sweep_subdir(
        list(overrides), list(exclude)), replace=True)


#: the sweep directories of the multirun runs of this process (printed at the end)
_SWEEPS: list[str] = []


#: what Hydra needs a ``+`` for (not in the defaults list: ``task`` and ``experiment`` are optional groups, ``stage``
#: a key of no schema); ``task=walk`` and ``+task=walk`` are the same command
_APPENDED = ("task", "experiment", "stage")


def normalize_overrides(argv: list[str]) -> list[str]:
    """``task=``, ``experiment=`` and ``stage=`` as ``+task=``, ``+experiment=``, ``+stage=`` (Hydra's spelling for
    a group or key outside the defaults), and ``body=<an XML path>`` as ``body.name=<path>`` (``body=`` is a config
    group of registry names; a file is the group's ``name`` key, as ``sms.evaluate body=<path>`` reads it); every
    other argument as it is."""
    out = []
    for a in argv:
        key, _, value = a.partition("=")
        if _ and key in _APPENDED:
            a = f"+{a}"
        elif _ and key.lstrip("+") == "body" and value not in _conf_options("body") and (
                value.lower().endswith(".xml") or "/" in value):
            a = f"body.name={value}"
        out.append(a)
    return out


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
            valid = _conf_options(key)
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
            cli_error("+stage needs a task: add +task=<name>; valid choices: " + ", ".join(_conf_options("task")))
        for s in stage.split(","):
            try:
                n = int(s)
            except ValueError:
                cli_error(f"stage must be an integer, got {s!r}")
            try:
                load_curriculum(task).stage(n)
            except ValueError as e:
                cli_error(str(e))


def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    cause = e.__cause__
    if cause is not None and "Could not override" not in msg:
        first = (str(cause).strip().splitlines() or [""])[0]
        if first and first not in msg:
            msg += f": {first}"
    return msg


def _bad_input_types() -> tuple[type, ...]:
    import yaml

    return (ValueError, FileNotFoundError, IsADirectoryError, NotADirectoryError, yaml.YAMLError)


def _valid_keys_hint(e: BaseException) -> str:
    """For an unknown config key (``optim.bogus=1``): the keys its section does have."""
    import dataclasses
    import re

    from sms.config import TrainConfig

    m = re.search(r"Could not override '([\w.]+)'", str(e))
    if not m:
        return ""
    node: Any = TrainConfig
    parts = m.group(1).split(".")
    for part in parts[:-1]:
        fields = {f.name: f for f in dataclasses.fields(node)} if dataclasses.is_dataclass(node) else {}
        if part not in fields:
            break
        node = fields[part].default_factory() if fields[part].default_factory is not dataclasses.MISSING else None
        node = type(node) if dataclasses.is_dataclass(node) else None
        if node is None:
            return ""
    if not dataclasses.is_dataclass(node):
        return ""
    section = ".".join(parts[:-1]) or "the config"
    return f" (no key {parts[-1]!r} in {section}; valid keys: {', '.join(f.name for f in dataclasses.fields(node))})"


#: run directories that did not exist before this process: removed again when the setup rejects the input
_FRESH_DIRS: list[Path] = []


def _fresh_root(path: Path) -> Path | None:
    """The outermost directory of ``path`` that does not exist yet (what this run would create), or None."""
    path, root = path.absolute(), None
    while not path.exists():
        path, root = path.parent, path
    return root


def check_config(argv: list[str]) -> list[Path]:
    """Compose the config as Hydra will and validate it (types, impossible values, the curriculum).

    One line and exit 2 on any problem, before anything is written.  Returns the
    run directory (and Hydra's output directory) the run will use.
    """
    from hydra import compose, initialize_config_module
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    from sms.config import to_typed, validate
    from sms.curricula import Curriculum

    overrides = [a for a in argv if not a.startswith("hydra.")]
    if not any(a.lstrip("+").startswith("run_dir=") for a in overrides):
        overrides.append("run_dir=null")  # (its default interpolates Hydra's runtime, unset here)
    try:
        with initialize_config_module("sms.conf", version_base=None):
            cfg = compose("config", overrides=overrides, return_hydra_config=True)
        typed = to_typed(cfg)
        validate(typed)
        Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
        from sms.zoo import check_init_from

        check_init_from(typed)  # (init_from=zoo:...: the entry exists and fits this run's task, body and networks)
        hydra_dir = Path(OmegaConf.select(cfg, "hydra.run.dir"))
        explicit = next((a.split("=", 1)[1] for a in argv if a.lstrip("+").startswith("run_dir=")), None)
        run_dir = Path(explicit) if explicit else hydra_dir
        plain = OmegaConf.to_container(cfg, resolve=False)
        plain.pop("hydra", None)
        plain = OmegaConf.to_container(OmegaConf.create(plain), resolve=True)
    except (HydraException, OmegaConfBaseException, *_bad_input_types()) as e:
        cli_error(_one_line(e) + _valid_keys_hint(e))
    check_resume(run_dir, plain, typed.resume)  # (a changed key of an existing run: refused before anything runs)
    return [run_dir]


def quiet_console() -> None:
    """A console with the progress bar, sms's own lines and every library's warnings and errors.

    Libraries' INFO lines (absl's MuJoCo backend and version, matplotlib's font cache) still go
    to Hydra's log file in the run directory; TorchRL's logger (its own handler) is set to
    WARNING unless ``RL_LOGGING_LEVEL`` is set.
    """
    import os

    def keep(record: logging.LogRecord) -> bool:
        return record.name.split(".")[0] == "sms" or record.levelno >= logging.WARNING

    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.StreamHandler) and not isinstance(handler, logging.FileHandler):
            handler.addFilter(keep)
    if "RL_LOGGING_LEVEL" not in os.environ:
        logging.getLogger("torchrl").setLevel(logging.WARNING)


def _flat(node, prefix: str = "") -> dict:
    if isinstance(node, dict):
        out = {}
        for k, v in node.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: node}


#: keys a continued run may change without ``resume=force``: budgets, bookkeeping and where it runs, none of which
#: changes what a frame teaches (``collector.total_frames``: "run the same command with a larger budget")
FREE_TO_CHANGE = ("stage", "collector.total_frames", "collector.max_seconds", "logger.", "checkpoint.interval",
                  "checkpoint.keep", "threads", "device", "run_dir", "name", "resume", "hydra.")


def _config_changes(run_dir: Path, new: dict) -> dict:
    """``{key: [old, new]}`` of every key in which ``new`` differs from the run in ``run_dir`` (its
    ``config.yaml``; ``{}`` when it holds no run yet: no config or no checkpoints)."""
    from omegaconf import OmegaConf

    path = run_dir / "config.yaml"
    if not path.is_file() or not (run_dir / "checkpoints").is_dir():
        return {}
    try:
        old = _flat(OmegaConf.to_container(OmegaConf.load(path), resolve=True))
    except Exception:  # noqa: BLE001 - an unreadable old config is replaced, as before
        return {}
    fresh = _flat(new)
    return {k: [old.get(k), fresh.get(k)] for k in sorted(set(old) | set(fresh))
            if old.get(k) != fresh.get(k) and not k.startswith("hydra.")}


def check_resume(run_dir: Path, new: dict, resume: str) -> None:
    """Refuse (one line, exit 2) to continue the run in ``run_dir`` with a changed key that changes the learning
    (any key but :data:`FREE_TO_CHANGE`'s) unless ``resume`` is ``force``."""
    if resume == "force":
        return
    changed = {k: v for k, v in _config_changes(run_dir, new).items()
               if not any(k == f or (f.endswith(".") and k.startswith(f)) for f in FREE_TO_CHANGE)}
    if changed:
        shown = ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in list(changed.items())[:6])
        more = f" (+{len(changed) - 6} more)" if len(changed) > 6 else ""
        cli_error(f"{run_dir} holds a run trained with other keys ({shown}{more}); name=<new name> (or another "
                  f"run_dir=) starts a new run, resume=force continues this one with the change")


def record_config_changes(run_dir: Path, new: dict) -> dict:
    """When ``run_dir`` already holds a run whose ``config.yaml`` differs from ``new`` (a command re-run with a
    changed learning rate or reward weight continues that run): say so in one warning naming every changed key,
    and append ``{"time", "changed": {key: [old, new]}}`` to ``config_changes.jsonl`` before config.yaml is
    overwritten, so the run's history keeps what it trained with.  Returns the changes."""
    import json
    import time

    changed = {k: v for k, v in _config_changes(run_dir, new).items() if k not in ("run_dir", "resume")}
    if changed:
        shown = ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in list(changed.items())[:8])
        more = f" (+{len(changed) - 8} more)" if len(changed) > 8 else ""
        logging.getLogger("sms.train").warning(
            "%s holds a run trained with other keys; continuing it with %s%s (recorded in config_changes.jsonl; "
            "name=/run_dir= starts a new run instead)", run_dir, shown, more)
        with open(run_dir / "config_changes.jsonl", "a") as f:
            f.write(json.dumps({"time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "changed": changed},
                               default=str) + "\n")
    return changed


def _main(cfg) -> None:
    import shutil

    quiet_console()  # (before the imports below: dm_control logs its backend as it loads)

    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from sms.config import to_typed
    from sms.curricula import Curriculum
    from sms.training import Trainer, TrainingInterrupted

    stage = cfg.get("stage")
    typed = to_typed(cfg)
    if HydraConfig.get().mode == RunMode.MULTIRUN and HydraConfig.get().sweep.dir not in _SWEEPS:
        _SWEEPS.append(HydraConfig.get().sweep.dir)
    run_dir = Path(typed.run_dir or HydraConfig.get().runtime.output_dir)
    try:
        curriculum = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
        trainer = Trainer(typed, curriculum, run_dir, stage=None if stage is None else int(stage))
    except BaseException as e:
        # Bad input found while building (a malformed file, an incompatible checkpoint): leave nothing behind.
        for d in _FRESH_DIRS:
            shutil.rmtree(d, ignore_errors=True)
        if isinstance(e, _bad_input_types()):
            cli_error(_one_line(e))
        raise
    record_config_changes(run_dir, OmegaConf.to_container(cfg, resolve=True))
    tmp = run_dir / ".config.yaml.tmp"
    tmp.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    tmp.replace(run_dir / "config.yaml")
    try:
        summary = trainer.run()
    except TrainingInterrupted as e:
        print(f"interrupted by {e}; run the same command to continue", file=sys.stderr)
        raise SystemExit(128 + e.signum) from None
    finally:
        trainer.close()  # (finishes a wandb run, closes TensorBoard's event file)
    logging.getLogger("sms.train").info("done: %s", summary)
    print({"run_dir": str(run_dir), "frames": trainer.frames, "updates": trainer.updates, **summary})


def main(argv: list[str] | None = None) -> None:
    import hydra

    from sms.config import register_configs

    argv = normalize_overrides(list(sys.argv[1:] if argv is None else argv))
    if not any(a.lstrip("+").startswith("task=") for a in argv) and not any(a.startswith("--") for a in argv):
        if argv:  # (keys without a task used to run the reach quickstart with them, silently)
            cli_error("no task given: add +task=<name> (valid choices: " + ", ".join(_conf_options("task")) +
                      "); `python -m sms.train` with no arguments at all runs the reach quickstart")
        argv = list(DEFAULT_OVERRIDES)
    validate_overrides(argv)
    register_configs()
    register_resolvers()
    if not any(a.startswith("-") for a in argv):  # (a multirun sweep is checked by Hydra itself)
        dirs = check_config(argv)
        explicit = any(a.lstrip("+").startswith("run_dir=") for a in argv)
        if explicit and not any(a.startswith("hydra.run.dir=") for a in argv):
            argv.append(f"hydra.run.dir={dirs[0]}")  # Hydra's own files go into the run directory too
        _FRESH_DIRS[:] = [r for r in map(_fresh_root, dirs) if r is not None]
    sys.argv = [sys.argv[0]] + argv
    _SWEEPS.clear()
    hydra.main(config_path="conf", config_name="config", version_base=None)(_main)()
    for sweep in _SWEEPS:
        runs = sum(1 for d in Path(sweep).iterdir() if (d / "config.yaml").is_file())
        print(f"sweep written to {sweep} ({runs} runs); table and plot: python -m sms.ablate {sweep}")


if __name__ == "__main__":
    main()
