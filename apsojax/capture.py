"""Real captures in: the calibration files of common rigs, one video (or image folder) per camera, and a
background estimated from the capture itself when no empty-scene plate exists.

Calibration files are read by :mod:`apsojax.rigcal` (re-exported here).

**Import** (:func:`import_capture`, ``apsojax import``): videos (anything OpenCV's FFmpeg decodes) or image
folders, one per camera, matched to the calibration's cameras by name (:func:`match_cameras`), written as a
DATASET.md sequence folder (grey PNGs) with its calibration, its backgrounds and a report
(``capture/report.yaml``, and ``capture/contaminated/<cam>.png``). Frames are decoded and written one at a time.

**Image sizes.** apsojax's cameras share one image size per sequence (:class:`apsojax.cameras.Cameras`), so
the import *reconciles*: every camera's frames are first brought back to the frame its calibration describes
(a video whose size differs from the calibrated one is resized when the aspect ratio is the same, its black
bands cut off when it is the calibrated frame scaled into a letterbox, as the Pose2Sim demo's 1080-wide videos
of a 1088-wide calibration are; otherwise the user says how it was made: ``fit="stretch"`` or ``"crop"``),
then scaled by ``scale`` (K scaled with it), then, when the calibrated sizes differ between cameras, padded
with black at the right and bottom to the largest (which leaves K as it is).

**Background without a plate** (:func:`median_background`): the per-pixel temporal median of at most
``background_frames`` (50) frames sampled evenly over the whole capture (not only the frames imported, so a
short import still gets a good plate); static bystanders are in it, as they should be. Where the person stayed
for most of the capture the median shows him: a pixel counts as *contaminated* when fewer than half of the
sampled frames agree with its median to within a tolerance of a few noise levels (a background seen in most
frames is matched by them; a pixel the person covered most of the time, or a moving shadow, is not), cleaned
of specks, closed, and with enclosed holes filled (the core of the person that never moved is enclosed by
the parts that did). The fraction of contaminated pixels is reported per camera, and (unless ``inpaint=False``)
they are inpainted in the plate from their surroundings, a better guess there than the person's ghost.
"""

from __future__ import annotations

import math
import os
import re
import shutil
from collections.abc import Iterator, Mapping
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from .cameras import CalibrationError, Cameras
from .rigcal import (
    Calibration,
    CameraCalibration,
    calibration_report,
    check_distinct,
    read_calibration,
    reprojection_errors,
    rig_geometry,
)
from .sequence import FPS_TEXT, Sequence, frame_rate_ok, load_sequence, write_sequence

__all__ = [
    "BACKGROUND_FRAMES",
    "Background",
    "CameraCalibration",
    "Calibration",
    "CaptureError",
    "CaptureImport",
    "calibration_report",
    "find_sources",
    "format_report",
    "import_capture",
    "match_cameras",
    "keypoint_person_mask",
    "source_to_output_pixels",
    "read_import_report",
    "median_background",
    "read_calibration",
    "reprojection_errors",
    "rig_geometry",
]

VIDEO_SUFFIXES = (
    ".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".flv", ".ts", ".mts", ".m2ts",
    ".mjpeg", ".mjpg", ".h264", ".h265", ".hevc", ".3gp", ".ogv",
)  # fmt: skip
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm", ".jp2")
BACKGROUND_FRAMES = 50
"""Default number of frames per camera the background median is taken over."""
FIT_MODES = ("auto", "letterbox", "stretch", "crop")

_SEEK_GAP = 240  # frames: a wider gap between background samples is crossed by seeking, a narrower one by decoding
_BAND_MEAN, _BAND_P99 = 16.0, 40.0  # grey levels: a letterbox band is black (H.264 rings a little at its edge)


class CaptureError(ValueError):
    """A capture folder, a video or image folder, the camera names or the frame range cannot be used."""


def _natural(s: str) -> list:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", s)]


@dataclass(eq=False)
class _Source:
    """One camera's frames: a video file or a folder of images. Frames come out grey (H, W) uint8."""

    name: str
    path: Path
    kind: str  # "video" or "images"
    files: list[Path] = field(default_factory=list)
    size: tuple[int, int] = (0, 0)
    fps: float | None = None
    count: int | None = None
    first: np.ndarray | None = None  # frame 0, grey, read by the probe

    def probe(self) -> None:
        if self.kind == "images":
            self.first = self._read_image(self.files[0])
            self.count = len(self.files)
        else:
            cap = self._open()
            try:
                n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
                fps = cap.get(cv2.CAP_PROP_FPS)
                ok, frame = cap.read()
            finally:
                cap.release()
            if not ok or frame is None:
                raise CaptureError(f"{self.path}: OpenCV opened the video but could not decode its first frame")
            self.first = _grey(frame)
            self.count = int(n) if math.isfinite(n) and n >= 1 else None
            self.fps = float(fps) if frame_rate_ok(fps) else None
        h, w = self.first.shape
        self.size = (w, h)

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise CaptureError(f"{self.path}: could not open as a video (OpenCV's FFmpeg cannot decode it)")
        return cap

    def _read_image(self, p: Path) -> np.ndarray:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CaptureError(f"{p}: could not read as an image")
        if img.dtype == np.uint16:
            img = (img // 257).astype(np.uint8)
        elif img.dtype != np.uint8:
            raise CaptureError(f"{p}: expected 8- or 16-bit pixels, got {img.dtype}")
        g = _grey(img)
        if self.first is not None and g.shape != self.first.shape:
            raise CaptureError(
                f"{p}: image is {g.shape[1]}x{g.shape[0]} but {self.files[0].name} of camera {self.name!r} is "
                f"{self.first.shape[1]}x{self.first.shape[0]}: a camera's images must share one size"
            )
        return g

    def _check(self, g: np.ndarray, index: int) -> np.ndarray:
        if g.shape != self.first.shape:
            raise CaptureError(
                f"{self.path}: frame {index} is {g.shape[1]}x{g.shape[0]}, frame 0 is {self.size[0]}x{self.size[1]}"
            )
        return g

    def frames(self, start: int = 0) -> Iterator[np.ndarray]:
        """Frames from `start` on, one at a time, until the source ends. Videos are decoded from their start
        (frames before `start` decoded and dropped), so that every camera's frame i is its i-th decoded frame."""
        if self.kind == "images":
            for p in self.files[start:]:
                yield self._read_image(p)
            return
        cap = self._open()
        try:
            for i in range(start):
                if not cap.grab():
                    return
            i = start
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    return
                yield self._check(_grey(frame), i)
                i += 1
        finally:
            cap.release()

    def samples(self, indices: list[int]) -> Iterator[tuple[int, np.ndarray]]:
        """Frames at sorted `indices` (for the background; a frame off by one after a seek does no harm):
        gaps up to `_SEEK_GAP` frames decoded through, wider ones sought."""
        if self.kind == "images":
            for i in indices:
                yield i, self._read_image(self.files[i])
            return
        cap = self._open()
        try:
            pos = 0
            for i in indices:
                if i - pos > _SEEK_GAP:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, i)
                else:
                    while pos < i and cap.grab():
                        pos += 1
                    if pos < i:
                        return
                ok, frame = cap.read()
                if not ok or frame is None:
                    return
                pos = i + 1
                yield i, self._check(_grey(frame), i)
        finally:
            cap.release()


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[:, :, 0]
    return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)


def find_sources(folder: str | Path) -> dict[str, _Source]:
    """The cameras' sources in `folder`: each video file (by suffix: .mp4, .avi, .mov, .mkv, ...) and each
    sub-folder holding image files (.png, .jpg, ...; in natural name order), named by its stem / folder name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: videos folder not found" if not folder.exists() else f"{folder}: not a folder")
    found: dict[str, _Source] = {}
    for p in sorted(folder.iterdir(), key=lambda q: _natural(q.name)):
        if p.name.startswith("."):
            continue
        if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
            src = _Source(p.stem, p, "video")
        elif p.is_dir():
            files = sorted(
                (q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES and q.name[0] != "."),
                key=lambda q: _natural(q.name),
            )
            if not files:
                continue
            src = _Source(p.name, p, "images", files)
        else:
            continue
        if src.name in found:
            raise CaptureError(f"{folder}: camera {src.name!r} twice: {found[src.name].path.name} and {p.name}")
        found[src.name] = src
    if not found:
        raise CaptureError(
            f"{folder}: no videos ({', '.join(VIDEO_SUFFIXES[:6])}, ...) or image folders found (one per camera)"
        )
    return found


RIG_MM = (200.0, 100_000.0)  # a motion-capture camera 0.2-100 m from what the rig looks at


def _check_rig_scale(path, cals, centre) -> None:
    """Camera distances no capture has: translations in the wrong unit (a hostile review: a Pose2Sim TOML in mm
    instead of metres put the cameras 3,354-3,879 m out, imported with exit 0)."""
    if centre is None:
        return
    far = {c.name: float(np.linalg.norm(c.centre - centre)) for c in cals}
    bad = {k: v for k, v in far.items() if not RIG_MM[0] <= v <= RIG_MM[1]}
    if bad:
        shown = ", ".join(f"{k} {v / 1000:.4g} m" for k, v in bad.items())
        raise CalibrationError(
            f"{path}: cameras this far from the point their axes meet ({shown}) are no capture rig's "
            f"({RIG_MM[0] / 1000:g}-{RIG_MM[1] / 1000:g} m): are the translations in the unit the format uses "
            "(metres for Pose2Sim/anipose TOML and EasyMocap, mm for apsojax YAML)?"
        )


def _check_numbering(srcs) -> None:
    """Image folders must hold the same frame numbers: a frame missing from one camera's folder would shift that
    camera's later frames by one against the others (a hostile review: imported, exit 0). Numbers are the last
    digit group of each file name; folders whose names carry none are taken in name order, as they are."""
    nums, paths = {}, {}
    for s in srcs:
        if s.kind != "images":
            continue
        d = [_digits(q.stem) for q in s.files]
        if not all(d):
            return
        nums[s.name], paths[s.name] = [x[-1] for x in d], s.path
    if len(nums) < 2:
        return
    for name, n in nums.items():
        if len(set(n)) != len(n):
            dup = next(x for x in n if n.count(x) > 1)
            raise CaptureError(f"{paths[name]}: frame number {dup} twice")
    # up to the last frame every camera has (beyond it the import stops at the shortest, as for videos)
    lim = min(max(n) for n in nums.values())
    ref_name = max(nums, key=lambda k: len(nums[k]))
    ref = {x for x in nums[ref_name] if x <= lim}
    for name, n in nums.items():
        missing = sorted(ref - set(n))
        extra = sorted({x for x in n if x <= lim} - ref)
        if missing or extra:
            path = paths[name]
            what = f"lacks frame {missing[0]}" if missing else f"has frame {extra[0]}, which {ref_name} lacks"
            raise CaptureError(
                f"{path}: {what} ({len(n)} files against {ref_name}'s {len(ref)}); the cameras' image folders must "
                "hold the same frame numbers, or a camera's later frames would pair with other frames"
            )


def _digits(s: str) -> tuple[int, ...]:
    return tuple(int(d) for d in re.findall(r"\d+", s))


def _contains(hay: str, needle: str) -> bool:
    """`needle` in `hay` (lower case) not continued by further digits on a side where needle has a digit."""
    for m in re.finditer(re.escape(needle), hay):
        a, b = m.start(), m.end()
        if needle[0].isdigit() and a > 0 and hay[a - 1].isdigit():
            continue
        if needle[-1].isdigit() and b < len(hay) and hay[b].isdigit():
            continue
        return True
    return False


def _match_level(src: str, cal: str) -> int:
    """How well a source name matches a calibration name: 4 equal, 3 equal ignoring case and separators,
    2 one inside the other, 1 the same numbers, 0 the same last number, -1 no match."""
    s, c = src.lower(), cal.lower()
    if src == cal:
        return 4
    if re.sub(r"[\W_]+", "", s) == re.sub(r"[\W_]+", "", c):
        return 3
    if _contains(c, s) or _contains(s, c):
        return 2
    ds, dc = _digits(s), _digits(c)
    if ds and ds == dc:
        return 1
    if ds and dc and ds[-1] == dc[-1]:
        return 0
    return -1


def match_cameras(
    sources: SequenceABC[str],
    calibration: SequenceABC[str],
    given: Mapping[str, str] | SequenceABC[str] | None = None,
    *,
    where: str = "the calibration",
) -> dict[str, str]:
    """Pair source names (video stems, image folders) with calibration camera names; returns {source: calib}
    in the order of `given` (else of `sources`).

    `given` may list sources to use (``"cam01"``), pairs (``"cam01=int_cam01_img"``, or a mapping), or both;
    unpaired ones are matched by name: equal, equal ignoring case and separators, one inside the other
    (``cam01`` in ``int_cam01_img``; ``cam1`` not in ``cam10``), the same numbers (``cam1`` ↔ ``camera_01``), the
    same last number. Each source takes its best-matching calibration camera; a tie, a source without a match
    or two sources taking one camera raise `CaptureError` naming them. `where` names the calibration file.
    """
    sources, calibration = list(sources), list(calibration)
    pairs: dict[str, str | None] = {}
    if given is None:
        pairs = {s: None for s in sources}
    else:
        items = (
            given.items()
            if isinstance(given, Mapping)
            else [tuple(g.split("=", 1)) if "=" in g else (g, None) for g in given]
        )
        for s, c in items:
            s = s.strip()
            if s not in sources:
                raise CaptureError(
                    f"camera {s!r} was asked for, but there is no video or image folder {s!r} (found {sources})"
                )
            if c is not None and c.strip() not in calibration:
                raise CaptureError(f"{where}: has no camera {c.strip()!r} (asked for by {s}={c}); it has {calibration}")
            if s in pairs:
                raise CaptureError(f"camera {s!r} is given twice")
            pairs[s] = None if c is None else c.strip()
        if not pairs:
            raise CaptureError("no cameras given")
    for s, c in pairs.items():
        if c is not None:
            continue
        levels = {cal: _match_level(s, cal) for cal in calibration}
        best = max(levels.values(), default=-1)
        if best < 0:
            raise CaptureError(
                f"{where}: no camera matches {s!r} (cameras: {calibration}); pair them with --cameras {s}=NAME"
            )
        tied = [cal for cal, lv in levels.items() if lv == best]
        if len(tied) > 1:
            raise CaptureError(
                f"{where}: {s!r} matches several cameras equally well: {tied}; pair them with --cameras {s}=NAME"
            )
        pairs[s] = tied[0]
    taken: dict[str, str] = {}
    for s, c in pairs.items():
        if c in taken:
            raise CaptureError(
                f"{where}: camera {c!r} matched by both {taken[c]!r} and {s!r}; pair them with --cameras SRC=NAME"
            )
        taken[c] = s
    return {s: c for s, c in pairs.items() if c is not None}


# ================================================================================================ geometry


@dataclass(frozen=True)
class _Fit:
    """How a source frame maps onto the calibrated frame: the box `src` (x0, y0, x1, y1) of the source's
    pixels covers the box `dst` of the calibrated frame's (pixel edges); the rest of that frame is black."""

    mode: str
    src: tuple[int, int, int, int]
    dst: tuple[int, int, int, int]

    def describe(self, size: tuple[int, int]) -> str:
        x0, y0, x1, y1 = self.src
        if self.mode == "same":
            return "as calibrated"
        if self.mode == "letterbox":
            bands = [f"{a} px {side}" for a, side in ((x0, "left"), (size[0] - x1, "right"), (y0, "top"),
                                                       (size[1] - y1, "bottom")) if a]  # fmt: skip
            return f"letterbox: {', '.join(bands)} bands cut"
        if self.mode == "crop":
            return "crop: padded back at the right/bottom"
        return f"{self.mode}: resized"

    def bands(self, size: tuple[int, int]) -> list[tuple[slice, slice]]:
        w, h = size
        x0, y0, x1, y1 = self.src
        boxes = [(slice(0, h), slice(0, x0)), (slice(0, h), slice(x1, w)), (slice(0, y0), slice(0, w)),
                 (slice(y1, h), slice(0, w))]  # fmt: skip
        return [b for b in boxes if b[0].stop > b[0].start and b[1].stop > b[1].start]


def _plan_fit(src: _Source, cal: tuple[int, int], fit: str, where: str) -> _Fit:
    (w, h), (W, H) = src.size, cal
    full = (0, 0, w, h)
    if (w, h) == (W, H):
        return _Fit("same", full, (0, 0, W, H))
    sx, sy = w / W, h / H
    if fit == "stretch" or (fit == "auto" and abs(sx - sy) * max(W, H) < 1.0):
        return _Fit("stretch" if fit == "stretch" else "resize", full, (0, 0, W, H))
    if fit == "crop":
        if w > W or h > H:
            raise CaptureError(
                f"{src.path}: fit 'crop' needs frames no larger than the calibrated {W}x{H}, got {w}x{h}"
            )
        return _Fit("crop", full, (0, 0, w, h))
    s = min(sx, sy)
    cw, ch = min(w, round(W * s)), min(h, round(H * s))
    ox, oy = (w - cw) // 2, (h - ch) // 2
    box = _Fit("letterbox", (ox, oy, ox + cw, oy + ch), (0, 0, W, H))
    if fit == "auto" and not _black_bands(src.first, box):
        raise CaptureError(
            f"{src.path}: frames are {w}x{h} but {where} calibrates camera {src.name!r} at {W}x{H}, another aspect "
            "ratio, and they show no letterbox's black bands; say how the video was made from the calibrated "
            "frame: fit 'stretch' (resized), 'crop' (cut at the right/bottom) or 'letterbox' (--fit)"
        )
    return box


def _black_bands(frame: np.ndarray, fit: _Fit) -> bool:
    h, w = frame.shape
    bands = fit.bands((w, h))
    if not bands:
        return False
    x0, y0, x1, y1 = fit.src
    band = np.concatenate([frame[b].ravel() for b in bands])
    inside = frame[y0:y1, x0:x1]
    return (
        float(band.mean()) <= _BAND_MEAN
        and float(np.percentile(band, 99)) <= _BAND_P99
        and float(inside.mean()) >= float(band.mean()) + 8.0
    )


@dataclass(frozen=True)
class _Target:
    """Calibrated frame → output: scaled by (sx, sy) into the top-left of a (width, height) canvas."""

    fit: _Fit
    sx: float
    sy: float
    canvas: tuple[int, int]
    box: tuple[int, int, int, int]  # where the source box lands, output pixels

    def __call__(self, grey: np.ndarray) -> np.ndarray:
        x0, y0, x1, y1 = self.fit.src
        u0, v0, u1, v1 = self.box
        crop = grey[y0:y1, x0:x1]
        size = (u1 - u0, v1 - v0)
        if (crop.shape[1], crop.shape[0]) != size:
            shrink = size[0] * size[1] < crop.shape[0] * crop.shape[1]
            crop = cv2.resize(crop, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        if self.box == (0, 0, *self.canvas):
            return np.ascontiguousarray(crop)
        out = np.zeros(self.canvas[::-1], np.uint8)
        out[v0:v1, u0:u1] = crop
        return out


def _scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the calibrated frame resized by (sx, sy) (pixel centres at integers: u' = (u + 0.5) sx - 0.5)."""
    K2 = K.copy()
    K2[0, 0] *= sx
    K2[0, 1] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


# ================================================================================================ background


@dataclass(frozen=True, eq=False)
class Background:
    """A background plate estimated from the capture.

    - `plate`: (H, W) uint8, the plate to subtract: `median`, its contaminated pixels inpainted from their
      surroundings (OpenCV's Telea inpainting) unless asked not to.
    - `median`: (H, W) uint8, the per-pixel temporal median of the samples.
    - `support`: (H, W) float32, the fraction of samples within `tolerance` grey levels of the median.
    - `contaminated`: (H, W) bool, where the median may show the person (module docstring: support below
      one half, cleaned, closed, enclosed holes filled).
    - `tolerance`: grey levels, `max(8, 4 noise)` unless given; `noise`: the robust noise level (1.4826 MAD of
      the samples' differences from the plate); `frames`: the number of samples.
    """

    plate: np.ndarray
    median: np.ndarray
    support: np.ndarray
    contaminated: np.ndarray
    tolerance: float
    noise: float
    frames: int

    @property
    def fraction(self) -> float:
        """The fraction of the image's pixels that are contaminated."""
        return float(self.contaminated.mean())


def median_background(
    samples: np.ndarray | SequenceABC[np.ndarray],
    *,
    tolerance: float | None = None,
    min_support: float = 0.5,
    inpaint: bool = True,
    exclude: np.ndarray | None = None,
    min_free: int | None = None,
) -> Background:
    """The median plate of one camera's sampled frames (T, H, W) uint8 grey, and where it may show the person.

    A pixel's plate is contaminated when fewer than `min_support` of the samples lie within `tolerance` of its
    median (a background visible in most samples is matched by most of them, within the noise); the raw mask
    is opened (specks), closed and its enclosed holes up to 2% of the image are filled (a part of the person that
    never moved, inside parts that did). With `inpaint` (default) the contaminated pixels of the plate, grown by
    a few pixels, are inpainted from their surroundings: a guess of the hidden background, smooth, which the person
    differs from more often than from his own ghost in the median (on the Pose2Sim demo at half resolution, the
    share of the keypoint skeleton's pixels that background subtraction finds rises from 0.24-0.42 to 0.30-0.59
    per camera, with fewer false pixels away from him). Memory: the samples and a few (H, W) arrays, in row
    strips.

    `exclude` ((T, H, W) bool, optional) marks the samples' pixels known to show the person (e.g.
    :func:`hull_person_masks`): the median, the noise and the support are then taken over the other samples
    only; a pixel free in fewer than `min_free` samples (default: 3, or a twentieth of them if more) keeps the
    plain median and its test (a static bystander, masked in every sample, stays in the plate).
    """
    s = np.asarray(samples) if not isinstance(samples, np.ndarray) else samples
    if s.ndim != 3 or s.dtype != np.uint8 or s.shape[0] == 0:
        raise ValueError(f"samples must be a (T, H, W) uint8 stack with T >= 1, got {s.shape} {s.dtype}")
    T, H, W = s.shape
    if exclude is not None:
        exclude = np.asarray(exclude, bool)
        if exclude.shape != s.shape:
            raise ValueError(f"exclude must be (T, H, W) like the samples {s.shape}, got {exclude.shape}")
    n_min = max(3, math.ceil(0.05 * T)) if min_free is None else max(1, int(min_free))
    plate = np.empty((H, W), np.uint8)
    free = np.full((H, W), T, np.int32)
    strip = max(1, (1 << 22) // max(1, T * W))  # rows per strip: ~4 M samples at a time
    for r in range(0, H, strip):
        plate[r : r + strip] = np.rint(np.median(s[:, r : r + strip], axis=0)).astype(np.uint8)
        if exclude is not None:
            plate[r : r + strip], free[r : r + strip] = _masked_median(
                s[:, r : r + strip], exclude[:, r : r + strip], plate[r : r + strip], n_min
            )
    step = max(1, int(math.sqrt(H * W / 250_000)))  # the noise from a grid of ~250k pixels per sample
    d = np.abs(s[:, ::step, ::step].astype(np.int16) - plate[None, ::step, ::step].astype(np.int16))
    noise = max(1.0, 1.4826 * float(np.median(d if exclude is None else d[~exclude[:, ::step, ::step]])))
    tol = float(tolerance) if tolerance is not None else max(8.0, 4.0 * noise)
    support = np.empty((H, W), np.float32)
    for r in range(0, H, strip):
        d = np.abs(s[:, r : r + strip].astype(np.int16) - plate[None, r : r + strip].astype(np.int16))
        if exclude is None:
            support[r : r + strip] = (d <= tol).mean(axis=0)
        else:
            ok = (d <= tol) & ~exclude[:, r : r + strip]
            f = free[r : r + strip]
            support[r : r + strip] = np.where(f >= n_min, ok.sum(axis=0) / np.maximum(f, 1), (d <= tol).mean(axis=0))
    raw = np.where(support < min_support, 255, 0).astype(np.uint8)
    k = max(3, round(0.01 * math.hypot(W, H))) | 1
    mask = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    mask = _fill_holes(mask, int(0.02 * H * W))
    filled = plate
    if inpaint and mask.any():
        r = max(3, round(0.005 * math.hypot(W, H)))
        grown = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * (r // 2) + 1,) * 2))
        filled = cv2.inpaint(plate, grown, r, cv2.INPAINT_TELEA)
    return Background(filled, plate, support, mask > 0, tol, noise, T)


def _masked_median(s: np.ndarray, exclude: np.ndarray, fallback: np.ndarray, n_min: int):
    """Per-pixel median of the samples `s` (T, h, W) uint8 not `exclude`d, and how many those are; `fallback`
    where fewer than `n_min`."""
    T = s.shape[0]
    v = np.sort(np.where(exclude, np.int16(512), s.astype(np.int16)), axis=0)  # excluded ones sort last
    free = (T - exclude.sum(axis=0)).astype(np.int32)
    lo = np.take_along_axis(v, np.maximum(free - 1, 0)[None] // 2, axis=0)[0]
    hi = np.take_along_axis(v, np.minimum(free // 2, T - 1)[None], axis=0)[0]
    med = ((lo.astype(np.int32) + hi + 1) // 2).clip(0, 255).astype(np.uint8)
    return np.where(free >= n_min, med, fallback), free


# OpenPose BODY_25 / BODY_25B: limbs drawn as thick lines, the torso as a quadrilateral, the head as a disc
_SKELETONS = {
    "BODY_25": ([(2, 3), (3, 4), (5, 6), (6, 7), (9, 10), (10, 11), (12, 13), (13, 14), (2, 5), (9, 12), (1, 8),
                 (0, 1), (14, 21), (14, 19), (11, 24), (11, 22), (19, 20), (22, 23)],
                [2, 5, 12, 9], [0, 15, 16, 17, 18]),
    "BODY_25B": ([(5, 7), (7, 9), (6, 8), (8, 10), (11, 13), (13, 15), (12, 14), (14, 16), (5, 6), (11, 12),
                  (17, 18), (0, 17), (15, 21), (15, 19), (16, 24), (16, 22), (19, 20), (22, 23)],
                 [5, 6, 12, 11], [0, 1, 2, 3, 4, 18]),
}  # fmt: skip


def keypoint_person_mask(people: np.ndarray, size: tuple[int, int], *, min_confidence: float = 0.1) -> np.ndarray:
    """(H, W) bool: where the people of one frame's 2D keypoints ((P, 25, 3) x, y, confidence in the output
    pixels; BODY_25 or BODY_25B, told apart by :func:`apsojax.initialise._looks_25b`) may be: each person's
    limbs as lines 0.16 of his keypoints' height thick, his torso and head filled, grown by 1% of the image
    diagonal.

    # NOTE: a generous mask only costs samples (a pixel needs a few frames free of people); a tight one leaves
    # the person in the plate. Every detected person is masked; a static bystander is masked in every frame,
    # so her pixels keep the plain median, which shows her: she stays background.
    """
    from .initialise import _looks_25b

    W, H = size
    m = np.zeros((H, W), np.uint8)
    people = np.asarray(people, np.float64)
    if people.size == 0:
        return m > 0
    limbs, torso, head = _SKELETONS["BODY_25B" if _looks_25b(people[None]) else "BODY_25"]
    for kp in people:
        ok = np.isfinite(kp).all(1) & (kp[:, 2] > min_confidence)
        if ok.sum() < 2:
            continue
        th = max(3, int(round(0.16 * np.ptp(kp[ok, 1]))))
        pt = lambda j: (int(round(kp[j, 0])), int(round(kp[j, 1])))  # noqa: E731
        for i, j in limbs:
            if ok[i] and ok[j]:
                cv2.line(m, pt(i), pt(j), 1, th)
        if ok[torso].all():
            cv2.fillConvexPoly(m, cv2.convexHull(np.array([pt(j) for j in torso], np.int32)), 1)
        for j in head:
            if ok[j]:
                cv2.circle(m, pt(j), th, 1, -1)
    k = max(3, round(0.01 * math.hypot(W, H))) | 1
    return cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0


def _fill_holes(mask: np.ndarray, max_area: int) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cv2.bitwise_not(mask), connectivity=4)
    if n <= 1:
        return mask
    h, w = mask.shape
    x, y, bw, bh, area = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3], stats[:, 4]
    hole = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h) & (area <= max_area)
    hole[0] = False
    return np.where(hole[labels], 255, mask).astype(np.uint8)


def _background_samples(s: _Source, tgt: _Target, n: int, check: bool) -> tuple[list[np.ndarray], int, list[int]]:
    """At most `n` frames of `s`, evenly spread over all of it, made output frames by `tgt`; how many of
    them fail the letterbox's black-band test (when `check`); and their frame indices. A source of unknown
    length is decoded through, keeping every k-th frame, k doubled (and every other kept frame dropped)
    whenever 2n are kept."""
    kept: list[np.ndarray] = []
    index: list[int] = []
    bad = 0
    if s.count is not None:
        for i, g in s.samples(_sample_indices(s.count, n)):
            bad += check and not _black_bands(g, tgt.fit)
            kept.append(tgt(g))
            index.append(i)
        return kept, bad, index
    k, fails = 1, []
    for i, g in enumerate(s.frames(0)):
        if i % k:
            continue
        fails.append(check and not _black_bands(g, tgt.fit))
        kept.append(tgt(g))
        index.append(i)
        if len(kept) >= 2 * n:
            kept, fails, index, k = kept[::2], fails[::2], index[::2], 2 * k
    pick = _sample_indices(len(kept), n)
    return [kept[i] for i in pick], sum(fails[i] for i in pick), [index[i] for i in pick]


def _sample_indices(count: int, n: int) -> list[int]:
    if count <= n:
        return list(range(count))
    return sorted({int(round(v)) for v in np.linspace(0, count - 1, n)})


# ================================================================================================ import


@dataclass(eq=False)
class CaptureImport:
    """What :func:`import_capture` did: the `sequence` written, per camera a report row (`cameras`: the
    calibration figures of :func:`calibration_report` and `source`, `source_size`, `fit`, `output_size`,
    `frames`, `contaminated`), `rig` (:func:`rig_geometry`, lists) and `notes`."""

    sequence: Sequence
    cameras: list[dict[str, Any]]
    rig: dict[str, Any]
    notes: list[str]

    def report(self) -> str:
        return format_report(self.cameras, self.rig, self.notes)


def format_report(rows: list[dict[str, Any]], rig: dict[str, Any] | None = None, notes=()) -> str:
    """The per-camera report as a text table (the rows of :func:`calibration_report`, or of an import)."""

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    head = ["camera", "source", "calibrated", "fx / fy px", "centre (world mm)", "to rig mm", "axis miss mm",
            "rig centre px", "fit", "output", "contaminated"]  # fmt: skip
    table = []
    for r in rows:
        size = r.get("size")
        px = r.get("rig_centre_px")
        table.append([
            r["camera"] + (f" = {r['calibration']}" if r.get("calibration") not in (None, r["camera"]) else ""),
            r.get("source", "-") + (" {}x{}".format(*r["source_size"]) if r.get("source_size") else ""),
            "{}x{}".format(*size) if size else "-",
            f"{r['fx']:.1f} / {r['fy']:.1f}",
            "({:.0f}, {:.0f}, {:.0f})".format(*r["centre_mm"]),
            f(r.get("rig_distance_mm"), ".0f"),
            f(r.get("axis_miss_mm"), ".0f"),
            "behind" if "rig_depth_mm" in r and px is None else ("-" if px is None else f"({px[0]:.0f}, {px[1]:.0f})"),
            r.get("fit", "-"),
            "{}x{}".format(*r["output_size"]) if r.get("output_size") else "-",
            f(r.get("contaminated"), ".1%"),
        ])  # fmt: skip
    keep = [i for i in range(len(head)) if any(row[i] != "-" for row in table)]
    widths = [max(len(head[i]), *(len(row[i]) for row in table)) for i in keep]
    lines = ["  ".join(head[i].ljust(w) for i, w in zip(keep, widths))]
    lines += ["  ".join(row[i].ljust(w) for i, w in zip(keep, widths)) for row in table]
    if rig:
        c, up = rig.get("centre"), rig.get("up")
        if c is not None:
            lines.append("rig centre (nearest point to the optical axes): ({:.0f}, {:.0f}, {:.0f}) mm".format(*c))
        if up is not None:
            angle = rig.get("up_angle_deg", float("nan"))
            lines.append(
                "up (the cameras' mean image-up): ({:.2f}, {:.2f}, {:.2f}), ".format(*up)
                + f"{angle:.1f} deg from the nearest world axis"
            )
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)


def _frames_arg(frames: Any) -> tuple[int, int | None]:
    if frames is None:
        return 0, None
    if isinstance(frames, str):
        parts = frames.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            a = int(parts[0]) if parts[0].strip() else 0
            b = int(parts[1]) if parts[1].strip() else None
        except ValueError:
            raise CaptureError(f"frames must be A:B (e.g. 0:100; either may be left out), got {frames!r}") from None
    elif isinstance(frames, range | slice):
        if (frames.step or 1) != 1:
            raise CaptureError(f"frames must be a contiguous range, got step {frames.step}")
        a, b = frames.start or 0, frames.stop
    else:
        try:
            a, b = frames
        except (TypeError, ValueError):
            raise CaptureError(f"frames must be (A, B), a range or 'A:B', got {frames!r:.80}") from None
    if a < 0 or (b is not None and b <= a):
        raise CaptureError(f"frames {a}:{b}: need 0 <= A < B")
    return int(a), None if b is None else int(b)


def read_import_report(sequence_dir: str | Path) -> dict | None:
    """The ``capture/report.yaml`` that :func:`import_capture` wrote into a sequence folder, or None when the
    sequence was not imported (no report); :class:`CaptureError` naming the file when it is unreadable or not
    a mapping."""
    report = Path(sequence_dir) / "capture" / "report.yaml"
    if not report.is_file():
        return None
    try:
        doc = yaml.safe_load(report.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise CaptureError(f"{report}: not readable as YAML: {' '.join(str(e).split())}") from None
    if not isinstance(doc, dict):
        raise CaptureError(f"{report}: expected a mapping (an import report), got {type(doc).__name__}")
    return doc


def _keypoint_folders(folder: str | Path, cameras: SequenceABC[str]) -> dict[str, Path]:
    """{camera: its keypoint folder}: the sub-folders of `folder` holding .json files, matched to the camera
    names like videos to calibration entries (:func:`match_cameras`); every camera needs one."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: keypoints folder not found (expected DIR/<camera>/*.json, OpenPose)")
    subs = {p.name: p for p in sorted(folder.iterdir()) if p.is_dir() and any(p.glob("*.json"))}
    if not subs:
        raise CaptureError(f"{folder}: no sub-folders with OpenPose .json files (expected DIR/<camera>/*.json)")
    pairs = {}
    for cam in cameras:
        levels = {n: _match_level(n, cam) for n in subs}
        best = max(levels.values())
        tied = [n for n, lv in levels.items() if lv == best]
        if best < 0 or len(tied) > 1:
            raise CaptureError(f"{folder}: no single keypoint folder for camera {cam!r} (folders: {sorted(subs)})")
        pairs[cam] = subs[tied[0]]
    return pairs


def _found_keypoints(videos: Path, cameras: SequenceABC[str]) -> Path | None:
    """``videos/../pose2d`` or ``videos/../pose`` when it holds a keypoint folder for every camera, else None."""
    for name in ("pose2d", "pose"):
        d = videos.resolve().parent / name
        if d.is_dir():
            try:
                _keypoint_folders(d, cameras)
            except CaptureError:
                continue
            return d
    return None


def source_to_output_pixels(points: np.ndarray, source_box, output_box) -> np.ndarray:
    """(x, y, ...) points (..., >= 2) in a source video's pixels → the imported sequence's pixels: the import
    resizes the box ``source_box`` (x0, y0, x1, y1; pixel edges) of each source frame onto ``output_box`` of the
    output frame (the report's ``source_box`` / ``output_box`` per camera). Pixel centres at integers; extra
    columns (confidence) kept. The one mapping of 2D keypoints into a sequence (the import's person masks and
    `apsojax.initialise` both use it)."""
    (x0, y0, x1, y1), (u0, v0, u1, v1) = (tuple(float(a) for a in b) for b in (source_box, output_box))
    out = np.array(points, np.float64, copy=True)
    out[..., 0] = u0 + (out[..., 0] + 0.5 - x0) * ((u1 - u0) / (x1 - x0)) - 0.5
    out[..., 1] = v0 + (out[..., 1] + 0.5 - y0) * ((v1 - v0) / (y1 - y0)) - 0.5
    return out


def _keypoint_masks(folder: Path, index: SequenceABC[int], src: _Source, tgt: _Target, canvas):
    """(T, H, W) bool person masks of one camera's background samples (frames `index`) from its keypoints."""
    from .reference import ReferenceError, read_openpose

    try:
        frames = read_openpose(folder)
    except ReferenceError as e:
        raise CaptureError(str(e)) from None
    out = np.zeros((len(index), canvas[1], canvas[0]), bool)
    for k, i in enumerate(index):
        if i >= len(frames) or len(frames[i]) == 0:
            continue
        out[k] = keypoint_person_mask(source_to_output_pixels(frames[i], tgt.fit.src, tgt.box), canvas)
    return out


def import_capture(
    videos_dir: str | Path,
    calibration: str | Path | Calibration,
    out: str | Path,
    *,
    scale: float = 1.0,
    frames: Any = None,
    cameras: Mapping[str, str] | SequenceABC[str] | None = None,
    progress: bool = True,
    fit: str = "auto",
    up: SequenceABC[float] | None = None,
    fps: float | None = None,
    name: str | None = None,
    background_frames: int = BACKGROUND_FRAMES,
    inpaint: bool = True,
    keypoints: str | Path | bool | None = None,
) -> CaptureImport:
    """Import a multi-camera capture as a sequence folder (DATASET.md) at `out`; returns a `CaptureImport`.

    **Arguments:**

    - `videos_dir`: one video per camera, or one image folder per camera (:func:`find_sources`).
    - `calibration`: a calibration file (:func:`read_calibration`) or a `Calibration`.
    - `out`: the sequence folder to create (must not exist, or be empty). It is written under a temporary name
      beside it and renamed when complete, so an interrupted import leaves nothing behind.
    - `scale`: resize factor of the images (K scaled with them), e.g. 0.5 for half resolution.
    - `frames`: (A, B), ``range(A, B)`` or ``"A:B"``: import frames A..B-1 (default: all). A video is decoded
      from its start, so frame i of every camera is its i-th frame (synchronised cameras).
    - `cameras`: which sources, and optionally their calibration names (:func:`match_cameras`); the sequence's
      cameras are named after the sources (video stems, folder names), in this order (default: natural order).
    - `fit`: how a source whose size differs from its calibrated one was made from it: "auto" (the same aspect
      ratio: resized; a letterbox with black bands: the bands cut), "letterbox", "stretch" or "crop" (module
      docstring).
    - `up`: the world's up direction (default: the cameras' mean image-up snapped to a world axis, or itself
      when no axis is within 30°).
    - `fps`: frame rate (default: the videos'; image folders need it).
    - `name`: the sequence's name (default: the folder name of `out`).
    - `background_frames`: at most this many frames per camera, evenly spread over the whole capture, make the
      median background.
    - `inpaint`: inpaint the plate where the median is contaminated (:func:`median_background`).
    - `keypoints`: optional folder of 2D keypoints per camera (OpenPose BODY_25/BODY_25B JSON, one file per
      frame in name order, in a sub-folder per camera matched by name like the videos: ``cam01/``,
      ``cam01_json/``): the people they show are left out of the background median
      (:func:`keypoint_person_mask`), so that a person who stays in the same pixels for most of the capture
      is not in the plate (on the Pose2Sim demo, tracked from the reference over frames 0-29: 174 mm with the
      plain median, 73-93 mm with the people masked out, one trial each). None (default): a Pose2Sim
      project's own keypoints are used when found beside the videos folder (``../pose2d`` or ``../pose`` with
      a sub-folder per camera), said in the notes; False: none.
    """
    out = Path(out)
    if not (isinstance(scale, int | float) and math.isfinite(scale) and 0 < scale <= 8):
        raise CaptureError(f"scale must be a number in (0, 8], got {scale!r}")
    if fit not in FIT_MODES:
        raise CaptureError(f"fit must be one of {', '.join(FIT_MODES)}, got {fit!r}")
    if not (isinstance(background_frames, int) and background_frames >= 1):
        raise CaptureError(f"background_frames must be a positive integer, got {background_frames!r}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CaptureError(f"{out}: exists and is not an empty folder; give a new folder for the sequence")
    if fps is not None and not (isinstance(fps, int | float) and frame_rate_ok(fps)):
        raise CaptureError(f"fps must be a frame rate {FPS_TEXT}, got {fps!r}")
    if up is not None:
        up_given = np.asarray(up, dtype=np.float64)
        if up_given.shape != (3,) or not np.isfinite(up_given).all() or not np.linalg.norm(up_given) > 0:
            raise CaptureError(f"up must be 3 finite numbers, not all zero, got {up!r}")
    first, last = _frames_arg(frames)
    calib = calibration if isinstance(calibration, Calibration) else read_calibration(calibration)
    found = find_sources(videos_dir)
    pairs = match_cameras(list(found), list(calib.names), cameras, where=str(calib.path))
    order = list(pairs)
    srcs = [found[s] for s in order]
    cals = [calib[pairs[s]] for s in order]
    check_distinct(calib, cals)  # the cameras used: a stale copy among the unused ones does no harm
    notes: list[str] = []
    unused = [n for n in calib.names if n not in pairs.values()]
    if unused:
        notes.append(f"calibration cameras without a video: {unused}")
    for s in srcs:
        s.probe()

    # frame rate, frame range
    rates = {s.name: s.fps for s in srcs if s.fps is not None}
    if fps is None:
        if not rates:
            raise CaptureError(f"{videos_dir}: image folders carry no frame rate; give it (fps=, --fps)")
        lo, hi = min(rates.values()), max(rates.values())
        if hi > lo * 1.01:
            raise CaptureError(f"{videos_dir}: the videos' frame rates differ ({rates}); are they synchronised?")
        fps = float(np.median(list(rates.values())))
    if len(srcs) < 2:
        raise CaptureError(
            f"{videos_dir}: {len(srcs)} camera ({srcs[0].name}); tracking needs 2 or more calibrated views"
        )
    _check_numbering(srcs)
    counts = {s.name: s.count for s in srcs if s.count is not None}
    if len(set(counts.values())) > 1:
        notes.append(f"frame counts differ between cameras {counts}; the import stops at the shortest")
    known = min(counts.values()) if counts else None
    if last is None:
        last = known
    elif known is not None and last > known:
        raise CaptureError(f"frames {first}:{last}: the capture has {known} frames ({min(counts, key=counts.get)})")
    if known is not None and first >= known:
        raise CaptureError(f"frames {first}:{last}: the capture has {known} frames")

    # geometry: each camera back to its calibrated frame, scaled, padded to one canvas
    sizes = [c.size or s.size for s, c in zip(srcs, cals)]
    unsized = [c.name for c in cals if c.size is None]
    if unsized:  # EasyMocap may leave H_/W_ out; a TOML table without `size` too: the principal point is unchecked
        notes.append(
            f"{calib.path} gives no image size for camera(s) {unsized}: their videos' sizes are taken as the "
            "calibrated ones (check that the videos are at the calibrated resolution)"
        )
    fits = [_plan_fit(s, sz, fit, str(calib.path)) for s, sz in zip(srcs, sizes)]
    scaled = [(max(1, round(w * scale)), max(1, round(h * scale))) for w, h in sizes]
    canvas = (max(w for w, _ in scaled), max(h for _, h in scaled))
    if min(canvas) < 16:
        raise CaptureError(f"scale {scale}: the images would be {canvas[0]}x{canvas[1]}, below 16 px a side")
    targets, Ks = [], []
    for f_, (W, H), (wt, ht), c in zip(fits, sizes, scaled, cals):
        sx, sy = wt / W, ht / H
        u0, v0, u1, v1 = f_.dst
        box = (round(u0 * sx), round(v0 * sy), round(u1 * sx), round(v1 * sy))
        targets.append(_Target(f_, sx, sy, canvas, box))
        Ks.append(_scaled_K(c.K, sx, sy))
    if len(set(sizes)) > 1:
        notes.append(
            f"calibrated sizes differ ({', '.join(f'{s.name} {w}x{h}' for s, (w, h) in zip(srcs, sizes))}); "
            f"smaller ones padded with black at the right/bottom to {canvas[0]}x{canvas[1]}"
        )
    try:
        cams_out = Cameras.from_opencv(order, canvas, Ks, [c.dist for c in cals], [c.R for c in cals],
                                       [c.t for c in cals])  # fmt: skip
    except ValueError as e:
        raise CalibrationError(f"{calib.path}: {e}") from e
    rig = rig_geometry(cals)
    _check_rig_scale(calib.path, cals, rig["centre"])
    if up is None:
        up_vec = rig["up_axis"] if rig["up_axis"] is not None else rig["up"]
    else:
        up_vec = up_given / np.linalg.norm(up_given)

    from tqdm.auto import tqdm

    # background: a median over samples of the whole capture, per camera (without the people where keypoints)
    if keypoints is None:  # a Pose2Sim project's layout: videos/ beside pose/ (or pose2d/) of camXX_json/ folders
        keypoints = _found_keypoints(Path(videos_dir), order)
        if keypoints is not None:
            notes.append(f"2D keypoints found in {keypoints} mask the people out of the background (--no-keypoints)")
    kp_dirs = None if keypoints in (None, False) else _keypoint_folders(keypoints, order)
    masked: list[float] = []
    backgrounds: list[Background] = []
    bar = tqdm(total=len(srcs), desc="background", unit="camera", disable=not progress)
    try:
        for s, tgt in zip(srcs, targets):
            check = tgt.fit.mode == "letterbox" and fit == "auto"
            stack, bad, index = _background_samples(s, tgt, background_frames, check)
            if not stack:
                raise CaptureError(f"{s.path}: no frame could be read for the background")
            if bad > len(stack) // 10:
                raise CaptureError(
                    f"{s.path}: frame 0 looked like a letterbox, but its bands are not black in {bad} of {len(stack)} "
                    "sampled frames; say how the video was made (--fit stretch, crop or letterbox)"
                )
            exclude = None
            if kp_dirs is not None:
                exclude = _keypoint_masks(kp_dirs[s.name], index, s, tgt, canvas)
                masked.append(float(exclude.mean()))
            backgrounds.append(median_background(np.stack(stack), inpaint=inpaint, exclude=exclude))
            del stack
            bar.update(1)
    finally:
        bar.close()

    # the frames, streamed to a temporary folder, renamed when complete
    tmp = out.parent / f".{out.name}.importing-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    ended: list[str] = []

    def stream() -> Iterator[np.ndarray]:
        its = [s.frames(first) for s in srcs]
        total = None if last is None else last - first
        with tqdm(total=total, desc="import", unit="frame", disable=not progress) as pbar:
            i = first
            while last is None or i < last:
                views = []
                for s, it, tgt in zip(srcs, its, targets):
                    g = next(it, None)
                    if g is None:
                        ended.append(f"{s.name} ended at frame {i}")
                        break
                    views.append(tgt(g))
                if len(views) < len(srcs):
                    break
                yield np.stack(views)
                pbar.update(1)
                i += 1
        for it in its:
            it.close()

    src_text = (
        f"imported by apsojax.capture from {Path(videos_dir).resolve()} ({', '.join(s.path.name for s in srcs)}) "
        f"with calibration {calib.path.resolve()} ({calib.format}); frames {first}:{'' if last is None else last}; "
        f"scale {scale:g}"
    )
    try:
        seq = write_sequence(
            tmp,
            name=name or out.resolve().name,
            fps=fps,
            cameras=cams_out,
            images=stream(),
            up=[float(v) for v in up_vec],
            backgrounds=np.stack([b.plate for b in backgrounds]),
            source=src_text,
        )
        n_frames = seq.n_frames
        if last is not None and n_frames < last - first:
            notes.append(f"only {n_frames} of frames {first}:{last} could be read ({'; '.join(ended)})")
        rows = calibration_report(cals)
        for n_, (r, s, c, sz, f_, b, tg) in enumerate(zip(rows, srcs, cals, sizes, fits, backgrounds, targets)):
            r["calibration"] = r["camera"]
            r["camera"] = s.name
            r["size"] = list(sz)
            r.update(
                source=s.path.name,
                source_size=list(s.size),
                fit=f_.describe(s.size),
                source_box=[int(v) for v in f_.src],  # source pixels (edges) resized onto output_box
                output_box=[int(v) for v in tg.box],
                output_size=list(canvas),
                frames=n_frames,
                contaminated=b.fraction,
                background_frames=b.frames,
                background_tolerance=b.tolerance,
            )
            if masked:
                r["background_person_masked"] = masked[n_]
        rig_out = {
            "centre": None if rig["centre"] is None else [float(v) for v in rig["centre"]],
            "up": [float(v) for v in rig["up"]],
            "up_angle_deg": float(rig["up_angle_deg"]),
            "up_used": [float(v) for v in up_vec],
        }
        info = tmp / "capture"
        (info / "contaminated").mkdir(parents=True)
        for s, b in zip(srcs, backgrounds):
            cv2.imwrite(str(info / "contaminated" / f"{s.name}.png"), np.where(b.contaminated, 255, 0).astype(np.uint8))
        doc = {"videos": str(Path(videos_dir).resolve()), "calibration": str(calib.path.resolve()),
               "format": calib.format, "scale": float(scale), "frames": [first, first + n_frames], "fps": fps,
               "fit": fit, "inpaint": bool(inpaint), "rig": rig_out, "cameras": rows, "notes": notes,
               "keypoints": None if keypoints in (None, False) else str(Path(keypoints).resolve())}  # fmt: skip
        (info / "report.yaml").write_text(yaml.safe_dump(doc, sort_keys=False, width=120), encoding="utf-8")
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return CaptureImport(load_sequence(out), rows, rig_out, notes)
