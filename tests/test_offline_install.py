"""The offline install (scripts/offline_wheels.sh, scripts/setup.sh --offline, scripts/wheel_parts.sh) on a
small fake wheel folder: splitting, MANIFEST.sha256, reassembly, the refusal of a corrupted file and of bad
options. Nothing is downloaded: pip is not run (setup.sh gets a stand-in Python that logs its calls)."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PARTS = ROOT / "scripts" / "wheel_parts.sh"
SETUP = ROOT / "scripts" / "setup.sh"
WHEELS = ROOT / "scripts" / "offline_wheels.sh"
BIG = "warp_lang-1.0-py3-none-manylinux_2_28_x86_64.whl"
SMS = "sms-0.1.0-py3-none-any.whl"


def run(*args, env=None):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=20,
                          env=None if env is None else os.environ | env)


def refused(result):
    """Exit code 2 and one line on stderr; returns that line."""
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.fixture
def bundle(tmp_path):
    """A folder as offline_wheels.sh leaves it (before splitting): a 2.5 MiB wheel, a small one, the sms
    wheel, requirements.txt; returns it and the original bytes of each file."""
    folder = tmp_path / "wheels"
    folder.mkdir()
    files = {BIG: os.urandom(5 * 2**19), "tqdm-4.0-py3-none-any.whl": b"small wheel", SMS: b"sms wheel",
             "requirements.txt": f"# python: 3.12\n# extras: warp\n# sms: {SMS}\ntqdm==4.0\nwarp-lang==1.0\n".encode()}
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return folder, files


def split(folder, mb=1):
    result = run(PARTS, "split", folder, mb)
    assert result.returncode == 0, result.stderr


def test_split_then_join_gives_back_the_same_bytes(bundle):
    folder, files = bundle
    split(folder)
    # 2.5 MiB in 1 MiB parts: three, the original gone; the manifest has the whole file and each part
    assert sorted(p.name for p in folder.glob(f"{BIG}*")) == [f"{BIG}.part00{i}" for i in range(3)]
    manifest = (folder / "MANIFEST.sha256").read_text().splitlines()
    assert len(manifest) == len(files) + 3 and any(line.endswith(f"  {BIG}") for line in manifest)
    for _ in range(2):  # a second join finds the file already whole
        result = run(PARTS, "join", folder)
        assert result.returncode == 0, result.stderr
        for name, data in files.items():
            assert (folder / name).read_bytes() == data, name


def test_without_part_mb_nothing_is_split(bundle):
    folder, files = bundle
    split(folder, 0)
    assert sorted(p.name for p in folder.iterdir()) == sorted([*files, "MANIFEST.sha256"])


@pytest.mark.parametrize("victim", [f"{BIG}.part001", "tqdm-4.0-py3-none-any.whl"])
def test_a_corrupted_file_is_refused_naming_it(bundle, victim):
    folder, _ = bundle
    split(folder)
    data = bytearray((folder / victim).read_bytes())
    data[3] ^= 1
    (folder / victim).write_bytes(bytes(data))
    line = refused(run(PARTS, "join", folder))
    assert "sha256 mismatch" in line and victim in line
    if ".part" in victim:  # nothing put together from a bad part
        assert not (folder / BIG).exists()


def test_a_missing_part_is_refused(bundle):
    folder, _ = bundle
    split(folder)
    (folder / f"{BIG}.part002").unlink()
    assert f"{BIG}.part002" in refused(run(PARTS, "join", folder))


@pytest.fixture
def fake_python(tmp_path):
    """A stand-in for the target's Python: Python 3.12 with torch 2.11.0; logs every call (pip included)."""
    log = tmp_path / "calls.log"
    python = tmp_path / "python"
    python.write_text('#!/usr/bin/env bash\necho "$*" >>"$CALLS"\n'
                      'if [ "$1" = -c ]; then case "$2" in *torch*) echo 2.11.0 ;; *) echo 3.12 ;; esac; fi\n')
    python.chmod(0o755)
    return {"PYTHON": str(python), "CALLS": str(log)}, log


def test_setup_offline_joins_checks_and_installs_without_the_index(bundle, fake_python):
    folder, files = bundle
    split(folder)
    env, log = fake_python
    result = run("bash", SETUP, "--offline", folder, env=env)
    assert result.returncode == 0, result.stderr
    assert (folder / BIG).read_bytes() == files[BIG]
    pip = [line for line in log.read_text().splitlines() if line.startswith("-m pip")]
    # the pinned wheels, then sms without its dependencies (its torch pin would replace the node's torch)
    assert pip == [f"-m pip install -q --no-index --find-links {folder} -r {folder}/requirements.txt",
                   f"-m pip install -q --no-index --no-deps --force-reinstall {folder}/{SMS}"]


def test_setup_offline_refuses_a_corrupted_part_before_pip(bundle, fake_python):
    folder, _ = bundle
    split(folder)
    (folder / f"{BIG}.part000").write_bytes(b"truncated")
    env, log = fake_python
    assert f"{BIG}.part000" in refused(run("bash", SETUP, "--offline", folder, env=env))
    assert not log.exists()


def test_setup_offline_refuses_another_python_version(bundle, fake_python):
    folder, _ = bundle
    requirements = folder / "requirements.txt"
    requirements.write_text(requirements.read_text().replace("python: 3.12", "python: 3.11"))
    split(folder)
    env, log = fake_python
    assert "Python 3.11" in refused(run("bash", SETUP, "--offline", folder, env=env))
    assert "-m pip" not in log.read_text()


@pytest.mark.parametrize("args", [["--bogus"], ["--offline"], ["--offline", ""], ["--offline", "/nonexistent/wheels"],
                                  ["--offline", "/tmp", "extra"]])
def test_setup_bad_options_are_refused(args, fake_python):
    env, log = fake_python
    refused(run("bash", SETUP, *args, env=env))
    assert not log.exists()


@pytest.mark.parametrize("args, says", [
    (["--python", "3", "--out", "{out}"], "--python '3'"),
    (["--python", "python3.12", "--out", "{out}"], "like 3.12"),
    (["--out", "{out}"], "--python is missing"),
    (["--python", "3.12"], "--out is missing"),
    (["--python", "3.12", "--out"], "--out needs a value"),
    (["--python", "3.12", "--out", "{out}", "--part-mb", "60MB"], "--part-mb '60MB'"),
    (["--python", "3.12", "--out", "{out}", "--part-mb"], "--part-mb needs a value"),
    (["--python", "3.12", "--out", "{out}", "--parts", "60"], "unknown option '--parts'"),
    (["--python", "3.12", "--out", "{out}", "--extras", "warp,nosuch"], "the choices: test"),
    (["--python", "3.10", "--out", "{out}"], "requires Python >=3.11"),
])
def test_offline_wheels_bad_options_are_refused_leaving_nothing(args, says, tmp_path):
    out = tmp_path / "bundle"
    line = refused(run("bash", WHEELS, *[a.format(out=out) for a in args]))
    assert says in line, line
    assert list(tmp_path.iterdir()) == []


def test_offline_wheels_refuses_an_existing_folder(tmp_path):
    assert "exists already" in refused(run("bash", WHEELS, "--python", "3.12", "--out", tmp_path))
