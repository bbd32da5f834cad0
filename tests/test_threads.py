"""Threads: the learner runs with the config's ``threads`` (default 1), every env worker with one.

(A shared machine punishes extra torch threads: they spin against the other load. What they
cost is measured by ``python -m bench.threads``, not here; these tests check who gets how many.)
"""
import multiprocessing
import subprocess
from pathlib import Path

import pytest
import torch

TINY = [
    "collector.init_random_frames=40", "collector.frames_per_batch=20", "optim.batch_size=16",
    "optim.utd_ratio=0.25", "replay_buffer.size=2000", "logger.progress_bar=false",
    "checkpoint.save_buffer=false", "curriculum.stages.0.advance.frames=80", "model.actor.trunk_size=32",
    "model.critic.hidden_sizes=[32,32]", "model.encoder.hidden_sizes=[16]", "model.encoder.out_features=8",
    "model.encoder.calibration_frames=20",
]


def _trainer(run_dir: Path, overrides):
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed
    from sms.curricula import Curriculum
    from sms.training import Trainer

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        typed = to_typed(compose("config", overrides=["+task=reach", f"run_dir={run_dir}", *TINY, *overrides]))
    cur = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    return Trainer(typed, cur, run_dir, stage=1)


def test_default_is_one_thread_and_the_key_is_validated():
    from sms.config import TrainConfig, validate

    assert TrainConfig().threads == 1
    with pytest.raises(ValueError, match="threads must be at least 1, got 0"):
        validate(TrainConfig(threads=0))


def _threads_after_building(factory) -> int:
    torch.set_num_threads(2)  # what a fresh worker of a 2-core machine would have
    env = factory()
    env.close()
    return torch.get_num_threads()


def test_an_env_built_in_a_worker_process_runs_with_one_thread():
    from sms.envs.torchrl import EnvFactory

    with multiprocessing.get_context("spawn").Pool(1) as pool:
        assert pool.apply(_threads_after_building, (EnvFactory("reach", seed=0),)) == 1
    torch.set_num_threads(2)
    try:  # ... and in this (the main) process it leaves the learner's threads alone
        assert _threads_after_building(EnvFactory("reach", seed=0)) == 2
    finally:
        torch.set_num_threads(1)


def test_trainer_keeps_its_threads_across_parallel_env_segments(tmp_path):
    """ParallelEnv workers get one thread each; closing a ParallelEnv resets the parent's count
    (TorchRL: to at most the count torchrl was imported with, 1 in these tests), so the trainer
    sets ``threads`` again after each segment."""
    torch.set_num_threads(1)
    try:
        tr = _trainer(tmp_path / "run", ["threads=2", "env.num_envs=2", "checkpoint.interval=40"])
        assert torch.get_num_threads() == 2
        out = tr.run()["stage1"]  # two segments, a ParallelEnv each
        assert out["updates"] > 0  # it reached the update step
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_parallel_env_workers_get_one_thread_and_the_parent_its_own():
    from sms.envs.torchrl import EnvFactory, parallel_env

    env = parallel_env(2, EnvFactory("reach", seed=0), num_threads=3)
    try:
        assert (env.num_threads, env.num_sub_threads) == (3, 1)
    finally:
        env.close(raise_if_closed=False)


def test_evaluate_rejects_a_bad_thread_count(capsys):
    import sms.evaluate

    for value, needle in (("0", "threads must be at least 1"), ("two", "threads must be an integer")):
        with pytest.raises(SystemExit) as info:
            sms.evaluate.main(["+task=walk", "policy=reference", f"threads={value}"])
        assert info.value.code == 2 and needle in capsys.readouterr().err


def test_ablate_run_passes_threads_to_the_config(tmp_path):
    from sms.ablate import run_sweep

    run_sweep(tmp_path, ["none"], [0], frames=60, overrides=TINY, threads=2, log=lambda *a: None)
    try:
        cfg = (tmp_path / "none" / "seed_0" / "config.yaml").read_text()
        assert "threads: 2" in cfg.splitlines()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)


def test_bench_threads_steady_fps_and_the_busy_loop_beside_the_loaded_runs():
    from bench import threads as B

    # frames 100 at 10 frames/s (t = 10 s), then 300 at 15 frames/s (t = 20 s): 200 frames in 10 s
    history = [{"frames": 50, "fps": 50.0, "updates": 0}, {"frames": 100, "fps": 10.0, "updates": 5},
               {"frames": 300, "fps": 15.0, "updates": 100}]
    assert B.steady_fps(history) == pytest.approx(20.0)
    assert B.steady_fps(history[:2]) is None
    seen = []

    def train(task, threads, seconds, overrides):
        ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
        seen.append((threads, B.BUSY_LOOP in ps))
        return {"update_fps": 10.0 if B.BUSY_LOOP not in ps else 9.0}

    fig = B.measure("reach", [1, 2], 1.0, train=train)
    assert seen == [(1, False), (1, True), (2, False), (2, True)]
    assert fig["busy_over_idle"] == {"1": 0.9, "2": 0.9}
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert B.BUSY_LOOP not in ps  # the busy loops are gone


def test_make_run_and_bench_all_set_one_openmp_thread():
    root = Path(__file__).resolve().parent.parent
    assert "export OMP_NUM_THREADS ?= 1" in (root / "Makefile").read_text()
    from bench import __main__ as bench_all

    assert "threads" in bench_all.PLAN
