"""The pose a frame's 2D keypoints point to: a per-frame hypothesis for tracking (issue 10; not in the paper,
whose cues are edges and silhouettes, §4.3).

Inside the frame program (arrays only, fixed iteration counts, no host round trip): the joints' keypoints
(`apsojax.fitness.Observations.keypoints`, normalised undistorted coordinates and a confidence) are
triangulated by a confidence-weighted linear (DLT) least squares over the views (`triangulate`), the view that
reprojects furthest dropped while it is more than `TOL_FRACTION` of the image's longer side off (as
`apsojax.initialise.triangulate_joints` does on the host). `trunk_hypothesis` puts the trunk there in closed
form: the root at the mid-point of the triangulated hips, the trunk pointing from there to the thorax (the Neck
keypoint), the hips' line as its left-right axis, the shoulders' line giving the torso's twist, the limbs
keeping their world directions (`keep_limbs`). `keypoint_pose` then fits the whole body to the triangulated
joints from there (`fit_joints`: damped Gauss-Newton, a weak pull towards the start for what no joint
constrains). A frame without keypoints (confidence 0 everywhere), or one whose pelvis, hips, thorax or
shoulders do not triangulate in >= 2 consistent views, or whose triangulated trunk is not body-shaped
(`_plausible`), has no hypothesis (``ok`` False) and the tracker behaves exactly as without it.

# NOTE: why a hypothesis and not only the fitness term (experiments/pose2sim_demo_results.md, Session 7): on the
# Pose2Sim demo the tracked pelvis slid ~200 mm while the thorax stayed, yet the reference pose scored 0.1-0.14
# *better* (lower) than the tracked one at frames 25-67: the search, not the fitness, was stuck. Table 2's steps
# move the root translation, its rotation and the torso one at a time (§5), and undoing a trunk that leans 25°
# the wrong way with legs hanging from it needs all of them at once. The keypoints' whole-body pose is that move;
# the trunk alone (limbs kept) scored worse than the stuck pose at every probed frame (legs 200 mm off).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .body import DOF_INDEX, NODE_INDEX, NODES, Body, fk, joint_positions
from .cameras import Cameras

TOL_FRACTION = 0.02
"""A view is dropped from a joint's triangulation while it reprojects more than this fraction of the image's
longer side from its keypoint (the rule of `apsojax.initialise.triangulate_joints`; at the demo's half size 19 px,
about twice OpenPose's 14-19 px leave-one-camera-out median at full size, `apsojax.capture`)."""

# joint indices (apsojax.joints.JOINT_NAMES)
_PELVIS, _THORAX, _LSH, _RSH, _LHIP, _RHIP = 0, 1, 3, 6, 9, 12
TRUNK_DOFS = tuple(DOF_INDEX[n] for n in ("rx", "ry", "rz", "alpha1", "beta1", "gamma1", "beta2", "gamma2"))
# the limbs' first joints (3 DOF each, Rx Ry Rz) that `keep_limbs` turns so the limbs keep their world directions
_LIMB_ROOTS = tuple(NODE_INDEX[n] for n in ("lshoulder", "rshoulder", "head", "lhip", "rhip"))
_LIMB_PARENTS = tuple(NODES[k].parent for k in _LIMB_ROOTS)
_LIMB_DOFS = tuple(tuple(DOF_INDEX[d] for d in NODES[k].dofs) for k in _LIMB_ROOTS)  # (5, 3): Rx, Ry, Rz


def _xyz_angles(M):
    """(α, β, γ) with Rx(α) Ry(β) Rz(γ) = M for a stack of matrices (..., 3, 3)."""
    return (
        jnp.arctan2(-M[..., 1, 2], M[..., 2, 2]),
        jnp.arctan2(M[..., 0, 2], jnp.hypot(M[..., 0, 0], M[..., 0, 1])),
        jnp.arctan2(-M[..., 0, 1], M[..., 0, 0]),
    )


def keep_limbs(
    body: Body, before: Float[Array, " 31"], after: Float[Array, " 31"], R_before: Float[Array, "13 3 3"] | None = None
) -> Float[Array, " 31"]:
    """``after`` (a pose whose trunk moved from ``before``'s) with the shoulders', head's and hips' DOFs set so
    that the upper arms, head and thighs point in the world where they pointed in ``before`` (the rest of each
    limb follows); clipped to the joint limits. Without this a trunk turned by 25° swings every limb by 25°
    and the hypothesis scores worse than the pose it corrects. ``R_before``: ``before``'s world rotations
    (`apsojax.body.fk`), where the caller has them (the trunk search re-expresses a whole swarm from one pose).

    # NOTE: the five limbs at once (one batched product, one scatter): per limb, 3 scatters of one value each
    # made the trunk search's 33 moves cost ~130 µs per evaluation on the 2-core CPU, most of it op overhead.
    """
    R0 = fk(body, before)[0] if R_before is None else R_before
    R1, _ = fk(body, after)
    k = jnp.asarray(_LIMB_ROOTS)
    # L = rest_kᵀ R1[parent]ᵀ R0_k for the five limb roots
    L = jnp.einsum("kji,klj,klm->kim", body.rest[k], R1[jnp.asarray(_LIMB_PARENTS)], R0[k])
    angles = jnp.stack(_xyz_angles(L), axis=-1).astype(after.dtype)  # (5, 3)
    return body.clip(after.at[jnp.asarray(_LIMB_DOFS)].set(angles))


_TORSO = NODE_INDEX["torso"]
_TORSO_DOFS = tuple(DOF_INDEX[d] for d in NODES[_TORSO].dofs[1:])  # β2, γ2 (the torso has no Rx DOF)


def hold_torso(
    body: Body, before: Float[Array, " 31"], after: Float[Array, " 31"], R_before: Float[Array, "13 3 3"] | None = None
) -> Float[Array, " 31"]:
    """``after`` (a pose whose pelvis turned from ``before``'s) with the torso's DOFs (β2, γ2) set so that the
    torso keeps the world orientation it had in ``before``, as far as its two DOFs allow (the Rx part of the
    needed rotation is dropped: a pelvis turned about its own y axis, the hip-to-hip line, is held exactly, one
    turned about its vertical axis nearly so); not clipped (`keep_limbs` clips). ``R_before`` as in
    `keep_limbs`. (The trunk search's ``trunk_torso="held"``, `apsojax.track.trunk_search`.)"""
    R0 = fk(body, before)[0] if R_before is None else R_before
    R1, _ = fk(body, after)
    L = body.rest[_TORSO].T @ R1[NODES[_TORSO].parent].T @ R0[_TORSO]
    _, b, g = _xyz_angles(L)
    return after.at[jnp.asarray(_TORSO_DOFS)].set(jnp.stack([b, g]).astype(after.dtype))


def _solve(cams: Cameras, kp: Float[Array, "C J 3"], w: Float[Array, "C J"]) -> Float[Array, "J 3"]:
    """Weighted DLT: for each joint the point minimising Σ_c w (x r3·X + x t3 − r1·X − t1)² + (same for y)."""
    R, t = cams.R, cams.t  # (C, 3, 3), (C, 3)
    x, y = kp[..., 0], kp[..., 1]  # (C, J)
    ax = x[..., None] * R[:, None, 2, :] - R[:, None, 0, :]  # (C, J, 3)
    ay = y[..., None] * R[:, None, 2, :] - R[:, None, 1, :]
    bx = t[:, None, 0] - x * t[:, None, 2]  # (C, J)
    by = t[:, None, 1] - y * t[:, None, 2]
    A = jnp.einsum("cj,cji,cjk->jik", w, ax, ax) + jnp.einsum("cj,cji,cjk->jik", w, ay, ay)
    b = jnp.einsum("cj,cji,cj->ji", w, ax, bx) + jnp.einsum("cj,cji,cj->ji", w, ay, by)
    # a tiny ridge keeps a joint seen by < 2 views solvable (it is flagged not ok by the caller)
    scale = jnp.maximum(jnp.trace(A, axis1=1, axis2=2), 1e-12)[:, None, None] * 1e-9
    return jnp.linalg.solve(A + scale * jnp.eye(3), b[..., None])[..., 0]


def triangulate(
    cams: Cameras, keypoints: Float[Array, "C J 3"], view_weight: Float[Array, " C"] | None = None
) -> tuple[Float[Array, "J 3"], Bool[Array, " J"]]:
    """Each joint's 3D point (mm) from its keypoints in the views where it has confidence (and the view is
    scored, ``view_weight`` > 0), weighted by the confidence; the worst view dropped while it reprojects more
    than `TOL_FRACTION` of the image off. ``ok`` where >= 2 consistent views remain (the point is 0 elsewhere)."""
    kp = jnp.asarray(keypoints, jnp.float32)
    conf = jnp.where(jnp.isfinite(kp[..., 2]) & (kp[..., 2] > 0), kp[..., 2], 0.0)
    good = jnp.all(jnp.isfinite(kp[..., :2]), -1)
    if view_weight is not None:
        good = good & (jnp.asarray(view_weight)[:, None] > 0)
    w = jnp.where(good, conf, 0.0)
    kp = jnp.where(good[..., None], kp, 0.0)
    f = jnp.stack([cams.K[:, 0, 0], cams.K[:, 1, 1]], -1)[:, None, :]  # (C, 1, 2) pixels per normalised unit
    tol = TOL_FRACTION * max(cams.image_size)
    for _ in range(max(cams.n - 2, 0)):  # static: at most C - 2 views dropped per joint
        X = _solve(cams, kp, w)
        Xc = jnp.einsum("cik,jk->cji", cams.R, X) + cams.t[:, None, :]  # (C, J, 3)
        z = Xc[..., 2]
        front = z > 1.0
        q = Xc[..., :2] / jnp.where(front, z, 1.0)[..., None]
        err = jnp.where(front, jnp.linalg.norm((q - kp[..., :2]) * f, axis=-1), jnp.inf)
        err = jnp.where(w > 0, err, -1.0)  # only the views in use compete
        worst = jnp.argmax(err, 0)  # (J,)
        e = jnp.max(err, 0)
        n_used = jnp.sum(w > 0, 0)
        drop = (e > tol) & (n_used > 2)
        w = jnp.where(drop[None, :] & (jnp.arange(cams.n)[:, None] == worst[None, :]), 0.0, w)
    X = _solve(cams, kp, w)
    # consistent: >= 2 views, every remaining view within the tolerance and in front
    Xc = jnp.einsum("cik,jk->cji", cams.R, X) + cams.t[:, None, :]
    z = Xc[..., 2]
    front = z > 1.0
    q = Xc[..., :2] / jnp.where(front, z, 1.0)[..., None]
    err = jnp.where(front, jnp.linalg.norm((q - kp[..., :2]) * f, axis=-1), jnp.inf)
    fine = jnp.all(jnp.where(w > 0, err <= tol, True), 0)
    ok = (jnp.sum(w > 0, 0) >= 2) & fine & jnp.all(jnp.isfinite(X), -1)
    return jnp.where(ok[:, None], X, 0.0), ok


def _unit(v):
    n = jnp.linalg.norm(v)
    return v / jnp.maximum(n, 1e-9), n


def _plausible(length, expected, lo: float = 0.6, hi: float = 1.6):
    """A triangulated distance within [lo, hi] × the body's: a wrong person, a left/right swap seen as a
    collapsed pair, or a bad view left in is not taken as the trunk."""
    return (length >= lo * expected) & (length <= hi * expected)


def trunk_hypothesis(
    body: Body, cams: Cameras, keypoints: Float[Array, "C 15 3"], pose: Float[Array, " 31"], view_weight=None
) -> tuple[Float[Array, " 31"], Bool[Array, ""]]:
    """``pose`` with its trunk DOFs (root position and orientation, torso lean and twist) set to the trunk the
    keypoints triangulate to (see the module docstring): root at mid-hips, torso straight (β² = 0) along
    pelvis → thorax, the hips' line as the pelvis' left-right axis, γ² the shoulders' twist about the trunk, γ¹
    the turn nearest to ``pose``'s; the limbs keeping their world directions (`keep_limbs`); clipped to the
    joint limits. ``ok`` False (and ``pose`` returned unchanged)
    where those joints do not triangulate or the trunk is not body-shaped."""
    X, ok = triangulate(cams, keypoints, view_weight)
    lhip, rhip, thorax, lsh, rsh = X[_LHIP], X[_RHIP], X[_THORAX], X[_LSH], X[_RSH]
    pelvis = 0.5 * (lhip + rhip)
    rest = joint_positions(body, jnp.zeros(31, jnp.float32))  # the body's own lengths, at the zero pose
    z, trunk = _unit(thorax - pelvis)
    hips = lhip - rhip
    y, width = _unit(hips - jnp.dot(hips, z) * z)
    x = jnp.cross(y, z)
    Rw = jnp.stack([x, y, z], -1)  # columns: the pelvis frame's axes in the world
    Rm = body.base.T @ Rw  # = Rz(γ¹) Ry(β¹) Rx(α¹)
    gamma1 = jnp.arctan2(Rm[1, 0], Rm[0, 0])
    beta1 = jnp.arctan2(-Rm[2, 0], jnp.hypot(Rm[0, 0], Rm[1, 0]))
    alpha1 = jnp.arctan2(Rm[2, 1], Rm[2, 2])
    raw = jnp.stack([pelvis[0], pelvis[1], pelvis[2], alpha1, beta1, gamma1])
    g0 = pose[DOF_INDEX["gamma1"]]
    gamma1 = g0 + jnp.mod(gamma1 - g0 + jnp.pi, 2 * jnp.pi) - jnp.pi  # the heading's turn nearest the pose's
    s = Rw.T @ (lsh - rsh)  # the shoulders' line in the pelvis frame: Rz(γ²) (0, |s|, 0) with β² = 0
    gamma2 = jnp.arctan2(-s[0], s[1])
    shoulders = jnp.hypot(s[0], s[1])
    ok = (
        ok[_LHIP]
        & ok[_RHIP]
        & ok[_THORAX]
        & ok[_LSH]
        & ok[_RSH]
        & _plausible(trunk, jnp.linalg.norm(rest[_THORAX] - rest[_PELVIS]))
        & _plausible(width, jnp.linalg.norm(rest[_LHIP] - rest[_RHIP]), 0.5, 2.0)
        & _plausible(shoulders, jnp.linalg.norm(rest[_LSH] - rest[_RSH]), 0.5, 2.0)
        & jnp.all(jnp.isfinite(raw))
        & jnp.isfinite(gamma2)
    )  # from the keypoints alone, not from ``pose`` (see `keypoint_pose`)
    values = jnp.stack([pelvis[0], pelvis[1], pelvis[2], alpha1, beta1, gamma1, jnp.float32(0.0), gamma2])
    hyp = keep_limbs(body, pose, body.clip(pose.at[jnp.asarray(TRUNK_DOFS)].set(values.astype(pose.dtype))))
    return jnp.where(ok, hyp, pose), ok


def fit_joints(
    body: Body, joints: Float[Array, "15 3"], weight: Float[Array, " 15"], start: Float[Array, " 31"], iters: int = 20
) -> Float[Array, " 31"]:
    """The pose near ``start`` whose joints best fit ``joints`` (mm) where ``weight`` > 0: ``iters`` damped
    Gauss-Newton steps (Levenberg-Marquardt with a fixed damping, each step clipped to the joint limits) on
    Σ w |joint − target|² + Σ (s (pose − start))², s = `PRIOR_MM_PER_RAD` per radian and `PRIOR_PER_MM` per mm
    of the root: what no joint constrains (e.g. the head's twist) stays at ``start``."""
    scale = jnp.where(jnp.arange(31) < 3, PRIOR_PER_MM, PRIOR_MM_PER_RAD).astype(jnp.float32)
    w = jnp.repeat(jnp.sqrt(jnp.maximum(weight, 0.0)), 3)
    target = jnp.where(weight[:, None] > 0, joints, 0.0).reshape(-1)
    jac = jax.jacfwd(lambda p: joint_positions(body, p).reshape(-1))

    def step(_, p):
        r = w * (joint_positions(body, p).reshape(-1) - target)
        Jm = w[:, None] * jac(p)
        H = Jm.T @ Jm
        A = H + jnp.diag(scale**2 + LM_DAMPING * jnp.diag(H))
        g = Jm.T @ r + scale**2 * (p - start)
        q = body.clip(p - jnp.linalg.solve(A, g))
        return jnp.where(jnp.all(jnp.isfinite(q)), q, p)

    return jax.lax.fori_loop(0, iters, step, start)


PRIOR_MM_PER_RAD = 20.0
"""`fit_joints`' pull towards its start: a radian of any angle costs what 20 mm of joint error costs (weak: the
triangulated joints decide wherever they constrain a DOF)."""
PRIOR_PER_MM = 0.05
"""... and a mm of root translation what 0.05 mm of joint error costs."""
LM_DAMPING = 0.1
"""`fit_joints`' Levenberg-Marquardt damping (× the Gauss-Newton diagonal)."""


def keypoint_pose(
    body: Body, cams: Cameras, keypoints: Float[Array, "C 15 3"], pose: Float[Array, " 31"], view_weight=None
) -> tuple[Float[Array, " 31"], Bool[Array, ""]]:
    """The whole-body pose the keypoints point to: `trunk_hypothesis` of ``pose``, then `fit_joints` to every
    joint that triangulates (`triangulate`); ``ok`` as `trunk_hypothesis`'s (``pose`` itself where not ok)."""
    trunk, ok = trunk_hypothesis(body, cams, keypoints, pose, view_weight)
    X, seen = triangulate(cams, keypoints, view_weight)
    hyp = fit_joints(body, X, seen.astype(jnp.float32), trunk)
    # ``ok`` depends on the keypoints alone (not on ``pose``), so under a vmap over trials a `lax.cond` on it
    # stays a branch; `fit_joints` keeps every step finite
    return jnp.where(ok, hyp, pose), ok
