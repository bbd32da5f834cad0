"""`python -m sms.describe` and `python -m sms.demo` as a user runs them."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from dm_control import mjcf

from sms import demo, describe


def run(*args):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    return subprocess.run([sys.executable, "-m", "sms.describe", *args], capture_output=True, text=True, env=env,
                          timeout=120)


def test_describe_myolegs(tmp_path):
    xml = tmp_path / "out" / "myolegs.xml"
    result = run("body=myolegs", f"xml={xml}")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1  # one JSON object, nothing else on stdout
    info = json.loads(lines[0])
    assert info["body"] == "myolegs" and info["free"] is True
    counts = info["counts"]
    assert counts["muscle_tendon_units"] == 80 and counts["touch_sensors"] == 4
    assert counts["joints"] == 29  # 28 leg/torso joints + the root free joint
    assert info["senses"]["joint_pos"]["shape"] == [28]
    assert info["senses"]["muscle_force"] == {"group": "muscles", "shape": [80]}
    assert "vision_left" not in info["senses"] and "vestibular" not in info["senses"]
    assert len(info["muscles"]) == 80
    assert {m["region"] for m in info["muscles"]} == {"leg_r", "leg_l"}
    assert info["muscles"][0] == {"name": "addbrev_r", "region": "leg_r"}
    root = mjcf.from_path(str(xml))  # the written MJCF loads in PyMJCF
    assert len(root.find_all("actuator")) == 80


def test_describe_unknown_body(tmp_path):
    xml = tmp_path / "never.xml"
    result = run("body=nobody", f"xml={xml}")
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "nobody" in lines[0] and "myolegs" in lines[0] and "sms_human" in lines[0]
    assert not xml.exists()


def test_describe_unreadable_file_and_bad_options(tmp_path, capsys):
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody>")
    cases = (
        ([f"body={broken}"], str(broken)),
        ([f"body={tmp_path / 'absent.xml'}"], "does not exist"),
        (["colour=red"], "unknown key 'colour'; valid keys: body, xml"),
        (["--body", "myolegs"], "not flags: got '--body', use body=VALUE"),
    )
    for argv, expected in cases:
        with pytest.raises(SystemExit) as info:
            describe.main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err


def test_demo_writes_a_picture(tmp_path, capsys):
    out = tmp_path / "demo.png"
    assert demo.main(["body=myolegs", f"out={out}", "seconds=0.1"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["demo"]["control_steps"] == 5 and info["demo"]["picture"] == str(out)
    assert info["counts"]["muscle_tendon_units"] == 80
    import imageio.v3 as iio

    image = iio.imread(out)
    assert image.shape == (demo.IMAGE_SIZE[0], 2 * demo.IMAGE_SIZE[1], 3)
    assert image.std() > 10
