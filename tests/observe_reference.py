"""The observation path as it was before it was made fast (apsojax/observe.py at commit 1018826), kept verbatim
as the reference that tests/test_observe.py compares the fast path with, and that experiments/bench_observe.py
times for the before/after table. Not used by the library."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import cv2
import numpy as np

from apsojax.observe import Observation, ObserveConfig

if TYPE_CHECKING:
    from apsojax.cameras import Cameras
    from apsojax.fitness import Observations
    from apsojax.sequence import Sequence


def _as_grey(image: np.ndarray, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"{what} must be a (H, W) grey or (H, W, 3) BGR image, got shape {image.shape}.")
    if image.dtype != np.uint8:
        raise ValueError(f"{what} must be uint8, got {image.dtype}.")
    return image


def _binarize(mask: np.ndarray) -> np.ndarray:
    """A given mask as 0 / 255: above 127 is foreground, or above 0 for bool and 0 / 1 masks."""
    mask = np.asarray(mask)
    level = 0 if mask.dtype == bool or mask.max(initial=0) <= 1 else 127
    return np.where(mask > level, 255, 0).astype(np.uint8)


def _exposure_fit(image: np.ndarray, plate: np.ndarray, config: ObserveConfig) -> tuple[float, float, float]:
    """Robust fit of `image ≈ gain * plate + offset`; returns (gain, offset, noise sigma).

    NOTE: foreground and shadows are outliers of this model (a few % to a few tens of % of the pixels), so a
    plain least-squares fit would be biased by them. We start from gain 1 and the median difference (a
    breakdown point of 50 %), then alternate: residuals -> robust scale (MAD) -> least squares on the pixels
    whose residual is within 3 scales. Saturated pixels (0 or 255 in the frame) are excluded, since clipping
    breaks the affine model. The noise sigma that comes out (MAD of the inliers' residuals) sets the
    foreground threshold and the shadow test's tolerance.
    """
    s = max(int(config.exposure_stride), 1)
    x = plate[::s, ::s].astype(np.float64).ravel()
    y = image[::s, ::s].astype(np.float64).ravel()
    unclipped = (y > 0) & (y < 255)
    x, y = x[unclipped], y[unclipped]
    if x.size < 16:
        return 1.0, 0.0, 1.0
    gain, offset = 1.0, 0.0
    if config.correct_exposure:
        offset = float(np.median(y - x))
    r = y - (gain * x + offset)
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    if not config.correct_exposure:
        return gain, offset, max(sigma, 0.5)
    for _ in range(max(int(config.exposure_iterations), 1)):
        inlier = np.abs(r) <= 3.0 * max(sigma, 0.5)
        xi, yi = x[inlier], y[inlier]
        if xi.size < 16:
            break
        var_x = float(np.var(xi))
        if var_x < 1e-6:  # textureless plate: only the offset is observable
            gain, offset = 1.0, float(np.median(yi - xi))
        else:
            gain = float(np.mean((xi - xi.mean()) * (yi - yi.mean()))) / var_x
            offset = float(yi.mean() - gain * xi.mean())
        if not (1.0 / config.max_gain <= gain <= config.max_gain) or not np.isfinite(offset):
            gain, offset = 1.0, float(np.median(y - x))
        r = y - (gain * x + offset)
        ri = r[np.abs(r) <= 3.0 * max(sigma, 0.5)]
        sigma = 1.4826 * float(np.median(np.abs(ri))) if ri.size else sigma
    return gain, offset, max(sigma, 0.5)


def _fill_small_holes(mask: np.ndarray, max_area: int) -> np.ndarray:
    if max_area <= 0:
        return mask
    n, labels, stats, _ = cv2.connectedComponentsWithStats(np.where(mask > 0, 0, 255).astype(np.uint8), connectivity=4)
    if n <= 1:
        return mask
    h, w = mask.shape
    x, y, bw, bh, area = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3], stats[:, 4]
    touches_border = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    small = (area < max_area) & ~touches_border
    small[0] = False  # label 0 is the foreground itself here
    if not small.any():
        return mask
    out = mask.copy()
    out[small[labels]] = 255
    return out


def _keep_large_components(mask: np.ndarray, min_area: int) -> np.ndarray:
    if min_area <= 1:
        return mask
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return mask
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False
    return np.where(keep[labels], 255, 0).astype(np.uint8)


def _bounding_box(mask: np.ndarray, margin: int) -> tuple[slice, slice] | None:
    """Slices of the bounding box of a mask's nonzero pixels grown by `margin` (clipped); None if empty."""
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8) if mask.dtype == bool else mask)
    if w == 0 or h == 0:
        return None
    rows, cols = mask.shape
    return (
        slice(max(y - margin, 0), min(y + h + margin, rows)),
        slice(max(x - margin, 0), min(x + w + margin, cols)),
    )


def _shadow(frame0: np.ndarray, plate0: np.ndarray, sigma: float, config: ObserveConfig) -> np.ndarray:
    """Cast-shadow test: True where the offset-free frame is `factor * plate` with factor in the shadow range.

    NOTE: local least squares of frame0 ≈ f * plate0 over a window W, f the shadow factor:
        f = Σ frame0·plate0 / Σ plate0²,   residual² = (Σ frame0² - f Σ frame0·plate0) / |W|.
    A real shadow fits with a small residual (the texture is kept, only scaled); a foreground object, even a
    dark one, does not, unless it is flat and lies on a flat part of the plate (where nothing could tell it
    from a shadow). A pure ratio test would call every dark object a shadow. The per-pixel ratio must be in
    range too, so the window cannot vouch for an outlier pixel at its centre. Box filters keep this ~1 ms.
    """
    size = max(int(config.shadow_window), 1) | 1
    border = cv2.BORDER_REFLECT
    s_ff = cv2.boxFilter(frame0 * frame0, -1, (size, size), borderType=border)
    s_fp = cv2.boxFilter(frame0 * plate0, -1, (size, size), borderType=border)
    s_pp = cv2.boxFilter(plate0 * plate0, -1, (size, size), borderType=border)
    eps = np.float32(1e-6)
    factor = s_fp / np.maximum(s_pp, eps)
    residual2 = s_ff - factor * s_fp
    ratio = frame0 / np.maximum(plate0, eps)
    tolerance = max(float(config.shadow_residual_min), float(config.shadow_residual_sigmas) * sigma)
    lo, hi = np.float32(config.shadow_lo), np.float32(config.shadow_hi)
    return (
        (plate0 >= config.shadow_min_plate)
        & (ratio >= lo)
        & (ratio <= hi)
        & (factor >= lo)
        & (factor <= hi)
        & (residual2 <= np.float32(tolerance**2))
    )


def silhouette_from_background(
    image: np.ndarray, background: np.ndarray, config: ObserveConfig = ObserveConfig()
) -> np.ndarray:
    """Foreground mask of one view by subtraction of the empty-scene plate; (H, W) uint8, 0 / 255.

    **Arguments:**

    - `image`: (H, W) uint8 grey frame (or (H, W, 3) BGR).
    - `background`: the plate of the same camera, same size.
    - `config`: thresholds, see `ObserveConfig`.

    Steps: (1) robust global gain/offset fit, plate mapped into the frame's exposure; (2) candidates: pixels
    that differ from the corrected plate by more than `max(diff_threshold, diff_sigmas * noise)` and by at
    least `contrast_fraction` of the nearby largest difference; (3) a candidate is a cast shadow (background)
    when, over a `shadow_window` window, the offset-free frame is the offset-free plate times one factor in
    [`shadow_lo`, `shadow_hi`], to within the noise; (4) opening, closing, small holes filled, small
    components dropped. Steps 3-4 run on the bounding box of the candidates only.
    """
    image = _as_grey(image, "image")
    plate = _as_grey(background, "background")
    if image.shape != plate.shape:
        raise ValueError(f"image {image.shape} and background {plate.shape} differ in size.")
    gain, offset, sigma = _exposure_fit(image, plate, config)

    # Offset-free frame and plate in the frame's exposure: a shadow then scales one into the other.
    frame0 = image.astype(np.float32) - np.float32(offset)
    plate0 = np.float32(gain) * plate.astype(np.float32)
    diff = cv2.absdiff(frame0, plate0)
    threshold = max(float(config.diff_threshold), float(config.diff_sigmas) * sigma)
    candidate = diff > threshold
    if config.contrast_fraction > 0 and config.contrast_radius > 0:
        r = 2 * int(config.contrast_radius) + 1
        candidate &= diff >= np.float32(config.contrast_fraction) * cv2.dilate(diff, np.ones((r, r), np.uint8))

    out = np.zeros(image.shape, np.uint8)
    margin = max(int(config.shadow_window), int(config.open_size), int(config.close_size), 1) + 2
    box = _bounding_box(candidate, margin)
    if box is None:
        return out
    candidate = candidate[box]
    if config.shadow_hi > config.shadow_lo:
        candidate &= ~_shadow(frame0[box], plate0[box], sigma, config)
    mask = np.where(candidate, 255, 0).astype(np.uint8)
    if config.open_size > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_size,) * 2, np.uint8))
    if config.close_size > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_size,) * 2, np.uint8))
    # NOTE: holes are background components of the crop that do not touch its border; a hole of the crop
    # touching the crop border but not the image border is impossible, since the crop has a background margin
    # on every side where it is not the image border itself.
    mask = _fill_small_holes(mask, int(config.max_hole_area))
    out[box] = _keep_large_components(mask, int(config.min_component_area))
    return out


def silhouettes(seq: Sequence, frame: int, config: ObserveConfig = ObserveConfig()) -> np.ndarray:
    """Binary foreground masks of all views of one frame; (C, H, W) uint8, 0 / 255.

    The sequence's given masks (`silhouettes/`) when it has them, otherwise background subtraction against its
    plates (`backgrounds/`). Raises `SequenceError` when the sequence has neither.
    """
    from apsojax.sequence import SequenceError

    if seq.has_silhouettes:
        return np.stack([_binarize(m) for m in seq.silhouettes(frame)])
    if not seq.has_backgrounds:
        raise SequenceError(
            f"{seq.path}: the sequence has neither silhouettes/ nor backgrounds/, so no silhouette can be "
            "extracted; add background plates (backgrounds/<cam>.png) or given masks (silhouettes/<cam>/)."
        )
    images = seq.images(frame)
    plates = seq.backgrounds()
    return np.stack([silhouette_from_background(i, b, config) for i, b in zip(images, plates)])


def edge_map(image: np.ndarray, silhouette: np.ndarray, config: ObserveConfig = ObserveConfig()) -> np.ndarray:
    """Edge map of one view (Balan et al. 2005); (H, W) uint8, 0..255 standing for [0, 1].

    Sobel gradient magnitude, zero below `edge_threshold`, kept within `edge_dilation` px of the silhouette
    (edges of the clutter far from the person only mislead the fitness), Gaussian-smoothed with sigma
    `edge_blur`, and divided by its maximum.
    """
    image = _as_grey(image, "image")
    mask = np.asarray(silhouette)
    if mask.shape != image.shape:
        raise ValueError(f"image {image.shape} and silhouette {mask.shape} differ in size.")
    near = np.where(mask > 0, 255, 0).astype(np.uint8)
    d = max(int(config.edge_dilation), 0)
    blur = max(float(config.edge_blur), 0.0)
    # Everything happens within the dilated mask and the blur's reach: work on that crop only (speed).
    box = _bounding_box(near, d + int(np.ceil(4.0 * blur)) + 2)
    out = np.zeros(image.shape, np.uint8)
    if box is None:
        return out
    near = near[box]
    if d > 0:
        near = cv2.dilate(near, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1)))
    # Sobel on the crop with BORDER_REPLICATE; the crop boundary is >= 2 px outside the dilated mask, so the
    # values that survive the masking do not depend on where the crop was cut.
    grey = image[box].astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    magnitude = cv2.magnitude(gx, gy)
    magnitude[(magnitude < config.edge_threshold) | (near == 0)] = 0.0
    if blur > 0:
        magnitude = cv2.GaussianBlur(magnitude, (0, 0), blur, borderType=cv2.BORDER_CONSTANT)
    peak = float(magnitude.max())
    if peak <= 0.0:
        return out
    out[box] = np.clip(magnitude * np.float32(255.0 / peak) + 0.5, 0, 255).astype(np.uint8)
    return out


def silhouette_map(mask: np.ndarray, config: ObserveConfig = ObserveConfig()) -> np.ndarray:
    """The silhouette map the fitness reads; (H, W) uint8, 0..255.

    The binary mask (nonzero = foreground), blurred with a Gaussian of sigma `silhouette_blur` so that the
    silhouette term changes smoothly as a model edge crosses the image edge, instead of in one-pixel steps.
    """
    binary = np.where(np.asarray(mask) > 0, 255, 0).astype(np.uint8)
    sigma = float(config.silhouette_blur)
    if sigma <= 0:
        return binary
    box = _bounding_box(binary, int(np.ceil(4.0 * sigma)) + 1)
    if box is None:
        return binary
    out = np.zeros_like(binary)
    out[box] = cv2.GaussianBlur(binary[box], (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    return out


def _morton(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Z-order (Morton) code of 16-bit pixel coordinates: interleaved bits, y above x."""

    def spread(v: np.ndarray) -> np.ndarray:
        v = v.astype(np.uint32) & 0xFFFF
        v = (v | (v << 8)) & 0x00FF00FF
        v = (v | (v << 4)) & 0x0F0F0F0F
        v = (v | (v << 2)) & 0x33333333
        return (v | (v << 1)) & 0x55555555

    return spread(x) | (spread(y) << 1)


def sample_silhouette_pixels(mask: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic, spatially even sample of `k` foreground pixels of a binary mask (nonzero = foreground).

    Returns `(points, valid)`: (k, 2) float32 (x, y) pixel coordinates (pixel centres at integers, the OpenCV
    convention) and (k,) bool. With fewer than `k` foreground pixels, all of them are returned, then padding
    rows at (0, 0) with `valid` False.

    NOTE: the foreground pixels are sorted along a Z-order (Morton) curve and cut into `k` runs of equal
    length; the middle pixel of each run is the sample. A run of a space-filling curve is a compact patch, so
    each sample stands for the same area of silhouette and all of it is covered (a stride over raster order
    instead aliases into columns, and a fixed grid gives a number of points that depends on the area).
    """
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}.")
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}.")
    points = np.zeros((k, 2), np.float32)
    valid = np.zeros((k,), bool)
    box = _bounding_box(np.where(mask != 0, 255, 0).astype(np.uint8), 0)
    if box is None or k == 0:
        return points, valid
    ys, xs = np.nonzero(mask[box])
    ys, xs = ys + box[0].start, xs + box[1].start
    n = xs.size
    order = np.argsort(_morton(xs, ys), kind="stable")
    if n <= k:
        chosen = order
    else:
        chosen = order[((np.arange(k) + 0.5) * (n / k)).astype(np.int64)]
    m = chosen.size
    points[:m, 0] = xs[chosen]
    points[:m, 1] = ys[chosen]
    valid[:m] = True
    return points, valid


def observe_images(
    images: np.ndarray,
    *,
    backgrounds: np.ndarray | None = None,
    masks: np.ndarray | None = None,
    config: ObserveConfig = ObserveConfig(),
    coverage_points: int = 128,
) -> Observation:
    """The `Observation` of in-memory views.

    **Arguments:**

    - `images`: (C, H, W) uint8 grey views.
    - `backgrounds`: (C, H, W) uint8 plates, for background subtraction; or
    - `masks`: (C, H, W) given foreground masks (0 / 255, 0 / 1 or bool), used as they are (wins over
      `backgrounds` when both are given).
    - `config`: see `ObserveConfig`.
    - `coverage_points`: K, the number of silhouette samples per view.
    """
    images = np.asarray(images)
    if images.ndim != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be (C, H, W) uint8, got shape {images.shape} and dtype {images.dtype}.")
    if masks is not None:
        masks = np.asarray(masks)
        if masks.shape != images.shape:
            raise ValueError(f"masks {masks.shape} and images {images.shape} differ in shape.")
        binary = np.stack([_binarize(m) for m in masks])
    elif backgrounds is not None:
        backgrounds = np.asarray(backgrounds)
        if backgrounds.shape != images.shape:
            raise ValueError(f"backgrounds {backgrounds.shape} and images {images.shape} differ in shape.")
        binary = np.stack([silhouette_from_background(i, b, config) for i, b in zip(images, backgrounds)])
    else:
        raise ValueError("observe_images needs either masks= (given silhouettes) or backgrounds= (plates).")
    return _observation(images, binary, config, coverage_points)


def _observation(images: np.ndarray, binary: np.ndarray, config: ObserveConfig, k: int) -> Observation:
    sil = np.stack([silhouette_map(m, config) for m in binary])
    edges = np.stack([edge_map(i, m, config) for i, m in zip(images, binary)])
    samples = [sample_silhouette_pixels(m, k) for m in binary]
    points = np.stack([p for p, _ in samples]).astype(np.float32)
    valid = np.stack([v for _, v in samples])
    return Observation(silhouette=sil, edges=edges, coverage_points=points, coverage_valid=valid)


def observe(
    seq: Sequence, frame: int, config: ObserveConfig = ObserveConfig(), coverage_points: int = 128
) -> Observation:
    """The `Observation` of one frame of a sequence: silhouettes (given or by background subtraction, see
    `silhouettes`), their maps, edge maps and `coverage_points` silhouette samples per view."""
    binary = silhouettes(seq, frame, config)
    return _observation(seq.images(frame), binary, config, coverage_points)


# ------------------------------------------------------------------------- to the device (distortion-free)


@functools.lru_cache(maxsize=16)
def _undistort_maps(K: bytes, dist: bytes, size: tuple[int, int]):
    K_, d_ = np.frombuffer(K).reshape(3, 3), np.frombuffer(dist)
    return cv2.initUndistortRectifyMap(K_, d_, None, K_, size, cv2.CV_16SC2)


def undistort_maps(maps: np.ndarray, cams: Cameras) -> np.ndarray:
    """Resample per-view maps (C, H, W) to the distortion-free pinhole image of each camera (same K).

    ``out[c][K x]`` is ``maps[c]`` at the distorted position of the normalised point ``x`` (bilinear), so
    the fitness kernel reads the maps with the plain pinhole ``K x``. Pixels that see nothing of the
    original image read 0.
    """
    maps = np.asarray(maps)
    out = np.empty_like(maps)
    for c in range(cams.n):
        K = np.ascontiguousarray(cams.K[c], np.float64)
        d = np.ascontiguousarray(cams.dist[c], np.float64)
        if not np.any(d):
            out[c] = maps[c]
            continue
        m1, m2 = _undistort_maps(K.tobytes(), d.tobytes(), tuple(int(v) for v in cams.image_size))
        out[c] = cv2.remap(maps[c], m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out


def device_observations(observation: Observation, cams: Cameras) -> Observations:
    """An :class:`apsojax.observe.Observation` (numpy) as the fitness's device arrays.

    Distortion is removed here, once per frame on the host, so the kernel never applies it per sample: the
    silhouette and edge maps are resampled to each camera's pinhole image (:func:`undistort_maps`), and the
    coverage samples undistorted (``cv2.undistortPoints``) into the normalised coordinates the kernel
    compares with projected cone axes.
    """
    import jax.numpy as jnp

    from apsojax.fitness import Observations

    pts = np.asarray(observation.coverage_points, np.float64)
    norm = np.empty_like(pts)
    for c in range(cams.n):
        K = np.asarray(cams.K[c], np.float64)
        d = np.asarray(cams.dist[c], np.float64)
        norm[c] = cv2.undistortPoints(pts[c].reshape(-1, 1, 2), K, d).reshape(-1, 2)
    valid = np.asarray(observation.coverage_valid, bool) & np.all(np.isfinite(norm), -1)
    return Observations(
        silhouette=jnp.asarray(undistort_maps(observation.silhouette, cams), jnp.uint8),
        edges=jnp.asarray(undistort_maps(observation.edges, cams), jnp.uint8),
        coverage_xy=jnp.asarray(np.where(valid[..., None], norm, 0.0), jnp.float32),
        coverage_valid=jnp.asarray(valid),
        view_weight=jnp.ones(cams.n, jnp.float32),  # every view scored (the weights came with lost views)
        keypoints=jnp.zeros((cams.n, 15, 3), jnp.float32),  # no keypoints (the array came with issue 10's term)
    )
