"""Static optimisation (sms.envs.body.statics): activations that hold a pose at rest, or give a moving state an acceleration."""
import numpy as np
import pytest

from sms.envs.body.statics import set_activations, static_activations


@pytest.fixture(scope="module")
def stance():
    from sms.envs.tasks import build_composer_env

    env = build_composer_env("walk", stage=1, body="myolegs", seed=0)  # stage 1: the quiet stance
    env.reset()
    yield env
    env.close()


def test_the_quiet_stance_is_held_in_equilibrium_with_the_ground_carrying_the_weight(stance):
    m, d = stance.physics.model.ptr, stance.physics.data.ptr
    before = {k: getattr(d, k).copy() for k in ("qpos", "qvel", "act")}
    sol = static_activations(m, d)
    for k, v in before.items():  # the data is left as it was
        np.testing.assert_array_equal(getattr(d, k), v)
    weight = float(np.sum(m.body_mass)) * 9.81
    assert sol.root_residual < 0.02 * weight, (sol.root_residual, weight)  # the contacts carry the body
    assert np.abs(sol.residual[6:]).max() < 5.0  # N m on each joint
    assert np.all((sol.activation >= 0) & (sol.activation <= 1)) and sol.activation.max() > 0.05
    # without the sink, the soles touching the floor at zero distance are no contacts yet
    assert static_activations(m, d, sink=0.0).root_residual > 10 * sol.root_residual
    # without the floor (lifted 5 cm, no contact) nothing holds the body: the weight stays unbalanced
    d.qpos[2] += 0.05
    try:
        lifted = static_activations(m, d)
    finally:
        d.qpos[2] -= 0.05
    assert lifted.root_residual > 0.5 * weight


def test_the_weight_trades_activation_against_the_residual(stance):
    m, d = stance.physics.model.ptr, stance.physics.data.ptr
    light, heavy = static_activations(m, d, weight=10.0), static_activations(m, d, weight=0.3)
    assert np.sum(light.activation ** 2) < np.sum(heavy.activation ** 2)
    assert np.linalg.norm(light.residual) > np.linalg.norm(heavy.residual)
    with pytest.raises(ValueError, match="weight"):
        static_activations(m, d, weight=-1.0)


def test_set_activations_writes_the_activation_states(stance):
    m, d = stance.physics.model.ptr, stance.physics.data.ptr
    saved = d.act.copy()
    try:
        a = np.linspace(0.0, 1.0, m.nu)
        set_activations(m, d, a)
        np.testing.assert_allclose(d.act[m.actuator_actadr], a)
    finally:
        d.act[:] = saved


@pytest.fixture(scope="module")
def arm():
    import mujoco

    from sms.modules.dynsyn import compile_body

    m = compile_body("myoarm_r")  # fixed to the world: no contact with the floor
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    limited = m.jnt_limited.astype(bool)
    mid = np.where(limited, 0.5 * (lo + hi) + 0.2 * (hi - lo) * rng.uniform(-1, 1, m.njnt), 0.0)
    d.qpos[m.jnt_qposadr] = mid  # (hinges and slides: one qpos each) away from the joint limits
    d.qvel[:] = rng.normal(0.0, 0.5, m.nv)
    return m, d, rng


def test_inverse_dynamics_activations_give_the_state_a_feasible_acceleration(arm):
    import mujoco

    from sms.envs.body.statics import inverse_dynamics_activations

    m, d, rng = arm
    has_act = m.actuator_actnum > 0
    truth = np.where(has_act, rng.uniform(0.05, 0.4, m.nu), 0.0)  # an acceleration these activations give
    set_activations(m, d, truth)
    mujoco.mj_forward(m, d)
    target = d.qacc.copy()
    d.act[:] = 0.0
    mujoco.mj_forward(m, d)
    passive = d.qacc.copy()  # the acceleration with no activation
    before = {k: getattr(d, k).copy() for k in ("qpos", "qvel", "act")}
    sol = inverse_dynamics_activations(m, d, target, weight=0.01)
    for k, v in before.items():  # the data is left as it was
        np.testing.assert_array_equal(getattr(d, k), v)
    set_activations(m, d, sol.activation)
    mujoco.mj_forward(m, d)
    err, err_passive = np.abs(d.qacc - target).max(), np.abs(passive - target).max()
    assert err < 0.02 * err_passive, (err, err_passive)
    # at rest the same pose needs other activations: the velocities and the acceleration count
    rest = static_activations(m, d, weight=0.01).activation
    set_activations(m, d, rest)
    mujoco.mj_forward(m, d)
    assert np.abs(d.qacc - target).max() > 20 * err
    d.act[:] = before["act"]
    with pytest.raises(ValueError, match="qacc must be"):
        inverse_dynamics_activations(m, d, target[:-1])
    with pytest.raises(ValueError, match="qacc must be"):
        inverse_dynamics_activations(m, d, np.full(m.nv, np.nan))
