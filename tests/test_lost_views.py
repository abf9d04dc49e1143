"""Lost views (issue 11, item 4): a camera whose frame is missing or unreadable mid-sequence is skipped for that
frame with ``observe.missing_views: skip`` (``--missing-views skip``): weight 0 in the fitness, the frame tracked
on the other views by the same compiled program, the skip recorded (records/views.npy, summary.json).

The kernel half checks that a view of weight 0 gives exactly the fitness of the other cameras alone; the host
half tracks a 4-frame copy of the example with one image deleted and one corrupted, through the API and the
command line.
"""

from __future__ import annotations

import shutil

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from helpers import count_compiles, frame_compiles

from apsojax.body import BodyDims
from apsojax.cli import main
from apsojax.config import load_config
from apsojax.fitness import (
    WORST_FITNESS,
    FitnessConfig,
    Observations,
    coverage,
    fixed_part,
    make_model,
    partial_swarm_fitness,
    swarm_fitness,
)
from apsojax.hierarchy import hpso_hierarchy, scatter_dofs
from apsojax.observe import LostViewWarning, ObserveConfig, observe
from apsojax.results import read_run
from apsojax.sequence import SequenceError, load_sequence

KEEP = [0, 1, 3]  # camera 2 is the lost one
WEIGHT = jnp.asarray([1.0, 1.0, 0.0, 1.0], jnp.float32)
N = 4  # frames of the small sequence
TINY = """\
tracker: {n_particles: 4}
fitness: {silhouette: paper, surface_points: 100, edge_points: 100, coverage_points: 32}
"""


# ------------------------------------------------------------------------------------------------ kernel


@pytest.fixture(scope="module")
def frame(example_tracker, example_obs, example_gt_poses):
    """Frame 5 of the example (the session's shared observations and IK poses), the previous frame's pose, and
    the same frame as seen by cameras 0, 1, 3 alone."""
    obs = example_obs[5]
    pose = jnp.asarray(example_gt_poses[4], jnp.float32)
    sub = (example_tracker.cameras.select(KEEP), Observations(*(a[np.asarray(KEEP)] for a in obs[:4])))
    return obs, pose, sub


# both silhouette terms and both samplers (the default, symmetric with the 2d sampler, and the paper's term with
# the 3d one)
CONFIGS = [FitnessConfig(), FitnessConfig(silhouette="paper", sampler="3d")]


@eqx.filter_jit
def _full(model, cams, obs, pose, poses, seg, cfg):
    """A step's fitness as the tracker evaluates it: segments ``seg`` scored, the others' coverage fixed."""
    cov = coverage(model, cams, obs, pose, seg <= 0) if cfg.silhouette == "symmetric" else None
    return swarm_fitness(model, cams, obs, poses, seg, cfg, cov)


@eqx.filter_jit
def _partial(model, cams, obs, pose, poses, seg, seg_index, seg_valid, cfg):
    fp = fixed_part(model, cams, obs, pose, seg, seg_index, seg_valid, cfg)
    return partial_swarm_fitness(model, cams, obs, poses, fp, cfg)


@pytest.mark.parametrize("cfg", CONFIGS, ids=["symmetric-2d", "paper-3d"])
def test_a_weight_0_view_is_the_fitness_of_the_other_cameras(example_tracker, frame, cfg):
    obs, pose, (cams3, obs3) = frame
    tr = example_tracker
    model = make_model(tr.body, cfg)
    u = jax.random.normal(jax.random.key(0), (8, 31)) * jnp.r_[jnp.full(3, 40.0), jnp.full(28, 0.1)]
    poses = pose + u
    seg = hpso_hierarchy().seg_weights[6]  # a step that scores some segments only (every term in play)
    skipped = np.asarray(_full(model, tr.cameras, obs._replace(view_weight=WEIGHT), pose, poses, seg, cfg))
    alone = np.asarray(_full(model, cams3, obs3, pose, poses, seg, cfg))
    every = np.asarray(_full(model, tr.cameras, obs, pose, poses, seg, cfg))
    np.testing.assert_allclose(skipped, alone, atol=2e-6)
    assert np.max(np.abs(skipped - every)) > 1e-3  # camera 2 did count before
    # no view at all: the worst finite fitness, never a perfect 0 or NaN
    none = _full(model, tr.cameras, obs._replace(view_weight=jnp.zeros(4)), pose, poses, seg, cfg)
    np.testing.assert_allclose(np.asarray(none), WORST_FITNESS)


def test_partial_path_skips_the_view_too(example_tracker, frame):
    obs, pose, (cams3, obs3) = frame
    tr, cfg, h = example_tracker, FitnessConfig(), hpso_hierarchy()  # the symmetric term: every partial sum
    model = make_model(tr.body, cfg)
    g = h.groups[-1]
    k = g.start  # a limb step: few moving segments, the rest a fixed part
    idx, valid, w = h.dof_index[k], h.dof_valid[k], h.seg_weights[k]
    u = jax.random.uniform(jax.random.key(k), (12, idx.shape[0]), minval=-1.0, maxval=1.0)
    poses = jax.vmap(scatter_dofs, in_axes=(None, None, None, 0))(pose, idx, valid, pose[idx] + u * h.half_range[k])
    layout = (jnp.asarray(g.seg_index[0]), jnp.asarray(g.seg_valid[0]))
    skipped = np.asarray(_partial(model, tr.cameras, obs._replace(view_weight=WEIGHT), pose, poses, w, *layout, cfg))
    alone = np.asarray(_partial(model, cams3, obs3, pose, poses, w, *layout, cfg))
    np.testing.assert_allclose(skipped, alone, atol=2e-6)
    assert np.ptp(alone) > 1e-4  # the swarm spreads: the ranking means something
    np.testing.assert_array_equal(np.argsort(skipped, kind="stable"), np.argsort(alone, kind="stable"))


# -------------------------------------------------------------------------------------------------- host


def _copy(example_path, dst):
    meta = yaml.safe_load((example_path / "sequence.yaml").read_text())
    meta["frames"] = N
    dst.mkdir(parents=True)
    (dst / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    shutil.copy(example_path / "calibration.yaml", dst / "calibration.yaml")
    shutil.copytree(example_path / "backgrounds", dst / "backgrounds")
    for cam in meta["cameras"]:
        (dst / "images" / cam).mkdir(parents=True)
        for f in range(N):
            shutil.copy(example_path / "images" / cam / f"{f:06d}.png", dst / "images" / cam / f"{f:06d}.png")
    (dst / "ground_truth").mkdir()
    np.save(dst / "ground_truth" / "joints.npy", np.load(example_path / "ground_truth" / "joints.npy")[:N])
    return dst


def _corrupt(p):
    """Flip a byte of the pixel data: the PNG's layout stays whole (the frame check passes), its CRC fails."""
    b = bytearray(p.read_bytes())
    b[b.index(b"IDAT") + 40] ^= 0xFF
    p.write_bytes(bytes(b))


@pytest.fixture(scope="module")
def seqs(tmp_path_factory, example_path):
    """``good``: 4 frames of the example; ``lost``: the same with cam2's frame 2 deleted and cam0's frame 3
    corrupted; the tiny configuration with a known body (no radius calibration)."""
    d = tmp_path_factory.mktemp("lost_views")
    good, lost = _copy(example_path, d / "good"), _copy(example_path, d / "lost")
    (lost / "images" / "cam2" / "000002.png").unlink()
    _corrupt(lost / "images" / "cam0" / "000003.png")
    BodyDims.from_joints(np.load(example_path / "ground_truth" / "joints.npy")[0]).to_yaml(d / "body.yaml")
    (d / "tiny.yaml").write_text(TINY + "body: body.yaml\n")
    return d, good, lost


@pytest.fixture(scope="module")
def api_runs(seqs):
    """The good and the lost sequence tracked through `Tracker.run` (2 trials, same seed), with the frame
    program's compilations counted over the lost sequence's frames."""
    d, good, lost = seqs
    cfg = load_config(d / "tiny.yaml")
    seq_good, seq_lost = load_sequence(good), load_sequence(lost)
    tracker = cfg.tracker(seq_good)
    pose0 = tracker.pose_from_ground_truth(seq_good, 0)
    ref = tracker.run(seq_good, pose0, trials=2, seed=1, progress=False)
    with pytest.warns(LostViewWarning) as caught, count_compiles() as counts:
        res = tracker.run(seq_lost, pose0, trials=2, seed=1, progress=False, missing_views="skip")
    return ref, res, [str(w.message) for w in caught], frame_compiles(counts), seq_good.ground_truth


def test_api_skips_lost_views_without_recompiling(api_runs):
    ref, res, warned, compiles, truth = api_runs
    assert compiles <= 1  # frame 1 (every view) and frames 2, 3 (a view lost): one program
    assert len(warned) == 2
    assert "images/cam2/000002.png: file not found" in warned[0]
    assert "images/cam0/000003.png" in warned[1] and "CRC mismatch" in warned[1]
    want = np.ones((2, 3, 4), bool)
    want[:, 1, 2] = want[:, 2, 0] = False  # frames 1, 2, 3: cam2 at frame 2, cam0 at frame 3
    np.testing.assert_array_equal(res.views, want)
    assert ref.views.all()
    np.testing.assert_array_equal(res.poses[:, 0], ref.poses[:, 0])  # frame 1 is the same frame
    # tracked on 3 of 4 views, the error stays close to the unbroken run's
    err, err_ref = res.errors(truth[res.frames]), ref.errors(truth[ref.frames])
    assert np.all(np.isfinite(err))
    assert err.mean() < err_ref.mean() + 10.0, (err.mean(), err_ref.mean())


def test_the_option_is_checked(seqs):
    from apsojax import Tracker

    with pytest.raises(ValueError, match="missing_views must be 'error' or 'skip'"):
        ObserveConfig(missing_views="ignore")
    with pytest.raises(ValueError, match="missing_views must be 'error' or 'skip'"):
        Tracker.run(None, None, missing_views="maybe")


def test_fewer_than_two_views_is_an_error_naming_the_frame(seqs):
    d, good, lost = seqs
    seq = load_sequence(lost)
    skip = ObserveConfig(missing_views="skip")
    o = observe(seq, 2, skip, 32)
    assert o.view_valid.tolist() == [True, True, False, True] and len(o.lost) == 1
    assert not o.silhouette[2].any() and not o.coverage_valid[2].any()  # a blank view
    with pytest.raises(SequenceError, match="file not found"):
        observe(seq, 2, ObserveConfig(), 32)  # without the option: as before
    for cam in ("cam1", "cam2"):
        _corrupt(lost / "images" / cam / "000003.png")
    try:
        with pytest.raises(SequenceError, match=r"frame 3: only 1 of 4 views usable.*at least 2"):
            observe(seq, 3, skip, 32)
    finally:
        for cam in ("cam1", "cam2"):
            shutil.copy(good / "images" / cam / "000003.png", lost / "images" / cam / "000003.png")


def test_a_refused_silhouette_is_a_lost_view_too(seqs):
    d, good, lost = seqs
    seq = load_sequence(good)
    plate = good / "backgrounds" / "cam1.png"
    image = good / "images" / "cam1" / "000001.png"
    saved = image.read_bytes()
    shutil.copy(plate, image)  # nothing differs from the plate: an empty silhouette
    try:
        o = observe(seq, 1, ObserveConfig(missing_views="skip"), 32)
    finally:
        image.write_bytes(saved)
    assert o.view_valid.tolist() == [True, False, True, True]
    assert "camera 'cam1', frame 1" in o.lost[0] and "is empty" in o.lost[0]


def _cli(d, seq, out):
    return ["track", str(seq), "--out", str(out), "--config", str(d / "tiny.yaml"), "--seed", "1", "--no-progress"]


def test_cli_fails_on_a_lost_view_without_the_option(seqs, capfd):
    d, good, lost = seqs
    rc = main(_cli(d, lost, d / "out_error"))
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert rc == 1 and len(err) == 1, err
    assert err[0].startswith("apsojax: error: ") and "images/cam2/000002.png: file not found" in err[0]
    assert not (d / "out_error").exists()  # refused before any work


def test_cli_skips_and_records_lost_views(seqs, api_runs, capfd):
    d, good, lost = seqs
    out = d / "out_skip"
    rc = main([*_cli(d, lost, out), "--trials", "2", "--missing-views", "skip"])
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert rc == 0, err
    assert len(err) == 2 and all(line.startswith("apsojax: warning: lost view skipped") for line in err), err
    assert "cam2/000002.png" in err[0] and "cam0/000003.png" in err[1]
    run = read_run(out)
    np.testing.assert_array_equal(run.result.views, api_runs[1].views)
    np.testing.assert_array_equal(run.result.poses, api_runs[1].poses)  # the API's run, bit for bit
    assert run.info["cameras"] == ["cam0", "cam1", "cam2", "cam3"]
    assert run.summary["frames_with_skipped_views"] == 2
    assert run.summary["skipped_views"] == [[2, "cam2"], [3, "cam0"]]
    assert run.info["config"]["observe"]["missing_views"] == "skip"


def test_keypoints_on_some_frames_do_not_recompile(seqs, api_runs):
    """2D keypoints (the fitness's keypoint term) on frame 2 only: the same compiled frame program as frames
    without any (confidence 0), and the keypoints pull the track (issue 10)."""
    from apsojax.cameras import project

    d, good, _ = seqs
    ref = api_runs[0]
    seq = load_sequence(good)
    tracker = load_config(d / "tiny.yaml").tracker(seq)
    pose0 = tracker.pose_from_ground_truth(seq, 0)
    kp = np.zeros((seq.n_frames, seq.cameras.n, 15, 3), np.float32)
    shifted = np.asarray(seq.ground_truth[2]) + np.array([150.0, 0.0, 0.0])  # keypoints 15 cm off the truth
    uv, _ = project(seq.cameras, jnp.asarray(shifted, jnp.float32))
    kp[2, ..., :2], kp[2, ..., 2] = np.asarray(uv), 1.0
    tracker.keypoints = kp
    with count_compiles() as counts:
        res = tracker.run(seq, pose0, trials=2, seed=1, progress=False)
    assert frame_compiles(counts) <= 1
    np.testing.assert_array_equal(res.poses[:, 0], ref.poses[:, 0])  # frame 1: no keypoints, as before
    assert not np.array_equal(res.poses[:, 1], ref.poses[:, 1])  # frame 2: the keypoint term moved it
