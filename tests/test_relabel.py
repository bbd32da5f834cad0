"""Stage relabelling of the shared replay buffer with the current stage's kernels (issue: method fidelity).

A transition recorded under stage ``a`` and relabelled for stage ``b`` must get the
reward and termination that stage ``b``'s environment computes in the same
post-step state (restored with ``set_state``), for every pair of stages.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from sms.curricula import RewardRelabel, load_curriculum
from sms.envs.torchrl import ACTION_KEY, make_env

CASES = [("reach", "myoarm_r", 12), ("walk", "myolegs", 12), ("manip", "myoarm_r", 10), ("bike", "myofullbody", 8)]


def _weights(env, stage) -> dict[str, float]:
    w = {**dict.fromkeys(env.task.reward_terms, 1.0), **env.task.default_weights}
    w.update(stage.reward_weights)
    return w


def _place_bottle_near_target(env, rng) -> None:
    """Put the bottle 1.5-3.5 cm from the target (between the stages' tolerances), at rest."""
    task, physics = env.task, env.physics
    target = task.target_pose(physics)[0]
    offset = rng.normal(size=3)
    offset *= rng.uniform(0.015, 0.035) / np.linalg.norm(offset)
    task.bottle.set_pose(physics, position=target + offset, quaternion=task.target_pose(physics)[1])
    task.bottle.set_velocity(physics, velocity=np.zeros(3), angular_velocity=np.zeros(3))
    physics.forward()


def _record(env, task: str, steps: int, seed: int):
    """``steps`` transitions with random excitations and the post-step snapshot of each."""
    rng = np.random.default_rng(seed)
    td = env.reset()
    rows, states = [], []
    for _ in range(steps):
        if task == "manip":
            _place_bottle_near_target(env, rng)
        td[ACTION_KEY] = torch.as_tensor(rng.uniform(0.0, 0.6, env.n_units), dtype=torch.float32)
        out = env.step(td)
        rows.append(out.clone())
        states.append(env.get_state())
        td = env.reset() if bool(out["next", "done"]) else step_mdp(out)
    return torch.stack(rows), states


@pytest.fixture(scope="module", params=CASES, ids=[c[0] for c in CASES])
def stage_envs(request):
    task, body, steps = request.param
    curriculum = load_curriculum(task)
    envs = [make_env(task, stage=s, body=body, seed=3) for s in range(1, len(curriculum) + 1)]
    recorded = [_record(env, task, steps, seed=i) for i, env in enumerate(envs)]
    yield task, curriculum, envs, recorded
    for env in envs:
        env.close()


def test_every_stage_pair_relabels_to_the_target_stage_environment(stage_envs):
    task, curriculum, envs, recorded = stage_envs
    differs = 0
    for a, (batch, states) in enumerate(recorded):
        for b, env in enumerate(envs):
            t, physics = env.task, env.physics
            assert t.kernel is not None
            relabel = RewardRelabel(_weights(env, curriculum.stages[b]), kernel=t.kernel, params=t.constraints)
            got = relabel(batch.clone())
            for i, state in enumerate(states):
                env.set_state(state)
                assert t.constraints == envs[b].task.constraints  # a snapshot carries no stage parameters
                fault = int(batch[i]["next", "info", "fault"]) != 0
                if fault:
                    expect_r, expect_term = 0.0, bool(batch[i]["next", "terminated"])
                else:
                    terms = {n: fn(t, physics) for n, fn in t.reward_terms.items()}
                    expect_r = sum(t.reward_weights[n] * v for n, v in terms.items())
                    expect_term = t.is_failure(physics)
                r = float(got[i]["next", "reward"])
                assert r == pytest.approx(expect_r, rel=1e-5, abs=1e-5), (task, a + 1, b + 1, i)
                assert bool(got[i]["next", "terminated"]) == expect_term, (task, a + 1, b + 1, i)
                assert bool(got[i]["next", "done"]) == (expect_term or bool(batch[i]["next", "truncated"]))
                if a == b:  # relabelling for the stage that recorded it gives the env's own reward
                    assert r == pytest.approx(float(batch[i]["next", "reward"]), rel=1e-5, abs=1e-5)
                    assert bool(got[i]["next", "terminated"]) == bool(batch[i]["next", "terminated"])
                old = sum(t.reward_weights[n] * float(batch[i]["next", "reward_terms", n]) for n in t.reward_terms)
                differs += abs(old - r) > 1e-4
    if task != "reach":  # reach's stages share their kernels: re-weighting alone was right there
        assert differs > 0, "no transition whose stored terms differ from the target stage's: the test shows nothing"


def test_relabel_without_a_kernel_reweights_the_stored_terms():
    td = TensorDict({"next": {"reward_terms": {"a": torch.tensor([[1.0], [2.0]]), "b": torch.tensor([[3.0], [0.5]])},
                              "reward": torch.zeros(2, 1)}}, batch_size=[2])
    out = RewardRelabel({"a": 2.0, "b": -1.0})(td)
    assert torch.allclose(out["next", "reward"], torch.tensor([[-1.0], [3.5]]))


def test_walk_termination_follows_the_current_stage_threshold():
    """A stored mean keypoint error between two stages' thresholds terminates in the strict stage only."""
    env = make_env("walk", stage=1, body="myolegs", seed=0)
    try:
        kernel = env.task.kernel
        inputs = {k: torch.zeros(1, n) for k, n in kernel.inputs().items()}
        inputs["pelvis_height"][:] = 1.0
        inputs["keypoint_mean"][:] = 0.2  # stage 1 tolerates 0.35, stage 3 ends at 0.15
        td = TensorDict({"next": {"reward_inputs": inputs, "reward": torch.zeros(1, 1),
                                  "terminated": torch.zeros(1, 1, dtype=torch.bool),
                                  "truncated": torch.zeros(1, 1, dtype=torch.bool),
                                  "done": torch.zeros(1, 1, dtype=torch.bool),
                                  "info": {"fault": torch.zeros(1, 1, dtype=torch.int64)}}}, batch_size=[1])
        curriculum = load_curriculum("walk")
        base = env.task.base_constraints
        w = _weights(env, curriculum.stages[0])
        for number, expect in ((1, False), (3, True)):
            stage = curriculum.stage(number)
            out = RewardRelabel(w, kernel=kernel, params={**base, **stage.constraints})(td.clone())
            assert bool(out["next", "terminated"]) is expect and bool(out["next", "done"]) is expect
        td["next", "info", "fault"][:] = 3  # a fault keeps reward 0 and its stored flags
        out = RewardRelabel(w, kernel=kernel, params={**base, **curriculum.stage(3).constraints})(td.clone())
        assert float(out["next", "reward"]) == 0.0 and not bool(out["next", "terminated"])
    finally:
        env.close()


PAPER_SENSES = {"vestibular", "joint_pos", "joint_vel", "joint_acc", "muscle_length", "muscle_velocity",
                "muscle_force", "muscle_activation", "touch"}


@pytest.mark.parametrize("task,body", [("walk", "myolegs"), ("bike", "myofullbody"), ("manip", "myoarm_r")])
def test_paper_tasks_have_the_papers_proprioception(task, body):
    """Joint position, velocity and acceleration for all joints (the paper's proprioception), every sense the body has."""
    env = make_env(task, stage=1, body=body, seed=0)
    try:
        walker = env.task.walker
        offered = PAPER_SENSES & set(walker.observables.senses)
        have = set(env.observation_spec["observation"].keys())
        assert {"joint_pos", "joint_vel", "joint_acc"} <= have
        assert offered <= have, offered - have
    finally:
        env.close()


def test_episode_endings_name_the_failure_of_the_last_transition():
    """Zero excitation without stage 1's start activation and postural tone: the body collapses, so the
    episode ends by ``fall``; a cap ends by ``time_limit``; an episode whose stored inputs meet no failure
    reason but is terminated is a plain ``failure``."""
    import dataclasses

    from sms.curricula import EpisodeStats

    stage = load_curriculum("walk").stage(1)
    stage = dataclasses.replace(stage, switches={**stage.switches, "static_activation": False, "postural_tone": False})
    env = make_env("walk", stage=dataclasses.asdict(stage), body="myolegs", seed=0)
    try:
        params = {**env.task.base_constraints, **stage.constraints}
        relabel = RewardRelabel(_weights(env, stage), kernel=env.task.kernel, params=params)
        stats = EpisodeStats(window=10, relabel=relabel)
        assert stats.reasons() == ("time_limit", "fault", "fall", "tracking", "lag")
        zero = env.action_spec.zero()
        for _ in range(2):
            batch = env.rollout(200, policy=lambda td: td.update(zero), break_when_any_done=True)
            assert batch["next", "terminated"][-1].all() and batch.shape[0] < 40  # falls within 0.8 s
            stats.update(batch)
        assert stats.endings() == {"time_limit": 0.0, "fault": 0.0, "fall": 1.0, "tracking": 0.0, "lag": 0.0}
        short = env.rollout(5, policy=lambda td: td.update(zero), break_when_any_done=True)
        short["next", "truncated"][-1] = True
        short["next", "done"][-1] = True
        stats.update(short)
        assert stats.endings(last=1) == {"time_limit": 1.0, "fault": 0.0, "fall": 0.0, "tracking": 0.0, "lag": 0.0}
        plain = EpisodeStats(window=10)  # without the kernel: the termination has no name
        plain.update(batch)
        assert plain.endings() == {"time_limit": 0.0, "fault": 0.0, "failure": 1.0}
    finally:
        env.close()


@pytest.mark.parametrize("kernel", [True, False])
def test_relabel_follows_the_batch_to_its_device(kernel):
    """A batch sampled from a buffer on another device (here 'meta', standing in for a GPU) is relabelled there:
    the stage weights, a CPU buffer of the transform that TorchRL does not move, follow the batch's device
    (before, CPU weights times a device batch raised)."""
    from sms.envs.rewards.walk import WalkKernel

    k = WalkKernel() if kernel else None
    relabel = RewardRelabel({n: 1.0 for n in WalkKernel.terms}, kernel=k,
                            params={"keypoint_scale": 0.15, "joint_scale": 0.5, "velocity_scale": 0.5,
                                    "root_scale": 0.5, "playback": 1.0, "keypoint_frame": 0.0,
                                    "fall_height": 0.55, "max_keypoint_error": 0.3, "max_root_error": 1.0})
    n = 4
    nxt = {"terminated": torch.zeros(n, 1, dtype=torch.bool), "truncated": torch.zeros(n, 1, dtype=torch.bool),
           "reward": torch.zeros(n, 1)}
    if kernel:
        nxt["reward_inputs"] = {name: torch.rand(n, size) for name, size in WalkKernel().inputs().items()}
    else:
        nxt["reward_terms"] = {name: torch.rand(n, 1) for name in WalkKernel.terms}
    td = TensorDict({"next": nxt}, batch_size=[n]).to("meta")
    out = relabel(td)
    assert out["next", "reward"].device.type == "meta" and out["next", "reward"].shape == (n, 1)
    assert relabel.weights.device.type == "cpu"  # (the transform's own copy stays where it was)
