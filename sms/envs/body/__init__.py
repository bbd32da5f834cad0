"""The body registry: which musculoskeletal models a walker can be built from.

A body is named either by a registry entry (``sms_human``, the myo-sim models
of ``myo_sim.build.compose.MODEL_REGISTRY``) or by the path of a MuJoCo XML file
with muscle actuators.  Each entry knows whether the body is free-floating (it
has a root free joint, which the arena re-adds) or fixed to the world.

    build_spec("myolegs")        # the editable mujoco.MjSpec
    load_mjcf("myolegs")         # a fresh dm_control mjcf.RootElement (converted, cached)
    body_names()                 # the registered names
    muscle_regions(names)        # body region of each muscle-tendon unit
"""
from __future__ import annotations

import functools
import importlib.util
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

from sms.envs.body.convert import ConversionError, ConvertedBody, _quiet, convert_spec
from sms.registry import Registry, UnknownOptionError

__all__ = [
    "BODIES",
    "BodyEntry",
    "BodyError",
    "BodyModel",
    "REGIONS",
    "body_names",
    "build_spec",
    "is_free",
    "load_body",
    "load_mjcf",
    "muscle_regions",
]

REGIONS = ("leg_r", "leg_l", "arm_r", "arm_l", "torso", "back", "abdomen", "neck", "eye", "jaw", "other")
"""Body regions of muscle-tendon units (``other``: a muscle no rule places)."""


class BodyError(ValueError):
    """An unknown body name or an unusable body file; the message names the valid choices."""


@dataclass(frozen=True)
class BodyEntry:
    """How to build one registered body."""

    build: Callable[[], "object"]  # () -> mujoco.MjSpec
    free: bool  # True: a root free joint (walks on the floor); False: fixed to the world
    description: str = ""


BODIES: Registry[BodyEntry] = Registry("body")


def _build_sms_human():
    try:
        from sms.envs.body import anatomy  # the added anatomy; imported only when this body is asked for
    except ImportError as exc:
        raise BodyError(f"body 'sms_human' is not available: {exc}") from exc
    return anatomy.build_sms_human()


def _myo_builder(name: str) -> Callable[[], object]:
    def build():
        import myo_sim

        return myo_sim.load_spec(name)

    build.__name__ = f"build_{name}"
    return build


def _register_builtin() -> None:
    if len(BODIES):
        return
    from myo_sim.build.compose import MODEL_REGISTRY, BuildStrategy

    free_strategies = {
        BuildStrategy.FULLBODY,
        BuildStrategy.LEGS_BODY,
        BuildStrategy.LEGS26_BODY,
        BuildStrategy.LEGS_ABDOMEN,
    }
    BODIES.register(
        "sms_human",
        BodyEntry(_build_sms_human, free=True, description="SMS-Human: MyoFullBody + neck, eyes, vestibular and touch"),
    )
    for name, reg in MODEL_REGISTRY.items():
        BODIES.register(
            name,
            BodyEntry(_myo_builder(name), free=reg.build_strategy in free_strategies, description=reg.description),
        )


def body_names() -> list[str]:
    """The registered body names (any path to a muscle XML file works too)."""
    _register_builtin()
    return BODIES.names()


def _choices() -> str:
    return f"valid choices: {', '.join(body_names())}, or a path to a MuJoCo XML file with muscle actuators"


def _looks_like_path(body: str) -> bool:
    return body.endswith(".xml") or "/" in body or "\\" in body or Path(body).is_file()


def get_entry(body: str) -> BodyEntry:
    """The registry entry for a body name (not for paths)."""
    _register_builtin()
    try:
        return BODIES.get(body)
    except UnknownOptionError:
        raise BodyError(f"unknown body {body!r}; {_choices()}") from None


def _quiet_build(build: Callable[[], object]):
    with _quiet():  # myo-sim attaches its fragments without a prefix on purpose
        return build()


def build_spec(body: str):
    """The editable ``mujoco.MjSpec`` of ``body`` (a registered name or an XML path)."""
    import mujoco

    if not isinstance(body, str) or not body:
        raise BodyError(f"a body is a non-empty name or path, got {body!r}; {_choices()}")
    _register_builtin()
    if body in BODIES:
        return _quiet_build(BODIES.get(body).build)
    if not _looks_like_path(body):
        raise BodyError(f"unknown body {body!r}; {_choices()}")
    path = Path(body).expanduser()
    if not path.is_file():
        raise BodyError(f"body file {str(path)!r} does not exist; {_choices()}")
    try:
        spec = mujoco.MjSpec.from_file(str(path.resolve()))
    except Exception as exc:  # MuJoCo raises ValueError for parse errors, OSError for I/O
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BodyError(f"cannot read body file {str(path)!r}: {first}") from None
    if not any(a.dyntype == mujoco.mjtDyn.mjDYN_MUSCLE for a in spec.actuators):
        raise BodyError(f"body file {str(path)!r} has no muscle actuators; {_choices()}")
    return spec


def is_free(body: str) -> bool:
    """Whether ``body`` is free-floating (its root has a free joint)."""
    _register_builtin()
    if body in BODIES:
        return BODIES.get(body).free
    return load_body(body).converted.is_free


@dataclass(frozen=True)
class BodyModel:
    """A converted body and what a walker needs to know about it."""

    name: str
    converted: ConvertedBody

    @property
    def free(self) -> bool:
        return self.converted.is_free

    @property
    def muscle_names(self) -> list[str]:
        return list(self.converted.muscles)

    @property
    def muscle_regions(self) -> list[str]:
        return muscle_regions(self.muscle_names, self.converted.attachment_paths())

    def mjcf(self):
        """A fresh, unattached ``mjcf.RootElement``."""
        return self.converted.to_mjcf()


_LOADED: dict[tuple, BodyModel] = {}


def _memo_key(body: str) -> tuple:
    _register_builtin()
    if body in BODIES:
        return ("name", body)
    path = Path(body).expanduser()
    try:
        st = path.stat()
    except OSError:
        return ("path", str(path), None)
    return ("path", str(path.resolve()), st.st_mtime_ns, st.st_size)


def load_body(body: str) -> BodyModel:
    """Build, convert (disk-cached by content hash) and describe ``body``; memoised per process."""
    key = _memo_key(body)
    if key in _LOADED:
        return _LOADED[key]
    spec = build_spec(body)
    try:
        converted = convert_spec(spec)
    except ConversionError as exc:
        raise BodyError(f"body {body!r} cannot be converted to PyMJCF: {exc}") from None
    model = BodyModel(body, converted)
    _LOADED[key] = model
    return model


def load_mjcf(body: str):
    """A fresh ``dm_control.mjcf.RootElement`` of ``body``, converted and cached on disk."""
    return load_body(body).mjcf()


# --------------------------------------------------------------------------- regions

# myo-sim's torso muscles by name prefix (myotorso_muscle.xml, myotorso_abdomen_muscle.xml).
_TORSO_PREFIXES: tuple[tuple[str, str], ...] = (
    (r"^(IL|LTpT|LTpL|QL|MF)_", "back"),  # iliocostalis, longissimus, quadratus lumborum, multifidus
    (r"^ercspn_", "back"),  # erector spinae
    (r"^(rect_abd|EO\d|IO\d|intobl|extobl)", "abdomen"),  # rectus abdominis, obliques
    (r"^Ps_", "torso"),  # lumbar fascicles of psoas major
)

# Region of a body subtree in myo-sim's body tree (for muscles no name rule places).
_BODY_REGIONS: dict[str, str] = {
    "femur_r": "leg_r",
    "femur_l": "leg_l",
    "myoarm_r_root": "arm_r",
    "myoarm_l_root": "arm_l",
    "clavicle_r": "arm_r",
    "clavicle_l": "arm_l",
    "neck": "neck",
    "head_attach": "neck",
    "Abdomen": "abdomen",
    "sacrum": "torso",
    "pelvis": "torso",
}


def _actuator_names(path: Path) -> list[str]:
    root = ET.parse(path).getroot()
    return [el.get("name") for act in root.iter("actuator") for el in act if el.get("name")]


@functools.lru_cache(maxsize=1)
def _myo_name_regions() -> dict[str, str]:
    """Muscle name -> region from myo-sim's limb muscle files (the arm file is the right arm)."""
    from myo_sim import MODELS_DIR

    table: dict[str, str] = {}
    for file in ("leg/assets/myolegs_muscle.xml", "leg/assets/myolegs26_muscle.xml"):
        for name in _actuator_names(MODELS_DIR / file):
            side = "l" if name.endswith("_l") else "r"
            table[name] = f"leg_{side}"
    for name in _actuator_names(MODELS_DIR / "arm/assets/myoarm_r_muscle.xml"):
        table[name] = "arm_r"
        table[f"{name}_l"] = "arm_l"  # the mirrored left arm
    return table


def _added_regions() -> Mapping[str, str]:
    """``anatomy.ADDED_REGIONS`` once the added anatomy exists, else nothing to add."""
    if importlib.util.find_spec("sms.envs.body.anatomy") is None:
        return {}
    from sms.envs.body import anatomy

    return getattr(anatomy, "ADDED_REGIONS", {})


def _region_of_path(path: Sequence[str]) -> str | None:
    for body in reversed(path):
        if body in _BODY_REGIONS:
            return _BODY_REGIONS[body]
    return None


def muscle_regions(
    names: Sequence[str], attachments: Mapping[str, Sequence[Sequence[str]]] | None = None
) -> list[str]:
    """The body region of each muscle-tendon unit in ``names``.

    Rules, first match wins: the added anatomy's ``ADDED_REGIONS``; myo-sim's
    naming (limb muscle files, torso prefixes); then, when ``attachments`` maps a
    muscle to the body paths (root first) its tendon attaches to, the region of
    the deepest attachment body in the tree; else ``other``.
    """
    added = _added_regions()
    by_name = _myo_name_regions()
    out = []
    for name in names:
        region = added.get(name) or by_name.get(name)
        if region is None:
            region = next((r for pattern, r in _TORSO_PREFIXES if re.match(pattern, name)), None)
        if region is None and attachments and attachments.get(name):
            deepest = max(attachments[name], key=len)
            region = _region_of_path(deepest)
        out.append(region or "other")
    return out
