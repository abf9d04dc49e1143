"""Reference joints of real captures: TRC and OpenPose readers, person-choosing triangulation, the 15-joint map."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from apsojax import reference as ref
from apsojax.joints import JOINT_NAMES
from apsojax.rigcal import CameraCalibration


def _cams(n=4, size=(400, 600)):
    """n cameras on a ring of radius 3 m looking at (0, 0, 900) mm, Z up, with a little distortion."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = np.array([3000 * np.cos(a), 3000 * np.sin(a), 1500.0])
        z = np.array([0.0, 0.0, 900.0]) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = np.array([[500.0, 0, size[0] / 2], [0, 500.0, size[1] / 2], [0, 0, 1]])
        cams.append(CameraCalibration(f"c{i}", size, K, np.array([0.05, -0.01, 0, 0, 0]), R, -R @ c))
    return cams


def _project(cam, X):
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
    return uv.reshape(-1, 2)


def test_read_trc_units_and_layout(tmp_path):
    names = ["RHip", "LHip"]
    rows = [[1, 0.0, 0.1, 0.9, -1.4, 0.2, 0.9, -1.4], [2, 1 / 60, 0.11, 0.91, -1.39, 0.21, 0.91, -1.39]]
    text = (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\n"
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
        "60\t60\t2\t2\tm\t60\t0\t2\n"
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows)
    )
    (tmp_path / "x.trc").write_text(text)
    trc = ref.read_trc(tmp_path / "x.trc")
    assert trc.names == tuple(names) and trc.rate == 60.0 and list(trc.frame_numbers) == [1, 2]
    np.testing.assert_allclose(trc.markers, np.asarray([r[2:] for r in rows]).reshape(2, 2, 3) * 1000.0)
    (tmp_path / "bad.trc").write_text("not a trc\n")
    with pytest.raises(ref.ReferenceError, match="bad.trc"):
        ref.read_trc(tmp_path / "bad.trc")


def test_triangulation_chooses_the_person_seen_by_all_and_drops_bad_views(tmp_path):
    rng = np.random.default_rng(0)
    cams = _cams()
    person = rng.normal([0, 0, 1000], [150, 150, 400], (3, 25, 3))  # 3 frames x 25 keypoints
    bystander = person + np.array([1500.0, 800.0, 0.0])
    dets = []
    for i, c in enumerate(cams):
        frames = []
        for f in range(3):
            p = np.concatenate([_project(c, person[f]), np.full((25, 1), 0.9)], 1)
            b = np.concatenate([_project(c, bystander[f]), np.full((25, 1), 0.95)], 1)
            if i == 2:
                p[5, :2] += 80.0  # one view far off for keypoint 5: it must be dropped
                p[7, 2] = 0.0  # undetected
            people = [b, p] if i < 2 else [p]  # the (more confident) bystander listed first in two views
            frames.append(np.stack(people))
        dets.append(frames)
    # round trip through OpenPose JSON files
    for i, frames in enumerate(dets):
        d = tmp_path / f"c{i}"
        d.mkdir()
        for f, people in enumerate(frames):
            data = {"people": [{"pose_keypoints_2d": p.ravel().tolist()} for p in people]}
            (d / f"c{i}.{f:04d}.json").write_text(json.dumps(data))
    read = [ref.read_openpose(tmp_path / f"c{i}") for i in range(len(cams))]
    np.testing.assert_allclose(read[0][1], dets[0][1])
    X, chosen = ref.triangulate_people(cams, read)
    np.testing.assert_allclose(X, person, atol=0.5)
    assert (chosen[:, :2] == 1).all() and (chosen[:, 2:] == 0).all()


def test_joints15_mapping():
    pts = np.arange(25 * 3, dtype=float).reshape(25, 3)
    j = ref.joints15(pts)
    n = ref.BODY_25B.index
    assert j.shape == (15, 3)
    np.testing.assert_allclose(j[JOINT_NAMES.index("pelvis")], (pts[n("LHip")] + pts[n("RHip")]) / 2)
    np.testing.assert_allclose(j[JOINT_NAMES.index("thorax")], pts[n("Neck")])
    np.testing.assert_allclose(j[JOINT_NAMES.index("head")], (pts[n("LEar")] + pts[n("REar")]) / 2)
    np.testing.assert_allclose(j[JOINT_NAMES.index("rknee")], pts[n("RKnee")])
    pts[n("LEar")] = np.nan  # one ear unknown: the head from the head top and the nose
    np.testing.assert_allclose(ref.joints15(pts)[2], (pts[n("Head")] + pts[n("Nose")]) / 2)


def test_to_calibrated_pixels_letterbox_and_resize():
    # the demo's case: the 1088 x 1920 frame scaled by 1080/1088 into 1080 x 1920 with 7-row black bands
    kp = np.array([[539.5, 959.5, 0.7], [-0.5, 6.5, 1.0]])
    out = ref.to_calibrated_pixels(kp, (1080, 1920), (1088, 1920))
    np.testing.assert_allclose(out[0, :2], [543.5, 959.5], atol=0.6)
    np.testing.assert_allclose(out[1, :2], [-0.5, -0.5], atol=1e-9)
    assert out[0, 2] == 0.7
    np.testing.assert_allclose(ref.to_calibrated_pixels(kp, (544, 960), (1088, 1920))[1, :2], [-0.5, 13.5])
