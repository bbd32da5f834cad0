"""A TorchRL env of ``num_worlds`` bodies stepped at once by MuJoCo Warp, with the composer backend's keys.

:class:`WarpEnv` is built around one *template*: the task's composer env (:class:`~sms.envs.torchrl.EnvFactory`,
the same recipe the composer backend uses), compiled and reset once.  From it come

* the model put on the warp device (after the task's ``after_compile`` changes, e.g. walk's joint ranges);
* every spec: the template's ``ComposerEnv`` specs, expanded to ``batch_size=[num_worlds]``, so observation,
  state, reward-term, reward-input, info and action keys, shapes and dtypes are the composer backend's;
* the senses (:mod:`sms.envs.warp.senses`: the walker's index arrays) and the task's measurements
  (:mod:`sms.envs.warp.tasks`); the reward terms, failure and success are the task's
  :class:`~sms.envs.rewards.RewardKernel` on the batch, with the stage's weights and constraints;
* each world's initial state: a reset of world ``i`` runs the composer task's own ``initialize_episode``
  (reference phase, target, scene layout, crank phase) on the template with world ``i``'s random stream
  (``numpy.random.RandomState(seed + i)``: world ``i`` starts its episodes as a composer env seeded
  ``seed + i`` does) and copies the resulting MuJoCo state into world ``i``.  Resets run on the host, one
  world at a time; steps are batched.

A step: the excitations (``(num_worlds, n_units)``; NaN and -inf become 0, +inf 1, then clipped to [0, 1] as
:meth:`~sms.envs.tasks.base.SMSTask.before_step` does) are the controls of every substep
(:meth:`~sms.envs.warp.physics.WarpPhysics.step`).  A world with a non-finite excitation, a non-finite state
or an overflowing contact/constraint capacity has that step's fault (``("info", "fault")``, the composer
codes): reward, terms, inputs and success 0, observations sanitised, truncated; the other worlds go on.
A failure (the kernel's ``failed``) terminates; the time limit (composer's test on the accumulated
``float64`` physics time) truncates.  The eyes render with MuJoCo Warp's ray tracer (:mod:`sms.envs.warp.vision`).
Not available yet: a reference policy and snapshots (``get_state``).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from sms import compat
from sms.envs.tasks.base import FAULTS
from sms.envs.torchrl import EnvFactory
from sms.envs.warp.physics import STATE_FIELDS, WarpPhysics, require_warp, state_of
from sms.envs.warp.senses import SensePipeline, SenseReader
from sms.envs.warp.tasks import BATCHED_TASKS

_FAULT_CODE = {reason: 1 + i for i, reason in enumerate(FAULTS)}


class WarpEnv(EnvBase):
    """``num_worlds`` worlds of one task and stage on MuJoCo Warp (see the module docstring).

    ``factory``: the composer recipe of the task (its ``seed`` is the env's; world ``i`` draws from
    ``seed + i``); ``device``: where the physics and every tensor live (``cpu`` or ``cuda[:N]``);
    ``nconmax``, ``njmax``, ``capture``: :class:`~sms.envs.warp.physics.WarpPhysics`'s.

    ``reset_bank``: 0 resets each world on the host, one at a time (the composer task's ``initialize_episode``
    with that world's random stream, copied into its warp world: ~3 ms and several host-to-device copies a
    world); ``N > 0`` samples ``N`` starts once, the same way (start ``k`` from the stream ``seed + k``: world
    ``k``'s first episode of the host path), keeps them on the device, and at a reset copies into every reset
    world a start drawn uniformly from them, in one batched operation per field without reading anything back
    (:attr:`start_index`: which start each world drew).  The episodes' starts are then those ``N``.
    """

    batch_locked = True

    def __init__(self, factory: EnvFactory, num_worlds: int, device: str | torch.device = "cpu",
                 nconmax: int | None = None, njmax: int | None = None, capture: bool = True,
                 deterministic: bool = False, reset_bank: int = 0):
        if int(num_worlds) < 1:
            raise ValueError(f"env.num_worlds must be at least 1, got {num_worlds}")
        if int(reset_bank) < 0:
            raise ValueError(f"env.reset_bank must be 0 (host resets) or more, got {reset_bank}")
        require_warp()
        if factory.task not in BATCHED_TASKS:
            raise ValueError(f"task {factory.task!r} is not available on env.backend=warp yet; valid choices: "
                             f"{', '.join(BATCHED_TASKS.names())}")
        n = int(num_worlds)
        super().__init__(device=device, batch_size=torch.Size([n]))
        self.num_worlds = n
        self.task_name = factory.task
        self._seed = int(factory.seed)
        self._template = factory()  # a ComposerEnv: specs, resets, constants
        self._cenv = self._template.composer_env
        self._cenv.reset()
        task, cphysics = self._template.task, self._template.physics
        self._task = task
        self.physics = WarpPhysics(cphysics.model.ptr, n, self.device, mjdata=cphysics.data.ptr,
                                   nconmax=nconmax, njmax=njmax, capture=capture, deterministic=deterministic)
        self.substeps = int(task.physics_steps_per_control_step)
        self._time_limit = compat.time_limit(self._cenv)
        self._excitation_key = self._template._excitation_key
        self.n_units = self._template.n_units
        self._batched = BATCHED_TASKS.get(factory.task)(task, cphysics, n, self.device)
        self._kernel = task.kernel
        self._constraints = dict(task.constraints)
        self._weights = dict(task.reward_weights)
        self._terms = list(task.reward_terms)
        self._inputs = dict(self._kernel.inputs())
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(self._seed)
        self._streams = [np.random.RandomState(self._seed + i) for i in range(n)]
        self._make_specs()
        self._build_observers(cphysics)
        self._steps = torch.zeros(n, dtype=torch.int64, device=self.device)
        # each world's postural tone (the task's ``postural_tone`` switch), added to the policy's excitation
        self._tone = torch.zeros(n, self.n_units, dtype=torch.float64, device=self.device)
        # each world's muscle lengths at its episode's start (length_pd with pd_center 1: the targets' centre)
        self._pd_rest = torch.zeros(n, self.n_units, dtype=torch.float64, device=self.device)
        self._time = self._batched.clock  # (the one float64 clock of every world: the task's measures read it)
        self._last: TensorDictBase | None = None
        self._fault_tally = torch.zeros(len(FAULTS), dtype=torch.int64, device=self.device)
        self._bank = self._sample_bank(int(reset_bank)) if int(reset_bank) else None
        #: the reset bank's start each world drew at its last reset (-1: none; reset_bank=0: always -1)
        self.start_index = torch.full((n,), -1, dtype=torch.int64, device=self.device)

    # ------------------------------------------------------------------ specs
    @property
    def task(self):
        """The template composer task (its constants and stage parameters; not any world's state)."""
        return self._task

    def _make_specs(self) -> None:
        t = self._template
        n = self.num_worlds
        self.observation_spec = t.observation_spec.expand(n).clone().to(self.device)
        self.full_action_spec = t.full_action_spec.expand(n).clone().to(self.device)
        self.full_reward_spec = t.full_reward_spec.expand(n).clone().to(self.device)
        self.full_done_spec = t.full_done_spec.expand(n).clone().to(self.device)
        self._tracking = ("info", "tracking_error") in self.observation_spec.keys(include_nested=True)

    def _build_observers(self, cphysics) -> None:
        """The reader of every observation of the template, keyed by its composer name."""
        from sms.envs.warp.vision import BatchedEyes, EyeReader

        walker = self._task.walker
        senses = walker.observables.senses
        readers, self._obs_keys = {}, []
        walker_obs = [(name, key, shape, name.split("/")[-1]) for name, key, _, shape in self._template._obs_map
                      if name.startswith(f"{walker.mjcf_model.model}/") and name.split("/")[-1] in senses]
        cameras = {sense: senses[sense] for _, _, _, sense in walker_obs if sense.startswith("vision_")}
        self.eyes = BatchedEyes(self.physics, cphysics, cameras, self.device) if cameras else None
        for name, key, dtype, shape in self._template._obs_map:
            sense = name.split("/")[-1]
            if (name, key, shape, sense) in walker_obs:
                readers[sense] = (EyeReader(sense, self.eyes) if sense in cameras
                                  else SenseReader(sense, senses[sense], cphysics, shape, self.device))
                self._obs_keys.append((name, key, shape, sense))
            else:
                self._obs_keys.append((name, key, shape, None))
        for observable in cameras.values():  # the template's resets need not render: its images are not read
            observable.enabled = False
        self._senses = SensePipeline(readers, walker.factory.senses, self.num_worlds, self.device, self._gen)

    # ------------------------------------------------------------- stepping
    def _view(self, name: str) -> torch.Tensor:
        return self.physics.view(name)

    def _pd_hook(self, excitation: torch.Tensor, ctrl_view: torch.Tensor, task_hook):
        """The ``length_pd`` switch's substep hook (:meth:`SMSTask.before_substep` on every world): the control
        that drives each muscle toward the excitation's target length, from the lengths and velocities before
        the substep, the tone added; then the task's own hook."""
        key = (self._task.constraints["pd_kp"], self._task.constraints["pd_kd"])
        cached = self.__dict__.get("_pd")
        if cached is None or cached[0] != key:
            pd = self._task.muscle_pd(self._template.physics).to(dtype=torch.float64, device=self.device)
            cached = self.__dict__["_pd"] = (key, pd)
        pd = cached[1]
        center = self._pd_rest if self._task.constraints["pd_center"] else None
        target = pd.target_length(excitation, center)
        length, velocity, tone = self._view("actuator_length"), self._view("actuator_velocity"), self._tone

        def before_substep():
            u = pd.control(target, length.to(torch.float64), velocity.to(torch.float64))
            ctrl_view[:] = (u + tone).clamp(0.0, 1.0).to(ctrl_view.dtype)
            if task_hook is not None:
                task_hook()

        return before_substep

    def _observe(self, worlds: torch.Tensor | None) -> dict[tuple[str, str], torch.Tensor]:
        senses = self._senses.observe(self._view, self._steps, worlds)
        task_obs = self._batched.observables(self._view)
        out = {}
        for name, key, shape, sense in self._obs_keys:
            value = senses[sense] if sense is not None else task_obs[name]
            if value.dtype != torch.uint8:
                value = value.to(torch.float32)
            out[key] = value.reshape(self.num_worlds, *shape)
        return out

    def _assemble(self, obs, inputs, terms, reward, success, code, terminated, truncated, tracking):
        n = self.num_worlds
        bad = code != 0
        groups: dict[str, Any] = {}
        for (group, sense), value in obs.items():  # non-finite entries -> 0, as the composer bridge does
            if value.is_floating_point():
                value = torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0)
            groups.setdefault(group, {})[sense] = value
        if self._inputs:
            groups["reward_inputs"] = {k: inputs[k].to(torch.float32).reshape(n, -1) for k in self._inputs}
        if self._terms:
            groups["reward_terms"] = {k: terms[k].to(torch.float32).reshape(n, 1) for k in self._terms}
        groups["terminated"] = terminated.reshape(n, 1)
        groups["truncated"] = truncated.reshape(n, 1)
        groups["done"] = (terminated | truncated).reshape(n, 1)
        if reward is not None:
            groups["reward"] = reward.to(torch.float32).reshape(n, 1)
        info = {"success": success.to(torch.float32).reshape(n, 1), "fault": code.reshape(n, 1)}
        if self._tracking:
            err = tracking if tracking is not None else torch.zeros(n, device=self.device)
            err = torch.where(bad | ~torch.isfinite(err), torch.zeros_like(err), err)
            info["tracking_error"] = err.to(torch.float32).reshape(n, 1)
        groups["info"] = info
        return TensorDict(groups, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.num_worlds
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).to(self.device)
        if mask is None or self._last is None:
            mask = torch.ones(n, dtype=torch.bool, device=self.device)
        self.physics.reset_worlds(mask)
        if self._bank is not None:
            self._reset_from_bank(mask)
        else:
            for i in torch.nonzero(mask).squeeze(-1).tolist():
                self._reset_world(i)
        self.physics.after_reset(mask)
        # the muscle lengths of each reset world's first state: length_pd's rest with pd_center 1
        length = self._view("actuator_length").to(torch.float64)
        self._pd_rest.copy_(torch.where(mask[:, None], length, self._pd_rest))
        if self.eyes is not None:
            self.eyes.invalidate()
        self._steps[mask] = 0
        obs = self._observe(mask)
        zeros = torch.zeros(n, dtype=torch.float64, device=self.device)
        inputs = {k: torch.zeros(n, s, device=self.device) for k, s in self._inputs.items()}
        terms = {k: zeros for k in self._terms}
        code = torch.zeros(n, dtype=torch.int64, device=self.device)
        no = torch.zeros(n, dtype=torch.bool, device=self.device)
        # (the reset's reward inputs are reported as zeros, as composer does; the tracking error is measured)
        tracking = (self._batched.tracking_error(self._view, self._batched.reward_inputs(self._view))
                    if self._tracking else None)
        fresh = self._assemble(obs, inputs, terms, None, zeros, code, no, no, tracking)
        if self._last is not None:  # (every world's merge, even when all reset: no host read of the mask)
            keep = self._last.select(*fresh.keys(include_nested=True, leaves_only=True))
            m = mask.reshape(n, 1)
            fresh = fresh.apply(lambda new, old: torch.where(m.reshape(n, *([1] * (new.dim() - 1))), new, old), keep)
        self._last = fresh
        return fresh.clone()

    def _composer_start(self, stream: np.random.RandomState) -> dict[str, torch.Tensor]:
        """The composer task's next episode start drawn from ``stream`` (advanced): the integration state of
        :data:`STATE_FIELDS` (shaped as one world of each view, in its dtype), ``time`` and the postural
        ``tone``; the task's own episode state is left in the template task (:meth:`BatchedTask.capture`)."""
        rs = self._cenv.random_state
        rs.set_state(stream.get_state())
        self._cenv.reset()
        stream.set_state(rs.get_state())
        tone = self._task.tone
        start = {"tone": torch.zeros(self.n_units, dtype=torch.float64, device=self.device) if tone is None
                 else torch.as_tensor(tone, dtype=torch.float64, device=self.device)}
        state = state_of(self._template.physics.data.ptr)
        for field in STATE_FIELDS:
            if field not in state or state[field].size == 0:
                continue
            view = self._view(field)
            start[field] = torch.as_tensor(state[field].reshape(view.shape[1:]), dtype=view.dtype, device=self.device)
        start["time"] = torch.as_tensor(state["time"], dtype=torch.float64, device=self.device)
        start["data_time"] = start["time"]  # (the warp data's own clock, set to the same time)
        return start

    def _targets(self) -> dict[str, torch.Tensor]:
        """Where each part of a start goes: ``(num_worlds, ...)`` tensors (views of the warp data, the tone, the
        clock)."""
        out = {field: self._view(field) for field in STATE_FIELDS if self._view(field).shape[-1:] != (0,)}
        return {**out, "tone": self._tone, "time": self._time, "data_time": self._view("time")}

    def _reset_world(self, i: int) -> None:
        """World ``i``'s next episode: the composer task's reset with world ``i``'s random stream, copied over."""
        start = self._composer_start(self._streams[i])
        targets = self._targets()
        for key, value in start.items():
            targets[key][i] = value
        self._batched.capture(i, self._task, self._template.physics)

    def _sample_bank(self, size: int) -> dict[str, torch.Tensor]:
        """``size`` starts (see the class docstring), stacked: each part of :meth:`_composer_start` and each
        attribute of the task's :attr:`~sms.envs.warp.tasks.BatchedTask.EPISODE_STATE`, ``(size, ...)``."""
        cphysics = self._template.physics
        episode = BATCHED_TASKS.get(self.task_name)(self._task, cphysics, size, self.device)
        starts = []
        for k in range(size):
            starts.append(self._composer_start(np.random.RandomState(self._seed + k)))
            episode.capture(k, self._task, cphysics)
        bank = {key: torch.stack([s[key] for s in starts]) for key in starts[0]}
        bank.update({f"episode.{a}": getattr(episode, a) for a in type(episode).EPISODE_STATE})
        self._bank_gen = torch.Generator(device=self.device)
        self._bank_gen.manual_seed(self._seed)
        return bank

    def _reset_from_bank(self, mask: torch.Tensor) -> None:
        """Every world of ``mask`` from a start drawn uniformly from the bank: one gather and one masked copy
        per field, nothing read back to the host."""
        n = self.num_worlds
        size = next(iter(self._bank.values())).shape[0]
        index = torch.randint(size, (n,), generator=self._bank_gen, device=self.device)
        self.start_index = torch.where(mask, index, self.start_index)
        targets = self._targets()
        targets.update({f"episode.{a}": getattr(self._batched, a) for a in type(self._batched).EPISODE_STATE})
        for key, values in self._bank.items():
            dst = targets[key]
            new = values.index_select(0, index).to(dst.dtype)
            dst.copy_(torch.where(mask.reshape(n, *([1] * (dst.dim() - 1))), new, dst))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = self.num_worlds
        action = tensordict.get(self._excitation_key).to(self.device, torch.float64).reshape(n, self.n_units)
        bad_action = ~torch.isfinite(action).all(-1)
        action = torch.nan_to_num(action, nan=0.0, posinf=1.0, neginf=0.0)
        ctrl_view = self._view("ctrl")
        hook = self._batched.substep_hook(self.physics)
        if self._task.switches.get("length_pd"):  # the excitation is a target length: the PD law before each substep
            hook = self._pd_hook(action.clamp(0.0, 1.0), ctrl_view, hook)
        else:
            ctrl_view[:] = (action + self._tone).clamp(0.0, 1.0).to(ctrl_view.dtype)
        self.physics.clear_overflow()
        self.physics.step(self.substeps, hook)
        if self.eyes is not None:
            self.eyes.invalidate()
        for _ in range(self.substeps):  # composer's clock: float64, one timestep per substep
            self._time += self.physics.timestep
        self._steps += 1
        self._batched.after_step()
        code = self._faults(bad_action)
        ok = code == 0
        inputs = self._batched.reward_inputs(self._view)
        inputs = {k: torch.where(ok[:, None], v.reshape(n, -1), torch.zeros_like(v.reshape(n, -1)))
                  for k, v in inputs.items()}
        p = self._constraints
        raw_terms = self._kernel.reward_terms(inputs, p)
        terms = {k: torch.where(ok, raw_terms[k].reshape(n), torch.zeros(n, dtype=raw_terms[k].dtype,
                                                                          device=self.device))
                 for k in self._terms}
        reward = sum(float(self._weights[k]) * terms[k] for k in self._terms)
        failed = self._kernel.failed(inputs, p).reshape(n) & ok
        success = torch.where(ok, self._kernel.success(inputs, p).reshape(n).to(torch.float64),
                              torch.zeros(n, dtype=torch.float64, device=self.device))
        timeout = self._time >= self._time_limit
        terminated = failed
        truncated = (~ok | timeout) & ~terminated
        obs = self._observe(None)
        tracking = self._batched.tracking_error(self._view, inputs) if self._tracking else None
        out = self._assemble(obs, inputs, terms, reward, success, code, terminated, truncated, tracking)
        self._last = out.exclude("reward")
        return out

    def _faults(self, bad_action: torch.Tensor) -> torch.Tensor:
        """The fault code of every world after a step (0: none), the first reason in composer's order."""
        n = self.num_worlds
        code = torch.zeros(n, dtype=torch.int64, device=self.device)
        reasons = [(bad_action, "non_finite_action")]
        for mask, reason in self.physics.overflow_faults():
            reasons.append((mask, reason))
        finite = torch.ones(n, dtype=torch.bool, device=self.device)
        for field in ("qpos", "qvel", "act"):
            v = self._view(field)
            if v.shape[-1]:
                finite &= torch.isfinite(v).all(-1)
        reasons.append((~finite, "non_finite_state"))
        for mask, reason in sorted(reasons, key=lambda r: 0 if r[1] == "non_finite_action" else _FAULT_CODE[r[1]]):
            new = mask & (code == 0)
            code[new] = _FAULT_CODE[reason]
        # counted on the device (no host round trip in a step): codes 1..len(FAULTS)
        # (scatter_add_, not bincount: on a GPU bincount reads the largest value back to size its output)
        self._fault_tally.scatter_add_(0, (code - 1).clamp(min=0), (code > 0).to(torch.int64))
        return code

    @property
    def fault_counts(self) -> dict[str, int]:
        """Faults of all worlds so far, per reason (as ``ComposerEnv.fault_counts``; read from the device)."""
        return dict(zip(FAULTS, self._fault_tally.tolist()))

    def _set_seed(self, seed: int | None) -> None:
        seed = 0 if seed is None else int(seed)
        self._seed = seed
        self._streams = [np.random.RandomState(seed + i) for i in range(self.num_worlds)]
        self._gen.manual_seed(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self._template.close()
        except Exception:  # noqa: BLE001 - closing twice is harmless
            pass
        super().close(raise_if_closed=raise_if_closed)


def make_warp_env(task: str, stage: int | Mapping[str, Any] = 1, body: str | None = None, num_worlds: int = 1,
                  seed: int = 0, device: str = "cpu", flat_action: bool = False, nconmax: int | None = None,
                  njmax: int | None = None, capture: bool = True, deterministic: bool = False,
                  reset_bank: int = 0, **overrides) -> WarpEnv:
    """A :class:`WarpEnv` of ``task`` at ``stage`` on ``body`` with ``num_worlds`` worlds on ``device``
    (``overrides``: task options, as for :func:`sms.envs.torchrl.make_env`)."""
    factory = EnvFactory(task=task, stage=stage, body=body, seed=seed, overrides=dict(overrides),
                         flat_action=flat_action)
    return WarpEnv(factory, num_worlds, device=device, nconmax=nconmax, njmax=njmax, capture=capture,
                   deterministic=deterministic, reset_bank=reset_bank)
