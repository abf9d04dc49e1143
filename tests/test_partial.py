"""Partial evaluation: a step evaluates per particle only the segments it moves, with the same ranking."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax.body import SEGMENT_NAMES
from apsojax.fitness import FitnessConfig, coverage, fixed_part, partial_swarm_fitness, swarm_fitness
from apsojax.hierarchy import flat_hierarchy, hpso_hierarchy, moved_segments, scatter_dofs


def test_moved_segments_follow_the_tree():
    # the root's position and orientation move every segment
    assert moved_segments(("rx",)) == moved_segments(("alpha1",)) == frozenset(SEGMENT_NAMES)
    assert moved_segments(("beta5",)) == {"llowerarm", "lhand"}
    assert moved_segments(("gamma9",)) == {"neck", "head"}
    assert moved_segments(("beta2",)) == {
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
    }
    assert moved_segments(("beta12",)) == {"rupperleg", "rlowerleg", "rfoot"}


@pytest.mark.parametrize("scoring", ["placed", "whole"])
def test_layout_covers_exactly_the_scored_moving_segments(scoring):
    from apsojax.hierarchy import TABLE2

    h = hpso_hierarchy(scoring)
    groups = h.groups
    assert [g.start for g in groups][0] == 0 and groups[-1].stop == 12
    assert all(a.stop == b.start for a, b in zip(groups, groups[1:]))
    w = np.asarray(h.seg_weights)
    for g in groups:
        for j, k in enumerate(range(g.start, g.stop)):
            got = {SEGMENT_NAMES[i] for i in np.asarray(g.seg_index[j])[np.asarray(g.seg_valid[j])]}
            want = {s for i, s in enumerate(SEGMENT_NAMES) if w[k, i] > 0} & moved_segments(TABLE2[k].dofs)
            assert got == want, (k, got, want)
    # fewer segments per particle than the 18 of the full evaluation, on average
    per_step = np.concatenate([np.sum(g.seg_valid, 1) for g in groups])
    assert per_step.mean() < 18 / 2
    assert np.sum(flat_hierarchy().groups[0].seg_valid) == 18


@pytest.mark.parametrize("silhouette, scoring", [("symmetric", "placed"), ("paper", "whole")])
def test_partial_equals_full_and_ranks_particles_the_same(
    example_tracker, example_obs, example_gt_poses, silhouette, scoring
):
    tr = example_tracker
    fc = FitnessConfig(silhouette=silhouette)
    h = hpso_hierarchy(scoring)
    obs = example_obs[5]
    pose = jnp.asarray(example_gt_poses[4], jnp.float32)  # the step starts at the previous frame's pose
    scatter = jax.vmap(scatter_dofs, in_axes=(None, None, None, 0))
    for g in h.groups:
        for j, k in enumerate(range(g.start, g.stop)):
            idx, valid, w = h.dof_index[k], h.dof_valid[k], h.seg_weights[k]
            u = jax.random.uniform(jax.random.key(k), (24, idx.shape[0]), minval=-1.0, maxval=1.0)
            poses = scatter(pose, idx, valid, pose[idx] + u * h.half_range[k])
            cov = coverage(tr.model, tr.cameras, obs, pose, w <= 0) if silhouette == "symmetric" else None
            full = np.asarray(swarm_fitness(tr.model, tr.cameras, obs, poses, w, fc, cov))
            fp = fixed_part(
                tr.model, tr.cameras, obs, pose, w, jnp.asarray(g.seg_index[j]), jnp.asarray(g.seg_valid[j]), fc
            )
            part = np.asarray(partial_swarm_fitness(tr.model, tr.cameras, obs, poses, fp, fc))
            assert np.all(np.isfinite(part))
            np.testing.assert_allclose(part, full, atol=2e-6, err_msg=f"step {k + 1}")
            assert np.ptp(full) > 1e-3, "the swarm must spread for the ranking to mean anything"
            np.testing.assert_array_equal(np.argsort(part, kind="stable"), np.argsort(full, kind="stable"))


def test_partial_needs_the_2d_sampler(example_tracker, example_obs):
    tr = example_tracker
    with pytest.raises(ValueError, match="2d sampler"):
        fixed_part(
            tr.model,
            tr.cameras,
            example_obs[0],
            jnp.zeros(31),
            None,
            jnp.arange(3),
            jnp.ones(3, bool),
            FitnessConfig(sampler="3d"),
        )
