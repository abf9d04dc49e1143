"""The annealed particle filter baseline (apsojax.apf): one compilation per configuration, its evaluation count,
the survival-rate rule and resampling, and that it moves a perturbed pose towards the truth.

Tiny layers, particles and point counts keep it fast."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import count_compiles, frame_compiles

from apsojax import Tracker, TrackerConfig
from apsojax.apf import annealing_weights as _annealing_weights
from apsojax.apf import dof_half_ranges
from apsojax.apf import systematic_resample as _systematic_resample
from apsojax.body import BodyDims, joint_positions
from apsojax.config import ConfigError, load_config
from apsojax.fitness import FitnessConfig
from apsojax.hierarchy import flat_hierarchy, hpso_hierarchy
from apsojax.ik import fit_pose
from apsojax.limbs import n_candidates

TINY_FIT = FitnessConfig(silhouette="paper", surface_points=100, edge_points=100, coverage_points=32)


def _tracker(seq, **kw):
    dims = BodyDims.from_joints(np.asarray(seq.ground_truth[0]))
    return Tracker(seq.cameras, dims, TrackerConfig(method="apf", fitness=TINY_FIT, **kw))


@pytest.fixture(scope="module")
def frames(example_seq):
    """Observations of frames 0-3 and the IK of frames 0 and 1 for this body."""
    tr = _tracker(example_seq)
    poses = [fit_pose(tr.body, np.asarray(example_seq.ground_truth[f])).pose for f in (0, 1)]
    return [tr.observations(example_seq, f) for f in range(4)], jnp.asarray(poses[0]), jnp.asarray(poses[1])


def test_apf_compiles_once_per_configuration_and_counts_evaluations(example_seq, frames):
    obs, pose0, _ = frames
    layers, particles = 3, 17  # a configuration no other test uses: its first frame compiles here
    tr = _tracker(example_seq, apf_layers=layers, apf_particles=particles, apf_noise="schedule")
    with count_compiles() as counts:
        states = tr.init(pose0, n_trials=2, seed=0)
        for o in obs[1:]:
            states, rec = tr.step(states, o)
        first = frame_compiles(counts)
        # the survival rate and the spread are arrays: changing them does not recompile
        tr.params = eqx.tree_at(lambda p: (p.apf_survival, p.apf_spread), tr.params, (jnp.float32(0.3), jnp.float32(2)))
        _, other = tr.step(tr.init(pose0, n_trials=2, seed=0), obs[1])
    assert first == 1 and frame_compiles(counts) == 1
    np.testing.assert_array_equal(np.asarray(rec.evaluations), layers * particles + 1)  # + the estimate's fitness
    assert int(np.asarray(states.frame)[0]) == 3
    assert rec.pose.shape == (2, 31) and rec.quality.shape == (2, 12) and np.all(np.isfinite(np.asarray(rec.joints)))
    np.testing.assert_array_equal(np.asarray(rec.repeats), 0)
    np.testing.assert_array_equal(np.asarray(rec.result), 0)
    np.testing.assert_allclose(np.asarray(rec.quality), np.repeat(2.0 - np.asarray(rec.fitness)[:, None], 12, 1))
    assert not np.allclose(np.asarray(rec.pose[0]), np.asarray(rec.pose[1]))  # different keys, different runs
    # the pose stays within the joint limits, even with a spread twice every half-range
    lo, hi = np.asarray(tr.body.lower), np.asarray(tr.body.upper)
    assert np.all((np.asarray(other.pose) >= lo - 1e-5) & (np.asarray(other.pose) <= hi + 1e-5))


def test_vmapped_trials_equal_separate_runs(example_seq, frames):
    """Trial i of a batch gets what it gets alone with its key (in a program of the same batch size, as in
    tests/test_track.py: another batch size may sum floats in another order)."""
    obs, pose0, _ = frames
    tr = _tracker(example_seq, apf_layers=3, apf_particles=17, apf_noise="schedule")
    batch = tr.init(pose0, n_trials=2, seed=7)
    _, b_rec = tr.step(batch, obs[1])
    for i in range(2):
        alone = jax.tree.map(lambda a: jnp.repeat(a[i : i + 1], 2, axis=0), batch)
        _, rec = tr.step(alone, obs[1])
        for lane in range(2):
            np.testing.assert_array_equal(np.asarray(rec.pose[lane]), np.asarray(b_rec.pose[i]))


def test_apf_moves_a_perturbed_pose_towards_the_truth(example_seq, frames):
    obs, _, truth = frames
    tr = _tracker(example_seq, apf_layers=6, apf_particles=96)  # the default diffusion (the particles' covariance)
    rng = np.random.default_rng(3)
    half = np.asarray(dof_half_ranges(tr.hierarchy))
    start = tr.body.clip(truth + jnp.asarray(0.4 * half * rng.choice([-1.0, 1.0], 31), jnp.float32))

    def error(pose):
        return float(
            jnp.mean(jnp.linalg.norm(joint_positions(tr.body, pose) - joint_positions(tr.body, truth), axis=-1))
        )

    _, rec = tr.step(tr.init(start, n_trials=2, seed=1), obs[1])
    before = error(start)
    after = [error(p) for p in rec.pose]
    assert before > 25.0  # a real perturbation
    assert max(after) < 0.75 * before, (before, after)


def test_survival_rate_rule_and_weights():
    annealing_weights = jax.jit(_annealing_weights)
    f = jax.random.uniform(jax.random.key(0), (500,), jnp.float32, 0.5, 0.9)
    for alpha in (0.2, 0.5, 0.8):
        w, beta = annealing_weights(f, jnp.float32(alpha))
        rate = float(jnp.sum(w) ** 2 / (500 * jnp.sum(w * w)))
        assert abs(rate - alpha) < 1e-3 and float(jnp.sum(w)) == pytest.approx(1.0, abs=1e-5)
        assert int(jnp.argmax(w)) == int(jnp.argmin(f))
    # a set of half the spread needs twice the β for the same survival rate
    _, beta_narrow = annealing_weights(0.7 + 0.5 * (f - 0.7), jnp.float32(0.5))
    assert float(beta_narrow) == pytest.approx(2 * float(annealing_weights(f, jnp.float32(0.5))[1]), rel=1e-2)
    w, _ = annealing_weights(jnp.full((8,), 0.6, jnp.float32), jnp.float32(0.5))  # nothing to prefer: uniform
    np.testing.assert_allclose(np.asarray(w), 1 / 8, rtol=1e-6)
    w, _ = annealing_weights(f.at[3].set(jnp.nan).at[4].set(jnp.inf), jnp.float32(0.5))
    assert np.all(np.isfinite(np.asarray(w))) and float(w[3]) == 0.0 and float(w[4]) == 0.0


def test_systematic_resampling_copies_each_particle_floor_or_ceil_of_n_w_times():
    systematic_resample = jax.jit(_systematic_resample)
    n = 64
    w = jnp.asarray(np.random.default_rng(1).dirichlet(np.ones(n)), jnp.float32)
    for k in range(5):
        idx = np.asarray(systematic_resample(jax.random.key(10 + k), w))
        counts = np.bincount(idx, minlength=n)
        expected = n * np.asarray(w, np.float64)
        assert counts.sum() == n and np.all(counts >= np.floor(expected) - 1e-6) and np.all(counts <= np.ceil(expected))


def test_apf_configuration():
    # σ₀ starts from Table 2's half-ranges, the same whichever hierarchy holds them
    np.testing.assert_allclose(
        np.asarray(dof_half_ranges(hpso_hierarchy())), np.asarray(dof_half_ranges(flat_hierarchy()))
    )
    assert np.all(np.asarray(dof_half_ranges(hpso_hierarchy())) > 0)
    with pytest.raises(ValueError, match="apf_layers"):
        TrackerConfig(method="apf", apf_layers=0)
    with pytest.raises(ValueError, match="apf_noise"):
        TrackerConfig(method="apf", apf_noise="other")
    with pytest.raises(ConfigError, match=r"apf\.survival"):
        load_config(None, {"apf.survival": 1.5})
    cfg = load_config(None, {"tracker.method": "apf", "apf.survival": 0.3, "apf.spread": 0.2})
    p = cfg.params(12)
    assert float(p.apf_survival) == pytest.approx(0.3) and float(p.apf_spread) == pytest.approx(0.2)
    # HPSO's evaluations per frame: the hierarchy, the trunk and the whole-body searches
    hpso = 12 * 10 * 61 + 10 * 34 + 20 * 34 + n_candidates() + 1 + 1
    assert abs(cfg.tracking.apf_layers * cfg.tracking.apf_particles + 1 - hpso) <= cfg.tracking.apf_layers
