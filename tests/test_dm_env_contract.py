"""The dm_env API contract of every task and stage, on the composer env itself (TorchRL's
``check_env_specs`` over every task and stage is in test_env.py).

Per (task, stage): the action spec is a ``BoundedArray`` of one excitation in [0, 1] per
muscle-tendon unit; reward and discount specs exist and every returned value, and every
observation, validates against its spec; ``reset()`` gives FIRST with reward and discount
None, then MID steps (discount 1), LAST on the time limit (truncated: discount 1), on a task
failure (terminated: discount 0) and on a fault (a NaN excitation: truncated, discount 1);
the step after a LAST starts the next episode (FIRST), as dm_env prescribes.

One env per task (the smallest body the task takes) serves all its stages: a stage is its
reward weights and constraints, set here as ``build_composer_env`` sets them on a new env.
"""
import dm_env
import numpy as np
import pytest
from dm_env import specs

from sms.curricula import load_curriculum
from sms.envs.tasks import build_composer_env, task_names

#: the smallest body each task accepts (bike needs a free body with arms and legs: its default)
BODIES = {"reach": "myoarm_r", "walk": "myolegs", "manip": "myoarm_r"}
STAGES = [(t, s) for t in task_names() for s in range(1, len(load_curriculum(t)) + 1)]
TIME_LIMIT_STEPS = 4


@pytest.fixture(scope="module")
def envs():
    built = {}

    def get(task):
        if task not in built:
            env = build_composer_env(task, body=BODIES.get(task), seed=0, time_limit=1.0)
            # a short episode: the time limit is reached after TIME_LIMIT_STEPS control steps
            env._time_limit = (TIME_LIMIT_STEPS - 0.5) * env.task.control_timestep
            built[task] = env
        return built[task]

    yield get
    for env in built.values():
        env.close()


def _enter_stage(task, stage) -> None:
    """What ``build_composer_env`` does for a stage: the defaults, then the stage's weights and constraints."""
    task.reward_weights = dict.fromkeys(task.reward_terms, 1.0)
    task.constraints = task.all_default_constraints()
    task.apply_stage(stage.reward_weights, stage.constraints)


def _conforms(env, ts, step_type) -> None:
    assert ts.step_type == step_type, (ts.step_type, step_type)
    for name, spec in env.observation_spec().items():
        spec.validate(np.asarray(ts.observation[name]))  # shape, dtype (and bounds): raises otherwise
    assert set(ts.observation) == set(env.observation_spec())
    if step_type == dm_env.StepType.FIRST:
        assert ts.reward is None and ts.discount is None
    else:
        env.reward_spec().validate(np.asarray(ts.reward, dtype=env.reward_spec().dtype))
        env.discount_spec().validate(np.asarray(ts.discount, dtype=env.discount_spec().dtype))
        assert np.isfinite(ts.reward)


@pytest.mark.parametrize("task,stage", STAGES, ids=[f"{t}-{s}" for t, s in STAGES])
def test_dm_env_contract_every_task_and_stage(task, stage, envs):
    env = envs(task)
    t = env.task
    st = load_curriculum(task).stage(stage)
    _enter_stage(t, st)
    assert all(t.reward_weights[k] == v for k, v in st.reward_weights.items())
    FIRST, MID, LAST = dm_env.StepType.FIRST, dm_env.StepType.MID, dm_env.StepType.LAST

    aspec = env.action_spec()
    assert isinstance(aspec, specs.BoundedArray) and aspec.dtype == np.float64
    assert aspec.shape == (len(t.walker.actuators),) == (env.physics.model.nu,)
    assert (aspec.minimum == 0.0).all() and (aspec.maximum == 1.0).all()
    assert isinstance(env.reward_spec(), specs.Array) and env.reward_spec().shape == ()
    dspec = env.discount_spec()
    assert isinstance(dspec, specs.BoundedArray) and dspec.shape == ()
    assert (dspec.minimum, dspec.maximum) == (0.0, 1.0)

    rng = np.random.default_rng(stage)
    gentle = lambda: rng.uniform(0.0, 0.1, size=aspec.shape)  # noqa: E731  (no fall within the limit)

    # an episode to its time limit: FIRST, MID ... MID, LAST with discount 1 (truncated, not a failure)
    ts = env.reset()
    _conforms(env, ts, FIRST)
    for i in range(1, TIME_LIMIT_STEPS + 1):
        ts = env.step(gentle())
        last = i == TIME_LIMIT_STEPS
        _conforms(env, ts, LAST if last else MID)
        assert ts.discount == 1.0 and not t.failed and t.fault is None, (i, t.failed, t.fault)
        # the reward is the stage-weighted sum of the named terms
        assert ts.reward == pytest.approx(sum(t.reward_weights[k] * v for k, v in t.last_terms.items()))
    # the step after LAST is the FIRST of a new episode (dm_env auto-reset), its action ignored
    ts = env.step(gentle())
    _conforms(env, ts, FIRST)
    assert env.physics.data.time == 0.0

    # a task failure terminates: LAST with discount 0
    ts = env.step(gentle())
    _conforms(env, ts, MID)
    t.is_failure = lambda physics: True
    try:
        ts = env.step(gentle())
    finally:
        del t.is_failure
    _conforms(env, ts, LAST)
    assert ts.discount == 0.0 and t.failed
    _conforms(env, env.step(gentle()), FIRST)

    # a fault truncates: a NaN excitation ends the episode with discount 1 and reward 0
    action = gentle()
    action[0] = np.nan
    ts = env.step(action)
    _conforms(env, ts, LAST)
    assert ts.discount == 1.0 and ts.reward == 0.0 and t.fault == "non_finite_action" and not t.failed
    ts = env.step(gentle())
    _conforms(env, ts, FIRST)
    assert t.fault is None
