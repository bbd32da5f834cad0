"""Fuzzing (hypothesis) of what a user hands `sms`: config overrides and the file loaders.

* ``python -m sms.train`` with generated ``key=value`` overrides (the config's own keys,
  group options, malformed keys; numbers, NaN, YAML fragments, random text): the command
  either validates or exits 2 with one line on stderr -- never another exception, never a
  traceback -- and writes nothing.  (The run itself is replaced by a no-op: the check is what
  is fuzzed.)
* the loaders of grouping files, joint-angle CSVs, DeepMimic clips, reference ``.npz``
  files, body XML and checkpoints, fed random bytes, random text and truncated or mutated
  valid files: each returns, or raises its one documented error type.

Small ``max_examples`` (``SMS_FUZZ_EXAMPLES``, default 40) and no deadline: the whole file runs in
well under a minute.
"""
import dataclasses
import io
import itertools
import json
import os
import sys
import typing
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

#: examples per test (SMS_FUZZ_EXAMPLES=500 for a longer hunt)
FUZZ = settings(max_examples=int(os.environ.get("SMS_FUZZ_EXAMPLES", 40)), deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


# ================================================================ overrides
def _config_keys() -> list[str]:
    """Every dotted key of the typed config (``optim.batch_size``, ``model.actor.trunk_size``, ...)."""
    from sms.config import TrainConfig

    keys = []

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            t = hints[f.name]
            if dataclasses.is_dataclass(t):
                walk(t, f"{prefix}{f.name}.")
            else:
                keys.append(f"{prefix}{f.name}")

    walk(TrainConfig, "")
    return keys


KEYS = _config_keys()
GROUPS = ["task", "body", "grouping", "curriculum", "logger", "model/actor", "model/critic", "model/encoder"]
OPTIONS = ["reach", "walk", "manip", "bike", "myoarm_r", "myolegs", "anatomical", "none", "dynsyn", "csv", "mlp",
           "hierarchical", "flat", "twin_q", "nope"]
WEIRD = ["", "null", "~", "[", "]", "{", "{a:", "[1,2]", "{}", "${x}", "${oc.env:HOME}", "'", '"', "nan", "inf",
         "-inf", "1e999", "-0", "0x10", "true", "True", "a,b", "=", "==", "\\", "../..", "/dev/null", "\t", "1_000",
         "${hydra:runtime.cwd}", "[{name: a", "{stage: 9}", "é", "\x7f"]

values = st.one_of(
    st.integers(min_value=-10**20, max_value=10**20).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(WEIRD + OPTIONS),
    st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12),  # (argv cannot hold NUL)
)
keys = st.one_of(
    st.sampled_from(KEYS),
    st.sampled_from(GROUPS),
    st.sampled_from(["stage", "curriculum.stages.0.advance.frames", "curriculum.stages.1.name", "task.options.x",
                     "body.senses.joint_pos.delay", "optim", "model", "bogus", "optim.bogus", "a.b.c", "", "."]),
    st.text(st.characters(min_codepoint=33, max_codepoint=126, exclude_characters="=-"), min_size=1, max_size=8),
)
fuzzed = st.tuples(st.sampled_from(["", "", "+", "++", "~"]), keys, values).map(lambda t: f"{t[0]}{t[1]}={t[2]}")
#: overrides that are valid on their own (so that combinations validate too, and the checks after them run)
GOOD = ["seed=3", "optim.batch_size=64", "optim.lr=1e-3", "body=myolegs", "grouping=none", "logger.progress_bar=false",
        "task.time_limit=0.5", "collector.total_frames=100", "model/encoder=mlp", "+stage=2", "env.num_envs=2",
        "model.actor.trunk_size=32", "replay_buffer.size=5000", "checkpoint.keep=3", "name=x"]
override = st.one_of(fuzzed, st.sampled_from(GOOD))


@FUZZ
@given(args=st.lists(override, min_size=1, max_size=3), with_task=st.booleans())
def test_fuzzed_overrides_validate_or_exit_2_with_one_line_and_write_nothing(args, with_task, capsys, tmp_path,
                                                                            monkeypatch):
    import hydra
    from hydra.core.global_hydra import GlobalHydra

    import sms.train

    cwd = tmp_path / "cwd"
    cwd.mkdir(exist_ok=True)
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["sms.train"])
    ran = []
    # the run itself is not fuzzed: hydra.main gets a no-op (every check before it is what main does)
    monkeypatch.setattr(hydra, "main", lambda **kw: (lambda f: (lambda: ran.append(f))))
    argv = (["+task=reach"] if with_task else []) + args + [f"run_dir={tmp_path / 'run'}"]
    before = set(tmp_path.rglob("*"))
    try:
        sms.train.main(argv)
        code = None
    except SystemExit as e:
        code = e.code
    finally:
        GlobalHydra.instance().clear()
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    event("validated" if code is None else "rejected")
    if code is None:
        assert ran and not lines, (argv, out.err)
    else:
        assert code == 2, (argv, code, out.err)
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, out.err)
        assert "Traceback" not in out.err
    assert set(tmp_path.rglob("*")) == before, argv  # nothing written: no run directory


# ====================================================== sms.evaluate arguments
EVAL_VALUES = {
    "episodes": ["1", "3", "0", "-2", "many", "1.5", ""],
    "stage": ["1", "2", "3", "9", "0", "-1", "x", ""],
    "video": ["none", "NONE", "v.mp4", "v.gif", "v.GIF", "v.tif", "v", ".mp4", "", "sub/v.mp4", "none.avi"],
    "out": ["o", "sub/o", "", "file.txt"],
    "threads": ["1", "2", "0", "x"],
    "policy": ["trained", "reference", "dance", ""],
    "task": ["walk", "reach", "bike", "nope", ""],
    "run_dir": ["RUN", "missing", ""],
    "task.options.cadence_scale": ["1.22", "[", "x"],
    "zoo": ["reach/near", "walk/nope", "reach", ""],
    "deterministic": ["true", "false", "FALSE", "maybe", ""],
}
eval_value = st.one_of(st.sampled_from(WEIRD), st.text(st.characters(codec="utf-8", exclude_characters="\x00"),
                                                        max_size=8))
eval_override = st.one_of(
    st.sampled_from(sorted(EVAL_VALUES)).flatmap(lambda k: st.tuples(st.just(k), st.sampled_from(EVAL_VALUES[k]))),
    st.tuples(st.sampled_from([*EVAL_VALUES, "bogus", "+", "run_dir.x"]), eval_value),
).map(lambda kv: f"{kv[0]}={kv[1]}")


@pytest.fixture(scope="module")
def eval_run_dir(tmp_path_factory):
    """A run directory as far as the argument checks read it: the resolved config of a reach run."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from sms.config import register_configs

    run = tmp_path_factory.mktemp("eval") / "RUN"
    run.mkdir()
    register_configs()
    with initialize_config_module("sms.conf", version_base=None):
        cfg = compose("config", overrides=["+task=reach", f"run_dir={run}"])
    OmegaConf.save(cfg, run / "config.yaml")
    return run


@FUZZ
@given(args=st.lists(eval_override, min_size=1, max_size=4),
       head=st.sampled_from([[], ["RUN"], ["+task=walk", "policy=reference"], ["run_dir=RUN", "task=reach"]]))
def test_fuzzed_evaluate_arguments_run_or_exit_2_with_one_line_and_write_nothing(args, head, eval_run_dir, capsys,
                                                                               monkeypatch):
    """``python -m sms.evaluate`` on both paths (trained, reference): every argument is checked before any
    work; what passes runs (here a no-op in place of the evaluation), anything else is one line and exit 2."""
    import sms.evaluate
    import sms.evaluation.replay

    monkeypatch.chdir(eval_run_dir.parent)  # (RUN, and relative out/video paths, live here)
    ran = []
    monkeypatch.setattr(sms.evaluate, "run_trained", lambda req: ran.append(req) or {})
    monkeypatch.setattr(sms.evaluate, "write_metrics", lambda result, out: None)
    monkeypatch.setattr(sms.evaluation.replay, "main_reference", lambda *a, **kw: ran.append((a, kw)))
    (eval_run_dir.parent / "file.txt").write_text("not a directory")
    argv = head + args
    before = set(eval_run_dir.parent.rglob("*"))
    try:
        sms.evaluate.main(argv)
        code = None
    except SystemExit as e:
        code = e.code
    finally:
        torch_threads_back()
    out = capsys.readouterr()
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    event("ran" if code is None else "rejected")
    if code is None:
        assert len(ran) == 1 and not lines, (argv, out.err)
        # what runs is what was asked, with the same meaning on both paths: video=none is no video, else a path
        got = ran[0].video if isinstance(ran[0], sms.evaluate.Request) else ran[0][1]["video"]
        video = next((a.split("=", 1)[1] for a in reversed(argv) if a.startswith("video=")), None)
        assert (got is None) == (video is not None and video.strip().lower() == "none"), argv
        assert got is None or got.suffix.lower() in (".mp4", ".gif"), argv
    else:
        assert code == 2, (argv, code, out.err)
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, out.err)
        assert "Traceback" not in out.err
    assert set(eval_run_dir.parent.rglob("*")) == before, argv  # nothing written


def torch_threads_back():
    import torch

    torch.set_num_threads(1)


# ================================================================== loaders
def _mutations(valid: bytes):
    """Random bytes, random text, and the valid file truncated, with bytes flipped, or spliced with text."""
    return st.one_of(
        st.just(valid),
        st.binary(max_size=300),
        st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass")),
        st.integers(0, len(valid)).map(lambda n: valid[:n]),
        st.tuples(st.integers(0, max(0, len(valid) - 1)), st.integers(1, 255)).map(
            lambda t: valid[:t[0]] + bytes([valid[t[0]] ^ t[1]]) + valid[t[0] + 1:] if valid else b""),
        st.tuples(st.integers(0, len(valid)), st.sampled_from([b"-", b"nan", b"1e999", b"[", b"}", b",", b"\x00",
                                                               b'"', b"99999999999999999999999", b"null", b"\xff",
                                                               b"1" + b"0" * 400, b"[" * 5000, b"{" * 5000])).map(
            lambda t: valid[:t[0]] + t[1] + valid[t[0]:]),
    )


MUSCLES = ["m_a", "m_b", "m_c"]
GROUPING_YAML = b"m_a: flexors\nm_b: flexors\nm_c: extensors\n"
GROUPING_JSON = json.dumps({"m_a": "g1", "m_b": "g2", "m_c": "g1"}).encode()


@FUZZ
@given(case=st.one_of(_mutations(GROUPING_YAML).map(lambda b: (".yaml", b)),
                      _mutations(GROUPING_JSON).map(lambda b: (".json", b))))
@example(case=(".yaml", b"\x00"))  # (was a yaml ReaderError, not the ValueError the loader promises)
@example(case=(".json", b"[" * 5000))  # (was a RecursionError)
def test_fuzzed_grouping_file_loads_or_raises_value_error(case, tmp_path):
    from sms.modules.grouping import load_grouping_file

    suffix, data = case
    path = tmp_path / f"groups{suffix}"
    path.write_bytes(data)
    try:
        g = load_grouping_file(path, MUSCLES)
    except ValueError as e:
        event("rejected")
        assert str(path) in str(e), e  # the message names the file
    else:
        event("loaded")
        assert list(g.unit_names) == MUSCLES


JOINTS = ["hip_flexion_r", "knee_angle_r", "ankle_angle_r"]
CSV = b"hip_flexion_r,knee_angle_r,ankle_angle_r\n0.1,0.2,0.3\n0.2,0.1,0.0\n0.3,0.0,-0.1\n"


@FUZZ
@given(data=_mutations(CSV), fps=st.sampled_from([100.0, 0.0, -1.0, float("nan"), float("inf")]))
def test_fuzzed_joint_csv_loads_or_raises_reference_error(data, fps, tmp_path):
    from sms.envs.reference import ReferenceError
    from sms.envs.reference.joint_csv import load_joint_csv

    path = tmp_path / "angles.csv"
    path.write_bytes(data)
    try:
        ref = load_joint_csv(path, fps=fps, joint_names=JOINTS)
    except ReferenceError as e:
        event("rejected")
        assert str(path) in str(e), e
    else:
        event("loaded")
        assert ref.qpos.shape[1] == len(JOINTS) and np.isfinite(ref.qpos).all()


def _deepmimic_clip() -> bytes:
    from sms.envs.reference.deepmimic import FRAME_SIZE, LAYOUT

    frame = [0.0333] + [0.0] * (FRAME_SIZE - 1)
    frame[2] = 0.9
    for i0, n in LAYOUT.values():
        if n == 4:
            frame[i0] = 1.0  # identity rotations
    return json.dumps({"Loop": "wrap", "Frames": [frame, frame, frame]}).encode()


CLIP = _deepmimic_clip()


@FUZZ
@given(blob=_mutations(CLIP))
@example(blob=CLIP.replace(b"0.9", b"1" + b"0" * 400, 1))  # an integer beyond float range (was an OverflowError)
@example(blob=b"[" * 5000)  # (was a RecursionError)
def test_fuzzed_deepmimic_clip_loads_or_raises_reference_error(blob, tmp_path):
    from sms.envs.reference import ReferenceError
    from sms.envs.reference.deepmimic import load_clip

    path = tmp_path / "clip.txt"
    path.write_bytes(blob)
    try:
        clip = load_clip(path)
    except ReferenceError as e:
        event("rejected")
        assert str(path) in str(e), e
    else:
        event("loaded")
        assert clip.dt > 0 and np.isfinite(clip.root_pos).all()


def _reference_npz(tmp_path: Path) -> bytes:
    from sms.envs.reference import load_reference

    ref = load_reference()  # the packaged walking clip, cut short
    path = tmp_path / "small.npz"
    short = dataclasses.replace(ref, qpos=ref.qpos[:3], root_pos=ref.root_pos[:3], root_quat=ref.root_quat[:3],
                                keypoints=ref.keypoints[:3])
    short.save(path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def reference_npz(tmp_path_factory):
    return _reference_npz(tmp_path_factory.mktemp("ref"))


@FUZZ
@given(data=st.data())
def test_fuzzed_reference_npz_loads_or_raises_reference_error(data, reference_npz, tmp_path):
    from sms.envs.reference import ReferenceError, load_reference

    blob = data.draw(_mutations(reference_npz))
    path = tmp_path / "ref.npz"
    path.write_bytes(blob)
    try:
        ref = load_reference(path)
    except ReferenceError as e:
        event("rejected")
        assert str(path) in str(e), e
    else:
        event("loaded")
        assert ref.qpos.shape[0] >= 2 and np.isfinite(ref.qpos).all()


@FUZZ
@given(data=st.data())
def test_fuzzed_reference_npz_arrays_and_metadata_load_or_raise_reference_error(data, reference_npz, tmp_path):
    """A well-formed .npz whose arrays or metadata are wrong: shapes, dtypes, JSON types."""
    from sms.envs.reference import ReferenceError, load_reference

    with np.load(io.BytesIO(reference_npz)) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    junk = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.just(10**400), st.floats(), st.text(max_size=5),
                     st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(),
                                                                          max_size=2))
    for key in data.draw(st.lists(st.sampled_from(sorted(meta)), max_size=3, unique=True)):
        meta[key] = data.draw(junk)
    if data.draw(st.booleans()):
        meta = data.draw(junk)
    arrays["meta"] = np.array(json.dumps(meta))
    for key in data.draw(st.lists(st.sampled_from(["qpos", "root_pos", "root_quat", "keypoints"]), max_size=2,
                                  unique=True)):
        arrays[key] = data.draw(st.sampled_from([np.zeros(0), np.zeros((1, 1)), np.full((3, 2), np.nan),
                                                 np.array(["a", "b"]), np.zeros((3, 4, 5, 6)), np.array(1.0)]))
    if data.draw(st.booleans()):
        arrays.pop(data.draw(st.sampled_from(sorted(arrays))))
    path = tmp_path / "ref.npz"
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    try:
        load_reference(path)
        event("loaded")
    except ReferenceError as e:
        event("rejected")
        assert str(path) in str(e), e


_STAMPS = itertools.count(10**9)
BODY_XML = b"""<mujoco model="fuzz">
  <worldbody>
    <body name="upper">
      <joint name="elbow" type="hinge" axis="0 1 0" range="-1 1"/>
      <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.3" mass="1"/>
      <site name="origin" pos="0.03 0 -0.05"/>
      <body name="lower" pos="0 0 -0.3">
        <joint name="wrist" type="hinge" axis="0 1 0" range="-1 1"/>
        <geom type="capsule" size="0.02" fromto="0 0 0 0 0 -0.2" mass="0.5"/>
        <site name="insertion" pos="0.03 0 -0.05"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="t_flex"><site site="origin"/><site site="insertion"/></spatial>
  </tendon>
  <actuator>
    <muscle name="flex" tendon="t_flex" lengthrange="0.2 0.35"/>
  </actuator>
</mujoco>
"""


@FUZZ
@given(data=_mutations(BODY_XML))
def test_fuzzed_body_xml_loads_or_raises_body_error(data, tmp_path, monkeypatch):
    from sms.envs.body import BodyError, load_body

    monkeypatch.setenv("SMS_CACHE_DIR", str(tmp_path / "cache"))  # (conversions are cached by content)
    path = tmp_path / "body.xml"
    path.write_bytes(data)
    os.utime(path, ns=(1, next(_STAMPS)))  # (a new stat: the loader memoises by path, mtime and size)
    try:
        body = load_body(str(path))
    except BodyError as e:
        event("rejected")
        assert "body" in str(e), e
    else:
        event("loaded")
        assert body.muscle_names


# ============================================================== checkpoints
@pytest.fixture(scope="module")
def checkpointed(tmp_path_factory):
    """A tiny trainer and one checkpoint of it."""
    import torch

    from sms.training import latest_checkpoint
    from tests.test_reliability import TRAIN_TINY, _trainer

    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("fuzz") / "run"
    tr = _trainer(run, [*TRAIN_TINY, "collector.init_random_frames=20", "curriculum.stages.0.advance.frames=20",
                        "model.encoder.input_transform=symlog", "checkpoint.interval=1000"], stage=1)
    tr.run()
    ck = latest_checkpoint(run)
    assert ck.name == "ckpt-20" and any(p.name.endswith(".memmap") for p in ck.rglob("*"))
    return tr, ck


def _files_of(ck: Path) -> dict[str, bytes]:
    return {str(p.relative_to(ck)): p.read_bytes() for p in sorted(ck.rglob("*")) if p.is_file()}


def _write(ck: Path, files: dict[str, bytes]) -> None:
    for rel, blob in files.items():
        (ck / rel).parent.mkdir(parents=True, exist_ok=True)
        (ck / rel).write_bytes(blob)


@FUZZ
@given(data=st.data())
def test_fuzzed_checkpoint_verifies_or_is_named_unusable_and_never_loads_wrongly(data, checkpointed, tmp_path):
    """A checkpoint with a fuzzed manifest or a fuzzed file: ``validate_checkpoint`` returns a reason (never
    raises); a damaged file with a manifest rewritten to match (so it passes verification) loads, or is one
    ``ValueError`` naming the checkpoint."""
    from sms.training import MANIFEST, validate_checkpoint, write_manifest

    trainer, ck0 = checkpointed
    files = _files_of(ck0)
    ck = tmp_path / "ckpt-20"
    if ck.exists():
        import shutil

        shutil.rmtree(ck)
    victim = data.draw(st.one_of(st.sampled_from(["state.pt", MANIFEST, "buffer/meta.json"]),
                                 st.sampled_from(sorted(files))))
    files[victim] = data.draw(_mutations(files[victim]))
    _write(ck, files)
    reason = validate_checkpoint(ck)
    assert reason is None or isinstance(reason, str)
    if files[victim] != _files_of(ck0)[victim]:
        assert reason is not None, victim
    if victim == MANIFEST:
        return
    write_manifest(ck)  # the damage now verifies: the loader itself must cope
    assert validate_checkpoint(ck) is None
    resized = len(files[victim]) != len(_files_of(ck0)[victim])
    try:
        trainer.load_checkpoint(ck)
        event(f"{'resized' if resized else 'same size'} {victim.rsplit('.', 1)[-1]}: loaded")
        assert not (resized and victim.endswith(".memmap")), "a truncated or extended buffer file loaded"
    except ValueError as e:
        event(f"{'resized' if resized else 'same size'} {victim.rsplit('.', 1)[-1]}: rejected")
        assert str(ck) in str(e), e
