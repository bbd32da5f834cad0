"""Config keys that once did nothing: each one, changed, now changes what a run does (or is refused).

``collector.total_frames`` caps every stage, ``model.critic.activation`` is the critics' own,
``model.actor.name`` / ``model.critic.name`` / ``curriculum.task`` are checked, and the advancement
metric ``tracking_error`` is emitted by walk and bike (and refused for a task that does not emit it).
"""
import importlib
import os
import subprocess
import sys
import types

import pytest
import torch
from hydra import compose, initialize_config_module
from torch import nn

from sms.config import register_configs, to_typed, validate
from sms.curricula import INFO_METRICS, Curriculum, EpisodeStats, Stage, should_advance
from sms.envs.tasks import advancement_metrics

TINY = [
    "+task=reach",
    "collector.init_random_frames=20",
    "collector.frames_per_batch=20",
    "optim.batch_size=16",
    "optim.utd_ratio=0.25",
    "replay_buffer.size=2000",
    "logger.progress_bar=false",
    "model.actor.trunk_size=16",
    "model.critic.hidden_sizes=[16]",
    "model.encoder.hidden_sizes=[8]",
    "model.encoder.out_features=8",
    "curriculum.stages.0.advance.frames=120",
    "curriculum.stages.1.advance.frames=80",
]


def _typed(*overrides):
    register_configs()
    if not any(o.startswith("run_dir=") for o in overrides):
        overrides = (*overrides, "run_dir=null")  # (its default interpolates Hydra's runtime, unset here)
    with initialize_config_module("sms.conf", version_base=None):
        cfg = compose("config", overrides=list(overrides))
    return to_typed(cfg)


# ---------------------------------------------------------------- collector.total_frames
def test_total_frames_caps_every_stage_in_whole_batches(tmp_path):
    from sms.training import Trainer

    typed = _typed(*TINY, f"run_dir={tmp_path / 'run'}", "collector.total_frames=50")
    cur = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    tr = Trainer(typed, cur, tmp_path / "run", stage=1)
    assert [tr.stage_config(n).advance.frames for n in (1, 2)] == [50, 50]  # min(50, 120), min(50, 80)
    summary = tr.run()
    assert tr.frames == summary["stage1"]["frames"] == 60  # 50 frames, in batches of 20
    assert tr.updates > 0
    # null (the default): the curriculum's own budgets
    uncapped = _typed(*TINY, "collector.total_frames=null")
    tr.cfg = uncapped
    assert [tr.stage_config(n).advance.frames for n in (1, 2)] == [120, 80]
    tr.cfg = _typed(*TINY, "collector.total_frames=1000")  # a cap above the budget changes nothing
    assert tr.stage_config(1) == cur.stage(1)


# ---------------------------------------------------------------- model.critic.activation
def test_critic_activation_is_the_critics_own():
    from torchrl.data import Composite, Unbounded

    from sms.training import make_agent

    spec = Composite(observation=Composite(joint_pos=Unbounded((5,)), target=Unbounded((3,))))
    env = types.SimpleNamespace(observation_spec=spec, n_units=6)
    grouping = types.SimpleNamespace(group_index=torch.arange(6) // 2)

    def kinds(module):
        return {type(m) for m in module.modules() if type(m) in (nn.ReLU, nn.Tanh, nn.ELU, nn.SiLU)}

    agent = make_agent(_typed(*TINY, "model.critic.activation=tanh"), env, grouping)
    assert kinds(agent.loss.qvalue_network) == {nn.Tanh}
    assert kinds(agent.probabilistic_actor) == {nn.ReLU}
    agent = make_agent(_typed(*TINY, "model.actor.activation=elu"), env, grouping)
    assert kinds(agent.loss.qvalue_network) == {nn.ReLU} and kinds(agent.probabilistic_actor) == {nn.ELU}


# ---------------------------------------------------------------- names that select nothing are refused
@pytest.mark.parametrize("overrides,needle", [
    (["model.actor.name=hierarchicl"], "model.actor.name must be one of hierarchical, flat, got 'hierarchicl'"),
    (["model.critic.name=single_q"], "model.critic.name must be one of twin_q, twin_q_shared, got 'single_q'"),
    (["model.encoder.layout=flat"], "model.encoder.layout must be one of per_sense, per_sense_fused, concat, got 'flat'"),
    (["curriculum.task=walk"],
     "curriculum.task must be 'reach' (the task's name; these stages belong to another task), got 'walk'"),
    (["model/actor=flat", "model.actor.refinement_max=0.5"],
     "model.actor.refinement_max must be 0 with model/actor=flat"),
    (["model/actor=flat", "model.actor.target_entropy_unit=-3"],
     "target_entropy_unit must be null with model/actor=flat"),
    (["curriculum.stages.0.advance.metric=tracking_error", "curriculum.stages.0.advance.threshold=0.05"],
     "curriculum.stages.0.advance.metric 'tracking_error' is not emitted by task 'reach'; "
     "valid choices: return, success, length"),
])
def test_keys_that_would_do_nothing_are_refused(overrides, needle):
    typed = _typed("+task=reach", *overrides)
    with pytest.raises(ValueError) as e:
        validate(typed)
    assert needle in str(e.value)


def test_the_defaults_and_tracking_error_for_walk_and_bike_pass():
    validate(_typed("+task=reach"))
    validate(_typed("+task=reach", "model/actor=flat", "grouping=none"))
    for task in ("walk", "bike"):
        validate(_typed(f"+task={task}", "curriculum.stages.0.advance.metric=tracking_error",
                        "curriculum.stages.0.advance.threshold=0.05"))


def test_cli_refuses_an_advancement_metric_the_task_does_not_emit(tmp_path):
    res = subprocess.run([sys.executable, "-m", "sms.train", "+task=reach",
                          "curriculum.stages.1.advance.metric=tracking_error", f"run_dir={tmp_path / 'r'}"],
                         cwd=tmp_path, env=dict(os.environ, MUJOCO_GL="egl"), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "'tracking_error' is not emitted by task 'reach'" in lines[0], res.stderr
    assert "valid choices: return, success, length" in lines[0]
    assert not (tmp_path / "r").exists()


# ---------------------------------------------------------------- tracking_error: declared, emitted, read
def test_declared_info_metrics_are_the_tasks_methods():
    """``TaskEntry.metrics`` names exactly the INFO_METRICS whose method the task class has (the bridge reads it)."""
    from sms.envs.tasks import get_task, task_names
    from sms.envs.tasks.base import SMSTask

    for name in task_names():
        module = importlib.import_module(f"sms.envs.tasks.{name}")
        classes = [c for c in vars(module).values()
                   if isinstance(c, type) and issubclass(c, SMSTask) and c.__module__ == module.__name__]
        assert classes, name
        entry = get_task(name)
        assert set(entry.metrics) <= set(INFO_METRICS), name
        for metric in INFO_METRICS:
            assert (metric in entry.metrics) == any(callable(getattr(c, metric, None)) for c in classes), (name, metric)
    assert advancement_metrics("walk")[-1] == advancement_metrics("bike")[-1] == "tracking_error"
    assert "tracking_error" not in advancement_metrics("reach") + advancement_metrics("manip")


@pytest.mark.parametrize("task,body,measure", [
    ("walk", "myolegs", lambda t, p: t.keypoint_error(p)),  # mean keypoint distance to the reference
    ("bike", None, lambda t, p: t.tracking_error(p)),  # largest keypoint distance
])
def test_tracking_error_at_the_episode_end_is_what_episode_stats_reads(task, body, measure):
    from sms.envs.torchrl import make_env

    env = make_env(task, body=body, time_limit=0.1, seed=0)  # 5 control steps
    try:
        assert ("info", "tracking_error") in env.observation_spec.keys(True)
        td = env.rollout(50, break_when_any_done=True)
        assert bool(td["next", "done"][-1]) and int(td["next", "done"].sum()) == 1
        stats = EpisodeStats()
        assert stats.update(td) == 1
        end = measure(env.task, env.physics)  # the physics is still at the episode's last step
        assert end > 0 and stats.history["tracking_error"][-1] == pytest.approx(end, rel=1e-6)
        # an advancement rule on it: min mode advances once the window's mean is below the threshold
        rule = dict(frames=10_000, metric="tracking_error", window=1, mode="min")
        assert should_advance(Stage.from_dict(dict(name="s", advance=dict(rule, threshold=end + 1e-3))), 5, stats, 1)
        assert not should_advance(Stage.from_dict(dict(name="s", advance=dict(rule, threshold=end / 2))), 5, stats, 1)
    finally:
        env.close()


def test_faulted_episodes_are_left_out_of_tracking_error():
    from tensordict import TensorDict

    def batch(errors, faults):
        n = len(errors)
        nxt = TensorDict({"done": torch.ones(n, 1, dtype=torch.bool),
                          "info": {"success": torch.zeros(n, 1), "fault": torch.tensor(faults).view(n, 1),
                                   "tracking_error": torch.tensor(errors).view(n, 1)}}, [n])
        return TensorDict({"next": nxt}, [n])

    stats = EpisodeStats()
    assert stats.update(batch([0.1, 0.0, 0.3], [0, 2, 0])) == 3  # the second episode ended in a fault
    assert list(stats.history["tracking_error"]) == pytest.approx([0.1, 0.3])
    assert stats.mean("tracking_error") == pytest.approx(0.2)


# ---------------------------------------------------------------- options that a choice does not take
def test_grouping_params_the_strategy_does_not_take_are_refused():
    from sms.modules.grouping import make_grouping

    names = ["DELT1", "DELT2", "BIClong", "TRIlong"]
    with pytest.raises(ValueError, match=r"unknown grouping.params key\(s\) \['k'\] for grouping 'none'; "
                                         r"valid choices: \(none\)"):
        make_grouping("none", names, k=3)
    with pytest.raises(ValueError, match=r"\['kk'\] for grouping 'anatomical'; valid choices: k$"):
        make_grouping("anatomical", names, kk=3)
    assert make_grouping("anatomical", names, k=3).k == 3


def test_encoder_params_of_a_non_visual_encoder_are_refused():
    from sms.training import make_visual_encoder

    assert make_visual_encoder(_typed("+task=reach")) is None
    with pytest.raises(ValueError, match=r"model.encoder.params \{'batch_size': 3\} are options of a frozen visual "
                                         r"backbone \(efficientnet_lite0.*\), not of model.encoder.name='mlp'"):
        make_visual_encoder(_typed("+task=reach", "+model.encoder.params.batch_size=3"))


@pytest.mark.parametrize("group,names,registry", [("collector", "COLLECTOR_BACKENDS", "COLLECTORS"),
                                                  ("logger", "LOGGER_BACKENDS", "LOGGERS")])
def test_backend_registries_match_the_config_check_and_one_yaml_each(group, names, registry):
    from pathlib import Path

    import yaml

    import sms.config
    from sms.training import backends

    reg = getattr(backends, registry)
    conf = Path(sms.config.__file__).parent / "conf" / group
    assert sorted(getattr(sms.config, names)) == reg.names()
    assert sorted(yaml.safe_load(p.read_text())["backend"] for p in conf.glob("*.yaml")) == reg.names()
    assert sorted(p.stem for p in conf.glob("*.yaml")) == reg.names()
    with pytest.raises(ValueError, match=f"unknown {group}.backend 'nope'; valid choices: {', '.join(reg.names())}"):
        reg.get("nope")


def test_env_backends_are_one_list():
    """``env.backend``: the build registry, the config check and ``make_env``'s choices are the same names."""
    import sms.config
    from sms.envs import torchrl
    from sms.training import build

    assert sorted(sms.config.ENV_BACKENDS) == build.ENV_BACKENDS.names() == sorted(torchrl.ENV_BACKENDS)
    with pytest.raises(ValueError, match="unknown env.backend 'nope'; valid choices: composer, warp"):
        build.ENV_BACKENDS.get("nope")


# ---------------------------------------------------------------- +experiment=cpu
@pytest.mark.parametrize("task", ["walk", "bike", "reach"])
def test_experiment_cpu_sets_the_cpu_sized_learner_and_only_it(task):
    """``+experiment=cpu`` is the six keys RESULTS.md's walk, bike and manip runs used, on top of any task;
    everything else stays the task's."""
    def six(c):
        return (c.threads, c.optim.utd_ratio, c.optim.batch_size, c.model.actor.trunk_size,
                list(c.model.critic.hidden_sizes), c.model.encoder.input_transform)

    base, cpu = _typed(f"+task={task}"), _typed(f"+task={task}", "+experiment=cpu")
    assert six(cpu) == (1, 0.5, 128, 128, [128, 128], "standardize")
    assert (six(base) == six(cpu)) == (task == "reach")  # (reach's own defaults are this learner)
    same = ("seed", "body", "task", "collector", "curriculum", "grouping", "checkpoint")
    assert all(getattr(cpu, k) == getattr(base, k) for k in same)
    assert (cpu.model.actor.init_excitation, cpu.optim.actor_delay_frames) == (
        base.model.actor.init_excitation, base.optim.actor_delay_frames)


def test_an_unknown_experiment_is_one_line_naming_the_choices():
    r = subprocess.run([sys.executable, "-m", "sms.train", "+task=walk", "+experiment=gpu_huge"],
                       capture_output=True, text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(lines) == 1 and "cpu" in lines[0] and "many_worlds" in lines[0], r.stderr


def test_keys_without_a_task_are_refused_instead_of_running_the_quickstart(tmp_path):
    """``python -m sms.train seed=1`` used to run the reach quickstart with seed 1, silently: now one line naming
    the tasks, exit 2, nothing written."""
    r = subprocess.run([sys.executable, "-m", "sms.train", "seed=1"], capture_output=True, text=True, cwd=tmp_path,
                       env={**os.environ, "MUJOCO_GL": "egl"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(lines) == 1 and "+task=<name>" in lines[0] and "walk" in lines[0], r.stderr
    assert not any(tmp_path.iterdir())


def test_rerunning_a_run_directory_with_changed_keys_refuses_unless_forced_and_records_them(tmp_path):
    """The same run directory with a changed learning rate no longer continues silently: it is refused in one
    line (exit 2) naming the key and the ways out, the run untouched; ``resume=force`` continues it, and
    config_changes.jsonl keeps each changed key's old and new value.  A larger budget alone continues."""
    import json

    from sms.train import main

    run = tmp_path / "run"
    base = [*TINY, "+stage=1", f"run_dir={run}", "collector.total_frames=40", "checkpoint.interval=1000"]
    main(base)
    assert not (run / "config_changes.jsonl").exists()
    before = (run / "config.yaml").read_text()
    r = subprocess.run([sys.executable, "-m", "sms.train", *base, "optim.lr=1e-3"], capture_output=True,
                       text=True, env={**os.environ, "MUJOCO_GL": "egl"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "optim.lr: 0.0003 -> 0.001" in lines[0] and "resume=force" in lines[0] and "name=" in lines[0]
    assert (run / "config.yaml").read_text() == before and not (run / "config_changes.jsonl").exists()
    main([*base, "collector.total_frames=60"])  # a budget is free to change: continued (and recorded)
    main([*base, "optim.lr=1e-3", "collector.total_frames=80", "resume=force"])
    changes = [json.loads(line) for line in (run / "config_changes.jsonl").read_text().splitlines()]
    assert len(changes) == 2
    assert changes[0]["changed"] == {"collector.total_frames": [40, 60]}
    assert changes[1]["changed"]["optim.lr"] == [3e-4, 1e-3]
    assert changes[1]["changed"]["collector.total_frames"] == [60, 80]
    assert "optim.batch_size" not in changes[1]["changed"] and "resume" not in changes[1]["changed"]
    assert "lr: 0.001" in (run / "config.yaml").read_text()


def test_task_experiment_and_stage_need_no_plus(tmp_path):
    """``task=reach stage=1 experiment=cpu`` is ``+task=reach +stage=1 +experiment=cpu`` (the ``+`` is Hydra's spelling
    for what is not in the defaults), through the real entry point: the stage is checked against that task."""
    from sms.train import normalize_overrides

    assert normalize_overrides(["task=walk", "stage=2", "experiment=cpu", "+task=x", "optim.lr=1", "-m"]) == [
        "+task=walk", "+stage=2", "+experiment=cpu", "+task=x", "optim.lr=1", "-m"]
    r = subprocess.run([sys.executable, "-m", "sms.train", "task=reach", "stage=9", "experiment=cpu"],
                       capture_output=True, text=True, cwd=tmp_path, env={**os.environ, "MUJOCO_GL": "egl"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(lines) == 1 and "stage" in lines[0] and "reach" in lines[0], r.stderr
    assert not any(tmp_path.iterdir())
