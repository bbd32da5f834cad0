"""Typed configuration: the Hydra schema of ``python -m sms.train`` as dataclasses.

The YAML files under ``sms/conf/`` fill these dataclasses; Hydra validates every
override against them (an unknown key or a wrong type is rejected).  Key names
follow TorchRL's SAC example (``collector.total_frames``, ``optim.utd_ratio``...).
Tests and notebooks build the same objects without Hydra.
"""
from __future__ import annotations

import dataclasses
import importlib.util
from dataclasses import field
from typing import Any, Optional

from omegaconf import MISSING


@dataclasses.dataclass
class SenseOptionsConfig:
    noise_std: float = 0.0  # Gaussian noise (std, in the sense's units) added by composer's corruptor
    delay: int = 0  # control steps of latency (composer observable delay)
    update_interval: int = 1  # control steps between updates of the sense


@dataclasses.dataclass
class BodyConfig:
    name: str = "sms_human"  # body registry name (`python -m sms.describe` lists them) or a MuJoCo XML path
    senses: dict[str, Any] = field(default_factory=dict)  # sense name -> SenseOptionsConfig overrides


@dataclasses.dataclass
class TaskConfig:
    name: str = MISSING  # task registry name: reach, ...
    time_limit: Optional[float] = None  # episode length in seconds (None: the task's default)
    options: dict[str, Any] = field(default_factory=dict)  # task constructor options


@dataclasses.dataclass
class EnvConfig:
    num_envs: int = 1  # environments stepped per collector (ParallelEnv above 1; composer backend)
    parallel: bool = True  # ParallelEnv (processes) or SerialEnv when num_envs > 1
    backend: str = "composer"  # composer (C MuJoCo, one world per env) or warp (MuJoCo Warp: num_worlds at once)
    num_worlds: int = 1  # warp: worlds stepped at once on `device` (one batched env; composer: must be 1)
    deterministic: bool = False  # warp: MuJoCo Warp's deterministic kernels (opt.deterministic: every DeterminismType)
    reset_bank: int = 0  # warp: 0 resets each world on the host; N samples N starts once and copies drawn ones in on the device


@dataclasses.dataclass
class CollectorConfig:
    total_frames: Optional[int] = None  # cap on every stage: it ends at min(this, its advance.frames), in whole batches
    init_random_frames: int = 1_000  # uniformly random excitations before the policy acts (first stage only)
    frames_per_batch: int = 50  # frames collected between rounds of updates
    max_frames_per_traj: int = -1  # -1: episodes end only by the task
    max_seconds: Optional[float] = None  # wall-clock budget of each stage (None: frames only)
    backend: str = "local"  # local (this process steps the envs) or distributed (TorchRL's DistributedCollector)
    workers: int = 2  # distributed: collector processes
    launcher: str = "mp"  # distributed: mp (processes on this machine) or submitit (Slurm)
    dist_backend: str = "gloo"  # distributed: torch.distributed backend
    tcp_port: Optional[int] = None  # distributed: rank-0 rendezvous port (None: a free port)


@dataclasses.dataclass
class OptimConfig:
    utd_ratio: float = 1.0  # gradient updates per collected frame
    batch_size: int = 256  # transitions per update
    lr: float = 3e-4  # Adam learning rate of actor, critics and temperatures
    gamma: float = 0.99  # discount
    target_update_polyak: float = 0.995  # soft target update: target = p*target + (1-p)*online
    weight_decay: float = 0.0  # Adam weight decay
    max_grad_norm: Optional[float] = None  # clip gradients to this norm (None: no clipping)
    actor_delay_frames: int = 0  # frames of the experiment before the actor and temperatures are first updated (critics learn meanwhile)
    # float32, or bfloat16: the update's matrix products (sense encoders, actor trunk, critics' first layer) in
    # bfloat16 under autocast; actor heads, critic layers after the first, losses and parameters stay float32
    # (sms/modules/precision.py; the acting policy is float32 either way)
    precision: str = "float32"


@dataclasses.dataclass
class ReplayBufferConfig:
    size: int = 1_000_000  # capacity in transitions (shared by all stages)
    prefetch: int = 0  # batches sampled ahead in a background thread (0: off)
    device: Optional[str] = None  # null: a memmap on disk; cpu, cuda[:N]: in memory on that device (the GPU regime)


@dataclasses.dataclass
class ActorConfig:
    name: str = "hierarchical"  # hierarchical (group + unit heads) or flat
    hidden_sizes: list[int] = field(default_factory=list)  # hidden layers of each head after the trunk ([]: linear)
    trunk_size: int = 256  # width of the shared trunk over the sense encodings
    trunk_layers: int = 2  # depth of the shared trunk
    activation: str = "relu"  # relu, elu, tanh, silu
    init_alpha: float = 0.1  # initial entropy temperature of each head
    target_entropy_group: Optional[float] = None  # None: -K (one nat per group action dimension)
    target_entropy_unit: Optional[float] = None  # None: -N
    refinement_max: float = 0.5  # largest refinement amplitude A a stage schedule may reach
    init_excitation: Optional[float] = None  # median group action of the untrained policy, in (-1, 1): its clip to [0, 1] is the excitation, below 0 rest with a margin (None: about 0, rest)
    init_scale: Optional[float] = None  # pre-tanh std of the untrained policy's group actions (None: 1.0)
    group_activation: str = "clip"  # group action -> excitation level: clip (identity) or sigmoid (MyoSuite's)


@dataclasses.dataclass
class CriticConfig:
    name: str = "twin_q"  # twin Q networks over observation (+ privileged state) and excitation (the only critic)
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])  # MLP after the encoders
    activation: str = "relu"  # relu, elu, tanh, silu: the critics' own (the actor's is model.actor.activation)


@dataclasses.dataclass
class EncoderConfig:
    name: str = "mlp"  # encoder kind of each entry (sms.modules.encoders.ENCODERS: mlp, identity, a visual backbone)
    layout: str = "per_sense"  # per_sense (an MLP per sense), per_sense_fused (the same, batched) or concat
    hidden_sizes: list[int] = field(default_factory=lambda: [64])  # MLP of each sense encoder
    out_features: int = 64  # encoding width of each sense
    params: dict[str, Any] = field(default_factory=dict)  # frozen visual backbone options (weights: a path)
    input_transform: str = "symlog"  # symlog (scale-free raw senses), standardize (symlog + z-score fitted once), none
    calibration_frames: int = 1000  # random-excitation frames whose observations fit `standardize` (not stored)


@dataclasses.dataclass
class ModelConfig:
    """The networks: what ``sms.modules.make_agent`` builds (the only description of these keys; the
    learner's discount and target rate come from :class:`OptimConfig`)."""

    actor: ActorConfig = field(default_factory=ActorConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)


def with_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    """A copy of the config dataclass ``cfg`` with dotted keys replaced, as Hydra's ``key=value``
    overrides would (``with_overrides(ModelConfig(), {"actor.trunk_size": 64, "encoder.layout": "concat"})``);
    an unknown key is refused with the valid ones."""
    grouped: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        grouped.setdefault(head, {})[rest] = value
    names = {f.name for f in dataclasses.fields(cfg)}
    changes = {}
    for head, values in grouped.items():
        if head not in names:
            raise ValueError(f"unknown key {head!r} of {type(cfg).__name__}; valid choices: {', '.join(sorted(names))}")
        if "" in values:
            changes[head] = values[""]
        else:
            changes[head] = with_overrides(getattr(cfg, head), values)
    return dataclasses.replace(cfg, **changes)


@dataclasses.dataclass
class GroupingConfig:
    name: str = "anatomical"  # grouping strategy (sms.modules.grouping.GROUPINGS): none, anatomical, dynsyn, ...
    params: dict[str, Any] = field(default_factory=dict)  # strategy options (e.g. k)
    file: Optional[str] = None  # YAML/JSON of unit name -> group name (overrides the strategy)


@dataclasses.dataclass
class CurriculumConfig:
    task: str = ""  # which task the stages belong to
    stages: list[Any] = field(default_factory=list)  # list of stages (see sms.curricula.Stage)


@dataclasses.dataclass
class LoggerConfig:
    backend: str = "csv"  # csv, tensorboard or wandb (TorchRL's loggers; the last two are optional extras)
    log_interval: int = 1_000  # frames between log lines
    progress_bar: bool = True  # tqdm bar with frames/s and ETA
    project: str = "sms"  # wandb: the project of the run
    offline: bool = False  # wandb: keep the run on disk under logs/ (wandb sync uploads it later)


@dataclasses.dataclass
class CheckpointConfig:
    interval: int = 10_000  # frames between checkpoints (and one at the end of every stage)
    save_buffer: bool = True  # include the replay buffer (needed to continue a stage)
    load_buffer: bool = True  # continue with the checkpoint's replay buffer (false: networks and counters, empty buffer)
    keep: int = 2  # newest checkpoints kept (older ones deleted; a corrupted newest falls back to the previous)


@dataclasses.dataclass
class TrainConfig:
    seed: int = 0  # seeds torch, numpy and the environments
    device: str = "cpu"  # the learner's device (cpu, cuda, cuda:N): networks, updates, the collector's policy
    threads: int = 1  # the learner's torch intra-op threads (env and collector workers always run with one)
    name: str = "default"  # experiment name: the run directory is runs/<task>/<name>
    run_dir: Optional[str] = None  # explicit run directory (overrides runs/<task>/<name>)
    init_from: Optional[str] = None  # zoo:<task>/<name>: start from a zoo entry's networks and temperatures
    # a run directory that holds a run continues it; with a key changed that changes the learning, `auto` refuses
    # (one line naming the keys), `force` continues with the change (recorded in config_changes.jsonl)
    resume: str = "auto"
    body: BodyConfig = field(default_factory=BodyConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    replay_buffer: ReplayBufferConfig = field(default_factory=ReplayBufferConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    grouping: GroupingConfig = field(default_factory=GroupingConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)


#: collector.backend and logger.backend: the names of the registries sms.training.backends.COLLECTORS and LOGGERS
#: (checked before any work; tests/test_config_keys.py keeps them equal to the registries and conf/ YAMLs)
COLLECTOR_BACKENDS = ("local", "distributed")
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb")
#: env.backend: the names of sms.training.build.ENV_BACKENDS (and of sms.envs.torchrl.ENV_BACKENDS)
ENV_BACKENDS = ("composer", "warp")
#: model.actor.name and model.critic.name: what each option of model/actor and model/critic builds
ACTORS = ("hierarchical", "flat")
CRITICS = ("twin_q", "twin_q_shared")
#: model.encoder.layout (sms.modules.encoders.LAYOUTS)
ENCODER_LAYOUTS = ("per_sense", "per_sense_fused", "concat")


def _bad(name: str, value: Any, rule: str) -> ValueError:
    return ValueError(f"{name} must be {rule}, got {value!r}")


def _device_available(device: str) -> bool:
    """Whether ``device`` names a torch device this machine has."""
    import torch

    try:
        d = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        return False
    if d.type == "cpu":
        return True
    if d.type == "cuda":
        return torch.cuda.is_available() and (d.index is None or d.index < torch.cuda.device_count())
    return False


def _warp_installed() -> bool:
    return importlib.util.find_spec("warp") is not None and importlib.util.find_spec("mujoco_warp") is not None


def validate(cfg: TrainConfig) -> None:
    """Reject impossible values (a zero or negative budget, a batch larger than the buffer...) with one line."""
    from sms.modules.precision import PRECISIONS

    checks: list[tuple[str, Any, bool, str]] = [
        ("seed", cfg.seed, cfg.seed >= 0, "0 or more"),
        ("resume", cfg.resume, cfg.resume in ("auto", "force"), "auto or force"),
        ("device", cfg.device, _device_available(cfg.device),
         "cpu, or cuda / cuda:N when this machine has a CUDA GPU (torch.cuda.is_available())"),
        ("device", cfg.device, cfg.collector.backend != "distributed" or str(cfg.device) == "cpu",
         "cpu with collector=distributed (its workers copy the actor; a GPU learner needs collector=local)"),
        ("threads", cfg.threads, cfg.threads >= 1, "at least 1"),
        ("env.num_envs", cfg.env.num_envs, cfg.env.num_envs >= 1, "at least 1"),
        ("env.backend", cfg.env.backend, cfg.env.backend in ENV_BACKENDS, f"one of {', '.join(ENV_BACKENDS)}"),
        ("env.backend", cfg.env.backend, cfg.env.backend != "warp" or _warp_installed(),
         "composer, or warp once MuJoCo Warp is installed (.venv/bin/pip install '.[warp]')"),
        ("env.num_worlds", cfg.env.num_worlds, cfg.env.num_worlds >= 1, "at least 1"),
        ("env.reset_bank", cfg.env.reset_bank, cfg.env.reset_bank >= 0, "0 (host resets) or more"),
        ("env.reset_bank", cfg.env.reset_bank, cfg.env.backend == "warp" or cfg.env.reset_bank == 0,
         "0 with env.backend=composer (a bank of starts is the warp backend's)"),
        ("env.num_worlds", cfg.env.num_worlds, cfg.env.backend == "warp" or cfg.env.num_worlds == 1,
         "1 with env.backend=composer (its option is env.num_envs; env.backend=warp steps env.num_worlds)"),
        ("env.num_envs", cfg.env.num_envs, cfg.env.backend != "warp" or cfg.env.num_envs == 1,
         "1 with env.backend=warp (one batched env of env.num_worlds worlds)"),
        ("collector.backend", cfg.collector.backend, cfg.env.backend != "warp" or cfg.collector.backend == "local",
         "local with env.backend=warp (the batched env steps in the learner's process)"),
        ("collector.total_frames", cfg.collector.total_frames,
         cfg.collector.total_frames is None or cfg.collector.total_frames >= 1, "at least 1"),
        ("collector.init_random_frames", cfg.collector.init_random_frames, cfg.collector.init_random_frames >= 0,
         "0 or more"),
        ("collector.frames_per_batch", cfg.collector.frames_per_batch, cfg.collector.frames_per_batch >= 1,
         "at least 1"),
        ("collector.max_seconds", cfg.collector.max_seconds,
         cfg.collector.max_seconds is None or cfg.collector.max_seconds > 0, "positive or null"),
        ("collector.backend", cfg.collector.backend, cfg.collector.backend in COLLECTOR_BACKENDS,
         f"one of {', '.join(COLLECTOR_BACKENDS)}"),
        ("collector.workers", cfg.collector.workers, cfg.collector.workers >= 1, "at least 1"),
        ("collector.launcher", cfg.collector.launcher, cfg.collector.backend != "distributed"
         or cfg.collector.launcher != "submitit" or importlib.util.find_spec("submitit") is not None,
         "mp, or submitit once the submitit package is installed (.venv/bin/pip install submitit)"),
        ("logger.backend", cfg.logger.backend, cfg.logger.backend in LOGGER_BACKENDS,
         f"one of {', '.join(LOGGER_BACKENDS)}"),
        ("logger.backend", cfg.logger.backend, cfg.logger.backend not in ("tensorboard", "wandb")
         or importlib.util.find_spec(cfg.logger.backend) is not None,
         f"csv, or {cfg.logger.backend} once its package is installed (.venv/bin/pip install '.[{cfg.logger.backend}]')"),
        ("collector.frames_per_batch", cfg.collector.frames_per_batch,
         cfg.collector.backend != "distributed" or cfg.collector.frames_per_batch % cfg.collector.workers == 0,
         f"a multiple of collector.workers ({cfg.collector.workers}) with collector=distributed"),
        ("optim.batch_size", cfg.optim.batch_size, cfg.optim.batch_size >= 1, "at least 1"),
        ("optim.batch_size", cfg.optim.batch_size, cfg.optim.batch_size <= cfg.replay_buffer.size,
         f"at most replay_buffer.size ({cfg.replay_buffer.size})"),
        ("optim.utd_ratio", cfg.optim.utd_ratio, cfg.optim.utd_ratio > 0, "positive"),
        ("optim.lr", cfg.optim.lr, cfg.optim.lr > 0, "positive"),
        ("optim.gamma", cfg.optim.gamma, 0 < cfg.optim.gamma <= 1, "in (0, 1]"),
        ("optim.target_update_polyak", cfg.optim.target_update_polyak, 0 <= cfg.optim.target_update_polyak < 1,
         "in [0, 1)"),
        ("optim.actor_delay_frames", cfg.optim.actor_delay_frames, cfg.optim.actor_delay_frames >= 0, "0 or more"),
        ("optim.precision", cfg.optim.precision, cfg.optim.precision in PRECISIONS, f"one of {', '.join(PRECISIONS)}"),
        ("optim.max_grad_norm", cfg.optim.max_grad_norm,
         cfg.optim.max_grad_norm is None or cfg.optim.max_grad_norm > 0, "positive or null"),
        ("replay_buffer.size", cfg.replay_buffer.size, cfg.replay_buffer.size >= 1, "at least 1"),
        ("replay_buffer.device", cfg.replay_buffer.device,
         cfg.replay_buffer.device is None or _device_available(cfg.replay_buffer.device),
         "null (a memmap on disk), cpu, or cuda / cuda:N when this machine has a CUDA GPU"),
        ("replay_buffer.prefetch", cfg.replay_buffer.prefetch, cfg.replay_buffer.prefetch >= 0, "0 or more"),
        ("task.time_limit", cfg.task.time_limit, cfg.task.time_limit is None or cfg.task.time_limit > 0,
         "positive or null"),
        ("logger.log_interval", cfg.logger.log_interval, cfg.logger.log_interval >= 1, "at least 1"),
        ("checkpoint.interval", cfg.checkpoint.interval, cfg.checkpoint.interval >= 1, "at least 1"),
        ("checkpoint.keep", cfg.checkpoint.keep, cfg.checkpoint.keep >= 1, "at least 1"),
    ]
    checks += [
        ("model.actor.name", cfg.model.actor.name, cfg.model.actor.name in ACTORS, f"one of {', '.join(ACTORS)}"),
        ("model.critic.name", cfg.model.critic.name, cfg.model.critic.name in CRITICS, f"one of {', '.join(CRITICS)}"),
        ("model.encoder.layout", cfg.model.encoder.layout, cfg.model.encoder.layout in ENCODER_LAYOUTS,
         f"one of {', '.join(ENCODER_LAYOUTS)}"),
        ("model.actor.refinement_max", cfg.model.actor.refinement_max,
         cfg.model.actor.name != "flat" or cfg.model.actor.refinement_max == 0,
         "0 with model/actor=flat (no refinement)"),
        ("model.actor.target_entropy_unit", cfg.model.actor.target_entropy_unit,
         cfg.model.actor.name != "flat" or cfg.model.actor.target_entropy_unit is None,
         "null with model/actor=flat (no unit head acts)"),
        ("curriculum.task", cfg.curriculum.task, cfg.curriculum.task in ("", cfg.task.name),
         f"{cfg.task.name!r} (the task's name; these stages belong to another task)"),
    ]
    for name, value, ok, rule in checks:
        if not ok:
            raise _bad(name, value, rule)
    _check_advancement_metrics(cfg)
    for i, stage in enumerate(cfg.curriculum.stages):
        frames = ((stage or {}).get("advance") or {}).get("frames") if isinstance(stage, dict) else None
        if frames is not None and (not isinstance(frames, int) or frames < 1):
            raise _bad(f"curriculum.stages.{i}.advance.frames", frames, "a whole number of frames, at least 1")


def _check_advancement_metrics(cfg: TrainConfig) -> None:
    """A stage that advances on a metric the task's environment does not emit would never advance early."""
    metrics = [(i, ((s or {}).get("advance") or {}).get("metric")) for i, s in enumerate(cfg.curriculum.stages)
               if isinstance(s, dict)]
    if not any(m is not None for _, m in metrics):
        return
    from sms.curricula import METRICS
    from sms.envs.tasks import advancement_metrics

    valid = advancement_metrics(cfg.task.name)
    for i, metric in metrics:
        if metric is not None and metric not in valid:
            what = (f"curriculum.stages.{i}.advance.metric {metric!r} is not emitted by task {cfg.task.name!r}"
                    if metric in METRICS else
                    f"unknown advancement metric {metric!r} (curriculum.stages.{i}.advance.metric) for task "
                    f"{cfg.task.name!r}")
            raise ValueError(f"{what}; valid choices: {', '.join(valid)}")


def register_configs() -> None:
    """Register the schemas with Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)


def to_typed(cfg) -> TrainConfig:
    """An OmegaConf config (as Hydra composed it) -> a validated :class:`TrainConfig`.

    ``stage`` is a plain key added with ``+stage=N`` (Hydra rejects an integer
    config-group override), so it is not part of the schema: read it with
    ``cfg.get("stage")``.
    """
    from omegaconf import OmegaConf

    data = OmegaConf.to_container(cfg, resolve=False)
    data.pop("hydra", None)
    data.pop("stage", None)
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConfig), data))
