"""Multi-view sequence folders (`DATASET.md`, format v1): open, validate, read frames lazily, write.

```
<sequence>/
  sequence.yaml                  metadata: name, fps, frames, cameras, up, joint_names, source
  calibration.yaml               one entry per camera (`apsojax.cameras.load_calibration`)
  images/<cam>/<frame>.png       raw frames, 8-bit grey or BGR, frame = 6-digit index from 000000
  backgrounds/<cam>.png          optional: empty-scene plates
  silhouettes/<cam>/<frame>.png  optional: given foreground masks (0 / 255)
  ground_truth/joints.npy        optional: (frames, 15, 3) world mm, joint order = joint_names
```

Host side only: numpy and OpenCV, no JAX (the cameras are the one JAX object, built by `load_calibration`).
Opening a sequence checks what is cheap to check (the metadata, the calibration, every folder, the size of
frame 0 of every camera from the PNG header, the presence of the last frame, the ground truth's shape and
values); frames are read from disk when asked for, never the whole sequence at once. Every problem with the
folder raises `SequenceError` naming the file and what is wrong.
"""

from __future__ import annotations

import difflib
import math
import numbers
import os
import struct
import warnings
import zlib
from collections.abc import Iterable, Iterator
from collections.abc import Sequence as SequenceABC
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from .cameras import CalibrationError, Cameras, load_calibration, save_calibration
from .joints import JOINT_NAMES
from .yamlio import load_yaml

__all__ = [
    "JOINT_NAMES",
    "DEFAULT_JOINT_NAMES",
    "Sequence",
    "SequenceError",
    "SilhouetteError",
    "load_sequence",
    "write_sequence",
]

DEFAULT_JOINT_NAMES = JOINT_NAMES

_REQUIRED_KEYS = ("name", "fps", "frames", "cameras")
_OPTIONAL_KEYS = ("up", "joint_names", "source")
FPS_RANGE = (0.01, 10_000.0)
"""Frame rates a sequence may have (frames per second): a capture's, from a time lapse to a high-speed camera.
Beyond them the number is a mistake (a period for a rate, a stray exponent) that export would write as the
TRC/BVH rate."""
FPS_TEXT = f"from {FPS_RANGE[0]:g} to {FPS_RANGE[1]:g}"


def frame_rate_ok(fps: float) -> bool:
    """Whether the number ``fps`` is a frame rate a sequence may have (`FPS_RANGE`; NaN and inf are not). The
    callers check that it is a number, each as its input needs."""
    return math.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]


MAX_WORLD_MM = 1.0e7
"""Ground-truth coordinates beyond ±10 km are refused: not millimetres of a capture volume (and float32 keeps
a millimetre's precision only to ~16 km)."""
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class SequenceError(ValueError):
    """A sequence folder is missing a file, or a file in it is unreadable or inconsistent."""


class SilhouetteError(SequenceError):
    """A view's silhouette (given, or from background subtraction) is empty or covers most of its image
    (`apsojax.observe.silhouettes` checks); ``camera`` and ``frame`` say which view."""

    def __init__(self, message: str, camera: str | None = None, frame: int | None = None):
        super().__init__(message)
        self.camera, self.frame = camera, frame


def _frame_file(frame: int) -> str:
    return f"{frame:06d}.png"


# ----------------------------------------------------------------------------------------------- validation


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_metadata(where: Path | str, data: Any) -> dict[str, Any]:
    """Checked and normalised sequence.yaml content; `where` names the file in messages."""
    if not isinstance(data, dict):
        raise SequenceError(
            f"{where}: expected a mapping of keys (name, fps, frames, cameras, ...), got {type(data).__name__}"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in data]
    known = _REQUIRED_KEYS + _OPTIONAL_KEYS
    unknown = [str(k) for k in data if k not in known]
    # a misspelled key (`Up:`, `joint_name:`) would silently fall back to its default: refuse it, naming the
    # key it resembles; any other key is the user's own metadata, kept out of the way with a warning
    # (matched against the known keys the file lacks: `source_fps:` beside `source:` is the user's own key; a
    # key that differs from a known one only in case, `Up:` or `UP:`, is refused whichever others are there)
    absent = [c for c in known if c not in data]
    near = {
        k: [k.lower()] if k.lower() in known else difflib.get_close_matches(k.lower(), absent, n=1, cutoff=0.65)
        for k in unknown
    }
    misspelled = {k: m[0] for k, m in near.items() if m}
    if misspelled:
        listed = ", ".join(f"{k!r} (did you mean {m!r}?)" for k, m in misspelled.items())
        raise SequenceError(f"{where}: unknown key(s) {listed}; the keys are {list(known)}")
    if missing:
        raise SequenceError(f"{where}: missing required key(s) {missing}")
    if unknown:
        warnings.warn(f"{where}: ignoring unknown key(s) {unknown}; the keys are {list(known)}", stacklevel=3)
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise SequenceError(f"{where}: 'name' must be a non-empty string, got {name!r:.80}")
    if any(c in name for c in "/\\\0") or name in (".", ".."):
        # the name goes into file names (export's RUN/export/<name>_trial0.trc): a path would write elsewhere
        raise SequenceError(f"{where}: 'name' must not contain '/', '\\' or NUL nor be '.' or '..', got {name!r:.80}")
    fps = data["fps"]
    if not _is_number(fps) or not frame_rate_ok(fps):
        raise SequenceError(f"{where}: 'fps' must be a frame rate {FPS_TEXT}, got {fps!r:.80}")
    frames = data["frames"]
    if not isinstance(frames, numbers.Integral) or isinstance(frames, bool) or frames <= 0:
        raise SequenceError(f"{where}: 'frames' must be a positive integer, got {frames!r:.80}")
    cameras = data["cameras"]
    if (
        not isinstance(cameras, list)
        or not cameras
        or not all(
            isinstance(c, str) and c.strip() and c not in (".", "..") and not set(c) & {"/", "\\", "\0"}
            for c in cameras
        )
    ):
        raise SequenceError(f"{where}: 'cameras' must be a non-empty list of camera names, got {cameras!r:.80}")
    dup = sorted({c for c in cameras if cameras.count(c) > 1})
    if dup:
        raise SequenceError(f"{where}: 'cameras' lists {dup} more than once")
    up = data.get("up", [0.0, 0.0, 1.0])
    if not isinstance(up, (list, tuple)) or len(up) != 3 or not all(_is_number(v) and math.isfinite(v) for v in up):
        raise SequenceError(f"{where}: 'up' must be a list of 3 finite numbers, got {up!r:.80}")
    up = np.asarray(up, dtype=np.float64)
    up = up / max(float(np.max(np.abs(up))), 1e-300)  # scaled first: the norm of [1e308, 1e308, 0] is inf
    norm = float(np.linalg.norm(up))
    if not norm > 1e-12:
        raise SequenceError(f"{where}: 'up' must not be the zero vector")
    joint_names = data.get("joint_names", list(JOINT_NAMES))
    if not isinstance(joint_names, list) or not joint_names or not all(isinstance(j, str) and j for j in joint_names):
        raise SequenceError(f"{where}: 'joint_names' must be a non-empty list of names, got {joint_names!r:.80}")
    dup = sorted({j for j in joint_names if joint_names.count(j) > 1})
    if dup:
        raise SequenceError(f"{where}: 'joint_names' lists {dup} more than once")
    source = data.get("source", "")
    if source is None:
        source = ""
    if not isinstance(source, str):
        raise SequenceError(f"{where}: 'source' must be text, got {source!r:.80}")
    return {
        "name": name,
        "fps": float(fps),
        "frames": int(frames),
        "cameras": tuple(cameras),
        "up": up / norm,
        "joint_names": tuple(joint_names),
        "source": source,
    }


_OTHER_FORMATS = (
    (b"\xff\xd8\xff", "JPEG"),
    (b"GIF8", "GIF"),
    (b"BM", "BMP"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"RIFF", "RIFF/WebP"),
    (b"\x93NUMPY", ".npy"),
)


def _not_png(path: Path, head: bytes) -> SequenceError:
    if not head:
        return SequenceError(f"{path}: empty file (0 bytes), not a PNG image")
    kind = next((name for magic, name in _OTHER_FORMATS if head.startswith(magic)), None)
    return SequenceError(f"{path}: not a PNG file" + (f" (its content is {kind}; convert it to PNG)" if kind else ""))


def _not_special(path: Path) -> None:
    """A FIFO, socket or device where an image should be: opening it would block or read forever (a hostile
    review: a FIFO in an images folder hung `track`)."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError:
        return  # not there, or unreadable: the open that follows says which
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise SequenceError(f"{path}: not a regular file (a FIFO, socket or device); a PNG file is expected")


def _open_bytes(path: Path, n: int | None = None) -> bytes:
    """The first ``n`` bytes of ``path`` (all of it for None), or SequenceError naming the file."""
    _not_special(path)
    try:
        with open(path, "rb") as f:
            return f.read() if n is None else f.read(n)
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, not a PNG file") from None
    except OSError as e:
        raise SequenceError(f"{path}: could not read: {e.strerror or e}") from e


def _png_header(path: Path, head: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's first 26 bytes, checking it is an 8-bit grey or colour PNG."""
    if len(head) < 8 or head[:8] != _PNG_SIGNATURE:
        raise _not_png(path, head)
    if len(head) < 26 or head[12:16] != b"IHDR":
        raise SequenceError(f"{path}: truncated or corrupt PNG (no IHDR header chunk)")
    width, height = struct.unpack(">II", head[16:24])
    bit_depth, colour_type = head[24], head[25]
    if colour_type not in (0, 2, 3, 4, 6):
        raise SequenceError(f"{path}: corrupt PNG header (colour type {colour_type})")
    if bit_depth != 8:
        raise SequenceError(f"{path}: expected an 8-bit grey or colour PNG, got bit depth {bit_depth}")
    return int(width), int(height)


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) of a PNG from its header (the first 26 bytes), checking it is an 8-bit PNG."""
    return _png_header(path, _open_bytes(path, 26))


def _png_layout(path: Path) -> tuple[int, int]:
    """`_png_size`, and the file's chunk layout walked from chunk header to chunk header (8 bytes each, no
    data read): a truncated file, or one with bytes after IEND missing, is found without decoding it."""
    _not_special(path)
    try:
        with open(path, "rb") as f:
            size = _png_header(path, f.read(26))
            n, pos = os.fstat(f.fileno()).st_size, 8
            while True:
                f.seek(pos)
                head = f.read(8)
                if len(head) < 8:
                    raise SequenceError(f"{path}: truncated PNG ({n} bytes; the file ends before its IEND chunk)")
                length, kind = struct.unpack(">I4s", head)
                end = pos + 12 + length
                if end > n:
                    raise SequenceError(
                        f"{path}: truncated PNG ({n} bytes; its {kind.decode('latin-1')!r} chunk at byte {pos} "
                        f"needs {end - pos})"
                    )
                if kind == b"IEND":
                    return size
                pos = end
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, not a PNG file") from None
    except OSError as e:
        raise SequenceError(f"{path}: could not read: {e.strerror or e}") from e


def _check_png_chunks(path: Path, data: bytes) -> None:
    """Walk a PNG's chunks up to IEND, checking each one's length and CRC, so that a truncated or damaged file
    is refused here with its name (libpng would print a stray line of its own on stderr)."""
    pos, n = 8, len(data)
    while True:
        if pos + 12 > n:
            raise SequenceError(f"{path}: truncated PNG ({n} bytes; the file ends before its IEND chunk)")
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        name = kind.decode("latin-1")
        if end > n:
            raise SequenceError(
                f"{path}: truncated PNG ({n} bytes; its {name!r} chunk at byte {pos} needs {end - pos})"
            )
        if zlib.crc32(data[pos + 4 : end - 4]) != struct.unpack(">I", data[end - 4 : end])[0]:
            raise SequenceError(f"{path}: corrupt PNG (CRC mismatch in its {name!r} chunk at byte {pos})")
        if kind == b"IEND":
            return
        pos = end


def _check_size(path: Path, size: tuple[int, int], want: tuple[int, int]) -> None:
    if size != want:
        raise SequenceError(
            f"{path}: image is {size[0]}x{size[1]} (width x height) but calibration.yaml says {want[0]}x{want[1]}"
        )


def _read_grey(path: Path, want: tuple[int, int]) -> np.ndarray:
    """One PNG as (H, W) uint8 grey; BGR(A) converted with cv2; size checked against `want` (width, height)."""
    data = _open_bytes(path)
    try:
        size = _png_header(path, data[:26])
        _check_png_chunks(path, data)
    except SequenceError as e:
        raise SequenceError(str(e).replace(f"{path}: ", f"{path}: could not read as an image: ", 1)) from None
    _check_size(path, size, want)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SequenceError(f"{path}: could not read as an image: corrupt PNG data")
    if image.dtype != np.uint8:
        raise SequenceError(f"{path}: expected 8-bit pixels, got {image.dtype}")
    if image.ndim == 3:
        if image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        elif image.shape[2] == 1:
            image = image[:, :, 0]
        else:
            raise SequenceError(f"{path}: expected a grey or BGR image, got {image.shape[2]} channels")
    _check_size(path, (image.shape[1], image.shape[0]), want)
    return image


# ------------------------------------------------------------------------------------------------- Sequence


class Sequence:
    """An opened sequence folder (host side). Open one with `load_sequence(path)`.

    **Attributes:**

    - `path`: the folder (`Path`).
    - `name`, `fps`, `n_frames` (also `len(seq)`), `source`: from sequence.yaml.
    - `camera_names`: tuple, in the order of sequence.yaml; every per-camera array follows it.
    - `up`: (3,) float64 unit vector opposite to gravity, world frame.
    - `joint_names`: tuple of the ground truth's joint names (DATASET.md's 15 when not given).
    - `cameras`: `apsojax.cameras.Cameras` from calibration.yaml, in `camera_names` order.
    - `image_size`: (width, height) in pixels, shared by all cameras.
    - `ground_truth`: (frames, 15, 3) float32 world mm, memory-mapped on first use, or None.
    - `has_backgrounds`, `has_silhouettes`: whether plates / given masks exist (for every camera).
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        self.path = path
        meta_file = path / "sequence.yaml"
        if not path.is_dir():
            raise SequenceError(f"{path}: sequence folder not found")
        if not meta_file.is_file():
            raise SequenceError(f"{meta_file}: file not found (every sequence folder needs one)")
        meta = _check_metadata(meta_file, load_yaml(meta_file, SequenceError))
        self.name: str = meta["name"]
        self.fps: float = meta["fps"]
        self.n_frames: int = meta["frames"]
        self.camera_names: tuple[str, ...] = meta["cameras"]
        self.up: np.ndarray = meta["up"]
        self.joint_names: tuple[str, ...] = meta["joint_names"]
        self.source: str = meta["source"]

        calib_file = path / "calibration.yaml"
        if not calib_file.is_file():
            raise SequenceError(f"{calib_file}: file not found (every sequence folder needs one)")
        try:
            self.cameras: Cameras = load_calibration(calib_file, names=self.camera_names)
        except CalibrationError as e:
            raise SequenceError(f"{e} (sequence.yaml lists cameras {list(self.camera_names)})") from e
        self.image_size: tuple[int, int] = tuple(self.cameras.image_size)  # type: ignore[assignment]

        last = self.n_frames - 1
        for cam in self.camera_names:
            folder = path / "images" / cam
            if not folder.is_dir():
                raise SequenceError(f"{folder}: image folder of camera {cam!r} not found")
            first = folder / _frame_file(0)
            _check_size(first, _png_size(first), self.image_size)
            _not_special(folder / _frame_file(last))
            if not (folder / _frame_file(last)).is_file():
                raise SequenceError(
                    f"{folder / _frame_file(last)}: file not found, but {meta_file} says frames: {self.n_frames}"
                )

        self.has_backgrounds: bool = (path / "backgrounds").is_dir()
        if self.has_backgrounds:
            for cam in self.camera_names:
                plate = self._background_file(cam)
                if not plate.is_file():
                    raise SequenceError(
                        f"{plate}: background plate of camera {cam!r} not found (backgrounds/ must hold one per camera)"
                    )
                _check_size(plate, _png_size(plate), self.image_size)
        self.has_silhouettes: bool = (path / "silhouettes").is_dir()
        if self.has_silhouettes:
            for cam in self.camera_names:
                first = path / "silhouettes" / cam / _frame_file(0)
                if not first.parent.is_dir():
                    raise SequenceError(
                        f"{first.parent}: silhouette folder of camera {cam!r} not found "
                        "(silhouettes/ must hold one per camera)"
                    )
                _check_size(first, _png_size(first), self.image_size)

        self._gt_file = path / "ground_truth" / "joints.npy"
        self._ground_truth: np.ndarray | None = None
        if self._gt_file.exists():
            self._check_ground_truth()
        self._backgrounds: np.ndarray | None = None

    # -------------------------------------------------------------------------------------------- helpers

    def _background_file(self, cam: str) -> Path:
        return self.path / "backgrounds" / f"{cam}.png"

    def _open_ground_truth(self) -> np.ndarray:
        head = _open_bytes(self._gt_file, 6)
        if head != b"\x93NUMPY":
            what = "empty file (0 bytes)" if not head else "no .npy header (write it with numpy.save)"
            raise SequenceError(f"{self._gt_file}: could not read as a .npy array: {what}")
        try:
            return np.load(self._gt_file, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise SequenceError(f"{self._gt_file}: could not read as a .npy array: {e}") from e

    def _check_ground_truth(self) -> None:
        gt = self._open_ground_truth()
        want = (self.n_frames, 15, 3)
        if gt.shape != want:
            raise SequenceError(f"{self._gt_file}: shape {gt.shape}, expected (frames, 15, 3) = {want}")
        if not (np.issubdtype(gt.dtype, np.floating) or np.issubdtype(gt.dtype, np.integer)):
            raise SequenceError(f"{self._gt_file}: expected a float array, got dtype {gt.dtype}")
        a = np.asarray(gt, dtype=np.float64)  # float16's spread of 15 joints overflows to inf, with a warning
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a).all(axis=2))
            raise SequenceError(
                f"{self._gt_file}: non-finite values (NaN or inf), first at frame {bad[0][0]}, joint {bad[0][1]}"
            )
        far = np.argwhere((np.abs(a) > MAX_WORLD_MM).any(axis=2))
        if far.size:
            f, j = far[0]
            raise SequenceError(
                f"{self._gt_file}: frame {f}, joint {j} is {a[f, j].tolist()}: beyond ±{MAX_WORLD_MM:g} mm, "
                "not world millimetres"
            )
        spread = np.ptp(a, axis=1).max(axis=1) if a.size else np.zeros(0)  # (frames,) extent of the 15 joints
        flat = np.flatnonzero(spread < 1.0)
        if flat.size:
            raise SequenceError(
                f"{self._gt_file}: frame {flat[0]} has all 15 joints at one point {a[flat[0], 0].tolist()} "
                f"(within 1 mm; {flat.size} such frame(s)): not a body"
            )
        if len(self.joint_names) != 15:
            raise SequenceError(
                f"{self.path / 'sequence.yaml'}: 'joint_names' has {len(self.joint_names)} names, but "
                f"{self._gt_file} holds 15 joints"
            )

    def _frame_index(self, frame: int) -> int:
        if not isinstance(frame, numbers.Integral) or isinstance(frame, bool):
            raise TypeError(f"frame index must be an integer, got {frame!r}")
        if not -self.n_frames <= frame < self.n_frames:
            raise IndexError(f"frame {frame} out of range for {self.n_frames} frames of {self.path}")
        return int(frame) % self.n_frames

    def _camera_index(self, camera: str | int) -> int:
        if isinstance(camera, str):
            if camera not in self.camera_names:
                raise KeyError(f"no camera {camera!r} in {self.path}; cameras are {list(self.camera_names)}")
            return self.camera_names.index(camera)
        if isinstance(camera, numbers.Integral) and not isinstance(camera, bool):
            if not -len(self.camera_names) <= camera < len(self.camera_names):
                raise IndexError(f"camera index {camera} out of range for {len(self.camera_names)} cameras")
            return int(camera) % len(self.camera_names)
        raise TypeError(f"camera must be a name or an index, got {camera!r}")

    # --------------------------------------------------------------------------------------------- public

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        w, h = self.image_size
        return (
            f"Sequence({self.name!r}, {self.n_frames} frames at {self.fps:g} fps, cameras "
            f"{list(self.camera_names)}, {w}x{h}, path={str(self.path)!r})"
        )

    @property
    def ground_truth(self) -> np.ndarray | None:
        """(frames, 15, 3) float32 joints, world mm, order `joint_names`; memory-mapped (read-only) when the
        file is float32, converted once otherwise; None when the sequence has no ground truth."""
        if self._ground_truth is None and self._gt_file.exists():
            gt = self._open_ground_truth()
            self._ground_truth = gt if gt.dtype == np.float32 else np.asarray(gt, dtype=np.float32)
        return self._ground_truth

    def check_frames(self, start: int = 0, stop: int | None = None, missing_views: str = "error") -> list[str]:
        """Check that every image (and given silhouette) of frames ``start .. stop-1`` (default: all) is there
        and is a complete 8-bit PNG of the calibrated size, from the files' header and chunk headers (no
        decoding); raises `SequenceError` naming the first bad file. Damaged pixel data (a CRC mismatch) is
        found when the frame is read.

        With ``missing_views="skip"`` (`apsojax.observe.ObserveConfig.missing_views`) a bad file only raises
        when its frame keeps fewer than `apsojax.observe.MIN_VIEWS` good views; the bad files' lines are
        returned (tracking skips those views)."""
        if missing_views not in ("error", "skip"):
            raise ValueError(f"missing_views must be 'error' or 'skip', got {missing_views!r}")
        return _check_frame_files(self, range(self.n_frames)[slice(start, stop)], missing_views == "skip")

    def image(self, frame: int, camera: str | int) -> np.ndarray:
        """One view of one frame, (H, W) uint8 grey; `camera` is a name or an index into `camera_names`."""
        cam = self.camera_names[self._camera_index(camera)]
        f = self._frame_index(frame)
        return _read_grey(self.path / "images" / cam / _frame_file(f), self.image_size)

    def images(self, frame: int) -> np.ndarray:
        """All views of one frame, (C, H, W) uint8 grey, in `camera_names` order."""
        f = self._frame_index(frame)
        return np.stack(
            [_read_grey(self.path / "images" / cam / _frame_file(f), self.image_size) for cam in self.camera_names]
        )

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Iterator[tuple[int, np.ndarray]]:
        """Iterate `(frame, images)` over `range(start, stop, step)` (stop defaults to `n_frames`), reading
        each frame's (C, H, W) images from disk only when it is reached."""
        indices = range(self.n_frames)[slice(start, stop, step)]
        for f in indices:
            yield f, self.images(f)

    def backgrounds(self) -> np.ndarray | None:
        """The empty-scene plates, (C, H, W) uint8 grey (read once, then cached read-only), or None."""
        if not self.has_backgrounds:
            return None
        if self._backgrounds is None:
            plates = np.stack([_read_grey(self._background_file(c), self.image_size) for c in self.camera_names])
            plates.flags.writeable = False
            self._backgrounds = plates
        return self._backgrounds

    def silhouettes(self, frame: int) -> np.ndarray | None:
        """The given foreground masks of one frame, (C, H, W) uint8 0 / 255, or None when there are none.

        Pixels above 127 are foreground (masks stored as 0 / 1 are read as such too)."""
        if not self.has_silhouettes:
            return None
        return np.stack([self.silhouette(frame, c) for c in range(len(self.camera_names))])

    def silhouette(self, frame: int, camera: str | int) -> np.ndarray | None:
        """One view's given foreground mask, (H, W) uint8 0 / 255 (as `silhouettes`), or None without masks."""
        if not self.has_silhouettes:
            return None
        cam = self.camera_names[self._camera_index(camera)]
        m = _read_grey(self.path / "silhouettes" / cam / _frame_file(self._frame_index(frame)), self.image_size)
        return np.where(m > (0 if m.max() <= 1 else 127), 255, 0).astype(np.uint8)


def _check_frame_files(seq: Sequence, frames: Iterable[int], skip: bool = False) -> list[str]:
    """Every image (and given silhouette) of ``frames`` exists, is an 8-bit PNG of the sequence's size and is
    complete (`_png_layout`: its header and chunk headers, no pixel data), so that most damage is found before
    tracking starts rather than at the frame. With ``skip``, a frame's bad views are collected (and returned)
    unless fewer than `apsojax.observe.MIN_VIEWS` good ones remain."""
    from .observe import MIN_VIEWS

    meta_file = seq.path / "sequence.yaml"
    bad: list[str] = []
    for f in frames:
        lost = []
        for cam in seq.camera_names:
            for kind in ("images", "silhouettes") if seq.has_silhouettes else ("images",):
                p = seq.path / kind / cam / _frame_file(f)
                try:
                    if not p.exists():
                        raise SequenceError(
                            f"{p}: file not found ({kind} of camera {cam!r}, frame {f}; {meta_file} says frames: "
                            f"{seq.n_frames})"
                        )
                    _check_size(p, _png_layout(p), seq.image_size)
                except SequenceError as e:
                    if not skip:
                        raise
                    lost.append(str(e))
                    break  # the view is lost: its mask does not matter
        usable = len(seq.camera_names) - len(lost)
        if lost and usable < MIN_VIEWS:
            raise SequenceError(
                f"{seq.path}: frame {f}: only {usable} of {len(seq.camera_names)} views usable, and tracking needs "
                f"at least {MIN_VIEWS} (observe.missing_views: skip); lost: {' | '.join(lost)}"
            )
        bad += lost
    return bad


def load_sequence(path: str | Path) -> Sequence:
    """Open and validate a sequence folder (DATASET.md); raises `SequenceError` naming the file at fault."""
    return Sequence(path)


# ---------------------------------------------------------------------------------------------------- writing


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write PNG")


def _check_views(what: str, a: Any, shape: tuple[int, int, int]) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != shape or a.dtype != np.uint8:
        raise ValueError(f"{what}: expected (C, H, W) = {shape} uint8, got {a.shape} {a.dtype}")
    return a


def write_sequence(
    path: str | Path,
    *,
    name: str,
    fps: float,
    cameras: Cameras,
    images: Iterable[np.ndarray],
    up: SequenceABC[float] = (0.0, 0.0, 1.0),
    joint_names: SequenceABC[str] = DEFAULT_JOINT_NAMES,
    backgrounds: np.ndarray | None = None,
    silhouettes: Iterable[np.ndarray] | None = None,
    joints: np.ndarray | None = None,
    source: str = "",
) -> Sequence:
    """Write a sequence folder (DATASET.md) and return it opened.

    **Arguments:**

    - `path`: the folder; it must not exist yet or be empty.
    - `name`, `fps`, `up`, `joint_names`, `source`: sequence.yaml metadata.
    - `cameras`: the calibration (written to calibration.yaml); its names are the sequence's cameras.
    - `images`: an iterable of (C, H, W) uint8 grey frames, consumed one at a time (a generator streams a long
      sequence to disk); the number of frames is the number it yields.
    - `backgrounds`: optional (C, H, W) uint8 plates.
    - `silhouettes`: optional iterable of (C, H, W) uint8 masks, one per frame, consumed alongside `images`.
    - `joints`: optional (frames, 15, 3) ground truth, world mm (stored float32).
    """
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise FileExistsError(f"{path}: exists and is not an empty folder; write_sequence does not overwrite")
    if not isinstance(cameras, Cameras):
        raise TypeError(f"cameras must be an apsojax.cameras.Cameras, got {type(cameras).__name__}")
    meta_in = {
        "name": name,
        "fps": float(fps) if _is_number(fps) else fps,
        "frames": 1,  # checked for real once the images are written
        "cameras": list(cameras.names),
        "up": [float(v) if _is_number(v) else v for v in up],
        "joint_names": list(joint_names),
        "source": source,
    }
    _check_metadata("write_sequence", meta_in)
    if joints is not None and len(meta_in["joint_names"]) != 15:
        raise ValueError(f"joint_names: ground truth holds 15 joints, got {len(meta_in['joint_names'])} names")
    width, height = cameras.image_size
    shape = (len(cameras.names), height, width)
    if backgrounds is not None:
        backgrounds = _check_views("backgrounds", backgrounds, shape)

    path.mkdir(parents=True, exist_ok=True)
    save_calibration(path / "calibration.yaml", cameras)
    for cam in cameras.names:
        (path / "images" / cam).mkdir(parents=True, exist_ok=True)
        if silhouettes is not None:
            (path / "silhouettes" / cam).mkdir(parents=True, exist_ok=True)
    if backgrounds is not None:
        (path / "backgrounds").mkdir(exist_ok=True)
        for cam, plate in zip(cameras.names, backgrounds):
            _write_png(path / "backgrounds" / f"{cam}.png", plate)

    masks = iter(silhouettes) if silhouettes is not None else None
    n = 0
    for frame in images:
        frame = _check_views(f"images[{n}]", frame, shape)
        for cam, view in zip(cameras.names, frame):
            _write_png(path / "images" / cam / _frame_file(n), view)
        if masks is not None:
            try:
                mask = _check_views(f"silhouettes[{n}]", next(masks), shape)
            except StopIteration:
                raise ValueError(f"silhouettes: ran out after {n} frames, but images has more") from None
            for cam, view in zip(cameras.names, mask):
                _write_png(path / "silhouettes" / cam / _frame_file(n), np.where(view > 127, 255, 0).astype(np.uint8))
        n += 1
    if n == 0:
        raise ValueError("images: no frames given")
    if masks is not None and next(masks, None) is not None:
        raise ValueError(f"silhouettes: more frames than the {n} of images")
    if joints is not None:
        joints = np.asarray(joints, dtype=np.float32)
        if joints.shape != (n, 15, 3) or not np.isfinite(joints).all():
            raise ValueError(f"joints: expected finite (frames, 15, 3) = {(n, 15, 3)}, got {joints.shape}")
        (path / "ground_truth").mkdir(exist_ok=True)
        np.save(path / "ground_truth" / "joints.npy", joints)

    meta = {**meta_in, "frames": n}
    # sequence.yaml last: a folder whose writing was interrupted does not open as a sequence.
    text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=None, width=120, allow_unicode=True)
    (path / "sequence.yaml").write_text(text, encoding="utf-8")
    return load_sequence(path)
