"""apsojax.limbs: the limb library, and the whole-body search that starts particles on it (issue 9, item 3)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax import Tracker, TrackerConfig, TrackerParams
from apsojax.body import DOF_INDEX, Body, BodyDims, joint_positions
from apsojax.fitness import FitnessConfig
from apsojax.limbs import LIMBS, candidates, n_candidates
from apsojax.track import body_search

TINY_FIT = FitnessConfig(silhouette="paper", surface_points=100, edge_points=100, coverage_points=32)


def test_candidates_change_one_limb_within_the_limits():
    body = Body.create()
    rng = np.random.default_rng(0)
    pose = jnp.asarray(rng.uniform(np.asarray(body.lower), np.asarray(body.upper)).astype(np.float32))
    poses, limb = candidates(pose, body.lower, body.upper)
    poses, limb = np.asarray(poses), np.asarray(limb)
    assert poses.shape == (n_candidates(), 31) and limb.shape == (n_candidates(),)
    assert set(limb.tolist()) == set(range(len(LIMBS)))
    lo, hi = np.asarray(body.lower), np.asarray(body.upper)
    assert np.all(poses >= lo - 1e-6) and np.all(poses <= hi + 1e-6)
    for k, dofs in enumerate(LIMBS.values()):
        own = np.zeros(31, bool)
        own[[DOF_INDEX[d] for d in dofs]] = True
        rows = poses[limb == k]
        np.testing.assert_array_equal(rows[:, ~own], np.broadcast_to(np.asarray(pose)[~own], rows[:, ~own].shape))
        assert len(np.unique(rows[:, own], axis=0)) == len(rows)  # every candidate distinct


def test_left_and_right_limbs_mirror():
    """The right side's candidates are the left side's mirrored (α and γ negated, β the same)."""
    body = Body.create(limits=np.tile([[-1e9, 1e9]], (31, 1)))  # no clipping
    poses, limb = (np.asarray(a) for a in candidates(jnp.zeros(31), body.lower, body.upper))
    names = list(LIMBS)
    for left, right in (("larm", "rarm"), ("lleg", "rleg")):
        a = poses[limb == names.index(left)][:, [DOF_INDEX[d] for d in LIMBS[left]]]
        b = poses[limb == names.index(right)][:, [DOF_INDEX[d] for d in LIMBS[right]]]
        np.testing.assert_allclose(b, a * np.array([-1.0, 1.0, -1.0, 1.0]), atol=1e-7)


def test_a_lost_leg_comes_back_through_the_library(example_seq, example_gt_poses):
    """The estimate's right leg is raised (hip flexion −90°, knee 90°) while the images show it walking: with
    boxes a fifth of the default (range_scale 0.2) the whole-body search alone cannot bring the ankle back;
    starting a particle on the leg's best library configuration does."""
    dims = BodyDims.from_joints(np.asarray(example_seq.ground_truth[1]))
    cfg = TrackerConfig(method="hpso", n_particles=6, fitness=TINY_FIT)
    tr = Tracker(example_seq.cameras, dims, cfg)
    problem = tr.problem(tr.observations(example_seq, 1))
    params = TrackerParams.create(range_scale=0.2)
    truth = np.asarray(example_gt_poses[1], np.float32)
    lost = truth.copy()
    lost[DOF_INDEX["beta12"]] = np.radians(-90.0)
    lost[DOF_INDEX["beta13"]] = np.radians(90.0)
    gt_ankle = np.asarray(example_seq.ground_truth[1])[14]  # rankle

    @eqx.filter_jit
    def search(config, pose, key):
        return body_search(problem, params, config, pose, key)

    def ankle_error(hypotheses: bool) -> np.ndarray:
        config = dataclasses.replace(cfg, limb_hypotheses=hypotheses)
        errs = []
        for seed in range(2):
            pose, evals = search(config, jnp.asarray(lost), jax.random.key(seed))
            j = np.asarray(joint_positions(tr.model.body, pose))
            errs.append(np.linalg.norm(j[14] - gt_ankle))
            expected = 20 * 34 + (n_candidates() + 1 if hypotheses else 0)
            assert int(evals) == expected
        return np.asarray(errs)

    without, with_ = ankle_error(False), ankle_error(True)
    assert np.all(without > 400.0), without  # measured: ~700 mm
    assert np.all(with_ < 80.0), with_  # measured: ~37 mm
    # from the truth no candidate wins: the search is the one without the library, bit for bit (the same swarm,
    # bounds and moves), at 85 evaluations more
    on, n_on = search(cfg, jnp.asarray(truth), jax.random.key(5))
    off, n_off = search(dataclasses.replace(cfg, limb_hypotheses=False), jnp.asarray(truth), jax.random.key(5))
    np.testing.assert_array_equal(np.asarray(on), np.asarray(off))
    assert int(n_on) - int(n_off) == n_candidates() + 1


def test_too_few_particles_for_the_library_is_refused():
    with pytest.raises(ValueError, match=r"limb_hypotheses needs body_particles > 4"):
        TrackerConfig(body_particles=4)
    assert TrackerConfig(body_particles=4, limb_hypotheses=False).body_particles == 4
