"""Image observations for the fitness: silhouettes, edge maps and silhouette samples (host side, OpenCV + numpy).

The silhouette and edge cues follow Balan, Sigal & Black, "A Quantitative Evaluation of Video-based 3D Person
Tracking", VS-PETS 2005 (https://doi.org/10.1109/VSPETS.2005.1570935): a foreground mask from background
subtraction, and an edge map made of the thresholded Sobel gradient magnitude, kept near the silhouette, smoothed
with a Gaussian and normalised to [0, 1]. Everything here runs on the host, once per frame, before the (JAX)
fitness is evaluated; the results are plain numpy arrays, ready for `jnp.asarray`.

Background subtraction is made robust to two things real rooms do and the empty-scene plate does not show:

- *exposure drift*: auto gain / exposure changes between the plate and the frame, modelled as a global affine
  map `frame ≈ gain * plate + offset`, fitted robustly on the pixels that agree with the plate;
- *cast shadows*: a shadow lowers the light reaching a surface, so it multiplies the (offset-free) plate by a
  factor `s` in [`shadow_lo`, `shadow_hi`] without changing its texture; a pixel is a shadow when a local
  window of the frame is explained by the plate times one such factor (Horprasert et al. 1999's brightness
  distortion, made local so that it also tests texture).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, NamedTuple

import cv2
import numpy as np

from .joints import JOINT_NAMES

if TYPE_CHECKING:
    from .cameras import Cameras
    from .fitness import Observations
    from .sequence import Sequence

__all__ = [
    "ObserveConfig",
    "Observation",
    "LostViewWarning",
    "MIN_VIEWS",
    "silhouette_from_background",
    "silhouettes",
    "edge_map",
    "silhouette_map",
    "sample_silhouette_pixels",
    "observe",
    "observe_images",
    "undistort_maps",
    "device_observations",
    "frame_observations",
    "warn_lost",
]


@dataclass(frozen=True)
class ObserveConfig:
    """Thresholds and kernel sizes of the image cues. Grey levels are 0..255; sizes are pixels.

    **Background subtraction** (`silhouette_from_background`):

    - `correct_exposure`: fit and undo a global `frame ≈ gain * plate + offset` change before differencing.
    - `exposure_stride`: the fit uses every `exposure_stride`-th pixel in x and y (speed; 6 → 8.5k of 640x480).
    - `exposure_iterations`: rounds of trimmed least squares in that fit.
    - `max_gain`: gains outside [1 / max_gain, max_gain] are treated as a failed fit (offset only).
    - `diff_threshold`: minimum |frame - corrected plate| for a pixel to be foreground.
    - `diff_sigmas`: the threshold is at least this many times the noise level estimated by the exposure fit,
      so a noisy camera gets a higher threshold by itself.
    - `contrast_fraction`, `contrast_radius`: a foreground pixel must also differ from the plate by at least
      this fraction of the largest difference within `contrast_radius` px (0: no such test). Blur spreads every
      edge over a few pixels; this puts the mask boundary at the same fraction of the local contrast whatever
      the contrast, where a fixed threshold low enough for dull clothing grows high-contrast silhouettes by
      the blur's width (on the example: IoU 0.94 with the fixed threshold alone, 0.99 with this test).
    - `shadow_lo`, `shadow_hi`: range of the darkening factor of a cast shadow (frame / plate, offset removed).
    - `shadow_window`: side of the square window in which a shadow must be the plate times one factor.
      A larger window tests texture more strictly (a 3 px window fits inside one 4 px square of a dark
      checkered object and calls it a shadow; 5 does not) but keeps a rim of half its width along hard shadow
      edges and next to the person as foreground (the opening removes most of the former).
    - `shadow_residual_sigmas`, `shadow_residual_min`: the window's RMS residual from `factor * plate` must stay
      below `max(shadow_residual_min, shadow_residual_sigmas * noise)` grey levels for the pixel to be a shadow.
    - `shadow_min_plate`: plate grey level (after gain) below which no shadow test is made (a ratio is
      meaningless on black).
    - `shadow_min_texture`: the plate's standard deviation in the window must be at least this many noise
      levels for the window to vouch for a shadow (0: no such test). On a flat plate (a white wall, a plain
      floor) a darker flat object — skin, a T-shirt — is `factor * plate` too, and grey levels cannot tell it
      from a shadow; with this test it is foreground there (a cast shadow on a flat surface then is too).
    - `open_size`: side of the square opening kernel that removes speckle and thin shadow rims (<= 1: none).
    - `close_size`: side of the square closing kernel that mends cracks (<= 1: none). Off by default: closing
      also bridges the narrow real gaps between limbs (on the example IoU drops from 0.99 to 0.985), and the
      hole filling below already mends enclosed cracks.
    - `max_hole_area`: background holes inside the mask smaller than this are filled; larger ones (between an
      arm and the torso, between the legs) are real and kept.
    - `min_component_area`: connected foreground components smaller than this are dropped.
    - `max_component_gap`: when > 0, components further than this from the largest one (the person) are
      dropped too: a plate that is wrong somewhere (a light change, an object moved, a reflection on a dark
      floor) makes blobs no pose can cover, and the coverage term would pull the nearest limb towards them.
      0: every component is kept (a capture may show several people; a limb may be cut off by a hole).

    **Maps** (`edge_map`, `silhouette_map`):

    - `edge_threshold`: Sobel (3x3) gradient magnitudes below this are dropped (a step of h grey levels gives
      up to 4h; sensor noise of sigma 1.5 gives ~7).
    - `edge_dilation`: edges are kept only within this distance of the silhouette.
    - `edge_band`: when > 0, edges are kept only within this distance of the silhouette's *boundary* (inside
      or out), not inside it: texture, clothing folds and background seen through holes inside the silhouette
      are not outlines (0: the whole dilated silhouette, Balan et al.'s).
    - `edge_percentile`: the edge map is divided by this percentile of its nonzero values (and clipped to 1),
      not by its maximum (100): on real images a few very strong edges (skin against black clothing) would
      otherwise make every other outline faint.
    - `edge_blur`: Gaussian sigma that smooths the edge map (so the edge term has a basin, not a needle).
    - `silhouette_blur`: Gaussian sigma of the silhouette map (0: the binary mask itself).
    - `silhouette_fill`: side of an elliptic closing applied to the mask for the silhouette *map* only (<= 1:
      none), so that holes and cracks (dark clothing over a dark object, parts of the person left in a plate
      made without an empty scene) do not penalise model points that fall in them; the coverage samples are
      still taken from the mask itself, so a filled hole is never a pixel the model is asked to cover.

    **Check** (`silhouettes`): a view whose silhouette is empty, or covers more than `max_foreground_fraction`
    of its image, is refused (`apsojax.sequence.SilhouetteError`, naming the file, camera and frame).

    **Lost views** (`observe`): `missing_views` is what a frame does with a view whose image (or given mask)
    is missing or unreadable, or whose silhouette the check refuses: ``"error"`` (default) stops with that
    error; ``"skip"`` scores the frame on its other views (the view gets weight 0 in the fitness and blank
    maps, `LostViewWarning` names the file), as long as at least `MIN_VIEWS` remain.
    """

    # metadata: the bounds apsojax.config checks ("ge"/"gt" lower, "le" upper; upper bounds on sizes and
    # iterations keep a hostile configuration from allocating or looping without end)
    correct_exposure: bool = True
    exposure_stride: int = field(default=6, metadata={"ge": 1, "le": 1000})
    exposure_iterations: int = field(default=4, metadata={"ge": 1, "le": 100})
    max_gain: float = field(default=2.0, metadata={"ge": 1.0})
    diff_threshold: float = field(default=18.0, metadata={"ge": 0})
    diff_sigmas: float = field(default=6.0, metadata={"ge": 0})
    contrast_fraction: float = field(default=0.4, metadata={"ge": 0, "le": 1})
    contrast_radius: int = field(default=2, metadata={"ge": 0, "le": 100})
    shadow_lo: float = field(default=0.3, metadata={"gt": 0, "le": 1})
    shadow_hi: float = field(default=0.95, metadata={"gt": 0, "le": 1})
    shadow_window: int = field(default=5, metadata={"ge": 0, "le": 101})
    shadow_residual_sigmas: float = field(default=3.0, metadata={"ge": 0})
    shadow_residual_min: float = field(default=3.0, metadata={"ge": 0})
    shadow_min_plate: float = field(default=8.0, metadata={"ge": 0})
    shadow_min_texture: float = field(default=0.0, metadata={"ge": 0})
    open_size: int = field(default=3, metadata={"ge": 0, "le": 101})
    close_size: int = field(default=1, metadata={"ge": 0, "le": 101})
    max_hole_area: int = field(default=40, metadata={"ge": 0})
    min_component_area: int = field(default=100, metadata={"ge": 0})
    max_component_gap: int = field(default=0, metadata={"ge": 0, "le": 200})
    edge_threshold: float = field(default=40.0, metadata={"ge": 0})
    edge_dilation: int = field(default=5, metadata={"ge": 0, "le": 100})
    edge_band: int = field(default=0, metadata={"ge": 0, "le": 100})
    edge_percentile: float = field(default=100.0, metadata={"gt": 0, "le": 100})
    edge_blur: float = field(default=1.5, metadata={"ge": 0, "le": 100})
    silhouette_blur: float = field(default=1.0, metadata={"ge": 0, "le": 100})
    silhouette_fill: int = field(default=0, metadata={"ge": 0, "le": 101})
    max_foreground_fraction: float = field(default=0.5, metadata={"gt": 0, "le": 1})
    missing_views: Literal["error", "skip"] = "error"

    def __post_init__(self):
        if self.missing_views not in ("error", "skip"):
            raise ValueError(f"missing_views must be 'error' or 'skip', got {self.missing_views!r}")


# NOTE: lost views (issue 11, item 4), choices the issue leaves open:
# * what is lost: a view whose image or given mask is missing or unreadable (any `SequenceError` reading it),
#   and also one whose silhouette `_check_silhouettes` refuses (empty, or most of the image): a dropped frame
#   often arrives as a black or frozen image, and that check is what catches it; with "error" both stop the run.
# * a lost view keeps its place (the arrays stay (C, ...), blank maps, weight 0 in the fitness), so the frame
#   program is the same; the initial frame follows the same rule (the radius calibration reads it).
# * fewer than MIN_VIEWS usable views is an error naming the frame rather than a frame tracked on one view
#   (or none), which would give a plausible-looking pose with no depth.
MIN_VIEWS = 2
"""With ``missing_views: skip``, a frame that has lost views needs at least this many usable ones (one view
alone cannot place a body in depth); fewer is a `apsojax.sequence.SequenceError` naming the frame."""


class LostViewWarning(UserWarning):
    """A view of a frame was skipped (``missing_views: skip``); the message names the file and the problem."""


class Observation(NamedTuple):
    """What the fitness reads for one frame, numpy arrays over C cameras (order of the sequence).

    - `silhouette`: (C, H, W) uint8, the silhouette map (`silhouette_map` of the binary mask), 0..255.
    - `edges`: (C, H, W) uint8, the edge map (`edge_map`), 0..255 for [0, 1].
    - `coverage_points`: (C, K, 2) float32, (x, y) pixel coordinates of K foreground pixels per view
      (`sample_silhouette_pixels`), for the term that checks the image silhouette is covered by the model.
    - `coverage_valid`: (C, K) bool, False on padding rows (views with fewer than K foreground pixels).
    - `view_valid`: (C,) bool, False for a lost view (skipped, blank maps), or None: every view is there.
    - `lost`: one line per lost view, naming its file and what is wrong with it.
    """

    silhouette: np.ndarray
    edges: np.ndarray
    coverage_points: np.ndarray
    coverage_valid: np.ndarray
    view_valid: np.ndarray | None = None
    lost: tuple[str, ...] = ()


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


def _median(a: np.ndarray) -> float:
    """`np.median` of a 1-D float array, bit for bit (the middle element, or the mean of the middle two), without
    its overhead: one partition at the middle."""
    n = a.size
    h = n // 2
    part = np.partition(a, h)
    if n % 2:
        return float(part[h])
    return float((np.max(part[:h]) + part[h]) / 2.0)  # the largest of the lower half is the (h - 1)-th


def _exposure_fit(image: np.ndarray, plate: np.ndarray, config: ObserveConfig) -> tuple[float, float, float]:
    """Robust fit of `image ≈ gain * plate + offset`; returns (gain, offset, noise sigma).

    NOTE: foreground and shadows are outliers of this model (a few % to a few tens of % of the pixels), so a
    plain least-squares fit would be biased by them. We start from gain 1 and the median difference (a
    breakdown point of 50 %), then alternate: residuals -> robust scale (MAD) -> least squares on the pixels
    whose residual is within 3 scales. Saturated pixels (0 or 255 in the frame) are excluded, since clipping
    breaks the affine model. The noise sigma that comes out (MAD of the inliers' residuals) sets the
    foreground threshold and the shadow test's tolerance. The arithmetic is that of `np.median`, `np.var` and
    `np.mean` on the same arrays in the same order, so the fit is bit for bit what they give, with less
    overhead (each mean and |residual| computed once, reductions called directly, and no more rounds once the
    fit stops changing).
    """
    s = max(int(config.exposure_stride), 1)
    x = plate[::s, ::s].astype(np.float64).ravel()
    y = image[::s, ::s].astype(np.float64).ravel()
    unclipped = (y > 0) & (y < 255)
    # (2, N): its rows are contiguous, so each reduction below is numpy's on x or y alone, bit for bit
    xy = np.stack([x, y]).compress(unclipped, axis=1)
    x, y = xy
    if x.size < 16:
        return 1.0, 0.0, 1.0
    gain, offset = 1.0, 0.0
    if config.correct_exposure:
        offset = _median(y - x)
    r = y - (gain * x + offset)
    if not config.correct_exposure:
        return gain, offset, max(1.4826 * _median(np.abs(r - _median(r))), 0.5)
    # NOTE: here the median of r is exactly 0 (x, y are integers and the offset is their differences' median, a
    # multiple of 1/2, so r is exact and shifts the differences by their median): its MAD is the median of |r|.
    abs_r = np.abs(r)
    sigma = 1.4826 * _median(abs_r)
    state = (gain, offset, sigma)
    for _ in range(max(int(config.exposure_iterations), 1)):
        inlier = abs_r <= 3.0 * max(sigma, 0.5)
        xi, yi = xy.compress(inlier, axis=1)
        n = xi.size
        if n < 16:
            break
        mx, my = np.add.reduce(xi) / n, np.add.reduce(yi) / n  # xi.mean(), yi.mean()
        dx = xi - mx
        var_x = float(np.add.reduce(dx * dx) / n)  # np.var(xi)
        if var_x < 1e-6:  # textureless plate: only the offset is observable
            gain, offset = 1.0, _median(yi - xi)
        else:
            gain = float(np.add.reduce(dx * (yi - my)) / n) / var_x
            offset = float(my - gain * mx)
        if not (1.0 / config.max_gain <= gain <= config.max_gain) or not np.isfinite(offset):
            gain, offset = 1.0, _median(y - x)
        r = y - (gain * x + offset)
        abs_r = np.abs(r)
        ri = abs_r[abs_r <= 3.0 * max(sigma, 0.5)]
        sigma = 1.4826 * _median(ri) if ri.size else sigma
        if (gain, offset, sigma) == state:  # a fixed point: every further round repeats this one, bit for bit
            break
        state = (gain, offset, sigma)
    return gain, offset, max(sigma, 0.5)


def _components(binary: np.ndarray, connectivity: int) -> tuple[int, np.ndarray]:
    """OpenCV's labelling (labels only: its per-component statistics cost several times the labelling), with
    16-bit labels where they cannot overflow (a w x h image has at most w h / 2 + 1 labels), for `_per_label`."""
    ltype = cv2.CV_16U if binary.size < 131_000 else cv2.CV_32S
    return cv2.connectedComponents(binary, connectivity=connectivity, ltype=ltype)


def _per_label(labels: np.ndarray, table: np.ndarray) -> np.ndarray:
    """`table[labels]` for a uint8 `table` of one value per label (a 16-bit table look-up for 16-bit labels)."""
    if labels.dtype != np.uint16:
        return table[labels]
    full = np.zeros(65536, np.uint8)
    full[: table.size] = table
    return cv2.LUT(labels, full)


def _fill_small_holes(mask: np.ndarray, max_area: int) -> np.ndarray:
    """Background components of a 0 / 255 mask (4-connected) smaller than `max_area` that do not touch its
    border, set to 255."""
    if max_area <= 0:
        return mask
    n, labels = _components(cv2.bitwise_not(mask), 4)
    if n <= 1:
        return mask
    inside = np.ones(n, bool)
    inside[0] = False  # label 0 is the foreground itself here
    for edge in (labels[0], labels[-1], labels[:, 0], labels[:, -1]):
        inside[edge] = False
    if not inside.any():
        return mask
    small = (np.bincount(labels.ravel(), minlength=n) < max_area) & inside
    if not small.any():
        return mask
    return cv2.bitwise_or(mask, _per_label(labels, np.where(small, 255, 0).astype(np.uint8)))


def _keep_large_components(mask: np.ndarray, min_area: int) -> np.ndarray:
    """The 8-connected components of a 0 / 255 mask of at least `min_area` pixels."""
    if min_area <= 1:
        return mask
    n, labels = _components(mask, 8)
    if n <= 1:
        return mask
    if n == 2:  # one component: the mask itself, or nothing
        return mask if cv2.countNonZero(mask) >= min_area else np.zeros_like(mask)
    keep = np.where(np.bincount(labels.ravel(), minlength=n) >= min_area, 255, 0).astype(np.uint8)
    keep[0] = 0
    return _per_label(labels, keep)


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
    textured = True
    if config.shadow_min_texture > 0:
        s_p = cv2.boxFilter(plate0, -1, (size, size), borderType=border)
        textured = (s_pp - s_p * s_p) >= np.float32((config.shadow_min_texture * sigma) ** 2)
    return (
        textured
        & (plate0 >= config.shadow_min_plate)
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
    components dropped. Only the difference (or an 8-bit bound of it) sees the whole image; the rest runs on the
    bounding box of the candidates, grown by each filter's reach (the same mask as on the whole image).
    """
    image = _as_grey(image, "image")
    plate = _as_grey(background, "background")
    if image.shape != plate.shape:
        raise ValueError(f"image {image.shape} and background {plate.shape} differ in size.")
    return _subtract(image, plate, config)[0]


def _box_of(mask: np.ndarray, within: tuple[slice, slice] | None = None) -> tuple[slice, slice] | None:
    """Tight bounding box of the nonzero pixels of `mask[within]`, in `mask`'s coordinates; None if empty (any
    dtype; a pixel of a multi-channel image is nonzero when one of its channels is)."""
    y0, x0 = (0, 0) if within is None else (within[0].start, within[1].start)
    crop = mask if within is None else mask[within]
    if crop.dtype != np.uint8 or crop.ndim != 2:
        crop = crop != 0 if crop.ndim == 2 else (crop != 0).any(axis=tuple(range(2, crop.ndim)))
        crop = crop.view(np.uint8)
    x, y, w, h = cv2.boundingRect(crop)
    if w == 0 or h == 0:
        return None
    return slice(y0 + y, y0 + y + h), slice(x0 + x, x0 + x + w)


def _grow(box: tuple[slice, slice], margin: int, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """`box` grown by `margin` on every side, clipped to an image of `shape`."""
    rows, cols = shape[:2]
    return (
        slice(max(box[0].start - margin, 0), min(box[0].stop + margin, rows)),
        slice(max(box[1].start - margin, 0), min(box[1].stop + margin, cols)),
    )


def _shift(box: tuple[slice, slice], by: tuple[slice, slice], sign: int = 1) -> tuple[slice, slice]:
    """`box` moved by the corner of `by`: from `by`'s coordinates to the image's (sign 1) or back (-1)."""
    return tuple(slice(b.start + sign * o.start, b.stop + sign * o.start) for b, o in zip(box, by))


def _subtract(
    image: np.ndarray, plate: np.ndarray, config: ObserveConfig, out: np.ndarray | None = None
) -> tuple[np.ndarray, tuple[slice, slice] | None]:
    """`silhouette_from_background` of checked grey views (into zeros `out` when given), and the tight bounding
    box of the mask (or None).

    NOTE: everything runs on crops, each grown by the reach of the filter applied to it, so that every pixel
    that can be foreground gets the value the whole-image computation gives it. The whole image only sees an
    8-bit test that bounds where the candidates (`diff > threshold`) can be: since
    `|(i - offset) - gain q| <= |i - q| + |offset| + |gain - 1| 255` for grey levels i, q, a candidate has
    `|i - q| > threshold - |offset| - |gain - 1| 255 - 1` (the 1 covers float rounding); when that bound is
    above 0 (gain within ~7 % of 1 at the default threshold) the float difference is computed on the box of
    the pixels that pass it, else on the whole image. The contrast test's dilation runs on the candidates' box
    grown by its radius (on the whole image it was the costliest step), and the shadow test and the clean-up
    on the same box as before (the contrast-tested candidates' box grown by `margin`).
    """
    out = np.zeros(image.shape, np.uint8) if out is None else out
    gain, offset, sigma = _exposure_fit(image, plate, config)
    gain32, offset32 = np.float32(gain), np.float32(offset)
    threshold = max(float(config.diff_threshold), float(config.diff_sigmas) * sigma)
    contrast = config.contrast_fraction > 0 and config.contrast_radius > 0
    radius = int(config.contrast_radius) if contrast else 0
    bound = threshold - abs(float(offset32)) - abs(float(gain32) - 1.0) * 255.0 - 1.0
    crop = (slice(0, image.shape[0]), slice(0, image.shape[1]))
    if bound > 0:
        near = _box_of(cv2.absdiff(image, plate) > bound)
        if near is None:
            return out, None
        crop = _grow(near, radius, image.shape)

    # Offset-free frame and plate in the frame's exposure: a shadow then scales one into the other.
    def offset_free(box):
        frame0 = image[box].astype(np.float32)
        frame0 -= offset32
        return frame0, gain32 * plate[box].astype(np.float32)

    diff = cv2.absdiff(*offset_free(crop))
    candidate = diff > threshold
    box0 = _box_of(candidate)
    if box0 is None:
        return out, None
    box0 = _grow(_shift(box0, crop), radius, image.shape)  # inside `crop`, which is grown by the radius too
    diff, candidate = diff[_shift(box0, crop, -1)], candidate[_shift(box0, crop, -1)]
    if contrast:
        r = 2 * radius + 1
        candidate &= diff >= np.float32(config.contrast_fraction) * cv2.dilate(diff, np.ones((r, r), np.uint8))

    margin = max(int(config.shadow_window), int(config.open_size), int(config.close_size), 1) + 2
    tight = _box_of(candidate)
    if tight is None:
        return out, None
    tight = _shift(tight, box0)
    box = _grow(tight, margin, image.shape)
    mask = np.zeros((box[0].stop - box[0].start, box[1].stop - box[1].start), np.uint8)
    mask[_shift(tight, box, -1)] = candidate[_shift(tight, box0, -1)]
    if config.shadow_hi > config.shadow_lo:
        mask[_shadow(*offset_free(box), sigma, config)] = 0
    mask *= np.uint8(255)
    if config.open_size > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_size,) * 2, np.uint8))
    if config.close_size > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_size,) * 2, np.uint8))
    # NOTE: holes are background components of the crop that do not touch its border; a hole of the crop
    # touching the crop border but not the image border is impossible, since the crop has a background margin
    # on every side where it is not the image border itself.
    mask = _fill_small_holes(mask, int(config.max_hole_area))
    mask = _keep_large_components(mask, int(config.min_component_area))
    if config.max_component_gap > 0:
        mask = _keep_near_largest(mask, int(config.max_component_gap))
    out[box] = mask
    return out, _box_of(out, box)


def _keep_near_largest(mask: np.ndarray, gap: int) -> np.ndarray:
    """The 8-connected components of a 0 / 255 mask linked to its largest one by a chain of components each
    within `gap` px of the next (a person cut into pieces by holes stays whole; a blob further off goes)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 2:
        return mask
    keep = np.zeros(n, np.uint8)
    keep[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))] = 255
    kernel = _ellipse(2 * gap + 1)
    while True:
        near = cv2.dilate(keep[labels], kernel)
        touched = np.unique(labels[(near > 0) & (labels > 0)])
        if (keep[touched] == 255).all():
            return keep[labels]
        keep[touched] = 255


def silhouettes(seq: Sequence, frame: int, config: ObserveConfig = ObserveConfig()) -> np.ndarray:
    """Binary foreground masks of all views of one frame; (C, H, W) uint8, 0 / 255.

    The sequence's given masks (`silhouettes/`) when it has them, otherwise background subtraction against its
    plates (`backgrounds/`). Raises `SequenceError` when the sequence has neither.
    """
    return _masks(seq, frame, config)[0]


def _read_images(seq: Sequence, frame: int, lost: dict[int, str] | None) -> np.ndarray:
    """The frame's (C, H, W) images. With ``lost`` (a dict: skip lost views) a view that cannot be read is
    blank and ``lost[c]`` says why (one line naming the file); without, the first such view raises."""
    if lost is None:
        return seq.images(frame)
    from .sequence import SequenceError

    w, h = seq.image_size
    images = np.zeros((len(seq.camera_names), h, w), np.uint8)
    for c in range(len(seq.camera_names)):
        try:
            images[c] = seq.image(frame, c)
        except SequenceError as e:
            lost[c] = str(e)
    return images


def _masks(
    seq: Sequence,
    frame: int,
    config: ObserveConfig,
    images: np.ndarray | None = None,
    lost: dict[int, str] | None = None,
) -> tuple[np.ndarray, list[tuple[slice, slice] | None]]:
    """`silhouettes` (from the frame's `images` when given) and each mask's tight bounding box. With ``lost``
    (skip mode) the views in it, and any view whose mask cannot be read or fails the check (added to it), get
    an empty mask."""
    from .sequence import SequenceError

    if seq.has_silhouettes:
        if lost is None:
            binary = np.stack([_binarize(m) for m in seq.silhouettes(frame)])
        else:
            w, h = seq.image_size
            binary = np.zeros((len(seq.camera_names), h, w), np.uint8)
            for c in range(len(seq.camera_names)):
                if c in lost:
                    continue
                try:
                    binary[c] = _binarize(seq.silhouette(frame, c))
                except SequenceError as e:
                    lost[c] = str(e)
        _check_silhouettes(seq, frame, binary, config, lost)
        for c in lost or ():
            binary[c] = 0
        return binary, [_box_of(m) for m in binary]
    if not seq.has_backgrounds:
        raise SequenceError(
            f"{seq.path}: the sequence has neither silhouettes/ nor backgrounds/, so no silhouette can be "
            "extracted; add background plates (backgrounds/<cam>.png) or given masks (silhouettes/<cam>/)."
        )
    images = _read_images(seq, frame, lost) if images is None else images
    if not lost:
        binary, boxes = _subtract_views(images, seq.backgrounds(), config)
    else:  # the views still there only
        keep = [c for c in range(len(images)) if c not in lost]
        binary, boxes = np.zeros_like(images), [None] * len(images)
        if keep:
            binary[keep], kept = _subtract_views(images[keep], seq.backgrounds()[keep], config)
            for c, box in zip(keep, kept):
                boxes[c] = box
    _check_silhouettes(seq, frame, binary, config, lost)
    for c in lost or ():
        binary[c], boxes[c] = 0, None
    return binary, boxes


def _check_silhouettes(
    seq: Sequence, frame: int, binary: np.ndarray, config: ObserveConfig, lost: dict[int, str] | None = None
) -> None:
    """Refuse (`apsojax.sequence.SilhouetteError`) a view whose silhouette is empty (nothing to track it by: a
    wrong plate, a mask of another frame, the person out of view) or covers more than
    `max_foreground_fraction` of its image (an inverted mask, a plate of another scene, a change of light):
    tracking on it would give a plausible-looking, wrong pose. With ``lost`` (skip mode) such a view is added
    to it instead, and the views already in it are not checked."""
    from .sequence import SilhouetteError

    f = int(frame) % seq.n_frames
    for c, cam in enumerate(seq.camera_names):
        if lost is not None and c in lost:
            continue
        n = int(np.count_nonzero(binary[c]))
        frac = n / binary[c].size
        if n and frac <= config.max_foreground_fraction:
            continue
        if seq.has_silhouettes:
            where, how = seq.path / "silhouettes" / cam / f"{f:06d}.png", "the given mask"
            hint = "is it of another frame?" if not n else "is it inverted (foreground must be white)?"
        else:
            where = seq.path / "images" / cam / f"{f:06d}.png"
            how = f"background subtraction against {seq.path / 'backgrounds' / f'{cam}.png'}"
            hint = "is the person out of view, or the plate wrong?" if not n else "is the plate of another scene?"
        what = (
            "is empty"
            if not n
            else f"covers {frac:.0%} of the image (observe.max_foreground_fraction: {config.max_foreground_fraction:g})"
        )
        error = SilhouetteError(f"{where}: camera {cam!r}, frame {f}: the silhouette from {how} {what}; {hint}", cam, f)
        if lost is None:
            raise error
        lost[c] = str(error)


def _subtract_views(images, plates, config) -> tuple[np.ndarray, list[tuple[slice, slice] | None]]:
    """`_subtract` of every view: (C, H, W) masks and their boxes."""
    images, plates = [_as_grey(i, "image") for i in images], [_as_grey(b, "background") for b in plates]
    if any(i.shape != b.shape for i, b in zip(images, plates)):
        raise ValueError(f"images {images[0].shape} and backgrounds {plates[0].shape} differ in size.")
    binary = np.zeros((len(images), *images[0].shape), np.uint8)
    return binary, [_subtract(i, b, config, out)[1] for i, b, out in zip(images, plates, binary)]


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
    out = np.zeros(image.shape, np.uint8)
    _edges_into(out, image, near, _box_of(near), config)
    return out


def _edges_into(out, image, binary, tight, config: ObserveConfig) -> None:
    """`edge_map` of a 0 / 255 mask whose nonzero pixels lie in the box `tight`, written into zeros `out`."""
    if tight is None:
        return
    d = max(int(config.edge_dilation), 0)
    band = max(int(config.edge_band), 0)
    blur = max(float(config.edge_blur), 0.0)
    # Everything happens within the dilated mask and the blur's reach: work on that crop only (speed).
    box = _grow(tight, max(d, band) + int(np.ceil(4.0 * blur)) + 2, image.shape)
    near = binary[box]
    if band > 0:  # the band around the boundary: dilated minus eroded (the crop border counts as background)
        inner = cv2.erode(near, _ellipse(2 * band + 1), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        near = cv2.subtract(cv2.dilate(near, _ellipse(2 * max(d, band) + 1)), inner)
    elif d > 0:
        near = cv2.dilate(near, _ellipse(2 * d + 1))
    # Sobel on the crop with BORDER_REPLICATE; the crop boundary is >= 2 px outside the dilated mask, so the
    # values that survive the masking do not depend on where the crop was cut.
    grey = image[box].astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    magnitude = cv2.magnitude(gx, gy)
    magnitude[(magnitude < config.edge_threshold) | (near == 0)] = 0.0
    if blur > 0:
        magnitude = cv2.GaussianBlur(magnitude, (0, 0), blur, borderType=cv2.BORDER_CONSTANT)
    if config.edge_percentile < 100:
        nz = magnitude[magnitude > 0]
        peak = float(np.percentile(nz, config.edge_percentile)) if nz.size else 0.0
    else:
        peak = float(magnitude.max())
    if peak <= 0.0:
        return
    out[box] = np.clip(magnitude * np.float32(255.0 / peak) + 0.5, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _ellipse(size: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    kernel.flags.writeable = False
    return kernel


def silhouette_map(mask: np.ndarray, config: ObserveConfig = ObserveConfig()) -> np.ndarray:
    """The silhouette map the fitness reads; (H, W) uint8, 0..255.

    The binary mask (nonzero = foreground), blurred with a Gaussian of sigma `silhouette_blur` so that the
    silhouette term changes smoothly as a model edge crosses the image edge, instead of in one-pixel steps.
    """
    binary = np.where(np.asarray(mask) > 0, 255, 0).astype(np.uint8)
    if float(config.silhouette_blur) <= 0:
        return binary
    out = np.zeros_like(binary)
    _silhouette_into(out, binary, _box_of(binary), config)
    return out


def _silhouette_into(out, binary, tight, config: ObserveConfig) -> None:
    """`silhouette_map` of a 0 / 255 mask whose nonzero pixels lie in the box `tight`, written into zeros `out`."""
    sigma = float(config.silhouette_blur)
    if tight is None:
        return
    fill = int(config.silhouette_fill)
    if fill > 1:  # the closing reaches fill // 2 px beyond the mask: work on the crop grown by that
        box = _grow(tight, fill // 2 + 1, binary.shape)
        closed = np.zeros_like(binary)
        closed[box] = cv2.morphologyEx(binary[box], cv2.MORPH_CLOSE, _ellipse(fill | 1))
        binary, tight = closed, _box_of(closed, box)
        if tight is None:
            return
    if sigma <= 0:
        out[tight] = binary[tight]
        return
    box = _grow(tight, int(np.ceil(4.0 * sigma)) + 1, binary.shape)
    out[box] = cv2.GaussianBlur(binary[box], (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _morton(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Z-order (Morton) code of 16-bit pixel coordinates: interleaved bits, y above x."""
    return _spread(x) | (_spread(y) << 1)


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
    _sample_into(points, valid, mask, _box_of(np.where(mask != 0, 255, 0).astype(np.uint8)))
    return points, valid


def _spread(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.uint32) & 0xFFFF
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    return (v | (v << 1)) & 0x55555555


def _compact(v: np.ndarray) -> np.ndarray:
    """The inverse of `_spread`: every other bit of `v`, from bit 0."""
    v = v & 0x55555555
    v = (v | (v >> 1)) & 0x33333333
    v = (v | (v >> 2)) & 0x0F0F0F0F
    v = (v | (v >> 4)) & 0x00FF00FF
    return (v | (v >> 8)) & 0x0000FFFF


def _sample_into(points, valid, mask, tight) -> None:
    """`sample_silhouette_pixels` of a mask whose nonzero pixels lie in the box `tight`, into zeros `points`,
    `valid`. NOTE: Morton codes are distinct per pixel, so sorting the codes (and decoding the chosen ones)
    orders the pixels exactly as a stable argsort of them does, at a fraction of its cost."""
    k = points.shape[0]
    if tight is None or k == 0:
        return
    rows = np.arange(tight[0].start, tight[0].stop)
    cols = np.arange(tight[1].start, tight[1].stop)
    codes = (_spread(cols)[None, :] | (_spread(rows)[:, None] << 1))[mask[tight] != 0]
    codes.sort()
    n = codes.size
    if n > k:
        codes = codes[((np.arange(k) + 0.5) * (n / k)).astype(np.int64)]
    m = codes.size
    points[:m, 0] = _compact(codes)
    points[:m, 1] = _compact(codes >> 1)
    valid[:m] = True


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
        binary, boxes = np.stack([_binarize(m) for m in masks]), None
    elif backgrounds is not None:
        backgrounds = np.asarray(backgrounds)
        if backgrounds.shape != images.shape:
            raise ValueError(f"backgrounds {backgrounds.shape} and images {images.shape} differ in shape.")
        binary, boxes = _subtract_views(images, backgrounds, config)
    else:
        raise ValueError("observe_images needs either masks= (given silhouettes) or backgrounds= (plates).")
    return _observation(images, binary, config, coverage_points, boxes)


def _observation(
    images: np.ndarray, binary: np.ndarray, config: ObserveConfig, k: int, boxes: list | None = None
) -> Observation:
    """The maps and samples of (C, H, W) 0 / 255 masks (`boxes`: each one's tight bounding box, when known),
    each computed on the crop of the mask's box that its filters reach, into zero-filled (C, ...) outputs."""
    boxes = [_box_of(m) for m in binary] if boxes is None else boxes
    sil = np.zeros(binary.shape, np.uint8)
    edges = np.zeros(binary.shape, np.uint8)
    points = np.zeros((len(binary), k, 2), np.float32)
    valid = np.zeros((len(binary), k), bool)
    for c, (image, mask, box) in enumerate(zip(images, binary, boxes)):
        _silhouette_into(sil[c], mask, box, config)
        _edges_into(edges[c], _as_grey(image, "image"), mask, box, config)
        _sample_into(points[c], valid[c], mask, box)
    return Observation(silhouette=sil, edges=edges, coverage_points=points, coverage_valid=valid)


def observe(
    seq: Sequence, frame: int, config: ObserveConfig = ObserveConfig(), coverage_points: int = 128
) -> Observation:
    """The `Observation` of one frame of a sequence: silhouettes (given or by background subtraction, see
    `silhouettes`), their maps, edge maps and `coverage_points` silhouette samples per view.

    With ``config.missing_views == "skip"``, a view whose image or given mask is missing or unreadable, or
    whose silhouette the check refuses, is lost: blank maps, ``view_valid`` False, a line in ``lost``; fewer
    than `MIN_VIEWS` usable views is a `apsojax.sequence.SequenceError` naming the frame. Without lost views
    the result is what ``"error"`` gives (``view_valid`` None)."""
    lost: dict[int, str] | None = {} if config.missing_views == "skip" else None
    images = _read_images(seq, frame, lost)  # read once, for the subtraction and the edges
    binary, boxes = _masks(seq, frame, config, images, lost)
    obs = _observation(images, binary, config, coverage_points, boxes)
    if not lost:
        return obs
    from .sequence import SequenceError

    n_views = len(seq.camera_names)
    usable = n_views - len(lost)
    reasons = tuple(lost[c] for c in sorted(lost))
    if usable < MIN_VIEWS:
        f = int(frame) % seq.n_frames
        raise SequenceError(
            f"{seq.path}: frame {f}: only {usable} of {n_views} views usable, and tracking needs at least "
            f"{MIN_VIEWS} (observe.missing_views: skip); lost: {' | '.join(reasons)}"
        )
    valid = np.ones(n_views, bool)
    valid[sorted(lost)] = False
    return obs._replace(view_valid=valid, lost=reasons)


# ------------------------------------------------------------------------- to the device (distortion-free)


@functools.lru_cache(maxsize=16)
def _undistort_maps(K: bytes, dist: bytes, size: tuple[int, int]):
    """OpenCV's fixed-point undistortion maps of one camera, and for each output row (column) the first and
    last source row (column) its pixels read: `(map1, map2, row_lo, row_hi, col_lo, col_hi)`, read-only."""
    K_, d_ = np.frombuffer(K).reshape(3, 3), np.frombuffer(dist)
    m1, m2 = cv2.initUndistortRectifyMap(K_, d_, None, K_, size, cv2.CV_16SC2)
    # NOTE: with CV_16SC2 maps, INTER_LINEAR reads the source pixels (x, y) .. (x + 1, y + 1), (x, y) = map1.
    sx, sy = m1[..., 0].astype(np.int64), m1[..., 1].astype(np.int64)
    reach = (sy.min(1), sy.max(1) + 1, sx.min(0), sx.max(0) + 1)
    for a in (m1, m2, *reach):
        a.flags.writeable = False
    return (m1, m2, *reach)


def _remap_box(src_box, reach) -> tuple[slice, slice] | None:
    """The output rows x columns whose pixels can read a pixel of `src_box` (None: none can)."""
    (y0, y1), (x0, x1) = (src_box[0].start, src_box[0].stop - 1), (src_box[1].start, src_box[1].stop - 1)
    row_lo, row_hi, col_lo, col_hi = reach
    rows = np.flatnonzero((row_hi >= y0) & (row_lo <= y1))
    cols = np.flatnonzero((col_hi >= x0) & (col_lo <= x1))
    if rows.size == 0 or cols.size == 0:
        return None
    return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)


def undistort_maps(maps: np.ndarray, cams: Cameras) -> np.ndarray:
    """Resample per-view maps (C, H, W) to the distortion-free pinhole image of each camera (same K).

    ``out[c][K x]`` is ``maps[c]`` at the distorted position of the normalised point ``x`` (bilinear), so
    the fitness kernel reads the maps with the plain pinhole ``K x``. Pixels that see nothing of the
    original image read 0.

    NOTE: a map is zero outside the bounding box of its nonzero pixels, and a remapped pixel is zero unless
    one of the four source pixels it reads lies in that box; so only the output rows and columns that read
    the box (from the per-row and per-column reach of the cached maps) are remapped, the rest is zero. Each
    remapped pixel is what remapping the whole map gives it (OpenCV remaps pixel by pixel), bit for bit.
    """
    maps = np.asarray(maps)
    out = np.zeros_like(maps)
    Ks, dists = np.asarray(cams.K, np.float64), np.asarray(cams.dist, np.float64)  # one transfer each
    for c in range(cams.n):
        K, d = np.ascontiguousarray(Ks[c]), np.ascontiguousarray(dists[c])
        if not np.any(d):
            out[c] = maps[c]
            continue
        src = _box_of(maps[c])
        if src is None:
            continue
        m1, m2, *reach = _undistort_maps(K.tobytes(), d.tobytes(), tuple(int(v) for v in cams.image_size))
        box = _remap_box(src, reach)
        if box is None:
            continue
        out[c][box] = cv2.remap(
            maps[c], m1[box], m2[box], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
    return out


def device_observations(observation: Observation, cams: Cameras, keypoints: np.ndarray | None = None) -> Observations:
    """An :class:`apsojax.observe.Observation` (numpy) as the fitness's device arrays.

    ``keypoints`` (C, 15, 3): the frame's 2D keypoints of the model's joints in the sequence's pixels (x, y,
    confidence; see `apsojax.initialise.sequence_keypoints`), undistorted here like the coverage samples; None
    gives confidence 0 everywhere (the keypoint term is then exactly 0, in the same compiled program).

    Distortion is removed here, once per frame on the host, so the kernel never applies it per sample: the
    silhouette and edge maps are resampled to each camera's pinhole image (:func:`undistort_maps`), and the
    coverage samples undistorted (``cv2.undistortPoints``) into the normalised coordinates the kernel
    compares with projected cone axes.
    """
    import jax

    from .fitness import Observations

    pts = np.asarray(observation.coverage_points, np.float64)
    norm = np.empty_like(pts)
    Ks, dists = np.asarray(cams.K, np.float64), np.asarray(cams.dist, np.float64)  # one transfer each
    for c in range(cams.n):
        norm[c] = cv2.undistortPoints(pts[c].reshape(-1, 1, 2), Ks[c], dists[c]).reshape(-1, 2)
    valid = np.asarray(observation.coverage_valid, bool) & np.all(np.isfinite(norm), -1)
    views = np.ones(cams.n, bool) if observation.view_valid is None else np.asarray(observation.view_valid, bool)
    kp = np.zeros((cams.n, len(JOINT_NAMES), 3), np.float32)
    if keypoints is not None:
        given = np.asarray(keypoints, np.float64)
        if given.shape != kp.shape:
            raise ValueError(f"keypoints of shape {given.shape}, expected {kp.shape} (cameras, joints, x/y/confidence)")
        for c in range(cams.n):
            kn = cv2.undistortPoints(np.nan_to_num(given[c, :, :2]).reshape(-1, 1, 2), Ks[c], dists[c]).reshape(-1, 2)
            conf = np.where(np.isfinite(given[c]).all(-1) & np.isfinite(kn).all(-1), given[c, :, 2], 0.0)
            kp[c, :, :2] = np.where(conf[:, None] > 0, kn, 0.0)
            kp[c, :, 2] = np.clip(conf, 0.0, None)
    arrays = (
        np.asarray(undistort_maps(observation.silhouette, cams), np.uint8),
        np.asarray(undistort_maps(observation.edges, cams), np.uint8),
        np.where(valid[..., None], norm, 0.0).astype(np.float32),
        valid,
        views.astype(np.float32),  # always an array (1: scored, 0: lost), so a lost view does not recompile
        kp,  # always an array too (confidence 0: no keypoints), so keypoints do not recompile either
    )
    return Observations(*jax.device_put(arrays))  # one transfer call for the six (~0.3 ms less than six)


def warn_lost(lost: tuple[str, ...]) -> None:
    """A `LostViewWarning` for each line of ``lost`` (an `Observation`'s: each names a file and its problem)."""
    for reason in lost:
        warnings.warn(f"lost view skipped (observe.missing_views: skip): {reason}", LostViewWarning, stacklevel=3)


def frame_observations(
    seq: Sequence,
    frame: int,
    config: ObserveConfig,
    coverage_points: int,
    cams: Cameras | None = None,
    lost: list[str] | None = None,
    keypoints: np.ndarray | None = None,
) -> Observations:
    """:func:`observe` of one frame, then :func:`device_observations` for ``cams`` (default: the sequence's):
    what the fitness reads for that frame (``keypoints``: the frame's (C, 15, 3), or None). Each lost view's
    line (`Observation.lost`) is appended to ``lost`` when given, else warned (`LostViewWarning`)."""
    obs = observe(seq, frame, config, coverage_points=coverage_points)
    if lost is None:
        warn_lost(obs.lost)
    else:
        lost.extend(obs.lost)
    return device_observations(obs, seq.cameras if cams is None else cams, keypoints)
