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


@pytest.mark.parametrize("strategy", GROUPINGS.names())
def test_every_strategy_gives_a_valid_grouping(strategy, arm, tmp_path):
    params = {}
    if strategy == "file":
        path = tmp_path / "g.json"
        path.write_text(json.dumps({u: u[:3] for u in arm}))
        params["path"] = str(path)
    g = make_grouping(strategy, arm, None, **params)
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
