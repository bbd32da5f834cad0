"""walk: rewards by construction, termination, initialisation, gait analysis on known signals, replay, training."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sms.evaluation import gait

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def legs():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("walk", stage=2, body="myolegs", seed=0)
    env.reset()
    yield env
    env.close()


def _terms(task, physics):
    physics.forward()
    return {n: f(task, physics) for n, f in task.reward_terms.items()}


# ------------------------------------------------------ reward by construction
def test_reference_frame_gives_maximal_tracking_terms_full_body():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("walk", stage=2, seed=0)  # the default body, sms_human: the reference's own
    env.reset()
    task, physics = env.task, env.physics
    for t in (0.0, 0.4, 1.0):
        task.replay_to(physics, t)
        terms = _terms(task, physics)
        assert terms["joint_pose"] == 1.0
        assert terms["keypoints"] > 0.9999 and task.keypoint_error(physics) < 1e-3
        assert terms["root_velocity"] > 0.97
    # non-critical joints (fingers, wrists, eyes) have a limited range around neutral in every stage
    fingers = [j for j in task.walker.joints if j.name in ("mcp2_flexion_r", "eye_horizontal_l", "flexion_r")]
    rng = np.asarray(physics.bind(fingers).range)
    assert len(fingers) == 3 and (np.diff(rng, axis=1) <= 2 * task.constraints["noncritical_range"] + 1e-9).all()
    env.close()


def test_known_offsets_lower_tracking_terms_by_the_expected_amount(legs):
    task, physics = legs.task, legs.physics
    c = task.constraints
    task.replay_to(physics, 0.3)
    base = _terms(task, physics)
    assert base["keypoints"] > 0.999 and base["joint_pose"] == 1.0
    q0 = physics.data.qpos.copy()
    # the whole body moved 5 cm forward: every keypoint is 5 cm off
    d = 0.05
    physics.data.qpos[0] += d
    t = _terms(task, physics)
    assert t["keypoints"] == pytest.approx(np.exp(-d**2 / c["keypoint_scale"] ** 2), abs=2e-3)
    assert t["joint_pose"] == 1.0
    physics.data.qpos[:] = q0
    # every tracked joint 0.1 rad off
    b = physics.bind(task._tracked_joints)
    b.qpos = np.asarray(b.qpos) + 0.1
    t = _terms(task, physics)
    assert t["joint_pose"] == pytest.approx(np.exp(-0.1**2 / c["joint_scale"] ** 2), rel=1e-9)
    assert t["keypoints"] < base["keypoints"]
    physics.data.qpos[:] = q0
    # the pelvis 0.3 m/s faster than the reference
    task.replay_to(physics, 0.3)
    v0 = task.pelvis_velocity(physics)[:2] - task.current_frame.root_vel[:2]
    physics.data.qvel[0] += 0.3
    t = _terms(task, physics)
    expect = np.exp(-np.sum((v0 + [0.3, 0.0]) ** 2) / c["velocity_scale"] ** 2)
    assert t["root_velocity"] == pytest.approx(expect, rel=1e-6)
    assert t["root_velocity"] < base["root_velocity"]


def test_falls_and_tracking_beyond_tolerance_terminate(legs):
    task, physics = legs.task, legs.physics
    task.replay_to(physics, 0.2)
    assert not task.is_failure(physics)
    q0 = physics.data.qpos.copy()
    physics.data.qpos[0] += task.constraints["max_keypoint_error"] + 0.05  # every keypoint beyond the tolerance
    physics.forward()
    assert task.is_failure(physics) and task.success(physics) == 0.0
    physics.data.qpos[:] = q0
    physics.data.qpos[2] -= 0.5  # pelvis near the floor
    physics.forward()
    assert task.is_failure(physics)
    physics.data.qpos[:] = q0


def test_reference_state_initialisation_at_random_phase():
    from sms.envs.tasks import build_composer_env

    starts = []
    for seed in (0, 1):
        env = build_composer_env("walk", stage=2, body="myolegs", seed=seed)
        env.reset()
        task = env.task
        starts.append(task.reference_time)
        assert task.keypoint_error(env.physics) < 0.01  # it starts in the reference state
        env.close()
    assert starts[0] != starts[1]
    env = build_composer_env("walk", stage=1, body="myolegs", seed=3)
    env.reset()
    t0 = env.task.reference_time
    assert t0 < 0.05 * env.task.reference.duration
    env.step(np.zeros(env.physics.model.nu))
    assert env.task.reference_time == t0  # stage 1 holds the pose (playback 0)
    env.close()


# -------------------------------------------------- gait analysis, known answers
def test_heel_strikes_cycle_and_speed_on_synthetic_gait():
    dt, cycle, stance = 0.01, 1.1, 0.6
    t = np.arange(0, 5.0, dt)
    force = np.where(((t - 0.25) % cycle) < stance, 600.0, 0.0)
    force[t < 0.25] = 0.0
    force += 5.0 * np.sin(40 * t) ** 2  # noise below the threshold
    strikes = gait.heel_strikes(force, dt)
    np.testing.assert_allclose(strikes, 0.25 + cycle * np.arange(len(strikes)), atol=dt)
    assert len(strikes) == 5
    np.testing.assert_allclose(gait.gait_cycles(strikes), cycle, atol=dt)
    pos = np.column_stack([1.3 * t, 0.02 * np.sin(t), np.full_like(t, 0.9)])
    assert gait.walking_speed(pos, dt, strikes) == pytest.approx(1.3, rel=1e-3)
    # a bounce within a stance is one strike, not two
    bouncy = force.copy()
    bouncy[(t > 0.3) & (t < 0.33)] = 0.0
    assert len(gait.heel_strikes(bouncy, dt, min_interval=0.3)) == 5
    # kinematic fallback: the heel comes down at the same times
    heel = np.where(((t - 0.25) % cycle) < stance, 0.04, 0.15)
    heel[t < 0.25] = 0.15
    np.testing.assert_allclose(gait.heel_strikes_kinematic(heel, dt), strikes, atol=dt)


def test_cycle_normalise_and_rmse():
    dt = 0.01
    t = np.arange(0, 3.0, dt)
    sig = np.sin(2 * np.pi * t / 1.0)
    cyc = gait.cycle_normalise(sig, dt, np.array([0.0, 1.0, 2.0]), points=101)
    assert cyc.shape == (2, 101)
    np.testing.assert_allclose(cyc[0], np.sin(2 * np.pi * np.linspace(0, 1, 101)), atol=2e-3)
    assert gait.rmse_deg(np.zeros(4), np.full(4, np.radians(3.0))) == pytest.approx(3.0)


def test_emg_window_scoring_known_answers():
    pct = np.linspace(0, 100, 101)
    on = ((pct >= 20) & (pct <= 40)).astype(float)
    s = gait.emg_window_score(on, [[20, 40]])
    assert s == {"fraction_in_windows": 1.0, "onset_error": 0.0, "offset_error": 0.0}
    s = gait.emg_window_score(on, [[25, 45]])  # activation 5 % early
    assert s["onset_error"] == pytest.approx(5.0) and s["offset_error"] == pytest.approx(5.0)
    assert s["fraction_in_windows"] == pytest.approx(16 / 21)
    # a window that wraps through heel strike (gluteus maximus 96-100 and 0-14), activation 2 % late
    glut = ((pct <= 16) | (pct >= 98)).astype(float)
    s = gait.emg_window_score(glut, [[0, 14], [96, 100]])
    assert s["onset_error"] == pytest.approx(2.0) and s["offset_error"] == pytest.approx(2.0)
    # silent muscle: no burst, NaN errors; activation all outside: fraction 0
    assert np.isnan(gait.emg_window_score(np.zeros(101), [[20, 40]])["onset_error"])
    assert gait.emg_window_score(((pct > 60) & (pct < 80)).astype(float), [[20, 40]])["fraction_in_windows"] == 0.0


def test_normative_table_matches_published_windows():
    table = gait.normative()
    w = {k: v["windows"] for k, v in table["emg_windows"].items()}
    assert table["stance_phase_percent"] == 56.21
    assert w["medial_gastrocnemius"] == [[9, 54]] and w["soleus"] == [[7, 51]]
    assert w["tibialis_anterior"] == [[0, 13], [56, 100]] and w["rectus_femoris"] == [[0, 12], [48, 70], [93, 100]]
    assert w["biceps_femoris"] == [[0, 7], [83, 100]] and w["gluteus_maximus"] == [[0, 14], [96, 100]]
    assert len(w) == 8 and "Perry" in table["provenance"]["emg_citation"]
    knee = table["schwartz2008_free"]["knee"]
    assert len(knee["percent"]) == 51 and max(knee["upper"]) > 55  # swing knee flexion ~60 deg
    score = gait.band_score(0.5 * (np.array(knee["lower"]) + np.array(knee["upper"])), "knee")
    assert score["fraction_in_band"] == 1.0 and score["rmse_to_mean_deg"] < 1e-9


# --------------------------------------------------------- replay, CLI, training
def test_reference_replay_measures_the_clip(tmp_path):
    from sms.envs.reference import load_reference
    from sms.evaluation.replay import replay_reference

    ref = load_reference()
    out = replay_reference("walk", episodes=1, body="myolegs", duration=3.0, out_dir=tmp_path)
    m = out["task_metrics"]
    assert m["speed_m_s"]["mean"] == pytest.approx(ref.mean_speed, rel=0.01)
    assert m["cycle_s"]["mean"] == pytest.approx(ref.duration, rel=0.02)
    assert all(v["mean"] < 0.05 for v in m["joint_rmse_deg"].values()), m["joint_rmse_deg"]
    assert {"hip_flexion", "knee", "ankle", "pelvis_tilt", "pelvis_list"} <= set(m["joint_rmse_deg"])
    assert out["reward_terms"]["joint_pose"] == 1.0
    assert {Path(f).name for f in m["figures"]} == {"walk_joint_angles.png", "walk_emg.png", "walk_heatmaps.png",
                                                    "walk_spine_deep.png"}


def _run(args, cwd, timeout=600):
    # one torch thread: on a shared CPU more threads spin and make tiny updates many times slower
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_evaluate_reference_bad_input_exit_2(tmp_path):
    res = _run(["-m", "sms.evaluate", "+task=walk", "policy=dance"], cwd=tmp_path)
    assert res.returncode == 2 and "valid choices: trained, reference" in res.stderr
    assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1


TINY_WALK = [
    "+task=walk", "body=myolegs",
    "collector.init_random_frames=40", "collector.frames_per_batch=20",
    "optim.batch_size=16", "optim.utd_ratio=0.25", "replay_buffer.size=2000",
    "logger.log_interval=20", "logger.progress_bar=false", "checkpoint.interval=1000", "checkpoint.save_buffer=false",
    "model.actor.trunk_size=16", "model.critic.hidden_sizes=[16]", "model.encoder.hidden_sizes=[8]",
    "model.encoder.out_features=4", "collector.max_seconds=60",
    "curriculum.stages.0.advance.frames=60", "curriculum.stages.1.advance.frames=40",
    "curriculum.stages.2.advance.frames=40",
]


def test_train_runs_all_stages_then_evaluates(tmp_path, run_notebook):
    run = tmp_path / "run"
    res = _run(["-m", "sms.train", *TINY_WALK, f"run_dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    hist = json.loads((run / "history.json").read_text())
    assert {r["stage"] for r in hist} == {1.0, 2.0, 3.0}
    assert hist[-1]["updates"] > 0
    logged = {k for r in hist for k in r}
    assert {"reward_terms/keypoints", "reward_terms/joint_pose", "reward_terms/effort"} <= logged
    res = _run(["-m", "sms.evaluate", str(run), "episodes=1"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert "speed_m_s" in metrics["task_metrics"] and "joint_rmse_deg" in metrics["task_metrics"]
    assert (run / "walk_joint_angles.png").is_file() and (run / "episode.mp4").is_file()
    # the notebook shows the same results from the run directory
    run_notebook("walk", {"SMS_RUN_DIR": str(run), "SMS_EPISODES": "1", "SMS_OUT": str(tmp_path / "nb")})
    nb_metrics = json.loads((tmp_path / "nb" / "walk_metrics.json").read_text())
    assert nb_metrics["episodes"] == 1 and "knee" in nb_metrics["joint_rmse_deg"]
    assert (tmp_path / "nb" / "walk_emg.png").is_file()


def test_train_with_a_malformed_reference_exit_2(tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a reference")
    res = _run(["-m", "sms.train", "+task=walk", "body=myolegs", f"+task.options.reference={bad}",
                f"run_dir={tmp_path / 'r'}"], cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "Warning" not in ln]
    assert len(lines) == 1 and "junk.npz: not a reference .npz" in lines[0], res.stderr[-2000:]
    assert not (tmp_path / "r").exists()
