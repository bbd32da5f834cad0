"""Reliability: simulation faults, crash-safe checkpoints and resume, bad input, determinism.

Figures (see the final report of issue 9): every test here is one row of "faults injected and
survived", "resume checks passed" or "bad-input cases tried".
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from sms.envs.tasks import task_names
from sms.envs.tasks.base import SMSTask
from sms.envs.torchrl import ACTION_KEY, FAULTS, make_env
from sms.training import (Trainer, TrainingInterrupted, checkpoint_dirs, latest_checkpoint, load_buffer,
                         make_replay_buffer, validate_checkpoint)

# One intra-op thread: tiny networks on a busy machine spend their time in thread hand-offs otherwise.
ENV = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")


@pytest.fixture(autouse=True)
def _one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

SMALL_NETS = [
    "model.actor.trunk_size=32",
    "model.critic.hidden_sizes=[32,32]",
    "model.encoder.hidden_sizes=[16]",
    "model.encoder.out_features=8",
]


def _typed(overrides):
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        cfg = compose("config", overrides=overrides)
    return to_typed(cfg)


def _trainer(run_dir: Path, overrides, stage=None):
    from sms.curricula import Curriculum

    typed = _typed(["+task=reach", f"run_dir={run_dir}", *overrides])
    cur = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    return Trainer(typed, cur, run_dir, stage=stage)


def _finite(td) -> bool:
    return all(torch.isfinite(v).all() for _, v in td.items(True, True) if v.dtype.is_floating_point)


# =================================================================== faults
def _limit_state(physics, speed: float) -> None:
    """Every limited joint at one end of its range (alternating), moving outwards at ``speed``."""
    m, d = physics.model, physics.data
    for j in range(m.njnt):
        if m.jnt_limited[j]:
            up = j % 2 == 1
            d.qpos[m.jnt_qposadr[j]] = m.jnt_range[j, 1 if up else 0]
            d.qvel[m.jnt_dofadr[j]] = speed if up else -speed


def _set(attr, value):
    def inject(physics):
        getattr(physics.data, attr)[:] = value
    return inject


# (name, excitation or None for random, state injection or None, the fault it certainly is: a reason,
# "any" (some reason), None (maybe none) or "none" (certainly none: a finite excitation outside [0, 1] is clipped))
INJECTIONS = [
    ("excitation_nan", float("nan"), None, "non_finite_action"),
    ("excitation_+inf", float("inf"), None, "non_finite_action"),
    ("excitation_-inf", -float("inf"), None, "non_finite_action"),
    ("excitation_above_range", 7.0, None, "none"),
    ("excitation_below_range", -3.0, None, "none"),
    ("excitation_mixed", "mixed", None, "non_finite_action"),
    ("excitation_one_nan", "one_nan", None, "non_finite_action"),
    ("joint_limits_50rad_s", None, lambda p: _limit_state(p, 50.0), None),
    ("joint_limits_1e4rad_s", None, lambda p: _limit_state(p, 1e4), None),
    ("qvel_1e12", None, _set("qvel", 1e12), "any"),
    ("qpos_nan", None, _set("qpos", np.nan), "any"),
    ("activation_inf", None, _set("act", np.inf), "any"),
]


def _check_observation_hygiene(task, env, steps: int = 6) -> None:
    """Observations share no memory (an earlier one is never overwritten by a later step) and no sense is
    constant while the body moves under random excitations (touch excepted: zero until a contact)."""
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    outs, copies = [], []
    for _ in range(steps):
        td.set(ACTION_KEY, torch.rand(env.n_units, generator=gen))
        nxt = env.step(td)["next"]
        outs.append(nxt)
        copies.append(nxt.clone())
        td = env.reset() if nxt["done"].item() else nxt
    senses = [k for k in outs[0]["observation"].keys() if outs[0]["observation", k].dtype.is_floating_point]
    for k in senses:
        for out, copy in zip(outs, copies):
            assert torch.equal(out["observation", k], copy["observation", k]), f"{task}: {k} overwritten"
        assert len({o["observation", k].data_ptr() for o in outs}) == len(outs), f"{task}: {k} shares memory"
        if k == "touch":
            continue
        stacked = torch.stack([o["observation", k] for o in outs])
        assert (stacked.amax(0) - stacked.amin(0)).abs().max() > 0, f"{task}: sense {k} is constant"
    if "joint_pos" in senses:  # the body did move
        assert (outs[-1]["observation", "joint_pos"] - outs[0]["observation", "joint_pos"]).abs().max() > 1e-4


@pytest.mark.parametrize("task", task_names())
def test_fault_injection_every_task_zero_crashes_every_fault_counted_nothing_non_finite(task):
    """NaN/inf/out-of-range excitations and violent states: no exception, each fault step counted once,
    no non-finite value in what a replay buffer stores or what the networks are given.  (First, on the
    same env: observation hygiene.)"""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from sms.curricula import load_curriculum

    # the last stage: its references move (walk's first stage holds the reference pose still)
    env = make_env(task, stage=len(load_curriculum(task)), seed=0)
    n = env.n_units
    stored = []
    faults_seen = 0
    try:
        _check_observation_hygiene(task, env)
        td = env.reset()
        before = sum(env.fault_counts.values())
        before_action = env.fault_counts["non_finite_action"]
        certain = 0
        for name, exc, inject, expected in INJECTIONS:
            if exc is None:
                action = torch.rand(n)
            elif exc == "mixed":
                action = torch.tensor([np.nan, np.inf, -np.inf, 2.0, -1.0, 0.5] * (n // 6 + 1))[:n]
            elif exc == "one_nan":
                action = torch.rand(n)
                action[n // 2] = np.nan
            else:
                action = torch.full((n,), exc)
            if inject is not None:
                inject(env.physics)
            td.set(ACTION_KEY, action)
            out = env.step(td)  # must not raise
            nxt = out["next"]
            code = int(nxt["info", "fault"].item())
            faults_seen += code > 0
            if expected == "none":
                assert code == 0, f"{task}: {name} (clipped) was a fault: {FAULTS[code - 1]}"
            elif expected is not None:
                assert code > 0, f"{task}: {name} was not detected"
                assert expected == "any" or FAULTS[code - 1] == expected, (task, name, FAULTS[code - 1])
                assert nxt["truncated"].item() and nxt["done"].item() and not nxt["terminated"].item(), (task, name)
                assert nxt["reward"].item() == 0.0
                assert all((v == 0).all() for v in nxt["reward_terms"].values()), (task, name)
                certain += 1
            assert _finite(nxt), f"{task}: non-finite value after {name}"
            # what the trainer stores: the step with the policy's (clipped) excitation
            transition = out.select(*(k for k in ("observation", "state", "next") if k in out.keys())).clone()
            stored.append(transition.set(ACTION_KEY, action.nan_to_num(0.0, 1.0, 0.0).clamp(0, 1)))
            td = env.reset() if nxt["done"].item() else nxt
            assert np.isfinite(env.physics.data.qpos).all() and np.isfinite(env.physics.data.qvel).all()
        assert sum(env.fault_counts.values()) - before == faults_seen >= certain == 8
        assert env.fault_counts["non_finite_action"] - before_action == 5
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=len(stored))
        buffer.extend(torch.stack(stored))
        assert _finite(buffer.storage.get(slice(0, len(buffer))))
        # ... and what reaches the networks: the actor and both critics on every stored observation
        from sms.config import ModelConfig, with_overrides
        from sms.modules import make_agent

        agent = make_agent(env.observation_spec["observation"], n, torch.zeros(n, dtype=torch.long),
                           with_overrides(ModelConfig(), {"actor.trunk_size": 16, "actor.trunk_layers": 1,
                                                          "critic.hidden_sizes": [16], "encoder.hidden_sizes": [8],
                                                          "encoder.out_features": 8}),
                           state_spec=env.observation_spec["state"] if "state" in env.observation_spec.keys()
                           else None)
        batch = buffer.sample()
        with torch.no_grad():
            acted = agent.actor(batch.clone())
        assert torch.isfinite(acted[ACTION_KEY]).all()
    finally:
        env.close()


TRAIN_TINY = [
    "collector.init_random_frames=40",
    "collector.frames_per_batch=20",
    "optim.batch_size=16",
    "optim.utd_ratio=0.25",
    "replay_buffer.size=2000",
    "logger.log_interval=20",
    "logger.progress_bar=false",
    *SMALL_NETS,
]


def test_training_with_injected_faults_never_crashes_counts_each_and_stores_no_nan(tmp_path, monkeypatch):
    """Every 7th control step the state diverges (qvel 1e12) and every 5th the excitation is NaN:
    the run finishes, the trainer counts each fault (a NaN excitation first: it is the cause), the buffer
    and the losses stay finite."""
    injected = {"steps": 0, "faults": 0, "nan": 0}
    original = SMSTask.before_step

    def before_step(self, physics, action, random_state):
        injected["steps"] += 1
        if injected["steps"] % 5 == 0:
            action = np.full_like(action, np.nan)
            injected["nan"] += 1
        original(self, physics, action, random_state)
        if injected["steps"] % 7 == 0:
            physics.data.qvel[:] = 1e12
        injected["faults"] += injected["steps"] % 5 == 0 or injected["steps"] % 7 == 0

    tr = _trainer(tmp_path / "run", TRAIN_TINY + ["checkpoint.interval=1000",
                                                  "curriculum.stages.0.advance.frames=140"], stage=1)
    monkeypatch.setattr(SMSTask, "before_step", before_step)
    tr.run()
    assert tr.frames == 140 and tr.updates > 0
    assert injected["faults"] == 140 // 5 + 140 // 7 - 140 // 35 == 44
    assert sum(tr.fault_counts.values()) == injected["faults"]
    assert tr.fault_counts["non_finite_action"] == injected["nan"] == 28
    assert tr.fault_counts["bad_qvel"] + tr.fault_counts["physics_error"] == 140 // 7 - 140 // 35
    assert _finite(tr.buffer.storage.get(slice(0, len(tr.buffer))))
    losses = [r[k] for r in tr.history for k in r if k.startswith("loss_")]
    assert losses and all(np.isfinite(losses))
    logged = {k for r in tr.history for k in r}
    assert {f"faults/{f}" for f in FAULTS} <= logged
    assert tr.history[-1]["faults/non_finite_action"] == 28.0
    # why the episodes ended: each one by a fault (one every few steps), none by reach's time limit
    ends = {k: v for k, v in tr.history[-1].items() if k.startswith("episode_end/")}
    assert set(ends) == {"episode_end/time_limit", "episode_end/fault", "episode_end/failure"}
    assert ends["episode_end/fault"] == 1.0 and ends["episode_end/time_limit"] == 0.0


# ============================================================= checkpoints
CKPT_TINY = TRAIN_TINY + ["checkpoint.interval=40", "checkpoint.keep=5", "curriculum.stages.0.advance.frames=120"]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("ckpt") / "run"
    tr = _trainer(run, CKPT_TINY, stage=1)
    tr.run()
    return run


def _copy(run: Path, dst: Path) -> Path:
    shutil.copytree(run, dst)
    return dst


def test_checkpoints_have_a_manifest_and_keep_the_last_n(trained_run, tmp_path):
    names = [p.name for p in checkpoint_dirs(trained_run)]
    assert names == ["ckpt-40", "ckpt-80", "ckpt-120"]
    for p in checkpoint_dirs(trained_run):
        assert validate_checkpoint(p) is None
        manifest = json.loads((p / "manifest.json").read_text())["files"]
        assert "state.pt" in manifest and any(k.startswith("buffer/") for k in manifest)
    state = torch.load(trained_run / "checkpoints" / "ckpt-80" / "state.pt", weights_only=False)
    for key in ("loss", "optimizers", "rng", "sampler_rng", "stage", "stage_frames", "frames",
                "stage_stats", "fault_counts"):
        assert key in state, key
    assert "env_seed" not in state  # (segment envs are seeded from (seed, stage, frames): nothing to store)
    assert {"torch", "numpy", "python"} <= set(state["rng"])
    loss_keys = set(state["loss"])
    assert any("target" in k for k in loss_keys) and any("alpha" in k for k in loss_keys)
    # keep=2: a further run prunes down to the two newest
    run = _copy(trained_run, tmp_path / "run")
    tr = _trainer(run, [*CKPT_TINY[:-1], "checkpoint.keep=2", "curriculum.stages.0.advance.frames=160"], stage=1)
    assert tr.frames == 120
    tr.run()
    assert [p.name for p in checkpoint_dirs(run)] == ["ckpt-120", "ckpt-160"]


def test_load_buffer_false_continues_the_networks_with_an_empty_buffer(trained_run, tmp_path):
    """``checkpoint.load_buffer=false``: the run continues from the checkpoint's networks and counters, its
    replay buffer left on disk unread (the buffer starts empty); the default reads it back."""
    run = _copy(trained_run, tmp_path / "run")
    full = _trainer(run, CKPT_TINY, stage=1)
    assert full.frames == 120 and len(full.buffer) == 120
    empty = _trainer(run, [*CKPT_TINY, "checkpoint.load_buffer=false"], stage=1)
    assert empty.frames == 120 and len(empty.buffer) == 0
    a, b = full.agent.loss.state_dict(), empty.agent.loss.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same networks


@pytest.mark.parametrize("damage", ["flip_state_byte", "truncate_buffer_file", "no_manifest", "extra_file"])
def test_corrupted_or_partial_checkpoint_falls_back_to_the_previous_with_a_warning(trained_run, tmp_path, damage,
                                                                                  caplog):
    run = _copy(trained_run, tmp_path / "run")
    newest = run / "checkpoints" / "ckpt-120"
    if damage == "flip_state_byte":
        data = bytearray((newest / "state.pt").read_bytes())
        data[len(data) // 2] ^= 0xFF
        (newest / "state.pt").write_bytes(bytes(data))
    elif damage == "truncate_buffer_file":
        victim = max((f for f in (newest / "buffer").rglob("*.memmap")), key=lambda f: f.stat().st_size)
        with open(victim, "r+b") as f:
            f.truncate(victim.stat().st_size // 2)
    elif damage == "no_manifest":
        (newest / "manifest.json").unlink()
    else:
        (newest / "stray.bin").write_bytes(b"x")
    # a half-written checkpoint of a killed process is ignored too
    (run / "checkpoints" / ".tmp-999-160").mkdir()
    (run / "checkpoints" / ".tmp-999-160" / "state.pt").write_bytes(b"partial")
    assert validate_checkpoint(newest) is not None
    with caplog.at_level("WARNING", logger="sms.train"):
        assert latest_checkpoint(run) == run / "checkpoints" / "ckpt-80"
        tr = _trainer(run, CKPT_TINY, stage=1)
    assert any("ckpt-120" in r.message and "unusable" in r.message for r in caplog.records)
    assert tr.frames == 80 and len(tr.buffer) == 80
    assert (run / "checkpoints" / "corrupt-ckpt-120").is_dir()  # set aside, not chosen again
    tr.run()
    assert tr.frames == 120
    assert validate_checkpoint(run / "checkpoints" / "ckpt-120") is None
    assert not list((run / "checkpoints").glob(".tmp-*"))


def test_only_unusable_checkpoints_is_an_error_that_moves_nothing(trained_run, tmp_path):
    run = _copy(trained_run, tmp_path / "run")
    for ck in checkpoint_dirs(run):
        (ck / "manifest.json").unlink()
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    with pytest.raises(ValueError, match="no usable checkpoint .* 3 partial or corrupted"):
        _trainer(run, CKPT_TINY)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == names


def test_sigterm_finishes_the_step_writes_a_checkpoint_and_stops(tmp_path, monkeypatch):
    tr = _trainer(tmp_path / "run", TRAIN_TINY + ["checkpoint.interval=1000",
                                                  "curriculum.stages.0.advance.frames=400"], stage=1)
    real_update = tr.update
    calls = {"n": 0}

    def update():
        calls["n"] += 1
        if calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # arrives in the middle of a round of updates
        return real_update()

    monkeypatch.setattr(tr, "update", update)
    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(TrainingInterrupted) as info:
        tr.run()
    assert info.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is previous  # handlers restored
    ck = info.value.checkpoint
    assert ck == latest_checkpoint(tmp_path / "run") and validate_checkpoint(ck) is None
    # updates start with the batch that reaches init_random_frames (40): the signal came in that batch
    assert tr.frames == 40 and ck.name == "ckpt-40"
    # the round of updates of the batch in which the signal came was finished (utd 0.25 x 20 frames = 5)
    assert tr.updates == calls["n"] and tr.updates % 5 == 0
    state = torch.load(ck / "state.pt", weights_only=False)
    assert state["frames"] == tr.frames and state["stage"] == 1 and 1 not in state["completed"]
    resumed = _trainer(tmp_path / "run", TRAIN_TINY + ["curriculum.stages.0.advance.frames=400"])
    assert resumed.frames == tr.frames and resumed.stage_no == 1 and resumed.stages == [1, 2]


# ================================================================== resume
KILL = [
    "+task=reach",
    "seed=3",
    *TRAIN_TINY,
    "checkpoint.interval=60",
    "checkpoint.keep=100",
    "task.time_limit=0.4",  # 20-step episodes: each segment of 60 frames ends three
    "curriculum.stages.0.advance.frames=120",
    "curriculum.stages.1.advance.frames=60",
]


def _train(run_dir: Path, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sms.train", *KILL, f"run_dir={run_dir}"], cwd=cwd, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _state(ck: Path):
    return torch.load(ck / "state.pt", weights_only=False)


def _rows(ck: Path):
    return TensorDict.load_memmap(ck / "buffer" / "rows")


def _assert_same(a, b):
    assert type(a) is type(b)
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    else:
        assert a == b


def _next_batch(ck: Path, tmp: Path):
    """The batch the trainer's sampler draws next from checkpoint ``ck`` (its buffer, its generator state)."""
    from sms.curricula import RewardRelabel

    cfg = _typed([*KILL, f"run_dir={tmp}"])
    g = torch.Generator()
    buffer = make_replay_buffer(cfg, tmp, RewardRelabel({"distance": 10.0, "effort": 0.1, "bonus": 1.0}),
                                generator=g)
    load_buffer(buffer, ck / "buffer")
    g.set_state(_state(ck)["sampler_rng"])
    return buffer.sample()


def test_buffer_round_trip_restores_the_writer_of_a_wrapped_buffer_and_reads_old_checkpoints(tmp_path):
    """The rows go to ``rows/`` (only the filled ones), the writer's state through TorchRL's ``Writer.dumps``;
    a buffer that wrapped round continues writing where it did.  A checkpoint of before (the cursor in
    ``meta.json``, no ``writer/``) still loads."""
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

    from sms.training import save_buffer

    def buffer(name):
        return TensorDictReplayBuffer(storage=LazyMemmapStorage(8, scratch_dir=str(tmp_path / name)), batch_size=2)

    rb = buffer("a")
    rb.extend(TensorDict({"x": torch.arange(11.0)}, batch_size=[11]))  # wrapped: next write at row 3
    save_buffer(rb, tmp_path / "ck")
    assert json.loads((tmp_path / "ck" / "writer" / "metadata.json").read_text())["cursor"] == 3
    assert not any((tmp_path / "ck").glob("*.pkl"))
    for legacy in (False, True):
        if legacy:  # the layout of checkpoints written before: the cursor in meta.json
            shutil.rmtree(tmp_path / "ck" / "writer")
            (tmp_path / "ck" / "meta.json").write_text(json.dumps({"len": 8, "cursor": 3}))
        back = buffer(f"b{legacy}")
        load_buffer(back, tmp_path / "ck")
        assert len(back) == 8 and torch.equal(back.storage.get(slice(0, 8))["x"], rb.storage.get(slice(0, 8))["x"])
        back.extend(TensorDict({"x": torch.tensor([-1.0])}, batch_size=[1]))
        assert float(back.storage.get(3)["x"]) == -1.0 and float(back.storage.get(2)["x"]) == 10.0


def test_a_buffer_without_the_kernels_reward_inputs_is_named_before_loading(tmp_path):
    """A replay buffer saved by an sms whose task measured fewer reward inputs (walk before ``keypoint_frame``)
    cannot be relabelled: ``missing_reward_inputs`` names what it lacks, and continuing such a run is one
    ValueError naming them, not a failure deep in the first relabelled batch."""
    from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

    from sms.envs.rewards.walk import WalkKernel
    from sms.training import save_buffer
    from sms.training.checkpoint import missing_reward_inputs

    kernel = WalkKernel()
    old = [k for k in kernel.inputs() if not k.endswith("_local")]
    for name, keys in (("full", list(kernel.inputs())), ("old", old)):
        rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(4, scratch_dir=str(tmp_path / f"s{name}")))
        inputs = {k: torch.zeros(3, n) for k, n in kernel.inputs().items() if k in keys}
        rb.extend(TensorDict({"next": {"reward_inputs": inputs}}, batch_size=[3]))
        save_buffer(rb, tmp_path / name)
    assert missing_reward_inputs(tmp_path / "full", kernel) == []
    assert missing_reward_inputs(tmp_path / "old", kernel) == ["keypoint_msd_local", "keypoint_mean_local"]
    assert missing_reward_inputs(tmp_path / "old", None) == []


def test_sigkill_mid_run_then_the_same_command_continues_exactly(tmp_path):
    """SIGKILL after a checkpoint; the same command resumes from it (frames, stage, exactly its transitions)
    and from there on matches an uninterrupted run bit for bit: the next sampled batch, every update
    (final actor, critics, targets, alphas, optimisers) and every stored transition."""
    full_dir, cut_dir = tmp_path / "full", tmp_path / "cut"
    full = _train(full_dir, tmp_path)
    cut = _train(cut_dir, tmp_path)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and latest_checkpoint(cut_dir) is None:
        assert cut.poll() is None, cut.communicate()[0][-3000:]
        time.sleep(0.05)
    cut.send_signal(signal.SIGKILL)
    cut.communicate()
    assert cut.returncode == -signal.SIGKILL
    ck = latest_checkpoint(cut_dir)
    state = _state(ck)
    frames, stage = state["frames"], state["stage"]
    assert 0 < frames < 180
    if state["stage_stats"] is not None:  # (a checkpoint inside a stage: its episode window is in it)
        assert state["stage_stats"]["episodes"] == frames // 20 and len(state["stage_stats"]["history"]["return"])

    resumed = subprocess.run([sys.executable, "-m", "sms.train", *KILL, f"run_dir={cut_dir}"], cwd=tmp_path,
                             env=ENV, capture_output=True, text=True, timeout=300)
    out = resumed.stdout + resumed.stderr
    assert resumed.returncode == 0, out[-3000:]
    assert f"(frames={frames}, stage={stage})" in out
    full_out = full.communicate(timeout=300)[0]
    assert full.returncode == 0, full_out[-3000:]

    # the killed run's checkpoint is the uninterrupted run's at the same frame count
    same = full_dir / "checkpoints" / ck.name
    assert validate_checkpoint(same) is None
    rows_cut, rows_full = _rows(ck), _rows(same)
    assert rows_cut.batch_size == (frames,)  # exactly the checkpointed transitions
    assert (rows_cut == rows_full).all()
    batch_cut, batch_full = _next_batch(ck, tmp_path / "s1"), _next_batch(same, tmp_path / "s2")
    assert batch_cut.batch_size == (16,) and (batch_cut == batch_full).all()

    end_cut, end_full = latest_checkpoint(cut_dir), latest_checkpoint(full_dir)
    assert end_cut.name == end_full.name == "ckpt-180"
    a, b = _state(end_cut), _state(end_full)
    assert (a["frames"], a["updates"], a["completed"]) == (b["frames"], b["updates"], b["completed"]) \
        == (180, b["updates"], [1, 2])
    _assert_same(a["loss"], b["loss"])
    _assert_same(a["optimizers"], b["optimizers"])
    _assert_same(a["sampler_rng"], b["sampler_rng"])
    final_cut, final_full = _rows(end_cut), _rows(end_full)
    assert final_cut.batch_size == (180,)
    assert (final_cut == final_full).all()
    assert (final_cut[:frames] == rows_cut).all()  # the resumed run kept the checkpointed transitions


# ==================================================================== soak
def test_soak_short_form_counts_episodes_faults_and_warnings(capsys, monkeypatch):
    from bench import soak

    rows = soak.main(["--steps", "200", "--tasks", "reach"])
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert [r["figure"] for r in lines] == ["soak", "soak_total"]
    (row,) = rows
    assert (row["task"], row["body"], row["steps"], row["n_units"]) == ("reach", "myoarm_r", 200, 63)
    assert row["episodes"] == 200 // 50  # 1 s episodes of 20 ms steps, none cut short by a fault
    assert row["exceptions"] == 0 and row["non_finite_steps"] == 0
    assert row["fault_total"] == sum(row["faults"].values()) == 0
    # the counters count: every 40th step diverges (qvel 1e12)
    original = SMSTask.before_step
    calls = {"n": 0}

    def before_step(self, physics, action, random_state):
        original(self, physics, action, random_state)
        calls["n"] += 1
        if calls["n"] % 40 == 0:
            physics.data.qvel[:] = 1e12

    monkeypatch.setattr(SMSTask, "before_step", before_step)
    row = soak.soak("reach", "myoarm_r", 200, seed=1)
    assert row["fault_total"] == 5 and row["faults"]["bad_qvel"] + row["faults"]["physics_error"] == 5
    assert row["warnings"].get("badqvel", 0) == 5 and row["warning_total"] >= 5
    assert row["exceptions"] == 0 and row["non_finite_steps"] == 0
    assert row["episodes"] >= 5


# =============================================================== bad input
# (override, words the one line must hold); all rejected before anything is built or written
BAD_OVERRIDES = [
    (["+task=walkk"], "unknown task 'walkk'; valid choices:"),
    (["+task=reach", "body=nope"], "unknown body 'nope'; valid choices:"),
    (["+task=reach", "grouping=nope"], "unknown grouping 'nope'; valid choices:"),
    (["+task=reach", "model/encoder=nope"], "unknown model/encoder 'nope'; valid choices: "),
    (["+task=reach", "logger=nope"], "unknown logger 'nope'; valid choices: csv"),
    (["+task=reach", "collector=ray"], "unknown collector 'ray'; valid choices: distributed, local"),
    (["+task=reach", "device=tpu"], "device must be cpu, or cuda / cuda:N when this machine has a CUDA GPU"),
    (["+task=reach", "collector=distributed", "collector.launcher=submitit"],
     "collector.launcher must be mp, or submitit once the submitit package is installed"),
    (["+task=reach", "body.name=/nope.xml"], "unknown body '/nope.xml'"),
    (["+task=reach", "+stage=9"], "stage 9 does not exist in the 'reach' curriculum; valid choices: 1, 2"),
    (["+task=reach", "optim.bogus=1"], "valid keys: utd_ratio, batch_size"),
    (["+task=reach", "optim.batch_size=abc"], "could not be converted to Integer"),
    (["+task=reach", "collector.total_frames=-5"], "collector.total_frames must be at least 1, got -5"),
    (["+task=reach", "collector.frames_per_batch=0"], "collector.frames_per_batch must be at least 1"),
    (["+task=reach", "curriculum.stages.0.advance.frames=0"], "curriculum.stages.0.advance.frames must be"),
    (["+task=reach", "curriculum.stages.1.advance.frames=-100"], "curriculum.stages.1.advance.frames must be"),
    (["+task=reach", "optim.batch_size=0"], "optim.batch_size must be at least 1, got 0"),
    (["+task=reach", "replay_buffer.size=100", "optim.batch_size=256"], "at most replay_buffer.size (100)"),
    (["+task=reach", "optim.gamma=1.5"], "optim.gamma must be in (0, 1]"),
    (["+task=reach", "seed=-1"], "seed must be 0 or more"),
    (["+task=reach", "checkpoint.interval=0"], "checkpoint.interval must be at least 1"),
    (["+task=reach", "curriculum.stages=[{name: a"], "no viable alternative"),  # malformed YAML
    (["+task=reach", "+curriculum.stages.0.bogus=1"], "unknown stage key(s) ['bogus']; valid choices:"),
    (["+task=reach", "curriculum.stages.0.advance.metric=bogus"], "unknown advancement metric 'bogus'"),
    (["+task=reach", "+curriculum.stages.0.advance.mode=up"], "unknown advancement mode 'up'"),
]


def _rejected(argv, capsys, cwd: Path):
    """Run ``python -m sms.train`` in this process: exit 2, one stderr line, nothing written in ``cwd``."""
    from hydra.core.global_hydra import GlobalHydra

    import sms.train

    before = set(cwd.rglob("*"))
    try:
        with pytest.raises(SystemExit) as info:
            sms.train.main(argv)
    finally:
        GlobalHydra.instance().clear()
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert info.value.code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert set(cwd.rglob("*")) == before  # no run directory, no half-written file
    return lines[0]


@pytest.mark.parametrize("argv,needle", BAD_OVERRIDES, ids=[" ".join(a[1:]) or a[0] for a, _ in BAD_OVERRIDES])
def test_bad_override_one_line_exit_2_nothing_written(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _rejected(argv + [f"run_dir={tmp_path / 'run'}"], capsys, tmp_path)
    assert needle in line, line


def test_bad_files_found_while_building_one_line_exit_2_no_run_dir(capsys, tmp_path, monkeypatch):
    """Malformed or missing grouping file, malformed body XML: found when the trainer builds; the fresh run
    directory (and Hydra's files in it) is removed again."""
    monkeypatch.chdir(tmp_path)
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    (inputs / "groups.yaml").write_text("{a: [")
    (inputs / "body.xml").write_text("<mujoco><worldbody><body></mujoco>")
    (inputs / "groups.json").write_text('{"a": 1}')
    cases = [
        (["grouping.file=" + str(inputs / "groups.yaml")], "while parsing"),
        (["grouping.file=" + str(inputs / "missing.yaml")], "No such file"),
        (["grouping.file=" + str(inputs / "groups.json")], "expected a mapping of unit name -> group name"),
        (["body.name=" + str(inputs / "body.xml")], "body.xml"),
    ]
    (inputs / "reference.npz").write_bytes(b"PK\x03\x04 not really a zip")
    walk = ["+task=walk", f"run_dir={tmp_path / 'run'}", *SMALL_NETS, "hydra/job_logging=none",
            "hydra/hydra_logging=none", f"+task.options.reference={inputs / 'reference.npz'}"]
    if "walk" in task_names():
        line = _rejected(walk, capsys, tmp_path)
        assert "reference.npz: not a reference .npz" in line, line
        assert not (tmp_path / "run").exists()
    # (in this process Hydra must not point the logging at pytest's capture files: no logging config)
    quiet = ["hydra/job_logging=none", "hydra/hydra_logging=none"]
    for extra, needle in cases:
        line = _rejected(["+task=reach", f"run_dir={tmp_path / 'run'}", *SMALL_NETS, *extra, *quiet], capsys,
                         tmp_path)
        assert needle in line, line
        assert not (tmp_path / "run").exists() and not (tmp_path / "runs").exists()


def test_checkpoint_of_another_body_is_refused_and_changes_nothing(trained_run, tmp_path):
    """A run directory of myoarm_r (63 muscles) resumed on myoarms: a clear error, the run left as it was."""
    run = _copy(trained_run, tmp_path / "run")
    before = {p: p.stat().st_mtime_ns for p in (run / "checkpoints").rglob("*")}
    with pytest.raises(ValueError, match=r"63 muscles, this one has \d+"):
        _trainer(run, CKPT_TINY + ["body=myoarms"])
    assert {p: p.stat().st_mtime_ns for p in (run / "checkpoints").rglob("*")} == before


def test_evaluate_bad_input_one_line_exit_2(trained_run, tmp_path, capsys):
    import sms.evaluate

    run = _copy(trained_run, tmp_path / "run")
    (run / "config.yaml").write_text("")  # (the fixture's Trainer did not write one: give it one)
    from omegaconf import OmegaConf

    OmegaConf.save(OmegaConf.structured(_typed(["+task=reach", f"run_dir={run}", *CKPT_TINY])), run / "config.yaml")
    for ck in checkpoint_dirs(run):
        (ck / "manifest.json").unlink()  # every checkpoint partial
    cases = [
        ([f"run_dir={tmp_path / 'none'}"], "not a run directory"),
        ([f"run_dir={run}"], "no usable checkpoint"),
        ([f"run_dir={run}", "episodes=0"], "episodes must be at least 1"),
        ([f"run_dir={run}", "episodes=many"], "episodes must be an integer, got 'many'"),
        ([f"run_dir={run}", "bogus=1"], "unknown key 'bogus'; valid keys: run_dir, zoo, policy, task, body, episodes"),
        ([f"run_dir={run}", "--episodes", "3"], "not flags: got '--episodes', use episodes=VALUE"),
        ([f"run_dir={run}", "episodes=1,2"], "is a sweep; one value per key"),
        ([f"run_dir={run}", "deterministic=maybe"], "deterministic must be true or false, got 'maybe'"),
        ([f"run_dir={run}", "episodes=[1"], "cannot parse 'episodes=[1'"),
        (["episodes=2"], "run_dir=<path> or zoo=<task>/<name> is required"),
        # every argument is checked before any work: these fail before the (unusable) checkpoint is read
        ([f"run_dir={run}", "video=clip.tif"], "video must be a path ending in .mp4 or .gif, or none; got 'clip.tif'"),
        ([f"run_dir={run}", "video=.mp4"], "video must be a path ending in .mp4 or .gif"),
        ([f"run_dir={run}", "task=walk"], "task=walk but"),
        ([f"run_dir={run}", "body=myolegs"], "body=myolegs but"),
        ([f"run_dir={run}", "stage=9"], "stage 9 does not exist in the 'reach' curriculum"),
        ([f"run_dir={run}", f"out={run / 'config.yaml'}"], "is not a directory"),
        ([f"run_dir={run}", "threads=0"], "threads must be at least 1"),
        ([f"run_dir={run}", "+task.options.time_limit=1"], "apply to policy=reference only"),
        # the reference path: the same options, the same checks
        (["+task=walk", "policy=reference", "video=clip.webm"], "video must be a path ending in .mp4 or .gif"),
        (["+task=walk", "policy=reference", "stage=9"], "stage 9 does not exist in the 'walk' curriculum"),
        (["+task=walk", "policy=reference", "episodes=0"], "episodes must be at least 1"),
        (["+task=walk", "policy=reference", "body=nope"], "unknown body 'nope'"),
        (["+task=walk", "policy=reference", f"run_dir={run}"], "run_dir names a trained one"),
        (["+task=nope", "policy=reference"], "unknown task 'nope'; valid choices:"),
        (["+task=walk", "policy=reference", "+task.options.body=myolegs"], "task.options.body is not a task option"),
    ]
    for argv, needle in cases:
        with pytest.raises(SystemExit) as info:
            sms.evaluate.main(argv)
        err = capsys.readouterr().err
        # (the warnings that name each unusable checkpoint come before the one error line)
        lines = [ln for ln in err.strip().splitlines() if ln.strip() and "unusable" not in ln]
        assert info.value.code == 2, err
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], err


def test_evaluate_options_mean_the_same_on_the_trained_and_reference_paths(trained_run, tmp_path, capsys,
                                                                         monkeypatch):
    """out=, video=none, video=PATH and the default video, on a trained run and on walk's reference."""
    import sms.evaluate
    from omegaconf import OmegaConf

    monkeypatch.chdir(tmp_path)
    run = _copy(trained_run, tmp_path / "run")
    OmegaConf.save(OmegaConf.structured(_typed(["+task=reach", f"run_dir={run}", *CKPT_TINY])), run / "config.yaml")
    try:
        sms.evaluate.main([str(run), "episodes=1", f"out={tmp_path / 'a'}", "video=none"])
        written = {p.name for p in (tmp_path / "a").iterdir()}
        assert {"metrics.json", "episodes.png"} <= written and not {n for n in written if n.endswith((".mp4", ".gif"))}
        assert not (run / "metrics.json").exists()  # out= is where everything goes
        sms.evaluate.main([str(run), "episodes=1", f"out={tmp_path / 'b'}", f"video={tmp_path / 'clip.gif'}"])
        assert (tmp_path / "clip.gif").stat().st_size > 0 and not (tmp_path / "b" / "episode.mp4").exists()
        walk = ["+task=walk", "policy=reference", "body=myolegs", "episodes=1", "+task.options.time_limit=0.2"]
        sms.evaluate.main([*walk, f"out={tmp_path / 'c'}", "video=none"])  # (was a traceback: a video named none)
        assert (tmp_path / "c" / "metrics.json").is_file() and not (tmp_path / "c" / "episode.mp4").exists()
        assert not list(tmp_path.rglob("none")) and not list(tmp_path.rglob("*.tmp*"))
        sms.evaluate.main([*walk, f"out={tmp_path / 'd'}"])  # the default video, as for a trained policy
        assert (tmp_path / "d" / "episode.mp4").stat().st_size > 0
        result = json.loads((tmp_path / "d" / "metrics.json").read_text())
        assert result["video"] == str(tmp_path / "d" / "episode.mp4") and result["episodes"] == 1
    finally:
        torch.set_num_threads(1)
    capsys.readouterr()


@pytest.mark.parametrize("module", ["sms.evaluate", "sms.grouping", "sms.describe", "sms.demo", "sms.ablate"])
def test_help_prints_usage_and_exits_0(module, capsys):
    import importlib

    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    out = capsys.readouterr()
    assert info.value.code == 0, out.err
    assert f"python -m {module}" in out.out and out.err == ""


# ====================================================== determinism, hygiene
def test_pickled_factory_rebuilds_an_identical_env():
    import pickle

    from sms.envs.torchrl import EnvFactory

    factory = EnvFactory(task="reach", stage=2, seed=5)
    a, b = factory(), pickle.loads(pickle.dumps(factory))()
    try:
        a.set_seed(5)
        b.set_seed(5)
        torch.manual_seed(0)
        ra = a.rollout(60, break_when_any_done=False)
        torch.manual_seed(0)
        rb = b.rollout(60, break_when_any_done=False)
        assert (ra == rb).all()
        assert ra["next", "done"].any()  # across a reset too
    finally:
        a.close()
        b.close()


def test_config_check_without_run_dir(capsys, tmp_path, monkeypatch):
    """The check composes the default run directory (Hydra's runs/<task>/<name>) and still rejects bad values."""
    from sms.config import register_configs
    from sms.train import check_config

    register_configs()
    monkeypatch.chdir(tmp_path)
    assert check_config(["+task=reach", "name=x"]) == [Path("runs/reach/x")]
    line = _rejected(["+task=reach", "optim.batch_size=0"], capsys, tmp_path)
    assert "optim.batch_size must be at least 1" in line
    # found while building (Hydra has made runs/reach/default by then): runs/ goes again, all of it
    quiet = ["hydra/job_logging=none", "hydra/hydra_logging=none"]
    line = _rejected(["+task=reach", "grouping.file=missing.yaml", *SMALL_NETS, *quiet], capsys, tmp_path)
    assert "No such file" in line and not (tmp_path / "runs").exists()


# delayed, noisy and sub-sampled senses: the snapshot must hold composer's observation buffers and the RNG
SNAPSHOT_SENSES = {"joint_pos": {"delay": 2, "noise_std": 0.01}, "muscle_force": {"update_interval": 3}}


def _steps(env, td, actions):
    outs = []
    for a in actions:
        td = td.clone().set(ACTION_KEY, a)
        nxt = env.step(td)["next"]
        outs.append(nxt.clone())
        td = env.reset() if nxt["done"].item() else nxt
    return outs, td


def _same(xs, ys) -> bool:
    return len(xs) == len(ys) and all((x == y).all() for x, y in zip(xs, ys))


@pytest.mark.parametrize("task,body", [("reach", "myoarm_r"), ("walk", "myolegs")])
def test_save_restore_mid_episode_continues_identically_and_same_seed_same_trajectory(task, body):
    """N steps, ``get_state``, M steps (across an episode end and a reset), ``set_state``, the same M
    actions again: the same observations, rewards, reward terms and ends, bit for bit; the snapshot
    restores twice.  A fresh env of the same seed repeats the whole N + M trajectory."""
    from sms.curricula import load_curriculum

    stage = len(load_curriculum(task))  # (walk's last stage: the reference moves)
    kwargs = dict(stage=stage, body=body, seed=7, time_limit=0.4, senses=SNAPSHOT_SENSES)
    env, twin = make_env(task, **kwargs), make_env(task, **kwargs)
    gen = torch.Generator().manual_seed(1)
    first = [torch.rand(env.n_units, generator=gen) for _ in range(13)]
    then = [torch.rand(env.n_units, generator=gen) for _ in range(25)]
    try:
        head, td = _steps(env, env.reset(), first)
        assert not td["done"].item() and env.physics.data.time > 0  # mid-episode
        snapshot = env.get_state()
        tail, _ = _steps(env, td, then)
        assert any(o["done"].item() for o in tail)  # the window holds an episode end and a reset
        for _ in range(2):
            env.set_state(snapshot)
            again, _ = _steps(env, td, then)
            assert _same(tail, again)
        # without the snapshot the same actions continue elsewhere (the test can tell)
        other, _ = _steps(env, td, then)
        assert not _same(tail, other)
        twin_head, twin_td = _steps(twin, twin.reset(), first)
        twin_tail, _ = _steps(twin, twin_td, then)
        assert _same(head + tail, twin_head + twin_tail)
    finally:
        env.close()
        twin.close()


def test_gymnasium_adapter_counts_a_nan_excitation_as_a_fault():
    import sms.envs.gym

    env = sms.envs.gym.SMSGymEnv("reach")
    try:
        env.reset(seed=0)
        action = env.action_space.sample()
        action[3] = np.nan
        obs, reward, terminated, truncated, info = env.step(action)
        assert info["fault"] == "non_finite_action" and truncated and not terminated and reward == 0.0
        assert all(np.isfinite(v).all() for v in obs.values())
        env.reset()
        obs, reward, terminated, truncated, info = env.step(np.full(env.action_space.shape, 5.0))
        assert info["fault"] is None  # (a finite excitation above 1 is clipped)
    finally:
        env.close()


# ========================================================= Ctrl-C, workers
PARALLEL = [
    "+task=reach", "+stage=1", "seed=2", "env.num_envs=2", *TRAIN_TINY, "collector.init_random_frames=20",
    "model.encoder.input_transform=symlog",  # (no calibration rollout: a faster start)
    "checkpoint.interval=1000", "curriculum.stages.0.advance.frames=200",
]


def _descendants(pid: int) -> set[int]:
    import psutil

    try:
        return {p.pid for p in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def _alive(pids) -> list[int]:
    import psutil

    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_ctrl_c_with_parallel_env_workers_checkpoints_leaves_no_orphans_and_resumes(tmp_path):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) while two ParallelEnv workers
    collect: the trainer finishes the step, writes a checkpoint and exits 130 (128 + SIGINT) with one line
    saying how to continue; no worker process survives it; the same command continues from that checkpoint
    and finishes the stage."""
    run = tmp_path / "run"
    log = tmp_path / "out.txt"
    cmd = [sys.executable, "-m", "sms.train", *PARALLEL, f"run_dir={run}"]
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    workers: set[int] = set()
    try:
        deadline = time.monotonic() + 300
        # collecting: the first log row (frames >= 20) is written and both workers are up
        while time.monotonic() < deadline:
            assert proc.poll() is None, log.read_text()[-3000:]
            workers |= _descendants(proc.pid)
            rows = [p for p in run.rglob("*.csv") if p.stat().st_size > 0] if run.exists() else []
            if rows and len(_alive(workers)) >= 2:
                break
            time.sleep(0.2)
        else:
            pytest.fail("training did not start collecting: " + log.read_text()[-3000:])
        workers |= _descendants(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # (the session leader's pid is the group id)
        rc = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = log.read_text()
    assert rc == 128 + signal.SIGINT, text[-3000:]
    assert "interrupted by SIGINT" in text and "run the same command to continue" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    ck = latest_checkpoint(run)
    assert ck is not None and validate_checkpoint(ck) is None
    frames = _state(ck)["frames"]
    assert 20 <= frames < 200 and frames % 2 == 0  # whole steps of both workers
    assert len(workers) >= 2
    deadline = time.monotonic() + 10
    while _alive(workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(workers), f"orphan worker processes: {_alive(workers)}"

    resumed = subprocess.run(cmd, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=400)
    out = resumed.stdout + resumed.stderr
    assert resumed.returncode == 0, out[-3000:]
    assert f"(frames={frames}, stage=1)" in out
    final = _state(latest_checkpoint(run))
    assert final["frames"] == 200 and final["completed"] == [1]
