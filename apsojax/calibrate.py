"""Subject calibration: fit the cone radii to the images of a frame whose pose is known.

Lengths come from the ground-truth joints (:meth:`BodyDims.from_joints`); radii start as defaults scaled by
height. Real subjects (and rendered ones) are fatter or thinner than that, and a model thinner than the
person leaves image silhouette uncovered on the outside of every limb, which the symmetric silhouette term
then rewards moving the limb outwards to cover (measured on the example walk: at the ground-truth poses, 5°
perturbations of one joint scored better than the truth in 92 of 780 probes with the default radii,
25 with all radii ×1.25). So before tracking, one multiplicative factor per segment group is fitted by PSO
(this package's own minimiser) to maximise the quality at the initial frame's known pose.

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
from .body import SEGMENT_NAMES, Body, BodyDims, BodyError
from .cameras import Cameras
from .fitness import FitnessConfig, Model, Observations, fitness_one, make_model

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
