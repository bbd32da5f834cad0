"""One command-line syntax (``sms.cli``): every entry point takes ``key=value`` in Hydra's override grammar, a key
means the same everywhere, ``--help`` lists the keys, bad input is one line and exit code 2."""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sms import cli

ENTRY_POINTS = ["sms.evaluate", "sms.grouping", "sms.describe", "sms.demo", "sms.ablate"]
KEYS = (cli.Key("episodes", 20, "episodes", int, cli.positive), cli.Key("flag", False, "a bool", bool),
        cli.Key("seeds", [0], "seeds", list), cli.Key("ratio", 0.5, "a number", float),
        cli.Key("note", "", "free text", text=True), cli.common("body", "myolegs"), cli.common("threads"),
        cli.common("grouping.params"))


RUN = cli.Key("run", cli.REQUIRED, "a run directory")


def _error(capsys, argv, keys=KEYS, **kw) -> str:
    with pytest.raises(SystemExit) as info:
        cli.parse("x", argv, keys, **kw)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert info.value.code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_values_are_typed_by_hydras_grammar_and_defaults_fill_the_rest():
    args = cli.parse("x", ["episodes=3", "+flag=true", "seeds=[1,2]", "ratio=1", "note=a, b (c) [d]",
                           "body.name=myoarm_r", "grouping.params.k=12", "grouping.params.like=dynsyn", "/some/run"],
                     [*KEYS, RUN], positional="run")
    assert args == {"episodes": 3, "flag": True, "seeds": [1, 2], "ratio": 1.0, "note": "a, b (c) [d]",
                    "body": "myoarm_r", "threads": 1, "grouping.params": {"k": 12, "like": "dynsyn"},
                    "run": "/some/run"}
    assert cli.parse("x", ["seeds=4"], KEYS)["seeds"] == [4]  # a scalar for a list is a list of one
    assert "run" not in cli.parse("x", [], [*KEYS, RUN])  # no default: left out


@pytest.mark.parametrize("argv,needle", [
    (["bogus=1"], "unknown key 'bogus'; valid keys: episodes, flag, seeds, ratio, note, body, threads, "
                  "grouping.params.<option>"),
    (["--episodes", "3"], "not flags: got '--episodes', use episodes=VALUE"),
    (["--verbose"], "not flags: got '--verbose', use key=value"),
    (["episodes=two"], "episodes must be an integer, got 'two'"),
    (["episodes=true"], "episodes must be an integer, got True"),
    (["episodes=0"], "episodes must be at least 1, got 0"),
    (["threads=0"], "threads must be at least 1, got 0"),
    (["flag=yes"], "flag must be true or false, got 'yes'"),
    (["ratio=fast"], "ratio must be a number"),
    (["episodes=1,2"], "'episodes=1,2' is a sweep; one value per key"),
    (["episodes=[1"], "cannot parse 'episodes=[1'"),
    (["~episodes"], "~ deletes a key"),
    (["episodes=1", "episodes=2"], "episodes is given twice"),
    (["body=nobody"], "unknown body 'nobody' (not a registry name nor a file); valid choices:"),
    (["body=/no/such.xml"], "body file '/no/such.xml' does not exist"),
    (["loose"], "arguments are key=value, got 'loose'"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, needle):
    assert needle in _error(capsys, argv)


def test_only_one_bare_token_for_the_positional_key(capsys):
    assert "got 'b'" in _error(capsys, ["a", "b"], [*KEYS, RUN], positional="run")


def test_rest_takes_the_keys_an_entry_point_passes_on(capsys):
    args = cli.parse("x", ["optim.lr=1e-3", "episodes=2"], KEYS, rest=lambda name, v, t: name.startswith("optim."))
    assert args["_rest"] == ["optim.lr=1e-3"] and args["episodes"] == 2
    assert "unknown key 'model.x'" in _error(capsys, ["model.x=1"], rest=lambda name, v, t: name.startswith("optim."))


def test_help_lists_every_key_with_its_default(capsys):
    with pytest.raises(SystemExit) as info:
        cli.parse("x", ["--help"], KEYS, synopsis="[episodes=N]", doc="What x does.")
    out = capsys.readouterr().out
    assert info.value.code == 0
    assert out.startswith("usage: python -m x [episodes=N]") and out.rstrip().endswith("What x does.")
    for line in ("episodes", "(default: 20)", "(default: false)", "(default: [0])", "grouping.params.<option>"):
        assert line in out


def test_hydras_override_parser_is_pinned():
    """The one Hydra API sms.cli leans on: ``OverridesParser.parse_overrides`` and the Override's methods."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    (o,) = OverridesParser.create().parse_overrides(["+a.b=[1,x]"])
    assert (o.key_or_group, o.value(), o.is_add(), o.is_sweep_override()) == ("a.b", [1, "x"], True, False)
    assert OverridesParser.create().parse_overrides(["a=1,2"])[0].is_sweep_override()


@pytest.mark.parametrize("module", ENTRY_POINTS + ["sms.zoo.__main__"])
def test_every_entry_point_refuses_flags_and_unknown_keys_in_one_line(module, capsys):
    main = importlib.import_module(module).main
    argv = ["publish"] if module == "sms.zoo.__main__" else []
    for bad, needle in ((["--threads", "2"], "not flags: got '--threads'"), (["bogus_key=1"], "unknown key 'bogus_key'")):
        with pytest.raises(SystemExit) as info:
            main([*argv, *bad])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert info.value.code == 2 and len(err) == 1 and needle in err[0] and "valid keys: " in err[0], err


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_help_of_every_entry_point_lists_its_keys(module, capsys):
    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    out = capsys.readouterr().out
    assert info.value.code == 0 and "keys (key=value" in out
    assert ("body " in out or "body  " in out or "task " in out), out


def test_shared_keys_mean_the_same_in_every_entry_point():
    """``body``, ``task``, ``threads``, ``stage``, ``grouping`` come from one table (:data:`sms.cli.COMMON`)."""
    import sms.ablate
    import sms.evaluate
    import sms.grouping

    tables = {"evaluate": sms.evaluate._keys(), "grouping": sms.grouping._keys(), "ablate": sms.ablate._keys()}
    for name, keys in tables.items():
        for key in keys:
            if key.name in cli.COMMON:
                assert key.kind is cli.COMMON[key.name].kind and key.check is cli.COMMON[key.name].check, (name, key)


def test_train_takes_body_as_a_path_like_the_other_entry_points(tmp_path):
    """``sms.train body=<an XML path>`` is ``body.name=<path>`` (``body=`` alone is a config group)."""
    from sms.train import normalize_overrides

    assert normalize_overrides(["body=myolegs", "body=/x/y.xml", "body=z.XML"]) == [
        "body=myolegs", "body.name=/x/y.xml", "body.name=z.XML"]
    r = subprocess.run([sys.executable, "-m", "sms.train", "task=reach", f"body={tmp_path / 'absent.xml'}"],
                       capture_output=True, text=True, cwd=tmp_path, env={**os.environ, "MUJOCO_GL": "egl"})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln]
    assert r.returncode == 2 and len(lines) == 1 and "absent.xml" in lines[0], r.stderr
    assert not any(Path(tmp_path).iterdir())


@pytest.mark.parametrize("command", [["sms.evaluate"], ["sms.grouping"], ["sms.describe"], ["sms.demo"],
                                     ["sms.ablate", "runs/x"], ["sms.zoo", "publish"]])
def test_as_a_user_types_them_a_flag_is_one_line_and_exit_2(command, tmp_path):
    """Through the real entry points (``python -m ...``): ``--threads 2`` is refused with the key=value spelling."""
    r = subprocess.run([sys.executable, "-m", *command, "--threads", "2"], capture_output=True, text=True,
                       cwd=tmp_path, env={**os.environ, "MUJOCO_GL": "egl"}, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "GLFW" not in ln and "warn" not in ln.lower()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "not flags: got '--threads', use threads=VALUE" in lines[0] or "use key=value" in lines[0], lines
    assert r.stdout == "" and not any(tmp_path.iterdir())
