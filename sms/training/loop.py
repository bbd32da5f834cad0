"""The stage-wise training loop: collector -> shared replay buffer -> hierarchical SAC updates.

The pieces come from :mod:`sms.training.build` (``make_environment``, ``make_grouping``,
``make_agent``, ``make_replay_buffer``) and :mod:`sms.training.backends` (the collector and
logger of ``collector.backend`` and ``logger.backend``); :class:`Trainer` runs the stages of a
task's curriculum in order (or one stage, continuing from the previous stage's checkpoint and
replay buffer in the same run directory).  A stage (:meth:`Trainer.run_stage`) is a series of
collection segments (``_collect_segment``); each batch is stored and learned from (``_learn``:
``optim.utd_ratio`` updates per frame), reported (``_report``) and checked for the stage's end
(``_stop_segment``: the advancement rule, ``collector.max_seconds``, a signal).

Run directory layout::

    <run_dir>/config.yaml            resolved config
    <run_dir>/logs/                  TorchRL logger output (csv, tensorboard or wandb)
    <run_dir>/checkpoints/latest     name of the newest complete checkpoint (for people; not trusted)
    <run_dir>/checkpoints/ckpt-<frames>/state.pt, buffer/, manifest.json   (written atomically)
    <run_dir>/learning_curve.png     episode return and success against frames

Crash safety.  A checkpoint is written into a temporary directory, its
``manifest.json`` (size and sha256 of every file) last, then renamed into place;
the last ``checkpoint.keep`` are kept.  On start the newest checkpoint whose
manifest verifies is used; a corrupted or partial one is skipped with a warning
(and set aside as ``corrupt-ckpt-<frames>``).  SIGINT/SIGTERM finish the current
collection batch and its updates, write a checkpoint and exit (code 128 + signal).

Exact resume.  A stage is collected in segments of ``checkpoint.interval`` frames;
each segment builds a fresh env and collector seeded from (seed, stage, frames),
and every checkpoint ends a segment (an episode in progress there is cut, its
transitions kept; the rebuild costs about one env construction per interval).  With the RNG states in the checkpoint
(torch, numpy, python, the replay-buffer sampler's own ``torch.Generator``) a run
killed after a checkpoint and resumed continues bit for bit as the uninterrupted
run does (``replay_buffer.prefetch=0``; prefetching samples ahead).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import random
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from sms.config import TrainConfig
from sms.curricula import Curriculum, EpisodeStats, RewardRelabel, Stage, should_advance, stage_numbers
from sms.envs.torchrl import FAULTS
from sms.training.backends import COLLECTORS, make_logger
from sms.training.storage import check_buffer_fits, free_bytes, transition_bytes
from sms.training.build import (_uses_standardize, calibration_samples, make_agent, make_environment, make_grouping,
                                make_replay_buffer, make_visual_encoder, set_threads)
from sms.training.checkpoint import (checkpoint_dirs, latest_checkpoint, load_buffer, missing_reward_inputs,
                                     read_state, rng_state, segment_seed, set_rng_state, write_checkpoint)

log = logging.getLogger("sms.train")


class TrainingInterrupted(Exception):
    """SIGINT/SIGTERM arrived: the current step was finished and ``checkpoint`` written."""

    def __init__(self, signum: int, checkpoint: Path):
        self.signum, self.checkpoint = int(signum), checkpoint
        super().__init__(f"{signal.Signals(signum).name}: checkpoint written to {checkpoint}")


def source_commit() -> str | None:
    """The git commit of the sms source tree that runs (``+dirty`` with uncommitted changes), None outside git."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


def hardware() -> str:
    """This machine in words: CPU model, cores, and the GPU when torch sees one."""
    import platform

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = f", {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""
    return f"{model}, {os.cpu_count()} cores{gpu}"


def record_invocation(run_dir: Path, frames: int) -> None:
    """Append this process's command line, commit, hardware and starting frame count to
    ``<run_dir>/invocations.jsonl``: how the run was made, for :mod:`sms.zoo`'s manifest."""
    import sys

    entry = {"argv": ["python", "-m", "sms.train", *sys.argv[1:]], "commit": source_commit(),
             "hardware": hardware(), "frames_at_start": int(frames),
             "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    with open(Path(run_dir) / "invocations.jsonl", "a") as f:
        f.write(json.dumps(entry) + "\n")


# ------------------------------------------------------------------ trainer
@dataclasses.dataclass
class _StageProgress:
    """What one stage carries from batch to batch and segment to segment: its episode window, the episodes
    ended in it, its progress bar and clock, the frames of the last log line, the last losses, whether it ends."""

    stats: EpisodeStats
    episodes: int
    bar: Any
    t0: float
    frames0: int
    last_log: int
    losses: dict[str, Any] = dataclasses.field(default_factory=dict)  # the last update's (tensors on the device)
    stop: bool = False  # the stage ends: its advancement rule is met or the wall-clock budget is spent

    def fps(self, frames: int) -> float:
        """Frames per second of this stage so far (``frames``: the experiment's frame count now)."""
        return (frames - self.frames0) / max(1e-9, time.perf_counter() - self.t0)


def _host_view(data: TensorDictBase) -> TensorDictBase:
    """The batch's ``next`` entries without the observations, on the CPU (a no-op for a CPU batch): the episode
    statistics and fault tally read them element by element, which on a GPU would wait for the device at
    each read; one copy of the few scalars per transition instead."""
    if data.device is not None and data.device.type == "cpu":
        return data
    return data.select("next").exclude(("next", "observation"), ("next", "state")).to("cpu")


class Trainer:
    """Runs the stages of one task's curriculum on one agent and one replay buffer."""

    def __init__(self, cfg: TrainConfig, curriculum: Curriculum, run_dir: Path, stage: int | None = None):
        self.cfg = cfg
        self.curriculum = curriculum
        self.run_dir = Path(run_dir)
        self.stages = list(stage_numbers(curriculum, stage))
        self.frames = 0  # frames collected over the whole experiment
        self.updates = 0
        self.stage_no = self.stages[0]
        self.stage_frames = 0
        self.completed: list[int] = []
        self.history: list[dict[str, float]] = []
        self.fault_counts = dict.fromkeys(FAULTS, 0)
        self._signal: int | None = None  # set by the SIGINT/SIGTERM handler
        self._stage_stats: dict[str, Any] | None = None  # episode window of an interrupted stage
        # The replay buffer's sampler has its own generator: its state is checkpointed.  It lives where the
        # storage does (TorchRL draws the indices on the storage's device: a CPU generator cannot drive a
        # buffer on a GPU)
        self.sampler_rng = torch.Generator(device=cfg.replay_buffer.device or "cpu").manual_seed(cfg.seed)
        set_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        random.seed(cfg.seed)
        self.device = torch.device(cfg.device)  # the learner's: networks, losses, optimisers, sampled batches
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Build one env to size the networks and to read the muscle names.
        self.visual_encoder = make_visual_encoder(cfg)  # None unless model.encoder is a frozen CNN
        probe = make_environment(cfg, curriculum.stage(self.stages[0]), cfg.seed, self.visual_encoder)
        walker = probe.task.walker
        self.grouping = make_grouping(cfg, list(walker.muscle_names), list(walker.muscle_regions))
        samples = calibration_samples(probe, cfg.model.encoder.calibration_frames) if _uses_standardize(cfg) else None
        self.agent = make_agent(cfg, probe, self.grouping, input_samples=samples)
        self.reward_terms = list(probe.task.reward_terms)
        self.default_weights = dict(probe.task.default_weights)  # a term no stage names: 1.0 unless the task says
        # the task's pure reward terms and its constraints before any stage: the relabelling applies the
        # kernel with the current stage's constraints (defaults, task options, then the stage's overrides)
        self.reward_kernel = probe.task.kernel
        self.base_constraints = dict(probe.task.base_constraints)
        n_units = int(self.grouping.group_index.numel())
        self.transition_bytes = transition_bytes(probe, n_units if cfg.model.actor.name == "flat" else self.grouping.k,
                                                 n_units)
        probe.close()
        rb = cfg.replay_buffer  # (an in-memory capacity that cannot fit is refused before any work)
        warning = check_buffer_fits(rb.size, rb.device, self.transition_bytes,
                                    free_bytes(rb.device) if rb.device is not None else None, self.run_dir)
        if warning:
            log.warning(warning)
        self.optimizers = self.agent.optimizers(lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
        first = curriculum.stage(self.stages[0])
        self.relabel = RewardRelabel(self._weights(first), kernel=self.reward_kernel, params=self._constraints(first))
        self.buffer = make_replay_buffer(cfg, self.run_dir / "replay", self.relabel, generator=self.sampler_rng)
        self.logger = make_logger(cfg, self.run_dir)
        # what this run has cost so far (its checkpoint's, then this process's clocks on top)
        self.cost = {"wall_s": 0.0, "cpu_s": 0.0}
        self._clock0 = (time.perf_counter(), time.process_time())
        self._restore(stage)
        record_invocation(self.run_dir, self.frames)

    # ------------------------------------------------------------ helpers
    def _weights(self, stage: Stage) -> dict[str, float]:
        base = {**dict.fromkeys(self.reward_terms, 1.0), **self.default_weights}
        base.update(stage.reward_weights)
        return base

    def _constraints(self, stage: Stage) -> dict[str, float]:
        """The constraints of ``stage``'s environment: the task's before any stage, then the stage's."""
        return {**self.base_constraints, **stage.constraints}

    def _restore(self, stage: int | None) -> None:
        ck = latest_checkpoint(self.run_dir, set_aside=True)
        if ck is None and checkpoint_dirs(self.run_dir):
            raise ValueError(f"no usable checkpoint in {self.run_dir / 'checkpoints'}: "
                             f"{len(checkpoint_dirs(self.run_dir))} partial or corrupted (move them away to start afresh)")
        if ck is None:
            if self.cfg.init_from is not None:
                self._init_from(self.cfg.init_from)
            elif stage is not None and stage > 1:
                log.warning("no checkpoint in %s: starting stage %d from scratch", self.run_dir, stage)
            return
        if self.cfg.init_from is not None:
            log.info("init_from=%s ignored: %s has a checkpoint, which is continued", self.cfg.init_from,
                     self.run_dir)
        self.load_checkpoint(ck)
        if stage is None:
            # Resume: skip the stages that are done, continue the interrupted one.
            self.stages = [s for s in self.stages if s not in self.completed]
        elif stage != self.stage_no:
            self.stage_frames = 0
        log.info("continuing from %s (frames=%d, stage=%d)", ck, self.frames, self.stage_no)

    def _init_from(self, name: str) -> None:
        """Start from zoo entry ``name``'s networks and temperatures (fresh optimisers, an empty buffer, the
        counters at 0) and record it as this run's parent (``<run_dir>/parent.json``, :func:`sms.zoo.lineage_of`)."""
        from sms import zoo

        entry, weights = zoo.init_from_entry(name, self.cfg)
        if weights["grouping"].reshape(-1).tolist() != self.grouping.group_index.reshape(-1).tolist():
            raise ValueError(f"init_from={name}: the entry's muscle grouping differs from this run's "
                             f"(grouping={self.cfg.grouping.name}); use the entry's grouping")
        try:
            self.agent.loss.load_state_dict(weights["loss"])
        except RuntimeError as e:
            first = str(e).strip().splitlines()[0]
            raise ValueError(f"init_from={name} does not fit this run's networks ({first[:160]}): use the entry's "
                             f"model sizes (its config.yaml)") from None
        (self.run_dir / "parent.json").write_text(json.dumps(zoo.lineage_of(entry), indent=1) + "\n")
        log.info("starting from zoo entry %s (%d frames, %.2f CPU h)", entry.name, entry.manifest["frames"],
                 entry.manifest["cpu_s"] / 3600)

    def save_checkpoint(self, stats: EpisodeStats | None = None, episodes: int = 0) -> Path:
        """Write ``checkpoints/ckpt-<frames>`` atomically (:func:`~sms.training.checkpoint.write_checkpoint`).

        ``stats``/``episodes``: the episode window of the stage in progress, so that
        an advancement rule sees the same episodes after a resume.  The env seeds are not
        stored: a resumed segment's env is seeded by :func:`segment_seed` of (seed, stage, frames).
        """
        state = {
            "loss": self.agent.loss.state_dict(),  # actor, critics, target critics, log-alphas
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "frames": self.frames,
            "updates": self.updates,
            "stage": self.stage_no,
            "stage_frames": self.stage_frames,
            "completed": list(self.completed),
            "rng": rng_state(),
            "sampler_rng": self.sampler_rng.get_state(),
            "stage_stats": None if stats is None else {
                "history": {m: list(h) for m, h in stats.history.items()}, "episodes": int(episodes),
                "window": stats.window},
            "fault_counts": dict(self.fault_counts),
            "history": self.history,
            "grouping": self.grouping.group_index,
            "cost": self.cost_now(),
        }
        buffer = self.buffer if self.cfg.checkpoint.save_buffer and len(self.buffer) else None
        return write_checkpoint(self.run_dir, self.frames, state, buffer, keep=self.cfg.checkpoint.keep)

    def load_checkpoint(self, path: Path) -> None:
        """Restore everything from checkpoint ``path``; any problem with its content is one ``ValueError``."""
        def unusable(e: BaseException) -> ValueError:  # (a file that verifies but cannot be read: one clear error)
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            return ValueError(f"checkpoint {path} is unusable ({type(e).__name__}: {first[:200]})")

        try:
            state = read_state(path)
            saved, ours = state["grouping"].reshape(-1), self.grouping.group_index
        except Exception as e:  # noqa: BLE001 - unpickling a damaged file raises anything
            raise unusable(e) from None
        if saved.numel() != ours.numel():
            raise ValueError(f"checkpoint {path} is for a body with {saved.numel()} muscles, this one has "
                             f"{ours.numel()}: use another run_dir")
        try:
            self.agent.loss.load_state_dict(state["loss"])
            for k, o in self.optimizers.items():
                o.load_state_dict(state["optimizers"][k])
        except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            from sms.modules.agent import layout_of_state_dict

            layout, critic = layout_of_state_dict(state["loss"])
            if layout is not None and (layout, critic) != (self.cfg.model.encoder.layout, self.cfg.model.critic.name):
                raise ValueError(f"checkpoint {path} was trained with model.encoder.layout={layout} "
                                 f"model/critic={critic} (this run: {self.cfg.model.encoder.layout}, "
                                 f"{self.cfg.model.critic.name}): add those two overrides to continue it") from None
            raise ValueError(f"checkpoint {path} does not fit this model ({first}): use another run_dir") from None
        buffered = (path / "buffer").exists() and self.cfg.checkpoint.load_buffer
        try:
            missing = missing_reward_inputs(path / "buffer", self.reward_kernel) if buffered else []
        except Exception as e:  # noqa: BLE001 - a damaged buffer's metadata raises anything
            raise unusable(e) from None
        if missing:
            raise ValueError(f"checkpoint {path}: its replay buffer has no reward inputs {missing} of task "
                             f"{self.cfg.task.name} (written by an older sms); continue it with that version, "
                             f"without its buffer (checkpoint.load_buffer=false), or use another run_dir")
        try:
            self.frames, self.updates = int(state["frames"]), int(state["updates"])
            self.stage_no, self.stage_frames = int(state["stage"]), int(state["stage_frames"])
            self.completed = list(state["completed"])
            self.fault_counts.update(state["fault_counts"])
            self.history = list(state["history"])
            self._stage_stats = state.get("stage_stats")
            self.cost = {k: float(v) for k, v in state.get("cost", self.cost).items()}
            self._clock0 = (time.perf_counter(), time.process_time())
            if buffered:
                load_buffer(self.buffer, path / "buffer")
            set_rng_state(state["rng"])
            if "sampler_rng" in state:
                self.sampler_rng.set_state(state["sampler_rng"])
        except Exception as e:  # noqa: BLE001 - a damaged buffer or state raises anything
            raise unusable(e) from None

    def cost_now(self) -> dict[str, float]:
        """Wall-clock and CPU seconds (this process's, every thread) the run has spent so far, over all its
        invocations: what a checkpoint records and a zoo manifest reports."""
        wall0, cpu0 = self._clock0
        return {"wall_s": self.cost["wall_s"] + time.perf_counter() - wall0,
                "cpu_s": self.cost["cpu_s"] + time.process_time() - cpu0}

    # ------------------------------------------------------------ signals
    def _on_signal(self, signum, frame) -> None:
        if self._signal is not None:  # a second signal: stop now, without a checkpoint
            signal.signal(signum, signal.SIG_DFL if signum != signal.SIGINT else signal.default_int_handler)
            signal.raise_signal(signum)
            return
        self._signal = signum  # (no logging here: a handler may run inside a logging call)

    @contextlib.contextmanager
    def _signal_handlers(self):
        """SIGINT/SIGTERM: finish the current step, checkpoint, raise :class:`TrainingInterrupted`."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    # --------------------------------------------------------------- loop
    def update(self) -> dict[str, float]:
        """Sample a relabelled batch and make one update of actor, critics, temperatures and targets."""
        batch = self.buffer.sample()  # relabelled on the CPU, where the buffer lives
        if batch.device != self.device:
            batch = batch.to(self.device, non_blocking=True)
        losses = self.agent.update(batch, self.optimizers, max_grad_norm=self.cfg.optim.max_grad_norm,
                                   critic_only=self.frames < self.cfg.optim.actor_delay_frames,
                                   precision=self.cfg.optim.precision)
        self.updates += 1
        # tensors on the learner's device, read (float) only when a log line is written: no host round trip
        # in an update (on a GPU, eight float() calls a step would each wait for the device)
        return {k: v for k, v in losses.items() if v.numel() >= 1}

    def run(self) -> dict[str, Any]:
        summary: dict[str, Any] = {}
        try:
            with self._signal_handlers():
                for number in self.stages:
                    summary[f"stage{number}"] = self.run_stage(number)
        finally:
            self.logger.flush()  # (a TensorBoard event file is written every 2 minutes otherwise)
        self.plot_learning_curve()
        return summary

    def close(self) -> None:
        """Finish the logger (a wandb run, TensorBoard's event file); the trainer logs nothing after it."""
        self.logger.close()

    def stage_config(self, number: int) -> Stage:
        """Stage ``number`` of the curriculum as this run trains it: its frame budget is
        ``min(advance.frames, collector.total_frames)`` (``total_frames`` null: ``advance.frames``);
        collection comes in whole batches, so a stage ends at that budget rounded up to
        ``collector.frames_per_batch``."""
        stage = self.curriculum.stage(number)
        cap = self.cfg.collector.total_frames
        if cap is None or cap >= stage.advance.frames:
            return stage
        return dataclasses.replace(stage, advance=dataclasses.replace(stage.advance, frames=int(cap)))

    def _segment_frames(self, stage: Stage) -> int:
        """Frames of the next collection segment: up to the next checkpoint or the stage's end."""
        cfg = self.cfg
        left = stage.advance.frames - self.stage_frames
        interval = int(cfg.checkpoint.interval)
        if interval > 0:
            left = min(left, interval - self.stage_frames % interval)
        fpb = cfg.collector.frames_per_batch
        return -(-left // fpb) * fpb

    def run_stage(self, number: int) -> dict[str, Any]:
        """Train stage ``number`` to its end: collection segments until its frame budget is spent, its
        advancement rule is met or ``collector.max_seconds`` pass; a checkpoint ends every segment and the stage."""
        stage = self.stage_config(number)
        progress = self._begin_stage(number, stage)
        if progress is None:
            self.completed.append(number)
            return {"frames": 0}
        try:
            while not progress.stop and self.stage_frames < stage.advance.frames:
                self._collect_segment(number, stage, progress)
                if self._signal is not None:
                    self._interrupted(number, progress)
                if not progress.stop and self.stage_frames < stage.advance.frames:
                    self.save_checkpoint(progress.stats, progress.episodes)  # the end of a segment
        finally:
            progress.bar.close()
        self._log(None, progress.losses, progress.stats, progress.fps(self.frames))
        self.completed.append(number)
        self.save_checkpoint()
        self.plot_learning_curve()
        stats = progress.stats
        return {
            "frames": self.stage_frames,
            "episodes": progress.episodes,
            "return": stats.mean("return", stage.advance.window),
            "success": stats.mean("success", stage.advance.window),
            "updates": self.updates,
        }

    def _begin_stage(self, number: int, stage: Stage) -> "_StageProgress | None":
        """Enter stage ``number``: its reward weights and constraints for the relabelling, its episode window
        (continued when a checkpoint interrupted this stage); None when its frame budget is already spent."""
        from tqdm.auto import tqdm

        resumed = self._stage_stats if number == self.stage_no else None
        self._stage_stats = None
        if number != self.stage_no:
            self.stage_no, self.stage_frames = number, 0
        self.relabel.set_stage(self._weights(stage), self._constraints(stage))
        budget = max(0, stage.advance.frames - self.stage_frames)
        if budget == 0:
            return None
        stats = EpisodeStats(window=max(stage.advance.window, 100), relabel=self.relabel)  # relabel: why episodes end
        episodes = 0
        if resumed is not None:
            for metric, values in resumed["history"].items():
                stats.history[metric].extend(values)
            stats.episodes = episodes = int(resumed["episodes"])
        last_log = self.frames
        t0, frames0 = time.perf_counter(), self.frames
        bar = tqdm(total=budget, desc=f"{self.cfg.task.name} stage {number} ({stage.name})", unit="frame",
                   disable=not self.cfg.logger.progress_bar, dynamic_ncols=True)
        return _StageProgress(stats, episodes, bar, t0, frames0, last_log)

    def _collect_segment(self, number: int, stage: Stage, progress: "_StageProgress") -> None:
        """One segment: a fresh env and collector (:data:`~sms.training.backends.COLLECTORS`) seeded from (seed,
        stage, frames), so that a run resumed from the checkpoint that ends the previous segment continues
        exactly the same; each batch is learned from, reported, and may stop the segment (or the stage)."""
        cfg = self.cfg
        init_random = max(0, cfg.collector.init_random_frames - self.frames)
        segment = COLLECTORS.get(cfg.collector.backend)(
            cfg, stage, segment_seed(cfg.seed, number, self.frames), self.agent, init_random,
            self._segment_frames(stage), self.visual_encoder)
        set_threads(cfg.threads)  # (a trainer in a child process: building its env there set one)
        try:
            for data in segment.batches:
                self._learn(data, stage, progress, segment)
                self._report(data, progress)
                if self._stop_segment(number, stage, progress):
                    break
        finally:
            segment.close()
            set_threads(cfg.threads)  # (a closed ParallelEnv hands this process more threads)

    def _learn(self, data: TensorDictBase, stage: Stage, progress: "_StageProgress", segment) -> None:
        """Count and store one collected batch, then make ``optim.utd_ratio`` updates per frame once
        ``collector.init_random_frames`` are collected (and a batch fits in the buffer)."""
        cfg = self.cfg
        self.agent.set_refinement_amplitude(stage.refinement(self.stage_frames))
        n = data.numel()
        self.frames += n
        self.stage_frames += n
        host = _host_view(data)  # (one transfer of what the episode statistics read, from a batch on a GPU)
        progress.episodes += progress.stats.update(host)
        self._count_faults(host)
        self.buffer.extend(data.reshape(-1))
        if self.frames >= cfg.collector.init_random_frames and len(self.buffer) >= cfg.optim.batch_size:
            for _ in range(max(1, int(round(cfg.optim.utd_ratio * n)))):
                progress.losses = self.update()
            segment.sync()  # (distributed: the workers' copies of the actor and its amplitude)

    def _report(self, data: TensorDictBase, progress: "_StageProgress") -> None:
        """The progress bar after each batch; the logger every ``logger.log_interval`` frames."""
        stats, fps = progress.stats, progress.fps(self.frames)
        progress.bar.update(data.numel())
        ret, succ = stats.mean("return", 20), stats.mean("success", 20)
        progress.bar.set_postfix(fps=f"{fps:.0f}", ret=f"{ret:.2f}" if ret is not None else "-",
                                 success=f"{succ:.2f}" if succ is not None else "-",
                                 faults=sum(self.fault_counts.values()))
        if self.frames - progress.last_log >= self.cfg.logger.log_interval:
            self._log(data, progress.losses, stats, fps)
            progress.last_log = self.frames

    def _stop_segment(self, number: int, stage: Stage, progress: "_StageProgress") -> bool:
        """Whether the segment ends after this batch: a signal arrived (the caller checkpoints and exits), or
        the stage ends (``progress.stop``): its advancement rule is met, or ``collector.max_seconds`` passed."""
        if self._signal is not None:
            return True
        if should_advance(stage, self.stage_frames, progress.stats, progress.episodes):
            progress.stop = True
        elif (self.cfg.collector.max_seconds is not None
              and time.perf_counter() - progress.t0 >= self.cfg.collector.max_seconds):
            log.info("stage %d: wall-clock budget of %.0f s reached", number, self.cfg.collector.max_seconds)
            progress.stop = True
        return progress.stop

    def _interrupted(self, number: int, progress: "_StageProgress") -> None:
        """SIGINT/SIGTERM arrived during the segment: checkpoint (with the stage's episode window) and stop."""
        path = self.save_checkpoint(progress.stats, progress.episodes)
        log.warning("%s: checkpoint %s written (frames=%d, stage=%d); exiting",
                    signal.Signals(self._signal).name, path, self.frames, number)
        raise TrainingInterrupted(self._signal, path)

    def _count_faults(self, data: TensorDictBase) -> None:
        codes = data.get(("next", "info", "fault")).reshape(-1).long()
        tally = torch.bincount(codes.clamp(0, len(FAULTS)), minlength=len(FAULTS) + 1)[1:]
        for reason, count in zip(FAULTS, tally.tolist()):
            if count:
                self.fault_counts[reason] += count

    def _log(self, data, losses: dict[str, float], stats: EpisodeStats, fps: float) -> None:
        row: dict[str, float] = {"frames": float(self.frames), "stage": float(self.stage_no), "fps": fps,
                                 "updates": float(self.updates)}
        row.update({k: float(v.float().mean()) if isinstance(v, torch.Tensor) else float(v) for k, v in losses.items()})
        for metric in ("return", "length", "success", "tracking_error"):
            v = stats.mean(metric, 20)
            if v is not None:
                row[f"episode_{metric}"] = v
        if data is not None:
            for term in self.reward_terms:
                row[f"reward_terms/{term}"] = float(data.get(("next", "reward_terms", term)).mean())
        for reason, share in stats.endings(20).items():  # time_limit, fault, the task's failure reasons
            row[f"episode_end/{reason}"] = share
        for reason, count in self.fault_counts.items():
            row[f"faults/{reason}"] = float(count)
        for k, v in row.items():
            self.logger.log_scalar(k, v, step=self.frames)
        self.history.append(row)

    def plot_learning_curve(self) -> Path | None:
        rows = [r for r in self.history if "episode_return" in r]
        if not rows:
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        frames = [r["frames"] for r in rows]
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
        ax[0].plot(frames, [r["episode_return"] for r in rows])
        ax[0].set(xlabel="frames", ylabel="episode return", title=f"{self.cfg.task.name}")
        ax[1].plot(frames, [r.get("episode_success", float("nan")) for r in rows])
        ax[1].set(xlabel="frames", ylabel="success (last 20 episodes)", ylim=(-0.05, 1.05))
        for a in ax:
            for r0, r1 in zip(rows, rows[1:]):
                if r1["stage"] != r0["stage"]:
                    a.axvline(r1["frames"], color="grey", ls="--", lw=0.8)
        fig.tight_layout()
        out = self.run_dir / "learning_curve.png"
        tmp = out.with_suffix(".tmp.png")
        fig.savefig(tmp, dpi=100)
        plt.close(fig)
        os.replace(tmp, out)
        with open(self.run_dir / "history.json.tmp", "w") as f:
            json.dump(self.history, f)
        os.replace(self.run_dir / "history.json.tmp", self.run_dir / "history.json")
        return out
