"""Static optimisation: the muscle activations that hold a pose at rest, or give a moving state its acceleration.

The classic muscle-redundancy solution (Crowninshield & Brand 1981; OpenSim's static
optimisation) for one pose with zero velocity and acceleration.  The equations of motion
at rest are

    qfrc_bias - qfrc_passive = M^T (g * a + b) + J^T f

with ``M`` the actuators' moment arms (``nu x nv``), ``g`` and ``b`` each muscle's force
per unit activation and its activation-independent (passive) force at this length and
zero velocity, ``a`` the activations and ``f`` the constraint forces: contacts and joint
limits pushing only (``f >= 0``, MuJoCo's pyramidal cone, so friction is inside the
cone), equality constraints either way.  :func:`static_activations` finds ``0 <= a <= 1``
and ``f`` that satisfy it in the least-squares sense with ``weight^2 |a|^2`` added (the
least activation among the solutions; SciPy's bounded least squares).  Every degree of
freedom counts, the free root's too: the ground must carry the body through its contacts.

A pose that no activation can hold (one foot on its toes, the other in the air) gets the
best compromise; :attr:`StaticSolution.residual` says how far it is from equilibrium.

:func:`inverse_dynamics_activations` solves the same problem for a moving state and a desired
acceleration ``qacc`` (the static-optimisation step of computed muscle control, Thelen & Anderson
2006, at one instant; MyoSuite's CMC tutorial does it per frame of a clip):

    H qacc + qfrc_bias - qfrc_passive = M^T (g * a + b) + J^T f

with ``H`` the joint-space inertia, ``qfrc_bias`` the Coriolis, centrifugal and gravity forces at
the state's velocities, and ``g`` and ``b`` at the muscles' present lengths and velocities.
"""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

#: m: how far the body is lowered while solving, so that contacts touching the floor are active rows
CONTACT_SINK = 0.002


@dataclasses.dataclass
class StaticSolution:
    activation: np.ndarray  # (nu,) in [0, 1]; 0 for actuators without an activation state
    residual: np.ndarray  # (nv,) generalised force left unbalanced (N or N m)

    @property
    def root_residual(self) -> float:
        """Largest unbalanced force or torque on the free root (the first 6 dofs), 0 without one."""
        return float(np.max(np.abs(self.residual[:6]))) if self.residual.size >= 6 else 0.0


def _dense(values, rownnz, rowadr, colind, nrow: int, ncol: int) -> np.ndarray:
    """MuJoCo's compressed-row matrix as a dense ``(nrow, ncol)`` array (``mju_sparse2dense``, which
    wants contiguous arrays, the row counts and addresses of ``nrow`` rows)."""
    out = np.zeros((nrow, ncol))
    if nrow:
        i32 = dict(dtype=np.int32)
        mujoco.mju_sparse2dense(out, np.ascontiguousarray(values, dtype=np.float64),
                                np.ascontiguousarray(rownnz[:nrow], **i32), np.ascontiguousarray(rowadr[:nrow], **i32),
                                np.ascontiguousarray(colind, **i32))
    return out


def static_activations(model: mujoco.MjModel, data: mujoco.MjData, weight: float = 1.0,
                       sink: float = CONTACT_SINK) -> StaticSolution:
    """The activations that hold ``data``'s pose at rest (see the module docstring).

    ``weight`` (N per unit activation): the activation penalty against the force residual;
    larger gives less activation and a larger residual.  ``sink`` (m): a free root (the first
    joint) is lowered that far while solving, so that contacts at zero distance are active
    rows; ``data`` is left as it was, velocities and activations included.
    """
    return _solve(model, data, None, weight, sink)


def inverse_dynamics_activations(model: mujoco.MjModel, data: mujoco.MjData, qacc: np.ndarray,
                                 weight: float = 1.0, sink: float = CONTACT_SINK) -> StaticSolution:
    """The activations that give ``data``'s pose and velocities the acceleration ``qacc`` (``(nv,)``;
    the module docstring's second equation); :func:`static_activations` is the case of zero velocities
    and ``qacc``.  ``weight`` and ``sink`` as there; ``data`` is left as it was."""
    qacc = np.asarray(qacc, dtype=np.float64)
    if qacc.shape != (model.nv,) or not np.all(np.isfinite(qacc)):
        raise ValueError(f"qacc must be {model.nv} finite numbers (one per degree of freedom), got shape "
                         f"{qacc.shape}")
    return _solve(model, data, qacc, weight, sink)


def _solve(model: mujoco.MjModel, data: mujoco.MjData, qacc: np.ndarray | None, weight: float,
           sink: float) -> StaticSolution:
    if weight < 0 or not np.isfinite(weight):
        raise ValueError(f"weight must be a non-negative number, got {weight!r}")
    saved = {k: getattr(data, k).copy() for k in ("qpos", "qvel", "act")}
    try:
        if model.njnt and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
            data.qpos[model.jnt_qposadr[0] + 2] -= sink
        if qacc is None:  # at rest
            data.qvel[:] = 0.0
        data.act[:] = 0.0
        mujoco.mj_forward(model, data)
        nu, nv, nefc = model.nu, model.nv, int(data.nefc)
        has_act = model.actuator_actnum[:nu] > 0
        adr = model.actuator_actadr[:nu]
        mujoco.mj_fwdActuation(model, data)
        f0 = data.actuator_force.copy()
        data.act[adr[has_act]] = 1.0
        mujoco.mj_fwdActuation(model, data)
        gain = np.where(has_act, data.actuator_force - f0, 0.0)
        data.act[:] = 0.0
        moment = _dense(data.actuator_moment, data.moment_rownnz, data.moment_rowadr,
                             data.moment_colind, nu, nv)
        if mujoco.mj_isSparse(model):
            jac = _dense(data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind, nefc, nv)
        else:
            jac = np.asarray(data.efc_J[:nefc * nv]).reshape(nefc, nv).copy()
        bilateral = np.asarray(data.efc_type[:nefc]) == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        target = data.qfrc_bias - data.qfrc_passive - moment.T @ f0
        if qacc is not None:
            inertial = np.zeros(nv)
            mujoco.mj_mulM(model, data, inertial, qacc)
            target = target + inertial
        a_cols = moment.T * gain[None, :]
        A = np.hstack([a_cols, jac.T])
        reg = np.hstack([weight * np.eye(nu), np.zeros((nu, nefc))])
        lo = np.concatenate([np.zeros(nu), np.where(bilateral, -np.inf, 0.0)])
        # (an actuator without an activation state is pinned at 0: lsq_linear needs lo < hi)
        hi = np.concatenate([np.where(has_act, 1.0, 1e-12), np.full(nefc, np.inf)])
        from scipy.optimize import lsq_linear

        sol = lsq_linear(np.vstack([A, reg]), np.concatenate([target, np.zeros(nu)]), bounds=(lo, hi),
                         method="bvls")
        act = np.where(has_act, np.clip(sol.x[:nu], 0.0, 1.0), 0.0)
        return StaticSolution(activation=act, residual=A @ sol.x - target)
    finally:
        for k, v in saved.items():
            getattr(data, k)[:] = v
        mujoco.mj_forward(model, data)


def set_activations(model: mujoco.MjModel, data: mujoco.MjData, activation: np.ndarray) -> None:
    """Write per-actuator ``activation`` into ``data.act`` (actuators with an activation state)."""
    has_act = model.actuator_actnum[:model.nu] > 0
    data.act[model.actuator_actadr[:model.nu][has_act]] = np.asarray(activation)[has_act]
