"""Resumable runs (issue 11): a run killed outright (SIGKILL) after a few frames, or in the middle of a file
write, leaves a readable folder, and `apsojax track ... --resume` ends bitwise equal to the uninterrupted run."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from apsojax.results import TrackResult, read_run, run_status

TINY = """\
tracker: {n_particles: 4}
fitness: {silhouette: paper, surface_points: 100, edge_points: 100, coverage_points: 32}
"""


def _track(example_path, cfg, out, *extra, env=None, seed=3):
    argv = f"track {example_path} --out {out} --method apso --trials 2 --seed {seed} --frames 0:6 --config {cfg}"
    argv = [sys.executable, "-m", "apsojax.cli", *argv.split(), "--no-progress", *extra]
    # the processes inherit the session's persistent compilation cache (tests/conftest.py): the frame program
    # compiles once for all of them
    return subprocess.run(argv, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, example_path):
    from apsojax.body import BodyDims

    d = tmp_path_factory.mktemp("resume")
    # a known body (no radius calibration in every process), the tiny search of tests/test_cli.py
    BodyDims.from_joints(np.load(example_path / "ground_truth" / "joints.npy")[0]).to_yaml(d / "body.yaml")
    cfg = d / "tiny.yaml"
    cfg.write_text(TINY + "body: body.yaml\n")
    ref = _track(example_path, cfg, d / "ref")
    assert ref.returncode == 0, ref.stderr
    return d, cfg


def _same_run(a, b):
    ra, rb = read_run(a), read_run(b)
    assert ra.info["status"] == rb.info["status"] == "complete"
    for field in TrackResult._fields:
        if field != "seconds":  # wall time, the one thing that differs
            np.testing.assert_array_equal(getattr(ra.result, field), getattr(rb.result, field), err_msg=field)
    assert ra.summary["error_mm"] == rb.summary["error_mm"]


def test_killed_after_frames_resumes_bitwise(runs, example_path):
    d, cfg = runs
    out = d / "killed"
    dead = _track(example_path, cfg, out, env={"APSOJAX_KILL_AFTER_FRAMES": "3"})
    assert dead.returncode == -signal.SIGKILL
    info = json.loads((out / "summary.json").read_text())
    assert run_status(info) == "died"  # says running, but its process is gone
    assert len(read_run(out).result.frames) <= 3  # readable: the frames counted before the kill
    # another command is refused, naming what differs, and leaves the run as it was
    other = _track(example_path, cfg, out, "--resume", seed=4)
    assert other.returncode == 2 and "--resume needs the run's own command: seed" in other.stderr
    assert len(other.stderr.strip().splitlines()) == 1
    again = _track(example_path, cfg, out, "--resume")
    assert again.returncode == 0, again.stderr
    assert "Resuming" in again.stdout
    _same_run(d / "ref", out)
    # a complete run has nothing to resume
    done = _track(example_path, cfg, out, "--resume")
    assert done.returncode == 1 and "nothing to resume" in done.stderr


def test_killed_during_a_file_write_leaves_a_readable_folder(runs, example_path):
    d, cfg = runs
    out = d / "write"
    # replaces: config.yaml, initial_pose.npy, then summary.csv and summary.json at each summary write: the 6th
    # is the second summary.json, killed written but not renamed
    dead = _track(example_path, cfg, out, env={"APSOJAX_KILL_AT_REPLACE": "6"})
    assert dead.returncode == -signal.SIGKILL
    assert (out / "summary.json.tmp").is_file()  # the new file was written, the old one is still in place
    run = read_run(out)  # summary.json is the old or the new one, never half of one
    assert run.info["frames_total"] == 5
    again = _track(example_path, cfg, out, "--resume")
    assert again.returncode == 0, again.stderr
    _same_run(d / "ref", out)


def test_resume_needs_a_run(runs, example_path):
    d, cfg = runs
    nothing = _track(example_path, cfg, d / "absent", "--resume")
    assert nothing.returncode == 2 and "no run to resume" in nothing.stderr


def test_a_run_that_tracked_with_keypoints_resumes_only_with_them(runs, example_path, tmp_path):
    import shutil

    d, cfg = runs
    out = tmp_path / "kp"
    shutil.copytree(d / "ref", out)
    info = json.loads((out / "summary.json").read_text())
    assert info["keypoints"] is None  # a run without a keypoint term says so
    gone = tmp_path / "pose2d_gone"
    info.update(status="interrupted: test", keypoints=str(gone))  # as if it had tracked with a keypoint term
    (out / "summary.json").write_text(json.dumps(info))
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    missing = _track(example_path, cfg, out, "--resume")
    assert missing.returncode == 1 and str(gone) in missing.stderr and "cannot be resumed" in missing.stderr
    without = _track(example_path, cfg, out, "--resume", "--no-keypoints")
    assert without.returncode == 2 and "tracked with keypoints" in without.stderr
    other = tmp_path / "other_pose2d"
    other.mkdir()
    switched = _track(example_path, cfg, out, "--resume", "--keypoints", str(other))
    assert switched.returncode == 2 and "tracked with keypoints" in switched.stderr and str(other) in switched.stderr
    plain = tmp_path / "plain"  # a run without keypoints is not resumed with some
    shutil.copytree(d / "ref", plain)
    info["keypoints"] = None
    (plain / "summary.json").write_text(json.dumps(info))
    added = _track(example_path, cfg, plain, "--resume", "--keypoints", str(other))
    assert added.returncode == 2 and "without keypoints" in added.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before  # nothing touched


@pytest.mark.parametrize(
    "damage, file, says",
    [
        ("nan_pose", "poses.npy", "non-finite values (trial 0, frame 1)"),
        ("nan_memory", "records/memory.npy", "non-finite values"),
        ("level", "records/next_level.npy", "inertia levels outside 0..2"),
        ("frames", "records/frames.npy", "the frames recorded are not 1..3 in order"),
    ],
)
def test_a_damaged_run_is_not_resumed(runs, example_path, tmp_path, damage, file, says):
    """A run folder whose records were damaged or edited (found by a hostile review: a NaN pose was tracked on
    from and the run marked complete, exit 0) is refused with one line naming the file, and left as it is."""
    import shutil

    d, cfg = runs
    out = tmp_path / "damaged"
    shutil.copytree(d / "ref", out)
    info = json.loads((out / "summary.json").read_text())
    info.update(status="interrupted: test", frames_written=3)
    (out / "summary.json").write_text(json.dumps(info))
    path = out / file
    a = np.load(path)
    if damage == "nan_pose":
        a[0, 0, 5] = np.nan
    elif damage == "nan_memory":
        a[1, 2, 0] = np.inf
    elif damage == "level":
        a[0, 1, 3] = -7
    else:
        a[:3] = [2, 1, 3]
    np.save(path, a)
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    r = _track(example_path, cfg, out, "--resume")
    assert r.returncode == 1 and str(path) in r.stderr and says in r.stderr and "cannot be resumed" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
