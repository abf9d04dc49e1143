"""Plots and overlays of tracking runs: the paper's error graph (Fig. 3), APSO's inertia over time, and the
estimated cone model drawn over the camera images (PNG per frame, MP4).

Plots use matplotlib's object-oriented API on an Agg canvas (``matplotlib.figure.Figure``), never pyplot,
so importing this module leaves the global backend alone (notebooks keep their inline backend) and works
headless. Images and video use OpenCV; every image returned or written is BGR uint8.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .adaptive import W0, W1, W2
from .body import Body, BodyDims, joint_positions, segment_axes
from .cameras import Cameras, project

__all__ = ["plot_error", "plot_inertia", "draw_model", "tile_views", "overlay_frames", "overlay_run"]

_CIRCLE_POINTS = 16  # points per cone end circle for the drawn outlines
MODEL_COLOR = (0, 255, 0)  # BGR: the estimate
TRUTH_COLOR = (0, 0, 255)  # BGR: ground-truth joints
_METHOD_COLORS = {"hpso": "tab:blue", "apso": "tab:red", "pso": "tab:green"}


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


# ----------------------------------------------------------------------------------------------------- plots


def plot_error(
    errors_by_method: Mapping[str, np.ndarray],
    frames,
    path,
    title: str = "Mean 15-joint error per frame",
) -> Path:
    """The paper's Fig. 3: per-frame mean joint error of each method, mean over trials with ± std shaded.

    The legend gives each method's mean ± std across frames (over every frame of every trial).

    **Arguments:**
    - `errors_by_method`: method name -> (trials, frames) errors in mm (e.g. `TrackResult.errors`).
    - `frames`: (frames,) the sequence frame index of each column.
    - `path`: the PNG to write (folders are created). Returns it.
    """
    frames = np.asarray(frames)
    fig = _figure((8, 4))
    ax = fig.add_subplot()
    for name, err in errors_by_method.items():
        err = np.atleast_2d(np.asarray(err, dtype=np.float64))
        if err.shape[1] != len(frames):
            raise ValueError(f"{name}: errors have {err.shape[1]} frames, frames has {len(frames)}")
        mean, std = err.mean(0), err.std(0)
        color = _METHOD_COLORS.get(name.lower())
        label = f"{name.upper()} ({err.mean():.1f} ± {err.std():.1f} mm, std across frames; {err.shape[0]} trials)"
        ax.plot(frames, mean, color=color, label=label, lw=1.5)
        ax.fill_between(frames, mean - std, mean + std, color=ax.lines[-1].get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("frame")
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title(title)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    return _save(fig, path)


def plot_inertia(
    start_level,
    frames,
    path,
    step_names: Sequence[str] | None = None,
    levels: Sequence[float] = (W0, W1, W2),
    title: str = "APSO starting inertia",
) -> Path:
    """APSO adapting: each hierarchical step's starting inertia over time.

    Top: heat map of the starting inertia (level 0/1/2 → `levels` w0/w1/w2) per step and frame, trial 0.
    Bottom: the mean over steps per frame (mean over trials, ± std over trials shaded), beside HPSO's
    constant A = w2.

    **Arguments:**
    - `start_level`: (trials, frames, steps) integer levels (`TrackResult.start_level`).
    - `frames`: (frames,) sequence frame indices. `path`: the PNG to write. Returns it.
    - `step_names`: labels of the steps (e.g. `Tracker.hierarchy.names`; default: Table 2's names when there
      are 12 steps, else numbers).
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap

    lv = np.asarray(start_level)
    if lv.ndim == 2:
        lv = lv[None]
    if lv.ndim != 3:
        raise ValueError(f"start_level must be (trials, frames, steps), got shape {lv.shape}")
    frames = np.asarray(frames)
    n_steps = lv.shape[2]
    if step_names is None:
        from .hierarchy import TABLE2

        step_names = [s.name for s in TABLE2] if n_steps == len(TABLE2) else [str(i + 1) for i in range(n_steps)]
    w = np.asarray(levels, dtype=np.float64)[np.clip(lv, 0, len(levels) - 1)]  # (trials, frames, steps)

    fig = _figure((8, 2.2 + 0.22 * n_steps + 2.2))
    top, bottom = fig.subplots(2, 1, height_ratios=[0.22 * n_steps + 0.6, 2.0], sharex=True)
    cmap = ListedColormap(["#fde0c5", "#f59e72", "#c0392b"][: len(levels)])
    lv_vals = np.asarray(levels, dtype=np.float64)
    bounds = np.concatenate([[lv_vals[0] - 0.5], 0.5 * (lv_vals[1:] + lv_vals[:-1]), [lv_vals[-1] + 0.5]])
    half = 0.5 * (frames[1] - frames[0]) if len(frames) > 1 else 0.5
    im = top.imshow(
        w[0].T,
        aspect="auto",
        interpolation="nearest",
        cmap=cmap,
        norm=BoundaryNorm(bounds, cmap.N),
        extent=(frames[0] - half, frames[-1] + half, n_steps - 0.5, -0.5),
    )
    top.set_yticks(range(n_steps), list(step_names)[:n_steps], fontsize="small")
    top.set_title(f"{title} (trial 0)")
    cb = fig.colorbar(im, ax=top, ticks=list(levels), pad=0.01)
    cb.set_label("inertia")
    mean = w.mean(2)  # (trials, frames)
    bottom.plot(frames, mean.mean(0), color="tab:red", label=f"APSO, mean over steps ({lv.shape[0]} trials)")
    if lv.shape[0] > 1:
        bottom.fill_between(
            frames, mean.mean(0) - mean.std(0), mean.mean(0) + mean.std(0), color="tab:red", alpha=0.2, lw=0
        )
    bottom.axhline(levels[-1], color="tab:blue", ls="--", label=f"HPSO (A = {levels[-1]:g})")
    bottom.set_ylim(0, levels[-1] * 1.1)
    bottom.set_xlabel("frame")
    bottom.set_ylabel("starting inertia")
    bottom.grid(alpha=0.3)
    bottom.legend(loc="lower right", fontsize="small")
    return _save(fig, path)


# -------------------------------------------------------------------------------------------------- overlays


@eqx.filter_jit
def _model_pixels(body: Body, cams: Cameras, pose):
    """Pixels of every cone's two end circles and of the 15 joints, in every camera.

    Returns `(circles (C, S, 2m, 2), circles_valid (C, S, 2m), joints (C, 15, 2), joints_valid (C, 15),
    joints_world (15, 3))`.
    """
    starts, ends = segment_axes(body, pose)
    axis = ends - starts
    axis = axis / jnp.maximum(jnp.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    helper = jnp.where(jnp.abs(axis[:, :1]) < 0.9, jnp.array([[1.0, 0.0, 0.0]]), jnp.array([[0.0, 1.0, 0.0]]))
    u = jnp.cross(axis, helper)
    u = u / jnp.linalg.norm(u, axis=1, keepdims=True)
    v = jnp.cross(axis, u)
    phi = jnp.linspace(0.0, 2.0 * jnp.pi, _CIRCLE_POINTS, endpoint=False)
    ring = jnp.cos(phi)[None, :, None] * u[:, None] + jnp.sin(phi)[None, :, None] * v[:, None]  # (S, m, 3)
    r = body.seg_radii
    pts = jnp.concatenate([starts[:, None] + r[:, :1, None] * ring, ends[:, None] + r[:, 1:, None] * ring], axis=1)
    S, P = pts.shape[0], pts.shape[1]
    joints = joint_positions(body, pose)
    uv, valid = project(cams, jnp.concatenate([pts.reshape(-1, 3), joints], axis=0))
    return (
        uv[:, : S * P].reshape(cams.n, S, P, 2),
        valid[:, : S * P].reshape(cams.n, S, P),
        uv[:, S * P :],
        valid[:, S * P :],
        joints,
    )


@eqx.filter_jit
def _points_pixels(cams: Cameras, X):
    return project(cams, X)


def _bgr(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        return cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return img.astype(np.uint8).copy()
    raise ValueError(f"image must be (H, W) grey or (H, W, 3) BGR, got shape {img.shape}")


def _fixed(uv: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(uv, dtype=np.float64) * 16).astype(np.int32)  # 4 fractional bits


def _draw(img, circles, cvalid, joints, jvalid, color, truth_uv=None, truth_valid=None, truth_color=TRUTH_COLOR):
    h, w = img.shape[:2]
    th = max(1, round(min(w, h) / 480))
    jr = max(2, round(min(w, h) / 160))
    for s in range(circles.shape[0]):
        if not cvalid[s].all():
            continue  # behind the camera or far outside the view: no finite outline
        hull = cv2.convexHull(circles[s].astype(np.float32)).reshape(-1, 2)
        cv2.polylines(img, [_fixed(hull)], True, color, th, cv2.LINE_AA, shift=4)
    if truth_uv is not None:
        for p, ok in zip(truth_uv, truth_valid):
            if ok:
                c = tuple(int(x) for x in _fixed(p))
                a = 16 * jr
                cv2.line(img, (c[0] - a, c[1] - a), (c[0] + a, c[1] + a), truth_color, th, cv2.LINE_AA, shift=4)
                cv2.line(img, (c[0] - a, c[1] + a), (c[0] + a, c[1] - a), truth_color, th, cv2.LINE_AA, shift=4)
    for p, ok in zip(joints, jvalid):
        if ok:
            cv2.circle(img, tuple(int(x) for x in _fixed(p)), 16 * jr, color, -1, cv2.LINE_AA, shift=4)
    return img


def draw_model(
    image_grey,
    body: Body,
    cameras: Cameras,
    cam_index: int,
    pose,
    color=MODEL_COLOR,
    *,
    truth=None,
    truth_color=TRUTH_COLOR,
) -> np.ndarray:
    """The cone model in `pose` drawn over one camera's image: a BGR uint8 copy.

    Each truncated cone is drawn as the outline of its silhouette (the convex hull of its two projected end
    circles; exact for a pinhole camera, a close approximation under lens distortion), the 15 joints as dots.

    **Arguments:**
    - `image_grey`: (H, W) grey or (H, W, 3) BGR image of camera `cam_index` (not modified).
    - `body`, `cameras`, `pose`: the model (`Body`), the rig (`Cameras`) and the (31,) pose.
    - `color`: BGR of the model; `truth`: optional (15, 3) ground-truth joints (world mm), drawn as crosses
      in `truth_color`.
    """
    img = _bgr(image_grey)
    if img.shape[:2] != (cameras.height, cameras.width):
        raise ValueError(f"image is {img.shape[1]}x{img.shape[0]}, camera images are {cameras.width}x{cameras.height}")
    c = int(cam_index)
    pixels = _model_pixels(body, cameras, jnp.asarray(pose, jnp.float32))
    circles, cvalid, joints, jvalid, _ = (np.asarray(a) for a in pixels)
    tuv = tvalid = None
    if truth is not None:
        tuv, tvalid = (np.asarray(a)[c] for a in _points_pixels(cameras, jnp.asarray(truth, jnp.float32)))
    return _draw(img, circles[c], cvalid[c], joints[c], jvalid[c], color, tuv, tvalid, truth_color)


def tile_views(views: Sequence[np.ndarray], labels: Sequence[str] | None = None) -> np.ndarray:
    """Views (each (H, W, 3) BGR, one size) tiled in a near-square grid, with optional labels top-left."""
    n = len(views)
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    h, w = views[0].shape[:2]
    out = np.zeros((rows * h, cols * w, 3), dtype=np.uint8)
    for i, v in enumerate(views):
        r, c = divmod(i, cols)
        tile = v.copy()
        if labels is not None:
            _label(tile, labels[i])
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return out


def _label(tile: np.ndarray, text: str) -> None:
    """White text with a black outline at the top-left of `tile`, scaled to the tile's smaller side and shrunk to
    fit its width.

    NOTE: the outline is the text's own mask dilated, not a second, thicker `putText`: OpenCV's Hershey glyph
    advance grows with the stroke thickness, so a thick black copy drifts right along the string and the label
    reads doubled (as it did on the portrait views of real captures, where the scale is large).
    """
    h, w = tile.shape[:2]
    font, scale, th = cv2.FONT_HERSHEY_SIMPLEX, max(0.35, min(h, w) / 600), 1
    (tw, _), _ = cv2.getTextSize(text, font, scale, th)
    if tw > w - 8:
        scale *= (w - 8) / tw
    th = max(1, round(scale))
    (tw, tht), base = cv2.getTextSize(text, font, scale, th)
    org = (4, min(h - 1, 4 + tht + 2))
    mask = np.zeros((h, w), np.uint8)
    cv2.putText(mask, text, org, font, scale, 255, th, cv2.LINE_AA)
    outline = cv2.dilate(mask, np.ones((3, 3), np.uint8), iterations=max(1, th))
    a = (outline.astype(np.float32) / 255.0)[..., None]
    tile[:] = (tile * (1.0 - a)).astype(np.uint8)  # black outline
    m = (mask.astype(np.float32) / 255.0)[..., None]
    tile[:] = (tile * (1.0 - m) + 255.0 * m).astype(np.uint8)


def overlay_frames(
    seq,
    body: Body,
    cameras: Cameras,
    poses,
    frames,
    out_dir,
    *,
    truth=None,
    mp4: bool = True,
    fps: float | None = None,
) -> list[Path]:
    """Draw the estimate of every frame over all views: ``out_dir/frame_XXXXXX.png`` (views tiled) and
    ``out_dir/overlay.mp4``.

    **Arguments:**
    - `seq`: the `Sequence` the images come from; `body`, `cameras`: the model and rig to draw.
    - `poses`: (frames, 31) estimates; `frames`: (frames,) their sequence frame indices.
    - `truth`: optional (frames, 15, 3) ground-truth joints aligned with `frames`, drawn as red crosses
      (and each view's label then gives the frame's mean joint error).
    - `mp4`: also write the MP4 (OpenCV ``mp4v``); if the writer cannot be opened, a warning is given and no
      MP4 is written. `fps`: its frame rate (default: the sequence's).

    Returns the written files: the PNGs in frame order, then the MP4 if one was written.
    """
    poses = np.asarray(poses, dtype=np.float32)
    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    if poses.ndim != 2 or poses.shape != (len(frames), 31):
        raise ValueError(f"poses must be (frames, 31) = ({len(frames)}, 31), got {poses.shape}")
    if truth is not None:
        truth = np.asarray(truth, dtype=np.float32)
        if truth.shape != (len(frames), 15, 3):
            raise ValueError(f"truth must be (frames, 15, 3) = ({len(frames)}, 15, 3), got {truth.shape}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    writer = None
    mp4_path = out_dir / "overlay.mp4"
    for i, f in enumerate(frames):
        images = seq.images(int(f))
        pixels = _model_pixels(body, cameras, jnp.asarray(poses[i]))
        circles, cvalid, joints, jvalid, est = (np.asarray(a) for a in pixels)
        tuv = tvalid = None
        err = ""
        if truth is not None:
            tuv, tvalid = (np.asarray(a) for a in _points_pixels(cameras, jnp.asarray(truth[i])))
            err = f"  {np.linalg.norm(est - truth[i], axis=-1).mean():.0f} mm"
        views = [
            _draw(
                _bgr(images[c]),
                circles[c],
                cvalid[c],
                joints[c],
                jvalid[c],
                MODEL_COLOR,
                None if tuv is None else tuv[c],
                None if tvalid is None else tvalid[c],
            )
            for c in range(cameras.n)
        ]
        labels = [f"{name}  frame {int(f)}{err}" for name in cameras.names]
        tile = tile_views(views, labels)
        path = out_dir / f"frame_{int(f):06d}.png"
        if not cv2.imwrite(str(path), tile):
            raise OSError(f"{path}: could not write PNG")
        written.append(path)
        if mp4 and writer is None:
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")
            writer = cv2.VideoWriter(str(mp4_path), fourcc, float(fps or seq.fps), (tile.shape[1], tile.shape[0]))
            if not writer.isOpened():
                warnings.warn(f"{mp4_path}: OpenCV could not open an mp4v video writer; no MP4 written", stacklevel=2)
                writer.release()
                mp4 = False
                writer = None
        if writer is not None:
            writer.write(tile)
    if writer is not None:
        writer.release()
        written.append(mp4_path)
    return written


def overlay_run(run_dir, seq, out_dir, *, trial: int = 0, mp4: bool = True) -> list[Path]:
    """Overlays of one trial of a run folder written by ``apsojax track`` (read with
    :func:`apsojax.results.read_run`, so a run still going or interrupted shows the frames it has).

    The body is ``body.yaml`` of the run folder if there is one, else ``BodyDims.from_joints`` of the
    sequence's ground truth at the run's start frame (``frames[0] - 1``, the frame its initial pose came from;
    frame 0 if that is negative). Ground-truth joints, when the sequence has them, are drawn too. Returns what
    :func:`overlay_frames` returns.
    """
    from .results import read_run

    run_dir = Path(run_dir)
    res = read_run(run_dir).result
    poses, frames = res.poses, res.frames
    if len(frames) == 0:
        raise ValueError(f"{run_dir}: no frames written yet")
    if not -poses.shape[0] <= trial < poses.shape[0]:
        raise IndexError(f"trial {trial} out of range: {run_dir} holds {poses.shape[0]} trials")
    gt = seq.ground_truth
    if (run_dir / "body.yaml").is_file():
        dims = BodyDims.from_yaml(run_dir / "body.yaml")
    elif gt is not None:
        dims = BodyDims.from_joints(np.asarray(gt[max(int(frames[0]) - 1, 0)]))
    else:
        raise ValueError(f"{run_dir}: no body.yaml, and {seq.path} has no ground truth to estimate the body from")
    body = Body.create(dims, up=seq.up)
    truth = None if gt is None else np.asarray(gt)[frames]
    return overlay_frames(seq, body, seq.cameras, poses[trial], frames, out_dir, truth=truth, mp4=mp4)
