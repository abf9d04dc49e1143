"""The fitness kernel on the real example: discrimination at the ground truth, jit/vmap, bad poses, subsets."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax.body import DOF_INDEX, NODES, SEGMENT_NAMES
from apsojax.fitness import FitnessConfig, make_model, swarm_fitness, terms

CFG = FitnessConfig()  # the default: symmetric silhouette term, 2d sampler
PAPER = FitnessConfig(silhouette="paper")
# Table 1's joints with rotational DOFs: the "joint groups" that are perturbed
GROUPS = [(n.name, [DOF_INDEX[d] for d in n.dofs if d]) for n in NODES]


@pytest.fixture(scope="module")
def evaluate(example_tracker):
    tr = example_tracker
    f = jax.jit(
        lambda obs, poses, cfg_paper: jax.lax.cond(
            cfg_paper,
            lambda: swarm_fitness(tr.model, tr.cameras, obs, poses, None, PAPER),
            lambda: swarm_fitness(tr.model, tr.cameras, obs, poses, None, CFG),
        )
    )
    return lambda obs, poses, paper=False: np.asarray(f(obs, jnp.asarray(poses, jnp.float32), paper))


def _perturbed(pose):
    out, names = [pose], []
    for name, idx in GROUPS:
        for sign in (1, -1):
            q = pose.copy()
            q[idx] += sign * np.deg2rad(5.0)
            out.append(q)
            names.append((name, sign))
    return np.stack(out), names


@pytest.mark.parametrize("paper", [False, True], ids=["symmetric", "paper"])
def test_ground_truth_beats_5deg_perturbations_every_frame(evaluate, example_obs, example_gt_poses, paper):
    """At the ground-truth pose (IK of each frame's joints) quality beats every 5° perturbation of one joint.

    # NOTE: the elbows are the exception we measured: the model has no wrist DOF while the rendered person's
    # hand bends, so on a few frames a 5° elbow change scores better (6 of 780 probes with the symmetric
    # term, 3 with the paper's, all elbows). Every other joint must hold on every frame; the elbows on 90%.
    """
    fails = []
    for f, (obs, pose) in enumerate(zip(example_obs, example_gt_poses)):
        poses, names = _perturbed(np.asarray(pose))
        fit = evaluate(obs, poses, paper)
        assert np.all(np.isfinite(fit))
        fails += [(f, n) for n, d in zip(names, fit[1:] - fit[0]) if d <= 0]
    other = [x for x in fails if "elbow" not in x[1][0]]
    elbow = [x for x in fails if "elbow" in x[1][0]]
    assert not other, f"non-elbow joints beaten by a 5° perturbation: {other}"
    n_frames = len(example_obs)
    assert len(elbow) <= 0.1 * n_frames * 4, f"elbow probes failing too often: {elbow}"


def test_quality_drops_with_translation(evaluate, example_obs, example_gt_poses):
    pose = np.asarray(example_gt_poses[0])
    shifts = [0.0, 20.0, 50.0, 100.0, 200.0]
    poses = np.stack([pose + np.eye(31)[0] * s for s in shifts])
    q = 2.0 - evaluate(example_obs[0], poses)
    assert np.all(np.diff(q) < 0), q


def test_swarm_is_vmap_of_single_poses(example_tracker, example_obs, example_gt_poses):
    tr, obs = example_tracker, example_obs[3]
    rng = np.random.default_rng(0)
    poses = jnp.asarray(example_gt_poses[3] + rng.normal(0, 0.05, (5, 31)) * np.r_[np.full(3, 400.0), np.ones(28)])
    batch = jax.jit(lambda p: swarm_fitness(tr.model, tr.cameras, obs, p, None, CFG))(poses)
    one = jax.jit(lambda p: (lambda t: t.edge + t.silhouette)(terms(tr.model, tr.cameras, obs, p, None, CFG)))
    loop = np.array([one(p) for p in poses])
    np.testing.assert_allclose(np.asarray(batch), loop, rtol=1e-5, atol=1e-6)


def test_big_swarms_are_evaluated_in_blocks_with_the_same_values(
    example_tracker, example_obs, example_gt_poses, monkeypatch
):
    import apsojax.fitness as F

    tr, obs = example_tracker, example_obs[3]
    rng = np.random.default_rng(1)
    poses = jnp.asarray(example_gt_poses[3] + rng.normal(0, 0.05, (11, 31)) * np.r_[np.full(3, 400.0), np.ones(28)])
    whole = np.asarray(swarm_fitness(tr.model, tr.cameras, obs, poses, None, CFG))
    monkeypatch.setattr(F, "SWARM_BLOCK", 4)  # 11 particles: blocks of 4, 4 and a remainder of 3
    blocked = np.asarray(swarm_fitness(tr.model, tr.cameras, obs, poses, None, CFG))
    np.testing.assert_allclose(blocked, whole, atol=1e-4)
    assert np.ptp(whole) > 1e-2


def test_off_image_and_behind_camera_give_finite_worst_case(evaluate, example_tracker, example_obs, example_gt_poses):
    pose = np.asarray(example_gt_poses[0])
    centre = np.asarray(example_tracker.cameras.centers)[0]
    bad = []
    for offset in ([1e5, 0, 0], [0, 0, -5e4], [1e7, 1e7, 1e7]):
        q = pose.copy()
        q[:3] += offset
        bad.append(q)
    q = pose.copy()
    q[:3] = centre  # the pelvis inside camera 0
    bad.append(q)
    fit = evaluate(example_obs[0], np.stack([pose] + bad))
    assert np.all(np.isfinite(fit))
    assert np.all(fit[1:] > fit[0])
    np.testing.assert_allclose(fit[1:4], 2.0, atol=1e-6)  # nothing of the model in any view: full mismatch


def test_subset_ignores_other_segments(example_tracker, example_obs, example_gt_poses):
    tr, obs = example_tracker, example_obs[0]
    trunk = jnp.asarray([1.0 if s in ("pelvis", "torso", "head", "neck") else 0.0 for s in SEGMENT_NAMES])
    pose = np.asarray(example_gt_poses[0])
    moved = pose.copy()
    moved[DOF_INDEX["beta11"]] += 0.5  # left knee: not in the subset
    moved[DOF_INDEX["alpha4"]] += 0.5  # left shoulder
    turned = pose.copy()
    turned[DOF_INDEX["gamma1"]] += 0.3  # the whole body turns: the subset changes
    for cfg in (CFG, PAPER):
        f = np.asarray(
            swarm_fitness(tr.model, tr.cameras, obs, jnp.asarray(np.stack([pose, moved, turned])), trunk, cfg)
        )
        assert f[0] == f[1]
        assert f[2] > f[0]


def test_paper_term_ignores_coverage_and_symmetric_uses_it(example_tracker, example_obs, example_gt_poses):
    tr, obs = example_tracker, example_obs[0]
    no_cover = obs._replace(coverage_valid=jnp.zeros_like(obs.coverage_valid))
    p = jnp.asarray(example_gt_poses[0])
    t_full = terms(tr.model, tr.cameras, obs, p, None, PAPER)
    t_none = terms(tr.model, tr.cameras, no_cover, p, None, PAPER)
    assert float(t_full.silhouette) == float(t_none.silhouette) == float(t_full.surface)
    s = terms(tr.model, tr.cameras, obs, p, None, CFG)
    assert float(s.silhouette) == pytest.approx(0.5 * (float(s.surface) + float(s.uncovered)))
    # arms pressed into the torso leave image silhouette uncovered: only the symmetric term sees it
    squeezed = p.at[DOF_INDEX["alpha4"]].set(-0.3).at[DOF_INDEX["alpha7"]].set(0.3)
    assert float(terms(tr.model, tr.cameras, obs, squeezed, None, CFG).uncovered) > float(s.uncovered)


def test_3d_sampler_agrees_with_2d_at_the_truth(example_tracker, example_obs, example_gt_poses):
    """Both samplers put the truth mostly inside the silhouette and rank a 60 mm shift worse.

    (Measured: the 3d surface term is ~0.05 above the 2d one at the truth: exact projections of the cone
    surface also cover the end caps that the 2d quad between the projected axis ends leaves out.)"""
    tr = example_tracker
    cfg3 = dataclasses.replace(CFG, sampler="3d")
    m3 = make_model(tr.body, cfg3)
    for f in (0, 15):
        p = jnp.asarray(example_gt_poses[f])
        shifted = p.at[1].add(60.0)
        for model, cfg in ((tr.model, CFG), (m3, cfg3)):
            t = terms(model, tr.cameras, example_obs[f], p, None, cfg)
            t_shift = terms(model, tr.cameras, example_obs[f], shifted, None, cfg)
            assert float(t.surface) < 0.1
            assert float(t_shift.surface) > float(t.surface) + 0.02


def test_config_validation():
    with pytest.raises(ValueError, match="silhouette"):
        FitnessConfig(silhouette="both")
    with pytest.raises(ValueError, match="sampler"):
        FitnessConfig(sampler="4d")
    with pytest.raises(ValueError, match="edge_points"):
        FitnessConfig(edge_points=0)
    assert FitnessConfig().samples_per_view() >= 1900  # at least bodytrack's ~1,900 image samples per evaluation
