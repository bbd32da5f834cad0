"""Benchmarks: each main runs at its smallest settings and prints one valid JSON line per figure.

No timing is asserted (timings are what the benchmarks report, not what tests check);
what is asserted is that each benchmark measures what it says it does.
"""
import json

import numpy as np
import pytest
import torch


def figures(capsys, main, argv) -> dict[str, dict]:
    main(argv)
    # JSON lines only: a library's logger made during the test (torchrl's, at first import)
    # writes to the captured stdout too
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    parsed = [json.loads(line) for line in lines]
    by_name = {f["figure"]: f for f in parsed}
    assert len(by_name) == len(parsed), "one line per figure"
    return by_name


def test_env_overhead_prints_its_figures(capsys):
    from bench import env_overhead

    figs = figures(capsys, env_overhead.main,
                   ["--steps", "2", "--reps", "1", "--senses", "joint_pos", "--profile", "3"])
    assert set(figs) == {"env_step_overhead", "env_step_profile", "sense_cost"}
    o = figs["env_step_overhead"]
    assert (o["body"], o["task"], o["n_units"], o["substeps"]) == ("myoarm_r", "reach", 63, 10)
    assert "muscle_force" in o["senses"] and not any(s.startswith("vision") for s in o["senses"])
    for key in ("raw_ms", "physics_ms", "composer_ms", "bridge_ms", "torchrl_ms", "physics_over_raw",
                "composer_over_physics", "bridge_over_composer", "torchrl_over_bridge", "torchrl_over_raw",
                "torchrl_over_raw_min"):
        assert o[key] > 0, key
    # the five layers simulate the very same trajectory: the comparison is like for like
    assert o["max_trajectory_gap"] == 0.0
    assert o["blocks_with_episode_end"] == 0
    prof = figs["env_step_profile"]
    assert len(prof["top_self_time"]) == 3 and "mujoco (native)" in prof["self_ms_per_step_by_package"]
    s = figs["sense_cost"]
    assert set(s["senses"]) == {"joint_pos"} and s["senses"]["joint_pos"]["dim"] == 38
    for row in (s["none"], s["all"], s["senses"]["joint_pos"]):
        assert row["step_ms"] > 0 and row["observe_ms"] > 0


def test_env_overhead_walk_runs_the_walk_task_with_every_non_vision_sense(capsys):
    from bench import env_overhead

    figs = figures(capsys, env_overhead.main, ["--task", "walk", "--body", "myolegs", "--steps", "2", "--reps", "1",
                                               "--no-senses", "--clock", "wall", "--parts"])
    parts = figs["env_step_parts"]
    assert set(parts["us"]) == {"task_before_step", "task_after_step", "task_reward", "step_outcome",
                                "observation_updater", "conversion"} and all(v > 0 for v in parts["us"].values())
    o = figs["env_step_overhead"]
    assert (o["task"], o["body"], o["n_units"], o["clock"]) == ("walk", "myolegs", 80, "wall")
    assert {"joint_acc", "joint_pos", "muscle_force", "touch"} <= set(o["senses"])
    assert o["max_trajectory_gap"] == 0.0 and o["blocks_with_episode_end"] == 0
    env = env_overhead.build_env("myolegs", ["joint_pos"], task="walk")
    try:  # the walk task's own observables and reward terms stay; termination is out of reach
        assert {"phase", "reference", "joint_pos"} == set(env.observation_spec["observation"].keys())
        assert "keypoints" in env.observation_spec["reward_terms"].keys()
        assert env.task.constraints["fall_height"] < -1e8
    finally:
        env.close()


def test_env_overhead_passive_body_has_only_the_senses_asked_for():
    from bench.env_overhead import build_env, offered_senses

    env = build_env("myolegs", ["joint_pos", "touch"])
    try:
        assert sorted(offered_senses(env)) == ["joint_pos", "touch"]
        walker = env.composer_env.task.walker
        td = env.rand_step(env.reset())
        n_joint_pos = env.physics.bind(walker.joints).qpos.size
        assert td["next", "observation", "joint_pos"].shape == (n_joint_pos,)
        assert td["next", "observation", "touch"].shape == (len(walker.touch_sensors),)
    finally:
        env.close()


def test_learner_prints_its_figure_and_every_config_updates(capsys):
    from bench import learner

    figs = figures(capsys, learner.main, ["--units", "6", "--groups", "3", "--joints", "4", "--batch", "8",
                                          "--updates", "1", "--reps", "1", "--profile", "2"])
    assert set(figs) == {"learner_update", "learner_floor", "learner_phases"}
    floor = figs["learner_floor"]
    assert set(floor["sms_over_floor"]) == set(learner.LAYOUTS)
    for layout in learner.LAYOUTS:
        assert {layout, layout + "_floor", layout + "_floor_loop"} <= set(floor["ms"])
        assert floor["sms_over_floor"][layout] > 0 and floor["params"][layout] > 0
    u = figs["learner_update"]
    assert set(u["ms"]) == {"hier_a0", "hier_a05", "flat", "torchrl_sac", "hier_a0_critic_only"}
    for key in ("hier_a0_over_flat", "hier_a05_over_flat", "flat_over_torchrl_sac", "hier_a0_over_flat_min",
                "critic_only_over_hier_a0"):
        assert u[key] > 0, key
    phases = figs["learner_phases"]
    assert set(phases["ms"]) == set(u["ms"])
    assert all(set(v) == {"forward", "backward", "optimizers", "target_update"} for v in phases["ms"].values())
    assert phases["extra_calls_hier_a05_vs_flat"]["top"]  # the unit head is sampled only at A > 0

    learners = learner.build_learners(6, 3, 4, batch=8, updates=1)
    for name, lrn in learners.items():
        params = {k: [p for g in opt.param_groups for p in g["params"]] for k, opt in lrn.optimizers.items()}
        assert set(params) == {"actor", "critic", "alpha"}
        before = {k: [p.detach().clone() for p in ps] for k, ps in params.items()}
        lrn.block()
        for k, ps in params.items():  # (the unit head stays put while A = 0: check each set as a whole)
            moved = any(not torch.equal(a, p) for a, p in zip(before[k], ps))
            # the critic-only phase moves the critics alone
            assert moved == (k == "critic" or not lrn.critic_only), f"{name}: {k} moved {moved}"


@pytest.mark.parametrize("amplitude", [0.0, 0.3])
def test_plain_pytorch_floor_is_the_same_networks_and_update_as_sms(amplitude):
    """Given the agent's weights, the floor's three losses equal the agent's on the same batch and random
    stream, in every layout; after one update of each, both sets of weights are equal again."""
    from bench import learner
    from sms.config import with_overrides
    from sms.modules import make_agent

    n, k, j, b = 6, 3, 4, 8
    spec = learner.observation_spec(n, j)
    data = learner.replay_batch(spec, n, k, b)
    gi = learner.block_index(n, k)
    for name in learner.LAYOUTS:
        cfg = with_overrides(learner.layout_config(name), {"actor.init_alpha": 0.3})
        torch.manual_seed(0)
        agent = make_agent(spec, n, gi, cfg)
        agent.set_refinement_amplitude(amplitude)
        keys = list(agent.probabilistic_actor.module[0].in_keys)
        floor = learner.PlainSAC(cfg, [int(spec[key].shape[-1]) for key in keys], n, gi, agent.refinement_amplitude)
        floor.load_agent(agent)
        assert floor.n_params == learner.Learner(agent, data, 1).n_params
        torch.manual_seed(5)
        ours = agent.loss(data.clone())
        torch.manual_seed(5)
        theirs = floor.losses(learner.plain_batch(data, keys))
        for key, value in zip(("loss_actor", "loss_qvalue", "loss_alpha"), theirs):
            torch.testing.assert_close(ours[key], value, msg=f"{name}: {key}")
        opts = agent.optimizers()
        torch.manual_seed(9)
        agent.update(data.clone(), opts)
        torch.manual_seed(9)
        floor.update(learner.plain_batch(data, keys))
        for mine, sms_weight in floor.pairs(agent):  # actor, critics, target critics, temperatures
            torch.testing.assert_close(mine.detach(), sms_weight.detach().reshape(mine.shape), msg=name)


def test_learner_rejects_more_groups_than_units():
    from bench.learner import block_index

    assert block_index(5, 2).tolist() == [0, 0, 0, 1, 1]
    with pytest.raises(ValueError):
        block_index(3, 4)


def test_scaling_prints_its_figures(capsys):
    from bench import scaling

    figs = figures(capsys, scaling.main, ["--steps", "3", "--reps", "1", "--bodies", "myoarm_r",
                                          "--physics-steps", "1", "--no-diagnostic"])
    assert set(figs) == {"env_throughput", "physics_vs_units"}
    t = figs["env_throughput"]
    for key in ("single_steps_per_s", "parallel2_steps_per_s", "parallel2_over_single"):
        assert t[key] > 0, key
    (point,) = figs["physics_vs_units"]["points"]
    assert (point["body"], point["n_units"]) == ("myoarm_r", 63) and point["ms_per_physics_step"] > 0


def _positive_finite(value) -> bool:
    import math

    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


def test_sb3_throughput_times_the_same_window_for_both(capsys):
    pytest.importorskip("stable_baselines3", reason="the 'bench' extra: pip install -e '.[bench]'")
    from bench import sb3_throughput

    figs = figures(capsys, sb3_throughput.main, ["--learning-starts", "50", "--frames", "50", "--batch", "16",
                                                 "--reps", "1", "--configs", "none"])
    (t,) = figs.values()
    assert t["figure"] == "train_throughput" and (t["frames"], t["utd"], t["batch_size"]) == (50, 1.0, 16)
    assert set(t["frames_per_s"]) == {"sms_none", "sb3"}
    assert all(_positive_finite(v) for v in t["frames_per_s"].values())
    assert _positive_finite(t["sms_none_over_sb3"])
    nets = t["networks"]
    # the same env through both front ends, the same action size, networks of similar size
    assert nets["sms_none"]["obs_keys"] == nets["sb3"]["obs_keys"] and "target" in nets["sb3"]["obs_keys"]
    assert nets["sms_none"]["n_units"] == nets["sb3"]["n_units"] == nets["sms_none"]["n_groups"] == 63
    assert nets["sb3"]["gradient_steps"] == 51  # every env step after learning starts, one update
    assert 0.8 < nets["sms_none"]["critic_params"] / nets["sb3"]["critic_params"] < 1.25
    with pytest.raises(SystemExit):
        sb3_throughput.main(["--frames", "70"])  # not a multiple of reach's frames_per_batch


def test_memory_measures_the_trainers_buffer_and_a_training_run(capsys):
    from bench import memory

    figs = figures(capsys, memory.main, ["--tasks", "reach", "--transitions", "20", "--rss-frames", "100"])
    assert set(figs) == {"replay_bytes", "train_peak_rss"}
    (row,) = figs["replay_bytes"]["tasks"]
    assert (row["task"], row["transitions"], row["capacity"], row["visual_encoder"]) == ("reach", 20, 20, None)
    assert row["image_entries_stored"] == [] and row["images_if_stored_bytes"] == 0
    # the files hold every stored byte (plus small metadata); observation and next observation dominate
    assert row["row_bytes"] <= row["bytes_per_transition"] < 1.5 * row["row_bytes"]
    assert row["by_entry"]["observation"] > 4 * 63 * 4 and row["by_entry"]["next"] >= row["by_entry"]["observation"]
    rss = figs["train_peak_rss"]
    assert (rss["task"], rss["frames"]) == ("reach", 100) and rss["updates"] > 0
    assert 100 < rss["peak_rss_mb"] < 16000
    with pytest.raises(SystemExit):
        memory.main(["--tasks", "no_such_task"])


def test_split_units_keeps_the_dynamics_of_the_base_body(monkeypatch):
    import mujoco

    from bench import scaling
    from sms.envs.body import build_spec

    spec = build_spec("myoarm_r")
    base = spec.compile()
    source = scaling.split_units_spec(spec, 150)
    split = spec.compile()
    assert split.nu == split.na == len(source) == 150 and base.nu == 63
    counts = torch.bincount(torch.as_tensor(source), minlength=63)
    assert set(counts.tolist()) == {2, 3} and int(counts.sum()) == 150
    force = torch.as_tensor(split.actuator_gainprm[:, 2])
    per_unit = torch.zeros(63, dtype=force.dtype).index_add_(0, torch.as_tensor(source), force)
    assert torch.allclose(per_unit, torch.as_tensor(base.actuator_gainprm[:, 2]))
    assert all(split.actuator_trnid[i, 0] == base.actuator_trnid[s, 0] for i, s in enumerate(source))
    assert mujoco.mj_name2id(split, mujoco.mjtObj.mjOBJ_ACTUATOR, split.actuator(63).name) == 63

    # the physics figure on a small split body: same trajectory as its base, exponents reported
    monkeypatch.setitem(scaling.SYNTHETIC, "synthetic150", ("myoarm_r", 150))
    fig = scaling.physics_figure(["myoarm_r", "synthetic150"], steps=3, reps=1)
    syn = {p["body"]: p for p in fig["points"]}["synthetic150"]
    assert syn["n_units"] == 150 and syn["force_total_over_base"] == pytest.approx(1.0)
    assert syn["max_qpos_gap_to_base"] < 1e-6
    assert "loglog_exponent" in fig and "synthetic_exponent_vs_base" in fig


def test_bench_all_collects_the_json_lines(tmp_path, capsys):
    from bench import __main__ as bench_all

    assert bench_all.main([]) == 0
    assert "python -m bench.memory" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        bench_all.main(["all", "--only", "nope"])
    assert e.value.code == 2
    assert set(bench_all.PLAN) == {"env_overhead", "vision", "learner", "sb3_throughput", "scaling", "memory",
                                     "threads", "warp"}
    out = tmp_path / "results.jsonl"
    assert bench_all.main(["all", "--quick", "--only", "learner", "--out", str(out)]) == 0
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["figure"] for r in records] == ["learner_update", "learner_floor"]
    assert all(r["benchmark"] == "learner" for r in records)
    assert all(v > 0 for v in records[0]["ms"].values())


def test_parallel_env_transport_is_torchrls_default_unless_asked():
    from sms.envs import torchrl as T

    for asked, buffers in ((None, True), (False, False), (True, True)):
        env = T.parallel_env(2, T.EnvFactory("reach", seed=0), use_buffers=asked)
        try:
            assert env._use_buffers is buffers
        finally:
            env.close(raise_if_closed=False)


def test_learner_against_stable_baselines3_prints_its_figure(capsys):
    from bench import learner

    figs = figures(capsys, learner.main, ["--units", "6", "--groups", "3", "--joints", "4", "--batch", "8",
                                          "--updates", "1", "--reps", "1", "--sb3"])
    f = figs["learner_vs_sb3"]
    assert set(f["ms"]) == {"sms_flat", "sb3", "tiny_sms_flat", "tiny_sb3"} and all(v > 0 for v in f["ms"].values())
    assert f["sms_flat_over_sb3"] > 0 and f["tiny_sms_flat_over_sb3"] > 0
    model = learner.sb3_model(6, 4, 8, learner.TINY)
    assert model.critic.features_extractor is not None and len(model.critic.q_networks) == 2
    assert model.replay_buffer.size() == 32


def test_run_curves_reads_a_runs_csv_scalars_and_refuses_a_directory_without_them(tmp_path, capsys):
    from bench import run_curves

    root = tmp_path / "run" / "logs" / "train" / "scalars"
    (root / "episode_end").mkdir(parents=True)
    (root / "episode_length.csv").write_text("1000,40.0\n2000,55.5\n")
    (root / "episode_end" / "fall.csv").write_text("1000,0.5\n2000,0.25\n")
    assert run_curves.main([str(tmp_path / "run"), "--out", str(tmp_path / "c.png")]) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["frames"] == 2000 and line["last"] == {"episode_length": 55.5, "episode_end/fall": 0.25}
    assert (tmp_path / "c.png").stat().st_size > 0
    assert run_curves.main([str(tmp_path / "nothing")]) == 2


def test_run_curves_overlays_several_runs_with_their_labels(tmp_path, capsys):
    from bench import run_curves

    for name, length in (("before", 40.0), ("after", 90.0)):
        root = tmp_path / name / "logs" / "train" / "scalars"
        root.mkdir(parents=True)
        (root / "episode_length.csv").write_text(f"1000,30.0\n2000,{length}\n")
    argv = [str(tmp_path / "before"), str(tmp_path / "after"), "--out", str(tmp_path / "cmp.png")]
    assert run_curves.main(argv + ["--labels", "clip start,quiet stance"]) == 0
    line = json.loads(capsys.readouterr().out)
    assert {k: v["last"]["episode_length"] for k, v in line["runs"].items()} == {"clip start": 40.0,
                                                                               "quiet stance": 90.0}
    assert (tmp_path / "cmp.png").stat().st_size > 0
    assert run_curves.main(argv + ["--labels", "only-one"]) == 2  # one label per run
    assert "needs 2 distinct" in capsys.readouterr().err


def test_run_curves_since_first_starts_each_run_at_its_first_log(tmp_path, monkeypatch):
    """``--since-first``: a run continued from 194,450 frames and one from 0 start together on the x axis."""
    from bench import run_curves

    for name, start in (("continued", 195450), ("fresh", 1000)):
        root = tmp_path / name / "logs" / "train" / "scalars"
        root.mkdir(parents=True)
        (root / "episode_length.csv").write_text(f"{start},30.0\n{start + 1000},50.0\n")
    drawn = {}

    def spy(runs, out, since_first=False):
        drawn.update(since_first=since_first)
        return out

    monkeypatch.setattr(run_curves, "plot_compare", spy)
    argv = [str(tmp_path / "continued"), str(tmp_path / "fresh"), "--out", str(tmp_path / "cmp.png")]
    assert run_curves.main(argv) == 0 and drawn["since_first"] is False
    assert run_curves.main(argv + ["--since-first"]) == 0 and drawn["since_first"] is True
    monkeypatch.undo()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = {}
    real_subplots = plt.subplots

    def subplots(*a, **k):
        fig, ax = real_subplots(*a, **k)
        shown["ax"] = ax
        return fig, ax

    monkeypatch.setattr(plt, "subplots", subplots)
    for since_first, starts in ((True, [0.0, 0.0]), (False, [195450.0, 1000.0])):
        run_curves.plot_compare({n: run_curves.read_scalars(tmp_path / n) for n in ("continued", "fresh")},
                                tmp_path / "x.png", since_first=since_first)
        assert [line.get_xdata()[0] for line in shown["ax"][0, 0].get_lines()] == starts


def test_device_check_fails_loudly_on_a_missing_dependency_and_says_no_gpu_otherwise(tmp_path):
    """bench/device_check.sh: a Python without the project is exit 1 naming the missing module (it used to read as
    'no CUDA GPU', exit 0); with the project and no GPU (this machine) one line and exit 0."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "bench" / "device_check.sh"
    bare = tmp_path / "python"
    bare.write_text("#!/bin/sh\nexec %s -I -S \"$@\"\n" % sys.executable)  # (no site-packages: no torch)
    bare.chmod(0o755)
    r = subprocess.run(["bash", str(script)], env={"PATH": "/usr/bin:/bin", "PY": str(bare), "OUT": str(tmp_path / "o")},
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "not installed" in r.stderr and "No module named" in r.stderr, r.stderr
    import torch

    if torch.cuda.is_available() or shutil.which("nvidia-smi"):
        return  # (a GPU machine runs the check itself)
    r = subprocess.run(["bash", str(script)], env={"PATH": "/usr/bin:/bin", "PY": sys.executable,
                                                   "OUT": str(tmp_path / "o")}, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "no CUDA GPU" in r.stdout, (r.stdout, r.stderr)


def test_train_profile_splits_a_training_steps_cpu_time_into_its_parts(capsys):
    from bench import train_profile

    figs = figures(capsys, train_profile.main, [
        "--task", "reach", "--frames", "60", "--warmup", "40",
        "--if-known", "optim.precision=bfloat16", "--if-known", "optim.no_such_key=1", "--",
        "collector.init_random_frames=20", "collector.frames_per_batch=20", "optim.batch_size=16",
        "model.actor.trunk_size=32", "model.critic.hidden_sizes=[32,32]", "model.encoder.hidden_sizes=[16]",
        "model.encoder.out_features=16"])
    f = figs["train_profile"]
    assert f["frames"] == 60 and f["updates"] > 0 and f["cpu_s"] > 0
    assert f["dropped_overrides"] == ["optim.no_such_key=1"]  # (a key this revision has not: dropped, named)
    share = f["share"]
    assert all(0.0 <= v <= 1.0 for v in share.values())
    # the parts of the whole step, and the parts of the parts
    assert 0.9 < share["update"] + share["extend"] + share["collect"] + share["other"] <= 1.0 + 1e-3
    assert share["sample"] + share["learn"] <= share["update"] + 1e-3
    assert 0.0 < share["physics"] <= share["env_step"] <= share["collect"] + 1e-3


def test_warp_rates_wait_for_the_device_before_the_clock_stops(monkeypatch):
    """``bench.warp`` times a step with the device synchronised before the clock starts and before it stops (on a
    GPU, kernels are queued: an unsynchronised figure is the rate of enqueueing); no synchronise on a CPU."""
    from bench import warp

    events = []
    monkeypatch.setattr(warp.time, "perf_counter", lambda: events.append("clock") or float(len(events)))
    rate = warp._rate(lambda: events.append("step"), 3, sync=lambda: events.append("sync"))
    assert events == ["step", "sync", "clock", "step", "step", "step", "sync", "clock"] and rate > 0
    assert warp.device_sync("cpu") is None and callable(warp.device_sync("cuda:0"))


def test_device_check_prints_a_line_per_figure_and_goes_on_after_a_failed_part(capsys, monkeypatch):
    """bench.device_check: each part's rows as JSON lines with the part's peak GPU memory and time, a failed part as
    its error line, the others still run, a summary naming the failures and exit code 1; a bad part is exit 2.
    The whole check at tiny sizes on warp's CPU device (~3 min): SMS_DEVICE_CHECK_ON_CPU=1 bash bench/device_check.sh,
    run here with SMS_SLOW_DEVICE_CHECK=1."""
    import os
    import subprocess
    import sys

    from bench import device_check

    if os.environ.get("SMS_SLOW_DEVICE_CHECK") == "1":
        r = subprocess.run([sys.executable, "-m", "bench.device_check", "--device", "cpu", "--tiny"],
                           capture_output=True, text=True, timeout=600)
        rows = [json.loads(line) for line in r.stdout.splitlines()]
        assert r.returncode == 0 and rows[-1]["failed"] == [], r.stderr
        assert {row["figure"] for row in rows} >= {"device_check_compile", "device_check_physics",
                                                    "device_check_eyes", "device_check_training"}
    monkeypatch.setattr(device_check, "compile_times", lambda device, size: [{"figure": "device_check_compile",
                                                                             "worlds": size["myolegs_worlds"][0]}])

    def broken(device, size):
        raise RuntimeError("no such kernel")

    monkeypatch.setattr(device_check, "physics", broken)
    assert device_check.main(["--device", "cpu", "--tiny", "--only", "compile,physics"]) == 1
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert rows[0] == {"figure": "device_check_compile", "worlds": 2, "device": "cpu", "peak_gpu_mib": None,
                       "seconds": rows[0]["seconds"]}
    assert rows[1]["figure"] == "device_check_physics" and "RuntimeError: no such kernel" in rows[1]["error"]
    assert rows[-1] == {"figure": "device_check_summary", "device": "cpu", "tiny": True,
                        "parts": ["compile", "physics"], "failed": ["physics"]}
    with pytest.raises(SystemExit) as e:
        device_check.main(["--only", "compile,cameras"])
    assert e.value.code == 2 and "unknown part 'cameras'" in capsys.readouterr().err


def test_walk_starts_zeroes_the_velocities_it_names_and_only_while_asked():
    from bench.walk_starts import STARTS, _velocities
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("walk", stage=3, body="myolegs", seed=0)  # (stage 3: the clip at a random phase)
    task = env.task

    def joint_speed():
        return np.abs(env.physics.bind([task.walker.joints[i] for i in task._all_joint_idx]).qvel).max()

    with _velocities("pelvis"):
        env.reset()
        assert joint_speed() == 0.0 and np.abs(env.physics.data.qvel[:6]).max() > 0.1
    with _velocities("none"):
        env.reset()
        assert np.abs(env.physics.data.qvel).max() == 0.0
    env.reset()  # the wrapper is gone: the clip's velocities again
    assert joint_speed() > 0.1
    assert set(STARTS) == {"gait_initiation", "clip", "clip_pelvis_velocity", "clip_still",
                           "clip_reference_activation"}
    env.close()
