"""Builders of the training run's pieces (TorchRL's SAC example style: one ``make_*`` per piece).

``make_environment`` builds every environment (the probe, collection, evaluation),
``make_visual_encoder`` the frozen CNN of a visual ``model.encoder``, ``make_grouping``
the muscle grouping, ``make_agent`` the hierarchical SAC agent (sized from the env's
specs), ``make_replay_buffer`` the replay buffer shared by all stages;
``calibration_samples`` and ``set_threads`` are what the trainer calls around them.
"""
from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path

import torch
from tensordict import TensorDictBase

from typing import Any, Callable

from sms.config import TrainConfig
from sms.curricula import RewardRelabel, Stage
from sms.envs.torchrl import EnvFactory, parallel_env
from sms.registry import Registry

log = logging.getLogger("sms.train")


def make_visual_encoder(cfg: TrainConfig):
    """The frozen CNN of ``model.encoder`` (:mod:`sms.modules.vision`) on the learner's device (a GPU
    encodes the eyes far faster than the CPUs), or None when it is not a visual backbone."""
    from sms.modules.vision import BACKBONES
    from sms.modules.vision import make_visual_encoder as _make

    e = cfg.model.encoder
    if e.params and e.name not in BACKBONES:  # (they would be ignored)
        raise ValueError(f"model.encoder.params {dict(e.params)} are options of a frozen visual backbone "
                         f"({', '.join(BACKBONES.names())}), not of model.encoder.name={e.name!r}: remove them")
    encoder = _make(e.name, e.params)
    return None if encoder is None else encoder.to(cfg.device)


def make_environment(cfg: TrainConfig, stage: Stage, seed: int, visual_encoder=None, *, collect: bool = False):
    """The environment of ``cfg``'s task and body at curriculum ``stage``, seeded ``seed``: the only env builder
    of training and evaluation (the probe env that sizes the networks, every collection segment, each
    distributed worker, ``sms.evaluate``).

    ``visual_encoder`` (:func:`make_visual_encoder`): each eye's image is replaced by the frozen CNN's
    features, computed once per env step (the replay buffer stores features, not images; see
    :mod:`sms.modules.vision`).  ``collect=False``: one env (``sms.envs.torchrl.ComposerEnv``, wrapped
    only for the eyes).  ``collect=True``: what a collector steps (:data:`ENV_BACKENDS` of ``env.backend``:
    ``env.num_envs`` composer envs, a ``ParallelEnv`` above 1 or a ``SerialEnv`` with ``env.parallel=false``;
    or one MuJoCo Warp env of ``env.num_worlds`` worlds) with a step counter and
    each episode's return (``RewardSum``), the eyes of all of them through the CNN in one forward in
    this process, seeded again with ``set_seed(seed)``.
    """
    from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv

    base = ENV_BACKENDS.get(cfg.env.backend)(cfg, _env_factory(cfg, stage, seed), collect)
    transforms = _vision(base, visual_encoder, warn=not collect)
    if collect:
        transforms += [StepCounter(), RewardSum()]
    env = TransformedEnv(base, Compose(*transforms)) if transforms else base
    if collect:
        env.set_seed(seed)
    return env


#: env.backend -> ``(cfg, factory, collect) -> env``: the env a collector steps (``collect=True``) or the single
#: env of the probe and of evaluation (``collect=False``) from the composer recipe ``factory``
ENV_BACKENDS: Registry[Callable[[TrainConfig, EnvFactory, bool], Any]] = Registry("env.backend")


@ENV_BACKENDS.register("composer")
def _composer_env(cfg: TrainConfig, factory: EnvFactory, collect: bool):
    """One composer env, or ``env.num_envs`` of them to collect (worker processes: :func:`parallel_env`,
    TorchRL's default transport; ``env.parallel=false``: a ``SerialEnv`` in this process)."""
    from torchrl.envs import SerialEnv

    if collect and cfg.env.num_envs > 1:
        n = cfg.env.num_envs
        return parallel_env(n, factory, num_threads=cfg.threads) if cfg.env.parallel else SerialEnv(n, factory)
    return factory()


@ENV_BACKENDS.register("warp")
def _warp_env(cfg: TrainConfig, factory: EnvFactory, collect: bool):
    """To collect: one :class:`~sms.envs.warp.WarpEnv` of ``env.num_worlds`` worlds on ``device``.  The probe
    and evaluation get the composer env of the same recipe: the same specs, one world, every feature of
    ``sms.evaluate`` (videos, reference playback, snapshots)."""
    if not collect:
        return factory()
    from sms.envs.warp import WarpEnv

    return WarpEnv(factory, cfg.env.num_worlds, device=cfg.device, deterministic=cfg.env.deterministic,
                   reset_bank=cfg.env.reset_bank)


def _env_factory(cfg: TrainConfig, stage: Stage, seed: int) -> EnvFactory:
    """The picklable recipe of one env of ``cfg`` (what ``ParallelEnv`` workers rebuild)."""
    return EnvFactory(
        task=cfg.task.name,
        stage=dataclasses.asdict(stage),
        body=cfg.body.name,
        seed=seed,
        overrides=dict(cfg.task.options, senses=dict(cfg.body.senses) or None, time_limit=cfg.task.time_limit),
    )


def _vision(env, visual_encoder, warn: bool) -> list:
    """The transform that puts ``env``'s eye images through ``visual_encoder`` ([] without an encoder or eyes)."""
    if visual_encoder is None:
        return []
    from sms.modules.vision import VISION_KEYS, VisionFeatures

    present = [k for k in VISION_KEYS if k in env.observation_spec.keys(include_nested=True)]
    if not present:
        if warn:
            log.warning("model.encoder is a visual backbone but the env has no eye images "
                        "(a body without eyes, or vision off): the encoder is not used")
        return []
    return [VisionFeatures(visual_encoder, in_keys=present)]


def set_threads(threads: int) -> None:
    """Give this process (the learner) ``threads`` torch intra-op threads (config key ``threads``).

    One is the default: for these network sizes a second thread gained nothing on an idle 2-core
    machine and lost most of the throughput when another process kept a core busy (the threads
    spin against it; ``python -m bench.threads``).  Env and collector worker processes always
    run with one (:class:`~sms.envs.torchrl.EnvFactory`); TorchRL's ``ParallelEnv`` raises the
    parent's count again when it closes, so the trainer calls this after every collection segment.
    """
    if torch.get_num_threads() != int(threads):
        torch.set_num_threads(int(threads))


def make_grouping(cfg: TrainConfig, muscle_names: list[str], regions: list[str] | None):
    from sms.modules import grouping as G

    if cfg.grouping.file:
        return G.load_grouping_file(cfg.grouping.file, muscle_names)
    return G.make_grouping(cfg.grouping.name, muscle_names, regions, model=cfg.body.name, **dict(cfg.grouping.params))


def calibration_samples(env, frames: int) -> TensorDictBase:
    """Observations of ``frames`` steps of random excitations (each unit ``max(0, U(-1, 1))``,
    the warm-up's distribution at A = 0) on ``env``: what ``standardize`` encoders are fitted on."""
    from sms.envs.torchrl import ACTION_KEY

    def policy(td):
        return td.set(ACTION_KEY, (torch.rand(*td.batch_size, env.n_units) * 2 - 1).clamp_min(0.0))

    with torch.no_grad():
        rollout = env.rollout(max_steps=int(frames), policy=policy, break_when_any_done=False)
    return rollout.exclude("next").reshape(-1)


def _uses_standardize(cfg: TrainConfig) -> bool:
    return cfg.model.encoder.input_transform == "standardize"


def make_agent(cfg: TrainConfig, env, grouping, input_samples: TensorDictBase | None = None):
    """The agent of ``cfg.model`` (passed as it is: :class:`sms.config.ModelConfig` is the only schema of its
    keys) for ``env``'s specs, on ``cfg.device``; the flat actor gets one group per unit."""
    from sms.modules import make_agent as _make_agent

    group_index = torch.arange(env.n_units) if cfg.model.actor.name == "flat" else grouping.group_index
    obs_spec = env.observation_spec["observation"]
    state_spec = env.observation_spec["state"] if "state" in env.observation_spec.keys() else None
    # the learner on ``cfg.device`` (the standardizers are fitted on the CPU samples first, then moved)
    return _make_agent(obs_spec, env.n_units, group_index, cfg.model, state_spec=state_spec,
                       gamma=cfg.optim.gamma, tau=1.0 - cfg.optim.target_update_polyak,
                       input_samples=input_samples, device=cfg.device)


def make_replay_buffer(cfg: TrainConfig, scratch_dir: Path, relabel: RewardRelabel,
                       generator: torch.Generator | None = None):
    """One buffer for every stage (a memmap under ``scratch_dir``, or in memory on ``replay_buffer.device``),
    each transition packed into one row per dtype (:mod:`sms.training.storage`); ``relabel`` recomputes
    rewards when sampling.

    ``generator`` drives the sampler (its state goes into checkpoints, so that a
    resumed run samples the batches an uninterrupted one does).
    """
    from torchrl.data import TensorDictReplayBuffer

    from sms.training.storage import PackedMemmapStorage, PackedTensorStorage

    # The scratch memmaps are working state: checkpoints hold the buffer's contents.
    shutil.rmtree(scratch_dir, ignore_errors=True)
    if cfg.replay_buffer.device is None:
        scratch_dir.mkdir(parents=True, exist_ok=True)
        storage = PackedMemmapStorage(cfg.replay_buffer.size, scratch_dir=str(scratch_dir))
    else:  # in memory on a device: no disk, no host round trip on a GPU (replay_buffer.device)
        storage = PackedTensorStorage(cfg.replay_buffer.size, device=cfg.replay_buffer.device)
    return TensorDictReplayBuffer(
        storage=storage,
        batch_size=cfg.optim.batch_size,
        prefetch=cfg.replay_buffer.prefetch or None,
        transform=relabel,
        generator=generator,
    )

