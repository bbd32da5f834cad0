"""Senses read through index arrays (sms.envs.senses.indexing) give exactly what composer's bindings give."""
import numpy as np
import pytest
from dm_control.composer.observation import observable

from sms.envs.senses.indexing import DataFeature, SensorReadings
from sms.envs.torchrl import EnvFactory


@pytest.mark.parametrize("task,body", [("walk", "sms_human"), ("walk", "myolegs"), ("reach", "myoarm_r")])
def test_every_sense_reads_what_the_binding_reads(task, body):
    env = EnvFactory(task, body=body, seed=0, overrides={"senses": {"joint_acc": {"enabled": True}}})()
    try:
        env.reset()
        rng = np.random.default_rng(0)
        for _ in range(3):
            env.composer_env.step(rng.uniform(0.0, 1.0, env.n_units))
        walker, physics = env.task.walker, env.physics
        checked = 0
        for name, obs in walker.observables.senses.items():
            if name.startswith("vision"):
                continue
            read = obs.observation_callable(physics)
            if isinstance(obs, DataFeature):
                expected = observable.MJCFFeature(obs.attribute, obs.elements)(physics)
            else:
                assert isinstance(obs, SensorReadings)
                expected = walker.read_sensors(physics, list(walker.vestibular_sensors))
            assert read.__name__ == "read", f"{name} fell back to the binding"
            value = read()
            assert value.shape == np.shape(expected) and np.array_equal(value, expected), name
            physics.data.qpos[:] += 0.01  # a new state (made consistent below) is read anew
            physics.forward()
            assert np.array_equal(read(), np.asarray(observable.MJCFFeature(obs.attribute, obs.elements)(physics))
                                  if isinstance(obs, DataFeature) else
                                  walker.read_sensors(physics, list(walker.vestibular_sensors))), name
            checked += 1
        assert checked >= 7
    finally:
        env.close()


def test_an_attribute_without_a_known_layout_reads_through_the_binding():
    env = EnvFactory("reach", seed=0)()
    try:
        env.reset()
        bodies = list(env.task.walker.mjcf_model.find_all("body"))[:3]
        obs = DataFeature("xquat", bodies)  # no index layout for body quaternions: the binding's path
        read = obs.observation_callable(env.physics)
        assert read.__name__ == "through_binding"
        assert np.array_equal(read(), observable.MJCFFeature("xquat", bodies)(env.physics))
    finally:
        env.close()
