"""Each task's measurements on batched physics: task observables, reward inputs, episode state.

A task's reward terms, failure and success are its :class:`~sms.envs.rewards.RewardKernel`, the same pure
functions on torch batches as on one composer world; what is per backend is how the kernel's *inputs* and
the task's own observables are measured.  A :class:`BatchedTask` does that for ``num_worlds`` worlds from
the warp data's torch views, with the compiled composer task as its source of constants (site and joint
indices, the reference clip) and of each world's episode state at reset (the target, the reference time:
:meth:`BatchedTask.capture`, after the composer task has initialised that world's episode).

:data:`BATCHED_TASKS` has one entry per task the warp backend runs.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from sms.envs.senses.indexing import element_index
from sms.registry import Registry

View = Callable[[str], torch.Tensor]  # data field name -> (num_worlds, ...) tensor


class BatchedTask:
    """The measurements of one task for ``num_worlds`` worlds (see the module docstring).

    ``task``: the compiled composer task (after its first episode), ``cphysics`` its physics.
    Subclasses implement :meth:`capture`, :meth:`observables` (composer observable name -> tensor
    ``(num_worlds, ...)``, the task's own observables), :meth:`reward_inputs` (kernel input name ->
    ``(num_worlds, size)``) and, for a task with a ``tracking_error``, :meth:`tracking_error`.
    """

    def __init__(self, task, cphysics, num_worlds: int, device):
        self.task = task
        self.num_worlds = int(num_worlds)
        self.device = torch.device(device)
        self.dt = float(task.control_timestep)
        self.timestep = float(cphysics.model.opt.timestep)
        self.constraints = dict(task.constraints)
        self._act = self._index(cphysics, task.walker.actuators, "act")
        #: each world's physics time (s), float64 as MuJoCo's ``data.time``: the env sets it at a reset and adds
        #: one timestep per substep after each step (composer's clock: its time limit reads it too)
        self.clock = torch.zeros(self.num_worlds, dtype=torch.float64, device=self.device)

    def _index(self, cphysics, elements, attribute) -> tuple[str, torch.Tensor]:
        field, index = element_index(cphysics, list(elements), attribute)
        return field, torch.as_tensor(np.array(index, dtype=np.int64), device=self.device)

    def _read(self, view: View, where: tuple[str, torch.Tensor]) -> torch.Tensor:
        field, index = where
        return view(field)[:, index]

    def effort(self, view: View) -> torch.Tensor:
        """Mean squared muscle activation, ``(num_worlds, 1)``."""
        act = self._read(view, self._act).to(torch.float64)
        return (act * act).mean(dim=-1, keepdim=True) if act.shape[-1] else act.sum(-1, keepdim=True)

    #: the attributes that :meth:`capture` writes: each world's episode state, ``(num_worlds, ...)`` tensors (a
    #: reset bank, :class:`sms.envs.warp.bank.ResetBank`, keeps them per sampled start and copies them in)
    EPISODE_STATE: tuple[str, ...] = ()

    def capture(self, world: int, task, cphysics) -> None:
        """Take world ``world``'s episode state from ``task`` just after it initialised an episode (the
        attributes of :attr:`EPISODE_STATE`)."""

    def after_step(self) -> None:
        """Advance the task's own clocks by one control step (every world)."""

    def substep_hook(self, physics) -> Callable[[], None] | None:
        """What runs before each physics substep of a step (e.g. moving mocap bodies), or None."""
        return None

    def observables(self, view: View) -> dict[str, torch.Tensor]:
        return {}

    def reward_inputs(self, view: View) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def tracking_error(self, view: View, inputs: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """The task's ``tracking_error`` (``(num_worlds,)``), from the step's :meth:`reward_inputs` where it can
        (None: the task has none)."""
        return None


BATCHED_TASKS: Registry[type[BatchedTask]] = Registry("task of env.backend=warp")


@BATCHED_TASKS.register("reach")
class ReachBatch(BatchedTask):
    """reach: the fingertip-target vector (observation ``target``), the distance and the effort."""

    def __init__(self, task, cphysics, num_worlds, device):
        super().__init__(task, cphysics, num_worlds, device)
        self._tip = self._index(cphysics, [task.fingertip], "xpos")
        self.target = torch.zeros(num_worlds, 3, dtype=torch.float64, device=self.device)

    EPISODE_STATE = ("target",)

    def capture(self, world, task, cphysics):
        self.target[world] = torch.as_tensor(task.target_position, device=self.device)

    def _to_target(self, view):
        return self.target - self._read(view, self._tip)[:, 0].to(torch.float64)

    def observables(self, view):
        return {"target": self._to_target(view)}

    def reward_inputs(self, view):
        d = torch.linalg.vector_norm(self._to_target(view), dim=-1, keepdim=True)
        return {"distance": d, "effort": self.effort(view)}


class BatchedReference:
    """:meth:`sms.envs.reference.Reference.frame`'s interpolation for a batch of times, as tensors."""

    def __init__(self, reference, device):
        f64 = dict(dtype=torch.float64, device=device)
        self.dt = float(reference.dt)
        self.duration = float(reference.duration)
        self.loop = bool(reference.loop)
        self.frames = int(reference.num_frames)
        self.offset = torch.as_tensor(reference.cycle_offset, **f64)
        self.qpos = torch.as_tensor(reference.qpos, **f64)
        self.root_pos = torch.as_tensor(reference.root_pos, **f64)
        self.keypoints = torch.as_tensor(reference.keypoints, **f64)
        self.phases = None if reference.phases is None else torch.as_tensor(reference.phases, **f64)

    def locate(self, t: torch.Tensor):
        """``(i, j, a, k)``: frames, fraction and completed cycles of each time (as ``Reference._locate``)."""
        T = self.duration
        if self.loop:
            k = torch.floor(t / T)
            tl = t - k * T
        else:
            k, tl = torch.zeros_like(t), t.clamp(0.0, T)
        x = tl / self.dt
        i = torch.clamp(torch.floor(x), max=self.frames - 2).long()
        return i, i + 1, (x - i), k

    def phase(self, t: torch.Tensor) -> torch.Tensor:
        if self.phases is not None:  # (Reference.phase: the frames' phases, the short way round)
            i, j, a, _ = self.locate(t)
            step = torch.remainder(self.phases[j] - self.phases[i] + 0.5, 1.0) - 0.5
            return torch.remainder(self.phases[i] + a * step, 1.0)
        T = self.duration
        return torch.remainder(t, T) / T if self.loop else t.clamp(0.0, T) / T

    def keypoints_at(self, t: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        i, j, a, k = self.locate(t)
        a3 = a[:, None, None]
        kp = (1 - a3) * self.keypoints[i][:, rows] + a3 * self.keypoints[j][:, rows]
        return kp + (k[:, None] * self.offset)[:, None, :]

    def qpos_at(self, t: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
        i, j, a, _ = self.locate(t)
        return (1 - a[:, None]) * self.qpos[i][:, cols] + a[:, None] * self.qpos[j][:, cols]

    def root_position_at(self, t: torch.Tensor) -> torch.Tensor:
        """The pelvis position (``Reference.frame(t).root_pos``: interpolated, shifted by completed cycles)."""
        i, j, a, k = self.locate(t)
        return (1 - a[:, None]) * self.root_pos[i] + a[:, None] * self.root_pos[j] + k[:, None] * self.offset

    def root_velocity_at(self, t: torch.Tensor) -> torch.Tensor:
        i, j, _, _ = self.locate(t)
        return (self.root_pos[j] - self.root_pos[i]) / self.dt


def _minus_xy(d: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """``d`` (``(worlds, keypoints, 3)``) with each world's horizontal ``shift`` (``(worlds, 2)``) taken off x, y."""
    return torch.cat([d[..., :2] - shift[:, None, :], d[..., 2:]], dim=-1)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


@BATCHED_TASKS.register("walk")
class WalkBatch(BatchedTask):
    """walk: the reference clock of each world, the keypoint, joint, velocity and upright measurements."""

    def __init__(self, task, cphysics, num_worlds, device):
        super().__init__(task, cphysics, num_worlds, device)
        dev = self.device
        self.reference = BatchedReference(task.reference, dev)
        self.t = torch.zeros(num_worlds, dtype=torch.float64, device=dev)
        self._kp_sites = self._index(cphysics, task.keypoint_sites, "xpos")
        self._kp_rows = torch.as_tensor(task.keypoint_reference_index, device=dev)
        joints = task.tracked_joints
        self._joints = self._index(cphysics, joints, "qpos") if joints else None
        self._joint_cols = torch.as_tensor(task.tracked_reference_index, device=dev)
        bodies, up_local = task.upright_bodies
        self._upright = self._index(cphysics, bodies, "xmat")
        self._up_local = torch.as_tensor(up_local, dtype=torch.float64, device=dev)
        self.pelvis = int(cphysics.bind(task.pelvis_body).element_id)
        self._root_of_pelvis = int(cphysics.model.body_rootid[self.pelvis])
        self.playback = float(self.constraints["playback"])
        # (the observation's frame: :meth:`Walk._reference_obs`, the pelvis' unless the reference_in_world switch)
        self.local = bool(self.constraints["keypoint_frame"]) and not bool(task.switches.get("reference_in_world"))

    EPISODE_STATE = ("t",)

    def capture(self, world, task, cphysics):
        self.t[world] = float(task.reference_time)

    def after_step(self):
        self.t += self.dt * self.playback

    def _keypoints(self, view):
        return self._read(view, self._kp_sites).to(torch.float64)

    def observables(self, view):
        ph = 2 * np.pi * self.reference.phase(self.t)
        t_next = self.t + self.dt * self.playback
        d = self.reference.keypoints_at(t_next, self._kp_rows) - self._keypoints(view)
        if self.local:  # :meth:`Walk._reference_obs`: each relative to its pelvis' horizontal position
            d = _minus_xy(d, self.reference.root_position_at(t_next)[:, :2] - self._pelvis_xy(view))
        return {"phase": torch.stack([torch.sin(ph), torch.cos(ph)], dim=-1),
                "reference": d.reshape(self.num_worlds, -1)}

    def _pelvis_xy(self, view):
        return view("xpos")[:, self.pelvis, :2].to(torch.float64)

    def _sq_errors(self, view):
        """:meth:`Walk.keypoint_sq_errors` of every world: world and pelvis-relative, from one difference."""
        d = self._keypoints(view) - self.reference.keypoints_at(self.t, self._kp_rows)
        local = _minus_xy(d, self._pelvis_xy(view) - self.reference.root_position_at(self.t)[:, :2])
        return (d * d).sum(-1), (local * local).sum(-1)

    def pelvis_velocity(self, view) -> torch.Tensor:
        """World linear velocity of the pelvis' centre of mass (``mj_objectVelocity`` of the body, world frame)."""
        cvel = view("cvel")[:, self.pelvis].to(torch.float64)  # (ang, lin) at the subtree com of the root
        com = view("subtree_com")[:, self._root_of_pelvis].to(torch.float64)
        pos = view("xipos")[:, self.pelvis].to(torch.float64)
        return cvel[:, 3:] - _cross(pos - com, cvel[:, :3])

    def reward_inputs(self, view):
        d2, d2_local = self._sq_errors(view)
        ones = (self.num_worlds, 1)
        if self._joints is not None:
            e = self._read(view, self._joints).to(torch.float64) - self.reference.qpos_at(self.t, self._joint_cols)
            joint_mse = (e * e).mean(-1, keepdim=True)
        else:
            joint_mse = torch.zeros(ones, dtype=torch.float64, device=self.device)
        mats = self._read(view, self._upright).to(torch.float64).reshape(self.num_worlds, -1, 3, 3)
        ups = torch.einsum("nbij,bj->nbi", mats, self._up_local)
        return {
            "keypoint_msd": d2.mean(-1, keepdim=True),
            "keypoint_mean": torch.sqrt(d2).mean(-1, keepdim=True),
            "keypoint_msd_local": d2_local.mean(-1, keepdim=True),
            "keypoint_mean_local": torch.sqrt(d2_local).mean(-1, keepdim=True),
            "joint_mse": joint_mse,
            "root_velocity": self.pelvis_velocity(view)[:, :2],
            "root_offset": self.reference.root_position_at(self.t)[:, :2] - self._pelvis_xy(view),
            "reference_velocity": self.reference.root_velocity_at(self.t)[:, :2],
            "upright": ups[..., 2].mean(-1, keepdim=True),
            "effort": self.effort(view),
            "pelvis_height": view("xpos")[:, self.pelvis, 2:3].to(torch.float64),
        }

    def tracking_error(self, view, inputs):
        """:meth:`Walk.tracking_error`: the mean keypoint distance, the ``keypoint_mean`` input."""
        return inputs["keypoint_mean"][:, 0]


def _atan2_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The angle between vectors ``a`` and ``b`` (``(..., 3)``), as ``atan2(|a x b|, a . b)``: composer's
    ``arccos(clip(a . b, -1, 1))`` of unit vectors, without arccos' loss of precision near 0 and pi
    (float32 axes that are 1e-7 from parallel give 5e-4 rad through arccos, 1e-7 through atan2)."""
    return torch.atan2(torch.linalg.vector_norm(_cross(a, b), dim=-1), (a * b).sum(-1))


@BATCHED_TASKS.register("bike")
class BikeBatch(BatchedTask):
    """bike: each world's reference pedalling clock (start crank, episode time), the keypoints in the
    bicycle frame, the crank's and trunk's speeds and the grips' distances from the palms."""

    def __init__(self, task, cphysics, num_worlds, device):
        super().__init__(task, cphysics, num_worlds, device)
        dev = self.device
        f64 = dict(dtype=torch.float64, device=dev)
        self.kernel = task.kernel
        self.omega = float(task.target_omega)
        # The keypoints: sites and bodies (Bike.keypoints' (kind, id) pairs), put back in the reference's order.
        kinds = task.keypoint_index
        self._kp_sites = torch.as_tensor([i for k, i in kinds if k == 0], dtype=torch.int64, device=dev)
        self._kp_bodies = torch.as_tensor([i for k, i in kinds if k != 0], dtype=torch.int64, device=dev)
        order = [j for j, (k, _) in enumerate(kinds) if k == 0] + [j for j, (k, _) in enumerate(kinds) if k != 0]
        self._kp_order = torch.as_tensor(np.argsort(order), dtype=torch.int64, device=dev)
        bike = task.bicycle
        self._frame = int(cphysics.bind(bike.frame).element_id)
        self._torso = int(cphysics.bind(task.torso).element_id)
        crank = cphysics.bind(bike.crank_joint)
        self._crank_qpos, self._crank_dof = int(crank.qposadr), int(crank.dofadr)
        hands, grips, local = task.hands, bike.grips, task.grip_in_hand
        self._hands = torch.as_tensor([int(cphysics.bind(hands[s]).element_id) for s in ("r", "l")], device=dev)
        self._grips = torch.as_tensor([int(cphysics.bind(grips[s]).element_id) for s in ("r", "l")], device=dev)
        self._grip_local = torch.as_tensor(np.stack([local.get(s, np.zeros(3)) for s in ("r", "l")]), **f64)
        # The reference clock: the physics time (``clock``) since the episode's start time, from its start crank.
        self.t0 = torch.zeros(num_worlds, **f64)
        self.start_crank = torch.zeros(num_worlds, **f64)

    EPISODE_STATE = ("t0", "start_crank")

    def capture(self, world, task, cphysics):
        self.t0[world] = float(task.episode_start_time)
        self.start_crank[world] = float(task.start_crank)

    def elapsed(self) -> torch.Tensor:
        """Episode time of each world (``physics.data.time - t0``), ``(num_worlds,)``."""
        return self.clock - self.t0

    def reference_crank(self, t: torch.Tensor) -> torch.Tensor:
        """The reference clock's crank angle at episode time ``t`` (:meth:`Bike.reference_crank`)."""
        return self.start_crank + self.omega * t

    def keypoints(self, view) -> torch.Tensor:
        """Body keypoints relative to the bicycle frame's origin, ``(num_worlds, K, 3)`` (:meth:`Bike.keypoints`)."""
        parts = [view("site_xpos")[:, self._kp_sites], view("xpos")[:, self._kp_bodies]]
        kp = torch.cat(parts, dim=1)[:, self._kp_order].to(torch.float64)
        return kp - view("xpos")[:, self._frame, None].to(torch.float64)

    def _crank(self, view):
        c = view("qpos")[:, self._crank_qpos].to(torch.float64)
        w = view("qvel")[:, self._crank_dof].to(torch.float64)
        return c, w

    def observables(self, view):
        c, w = self._crank(view)
        t = self.elapsed()
        ref = self.reference_crank(t)
        crank = torch.stack([torch.cos(c), torch.sin(c), w, torch.cos(ref), torch.sin(ref),
                             torch.full_like(c, self.omega)], dim=-1)
        nxt = self.kernel.reference(self.reference_crank(t + self.dt))  # one control step ahead
        return {"crank": crank, "reference": (nxt - self.keypoints(view)).reshape(self.num_worlds, -1)}

    def grip_holds(self, view) -> torch.Tensor:
        """Where each palm holds its grip's centre (world), ``(num_worlds, 2, 3)``, right then left."""
        pos = view("xpos")[:, self._hands].to(torch.float64)
        mat = view("xmat")[:, self._hands].to(torch.float64).reshape(self.num_worlds, 2, 3, 3)
        return pos + torch.einsum("nsij,sj->nsi", mat, self._grip_local)

    def reward_inputs(self, view):
        n = self.num_worlds
        spin = view("cvel")[:, self._torso, :3].to(torch.float64)
        d = self.grip_holds(view) - view("xpos")[:, self._grips].to(torch.float64)
        _, w = self._crank(view)
        return {
            "keypoints": self.keypoints(view).reshape(n, -1),
            "time": self.elapsed()[:, None],
            "start_crank": self.start_crank[:, None].clone(),
            "crank_velocity": w[:, None],
            "trunk_spin": (spin * spin).sum(-1, keepdim=True),
            "hand_distance": (d * d).sum((-2, -1))[:, None],
            "effort": self.effort(view),
        }

    def tracking_error(self, view, inputs):
        """The largest keypoint distance from the reference (m), ``(num_worlds,)``, of the ``keypoints`` input."""
        ref = self.kernel.reference(self.reference_crank(self.elapsed()))
        keypoints = inputs["keypoints"].reshape(self.num_worlds, -1, 3)
        return torch.linalg.vector_norm(keypoints - ref, dim=-1).amax(-1)


def _ids(cphysics, elements, device) -> torch.Tensor:
    """The model ids of MJCF ``elements`` (``(n,)`` int64)."""
    return torch.as_tensor(np.array(np.atleast_1d(cphysics.bind(list(elements)).element_id), dtype=np.int64),
                           device=device)


#: mujoco_warp's ``ContactType.CONSTRAINT`` bit: a contact of the collision pipeline (C MuJoCo's ``d.contact``);
#: the others are contacts made only for collision sensors or the passive metric
_CONTACT_CONSTRAINT = 1


@BATCHED_TASKS.register("manip")
class ManipBatch(BatchedTask):
    """manip: each world's target (start, direction, the mocap clock of its ``before_substep``), the object's
    pose and speed, the grasp centre, the eyes' fixation point and the hand's touch zones on the bottle.

    Which bodies touch the bottle is read from mujoco_warp's batched contact arrays (all worlds' contacts
    in one list with their world ids), so the warp physics is needed: :meth:`substep_hook` keeps it.
    """

    def __init__(self, task, cphysics, num_worlds, device):
        super().__init__(task, cphysics, num_worlds, device)
        dev = self.device
        f64 = dict(dtype=torch.float64, device=dev)
        from dm_control import mjcf

        from sms.envs.tasks.manip import MAX_FIXATION_RANGE, RIGHT

        c = self.constraints
        self.speed, self.move_time, self.travel = (float(c[k]) for k in ("target_speed", "move_time", "target_travel"))
        self.right = torch.as_tensor(RIGHT, **f64)
        self.max_range = float(MAX_FIXATION_RANGE)
        self.rest_height = float(task.rest_height)
        m = cphysics.model
        self._bottle = int(cphysics.bind(task.bottle.body).element_id)
        self._bottle_dof = int(cphysics.bind(mjcf.get_frame_freejoint(task.bottle.mjcf_model)).dofadr)
        self._target = int(m.name2id(task.target.frame.full_identifier, "body"))  # (a bound mocap frame has no id)
        self._mocap = int(m.body_mocapid[self._target])
        self._tips = self._index(cphysics, task.fingertips, "xpos")
        eyes = task.eyes
        self._eyes = _ids(cphysics, eyes, dev) if len(eyes) >= 2 else None
        self._geom_body = torch.as_tensor(np.asarray(m.geom_bodyid), dtype=torch.int64, device=dev)
        self._nbody = int(m.nbody)
        is_obj = np.zeros(int(m.ngeom), dtype=bool)
        is_obj[np.atleast_1d(cphysics.bind(task.bottle.geoms).element_id)] = True
        self._is_object = torch.as_tensor(is_obj, device=dev)
        sensors = task.hand_touch_sensors
        self._touch = self._index(cphysics, sensors, "sensordata") if sensors else None
        self._touch_bodies = _ids(cphysics, [s.site.parent for s in sensors], dev) if sensors else None
        self._hand_bodies = _ids(cphysics, task.hand_bodies, dev)
        # Each world's target: where it starts and which way it moves.
        self.target_start = torch.zeros(num_worlds, 3, **f64)
        self.direction = torch.ones(num_worlds, **f64)

    EPISODE_STATE = ("target_start", "direction")

    def capture(self, world, task, cphysics):
        self.target_start[world] = torch.as_tensor(task.target_start, device=self.device)
        self.direction[world] = float(task.direction)

    def target_position(self, time: torch.Tensor) -> torch.Tensor:
        """Where each world's target is at physics time ``time`` (:meth:`Manip.target_position`), ``(n, 3)``."""
        travel = torch.clamp(self.speed * torch.clamp(time - self.move_time, min=0.0), max=self.travel)
        return self.target_start + (self.direction * travel)[:, None] * self.right

    def substep_hook(self, physics):
        """Manip's ``before_substep``: the target bottle (a mocap body) moved to where it is at the physics time
        before the substep (``clock`` at the step's start, plus one timestep per substep: the same float64
        sums as the env's clock, which advances after the step)."""
        mocap = physics.view("mocap_pos")
        time = self.clock.clone()

        def before_substep():
            mocap[:, self._mocap] = self.target_position(time).to(mocap.dtype)
            time.add_(self.timestep)

        return before_substep

    # ------------------------------------------------------------ measures
    def object_pose(self, view):
        """The bottle's world position (its body's origin) and quaternion, ``(num_worlds, 3)``, ``(num_worlds, 4)``."""
        return (view("xpos")[:, self._bottle].to(torch.float64), view("xquat")[:, self._bottle].to(torch.float64))

    def target_pose(self, view):
        """The target's mocap position and quaternion."""
        return (view("mocap_pos")[:, self._mocap].to(torch.float64),
                view("mocap_quat")[:, self._mocap].to(torch.float64))

    def grasp_centre(self, view) -> torch.Tensor:
        """The mean position of the fingertips and the 3rd metacarpal, ``(num_worlds, 3)``."""
        return self._read(view, self._tips).to(torch.float64).mean(dim=1)

    def orientation_error(self, view) -> torch.Tensor:
        """Angle (rad) between the bottle's axis and the target's (their bodies' z axes), ``(num_worlds,)``."""
        a = view("xmat")[:, self._bottle].to(torch.float64).reshape(self.num_worlds, 3, 3)[..., 2]
        t = view("xmat")[:, self._target].to(torch.float64).reshape(self.num_worlds, 3, 3)[..., 2]
        return _atan2_angle(a, t)

    def fixation_point(self, view) -> torch.Tensor | None:
        """Where the eyes' visual axes (-z of each eye camera) pass closest (:func:`closest_approach` for each
        world), ``(num_worlds, 3)``; None for a body without two eyes."""
        if self._eyes is None:
            return None
        pos = view("cam_xpos")[:, self._eyes].to(torch.float64)
        mat = view("cam_xmat")[:, self._eyes].to(torch.float64).reshape(self.num_worlds, -1, 3, 3)
        p1, p2 = pos[:, 0], pos[:, 1]
        d1, d2 = -mat[:, 0, :, 2], -mat[:, 1, :, 2]
        d1 = d1 / torch.linalg.vector_norm(d1, dim=-1, keepdim=True)
        d2 = d2 / torch.linalg.vector_norm(d2, dim=-1, keepdim=True)
        w = p1 - p2
        b, d, e = (d1 * d2).sum(-1), (d1 * w).sum(-1), (d2 * w).sum(-1)
        denom = 1.0 - b * b
        r = self.max_range
        t1 = torch.where(denom < 1e-9, torch.full_like(b, r),
                         torch.clamp((b * e - d) / torch.where(denom < 1e-9, torch.ones_like(denom), denom), 0.0, r))
        t2 = torch.clamp(t1 * b + e, 0.0, r)
        t1 = torch.clamp(t2 * b - d, 0.0, r)
        return 0.5 * ((p1 + t1[:, None] * d1) + (p2 + t2[:, None] * d2))

    def bodies_touching_object(self, view) -> torch.Tensor:
        """``(num_worlds, nbody)`` bool: the bodies with a contact (of the collision pipeline, as C MuJoCo's
        ``d.contact``) between one of their geoms and one of the bottle's (:meth:`Manip._bodies_touching_object`),
        from mujoco_warp's contact list of all worlds (``contact.geom``, ``.worldid``, ``.type``, ``nacon``)."""
        geom = view("contact.geom").to(torch.int64)  # (naconmax, 2)
        world = view("contact.worldid").to(torch.int64)
        kind = view("contact.type").to(torch.int64)
        nacon = view("nacon").to(torch.int64)  # (1,): contacts in use
        used = (torch.arange(geom.shape[0], device=geom.device) < nacon) & ((kind & _CONTACT_CONSTRAINT) != 0)
        g = geom.clamp(min=0)
        obj = self._is_object[g] & (geom >= 0)
        one = obj[:, 0] ^ obj[:, 1]  # exactly one side on the bottle
        other = torch.where(obj[:, 0], g[:, 1], g[:, 0])
        hit = (used & one).to(torch.int64)
        flat = world.clamp(0, self.num_worlds - 1) * self._nbody + self._geom_body[other]
        count = torch.zeros(self.num_worlds * self._nbody, dtype=torch.int64, device=geom.device)
        count.scatter_add_(0, flat, hit)
        return count.reshape(self.num_worlds, self._nbody).to(self.device) > 0

    def zone_forces(self, view) -> torch.Tensor:
        """Each hand touch zone's reading while its segment touches the bottle, else 0 (N), ``(num_worlds, Z)``;
        without touch sensors ``(num_worlds, 1)``: how many hand segments touch the bottle."""
        touching = self.bodies_touching_object(view)
        if self._touch is None:
            return touching[:, self._hand_bodies].sum(-1, keepdim=True).to(torch.float64)
        force = self._read(view, self._touch).to(torch.float64)
        return torch.where(touching[:, self._touch_bodies], force, torch.zeros_like(force))

    def grasp_contacts(self, view) -> torch.Tensor:
        """How many touch zones press on the bottle (or hand segments touch it, without touch sensors)."""
        f = self.zone_forces(view)
        if self._touch is None:
            return f[:, 0].to(torch.int64)
        return (f > float(self.constraints["grasp_force"])).sum(-1)

    # ------------------------------------------------------------ outputs
    def observables(self, view):
        pos, quat = self.object_pose(view)
        tpos, tquat = self.target_pose(view)
        vel = view("qvel")[:, self._bottle_dof:self._bottle_dof + 3].to(torch.float64)
        return {"object_pose": torch.cat([pos, quat], -1), "object_velocity": vel,
                "target_pose": torch.cat([tpos, tquat], -1), "hand_to_object": pos - self.grasp_centre(view)}

    def reward_inputs(self, view):
        obj, _ = self.object_pose(view)
        tpos, _ = self.target_pose(view)
        fix = self.fixation_point(view)
        one = lambda x: x[:, None]  # noqa: E731
        gaze = (torch.zeros(self.num_worlds, dtype=torch.float64, device=self.device) if fix is None
                else torch.linalg.vector_norm(fix - obj, dim=-1))
        return {
            "position": one(torch.linalg.vector_norm(obj - tpos, dim=-1)),
            "orientation": one(self.orientation_error(view)),
            "approach": one(torch.linalg.vector_norm(self.grasp_centre(view) - obj, dim=-1)),
            "gaze": one(gaze),
            "rise": one(obj[:, 2] - self.rest_height),
            "zone_force": self.zone_forces(view),
            "effort": self.effort(view),
        }
