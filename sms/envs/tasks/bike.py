"""bike: the whole body pedals an upright bicycle, tracking a synthetic pedalling reference.

The body sits on the saddle, hands on the handlebar grips, feet on the pedals
(:class:`sms.envs.props.Bicycle`, ``road`` mode by default: the bicycle rolls
forward by gear ratio x wheel circumference per crank revolution).  The reference
(:mod:`sms.envs.reference.pedalling`) is generated once after compiling by inverse
kinematics on the body itself, and the bicycle is fitted to the body like a bike
fit (the rules and what they give are in that module's docstring):

* crank length from the leg: Too & Williams (2018, Human Power eJournal 25),
  ``CAL = 238 - 0.25 TotLeg + 0.3 LowLeg`` (mm; hip and knee joint centres' heights
  over the floor, from the compiled body's HJC-KJC-AJC sites and soles): 159.4 mm for
  myo-sim's legs.  Martin & Spirduso's (2001) 20.5 % of leg length is reported beside it;
* saddle height (bottom-bracket centre to the saddle top) such that the most extended
  knee of the cycle is flexed ``knee_extension`` = 40 deg (3D bike-fit norms: 32-42 deg,
  Sensors 2021, 21:4473);
* saddle under the pelvis, grips in the palms (the fingers closed on them), pedals
  under the feet.

``task.options.crank_length`` (m, 0.1-0.2) and ``task.options.saddle_height`` (m, 0.5-1.0)
override the fit (``python -m sms.train +task=bike +task.options.crank_length=0.17``);
:attr:`Bike.fit` reports what was used.

The ``static_activation`` switch starts every muscle at the activation that holds the start
pose at rest with the stage's welds (static optimisation, :mod:`sms.envs.body.statics`)
instead of 0; ``postural_tone`` adds that activation to the policy's excitation at every
step of the episode.

Three MuJoCo weld equalities hold the rider (``saddle_weld``, ``hand_weld``,
``foot_weld`` switches of the stage, true or false; switched through ``eq_active`` at every
episode start, so a stage can relax them): pelvis to saddle, hands to grips
(when relaxed, the grips collide and the hands hold them by contact and grip:
the last stage), feet to pedals (pedal cleats; when relaxed, the feet press the
pedal platforms by contact: the last stage).  The keypoints that an active weld
holds rigidly (pelvis and hip joint centres with the saddle, heels with the pedals:
:meth:`Bike.welded_keypoints`) are reported apart from the free ones.

Reward terms (weighted per stage in ``conf/curriculum/bike.yaml``; pure functions of
:meth:`Bike.reward_inputs` in :mod:`sms.envs.rewards.bike`):

* ``tracking``: ``exp(-mean_k |x_k - x*_k|^2 / tracking_sigma^2)`` over the body
  keypoints (lower limbs and upper body) against the reference at the current
  crank phase of the reference clock, in the bicycle's frame (1 on the reference);
* ``upper_body``: ``exp(-|omega_torso|^2 / upper_sigma^2)``, a still trunk;
* ``hands``: ``exp(-(d_r^2 + d_l^2) / hand_sigma^2)``, ``d`` the distance of each
  grip's centre from where the reference holds it in the palm (1 on the reference;
  it can only err where the hands are not welded);
* ``cadence``: ``exp(-((omega_crank - omega*) / cadence_sigma)^2)``;
* ``effort``: minus the mean squared muscle activation.

An episode ends early (failure) when a keypoint is ``max_error`` from its
reference; success is every keypoint within ``tolerance``.  The foot-pedal force
of the evaluation comes from the feet's touch sensors (:attr:`Bike.foot_touch_sensors`),
with the pedals' own touch sensors as a cross-check.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import mujoco
import numpy as np
from dm_control import mjcf
from dm_control.composer.observation import observable

from sms.envs.reference.pedalling import HAND_BODY, SADDLE_HEIGHT_RANGE
from sms.envs.rewards.bike import BikeKernel
from sms.envs.tasks.base import SMSTask, kernel_terms

DEFAULT_TIME_LIMIT = 4.0  # s: five crank revolutions at 75 rpm
SIDES = ("r", "l")
#: the physical range of ``task.options.crank_length`` (m): children's to the longest road cranks
CRANK_LENGTH_RANGE = (0.1, 0.2)
#: weld constraint -> the rider's contact segment it holds (the reference's ``held_by`` names)
WELD_SEGMENTS = {"saddle_weld": "saddle", "hand_weld": "hand", "foot_weld": "foot"}
#: the paper's sensorium without vision (the reference and crank are task observables): proprioception of every
#: joint (position, velocity and acceleration) and muscle, vestibular, touch
SENSES = ("joint_pos", "joint_vel", "joint_acc", "muscle_length", "muscle_velocity", "muscle_force",
          "muscle_activation", "vestibular", "touch")


class Bike(SMSTask):
    reward_terms = kernel_terms(BikeKernel.terms)  # pure functions of reward_inputs: sms/envs/rewards/bike.py

    def __init__(self, walker, arena, bicycle, pedalling=None, crank_source: str = "bicycle geometry",
                 **kwargs):
        from sms.envs.reference.pedalling import PedallingConfig

        self._bicycle = bicycle
        self._pedalling = (pedalling or PedallingConfig(crank_length=bicycle.geometry.crank_length)).validate()
        self._crank_source = crank_source
        if abs(self._pedalling.crank_length - bicycle.geometry.crank_length) > 1e-9:
            raise ValueError(f"pedalling crank_length {self._pedalling.crank_length} differs from the bicycle's "
                             f"{bicycle.geometry.crank_length}")
        model = walker.mjcf_model
        need = {"pelvis": "pelvis", "torso": "torso", **{f"calcn_{s}": f"calcn_{s}" for s in SIDES},
                **{f"hand_{s}": HAND_BODY.format(s=s) for s in SIDES}, **{f"femur_{s}": f"femur_{s}" for s in SIDES}}
        found = {k: model.find("body", v) for k, v in need.items()}
        missing = [need[k] for k, v in found.items() if v is None]
        if missing:
            raise ValueError(f"body {walker.body!r} lacks {missing} for bicycling; use sms_human or myofullbody")
        self._pelvis, self._torso = found["pelvis"], found["torso"]
        self._hands = {s: found[f"hand_{s}"] for s in SIDES}
        self._feet = {s: found[f"calcn_{s}"] for s in SIDES}
        self._foot_touch = {s: [t for t in walker.touch_sensors if _on_body(t.site, found[f"calcn_{s}"])]
                            for s in SIDES}
        self.fit: dict[str, Any] = {}
        # Welds that stages switch on and off: body1 on the bicycle, body2 on the rider.
        eq = arena.mjcf_model.equality
        self._welds = {
            "saddle_weld": [eq.add("weld", name="saddle_weld", body1=bicycle.saddle, body2=self._pelvis)],
            "hand_weld": [eq.add("weld", name=f"hand_weld_{s}", body1=bicycle.grips[s], body2=self._hands[s])
                          for s in SIDES],
            "foot_weld": [eq.add("weld", name=f"foot_weld_{s}", body1=bicycle.pedals[s], body2=self._feet[s])
                          for s in SIDES],
        }
        for s in SIDES:  # the saddle nose sits between the thighs
            arena.mjcf_model.contact.add("exclude", body1=bicycle.saddle, body2=found[f"femur_{s}"])
        super().__init__(walker, arena, **kwargs)
        walker.observables.enable_senses(SENSES)
        self._reference = None
        self._start_crank = 0.0
        self._t0 = 0.0
        self._task_observables = {
            "crank": observable.Generic(self._crank_obs),
            "reference": observable.Generic(self._reference_obs),
        }
        for obs in self._task_observables.values():
            obs.enabled = True

    # --------------------------------------------------------------- options
    def default_constraints(self):
        return {
            "cadence": 75.0,  # rpm of the reference clock (0: hold the start pose)
            "resistance": -1.0,  # N s/m (road) or N m s (trainer); < 0: the bicycle's default
            "tracking_sigma": 0.1,  # m: keypoint error scale of the tracking term
            "upper_sigma": 1.0,  # rad/s: trunk angular speed scale
            "hand_sigma": 0.05,  # m: scale of the grips' distance from where the reference holds them
            "cadence_sigma": 1.0,  # rad/s: crank speed error scale (~10 rpm)
            "max_error": 0.25,  # m: a keypoint this far from its reference ends the episode
            "tolerance": 0.05,  # m: success when every keypoint is this close
        }

    def default_switches(self):
        return {
            "saddle_weld": True,  # pelvis welded to the saddle (false: contact only)
            "hand_weld": True,  # hands welded to the grips (false: the hands hold the grips by contact)
            "foot_weld": True,  # feet welded to the pedals, as cleats (false: pedal contact)
            "random_phase": True,  # episodes start at a random crank angle (false: at top dead centre)
            "static_activation": False,  # muscles start at the activation that holds the start pose at rest (else 0)
            "postural_tone": False,  # that activation is added to the policy's excitation all episode (else 0)
        }

    # ------------------------------------------------------------ attributes
    @property
    def bicycle(self):
        return self._bicycle

    @property
    def pelvis_body(self):
        return self._pelvis

    @property
    def torso(self):
        return self._torso

    @property
    def hands(self) -> dict:
        return dict(self._hands)

    @property
    def feet(self) -> dict:
        return dict(self._feet)

    @property
    def welds(self) -> dict:
        return {k: list(v) for k, v in self._welds.items()}

    @property
    def foot_touch_sensors(self) -> dict:
        """``{"r": [sensor, ...], "l": [...]}``: the body's touch sensors on each foot (calcaneus and toes)."""
        return {s: list(v) for s, v in self._foot_touch.items()}

    def foot_touch(self, physics) -> dict[str, float]:
        """Normal force (N) of each foot's contacts: the sum of its touch sensors (0 for a body without)."""
        return {s: float(sum(np.sum(physics.bind(t).sensordata) for t in sensors))
                for s, sensors in self._foot_touch.items()}

    def welded_keypoints(self, switches: Mapping[str, bool] | None = None) -> list[str]:
        """Keypoints held rigidly by the welds switched on in ``switches`` (default: the stage's)."""
        c = self.switches if switches is None else switches
        return self._reference.held_keypoints([seg for w, seg in WELD_SEGMENTS.items() if c[w]])

    def free_keypoints(self, switches: Mapping[str, bool] | None = None) -> list[str]:
        welded = set(self.welded_keypoints(switches))
        return [n for n in self._reference.keypoint_names if n not in welded]

    @property
    def reference(self):
        """The :class:`~sms.envs.reference.pedalling.PedallingReference` (after compiling)."""
        return self._reference

    @property
    def keypoint_index(self) -> list[tuple[int, int]]:
        """``(kind, id)`` of each keypoint, in the reference's order: kind 0 a site, else a body (after compiling)."""
        return list(self._kp_index)

    @property
    def grip_in_hand(self) -> dict:
        """``{"r": (3,), "l": (3,)}``: where each palm holds its grip's centre, in the hand body's frame."""
        return {s: np.asarray(v).copy() for s, v in self._grip_in_hand.items()}

    @property
    def start_crank(self) -> float:
        """Crank angle (rad) of the reference clock at this episode's start."""
        return self._start_crank

    @property
    def episode_start_time(self) -> float:
        """Physics time at this episode's start (the reference clock's zero)."""
        return self._t0

    @property
    def target_omega(self) -> float:
        return self.constraints["cadence"] * 2.0 * math.pi / 60.0

    @property
    def task_observables(self):
        return self._task_observables

    # ------------------------------------------------------------- reference
    def reference_crank(self, physics, t: float | None = None) -> float:
        """Crank angle of the reference clock at episode time ``t`` (default: now)."""
        t = physics.data.time - self._t0 if t is None else t
        return self._start_crank + self.target_omega * t

    def keypoints(self, physics) -> np.ndarray:
        """Body keypoints in the bicycle frame, in the reference's order."""
        origin = np.asarray(physics.bind(self._bicycle.frame).xpos)
        return np.array([(physics.data.site_xpos[i] if kind == 0 else physics.data.xpos[i]) - origin
                         for kind, i in self._kp_index])

    def reference_keypoints(self, physics, t: float | None = None) -> np.ndarray:
        return self._reference.keypoints_at(self.reference_crank(physics, t))

    def tracking_error(self, physics) -> float:
        """Largest keypoint distance from the reference (m)."""
        return float(np.max(np.linalg.norm(self.keypoints(physics) - self.reference_keypoints(physics), axis=-1)))

    def reward_inputs(self, physics) -> dict:
        """The body's keypoints, the reference clock and the raw speeds of :mod:`sms.envs.rewards.bike`."""
        w = np.asarray(physics.bind(self._torso).cvel)[:3]
        d2 = sum(float(np.sum((self.grip_holds(physics, s) - physics.bind(self._bicycle.grips[s]).xpos) ** 2))
                 for s in SIDES)
        act = physics.bind(self._walker.actuators).act
        return {
            "keypoints": self.keypoints(physics).reshape(-1),
            "time": physics.data.time - self._t0,
            "start_crank": self._start_crank,
            "crank_velocity": self._bicycle.crank_velocity(physics),
            "trunk_spin": float(w @ w),
            "hand_distance": d2,
            "effort": float(np.mean(np.square(act))),
        }

    def grip_holds(self, physics, side: str) -> np.ndarray:
        """Where hand ``side`` holds its grip's centre in the reference (world): the palm's grip point."""
        hand = physics.bind(self._hands[side])
        local = self._grip_in_hand.get(side, np.zeros(3))
        return np.asarray(hand.xpos) + np.asarray(hand.xmat).reshape(3, 3) @ local

    def _crank_obs(self, physics):
        c = self._bicycle.crank_angle(physics)
        ref = self.reference_crank(physics)
        return np.array([math.cos(c), math.sin(c), self._bicycle.crank_velocity(physics), math.cos(ref),
                         math.sin(ref), self.target_omega])

    def _reference_obs(self, physics):
        if self._reference is None:
            return np.zeros(3 * len(self._kp_index))
        dt = self.control_timestep
        t = physics.data.time - self._t0 + dt
        return (self.reference_keypoints(physics, t) - self.keypoints(physics)).ravel()

    # ------------------------------------------------------------- compiling
    def after_compile(self, physics, random_state):
        from sms.envs.props.bicycle import GRIP_RADIUS, PEDAL_TOP
        from sms.envs.reference.pedalling import (RiderModel, crank_length_martin, crank_length_too_williams,
                                                  generate, leg_lengths)

        m = physics.model.ptr
        frame = mjcf.get_attachment_frame(self._walker.mjcf_model)
        self._root_adr = int(physics.bind(frame.freejoint).qposadr) if frame.freejoint is not None else None
        self._root_dof = int(physics.bind(frame.freejoint).dofadr) if frame.freejoint is not None else None
        prefix = self._walker.mjcf_model.namescope.name + "/"
        frame_id = int(physics.bind(self._bicycle.frame).element_id)
        # Generate with the bicycle at rest at its origin (crank 0).
        rider = RiderModel(m, prefix, self._root_adr, frame_body=frame_id)
        rider.forward(m.qpos0.copy())
        bb_world = rider.data.xpos[frame_id] + self._bicycle.bb_position
        self._reference = ref = generate(rider, bb_world, self._pedalling, pedal_top=PEDAL_TOP,
                                         grip_radius=GRIP_RADIUS)
        self.kernel = BikeKernel(ref.keypoints)
        self._body_adr = np.array(rider.body_qpos_addresses())
        jnt_of_adr = {int(m.jnt_qposadr[j]): j for j in range(m.njnt)}
        self._body_dof = np.array([int(m.jnt_dofadr[jnt_of_adr[a]]) for a in self._body_adr])
        self._kp_index = [(kind, i) for _, kind, i in rider.keypoints]
        # Bike fit, from the pose at crank 0: saddle under the pelvis, grips in the palms, pedals under the feet.
        q = m.qpos0.copy()
        q[self._body_adr] = ref.qpos[0]
        if self._root_adr is not None:
            q[self._root_adr:self._root_adr + 3] = ref.root_pos + rider.data.xpos[frame_id]
            q[self._root_adr + 3:self._root_adr + 7] = ref.root_quat
        rider.forward(q)
        origin = rider.data.xpos[frame_id]
        grip = {s: ref.grips[s] if s in ref.grips else rider.data.xpos[int(physics.bind(self._hands[s]).element_id)] - origin
                for s in SIDES}
        self._grip_in_hand = dict(ref.grip_in_hand)
        cleat = {s: rider.cleat(s) - origin for s in SIDES}
        grip_xz = (0.5 * float(grip["r"][0] + grip["l"][0]), 0.5 * float(grip["r"][2] + grip["l"][2]))
        self._bicycle.fit(
            physics,
            saddle=(float(ref.saddle_position[0]), float(ref.saddle_position[2])),
            grips=grip_xz,
            grip_half_width=0.5 * float(grip["l"][1] - grip["r"][1]),
            pedal_offset=0.5 * float(cleat["l"][1] - cleat["r"][1]),
        )
        legs = leg_lengths(m, prefix)
        cfg = self._pedalling
        r = ref.ranges("r")
        self.fit = {
            "crank_length": float(cfg.crank_length),
            "crank_length_source": self._crank_source,
            "crank_length_too_williams": crank_length_too_williams(legs),
            "crank_length_martin": crank_length_martin(legs),
            "legs": {"thigh": legs.thigh, "shank": legs.shank, "ankle_height": legs.ankle_height,
                     "total": legs.total, "lower": legs.lower},
            "saddle_height": float(ref.saddle_height),
            "saddle_height_source": ("task.options.saddle_height" if cfg.saddle_height is not None
                                     else f"most extended knee {cfg.knee_extension:g} deg over the cycle"),
            "knee_extension": r["knee_min"], "knee_flexion_max": r["knee_max"],
            "hip_distance": float(ref.hip_distance), "hip_position": ref.hip_position.tolist(),
            "saddle": [float(ref.saddle_position[0]), float(ref.saddle_position[2])], "grips": list(grip_xz),
            "grip_half_width": 0.5 * float(grip["l"][1] - grip["r"][1]),
            "pedal_offset": 0.5 * float(cleat["l"][1] - cleat["r"][1]),
        }
        # Weld relative poses, and where each palm holds its grip, from the fitted, posed state (the bicycle's
        # grips are symmetric: each sits within ~0.1 mm of its palm's grip point).
        with physics.reset_context():
            self._pose(physics, 0.0, velocity=False)
        for s in SIDES:
            hand, grip_body = physics.bind(self._hands[s]), physics.bind(self._bicycle.grips[s])
            self._grip_in_hand[s] = np.asarray(hand.xmat).reshape(3, 3).T @ (grip_body.xpos - hand.xpos)
        for welds in self._welds.values():
            for w in welds:
                _set_weld_relpose(physics, w)

    # ---------------------------------------------------------------- poses
    def _pose(self, physics, crank: float, velocity: bool = True) -> None:
        """Body on the reference and bicycle at ``crank`` (velocities at the cadence if ``velocity``)."""
        ref = self._reference
        omega = self.target_omega if velocity else 0.0
        self._bicycle.set_crank(physics, crank, omega, pedal_pitch=ref.pedal_pitch_at(crank))
        physics.forward()
        origin = np.asarray(physics.bind(self._bicycle.frame).xpos).copy()
        physics.data.qpos[self._body_adr] = ref.qpos_at(crank)
        physics.data.qvel[self._body_dof] = ref.qvel_at(crank, omega)
        if self._root_adr is not None:
            physics.data.qpos[self._root_adr:self._root_adr + 3] = ref.root_pos + origin
            physics.data.qpos[self._root_adr + 3:self._root_adr + 7] = ref.root_quat
            v = np.zeros(6)
            if velocity and self._bicycle.slide_joint is not None:
                v[0] = self._bicycle.geometry.development * omega / (2 * math.pi)
            physics.data.qvel[self._root_dof:self._root_dof + 6] = v
        physics.data.act[:] = 0.0
        physics.forward()

    def pose_on_reference(self, physics, t: float) -> None:
        """Put body and bicycle where the reference is at episode time ``t`` (for tests and evaluation)."""
        physics.data.time = self._t0 + t
        self._pose(physics, self.reference_crank(physics, t))

    # ------------------------------------------------------------ evaluation
    @property
    def reference_time(self) -> float:
        """Episode time at which the reference clock starts (replays add their time to it)."""
        return 0.0

    def set_reference_state(self, physics, t: float) -> None:
        self.pose_on_reference(physics, t)

    def replay_to(self, physics, t: float) -> None:
        """Kinematic replay: body and bicycle posed on the reference at episode time ``t``."""
        self.pose_on_reference(physics, t)

    # ---------------------------------------------------------------- steps
    def initialize_episode(self, physics, random_state):
        super().initialize_episode(physics, random_state)
        c, on_off = self.constraints, self.switches
        for name, welds in self._welds.items():
            on = on_off[name]
            for w in welds:
                i = int(physics.bind(w).element_id)
                physics.model.eq_active0[i] = on
                physics.data.eq_active[i] = on
        grip_contact = 0 if on_off["hand_weld"] else 1
        for geom in self._bicycle.grip_geoms.values():
            physics.bind(geom).conaffinity = grip_contact
        if c["resistance"] >= 0:
            self._bicycle.set_resistance(physics, c["resistance"])
        self._start_crank = float(random_state.uniform(0, 2 * math.pi)) if on_off["random_phase"] else 0.0
        self._t0 = float(physics.data.time)
        self._pose(physics, self._start_crank)
        self.start_activation(physics)


def _set_weld_relpose(physics, weld) -> None:
    """Make ``weld`` hold body2 where it is now relative to body1 (anchor at body2's origin)."""
    m, d = physics.model.ptr, physics.data.ptr
    i = int(physics.bind(weld).element_id)
    b1, b2 = m.eq_obj1id[i], m.eq_obj2id[i]
    R1 = d.xmat[b1].reshape(3, 3)
    rel = np.zeros(4)
    q1inv = np.zeros(4)
    mujoco.mju_negQuat(q1inv, d.xquat[b1])
    mujoco.mju_mulQuat(rel, q1inv, d.xquat[b2])
    data = m.eq_data[i]
    data[0:3] = 0.0  # anchor: body2's origin
    data[3:6] = R1.T @ (d.xpos[b2] - d.xpos[b1])
    data[6:10] = rel


def _on_body(site, body) -> bool:
    """Whether the MJCF element ``site`` is on ``body`` or a body below it."""
    e = getattr(site, "parent", None)
    while e is not None:
        if e is body:
            return True
        e = getattr(e, "parent", None)
    return False


_LEGS: dict[str, Any] = {}


def body_leg_lengths(body: str):
    """:func:`~sms.envs.reference.pedalling.leg_lengths` of ``body``'s right leg, from its converted model
    compiled alone (memoised per converted model)."""
    from sms.envs.body import load_body
    from sms.envs.reference.pedalling import leg_lengths

    converted = load_body(body).converted
    if converted.key not in _LEGS:
        _LEGS[converted.key] = leg_lengths(mujoco.MjModel.from_xml_path(str(converted.xml_path)))
    return _LEGS[converted.key]


def _length_option(name: str, value, bounds: tuple[float, float], what: str) -> float | None:
    if value is None:
        return None
    lo, hi = bounds
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise ValueError(f"task.options.{name} must be a number in [{lo}, {hi}] m ({what}), got {value!r}")
    return float(value)


def _dataclass_options(cls, options: Mapping[str, Any] | None, what: str):
    options = dict(options or {})
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = set(options) - set(fields)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {sorted(unknown)}; valid choices: {', '.join(fields)}")
    for k, v in list(options.items()):
        if isinstance(v, list):
            options[k] = tuple(v)
    return cls(**options)


def build(body: str, senses=None, mode: str = "road", bicycle: Mapping[str, Any] | None = None,
          pedalling: Mapping[str, Any] | None = None, crank_length: float | None = None,
          saddle_height: float | None = None, **options):
    """The bike task on ``body``.  ``crank_length`` (m; default: fitted to the body's legs,
    :func:`~sms.envs.reference.pedalling.fitted_crank_length`) and ``saddle_height`` (m, bottom-bracket
    centre to saddle top; default: fitted to the most extended knee) override the bike fit;
    ``bicycle``/``pedalling``: :class:`BicycleGeometry` / :class:`PedallingConfig` overrides."""
    from sms.envs.arenas import FloorArena
    from sms.envs.props.bicycle import Bicycle, BicycleGeometry
    from sms.envs.reference.pedalling import PedallingConfig, fitted_crank_length
    from sms.envs.walker import MuscleWalker

    crank_length = _length_option("crank_length", crank_length, CRANK_LENGTH_RANGE, "crank arm: bottom bracket "
                                  "to pedal spindle; default: fitted to the legs")
    saddle_height = _length_option("saddle_height", saddle_height, SADDLE_HEIGHT_RANGE, "bottom-bracket centre to "
                                   "saddle top; default: fitted to the most extended knee")
    for what, given in (("bicycle", bicycle), ("pedalling", pedalling)):
        for key, option in (("crank_length", "crank_length"), ("saddle_height", "saddle_height")):
            if key in (given or {}):
                raise ValueError(f"task.options.{what}.{key} is not an option: set task.options.{option}")
    geometry = _dataclass_options(BicycleGeometry, bicycle, "bicycle")
    walker = MuscleWalker(body=body, senses=senses)
    if not walker.is_free:
        raise ValueError(f"body {body!r} is fixed to the world; bicycling needs a free body (sms_human, myofullbody)")
    if crank_length is None:
        crank_length, source = fitted_crank_length(body_leg_lengths(body)), "Too & Williams 2018 (fitted to the legs)"
    else:
        source = "task.options.crank_length"
    geometry = dataclasses.replace(geometry, crank_length=crank_length)
    ped = dict(pedalling or {}, crank_length=crank_length, saddle_height=saddle_height)
    ped = _dataclass_options(PedallingConfig, ped, "pedalling")
    arena = FloorArena(size=(40.0, 10.0))
    bike = Bicycle(geometry=geometry, mode=mode)
    arena.attach(bike)
    arena.attach_walker(walker)
    return Bike(walker, arena, bike, pedalling=ped, crank_source=source, **options), DEFAULT_TIME_LIMIT


from sms.envs.tasks import TaskEntry  # noqa: E402  (the registry discovers ``TASK``)

TASK = TaskEntry(build, default_body="myofullbody", description=__doc__.splitlines()[0],
                 metrics=("tracking_error",),  # tracking_error(): the largest keypoint distance
                 evaluator="sms.evaluation.bike")
