"""logger=csv|tensorboard|wandb: each writes the scalars the trainer logs, the same for every backend.

TensorBoard and wandb are optional extras (``pip install '.[tensorboard]'``, ``'.[wandb]'``;
``scripts/setup.sh`` installs both, so CI runs these tests); without one its test is skipped.
wandb runs in offline mode: its run stays on disk and nothing is sent anywhere.
"""
import json
import math
import struct
from collections import defaultdict
from pathlib import Path

import pytest

TINY = ["collector.init_random_frames=40", "collector.frames_per_batch=20", "optim.batch_size=16",
        "optim.utd_ratio=0.25", "replay_buffer.size=2000", "logger.progress_bar=false", "logger.log_interval=20",
        "checkpoint.save_buffer=false", "curriculum.stages.0.advance.frames=80", "model.actor.trunk_size=32",
        "model.critic.hidden_sizes=[32,32]", "model.encoder.hidden_sizes=[16]", "model.encoder.out_features=8",
        "model.encoder.calibration_frames=20"]


def _train(run_dir: Path, backend: str, *extra):
    import torch
    from hydra import compose, initialize_config_module

    from sms.config import register_configs, to_typed, validate
    from sms.curricula import Curriculum
    from sms.training import Trainer

    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        typed = to_typed(compose("config", overrides=["+task=reach", f"run_dir={run_dir}", f"logger={backend}",
                                                       *TINY, *extra]))
    validate(typed)
    cur = Curriculum.from_dict(dict(task=typed.curriculum.task, stages=typed.curriculum.stages))
    tr = Trainer(typed, cur, run_dir, stage=1)
    try:
        assert tr.run()["stage1"]["updates"] > 0
    finally:
        tr.close()
        torch.set_num_threads(1)
    return tr


def _num(x: float, approx: bool = False):
    """A logged value for comparison: NaN (e.g. the unit head's entropy while A = 0) equals NaN; the event
    files of TensorBoard and wandb store float32."""
    x = float(x)
    return "nan" if math.isnan(x) else pytest.approx(x, rel=1e-6) if approx else x


def _history(tr) -> dict[str, dict[int, float]]:
    """What the trainer handed its logger: name -> {frames: value}."""
    out: dict[str, dict[int, float]] = defaultdict(dict)
    for row in tr.history:
        for k, v in row.items():
            out[k][int(row["frames"])] = _num(v)
    return dict(out)


def _csv(run_dir: Path) -> dict[str, dict[int, float]]:
    root = run_dir / "logs" / "train" / "scalars"
    out = {}
    for f in root.rglob("*.csv"):
        rows = [line.split(",") for line in f.read_text().splitlines() if line.strip()]
        out[str(f.relative_to(root))[:-4]] = {int(float(s)): _num(v) for s, v in rows}
    return out


@pytest.fixture(scope="module")
def csv_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("csv") / "run"
    tr = _train(run, "csv")
    return _csv(run), _history(tr)


def _same_as_csv(written, history, csv):
    assert written == history  # every scalar at every step, as the trainer logged it
    assert set(written) == set(csv) and len(written) > 10  # the CSV logger's scalars, no more, no fewer
    assert {k: v for k, v in written.items() if k != "fps"} == {k: v for k, v in csv.items() if k != "fps"}, \
        "the same seed and config: the same values (fps is a timing)"


def test_csv_logger_writes_what_the_trainer_logs(csv_run):
    csv, history = csv_run
    assert csv == history
    assert {"frames", "updates", "fps", "loss_qvalue", "episode_return", "reward_terms/distance"} <= set(csv)


def test_tensorboard_logger_writes_the_csv_loggers_scalars(tmp_path, csv_run):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tr = _train(tmp_path / "run", "tensorboard")
    acc = EventAccumulator(str(tmp_path / "run" / "logs" / "train"), size_guidance={"scalars": 0})
    acc.Reload()
    written = {tag: {e.step: _num(e.value, approx=True) for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}
    _same_as_csv(written, _history(tr), csv_run[0])


def _wandb_records(path: Path):
    """The records of a ``.wandb`` file (a LevelDB-style log: 32 KiB blocks of checksum, length, type, data)."""
    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:7]
    block, pos, buf = 32768, 7, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7]) if left >= 7 else (0, 0, 0)
        if kind == 0:  # the zero padding at the end of a block
            pos += left
            continue
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        buf = chunk if kind in (1, 2) else buf + chunk  # 1 full, 2 first, 3 middle, 4 last
        if kind in (1, 4):
            yield buf


def _wandb_scalars(run_file: Path) -> dict[str, dict[int, float]]:
    from wandb.proto import wandb_internal_pb2 as pb

    out: dict[str, dict[int, float]] = defaultdict(dict)
    for raw in _wandb_records(run_file):
        record = pb.Record()
        record.ParseFromString(raw)
        if record.WhichOneof("record_type") != "history":
            continue
        row = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
        for key, value in row.items():
            if key.startswith("_") or key == "step" or key.endswith("/step"):
                continue
            step = row[f"{key.rpartition('/')[0]}/step" if "/" in key else "step"]  # (TorchRL's step key per group)
            out[key][int(step)] = _num(float("nan") if value in ("NaN", None) else value, approx=True)
    return dict(out)


def _wait_for_exit_record(run_file: Path, timeout: float = 60.0) -> None:
    """wandb's service process writes the ``.wandb`` file; ``finish()`` can return before it has written the
    last rows (CI once read a file without the last step). Its ``exit`` record comes last: wait for it."""
    import time

    from wandb.proto import wandb_internal_pb2 as pb

    deadline = time.monotonic() + timeout
    while True:
        kinds = []
        try:
            for raw in _wandb_records(run_file):
                record = pb.Record()
                record.ParseFromString(raw)
                kinds.append(record.WhichOneof("record_type"))
        except Exception:  # a record still being written
            kinds.append("partial")
        if "exit" in kinds:
            return
        assert time.monotonic() < deadline, f"no exit record in {run_file} after {timeout} s: {kinds[-5:]}"
        time.sleep(0.2)


def test_wandb_logger_offline_writes_the_csv_loggers_scalars(tmp_path, csv_run, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")  # nothing leaves this machine
    monkeypatch.setenv("WANDB_SILENT", "true")
    tr = _train(tmp_path / "run", "wandb", "logger.offline=true")
    runs = list((tmp_path / "run" / "logs" / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 1, runs
    _wait_for_exit_record(runs[0])
    _same_as_csv(_wandb_scalars(runs[0]), _history(tr), csv_run[0])


def test_a_missing_logger_package_is_one_line_exit_2(capsys, monkeypatch, tmp_path):
    import importlib.util

    import sms.train
    from hydra.core.global_hydra import GlobalHydra

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    monkeypatch.chdir(tmp_path)
    try:
        with pytest.raises(SystemExit) as info:
            sms.train.main(["+task=reach", "logger=wandb", f"run_dir={tmp_path / 'run'}"])
    finally:
        GlobalHydra.instance().clear()
    lines = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(lines) == 1
    assert "logger.backend must be csv, or wandb once its package is installed" in lines[0]
    assert not (tmp_path / "run").exists()
