"""Synthetic rendering: the camera ring, cone silhouettes, grey images and sequence folders (small images)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from apsojax.body import DOF_INDEX, Body, joint_positions, segment_axes, zero_pose
from apsojax.cameras import Cameras
from apsojax.render import render_grey, render_sequence, render_silhouettes, ring_cameras, textured_background

SIZE = (160, 120)
MILD_DIST = (-0.05, 0.01, 0.0005, -0.0005, 0.0)


def _project(cams: Cameras, c: int, X) -> np.ndarray:
    """cv2.projectPoints of world points in camera c: (P, 2) pixels."""
    rvec = cv2.Rodrigues(np.asarray(cams.R[c], dtype=np.float64))[0]
    uv, _ = cv2.projectPoints(
        np.asarray(X, dtype=np.float64).reshape(-1, 3),
        rvec,
        np.asarray(cams.t[c], dtype=np.float64),
        np.asarray(cams.K[c], dtype=np.float64),
        np.asarray(cams.dist[c], dtype=np.float64),
    )
    return uv.reshape(-1, 2)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a > 0, b > 0
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.fixture(scope="module")
def body() -> Body:
    return Body.create()


@pytest.fixture(scope="module")
def cams() -> Cameras:
    return ring_cameras(n=4, radius=4000.0, height=1700.0, image_size=SIZE, f=150.0, dist=MILD_DIST)


@pytest.fixture(scope="module")
def standing() -> np.ndarray:
    pose = zero_pose()
    pose[2] = 900.0
    # Arms and a leg moved off the torso, so the limbs have their own silhouette parts.
    pose[DOF_INDEX["alpha4"]] = 0.4
    pose[DOF_INDEX["beta5"]] = -0.8
    pose[DOF_INDEX["beta10"]] = -0.4
    pose[DOF_INDEX["beta11"]] = 0.6
    pose[DOF_INDEX["gamma1"]] = 0.3
    return pose


# ------------------------------------------------------------------------------------------------ ring_cameras


def test_ring_cameras_look_at_target():
    target = (100.0, -50.0, 950.0)
    cams = ring_cameras(
        n=5, radius=3500.0, height=1600.0, target=target, image_size=SIZE, f=150.0, jitter_deg=5.0, seed=3
    )
    assert cams.n == 5 and cams.names == tuple(f"cam{i}" for i in range(5)) and cams.image_size == SIZE
    K = np.asarray(cams.K)
    for c in range(cams.n):
        uv = _project(cams, c, target)[0]
        np.testing.assert_allclose(uv, K[c, :2, 2], atol=1.0)
        np.testing.assert_allclose(K[c, :2, 2], [(SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2])
        # Upright: a point above the target is higher in the image (smaller v), not rolled sideways.
        above = _project(cams, c, np.add(target, (0.0, 0.0, 500.0)))[0]
        assert above[1] < uv[1] - 10 and abs(above[0] - uv[0]) < 1.0
    centers = np.asarray(cams.centers, dtype=np.float64)
    np.testing.assert_allclose(np.linalg.norm(centers[:, :2] - target[:2], axis=1), 3500.0, rtol=1e-5)
    np.testing.assert_allclose(centers[:, 2], 1600.0, atol=0.1)
    gaps = np.linalg.norm(centers[:, None] - centers[None], axis=-1)[np.triu_indices(cams.n, 1)]
    assert gaps.min() > 1000.0


def test_ring_cameras_jitter_is_seeded():
    a = ring_cameras(n=3, jitter_deg=4.0, seed=1)
    b = ring_cameras(n=3, jitter_deg=4.0, seed=1)
    c = ring_cameras(n=3, jitter_deg=4.0, seed=2)
    np.testing.assert_array_equal(np.asarray(a.R), np.asarray(b.R))
    assert not np.allclose(np.asarray(a.R), np.asarray(c.R))


# ------------------------------------------------------------------------------------------------- silhouettes


def test_silhouettes_contain_joints(body, cams, standing):
    masks = render_silhouettes(body, cams, standing)
    assert masks.shape == (cams.n, SIZE[1], SIZE[0]) and masks.dtype == np.uint8
    assert set(np.unique(masks)) == {0, 255}
    joints = np.asarray(joint_positions(body, standing))
    for c in range(cams.n):
        assert (masks[c] > 0).sum() > 100
        ij = np.round(_project(cams, c, joints)).astype(int)
        assert np.all(masks[c][ij[:, 1], ij[:, 0]] == 255), f"camera {c}: a joint projects outside the silhouette"


def test_silhouettes_match_projected_surface(body, cams, standing):
    """Every point of every cone's surface lands in the silhouette (to 1 px), under lens distortion."""
    rng = np.random.default_rng(0)
    starts, ends = (np.asarray(a, dtype=np.float64) for a in segment_axes(body, standing))
    radii = np.asarray(body.seg_radii, dtype=np.float64)
    pts = []
    for s, e, (r0, r1) in zip(starts, ends, radii):
        a = (e - s) / np.linalg.norm(e - s)
        u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        t, phi = rng.uniform(0, 1, (2, 300))
        phi *= 2 * np.pi
        r = (r0 + (r1 - r0) * t)[:, None]
        pts.append(s + t[:, None] * (e - s) + r * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
    pts = np.concatenate(pts)
    masks = render_silhouettes(body, cams, standing, supersample=2)
    for c in range(cams.n):
        grown = cv2.dilate(masks[c], np.ones((3, 3), np.uint8))
        ij = np.round(_project(cams, c, pts)).astype(int)
        assert np.all(grown[ij[:, 1], ij[:, 0]] == 255)
        # and the silhouette is not much bigger than the surface's image
        splat = np.zeros_like(masks[c])
        splat[ij[:, 1], ij[:, 0]] = 255
        splat = cv2.morphologyEx(splat, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        assert (masks[c] > 0).sum() < 1.3 * (cv2.dilate(splat, np.ones((3, 3), np.uint8)) > 0).sum()


def test_silhouettes_supersample_agrees(body, cams, standing):
    a = render_silhouettes(body, cams, standing)
    b = render_silhouettes(body, cams, standing, supersample=3)
    assert all(_iou(a[c], b[c]) > 0.85 for c in range(cams.n))
    with pytest.raises(ValueError, match="supersample"):
        render_silhouettes(body, cams, standing, supersample=0)


def test_silhouettes_follow_the_body(body, cams, standing):
    moved = standing.copy()
    moved[1] += 300.0
    a = render_silhouettes(body, cams, standing)
    b = render_silhouettes(body, cams, moved)
    for c in range(cams.n):
        assert (b[c] > 0).sum() > 100
        assert _iou(a[c], b[c]) < 0.5


def _camera_at(center, forward, size=SIZE, f=150.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    forward = np.asarray(forward, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(forward, right), forward])
    K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1]])
    return K, R, -R @ np.asarray(center, dtype=np.float64)


def test_silhouettes_camera_looking_away_or_inside(body, standing):
    away = _camera_at((4000.0, 0.0, 1700.0), (1.0, 0.0, 0.0))  # the subject is behind it
    # Between the shins at knee height looking along +y: the pelvis and torso straddle the image plane
    # (left out), the left leg is in front of it (drawn).
    among = _camera_at((0.0, 0.0, 300.0), (0.0, 1.0, 0.0))
    sideways = _camera_at((4000.0, 0.0, 900.0), (0.0, 1.0, 0.0))  # the subject is far outside the view
    cams = Cameras.from_opencv(
        ["away", "among", "sideways"],
        SIZE,
        [k for k, _, _ in (away, among, sideways)],
        [np.zeros(5)] * 3,
        [r for _, r, _ in (away, among, sideways)],
        [t for _, _, t in (away, among, sideways)],
    )
    masks = render_silhouettes(body, cams, standing)
    assert masks.shape == (3, SIZE[1], SIZE[0])
    assert not masks[0].any() and not masks[2].any()
    assert masks[1].any() and set(np.unique(masks[1])) <= {0, 255}
    images = render_grey(body, cams, standing, seed=0)
    assert images.shape == (3, SIZE[1], SIZE[0])


# -------------------------------------------------------------------------------------------------- grey images


def test_textured_background():
    a = textured_background(SIZE, seed=4)
    assert a.shape == (SIZE[1], SIZE[0]) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, textured_background(SIZE, seed=4))
    assert not np.array_equal(a, textured_background(SIZE, seed=5))
    assert 90 < a.mean() < 150 and a.std() > 5
    high = textured_background(SIZE, seed=4, clutter="high")
    assert high.std() > a.std()
    with pytest.raises(ValueError, match="clutter"):
        textured_background(SIZE, clutter="medium")


def test_render_grey_deterministic_with_seed(body, cams, standing):
    kw = dict(seed=7, noise_sigma=2.0, blur_sigma=0.6, supersample=2)
    a = render_grey(body, cams, standing, **kw)
    assert a.shape == (cams.n, SIZE[1], SIZE[0]) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, render_grey(body, cams, standing, **kw))
    assert not np.array_equal(a, render_grey(body, cams, standing, **{**kw, "seed": 8}))


def test_render_grey_subject_differs_from_background(body, cams, standing):
    plate = textured_background(SIZE, seed=1)
    images = render_grey(body, cams, standing, background=plate)
    masks = render_silhouettes(body, cams, standing)
    kernel = np.ones((3, 3), np.uint8)
    for c in range(cams.n):
        inside = cv2.erode(masks[c], kernel) > 0
        outside = cv2.dilate(masks[c], kernel) == 0
        diff = np.abs(images[c].astype(int) - plate.astype(int))
        assert diff[inside].mean() > 25
        assert np.all(diff[outside] == 0)  # no noise or blur asked for: the plate is untouched
    # different segments get different greys
    assert len(np.unique(images[0][cv2.erode(masks[0], kernel) > 0])) >= 4
    with pytest.raises(ValueError, match="background"):
        render_grey(body, cams, standing, background=np.zeros((10, 10), np.uint8))


# ---------------------------------------------------------------------------------------------------- sequences


def test_render_sequence_round_trip(tmp_path, body, cams, standing):
    from apsojax.sequence import load_sequence

    poses = np.stack([standing, standing, standing])
    poses[:, 0] += np.array([0.0, 40.0, 80.0])  # walk along +x
    poses[:, DOF_INDEX["beta11"]] = [0.2, 0.5, 0.8]
    written = render_sequence(tmp_path / "seq", body, cams, poses, fps=25.0, name="tiny", write_silhouettes=True)
    seq = load_sequence(tmp_path / "seq")
    assert written.n_frames == seq.n_frames == 3
    assert seq.name == "tiny" and seq.fps == 25.0 and seq.camera_names == cams.names
    assert seq.image_size == SIZE
    np.testing.assert_allclose(seq.up, [0.0, 0.0, 1.0])
    for field in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(np.asarray(getattr(seq.cameras, field)), np.asarray(getattr(cams, field)))
    truth = np.stack([np.asarray(joint_positions(body, p)) for p in poses])
    np.testing.assert_allclose(seq.ground_truth, truth, atol=1e-3)
    plates = seq.backgrounds()
    assert plates.shape == (cams.n, SIZE[1], SIZE[0])
    for f, images in seq.frames():
        assert images.shape == (cams.n, SIZE[1], SIZE[0]) and images.dtype == np.uint8
        masks = seq.silhouettes(f)
        np.testing.assert_array_equal(masks, render_silhouettes(body, cams, poses[f], supersample=2))
        # the frame is the plate plus the subject: it differs inside the silhouette, barely outside it
        diff = np.abs(images.astype(int) - plates.astype(int))
        far = np.stack([cv2.dilate(m, np.ones((5, 5), np.uint8)) == 0 for m in masks])
        assert diff[masks > 0].mean() > 20 and diff[far].mean() < 3
    # frames differ (the subject moves, and the sensor noise is fresh every frame)
    assert not np.array_equal(seq.images(0), seq.images(1))


def test_render_sequence_rejects_bad_poses(tmp_path, body, cams):
    with pytest.raises(ValueError, match="poses"):
        render_sequence(tmp_path / "bad", body, cams, np.zeros((2, 30)))


# ------------------------------------------------------------------------------------ cast shadow and clutter


def _floor(body, pose) -> float:
    """A floor just under the lower ankle."""
    j = np.asarray(joint_positions(body, pose))
    return float(min(j[11, 2], j[14, 2]) - 60.0)


def test_cast_shadow_darkens_the_floor_only(body, cams, standing):
    kw = dict(seed=3, supersample=2)
    plain = render_grey(body, cams, standing, **kw).astype(int)
    shadowed = render_grey(body, cams, standing, shadow=0.45, floor=_floor(body, standing), **kw)
    np.testing.assert_array_equal(
        shadowed, render_grey(body, cams, standing, shadow=0.45, floor=_floor(body, standing), **kw)
    )
    # wholly covered pixels: the same over a black and a white plate
    covered = render_grey(body, cams, standing, background=np.zeros(SIZE[::-1]), supersample=2) == render_grey(
        body, cams, standing, background=np.full(SIZE[::-1], 255.0), supersample=2
    )
    shadowed = shadowed.astype(int)
    deepest = []
    for c in range(cams.n):
        inside = covered[c]
        np.testing.assert_array_equal(shadowed[c][inside], plain[c][inside])  # the person is drawn over it
        darker, brighter = shadowed[c] < plain[c], shadowed[c] > plain[c]
        assert not brighter.any()
        assert not (darker & inside).any()
        rows = np.flatnonzero(darker.any(1))
        # on the floor, near the feet: below the image of the hips (the far background is untouched)
        hips = float(np.asarray(joint_positions(body, standing))[0, 2])
        top = _project(cams, c, [[standing[0], standing[1], hips]])[0, 1]
        assert rows.size == 0 or rows.min() > top
        # the shadow multiplies the plate by a factor >= 1 − strength (1 − strength in the umbra; its edge is
        # soft), so the texture is kept; rounding moves a ratio by < 0.8 / 60 where the plate is > 60
        dark = darker & (plain[c] > 60)
        if dark.any():
            ratio = shadowed[c][dark] / plain[c][dark]
            assert ratio.min() > 0.55 - 0.8 / 60
            deepest.append(float(ratio.min()))
    assert min(deepest) < 0.55 + 0.8 / 60  # an umbra somewhere
    assert sum((shadowed < plain).sum((1, 2)) > 30) >= 2  # shadows of a real size, seen in more than one view
    # a floor far below (a light low on the horizon would put it out of view) or no strength: no shadow
    np.testing.assert_array_equal(render_grey(body, cams, standing, shadow=0.0, **kw), plain)
    with pytest.raises(ValueError, match="shadow"):
        render_grey(body, cams, standing, shadow=1.2)
    with pytest.raises(ValueError, match="shadow_light"):
        render_grey(body, cams, standing, shadow=0.4, shadow_light=(1.0, 0.0, -0.2))


def test_render_sequence_shadow_and_drift_keep_masks_and_plates(tmp_path, body, cams, standing):
    from apsojax.sequence import load_sequence

    poses = np.stack([standing, standing])
    poses[1, 0] += 60.0
    kw = dict(name="tiny", write_silhouettes=True, supersample=1)
    plain = load_sequence(render_sequence(tmp_path / "plain", body, cams, poses, **kw).path)
    floor = _floor(body, standing)
    odd = render_sequence(tmp_path / "odd", body, cams, poses, shadow=0.45, floor=floor, exposure_drift=0.2, **kw)
    odd = load_sequence(odd.path)
    np.testing.assert_array_equal(odd.backgrounds(), plain.backgrounds())  # the empty scene: no shadow, no drift
    for f in range(2):
        np.testing.assert_array_equal(odd.silhouettes(f), plain.silhouettes(f))
        np.testing.assert_array_equal(odd.silhouettes(f), render_silhouettes(body, cams, poses[f]))
        assert not np.array_equal(odd.images(f), plain.images(f))
    with pytest.raises(ValueError, match="exposure_drift"):
        render_sequence(tmp_path / "bad", body, cams, poses, exposure_drift=0.9)


def test_exposure_gains():
    from apsojax.render import exposure_gains

    g = exposure_gains(40, 4, 0.15)
    assert g.shape == (40, 4) and np.all(np.abs(g - 1.0) <= 0.15 + 1e-12) and g.max() > 1.1 and g.min() < 0.9
    assert not np.allclose(g[:, 0], g[:, 1])  # each camera drifts on its own
    np.testing.assert_array_equal(exposure_gains(5, 2, 0.0), np.ones((5, 2)))


def test_heavy_clutter_adds_large_dark_and_light_boxes():
    w, h = 320, 240
    high = textured_background((w, h), seed=4, clutter="high").astype(int)
    heavy = textured_background((w, h), seed=4, clutter="heavy").astype(int)
    np.testing.assert_array_equal(heavy, textured_background((w, h), seed=4, clutter="heavy"))
    middle = (slice(h // 4, 3 * h // 4), slice(w // 4, 3 * w // 4))
    changed = heavy != high
    assert changed[middle].mean() > 0.3  # large boxes over the middle
    assert changed[: h // 20].mean() < changed[middle].mean()
    assert (heavy[middle] < 70).mean() > 0.05 and (heavy[middle] > 190).mean() > 0.05
