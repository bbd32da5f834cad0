"""The body registry, the PyMJCF conversion and its cache."""
from __future__ import annotations

import time
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from sms.envs import body as bodies
from sms.envs.body import BodyError, build_spec, load_body, muscle_regions
from sms.envs.body import convert as conversion
from sms.envs.body.convert import ConversionError, convert_spec, convert_xml

TINY_ARM = """
<mujoco model="tiny_arm">
  <default>
    <default class="muscle"><muscle ctrllimited="true" ctrlrange="0 1"/></default>
  </default>
  <worldbody>
    {root_joint}
    <body name="upper" pos="0 0 1">
      {free}
      <geom name="upper_geom" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.04"/>
      <site name="origin" pos="0.05 0 -0.05"/>
      <body name="fore" pos="0 0 -0.3">
        <joint name="elbow" type="hinge" axis="0 1 0" range="0 2.5"/>
        <geom name="fore_geom" type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03"/>
        <site name="insertion" pos="0.04 0 -0.05"/>
        {camera}
        {vestibular_site}
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="flexor_tendon"><site site="origin"/><site site="insertion"/></spatial>
  </tendon>
  <actuator>
    {muscle}
  </actuator>
  {sensors}
</mujoco>
"""


VESTIBULAR_SENSORS = """<sensor>
    <gyro name="vestibular_gyro" site="vestibular"/>
    <accelerometer name="vestibular_accel" site="vestibular"/>
    <framezaxis name="vestibular_orient" objtype="body" objname="world" reftype="site" refname="vestibular"/>
    <framepos name="upper_height" objtype="xbody" objname="upper" reftype="body" refname="world"/>
  </sensor>"""


def tiny_arm_xml(free: bool = False, camera: bool = False, muscle: bool = True, vestibular: bool = False) -> str:
    return TINY_ARM.format(
        vestibular_site='<site name="vestibular" pos="0 0 -0.1" quat="0.9 0.3 0.2 0.1"/>' if vestibular else "",
        sensors=VESTIBULAR_SENSORS if vestibular else "",
        root_joint="",
        free='<freejoint name="root"/>' if free else "",
        camera='<camera name="eye_left" pos="0 -0.3 0" xyaxes="1 0 0 0 0 1" fovy="80"/>' if camera else "",
        muscle='<muscle name="flexor" class="muscle" tendon="flexor_tendon"/>' if muscle
        else '<motor name="motor" joint="elbow"/>',
    )


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text
    return text


# --------------------------------------------------------------------------- registry


def test_registry_lists_the_bodies():
    from myo_sim.build.compose import MODEL_REGISTRY

    names = bodies.body_names()
    assert "sms_human" in names
    assert set(MODEL_REGISTRY) <= set(names)
    assert bodies.is_free("myofullbody") and bodies.is_free("sms_human") and bodies.is_free("myolegs")
    assert not bodies.is_free("myoarm_r")


@pytest.mark.parametrize("name", [n for n in bodies.body_names() if n != "sms_human"])
def test_registry_free_flag_matches_the_model(name):
    spec = build_spec(name)
    has_root_free_joint = any(
        j.type == mujoco.mjtJoint.mjJNT_FREE for b in spec.worldbody.bodies for j in b.joints
    )
    assert bodies.get_entry(name).free == has_root_free_joint


def test_unknown_body_names_the_choices():
    with pytest.raises(BodyError) as info:
        build_spec("no_such_body")
    message = one_line(info.value)
    assert "no_such_body" in message and "myolegs" in message and "sms_human" in message
    with pytest.raises(BodyError):
        load_body("myolegz")


def test_body_by_path(tmp_path):
    path = tmp_path / "tiny_arm.xml"
    path.write_text(tiny_arm_xml())
    model = load_body(str(path))
    assert model.muscle_names == ["flexor"]
    assert not model.free
    root = model.mjcf()
    assert root.find("tendon", "flexor_tendon") is not None

    free_path = tmp_path / "tiny_free.xml"
    free_path.write_text(tiny_arm_xml(free=True))
    assert load_body(str(free_path)).free


def test_relative_mesh_files_resolve(tmp_path):
    (tmp_path / "meshes").mkdir()
    tetrahedron = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    (tmp_path / "meshes" / "tet.obj").write_text(tetrahedron)
    assets = '<compiler meshdir="meshes"/><asset><mesh name="tet" file="tet.obj"/></asset>'
    xml = tiny_arm_xml().replace("<default>", assets + "<default>", 1)
    xml = xml.replace('<site name="insertion"', '<geom name="bump" type="mesh" mesh="tet"/><site name="insertion"')
    path = tmp_path / "tiny_mesh.xml"
    path.write_text(xml)
    model = load_body(str(path))
    assert ET.fromstring(model.converted.xml()).find("asset/mesh").get("file") == str(tmp_path / "meshes" / "tet.obj")
    physics = mjcf.Physics.from_mjcf_model(model.mjcf())  # PyMJCF finds the mesh from the cache folder
    assert physics.model.nmesh == 1


def test_unusable_files_raise_body_error(tmp_path):
    missing = tmp_path / "missing.xml"
    with pytest.raises(BodyError, match="does not exist"):
        build_spec(str(missing))
    garbage = tmp_path / "garbage.xml"
    garbage.write_text("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody>")
    with pytest.raises(BodyError) as info:
        build_spec(str(garbage))
    assert str(garbage) in one_line(info.value)
    no_muscles = tmp_path / "motors.xml"
    no_muscles.write_text(tiny_arm_xml(muscle=False))
    with pytest.raises(BodyError, match="no muscle actuators"):
        build_spec(str(no_muscles))


def test_muscle_regions_from_names_and_tree():
    names = ["DELT1", "DELT1_l", "glmax1_r", "soleus_l", "IL_L1_r", "MF_m1s_l", "EO1_r", "rect_abd_l", "Ps_L1_VB_r"]
    assert muscle_regions(names) == ["arm_r", "arm_l", "leg_r", "leg_l", "back", "back", "abdomen", "abdomen", "torso"]
    assert muscle_regions(["mystery"]) == ["other"]
    tree = {"mystery": [("Full Body", "pelvis"), ("Full Body", "pelvis", "femur_l", "tibia_l")]}
    assert muscle_regions(["mystery"], tree) == ["leg_l"]


def test_myofullbody_regions_cover_every_muscle():
    model = load_body("myofullbody")
    regions = model.muscle_regions
    assert len(regions) == len(model.muscle_names) == 416
    assert "other" not in regions
    assert regions.count("arm_r") == regions.count("arm_l") == 63
    assert regions.count("leg_r") == regions.count("leg_l") == 40


# --------------------------------------------------------------------------- conversion


def _aligned(original, model, objtype, count: str, skip=("world",)):
    """Indices of the same-named objects in ``original`` and ``model``, in the original's order."""
    def names(m):
        return {mujoco.mj_id2name(m, objtype, i): i for i in range(getattr(m, count))}

    n0, n1 = names(original), names(model)
    assert set(n0) == set(n1), count
    keys = [k for k in n0 if k not in skip]
    return [n0[k] for k in keys], [n1[k] for k in keys]


def _compile_converted(converted):
    root = converted.to_mjcf()
    if converted.is_free:  # the arena adds the free joint; put it back where it was
        body = root.find("body", converted.root_body)
        body.insert("freejoint", 0, name=converted.free_joint)
        body.pos, body.quat = converted.root_pos, converted.root_quat
    return mjcf.Physics.from_mjcf_model(root).model._model


def _compile_in_arena(name):
    from sms.envs.arenas import FloorArena
    from sms.envs.walker import MuscleWalker

    walker = MuscleWalker(body=name, name="w")
    arena = FloorArena()
    arena.attach_walker(walker)
    return mjcf.Physics.from_mjcf_model(arena.mjcf_model)


@pytest.mark.parametrize("name", ["myolegs", "myofullbody"])
def test_conversion_keeps_the_physics(name):
    spec = build_spec(name)
    with conversion._quiet():
        original = spec.compile()
    converted = convert_spec(spec)
    model = _compile_converted(converted)
    obj = mujoco.mjtObj

    i0, i1 = _aligned(original, model, obj.mjOBJ_BODY, "nbody")
    np.testing.assert_allclose(model.body_mass[i1], original.body_mass[i0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(model.body_inertia[i1], original.body_inertia[i0], rtol=1e-5, atol=1e-10)

    i0, i1 = _aligned(original, model, obj.mjOBJ_JOINT, "njnt")
    np.testing.assert_allclose(model.jnt_range[i1], original.jnt_range[i0], atol=1e-6)
    np.testing.assert_array_equal(model.jnt_type[i1], original.jnt_type[i0])

    i0, i1 = _aligned(original, model, obj.mjOBJ_ACTUATOR, "nu")
    assert i1 == list(range(model.nu)) == i0  # same actuator order: the walker's action vector lines up
    for field in ("gainprm", "biasprm", "dynprm", "lengthrange", "ctrlrange"):
        values, expected = getattr(model, f"actuator_{field}"), getattr(original, f"actuator_{field}")
        np.testing.assert_allclose(values[i1], expected[i0], rtol=1e-6, atol=1e-9, err_msg=field)
    assert converted.muscles == tuple(original.actuator(i).name for i in i0)  # myo-sim: every actuator a muscle

    d0, d1 = mujoco.MjData(original), mujoco.MjData(model)
    mujoco.mj_forward(original, d0)
    mujoco.mj_forward(model, d1)
    i0, i1 = _aligned(original, model, obj.mjOBJ_TENDON, "ntendon")
    np.testing.assert_allclose(d1.ten_length[i1], d0.ten_length[i0], atol=1e-6)

    # Attached to the floor arena as composer does it (free joint on the attachment frame):
    # the same constants, including those that depend on where the free joint sits.
    arena = _compile_in_arena(name).model._model
    names = [original.body(i).name for i in range(1, original.nbody)]
    np.testing.assert_allclose([arena.body(f"w/{n}").mass[0] for n in names], original.body_mass[1:], rtol=1e-9)
    np.testing.assert_allclose(arena.actuator_acc0, original.actuator_acc0, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(arena.actuator_gainprm, original.actuator_gainprm, rtol=1e-6)
    np.testing.assert_allclose(arena.dof_invweight0, original.dof_invweight0, rtol=1e-4, atol=1e-8)
    assert arena.opt.cone == original.opt.cone and arena.opt.noslip_iterations == original.opt.noslip_iterations


def test_conversion_output_is_an_entity():
    spec = build_spec("myolegs")
    converted = convert_spec(spec)
    root = ET.fromstring(converted.xml())
    assert not list(root.iter("frame"))
    assert root.find("visual") is None and root.find("statistic") is None
    worldbody = root.find("worldbody")
    assert [el.tag for el in worldbody] == ["body"]  # floor, room, lights, cameras are the arena's
    root_body = worldbody.find("body")
    assert not [j for j in root_body if j.tag == "freejoint"]
    assert root_body.get("pos") is None and converted.root_pos == (0.0, 0.0, 1.0)  # moved to the origin
    classes = [d.get("class") for d in root.iter("default") if d.get("class")]
    assert len(classes) == len(set(classes)) and "main" not in classes
    for mesh in root.iter("mesh"):
        assert mesh.get("file").startswith("/")


def test_frames_and_duplicate_classes_are_rewritten_exactly():
    xml = """
    <mujoco>
      <default>
        <default class="a"><geom material="m1" density="500"/></default>
        <default class="a"><geom material="m2" density="500"/></default>
      </default>
      <asset><material name="m1"/><material name="m2"/></asset>
      <worldbody>
        <body name="b" pos="0 0 1" childclass="a">
          <frame pos="0.1 0.2 0.3" quat="0.7071068 0.7071068 0 0">
            <geom name="g" type="box" size="0.1 0.2 0.05" pos="0.1 0 0"/>
            <site name="s" pos="0 0.1 0"/>
            <body name="c" pos="0 0 0.2" childclass="main">
              <joint name="j" type="hinge" axis="0 0 1"/>
              <geom name="h" type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
            </body>
          </frame>
        </body>
      </worldbody>
    </mujoco>"""
    out, meta = convert_xml(xml)
    assert meta["free_joint"] is None
    first_class_only = xml.replace('<default class="a"><geom material="m2" density="500"/></default>', "")
    reference = mujoco.MjModel.from_xml_string(first_class_only)
    converted = mjcf.Physics.from_mjcf_model(mjcf.from_xml_string(out)).model._model
    d0, d1 = mujoco.MjData(reference), mujoco.MjData(converted)
    mujoco.mj_forward(reference, d0)
    mujoco.mj_forward(converted, d1)
    for name in ("g", "h"):
        np.testing.assert_allclose(d1.geom(name).xpos, d0.geom(name).xpos, atol=1e-6)
        np.testing.assert_allclose(d1.geom(name).xmat, d0.geom(name).xmat, atol=1e-6)
    np.testing.assert_allclose(d1.site("s").xpos, d0.site("s").xpos, atol=1e-6)
    np.testing.assert_allclose(converted.body_mass, reference.body_mass, rtol=1e-6)

    different = xml.replace('material="m2" density="500"', 'material="m2" density="900"')
    with pytest.raises(ConversionError, match="defined twice"):
        convert_xml(different)


# --------------------------------------------------------------------------- cache


def test_cache_hit_is_fast_and_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("SMS_CACHE_DIR", str(tmp_path))
    spec = build_spec("myolegs")
    start = time.perf_counter()
    cold = convert_spec(spec)
    cold_s = time.perf_counter() - start
    assert cold.xml_path.parent == tmp_path / "mjcf"
    assert not [p for p in cold.xml_path.parent.iterdir() if p.name.startswith(".")]  # no temp files left

    conversion._MEMO.clear()
    calls = []
    monkeypatch.setattr(conversion, "convert_xml", lambda *a, **k: calls.append(1))
    start = time.perf_counter()
    warm = convert_spec(spec)
    warm_s = time.perf_counter() - start
    assert not calls  # served from disk
    assert warm.xml() == cold.xml() and warm.key == cold.key and warm.muscles == cold.muscles
    assert warm_s < cold_s and warm_s < 0.5


def test_cache_key_follows_the_content(tmp_path, monkeypatch):
    monkeypatch.setenv("SMS_CACHE_DIR", str(tmp_path))
    first = tmp_path / "a.xml"
    first.write_text(tiny_arm_xml())
    a = convert_spec(build_spec(str(first)))
    first.write_text(tiny_arm_xml().replace('range="0 2.5"', 'range="0 2.0"'))
    b = convert_spec(build_spec(str(first)))
    assert a.key != b.key and a.xml() != b.xml()
