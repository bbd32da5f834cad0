"""Muscle-length PD control (sms.envs.body.muscle_pd): MuJoCo's muscle curves over arrays, the law, the switch."""
import mujoco
import numpy as np
import pytest
import torch

from sms.envs.body.muscle_pd import MusclePD


@pytest.fixture(scope="module")
def legs():
    from sms.modules.dynsyn import compile_body

    return compile_body("myolegs")


def test_gain_and_bias_are_mujocos_muscle_curves_on_numpy_and_torch(legs):
    m = legs
    pd = MusclePD.from_model(m)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_lengthrange[:, 0], m.actuator_lengthrange[:, 1]
    for _ in range(20):  # lengths beyond the range too (the curves' outer pieces), velocities both ways
        length = lo + rng.uniform(-0.3, 1.3, m.nu) * (hi - lo)
        velocity = rng.normal(0.0, 0.5, m.nu)
        gain = np.array([mujoco.mju_muscleGain(length[i], velocity[i], m.actuator_lengthrange[i], m.actuator_acc0[i],
                                               m.actuator_gainprm[i, :9]) for i in range(m.nu)])
        bias = np.array([mujoco.mju_muscleBias(length[i], m.actuator_lengthrange[i], m.actuator_acc0[i],
                                               m.actuator_biasprm[i, :9]) for i in range(m.nu)])
        np.testing.assert_allclose(pd.gain(length, velocity), gain, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(pd.bias(length), bias, rtol=1e-9, atol=1e-9)
        t = pd.to(dtype=torch.float64)
        np.testing.assert_allclose(t.gain(torch.as_tensor(length), torch.as_tensor(velocity)).numpy(), gain,
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(t.bias(torch.as_tensor(length)).numpy(), bias, rtol=1e-9, atol=1e-9)
    assert np.all(pd.gain(0.5 * (lo + hi), np.zeros(m.nu)) < 0)  # mid-range, still: the curves are not all 0


def test_the_control_produces_the_pd_force(legs):
    """MuJoCo's force with the law's control as the activation is the PD force, where that force is reachable."""
    m = legs
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    pd = MusclePD.from_model(m)
    length, velocity = d.actuator_length.copy(), d.actuator_velocity.copy()
    target = length - 0.01  # 1 cm shorter than now: a pull of kp * 1 cm (0.05 F0)
    wanted = pd.force_command(target, length, velocity)
    assert np.all(wanted <= 0) and np.all(wanted >= -pd.force)
    u = pd.control(target, length, velocity)
    assert np.all((u >= 0) & (u <= 1))
    d.act[:] = u
    mujoco.mj_fwdActuation(m, d)
    reachable = (u > 0) & (u < 1)
    assert reachable.sum() > m.nu // 2
    np.testing.assert_allclose(d.actuator_force[reachable], wanted[reachable], rtol=1e-6, atol=1e-6)
    # a target longer than the muscle asks for no force: the control is 0 (the passive force only adds pull)
    assert np.all(pd.control(length + 0.05, length, np.zeros(m.nu)) == 0.0)
    # the torch law is the numpy one
    t = pd.to(dtype=torch.float64)
    np.testing.assert_allclose(t.control(torch.as_tensor(target), torch.as_tensor(length),
                                         torch.as_tensor(velocity)).numpy(), u, rtol=1e-12)
    # excitation -> target over the length range
    np.testing.assert_allclose(pd.target_length(np.zeros(m.nu)), m.actuator_lengthrange[:, 0])
    np.testing.assert_allclose(pd.target_length(np.ones(m.nu)), m.actuator_lengthrange[:, 1])


def test_bad_gains_and_non_muscles_are_refused(legs):
    with pytest.raises(ValueError, match="kp > 0 and kd >= 0"):
        MusclePD.from_model(legs, kp_scale=0.0)
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint name='j' type='hinge'/><geom size='0.1'/></body></worldbody>"
        "<actuator><motor joint='j'/></actuator></mujoco>")
    with pytest.raises(ValueError, match="needs MuJoCo muscles"):
        MusclePD.from_model(m)


def _stance(**switches):
    import dataclasses

    from sms.envs.tasks import build_composer_env, resolve_stage

    st = resolve_stage("walk", 1)  # the quiet stance, its static activation as a tone
    st = dataclasses.replace(st, switches={**st.switches, **switches})
    env = build_composer_env("walk", stage=st, body="myolegs", seed=0)
    env.reset()
    return env


def _hold(env, excitation, steps=50):
    """Steps with a fixed excitation; the pelvis' lowest height and the steps done before the episode ended."""
    low, done = np.inf, 0
    for done in range(1, steps + 1):
        ts = env.step(excitation)
        low = min(low, float(env.physics.bind(env.task.pelvis_body).xpos[2]))
        if ts.last():
            break
    return low, done


def test_length_pd_holds_the_stance_at_its_own_lengths_and_runs_every_substep(monkeypatch):
    """With ``length_pd`` the excitation is a target length: the stance's own lengths (plus the tone) hold it,
    every muscle told to its shortest pulls the body down; the law runs before every physics substep."""
    from sms.envs.body import muscle_pd

    env = _stance(length_pd=True)
    task, physics = env.task, env.physics
    pd = task.muscle_pd(physics)
    lo, hi = pd.lo, pd.hi
    hold = np.clip((np.asarray(physics.data.actuator_length) - lo) / (hi - lo), 0.0, 1.0)
    height0 = float(physics.bind(task.pelvis_body).xpos[2])
    calls = []
    control = muscle_pd.MusclePD.control
    monkeypatch.setattr(muscle_pd.MusclePD, "control", lambda self, *a: calls.append(1) or control(self, *a))
    env.step(hold)
    assert len(calls) == task.physics_steps_per_control_step  # (10 substeps of 2 ms in a 20 ms step)
    monkeypatch.undo()
    held_low, held_steps = _hold(env, hold)
    env.reset()
    pulled_low, _ = _hold(env, np.zeros(physics.model.nu))
    assert held_steps == 50 and held_low > height0 - 0.05, (held_low, height0)
    assert pulled_low < held_low - 0.05, (pulled_low, held_low)
    # pd_center 1: the targets are around the start's lengths, and an excitation of 0.5 holds the start
    env.reset()
    start = np.array(physics.data.actuator_length)
    task.apply_stage({}, {"pd_center": 1.0})
    env.step(np.full(physics.model.nu, 0.5))
    np.testing.assert_allclose(task._pd_target, start)
    centred_low, centred_steps = _hold(env, np.full(physics.model.nu, 0.5))
    assert centred_steps == 50 and centred_low > height0 - 0.05
    with pytest.raises(ValueError, match="constraint pd_center of task Walk must be 0 .* or 1"):
        task.apply_stage({}, {"pd_center": 0.5})
    task.apply_stage({}, {"pd_center": 0.0})
    # the gains are stage constraints: refused when impossible, and they reach the law
    with pytest.raises(ValueError, match="constraint pd_kp of task Walk must be a number > 0"):
        task.apply_stage({}, {"pd_kp": -1.0})
    task.apply_stage({}, {"pd_kp": 2.0, "pd_kd": 0.0})
    pd2 = task.muscle_pd(physics)
    np.testing.assert_allclose(pd2.kp, 2.0 * pd.force) and np.testing.assert_allclose(pd2.kd, 0.0)
    env.close()


def test_without_length_pd_the_excitation_is_the_control():
    env = _stance()
    u = np.full(env.physics.model.nu, 0.3)
    env.step(u)
    np.testing.assert_allclose(env.physics.data.ctrl, np.clip(u + env.task.tone, 0.0, 1.0))
    env.close()
