"""The trainer: a tiny run reaches the update step, stage 2 continues stage 1, the CLI rejects bad input."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module

from sms.config import register_configs, to_typed
from sms.curricula import Curriculum
from sms.training import Trainer, latest_checkpoint

TINY = [
    "+task=reach",
    "collector.init_random_frames=60",
    "collector.frames_per_batch=20",
    "optim.batch_size=16",
    "optim.utd_ratio=0.5",
    "replay_buffer.size=5000",
    "logger.log_interval=20",
    "logger.progress_bar=false",
    "checkpoint.interval=100",
    "model.actor.trunk_size=32",
    "model.critic.hidden_sizes=[32,32]",
    "model.encoder.hidden_sizes=[16]",
    "model.encoder.out_features=8",
    "curriculum.stages.0.advance.frames=120",
    "curriculum.stages.1.advance.frames=80",
]


def _trainer(run_dir: Path, stage=None, extra=()):
    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        cfg = compose("config", overrides=TINY + [f"run_dir={run_dir}", *extra])
    typed = to_typed(cfg)
    cur = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    return Trainer(typed, cur, run_dir, stage=stage)


def _params(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_tiny_run_reaches_update_step_and_changes_parameters(tmp_path):
    tr = _trainer(tmp_path / "run", stage=1)
    before = _params(tr.agent.loss)
    summary = tr.run()
    assert tr.frames == 120
    assert tr.updates > 0 and summary["stage1"]["updates"] == tr.updates
    after = _params(tr.agent.loss)
    actor_keys = [k for k in before if k.startswith("actor_network_params")]
    critic_keys = [k for k in before if k.startswith("qvalue_network_params")]
    assert any(not torch.equal(before[k], after[k]) for k in actor_keys)
    assert any(not torch.equal(before[k], after[k]) for k in critic_keys)
    # losses, alpha and reward terms are logged
    logged = {k for row in tr.history for k in row}
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha_group", "reward_terms/distance", "fps"):
        assert key in logged, key
    scalars = tmp_path / "run" / "logs" / "train" / "scalars"
    assert (scalars / "loss_qvalue.csv").is_file()
    assert latest_checkpoint(tmp_path / "run") is not None


LAYOUT_OPTIONS = {  # encoder option, critic option -> the encoder class, layout name
    ("concat", "twin_q_shared"): ("ConcatEncoder", "concat"),
    ("per_sense_fused", "twin_q_shared"): ("FusedSenseEncoder", "per_sense_fused"),
    ("mlp", "twin_q"): ("MultiEncoder", "per_sense"),
}


@pytest.mark.parametrize("encoder,critic", list(LAYOUT_OPTIONS))
def test_every_encoder_and_critic_layout_trains_to_the_update_step(tmp_path, encoder, critic):
    options = [f"model/encoder={encoder}", f"model/critic={critic}"]
    tr = _trainer(tmp_path / "run", stage=1, extra=[*options, "curriculum.stages.0.advance.frames=80"])
    shared = critic == "twin_q_shared"
    assert tr.agent.loss.shared_critic_encoder == shared
    cls, layout = LAYOUT_OPTIONS[encoder, critic]
    assert type(tr.agent.probabilistic_actor.module[0].module.encoder).__name__ == cls
    before = _params(tr.agent.loss)
    tr.run()
    assert tr.updates > 0
    after = _params(tr.agent.loss)
    sets = ["actor_network_params", "qvalue_network_params", "target_qvalue_network_params"]
    sets += ["critic_encoder_params", "target_critic_encoder_params"] if shared else []
    for name in sets:
        keys = [k for k in before if k.startswith(name + ".")]
        assert keys and any(not torch.equal(before[k], after[k]) for k in keys), name
    # a checkpoint of the layout restores into the same layout, and names its layout to another
    again = _trainer(tmp_path / "run", stage=2, extra=options)
    restored = _params(again.agent.loss)
    assert all(torch.equal(after[k], restored[k]) for k in after)
    other = ["model/encoder=mlp", "model/critic=twin_q"] if shared else ["model/encoder=concat",
                                                                         "model/critic=twin_q_shared"]
    with pytest.raises(ValueError, match=f"trained with model.encoder.layout={layout} model/critic={critic}"):
        _trainer(tmp_path / "run", stage=2, extra=other)


def test_stage2_continues_from_stage1(tmp_path):
    run = tmp_path / "run"
    first = _trainer(run, stage=1)
    first.run()
    size1, frames1 = len(first.buffer), first.frames
    weights1 = _params(first.agent.loss)
    assert size1 == frames1 == 120
    second = _trainer(run, stage=2)
    # restored: the frame counter, the buffer and the weights of stage 1
    assert second.frames == frames1 and len(second.buffer) == size1
    restored = _params(second.agent.loss)
    assert all(torch.equal(weights1[k], restored[k]) for k in weights1)
    torch.testing.assert_close(second.buffer.storage.get(slice(0, size1))["observation", "target"],
                               first.buffer.storage.get(slice(0, size1))["observation", "target"])
    second.run()
    assert second.frames == frames1 + 80
    assert len(second.buffer) == size1 + 80
    assert second.completed[-1] == 2 and second.stage_no == 2


def test_stage2_without_checkpoint_starts_from_scratch_with_warning(tmp_path, caplog):
    with caplog.at_level("WARNING", logger="sms.train"):
        tr = _trainer(tmp_path / "fresh", stage=2)
    assert tr.frames == 0 and len(tr.buffer) == 0
    assert any("from scratch" in r.message for r in caplog.records)


def _cli(*args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "sms.train", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(
    "args,needle",
    [
        (["+task=walkk"], "valid choices: bike, manip, reach, walk"),
        (["+task=reach", "+stage=9"], "valid choices: 1, 2"),
        (["+task=reach", "+stage=two"], "integer"),
        (["+task=reach", "grouping=dynsin"], "valid choices: anatomical, dynsyn"),
        (["+task=reach", "body.name=/nope.xml"], "valid choices"),
    ],
)
def test_cli_bad_input_exit_2_one_line_nothing_written(tmp_path, args, needle):
    res = _cli(*args, f"run_dir={tmp_path / 'r'}", cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert not (tmp_path / "r").exists() and not (tmp_path / "runs").exists()


def test_cli_runs_a_stage_end_to_end(tmp_path):
    res = _cli(*TINY, "+stage=1", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    run = tmp_path / "runs" / "reach" / "default"
    assert (run / "config.yaml").is_file()
    assert (run / "learning_curve.png").is_file()
    assert latest_checkpoint(run) is not None
    hist = json.loads((run / "history.json").read_text())
    assert hist[-1]["updates"] > 0
    # the trained policy evaluates from the run directory, and renders a video
    env = dict(os.environ, MUJOCO_GL="egl")
    res = subprocess.run([sys.executable, "-m", "sms.evaluate", f"run_dir={run}", "episodes=2",
                          f"video={tmp_path / 'reach.gif'}"], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    result = json.loads(res.stdout.strip().splitlines()[-1])
    assert result["episodes"] == 2 and 0.0 <= result["success"] <= 1.0 and result["length"] == 50
    assert (tmp_path / "reach.gif").stat().st_size > 1000


def test_evaluate_rejects_a_missing_run_directory(tmp_path):
    res = subprocess.run([sys.executable, "-m", "sms.evaluate", f"run_dir={tmp_path / 'none'}"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a run directory" in lines[0]


@pytest.mark.parametrize("module", ["sms.demo", "sms.describe"])
def test_entry_points_render_and_import_torch_without_crashing(tmp_path, module):
    """Mesa's EGL and triton's LLVM: whichever sms module runs first, the process must survive."""
    out = tmp_path / "demo.png"
    args = ["body=myoarm_r"] + ([f"out={out}", "seconds=0.1"] if module == "sms.demo" else [])
    res = subprocess.run([sys.executable, "-m", module, *args], env=dict(os.environ, MUJOCO_GL="egl"),
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    info = json.loads(res.stdout.strip().splitlines()[-1])
    assert info["counts"]["muscle_tendon_units"] == 63
    if module == "sms.demo":
        assert out.stat().st_size > 1000


def test_replay_buffer_device_keeps_the_buffer_in_memory_and_checkpoints_it(tmp_path):
    """``replay_buffer.device=cpu``: a buffer in memory (no memmap under ``replay/``) that a resumed stage
    refills from the checkpoint, as the memmap default does."""
    from torchrl.data import LazyMemmapStorage, LazyTensorStorage

    from sms.config import register_configs, to_typed
    from sms.curricula import Curriculum
    from sms.training import Trainer

    def trainer(run, *extra):
        from hydra import compose, initialize_config_module

        register_configs()
        with initialize_config_module("sms.conf", version_base=None):
            cfg = to_typed(compose("config", overrides=[
                "+task=reach", f"run_dir={run}", "collector.init_random_frames=20", "collector.frames_per_batch=20",
                "optim.batch_size=16", "replay_buffer.size=500", "logger.progress_bar=false",
                "model.actor.trunk_size=16", "model.critic.hidden_sizes=[16]", "model.encoder.out_features=8",
                "curriculum.stages.0.advance.frames=40", *extra]))
        cur = Curriculum.from_dict(dict(task=cfg.curriculum.task, stages=cfg.curriculum.stages))
        return Trainer(cfg, cur, run, stage=1)

    memory = trainer(tmp_path / "mem", "replay_buffer.device=cpu")
    assert isinstance(memory.buffer.storage, LazyTensorStorage)
    assert not isinstance(memory.buffer.storage, LazyMemmapStorage)
    memory.run()
    assert len(memory.buffer) == 40 and not list((tmp_path / "mem" / "replay").glob("**/*.memmap"))
    again = trainer(tmp_path / "mem", "replay_buffer.device=cpu")
    assert len(again.buffer) == 40
    torch.testing.assert_close(again.buffer.storage.get(slice(0, 40))["observation", "target"],
                               memory.buffer.storage.get(slice(0, 40))["observation", "target"])
    default = trainer(tmp_path / "disk")
    assert isinstance(default.buffer.storage, LazyMemmapStorage)


def test_evaluate_baselines_zero_and_random(tmp_path):
    """``python -m sms.evaluate +task=reach policy=zero|random``: the baselines' metrics, like a trained run's."""
    env = dict(os.environ, MUJOCO_GL="egl")
    results = {}
    for policy in ("zero", "random"):
        out = tmp_path / policy
        res = subprocess.run([sys.executable, "-m", "sms.evaluate", "+task=reach", f"policy={policy}", "episodes=3",
                              "video=none", f"out={out}"], env=env, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-2000:]
        results[policy] = json.loads((out / "metrics.json").read_text())
        assert results[policy]["episodes"] == 3 and (out / "episodes.png").is_file()
    assert results["zero"]["reward_terms"]["effort"] == 0.0  # at rest
    for r in results.values():  # how each episode ended (reach's episodes run to their time limit)
        assert sum(r["endings"].values()) == 3 and set(r["endings"]) <= {"time_limit", "fault", "failure"}, r
    assert results["random"]["reward_terms"]["effort"] < -0.1  # E[u^2] of uniform excitation, activations lag
    res = subprocess.run([sys.executable, "-m", "sms.evaluate", "+task=reach", "policy=zero", f"run_dir={tmp_path}"],
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def test_actor_delay_frames_updates_only_the_critics_until_then(tmp_path):
    """``optim.actor_delay_frames``: before that many frames, updates move the critics, not the actor or
    the temperatures; after, all three (the first run's budget is 120 frames of stage 1)."""
    for delay, actor_moves in ((1000, False), (60, True)):
        tr = _trainer(tmp_path / f"run{delay}", stage=1, extra=[f"optim.actor_delay_frames={delay}"])
        before = _params(tr.agent.loss)
        tr.run_stage(1)
        assert tr.updates > 0
        after = _params(tr.agent.loss)
        moved = {k for k in before if not torch.equal(before[k], after[k])}
        assert any(k.startswith("qvalue_network_params") for k in moved)
        assert any(k.startswith("actor_network_params") for k in moved) == actor_moves, delay
        assert ("log_alpha" in " ".join(moved)) == actor_moves, delay


def test_precision_bfloat16_reaches_the_trainers_updates(tmp_path):
    """``optim.precision=bfloat16``: the same seed's run learns (updates, moved networks) with other numbers
    than float32's, and its parameters stay float32."""
    after = {}
    for precision in ("float32", "bfloat16"):
        tr = _trainer(tmp_path / precision, stage=1, extra=[f"optim.precision={precision}"])
        before = _params(tr.agent.loss)
        tr.run_stage(1)
        assert tr.updates > 0
        after[precision] = _params(tr.agent.loss)
        assert any(not torch.equal(before[k], after[precision][k]) for k in before if "qvalue" in k)
    assert all(v.dtype == b.dtype for v, b in zip(after["bfloat16"].values(), after["float32"].values()))
    assert any(not torch.equal(after["float32"][k], after["bfloat16"][k]) for k in after["float32"]
               if k.startswith("qvalue_network_params"))


def test_evaluate_any_saved_checkpoint_of_a_run(tmp_path):
    """``checkpoint=ckpt-<frames>`` evaluates that checkpoint instead of the latest (its weights: the untrained one
    differs from the trained one); an unknown name is one line naming the run's checkpoints, exit 2."""
    import sms.evaluate
    from sms.train import main

    run = tmp_path / "run"
    main([*TINY, "+stage=1", f"run_dir={run}", "collector.total_frames=120", "checkpoint.interval=40",
          "checkpoint.keep=3", "collector.init_random_frames=40"])
    names = [c.name for c in sorted((run / "checkpoints").iterdir())]
    assert "ckpt-40" in names and "ckpt-120" in names
    results = {}
    for which in ("ckpt-40", None):
        out = tmp_path / f"eval-{which}"
        sms.evaluate.main([f"run_dir={run}", "episodes=1", f"out={out}", "video=none",
                           *([f"checkpoint={which}"] if which else [])])
        results[which] = json.loads((out / "metrics.json").read_text())
    assert results["ckpt-40"]["checkpoint"] == "ckpt-40" and results[None]["checkpoint"] == "ckpt-120"
    assert results["ckpt-40"]["return"] != results[None]["return"]  # (40 frames: no update yet; 120: 40 updates)
    res = subprocess.run([sys.executable, "-m", "sms.evaluate", f"run_dir={run}", "checkpoint=ckpt-7"],
                         capture_output=True, text=True, timeout=300, env=dict(os.environ, MUJOCO_GL="egl"))
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "valid choices" in lines[0] and "ckpt-120" in lines[0], res.stderr
