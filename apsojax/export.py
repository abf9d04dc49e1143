"""A run's results in exchange formats: TRC markers (OpenSim), BVH motion (Blender, any BVH reader) and CSV.

- :func:`write_trc` / :func:`read_trc`: the 15 joints as markers named :data:`apsojax.joints.JOINT_NAMES`, in the
  standard OpenSim header (``PathFileType 4``, ``DataRate``, ``CameraRate``, ``NumFrames``, ``NumMarkers``,
  ``Units``, ``OrigDataRate``, ``OrigDataStartFrame``, ``OrigNumFrames``; ``Frame#``/``Time``; ``X1 Y1 Z1 ...``),
  as OpenSim's own ``TRCFileAdapter`` writes and reads it.
- :func:`write_bvh`: the 31-DOF model of §4.1 (Table 1, eq. 3) as a BVH skeleton with the subject's lengths
  (:func:`bvh_skeleton`) and its motion; :func:`apsojax.mocap.load_bvh` + :func:`apsojax.mocap.joints15` read
  the same 15 joints back (:func:`bvh_joints`).
- :func:`write_csv`: one row per trial and frame: ``trial, frame, time, <joint>_x, <joint>_y, <joint>_z, ...``
  and optionally the 31 DOF under :data:`apsojax.body.DOF_NAMES`.
- :func:`load_run` reads what an export needs from a run folder (:mod:`apsojax.results`) and checks it.

# NOTE: axes. A run's joints are in the sequence's world frame, whose ``up`` (sequence.yaml) is any direction
# (``[0, 0, 1]`` for the example and the CMU renders). OpenSim and BVH readers (Blender, MotionBuilder, the CMU
# files) expect Y up, so TRC and BVH are written by default in ``axes="yup"``: X = the model's forward axis at
# zero heading, Y = the world's up, Z = the subject's right — p' = W p with W = C · B(up)ᵀ, where B(up)
# (``apsojax.body._up_rotation``) turns the model's z onto ``up`` and C = [[1,0,0],[0,0,1],[0,−1,0]] takes z-up to
# y-up (for ``up = +z``: X = x, Y = z, Z = −y, the inverse of :func:`apsojax.mocap.joints15`'s CMU axes).
# ``axes="world"`` keeps the sequence's world axes (W = I). CSV is always in the world frame, mm and radians: the
# run's own numbers.
#
# NOTE: BVH skeleton. Joint names are the CMU mb2 ones (Hips, Spine, Neck, Head, LeftShoulder, LeftArm,
# LeftForeArm, LeftHand, LeftUpLeg, LeftLeg, LeftFoot, Right...) so that the BVH reader maps them onto the 15
# joints: pelvis = the root (the midpoint of the hips), thorax = Neck, head = midpoint of Head and its End Site
# (Head sits one head radius below the head centre, the End Site one above), wrists = Hand, ankles = Foot.
# Each BVH joint frame is the model node's frame times a fixed rotation (Q_nᵀ Mᵀ, M = W B, Q_n the node's
# accumulated rest rotation: the clavicles' turn), so that with every channel zero the skeleton stands in the
# model's zero pose, upright, arms hanging. The model's local rotation of node n then becomes
# L_n = M Q_parent (rest_n · R_n(pose)) Q_nᵀ Mᵀ, which is decomposed into the joint's three rotation channels
# (:func:`euler_angles`: exact up to rounding, gimbal lock included). Channel orders are the model's own axes
# carried through M: the root Rz(γ¹) Ry(β¹) Rx(α¹), every other joint Rx(α) Ry(β) Rz(γ), the hinges (elbows,
# knees: β only) β first, so that for y-up the channels are the model's angles in degrees (β with its sign
# turned, as y maps to −Z), whenever the middle angle is within ±90°; the clavicles' channels are a mix. Joints
# with fewer DOF still get three rotation channels (a locked DOF's channel stays 0, the clavicles' aside); Head,
# Hand and Foot, rigid on their parents, have three channels that are always 0.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .body import DOF_INDEX, DOF_NAMES, NODE_INDEX, NODES, Body, BodyDims, _up_rotation
from .joints import JOINT_NAMES
from .sequence import FPS_TEXT, frame_rate_ok

__all__ = [
    "ExportError",
    "FORMATS",
    "UNITS_MM",
    "axes_rotation",
    "euler_angles",
    "euler_matrix",
    "continuous_angles",
    "write_trc",
    "read_trc",
    "TRC",
    "BVHJoint",
    "bvh_skeleton",
    "bvh_motion",
    "write_bvh",
    "bvh_joints",
    "write_csv",
    "RunExport",
    "load_run",
]

FORMATS: tuple[str, ...] = ("trc", "bvh", "csv")
UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
"""Millimetres per unit of each length unit a TRC or BVH can be written in."""

_C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # z-up -> y-up (x kept)


class ExportError(ValueError):
    """A run folder cannot be exported, or an export argument is invalid; one line naming the file or flag."""


def _unit(units: str) -> float:
    if units not in UNITS_MM:
        raise ExportError(f"units must be one of {', '.join(UNITS_MM)}, got {units!r}")
    return UNITS_MM[units]


def axes_rotation(up=(0.0, 0.0, 1.0), axes: str = "yup") -> np.ndarray:
    """The rotation W (3×3) from the sequence's world frame to the exported axes: ``"yup"`` (Y = ``up``, X = the
    model's forward at zero heading, Z = its right; see the module note) or ``"world"`` (identity)."""
    if axes == "world":
        return np.eye(3)
    if axes != "yup":
        raise ExportError(f"axes must be 'yup' or 'world', got {axes!r}")
    return _C @ _up_rotation(up).T


def _write_text(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file renamed over it: a failed export leaves no half-written file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8", newline="\n")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _finite(name: str, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if not np.all(np.isfinite(a)):
        f = int(np.argwhere(~np.isfinite(a))[0][0])
        raise ExportError(f"{name}: non-finite value (NaN or inf) at frame {f}; refusing to export it")
    return a


def _is_fps(fps) -> bool:
    """A frame rate export writes: an int or float (not a bool) in `apsojax.sequence.FPS_RANGE`."""
    return isinstance(fps, (int, float)) and not isinstance(fps, bool) and frame_rate_ok(fps)


def _check_fps(fps) -> float:
    if not _is_fps(fps):
        raise ExportError(f"fps must be a frame rate {FPS_TEXT}, got {fps!r}")
    return float(fps)


def _frames_and_times(n: int, fps: float, frames) -> tuple[np.ndarray, np.ndarray]:
    fps = _check_fps(fps)
    frames = np.arange(n) if frames is None else np.asarray(frames, np.int64).reshape(-1)
    if len(frames) != n:
        raise ExportError(f"frames: {len(frames)} frame indices for {n} frames")
    return frames, frames / float(fps)


# --------------------------------------------------------------------------------------------- rotations


def _axis_rot(axis: int, angle) -> np.ndarray:
    """(..., 3, 3) right-handed rotations by ``angle`` (radians) about axis 0/1/2, column vectors."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., i, i] = r[..., k, k] = c
    r[..., i, k], r[..., k, i] = -s, s
    return r


def euler_matrix(angles, order: Sequence[int]) -> np.ndarray:
    """R = R_i(a) R_j(b) R_k(c) for ``order`` (i, j, k) (axes 0/1/2, all different) and ``angles`` (..., 3)
    radians: the BVH convention of channels ``i j k`` (:mod:`apsojax.mocap`)."""
    a = np.asarray(angles, np.float64)
    return _axis_rot(order[0], a[..., 0]) @ _axis_rot(order[1], a[..., 1]) @ _axis_rot(order[2], a[..., 2])


def euler_angles(R, order: Sequence[int], lock: float = 1e-9) -> np.ndarray:
    """The inverse of :func:`euler_matrix`: angles (..., 3) radians with R = R_i(a) R_j(b) R_k(c), the middle angle
    in [−π/2, π/2], the others in (−π, π].

    # NOTE: gimbal lock. With sign e = +1 for a cyclic order (xyz, yzx, zxy) and −1 otherwise, R[i, k] = e sin b
    # and row i / column k give c and a as atan2s of terms scaled by cos b. Where cos b < ``lock`` only a ± c is
    # defined: c is set to 0 and a read from the (j, j), (k, j) entries, which then hold cos a and e sin a. The
    # angles reproduce R to rounding everywhere (the tests recompose random and locked rotations).
    """
    R = np.asarray(R, np.float64)
    i, j, k = (int(v) for v in order)
    if sorted((i, j, k)) != [0, 1, 2]:
        raise ValueError(f"order must be three different axes 0/1/2, got {tuple(order)}")
    e = 1.0 if (j - i) % 3 == 1 else -1.0
    cb = np.hypot(R[..., i, i], R[..., i, j])
    b = np.arctan2(e * R[..., i, k], cb)
    locked = cb < lock
    a = np.where(locked, np.arctan2(e * R[..., k, j], R[..., j, j]), np.arctan2(-e * R[..., j, k], R[..., k, k]))
    c = np.where(locked, 0.0, np.arctan2(-e * R[..., i, j], R[..., i, i]))
    return np.stack([a, b, c], -1)


def continuous_angles(angles) -> np.ndarray:
    """Euler angles (frames, 3) radians of one joint, made continuous over frames: each frame takes, of its two
    equal solutions (a, b, c) and (a + π, π − b, c + π), the one nearer the previous frame's, and every angle is
    then unwrapped (no 2π jumps). The rotations are unchanged; a shoulder raised past 90° keeps smooth curves."""
    a = np.array(angles, np.float64)
    wrap = lambda d: (d + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    for f in range(1, len(a)):
        alt = a[f] + [np.pi, 0.0, np.pi]
        alt[1] = np.pi - a[f, 1]
        if np.abs(wrap(alt - a[f - 1])).sum() < np.abs(wrap(a[f] - a[f - 1])).sum():
            a[f] = alt
    return np.unwrap(a, axis=0)


# --------------------------------------------------------------------------------------------------- TRC


class TRC(NamedTuple):
    """A TRC file read back: ``markers`` (frames, markers, 3) in ``units``; ``frame_numbers`` (the Frame# column),
    ``times`` (seconds), ``rate`` (DataRate) and the header's ``meta`` (its 8 keys, as text)."""

    names: tuple[str, ...]
    units: str
    rate: float
    frame_numbers: np.ndarray
    times: np.ndarray
    markers: np.ndarray
    meta: dict[str, str]


_TRC_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate", "OrigDataStartFrame")
_TRC_KEYS += ("OrigNumFrames",)


def write_trc(
    path,
    joints,
    fps: float,
    *,
    frames=None,
    names: Sequence[str] = JOINT_NAMES,
    units: str = "mm",
    rotation=None,
    orig_frames: int | None = None,
) -> None:
    """Write markers as an OpenSim TRC file.

    **Arguments:**
    - `joints`: (frames, markers, 3) positions in mm (a run's world frame); every value finite (a NaN is refused,
      not written as a blank marker).
    - `fps`: the frame rate (``DataRate``, ``CameraRate``, ``OrigDataRate``).
    - `frames`: the sequence frame of each row (default 0, 1, ...): ``Time`` = frame / fps, ``OrigDataStartFrame``
      = the first one + 1; ``Frame#`` counts the rows from 1, as OpenSim writes it.
    - `names`: one marker name per joint (default: the 15 joint names).
    - `units`: ``"mm"``, ``"cm"`` or ``"m"`` (``Units``; the values are converted).
    - `rotation`: a 3×3 applied to every position first (e.g. :func:`axes_rotation` for Y up); default none.
    - `orig_frames`: ``OrigNumFrames`` (e.g. the sequence's frame count; default: the rows).
    """
    scale = 1.0 / _unit(units)
    j = _finite("joints", joints)
    if j.ndim != 3 or j.shape[2] != 3 or j.shape[1] != len(names):
        raise ExportError(f"joints: expected (frames, {len(names)}, 3), got {j.shape}")
    bad = [n for n in names if not n or any(ch.isspace() for ch in n)]
    if bad:
        raise ExportError(f"marker names must be non-empty and without spaces or tabs, got {bad[0]!r}")
    if rotation is not None:
        j = j @ np.asarray(rotation, np.float64).T
    n, m = j.shape[:2]
    frames, times = _frames_and_times(n, fps, frames)
    rate = f"{float(fps):.6g}"
    start = int(frames[0]) + 1 if n else 1
    values = [rate, rate, str(n), str(m), units, rate, str(start), str(n if orig_frames is None else orig_frames)]
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(_TRC_KEYS),
        "\t".join(values),
        "\t".join(["Frame#", "Time", *(f"{name}\t\t" for name in names)]).rstrip("\t"),
        "\t\t" + "\t".join(f"{a}{i + 1}" for i in range(m) for a in "XYZ"),
        "",
    ]
    for r in range(n):
        cells = [str(r + 1), f"{times[r]:.6f}", *(f"{v:.6f}" for v in (j[r] * scale).reshape(-1))]
        lines.append("\t".join(cells))
    _write_text(Path(path), "\n".join(lines) + "\n")


def read_trc(path) -> TRC:
    """Read a TRC file (OpenSim's layout: 3 header lines, marker names, X1 Y1 Z1 ..., then the rows; blank lines
    before the rows are skipped, a blank line after them ends the data; an empty marker cell is NaN)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ExportError(f"{path}: cannot read the TRC file: {e}") from None

    def fail(line: int, what: str):
        raise ExportError(f"{path}, line {line}: {what}")

    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        fail(1, "not a TRC file (expected 'PathFileType' and four more header lines)")
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    keys, values = [k for k in keys if k.strip()], [v.strip() for v in values if v.strip()]
    if tuple(keys) != _TRC_KEYS or len(values) != len(keys):
        fail(2, f"expected the keys {' '.join(_TRC_KEYS)} and one value each")
    meta = dict(zip(keys, values))
    try:
        n, m, rate = int(meta["NumFrames"]), int(meta["NumMarkers"]), float(meta["DataRate"])
    except ValueError:
        fail(3, "NumFrames, NumMarkers and DataRate must be numbers")
    labels = [c.strip() for c in lines[3].split("\t") if c.strip()]
    if labels[:2] != ["Frame#", "Time"] or len(labels) != m + 2:
        fail(4, f"expected 'Frame#', 'Time' and {m} marker names")
    xyz = [c.strip() for c in lines[4].split("\t") if c.strip()]
    if xyz != [f"{a}{i + 1}" for i in range(m) for a in "XYZ"]:
        fail(5, "expected X1 Y1 Z1 X2 ...")
    rows, k = [], 5
    while k < len(lines) and not lines[k].strip():
        k += 1
    while k < len(lines) and lines[k].strip():
        cells = lines[k].rstrip("\n").split("\t")
        cells += [""] * (m * 3 + 2 - len(cells))
        if len(cells) != m * 3 + 2:
            fail(k + 1, f"{len(cells)} columns, expected {m * 3 + 2}")
        try:
            rows.append([float(c) if c.strip() else math.nan for c in cells])
        except ValueError:
            fail(k + 1, "a value that is not a number")
        k += 1
    if len(rows) != n:
        raise ExportError(f"{path}: NumFrames says {n} but the file has {len(rows)} rows")
    a = np.array(rows, np.float64).reshape(n, m * 3 + 2)
    return TRC(
        tuple(labels[2:]), meta["Units"], rate, a[:, 0].astype(np.int64), a[:, 1], a[:, 2:].reshape(n, m, 3), meta
    )


# --------------------------------------------------------------------------------------------------- BVH


class BVHJoint(NamedTuple):
    """One joint of the exported skeleton: its BVH ``name``, ``parent`` (index, −1 for the root), the model
    ``node`` it moves with (:data:`apsojax.body.NODES` index), ``rigid`` (True: fixed on its parent's frame, its
    channels always 0), ``offset`` (BVH units, in the parent's BVH frame), ``order`` (its rotation channels' axes,
    0/1/2 = X/Y/Z) and ``end`` (its End Site's offset, or None)."""

    name: str
    parent: int
    node: int
    rigid: bool
    offset: np.ndarray
    order: tuple[int, int, int]
    end: np.ndarray | None


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _frames_of(body: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """float64 copies of the body's offsets, rest rotations, joint points, and Q (each node's accumulated rest)."""
    offsets = np.asarray(body.offsets, np.float64)
    rest = np.array([_orthonormal(r) for r in np.asarray(body.rest, np.float64)])
    local = np.asarray(body.joint_local, np.float64)
    Q = np.zeros_like(rest)
    for k, nd in enumerate(NODES):
        Q[k] = rest[k] if nd.parent < 0 else _orthonormal(Q[nd.parent] @ rest[k])
    return offsets, rest, local, Q


def _carry(order_model: Sequence[int], M: np.ndarray) -> tuple[int, int, int]:
    """The BVH axes that the model axes ``order_model`` become under M (M a signed permutation: y-up or z-up);
    the model's own axes where M mixes them."""
    out = tuple(int(np.argmax(np.abs(M[:, a]))) for a in order_model)
    return out if sorted(out) == [0, 1, 2] else tuple(int(a) for a in order_model)


_HINGES = {"lelbow", "relbow", "lknee", "rknee"}
_BVH_NAMES = {
    "pelvis": "Hips",
    "torso": "Spine",
    "head": "Neck",
    "lclavicle": "LeftShoulder",
    "lshoulder": "LeftArm",
    "lelbow": "LeftForeArm",
    "rclavicle": "RightShoulder",
    "rshoulder": "RightArm",
    "relbow": "RightForeArm",
    "lhip": "LeftUpLeg",
    "lknee": "LeftLeg",
    "rhip": "RightUpLeg",
    "rknee": "RightLeg",
}


def bvh_skeleton(dims: BodyDims, up=(0.0, 0.0, 1.0), axes: str = "yup", units: str = "mm") -> list[BVHJoint]:
    """The exported skeleton of a subject (see the module note): the 13 model nodes plus Head, LeftHand,
    RightHand, LeftFoot, RightFoot (rigid), in depth-first order; lengths from ``dims`` in ``units``."""
    body = Body.create(dims, up=up)
    W = axes_rotation(up, axes)
    M = W @ _up_rotation(up)
    scale = 1.0 / _unit(units)
    offsets, _, local, Q = _frames_of(body)
    J = {n: i for i, n in enumerate(JOINT_NAMES)}
    L, R = dims.lengths, dims.radii
    joints: list[BVHJoint] = []

    def add(name, parent, node, rigid, offset_model, order_model, end_model=None, frame_node=None):
        Qp = Q[frame_node] if frame_node is not None else np.eye(3)
        off = M @ Qp @ np.asarray(offset_model, np.float64) * scale
        end = None if end_model is None else M @ Qp @ np.asarray(end_model, np.float64) * scale
        joints.append(BVHJoint(name, parent, node, rigid, off, _carry(order_model, M), end))
        return len(joints) - 1

    xyz, hinge = (0, 1, 2), (1, 0, 2)
    index: dict[int, int] = {}

    def node(k: int) -> int:
        nd = NODES[k]
        order = (2, 1, 0) if nd.parent < 0 else hinge if nd.name in _HINGES else xyz
        parent = -1 if nd.parent < 0 else index[nd.parent]
        index[k] = add(
            _BVH_NAMES[nd.name], parent, k, False, offsets[k], order, None, None if nd.parent < 0 else nd.parent
        )
        return index[k]

    n = NODE_INDEX
    node(n["pelvis"])
    node(n["torso"])
    head = node(n["head"])
    hr, nh = L["head_radius"], local[J["head"]][2]
    add("Head", head, n["head"], True, (0.0, 0.0, nh - hr), xyz, (0.0, 0.0, 2.0 * hr), n["head"])
    for side, word in (("l", "Left"), ("r", "Right")):
        node(n[f"{side}clavicle"])
        node(n[f"{side}shoulder"])
        elbow = node(n[f"{side}elbow"])
        wrist = local[J[f"{side}wrist"]]
        add(f"{word}Hand", elbow, n[f"{side}elbow"], True, wrist, xyz, (0.0, 0.0, -L["hand"]), n[f"{side}elbow"])
    for side, word in (("l", "Left"), ("r", "Right")):
        node(n[f"{side}hip"])
        knee = node(n[f"{side}knee"])
        ankle = local[J[f"{side}ankle"]]
        toe = (0.75 * L["foot"], 0.0, -0.5 * R[f"{side}foot"][0])  # the foot cone's front end, from the ankle
        add(f"{word}Foot", knee, n[f"{side}knee"], True, ankle, xyz, toe, n[f"{side}knee"])
    # depth-first: reorder so that every joint's children follow it (Blender and mocap read them in file order)
    return _depth_first(joints)


def _depth_first(joints: list[BVHJoint]) -> list[BVHJoint]:
    order: list[int] = []

    def visit(i: int) -> None:
        order.append(i)
        for c, j in enumerate(joints):
            if j.parent == i:
                visit(c)

    visit(0)
    new = {old: k for k, old in enumerate(order)}
    return [joints[i]._replace(parent=-1 if joints[i].parent < 0 else new[joints[i].parent]) for i in order]


def _node_rotations(poses: np.ndarray) -> np.ndarray:
    """(F, 13, 3, 3) DOF rotation of every node, float64: root Rz Ry Rx, the others Rx Ry Rz (apsojax.body)."""
    out = np.zeros(poses.shape[:1] + (len(NODES), 3, 3))
    for k, nd in enumerate(NODES):
        R = np.broadcast_to(np.eye(3), (len(poses), 3, 3))
        axes = [(ax, d) for ax, d in enumerate(nd.dofs) if d is not None]
        for ax, d in axes[::-1] if k == 0 else axes:
            R = R @ _axis_rot(ax, poses[:, DOF_INDEX[d]])
        out[:, k] = R
    return out


def bvh_motion(poses, dims: BodyDims, up=(0.0, 0.0, 1.0), axes: str = "yup", units: str = "mm"):
    """The skeleton (:func:`bvh_skeleton`) and its motion: (frames, 6 + 3 × (joints − 1)) channel values, root
    position in ``units`` then every joint's rotations in degrees (in the skeleton's channel orders, made
    continuous over frames by :func:`continuous_angles`)."""
    p = _finite("poses", poses)
    if p.ndim != 2 or p.shape[1] != len(DOF_NAMES):
        raise ExportError(f"poses: expected (frames, {len(DOF_NAMES)}), got {p.shape}")
    skeleton = bvh_skeleton(dims, up, axes, units)
    body = Body.create(dims, up=up)
    W = axes_rotation(up, axes)
    M = W @ _up_rotation(up)
    _, rest, _, Q = _frames_of(body)
    local = _node_rotations(p)
    cols = [p[:, 0:3] @ W.T / _unit(units)]
    for jt in skeleton:
        if jt.rigid:
            cols.append(np.zeros((len(p), 3)))
            continue
        k = jt.node
        parent = NODES[k].parent
        Qp = np.eye(3) if parent < 0 else Q[parent]
        Lbvh = M @ Qp @ rest[k] @ local[:, k] @ Q[k].T @ M.T
        cols.append(np.degrees(continuous_angles(euler_angles(Lbvh, jt.order))))
    return skeleton, np.concatenate(cols, axis=1)


_AXIS = "XYZ"


def write_bvh(path, poses, dims: BodyDims, fps: float, *, up=(0.0, 0.0, 1.0), axes: str = "yup", units: str = "mm"):
    """Write the model's motion as a BVH file: HIERARCHY (the skeleton of :func:`bvh_skeleton` with ``dims``'s
    lengths), MOTION (``Frames``, ``Frame Time`` = 1 / ``fps``, one line per pose of ``poses`` (frames, 31)).
    ``up``: the run's world up (the body's base, as tracked); ``axes``, ``units``: see :func:`axes_rotation`."""
    fps = _check_fps(fps)
    skeleton, motion = bvh_motion(poses, dims, up, axes, units)
    out = ["HIERARCHY"]
    depth = [0] * len(skeleton)

    def num(v: float) -> str:
        s = f"{v:.6f}"
        return "0.000000" if s == "-0.000000" else s

    def close_to(level: int, stack: list[int]) -> None:
        while stack and depth[stack[-1]] >= level:
            i = stack.pop()
            out.append("\t" * depth[i] + "}")

    stack: list[int] = []
    for i, jt in enumerate(skeleton):
        depth[i] = 0 if jt.parent < 0 else depth[jt.parent] + 1
        close_to(depth[i], stack)
        pad = "\t" * depth[i]
        out.append(pad + ("ROOT " if jt.parent < 0 else "JOINT ") + jt.name)
        out.append(pad + "{")
        out.append(pad + "\tOFFSET " + " ".join(num(v) for v in jt.offset))
        rot = " ".join(f"{_AXIS[a]}rotation" for a in jt.order)
        chans = f"CHANNELS 6 Xposition Yposition Zposition {rot}" if jt.parent < 0 else f"CHANNELS 3 {rot}"
        out.append(pad + "\t" + chans)
        if jt.end is not None:
            out += [pad + "\tEnd Site", pad + "\t{", pad + "\t\tOFFSET " + " ".join(num(v) for v in jt.end)]
            out.append(pad + "\t}")
        stack.append(i)
    close_to(0, stack)
    out += ["MOTION", f"Frames: {len(motion)}", f"Frame Time: {1.0 / float(fps):.8f}"]
    out += [" ".join(num(v) for v in row) for row in motion]
    _write_text(Path(path), "\n".join(out) + "\n")


def bvh_joints(path, up=(0.0, 0.0, 1.0), axes: str = "yup", units: str = "mm") -> np.ndarray:
    """The 15 joints (frames, 15, 3; world mm) of a BVH file written by :func:`write_bvh` with these ``up``,
    ``axes`` and ``units``, read with :func:`apsojax.mocap.load_bvh` and :func:`apsojax.mocap.joints15`."""
    from .mocap import joints15, load_bvh

    j = joints15(load_bvh(path), axes="bvh", scale_mm=_unit(units)).astype(np.float64)
    return j @ axes_rotation(up, axes)  # W is orthonormal: Wᵀ p for each row p


# --------------------------------------------------------------------------------------------------- CSV


def write_csv(path, joints, fps: float, *, frames=None, poses=None, trials: Sequence[int] | None = None) -> None:
    """Write one row per trial and frame: ``trial, frame, time, <joint>_x, <joint>_y, <joint>_z`` (15 joints,
    world mm) and, with ``poses``, the 31 DOF named as :data:`apsojax.body.DOF_NAMES` (mm, radians).

    ``joints``: (trials, frames, 15, 3) or (frames, 15, 3); ``poses`` the same with 31; ``frames``: the sequence
    frame of each (default 0, 1, ...), ``time`` = frame / fps; ``trials``: the label of each trial (default 0,
    1, ...). Values are written to float32 precision or better (9 significant digits)."""
    j = _finite("joints", joints)
    j = j[None] if j.ndim == 3 else j
    if j.ndim != 4 or j.shape[2:] != (len(JOINT_NAMES), 3):
        raise ExportError(f"joints: expected (trials, frames, 15, 3), got {np.shape(joints)}")
    t, n = j.shape[:2]
    frames, times = _frames_and_times(n, fps, frames)
    p = None
    if poses is not None:
        p = _finite("poses", poses)
        p = p[None] if p.ndim == 2 else p
        if p.shape != (t, n, len(DOF_NAMES)):
            raise ExportError(f"poses: expected {(t, n, len(DOF_NAMES))}, got {np.shape(poses)}")
    labels = list(range(t)) if trials is None else [int(v) for v in trials]
    if len(labels) != t:
        raise ExportError(f"trials: {len(labels)} labels for {t} trials")
    header = ["trial", "frame", "time", *(f"{name}_{a}" for name in JOINT_NAMES for a in "xyz")]
    header += list(DOF_NAMES) if p is not None else []
    lines = [",".join(header)]
    for ti in range(t):
        for f in range(n):
            vals = list(j[ti, f].reshape(-1)) + ([] if p is None else list(p[ti, f]))
            cells = [str(labels[ti]), str(int(frames[f])), f"{times[f]:.6f}", *(f"{v:.9g}" for v in vals)]
            lines.append(",".join(cells))
    _write_text(Path(path), "\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------- run folders


class RunExport(NamedTuple):
    """What an export takes from a run folder (:func:`load_run`): per trial and frame ``joints`` (T, F, 15, 3;
    world mm) and ``poses`` (T, F, 31), ``fitness`` (T, F), the sequence ``frames`` (F,), the sequence's ``fps``,
    ``up`` and ``name``, its frame count ``sequence_frames`` (or None), the subject's ``dims`` (None without
    body.yaml), ``sources``: where ``fps`` and ``up`` came from (``"summary.json"``, ``"sequence.yaml"`` or
    the flag), the run folder's ``path`` and its recorded ``sequence_path`` (None when that folder is gone)."""

    joints: np.ndarray
    poses: np.ndarray
    fitness: np.ndarray
    frames: np.ndarray
    fps: float
    up: np.ndarray
    name: str
    sequence_frames: int | None
    dims: BodyDims | None
    sources: dict[str, str]
    path: Path
    sequence_path: Path | None

    def best_trial(self) -> int:
        """The trial with the lowest mean whole-body fitness (= the highest mean overlap, 2 − fitness); the
        first on ties. Ground truth is not used: a run need not have any."""
        mean = np.mean(self.fitness, axis=1)
        return int(np.argmin(np.where(np.isfinite(mean), mean, np.inf)))

    def select(self, trials: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """``(joints, poses)`` of these trials, checked finite: a NaN or infinity (a damaged run folder; frames
        not yet written are never read) is refused with the file, trial and sequence frame, not exported."""
        trials = [int(t) for t in trials]
        for t in trials:
            if not 0 <= t < len(self.joints):
                n = len(self.joints)
                raise ExportError(f"--trial {t}: out of range; {self.path} holds {n} trial(s) (0..{n - 1})")
        j, p = self.joints[trials], self.poses[trials]
        for name, a in (("joints.npy", j), ("poses.npy", p)):
            bad = np.argwhere(~np.isfinite(a))
            if bad.size:
                t, f = trials[bad[0][0]], int(self.frames[bad[0][1]])
                raise ExportError(
                    f"{self.path / name}: trial {t} has non-finite values (NaN or inf), first at sequence frame {f}; "
                    "the run folder is damaged, refusing to export it"
                )
        return j, p


def _sequence_meta(recorded: dict[str, Any]) -> dict[str, Any] | None:
    """The sequence.yaml of the run's recorded sequence path, checked, or None when it cannot be read."""
    from .sequence import SequenceError, _check_metadata
    from .yamlio import load_yaml

    path = recorded.get("path")
    if not isinstance(path, str) or not path:
        return None
    f = Path(path) / "sequence.yaml"
    try:
        return _check_metadata(f, load_yaml(f, SequenceError, "sequence file"))
    except (SequenceError, OSError):
        return None


def load_run(run, *, fps: float | None = None, up=None) -> RunExport:
    """Read a run folder for export: :func:`apsojax.results.read_run`'s frames (those written), checked (shapes,
    at least one frame); the frame rate and up from ``fps``/``up`` if given, else from summary.json's
    ``sequence`` (``fps``, ``up``: recorded by ``apsojax track`` since the export came), else from the recorded
    sequence folder's sequence.yaml; :class:`ExportError` (one line naming the file) when none says."""
    from .results import _file, read_run
    from .runguard import read_run_summary

    run = Path(run)
    info = read_run_summary(run, ExportError)
    summary = run / "summary.json"
    res = read_run(run).result
    joints, poses = np.asarray(res.joints), np.asarray(res.poses)
    fitness, frames = np.asarray(res.fitness, np.float64), np.asarray(res.frames)
    if len(frames) == 0:
        raise ExportError(f"{run}: the run has no complete frame to export (status: {info.get('status', '?')})")
    if joints.ndim != 4 or joints.shape[2:] != (15, 3) or joints.dtype.kind != "f":
        raise ExportError(
            f"{_file(run, 'joints')}: shape {joints.shape} {joints.dtype}, expected (trials, frames, 15, 3)"
        )
    if poses.shape != joints.shape[:2] + (31,) or poses.dtype.kind != "f":
        raise ExportError(
            f"{_file(run, 'poses')}: shape {poses.shape} {poses.dtype}, expected {joints.shape[:2] + (31,)}"
        )
    if fitness.shape != joints.shape[:2]:
        raise ExportError(f"{_file(run, 'fitness')}: shape {fitness.shape}, expected {joints.shape[:2]}")
    # a damaged or edited folder (a hostile review: repeated, reversed or out-of-range frames, a 1e30 angle were
    # all exported with exit 0): the frames a run writes increase by one from its start, within the sequence
    start = info.get("start") if isinstance(info.get("start"), int) and not isinstance(info.get("start"), bool) else 0
    seq_frames = (info.get("sequence") or {}).get("frames") if isinstance(info.get("sequence"), dict) else None
    if (
        frames.dtype.kind not in "iu"
        or not np.array_equal(frames, np.arange(frames[0], frames[0] + len(frames)))
        or (frames[0] != start + 1 or (isinstance(seq_frames, int) and frames[-1] >= seq_frames))
    ):
        shown = ", ".join(map(str, frames[:6])) + (", ..." if len(frames) > 6 else "")
        raise ExportError(
            f"{_file(run, 'frames')}: the frames recorded ({shown}) are not {start + 1}, {start + 2}, ... within the "
            f"sequence's {seq_frames if seq_frames is not None else '?'} frames; the run folder is damaged"
        )
    angles = np.abs(poses[..., 3:])
    if np.any(angles > 100.0):  # radians: the joint limits and the root's two turns are within ±4π
        t, f = np.argwhere(angles.max(-1) > 100.0)[0]
        raise ExportError(
            f"{_file(run, 'poses')}: an angle of {float(angles[t, f].max()):.3g} rad (trial {t}, frame {frames[f]}); "
            "no pose the tracker writes has one; the run folder is damaged"
        )

    recorded = info.get("sequence") if isinstance(info.get("sequence"), dict) else {}
    seq_yaml: list = []  # read at most once, only when summary.json lacks a value

    def value(key: str, given, flag: str):
        if given is not None:
            return given, flag
        if recorded.get(key) is not None:
            return recorded[key], "summary.json"
        if not seq_yaml:
            seq_yaml.append(_sequence_meta(recorded) or {})
        return seq_yaml[0].get(key), "sequence.yaml"

    fps, fps_from = value("fps", fps, "--fps")
    up, up_from = value("up", up, "--up")
    seq_path = recorded.get("path", "?")
    if not _is_fps(fps):
        # name the place the bad value came from: summary.json's record, the sequence.yaml, or neither has one
        if fps_from == "summary.json":
            where = f"{summary}: the run's sequence.fps {fps!r:.40} is not a frame rate {FPS_TEXT}"
        elif fps_from == "--fps":
            where = f"fps {fps!r:.40}: not a frame rate {FPS_TEXT}"
        elif fps is not None:
            where = f"{seq_path}/sequence.yaml: 'fps' {fps!r:.40} is not a frame rate {FPS_TEXT}"
        else:
            where = f"{summary}: the run records no valid frame rate of its sequence and {seq_path}/sequence.yaml "
            where += "cannot be read"
        raise ExportError(f"{where}; give --fps")
    try:
        up = np.asarray(up, np.float64).reshape(3)
        _up_rotation(up)
    except (TypeError, ValueError):
        if up_from == "--up":
            raise ExportError(f"--up {' '.join(map(str, up))}: must be a finite, non-zero direction") from None
        raise ExportError(
            f"{summary}: the run records no valid up direction of its sequence and {seq_path}/sequence.yaml cannot be "
            "read; give --up X Y Z"
        ) from None
    dims = None
    if (run / "body.yaml").is_file():
        dims = BodyDims.from_yaml(run / "body.yaml")
    name = recorded.get("name") if isinstance(recorded.get("name"), str) and recorded.get("name") else run.name
    n_seq = recorded.get("frames") if isinstance(recorded.get("frames"), int) else None
    sources = {"fps": fps_from, "up": up_from}
    seq_dir = Path(seq_path) if isinstance(seq_path, str) and Path(seq_path).is_dir() else None
    return RunExport(
        joints, poses, fitness, frames, float(fps), up / np.linalg.norm(up), name, n_seq, dims, sources, run, seq_dir
    )
