"""walk: rewards by construction, termination, initialisation, gait analysis on known signals, replay, training."""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sms.evaluation import gait
from sms.evaluation import walk as walk_eval

ROOT = Path(__file__).resolve().parent.parent


def _clip_stage(number: int = 2, **switches):
    """Stage ``number`` of walk tracking the clip from a random phase (stage 2 without its gait initiation)."""
    from sms.envs.tasks import resolve_stage

    st = resolve_stage("walk", number)
    off = {"gait_initiation": False, "static_activation": False, "postural_tone": False}
    return dataclasses.replace(st, switches={**st.switches, **off, **switches})


@pytest.fixture(scope="module")
def legs():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("walk", stage=_clip_stage(), body="myolegs", seed=0)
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
    # the whole body moved 5 cm forward: every keypoint is 5 cm off in the world (keypoint_frame 0), and
    # on the pose relative to the pelvis (stage 2's keypoint_frame 1)
    d = 0.05
    physics.data.qpos[0] += d
    assert c["keypoint_frame"] == 1
    assert _terms(task, physics)["keypoints"] == pytest.approx(base["keypoints"], abs=1e-9)
    c["keypoint_frame"] = 0.0
    try:
        t = _terms(task, physics)
    finally:
        c["keypoint_frame"] = 1.0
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
    over = task.constraints["max_keypoint_error"] + 0.05
    physics.data.qpos[2] += over  # every keypoint beyond the tolerance, above the reference's
    physics.forward()
    assert task.is_failure(physics) and task.success(physics) == 0.0
    physics.data.qpos[:] = q0
    physics.data.qpos[0] += over  # as far behind: stage 2 compares keypoints relative to the pelvis
    physics.forward()
    assert task.constraints["keypoint_frame"] == 1 and not task.is_failure(physics)
    physics.data.qpos[:] = q0
    physics.data.qpos[2] -= 0.5  # pelvis near the floor
    physics.forward()
    assert task.is_failure(physics)
    physics.data.qpos[:] = q0


def test_reference_state_initialisation_at_random_phase():
    from sms.envs.tasks import build_composer_env

    starts = []
    for seed in (0, 1):
        env = build_composer_env("walk", stage=3, body="myolegs", seed=seed)  # (stage 2 starts in the stance)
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
    assert s == {"fraction_in_windows": 1.0, "coverage": 21 / 101, "above_chance": 1.0, "onset_error": 0.0,
                 "offset_error": 0.0}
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


def test_emg_fraction_above_chance():
    pct = np.linspace(0, 100, 101)
    # activation everywhere but at the end of the cycle: 60 % inside windows that cover 60 % is chance
    spread = np.ones(101)
    spread[100] = 0.0
    s = gait.emg_window_score(spread, [[0, 59]])
    assert s["fraction_in_windows"] == pytest.approx(0.6) and s["coverage"] == pytest.approx(60 / 101)
    assert abs(s["above_chance"]) < 0.02
    # half of the activation in a window covering 21 % of the cycle, half outside
    half = (((pct >= 20) & (pct <= 40)) | ((pct >= 60) & (pct <= 80))).astype(float)
    s = gait.emg_window_score(half, [[20, 40]])
    c = 21 / 101
    assert s["fraction_in_windows"] == pytest.approx(0.5) and s["above_chance"] == pytest.approx((0.5 - c) / (1 - c))
    # activation that avoids the windows is below chance; windows that wrap through 100 % count once
    assert gait.emg_window_score(((pct > 60) & (pct < 80)).astype(float), [[20, 40]])["above_chance"] == \
        pytest.approx(-c / (1 - c))
    assert gait.emg_window_score(half, [[0, 14], [96, 100]])["coverage"] == pytest.approx(20 / 101)


def test_schwartz_speed_class_from_the_dimensionless_speed():
    assert set(gait.normative()["schwartz2008"]) == set(gait.SCHWARTZ2008_DIMENSIONLESS_SPEED)
    leg = 0.876  # sms_human: thigh 0.405 + shank 0.398 + ankle height 0.073 m
    assert gait.dimensionless_speed(1.22, leg) == pytest.approx(1.22 / np.sqrt(9.81 * leg))
    assert gait.speed_class(1.22, leg) == "free"  # the paper's subject: v* = 0.416
    assert gait.speed_class(0.98, leg) == "slow"  # the DeepMimic clip: v* = 0.334
    assert gait.speed_class(0.98, 0.50) == "free"  # the same speed on shorter legs is faster
    g_l = np.sqrt(9.81 * leg)
    for name, (_, mean, _, lo, hi) in gait.SCHWARTZ2008_DIMENSIONLESS_SPEED.items():
        # every class's mean and its trials' extremes fall in the class
        assert {gait.speed_class(v * g_l, leg) for v in (mean, lo, hi)} == {name}
    assert gait.speed_class(float("nan"), leg) == "very_slow"
    hip, knee, ankle = np.array([[0, 0, 0.95]]), np.array([[0, 0.3, 0.95]]), np.array([[0, 0.3, 0.55]])
    assert gait.leg_length(hip, knee, ankle) == pytest.approx(0.3 + 0.4 + 0.55)
    # the bands differ between classes: faster walking flexes the swing knee more
    bands = gait.normative()["schwartz2008"]
    assert max(bands["very_fast"]["knee"]["upper"]) > max(bands["very_slow"]["knee"]["upper"]) + 5
    with pytest.raises(ValueError, match="valid choices: very_slow, slow, free, fast, very_fast"):
        gait.band_score(np.zeros(51), "knee", "brisk")


def test_reference_heel_strike_phase_and_the_aligned_phase_fallback():
    from sms.envs.reference import Reference
    from sms.evaluation.walk_report import _cycle_profiles, reference_heel_strike_phase

    n, dt = 51, 0.02  # a 1 s cycle whose right heel comes down at 30 %
    phase = np.arange(n) / (n - 1)
    heel = np.where(np.abs(phase - 0.45) < 0.15, 0.0, 0.1)  # down from 30 % to 60 %
    kp = np.zeros((n, 1, 3))
    kp[:, 0, 2] = heel
    ref = Reference(dt=dt, joint_names=["q"], qpos=np.zeros((n, 1)), root_pos=np.zeros((n, 3)),
                    root_quat=np.tile([1.0, 0, 0, 0], (n, 1)), keypoint_names=["heel_r"], keypoints=kp)
    assert reference_heel_strike_phase(ref) == pytest.approx(0.30, abs=0.03)
    # an episode without two heel strikes: a pulse at 20 % of the cycle after the heel strike lands at 20 %
    ph = np.mod(np.arange(40) * 0.02, 1.0)
    signal = (np.abs(ph - 0.50) < 0.021).astype(float)[:, None]  # reference phase 0.5 = 20 % after the strike
    prof = _cycle_profiles(signal, 0.02, np.zeros(0), ph, strike_phase=0.30)
    centre = float(np.sum(np.arange(101) * prof[:, 0]) / np.sum(prof[:, 0]))
    assert centre == pytest.approx(20.0, abs=1.0)


def test_phase_fallback_matches_heel_strike_cycles_on_the_replayed_reference(legs):
    """A 1.1 s replay (one heel strike at most) gives the knee cycle of a 3 s replay (three strikes)."""
    from sms.evaluation.walk_report import _cycle_profiles, _cycles, _stack, reference_heel_strike_phase

    task, physics = legs.task, legs.physics
    dt = task.control_timestep
    ep = []
    for k in range(1, int(round(3.0 / dt)) + 1):
        task.replay_to(physics, 0.3 + k * dt)
        ep.append(walk_eval.record(task, physics))
    knee = list(task.walker.joints[i].name for i in range(len(task.walker.joints))).index("knee_angle_r")
    long_strikes, _ = _cycles(task, ep)
    assert len(long_strikes) >= 2
    q = _stack(ep, "qpos")[:, [knee]]
    by_strikes = _cycle_profiles(q, dt, long_strikes, np.zeros(len(ep)))
    short = ep[: int(round(1.1 / dt))]
    assert len(_cycles(task, short)[0]) < 2
    phase = np.array([r["phase"] for r in short])
    aligned = _cycle_profiles(q[: len(short)], dt, np.zeros(0), phase,
                              strike_phase=reference_heel_strike_phase(task.reference))
    unaligned = _cycle_profiles(q[: len(short)], dt, np.zeros(0), phase)  # phase 0 = the clip's first frame
    err = np.degrees(np.max(np.abs(aligned - by_strikes)))
    assert err < 5.0, err
    assert np.degrees(np.max(np.abs(unaligned - by_strikes))) > 4 * err


def test_reference_time_scale_changes_cycle_and_speed():
    from sms.envs.reference import ReferenceError, load_reference
    from sms.envs.tasks.walk import build

    ref = load_reference()
    fast = ref.time_scaled(1.22)
    assert fast.duration == pytest.approx(ref.duration / 1.22) and fast.mean_speed == pytest.approx(ref.mean_speed * 1.22)
    assert np.array_equal(fast.keypoints, ref.keypoints) and fast.provenance["time_scale"] == 1.22
    assert fast.frame(0.5).phase == pytest.approx(ref.frame(0.5 * 1.22).phase)
    with pytest.raises(ReferenceError, match="positive"):
        ref.time_scaled(0.0)
    task, _ = build(body="myolegs", cadence_scale=1.22)
    assert task.reference.duration == pytest.approx(1.2666 / 1.22, rel=1e-3)  # the paper's 1.04 s
    assert task.reference.mean_speed == pytest.approx(0.9786 * 1.22, rel=1e-3)
    for bad in (0, -1.0, 100.0, float("nan"), "fast", True):
        with pytest.raises(ValueError, match="cadence_scale must be a number in"):
            build(body="myolegs", cadence_scale=bad)


def test_normative_table_matches_published_windows():
    table = gait.normative()
    w = {k: v["windows"] for k, v in table["emg_windows"].items()}
    assert table["stance_phase_percent"] == 56.21
    assert w["medial_gastrocnemius"] == [[9, 54]] and w["soleus"] == [[7, 51]]
    assert w["tibialis_anterior"] == [[0, 13], [56, 100]] and w["rectus_femoris"] == [[0, 12], [48, 70], [93, 100]]
    assert w["biceps_femoris"] == [[0, 7], [83, 100]] and w["gluteus_maximus"] == [[0, 14], [96, 100]]
    assert len(w) == 8 and "Perry" in table["provenance"]["emg_citation"]
    knee = table["schwartz2008"]["free"]["knee"]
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
    assert m["reference"]["speed_m_s"] == pytest.approx(ref.mean_speed) and m["reference"]["cadence_scale"] == 1.0
    assert m["paper"] == {"speed_m_s": 1.22, "cycle_s": 1.04} and m["phase_fallback_episodes"] == 0
    assert m["schwartz2008_class"]["class"] == "slow"  # 0.98 m/s on 0.88 m legs: v / sqrt(g L) = 0.33
    assert m["schwartz2008_class"]["leg_length_m"] == pytest.approx(0.876, abs=0.01)
    assert set(m["schwartz2008"]) == {"pelvis_tilt", "pelvis_list", "hip_flexion", "knee", "ankle"}
    assert {"fraction_in_windows", "coverage", "above_chance"} <= set(m["emg"]["soleus"])
    assert all(v["mean"] < 0.05 for v in m["joint_rmse_deg"].values()), m["joint_rmse_deg"]
    assert {"hip_flexion", "knee", "ankle", "pelvis_tilt", "pelvis_list"} <= set(m["joint_rmse_deg"])
    assert out["reward_terms"]["joint_pose"] == 1.0
    assert {Path(f).name for f in m["figures"]} == {"walk_joint_angles.png", "walk_emg.png", "walk_heatmaps.png",
                                                    "walk_spine_deep.png"}


def test_reference_replay_at_the_papers_cadence(tmp_path):
    from sms.envs.reference import load_reference
    from sms.evaluation.replay import replay_reference

    ref = load_reference()
    out = replay_reference("walk", episodes=1, body="myolegs", duration=2.5, options={"cadence_scale": 1.22})
    m = out["task_metrics"]
    assert m["cycle_s"]["mean"] == pytest.approx(ref.duration / 1.22, rel=0.03)  # 1.04 s
    assert m["speed_m_s"]["mean"] == pytest.approx(ref.mean_speed * 1.22, rel=0.02)  # 1.19 m/s
    r = m["reference"]
    assert r["cadence_scale"] == 1.22 and r["cycle_s"] == pytest.approx(ref.duration / 1.22)
    assert r["clip_cycle_s"] == pytest.approx(ref.duration) and r["clip_speed_m_s"] == pytest.approx(ref.mean_speed)
    assert m["schwartz2008_class"]["class"] == "free"


def _run(args, cwd, timeout=600):
    # one torch thread: on a shared CPU more threads spin and make tiny updates many times slower
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_evaluate_reference_bad_input_exit_2(tmp_path):
    res = _run(["-m", "sms.evaluate", "+task=walk", "policy=dance"], cwd=tmp_path)
    assert res.returncode == 2 and "valid choices: trained, reference" in res.stderr
    assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1


def test_evaluate_reference_task_options(tmp_path):
    res = _run(["-m", "sms.evaluate", "+task=walk", "policy=reference", "+task.options.cadence_scale=0"], cwd=tmp_path)
    assert res.returncode == 2 and "cadence_scale must be a number in [0.25, 4.0]" in res.stderr, res.stderr[-2000:]
    assert len([ln for ln in res.stderr.splitlines() if ln.strip()]) == 1
    res = _run(["-m", "sms.evaluate", str(tmp_path), "+task.options.cadence_scale=1.22"], cwd=tmp_path)
    assert res.returncode == 2 and "apply to policy=reference only" in res.stderr, res.stderr[-2000:]


TINY_WALK = [
    "+task=walk", "body=myolegs",
    "collector.init_random_frames=40", "collector.frames_per_batch=20", "optim.actor_delay_frames=60",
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


@pytest.mark.parametrize("value", ["0", "-1", "50", "abc"])
def test_bad_cadence_scale_exit_2(tmp_path, value):
    res = _run(["-m", "sms.train", "+task=walk", "body=myolegs", f"+task.options.cadence_scale={value}",
                f"run_dir={tmp_path / 'r'}"], cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "Warning" not in ln]
    assert len(lines) == 1 and "cadence_scale must be a number in [0.25, 4.0]" in lines[0], res.stderr[-2000:]
    assert not (tmp_path / "r").exists()


def test_train_with_a_malformed_reference_exit_2(tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a reference")
    res = _run(["-m", "sms.train", "+task=walk", "body=myolegs", f"+task.options.reference={bad}",
                f"run_dir={tmp_path / 'r'}"], cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "Warning" not in ln]
    assert len(lines) == 1 and "junk.npz: not a reference .npz" in lines[0], res.stderr[-2000:]
    assert not (tmp_path / "r").exists()


# ------------------------------------------------ stage 1: quiet stance, static activation
def _stage1(**switches):
    from sms.envs.tasks import build_composer_env, resolve_stage

    st = resolve_stage("walk", 1)
    st = dataclasses.replace(st, switches={**st.switches, **switches})
    return build_composer_env("walk", stage=st, body="myolegs", seed=0)


def _steps_up(env, excitation) -> int:
    ts, n = env.reset(), 0
    a = excitation(env.physics)
    while not ts.last():
        ts = env.step(a)
        n += 1
    return n


def test_quiet_stance_is_the_reference_and_the_start():
    from sms.evaluation.walk_report import reference_summary

    env = _stage1()
    env.reset()
    task = env.task
    summary = reference_summary(task)  # what sms.evaluate reports: a still pose has no speed and no cycle
    assert summary["kind"] == "quiet stance" and summary["speed_m_s"] == 0.0 and np.isnan(summary["cycle_s"])
    assert task.switches == {"quiet_stance": True, "static_activation": True, "postural_tone": True,
                             "gait_initiation": False, "reference_in_world": False, "reference_activation": False,
                             "length_pd": False}  # stage 1 as configured
    stance, clip = task.reference, task.clip
    assert stance is not clip and stance.provenance["kind"] == "quiet stance"
    np.testing.assert_array_equal(stance.frame(0.0).keypoints, stance.frame(1.0).keypoints)  # one still pose
    assert np.abs(stance.frame(0.0).root_vel).max() == 0.0
    assert task.keypoint_error(env.physics) < 1e-6  # it starts in it
    # the stance is not a clip frame: the clip's start is 0.196 m away from it on average (measured)
    kp = task.keypoint_positions(env.physics)
    assert np.mean(np.linalg.norm(kp - clip.frame(0.0).keypoints[task.keypoint_reference_index], axis=1)) > 0.1
    env.close()
    env = _stage1(quiet_stance=False)
    env.reset()
    assert env.task.reference is env.task.clip
    clip = reference_summary(env.task)
    assert clip["kind"] == "clip" and clip["cycle_s"] == pytest.approx(env.task.clip.duration)
    env.close()


def test_static_activation_holds_the_quiet_stance_longer_than_no_activation():
    env = _stage1(postural_tone=False)
    env.reset()
    act0 = env.physics.data.act.copy()
    assert act0.max() > 0.05 and act0.max() <= 1.0 and act0.mean() < 0.5  # measured: mean 0.016, max 0.21
    held = _steps_up(env, lambda ph: ph.data.act.copy())  # keep exciting each muscle at its initial activation
    zero_act = _stage1(static_activation=False, postural_tone=False)
    zero_act.reset()
    assert np.all(zero_act.physics.data.act == 0.0)
    limp = _steps_up(zero_act, lambda ph: np.zeros(ph.model.nu))
    # measured on myolegs: 138 steps (2.8 s) held against 20 limp
    assert held >= 3 * limp, (held, limp)
    env.close()
    zero_act.close()


def test_postural_tone_adds_the_static_activation_to_the_excitation():
    env = _stage1()  # stage 1: static start and postural tone
    env.reset()
    task, physics = env.task, env.physics
    tone = task.tone
    np.testing.assert_allclose(tone, physics.data.act)  # the tone is the start's activation
    env.step(np.full(physics.model.nu, 0.1))
    np.testing.assert_allclose(physics.data.ctrl, np.clip(0.1 + tone, 0.0, 1.0))  # added, then clipped
    toned = _steps_up(env, lambda ph: np.zeros(ph.model.nu))  # exciting nothing holds the stance
    plain = _stage1(postural_tone=False)
    plain.reset()
    assert plain.task.tone is None
    without = _steps_up(plain, lambda ph: np.zeros(ph.model.nu))
    assert toned >= 3 * without, (toned, without)  # measured: 138 against 25 steps
    env.close()
    plain.close()


def test_keypoint_frame_pelvis_judges_the_pose_not_the_lag():
    """Stage 2 (``keypoint_frame`` 1): a body on the reference's pose but 0.4 m behind it is 0.4 m off in the
    world and on the pose relative to its pelvis: the keypoint term, the tracking failure, success and the
    reference observation read the pelvis-relative errors; ``keypoint_frame`` 0 (stage 3) the world's."""
    from sms.envs.tasks import build_composer_env, resolve_stage

    st = resolve_stage("walk", 2)
    assert st.constraints["keypoint_frame"] == 1
    env = build_composer_env("walk", stage=st, body="myolegs", seed=0)
    env.reset()
    task, physics = env.task, env.physics
    task.replay_to(physics, task.reference_time)
    on = task.reward_inputs(physics)
    obs_on = task._reference_obs(physics)
    assert on["keypoint_mean"] < 0.01 and on["keypoint_mean_local"] < 0.01  # (the replay's IK residual)
    physics.data.qpos[0] -= 0.4  # the same pose, 0.4 m behind (the body faces +x)
    physics.forward()
    lag = task.reward_inputs(physics)
    np.testing.assert_allclose(lag["keypoint_mean"], 0.4, atol=0.01)
    np.testing.assert_allclose(lag["keypoint_mean_local"], on["keypoint_mean_local"], atol=1e-9)
    np.testing.assert_allclose(task._reference_obs(physics), obs_on, atol=1e-9)  # the observation ignores the lag
    x = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in lag.items()}
    kernel, p = task.kernel, dict(task.constraints)
    assert kernel.failure_reasons(x, p)["tracking"] == np.array([False])
    assert float(kernel.success(x, p)) == 1.0 and float(kernel.reward_terms(x, p)["keypoints"]) > 0.99
    world = {**p, "keypoint_frame": 0.0}
    assert kernel.failure_reasons(x, world)["tracking"] == np.array([True])  # 0.4 > max_keypoint_error 0.30
    assert float(kernel.success(x, world)) == 0.0 and float(kernel.reward_terms(x, world)["keypoints"]) < 0.01
    with pytest.raises(ValueError, match="keypoint_frame of task walk must be 0 \\(world\\) or 1"):
        task.apply_stage({}, {"keypoint_frame": 0.5})
    # the reference_in_world switch: the observation shows the lag (0.4 m in every keypoint's x), the reward does not
    task.apply_stage({}, {}, {"reference_in_world": True})
    seen = task._reference_obs(physics).reshape(-1, 3) - obs_on.reshape(-1, 3)
    np.testing.assert_allclose(seen[:, 0], 0.4, atol=1e-6)
    np.testing.assert_allclose(seen[:, 1:], 0.0, atol=1e-6)
    assert task.reward_inputs(physics)["keypoint_mean_local"] == pytest.approx(float(lag["keypoint_mean_local"]))
    env.close()


def test_max_root_error_and_root_position_tie_the_pelvis_to_the_reference_in_the_world():
    """A body on the reference's pose but 0.6 m behind it: ``root_offset`` is (0.6, 0) in the world; with
    ``max_root_error`` 0.5 the episode fails by ``lag`` (not by ``tracking``, judged relative to the pelvis), with
    the default inf it does not; ``root_position`` is exp(-0.36 / root_scale^2) and weighs 0 in every stage that
    does not weigh it (so older stages keep their returns); bad values are one error."""
    from sms.envs.tasks import build_composer_env, resolve_stage

    st = resolve_stage("walk", 2)
    env = build_composer_env("walk", stage=st, body="myolegs", seed=0)
    env.reset()
    task, physics = env.task, env.physics
    assert task.reward_weights["root_position"] == 0.0 and task.constraints["max_root_error"] == float("inf")
    task.replay_to(physics, task.reference_time)
    np.testing.assert_allclose(task.reward_inputs(physics)["root_offset"], 0.0, atol=0.01)
    physics.data.qpos[0] -= 0.6  # the body faces +x: 0.6 m behind
    physics.forward()
    x = {k: np.atleast_1d(np.asarray(v, dtype=float)) for k, v in task.reward_inputs(physics).items()}
    np.testing.assert_allclose(x["root_offset"], [0.6, 0.0], atol=0.01)
    kernel, p = task.kernel, dict(task.constraints)
    reasons = kernel.failure_reasons(x, p)
    assert not reasons["lag"].any() and not reasons["tracking"].any()
    tight = {**p, "max_root_error": 0.5}
    assert kernel.failure_reasons(x, tight)["lag"].all() and kernel.failed(x, tight).all()
    assert not kernel.failure_reasons(x, {**p, "max_root_error": 0.7})["lag"].any()
    np.testing.assert_allclose(kernel.reward_terms(x, p)["root_position"], np.exp(-0.36 / 0.25), rtol=0.05)
    np.testing.assert_allclose(kernel.reward_terms(x, {**p, "root_scale": 1.0})["root_position"], np.exp(-0.36),
                               rtol=0.05)
    # the weight: 0 unless the stage names it, then the stage's
    assert float(kernel.reward(x, p, task.reward_weights)) == pytest.approx(
        float(kernel.reward(x, p, {**task.reward_weights, "root_position": 0.0})))
    task.apply_stage({"root_position": 2.0}, {"max_root_error": 0.5})
    assert task.reward_weights["root_position"] == 2.0 and task.constraints["max_root_error"] == 0.5
    for bad, match in (({"max_root_error": 0.0}, "max_root_error"), ({"root_scale": -1.0}, "root_scale")):
        with pytest.raises(ValueError, match=match):
            task.apply_stage({}, bad)
    env.close()


def test_gait_initiation_starts_in_the_stance_still_and_walks_into_the_clip():
    """Stage 2 (``gait_initiation``): every episode starts in the quiet stance, still, at reference time 0
    (whatever the seed), with the stance's activation and tone; the reference then walks into the clip, its
    keypoints where the body puts them in its pose (a replay tracks it exactly, mid-blend too).  Exciting
    nothing holds on longer than from the clip's moving start."""
    from sms.envs.tasks import build_composer_env, resolve_stage

    st = resolve_stage("walk", 2)
    assert st.switches == {"gait_initiation": True, "static_activation": True, "postural_tone": True}
    for seed in (0, 1):
        env = build_composer_env("walk", stage=2, body="myolegs", seed=seed)
        env.reset()
        task, physics = env.task, env.physics
        ref = task.reference
        assert ref.provenance["kind"] == "gait initiation" and task.reference_time == 0.0
        assert task.keypoint_error(physics) < 1e-9 and np.abs(physics.data.qvel).max() < 0.1
        np.testing.assert_allclose(task.tone, physics.data.act)  # the stance's static activation, as a tone
        assert np.linalg.norm(ref.frame(0.0).root_vel[:2]) < 0.01
        assert np.linalg.norm(ref.frame(2.0).root_vel[:2]) == pytest.approx(task.clip.mean_speed, rel=0.3)
        if seed == 0:
            env.close()
    from sms.evaluation.walk_report import reference_summary

    summary = reference_summary(task)  # what sms.evaluate reports: the clip's cycle, not the 31 s of frames
    assert summary["kind"] == "gait initiation" and summary["initiation_s"] == 1.0
    assert summary["cycle_s"] == pytest.approx(task.clip.duration) and summary["speed_m_s"] == task.clip.mean_speed
    task.replay_to(physics, 0.5)  # mid-blend (between frames: 5 um; blended keypoint positions were 1.8 cm off)
    assert task.keypoint_error(physics) < 1e-4
    task.replay_to(physics, 0.0)
    walked = _steps_up(env, lambda ph: np.zeros(ph.model.nu))
    moving = build_composer_env("walk", stage=_clip_stage(), body="myolegs", seed=0)
    moving.reset()
    from_clip = _steps_up(moving, lambda ph: np.zeros(ph.model.nu))
    assert walked >= 3 * from_clip, (walked, from_clip)  # measured on myolegs: 124 against 15 steps
    moving.close()
    # initiation_time sets how fast it speeds up; bad values and both stance switches are one clear error
    half = task.reference.frame(0.5).root_vel[:2]
    task.apply_stage(st.reward_weights, {**st.constraints, "initiation_time": 0.5}, st.switches)
    assert np.linalg.norm(task.reference.frame(0.5).root_vel[:2]) > 2 * np.linalg.norm(half)
    with pytest.raises(ValueError, match="initiation_phase of task walk must be in \\[0, 1\\)"):
        task.apply_stage({}, {"initiation_phase": 1.0}, st.switches)
    with pytest.raises(ValueError, match="quiet_stance and gait_initiation of task walk exclude each other"):
        task.apply_stage({}, {}, {"quiet_stance": True, "gait_initiation": True})
    assert task.constraints["initiation_phase"] == 0.2 and not task.switches["quiet_stance"]  # (left as it was)
    env.close()


def test_reference_activation_starts_the_clip_grounded_with_the_inverse_dynamics_activation():
    """``reference_activation``: a start from the clip at a random phase is lowered onto the floor (the clip's
    poses float ~1.2 cm above it on myolegs) and its activation is solved against the reference's velocities and
    acceleration, not at rest (the tone stays the one at rest); without static_activation it would do nothing
    and is refused."""
    from sms.envs.body.statics import inverse_dynamics_activations
    from sms.envs.tasks import build_composer_env

    envs = {}
    for name, extra in (("rest", {}), ("reference", {"reference_activation": True})):
        env = build_composer_env("walk", stage=_clip_stage(static_activation=True, postural_tone=True, **extra),
                                 body="myolegs", seed=0)
        env.reset()
        envs[name] = env
    rest, ref = envs["rest"], envs["reference"]
    assert rest.task.reference_time == ref.task.reference_time  # the same phase
    assert rest.physics.data.ncon == 0 and ref.physics.data.ncon > 0  # grounded
    assert ref.task.keypoint_error(ref.physics) < 0.02
    lowered = rest.physics.bind(rest.task.pelvis_body).xpos[2] - ref.physics.bind(ref.task.pelvis_body).xpos[2]
    assert 0.002 < lowered < 0.03
    act_rest, act_ref = rest.physics.data.act.copy(), ref.physics.data.act.copy()
    assert np.abs(act_ref - act_rest).max() > 0.05
    np.testing.assert_allclose(rest.task.tone, act_rest)  # the tone is the activation at rest in both
    from sms.envs.body.statics import static_activations

    saved = ref.physics.data.act.copy()
    ref.physics.data.act[:] = 0.0
    np.testing.assert_allclose(ref.task.tone, static_activations(ref.physics.model.ptr, ref.physics.data.ptr).activation)
    ref.physics.data.act[:] = saved
    # the start's activation is the inverse-dynamics solution at the start state
    task, physics = ref.task, ref.physics
    state = physics.data.qpos.copy(), physics.data.qvel.copy()
    qacc = task.reference_acceleration(physics, task.reference_time)
    physics.data.qpos[:], physics.data.qvel[:] = state
    physics.data.act[:] = 0.0
    physics.forward()
    solved = inverse_dynamics_activations(physics.model.ptr, physics.data.ptr, qacc).activation
    np.testing.assert_allclose(act_ref, solved, atol=1e-6)
    with pytest.raises(ValueError, match="reference_activation of task walk .* needs static_activation on"):
        task.apply_stage({}, {}, {"static_activation": False})
    assert task.switches["static_activation"]  # (left as it was)
    for env in envs.values():
        env.close()


def test_evaluate_says_how_each_episode_ended():
    """``endings`` of ``sms.evaluate``: the body at rest on stage 2 (the reference walks away) ends by one of walk's
    failure reasons, named as the training's ``episode_end/*`` names it; a time limit is ``time_limit``."""
    import torch

    from sms.envs.torchrl import ACTION_KEY, make_env
    from sms.evaluate import evaluate

    env = make_env("walk", stage=2, body="myolegs", seed=0)
    try:
        def rest(td):
            return td.set(ACTION_KEY, torch.zeros(*td.batch_size, env.n_units))

        reasons = set(env.task.kernel.failure_reasons(
            {k: torch.zeros(1, n, dtype=torch.float64) for k, n in env.task.kernel.inputs().items()},
            env.task.constraints))
        result = evaluate(rest, env, episodes=1)
        assert sum(result["endings"].values()) == 1 and set(result["endings"]) <= reasons, result["endings"]
    finally:
        env.close()
    short = make_env("walk", stage=1, body="myolegs", seed=0, time_limit=0.1)
    try:
        assert evaluate(lambda td: td.set(ACTION_KEY, torch.zeros(*td.batch_size, short.n_units)), short,
                        episodes=1)["endings"] == {"time_limit": 1}
    finally:
        short.close()
