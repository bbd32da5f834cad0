"""Stage-wise curricula: stage schema, refinement schedule, advancement rules, reward relabelling.

A task's curriculum is a list of stages (``conf/curriculum/<task>.yaml``).  A
stage overrides the reward-term weights, the task's constraints (numbers: tolerances,
thresholds, kernel widths) and its switches (booleans: which welds hold the body, a
random initial phase), sets the schedule of the refinement amplitude
``A`` of the hierarchical actor, and says when to move on: after a frame budget
or when a metric over the last ``window`` episodes passes a threshold.

All stages share one replay buffer.  Transitions store every reward term apart
(``("next", "reward_terms", name)``) and the raw, stage-independent measurements
the terms are made of (``("next", "reward_inputs", name)``, :mod:`sms.envs.rewards`);
:class:`RewardRelabel`, a replay-buffer transform, recomputes ``("next", "reward")``
and the termination with the *current* stage's kernels, weights and thresholds
whenever a batch is sampled, so transitions of earlier stages stay valid.
"""
from __future__ import annotations

import collections
import dataclasses
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

#: metrics of every task's episodes: the return (RewardSum), the length (StepCounter), ("info", "success")
EPISODE_METRICS = ("return", "success", "length")
#: metrics a task emits under ("next", "info", name) when its registry entry declares them (``TaskEntry.metrics``):
#: ``tracking_error`` is walk's mean and bike's largest keypoint distance to the reference (m), at the episode's end
INFO_METRICS = ("tracking_error",)
#: metrics an advancement rule may watch (all are per-episode means over a window)
METRICS = EPISODE_METRICS + INFO_METRICS


@dataclasses.dataclass
class Schedule:
    """Refinement amplitude A(frames in stage): ``start`` then a linear ramp to ``max``."""

    start: float = 0.0
    max: float = 0.0
    ramp_start: int = 0  # frames into the stage before the ramp begins
    ramp_frames: int = 0  # frames the ramp takes (0: jump to max at ramp_start)

    def __call__(self, frames: int) -> float:
        if frames < self.ramp_start:
            return self.start
        if self.ramp_frames <= 0:
            return self.max
        t = min(1.0, (frames - self.ramp_start) / self.ramp_frames)
        return self.start + t * (self.max - self.start)


@dataclasses.dataclass
class Advance:
    """When a stage is done: after ``frames`` frames, or earlier once ``metric`` passes ``threshold``."""

    frames: int = 10_000
    metric: str | None = None
    threshold: float | None = None
    window: int = 20
    mode: str = "max"  # "max": metric >= threshold advances; "min": metric <= threshold

    def __post_init__(self):
        if self.metric is not None and self.metric not in METRICS:
            raise ValueError(f"unknown advancement metric {self.metric!r}; valid choices: {', '.join(METRICS)}")
        if self.metric is not None and self.threshold is None:
            raise ValueError(f"advancement metric {self.metric!r} needs a threshold")
        if self.mode not in ("max", "min"):
            raise ValueError(f"unknown advancement mode {self.mode!r}; valid choices: max, min")


@dataclasses.dataclass
class Stage:
    name: str
    reward_weights: dict[str, float] = dataclasses.field(default_factory=dict)
    constraints: dict[str, float] = dataclasses.field(default_factory=dict)  # numbers of the kernel and episode
    switches: dict[str, bool] = dataclasses.field(default_factory=dict)  # on/off settings of the scene
    refinement: Schedule = dataclasses.field(default_factory=Schedule)
    advance: Advance = dataclasses.field(default_factory=Advance)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Stage":
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - known
        if extra:
            raise ValueError(f"unknown stage key(s) {sorted(extra)}; valid choices: {', '.join(sorted(known))}")
        name = str(d.get("name", "stage"))
        switches = dict(d.get("switches") or {})
        not_bool = {k: v for k, v in switches.items() if not isinstance(v, bool)}
        if not_bool:
            raise ValueError(f"stage {name!r}: switch(es) {not_bool} must be true or false")
        return cls(
            name=name,
            reward_weights={k: float(v) for k, v in dict(d.get("reward_weights") or {}).items()},
            constraints={k: float(v) for k, v in dict(d.get("constraints") or {}).items()},
            switches=switches,
            refinement=Schedule(**dict(d.get("refinement") or {})),
            advance=Advance(**dict(d.get("advance") or {})),
        )


@dataclasses.dataclass
class Curriculum:
    task: str
    stages: list[Stage]

    def stage(self, number: int) -> Stage:
        """Stage ``number`` (1-based)."""
        if not 1 <= number <= len(self.stages):
            raise ValueError(
                f"stage {number} does not exist in the {self.task!r} curriculum; "
                f"valid choices: {', '.join(str(i) for i in range(1, len(self.stages) + 1))}"
            )
        return self.stages[number - 1]

    def __len__(self) -> int:
        return len(self.stages)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Curriculum":
        stages = d.get("stages")
        if not stages:
            raise ValueError(f"curriculum {d.get('task')!r} has no stages")
        return cls(task=str(d.get("task", "")), stages=[Stage.from_dict(s) for s in stages])


def load_curriculum(task: str, path: str | Path | None = None) -> Curriculum:
    """The curriculum of ``task`` from ``conf/curriculum/<task>.yaml`` (or ``path``)."""
    import yaml

    p = Path(path) if path is not None else CONF_DIR / "curriculum" / f"{task}.yaml"
    if not p.is_file():
        have = sorted(q.stem for q in (CONF_DIR / "curriculum").glob("*.yaml"))
        raise ValueError(f"no curriculum file {p}; valid choices: {', '.join(have)}")
    with open(p) as f:
        d = yaml.safe_load(f)
    if not isinstance(d, dict):
        raise ValueError(f"{p}: a curriculum must be a mapping with a 'stages' list")
    d.setdefault("task", task)
    return Curriculum.from_dict(d)


#: how an episode ends besides the task's failure reasons (:meth:`RewardKernel.failure_reasons`)
ENDINGS = ("time_limit", "fault")


def episode_endings(batch: TensorDictBase, idx: torch.Tensor, kernel=None, params=None) -> list[str]:
    """Why the episodes whose last transitions are ``idx`` (indices into ``batch`` flattened) ended: ``fault``
    (a simulation fault), ``time_limit`` (not terminated), or the first of ``kernel``'s failure reasons that
    holds in the transition's stored inputs with the constraints ``params`` (``failure`` without a kernel or
    its inputs).  The training's episode statistics and ``sms.evaluate``'s ``endings`` both read it."""
    keys = batch.keys(True)
    n = batch.get(("next", "done")).numel()

    def flat(key):
        return batch.get(key).reshape(n, -1)[idx] if key in keys else None

    fault, terminated = flat(("next", "info", "fault")), flat(("next", "terminated"))
    why = None
    if kernel is not None and all(("next", "reward_inputs", k) in keys for k in kernel.inputs()):
        x = {k: flat(("next", "reward_inputs", k)).double() for k in kernel.inputs()}
        why = kernel.failure_reasons(x, params)
    out = []
    for i in range(int(idx.numel())):
        if fault is not None and bool(fault[i].any()):
            out.append("fault")
        elif terminated is None or not bool(terminated[i].any()):
            out.append("time_limit")
        else:
            hit = [name for name, v in (why or {}).items() if bool(v.reshape(-1)[i])]
            out.append(hit[0] if hit else "failure")
    return out


class EpisodeStats:
    """Per-episode metrics over a sliding window, fed from collected batches.

    With ``relabel`` (the trainer's :class:`RewardRelabel`: the task's kernel and the current
    stage's constraints) it also says why each episode ended (:meth:`endings`): ``time_limit``,
    ``fault`` (a simulation fault), or the first of the kernel's failure reasons that holds in
    the last transition's stored inputs (walk: ``fall`` before ``tracking``).
    """

    def __init__(self, window: int = 100, relabel: "RewardRelabel | None" = None):
        self.window = window
        self.history: dict[str, collections.deque] = {m: collections.deque(maxlen=window) for m in METRICS}
        self.ending: collections.deque = collections.deque(maxlen=window)
        self.relabel = relabel
        self.episodes = 0

    def reasons(self) -> tuple[str, ...]:
        """Every way an episode can end: :data:`ENDINGS`, then the kernel's failure reasons (their names are
        the kernel's, the same for every stage: read once from a zero input)."""
        if not hasattr(self, "_reasons"):
            kernel = None if self.relabel is None else self.relabel.kernel
            if kernel is None:
                self._reasons = ENDINGS + ("failure",)
            else:
                x = {n: torch.zeros(1, size, dtype=torch.float64) for n, size in kernel.inputs().items()}
                self._reasons = ENDINGS + tuple(kernel.failure_reasons(x, self.relabel.params))
        return self._reasons

    def _endings(self, batch: TensorDictBase, idx: torch.Tensor) -> list[str]:
        if self.relabel is None:
            return episode_endings(batch, idx)
        return episode_endings(batch, idx, self.relabel.kernel, self.relabel.params)

    def endings(self, last: int | None = None) -> dict[str, float]:
        """Share of the last ``last`` (default: the window's) episodes that ended each way (:meth:`reasons`)."""
        h = list(self.ending)[-last:] if last else list(self.ending)
        if not h:
            return {}
        counts = collections.Counter(h)
        return {r: counts[r] / len(h) for r in dict.fromkeys(self.reasons() + tuple(counts))}

    def update(self, batch: TensorDictBase) -> int:
        """Add the episodes that end in ``batch`` (a collector batch with ``episode_*`` keys)."""
        done = batch.get(("next", "done")).reshape(-1)
        if not done.any():
            return 0
        idx = done.nonzero().squeeze(-1)
        for key, metric in (("episode_reward", "return"), ("step_count", "length")):
            full = ("next", key)
            if full in batch.keys(True):
                vals = batch.get(full).reshape(-1)[idx].float()
                self.history[metric].extend(vals.tolist())
        success = batch.get(("next", "info", "success")).reshape(-1)[idx]
        self.history["success"].extend(success.tolist())
        if ("next", "info", "tracking_error") in batch.keys(True):
            values = batch.get(("next", "info", "tracking_error")).reshape(-1)[idx]
            if ("next", "info", "fault") in batch.keys(True):  # a faulted episode has no measurement (0)
                values = values[batch.get(("next", "info", "fault")).reshape(-1)[idx] == 0]
            self.history["tracking_error"].extend(values.tolist())
        self.ending.extend(self._endings(batch, idx))
        self.episodes += int(idx.numel())
        return int(idx.numel())

    def mean(self, metric: str, last: int | None = None) -> float | None:
        h = list(self.history[metric])
        if last is not None:
            h = h[-last:]
        return sum(h) / len(h) if h else None


def should_advance(stage: Stage, frames_in_stage: int, stats: EpisodeStats, episodes_in_stage: int) -> bool:
    rule = stage.advance
    if frames_in_stage >= rule.frames:
        return True
    if rule.metric is None or episodes_in_stage < rule.window:
        return False
    value = stats.mean(rule.metric, last=rule.window)
    if value is None:
        return False
    return value >= rule.threshold if rule.mode == "max" else value <= rule.threshold


class RewardRelabel(Transform):
    """Replay-buffer transform: each sampled transition's reward (and termination) under the *current* stage.

    With the task's :class:`~sms.envs.rewards.RewardKernel` (``kernel``) and the
    current stage's constraints (``params``), the stored raw measurements
    ``("next", "reward_inputs", name)`` go through the kernel: the terms with the
    stage's kernel widths and tolerances, ``reward = sum weight x term``, and
    ``terminated`` recomputed from the kernel's failure with the stage's thresholds
    (``done = terminated | truncated``).  A transition of stage 1 sampled in stage 3
    thus gets the reward and termination that stage 3's environment computes in the
    same post-step state (the reference clock as it was then: relabelling does not
    re-play the dynamics).  Termination is recomputed rather than kept because the
    transition's next state is stored either way: a state that stage 1 let continue
    but stage 3 fails on is a terminal state of stage 3's task, and one that stage 3
    tolerates is not.  A fault (``("next", "info", "fault")`` non-zero) keeps reward
    0 and its stored flags (the fault truncated the episode; its inputs are zeros).
    The time-limit flag ``truncated`` is not a stage parameter and is kept.

    Without a kernel (a task whose terms are callables of the physics), the stored
    terms are re-weighted only: constants inside them stay those of the stage that
    recorded them.
    """

    def __init__(self, weights: Mapping[str, float], kernel=None, params: Mapping[str, float] | None = None,
                 reward_key=("next", "reward")):
        super().__init__(in_keys=[], out_keys=[reward_key])
        self.reward_key = reward_key
        self.kernel = kernel
        self.params: dict[str, float] = dict(params or {})
        self.set_weights(weights)

    def set_weights(self, weights: Mapping[str, float]) -> None:
        self.names: list[str] = list(weights)
        self.register_buffer("weights", torch.tensor([float(weights[n]) for n in self.names]), persistent=False)

    def set_stage(self, weights: Mapping[str, float], params: Mapping[str, float] | None = None) -> None:
        """The current stage: its reward weights and (for a kernel) its full constraints."""
        self.set_weights(weights)
        if params is not None:
            self.params = dict(params)

    def _relabel(self, td: TensorDictBase) -> TensorDictBase:
        if self.kernel is None:
            terms = torch.cat([td.get(("next", "reward_terms", n)) for n in self.names], dim=-1)
            td.set(self.reward_key, (terms * self.weights.to(terms.device, terms.dtype)).sum(-1, keepdim=True))
            return td
        x = {n: td.get(("next", "reward_inputs", n)).double() for n in self.kernel.inputs()}
        terms = self.kernel.reward_terms(x, self.params)
        stacked = torch.stack([terms[n] for n in self.names], dim=-1)
        # (the weights follow the batch: a buffer on a GPU relabels there, and TorchRL moves no transform buffers)
        reward = (stacked * self.weights.to(stacked.device, stacked.dtype)).sum(-1, keepdim=True)
        terminated = self.kernel.failed(x, self.params).unsqueeze(-1)
        fault_key = ("next", "info", "fault")
        if fault_key in td.keys(True):
            fault = td.get(fault_key).reshape(terminated.shape) != 0
            reward = torch.where(fault, torch.zeros_like(reward), reward)
            terminated = torch.where(fault, td.get(("next", "terminated")).reshape(terminated.shape), terminated)
        out = td.get(self.reward_key, None)
        td.set(self.reward_key, reward.to(out.dtype if out is not None else torch.float32))
        terminated = terminated.reshape(td.get(("next", "terminated")).shape)
        td.set(("next", "terminated"), terminated)
        if ("next", "truncated") in td.keys(True):
            td.set(("next", "done"), terminated | td.get(("next", "truncated")))
        else:
            td.set(("next", "done"), terminated)
        return td

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._relabel(tensordict)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._relabel(tensordict)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


def stage_numbers(curriculum: Curriculum, stage: int | None) -> Sequence[int]:
    """Which stages a run covers: one given stage, or all of them in order."""
    if stage is None:
        return range(1, len(curriculum) + 1)
    curriculum.stage(stage)  # validates
    return [stage]
