"""Synthetic multi-view data: a camera ring, silhouettes and shaded grey images of the cone body (host side).

Everything here is numpy + OpenCV and runs once per frame, for tests, demos and benchmarks with exact ground
truth; nothing is differentiable or jitted except the body's forward kinematics.

The silhouette of a truncated cone seen by a pinhole camera outside it is exactly the convex hull of the
images of its two end circles (the cone is the convex hull of the circles, and a perspective projection maps
convex hulls to convex hulls). We therefore sample each end circle, take the hull in *normalized undistorted*
image coordinates — where it is exact — and only then apply the lens distortion, to a densified outline, so
that distorted views stay correct too (the distorted image of a convex region is not convex).

Limits: a camera inside a cone sees no convex silhouette of it (not handled), and a segment reaching behind a
camera's lens is left out of that view rather than clipped in 3D; neither happens for a ring of cameras
metres away. Grey images use the painter's algorithm with one depth per segment (its axis midpoint), so
where two segments interpenetrate (a thigh and the pelvis) the nearer one simply wins as a whole.

Cast shadows (`shadow=`): each segment's shadow on a floor plane under a distant light is a flat convex
polygon (see `_shadow_outlines`), drawn exactly like a silhouette and multiplied into the plate.
# NOTE: the plate is a picture with no geometry, so the shadow is drawn wherever the floor plane would be
# seen, also where the plate's texture suggests a wall; and the body casts no shadow on itself. A shadow
# multiplies the plate by one factor with its texture kept, as `apsojax.observe` models shadows; a grey
# ambient term (a factor that varies with the plate's grey) is not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import jax
import numpy as np

from .body import JOINT_NAMES, SEGMENT_NAMES, Body, joint_positions, segment_axes
from .cameras import FOV_MARGIN, NEAR_MM, Cameras

if TYPE_CHECKING:
    from .sequence import Sequence as SequenceFolder

__all__ = [
    "ring_cameras",
    "render_silhouettes",
    "render_grey",
    "textured_background",
    "render_sequence",
    "exposure_gains",
    "shadow_direction",
    "CLUTTER_LEVELS",
    "DEFAULT_LIGHT",
]

_CIRCLE_POINTS = 32
_SHIFT = 4  # fixed-point fractional bits for cv2.fillPoly: sub-pixel polygon vertices
_EDGE_STEP_PX = 2.0  # densified outline pieces before distortion, in pixels

# Base grey of every segment (SEGMENT_NAMES order): everything lighter than the mid-grey plates (95-150).
# NOTE: an earlier palette had dark trousers (30-90 grey); over a smooth plate a dark, flat region is exactly
# what a cast shadow looks like in a grey image (the plate times a factor, texture kept), and
# `observe.silhouette_from_background` rightly removed the legs as shadow — trackers then failed at ~300 mm.
# Parts still differ from each other (light shirt, mid trousers, bright shoes) so limbs have edges.
_BASE_GREY = {
    "pelvis": 175,
    "torso": 215,
    "neck": 195,
    "head": 200,
    "clavicle": 220,
    "upperarm": 190,
    "lowerarm": 200,
    "hand": 180,
    "upperleg": 182,
    "lowerleg": 172,
    "foot": 235,
}
_SIDE_OFFSET = {"l": 12, "r": -12}
_SHADE_AMPLITUDE = 25.0  # grey levels between a segment lit side-on and one pointing at the light

DEFAULT_LIGHT = (0.4, -0.3, 0.85)  # world direction towards the distant light that shades (and casts shadows)
CLUTTER_LEVELS = ("low", "high", "heavy")  # `textured_background`'s clutter levels
SHADOW_SOFTNESS_PX = 0.0  # Gaussian blur (pixels) of a cast shadow's edge (0: the hard edge of a small light)
EXPOSURE_PERIOD = 40.0  # frames per cycle of `exposure_gains`' drift


def _base_grey() -> np.ndarray:
    out = []
    for name in SEGMENT_NAMES:
        if name[0] in "lr" and name[1:] in _BASE_GREY:
            out.append(_BASE_GREY[name[1:]] + _SIDE_OFFSET[name[0]])
        else:
            out.append(_BASE_GREY[name])
    return np.asarray(out, dtype=np.float64)


# One compiled program for the geometry of a pose (segment axes and the 15 joints).
@jax.jit
def _geometry(body: Body, pose):
    starts, ends = segment_axes(body, pose)
    return starts, ends, joint_positions(body, pose)


# ----------------------------------------------------------------------------------------------------- cameras


def _look_at(center: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World -> camera rotation of an OpenCV camera (x right, y down, z forward) at `center` facing `target`."""
    forward = target - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    n = np.linalg.norm(right)
    if n < 1e-9:
        raise ValueError("camera looks straight along the up axis; its roll is undefined")
    right /= n
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def ring_cameras(
    n: int = 4,
    radius: float = 4000.0,
    height: float = 1700.0,
    target: Sequence[float] = (0.0, 0.0, 900.0),
    image_size: tuple[int, int] = (640, 480),
    f: float = 600.0,
    dist: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    start_deg: float = 45.0,
    jitter_deg: float = 0.0,
    seed: int = 0,
) -> Cameras:
    """A HumanEva-like ring of `n` cameras around a Z-up scene, all looking at `target`.

    **Arguments:**
    - `n`: number of cameras, named `cam0` … `cam{n-1}`, evenly spaced in azimuth from `start_deg`
      (counter-clockwise about +z, 0° on +x).
    - `radius`: horizontal distance (mm) from the target's vertical axis; `height`: camera height z (mm).
    - `target`: the world point (mm) every optical axis passes through; it projects to the principal point.
    - `image_size`, `f`: `(width, height)` and focal length in pixels; the principal point is the image centre
      `((w - 1) / 2, (h - 1) / 2)` (pixel centres at integers).
    - `dist`: OpenCV `[k1, k2, p1, p2, k3]`, the same for every camera.
    - `jitter_deg`, `seed`: Gaussian azimuth jitter (degrees, standard deviation), reproducible from `seed`.
    """
    if n < 1:
        raise ValueError(f"need at least one camera, got n={n}")
    target = np.asarray(target, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0])
    w, h = image_size
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    jitter = np.random.default_rng(seed).normal(0.0, jitter_deg, n) if jitter_deg > 0 else np.zeros(n)
    Rs, ts = [], []
    for i in range(n):
        a = math.radians(start_deg + 360.0 * i / n + jitter[i])
        center = np.array([target[0] + radius * math.cos(a), target[1] + radius * math.sin(a), height])
        R = _look_at(center, target, up)
        Rs.append(R)
        ts.append(-R @ center)
    names = [f"cam{i}" for i in range(n)]
    return Cameras.from_opencv(names, image_size, [K] * n, [np.asarray(dist, dtype=np.float64)] * n, Rs, ts)


# ---------------------------------------------------------------------------------------------------- geometry


def _circle_points(starts: np.ndarray, ends: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(S, 2m, 3) world points on every segment's two end circles (perpendicular to its axis)."""
    axis = ends - starts
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    # Any unit vector not parallel to the axis gives the circle's plane basis.
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    phi = np.linspace(0.0, 2.0 * np.pi, _CIRCLE_POINTS, endpoint=False)
    ring = np.cos(phi)[None, :, None] * u[:, None] + np.sin(phi)[None, :, None] * v[:, None]  # (S, m, 3)
    a = starts[:, None] + radii[:, :1, None] * ring
    b = ends[:, None] + radii[:, 1:, None] * ring
    return np.concatenate([a, b], axis=1)


def _distort(xy: np.ndarray, K: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Normalized coordinates -> pixels: OpenCV's 5-coefficient model, then K (skew included, as
    `apsojax.cameras.distort`; identical to `cv2.projectPoints` when the skew is zero)."""
    k1, k2, p1, p2, k3 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def _view_box(K: np.ndarray, d: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[x_lo, y_lo, x_hi, y_hi] in normalized coordinates that covers the image with a margin.

    Outlines are clipped to it before distortion: it keeps the fixed-point coordinates small when a segment
    comes close to the camera, and it keeps points out of the region where strong barrel distortion folds
    back (the same fold `apsojax.cameras` refuses to project through).
    """
    w, h = size
    s = np.linspace(0.0, 1.0, 33)
    border = np.concatenate(
        [
            np.stack([s * w - 0.5, np.full_like(s, -0.5)], 1),
            np.stack([s * w - 0.5, np.full_like(s, h - 0.5)], 1),
            np.stack([np.full_like(s, -0.5), s * h - 0.5], 1),
            np.stack([np.full_like(s, w - 0.5), s * h - 0.5], 1),
        ]
    )
    xy = cv2.undistortPoints(border.reshape(-1, 1, 2), K, d).reshape(-1, 2)
    lo, hi = xy.min(0), xy.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * 1.2
    # Keep the box corners inside the radius where r (1 + k1 r^2 + k2 r^4 + k3 r^6) still grows.
    corner2 = float(np.max(np.sum((mid + half * np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]])) ** 2, 1)))
    bound2 = FOV_MARGIN**2 * corner2
    r2 = np.linspace(0.0, bound2, 257)[1:]
    k1, k2, k3 = d[0], d[1], d[4]
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    fold2 = r2[np.argmax(slope <= 0)] if np.any(slope <= 0) else np.inf
    if corner2 > 0.9 * fold2:
        shrink = math.sqrt(0.9 * fold2 / corner2)
        mid, half = mid * shrink, half * shrink
    return np.concatenate([mid - half, mid + half])


def _clip_box(poly: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of a convex polygon (n, 2) to an axis-aligned box [x0, y0, x1, y1]."""
    if np.all(poly >= box[:2]) and np.all(poly <= box[2:]):
        return poly
    for axis, bound, sign in ((0, box[0], -1), (0, box[2], 1), (1, box[1], -1), (1, box[3], 1)):
        if len(poly) == 0:
            break
        dist = sign * (poly[:, axis] - bound)  # <= 0 inside
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if dist[i] <= 0:
                out.append(poly[i])
            if (dist[i] <= 0) != (dist[j] <= 0):
                a = dist[i] / (dist[i] - dist[j])
                out.append(poly[i] + a * (poly[j] - poly[i]))
        poly = np.asarray(out).reshape(-1, 2)
    return poly


def _densify(poly: np.ndarray, step: float) -> np.ndarray:
    """Closed polygon with extra vertices so that no edge is longer than `step`."""
    nxt = np.roll(poly, -1, axis=0)
    pieces = np.maximum(np.ceil(np.linalg.norm(nxt - poly, axis=1) / step).astype(int), 1)
    out = [p + (q - p) * (np.arange(k)[:, None] / k) for p, q, k in zip(poly, nxt, pieces)]
    return np.concatenate(out)


def _segment_outlines(
    body: Body, cameras: Cameras, pose, supersample: int
) -> list[list[tuple[int, float, np.ndarray]]]:
    """Per camera, the visible segments as `(segment index, depth mm, outline in fixed-point pixels)`.

    Pixel coordinates are for an image `supersample` times larger than the cameras' (`u' = s u + (s - 1) / 2`
    keeps pixel centres aligned). A segment with any end-circle point at depth `<= NEAR_MM` is skipped: its
    image is unbounded (or wraps around) and a pinhole model has no finite silhouette for it.
    """
    starts, ends, _ = (np.asarray(a, dtype=np.float64) for a in _geometry(body, np.asarray(pose, np.float32)))
    pts = _circle_points(starts, ends, np.asarray(body.seg_radii, dtype=np.float64))  # (S, 2m, 3)
    return _outlines(pts, 0.5 * (starts + ends), cameras, supersample)


def _outlines(pts: np.ndarray, mids: np.ndarray, cameras: Cameras, supersample: int):
    """Per camera, `(index, depth of mids[index], outline)` of the convex hull of each point set `pts[index]`
    (S, P, 3) — exact for a set whose hull's image is the hull of its points' images (a cone, a planar
    polygon) — as `_segment_outlines` describes."""
    s = int(supersample)
    scale = np.array([[s, 0.0, (s - 1) / 2.0], [0.0, s, (s - 1) / 2.0], [0.0, 0.0, 1.0]])
    Ks, ds, Rs, ts = (np.asarray(a, dtype=np.float64) for a in (cameras.K, cameras.dist, cameras.R, cameras.t))
    views = []
    for c in range(cameras.n):
        K, d = Ks[c], ds[c]
        Xc = pts @ Rs[c].T + ts[c]
        depth = mids @ Rs[c].T + ts[c]
        box = _view_box(K, d, cameras.image_size)
        distorted = bool(np.any(d != 0))
        step = _EDGE_STEP_PX / (s * max(K[0, 0], K[1, 1]))
        out = []
        for i in range(len(pts)):
            z = Xc[i, :, 2]
            if not np.all(z > NEAR_MM):
                continue
            xy = (Xc[i, :, :2] / z[:, None]).astype(np.float32)
            hull = cv2.convexHull(xy).reshape(-1, 2).astype(np.float64)
            hull = _clip_box(hull, box)
            if len(hull) < 3:
                continue
            if distorted:
                hull = _densify(hull, step)
            uv = _distort(hull, scale @ K, d)
            out.append((i, float(depth[i, 2]), np.round(uv * (1 << _SHIFT)).astype(np.int32)))
        views.append(out)
    return views


def _shadow_outlines(body: Body, cameras: Cameras, pose, supersample: int, light: np.ndarray, floor: float):
    """Per camera, the outlines of each segment's shadow on the floor plane z = `floor` (mm), cast by a distant
    light in direction `light` (unit, towards the light, pointing up).

    Each end-circle point is moved along `-light` down to the floor (points at or below the floor stay where
    they are, flattened onto it). A parallel projection maps the cone — the convex hull of its end circles — to
    the convex hull of the moved points, a flat convex polygon, whose image is again the hull of its points'
    images: `_outlines` draws it exactly.
    """
    starts, ends, _ = (np.asarray(a, dtype=np.float64) for a in _geometry(body, np.asarray(pose, np.float32)))
    pts = _circle_points(starts, ends, np.asarray(body.seg_radii, dtype=np.float64))
    drop = np.maximum(pts[..., 2] - floor, 0.0) / light[2]
    flat = pts - drop[..., None] * light
    flat[..., 2] = floor
    return _outlines(flat, flat.mean(1), cameras, supersample)


def _check_supersample(supersample: int) -> int:
    if int(supersample) != supersample or supersample < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    return int(supersample)


def _downsample(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA) if img.shape[::-1] != size else img


def _coverage(outlines, size: tuple[int, int], s: int) -> np.ndarray:
    """Float coverage in [0, 1] of the union of `outlines` at the cameras' resolution."""
    w, h = size
    mask = np.zeros((h * s, w * s), dtype=np.uint8)
    for _, _, poly in outlines:
        cv2.fillPoly(mask, [poly], 255, lineType=cv2.LINE_8, shift=_SHIFT)
    return _downsample(mask.astype(np.float32) / 255.0, size)


def render_silhouettes(body: Body, cameras: Cameras, pose, *, supersample: int = 1) -> np.ndarray:
    """Binary silhouettes `(C, H, W)` uint8 (0 / 255) of the cone model in pose `pose` (31,).

    With `supersample = s` each view is drawn `s` times larger and a pixel is foreground when at least half of
    it is covered. Segments reaching behind the camera (depth `<= NEAR_MM`) are left out (see module notes).
    """
    s = _check_supersample(supersample)
    views = _segment_outlines(body, cameras, pose, s)
    return np.stack([np.where(_coverage(v, cameras.image_size, s) >= 0.5, 255, 0).astype(np.uint8) for v in views])


# ------------------------------------------------------------------------------------------------ grey images


def textured_background(image_size: tuple[int, int], seed: int | Sequence[int] = 0, clutter: str = "low") -> np.ndarray:
    """A textured mid-grey plate `(H, W)` uint8: multi-scale smoothed noise plus rectangles as clutter.

    `clutter="low"` gives a few faint rectangles, `"high"` many contrasting ones and stronger texture (harder
    background subtraction and edge cues), `"heavy"` the same plate as `"high"` with 5–7 large dark (20–55)
    and light (200–240) boxes over its middle, where the subject stands in a ring of cameras aimed at it: a
    light shirt over a light box and dark gaps between boxes. Deterministic in `seed` (an int or a sequence
    of ints).
    """
    if clutter not in CLUTTER_LEVELS:
        raise ValueError(f"clutter must be one of {', '.join(map(repr, CLUTTER_LEVELS))}, got {clutter!r}")
    w, h = image_size
    rng = np.random.default_rng(seed)
    high = clutter in ("high", "heavy")
    img = np.full((h, w), 120.0, dtype=np.float32)
    # Coarse blotches (a scale of ~1/8 of the image) and fine grain, so edges and differences have texture.
    coarse = rng.normal(0.0, 1.0, (max(h // 40, 2), max(w // 40, 2))).astype(np.float32)
    img += (18.0 if high else 12.0) * cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)).astype(np.float32), (0, 0), 1.2)
    img += (14.0 if high else 8.0) * fine / max(float(fine.std()), 1e-6)
    for _ in range(int(rng.integers(25, 40) if high else rng.integers(3, 7))):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        rw, rh = int(rng.integers(w // 20 + 1, w // 4 + 2)), int(rng.integers(h // 20 + 1, h // 3 + 2))
        grey = float(rng.uniform(40, 220) if high else rng.uniform(95, 150))
        sub = img[y0 : y0 + rh, x0 : x0 + rw]
        sub[:] = 0.35 * sub + 0.65 * grey  # keep some of the texture on the object
        if high:
            cv2.rectangle(img, (x0, y0), (x0 + rw, y0 + rh), float(rng.uniform(20, 235)), 1)
    if clutter == "heavy":  # drawn after the "high" plate's draws, so that plate is kept underneath
        for k in range(int(rng.integers(5, 8))):
            rw, rh = int(rng.integers(w // 6, w // 3 + 1)), int(rng.integers(h // 4, h // 2 + 1))
            x0 = int(rng.uniform(0.25, 0.75) * w) - rw // 2
            y0 = int(rng.uniform(0.2, 0.8) * h) - rh // 2
            grey = float(rng.uniform(20, 55) if k % 2 == 0 else rng.uniform(200, 240))
            sub = img[max(y0, 0) : y0 + rh, max(x0, 0) : x0 + rw]
            sub[:] = 0.25 * sub + 0.75 * grey
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _plates(image_size: tuple[int, int], n: int, seed, clutter: str = "low") -> np.ndarray:
    return np.stack([textured_background(image_size, seed=(int(seed), c), clutter=clutter) for c in range(n)])


def _shades(body: Body, pose, light: np.ndarray) -> np.ndarray:
    """Grey level per segment: its base grey plus a Lambertian term of a directional light on a cylinder.

    The lit half of a cylinder receives irradiance proportional to the sine of the angle between its axis
    and the light, so a limb lit side-on is brightest and one pointing at the light is darkest.
    """
    starts, ends, _ = (np.asarray(a, dtype=np.float64) for a in _geometry(body, np.asarray(pose, np.float32)))
    axis = ends - starts
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    sine = np.sqrt(np.clip(1.0 - (axis @ light) ** 2, 0.0, 1.0))
    return np.clip(_base_grey() + _SHADE_AMPLITUDE * (sine - 0.5), 0.0, 255.0)


def _as_backgrounds(background, cameras: Cameras, plate_seed) -> np.ndarray:
    w, h = cameras.image_size
    if background is None:
        return _plates(cameras.image_size, cameras.n, plate_seed).astype(np.float32)
    bg = np.asarray(background)
    if bg.shape == (h, w):
        bg = np.broadcast_to(bg, (cameras.n, h, w))
    if bg.shape != (cameras.n, h, w):
        raise ValueError(f"background must have shape ({h}, {w}) or ({cameras.n}, {h}, {w}), got {bg.shape}")
    return bg.astype(np.float32)


def _light(light, what: str = "light") -> np.ndarray:
    v = np.asarray(light, dtype=np.float64).reshape(-1)
    n = float(np.linalg.norm(v)) if v.shape == (3,) and np.all(np.isfinite(v)) else 0.0
    if n == 0.0:
        raise ValueError(f"{what} must be a finite, non-zero 3-vector, got {light!r}")
    return v / n


def _shadow_factors(body, cameras, pose, s, light, floor, strength) -> np.ndarray | None:
    """(C, H, W) float32 factor the plate is multiplied by: 1 − `strength` in the body's floor shadow, 1 elsewhere
    (None when `strength` is 0). The shadow's coverage is anti-aliased like the silhouettes and blurred by
    `SHADOW_SOFTNESS_PX` (a penumbra)."""
    if strength == 0:
        return None
    out = []
    for outlines in _shadow_outlines(body, cameras, pose, s, light, floor):
        a = _coverage(outlines, cameras.image_size, s)
        if SHADOW_SOFTNESS_PX > 0:
            a = cv2.GaussianBlur(a, (0, 0), SHADOW_SOFTNESS_PX)
        out.append(1.0 - np.float32(strength) * a)
    return np.stack(out)


def shadow_direction(shadow: float, shadow_light, light) -> np.ndarray:
    """The shadow's light direction (unit), after checking `shadow` (strength) and that the light is above."""
    if not (np.isfinite(shadow) and 0.0 <= shadow < 1.0):
        raise ValueError(f"shadow (strength: 1 − the darkening factor) must be in [0, 1), got {shadow!r}")
    d = _light(light if shadow_light is None else shadow_light, "shadow_light")
    if shadow > 0 and d[2] < 0.1:
        raise ValueError(f"shadow_light must point up, at least ~6° above the floor (z >= 0.1), got {d.tolist()}")
    return d


def _render_grey(body, cameras, pose, bgs, light, rng, noise_sigma, blur_sigma, s, shadow=None, gains=None):
    """Grey images and the silhouettes they were drawn with (both (C, H, W) uint8).

    `shadow`: (C, H, W) factors the plates are multiplied by (a cast shadow) or None; `gains`: (C,) exposure
    gains of the whole image, before blur and noise, or None."""
    light = _light(light)
    shade = _shades(body, pose, light)
    size = cameras.image_size
    w, h = size
    images, masks = [], []
    for c, outlines in enumerate(_segment_outlines(body, cameras, pose, s)):
        # Painter's algorithm: far segments first, near ones drawn over them.
        canvas = np.zeros((h * s, w * s), dtype=np.uint8)
        for i, _, poly in sorted(outlines, key=lambda o: -o[1]):
            cv2.fillPoly(canvas, [poly], int(round(shade[i])), lineType=cv2.LINE_8, shift=_SHIFT)
        alpha = _coverage(outlines, size, s)
        # A cast shadow lowers the light reaching the floor: the plate times a factor, its texture kept; the
        # subject is drawn over it.
        bg = bgs[c] if shadow is None else bgs[c] * shadow[c]
        # Premultiplied composite: the downsampled canvas already holds alpha x (mean grey of covered part).
        img = bg * (1.0 - alpha) + _downsample(canvas.astype(np.float32), size)
        if gains is not None:
            img = img * np.float32(gains[c])
        if blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma)
        if noise_sigma > 0:
            img = img + rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
        images.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
        masks.append(np.where(alpha >= 0.5, 255, 0).astype(np.uint8))
    return np.stack(images), np.stack(masks)


def render_grey(
    body: Body,
    cameras: Cameras,
    pose,
    *,
    background=None,
    light: Sequence[float] = DEFAULT_LIGHT,
    seed: int | None = None,
    noise_sigma: float = 0.0,
    blur_sigma: float = 0.0,
    supersample: int = 1,
    shadow: float = 0.0,
    shadow_light: Sequence[float] | None = None,
    floor: float = 0.0,
) -> np.ndarray:
    """Shaded grey images `(C, H, W)` uint8 of the cone model in pose `pose` (31,).

    **Arguments:**
    - `background`: `(H, W)` or `(C, H, W)` plate(s) to draw over; `None` uses `textured_background` plates,
      one per camera, from `seed` (0 when `seed` is None).
    - `light`: world direction towards a distant light; shades each segment by its axis's angle to it, on top
      of a fixed per-segment grey (see `_BASE_GREY`).
    - `seed`: seeds the sensor noise (and the default plates); `None` draws fresh noise.
    - `noise_sigma`: Gaussian sensor noise (grey levels), added after the blur.
    - `blur_sigma`: Gaussian optical blur (pixels) of the whole image.
    - `supersample`: draw `s` times larger and average down, for anti-aliased segment borders.
    - `shadow`: strength of the body's cast shadow on the floor plane z = `floor` (mm): the plate is multiplied
      by 1 − `shadow` there (0: no shadow; `observe.silhouette_from_background` takes factors in
      [`shadow_lo`, `shadow_hi`] = [0.3, 0.95] by default for shadow). `shadow_light`: the direction towards
      the light that casts it (default `light`).

    Segments reaching behind a camera are left out, as in `render_silhouettes`.
    """
    s = _check_supersample(supersample)
    sun = shadow_direction(shadow, shadow_light, light)
    bgs = _as_backgrounds(background, cameras, 0 if seed is None else seed)
    rng = np.random.default_rng(seed)
    factors = _shadow_factors(body, cameras, pose, s, sun, float(floor), shadow)
    return _render_grey(body, cameras, pose, bgs, light, rng, noise_sigma, blur_sigma, s, factors)[0]


def exposure_gains(n_frames: int, n_cameras: int, drift: float) -> np.ndarray:
    """(frames, cameras) exposure gains of a slow auto-exposure drift: ``1 + drift · sin(2π f / EXPOSURE_PERIOD
    + 2π c / cameras)`` (each camera at its own phase; all ones when `drift` is 0)."""
    if not (np.isfinite(drift) and 0.0 <= drift <= 0.5):
        raise ValueError(f"exposure_drift (the largest relative gain change) must be in [0, 0.5], got {drift!r}")
    f = np.arange(n_frames)[:, None]
    c = np.arange(n_cameras)[None, :]
    return 1.0 + drift * np.sin(2.0 * np.pi * f / EXPOSURE_PERIOD + 2.0 * np.pi * c / max(n_cameras, 1))


# --------------------------------------------------------------------------------------------------- sequences


def render_sequence(
    path: str | Path,
    body: Body,
    cameras: Cameras,
    poses,
    *,
    fps: float = 30.0,
    name: str = "synthetic",
    background_seed: int = 0,
    clutter: str = "low",
    light: Sequence[float] = DEFAULT_LIGHT,
    noise_sigma: float = 1.5,
    blur_sigma: float = 0.6,
    supersample: int = 2,
    write_silhouettes: bool = False,
    joints: bool = True,
    source: str = "apsojax.render: truncated-cone body drawn over textured plates",
    shadow: float = 0.0,
    shadow_light: Sequence[float] | None = None,
    floor: float = 0.0,
    exposure_drift: float = 0.0,
) -> SequenceFolder:
    """Render `poses (F, 31)` in every camera and write a DATASET.md sequence folder at `path`.

    The `backgrounds/` plates are the scene without the subject, blurred like the frames but noise-free (as a
    temporal median of an empty scene would be); they hold neither the subject's cast shadow (`shadow`,
    `shadow_light`, `floor`: as `render_grey`) nor the exposure drift (`exposure_drift`: each frame's gain, see
    `exposure_gains`). `ground_truth/joints.npy` holds `joint_positions` of every pose (if `joints`);
    `silhouettes/` the exact masks the frames were drawn with (if `write_silhouettes`; a shadow is not part
    of them). Sensor noise is reproducible from `background_seed` and the frame index. Frames are rendered
    and written one at a time. Returns the written sequence, opened (`apsojax.sequence.Sequence`).
    """
    from .sequence import write_sequence  # a sibling module; imported here so render works without it

    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 2 or poses.shape[1] != 31:
        raise ValueError(f"poses must have shape (frames, 31), got {poses.shape}")
    s = _check_supersample(supersample)
    sun = shadow_direction(shadow, shadow_light, light)
    gains = exposure_gains(len(poses), cameras.n, exposure_drift)  # checks exposure_drift
    gains = gains if exposure_drift > 0 else None
    plates = _plates(cameras.image_size, cameras.n, background_seed, clutter).astype(np.float32)
    blurred = np.stack([cv2.GaussianBlur(p, (0, 0), blur_sigma) if blur_sigma > 0 else p for p in plates])
    backgrounds = np.clip(np.round(blurred), 0, 255).astype(np.uint8)

    def frames() -> Iterator[np.ndarray]:
        for f, pose in enumerate(poses):
            rng = np.random.default_rng((int(background_seed), 1, f))
            factors = _shadow_factors(body, cameras, pose, s, sun, float(floor), shadow)
            g = None if gains is None else gains[f]
            yield _render_grey(body, cameras, pose, plates, light, rng, noise_sigma, blur_sigma, s, factors, g)[0]

    def silhouettes() -> Iterator[np.ndarray]:
        # Drawn again rather than kept from the frames: the same outlines and threshold give the same masks,
        # and nothing has to be held while the writer streams the images.
        for pose in poses:
            yield render_silhouettes(body, cameras, pose, supersample=s)

    gt = np.stack([np.asarray(_geometry(body, p)[2], dtype=np.float32) for p in poses]) if joints else None
    return write_sequence(
        path,
        name=name,
        fps=fps,
        cameras=cameras,
        images=frames(),
        up=(0.0, 0.0, 1.0),
        joint_names=JOINT_NAMES,
        backgrounds=backgrounds,
        silhouettes=silhouettes() if write_silhouettes else None,
        joints=gt,
        source=source,
    )
