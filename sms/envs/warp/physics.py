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
import logging
from typing import Any

import numpy as np
import torch

#: the overflow bits of mujoco_warp's per-world ``Data.overflow`` that are faults, and their fault reasons
#: (:data:`sms.envs.tasks.base.FAULTS`); the solver's iteration limits are not faults (C MuJoCo does not warn)
_OVERFLOW_FAULTS = (("NEFC", "constraint_full"), ("NJMAX_NNZ", "constraint_full"),
                    ("BROADPHASE", "contact_full"), ("NARROWPHASE", "contact_full"), ("CCD", "contact_full"))

log = logging.getLogger(__name__)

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
    ``contact_full`` / ``constraint_full``.  ``capture``: replay the step as recorded warp graphs
    (:meth:`step`).  ``deterministic``: MuJoCo Warp's deterministic execution (``opt.deterministic``, every
    ``DeterminismType``: on a GPU its atomics otherwise reduce in a varying order, so two runs differ in the
    last bits).
    """

    def __init__(self, mjmodel, num_worlds: int, device: str | torch.device = "cpu", mjdata=None,
                 nconmax: int | None = None, njmax: int | None = None, capture: bool = True,
                 deterministic: bool = False):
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
        # on a GPU, warp launches on a stream of its own, created by torch: CUDA cannot record a graph on the
        # legacy default stream (torch's current stream unless a program sets another; warp issue #1266).  Every
        # torch operation inside this object's scope (:meth:`_scope`) runs on that stream too, and the scope orders
        # it after torch's current stream on entry and before it on exit (device-side waits, no host sync)
        if self.device.type == "cuda":
            self._torch_stream = torch.cuda.Stream(device=self.device)
            self._stream = wp.stream_from_torch(self._torch_stream)
        else:
            self._torch_stream = self._stream = None
        with self._scope():
            self.model = mjw.put_model(mjmodel)
            if deterministic:
                self.model.opt.deterministic = int(mjw.DeterminismType.ALL)
            self.data = mjw.make_data(mjmodel, nworld=self.num_worlds, nconmax=self.nconmax, njmax=self.njmax)
        self._views: dict[str, torch.Tensor] = {}
        self.capture = bool(capture)
        self.capture_error: str | None = None  # why capture was given up (see :meth:`step`)
        self._graphs: dict[tuple[int, bool], tuple] = {}
        # the reset and the forward after it, recorded once too (:meth:`reset_worlds`, :meth:`after_reset`): the
        # reset reads a mask that persists, written before each replay; None: not recorded yet, False: given up
        self._reset_graph = self._forward_graph = None
        self.reset_capture_error: str | None = None
        with self._scope():
            self._reset_mask = wp.zeros(self.num_worlds, dtype=wp.bool)
        self._reset_mask_view = wp.to_torch(self._reset_mask)
        self.timestep = float(mjmodel.opt.timestep)
        import mujoco

        acc = np.nonzero(np.asarray(mjmodel.sensor_needstage) == int(mujoco.mjtStage.mjSTAGE_ACC))[0]
        adr, dim = np.asarray(mjmodel.sensor_adr), np.asarray(mjmodel.sensor_dim)
        self._acc_sensors = (torch.as_tensor(np.concatenate([np.arange(adr[i], adr[i] + dim[i]) for i in acc]),
                                             dtype=torch.int64, device=self.device) if acc.size else None)
        flags = mjw.OverflowType
        self._fault_bits = [(int(getattr(flags, bit)), reason) for bit, reason in _OVERFLOW_FAULTS
                            if hasattr(flags, bit)]

    def _scope(self):
        """Warp's device and, on a GPU, this object's stream, for warp's launches and torch's operations inside;
        on a GPU the stream first waits for torch's current stream, and torch's current stream waits for it at
        the end (the order of a program that uses the views, without a host synchronisation)."""
        import contextlib

        stack = contextlib.ExitStack()
        stack.enter_context(self._wp.ScopedDevice(self.wp_device))
        if self._stream is not None:
            outside = torch.cuda.current_stream(self.device)
            self._torch_stream.wait_stream(outside)
            stack.callback(outside.wait_stream, self._torch_stream)  # (runs last: after the stream scopes close)
            stack.enter_context(torch.cuda.stream(self._torch_stream))
            stack.enter_context(self._wp.ScopedStream(self._stream))
        return stack

    @property
    def capture_state(self) -> dict[str, str]:
        """How each part runs: ``step``, ``reset`` (``reset_data`` and the forward after it): ``replayed`` (recorded
        graphs), ``launched`` (kernel by kernel: ``capture=False``), ``not recorded yet``, or ``launched (<why capture
        was given up>)`` (what a benchmark prints, so that a fallback is seen)."""
        def state(graphs_ready: bool, error: str | None) -> str:
            if error:
                return f"launched ({error})"
            if not self.capture:
                return "launched"
            return "replayed" if graphs_ready else "not recorded yet"

        return {"step": state(bool(self._graphs), self.capture_error),
                "reset": state(bool(self._reset_graph), self.reset_capture_error)}

    def _record(self, fn):
        """A warp graph of the launches of ``fn`` (recorded, not run), on this object's device and stream."""
        with self._wp.ScopedCapture(device=self.wp_device, stream=self._stream) as cap:
            fn()
        return cap.graph

    def view(self, name: str) -> torch.Tensor:
        """The data array ``name`` as a ``(num_worlds, ...)`` torch tensor sharing its memory (vec3: ``(..., 3)``);
        a dotted name reads a field of a nested struct (``"contact.geom"``: the contacts of all worlds, ``nacon``
        of them in use)."""
        v = self._views.get(name)
        if v is None:
            obj = self.data
            for part in name.split("."):  # e.g. "contact.geom": (naconmax, 2), all worlds' contacts, not per world
                obj = getattr(obj, part)
            v = self._views[name] = self._wp.to_torch(obj)
        return v

    def reset_worlds(self, mask: torch.Tensor) -> None:
        """``mj_resetData`` of the worlds where ``mask`` (``(num_worlds,)`` bool) holds; the others are untouched.

        The mask is copied into a persistent array that ``reset_data`` reads, so with ``capture`` the call is
        recorded once and replayed (as :meth:`step`; :attr:`capture_state`)."""
        with self._scope():
            self._reset_mask_view.copy_(mask.reshape(self.num_worlds).to(device=self.device, dtype=torch.bool))
            self._replay_or_launch("_reset_graph", self._reset_data)

    def _reset_data(self) -> None:
        self._mjw.reset_data(self.model, self.data, reset=self._reset_mask)

    def _forward_without_actuation(self) -> None:
        opt = self.model.opt
        flags = opt.disableflags
        opt.disableflags = flags | int(self._mjw.DisableBit.ACTUATION)  # (read when the kernels are launched)
        try:
            self._mjw.forward(self.model, self.data)
        finally:
            opt.disableflags = flags

    def _replay_or_launch(self, slot: str, fn) -> None:
        """Inside the scope: replay the graph kept in ``slot`` (recording it after the first plain call), or
        launch ``fn`` kernel by kernel (``capture=False``, or recording was given up: ``reset_capture_error``)."""
        graph = getattr(self, slot)
        if graph:
            self._wp.capture_launch(graph)
            return
        fn()
        if graph is None and self.capture and self.reset_capture_error is None:
            try:
                setattr(self, slot, self._record(fn))
            except (NotImplementedError, RuntimeError) as exc:  # an operation warp cannot record here
                self.reset_capture_error = f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
                self._reset_graph = self._forward_graph = False
                log.warning("warp graph capture of the reset is not available for this scene on %s (%s): "
                            "launching kernel by kernel", self.wp_device, self.reset_capture_error)

    def after_reset(self, mask: torch.Tensor | None = None) -> None:
        """``mj_forward`` of every world with actuation disabled, as dm_control's ``Physics.after_reset``: the
        derived quantities of the current states (the states themselves are unchanged).  In the worlds of
        ``mask`` (just reset) the actuator velocities are 0, as C MuJoCo leaves them after ``mj_resetData``
        when actuation is disabled (mujoco_warp computes them anyway).  Recorded and replayed with ``capture``."""
        with self._scope():
            self._replay_or_launch("_forward_graph", self._forward_without_actuation)
            if mask is not None:  # (masked_fill_, not boolean indexing: that reads the mask's count back)
                velocity = self.view("actuator_velocity")
                velocity.masked_fill_(mask.to(self.device).reshape(self.num_worlds, 1), 0.0)

    def step(self, substeps: int, before_substep=None) -> None:
        """``substeps`` physics steps of every world, each ``mj_step2`` then ``mj_step1`` (dm_control's
        legacy step); ``before_substep()`` runs before each (e.g. to move mocap bodies).

        mujoco_warp's ``step1`` zeroes all of ``sensordata`` before the position stage, where C MuJoCo's
        keeps the acceleration-stage sensors (touch) of the step's ``mj_step2``: those are kept here too.

        With ``capture`` (the default) the kernel launches are recorded once as warp graphs (CUDA graphs
        on a GPU, warp's CPU graphs on a CPU) and replayed: the first step of a kind runs launch by launch
        (and loads the kernels), the next ones replay the graphs (measured on this CPU: 12.5 against
        1.8 ms a substep for 4 myolegs worlds; the same numbers, bit for bit).  The hook, a torch
        operation, runs between graphs: with one, each substep is its own graph.  Where warp cannot record
        an operation of the step (on a CPU: a copy between strided arrays, in the bike and manip scenes),
        capture is given up with a warning (:attr:`capture_error` says why) and kernels are launched.
        """
        n = int(substeps)
        if not self.capture:
            self._launch_plain(n, before_substep)
            return
        key = (n, before_substep is not None)
        graphs = self._graphs.get(key)
        if graphs is None:
            self._launch_plain(n, before_substep)
            try:
                self._graphs[key] = self._capture(n, before_substep is not None)
            except (NotImplementedError, RuntimeError) as exc:  # an operation warp cannot record on this device
                self.capture, self.capture_error = False, f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
                log.warning("warp graph capture is not available for this scene on %s (%s): launching kernel "
                            "by kernel", self.wp_device, self.capture_error)
            return
        wp = self._wp
        with self._scope():
            if before_substep is None:
                bulk, tail = graphs
                wp.capture_launch(bulk)
            else:
                one, last, tail = graphs
                for _ in range(n - 1):
                    before_substep()
                    wp.capture_launch(one)
                before_substep()
                wp.capture_launch(last)
            self._tail(lambda: wp.capture_launch(tail))

    def _steps(self, count: int, last_half: bool) -> None:
        """``count`` times ``step2, step1``, then one more ``step2`` when ``last_half``."""
        mjw, m, d = self._mjw, self.model, self.data
        for _ in range(count):
            mjw.step2(m, d)
            mjw.step1(m, d)
        if last_half:
            mjw.step2(m, d)  # (sensor_acc adds touch onto step1's zeroed sensordata)

    def _tail(self, step1) -> None:
        """The last ``step1`` of a step, keeping the acceleration-stage sensors it zeroes."""
        acc = self._acc_sensors
        kept = self.view("sensordata")[:, acc].clone() if acc is not None else None
        step1()
        if kept is not None:
            self.view("sensordata")[:, acc] = kept

    def _launch_plain(self, n: int, before_substep) -> None:
        mjw = self._mjw
        with self._scope():
            for k in range(n):
                if before_substep is not None:
                    before_substep()
                if k < n - 1:
                    self._steps(1, last_half=False)
                else:
                    self._steps(0, last_half=True)
                    self._tail(lambda: mjw.step1(self.model, self.data))

    def _capture(self, n: int, per_substep: bool):
        """The graphs of one step (see :meth:`step`); capturing records the launches without running them."""
        mjw, record = self._mjw, self._record
        with self._scope():
            tail = record(lambda: mjw.step1(self.model, self.data))
            if not per_substep:
                return record(lambda: self._steps(n - 1, last_half=True)), tail
            return (record(lambda: self._steps(1, last_half=False)),
                    record(lambda: self._steps(0, last_half=True)), tail)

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
