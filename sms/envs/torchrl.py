"""TorchRL environment over a dm_control composer environment.

TorchRL's ``DMControlWrapper`` only accepts ``dm_control.suite`` environments, so
this module writes the :class:`~torchrl.envs.EnvBase` itself:

* specs are derived from the composer observables that the task enabled;
  observations land under ``("observation", <sense>)``, privileged task state
  that only the critic may see under ``("state", <name>)``;
* every named reward term is returned under ``("reward_terms", <name>)`` next to
  the scalar ``reward`` (the stage-weighted sum), and a task with pure reward terms
  (:mod:`sms.envs.rewards`) returns the raw, stage-independent measurements they are
  made of under ``("reward_inputs", <name>)``, so a replay buffer shared by
  curriculum stages can recompute old transitions' rewards and terminations with
  the current stage's kernels, weights and thresholds;
* ``terminated`` is a task failure (discount 0), ``truncated`` a time limit or a
  simulation fault; faults are counted per reason (``env.fault_counts``) and
  reported as ``("info", "fault")`` (0 = none, else ``1 + FAULTS.index(reason)``);
* ``("info", "success")`` at every step, and ``("info", "tracking_error")`` for a task with a
  ``tracking_error(physics)`` method (walk, bike: declared in ``TaskEntry.metrics``; 0 on a fault),
  which :class:`~sms.curricula.EpisodeStats` reads at each episode's end for advancement rules;
* seeding goes through composer's random state; the MJCF is compiled once;
* :meth:`ComposerEnv.get_state` / :meth:`ComposerEnv.set_state` snapshot and restore
  an episode in the middle (physics, task, observation buffers, random state).

:class:`EnvFactory` is a small picklable description of an environment (task,
stage, body, seed, overrides) so that ``ParallelEnv`` workers and multiprocess
collectors can rebuild it.
"""
from __future__ import annotations

import copy
import dataclasses
from typing import Any, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv

from sms import compat
from sms.envs.tasks.base import FAULTS, step_outcome  # FAULTS: the reasons, code = index + 1

ACTION_KEY = ("action", "excitation")
#: the simulation backends of :func:`sms.make_env` and ``env.backend`` (``sms.config.ENV_BACKENDS`` lists the same)
ENV_BACKENDS = ("composer", "warp")
#: the action key of ``make_env(..., flat_action=True)``: TorchRL's default, what its stock modules and losses read
FLAT_ACTION_KEY = "action"


@dataclasses.dataclass
class EnvFactory:
    """Picklable recipe of one environment: call it to get a :class:`ComposerEnv`."""

    task: str
    stage: int | Mapping[str, Any] = 1
    body: str | None = None
    seed: int = 0
    overrides: dict = dataclasses.field(default_factory=dict)
    device: str = "cpu"
    flat_action: bool = False  # the excitation under "action" instead of ("action", "excitation")

    def composer_env(self):
        from sms.envs.tasks import build_composer_env

        return build_composer_env(self.task, stage=self.stage, body=self.body, seed=self.seed, **self.overrides)

    def __call__(self) -> "ComposerEnv":
        import multiprocessing
        import signal

        if multiprocessing.parent_process() is not None:
            # A worker (ParallelEnv, multiprocess collector): Ctrl-C reaches the whole process group, and the
            # main process, not the worker, handles it (finishes the step, checkpoints, then stops the workers).
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            # One torch thread: a worker's tensors are a step's worth, and more threads spin against the
            # learner and each other on a shared machine (bench/threads.py).
            torch.set_num_threads(1)
        return ComposerEnv(self.composer_env(), device=self.device, flat_action=self.flat_action, task_name=self.task)


def _dm_spec_to_torch(spec, device) -> tuple[Any, torch.dtype]:
    shape = tuple(spec.shape) or (1,)
    if spec.dtype == np.uint8:
        return Bounded(low=0, high=255, shape=shape, dtype=torch.uint8, device=device), torch.uint8
    if spec.dtype == np.bool_:
        return Unbounded(shape=shape, dtype=torch.bool, device=device), torch.bool
    return Unbounded(shape=shape, dtype=torch.float32, device=device), torch.float32


class ComposerEnv(EnvBase):
    """A TorchRL env over one ``composer.Environment`` (built by an :class:`EnvFactory`).

    The action is every unit's excitation in [0, 1], under ``("action", "excitation")`` (sms's
    agents write ``("action", "group")`` and ``("action", "unit")`` beside it), or with
    ``flat_action=True`` under TorchRL's default key ``"action"``, the key TorchRL's stock modules
    and losses read (``ValueOperator`` names its output ``state_action_value`` only when the plain
    ``"action"`` is among its inputs, and ``SACLoss``, ``TD3Loss``, ``ClipPPOLoss`` read ``"action"``
    unless told otherwise with ``set_keys``): see the README's "Bring your own TorchRL algorithm".
    """

    batch_locked = True

    def __init__(self, composer_env, device: str | torch.device = "cpu", flat_action: bool = False,
                 task_name: str | None = None):
        super().__init__(device=device, batch_size=torch.Size([]))
        #: the task's registry name (None for an env built around a composer env by hand)
        self.task_name = task_name
        self._excitation_key = FLAT_ACTION_KEY if flat_action else ACTION_KEY
        self._env = composer_env
        self._task = composer_env.task
        self.fault_counts: dict[str, int] = dict.fromkeys(FAULTS, 0)
        self._float_names = None  # (name, key, shape) of the float observations, set on first use
        self._make_specs()

    # ------------------------------------------------------------------ specs
    @property
    def composer_env(self):
        return self._env

    @property
    def task(self):
        return self._task

    @property
    def physics(self):
        return self._env.physics

    def _key_for(self, name: str) -> tuple[str, str]:
        sense = name.split("/")[-1]
        group = "state" if sense in self._task.privileged_observables else "observation"
        return group, sense

    def _make_specs(self) -> None:
        dev = self.device
        obs_specs: dict[tuple[str, str], Any] = {}
        self._obs_map: list[tuple[str, tuple[str, str], torch.dtype, tuple[int, ...]]] = []
        for name, spec in self._env.observation_spec().items():
            key = self._key_for(name)
            if key in obs_specs:
                raise ValueError(f"two observables map to {key}: rename one of them ({name})")
            tspec, dtype = _dm_spec_to_torch(spec, dev)
            obs_specs[key] = tspec
            self._obs_map.append((name, key, dtype, tuple(tspec.shape)))
        spec = Composite(device=dev)
        for key, s in obs_specs.items():
            spec[key] = s
        for term in self._task.reward_terms:
            spec["reward_terms", term] = Unbounded(shape=(1,), dtype=torch.float32, device=dev)
        kernel = self._task.kernel
        self._input_sizes = dict(kernel.inputs()) if kernel is not None else {}
        for name, size in self._input_sizes.items():
            spec["reward_inputs", name] = Unbounded(shape=(size,), dtype=torch.float32, device=dev)
        spec["info", "success"] = Unbounded(shape=(1,), dtype=torch.float32, device=dev)
        spec["info", "fault"] = Unbounded(shape=(1,), dtype=torch.int64, device=dev)
        self.observation_spec = spec

        aspec = self._env.action_spec()
        self.n_units = int(aspec.shape[0])
        action = Composite(device=dev)
        action[self._excitation_key] = Bounded(
            low=torch.as_tensor(np.maximum(aspec.minimum, 0.0), dtype=torch.float32),
            high=torch.as_tensor(np.minimum(aspec.maximum, 1.0), dtype=torch.float32),
            shape=(self.n_units,),
            dtype=torch.float32,
            device=dev,
        )
        self.full_action_spec = action
        self.full_reward_spec = Composite(reward=Unbounded(shape=(1,), dtype=torch.float32, device=dev))
        self.full_done_spec = Composite(
            done=Unbounded(shape=(1,), dtype=torch.bool, device=dev),
            terminated=Unbounded(shape=(1,), dtype=torch.bool, device=dev),
            truncated=Unbounded(shape=(1,), dtype=torch.bool, device=dev),
        )
        # a task's optional tracking measurement (walk, bike: ``task.tracking_error(physics)``, declared by
        # ``TaskEntry.metrics``) under ("info", "tracking_error") at every step, for advancement rules
        self._tracking = callable(getattr(self._task, "tracking_error", None))
        if self._tracking:
            self.observation_spec["info", "tracking_error"] = Unbounded(shape=(1,), dtype=torch.float32, device=dev)

    # ------------------------------------------------------------- stepping
    def _observation_td(self, observation: Mapping[str, np.ndarray], fault: bool, reward: float | None = None,
                        success: float = 0.0, code: int = 0,
                        done: tuple[bool, bool] = (False, False)) -> TensorDict:
        """The tensordict of one reset (``reward=None``) or step: observations, reward terms, reward, done flags, info.

        Every float (the observations, sanitised when non-finite or on a fault, then the reward
        terms, the reward and ``success``) is packed into one float32 array, turned into one
        tensor and split into views; the three done flags are one bool tensor split the same
        way; and the tensordict is assembled without re-validating entries it built itself.
        Key-by-key ``set`` cost ~3x more per step; one tensor per scalar and the validating
        constructor another ~55 us a step on ``walk`` (see ``bench/env_overhead.py``).
        """
        if self._float_names is None:
            self._float_names = [(n, k, shape) for n, k, dt, shape in self._obs_map if dt == torch.float32]
            self._float_sizes = [int(np.prod(shape)) for _, _, shape in self._float_names]
            self._n_float_obs = sum(self._float_sizes)
            self._other_names = [(n, k, shape) for n, k, dt, shape in self._obs_map if dt != torch.float32]
        terms = self._task.last_terms
        inputs = self._input_sizes
        parts = [np.asarray(observation[n], dtype=np.float32).reshape(-1) for n, _, _ in self._float_names]
        if inputs:
            last = self._task.last_inputs or self._task.zero_inputs()
            parts.extend(np.asarray(last[k], dtype=np.float32).reshape(-1) for k in inputs)
        tail = [*terms.values(), 0.0 if reward is None else reward, success]
        parts.append(np.array(tail, dtype=np.float32))
        flat = np.concatenate(parts)
        obs = flat[:self._n_float_obs]
        if fault or not np.isfinite(obs).all():
            np.nan_to_num(obs, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        views = torch.from_numpy(flat).split([*self._float_sizes, *inputs.values(), *([1] * len(tail))])
        groups: dict[str, dict[str, Any]] = {}
        for (_, (group, sense), shape), part in zip(self._float_names, views):
            groups.setdefault(group, {})[sense] = part.view(shape)
        for name, (group, sense), shape in self._other_names:  # images (uint8), flags
            groups.setdefault(group, {})[sense] = torch.as_tensor(np.asarray(observation[name])).reshape(shape)
        n = len(self._float_names)
        if inputs:
            groups["reward_inputs"] = dict(zip(inputs, views[n:n + len(inputs)]))
            n += len(inputs)
        if terms:
            groups["reward_terms"] = dict(zip(terms, views[n:n + len(terms)]))
        terminated, truncated = done
        flags = torch.tensor([terminated, truncated, terminated or truncated]).split(1)
        groups["terminated"], groups["truncated"], groups["done"] = flags
        if reward is not None:
            groups["reward"] = views[-2]
        info = {"success": views[-1], "fault": torch.tensor([code], dtype=torch.int64)}
        if self._tracking:  # 0 on a fault (no measurement; EpisodeStats leaves faulted episodes out)
            error = 0.0 if fault else float(self._task.tracking_error(self._env.physics))
            info["tracking_error"] = torch.tensor([error if np.isfinite(error) else 0.0], dtype=torch.float32)
        groups["info"] = info
        return _tensordict(groups, self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        ts = self._env.reset()
        return self._observation_td(ts.observation, fault=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self._excitation_key).detach().cpu().numpy().astype(np.float64)
        ts = self._env.step(action)
        fault, reward, terminated, truncated, success = step_outcome(self._task, ts, self._env.physics)
        if fault is not None:
            self.fault_counts[fault] += 1
        code = 0 if fault is None else 1 + FAULTS.index(fault)
        return self._observation_td(ts.observation, fault=fault is not None, reward=reward, success=success,
                                    code=code, done=(terminated, truncated))

    def get_state(self) -> dict:
        """A snapshot of the episode in progress; :meth:`set_state` returns to it (see :func:`capture_state`)."""
        return capture_state(self._env)

    def set_state(self, state: Mapping[str, Any]) -> None:
        restore_state(self._env, state)

    def _set_seed(self, seed: int | None) -> None:
        # composer draws every random choice from this RandomState: reseed it in place.
        self._env.random_state.seed(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self._env.close()
        except Exception:  # noqa: BLE001 - closing twice or a freed physics is harmless
            pass
        super().close(raise_if_closed=raise_if_closed)


_PLAIN = (int, float, bool, str, bytes, type(None), np.generic)


def _is_data(value) -> bool:
    """Numbers, strings, arrays and containers of them: episode data, copied by a snapshot."""
    if isinstance(value, (_PLAIN, np.ndarray)):
        return True
    if isinstance(value, (list, tuple, set)):
        return all(map(_is_data, value))
    if isinstance(value, dict):
        return all(_is_data(k) and _is_data(v) for k, v in value.items())
    return False


#: task attributes that are not episode state: the fault counters and the stage's parameters (a snapshot
#: restored into an env of another stage keeps that env's weights and constraints)
_NOT_EPISODE_STATE = frozenset({"fault_counts", "constraints", "switches", "reward_weights", "base_constraints"})


def _is_structure(value) -> bool:
    """The task's build: entities, MJCF elements, its reward kernel (and containers of them).

    They never change during an episode; a snapshot keeps them by identity, and restoring it into
    another env of the same task (e.g. of another stage) keeps that env's own.
    """
    from dm_control import composer, mjcf

    from sms.envs.rewards import RewardKernel

    if isinstance(value, (composer.Entity, mjcf.Element, RewardKernel)):
        return True
    if isinstance(value, (list, tuple, set)):
        return bool(value) and all(map(_is_structure, value))
    if isinstance(value, dict):
        return bool(value) and all(map(_is_structure, value.values()))
    return False


def _task_state(task) -> dict[str, Any]:
    # Data (arrays, numbers, dicts of them) is copied; any other object (a reference, a frame) is kept
    # by identity: tasks replace such objects during an episode, they never mutate them.
    return {k: copy.deepcopy(v) if _is_data(v) else v for k, v in vars(task).items()
            if k not in _NOT_EPISODE_STATE and not _is_structure(v)}


def capture_state(env) -> dict[str, Any]:
    """Everything that decides how an episode of composer ``env`` continues, for :func:`restore_state`.

    The MuJoCo integration state (``mj_getState(mjSTATE_INTEGRATION)``: time, qpos,
    qvel, act, warm start, ctrl, mocap, ...), the task's own state (reference phase,
    targets, failure flags; its fault counters excepted), composer's observation
    buffers (delays, update schedules) and step counter, and the random state that
    draws noise, resets and targets.

    The snapshot contract of every task: its episode state is its instance data
    (numbers, arrays, containers of them: copied) and the objects it replaces during an
    episode (reference frames: kept by identity); not its stage parameters
    (``constraints``, ``switches``, ``reward_weights``), its fault counters, nor its build (entities,
    MJCF elements, reward kernel).
    """
    import mujoco

    sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
    return {
        "physics": env.physics.get_state(sig=sig),
        "task": _task_state(env.task),
        "observations": compat.observation_state(env),
        "random_state": env.random_state.get_state(),
        "reset_next_step": compat.reset_next_step(env),
    }


def restore_state(env, state: Mapping[str, Any]) -> None:
    """Return composer ``env`` to a :func:`capture_state` snapshot (the snapshot can be restored again)."""
    import mujoco

    env.physics.set_state(state["physics"], sig=int(mujoco.mjtState.mjSTATE_INTEGRATION))
    env.physics.forward()  # derived quantities (positions, sensors) of the restored state
    vars(env.task).update({k: copy.deepcopy(v) if _is_data(v) else v for k, v in state["task"].items()})
    compat.set_observation_state(env, state["observations"])
    env.random_state.set_state(state["random_state"])
    compat.set_reset_next_step(env, state["reset_next_step"])


def _tensordict(groups: Mapping[str, Any], device) -> TensorDict:
    """A tensordict of batch size () from nested dicts of tensors that the bridge made itself
    (:func:`sms.compat.new_tensordict`: ~25 us a step on ``walk`` cheaper than the constructor)."""
    return compat.new_tensordict(groups, device)


def vector_observation_keys(env: EnvBase) -> list[tuple[str, str]]:
    """The ``("observation", sense)`` keys of ``env`` that are float vectors, sorted: what an MLP policy
    reads (``CatTensors(vector_observation_keys(env), "observation_vector")``).

    Left out: privileged ``("state", ...)`` entries (critic-only) and eye images (uint8; turn them
    into float features first with :class:`sms.modules.vision.VisionFeatures`, as the trainer does).
    """
    spec = env.observation_spec
    return sorted(k for k in spec.keys(include_nested=True, leaves_only=True)
                  if isinstance(k, tuple) and len(k) == 2 and k[0] == "observation" and spec[k].dtype == torch.float32)


def parallel_env(num_envs: int, factory: EnvFactory, use_buffers: bool | None = None,
                 num_threads: int | None = None) -> ParallelEnv:
    """A ``ParallelEnv`` of ``num_envs`` worker processes, each running ``factory()`` with one torch thread.

    ``num_threads``: the torch threads of this (the parent) process while the workers run (None:
    TorchRL's default, the threads it had minus one per worker, at least 1).

    ``use_buffers``: the transport of the workers' answers, shared-memory buffers (TorchRL's
    default, ``None`` or ``True``: the parent spin-polls shared flags, keeping one core busy
    while the workers step) or pipes (``False``: the parent blocks on them; every step's
    tensordict is pickled).  Neither won on the shared 2-core machine: ``python -m
    bench.scaling`` measured 0.55x one env's frames/s with buffers and 1.07x with pipes at a
    load average of 7, then 0.60x and 0.44x at 4.5 (reach: a step of ~1-2 ms, where the
    lockstep round trip of each step costs as much as the step).  The data are the same either way.
    """
    return ParallelEnv(num_envs, factory, use_buffers=use_buffers,  # None: TorchRL's own default
                       num_threads=num_threads, num_sub_threads=1)


def make_env(
    task: str,
    stage: int | Mapping[str, Any] = 1,
    body: str | None = None,
    num_envs: int = 1,
    seed: int = 0,
    parallel: bool = True,
    device: str = "cpu",
    flat_action: bool = False,
    **overrides,
) -> EnvBase:
    """A seeded TorchRL env for ``task`` at curriculum ``stage`` (1-based) on ``body`` (the composer backend;
    :func:`sms.make_env` also builds the MuJoCo Warp one).

    ``num_envs > 1`` gives a ``ParallelEnv`` (one process per env; ``parallel=False``
    gives a ``SerialEnv``; :func:`parallel_env`). ``flat_action=True`` puts the excitation
    under TorchRL's default ``"action"`` key instead of ``("action", "excitation")``: what
    TorchRL's stock actors, critics and losses expect (:class:`ComposerEnv`; with
    :func:`vector_observation_keys` for ``CatTensors``).  ``overrides`` are task options
    (e.g. ``time_limit``).
    """
    factory = EnvFactory(task=task, stage=stage, body=body, seed=seed, overrides=dict(overrides), device=device,
                         flat_action=flat_action)
    if num_envs == 1:
        env = factory()
    else:
        env = parallel_env(num_envs, factory) if parallel else SerialEnv(num_envs, factory)
    env.set_seed(seed)
    return env
