"""The 2D keypoint cue (issue 10): its fitness term, the joint mapping, lengths from keypoints, the CLI flag."""

import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax import fitness as F
from apsojax.body import Body, BodyDims, joint_positions
from apsojax.cameras import project
from apsojax.fitness import FitnessConfig, make_model
from apsojax.hierarchy import hpso_hierarchy

CFG = FitnessConfig(surface_points=200, edge_points=200, coverage_points=32)
# jitted once each (the configuration static), so the tests do not run the kernel op by op
swarm_fitness, terms, coverage = (eqx.filter_jit(f) for f in (F.swarm_fitness, F.terms, F.coverage))
fixed_part, partial_swarm_fitness = eqx.filter_jit(F.fixed_part), eqx.filter_jit(F.partial_swarm_fitness)


@pytest.fixture(scope="module")
def rig(example_seq):
    """The example's cameras, frame 0's observations (no keypoints: confidence 0), a body from its ground truth
    and the IK pose of frame 0."""
    from apsojax import Tracker
    from apsojax.ik import fit_pose

    gt = np.asarray(example_seq.ground_truth)
    dims = BodyDims.from_joints(gt[0])
    tr = Tracker(example_seq.cameras, dims, up=example_seq.up)
    obs = tr.observations(example_seq, 0)
    pose = np.asarray(fit_pose(tr.body, gt[0]).pose, np.float32)
    return example_seq.cameras, tr.body, make_model(tr.body, CFG), obs, pose


def _pixels(cams, body, pose):
    """The joints of ``pose`` projected: (C, 15, 3) pixels with confidence 1."""
    uv, _ = project(cams, joint_positions(body, jnp.asarray(pose)))
    return np.concatenate([np.asarray(uv, np.float64), np.ones(np.asarray(uv).shape[:2] + (1,))], -1)


def _with_keypoints(obs, cams, kp):
    """``obs`` with the keypoints ``kp`` (C, 15, 3 pixels), undistorted as `device_observations` does."""
    import cv2

    out = np.zeros(kp.shape, np.float32)
    for c in range(cams.n):
        K, d = np.asarray(cams.K[c], np.float64), np.asarray(cams.dist[c], np.float64)
        out[c, :, :2] = cv2.undistortPoints(kp[c, :, :2].reshape(-1, 1, 2), K, d).reshape(-1, 2)
        out[c, :, 2] = kp[c, :, 2]
    return obs._replace(keypoints=jnp.asarray(out))


def test_keypoint_term_prefers_the_pose_on_its_keypoints(rig):
    cams, body, model, obs, pose = rig
    kp_obs = _with_keypoints(obs, cams, _pixels(cams, body, pose))
    shifted = pose.copy()
    shifted[0] += 80.0  # 8 cm along x
    far = pose.copy()
    far[:3] -= 1e6  # far behind every camera: finite, the worst keypoint term
    poses = jnp.asarray(np.stack([pose, shifted, far, np.full(31, np.nan, np.float32)]))
    t = [terms(model, cams, kp_obs, p, None, CFG) for p in poses[:3]]
    assert float(t[0].keypoint) < 1e-3 < float(t[1].keypoint) < float(t[2].keypoint) <= 1.0
    f = np.asarray(swarm_fitness(model, cams, kp_obs, poses, None, CFG))
    assert np.all(np.isfinite(f)) and f[0] < f[1]
    # the same difference as the keypoint term alone makes it: the other terms do not see keypoints
    f0 = np.asarray(swarm_fitness(model, cams, obs, poses, None, CFG))
    want = CFG.keypoint_weight * np.array([float(x.keypoint) for x in t])
    np.testing.assert_allclose(f[:3] - f0[:3], want, atol=1e-5)
    # a NaN pose scores the worst fitness, which with keypoints is 2 + keypoint_weight (without: 2)
    assert f[3] == pytest.approx(2.0 + CFG.keypoint_weight) and f[3] >= f.max() and f0[3] == 2.0


def test_zero_confidence_gives_the_two_term_fitness(rig):
    """Confidence 0 everywhere (a sequence without keypoints): the keypoint term is exactly 0 and the fitness
    the two-term one. # NOTE: the two are different XLA programs (with and without the term's arithmetic), whose
    fusion may round edge + silhouette differently by an ulp (seen on 4 poses; on 16 they were bit-equal, and
    the example's whole track is bit for bit the base commit's): so ≤ 1 ulp here, and the same ranking."""
    cams, body, model, obs, pose = rig
    assert obs.keypoints is not None and not np.any(np.asarray(obs.keypoints)[..., 2])  # always an array
    none = obs._replace(keypoints=None)
    rng = np.random.default_rng(0)
    poses = jnp.asarray(pose + rng.normal(0, 0.05, (4, 31)).astype(np.float32) * (np.arange(31) >= 3))
    assert float(terms(model, cams, obs, poses[0], None, CFG).keypoint) == 0.0
    a = np.asarray(swarm_fitness(model, cams, obs, poses, None, CFG))
    b = np.asarray(swarm_fitness(model, cams, none, poses, None, CFG))
    np.testing.assert_array_max_ulp(a, b, maxulp=1)
    assert np.ptp(a) > 1e-3 and np.array_equal(np.argsort(a), np.argsort(b))
    off = FitnessConfig(surface_points=200, edge_points=200, coverage_points=32, keypoint_weight=0.0)
    np.testing.assert_array_max_ulp(a, np.asarray(swarm_fitness(model, cams, obs, poses, None, off)), maxulp=1)


def test_partial_fitness_has_the_keypoint_term_of_the_scored_joints(rig):
    cams, body, model, obs, pose = rig
    kp_obs = _with_keypoints(obs, cams, _pixels(cams, body, pose))
    h = hpso_hierarchy("placed")
    rng = np.random.default_rng(1)
    for g in h.groups[:1]:
        k = g.start
        w = h.seg_weights[k]
        idx, valid = jnp.asarray(g.seg_index[0]), jnp.asarray(g.seg_valid[0])
        fp = fixed_part(model, cams, kp_obs, jnp.asarray(pose), w, idx, valid, CFG)
        moved = np.asarray(h.dof_index[k])[np.asarray(h.dof_valid[k])]
        P = np.tile(pose, (8, 1))
        P[:, moved] += rng.normal(0, 0.1, (8, len(moved)))
        P = jnp.asarray(P, jnp.float32)
        cov = coverage(model, cams, kp_obs, jnp.asarray(pose), w <= 0)
        full = np.asarray(swarm_fitness(model, cams, kp_obs, P, w, CFG, cov))
        part = np.asarray(partial_swarm_fitness(model, cams, kp_obs, P, fp, CFG))
        np.testing.assert_allclose(part, full, atol=2e-6)
        kps = np.array([float(terms(model, cams, kp_obs, p, w, CFG, cov).keypoint) for p in P])
        assert np.all(kps > 0)  # the moved joints are off their keypoints


def test_keypoint_mapping_and_bad_files(tmp_path):
    from apsojax.initialise import keypoints_to_joints, read_openpose
    from apsojax.joints import JOINT_NAMES
    from apsojax.reference import BODY_25B

    kp = np.zeros((25, 3))
    kp[:, 0] = np.arange(25) * 10.0
    kp[:, 1] = 5.0
    kp[:, 2] = 0.9
    kp[BODY_25B.index("LEar"), 2] = 0.5
    j = keypoints_to_joints(kp, "BODY_25B")
    J = {n: j[i] for i, n in enumerate(JOINT_NAMES)}
    assert J["head"][0] == pytest.approx(0.5 * 10 * (BODY_25B.index("LEar") + BODY_25B.index("REar")))
    assert J["head"][2] == 0.5  # a midpoint's confidence is the smaller one
    assert J["thorax"][0] == 10 * BODY_25B.index("Neck") and J["lknee"][0] == 10 * BODY_25B.index("LKnee")
    kp[BODY_25B.index("RHip"), 2] = 0.1  # below the threshold: unknown, and so is the pelvis
    j = keypoints_to_joints(kp, "BODY_25B")
    assert j[JOINT_NAMES.index("rhip"), 2] == 0 and j[JOINT_NAMES.index("pelvis"), 2] == 0
    # NaN or infinite keypoints in a file: a clear error naming it
    (tmp_path / "cam0").mkdir()
    bad = tmp_path / "cam0" / "f_000000.json"
    bad.write_text(json.dumps({"people": [{"pose_keypoints_2d": [float("nan")] * 75}]}))
    with pytest.raises(ValueError, match=r"f_000000\.json: keypoints with NaN"):
        read_openpose(tmp_path, ["cam0"], 0)


def test_lengths_from_keypoints_on_a_synthetic_rig(example_seq):
    from apsojax.ik import fit_pose
    from apsojax.initialise import dims_from_height, dims_from_keypoints

    cams = example_seq.cameras
    gt = np.asarray(example_seq.ground_truth)
    truth = BodyDims.from_joints(gt[0])
    body = Body.create(truth, up=example_seq.up)
    track, want = [], []
    for f in range(4):
        pose = np.asarray(fit_pose(body, gt[f]).pose)
        track.append(_pixels(cams, body, pose))
        want.append(BodyDims.from_joints(np.asarray(joint_positions(body, jnp.asarray(pose)))).lengths)
    base = dims_from_height(truth.height)  # Winter's proportions are not this skeleton's: the keypoints must win
    got, n = dims_from_keypoints(cams, np.stack(track), base)
    assert n == 4
    keys = ("thigh", "shin", "upper_arm", "forearm", "torso", "neck_head", "clavicle", "hip_half_width")
    expect = {k: np.median([w[k] for w in want]) for k in keys}  # the model's joint distances, seen by the cameras
    for k in keys:
        assert got.lengths[k] == pytest.approx(expect[k], abs=3.0), k
    assert sum(abs(base.lengths[k] - expect[k]) > 10.0 for k in keys) >= 3
    assert got.radii == base.radii
    # too few frames with every joint: none (the caller keeps the stature's lengths)
    thin = np.stack(track)
    thin[..., 0, 2] = 0.0
    assert dims_from_keypoints(cams, thin, base)[0] is None


def test_cli_keypoint_flags():
    from apsojax.cli import build_parser

    parse = build_parser().parse_args
    assert parse(["track", "S", "--out", "R"]).keypoint_lengths is True
    assert parse(["track", "S", "--out", "R", "--no-keypoint-lengths"]).keypoint_lengths is False
    with pytest.raises(ValueError, match="keypoint_weight"):
        FitnessConfig(keypoint_weight=float("nan"))
    with pytest.raises(ValueError, match="keypoint_sigma_px"):
        FitnessConfig(keypoint_sigma_px=0.0)


def test_one_pixel_mapping_from_the_import_boxes(tmp_path):
    """Keypoints on the source video go to the sequence's pixels by the import's recorded boxes (the mapping
    the import's person masks use too), for a letterbox and for a crop alike."""
    from types import SimpleNamespace

    import yaml

    from apsojax.capture import source_to_output_pixels
    from apsojax.initialise import _to_sequence_pixels

    pts = np.array([[0.0, 7.0, 0.9], [1079.0, 1912.0, 0.8], [539.5, 959.5, 1.0]])
    out = source_to_output_pixels(pts, (0, 7, 1080, 1913), (0, 0, 544, 960))  # the demo's cam01 at --scale 0.5
    s = 544 / 1080
    np.testing.assert_allclose(out[:, 0], (pts[:, 0] + 0.5) * s - 0.5)
    np.testing.assert_allclose(out[:, 1], (pts[:, 1] - 7 + 0.5) * (960 / 1906) - 0.5)
    np.testing.assert_array_equal(out[:, 2], pts[:, 2])
    # a crop (the video is the calibrated frame's top-left 800 x 600, imported at half size): from the report
    (tmp_path / "capture").mkdir()
    row = {"camera": "c0", "source_size": [800, 600], "size": [1000, 600], "source_box": [0, 0, 800, 600],
           "output_box": [0, 0, 400, 300]}  # fmt: skip
    (tmp_path / "capture" / "report.yaml").write_text(yaml.safe_dump({"scale": 0.5, "cameras": [row]}))
    seq = SimpleNamespace(path=tmp_path, camera_names=["c0"])
    got = _to_sequence_pixels(seq, pts[None, None])
    np.testing.assert_allclose(got[0, 0, :, :2], (pts[:, :2] + 0.5) * 0.5 - 0.5)


def test_keypoints_are_a_tracking_cue_from_ground_truth_starts_too(example_seq, tmp_path, capsys):
    """`track --keypoints DIR` on a sequence with ground truth (or with --init-pose) tracks with the keypoint
    term: the folder's keypoints are attached to the tracker and named for summary.json; none with
    --no-keypoints or a zero weight."""
    from types import SimpleNamespace

    from apsojax.cli import _attach_keypoints, _keypoint_folder
    from apsojax.config import RunConfig, load_config

    cams, names = example_seq.cameras, tuple(example_seq.camera_names)
    gt = np.asarray(example_seq.ground_truth)
    body25 = {1: 1, 3: 5, 4: 6, 5: 7, 6: 2, 7: 3, 8: 4, 9: 12, 10: 13, 11: 14, 12: 9, 13: 10, 14: 11}
    for c, cam in enumerate(names):
        (tmp_path / "kp" / cam).mkdir(parents=True)
        for f in range(2):  # the first two frames only: the rest have no keypoints (confidence 0)
            uv = np.asarray(project(cams, jnp.asarray(gt[f], jnp.float32))[0])[c]
            k = np.zeros((25, 3))
            for j, b in body25.items():
                k[b] = (*uv[j], 0.9)
            k[8] = (*(0.5 * (uv[9] + uv[12])), 0.9)
            doc = {"people": [{"pose_keypoints_2d": k.ravel().tolist()}]}
            (tmp_path / "kp" / cam / f"f.{f:04d}.json").write_text(json.dumps(doc))
    folder = _keypoint_folder(example_seq, str(tmp_path / "kp"))
    tracker = SimpleNamespace(keypoints=None, keypoint_source=None)
    _attach_keypoints(tracker, example_seq, folder, RunConfig())
    assert "keypoint term while tracking" in capsys.readouterr().out
    kp = tracker.keypoints
    assert kp.shape == (example_seq.n_frames, cams.n, 15, 3)
    assert np.all(kp[:2, :, 0, 2] > 0) and np.all(kp[2:, ..., 2] == 0)
    assert tracker.keypoint_source == str((tmp_path / "kp").resolve())
    off = SimpleNamespace(keypoints=None, keypoint_source=None)
    _attach_keypoints(off, example_seq, _keypoint_folder(example_seq, False), RunConfig())
    zero = load_config(None, {"fitness.keypoint_weight": 0.0})
    assert zero.tracking.fitness.keypoint_weight == 0.0
    _attach_keypoints(off, example_seq, folder, zero)
    assert off.keypoints is None and off.keypoint_source is None
