"""The fitness of a pose against multi-view observations (Balan et al. 2005; Ivekovic et al. 2010, §4.3, eq. 4).

``fitness = edge + silhouette`` (lower is better), ``quality = 2 − fitness`` (bigger is better; the APSO
thresholds and the overlap reports of Table 4 use it).

* silhouette term (paper): MSE of (1 − S) at points on the cone surfaces projected into every view.
* symmetric silhouette term (default): the average of the paper's term and the fraction of sampled image
  silhouette pixels that no projected cone covers, so a model that hides its arms inside the torso, or puts
  both legs on one leg, is penalised for the image silhouette it leaves uncovered.
* edge term: MSE of (1 − E) at points along each cone's two projected outlines in every view.

# NOTE: how points sample a cone (§4.3 is silent; Balan et al. use a fixed number of surface points).
# 3d sampler: the same golden-angle spiral on each cone's lateral surface, each cone's points weighted by
# its area, so the sampling is even and deterministic. The outline of a cone in a view is
# found the way PARSEC bodytrack does it: project the two axis ends, step sideways by the projected radius
# (r / depth in normalised coordinates) perpendicular to the projected axis, and sample the two lines in
# normalised (undistorted) coordinates, where a 3D line stays straight; the pinhole K then gives pixels.
# NOTE: points behind a camera, too close to it, or off the image read 0 from the maps: a full mismatch
# (error 1), finite by construction, never NaN.
# NOTE: the observation maps the kernel reads are distortion-free (resampled once per frame on the host,
# `apsojax.observe.undistort_maps`), so samples are placed and read with the pinhole K alone.
# NOTE: lost views (issue 11): every term is a mean over views, weighted by `Observations.view_weight` (1: the
# view is scored, 0: skipped, e.g. a dropped frame), so a weight-0 view contributes nothing and the fitness is
# the one computed on the remaining cameras alone, on the same [0, 2] scale (APSO's thresholds still apply).
# The weights are an array: skipping a view does not recompile. A frame with no weighted view at all scores a
# full mismatch (1 per term), never a perfect 0 (the host refuses such frames before they get here).
# NOTE: the keypoint term (issue 10; not in the paper). On real video the silhouette and edge cues are weak
# (experiments/pose2sim_demo_results.md, real10: a wrong tracked pose scores better than the reference at every
# probed frame), so 2D keypoints a user already has (OpenPose JSON) may enter the fitness as a third term:
# ``fitness = edge + silhouette + keypoint_weight * keypoint``, where ``keypoint`` is the confidence-weighted
# mean over views and joints of the Geman-McClure ρ(d) = d² / (1 + d²) of the model joint's reprojection
# distance to its keypoint, d in units of ``keypoint_sigma_px`` pixels per 1000 pixels of the image's longer
# side (so the same setting fits any --scale). ρ is bounded by 1, so a wrong or swapped detection costs at most
# its confidence. The keypoints are `Observations.keypoints` (C, 15, 3): the model's 15 joints (JOINT_NAMES) in
# normalised undistorted coordinates and a confidence; a frame (or a sequence) without keypoints has
# confidence 0 everywhere and the term is exactly 0, so the fitness is the two-term one (XLA fuses the program
# with the term's arithmetic differently, which can round edge + silhouette by an ulp; the example's whole
# track was bit for bit the same) and the same compiled program serves both. The OpenPose BODY_25 / BODY_25B
# -> joint mapping is done on the host (`apsojax.initialise.keypoints_to_joints`). A joint behind a camera
# costs 1 (its full ρ) where its keypoint has confidence; only the joints of the scored segments count
# (`JOINT_SEGMENT`), so a hierarchy step is not pulled by limbs it does not place. The largest fitness is then
# 2 + keypoint_weight (`worst_fitness`; exactly 2 without keypoints).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, UInt8

from .body import SEGMENT_NAMES, Body, fk, to_world
from .cameras import Cameras
from .joints import JOINT_NAMES

_NEAR_MM = 10.0


@dataclasses.dataclass(frozen=True)
class FitnessConfig:
    """Static sizes and choices of the fitness kernel (changing them recompiles; they are hashable).

    **Arguments:**
    - `silhouette`: ``"symmetric"`` (default) or ``"paper"`` (one-directional, §4.3).
    - `sampler`: ``"2d"`` (default) samples each cone's projected region and outline in the image between
      its projected axis ends (bodytrack's scheme: 2 projections per cone and view); ``"3d"`` projects
      `surface_points` points on the cone surfaces (the paper's wording) for the silhouette term.
    - `surface_points`: silhouette samples per view (rounded up to a multiple of the segment count).
    - `edge_points`: outline samples per view, both sides together (rounded likewise).
    - `coverage_points`: sampled image-silhouette pixels per view (symmetric term only).
    """

    silhouette: Literal["symmetric", "paper"] = "symmetric"
    sampler: Literal["2d", "3d"] = "2d"
    # at least one sample per cone
    surface_points: int = dataclasses.field(default=1000, metadata={"ge": len(SEGMENT_NAMES), "le": 100_000})
    edge_points: int = dataclasses.field(default=1000, metadata={"ge": 1, "le": 100_000})
    coverage_points: int = dataclasses.field(default=128, metadata={"ge": 1, "le": 100_000})
    # the 2D keypoint term (see the module's NOTE); 0 turns it off even where the sequence has keypoints
    keypoint_weight: float = dataclasses.field(default=0.5, metadata={"ge": 0.0, "le": 100.0})
    keypoint_sigma_px: float = dataclasses.field(default=10.0, metadata={"gt": 0.0, "le": 1000.0})

    def __post_init__(self):
        if self.silhouette not in ("symmetric", "paper"):
            raise ValueError(f"silhouette must be 'symmetric' or 'paper', got {self.silhouette!r}")
        if self.sampler not in ("2d", "3d"):
            raise ValueError(f"sampler must be '2d' or '3d', got {self.sampler!r}")
        for f in ("surface_points", "edge_points", "coverage_points"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)!r}")
        w, sg = float(self.keypoint_weight), float(self.keypoint_sigma_px)
        if not (math.isfinite(w) and w >= 0.0):
            raise ValueError(f"keypoint_weight must be a finite number >= 0, got {self.keypoint_weight!r}")
        if not (math.isfinite(sg) and sg > 0.0):
            raise ValueError(f"keypoint_sigma_px must be a finite number > 0, got {self.keypoint_sigma_px!r}")

    def grid(self) -> tuple[int, int, int]:
        """(silhouette samples along the axis, across, outline samples along each side) per segment (2d)."""
        S = len(SEGMENT_NAMES)
        per = math.ceil(self.surface_points / S)
        across = max(2, round(math.sqrt(per / 4)))
        along = math.ceil(per / across)
        return along, across, math.ceil(self.edge_points / (2 * S))

    def samples_per_view(self) -> int:
        """Image samples one evaluation reads per view (silhouette + edge)."""
        along, across, e = self.grid()
        edges = len(SEGMENT_NAMES) * 2 * e
        S = len(SEGMENT_NAMES)
        return (S * math.ceil(self.surface_points / S) if self.sampler == "3d" else S * along * across) + edges


class Observations(NamedTuple):
    """One frame's observation maps on the device; see :func:`apsojax.observe.observe`.

    ``view_weight`` (C,): how much each view counts in the fitness (1: scored, 0: skipped, a lost view); None
    counts every view (`apsojax.observe.device_observations` always gives the array, so that frames with and
    without lost views share one compiled program).

    ``keypoints`` (C, 15, 3): the model's joints as 2D keypoints (x, y in normalised undistorted coordinates,
    confidence; confidence 0 where unknown), or None: no keypoint term. `device_observations` always gives the
    array (all confidence 0 for a sequence without keypoints), so one compiled program serves both."""

    silhouette: UInt8[Array, "C H W"]
    edges: UInt8[Array, "C H W"]
    coverage_xy: Float[Array, "C K 2"]  # sampled image-silhouette pixels, normalised undistorted coordinates
    coverage_valid: Bool[Array, "C K"]
    view_weight: Float[Array, " C"] | None = None
    keypoints: Float[Array, "C J 3"] | None = None


def view_weights(obs: Observations) -> Float[Array, " C"]:
    """``obs.view_weight`` as float32, or ones (every view) when it is None."""
    w = obs.view_weight
    return jnp.ones(obs.silhouette.shape[0], jnp.float32) if w is None else jnp.asarray(w, jnp.float32)


def _view_mean(x: Float[Array, "C ..."], obs: Observations) -> Float[Array, "..."]:
    """The mean over views (axis 0) of ``x``, weighted by ``obs.view_weight``; 1 (a full mismatch) when no view
    has weight."""
    w = view_weights(obs)
    total = jnp.sum(w)
    mean = jnp.sum(w.reshape((-1,) + (1,) * (x.ndim - 1)) * x, 0) / jnp.where(total > 0, total, 1.0)
    return jnp.where(total > 0, mean, 1.0)


class Model(eqx.Module):
    """The body plus the fixed sample layout on its cones (arrays: a new body of the same layout reuses the
    compiled kernel)."""

    body: Body
    seg_area: Float[Array, " S"]  # lateral areas (weights of the silhouette term, 2d sampler)
    seg_length: Float[Array, " S"]  # axis lengths (weights of the edge term)
    grid_u: Float[Array, " M"]  # 2d silhouette samples: along the axis in (0, 1) ...
    grid_v: Float[Array, " M"]  # ... and across it in (-1, 1), in units of the projected radius
    edge_u: Float[Array, " E"]  # outline samples along each side
    surf_u: Float[Array, " P"]  # 3d sampler: the same golden-angle spiral on every cone: along the axis ...
    surf_cos: Float[Array, " P"]  # ... and around it
    surf_sin: Float[Array, " P"]
    seg_e1: Float[Array, "S 3"]  # each cone's two unit vectors across its axis, in its node's frame
    seg_e2: Float[Array, "S 3"]


def _perp_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def make_model(body: Body, config: FitnessConfig = FitnessConfig()) -> Model:
    """Lay the silhouette and outline samples on ``body``'s cones (host side, once per subject)."""
    start, end = np.asarray(body.seg_start, np.float64), np.asarray(body.seg_end, np.float64)
    radii = np.asarray(body.seg_radii, np.float64)
    length = np.linalg.norm(end - start, axis=1)
    slant = np.sqrt(length**2 + (radii[:, 1] - radii[:, 0]) ** 2)
    area = math.pi * radii.sum(1) * slant
    # 3d sampler: the same golden-angle spiral of ceil(surface_points / S) points on every lateral surface,
    # each cone's points weighted by its area (as the 2d grid is). # NOTE: equal counts per cone rather than
    # counts in proportion to area keep the layout (S, P) static, so every point is built from its own cone's
    # ends and cross vectors by broadcasting: no per-point gather of a node transform (which cost ~50 µs per
    # evaluation of 1000 points on the 2-core CPU, more than projecting and sampling them).
    per = math.ceil(config.surface_points / len(radii))
    golden = math.pi * (3.0 - math.sqrt(5.0))
    th = np.arange(per) * golden
    e1, e2 = zip(*(_perp_basis(end[s] - start[s]) for s in range(len(radii))))
    # 2d sampler: the same (along x across) grid in every cone's projected region, weighted by area
    along, across, n_edge = config.grid()
    gu, gv = np.meshgrid((np.arange(along) + 0.5) / along, -1.0 + (2 * np.arange(across) + 1) / across, indexing="ij")
    f32 = lambda a: jnp.asarray(np.asarray(a), jnp.float32)  # noqa: E731
    return Model(
        body=body,
        seg_area=f32(area),
        seg_length=f32(length),
        grid_u=f32(gu.ravel()),
        grid_v=f32(gv.ravel()),
        edge_u=f32((np.arange(n_edge) + 0.5) / n_edge),
        surf_u=f32((np.arange(per) + 0.5) / per),
        surf_cos=f32(np.cos(th)),
        surf_sin=f32(np.sin(th)),
        seg_e1=f32(np.stack(e1)),
        seg_e2=f32(np.stack(e2)),
    )


def _lookup(maps: UInt8[Array, "C H W"], u, v, ok) -> Float[Array, "C ..."]:
    """Nearest-pixel values in [0, 1] at pixel coordinates ``u, v`` (C, ...); 0 where ``ok`` is False or the
    pixel is off the image."""
    C, H, W = maps.shape
    x = jnp.floor(u + 0.5)
    y = jnp.floor(v + 0.5)
    inside = ok & (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    idx = jnp.where(inside, y * W + x, 0).astype(jnp.int32).reshape(C, -1)
    vals = jnp.take_along_axis(maps.reshape(C, H * W), idx, axis=1, mode="clip").reshape(inside.shape)
    return jnp.where(inside, vals.astype(jnp.float32) * (1.0 / 255.0), 0.0)


def _sample(cams: Cameras, maps, qx, qy, ok):
    """Read ``maps`` at normalised points ``(qx, qy)`` of shape (C, ...) through the pinhole ``K``.

    The maps are distortion-free (see `apsojax.observe.undistort_maps`), so a sample costs two multiply-adds
    and a read, and no lens-distortion fold can bring a far-off point back into the image.
    """
    K = cams.K
    shape = (cams.n,) + (1,) * (qx.ndim - 1)
    fx, s, cx, fy, cy = (a.reshape(shape) for a in (K[:, 0, 0], K[:, 0, 1], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2]))
    return _lookup(maps, fx * qx + s * qy + cx, fy * qy + cy, ok)


class Terms(NamedTuple):
    edge: Float[Array, ""]
    silhouette: Float[Array, ""]  # the term that enters the fitness (paper's or symmetric)
    surface: Float[Array, ""]  # model -> image silhouette MSE (the paper's term)
    uncovered: Float[Array, ""]  # fraction of image silhouette samples left uncovered
    keypoint: Float[Array, ""] = 0.0  # confidence-weighted robust keypoint distance in [0, 1] (0: no keypoints)

    def total(self, config: "FitnessConfig") -> Float[Array, ""]:
        """What the search minimises: ``edge + silhouette (+ keypoint_weight * keypoint)``."""
        f = self.edge + self.silhouette
        if config.keypoint_weight == 0:
            return f
        return f + jnp.float32(config.keypoint_weight) * self.keypoint


# The segment each of the 15 joints belongs to (its distal end, or the pelvis for the hips): a joint's keypoint
# counts in a (sub-)fitness when that segment is scored.
JOINT_SEGMENT: dict[str, str] = {
    "pelvis": "pelvis", "thorax": "torso", "head": "head", "lshoulder": "lclavicle", "lelbow": "lupperarm",
    "lwrist": "llowerarm", "rshoulder": "rclavicle", "relbow": "rupperarm", "rwrist": "rlowerarm",
    "lhip": "pelvis", "lknee": "lupperleg", "lankle": "llowerleg", "rhip": "pelvis", "rknee": "rupperleg",
    "rankle": "rlowerleg",
}  # fmt: skip
_JOINT_SEG = np.asarray([SEGMENT_NAMES.index(JOINT_SEGMENT[j]) for j in JOINT_NAMES], np.int32)


def _keypoint_term(body: Body, R, t, cams: Cameras, obs: Observations, joint_w, config) -> Float[Array, ""]:
    """The confidence-weighted mean Geman-McClure distance of the model's joints to ``obs.keypoints`` (see the
    module's NOTE); 0 when no keypoint has confidence (or ``obs.keypoints`` is None)."""
    if obs.keypoints is None:
        return jnp.float32(0.0)
    X = to_world(R, t, body.joint_node, body.joint_local)
    xc, yc, zc = _to_camera_fast(cams, X)  # (C, J)
    front = zc > _NEAR_MM
    iz = 1.0 / jnp.where(front, zc, 1.0)
    kp = jnp.asarray(obs.keypoints, jnp.float32)
    sigma = float(config.keypoint_sigma_px) * max(cams.image_size) / 1000.0
    fx, fy = cams.K[:, 0, 0, None] / sigma, cams.K[:, 1, 1, None] / sigma
    dx, dy = (xc * iz - kp[..., 0]) * fx, (yc * iz - kp[..., 1]) * fy
    d2 = dx * dx + dy * dy
    rho = jnp.where(front, d2 / (1.0 + d2), 1.0)
    rho = jnp.where(jnp.isfinite(rho), rho, 1.0)
    conf = jnp.where(kp[..., 2] > 0, kp[..., 2], 0.0) * view_weights(obs)[:, None] * joint_w[None, :]
    return jnp.sum(conf * rho) / jnp.maximum(jnp.sum(conf), 1e-12)


def _joint_weights(w_seg: Float[Array, " S"]) -> Float[Array, " J"]:
    return (w_seg[_JOINT_SEG] > 0).astype(jnp.float32)


class _Views(NamedTuple):
    """Every cone in every view, (C, S) arrays in normalised undistorted coordinates. x and y are kept apart
    (no trailing axis of 2) so that the sample arrays built from them vectorise."""

    ax: Float[Array, "C S"]  # projected proximal axis end
    ay: Float[Array, "C S"]
    dx: Float[Array, "C S"]  # distal minus proximal end
    dy: Float[Array, "C S"]
    dlen2: Float[Array, "C S"]
    nx: Float[Array, "C S"]  # unit normal of the projected axis
    ny: Float[Array, "C S"]
    ra: Float[Array, "C S"]  # projected radii at both ends
    rb: Float[Array, "C S"]
    front: Bool[Array, "C S"]  # both axis ends in front of the camera


def _to_camera_fast(cams: Cameras, X: Float[Array, "S 3"]) -> tuple[Array, Array, Array]:
    """``R X + t`` per camera as three (C, S) arrays, in plain float32 (a few 1e-4 px at the example's 5 m:
    ample for sampling maps; `apsojax.cameras.to_camera` is the precise one for projection)."""
    x = [X[None, :, j] for j in range(3)]
    return tuple(cams.t[:, i, None] + sum(cams.R[:, i, j, None] * x[j] for j in range(3)) for i in range(3))


def _views(body: Body, R, t, cams: Cameras, seg_index=None) -> _Views:
    """Project every cone (or the cones ``seg_index``) into every view."""
    sel = (lambda a: a) if seg_index is None else (lambda a: a[seg_index])  # noqa: E731
    node, radii = sel(body.seg_node), sel(body.seg_radii)
    Ac = _to_camera_fast(cams, to_world(R, t, node, sel(body.seg_start)))
    Bc = _to_camera_fast(cams, to_world(R, t, node, sel(body.seg_end)))
    za, zb = Ac[2], Bc[2]
    front = (za > _NEAR_MM) & (zb > _NEAR_MM)
    ia, ib = 1.0 / jnp.where(front, za, 1.0), 1.0 / jnp.where(front, zb, 1.0)
    ax, ay = Ac[0] * ia, Ac[1] * ia
    dx, dy = Bc[0] * ib - ax, Bc[1] * ib - ay
    dlen2 = dx * dx + dy * dy + 1e-12
    inv = jax.lax.rsqrt(dlen2)
    return _Views(ax, ay, dx, dy, dlen2, -dy * inv, dx * inv, radii[:, 0] * ia, radii[:, 1] * ib, front)


def _points(v: _Views, u, side):
    """Points ``a + u d + side ρ(u) n`` for per-segment sample coordinates ``u``, ``side`` of shape (M,);
    returns (x, y), each (C, S, M)."""
    e = lambda a: a[..., None]  # noqa: E731
    off = side * (e(v.ra) + u * e(v.rb - v.ra))
    return e(v.ax) + u * e(v.dx) + off * e(v.nx), e(v.ay) + u * e(v.dy) + off * e(v.ny)


class _Sums(NamedTuple):
    """Weighted per-segment error sums (numerators) and weights (denominators) of the 2d-sampler terms."""

    surf_num: Float[Array, ""]
    surf_den: Float[Array, ""]
    edge_num: Float[Array, ""]
    edge_den: Float[Array, ""]


def _sums_2d(model: Model, cams: Cameras, obs: Observations, v: _Views, w_s, area_s, length_s) -> _Sums:
    """Silhouette and edge error sums over the cones of ``v`` (2d sampler), segments weighted by ``w_s``."""
    front = v.front[..., None]
    qx, qy = _points(v, model.grid_u, model.grid_v)  # (C, S, M)
    s_err = _view_mean(jnp.mean((1.0 - _sample(cams, obs.silhouette, qx, qy, front)) ** 2, -1), obs)
    ws = w_s * area_s
    return _Sums(jnp.sum(s_err * ws), jnp.sum(ws), *_edge_sums(model, cams, obs, v, w_s * length_s))


def _ratio(num, den):
    return num / jnp.maximum(den, 1e-12)


def _finish(config: FitnessConfig, obs: Observations, edge, surface, covered, kp=0.0) -> Terms:
    if config.silhouette == "paper":
        return Terms(edge=edge, silhouette=surface, surface=surface, uncovered=jnp.float32(0.0), keypoint=kp)
    w = view_weights(obs)
    cv = obs.coverage_valid.astype(jnp.float32) * w[:, None]
    uncovered = jnp.sum(cv * (1.0 - covered)) / jnp.maximum(jnp.sum(cv), 1.0)
    uncovered = jnp.where(jnp.sum(w) > 0, uncovered, 1.0)
    return Terms(edge=edge, silhouette=0.5 * (surface + uncovered), surface=surface, uncovered=uncovered, keypoint=kp)


def terms(
    model: Model,
    cams: Cameras,
    obs: Observations,
    pose: Float[Array, " 31"],
    seg_weights: Float[Array, " S"] | None = None,
    config: FitnessConfig = FitnessConfig(),
    covered_fixed: Float[Array, "C K"] | None = None,
) -> Terms:
    """All fitness terms of one pose.

    ``seg_weights`` (0/1 per segment) restricts the fitness to a subset of segments; ``covered_fixed`` marks
    image-silhouette samples already covered by segments outside it (see :func:`coverage`).
    """
    body = model.body
    w_seg = jnp.ones(len(SEGMENT_NAMES), jnp.float32) if seg_weights is None else jnp.asarray(seg_weights, jnp.float32)
    R, t = fk(body, pose)
    v = _views(body, R, t, cams)

    if config.sampler == "2d":
        sums = _sums_2d(model, cams, obs, v, w_seg, model.seg_area, model.seg_length)
        surface, edge = _ratio(sums.surf_num, sums.surf_den), _ratio(sums.edge_num, sums.edge_den)
    else:
        # every cone's axis ends and cross vectors in world coordinates, (S, 3) each
        Rs = R[body.seg_node]
        A, B = to_world(R, t, body.seg_node, body.seg_start), to_world(R, t, body.seg_node, body.seg_end)
        E1, E2 = jnp.sum(Rs * model.seg_e1[:, None, :], -1), jnp.sum(Rs * model.seg_e2[:, None, :], -1)
        u, r0, r1 = model.surf_u, body.seg_radii[:, :1], body.seg_radii[:, 1:]
        rad = r0 + u * (r1 - r0)  # (S, P)
        X = [
            A[:, i, None]
            + u * (B - A)[:, i, None]
            + rad * (model.surf_cos * E1[:, i, None] + model.surf_sin * E2[:, i, None])
            for i in range(3)
        ]
        # project every surface point into every camera: (C, S, P)
        Xc = [
            cams.t[:, i, None, None] + sum(cams.R[:, i, j, None, None] * X[j][None] for j in range(3)) for i in range(3)
        ]
        ok = Xc[2] > _NEAR_MM
        iz = 1.0 / jnp.where(ok, Xc[2], 1.0)
        s_val = _sample(cams, obs.silhouette, Xc[0] * iz, Xc[1] * iz, ok)
        w_s = w_seg * model.seg_area
        surface = _ratio(jnp.sum(_view_mean(jnp.mean((1.0 - s_val) ** 2, -1), obs) * w_s), jnp.sum(w_s))
        en, ed = _edge_sums(model, cams, obs, v, w_seg * model.seg_length)  # outlines as in the 2d sampler
        edge = _ratio(en, ed)

    covered = None
    if config.silhouette == "symmetric":
        covered = _covered(v, obs, w_seg > 0, cams)
        if covered_fixed is not None:
            covered = jnp.maximum(covered, covered_fixed)
    kp = _keypoint_term(body, R, t, cams, obs, _joint_weights(w_seg), config)
    return _finish(config, obs, edge, surface, covered, kp)


def _edge_sums(model: Model, cams: Cameras, obs: Observations, v: _Views, we):
    """Edge error sum over both outline lines of the cones of ``v``, segments weighted by ``we``."""
    ue = jnp.concatenate([model.edge_u, model.edge_u])
    side = jnp.concatenate([jnp.ones_like(model.edge_u), -jnp.ones_like(model.edge_u)])
    qx, qy = _points(v, ue, side)
    e_err = _view_mean(jnp.mean((1.0 - _sample(cams, obs.edges, qx, qy, v.front[..., None])) ** 2, -1), obs)
    return jnp.sum(e_err * we), jnp.sum(we)


# ----------------------------------------------------------------------------------------------------------
# Partial evaluation: within a hierarchical step only the segments the step moves change
# ----------------------------------------------------------------------------------------------------------


class FixedPart(NamedTuple):
    """A step's constant share of the fitness: the scored segments it does not move, at the step's start pose.

    ``seg_index``/``seg_valid`` list (padded to a static length) the scored segments the step moves; only
    those are evaluated per particle by :func:`partial_terms`.
    """

    seg_index: Int[Array, " K"]
    seg_valid: Bool[Array, " K"]
    seg_weight: Float[Array, " K"]
    sums: _Sums
    covered: Float[Array, "C Kc"]  # image silhouette covered by every segment outside seg_index
    joint_weight: Float[Array, " J"] | None = None  # joints whose keypoints the step scores (all scored segments)


def fixed_part(
    model: Model,
    cams: Cameras,
    obs: Observations,
    pose,
    seg_weights,
    seg_index,
    seg_valid,
    config: FitnessConfig = FitnessConfig(),
) -> FixedPart:
    """Evaluate, once at ``pose``, what the segments outside ``seg_index`` contribute (2d sampler only).

    With ``fp = fixed_part(...)`` and any pose that differs from ``pose`` only in DOFs that move nothing but
    ``seg_index``'s segments, ``partial_terms(..., fp)`` equals ``terms(..., seg_weights, covered_fixed)``
    up to float rounding (the sums are split, not approximated).
    """
    if config.sampler != "2d":
        raise ValueError("partial evaluation needs the 2d sampler")
    S = len(SEGMENT_NAMES)
    w_seg = jnp.ones(S, jnp.float32) if seg_weights is None else jnp.asarray(seg_weights, jnp.float32)
    moving = jnp.zeros(S, bool).at[seg_index].max(seg_valid)
    R, t = fk(model.body, pose)
    v = _views(model.body, R, t, cams)
    sums = _sums_2d(model, cams, obs, v, jnp.where(moving, 0.0, w_seg), model.seg_area, model.seg_length)
    covered = jnp.zeros(obs.coverage_valid.shape, jnp.float32)
    if config.silhouette == "symmetric":
        covered = _covered(v, obs, ~moving, cams)  # unscored segments and the scored ones that stay put
    seg_w = jnp.where(seg_valid, w_seg[seg_index], 0.0)
    return FixedPart(seg_index, seg_valid, seg_w, sums, covered, _joint_weights(w_seg))


def partial_terms(
    model: Model, cams: Cameras, obs: Observations, pose, fixed: FixedPart, config: FitnessConfig = FitnessConfig()
) -> Terms:
    """:func:`terms` evaluating only the moving segments of ``fixed`` (see :func:`fixed_part`)."""
    R, t = fk(model.body, pose)
    idx = fixed.seg_index
    v = _views(model.body, R, t, cams, idx)
    m = _sums_2d(model, cams, obs, v, fixed.seg_weight, model.seg_area[idx], model.seg_length[idx])
    f = fixed.sums
    surface = _ratio(f.surf_num + m.surf_num, f.surf_den + m.surf_den)
    edge = _ratio(f.edge_num + m.edge_num, f.edge_den + m.edge_den)
    covered = None
    if config.silhouette == "symmetric":
        covered = jnp.maximum(fixed.covered, _covered(v, obs, fixed.seg_valid & (fixed.seg_weight > 0), cams))
    jw = jnp.ones(len(JOINT_NAMES), jnp.float32) if fixed.joint_weight is None else fixed.joint_weight
    kp = _keypoint_term(model.body, R, t, cams, obs, jw, config)
    return _finish(config, obs, edge, surface, covered, kp)


def partial_swarm_fitness(model, cams, obs, poses, fixed: FixedPart, config: FitnessConfig = FitnessConfig()):
    """Fitness of a swarm ``(N, 31)`` through :func:`partial_terms`."""

    def one(p):
        t = partial_terms(model, cams, obs, p, fixed, config)
        return _finite_fitness(p, t.total(config), worst_fitness(config, obs))

    return _over_swarm(one, poses)


_COVER_RAMP_PX = 1.5


def _covered(v: _Views, obs: Observations, active, cams: Cameras) -> Float[Array, "C K"]:
    """How much each image-silhouette sample lies inside an active projected cone, in [0, 1].

    A cone's projection is taken as a tapered capsule in normalised coordinates (within the interpolated
    radius of the projected axis segment). # NOTE: a hard inside/outside test makes the term a staircase
    (one sample = 1/(C·K) of quality) that hides a 5° knee bend in its steps; a linear ramp
    `_COVER_RAMP_PX` pixels wide across the capsule's border makes it vary smoothly with the pose.
    """
    e = lambda a: a[..., None]  # noqa: E731  (C, S) -> (C, S, 1) against samples (C, 1, K)
    px, py = obs.coverage_xy[:, None, :, 0], obs.coverage_xy[:, None, :, 1]
    gx, gy = px - e(v.ax), py - e(v.ay)
    u = jnp.clip((gx * e(v.dx) + gy * e(v.dy)) / e(v.dlen2), 0.0, 1.0)
    gx, gy = gx - u * e(v.dx), gy - u * e(v.dy)
    r_at = e(v.ra) + u * e(v.rb - v.ra)
    inv_ramp = (cams.K[:, 0, 0] / _COVER_RAMP_PX)[:, None, None]
    inside = jnp.clip((r_at - jnp.sqrt(gx * gx + gy * gy + 1e-12)) * inv_ramp + 0.5, 0.0, 1.0)
    inside = jnp.where(e(v.front & active), inside, 0.0)
    return jnp.max(inside, axis=1)


def coverage(model: Model, cams: Cameras, obs: Observations, pose, seg_mask) -> Float[Array, "C K"]:
    """How much each image-silhouette sample is covered by the segments in ``seg_mask`` (bool (S,)) at ``pose``.

    The tracker computes this once per hierarchical step for the segments the step does not score, at the
    step's starting pose, and passes it as ``covered_fixed``: image silhouette that belongs to limbs not yet
    placed then cannot pull the placed ones (the torso would otherwise swing an arm over the legs' pixels).
    """
    R, t = fk(model.body, pose)
    return _covered(_views(model.body, R, t, cams), obs, jnp.asarray(seg_mask, bool), cams)


def fitness_one(model, cams, obs, pose, seg_weights=None, config: FitnessConfig = FitnessConfig(), covered_fixed=None):
    """``edge + silhouette (+ keypoint_weight * keypoint)`` of one pose (lower is better); `worst_fitness` for
    a pose with a NaN or infinite component (or one whose fitness is not finite), so a search never prefers it."""
    t = terms(model, cams, obs, pose, seg_weights, config, covered_fixed)
    return _finite_fitness(pose, t.total(config), worst_fitness(config, obs))


WORST_FITNESS = 2.0
"""The largest two-term fitness (edge and silhouette terms are each at most 1): what a non-finite pose scores
without a keypoint term (`worst_fitness`)."""


def worst_fitness(config: FitnessConfig = FitnessConfig(), obs: Observations | None = None):
    """The largest fitness under ``config`` for ``obs``: `WORST_FITNESS` (2), plus ``keypoint_weight`` where
    ``obs`` has a keypoint with confidence (the keypoint term is at most 1); without keypoints exactly 2."""
    if obs is None or obs.keypoints is None or config.keypoint_weight == 0:
        return jnp.float32(WORST_FITNESS)
    has = jnp.any(jnp.asarray(obs.keypoints)[..., 2] > 0)
    return jnp.where(has, jnp.float32(WORST_FITNESS + float(config.keypoint_weight)), jnp.float32(WORST_FITNESS))


def _finite_fitness(pose, f, worst=WORST_FITNESS):
    ok = jnp.all(jnp.isfinite(pose)) & jnp.isfinite(f)
    return jnp.where(ok, f, jnp.asarray(worst, jnp.float32))


def swarm_fitness(
    model, cams, obs, poses, seg_weights=None, config: FitnessConfig = FitnessConfig(), covered_fixed=None
):
    """Fitness of a whole swarm ``(N, 31)`` at once (vmap over particles, in blocks for big swarms)."""
    one = lambda p: fitness_one(model, cams, obs, p, seg_weights, config, covered_fixed)  # noqa: E731
    return _over_swarm(one, poses)


SWARM_BLOCK = 128
"""Swarms larger than this are evaluated as a loop over vmapped blocks of this many particles."""


def _over_swarm(one, poses):
    # NOTE: measured on the 2-core CPU (swarm 1000, 4 views, 8576 samples per evaluation): one vmap over the
    # whole swarm streams (N, C, S, M) intermediates through memory, 36-38 µs per evaluation; blocks of
    # 64-256 stay in cache, 15-19 µs. Small swarms (the tracker's 10) are one block.
    poses = jnp.asarray(poses)
    if poses.shape[0] <= SWARM_BLOCK:
        return jax.vmap(one)(poses)
    return jax.lax.map(one, poses, batch_size=SWARM_BLOCK)


def quality(fitness_value):
    """``2 − fitness``: the overlap measure of the paper's Table 4 (bigger is better, at most 2)."""
    return 2.0 - fitness_value


evaluate = eqx.filter_jit(swarm_fitness)
"""Jitted :func:`swarm_fitness` (``config`` is static through equinox's filtering)."""
