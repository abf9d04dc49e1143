"""Sequences from mocap with a render body unlike the tracked model (small images, 3 frames)."""

from __future__ import annotations

import numpy as np
import pytest

from apsojax.body import SEGMENT_NAMES, BodyDims
from apsojax.mocap import joints15, load_bvh, load_clip
from apsojax.render import ring_cameras
from apsojax.sequence import load_sequence
from apsojax.synth import camera_target, floor_height, render_dims, sequence_from_bvh

SIZE = (160, 120)
FRAMES = 3


@pytest.fixture(scope="module")
def walk(cmu_path, tmp_path_factory):
    bvh = cmu_path / "02_01.bvh"
    joints, _ = load_clip(bvh)
    joints = joints[:FRAMES]
    cams = ring_cameras(4, image_size=SIZE, f=150.0, target=camera_target(joints), height=floor_height(joints) + 1700.0)
    out = tmp_path_factory.mktemp("synth") / "walk"
    # one IK start per frame: a single compiled fit (the default 8 starts compile a second program)
    seq = sequence_from_bvh(bvh, out, max_frames=FRAMES, cameras=cams, seed=3, progress=False, ik_starts=1)
    return bvh, out, seq


def test_loads_back_with_mocap_ground_truth(walk):
    bvh, out, seq = walk
    again = load_sequence(out)
    assert again.n_frames == FRAMES and again.fps == 30.0 and again.image_size == SIZE
    assert again.has_backgrounds
    # 120 fps -> 30 fps from file frame 1: file frames 1, 5, 9
    want = joints15(load_bvh(bvh), [1, 5, 9])
    np.testing.assert_allclose(np.asarray(again.ground_truth), want, atol=1e-3)
    assert "02_01.bvh" in again.source and "IK residual" in again.source


def test_readme_and_render_files(walk):
    _, out, seq = walk
    text = (out / "README.md").read_text()
    assert "mocap.cs.cmu.edu" in text and "NSF EIA-0196217" in text and "02_01.bvh" in text
    assert "differs from apsojax's default model" in text
    assert np.load(out / "render_poses.npy").shape == (FRAMES, 31)
    assert not (out.parent / "walk.partial").exists()


def test_rendered_body_differs_from_tracked_model(walk):
    _, out, seq = walk
    drawn = BodyDims.from_yaml(out / "render_body.yaml")
    tracked = BodyDims.from_joints(np.asarray(seq.ground_truth[0]))  # what Tracker.for_sequence uses
    ratios = np.array([np.divide(drawn.radii[s], tracked.radii[s]) for s in SEGMENT_NAMES])
    assert np.all((ratios >= 0.85 - 1e-6) & (ratios <= 1.25 + 1e-6))
    assert np.mean(np.abs(ratios - 1.0) > 0.02) > 0.8  # nearly every radius differs
    assert drawn.radii["torso"][1] > 1.1 * tracked.radii["torso"][1]  # fatter torso
    for longer in ("foot", "hand"):
        assert drawn.lengths[longer] > 1.1 * tracked.lengths[longer]
    assert abs(drawn.lengths["head_radius"] / tracked.lengths["head_radius"] - 1.0) > 0.05
    # joint-placing lengths are the clip's, so the ground truth stays reachable
    assert abs(drawn.lengths["thigh"] - tracked.lengths["thigh"]) < 5.0


def test_subject_is_in_every_view(walk):
    _, _, seq = walk
    for f in range(seq.n_frames):
        diff = np.abs(seq.images(f).astype(np.int16) - seq.backgrounds().astype(np.int16)) > 40
        assert diff.reshape(4, -1).any(1).all()


def test_warns_when_the_subject_is_cut_off(walk, cmu_path, tmp_path):
    _, _, seq = walk
    j = np.asarray(seq.ground_truth)
    narrow = ring_cameras(4, image_size=SIZE, f=400.0, target=camera_target(j), height=floor_height(j) + 1700.0)
    with pytest.warns(UserWarning, match="touches an image border"):
        s = sequence_from_bvh(
            cmu_path / "02_01.bvh",
            tmp_path / "narrow",
            max_frames=FRAMES,
            cameras=narrow,
            seed=3,
            progress=False,
            ik_starts=1,
        )
    assert "WARNING" in (s.path / "README.md").read_text()


def test_render_dims_deterministic_in_seed(walk):
    _, _, seq = walk
    j = np.asarray(seq.ground_truth)
    a, b, c = render_dims(j, 0), render_dims(j, 0), render_dims(j, 1)
    assert a.dims == b.dims and a.dims != c.dims
    assert a.radius_factors["lupperarm"] == a.radius_factors["rupperarm"]  # left/right symmetric


def test_refuses_to_overwrite(walk, cmu_path):
    _, out, _ = walk
    with pytest.raises(FileExistsError):
        sequence_from_bvh(cmu_path / "02_01.bvh", out, max_frames=1, progress=False)


@pytest.mark.parametrize(
    "kw, word",
    [({"clutter": "medium"}, "clutter"), ({"shadow": -0.1}, "shadow"), ({"exposure_drift": 2.0}, "exposure_drift")],
)
def test_bad_looks_fail_before_the_fit(cmu_path, tmp_path, kw, word):
    with pytest.raises(ValueError, match=word):
        sequence_from_bvh(cmu_path / "02_01.bvh", tmp_path / "s", max_frames=1, progress=False, **kw)
    assert not (tmp_path / "s").exists() and not (tmp_path / "s.partial").exists()
