"""Grouping strategies on the real myo-sim unit names."""
import json
import re
import warnings

import pytest
import torch

from sms.modules.grouping import GROUPINGS, Grouping, load_grouping_file, make_grouping, parse_unit


def _names(model: str) -> list[str]:
    import myo_sim

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = myo_sim.load_model(model)
    return [m.actuator(i).name for i in range(m.nu)]


@pytest.fixture(scope="module")
def fullbody():
    return _names("myofullbody")


@pytest.fixture(scope="module")
def arm():
    return _names("myoarm_r")


def _side(name: str, names: list[str]) -> str:
    return parse_unit(name, set(names))[1]


def _group_of(g: Grouping, unit: str) -> int:
    return int(g.group_index[g.unit_names.index(unit)])


def _assert_valid(g: Grouping, names: list[str]):
    assert g.group_index.dtype == torch.long and g.group_index.shape == (len(names),)
    assert sorted(set(g.group_index.tolist())) == list(range(g.k))
    assert len(g.names) == len(set(g.names)) == g.k
    assert g.unit_names == names


# small rollouts: the tests are about the method, not about the default budget
FAST = dict(frames=300, window=50, seeds=3)


@pytest.fixture(scope="module")
def arm_model():
    from sms.modules.dynsyn import compile_body

    return compile_body("myoarm_r")


def _params(strategy: str, names: list[str], tmp_path) -> dict:
    """Options that make every registered strategy run fast on ``names``."""
    if strategy == "file":
        path = tmp_path / "g.json"
        path.write_text(json.dumps({u: u[:3] for u in names}))
        return {"path": str(path)}
    if strategy in ("dynsyn", "dynsyn+anatomy"):
        return dict(FAST, k=10, cache_dir=str(tmp_path / "cache"))
    if strategy == "synergy":
        return dict(frames=300, window=50, k=10, cache_dir=str(tmp_path / "cache"))
    if strategy == "random":
        return {"like": "anatomical", "like_params": {"k": 20}}
    return {}


@pytest.mark.parametrize("strategy", GROUPINGS.names())
def test_every_strategy_gives_a_valid_grouping(strategy, arm, arm_model, tmp_path):
    g = make_grouping(strategy, arm, None, model=arm_model, **_params(strategy, arm, tmp_path))
    _assert_valid(g, arm)


def test_none_is_flat(fullbody):
    g = make_grouping("none", fullbody)
    assert g.k == g.n == len(fullbody)
    assert torch.equal(g.group_index, torch.arange(len(fullbody)))


def test_anatomical_groups_split_units_of_one_muscle(fullbody, arm):
    for names, side in ((fullbody, "_r"), (arm, "")):
        g = make_grouping("anatomical", names)
        _assert_valid(g, names)
        delt = {_group_of(g, u) for u in ("DELT1", "DELT2", "DELT3")}
        assert len(delt) == 1 and g.names[delt.pop()] == f"deltoid{side}"
        assert _group_of(g, "BIClong") == _group_of(g, "BICshort")
        assert _group_of(g, "FDS2") == _group_of(g, "FDS5")
        assert _group_of(g, "ECRL") != _group_of(g, "ECRB")  # two muscles, not two heads
        assert _group_of(g, "SUPSP") != _group_of(g, "DELT1")
    g = make_grouping("anatomical", fullbody)
    # multifidus: the fascicles of one level and side
    level1_r = {_group_of(g, u) for u in fullbody if re.fullmatch(r"MF_m1[.st].*_r", u)}
    assert len(level1_r) == 1 and len([u for u in fullbody if re.fullmatch(r"MF_m1[.st].*_r", u)]) == 5
    assert _group_of(g, "MF_m1s_r") != _group_of(g, "MF_m2s_r")
    assert _group_of(g, "MF_m1s_r") != _group_of(g, "MF_m1s_l")
    assert _group_of(g, "gaslat_r") == _group_of(g, "gasmed_r")
    assert _group_of(g, "glmax1_l") == _group_of(g, "glmax3_l")
    assert _group_of(g, "EO1_r") == _group_of(g, "EO6_r")


def _assert_sides_never_mix(g: Grouping, names: list[str]):
    for k in range(g.k):
        sides = {_side(u, names) for u in g.members(k)}
        assert len(sides) == 1, (g.names[k], sides)


def test_sides_never_mix(fullbody):
    # the right arm has no suffix in myofullbody: its side comes from the _l twins
    assert _side("DELT1", fullbody) == "r" and _side("DELT1_l", fullbody) == "l"
    assert _side("psoas_r", fullbody) == "r"
    g = make_grouping("anatomical", fullbody)
    assert _group_of(g, "DELT1") != _group_of(g, "DELT1_l")
    _assert_sides_never_mix(g, fullbody)
    _assert_sides_never_mix(make_grouping("anatomical", fullbody, k=50), fullbody)


@pytest.mark.parametrize("k", [10, 20, 30, 45])
def test_target_k_is_respected(arm, k):
    g = make_grouping("anatomical", arm, k=k)
    _assert_valid(g, arm)
    assert g.k == k
    # merging stays inside one functional compartment
    compartments = {u: parse_unit(u, set(arm))[2] for u in arm}
    for grp in range(g.k):
        assert len({compartments[u] for u in g.members(grp)}) == 1


def test_target_k_on_the_full_body(fullbody):
    g = make_grouping("anatomical", fullbody, k=60)
    assert g.k == 60
    # anatomical groups are never split by merging
    base = make_grouping("anatomical", fullbody)
    merged_of = {b: {_group_of(g, u) for u in base.members(b)} for b in range(base.k)}
    assert all(len(v) == 1 for v in merged_of.values())
    with pytest.raises(ValueError, match="out of reach"):
        make_grouping("anatomical", fullbody, k=10)
    with pytest.raises(ValueError, match="out of reach"):
        make_grouping("anatomical", fullbody, k=len(fullbody))


def test_regions_refine_the_compartments(arm):
    coarse = ["arm"] * len(arm)  # a coarse region never lets unlike muscles merge
    with pytest.raises(ValueError, match="between 10 "):
        make_grouping("anatomical", arm, coarse, k=2)
    split = ["a" if i < 3 else "b" for i in range(len(arm))]  # the deltoid apart from the other shoulder muscles
    with pytest.raises(ValueError, match="between 11 "):
        make_grouping("anatomical", arm, split, k=10)
    g = make_grouping("anatomical", arm, split, k=11)
    assert g.k == 11 and g.members(0) == ["DELT1", "DELT2", "DELT3"]
    for grp in range(g.k):
        assert len({split[arm.index(u)] for u in g.members(grp)}) == 1
    with pytest.raises(ValueError, match="regions"):
        make_grouping("anatomical", arm, split[:-1])


def test_regions_let_unknown_muscles_merge_within_region_and_side():
    names = ["masseter_r", "temporalis_r", "masseter_l", "temporalis_l", "digastric_r", "mylohyoid_r"]
    regions = ["jaw"] * 4 + ["hyoid"] * 2
    with pytest.raises(ValueError, match="out of reach"):
        make_grouping("anatomical", names, None, k=3)  # unknown muscles alone are never merged
    g = make_grouping("anatomical", names, regions, k=3)
    assert g.names == ["masseter_r+temporalis_r", "masseter_l+temporalis_l", "digastric_r+mylohyoid_r"]


def test_prefixed_names_parse_like_plain_ones(arm):
    prefixed = [f"body/{u}" for u in arm]
    a, b = make_grouping("anatomical", arm), make_grouping("anatomical", prefixed)
    assert torch.equal(a.group_index, b.group_index) and a.names == b.names


def test_unknown_muscles_are_their_own_group():
    names = ["SR_r", "SR_l", "IR_r", "mystery"]
    g = make_grouping("anatomical", names)
    assert g.k == 4 and g.names == ["SR_r", "SR_l", "IR_r", "mystery"]
    with pytest.raises(ValueError, match="out of reach"):
        make_grouping("anatomical", names, k=3)  # no known compartment to merge within


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_file_round_trip(arm, tmp_path, suffix):
    g = make_grouping("anatomical", arm, k=20)
    path = tmp_path / f"grouping{suffix}"
    g.save(path)
    back = load_grouping_file(path, arm)
    assert torch.equal(back.group_index, g.group_index) and back.names == g.names
    assert make_grouping("file", arm, path=str(path)).names == g.names


def test_file_errors_name_unknown_and_missing_units(arm, tmp_path):
    mapping = {u: "g" for u in arm[1:]}
    mapping["NOT_A_MUSCLE"] = "g"
    path = tmp_path / "bad.yaml"
    import yaml

    path.write_text(yaml.safe_dump(mapping))
    with pytest.raises(ValueError, match=r"unknown units.*NOT_A_MUSCLE.*without a group: DELT1"):
        load_grouping_file(path, arm)
    with pytest.raises(ValueError, match="path"):
        make_grouping("file", arm)


def test_added_neck_and_eye_muscles():
    names = ["sternocleidomastoid_r", "cleidomastoid_r", "sternocleidomastoid_l", "cleidomastoid_l",
             "eye_lateral_rectus_r", "eye_medial_rectus_r", "eye_superior_oblique_r", "eye_lateral_rectus_l"]
    g = make_grouping("anatomical", names)
    assert g.names[:2] == ["sternocleidomastoid_r", "sternocleidomastoid_l"]  # the two heads of one muscle
    assert g.k == 6
    merged = make_grouping("anatomical", names, k=4)  # one eye's muscles merge, never across eyes
    assert merged.names[-2:] == ["eye_lateral_rectus_r+eye_medial_rectus_r+eye_superior_oblique_r",
                                 "eye_lateral_rectus_l"]


# ---- dynamical strategies -------------------------------------------------------------
def _arm_with_copy(gear: float = 2.0, copy_of: str = "DELT1"):
    """myoarm_r plus a copy of one muscle on the same tendon (gear x2: its length is the original's x2)."""
    import numpy as np

    from sms.envs.body import build_spec

    spec = build_spec("myoarm_r")
    a = next(x for x in spec.actuators if x.name == copy_of)
    spec.add_actuator(name=f"{copy_of}_copy", target=a.target, trntype=a.trntype, dyntype=a.dyntype,
                      gaintype=a.gaintype, biastype=a.biastype, gainprm=a.gainprm, biasprm=a.biasprm,
                      dynprm=a.dynprm, gear=np.asarray(a.gear) * gear, lengthrange=np.asarray(a.lengthrange) * gear)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = spec.compile()
    return model, [model.actuator(i).name for i in range(model.nu)]


@pytest.fixture(scope="module")
def arm_copy():
    return _arm_with_copy()


def test_similarity_of_identical_trajectories_is_one_and_of_unlike_ones_lower():
    import numpy as np

    from sms.modules.dynsyn import length_similarity

    t = np.linspace(0, 6 * np.pi, 400)
    lengths = np.stack([np.sin(t), 3 + 2 * np.sin(t), np.cos(3 * t), np.full_like(t, 0.1)], 1)
    sim = length_similarity(lengths, window=100)
    assert sim.shape == (4, 4) and np.allclose(sim, sim.T)
    assert sim[0, 1] == pytest.approx(1.0)  # same shape after min-max normalisation
    assert sim[0, 2] < 0.95
    assert sim[3, 3] == 1.0 and sim[0, 3] == 0.0  # a unit that never moves is like no other


@pytest.mark.parametrize("strategy", ["dynsyn", "synergy"])
def test_identical_length_trajectories_share_a_group(strategy, arm_copy, tmp_path):
    model, names = arm_copy
    params = dict(frames=300, window=50, cache_dir=str(tmp_path))
    if strategy == "dynsyn":
        params["seeds"] = 3
    g = make_grouping(strategy, names, None, model=model, k=12, **params)
    _assert_valid(g, names)
    assert g.k == 12
    assert _group_of(g, "DELT1") == _group_of(g, "DELT1_copy")
    if strategy == "dynsyn":
        # with one group fewer than units, the only pair merged is the one at distance 0
        g = make_grouping("dynsyn", names, None, model=model, k=len(names) - 1, **params)
        together = [g.members(i) for i in range(g.k) if len(g.members(i)) > 1]
        assert together == [["DELT1", "DELT1_copy"]]


def test_dynsyn_groups_follow_the_dynamics(arm, arm_model, tmp_path):
    g = make_grouping("dynsyn", arm, None, model=arm_model, k=20, seeds=3, cache_dir=str(tmp_path))  # default rollout
    # units on one tendon path move alike: the finger flexors of one muscle, the triceps heads
    assert len({_group_of(g, u) for u in ("FDS2", "FDS3", "FDS4", "FDS5")}) == 1
    assert len({_group_of(g, u) for u in ("TRIlat", "TRImed")}) == 1
    assert _group_of(g, "FDS2") != _group_of(g, "EDC2")  # antagonists
    assert 0 < g.meta["info"]["agreement"] <= 1


@pytest.fixture(scope="module")
def arms():
    from sms.envs.body import load_body
    from sms.modules.dynsyn import compile_body

    b = load_body("myoarms")
    return b.muscle_names, b.muscle_regions, compile_body("myoarms")


def test_dynsyn_anatomy_never_mixes_sides_or_regions(arms, tmp_path):
    names, regions, model = arms
    assert {"arm_r", "arm_l"} == set(regions)
    g = make_grouping("dynsyn+anatomy", names, regions, model=model, k=30, cache_dir=str(tmp_path), **FAST)
    _assert_valid(g, names)
    assert g.k == 30
    present = set(names)
    for grp in range(g.k):
        members = g.members(grp)
        assert len({regions[names.index(u)] for u in members}) == 1
        assert len({parse_unit(u, present)[1] for u in members}) == 1
    # mirror units of the two arms are in different groups, and K is split evenly (63 units each)
    for u in names:
        if f"{u}_l" in present:
            assert _group_of(g, u) != _group_of(g, f"{u}_l"), u
    sides = [{regions[names.index(u)] for u in g.members(grp)}.pop() for grp in range(g.k)]
    assert sides.count("arm_r") == sides.count("arm_l") == 15
    # the body's own regions are used when none are given
    h = make_grouping("dynsyn+anatomy", names, None, model="myoarms", k=30, cache_dir=str(tmp_path), **FAST)
    assert torch.equal(h.group_index, g.group_index)


def test_split_k_and_blocks():
    import numpy as np

    from sms.modules.dynsyn import cluster, split_k

    assert split_k([63, 63], 30) == [15, 15]
    assert split_k([10, 1, 89], 10) == [1, 1, 8]
    assert sum(split_k([5, 7, 11, 2], 13)) == 13
    with pytest.raises(ValueError, match="out of reach"):
        split_k([3, 3, 3], 2)
    sim = np.ones((6, 6))  # everything alike: only the blocks keep units apart
    labels = cluster(sim, 2, seed=0, blocks=["a", "a", "a", "b", "b", "b"])
    assert labels.tolist() == [0, 0, 0, 1, 1, 1]


def test_most_frequent_partition_counts_relabelled_partitions_as_one():
    import numpy as np

    from sms.modules.dynsyn import most_frequent_partition

    best, count = most_frequent_partition([np.array([2, 2, 0, 1]), np.array([0, 1, 1, 2]),
                                           np.array([1, 1, 2, 0]), np.array([0, 0, 1, 2])])
    assert best.tolist() == [0, 0, 1, 2] and count == 3


def test_random_keeps_k_and_sizes(arm, arm_model, tmp_path):
    ref = make_grouping("anatomical", arm, k=20)
    g = make_grouping("random", arm, None, model=arm_model, like="anatomical", like_params={"k": 20}, seed=0)
    _assert_valid(g, arm)
    sizes = lambda x: sorted(torch.bincount(x.group_index).tolist())  # noqa: E731
    assert g.k == ref.k == 20 and sizes(g) == sizes(ref)
    assert not torch.equal(g.group_index, ref.group_index)
    again = make_grouping("random", arm, None, like="anatomical", like_params={"k": 20}, seed=0)
    other = make_grouping("random", arm, None, like="anatomical", like_params={"k": 20}, seed=1)
    assert torch.equal(again.group_index, g.group_index) and not torch.equal(other.group_index, g.group_index)
    dyn = make_grouping("random", arm, None, model=arm_model, like="dynsyn",
                        like_params=dict(FAST, k=15, cache_dir=str(tmp_path)))
    assert dyn.k == 15
    with pytest.raises(ValueError, match="another strategy"):
        make_grouping("random", arm, like="random")


def test_cache_is_reused_and_invalidated_when_the_model_changes(arm, tmp_path):
    from sms.modules import dynsyn
    from sms.modules.dynsyn import compile_body

    model = compile_body("myoarm_r")
    params = dict(FAST, k=10, cache_dir=str(tmp_path))
    n0 = dynsyn.ROLLOUTS
    first = make_grouping("dynsyn", arm, None, model=model, **params)
    assert dynsyn.ROLLOUTS - n0 == 3 and not first.meta["cached"]
    assert len(list(tmp_path.glob("*.json"))) == 1 and len(list(tmp_path.glob("*.npy"))) == 1
    second = make_grouping("dynsyn", arm, None, model=model, **params)
    assert dynsyn.ROLLOUTS - n0 == 3 and second.meta["cached"]  # no new rollout
    assert torch.equal(second.group_index, first.group_index) and second.names == first.names
    assert second.meta["similarity"].shape == (len(arm), len(arm))
    make_grouping("dynsyn", arm, None, model=model, **{**params, "k": 11})  # other settings: a new entry
    assert dynsyn.ROLLOUTS - n0 == 6
    model.body_mass[5] *= 1.5  # the model changed: the old entry does not apply
    make_grouping("dynsyn", arm, None, model=model, **params)
    assert dynsyn.ROLLOUTS - n0 == 9 and len(list(tmp_path.glob("*.json"))) == 3
    make_grouping("dynsyn", arm, None, model=model, **params, cache=False)  # cache off: always rolls out
    assert dynsyn.ROLLOUTS - n0 == 12


def test_dynamical_strategies_reject_bad_input(arm, arm_model, tmp_path):
    with pytest.raises(ValueError, match="model="):
        make_grouping("dynsyn", arm, None, k=5)
    with pytest.raises(ValueError, match="k must be an integer between 1 and 63"):
        make_grouping("dynsyn", arm, None, model=arm_model, k=64, cache_dir=str(tmp_path))
    with pytest.raises(ValueError, match="window"):
        make_grouping("synergy", arm, None, model=arm_model, frames=50, window=100, cache_dir=str(tmp_path))
    with pytest.raises(ValueError, match="no actuator for units: NOPE"):
        make_grouping("dynsyn", arm + ["NOPE"], None, model=arm_model, k=5, cache_dir=str(tmp_path))


def test_hand_edited_dynsyn_file_loads(arm, arm_model, tmp_path):
    g = make_grouping("dynsyn", arm, None, model=arm_model, k=10, cache_dir=str(tmp_path), **FAST)
    path = tmp_path / "edited.yaml"
    g.save(path)
    lines = path.read_text().splitlines()
    lines[0] = "DELT1: my_shoulder_group"  # a user moves the first unit into a group of its own
    path.write_text("\n".join(lines) + "\n")
    h = make_grouping("file", arm, path=str(path))
    assert h.members("my_shoulder_group") == ["DELT1"]
    assert h.k == g.k + (len(g.members(_group_of(g, "DELT1"))) > 1)
    path.write_text(path.read_text().replace("DELT2:", "DELTX:"))
    with pytest.raises(ValueError, match=r"unknown units \(not in the model\): DELTX.*without a group: DELT2"):
        make_grouping("file", arm, path=str(path))


# ---- python -m sms.grouping ---------------------------------------------------------------
def test_grouping_cli_writes_summary_picture_and_similarity(tmp_path, capsys):
    import imageio.v3 as iio
    import yaml

    from sms import grouping as cli

    out = tmp_path / "out"
    gp = "grouping.params."
    res = cli.main(["body=myoarm_r", "grouping=dynsyn", f"{gp}k=8", f"{gp}frames=300", f"{gp}window=50",
                    f"{gp}seeds=2", f"{gp}cache_dir={tmp_path / 'cache'}", f"out={out}"])
    text = capsys.readouterr().out
    assert "63 units in 8 groups" in text and "DELT1" in text
    g = res["grouping"]
    assert g.k == 8 and sorted(p.name for p in out.iterdir()) == ["body.png", "grouping.yaml", "similarity.png",
                                                                  "summary.txt"]
    mapping = yaml.safe_load((out / "grouping.yaml").read_text())
    assert mapping == g.to_mapping()
    img = iio.imread(out / "body.png")
    assert img.ndim == 3 and img.shape[1] == 2 * img.shape[0] * 4 // 5  # two 400x500 views
    assert len({tuple(px) for px in img.reshape(-1, img.shape[-1])[::7].tolist()}) > 50  # not a blank frame
    # a strategy without a rollout of its own still gets a similarity plot; the file strategy loads the output
    res = cli.main(["body=myoarm_r", "grouping=file", f"grouping.params.path={out / 'grouping.yaml'}",
                    f"out={tmp_path / 'o2'}"])
    assert torch.equal(res["grouping"].group_index, g.group_index)
    assert (tmp_path / "o2" / "similarity.png").is_file()


@pytest.mark.parametrize("args,needle", [
    (["grouping=dynsin"], "unknown grouping 'dynsin'; valid choices: anatomical, dynsyn, dynsyn+anatomy"),
    (["grouping=dynsyn", "grouping.params.kk=3"], "unknown option 'kk' of the dynsyn grouping; valid choices: cache, "
                                                  "cache_dir"),
    (["grouping=dynsyn", "k=3"], "unknown key 'k'; valid keys: body, grouping, grouping.params.<option>, out"),
    (["--k", "3"], "not flags: got '--k', use key=value"),
    (["body=nobody"], "unknown body 'nobody'"),
    (["grouping=dynsyn", "body=myoarm_r", "grouping.params.k=500"], "k must be an integer between 1 and 63"),
    (["grouping=file", "body=myoarm_r"], "needs path="),
])
def test_grouping_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, needle):
    from sms import grouping as cli

    with pytest.raises(SystemExit) as exc:
        cli.main([*args, f"out={tmp_path / 'out'}"])
    assert exc.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "out").exists()


def test_grouping_cli_names_a_missing_unit_of_a_hand_edited_file(tmp_path, capsys, arm):
    import yaml

    from sms import grouping as cli

    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump({("DELTX" if u == "DELT2" else u): "a" for u in arm}))
    with pytest.raises(SystemExit) as exc:
        cli.main(["body=myoarm_r", "grouping=file", f"grouping.params.path={path}", f"out={tmp_path / 'out'}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown units (not in the model): DELTX" in err[0] and "without a group: DELT2" in err[0]


# ---- python -m sms.ablate (reading a sweep) -------------------------------------------------------
def _fake_run(root, strategy, seed, success, k):
    import yaml

    d = root / f"{strategy}-{seed}"
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(yaml.safe_dump({"seed": seed, "grouping": {"name": strategy, "params": {}}}))
    hist = [{"frames": 250.0 * (i + 1), "episode_success": s, "episode_return": -50 + 10 * s}
            for i, s in enumerate(success)]
    (d / "history.json").write_text(json.dumps([{"frames": 0.0}] + hist))
    (d / "done").write_text(json.dumps({"k": k}))


def test_ablate_table_and_plot_from_run_directories(tmp_path, capsys):
    from sms import ablate

    _fake_run(tmp_path, "none", 0, [0.0, 0.1, 0.2, 0.3], 63)
    _fake_run(tmp_path, "none", 1, [0.0, 0.0, 0.1, 0.1], 63)
    _fake_run(tmp_path, "dynsyn", 0, [0.1, 0.3, 0.4, 0.5], 20)
    _fake_run(tmp_path, "dynsyn", 1, [0.0, 0.2, 0.2, 0.3], 20)
    _fake_run(tmp_path, "random", 0, [0.0, 0.0, 0.0, 0.0], 20)
    res = ablate.main([str(tmp_path)])
    assert res["threshold"] == pytest.approx(0.2)  # flat SAC's mean final success
    rows = {r["strategy"]: r for r in res["rows"]}
    assert list(rows) == ["none", "dynsyn", "random"]  # the ablation's order
    assert rows["none"]["final_success"] == pytest.approx((0.2, 0.1414), abs=1e-3)
    assert rows["none"]["frames_to_threshold"] == (750.0, 0.0) and rows["none"]["reached"] == 1
    assert rows["dynsyn"]["frames_to_threshold"] == pytest.approx((500.0, 0.0)) and rows["dynsyn"]["reached"] == 2
    assert rows["random"]["reached"] == 0 and rows["dynsyn"]["K"] == "20"
    md = (tmp_path / "ablation.md").read_text()
    assert "| dynsyn | 20 | 2 | 1000 | 0.40 ± 0.14 |" in md and "0/1" in md
    assert (tmp_path / "ablation.csv").read_text().count("\n") == 4
    assert (tmp_path / "ablation.png").stat().st_size > 10_000
    assert "frames to success ≥ 0.20" in capsys.readouterr().out
    res = ablate.main([str(tmp_path), "threshold=0.45", f"out={tmp_path / 't'}"])
    assert {r["strategy"]: r["reached"] for r in res["rows"]} == {"none": 0, "dynsyn": 1, "random": 0}


def test_ablate_bad_input_exits_2(tmp_path, capsys):
    from sms import ablate

    for argv, needle in (([str(tmp_path / "nope")], "does not exist"), ([str(tmp_path)], "no run directories"),
                         ([str(tmp_path), "run=true", "strategies=[none,dynsin]"], "unknown strategy 'dynsin'"),
                         ([str(tmp_path), "strategies=none,dynsyn"], "is a sweep; one value per key"),
                         ([str(tmp_path), "seeds=[0,x]"], "seeds takes a list of integers"),
                         ([str(tmp_path), "--run"], "not flags: got '--run', use run=VALUE"),
                         ([str(tmp_path), "k=3"], "unknown key 'k'; valid keys: dir, run, strategies, seeds, "
                                                  "frames, grouping.params.k"),
                         ([str(tmp_path), "optim.lr=1e-3"], "'optim.lr=1e-3' is a training key: it applies to "
                                                            "the runs of run=true only"),
                         ([str(tmp_path), "run=true", "optim.bogus=1"], "a training key of the sweep"),
                         ([str(tmp_path), "run=true", "optim.batch_size=0"], "optim.batch_size must be at least 1")):
        with pytest.raises(SystemExit) as exc:
            ablate.main(argv)
        assert exc.value.code == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and needle in err[0], (argv, err)
    assert not list(tmp_path.iterdir())  # nothing trained, nothing written


def test_ablate_reads_runs_without_episodes_warns_on_duplicates_and_rejects_a_broken_run(tmp_path, capsys):
    from sms import ablate

    _fake_run(tmp_path, "none", 0, [0.0, 0.5], 63)
    _fake_run(tmp_path / "again", "none", 0, [0.0, 0.1], 63)  # a second sweep below the same directory
    (tmp_path / "again" / "none-0" / "metrics.json").write_text(json.dumps({"success": 0.5}))  # sms.evaluate's
    _fake_run(tmp_path, "dynsyn", 0, [], 20)  # no finished episode yet: no success logged
    hist = tmp_path / "dynsyn-0" / "history.json"
    hist.write_text(json.dumps([{"frames": 20.0, "episode_success": None}]))
    res = ablate.main([str(tmp_path)])
    rows = {r["strategy"]: r for r in res["rows"]}
    assert rows["none"]["seeds"] == 2 and rows["dynsyn"]["frames"] == 0 and rows["dynsyn"]["reached"] == 0
    assert rows["none"]["eval_success"] == (0.5, 0.0)  # the one run with an evaluation
    assert (tmp_path / "ablation.png").is_file()
    err = capsys.readouterr().err
    assert "warning: none seed 0: 2 runs below" in err
    hist.write_text("[{")  # a broken run: one line naming it, exit 2
    with pytest.raises(SystemExit) as exc:
        ablate.main([str(tmp_path), f"out={tmp_path / 't'}"])
    assert exc.value.code == 2 and not (tmp_path / "t").exists()
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "dynsyn-0: unreadable run directory" in err[0]
