"""walk: track a human walking reference (motion capture) with the whole body on a flat floor.

The reference (:mod:`sms.envs.reference`; default: pybullet's DeepMimic walking
clip retargeted to SMS-Human, 0.98 m/s, 1.27 s stride) gives, at every instant,
body keypoints (pelvis, hips, knees, ankles, heels, toes, lumbar, thorax,
head, shoulders, elbows, wrists), the body's joint angles and the pelvis pose.
Each episode starts in the reference state at a random phase (reference state
initialisation) and the reference plays at ``playback`` times real time
(0 in the first stage: hold the pose and balance).  Non-critical joints
(fingers, wrists, forearm rotation, eyes, jaw) have their range limited to
``noncritical_range`` around the neutral pose in every stage, as in the paper.

Reward terms (weighted per stage in ``conf/curriculum/walk.yaml``):
``keypoints`` exp(-mean squared keypoint distance / keypoint_scale^2),
``joint_pose`` exp(-mean squared joint-angle error / joint_scale^2),
``root_velocity`` exp(-|v_xy - v_ref_xy|^2 / velocity_scale^2),
``root_position`` exp(-|p_ref_xy - p_xy|^2 / root_scale^2) of the pelvis in the world (weight 0 unless a
stage gives it one: it ties a body that steps in place to the reference's progress),
``upright`` mean cosine between torso/head up axes and the vertical,
``effort`` minus the mean squared muscle activation, ``alive`` 1 per step.
The episode ends early on a fall (pelvis below ``fall_height``) or when the
mean keypoint distance exceeds ``max_keypoint_error`` (the stage's tolerance), or (``lag``) when the
pelvis is more than ``max_root_error`` from the reference pelvis horizontally in the world (default inf:
never; MuscleMimic ends episodes at 0.5 m, KINESIS at 0.15 m on any body).

Switches (per stage): ``quiet_stance`` makes the reference, and so the start, the
body's quiet standing pose (the neutral pose facing +x, feet flat on the floor; one
still frame) instead of the clip; ``static_activation`` starts every muscle at the
activation that holds the start pose at rest (static optimisation,
:mod:`sms.envs.body.statics`) instead of 0; ``postural_tone`` adds that activation to
the policy's excitation at every step (a feedforward tone: exciting nothing holds the
start pose, and the policy learns the corrections); ``gait_initiation`` makes the reference
the quiet stance walking into the clip (:func:`sms.envs.reference.gait_initiation`: over
``initiation_time`` s the clip's clock speeds up from 0 to real time and the pose blends from
the stance into the clip, which starts at ``initiation_phase``), and every episode starts in
the stance, still.  ``reference_activation`` (with ``static_activation``) solves the start
activation against the start's velocities and the reference's acceleration (inverse dynamics with the ground's
contact forces among the unknowns: the static-optimisation step of computed muscle control,
:func:`sms.envs.body.statics.inverse_dynamics_activations`) instead of at rest, and lowers a start from the
clip onto the floor (its poses float ~1.2 cm above it on ``myolegs``): reference state initialisation with
the muscles already doing what the frame needs (the ``postural_tone`` stays the activation at rest).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from dm_control.composer.observation import observable

from sms.envs.reference import Reference, gait_initiation, load_reference
from sms.envs.reference.keypoints import add_keypoint_sites
from sms.envs.reference.retarget import is_noncritical
from sms.envs.rewards.walk import WalkKernel
from sms.envs.tasks.base import SMSTask, kernel_terms
from sms.geometry import mat_to_quat, mj_quat_to_mat

DEFAULT_TIME_LIMIT = 4.0  # s: three strides of the default clip
#: the paper's sensorium without vision (walking has no visual goal): vestibular, proprioception of every
#: joint (position, velocity and acceleration) and muscle, touch
SENSES_ON = ("vestibular", "joint_pos", "joint_vel", "joint_acc", "muscle_length", "muscle_velocity",
             "muscle_force", "muscle_activation", "touch")

#: the eight joint angles of the paper's Fig. 4b (right side): name -> joint, or a pelvis angle
EVAL_ANGLES = {
    "pelvis_tilt": "pelvis:tilt", "pelvis_list": "pelvis:list", "hip_flexion": "hip_flexion_r",
    "knee": "knee_angle_r", "ankle": "ankle_angle_r", "lumbar_flexion": "flex_extension",
    "shoulder": "shoulder_elv_r", "elbow": "elbow_flexion_r",
}
#: joints plotted in the spine micro-motion panel (Fig. 4e) and the deep muscles
SPINE_JOINTS = ("L4_L5_LB", "L4_L5_AR", "neck_lateral_bending", "neck_axial_rotation")
DEEP_MUSCLES = ("fdl_r", "IO1_r")


class Walk(SMSTask):
    reward_terms = kernel_terms(WalkKernel.terms)  # pure functions of reward_inputs: sms/envs/rewards/walk.py
    default_weights = WalkKernel.default_weights

    def __init__(self, walker, arena, reference: Reference, **kwargs):
        self._sites = add_keypoint_sites(walker.mjcf_model, [k for k in reference.keypoint_names])
        self._kp_names = [k for k in reference.keypoint_names if k in self._sites]
        if not self._kp_names:
            raise ValueError(f"body {walker.body!r} has none of the reference's keypoints "
                             f"({', '.join(reference.keypoint_names)})")
        self._kp_index = np.array([reference.keypoint_names.index(k) for k in self._kp_names])
        self._kp_site_list = [self._sites[k] for k in self._kp_names]
        super().__init__(walker, arena, **kwargs)
        self._reference = reference.resample(self.control_timestep)
        body_joints = [j.name for j in walker.joints]
        self._all_joint_idx = [i for i, n in enumerate(body_joints) if n in self._reference.joint_names]
        if not self._all_joint_idx:
            raise ValueError(f"{reference.source}: none of the reference's joints is a joint of body "
                             f"{walker.body!r} (the reference has {', '.join(reference.joint_names[:5])}, ...)")
        self._all_ref_idx = self._reference.joint_index([body_joints[i] for i in self._all_joint_idx])
        tracked = [i for i in self._all_joint_idx if not is_noncritical(body_joints[i])]
        self._tracked_joints = [walker.joints[i] for i in tracked]
        self._tracked_ref_idx = self._reference.joint_index([body_joints[i] for i in tracked])
        self._noncritical = [j for j in walker.joints if is_noncritical(j.name)]
        self.kernel = WalkKernel(has_joints=bool(self._tracked_joints))
        self._pelvis = walker.mjcf_model.find("body", "pelvis")
        self._upright_bodies = [b for b in (walker.mjcf_model.find("body", n) for n in ("torso", "head")) if b is not None]
        if not self._upright_bodies:
            self._upright_bodies = [self._pelvis]
        self._t = 0.0
        self._stance = None  # the quiet standing pose as a still reference (after compiling)
        self._initiation = None  # the stance walking into the clip (gait_initiation; built on first use)
        self._frame_memo = None  # (t, frame): the reference observable's next frame is after_step's frame
        self._views = None  # _Views of the physics in use (index arrays into its MjData)
        self.current_frame = self._reference.frame(0.0)
        walker.observables.enable_senses(SENSES_ON)
        self._task_observables = {
            "phase": observable.Generic(self._phase_obs),
            "reference": observable.Generic(self._reference_obs),
        }
        for obs in self._task_observables.values():
            obs.enabled = True

    # ------------------------------------------------------------- config
    def apply_stage(self, reward_weights, constraints, switches=None) -> None:
        before = dict(self.reward_weights), dict(self.constraints), dict(self.switches)
        super().apply_stage(reward_weights, constraints, switches)
        try:
            self._check_stage()
        except ValueError:  # a refused stage leaves the task as it was
            for now, then in zip((self.reward_weights, self.constraints, self.switches), before):
                now.clear()
                now.update(then)
            raise
        self._initiation = None  # (its constraints may have changed)

    def _check_stage(self) -> None:
        c = self.constraints
        if c["keypoint_frame"] not in (0.0, 1.0):
            raise ValueError(f"constraint keypoint_frame of task walk must be 0 (world) or 1 (pelvis), "
                             f"got {c['keypoint_frame']:g}")
        if not (np.isfinite(c["initiation_time"]) and c["initiation_time"] >= 0):
            raise ValueError(f"constraint initiation_time of task walk must be seconds >= 0, got {c['initiation_time']:g}")
        if not c["max_root_error"] > 0:  # (inf: off)
            raise ValueError(f"constraint max_root_error of task walk must be metres > 0 (inf: never), "
                             f"got {c['max_root_error']:g}")
        if not (np.isfinite(c["root_scale"]) and c["root_scale"] > 0):
            raise ValueError(f"constraint root_scale of task walk must be metres > 0, got {c['root_scale']:g}")
        if not 0.0 <= c["initiation_phase"] < 1.0:
            raise ValueError(f"constraint initiation_phase of task walk must be in [0, 1), got {c['initiation_phase']:g}")
        if self.switches.get("reference_activation") and not self.switches.get("static_activation"):
            raise ValueError("switch reference_activation of task walk chooses how the start activation is solved: "
                             "it needs static_activation on")
        if self.switches.get("quiet_stance") and self.switches.get("gait_initiation"):
            raise ValueError("switches quiet_stance and gait_initiation of task walk exclude each other (the "
                             "reference is the still stance, or the stance walking into the clip): turn one off")

    def default_switches(self):
        return {
            "quiet_stance": False,  # the reference is the body's quiet standing pose (one still frame), not the clip
            "static_activation": False,  # muscles start at the activation that holds the start pose (else 0)
            "postural_tone": False,  # that activation is added to the policy's excitation all episode (else 0)
            # the reference is the quiet stance walking into the clip over initiation_time s (episodes start in
            # the stance, still, whatever init_phase_max), not the clip from a random phase
            "gait_initiation": False,
            # the reference observation compares keypoints in the world even when keypoint_frame is 1: a body that
            # falls behind the reference sees how far (the pelvis' lag in every keypoint's xy), where the pelvis
            # frame hides it; the reward and the endings keep keypoint_frame's comparison
            "reference_in_world": False,
            # with static_activation: the start activation is the one that gives the start state the reference's
            # acceleration (inverse dynamics at the reference's velocities, the static-optimisation step of computed
            # muscle control), not the one that holds the start pose at rest (postural_tone's stays that one)
            "reference_activation": False,
        }

    def default_constraints(self):
        return {
            "keypoint_scale": 0.15,  # m: keypoint reward exp(-mean d^2 / scale^2)
            "joint_scale": 0.5,  # rad: joint-pose reward scale
            "velocity_scale": 0.5,  # m/s: root velocity reward scale
            "max_keypoint_error": 0.30,  # m: mean keypoint distance that ends the episode (stage tolerance)
            # m: the pelvis' horizontal distance from the reference pelvis, in the world, that ends the episode
            # (failure 'lag'; inf: never), and the width of the root_position reward exp(-d^2 / root_scale^2)
            "max_root_error": float("inf"),
            "root_scale": 0.5,
            "fall_height": 0.55,  # m: pelvis height below which the body has fallen
            "tolerance": 0.10,  # m: mean keypoint distance counted as success
            "playback": 1.0,  # reference time per real time (0: hold the initial pose)
            "init_phase_max": 1.0,  # initial phase drawn uniformly in [0, init_phase_max)
            "noncritical_range": 0.1,  # rad: range of fingers, wrists, forearm rotation, eyes, jaw around neutral
            # 0: keypoints are compared in the world; 1: each relative to its own pelvis' horizontal position (the
            # body's, the reference's), so a body that falls behind a walking reference is judged on its pose and
            # the root_velocity term on its progress (keypoints, success, the tracking failure, the observation)
            "keypoint_frame": 0.0,
            # gait_initiation: seconds over which the clip's clock speeds up from 0 to real time and the pose
            # blends from the stance into the clip, and the clip's phase it starts at (0.2: the left foot in
            # mid-swing, the feet side by side, of the default clip)
            "initiation_time": 1.0,
            "initiation_phase": 0.2,
        }

    @property
    def reference(self) -> Reference:
        """The reference the episodes track: the clip, with ``quiet_stance`` the quiet standing pose, with
        ``gait_initiation`` that stance walking into the clip."""
        stance, initiation = self.switches.get("quiet_stance"), self.switches.get("gait_initiation")
        if (stance or initiation) and self._stance is None:
            raise RuntimeError("the quiet stance is measured on the compiled body: reset the environment first")
        if stance:
            return self._stance
        if initiation:
            if self._initiation is None:  # (reset by apply_stage and after_compile)
                ref = gait_initiation(self._stance, self._reference, start_phase=self.constraints["initiation_phase"],
                                      seconds=self.constraints["initiation_time"])
                self._initiation = self._kinematic_keypoints(ref)
            return self._initiation
        return self._reference

    @property
    def clip(self) -> Reference:
        """The motion clip (whatever the stage's ``quiet_stance``)."""
        return self._reference

    @property
    def keypoint_names(self) -> list[str]:
        return list(self._kp_names)

    @property
    def keypoint_sites(self) -> list:
        return list(self._kp_site_list)

    @property
    def pelvis_body(self):
        return self._pelvis

    @property
    def keypoint_reference_index(self) -> np.ndarray:
        """Row of each of :attr:`keypoint_sites` in the reference's keypoints."""
        return self._kp_index.copy()

    @property
    def tracked_joints(self) -> list:
        """The joints whose angles the ``joint_pose`` term tracks (the non-critical ones left out)."""
        return list(self._tracked_joints)

    @property
    def tracked_reference_index(self) -> np.ndarray:
        """Column of each of :attr:`tracked_joints` in the reference's ``qpos``."""
        return np.asarray(self._tracked_ref_idx).copy()

    @property
    def upright_bodies(self) -> tuple[list, np.ndarray]:
        """The bodies of the ``upright`` term and each one's up axis in its own frame (``(B, 3)``)."""
        return list(self._upright_bodies), self._up_local.copy()

    @property
    def task_observables(self):
        return self._task_observables

    @property
    def reference_time(self) -> float:
        return self._t

    # ------------------------------------------------------- observations
    def _phase_obs(self, physics):
        ph = 2 * np.pi * self.current_frame.phase
        return np.array([np.sin(ph), np.cos(ph)])

    def _reference_obs(self, physics):
        nxt = self._frame(self._t + self.control_timestep * self.constraints["playback"])
        kp = self.keypoint_positions(physics)
        d = nxt.keypoints[self._kp_index] - kp
        if self.constraints["keypoint_frame"] and not self.switches.get("reference_in_world"):
            d[:, :2] -= nxt.root_pos[:2] - self.views(physics).pelvis_xy()  # each relative to its pelvis' xy
        return d.reshape(-1)

    # ----------------------------------------------------------- geometry
    def _frame(self, t: float):
        """``reference.frame(t)``, remembered for the last ``t`` (frames are never modified)."""
        ref = self.reference
        memo = self._frame_memo
        if memo is not None and memo[0] == t and memo[2] is ref:
            return memo[1]
        frame = ref.frame(t)
        self._frame_memo = (t, frame, ref)
        return frame

    def views(self, physics) -> "_Views":
        """Index arrays of the task's sites, joints, bodies and muscles into ``physics``'s arrays."""
        views = self._views
        if views is None or views.data is not physics.data.ptr:
            views = self._views = _Views(self, physics)
        return views

    def keypoint_positions(self, physics) -> np.ndarray:
        return self.views(physics).keypoints()

    def reference_keypoints(self) -> np.ndarray:
        return self.current_frame.keypoints[self._kp_index]

    def keypoint_sq_errors(self, physics) -> tuple[np.ndarray, np.ndarray]:
        """Squared distance of each keypoint to the reference's, in the world and with each keypoint relative
        to its own pelvis' horizontal position (the ``keypoint_frame`` 1 comparison), from one difference."""
        d = self.keypoint_positions(physics) - self.reference_keypoints()
        world = np.sum(d**2, axis=1)
        d[:, :2] -= self.views(physics).pelvis_xy() - self.current_frame.root_pos[:2]
        return world, np.sum(d**2, axis=1)

    def keypoint_error(self, physics) -> float:
        """Mean keypoint distance to the reference (m)."""
        return float(np.mean(np.sqrt(self.keypoint_sq_errors(physics)[0])))

    def tracking_error(self, physics) -> float:
        """The advancement metric ``tracking_error`` (``("info", "tracking_error")``): :meth:`keypoint_error`."""
        return self.keypoint_error(physics)

    def joint_errors(self, physics) -> np.ndarray:
        q = self.views(physics).tracked_qpos()
        return q - self.current_frame.qpos[self._tracked_ref_idx]

    def pelvis_velocity(self, physics) -> np.ndarray:
        """World linear velocity of the pelvis (m/s)."""
        import mujoco

        vel = np.zeros(6)
        bid = self.views(physics).pelvis_id
        mujoco.mj_objectVelocity(physics.model.ptr, physics.data.ptr, mujoco.mjtObj.mjOBJ_BODY, bid, vel, 0)
        return vel[3:]

    def uprightness(self, physics) -> float:
        mats = self.views(physics).upright_xmat().reshape(-1, 3, 3)
        ups = np.einsum("bij,bj->bi", mats, self._up_local)
        return float(np.mean(ups[:, 2]))

    # ------------------------------------------------------------- set-up
    def after_compile(self, physics, random_state):
        walker = self._walker
        with physics.reset_context():
            walker.reinitialize_pose(physics)
            # the neutral pose turned to face +x (hips along y), as the reference was retargeted
            hips = [walker.mjcf_model.find("site", n) for n in ("HJC_r", "HJC_l")]
            if all(h is not None for h in hips):
                left = np.diff(np.asarray(physics.bind(hips).xpos, dtype=float), axis=0)[0]
                walker.reinitialize_pose(physics, yaw=-float(np.arctan2(-left[0], left[1])))
        self._neutral_pelvis_rot = mj_quat_to_mat(physics.bind(self._pelvis).xquat)
        self._stance = self._quiet_stance(physics)
        # the up axis of each upright body in its own frame, from the neutral (upright) pose
        mats = np.asarray(physics.bind(self._upright_bodies).xmat, dtype=float).reshape(-1, 3, 3)
        self._up_local = np.einsum("bji,j->bi", mats, np.array([0.0, 0.0, 1.0]))
        # the fixed transform pelvis -> root (the free joint's body) in the neutral pose
        root = walker.root_body
        r_root = mj_quat_to_mat(physics.bind(root).xquat)
        r_pel = mj_quat_to_mat(physics.bind(self._pelvis).xquat)
        p_root, p_pel = np.array(physics.bind(root).xpos), np.array(physics.bind(self._pelvis).xpos)
        self._root_in_pelvis_rot = r_pel.T @ r_root
        self._root_in_pelvis_pos = r_pel.T @ (p_root - p_pel)
        # what _kinematic_keypoints needs: the model, the reference's joints' and the root's qpos, the sites
        m = physics.model.ptr
        self._fk_model = m
        self._fk_qpos = np.asarray(physics.bind([walker.joints[i] for i in self._all_joint_idx]).qposadr).reshape(-1)
        self._fk_sites = np.asarray(physics.bind(self._kp_site_list).element_id).reshape(-1)
        free = np.flatnonzero(np.asarray(m.jnt_type) == 0)  # mjJNT_FREE: the arena's, on the walker's frame
        self._fk_free = int(m.jnt_qposadr[free[0]]) if walker.is_free and free.size else None
        self._initiation = None  # (rebuilt on this compiled body)
        # limited range of motion of non-critical joints, in every stage
        if self._noncritical:
            b = physics.bind(self._noncritical)
            if not hasattr(self, "_orig_range"):
                self._orig_range = np.array(b.range, dtype=float).reshape(-1, 2)
            r = self.constraints["noncritical_range"]
            q0 = np.asarray(b.qpos0, dtype=float).reshape(-1)
            lo = np.maximum(self._orig_range[:, 0], q0 - r)
            hi = np.minimum(self._orig_range[:, 1], q0 + r)
            b.range = np.stack([np.minimum(lo, q0), np.maximum(hi, q0)], axis=1)

    def _root_pose(self, pelvis_pos: np.ndarray, pelvis_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The root body's world position and quaternion when the pelvis is at ``pelvis_pos``, ``pelvis_quat``."""
        r_pel = mj_quat_to_mat(pelvis_quat)
        return pelvis_pos + r_pel @ self._root_in_pelvis_pos, mat_to_quat(r_pel @ self._root_in_pelvis_rot)

    def _kinematic_keypoints(self, ref: Reference) -> Reference:
        """``ref`` with the task's keypoints where this body puts them in each frame's pose (forward kinematics
        on a private ``MjData``): a blend of joint angles (a gait initiation) does not move the keypoints on
        the blend of their positions (1.8 cm apart on ``sms_human`` mid-blend)."""
        import mujoco

        m = self._fk_model
        d = mujoco.MjData(m)
        kp = ref.keypoints.copy()
        for n in range(ref.num_frames):
            d.qpos[:] = m.qpos0
            d.qpos[self._fk_qpos] = ref.qpos[n, self._all_ref_idx]
            if self._fk_free is not None:
                p_root, q_root = self._root_pose(ref.root_pos[n], ref.root_quat[n])
                d.qpos[self._fk_free:self._fk_free + 3] = p_root
                d.qpos[self._fk_free + 3:self._fk_free + 7] = q_root
            mujoco.mj_kinematics(m, d)
            kp[n, self._kp_index] = d.site_xpos[self._fk_sites]
        return dataclasses.replace(ref, keypoints=kp, provenance=dict(ref.provenance, keypoints="kinematics"))

    def _quiet_stance(self, physics) -> Reference:
        """The body's pose now (the neutral pose facing +x on the floor) as a still, two-frame reference."""
        clip = self._reference
        f0 = clip.frame(0.0)
        body_q = {j.name: float(q) for j, q in zip(self._walker.joints,
                                                    np.ravel(physics.bind(self._walker.joints).qpos))}
        q = np.array([body_q.get(n, f0.qpos[i]) for i, n in enumerate(clip.joint_names)])
        kp = np.array(f0.keypoints, dtype=float)
        kp[self._kp_index] = np.asarray(physics.bind(self._kp_site_list).xpos, dtype=float)
        pel = physics.bind(self._pelvis)
        return Reference(dt=self.control_timestep, joint_names=list(clip.joint_names), qpos=np.stack([q, q]),
                         root_pos=np.stack([np.array(pel.xpos, dtype=float)] * 2),
                         root_quat=np.stack([np.array(pel.xquat, dtype=float)] * 2),
                         keypoint_names=list(clip.keypoint_names), keypoints=np.stack([kp, kp]), loop=False,
                         provenance={"kind": "quiet stance", "body": self._walker.body},
                         source=f"quiet stance of {self._walker.body}")

    def set_reference_state(self, physics, t: float, velocities: bool = True, activation: bool = True) -> None:
        """Put the body in the reference state at reference time ``t`` (pose, and velocities scaled by playback).

        Activations are 0, or with the ``static_activation`` switch (and ``activation``) the ones that hold
        the pose at rest, with ``reference_activation`` too the ones that give it the reference's acceleration
        (:meth:`reference_acceleration`); ``activation`` also sets the episode's ``postural_tone``
        (:meth:`start_activation`).
        """
        f = self.reference.frame(t)
        speed = self.constraints["playback"] if velocities else 0.0
        qacc = None
        if activation and self.switches.get("reference_activation"):
            qacc = self.reference_acceleration(physics, t, speed)
        self._put_frame(physics, f, speed)
        if qacc is not None:
            self._ground(physics)
        if activation:
            self.start_activation(physics, qacc)
        self.current_frame = f

    def _ground(self, physics, reach: float = 0.05) -> float:
        """Lower a free body onto the floor when its lowest collision geom is less than ``reach`` above a plane
        (the default clip's poses float 1.1-1.5 cm above it on ``myolegs``, and with no contact the ground can
        carry nothing in the inverse dynamics); returns how far it was lowered (m)."""
        import mujoco

        walker = self._walker
        if not walker.is_free:
            return 0.0
        m, d = physics.model.ptr, physics.data.ptr
        planes = np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        geoms = [g for g in np.flatnonzero((m.geom_contype > 0) | (m.geom_conaffinity > 0)) if g not in planes]
        fromto = np.zeros(6)
        gap = min((mujoco.mj_geomDistance(m, d, int(g), int(p), reach, fromto) for g in geoms for p in planes),
                  default=reach)
        if not 0.0 < gap < reach:
            return 0.0
        position, quaternion = walker.get_pose(physics)
        walker.set_pose(physics, position=np.asarray(position) - [0.0, 0.0, gap], quaternion=quaternion)
        physics.forward()
        return float(gap)

    def _put_frame(self, physics, f, speed: float) -> None:
        """The body in reference frame ``f``'s pose, with its velocities times ``speed``, activations 0."""
        walker = self._walker
        joints = [walker.joints[i] for i in self._all_joint_idx]
        b = physics.bind(joints)
        b.qpos = f.qpos[self._all_ref_idx]
        b.qvel = f.qvel[self._all_ref_idx] * speed
        if walker.is_free:
            p_root, q_root = self._root_pose(f.root_pos, f.root_quat)
            walker.set_pose(physics, position=p_root, quaternion=q_root)
            walker.set_velocity(physics, velocity=f.root_vel * speed, angular_velocity=f.root_angvel * speed)
        physics.data.act[:] = 0.0
        physics.forward()

    def reference_acceleration(self, physics, t: float, speed: float | None = None) -> np.ndarray:
        """The body's generalised acceleration (``(nv,)``) when it follows the reference at time ``t`` played at
        ``speed`` (default: the stage's playback): the change of the velocities the reference gives the body
        over one of its frame intervals around ``t`` (its velocities are constant within an interval), times
        ``speed`` squared.  The physics is left in the state at ``t + dt/2``; joints the reference does not
        move have 0."""
        speed = self.constraints["playback"] if speed is None else float(speed)
        ref = self.reference
        h = 0.5 * ref.dt
        velocity = []
        for s in (t - h, t + h):
            self._put_frame(physics, ref.frame(s), speed)
            velocity.append(np.array(physics.data.qvel, dtype=np.float64))
        return (velocity[1] - velocity[0]) / (2 * h) * speed

    def replay_to(self, physics, t: float) -> None:
        """Kinematic replay: the physics set to the reference at time ``t`` (used by ``policy=reference``)."""
        self._t = float(t)
        self.set_reference_state(physics, self._t, activation=False)

    def initialize_episode(self, physics, random_state):
        super().initialize_episode(physics, random_state)
        phase = random_state.uniform(0.0, max(1e-9, self.constraints["init_phase_max"]))
        self._t = 0.0 if self.switches.get("gait_initiation") else float(phase * self.reference.duration)
        self.set_reference_state(physics, self._t)

    def after_step(self, physics, random_state):
        self._t += self.control_timestep * self.constraints["playback"]
        self.current_frame = self._frame(self._t)
        super().after_step(physics, random_state)

    # ------------------------------------------------------ reward inputs
    def reward_inputs(self, physics) -> dict[str, Any]:
        """The raw errors the kernel's terms, failure and success are made of (:mod:`sms.envs.rewards.walk`)."""
        views = self.views(physics)
        d2, d2_local = self.keypoint_sq_errors(physics)
        e = self.joint_errors(physics)
        act = views.activations()
        return {
            "keypoint_msd": float(np.mean(d2)),
            "keypoint_mean": float(np.mean(np.sqrt(d2))),
            "keypoint_msd_local": float(np.mean(d2_local)),
            "keypoint_mean_local": float(np.mean(np.sqrt(d2_local))),
            "joint_mse": float(np.mean(e**2)) if e.size else 0.0,
            "root_velocity": self.pelvis_velocity(physics)[:2],
            "root_offset": self.current_frame.root_pos[:2] - views.pelvis_xy(),
            "reference_velocity": self.current_frame.root_vel[:2],
            "upright": self.uprightness(physics),
            "effort": float(np.mean(np.square(act))) if act.size else 0.0,
            "pelvis_height": views.pelvis_height(),
        }

    # --------------------------------------------------------- evaluation
    def gait_angles(self, physics=None, frame=None) -> np.ndarray:
        """The eight angles of :data:`EVAL_ANGLES` (rad) of the body (``physics``) or of a reference ``frame``."""
        if frame is not None:
            rot = mj_quat_to_mat(frame.root_quat)
            values = dict(zip(self._reference.joint_names, frame.qpos))
        else:
            rot = np.asarray(physics.bind(self._pelvis).xmat, dtype=float).reshape(3, 3)
            values = {j.name: float(q) for j, q in zip(self._walker.joints,
                                                        np.ravel(physics.bind(self._walker.joints).qpos))}
        rel = rot @ self._pelvis_neutral_rot().T
        yaw = np.arctan2(rel[1, 0], rel[0, 0])
        c, s = np.cos(-yaw), np.sin(-yaw)
        rel = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ rel
        tilt = np.arcsin(np.clip(-rel[2, 0], -1, 1))
        lst = np.arctan2(rel[2, 1], rel[2, 2])
        out = []
        for name, src in EVAL_ANGLES.items():
            if src == "pelvis:tilt":
                out.append(tilt)
            elif src == "pelvis:list":
                out.append(lst)
            else:
                out.append(values.get(src, np.nan))
        return np.asarray(out, dtype=float)

    def _pelvis_neutral_rot(self) -> np.ndarray:
        """The pelvis orientation of the upright neutral pose facing +x (angles are measured from it)."""
        return self._neutral_pelvis_rot

    def heel_forces(self, physics) -> np.ndarray:
        """Heel contact force (N) of the right and left foot: the heel touch sensors, else calcaneus contacts."""
        if not hasattr(self, "_heel_sensors"):
            sensors = self._walker.touch_sensors
            self._heel_sensors = {side: [s for s in sensors if "heel" in (s.name or "") and s.name.endswith(side)]
                                  for side in ("_r", "_l")}
            self._calcn = {side: self._walker.mjcf_model.find("body", f"calcn{side}") for side in ("_r", "_l")}
        out = []
        for side in ("_r", "_l"):
            sens = self._heel_sensors[side]
            if sens:
                out.append(float(np.sum(physics.bind(sens).sensordata)))
            else:
                out.append(_body_contact_force(physics, self._calcn[side]))
        return np.asarray(out)


class _Views:
    """What the reward terms and checks read each step, as index arrays into one physics' ``MjData``.

    Reads the same numbers as ``physics.bind(elements).<attribute>`` (a binding re-synchronises a
    wrapper array per read: 5-20 us each on ``sms_human``), after the same dirty check.
    """

    def __init__(self, task: "Walk", physics):
        from sms.envs.senses.indexing import element_index

        self.physics = physics
        self.data = physics.data.ptr
        d = physics.data

        def view(elements, attribute):
            field, index = element_index(physics, elements, attribute)
            return getattr(d, field), index

        self._site_xpos, self._kp_ids = view(task.keypoint_sites, "xpos")
        self._qpos, self._tracked = view(task._tracked_joints, "qpos")
        self._act, self._act_idx = view(task.walker.actuators, "act")
        self._xmat, self._upright_ids = view(task._upright_bodies, "xmat")
        self._xpos, pelvis = view([task.pelvis_body], "xpos")
        self.pelvis_id = int(pelvis[0])

    def _fresh(self) -> None:
        if self.physics.is_dirty:
            self.physics.forward()

    def keypoints(self) -> np.ndarray:
        self._fresh()
        return self._site_xpos[self._kp_ids]

    def tracked_qpos(self) -> np.ndarray:
        self._fresh()
        return self._qpos[self._tracked]

    def activations(self) -> np.ndarray:
        self._fresh()
        return self._act[self._act_idx]

    def upright_xmat(self) -> np.ndarray:
        self._fresh()
        return self._xmat[self._upright_ids]

    def pelvis_xy(self) -> np.ndarray:
        """The pelvis' horizontal position (m), a copy."""
        return np.array(self._xpos[self.pelvis_id, :2], dtype=float)

    def pelvis_height(self) -> float:
        self._fresh()
        return float(self._xpos[self.pelvis_id, 2])


def _body_contact_force(physics, body) -> float:
    """Sum of normal contact forces on the geoms of ``body`` (N)."""
    import mujoco

    if body is None:
        return 0.0
    bid = int(physics.bind(body).element_id)
    m, d = physics.model.ptr, physics.data.ptr
    total, f6 = 0.0, np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if m.geom_bodyid[c.geom1] == bid or m.geom_bodyid[c.geom2] == bid:
            mujoco.mj_contactForce(m, d, i, f6)
            total += abs(f6[0])
    return total


#: the range of ``cadence_scale`` (how many times faster the reference plays; 1: as recorded)
CADENCE_SCALE_RANGE = (0.25, 4.0)


def build(body: str, senses=None, reference: str | None = None, cadence_scale: float = 1.0,
          **options):
    """The walk task on ``body`` tracking ``reference`` (an .npz; default: the DeepMimic walking clip).

    ``cadence_scale``: play the reference that many times faster (:meth:`Reference.time_scaled`: the
    same poses, a cycle ``1 / cadence_scale`` as long, every speed ``cadence_scale`` times larger), to
    match a target cadence: 1.22 takes the clip's 0.98 m/s, 1.27 s cycle to 1.19 m/s, 1.04 s (the
    paper's subject: 1.22 m/s, 1.04 s).  Within :data:`CADENCE_SCALE_RANGE`.
    """
    from sms.envs.arenas import FloorArena
    from sms.envs.walker import MuscleWalker

    lo, hi = CADENCE_SCALE_RANGE
    if isinstance(cadence_scale, bool) or not isinstance(cadence_scale, (int, float)) or not lo <= cadence_scale <= hi:
        raise ValueError(f"task.options.cadence_scale must be a number in [{lo}, {hi}] (how many times faster the "
                         f"reference plays; 1: as recorded), got {cadence_scale!r}")
    ref = load_reference(reference)
    if cadence_scale != 1.0:
        ref = ref.time_scaled(cadence_scale)
    walker = MuscleWalker(body=body, senses=senses)
    arena = FloorArena()
    arena.attach_walker(walker)
    return Walk(walker, arena, ref, **options), DEFAULT_TIME_LIMIT


from sms.envs.tasks import TaskEntry  # noqa: E402  (the registry discovers ``TASK``)

TASK = TaskEntry(build, default_body="sms_human", description=__doc__.splitlines()[0], metrics=("tracking_error",),
                 evaluator="sms.evaluation.walk")
