"""The README's promises: its pictures are rendered by the project, and a new user gets from a tiny
`reach` training to evaluation figures and a video with the commands the README lists."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")

#: the README's walkthrough training, shrunk to seconds (same command, smaller numbers)
TINY = ["collector.init_random_frames=60", "collector.frames_per_batch=20", "optim.batch_size=16",
        "replay_buffer.size=5000", "logger.progress_bar=false", "model.encoder.calibration_frames=100",
        "curriculum.stages.0.advance.frames=120"]


def _run(args, cwd, timeout=600):
    return subprocess.run([sys.executable, *args], cwd=cwd, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


def test_render_figures_writes_a_picture_of_the_reach_task(tmp_path):
    res = _run([str(ROOT / "scripts" / "render_figures.py"), "--out", str(tmp_path), "--only", "reach",
                "--size", "160x120"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    import imageio.v3 as iio

    image = iio.imread(tmp_path / "task_reach.png")
    assert image.shape[:2] == (120, 160)
    assert image[..., :3].astype(float).var() > 100.0, "the picture is blank"
    assert not (tmp_path / "body.png").exists()  # only what was asked for


def test_render_figures_rejects_an_unknown_picture(tmp_path):
    res = _run([str(ROOT / "scripts" / "render_figures.py"), "--out", str(tmp_path / "f"), "--only", "swim"],
               cwd=tmp_path)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "swim" in lines[0] and "reach" in lines[0]
    assert not (tmp_path / "f").exists()


def test_readme_pictures_exist_and_are_small():
    readme = (ROOT / "README.md").read_text()
    for name in ("body", "task_reach", "task_walk", "task_manip", "task_bike"):
        path = ROOT / "docs" / "figures" / f"{name}.png"
        assert f"docs/figures/{name}.png" in readme, name
        assert 10_000 < path.stat().st_size < 300_000, name


def test_from_nothing_to_a_trained_reach_policy_its_figures_and_video(tmp_path):
    """The walkthrough's commands: train reach (tiny budget), then `python -m sms.evaluate RUN_DIR`."""
    res = _run(["-m", "sms.train", "+task=reach", "+stage=1", "name=walkthrough", *TINY], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    run = tmp_path / "runs" / "reach" / "walkthrough"
    hist = json.loads((run / "history.json").read_text())
    assert hist[-1]["updates"] > 0  # it trained, not only collected
    assert (run / "learning_curve.png").stat().st_size > 1000

    from sms.evaluate import main

    main([str(run), "episodes=1"])
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["episodes"] == 1 and metrics["length"] == 50 and 0.0 <= metrics["success"] <= 1.0
    assert set(metrics["reward_terms"]) == {"distance", "effort", "bonus"}
    import imageio.v3 as iio

    figure = iio.imread(run / "episodes.png")
    assert figure[..., :3].astype(float).var() > 100.0 and Path(metrics["figure"]) == run / "episodes.png"
    video = run / "episode.mp4"
    assert Path(metrics["video"]) == video and video.stat().st_size > 10_000
    import cv2

    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert frames == 50 and ok and np.asarray(frame).std() > 5.0  # one episode of 50 control steps, not blank
