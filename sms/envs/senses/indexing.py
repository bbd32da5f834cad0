"""Observables that read MuJoCo's arrays through index arrays computed once per episode.

composer's ``MJCFFeature("qpos", joints)`` reads through a dm_control binding: every
read re-synchronises a wrapper array (a dirty check, a fancy index into the backing
array and a copy), 2-16 us a sense on ``sms_human`` (``act`` of 448 muscles: 16 us).
:class:`DataFeature` reads the same numbers as one fancy index into ``physics.data``'s
array (1-2 us).  It computes its index array from the model when the observation
updater asks for a callable (once per episode) and checks it there against the
binding's value: where they differ (an element type whose layout it does not know),
it reads through the binding as ``MJCFFeature`` does.

:func:`element_index` is the index arithmetic, shared with the tasks' reward terms.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from dm_control.composer.observation.observable import base

__all__ = ["DataFeature", "SensorReadings", "element_index"]

#: binding attribute -> (MjData array, the model's address and size arrays of the element, or None: one per element)
_LAYOUT = {
    ("joint", "qpos"): ("qpos", "jnt_qposadr", None),
    ("joint", "qvel"): ("qvel", "jnt_dofadr", None),
    ("joint", "qacc"): ("qacc", "jnt_dofadr", None),
    ("actuator", "length"): ("actuator_length", None, None),
    ("actuator", "velocity"): ("actuator_velocity", None, None),
    ("actuator", "force"): ("actuator_force", None, None),
    ("actuator", "act"): ("act", "actuator_actadr", "actuator_actnum"),
    ("actuator", "ctrl"): ("ctrl", None, None),
    ("sensor", "sensordata"): ("sensordata", "sensor_adr", "sensor_dim"),
    ("site", "xpos"): ("site_xpos", None, None),
    ("body", "xpos"): ("xpos", None, None),
    ("body", "xmat"): ("xmat", None, None),
}
_JOINT_SIZES = {"qpos": (7, 4, 1, 1), "qvel": (6, 3, 1, 1), "qacc": (6, 3, 1, 1)}  # free, ball, slide, hinge


def _namespace(element) -> str:
    tag = element.tag
    if tag in ("joint", "freejoint"):
        return "joint"
    if tag in ("general", "motor", "position", "velocity", "cylinder", "muscle", "adhesion", "damper",
               "intvelocity"):
        return "actuator"
    if tag in ("site", "body"):
        return tag
    return "sensor"


def element_index(physics, elements: Sequence, attribute: str) -> tuple[str, np.ndarray]:
    """``(MjData array name, index)`` such that ``getattr(physics.data, name)[index]`` holds ``attribute``
    of ``elements`` in order (each element's entries consecutively), as ``physics.bind(elements)`` reads it
    (up to its shape).  ``KeyError`` for an attribute or element kind this module does not know."""
    elements = list(elements)
    namespace = _namespace(elements[0]) if elements else "sensor"
    if any(_namespace(e) != namespace for e in elements):
        raise KeyError(f"mixed element kinds for {attribute}")
    field, adr_name, size_name = _LAYOUT[namespace, attribute]
    ids = np.atleast_1d(np.asarray(physics.bind(elements).element_id, dtype=np.int64))
    model = physics.model
    if adr_name is None:
        return field, ids
    adr = np.asarray(getattr(model, adr_name))[ids]
    if size_name is not None:
        sizes = np.asarray(getattr(model, size_name))[ids]
    else:
        sizes = np.asarray(_JOINT_SIZES[attribute])[np.asarray(model.jnt_type)[ids]]
    if np.all(sizes == 1):
        return field, adr.astype(np.int64)
    return field, np.concatenate([np.arange(a, a + s) for a, s in zip(adr, sizes)]).astype(np.int64)


class DataFeature(base.Observable):
    """``MJCFFeature(attribute, elements)`` read through an index array (see the module docstring)."""

    def __init__(self, attribute: str, elements: Sequence, update_interval=1, buffer_size=None, delay=None,
                 aggregator=None, corruptor=None):
        self._attribute = attribute
        self._elements = list(elements)
        super().__init__(update_interval, buffer_size, delay, aggregator, corruptor)

    @property
    def attribute(self) -> str:
        return self._attribute

    @property
    def elements(self) -> list:
        return list(self._elements)

    def _callable(self, physics):
        binding = physics.bind(self._elements)
        attribute = self._attribute

        def through_binding():
            return getattr(binding, attribute)

        try:
            field, index = element_index(physics, self._elements, attribute)
        except KeyError:
            return through_binding
        expected = np.array(through_binding())
        array = getattr(physics.data, field)
        shape = expected.shape
        if array[index].size != expected.size:
            return through_binding
        if shape == (index.size,):
            def read():
                if physics.is_dirty:
                    physics.forward()
                return array[index]
        else:
            def read():
                if physics.is_dirty:
                    physics.forward()
                return array[index].reshape(shape)
        if not np.array_equal(read(), expected, equal_nan=True):
            return through_binding
        return read


class SensorReadings(base.Observable):
    """``walker.read_sensors(physics, sensors)`` (MuJoCo sensors and walker-computed
    :class:`~sms.envs.walker.WorldFrameSensor`\\ s) with every part read through an index array."""

    def __init__(self, walker, sensors: Sequence, update_interval=1, buffer_size=None, delay=None,
                 aggregator=None, corruptor=None):
        self._walker = walker
        self._sensors = list(sensors)
        super().__init__(update_interval, buffer_size, delay, aggregator, corruptor)

    @property
    def sensors(self) -> list:
        """The parts read, in order: ``<sensor>`` elements and :class:`~sms.envs.walker.WorldFrameSensor`\\ s."""
        return list(self._sensors)

    def _callable(self, physics):
        walker, sensors = self._walker, self._sensors

        def through_walker():
            return walker.read_sensors(physics, sensors)

        readers = []
        try:
            for sensor in sensors:
                if hasattr(sensor, "tag"):
                    field, index = element_index(physics, [sensor], "sensordata")
                    array = getattr(physics.data, field)
                    readers.append(lambda array=array, index=index: array[index])
                else:
                    readers.append(sensor.reader(physics))
        except KeyError:
            return through_walker

        def read():
            if physics.is_dirty:
                physics.forward()
            return np.concatenate([r() for r in readers])

        if not np.array_equal(read(), through_walker(), equal_nan=True):
            return through_walker
        return read
