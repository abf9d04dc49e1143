"""Calibrated pinhole cameras with OpenCV distortion: a stacked pytree, JAX projection, calibration files.

Conventions are OpenCV's, the numbers `cv2.projectPoints` takes: `x_cam = R @ x_world + t` in mm, the camera
looks along +z, pixel centres sit at integer coordinates, and distortion is the 5-coefficient model
`[k1, k2, p1, p2, k3]` (Brown-Conrady: radial k1, k2, k3 and tangential p1, p2). Projection is float32,
jit- and vmap-able, and returns finite numbers for every finite input; points it cannot see are flagged
invalid rather than left to the distortion polynomial.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import yaml
from jaxtyping import Array, ArrayLike, Bool, Float

from .yamlio import parse_yaml, read_text

__all__ = [
    "FOV_MARGIN",
    "INVALID_UV",
    "NEAR_MM",
    "CalibrationError",
    "Cameras",
    "check_in_view",
    "coincident_cameras",
    "distort",
    "in_image",
    "load_calibration",
    "project",
    "save_calibration",
    "save_calibration_opencv",
    "to_camera",
]

NEAR_MM = 1.0
"""Points with camera-frame depth `z <= NEAR_MM` (behind or at the lens) do not project."""

FOV_MARGIN = 1.5
"""Points beyond this multiple of the image corners' normalized radius do not project."""

MAX_IMAGE_SIDE = 65536
"""The largest image width or height a calibration may give (pixels)."""

MAX_DIST = 1.0e3
"""The largest |coefficient| of a distortion model accepted (real lenses stay within a few units)."""

MAX_TRANSLATION_MM = 1.0e8
"""The farthest a camera may sit from the world origin (100 km), so that float32 keeps its precision."""

INVALID_UV = -1.0e4
"""Pixel coordinate given to points that do not project: finite, and outside any image."""

# float32 matmuls may run at TF32 on recent GPUs (~1e-3 relative): ask for full float32.
_HIGHEST = jax.lax.Precision.HIGHEST


class CalibrationError(ValueError):
    """A calibration file is missing or unreadable, or describes an invalid camera."""


def _as_f32(x: ArrayLike) -> Array:
    return jnp.asarray(x, dtype=jnp.float32)


def _as_names(names: Sequence[str]) -> tuple[str, ...]:
    if isinstance(names, str):
        raise ValueError(f"names must be a sequence of camera names, got the string {names!r}")
    names = tuple(names)
    bad = [n for n in names if not isinstance(n, str) or not n]
    if bad:
        raise ValueError(f"camera names must be non-empty strings, got {bad!r}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"camera names must be unique, got duplicates {dup}")
    return names


def _as_size(size: Any) -> tuple[int, int]:
    """(width, height) as two positive ints; integral floats (as FileStorage matrices hold them) pass."""
    try:
        values = [v.item() if isinstance(v, np.generic) else v for v in np.asarray(size, dtype=object).ravel()]
    except Exception as e:  # noqa: BLE001 - anything unconvertible is the same user error
        raise ValueError(f"image size must be two positive integers (width, height), got {size!r:.80}") from e
    ok = len(values) == 2 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer() and 0 < v <= MAX_IMAGE_SIDE
        for v in values
    )
    if not ok:
        raise ValueError(
            f"image size must be two positive integers (width, height) up to {MAX_IMAGE_SIDE}, got {size!r:.80}"
        )
    return int(values[0]), int(values[1])


class Cameras(eqx.Module):
    """A stack of C calibrated pinhole cameras sharing one image size.

    **Fields:**
    - `names`: the C camera names (static).
    - `image_size`: `(width, height)` in pixels (static).
    - `K`: `(C, 3, 3)` intrinsics `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
    - `dist`: `(C, 5)` distortion `[k1, k2, p1, p2, k3]`.
    - `R`, `t`: `(C, 3, 3)` and `(C, 3)` world -> camera, `x_cam = R @ x_world + t` (mm).

    The constructor checks shapes only; `from_opencv` and `load_calibration` also check values.
    """

    names: tuple[str, ...] = eqx.field(static=True, converter=_as_names)
    image_size: tuple[int, int] = eqx.field(static=True, converter=_as_size)
    K: Float[Array, "C 3 3"] = eqx.field(converter=_as_f32)
    dist: Float[Array, "C 5"] = eqx.field(converter=_as_f32)
    R: Float[Array, "C 3 3"] = eqx.field(converter=_as_f32)
    t: Float[Array, "C 3"] = eqx.field(converter=_as_f32)

    def __check_init__(self) -> None:
        c = len(self.names)
        want = {"K": (c, 3, 3), "dist": (c, 5), "R": (c, 3, 3), "t": (c, 3)}
        for field, shape in want.items():
            got = tuple(getattr(self, field).shape)
            if got != shape:
                raise ValueError(f"Cameras.{field} must have shape {shape} for {c} cameras, got {got}")

    @property
    def n(self) -> int:
        """Number of cameras C."""
        return len(self.names)

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return self.image_size[0]

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return self.image_size[1]

    @property
    def centers(self) -> Float[Array, "C 3"]:
        """Camera centres in world coordinates, `-R.T @ t` (mm)."""
        return -jnp.einsum("cji,cj->ci", self.R, self.t, precision=_HIGHEST)

    @classmethod
    def from_opencv(
        cls,
        names: Sequence[str],
        image_size: Sequence[int] | Sequence[Sequence[int]],
        K: ArrayLike,
        dist: Sequence[ArrayLike],
        rvec_or_R: Sequence[ArrayLike],
        t: ArrayLike,
    ) -> Cameras:
        """Cameras from OpenCV calibration results, with every value checked.

        **Arguments:**
        - `names`: C camera names.
        - `image_size`: `(width, height)` shared by all, or one per camera (they must agree).
        - `K`: C camera matrices 3x3.
        - `dist`: C distortion vectors of 4 (k3 = 0), 5, or 8/12/14 coefficients whose extra
          (rational, thin-prism, tilt) terms are zero.
        - `rvec_or_R`: per camera a Rodrigues vector (3,) or a rotation matrix (3, 3), world -> camera.
        - `t`: C translations (3,), mm.

        Raises `ValueError` naming the camera and the problem.
        """
        names = _as_names(names)
        c = len(names)
        if c == 0:
            raise ValueError("a camera stack needs at least one camera, got no names")
        sizes = _per_camera_sizes(image_size, names)
        columns = {"K": K, "dist": dist, "R/rvec": rvec_or_R, "t": t}
        for label, col in columns.items():
            if len(col) != c:
                raise ValueError(f"{label} has {len(col)} entries for {c} cameras {list(names)}")
        checked = [_check_camera(n, K[i], dist[i], rvec_or_R[i], t[i], sizes[i]) for i, n in enumerate(names)]
        Ks, dists, Rs, ts = (np.stack(col) for col in zip(*checked))
        return cls(names, _shared_size(names, sizes), Ks, dists, Rs, ts)

    def select(self, names_or_indices: str | int | Sequence[str | int]) -> Cameras:
        """The sub-stack of the given cameras (names or indices, in the given order)."""
        single = isinstance(names_or_indices, (str, int, np.integer))
        which = [names_or_indices] if single else list(names_or_indices)
        idx = []
        for w in which:
            if isinstance(w, str):
                if w not in self.names:
                    raise ValueError(f"no camera named {w!r}; cameras are {list(self.names)}")
                idx.append(self.names.index(w))
            elif isinstance(w, (int, np.integer)) and not isinstance(w, bool):
                if not -self.n <= w < self.n:
                    raise ValueError(f"camera index {w} out of range for {self.n} cameras")
                idx.append(int(w) % self.n)
            else:
                raise ValueError(f"select takes camera names or integer indices, got {w!r}")
        if not idx:
            raise ValueError("select needs at least one camera")
        ix = np.asarray(idx)
        return Cameras(
            tuple(self.names[i] for i in idx), self.image_size, self.K[ix], self.dist[ix], self.R[ix], self.t[ix]
        )


def _per_camera_sizes(image_size: Any, names: tuple[str, ...]) -> list[tuple[int, int]]:
    arr = np.asarray(image_size, dtype=object)
    if arr.ndim == 2 and arr.shape == (len(names), 2):
        return [_as_size(s) for s in arr]
    return [_as_size(image_size)] * len(names)


def _shared_size(names: Sequence[str], sizes: Sequence[tuple[int, int]]) -> tuple[int, int]:
    if len(set(sizes)) > 1:
        listed = ", ".join(f"{n}: {w}x{h}" for n, (w, h) in zip(names, sizes))
        raise ValueError(f"all cameras in one stack must share one image size, got {listed}")
    return sizes[0]


def _finite(name: str, label: str, value: Any) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"camera {name!r}: {label} must be numbers, got {value!r:.80}") from e
    if not np.all(np.isfinite(a)) or np.any(np.abs(a) > np.finfo(np.float32).max):
        raise ValueError(
            f"camera {name!r}: {label} contains NaN or inf (or a value beyond float32): {str(a.tolist())[:200]}"
        )
    return a


def _vector(name: str, label: str, a: np.ndarray) -> np.ndarray:
    """A flat vector from (n,), (n, 1) or (1, n)."""
    if a.ndim > 2 or (a.ndim == 2 and 1 not in a.shape):
        raise ValueError(f"camera {name!r}: {label} must be a vector, got shape {a.shape}")
    return a.reshape(-1)


def _check_camera(
    name: str, K: Any, dist: Any, rot: Any, t: Any, size: tuple[int, int] | None = None
) -> tuple[np.ndarray, ...]:
    """Validate one camera; return float64 `(K (3,3), dist (5,), R (3,3), t (3,))` or raise ValueError.

    K must be upper triangular with focal lengths of at least one pixel (a smaller one makes K numerically
    singular: every point projects onto the principal point) and, given the image ``size``, a principal point
    within one image size of the image."""
    K = _finite(name, "K", K)
    if K.shape != (3, 3):
        raise ValueError(f"camera {name!r}: K must be a 3x3 matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"camera {name!r}: K focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if K[1, 0] != 0 or tuple(K[2]) != (0.0, 0.0, 1.0):
        raise ValueError(
            f"camera {name!r}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {str(K.tolist())[:200]}"
        )
    if K[0, 0] < 1.0 or K[1, 1] < 1.0:
        raise ValueError(
            f"camera {name!r}: K is (nearly) singular: focal lengths must be positive, at least 1 pixel, got "
            f"fx={K[0, 0]:.3g}, fy={K[1, 1]:.3g}"
        )
    if size is not None:
        w, h = size
        if not (-w <= K[0, 2] <= 2 * w and -h <= K[1, 2] <= 2 * h):
            raise ValueError(
                f"camera {name!r}: principal point ({K[0, 2]:.6g}, {K[1, 2]:.6g}) lies more than an image size "
                f"outside the {w}x{h} image"
            )

    d = _vector(name, "dist", _finite(name, "dist", dist))
    if d.size == 4:
        d = np.append(d, 0.0)
    elif d.size in (8, 12, 14):
        if np.any(d[5:] != 0):
            raise ValueError(
                f"camera {name!r}: unsupported distortion model: {d.size} coefficients with non-zero "
                f"rational/thin-prism/tilt terms {d[5:].tolist()}; only [k1, k2, p1, p2, k3] is supported"
            )
        d = d[:5]
    elif d.size != 5:
        raise ValueError(f"camera {name!r}: dist must have 4, 5, 8, 12 or 14 coefficients, got {d.size}")
    if np.any(np.abs(d) > MAX_DIST):
        raise ValueError(f"camera {name!r}: dist coefficients beyond ±{MAX_DIST:g} fit no lens: {d.tolist()}")

    r = _finite(name, "R/rvec", rot)
    if r.size == 3 and r.ndim <= 2:
        r = cv2.Rodrigues(_vector(name, "rvec", r).reshape(3, 1))[0]
    elif r.shape != (3, 3):
        raise ValueError(f"camera {name!r}: rotation must be a 3x3 matrix R or a 3-vector rvec, got shape {r.shape}")
    err = np.abs(r @ r.T - np.eye(3)).max()
    if err > 1e-4:
        raise ValueError(f"camera {name!r}: R is not a rotation: not orthonormal (max |R R^T - I| = {err:.3g})")
    if np.linalg.det(r) < 0:
        raise ValueError(f"camera {name!r}: R is not a rotation: determinant is -1 (a reflection)")

    t = _vector(name, "t", _finite(name, "t", t))
    if t.size != 3:
        raise ValueError(f"camera {name!r}: t must have 3 numbers, got {t.size}")
    if np.any(np.abs(t) > MAX_TRANSLATION_MM):
        raise ValueError(f"camera {name!r}: t = {t.tolist()} mm puts the camera beyond {MAX_TRANSLATION_MM:g} mm")
    return K, d, r, t


# --------------------------------------------------------------------------------------------------- projection


def coincident_cameras(
    names: Sequence[str], R: ArrayLike, t: ArrayLike, mm: float = 1.0, degrees: float = 0.1
) -> list[tuple[str, str]]:
    """Pairs of cameras at one place looking one way (centres within `mm`, rotations within `degrees`): one
    camera entered twice (a copied block renamed), which would weigh its view twice and give triangulation no
    baseline. Calibration readers refuse them."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    centres = -np.einsum("cji,cj->ci", R, t)
    pairs = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            cos = (np.trace(R[i] @ R[j].T) - 1.0) / 2.0
            angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
            if np.linalg.norm(centres[i] - centres[j]) <= mm and angle <= degrees:
                pairs.append((names[i], names[j]))
    return pairs


def check_in_view(cams: Cameras, joints: ArrayLike, what: str, where: str) -> None:
    """Raise ValueError unless the body is seen: at least 8 of its 15 ``joints`` in front of and inside the image
    of two cameras or more (`where`: the calibration's file, for the message). A hostile review tracked a rig
    whose every camera faced away (R and t flipped), and one with t in metres, to "complete" runs of fitness 2."""
    uv, valid = project(cams, np.asarray(joints, np.float32))
    inside = np.asarray(valid & in_image(cams, uv)).sum(-1)  # per camera, of 15
    seen = int((inside >= 8).sum())
    if seen < 2:
        counts = ", ".join(f"{n} {int(k)}" for n, k in zip(cams.names, inside))
        raise ValueError(
            f"{where}: the body at {what} is in view of {seen} camera(s) (joints in front of the camera and "
            f"inside its image, of 15: {counts}); tracking needs 2 or more. Check R and t (world to camera, t in "
            "mm, as DATASET.md) and the joints' units"
        )


def coincident_message(pairs: list[tuple[str, str]]) -> str:
    listed = ", ".join(f"{a!r} and {b!r}" for a, b in pairs)
    return f"cameras {listed} are one camera (the same centre and orientation): an entry given twice?"


def _split(a: Array) -> tuple[Array, Array]:
    """`a = hi + lo` exactly, `hi` with a 12-bit significand, so a product of two `hi` is exact in float32.

    The derivative flows through `lo` alone, which keeps `d(hi + lo)/da = 1`.
    """
    bits = jax.lax.bitcast_convert_type(jax.lax.stop_gradient(a), jnp.uint32) & jnp.uint32(0xFFFFF000)
    hi = jax.lax.bitcast_convert_type(bits, jnp.float32)
    return hi, a - hi


def _two_sum(a: Array, b: Array) -> tuple[Array, Array]:
    """`a + b = s + e` exactly (Knuth's TwoSum)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def to_camera(cams: Cameras, X: Float[ArrayLike, "*batch P 3"]) -> Float[Array, "*batch C P 3"]:
    """World points to every camera's frame, `R @ X + t`.

    The camera axis goes in front of the point axis: `X (..., P, 3)` gives `(..., C, P, 3)`, so one
    pose's points `(P, 3)` give `(C, P, 3)` and a swarm's `(N, P, 3)` give `(N, C, P, 3)`, the same as
    `jax.vmap` over the swarm.
    """
    X = jnp.asarray(X, dtype=jnp.float32)
    if X.ndim < 2 or X.shape[-1] != 3:
        raise ValueError(f"to_camera needs points of shape (..., P, 3), got {X.shape}")
    # NOTE: plain float32 `R @ X + t` errs by ~eps (|X| + |t|), ~1e-3 mm for a rig 5 m out: 2e-3 px at
    # 30 cm from a 1200 px lens, 7e-3 px at 4K. Here products of 12-bit halves are exact and the big terms
    # are summed error-free (TwoSum), so only small terms round and the error is ~eps |x_cam|. FMA
    # contraction cannot spoil exact products; elementwise products also dodge TF32 matmuls on GPUs, and
    # written per component XLA fuses it all into one loop (faster on CPU than an einsum).
    Xh, Xl = _split(X)
    Rh, Rl = _split(cams.R)
    x, xh, xl = ([a[..., None, :, j] for j in range(3)] for a in (X, Xh, Xl))  # each (..., 1, P)
    rows = []
    for i in range(3):
        s, err, small = cams.t[:, i, None], 0.0, 0.0
        for j in range(3):
            rh, rl = Rh[:, i, j, None], Rl[:, i, j, None]  # (C, 1)
            s, e = _two_sum(s, rh * xh[j])
            err = err + e
            small = small + (rh * xl[j] + rl * x[j])
        rows.append(s + (err + small))
    return jnp.stack(rows, axis=-1)


def distort(cams: Cameras, xn: Float[ArrayLike, "*batch C P 2"]) -> Float[Array, "*batch C P 2"]:
    """Normalized undistorted coordinates `(x/z, y/z)` to pixels: OpenCV distortion, then K.

    `xd = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`, likewise for y, then
    `u = fx xd + s yd + cx`, `v = fy yd + cy`. The skew `s = K[0, 1]` is applied (`cv2.projectPoints`
    ignores it; it agrees with this wherever `s = 0`).
    """
    xn = jnp.asarray(xn, dtype=jnp.float32)
    if xn.ndim < 3 or xn.shape[-1] != 2 or xn.shape[-3] != cams.n:
        raise ValueError(f"distort needs coordinates of shape (..., {cams.n}, P, 2), got {xn.shape}")
    if xn.ndim > 3:  # leading batch axes: move the camera axis first for distort_xy, then back
        moved = jnp.moveaxis(xn, -3, 0)
        return jnp.moveaxis(jnp.stack(distort_xy(cams, moved[..., 0], moved[..., 1]), axis=-1), 0, -3)
    return jnp.stack(distort_xy(cams, xn[..., 0], xn[..., 1]), axis=-1)


def distort_xy(cams: Cameras, x: Float[Array, "*batch C ..."], y: Float[Array, "*batch C ..."]):
    """`distort` on separate coordinate arrays with the camera axis first, `(C, ...)` → `(u, v)`.

    x and y are kept apart: a trailing axis of size 2 wastes most of a CPU's vector lanes.
    """
    K, d = cams.K, cams.dist
    shape = (cams.n,) + (1,) * (x.ndim - 1)
    fx, s, cx, fy, cy, k1, k2, p1, p2, k3 = (
        a.reshape(shape) for a in (K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2], *d.T)
    )
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    return fx * xd + s * yd + cx, fy * yd + cy


def _max_radius2(cams: Cameras) -> Float[Array, " C"]:
    """Per camera, the squared normalized radius below which a point counts as in the field of view.

    The smaller of (`FOV_MARGIN` x the image corners' *undistorted* radius)^2 and the radius where the
    radial distortion stops growing with r (`d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] <= 0`): beyond that
    fold a strong negative k1 maps far-off points back into the image, a false match. The corners' pixel
    radius through K⁻¹ is a *distorted* radius; on a barrel lens the undistorted one is much larger, so the
    corners are undistorted first (the radial model inverted on its monotone branch, as
    `apsojax.render._view_box` does with OpenCV). The tangential terms, orders of magnitude smaller, are
    left out of the inversion and the fold.
    """
    w, h = cams.image_size
    fx, s, cx, fy, cy = cams.K[:, 0, 0], cams.K[:, 0, 1], cams.K[:, 0, 2], cams.K[:, 1, 1], cams.K[:, 1, 2]
    u = jnp.array([-0.5, w - 0.5, -0.5, w - 0.5], dtype=jnp.float32)
    v = jnp.array([-0.5, -0.5, h - 0.5, h - 0.5], dtype=jnp.float32)
    y = (v[None] - cy[:, None]) / fy[:, None]
    x = (u[None] - cx[:, None] - s[:, None] * y) / fx[:, None]
    rd = jnp.sqrt(jnp.max(x * x + y * y, axis=1))  # (C,) the corners' distorted normalised radius
    k1, k2, k3 = cams.dist[:, 0, None], cams.dist[:, 1, None], cams.dist[:, 4, None]
    # Undistort that radius: the first r (on a grid up to 4 rd, then linear interpolation between the two
    # samples around it) where g(r) = r (1 + k1 r^2 + k2 r^4 + k3 r^6) reaches rd while g still grows; if g
    # folds before reaching rd, the fold's radius (the fold caps the bound below anyway).
    r = (4.0 * rd + 1e-6)[:, None] * jnp.linspace(0.0, 1.0, 1025, dtype=jnp.float32)[None]
    q = r * r
    g = r * (1.0 + q * (k1 + q * (k2 + q * k3)))
    mono = jnp.cumprod((1.0 + q * (3.0 * k1 + q * (5.0 * k2 + q * 7.0 * k3)) > 0).astype(jnp.int32), axis=1) > 0
    reach = mono & (g >= rd[:, None])
    found = jnp.any(reach, axis=1)
    i = jnp.clip(jnp.where(found, jnp.argmax(reach, axis=1), jnp.sum(mono, axis=1)), 1, r.shape[1] - 1)
    r0, r1 = jnp.take_along_axis(r, (i - 1)[:, None], 1)[:, 0], jnp.take_along_axis(r, i[:, None], 1)[:, 0]
    g0, g1 = jnp.take_along_axis(g, (i - 1)[:, None], 1)[:, 0], jnp.take_along_axis(g, i[:, None], 1)[:, 0]
    frac = jnp.where(found, jnp.clip((rd - g0) / jnp.where(g1 > g0, g1 - g0, 1.0), 0.0, 1.0), 1.0)
    corner = r0 + frac * (r1 - r0)
    bound = FOV_MARGIN**2 * corner * corner
    # Sample the slope on [0, bound]; the first non-positive sample (if any) caps the radius.
    r2 = bound[:, None] * jnp.linspace(0.0, 1.0, 257, dtype=jnp.float32)[None, 1:]
    slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
    return jnp.min(jnp.where(slope > 0, bound[:, None], r2), axis=1)


def project(
    cams: Cameras, X: Float[ArrayLike, "*batch P 3"]
) -> tuple[Float[Array, "*batch C P 2"], Bool[Array, "*batch C P"]]:
    """World points to pixels in every camera, with a validity mask.

    Returns `(uv, valid)` of shapes `(..., C, P, 2)` and `(..., C, P)` for `X (..., P, 3)` (see
    `to_camera`). `valid` is False for points with depth `z <= NEAR_MM` (behind or at the camera) and
    for points outside the field of view (see `_max_radius2`); their `uv` is `INVALID_UV`. `valid` does
    not test the image bounds: use `in_image`.
    """
    Xc = to_camera(cams, X)
    z = Xc[..., 2]
    front = z > NEAR_MM  # False for NaN too
    xn = Xc[..., :2] / jnp.where(front, z, 1.0)[..., None]
    r2 = jnp.sum(xn * xn, axis=-1)
    valid = front & (r2 < _max_radius2(cams)[:, None])  # False for inf / NaN radii
    # NOTE: invalid points get a fixed finite pixel far outside any image, not NaN, so that lookups
    # (silhouettes, distance maps) treat them as a plain mismatch and no NaN reaches the fitness. The
    # inputs to distort are masked too, so neither values nor gradients of invalid points are NaN.
    xn = jnp.where(valid[..., None], xn, 0.0)
    uv = jnp.where(valid[..., None], distort(cams, xn), INVALID_UV)
    return uv, valid


def in_image(cams: Cameras, uv: Float[ArrayLike, "*batch C P 2"]) -> Bool[Array, "*batch C P"]:
    """Whether pixels fall inside the image: `-0.5 <= u < width - 0.5`, likewise v.

    Pixel centres are at integer coordinates (OpenCV), so this is exactly "rounding gives a pixel index
    in range". NaN gives False.
    """
    uv = jnp.asarray(uv, dtype=jnp.float32)
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -0.5) & (u < cams.width - 0.5) & (v >= -0.5) & (v < cams.height - 0.5)


# ------------------------------------------------------------------------------------------------- calibration I/O

# Accepted spellings per quantity, first match wins; the first spelling is the one used in messages.
_ALIASES = {
    "K": ("K", "camera_matrix", "cameraMatrix"),
    "dist": ("dist", "distortion_coefficients", "distCoeffs", "dist_coeffs", "D"),
    "R": ("R", "rvec"),
    "t": ("t", "tvec", "T"),
}
_FS_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def _is_filestorage(text: str) -> bool:
    """FileStorage by content: a `%YAML` directive (`%YAML:1.0`, OpenCV 5's `%YAML 1.2`), XML, or an
    `!!opencv-matrix` tag that plain YAML cannot read."""
    head = text.lstrip()
    return head.startswith(("%YAML", "<?xml", "<opencv_storage>")) or "!!opencv-" in text


def _fs_value(node: Any) -> Any:
    """A FileStorage node as Python data: matrices as arrays, maps as dicts, sequences as lists."""
    if node.isMap():
        keys = node.keys()
        if {"dt", "data"} <= set(keys):  # opencv-matrix (rows, cols) or opencv-nd-matrix (sizes)
            return node.mat()
        return {k: _fs_value(node.getNode(k)) for k in keys}
    if node.isSeq():
        return [_fs_value(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return node.real()
    if node.isString():
        return node.string()
    return None


def _read_filestorage(path: Path) -> dict[str, Any]:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if not fs.isOpened():
                raise CalibrationError(f"{path}: could not open as an OpenCV FileStorage file")
            root = fs.root()
            return {k: _fs_value(root.getNode(k)) for k in root.keys()} if root.isMap() else {}
        finally:
            fs.release()
    except CalibrationError:
        raise
    except Exception as e:  # noqa: BLE001 - cv2 raises cv2.error, wrapped in SystemError by the bindings
        cause = str(e.__cause__ or e).strip()
        found = re.search(r"\((\d+)\): (.*)'", cause)  # cv2 says "... in function '<file>(<line>): <problem>'"
        cause = f"line {found[1]}: {found[2]}" if found else cause.splitlines()[-1]
        raise CalibrationError(f"{path}: could not parse as OpenCV FileStorage ({cause})") from e


def _camera_entries(path: Path, data: Any, filestorage: bool) -> dict[str, Mapping[str, Any]]:
    """Camera name -> raw entry, in file order, for both the per-camera and single-camera layouts."""
    if not isinstance(data, Mapping) or not data:
        raise CalibrationError(f"{path}: could not parse: expected a mapping of camera name to camera entry")
    if any(k in data for k in _ALIASES["K"]):
        return {path.stem: data}
    if filestorage:  # rig exports put metadata (dates, counts, stereo matrices) beside the cameras
        cams = {str(k): v for k, v in data.items() if isinstance(v, Mapping)}
    else:
        bad = [str(k) for k, v in data.items() if not isinstance(v, Mapping)]
        if bad:
            raise CalibrationError(f"{path}: could not parse: camera entries {bad} are not mappings")
        cams = {str(k): v for k, v in data.items()}
    if not cams:
        raise CalibrationError(f"{path}: no camera entries found")
    return cams


def _lookup(path: Path, name: str, entry: Mapping[str, Any], key: str) -> Any:
    given = [alias for alias in _ALIASES[key] if alias in entry]
    if len(given) > 1:  # e.g. R and rvec: which one the rig's software meant is not ours to guess
        raise CalibrationError(f"{path}: camera {name!r} gives {key!r} twice ({' and '.join(given)}); keep one of them")
    if given:
        return entry[given[0]]
    spelled = " / ".join(_ALIASES[key])
    raise CalibrationError(f"{path}: camera {name!r} is missing key {key!r} (looked for {spelled})")


def _entry_size(path: Path, name: str, entry: Mapping[str, Any]) -> tuple[int, int]:
    if "image_size" in entry and ("image_width" in entry or "image_height" in entry):
        raise CalibrationError(
            f"{path}: camera {name!r} gives its size twice (image_size and image_width/image_height); keep one"
        )
    if "image_size" in entry:
        size = entry["image_size"]
    elif "image_width" in entry and "image_height" in entry:
        size = [entry["image_width"], entry["image_height"]]
    else:
        raise CalibrationError(f"{path}: camera {name!r} is missing key 'image_size' (or image_width and image_height)")
    try:
        return _as_size(size)
    except ValueError as e:
        raise CalibrationError(f"{path}: camera {name!r}: {e}") from e


def load_calibration(path: str | Path, names: Sequence[str] | None = None) -> Cameras:
    """Read cameras from a calibration file.

    Formats, told apart by content: the sequence `calibration.yaml` (plain YAML, see DATASET.md), and
    OpenCV FileStorage `.xml` / `.yml` (a `%YAML` first line, `<?xml`/`<opencv_storage>`, or
    `!!opencv-matrix` tags). A FileStorage file holds one map per camera, named by the camera, or a
    single camera at top level, then named by the file stem. Per camera it reads `K`/`camera_matrix`,
    `dist`/`distortion_coefficients`/`D`, `R` or `rvec`, `t`/`tvec`, and `image_size` or
    `image_width` + `image_height`.

    **Arguments:**
    - `path`: the file.
    - `names`: cameras to read, in this order; `None` reads all, in file order.

    Raises `CalibrationError` naming the file and the problem.
    """
    path = Path(path)
    text = read_text(path, CalibrationError, "calibration file")
    fs = _is_filestorage(text)
    entries = _camera_entries(path, _read_filestorage(path) if fs else parse_yaml(text, path, CalibrationError), fs)

    if names is None:
        names = list(entries)
    else:
        names = [names] if isinstance(names, str) else list(names)
        missing = [n for n in names if n not in entries]
        if missing:
            raise CalibrationError(f"{path}: camera(s) {missing} not found; the file has {list(entries)}")
    cols = {key: [_lookup(path, n, entries[n], key) for n in names] for key in _ALIASES}
    sizes = [_entry_size(path, n, entries[n]) for n in names]
    try:
        cams = Cameras.from_opencv(names, sizes, cols["K"], cols["dist"], cols["R"], cols["t"])
    except ValueError as e:
        raise CalibrationError(f"{path}: {e}") from e
    pairs = coincident_cameras(cams.names, cams.R, cams.t)
    if pairs:
        raise CalibrationError(f"{path}: {coincident_message(pairs)}")
    return cams


def _yaml_float(v: float) -> str:
    """Shortest text that reads back as the same float32, spelled so PyYAML reads a float (`1.0e-05`)."""
    s = str(np.float32(v))
    if np.float32(float(s)) != np.float32(v):  # double rounding via float64: keep the exact value
        s = repr(float(v))
    mantissa, e, exponent = s.partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    return mantissa + (e + ("" if exponent[:1] in "+-" else "+") + exponent if e else "")


def _yaml_list(a: np.ndarray) -> str:
    if a.ndim == 1:
        return "[" + ", ".join(_yaml_float(v) for v in a) + "]"
    return "[" + ", ".join(_yaml_list(row) for row in a) + "]"


def _yaml_key(name: str) -> str:
    plain = re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", name) and yaml.safe_load(name) == name
    return name if plain else json.dumps(name)


def save_calibration(path: str | Path, cams: Cameras) -> None:
    """Write cameras as a sequence `calibration.yaml` (DATASET.md); `load_calibration` reads back the same values."""
    K, dist, R, t = (np.asarray(a) for a in (cams.K, cams.dist, cams.R, cams.t))
    lines = []
    for i, name in enumerate(cams.names):
        lines += [
            f"{_yaml_key(name)}:",
            f"  image_size: [{cams.width}, {cams.height}]",
            f"  K: {_yaml_list(K[i])}",
            f"  dist: {_yaml_list(dist[i])}",
            f"  R: {_yaml_list(R[i])}",
            f"  t: {_yaml_list(t[i])}",
        ]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def save_calibration_opencv(path: str | Path, cams: Cameras) -> None:
    """Write cameras as OpenCV FileStorage, XML or YAML by the suffix (`.xml`, `.yml`, `.yaml`).

    One map per camera with `image_width`, `image_height`, `camera_matrix`, `distortion_coefficients`,
    `R` and `tvec` in float64, which holds the float32 values exactly.
    """
    path = Path(path)
    if path.suffix.lower() not in (".xml", ".yml", ".yaml"):
        raise ValueError(f"{path}: FileStorage files must end in .xml, .yml or .yaml, got {path.suffix!r}")
    bad = [n for n in cams.names if not _FS_KEY.fullmatch(n)]
    if bad:
        raise ValueError(
            f"{path}: camera names {bad} cannot be FileStorage keys (letters, digits, '_' and '-', "
            "not starting with a digit); use save_calibration"
        )
    K, dist, R, t = (np.asarray(a, dtype=np.float64) for a in (cams.K, cams.dist, cams.R, cams.t))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise OSError(f"{path}: could not open for writing")
    try:
        for i, name in enumerate(cams.names):
            fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
            fs.write("image_width", cams.width)
            fs.write("image_height", cams.height)
            fs.write("camera_matrix", K[i])
            fs.write("distortion_coefficients", dist[i].reshape(5, 1))
            fs.write("R", R[i])
            fs.write("tvec", t[i].reshape(3, 1))
            fs.endWriteStruct()
    finally:
        fs.release()
