"""The tutorials in docs/tutorials/ run as written: their code blocks are executed in a copy of the package.

Block conventions (the fence's info string):

* ``python file=PATH`` / ``yaml file=PATH``: create PATH (relative to the repository root) with the block;
* ``python append=PATH``: append the block to the existing PATH;
* ``python``: run the block as a script; ``bash``: run each command line (``.venv/bin/python`` is this
  interpreter); ``bash skip``, ``text`` and others: shown, not run.

Each tutorial works on its own copy of ``sms/`` (put first on ``PYTHONPATH``), so the repository and
the other tests never see the tutorial's task, sense, grouping or encoder.  After running a tutorial
the test checks the effect the tutorial claims, and the file count it states.
"""
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TUTORIALS = ROOT / "docs" / "tutorials"
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```", re.S | re.M)


def blocks(page: Path) -> list[tuple[str, str]]:
    """(info string, body) of every fenced block of ``page``, in order."""
    return [(m.group(1).strip(), m.group(2)) for m in FENCE.finditer(page.read_text())]


def stated_files(page: Path) -> tuple[int, int]:
    """The ``**Files: N new, M edited**`` line of a tutorial."""
    words = {"no": 0, "one": 1, "two": 2, "three": 3, "four": 4}
    m = re.search(r"\*\*Files: (\w+) new, (\w+) edited", page.read_text())
    assert m, f"{page.name} must say how many files it touches"
    return tuple(int(words.get(g, g)) for g in m.groups())


def run_tutorial(name: str, tmp_path: Path) -> tuple[Path, list[str]]:
    """Execute ``docs/tutorials/<name>.md`` in a copy of the package; returns (the copy, outputs of the runs)."""
    page = TUTORIALS / f"{name}.md"
    repo = tmp_path / "repo"
    shutil.copytree(ROOT / "sms", repo / "sms", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = dict(os.environ, PYTHONPATH=str(repo), MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    outputs, new, edited = [], set(), set()
    for info, body in blocks(page):
        words = info.split()
        lang, opts = (words[0] if words else ""), dict(w.split("=", 1) for w in words[1:] if "=" in w)
        if "file" in opts:
            target = repo / opts["file"]
            assert not target.exists(), f"{opts['file']} exists already: use append="
            target.write_text(body)
            new.add(opts["file"])
        elif "append" in opts:
            target = repo / opts["append"]
            assert target.is_file(), f"{opts['append']} is not a file of the package"
            target.write_text(target.read_text() + "\n" + body)
            edited.add(opts["append"])
        elif lang == "python" and len(words) == 1:
            script = tmp_path / f"block{len(outputs)}.py"
            script.write_text("import torch\ntorch.set_num_threads(1)\n" + body)
            res = subprocess.run([sys.executable, str(script)], cwd=repo, env=env, capture_output=True,
                                 text=True, timeout=600)
            assert res.returncode == 0, f"{name}: python block failed:\n{res.stderr[-3000:]}"
            outputs.append(res.stdout)
        elif lang == "bash" and len(words) == 1:
            for line in body.splitlines():
                line = line.split("  #")[0].strip()
                if not line or line.startswith("#"):
                    continue
                assert line.startswith(".venv/bin/python "), line
                args = line.split()[1:]
                res = subprocess.run([sys.executable, *args], cwd=repo, env=env, capture_output=True, text=True,
                                     timeout=600)
                assert res.returncode == 0, f"{name}: {line}\n{res.stderr[-3000:]}"
                outputs.append(res.stdout)
    assert stated_files(page) == (len(new), len(edited)), (sorted(new), sorted(edited))
    return repo, outputs


def test_every_tutorial_is_tested_and_linked_from_the_readme():
    pages = sorted(p.stem for p in TUTORIALS.glob("*.md"))
    assert pages == sorted(TESTED)
    readme = (ROOT / "README.md").read_text()
    for page in pages:
        assert f"docs/tutorials/{page}.md" in readme, page


def test_new_task_trains_to_the_update_step(tmp_path):
    repo, outputs = run_tutorial("new_task", tmp_path)
    assert "'goal': 0.06" in outputs[0]
    run = repo / "runs" / "lift" / "smoke"
    history = json.loads((run / "history.json").read_text())
    assert history[-1]["updates"] > 0 and history[-1]["frames"] == 120
    assert (run / "learning_curve.png").is_file()
    assert not (ROOT / "sms" / "envs" / "tasks" / "lift.py").exists()  # the repository is untouched


def test_new_sense_appears_in_the_observation_spec(tmp_path):
    repo, outputs = run_tutorial("new_sense", tmp_path)
    described = json.loads(outputs[0].strip().splitlines()[-1])
    assert described["senses"]["muscle_excitation"] == {"group": "muscles", "shape": [63]}
    assert "observation spec: muscle_excitation (63,)" in outputs[1]
    assert "actor encodes muscle_excitation: 63 -> " in outputs[1]


def test_new_grouping_has_the_stated_k_and_partition(tmp_path):
    repo, outputs = run_tutorial("new_grouping", tmp_path)
    assert "63 units in 4 groups; sizes: min 15, median 16, max 16" in outputs[0]
    out = repo / "runs" / "groupings" / "myoarm_r_blocks"
    import yaml

    mapping = yaml.safe_load((out / "grouping.yaml").read_text())
    groups = list(dict.fromkeys(mapping.values()))
    assert groups == ["block0", "block1", "block2", "block3"]
    names = list(mapping)
    assert [mapping[n] for n in names[:16]] == ["block0"] * 16 and mapping[names[-1]] == "block3"
    assert names[0] == "DELT1" and (out / "body.png").is_file()
    assert "group head: K = 4, unit head: N = 63" in outputs[-1]


def test_swapped_visual_encoder_feeds_its_feature_size_to_the_actor(tmp_path):
    repo, outputs = run_tutorial("swap_visual_encoder", tmp_path)
    text = "\n".join(outputs)
    assert "vision_left_features: 512 features -> actor encoder Linear(512, " in text  # resnet18
    assert "vision_left_features: 48 features -> actor encoder Linear(48, " in text  # the tutorial's own CNN


TESTED = ["new_task", "new_sense", "new_grouping", "swap_visual_encoder"]
