"""Subject calibration: fit the cone radii to the images of a frame whose pose is known.

Lengths come from the ground-truth joints (:meth:`BodyDims.from_joints`); radii start as defaults scaled by
height. Real subjects (and rendered ones) are fatter or thinner than that, and a model thinner than the
person leaves image silhouette uncovered on the outside of every limb, which the symmetric silhouette term
then rewards moving the limb outwards to cover (measured on the example walk: at the ground-truth poses, 5°
perturbations of one joint scored better than the truth in 92 of 780 probes with the default radii,
25 with all radii ×1.25). So before tracking, one multiplicative factor per segment group is fitted by PSO
(this package's own minimiser) to maximise the quality at the initial frame's known pose.

`calibrate_lengths` fits the segment lengths the same way when no ground truth gives them (self-initialisation,
issue #10 item 3): one factor per group of `LENGTH_GROUPS` and the shoulder drop, at poses found by search.

`resolve_body` is the one place that decides which body a sequence is tracked with.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import pso
from .body import SEGMENT_NAMES, Body, BodyDims, BodyError, joint_positions
from .cameras import Cameras
from .fitness import FitnessConfig, Model, Observations, fitness_one, make_model
from .joints import JOINT_NAMES

RADIUS_GROUPS: dict[str, tuple[str, ...]] = {
    "trunk": ("pelvis", "torso"),
    "head": ("neck", "head"),
    "arms": ("lclavicle", "rclavicle", "lupperarm", "rupperarm", "llowerarm", "rlowerarm", "lhand", "rhand"),
    "legs": ("lupperleg", "rupperleg", "llowerleg", "rlowerleg", "lfoot", "rfoot"),
}


class Calibration(NamedTuple):
    dims: BodyDims
    scales: dict[str, float]
    quality_before: float
    quality_after: float


def _group_index() -> np.ndarray:
    idx = np.full(len(SEGMENT_NAMES), -1)
    for g, segs in enumerate(RADIUS_GROUPS.values()):
        for s in segs:
            idx[SEGMENT_NAMES.index(s)] = g
    assert (idx >= 0).all()
    return idx


def _scaled(model: Model, seg_scale) -> Model:
    # the lateral area (silhouette weights) grows with the radius
    return eqx.tree_at(
        lambda m: (m.body.seg_radii, m.seg_area),
        model,
        (model.body.seg_radii * seg_scale[:, None], model.seg_area * seg_scale),
    )


@eqx.filter_jit
def _search(model: Model, cams: Cameras, obs: Observations, pose, key, lower, upper, config: FitnessConfig):
    gidx = jnp.asarray(_group_index())

    def score(scales, _):
        f = lambda o, p: fitness_one(_scaled(model, scales[gidx]), cams, o, p, None, config)  # noqa: E731
        return jnp.mean(jax.vmap(f)(obs, pose))

    sol = pso.minimise_box(score, lower, upper, key, n_particles=12)
    return sol.x, sol.f, score(jnp.ones_like(lower), None)


def calibrate_radii(
    dims: BodyDims,
    cameras: Cameras,
    obs: Observations,
    poses,
    *,
    up=(0.0, 0.0, 1.0),
    bounds: tuple[float, float] = (0.7, 1.6),
    config: FitnessConfig = FitnessConfig(silhouette="symmetric"),
    seed: int = 0,
) -> Calibration:
    """Fit one radius factor per group of :data:`RADIUS_GROUPS` at known poses.

    **Arguments:**
    - `obs`: observations with a leading frame axis (stack a few frames with ``jax.tree.map(jnp.stack, ...)``,
      or one frame with a leading axis of 1).
    - `poses`: (frames, 31) known poses (e.g. IK of the ground truth) of those frames.
    - `config`: the fitness used; its silhouette term should be ``"symmetric"`` (the paper's one-directional
      term alone rewards ever thinner cones).
    """
    poses = jnp.asarray(poses, jnp.float32)
    if poses.ndim != 2 or poses.shape[1] != 31 or obs.silhouette.ndim != 4 or obs.silhouette.shape[0] != poses.shape[0]:
        raise ValueError("calibrate_radii: obs needs a leading frame axis matching poses (frames, 31)")
    model = make_model(Body.create(dims, up=up), config)
    G = len(RADIUS_GROUPS)
    lower, upper = jnp.full((G,), bounds[0]), jnp.full((G,), bounds[1])
    x, f, f0 = _search(model, cameras, obs, poses, jax.random.key(seed), lower, upper, config)
    scales = {g: float(s) for g, s in zip(RADIUS_GROUPS, np.asarray(x))}
    radii = {
        seg: (r0 * scales[g], r1 * scales[g])
        for g, segs in RADIUS_GROUPS.items()
        for seg in segs
        for r0, r1 in [dims.radii[seg]]
    }
    return Calibration(BodyDims(dims.lengths, radii), scales, 2.0 - float(f0), 2.0 - float(f))


LENGTH_GROUPS: dict[str, tuple[str, ...]] = {
    "legs": ("thigh", "shin"),
    "torso": ("torso",),
    "neck_head": ("neck_head",),
    "upper_arm": ("upper_arm",),
    "forearm": ("forearm",),
    "clavicle": ("clavicle",),
    "hips": ("hip_half_width",),
}
"""Groups of `BodyDims.lengths` scaled by one factor each in `calibrate_lengths` (hand, foot and head radius keep
theirs: the silhouettes barely constrain them)."""


class LengthCalibration(NamedTuple):
    dims: BodyDims
    scales: dict[str, float]  # per group of LENGTH_GROUPS
    shoulder_drop: float  # degrees
    poses: np.ndarray  # (frames, 31) the given poses with the root moved so the lower foot stays where it was
    fitness_before: float  # mean fitness at the given dims and poses
    fitness_after: float


def with_lengths(dims: BodyDims, scales, shoulder_drop: float | None = None) -> BodyDims:
    """``dims`` with each group of `LENGTH_GROUPS` scaled by ``scales[group]`` (a mapping, or a sequence in the
    groups' order) and, if given, another shoulder drop (degrees); radii unchanged."""
    if not isinstance(scales, dict):
        scales = dict(zip(LENGTH_GROUPS, scales))
    L = dict(dims.lengths)
    for g, keys in LENGTH_GROUPS.items():
        for k in keys:
            L[k] = dims.lengths[k] * float(scales.get(g, 1.0))
    if shoulder_drop is not None:
        L["shoulder_drop"] = float(shoulder_drop)
    return BodyDims(L, dims.radii)


_ANKLES = np.array([JOINT_NAMES.index("lankle"), JOINT_NAMES.index("rankle")])


def keep_feet(dims_from: BodyDims, dims_to: BodyDims, pose, up) -> np.ndarray:
    """``pose`` with its root moved along ``up`` so that its lower ankle is as high with ``dims_to`` as it was
    with ``dims_from`` (longer legs lift the pelvis rather than push the feet through the floor): on the host, one
    pose and one body, what `calibrate_lengths` does inside its batched scoring (`_length_scores`)."""
    upv = np.asarray(up, np.float64) / np.linalg.norm(up)
    pose = np.asarray(pose, np.float32)

    def low(d):
        return float((np.asarray(joint_positions(Body.create(d, up=up), pose))[_ANKLES] @ upv).min())

    out = pose.copy()
    out[:3] -= ((low(dims_to) - low(dims_from)) * upv).astype(np.float32)
    return out


@eqx.filter_jit
def _length_scores(models: Model, cams: Cameras, obs: Observations, poses, up, low0, config: FitnessConfig):
    """Mean fitness over frames of each stacked model at ``poses`` with the root moved along ``up`` so that the
    lower ankle is at ``low0`` (per frame), and those moved poses."""

    def placed(body, pose, low):
        h = joint_positions(body, pose)[_ANKLES] @ up
        return pose.at[:3].add(-(jnp.min(h) - low) * up)

    def one(model):
        moved = jax.vmap(lambda p, lo: placed(model.body, p, lo))(poses, low0)
        f = jax.vmap(lambda o, p: fitness_one(model, cams, o, p, None, config))(obs, moved)
        return jnp.mean(f), moved

    return jax.vmap(one)(models)


def calibrate_lengths(
    dims: BodyDims,
    cameras: Cameras,
    obs: Observations,
    poses,
    *,
    up=(0.0, 0.0, 1.0),
    bounds: tuple[float, float] = (0.75, 1.3),
    drop_bounds: tuple[float, float] = (-30.0, 30.0),
    config: FitnessConfig = FitnessConfig(silhouette="symmetric"),
    particles: int = 16,
    iterations: int = 25,
    seed: int = 0,
) -> LengthCalibration:
    """Fit one length factor per group of `LENGTH_GROUPS` (within ``bounds``) and the shoulder drop (degrees,
    within ``drop_bounds``) to the images of frames whose pose is (roughly) known, at fixed joint angles.

    The root of every pose follows the lengths so that the lower ankle stays at its height (longer legs lift
    the pelvis instead of pushing the feet through the floor). A standard global-best PSO (Clerc's constriction
    weights) on the host, since each particle is a different body: every iteration builds the particles' models
    (`make_model`) and scores them in one vmapped call; particle 0 starts at the given dims.

    # NOTE: lengths alone, the joint angles fixed: alternate with a pose search (`apsojax.initialise`) to let
    # both settle. `obs` and `poses` as `calibrate_radii` takes them (a leading frame axis).
    """
    poses = jnp.asarray(poses, jnp.float32)
    if poses.ndim != 2 or poses.shape[1] != 31 or obs.silhouette.ndim != 4 or obs.silhouette.shape[0] != poses.shape[0]:
        raise ValueError("calibrate_lengths: obs needs a leading frame axis matching poses (frames, 31)")
    upv = jnp.asarray(np.asarray(up, np.float64) / np.linalg.norm(up), jnp.float32)
    body0 = Body.create(dims, up=up)
    low0 = jax.vmap(lambda p: jnp.min(joint_positions(body0, p)[_ANKLES] @ upv))(poses)
    G = len(LENGTH_GROUPS)
    lo = np.array([bounds[0]] * G + [drop_bounds[0]], np.float64)
    hi = np.array([bounds[1]] * G + [drop_bounds[1]], np.float64)
    x0 = np.clip(np.array([1.0] * G + [dims.lengths["shoulder_drop"]]), lo, hi)

    def bodies(X):
        return [with_lengths(dims, x[:G], x[G]) for x in X]

    def score(X):
        models = [make_model(Body.create(d, up=up), config) for d in bodies(X)]
        stacked = jax.tree.map(lambda *a: jnp.stack(a), *models)
        f, moved = _length_scores(stacked, cameras, obs, poses, upv, low0, config)
        return np.asarray(f, np.float64), np.asarray(moved)

    rng = np.random.default_rng(seed)
    X = rng.uniform(lo, hi, (particles, G + 1))
    X[0] = x0
    V = rng.uniform(-(hi - lo), hi - lo, X.shape) * 0.25
    f, moved = score(X)
    f_before = float(f[0])
    P, Pf, Pm = X.copy(), f.copy(), moved.copy()
    w, c = 0.7298, 1.49618
    for _ in range(iterations):
        g = int(np.argmin(Pf))
        r1, r2 = rng.uniform(size=X.shape), rng.uniform(size=X.shape)
        V = w * V + c * r1 * (P - X) + c * r2 * (P[g] - X)
        V = np.clip(V, -(hi - lo) / 2, (hi - lo) / 2)
        X = np.clip(X + V, lo, hi)
        f, moved = score(X)
        better = f < Pf
        P[better], Pf[better], Pm[better] = X[better], f[better], moved[better]
    g = int(np.argmin(Pf))
    scales = {k: float(v) for k, v in zip(LENGTH_GROUPS, P[g, :G])}
    out = with_lengths(dims, scales, float(P[g, G]))
    return LengthCalibration(out, scales, float(P[g, G]), Pm[g].astype(np.float32), f_before, float(Pf[g]))


STATURE_MM = (500.0, 2800.0)  # the statures `resolve_body` accepts from ground-truth joints (BodyDims.height)


def resolve_body(
    seq,
    *,
    dims: BodyDims | None = None,
    frame: int = 0,
    pose=None,
    calibrate: bool | None = None,
    fitness: FitnessConfig = FitnessConfig(),
    observe_config=None,
) -> tuple[BodyDims, Calibration | None]:
    """The body to track ``seq`` with, and its radius calibration (None when not calibrated).

    Lengths: ``dims`` (a known subject, e.g. a body YAML), else estimated from ``frame``'s ground-truth joints.
    Radii: calibrated (`calibrate_radii`) when ``calibrate`` (default: when the lengths were estimated, i.e.
    no ``dims``) at ``frame``'s pose — ``pose`` if given (the pose tracking starts from, e.g. ``--init-pose``),
    else the IK of that frame's ground truth — on that frame's images alone.
    """
    from .ik import fit_pose
    from .observe import ObserveConfig, frame_observations

    if calibrate is None:
        calibrate = dims is None
    if dims is None:
        if seq.ground_truth is None:
            raise ValueError(
                f"{seq.path}: no ground truth to estimate the body from; give body dimensions "
                "(`body:` in the config, a BodyDims YAML)"
            )
        try:
            dims = BodyDims.from_joints(np.asarray(seq.ground_truth[frame]))
        except BodyError as e:
            gt_file = Path(seq.path) / "ground_truth" / "joints.npy"
            raise BodyError(f"{gt_file}: frame {frame}: cannot estimate the body from these joints: {e}") from e
        # NOTE: a hostile review gave joints in metres (a 0.3 mm torso): tracked, exit 0, 252 mm of error. A person
        # is 0.5-2.8 m tall by these lengths (DATASET.md: joints in mm); anything else is refused, naming the file
        if not STATURE_MM[0] <= dims.height <= STATURE_MM[1]:
            gt_file = Path(seq.path) / "ground_truth" / "joints.npy"
            raise BodyError(
                f"{gt_file}: frame {frame}: these joints give a body {dims.height:.4g} mm tall, not a person's "
                f"{STATURE_MM[0]:.0f}-{STATURE_MM[1]:.0f} mm: joints are in mm (DATASET.md); metres or another unit?"
            )
    if not calibrate:
        return dims, None
    if pose is None and seq.ground_truth is None:
        raise ValueError(f"{seq.path}: radius calibration needs a known pose at frame {frame}")
    # the frame's images first: a bad image or silhouette is reported before the IK compiles
    oc = ObserveConfig() if observe_config is None else observe_config
    obs = frame_observations(seq, frame, oc, fitness.coverage_points)
    if pose is None:
        pose = fit_pose(Body.create(dims, up=seq.up), np.asarray(seq.ground_truth[frame])).pose
    cal = calibrate_radii(
        dims,
        seq.cameras,
        jax.tree.map(lambda a: a[None], obs),
        jnp.asarray(pose)[None],
        up=seq.up,
        config=dataclasses.replace(fitness, silhouette="symmetric"),
    )
    return cal.dims, cal
