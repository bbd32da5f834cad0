"""The walker entity: composer stepping, senses per registry, noise, delay, poses, factories."""
from __future__ import annotations

import pickle

import numpy as np
import pytest
from dm_control import composer, mjcf

from sms.demo import PassiveTask
from sms.envs.arenas import FloorArena
from sms.envs.senses import SENSES, SenseOptions, sense_options
from sms.envs.walker import MuscleWalker, WalkerFactory
from sms.registry import UnknownOptionError

from test_body import tiny_arm_xml

SUBSTEPS = 5


def make_env(body="myolegs", senses=None, enable=("joint_pos",), substeps=SUBSTEPS, seed=0):
    walker = MuscleWalker(body=body, senses=senses, substeps=substeps)
    arena = FloorArena()
    arena.attach_walker(walker)
    task = PassiveTask(walker, arena, senses=enable, control_timestep=0.002 * SUBSTEPS)
    env = composer.Environment(task, random_state=seed, strip_singleton_obs_buffer_dim=True)
    return env, walker


def rollout(env, walker, steps, seed=1):
    """Observed and exact joint positions after reset and after each step."""
    rng = np.random.RandomState(seed)
    ts = env.reset()
    observed, exact = [ts.observation["walker/joint_pos"].copy()], [env.physics.bind(walker.joints).qpos.copy()]
    for _ in range(steps):
        ts = env.step(rng.uniform(0, 0.3, size=env.action_spec().shape))
        observed.append(ts.observation["walker/joint_pos"].copy())
        exact.append(env.physics.bind(walker.joints).qpos.copy())
    return np.array(observed), np.array(exact)


@pytest.fixture(scope="module")
def legs_env():
    return make_env(enable=SENSES.names())


def test_walker_attributes():
    walker = MuscleWalker(body="myolegs")
    assert walker.is_free
    assert len(walker.actuators) == len(walker.muscle_names) == len(walker.muscle_regions) == 80
    assert [a.name for a in walker.actuators] == walker.muscle_names
    assert all(j.tag == "joint" for j in walker.joints) and "root" not in [j.name for j in walker.joints]
    assert walker.root_body.name == "Full Body"
    assert walker.eye_cameras == {}
    assert len(walker.touch_sensors) == 4
    # no eyes, no vestibular site: the body does not offer those senses
    offered = set(walker.observables.senses)
    assert {"vision_left", "vision_right", "vestibular"}.isdisjoint(offered)
    assert {"joint_pos", "joint_vel", "joint_acc", "muscle_length", "muscle_velocity", "muscle_force",
            "muscle_activation", "touch"} == offered
    assert [o for o in walker.observables.proprioception] == [walker.observables.get_observable(n)
                                                             for n in ("joint_acc", "joint_pos", "joint_vel")]
    assert len(walker.observables.muscles) == 4 and walker.observables.vision == []


def test_composer_env_steps_and_shapes_match_describe(legs_env):
    from sms.describe import describe

    env, walker = legs_env
    ts = env.reset()
    for _ in range(3):
        ts = env.step(np.full(env.action_spec().shape, 0.2))
    assert env.action_spec().shape == (80,)
    assert env.physics.data.time > 0
    described, _ = describe("myolegs")
    shapes = {name.split("/")[-1]: value.shape for name, value in ts.observation.items()}
    assert shapes == {name: tuple(s["shape"]) for name, s in described["senses"].items()}
    activation = ts.observation["walker/muscle_activation"]
    assert activation.min() > 0  # excitation 0.2 raised every activation
    np.testing.assert_array_equal(ts.observation["walker/muscle_force"], env.physics.bind(walker.actuators).force)


def test_reference_pose_stands_on_the_floor(legs_env):
    env, walker = legs_env
    env.reset()
    assert abs(walker.lowest_point(env.physics)) < 1e-9
    np.testing.assert_allclose(env.physics.bind(walker.joints).qpos, env.physics.bind(walker.joints).qpos0)
    assert np.all(env.physics.data.qvel == 0)
    walker.reinitialize_pose(env.physics, np.random.RandomState(0), noise=0.3)
    joints = env.physics.bind(walker.joints)
    moved = np.abs(joints.qpos - joints.qpos0)
    assert 0 < moved.max() <= 0.3
    limited = joints.limited.astype(bool)
    lo, hi = joints.range[limited, 0], joints.range[limited, 1]
    assert np.all(joints.qpos[limited] >= lo) and np.all(joints.qpos[limited] <= hi)
    assert abs(walker.lowest_point(env.physics)) < 1e-9


def test_noise_changes_observations_and_zero_noise_is_exact():
    env, walker = make_env(senses={"joint_pos": SenseOptions(noise_std=0.05)})
    observed, exact = rollout(env, walker, 4)
    error = observed - exact
    assert np.all(error != 0)
    assert 0.02 < error.std() < 0.1

    env, walker = make_env(senses={"joint_pos": SenseOptions(noise_std=0.0)})
    observed, exact = rollout(env, walker, 4)
    np.testing.assert_array_equal(observed, exact)


def test_delay_delays_by_control_steps():
    env, walker = make_env(senses={"joint_pos": {"delay": 2}})
    observed, exact = rollout(env, walker, 6)
    assert not np.allclose(exact[3], exact[1])  # the body moves, so a delay is visible
    for k in range(2, 7):
        np.testing.assert_array_equal(observed[k], exact[k - 2])


def test_update_interval_holds_observations():
    env, walker = make_env(senses={"joint_pos": SenseOptions(update_interval=2)})
    observed, exact = rollout(env, walker, 6)
    assert not np.allclose(exact[1], exact[0])
    for k in range(1, 7):  # updated every second control step, held in between
        np.testing.assert_array_equal(observed[k], exact[k - k % 2])


def test_delay_without_substeps_is_an_error():
    walker = MuscleWalker(body="myolegs", senses={"joint_pos": SenseOptions(delay=1)})
    arena = FloorArena()
    arena.attach_walker(walker)
    env = composer.Environment(PassiveTask(walker, arena, senses=["joint_pos"], control_timestep=0.002 * SUBSTEPS), strip_singleton_obs_buffer_dim=True)
    with pytest.raises(RuntimeError, match="set_control_substeps"):
        env.reset()
    walker.set_control_substeps(SUBSTEPS)
    env.reset()


def test_sense_options_are_validated():
    with pytest.raises(UnknownOptionError, match="vision_left"):
        sense_options({"smell": {}})
    with pytest.raises(UnknownOptionError, match="noise_std"):
        sense_options({"touch": {"noise": 1.0}})
    with pytest.raises(ValueError):
        SenseOptions(delay=-1)
    with pytest.raises(ValueError):
        SenseOptions(update_interval=0)
    walker = MuscleWalker(body="myolegs", senses={"touch": {"enabled": False}})
    assert walker.observables.enable_senses(["touch", "joint_pos", "vision_left"]) == ["joint_pos"]
    assert not walker.observables.get_observable("touch").enabled
    with pytest.raises(UnknownOptionError):
        walker.observables.enable_senses(["smell"])


def test_factory_pickles_and_rebuilds():
    walker = MuscleWalker(body="myolegs", name="legs", senses={"touch": SenseOptions(noise_std=0.1)}, substeps=3)
    factory = pickle.loads(pickle.dumps(walker.factory))
    assert factory == WalkerFactory("myolegs", "legs", {"touch": SenseOptions(noise_std=0.1)}, 3)
    rebuilt = factory()
    assert rebuilt.muscle_names == walker.muscle_names and rebuilt.mjcf_model.model == "legs"


def test_fixed_body_with_an_eye_renders_vision(tmp_path):
    path = tmp_path / "eye_arm.xml"
    path.write_text(tiny_arm_xml(camera=True))
    walker = MuscleWalker(body=str(path), senses={"vision_left": SenseOptions(noise_std=20.0)}, substeps=SUBSTEPS)
    assert not walker.is_free and set(walker.eye_cameras) == {"left"}
    assert "vision_left" in walker.observables.senses and "vision_right" not in walker.observables.senses
    arena = FloorArena()
    arena.attach_walker(walker)
    env = composer.Environment(PassiveTask(walker, arena, senses=["vision_left", "muscle_length"], control_timestep=0.002 * SUBSTEPS),
                               strip_singleton_obs_buffer_dim=True)
    ts = env.reset()
    image = ts.observation["walker/vision_left"]
    assert image.shape == (224, 224, 3) and image.dtype == np.uint8
    clean = env.physics.render(224, 224, camera_id="walker/eye_left",
                               render_flag_overrides={"shadow": False, "reflection": False, "skybox": False})
    assert clean.std() > 0  # the eye sees the floor and the sky colour
    assert not np.array_equal(image, clean)  # noise was added to the picture
    assert abs(float(image.astype(float).mean()) - float(clean.astype(float).mean())) < 10
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    assert walker.sense_shapes(physics)["vision_left"] == (224, 224, 3)


def test_vestibular_reads_what_mujoco_reads(tmp_path):
    import mujoco

    path = tmp_path / "vestibular_arm.xml"
    path.write_text(tiny_arm_xml(free=True, vestibular=True))
    walker = MuscleWalker(body=str(path))
    assert [s.name for s in walker.vestibular_sensors] == ["vestibular_gyro", "vestibular_accel", "vestibular_orient"]
    arena = FloorArena()
    arena.attach_walker(walker)
    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    assert walker.sense_shapes(physics)["vestibular"] == (9,)

    reference = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(reference)
    data.qpos[:7] = [0.1, -0.2, 0.9, 0.8, 0.3, -0.4, 0.2]
    data.qpos[:7][3:] /= np.linalg.norm(data.qpos[3:7])
    data.qpos[7] = 0.7
    data.qvel[:] = [0.1, 0.2, -0.3, 1.0, -0.5, 0.25, 2.0]
    mujoco.mj_forward(reference, data)
    # the root body sits at the entity's origin: the arena's free joint has the source's coordinates
    physics.bind(mjcf.get_frame_freejoint(walker.mjcf_model)).qpos = data.qpos[:7]
    physics.bind(mjcf.get_frame_freejoint(walker.mjcf_model)).qvel = data.qvel[:6]
    physics.bind(walker.joints).qpos = data.qpos[7:]
    physics.bind(walker.joints).qvel = data.qvel[6:]
    physics.forward()
    observed = walker.observables.get_observable("vestibular").observation_callable(physics)()
    expected = np.concatenate([data.sensor(n).data for n in ("vestibular_gyro", "vestibular_accel", "vestibular_orient")])
    # (MjSpec writes 6 significant digits: the compiler-computed muscle length range moves a little)
    np.testing.assert_allclose(observed, expected, rtol=1e-4, atol=1e-6)
    assert not np.allclose(expected[6:], [0, 0, 1])  # the head is tilted: the vertical is not the site's z
    # a sensor relative to the world keeps working without its reference
    np.testing.assert_allclose(physics.bind(walker.mjcf_model.find("sensor", "upper_height")).sensordata,
                               data.sensor("upper_height").data, atol=1e-6)
