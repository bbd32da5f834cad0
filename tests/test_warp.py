"""The MuJoCo Warp backend on warp's CPU device: the composer backend's numbers, per-world resets and faults.

World ``i`` of a warp env seeded ``s`` starts its episodes as a composer env seeded ``s + i``, so each
test compares a 2-world warp env against two composer envs driven by the same excitations.  The
tolerances are relative to each key's largest magnitude over the rollout, from measured errors (float32
physics against C MuJoCo's float64; contacts make them grow): see ``TOLERANCE``.

The first warp env of a scene compiles kernels (~40 s for reach on this CPU; kept in warp's kernel
cache, ``~/.cache/warp``, for the next run).
"""
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

pytest.importorskip("mujoco_warp")

from sms.envs.tasks.base import FAULTS  # noqa: E402
from sms.envs.torchrl import make_env  # noqa: E402
from sms.envs.warp import make_warp_env  # noqa: E402

STEPS = 20
#: where the warp worlds run: warp's CPU device here; ``SMS_WARP_DEVICE=cuda`` on a GPU (bench/device_check.sh)
DEVICE = os.environ.get("SMS_WARP_DEVICE", "cpu")
#: the bit-identity tests on a GPU need MuJoCo Warp's deterministic kernels (its atomics reduce in a varying order)
BITS = {"deterministic": DEVICE.startswith("cuda")}
NO_VISION = {"vision_left": {"enabled": False}, "vision_right": {"enabled": False}}


def _stage(task, number=1, **constraints):
    """Stage ``number`` of ``task`` with some constraints changed (thresholds out of reach: no episode ends in
    20 steps)."""
    import dataclasses

    from sms.envs.tasks import resolve_stage

    stage = dataclasses.asdict(resolve_stage(task, number))
    stage["constraints"] = {**stage["constraints"], **constraints}
    return stage


def _switched(stage, **switches):
    """``stage`` (a dict) with some switches changed."""
    stage["switches"] = {**(stage.get("switches") or {}), **switches}
    return stage


#: (task, body, stage, options) of each compared scene
SCENES = {
    "reach": ("reach", None, 1, {}),
    "walk": ("walk", "myolegs", 1, {}),
    # stage 2: the stance walks into the clip (gait initiation); keypoints relative to the pelvis
    "walk_relaxed": ("walk", "myolegs", 2, {}),
    # stage 3: the clip from a random phase, keypoints in the world (its 0.15 m tolerance ends episodes in 20 steps)
    "walk_strict": ("walk", "myolegs", _stage("walk", 3, max_keypoint_error=10.0), {}),
    # stage 2 with the reference observation in the world (reference_in_world): the pelvis' lag is observed
    "walk_world_obs": ("walk", "myolegs", _switched(_stage("walk", 2), reference_in_world=True), {}),
    # stage 1 with muscle-length PD actions (length_pd) around each world's start lengths (pd_center): the law
    # before every substep, on every world
    "walk_pd": ("walk", "myolegs", _switched(_stage("walk", 1, pd_center=1.0), length_pd=True), {}),
    "manip": ("manip", None, 1, {"senses": NO_VISION}),
    "bike": ("bike", None, _stage("bike", max_error=10.0), {}),
}
#: largest error of a key over 20 steps, relative to the key's largest magnitude: the default of each
#: task, and keys with their own bound, about 3x what was measured here (the drift of float32 physics
#: with contacts depends on the CPU and compiler that run it).  Measured: reach joint_vel 3e-2 at step 5,
#: then 1e-3, muscle_force 8e-4, distance 4e-4; walk (the quiet stance of stage 1) touch 2.2e-2, joint_acc 1.1e-4, every other key below 2e-5;
#: manip joint_vel 1.3e-2, joint_pos 2.7e-3, reward 1.5e-4, object_velocity 4e-2 (of ~1e-3 m/s),
#: orientation 4e-5 rad absolute.  bike drifts within the first substep: mujoco_warp 4.0.0 gives a weld
#: to a body without joints of its own its weld parent's inverse weight (the saddle, the grips:
#: ``_equality_weld`` overwrites ``body1`` with ``body_weldid[body1]`` before reading ``body_invweight0``),
#: so those rows' damping differs from C MuJoCo's (saddle 119.8 against 139.5); measured after 20 steps:
#: joint_pos 2.3e-2, joint_vel 6.7e-2, reward terms up to 5e-2, joint_acc 0.14, hand_distance 0.12 (of
#: ~1 mm), trunk_spin 0.21.
TOLERANCE = {
    "reach": {"default": 0.1},
    # (stage 1 stands on flat feet: how the weight spreads over a foot's redundant contacts is not unique,
    # so each touch sensor's share differs between the solvers while the other keys agree to 1e-4)
    "walk": {"default": 0.02, ("observation", "touch"): 0.07},
    "walk_relaxed": {"default": 0.02, ("observation", "touch"): 0.07},
    "walk_world_obs": {"default": 0.02, ("observation", "touch"): 0.07},
    "walk_strict": {"default": 0.02, ("observation", "touch"): 0.07},
    "walk_pd": {"default": 0.02, ("observation", "touch"): 0.07},
    # (the bottle at rest: velocities ~1e-3 m/s, tilt ~5e-5 rad: absolute bounds for the angle, in rad)
    "manip": {"default": 0.05, ("state", "object_velocity"): 0.2, ("reward_inputs", "orientation"): ("abs", 2e-4),
              ("reward_terms", "orientation"): ("abs", 2e-4)},
    "bike": {"default": 0.2, ("reward_inputs", "trunk_spin"): 0.6, ("reward_inputs", "hand_distance"): 0.5,
             ("observation", "joint_acc"): 0.5},
}


def _keys(td):
    return [k for k in td.keys(include_nested=True, leaves_only=True)]


@pytest.fixture(scope="module", params=sorted(SCENES))
def pair(request):
    task, body, stage, options = SCENES[request.param]
    warp = make_warp_env(task, stage=stage, body=body, num_worlds=2, seed=0, **options, device=DEVICE)
    composer = [make_env(task, stage=stage, body=body, seed=i, **options) for i in range(2)]
    yield request.param, warp, composer
    warp.close()
    for env in composer:
        env.close()


def _rollout(warp, composer, steps=STEPS, seed=0):
    """Both backends from a reset, driven by the same random excitations: lists of per-step tensordicts."""
    g = torch.Generator().manual_seed(seed)
    tw, tc = warp.reset(), [c.reset() for c in composer]
    out_w, out_c = [tw.clone().cpu()], [torch.stack([t.clone() for t in tc])]
    for _ in range(steps):
        a = torch.rand(warp.num_worlds, warp.n_units, generator=g)
        tw["action", "excitation"] = a.to(warp.device)
        nw = warp.step(tw)["next"]
        ncs = []
        for i, c in enumerate(composer):
            tc[i]["action", "excitation"] = a[i]
            ncs.append(c.step(tc[i])["next"])
        out_w.append(nw.clone().cpu())
        out_c.append(torch.stack([n.clone() for n in ncs]))
        tw, tc = nw.clone(), [n.clone() for n in ncs]
    return out_w, out_c


def test_specs_are_the_composer_backend_specs_with_a_world_dimension(pair):
    _, warp, composer = pair
    c = composer[0]
    for name in ("observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec"):
        ws, cs = getattr(warp, name), getattr(c, name)
        assert sorted(map(str, _keys(ws))) == sorted(map(str, _keys(cs))), name
        for k in _keys(cs):
            assert ws[k].shape == torch.Size([2, *cs[k].shape]) and ws[k].dtype == cs[k].dtype, (name, k)


def test_twenty_steps_agree_with_the_composer_backend(pair):
    name, warp, composer = pair
    out_w, out_c = _rollout(warp, composer)
    tol = TOLERANCE[name]
    keys = [k for k in _keys(out_c[0]) if k in _keys(out_w[0]) and k != ("action", "excitation")]
    assert ("reward_terms", "effort") in keys and ("info", "success") in keys
    errors = {}
    for k in keys:
        w = torch.stack([t[k] for t in out_w]).double()
        c = torch.stack([t[k] for t in out_c]).double()
        if w.dtype == torch.bool or k[-1] in ("done", "terminated", "truncated", "fault"):
            assert torch.equal(w, c), k
            continue
        bound = tol.get(k, tol["default"])
        scale = 1.0 if isinstance(bound, tuple) else max(float(c.abs().max()), 1e-6)
        errors[k] = float((w - c).abs().max()) / scale
    if os.environ.get("SMS_WARP_PRINT"):
        print(name, {"/".join(k): f"{e:.1e}" for k, e in errors.items()})
    for k, e in errors.items():
        bound = tol.get(k, tol["default"])
        bound = bound[1] if isinstance(bound, tuple) else bound
        assert e <= bound, f"{k}: max error {e:.3g} (of its range, or absolute) above {bound}"
    rewards_c = torch.stack([t["reward"] for t in out_c[1:]])
    assert float(rewards_c.abs().max()) > 0  # (the rollout was rewarded at all)


def _drive(env, actions, reset_world_at=None):
    """Step ``env`` from a reset with ``actions`` (steps, worlds, units); reset one world before a step."""
    td = env.reset()
    outs = []
    for k, a in enumerate(actions):
        if reset_world_at is not None and k == reset_world_at[0]:
            mask = torch.zeros(env.num_worlds, 1, dtype=torch.bool, device=env.device)
            mask[reset_world_at[1]] = True
            td.update(env.reset(TensorDict({"_reset": mask}, batch_size=[env.num_worlds], device=env.device)))
        td["action", "excitation"] = a.to(env.device)
        nxt = env.step(td)["next"]
        outs.append(nxt.clone().cpu())
        td = nxt.clone()
    return outs


def test_partial_reset_leaves_the_other_worlds_bit_identical_and_seeds_repeat():
    a = make_warp_env("reach", num_worlds=3, seed=5, device=DEVICE, **BITS)
    b = make_warp_env("reach", num_worlds=3, seed=5, device=DEVICE, **BITS)
    actions = torch.rand(6, 3, a.n_units, generator=torch.Generator().manual_seed(1))
    plain = _drive(a, actions)
    again = _drive(b, actions)
    for x, y in zip(plain, again):  # the same seed: the same rollout
        assert (x == y).all(), "two envs with the same seed diverged"
    b.set_seed(5)  # (the worlds' streams went on: start them again)
    partial = _drive(b, actions, reset_world_at=(3, 1))
    for k, (x, y) in enumerate(zip(plain, partial)):
        for w in (0, 2):
            assert (x[w] == y[w]).all(), f"world {w} changed at step {k} by resetting world 1"
    # world 1 started a new episode: its observation differs from the uninterrupted one
    assert not torch.equal(plain[3]["observation", "joint_vel"][1], partial[3]["observation", "joint_vel"][1])
    c = make_warp_env("reach", num_worlds=3, seed=6, device=DEVICE, **BITS)
    other = _drive(c, actions[:1])
    assert not torch.equal(other[0]["observation", "target"], plain[0]["observation", "target"])
    for env in (a, b, c):
        env.close()


def test_a_nan_excitation_is_that_worlds_fault_only():
    env = make_warp_env("reach", num_worlds=2, seed=0, device=DEVICE, **BITS)
    ref = make_warp_env("reach", num_worlds=2, seed=0, device=DEVICE, **BITS)
    actions = torch.rand(3, 2, env.n_units, generator=torch.Generator().manual_seed(2))
    bad = actions.clone()
    bad[1, 1, 7] = float("nan")
    got, want = _drive(env, bad), _drive(ref, actions)
    fault = got[1]["info", "fault"][:, 0]
    assert int(fault[1]) == 1 + FAULTS.index("non_finite_action") and int(fault[0]) == 0
    assert bool(got[1]["truncated"][1]) and not bool(got[1]["terminated"][1])
    assert float(got[1]["reward"][1]) == 0.0 and float(got[1]["reward_terms", "distance"][1]) == 0.0
    assert env.fault_counts["non_finite_action"] == 1
    for k in range(3):  # world 0 never saw it
        assert (got[k][0] == want[k][0]).all(), k
    assert torch.isfinite(got[1]["observation", "joint_pos"]).all()
    env.close()
    ref.close()


def test_check_env_specs_and_episode_end_by_the_time_limit():
    from torchrl.envs.utils import check_env_specs

    env = make_warp_env("reach", num_worlds=2, seed=0, time_limit=0.1, device=DEVICE)  # 5 control steps
    check_env_specs(env)
    roll = env.rollout(8, break_when_any_done=False)
    truncated = roll["next", "truncated"][..., 0]
    assert truncated[:, 4].all() and not truncated[:, :4].any()
    env.close()


def test_sense_delay_and_interval_match_composer():
    senses = {"joint_pos": {"delay": 2}, "muscle_length": {"update_interval": 3}}
    warp = make_warp_env("reach", num_worlds=1, seed=0, senses=senses, device=DEVICE)
    comp = [make_env("reach", seed=0, senses=senses)]
    out_w, out_c = _rollout(warp, comp, steps=7)
    for key in (("observation", "joint_pos"), ("observation", "muscle_length")):
        w = torch.stack([t[key][0] for t in out_w])
        c = torch.stack([t[key][0] for t in out_c])
        torch.testing.assert_close(w, c, atol=1e-3, rtol=0)
    jp = torch.stack([t["observation", "joint_pos"][0] for t in out_w])
    assert (jp[:2] == 0).all() and (jp[2:] != 0).any()  # zeros until the first reading arrives
    ml = torch.stack([t["observation", "muscle_length"][0] for t in out_w])
    assert torch.equal(ml[1], ml[2]) and not torch.equal(ml[3], ml[2])  # held between updates
    warp.close()
    comp[0].close()


@pytest.mark.parametrize("task,body", [("reach", None), ("walk", None), ("walk", "myolegs"), ("bike", None),
                                       ("manip", None)])
def test_every_task_scene_passes_put_model(task, body):
    from sms.envs.tasks import build_composer_env
    from sms.envs.warp import check_model

    env = build_composer_env(task, body=body, senses={"vision_left": {"enabled": False},
                                                      "vision_right": {"enabled": False}} if task == "manip" else None)
    env.reset()
    check_model(env.physics.model.ptr)


def test_a_refused_feature_is_named_in_one_line():
    import mujoco

    from sms.envs.warp import check_model

    model = mujoco.MjModel.from_xml_string(
        '<mujoco><option solver="PGS"/><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="PGS") as info:
        check_model(model)
    assert "\n" not in str(info.value)


def test_sms_make_env_picks_the_backend_and_rejects_bad_options():
    import sms

    env = sms.make_env("reach", backend="warp", num_worlds=2)
    assert type(env).__name__ == "WarpEnv" and env.batch_size == torch.Size([2])
    env.close()
    with pytest.raises(ValueError, match="valid choices: composer, warp"):
        sms.make_env("reach", backend="mjx")
    with pytest.raises(ValueError, match="at least 1"):
        sms.make_env("reach", backend="warp", num_worlds=0)
    with pytest.raises(ValueError, match="num_worlds"):
        sms.make_env("reach", num_worlds=4)
    with pytest.raises(ValueError, match="num_envs must be 1"):
        sms.make_env("reach", backend="warp", num_envs=2)


def _cli(*args, cwd, pre=""):
    code = f"{pre}import sys; sys.argv = ['sms.train', *{list(args)!r}]; from sms.train import main; main()"
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=dict(os.environ, MUJOCO_GL="egl"),
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("args,needle", [
    (["env.backend=mjx"], "env.backend must be one of composer, warp"),
    (["env.backend=warp", "env.num_worlds=0"], "env.num_worlds must be at least 1"),
    (["env.num_worlds=4"], "1 with env.backend=composer"),
    (["env.backend=warp", "env.num_envs=2"], "1 with env.backend=warp"),
    (["env.backend=warp", "collector=distributed"], "local with env.backend=warp"),
])
def test_bad_backend_options_are_refused_before_any_work(args, needle):
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed, validate

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        cfg = to_typed(compose("config", overrides=["+task=reach", "run_dir=null", *args]))
    with pytest.raises(ValueError, match=needle) as info:
        validate(cfg)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("args,pre,needle", [
    (["env.backend=mjx"], "", "one of composer, warp"),
    (["env.backend=warp"], "import sys; sys.modules['mujoco_warp'] = None; ", "once MuJoCo Warp is installed"),
])
def test_cli_bad_backend_options_exit_2_one_line(tmp_path, args, pre, needle):
    res = _cli("+task=reach", *args, f"run_dir={tmp_path / 'r'}", cwd=tmp_path, pre=pre)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert not (tmp_path / "r").exists()


def _train_tiny(tmp_path, *args, frames: int, batch: int) -> dict:
    """``python -m sms.train ARGS +stage=1`` with a tiny budget on the warp backend: the stage summary."""
    import ast

    res = _cli(*args, "env.backend=warp", "device=cpu", "+stage=1", f"run_dir={tmp_path / 'run'}",
               f"collector.total_frames={frames}", f"collector.frames_per_batch={batch}",
               f"collector.init_random_frames={batch}", f"optim.batch_size={batch}", "replay_buffer.size=1000",
               "logger.progress_bar=false", "model.actor.trunk_size=16", "model.critic.hidden_sizes=[16]",
               "model.encoder.out_features=8", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    done = [ln for ln in (tmp_path / "run" / "train.log").read_text().splitlines() if "done: " in ln]
    return ast.literal_eval(done[-1].split("done: ", 1)[1])["stage1"]


def test_training_on_warp_reaches_the_update_step(tmp_path):
    """``python -m sms.train +task=walk body=myolegs env.backend=warp env.num_worlds=8 device=cpu``, tiny."""
    from sms.training.checkpoint import latest_checkpoint

    summary = _train_tiny(tmp_path, "+task=walk", "body=myolegs", "env.num_worlds=8", frames=48, batch=16)
    assert summary["frames"] == 48 and summary["updates"] > 0
    assert latest_checkpoint(tmp_path / "run") is not None


def test_bench_warp_prints_rates_beside_c_mujoco(capsys):
    import json

    from bench import warp as bench_warp

    out = bench_warp.main(["--tasks", "reach", "--worlds", "1,2", "--steps", "1", "--reset-bank", "2"])
    rows = out["rows"]
    assert [r["worlds"] for r in rows] == [1, 2]
    for r in rows:
        assert r["warp_env_control_steps_per_s"] > 0 and r["c_physics_world_steps_per_s"] > 0
        assert r["warp_physics_world_steps_per_s"] == pytest.approx(r["warp_physics_control_steps_per_s"] * 10)
        assert r["reset_bank"] == 2 and r["warp_env_full_reset_ms"] > 0 and r["warp_env_one_world_reset_ms"] > 0
        assert r["full_over_one_world_reset"] == pytest.approx(r["warp_env_full_reset_ms"]
                                                               / r["warp_env_one_world_reset_ms"])
        assert r["capture"] == {"step": "replayed", "reset": "replayed"}  # (what a GPU run must show too)
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["figure"] == "warp_scaling"
    with pytest.raises(SystemExit) as e:
        bench_warp.main(["--tasks", "swim"])
    assert e.value.code == 2


def test_captured_steps_and_resets_replay_the_same_numbers_as_launches():
    """``capture=True`` (the default) replays recorded warp graphs after the first step, the first reset and the
    first forward after it (the reset reading a persistent mask: a partial reset replays it with another mask);
    ``False`` launches kernel by kernel: bit-identical rollouts, and only the first records graphs."""
    envs = [make_warp_env("walk", body="myolegs", num_worlds=2, seed=1, capture=c, device=DEVICE)
            for c in (True, False)]
    actions = torch.rand(5, 2, envs[0].n_units, generator=torch.Generator().manual_seed(3))
    captured, launched = (_drive(e, actions, reset_world_at=(3, 1)) for e in envs)
    for k, (x, y) in enumerate(zip(captured, launched)):
        assert (x == y).all(), k
    assert envs[0].physics._graphs and not envs[1].physics._graphs
    assert envs[0].physics._reset_graph and envs[0].physics._forward_graph
    assert not envs[1].physics._reset_graph and not envs[1].physics._forward_graph
    assert envs[0].physics.capture_state == {"step": "replayed", "reset": "replayed"}
    assert envs[1].physics.capture_state == {"step": "launched", "reset": "launched"}
    assert float(captured[-1]["observation", "touch"].abs().max()) > 0  # (touch survives the captured step1)
    assert not torch.equal(captured[3]["observation", "joint_pos"][1], captured[2]["observation", "joint_pos"][1])
    for e in envs:
        e.close()


def test_episodes_of_every_world_count_for_the_curriculum():
    """A collector batch of a warp env (worlds x steps): :class:`EpisodeStats` counts each world's endings."""
    from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv

    from sms.curricula import EpisodeStats

    env = TransformedEnv(make_warp_env("reach", num_worlds=3, seed=0, time_limit=0.1, device=DEVICE),
                         Compose(StepCounter(), RewardSum()))
    roll = env.rollout(7, break_when_any_done=False)  # every world ends at its 5th step
    stats = EpisodeStats()
    assert stats.update(roll) == 3 and stats.episodes == 3
    assert list(stats.history["length"]) == [5.0, 5.0, 5.0]
    assert stats.endings()["time_limit"] == 1.0
    env.close()


def test_the_many_worlds_preset_is_fastsacs_regime():
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed, validate

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        cfg = to_typed(compose("config", overrides=["+task=walk", "body=myolegs", "+experiment=many_worlds",
                                                    "run_dir=null"]))
    validate(cfg)
    assert cfg.env.backend == "warp" and cfg.collector.frames_per_batch == cfg.env.num_worlds == 4096
    assert round(cfg.optim.utd_ratio * cfg.collector.frames_per_batch) == 2  # updates per step of all worlds
    assert cfg.optim.batch_size == 32768 and 1 - cfg.optim.target_update_polyak == pytest.approx(0.1)
    assert cfg.replay_buffer.size >= 256 * cfg.env.num_worlds
    assert cfg.env.reset_bank == 1024 and cfg.checkpoint.save_buffer is False  # (resets on the device; no 19 GB files)


def test_sense_noise_has_its_std_and_follows_the_seed():
    senses = {"joint_pos": {"noise_std": 0.05}}
    clean = make_warp_env("reach", num_worlds=2, seed=0, device=DEVICE)
    noisy = [make_warp_env("reach", num_worlds=2, seed=s, senses=senses, device=DEVICE) for s in (0, 0, 1)]
    actions = torch.rand(3, 2, clean.n_units, generator=torch.Generator().manual_seed(4))
    base = _drive(clean, actions)
    runs = [_drive(e, actions) for e in noisy]
    diff = torch.stack([r["observation", "joint_pos"] - b["observation", "joint_pos"] for r, b in zip(runs[0], base)])
    assert 0.04 < float(diff.std()) < 0.06 and abs(float(diff.mean())) < 0.01
    assert torch.equal(runs[0][-1]["observation", "joint_pos"], runs[1][-1]["observation", "joint_pos"])
    assert not torch.equal(runs[0][-1]["observation", "joint_pos"], runs[2][-1]["observation", "joint_pos"])
    # the noise is in the observation only: the physics is the clean run's
    assert torch.equal(runs[0][-1]["observation", "muscle_length"], base[-1]["observation", "muscle_length"])
    for e in (clean, *noisy):
        e.close()


def test_torch_foveation_is_the_opencv_foveation():
    from sms.envs.senses.foveation import Foveation
    from sms.envs.warp.vision import TorchFoveation

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(2, 64, 48, 3), dtype=np.uint8)
    images[:, 20:40, 10:30] = 255  # (edges, where the blur matters)
    fov = Foveation({"max_sigma": 4.0, "levels": 4, "fovea_radius": 3.0}, height=64, width=48, fovy=80.0)
    want = fov(images)
    got = TorchFoveation(fov, "cpu")(torch.as_tensor(images)).numpy()
    assert np.abs(got.astype(int) - want.astype(int)).max() <= 1  # (float32 sums: a rounding apart)
    assert np.mean(got != images) > 0.3  # (it blurred)


@pytest.fixture(scope="module")
def eyes_pair():
    warp = make_warp_env("manip", num_worlds=2, seed=0, device=DEVICE)
    composer = [make_env("manip", seed=i) for i in range(2)]
    yield warp, composer
    warp.close()
    for env in composer:
        env.close()


def test_each_eye_agrees_with_the_composer_render(eyes_pair):
    """manip with vision: both eyes of both worlds against the composer eyes (OpenGL) over a reset and two
    steps.  Measured: structural similarity 0.86-0.93, mean absolute difference 17-25 of 255 (a ray tracer
    against OpenGL: the same geometry and view, other shading)."""
    from skimage.metrics import structural_similarity

    warp, composer = eyes_pair
    spec = warp.observation_spec["observation", "vision_left"]
    assert spec.dtype == torch.uint8 and spec.shape == torch.Size([2, 224, 224, 3])
    out_w, out_c = _rollout(warp, composer, steps=2)
    for tw, tc in zip(out_w, out_c):
        for i in range(2):
            for eye in ("vision_left", "vision_right"):
                a, b = tw["observation", eye][i].numpy(), tc["observation", eye][i].numpy()
                assert structural_similarity(a, b, channel_axis=-1) > 0.8, eye
                assert np.abs(a.astype(float) - b).mean() < 35, eye
    # the eyes see each world's own scene: the two worlds' bottles differ, so do their images
    assert not torch.equal(out_w[-1]["observation", "vision_left"][0], out_w[-1]["observation", "vision_left"][1])
    # converted and foveated a chunk of worlds at a time (bounded float temporaries): the same images
    eyes = warp.eyes
    eyes.invalidate()
    whole = {name: eyes.image(name).clone() for name in eyes.names}
    eyes.chunk_worlds, eyes._images = 1, None
    try:
        for name in eyes.names:
            assert torch.equal(eyes.image(name), whole[name]), name
    finally:
        eyes.chunk_worlds = type(eyes).chunk_worlds


def test_manip_trains_on_warp_with_vision(tmp_path):
    """``python -m sms.train +task=manip body=sms_human env.backend=warp env.num_worlds=2 device=cpu``, tiny:
    the frozen CNN encodes the warp eyes' images into the replay buffer."""
    summary = _train_tiny(tmp_path, "+task=manip", "body=sms_human", "env.num_worlds=2", frames=16, batch=8)
    assert summary["frames"] == 16 and summary["updates"] > 0
    import json

    from sms.training.checkpoint import latest_checkpoint

    # (the stage's last checkpoint holds the buffer's rows as stored transitions, entry by entry)
    rows = latest_checkpoint(tmp_path / "run") / "buffer" / "rows"
    obs = json.loads((rows / "observation" / "meta.json").read_text())
    assert obs["vision_left_features"]["shape"][-1] == 1280  # EfficientNet-Lite0's features, not images
    assert not any(k.startswith("vision_left") and k != "vision_left_features" for k in obs)


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="a GPU check (SMS_WARP_DEVICE=cuda)")
def test_a_step_on_the_gpu_has_no_host_round_trip():
    env = make_warp_env("walk", body="myolegs", num_worlds=4, seed=0, device=DEVICE)
    td = env.reset()
    td["action", "excitation"] = torch.rand(4, env.n_units, device=env.device)
    env._step(td)  # (the first step records the graphs)
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        env._step(td)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    env.close()


def test_env_deterministic_sets_mujoco_warps_determinism_and_reaches_the_physics(monkeypatch):
    """``env.deterministic=true`` (on a GPU: bit-identical reruns, at some speed) sets every ``DeterminismType``
    of the warp model, and the training's env builder passes it on; off by default."""
    import mujoco
    import mujoco_warp as mjw

    from sms.envs.warp.physics import WarpPhysics
    from sms.training import build
    from tests.test_reliability import _typed

    m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body>'
                                       '</worldbody></mujoco>')
    assert WarpPhysics(m, 2).model.opt.deterministic == int(mjw.DeterminismType.NONE)
    assert WarpPhysics(m, 2, deterministic=True).model.opt.deterministic == int(mjw.DeterminismType.ALL)
    seen = {}

    class Recorder:
        def __init__(self, factory, num_worlds, device="cpu", **kw):
            seen.update(num_worlds=num_worlds, **kw)

    import sms.envs.warp

    monkeypatch.setattr(sms.envs.warp, "WarpEnv", Recorder)
    for flag in ("false", "true"):
        cfg = _typed(["+task=reach", "run_dir=x", "env.backend=warp", "env.num_worlds=3", f"env.deterministic={flag}"])
        build.ENV_BACKENDS.get("warp")(cfg, None, True)
        assert seen == {"num_worlds": 3, "deterministic": flag == "true", "reset_bank": 0}
    cfg = _typed(["+task=reach", "run_dir=x", "env.backend=warp", "env.num_worlds=3", "env.reset_bank=7"])
    build.ENV_BACKENDS.get("warp")(cfg, None, True)
    assert seen["reset_bank"] == 7


def test_a_reset_bank_starts_worlds_from_the_host_paths_starts_on_the_device():
    """``reset_bank=N``: start ``k`` is world ``k``'s first episode of the host path (bit for bit: state, task state,
    observation), every reset world draws one (``start_index``), a partial reset leaves the other worlds as they
    are, and later resets draw other starts."""
    host = make_warp_env("walk", body="myolegs", num_worlds=3, seed=7, device=DEVICE)
    bank = make_warp_env("walk", body="myolegs", num_worlds=4, seed=7, device=DEVICE, reset_bank=3)
    try:
        first, td = host.reset(), bank.reset()
        idx = bank.start_index.tolist()
        assert all(0 <= i < 3 for i in idx)
        for w, k in enumerate(idx):
            for field in ("qpos", "qvel", "act", "ctrl"):
                assert torch.equal(bank.physics.view(field)[w], host.physics.view(field)[k]), (field, w, k)
            assert bank._batched.t[w] == host._batched.t[k] and torch.equal(bank._tone[w], host._tone[k])
            assert torch.equal(td["observation", "joint_pos"][w], first["observation", "joint_pos"][k])
        # a partial reset from the bank: world 1 only, the others untouched
        actions = torch.rand(2, 4, bank.n_units, generator=torch.Generator().manual_seed(0))
        for a in actions:
            td["action", "excitation"] = a.to(bank.device)
            td = bank.step(td)["next"]
        before = bank.physics.view("qpos").clone()
        mask = torch.tensor([False, True, False, False], device=bank.device)
        bank.reset(TensorDict({"_reset": mask.reshape(4, 1)}, batch_size=[4], device=bank.device))
        after = bank.physics.view("qpos")
        assert torch.equal(after[~mask], before[~mask]) and not torch.equal(after[1], before[1])
        assert torch.equal(after[1], host.physics.view("qpos")[int(bank.start_index[1])])
        drawn = set(bank.start_index.tolist())
        for _ in range(6):
            bank.reset()
            drawn |= set(bank.start_index.tolist())
        assert drawn == {0, 1, 2}  # every start is drawn (4 worlds, 7 resets)
    finally:
        host.close()
        bank.close()


def test_env_reset_bank_is_validated():
    """``env.reset_bank`` (passed to the env by the training's builder: the test above) is 0 or more, and 0 on the
    composer backend."""
    from sms.config import validate
    from tests.test_reliability import _typed

    validate(_typed(["+task=reach", "run_dir=x", "env.backend=warp", "env.num_worlds=2", "env.reset_bank=5"]))
    for bad, needle in ((["env.reset_bank=-1", "env.backend=warp"], "env.reset_bank must be 0 (host resets) or more"),
                        (["env.reset_bank=4"], "0 with env.backend=composer")):
        with pytest.raises(ValueError, match=re.escape(needle)):
            validate(_typed(["+task=reach", "run_dir=x", *bad]))
    with pytest.raises(ValueError, match="env.reset_bank must be 0"):
        make_warp_env("reach", num_worlds=1, device=DEVICE, reset_bank=-2)


def test_a_step_and_a_reset_from_the_bank_read_nothing_back(monkeypatch):
    """No host round trip in sms's code of a warp env's step, or of a partial reset from a reset bank: every
    Tensor method that reads a value to the host (item, tolist, bool, int, float, numpy, cpu) called from sms's
    modules is counted while the env steps and resets (on a GPU each would wait for the device); the fault tally is
    read only when asked.  (TorchRL's ``EnvBase.reset`` itself reads three ``any()`` of a partial reset's flags.)"""
    import inspect

    env = make_warp_env("walk", body="myolegs", num_worlds=3, seed=2, device=DEVICE, reset_bank=4)
    td = env.reset()
    reads = []
    for name in ("item", "tolist", "__bool__", "__int__", "__float__", "numpy", "cpu"):
        original = getattr(torch.Tensor, name)

        def counted(self, *a, _name=name, _original=original, **kw):
            caller = inspect.currentframe().f_back.f_code.co_filename
            if f"{os.sep}sms{os.sep}" in caller and f"{os.sep}tests{os.sep}" not in caller:
                reads.append(f"{_name} in {caller}")
            return _original(self, *a, **kw)

        monkeypatch.setattr(torch.Tensor, name, counted)
    actions = torch.rand(3, 3, env.n_units, generator=torch.Generator().manual_seed(1))
    for k, a in enumerate(actions):
        td["action", "excitation"] = a.to(env.device)
        td = env.step(td)["next"]
        if k == 1:
            mask = torch.tensor([[True], [False], [True]], device=env.device)
            td.update(env.reset(TensorDict({"_reset": mask}, batch_size=[3], device=env.device)))
    monkeypatch.undo()
    assert reads == [], sorted(set(reads))
    assert sum(env.fault_counts.values()) == 0
    env.close()
