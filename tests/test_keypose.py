"""The keypoints' pose hypothesis (issue 10, apsojax.keypose): in-kernel triangulation and fit on a synthetic rig,
bad keypoints ignored, the frame's start taken from it, and frames without keypoints tracked exactly as before."""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax import Tracker, TrackerConfig
from apsojax.body import DOF_INDEX, BodyDims, joint_positions
from apsojax.cameras import to_camera
from apsojax.fitness import FitnessConfig
from apsojax.keypose import keypoint_pose, triangulate, trunk_hypothesis

TINY_FIT = FitnessConfig(silhouette="paper", surface_points=100, edge_points=100, coverage_points=32)
hypothesis = eqx.filter_jit(trunk_hypothesis)
full = eqx.filter_jit(keypoint_pose)
tri = eqx.filter_jit(triangulate)


@pytest.fixture(scope="module")
def rig(example_seq):
    """A tiny HPSO tracker of the example's cameras and body, and a pose where the example's person stands
    (frame 3's pelvis), turned, leaning and with bent limbs."""
    gt = np.asarray(example_seq.ground_truth)
    dims = BodyDims.from_joints(gt[0])
    cfg = TrackerConfig(method="hpso", n_particles=4, fitness=TINY_FIT, max_iterations=20)
    tr = Tracker(example_seq.cameras, dims, cfg, up=example_seq.up)
    pose = np.zeros(31, np.float32)
    pose[:3] = gt[3, 0]
    values = {"alpha1": 0.1, "beta1": 0.25, "gamma1": 1.2, "gamma2": 0.3, "alpha4": 0.3, "beta4": -0.4,
              "beta5": -0.6, "alpha7": -0.2, "beta7": 0.3, "beta8": -0.3, "beta10": -0.4, "beta11": 0.5,
              "beta12": 0.2, "beta13": 0.3, "beta9": 0.1}  # fmt: skip
    for d, v in values.items():  # torso straight (beta2 = 0), clavicles at rest: what the trunk recovers exactly
        pose[DOF_INDEX[d]] = v
    return tr, pose


def _keypoints(cams, joints, conf=1.0):
    """The joints seen by every camera: (C, 15, 3) normalised undistorted coordinates and a confidence."""
    x = np.asarray(to_camera(cams, jnp.asarray(joints)))
    kp = np.concatenate([x[..., :2] / x[..., 2:], np.full(x.shape[:2] + (1,), conf)], -1)
    return jnp.asarray(kp, jnp.float32)


def test_triangulation_recovers_the_joints_and_drops_a_bad_view(rig):
    tr, pose = rig
    J = np.asarray(joint_positions(tr.body, jnp.asarray(pose)))
    kp = np.array(_keypoints(tr.cameras, J))
    X, ok = tri(tr.cameras, jnp.asarray(kp))
    assert np.all(np.asarray(ok)) and np.abs(np.asarray(X) - J).max() < 1.0
    # one view's lhip 80 px off (a wrong detection), another's rhip NaN, a third's thorax at confidence 0: the
    # joints still come from the remaining views
    f = float(tr.cameras.K[0, 0, 0])
    kp[0, 9, 0] += 80.0 / f
    kp[1, 12, :2] = np.nan
    kp[2, 1, 2] = 0.0
    X, ok = tri(tr.cameras, jnp.asarray(kp))
    assert np.all(np.asarray(ok)) and np.abs(np.asarray(X) - J).max() < 1.0
    # a joint with confidence in one view only is not triangulated
    kp[1:, 4, 2] = 0.0
    X, ok = tri(tr.cameras, jnp.asarray(kp))
    assert not bool(ok[4]) and np.all(np.asarray(X[4]) == 0) and bool(ok[5])
    # views with weight 0 (lost) do not count: the thorax (confidence 0 in view 2) has one view left
    X, ok = tri(tr.cameras, jnp.asarray(kp), jnp.asarray([0.0, 0.0, 1.0, 1.0]))
    assert not bool(ok[1]) and bool(ok[0]) and bool(ok[12])


def test_trunk_hypothesis_recovers_the_root_and_keeps_the_limbs(rig):
    tr, pose = rig
    kp = _keypoints(tr.cameras, joint_positions(tr.body, jnp.asarray(pose)))
    other = pose.copy()
    other[:3] += np.array([150.0, -120.0, 40.0], np.float32)  # a slid pelvis, a wrong lean and twist
    other[3:8] += np.array([-0.2, 0.3, 0.4, 0.2, -0.3], np.float32)
    other[DOF_INDEX["gamma1"]] -= 2 * np.pi  # a heading one turn away: the hypothesis keeps the turn
    hyp, ok = hypothesis(tr.body, tr.cameras, kp, jnp.asarray(other))
    hyp = np.asarray(hyp)
    assert bool(ok)
    np.testing.assert_allclose(hyp[:3], pose[:3], atol=1.0)
    want = pose[3:8].copy()
    want[2] -= 2 * np.pi
    np.testing.assert_allclose(hyp[3:8], want, atol=2e-3)
    # the limbs keep their world directions: the thighs and upper arms point as in `other`; elbows and knees
    # (one DOF each, after the limbs' first joints) are untouched
    Jo, Jh = (np.asarray(joint_positions(tr.body, jnp.asarray(p))) for p in (other, hyp))
    for a, b in ((9, 10), (12, 13), (3, 4), (6, 7)):
        np.testing.assert_allclose(Jh[b] - Jh[a], Jo[b] - Jo[a], atol=1.0)
    for d in ("beta5", "beta8", "beta11", "beta13", "alpha3", "beta3"):
        assert hyp[DOF_INDEX[d]] == other[DOF_INDEX[d]]


def test_keypoint_pose_fits_every_joint(rig):
    tr, pose = rig
    J = joint_positions(tr.body, jnp.asarray(pose))
    other = pose.copy()
    other[:8] += np.array([150.0, -120.0, 40.0, -0.2, 0.3, 0.4, 0.2, -0.3], np.float32)
    other[8:] += np.where(np.arange(8, 31) % 2, 0.25, -0.2).astype(np.float32)  # every limb off too
    hyp, ok = full(tr.body, tr.cameras, _keypoints(tr.cameras, J), jnp.asarray(other))
    assert bool(ok)
    err = np.linalg.norm(np.asarray(joint_positions(tr.body, hyp)) - np.asarray(J), axis=-1)
    start = np.linalg.norm(np.asarray(joint_positions(tr.body, jnp.asarray(other))) - np.asarray(J), axis=-1)
    assert err.max() < 10.0 < 100.0 < start.mean()


def test_no_or_bad_keypoints_give_no_hypothesis(rig):
    tr, pose = rig
    J = np.asarray(joint_positions(tr.body, jnp.asarray(pose)))
    p = jnp.asarray(pose)
    for kp in (
        np.zeros((tr.cameras.n, 15, 3), np.float32),  # a frame without keypoints
        np.asarray(_keypoints(tr.cameras, J, conf=0.0)),
        np.where(np.arange(15)[None, :, None] == 1, np.nan, np.asarray(_keypoints(tr.cameras, J))),  # NaN thorax
    ):
        for fn in (hypothesis, full):
            hyp, ok = fn(tr.body, tr.cameras, jnp.asarray(kp), p)
            assert not bool(ok)
            np.testing.assert_array_equal(np.asarray(hyp), pose)
    # hips collapsed onto one point (e.g. a left/right confusion): not body-shaped, no hypothesis
    J2 = J.copy()
    J2[12] = J2[9] + 5.0
    hyp, ok = hypothesis(tr.body, tr.cameras, _keypoints(tr.cameras, J2), p)
    assert not bool(ok) and np.array_equal(np.asarray(hyp), pose)


def test_frame_start_is_the_keypoint_pose_and_without_keypoints_the_centre_itself(rig, example_seq):
    """The frame program's start (`apsojax.track._keypoint_start`): without keypoints exactly the centre and no
    evaluation (the example's whole track is bit for bit the base commit's, experiments/pose2sim_demo_results.md
    Session 7); with the true pose's keypoints, that pose, 2 evaluations; with the option off, the centre."""
    from apsojax.track import _keypoint_start

    start_fn = eqx.filter_jit(_keypoint_start)
    tr, pose = rig
    obs = tr.observations(example_seq, 3)
    assert not np.any(np.asarray(obs.keypoints)[..., 2])  # a rendered sequence: no keypoints
    centre = pose.copy()
    centre[:3] += np.array([250.0, 0.0, 0.0], np.float32)  # beyond the root step's reach (2 boxes of 100 mm)
    centre = jnp.asarray(centre)
    hyp, ok, start, evals = start_fn(tr.problem(obs), tr.config, centre)
    assert not bool(ok) and int(evals) == 0
    np.testing.assert_array_equal(np.asarray(start), np.asarray(centre))
    np.testing.assert_array_equal(np.asarray(hyp), np.asarray(centre))
    kp_obs = obs._replace(keypoints=_keypoints(tr.cameras, joint_positions(tr.body, jnp.asarray(pose))))
    hyp, ok, start, evals = start_fn(tr.problem(kp_obs), tr.config, centre)
    assert bool(ok) and int(evals) == 2
    assert np.linalg.norm(np.asarray(start)[:3] - pose[:3]) < 10.0
    off = dataclasses.replace(tr.config, keypoint_pose=False)
    *_, start, evals = start_fn(tr.problem(kp_obs), off, centre)
    assert int(evals) == 0 and np.array_equal(np.asarray(start), np.asarray(centre))


def test_trunk_search_undoes_a_coupled_trunk_drift_and_never_scores_worse(
    example_tracker, example_gt_poses, example_obs
):
    """`apsojax.track.trunk_search` (issue 9, RESULTS §16): the example's frame-3 truth with the trunk drifted
    the way the kicks drift (pelvis pitched 15° and turned, root slid 50 mm, the torso re-bent) and every limb
    kept where it was in the world (`keep_limbs`), so no single Table 2 step undoes it. The trunk search, limbs
    held in the world, brings the trunk back (pelvis, thorax and the whole skeleton closer to the truth) and
    its whole-body fitness is better; from the truth itself it scores no worse than the truth."""
    from apsojax.fitness import swarm_fitness
    from apsojax.keypose import keep_limbs
    from apsojax.track import trunk_search

    tr = example_tracker
    search = eqx.filter_jit(trunk_search)
    truth = jnp.asarray(example_gt_poses[3])
    drift = {"rx": 35.0, "ry": -35.0, "beta1": np.deg2rad(15.0), "gamma1": np.deg2rad(8.0), "beta2": np.deg2rad(-8.0)}
    moved = truth
    for d, v in drift.items():
        moved = moved.at[DOF_INDEX[d]].add(v)
    drifted = keep_limbs(tr.body, truth, moved)
    problem = tr.problem(example_obs[3])
    params = eqx.tree_at(lambda p: p.trunk_inertia, tr.params, jnp.float32(2.0))
    key = __import__("jax").random.PRNGKey(0)
    fit = lambda p: float(swarm_fitness(tr.model, tr.cameras, example_obs[3], p[None], None, tr.config.fitness)[0])  # noqa: E731
    cfg = dataclasses.replace(tr.config, trunk_refine="whole")
    out, evals = search(problem, params, cfg, drifted, key)
    J = lambda p: np.asarray(joint_positions(tr.body, p))  # noqa: E731
    err = lambda p: np.linalg.norm(J(p) - J(truth), axis=1)  # noqa: E731
    assert int(evals) > tr.config.n_particles  # it searched
    assert fit(out) < fit(drifted) - 0.02
    assert err(out).mean() < 0.5 * err(drifted).mean(), (err(out).mean(), err(drifted).mean())
    assert err(out)[:2].max() < 0.5 * err(drifted)[:2].max()  # pelvis and thorax
    same, _ = search(problem, params, cfg, truth, key)
    assert fit(same) <= fit(truth) + 1e-6


def test_trunk_search_partial_evaluation_equals_the_full_one(example_tracker, example_gt_poses, example_obs):
    """The placed trunk search's partial evaluation (only the 8 scored trunk segments per particle, the rest
    evaluated once) gives the values of the full evaluation of those segments with the others' coverage left
    out, for poses whose limbs were re-expressed (`keep_limbs`), so every segment moved."""
    from apsojax.body import SEGMENT_NAMES
    from apsojax.fitness import coverage, fixed_part, partial_swarm_fitness, swarm_fitness
    from apsojax.keypose import keep_limbs
    from apsojax.track import _trunk_segments

    tr, obs = example_tracker, example_obs[3]
    pose = jnp.asarray(example_gt_poses[3])
    scored = _trunk_segments(tr.hierarchy)
    assert {SEGMENT_NAMES[i] for i in scored} == {"pelvis", "torso", "lclavicle", "rclavicle", "neck", "head",
                                                  "lupperarm", "rupperarm"}  # fmt: skip
    w = jnp.zeros(len(SEGMENT_NAMES), jnp.float32).at[jnp.asarray(scored)].set(1.0)
    rng = np.random.default_rng(0)
    moved = []
    for _ in range(4):
        p = pose.at[:3].add(jnp.asarray(rng.normal(0, 40, 3), jnp.float32))
        p = p.at[3:8].add(jnp.asarray(rng.normal(0, 0.15, 5), jnp.float32))
        moved.append(keep_limbs(tr.body, pose, p))
    moved = jnp.stack(moved)
    fc = tr.config.fitness
    fixed = fixed_part(tr.model, tr.cameras, obs, pose, w, jnp.asarray(scored), jnp.ones(len(scored), bool), fc)
    part = np.asarray(partial_swarm_fitness(tr.model, tr.cameras, obs, moved, fixed, fc))
    covered = coverage(tr.model, tr.cameras, obs, pose, w <= 0)
    full = np.asarray(swarm_fitness(tr.model, tr.cameras, obs, moved, w, fc, covered))
    np.testing.assert_allclose(part, full, atol=2e-6)
    assert np.ptp(full) > 0.01  # the poses differ in fitness: the comparison is not of constants


def _zyx_angles(M):
    """(α, β, γ) with Rz(γ) Ry(β) Rx(α) = M: the root's DOF order (`apsojax.body`)."""
    return jnp.arctan2(M[2, 1], M[2, 2]), -jnp.arcsin(jnp.clip(M[2, 0], -1.0, 1.0)), jnp.arctan2(M[1, 0], M[0, 0])


def test_hold_torso_keeps_the_torso_in_the_world_as_the_pelvis_tilts(example_tracker, example_gt_poses):
    """`hold_torso` (the trunk search's ``trunk_torso="held"``): the pelvis of a walking frame tilted 25° about
    its own y axis (the hip-to-hip axis: a tilt under a still torso) with the torso re-expressed keeps the
    torso's world rotation to float rounding, while the pelvis did turn; without it the torso turns with it."""
    from apsojax.body import NODE_INDEX, fk
    from apsojax.keypose import hold_torso

    body = example_tracker.body
    pose = jnp.asarray(example_gt_poses[3])
    R0 = fk(body, pose)[0]
    tilt = jnp.asarray([[np.cos(0.44), 0, np.sin(0.44)], [0, 1, 0], [-np.sin(0.44), 0, np.cos(0.44)]], jnp.float32)
    a, b, g = _zyx_angles((body.base @ body.rest[0]).T @ R0[0] @ tilt)  # the pelvis DOFs of that rotation
    pel = [DOF_INDEX[d] for d in ("alpha1", "beta1", "gamma1")]
    tilted = pose.at[jnp.asarray(pel)].set(jnp.stack([a, b, g]))
    held = hold_torso(body, pose, tilted, R0)
    R_free, R_held = fk(body, tilted)[0], fk(body, held)[0]
    t = NODE_INDEX["torso"]
    assert float(jnp.abs(R_held[0] - R_free[0]).max()) == 0.0  # the pelvis is the tilted one
    assert float(jnp.abs(R_free[0] - R0[0]).max()) > 0.2
    np.testing.assert_allclose(np.asarray(R_held[t]), np.asarray(R0[t]), atol=2e-5)
    assert float(jnp.abs(R_free[t] - R0[t]).max()) > 0.2
    unchanged = [i for i in range(31) if i not in (DOF_INDEX["beta2"], DOF_INDEX["gamma2"])]
    np.testing.assert_array_equal(np.asarray(held)[unchanged], np.asarray(tilted)[unchanged])


def test_trunk_search_with_the_hips_and_a_held_torso_never_scores_worse(example_tracker, example_gt_poses, example_obs):
    """The two trunk-search options of RESULTS §20 together (`trunk_refine="hips"`, `trunk_torso="held"`): from a
    pelvis turned 15° about its own vertical axis under a still torso (the hips moved ~23 mm each, the legs
    with them), the search's fitness on its scored segments (trunk, upper arms, thighs) is no worse than the
    start's, and it brings the hips back towards the truth; from the truth it scores no worse than the truth."""
    from apsojax.body import SEGMENT_NAMES, fk
    from apsojax.fitness import coverage, swarm_fitness
    from apsojax.keypose import hold_torso
    from apsojax.track import _trunk_segments, trunk_search

    tr = example_tracker
    cfg = dataclasses.replace(tr.config, trunk_refine="hips", trunk_torso="held")
    scored = _trunk_segments(tr.hierarchy, hips=True)
    assert {SEGMENT_NAMES[i] for i in scored} >= {"pelvis", "torso", "lupperleg", "rupperleg", "lupperarm"}
    truth = jnp.asarray(example_gt_poses[3])
    c, s_ = np.cos(np.deg2rad(15.0)), np.sin(np.deg2rad(15.0))
    yaw = jnp.asarray([[c, -s_, 0], [s_, c, 0], [0, 0, 1]], jnp.float32)
    a, b, g = _zyx_angles((tr.body.base @ tr.body.rest[0]).T @ fk(tr.body, truth)[0][0] @ yaw)
    pel = jnp.asarray([DOF_INDEX[d] for d in ("alpha1", "beta1", "gamma1")])
    turned = hold_torso(tr.body, truth, truth.at[pel].set(jnp.stack([a, b, g])))
    problem = tr.problem(example_obs[3])
    params = eqx.tree_at(lambda p: p.trunk_inertia, tr.params, jnp.float32(2.0))
    search = eqx.filter_jit(trunk_search)
    key = __import__("jax").random.PRNGKey(0)
    w = jnp.zeros(len(SEGMENT_NAMES), jnp.float32).at[jnp.asarray(scored)].set(1.0)

    def fit(p, at):
        cov = coverage(tr.model, tr.cameras, example_obs[3], at, w <= 0)
        return float(swarm_fitness(tr.model, tr.cameras, example_obs[3], p[None], w, tr.config.fitness, cov)[0])

    hips = lambda p: np.asarray(joint_positions(tr.body, p))[[9, 12]]  # noqa: E731
    moved = np.linalg.norm(hips(turned) - hips(truth), axis=1)
    assert np.all(moved > 15.0), moved
    out, evals = search(problem, params, cfg, turned, key)
    assert int(evals) > tr.config.n_particles
    assert fit(out, turned) <= fit(turned, turned) + 1e-6
    back = np.linalg.norm(hips(out) - hips(truth), axis=1)
    assert back.mean() < 0.85 * moved.mean(), (back, moved)  # measured: 24 -> 18 mm
    same, _ = search(problem, params, cfg, truth, key)
    assert fit(same, truth) <= fit(truth, truth) + 1e-6


def test_body_search_refines_every_dof_on_the_whole_body_and_never_scores_worse(
    example_tracker, example_gt_poses, example_obs
):
    """`apsojax.track.body_search` (``tracker.body_refine``, RESULTS §20.4): from the example's frame-3 truth with
    an arm, a leg and the root moved together (a coupled error no single Table 2 step undoes), the whole-body
    PSO over all 31 DOFs scores better than the start and comes closer to the truth; from the truth it scores no
    worse than the truth; it counts its evaluations (20 particles)."""
    from apsojax.fitness import swarm_fitness
    from apsojax.limbs import n_candidates
    from apsojax.track import body_search

    tr = example_tracker
    cfg = dataclasses.replace(tr.config, body_refine=True)
    truth = jnp.asarray(example_gt_poses[3])
    moved = {"rx": 20.0, "beta4": np.deg2rad(12.0), "alpha4": np.deg2rad(8.0), "beta12": np.deg2rad(-10.0)}
    start = truth
    for d, v in moved.items():
        start = start.at[DOF_INDEX[d]].add(v)
    problem = tr.problem(example_obs[3])
    params = tr.params  # the default box: trunk_inertia 0.5, a quarter of Table 2's A = 2 box
    search = eqx.filter_jit(body_search)
    key = __import__("jax").random.PRNGKey(0)
    fit = lambda p: float(swarm_fitness(tr.model, tr.cameras, example_obs[3], p[None], None, tr.config.fitness)[0])  # noqa: E731
    J = lambda p: np.asarray(joint_positions(tr.body, p))  # noqa: E731
    err = lambda p: float(np.linalg.norm(J(p) - J(truth), axis=1).mean())  # noqa: E731
    out, evals = search(problem, params, cfg, start, key)
    library = n_candidates() + 1  # the limb library's candidates and the start's own score (apsojax.limbs)
    assert int(evals) > 20 + library and (int(evals) - library) % 20 == 0
    assert fit(out) < fit(start) - 0.005
    assert err(out) < err(start), (err(out), err(start))
    same, _ = search(problem, params, cfg, truth, key)
    assert fit(same) <= fit(truth) + 1e-6
