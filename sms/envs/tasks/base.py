"""The base of every `sms` task: named reward terms, stage constraints and fault handling.

A task is a :class:`dm_control.composer.Task` that takes its walker and arena as
constructor arguments (so a test can build it around any body).  It computes its
reward as a weighted sum of *named reward terms*; the terms are kept apart and
exposed to the TorchRL bridge as ``("reward_terms", name)``, so that a replay
buffer shared across curriculum stages can recompute the reward with the weights
of the current stage at sampling time.

Faults of the simulation (a MuJoCo warning such as bad ``qacc``, a
:class:`~dm_control.rl.control.PhysicsError`, a non-finite state, or a NaN/±inf
in the excitation) end the episode as *truncated* (discount 1, not a failure)
with reward 0, are counted per reason (:data:`FAULTS`), and never let a
non-finite value out: observations are sanitised by the bridge.  A finite
excitation outside [0, 1] is clipped and is not a fault.
"""
from __future__ import annotations

import collections
from typing import Callable, Mapping, NamedTuple

import mujoco
import numpy as np
from dm_control import composer

RewardTerm = Callable[["SMSTask", object], float]


class KernelTerm:
    """A reward term of a task with a :class:`~sms.envs.rewards.RewardKernel`, callable as ``term(task, physics)``.

    Measures the physics now (``task.reward_inputs``) and applies the kernel with the task's
    constraints: the same number the step's reward uses.
    """

    def __init__(self, name: str):
        self.name = name

    def __call__(self, task: "SMSTask", physics) -> float:
        return float(task.kernel.reward_terms(task.measure(physics), task.constraints)[self.name])

    def __repr__(self) -> str:
        return f"KernelTerm({self.name!r})"


def kernel_terms(names) -> dict[str, KernelTerm]:
    """``reward_terms`` of a task whose terms come from its kernel."""
    return {n: KernelTerm(n) for n in names}

# MuJoCo warnings that mean the simulation can no longer be trusted.
FAULT_WARNINGS = {
    "bad_qacc": mujoco.mjtWarning.mjWARN_BADQACC,
    "bad_qvel": mujoco.mjtWarning.mjWARN_BADQVEL,
    "bad_qpos": mujoco.mjtWarning.mjWARN_BADQPOS,
    "bad_ctrl": mujoco.mjtWarning.mjWARN_BADCTRL,
    "contact_full": mujoco.mjtWarning.mjWARN_CONTACTFULL,
    "constraint_full": mujoco.mjtWarning.mjWARN_CNSTRFULL,
}

#: every fault reason, in the order of the TorchRL bridge's ``("info", "fault")`` codes (code = index + 1)
FAULTS: tuple[str, ...] = tuple(FAULT_WARNINGS) + ("non_finite_state", "physics_error", "non_finite_action")


#: constraints and switches of every task (each task's own defaults are added to them)
COMMON_CONSTRAINTS: dict[str, float] = {
    # length_pd: the PD law's gains, kp = pd_kp x the muscle's peak force per metre of length error and
    # kd = pd_kd x kp (s); KINESIS's 5 and 0.1 (sms.envs.body.muscle_pd)
    "pd_kp": 5.0,
    "pd_kd": 0.1,
    # length_pd's targets: 0, over each muscle's length range (lo + e (hi - lo)); 1, around its length at the
    # episode's start (l0 + (2 e - 1) (hi - lo): an excitation of 0.5 holds the start pose)
    "pd_center": 0.0,
}
COMMON_SWITCHES: dict[str, bool] = {
    # the excitation e of each muscle is its target length lo + e (hi - lo) over its length range, and a PD law
    # sets the control before every physics substep (muscle-length PD actions, KINESIS; sms.envs.body.muscle_pd);
    # a postural tone adds to the law's control
    "length_pd": False,
}


class SMSTask(composer.Task):
    """A composer task with named reward terms, per-stage weights and fault detection.

    Subclasses define ``reward_terms`` (an ordered mapping name -> callable
    ``(task, physics) -> float``), ``is_failure(physics)`` for early termination,
    and optionally ``success(physics)`` and ``privileged_observables``.

    A task with *pure reward terms* sets :attr:`kernel` (a
    :class:`~sms.envs.rewards.RewardKernel`, at the latest after compiling) and
    implements :meth:`reward_inputs`: after every step the task measures the raw,
    stage-independent inputs (``last_inputs``, exposed by the TorchRL bridge as
    ``("reward_inputs", name)``) and the kernel gives the reward terms, the failure
    and the success with the stage's constraints.  Its ``reward_terms`` are
    :func:`kernel_terms`, ``is_failure`` and ``success`` come from the kernel, and
    the shared replay buffer re-applies the kernel with the *current* stage's
    constraints at sampling (:class:`sms.curricula.RewardRelabel`).  A task without
    a kernel (e.g. the new-task tutorial's) keeps terms that are functions of the
    physics; relabelling then only re-weights its stored terms.
    """

    #: name -> callable(task, physics) -> float; ordered, defined by subclasses
    reward_terms: Mapping[str, RewardTerm] = {}
    #: the weight of a term that no stage names (default 1.0 each): a term added to a task later weighs 0 here so
    #: that the stages written before it, and the zoo's policies trained on them, keep their rewards
    default_weights: Mapping[str, float] = {}
    #: the task's pure reward terms (None: terms are callables of the physics)
    kernel = None

    def __init__(
        self,
        walker,
        arena,
        reward_weights: Mapping[str, float] | None = None,
        constraints: Mapping[str, float] | None = None,
        control_timestep: float = 0.02,
        physics_timestep: float = 0.002,
    ):
        self._walker = walker
        self._arena = arena
        self.reward_weights = {**dict.fromkeys(self.reward_terms, 1.0), **self.default_weights}
        self.constraints: dict[str, float] = self.all_default_constraints()
        self.switches: dict[str, bool] = {**COMMON_SWITCHES, **self.default_switches()}
        self._pd = None  # the muscle-length PD law of the compiled body (length_pd switch; built on first use)
        self._pd_target: np.ndarray | None = None  # this step's target lengths
        self._pd_rest: np.ndarray | None = None  # the muscle lengths of the episode's first state
        self.apply_stage(reward_weights or {}, constraints or {})
        #: the constraints before any curriculum stage is applied (defaults and construction arguments)
        self.base_constraints: dict[str, float] = dict(self.constraints)
        self.set_timesteps(control_timestep=control_timestep, physics_timestep=physics_timestep)
        # Sense delays and update intervals are in control steps: the walker needs the substep count.
        walker.set_control_substeps(self.physics_steps_per_control_step)
        self.last_terms: dict[str, float] = dict.fromkeys(self.reward_terms, 0.0)
        self.last_inputs: dict[str, np.ndarray] = {}
        self.fault: str | None = None
        self._bad_action = False
        self.fault_counts: collections.Counter[str] = collections.Counter()
        self._failed = False
        #: the episode's postural tone (``postural_tone`` switch): excitation added to the policy's, or None
        self.tone: np.ndarray | None = None
        self._static_cache: dict[bytes, np.ndarray] = {}  # start pose (qpos) -> its static activations

    # ----------------------------------------------------------------- stages
    def default_constraints(self) -> Mapping[str, float]:
        """Stage-overridable constraints with their defaults: the numbers of the reward kernel and of the
        episode (tolerances, thresholds, kernel widths, reference speed), all floats."""
        return {}

    def all_default_constraints(self) -> dict[str, float]:
        """Every constraint with its default: :data:`COMMON_CONSTRAINTS` and the task's own."""
        return {**COMMON_CONSTRAINTS, **self.default_constraints()}

    def default_switches(self) -> Mapping[str, bool]:
        """Stage-overridable on/off settings of the scene with their defaults (which welds hold the
        body, random initial phase): booleans that change the episode, not the reward's numbers."""
        return {}

    def apply_stage(self, reward_weights: Mapping[str, float], constraints: Mapping[str, float],
                    switches: Mapping[str, bool] | None = None) -> None:
        """Set reward weights, constraints and switches of a curriculum stage; unknown names are an error,
        as is a switch given as a constraint (or the other way round) and a switch that is not a boolean."""
        unknown = set(reward_weights) - set(self.reward_terms)
        if unknown:
            raise ValueError(
                f"unknown reward term(s) {sorted(unknown)} for task {type(self).__name__}; "
                f"valid choices: {', '.join(self.reward_terms)}"
            )
        switches = dict(switches or {})
        for given, kinds, valid, other, other_kind in ((constraints, "constraint(s)", self.constraints, self.switches,
                                                       "switch (true or false): set it under `switches`"),
                                                      (switches, "switch(es)", self.switches, self.constraints,
                                                       "constraint (a number): set it under `constraints`")):
            misplaced = sorted(set(given) & set(other))
            if misplaced:
                raise ValueError(f"{misplaced} of task {type(self).__name__} is a {other_kind}")
            bad = set(given) - set(valid)
            if bad:
                raise ValueError(
                    f"unknown {kinds} {sorted(bad)} for task {type(self).__name__}; "
                    f"valid choices: {', '.join(sorted(valid)) or '(none)'}"
                )
        not_bool = {k: v for k, v in switches.items() if not isinstance(v, bool)}
        if not_bool:
            raise ValueError(f"switch(es) {not_bool} of task {type(self).__name__} must be true or false")
        merged = {**self.constraints, **{k: float(v) for k, v in constraints.items()}}
        if not (np.isfinite(merged["pd_kp"]) and merged["pd_kp"] > 0):
            raise ValueError(f"constraint pd_kp of task {type(self).__name__} must be a number > 0 (kp per peak force "
                             f"and metre), got {merged['pd_kp']:g}")
        if merged["pd_center"] not in (0.0, 1.0):
            raise ValueError(f"constraint pd_center of task {type(self).__name__} must be 0 (over the length range) or "
                             f"1 (around the start's lengths), got {merged['pd_center']:g}")
        if not (np.isfinite(merged["pd_kd"]) and merged["pd_kd"] >= 0):
            raise ValueError(f"constraint pd_kd of task {type(self).__name__} must be a number >= 0 (kd per kp, s), "
                             f"got {merged['pd_kd']:g}")
        self.reward_weights.update({k: float(v) for k, v in reward_weights.items()})
        self.constraints.update({k: float(v) for k, v in constraints.items()})
        self.switches.update(switches)

    def start_activation(self, physics, qacc: np.ndarray | None = None) -> np.ndarray | None:
        """The muscle activations that hold the body's present pose at rest (static optimisation,
        :mod:`sms.envs.body.statics`), put to use by the stage's switches: ``static_activation`` starts
        every muscle at them (else at 0), ``postural_tone`` adds them to the policy's excitation at every
        step of the episode (:attr:`tone`; a policy exciting nothing holds the pose).  With ``qacc``
        (``(nv,)``) the start is instead the activation that gives the present pose and velocities that
        acceleration (:func:`~sms.envs.body.statics.inverse_dynamics_activations`); the tone stays the one at
        rest.  Tasks call it where an episode's start pose is set; it returns the start activation (the tone
        with ``postural_tone`` alone), or None when neither switch is on.  Solutions are remembered per state
        (a fixed start pose is solved once).
        """
        static, tone = self.switches.get("static_activation"), self.switches.get("postural_tone")
        self.tone = None
        if not (static or tone):
            return None
        from sms.envs.body.statics import set_activations

        rest = self._solved_activation(physics, None) if (tone or qacc is None) else None
        start = self._solved_activation(physics, qacc) if (static and qacc is not None) else rest
        if static:
            set_activations(physics.model.ptr, physics.data.ptr, start)
            physics.forward()
        if tone:
            self.tone = np.asarray(rest, dtype=np.float64).copy()
        return start

    def _solved_activation(self, physics, qacc: np.ndarray | None) -> np.ndarray:
        """:func:`~sms.envs.body.statics.static_activations` of the present state (with ``qacc``:
        :func:`~sms.envs.body.statics.inverse_dynamics_activations`), remembered for the first 64 states."""
        from sms.envs.body.statics import inverse_dynamics_activations, static_activations

        cache = self._static_cache
        state = [physics.data.qpos] if qacc is None else [physics.data.qpos, physics.data.qvel, qacc]
        key = np.round(np.concatenate([np.ravel(x) for x in state]), 9).tobytes() + (b"r" if qacc is None else b"d")
        act = cache.get(key)
        if act is None:
            m, d = physics.model.ptr, physics.data.ptr
            act = (static_activations(m, d) if qacc is None else inverse_dynamics_activations(m, d, qacc)).activation
            if len(cache) < 64:  # random start phases never repeat: keep the first few only
                cache[key] = act
        return act

    @staticmethod
    def settle(physics, seconds: float) -> None:
        """Simulate ``seconds`` with zero excitation: the passive pose the body sinks into under gravity."""
        physics.set_control(np.zeros(physics.model.nu))
        for _ in range(int(round(seconds / physics.model.opt.timestep))):
            physics.step()

    # --------------------------------------------------------------- entities
    @property
    def root_entity(self):
        return self._arena

    @property
    def walker(self):
        return self._walker

    @property
    def privileged_observables(self) -> list[str]:
        """Names of task observables that only the critic may see (``("state", name)``)."""
        return []

    # --------------------------------------------------------- reward inputs
    def reward_inputs(self, physics) -> Mapping[str, object]:
        """The raw measurements of the kernel's inputs in ``physics`` (tasks with a :attr:`kernel`)."""
        raise NotImplementedError(f"{type(self).__name__} has no reward kernel")

    def measure(self, physics) -> dict[str, np.ndarray]:
        """:meth:`reward_inputs` as float arrays of the kernel's sizes."""
        sizes = self.kernel.inputs()
        got = self.reward_inputs(physics)
        return {k: np.asarray(got[k], dtype=np.float64).reshape(n) for k, n in sizes.items()}

    def zero_inputs(self) -> dict[str, np.ndarray]:
        return {k: np.zeros(n) for k, n in self.kernel.inputs().items()} if self.kernel is not None else {}

    # ------------------------------------------------------------------ steps
    def initialize_episode(self, physics, random_state):
        self.fault = None
        self._bad_action = False
        self._failed = False
        self.last_terms = dict.fromkeys(self.reward_terms, 0.0)
        self.last_inputs = self.zero_inputs()
        self._inputs_fresh = False
        self.tone = None
        self._pd_rest = None

    def before_step(self, physics, action, random_state):
        # Excitations are neural drive in [0, 1]: finite values outside are clipped (not a fault).  A NaN or
        # +/-inf is the fault "non_finite_action": it never reaches MuJoCo (NaN, -inf -> 0, +inf -> 1 for this
        # last step) and the episode ends truncated with reward 0.  A postural tone adds to it, before the clip.
        # With the length_pd switch the (clipped) excitation is each muscle's target length instead, and the
        # control is set before every substep (before_substep), the tone added to the PD law's.
        action = np.asarray(action, dtype=np.float64)
        self._bad_action = not np.isfinite(action).all()
        if self._bad_action:
            action = np.nan_to_num(action, nan=0.0, posinf=1.0, neginf=0.0)
        if self.switches.get("length_pd"):
            if self._pd_rest is None:  # the episode's first step: its muscles' lengths at the start
                self._pd_rest = np.array(physics.data.actuator_length, dtype=np.float64)
            center = self._pd_rest if self.constraints["pd_center"] else None
            self._pd_target = self.muscle_pd(physics).target_length(np.clip(action, 0.0, 1.0), center)
            return
        self._pd_target = None
        if self.tone is not None:
            action = action + self.tone
        physics.set_control(np.clip(action, 0.0, 1.0))

    def before_substep(self, physics, action, random_state):
        if self._pd_target is not None:
            d = physics.data
            u = self.muscle_pd(physics).control(self._pd_target, np.asarray(d.actuator_length),
                                                np.asarray(d.actuator_velocity))
            physics.set_control(np.clip(u if self.tone is None else u + self.tone, 0.0, 1.0))

    def muscle_pd(self, physics):
        """The muscle-length PD law of this body (:class:`sms.envs.body.muscle_pd.MusclePD`) with the stage's
        ``pd_kp`` and ``pd_kd``."""
        key = (self.constraints["pd_kp"], self.constraints["pd_kd"])
        if self._pd is None or self._pd[0] != key:
            from sms.envs.body.muscle_pd import MusclePD

            self._pd = (key, MusclePD.from_model(physics.model.ptr, kp_scale=key[0], kd_scale=key[1]))
        return self._pd[1]

    def after_step(self, physics, random_state):
        self.fault = "non_finite_action" if self._bad_action else detect_fault(physics)
        if self.fault is not None:
            self.fault_counts[self.fault] += 1
            self.last_inputs = self.zero_inputs()
            self._inputs_fresh = False
            return
        if self.kernel is not None:  # one measurement a step, read by is_failure and get_reward
            self.last_inputs = self.measure(physics)
            self._inputs_fresh = True
        self._failed = bool(self.is_failure(physics))

    def _inputs_now(self, physics) -> dict[str, np.ndarray]:
        """The kernel's inputs of ``physics`` now: the step's measurement between after_step and get_reward."""
        if getattr(self, "_inputs_fresh", False):
            return self.last_inputs
        self.last_inputs = self.measure(physics)
        return self.last_inputs

    def get_reward(self, physics):
        if self.fault is not None:
            self.last_terms = dict.fromkeys(self.reward_terms, 0.0)
            return 0.0
        if self.kernel is not None:
            terms = self.kernel.reward_terms(self._inputs_now(physics), self.constraints)
            self._inputs_fresh = False  # get_reward is the step's last reader: later calls measure again
            self.last_terms = {name: float(terms[name]) for name in self.reward_terms}
        else:
            self.last_terms = {name: float(term(self, physics)) for name, term in self.reward_terms.items()}
        return float(sum(self.reward_weights[n] * v for n, v in self.last_terms.items()))

    def should_terminate_episode(self, physics):
        return self.fault is not None or self._failed

    def get_discount(self, physics):
        # A fault truncates (the state had value), a failure terminates.
        return 0.0 if (self._failed and self.fault is None) else 1.0

    @property
    def failed(self) -> bool:
        return self._failed

    def is_failure(self, physics) -> bool:
        """Early termination of the episode (a fall, tracking beyond tolerance)."""
        if self.kernel is not None:
            return bool(self.kernel.failed(self._inputs_now(physics), self.constraints))
        return False

    def success(self, physics) -> float:
        """Task success in [0, 1] at the current step (for evaluation and advancement)."""
        if self.kernel is not None:
            return float(self.kernel.success(self.measure(physics), self.constraints))
        return 0.0

    def step_success(self, physics) -> float:
        """:meth:`success` of the state just stepped to (from the step's inputs when there is a kernel)."""
        if self.kernel is not None and self.last_inputs:
            return float(self.kernel.success(self.last_inputs, self.constraints))
        return float(self.success(physics))


class StepOutcome(NamedTuple):
    fault: str | None  # reason, or None
    reward: float  # 0 on a fault
    terminated: bool  # task failure (discount 0, no fault)
    truncated: bool  # time limit or fault
    success: float  # 0 on a fault


def step_outcome(task: SMSTask, timestep, physics) -> StepOutcome:
    """How one composer step ends, the same for every bridge (TorchRL, gymnasium).

    A LAST step with discount 0 that the task did not call a failure is composer's
    caught ``PhysicsError``: a fault, so the episode is truncated, not terminated.
    On a fault the reward terms are zeroed, as the reward is.
    """
    fault = task.fault
    last = timestep.last()
    if fault is None and last and timestep.discount == 0.0 and not task.failed:
        fault = "physics_error"
    if fault is not None:
        task.last_terms = dict.fromkeys(task.reward_terms, 0.0)
        return StepOutcome(fault, 0.0, False, True, 0.0)
    terminated = bool(last and timestep.discount == 0.0)
    reward = 0.0 if timestep.reward is None else float(timestep.reward)
    return StepOutcome(None, reward, terminated, bool(last and not terminated), task.step_success(physics))


_WARNING_NAMES = tuple(FAULT_WARNINGS)
_WARNING_INDEX = np.array([int(i) for i in FAULT_WARNINGS.values()])


def detect_fault(physics) -> str | None:
    """Name of the first simulation fault in ``physics``, or None."""
    data = physics.data
    hits = data.warning.number[_WARNING_INDEX] > 0  # one read of the warning counters (was 6 struct reads: 17 us)
    if hits.any():
        return _WARNING_NAMES[int(np.argmax(hits))]
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all() and np.isfinite(data.act).all()):
        return "non_finite_state"
    return None
