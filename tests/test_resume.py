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


def _track(example_path, cfg, out, *extra, env=None):
    argv = [
        sys.executable,
        "-m",
        "apsojax.cli",
        "track",
        str(example_path),
        "--out",
        str(out),
        "--method",
        "apso",
        "--trials",
        "2",
        "--seed",
        "3",
        "--frames",
        "0:6",
        "--config",
        str(cfg),
        "--no-progress",
        *extra,
    ]
    return subprocess.run(argv, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, example_path):
    d = tmp_path_factory.mktemp("resume")
    cfg = d / "tiny.yaml"
    cfg.write_text(TINY)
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
    again = _track(example_path, cfg, out, "--resume")
    assert again.returncode == 0, again.stderr
    assert "Resuming" in again.stdout
    _same_run(d / "ref", out)
    # a complete run has nothing to resume
    done = _track(example_path, cfg, out, "--resume")
    assert done.returncode == 1 and "nothing to resume" in done.stderr


@pytest.mark.parametrize("n", [5, 6])  # in the 2nd summary write: summary.csv, then summary.json
def test_killed_during_a_file_write_leaves_a_readable_folder(runs, example_path, n):
    d, cfg = runs
    out = d / f"write{n}"
    dead = _track(example_path, cfg, out, env={"APSOJAX_KILL_AT_REPLACE": str(n)})
    assert dead.returncode == -signal.SIGKILL
    run = read_run(out)  # summary.json is the old or the new one, never half of one
    assert run.info["frames_total"] == 5
    assert not any(p.name.endswith(".tmp") and p.stat().st_size == 0 for p in out.rglob("*"))
    again = _track(example_path, cfg, out, "--resume")
    assert again.returncode == 0, again.stderr
    _same_run(d / "ref", out)


def test_resume_refuses_another_command(runs, example_path):
    d, cfg = runs
    out = d / "other"
    assert _track(example_path, cfg, out, env={"APSOJAX_KILL_AFTER_FRAMES": "2"}).returncode == -signal.SIGKILL
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "apsojax.cli",
            "track",
            str(example_path),
            "--out",
            str(out),
            "--method",
            "apso",
            "--trials",
            "2",
            "--seed",
            "4",
            "--frames",
            "0:6",
            "--config",
            str(cfg),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 2 and "--resume needs the run's own command: seed" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    nothing = _track(example_path, cfg, d / "absent", "--resume")
    assert nothing.returncode == 2 and "no run to resume" in nothing.stderr
