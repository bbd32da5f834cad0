"""Curricula: stage schema, schedules, advancement rules and reward relabelling at sampling time."""
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from sms.curricula import (
    CONF_DIR,
    Advance,
    EpisodeStats,
    RewardRelabel,
    Schedule,
    Stage,
    load_curriculum,
    should_advance,
)

CURRICULA = sorted(p.stem for p in (CONF_DIR / "curriculum").glob("*.yaml"))


@pytest.mark.parametrize("task", CURRICULA)
def test_every_curriculum_loads_and_names_real_terms(task):
    from sms.envs.tasks import get_task, task_names

    cur = load_curriculum(task)
    assert len(cur) >= 1
    assert task in task_names()
    # Every weight and constraint a stage names must exist on the task (checked without physics).
    import inspect

    module = inspect.getmodule(get_task(task).build)
    task_cls = next(v for v in vars(module).values() if inspect.isclass(v) and hasattr(v, "reward_terms")
                    and v.__module__ == module.__name__)
    constraints = task_cls.default_constraints(None)
    for st in cur.stages:
        assert set(st.reward_weights) <= set(task_cls.reward_terms), st.name
        assert set(st.constraints) <= set(constraints), st.name


def test_schedule_ramps_from_start_to_max():
    s = Schedule(start=0.0, max=0.5, ramp_start=100, ramp_frames=200)
    assert s(0) == 0.0 and s(99) == 0.0
    assert s(200) == pytest.approx(0.25)
    assert s(300) == pytest.approx(0.5) and s(10_000) == pytest.approx(0.5)
    assert Schedule(start=0.0, max=0.3, ramp_start=10)(10) == pytest.approx(0.3)


def test_advance_by_budget_and_by_metric():
    stage = Stage(name="s", advance=Advance(frames=1000, metric="success", threshold=0.8, window=4))
    stats = EpisodeStats(window=10)
    assert not should_advance(stage, 10, stats, 0)
    assert should_advance(stage, 1000, stats, 0)
    stats.history["success"].extend([1, 1, 1, 0])
    assert not should_advance(stage, 10, stats, 4)  # 0.75 < 0.8
    assert not should_advance(stage, 10, stats, 3)  # fewer episodes than the window
    stats.history["success"].extend([1, 1, 1, 1])
    assert should_advance(stage, 10, stats, 8)
    low = Stage(name="m", advance=Advance(frames=1000, metric="return", threshold=-1.0, window=2, mode="min"))
    stats.history["return"].extend([0.0, -2.0, -3.0])
    assert should_advance(low, 10, stats, 3)


def test_bad_stage_entries_are_rejected_with_choices():
    with pytest.raises(ValueError, match="valid choices"):
        Stage.from_dict({"name": "x", "reward_wieghts": {}})
    with pytest.raises(ValueError, match="valid choices"):
        Advance(metric="speed", threshold=1.0)
    cur = load_curriculum("reach")
    with pytest.raises(ValueError, match="valid choices: 1, 2"):
        cur.stage(7)


def test_missing_curriculum_file_lists_choices(tmp_path):
    with pytest.raises(ValueError, match="reach"):
        load_curriculum("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- just a list\n")
    with pytest.raises(ValueError, match="mapping"):
        load_curriculum("x", bad)


def _transitions(n: int) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict(
        {
            "obs": torch.randn(n, 3, generator=g),
            "next": {
                "reward": torch.zeros(n, 1),
                "reward_terms": {"a": torch.randn(n, 1, generator=g), "b": torch.randn(n, 1, generator=g)},
            },
        },
        batch_size=[n],
    )


def test_relabel_uses_current_weights_at_sampling_time():
    relabel = RewardRelabel({"a": 1.0, "b": 0.0})
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=100, transform=relabel)
    data = _transitions(100)
    rb.extend(data)
    s1 = rb.sample()
    torch.testing.assert_close(s1["next", "reward"], s1["next", "reward_terms", "a"])
    relabel.set_weights({"a": 0.5, "b": 2.0})
    s2 = rb.sample()
    expect = 0.5 * s2["next", "reward_terms", "a"] + 2.0 * s2["next", "reward_terms", "b"]
    torch.testing.assert_close(s2["next", "reward"], expect)
    # the stored terms are untouched: old transitions stay valid under new weights
    assert len(rb) == 100
    torch.testing.assert_close(rb.storage.get(slice(None))["next", "reward_terms", "b"], data["next", "reward_terms", "b"])


def test_episode_stats_reads_finished_episodes():
    td = TensorDict(
        {"next": {"done": torch.tensor([[False], [True], [False], [True]]),
                  "episode_reward": torch.tensor([[1.0], [2.0], [3.0], [4.0]]),
                  "step_count": torch.tensor([[1], [2], [1], [2]]),
                  "info": {"success": torch.tensor([[0.0], [1.0], [0.0], [0.0]])}}},
        batch_size=[4],
    )
    stats = EpisodeStats()
    assert stats.update(td) == 2
    assert stats.mean("return") == pytest.approx(3.0)
    assert stats.mean("success") == pytest.approx(0.5)
    assert stats.mean("length") == pytest.approx(2.0)
