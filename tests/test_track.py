"""The frame program: one compilation for many frames, trials under vmap, APSO's state machine and counts.

Tiny swarms and point counts keep it fast; the schedule (60 / 50 / 33 moves) is the paper's.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import count_compiles, frame_compiles

from apsojax import Tracker, TrackerConfig, TrackerParams
from apsojax.adaptive import Thresholds, derive_thresholds
from apsojax.body import BodyDims
from apsojax.fitness import FitnessConfig
from apsojax.limbs import n_candidates
from apsojax.track import MotionPrior, prior_terms

# the same static configuration as tests/test_cli.py's, so the compiled programs are shared in a session
TINY_FIT = FitnessConfig(silhouette="paper", surface_points=100, edge_points=100, coverage_points=32)
N = 4  # particles
STEPS = 12
TRUNK = N * 34  # the trunk search after the hierarchy (tracker.trunk_refine; A = 0.5: 33 moves + the initial swarm)
BODY = 20 * 34 + n_candidates() + 1  # the whole-body search (body_particles 20; A = 0.5) and the limb library


def _tracker(seq, method, **kw):
    dims = BodyDims.from_joints(np.asarray(seq.ground_truth[0]))
    cfg = TrackerConfig(method=method, n_particles=N, fitness=TINY_FIT, **kw)
    return Tracker(seq.cameras, dims, cfg)


@pytest.fixture(scope="module")
def frames(example_seq, example_gt_poses):
    tr = _tracker(example_seq, "hpso")
    return [tr.observations(example_seq, f) for f in range(4)], jnp.asarray(example_gt_poses[0])


def _params(tau, n_steps=STEPS):
    t = tuple([tau] * n_steps)
    return TrackerParams.create(Thresholds(t, t), n_steps)


def test_hpso_counts_and_one_compilation_for_many_frames(example_seq, frames):
    obs, pose0 = frames
    # a configuration no other test uses (max_iterations), so its first frame must compile here, exactly once
    tr = _tracker(example_seq, "hpso", max_iterations=61)
    with count_compiles() as counts:
        states = tr.init(pose0, n_trials=2, seed=0)
        states, rec = tr.step(states, obs[1])
        first = frame_compiles(counts)
        for o in obs[2:]:
            states, rec = tr.step(states, o)
        # a body of other dimensions reuses the program too
        other = Tracker(example_seq.cameras, BodyDims.from_joints(np.asarray(example_seq.ground_truth[5])), tr.config)
        other.step(other.init(pose0, 2, 1), obs[1])
    assert first == 1 and frame_compiles(counts) == 1
    np.testing.assert_array_equal(np.asarray(rec.result), 0)  # 61 moves allowed: no search was cut short
    # 60 moves + initial swarm per step
    np.testing.assert_array_equal(np.asarray(rec.evaluations), STEPS * N * 61 + TRUNK + BODY + 1)
    assert np.all(np.asarray(rec.start_level) == 2) and np.all(np.asarray(rec.repeats) == 0)
    assert np.all(np.isfinite(np.asarray(rec.joints)))
    assert rec.joints.shape == (2, 15, 3) and rec.pose.shape == (2, 31)


def test_vmap_over_trials_equals_separate_runs(example_seq, frames):
    """Each trial of a batch gets exactly what it gets when run on its own with the same key.

    # NOTE: "on its own" means in a program of the same batch size (the trial's state in every lane):
    # programs of different batch sizes may sum floats in another order, and PSO's comparisons turn a
    # last-bit difference into another trajectory, so only same-shaped programs can be compared bit for bit.
    """
    obs, pose0 = frames
    tr = _tracker(example_seq, "hpso")
    # 2 trials: the 2-trial program of this configuration, which the other hpso tests here compile too
    batch = tr.init(pose0, n_trials=2, seed=7)
    _, b_rec = tr.step(batch, obs[1])
    for i in range(2):
        alone = jax.tree.map(lambda a: jnp.repeat(a[i : i + 1], 2, axis=0), batch)
        _, rec = tr.step(alone, obs[1])
        for lane in range(2):
            np.testing.assert_array_equal(np.asarray(rec.pose[lane]), np.asarray(b_rec.pose[i]))
    assert not np.allclose(np.asarray(b_rec.pose[0]), np.asarray(b_rec.pose[1]))  # different keys, different runs


def test_apso_state_machine_repeats_and_counts(example_seq, frames):
    obs, pose0 = frames
    # quality (at most 2) never reaches 10: every step is repeated up to w2, and the next frame starts at w2
    never = Tracker(
        example_seq.cameras,
        BodyDims.from_joints(np.asarray(example_seq.ground_truth[0])),
        TrackerConfig(method="apso", n_particles=N, fitness=TINY_FIT),
        params=_params(10.0),
    )
    s, rec = never.step(never.init(pose0, 2, 0), obs[1])
    np.testing.assert_array_equal(np.asarray(rec.start_level[0]), 0)
    np.testing.assert_array_equal(np.asarray(rec.repeats[0]), 2)
    assert int(rec.evaluations[0]) == STEPS * N * ((33 + 1) + (50 + 1) + (60 + 1)) + TRUNK + BODY + 1
    np.testing.assert_array_equal(np.asarray(s.level[0]), 2)
    s, rec = never.step(s, obs[2])
    np.testing.assert_array_equal(np.asarray(rec.start_level[0]), 2)
    np.testing.assert_array_equal(np.asarray(rec.repeats[0]), 0)  # already at the top: no repeat
    assert int(rec.evaluations[0]) == STEPS * N * 61 + TRUNK + BODY + 1
    # every quality is good: no repeats, the next frame starts at w0 (same compiled program: params are arrays)
    with count_compiles() as counts:
        always = Tracker(never.cameras, never.dims, never.config, params=_params(-10.0))
        s, rec = always.step(always.init(pose0, 2, 0), obs[1])
    assert frame_compiles(counts) == 0
    np.testing.assert_array_equal(np.asarray(rec.repeats[0]), 0)
    assert int(rec.evaluations[0]) == STEPS * N * 34 + TRUNK + BODY + 1
    np.testing.assert_array_equal(np.asarray(s.level[0]), 0)
    # the escape search (apso.escape_scale > 1): a step still not good after w2 is searched once more, at w2
    # with a wider box (60 moves); the same program (an array parameter), and the next frame still at w2
    with count_compiles() as counts:
        escape = Tracker(never.cameras, never.dims, never.config, params=_params(10.0))
        escape.params = eqx.tree_at(lambda p: p.escape_scale, escape.params, jnp.float32(3.0))
        s, rec = escape.step(escape.init(pose0, 2, 0), obs[1])
    assert frame_compiles(counts) == 0
    np.testing.assert_array_equal(np.asarray(rec.repeats[0]), 3)
    assert int(rec.evaluations[0]) == STEPS * N * ((33 + 1) + (50 + 1) + 2 * (60 + 1)) + TRUNK + BODY + 1
    np.testing.assert_array_equal(np.asarray(s.level[0]), 2)


def test_apso_uses_fewer_evaluations_than_hpso_with_derived_thresholds(example_seq, frames, example_gt_poses):
    obs, pose0 = frames
    apso = Tracker(
        example_seq.cameras,
        BodyDims.from_joints(np.asarray(example_seq.ground_truth[0])),
        TrackerConfig(method="apso", n_particles=N, fitness=TINY_FIT),
    )
    th = derive_thresholds(apso, example_seq, frames=range(4), progress=False)
    assert len(th.tau0) == STEPS and all(a <= b for a, b in zip(th.tau0, th.tau1))
    apso.params = TrackerParams.create(th, STEPS)
    s = apso.init(pose0, 2, 0)
    ev = []
    for o in obs[1:]:
        s, rec = apso.step(s, o)
        ev.append(np.asarray(rec.evaluations))
        q, lvl = np.asarray(rec.quality), np.asarray(s.level)
        # Fig. 2 applied to the step qualities the frame reports
        np.testing.assert_array_equal(lvl, np.where(q >= th.tau1, 0, np.where(q >= th.tau0, 1, 2)))
    assert np.mean(ev) < STEPS * N * 61 + TRUNK + BODY + 1


def test_motion_prior_penalty_and_a_dominant_prior_keeps_the_prediction(example_seq, frames):
    """``hpso.motion_prior`` λ: a pose costs λ Σ ((x − centre) / h)² more; with λ dominant every search of the
    first pass keeps its centre (frame 1's: the start pose), with the default (λ = 0.01, c = 1) the search moves."""
    centre = jnp.zeros(31).at[0].set(10.0)
    inv_h = jnp.zeros(31).at[0].set(0.5).at[7].set(2.0)
    prior = MotionPrior(centre, inv_h, jnp.float32(0.1), jnp.float32(0.0))  # quadratic
    poses = jnp.stack([centre, centre.at[0].add(4.0), centre.at[7].add(1.0).at[20].add(9.0)])
    np.testing.assert_allclose(np.asarray(prior.penalty(poses)), [0.0, 0.1 * 4.0, 0.1 * 4.0], rtol=1e-6)
    # c = 1 (Geman-McClure): u² / (1 + u²), at most λ a DOF however far
    robust = prior._replace(inv_c2=jnp.float32(1.0))
    np.testing.assert_allclose(np.asarray(robust.penalty(poses)), [0.0, 0.1 * 0.8, 0.1 * 0.8], rtol=1e-6)
    assert float(robust.penalty(centre.at[0].add(1e6)[None])[0]) <= float(np.float32(0.1))
    assert float(TrackerParams.create(motion_prior_scale=float("inf")).prior_inv_c2) == 0.0  # c = inf: quadratic
    tiny = TrackerParams.create(motion_prior_scale=1e-30).prior_inv_c2  # a hostile c: finite, never NaN
    assert np.all(np.isfinite(np.asarray(prior_terms(jnp.zeros((2, 31)).at[1, 0].set(3.0), inv_h, 0.1, tiny))))
    obs, pose0 = frames
    tr = _tracker(example_seq, "hpso")  # the 2-trial program of the other hpso tests: λ is an array, no recompile
    _, free = tr.step(tr.init(pose0, n_trials=2, seed=3), obs[1])
    tr.params = eqx.tree_at(lambda p: p.motion_prior, tr.params, jnp.float32(1e6))
    _, held = tr.step(tr.init(pose0, n_trials=2, seed=3), obs[1])
    assert np.abs(np.asarray(free.pose) - np.asarray(pose0)).max() > 1e-2
    np.testing.assert_allclose(np.asarray(held.pose), np.broadcast_to(np.asarray(pose0), (2, 31)), atol=1e-5)


def test_flat_pso_baseline(example_seq, frames):
    obs, pose0 = frames
    tr = _tracker(example_seq, "pso")
    assert tr.hierarchy.n_steps == 1 and tr.hierarchy.max_dofs == 31
    _, rec = tr.step(tr.init(pose0, 1, 0), obs[1])
    assert int(rec.evaluations[0]) == 133 * 61 + TRUNK + 1  # the trunk search (the steps' N particles), no body search
    assert np.all(np.isfinite(np.asarray(rec.pose)))


def test_config_errors():
    with pytest.raises(ValueError, match="unknown method"):
        TrackerConfig(method="ga")
    with pytest.raises(ValueError, match="scoring"):
        TrackerConfig(scoring="some")
    with pytest.raises(ValueError, match="particles"):
        TrackerConfig(n_particles=1)
    with pytest.raises(ValueError, match="trunk_refine"):
        TrackerConfig(trunk_refine="yes")
    with pytest.raises(ValueError, match="steps"):
        TrackerParams.create(Thresholds((1.0,), (1.1,)), 12)
    assert dataclasses.replace(TrackerConfig(), method="hpso").particles == 10


def test_search_stays_within_bound_factor_boxes(example_seq, frames):
    """With bound_factor b, no step moves a DOF further than b × its box (A = 2: the Table 2 half-range). The
    DOFs checked are those only their own step moves: the trunk search after the hierarchy (trunk_refine) moves
    the trunk's DOFs within b × its own box once more and turns the limbs' first joints (shoulders, head, hips)
    to keep their world directions, so those get no per-step bound."""
    import equinox as eqx

    obs, pose0 = frames
    tr = _tracker(example_seq, "hpso")
    b = 0.5
    tr.step(tr.init(pose0, n_trials=2, seed=4), obs[1])
    tr.params = eqx.tree_at(lambda p: p.bound_factor, tr.params, jnp.float32(b))  # an array: no recompile
    with count_compiles() as counts:
        _, rec = tr.step(tr.init(pose0, n_trials=2, seed=4), obs[1])
    h = tr.hierarchy
    half = np.zeros(31, np.float32)
    valid = np.asarray(h.dof_valid)
    half[np.asarray(h.dof_index)[valid]] = np.asarray(h.half_range)[valid]
    from apsojax.body import DOF_INDEX, NODES
    from apsojax.keypose import _LIMB_ROOTS, TRUNK_DOFS

    turned = {DOF_INDEX[d] for k in _LIMB_ROOTS for d in NODES[k].dofs if d is not None}
    own = np.array([i for i in range(31) if i not in TRUNK_DOFS and i not in turned])
    assert len(own) >= 8  # the elbows' and knees' DOFs at least
    moved = np.abs(np.asarray(rec.pose) - np.asarray(pose0)[None])[:, own]
    assert np.all(moved <= b * half[own] + 1e-4)
    assert np.any(moved > 0.6 * b * half[own])  # the bound is reached, not just respected by a timid swarm
    assert frame_compiles(counts) == 0


def test_a_search_cut_short_shows_in_the_record(example_seq, frames):
    """max_iterations below the schedule's 60 moves: every step's search is truncated, and the record says so."""
    obs, pose0 = frames
    tr = _tracker(example_seq, "hpso", max_iterations=20)
    _, rec = tr.step(tr.init(pose0, n_trials=1, seed=0), obs[1])
    from apsojax.pso import RESULTS

    np.testing.assert_array_equal(np.asarray(rec.result), RESULTS.max_iterations_reached)
    # the trunk and whole-body searches' 33 moves are cut to 20 too
    assert int(rec.evaluations[0]) == (STEPS + 1) * N * 21 + 20 * 21 + n_candidates() + 1 + 1


def _jump(states, dx):
    """The body jumps ``dx`` mm along x between two frames: from the tracker's side, its estimates are off by it."""
    import equinox as eqx

    move = lambda p: p.at[:, 0].add(dx)  # noqa: E731
    return eqx.tree_at(lambda s: (s.pose, s.previous), states, (move(states.pose), move(states.previous)))


def test_lost_track_is_detected_and_re_acquired_after_a_300_mm_jump(example_seq, example_gt_poses):
    """Three frames tracked, then the body 300 mm away from the estimate. HPSO (no repeats, its search reaches
    ±200 mm): the frame is flagged lost in every trial and the recovery pass re-acquires the body within 3
    frames (in at least one trial: see the NOTE); without the lost-track test (lost_k = inf: the same
    program) it stays lost. APSO re-acquires it within 3 frames too. Nothing recompiles from frame to frame."""
    import equinox as eqx

    obs = [_tracker(example_seq, "hpso").observations(example_seq, f) for f in range(1, 7)]
    truth = np.asarray(example_seq.ground_truth)

    def run(tr):
        s = tr.init(example_gt_poses[0], n_trials=2, seed=1)
        for o in obs[:3]:
            s, _ = tr.step(s, o)
        s, recs = _jump(s, 300.0), []
        for o in obs[3:]:
            s, rec = tr.step(s, o)
            recs.append(rec)
        err = [np.linalg.norm(np.asarray(r.joints) - truth[4 + i], axis=-1).mean(-1) for i, r in enumerate(recs)]
        return np.stack(err), recs  # err: (3 frames, 2 trials)

    hpso, apso = _tracker(example_seq, "hpso"), _tracker(example_seq, "apso")
    with count_compiles() as counts:
        # the default (with the motion prior, RESULTS §24.4): flagged in every trial, re-acquired in at least one
        err, recs = run(hpso)
        assert np.all(np.asarray(recs[0].lost)) and err[-1].min() < 60.0
        # the lost-track mechanism alone (motion_prior 0, the same program): also every trial flagged recovered
        # is back. NOTE: measured over 6 seeds x 2 trials of this tiny configuration, 7 of 12 trials re-acquire
        # with the prior and without it, and 2 of 12 (prior) / 0 of 12 (none) are flagged recovered while still
        # >= 60 mm off: the flag's false positives at 100 fitness samples a view, reported in RESULTS §24.4
        hpso.params = eqx.tree_at(lambda p: p.motion_prior, hpso.params, jnp.float32(0.0))
        err, recs = run(hpso)
        assert np.all(np.asarray(recs[0].lost))  # the jump's frame is flagged in every trial ...
        # ... and a recovery pass re-acquires it: with these 4-particle swarms in at least one of the two
        # trials (NOTE: measured, the other trial stays lost with predict="none"; it re-acquired with "ar")
        back = np.any([np.asarray(r.recovered) for r in recs], axis=0)
        assert np.any(back) and np.all(err[-1][back] < 60.0)
        # a recovery pass costs a bounded extra: one more A = 2 pass and the hypotheses
        ev = np.asarray(recs[0].evaluations)
        np.testing.assert_array_equal(ev, 2 * (STEPS * N * 61 + TRUNK + BODY + 1) + 9)
        hpso.params = eqx.tree_at(lambda p: p.lost_k, hpso.params, jnp.float32(jnp.inf))
        blind, recs = run(hpso)
        assert not np.any([np.asarray(r.lost) for r in recs])
        assert np.all(blind[-1] > 60.0)  # the search alone does not re-acquire it
        err, recs = run(apso)
        assert np.all(err[-1] < 60.0)
    assert frame_compiles(counts) <= 2  # (each configuration compiled once, if no other test compiled it before)


def test_torso_band_centroid_ignores_a_swinging_leg(example_seq):
    """Silhouette samples of a vertical trunk and of a leg kicked 600 mm forward at hip height: the centroid of
    every sample is pulled towards the leg, the centroid of the trunk band (`torso_band`) is not."""
    from apsojax.cameras import to_camera
    from apsojax.fitness import Observations
    from apsojax.track import silhouette_centroid, torso_band

    cams = example_seq.cameras
    centre = np.asarray(example_seq.ground_truth[0, 0], np.float32)  # the example's pelvis, in view of all cameras
    up = np.array([0.0, 0.0, 1.0], np.float32) if abs(centre[2]) > 500 else np.array([0.0, 1.0, 0.0], np.float32)
    fwd = np.cross(up, [1.0, 0.0, 0.0]).astype(np.float32)
    joints = np.tile(centre, (15, 1))
    joints[2] = centre + 600.0 * up  # the head
    trunk = centre + np.linspace(0.05, 0.95, 40)[:, None] * 600.0 * up
    leg = centre - 100.0 * up + np.linspace(100.0, 600.0, 40)[:, None] * fwd
    x = np.asarray(to_camera(cams, jnp.asarray(np.concatenate([trunk, leg]))))  # (C, 80, 3)
    xy = jnp.asarray(x[..., :2] / x[..., 2:])
    obs = Observations(
        jnp.zeros((cams.n, 2, 2), jnp.uint8), jnp.zeros((cams.n, 2, 2), jnp.uint8), xy, jnp.ones(xy.shape[:2], bool)
    )
    band = np.asarray(torso_band(cams, obs, jnp.asarray(joints), 200.0))
    assert band[:, :40].mean() > 0.9 and band[:, 40:].mean() < 0.1
    every, ok = silhouette_centroid(cams, obs)
    torso, ok_t = silhouette_centroid(cams, obs, jnp.asarray(band))
    mid = trunk.mean(0)
    assert bool(ok) and bool(ok_t)
    assert np.linalg.norm(np.asarray(every) - mid) > 100.0  # the leg pulls the plain centroid
    assert np.linalg.norm(np.asarray(torso) - mid) < 30.0


def test_torso_anchor_config_runs_and_rejects_unknown_anchors(example_seq, frames):
    obs, pose0 = frames
    with pytest.raises(ValueError, match="anchor"):
        TrackerConfig(anchor="legs")
    dims = BodyDims.from_joints(np.asarray(example_seq.ground_truth[0]))
    tr = Tracker(
        example_seq.cameras, dims, TrackerConfig(method="hpso", n_particles=6, fitness=TINY_FIT, anchor="torso")
    )
    s = tr.init(pose0, n_trials=2, seed=0)  # 2 trials: the program the velocity-particle test below runs too
    for o in obs[1:3]:
        s, rec = tr.step(s, o)
    err = np.linalg.norm(np.asarray(rec.joints[0]) - np.asarray(example_seq.ground_truth[2]), axis=-1).mean()
    assert np.isfinite(err) and err < 60.0


def test_anchor_gain_and_root_hypotheses():
    """The centre's root moves by anchor_gain × the centroid's shift (0: the prediction's root, here the last
    estimate's); the root hypotheses are the last root plus the shift and the centroid plus the running offset,
    and exist only once a centroid was seen before."""
    from apsojax.track import Memory, _anchor_hypotheses, _predict, init_state

    pose = np.zeros(31, np.float32)
    pose[:3] = [100.0, 200.0, 900.0]
    s = init_state(jnp.asarray(pose), jax.random.key(0), STEPS)
    mem = s.memory._replace(
        centroid=jnp.asarray([0.0, 0.0, 1000.0]), offset=jnp.asarray([5.0, 5.0, -100.0]), centroid_ok=jnp.float32(1)
    )
    s = eqx_replace(s, memory=mem, frame=jnp.int32(3))
    now = jnp.asarray([50.0, 0.0, 1000.0])  # the centroid moved 50 mm along x
    cfg = TrackerConfig(method="hpso")
    for g in (0.0, 0.5, 1.0):
        c = _predict(cfg, TrackerParams.create(anchor_gain=g), s, now, jnp.bool_(True))
        np.testing.assert_allclose(np.asarray(c[:3]), pose[:3] + [50.0 * g, 0.0, 0.0], atol=1e-4)
    roots, ok = _anchor_hypotheses(s, now, jnp.bool_(True))
    np.testing.assert_allclose(np.asarray(roots), [[150.0, 200.0, 900.0], [55.0, 5.0, 900.0]], atol=1e-4)
    assert bool(ok)
    _, ok = _anchor_hypotheses(eqx_replace(s, memory=Memory.zeros(STEPS)), now, jnp.bool_(True))
    assert not bool(ok)


def eqx_replace(module, **kw):
    import equinox as eqx

    names = list(kw)
    return eqx.tree_at(lambda m: [getattr(m, n) for n in names], module, [kw[n] for n in names])


def test_velocity_hypothesis_widens_the_bounds_to_reach_it():
    """The constant-velocity hypothesis is last + gain × (last − previous); a step's bounds grow to contain it
    (a pinned DOF stays pinned), and off (gain 0) they are left as they were."""
    from apsojax.pso import Bounds
    from apsojax.track import _velocity_particle, init_state, velocity_hypothesis

    pose = np.zeros(31, np.float32)
    s = init_state(jnp.asarray(pose), jax.random.key(0), STEPS)
    prev = pose.copy()
    prev[0], prev[25] = -120.0, -0.4  # rx moved +120 mm, beta11 +0.4 rad in the last frame
    s = eqx_replace(s, previous=jnp.asarray(prev))
    for g in (0.0, 0.5, 1.0):
        np.testing.assert_allclose(np.asarray(velocity_hypothesis(s, g))[[0, 25, 3]], [120.0 * g, 0.4 * g, 0.0])
    moved = velocity_hypothesis(s, 1.0)
    idx, valid = jnp.asarray([0, 25, 3]), jnp.ones(3, bool)
    box = Bounds(jnp.asarray([-20.0, -0.1, 0.0]), jnp.asarray([20.0, 0.1, 0.0]))  # DOF 3 pinned
    hyp, b = _velocity_particle(moved, idx, valid, box, jnp.bool_(True))
    np.testing.assert_allclose(np.asarray(hyp), [120.0, 0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(b.upper), [120.0, 0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(b.lower), [-20.0, -0.1, 0.0], atol=1e-6)
    hyp, b = _velocity_particle(moved, idx, valid, box, jnp.bool_(False))
    np.testing.assert_allclose(np.asarray(b.upper), [20.0, 0.1, 0.0], atol=1e-6)


def test_velocity_particle_follows_motion_faster_than_the_box(example_seq, example_gt_poses):
    """The body moved 150 mm along x in the last frame and moves on as fast: with boxes of 20 mm (range_scale
    0.2, bounds 40 mm) the search alone stays > 80 mm behind (> 100 mm before the whole-body search after each
    pass, whose own bounds add a few cm of reach: 96-107 mm); the velocity particle (gain 1, the same program)
    puts the estimate on the body."""
    import equinox as eqx

    from apsojax.track import TrackerParams as TP

    dims = BodyDims.from_joints(np.asarray(example_seq.ground_truth[0]))
    cfg = TrackerConfig(method="hpso", n_particles=6, fitness=TINY_FIT, anchor="torso")  # torso test's program
    tr = Tracker(example_seq.cameras, dims, cfg)
    obs = tr.observations(example_seq, 1)
    truth = np.asarray(example_seq.ground_truth[1])
    last = np.asarray(example_gt_poses[1], np.float32).copy()
    last[0] -= 150.0
    prev = last.copy()
    prev[0] -= 150.0
    s0 = tr.init(last, n_trials=2, seed=3)
    s0 = eqx.tree_at(lambda s: (s.previous, s.frame), s0, (jnp.asarray(np.stack([prev, prev])), s0.frame + 3))
    err = {}
    with count_compiles() as counts:
        for g in (0.0, 1.0):
            tr.params = TP.create(range_scale=0.2, lost_k=float("inf"), velocity_gain=g)
            _, rec = tr.step(s0, obs)
            err[g] = np.linalg.norm(np.asarray(rec.joints)[:, 0] - truth[0], axis=-1)  # the pelvis, per trial
    assert np.all(err[0.0] > 80.0) and np.all(err[1.0] < 40.0), err
    assert frame_compiles(counts) <= 1
