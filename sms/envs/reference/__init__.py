"""Motion references: a clip of joint angles, root pose and body keypoints, looped in time.

A :class:`Reference` is what a tracking task (``walk``) follows: frames at a
fixed ``dt`` of

* ``qpos``: the body's own joint angles (rad or m), one column per joint name;
* ``root_pos`` / ``root_quat``: the world pose of the body's ``pelvis``
  (MuJoCo conventions: z up, quaternion ``w, x, y, z``);
* ``keypoints``: world positions of named body keypoints (pelvis, hips, knees,
  ankles, heels, toes, lumbar, thorax, head, shoulders, elbows, wrists; see
  :data:`sms.envs.reference.keypoints.KEYPOINTS`).

A looped reference (``loop=True``) has its last frame equal to its first one
moved by one cycle's root displacement; :meth:`Reference.frame` plays it for
any time ``t`` with a continuous root translation, and :meth:`Reference.phase`
is the position in the cycle in ``[0, 1)``.

Importers (each gives one clear :class:`ReferenceError` naming the file and the
problem): :mod:`~sms.envs.reference.deepmimic` (DeepMimic JSON clips),
:mod:`~sms.envs.reference.joint_csv` (joint-angle tables in myo-sim joint names),
:mod:`~sms.envs.reference.c3d_markers` (C3D marker files with a YAML
marker-to-keypoint mapping); :mod:`~sms.envs.reference.retarget` turns keypoint
trajectories into the body's joint angles by inverse kinematics (mink).

The default walking reference (``data/humanoid3d_walk.npz``) is the DeepMimic
walking clip that ships in pybullet, retargeted to ``sms_human`` by
``scripts/make_walk_reference.py``; its provenance is in the ``.json`` beside it.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sms.geometry import quat_conj, quat_mul, quat_normalize


__all__ = ["DATA_DIR", "DEFAULT_WALK", "Frame", "Reference", "ReferenceError", "gait_initiation", "load_reference"]

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_WALK = DATA_DIR / "humanoid3d_walk.npz"


class ReferenceError(ValueError):
    """A malformed or incompatible reference file: the message says what is wrong and where."""


@dataclasses.dataclass
class Frame:
    """The reference at one instant (interpolated), with velocities by finite differences."""

    t: float
    phase: float
    qpos: np.ndarray  # (J,)
    qvel: np.ndarray  # (J,)
    root_pos: np.ndarray  # (3,)
    root_quat: np.ndarray  # (4,)
    root_vel: np.ndarray  # (3,) world linear velocity of the pelvis
    root_angvel: np.ndarray  # (3,) world angular velocity of the pelvis
    keypoints: np.ndarray  # (K, 3)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    if np.dot(q0, q1) < 0:
        q1 = -q1
    d = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if d > 0.9995:
        return quat_normalize(q0 + a * (q1 - q0))
    th = np.arccos(d)
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)


def _angvel(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocity taking orientation q0 to q1 in dt."""
    dq = quat_mul(q1, quat_conj(q0))
    if dq[0] < 0:
        dq = -dq
    s = np.linalg.norm(dq[1:])
    if s < 1e-12:
        return np.zeros(3)
    return dq[1:] / s * 2.0 * np.arctan2(s, dq[0]) / dt


@dataclasses.dataclass
class Reference:
    """A reference clip (see the module docstring)."""

    dt: float
    joint_names: list[str]
    qpos: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    keypoint_names: list[str]
    keypoints: np.ndarray
    loop: bool = True
    provenance: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = "<memory>"
    #: the gait phase of each frame in [0, 1), for frames that are not one cycle (a :func:`gait_initiation`);
    #: None: the time over the cycle
    phases: np.ndarray | None = None

    def __post_init__(self):
        if self.phases is not None:
            self.phases = np.asarray(self.phases, dtype=np.float64)
        self.qpos = np.asarray(self.qpos, dtype=np.float64)
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.root_quat = quat_normalize(np.asarray(self.root_quat, dtype=np.float64))
        self.keypoints = np.asarray(self.keypoints, dtype=np.float64)
        self.joint_names = [str(n) for n in self.joint_names]
        self.keypoint_names = [str(n) for n in self.keypoint_names]
        self.validate()

    # ------------------------------------------------------------ checks
    def validate(self) -> None:
        where = self.source
        n = self.qpos.shape[0] if self.qpos.ndim == 2 else -1
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ReferenceError(f"{where}: frame time dt must be a positive number, got {self.dt}")
        if n < 2:
            raise ReferenceError(f"{where}: a reference needs at least 2 frames of qpos (frames x joints), "
                                 f"got shape {self.qpos.shape}")
        if self.qpos.shape[1] != len(self.joint_names):
            raise ReferenceError(f"{where}: qpos has {self.qpos.shape[1]} columns for {len(self.joint_names)} joint names")
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ReferenceError(f"{where}: duplicate joint names")
        for name, arr, shape in (("root_pos", self.root_pos, (n, 3)), ("root_quat", self.root_quat, (n, 4)),
                                 ("keypoints", self.keypoints, (n, len(self.keypoint_names), 3))):
            if arr.shape != shape:
                raise ReferenceError(f"{where}: {name} has shape {arr.shape}, expected {shape}")
        for name, arr in (("qpos", self.qpos), ("root_pos", self.root_pos), ("root_quat", self.root_quat),
                          ("keypoints", self.keypoints)):
            if not np.isfinite(arr).all():
                bad = int(np.argwhere(~np.isfinite(arr.reshape(n, -1)))[0, 0])
                raise ReferenceError(f"{where}: non-finite {name} at frame {bad}")
        if self.phases is not None and (self.phases.shape != (n,) or not np.all((self.phases >= 0) & (self.phases < 1))):
            raise ReferenceError(f"{where}: phases must be one number in [0, 1) per frame ({n}), "
                                 f"got shape {self.phases.shape}")

    # ------------------------------------------------------------ timing
    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def duration(self) -> float:
        """Length of one cycle in seconds (frames - 1 intervals)."""
        return (self.num_frames - 1) * self.dt

    @property
    def cycle_offset(self) -> np.ndarray:
        """Horizontal root displacement of one cycle (zero for a clip that is not looped)."""
        if not self.loop:
            return np.zeros(3)
        d = self.root_pos[-1] - self.root_pos[0]
        return np.array([d[0], d[1], 0.0])

    @property
    def mean_speed(self) -> float:
        """Horizontal speed of the root over one cycle (m/s)."""
        d = self.root_pos[-1, :2] - self.root_pos[0, :2]
        return float(np.linalg.norm(d) / self.duration)

    def phase(self, t: float) -> float:
        """Position in the cycle, in [0, 1) (with :attr:`phases`: theirs, interpolated the short way round)."""
        if self.phases is not None:
            i, j, a, _ = self._locate(t)
            step = (self.phases[j] - self.phases[i] + 0.5) % 1.0 - 0.5
            return float(_wrap(self.phases[i] + a * step))
        T = self.duration
        if self.loop:
            return float((t % T) / T)
        return float(min(max(t, 0.0), T) / T)

    def _locate(self, t: float) -> tuple[int, int, float, int]:
        """(frame i, frame i+1, fraction, completed cycles) for time t."""
        T = self.duration
        if self.loop:
            k = int(np.floor(t / T))
            tl = t - k * T
        else:
            k, tl = 0, min(max(t, 0.0), T)
        x = tl / self.dt
        i = min(int(np.floor(x)), self.num_frames - 2)
        return i, i + 1, float(x - i), k

    def frame(self, t: float) -> Frame:
        """The reference at time ``t`` (s), interpolated; root and keypoints carried on over cycles."""
        i, j, a, k = self._locate(t)
        shift = k * self.cycle_offset
        qpos = (1 - a) * self.qpos[i] + a * self.qpos[j]
        root = (1 - a) * self.root_pos[i] + a * self.root_pos[j] + shift
        quat = _slerp(self.root_quat[i], self.root_quat[j], a)
        kp = (1 - a) * self.keypoints[i] + a * self.keypoints[j] + shift
        return Frame(
            t=float(t), phase=self.phase(t), qpos=qpos, qvel=(self.qpos[j] - self.qpos[i]) / self.dt,
            root_pos=root, root_quat=quat, root_vel=(self.root_pos[j] - self.root_pos[i]) / self.dt,
            root_angvel=_angvel(self.root_quat[i], self.root_quat[j], self.dt), keypoints=kp,
        )

    def resample(self, dt: float) -> "Reference":
        """The same cycle at (about) ``dt``: the interval is ``duration / round(duration / dt)``, so that
        a looped cycle still closes exactly (e.g. 1.2667 s at 0.02 s: 63 intervals of 20.1 ms)."""
        if not dt > 0:
            raise ReferenceError(f"{self.source}: resampling needs dt > 0, got {dt}")
        n = max(1, int(round(self.duration / dt)))
        new_dt = self.duration / n
        times = np.arange(n + 1) * new_dt
        times[-1] = self.duration - 1e-12 * self.duration  # the last frame, not the next cycle's first
        frames = [self.frame(t) for t in times]
        if self.loop:  # the closing frame is exactly the first frame moved by one cycle
            frames[-1] = self.frame(0.0)
            frames[-1].root_pos = frames[-1].root_pos + self.cycle_offset
            frames[-1].keypoints = frames[-1].keypoints + self.cycle_offset
        return Reference(
            dt=new_dt, joint_names=list(self.joint_names), qpos=np.stack([f.qpos for f in frames]),
            root_pos=np.stack([f.root_pos for f in frames]), root_quat=np.stack([f.root_quat for f in frames]),
            keypoint_names=list(self.keypoint_names), keypoints=np.stack([f.keypoints for f in frames]),
            loop=self.loop, provenance=dict(self.provenance, resampled_dt=new_dt), source=self.source,
            phases=None if self.phases is None else np.array([self.phase(t) for t in times]),
        )

    def time_scaled(self, factor: float) -> "Reference":
        """The same motion played ``factor`` times faster: every frame ``factor`` times sooner.

        Poses and the path are unchanged; the cycle lasts ``duration / factor`` and every speed
        (root, joints, keypoints) is ``factor`` times larger (``walk``'s ``cadence_scale``: the
        DeepMimic clip, 0.98 m/s and 1.27 s, at 1.22 walks at 1.19 m/s with a 1.04 s cycle).
        ``provenance["time_scale"]`` multiplies up over repeated scalings.
        """
        factor = float(factor)
        if not (np.isfinite(factor) and factor > 0):
            raise ReferenceError(f"{self.source}: a time scale must be a positive number, got {factor}")
        prov = dict(self.provenance, time_scale=float(self.provenance.get("time_scale", 1.0)) * factor)
        return dataclasses.replace(self, dt=self.dt / factor, provenance=prov)

    def joint_index(self, names) -> np.ndarray:
        """Column of each name in ``qpos`` (unknown names are an error)."""
        missing = [n for n in names if n not in self.joint_names]
        if missing:
            raise ReferenceError(f"{self.source}: no joint(s) {missing} in the reference; it has "
                                 f"{', '.join(self.joint_names)}")
        return np.array([self.joint_names.index(n) for n in names], dtype=int)

    # -------------------------------------------------------------- files
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.npz) and its provenance ``path.with_suffix('.json')``, atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"dt": self.dt, "loop": self.loop, "joint_names": self.joint_names,
                "keypoint_names": self.keypoint_names, "num_frames": self.num_frames,
                "duration_s": self.duration, "mean_speed_m_s": self.mean_speed, "provenance": self.provenance}
        tmp = path.with_name(f".{path.stem}.tmp.npz")
        extra = {} if self.phases is None else {"phases": self.phases}
        np.savez_compressed(tmp, qpos=self.qpos, root_pos=self.root_pos, root_quat=self.root_quat,
                            keypoints=self.keypoints, meta=np.array(json.dumps(meta)), **extra)
        tmp_json = path.with_name(f".{path.stem}.tmp.json")
        tmp_json.write_text(json.dumps(meta, indent=1, default=float) + "\n")
        tmp.replace(path)
        tmp_json.replace(path.with_suffix(".json"))
        return path


def _wrap(phase: np.ndarray) -> np.ndarray:
    """``phase % 1`` in [0, 1) (a tiny negative number modulo 1 rounds to 1.0)."""
    phase = np.mod(phase, 1.0)
    return np.where(phase >= 1.0, 0.0, phase)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def gait_initiation(stance: Reference, clip: Reference, *, start_phase: float, seconds: float,
                    walk_seconds: float = 30.0) -> Reference:
    """A still ``stance`` that starts walking into ``clip``: a non-looped reference of ``seconds`` of
    initiation, then ``walk_seconds`` of the clip (after them it holds its last frame).

    The clip starts at ``start_phase`` with its pelvis moved onto the stance's; its clock runs at
    ``w(tau)`` times real time, where ``w`` rises from 0 to 1 over ``seconds`` as a smoothstep, so the
    walking speed grows from 0 to the clip's; pose (joint angles, pelvis height and orientation, keypoints
    relative to the pelvis) is the blend ``(1 - w) stance + w clip``.  It starts still (every velocity 0)
    and, after ``seconds``, is the clip (moved) at clip time ``start + tau - seconds / 2``.  Its
    :attr:`~Reference.phases` are the clip's, so a phase observation stays the gait's.
    """
    if not (np.isfinite(seconds) and seconds >= 0):
        raise ReferenceError(f"a gait initiation lasts seconds >= 0, got {seconds}")
    if not 0.0 <= start_phase < 1.0:
        raise ReferenceError(f"a gait initiation starts the clip at a phase in [0, 1), got {start_phase}")
    if stance.joint_names != clip.joint_names or stance.keypoint_names != clip.keypoint_names:
        raise ReferenceError(f"{stance.source} and {clip.source} name different joints or keypoints")
    dt = clip.dt
    tau = np.arange(int(np.ceil((seconds + walk_seconds) / dt)) + 1) * dt
    x = np.clip(tau / seconds, 0.0, 1.0) if seconds > 0 else np.ones_like(tau)
    w = _smoothstep(x)
    # clip time: its start plus the integral of w (the smoothstep's: seconds (x^3 - x^4 / 2))
    t0 = start_phase * clip.duration
    clock = t0 + seconds * (x**3 - 0.5 * x**4) + np.maximum(tau - seconds, 0.0)
    still, first = stance.frame(0.0), clip.frame(t0)
    shift = np.array([*(still.root_pos[:2] - first.root_pos[:2]), 0.0])
    frames = [clip.frame(t) for t in clock]
    wc = w[:, None]
    qpos = (1 - wc) * still.qpos + wc * np.stack([f.qpos for f in frames])
    root = (1 - wc) * still.root_pos + wc * (np.stack([f.root_pos for f in frames]) + shift)
    quat = np.stack([_slerp(still.root_quat, f.root_quat, a) for f, a in zip(frames, w)])
    rel = (1 - wc[:, :, None]) * (still.keypoints - still.root_pos) + wc[:, :, None] * np.stack(
        [f.keypoints - f.root_pos for f in frames])
    return Reference(dt=dt, joint_names=list(clip.joint_names), qpos=qpos, root_pos=root, root_quat=quat,
                     keypoint_names=list(clip.keypoint_names), keypoints=root[:, None, :] + rel, loop=False,
                     phases=_wrap(np.array([clip.phase(t) for t in clock])),
                     provenance={"kind": "gait initiation", "stance": stance.source, "clip": clip.source,
                                 "start_phase": float(start_phase), "seconds": float(seconds)},
                     source=f"gait initiation into {clip.source}")


def load_reference(path: str | Path | None = None) -> Reference:
    """A reference from an ``.npz`` written by :meth:`Reference.save` (default: the walking clip)."""
    path = Path(path) if path is not None else DEFAULT_WALK
    if not path.is_file():
        raise ReferenceError(f"{path}: no such reference file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        raise ReferenceError(f"{path}: not a reference .npz ({type(exc).__name__}: {exc})") from None
    required = ("qpos", "root_pos", "root_quat", "keypoints", "meta")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ReferenceError(f"{path}: missing array(s) {missing}; a reference has {', '.join(required)}")
    try:
        meta = json.loads(str(arrays["meta"]))
        return Reference(dt=float(meta["dt"]), joint_names=meta["joint_names"], qpos=arrays["qpos"],
                         root_pos=arrays["root_pos"], root_quat=arrays["root_quat"],
                         keypoint_names=meta["keypoint_names"], keypoints=arrays["keypoints"],
                         loop=bool(meta.get("loop", True)), provenance=dict(meta.get("provenance", {})),
                         source=str(path), phases=arrays.get("phases"))
    except ReferenceError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError, RecursionError) as exc:
        raise ReferenceError(f"{path}: bad metadata ({type(exc).__name__}: {exc})") from None


def as_mapping(frame: Frame) -> Mapping[str, Any]:
    return dataclasses.asdict(frame)
