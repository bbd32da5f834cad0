"""Muscle-length PD control: the action sets a target length per muscle, a PD law gives each muscle a force,
and MuJoCo's muscle model turns that force into the control that produces it.

KINESIS (Simos et al. 2025, arXiv:2503.14637; ``control_mode: PD``) controls MyoLegs this way and learns
motion imitation from it: the force of muscle ``i`` is

    f_i = clip(kp_i (l*_i - l_i) - kd_i v_i, -F0_i, 0),    kp_i = 5 F0_i (per metre),  kd_i = 0.1 kp_i (s),

with ``l``, ``v`` the actuator's length and velocity and ``F0`` its peak isometric force (pulling forces are
negative in MuJoCo), and the control is the activation that makes the muscle produce ``f`` at its present
length and velocity, ``u = clip((f - b) / min(g, -1), 0, 1)``, from MuJoCo's muscle gain ``g = -F0 FL(L) FV(V)``
and passive force ``b = -F0 FP(L)`` (``mju_muscleGain``, ``mju_muscleBias``: MuJoCo's documented piecewise
quadratic curves of the normalised length ``L`` and velocity ``V``, written here over arrays so that the law
runs for every muscle at once, on numpy for the composer backend and on torch for MuJoCo Warp's worlds).
The law is evaluated before every physics substep.  ``sms`` maps an excitation ``e`` in [0, 1] to the target
length ``l* = lo + e (hi - lo)`` over the actuator's ``lengthrange`` (KINESIS maps its action over
``[0, hi]``): ``e`` is the fraction of the muscle's range it is told to sit at; or (``pd_center``) to
``l* = l0 + (2 e - 1) (hi - lo)`` around the muscle's length ``l0`` at the episode's start, so that
``e = 0.5`` holds the start pose, as exciting nothing does with a postural tone.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

MINVAL = 1e-15  # MuJoCo's mjMINVAL: the curves' guard against a zero denominator

#: KINESIS's gains: kp = 5 F0 per metre of length error, kd = 0.1 kp
KP_SCALE, KD_SCALE = 5.0, 0.1


def _backend(x) -> tuple[Any, Any]:
    """``(where, clip)`` of the array library ``x`` belongs to (numpy or torch)."""
    if isinstance(x, np.ndarray):
        return np.where, np.clip
    import torch

    return torch.where, torch.clamp


@dataclasses.dataclass
class MusclePD:
    """The per-actuator constants of the law (arrays of one library, ``(nu,)`` each)."""

    lo: Any  # lengthrange[0] (m)
    hi: Any  # lengthrange[1] (m)
    force: Any  # F0 (N), with MuJoCo's scale / acc0 where the model leaves it automatic
    length_scale: Any  # L0 = (hi - lo) / (range[1] - range[0]): metres per unit of normalised length
    range_lo: Any  # range[0]: the normalised length at lengthrange[0]
    lmin: Any
    lmax: Any
    vmax: Any
    fpmax: Any
    fvmax: Any
    kp: Any
    kd: Any

    @classmethod
    def from_model(cls, model: mujoco.MjModel, kp_scale: float = KP_SCALE, kd_scale: float = KD_SCALE) -> "MusclePD":
        """The constants of every actuator of ``model``, which must all be MuJoCo muscles."""
        nu = model.nu
        muscle = (model.actuator_gaintype[:nu] == mujoco.mjtGain.mjGAIN_MUSCLE) & \
                 (model.actuator_biastype[:nu] == mujoco.mjtBias.mjBIAS_MUSCLE)
        if not muscle.all():
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in np.flatnonzero(~muscle)]
            raise ValueError(f"muscle-length PD control needs MuJoCo muscles; actuator(s) {names[:5]} are not")
        if not (np.isfinite(kp_scale) and kp_scale > 0 and np.isfinite(kd_scale) and kd_scale >= 0):
            raise ValueError(f"muscle-length PD gains must be kp > 0 and kd >= 0, got kp {kp_scale:g}, kd {kd_scale:g}")
        prm = np.asarray(model.actuator_gainprm[:nu], dtype=np.float64)
        lr = np.asarray(model.actuator_lengthrange[:nu], dtype=np.float64)
        acc0 = np.asarray(model.actuator_acc0[:nu], dtype=np.float64)
        force = np.where(prm[:, 2] < 0, prm[:, 3] / np.maximum(MINVAL, acc0), prm[:, 2])
        length_scale = (lr[:, 1] - lr[:, 0]) / np.maximum(MINVAL, prm[:, 1] - prm[:, 0])
        kp = kp_scale * force
        return cls(lo=lr[:, 0], hi=lr[:, 1], force=force, length_scale=length_scale, range_lo=prm[:, 0],
                   lmin=prm[:, 4], lmax=prm[:, 5], vmax=prm[:, 6], fpmax=prm[:, 7], fvmax=prm[:, 8],
                   kp=kp, kd=kd_scale * kp)

    def to(self, **kwargs) -> "MusclePD":
        """The same constants as torch tensors (``torch.as_tensor`` keyword arguments: ``device``, ``dtype``)."""
        import torch

        return MusclePD(**{f.name: torch.as_tensor(getattr(self, f.name), **kwargs) for f in dataclasses.fields(self)})

    # ---------------------------------------------------------------- MuJoCo's muscle model, over arrays
    def _normalised(self, length, velocity=None):
        """MuJoCo's normalised length ``L`` (1: optimal) and velocity ``V`` (lengths per ``vmax`` s)."""
        _, clip = _backend(length)
        L = self.range_lo + (length - self.lo) / clip(self.length_scale, MINVAL, None)
        if velocity is None:
            return L, None
        return L, velocity / clip(self.length_scale * self.vmax, MINVAL, None)

    def gain(self, length, velocity):
        """``mju_muscleGain`` of every actuator: force per unit activation (N, negative)."""
        where, clip = _backend(length)
        L, V = self._normalised(length, velocity)
        lmin, lmax = self.lmin, self.lmax
        a, b = 0.5 * (lmin + 1.0), 0.5 * (1.0 + lmax)

        def sq(x):
            return x * x

        x1 = (L - lmin) / clip(a - lmin, MINVAL, None)
        x2 = (1.0 - L) / clip(1.0 - a, MINVAL, None)
        x3 = (L - 1.0) / clip(b - 1.0, MINVAL, None)
        x4 = (lmax - L) / clip(lmax - b, MINVAL, None)
        fl = where(L <= a, 0.5 * sq(x1), where(L <= 1.0, 1.0 - 0.5 * sq(x2),
                                                 where(L <= b, 1.0 - 0.5 * sq(x3), 0.5 * sq(x4))))
        fl = where((L < lmin) | (L > lmax), 0.0 * fl, fl)
        y = self.fvmax - 1.0
        fv = where(V <= -1.0, 0.0 * V, where(V <= 0.0, sq(V + 1.0),
                                             where(V <= y, self.fvmax - sq(y - V) / clip(y, MINVAL, None),
                                                   self.fvmax + 0.0 * V)))
        return -self.force * fl * fv

    def bias(self, length):
        """``mju_muscleBias`` of every actuator: the passive force (N, negative)."""
        where, clip = _backend(length)
        L, _ = self._normalised(length)
        b = 0.5 * (1.0 + self.lmax)
        x_mid = (L - 1.0) / clip(b - 1.0, MINVAL, None)
        x_far = (L - b) / clip(b - 1.0, MINVAL, None)
        fp = where(L <= 1.0, 0.0 * L, where(L <= b, 0.5 * x_mid * x_mid, 0.5 + x_far))
        return -self.force * self.fpmax * fp

    # ---------------------------------------------------------------- the law
    def target_length(self, excitation, center=None):
        """The target lengths of excitations ``e`` (``(..., nu)``) in [0, 1]: ``l* = lo + e (hi - lo)`` over the
        length range, or with ``center`` (lengths, e.g. the episode's start pose's) ``l* = center + (2 e - 1)
        (hi - lo)``: ``e = 0.5`` holds that pose, 0 and 1 move the target a whole range either way."""
        if center is None:
            return self.lo + excitation * (self.hi - self.lo)
        return center + (2.0 * excitation - 1.0) * (self.hi - self.lo)

    def force_command(self, target, length, velocity):
        """The PD force ``clip(kp (l* - l) - kd v, -F0, 0)`` (N)."""
        f = self.kp * (target - length) - self.kd * velocity
        if isinstance(f, np.ndarray):
            return np.clip(f, -self.force, 0.0)
        import torch

        return torch.maximum(f.clamp(max=0.0), -self.force)

    def control(self, target, length, velocity):
        """The control in [0, 1] that makes each muscle at ``length``, ``velocity`` produce the PD force toward
        ``target``: ``clip((f - b) / min(g, -1), 0, 1)``."""
        _, clip = _backend(length)
        g = self.gain(length, velocity)
        u = (self.force_command(target, length, velocity) - self.bias(length)) / clip(g, None, -1.0)
        return clip(u, 0.0, 1.0)
