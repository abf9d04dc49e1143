"""Limb hypotheses: a small library of whole-limb configurations, tried on every frame (issue 9, item 3).

A fast limb (a kicking leg's knee straightens by up to 47° a frame, a punching arm extends in two frames:
RESULTS §21.3) leaves every box of the local searches; the searches then follow the wrong local optimum
(the thigh turned out to its abduction and twist limits, the knee bent fully) and the loss grows over several
frames, which a lost-track test against running statistics does not see. So every frame each limb's
configuration is also tried from a fixed library, one limb at a time, the rest of the body as estimated: a
leg's hip flexion × knee flexion on a grid, an arm's shoulder direction (hanging, forward, up-forward, back,
to the side) × elbow flexion. The candidates are scored on the whole body; each limb's best one, where it
scores better than the estimate, seeds a particle of the whole-body search (`apsojax.track.body_search`),
which refines it with the rest of the body. The library is angles relative to the limb's parent (Table 1's
joints), not motions: no walk, kick or punch is assumed.

# NOTE (why a library and not only detection): the issue names limb hypotheses as part of recovery, which runs
# when the lost-track test fires. On the kicks the test does not fire (RESULTS §21.3: 0.0-0.2 frames a trial),
# because the loss is gradual. Scoring the library every frame costs `n_candidates()` + 1 evaluations a pass
# (85, about 1% of an HPSO frame; a recovery pass scores it again), so it needs no detector.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .body import DOF_INDEX

__all__ = ["LIMBS", "candidates", "n_candidates"]

# limb name -> its DOFs set by a hypothesis (the clavicles keep their estimate)
LIMBS: dict[str, tuple[str, ...]] = {
    "larm": ("alpha4", "beta4", "gamma4", "beta5"),
    "rarm": ("alpha7", "beta7", "gamma7", "beta8"),
    "lleg": ("alpha10", "beta10", "gamma10", "beta11"),
    "rleg": ("alpha12", "beta12", "gamma12", "beta13"),
}

# Angles in degrees, signs as in `apsojax.body` (β < 0 raises a hanging limb forwards; knee flexion β > 0,
# elbow flexion β < 0; α > 0 moves a left limb outwards, a right limb inwards, so the right side's α is negated).
_HIP_FLEXION = (30.0, 0.0, -30.0, -60.0, -90.0, -120.0)
_KNEE_FLEXION = (0.0, 45.0, 90.0, 135.0)
_SHOULDER = ((0.0, 0.0), (0.0, -45.0), (0.0, -90.0), (0.0, -135.0), (0.0, 40.0), (90.0, 0.0))  # (α, β), left
_ELBOW_FLEXION = (0.0, -60.0, -120.0)


def _library() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(static) The candidates' DOF indices (N, 4), their values in radians (N, 4) and their limb (N,)."""
    idx, val, limb = [], [], []
    for k, (name, dofs) in enumerate(LIMBS.items()):
        side = -1.0 if name[0] == "r" else 1.0
        if name.endswith("leg"):
            rows = [(0.0, h, 0.0, kn) for h in _HIP_FLEXION for kn in _KNEE_FLEXION]
        else:
            rows = [(side * a, b, 0.0, e) for a, b in _SHOULDER for e in _ELBOW_FLEXION]
        for r in rows:
            idx.append([DOF_INDEX[d] for d in dofs])
            val.append(np.radians(r))
            limb.append(k)
    return np.asarray(idx, np.int32), np.asarray(val, np.float32), np.asarray(limb, np.int32)


_IDX, _VAL, _LIMB = _library()


def n_candidates() -> int:
    """The library's size: the evaluations a frame spends on it."""
    return len(_LIMB)


def candidates(pose: Float[Array, " 31"], lower, upper) -> tuple[Float[Array, "N 31"], Int[Array, " N"]]:
    """Every library candidate: ``pose`` with one limb's DOFs set from the library, clipped to the limits
    ``lower``/``upper``; and each candidate's limb (an index into `LIMBS`)."""
    idx = jnp.asarray(_IDX)
    vals = jnp.clip(jnp.asarray(_VAL), lower[idx], upper[idx])
    rows = jnp.arange(idx.shape[0])[:, None]
    poses = jnp.broadcast_to(pose, (idx.shape[0], pose.shape[0])).at[rows, idx].set(vals)
    return poses, jnp.asarray(_LIMB)
