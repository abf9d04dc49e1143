"""The sequence driver (`apsojax.driver`): a user-defined hierarchy end to end, the one body resolver, the
per-frame callback and explicit keys."""

import numpy as np
import pytest

from apsojax import TABLE2, Hierarchy, Step, Tracker, TrackerConfig
from apsojax.calibrate import resolve_body
from apsojax.config import load_config
from apsojax.fitness import FitnessConfig
from apsojax.limbs import n_candidates
from apsojax.track import FrameRecord

TINY_FIT = FitnessConfig(silhouette="paper", surface_points=100, edge_points=100, coverage_points=32)
N = 4
_R = {d: r for s in TABLE2 for d, r in zip(s.dofs, s.half_range)}


def _step(name, dofs, segments):
    return Step(name, tuple(dofs), tuple(segments), tuple(_R[d] for d in dofs))


# a user's own hierarchy: Table 2's root steps, then torso and head together, then both legs at once (the arms
# stay at the initial pose)
FOUR_STEPS = (
    _step("position", ("rx", "ry", "rz"), TABLE2[0].segments),
    _step("orientation", ("alpha1", "beta1", "gamma1"), ()),
    _step("torso and head", ("beta2", "gamma2", "alpha9", "beta9", "gamma9"), ()),
    _step(
        "legs",
        ("alpha10", "beta10", "gamma10", "beta11", "alpha12", "beta12", "gamma12", "beta13"),
        ("lupperleg", "llowerleg", "lfoot", "rupperleg", "rlowerleg", "rfoot"),
    ),
)
FIT = FitnessConfig(surface_points=100, edge_points=100, coverage_points=32)


def test_a_four_step_hierarchy_tracks_the_example_end_to_end(example_seq, example_tracker, example_gt_poses):
    h = Hierarchy.build(FOUR_STEPS, "placed")
    assert h.n_steps == 4 and h.names == ("position", "orientation", "torso and head", "legs") and h.max_dofs == 8
    assert h.groups[0].start == 0 and h.groups[-1].stop == 4  # its own partial-evaluation layout
    runs = {}
    for partial in (True, False):
        tr = Tracker(
            example_seq.cameras,
            example_tracker.dims,
            TrackerConfig(method="hpso", fitness=FIT, partial=partial),
            hierarchy=h,
            up=example_seq.up,
        )
        seen = []
        runs[partial] = tr.run(
            example_seq, trials=2, seed=0, stop=5, progress=False, on_frame=lambda f, r, s: seen.append((f, r))
        )
    res = runs[True]
    assert res.quality.shape == (2, 4, 4) and res.result.shape == (2, 4, 4)
    # + the trunk and whole-body searches (A = 0.5)
    np.testing.assert_array_equal(res.evaluations, 4 * 10 * 61 + 10 * 34 + 20 * 34 + n_candidates() + 1 + 1)
    np.testing.assert_array_equal(res.result, 0)
    # partial evaluation follows the user's steps: the same search as evaluating every scored segment. The two
    # programs' fitness values agree to float rounding (tests/test_partial.py checks the values themselves);
    # since the keypoint term (issue 10) XLA fuses them differently, and an ulp that flips one comparison of a
    # swarm sends the later frames' searches apart (measured: frames 1-2 equal, 0.006 mm at frame 3, 3.8 mm at
    # frame 4 in one trial). So: the first frame is the same search, and the later ones track alike
    np.testing.assert_allclose(res.poses[:, 0], runs[False].poses[:, 0], atol=1e-3)
    gt = np.asarray(example_seq.ground_truth)[res.frames]
    np.testing.assert_allclose(res.errors(gt), runs[False].errors(gt), atol=10.0)
    # the root, searched by the first two steps, is tracked: closer than one frame's motion (the walk moves the
    # pelvis ~35 mm a frame). NOTE: the bound was 30 mm until the trunk search (tracker.trunk_refine, session 8),
    # which in this hierarchy (the arms never searched, left at frame 0's pose, but scored with the trunk) put
    # one trial's root 30.6 mm off at frame 4 (the others 5-26 mm)
    root = np.linalg.norm(res.poses[..., :3] - example_gt_poses[res.frames][None, :, :3], axis=-1)
    assert np.all(root < 35.0), root
    assert np.all(np.isfinite(res.errors(np.asarray(example_seq.ground_truth)[res.frames])))
    # the callback saw every frame, in order, as NumPy records with a trial axis
    assert [f for f, _ in seen] == [1, 2, 3, 4]
    assert all(
        isinstance(r, FrameRecord) and isinstance(r.pose, np.ndarray) and r.pose.shape == (2, 31) for _, r in seen
    )
    np.testing.assert_array_equal(np.stack([r.pose for _, r in seen], 1), runs[False].poses)


def test_apso_with_a_custom_hierarchy_needs_its_own_thresholds_only_under_the_fixed_rule(example_seq, example_tracker):
    from apsojax.adaptive import default_thresholds

    h = Hierarchy.build(FOUR_STEPS, "placed")
    # the online rule (default) sets each step's thresholds from the run's own qualities: any hierarchy
    tr = Tracker(example_seq.cameras, example_tracker.dims, TrackerConfig(method="apso"), hierarchy=h)
    assert tr.params.tau0.shape == (4,) and bool(tr.params.online)
    # the fixed §6.2 rule with the bundled 12-step thresholds is refused
    with pytest.raises(ValueError, match="12 steps,.* the hierarchy has 4"):
        Tracker(
            example_seq.cameras,
            example_tracker.dims,
            TrackerConfig(method="apso"),
            hierarchy=h,
            thresholds=default_thresholds(),
        )


def test_online_apso_searches_its_first_frame_at_w2_the_fixed_rule_at_w0(example_seq, example_tracker):
    """Under the online rule the first frame has no statistics (no repeat can fire): it starts at the top level,
    as HPSO; §6.2's fixed thresholds exist from the start and APSO starts at w0 as the paper's."""
    from apsojax.adaptive import TOP_LEVEL, default_thresholds

    pose0 = example_tracker.pose_from_ground_truth(example_seq, 0)
    online = Tracker(example_seq.cameras, example_tracker.dims, TrackerConfig(method="apso"))
    fixed = Tracker(
        example_seq.cameras, example_tracker.dims, TrackerConfig(method="apso"), thresholds=default_thresholds()
    )
    assert bool(online.params.online) and not bool(fixed.params.online)
    np.testing.assert_array_equal(np.asarray(online.init(pose0, 2).level), TOP_LEVEL)
    np.testing.assert_array_equal(np.asarray(fixed.init(pose0, 2).level), 0)


@pytest.mark.parametrize(
    "steps, match",
    [
        ((Step("a", ("rx", "nope"), (), (1.0, 1.0)),), "unknown DOF 'nope'"),
        ((Step("a", ("rx",), (), (1.0,)), Step("b", ("rx",), (), (1.0,))), "already searched by step 'a'"),
        ((Step("a", ("rx", "ry"), (), (1.0,)),), "2 DOFs but 1 half-ranges"),
        ((Step("a", ("rx",), ("tail",), (1.0,)),), "unknown segment"),
        ((Step("a", (), (), ()),), "no DOFs"),
        ((), "at least one step"),
    ],
)
def test_bad_hierarchies_are_refused(steps, match):
    with pytest.raises(ValueError, match=match):
        Hierarchy.build(steps)


def test_init_pose_with_ground_truth_calibrates_the_radii_like_the_default_path(example_seq, example_tracker):
    """One body resolver: tracking from a given initial pose (``--init-pose``) on a sequence with ground truth
    calibrates the radii as the default path does (here the given pose is the default path's own pose)."""
    cfg = load_config(None, {"tracker.method": "hpso"})
    default = cfg.tracker(example_seq, frame=0)
    pose0 = default.pose_from_ground_truth(example_seq, 0)
    given = cfg.tracker(example_seq, frame=0, pose=pose0)
    assert given.calibration is not None and default.calibration is not None
    assert given.dims == default.dims == example_tracker.dims
    dims, cal = resolve_body(example_seq, dims=default.dims, frame=0)  # a known subject is not recalibrated
    assert cal is None and dims == default.dims


def test_trials_draw_from_fold_in_keys(example_seq, example_tracker):
    import jax

    tr = Tracker(
        example_seq.cameras,
        example_tracker.dims,
        TrackerConfig(method="hpso", n_particles=N, fitness=TINY_FIT),
        up=example_seq.up,
    )
    pose0 = tr.pose_from_ground_truth(example_seq, 0)
    a = tr.init(pose0, 3, seed=11)
    b = tr.init(pose0, 3, key=jax.random.key(11))
    assert np.array_equal(jax.random.key_data(a.key), jax.random.key_data(b.key))
    c = tr.init(pose0, 3, key=jax.random.fold_in(jax.random.key(11), 1))  # e.g. run_chunks' chunk 1
    assert not np.array_equal(jax.random.key_data(a.key), jax.random.key_data(c.key))


def test_a_trial_run_alone_does_not_depend_on_how_many_run_beside_it(example_seq, example_tracker):
    """Trial i always draws from fold_in(key, i). Run one by one (``batch=False``), trial 0 of a 2-trial run is
    bitwise the 1-trial run; batched, the 2-trial program may round differently (README, Reproducibility)."""
    tr = Tracker(
        example_seq.cameras,
        example_tracker.dims,
        TrackerConfig(method="hpso", n_particles=N, fitness=TINY_FIT),
        up=example_seq.up,
    )
    one = tr.run(example_seq, trials=1, seed=2, stop=3, progress=False)
    two = tr.run(example_seq, trials=2, seed=2, stop=3, progress=False, batch=False)
    np.testing.assert_array_equal(two.poses[:1], one.poses)
    assert not np.array_equal(two.poses[1], two.poses[0])


def test_prefetched_observations_keep_order_and_surface_errors(example_seq, example_tracker):
    """The worker thread prepares frames ahead; a frame that cannot be read stops the run at that frame, with
    the reader's own error, after every earlier frame was handed to the callback."""
    tr = Tracker(
        example_seq.cameras,
        example_tracker.dims,
        TrackerConfig(method="hpso", n_particles=N, fitness=TINY_FIT),
        up=example_seq.up,
    )
    real = tr.observations
    asked = []

    def observations(seq, f, **kw):
        asked.append(f)
        if f == 3:
            raise ValueError(f"{seq.path}/images/cam2/{f:06d}.png: not a PNG")
        return real(seq, f, **kw)

    tr.observations = observations
    seen = []
    with pytest.raises(ValueError, match="cam2/000003.png: not a PNG"):
        tr.run(example_seq, trials=1, stop=6, progress=False, on_frame=lambda f, r, s: seen.append(f))
    assert seen == [1, 2] and asked[:3] == [1, 2, 3] and 4 not in seen
    alone = tr.run(example_seq, trials=1, stop=3, progress=False, prefetch=0)  # in series: the same frames
    assert alone.frames.tolist() == [1, 2]


def test_run_refuses_a_rig_that_sees_no_body(example_seq, example_gt_poses):
    """Every camera turned half a turn about its own y axis (it faces away): `Tracker.run` refuses before any
    frame compiles, naming the sequence (the library as the command line: a hostile review's "complete" run of
    fitness 2)."""
    import numpy as np

    from apsojax.body import BodyDims
    from apsojax.cameras import Cameras

    c = example_seq.cameras
    flip = np.diag([-1.0, 1.0, -1.0])
    away = Cameras(
        c.names, c.image_size, c.K, c.dist, np.einsum("ij,cjk->cik", flip, c.R), np.einsum("ij,cj->ci", flip, c.t)
    )
    tr = Tracker(away, BodyDims.from_joints(np.asarray(example_seq.ground_truth[0])), TrackerConfig(fitness=TINY_FIT))
    with pytest.raises(ValueError, match=r"the body at frame 0 is in view of 0 camera\(s\)") as e:
        tr.run(example_seq, example_gt_poses[0], stop=2, progress=False)
    assert str(example_seq.path) in str(e.value)
