"""Motion-capture input: a BVH reader, forward kinematics and the 15 evaluation joints (host side, numpy).

The bundled CMU clips (``apsojax/data/cmu``) are BVH files: a joint hierarchy (offsets, per-joint channel lists
in the file's own order) followed by one line of channel values per frame.  This module

- parses them (:func:`load_bvh` -> :class:`BVH`), with a :class:`BVHError` naming the file and line on bad input;
- runs forward kinematics in BVH units and axes (:meth:`BVH.world_positions`, :meth:`BVH.end_site_positions`);
- maps the skeleton onto the 15 joints of ``DATASET.md`` in the dataset world frame (right-handed, Z up, mm):
  :func:`joints15`;
- resamples joint trajectories to another frame rate (:func:`resample`, linear interpolation) and bundles that
  as :func:`load_clip`; :func:`speeds` gives the mean joint speed per frame.

Rotation convention (BVH): a joint with channels ``c1 c2 c3`` (e.g. ``Zrotation Yrotation Xrotation``) has the
local rotation ``R = R_c1 @ R_c2 @ R_c3`` (angles in degrees), applied to column vectors; a joint's world
position is ``p_parent + G_parent @ offset`` with ``G_j = G_parent @ R_j``.  Position channels are added to the
joint's offset.  This reproduces ``example_walk/ground_truth/joints.npy`` from ``02_01.bvh`` (see the tests).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .joints import JOINT_NAMES

__all__ = [
    "BVHError",
    "BVH",
    "load_bvh",
    "skeleton_kind",
    "joints15",
    "resample",
    "load_clip",
    "speeds",
    "JOINT_NAMES",
    "CMU_UNIT_MM",
]

#: Millimetres per CMU length unit (0.056444 m).
CMU_UNIT_MM = 56.444

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_LOOKUP = {c.lower(): c for c in _CHANNEL_NAMES}


class BVHError(ValueError):
    """A BVH file is missing, malformed or lacks a joint that is needed; the message names the file."""


# ----------------------------------------------------------------------------------------------------------------
# Data structure
# ----------------------------------------------------------------------------------------------------------------


@dataclass
class BVH:
    """A parsed BVH file.

    Attributes:
        joint_names: joint names in file (depth-first) order; the root first.
        parents: parent index per joint (-1 for the root); parents always precede their children.
        offsets: (J, 3) joint offsets from the parent, BVH units.
        channels: per joint, its channel names in the file's order (e.g. ``("Zrotation", "Xrotation",
            "Yrotation")``); may be empty.
        channel_index: per joint, the column of its first channel in ``motion`` (-1 when it has none).
        end_sites: ``{joint index: (3,) offset}`` of the ``End Site`` under that joint (BVH units).
        frame_time: seconds per frame.
        motion: (frames, total channels) float64 values, degrees for rotations, BVH units for positions.
        path: the file it was read from (for messages), or ``None``.
    """

    joint_names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    channel_index: list[int]
    end_sites: dict[int, np.ndarray]
    frame_time: float
    motion: np.ndarray
    path: str | None = field(default=None, repr=False)

    # -- basic properties -------------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_channels(self) -> int:
        return int(sum(len(c) for c in self.channels))

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``, snapped to a whole number when within 1e-4 of it (the CMU
        files write ``Frame Time: .0083333``, i.e. 120.0005 fps, meaning 120)."""
        f = 1.0 / self.frame_time
        r = round(f)
        return float(r) if r > 0 and abs(f - r) <= 1e-4 * f else f

    def index(self, name: str) -> int:
        """Index of joint ``name``; :class:`BVHError` when the skeleton has no such joint."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise BVHError(f"{self.path or '<bvh>'}: no joint named {name!r}") from None

    # -- forward kinematics -----------------------------------------------------------------------------------
    def _frame_indices(self, frames) -> np.ndarray:
        if frames is None:
            return np.arange(self.n_frames)
        if isinstance(frames, slice):
            return np.arange(self.n_frames)[frames]
        idx = np.asarray(frames, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < -self.n_frames or idx.max() >= self.n_frames):
            raise IndexError(f"{self.path or '<bvh>'}: frame index out of range 0..{self.n_frames - 1}")
        return idx

    def _kinematics(self, frames=None) -> tuple[np.ndarray, np.ndarray]:
        """World positions (F, J, 3) and world rotations (F, J, 3, 3) of every joint."""
        idx = self._frame_indices(frames)
        mot = self.motion[idx]
        nf = mot.shape[0]
        nj = self.n_joints
        pos = np.zeros((nf, nj, 3))
        rot = np.zeros((nf, nj, 3, 3))
        for j in range(nj):
            local_t = np.broadcast_to(self.offsets[j], (nf, 3)).copy()
            local_r = np.broadcast_to(np.eye(3), (nf, 3, 3)).copy()
            c0 = self.channel_index[j]
            for k, ch in enumerate(self.channels[j]):
                v = mot[:, c0 + k]
                axis = "XYZ".index(ch[0])
                if ch.endswith("position"):
                    local_t[:, axis] += v
                else:
                    local_r = local_r @ _axis_rotation(axis, np.deg2rad(v))
            p = self.parents[j]
            if p < 0:
                pos[:, j] = local_t
                rot[:, j] = local_r
            else:
                pos[:, j] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
                rot[:, j] = rot[:, p] @ local_r
        return pos, rot

    def world_positions(self, frames=None) -> np.ndarray:
        """Forward kinematics: (F, J, 3) joint positions in BVH units and axes.

        ``frames``: ``None`` (all), a slice, or a sequence of frame indices (frame 0 is the file's first
        motion line; in the CMU files that is a rest pose).
        """
        return self._kinematics(frames)[0]

    def end_site_positions(self, frames=None) -> dict[int, np.ndarray]:
        """``{joint index: (F, 3)}`` world positions of each joint's ``End Site`` (BVH units and axes)."""
        pos, rot = self._kinematics(frames)
        return {j: pos[:, j] + rot[:, j] @ off for j, off in self.end_sites.items()}

    def positions_with_end_sites(self, frames=None) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Joint positions (F, J, 3) and end-site positions in one forward-kinematics pass."""
        pos, rot = self._kinematics(frames)
        ends = {j: pos[:, j] + rot[:, j] @ off for j, off in self.end_sites.items()}
        return pos, ends


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) right-handed rotations by ``angle`` (radians) about axis 0/1/2 (x/y/z), column-vector form."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., k, k] = c
    r[..., i, k] = -s
    r[..., k, i] = s
    return r


# ----------------------------------------------------------------------------------------------------------------
# Parser
# ----------------------------------------------------------------------------------------------------------------


class _Tokens:
    """Whitespace tokens with their line numbers."""

    def __init__(self, lines: Sequence[str], name: str):
        self.name = name
        self.toks: list[tuple[str, int]] = []
        for ln, line in enumerate(lines, start=1):
            for t in line.split():
                # braces glued to words ("{" or "}" adjacent) are split off
                while t:
                    if t[0] in "{}":
                        self.toks.append((t[0], ln))
                        t = t[1:]
                        continue
                    cut = min([p for p in (t.find("{"), t.find("}")) if p >= 0], default=len(t))
                    self.toks.append((t[:cut], ln))
                    t = t[cut:]
        self.i = 0
        self.last_line = len(lines)

    def peek(self) -> str | None:
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def line(self) -> int:
        return self.toks[self.i][1] if self.i < len(self.toks) else self.last_line

    def next(self, what: str) -> str:
        if self.i >= len(self.toks):
            raise BVHError(
                f"{self.name}: unexpected end of file in the hierarchy (expected {what}); the file looks truncated"
            )
        t = self.toks[self.i][0]
        self.i += 1
        return t

    def expect(self, word: str) -> None:
        ln = self.line()
        t = self.next(repr(word))
        if t.upper() != word.upper():
            raise BVHError(f"{self.name}, line {ln}: expected {word!r}, found {t!r}")

    def number(self, what: str) -> float:
        ln = self.line()
        t = self.next(what)
        try:
            return float(t)
        except ValueError:
            raise BVHError(f"{self.name}, line {ln}: expected a number for {what}, found {t!r}") from None


def load_bvh(path: str | os.PathLike) -> BVH:
    """Read a BVH file (any channel order, ``End Site`` blocks, CRLF or LF line ends, tabs or spaces).

    Raises :class:`BVHError` (naming the file, and the line where it applies) for a missing or unreadable
    file, a truncated or malformed hierarchy, a ``Frames:`` count that does not match the motion lines,
    non-numeric motion values, or a motion line with the wrong number of values.
    """
    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise BVHError(f"{name}: BVH file not found")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise BVHError(f"{name}: cannot read BVH file ({e})") from e
    lines = text.splitlines()

    # Split hierarchy / motion at the MOTION line.
    motion_line = None
    for ln, line in enumerate(lines):
        if line.strip().upper() == "MOTION":
            motion_line = ln
            break
    head_lines = lines if motion_line is None else lines[:motion_line]
    tk = _Tokens(head_lines, name)
    if tk.peek() is None:
        raise BVHError(f"{name}: empty file, not a BVH file")
    tk.expect("HIERARCHY")

    joint_names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    channel_index: list[int] = []
    end_sites: dict[int, np.ndarray] = {}
    n_ch = 0

    def parse_offset() -> np.ndarray:
        tk.expect("OFFSET")
        return np.array([tk.number("OFFSET x"), tk.number("OFFSET y"), tk.number("OFFSET z")])

    def parse_joint(jname: str, parent: int, line: int) -> None:
        nonlocal n_ch
        j = len(joint_names)
        if jname in joint_names:
            raise BVHError(f"{name}, line {line}: duplicate joint name {jname!r}")
        joint_names.append(jname)
        parents.append(parent)
        tk.expect("{")
        offsets.append(parse_offset())
        chans: tuple[str, ...] = ()
        if (tk.peek() or "").upper() == "CHANNELS":
            tk.next("CHANNELS")
            ln = tk.line()
            cnt_tok = tk.next("channel count")
            try:
                cnt = int(cnt_tok)
            except ValueError:
                raise BVHError(f"{name}, line {ln}: expected a channel count, found {cnt_tok!r}") from None
            if cnt < 0 or cnt > 6:
                raise BVHError(f"{name}, line {ln}: bad channel count {cnt} for joint {jname!r}")
            cl = []
            for _ in range(cnt):
                ln = tk.line()
                c = tk.next("channel name")
                canon = _CHANNEL_LOOKUP.get(c.lower())
                if canon is None:
                    raise BVHError(f"{name}, line {ln}: unknown channel {c!r} for joint {jname!r}")
                cl.append(canon)
            chans = tuple(cl)
        channels.append(chans)
        channel_index.append(n_ch if chans else -1)
        n_ch += len(chans)
        while True:
            ln = tk.line()
            t = tk.next("JOINT, End Site or '}'")
            tu = t.upper()
            if tu == "}":
                return
            if tu == "JOINT":
                ln2 = tk.line()
                parse_joint(tk.next("joint name"), j, ln2)
            elif tu == "END":
                tk.expect("Site")
                tk.expect("{")
                off = parse_offset()
                tk.expect("}")
                if j in end_sites:
                    raise BVHError(f"{name}, line {ln}: joint {jname!r} has more than one End Site")
                end_sites[j] = off
            else:
                raise BVHError(f"{name}, line {ln}: expected JOINT, End Site or '}}', found {t!r}")

    ln = tk.line()
    t = tk.next("ROOT")
    if t.upper() != "ROOT":
        raise BVHError(f"{name}, line {ln}: expected ROOT, found {t!r}")
    ln = tk.line()
    parse_joint(tk.next("root name"), -1, ln)
    if tk.peek() is not None:
        if tk.peek().upper() == "ROOT":
            raise BVHError(f"{name}, line {tk.line()}: more than one ROOT is not supported")
        raise BVHError(f"{name}, line {tk.line()}: unexpected {tk.peek()!r} after the hierarchy")
    if motion_line is None:
        raise BVHError(f"{name}: no MOTION section (the file looks truncated)")

    # Motion header: "Frames: N" and "Frame Time: t" (tolerating extra spaces / tabs / "Frames:N").
    rest = lines[motion_line + 1 :]
    pos = 0

    def header(key: str) -> tuple[str, int]:
        nonlocal pos
        while pos < len(rest) and not rest[pos].strip():
            pos += 1
        if pos >= len(rest):
            raise BVHError(f"{name}: missing '{key}:' line after MOTION (the file looks truncated)")
        line = rest[pos].strip()
        ln = motion_line + 2 + pos
        k, sep, val = line.partition(":")
        if not sep or " ".join(k.split()).lower() != key.lower():
            raise BVHError(f"{name}, line {ln}: expected '{key}:', found {line[:60]!r}")
        pos += 1
        return val.strip(), ln

    val, ln = header("Frames")
    try:
        n_frames = int(val)
    except ValueError:
        raise BVHError(f"{name}, line {ln}: bad frame count {val!r}") from None
    if n_frames < 0:
        raise BVHError(f"{name}, line {ln}: negative frame count {n_frames}")
    val, ln = header("Frame Time")
    try:
        frame_time = float(val)
    except ValueError:
        raise BVHError(f"{name}, line {ln}: bad frame time {val!r}") from None
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise BVHError(f"{name}, line {ln}: frame time must be positive, got {val!r}")

    data_lines = [(motion_line + 2 + pos + i, s) for i, s in enumerate(rest[pos:]) if s.strip()]
    if len(data_lines) != n_frames:
        raise BVHError(
            f"{name}: header says Frames: {n_frames} but the file has {len(data_lines)} motion "
            f"lines" + (" (truncated?)" if len(data_lines) < n_frames else "")
        )
    motion = np.empty((n_frames, n_ch))
    for f, (ln, s) in enumerate(data_lines):
        vals = s.split()
        if len(vals) != n_ch:
            raise BVHError(f"{name}, line {ln}: frame {f} has {len(vals)} values, expected {n_ch} (one per channel)")
        try:
            motion[f] = [float(v) for v in vals]
        except ValueError:
            bad = next(v for v in vals if not _is_float(v))
            raise BVHError(f"{name}, line {ln}: non-numeric motion value {bad!r} in frame {f}") from None
    if not np.all(np.isfinite(motion)):
        f = int(np.nonzero(~np.isfinite(motion).all(axis=1))[0][0])
        raise BVHError(f"{name}, line {data_lines[f][0]}: non-finite motion value in frame {f}")

    return BVH(
        joint_names=joint_names,
        parents=parents,
        offsets=np.array(offsets).reshape(-1, 3),
        channels=channels,
        channel_index=channel_index,
        end_sites=end_sites,
        frame_time=frame_time,
        motion=motion,
        path=name,
    )


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# ----------------------------------------------------------------------------------------------------------------
# The 15 evaluation joints
# ----------------------------------------------------------------------------------------------------------------

# Each entry: dataset joint -> BVH joint name, or ("mid", a, b) midpoint of two joints, or ("head", j)
# midpoint of joint j and its End Site.
_MAP_MB2 = {
    "pelvis": ("mid", "LeftUpLeg", "RightUpLeg"),
    "thorax": "Neck",
    "head": ("head", "Head"),
    "lshoulder": "LeftArm",
    "lelbow": "LeftForeArm",
    "lwrist": "LeftHand",
    "rshoulder": "RightArm",
    "relbow": "RightForeArm",
    "rwrist": "RightHand",
    "lhip": "LeftUpLeg",
    "lknee": "LeftLeg",
    "lankle": "LeftFoot",
    "rhip": "RightUpLeg",
    "rknee": "RightLeg",
    "rankle": "RightFoot",
}
# cmuconvert-max naming (135_04.bvh): 'lowerneck' is the base of the neck.
_MAP_MAX = {
    "pelvis": ("mid", "LeftHip", "RightHip"),
    "thorax": "lowerneck",
    "head": ("head", "Head"),
    "lshoulder": "LeftShoulder",
    "lelbow": "LeftElbow",
    "lwrist": "LeftWrist",
    "rshoulder": "RightShoulder",
    "relbow": "RightElbow",
    "rwrist": "RightWrist",
    "lhip": "LeftHip",
    "lknee": "LeftKnee",
    "lankle": "LeftAnkle",
    "rhip": "RightHip",
    "rknee": "RightKnee",
    "rankle": "RightAnkle",
}


def _needed(mapping: dict) -> set[str]:
    out = set()
    for v in mapping.values():
        if isinstance(v, str):
            out.add(v)
        else:
            out.update(v[1:])
    return out


def skeleton_kind(bvh: BVH) -> str:
    """``"mb2"`` (cmuconvert-mb2 names: LeftUpLeg/LeftArm/...) or ``"max"`` (cmuconvert-max: LeftHip/
    LeftShoulder/LeftElbow/lowerneck/...), decided by the joint names present; :class:`BVHError` if neither
    mapping's joints are all there."""
    names = set(bvh.joint_names)
    for kind, mapping in (("mb2", _MAP_MB2), ("max", _MAP_MAX)):
        if _needed(mapping) <= names:
            return kind
    # Report the missing joints of the closer mapping.
    best = min((_MAP_MB2, _MAP_MAX), key=lambda m: len(_needed(m) - names))
    missing = sorted(_needed(best) - names)
    raise BVHError(
        f"{bvh.path or '<bvh>'}: cannot map the skeleton to the 15 joints; missing joint(s) {', '.join(missing)}"
    )


def joints15(bvh: BVH, frames=None, *, scale_mm: float = CMU_UNIT_MM, axes: str = "cmu") -> np.ndarray:
    """The 15 ``DATASET.md`` joints, (F, 15, 3) float32, in the dataset world (right-handed, Z up, mm).

    ``frames`` as in :meth:`BVH.world_positions` (indices into the file's motion lines, frame 0 included).
    ``axes="cmu"``: BVH Y-up -> world ``x = X, y = -Z, z = Y``; ``axes="bvh"`` keeps the BVH axes.  Both are
    scaled by ``scale_mm`` (mm per BVH unit; 56.444 for the CMU files).
    Joint mapping: pelvis = midpoint of the hip joints, thorax = base of the neck (mb2 ``Neck``, max
    ``lowerneck``), head = midpoint of ``Head`` and its End Site, limb joints = the joint centres.
    """
    if axes not in ("cmu", "bvh"):
        raise ValueError(f"axes must be 'cmu' or 'bvh', got {axes!r}")
    mapping = _MAP_MB2 if skeleton_kind(bvh) == "mb2" else _MAP_MAX
    pos, ends = bvh.positions_with_end_sites(frames)
    out = np.empty(pos.shape[:1] + (15, 3))
    for k, jn in enumerate(JOINT_NAMES):
        m = mapping[jn]
        if isinstance(m, str):
            out[:, k] = pos[:, bvh.index(m)]
        elif m[0] == "mid":
            out[:, k] = 0.5 * (pos[:, bvh.index(m[1])] + pos[:, bvh.index(m[2])])
        else:  # head: joint / End Site midpoint
            h = bvh.index(m[1])
            if h not in ends:
                raise BVHError(f"{bvh.path or '<bvh>'}: joint {m[1]!r} has no End Site (needed for the head)")
            out[:, k] = 0.5 * (pos[:, h] + ends[h])
    if axes == "cmu":
        out = np.stack([out[..., 0], -out[..., 2], out[..., 1]], axis=-1)
    return (out * scale_mm).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------------
# Resampling, clips, speeds
# ----------------------------------------------------------------------------------------------------------------


def resample(x: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Resample a trajectory along axis 0 from ``src_fps`` to ``dst_fps`` by linear interpolation.

    ``x``: (F, ...) — joint positions (F, 15, 3) or any per-frame array.  Output frame ``k`` is at time
    ``k / dst_fps`` (frame 0 stays frame 0), for every such time within ``[0, (F-1) / src_fps]``.  When the
    ratio is an integer (120 -> 30) the output is exactly every ``ratio``-th input frame.
    Linear interpolation suits joint positions; it is *not* right for raw Euler-angle channels (wrap-around
    at +-180 degrees), so resample positions, not BVH channels.
    """
    x = np.asarray(x)
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError("frame rates must be positive")
    n = x.shape[0]
    if n == 0:
        return x.copy()
    duration = (n - 1) / src_fps
    n_out = int(np.floor(duration * dst_fps + 1e-9)) + 1
    t = np.arange(n_out) * (src_fps / dst_fps)  # fractional source indices
    t = np.minimum(t, n - 1)
    i0 = np.floor(t + 1e-9).astype(np.int64)
    i0 = np.clip(i0, 0, n - 1)
    w = t - i0
    w[np.abs(w) < 1e-9] = 0.0
    i1 = np.minimum(i0 + 1, n - 1)
    shape = (n_out,) + (1,) * (x.ndim - 1)
    w = w.reshape(shape)
    xf = x.astype(np.float64) if not np.issubdtype(x.dtype, np.floating) else x
    out = np.where(w == 0.0, xf[i0], (1.0 - w) * xf[i0] + w * xf[i1])
    return out.astype(xf.dtype, copy=False)


def load_clip(
    path: str | os.PathLike, fps: float = 30.0, start: int = 1, stop: int | None = None
) -> tuple[np.ndarray, float]:
    """Joints of a BVH clip, resampled: ``(joints (F, 15, 3) float32 mm in the dataset world, fps)``.

    ``start`` / ``stop`` are file frame indices (``stop`` exclusive, ``None`` = to the end) taken *before*
    resampling; ``start=1`` skips frame 0, the CMU files' rest pose.  The clip is then resampled from the
    file's rate (``1 / frame_time``) to ``fps`` (:func:`resample`; ``fps=None`` keeps the file's rate).
    """
    bvh = load_bvh(path)
    idx = np.arange(bvh.n_frames)[slice(start, stop)]
    if idx.size == 0:
        raise BVHError(f"{bvh.path}: no frames in [{start}:{stop}] (the file has {bvh.n_frames})")
    with np.errstate(over="ignore", invalid="ignore"):  # judged below, by value
        j = joints15(bvh, idx)
    bad = ~np.isfinite(j) | (np.abs(j) > 1.0e7)
    if bad.any():
        f = int(np.flatnonzero(bad.any(axis=(1, 2)))[0])
        raise BVHError(
            f"{bvh.path}: frame {int(idx[f])}: joint positions not finite or beyond ±1e7 mm (10 km) once scaled "
            "to mm; are the offsets or root positions in some other unit?"
        )
    if fps is None:
        return j, bvh.fps
    return resample(j, bvh.fps, fps).astype(np.float32), float(fps)


def speeds(joints: np.ndarray, fps: float) -> np.ndarray:
    """Mean joint speed per frame in mm/s: (F,) for joints (F, J, 3) mm.

    Central differences inside, one-sided at the ends (``np.gradient``); a single frame gives 0.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[-1] != 3:
        raise ValueError(f"joints must be (F, J, 3), got {j.shape}")
    if j.shape[0] < 2:
        return np.zeros(j.shape[0])
    v = np.gradient(j, axis=0) * fps
    return np.linalg.norm(v, axis=-1).mean(axis=-1)
