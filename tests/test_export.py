"""Results out (apsojax.export, `apsojax export`): TRC, BVH and CSV round trips, the CLI on a small run folder,
and its refusals.

The run folders here are written with `apsojax.results.RunWriter` from poses and their forward kinematics (no
tracking): random poses inside the joint limits (every DOF over its whole range, gimbal-locked frames among
them) and, for the BVH read back by `apsojax.mocap`, the IK fits of the bundled example's ground truth (the
session fixture the tracking tests share).
"""

from __future__ import annotations

import csv
import itertools
import json
import re

import numpy as np
import pytest
import yaml

from apsojax import export as ex
from apsojax.body import DOF_INDEX, DOF_NAMES, Body, BodyDims, batch_joint_positions, default_limits
from apsojax.cli import main
from apsojax.joints import JOINT_NAMES
from apsojax.mocap import joints15, load_bvh


def _poses(rng, n: int) -> np.ndarray:
    """Random poses inside the limits, a few metres around the origin; frame 0 the zero pose, frame 1 with the
    root, a shoulder and a hip at the gimbal lock of their channel order (middle angle ±90°)."""
    lim = default_limits()
    p = rng.uniform(lim[:, 0], lim[:, 1], (n, 31))
    p[:, :3] = rng.uniform(-3000.0, 3000.0, (n, 3))
    p[0, 3:] = 0.0
    p[1, DOF_INDEX["beta1"]] = np.pi / 2
    p[1, DOF_INDEX["beta4"]] = -np.pi / 2
    p[1, DOF_INDEX["beta12"]] = -np.pi / 2
    return p.astype(np.float32)


def _rows(path) -> list[dict[str, str]]:
    return list(csv.DictReader(path.read_text().splitlines()))


def _fk(dims: BodyDims, up, poses) -> np.ndarray:
    """The model's 15 joints (float32 FK, as the tracker computes them), in batches of 16 poses: one compile."""
    p = np.zeros((-(-len(poses) // 16) * 16, 31), np.float32)
    p[: len(poses)] = poses
    return np.asarray(batch_joint_positions(Body.create(dims, up=up), p), np.float64)[: len(poses)]


# ----------------------------------------------------------------------------------------------- rotations


@pytest.mark.parametrize("order", list(itertools.permutations(range(3))))
def test_euler_angles_recompose_every_rotation_gimbal_lock_included(order):
    rng = np.random.default_rng(1)
    a = rng.uniform(-np.pi, np.pi, (500, 3))
    a[:, 1] /= 2
    locked = a.copy()
    locked[:, 1] = np.pi / 2 * rng.choice([-1.0, 1.0], 500) + rng.normal(0.0, 1e-11, 500)
    for angles in (a, locked):
        R = ex.euler_matrix(angles, order)
        back = ex.euler_angles(R, order)
        assert np.abs(ex.euler_matrix(back, order) - R).max() < 1e-8
        assert np.all(np.abs(back[:, 1]) <= np.pi / 2 + 1e-12)
    # away from the lock the angles themselves come back
    assert np.allclose(ex.euler_angles(ex.euler_matrix(a, order), order), a, atol=1e-9)


# ----------------------------------------------------------------------------------------------------- BVH


@pytest.mark.parametrize(
    "up, axes, units",
    [((0.0, 0.0, 1.0), "yup", "mm"), ((0.0, -1.0, 0.0), "yup", "m"), ((0.3, -0.2, 0.9), "world", "cm")],
)
def test_bvh_round_trip_of_random_poses(tmp_path, example_path, up, axes, units):
    """write_bvh -> apsojax.mocap -> the model's 15 joints, to float32 rounding, for any up, axes and unit."""
    rng = np.random.default_rng(2)
    dims = BodyDims.from_joints(np.load(example_path / "ground_truth" / "joints.npy")[0])
    poses = _poses(rng, 12)
    f = tmp_path / "m.bvh"
    ex.write_bvh(f, poses, dims, 25.0, up=up, axes=axes, units=units)
    back = ex.bvh_joints(f, up=up, axes=axes, units=units)
    assert np.linalg.norm(back - _fk(dims, up, poses), axis=-1).max() < 0.01  # mm
    bvh = load_bvh(f)
    assert bvh.fps == 25.0 and bvh.n_frames == 12
    assert len(bvh.channels[0]) == 6 and all(len(c) == 3 for c in bvh.channels[1:])
    assert all(sorted(c[-3:]) == ["Xrotation", "Yrotation", "Zrotation"] for c in bvh.channels)
    # Blender's importer reads a joint's OFFSET two lines below its JOINT line and CHANNELS on the next; an End
    # Site's OFFSET two lines below; "Frames:" as 2 words and "Frame Time:" as 3
    lines = [line.split() for line in f.read_text().splitlines()]
    for i, words in enumerate(lines):
        if words[0] in ("ROOT", "JOINT"):
            assert lines[i + 1] == ["{"] and lines[i + 2][0] == "OFFSET" and lines[i + 3][0] == "CHANNELS"
        if words[:2] == ["End", "Site"]:
            assert lines[i + 1] == ["{"] and lines[i + 2][0] == "OFFSET" and lines[i + 3] == ["}"]
    m = lines.index(["MOTION"])
    assert lines[m + 1] == ["Frames:", "12"] and lines[m + 2][:2] == ["Frame", "Time:"] and len(lines[m + 2]) == 3


def test_bvh_channels_are_the_models_angles_for_y_up(tmp_path):
    """For up = +z and Y-up axes the channels are the model's DOFs in degrees (β's sign turned, y -> −Z): the root
    Y Z X = (γ¹, −β¹, α¹), the hinges Z first, the torso X Z Y = (0, −β², γ²); the rest pose is the zero pose."""
    rng = np.random.default_rng(3)
    poses = _poses(rng, 6)[2:]
    poses[:, DOF_INDEX["gamma1"]] = rng.uniform(-3.0, 3.0, len(poses))  # one turn: no unwrapping needed
    skeleton, motion = ex.bvh_motion(poses, BodyDims())
    col = {jt.name: 3 + 3 * i for i, jt in enumerate(skeleton)}
    order = {jt.name: "".join("XYZ"[a] for a in jt.order) for jt in skeleton}
    deg = np.degrees(poses.astype(np.float64))
    d = lambda name: deg[:, DOF_INDEX[name]]  # noqa: E731
    assert order["Hips"] == "YZX" and order["LeftLeg"] == "ZXY" and order["Spine"] == "XZY"
    assert np.allclose(motion[:, col["Hips"] : col["Hips"] + 3], np.stack([d("gamma1"), -d("beta1"), d("alpha1")], 1))
    assert np.allclose(motion[:, col["LeftLeg"]], -d("beta11")) and np.allclose(
        motion[:, col["RightForeArm"]], -d("beta8")
    )
    spine = motion[:, col["Spine"] : col["Spine"] + 3]
    assert np.allclose(spine, np.stack([0 * d("beta2"), -d("beta2"), d("gamma2")], 1), atol=1e-6)
    assert np.allclose(motion[:, :3], poses[:, [0, 2, 1]] * [1, 1, -1], atol=1e-3)  # X = x, Y = z, Z = −y
    # all channels zero: the skeleton in the model's zero pose
    zero = np.zeros((1, 31), np.float32)
    f = tmp_path / "rest.bvh"
    ex.write_bvh(f, zero, BodyDims(), 30.0)
    bvh = load_bvh(f)
    bvh.motion[:] = 0.0
    assert np.linalg.norm(joints15(bvh, scale_mm=1.0) - _fk(BodyDims(), (0, 0, 1), zero), axis=-1).max() < 1e-3


def test_bvh_channels_are_continuous_over_frames(tmp_path):
    """A subject turning twice round while raising the left arm forward past the horizontal (β⁴ from 0 to −150°,
    beyond the ±90° of the middle channel) and twisting it: no channel jumps, and the joints are still exact."""
    n = 16
    poses = np.zeros((n, 31), np.float32)
    poses[:, :3] = [0.0, 0.0, 900.0]
    poses[:, DOF_INDEX["gamma1"]] = np.linspace(0.0, 4 * np.pi, n)
    poses[:, DOF_INDEX["beta4"]] = np.linspace(0.0, -2.6, n)
    poses[:, DOF_INDEX["gamma4"]] = np.linspace(-0.5, 0.5, n)
    poses[:, DOF_INDEX["alpha4"]] = 0.3
    skeleton, motion = ex.bvh_motion(poses, BodyDims())
    assert np.abs(np.diff(motion[:, 3:], axis=0)).max() < 60.0  # degrees per frame: the steps are 48° and 10°
    assert motion[-1, 3] == pytest.approx(720.0, abs=1e-3)  # the heading runs on past ±180°
    arm = 3 + 3 * [jt.name for jt in skeleton].index("LeftArm")
    assert motion[-1, arm + 1] == pytest.approx(np.degrees(2.6), abs=1e-3)  # −β⁴, past 90°
    f = tmp_path / "turn.bvh"
    ex.write_bvh(f, poses, BodyDims(), 30.0)
    assert np.linalg.norm(ex.bvh_joints(f) - _fk(BodyDims(), (0, 0, 1), poses), axis=-1).max() < 0.01


# ----------------------------------------------------------------------------------------------------- TRC


def test_trc_round_trip_header_units_and_y_up(tmp_path):
    rng = np.random.default_rng(4)
    up = (0.0, -1.0, 0.0)
    joints = _fk(BodyDims(), up, _poses(rng, 7))
    frames = np.arange(5, 12)
    W = ex.axes_rotation(up, "yup")
    f = tmp_path / "m.trc"
    ex.write_trc(f, joints, 60.0, frames=frames, units="m", rotation=W, orig_frames=100)
    t = ex.read_trc(f)
    assert t.names == JOINT_NAMES and t.units == "m" and t.rate == 60.0
    assert t.meta == {
        "DataRate": "60",
        "CameraRate": "60",
        "NumFrames": "7",
        "NumMarkers": "15",
        "Units": "m",
        "OrigDataRate": "60",
        "OrigDataStartFrame": "6",
        "OrigNumFrames": "100",
    }
    assert np.array_equal(t.frame_numbers, np.arange(1, 8)) and np.allclose(t.times, frames / 60.0, atol=1e-6)
    assert np.abs(t.markers * 1000.0 @ W - joints).max() < 1e-3  # mm (6 decimals of a metre)
    # Y is the world's up: every frame's head is higher than its pelvis by the torso and neck
    up_world = (joints[:, 2] - joints[:, 0]) @ np.array(up)
    assert np.allclose(t.markers[:, 2, 1] - t.markers[:, 0, 1], up_world / 1000.0, atol=1e-5)
    lines = f.read_text().splitlines()
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tm.trc"
    assert lines[3].startswith("Frame#\tTime\tpelvis\t\t\tthorax\t\t\thead") and lines[4].startswith(
        "\t\tX1\tY1\tZ1\tX2"
    )
    assert lines[5] == "" and len(lines) == 6 + 7


def test_trc_and_csv_refuse_non_finite_values(tmp_path):
    j = np.zeros((2, 15, 3))
    j[1, 3, 0] = np.nan
    with pytest.raises(ex.ExportError, match="non-finite value .* at frame 1"):
        ex.write_trc(tmp_path / "a.trc", j, 30.0)
    with pytest.raises(ex.ExportError, match="non-finite"):
        ex.write_csv(tmp_path / "a.csv", j, 30.0)
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------------------------------- CSV


def test_csv_round_trip_of_two_trials_with_the_dofs(tmp_path):
    rng = np.random.default_rng(5)
    poses = np.stack([_poses(rng, 4), _poses(rng, 4)])
    joints = np.stack([_fk(BodyDims(), (0, 0, 1), p) for p in poses]).astype(np.float32)
    f = tmp_path / "m.csv"
    ex.write_csv(f, joints, 30.0, frames=np.arange(3, 7), poses=poses, trials=[2, 5])
    rows = _rows(f)
    cols = ["trial", "frame", "time", *(f"{n}_{a}" for n in JOINT_NAMES for a in "xyz"), *DOF_NAMES]
    assert list(rows[0]) == cols and len(rows) == 8
    assert [int(r["trial"]) for r in rows] == [2] * 4 + [5] * 4 and [int(r["frame"]) for r in rows[:4]] == [3, 4, 5, 6]
    assert float(rows[1]["time"]) == pytest.approx(4 / 30.0, abs=1e-6)
    back_j = np.array([[float(r[c]) for c in cols[3:48]] for r in rows], np.float32).reshape(2, 4, 15, 3)
    back_p = np.array([[float(r[c]) for c in DOF_NAMES] for r in rows], np.float32).reshape(2, 4, 31)
    assert np.array_equal(back_j, joints) and np.array_equal(back_p, poses)  # float32 exactly


# ------------------------------------------------------------------------------------------------ run folders


def _record(poses: np.ndarray, joints: np.ndarray, fitness: np.ndarray):
    """A FrameRecord of numpy arrays for one frame (leading trial axis)."""
    from apsojax.track import FrameRecord

    t = len(poses)
    other = {
        "quality": np.full((t, 12), 1.5, np.float32),
        "evaluations": np.full((t,), 100, np.int32),
        "views": np.ones((t, 4), bool),
        "lost": np.zeros((t,), bool),
        "recovered": np.zeros((t,), bool),
        "fitness_z": np.zeros((t,), np.float32),
        "memory": np.zeros((t, 8), np.float32),
    }
    fields = {"pose": poses, "joints": joints, "fitness": fitness.astype(np.float32), **other}
    return FrameRecord(*(fields.get(k, np.zeros((t, 12), np.int32)) for k in FrameRecord._fields))


def _write_run(path, poses, dims, up, *, seq=None, record_fps=True, fitness=None, name="walk"):
    """A run folder of ``poses`` (trials, frames, 31) as `apsojax track` writes it (frames 1.. of a sequence)."""
    from apsojax.results import RunWriter

    t, n = poses.shape[:2]
    joints = np.stack([_fk(dims, up, p) for p in poses]).astype(np.float32)
    fitness = np.zeros((t, n)) if fitness is None else fitness
    sequence = {"name": name, "path": str(seq or path / "nowhere"), "frames": n + 1, "ground_truth": False}
    if record_fps:
        sequence.update(fps=30.0, up=[float(v) for v in up])
    with RunWriter(path, n, meta={"sequence": sequence, "trials": t}, body=dims, summary_every=0.0) as w:
        for f in range(n):
            w.append(f + 1, _record(poses[:, f], joints[:, f], fitness[:, f]), 0.1)
    return joints


@pytest.fixture
def run(tmp_path):
    """A run of 2 trials × 5 frames; trial 1 has the lower mean fitness (the better one)."""
    rng = np.random.default_rng(6)
    poses = np.stack([_poses(rng, 5), _poses(rng, 5)])
    fitness = np.array([[0.4, 0.5, 0.6, 0.5, 0.5], [0.6, 0.3, 0.4, 0.4, 0.3]])
    joints = _write_run(tmp_path / "run", poses, BodyDims(), (0.0, 0.0, 1.0), fitness=fitness)
    return tmp_path / "run", poses, joints


def test_cli_exports_every_format_of_the_best_trial(run, capsys):
    path, poses, joints = run
    for fmt in ("trc", "bvh", "csv"):
        assert main(["export", str(path), "--format", fmt]) == 0, capsys.readouterr().err
        out = capsys.readouterr().out
        assert "trial 1 (the lowest mean fitness)" in out and "5 frames at 30 fps from summary.json" in out
        assert (path / "export" / f"walk_trial1.{fmt}").is_file()
    t = ex.read_trc(path / "export" / "walk_trial1.trc")
    assert t.units == "mm" and np.abs(t.markers @ ex.axes_rotation((0, 0, 1)) - joints[1]).max() < 1e-3
    assert np.allclose(t.times, np.arange(1, 6) / 30.0, atol=1e-6)  # sequence frames 1..5
    bvh_back = joints15(load_bvh(path / "export" / "walk_trial1.bvh"), scale_mm=1.0)  # CMU axes = Y up, up z
    assert np.linalg.norm(bvh_back - joints[1], axis=-1).max() < 0.01
    rows = _rows(path / "export" / "walk_trial1.csv")
    assert {r["trial"] for r in rows} == {"1"} and float(rows[0]["beta11"]) == pytest.approx(poses[1, 0, 26])
    # --trial all (CSV), --trial K, --out elsewhere, --units / --axes
    assert main(["export", str(path), "--format", "csv", "--trial", "all"]) == 0
    assert [r["trial"] for r in _rows(path / "export" / "walk_all.csv")] == ["0"] * 5 + ["1"] * 5
    out = path.parent / "elsewhere" / "t0.trc"
    assert main(["export", str(path), "--format", "trc", "--trial", "0", "--out", str(out), "--units", "m"]) == 0
    assert np.abs(ex.read_trc(out).markers * 1000 @ ex.axes_rotation((0, 0, 1)) - joints[0]).max() < 1e-3
    w = path.parent / "w.bvh"
    assert main(["export", str(path), "--format", "bvh", "--trial", "0", "--out", str(w), "--axes", "world"]) == 0
    assert np.linalg.norm(ex.bvh_joints(w, axes="world") - joints[0], axis=-1).max() < 0.01
    # an existing file is replaced only with --overwrite
    before = out.read_bytes()
    assert main(["export", str(path), "--format", "trc", "--trial", "1", "--out", str(out)]) == 2
    assert "exists; add --overwrite" in capsys.readouterr().err and out.read_bytes() == before
    assert main(["export", str(path), "--format", "trc", "--trial", "1", "--out", str(out), "--overwrite"]) == 0
    assert out.read_bytes() != before


def test_bvh_of_ik_fits_of_the_example_reads_back_to_1mm(tmp_path, example_gt_poses, example_tracker, capsys):
    """The acceptance test: real poses (IK of the example's ground truth, with the tracker's body) through a run
    folder and `apsojax export --format bvh`; `apsojax.mocap` reads back the run's joints.npy to < 1 mm."""
    from apsojax.results import read_run

    poses = np.asarray(example_gt_poses, np.float32)[None, ::3]  # 10 frames of the walk
    _write_run(tmp_path / "run", poses, example_tracker.dims, (0.0, 0.0, 1.0))
    assert main(["export", str(tmp_path / "run"), "--format", "bvh"]) == 0, capsys.readouterr().err
    truth = read_run(tmp_path / "run").result.joints[0]
    back = joints15(load_bvh(tmp_path / "run" / "export" / "walk_trial0.bvh"), scale_mm=1.0)
    err = np.linalg.norm(back - truth, axis=-1)
    print(f"BVH round trip of {len(err)} IK-fitted example frames: max {err.max():.4f} mm, mean {err.mean():.4f} mm")
    assert err.max() < 1.0, err.max()
    assert np.linalg.norm(truth[-1, 0] - truth[0, 0]) > 500  # the subject walks: not one pose repeated
    assert np.ptp(poses[0, :, DOF_INDEX["beta11"]]) > 0.3  # and bends the knee


def test_fps_and_up_from_the_sequence_yaml_or_the_flags(tmp_path, capsys):
    """A run from before fps and up were recorded: its sequence.yaml says them; with that gone, --fps / --up."""
    seq = tmp_path / "S"
    seq.mkdir()
    meta = {"name": "s", "fps": 50.0, "frames": 4, "cameras": ["c0"], "up": [0.0, 1.0, 0.0]}
    (seq / "sequence.yaml").write_text(yaml.safe_dump(meta))
    poses = _poses(np.random.default_rng(7), 3)[None]
    joints = _write_run(tmp_path / "run", poses, BodyDims(), (0.0, 1.0, 0.0), seq=seq, record_fps=False)
    assert main(["export", str(tmp_path / "run"), "--format", "trc"]) == 0
    assert "at 50 fps from sequence.yaml" in capsys.readouterr().out
    t = ex.read_trc(tmp_path / "run" / "export" / "walk_trial0.trc")
    assert t.rate == 50.0 and np.abs(t.markers @ ex.axes_rotation((0, 1, 0)) - joints[0]).max() < 1e-3
    (seq / "sequence.yaml").unlink()
    rc = main(["export", str(tmp_path / "run"), "--format", "bvh"])
    assert rc == 1 and "records no valid frame rate" in capsys.readouterr().err
    argv = ["export", str(tmp_path / "run"), "--format", "bvh", "--fps", "25", "--up", "0", "1", "0"]
    assert main(argv) == 0
    back = ex.bvh_joints(tmp_path / "run" / "export" / "walk_trial0.bvh", up=(0, 1, 0))
    assert np.linalg.norm(back - joints[0], axis=-1).max() < 0.01


def _error(capsys, rc: int, code: int) -> str:
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc == code and len(lines) == 1 and lines[0].startswith("apsojax: error: "), err
    return lines[0]


def _snapshot(root):
    return {str(p): p.read_bytes() if p.is_file() else None for p in sorted(root.rglob("*"))}


def _argv(*extra):
    return lambda r: ["export", str(r), *extra]


REFUSALS = [
    ("not-a-run", lambda r: ["export", str(r.parent), "--format", "trc"], 1, r"not a run folder .*no summary\.json"),
    ("missing", lambda r: ["export", str(r / "nope"), "--format", "trc"], 1, r"nope: run folder not found"),
    ("nothing-written", _argv("--format", "trc"), 1, r"run: the run has no frames written yet"),
    ("trial-out-of-range", _argv("--format", "trc", "--trial", "2"), 1, r"--trial 2: out of range; .*holds 2 trial"),
    ("trial-negative", _argv("--format", "trc", "--trial", "-1"), 2, r"--trial: must be 'all' or an integer >= 0"),
    ("format", _argv("--format", "c3d"), 2, r"argument --format: invalid choice: 'c3d'"),
    ("trial-all-bvh", _argv("--format", "bvh", "--trial", "all"), 2, r"--trial all: only for --format csv"),
    ("units-csv", _argv("--format", "csv", "--units", "m"), 2, r"--units and --axes: for trc and bvh"),
    (
        "out-in-run",
        lambda r: ["export", str(r), "--format", "trc", "--out", str(r / "joints.npy")],
        2,
        r"inside the run",
    ),
    (
        "out-is-export",
        lambda r: ["export", str(r), "--format", "trc", "--out", str(r / "export")],
        2,
        r"inside the run",
    ),
    (
        "out-exists",
        lambda r: ["export", str(r), "--format", "trc", "--out", str(r.parent / "x.trc")],
        2,
        r"exists; add",
    ),
    ("nan", _argv("--format", "csv", "--trial", "0"), 1, r"run/poses\.npy: trial 0 has non-finite .* sequence frame 3"),
    ("no-body", _argv("--format", "bvh"), 1, r"run/body\.yaml: missing; a BVH needs"),
    ("up-zero", _argv("--format", "bvh", "--up", "0", "0", "0"), 1, r"--up 0\.0 0\.0 0\.0: must be a finite, non-zero"),
]


@pytest.mark.parametrize("case, argv, code, message", REFUSALS, ids=[c[0] for c in REFUSALS])
def test_cli_refusals_are_one_line_and_write_nothing(run, capsys, case, argv, code, message):
    path = run[0]
    if case == "nothing-written":
        info = json.loads((path / "summary.json").read_text())
        (path / "summary.json").write_text(json.dumps({**info, "frames_written": 0}))
    if case == "out-exists":
        (path.parent / "x.trc").write_text("mine")
    if case == "nan":
        p = np.load(path / "poses.npy")
        p[0, 2, 5] = np.nan
        np.save(path / "poses.npy", p)
    if case == "no-body":
        (path / "body.yaml").unlink()
    before = _snapshot(path.parent)
    line = _error(capsys, main(argv(path)), code)
    assert re.search(message, line), line
    assert _snapshot(path.parent) == before
