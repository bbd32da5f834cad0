"""The ablation route of the issue: ``python -m sms.train -m ... grouping=a,b seed=0,1`` writes a sweep
that ``python -m sms.ablate SWEEP_DIR`` turns into one table row per strategy (mean ± SD over seeds) and a plot."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from sms.train import SUBDIR_MAX, sweep_subdir

#: stage 1 of reach, 60 frames (one finished episode), tiny networks: seconds per run
TINY_SWEEP = [
    "+stage=1",
    "collector.init_random_frames=20",
    "collector.frames_per_batch=20",
    "optim.batch_size=16",
    "optim.utd_ratio=0.25",
    "replay_buffer.size=500",
    "logger.log_interval=20",
    "logger.progress_bar=false",
    "model.actor.trunk_size=32",
    "model.critic.hidden_sizes=[32,32]",
    "model.encoder.hidden_sizes=[16]",
    "model.encoder.out_features=8",
    "curriculum.stages.0.advance.frames=60",
]


def test_sweep_subdir_is_short_unique_stable_and_leaves_out_stage_and_name():
    assert sweep_subdir(["+task=reach", "grouping=dynsyn", "seed=1", "+stage=2", "name=x"], ["stage", "name"]) == \
        "grouping=dynsyn,seed=1,task=reach"
    long = ["+task=reach", "grouping=none", "seed=0", *TINY_SWEEP]
    a = sweep_subdir(long, ["stage", "name"])
    assert a.startswith("grouping=none,seed=0,task=reach~") and len(a) <= SUBDIR_MAX + 9
    assert sweep_subdir(list(reversed(long)), ["stage", "name"]) == a  # same command again: same directory
    assert sweep_subdir([*long, "optim.lr=0.001"], ["stage", "name"]) != a  # other settings: another one
    path = sweep_subdir(["grouping=file", "grouping.file=/tmp/g.yaml", "seed=0"])
    assert "/" not in path and path.startswith("grouping.file=_tmp_g.yaml,grouping=file,seed=0~")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("multirun")
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1", HYDRA_FULL_ERROR="1")
    res = subprocess.run([sys.executable, "-m", "sms.train", "-m", "+task=reach", "grouping=none,anatomical",
                          "seed=0,1", "name=abl", *TINY_SWEEP], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return cwd, res


def _final_return(run_dir) -> float:
    rows = [r for r in json.loads((run_dir / "history.json").read_text()) if r.get("episode_return") is not None]
    return rows[-1]["episode_return"]


def test_multirun_sweep_reads_into_one_row_per_strategy_and_a_plot(sweep, capsys):
    from sms import ablate

    cwd, res = sweep
    root = cwd / "multirun" / "reach" / "abl"
    assert f"sweep written to multirun/reach/abl (4 runs); table and plot: python -m sms.ablate " \
           f"multirun/reach/abl" in res.stdout
    runs = sorted(p for p in root.iterdir() if (p / "history.json").is_file())
    configs = [yaml.safe_load((p / "config.yaml").read_text()) for p in runs]
    assert sorted((c["grouping"]["name"], c["seed"]) for c in configs) == \
        [("anatomical", 0), ("anatomical", 1), ("none", 0), ("none", 1)]
    assert all(str(p) == c["run_dir"] for p, c in zip(runs, configs))  # each run wrote into its own directory
    returns = {(c["grouping"]["name"], c["seed"]): _final_return(p) for p, c in zip(runs, configs)}
    assert returns[("none", 0)] != returns[("none", 1)]  # the seed changes the run

    result = ablate.main([str(root)])
    rows = {r["strategy"]: r for r in result["rows"]}
    assert list(rows) == ["none", "anatomical"] and result["runs"] == 4 and not result["duplicates"]
    for strategy, row in rows.items():
        values = [returns[(strategy, 0)], returns[(strategy, 1)]]
        assert row["seeds"] == 2 and row["frames"] == 60
        assert row["final_return"] == pytest.approx((np.mean(values), np.std(values, ddof=1)))
    assert rows["none"]["K"] == "63" and 1 <= int(rows["anatomical"]["K"]) < 63
    md = (root / "ablation.md").read_text()
    assert md.count("\n") == 4 and "| none | 63 | 2 | 60 |" in md and "±" in md
    assert (root / "ablation.png").stat().st_size > 10_000
    assert "table: " in capsys.readouterr().out

    # rows come from each run's config.yaml, not from directory names
    for i, p in enumerate(runs):
        p.rename(root / f"run{i}")
    renamed = ablate.main([str(root), f"out={cwd / 'renamed'}"])
    assert [(r["strategy"], r["seeds"], r["final_return"]) for r in renamed["rows"]] == \
        [(r["strategy"], r["seeds"], r["final_return"]) for r in result["rows"]]


@pytest.mark.parametrize("make,needle", [
    (lambda d: d / "nope", "sweep directory"),
    (lambda d: d, "no run directories (config.yaml + history.json) below"),
    (lambda d: (d / "f.txt").write_text("x") and d / "f.txt", "is not a directory"),
])
def test_ablate_cli_bad_input_one_line_exit_2(tmp_path, make, needle):
    res = subprocess.run([sys.executable, "-m", "sms.ablate", str(make(tmp_path))], capture_output=True, text=True,
                         env=dict(os.environ, MUJOCO_GL="egl"), timeout=120)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "Warning" not in ln]
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr
    assert not list(tmp_path.glob("ablation*"))


def test_notebook_shows_groups_and_the_ablation_of_the_sweep(sweep, tmp_path, run_notebook):
    cwd, _ = sweep
    root = cwd / "multirun" / "reach" / "abl"
    nb = run_notebook("grouping", {
        "SMS_SWEEP_DIR": str(root), "SMS_OUT": str(tmp_path / "nb"), "SMS_BODY": "myoarm_r", "SMS_GROUPING": "dynsyn",
        "SMS_K": "8", "SMS_GROUPING_ARGS": "grouping.params.frames=300 grouping.params.window=50 grouping.params.seeds=2",
        "SMS_CACHE_DIR": str(tmp_path / "cache")})
    shown = json.loads((tmp_path / "nb" / "grouping_notebook.json").read_text())
    assert shown["k"] == 8 and len(shown["sizes"]) == 8 and sum(shown["sizes"]) == 63
    assert sorted(u for units in shown["groups"].values() for u in units) == sorted(
        yaml.safe_load((tmp_path / "nb" / "grouping" / "grouping.yaml").read_text()))
    assert [r["strategy"] for r in shown["table"]] == ["none", "anatomical"]
    assert all(r["seeds"] == 2 for r in shown["table"]) and shown["sweep"] == str(root)
    for name, path in shown["figures"].items():
        assert os.path.getsize(path) > 10_000, name
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) == 4  # group sizes, body, similarity, learning curves
    tables = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "text/markdown" in o.get("data", {})]
    assert len(tables) == 1 and "| anatomical |" in tables[0]["data"]["text/markdown"]
    assert (tmp_path / "nb" / "ablation" / "ablation.md").read_text().count("| none | 63 | 2 |") == 1
