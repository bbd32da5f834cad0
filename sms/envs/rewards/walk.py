"""walk's reward kernel: Gaussian kernels of the tracking errors, with the stage's widths and thresholds.

Inputs (stage-independent; the reference frame is the one of the post-step state,
so relabelling never re-plays the reference clock):

* ``keypoint_msd``: mean over keypoints of the squared distance to the reference (m^2);
* ``keypoint_mean``: mean keypoint distance (m; termination and success);
* ``keypoint_msd_local`` / ``keypoint_mean_local``: the same with every keypoint relative to its own
  pelvis' horizontal position (the body's, the reference's); the stage's ``keypoint_frame`` (0 world,
  1 pelvis) picks which pair the keypoint term, the tracking failure and success read;
* ``joint_mse``: mean squared error of the tracked joint angles (rad^2);
* ``root_velocity``: the pelvis' horizontal velocity (2, m/s) and ``reference_velocity``
  the reference's root velocity at real-time playback (2, m/s; the stage's ``playback`` scales it);
* ``root_offset``: the reference pelvis' horizontal position minus the body's, in the world (2, m): the
  ``root_position`` term and the ``lag`` failure (``max_root_error``) tie the body to the reference's progress;
* ``upright``: mean cosine of the torso/head up axes with the vertical;
* ``effort``: mean squared muscle activation; ``pelvis_height`` (m).
"""
from __future__ import annotations

from sms.envs.rewards import RewardKernel, indicator, namespace


class WalkKernel(RewardKernel):
    terms = ("keypoints", "joint_pose", "root_velocity", "root_position", "upright", "effort", "alive")
    #: root_position weighs nothing unless a stage weighs it (stages written before it keep their returns)
    default_weights = {"root_position": 0.0}

    def __init__(self, has_joints: bool = True):
        self.has_joints = bool(has_joints)

    def inputs(self) -> dict[str, int]:
        return {"keypoint_msd": 1, "keypoint_mean": 1, "keypoint_msd_local": 1, "keypoint_mean_local": 1,
                "joint_mse": 1, "root_velocity": 2, "root_offset": 2,
                "reference_velocity": 2, "upright": 1, "effort": 1, "pelvis_height": 1}

    @staticmethod
    def _keypoints(x, p, which: str):
        """``x[which]`` or, in a stage with ``keypoint_frame`` 1, its pelvis-relative twin, ``(...)``."""
        return x[which + "_local" if p["keypoint_frame"] else which][..., 0]

    def reward_terms(self, x, p):
        msd = self._keypoints(x, p, "keypoint_msd")
        xp = namespace(msd)
        joint = xp.exp(-x["joint_mse"][..., 0] / p["joint_scale"] ** 2)
        dv = x["root_velocity"] - x["reference_velocity"] * p["playback"]
        return {
            "keypoints": xp.exp(-msd / p["keypoint_scale"] ** 2),
            "joint_pose": joint if self.has_joints else joint * 0.0,
            "root_velocity": xp.exp(-xp.sum(dv * dv, axis=-1) / p["velocity_scale"] ** 2),
            "root_position": xp.exp(-xp.sum(x["root_offset"] ** 2, axis=-1) / p["root_scale"] ** 2),
            "upright": x["upright"][..., 0],
            "effort": -x["effort"][..., 0],
            "alive": msd * 0.0 + 1.0,
        }

    def failure_reasons(self, x, p):
        return {"fall": x["pelvis_height"][..., 0] < p["fall_height"],
                "tracking": self._keypoints(x, p, "keypoint_mean") > p["max_keypoint_error"],
                "lag": _norm2(x["root_offset"]) > p["max_root_error"] ** 2}

    def success(self, x, p):
        e = self._keypoints(x, p, "keypoint_mean")
        return indicator(e < p["tolerance"], e)


def _norm2(v):
    """Squared length of the last axis of ``v`` (numpy or torch)."""
    return (v * v).sum(-1)
