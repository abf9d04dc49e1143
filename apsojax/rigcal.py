"""The calibration files of common rigs in, and a report of the rig they describe (issue 10).

**Calibration** (:func:`read_calibration`, told apart by name and content; units become apsojax's: mm,
world → camera ``x_cam = R @ x_world + t``, OpenCV's pinhole + ``[k1, k2, p1, p2, k3]`` distortion):

- Pose2Sim / anipose TOML: one table per camera with ``size`` [w, h], ``matrix`` K, ``distortions`` (4 or 5),
  ``rotation`` (Rodrigues vector, world → camera), ``translation`` (**metres**), ``fisheye`` (refused when true);
  ``[metadata]`` is skipped. The camera's name is its ``name`` (the table's key when absent).
- EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage): ``names``, ``K_<cam>``, ``dist_<cam>`` (or
  ``D_``), optional ``H_<cam>``/``W_<cam>``, ``R_<cam>`` (Rodrigues) or ``Rot_<cam>`` (matrix), ``T_<cam>``
  (metres). Give either file or the folder holding both. Without H/W the image size is the video's.
- Qualisys ``.qca.txt`` (XML): focal lengths and principal point in 1/64 px of the sensor, the principal point
  shifted by the video window (``fov_video``), camera centre in mm and its rotation with y and z flipped
  against OpenCV's camera frame (``R = diag(1, -1, -1) @ M``); the distortion coefficients are taken as
  OpenCV's (Pose2Sim divides them by 64 as well, making them ~1e-3; on the demo's keypoints both give the same
  leave-one-out reprojection to 0.1 px, so the data cannot tell which is meant).
- The sequence ``calibration.yaml`` and OpenCV FileStorage files: :func:`apsojax.cameras.load_calibration` (mm).

Every problem raises :class:`apsojax.cameras.CalibrationError` naming the file and what is wrong.
:func:`calibration_report` gives per camera the image size, focal lengths, the camera centre (world mm) and a
consistency figure every rig has: the *rig centre* (the point nearest to all optical axes, in least squares),
each camera's distance from it, how far its optical axis misses it and where it lands in the image (a
calibration in the wrong convention puts it behind cameras or outside their images).
:func:`reprojection_errors` adds a reprojection figure where 2D points seen by several cameras exist.
"""

from __future__ import annotations

import math
import re
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .cameras import (
    CalibrationError,
    Cameras,
    _check_camera,
    _read_filestorage,
    coincident_cameras,
    coincident_message,
    load_calibration,
)
from .yamlio import read_text

__all__ = [
    "CameraCalibration",
    "Calibration",
    "calibration_report",
    "check_distinct",
    "read_calibration",
    "reprojection_errors",
    "rig_geometry",
]


# ================================================================================================ calibration


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One calibrated camera as its file gives it, in apsojax's units.

    - `name`: the camera's name in the file.
    - `size`: (width, height) of the calibrated frame in pixels, or None when the file does not say (EasyMocap
      without ``H_``/``W_``: the video's own size is used).
    - `K` (3, 3), `dist` (5,) ``[k1, k2, p1, p2, k3]``, `R` (3, 3) world → camera, `t` (3,) mm; float64.
    """

    name: str
    size: tuple[int, int] | None
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """The camera centre in world mm, ``-R.T @ t``."""
        return -self.R.T @ self.t

    @property
    def axis(self) -> np.ndarray:
        """The optical axis (unit vector, world), ``R[2]``."""
        return self.R[2]


@dataclass(frozen=True, eq=False)
class Calibration:
    """The cameras of one calibration file, in file order; `format` is "toml", "easymocap", "qualisys" or
    "opencv"."""

    path: Path
    format: str
    cameras: tuple[CameraCalibration, ...]
    where: str = ""  # the file(s) the poses come from, for messages (EasyMocap: extri.yml)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def __getitem__(self, name: str) -> CameraCalibration:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"{self.path}: no camera {name!r}; the file has {list(self.names)}")


def _camera(path: Path, name: str, K: Any, dist: Any, rot: Any, t_mm: Any, size: Any) -> CameraCalibration:
    """One camera, every value checked (`apsojax.cameras`' checks); errors name the file."""
    try:
        sz = None if size is None else _size(name, size)
        Kc, d, R, t = _check_camera(name, K, dist, rot, t_mm, sz)
    except ValueError as e:
        raise CalibrationError(f"{path}: {e}") from e
    return CameraCalibration(name, sz, Kc, d, R, t)


def _size(name: str, size: Any) -> tuple[int, int]:
    try:
        w, h = (float(v) for v in np.asarray(size, dtype=np.float64).ravel())
    except (TypeError, ValueError):
        raise ValueError(f"camera {name!r}: size must be [width, height], got {size!r:.80}") from None
    if not (w.is_integer() and h.is_integer() and 0 < w <= 65536 and 0 < h <= 65536):
        raise ValueError(f"camera {name!r}: size must be two positive whole numbers of pixels, got {size!r:.80}")
    return int(w), int(h)


def _unique(path: Path, cams: list[CameraCalibration], fmt: str, where: str | None = None) -> Calibration:
    if not cams:
        raise CalibrationError(f"{path}: no cameras found")
    names = [c.name for c in cams]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise CalibrationError(f"{path}: camera name(s) {dup} given more than once")
    return Calibration(path, fmt, tuple(cams), where or "")


def check_distinct(calib: Calibration, cams: SequenceABC[CameraCalibration]) -> None:
    """Refuse two of ``cams`` (the cameras an import uses) at one place looking one way
    (`apsojax.cameras.coincident_cameras`: one camera entered twice), naming the file that gives the poses."""
    pairs = coincident_cameras([c.name for c in cams], [c.R for c in cams], [c.t for c in cams])
    if pairs:
        raise CalibrationError(f"{calib.where or calib.path}: {coincident_message(pairs)}")


def read_toml(path: str | Path) -> Calibration:
    """A Pose2Sim / anipose TOML calibration (see the module docstring); translations in metres become mm."""
    path = Path(path)
    text = read_text(path, CalibrationError, "calibration file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CalibrationError(f"{path}: could not parse as TOML ({' '.join(str(e).split())})") from e
    keys = ("matrix", "distortions", "rotation", "translation")
    cams = []
    for key, entry in data.items():
        if key == "metadata" or not isinstance(entry, dict):
            continue
        if not any(k in entry for k in (*keys, "size")):
            continue
        name = entry.get("name", key)
        if not isinstance(name, str) or not name:
            raise CalibrationError(f"{path}: [{key}] 'name' must be a non-empty string, got {name!r:.80}")
        missing = [k for k in keys if k not in entry]
        if missing:
            raise CalibrationError(f"{path}: [{key}] is missing key(s) {missing}")
        if not isinstance(entry.get("fisheye", False), bool):  # "true" as a string was read as a pinhole camera
            raise CalibrationError(
                f"{path}: [{key}] 'fisheye' must be true or false (a TOML boolean), got {entry['fisheye']!r:.80}"
            )
        if entry.get("fisheye", False) is True:
            raise CalibrationError(
                f"{path}: [{key}] is a fisheye camera (fisheye = true); apsojax models pinhole cameras with "
                "OpenCV's [k1, k2, p1, p2, k3] distortion only"
            )
        try:
            t_mm = np.asarray(entry["translation"], dtype=np.float64) * 1000.0
        except (TypeError, ValueError):
            raise CalibrationError(
                f"{path}: [{key}] 'translation' must be 3 numbers (metres), got {entry['translation']!r:.80}"
            ) from None
        cams.append(
            _camera(path, name, entry["matrix"], entry["distortions"], entry["rotation"], t_mm, entry.get("size"))
        )
    if not cams:
        raise CalibrationError(
            f"{path}: no camera tables found (a Pose2Sim/anipose TOML has one [camera] table per camera with "
            "size, matrix, distortions, rotation, translation)"
        )
    return _unique(path, cams, "toml")


def _easymocap_files(path: Path) -> tuple[Path, Path]:
    if path.is_dir():
        intri, extri = path / "intri.yml", path / "extri.yml"
    elif "extri" in path.name:
        extri, intri = path, path.with_name(path.name.replace("extri", "intri"))
    else:
        intri, extri = path, path.with_name(path.name.replace("intri", "extri"))
    for p, what in ((intri, "intrinsics"), (extri, "extrinsics")):
        if not p.is_file():
            raise CalibrationError(f"{p}: EasyMocap {what} file not found (intri.yml and extri.yml go together)")
    return intri, extri


def read_easymocap(path: str | Path) -> Calibration:
    """EasyMocap ``intri.yml`` + ``extri.yml``: give either file or their folder; T in metres becomes mm."""
    intri, extri = _easymocap_files(Path(path))
    idata, edata = _read_filestorage(intri), _read_filestorage(extri)
    names = idata.get("names")
    if names is None:
        names = [k[2:] for k in idata if k.startswith("K_")]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise CalibrationError(f"{intri}: 'names' must be a list of camera names, got {names!r:.80}")
    cams = []
    for n in names:

        def get(data, file, *keys, required=True):
            for k in keys:
                if data.get(k) is not None:
                    return data[k]
            if required:
                raise CalibrationError(f"{file}: camera {n!r} is missing key {keys[0]!r}")
            return None

        K = get(idata, intri, f"K_{n}")
        dist = get(idata, intri, f"dist_{n}", f"D_{n}")
        h, w = get(idata, intri, f"H_{n}", required=False), get(idata, intri, f"W_{n}", required=False)
        size = None if h is None or w is None or int(h) <= 0 or int(w) <= 0 else (w, h)
        rot = get(edata, extri, f"Rot_{n}", f"R_{n}")
        T = get(edata, extri, f"T_{n}")
        try:
            t_mm = np.asarray(T, dtype=np.float64).reshape(-1) * 1000.0
        except (TypeError, ValueError):
            raise CalibrationError(f"{extri}: camera {n!r}: T_{n} must be 3 numbers (metres)") from None
        cams.append(_camera(intri, n, K, dist, rot, t_mm, size))
    return _unique(intri, cams, "easymocap", where=f"{extri} (with {intri.name})")


def read_qualisys(path: str | Path) -> Calibration:
    """A Qualisys ``.qca.txt`` calibration export (see the module docstring)."""
    path = Path(path)
    text = read_text(path, CalibrationError, "calibration file")
    try:
        root = ET.fromstring(text.encode("utf-8"))
    except ET.ParseError as e:
        raise CalibrationError(f"{path}: could not parse as Qualisys XML ({e})") from e
    cams = []
    for i, cam in enumerate(root.findall("cameras/camera")):
        name = cam.get("serial") or f"cam{i + 1}"
        if cam.get("active", "1") == "0":
            continue
        if cam.get("viewrotation", "0") not in ("0", "0.0"):
            raise CalibrationError(
                f"{path}: camera {name!r} has viewrotation {cam.get('viewrotation')}; rotated views are not supported"
            )
        tr, it, fov = cam.find("transform"), cam.find("intrinsic"), cam.find("fov_video")
        if tr is None or it is None or fov is None:
            raise CalibrationError(f"{path}: camera {name!r} lacks a transform, intrinsic or fov_video element")
        try:
            M = np.array([[float(tr.attrib[f"r{r}{c}"]) for c in (1, 2, 3)] for r in (1, 2, 3)])
            C = np.array([float(tr.attrib[a]) for a in "xyz"])
            left, top = float(fov.attrib["left"]), float(fov.attrib["top"])
            w, h = float(fov.attrib["right"]) - left + 1, float(fov.attrib["bottom"]) - top + 1
            res = cam.get("video_resolution")
            f = 1.0 if res in (None, "N/A", "") else int(res.rstrip("p")) / 1080.0
            fu, fv = float(it.attrib["focalLengthU"]) / 64, float(it.attrib["focalLengthV"]) / 64
            cu, cv = float(it.attrib["centerPointU"]) / 64 - left, float(it.attrib["centerPointV"]) / 64 - top
            skew = float(it.attrib.get("skew", 0.0))
            dist = [float(it.attrib.get(k, 0.0)) for k in ("radialDistortion1", "radialDistortion2")]
            dist += [float(it.attrib.get(k, 0.0)) for k in ("tangentalDistortion1", "tangentalDistortion2")]
            dist += [float(it.attrib.get("radialDistortion3", 0.0))]
        except (KeyError, ValueError) as e:
            raise CalibrationError(f"{path}: camera {name!r}: missing or unreadable attribute ({e})") from e
        K = np.array([[fu * f, skew, cu * f], [0.0, fv * f, cv * f], [0.0, 0.0, 1.0]])
        R = np.diag([1.0, -1.0, -1.0]) @ M
        cams.append(_camera(path, name, K, dist, R, -R @ C, (round(w * f), round(h * f))))
    if not cams:
        raise CalibrationError(f"{path}: no active cameras found (expected <cameras><camera ...> elements)")
    return _unique(path, cams, "qualisys")


def _from_cameras(path: Path, cams: Cameras) -> Calibration:
    K, d, R, t = (np.asarray(a, dtype=np.float64) for a in (cams.K, cams.dist, cams.R, cams.t))
    out = [CameraCalibration(n, cams.image_size, K[i], d[i], R[i], t[i]) for i, n in enumerate(cams.names)]
    return Calibration(path, "opencv", tuple(out))


def read_calibration(path: str | Path, format: str | None = None) -> Calibration:
    """Read a calibration file of any supported format (module docstring); `format` forces one of "toml",
    "easymocap", "qualisys", "opencv" (default: told apart by the name, then the content)."""
    path = Path(path)
    readers = {"toml": read_toml, "easymocap": read_easymocap, "qualisys": read_qualisys}
    if format is not None:
        if format == "opencv":
            return _from_cameras(path, load_calibration(path))
        if format not in readers:
            raise ValueError(f"format must be one of toml, easymocap, qualisys, opencv, got {format!r}")
        return readers[format](path)
    if path.is_dir():
        if (path / "intri.yml").exists() or (path / "extri.yml").exists():
            return read_easymocap(path)
        raise CalibrationError(f"{path}: a folder; give a calibration file (or a folder with intri.yml and extri.yml)")
    if not path.exists():
        raise CalibrationError(f"{path}: calibration file not found")
    name = path.name.lower()
    if name.endswith(".toml"):
        return read_toml(path)
    if name.endswith(".qca.txt") or name.endswith(".qca"):
        return read_qualisys(path)
    if re.fullmatch(r"(intri|extri)\w*\.(yml|yaml|xml)", name):
        return read_easymocap(path)
    text = read_text(path, CalibrationError, "calibration file")
    head = text.lstrip()[:2000]
    if "<calibration" in head and "<cameras" in text:
        return read_qualisys(path)
    if re.search(r"^\s*\[[^\]]+\]\s*$", text, re.M) and re.search(r"^\s*matrix\s*=", text, re.M):
        return read_toml(path)
    if head.startswith("%YAML") and re.search(r"^names\s*:", text, re.M) and re.search(r"^K_\S+\s*:", text, re.M):
        return read_easymocap(path)
    return _from_cameras(path, load_calibration(path))


# ------------------------------------------------------------------------------------------------ report


def rig_geometry(cams: SequenceABC[CameraCalibration]) -> dict[str, Any]:
    """What the cameras say about the rig, from the calibration alone.

    - `centre`: the point nearest to all optical axes in least squares (world mm), the middle of what the rig
      looks at; None with one camera or (nearly) parallel axes.
    - `up`: the mean of the cameras' image-up directions (``-R[1]``, world), unit; `up_axis`: the world axis
      (e.g. ``[0, 0, 1]``) within 30° of it, else None; `up_angle_deg`: the angle between them.
    """
    cams = list(cams)
    out: dict[str, Any] = {"centre": None}
    if len(cams) >= 2:
        A, b = np.zeros((3, 3)), np.zeros(3)
        for c in cams:
            P = np.eye(3) - np.outer(c.axis, c.axis)
            A += P
            b += P @ c.centre
        if np.linalg.cond(A) < 1e6:
            out["centre"] = np.linalg.solve(A, b)
    up = np.mean([-c.R[1] for c in cams], axis=0)
    up = up / max(np.linalg.norm(up), 1e-12)
    k = int(np.argmax(np.abs(up)))
    axis = np.zeros(3)
    axis[k] = np.sign(up[k])
    angle = math.degrees(math.acos(min(1.0, abs(float(up[k])))))
    out.update(up=up, up_axis=axis if angle <= 30.0 else None, up_angle_deg=angle)
    return out


def _project(c: CameraCalibration, X: np.ndarray) -> np.ndarray:
    rvec = cv2.Rodrigues(c.R)[0]
    uv, _ = cv2.projectPoints(np.asarray(X, np.float64).reshape(-1, 1, 3), rvec, c.t, c.K, c.dist)
    return uv.reshape(-1, 2)


def calibration_report(calib: Calibration | SequenceABC[CameraCalibration]) -> list[dict[str, Any]]:
    """Per camera: `camera`, `size`, `fx`, `fy`, `cx`, `cy`, `centre_mm` (world), and against the rig centre
    (:func:`rig_geometry`): `rig_distance_mm` (camera centre to rig centre), `axis_miss_mm` (how far the optical
    axis passes from it), `rig_depth_mm` (its depth in the camera: negative is behind) and `rig_centre_px`
    (where it projects, in pixels of the calibrated frame; a consistent calibration puts it inside every image).
    Plain Python values."""
    cams = list(calib.cameras if isinstance(calib, Calibration) else calib)
    centre = rig_geometry(cams)["centre"]
    rows = []
    for c in cams:
        row: dict[str, Any] = {
            "camera": c.name,
            "size": list(c.size) if c.size is not None else None,
            "fx": float(c.K[0, 0]),
            "fy": float(c.K[1, 1]),
            "cx": float(c.K[0, 2]),
            "cy": float(c.K[1, 2]),
            "centre_mm": [float(v) for v in c.centre],
        }
        if centre is not None:
            d = centre - c.centre
            along = float(d @ c.axis)
            row["rig_distance_mm"] = float(np.linalg.norm(d))
            row["axis_miss_mm"] = float(np.linalg.norm(d - along * c.axis))
            row["rig_depth_mm"] = float((c.R @ centre + c.t)[2])
            row["rig_centre_px"] = [float(v) for v in _project(c, centre)[0]] if row["rig_depth_mm"] > 0 else None
        rows.append(row)
    return rows


def _undistort(c: CameraCalibration, uv: np.ndarray) -> np.ndarray:
    return cv2.undistortPoints(np.asarray(uv, np.float64).reshape(-1, 1, 2), c.K, c.dist).reshape(-1, 2)


def _triangulate(cams: list[CameraCalibration], xn: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """DLT of normalised points: `xn` (C, N, 2), `seen` (C, N) → (N, 3) world, NaN with fewer than 2 views."""
    N = xn.shape[1]
    P = np.stack([np.hstack([c.R, c.t[:, None]]) for c in cams])  # (C, 3, 4)
    X = np.full((N, 3), np.nan)
    for j in range(N):
        rows = [r for i in np.flatnonzero(seen[:, j]) for r in (xn[i, j, 0] * P[i, 2] - P[i, 0],
                                                                 xn[i, j, 1] * P[i, 2] - P[i, 1])]  # fmt: skip
        if len(rows) >= 4:
            A = np.stack(rows)
            A = A / np.linalg.norm(A[:, :3], axis=1, keepdims=True).clip(1e-12)
            v = np.linalg.svd(A)[2][-1]
            if abs(v[3]) > 1e-12:
                X[j] = v[:3] / v[3]
    return X


def reprojection_errors(
    calib: Calibration | SequenceABC[CameraCalibration], points: Mapping[str, np.ndarray], *, leave_one_out=True
) -> dict[str, dict[str, float]]:
    """How well the calibration explains 2D points seen by several cameras (e.g. detected keypoints).

    `points` maps camera names to arrays (N, 2) of pixel coordinates in the calibrated frame, the same N points
    (e.g. frames x keypoints, flattened) for every camera, NaN where a camera does not see one. Each point is
    triangulated (DLT on undistorted coordinates) and reprojected; with `leave_one_out` (default) a camera's
    error is measured on points triangulated from the *other* cameras (at least 2), so that it is not hidden by
    its own vote. Returns per camera `median_px`, `p90_px` and `points` (how many entered).
    """
    cams = [c for c in (calib.cameras if isinstance(calib, Calibration) else calib) if c.name in points]
    if len(cams) < (3 if leave_one_out else 2):
        raise ValueError(f"reprojection needs {3 if leave_one_out else 2}+ cameras with points, got {len(cams)}")
    uv = np.stack([np.asarray(points[c.name], np.float64).reshape(-1, 2) for c in cams])
    seen = np.isfinite(uv).all(axis=2)
    xn = np.stack([_undistort(c, np.where(seen[i, :, None], uv[i], 0.0)) for i, c in enumerate(cams)])
    out = {}
    X_all = None if leave_one_out else _triangulate(cams, xn, seen)
    for i, c in enumerate(cams):
        if leave_one_out:
            others = seen.copy()
            others[i] = False
            X = _triangulate(cams, xn, others)
        else:
            X = X_all
        ok = seen[i] & np.isfinite(X).all(axis=1)
        ok[ok] &= (c.R @ X[ok].T + c.t[:, None])[2] > 0
        err = np.linalg.norm(_project(c, X[ok]) - uv[i, ok], axis=1) if ok.any() else np.zeros(0)
        out[c.name] = {
            "median_px": float(np.median(err)) if err.size else float("nan"),
            "p90_px": float(np.percentile(err, 90)) if err.size else float("nan"),
            "points": int(err.size),
        }
    return out


# ================================================================================================ sources
