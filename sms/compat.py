"""The library internals that ``sms`` relies on, in one place (a version bump fails here, loudly).

Each function reads or writes one piece of state that dm_control composer, tensordict or
TorchRL keep private because no public API offers it; ``tests/test_compat.py`` pins what
each one does, so that a library upgrade that moves a field breaks one test that names it.

* composer's observation updater (its step counter and each enabled observable's
  buffer, update schedule, interval and delay) and the environment's "reset at the next
  step" flag: :func:`observation_state`, :func:`set_observation_state`,
  :func:`reset_next_step`, :func:`set_reset_next_step` (episode snapshots);
* a composer environment's time limit: :func:`time_limit`;
* ``TensorDict._new_unsafe``: :func:`new_tensordict`, a tensordict built without
  re-validating entries the caller made itself (the env's step: ~25 us on ``walk``; the replay
  storage's unpacking of a sampled batch, :mod:`sms.training.storage`);
* the write cursor of a replay buffer's writer (through its public ``state_dict``,
  whose key is private): :func:`writer_cursor`, :func:`set_writer_cursor` (only to read
  checkpoints written before :mod:`sms.training.checkpoint` saved the writer with its own ``dumps``).
"""
from __future__ import annotations

import copy
from typing import Any, Mapping

import torch
from tensordict import TensorDict


# ------------------------------------------------------------------ composer
def observation_state(env) -> tuple:
    """A deep copy of composer ``env``'s observation updater state: (step counter, per-observable buffers)."""
    updater = env._observation_updater
    return copy.deepcopy((updater._step_counter,
                          [(o.buffer, o.update_schedule, o.update_interval, o.delay) for o in updater._enabled_list]))


def set_observation_state(env, state: tuple) -> None:
    """Restore :func:`observation_state` (copied again, so the state can be restored twice)."""
    updater = env._observation_updater
    counter, buffers = copy.deepcopy(state)
    updater._step_counter = counter
    for o, (buffer, schedule, interval, delay) in zip(updater._enabled_list, buffers, strict=True):
        o.buffer, o.update_schedule, o.update_interval, o.delay = buffer, schedule, interval, delay


def reset_next_step(env) -> bool:
    """Whether composer ``env``'s next ``step`` starts a new episode (the previous one ended)."""
    return bool(env._reset_next_step)


def set_reset_next_step(env, value: bool) -> None:
    env._reset_next_step = bool(value)


def time_limit(env) -> float:
    """The episode time limit (s) composer ``env`` was built with."""
    return float(env._time_limit)


# ---------------------------------------------------------------- tensordict
def new_tensordict(groups: Mapping[str, Any], device, batch_size=()) -> TensorDict:
    """A tensordict of ``batch_size`` (default ``()``) from nested dicts of tensors that the caller made itself
    (every tensor already of that batch size and on ``device``).

    ``TensorDict._new_unsafe`` skips the per-entry checks of the constructor (batch size,
    device, nested conversion); the public constructor where a tensordict version lacks it
    or the entries must move to another device.
    """
    new = getattr(TensorDict, "_new_unsafe", None)
    dev = torch.device(device) if device is not None else None
    if new is None or (dev is not None and dev.type != "cpu"):
        return TensorDict(groups, batch_size=batch_size, device=device)
    batch = torch.Size(batch_size)

    def build(tree: Mapping[str, Any]) -> TensorDict:
        return new({k: build(v) if isinstance(v, dict) else v for k, v in tree.items()}, batch_size=batch, device=dev)

    return build(groups)


# -------------------------------------------------------------------- torchrl
def writer_cursor(buffer) -> int:
    """Where ``buffer``'s round-robin writer writes next."""
    return int(buffer.writer.state_dict()["_cursor"])


def set_writer_cursor(buffer, cursor: int) -> None:
    state = dict(buffer.writer.state_dict())
    state["_cursor"] = int(cursor)
    buffer.writer.load_state_dict(state)
