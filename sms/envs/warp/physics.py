"""Batched MuJoCo Warp physics: one compiled model, ``num_worlds`` worlds, torch views of the arrays.

The only module of sms that calls ``warp`` and ``mujoco_warp`` (the adapter to their API):

* :func:`require_warp` imports them, or raises :class:`WarpUnavailable` with the one line that says how
  to install them;
* :class:`WarpPhysics` puts a compiled ``MjModel`` on a warp device (``put_model``), makes the batched
  data (``make_data``, with fixed contact and constraint capacities) and steps it the way dm_control's
  ``Physics.step`` does (``legacy_step``: ``mj_step2`` then ``mj_step1`` per substep, so positions,
  velocities and everything derived from them are those of the new state when the senses read them,
  while accelerations, forces and touch are those of the step's own forward pass);
* :meth:`WarpPhysics.view` gives zero-copy torch views of the data's arrays (``wp.to_torch``):
  ``(num_worlds, ...)`` tensors on the same device, written in place to set states.

Kernels are compiled on first use and kept in warp's kernel cache (``WARP_CACHE_PATH``, default
``~/.cache/warp``): the first step of a new scene compiles for ~20-60 s on a CPU, later processes reuse them.
"""
from __future__ import annotations

import functools
import importlib.util
from typing import Any

import numpy as np
import torch

#: the overflow bits of mujoco_warp's per-world ``Data.overflow`` that are faults, and their fault reasons
#: (:data:`sms.envs.tasks.base.FAULTS`); the solver's iteration limits are not faults (C MuJoCo does not warn)
_OVERFLOW_FAULTS = (("NEFC", "constraint_full"), ("NJMAX_NNZ", "constraint_full"),
                    ("BROADPHASE", "contact_full"), ("NARROWPHASE", "contact_full"), ("CCD", "contact_full"))

INSTALL_HINT = ".venv/bin/pip install '.[warp]' (mujoco-warp and warp-lang)"


class WarpUnavailable(RuntimeError):
    """``env.backend=warp`` without the ``mujoco_warp`` / ``warp`` packages."""


def warp_installed() -> bool:
    return importlib.util.find_spec("warp") is not None and importlib.util.find_spec("mujoco_warp") is not None


@functools.lru_cache(maxsize=1)
def require_warp():
    """``(warp, mujoco_warp)``, imported and initialised once, warp logging warnings only."""
    if not warp_installed():
        raise WarpUnavailable(f"env.backend=warp needs MuJoCo Warp, which is not installed: {INSTALL_HINT}")
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # (no start-up banner, no line per compiled module)
    import mujoco_warp as mjw

    wp.init()
    return wp, mjw


def warp_device(device: str | torch.device) -> str:
    """The warp device of a torch device name (``cpu``, ``cuda``, ``cuda:N``)."""
    d = torch.device(device)
    if d.type == "cpu":
        return "cpu"
    if d.type == "cuda":
        return f"cuda:{d.index or 0}"
    raise ValueError(f"device must be cpu, cuda or cuda:N for env.backend=warp, got {device!r}")


def unsupported_features(mjmodel) -> list[str]:
    """What of ``mjmodel`` MuJoCo Warp refuses, as short phrases (empty: ``put_model`` accepts it).

    The checks name the refusals the backend has met on sms's scenes and myo-sim's bodies (the PGS solver,
    plugins, distance equalities); :func:`check_model` runs ``put_model`` itself for the rest.
    """
    import mujoco

    out = []
    if mjmodel.opt.solver == mujoco.mjtSolver.mjSOL_PGS:
        out.append("the PGS solver (option solver='PGS'; use Newton or CG)")
    if mjmodel.nplugin:
        out.append(f"{mjmodel.nplugin} plugin(s)")
    if mjmodel.neq and (np.asarray(mjmodel.eq_type) == mujoco.mjtEq.mjEQ_DISTANCE).any():
        out.append("DISTANCE equality constraints")
    return out


def check_model(mjmodel, device: str = "cpu") -> None:
    """Raise ``ValueError`` with one line naming the feature when MuJoCo Warp cannot take ``mjmodel``."""
    bad = unsupported_features(mjmodel)
    if bad:
        raise ValueError(f"MuJoCo Warp does not support {', '.join(bad)} in this scene")
    wp, mjw = require_warp()
    try:
        with wp.ScopedDevice(warp_device(device)):
            mjw.put_model(mjmodel)
    except NotImplementedError as exc:
        raise ValueError(f"MuJoCo Warp does not support this scene: {str(exc).splitlines()[0]}") from None


class WarpPhysics:
    """``num_worlds`` copies of one compiled model on a warp device (see the module docstring).

    ``nconmax`` / ``njmax``: contacts and constraint rows allocated per world (None: four times the given
    ``mjdata``'s count, at least 64 contacts and 256 rows); a world that needs more reports the fault
    ``contact_full`` / ``constraint_full``.
    """

    def __init__(self, mjmodel, num_worlds: int, device: str | torch.device = "cpu", mjdata=None,
                 nconmax: int | None = None, njmax: int | None = None):
        wp, mjw = require_warp()
        self._wp, self._mjw = wp, mjw
        self.num_worlds = int(num_worlds)
        self.device = torch.device(device)
        self.wp_device = warp_device(device)
        self.mjmodel = mjmodel
        bad = unsupported_features(mjmodel)
        if bad:
            raise ValueError(f"MuJoCo Warp does not support {', '.join(bad)} in this scene")
        ncon = int(mjdata.ncon) if mjdata is not None else 0
        nefc = int(mjdata.nefc) if mjdata is not None else 0
        self.nconmax = int(nconmax) if nconmax else max(4 * ncon, 64)
        self.njmax = int(njmax) if njmax else max(4 * nefc, 256)
        with wp.ScopedDevice(self.wp_device):
            self.model = mjw.put_model(mjmodel)
            self.data = mjw.make_data(mjmodel, nworld=self.num_worlds, nconmax=self.nconmax, njmax=self.njmax)
        self._views: dict[str, torch.Tensor] = {}
        self.timestep = float(mjmodel.opt.timestep)
        import mujoco

        acc = np.nonzero(np.asarray(mjmodel.sensor_needstage) == int(mujoco.mjtStage.mjSTAGE_ACC))[0]
        adr, dim = np.asarray(mjmodel.sensor_adr), np.asarray(mjmodel.sensor_dim)
        self._acc_sensors = (torch.as_tensor(np.concatenate([np.arange(adr[i], adr[i] + dim[i]) for i in acc]),
                                             dtype=torch.int64, device=self.device) if acc.size else None)
        flags = mjw.OverflowType
        self._fault_bits = [(int(getattr(flags, bit)), reason) for bit, reason in _OVERFLOW_FAULTS
                            if hasattr(flags, bit)]

    def view(self, name: str) -> torch.Tensor:
        """The data array ``name`` as a ``(num_worlds, ...)`` torch tensor sharing its memory (vec3: ``(..., 3)``)."""
        v = self._views.get(name)
        if v is None:
            v = self._views[name] = self._wp.to_torch(getattr(self.data, name))
        return v

    def reset_worlds(self, mask: torch.Tensor) -> None:
        """``mj_resetData`` of the worlds where ``mask`` (``(num_worlds,)`` bool) holds; the others are untouched."""
        wp = self._wp
        with wp.ScopedDevice(self.wp_device):
            flags = wp.from_torch(mask.to(device=self.device, dtype=torch.bool).contiguous(), dtype=wp.bool)
            self._mjw.reset_data(self.model, self.data, reset=flags)

    def after_reset(self) -> None:
        """``mj_forward`` of every world with actuation disabled, as dm_control's ``Physics.after_reset``: the
        derived quantities of the current states (the states themselves are unchanged)."""
        opt = self.model.opt
        flags = opt.disableflags
        opt.disableflags = flags | int(self._mjw.DisableBit.ACTUATION)
        try:
            with self._wp.ScopedDevice(self.wp_device):
                self._mjw.forward(self.model, self.data)
        finally:
            opt.disableflags = flags

    def step(self, substeps: int, before_substep=None) -> None:
        """``substeps`` physics steps of every world, each ``mj_step2`` then ``mj_step1`` (dm_control's
        legacy step); ``before_substep()`` runs before each (e.g. to move mocap bodies).

        mujoco_warp's ``step1`` zeroes all of ``sensordata`` before the position stage, where C MuJoCo's
        keeps the acceleration-stage sensors (touch) of the step's ``mj_step2``: those are kept here too.
        """
        mjw = self._mjw
        acc = self._acc_sensors
        with self._wp.ScopedDevice(self.wp_device):
            last = int(substeps) - 1
            for k in range(int(substeps)):
                if before_substep is not None:
                    before_substep()
                mjw.step2(self.model, self.data)  # (sensor_acc adds touch onto step1's zeroed sensordata)
                kept = self.view("sensordata")[:, acc].clone() if acc is not None and k == last else None
                mjw.step1(self.model, self.data)
                if kept is not None:
                    self.view("sensordata")[:, acc] = kept

    def overflow_faults(self) -> list[tuple[torch.Tensor, str]]:
        """``[(mask (num_worlds,), reason)]``: the worlds whose contact or constraint capacity overflowed."""
        overflow = self.view("overflow").to(torch.int64)
        return [((overflow & bit) != 0, reason) for bit, reason in self._fault_bits]

    def clear_overflow(self) -> None:
        self.view("overflow").zero_()


#: the integration state copied from a C MuJoCo world into a warp world at reset (MjData fields)
STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "mocap_pos", "mocap_quat", "qfrc_applied",
                "xfrc_applied", "eq_active")


def state_of(mjdata) -> dict[str, Any]:
    """The fields of :data:`STATE_FIELDS` and the time of one C MuJoCo ``MjData``, as float64/bool arrays."""
    out = {f: np.array(getattr(mjdata, f)) for f in STATE_FIELDS if hasattr(mjdata, f)}
    out["time"] = float(mjdata.time)
    return out
