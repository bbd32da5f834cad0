"""manip: pick a bottle up from a table, align it with a target bottle, then follow the target.

The paper's vision-guided manipulation task (Fig. 5): the body stands in front
of a table with a 0.5 L PET bottle on it (:mod:`sms.envs.props`); a
semi-transparent green target bottle (a mocap body, no collision) hovers above
the table; ``move_time`` (0.5 s) after the start it moves left or right, chosen
at random, at ``target_speed``.  The policy sees the scene only through its eyes
and its other senses; the object's and target's poses are *privileged*
observables (``("state", ...)``), for the critics only.

Body: ``sms_human`` by default, standing with its pelvis fixed and its trunk
and legs held at their reference angles by joint equality constraints
(``hold``; the task is about eyes, head and arms, not balance); ``myoarm_r``
(no eyes, no touch sensors, 63 muscles) for fast tests.  The scene is laid out
from the grasping shoulder at rest, so both bodies find the bottle within
reach: myo-sim bodies face -y with their right side at -x.  Episodes start
from the passive rest pose with the head and eyes turned to the bottle
(``look_at_start``): at rest the eyes look over the table, at the floor beyond it.

Reward terms (all named, weighted per stage in ``conf/curriculum/manip.yaml``):

* ``position``: minus the object-target distance (m);
* ``orientation``: minus the angle between the object's and target's axes (rad;
  a bottle is symmetric about its axis, so this is its whole orientation error);
* ``approach``: minus the distance from the grasp centre of the hand (mean of
  the fingertips and the 3rd metacarpal) to the object (m);
* ``grasp``: fraction (saturating at ``grasp_zones``) of the hand's touch
  sensors that read more than ``grasp_force`` while their segment touches the
  bottle (bodies without touch sensors: hand segments touching the bottle);
* ``lift``: height of the object above its resting height, saturating at ``lift_height``, over ``lift_height``;
* ``gaze``: minus the distance of the eyes' fixation point (where the two visual
  axes pass closest) to the object (m; 0 for a body without eyes);
* ``effort``: minus the mean squared muscle activation;
* ``aligned``: 1 while the object is within ``tolerance`` and ``angle_tolerance`` of the target.

The object on the target gives ``position = orientation = 0``, the largest
value both can take.  Failure: the object falls off the table.
Success: ``aligned`` at the current step.
"""
from __future__ import annotations

import numpy as np
from dm_control import mjcf
from dm_control.composer.observation import observable

from sms.envs.props import BOTTLE_05L, Bottle, TargetBottle, Table
from sms.envs.rewards.manip import ManipKernel
from sms.envs.tasks.base import SMSTask, kernel_terms

DEFAULT_TIME_LIMIT = 2.0  # s: 0.5 s to pick up and align, 1.5 s of tracking (100 control steps)
FORWARD = np.array([0.0, -1.0, 0.0])  # myo-sim bodies face -y
RIGHT = np.array([-1.0, 0.0, 0.0])  # and their right side is -x
#: joints held at their reference angle (joint equality constraints), by part; coupled joints follow
HELD_JOINTS = {
    "trunk": ("flex_extension", "lat_bending", "axial_rotation"),  # lumbar5; L1-L4 and abdomen are coupled
    "legs": tuple(f"{j}_{s}" for s in ("r", "l") for j in ("hip_flexion", "hip_adduction", "hip_rotation",
                                                           "knee_angle", "ankle_angle", "subtalar_angle",
                                                           "mtp_angle")),
}
FINGERTIPS = ("distal_thumb", "distph2", "distph3", "distph4", "distph5", "thirdmc")
MAX_FIXATION_RANGE = 2.0  # m: parallel or diverging visual axes fixate this far away


def closest_approach(p1, d1, p2, d2, max_range: float = MAX_FIXATION_RANGE) -> np.ndarray:
    """Midpoint of the shortest segment between the rays ``p + t d`` (``0 <= t <= max_range``)."""
    d1, d2 = d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)
    w = p1 - p2
    b, d, e = d1 @ d2, d1 @ w, d2 @ w
    denom = 1.0 - b * b
    t1 = max_range if denom < 1e-9 else np.clip((b * e - d) / denom, 0.0, max_range)  # parallel: far away
    t2 = np.clip(t1 * b + e, 0.0, max_range)  # the best t2 for that t1, then the best t1 for that t2
    t1 = np.clip(t2 * b - d, 0.0, max_range)
    return 0.5 * ((p1 + t1 * d1) + (p2 + t2 * d2))


class Manip(SMSTask):
    reward_terms = kernel_terms(ManipKernel.terms)  # pure functions of reward_inputs: sms/envs/rewards/manip.py

    def __init__(self, walker, arena, table: Table, bottle: Bottle, target: TargetBottle, hand: str = "r",
                 **kwargs):
        if hand not in ("r", "l"):
            raise ValueError(f"unknown hand {hand!r}; valid choices: r, l")
        model = walker.mjcf_model
        shoulder = model.find("body", f"humerus_{hand}")
        tips = [model.find("body", f"{b}_{hand}") for b in FINGERTIPS]
        if shoulder is None or any(t is None for t in tips):
            raise ValueError(f"body {walker.body!r} has no {'right' if hand == 'r' else 'left'} hand "
                             f"(humerus_{hand}, {', '.join(f + '_' + hand for f in FINGERTIPS)})")
        self._hand = hand
        self._shoulder = shoulder
        self._tips = tips
        wrist = model.find("body", f"lunate_{hand}")
        self._hand_bodies = [wrist, *wrist.find_all("body")]
        hand_names = {b.name for b in self._hand_bodies}
        self._touch = [s for s in walker.touch_sensors if s.site.parent.name in hand_names]  # 24 per hand
        self._touch_bodies = [s.site.parent for s in self._touch]
        self.kernel = ManipKernel(zones=len(self._touch), touch=bool(self._touch), drop=BOTTLE_05L.height)
        self._table, self._bottle, self._target = table, bottle, target
        self._eyes = [walker.eye_cameras[s] for s in ("left", "right") if s in walker.eye_cameras]
        arena.mjcf_model.worldbody.add(  # a fixed view of the scene for videos and figures
            "camera", name="manip_view", pos=[0.9, -1.5, 1.7], xyaxes=[0.807, 0.59, 0, -0.221, 0.302, 0.927])
        super().__init__(walker, arena, **kwargs)

        senses = ["vision_left", "vision_right", "vestibular", "joint_pos", "joint_vel", "joint_acc",  # the paper's
                  "muscle_length", "muscle_velocity", "muscle_force", "muscle_activation", "touch"]  # sensorium
        walker.observables.enable_senses(senses)
        self._task_observables = {
            "object_pose": observable.Generic(lambda physics: np.concatenate(self.object_pose(physics))),
            "object_velocity": observable.Generic(lambda physics: self._bottle.get_velocity(physics)[0].copy()),
            "target_pose": observable.Generic(lambda physics: np.concatenate(self.target_pose(physics))),
            "hand_to_object": observable.Generic(
                lambda physics: self.object_pose(physics)[0] - self.grasp_centre(physics)),
        }
        for obs in self._task_observables.values():
            obs.enabled = True
        self._home = np.zeros(3)
        self._target_start = np.zeros(3)
        self._direction = 1.0
        self.rest_height = 0.0

    # ------------------------------------------------------------ settings
    def default_constraints(self):
        return {
            "reach": 0.40,  # m: bottle this far in front of the grasping shoulder
            "medial": 0.06,  # m: and this far towards the body's midline
            "table_drop": 0.55,  # m: table top this far below the shoulder
            "bottle_range": 0.03,  # m: uniform noise on the bottle's position on the table (x and y)
            "target_height": 0.15,  # m: the target starts this far above the bottle's resting position
            "target_range": 0.03,  # m: uniform noise on the target's start (each axis)
            "target_speed": 0.0,  # m/s: lateral speed of the target after move_time (0: static)
            "target_travel": 0.15,  # m: the target stops after moving this far
            "move_time": 0.5,  # s: when the target starts to move
            "tolerance": 0.02,  # m: aligned when the object is this close to the target...
            "angle_tolerance": 0.1,  # rad: ...and its axis this close to the target's
            "grasp_force": 0.05,  # N: a touch sensor reading above this counts as contact
            "grasp_zones": 4.0,  # touching zones for the full grasp reward
            "lift_height": 0.1,  # m: lift reward saturates at this height
            "qpos_noise": 0.0,  # rad: uniform noise on the initial joint angles
            "settle_time": 1.0,  # s: passive simulation that finds the rest pose
            "look_at_start": 1.0,  # 1: episodes start with the head and eyes turned to the bottle; 0: at rest
        }

    @property
    def task_observables(self):
        return self._task_observables

    @property
    def privileged_observables(self) -> list[str]:
        return list(self._task_observables)

    @property
    def table(self) -> Table:
        return self._table

    @property
    def bottle(self) -> Bottle:
        return self._bottle

    @property
    def target(self) -> TargetBottle:
        return self._target

    @property
    def hand(self) -> str:
        return self._hand

    @property
    def fingertips(self) -> list:
        """The hand's fingertip bodies and 3rd metacarpal, whose mean position is the grasp centre."""
        return list(self._tips)

    @property
    def hand_bodies(self) -> list:
        """The grasping hand's bodies (the lunate and every body below it)."""
        return list(self._hand_bodies)

    @property
    def hand_touch_sensors(self) -> list:
        """The touch sensors on the grasping hand (the zones of ``zone_force``; empty for a body without)."""
        return list(self._touch)

    @property
    def eyes(self) -> list:
        """The eye cameras (left, right) of the fixation point; fewer than two: no gaze."""
        return list(self._eyes)

    @property
    def target_start(self) -> np.ndarray:
        """Where this episode's target starts (world, m)."""
        return self._target_start.copy()

    @property
    def home(self) -> np.ndarray:
        """The bottle's resting position (its centre) before noise."""
        return self._home.copy()

    @property
    def direction(self) -> float:
        """+1: the target moves to the body's right, -1: to its left (this episode)."""
        return self._direction

    # -------------------------------------------------------------- layout
    def _place_walker(self, physics) -> None:
        """Reference pose; a floating body is held with its feet on the floor (pelvis fixed)."""
        walker = self._walker
        if walker.joints:
            b = physics.bind(walker.joints)
            b.qpos, b.qvel = b.qpos0, 0.0
        physics.forward()
        if walker.is_free:
            frame = physics.bind(mjcf.get_attachment_frame(walker.mjcf_model))
            frame.pos = np.asarray(frame.pos) - [0.0, 0.0, walker.lowest_point(physics)]
            physics.forward()

    def after_compile(self, physics, random_state):
        c = self.constraints
        with physics.reset_context():
            self._place_walker(physics)
        shoulder = np.array(physics.bind(self._shoulder).xpos)
        side = 1.0 if self._hand == "r" else -1.0
        top = shoulder[2] - c["table_drop"]
        half = BOTTLE_05L.height / 2
        self._home = shoulder + c["reach"] * FORWARD - side * c["medial"] * RIGHT
        self._home[2] = top + half
        self.rest_height = float(self._home[2])
        depth = self._table.size[1]
        table_pos = np.array([0.0, 0.0, top - self._table.height])
        table_pos[:2] = (self._home + (depth / 2 - 0.12) * FORWARD)[:2]  # bottle 12 cm from the near edge
        table_pos[0] = 0.0
        physics.bind(mjcf.get_attachment_frame(self._table.mjcf_model)).pos = table_pos
        # The passive rest pose with the scene in place: settle with zero excitation.
        with physics.reset_context():
            self._place_walker(physics)
            self._bottle.set_pose(physics, position=self._home, quaternion=[1, 0, 0, 0])
        self.settle(physics, c["settle_time"])
        self._rest_qpos = np.array(physics.bind(self._walker.joints).qpos) if self._walker.joints else None
        self._look = self._look_at(physics, self._home)

    def _look_at(self, physics, point) -> dict:
        """Neck flexion and eye angles that turn both eyes' lines of sight to ``point`` (from the rest pose).

        A pattern search over the joints' ranges minimising the angles between each eye's line of
        sight and the direction to ``point``, plus a small cost on eye eccentricity (the head
        does part of the turn).  Returns ``{joint element: angle}`` ({} without two eyes).
        """
        model = self._walker.mjcf_model
        names = ["neck_flexion", "eye_vertical_r", "eye_horizontal_r", "eye_vertical_l", "eye_horizontal_l"]
        joints = [model.find("joint", n) for n in names]
        if len(self._eyes) < 2 or any(j is None for j in joints):
            return {}
        b = physics.bind(joints)
        lo, hi = np.array(b.range[:, 0]), np.array(b.range[:, 1])
        start = np.array(b.qpos)
        cams = physics.bind(self._eyes)

        def cost(q):
            b.qpos = q
            physics.forward()
            pos, mat = np.asarray(cams.xpos), np.asarray(cams.xmat).reshape(-1, 3, 3)
            total = 0.0
            for p, m in zip(pos, mat):
                d = point - p
                total += np.arccos(np.clip((-m[:, 2]) @ d / np.linalg.norm(d), -1.0, 1.0))
            return total + 0.1 * float(np.sum(np.square(q[1:])))

        q, f, step = start.copy(), cost(start), 0.2
        while step > 1e-3:
            improved = False
            for i in range(len(q)):
                for sign in (1.0, -1.0):
                    trial = q.copy()
                    trial[i] = np.clip(trial[i] + sign * step, lo[i], hi[i])
                    ft = cost(trial)
                    if ft < f:
                        q, f, improved = trial, ft, True
            if not improved:
                step /= 2
        b.qpos = start
        physics.forward()
        return dict(zip(joints, q.tolist()))

    def initialize_episode(self, physics, random_state):
        super().initialize_episode(physics, random_state)
        c = self.constraints
        if self._rest_qpos is not None:
            joints = physics.bind(self._walker.joints)
            qpos = self._rest_qpos.copy()
            if c["qpos_noise"] > 0:
                qpos += random_state.uniform(-c["qpos_noise"], c["qpos_noise"], size=qpos.shape)
            joints.qpos, joints.qvel = qpos, 0.0
            if c["look_at_start"] > 0 and self._look:
                physics.bind(list(self._look)).qpos = list(self._look.values())
        physics.data.act[:] = 0.0
        pos = self._home.copy()
        pos[:2] += random_state.uniform(-c["bottle_range"], c["bottle_range"], size=2)
        yaw = random_state.uniform(-np.pi, np.pi)
        self._bottle.set_pose(physics, position=pos, quaternion=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        self._bottle.set_velocity(physics, velocity=np.zeros(3), angular_velocity=np.zeros(3))
        self._target_start = self._home + [0.0, 0.0, c["target_height"]]
        self._target_start += random_state.uniform(-c["target_range"], c["target_range"], size=3)
        self._direction = float(random_state.choice([-1.0, 1.0]))
        self._target.set_mocap(physics, position=self.target_position(0.0), quaternion=[1, 0, 0, 0])

    def target_position(self, time: float) -> np.ndarray:
        """Where the target is ``time`` seconds into the episode."""
        c = self.constraints
        travel = min(c["target_speed"] * max(0.0, time - c["move_time"]), c["target_travel"])
        return self._target_start + self._direction * travel * RIGHT

    def before_substep(self, physics, action, random_state):
        super().before_substep(physics, action, random_state)
        self._target.set_mocap(physics, position=self.target_position(float(physics.data.time)))

    def reward_inputs(self, physics) -> dict:
        """The raw distances, angles, rise and touch forces of :mod:`sms.envs.rewards.manip`."""
        obj = self.object_pose(physics)[0]
        fix = self.fixation_point(physics)
        act = physics.bind(self._walker.actuators).act
        return {
            "position": self.position_error(physics),
            "orientation": self.orientation_error(physics),
            "approach": float(np.linalg.norm(self.grasp_centre(physics) - obj)),
            "gaze": 0.0 if fix is None else float(np.linalg.norm(fix - obj)),
            "rise": float(obj[2] - self.rest_height),
            "zone_force": self.zone_forces(physics),
            "effort": float(np.mean(np.square(act))),
        }

    # ------------------------------------------------------------ measures
    def object_pose(self, physics) -> tuple[np.ndarray, np.ndarray]:
        """World position (of the bottle's centre) and quaternion of the object."""
        b = physics.bind(self._bottle.body)
        return np.array(b.xpos), np.array(b.xquat)

    def target_pose(self, physics) -> tuple[np.ndarray, np.ndarray]:
        return self._target.pose(physics)

    def position_error(self, physics) -> float:
        return float(np.linalg.norm(self.object_pose(physics)[0] - self.target_pose(physics)[0]))

    def orientation_error(self, physics) -> float:
        """Angle (rad) between the bottle's axis and the target's."""
        a = physics.bind(self._bottle.body).xmat.reshape(3, 3)[:, 2]
        t = physics.bind(self._target.frame).xmat.reshape(3, 3)[:, 2]
        return float(np.arccos(np.clip(a @ t, -1.0, 1.0)))

    def grasp_centre(self, physics) -> np.ndarray:
        return np.mean(physics.bind(self._tips).xpos, axis=0)

    def _bodies_touching_object(self, physics) -> set[int]:
        data, model = physics.data, physics.model
        ids = set(physics.bind(self._bottle.geoms).element_id.tolist())
        n = data.ncon
        g1, g2 = data.contact.geom1[:n], data.contact.geom2[:n]
        touching = set()
        for a, b in zip(g1.tolist(), g2.tolist()):
            if a in ids and b not in ids:
                touching.add(int(model.geom_bodyid[b]))
            elif b in ids and a not in ids:
                touching.add(int(model.geom_bodyid[a]))
        return touching

    def zone_forces(self, physics) -> np.ndarray:
        """Each touch zone's reading while its segment touches the bottle, else 0 (N); without touch
        sensors, one number: how many hand segments touch the bottle."""
        touching = self._bodies_touching_object(physics)
        if not self._touch:
            return np.array([float(len(touching & set(physics.bind(self._hand_bodies).element_id.tolist())))])
        force = np.array(physics.bind(self._touch).sensordata, dtype=float)
        if not touching:
            return np.zeros_like(force)
        bodies = physics.bind(self._touch_bodies).element_id
        return np.where(np.isin(bodies, list(touching)), force, 0.0)

    def grasp_contacts(self, physics) -> int:
        """How many of the hand's touch zones press on the bottle (or hand segments, without touch sensors)."""
        f = self.zone_forces(physics)
        return int(np.sum(f > self.constraints["grasp_force"])) if self._touch else int(f[0])

    def fixation_point(self, physics) -> np.ndarray | None:
        """Where the eyes' visual axes pass closest (None for a body without two eyes)."""
        if len(self._eyes) < 2:
            return None
        cams = physics.bind(self._eyes)
        pos, mat = np.asarray(cams.xpos), np.asarray(cams.xmat).reshape(-1, 3, 3)
        return closest_approach(pos[0], -mat[0][:, 2], pos[1], -mat[1][:, 2])

    def aligned(self, physics) -> bool:
        c = self.constraints
        return self.position_error(physics) < c["tolerance"] and self.orientation_error(physics) < c["angle_tolerance"]

    # ---------------------------------------------------------- evaluation
    def render_views(self, physics, height: int = 224, random_state=None) -> np.ndarray:
        """The scene (camera ``manip_view``) beside what each eye sees (foveated), one uint8 image."""
        scene = physics.render(height=height, width=int(round(height * 4 / 3)), camera_id="manip_view")
        views = [scene]
        rs = random_state if random_state is not None else np.random.RandomState(0)
        for name in ("vision_left", "vision_right"):
            obs = self._walker.observables.senses.get(name)
            if obs is None:
                continue
            eye = np.asarray(obs.observation_callable(physics, rs)(), dtype=np.uint8)
            if eye.shape[0] != height:
                import cv2

                eye = cv2.resize(eye, (int(round(eye.shape[1] * height / eye.shape[0])), height))
            views.append(eye)
        return np.concatenate(views, axis=1)

    def orientation_angles(self, physics) -> np.ndarray:
        """The object's axis tilt from the target's about the L-R and the A-P axes (rad).

        Signed: about L-R positive when the object's top leans forward (``FORWARD``), about A-P
        positive when it leans to the body's right (``RIGHT``); both 0 on the target.
        """
        t = physics.bind(self._target.frame).xmat.reshape(3, 3)
        a = t.T @ physics.bind(self._bottle.body).xmat.reshape(3, 3)[:, 2]  # object axis in the target frame
        return np.array([np.arctan2(a @ FORWARD, a[2]), np.arctan2(a @ RIGHT, a[2])])

    def evaluation_joints(self) -> dict[str, list[str]]:
        """Joint names recorded for Fig. 5e: eyes, head (neck) and the grasping arm (present ones only)."""
        h = self._hand
        groups = {
            "eye": [f"eye_{a}_{s}" for s in ("l", "r") for a in ("horizontal", "vertical", "torsion")],
            "head": ["neck_flexion", "neck_lateral_bending", "neck_axial_rotation"],
            "arm": [f"{j}_{h}" for j in ("elv_angle", "shoulder_elv", "shoulder_rot", "elbow_flexion", "pro_sup")],
        }
        return {g: [n for n in names if self._walker.mjcf_model.find("joint", n) is not None]
                for g, names in groups.items()}


def hold_joints(walker, parts) -> list[str]:
    """Hold the joints of ``parts`` (keys of :data:`HELD_JOINTS`) at their reference angles; returns their names."""
    held = []
    for part in parts:
        if part not in HELD_JOINTS:
            raise ValueError(f"unknown held part {part!r}; valid choices: {', '.join(HELD_JOINTS)}")
        for name in HELD_JOINTS[part]:
            joint = walker.mjcf_model.find("joint", name)
            if joint is not None:  # a body without legs or trunk has nothing to hold
                walker.mjcf_model.equality.add("joint", name=f"hold_{name}", joint1=joint,
                                               polycoef=[0, 0, 0, 0, 0])  # q - q0 = 0
                held.append(name)
    return held


def build(body: str, senses=None, hand: str = "r", fill: float = 1.0,
          hold=("trunk", "legs"), **options):
    """The manip task on ``body``; ``fill``: water in the bottle (0: empty, 1: 0.5 L); ``hold``: parts
    of the body held still (the task is about eyes, head and arms; the paper's body sits still)."""
    from sms.envs.arenas import FloorArena
    from sms.envs.walker import MuscleWalker

    walker = MuscleWalker(body=body, senses=senses)
    hold_joints(walker, list(hold))
    arena = FloorArena()
    arena.attach(walker)  # fixed: a floating body stands with its pelvis held
    table, bottle, target = Table(), Bottle(fill=fill), TargetBottle()
    arena.attach(table)
    arena.add_free_entity(bottle)
    target.attach_to(arena)
    return Manip(walker, arena, table, bottle, target, hand=hand, **options), DEFAULT_TIME_LIMIT


from sms.envs.tasks import TaskEntry  # noqa: E402  (the registry discovers ``TASK``)

TASK = TaskEntry(build, default_body="sms_human", description=__doc__.splitlines()[0],
                 evaluator="sms.evaluation.manip")
