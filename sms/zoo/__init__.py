"""The zoo: trained policies that ship inside the package, to evaluate, watch and continue without retraining.

An entry ``sms/zoo/<task>/<name>/`` holds

* ``weights.pt``: the hierarchical SAC's networks and temperatures (``HierarchicalSACLoss.state_dict()``: actor,
  critics, target critics, log-alphas, the input standardisation), every tensor float32 (or its integer index),
  and the muscle grouping (``grouping``), as a flat dict of tensors that :func:`sms.training.checkpoint.load_tensors`
  reads with ``torch.load(weights_only=True)``: no code from the file runs (no optimiser states, no replay buffer);
* ``config.yaml``: the run's resolved training config (its task, body, model sizes and curriculum stages), from
  which the policy's env and networks are built again;
* ``manifest.json`` (:data:`MANIFEST_KEYS`): task, stage, body, seed; the commits and exact commands that trained
  it; frames, updates, wall and CPU seconds and the hardware; the parent entry it continued (lineage, with the
  cumulative frames and CPU seconds from the first run); the sha256 of ``weights.pt``; and the deterministic
  ``sms.evaluate`` metrics it was published with (``evaluation``: the number of episodes, the mean return and
  every episode's, success, length and the task's measures); ``history``: what earlier publications of the
  same name measured and why they were replaced.

Use one: ``python -m sms.evaluate zoo=walk/stand``, ``python -m sms.train ... init_from=zoo:walk/stand``;
``python -m sms.zoo list`` prints the table and ``python -m sms.zoo publish RUN_DIR name=NAME`` adds one
(:mod:`sms.zoo.__main__`).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sms.training.checkpoint import sha256  # noqa: F401  (the zoo's hashes are the checkpoints')

ZOO_DIR = Path(__file__).resolve().parent
WEIGHTS, CONFIG, MANIFEST = "weights.pt", "config.yaml", "manifest.json"
#: what every manifest holds (tests/test_zoo.py checks each entry's)
MANIFEST_KEYS = ("name", "task", "stage", "stage_name", "stage_frames", "body", "seed", "commits", "commands",
                 "frames", "updates", "wall_s", "cpu_s", "hardware", "parent", "lineage", "weights_sha256",
                 "evaluation", "published", "history", "description")
#: an entry may be at most this large (weights, config and manifest; the video lives in docs/videos/)
MAX_ENTRY_BYTES = 10 * 2**20
#: the whole zoo at most this
MAX_ZOO_BYTES = 40 * 2**20
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def entry_names(root: Path | None = None) -> list[str]:
    """Every entry of the zoo as ``<task>/<name>``, sorted."""
    root = Path(root or ZOO_DIR)
    return sorted(f"{m.parent.parent.name}/{m.parent.name}" for m in root.glob(f"*/*/{MANIFEST}"))


@dataclass
class Entry:
    """One zoo entry (:func:`resolve`)."""

    name: str  # <task>/<name>
    path: Path

    @property
    def manifest(self) -> dict[str, Any]:
        return json.loads((self.path / MANIFEST).read_text())

    def config(self):
        """The entry's training config (an OmegaConf node)."""
        from omegaconf import OmegaConf

        return OmegaConf.load(self.path / CONFIG)

    def typed_config(self):
        from sms.config import to_typed

        return to_typed(self.config())

    def weights(self) -> dict[str, Any]:
        """The entry's tensors, after checking their sha256 against the manifest (``ValueError`` if it differs);
        no code from the file runs (:func:`~sms.training.checkpoint.load_tensors`)."""
        from sms.training.checkpoint import load_tensors

        expected = self.manifest.get("weights_sha256")
        actual = sha256(self.path / WEIGHTS)
        if expected != actual:
            raise ValueError(f"zoo entry {self.name}: {WEIGHTS} does not match its manifest's sha256 "
                             f"({actual[:12]} != {str(expected)[:12]}); re-publish it")
        state = load_tensors(self.path / WEIGHTS)
        if not isinstance(state, dict) or "loss" not in state:
            raise ValueError(f"zoo entry {self.name}: {WEIGHTS} holds no networks ('loss')")
        return state

    def size(self) -> int:
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())


def resolve(name: str, root: Path | None = None) -> Entry:
    """The entry ``<task>/<name>`` (``zoo:`` may prefix it); ``ValueError`` naming the valid entries otherwise."""
    root = Path(root or ZOO_DIR)
    key = name[len("zoo:"):] if name.startswith("zoo:") else name
    names = entry_names(root)
    if key not in names:
        raise ValueError(f"unknown zoo entry {key!r}; valid choices: {', '.join(names) or '(the zoo is empty)'}")
    task, short = key.split("/", 1)
    return Entry(key, root / task / short)


# ------------------------------------------------------------------ weights from a checkpoint
def policy_state(state: dict[str, Any]) -> dict[str, Any]:
    """What an entry keeps of a trainer checkpoint's ``state``: the networks and temperatures (float32) and the
    grouping; no optimiser, RNG or replay buffer."""
    import torch

    loss = {k: (v.float() if torch.is_floating_point(v) else v).clone().contiguous()
            for k, v in state["loss"].items()}
    return {"loss": loss, "grouping": state["grouping"].clone()}


def check_fits(entry: Entry, cfg) -> None:
    """``ValueError`` unless a run of ``cfg`` (a typed :class:`~sms.config.TrainConfig`) can start from
    ``entry``: the same task and body."""
    m = entry.manifest
    if cfg.task.name != m["task"]:
        raise ValueError(f"init_from=zoo:{entry.name} was trained on task {m['task']!r}, this run is "
                         f"{cfg.task.name!r}: choose an entry of {cfg.task.name} ({', '.join(n for n in entry_names() if n.startswith(cfg.task.name + '/')) or 'none yet'})")
    if str(cfg.body.name) != m["body"]:
        raise ValueError(f"init_from=zoo:{entry.name} was trained on body {m['body']!r}, this run is "
                         f"{cfg.body.name!r}: add body={m['body']}")
    differ = model_differences(entry.typed_config().model, cfg.model)
    if differ:
        raise ValueError(f"init_from=zoo:{entry.name} has other networks than this run: add "
                         f"{' '.join(differ)}")


def model_differences(theirs, ours, prefix: str = "model") -> list[str]:
    """The overrides (``model.actor.trunk_size=128``) that make the model config ``ours`` build ``theirs``'s networks."""
    import dataclasses

    out = []
    for f in dataclasses.fields(theirs):
        a, b = getattr(theirs, f.name), getattr(ours, f.name)
        if dataclasses.is_dataclass(a):
            out += model_differences(a, b, f"{prefix}.{f.name}")
        elif a != b:
            value = "[" + ",".join(map(str, a)) + "]" if isinstance(a, (list, tuple)) else a
            out.append(f"{prefix}.{f.name}={'null' if value is None else value}")
    return out


def init_from(name: str) -> Entry:
    """The zoo entry ``init_from`` names (``zoo:<task>/<name>``); ``ValueError`` naming the valid ones otherwise."""
    if not str(name).startswith("zoo:"):
        raise ValueError(f"init_from must be zoo:<task>/<name>, got {name!r}; valid choices: "
                         f"{', '.join('zoo:' + n for n in entry_names()) or '(the zoo is empty)'}")
    return resolve(name)


def check_init_from(cfg) -> None:
    """``ValueError`` (one line) unless ``cfg.init_from`` is unset or names an entry a run of ``cfg`` can start
    from (:func:`check_fits`): ``sms.train`` calls it before anything is written."""
    if cfg.init_from is not None:
        check_fits(init_from(cfg.init_from), cfg)


def init_from_entry(name: str, cfg) -> tuple[Entry, dict[str, Any]]:
    """The entry of ``init_from`` (``zoo:<task>/<name>``) and its weights, checked against ``cfg``."""
    entry = init_from(name)
    check_fits(entry, cfg)
    return entry, entry.weights()


def lineage_of(entry: Entry) -> dict[str, Any]:
    """What a run continued from ``entry`` records as its parent (``<run_dir>/parent.json``)."""
    m = entry.manifest
    return {"entry": entry.name, "weights_sha256": m["weights_sha256"], "frames": m["frames"],
            "cpu_s": m["cpu_s"], "lineage": m.get("lineage", {})}


def format_table(root: Path | None = None, markdown: bool = False) -> str:
    """The table of entries: task/name, stage, body, what it does, the deterministic evaluation (return, success,
    episode length in s), frames and CPU hours (of the entry's own run and of its lineage), how to watch it;
    ``markdown``: as a Markdown table (the README's)."""
    rows = [("entry", "stage", "body", "what it does", "return", "success", "episode s", "frames", "CPU h",
             "lineage frames", "lineage CPU h", "watch it")]
    for name in entry_names(root):
        m = Entry(name, Path(root or ZOO_DIR) / name).manifest
        ev, lin = m["evaluation"], m.get("lineage", {})
        dt = float(m.get("control_timestep", 0.02))
        watch = f"python -m sms.evaluate zoo={name} episodes={ev['episodes']}"
        rows.append((name, f"{m['stage']} {m['stage_name']}", m["body"], m.get("description", ""),
                     f"{ev['return']:.1f}", f"{ev['success']:.2f}", f"{ev['length'] * dt:.2f}",
                     f"{m['frames']:,}", f"{m['cpu_s'] / 3600:.2f}", f"{lin.get('frames', m['frames']):,}",
                     f"{lin.get('cpu_s', m['cpu_s']) / 3600:.2f}", f"`{watch}`" if markdown else watch))
    if len(rows) == 1:
        return "the zoo is empty (python -m sms.zoo publish RUN_DIR name=NAME adds an entry)"
    if markdown:
        lines = ["| " + " | ".join(r) + " |" for r in rows]
        lines.insert(1, "|" + "---|" * len(rows[0]))
        return "\n".join(lines)
    rows = [r[:3] + r[4:] for r in rows]  # (the description is long: the Markdown table has it)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
