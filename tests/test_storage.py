"""The packed replay storage and the collector policy's direct draw: the same data and actions as TorchRL's
paths, fewer tensors to index."""
import pytest
import torch
from tensordict import NonTensorData, TensorDict
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sms.modules import EXCITATION_KEY, GROUP_ACTION_KEY, UNIT_ACTION_KEY, make_agent
from sms.training.backends import WarmupPolicy
from sms.training.storage import PackedMemmapStorage, PackedTensorStorage


def _transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": {"joint_pos": torch.randn(n, 5, generator=g), "touch": torch.randn(n, 2, 3, generator=g)},
        "action": {"excitation": torch.rand(n, 4, generator=g)},
        "step_count": torch.randint(0, 100, (n, 1), generator=g),
        "traj": torch.randint(0, 9, (n,), generator=g),
        "next": {"reward": torch.randn(n, 1, generator=g), "done": torch.rand(n, 1, generator=g) > 0.5,
                 "observation": {"joint_pos": torch.randn(n, 5, generator=g)}},
    }, batch_size=[n])


def _buffer(storage, seed=3):
    return TensorDictReplayBuffer(storage=storage, batch_size=16, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("packed,plain", [(PackedTensorStorage, LazyTensorStorage),
                                          (PackedMemmapStorage, LazyMemmapStorage)])
def test_packed_storage_samples_what_torchrl_storage_samples(packed, plain, tmp_path):
    kwargs = {"scratch_dir": str(tmp_path / "m")} if packed is PackedMemmapStorage else {}
    a = _buffer(packed(100, **kwargs))
    b = _buffer(plain(100, **({"scratch_dir": str(tmp_path / "p")} if kwargs else {})))
    for i in range(3):  # past capacity: the cursor wraps the same way
        data = _transitions(40, seed=i)
        a.extend(data.clone())
        b.extend(data.clone())
    assert len(a) == len(b) == 100
    # one block per dtype (float32, int64, bool) instead of one tensor per entry
    assert sorted(a.storage._storage.keys()) == ["packed.bool", "packed.float32", "packed.int64"]
    for _ in range(3):
        sa, sb = a.sample(), b.sample()
        assert sorted(map(str, sa.keys(True, True))) == sorted(map(str, sb.keys(True, True)))
        for key in sb.keys(True, True):
            assert sa.get(key).dtype == sb.get(key).dtype
            assert torch.equal(sa.get(key), sb.get(key)), key
    assert torch.equal(a.storage.get(slice(0, 100))["observation", "touch"],
                       b.storage.get(slice(0, 100))["observation", "touch"])
    one = _transitions(1, seed=9)[0]
    a.add(one)  # a single transition (no batch dimension)
    assert torch.equal(a.storage.get(len(a) - 1 if len(a) < 100 else 20)["traj"], one["traj"])


def test_packed_storage_refuses_a_new_entry_and_non_tensors():
    rb = _buffer(PackedTensorStorage(50))
    rb.extend(_transitions(10))
    extra = _transitions(5)
    extra["extra"] = torch.zeros(5, 2)
    with pytest.raises(KeyError, match="extra"):
        rb.extend(extra)
    rb = _buffer(PackedTensorStorage(50))
    data = _transitions(4)
    data["name"] = NonTensorData("x", batch_size=[4])
    with pytest.raises(TypeError, match="name"):
        rb.extend(data)


def _agent(n=6):
    from tests.test_modules import group_index, model, obs_spec

    return make_agent(obs_spec(n)["observation"], n, group_index(n, 3), model()), obs_spec(n)


def test_collector_policy_draws_what_the_actor_draws():
    agent, spec = _agent()
    agent.set_refinement_amplitude(0.3)
    policy = WarmupPolicy(agent, 0)
    assert policy._direct() is not None
    td = spec.rand((5,))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(0)
        direct = policy(td.clone())
        torch.manual_seed(0)
        modules = agent.actor(td.clone())
    for key in (GROUP_ACTION_KEY, UNIT_ACTION_KEY, EXCITATION_KEY):
        torch.testing.assert_close(direct[key], modules[key], rtol=0, atol=0)
    # a deterministic read goes through the modules (TorchRL's deterministic sample of the heads)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = policy(td.clone()), agent.actor(td.clone())
    torch.testing.assert_close(a[EXCITATION_KEY], b[EXCITATION_KEY], rtol=0, atol=0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny reach training (60 frames, the actor learning from the first update), shared by the tests below."""
    from tests.test_reliability import TRAIN_TINY, _trainer

    tr = _trainer(tmp_path_factory.mktemp("trained") / "run",
                  [*TRAIN_TINY, "collector.total_frames=60", "optim.actor_delay_frames=0"])
    tr.run()
    yield tr
    tr.close()


def test_an_update_reads_nothing_back_from_the_device(trained, monkeypatch):
    """An update (sample, losses, backward, optimiser steps, targets) calls no ``item``/``float``/``bool``/
    ``tolist``/``cpu`` on a tensor: each would wait for a GPU.  Counted on the CPU with the methods patched."""
    tr = trained
    tr.agent.set_refinement_amplitude(0.1)  # (both heads in the losses)
    calls = []
    for name in ("item", "tolist", "cpu", "__bool__", "__float__", "__int__", "numpy"):
        original = getattr(torch.Tensor, name)

        def counted(self, *a, _name=name, _original=original, **kw):
            calls.append(_name)
            return _original(self, *a, **kw)

        monkeypatch.setattr(torch.Tensor, name, counted)
    losses = tr.update()
    monkeypatch.undo()
    assert calls == []
    assert {"loss_actor", "loss_qvalue", "loss_alpha"} <= set(losses)
    assert all(isinstance(v, torch.Tensor) for v in losses.values())


def test_episode_statistics_read_a_host_copy_of_the_scalars(trained):
    """``_host_view`` (what the trainer hands the episode statistics and the fault tally from a batch that is not
    on the CPU): the ``next`` entries without observations, giving the statistics the batch itself gives."""
    from sms.curricula import EpisodeStats
    from sms.training.loop import _host_view
    tr = trained
    batch = tr.buffer[: len(tr.buffer)]
    batch["next", "done"][::7] = True  # (episodes ending in the batch)
    assert _host_view(batch) is batch  # a CPU batch as it is
    elsewhere = batch.clone().clear_device_()  # (no device: as a batch on a GPU would be, it is copied)
    host = _host_view(elsewhere)
    assert host is not elsewhere and host.device == torch.device("cpu")
    assert ("next", "observation") not in host.keys(True) and ("next", "done") in host.keys(True)
    a, b = EpisodeStats(relabel=tr.relabel), EpisodeStats(relabel=tr.relabel)
    assert a.update(batch) == b.update(host) > 0
    assert a.history == b.history and list(a.ending) == list(b.ending)


def test_the_buffer_size_is_checked_against_the_free_memory_before_any_work(trained, tmp_path, monkeypatch):
    """The trainer's estimate of a transition's bytes is what the packed storage then stores; an in-memory capacity
    over 80 % of the free memory is refused in one line naming the sizes that fit and the memmap (exit 2 from
    ``sms.train``, nothing left behind); a memmap is not refused."""
    import sms.training.storage as storage
    from sms.train import main
    from tests.test_reliability import TRAIN_TINY, _trainer

    tr = trained
    blocks = tr.buffer.storage._storage
    stored = sum(blocks.get(k)[0].numel() * blocks.get(k).element_size() for k in blocks.keys())
    assert 0.97 * stored <= tr.transition_bytes <= stored  # (the collector's few entries are not estimated)
    monkeypatch.setattr(storage, "free_bytes", lambda device: 10 * tr.transition_bytes * 100)  # room for 800
    monkeypatch.setattr("sms.training.loop.free_bytes", storage.free_bytes)
    with pytest.raises(ValueError, match=r"replay_buffer.size <= 800, or replay_buffer.device=null"):
        _trainer(tmp_path / "big", [*TRAIN_TINY, "replay_buffer.device=cpu", "replay_buffer.size=2000"])
    assert _trainer(tmp_path / "fits", [*TRAIN_TINY, "replay_buffer.device=cpu", "replay_buffer.size=800"])
    import os
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "sms.train", "+task=reach", *TRAIN_TINY, "replay_buffer.device=cpu",
                        "replay_buffer.size=1000000000", f"run_dir={tmp_path / 'cli'}"], capture_output=True, text=True,
                       env={**os.environ, "MUJOCO_GL": "egl"}, timeout=600)
    err = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(err) == 1 and "do not fit" in err[0], r.stderr
    assert not (tmp_path / "cli").exists()
