"""Plots and overlays: non-empty PNGs, the model drawn where it projects, per-frame overlays and the MP4."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from apsojax import viz
from apsojax.body import Body, BodyDims, joint_positions, zero_pose
from apsojax.cameras import project
from apsojax.render import render_sequence, render_silhouettes, ring_cameras

SIZE = (160, 120)
FRAMES = 3


def _png(path) -> np.ndarray:
    assert path.is_file() and path.stat().st_size > 1000
    img = cv2.imread(str(path))
    assert img is not None and img.std() > 1.0  # not a blank image
    return img


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 3-frame rendered sequence (no mocap, no IK: fast) and the poses it was drawn with."""
    body = Body.create()
    cams = ring_cameras(4, image_size=SIZE, f=150.0, target=(0.0, 0.0, 850.0))
    poses = np.tile(zero_pose(), (FRAMES, 1))
    poses[:, 2] = 950.0
    poses[:, 0] = [0.0, 40.0, 80.0]
    poses[:, 23] = [0.0, 0.2, 0.4]  # alpha10: the left leg swings out
    seq = render_sequence(tmp_path_factory.mktemp("viz") / "seq", body, cams, poses, noise_sigma=0.0, blur_sigma=0.0)
    return seq, body, cams, poses


def test_plot_error_writes_png(tmp_path):
    rng = np.random.default_rng(0)
    errors = {"hpso": 50 + 5 * rng.normal(size=(3, 8)), "apso": 45 + 5 * rng.normal(size=(3, 8))}
    out = viz.plot_error(errors, np.arange(1, 9), tmp_path / "sub" / "err.png", title="test")
    img = _png(out)
    assert img.shape[1] > img.shape[0]
    with pytest.raises(ValueError, match="frames"):
        viz.plot_error(errors, np.arange(3), tmp_path / "bad.png")


def test_plot_inertia_writes_png(tmp_path):
    levels = np.random.default_rng(1).integers(0, 3, size=(2, 6, 12))
    _png(viz.plot_inertia(levels, np.arange(1, 7), tmp_path / "inertia.png"))
    # one trial, flat PSO's single step, custom names
    _png(viz.plot_inertia(levels[:1, :, :1], np.arange(1, 7), tmp_path / "one.png", step_names=["all"]))


def test_draw_model_marks_where_the_body_projects(scene):
    seq, body, cams, poses = scene
    grey = seq.image(0, 1)
    out = viz.draw_model(grey, body, cams, 1, poses[0])
    assert out.shape == (SIZE[1], SIZE[0], 3) and out.dtype == np.uint8
    changed = np.any(out != cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), axis=2)
    # the drawing sits on the model: near the silhouette, and not elsewhere
    sil = render_silhouettes(body, cams, poses[0])[1] > 0
    near = cv2.dilate(sil.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert changed.sum() > 50
    assert changed[near].mean() > 0.2 and not changed[~near].any()
    # joints are drawn in the model colour at their projections
    uv, valid = project(cams, joint_positions(body, poses[0]))
    u, v = np.round(np.asarray(uv[1, 0])).astype(int)  # pelvis
    assert bool(valid[1, 0]) and tuple(out[v, u]) == viz.MODEL_COLOR
    assert np.array_equal(grey, seq.image(0, 1))  # input untouched


def test_draw_model_truth_in_its_own_colour(scene):
    seq, body, cams, poses = scene
    truth = np.asarray(joint_positions(body, poses[0])) + np.array([0.0, 0.0, 300.0])  # joints shifted up
    out = viz.draw_model(seq.image(0, 0), body, cams, 0, poses[0], truth=truth, truth_color=(255, 0, 255))
    assert np.all(out == (255, 0, 255), axis=2).any()
    with pytest.raises(ValueError, match="camera images"):
        viz.draw_model(np.zeros((10, 10), np.uint8), body, cams, 0, poses[0])


def test_overlay_frames_writes_pngs_and_mp4(scene, tmp_path):
    seq, body, cams, poses = scene
    frames = np.arange(FRAMES)
    truth = np.asarray(seq.ground_truth)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        files = viz.overlay_frames(seq, body, cams, poses, frames, tmp_path / "ov", truth=truth)
    pngs = [f for f in files if f.suffix == ".png"]
    assert [p.name for p in pngs] == [f"frame_{f:06d}.png" for f in frames]
    for p in pngs:
        img = _png(p)
        assert img.shape == (2 * SIZE[1], 2 * SIZE[0], 3)  # 4 views tiled 2 x 2
    mp4 = tmp_path / "ov" / "overlay.mp4"
    if any("video writer" in str(w.message) for w in caught):
        assert mp4 not in files  # the writer did not open: skipped with a warning
    else:
        assert files[-1] == mp4 and mp4.stat().st_size > 0
        cap = cv2.VideoCapture(str(mp4))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        assert n in (0, FRAMES)  # 0: a backend that cannot read back what it wrote


def test_overlay_frames_skips_mp4_when_writer_fails(scene, tmp_path, monkeypatch):
    seq, body, cams, poses = scene

    class Closed:
        def __init__(self, *a, **k):
            pass

        def isOpened(self):
            return False

        def release(self):
            pass

    monkeypatch.setattr(viz.cv2, "VideoWriter", Closed)
    with pytest.warns(UserWarning, match="no MP4"):
        files = viz.overlay_frames(seq, body, cams, poses[:1], [0], tmp_path / "ov")
    assert [f.suffix for f in files] == [".png"]


def test_overlay_run_reads_a_run_directory(scene, tmp_path):
    from apsojax.results import RunWriter

    seq, body, cams, poses = scene
    run = tmp_path / "run"
    with RunWriter(run, FRAMES - 1, body=BodyDims()) as w:
        for f in range(1, FRAMES):
            pose = np.stack([poses[f], poses[f] + 10.0])  # two trials
            joints = np.stack([np.asarray(joint_positions(body, p)) for p in pose])
            ones = np.ones((2, 12), np.int32)
            rec = (pose, joints, np.zeros(2), ones, ones, ones, np.ones(2, np.int32), 0 * ones, ones)
            extra = (np.ones((2, 4), bool), np.zeros(2, bool), np.zeros(2, bool), np.zeros(2), np.zeros((2, 8)))
            w.append(f, rec + extra, 0.1)  # + views, lost, recovered, fitness_z, memory
    files = viz.overlay_run(run, seq, tmp_path / "out", trial=1, mp4=False)
    assert [f.name for f in files] == ["frame_000001.png", "frame_000002.png"]
    (run / "body.yaml").unlink()  # now estimated from the ground truth at the start frame
    assert len(viz.overlay_run(run, seq, tmp_path / "out2", mp4=False)) == 2
    with pytest.raises(IndexError):
        viz.overlay_run(run, seq, tmp_path / "out3", trial=2)
    with pytest.raises(FileNotFoundError, match="summary.json"):
        viz.overlay_run(tmp_path, seq, tmp_path / "out4")


@pytest.mark.parametrize("size", [(544, 960), (640, 480)])
def test_tile_label_is_drawn_once_and_fits(size):
    # a portrait view of a real capture (large text scale) and a small landscape one
    w, h = size
    grey = np.full((h, w, 3), 128, np.uint8)
    tile = viz.tile_views([grey], ["cam01  frame 12  123 mm  and a long tail that must fit"])
    white = np.argwhere((tile > 180).all(-1))
    dark = np.argwhere((tile < 100).all(-1))
    assert len(white) and len(dark)
    # the outline hugs the white text: no second, offset copy of the string beyond it
    assert dark[:, 1].max() <= white[:, 1].max() + 4 and dark[:, 1].min() >= white[:, 1].min() - 4
    assert white[:, 1].max() < w - 1 and white[:, 0].max() < h // 4
