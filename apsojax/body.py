"""The articulated body: 13-joint kinematic tree, 31 DOF, truncated-cone segments (Ivekovic et al. 2010, §4.1).

The 31 degrees of freedom are in the exact order of the paper's Table 1 / eq. 3::

    r_x r_y r_z | α¹ β¹ γ¹ | β² γ² | α³ β³ | α⁴ β⁴ γ⁴ | β⁵ | α⁶ β⁶ | α⁷ β⁷ γ⁷ | β⁸ | α⁹ β⁹ γ⁹ |
    α¹⁰ β¹⁰ γ¹⁰ | β¹¹ | α¹² β¹² γ¹² | β¹³

named ``rx, ry, rz, alpha1, beta1, gamma1, beta2, ...`` (see :data:`DOF_NAMES`). Positions are world mm,
angles radians.

# NOTE: axis conventions. The paper gives the DOF names (α about x, β about y, γ about z) but not the joint
# frames. We choose body frames in which every name means what Table 2 groups it with:
#   * the model frame is x forward, y to the subject's left, z up (z is mapped onto the sequence's ``up``);
#   * β (about y, the lateral axis) is flexion: knees (β¹¹, β¹³), elbows (β⁵, β⁸), torso lean (β²), hip/shoulder
#     flexion (β¹⁰, β⁴ …);
#   * α (about x, forward) is ab/adduction; γ (about z, the bone's long axis) is twist — which is why Table 2
#     puts the hip/shoulder twists γ¹⁰, γ⁴ in the *lower* limb's step: twisting the thigh only moves the shin.
#   * the clavicle frames are turned so that their bone points along −z as the limbs' do: α³ then raises the
#     shoulder and β³ moves it forwards/backwards (otherwise β about the lateral axis would be the clavicle's
#     own twist and move nothing).
# Rotation order: root R = Rz(γ¹) Ry(β¹) Rx(α¹) (heading outermost, so γ¹ is the walking direction); every
# other joint R = Rx(α) Ry(β) Rz(γ) (twist innermost, about the bone's own axis).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from pathlib import Path
from typing import Mapping, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import yaml
from jaxtyping import Array, Float, Int

from .joints import JOINT_NAMES
from .yamlio import load_yaml

DOF_NAMES: tuple[str, ...] = (
    "rx",
    "ry",
    "rz",
    "alpha1",
    "beta1",
    "gamma1",
    "beta2",
    "gamma2",
    "alpha3",
    "beta3",
    "alpha4",
    "beta4",
    "gamma4",
    "beta5",
    "alpha6",
    "beta6",
    "alpha7",
    "beta7",
    "gamma7",
    "beta8",
    "alpha9",
    "beta9",
    "gamma9",
    "alpha10",
    "beta10",
    "gamma10",
    "beta11",
    "alpha12",
    "beta12",
    "gamma12",
    "beta13",
)
N_DOF = 31
DOF_INDEX: dict[str, int] = {n: i for i, n in enumerate(DOF_NAMES)}


class _Node(NamedTuple):
    name: str
    parent: int
    dofs: tuple[str | None, str | None, str | None]  # DOF about x, y, z (None: locked)


# The 13 nodes of the kinematic tree (paper Fig. 1c, Table 1); node k here is the paper's node k+1.
NODES: tuple[_Node, ...] = (
    _Node("pelvis", -1, ("alpha1", "beta1", "gamma1")),
    _Node("torso", 0, (None, "beta2", "gamma2")),
    _Node("lclavicle", 1, ("alpha3", "beta3", None)),
    _Node("lshoulder", 2, ("alpha4", "beta4", "gamma4")),
    _Node("lelbow", 3, (None, "beta5", None)),
    _Node("rclavicle", 1, ("alpha6", "beta6", None)),
    _Node("rshoulder", 5, ("alpha7", "beta7", "gamma7")),
    _Node("relbow", 6, (None, "beta8", None)),
    _Node("head", 1, ("alpha9", "beta9", "gamma9")),
    _Node("lhip", 0, ("alpha10", "beta10", "gamma10")),
    _Node("lknee", 9, (None, "beta11", None)),
    _Node("rhip", 0, ("alpha12", "beta12", "gamma12")),
    _Node("rknee", 11, (None, "beta13", None)),
)
NODE_INDEX: dict[str, int] = {n.name: i for i, n in enumerate(NODES)}

# Anatomical limits in degrees (positions in mm), used as PSO search bounds and IK bounds. Signs follow the
# frame conventions above: e.g. β > 0 moves a hanging limb backwards, so knee flexion is β¹¹ > 0 and elbow
# flexion β⁵ < 0; α > 0 moves a left limb outwards and a right limb inwards.
_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "rx": (-20000.0, 20000.0),
    "ry": (-20000.0, 20000.0),
    "rz": (-20000.0, 20000.0),
    # heading is searched over two turns so that no wall sits next to the walking direction
    "alpha1": (-60.0, 60.0),
    "beta1": (-60.0, 90.0),
    "gamma1": (-360.0, 360.0),
    "beta2": (-30.0, 80.0),
    "gamma2": (-60.0, 60.0),
    "alpha3": (-20.0, 35.0),
    "beta3": (-30.0, 30.0),
    "alpha4": (-30.0, 170.0),
    "beta4": (-180.0, 60.0),
    "gamma4": (-90.0, 90.0),
    "beta5": (-150.0, 5.0),
    "alpha6": (-35.0, 20.0),
    "beta6": (-30.0, 30.0),
    "alpha7": (-170.0, 30.0),
    "beta7": (-180.0, 60.0),
    "gamma7": (-90.0, 90.0),
    "beta8": (-150.0, 5.0),
    "alpha9": (-40.0, 40.0),
    "beta9": (-40.0, 60.0),
    "gamma9": (-70.0, 70.0),
    "alpha10": (-30.0, 70.0),
    "beta10": (-120.0, 40.0),
    "gamma10": (-60.0, 60.0),
    "beta11": (-5.0, 150.0),
    "alpha12": (-70.0, 30.0),
    "beta12": (-120.0, 40.0),
    "gamma12": (-60.0, 60.0),
    "beta13": (-5.0, 150.0),
}


def default_limits() -> np.ndarray:
    """Joint limits as a (31, 2) float array [lower, upper] (mm for positions, radians for angles)."""
    lim = np.array([_LIMITS_DEG[n] for n in DOF_NAMES], dtype=np.float64)
    lim[3:] = np.deg2rad(lim[3:])
    return lim


# ----------------------------------------------------------------------------------------------------------
# Body dimensions
# ----------------------------------------------------------------------------------------------------------

SEGMENT_NAMES: tuple[str, ...] = (
    "pelvis",
    "torso",
    "neck",
    "head",
    "lclavicle",
    "lupperarm",
    "llowerarm",
    "lhand",
    "rclavicle",
    "rupperarm",
    "rlowerarm",
    "rhand",
    "lupperleg",
    "llowerleg",
    "lfoot",
    "rupperleg",
    "rlowerleg",
    "rfoot",
)
# The node each segment rides on (its cone is fixed in that node's frame; see `_segments`).
SEGMENT_NODE: dict[str, str] = {
    "pelvis": "pelvis",
    "torso": "torso",
    "neck": "head",
    "head": "head",
    **{
        f"{s}{k}": f"{s}{n}"
        for s in "lr"
        for k, n in (
            ("clavicle", "clavicle"),
            ("upperarm", "shoulder"),
            ("lowerarm", "elbow"),
            ("hand", "elbow"),
            ("upperleg", "hip"),
            ("lowerleg", "knee"),
            ("foot", "knee"),
        )
    },
}

# Defaults for a 1750 mm adult (radii at the segment's proximal and distal ends, mm).
_DEFAULT_LENGTHS = {
    "torso": 480.0,  # pelvis (hip-joint midpoint) to thorax (base of neck)
    "neck_head": 230.0,  # thorax to head centre
    "clavicle": 190.0,  # thorax to shoulder joint
    "shoulder_drop": 15.0,  # degrees the shoulder joint sits below the thorax, in the torso frame
    "upper_arm": 290.0,
    "forearm": 260.0,
    # palm only: the model has no wrist DOF, and a longer rigid hand drags the elbow towards wherever the
    # person's real, bent hand points (measured on the example walk with calibrated radii: 5° joint perturbations
    # that scored better than the ground truth, 28 of 780 probes with a 137 mm hand, 6 with a 69 mm one)
    "hand": 75.0,
    "hip_half_width": 90.0,
    "thigh": 420.0,
    "shin": 410.0,
    "foot": 200.0,
    "head_radius": 100.0,
}
_DEFAULT_RADII = {
    "pelvis": (95.0, 95.0),
    "torso": (125.0, 140.0),
    "neck": (50.0, 50.0),
    "head": (85.0, 85.0),
    "lclavicle": (55.0, 50.0),
    "rclavicle": (55.0, 50.0),
    "lupperarm": (48.0, 38.0),
    "rupperarm": (48.0, 38.0),
    "llowerarm": (38.0, 28.0),
    "rlowerarm": (38.0, 28.0),
    "lhand": (28.0, 22.0),
    "rhand": (28.0, 22.0),
    "lupperleg": (80.0, 55.0),
    "rupperleg": (80.0, 55.0),
    "llowerleg": (52.0, 38.0),
    "rlowerleg": (52.0, 38.0),
    "lfoot": (38.0, 32.0),
    "rfoot": (38.0, 32.0),
}


class BodyError(ValueError):
    """A body-dimension file or value is invalid."""


MAX_BODY_MM = 1.0e5
"""The largest length or radius a body may have (100 m): beyond any subject, and far from float32's limit, so
that forward kinematics and projection stay finite."""


@dataclasses.dataclass(frozen=True)
class BodyDims:
    """Segment lengths (mm; ``shoulder_drop`` in degrees) and cone end radii (mm) of one subject."""

    lengths: Mapping[str, float] = dataclasses.field(default_factory=lambda: dict(_DEFAULT_LENGTHS))
    radii: Mapping[str, tuple[float, float]] = dataclasses.field(default_factory=lambda: dict(_DEFAULT_RADII))

    def __post_init__(self):
        number = lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool)  # noqa: E731
        for k, v in self.lengths.items():
            if k not in _DEFAULT_LENGTHS:
                raise BodyError(f"unknown body length {k!r}; known: {sorted(_DEFAULT_LENGTHS)}")
            if k == "shoulder_drop":
                if not (number(v) and -90.0 < v < 90.0):
                    raise BodyError(f"body length 'shoulder_drop' must be an angle in (-90, 90) degrees, got {v!r}")
            elif not (number(v) and 0 < v <= MAX_BODY_MM):
                raise BodyError(f"body length {k!r} must be a number in (0, {MAX_BODY_MM:g}] mm, got {v!r}")
        for k, v in self.radii.items():
            if k not in _DEFAULT_RADII:
                raise BodyError(f"unknown segment {k!r} in radii; known: {list(SEGMENT_NAMES)}")
            if len(v) != 2 or not all(number(r) and 0 < r <= MAX_BODY_MM for r in v):
                raise BodyError(f"radii of {k!r} must be two numbers in (0, {MAX_BODY_MM:g}] mm, got {v!r}")
        object.__setattr__(self, "lengths", {**_DEFAULT_LENGTHS, **{k: float(v) for k, v in self.lengths.items()}})
        object.__setattr__(
            self, "radii", {**_DEFAULT_RADII, **{k: (float(v[0]), float(v[1])) for k, v in self.radii.items()}}
        )

    @property
    def height(self) -> float:
        """Approximate stature (mm): ankle height + shin + thigh + torso + neck/head + top of head."""
        L = self.lengths
        return 80.0 + L["shin"] + L["thigh"] + L["torso"] + L["neck_head"] + L["head_radius"]

    def scaled_radii(self, factor: float) -> "BodyDims":
        return BodyDims(self.lengths, {k: (a * factor, b * factor) for k, (a, b) in self.radii.items()})

    # -- YAML --------------------------------------------------------------------------------------------
    def to_yaml(self, path: str | Path) -> None:
        data = {"lengths": dict(self.lengths), "radii": {k: list(v) for k, v in self.radii.items()}}
        Path(path).write_text(yaml.safe_dump(data, sort_keys=False))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "BodyDims":
        """Read ``lengths:`` and ``radii:`` (segment: [proximal, distal]); missing entries take defaults."""
        path = Path(path)
        data = load_yaml(path, BodyError, "body file")
        data = {} if data is None else data
        if not isinstance(data, dict) or set(data) - {"lengths", "radii"}:
            raise BodyError(f"{path}: expected a mapping with keys 'lengths' and/or 'radii', got {data!r:.200}")
        for key in ("lengths", "radii"):
            if not isinstance(data.get(key) or {}, dict):
                raise BodyError(f"{path}: '{key}' must be a mapping of names to values, got {data[key]!r:.100}")
        try:
            return cls(data.get("lengths") or {}, {k: tuple(v) for k, v in (data.get("radii") or {}).items()})
        except (BodyError, TypeError, ValueError) as e:
            raise BodyError(f"{path}: {e}") from e

    @classmethod
    def from_joints(cls, joints: np.ndarray) -> "BodyDims":
        """Estimate dimensions from the 15 ground-truth joints of one frame (DATASET.md order, mm).

        Lengths are joint distances (left/right averaged); radii are the defaults scaled by the estimated
        height over the 1750 mm reference.
        """
        j = np.asarray(joints, dtype=np.float64)
        if j.shape != (15, 3) or not np.all(np.isfinite(j)):
            raise BodyError(f"joints must be a finite (15, 3) array, got shape {j.shape}")
        J = {n: j[i] for i, n in enumerate(JOINT_NAMES)}
        d = lambda a, b: float(np.linalg.norm(J[a] - J[b]))  # noqa: E731
        mean2 = lambda a, b, c, e: 0.5 * (d(a, b) + d(c, e))  # noqa: E731
        axis = J["thorax"] - J["pelvis"]
        axis /= max(np.linalg.norm(axis), 1e-9)
        drops = []
        for s in ("lshoulder", "rshoulder"):
            v = J[s] - J["thorax"]
            drops.append(math.degrees(math.asin(np.clip(-(v @ axis) / max(np.linalg.norm(v), 1e-9), -1, 1))))
        lengths = dict(_DEFAULT_LENGTHS)
        lengths.update(
            torso=d("pelvis", "thorax"),
            neck_head=d("thorax", "head"),
            clavicle=mean2("thorax", "lshoulder", "thorax", "rshoulder"),
            shoulder_drop=float(np.mean(drops)),
            upper_arm=mean2("lshoulder", "lelbow", "rshoulder", "relbow"),
            forearm=mean2("lelbow", "lwrist", "relbow", "rwrist"),
            hip_half_width=0.5 * d("lhip", "rhip"),
            thigh=mean2("lhip", "lknee", "rhip", "rknee"),
            shin=mean2("lknee", "lankle", "rknee", "rankle"),
        )
        est = BodyDims(lengths, _DEFAULT_RADII)
        f = est.height / BodyDims().height
        L = dict(est.lengths)
        for k in ("hand", "foot", "head_radius"):
            L[k] = _DEFAULT_LENGTHS[k] * f
        return BodyDims(L, {k: (a * f, b * f) for k, (a, b) in _DEFAULT_RADII.items()})


# ----------------------------------------------------------------------------------------------------------
# The body pytree and forward kinematics
# ----------------------------------------------------------------------------------------------------------


def _rot(axis: int, angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(angle), jnp.zeros_like(angle)
    if axis == 0:
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def _rot_np(axis: int, angle: float) -> np.ndarray:
    return np.asarray(_rot(axis, jnp.float32(angle)), dtype=np.float64)


def _up_rotation(up) -> np.ndarray:
    """The rotation taking the model's +z onto the world ``up`` (minimal rotation; identity for z-up)."""
    u = np.asarray(up, dtype=np.float64)
    n = np.linalg.norm(u)
    if u.shape != (3,) or not np.isfinite(n) or n == 0:
        raise BodyError(f"up must be a non-zero 3-vector, got {up!r}")
    u = u / n
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, u), float(z @ u)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


class Segment(NamedTuple):
    name: str
    node: int
    start: tuple[float, float, float]  # cone axis ends in the node's frame (mm)
    end: tuple[float, float, float]
    radii: tuple[float, float]


def _segments(dims: BodyDims) -> tuple[Segment, ...]:
    L, R = dims.lengths, dims.radii
    n = NODE_INDEX
    hr = L["head_radius"]
    segs = [
        Segment("pelvis", n["pelvis"], (0, L["hip_half_width"], 0), (0, -L["hip_half_width"], 0), R["pelvis"]),
        Segment("torso", n["torso"], (0, 0, 0.0), (0, 0, L["torso"]), R["torso"]),
        Segment("neck", n["head"], (0, 0, 0), (0, 0, max(L["neck_head"] - 0.8 * hr, 1.0)), R["neck"]),
        Segment("head", n["head"], (0, 0, L["neck_head"] - 0.9 * hr), (0, 0, L["neck_head"] + 0.9 * hr), R["head"]),
    ]
    for side in "lr":
        segs += [
            Segment(f"{side}clavicle", n[f"{side}clavicle"], (0, 0, 0), (0, 0, -L["clavicle"]), R[f"{side}clavicle"]),
            Segment(f"{side}upperarm", n[f"{side}shoulder"], (0, 0, 0), (0, 0, -L["upper_arm"]), R[f"{side}upperarm"]),
            Segment(f"{side}lowerarm", n[f"{side}elbow"], (0, 0, 0), (0, 0, -L["forearm"]), R[f"{side}lowerarm"]),
            Segment(
                f"{side}hand",
                n[f"{side}elbow"],
                (0, 0, -L["forearm"]),
                (0, 0, -L["forearm"] - L["hand"]),
                R[f"{side}hand"],
            ),
        ]
    for side in "lr":
        fz = -L["shin"] - 0.5 * R[f"{side}foot"][0]
        segs += [
            Segment(f"{side}upperleg", n[f"{side}hip"], (0, 0, 0), (0, 0, -L["thigh"]), R[f"{side}upperleg"]),
            Segment(f"{side}lowerleg", n[f"{side}knee"], (0, 0, 0), (0, 0, -L["shin"]), R[f"{side}lowerleg"]),
            Segment(
                f"{side}foot",
                n[f"{side}knee"],
                (-0.25 * L["foot"], 0, fz),
                (0.75 * L["foot"], 0, fz),
                R[f"{side}foot"],
            ),
        ]
    order = {s: i for i, s in enumerate(SEGMENT_NAMES)}
    return tuple(sorted(segs, key=lambda s: order[s.name]))


class Body(eqx.Module):
    """Kinematic tree + cone geometry of one subject, all arrays: a body of other dimensions reuses every
    compiled program (keep the `BodyDims` it came from beside it, e.g. ``Tracker.dims``).

    Build with :meth:`Body.create`. ``fk``/``joint_positions`` are pure and work under jit and vmap.
    """

    offsets: Float[Array, "13 3"]  # node origin in the parent frame (mm)
    rest: Float[Array, "13 3 3"]  # fixed rotation of the node frame relative to its parent, before DOFs
    base: Float[Array, "3 3"]  # model (z-up) -> world
    seg_node: Int[Array, " S"]
    seg_start: Float[Array, "S 3"]
    seg_end: Float[Array, "S 3"]
    seg_radii: Float[Array, "S 2"]
    joint_node: Int[Array, " 15"]
    joint_local: Float[Array, "15 3"]
    limits: Float[Array, "31 2"]

    @classmethod
    def create(cls, dims: BodyDims | None = None, up=(0.0, 0.0, 1.0), limits: np.ndarray | None = None) -> "Body":
        dims = BodyDims() if dims is None else dims
        L = dims.lengths
        drop = math.radians(L["shoulder_drop"])
        offsets = np.zeros((13, 3))
        rest = np.tile(np.eye(3), (13, 1, 1))
        n = NODE_INDEX
        thorax = (0.0, 0.0, L["torso"])
        offsets[n["lclavicle"]] = offsets[n["rclavicle"]] = offsets[n["head"]] = thorax
        # Clavicle frames: bone along local -z pointing out to the shoulder and `drop` below horizontal.
        rest[n["lclavicle"]] = _rot_np(0, math.pi / 2 - drop)
        rest[n["rclavicle"]] = _rot_np(0, -(math.pi / 2 - drop))
        offsets[n["lshoulder"]] = offsets[n["rshoulder"]] = (0.0, 0.0, -L["clavicle"])
        rest[n["lshoulder"]] = rest[n["lclavicle"]].T  # back to the upright limb frame: arm hangs along -z
        rest[n["rshoulder"]] = rest[n["rclavicle"]].T
        offsets[n["lelbow"]] = offsets[n["relbow"]] = (0.0, 0.0, -L["upper_arm"])
        offsets[n["lhip"]] = (0.0, L["hip_half_width"], 0.0)
        offsets[n["rhip"]] = (0.0, -L["hip_half_width"], 0.0)
        offsets[n["lknee"]] = offsets[n["rknee"]] = (0.0, 0.0, -L["thigh"])

        segs = _segments(dims)
        jl = {
            "pelvis": ("pelvis", (0, 0, 0)),
            "thorax": ("torso", thorax),
            "head": ("head", (0, 0, L["neck_head"])),
            "lshoulder": ("lshoulder", (0, 0, 0)),
            "lelbow": ("lelbow", (0, 0, 0)),
            "lwrist": ("lelbow", (0, 0, -L["forearm"])),
            "rshoulder": ("rshoulder", (0, 0, 0)),
            "relbow": ("relbow", (0, 0, 0)),
            "rwrist": ("relbow", (0, 0, -L["forearm"])),
            "lhip": ("lhip", (0, 0, 0)),
            "lknee": ("lknee", (0, 0, 0)),
            "lankle": ("lknee", (0, 0, -L["shin"])),
            "rhip": ("rhip", (0, 0, 0)),
            "rknee": ("rknee", (0, 0, 0)),
            "rankle": ("rknee", (0, 0, -L["shin"])),
        }
        assert [s.node for s in segs] == [n[SEGMENT_NODE[name]] for name in SEGMENT_NAMES]
        lim = default_limits() if limits is None else np.asarray(limits, dtype=np.float64)
        if lim.shape != (N_DOF, 2) or not np.all(lim[:, 0] <= lim[:, 1]):
            raise BodyError(f"limits must be a (31, 2) array with lower <= upper, got shape {lim.shape}")
        f32 = lambda a: jnp.asarray(np.asarray(a, dtype=np.float64), dtype=jnp.float32)  # noqa: E731
        return cls(
            offsets=f32(offsets),
            rest=f32(rest),
            base=f32(_up_rotation(up)),
            seg_node=jnp.asarray([s.node for s in segs], dtype=jnp.int32),
            seg_start=f32([s.start for s in segs]),
            seg_end=f32([s.end for s in segs]),
            seg_radii=f32([s.radii for s in segs]),
            joint_node=jnp.asarray([NODE_INDEX[jl[j][0]] for j in JOINT_NAMES], dtype=jnp.int32),
            joint_local=f32([jl[j][1] for j in JOINT_NAMES]),
            limits=f32(lim),
        )

    @property
    def n_segments(self) -> int:
        return len(SEGMENT_NAMES)

    @property
    def lower(self) -> Float[Array, " 31"]:
        return self.limits[:, 0]

    @property
    def upper(self) -> Float[Array, " 31"]:
        return self.limits[:, 1]

    def clip(self, pose: Float[Array, "... 31"]) -> Float[Array, "... 31"]:
        return jnp.clip(pose, self.lower, self.upper)


def _local_rotations(pose: Float[Array, " 31"]) -> list:
    """DOF rotation of each node: root Rz Ry Rx, all others Rx Ry Rz (see the module note)."""
    out = []
    for k, node in enumerate(NODES):
        mats = [_rot(ax, pose[DOF_INDEX[d]]) for ax, d in enumerate(node.dofs) if d is not None]
        out.append(functools.reduce(jnp.matmul, mats[::-1] if k == 0 else mats))
    return out


# Static tables for the vectorised FK: each node's three DOF indices (-1: locked), and the tree by depth.
_NODE_DOFS = np.array([[DOF_INDEX[d] if d else -1 for d in nd.dofs] for nd in NODES])


def _depth(k: int) -> int:
    return 0 if NODES[k].parent < 0 else 1 + _depth(NODES[k].parent)


_LEVELS = [np.array([k for k in range(len(NODES)) if _depth(k) == d]) for d in range(1 + max(map(_depth, range(13))))]
_ORDER = np.concatenate(_LEVELS)  # nodes level by level
_POS_IN_ORDER = np.argsort(_ORDER)


def _local_rotations_all(pose: Float[Array, " 31"]) -> Float[Array, "13 3 3"]:
    """Every node's DOF rotation at once, in closed form: Rx(α) Ry(β) Rz(γ), the root Rz(γ) Ry(β) Rx(α)."""
    ang = jnp.where(_NODE_DOFS >= 0, pose[np.maximum(_NODE_DOFS, 0)], 0.0)
    c, s = jnp.cos(ang), jnp.sin(ang)
    ca, cb, cg, sa, sb, sg = c[:, 0], c[:, 1], c[:, 2], s[:, 0], s[:, 1], s[:, 2]
    xyz = [
        [cb * cg, -cb * sg, sb],
        [sa * sb * cg + ca * sg, ca * cg - sa * sb * sg, -sa * cb],
        [sa * sg - ca * sb * cg, ca * sb * sg + sa * cg, ca * cb],
    ]
    zyx = [
        [cg * cb, cg * sb * sa - sg * ca, sg * sa + cg * sb * ca],
        [sg * cb, cg * ca + sg * sb * sa, sg * sb * ca - cg * sa],
        [-sb, cb * sa, cb * ca],
    ]
    root = np.arange(len(NODES)) == 0
    return jnp.stack([jnp.stack([jnp.where(root, zyx[i][j], xyz[i][j]) for j in range(3)], -1) for i in range(3)], -2)


def _mm(A, B):
    """Batched 3×3 products ``A @ B`` (or matrix-vector when ``B`` is a stack of vectors), as a broadcast
    multiply and a sum: XLA fuses them, and nested vmaps of a batched ``dot_general`` trip an XLA CPU verifier bug
    (seen with jax 0.10.2: "Expected instruction to have shape f32[5,2,4,3,3], actual f32[4,5,2,3,3]").

    # NOTE (session 9): was three products and two sums per call, written out (~45 ops each, 4,566 of the APSO
    # frame program's 19,276 traced operations); one multiply and one reduction compile the frame ~4 s faster
    # (26 -> 22 s) at the same frame time (experiments/RESULTS.md §18)."""
    if B.ndim == A.ndim - 1:
        return jnp.sum(A * B[..., None, :], axis=-1)
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def fk(body: Body, pose: Float[Array, " 31"]) -> tuple[Float[Array, "13 3 3"], Float[Array, "13 3"]]:
    """Forward kinematics of one pose: world rotation and origin (mm) of every node frame.

    vmap it for a batch: ``jax.vmap(fk, (None, 0))(body, poses)``. Nodes of the same depth in the tree are
    composed together (5 batched products instead of 13 chained ones: fewer, larger ops).
    """
    pose = jnp.asarray(pose, dtype=jnp.float32)
    M = _mm(body.rest, _local_rotations_all(pose))  # rest @ local per node
    Rs, ts = [], []
    for d, lv in enumerate(_LEVELS):
        if d == 0:
            R = _mm(body.base[None], M[lv])
            t = pose[0:3] + _mm(body.base[None], body.offsets[lv])
        else:
            par = _POS_IN_ORDER[np.array([NODES[k].parent for k in lv])]  # rows of the levels so far
            Rp, tp = jnp.concatenate(Rs)[par], jnp.concatenate(ts)[par]
            R = _mm(Rp, M[lv])
            t = tp + _mm(Rp, body.offsets[lv])
        Rs.append(R)
        ts.append(t)
    return jnp.concatenate(Rs)[_POS_IN_ORDER], jnp.concatenate(ts)[_POS_IN_ORDER]


def to_world(R: Float[Array, "13 3 3"], t: Float[Array, "13 3"], node: Int[Array, " P"], local: Float[Array, "P 3"]):
    """Points given in node frames -> world (mm)."""
    return jnp.einsum("pij,pj->pi", R[node], local) + t[node]


def joint_positions(body: Body, pose: Float[Array, " 31"]) -> Float[Array, "15 3"]:
    """The 15 DATASET.md joints (pelvis, thorax, head, lshoulder, …, rankle) in world mm."""
    R, t = fk(body, pose)
    return to_world(R, t, body.joint_node, body.joint_local)


def segment_axes(body: Body, pose: Float[Array, " 31"]) -> tuple[Float[Array, "S 3"], Float[Array, "S 3"]]:
    """World positions of every cone's proximal and distal axis ends."""
    R, t = fk(body, pose)
    return to_world(R, t, body.seg_node, body.seg_start), to_world(R, t, body.seg_node, body.seg_end)


# ----------------------------------------------------------------------------------------------------------
# Named access to pose vectors
# ----------------------------------------------------------------------------------------------------------


def zero_pose() -> np.ndarray:
    return np.zeros(N_DOF, dtype=np.float32)


def pose_from_dict(values: Mapping[str, float], base=None) -> np.ndarray:
    """A pose vector from ``{"rx": 0.0, "beta11": 0.5, ...}``; unnamed DOFs from ``base`` (default zeros)."""
    pose = zero_pose() if base is None else np.array(base, dtype=np.float32, copy=True)
    for k, v in values.items():
        if k not in DOF_INDEX:
            raise KeyError(f"unknown DOF {k!r}; DOF names are {DOF_NAMES}")
        pose[DOF_INDEX[k]] = v
    return pose


def pose_to_dict(pose) -> dict[str, float]:
    p = np.asarray(pose)
    if p.shape != (N_DOF,):
        raise ValueError(f"a pose has shape (31,), got {p.shape}")
    return {n: float(p[i]) for i, n in enumerate(DOF_NAMES)}


batch_joint_positions = jax.jit(jax.vmap(joint_positions, in_axes=(None, 0)))
