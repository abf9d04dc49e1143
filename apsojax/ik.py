"""Inverse kinematics: fit the 31 DOF to 15 observed 3D joints with optimistix's Levenberg–Marquardt.

Used to initialise a sequence's first frame from ground-truth joints, to turn mocap into poses, and to get
the "ground-truth pose" at which the fitness is checked.

# NOTE: joint limits. Levenberg–Marquardt is unconstrained, so each bounded DOF is re-parametrised as
# x = lo + (hi − lo)(1 + sin z)/2 (the MINUIT transform): every z maps inside the limits and the fit never
# leaves them. Six DOFs cannot be seen from 15 joints (head twist, a straight limb's twist, ...); a weak
# prior (``prior_mm_per_rad``) pulls them to 0 so the answer is unique, costing well under 1 mm elsewhere.
# The fit is non-convex (a bent knee can be reached by hip flexion + twist, or by abduction), so
# :func:`fit_pose` runs several starts at once under vmap and keeps the best.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .body import DOF_INDEX, JOINT_NAMES, N_DOF, Body, joint_positions


class IKResult(NamedTuple):
    pose: Float[Array, "... 31"]
    rms_mm: Float[Array, "..."]  # RMS joint distance of the fit
    max_mm: Float[Array, "..."]  # largest joint distance


def _to_pose(z, lo, hi):
    return lo + (hi - lo) * 0.5 * (1.0 + jnp.sin(z))


def _to_z(pose, lo, hi):
    span = jnp.maximum(hi - lo, 1e-6)
    return jnp.arcsin(jnp.clip(2.0 * (pose - lo) / span - 1.0, -1.0 + 1e-6, 1.0 - 1e-6))


def initial_pose(joints: Float[Array, "15 3"], up=(0.0, 0.0, 1.0)) -> Float[Array, " 31"]:
    """A neutral pose placed at the joints' pelvis and turned to face where the hips say the body faces."""
    j = {n: joints[i] for i, n in enumerate(JOINT_NAMES)}
    up = jnp.asarray(up, jnp.float32)
    up = up / jnp.linalg.norm(up)
    left = j["lhip"] - j["rhip"] + j["lshoulder"] - j["rshoulder"]
    left = left - (left @ up) * up
    fwd = jnp.cross(left, up)
    # heading about `up` measured in the model's base frame (x forward at zero heading)
    from .body import _up_rotation

    base = jnp.asarray(_up_rotation(np.asarray(up)), jnp.float32)
    f_model = base.T @ fwd
    pose = jnp.zeros(N_DOF, jnp.float32)
    pose = pose.at[0:3].set(j["pelvis"])
    return pose.at[DOF_INDEX["gamma1"]].set(jnp.arctan2(f_model[1], f_model[0]))


def _fit_one(body: Body, joints, start, prior, max_steps):
    lo, hi = body.lower, body.upper
    lo = lo.at[0:3].set(start[0:3] - 3000.0)  # position: a box around the start keeps the map well scaled
    hi = hi.at[0:3].set(start[0:3] + 3000.0)

    def residual(z, args):
        pose = _to_pose(z, lo, hi)
        r = (joint_positions(body, pose) - joints).reshape(-1)
        return jnp.concatenate([r, prior * pose[3:]])

    solver = optx.LevenbergMarquardt(rtol=1e-7, atol=1e-6)
    sol = optx.least_squares(residual, solver, _to_z(start, lo, hi), max_steps=max_steps, throw=False)
    pose = _to_pose(sol.value, lo, hi)
    d = jnp.linalg.norm(joint_positions(body, pose) - joints, axis=-1)
    return pose, jnp.sqrt(jnp.mean(d**2)), jnp.max(d)


@eqx.filter_jit
def _fit_multi(body: Body, joints, starts, prior, max_steps: int):
    poses, rms, mx = jax.vmap(_fit_one, in_axes=(None, None, 0, None, None))(body, joints, starts, prior, max_steps)
    best = jnp.argmin(rms)
    return IKResult(poses[best], rms[best], mx[best])


def _starts(body: Body, joints, guess, n_starts: int, key):
    base = initial_pose(joints, np.asarray(body.base[:, 2])) if guess is None else jnp.asarray(guess, jnp.float32)
    if n_starts <= 1:
        return base[None]
    lo, hi = body.lower[3:], body.upper[3:]
    # random starts spread over a third of each joint's range around the neutral guess (root position fixed)
    u = jax.random.uniform(key, (n_starts - 1, N_DOF - 3), minval=-1.0, maxval=1.0)
    ang = jnp.clip(base[3:] + u * (hi - lo) / 6.0, lo, hi)
    rnd = jnp.concatenate([jnp.broadcast_to(base[:3], (n_starts - 1, 3)), ang], axis=1)
    return jnp.concatenate([base[None], rnd], axis=0)


def fit_pose(
    body: Body,
    joints,
    *,
    guess=None,
    n_starts: int = 8,
    prior_mm_per_rad: float = 5.0,
    max_steps: int = 200,
    seed: int = 0,
) -> IKResult:
    """Fit one pose to 15 joints (DATASET.md order, world mm).

    **Arguments:**
    - `joints`: (15, 3) array.
    - `guess`: a starting pose (e.g. the previous frame's); default: neutral pose at the pelvis, hips' heading.
    - `n_starts`: starts solved at once (the guess plus random ones); the lowest RMS wins.
    - `prior_mm_per_rad`: weight of the pull of unobservable angles towards 0.
    """
    joints = jnp.asarray(joints, jnp.float32)
    if joints.shape != (15, 3):
        raise ValueError(f"fit_pose: joints must have shape (15, 3), got {tuple(joints.shape)}")
    if not bool(jnp.all(jnp.isfinite(joints))):
        raise ValueError("fit_pose: joints contain NaN or inf")
    starts = _starts(body, joints, guess, n_starts, jax.random.key(seed))
    return _fit_multi(body, joints, starts, jnp.float32(prior_mm_per_rad), max_steps)


def fit_sequence(
    body: Body, joints, *, n_starts: int = 8, prior_mm_per_rad: float = 5.0, max_steps: int = 200, seed: int = 0
) -> IKResult:
    """Fit every frame of a (F, 15, 3) trajectory; each frame also starts from the previous frame's fit."""
    joints = np.asarray(joints, np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (15, 3):
        raise ValueError(f"fit_sequence: joints must have shape (frames, 15, 3), got {joints.shape}")
    poses, rms, mx = [], [], []
    prev = None
    for f in range(joints.shape[0]):
        r = fit_pose(
            body, joints[f], n_starts=n_starts, prior_mm_per_rad=prior_mm_per_rad, max_steps=max_steps, seed=seed + f
        )
        if prev is not None:
            warm = fit_pose(
                body, joints[f], guess=prev, n_starts=1, prior_mm_per_rad=prior_mm_per_rad, max_steps=max_steps
            )
            r = warm if float(warm.rms_mm) <= float(r.rms_mm) else r
        prev = r.pose
        poses.append(r.pose)
        rms.append(r.rms_mm)
        mx.append(r.max_mm)
    return IKResult(jnp.stack(poses), jnp.stack(rms), jnp.stack(mx))
