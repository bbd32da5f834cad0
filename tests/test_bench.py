"""Benchmarks: each main runs at its smallest settings and prints one valid JSON line per figure.

No timing is asserted (timings are what the benchmarks report, not what tests check);
what is asserted is that each benchmark measures what it says it does.
"""
import json

import pytest
import torch


def figures(capsys, main, argv) -> dict[str, dict]:
    main(argv)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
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
    assert set(figs) == {"learner_update", "learner_phases"}
    u = figs["learner_update"]
    assert set(u["ms"]) == {"hier_a0", "hier_a05", "flat", "torchrl_sac"}
    for key in ("hier_a0_over_flat", "hier_a05_over_flat", "flat_over_torchrl_sac", "hier_a0_over_flat_min"):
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
            assert any(not torch.equal(a, p) for a, p in zip(before[k], ps)), f"{name}: {k} did not move"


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
