"""apsojax.capture: calibration readers (Pose2Sim TOML, EasyMocap, Qualisys, OpenCV), camera-name matching, size
reconciliation, the median background without a plate, and the import of real video (the Pose2Sim demo)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jax
import numpy as np
import pytest

from apsojax.cameras import CalibrationError, Cameras, project, save_calibration
from apsojax.capture import (
    CaptureError,
    calibration_report,
    import_capture,
    keypoint_person_mask,
    match_cameras,
    median_background,
    read_calibration,
    reprojection_errors,
    rig_geometry,
)
from apsojax.cli import main
from apsojax.sequence import load_sequence

CALIB = Path(__file__).resolve().parent / "data" / "pose2sim_calibration"
DEMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "pose2sim_demo"


def _toml_cameras(path):
    import tomllib

    data = tomllib.loads(Path(path).read_text())
    return {k: v for k, v in data.items() if "matrix" in v}


def _points(calib, n=40, seed=0):
    """World points (mm) around the rig centre, in front of every camera."""
    centre = rig_geometry(calib.cameras)["centre"]
    return centre + np.random.default_rng(seed).uniform(-600, 600, (n, 3))


def _cameras(calib):
    c = calib.cameras
    return Cameras.from_opencv(
        [x.name for x in c], [x.size for x in c], [x.K for x in c], [x.dist for x in c], [x.R for x in c],
        [x.t for x in c],
    )  # fmt: skip


# ------------------------------------------------------------------------------------------------ calibration


def test_toml_reader_units_and_projection():
    calib = read_calibration(CALIB / "Calib_scene.toml")
    raw = _toml_cameras(CALIB / "Calib_scene.toml")
    assert calib.format == "toml" and calib.names == tuple(raw)
    X = _points(calib)
    uv, valid = jax.jit(project)(_cameras(calib), X)  # one compiled program (op by op takes seconds)
    for i, (name, entry) in enumerate(raw.items()):
        cam = calib[name]
        assert cam.size == (1088, 1920)
        np.testing.assert_allclose(cam.t, np.asarray(entry["translation"]) * 1000.0)  # metres -> mm
        np.testing.assert_allclose(cam.R, cv2.Rodrigues(np.asarray(entry["rotation"]))[0])
        # the file's own numbers through OpenCV (metres) and apsojax's cameras (mm) give the same pixels
        ref, _ = cv2.projectPoints(
            (X / 1000.0).reshape(-1, 1, 3),
            np.asarray(entry["rotation"]),
            np.asarray(entry["translation"]),
            np.asarray(entry["matrix"]),
            np.asarray(entry["distortions"]),
        )
        assert bool(np.all(valid[i]))
        np.testing.assert_allclose(np.asarray(uv[i]), ref.reshape(-1, 2), atol=2e-3)


def test_rig_report_is_consistent():
    rows = calibration_report(read_calibration(CALIB / "Calib_scene.toml"))
    rig = rig_geometry(read_calibration(CALIB / "Calib_scene.toml").cameras)
    np.testing.assert_array_equal(rig["up_axis"], [0.0, 0.0, 1.0])  # Pose2Sim's calibration world is Z-up
    for r in rows:
        assert 2500 < r["rig_distance_mm"] < 5000 and r["axis_miss_mm"] < 300 and r["rig_depth_mm"] > 0
        u, v = r["rig_centre_px"]
        assert 0 <= u < 1088 and 0 <= v < 1920


def test_qualisys_reader_matches_pose2sim_conversion():
    qca = read_calibration(CALIB / "Calib.qca.txt")
    ref = read_calibration(CALIB / "Calib_qualisys.toml")
    assert qca.format == "qualisys" and len(qca.cameras) == len(ref.cameras) == 4
    for a, b in zip(qca.cameras, ref.cameras):
        assert a.size == b.size == (1088, 1920)
        np.testing.assert_allclose(a.K, b.K, atol=1e-6)
        np.testing.assert_allclose(a.R, b.R, atol=1e-6)
        np.testing.assert_allclose(a.t, b.t, atol=1e-3)
        np.testing.assert_allclose(a.dist[:4] / 64, b.dist[:4], atol=1e-9)  # Pose2Sim divides them by 64 too


def test_easymocap_reader_round_trip(tmp_path):
    src = read_calibration(CALIB / "Calib_scene.toml")
    names = [f"{i:02d}" for i in range(1, 5)]
    intri = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    intri.startWriteStruct("names", cv2.FILE_NODE_SEQ)
    for n in names:
        intri.write("", n)
    intri.endWriteStruct()
    for n, c in zip(names, src.cameras):
        intri.write(f"K_{n}", c.K)
        intri.write(f"dist_{n}", c.dist[None])
        if n != "04":  # EasyMocap files may leave the image size out
            intri.write(f"H_{n}", c.size[1])
            intri.write(f"W_{n}", c.size[0])
        extri.write(f"R_{n}", cv2.Rodrigues(c.R)[0])
        extri.write(f"Rot_{n}", c.R)
        extri.write(f"T_{n}", (c.t / 1000.0)[:, None])
    intri.release()
    extri.release()
    for given in (tmp_path, tmp_path / "intri.yml", tmp_path / "extri.yml"):
        got = read_calibration(given)
        assert got.format == "easymocap" and got.names == tuple(names)
        assert got.cameras[0].size == (1088, 1920) and got.cameras[3].size is None
    X = _points(src)
    for a, b in zip(got.cameras, src.cameras):
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        rv = cv2.Rodrigues(a.R)[0]
        ua = cv2.projectPoints(X.reshape(-1, 1, 3), rv, a.t, a.K, a.dist)[0]
        ub = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(b.R)[0], b.t, b.K, b.dist)[0]
        np.testing.assert_allclose(ua, ub, atol=1e-6)
    (tmp_path / "extri.yml").unlink()
    with pytest.raises(CalibrationError, match=r"extri\.yml: EasyMocap extrinsics file not found"):
        read_calibration(tmp_path / "intri.yml")


def test_opencv_calibration_through_the_existing_loader(tmp_path):
    cams = _cameras(read_calibration(CALIB / "Calib_scene.toml"))
    save_calibration(tmp_path / "calibration.yaml", cams)
    got = read_calibration(tmp_path / "calibration.yaml")
    assert got.format == "opencv" and got.names == cams.names
    np.testing.assert_allclose(got.cameras[2].t, np.asarray(cams.t[2]), rtol=1e-6)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.replace("translation = [ 0.2609", "translatio = [ 0.2609"), r"\[int_cam01_img\] is missing key"),
        (lambda s: s.replace("fisheye = false", "fisheye = true", 1), r"fisheye"),
        # a hostile review: the string was imported as a pinhole camera
        (lambda s: s.replace("fisheye = false", 'fisheye = "true"', 1), r"'fisheye' must be true or false"),
        (lambda s: s.replace("[int_cam02_img]", "[int_cam02_img"), r"could not parse as TOML"),
        (lambda s: s.replace("size = [ 1088.0", "size = [ 1088.5", 1), r"size must be two positive whole numbers"),
        (lambda s: s.replace("rotation = [ 1.678", "rotation = [ 'a', 1.678"), r"int_cam01_img.*R/rvec"),
    ],
)
def test_toml_errors_name_the_file(tmp_path, edit, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit((CALIB / "Calib_scene.toml").read_text()))
    with pytest.raises(CalibrationError, match=message) as e:
        read_calibration(bad)
    assert str(e.value).startswith(str(bad))


# ------------------------------------------------------------------------------------------------ names


def test_match_cameras():
    cal = ["int_cam01_img", "int_cam02_img", "int_cam10_img"]
    assert match_cameras(["cam01", "cam02"], cal) == {"cam01": "int_cam01_img", "cam02": "int_cam02_img"}
    assert match_cameras(["cam1", "cam10"], cal) == {"cam1": "int_cam01_img", "cam10": "int_cam10_img"}
    assert match_cameras(["Cam-1"], ["cam_1", "cam_2"]) == {"Cam-1": "cam_1"}
    assert match_cameras(["a", "b"], ["x", "y"], ["b=x", "a=y"]) == {"b": "x", "a": "y"}
    assert match_cameras(["cam01", "cam02"], cal, ["cam02"]) == {"cam02": "int_cam02_img"}
    with pytest.raises(
        CaptureError, match=r"'cam1' matches several cameras equally well: \['left_cam1', 'right_cam1'\]"
    ):
        match_cameras(["cam1"], ["left_cam1", "right_cam1"], where="calib.toml")
    with pytest.raises(CaptureError, match=r"calib.toml: no camera matches 'side'"):
        match_cameras(["side"], ["cam_1", "cam_2"], where="calib.toml")
    with pytest.raises(CaptureError, match=r"camera 'cam_1' matched by both 'cam1' and 'view_1'"):
        match_cameras(["cam1", "view_1"], ["cam_1", "cam_2"])
    with pytest.raises(CaptureError, match=r"no video or image folder 'cam03'"):
        match_cameras(["cam01"], cal, ["cam03"])


# ------------------------------------------------------------------------------------------------ sizes


def _write_toml(path, cams):
    lines = []
    for i, (name, (w, h), K) in enumerate(cams):
        lines += [
            f"[{name}]",
            f'name = "{name}"',
            f"size = [ {w}.0, {h}.0]",
            f"matrix = {[list(map(float, r)) for r in K]}",
            "distortions = [ 0.0, 0.0, 0.0, 0.0]",
            "rotation = [ 0.0, 0.0, 0.0]",
            f"translation = [ {0.1 * i:.1f}, 0.0, 3.0]",  # cameras apart: one place twice is refused
            "fisheye = false",
            "",
        ]
    path.write_text("\n".join(lines))


def _scene(w, h, t):
    """A calibrated frame: a smooth grey texture and a bright 8x8 block at rows 24..31, columns 40+t..47+t."""
    y, x = np.mgrid[0:h, 0:w]
    img = (90 + 40 * np.sin(x / 7.0) * np.cos(y / 9.0)).astype(np.uint8)
    img[24:32, 40 + t : 48 + t] = 250
    return img


def _video(path, frames):
    h, w = frames[0].shape
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h), False)
    if not out.isOpened():
        pytest.skip("OpenCV cannot write MJPG videos here")
    for f in frames:
        out.write(f)
    out.release()


def _block_centre(img):
    ys, xs = np.nonzero(img > 200)
    return float(xs.mean()), float(ys.mean())


@pytest.fixture
def two_sizes(tmp_path):
    """A 2-camera capture calibrated at 96x64: camA as calibrated, camB the calibrated frame halved into a
    48x40 letterbox (4 black rows top and bottom), 4 frames."""
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    _write_toml(tmp_path / "calib.toml", [("camA", (96, 64), K), ("camB", (96, 64), K)])
    vids = tmp_path / "videos"
    vids.mkdir()
    frames = [_scene(96, 64, t) for t in range(4)]
    _video(vids / "camA.avi", frames)
    boxed = []
    for f in frames:
        b = np.zeros((40, 48), np.uint8)
        b[4:36] = cv2.resize(f, (48, 32), interpolation=cv2.INTER_AREA)
        boxed.append(b)
    _video(vids / "camB.avi", boxed)
    return tmp_path, K


def test_size_reconciliation_letterbox(two_sizes):
    root, K = two_sizes
    res = import_capture(root / "videos", root / "calib.toml", root / "seq", progress=False, background_frames=4)
    seq = load_sequence(root / "seq")
    assert seq.image_size == (96, 64) and seq.n_frames == 4 and seq.has_backgrounds
    assert res.cameras[0]["fit"] == "as calibrated" and res.cameras[1]["fit"].startswith("letterbox: 4 px top")
    np.testing.assert_allclose(np.asarray(seq.cameras.K), np.stack([K, K]), rtol=1e-6)  # K unchanged at scale 1
    for f in (0, 3):
        a, b = seq.images(f)
        ca, cb = _block_centre(a), _block_centre(b)
        assert abs(ca[0] - (43.5 + f)) < 0.5 and abs(ca[1] - 27.5) < 0.5
        assert abs(cb[0] - ca[0]) < 0.75 and abs(cb[1] - ca[1]) < 0.75  # camB back on the calibrated frame

    half = import_capture(root / "videos", root / "calib.toml", root / "half", scale=0.5, progress=False,
                          frames="1:3", background_frames=4)  # fmt: skip
    s2 = half.sequence
    assert s2.image_size == (48, 32) and s2.n_frames == 2
    np.testing.assert_allclose(np.asarray(s2.cameras.K[1]), [[40, 0, 23.5], [0, 40, 15.5], [0, 0, 1]], rtol=1e-6)
    cx, _ = _block_centre(s2.images(0)[0])
    assert abs(cx - ((43.5 + 1 + 0.5) * 0.5 - 0.5)) < 0.5  # frame 0 of the import is the capture's frame 1


def _person_keypoints(x0: float, y0: float, h: float) -> np.ndarray:
    """A BODY_25B skeleton standing at (x0, y0) (top of the head), h pixels tall: (1, 25, 3)."""
    kp = np.zeros((25, 3))
    at = {0: (0, 0.06), 5: (-0.12, 0.18), 6: (0.12, 0.18), 7: (-0.15, 0.33), 8: (0.15, 0.33), 9: (-0.16, 0.47),
          10: (0.16, 0.47), 11: (-0.07, 0.5), 12: (0.07, 0.5), 13: (-0.07, 0.73), 14: (0.07, 0.73), 15: (-0.07, 0.97),
          16: (0.07, 0.97), 17: (0, 0.17), 18: (0, 0.0)}  # fmt: skip
    for j, (u, v) in at.items():
        kp[j] = (x0 + u * h, y0 + v * h, 0.9)
    return kp[None]


def test_keypoint_person_mask_covers_the_skeleton():
    kp = _person_keypoints(60.0, 10.0, 80.0)
    m = keypoint_person_mask(kp, (120, 100))
    assert m.shape == (100, 120) and m.dtype == bool
    for j in (0, 5, 9, 11, 15, 16, 18):
        assert m[int(kp[0, j, 1]), int(kp[0, j, 0])]
    assert m[40, 60] and not m[:, :25].any() and not m[:, 100:].any()  # the torso in, far sides out
    low = kp.copy()
    low[0, :, 2] = 0.05  # below the confidence: nobody
    assert (
        not keypoint_person_mask(low, (120, 100)).any()
        and not keypoint_person_mask(np.zeros((0, 25, 3)), (120, 100)).any()
    )


def test_median_background_excludes_a_person_who_stays():
    rng = np.random.default_rng(1)
    h, w, T = 48, 64, 20
    y, x = np.mgrid[0:h, 0:w]
    scene = 100 + 50 * np.sin(x / 5.0) * np.cos(y / 6.0)
    scene[4:12, 52:60] = 30.0  # a static bystander
    frames, exclude = [], np.zeros((T, h, w), bool)
    for t in range(T):
        f = scene.copy()
        x0 = 10 if t < 15 else 30  # stands at x 10..25 for 15 of 20 frames (the median shows him), then moves
        f[15:40, x0 : x0 + 15] = 200.0
        exclude[t, 13:42, x0 - 2 : x0 + 17] = True
        exclude[t, 2:14, 50:62] = True  # the bystander is masked too, in every frame
        frames.append(np.clip(f + rng.normal(0, 1.5, f.shape), 0, 255).astype(np.uint8))
    frames = np.stack(frames)
    plain = median_background(frames)
    masked = median_background(frames, exclude=exclude)
    stay = (slice(15, 40), slice(10, 25))
    assert np.abs(plain.median[stay].astype(int) - 200).mean() < 5  # the plain median shows him
    assert np.abs(masked.plate[stay] - scene[stay]).max() <= 6 and not masked.contaminated[stay].any()
    assert (
        np.abs(masked.plate[4:12, 52:60].astype(int) - 30).max() <= 6
    )  # never free: the plain median, the bystander kept
    with pytest.raises(ValueError, match="exclude must be"):
        median_background(frames, exclude=exclude[:3])


def test_import_with_keypoints_masks_the_person(tmp_path):
    """A person standing still in 8 of 12 frames of two cameras: in the plate without keypoints, not with."""
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    _write_toml(tmp_path / "calib.toml", [("camA", (96, 64), K), ("camB", (96, 64), K)])
    vids, kps = tmp_path / "videos", tmp_path / "pose"
    vids.mkdir()
    y, x = np.mgrid[0:64, 0:96]
    base = (90 + 40 * np.sin(x / 7.0) * np.cos(y / 9.0)).astype(np.uint8)
    for cam in ("camA", "camB"):
        frames = []
        (kps / f"{cam}_json").mkdir(parents=True)
        for t in range(12):
            x0 = 30.0 if t < 8 else 70.0
            f = base.copy()
            f[8:56, int(x0) - 6 : int(x0) + 6] = 230
            frames.append(f)
            people = [{"pose_keypoints_2d": _person_keypoints(x0, 6.0, 50.0)[0].ravel().tolist()}]
            (kps / f"{cam}_json" / f"{cam}.{t:04d}.json").write_text(json.dumps({"people": people}))
        _video(vids / f"{cam}.avi", frames)
    body = (slice(12, 50), slice(27, 33))
    plain = import_capture(vids, tmp_path / "calib.toml", tmp_path / "s0", progress=False, keypoints=False)
    res = import_capture(vids, tmp_path / "calib.toml", tmp_path / "s1", progress=False, keypoints=kps)
    found = import_capture(vids, tmp_path / "calib.toml", tmp_path / "s3", progress=False)  # ../pose beside videos
    assert plain.sequence.backgrounds()[0][body].mean() > 180  # the person is in the plain plate
    for c in range(2):
        assert np.abs(res.sequence.backgrounds()[c][body].astype(int) - base[body]).mean() < 12
        assert 0 < res.cameras[c]["background_person_masked"] < 0.5
    np.testing.assert_array_equal(found.sequence.backgrounds(), res.sequence.backgrounds())
    assert any("keypoints found in" in n for n in found.notes) and not any("keypoints" in n for n in plain.notes)
    with pytest.raises(CaptureError, match="no single keypoint folder for camera 'camB'"):
        (kps / "camB_json").rename(kps / "other")
        import_capture(vids, tmp_path / "calib.toml", tmp_path / "s2", progress=False, keypoints=kps)
    assert not (tmp_path / "s2").exists()


def test_size_reconciliation_refuses_a_guess(two_sizes):
    root, _ = two_sizes
    vids = root / "videos"
    frames = [cv2.resize(_scene(96, 64, t), (48, 40)) for t in range(4)]  # another aspect, no bands
    _video(vids / "camB.avi", frames)
    with pytest.raises(
        CaptureError, match=r"camB\.avi: frames are 48x40 but .*calib\.toml calibrates camera .camB. at 96x64.*--fit"
    ):
        import_capture(vids, root / "calib.toml", root / "seq", progress=False)
    assert not (root / "seq").exists() and not list(root.glob(".seq*"))
    res = import_capture(vids, root / "calib.toml", root / "seq", fit="stretch", progress=False, background_frames=4)
    assert res.sequence.image_size == (96, 64) and res.cameras[1]["fit"] == "stretch: resized"


def test_one_camera_entered_twice_is_refused_where_it_is_used(tmp_path):
    """A TOML whose camera table was copied under another name (a copy-paste slip: one place, one direction):
    importing both as cameras is refused naming the file; a copy no video uses does no harm."""
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    _write_toml(tmp_path / "calib.toml", [("cam1", (96, 64), K), ("cam2", (96, 64), K)])
    text = (tmp_path / "calib.toml").read_text()
    first = text[: text.index("[cam2]")]
    (tmp_path / "calib.toml").write_text(text + "\n" + first.replace("cam1", "copy"))
    for name in ("cam1", "cam2", "copy"):
        (tmp_path / "img" / name).mkdir(parents=True)
        for t in range(3):
            cv2.imwrite(str(tmp_path / "img" / name / f"{t:04d}.png"), _scene(96, 64, t // 2))
    calib = tmp_path / "calib.toml"
    with pytest.raises(CalibrationError, match=r"calib\.toml: cameras 'cam1' and 'copy' are one camera"):
        import_capture(tmp_path / "img", calib, tmp_path / "seq", fps=30, progress=False)
    assert not (tmp_path / "seq").exists()
    res = import_capture(tmp_path / "img", calib, tmp_path / "seq2", fps=30, cameras=["cam1", "cam2"], progress=False)
    assert res.sequence.camera_names == ("cam1", "cam2")


def test_mixed_calibrated_sizes_are_padded(tmp_path):
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    Ks = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    _write_toml(tmp_path / "calib.toml", [("cam1", (96, 64), K), ("cam2", (64, 48), Ks)])
    for name, (w, h) in (("cam1", (96, 64)), ("cam2", (64, 48))):
        (tmp_path / "img" / name).mkdir(parents=True)
        for t in range(3):
            cv2.imwrite(str(tmp_path / "img" / name / f"{t:04d}.png"), _scene(w, h, t // 2))
    res = import_capture(tmp_path / "img", tmp_path / "calib.toml", tmp_path / "seq", fps=30, progress=False)
    seq = res.sequence
    assert seq.image_size == (96, 64) and seq.fps == 30.0
    np.testing.assert_allclose(np.asarray(seq.cameras.K[1]), Ks, rtol=1e-6)  # padding at right/bottom keeps K
    img = seq.images(0)[1]
    assert img[48:].max() == 0 and img[:, 64:].max() == 0
    np.testing.assert_array_equal(img[:48, :64], _scene(64, 48, 0))
    assert any("padded with black" in n for n in res.notes)
    with pytest.raises(CaptureError, match=r"image folders carry no frame rate"):
        import_capture(tmp_path / "img", tmp_path / "calib.toml", tmp_path / "seq2", progress=False)


# ------------------------------------------------------------------------------------------------ background


def test_median_background_moving_square():
    rng = np.random.default_rng(0)
    h, w, T = 60, 90, 21
    y, x = np.mgrid[0:h, 0:w]
    scene = (100 + 50 * np.sin(x / 5.0) * np.cos(y / 6.0)).astype(np.float64)
    scene[5:15, 75:85] = 30.0  # a bystander who never moves: background
    frames = []
    for t in range(T):
        f = scene.copy()
        f[40:55, 4 * t : 4 * t + 10] = 230.0  # a person walking across: each pixel covered in < 3 of 21 frames
        j = int(round(3 * np.sin(t)))
        f[10:30, 30 + j : 50 + j] = 150 + rng.uniform(0, 100)  # one who stays, moving a little, colours changing
        frames.append(np.clip(f + rng.normal(0, 1.5, f.shape), 0, 255).astype(np.uint8))
    bg = median_background(np.stack(frames))
    err = np.abs(bg.plate.astype(int) - scene)
    assert err[40:55].max() <= 6 and err[5:15, 75:85].max() <= 6  # walker gone, bystander kept
    core = np.zeros((h, w), bool)
    core[10:30, 33:47] = True  # covered in every frame
    assert bg.contaminated[core].mean() > 0.95  # where the one who stays never left
    # the plate there is inpainted from around, nearer the hidden scene than the median (the person's colours)
    assert np.abs(bg.plate[core].astype(int) - scene[core]).mean() < 0.5 * np.abs(bg.median[core] - scene[core]).mean()
    np.testing.assert_array_equal(median_background(np.stack(frames), inpaint=False).plate, bg.median)
    assert bg.contaminated[40:55].mean() < 0.02 and not bg.contaminated[5:15, 75:85].any()
    assert 0.05 < bg.fraction < 0.12 and bg.frames == T and 1.0 <= bg.noise < 3.0


# ------------------------------------------------------------------------------------------------ the CLI


def test_cli_import(two_sizes, capsys):
    root, _ = two_sizes
    args = ["import", "--videos", str(root / "videos"), "--calibration", str(root / "calib.toml"), "--out"]
    # one camera cannot be tracked (a frame needs 2 views): refused, nothing written (a hostile review)
    assert main([*args, str(root / "one"), "--cameras", "camB", "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1 camera (camB); tracking needs 2 or more" in err[0] and not (root / "one").exists()
    assert main([*args, str(root / "seq"), "--scale", "0.5", "--cameras", "camB", "camA", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "camB" in out and "letterbox" in out and "contaminated" in out and "48x32" in out
    assert load_sequence(root / "seq").camera_names == ("camB", "camA")
    assert main([*args, str(root / "seq"), "--no-progress"]) == 1  # exists
    assert main(["import", "--videos", str(root / "videos"), "--calibration", str(root / "none.toml"),
                 "--out", str(root / "x")]) == 1  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "seq: exists" in err[0] and "none.toml: calibration file not found" in err[1]
    assert main([*args, str(root / "k"), "--keypoints", str(root / "nowhere"), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere: keypoints folder not found" in err[0] and not (root / "k").exists()
    assert main([*args, str(root / "k"), "--no-keypoints", "--no-progress"]) == 0


# ------------------------------------------------------------------------------------------------ the real demo


def _demo_readable() -> str | None:
    if not DEMO.is_dir():
        return f"{DEMO} is absent (the Pose2Sim demo lives in ../shared beside the checkout)"
    cap = cv2.VideoCapture(str(DEMO / "videos" / "cam01.mp4"))
    ok = cap.isOpened() and cap.read()[0]
    cap.release()
    return None if ok else f"OpenCV here cannot decode {DEMO / 'videos' / 'cam01.mp4'} (H.264)"


def _keypoints(cam: str, frames) -> np.ndarray:
    """The walker's OpenPose keypoints (confidence > 0.3, else NaN): the person with the tallest skeleton."""
    out = []
    for f in frames:
        people = json.loads((DEMO / "pose2d" / cam / f"{cam}.{f:04d}.json").read_text())["people"]
        kps = [np.asarray(p["pose_keypoints_2d"], np.float64).reshape(-1, 3) for p in people]
        p = max(kps, key=lambda a: np.ptp(a[a[:, 2] > 0.3, 1]) if (a[:, 2] > 0.3).sum() > 3 else 0.0)
        out.append(np.where(p[:, 2:] > 0.3, p[:, :2], np.nan))
    return np.concatenate(out)


def test_demo_import_end_to_end(tmp_path):
    reason = _demo_readable()
    if reason:
        pytest.skip(reason)
    res = import_capture(DEMO / "videos", DEMO / "calibration" / "Calib_scene.toml", tmp_path / "seq", scale=0.25,
                         frames=(0, 3), progress=False, background_frames=10)  # fmt: skip
    seq = load_sequence(tmp_path / "seq")
    assert seq.n_frames == 3 and seq.camera_names == ("cam01", "cam02", "cam03", "cam04")
    assert seq.image_size == (272, 480) and seq.fps == 60.0 and seq.has_backgrounds
    np.testing.assert_allclose(seq.up, [0.0, 0.0, 1.0])
    fits = [r["fit"] for r in res.cameras]
    assert fits[0].startswith("letterbox: 7 px top, 7 px bottom") and fits[2] == "as calibrated"
    assert [r["calibration"] for r in res.cameras] == [f"int_cam0{i}_img" for i in range(1, 5)]
    assert all(0.0 < r["contaminated"] < 0.15 for r in res.cameras)
    assert np.asarray(seq.cameras.K)[0, 0, 0] == pytest.approx(1671.5012 * 0.25, rel=1e-6)
    assert seq.images(2).shape == (4, 480, 272) and seq.images(2)[0, :3].mean() > 40  # the black bands are gone
    # the calibration explains the demo's 2D keypoints: leave-one-camera-out reprojection of triangulated ones
    calib = read_calibration(DEMO / "calibration" / "Calib_scene.toml")
    pts = {f"int_{c}_img": _keypoints(c, range(0, 100, 10)) for c in seq.camera_names}
    err = reprojection_errors(calib, pts)
    assert all(e["median_px"] < 25 and e["points"] > 100 for e in err.values()), err


def test_image_folders_must_hold_the_same_frames(tmp_path):
    """A frame missing from one camera's image folder would shift that camera's later frames against the others
    (a hostile review: imported, exit 0, with a note only); refused, naming the folder and the frame. Trailing
    frames one camera lacks are fine: the import stops at the shortest, as for videos."""
    K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])
    _write_toml(tmp_path / "calib.toml", [("camA", (96, 64), K), ("camB", (96, 64), K)])
    for cam in ("camA", "camB"):
        (tmp_path / "imgs" / cam).mkdir(parents=True)
        for t in range(5):
            cv2.imwrite(str(tmp_path / "imgs" / cam / f"frame_{t:06d}.png"), _scene(96, 64, t))
    (tmp_path / "imgs" / "camB" / "frame_000004.png").unlink()  # a trailing frame: fine
    res = import_capture(tmp_path / "imgs", tmp_path / "calib.toml", tmp_path / "ok", fps=25, progress=False,
                         background_frames=4)  # fmt: skip
    assert res.sequence.n_frames == 4
    (tmp_path / "imgs" / "camB" / "frame_000002.png").unlink()  # a gap: camB's frame 3 would pair with frame 2
    with pytest.raises(CaptureError, match=r"imgs/camB: lacks frame 2 \(3 files against camA's"):
        import_capture(tmp_path / "imgs", tmp_path / "calib.toml", tmp_path / "gap", fps=25, progress=False)
    assert not (tmp_path / "gap").exists()


def test_background_samples_of_unknown_length(tmp_path):
    from apsojax.capture import _background_samples, _Fit, _Source, _Target

    (tmp_path / "cam").mkdir()
    for t in range(37):
        cv2.imwrite(str(tmp_path / "cam" / f"{t:03d}.png"), np.full((8, 16), t, np.uint8))
    src = _Source("cam", tmp_path / "cam", "images", sorted((tmp_path / "cam").iterdir()))
    src.probe()
    src.count = None  # as a video stream that does not say how long it is: decoded through, every k-th kept
    ident = _Target(_Fit("same", (0, 0, 16, 8), (0, 0, 16, 8)), 1.0, 1.0, (16, 8), (0, 0, 16, 8))
    kept, bad, index = _background_samples(src, ident, 5, False)
    values = [int(k[0, 0]) for k in kept]
    assert len(values) == 5 and bad == 0 and values[0] == 0 and values[-1] >= 28 and values == sorted(values)
    assert index == values  # the frame indices of the samples (frame t is filled with t)


def test_the_import_report_is_read_in_one_place(tmp_path):
    """`read_import_report`: None for a sequence not imported, the mapping, or one line naming the file."""
    from apsojax.capture import CaptureError, read_import_report

    assert read_import_report(tmp_path) is None
    (tmp_path / "capture").mkdir()
    report = tmp_path / "capture" / "report.yaml"
    report.write_text("scale: 0.5\ncameras: []\n")
    assert read_import_report(tmp_path) == {"scale": 0.5, "cameras": []}
    for text in ("scale: [unclosed\n", "- a list\n"):
        report.write_text(text)
        with pytest.raises(CaptureError, match="report.yaml"):
            read_import_report(tmp_path)


def test_a_rig_kilometres_wide_is_refused(tmp_path):
    """A Pose2Sim TOML whose translations were written in mm instead of metres (a hostile review: imported, exit
    0, the cameras 3.4-3.9 km from the rig centre) is refused, naming the file and the unit; the real one passes."""
    import re

    from apsojax.capture import _check_rig_scale
    from apsojax.rigcal import read_toml, rig_geometry

    src = Path(__file__).parent / "data" / "pose2sim_calibration" / "Calib_scene.toml"
    cals = read_toml(src).cameras
    _check_rig_scale(src, cals, rig_geometry(cals)["centre"])  # the real rig: 3.4-3.9 m
    scale = lambda m: "translation = [" + ", ".join(str(float(x) * 1000) for x in m.group(1).split(",")) + "]"  # noqa: E731
    mm = tmp_path / "Calib_mm.toml"
    mm.write_text(re.sub(r"translation = \[([^\]]*)\]", scale, src.read_text()))
    cals = read_toml(mm).cameras
    with pytest.raises(
        CalibrationError, match=r"Calib_mm\.toml: cameras this far .* are no capture rig's .*\(metres for Pose2Sim"
    ):
        _check_rig_scale(mm, cals, rig_geometry(cals)["centre"])
