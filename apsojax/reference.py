"""Reference joints of a real capture, for measuring a tracker against: TRC files and OpenPose 2D keypoints.

A real capture has no ground truth; what it may ship is 3D keypoints (a TRC file, e.g. Pose2Sim's) or the 2D
keypoints of a detector (OpenPose JSON, one file per camera and frame). This module reads both and turns them
into the 15 joints of DATASET.md (HumanEva's error measure) in the world frame of the calibration the images
are tracked with:

- :func:`read_trc`: the markers of a TRC file (OpenSim's text format), converted to mm.
- :func:`read_openpose`: the people of a folder of OpenPose JSON files, frame by frame.
- :func:`triangulate_people`: per frame, the detection of each camera that belongs to the same person (the
  assignment whose triangulation reprojects best), triangulated per keypoint by confidence-weighted DLT with
  views that disagree dropped.
- :func:`joints15`: BODY_25B keypoints (or the 21 markers of a Pose2Sim BODY_25B TRC) to the 15 joints.

# NOTE: a detector's keypoints are not joint centres: its hips sit a few cm off the hip joints and its "Head" is
# the top of the head. The mapping here (documented in :func:`joints15`) is pelvis = mid(LHip, RHip), thorax =
# Neck, head = mid(LEar, REar) where both ears are known, else mid(Head top, Nose); it is a reference a few cm
# uncertain, not motion capture.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from .joints import JOINT_NAMES
from .rigcal import CameraCalibration

__all__ = [
    "BODY_25B",
    "Trc",
    "ReferenceError",
    "read_trc",
    "read_openpose",
    "triangulate_people",
    "joints15",
    "to_calibrated_pixels",
]

BODY_25B: tuple[str, ...] = (
    "Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder", "LElbow", "RElbow", "LWrist", "RWrist",
    "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle", "Neck", "Head", "LBigToe", "LSmallToe", "LHeel",
    "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
"""OpenPose BODY_25B keypoint order (what Pose2Sim's demo ships)."""

_UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


class ReferenceError(ValueError):
    """A reference file that cannot be read (the message names it)."""


class Trc(NamedTuple):
    """The markers of a TRC file: `names` (M,), `markers` (frames, M, 3) in mm (NaN where missing), `rate` Hz,
    `frame_numbers` (frames,) as the file numbers them."""

    names: tuple[str, ...]
    markers: np.ndarray
    rate: float
    frame_numbers: np.ndarray


def read_trc(path: str | Path) -> Trc:
    """Read a TRC file (tab-separated: 3 header lines, the marker names, the X/Y/Z line, then one row per frame
    ``Frame# Time x1 y1 z1 ...``); coordinates as the file has them (axes unchanged), converted to mm from the
    header's `Units` (m, cm or mm)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise ReferenceError(f"{path}: cannot read: {e.strerror or e}") from None
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise ReferenceError(f"{path}: not a TRC file (no 'PathFileType' header)")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip((k.strip() for k in keys), (v.strip() for v in values)))
    units = header.get("Units", "m")
    if units not in _UNITS_MM:
        raise ReferenceError(f"{path}: Units {units!r} is not one of {sorted(_UNITS_MM)}")
    try:
        rate = float(header.get("DataRate", "nan"))
    except ValueError:
        raise ReferenceError(f"{path}: DataRate {header.get('DataRate')!r} is not a number") from None
    names = tuple(n.strip() for n in lines[3].split("\t")[2:] if n.strip())
    if not names:
        raise ReferenceError(f"{path}: no marker names on line 4")
    rows = []
    for i, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        try:
            vals = [float(c) if c.strip() else np.nan for c in cells[: 2 + 3 * len(names)]]
        except ValueError:
            raise ReferenceError(f"{path}: line {i}: not a number in {line[:60]!r}") from None
        vals += [np.nan] * (2 + 3 * len(names) - len(vals))
        rows.append(vals)
    if not rows:
        raise ReferenceError(f"{path}: no frames")
    data = np.asarray(rows, np.float64)
    markers = data[:, 2:].reshape(len(rows), len(names), 3) * _UNITS_MM[units]
    return Trc(names, markers, rate, data[:, 0].astype(np.int64))


def read_openpose(folder: str | Path, *, n_keypoints: int = 25) -> list[np.ndarray]:
    """The people of each OpenPose JSON file in `folder` (sorted by the last number in the file name): one
    (people, n_keypoints, 3) array of (x, y, confidence) per frame; undetected keypoints have confidence 0."""
    folder = Path(folder)
    files = sorted(folder.glob("*.json"), key=lambda p: [int(d) for d in re.findall(r"\d+", p.stem)][-1:])
    if not files:
        raise ReferenceError(f"{folder}: no OpenPose .json files")
    out = []
    for f in files:
        try:
            people = json.loads(f.read_text())["people"]
            arr = [np.asarray(p["pose_keypoints_2d"], np.float64).reshape(n_keypoints, 3) for p in people]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ReferenceError(f"{f}: not an OpenPose keypoint file with {n_keypoints} keypoints: {e}") from None
        out.append(np.stack(arr) if arr else np.zeros((0, n_keypoints, 3)))
    return out


def to_calibrated_pixels(keypoints: np.ndarray, video_size, calibrated_size) -> np.ndarray:
    """(x, y, ...) keypoints (..., >= 2) detected on a video of `video_size` (w, h), in the pixels of the frame
    the calibration describes (`calibrated_size`): the same size is unchanged, the same aspect ratio is resized,
    otherwise the video is taken as a centred letterbox of the calibrated frame (black bands cut), as
    `apsojax import` reconciles them (`--fit auto`). Pixel centres at integers; extra columns (confidence) kept.
    """
    (w, h), (W, H) = (float(v) for v in video_size), (float(v) for v in calibrated_size)
    kp = np.array(keypoints, np.float64, copy=True)
    if (w, h) == (W, H):
        return kp
    if abs(w / W - h / H) * max(W, H) < 1.0:
        cw, ch, ox, oy = w, h, 0.0, 0.0
    else:
        s = min(w / W, h / H)
        cw, ch = min(w, round(W * s)), min(h, round(H * s))
        ox, oy = (w - cw) // 2, (h - ch) // 2
    kp[..., 0] = (kp[..., 0] - ox + 0.5) * (W / cw) - 0.5
    kp[..., 1] = (kp[..., 1] - oy + 0.5) * (H / ch) - 0.5
    return kp


def _proj_matrices(cams: SequenceABC[CameraCalibration]) -> np.ndarray:
    return np.stack([np.hstack([c.R, c.t[:, None]]) for c in cams])


def _dlt(P: np.ndarray, xn: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted DLT of one point: `P` (V, 3, 4), `xn` (V, 2) normalised, `w` (V,) weights -> (3,) or NaN."""
    A = np.concatenate([xn[:, :1] * P[:, 2] - P[:, 0], xn[:, 1:] * P[:, 2] - P[:, 1]]) * np.tile(w, 2)[:, None]
    v = np.linalg.svd(A)[2][-1]
    return v[:3] / v[3] if abs(v[3]) > 1e-12 else np.full(3, np.nan)


def _project(cam: CameraCalibration, X: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(cam.R)[0], cam.t, cam.K, cam.dist)
    return uv.reshape(-1, 2)


def _triangulate(cams, P, xn, uv, conf, min_conf, max_px, min_views):
    """Every keypoint of one person seen in (V) views: (J, 3) world mm and (J, V) bool of the views kept."""
    J = uv.shape[1]
    X = np.full((J, 3), np.nan)
    kept = np.zeros((J, len(cams)), bool)
    for j in range(J):
        use = conf[:, j] >= min_conf
        while use.sum() >= min_views:
            idx = np.flatnonzero(use)
            x = _dlt(P[idx], xn[idx, j], conf[idx, j])
            if not np.all(np.isfinite(x)) or np.any((P[idx, 2, :3] @ x + P[idx, 2, 3]) <= 0):
                break
            err = np.array([np.linalg.norm(_project(cams[i], x)[0] - uv[i, j]) for i in idx])
            if err.max() <= max_px or use.sum() == min_views:
                if err.max() <= max_px:
                    X[j], kept[j, idx] = x, True
                break
            use[idx[np.argmax(err)]] = False  # drop the view that disagrees most, try again
    return X, kept


def triangulate_people(
    cams: SequenceABC[CameraCalibration],
    detections: SequenceABC[SequenceABC[np.ndarray]],
    *,
    min_confidence: float = 0.3,
    max_reprojection_px: float = 25.0,
    min_views: int = 2,
    max_people: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """The 3D keypoints of the one person seen by every camera, frame by frame.

    **Arguments:**
    - `cams`: the calibrated cameras (pixels of their calibrated frame).
    - `detections`: per camera, per frame, a (people, J, 3) array of (x, y, confidence) in those pixels (e.g.
      :func:`read_openpose`, mapped to the calibrated frame if the video was resized).
    - `min_confidence`: keypoints below it are not used.
    - `max_reprojection_px`: a view whose keypoint reprojects further than this from the triangulated point is
      dropped (the worst first) and the point triangulated again; a point with no consistent `min_views` views
      is NaN.
    - `max_people`: per camera, only the `max_people` most confident detections are considered.

    Returns `(points (frames, J, 3) world mm, NaN where unknown; person (frames, cameras) int, the detection
    used per camera, -1 for none)`.

    NOTE: which detection is the person in each view is chosen per frame as the assignment (one detection per
    camera that has one) whose triangulation reprojects with the smallest median error over its keypoints, so a
    bystander detected in some views never enters (it is one person, not several: the capture's subject).
    """
    cams = list(cams)
    if len(detections) != len(cams):
        raise ValueError(f"detections for {len(detections)} cameras, but {len(cams)} cameras")
    n_frames = min(len(d) for d in detections)
    J = next((d[f].shape[1] for d in detections for f in range(n_frames) if len(d[f])), 0)
    P = _proj_matrices(cams)
    points = np.full((n_frames, J, 3), np.nan)
    person = np.full((n_frames, len(cams)), -1)
    for f in range(n_frames):
        options = []
        for d in detections:
            people = np.asarray(d[f], np.float64).reshape(-1, J, 3) if len(d[f]) else np.zeros((0, J, 3))
            order = np.argsort(-people[:, :, 2].mean(1))[:max_people] if len(people) else np.zeros(0, int)
            options.append([(int(i), people[i]) for i in order] or [(-1, None)])
        best = None
        for combo in itertools.product(*options):
            uv = np.stack([np.zeros((J, 2)) if p is None else p[:, :2] for _, p in combo])
            conf = np.stack([np.zeros(J) if p is None else p[:, 2] for _, p in combo])
            conf = np.where(conf >= min_confidence, conf, 0.0)
            xn = np.stack([cv2.undistortPoints(uv[i].reshape(-1, 1, 2), c.K, c.dist).reshape(-1, 2)
                           for i, c in enumerate(cams)])  # fmt: skip
            X, kept = _triangulate(cams, P, xn, uv, conf, min_confidence, max_reprojection_px, min_views)
            ok = np.isfinite(X).all(1)
            if not ok.any():
                continue
            errs = [
                np.linalg.norm(_project(cams[i], X[ok]) - uv[i, ok], axis=1)[conf[i, ok] > 0] for i in range(len(cams))
            ]
            # score: median error of all the views' keypoints (kept or not); each unknown point costs 1000 px / J
            e = np.concatenate(errs)
            score = float(np.median(e)) + 1000.0 * (J - ok.sum()) / J
            if best is None or score < best[0]:
                best = (score, X, [i for i, _ in combo])
        if best is not None:
            points[f], person[f] = best[1], best[2]
    return points, person


def joints15(points: np.ndarray, names: SequenceABC[str] = BODY_25B) -> np.ndarray:
    """The 15 DATASET.md joints (`apsojax.joints.JOINT_NAMES` order) from named keypoints (..., M, 3).

    pelvis = mid(LHip, RHip), thorax = Neck, head = mid(LEar, REar) where both ears are finite (keypoints), else
    mid(Head, Nose) (Head is the top of the head); the limb joints are the keypoints of the same name
    (LShoulder → lshoulder, ...). Works for BODY_25B keypoints and for Pose2Sim's 21-marker TRC (no ears: the
    head is then always mid(Head, Nose)). NaN where a keypoint needed is NaN.
    """
    names = list(names)
    pts = np.asarray(points, np.float64)

    def get(n):
        if n not in names:
            return np.full(pts.shape[:-2] + (3,), np.nan)
        return pts[..., names.index(n), :]

    def mid(a, b):
        return 0.5 * (get(a) + get(b))

    if not all(n in names for n in ("LHip", "RHip", "Neck", "LShoulder", "RShoulder", "LAnkle", "RAnkle")):
        raise ReferenceError(f"keypoint names {names[:8]}... lack the hips, neck, shoulders or ankles")
    ears = mid("LEar", "REar")
    head = np.where(np.isfinite(ears).all(-1, keepdims=True), ears, mid("Head", "Nose"))
    limb = {"shoulder": "Shoulder", "elbow": "Elbow", "wrist": "Wrist", "hip": "Hip", "knee": "Knee", "ankle": "Ankle"}
    out = []
    for j in JOINT_NAMES:
        if j == "pelvis":
            out.append(mid("LHip", "RHip"))
        elif j == "thorax":
            out.append(get("Neck"))
        elif j == "head":
            out.append(head)
        else:
            out.append(get(j[0].upper() + limb[j[1:]]))
    return np.stack(out, axis=-2)
