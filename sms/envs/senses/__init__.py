"""The sense registry: every observation a walker can offer, and how to configure it.

Each sense is one registry entry: a name (the observation key, see DESIGN.md),
the group a task switches on (``vision``, ``vestibular``, ``proprioception``,
``muscles``, ``touch``) and a builder ``walker -> Observable | None`` that
returns ``None`` when the body lacks the sense (no eyes, no vestibular site).
A new sense is one more ``SENSES.register(...)`` line.

Noise, delay and update rate of a sense come from :class:`SenseOptions` and are
applied through composer's own observable options (``corruptor``, ``delay``,
``update_interval``); delays and intervals are given in control steps and
turned into physics substeps by the walker.

The eye cameras are foveated (:mod:`sms.envs.senses.foveation`): the
``foveation`` option of ``vision_left``/``vision_right`` is ``None`` (the
default blur), ``False`` (raw images) or a mapping of
:class:`~sms.envs.senses.foveation.FoveationConfig` fields.  They render
without shadows, reflections, skybox, multisampling or tendons (the muscles).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from sms.registry import Registry, UnknownOptionError

__all__ = ["GROUPS", "SENSES", "Sense", "SenseOptions", "gaussian_noise", "sense_names", "sense_options"]

GROUPS = ("vision", "vestibular", "proprioception", "muscles", "touch")

VISION_SIZE = (224, 224)  # height, width: the paper's binocular input (224x224x3 per eye, 80 deg fovy)


@dataclass(frozen=True)
class SenseOptions:
    """How one sense is observed.

    ``enabled``: None lets the task decide; True/False force the sense on/off
    (ablations).  ``noise_std``: std of additive Gaussian noise in the sense's
    units (pixel intensity for vision).  ``delay``: control steps between
    sensing and observing.  ``update_interval``: control steps between updates.
    ``foveation`` (vision senses only): ``None`` for the default peripheral
    blur, ``False`` for none, or a mapping of
    :class:`~sms.envs.senses.foveation.FoveationConfig` fields (validated here).
    """

    enabled: bool | None = None
    noise_std: float = 0.0
    delay: int = 0
    update_interval: int = 1
    foveation: Any = None

    def __post_init__(self):
        if self.foveation is not None and self.foveation is not False:
            from sms.envs.senses.foveation import FoveationConfig

            if self.foveation is True:
                object.__setattr__(self, "foveation", None)
            else:
                object.__setattr__(self, "foveation", FoveationConfig.from_config(self.foveation))
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if int(self.delay) != self.delay or self.delay < 0:
            raise ValueError(f"delay is a whole number of control steps >= 0, got {self.delay}")
        if int(self.update_interval) != self.update_interval or self.update_interval < 1:
            raise ValueError(f"update_interval is a whole number of control steps >= 1, got {self.update_interval}")

    @classmethod
    def from_config(cls, config: "SenseOptions | Mapping[str, Any] | None") -> "SenseOptions":
        """Options from a mapping (e.g. a Hydra node); unknown keys are an error."""
        if config is None:
            return cls()
        if isinstance(config, cls):
            return config
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = set(config) - set(fields)
        if unknown:
            raise UnknownOptionError(
                f"unknown sense option(s) {sorted(unknown)}; valid choices: {', '.join(fields)}"
            )
        return cls(**dict(config))


@dataclass(frozen=True)
class Sense:
    """One sense: its group, a builder ``walker -> Observable | None`` and how noise is added."""

    group: str
    build: Callable[[Any], Any]
    description: str
    noise: Callable[[np.ndarray, float, np.random.RandomState], np.ndarray] | None = None


SENSES: Registry[Sense] = Registry("sense")


def sense_names() -> list[str]:
    return SENSES.names()


def sense_options(senses: Mapping[str, Any] | None) -> dict[str, SenseOptions]:
    """Validate a ``{sense: options}`` mapping; unknown sense names are an error."""
    out: dict[str, SenseOptions] = {}
    for name, options in (senses or {}).items():
        SENSES.get(name)  # raises UnknownOptionError listing the senses
        out[name] = SenseOptions.from_config(options)
    return out


# --------------------------------------------------------------------------- noise


def gaussian_noise(value, std: float, random_state: np.random.RandomState) -> np.ndarray:
    value = np.asarray(value)
    return value + random_state.normal(scale=std, size=value.shape)


def image_noise(value, std: float, random_state: np.random.RandomState) -> np.ndarray:
    noisy = np.asarray(value, dtype=np.float64) + random_state.normal(scale=std, size=np.shape(value))
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- builders


def _features(attribute: str, elements_of: Callable[[Any], Any]):
    def build(walker):
        from sms.envs.senses.indexing import DataFeature

        elements = list(elements_of(walker))
        return DataFeature(attribute, elements) if elements else None

    return build


def _eye_camera(side: str):
    def build(walker):
        from sms.envs.senses.foveation import FoveatedCamera

        camera = walker.eye_cameras.get(side)
        if camera is None:
            return None
        options = SenseOptions.from_config(walker.factory.senses.get(f"vision_{side}"))
        height, width = VISION_SIZE
        return FoveatedCamera(camera, walker.mjcf_model, height=height, width=width, foveation=options.foveation)

    return build


for _side in ("left", "right"):
    SENSES.register(
        f"vision_{_side}",
        Sense("vision", _eye_camera(_side), f"RGB image from the camera in the {_side} eye", image_noise),
    )
def _vestibular(walker):
    from sms.envs.senses.indexing import DataFeature, SensorReadings

    sensors = list(walker.vestibular_sensors)
    if not sensors:
        return None
    if all(hasattr(s, "tag") for s in sensors):  # all MuJoCo sensors: read sensordata directly
        return DataFeature("sensordata", sensors)
    return SensorReadings(walker, sensors)


SENSES.register(
    "vestibular",
    Sense("vestibular", _vestibular,
          "head angular velocity, linear acceleration and orientation (vestibular_* sensors)", gaussian_noise),
)
for _name, _attr, _what in (
    ("joint_pos", "qpos", "angle"),
    ("joint_vel", "qvel", "angular velocity"),
    ("joint_acc", "qacc", "angular acceleration"),
):
    SENSES.register(
        _name,
        Sense("proprioception", _features(_attr, lambda w: w.joints), f"{_what} of every joint", gaussian_noise),
    )
for _name, _attr, _what in (
    ("muscle_length", "length", "length"),
    ("muscle_velocity", "velocity", "velocity"),
    ("muscle_force", "force", "force"),
    ("muscle_activation", "act", "activation"),
):
    SENSES.register(
        _name,
        Sense("muscles", _features(_attr, lambda w: w.actuators),
              f"{_what} of every muscle-tendon unit", gaussian_noise),
    )
SENSES.register(
    "touch",
    Sense("touch", _features("sensordata", lambda w: w.touch_sensors),
          "normal contact force on each touch sensor", gaussian_noise),
)
