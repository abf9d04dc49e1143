"""Sequence folders: the example opens with the right metadata; broken folders fail with a message naming the
file; write_sequence round-trips."""

from __future__ import annotations

import re
import shutil
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from apsojax.cameras import CalibrationError, load_calibration
from apsojax.sequence import JOINT_NAMES, Sequence, SequenceError, load_sequence, write_sequence

CAMERAS = ("cam0", "cam1", "cam2", "cam3")


def test_joint_names():
    assert JOINT_NAMES == (
        "pelvis",
        "thorax",
        "head",
        "lshoulder",
        "lelbow",
        "lwrist",
        "rshoulder",
        "relbow",
        "rwrist",
        "lhip",
        "lknee",
        "lankle",
        "rhip",
        "rknee",
        "rankle",
    )


def test_load_example(example_path: Path):
    seq = load_sequence(example_path)
    assert isinstance(seq, Sequence)
    assert seq.path == example_path and seq.name == "example_walk"
    assert seq.fps == 30.0 and seq.n_frames == len(seq) == 30
    assert seq.camera_names == CAMERAS and seq.cameras.names == CAMERAS
    np.testing.assert_array_equal(seq.up, [0.0, 0.0, 1.0])
    assert seq.joint_names == JOINT_NAMES
    assert "CMU" in seq.source
    assert seq.image_size == (640, 480)
    assert seq.has_backgrounds and not seq.has_silhouettes
    gt = seq.ground_truth
    assert gt.shape == (30, 15, 3) and gt.dtype == np.float32 and np.isfinite(gt).all()
    assert isinstance(gt, np.memmap)  # mapped, not loaded
    np.testing.assert_array_equal(gt, np.load(example_path / "ground_truth" / "joints.npy"))
    images = seq.images(4)
    assert images.shape == (4, 480, 640) and images.dtype == np.uint8
    np.testing.assert_array_equal(images[2], seq.image(4, "cam2"))
    np.testing.assert_array_equal(images[2], seq.image(4, 2))
    np.testing.assert_array_equal(seq.images(-1), seq.images(29))
    plates = seq.backgrounds()
    assert plates.shape == (4, 480, 640) and plates.dtype == np.uint8 and seq.backgrounds() is plates
    assert seq.silhouettes(0) is None
    with pytest.raises(IndexError):
        seq.images(30)
    with pytest.raises(KeyError, match="cam9"):
        seq.image(0, "cam9")


def test_frames_are_lazy(example_path: Path, monkeypatch):
    seq = load_sequence(example_path)
    read = []
    original = Sequence.images
    monkeypatch.setattr(Sequence, "images", lambda self, f: read.append(f) or original(self, f))
    it = seq.frames(2, 12, 3)
    assert isinstance(it, types.GeneratorType) and read == []
    frame, images = next(it)
    assert frame == 2 and read == [2] and images.shape == (4, 480, 640)
    assert [f for f, _ in it] == [5, 8, 11] and read == [2, 5, 8, 11]
    assert [f for f, _ in seq.frames(27)] == [27, 28, 29]


# ---------------------------------------------------------------------------------------------- broken folders


def at(path: Path, message: str) -> str:
    """Regex for an error message that starts with the full path of the file at fault."""
    return re.escape(str(path)) + message


def make_copy(example: Path, tmp: Path, frames: int = 2, ground_truth: bool = True, backgrounds: bool = False) -> Path:
    """A small valid sequence in tmp: the example's yaml files and its first `frames` frames."""
    root = tmp / "seq"
    root.mkdir()
    meta = yaml.safe_load((example / "sequence.yaml").read_text())
    meta["frames"] = frames
    (root / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    shutil.copy(example / "calibration.yaml", root / "calibration.yaml")
    for cam in CAMERAS:
        (root / "images" / cam).mkdir(parents=True)
        for f in range(frames):
            shutil.copy(example / "images" / cam / f"{f:06d}.png", root / "images" / cam / f"{f:06d}.png")
    if ground_truth:
        (root / "ground_truth").mkdir()
        np.save(root / "ground_truth" / "joints.npy", np.load(example / "ground_truth" / "joints.npy")[:frames])
    if backgrounds:
        shutil.copytree(example / "backgrounds", root / "backgrounds")
    return root


def edit_meta(root: Path, **changes) -> None:
    meta = yaml.safe_load((root / "sequence.yaml").read_text())
    for key, value in changes.items():
        if value is None:
            meta.pop(key)
        else:
            meta[key] = value
    (root / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))


def test_small_copy_is_valid(example_path: Path, tmp_path: Path):
    seq = load_sequence(make_copy(example_path, tmp_path, backgrounds=True))
    assert seq.n_frames == 2 and seq.ground_truth.shape == (2, 15, 3) and seq.has_backgrounds


def test_missing_sequence_yaml(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    (root / "sequence.yaml").unlink()
    with pytest.raises(SequenceError, match=at(root / "sequence.yaml", ": file not found")):
        load_sequence(root)
    with pytest.raises(SequenceError, match="sequence folder not found"):
        load_sequence(tmp_path / "nowhere")


def test_bad_yaml(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    (root / "sequence.yaml").write_text("name: [unclosed\nfps: 30\n")
    with pytest.raises(SequenceError, match=r"sequence\.yaml: not valid YAML \(line"):
        load_sequence(root)
    (root / "sequence.yaml").write_text("- just\n- a list\n")
    with pytest.raises(SequenceError, match=r"sequence\.yaml: expected a mapping"):
        load_sequence(root)


@pytest.mark.parametrize(
    "changes,message",
    [
        ({"fps": None}, r"missing required key\(s\) \['fps'\]"),
        ({"name": 12}, "'name' must be a non-empty string"),
        ({"fps": -1.0}, "'fps' must be a frame rate"),
        ({"fps": "fast"}, "'fps' must be a frame rate"),
        ({"frames": 0}, "'frames' must be a positive integer"),
        ({"frames": 2.5}, "'frames' must be a positive integer"),
        ({"cameras": "cam0"}, "'cameras' must be a non-empty list"),
        ({"cameras": ["cam0", "cam0"]}, r"'cameras' lists \['cam0'\] more than once"),
        ({"up": [0.0, 0.0]}, "'up' must be a list of 3 finite numbers"),
        ({"up": [0.0, float("nan"), 1.0]}, "'up' must be a list of 3 finite numbers"),
        ({"up": [0.0, 0.0, 0.0]}, "'up' must not be the zero vector"),
        ({"joint_names": "pelvis"}, "'joint_names' must be a non-empty list"),
        ({"joint_names": list(JOINT_NAMES[:14])}, "'joint_names' has 14 names"),
        ({"source": 3}, "'source' must be text"),
        ({"fps": 1e-300}, "'fps' must be a frame rate from 0.01 to 10000"),
        ({"UP": [0.0, 1.0, 0.0]}, r"unknown key\(s\) 'UP' \(did you mean 'up'\?\)"),
        ({"fps": None, "fsp": 30.0}, r"unknown key\(s\) 'fsp' \(did you mean 'fps'\?\)"),
    ],
)
def test_bad_metadata(example_path: Path, tmp_path: Path, changes, message):
    root = make_copy(example_path, tmp_path)
    edit_meta(root, **changes)
    with pytest.raises(SequenceError, match=message) as info:
        load_sequence(root)
    assert "sequence.yaml" in str(info.value)


def test_unknown_metadata_key_warns(example_path: Path, tmp_path: Path):
    """A key like no known one is the user's own metadata: read past with a warning naming it."""
    root = make_copy(example_path, tmp_path)
    edit_meta(root, operator="jd", notes="take 3", source_fps=120)  # source_fps: near `source`, which is there
    with pytest.warns(UserWarning, match=r"ignoring unknown key\(s\) \['operator', 'notes', 'source_fps'\]"):
        seq = load_sequence(root)
    assert seq.fps == 30.0


def test_joint_names_without_ground_truth(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path, ground_truth=False)
    edit_meta(root, joint_names=["a", "b"], up=[0.0, 0.0, 2.0])
    seq = load_sequence(root)
    assert seq.joint_names == ("a", "b") and seq.ground_truth is None
    np.testing.assert_array_equal(seq.up, [0.0, 0.0, 1.0])  # normalised


def test_camera_without_calibration(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    edit_meta(root, cameras=[*CAMERAS, "cam9"])
    with pytest.raises(SequenceError, match="cam9") as info:
        load_sequence(root)
    assert str(root / "calibration.yaml") in str(info.value)


def test_missing_calibration_and_image_folder(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    shutil.rmtree(root / "images" / "cam1")
    with pytest.raises(SequenceError, match=at(root / "images" / "cam1", ": image folder of camera 'cam1' not found")):
        load_sequence(root)
    (root / "calibration.yaml").unlink()
    with pytest.raises(SequenceError, match=at(root / "calibration.yaml", ": file not found")):
        load_sequence(root)


def test_nan_in_calibration(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    text = (root / "calibration.yaml").read_text()
    (root / "calibration.yaml").write_text(text.replace("[[600.0, 0.0, 319.5]", "[[.nan, 0.0, 319.5]", 1))
    with pytest.raises((CalibrationError, SequenceError), match="NaN") as info:
        load_sequence(root)
    assert str(root / "calibration.yaml") in str(info.value)


def test_image_size_mismatch(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    png = root / "images" / "cam2" / "000000.png"
    cv2.imwrite(str(png), np.zeros((240, 320), np.uint8))
    with pytest.raises(SequenceError, match=at(png, ": image is 320x240 .* calibration.yaml says 640x480")):
        load_sequence(root)


def test_last_frame_missing(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    (root / "images" / "cam3" / "000001.png").unlink()
    with pytest.raises(SequenceError, match=at(root / "images" / "cam3" / "000001.png", ": file not found")):
        load_sequence(root)


def test_read_time_errors(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path, frames=4)
    seq = load_sequence(root)  # frames 1 and 2 are only looked at when read
    missing = root / "images" / "cam2" / "000001.png"
    missing.unlink()
    with pytest.raises(SequenceError, match=at(missing, ": file not found")):
        seq.images(1)
    with pytest.raises(SequenceError, match=at(missing, ": file not found")):
        seq.image(1, "cam2")
    corrupt = root / "images" / "cam0" / "000002.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    with pytest.raises(SequenceError, match=at(corrupt, ": could not read as an image")):
        seq.images(2)
    small = root / "images" / "cam1" / "000003.png"
    cv2.imwrite(str(small), np.zeros((480, 320), np.uint8))
    with pytest.raises(SequenceError, match=at(small, ": image is 320x480")):
        seq.images(3)


def test_bgr_frames_are_converted(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    grey = cv2.imread(str(root / "images" / "cam0" / "000001.png"), cv2.IMREAD_GRAYSCALE)
    bgr = np.stack([grey, (grey // 2), 255 - grey], axis=-1)
    cv2.imwrite(str(root / "images" / "cam0" / "000001.png"), bgr)
    np.testing.assert_array_equal(load_sequence(root).image(1, "cam0"), cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))


@pytest.mark.parametrize(
    "joints,message",
    [
        (np.zeros((2, 14, 3), np.float32), r"shape \(2, 14, 3\), expected \(frames, 15, 3\)"),
        (np.zeros((3, 15, 3), np.float32), r"shape \(3, 15, 3\)"),
        (np.full((2, 15, 3), np.nan, np.float32), "non-finite values"),
    ],
)
def test_bad_ground_truth(example_path: Path, tmp_path: Path, joints, message):
    root = make_copy(example_path, tmp_path)
    np.save(root / "ground_truth" / "joints.npy", joints)
    with pytest.raises(SequenceError, match=message) as info:
        load_sequence(root)
    assert str(root / "ground_truth" / "joints.npy") in str(info.value)


def test_one_nan_in_ground_truth(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path)
    gt = np.load(root / "ground_truth" / "joints.npy")
    gt[1, 7, 2] = np.nan
    np.save(root / "ground_truth" / "joints.npy", gt)
    with pytest.raises(SequenceError, match="non-finite values .* frame 1, joint 7"):
        load_sequence(root)


def test_float16_ground_truth_is_checked_without_overflow(example_path: Path, tmp_path: Path):
    """A float16 ground truth whose joints span more than float16's 65504 (a hostile review: the spread's
    overflow warning came before any message of ours); the suite turns warnings into errors."""
    root = make_copy(example_path, tmp_path)
    gt = np.load(root / "ground_truth" / "joints.npy").astype(np.float16)
    gt[0, 0] = [-40000.0, 0.0, 0.0]
    gt[0, 1] = [40000.0, 0.0, 0.0]
    np.save(root / "ground_truth" / "joints.npy", gt)
    seq = load_sequence(root)
    assert seq.ground_truth.dtype == np.float32 and seq.ground_truth[0, 1, 0] == 40000.0


def test_partial_backgrounds(example_path: Path, tmp_path: Path):
    root = make_copy(example_path, tmp_path, backgrounds=True)
    (root / "backgrounds" / "cam3.png").unlink()
    with pytest.raises(SequenceError, match=at(root / "backgrounds" / "cam3.png", ": background plate")):
        load_sequence(root)


# ---------------------------------------------------------------------------------------------------- writing


def test_write_sequence_round_trip(example_path: Path, tmp_path: Path):
    example = load_sequence(example_path)
    frames = [example.images(f) for f in range(3)]
    masks = [np.where(frame > 100, 255, 0).astype(np.uint8) for frame in frames]
    joints = np.asarray(example.ground_truth[:3])
    produced = []

    def stream():  # a generator, as a long sequence would be given
        for frame in frames:
            produced.append(1)
            yield frame

    seq = write_sequence(
        tmp_path / "out",
        name="round trip",
        fps=25,
        cameras=example.cameras,
        images=stream(),
        up=(0.0, 1.0, 0.0),
        backgrounds=example.backgrounds(),
        silhouettes=iter(masks),
        joints=joints,
        source="test: example frames 0..2",
    )
    assert len(produced) == 3
    again = load_sequence(tmp_path / "out")
    for s in (seq, again):
        assert s.name == "round trip" and s.fps == 25.0 and s.n_frames == 3
        assert s.camera_names == CAMERAS and s.joint_names == JOINT_NAMES
        assert s.source == "test: example frames 0..2"
        np.testing.assert_array_equal(s.up, [0.0, 1.0, 0.0])
        for f in range(3):
            np.testing.assert_array_equal(s.images(f), frames[f])
            np.testing.assert_array_equal(s.silhouettes(f), masks[f])
        np.testing.assert_array_equal(s.backgrounds(), example.backgrounds())
        np.testing.assert_array_equal(s.ground_truth, joints)
        for field in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(s.cameras, field), getattr(example.cameras, field))
    assert load_calibration(tmp_path / "out" / "calibration.yaml").names == CAMERAS

    with pytest.raises(FileExistsError):
        write_sequence(tmp_path / "out", name="x", fps=1, cameras=example.cameras, images=frames)


def test_write_sequence_checks_inputs(example_path: Path, tmp_path: Path):
    example = load_sequence(example_path)
    frame = example.images(0)
    with pytest.raises(ValueError, match=r"images\[1\]: expected \(C, H, W\) = \(4, 480, 640\) uint8"):
        write_sequence(tmp_path / "a", name="a", fps=1, cameras=example.cameras, images=[frame, frame[:2]])
    with pytest.raises(ValueError, match="no frames"):
        write_sequence(tmp_path / "b", name="b", fps=1, cameras=example.cameras, images=[])
    with pytest.raises(ValueError, match="'fps' must be a frame rate"):
        write_sequence(tmp_path / "c", name="c", fps=0, cameras=example.cameras, images=[frame])
    with pytest.raises(ValueError, match=r"joints: expected finite \(frames, 15, 3\)"):
        write_sequence(
            tmp_path / "d", name="d", fps=1, cameras=example.cameras, images=[frame], joints=np.zeros((2, 15, 3))
        )
    with pytest.raises(ValueError, match="silhouettes: ran out"):
        write_sequence(
            tmp_path / "e", name="e", fps=1, cameras=example.cameras, images=[frame, frame], silhouettes=[frame]
        )
    for name in "abde":  # an interrupted write leaves no sequence.yaml, so the folder does not open
        assert not (tmp_path / name / "sequence.yaml").exists()
