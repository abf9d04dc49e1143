"""A straightforward NumPy (no JAX) implementation of the default fitness and of one HPSO frame.

The same maths as :func:`apsojax.fitness.terms` with the default ``FitnessConfig()`` (symmetric silhouette,
2d sampler), vectorised over a swarm of poses ``(N, 31)``: forward kinematics (`apsojax.body.fk`), cone axis
ends to the cameras, the projected regions and outlines (`_points`), pinhole nearest-pixel lookups in the
distortion-free maps (`_sample`, `_lookup`) and the coverage term (`_covered`). And the same HPSO frame as
`apsojax.track.track_frame` with ``method="hpso"``:
12 steps of Table 2 (``hpso_hierarchy("placed")``), each an inertia-weight PSO (`apsojax.pso`: swarm around
the step's start with particle 0 on it, damping-wall bounds at the joint limits narrowed to ``bound_factor``
boxes around the start, w_k = A exp(−k Δα), 60 moves of 10 particles),
with ``covered_fixed`` from the unscored segments at the step's start pose.

    python experiments/numpy_hpso.py          # check against JAX, then time one frame

Entry points: :func:`load_problem`, :func:`numpy_fitness`, :func:`numpy_coverage`, :func:`numpy_hpso_frame`,
:func:`check_against_jax`.

# NOTE: float32 throughout, as the JAX kernel computes, except the world -> camera transform, done in float64
# and rounded to float32: JAX's `to_camera` is compensated (error ~eps |x_cam|), i.e. nearly the correctly
# rounded float32 result, which float64-then-round reproduces. Bit-for-bit agreement is not possible (XLA's
# cos/sin, fusion and FMA differ from NumPy's), so a sample sitting within ~1e-4 px of a pixel boundary can
# read the neighbouring pixel: one such flip moves the fitness by ~1e-4 at most.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

F32 = np.float32
_NEAR_MM = F32(10.0)
_COVER_RAMP_PX = 1.5
_INV255 = F32(1.0 / 255.0)

# The kinematic tree (apsojax.body.NODES): parent and the DOF index about x, y, z (-1: locked).
_PARENT = (-1, 0, 1, 2, 3, 1, 5, 6, 1, 0, 9, 0, 11)


def _node_dofs():
    from apsojax.body import DOF_INDEX, NODES

    assert tuple(n.parent for n in NODES) == _PARENT
    return tuple(tuple(-1 if d is None else DOF_INDEX[d] for d in n.dofs) for n in NODES)


class NpModel(NamedTuple):
    """`apsojax.fitness.Model` (and its `Body`) as NumPy arrays."""

    offsets: np.ndarray  # (13, 3)
    rest: np.ndarray  # (13, 3, 3)
    base: np.ndarray  # (3, 3)
    seg_node: np.ndarray  # (S,)
    seg_start: np.ndarray  # (S, 3)
    seg_end: np.ndarray  # (S, 3)
    seg_radii: np.ndarray  # (S, 2)
    limits: np.ndarray  # (31, 2)
    seg_area: np.ndarray  # (S,)
    seg_length: np.ndarray  # (S,)
    grid_u: np.ndarray  # (M,)
    grid_v: np.ndarray  # (M,)
    edge_u: np.ndarray  # (E,)
    node_dofs: tuple  # per node, DOF index about x, y, z (-1: locked)


class NpCams(NamedTuple):
    """`apsojax.cameras.Cameras` as NumPy arrays."""

    K: np.ndarray  # (C, 3, 3)
    dist: np.ndarray  # (C, 5)
    R: np.ndarray  # (C, 3, 3)
    t: np.ndarray  # (C, 3)
    width: int
    height: int


class NpObs(NamedTuple):
    """`apsojax.fitness.Observations` as NumPy arrays."""

    silhouette: np.ndarray  # (C, H, W) uint8
    edges: np.ndarray  # (C, H, W) uint8
    coverage_xy: np.ndarray  # (C, K, 2) normalised undistorted coordinates
    coverage_valid: np.ndarray  # (C, K) bool


class NpHierarchy(NamedTuple):
    dof_index: np.ndarray  # (steps, D)
    dof_valid: np.ndarray  # (steps, D)
    half_range: np.ndarray  # (steps, D) at A = 2
    seg_weights: np.ndarray  # (steps, S)


class NpPSO(NamedTuple):
    """The HPSO coefficients of `apsojax.track.TrackerParams` (and its `PSOParams`) as floats."""

    c1: float = 2.0
    c2: float = 2.0
    inertia_start: float = 2.0  # A (TrackerParams.hpso_inertia)
    delta_alpha: float = math.log(20.0) / 60.0
    inertia_stop: float = 0.1
    vmax_fraction: float = math.inf
    range_scale: float = 1.0
    bound_factor: float = 2.0  # TrackerParams.bound_factor


def model_to_numpy(model) -> NpModel:
    b = model.body
    a = lambda x, t=F32: np.asarray(x, t)  # noqa: E731
    return NpModel(
        a(b.offsets),
        a(b.rest),
        a(b.base),
        a(b.seg_node, np.int64),
        a(b.seg_start),
        a(b.seg_end),
        a(b.seg_radii),
        a(b.limits),
        a(model.seg_area),
        a(model.seg_length),
        a(model.grid_u),
        a(model.grid_v),
        a(model.edge_u),
        _node_dofs(),
    )


def cams_to_numpy(cams) -> NpCams:
    K, dist, R, t = (np.asarray(x, F32) for x in (cams.K, cams.dist, cams.R, cams.t))
    w, h = cams.image_size
    return NpCams(K, dist, R, t, int(w), int(h))


def obs_to_numpy(obs) -> NpObs:
    return NpObs(
        np.asarray(obs.silhouette, np.uint8),
        np.asarray(obs.edges, np.uint8),
        np.asarray(obs.coverage_xy, F32),
        np.asarray(obs.coverage_valid, bool),
    )


def hierarchy_to_numpy(h) -> NpHierarchy:
    return NpHierarchy(
        np.asarray(h.dof_index, np.int64),
        np.asarray(h.dof_valid, bool),
        np.asarray(h.half_range, F32),
        np.asarray(h.seg_weights, F32),
    )


def params_to_numpy(params) -> NpPSO:
    p = params.pso
    vmax = np.asarray(p.vmax_fraction)
    return NpPSO(
        float(p.c1),
        float(p.c2),
        float(params.hpso_inertia),
        float(p.delta_alpha),
        float(p.inertia_stop),
        float(vmax) if vmax.ndim == 0 else vmax.astype(F32),
        float(params.range_scale),
        float(params.bound_factor),
    )


class Problem(NamedTuple):
    """Everything both implementations need for one frame of the bundled walk."""

    tracker: object  # apsojax.track.Tracker (method="hpso", uncalibrated)
    obs: object  # apsojax.fitness.Observations (JAX arrays)
    pose_gt: np.ndarray  # (31,) IK of the frame's ground-truth joints
    pose_start: np.ndarray  # (31,) IK of the previous frame's joints: where a frame's search starts
    model_np: NpModel
    cams_np: NpCams
    obs_np: NpObs
    hier_np: NpHierarchy
    pso_np: NpPSO


def load_problem(frame: int = 1, seq=None) -> Problem:
    """The HPSO tracker of the bundled walk (``calibrate=False``), frame ``frame``'s observations, its
    ground-truth pose and the previous frame's, and their NumPy versions."""
    import apsojax
    from apsojax import Tracker, TrackerConfig
    from apsojax.hierarchy import hpso_hierarchy
    from apsojax.sequence import load_sequence

    seq = load_sequence(apsojax.EXAMPLE) if seq is None else seq
    tr = Tracker.for_sequence(seq, TrackerConfig(method="hpso"), calibrate=False)
    obs = tr.observations(seq, frame)
    gt = np.asarray(tr.pose_from_ground_truth(seq, frame), F32)
    start = np.asarray(tr.pose_from_ground_truth(seq, frame - 1), F32) if frame > 0 else gt
    return Problem(
        tr,
        obs,
        gt,
        start,
        model_to_numpy(tr.model),
        cams_to_numpy(tr.cameras),
        obs_to_numpy(obs),
        hierarchy_to_numpy(hpso_hierarchy("placed")),
        params_to_numpy(tr.params),
    )


# ------------------------------------------------------------------------------------------------ the fitness


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N, 3, 3) rotations about x / y / z (apsojax.body._rot)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3), F32)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s if axis != 1 else s
    R[..., j, i] = s if axis != 1 else -s
    return R


def fk(m: NpModel, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched forward kinematics: (N, 31) -> node rotations (N, 13, 3, 3) and origins (N, 13, 3)."""
    poses = np.asarray(poses, F32)
    N = poses.shape[0]
    Rw = np.empty((N, 13, 3, 3), F32)
    tw = np.empty((N, 13, 3), F32)
    for k, dofs in enumerate(m.node_dofs):
        mats = [_rot(ax, poses[:, d]) for ax, d in enumerate(dofs) if d >= 0]
        if k == 0:
            mats = mats[::-1]  # root: Rz Ry Rx; every other joint Rx Ry Rz
        local = mats[0]
        for M in mats[1:]:
            local = local @ M
        p = _PARENT[k]
        if p < 0:
            Rw[:, k] = (m.base @ m.rest[k]) @ local
            tw[:, k] = poses[:, 0:3] + m.base @ m.offsets[k]
        else:
            Rw[:, k] = (Rw[:, p] @ m.rest[k]) @ local
            tw[:, k] = tw[:, p] + np.einsum("nij,j->ni", Rw[:, p], m.offsets[k])
    return Rw, tw


class _Views(NamedTuple):
    ax: np.ndarray  # (N, C, S) each
    ay: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    dlen2: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    ra: np.ndarray
    rb: np.ndarray
    front: np.ndarray


def _to_camera(c: NpCams, X: np.ndarray) -> np.ndarray:
    """(N, P, 3) world -> (N, C, P, 3) camera frames, in float64 rounded to float32 (see the module note)."""
    X = X.astype(np.float64)
    Xc = np.einsum("cij,npj->ncpi", c.R.astype(np.float64), X) + c.t.astype(np.float64)[None, :, None, :]
    return Xc.astype(F32)


def _views(m: NpModel, c: NpCams, Rw, tw) -> _Views:
    Rs, ts = Rw[:, m.seg_node], tw[:, m.seg_node]  # (N, S, 3, 3), (N, S, 3)
    A = np.einsum("nsij,sj->nsi", Rs, m.seg_start) + ts
    B = np.einsum("nsij,sj->nsi", Rs, m.seg_end) + ts
    Ac, Bc = _to_camera(c, A), _to_camera(c, B)
    za, zb = Ac[..., 2], Bc[..., 2]
    front = (za > _NEAR_MM) & (zb > _NEAR_MM)
    ia = F32(1.0) / np.where(front, za, F32(1.0))
    ib = F32(1.0) / np.where(front, zb, F32(1.0))
    ax, ay = Ac[..., 0] * ia, Ac[..., 1] * ia
    dx, dy = Bc[..., 0] * ib - ax, Bc[..., 1] * ib - ay
    dlen2 = dx * dx + dy * dy + F32(1e-12)
    inv = F32(1.0) / np.sqrt(dlen2)
    return _Views(ax, ay, dx, dy, dlen2, -dy * inv, dx * inv, m.seg_radii[:, 0] * ia, m.seg_radii[:, 1] * ib, front)


def _points(v: _Views, u, side):
    e = lambda a: a[..., None]  # noqa: E731
    off = side * (e(v.ra) + u * e(v.rb - v.ra))
    return e(v.ax) + u * e(v.dx) + off * e(v.nx), e(v.ay) + u * e(v.dy) + off * e(v.ny)


def _sample(c: NpCams, maps: np.ndarray, qx, qy, ok):
    """Nearest-pixel map values in [0, 1] at normalised points (N, C, S, M) through the pinhole K (the maps
    are distortion-free, see `apsojax.observe.undistort_maps`); 0 off the image / not ``ok``."""
    sh = (1, -1, 1, 1)
    fx, s, cx, fy, cy = (a.reshape(sh) for a in (c.K[:, 0, 0], c.K[:, 0, 1], c.K[:, 0, 2], c.K[:, 1, 1], c.K[:, 1, 2]))
    u, v = fx * qx + s * qy + cx, fy * qy + cy
    C, H, W = maps.shape
    x, y = np.floor(u + F32(0.5)), np.floor(v + F32(0.5))
    inside = ok & (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    idx = np.where(inside, y * W + x, 0).astype(np.int64) + (np.arange(C) * (H * W)).reshape(sh)
    vals = maps.reshape(-1)[idx]
    return np.where(inside, vals.astype(F32) * _INV255, F32(0.0))


def _wmean(err_ncs, w_s):
    """Per pose: mean over views, segments weighted by ``w_s`` -> (N,)."""
    return np.sum(np.mean(err_ncs, axis=1) * w_s, axis=-1) / max(np.sum(w_s), F32(1e-12))


def _covered(v: _Views, c: NpCams, o: NpObs, active) -> np.ndarray:
    """apsojax.fitness._covered: how much each image-silhouette sample lies in an active cone, (N, C, K)."""
    e = lambda a: a[..., None]  # noqa: E731
    px, py = o.coverage_xy[None, :, None, :, 0], o.coverage_xy[None, :, None, :, 1]  # (1, C, 1, K)
    gx, gy = px - e(v.ax), py - e(v.ay)
    u = np.clip((gx * e(v.dx) + gy * e(v.dy)) / e(v.dlen2), F32(0.0), F32(1.0))
    gx, gy = gx - u * e(v.dx), gy - u * e(v.dy)
    r_at = e(v.ra) + u * e(v.rb - v.ra)
    inv_ramp = (c.K[:, 0, 0] / F32(_COVER_RAMP_PX)).reshape(1, -1, 1, 1)
    inside = np.clip((r_at - np.sqrt(gx * gx + gy * gy + F32(1e-12))) * inv_ramp + F32(0.5), F32(0.0), F32(1.0))
    inside = np.where(e(v.front & np.asarray(active, bool)), inside, F32(0.0))
    return np.max(inside, axis=2)


def numpy_fitness(
    model_np: NpModel, cams_np: NpCams, obs_np: NpObs, poses, seg_weights=None, covered_fixed=None
) -> np.ndarray:
    """``edge + silhouette`` (symmetric, 2d sampler) of every pose ``(N, 31)`` -> ``(N,)`` float32.

    ``seg_weights`` (S,) restricts the scored segments (None: all); ``covered_fixed`` (C, K) marks image
    silhouette already covered by the unscored segments (:func:`numpy_coverage`), as in `fitness.terms`.
    """
    m, c, o = model_np, cams_np, obs_np
    poses = np.atleast_2d(np.asarray(poses, F32))
    S = m.seg_node.shape[0]
    w_seg = np.ones(S, F32) if seg_weights is None else np.asarray(seg_weights, F32)
    v = _views(m, c, *fk(m, poses))
    front = v.front[..., None]
    qx, qy = _points(v, m.grid_u, m.grid_v)  # (N, C, S, M)
    s_val = _sample(c, o.silhouette, qx, qy, front)
    surface = _wmean(np.mean((F32(1.0) - s_val) ** 2, axis=-1), w_seg * m.seg_area)
    ue = np.concatenate([m.edge_u, m.edge_u])
    side = np.concatenate([np.ones_like(m.edge_u), -np.ones_like(m.edge_u)])
    qx, qy = _points(v, ue, side)
    e_val = _sample(c, o.edges, qx, qy, front)
    edge = _wmean(np.mean((F32(1.0) - e_val) ** 2, axis=-1), w_seg * m.seg_length)
    covered = _covered(v, c, o, w_seg > 0)
    if covered_fixed is not None:
        covered = np.maximum(covered, np.asarray(covered_fixed, F32))
    cv = o.coverage_valid.astype(F32)
    uncovered = np.sum(cv * (F32(1.0) - covered), axis=(1, 2)) / max(np.sum(cv), F32(1.0))
    return (edge + F32(0.5) * (surface + uncovered)).astype(F32)


def numpy_coverage(model_np: NpModel, cams_np: NpCams, obs_np: NpObs, pose, seg_mask) -> np.ndarray:
    """`apsojax.fitness.coverage`: coverage (C, K) of the image silhouette by the segments in ``seg_mask``."""
    pose = np.asarray(pose, F32)[None]
    return _covered(_views(model_np, cams_np, *fk(model_np, pose)), cams_np, obs_np, seg_mask)[0]


# -------------------------------------------------------------------------------------------------- the frame


def n_iterations(A: float, delta_alpha: float, stop: float) -> int:
    """`apsojax.pso.n_iterations`: moves while w_k = A exp(−k Δα) > stop (60 for the paper's A = 2)."""
    if delta_alpha <= 0:
        return 2**30
    return int(math.ceil(min(max(math.log(A / stop) / delta_alpha - 1e-4, 0.0), 2**30)))


def step_setup(model_np: NpModel, hier_np: NpHierarchy, pso_np: NpPSO, k: int, pose):
    """Step ``k``'s free DOFs, their search bounds (the joint limits narrowed to ``bound_factor`` boxes around
    the start, as `track_frame` does) and their initial-swarm half-range around ``pose``.

    # NOTE: only the step's valid DOFs are searched; `track_frame` pads every step to 4 DOFs, but a padded
    # slot is pinned (zero range, zero velocity) and never written, so dropping it changes nothing.
    """
    valid = hier_np.dof_valid[k]
    dofs = hier_np.dof_index[k][valid]
    A = pso_np.inertia_start
    half = hier_np.half_range[k][valid] * F32(pso_np.range_scale * (A / 2.0))
    start = np.asarray(pose, F32)[dofs]
    reach = np.where(half > 0, F32(pso_np.bound_factor) * half, F32(0.0)).astype(F32)
    lower = np.maximum(model_np.limits[dofs, 0], start - reach)
    upper = np.minimum(model_np.limits[dofs, 1], start + reach)
    return dofs, lower, upper, half.astype(F32), start


def init_swarm(rng: np.random.Generator, centre, half, lower, upper, n: int):
    """`apsojax.pso.init_swarm(..., include_centre=True)`: uniform in ``centre ± half`` (clipped), particle 0
    on ``centre``; velocities uniform in ``± half`` (0 in pinned dimensions)."""
    ux = rng.uniform(-1.0, 1.0, (n, centre.size)).astype(F32)
    uv = rng.uniform(-1.0, 1.0, (n, centre.size)).astype(F32)
    ux[0] = 0.0
    x0 = np.clip(centre + ux * half, lower, upper)
    v0 = np.where(upper <= lower, F32(0.0), uv * half)
    return x0, v0


def numpy_pso(fn, x, v, lower, upper, p: NpPSO, rng: np.random.Generator):
    """`apsojax.pso.minimise`: the inertia-weight PSO with the damping wall; returns (gbest_x, gbest_f, evals)."""
    clean = lambda f: np.where(np.isnan(f), np.inf, f)  # noqa: E731
    x = np.clip(x, lower, upper)
    f = clean(fn(x))
    pbest_x, pbest_f = x.copy(), f.copy()
    b = int(np.argmin(f))
    gbest_x, gbest_f = x[b].copy(), f[b]
    evals = x.shape[0]
    width = upper - lower
    vmax = np.full_like(width, np.inf) if np.all(np.isinf(p.vmax_fraction)) else p.vmax_fraction * width
    for k in range(n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop)):
        w = F32(p.inertia_start * math.exp(-k * p.delta_alpha))
        phi1 = F32(p.c1) * rng.random(x.shape, F32)
        phi2 = F32(p.c2) * rng.random(x.shape, F32)
        v = np.clip(w * v + phi1 * (pbest_x - x) + phi2 * (gbest_x - x), -vmax, vmax)
        x_free = x + v
        overshoot = x_free - np.clip(x_free, lower, upper)
        outside = overshoot != 0
        r = rng.random(x.shape, F32)
        x = np.clip(x_free - (F32(1.0) + r) * overshoot, lower, upper)
        v = np.where(outside, -r * v, v)
        v = np.where(width > 0, v, F32(0.0))
        f = clean(fn(x))
        evals += x.shape[0]
        better = f < pbest_f
        pbest_x[better], pbest_f[better] = x[better], f[better]
        b = int(np.argmin(f))
        if f[b] < gbest_f:
            gbest_x, gbest_f = x[b].copy(), f[b]
    return gbest_x, gbest_f, evals


def numpy_hpso_frame(
    model_np: NpModel,
    cams_np: NpCams,
    obs_np: NpObs,
    hier_np: NpHierarchy,
    pso_np: NpPSO,
    pose_start,
    rng: np.random.Generator,
    n_particles: int = 10,
) -> tuple[np.ndarray, int]:
    """One HPSO frame from ``pose_start`` (the previous frame's estimate): 12 steps, each a PSO over its DOFs
    with the others fixed, scored on the step's segments with ``covered_fixed`` from the unscored ones at
    the step's start. Returns the pose (31,) and the evaluations made (7321 with the defaults: 12 × 10 × 61,
    plus the whole-body score of the result that `track_frame` records)."""
    pose = np.array(pose_start, F32)
    total = 0
    for k in range(hier_np.dof_index.shape[0]):
        w_seg = hier_np.seg_weights[k]
        cov = numpy_coverage(model_np, cams_np, obs_np, pose, w_seg <= 0)
        dofs, lower, upper, half, start = step_setup(model_np, hier_np, pso_np, k, pose)
        x0, v0 = init_swarm(rng, start, half, lower, upper, n_particles)
        base = pose.copy()

        def fn(X):
            poses = np.repeat(base[None], X.shape[0], axis=0)
            poses[:, dofs] = X
            return numpy_fitness(model_np, cams_np, obs_np, poses, w_seg, cov)

        x, _, ev = numpy_pso(fn, x0, v0, lower, upper, pso_np, rng)
        pose[dofs] = x
        total += ev
    numpy_fitness(model_np, cams_np, obs_np, pose[None])  # the frame's whole-body score, as track_frame records
    return pose, total + 1


# -------------------------------------------------------------------------------------------------- the check


def check_against_jax(problem: Problem | None = None, n_poses: int = 20, atol: float = 5e-4, seed: int = 0) -> dict:
    """Compare :func:`numpy_fitness` with `apsojax.fitness.swarm_fitness` on ``n_poses`` poses near the
    ground truth (uniform in ±0.3 × the Table 2 boxes), for ``seg_weights=None`` and for step 5's weights
    with its ``covered_fixed`` (also checked against `fitness.coverage`). Raises AssertionError beyond
    ``atol``; returns the max abs differences.

    # NOTE: atol 5e-4, not 1e-4: a sample within float32 rounding of a pixel boundary may read the next pixel
    # in one implementation and not the other (see the module note); the differences measured are ~1e-6
    # without such a flip and ~1e-4 with one.
    """
    import jax.numpy as jnp

    from apsojax.fitness import coverage, swarm_fitness

    p = load_problem() if problem is None else problem
    tr = p.tracker
    rng = np.random.default_rng(seed)
    half = np.zeros(31, F32)
    h = p.hier_np
    half[h.dof_index[h.dof_valid]] = h.half_range[h.dof_valid]
    poses = (p.pose_gt + 0.3 * rng.uniform(-1, 1, (n_poses, 31)) * half).astype(F32)
    out = {}
    k = 4  # "left lower arm": scores trunk + left forearm/hand, so covered_fixed matters
    w = h.seg_weights[k]
    cov_j = np.asarray(coverage(tr.model, tr.cameras, p.obs, jnp.asarray(p.pose_gt), jnp.asarray(w <= 0)))
    cov_n = numpy_coverage(p.model_np, p.cams_np, p.obs_np, p.pose_gt, w <= 0)
    out["coverage"] = float(np.max(np.abs(cov_j - cov_n)))
    for name, sw, cf in (("whole body", None, None), (f"step {k + 1} weights", w, cov_j)):
        fj = np.asarray(
            swarm_fitness(
                tr.model,
                tr.cameras,
                p.obs,
                jnp.asarray(poses),
                None if sw is None else jnp.asarray(sw),
                covered_fixed=cf,
            )
        )
        fn = numpy_fitness(p.model_np, p.cams_np, p.obs_np, poses, sw, cf)
        out[name] = float(np.max(np.abs(fj - fn)))
    bad = {k: v for k, v in out.items() if not v <= atol}
    if bad:
        raise AssertionError(f"numpy fitness disagrees with apsojax.fitness beyond {atol}: {bad}")
    return out


def main() -> None:
    t0 = time.perf_counter()
    p = load_problem()
    print(f"setup {time.perf_counter() - t0:.1f} s")
    print("numpy vs jax, max |diff|:", check_against_jax(p))
    numpy_fitness(p.model_np, p.cams_np, p.obs_np, np.repeat(p.pose_gt[None], 10, 0))  # warm-up
    t0 = time.perf_counter()
    for _ in range(20):
        numpy_fitness(p.model_np, p.cams_np, p.obs_np, np.repeat(p.pose_gt[None], 10, 0))
    print(f"numpy fitness, swarm of 10: {(time.perf_counter() - t0) / 20 * 1e3:.2f} ms per call")
    t0 = time.perf_counter()
    pose, ev = numpy_hpso_frame(
        p.model_np, p.cams_np, p.obs_np, p.hier_np, p.pso_np, p.pose_start, np.random.default_rng(0)
    )
    dt = time.perf_counter() - t0
    fit = numpy_fitness(p.model_np, p.cams_np, p.obs_np, np.stack([p.pose_start, pose, p.pose_gt]))
    print(f"numpy HPSO frame: {dt:.2f} s, {ev} evaluations; whole-body fitness start/result/gt = {fit}")


if __name__ == "__main__":
    main()
