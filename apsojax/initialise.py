"""A first frame from the images alone: visual hull, body size, global pose search (issue #10, item 3).

The paper (Ivekovic et al. 2010, §7) starts every sequence from a known first pose. Without ground truth and
without ``--init-pose`` this module finds one:

1. **Visual hull** (Laurentini 1994) of the frame's silhouettes: voxels whose centre projects inside the
   silhouette in every camera (`visual_hull`), carved coarse to fine inside the cameras' common view around the
   rig centre, and the largest 26-connected component kept. Its extent along the sequence's ``up`` gives the
   floor and the stature (the tallest of a few of the first frames' hulls), its cross-section at hip level the
   root, and the principal axis of its
   cross-section at chest level the shoulder line (so the facing direction up to sign).
2. **Body lengths from the stature** (`dims_from_height`): long-bone lengths as fractions of height of the bundled
   CMU mocap skeletons (`PROPORTIONS["cmu"]`, the ground truth's convention; Winter, *Biomechanics and Motor
   Control of Human Movement* (4th ed. 2009), Fig. 4.1 with ``"winter"``); the rest of the project's default
   body scaled by height.
3. **Global search** of the pose (`global_search`): for each hypothesis (the shoulder line's two normals and the
   two turns a quarter away, in case the cross-section is round or the arms point forward; each with the left
   or the right leg forward), the tracker's own frame program (`apsojax.driver.frame_program`, HPSO with
   inertia 2, §5) over `GLOBAL_STEPS` (each limb one step) with more particles and wide boxes, run as passes of
   shrinking range, every hypothesis and restart a trial of one batched call; the pose of best whole-body
   fitness wins.
4. **Polish from variants** (`variants`): narrower passes from the winner and from copies of it changed where
   the greedy search gets stuck (torso and upper-arm twists, the legs swapped, the hips' twists zeroed at three
   headings, the clavicles at rest), the best-scoring result kept.
5. **Radius calibration** (`apsojax.calibrate.calibrate_radii`) after the first pass and at the winner; then the
   body scaled to the hull's height in the found pose (`match_stature`), its **lengths fitted** to the
   silhouettes there (`apsojax.calibrate.calibrate_lengths`), the radii again, and a narrow refinement from the
   winner and its variants.
6. **Lengths over a tracked window** (`apsojax.bodyfit.fit_lengths_tracked`): each length factor in turn,
   every candidate body scored by tracking the next `InitConfig.window` frames with it; the radii again.

Optionally `keypoint_seed` triangulates 2D keypoints the user already has (OpenPose JSON per camera) into a
root, heading and arm/leg directions for an extra hypothesis; never required, no model is run.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from .body import DOF_INDEX, N_DOF, Body, BodyDims, _up_rotation, joint_positions
from .cameras import Cameras, project
from .hierarchy import Hierarchy, Step

__all__ = [
    "InitConfig",
    "Hull",
    "Hypothesis",
    "Initialisation",
    "rig_centre",
    "visual_hull",
    "dims_from_height",
    "PROPORTIONS",
    "posed_extent",
    "match_stature",
    "hypotheses",
    "variants",
    "global_search",
    "initialise",
    "read_openpose",
    "keypoint_seed",
    "keypoints_to_joints",
    "sequence_keypoints",
    "triangulate_joints",
    "dims_from_keypoints",
]

# Winter (2009), Fig. 4.1: heights of joint centres above the sole and segment lengths, as fractions of the
# stature H.
WINTER = {
    "hip": 0.530,  # greater trochanter
    "knee": 0.285,
    "ankle": 0.039,
    "shoulder": 0.818,
    "upper_arm": 0.186,
    "forearm": 0.146,
}


@dataclasses.dataclass(frozen=True)
class InitConfig:
    """Settings of the self-initialisation.

    **Arguments:**
    - `voxel_mm`: the fine voxel size of the visual hull (the coarse pass uses `coarse_factor` times it).
    - `particles`: swarm size of each HPSO step in the global search (the tracker's: 10).
    - `range_scales`: one pass of `GLOBAL_STEPS` per entry, each step's box ``half_range × scale``, each pass
      starting where the previous one ended (the first over every hypothesis, the others over the `keep` best).
    - `restarts`: independent searches of each kept hypothesis in the narrower passes.
    - `headings`: heading hypotheses, evenly spaced from the hull's facing estimate (4: front, back and the
      two sides; 2: front/back only), each with the left or (`leg_phases`) the right leg forward.
    - `keep`: hypotheses kept after the first (widest) pass, searched further.
    - `refine_scales`: passes after the radius calibration, from the winner, with the calibrated body.
    - `length_rounds`: rounds of length calibration (`apsojax.calibrate.calibrate_lengths`, factors within
      `length_bounds`) at the winner, each followed by the radii and the `refine_scales` passes (0: none, one
      refinement as before).
    - `variants`: besides the winner itself, start the polish and the refinement passes from `variants` of it
      (the torso or an upper arm twisted, the legs swapped, the hips' twists zeroed at three headings, the
      clavicles at rest) and keep the best-scoring result (see the NOTE at `variants`).
    - `polish_scales`: passes of the polish after the second stage, from the winner and its variants (empty:
      none).
    - `polish_rounds`: with `variants`, the most rounds of the refinement (another while a variant wins).
    - `stature_frames`: the stature is the tallest visual hull of frames ``frame .. frame + stature_frames - 1``
      (4-5 of them, evenly spaced; 1: the first frame's alone).
    - `window`: after the first frame, the lengths are fitted by tracking this many frames with each candidate
      body (`apsojax.bodyfit.fit_lengths_tracked`; 0 or 1: not; skipped with keypoint-measured or given lengths).
    - `window_trials`: trials of each window run (their mean fitness scores the body).
    - `window_steps`: the search's steps of each length factor (within `length_bounds`).
    - `window_search`: ``"coordinate"`` or ``"parabolic"`` (`apsojax.bodyfit.fit_lengths_tracked`).
    - `seed`: the searches' random key.
    """

    voxel_mm: float = 20.0
    coarse_factor: int = 5
    particles: int = 40
    range_scales: tuple[float, ...] = (1.0, 0.5, 0.25)
    restarts: int = 2
    headings: int = 4
    leg_phases: bool = True
    keep: int = 2
    refine_scales: tuple[float, ...] = (0.25,)
    length_rounds: int = 1
    length_bounds: tuple[float, float] = (0.85, 1.2)
    variants: bool = True
    polish_scales: tuple[float, ...] = (0.5, 0.25)
    polish_rounds: int = 2
    stature_frames: int = 12
    window: int = 10
    window_trials: int = 2
    window_steps: tuple[float, ...] = (0.08, 0.04)
    window_search: str = "parabolic"
    seed: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.voxel_mm) and 2.0 <= self.voxel_mm <= 200.0):
            raise ValueError(f"voxel_mm must be in [2, 200] mm, got {self.voxel_mm!r}")
        if self.headings < 1 or self.restarts < 1 or self.particles < 2 or self.coarse_factor < 1:
            raise ValueError("headings, restarts and coarse_factor must be >= 1, particles >= 2")
        scales = self.range_scales + self.refine_scales + self.polish_scales
        if not self.range_scales or not all(s > 0 and math.isfinite(s) for s in scales):
            raise ValueError(f"range_scales must be positive, got {self.range_scales!r} / {self.refine_scales!r}")
        if self.stature_frames < 1:
            raise ValueError(f"stature_frames must be >= 1, got {self.stature_frames!r}")
        if self.window < 0 or self.window_trials < 1 or not all(0 < s < 1 for s in self.window_steps):
            raise ValueError(
                f"window must be >= 0, window_trials >= 1 and window_steps in (0, 1), got {self.window!r}, "
                f"{self.window_trials!r}, {self.window_steps!r}"
            )
        from .bodyfit import SEARCHES

        if self.window_search not in SEARCHES:
            raise ValueError(f"window_search must be one of {SEARCHES}, got {self.window_search!r}")
        if self.length_rounds < 0 or not (0 < self.length_bounds[0] <= 1.0 <= self.length_bounds[1]):
            raise ValueError(f"length_rounds must be >= 0 and length_bounds contain 1, got {self.length_bounds!r}")


class Hull(NamedTuple):
    """The visual hull of one frame and what it tells about the person (world mm)."""

    voxels: np.ndarray  # (N, 3) centres of the largest component's voxels
    voxel_mm: float
    floor: float  # lowest point along up (sole)
    height_mm: float  # extent along up (sole to top of head)
    root: np.ndarray  # (3,) pelvis (hip-joint midpoint) estimate
    facing: np.ndarray  # (3,) horizontal unit normal of the shoulder line (the sign is a hypothesis)
    elongation: float  # major / minor std of the chest cross-section (near 1: the facing is unreliable)


class Hypothesis(NamedTuple):
    name: str
    heading_deg: float  # gamma1 of the start pose, degrees
    first_fitness: float  # whole-body fitness after the first (widest) pass
    fitness: float  # best over its restarts after the narrower passes (NaN: not kept)


class Initialisation(NamedTuple):
    """What `initialise` found."""

    pose: np.ndarray  # (31,) the first frame's pose
    dims: BodyDims  # lengths from the hull's height, matched and fitted at the found pose (or given), radii calibrated
    fitness: float  # whole-body fitness of `pose` with `dims`
    hull: Hull
    hypotheses: tuple[Hypothesis, ...]
    chosen: str  # the winning hypothesis
    evaluations: int  # fitness evaluations of the searches (all hypotheses, restarts and passes)
    calibration: object  # apsojax.calibrate.Calibration or None
    lengths: object = None  # apsojax.calibrate.LengthCalibration of the last round, or None
    stature_mm: float = math.nan  # the stature the lengths started from (the tallest hull of the first frames)
    window: object = None  # apsojax.bodyfit.WindowFit of the lengths fitted over tracked frames, or None

    def info(self) -> dict:
        """A JSON-able summary (for a run's summary.json)."""
        return {
            "method": "visual hull + global HPSO search (apsojax.initialise)",
            "hull_height_mm": round(float(self.hull.height_mm), 1),
            "stature_mm": None if math.isnan(self.stature_mm) else round(float(self.stature_mm), 1),
            "voxel_mm": float(self.hull.voxel_mm),
            "hull_voxels": int(len(self.hull.voxels)),
            "root_mm": [round(float(v), 1) for v in self.hull.root],
            "chosen": self.chosen,
            "fitness": round(float(self.fitness), 5),
            "hypotheses": [
                {
                    "name": h.name,
                    "heading_deg": round(h.heading_deg, 1),
                    "first_pass_fitness": round(h.first_fitness, 5),
                    "fitness": None if math.isnan(h.fitness) else round(h.fitness, 5),
                }
                for h in self.hypotheses
            ],  # fmt: skip
            "evaluations": int(self.evaluations),
            "length_scales": None if self.lengths is None else {k: round(v, 3) for k, v in self.lengths.scales.items()},
            "window_scales": None if self.window is None else {k: round(v, 3) for k, v in self.window.scales.items()},
            "window_frames": None if self.window is None else int(self.window.frames),
        }


# ---------------------------------------------------------------------------------------------- visual hull


def rig_centre(cams: Cameras) -> np.ndarray:
    """The point nearest (least squares) to every camera's optical axis, world mm."""
    R = np.asarray(cams.R, np.float64)
    c = -np.einsum("cji,cj->ci", R, np.asarray(cams.t, np.float64))
    d = R[:, 2, :]  # optical axes in the world
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.lstsq(P.sum(0), np.einsum("cij,cj->i", P, c), rcond=None)[0]


@jax.jit
def _project_chunk(cams: Cameras, X):
    uv, valid = project(cams, X)
    depth = jnp.einsum("cij,pj->cpi", cams.R, X)[..., 2] + cams.t[:, None, 2]
    return uv, valid, depth


_CHUNK = 1 << 16


def _carve(cams: Cameras, dist: np.ndarray, X: np.ndarray, reach_mm: float, misses: int = 0) -> np.ndarray:
    """Voxels (centres ``X``) kept by every camera: their projection lies within ``reach_mm``'s projection
    of the silhouette (``dist``: per camera, pixels to the nearest silhouette pixel) in all cameras but at most
    ``misses``; outside an image: carved.
    Projection with the cameras' distortion (`apsojax.cameras.project`), in fixed-size chunks (one compile)."""
    C, H, W = dist.shape
    fx = np.asarray(cams.K, np.float64)[:, 0, 0]
    keep = np.empty(len(X), bool)
    for s in range(0, len(X), _CHUNK):
        x = X[s : s + _CHUNK]
        pad = np.zeros((_CHUNK, 3), np.float32)
        pad[: len(x)] = x
        uv, valid, depth = (np.asarray(a) for a in _project_chunk(cams, jnp.asarray(pad)))
        uv, valid, depth = uv[:, : len(x)], valid[:, : len(x)], depth[:, : len(x)]
        u, v = np.rint(uv[..., 0]), np.rint(uv[..., 1])
        inside = valid & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        ui, vi = np.where(inside, u, 0).astype(np.intp), np.where(inside, v, 0).astype(np.intp)
        d = dist[np.arange(C)[:, None], vi, ui]
        r = fx[:, None] * reach_mm / np.maximum(depth, 1.0) + 0.5
        keep[s : s + len(x)] = np.all(inside, axis=0) & (np.sum(d > r, axis=0) <= misses)
    return keep


def _filled(mask: np.ndarray) -> np.ndarray:
    """A binary mask with its holes (background not connected to the image border) filled."""
    pad = np.pad(mask.astype(np.uint8), 1)
    flood = pad.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    return (pad | (1 - flood))[1:-1, 1:-1] > 0


def _grid(lo: np.ndarray, hi: np.ndarray, step: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    n = np.maximum(np.ceil((hi - lo) / step).astype(int), 1)
    axes = [lo[i] + step * (np.arange(n[i]) + 0.5) for i in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return X.astype(np.float32), tuple(int(k) for k in n)


def _largest_component(keep: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    from scipy import ndimage  # a dependency of jax

    labels, n = ndimage.label(keep.reshape(shape), structure=np.ones((3, 3, 3), bool))
    if n == 0:
        return np.zeros(keep.shape, bool)
    sizes = np.bincount(labels.ravel())[1:]
    return (labels == 1 + int(np.argmax(sizes))).ravel()


def _plane_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def visual_hull(
    seq,
    frame: int = 0,
    *,
    voxel_mm: float = 20.0,
    coarse_factor: int = 5,
    observe_config=None,
    masks=None,
    misses: int | None = None,
) -> Hull:
    """The visual hull of ``frame``'s silhouettes (all cameras) and the stature, floor, root and facing read
    from it.

    A coarse grid (``voxel_mm × coarse_factor``) over the cube centred on the rig centre (`rig_centre`) with
    half-width the median camera distance is carved conservatively (a voxel stays when any part of it may
    project into every silhouette); the fine grid then covers the largest coarse component's box and keeps
    voxels whose centre projects inside every silhouette. ``masks`` ((C, H, W), nonzero = person) replace the
    sequence's silhouettes (`apsojax.observe.silhouettes`). ``misses``: how many cameras may see a kept voxel
    outside their silhouette (default: 1 with 4 or more cameras, else 0; see the NOTE in the code).
    """
    from .observe import ObserveConfig, silhouettes

    cams = seq.cameras
    if masks is None:
        masks = silhouettes(seq, frame, ObserveConfig() if observe_config is None else observe_config)
    masks = np.asarray(masks) > 0
    # NOTE: real silhouettes (median plates, clothes like the background) are full of holes and cracks, and one
    # hole in one view carves a hole through the hull (the Pose2Sim demo: its strict hull fell apart into
    # pieces of 0.4 m). For the hull only (not the fitness) each mask is closed with a disc of 2% of the image
    # height and its holes filled.
    k = max(3, int(round(0.02 * masks.shape[1])) | 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    masks = np.stack([_filled(cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, disc)) for m in masks])
    # NOTE: and a voxel may fall outside one silhouette when 4+ cameras see it (a k-of-n hull): on the demo the
    # dark shorts stay in the median plate in several views, and the strict hull lost everything below them
    # (height 0.96 m; 1.75 m with one miss allowed; the example's height is the same either way).
    misses = (1 if len(masks) >= 4 else 0) if misses is None else int(misses)
    dist = np.stack([cv2.distanceTransform(np.where(m, 0, 255).astype(np.uint8), cv2.DIST_L2, 3) for m in masks])
    up = np.asarray(seq.up, np.float64)
    centre = rig_centre(cams)
    centres = -np.einsum("cji,cj->ci", np.asarray(cams.R, np.float64), np.asarray(cams.t, np.float64))
    half = float(np.median(np.linalg.norm(centres - centre, axis=1)))
    coarse = voxel_mm * coarse_factor
    X, shape = _grid(centre - half, centre + half, coarse)
    keep = _largest_component(_carve(cams, dist, X, coarse * math.sqrt(3) / 2, misses), shape)
    if not keep.any():
        raise ValueError(f"{seq.path}: frame {frame}: the silhouettes have no common volume (visual hull empty)")
    lo, hi = X[keep].min(0) - coarse, X[keep].max(0) + coarse
    X, shape = _grid(lo, hi, voxel_mm)
    # the strict hull (no misses) where it is whole (>= 90% of the k-of-n hull's height): tighter, so its
    # cross-sections give a better root and facing (the example's chest section: elongation 1.16 strict, 1.09
    # with one miss, whose facing was 50° off)
    V = None
    for m in sorted({0, misses}):
        keep = _largest_component(_carve(cams, dist, X, 0.0, m), shape)
        if keep.sum() >= 10:
            W = X[keep].astype(np.float64)
            if V is None or np.ptp(W @ up) > 1.0 / 0.9 * np.ptp(V @ up):
                V = W
    if V is None:
        raise ValueError(f"{seq.path}: frame {frame}: the visual hull at {voxel_mm:g} mm voxels is (almost) empty")
    h = V @ up
    floor, top = float(h.min() - voxel_mm / 2), float(h.max() + voxel_mm / 2)
    H = top - floor
    e1, e2 = _plane_basis(up)

    def slab(a, b):
        s = V[(h >= floor + a * H) & (h <= floor + b * H)]
        return s if len(s) >= 3 else V

    hips = slab(WINTER["hip"] - 0.08, WINTER["hip"] + 0.08)
    root = hips.mean(0)
    root = root - (root @ up) * up + (floor + WINTER["hip"] * H) * up
    chest = slab(0.62, 0.80)
    q = np.stack([chest @ e1, chest @ e2], -1)
    evals, evecs = np.linalg.eigh(np.cov((q - q.mean(0)).T))
    axis = evecs[0, 1] * e1 + evecs[1, 1] * e2  # the major axis: the shoulder line
    facing = np.cross(up, axis)
    elong = float(math.sqrt(max(evals[1], 1e-9) / max(evals[0], 1e-9)))
    return Hull(V.astype(np.float32), float(voxel_mm), floor, H, root, facing / np.linalg.norm(facing), elong)


# ---------------------------------------------------------------------------------------------- body size


# NOTE: the proportions `dims_from_height` uses. Winter's fractions (above) are anatomical joint centres; the ground
# truth of every sequence rendered here is the CMU skeleton's joints (`apsojax.mocap.joints15`), whose hip joints
# sit higher and whose shoulders sit above the base of the neck: on the example, Winter's fractions at the true
# stature gave a torso 27% too long, thighs 10% and forearms 20% too short and a shoulder drop of +15° against
# −14°, which put the self-initialised pelvis 73 mm and the shoulders 75-90 mm off (issue #10 item 3's diagnosis,
# experiments/RESULTS.md). CMU: the median over frames of each bundled clip's `BodyDims.from_joints` lengths as
# fractions of `BodyDims.height`, one value per subject (02, 07, 09, 135: clips of one subject averaged first),
# then the mean over the four subjects; leaving one subject out, the others' mean is within 14% of its lengths
# (most within 8%) and 8° of its drop (experiments/RESULTS.md, "Self-initialisation (issue 10)").
PROPORTIONS = {
    "cmu": {"torso": 0.2118, "neck_head": 0.1492, "clavicle": 0.1257, "upper_arm": 0.1889, "forearm": 0.1209,
            "hip_half_width": 0.0606, "thigh": 0.2627, "shin": 0.2674, "shoulder_drop": -19.6},
    "winter": {"upper_arm": WINTER["upper_arm"], "forearm": WINTER["forearm"], "thigh": WINTER["hip"] - WINTER["knee"],
               "shin": WINTER["knee"] - WINTER["ankle"]},
}  # fmt: skip
"""Lengths as fractions of the stature (``shoulder_drop`` in degrees) of `dims_from_height`'s two choices; a
length not given is the default body's scaled by stature."""


def dims_from_height(height_mm: float, proportions: str = "cmu") -> BodyDims:
    """Body dimensions of a person of stature ``height_mm`` (sole to top of head, `BodyDims.height`).

    ``proportions``: ``"cmu"`` (default: the bundled CMU mocap skeletons' joint distances, see the NOTE above
    `PROPORTIONS`) or ``"winter"`` (thigh, shank, upper arm and forearm from Winter (2009), Fig. 4.1: 0.245, 0.246,
    0.186, 0.146 H). Torso, neck + head and head radius then share what remains above the hips in their ratios
    (the table's or the default body's), so that ``BodyDims.height`` is ``height_mm``; what the table does not
    give (hand, foot, and with Winter's the widths and the shoulder drop) and every radius is the default scaled
    by ``height_mm / BodyDims().height``.
    """
    H = float(height_mm)
    if not (math.isfinite(H) and 800.0 <= H <= 2500.0):
        raise ValueError(f"a stature of {H:.0f} mm is not a person's (800..2500 mm); is the visual hull right?")
    if proportions not in PROPORTIONS:
        raise ValueError(f"proportions must be one of {sorted(PROPORTIONS)}, got {proportions!r}")
    table = PROPORTIONS[proportions]
    ref = BodyDims()
    f = H / ref.height
    L = {k: (v if k == "shoulder_drop" else v * f) for k, v in ref.lengths.items()}
    for k, v in table.items():
        L[k] = v if k == "shoulder_drop" else v * H
    rest = H - 80.0 - L["thigh"] - L["shin"]  # BodyDims.height's 80 mm ankle height
    parts = ("torso", "neck_head", "head_radius")
    share = {k: table[k] * H if k in table else L[k] for k in parts}
    total = sum(share.values())
    for k in parts:
        L[k] = rest * share[k] / total
    return BodyDims(L, {k: (a * f, b * f) for k, (a, b) in ref.radii.items()})


def posed_extent(dims: BodyDims, pose, up) -> float:
    """The extent along ``up`` (mm) of the body ``dims`` in ``pose``: over its cones' end discs (a disc of radius r
    around an axis at angle θ to ``up`` reaches r sin θ above and below its centre)."""
    from .body import segment_axes

    body = Body.create(dims, up=up)
    up = np.asarray(up, np.float64)
    a, b = (np.asarray(x, np.float64) for x in segment_axes(body, pose))
    d = b - a
    sin = np.sqrt(np.clip(1.0 - ((d @ up) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)) ** 2, 0.0, 1.0))
    r = np.asarray(body.seg_radii, np.float64) * sin[:, None]
    ha, hb = a @ up, b @ up
    return float(max((ha + r[:, 0]).max(), (hb + r[:, 1]).max()) - min((ha - r[:, 0]).min(), (hb - r[:, 1]).min()))


def match_stature(dims: BodyDims, pose, height_mm: float, up, limits=(0.9, 1.15)) -> tuple[BodyDims, np.ndarray, float]:
    """``dims`` scaled (every length and radius, within ``limits``) so that the body in ``pose`` is as tall as
    ``height_mm`` (the hull's extent), and ``pose`` with its root moved so that the lower ankle stays put.

    # NOTE: the hull's height is the extent of the person in the frame's pose, not the stature: a walker in
    # mid-stride is ~3% shorter (the example: hull 1520 mm, `BodyDims.height` of the truth 1565 mm), so
    # `dims_from_height(hull height)` is too small by that much; at the searched pose the extents compare
    # like with like (the extent is linear in a uniform scale, so one step is exact). Returns the factor too.
    """
    up = np.asarray(up, np.float64)
    f = float(np.clip(height_mm / max(posed_extent(dims, pose, up), 1.0), *limits))
    L = {k: (v if k == "shoulder_drop" else v * f) for k, v in dims.lengths.items()}
    out = BodyDims(L, {k: (a * f, b * f) for k, (a, b) in dims.radii.items()})
    ankles = lambda d: (np.asarray(joint_positions(Body.create(d, up=up), pose))[[11, 14]] @ up).min()  # noqa: E731
    moved = np.array(pose, np.float32, copy=True)
    moved[:3] -= (ankles(out) - ankles(dims)) * up
    return out, moved, f


# ---------------------------------------------------------------------------------------------- search


def _heading(facing: np.ndarray, up) -> float:
    """gamma1 (radians) that turns the model's forward (x) onto the world direction ``facing``."""
    fm = _up_rotation(np.asarray(up, np.float64)).T @ np.asarray(facing, np.float64)
    return float(math.atan2(fm[1], fm[0]))


def hypotheses(hull: Hull, dims: BodyDims, up, n_headings: int = 4, leg_phases: bool = True):
    """Start poses: the neutral pose at the hull's root, turned to ``n_headings`` headings evenly spaced from the
    hull's facing estimate, each with the left leg 20° forward and the right 20° back and (``leg_phases``) the
    other way round: a greedy leg-by-leg search that starts with the legs together may cross them; elbows 45°
    and knees 20° flexed (see the NOTE in the code). Returns their names and (n, 31) poses."""
    up = np.asarray(up, np.float64)
    root = hull.root - (hull.root @ up) * up + (hull.floor + 80.0 + dims.lengths["shin"] + dims.lengths["thigh"]) * up
    g0 = _heading(hull.facing, up)
    names, poses = [], []
    for k in range(n_headings):
        off = 360.0 * k / n_headings
        g = (g0 + math.radians(off) + math.pi) % (2 * math.pi) - math.pi
        for sign, legs in ((1.0, "left leg forward"), (-1.0, "right leg forward"))[: 2 if leg_phases else 1]:
            p = np.zeros(N_DOF, np.float32)
            p[0:3] = root
            p[DOF_INDEX["gamma1"]] = g
            p[DOF_INDEX["beta10"]], p[DOF_INDEX["beta12"]] = np.deg2rad([-20.0 * sign, 20.0 * sign])
            # NOTE: elbows and knees start half-way into their boxes (elbows 45° flexed, knees 20°): from straight
            # limbs the ±80° elbow box reached 80° flexion at most (the joint limit clips the other half), and
            # the jog's and the punch's bent arms (90-110°) ended with the forearms the wrong way (wrists
            # 250-270 mm off, experiments/RESULTS.md "Self-initialisation (issue 10)"); hanging arms stay inside.
            p[DOF_INDEX["beta5"]] = p[DOF_INDEX["beta8"]] = np.deg2rad(-45.0)
            p[DOF_INDEX["beta11"]] = p[DOF_INDEX["beta13"]] = np.deg2rad(20.0)
            names.append(f"facing {off:+.0f} deg, {legs}" if leg_phases else f"facing {off:+.0f} deg")
            poses.append(p)
    return names, np.stack(poses)


# NOTE: the global search's hierarchy. Table 2 searches an upper arm (α³ β³ α⁴ β⁴) before its forearm and scores
# it without the forearm: from a hanging start with wide boxes the swarm then lays the upper arm over the head,
# which covers head pixels, and the forearm step can only bend the elbow up there (measured on the example's
# first frame from the true trunk: both arms overhead, wrists 540-610 mm off). Here each limb is one step that
# places and scores the whole limb. Boxes are wide (at range_scale 1, A = 2): ±300 mm, ±60° heading (the
# heading hypotheses are 90° apart), ±90-100° at the shoulders and hips.
_TRUNK = ("pelvis", "torso", "lclavicle", "rclavicle", "neck", "head", "lupperarm", "rupperarm")
GLOBAL_STEPS = (
    Step("position", ("rx", "ry", "rz"), _TRUNK, (300.0, 300.0, 150.0)),
    Step("orientation", ("alpha1", "beta1", "gamma1"), (), (25.0, 25.0, 60.0)),
    Step("torso", ("beta2", "gamma2"), (), (35.0, 45.0)),
    Step("left arm", ("alpha3", "beta3", "alpha4", "beta4", "gamma4", "beta5"), ("llowerarm", "lhand"),
         (15.0, 15.0, 90.0, 100.0, 60.0, 80.0)),
    Step("right arm", ("alpha6", "beta6", "alpha7", "beta7", "gamma7", "beta8"), ("rlowerarm", "rhand"),
         (15.0, 15.0, 90.0, 100.0, 60.0, 80.0)),
    Step("head", ("alpha9", "beta9", "gamma9"), (), (30.0, 30.0, 50.0)),
    Step("left leg", ("alpha10", "beta10", "gamma10", "beta11"), ("lupperleg", "llowerleg", "lfoot"),
         (30.0, 60.0, 40.0, 75.0)),
    Step("right leg", ("alpha12", "beta12", "gamma12", "beta13"), ("rupperleg", "rlowerleg", "rfoot"),
         (30.0, 60.0, 40.0, 75.0)),
)  # fmt: skip


# NOTE: the global search's joint limits. With wide boxes the swarm also finds a spurious optimum with an arm
# straight up and the elbow folded (β⁴ ≈ −180°, β⁵ ≈ −150°): the folded arm hides in the head's silhouette and,
# at a trunk still slightly off, scores better than the true hanging arm (measured on the example: 0.632 vs
# 0.646); with flexion limited the right arm went overhead sideways instead (α⁷ towards −170°). The global search
# therefore keeps shoulder flexion within [−120°, 60°] and abduction within 120° (arms forward or sideways up to
# 30° above horizontal): a subject who starts with an arm overhead is not found.
_GLOBAL_LIMITS_DEG = {
    "beta4": (-120.0, 60.0),
    "beta7": (-120.0, 60.0),
    "alpha4": (-30.0, 120.0),
    "alpha7": (-120.0, 30.0),
}


# NOTE: the variants. Split by cause on five renders (experiments/RESULTS.md §13), the self-initialised frame 0's
# error was mostly the pose, not the lengths (the truth's IK with the estimated lengths: 10-28 mm), and where it
# was the pose the truth's IK scored clearly better than the found pose on three of five (a search failure, not
# an ambiguity of the fitness): a torso twisted 69° the wrong way with both arms following it (kick), an upper
# arm twisted 67° with the forearm the wrong way (jog), the hips twisted 50° to make up for a heading 19° off
# (walk07), a clavicle raised (punch). The greedy hierarchy places a limb against the trunk as it is then and
# cannot leave such a basin with a narrow box; a restart from the same pose falls back into it. So the narrow
# passes also start from the winner changed where those failures sit, one part per variant, and the
# best-scoring result wins (the winner itself is one start).
VARIANT_TWIST_DEG = 50.0
"""How far `variants` turns the torso (γ²) and each upper arm (γ⁴, γ⁷) from the winner, degrees."""
VARIANT_HEADING_DEG = 20.0
"""How far `variants` turns the heading (γ¹) either side, degrees."""


def variants(pose) -> tuple[list[str], np.ndarray]:
    """The start poses of the polish: ``pose`` itself; the torso twisted ±`VARIANT_TWIST_DEG` (γ²); each upper
    arm twisted ±`VARIANT_TWIST_DEG` (γ⁴ / γ⁷) with the elbow bent 100°; the legs swapped (the left leg's
    angles on the right, abduction and twist mirrored); the hips' twists (γ¹⁰, γ¹²) zeroed, at the heading
    found and ±`VARIANT_HEADING_DEG`; the clavicles at rest (α³ β³ α⁶ β⁶ zero). Clipped to `global_limits`.
    Returns names and (n, 31)."""
    lim = global_limits()
    p0 = np.asarray(pose, np.float32)
    t = math.radians(VARIANT_TWIST_DEG)
    names, out = ["as found"], [p0.copy()]

    def add(name, changes):
        p = p0.copy()
        for k, v in changes.items():
            p[DOF_INDEX[k]] = v
        names.append(name)
        out.append(p)

    for sign in (1.0, -1.0):
        add(f"torso twist {sign * VARIANT_TWIST_DEG:+.0f} deg", {"gamma2": p0[DOF_INDEX["gamma2"]] + sign * t})
    for side, g, e in (("left", "gamma4", "beta5"), ("right", "gamma7", "beta8")):
        for sign in (1.0, -1.0):
            add(f"{side} upper arm twist {sign * VARIANT_TWIST_DEG:+.0f} deg, elbow bent",
                {g: p0[DOF_INDEX[g]] + sign * t, e: math.radians(-100.0)})  # fmt: skip
    legs = {}
    for (ha, ka), (hb, kb) in (((10, 11), (12, 13)), ((12, 13), (10, 11))):
        for dof, mirror in (("alpha", -1.0), ("beta", 1.0), ("gamma", -1.0)):
            legs[f"{dof}{ha}"] = mirror * p0[DOF_INDEX[f"{dof}{hb}"]]
        legs[f"beta{ka}"] = p0[DOF_INDEX[f"beta{kb}"]]
    add("legs swapped", legs)
    # a heading a little off is made up for with the legs twisted (walk07: 19° off, hip twists 50° and -20°
    # against the truth's -7° and 15°, the knees bending sideways); hence the twists zeroed, at the heading
    # found and VARIANT_HEADING_DEG either side
    # and the clavicles at rest: the search raises one 20-30° where the truth's are within 10° (kick: the left
    # shoulder 130 mm off at α³ 24°)
    add("clavicles at rest", {"alpha3": 0.0, "beta3": 0.0, "alpha6": 0.0, "beta6": 0.0})
    flat = {"gamma10": 0.0, "gamma12": 0.0}
    add("leg twists zeroed", flat)
    h = math.radians(VARIANT_HEADING_DEG)
    for sign in (1.0, -1.0):
        add(f"heading {sign * VARIANT_HEADING_DEG:+.0f} deg, leg twists zeroed",
            flat | {"gamma1": p0[DOF_INDEX["gamma1"]] + sign * h})  # fmt: skip
    P = np.stack(out)
    P[:, 3:] = np.clip(P[:, 3:], lim[3:, 0], lim[3:, 1])
    return names, P.astype(np.float32)


def global_limits() -> np.ndarray:
    """The joint limits of the global search (`body.default_limits` narrowed as the NOTE above says)."""
    from .body import default_limits

    lim = default_limits()
    for k, (a, b) in _GLOBAL_LIMITS_DEG.items():
        lim[DOF_INDEX[k]] = np.deg2rad([a, b])
    return lim


def _searcher(cameras, dims, up, tracking):
    """A frame program over `GLOBAL_STEPS` for ``dims``, and a function running it."""
    from .driver import frame_program
    from .fitness import make_model
    from .track import Problem, TrackerParams

    body = Body.create(dims, up=up, limits=global_limits())
    model = make_model(body, tracking.fitness)
    # NOTE: every step of the global search scores the whole body (the paper's scoring), whatever the tracker's:
    # with "placed" scoring a limb step ignores the limbs not yet placed and, from a start far off, the arms
    # ended wrong (example, frame 0: 130.7 mm mean error "placed", 53.6 mm "whole", same 351,378 evaluations)
    hier = Hierarchy.build(GLOBAL_STEPS, "whole")

    def run(obs, states, scale):
        # no motion prior: a global search is not a frame-to-frame move from its start
        params = TrackerParams.create(n_steps=hier.n_steps, range_scale=scale, motion_prior=0.0)
        return frame_program(Problem(model, cameras, obs, hier), params, states, tracking)

    return body, hier, run


def global_search(
    cameras: Cameras,
    obs,
    dims: BodyDims,
    starts,
    *,
    up=(0.0, 0.0, 1.0),
    scales=(1.0, 0.5, 0.25),
    restarts: int = 1,
    particles: int = 40,
    tracking=None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Search the pose of one frame from each start pose: ``restarts`` trials per start, one pass of
    `GLOBAL_STEPS` per entry of ``scales`` (their boxes times it, HPSO inertia A = 2), all trials batched in one
    compiled call per pass (the tracker's frame program, `apsojax.driver.frame_program`).

    Returns the final poses (starts, restarts, 31), their whole-body fitness (starts, restarts) and the number
    of fitness evaluations.
    """
    from .adaptive import TOP_LEVEL
    from .track import Memory, TrackerConfig, TrackState

    tracking = TrackerConfig() if tracking is None else tracking
    # NOTE: the keypoints' pose start (`TrackerConfig.keypoint_pose`, apsojax.keypose) is off in the global
    # search: it would pull every heading hypothesis onto one pose, and the keypoints' pose is already a start
    # of its own (`keypoint_seed`). The trunk search (`TrackerConfig.trunk_refine`) is off too: the
    # self-initialisation's cost and results (RESULTS §13) were measured without it, and its polish
    # (`variants`) already moves the trunk with whole-body hypotheses.
    tracking = dataclasses.replace(
        tracking, method="hpso", n_particles=int(particles), keypoint_pose=False, trunk_refine="none"
    )
    starts = np.asarray(starts, np.float32).reshape(-1, N_DOF)
    S, R = len(starts), int(restarts)
    _, hier, run = _searcher(cameras, dims, up, tracking)
    pose0 = jnp.asarray(np.repeat(starts, R, axis=0))
    key = jax.random.key(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(S * R))
    n = S * R
    states = TrackState(
        pose0,
        pose0,
        jnp.full((n, hier.n_steps), TOP_LEVEL, jnp.int32),
        keys,
        jnp.zeros((n,), jnp.int32),
        jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), Memory.zeros(hier.n_steps)),
    )
    evals = 0
    rec = None
    for s in scales:
        states, rec = run(obs, states, float(s))
        evals += int(np.sum(np.asarray(rec.evaluations)))
    poses = np.asarray(states.pose).reshape(S, R, N_DOF)
    fit = np.asarray(rec.fitness).reshape(S, R)
    return poses, fit, evals


DEFAULT_CONFIG = InitConfig()
"""What `initialise` (and so ``apsojax track`` without ground truth) uses when no config is given."""


def initialise(
    seq,
    frame: int = 0,
    *,
    config: InitConfig | None = None,
    tracking=None,
    observe_config=None,
    dims: BodyDims | None = None,
    keypoints=None,
    keypoint_lengths: bool = True,
    progress=None,
) -> Initialisation:
    """The pose and body of ``frame`` of ``seq`` from its images alone (see the module docstring).

    **Arguments:**
    - `config`: `InitConfig` (voxel size, particles, passes, hypotheses); default `DEFAULT_CONFIG`.
    - `tracking`: the `TrackerConfig` whose fitness and hierarchy the search uses (default: the default one).
    - `dims`: a known body (its lengths are kept; its radii are not re-calibrated); default: from the hull.
    - `keypoints`: an optional folder of OpenPose JSON files per camera (``DIR/<camera>/*.json``) or an array
      (C, K, 3) of one frame's BODY_25(B) keypoints (x, y, confidence): their triangulation seeds one more
      hypothesis (`keypoint_seed`); a folder's keypoints also enter the search's fitness (its keypoint term) and,
      with `keypoint_lengths`, give the body lengths (`dims_from_keypoints` over the first 30 frames).
    - `progress`: a callable taking one line of text (e.g. ``print``), or None.
    """
    from .calibrate import calibrate_lengths, calibrate_radii
    from .fitness import swarm_fitness
    from .observe import ObserveConfig, frame_observations
    from .track import TrackerConfig

    say = progress or (lambda _msg: None)
    config = DEFAULT_CONFIG if config is None else config
    tracking = TrackerConfig() if tracking is None else tracking
    oc = ObserveConfig() if observe_config is None else observe_config
    track = None
    if isinstance(keypoints, (str, Path)):
        track = sequence_keypoints(seq, keypoints, range(frame, min(frame + 30, seq.n_frames)))
    obs = frame_observations(
        seq, frame, oc, tracking.fitness.coverage_points, keypoints=None if track is None else track[0]
    )
    hull = visual_hull(seq, frame, voxel_mm=config.voxel_mm, coarse_factor=config.coarse_factor, observe_config=oc)
    given = dims is not None
    stature = hull.height_mm
    if not given and config.stature_frames > 1:
        # NOTE: one frame's hull is the person's extent in that frame's pose, shorter than the stature by how far
        # the pose is from upright: kick_left's frame 0 (a leg raised, the trunk leaning) measured 1440 mm for a
        # 1600 mm skeleton, and every length from it came out 5-15% short. The tallest hull of a few frames
        # spread over the first `stature_frames` is nearer the upright stature (the stature match below still
        # scales the body to the first frame's hull at the found pose); at most 10% above the first frame's, so
        # that one frame whose silhouettes took in something else cannot make a giant.
        step = max(1, config.stature_frames // 4)
        hull_of = dict(voxel_mm=config.voxel_mm, coarse_factor=config.coarse_factor, observe_config=oc)
        for f in range(frame + step, min(frame + config.stature_frames, seq.n_frames), step):
            try:
                stature = max(stature, visual_hull(seq, f, **hull_of).height_mm)
            except ValueError:  # an unreadable or empty frame further on: the first frame's hull is enough
                continue
        stature = min(stature, 1.1 * hull.height_mm)
    dims = dims_from_height(stature) if dims is None else dims
    measured = False  # lengths measured from triangulated keypoints
    if not given and track is not None and keypoint_lengths:
        kd, n_good = dims_from_keypoints(seq.cameras, track, dims)
        if kd is not None:
            dims, measured = kd, True
        say(f"body lengths from the keypoints of {n_good} of {len(track)} frames" if kd is not None else
            f"body lengths from the stature: only {n_good} of {len(track)} frames triangulate every joint")  # fmt: skip
    say(
        f"visual hull: {len(hull.voxels)} voxels of {config.voxel_mm:g} mm, height {hull.height_mm:.0f} mm "
        f"(the tallest of the first {config.stature_frames} frames: {stature:.0f} mm), "
        f"root ({', '.join(f'{v:.0f}' for v in hull.root)}) mm"
    )
    names, starts = hypotheses(hull, dims, seq.up, config.headings, config.leg_phases)
    if keypoints is not None:
        seed_pose = keypoint_seed(seq, keypoints, frame, dims)
        if seed_pose is not None:
            names.append("keypoints")
            starts = np.concatenate([starts, seed_pose[None]])
    common = dict(up=seq.up, particles=config.particles, tracking=tracking)
    obs1 = jax.tree.map(lambda a: a[None], obs)
    fcal = dataclasses.replace(tracking.fitness, silhouette="symmetric")

    def calibrated(d, pose):
        # NOTE: the radii are calibrated after every stage, at its best pose: the height-scaled default radii
        # are far thinner than a real (or rendered) person, and with them the fitness barely tells poses
        # apart (example, frame 0: 0.81 at the true pose with the default radii, 0.62 with calibrated ones).
        if given:
            return d, None
        cal = calibrate_radii(d, seq.cameras, obs1, jnp.asarray(pose)[None], up=seq.up, config=fcal)
        return cal.dims, cal

    # stage 1: every hypothesis, one wide pass; then the radii at the best; stage 2: the best `keep`, the
    # narrower passes with restarts; the radii again; a last narrow pass from the winner
    p1, f1, evals = global_search(
        seq.cameras, obs, dims, starts, scales=config.range_scales[:1], seed=config.seed, **common
    )
    order = np.argsort(f1[:, 0])[: config.keep]
    dims, cal = calibrated(dims, p1[order[0], 0])
    p2, f2, e2 = global_search(
        seq.cameras, obs, dims, p1[order, 0], scales=config.range_scales[1:] or config.range_scales[-1:],
        restarts=config.restarts, seed=config.seed + 1, **common
    )  # fmt: skip
    evals += e2
    fit = np.full(len(starts), np.nan)
    fit[order] = f2.min(1)
    hyps = tuple(Hypothesis(n, math.degrees(float(s[DOF_INDEX["gamma1"]])), float(f1[i, 0]), float(fit[i]))
                 for i, (n, s) in enumerate(zip(names, starts)))  # fmt: skip
    h, r = np.unravel_index(int(np.argmin(f2)), f2.shape)
    pose, h = p2[h, r], int(order[h])
    searched = lambda f: f"{f:.4f}" if math.isfinite(f) else "not kept"  # noqa: E731 (dropped after the first pass)
    table = ", ".join(f"{x.name}: {x.first_fitness:.4f} / {searched(x.fitness)}" for x in hyps)
    say(f"hypotheses (fitness after the first pass / after the search; lower is better): {table}; best: {names[h]}")
    from .fitness import make_model

    def score(d, poses):
        model = make_model(Body.create(d, up=seq.up), tracking.fitness)
        poses = jnp.asarray(np.asarray(poses, np.float32).reshape(-1, N_DOF))
        return np.asarray(swarm_fitness(model, seq.cameras, obs, poses, None, tracking.fitness))

    def search_from(pose, dims, scales, restarts, seed, what):
        """Passes ``scales`` from ``pose`` (and, with ``config.variants``, its `variants`); the best-scoring of
        those results and ``pose`` itself."""
        vnames, starts = variants(pose) if config.variants else (["as found"], np.asarray(pose)[None])
        p, _, e = global_search(seq.cameras, obs, dims, starts, scales=scales, restarts=restarts, seed=seed, **common)
        cands = np.concatenate([np.asarray(pose, np.float32)[None], p.reshape(-1, N_DOF)])
        f = score(dims, cands)
        i = int(np.argmin(f))
        which = "the start itself" if i == 0 else vnames[(i - 1) // p.shape[1]]
        if config.variants:
            say(f"{what}: {len(starts)} starts x {p.shape[1]}, fitness {f[0]:.4f} -> {f[i]:.4f} (from {which})")
        return cands[i], e, i > p.shape[1]  # whether a variant (not the start itself or its own search) won

    if config.polish_scales:
        pose, e, _ = search_from(pose, dims, config.polish_scales, 1, config.seed + 5, "polish")
        evals += e
    dims, cal = calibrated(dims, pose) if not given else (dims, None)

    def refine(pose, dims, k):
        # NOTE: with variants, each start is searched once (not `restarts` times: the variants are the restarts),
        # and a round won by a variant is followed by one more round from it (at most `polish_rounds`)
        if not config.refine_scales:
            return pose, 0
        if not config.variants:
            return search_from(pose, dims, config.refine_scales, config.restarts, config.seed + 2 + k, "refinement")[:2]
        total = 0
        for j in range(config.polish_rounds):
            pose, e, moved = search_from(pose, dims, config.refine_scales, 1, config.seed + 2 + k + 7 * j, "refinement")
            total += e
            if not moved:
                break
        return pose, total

    # NOTE: the lengths (from the stature and fixed proportions, `dims_from_height`) are fitted to the images
    # at the winner, the joint angles held and the lower foot kept on its spot, then the radii and the pose
    # again; frame 0 alone (no other frame has a pose yet).
    # NOTE (lead, merging init11 and kp11): lengths measured from keypoints are kept as they are, with no stature
    # match and no silhouette fit: triangulated joints measure a length directly, while the silhouettes barely
    # tell lengths apart (RESULTS §11: the truth with its own lengths and the found pose with the stature's
    # scored the same on the example), and on real video the silhouettes are the weaker cue.
    lcal = None
    rounds = 0 if given or measured else config.length_rounds
    for k in range(max(rounds, 1)):
        if k == 0 and rounds:
            dims, pose, f = match_stature(dims, pose, hull.height_mm, seq.up)
            say(f"body scaled by {f:.3f}: as tall as the hull in the found pose")
        if k < rounds:
            lcal = calibrate_lengths(
                dims, seq.cameras, obs1, jnp.asarray(pose)[None], up=seq.up, bounds=config.length_bounds,
                config=fcal, seed=config.seed + 10 + k,
            )  # fmt: skip
            dims, pose = lcal.dims, lcal.poses[0]
            dims, cal = calibrated(dims, pose)
            scales = ", ".join(f"{g} {v:.2f}" for g, v in lcal.scales.items())
            say(f"lengths calibrated ({scales}; shoulder drop {lcal.shoulder_drop:.0f} deg)")
        pose, e3 = refine(pose, dims, k)
        evals += e3
    # NOTE: one frame barely tells lengths apart (see `apsojax.bodyfit`); a few tracked frames do, where the
    # lengths came from the stature (not from keypoints, which measure them, nor given)
    wfit = None
    if config.window > 1 and not given and not measured:
        from .bodyfit import fit_lengths_tracked

        wfit = fit_lengths_tracked(
            seq, dims, pose, start=frame, frames=config.window, trials=config.window_trials,
            steps=config.window_steps, bounds=config.length_bounds, search=config.window_search, tracking=tracking,
            observe_config=oc, seed=config.seed + 20, progress=say,
        )  # fmt: skip
        evals += wfit.evaluations
        if not wfit.frames:  # too short a sequence after `frame`: nothing was fitted
            wfit = None
        elif any(s != 1.0 for s in wfit.scales.values()):
            # the first pose was found for the old lengths: the radii and a narrow pass again with the new ones
            dims, pose = wfit.dims, wfit.pose
            dims, cal = calibrated(dims, pose)
            pose, e4 = refine(pose, dims, 5)
            evals += e4
    f_final = float(score(dims, pose)[0])
    stature = math.nan if given else stature
    return Initialisation(
        np.asarray(pose, np.float32), dims, f_final, hull, hyps, names[h], evals, cal, lcal, stature, wfit
    )


# ---------------------------------------------------------------------------------------------- keypoints

# BODY_25 and BODY_25B indices of the joints used here (OpenPose's output/keypoints docs).
_KP = {
    "BODY_25": {"neck": 1, "rshoulder": 2, "relbow": 3, "rwrist": 4, "lshoulder": 5, "lelbow": 6, "lwrist": 7,
                "midhip": 8, "rhip": 9, "rknee": 10, "rankle": 11, "lhip": 12, "lknee": 13, "lankle": 14},
    "BODY_25B": {"lshoulder": 5, "rshoulder": 6, "lelbow": 7, "relbow": 8, "lwrist": 9, "rwrist": 10,
                 "lhip": 11, "rhip": 12, "lknee": 13, "rknee": 14, "lankle": 15, "rankle": 16, "neck": 17},
}  # fmt: skip


def read_openpose(folder, cameras, frame: int = 0) -> np.ndarray:
    """One frame's OpenPose keypoints from ``folder/<camera>/`` (the ``frame``-th JSON file in name order):
    (C, people, 25, 3) with NaN-padded people (x, y, confidence; confidence 0 where not detected)."""
    folder = Path(folder)
    per_cam = []
    for cam in cameras:
        d = folder / cam
        files = sorted(d.glob("*.json")) if d.is_dir() else []
        if frame >= len(files):
            raise ValueError(f"{d}: no OpenPose JSON file for frame {frame} ({len(files)} files)")
        try:
            people = json.loads(files[frame].read_text())["people"]
            kps = [np.asarray(p["pose_keypoints_2d"], np.float64).reshape(-1, 3) for p in people]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{files[frame]}: not an OpenPose keypoint file ({e})") from e
        if any(not np.all(np.isfinite(k)) for k in kps):
            raise ValueError(f"{files[frame]}: keypoints with NaN or infinite values (OpenPose writes 0 for unknown)")
        per_cam.append(kps)
    P = max((len(k) for k in per_cam), default=0)
    K = max((k.shape[0] for ks in per_cam for k in ks), default=25)
    out = np.zeros((len(per_cam), max(P, 1), K, 3))
    for c, ks in enumerate(per_cam):
        for p, k in enumerate(ks):
            out[c, p, : len(k)] = k
    return out


def _triangulate(cams: Cameras, uv: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """DLT of (C, K, 2) pixels seen where ``ok`` (C, K) → (K, 3), NaN with fewer than 2 views."""
    K_, dist = np.asarray(cams.K, np.float64), np.asarray(cams.dist, np.float64)
    P = np.concatenate([np.asarray(cams.R, np.float64), np.asarray(cams.t, np.float64)[:, :, None]], 2)
    xn = np.stack([cv2.undistortPoints(uv[c].reshape(-1, 1, 2), K_[c], dist[c]).reshape(-1, 2) for c in range(len(P))])
    X = np.full((uv.shape[1], 3), np.nan)
    for j in range(uv.shape[1]):
        rows = [
            r
            for c in np.flatnonzero(ok[:, j])
            for r in (xn[c, j, 0] * P[c, 2] - P[c, 0], xn[c, j, 1] * P[c, 2] - P[c, 1])
        ]
        if len(rows) >= 4:
            A = np.stack(rows)
            v = np.linalg.svd(A / np.linalg.norm(A[:, :3], axis=1, keepdims=True))[2][-1]
            if abs(v[3]) > 1e-12:
                X[j] = v[:3] / v[3]
    return X


def keypoint_seed(seq, keypoints, frame: int, dims: BodyDims, min_confidence: float = 0.3):
    """A start pose from 2D keypoints: per camera the person whose keypoints agree best with the other views
    (most joints triangulated with small reprojection error), triangulated (DLT), then fitted by IK to the
    joints it gives (`apsojax.ik.fit_pose`, the missing ones filled from the others). None when fewer than
    the hips and shoulders are found."""
    from .ik import fit_pose
    from .joints import JOINT_NAMES

    if isinstance(keypoints, (str, Path)):
        kp = _to_sequence_pixels(seq, read_openpose(keypoints, seq.camera_names, frame + _file_offset(seq)))
    else:
        kp = keypoints
    kp = np.asarray(kp, np.float64)
    if kp.ndim == 3:
        kp = kp[:, None]
    fmt = "BODY_25B" if kp.shape[2] >= 25 and _looks_25b(kp) else "BODY_25"
    idx = _KP[fmt]
    cams = seq.cameras
    choice = _choose_people(cams, kp, idx, min_confidence)
    X = _joints3d(cams, kp, choice, idx, min_confidence)
    need = ("lhip", "rhip", "lshoulder", "rshoulder")
    if any(not np.all(np.isfinite(X[n])) for n in need):
        return None
    J = {"pelvis": 0.5 * (X["lhip"] + X["rhip"])}
    J["thorax"] = X["neck"] if np.all(np.isfinite(X.get("neck", np.nan))) else 0.5 * (X["lshoulder"] + X["rshoulder"])
    up = np.asarray(seq.up, np.float64)
    J["head"] = J["thorax"] + dims.lengths["neck_head"] * up
    for n in ("lshoulder", "lelbow", "lwrist", "rshoulder", "relbow", "rwrist", "lhip", "lknee", "lankle", "rhip",
              "rknee", "rankle"):  # fmt: skip
        J[n] = X.get(n)
    # missing limb joints: straight down from the joint above
    chain = {"lelbow": ("lshoulder", "upper_arm"), "lwrist": ("lelbow", "forearm"),
             "relbow": ("rshoulder", "upper_arm"), "rwrist": ("relbow", "forearm"), "lknee": ("lhip", "thigh"),
             "lankle": ("lknee", "shin"), "rknee": ("rhip", "thigh"), "rankle": ("rknee", "shin")}  # fmt: skip
    for n in ("lelbow", "lwrist", "relbow", "rwrist", "lknee", "lankle", "rknee", "rankle"):
        if J[n] is None or not np.all(np.isfinite(J[n])):
            parent, length = chain[n]
            J[n] = J[parent] - dims.lengths[length] * up
    joints = np.stack([J[n] for n in JOINT_NAMES]).astype(np.float32)
    return np.asarray(fit_pose(Body.create(dims, up=seq.up), joints).pose, np.float32)


def _to_sequence_pixels(seq, kp: np.ndarray) -> np.ndarray:
    """Keypoints (C, P, K, 3) detected on the source videos of an imported sequence (``capture/report.yaml``)
    in the sequence's pixels: back to the calibrated frame (resized or letterbox cut, as the import did), then
    scaled as the import scaled it. A sequence not made by ``apsojax import`` is taken as the detector's frame.

    # NOTE: without this, keypoints detected on the demo's full-resolution videos were compared with
    # half-resolution images: no joint triangulated, and the keypoint hypothesis silently dropped.
    """
    from .capture import read_import_report
    from .reference import to_calibrated_pixels

    doc = None if getattr(seq, "path", None) is None else read_import_report(seq.path)
    if doc is None:
        return kp
    from .capture import source_to_output_pixels

    rows = {r["camera"]: r for r in doc.get("cameras", [])}
    out = np.array(kp, np.float64, copy=True)
    for c, cam in enumerate(seq.camera_names):
        r = rows.get(cam)
        if r is not None and r.get("source_box") and r.get("output_box"):  # what the import did, exactly
            out[c] = source_to_output_pixels(out[c], r["source_box"], r["output_box"])
            continue
        if r is None or not r.get("source_size") or not r.get("size"):  # an import from before the boxes
            continue
        (W, H), scale = r["size"], float(doc.get("scale", 1.0))
        out[c] = to_calibrated_pixels(out[c], r["source_size"], (W, H))
        sx, sy = max(1, round(W * scale)) / W, max(1, round(H * scale)) / H
        out[c][..., 0] = (out[c][..., 0] + 0.5) * sx - 0.5
        out[c][..., 1] = (out[c][..., 1] + 0.5) * sy - 0.5
    return out


def _choose_people(cams, kp, idx, min_confidence) -> list[int]:
    """One person per camera (kp: (C, P, K, 3)): coordinate ascent on how many detections the triangulation
    explains (`_support`)."""
    C = kp.shape[0]
    choice = [0] * C
    if kp.shape[1] == 1:
        return choice
    for c in list(range(C)) * 2:  # two sweeps: the first sweep's early cameras chose among the others' defaults
        best, best_score = choice[c], -np.inf
        for p in range(kp.shape[1]):
            trial = choice.copy()
            trial[c] = p
            score = _support(cams, kp, trial, idx, min_confidence)
            if score > best_score:
                best, best_score = p, score
        choice[c] = best
    return choice


def _file_offset(seq) -> int:
    """The index of the keypoint file of the sequence's frame 0: the first source frame an import took
    (``capture/report.yaml``'s ``frames``), else 0."""
    from .capture import read_import_report

    doc = None if getattr(seq, "path", None) is None else read_import_report(seq.path)
    frames = None if doc is None else doc.get("frames")
    return int(frames[0]) if isinstance(frames, list) and frames and isinstance(frames[0], int) else 0


def keypoints_to_joints(kp: np.ndarray, fmt: str, min_confidence: float = 0.3) -> np.ndarray:
    """One person's OpenPose keypoints (..., 25, 3) → the model's 15 joints (..., 15, 3) as 2D keypoints (x, y,
    confidence; confidence 0 below ``min_confidence`` or unknown).

    # NOTE: the mapping (BODY_25 and BODY_25B alike; as `apsojax.reference.joints15` for the reference): the
    # limb joints are the keypoints of the same name, pelvis = mid(LHip, RHip), thorax = Neck, head = mid(LEar,
    # REar) (the model's head joint is the head's centre; Nose is on the face and BODY_25B's Head the top of the
    # head, so neither is used). A midpoint's confidence is the smaller of its two. A detector's hips sit a few
    # cm off the hip-joint centres: the term's robust ρ and its sigma allow for that.
    """
    from .joints import JOINT_NAMES

    kp = np.asarray(kp, np.float64)
    idx = dict(_KP[fmt])
    idx.update({"lear": 18, "rear": 17, "nose": 0} if fmt == "BODY_25" else {"lear": 3, "rear": 4, "nose": 0})
    conf = np.where(np.isfinite(kp[..., 2]) & (kp[..., 2] >= min_confidence), kp[..., 2], 0.0)

    def one(n):
        return kp[..., idx[n], :2], conf[..., idx[n]]

    def mid(a, b):
        (xa, ca), (xb, cb) = one(a), one(b)
        return 0.5 * (xa + xb), np.minimum(ca, cb)

    out = np.zeros(kp.shape[:-2] + (len(JOINT_NAMES), 3))
    for j, n in enumerate(JOINT_NAMES):
        x, c = mid("lhip", "rhip") if n == "pelvis" else one("neck") if n == "thorax" else (
            mid("lear", "rear") if n == "head" else one(n))  # fmt: skip
        out[..., j, :2] = np.where(c[..., None] > 0, x, 0.0)
        out[..., j, 2] = c
    return out


def sequence_keypoints(seq, folder, frames=None, min_confidence: float = 0.3, progress=None) -> np.ndarray:
    """The 2D keypoints of the model's 15 joints for ``frames`` (default: all) of ``seq``, (T, C, 15, 3) in the
    sequence's pixels (x, y, confidence), from OpenPose JSON files ``folder/<camera>/*.json`` (BODY_25 or
    BODY_25B; detected on the source videos of an import, mapped by the import's boxes): per frame the person of
    each camera whose keypoints agree best with the other views (`keypoint_seed`'s choice). What
    `apsojax.driver.Tracker.keypoints` holds. A frame past the last file of a camera has none (confidence 0);
    a file that is not OpenPose JSON, or holds NaN / infinite values, is a ValueError naming it."""
    frames = range(seq.n_frames) if frames is None else frames
    offset = _file_offset(seq)
    counts = [len(list((Path(folder) / cam).glob("*.json"))) for cam in seq.camera_names]
    out = []
    for f in frames:
        if int(f) + offset >= min(counts):  # no file for this frame in some camera: no keypoints there
            out.append(np.zeros((seq.cameras.n, 15, 3)))
            continue
        kp = _to_sequence_pixels(seq, read_openpose(folder, seq.camera_names, int(f) + offset))
        fmt = "BODY_25B" if kp.shape[2] >= 25 and _looks_25b(kp) else "BODY_25"
        if kp.shape[2] < 25:
            raise ValueError(f"{folder}: frame {f}: {kp.shape[2]} keypoints per person, expected 25 (BODY_25/25B)")
        choice = _choose_people(seq.cameras, kp, _KP[fmt], min_confidence)
        out.append(keypoints_to_joints(kp[np.arange(kp.shape[0]), choice], fmt, min_confidence))
        if progress is not None and len(out) % 25 == 0:
            progress(f"keypoints: {len(out)} of {len(frames)} frames")
    return np.stack(out).astype(np.float32) if out else np.zeros((0, seq.cameras.n, 15, 3), np.float32)


def triangulate_joints(cams: Cameras, kp: np.ndarray, tol_px: float | None = None) -> np.ndarray:
    """The 15 joints (15, 3) of one frame's joint keypoints (C, 15, 3): DLT of the views with confidence,
    the view that reprojects furthest dropped while more than ``tol_px`` off (default 2% of the image's longer
    side), NaN where fewer than 2 consistent views remain."""
    tol = 0.02 * max(cams.image_size) if tol_px is None else tol_px
    kp = np.asarray(kp, np.float64)
    ok = kp[..., 2] > 0
    uv = np.where(ok[..., None], kp[..., :2], 0.0)
    for _ in range(kp.shape[0]):
        X = _triangulate(cams, uv, ok)
        good = np.isfinite(X).all(1)
        proj, valid = (np.asarray(a) for a in project(cams, jnp.asarray(np.where(good[:, None], X, 0.0), jnp.float32)))
        err = np.where(ok & valid & good[None], np.linalg.norm(proj - uv, axis=-1), 0.0)
        err = np.where(ok & ~(valid & good[None]), np.inf, err)
        worst = np.argmax(err, 0)
        bad = err[worst, np.arange(err.shape[1])] > tol
        if not bad.any():
            return X
        ok[worst[bad], np.flatnonzero(bad)] = False
    return np.full((kp.shape[1], 3), np.nan)


def dims_from_keypoints(cams: Cameras, track: np.ndarray, base: BodyDims, min_frames: int = 3):
    """Body lengths from triangulated joint keypoints (T, C, 15, 3) (`sequence_keypoints` of the first frames):
    per frame where every joint triangulates consistently (`triangulate_joints`), the joint distances of
    `BodyDims.from_joints`; per length the median over those frames, clipped to [0.75, 1.33] of ``base``'s (the
    height rule's: sane proportions). Thigh, shin, upper arm, forearm, torso, neck + head (thorax to mid-ears),
    clavicle (shoulder width), shoulder drop and hip width are taken; head radius, hand and foot, and the radii,
    stay ``base``'s. None with fewer than ``min_frames`` such frames.

    # NOTE: the detector's hips and neck are not joint centres (a few cm off), so torso and hip width are the
    # least sure; the clip keeps a bad median from making an impossible body.
    """
    keys = ("thigh", "shin", "upper_arm", "forearm", "torso", "neck_head", "clavicle", "hip_half_width")
    per = []
    for kp in track:
        X = triangulate_joints(cams, kp)
        if np.isfinite(X).all():
            per.append(BodyDims.from_joints(X).lengths)
    if len(per) < min_frames:
        return None, len(per)
    L = dict(base.lengths)
    for k in keys:
        v = float(np.median([p[k] for p in per]))
        L[k] = float(np.clip(v, 0.75 * base.lengths[k], 1.33 * base.lengths[k]))
    drop = float(np.median([p["shoulder_drop"] for p in per]))
    L["shoulder_drop"] = float(np.clip(drop, -30.0, 45.0))
    return BodyDims(L, base.radii), len(per)


def _looks_25b(kp) -> bool:
    """Whether keypoints (C, P, K, 3) are BODY_25B rather than BODY_25: BODY_25's index 8 is the mid-hip, halfway
    between its hips 9 and 12; in BODY_25B those are the right elbow, left wrist and right hip."""
    x, c = kp[..., :2], kp[..., 2] > 0
    ok = c[..., 8] & c[..., 9] & c[..., 12]
    if not ok.any():
        return True
    mid = np.linalg.norm(x[..., 8, :] - 0.5 * (x[..., 9, :] + x[..., 12, :]), axis=-1)
    near = mid < 0.25 * np.linalg.norm(x[..., 9, :] - x[..., 12, :], axis=-1) + 3.0
    return bool(np.mean(near[ok]) < 0.25)


def _joints3d(cams, kp, choice, idx, min_conf) -> dict:
    names = list(idx)
    uv = np.stack([kp[c, choice[c], [idx[n] for n in names], :2] for c in range(len(choice))])
    ok = np.stack([kp[c, choice[c], [idx[n] for n in names], 2] > min_conf for c in range(len(choice))])
    X = _triangulate(cams, np.where(ok[..., None], uv, 0.0), ok)
    return {n: X[i] for i, n in enumerate(names)}


def _support(cams, kp, choice, idx, min_conf, tol_px: float = 30.0) -> float:
    """How many (camera, joint) detections of this choice of people reproject within ``tol_px`` of their
    triangulation, minus a small penalty for the error."""
    X = _joints3d(cams, kp, choice, idx, min_conf)
    names = list(idx)
    P = np.stack([X[n] for n in names])
    good = np.isfinite(P).all(1)
    if not good.any():
        return 0.0
    uv, valid = (np.asarray(a) for a in project(cams, jnp.asarray(np.where(good[:, None], P, 0.0), jnp.float32)))
    score = 0.0
    for c in range(len(choice)):
        det = kp[c, choice[c], [idx[n] for n in names]]
        seen = (det[:, 2] > min_conf) & good & valid[c]
        err = np.linalg.norm(uv[c] - det[:, :2], axis=1)
        score += float(np.sum(seen & (err < tol_px))) - 1e-3 * float(np.sum(np.where(seen, np.minimum(err, 100.0), 0)))
    return score
