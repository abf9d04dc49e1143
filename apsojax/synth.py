"""Multi-view sequences from motion capture, drawn with a body that is *not* the tracker's model.

A tracker judged on images rendered from its own cone model, with its own radii, has an unfair advantage: a
perfect pose explains every pixel. :func:`sequence_from_bvh` therefore renders a CMU clip with a *render body*
(:func:`render_dims`) whose cone radii, taper, feet, hands and head differ from what
``BodyDims.from_joints`` (the tracker's default estimate) gives, over a cluttered plate with sensor noise and
blur, and keeps the clip's own 15 joints from the BVH as ground truth (not the joints of the fitted render
body: the inverse-kinematics residual is recorded instead).

# NOTE: what the render body keeps. The segment *lengths* that place joints (torso, neck, clavicles, arms,
# hips, thighs, shins) are the clip skeleton's (median over frames), or the IK could not reproduce the
# mocap joints; everything that only shapes the silhouette (radii, taper, foot and hand length, head size)
# is changed. The ground truth is then the mocap, which no cone model reproduces exactly.
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np

from .body import SEGMENT_NAMES, Body, BodyDims
from .cameras import Cameras
from .ik import fit_sequence
from .mocap import load_clip
from .render import (
    CLUTTER_LEVELS,
    DEFAULT_LIGHT,
    exposure_gains,
    render_sequence,
    render_silhouettes,
    ring_cameras,
    shadow_direction,
)
from .sequence import Sequence, load_sequence

__all__ = ["RenderBody", "render_dims", "camera_target", "floor_height", "default_cameras", "sequence_from_bvh"]

CMU_ACKNOWLEDGEMENT = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)

# Radius factors are drawn per end (proximal, distal) and per left/right pair from this range, so both size
# and taper differ from the tracked model; the torso, hands, feet and head get fixed, larger changes.
RADIUS_RANGE = (0.85, 1.25)
TORSO_FACTORS = (1.15, 1.25)  # fatter torso, more at the chest than at the waist
HAND_LENGTH_FACTOR = 1.25
FOOT_LENGTH_FACTOR = 1.2
HEAD_RANGE = (1.08, 1.2)  # head radius (and the head cone's length, 1.8 head radii) factor
_ANKLE_HEIGHT_MM = 70.0  # sole to ankle joint centre, for the floor estimate
_BORDER_PX = 2  # a silhouette within this many pixels of an image border counts as cut off


@dataclasses.dataclass(frozen=True)
class RenderBody:
    """The render body's dimensions and how they were made from the tracker's default estimate.

    - `dims`: the render body (`BodyDims`).
    - `tracked`: what ``BodyDims.from_joints(joints[0])`` gives for the same clip (the tracker's default).
    - `radius_factors`: segment name -> (proximal, distal) factor applied to the tracked radii.
    - `length_factors`: `hand`, `foot`, `head_radius` factors over the tracked lengths.
    """

    dims: BodyDims
    tracked: BodyDims
    radius_factors: dict[str, tuple[float, float]]
    length_factors: dict[str, float]


def _group(segment: str) -> str:
    """`lupperarm` and `rupperarm` share one draw (subjects are left/right symmetric)."""
    return segment[1:] if segment[0] in "lr" else segment


def render_dims(joints, seed: int = 0) -> RenderBody:
    """The render body for a clip's joints `(F, 15, 3)` (mm), deterministic in `seed`.

    Joint-placing lengths: the median over up to 15 evenly spaced frames of ``BodyDims.from_joints`` (the
    CMU spine bends, so the pelvis–thorax distance varies a little). Radii: the tracked estimate's (default
    radii scaled by stature) times per-end factors drawn from `RADIUS_RANGE`, the same for left and right,
    with a fatter torso (`TORSO_FACTORS`) and a head `HEAD_RANGE` times the size; hands and feet are longer
    (`HAND_LENGTH_FACTOR`, `FOOT_LENGTH_FACTOR`).
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (15, 3):
        raise ValueError(f"joints must have shape (frames, 15, 3), got {j.shape}")
    tracked = BodyDims.from_joints(j[0])
    picks = np.unique(np.linspace(0, len(j) - 1, min(len(j), 15)).round().astype(int))
    per_frame = [BodyDims.from_joints(j[f]) for f in picks]
    lengths = {k: float(np.median([d.lengths[k] for d in per_frame])) for k in tracked.lengths}

    rng = np.random.default_rng(seed)
    draws: dict[str, tuple[float, float]] = {}
    for seg in SEGMENT_NAMES:  # fixed order: the draws depend on the seed only
        g = _group(seg)
        if g not in draws:
            draws[g] = tuple(float(x) for x in rng.uniform(*RADIUS_RANGE, size=2))
    head = float(rng.uniform(*HEAD_RANGE))
    draws["torso"] = TORSO_FACTORS
    draws["head"] = (head, head)
    factors = {seg: draws[_group(seg)] for seg in SEGMENT_NAMES}
    radii = {s: (tracked.radii[s][0] * factors[s][0], tracked.radii[s][1] * factors[s][1]) for s in SEGMENT_NAMES}
    length_factors = {"hand": HAND_LENGTH_FACTOR, "foot": FOOT_LENGTH_FACTOR, "head_radius": head}
    for k, f in length_factors.items():
        lengths[k] = tracked.lengths[k] * f
    return RenderBody(BodyDims(lengths, radii), tracked, factors, length_factors)


def floor_height(joints) -> float:
    """Floor height z (mm) under a clip: the lowest ankle minus a typical ankle height."""
    j = np.asarray(joints, dtype=np.float64)
    return float(min(j[:, 11, 2].min(), j[:, 14, 2].min()) - _ANKLE_HEIGHT_MM)


def camera_target(joints) -> tuple[float, float, float]:
    """Where the default cameras look: the clip's mean pelvis position (x, y), halfway between the floor and
    the top of the head (z)."""
    j = np.asarray(joints, dtype=np.float64)
    top = float(j[:, 2, 2].max()) + 100.0  # head centre + a head radius
    x, y = j[:, 0, :2].mean(0)
    return float(x), float(y), 0.5 * (floor_height(j) + top)


def default_cameras(
    joints, *, image_size=(640, 480), f: float = 600.0, radius: float = 4000.0, seed: int = 0
) -> Cameras:
    """Four HumanEva-like cameras around a clip: a ring of `radius` mm at 1.7 m above the floor, azimuth
    jitter 3° (from `seed`), lens distortion k1 = −0.05, all looking at :func:`camera_target`."""
    return ring_cameras(
        4,
        radius=radius,
        height=floor_height(joints) + 1700.0,
        target=camera_target(joints),
        image_size=tuple(image_size),
        f=f,
        dist=(-0.05, 0.0, 0.0, 0.0, 0.0),
        jitter_deg=3.0,
        seed=seed,
    )


def _cut_off(body: Body, cameras: Cameras, poses: np.ndarray) -> np.ndarray:
    """(frames, cameras) bool: the silhouette reaches an image border (or leaves the view entirely)."""
    b = _BORDER_PX
    out = np.zeros((len(poses), cameras.n), dtype=bool)
    for i, pose in enumerate(poses):
        m = render_silhouettes(body, cameras, pose) > 0
        border = m[:, :b].any((1, 2)) | m[:, -b:].any((1, 2)) | m[:, :, :b].any((1, 2)) | m[:, :, -b:].any((1, 2))
        out[i] = border | ~m.any((1, 2))
    return out


def _say(progress: bool, msg: str) -> None:
    if progress:
        print(f"[synth] {msg}", file=sys.stderr, flush=True)


def sequence_from_bvh(
    bvh_path,
    out_dir,
    *,
    fps: float = 30.0,
    start: int = 1,
    stop: int | None = None,
    max_frames: int | None = None,
    cameras: Cameras | None = None,
    seed: int = 0,
    clutter: str = "high",
    noise_sigma: float = 2.0,
    blur_sigma: float = 0.7,
    name: str | None = None,
    progress: bool = True,
    ik_starts: int = 8,
    shadow: float = 0.0,
    shadow_light=None,
    exposure_drift: float = 0.0,
) -> Sequence:
    """Render a BVH clip into a DATASET.md sequence folder, with a render body unlike the tracked model.

    **Arguments:**
    - `bvh_path`: the clip (CMU mb2 or max conversion, see `apsojax.mocap`).
    - `out_dir`: the sequence folder to create; it must not exist or be empty. It is written under
      ``<out_dir>.partial`` and renamed when complete, so an existing `out_dir` is always a whole sequence.
    - `fps`, `start`, `stop`: as `load_clip` (file frames `start..stop-1`, then resampled to `fps`).
    - `max_frames`: keep at most this many frames after resampling.
    - `cameras`: the rig; default :func:`default_cameras` (640x480, k1 = −0.05, jitter from `seed`), moved
      back in steps of 15% (up to 3 times) if the subject is cut off in some frame.
    - `seed`: the render body's radii, the camera jitter, the background plates and the sensor noise.
    - `clutter`, `noise_sigma`, `blur_sigma`: as `render_sequence` (defaults harder than the example's);
      `clutter` one of `render.CLUTTER_LEVELS` ("low", "high", "heavy").
    - `shadow`, `shadow_light`: the body's cast shadow on the floor (:func:`floor_height`), as `render_grey`
      (0: none; e.g. 0.45 multiplies the floor under the shadow by 0.55).
    - `exposure_drift`: the largest relative exposure-gain change of the frames (`render.exposure_gains`; 0: none).
    - `name`: the sequence name (default ``cmu_<file stem>``).
    - `ik_starts`: starts of the inverse kinematics of each frame (`fit_sequence`'s `n_starts`).

    Ground truth (`ground_truth/joints.npy`) is the clip's 15 mocap joints. The folder also holds
    ``README.md`` (what differs from the tracked model, the IK residual, the source and the CMU
    acknowledgement), ``render_body.yaml`` and ``render_poses.npy`` (the fitted 31-DOF poses that were drawn).
    A warning is given when the subject is cut off in some view and frame.
    """
    bvh_path, out_dir = Path(bvh_path), Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise FileExistsError(f"{out_dir}: exists and is not an empty folder; sequence_from_bvh does not overwrite")
    if clutter not in CLUTTER_LEVELS:
        raise ValueError(f"clutter must be one of {', '.join(map(repr, CLUTTER_LEVELS))}, got {clutter!r}")
    shadow_direction(shadow, shadow_light, DEFAULT_LIGHT)  # before the fit: bad values fail at once
    exposure_gains(1, 1, exposure_drift)
    joints, fps = load_clip(bvh_path, fps=fps, start=start, stop=stop)
    if max_frames is not None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {max_frames}")
        joints = joints[:max_frames]
    name = name or f"cmu_{bvh_path.stem}"
    rb = render_dims(joints, seed)
    body = Body.create(rb.dims)

    _say(progress, f"{bvh_path.name}: fitting {len(joints)} frames (31 DOF, {ik_starts} starts)")
    fit = fit_sequence(body, joints, n_starts=ik_starts, seed=seed)
    poses = np.asarray(fit.pose, dtype=np.float32)
    rms = np.asarray(fit.rms_mm, dtype=np.float64)
    if rms.max() > 30.0:
        warnings.warn(
            f"{bvh_path.name}: the render body fits the mocap joints badly in some frame "
            f"(IK residual RMS up to {rms.max():.1f} mm)",
            stacklevel=2,
        )

    user_cameras = cameras is not None
    radius = 4000.0
    if cameras is None:
        cameras = default_cameras(joints, seed=seed)
    cut = _cut_off(body, cameras, poses)
    tries = 0
    while not user_cameras and cut.any() and tries < 3:
        tries += 1
        radius *= 1.15
        _say(progress, f"subject cut off in {int(cut.any(1).sum())} frames; cameras moved back to {radius:.0f} mm")
        cameras = default_cameras(joints, seed=seed, radius=radius)
        cut = _cut_off(body, cameras, poses)
    if cut.any():
        views = ", ".join(f"{cameras.names[c]}: {int(cut[:, c].sum())}" for c in range(cameras.n) if cut[:, c].any())
        warnings.warn(f"{name}: the subject touches an image border (frames per view: {views})", stacklevel=2)

    file_frames = _file_frames(bvh_path, start, fps, len(joints))
    source = (
        f"CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu), {bvh_path.name}, file frames "
        f"{file_frames}, resampled to {fps:g} fps; rendered by apsojax.synth (seed {seed}) with a cone body "
        f"unlike the tracked model (see README.md); ground truth = the mocap joints; IK residual RMS "
        f"{rms.mean():.1f} mm mean, {rms.max():.1f} mm max"
    )
    partial = out_dir.with_name(out_dir.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)
    _say(progress, f"rendering {len(poses)} frames x {cameras.n} views {cameras.image_size} into {out_dir}")
    render_sequence(
        partial,
        body,
        cameras,
        poses,
        fps=fps,
        name=name,
        background_seed=seed,
        clutter=clutter,
        noise_sigma=noise_sigma,
        blur_sigma=blur_sigma,
        joints=False,
        source=source,
        shadow=shadow,
        shadow_light=shadow_light,
        floor=floor_height(joints),
        exposure_drift=exposure_drift,
    )
    (partial / "ground_truth").mkdir(exist_ok=True)
    np.save(partial / "ground_truth" / "joints.npy", np.asarray(joints, dtype=np.float32))
    np.save(partial / "render_poses.npy", poses)
    rb.dims.to_yaml(partial / "render_body.yaml")
    looks = dict(clutter=clutter, noise=noise_sigma, blur=blur_sigma, shadow=shadow, exposure_drift=exposure_drift)
    readme = _readme(name, bvh_path, file_frames, fps, rb, rms, cameras, cut, seed, looks)
    (partial / "README.md").write_text(readme, encoding="utf-8")
    if out_dir.exists():
        out_dir.rmdir()  # empty (checked above)
    partial.rename(out_dir)
    return load_sequence(out_dir)


def _file_frames(bvh_path: Path, start: int, fps: float, n: int) -> str:
    """The BVH frames the sequence's frames sit on, as text ("1..169 step 4", or times when not integral)."""
    from .mocap import load_bvh

    src = load_bvh(bvh_path).fps
    ratio = src / fps
    if abs(ratio - round(ratio)) < 1e-6:
        r = int(round(ratio))
        return f"{start}..{start + r * (n - 1)} step {r}"
    return f"{start} onwards, {n} frames interpolated at {fps:g} fps from {src:g} fps"


def _readme(name, bvh_path, file_frames, fps, rb: RenderBody, rms, cameras, cut, seed, looks) -> str:
    clutter, noise, blur = looks["clutter"], looks["noise"], looks["blur"]
    extras = []
    if looks["shadow"] > 0:
        extras.append(
            f"a cast shadow of the body on the floor (the plate times {1 - looks['shadow']:.2f} under it; not in "
            "`backgrounds/`)"
        )
    if looks["exposure_drift"] > 0:
        extras.append(f"an exposure drift (frame gains within 1 ± {looks['exposure_drift']:g}, not in `backgrounds/`)")
    extra = ("; " + " and ".join(extras)) if extras else ""
    rows = []
    for s in SEGMENT_NAMES:
        a, b = rb.tracked.radii[s]
        c, d = rb.dims.radii[s]
        rows.append(f"| {s} | {a:.0f} / {b:.0f} | {c:.0f} / {d:.0f} | {c / a:.2f} / {d / b:.2f} |")
    L, T = rb.dims.lengths, rb.tracked.lengths
    length_rows = [f"| {k} | {T[k]:.0f} | {L[k]:.0f} |" for k in T if k != "shoulder_drop"]
    length_rows.append(f"| shoulder_drop (deg) | {T['shoulder_drop']:.1f} | {L['shoulder_drop']:.1f} |")
    w, h = cameras.image_size
    centres = np.asarray(cameras.centers)
    ring = float(np.mean(np.linalg.norm(centres[:, :2] - centres[:, :2].mean(0), axis=1)))
    inside = (
        "The subject's silhouette stays inside every view in every frame."
        if not cut.any()
        else f"WARNING: the silhouette touches an image border in {int(cut.sum())} (frame, view) pairs."
    )
    return f"""# {name}

Synthetic multi-view sequence made by `apsojax.synth.sequence_from_bvh` from real motion capture.

- Motion: CMU Graphics Lab Motion Capture Database, `{bvh_path.name}`, file frames {file_frames}, resampled to
  {fps:g} fps ({len(rms)} frames).
- Ground truth (`ground_truth/joints.npy`): the clip's 15 mocap joints (`apsojax.mocap.joints15`), *not* the
  joints of the drawn body. The drawn poses (`render_poses.npy`) are an inverse-kinematics fit of the render
  body to them: residual RMS {rms.mean():.1f} mm mean, {rms.max():.1f} mm worst frame; so a tracker that found
  the drawn pose exactly would still score about that much error.
- Images: {cameras.n} cameras {w}x{h}, fx = {float(cameras.K[0, 0, 0]):.0f} px, k1 = {float(cameras.dist[0, 0]):.3f},
  on a ring of about {ring:.0f} mm radius; background clutter `{clutter}`, optical blur sigma {blur:g} px, sensor
  noise sigma {noise:g} grey levels, seed {seed}{extra}. `backgrounds/` holds the empty plates (blurred, noise-free).
  {inside}

## The render body differs from apsojax's default model

apsojax's tracker by default estimates the subject with `BodyDims.from_joints(ground_truth[0])`: joint
distances for the lengths and the default radii scaled by stature. The body drawn here (`render_body.yaml`)
keeps the joint-placing lengths of the clip's skeleton (median over frames) but changes everything else:

- cone radii: each end scaled by a factor drawn from {RADIUS_RANGE[0]}–{RADIUS_RANGE[1]} (the same for left and
  right), which changes both thickness and taper;
- a fatter torso (x{TORSO_FACTORS[0]} at the waist, x{TORSO_FACTORS[1]} at the chest);
- hands x{HAND_LENGTH_FACTOR} and feet x{FOOT_LENGTH_FACTOR} longer; head radius
  x{rb.length_factors["head_radius"]:.2f}.

| segment | tracked radii mm (proximal / distal) | rendered radii mm | factor |
|---|---|---|---|
{chr(10).join(rows)}

| length mm | tracked (frame 0) | rendered |
|---|---|---|
{chr(10).join(length_rows)}

## Acknowledgement

{CMU_ACKNOWLEDGEMENT.replace(". ", "." + chr(10), 1)}
The CMU database is free for all uses; the data itself may not be resold.
"""
