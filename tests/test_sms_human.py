"""The full SMS-Human body end to end: counts, every sense on, shapes as `describe` reports, conversion."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
from dm_control import composer

from sms.demo import PassiveTask
from sms.envs.arenas import FloorArena
from sms.envs.body import build_spec, load_body
from sms.envs.senses import SENSES
from sms.envs.walker import MuscleWalker


@pytest.fixture(scope="module")
def human():
    from sms.describe import describe

    walker = MuscleWalker(body="sms_human", substeps=10)
    arena = FloorArena()
    arena.attach_walker(walker)
    task = PassiveTask(walker, arena, senses=walker.observables.senses, control_timestep=0.02)
    env = composer.Environment(task, random_state=0, strip_singleton_obs_buffer_dim=True,
                               recompile_mjcf_every_episode=False)
    described, _ = describe("sms_human")
    yield env, walker, described
    env.close()


def test_counts_of_the_paper_body(human):
    _, walker, described = human
    c = described["counts"]
    assert c["muscle_tendon_units"] >= 440
    assert c["touch_sensors"] == 78
    assert len(walker.eye_cameras) == 2
    assert described["senses"]["vestibular"]["shape"] == [9]
    assert described["senses"]["touch"]["shape"] == [78]
    assert described["senses"]["vision_left"]["shape"] == [224, 224, 3]
    regions = {m["region"] for m in described["muscles"]}
    assert {"neck", "eye", "arm_r", "arm_l", "leg_r", "leg_l"} <= regions


def test_every_sense_observed_with_the_shape_describe_reports(human):
    env, walker, described = human
    ts = env.reset()
    for _ in range(2):
        ts = env.step(np.full(env.action_spec().shape, 0.05))
    shapes = {name.split("/")[-1]: value.shape for name, value in ts.observation.items()}
    assert set(shapes) == set(SENSES.names()) & set(shapes)
    assert shapes == {name: tuple(s["shape"]) for name, s in described["senses"].items()}
    left, right = ts.observation["walker/vision_left"], ts.observation["walker/vision_right"]
    assert left.dtype == np.uint8 and left.std() > 1.0  # a real picture, not a blank frame
    assert not np.array_equal(left, right)  # two eyes, two viewpoints
    assert np.isfinite(ts.observation["walker/vestibular"]).all()


def test_converted_sms_human_keeps_masses_ranges_actuators_and_tendons():
    from dm_control import mjcf

    spec = build_spec("sms_human")
    original = spec.compile()
    body = load_body("sms_human")
    root = body.converted.to_mjcf()
    conv = body.converted
    b = root.find("body", conv.root_body)
    b.insert("freejoint", 0, name=conv.free_joint)
    b.pos, b.quat = conv.root_pos, conv.root_quat
    model = mjcf.Physics.from_mjcf_model(root).model._model

    def by_name(m, obj, n):
        return {mujoco.mj_id2name(m, obj, i): i for i in range(n)}

    for obj, count in ((mujoco.mjtObj.mjOBJ_BODY, "nbody"), (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
                       (mujoco.mjtObj.mjOBJ_TENDON, "ntendon")):
        a, c = by_name(original, obj, getattr(original, count)), by_name(model, obj, getattr(model, count))
        assert set(a) - {"world"} <= set(c), count
    bo, bc = by_name(original, mujoco.mjtObj.mjOBJ_BODY, original.nbody), by_name(model, mujoco.mjtObj.mjOBJ_BODY,
                                                                                     model.nbody)
    names = [n for n in bo if n != "world"]
    np.testing.assert_allclose([model.body_mass[bc[n]] for n in names], [original.body_mass[bo[n]] for n in names],
                               rtol=1e-9)
    jo, jc = by_name(original, mujoco.mjtObj.mjOBJ_JOINT, original.njnt), by_name(model, mujoco.mjtObj.mjOBJ_JOINT,
                                                                                      model.njnt)
    np.testing.assert_allclose([model.jnt_range[jc[n]] for n in jo], [original.jnt_range[jo[n]] for n in jo],
                               atol=1e-6)
    assert model.nu == original.nu >= 440
    for field in ("gainprm", "biasprm", "dynprm", "lengthrange", "ctrlrange"):
        np.testing.assert_allclose(getattr(model, f"actuator_{field}"), getattr(original, f"actuator_{field}"),
                                   rtol=1e-5, atol=1e-7, err_msg=field)
    d0, d1 = mujoco.MjData(original), mujoco.MjData(model)
    mujoco.mj_forward(original, d0)
    mujoco.mj_forward(model, d1)
    to, tc = by_name(original, mujoco.mjtObj.mjOBJ_TENDON, original.ntendon), by_name(
        model, mujoco.mjtObj.mjOBJ_TENDON, model.ntendon)
    np.testing.assert_allclose([d1.ten_length[tc[n]] for n in to], [d0.ten_length[to[n]] for n in to], atol=1e-6)
