"""apsojax.mocap: BVH parsing, forward kinematics, the 15 joints, resampling, error handling."""

from __future__ import annotations

import numpy as np
import pytest

from apsojax.mocap import (
    BVH,
    JOINT_NAMES,
    BVHError,
    joints15,
    load_bvh,
    load_clip,
    resample,
    skeleton_kind,
    speeds,
)

# file -> (frames as in the file header, skeleton naming)
FILES = {
    "02_01.bvh": (344, "mb2"),
    "02_03.bvh": (174, "mb2"),
    "02_05.bvh": (1855, "mb2"),
    "07_01.bvh": (317, "mb2"),
    "09_01.bvh": (149, "mb2"),
    "135_04.bvh": (1316, "max"),
}

# limb bones (index pairs into JOINT_NAMES) that are rigid in the BVH skeletons
LIMBS = [(3, 4), (4, 5), (6, 7), (7, 8), (9, 10), (10, 11), (12, 13), (13, 14), (9, 12)]


@pytest.fixture(scope="module")
def walk(cmu_path) -> BVH:
    return load_bvh(cmu_path / "02_01.bvh")


@pytest.fixture(scope="module")
def kicks(cmu_path) -> BVH:
    return load_bvh(cmu_path / "135_04.bvh")


# ---------------------------------------------------------------------------------------------------------------
# Parsing the bundled files
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fname", sorted(FILES))
def test_parse_bundled(cmu_path, fname):
    n_frames, kind = FILES[fname]
    b = load_bvh(cmu_path / fname)
    assert b.n_frames == n_frames
    assert b.motion.shape == (n_frames, b.n_channels)
    assert b.frame_time == pytest.approx(0.0083333)
    assert b.fps == 120.0
    assert b.joint_names[0] == "Hips" and b.parents[0] == -1
    assert b.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert b.n_joints == 31 and b.n_channels == 6 + 30 * 3
    assert all(p < j for j, p in enumerate(b.parents))
    assert b.index("Head") in b.end_sites
    assert skeleton_kind(b) == kind
    j = joints15(b, [1, 2])
    assert j.shape == (2, 15, 3) and j.dtype == np.float32 and np.all(np.isfinite(j))


def test_per_joint_channel_order(kicks, walk):
    # 135_04: arm joints from the shoulder outwards use Z X Y; the rest Z Y X, as written in the file.
    zxy = ("Zrotation", "Xrotation", "Yrotation")
    zyx = ("Zrotation", "Yrotation", "Xrotation")
    for n in ("LeftShoulder", "LeftElbow", "LeftWrist", "RightShoulder", "RightElbow", "RightWrist"):
        assert kicks.channels[kicks.index(n)] == zxy
    for n in ("LeftCollar", "LeftHip", "LeftKnee", "lowerneck", "Head"):
        assert kicks.channels[kicks.index(n)] == zyx
    assert all(c == zyx for c in walk.channels[1:])


# ---------------------------------------------------------------------------------------------------------------
# Forward kinematics
# ---------------------------------------------------------------------------------------------------------------


def _rot(axis, deg):
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def test_fk_channel_order_is_multiplication_order(tmp_path):
    # A two-joint chain with Z X Y channels: child position = root + Rz @ Rx @ Ry @ offset.
    text = (
        "HIERARCHY\nROOT A\n{\n OFFSET 1 2 3\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        " JOINT B\n {\n  OFFSET 0 5 1\n  CHANNELS 3 Yrotation Xrotation Zrotation\n"
        "  End Site\n  {\n   OFFSET 2 0 0\n  }\n }\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 0.01\n10 20 30 30 -40 70 15 25 -35\n"
    )
    p = tmp_path / "chain.bvh"
    p.write_text(text)
    b = load_bvh(p)
    pos, ends = b.positions_with_end_sites()
    ga = _rot("Z", 30) @ _rot("X", -40) @ _rot("Y", 70)
    gb = ga @ _rot("Y", 15) @ _rot("X", 25) @ _rot("Z", -35)
    root = np.array([11, 22, 33.0])
    child = root + ga @ np.array([0, 5, 1.0])
    np.testing.assert_allclose(pos[0, 0], root, atol=1e-12)
    np.testing.assert_allclose(pos[0, 1], child, atol=1e-12)
    np.testing.assert_allclose(ends[1][0], child + gb @ np.array([2, 0, 0.0]), atol=1e-12)
    np.testing.assert_allclose(b.end_site_positions()[1], ends[1])


def test_walk_reproduces_example_ground_truth(walk, example_path):
    # example_walk was rendered from 02_01.bvh frames 101..217 step 4, frame index = motion line index with
    # the rest pose (line 0) counted.  Measured: exact (0.0 mm, float32) with R = R_c1 @ R_c2 @ R_c3.
    gt = np.load(example_path / "ground_truth" / "joints.npy")
    assert gt.shape == (30, 15, 3)
    ours = joints15(walk)[101:218:4]
    err = np.linalg.norm(ours - gt, axis=-1)
    assert err.max() <= 0.01, err.max()
    # same frames asked for directly
    np.testing.assert_array_equal(joints15(walk, range(101, 218, 4)), ours)
    # an off-by-one frame index would be ~30 mm off
    assert np.linalg.norm(joints15(walk)[102:219:4] - gt, axis=-1).max() > 10.0


def test_kicks_anatomy(kicks):
    j = joints15(kicks)
    assert j.shape == (1316, 15, 3)
    # rigid limbs: constant bone lengths to < 1 mm
    for a, c in LIMBS:
        L = np.linalg.norm(j[:, a] - j[:, c], axis=-1)
        assert np.ptp(L) < 1.0, (JOINT_NAMES[a], JOINT_NAMES[c], np.ptp(L))
        assert 150.0 < L[1] < 500.0
    f1 = j[1]
    assert 400.0 < f1[2, 2] - f1[0, 2] < 800.0  # head above pelvis
    assert f1[1, 2] > f1[0, 2] and f1[2, 2] > f1[1, 2]  # pelvis < thorax < head
    assert 700.0 < f1[0, 2] < 1100.0  # pelvis height
    assert f1[11, 2] < 200.0 and f1[14, 2] < 200.0  # ankles near the floor
    assert 250.0 < np.linalg.norm(f1[3] - f1[6]) < 500.0  # shoulder width
    # left is the subject's left: toes point along cross(left - right, up)
    left = (j[:, 9] - j[:, 12]) + (j[:, 3] - j[:, 6])
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    pos, ends = kicks.positions_with_end_sites()
    toes = np.stack([ends[kicks.index("LeftToe")], ends[kicks.index("RightToe")]], 1)
    toes = np.stack([toes[..., 0], -toes[..., 2], toes[..., 1]], -1) * 56.444
    feet = (toes - j[:, [11, 14]]).sum(1)
    feet[:, 2] = 0
    cos = (fwd * feet).sum(-1) / np.linalg.norm(fwd, axis=-1) / np.linalg.norm(feet, axis=-1)
    assert np.median(cos) > 0.9
    # fast kicks: ankle speeds near 10 m/s
    v = np.linalg.norm(np.gradient(j[1:], axis=0) * kicks.fps, axis=-1)
    assert 7000.0 < v[:, [11, 14]].max() < 14000.0


def test_joints15_axes_and_scale(walk):
    a = joints15(walk, [5], axes="bvh", scale_mm=1.0)[0]
    b = joints15(walk, [5])[0]
    np.testing.assert_allclose(b, np.stack([a[:, 0], -a[:, 2], a[:, 1]], -1) * 56.444, rtol=1e-5, atol=1e-3)
    with pytest.raises(ValueError):
        joints15(walk, axes="zup")


def test_missing_joint_is_named(walk):
    import copy

    b = copy.deepcopy(walk)
    b.joint_names[b.index("LeftForeArm")] = "Elbow_L"
    with pytest.raises(BVHError, match="LeftForeArm"):
        joints15(b)


# ---------------------------------------------------------------------------------------------------------------
# Resampling, clips, speeds
# ---------------------------------------------------------------------------------------------------------------


def test_resample_120_to_30_is_every_4th(walk):
    j = joints15(walk)
    r = resample(j, 120.0, 30.0)
    np.testing.assert_array_equal(r, j[::4])
    assert r.dtype == j.dtype
    # the file's own rate (1 / .0083333, snapped to 120) gives the same
    np.testing.assert_array_equal(resample(j, walk.fps, 30.0), j[::4])


def test_resample_linear():
    x = np.arange(5, dtype=np.float64)[:, None, None] * np.ones((1, 2, 3))  # 0..4 at 10 fps
    r = resample(x, 10.0, 25.0)  # samples at 0, 0.4, 0.8, ... source frames
    assert r.shape[0] == 11
    np.testing.assert_allclose(r[:, 0, 0], np.arange(11) * 0.4)
    np.testing.assert_array_equal(resample(x, 10.0, 10.0), x)


def test_load_clip(cmu_path, walk):
    j, fps = load_clip(cmu_path / "02_01.bvh")
    assert fps == 30.0 and j.dtype == np.float32
    np.testing.assert_array_equal(j, joints15(walk)[1::4])  # rest pose frame 0 skipped
    j2, fps2 = load_clip(cmu_path / "02_01.bvh", fps=None, start=101, stop=218)
    assert fps2 == 120.0 and j2.shape == (117, 15, 3)
    j3, _ = load_clip(cmu_path / "02_01.bvh", fps=30.0, start=101, stop=218)
    np.testing.assert_array_equal(j3, joints15(walk)[101:218:4])


def test_speeds():
    t = np.arange(10) / 30.0
    j = np.zeros((10, 15, 3))
    j[..., 0] = 1000.0 * t[:, None]  # 1 m/s along x
    s = speeds(j, 30.0)
    assert s.shape == (10,)
    np.testing.assert_allclose(s, 1000.0)
    assert speeds(j[:1], 30.0).tolist() == [0.0]


def test_speeds_walk_plausible(cmu_path):
    j, fps = load_clip(cmu_path / "02_01.bvh")
    s = speeds(j, fps)
    assert 500.0 < s.mean() < 2500.0  # walking: ~1-1.5 m/s


# ---------------------------------------------------------------------------------------------------------------
# Robust parsing / bad input
# ---------------------------------------------------------------------------------------------------------------

SMALL = (
    "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n"
    "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
    "\tJOINT Spine\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
    "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 1 0\n\t\t}\n\t}\n}\n"
    "MOTION\nFrames: 2\nFrame Time: 0.0333333\n"
    "0 0 0 0 0 0 0 0 0\n1 2 3 0 0 90 0 0 0\n"
)


def _write(tmp_path, text, name="x.bvh", newline="\n"):
    p = tmp_path / name
    p.write_bytes(text.replace("\n", newline).encode())
    return p


def test_small_file_crlf_and_spaces(tmp_path):
    a = load_bvh(_write(tmp_path, SMALL, "lf.bvh"))
    b = load_bvh(_write(tmp_path, SMALL.replace("\t", "    "), "crlf.bvh", "\r\n"))
    for x in (a, b):
        assert x.joint_names == ["Hips", "Spine"] and x.parents == [-1, 0]
        assert x.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
        assert x.n_frames == 2 and x.fps == pytest.approx(30.0, rel=1e-5)
    np.testing.assert_array_equal(a.motion, b.motion)
    p = a.world_positions()
    np.testing.assert_allclose(p[1, 1], [1, 2, 4], atol=1e-12)  # 90 deg about X: +Y -> +Z
    np.testing.assert_allclose(a.end_site_positions()[1][1], [1, 2, 5], atol=1e-12)


def test_missing_file(tmp_path):
    p = tmp_path / "nope.bvh"
    with pytest.raises(BVHError, match="nope.bvh"):
        load_bvh(p)


@pytest.mark.parametrize("cut", ["\tJOINT Spine", "\t\tOFFSET 0 1", "\t\tEnd Site", "}\nMOTION"])
def test_truncated_hierarchy(tmp_path, cut):
    text = SMALL[: SMALL.index(cut) + len(cut)]
    if cut.endswith("MOTION"):
        text = SMALL[: SMALL.index("MOTION")]
    p = _write(tmp_path, text, "trunc.bvh")
    with pytest.raises(BVHError, match="trunc.bvh"):
        load_bvh(p)


def test_truncated_motion(tmp_path):
    p = _write(tmp_path, SMALL.rsplit("1 2 3", 1)[0], "short.bvh")  # second frame line gone
    with pytest.raises(BVHError, match=r"short\.bvh.*Frames: 2.*1 motion line"):
        load_bvh(p)


def test_frame_count_mismatch(tmp_path):
    p = _write(tmp_path, SMALL.replace("Frames: 2", "Frames: 3"), "count.bvh")
    with pytest.raises(BVHError, match=r"count\.bvh.*Frames: 3"):
        load_bvh(p)


def test_wrong_value_count(tmp_path):
    p = _write(tmp_path, SMALL.replace("1 2 3 0 0 90 0 0 0", "1 2 3 0 0 90 0 0"), "vals.bvh")
    with pytest.raises(BVHError, match=r"vals\.bvh, line 20: frame 1 has 8 values, expected 9"):
        load_bvh(p)


def test_non_numeric_value(tmp_path):
    p = _write(tmp_path, SMALL.replace("1 2 3 0 0 90", "1 2 abc 0 0 90"), "nan.bvh")
    with pytest.raises(BVHError, match=r"nan\.bvh, line 20: non-numeric motion value 'abc'"):
        load_bvh(p)


def test_bad_channel_and_keyword(tmp_path):
    p = _write(tmp_path, SMALL.replace("Xrotation Yrotation\n", "Xrotation Wrotation\n"), "chan.bvh")
    with pytest.raises(BVHError, match=r"chan\.bvh, line 9: unknown channel 'Wrotation'"):
        load_bvh(p)
    p = _write(tmp_path, "HIERARCHY\nROOT Hips\n{\n\tOFSET 0 0 0\n}\n", "kw.bvh")
    with pytest.raises(BVHError, match=r"kw\.bvh, line 4: expected 'OFFSET'"):
        load_bvh(p)
    p = _write(tmp_path, "", "empty.bvh")
    with pytest.raises(BVHError, match="empty.bvh"):
        load_bvh(p)


def test_bvherror_is_valueerror():
    assert issubclass(BVHError, ValueError)
