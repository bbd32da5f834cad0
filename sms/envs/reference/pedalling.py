"""Synthetic pedalling: keypoint and joint-angle trajectories of a rider on a bicycle.

No cycling motion capture ships anywhere (see ``DATA.md``), so the reference is
generated.  The pelvis sits still on the saddle (hip joint centres fixed in the
bicycle frame), the upper body holds a steady posture, and each foot follows its
pedal: the ball of the foot on the pedal platform, whose spindle runs round the
crank circle.  The ankle angle over the crank cycle is prescribed as a sinusoid
(``ankle_*``: 25 deg of range, plantarflexing through the downstroke and
dorsiflexing through the upstroke); hip and knee flexion of each leg then follow
from inverse kinematics on the body model itself (:func:`generate`, Gauss-Newton
per frame), so every reference keypoint is a pose the body can take exactly, and
the pedal's pitch is the foot's.  :func:`two_link_knee` is the closed-form planar
version of the same leg.

Saddle height is fitted like a bike fit: the hip joint centre slides along the
seat-tube line until the knee is flexed ``knee_bdc`` degrees at bottom dead
centre (Holmes, Pruitt & Whalen 1994, Cycling Science 6:7 recommend 25-35 deg;
Bini, Hume & Croft 2011, Sports Med 41:463 review the methods).  The ranges the
reference then reaches are checked against the literature in the tests: knee
range ~70-75 deg, hip ~40-45 deg, ankle ~20-30 deg (``DATA.md``).  On myo-sim's
legs (thigh 0.40 m, shank 0.40 m) with a 172.5 mm crank the knee and hip ranges
come out larger (about 88 and 52 deg): with the hip fixed, the hip-to-pedal
distance changes by two crank lengths, which these shorter segments turn into
more joint rotation.  No bike fit inside the literature bands closes the gap on
this body (measured with ``generate`` on ``sms_human``): crank 170 mm, knee 35 deg
at bottom dead centre, ankle range 30 deg with any phase, seat-tube angle 72-80
deg and pelvis pitch 20-45 deg give a knee range of 79.5-85 deg (hip 48-53); a
pelvis rocking in obliquity by +-8 deg (hip dropping on the extended side) takes
off only 3 deg more.  Reaching ~70-75 deg needs longer thigh and shank
(a two-link estimate: ~0.44 m each, a rider about 10 % taller).

Angles: the crank angle is 0 with the right pedal at top dead centre and grows
forward; the left pedal is half a turn behind.  Coordinates are the bicycle
frame's (x forward, y left, z up, origin on the floor under the bottom bracket).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import mujoco
import numpy as np

SIDES = ("r", "l")

#: keypoint name -> (kind, element name in the body model); ``{s}`` is the side
KEYPOINTS: dict[str, tuple[str, str]] = {
    "hip_{s}": ("site", "HJC_{s}"),
    "knee_{s}": ("site", "KJC_{s}"),
    "ankle_{s}": ("site", "AJC_{s}"),
    "heel_{s}": ("site", "CAL_{s}"),
    "toe_{s}": ("site", "toe_{s}"),
    "pelvis": ("site", "pelvis"),
    "thorax": ("site", "thoracis_spine"),
    "neck": ("site", "C7_marker_r"),
    "head": ("body", "head"),
    "shoulder_{s}": ("site", "Shoulder_marker_{s}"),
    "elbow_{s}": ("site", "Elbow_Lateral_marker_{s}"),
    "wrist_{s}": ("site", "Radius_marker_{s}"),
}
LOWER = ("hip", "knee", "ankle", "heel", "toe")  # the keypoints that move with the pedals

#: the leg joints of the inverse kinematics, per side: the ankle is prescribed, the others solved
LEG_JOINTS = ("hip_flexion_{s}", "hip_adduction_{s}", "hip_rotation_{s}", "knee_angle_{s}", "subtalar_angle_{s}",
              "ankle_angle_{s}")
HIP, KNEE, ANKLE = 0, 3, 5  # their indices in LEG_JOINTS

#: a steady riding posture of the arms (joint -> rad): arms forward to the bars, elbows
#: slightly bent (upright city-bike riding: elbows ~15-30 deg, e.g. Bini et al. 2011)
ARM_POSE = {
    "elv_angle_{s}": 1.45,  # plane of elevation: forward flexion
    "shoulder_elv_{s}": 0.75,  # arm raised ~45 deg
    "elbow_flexion_{s}": 0.45,
    "pro_sup_{s}": 0.6,  # forearm turned toward palm-down
}


@dataclasses.dataclass(frozen=True)
class PedallingConfig:
    """How the synthetic reference is made (angles in degrees, lengths in metres)."""

    cadence: float = 75.0  # rpm; seated cyclists choose 60-90 (0: the pose held still)
    crank_length: float = 0.1725
    frames_per_cycle: int = 48
    pelvis_pitch: float = 35.0  # forward lean of the pelvis and trunk from upright
    knee_bdc: float = 30.0  # knee flexion at bottom dead centre the saddle is fitted to
    seat_tube_angle: float = 73.0  # the line along which the saddle (hip) is moved
    # Ankle angle (deg, positive dorsiflexion): mean + amplitude * cos(crank - peak)
    ankle_mean: float = -5.0
    ankle_amplitude: float = 12.5  # a 25 deg ankle range
    ankle_peak: float = 0.0  # crank angle of the most dorsiflexed ankle (plantarflexing through the downstroke)

    def validate(self) -> "PedallingConfig":
        if not 0.0 <= self.cadence <= 150.0:
            raise ValueError(f"cadence must be within 0-150 rpm (60-90 is typical), got {self.cadence}")
        if not 0.1 <= self.crank_length <= 0.2:
            raise ValueError(f"crank_length must be within 0.1-0.2 m, got {self.crank_length}")
        if self.frames_per_cycle < 8:
            raise ValueError(f"frames_per_cycle must be >= 8, got {self.frames_per_cycle}")
        if not 0.0 < self.knee_bdc < 90.0:
            raise ValueError(f"knee_bdc must be within 0-90 deg, got {self.knee_bdc}")
        return self

    @property
    def omega(self) -> float:
        """Crank angular velocity in rad/s."""
        return self.cadence * 2.0 * math.pi / 60.0


def ankle_angle(crank: np.ndarray | float, cfg: PedallingConfig) -> np.ndarray:
    """Ankle angle (rad, positive dorsiflexion) of a leg whose pedal is at crank angle ``crank`` (rad)."""
    return np.radians(cfg.ankle_mean + cfg.ankle_amplitude * np.cos(np.asarray(crank) - math.radians(cfg.ankle_peak)))


def spindle(crank: np.ndarray | float, crank_length: float) -> np.ndarray:
    """Pedal spindle (x, z) relative to the bottom bracket for crank angle ``crank`` (rad)."""
    c = np.asarray(crank, dtype=float)
    return crank_length * np.stack([np.sin(c), np.cos(c)], axis=-1)


def two_link_knee(hip: np.ndarray, ankle: np.ndarray, thigh: float, shank: float) -> tuple[np.ndarray, float]:
    """Planar two-link IK (x forward, z up): knee position (knee in front) and knee flexion (rad)."""
    d = np.asarray(ankle, float) - np.asarray(hip, float)
    r = float(np.linalg.norm(d))
    if r > thigh + shank or r < abs(thigh - shank):
        raise ValueError(f"ankle at {r:.3f} m from the hip is out of reach of links {thigh:.3f} + {shank:.3f} m")
    a = (thigh**2 - shank**2 + r**2) / (2 * r)
    h = math.sqrt(max(thigh**2 - a**2, 0.0))
    u = d / r
    n = np.array([-u[1], u[0]])  # u turned +90 deg: points forward for a leg pointing down
    knee = np.asarray(hip, float) + a * u + h * n
    if n[0] < 0:
        knee = np.asarray(hip, float) + a * u - h * n
    flexion = math.pi - math.acos(np.clip((thigh**2 + shank**2 - r**2) / (2 * thigh * shank), -1.0, 1.0))
    return knee, flexion


# --------------------------------------------------------------- the body model
class JointCouplings:
    """The model's active joint equalities (``q1 = poly(q2)``, e.g. the knee's coupled
    translations), applied to a qpos vector: ``couplings(qpos)`` sets every driven joint."""

    def __init__(self, model: mujoco.MjModel, active: np.ndarray | None = None):
        active = model.eq_active0 if active is None else active
        rows = [i for i in range(model.neq) if model.eq_type[i] == mujoco.mjtEq.mjEQ_JOINT and active[i]]
        self.q1 = np.array([model.jnt_qposadr[model.eq_obj1id[i]] for i in rows], dtype=int)
        has2 = np.array([model.eq_obj2id[i] >= 0 for i in rows], dtype=bool)
        self.q2 = np.array([model.jnt_qposadr[model.eq_obj2id[i]] if model.eq_obj2id[i] >= 0 else 0 for i in rows],
                           dtype=int)
        self.coef = np.array([model.eq_data[i, :5] for i in rows]).reshape(-1, 5)
        self.coef[~has2, 1:] = 0.0  # a locked joint: q1 = q1_0 + a0
        self.has2 = has2
        self.q1_0, self.q2_0 = model.qpos0[self.q1].copy(), model.qpos0[self.q2].copy()

    def __call__(self, qpos: np.ndarray) -> None:
        if not len(self.q1):
            return
        for _ in range(2):  # a driver may itself be driven once
            x = np.where(self.has2, qpos[self.q2] - self.q2_0, 0.0)
            a = self.coef
            qpos[self.q1] = self.q1_0 + a[:, 0] + x * (a[:, 1] + x * (a[:, 2] + x * (a[:, 3] + x * a[:, 4])))


def apply_joint_couplings(model: mujoco.MjModel, qpos: np.ndarray, active: np.ndarray | None = None) -> None:
    """Set every joint driven by an active joint equality (``q1 = poly(q2)``) from its driver, in place."""
    JointCouplings(model, active)(qpos)


def quat_pitch_yaw(pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion of a yaw about z followed by a pitch about the world y axis."""
    qy = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    qp = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, qp, qy)
    return out


@dataclasses.dataclass
class PedallingReference:
    """One pedalling cycle sampled at ``frames_per_cycle`` crank angles, in the bicycle frame."""

    config: PedallingConfig
    crank: np.ndarray  # (N,) rad, 0 .. 2 pi (exclusive)
    joint_names: list[str]  # body joints the reference sets (legs, their couplings, arms, spine)
    qpos: np.ndarray  # (N, J) values of those joints
    root_pos: np.ndarray  # (3,) walker root in the bicycle frame
    root_quat: np.ndarray  # (4,)
    keypoint_names: list[str]
    keypoints: np.ndarray  # (N, K, 3) bicycle frame
    pedal_pitch: np.ndarray  # (N, 2) rad, right and left
    hip_position: np.ndarray  # (3,) midpoint of the hip joint centres, bicycle frame
    angles: dict[str, np.ndarray]  # per side: hip_flexion, knee_flexion, ankle (deg), (N,)

    @property
    def n(self) -> int:
        return len(self.crank)

    def phase_at(self, t: float, start: float = 0.0) -> float:
        """Crank angle of the reference ``t`` seconds after starting at crank angle ``start``."""
        return start + self.config.omega * t

    def _interp(self, crank: float) -> tuple[int, int, float]:
        x = (crank % (2 * math.pi)) / (2 * math.pi) * self.n
        k0 = int(math.floor(x)) % self.n
        return k0, (k0 + 1) % self.n, x - math.floor(x)

    def keypoints_at(self, crank: float) -> np.ndarray:
        k0, k1, w = self._interp(crank)
        return (1 - w) * self.keypoints[k0] + w * self.keypoints[k1]

    def qpos_at(self, crank: float) -> np.ndarray:
        k0, k1, w = self._interp(crank)
        return (1 - w) * self.qpos[k0] + w * self.qpos[k1]

    def qvel_at(self, crank: float, omega: float | None = None) -> np.ndarray:
        """Joint velocities at crank speed ``omega`` (rad/s; default: the configured cadence),
        by central differences over the cycle."""
        k0, k1, w = self._interp(crank)
        h = 2 * (2 * math.pi / self.n)

        def central(k):
            return (self.qpos[(k + 1) % self.n] - self.qpos[(k - 1) % self.n]) / h

        return ((1 - w) * central(k0) + w * central(k1)) * (self.config.omega if omega is None else omega)

    def pedal_pitch_at(self, crank: float) -> np.ndarray:
        k0, k1, w = self._interp(crank)
        return (1 - w) * self.pedal_pitch[k0] + w * self.pedal_pitch[k1]

    def keypoint_index(self, names: Sequence[str]) -> list[int]:
        return [self.keypoint_names.index(n) for n in names]

    def lower_limb_keypoints(self) -> list[str]:
        return [n for n in self.keypoint_names if n.rsplit("_", 1)[0] in LOWER]

    def upper_body_keypoints(self) -> list[str]:
        return [n for n in self.keypoint_names if n.rsplit("_", 1)[0] not in LOWER]

    def ranges(self, side: str = "r") -> dict[str, float]:
        """Joint excursions over the cycle (deg) and the knee flexion at bottom dead centre."""
        bdc = int(np.argmin(np.abs(((self.crank + (math.pi if side == "l" else 0.0)) % (2 * math.pi)) - math.pi)))
        a = {k: self.angles[f"{k}_{side}"] for k in ("hip_flexion", "knee_flexion", "ankle")}
        return {
            "hip_range": float(np.ptp(a["hip_flexion"])),
            "knee_range": float(np.ptp(a["knee_flexion"])),
            "ankle_range": float(np.ptp(a["ankle"])),
            "knee_bdc": float(a["knee_flexion"][bdc]),
            "knee_min": float(a["knee_flexion"].min()),
            "knee_max": float(a["knee_flexion"].max()),
            "hip_min": float(a["hip_flexion"].min()),
            "hip_max": float(a["hip_flexion"].max()),
        }


class RiderModel:
    """Kinematics of the rider in a compiled model, for the reference's inverse kinematics.

    ``prefix`` is the namespace of the body's elements (``"walker/"`` in composer);
    ``root_qposadr`` is the qpos address of the body's free joint (7 values, or None
    for a fixed body); ``frame_body`` is the id of the bicycle frame body (its
    position is the origin of the reference's coordinates).
    """

    def __init__(self, model: mujoco.MjModel, prefix: str, root_qposadr: int | None, frame_body: int = 0):
        self.model, self.data = model, mujoco.MjData(model)
        self.prefix, self.root = prefix, root_qposadr
        self.couple = JointCouplings(model)
        self.frame_body = frame_body

        def jid(name):
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + name)
            if i < 0:
                raise ValueError(f"the body has no joint {name!r}: pedalling needs {', '.join(LEG_JOINTS)} per side")
            return i

        self.leg_qadr = {s: [int(model.jnt_qposadr[jid(j.format(s=s))]) for j in LEG_JOINTS] for s in SIDES}
        self.leg_range = {s: [model.jnt_range[jid(j.format(s=s))].copy() for j in LEG_JOINTS] for s in SIDES}
        self.arm_qadr = {}
        for name, value in ARM_POSE.items():
            for s in SIDES:
                i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + name.format(s=s))
                if i >= 0:
                    lo, hi = model.jnt_range[i]
                    self.arm_qadr[int(model.jnt_qposadr[i])] = float(np.clip(value, lo, hi)) if model.jnt_limited[i] else value
        self.keypoints: list[tuple[str, int, int]] = []  # name, kind (0 site, 1 body), id
        for pattern, (kind, element) in KEYPOINTS.items():
            for s in (SIDES if "{s}" in pattern else ("",)):
                obj = mujoco.mjtObj.mjOBJ_SITE if kind == "site" else mujoco.mjtObj.mjOBJ_BODY
                i = mujoco.mj_name2id(model, obj, prefix + element.format(s=s))
                if i >= 0:
                    self.keypoints.append((pattern.format(s=s), 0 if kind == "site" else 1, i))
        self.calcn = {s: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + f"calcn_{s}") for s in SIDES}
        self.femur = {s: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + f"femur_{s}") for s in SIDES}
        self.pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + "pelvis")
        if min(self.calcn.values()) < 0 or min(self.femur.values()) < 0 or self.pelvis < 0:
            raise ValueError("pedalling needs bodies pelvis, femur_r/l and calcn_r/l in the body model")
        self._neutral_foot()

    # ------------------------------------------------------------ kinematics
    def body_qpos_addresses(self) -> list[int]:
        """qpos addresses of the body's own joints (the ``prefix`` ones, without the free root)."""
        m = self.model
        return [int(m.jnt_qposadr[j]) for j in range(m.njnt)
                if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE
                and (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or "").startswith(self.prefix)]

    def forward(self, qpos: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)

    def _neutral_foot(self) -> None:
        """Foot axes and the ball of the foot in the calcaneus frame, from the model's neutral pose."""
        q = self.model.qpos0.copy()
        if self.root is not None:
            q[self.root:self.root + 3] = 0.0
            q[self.root + 3:self.root + 7] = [1, 0, 0, 0]
        self.forward(q)
        # the unposed body faces -y (myo-sim); the neutral foot's forward axis
        self.foot_forward, self.foot_left, self.cleat_local = {}, {}, {}
        for s in SIDES:
            b = self.calcn[s]
            R = self.data.xmat[b].reshape(3, 3)
            self.foot_forward[s] = R.T @ np.array([0.0, -1.0, 0.0])
            self.foot_left[s] = R.T @ np.array([1.0, 0.0, 0.0])
            toes = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, self.prefix + f"toes_{s}")
            ball_y = self.data.xpos[toes][1] if toes >= 0 else self.data.xpos[b][1] - 0.15
            sole = min(_geom_bottom(self.model, self.data, g) for g in range(self.model.ngeom)
                       if self.model.geom_bodyid[g] in (b, toes) and (self.model.geom_contype[g] or self.model.geom_conaffinity[g]))
            p = np.array([self.data.xpos[b][0], ball_y, sole])
            self.cleat_local[s] = R.T @ (p - self.data.xpos[b])

    def cleat(self, s: str) -> np.ndarray:
        b = self.calcn[s]
        return self.data.xpos[b] + self.data.xmat[b].reshape(3, 3) @ self.cleat_local[s]

    def foot_pitch(self, s: str) -> float:
        v = self.data.xmat[self.calcn[s]].reshape(3, 3) @ self.foot_forward[s]
        return math.atan2(-v[2], v[0])

    def keypoint_positions(self) -> np.ndarray:
        origin = self.data.xpos[self.frame_body]
        return np.array([(self.data.site_xpos[i] if kind == 0 else self.data.xpos[i]) - origin
                         for _, kind, i in self.keypoints])

    # ---------------------------------------------------------------- posing
    def seated_qpos(self, hip_target_world: np.ndarray, pelvis_pitch: float) -> np.ndarray:
        """Body facing +x, pelvis pitched forward, hip joint centres' midpoint at ``hip_target_world``."""
        q = self.model.qpos0.copy()
        for adr, value in self.arm_qadr.items():
            q[adr] = value
        if self.root is not None:
            quat = quat_pitch_yaw(pelvis_pitch, math.pi / 2)
            q[self.root:self.root + 3] = 0.0
            q[self.root + 3:self.root + 7] = quat
            self.couple(q)
            self.forward(q)
            hip = 0.5 * (self.data.xpos[self.femur["r"]] + self.data.xpos[self.femur["l"]])
            q[self.root:self.root + 3] = hip_target_world - hip
        self.couple(q)
        self.forward(q)
        return q

    def solve_leg(self, q: np.ndarray, s: str, spindle_world: np.ndarray, ankle: float, pedal_top: float,
                  iters: int = 30, tol: float = 1e-8) -> float:
        """Ankle of side ``s`` at ``ankle`` (rad), then Gauss-Newton on hip flexion, adduction and
        rotation, knee and subtalar angle so that the ball of the foot rests on the pedal platform
        (``pedal_top`` above the spindle at ``spindle_world``, pitched like the foot) with the foot
        pointing forward and its sole level across; ``q`` is updated in place.
        Returns the remaining residual (m, rad)."""
        adr, rng = self.leg_qadr[s], self.leg_range[s]
        q[adr[ANKLE]] = float(np.clip(ankle, rng[ANKLE][0], rng[ANKLE][1]))
        free = [k for k in range(len(adr)) if k != ANKLE]

        def residual(qq):
            self.couple(qq)
            self.forward(qq)
            c, phi = self.cleat(s), self.foot_pitch(s)
            R = self.data.xmat[self.calcn[s]].reshape(3, 3)
            f, left = R @ self.foot_forward[s], R @ self.foot_left[s]
            return np.array([c[0] - spindle_world[0] - pedal_top * math.sin(phi), c[1] - spindle_world[1],
                             c[2] - spindle_world[2] - pedal_top * math.cos(phi),
                             0.1 * math.atan2(f[1], f[0]), 0.1 * left[2]])

        r = residual(q)
        for _ in range(iters):
            if np.linalg.norm(r) < tol:
                break
            J = np.zeros((5, len(free)))
            for col, k in enumerate(free):
                qq = q.copy()
                qq[adr[k]] += 1e-6
                J[:, col] = (residual(qq) - r) / 1e-6
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            for col, k in enumerate(free):
                q[adr[k]] = float(np.clip(q[adr[k]] + step[col], rng[k][0], rng[k][1]))
            r = residual(q)
        return float(np.linalg.norm(r))


def _start_legs(rider: "RiderModel", q: np.ndarray) -> None:
    for s in SIDES:
        q[rider.leg_qadr[s][HIP]] = 1.2
        q[rider.leg_qadr[s][KNEE]] = 1.0


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _geom_bottom(model, data, g: int) -> float:
    kind, size = model.geom_type[g], model.geom_size[g]
    z, R = data.geom_xpos[g][2], data.geom_xmat[g].reshape(3, 3)
    zrow = np.abs(R[2])
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return z - zrow[2] * size[1] - size[0]
    if kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return z - float(np.sqrt(np.sum((R[2] * size) ** 2)))
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return z - float(zrow @ size)
    aabb = model.geom_aabb[g]
    return z + float(R[2] @ aabb[:3]) - float(zrow @ aabb[3:])


def _targets(crank: float, bb_world: np.ndarray, cfg: PedallingConfig, stance: float) -> dict:
    """Per side: the pedal spindle (world; ``stance`` m left/right of the mid-plane) and the
    ankle angle (rad) at crank angle ``crank``."""
    out = {}
    for s, off, sy in (("r", 0.0, -1.0), ("l", math.pi, 1.0)):
        c = crank + off
        sx, sz = spindle(c, cfg.crank_length)
        out[s] = (bb_world + np.array([sx, sy * stance, sz]), float(ankle_angle(c, cfg)))
    return out


def hip_half_width(rider: "RiderModel") -> float:
    """Half the distance between the hip joint centres in the current pose (feet under the hips)."""
    return 0.5 * float(np.linalg.norm(rider.data.xpos[rider.femur["l"]] - rider.data.xpos[rider.femur["r"]]))


def fit_hip(rider: RiderModel, bb_world: np.ndarray, cfg: PedallingConfig, pedal_top: float,
            bounds: tuple[float, float] = (0.55, 1.05), iters: int = 20) -> float:
    """Distance from the bottom bracket along the seat tube of the hip joint centres that flexes
    the knee ``cfg.knee_bdc`` degrees at bottom dead centre (bisection)."""
    st = math.radians(cfg.seat_tube_angle)
    axis = np.array([-math.cos(st), 0.0, math.sin(st)])
    rider.seated_qpos(bb_world + bounds[0] * axis, math.radians(cfg.pelvis_pitch))
    target, ankle = _targets(math.pi, bb_world, cfg, hip_half_width(rider))["r"]  # right pedal at the bottom
    lo, hi = bounds

    def knee_at(d):
        q = rider.seated_qpos(bb_world + d * axis, math.radians(cfg.pelvis_pitch))
        _start_legs(rider, q)
        res = rider.solve_leg(q, "r", target, ankle, pedal_top)
        return math.degrees(q[rider.leg_qadr["r"][KNEE]]), res

    for _ in range(iters):  # knee flexion decreases as the saddle rises
        mid = 0.5 * (lo + hi)
        knee, res = knee_at(mid)
        if knee > cfg.knee_bdc and res < 1e-4:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def generate(rider: RiderModel, bb_world: np.ndarray, cfg: PedallingConfig | None = None,
             pedal_top: float = 0.02, hip_distance: float | None = None) -> PedallingReference:
    """The pedalling reference for ``rider`` on a crank at ``bb_world`` (bottom bracket, world)."""
    cfg = (cfg or PedallingConfig()).validate()
    st = math.radians(cfg.seat_tube_angle)
    if hip_distance is None:
        hip_distance = fit_hip(rider, bb_world, cfg, pedal_top)
    hip = bb_world + hip_distance * np.array([-math.cos(st), 0.0, math.sin(st)])
    q = rider.seated_qpos(hip, math.radians(cfg.pelvis_pitch))
    stance = hip_half_width(rider)
    root = None if rider.root is None else (q[rider.root:rider.root + 3].copy(), q[rider.root + 3:rider.root + 7].copy())
    # Every body joint except the free root: legs solved per frame, the rest held.
    body_adr = rider.body_qpos_addresses()
    names = _qpos_names(rider.model, body_adr)
    crank = np.arange(cfg.frames_per_cycle) * 2 * math.pi / cfg.frames_per_cycle
    qs, kps, pitches = [], [], []
    angles = {f"{k}_{s}": [] for k in ("hip_flexion", "knee_flexion", "ankle") for s in SIDES}
    _start_legs(rider, q)
    for c in crank:
        tg = _targets(float(c), bb_world, cfg, stance)
        for s in SIDES:
            res = rider.solve_leg(q, s, tg[s][0], tg[s][1], pedal_top)
            if res > 1e-3:
                raise ValueError(f"pedalling IK did not converge for side {s} at crank {math.degrees(c):.0f} deg "
                                 f"(residual {res:.2e}): the pedals are out of the leg's reach")
        rider.couple(q)
        rider.forward(q)
        qs.append(q[body_adr].copy())
        kps.append(rider.keypoint_positions())
        pitches.append([rider.foot_pitch(s) for s in SIDES])
        for s in SIDES:
            h, k, a = (q[rider.leg_qadr[s][i]] for i in (HIP, KNEE, ANKLE))
            angles[f"hip_flexion_{s}"].append(math.degrees(h))
            angles[f"knee_flexion_{s}"].append(math.degrees(k))
            angles[f"ankle_{s}"].append(math.degrees(a))
    origin = rider.data.xpos[rider.frame_body].copy()
    return PedallingReference(
        config=cfg, crank=crank, joint_names=names, qpos=np.array(qs),
        root_pos=(root[0] - origin) if root else np.zeros(3), root_quat=root[1] if root else np.array([1.0, 0, 0, 0]),
        keypoint_names=[n for n, _, _ in rider.keypoints], keypoints=np.array(kps), pedal_pitch=np.array(pitches),
        hip_position=hip - origin, angles={k: np.array(v) for k, v in angles.items()},
    )


def _qpos_names(model: mujoco.MjModel, adrs: Sequence[int]) -> list[str]:
    by_adr: Mapping[int, str] = {}
    for j in range(model.njnt):
        by_adr[int(model.jnt_qposadr[j])] = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
    return [by_adr.get(a, f"qpos{a}") for a in adrs]
