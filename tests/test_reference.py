"""Motion references: importers, retargeting, looping/phase/resampling, the committed walking reference."""
import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sms.envs.reference import DATA_DIR, Reference, ReferenceError, load_reference
from sms.envs.reference import deepmimic

WALK_TXT = DATA_DIR / "humanoid3d_walk.txt"
RUN_TXT = DATA_DIR / "humanoid3d_run.txt"
GAIT_CSV = DATA_DIR / "myosuite_sample_gait_cycle.csv"


# ------------------------------------------------------------------ DeepMimic
def test_deepmimic_walk_clip_facts():
    clip = deepmimic.load_clip(WALK_TXT)
    assert clip.num_frames == 39 and clip.loop
    assert clip.dt == pytest.approx(1 / 30, rel=1e-3)
    pos = deepmimic.skeleton_keypoints(clip)
    travel = pos["root"][-1] - pos["root"][0]
    assert travel[0] == pytest.approx(1.2386, abs=1e-3)  # x forward, as the clip's root
    assert travel[0] / ((clip.num_frames - 1) * clip.dt) == pytest.approx(0.98, abs=0.01)
    # z up: the head is above the root, the feet below; right is -y
    assert (pos["head"][:, 2] > pos["root"][:, 2] + 0.3).all()
    assert abs(pos["heel_r"][:, 2].min()) < 0.01 and (pos["heel_r"][:, 2] < 0.35).all() and (pos["hip_r"][:, 1] < pos["hip_l"][:, 1]).all()


def test_deepmimic_zero_pose_stands_upright():
    clip = deepmimic.load_clip(WALK_TXT)
    for k in clip.rotations:
        clip.rotations[k] = np.broadcast_to(np.eye(3), clip.rotations[k].shape).copy()
    pos = deepmimic.skeleton_keypoints(clip)
    sole = pos["root"][0, 2] - pos["heel_r"][0, 2]
    assert sole == pytest.approx(deepmimic.SOLE_HEIGHT, abs=1e-6)
    assert pos["wrist_r"][0, 2] < pos["elbow_r"][0, 2] < pos["shoulder_r"][0, 2]


@pytest.mark.parametrize("content,needle", [
    ("{not json", "not a DeepMimic JSON clip"),
    (json.dumps({"Loop": "wrap"}), "'Frames'"),
    (json.dumps({"Loop": "sometimes", "Frames": [[0.0] * 44] * 2}), "valid choices: wrap, none, clamp"),
    (json.dumps({"Loop": "wrap", "Frames": [[0.03] * 44, [0.03] * 43]}), "frame 1 has 43 values"),
    (json.dumps({"Loop": "wrap", "Frames": [[0.03] + [0.0] * 43, [0.03] + [0.0] * 43]}), "quaternion is zero"),
])
def test_deepmimic_malformed_clip_names_the_problem(tmp_path, content, needle):
    p = tmp_path / "bad.txt"
    p.write_text(content)
    with pytest.raises(ReferenceError) as e:
        deepmimic.load_clip(p)
    assert needle in str(e.value) and str(p) in str(e.value)


@pytest.fixture(scope="module")
def ik():
    from sms.envs.reference.retarget import IKModel

    return IKModel("sms_human")


def test_other_clip_retargets(ik):
    """The run clip (a second DeepMimic clip) retargets onto sms_human within a few cm."""
    from sms.envs.reference.retarget import retarget_deepmimic

    clip = deepmimic.load_clip(RUN_TXT)
    ref = retarget_deepmimic(clip, ik, frames=slice(0, 3), iterations=30, first_iterations=120)
    assert ref.num_frames == 3 and len(ref.keypoint_names) == 20
    assert ref.provenance["ik_residual_max_cm"] < 3.0
    # every joint angle within its range
    b = ik.physics.bind(ik.joints)
    lo, hi = b.range[:, 0], b.range[:, 1]
    limited = b.limited.astype(bool)
    assert ((ref.qpos[:, limited] >= lo[limited] - 1e-3) & (ref.qpos[:, limited] <= hi[limited] + 1e-3)).all()
    # running: knee flexed more than in the neutral pose
    knee = ref.joint_names.index("knee_angle_r")
    assert ref.qpos[:, knee].max() > 0.2


def test_retarget_keypoints_reaches_reachable_targets(ik):
    """Targets from a known pose of the model itself are reached (IK residual ~ 0)."""
    from sms.envs.reference.retarget import retarget_keypoints

    names = ["hip_r", "hip_l", "knee_r", "knee_l", "ankle_r", "ankle_l", "heel_r", "heel_l", "toe_r", "toe_l"]
    targets = {n: np.repeat(ik.neutral_keypoints[n][None] + np.array([0.1, 0.0, 0.0]), 2, axis=0) for n in names}
    ref = retarget_keypoints(targets, dt=0.02, ik=ik, iterations=20, first_iterations=150)
    assert ref.provenance["ik_residual_max_cm"] < 0.5
    with pytest.raises(ReferenceError, match="valid choices"):
        retarget_keypoints({"nose": np.zeros((2, 3)), **targets}, dt=0.02, ik=ik)


# ------------------------------------------------------ committed reference
def test_committed_walk_reference_and_provenance():
    ref = load_reference()
    assert ref.num_frames == 39 and ref.loop
    assert ref.duration == pytest.approx(38 / 30, rel=1e-3)
    assert ref.mean_speed == pytest.approx(0.98, abs=0.01)
    assert set(ref.keypoint_names) >= {"pelvis", "hip_r", "knee_l", "ankle_r", "heel_l", "toe_r", "lumbar", "thorax",
                                       "head", "shoulder_r", "elbow_l", "wrist_r"}
    prov = ref.provenance
    assert prov["source_package"] == "pybullet==3.2.7"
    assert prov["source_sha256"] == hashlib.sha256(WALK_TXT.read_bytes()).hexdigest()
    assert prov["retargeted_to"] == "sms_human" and prov["ik_residual_max_cm"] < 2.0
    # the knee flexes in swing (peak 50-80 deg) and the hip flexes and extends
    knee = np.degrees(ref.qpos[:, ref.joint_names.index("knee_angle_r")])
    hip = np.degrees(ref.qpos[:, ref.joint_names.index("hip_flexion_r")])
    assert 50 < knee.max() < 80 and hip.max() > 20 and hip.min() < 0


def test_loop_phase_and_continuous_root():
    ref = load_reference()
    T, off = ref.duration, ref.cycle_offset
    assert off[0] == pytest.approx(1.24, abs=0.01) and off[2] == 0.0
    for t in (0.1, 0.77):
        a, b = ref.frame(t), ref.frame(t + 2 * T)
        np.testing.assert_allclose(b.root_pos, a.root_pos + 2 * off, atol=1e-9)
        np.testing.assert_allclose(b.keypoints, a.keypoints + 2 * off, atol=1e-9)
        np.testing.assert_allclose(b.qpos, a.qpos, atol=1e-12)
        assert b.phase == pytest.approx(a.phase) == pytest.approx(t / T)
    # continuous across the cycle boundary
    eps = 1e-6
    np.testing.assert_allclose(ref.frame(T - eps).root_pos, ref.frame(T + eps).root_pos, atol=1e-4)
    np.testing.assert_allclose(ref.frame(T - eps).qpos, ref.frame(T + eps).qpos, atol=1e-4)


def test_resample_to_control_rate_keeps_the_cycle():
    ref = load_reference()
    r = ref.resample(0.02)
    assert r.dt == pytest.approx(ref.duration / 63)
    assert r.duration == pytest.approx(ref.duration)
    assert r.mean_speed == pytest.approx(ref.mean_speed, rel=1e-9)
    np.testing.assert_allclose(r.frame(0.5).qpos, ref.frame(0.5).qpos, atol=0.02)
    with pytest.raises(ReferenceError, match="dt > 0"):
        ref.resample(0.0)


def test_save_load_round_trip_and_bad_files(tmp_path):
    ref = load_reference()
    out = ref.save(tmp_path / "r.npz")
    back = load_reference(out)
    np.testing.assert_array_equal(back.qpos, ref.qpos)
    assert back.joint_names == ref.joint_names and (tmp_path / "r.json").is_file()
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ReferenceError, match="junk.npz: not a reference"):
        load_reference(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", qpos=np.zeros((3, 2)))
    with pytest.raises(ReferenceError, match="missing array"):
        load_reference(tmp_path / "partial.npz")
    with pytest.raises(ReferenceError, match="no such reference file"):
        load_reference(tmp_path / "nope.npz")
    bad = ref.qpos.copy()
    bad[5, 0] = np.nan
    with pytest.raises(ReferenceError, match="non-finite qpos at frame 5"):
        Reference(dt=ref.dt, joint_names=ref.joint_names, qpos=bad, root_pos=ref.root_pos, root_quat=ref.root_quat,
                  keypoint_names=ref.keypoint_names, keypoints=ref.keypoints)


def _still(ref: Reference, at=(0.3, -0.2)) -> Reference:
    """A still two-frame stance: the clip's first joint angles, its pelvis moved to ``at`` (x, y)."""
    f = ref.frame(0.0)
    shift = np.array([at[0] - f.root_pos[0], at[1] - f.root_pos[1], 0.0])
    return Reference(dt=ref.dt, joint_names=ref.joint_names, qpos=np.stack([f.qpos] * 2),
                     root_pos=np.stack([f.root_pos + shift] * 2), root_quat=np.stack([f.root_quat] * 2),
                     keypoint_names=ref.keypoint_names, keypoints=np.stack([f.keypoints + shift] * 2), loop=False)


def test_gait_initiation_starts_still_and_becomes_the_clip():
    from sms.envs.reference import gait_initiation

    clip = load_reference()
    still = _still(clip)
    init = gait_initiation(still, clip, start_phase=0.2, seconds=1.0, walk_seconds=4.0)
    assert not init.loop and init.duration == pytest.approx(5.0, abs=clip.dt)
    f0, s0 = init.frame(0.0), still.frame(0.0)
    np.testing.assert_allclose(f0.qpos, s0.qpos, atol=1e-12)
    np.testing.assert_allclose(f0.keypoints, s0.keypoints, atol=1e-12)
    # it starts (nearly) still: finite differences over its first 33 ms, in which the blend weight reaches 0.003
    clip_speed = max(np.abs(clip.frame(t).qvel).max() for t in np.arange(0, clip.duration, clip.dt))
    assert np.abs(f0.root_vel).max() < 0.01 and np.abs(f0.qvel).max() < 0.05 * clip_speed
    # after the initiation it is the clip at clip time start + tau - seconds / 2, its pelvis on the stance's
    t0 = 0.2 * clip.duration
    move = np.array([*(s0.root_pos[:2] - clip.frame(t0).root_pos[:2]), 0.0])
    for tau in (33 * init.dt, 80 * init.dt):  # (frame times past 1 s: no interpolation between frames)
        f, c = init.frame(tau), clip.frame(t0 + tau - 0.5)
        np.testing.assert_allclose(f.qpos, c.qpos, atol=1e-9)
        np.testing.assert_allclose(f.root_pos, c.root_pos + move, atol=1e-9)
        np.testing.assert_allclose(f.keypoints, c.keypoints + move, atol=1e-9)
        ahead = clip.frame(t0 + tau - 0.5 + init.dt).root_pos  # (velocities: differences to the next frame)
        np.testing.assert_allclose(f.root_vel, (ahead - c.root_pos) / init.dt, atol=1e-9)
        assert f.phase == pytest.approx(c.phase, abs=1e-9)  # the gait's phase, not the time over the frames
    # the walking speed grows from 0 to the clip's
    speeds = [np.linalg.norm(init.frame(t).root_vel[:2]) for t in (0.1, 0.5, 0.9, 1.5)]
    assert speeds[0] < 0.1 < speeds[1] < speeds[2] and speeds[3] == pytest.approx(clip.mean_speed, rel=0.3)
    shorter = gait_initiation(still, clip, start_phase=0.2, seconds=0.5, walk_seconds=4.0)
    assert np.linalg.norm(shorter.frame(0.5).root_vel[:2]) > 2 * np.linalg.norm(init.frame(0.5).root_vel[:2])
    resampled = init.resample(0.02)  # the phases go along
    assert resampled.phase(2.0) == pytest.approx(init.phase(2.0), abs=0.02)
    with pytest.raises(ReferenceError, match="phase in \\[0, 1\\)"):
        gait_initiation(still, clip, start_phase=1.0, seconds=1.0)
    with pytest.raises(ReferenceError, match="seconds >= 0"):
        gait_initiation(still, clip, start_phase=0.2, seconds=-1.0)
    with pytest.raises(ReferenceError, match="phases must be one number in \\[0, 1\\) per frame"):
        Reference(dt=clip.dt, joint_names=clip.joint_names, qpos=clip.qpos, root_pos=clip.root_pos,
                  root_quat=clip.root_quat, keypoint_names=clip.keypoint_names, keypoints=clip.keypoints,
                  phases=np.ones(clip.num_frames))


def test_batched_reference_phase_and_keypoints_match_the_reference():
    """The warp backend's :class:`BatchedReference` reads a gait initiation (per-frame phases, not looped)
    as :meth:`Reference.frame` does."""
    import torch

    from sms.envs.reference import gait_initiation
    from sms.envs.warp.tasks import BatchedReference

    clip = load_reference()
    init = gait_initiation(_still(clip), clip, start_phase=0.7, seconds=1.0, walk_seconds=3.0)
    for ref in (init, clip):
        batch = BatchedReference(ref, "cpu")
        t = torch.tensor([0.0, 0.37, 1.21, 2.9, 9.0], dtype=torch.float64)
        rows = torch.arange(len(ref.keypoint_names))
        frames = [ref.frame(float(x)) for x in t]
        np.testing.assert_allclose(batch.phase(t).numpy(), [f.phase for f in frames], atol=1e-9)
        np.testing.assert_allclose(batch.keypoints_at(t, rows).numpy(), np.stack([f.keypoints for f in frames]),
                                   atol=1e-9)
        np.testing.assert_allclose(batch.root_velocity_at(t).numpy(), np.stack([f.root_vel for f in frames]),
                                   atol=1e-9)


# ---------------------------------------------------------------- joint CSV
MYOLEGS_JOINTS = ["hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
                  "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_l", "ankle_angle_l"]


def test_myosuite_gait_cycle_csv():
    from sms.envs.reference.joint_csv import load_joint_csv

    ref = load_joint_csv(GAIT_CSV, fps=100.0, joint_names=MYOLEGS_JOINTS, ignore=["*_foot_relative_*", "osl_*"])
    assert ref.num_frames == 247
    hip = ref.qpos[:, ref.joint_names.index("hip_flexion_l")]
    assert hip[0] == pytest.approx(0.482554915)
    assert np.ptp(np.degrees(hip)) > 30  # a walking hip swings through ~40 deg
    assert ref.mean_speed > 0.5  # the pelvis velocity columns are integrated


def test_joint_csv_errors_name_the_place(tmp_path):
    from sms.envs.reference.joint_csv import load_joint_csv

    with pytest.raises(ReferenceError, match=r"column 8 'osl_knee_angle_r' is not a joint"):
        load_joint_csv(GAIT_CSV, fps=100.0, joint_names=MYOLEGS_JOINTS, ignore=["*_foot_relative_*"])
    p = tmp_path / "bad.csv"
    p.write_text("hip_flexion_r,knee_angle_r\n0.1,0.2\n0.1,abc\n")
    with pytest.raises(ReferenceError, match=r"line 3, column 'knee_angle_r': 'abc' is not a number"):
        load_joint_csv(p, fps=100.0, joint_names=MYOLEGS_JOINTS)
    with pytest.raises(ReferenceError, match="fps must be positive"):
        load_joint_csv(p, fps=0.0, joint_names=MYOLEGS_JOINTS)


# ---------------------------------------------------------------------- C3D
def _write_c3d(path, labels, points):
    import c3d

    w = c3d.Writer(point_rate=100.0)
    w.set_point_labels(labels)
    frames = []
    for f in range(points.shape[0]):
        p = np.zeros((len(labels), 5), dtype=np.float32)
        p[:, :3] = points[f]
        frames.append((p, np.zeros((0, 0), dtype=np.float32)))
    w.add_frames(frames)
    with open(path, "wb") as fh:
        w.write(fh)


def test_c3d_markers_to_keypoints(tmp_path):
    from sms.envs.reference.c3d_markers import load_c3d

    labels = ["LASI", "RASI", "RHEE"]
    pts = np.zeros((4, 3, 3))
    pts[:, 0] = [100.0, 200.0, 900.0]
    pts[:, 1] = [100.0, 0.0, 900.0]
    pts[:, 2, 0] = np.arange(4) * 10.0  # the heel moves 1 cm a frame along the lab's y (forward)
    pts[:, 2] = np.column_stack([np.zeros(4), np.arange(4) * 10.0, np.full(4, 50.0)])
    _write_c3d(tmp_path / "t.c3d", labels, pts)
    mapping = tmp_path / "m.yaml"
    mapping.write_text("units: mm\nup: z\nforward: y\nkeypoints:\n  pelvis: [LASI, RASI]\n  heel_r: RHEE\n")
    kp = load_c3d(tmp_path / "t.c3d", mapping)
    assert kp.dt == pytest.approx(0.01)
    np.testing.assert_allclose(kp.keypoints["pelvis"][0, 2], 0.9, atol=1e-6)
    np.testing.assert_allclose(kp.keypoints["heel_r"][:, 0], [0.0, 0.01, 0.02, 0.03], atol=1e-6)  # y -> +x
    bad = tmp_path / "bad.yaml"
    bad.write_text("keypoints:\n  pelvis: [LASI, NOPE]\n")
    with pytest.raises(ReferenceError, match="no marker 'NOPE'"):
        load_c3d(tmp_path / "t.c3d", bad)
    bad.write_text("keypoints:\n  nose: [LASI]\n")
    with pytest.raises(ReferenceError, match="'nose' is not a keypoint; valid choices"):
        load_c3d(tmp_path / "t.c3d", bad)
    (tmp_path / "x.c3d").write_bytes(b"garbage")
    with pytest.raises(ReferenceError, match="not a readable C3D"):
        load_c3d(tmp_path / "x.c3d", mapping)


# ------------------------------------------------------------------- script
def test_regeneration_script_bad_input_exit_2(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    res = subprocess.run([sys.executable, "scripts/make_walk_reference.py", "--clip", "moonwalk"],
                         capture_output=True, text=True, env=env, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "valid choices: walk, run" in lines[0]
