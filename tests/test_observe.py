"""Image cues on the example sequence: background subtraction against the exact silhouettes (as rendered,
under synthetic cast shadows and exposure drift), edge maps, silhouette maps and silhouette samples."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from apsojax.observe import (
    Observation,
    ObserveConfig,
    _exposure_fit,
    edge_map,
    observe,
    observe_images,
    sample_silhouette_pixels,
    silhouette_from_background,
    silhouette_map,
    silhouettes,
    undistort_maps,
)
from apsojax.sequence import SequenceError, load_sequence, write_sequence

FRAMES = 30
CAMERAS = ("cam0", "cam1", "cam2", "cam3")


@pytest.fixture(scope="module")
def example(example_path: Path, example_truth_path: Path):
    """All frames, plates and exact masks of the example: (F, C, H, W) uint8, (C, H, W), (F, C, H, W)."""
    seq = load_sequence(example_path)
    images = np.stack([seq.images(f) for f in range(FRAMES)])
    truth = np.stack(
        [
            np.stack(
                [
                    cv2.imread(str(example_truth_path / "silhouettes" / c / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
                    for c in CAMERAS
                ]
            )
            for f in range(FRAMES)
        ]
    )
    return seq, images, seq.backgrounds(), truth


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a > 0, b > 0
    return float((a & b).sum() / (a | b).sum())


def all_ious(example, modify=None, config=ObserveConfig()) -> np.ndarray:
    """(F, C) IoU against the exact masks, the frame optionally modified by `modify(image, truth, plate)`."""
    _, images, plates, truth = example
    out = np.zeros(truth.shape[:2])
    for f in range(truth.shape[0]):
        for c in range(truth.shape[1]):
            image = images[f, c] if modify is None else modify(images[f, c], truth[f, c], plates[c])
            out[f, c] = iou(silhouette_from_background(image, plates[c], config), truth[f, c])
    return out


def cast_shadow(image, truth, plate, factor=0.6, side=1, soft=1.5):
    """A floor shadow beside the feet: an ellipse touching the lowest foreground pixels, on the background only.

    The plate (noise-free) is darkened, not the noisy frame, so the sensor noise keeps its level in the shadow,
    as it would in a camera; the edge has a small penumbra (Gaussian, `soft` px)."""
    ys, xs = np.nonzero(truth)
    bottom = ys.max()
    x_feet = int(xs[ys >= bottom - 5].mean())
    shade = np.zeros(image.shape, np.float32)
    cv2.ellipse(shade, (x_feet + side * 55, int(bottom) - 4), (75, 22), 0, 0, 360, 1.0, -1)
    if soft > 0:
        shade = cv2.GaussianBlur(shade, (0, 0), soft)
    shade[truth > 0] = 0.0
    assert (cv2.dilate((shade > 0.5).astype(np.uint8), np.ones((3, 3), np.uint8)) & (truth > 0)).any()
    dark = image.astype(np.float32) - shade * (1.0 - factor) * plate.astype(np.float32)
    return np.clip(np.round(dark), 0, 255).astype(np.uint8)


def exposure(gain, offset):
    def modify(image, truth, plate):
        return np.clip(np.round(image.astype(np.float32) * gain + offset), 0, 255).astype(np.uint8)

    return modify


def test_silhouettes_match_truth_in_every_view_and_frame(example):
    ious = all_ious(example)
    print(f"\nbackground subtraction IoU, {ious.size} views: min {ious.min():.4f}, mean {ious.mean():.4f}")
    # Measured with the defaults: min 0.992, mean 0.998.
    assert ious.min() >= 0.98
    assert ious.mean() >= 0.99


@pytest.mark.parametrize("factor,side", [(0.6, 1), (0.6, -1), (0.4, -1), (0.9, 1)])
def test_cast_shadow_is_background(example, factor, side):
    ious = all_ious(example, lambda i, t, p: cast_shadow(i, t, p, factor, side))
    print(f"\nshadow x{factor} side {side}: min IoU {ious.min():.4f}, mean {ious.mean():.4f}")
    # Measured: 0.6 -> min 0.992 both sides; 0.4 (left) -> min 0.965, mean 0.994; 0.9 -> min 0.992.
    assert ious.min() >= (0.95 if factor < 0.5 else 0.98)
    assert ious.mean() >= 0.99


def test_shadow_test_is_what_removes_the_shadow(example):
    """The same shadows with the shadow test off (empty factor range) are foreground: the test above is not
    passing by accident (measured: min IoU 0.64 without the test)."""
    off = ObserveConfig(shadow_lo=1.0, shadow_hi=1.0)
    _, images, plates, truth = example
    f, c = 0, 0
    image = cast_shadow(images[f, c], truth[f, c], plates[c])
    assert iou(silhouette_from_background(image, plates[c], off), truth[f, c]) < 0.9
    assert iou(silhouette_from_background(image, plates[c]), truth[f, c]) >= 0.98


def test_dark_textured_object_is_not_a_shadow(example):
    """A dark checkered object (ratios 0.35..0.55 to the plate, in the shadow range) stays foreground: the
    local fit `frame ≈ factor * plate` fails on its texture. A per-pixel ratio test alone calls it a shadow."""
    _, images, plates, truth = example
    y0, x0, size = 380, 40, 40
    checker = ((np.arange(size)[:, None] // 4 + np.arange(size)[None, :] // 4) % 2 * 10 + 20).astype(np.uint8)
    for c in range(len(CAMERAS)):
        plate = plates[c, y0 : y0 + size, x0 : x0 + size].astype(np.float32)
        ratio = checker / plate
        assert (ratio > 0.3).all() and (ratio < 0.95).all()  # in the shadow range everywhere
        assert not truth[0, c, y0 : y0 + size, x0 : x0 + size].any()
        image = images[0, c].copy()
        image[y0 : y0 + size, x0 : x0 + size] = checker
        mask = silhouette_from_background(image, plates[c])
        assert (mask[y0 : y0 + size, x0 : x0 + size] > 0).mean() >= 0.95
        ratio_only = ObserveConfig(shadow_window=1)
        mask = silhouette_from_background(image, plates[c], ratio_only)
        assert (mask[y0 : y0 + size, x0 : x0 + size] > 0).mean() <= 0.05


@pytest.mark.parametrize("gain,offset", [(1.15, 5.0), (0.85, 0.0), (1.4, 10.0), (0.7, -5.0)])
def test_exposure_drift(example, gain, offset):
    ious = all_ious(example, exposure(gain, offset))
    print(f"\nexposure x{gain} {offset:+g}: min IoU {ious.min():.4f}, mean {ious.mean():.4f}")
    # Measured: min 0.992 for all four.
    assert ious.min() >= 0.98
    assert ious.mean() >= 0.99


def test_exposure_correction_is_needed_for_large_drift(example):
    _, images, plates, truth = example
    image = exposure(1.4, 10.0)(images[0, 0], None, None)
    uncorrected = silhouette_from_background(image, plates[0], ObserveConfig(correct_exposure=False))
    assert iou(uncorrected, truth[0, 0]) < 0.5
    assert iou(silhouette_from_background(image, plates[0]), truth[0, 0]) >= 0.98


def test_shadow_under_exposure_drift(example):
    ious = all_ious(example, lambda i, t, p: exposure(1.15, 5.0)(cast_shadow(i, t, p), t, p))
    print(f"\nshadow x0.6 and exposure x1.15 +5: min IoU {ious.min():.4f}, mean {ious.mean():.4f}")
    assert ious.min() >= 0.98


def test_subtraction_output_and_speed(example):
    _, images, plates, truth = example
    mask = silhouette_from_background(images[3, 1], plates[1])
    assert mask.dtype == np.uint8 and mask.shape == (480, 640)
    assert set(np.unique(mask)) <= {0, 255}
    assert not silhouette_from_background(plates[1], plates[1]).any()  # empty scene: empty mask
    bgr = cv2.cvtColor(images[3, 1], cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(silhouette_from_background(bgr, plates[1]), mask)
    with pytest.raises(ValueError, match="differ in size"):
        silhouette_from_background(images[3, 1][:100], plates[1])
    start = time.perf_counter()
    for f in range(10):
        for c in range(4):
            silhouette_from_background(images[f, c], plates[c])
    per_view = (time.perf_counter() - start) / 40
    print(f"\nsilhouette_from_background: {per_view * 1e3:.1f} ms per 640x480 view")
    assert per_view < 0.1  # ~5 ms measured on 2 cores; a generous bound against a pathological slowdown


def test_edge_map(example):
    _, images, _, truth = example
    config = ObserveConfig()
    for f, c in [(0, 0), (12, 2), (29, 3)]:
        mask = truth[f, c]
        edges = edge_map(images[f, c], mask, config)
        assert edges.dtype == np.uint8 and edges.shape == mask.shape
        assert edges.max() == 255
        # Zero beyond the dilation plus the blur's reach.
        distance = cv2.distanceTransform(np.where(mask > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, 5)
        far = distance > config.edge_dilation + 4 * config.edge_blur + 2
        assert not edges[far].any()
        # High on the silhouette boundary, low inside the background within reach.
        boundary = (mask > 0) & (cv2.erode(mask, np.ones((3, 3), np.uint8)) == 0)
        assert edges[boundary].mean() > 100
        assert edges[boundary].mean() > 5 * edges[(distance > 3) & ~far].mean()
    assert not edge_map(images[0, 0], np.zeros_like(truth[0, 0])).any()


def test_silhouette_map(example):
    mask = example[3][5, 1]
    blurred = silhouette_map(mask)
    assert blurred.dtype == np.uint8 and blurred.shape == mask.shape
    inside = cv2.erode(mask, np.ones((9, 9), np.uint8)) > 0
    outside = cv2.dilate(mask, np.ones((9, 9), np.uint8)) == 0
    assert (blurred[inside] == 255).all() and (blurred[outside] == 0).all()
    edge = (mask > 0) & ~inside
    assert ((blurred[edge] > 0) & (blurred[edge] < 255)).any()
    np.testing.assert_array_equal(silhouette_map(mask, ObserveConfig(silhouette_blur=0.0)), mask)


def test_sample_silhouette_pixels():
    mask = np.zeros((120, 160), np.uint8)
    mask[20:100, 30:130] = 255
    mask[50:70, 60:90] = 0  # a hole
    pts, valid = sample_silhouette_pixels(mask, 64)
    assert pts.shape == (64, 2) and pts.dtype == np.float32 and valid.shape == (64,) and valid.dtype == bool
    assert valid.all()
    pts2, valid2 = sample_silhouette_pixels(mask.copy(), 64)
    np.testing.assert_array_equal(pts, pts2)
    np.testing.assert_array_equal(valid, valid2)
    x, y = pts[:, 0].astype(int), pts[:, 1].astype(int)
    np.testing.assert_array_equal(pts, np.stack([x, y], 1))  # integer pixel centres
    assert (mask[y, x] > 0).all()
    assert len({(a, b) for a, b in zip(x, y)}) == 64
    # Even: each quarter of the rectangle (all with the same foreground area) gets about a quarter.
    quarters = np.histogram2d(x, y, bins=[[30, 80, 130], [20, 60, 100]])[0]
    assert quarters.min() >= 12 and quarters.max() <= 20

    few = np.zeros((50, 50), np.uint8)
    few[10, 5:15] = 255
    pts, valid = sample_silhouette_pixels(few, 32)
    assert valid.sum() == 10 and valid[:10].all() and not valid[10:].any()
    assert (few[pts[valid, 1].astype(int), pts[valid, 0].astype(int)] > 0).all()
    assert not pts[~valid].any()
    pts, valid = sample_silhouette_pixels(np.zeros((10, 10), np.uint8), 8)
    assert pts.shape == (8, 2) and not valid.any()


def test_observe_example(example):
    seq, images, plates, truth = example
    obs = observe(seq, 7, coverage_points=96)
    assert isinstance(obs, Observation)
    assert obs.silhouette.shape == obs.edges.shape == (4, 480, 640)
    assert obs.silhouette.dtype == obs.edges.dtype == np.uint8
    assert obs.coverage_points.shape == (4, 96, 2) and obs.coverage_points.dtype == np.float32
    assert obs.coverage_valid.shape == (4, 96) and obs.coverage_valid.all()
    for c in range(4):
        assert iou(obs.silhouette[c] > 127, truth[7, c]) >= 0.98
        x, y = obs.coverage_points[c].astype(int).T
        assert (truth[7, c][y, x] > 0).mean() >= 0.95
    same = observe_images(images[7], backgrounds=plates, coverage_points=96)
    for a, b in zip(obs, same):
        np.testing.assert_array_equal(a, b)
    given = observe_images(images[7], masks=truth[7])
    np.testing.assert_array_equal(given.silhouette, np.stack([silhouette_map(m) for m in truth[7]]))
    for a, b in zip(given, observe_images(images[7], masks=truth[7] > 0)):  # bool masks read the same
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="masks= .* or backgrounds="):
        observe_images(images[7])


def test_given_silhouettes_and_missing_cues(example, tmp_path: Path):
    seq, images, plates, truth = example
    with_masks = write_sequence(
        tmp_path / "masks", name="m", fps=30.0, cameras=seq.cameras, images=images[:2], silhouettes=truth[:2]
    )
    np.testing.assert_array_equal(silhouettes(with_masks, 1), truth[1])
    bare = write_sequence(tmp_path / "bare", name="b", fps=30.0, cameras=seq.cameras, images=images[:1])
    with pytest.raises(SequenceError, match="neither silhouettes/ nor backgrounds/"):
        silhouettes(bare, 0)
    with pytest.raises(SequenceError):
        observe(bare, 0)


# ---- the fast path equals the path it replaced (tests/observe_reference.py), bit for bit ----------------------

CONFIGS = [
    ObserveConfig(),
    ObserveConfig(contrast_fraction=0.0),
    ObserveConfig(shadow_lo=1.0, shadow_hi=1.0),
    ObserveConfig(shadow_window=1, open_size=1, close_size=3),
    ObserveConfig(max_hole_area=0, min_component_area=1),
    ObserveConfig(max_hole_area=5000, min_component_area=2000),
    ObserveConfig(correct_exposure=False, diff_threshold=10.0),
    ObserveConfig(exposure_stride=3, exposure_iterations=10, diff_sigmas=20.0),
    ObserveConfig(edge_dilation=0, edge_blur=0.0, silhouette_blur=0.0),
    ObserveConfig(edge_dilation=12, edge_blur=3.0, silhouette_blur=2.5, contrast_radius=4),
]


def assert_same(new, old, what=""):
    assert type(new) is type(old)
    for name, a, b in zip(new._fields, new, old):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"{what} {name}")


def test_fast_observe_equals_reference(example):
    """observe() and device_observations() give what the slow path they replaced gave, bit for bit, on every
    frame of the example (the slow path, kept verbatim in observe_reference.py, is also what
    experiments/bench_observe.py times as "before")."""
    import observe_reference as ref

    from apsojax.observe import device_observations

    seq = example[0]
    for f in range(FRAMES):
        new, old = observe(seq, f), ref.observe(seq, f)
        assert_same(new, old, f"frame {f}")
        assert_same(device_observations(new, seq.cameras), ref.device_observations(old, seq.cameras), f"frame {f}")


@pytest.mark.parametrize("config", CONFIGS, ids=range(len(CONFIGS)))
def test_fast_subtraction_equals_reference(example, config):
    """Bit for bit with every clean-up and map setting, under cast shadows and exposure drift: a gain far from
    1 (1.4, 0.7) takes the whole-image difference, near 1 the 8-bit bound's crop; saturation too."""
    import observe_reference as ref

    _, images, plates, truth = example
    modify = [
        lambda i, t, p: i,
        lambda i, t, p: cast_shadow(i, t, p, 0.5, -1),
        exposure(1.02, -1.0),
        exposure(1.4, 10.0),
        exposure(0.7, -5.0),
        exposure(3.0, 0.0),  # mostly saturated: the fit falls back
    ]
    for f in (0, 13, 29):
        for k, m in enumerate(modify):
            views = np.stack([m(images[f, c], truth[f, c], plates[c]) for c in range(len(CAMERAS))])
            new = observe_images(views, backgrounds=plates, config=config, coverage_points=64)
            old = ref.observe_images(views, backgrounds=plates, config=config, coverage_points=64)
            assert_same(new, old, f"frame {f}, modification {k}")
            for c in range(len(CAMERAS)):
                assert ref._exposure_fit(views[c], plates[c], config) == _exposure_fit(views[c], plates[c], config)


def test_fast_maps_equal_reference_on_any_mask(example):
    """The per-view maps and samples of given masks (any 0 / 255, 0 / 1 or bool mask, touching the image
    border or empty) equal the slow path's."""
    import observe_reference as ref

    _, images, _, truth = example
    rng = np.random.default_rng(0)
    blobs = (cv2.GaussianBlur(rng.random((480, 640)).astype(np.float32), (0, 0), 6.0) > 0.5).astype(np.uint8)
    border = np.zeros((480, 640), np.uint8)
    border[:40, :] = 1
    border[:, 600:] = 1
    border[200:260, 300:330] = 1
    masks = [truth[3, 0], truth[20, 2] > 0, blobs, border * 255, border, np.zeros((480, 640), np.uint8)]
    for config in (ObserveConfig(), CONFIGS[8], CONFIGS[9]):
        for k, mask in enumerate(masks):
            image = images[(5 * k) % FRAMES, k % len(CAMERAS)]
            np.testing.assert_array_equal(edge_map(image, mask, config), ref.edge_map(image, mask, config))
            np.testing.assert_array_equal(silhouette_map(mask, config), ref.silhouette_map(mask, config))
            for n in (0, 7, 128, 100_000):
                for a, b in zip(sample_silhouette_pixels(mask, n), ref.sample_silhouette_pixels(mask, n)):
                    np.testing.assert_array_equal(a, b)
        given = np.stack(masks[:4]).astype(np.uint8)
        views = images[[1, 2, 3, 4], [0, 1, 2, 3]]
        new = observe_images(views, masks=given, config=config)
        assert_same(new, ref.observe_images(views, masks=given, config=config))


def test_cropped_undistortion_equals_whole_image_remap(example):
    """`undistort_maps` remaps only the rows and columns that can read a map's nonzero box: the same as
    remapping the whole map, for mild and strong (barrel, pincushion, tangential) distortion, maps touching
    the image border, float and 3-channel maps, and cameras without distortion."""
    import observe_reference as ref

    from apsojax.cameras import Cameras

    seq, images, _, truth = example
    cams = seq.cameras
    dist = np.array(
        [[-0.05, 0, 0, 0, 0], [-0.35, 0.12, 0.002, -0.003, 0.0], [0.25, 0.05, 0, 0, 0], [0, 0, 0, 0, 0]], np.float32
    )
    strong = Cameras(cams.names, cams.image_size, np.asarray(cams.K), dist, np.asarray(cams.R), np.asarray(cams.t))
    rng = np.random.default_rng(1)
    corner = np.zeros((4, 480, 640), np.uint8)
    corner[:, :30, :50] = 200
    corner[:, 450:, 610:] = rng.integers(1, 256, (4, 30, 30))
    obs = observe(seq, 4)
    others = (obs.edges.astype(np.float32) / 7, np.stack([obs.silhouette] * 3, -1))  # float, 3 channels
    for maps in (obs.edges, obs.silhouette, corner, np.zeros_like(corner), truth[9], *others):
        for c in (cams, strong):
            np.testing.assert_array_equal(undistort_maps(maps, c), ref.undistort_maps(maps, c))


def test_median_is_numpys():
    from apsojax.observe import _median

    rng = np.random.default_rng(2)
    for n in (1, 2, 3, 16, 17, 8560, 8561):
        a = np.round(rng.normal(size=n) * 4) / 2  # ties, like the fit's residuals
        assert _median(a) == np.median(a)
        b = rng.normal(size=n)
        assert _median(b) == np.median(b)


def test_shadow_min_texture_keeps_a_flat_dark_object_on_a_flat_plate():
    # a flat plate (a white wall) and a flat darker square on it: grey levels alone cannot tell it from a shadow
    plate = np.full((80, 80), 200, np.uint8)
    frame = plate.copy()
    frame[20:60, 20:60] = 120  # factor 0.6, inside the shadow range
    rng = np.random.default_rng(0)
    noisy = lambda a: np.clip(a + rng.normal(0, 1.0, a.shape), 0, 255).astype(np.uint8)  # noqa: E731
    frame, plate = noisy(frame), noisy(plate)
    assert np.count_nonzero(silhouette_from_background(frame, plate)) < 100  # taken for a shadow
    mask = silhouette_from_background(frame, plate, ObserveConfig(shadow_min_texture=2.0))
    assert (mask[22:58, 22:58] == 255).all() and np.count_nonzero(mask) < 45 * 45


def test_edge_band_drops_edges_inside_the_silhouette():
    image = np.full((100, 100), 60, np.uint8)
    image[20:80, 20:80] = 200  # the person
    image[45:55, 30:70] = 90  # a dark stripe on the person's clothes: an edge inside the silhouette
    mask = np.zeros_like(image)
    mask[20:80, 20:80] = 255
    full = edge_map(image, mask, ObserveConfig())
    band = edge_map(image, mask, ObserveConfig(edge_band=4))
    assert full[45, 50] > 50 and band[45, 50] == 0  # the stripe's edge is gone
    assert band[20, 50] > 50 and abs(int(band[20, 50]) - int(full[20, 50])) < 128  # the outline stays


def test_edge_percentile_normalisation_lifts_faint_outlines():
    image = np.full((100, 100), 60, np.uint8)
    image[20:80, 20:50] = 110  # a faint outline ...
    image[20:80, 50:80] = 255  # ... and a strong one
    mask = np.zeros_like(image)
    mask[20:80, 20:80] = 255
    by_max = edge_map(image, mask, ObserveConfig())
    by_pct = edge_map(image, mask, ObserveConfig(edge_percentile=50.0))
    assert by_pct.max() == 255 and by_pct[50, 20] > by_max[50, 20]


def test_silhouette_fill_closes_holes_in_the_map_not_in_the_samples():
    mask = np.zeros((100, 100), np.uint8)
    mask[10:90, 30:70] = 255
    mask[40:60, 45:55] = 0  # a hole (dark clothes over a dark object)
    plain = silhouette_map(mask, ObserveConfig())
    filled = silhouette_map(mask, ObserveConfig(silhouette_fill=15))
    assert plain[50, 50] < 10 and filled[50, 50] > 245
    assert filled[50, 10] == 0 and filled[5, 50] < 10  # the closing does not grow the outside
    obs = observe_images(mask[None], masks=mask[None], config=ObserveConfig(silhouette_fill=15), coverage_points=64)
    pts = obs.coverage_points[0][obs.coverage_valid[0]].astype(int)
    assert not ((pts[:, 0] >= 45) & (pts[:, 0] < 55) & (pts[:, 1] >= 40) & (pts[:, 1] < 60)).any()


def test_max_component_gap_drops_far_blobs_and_keeps_a_fragmented_person():
    plate = np.full((120, 120), 50, np.uint8)
    frame = plate.copy()
    frame[10:50, 40:60] = 200  # the trunk
    frame[56:100, 40:50] = 200  # a leg, cut off from the trunk by a 6 px hole
    frame[100:115, 95:115] = 200  # a blob far off (a plate error)
    config = ObserveConfig(shadow_hi=0.3, shadow_lo=0.3)
    plain = silhouette_from_background(frame, plate, config)
    assert plain[105, 105] == 255
    cfg = ObserveConfig(shadow_hi=0.3, shadow_lo=0.3, max_component_gap=10)
    mask = silhouette_from_background(frame, plate, cfg)
    assert mask[105, 105] == 0 and mask[30, 50] == 255 and mask[80, 45] == 255
