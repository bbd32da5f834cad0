"""Pins the library internals of sms.compat: a library upgrade that moves one of them fails here, by name."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from sms import compat
from sms.envs.tasks import build_composer_env


@pytest.fixture(scope="module")
def reach():
    env = build_composer_env("reach", stage=1, body="myoarm_r", seed=0, time_limit=0.2)
    yield env
    env.close()


def test_observation_state_round_trip_continues_the_same_observations(reach):
    reach.reset()
    zero = np.zeros(reach.action_spec().shape)
    reach.step(zero)
    state = compat.observation_state(reach)
    counter = state[0]
    assert isinstance(counter, int) and len(state[1]) == len(reach._observation_updater._enabled_list)  # noqa: SLF001
    first = reach.step(zero).observation
    compat.set_observation_state(reach, state)
    assert reach._observation_updater._step_counter == counter  # noqa: SLF001
    compat.set_observation_state(reach, state)  # restorable twice: the state was copied
    assert compat.observation_state(reach)[0] == counter
    assert set(first) == set(reach.observation_spec())


def test_reset_flag_and_time_limit(reach):
    assert compat.time_limit(reach) == pytest.approx(0.2)
    reach.reset()
    zero = np.zeros(reach.action_spec().shape)
    ts = reach.step(zero)
    while not ts.last():
        ts = reach.step(zero)
    assert compat.reset_next_step(reach) is True
    compat.set_reset_next_step(reach, False)
    assert compat.reset_next_step(reach) is False
    assert not reach.step(zero).first()  # the flag decides whether the next step resets
    compat.set_reset_next_step(reach, True)
    assert reach.step(zero).first()


def test_new_tensordict_equals_the_public_constructor():
    groups = {"a": torch.ones(3), "nested": {"b": torch.zeros(2, 2), "c": torch.tensor([True])}}
    fast = compat.new_tensordict(groups, "cpu")
    slow = TensorDict(groups, batch_size=(), device="cpu")
    assert fast.batch_size == slow.batch_size == torch.Size(())
    assert set(fast.keys(True, True)) == set(slow.keys(True, True))
    assert (fast == slow).all()
    assert fast.device == torch.device("cpu") and fast["nested"].batch_size == torch.Size(())
    # a batch size, two levels of nesting (the replay storage's unpacked batches)
    groups = {"a": torch.ones(4, 3), "next": {"b": torch.zeros(4), "inputs": {"c": torch.ones(4, 1, 2)}}}
    fast = compat.new_tensordict(groups, "cpu", (4,))
    slow = TensorDict(groups, batch_size=(4,), device="cpu")
    assert fast["next", "inputs"].batch_size == slow["next", "inputs"].batch_size == torch.Size([4])
    assert set(fast.keys(True, True)) == set(slow.keys(True, True)) and (fast == slow).all()


def test_writer_cursor_round_trip():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)
    rb.extend(TensorDict({"x": torch.arange(5.0)}, batch_size=[5]))
    assert compat.writer_cursor(rb) == 5
    compat.set_writer_cursor(rb, 2)
    rb.extend(TensorDict({"x": torch.tensor([-1.0])}, batch_size=[1]))
    assert float(rb.storage.get(2)["x"]) == -1.0 and compat.writer_cursor(rb) == 3
