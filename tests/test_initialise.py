"""Self-initialisation from the images (`apsojax.initialise`): visual hull, body from height, global search, CLI."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

import apsojax.initialise  # noqa: F401 (the module; `apsojax.initialise` the attribute is the function)
from apsojax.body import DOF_INDEX, Body, BodyDims, joint_positions, segment_axes
from apsojax.cli import main
from apsojax.render import render_silhouettes, ring_cameras

init = __import__("sys").modules["apsojax.initialise"]

# (no length calibration: it is tested on its own below, and the CLI test checks the body is as tall as the hull;
# no polish from variants: `variants` is tested on its own, and 12 more trials would compile another program;
# restarts=2: every pass then searches 2 trials, the 2 hypotheses of the first, 1 kept x 2 restarts of the
# second and of the refinement, so the search compiles one frame program, not one of 2 trials and one of 1)
SMALL = init.InitConfig(
    particles=12, range_scales=(1.0, 0.5), restarts=2, headings=2, leg_phases=False, keep=1, length_rounds=0,
    variants=False, polish_scales=(),
)  # fmt: skip


def _pose(root, heading_deg):
    p = np.zeros(31, np.float32)
    p[0:3] = root
    p[DOF_INDEX["gamma1"]] = np.deg2rad(heading_deg)
    p[DOF_INDEX["alpha4"]] = np.deg2rad(20.0)  # arms a little out
    p[DOF_INDEX["alpha7"]] = np.deg2rad(-20.0)
    p[DOF_INDEX["beta10"]], p[DOF_INDEX["beta12"]] = np.deg2rad([-15.0, 15.0])
    return p


@pytest.fixture(scope="module")
def scene():
    """The height-from-proportions body of a 1.75 m person in a known pose, in 4 ring cameras (240 x 180)."""
    dims = init.dims_from_height(1750.0)
    body = Body.create(dims)
    pose = _pose((150.0, -80.0, 0.0), 30.0)
    lo = np.asarray(segment_axes(body, pose)[0])[:, 2].min()
    pose[2] = -lo + 120.0  # feet on the floor z = 0 (roughly)
    cams = ring_cameras(4, radius=3500.0, height=1500.0, target=(0.0, 0.0, 900.0), image_size=(240, 180), f=220.0)
    masks = render_silhouettes(body, cams, pose, supersample=2)
    seq = SimpleNamespace(cameras=cams, up=np.array([0.0, 0.0, 1.0]), path="scene")
    return SimpleNamespace(dims=dims, body=body, pose=pose, cams=cams, masks=masks, seq=seq)


def test_dims_from_height_is_that_tall():
    for h in (1500.0, 1750.0, 1900.0):
        d = init.dims_from_height(h, "winter")
        assert d.height == pytest.approx(h, rel=1e-6)
        assert d.lengths["thigh"] == pytest.approx(0.245 * h)  # Winter's fraction
    with pytest.raises(ValueError, match="stature"):
        init.dims_from_height(300.0)


def test_visual_hull_height_root_and_facing(scene):
    hull = init.visual_hull(scene.seq, masks=scene.masks, voxel_mm=20.0)
    # the true extent along up of the rendered cones: axis ends ± radius
    a, b = (np.asarray(x) for x in segment_axes(scene.body, scene.pose))
    r = np.asarray(scene.body.seg_radii)
    top, bottom = max(a[:, 2].max(), b[:, 2].max()), min((a[:, 2] - r[:, 0]).min(), (b[:, 2] - r[:, 1]).min())
    true_h = top - bottom
    assert abs(hull.height_mm - true_h) < 0.04 * true_h, (hull.height_mm, true_h)
    pelvis = np.asarray(joint_positions(scene.body, scene.pose))[0]
    assert np.linalg.norm(hull.root[:2] - pelvis[:2]) < 40.0
    assert abs(hull.root[2] - pelvis[2]) < 80.0
    # the facing (up to sign) is the model's forward turned by the heading
    fwd = np.array([np.cos(np.deg2rad(30.0)), np.sin(np.deg2rad(30.0)), 0.0])
    assert abs(hull.facing @ fwd) > 0.9


def test_visual_hull_rejects_disjoint_silhouettes(scene):
    masks = np.zeros_like(scene.masks)
    masks[:, :10, :10] = 255  # a corner blob in every view: no common volume
    with pytest.raises(ValueError, match="visual hull"):
        init.visual_hull(scene.seq, masks=masks)


def test_hypotheses_cover_both_facings(scene):
    hull = init.visual_hull(scene.seq, masks=scene.masks)
    names, poses = init.hypotheses(hull, scene.dims, scene.seq.up, 4, leg_phases=True)
    assert len(names) == len(poses) == 8 and len(set(names)) == 8
    g = np.rad2deg(poses[:, DOF_INDEX["gamma1"]])
    d = np.abs((g[::2, None] - g[None, ::2] + 180.0) % 360.0 - 180.0)
    assert np.allclose(np.sort(d[0]), [0.0, 90.0, 90.0, 180.0], atol=1e-3)
    lim = init.global_limits()
    assert np.all(poses >= lim[:, 0]) and np.all(poses <= lim[:, 1])


def test_cli_track_without_ground_truth_self_initialises(example_path, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(init, "DEFAULT_CONFIG", SMALL)
    seq = tmp_path / "walk2"
    meta = yaml.safe_load((example_path / "sequence.yaml").read_text())
    meta["frames"] = 2
    seq.mkdir()
    (seq / "sequence.yaml").write_text(yaml.safe_dump(meta))
    shutil.copy(example_path / "calibration.yaml", seq / "calibration.yaml")
    shutil.copytree(example_path / "backgrounds", seq / "backgrounds")
    for cam in meta["cameras"]:
        (seq / "images" / cam).mkdir(parents=True)
        for f in range(2):
            shutil.copy(example_path / "images" / cam / f"{f:06d}.png", seq / "images" / cam / f"{f:06d}.png")
    (tmp_path / "tiny.yaml").write_text("tracker: {n_particles: 4, method: hpso}\n")
    out = tmp_path / "run"
    rc = main(["track", str(seq), "--out", str(out), "--trials", "1", "--config", str(tmp_path / "tiny.yaml")])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "Self-initialised frame 0" in text and "hull height" in text
    assert "not kept" in text and "nan" not in text  # a hypothesis dropped after the first pass is said so
    summary = json.loads((out / "summary.json").read_text())
    assert summary["initialisation"]["chosen"] in {h["name"] for h in summary["initialisation"]["hypotheses"]}
    assert "self-initialised" in summary["initial_pose"]
    # (how close the search comes to the truth is measured in experiments, not here: at this test's tiny
    # search, 12 particles and 2 headings, it is far off)
    dims = BodyDims.from_yaml(out / "body.yaml")
    assert dims.height == pytest.approx(summary["initialisation"]["hull_height_mm"], rel=0.01)
    assert summary["initialisation"]["evaluations"] > 0
    # --keypoints with ground truth is a tracking cue too: a folder without keypoint files is refused, named,
    # before anything is computed; so is a missing folder
    line = main(["track", str(example_path), "--out", str(tmp_path / "o2"), "--keypoints", str(tmp_path)])
    err = capsys.readouterr().err
    assert line != 0 and "no OpenPose JSON" in err and str(tmp_path) in err
    assert not (tmp_path / "o2" / "summary.json").exists()
    rc = main(["track", str(seq), "--out", str(tmp_path / "o3"), "--keypoints", str(tmp_path / "nope")])
    assert rc != 0 and "nope" in capsys.readouterr().err
    assert not (tmp_path / "o3" / "summary.json").exists()


def test_the_lengths_window_stays_within_the_frames_the_user_tracks(example_path, tmp_path, monkeypatch):
    """`track SEQ --frames 0:4` self-initialises with a window of at most the 3 frames it tracks (the config's
    10 would track frames the run never reads, 31 times over); a run as long as the window keeps it."""
    seen = []

    class Stop(Exception):
        pass

    def fake(seq, frame, *, config, **kw):  # the config the command line hands over, then stop
        seen.append((frame, config.window))
        raise Stop
        # (the command line turns any exception into a one-line error and a non-zero exit)

    monkeypatch.setattr(init, "initialise", fake)
    seq = tmp_path / "nogt"
    shutil.copytree(example_path, seq, ignore=shutil.ignore_patterns("ground_truth"))
    for frames, want in (("0:4", 3), ("2:5", 2), ("0:29", 10)):
        rc = main(["track", str(seq), "--out", str(tmp_path / f"run{frames[0]}{frames[-1]}"), "--frames", frames])
        assert rc != 0 and seen[-1] == (int(frames.split(":")[0]), want)


def test_keypoint_seed_from_openpose_files(scene, tmp_path):
    """2D keypoints (BODY_25, one JSON per camera, a second 'person' of noise in each view) triangulate into a
    start pose near the true one."""
    import jax.numpy as jnp

    from apsojax.cameras import project

    joints = np.asarray(joint_positions(scene.body, scene.pose))
    uv = np.asarray(project(scene.cams, jnp.asarray(joints))[0])  # (C, 15, 2)
    # DATASET.md joints -> BODY_25 indices
    body25 = {1: 1, 3: 5, 4: 6, 5: 7, 6: 2, 7: 3, 8: 4, 9: 12, 10: 13, 11: 14, 12: 9, 13: 10, 14: 11}
    rng = np.random.default_rng(0)
    names = tuple(scene.cams.names)
    for c, cam in enumerate(names):
        k = np.zeros((25, 3))
        for j, b in body25.items():
            k[b] = (*uv[c, j], 0.9)
        k[8] = (*(0.5 * (uv[c, 9] + uv[c, 12])), 0.9)
        other = np.concatenate([rng.uniform(0, 200, (25, 2)), np.full((25, 1), 0.8)], 1)
        (tmp_path / cam).mkdir()
        people = [{"pose_keypoints_2d": other.ravel().tolist()}, {"pose_keypoints_2d": k.ravel().tolist()}]
        (tmp_path / cam / "f.0000.json").write_text(json.dumps({"people": people}))
    seq = SimpleNamespace(cameras=scene.cams, camera_names=names, up=scene.seq.up)
    pose = init.keypoint_seed(seq, tmp_path, 0, scene.dims)
    est = np.asarray(joint_positions(scene.body, pose))
    assert np.linalg.norm(est - joints, axis=1).mean() < 30.0
    with pytest.raises(ValueError, match="no OpenPose JSON"):
        init.read_openpose(tmp_path, names, frame=3)
    # keypoints detected on the source videos of an `apsojax import --scale 0.5`: twice the sequence's pixels
    W, H = (int(v) for v in scene.cams.image_size)
    kp2 = tmp_path / "full"
    for cam in names:
        people = json.loads((tmp_path / cam / "f.0000.json").read_text())["people"]
        for p in people:
            a = np.asarray(p["pose_keypoints_2d"]).reshape(25, 3)
            a[:, :2] = (a[:, :2] + 0.5) * 2.0 - 0.5
            p["pose_keypoints_2d"] = a.ravel().tolist()
        (kp2 / cam).mkdir(parents=True)
        (kp2 / cam / "f.0000.json").write_text(json.dumps({"people": people}))
    imported = tmp_path / "seq"
    (imported / "capture").mkdir(parents=True)
    rows = [{"camera": cam, "source_size": [2 * W, 2 * H], "size": [2 * W, 2 * H]} for cam in names]
    (imported / "capture" / "report.yaml").write_text(yaml.safe_dump({"scale": 0.5, "cameras": rows}))
    seq2 = SimpleNamespace(cameras=scene.cams, camera_names=names, up=scene.seq.up, path=imported)
    est2 = np.asarray(joint_positions(scene.body, init.keypoint_seed(seq2, kp2, 0, scene.dims)))
    np.testing.assert_allclose(est2, est, atol=1.0)
    raw = init.keypoint_seed(SimpleNamespace(**{**vars(seq2), "path": tmp_path}), kp2, 0, scene.dims)  # no report
    assert raw is None or np.linalg.norm(np.asarray(joint_positions(scene.body, raw)) - joints, axis=1).mean() > 200


def test_calibrate_lengths_recovers_a_known_scaling(scene):
    """A body with 12% longer legs and 10% shorter upper arms, rendered in the scene's pose: the length
    calibration from the unscaled body at the same joint angles (its lower foot on the true one's height) finds
    the leg factor and brings the joints closer."""
    import jax
    import jax.numpy as jnp

    from apsojax.calibrate import calibrate_lengths, with_lengths
    from apsojax.observe import device_observations, observe_images

    true = with_lengths(scene.dims, {"legs": 1.12, "upper_arm": 0.9})
    body_t = Body.create(true)
    pose_t = scene.pose.copy()
    masks = render_silhouettes(body_t, scene.cams, pose_t, supersample=2)
    obs = device_observations(observe_images(masks, masks=masks), scene.cams)
    low = lambda body, p: np.asarray(joint_positions(body, p))[[11, 14], 2].min()  # noqa: E731
    start = pose_t.copy()
    start[2] += low(body_t, pose_t) - low(scene.body, pose_t)
    obs1 = jax.tree.map(lambda a: a[None], obs)
    cal = calibrate_lengths(scene.dims, scene.cams, obs1, jnp.asarray(start)[None], particles=12, iterations=15)
    assert abs(cal.scales["legs"] - 1.12) < 0.05, cal.scales
    assert cal.fitness_after < cal.fitness_before
    truth = np.asarray(joint_positions(body_t, pose_t))
    err = lambda d, p: np.linalg.norm(np.asarray(joint_positions(Body.create(d), p)) - truth, axis=1).mean()  # noqa: E731
    assert err(cal.dims, cal.poses[0]) < 0.5 * err(scene.dims, start)
    # the lower ankle stayed where it was
    assert abs(low(Body.create(cal.dims), cal.poses[0]) - low(scene.body, start)) < 1.0


def test_dims_from_height_proportions():
    cmu, winter = init.dims_from_height(1600.0), init.dims_from_height(1600.0, "winter")
    assert cmu.height == pytest.approx(1600.0) and winter.height == pytest.approx(1600.0)
    assert cmu.lengths["thigh"] == pytest.approx(init.PROPORTIONS["cmu"]["thigh"] * 1600.0)
    assert cmu.lengths["torso"] < winter.lengths["torso"]  # the CMU skeleton's hip joints sit higher
    with pytest.raises(ValueError, match="proportions"):
        init.dims_from_height(1600.0, "nope")


def test_match_stature_makes_the_posed_body_as_tall(scene):
    up = np.array([0.0, 0.0, 1.0])
    h0 = init.posed_extent(scene.dims, scene.pose, up)
    hull = init.visual_hull(scene.seq, masks=scene.masks, voxel_mm=20.0)
    assert abs(hull.height_mm - h0) < 0.04 * h0  # the hull measures what posed_extent computes
    dims, pose, f = init.match_stature(scene.dims, scene.pose, 1.06 * h0, up)
    assert f == pytest.approx(1.06, rel=1e-6)
    assert init.posed_extent(dims, pose, up) == pytest.approx(1.06 * h0, rel=1e-3)
    ankle = lambda d, p: np.asarray(joint_positions(Body.create(d), p))[[11, 14], 2].min()  # noqa: E731
    assert ankle(dims, pose) == pytest.approx(ankle(scene.dims, scene.pose), abs=0.5)
    assert dims.lengths["thigh"] == pytest.approx(1.06 * scene.dims.lengths["thigh"])
    assert init.match_stature(scene.dims, scene.pose, 3.0 * h0, up)[2] == pytest.approx(1.15)  # clipped


def test_variants_change_one_part_each_within_the_limits():
    pose = _pose((0.0, 0.0, 950.0), 10.0)
    pose[DOF_INDEX["beta10"]], pose[DOF_INDEX["beta11"]] = np.deg2rad([-30.0, 40.0])
    pose[DOF_INDEX["gamma2"]] = np.deg2rad(40.0)
    pose[DOF_INDEX["gamma10"]], pose[DOF_INDEX["gamma12"]] = np.deg2rad([10.0, -30.0])
    pose[DOF_INDEX["alpha3"]] = np.deg2rad(20.0)
    names, P = init.variants(pose)
    assert len(names) == len(P) and len(set(names)) == len(names)
    np.testing.assert_array_equal(P[0], pose)  # the start itself comes first
    lim = init.global_limits()
    assert np.all(P[:, 3:] >= lim[3:, 0] - 1e-6) and np.all(P[:, 3:] <= lim[3:, 1] + 1e-6)
    for name, p in zip(names[1:], P[1:]):
        changed = {k for k, i in DOF_INDEX.items() if abs(p[i] - pose[i]) > 1e-6}
        assert changed and not changed & {"rx", "ry", "rz"}, name
        part = next(k for k in ("torso", "left", "right", "heading", "zeroed", "clavicles", "legs") if k in name)
        allowed = {"torso": {"gamma2"}, "left": {"gamma4", "beta5"}, "right": {"gamma7", "beta8"},
                   "heading": {"gamma1", "gamma10", "gamma12"}, "zeroed": {"gamma10", "gamma12"},
                   "clavicles": {"alpha3", "beta3", "alpha6", "beta6"}}.get(part)  # fmt: skip
        assert allowed is None or changed <= allowed, (name, changed)
    legs = P[names.index("legs swapped")]
    for a, b, mirror in (("beta12", "beta10", 1), ("beta13", "beta11", 1), ("alpha12", "alpha10", -1)):
        assert legs[DOF_INDEX[a]] == pytest.approx(mirror * pose[DOF_INDEX[b]])
    twisted = P[[i for i, n in enumerate(names) if n.startswith("torso")]][:, DOF_INDEX["gamma2"]]
    assert np.all(np.abs(twisted - pose[DOF_INDEX["gamma2"]]) > np.deg2rad(15.0))  # clipped at 60° on one side


def test_calibrate_lengths_over_a_window_of_frames(scene):
    """Three frames of a leg and arm swing, rendered with 10% longer legs and a 12% shorter torso: fitted at
    all three poses at once from the unscaled body, the legs' factor and the trunk's length come out near the
    truth."""
    import jax
    import jax.numpy as jnp

    from apsojax.calibrate import calibrate_lengths, with_lengths
    from apsojax.observe import device_observations, observe_images

    true = with_lengths(scene.dims, {"legs": 1.1, "torso": 0.88})
    body_t = Body.create(true)
    low = lambda body, p: np.asarray(joint_positions(body, p))[[11, 14], 2].min()  # noqa: E731
    poses, starts, obs = [], [], []
    for k, swing in enumerate((-25.0, 0.0, 25.0)):
        p = scene.pose.copy()
        p[DOF_INDEX["beta10"]], p[DOF_INDEX["beta12"]] = np.deg2rad([swing, -swing])
        p[DOF_INDEX["beta4"]] = np.deg2rad(-swing)
        p[DOF_INDEX["gamma1"]] += np.deg2rad(20.0 * k)
        masks = render_silhouettes(body_t, scene.cams, p, supersample=2)
        obs.append(device_observations(observe_images(masks, masks=masks), scene.cams))
        s = p.copy()
        s[2] += low(body_t, p) - low(scene.body, p)
        poses.append(p)
        starts.append(s)
    obsw = jax.tree.map(lambda *a: jnp.stack(a), *obs)
    cal = calibrate_lengths(scene.dims, scene.cams, obsw, jnp.asarray(np.stack(starts)), particles=12, iterations=15)
    assert abs(cal.scales["legs"] - 1.1) < 0.05, cal.scales
    # the silhouettes fix the trunk's total (torso + neck and head), less how it splits between the two
    trunk = lambda d: d.lengths["torso"] + d.lengths["neck_head"]  # noqa: E731
    assert abs(trunk(cal.dims) / trunk(true) - 1.0) < 0.04, cal.scales
    assert abs(trunk(cal.dims) - trunk(true)) < abs(trunk(scene.dims) - trunk(true)), cal.scales
    assert cal.poses.shape == (3, 31) and cal.fitness_after < cal.fitness_before
