"""The swappable backends of the training loop, one registry each: collectors and loggers.

:data:`COLLECTORS` (``collector.backend``, one YAML per entry in ``sms/conf/collector/``): each entry
builds one collection segment, a :class:`Segment` (its batches, what to do after a round of updates,
how to close it): ``local`` (this process steps the envs through TorchRL's ``Collector``) and
``distributed`` (TorchRL's ``DistributedCollector`` over worker processes).  :data:`LOGGERS`
(``logger.backend``, ``sms/conf/logger/``): TorchRL's CSV, TensorBoard and Weights & Biases loggers.
A new backend is one registry entry here and one YAML file; the loop names none of them.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Iterable

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, exploration_type

from sms.config import TrainConfig
from sms.curricula import Stage
from sms.registry import Registry
from sms.training.build import make_environment


# ------------------------------------------------------------------ collectors
@dataclasses.dataclass
class Segment:
    """One collection segment as the loop uses it: iterate ``batches``; call ``sync()`` after each round of
    updates (the workers' copies of the actor); ``close()`` at its end (the collector, then its env)."""

    batches: Iterable[TensorDictBase]
    sync: Callable[[], None]
    close: Callable[[], None]


#: collector.backend -> ``(cfg, stage, seed, agent, random_frames, total_frames, visual_encoder) -> Segment``
COLLECTORS: Registry[Callable[..., Segment]] = Registry("collector.backend")


class WarmupPolicy(torch.nn.Module):
    """The collector's policy: uniformly random group and unit actions for the first frames, then the actor.

    The random actions go through the same refinement as the actor's, so every
    transition in the replay buffer has the same keys (``("action", "group")``,
    ``("action", "unit")``, ``("action", "excitation")``) whether it was random or not.
    """

    def __init__(self, agent, random_frames: int):
        super().__init__()
        # registered modules, so that the collector finds the parameters on the policy's device
        # (a plain agent object would hide them: TorchRL warns that it cannot check the device)
        self.agent = agent if isinstance(agent, torch.nn.Module) else PolicyParts(agent)
        self.random_frames = int(random_frames)
        self.n_groups = int(agent.refinement.group_index.max()) + 1
        self.n_units = int(agent.refinement.group_index.numel())

    def _direct(self):
        """``(net, in_keys, refinement)`` when the actor is sms's hierarchical one (its first module), else
        ``None``; found once (a copy of the policy in a worker copies these references with its modules)."""
        if "_direct_parts" not in self.__dict__:
            self.__dict__["_direct_parts"] = self._find_direct()
        return self.__dict__["_direct_parts"]

    def _find_direct(self):
        from sms.modules.actor import EXCITATION_KEY, GROUP_ACTION_KEY, UNIT_ACTION_KEY, ActionRefinement, \
            direct_actor_net

        actor = self.agent.actor
        try:
            direct = direct_actor_net(actor[0]) if len(actor) == 2 else None
            refinement = actor[1]
        except (TypeError, IndexError, KeyError, AttributeError):
            return None
        if (direct is None or not isinstance(refinement, ActionRefinement)
                or list(refinement.in_keys) != [GROUP_ACTION_KEY, UNIT_ACTION_KEY]
                or list(refinement.out_keys) != [EXCITATION_KEY]):
            return None
        return (*direct, refinement)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if self.random_frames <= 0:
            direct = self._direct() if exploration_type() == ExplorationType.RANDOM else None
            if direct is None:
                return self.agent.actor(td)
            # the draw that TorchRL's ProbabilisticActor makes (group head first, one standard normal per
            # element), from the net's distribution parameters, without building distribution objects or
            # the intermediate tensordicts: 2.1 -> 1.0 ms a frame for walk on myolegs, one CPU thread
            from sms.modules import GROUP_ACTION_KEY, UNIT_ACTION_KEY
            from sms.modules.actor import EXCITATION_KEY, tanh_normal_rsample

            net, keys, refinement = direct
            g_loc, g_scale, u_loc, u_scale = net.distribution_params(*(td.get(k) for k in keys))
            group, _ = tanh_normal_rsample(g_loc, g_scale)
            unit, _ = tanh_normal_rsample(u_loc, u_scale)
            td.set(GROUP_ACTION_KEY, group)
            td.set(UNIT_ACTION_KEY, unit)
            td.set(EXCITATION_KEY, refinement.refine(group, unit))
            return td
        from sms.modules import GROUP_ACTION_KEY, UNIT_ACTION_KEY
        from sms.modules.actor import GROUP_HIGH, GROUP_LOW

        shape = td.batch_size
        self.random_frames -= max(1, shape.numel())
        dev = td.device  # the policy's device (the global CPU generator draws either way on the CPU)
        td.set(GROUP_ACTION_KEY, GROUP_LOW + (GROUP_HIGH - GROUP_LOW) * torch.rand(*shape, self.n_groups).to(dev))
        td.set(UNIT_ACTION_KEY, (torch.rand(*shape, self.n_units) * 2 - 1).to(dev))
        return self.agent.refinement(td)


def make_collector(cfg: TrainConfig, env, policy: WarmupPolicy, total_frames: int):
    """TorchRL's collector: the envs step on the CPU (MuJoCo Warp's worlds: on ``cfg.device``), the policy runs
    on the learner's ``cfg.device``
    (the collector moves observations there and actions back) and batches are stored on the CPU."""
    from torchrl.collectors import Collector

    return Collector(
        env,
        policy,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=total_frames,
        max_frames_per_traj=cfg.collector.max_frames_per_traj,
        auto_register_policy_transforms=False,
        env_device=cfg.device if cfg.env.backend == "warp" else "cpu",  # (warp: the worlds live on `device`)
        policy_device=cfg.device,
        storing_device=cfg.replay_buffer.device or "cpu",  # (a buffer on the GPU: batches stay there)
    )


class PolicyParts(torch.nn.Module):
    """What :class:`WarmupPolicy` reads of an agent (its actor and refinement), as registered modules:
    a copy travels to collector processes, and their weights (the amplitude too) can be sent after it."""

    def __init__(self, agent):
        super().__init__()
        self.actor, self.refinement = agent.actor, agent.refinement


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("localhost", 0))
        return int(s.getsockname()[1])


def make_distributed_collector(cfg: TrainConfig, stage: Stage, seed: int, agent, random_frames: int,
                               total_frames: int, visual_encoder=None):
    """TorchRL's ``DistributedCollector`` over ``cfg.collector.workers`` processes (``collector=distributed``).

    Worker ``i`` builds the collection env of ``stage`` (:func:`~sms.training.build.make_environment`) seeded
    ``seed + i`` and runs a copy
    of the warm-up policy (``random_frames`` split over the workers); the learner sends the actor's
    weights with :meth:`update_policy_weights_` after each round of updates.  Batches arrive as
    ``(workers, frames_per_batch / workers)``, like a ``ParallelEnv``'s.
    """
    import functools

    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import DistributedCollector

    c = cfg.collector
    envs = [functools.partial(make_environment, cfg, stage, seed + i, visual_encoder, collect=True)
            for i in range(c.workers)]
    policy = WarmupPolicy(PolicyParts(agent), -(-random_frames // c.workers))
    return DistributedCollector(
        envs, policy, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
        max_frames_per_traj=c.max_frames_per_traj, collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False}, sync=True, backend=c.dist_backend,
        launcher=c.launcher, tcp_port=c.tcp_port if c.tcp_port is not None else _free_port(),
    )


@COLLECTORS.register("local")
def local_segment(cfg: TrainConfig, stage: Stage, seed: int, agent, random_frames: int, total_frames: int,
                  visual_encoder=None) -> Segment:
    """``collector=local``: this process steps the collection env of ``stage`` through :func:`make_collector`."""
    env = make_environment(cfg, stage, seed, visual_encoder, collect=True)
    collector = make_collector(cfg, env, WarmupPolicy(agent, random_frames), total_frames=total_frames)

    def close() -> None:
        collector.shutdown()
        env.close(raise_if_closed=False)  # (the collector closes a ParallelEnv already)

    return Segment(collector, sync=lambda: None, close=close)


@COLLECTORS.register("distributed")
def distributed_segment(cfg: TrainConfig, stage: Stage, seed: int, agent, random_frames: int, total_frames: int,
                        visual_encoder=None) -> Segment:
    """``collector=distributed``: :func:`make_distributed_collector`; the learner's weights go to the
    workers after each round of updates."""
    collector = make_distributed_collector(cfg, stage, seed, agent, random_frames, total_frames, visual_encoder)
    return Segment(collector, sync=collector.update_policy_weights_, close=collector.shutdown)


# --------------------------------------------------------------------- loggers
@dataclasses.dataclass(frozen=True)
class LoggerBackend:
    """A ``logger.backend``: ``make(cfg, run_dir, log_dir)`` builds TorchRL's logger; ``package``: the optional
    package it needs (an extra of ``pyproject.toml`` of the same name), None for none."""

    make: Callable[[TrainConfig, Path, str], Any]
    package: str | None = None


def _csv(cfg: TrainConfig, run_dir: Path, log_dir: str):
    """One CSV file per scalar (``logs/train/scalars/<name>.csv``)."""
    from torchrl.record.loggers import CSVLogger

    return CSVLogger(exp_name="train", log_dir=log_dir)


def _tensorboard(cfg: TrainConfig, run_dir: Path, log_dir: str):
    """An event file in ``logs/train`` (``pip install '.[tensorboard]'``)."""
    from torchrl.record.loggers import TensorboardLogger

    return TensorboardLogger(exp_name="train", log_dir=log_dir)


def _wandb(cfg: TrainConfig, run_dir: Path, log_dir: str):
    """A Weights & Biases run of project ``logger.project`` named ``<task>/<run directory>``, its files in
    ``logs/wandb`` (``pip install '.[wandb]'``; ``logger.offline=true`` or ``WANDB_MODE=offline`` keeps it
    on disk, ``wandb sync`` uploads it later)."""
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(exp_name=f"{cfg.task.name}/{run_dir.name}", save_dir=log_dir, project=cfg.logger.project,
                       offline=cfg.logger.offline)


#: logger.backend -> :class:`LoggerBackend`; every backend gets the same scalars
LOGGERS: Registry[LoggerBackend] = Registry("logger.backend")
LOGGERS.register("csv", LoggerBackend(_csv))
LOGGERS.register("tensorboard", LoggerBackend(_tensorboard, package="tensorboard"))
LOGGERS.register("wandb", LoggerBackend(_wandb, package="wandb"))


def make_logger(cfg: TrainConfig, run_dir: Path):
    """TorchRL's logger of ``logger.backend`` (:data:`LOGGERS`), under ``run_dir/logs``.

    :meth:`~sms.training.Trainer.close` finishes it (a wandb run; flushes TensorBoard's event file).
    """
    import importlib.util

    backend = LOGGERS.get(cfg.logger.backend)
    if backend.package is not None and importlib.util.find_spec(backend.package) is None:
        raise ValueError(f"logger.backend={cfg.logger.backend} needs the {backend.package} package "
                         f"(.venv/bin/pip install '.[{backend.package}]'); or use logger=csv")
    return backend.make(cfg, run_dir, str(run_dir / "logs"))
