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
        self.constraints = dict(task.constraints)
        self._act = self._index(cphysics, task.walker.actuators, "act")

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

    def capture(self, world: int, task, cphysics) -> None:
        """Take world ``world``'s episode state from ``task`` just after it initialised an episode."""

    def after_step(self) -> None:
        """Advance the task's own clocks by one control step (every world)."""

    def substep_hook(self, physics) -> Callable[[], None] | None:
        """What runs before each physics substep of a step (e.g. moving mocap bodies), or None."""
        return None

    def observables(self, view: View) -> dict[str, torch.Tensor]:
        return {}

    def reward_inputs(self, view: View) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def tracking_error(self, view: View) -> torch.Tensor | None:
        return None


BATCHED_TASKS: Registry[type[BatchedTask]] = Registry("task of env.backend=warp")


@BATCHED_TASKS.register("reach")
class ReachBatch(BatchedTask):
    """reach: the fingertip-target vector (observation ``target``), the distance and the effort."""

    def __init__(self, task, cphysics, num_worlds, device):
        super().__init__(task, cphysics, num_worlds, device)
        self._tip = self._index(cphysics, [task.fingertip], "xpos")
        self.target = torch.zeros(num_worlds, 3, dtype=torch.float64, device=self.device)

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

    def root_velocity_at(self, t: torch.Tensor) -> torch.Tensor:
        i, j, _, _ = self.locate(t)
        return (self.root_pos[j] - self.root_pos[i]) / self.dt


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

    def capture(self, world, task, cphysics):
        self.t[world] = float(task.reference_time)

    def after_step(self):
        self.t += self.dt * self.playback

    def _keypoints(self, view):
        return self._read(view, self._kp_sites).to(torch.float64)

    def observables(self, view):
        ph = 2 * np.pi * self.reference.phase(self.t)
        nxt = self.reference.keypoints_at(self.t + self.dt * self.playback, self._kp_rows)
        return {"phase": torch.stack([torch.sin(ph), torch.cos(ph)], dim=-1),
                "reference": (nxt - self._keypoints(view)).reshape(self.num_worlds, -1)}

    def _sq_errors(self, view):
        ref = self.reference.keypoints_at(self.t, self._kp_rows)
        return ((self._keypoints(view) - ref) ** 2).sum(-1)

    def pelvis_velocity(self, view) -> torch.Tensor:
        """World linear velocity of the pelvis' centre of mass (``mj_objectVelocity`` of the body, world frame)."""
        cvel = view("cvel")[:, self.pelvis].to(torch.float64)  # (ang, lin) at the subtree com of the root
        com = view("subtree_com")[:, self._root_of_pelvis].to(torch.float64)
        pos = view("xipos")[:, self.pelvis].to(torch.float64)
        return cvel[:, 3:] - _cross(pos - com, cvel[:, :3])

    def reward_inputs(self, view):
        d2 = self._sq_errors(view)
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
            "joint_mse": joint_mse,
            "root_velocity": self.pelvis_velocity(view)[:, :2],
            "reference_velocity": self.reference.root_velocity_at(self.t)[:, :2],
            "upright": ups[..., 2].mean(-1, keepdim=True),
            "effort": self.effort(view),
            "pelvis_height": view("xpos")[:, self.pelvis, 2:3].to(torch.float64),
        }

    def tracking_error(self, view):
        return torch.sqrt(self._sq_errors(view)).mean(-1)
