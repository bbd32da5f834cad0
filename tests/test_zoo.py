"""The zoo (sms/zoo): every entry loads, is complete, small and matches its hash; a short deterministic
evaluation of each reproduces its manifest; publishing refuses bad runs and names; ``init_from`` starts from
an entry; nothing in an entry or a checkpoint is unpickled as code."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
import torch

from sms import zoo

ENTRIES = zoo.entry_names()
#: the first entries (issue 27): one per task learned on a CPU so far
REQUIRED = ("reach/near", "walk/stand", "walk/initiation", "bike/seated_balance")
TINY = ["collector.init_random_frames=0", "collector.frames_per_batch=20", "optim.batch_size=16",
        "optim.utd_ratio=0.25", "replay_buffer.size=2000", "logger.log_interval=20", "logger.progress_bar=false",
        "checkpoint.interval=1000"]


def _err_line(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and "GLFW" not in ln
            and "warnings.warn" not in ln]


def test_the_zoo_holds_the_first_entries_and_fits_its_size_limits():
    assert set(REQUIRED) <= set(ENTRIES), f"missing: {set(REQUIRED) - set(ENTRIES)}"
    total = sum(zoo.resolve(n).size() for n in ENTRIES)
    assert total <= zoo.MAX_ZOO_BYTES, f"the zoo is {total / 2**20:.1f} MB"


@pytest.mark.parametrize("name", ENTRIES)
def test_entry_loads_its_manifest_is_complete_and_its_weights_match_their_hash(name):
    entry = zoo.resolve(name)
    m = entry.manifest
    assert set(zoo.MANIFEST_KEYS) <= set(m), set(zoo.MANIFEST_KEYS) - set(m)
    assert m["name"] == name and m["task"] == name.split("/")[0]
    assert m["commands"] and all(c.startswith("python -m sms.train ") for c in m["commands"])
    assert m["commits"] and m["hardware"] and m["frames"] > 0 and m["cpu_s"] > 0 and m["wall_s"] > 0
    ev = m["evaluation"]
    assert ev["deterministic"] and ev["episodes"] == len(ev["returns"]) >= 1
    assert abs(sum(ev["returns"]) / len(ev["returns"]) - ev["return"]) < 1e-6
    assert m["lineage"]["frames"] >= m["frames"] and m["lineage"]["cpu_s"] >= m["cpu_s"] - 1e-6
    assert (m["parent"] is None) == (not m["lineage"]["entries"])
    assert zoo.sha256(entry.path / zoo.WEIGHTS) == m["weights_sha256"]
    weights = entry.weights()
    assert all(not torch.is_floating_point(t) or t.dtype == torch.float32 for t in weights["loss"].values())
    cfg = entry.typed_config()
    assert (cfg.task.name, str(cfg.body.name), cfg.seed) == (m["task"], m["body"], m["seed"])
    assert entry.size() <= zoo.MAX_ENTRY_BYTES, f"{name} is {entry.size() / 2**20:.1f} MB"


@pytest.mark.parametrize("name", ENTRIES)
def test_a_deterministic_episode_of_every_entry_reproduces_its_manifest(name):
    """One episode (the manifest's seed, the CPU) returns what the entry was published with, to 1 %: an env
    change that silently breaks a trained policy fails here (an intended one re-publishes the entry)."""
    from sms.evaluate import evaluate, load_entry

    m = zoo.resolve(name).manifest
    _, agent, env = load_entry(name)
    try:
        got = evaluate(agent.actor, env, episodes=1)
    finally:
        env.close()
    want = m["evaluation"]["returns"][0]
    assert abs(got["return"] - want) <= 0.01 * abs(want) + 1e-6, (name, got["return"], want)


@pytest.fixture(scope="module")
def tiny_entry(trained_run, tmp_path_factory):
    """The tiny run published into a zoo of its own: ``(root, entry)``."""
    from sms.zoo.__main__ import publish

    root = tmp_path_factory.mktemp("tiny_zoo")
    publish(trained_run, "tiny", episodes=1, root=root)
    return root, zoo.resolve("reach/tiny", root)


def test_a_changed_weight_file_is_refused_by_its_hash(tmp_path, tiny_entry):
    src = tiny_entry[1]
    root = tmp_path / "zoo"
    shutil.copytree(src.path, root / src.name)
    w = root / src.name / zoo.WEIGHTS
    blob = bytearray(w.read_bytes())
    blob[-100] ^= 0xFF
    w.write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="sha256"):
        zoo.resolve(src.name, root).weights()


class _Payload:
    """A pickled object whose unpickling would run code: it creates ``marker``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.makedirs, (str(self.marker),))


def test_a_pickled_payload_in_an_entry_or_a_checkpoint_is_refused_in_one_line_and_never_runs(
        tmp_path, trained_run, tiny_entry, capsys):
    import sms.evaluate
    from sms.training import latest_checkpoint, write_manifest

    marker = tmp_path / "pwned"
    # an entry whose weights carry the payload (its manifest's hash updated, so only the loader stands between)
    src = tiny_entry[1]
    root = tmp_path / "zoo"
    shutil.copytree(src.path, root / src.name)
    entry = zoo.resolve(src.name, root)
    torch.save({"loss": {}, "grouping": torch.zeros(1), "evil": _Payload(marker)}, entry.path / zoo.WEIGHTS)
    m = entry.manifest
    m["weights_sha256"] = zoo.sha256(entry.path / zoo.WEIGHTS)
    (entry.path / zoo.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(ValueError) as e:
        entry.weights()
    assert "refused" in str(e.value) and "\n" not in str(e.value)
    assert not marker.exists()
    # a run's checkpoint whose state.pt carries it (manifest rewritten to verify): sms.evaluate exits 2, one line
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    ck = latest_checkpoint(run)
    state = torch.load(ck / "state.pt", weights_only=True)
    state["evil"] = _Payload(marker)
    torch.save(state, ck / "state.pt")
    write_manifest(ck)
    capsys.readouterr()
    with pytest.raises(SystemExit) as ex:
        sms.evaluate.main([str(run), "episodes=1", "video=none"])
    assert ex.value.code == 2
    lines = _err_line(capsys)
    assert len(lines) == 1 and "refused" in lines[0] and "pickled" in lines[0], lines
    assert not marker.exists()


# ------------------------------------------------------------------ publish
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A tiny reach run (40 frames, to the update step) with its config.yaml, as ``python -m sms.train`` writes it."""
    from sms.train import main

    run = tmp_path_factory.mktemp("zoo") / "run"
    main(["+task=reach", "+stage=1", f"run_dir={run}", "collector.total_frames=40", *TINY])
    return run


def test_publish_writes_a_complete_entry_refuses_an_existing_name_and_replace_keeps_the_history(
        trained_run, tmp_path, capsys):
    from sms.zoo.__main__ import main

    root = tmp_path / "zoo"
    main(["publish", str(trained_run), "name=tiny", "episodes=2", f"zoo_dir={root}",
          "description=reaches, (a test) [tiny]"])
    entry = zoo.resolve("reach/tiny", root)
    m = entry.manifest
    assert set(zoo.MANIFEST_KEYS) <= set(m) and m["frames"] == 40 and m["updates"] > 0
    assert m["evaluation"]["episodes"] == 2 and len(m["evaluation"]["returns"]) == 2
    assert sum(m["evaluation"]["endings"].values()) == 2  # how each evaluated episode ended
    assert m["parent"] is None and m["history"] == [] and m["description"] == "reaches, (a test) [tiny]"
    assert any("collector.total_frames=40" in c for c in m["commands"])
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["publish", str(trained_run), "name=tiny", f"zoo_dir={root}"])
    assert e.value.code == 2 and "exists" in _err_line(capsys)[0]
    assert zoo.resolve("reach/tiny", root).manifest == m  # untouched
    main(["publish", str(trained_run), "name=tiny", "episodes=1", "replace=true", "why=a test, again",
          f"zoo_dir={root}"])
    m2 = zoo.resolve("reach/tiny", root).manifest
    assert m2["evaluation"]["episodes"] == 1
    assert m2["history"][0]["replaced_because"] == "a test, again"
    assert m2["history"][0]["evaluation"] == m["evaluation"]
    assert sorted(p.name for p in (root / "reach").iterdir()) == ["tiny"]  # no temporary folder left


@pytest.mark.parametrize("case", ["bad_config", "no_checkpoint", "bad_name", "failing_evaluation",
                                  "non_finite_return"])
def test_publish_refuses_in_one_line_and_writes_nothing(case, trained_run, tmp_path, capsys, monkeypatch):
    import sms.evaluate
    from sms.zoo.__main__ import main

    run, name = tmp_path / "run", "ok"
    shutil.copytree(trained_run, run)
    if case == "bad_config":
        (run / "config.yaml").write_text("optim: {utd_ratio: -1}\ntask: {name: reach}\n")
    elif case == "no_checkpoint":
        shutil.rmtree(run / "checkpoints")
    elif case == "bad_name":
        name = "Not/A name"
    elif case == "failing_evaluation":
        def boom(*a, **kw):
            raise RuntimeError("the env fell over")
        monkeypatch.setattr(sms.evaluate, "evaluate", boom)
    else:
        def nan(actor, env, episodes=1, traces=None, **kw):
            traces.extend({"return": float("nan")} for _ in range(episodes))
            return {"return": float("nan"), "success": 0.0, "length": 1.0, "reward_terms": {}}
        monkeypatch.setattr(sms.evaluate, "evaluate", nan)
    root = tmp_path / "zoo"
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["publish", str(run), f"name={name}", "episodes=1", f"zoo_dir={root}"])
    assert e.value.code == 2
    lines = _err_line(capsys)
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert not root.exists() or not any(root.rglob("*.pt")), list(root.rglob("*"))


def test_zoo_list_prints_every_entry_and_a_bad_command_is_one_line(capsys):
    from sms.zoo.__main__ import main

    main(["list"])
    out = capsys.readouterr().out
    main(["list", "markdown=true"])
    md = capsys.readouterr().out.splitlines()
    assert len(md) == len(ENTRIES) + 2 and all(line.startswith("|") for line in md)
    for name in ENTRIES:
        assert f"python -m sms.evaluate zoo={name}" in out
        assert any(f"| {name} |" in line and zoo.resolve(name).manifest["description"] in line for line in md)
    with pytest.raises(SystemExit) as e:
        main(["lsit"])
    assert e.value.code == 2 and "valid choices: list, publish" in _err_line(capsys)[0]
    with pytest.raises(SystemExit) as e:
        main(["list", "--markdown"])
    assert e.value.code == 2 and "not flags: got '--markdown', use markdown=VALUE" in _err_line(capsys)[0]


# ------------------------------------------------------------------ use an entry
def test_evaluate_zoo_runs_the_entry_and_rejects_bad_names_and_mismatches(tmp_path, capsys):
    import sms.evaluate

    name = "reach/near" if "reach/near" in ENTRIES else ENTRIES[0]
    out = tmp_path / "out"
    sms.evaluate.main([f"zoo={name}", "episodes=1", f"out={out}", "video=none"])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["zoo"] == name
    assert abs(metrics["return"] - zoo.resolve(name).manifest["evaluation"]["returns"][0]) < 1e-6 + 0.01 * abs(
        metrics["return"])
    assert metrics["deterministic"] is True
    # deterministic=false samples actions from the policy (seeded: the same episodes again), not its mode
    for run in ("a", "b"):
        sms.evaluate.main([f"zoo={name}", "episodes=1", f"out={tmp_path / run}", "video=none", "deterministic=false"])
    sampled = [json.loads((tmp_path / r / "metrics.json").read_text()) for r in ("a", "b")]
    assert sampled[0]["deterministic"] is False and sampled[0]["return"] == sampled[1]["return"]
    assert sampled[0]["return"] != metrics["return"]
    for argv, needle in ([["zoo=walk/nonesuch"], "valid choices"], [[f"zoo={name}", "deterministic=maybe"], "true or false"], [[f"zoo={name}", "body=myolegs"], "trained on"],
                         [[f"zoo={name}", "run_dir=x"], "not both"], [[f"zoo={name}", "policy=zero", "+task=reach"],
                                                                    "drop one"]):
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            sms.evaluate.main(argv)
        lines = _err_line(capsys)
        assert e.value.code == 2 and len(lines) == 1 and needle in lines[0], (argv, lines)


def test_init_from_an_entry_starts_from_its_networks_reaches_the_update_step_and_records_its_parent(tmp_path):
    """Before any update the new run's policy is the entry's (its first evaluation equals the entry's); then it
    trains (updates > 0) and ``parent.json`` names the entry."""
    from sms.curricula import Curriculum
    from sms.evaluate import build_policy, evaluate
    from sms.train import main
    from sms.training import Trainer

    name = "reach/near" if "reach/near" in ENTRIES else ENTRIES[0]
    entry = zoo.resolve(name)
    m = entry.manifest
    cfg = entry.typed_config()
    cfg.init_from, cfg.run_dir = f"zoo:{name}", str(tmp_path / "first")
    trainer = Trainer(cfg, Curriculum.from_dict(dict(task=cfg.curriculum.task, stages=cfg.curriculum.stages)),
                      tmp_path / "first", stage=m["stage"])
    state = {k: v.detach().clone() for k, v in trainer.agent.loss.state_dict().items()}
    trainer.close()
    _, agent, env = build_policy(cfg, state, m["stage"], m["stage_frames"], "the new run")
    try:
        first = evaluate(agent.actor, env, episodes=1)["return"]
    finally:
        env.close()
    assert abs(first - m["evaluation"]["returns"][0]) <= 1e-6 + 0.01 * abs(first)
    # the command line: the entry's model keys (what differs from the task's defaults), a tiny budget
    from tests.test_reliability import _typed

    run = tmp_path / "run"
    keys = zoo.model_differences(cfg.model, _typed([f"+task={m['task']}", f"body={m['body']}", "run_dir=null"]).model)
    main([f"+task={m['task']}", f"+stage={m['stage']}", f"body={m['body']}", f"init_from=zoo:{name}",
          f"run_dir={run}", "collector.total_frames=40", *TINY, *keys])
    parent = json.loads((run / "parent.json").read_text())
    assert parent["entry"] == name and parent["weights_sha256"] == m["weights_sha256"]
    from sms.training.checkpoint import read_state
    from sms.training import latest_checkpoint

    assert read_state(latest_checkpoint(run))["updates"] > 0


@pytest.mark.parametrize("value,needle", [("zoo:walk/nonesuch", "valid choices"), ("walk/stand", "zoo:"),
                                          ("zoo:walk/stand", "task 'walk'")])
def test_init_from_a_bad_entry_is_one_line_exit_2_and_writes_nothing(value, needle, tmp_path, capsys):
    from sms.train import main

    run = tmp_path / "run"
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["+task=reach", f"init_from={value}", f"run_dir={run}"])
    lines = _err_line(capsys)
    assert e.value.code == 2 and len(lines) == 1 and needle in lines[0], lines
    assert not run.exists()


def test_init_from_an_entry_of_another_body_names_the_body(tmp_path, capsys):
    from sms.train import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["+task=walk", "init_from=zoo:walk/stand", f"run_dir={tmp_path / 'run'}"])  # (walk's body: sms_human)
    lines = _err_line(capsys)
    assert e.value.code == 2 and len(lines) == 1 and "body=myolegs" in lines[0], lines
