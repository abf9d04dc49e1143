"""The hierarchy of HPSO (John et al. 2009; Ivekovic et al. 2010, §5, Table 2) as data.

Each step optimises a few DOFs with all others fixed at the current best. A `Hierarchy` is built once from any
sequence of `Step`s (Table 2's by default, or a user's own): it holds the steps, their padded index tables for
the compiled frame, which segments each step scores, and the partial-evaluation layout.

Which segments a step scores is a choice (the paper scores the whole body):
``"whole"`` scores every segment in every step; ``"placed"`` scores only the segments whose pose this frame
has already placed (pelvis, torso, clavicles, neck, head and the upper arms hanging from them for steps 1–3,
then each limb as it is placed).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .body import DOF_INDEX, DOF_NAMES, N_DOF, NODE_INDEX, NODES, SEGMENT_NAMES, SEGMENT_NODE


class Step(NamedTuple):
    name: str
    dofs: tuple[str, ...]
    segments: tuple[str, ...]  # segments that become placed at this step
    half_range: tuple[float, ...]  # search half-width around the swarm centre at A = 2 (mm / degrees)


# NOTE: steps 1-3 also score the upper arms, which hang from the shoulders and turn rigidly with the torso.
# Measured on the example walk at the ground-truth poses: with the trunk alone (round cones for pelvis and
# torso, thin clavicles) a 20-40° torso twist scored *better* than the truth in 2-24 of 48 probes (it hides
# the clavicles inside the torso's outline); with the upper arms added, every probe scored worse by > 0.08.
_TRUNK = ("pelvis", "torso", "lclavicle", "rclavicle", "neck", "head", "lupperarm", "rupperarm")

# Table 2 of the paper, in its order. Search ranges (at the HPSO inertia A = 2; the box scales with A, see
# `apsojax.track`) are ours: the paper's swarm "visits the entire search space" at A = 2, and these boxes cover
# a fast walk's frame-to-frame motion at 30 fps with room to spare.
TABLE2: tuple[Step, ...] = (
    Step("position", ("rx", "ry", "rz"), _TRUNK, (100.0, 100.0, 60.0)),
    Step("orientation", ("alpha1", "beta1", "gamma1"), (), (12.0, 12.0, 25.0)),
    Step("torso", ("beta2", "gamma2"), (), (15.0, 20.0)),
    Step("left upper arm", ("alpha3", "beta3", "alpha4", "beta4"), (), (10.0, 10.0, 30.0, 40.0)),
    Step("left lower arm", ("gamma4", "beta5"), ("llowerarm", "lhand"), (30.0, 40.0)),
    Step("right upper arm", ("alpha6", "beta6", "alpha7", "beta7"), (), (10.0, 10.0, 30.0, 40.0)),
    Step("right lower arm", ("gamma7", "beta8"), ("rlowerarm", "rhand"), (30.0, 40.0)),
    Step("head", ("alpha9", "beta9", "gamma9"), (), (15.0, 15.0, 25.0)),
    Step("left upper leg", ("alpha10", "beta10"), ("lupperleg",), (15.0, 35.0)),
    Step("left lower leg", ("gamma10", "beta11"), ("llowerleg", "lfoot"), (25.0, 40.0)),
    Step("right upper leg", ("alpha12", "beta12"), ("rupperleg",), (15.0, 35.0)),
    Step("right lower leg", ("gamma12", "beta13"), ("rlowerleg", "rfoot"), (25.0, 40.0)),
)


class PartialGroup(NamedTuple):
    """Consecutive steps whose moving, scored segments fit one static length ``K`` (see `partial_layout`)."""

    start: int
    stop: int
    seg_index: tuple[tuple[int, ...], ...]  # (stop - start, K), padded with 0
    seg_valid: tuple[tuple[bool, ...], ...]  # (stop - start, K)


class Hierarchy(eqx.Module):
    """A hierarchy of search steps, built once (:meth:`build`): the steps themselves, their arrays for the
    compiled frame (leaves; may be stacked/vmapped), and the partial-evaluation layout (static).

    ``dof_index``/``dof_valid`` (steps × D) pad every step to the widest one so that one compiled step body
    serves all steps inside a ``lax.scan``; padded slots are pinned (zero search range) and never written.
    """

    dof_index: Int[Array, "steps D"]
    dof_valid: Bool[Array, "steps D"]
    half_range: Float[Array, "steps D"]  # mm / radians at A = 2; 0 on padded slots
    seg_weights: Float[Array, "steps S"]  # 1 where the step's fitness scores the segment
    steps: tuple[Step, ...] = eqx.field(static=True)
    scoring: str = eqx.field(static=True)
    groups: tuple[PartialGroup, ...] = eqx.field(static=True)  # partial evaluation: runs of steps (see below)

    @classmethod
    def build(cls, steps, scoring: Literal["placed", "whole"] = "placed") -> "Hierarchy":
        """The hierarchy of ``steps`` (a sequence of `Step`), each scoring the segments placed so far
        (``"placed"``) or the whole body (``"whole"``, the paper's). Names, DOFs and segments are checked."""
        steps = tuple(
            Step(str(s.name), tuple(s.dofs), tuple(s.segments), tuple(float(r) for r in s.half_range)) for s in steps
        )
        _check(steps, scoring)
        D = max(len(s.dofs) for s in steps)
        n = len(steps)
        idx = np.zeros((n, D), np.int32)
        valid = np.zeros((n, D), bool)
        rng = np.zeros((n, D), np.float64)
        w = np.zeros((n, len(SEGMENT_NAMES)), np.float32)
        placed: set[str] = set()
        seg_i = {s: i for i, s in enumerate(SEGMENT_NAMES)}
        for k, s in enumerate(steps):
            for j, (d, r) in enumerate(zip(s.dofs, s.half_range)):
                idx[k, j] = DOF_INDEX[d]
                valid[k, j] = True
                rng[k, j] = r if DOF_INDEX[d] < 3 else np.deg2rad(r)
            placed |= set(s.segments)
            if scoring == "whole":
                w[k] = 1.0
            else:
                w[k, [seg_i[x] for x in placed]] = 1.0
        groups = partial_layout(steps, w)
        return cls(
            jnp.asarray(idx), jnp.asarray(valid), jnp.asarray(rng, jnp.float32), jnp.asarray(w), steps, scoring, groups
        )

    @property
    def n_steps(self) -> int:
        return len(self.steps)

    @property
    def max_dofs(self) -> int:
        return self.dof_index.shape[-1]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.steps)


def _check(steps: tuple[Step, ...], scoring: str) -> None:
    if scoring not in ("placed", "whole"):
        raise ValueError(f"scoring must be 'placed' or 'whole', got {scoring!r}")
    if not steps:
        raise ValueError("a hierarchy needs at least one step")
    seen: dict[str, str] = {}
    for s in steps:
        if not s.dofs:
            raise ValueError(f"hierarchy step {s.name!r} has no DOFs")
        if len(s.half_range) != len(s.dofs):
            raise ValueError(f"hierarchy step {s.name!r}: {len(s.dofs)} DOFs but {len(s.half_range)} half-ranges")
        for d, r in zip(s.dofs, s.half_range):
            if d not in DOF_INDEX:
                raise ValueError(f"hierarchy step {s.name!r}: unknown DOF {d!r} (see apsojax.DOF_NAMES)")
            if d in seen:
                raise ValueError(f"hierarchy step {s.name!r}: DOF {d!r} is already searched by step {seen[d]!r}")
            if not (np.isfinite(r) and r >= 0):
                raise ValueError(f"hierarchy step {s.name!r}: half-range of {d!r} must be finite and >= 0, got {r}")
            seen[d] = s.name
        bad = [x for x in s.segments if x not in SEGMENT_NAMES]
        if bad:
            raise ValueError(f"hierarchy step {s.name!r}: unknown segment(s) {bad} (see apsojax.SEGMENT_NAMES)")


def hpso_hierarchy(scoring: Literal["placed", "whole"] = "placed") -> Hierarchy:
    """The 12 steps of Table 2."""
    return Hierarchy.build(TABLE2, scoring)


def flat_hierarchy() -> Hierarchy:
    """The non-hierarchical baseline: one 31-D search scoring the whole body."""
    ranges = {d: r for s in TABLE2 for d, r in zip(s.dofs, s.half_range)}
    return Hierarchy.build((Step("all", DOF_NAMES, SEGMENT_NAMES, tuple(ranges[d] for d in DOF_NAMES)),), "whole")


def moved_segments(dofs) -> frozenset[str]:
    """The segments that change when any of ``dofs`` changes: those on the DOFs' nodes and below them."""
    node_of = {d: k for k, nd in enumerate(NODES) for d in nd.dofs if d is not None}
    node_of.update(rx=0, ry=0, rz=0)  # the root position moves the whole body
    moved = {node_of[d] for d in dofs}
    changed = True
    while changed:  # close under "child of a moved node" (NODES lists parents before children)
        new = {k for k, nd in enumerate(NODES) if nd.parent in moved} - moved
        moved |= new
        changed = bool(new)
    return frozenset(s for s in SEGMENT_NAMES if NODE_INDEX[SEGMENT_NODE[s]] in moved)


def partial_layout(steps: tuple[Step, ...], seg_weights) -> tuple[PartialGroup, ...]:
    """Which segments each step must evaluate per particle (scored and moved by the step), grouped.

    The other scored segments contribute a constant within the step (:func:`apsojax.fitness.fixed_part`).
    Steps are grouped into runs of similar size, each run padded to its largest count, so that a run is one
    ``lax.scan`` with a static shape: for Table 2 with "placed" scoring, steps 1–3 evaluate the 8 trunk
    segments and steps 4–12 at most 3, instead of 18 each.
    """
    w = np.asarray(seg_weights)
    sets = []
    for k, st in enumerate(steps):
        moved = moved_segments(st.dofs)
        sets.append([i for i, s in enumerate(SEGMENT_NAMES) if s in moved and w[k, i] > 0])
    groups, start = [], 0
    for k in range(1, len(sets) + 1):
        top = max(len(x) for x in sets[start:k])
        # a new run where a step needs less than half the run's width, and padding would waste > 4 segments
        if k == len(sets) or (len(sets[k]) * 2 < top and top - len(sets[k]) > 4):
            K = max(1, top)
            rows = [tuple(x) + (0,) * (K - len(x)) for x in sets[start:k]]
            oks = [(True,) * len(x) + (False,) * (K - len(x)) for x in sets[start:k]]
            groups.append(PartialGroup(start, k, tuple(rows), tuple(oks)))
            start = k
    return tuple(groups)


def dof_half_ranges(hierarchy: Hierarchy) -> Float[Array, " 31"]:
    """Each DOF's search half-range in ``hierarchy`` (mm / radians at A = 2; 0 for a DOF no step moves)."""
    r = jnp.where(hierarchy.dof_valid, hierarchy.half_range, 0.0)
    return jnp.zeros((N_DOF,), jnp.float32).at[hierarchy.dof_index].max(r)


def scatter_dofs(pose: Float[Array, " 31"], h_idx, h_valid, values) -> Float[Array, " 31"]:
    """Write a step's DOF values into a pose (padded slots leave the pose unchanged)."""
    # add deltas rather than set values: padded slots repeat an index, and a duplicate scatter-set has no
    # defined winner, while adding 0 is harmless
    return pose.at[h_idx].add(jnp.where(h_valid, values - pose[h_idx], 0.0))


assert sum(len(s.dofs) for s in TABLE2) == N_DOF and sorted(d for s in TABLE2 for d in s.dofs) == sorted(DOF_NAMES)
