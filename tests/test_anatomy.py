"""Tests of the SMS-Human anatomy added to MyoFullBody (sms.envs.body.anatomy)."""

from __future__ import annotations

import contextlib
import re
import time

import mujoco
import numpy as np
import pytest

from sms.envs.body import anatomy as A
from sms.envs.body import params as P


@pytest.fixture(scope="module")
def spec() -> mujoco.MjSpec:
    return A.build_sms_human()


@pytest.fixture(scope="module")
def model(spec) -> mujoco.MjModel:
    return spec.compile()


@contextlib.contextmanager
def gravity_off(model):
    saved = model.opt.gravity.copy()
    model.opt.gravity[:] = 0.0
    try:
        yield model
    finally:
        model.opt.gravity[:] = saved


def simulate(model, controls: dict[str, float], seconds: float) -> mujoco.MjData:
    data = mujoco.MjData(model)
    for name, value in controls.items():
        data.ctrl[model.actuator(name).id] = value
    for _ in range(int(round(seconds / model.opt.timestep))):
        mujoco.mj_step(model, data)
    return data


def in_frame(data, model, body: str, vec) -> np.ndarray:
    return data.xmat[model.body(body).id].reshape(3, 3).T @ np.asarray(vec)


def gaze_in_head(model, data, side: str) -> np.ndarray:
    """Line of sight of an eye camera (its -z axis) in head coordinates
    (x anterior, y superior, z right)."""
    cam = model.camera(A.EYE_CAMERAS[side]).id
    line_of_sight = -data.cam_xmat[cam].reshape(3, 3)[:, 2]
    return in_frame(data, model, "head", line_of_sight)


def standing_data(model) -> mujoco.MjData:
    """Reference pose lowered until both heels and balls of the feet touch."""
    data = mujoco.MjData(model)
    data.qpos[2] -= 0.0555
    mujoco.mj_forward(model, data)
    return data


# ---------------------------------------------------------------------------
# Counts and names
# ---------------------------------------------------------------------------


def test_counts(model):
    muscles = np.sum(model.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE)
    assert muscles >= 440
    assert model.nu == 416 + len(A.ADDED_REGIONS)

    for side, name in (("l", "eye_left"), ("r", "eye_right")):
        cam = model.camera(name)
        assert cam.fovy[0] == pytest.approx(80.0)
        assert model.cam_bodyid[cam.id] == model.body(f"eye_{side}").id

    touch = [
        model.sensor(i).name
        for i in range(model.nsensor)
        if model.sensor_type[i] == mujoco.mjtSensor.mjSENS_TOUCH
    ]
    assert len(touch) == 78 == len(set(touch))
    assert sorted(touch) == sorted(A.touch_sensor_names())
    assert all(re.fullmatch(r"touch_[a-z_]+_[lr]", n) for n in touch)
    assert sum(n.endswith("_l") for n in touch) == 39

    vestibular = [model.sensor(n) for n in A.VESTIBULAR_SENSORS]
    assert sum(int(s.dim[0]) for s in vestibular) == 9
    site = model.site(A.VESTIBULAR_SITE).id
    assert model.site_bodyid[site] == model.body("head").id


def test_added_regions_name_every_added_actuator(model):
    import myo_sim

    base = {a.name for a in myo_sim.load_spec("myofullbody").actuators}
    added = {model.actuator(i).name for i in range(model.nu)} - base
    assert added == set(A.ADDED_REGIONS)
    assert set(A.ADDED_REGIONS.values()) <= {"neck", "eye", "jaw"}
    for name, region in A.ADDED_REGIONS.items():
        assert name[-2:] in ("_l", "_r")
        mirror = name[:-1] + ("r" if name.endswith("l") else "l")
        assert A.ADDED_REGIONS[mirror] == region
    assert sum(r == "eye" for r in A.ADDED_REGIONS.values()) == 12


def test_build_is_deterministic_and_fast():
    start = time.perf_counter()
    a = A.build_sms_human()
    elapsed = time.perf_counter() - start
    b = A.build_sms_human()
    assert elapsed < 2.0
    assert a.to_xml() == b.to_xml()


# ---------------------------------------------------------------------------
# Geometry and muscle parameters
# ---------------------------------------------------------------------------


def test_reference_kinematics_match_compiled_model(spec, model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for body in ("head", "neck", "clavicle_l", "scapula_r", "calcn_l", "eye_r"):
        pos, rot = A.body_pose_at_reference(spec, body)
        np.testing.assert_allclose(pos, data.xpos[model.body(body).id], atol=1e-9)
        np.testing.assert_allclose(
            rot, data.xmat[model.body(body).id].reshape(3, 3), atol=1e-9
        )


def test_added_muscles_start_at_optimal_length_with_published_ratio(spec, model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    table = A.added_muscle_table(spec)
    assert set(table) == set(A.ADDED_REGIONS)
    r0, r1 = P.MUSCLE_OPERATING_RANGE
    for name, row in table.items():
        i = model.actuator(name).id
        lr = model.actuator_lengthrange[i]
        l0 = (lr[1] - lr[0]) / (r1 - r0)
        lt = lr[0] - r0 * l0
        # MuJoCo's normalised fibre length in the reference pose
        assert (data.actuator_length[i] - lt) / l0 == pytest.approx(1.0, abs=1e-6), name
        cos_a = np.cos(np.radians(row["pennation_deg"]))
        assert l0 / lt == pytest.approx(row["l_opt"] * cos_a / row["l_slack"], rel=1e-9)
        assert model.actuator_gainprm[i, 2] == pytest.approx(row["f_max"] * cos_a)
        assert 0.5 < row["scale"] < 1.5, (name, row["scale"])


def test_added_sites_are_mirror_symmetric(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    midline = data.xpos[model.body("torso").id][0]
    prefixes = tuple(k[:-1] for k in A.ADDED_REGIONS if k.endswith("_r"))  # 'x_'
    pairs = []
    for i in range(model.nsite):
        name = model.site(i).name
        if name.startswith(tuple(p + "r_" for p in prefixes)):
            pairs.append((name, name.replace("_r_", "_l_", 1)))
        elif name.startswith("touch_") and name.endswith("_r"):
            pairs.append((name, name[:-1] + "l"))
    eye_sites = 3 * len(P.RECTI) + 3 + 2  # origin, pulley/trochlea, insertion
    assert len(pairs) == sum(len(m.path) for m in P.NECK_MUSCLES) + eye_sites + 39
    for right, left in pairs:
        pr = data.site_xpos[model.site(right).id]
        pl = data.site_xpos[model.site(left).id]
        np.testing.assert_allclose(
            [2 * midline - pr[0], pr[1], pr[2]], pl, atol=2e-3, err_msg=right
        )


# ---------------------------------------------------------------------------
# Eyes
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "muscle, side, axis, sign",
    [
        ("lateral_rectus", "r", 2, +1),  # right eye looks to the right (+z)
        ("lateral_rectus", "l", 2, -1),  # left eye looks to the left
        ("medial_rectus", "r", 2, -1),  # inward = towards the nose
        ("medial_rectus", "l", 2, +1),
        ("superior_rectus", "r", 1, +1),  # up
        ("superior_rectus", "l", 1, +1),
        ("inferior_rectus", "r", 1, -1),  # down
    ],
)
def test_single_extraocular_muscle_turns_the_eye(model, muscle, side, axis, sign):
    with gravity_off(model):
        data = simulate(model, {f"eye_{muscle}_{side}": 1.0}, 0.3)
    gaze = gaze_in_head(model, data, side)
    assert sign * gaze[axis] > np.sin(np.radians(15.0)), gaze
    other = gaze_in_head(model, data, "l" if side == "r" else "r")
    np.testing.assert_allclose(other, [1.0, 0.0, 0.0], atol=0.02)
    assert all(w.number == 0 for w in data.warning)


def test_eye_camera_looks_along_the_visual_axis(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for side in A.SIDES:
        np.testing.assert_allclose(gaze_in_head(model, data, side), [1, 0, 0], atol=1e-9)
        cam_up = data.cam_xmat[model.camera(A.EYE_CAMERAS[side]).id].reshape(3, 3)[:, 1]
        np.testing.assert_allclose(in_frame(data, model, "head", cam_up), [0, 1, 0], atol=1e-9)


# ---------------------------------------------------------------------------
# Neck
# ---------------------------------------------------------------------------


def head_in_torso(model, data) -> np.ndarray:
    torso = data.xmat[model.body("torso").id].reshape(3, 3)
    head = data.xmat[model.body("head").id].reshape(3, 3)
    return torso.T @ head  # columns: head face (x), top (y), right (z) in torso axes


@pytest.mark.parametrize("side", A.SIDES)
def test_one_sided_neck_muscle_moves_the_head_to_its_side(model, side):
    towards = 1.0 if side == "r" else -1.0  # torso z points to the right
    with gravity_off(model):
        rest = head_in_torso(model, simulate(model, {}, 0.4))
        bend = head_in_torso(model, simulate(model, {f"sternocleidomastoid_{side}": 1.0}, 0.4))
        turn = head_in_torso(model, simulate(model, {f"splenius_capitis_{side}": 1.0}, 0.4))
    # sternocleidomastoid: tilts the head (top) towards its own side ...
    assert towards * (bend[2, 1] - rest[2, 1]) > np.sin(np.radians(2.0))
    # ... and turns the face to the opposite side
    assert towards * (bend[2, 0] - rest[2, 0]) < -np.sin(np.radians(5.0))
    # splenius capitis: turns the face to its own side
    assert towards * (turn[2, 0] - rest[2, 0]) > np.sin(np.radians(2.0))


# ---------------------------------------------------------------------------
# Whole-body stability
# ---------------------------------------------------------------------------


def test_random_excitation_from_standing_stays_finite_without_warnings(model):
    data = standing_data(model)
    rng = np.random.default_rng(0)
    steps_per_change = int(round(0.010 / model.opt.timestep))
    for step in range(int(round(2.0 / model.opt.timestep))):
        if step % steps_per_change == 0:
            data.ctrl[:] = rng.uniform(0.0, 1.0, model.nu)
        mujoco.mj_step(model, data)
    for array in (data.qpos, data.qvel, data.act):
        assert np.all(np.isfinite(array))
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    eye_dofs = [model.jnt_dofadr[model.joint(f"{j.name}_{s}").id]
                for j in P.EYE_JOINTS for s in A.SIDES]
    assert np.abs(data.qvel[eye_dofs]).max() < 100.0  # rad/s: no numerical blow-up


# ---------------------------------------------------------------------------
# Vestibular
# ---------------------------------------------------------------------------


def test_vestibular_reads_vertical_rotation_and_free_fall(model):
    data = mujoco.MjData(model)
    tilt = np.radians(30.0)  # roll the whole body 30 deg about the world y axis
    data.qpos[3:7] = [np.cos(tilt / 2), 0.0, np.sin(tilt / 2), 0.0]
    data.qvel[3:6] = [0.0, 0.0, 1.5]  # root angular velocity, body frame
    mujoco.mj_forward(model, data)  # reference pose is airborne: free fall
    site = model.site(A.VESTIBULAR_SITE).id
    rot = data.site_xmat[site].reshape(3, 3)
    np.testing.assert_allclose(data.sensor("vestibular_orient").data, rot.T @ [0, 0, 1], atol=1e-9)
    assert data.sensor("vestibular_orient").data[2] == pytest.approx(np.cos(tilt), abs=1e-6)
    omega_world = data.xmat[model.body("Full Body").id].reshape(3, 3) @ [0.0, 0.0, 1.5]
    np.testing.assert_allclose(data.sensor("vestibular_gyro").data, rot.T @ omega_world, atol=1e-6)
    # otoliths measure specific force: ~0 in free fall (centripetal part only)
    assert np.linalg.norm(data.sensor("vestibular_accel").data) < 3.0

    upright = mujoco.MjData(model)
    mujoco.mj_forward(model, upright)
    np.testing.assert_allclose(upright.sensor("vestibular_orient").data, [0, 0, 1], atol=1e-9)


# ---------------------------------------------------------------------------
# Touch
# ---------------------------------------------------------------------------


def _foot_sensors(side):
    regions = ("heel", "midfoot", "forefoot", "ball", "toe")
    return [n for n in A.touch_sensor_names()
            if n.endswith(f"_{side}") and n[len("touch_"):].startswith(regions)]


def test_standing_feet_register_touch_on_their_soles(model):
    data = standing_data(model)
    mujoco.mj_step(model, data)
    for side in A.SIDES:
        sensors = _foot_sensors(side)
        assert len(sensors) == 15
        reading = {n: float(data.sensor(n).data[0]) for n in sensors}
        assert reading[f"touch_heel_medial_{side}"] > 0
        assert reading[f"touch_ball_medial_{side}"] > 0
        foot = {model.body(f"calcn_{side}").id, model.body(f"toes_{side}").id}
        normal = 0.0
        for c in range(data.ncon):
            contact = data.contact[c]
            if {model.geom_bodyid[contact.geom1], model.geom_bodyid[contact.geom2]} & foot:
                force = np.zeros(6)
                mujoco.mj_contactForce(model, data, c, force)
                normal += force[0]
        assert normal > 100.0  # carries a good part of the ~830 N body weight
        # every contact on the foot is inside exactly one of its touch sites
        assert sum(reading.values()) == pytest.approx(normal, rel=1e-9)
    hands = [n for n in A.touch_sensor_names() if n not in _foot_sensors("l") + _foot_sensors("r")]
    assert all(data.sensor(n).data[0] == 0.0 for n in hands)


def _surface_points(model, geom: int, n: int = 400) -> np.ndarray:
    """Points on a collision geom's surface, in its body frame."""
    rng = np.random.default_rng(geom)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    size = model.geom_size[geom]
    kind = model.geom_type[geom]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:  # half on the cylinder, half on the caps
        radius, half = size[0], size[1]
        phi = rng.uniform(0, 2 * np.pi, n // 2)
        cylinder = np.stack(
            [radius * np.cos(phi), radius * np.sin(phi), rng.uniform(-half, half, n // 2)], 1
        )
        caps = radius * u[n // 2:]
        caps[:, 2] += np.sign(caps[:, 2]) * half
        local = np.concatenate([cylinder, caps])
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        local = u * size
    elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        local = u * size[0]
    else:
        raise AssertionError(f"unexpected collision geom type {kind}")
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[geom])
    return model.geom_pos[geom] + local @ rot.reshape(3, 3).T


def test_touch_sites_tile_the_collision_skin(model):
    """Every surface point of every hand/foot collision geom lies in exactly
    one touch site of its own body (no gaps, no double counting)."""
    sites_by_body: dict[int, list[int]] = {}
    for name in A.touch_sensor_names():
        site = model.site(name).id
        assert model.site_type[site] == mujoco.mjtGeom.mjGEOM_BOX
        sites_by_body.setdefault(int(model.site_bodyid[site]), []).append(site)
    assert len(sites_by_body) == 2 * (5 + 5 + 5 + 4 + 2)
    for body, sites in sites_by_body.items():
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body
                 and (model.geom_contype[g] or model.geom_conaffinity[g])]
        assert geoms, model.body(body).name
        points = np.concatenate([_surface_points(model, g) for g in geoms])
        inside = np.zeros(len(points), dtype=int)
        for site in sites:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.site_quat[site])
            local = (points - model.site_pos[site]) @ rot.reshape(3, 3)
            inside += np.all(np.abs(local) <= model.site_size[site] + 1e-9, axis=1)
        assert np.all(inside == 1), (model.body(body).name, np.bincount(inside))
