"""Bicycling: the bicycle's kinematics, the pedalling reference, the bike task's rewards and training."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from dm_control import mjcf

from sms.envs.arenas import FloorArena
from sms.envs.props.bicycle import Bicycle, BicycleGeometry
from sms.envs.reference.pedalling import PedallingConfig, two_link_knee
from sms.evaluation import bike as bike_eval


def _bike(mode="road", **kwargs):
    arena = FloorArena()
    bike = Bicycle(mode=mode, **kwargs)
    arena.attach(bike)
    return bike, mjcf.Physics.from_mjcf_model(arena.mjcf_model)


def _drive(bike, physics, crank_torque, pedal_torque=0.0, until=2 * math.pi, max_steps=20000):
    """Apply torques until the crank has turned ``until`` rad; returns the pedal pitch extremes."""
    crank = int(physics.bind(bike.crank_joint).dofadr)
    pedals = [int(physics.bind(j).dofadr) for j in bike.pedal_joints.values()]
    lo, hi = np.inf, -np.inf
    for _ in range(max_steps):
        if bike.crank_angle(physics) >= until:
            break
        physics.data.qfrc_applied[crank] = crank_torque
        sign = 1.0 if math.sin(4 * physics.data.time) > 0 else -1.0
        physics.data.qfrc_applied[pedals] = sign * pedal_torque
        physics.step()
        pitches = [bike.pedal_pitch(physics, s) for s in ("r", "l")]
        lo, hi = min(lo, *pitches), max(hi, *pitches)
    else:
        raise AssertionError("the crank did not turn")
    return lo, hi


@pytest.mark.parametrize("geometry", [BicycleGeometry(), BicycleGeometry(sprocket_teeth=20, wheel_radius=0.33),
                                      BicycleGeometry(crank_length=0.1593)])  # the crank fitted to myo-sim's legs
def test_one_crank_revolution_moves_gear_ratio_times_wheel_circumference(geometry):
    bike, physics = _bike(geometry=geometry)
    _drive(bike, physics, crank_torque=25.0)
    turned = bike.crank_angle(physics) / (2 * math.pi)
    expected = geometry.chainring_teeth / geometry.sprocket_teeth * 2 * math.pi * geometry.wheel_radius
    assert bike.distance(physics) / turned == pytest.approx(expected, rel=2e-3)
    # the frame slid (no roll, no pitch): the wheel turned by the gear ratio and rolled
    assert bike.frame_position(physics)[0] == pytest.approx(bike.distance(physics), abs=1e-9)
    rear = float(np.ravel(physics.bind(bike.wheel_joints["rear_wheel"]).qpos)[0])
    assert rear == pytest.approx(geometry.gear_ratio * bike.crank_angle(physics), rel=2e-3)
    np.testing.assert_allclose(physics.bind(bike.frame).xquat, [1, 0, 0, 0], atol=1e-12)


def test_default_geometry_is_a_road_bicycle():
    g = BicycleGeometry()
    assert 0.17 <= g.crank_length <= 0.175
    assert g.wheel_circumference == pytest.approx(2.11, abs=0.01)  # 700x25C
    assert g.development == pytest.approx(2.75 * 2.111, abs=0.01)


def test_trainer_keeps_the_frame_and_resistance_slows_the_crank():
    speeds = []
    for resistance in (0.2, 1.0):
        bike, physics = _bike(mode="trainer", resistance=resistance)
        assert bike.slide_joint is None
        for _ in range(1000):  # 2 s of a constant 20 N m on the crank
            physics.data.qfrc_applied[int(physics.bind(bike.crank_joint).dofadr)] = 20.0
            physics.step()
        speeds.append(bike.crank_velocity(physics))
        np.testing.assert_allclose(bike.frame_position(physics), [0, 0, 0], atol=1e-12)
        assert bike.distance(physics) == pytest.approx(
            bike.geometry.wheel_radius * bike.geometry.gear_ratio * bike.crank_angle(physics), rel=2e-3)
    assert speeds[0] > 1.5 * speeds[1] > 0


def test_pedals_keep_their_orientation_limits():
    geometry = BicycleGeometry()
    bike, physics = _bike(geometry=geometry)
    lo, hi = _drive(bike, physics, crank_torque=25.0, pedal_torque=3.0)
    limit_lo, limit_hi = (math.radians(v) for v in geometry.pedal_limits)
    tol = math.radians(4.0)  # limits are soft constraints
    assert limit_lo - tol <= lo and hi <= limit_hi + tol
    # the torques did push the pedals against both stops (the limits, not luck, held them)
    assert lo < limit_lo + tol and hi > limit_hi - tol
    # relative to its crank arm the pedal spun freely, as a real pedal does
    rel = float(np.ravel(physics.bind(bike.pedal_joints["r"]).qpos)[0])
    assert abs(rel) > math.pi


def test_bad_bicycle_options_name_the_choices():
    with pytest.raises(ValueError, match="valid choices: road, trainer"):
        Bicycle(mode="tandem")
    with pytest.raises(ValueError, match="crank_length"):
        Bicycle(geometry=BicycleGeometry(crank_length=0.5))
    with pytest.raises(ValueError, match="cadence"):
        PedallingConfig(cadence=400).validate()


def test_two_link_knee_keeps_the_links_and_bends_forward():
    hip, ankle = np.array([0.0, 0.9]), np.array([0.15, 0.25])
    knee, flexion = two_link_knee(hip, ankle, 0.42, 0.41)
    assert np.linalg.norm(knee - hip) == pytest.approx(0.42)
    assert np.linalg.norm(ankle - knee) == pytest.approx(0.41)
    assert knee[0] > hip[0] + 0.05  # in front
    r = np.linalg.norm(ankle - hip)
    assert math.cos(math.pi - flexion) == pytest.approx((0.42**2 + 0.41**2 - r**2) / (2 * 0.42 * 0.41))
    with pytest.raises(ValueError, match="out of reach"):
        two_link_knee(hip, np.array([0.0, -0.5]), 0.42, 0.41)


# ------------------------------------------------------------------ the task
@pytest.fixture(scope="module")
def bike_env():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("bike", stage=2, seed=0)
    env.reset()
    yield env
    env.close()


def test_reference_joint_ranges_match_the_literature(bike_env):
    ref = bike_env.task.reference
    for side in ("r", "l"):
        r = ref.ranges(side)
        # the saddle is fitted to the most extended knee of the cycle (3D bike-fit norm 32-42 deg, Sensors 2021)
        assert ref.config.knee_extension == 40.0 and 39.8 <= r["knee_min"] <= 40.5, r
        assert 20.0 <= r["ankle_range"] <= 30.0, r
        # the pedals stay inside the bicycle's pedal stops
        lo, hi = (math.radians(v) for v in bike_env.task.bicycle.geometry.pedal_limits)
        assert lo <= ref.pedal_pitch.min() and ref.pedal_pitch.max() <= hi


@pytest.fixture(scope="module")
def human_env():
    """``sms_human`` on the bike at full cadence (the last stage: hands and feet held by contact only)."""
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("bike", stage=3, body="sms_human", seed=0)
    env.reset()
    yield env
    env.close()


@pytest.mark.parametrize("body", ["myofullbody", "sms_human"])
def test_reference_knee_and_hip_ranges_match_the_literature(body, request):
    """Fitted to the body (crank from the legs, saddle from the most extended knee), the reference's
    ranges fall in the literature bands (DATA.md): knee 70-75, hip 40-45, ankle 20-30 deg."""
    env = request.getfixturevalue("bike_env" if body == "myofullbody" else "human_env")
    ref = env.task.reference
    for side in ("r", "l"):
        r = ref.ranges(side)
        assert 70.0 <= r["knee_range"] <= 75.0, r
        assert 40.0 <= r["hip_range"] <= 45.0, r
        assert 20.0 <= r["ankle_range"] <= 30.0, r


def test_bicycle_is_fitted_to_the_legs(bike_env):
    from sms.envs.reference.pedalling import LegLengths, crank_length_martin, crank_length_too_williams, leg_lengths

    task, physics = bike_env.task, bike_env.physics
    m, d = physics.model.ptr, physics.data.ptr
    legs = leg_lengths(m, "walker/")
    # the leg from the compiled body's joint centres: HJC-KJC-AJC, and the ankle over the sole
    assert legs.thigh == pytest.approx(0.407, abs=0.002) and legs.shank == pytest.approx(0.398, abs=0.002)
    assert legs.total == pytest.approx(legs.thigh + legs.shank + legs.ankle_height)
    # Too & Williams (2018): CAL = 238 - 0.25 TotLeg + 0.3 LowLeg (mm)
    assert crank_length_too_williams(LegLengths(0.45, 0.40, 0.05)) == pytest.approx(0.238 - 0.225 + 0.135)
    assert crank_length_martin(LegLengths(0.45, 0.40, 0.05)) == pytest.approx(0.205 * 0.9)
    fit = task.fit
    assert fit["crank_length"] == pytest.approx(crank_length_too_williams(legs)) == task.bicycle.geometry.crank_length
    assert 0.155 <= fit["crank_length"] <= 0.165 and fit["crank_length_martin"] > fit["crank_length"]
    # the prop's crank carries the fit: each pedal spindle is a crank length from the axle
    for side, sz in (("r", 1.0), ("l", -1.0)):
        assert physics.bind(task.bicycle.pedals[side]).pos[2] == pytest.approx(sz * fit["crank_length"])
    # the saddle: the most extended knee of the reference is the fit's 40 deg
    assert fit["knee_extension"] == pytest.approx(40.0, abs=0.5)
    assert fit["saddle_height"] == pytest.approx(task.reference.saddle_height)
    saddle = physics.bind(task.bicycle.saddle).xpos - physics.bind(task.bicycle.frame).xpos
    bb = task.bicycle.bb_position
    assert math.hypot(saddle[0] - bb[0], saddle[2] - bb[2]) == pytest.approx(fit["saddle_height"], abs=1e-6)


def test_crank_length_and_saddle_height_options_override_the_fit():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("bike", stage=1, seed=0, crank_length=0.17, saddle_height=0.68)
    try:
        task = env.task
        assert task.bicycle.geometry.crank_length == 0.17 == task.reference.config.crank_length
        assert task.fit["crank_length_source"] == "task.options.crank_length"
        assert task.fit["saddle_height_source"] == "task.options.saddle_height"
        assert task.reference.saddle_height == pytest.approx(0.68, abs=1e-6)
        toe = task.reference.keypoints[:, task.reference.keypoint_names.index("toe_r")]
        assert np.ptp(toe[:, 2]) == pytest.approx(2 * 0.17, abs=0.04)
        # a taller rider's bicycle (longer crank, higher saddle): the knee extends further and its range
        # leaves the literature's band, as the fixed 172.5 mm crank did on these legs
        r = task.reference.ranges("r")
        assert r["knee_min"] < 30.0 and r["knee_range"] > 80.0, r
    finally:
        env.close()


@pytest.mark.parametrize("options,match", [
    ({"crank_length": 0.5}, r"task.options.crank_length must be a number in \[0.1, 0.2\] m"),
    ({"crank_length": "long"}, r"task.options.crank_length must be a number"),
    ({"saddle_height": 2.0}, r"task.options.saddle_height must be a number in \[0.5, 1.0\] m"),
    ({"bicycle": {"crank_length": 0.17}}, r"task.options.bicycle.crank_length is not an option: set "
                                          r"task.options.crank_length"),
])
def test_bad_bike_fit_options_name_the_valid_range(options, match):
    from sms.envs.tasks.bike import build

    with pytest.raises(ValueError, match=match):
        build("myofullbody", **options)


@pytest.mark.parametrize("argv", [["-m", "sms.train", "+task=bike", "+task.options.crank_length=0.5"],
                                  ["-m", "sms.evaluate", "+task=bike", "policy=reference",
                                   "+task.options.saddle_height=2.0"]])
def test_bad_bike_fit_options_exit_2_with_one_line(argv, tmp_path):
    res = subprocess.run([sys.executable, *argv], cwd=tmp_path, capture_output=True, text=True,
                         env=dict(os.environ, MUJOCO_GL="egl"), timeout=600)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and ("crank_length" in lines[0] or "saddle_height" in lines[0]), res.stderr
    assert not any(tmp_path.iterdir())  # nothing half-written


def test_reference_is_a_pedalling_cycle(bike_env):
    task = bike_env.task
    ref = task.reference
    g = task.bicycle.geometry
    # the ball of each foot runs round the crank circle: the toe keypoint's path spans ~2 crank lengths
    toe = ref.keypoints[:, ref.keypoint_names.index("toe_r")]
    assert np.ptp(toe[:, 2]) == pytest.approx(2 * g.crank_length, abs=0.04)
    # the upper body is steady: its keypoints do not move over the cycle
    upper = ref.keypoint_index(ref.upper_body_keypoints())
    assert np.ptp(ref.keypoints[:, upper], axis=0).max() < 1e-9
    assert set(ref.lower_limb_keypoints()) >= {"hip_r", "knee_r", "ankle_r", "toe_l"}
    # the cadence sets the clock: 75 rpm is a turn in 0.8 s
    assert ref.phase_at(0.8) == pytest.approx(2 * math.pi * PedallingConfig(cadence=75).cadence / 75)


def test_reward_by_construction_on_the_reference(bike_env):
    task, physics = bike_env.task, bike_env.physics
    ref = task.reference
    w = task.target_omega
    assert w == pytest.approx(40 * 2 * math.pi / 60)  # stage 2: slow pedalling
    for k in (0, 7, 30):  # frames of the reference: reached exactly after t seconds
        t = ((ref.crank[k] - task.reference_crank(physics, 0.0)) % (2 * math.pi)) / w
        task.pose_on_reference(physics, t)
        assert task.reference_crank(physics) % (2 * math.pi) == pytest.approx(ref.crank[k], abs=1e-9)
        reward = task.get_reward(physics)
        terms = task.last_terms
        assert terms["tracking"] == pytest.approx(1.0, abs=1e-9)
        assert task.tracking_error(physics) < 1e-6
        assert terms["upper_body"] == pytest.approx(1.0, abs=1e-9)
        assert terms["cadence"] == pytest.approx(1.0, abs=1e-9)
        assert terms["hands"] > 0.9999
        assert terms["effort"] == 0.0
        assert reward == pytest.approx(sum(task.reward_weights[n] * v for n, v in terms.items()))
        # the body moves with the reference at the stage's cadence: knee speed = d(knee)/d(crank) x omega
        knee = physics.model.name2id("walker/knee_angle_r", "joint")
        col = ref.joint_names.index("walker/knee_angle_r")
        dk = (ref.qpos[(k + 1) % ref.n, col] - ref.qpos[k - 1, col]) / (2 * 2 * math.pi / ref.n)
        assert physics.data.qvel[physics.model.jnt_dofadr[knee]] == pytest.approx(dk * w, rel=1e-6, abs=1e-9)
    # off the reference (knee bent 0.3 rad more), the tracking reward drops
    knee = physics.model.name2id("walker/knee_angle_r", "joint")
    physics.data.qpos[physics.model.jnt_qposadr[knee]] += 0.3
    physics.forward()
    task.get_reward(physics)
    assert task.last_terms["tracking"] < 0.99
    assert task.tracking_error(physics) > 0.05


def test_welds_hold_the_rider_and_stages_relax_them(bike_env):
    task, physics = bike_env.task, bike_env.physics
    bike_env.reset()
    for name in ("saddle_weld", "hand_weld", "foot_weld"):
        for weld in task.welds[name]:
            assert physics.data.eq_active[int(physics.bind(weld).element_id)]
    # the welds hold the pose they were fitted in: no residual beyond the reference's interpolation
    eq_rows = physics.data.efc_type == 0
    weld_ids = {int(physics.bind(w).element_id) for ws in task.welds.values() for w in ws}
    rows = [i for i in np.where(eq_rows)[0] if physics.data.efc_id[i] in weld_ids]
    assert rows and np.abs(physics.data.efc_pos[rows]).max() < 2e-3
    # the last stage drops the feet's weld: they press on the pedals by contact
    task.apply_stage({}, {}, {"foot_weld": False})
    bike_env.reset()
    for weld in task.welds["foot_weld"]:
        assert not physics.data.eq_active[int(physics.bind(weld).element_id)]
    pedal_geoms = {int(physics.bind(g).element_id) for g in task.bicycle.pedal_geoms.values()}
    touching = {int(c.geom1) for c in physics.data.contact} | {int(c.geom2) for c in physics.data.contact}
    assert pedal_geoms <= touching
    task.apply_stage({}, {}, {"foot_weld": True})


def test_static_activation_holds_the_seated_start_longer_than_no_activation(bike_env):
    """Stage 1's conditions (cadence 0, every weld): the start pose's static activations, kept as the
    excitation, hold the rider on the reference several times longer than zero activation."""
    task, physics = bike_env.task, bike_env.physics
    cadence = task.constraints["cadence"]

    def steps_up(static: bool) -> tuple[int, np.ndarray]:
        task.apply_stage({}, {"cadence": 0.0}, {"static_activation": static, "postural_tone": False})
        ts, n = bike_env.reset(), 0
        act0 = physics.data.act.copy()
        while not ts.last() and n < 100:
            ts = bike_env.step(act0)
            n += 1
        return n, act0

    try:
        held, act = steps_up(True)
        limp, zero = steps_up(False)
    finally:
        task.apply_stage({}, {"cadence": cadence}, {"static_activation": True, "postural_tone": True})
    assert np.all(zero == 0.0) and act.max() > 0.05
    # measured on myofullbody (seeds of three resets): 110-201 steps held against 21 limp
    assert held >= 3 * limp, (held, limp)


def test_switches_are_booleans_in_their_own_group(bike_env):
    """A weld is a switch: given as a number, as a constraint, or unknown, it is refused with the fix."""
    from sms.curricula import Stage

    task = bike_env.task
    with pytest.raises(ValueError, match=r"\['hand_weld'\] of task Bike is a switch \(true or false\)"):
        task.apply_stage({}, {"hand_weld": 0.0})
    with pytest.raises(ValueError, match=r"\['cadence'\] of task Bike is a constraint"):
        task.apply_stage({}, {}, {"cadence": True})
    with pytest.raises(ValueError, match=r"must be true or false"):
        task.apply_stage({}, {}, {"hand_weld": 1})
    with pytest.raises(ValueError, match=r"unknown switch\(es\) \['hand_wled'\].*valid choices: foot_weld, hand_weld"):
        task.apply_stage({}, {}, {"hand_wled": False})
    with pytest.raises(ValueError, match=r"stage 'x': switch\(es\) \{'hand_weld': 0\} must be true or false"):
        Stage.from_dict({"name": "x", "switches": {"hand_weld": 0}})
    assert task.switches["hand_weld"] is True and "hand_weld" not in task.constraints


def test_last_stage_holds_the_grips_by_contact_and_the_hands_term_can_err(human_env):
    from sms.curricula import load_curriculum

    stages = load_curriculum("bike").stages
    assert [s.switches["hand_weld"] for s in stages] == [True, True, False]  # the last stage: no hand welds
    assert stages[-1].switches["foot_weld"] is False
    task, physics = human_env.task, human_env.physics
    human_env.reset()
    for name in ("hand_weld", "foot_weld"):
        for weld in task.welds[name]:
            assert not physics.data.eq_active[int(physics.bind(weld).element_id)]
    task.pose_on_reference(physics, 0.0)
    grips = {int(physics.bind(g).element_id): s for s, g in task.bicycle.grip_geoms.items()}
    hand = {s: task.walker.mjcf_model.find("body", f"thirdmc_{s}") for s in ("r", "l")}
    touching = {s: set() for s in ("r", "l")}
    for c in physics.data.contact:
        for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            if g in grips:
                assert c.dist > -1e-4, "the reference's hand overlaps its grip"
                touching[grips[g]].add(int(physics.model.geom_bodyid[other]))
    for s in ("r", "l"):
        # the grip lies in the palm and the fingers are closed on it: phalanges of at least three fingers touch it
        bodies = {physics.model.id2name(b, "body") for b in touching[s]}
        assert sum(any(f"{k}" in b and "ph" in b for b in bodies) for k in (2, 3, 4, 5)) >= 3, bodies
        held = task.grip_holds(physics, s)
        assert np.linalg.norm(held - physics.bind(task.bicycle.grips[s]).xpos) < 1e-6
        assert np.linalg.norm(held - physics.bind(hand[s]).xpos) > 0.02  # the grip is in the palm, not in the bones
    task.get_reward(physics)
    assert task.last_terms["hands"] == pytest.approx(1.0, abs=1e-9)
    # nothing holds the hands in this stage: moved off the grips, the hands term drops
    elbow = physics.model.name2id("walker/elbow_flexion_r", "joint")
    physics.data.qpos[physics.model.jnt_qposadr[elbow]] += 0.3
    physics.forward()
    task.get_reward(physics)
    assert task.last_terms["hands"] < 0.9


def test_foot_pedal_force_from_the_foot_touch_sensors(human_env):
    """The feet's touch sensors read the force on the pedals that the pedals' own sensors read."""
    task, physics = human_env.task, human_env.physics
    assert all(len(v) >= 10 for v in task.foot_touch_sensors.values())  # sms_human: 15 zones a foot
    human_env.reset()
    zero = np.zeros(human_env.action_spec().shape)
    pressed = 0
    for _ in range(3):
        human_env.step(zero)
        foot = task.foot_touch(physics)
        for s in ("r", "l"):
            pedal = float(physics.bind(task.bicycle.pedal_touch_sensors[s]).sensordata[0])
            assert foot[s] == pytest.approx(pedal, rel=0.02, abs=0.5)
            pressed += pedal > 1.0
    assert pressed > 0  # the legs' weight rests on the pedals


def test_riding_rolls_the_bicycle_forward(bike_env):
    task, physics = bike_env.task, bike_env.physics
    bike_env.reset()
    start = task.bicycle.distance(physics)
    zero = np.zeros(bike_env.action_spec().shape)
    for _ in range(5):
        ts = bike_env.step(zero)
    assert task.bicycle.distance(physics) > start  # launched at the reference cadence
    assert np.isfinite(ts.reward) and task.fault is None
    for key in ("crank", "reference"):
        assert key in ts.observation


def test_evaluation_of_a_reference_replay_measures_zero_error(bike_env, tmp_path):
    task, physics = bike_env.task, bike_env.physics
    bike_env.reset()
    dt, revolution = task.control_timestep, 2 * math.pi / task.target_omega
    records = []
    for _ in range(2):  # two trials of one crank revolution each
        rec = []
        for k in range(1, int(round(revolution / dt)) + 1):
            task.replay_to(physics, k * dt)
            rec.append(bike_eval.record(task, physics))
        records.append(rec)
    m = bike_eval.metrics(task, records, tmp_path)
    assert m["trials"] == 2
    assert m["max_spatial_tracking_error_cm"]["mean"] < 0.1  # linear interpolation between reference frames only
    assert m["max_spatial_tracking_error_cm"]["mean"] <= m["max_instantaneous_error_cm"]["mean"] + 1e-12
    assert m["cadence_rpm"]["mean"] == pytest.approx(40.0, rel=1e-6)
    assert m["distance_m"] == pytest.approx(task.bicycle.geometry.development * (1 - dt / revolution), rel=0.02)
    assert m["joint_range_deg"]["ankle_angle_r"] == pytest.approx(task.reference.ranges("r")["ankle_range"], abs=1.0)
    # welded and free keypoints apart (stage 2: saddle and feet welded): both replayed to ~0
    by_weld = m["tracking_error_by_weld"]
    assert set(by_weld["welded"]["keypoints"]) == {"pelvis", "hip_r", "hip_l", "heel_r", "heel_l", "toe_r", "toe_l"}
    assert "knee_r" in by_weld["free"]["keypoints"] and "wrist_r" in by_weld["free"]["keypoints"]
    assert by_weld["welded"]["max_error_cm"]["mean"] < 0.1 and by_weld["free"]["max_error_cm"]["mean"] < 0.1
    assert m["fit"]["crank_length"] == task.bicycle.geometry.crank_length
    assert m["reference_ranges_deg"]["r"]["knee_range"] == pytest.approx(task.reference.ranges("r")["knee_range"])
    for name in ("bike_deviation.png", "bike_cycle.png", "bike_metrics.json"):
        assert (tmp_path / name).stat().st_size > 500
    dev = np.load(tmp_path / "bike_deviation.npz")
    assert dev["mean"].shape == (36, len(task.reference.keypoint_names), 3)
    assert dev["trials"].shape == (2, 36, len(task.reference.keypoint_names), 3)


def _synthetic_trial(amplitude, cycles=4, noise=0.02, bins=36):
    """Records at the centre of every crank bin: keypoint 0's A-P error amplitude * sin(crank) plus +-noise
    alternating between cycles (it cancels in the mean over an even number of cycles); keypoint 1 exact."""
    recs = []
    for c in range(cycles):
        for b in range(bins):
            crank = 2 * math.pi * (c + (b + 0.5) / bins)
            err = np.zeros((2, 3))
            err[0, 0] = amplitude * math.sin(crank) + (noise if c % 2 == 0 else -noise)
            recs.append({"time": 0.0, "crank": crank, "cadence": 60.0, "distance": 0.0, "error": err.tolist(),
                         "angles": {}, "muscles": {}, "touch": {"r": 0.0, "l": 0.0}, "force": {"r": 0.0, "l": 0.0}})
    return recs


def test_maximum_spatial_tracking_error_is_the_max_of_the_cycle_mean_deviation_curves(tmp_path):
    from types import SimpleNamespace

    from sms.envs.tasks.bike_eval import metrics

    task = SimpleNamespace(reference=SimpleNamespace(keypoint_names=["knee_r", "toe_r"]), constraints={"cadence": 60})
    m = metrics(task, [_synthetic_trial(0.01), _synthetic_trial(0.03)], tmp_path)
    peak = math.sin(math.radians(85.0))  # the bin centre nearest 90 deg
    per_trial = [100 * 0.01 * peak, 100 * 0.03 * peak]  # cm: the alternating +-2 cm averages out over cycles
    e = m["max_spatial_tracking_error_cm"]
    assert e["per_trial"] == pytest.approx(per_trial) and e["mean"] == pytest.approx(np.mean(per_trial))
    assert e["sem"] == pytest.approx(np.std(per_trial, ddof=1) / math.sqrt(2)) and e["n"] == 2
    strict = m["max_instantaneous_error_cm"]  # every step: the +-2 cm on top of the sine
    assert strict["per_trial"] == pytest.approx([100 * (0.01 * peak + 0.02), 100 * (0.03 * peak + 0.02)])
    assert m["deviation_max_cm"]["knee_r"]["A-P"]["mean"] == pytest.approx(np.mean(per_trial))
    assert m["deviation_max_cm"]["toe_r"]["S-I"]["mean"] == 0.0
    assert m["cycles_per_trial"] == pytest.approx(4 - 1 / 36) and m["phase_bins_reached"] == 1.0
    dev = np.load(tmp_path / "bike_deviation.npz")
    assert dev["trials"][1, 9, 0, 0] == pytest.approx(3 * peak)  # bin 9: 90-100 deg, centre 95 deg
    assert dev["mean"][9, 0, 0] == pytest.approx(2 * peak)


def test_train_runs_every_stage_to_the_update_step(tmp_path, run_notebook):
    tiny = ["+task=bike", "collector.init_random_frames=20", "collector.frames_per_batch=20", "optim.batch_size=8",
            "optim.actor_delay_frames=40",
            "optim.utd_ratio=0.1", "replay_buffer.size=1000", "logger.log_interval=20",
            "logger.progress_bar=false", "checkpoint.interval=1000", "checkpoint.save_buffer=false",
            "model.actor.trunk_size=16", "model.critic.hidden_sizes=[16]", "model.encoder.hidden_sizes=[8]",
            "model.encoder.out_features=4", "task.time_limit=0.4", "collector.max_seconds=60",
            "curriculum.stages.0.advance.frames=40", "curriculum.stages.1.advance.frames=40",
            "curriculum.stages.2.advance.frames=40", f"run_dir={tmp_path / 'run'}"]
    res = subprocess.run([sys.executable, "-m", "sms.train", *tiny], cwd=tmp_path, capture_output=True, text=True,
                         env=dict(os.environ, MUJOCO_GL="egl"), timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    hist = json.loads((tmp_path / "run" / "history.json").read_text())
    assert hist[-1]["updates"] > 0
    stages = {row.get("stage") for row in hist}
    assert {1, 2, 3} <= stages, stages
    logged = {k for row in hist for k in row}
    for term in ("tracking", "upper_body", "hands", "cadence", "effort"):
        assert f"reward_terms/{term}" in logged, term
    # the last stage trained without hand (and foot) welds: the hands held the grips by contact
    import yaml

    run_stages = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["curriculum"]["stages"]
    assert [st["switches"]["hand_weld"] for st in run_stages] == [True, True, False]
    assert run_stages[-1]["switches"]["foot_weld"] is False
    # python -m sms.evaluate RUN_DIR: metrics.json with the bicycling measures, figures and a video
    res = subprocess.run([sys.executable, "-m", "sms.evaluate", str(tmp_path / "run"), "episodes=2"],
                         capture_output=True, text=True, env=dict(os.environ, MUJOCO_GL="egl"), timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    task_metrics = metrics["task_metrics"]
    assert task_metrics["trials"] == 2 and task_metrics["max_spatial_tracking_error_cm"]["mean"] > 0
    assert (tmp_path / "run" / "bike_cycle.png").is_file()
    assert (tmp_path / "run" / "episode.mp4").stat().st_size > 1000
    # the notebook shows the same measures from the run directory
    run_notebook("bike", {"SMS_RUN_DIR": str(tmp_path / "run"), "SMS_EPISODES": "2", "SMS_OUT": str(tmp_path / "nb")})
    nb_metrics = json.loads((tmp_path / "nb" / "bike_metrics.json").read_text())
    assert nb_metrics["trials"] == 2 and nb_metrics["max_spatial_tracking_error_cm"]["mean"] > 0
    assert "right_peak_crank_deg" in nb_metrics["pedal_force_n"]
    for name in ("bike_deviation.png", "bike_cycle.png"):
        assert (tmp_path / "nb" / name).stat().st_size > 500
    assert (tmp_path / "nb" / "bike_episode.mp4").stat().st_size > 1000
