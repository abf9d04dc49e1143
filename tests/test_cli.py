"""The `apsojax` command line, in-process (`main(argv)`), on the bundled example with tiny settings.

One `track` run and one `compare` run are shared by the tests (module fixtures): the frame program compiles
once per method. The initial pose is a pose file (the ground-truth pelvis position), not IK of the ground
truth, to keep the IK compilation out of this file's time; the `track` default (IK) is what `demo` uses.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml
from helpers import count_compiles, frame_compiles

from apsojax import FrameRecord, Tracker, TrackResult
from apsojax.body import BodyDims
from apsojax.cli import main
from apsojax.config import load_config
from apsojax.results import read_run

TINY = """\
tracker: {n_particles: 4}
fitness: {silhouette: paper, surface_points: 100, edge_points: 100, coverage_points: 32}
"""
COMMANDS = ["demo", "track", "thresholds", "compare", "render", "overlay", "import", "export"]


@pytest.fixture(scope="module")
def files(tmp_path_factory, example_path):
    d = tmp_path_factory.mktemp("cli")
    (d / "tiny.yaml").write_text(TINY)
    pelvis = np.load(example_path / "ground_truth" / "joints.npy")[0, 0]
    (d / "pose.yaml").write_text(yaml.safe_dump({k: float(v) for k, v in zip(("rx", "ry", "rz"), pelvis)}))
    return d


@pytest.fixture(scope="module")
def no_truth(tmp_path_factory, example_path):
    """A copy of the example's first 3 frames without ground_truth/."""
    d = tmp_path_factory.mktemp("no_truth") / "walk3"
    meta = yaml.safe_load((example_path / "sequence.yaml").read_text())
    meta["frames"] = 3
    d.mkdir()
    (d / "sequence.yaml").write_text(yaml.safe_dump(meta))
    shutil.copy(example_path / "calibration.yaml", d / "calibration.yaml")
    shutil.copytree(example_path / "backgrounds", d / "backgrounds")
    for cam in meta["cameras"]:
        (d / "images" / cam).mkdir(parents=True)
        for f in range(3):
            shutil.copy(example_path / "images" / cam / f"{f:06d}.png", d / "images" / cam / f"{f:06d}.png")
    return d


def _track_args(example_path, files, out, *extra):
    return [
        "track",
        str(example_path),
        "--out",
        str(out),
        "--config",
        str(files / "tiny.yaml"),
        "--frames",
        "0:3",
        "--trials",
        "2",
        "--init-pose",
        str(files / "pose.yaml"),
        *extra,
    ]


@pytest.fixture(scope="module")
def run_dir(example_path, files):
    out = files / "run"
    assert main(_track_args(example_path, files, out, "--seed", "3")) == 0
    return out


def _one_error_line(capsys, rc):
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc != 0
    assert len(lines) == 1, err
    assert lines[0].startswith("apsojax: error: ") and "Traceback" not in err
    return lines[0]


# ------------------------------------------------------------------------------------------------------ help


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_exits_zero(command, capsys):
    argv = ["--help"] if command is None else [command, "--help"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "usage: apsojax" in out
    if command is None:
        assert all(c in out for c in COMMANDS)


# --------------------------------------------------------------------------------------------------- track


def test_track_writes_every_file(run_dir, example_path, files):
    joints = np.load(run_dir / "joints.npy")
    poses = np.load(run_dir / "poses.npy")
    assert joints.shape == (2, 2, 15, 3) and poses.shape == (2, 2, 31)
    assert np.all(np.isfinite(joints)) and np.all(np.isfinite(poses))
    run = read_run(run_dir)
    assert [f for f in FrameRecord._fields if f != "pose"] == list(TrackResult._fields[1:-2])  # one name per field
    res = run.result
    assert res.frames.tolist() == [1, 2] and res.quality.shape == (2, 2, 12) and res.seconds.shape == (2,)
    assert res.result.shape == (2, 2, 12) and set(np.unique(res.result)) <= {0, 1}
    np.testing.assert_array_equal(res.joints, joints)

    text = (run_dir / "summary.json").read_text()
    s = json.loads(text, parse_constant=lambda c: pytest.fail(f"summary.json is not strict JSON: {c}"))
    assert s["status"] == "complete" and s["method"] == "apso" and s["trials"] == 2 and s["seed"] == 3
    assert s["frames_written"] == s["frames_total"] == 2 and run.summary == s["summary"]
    summ = s["summary"]
    assert (summ["first_frame"], summ["last_frame"]) == (1, 2) and len(summ["per_trial"]) == 2
    assert np.isfinite(summ["error_mm"]["mean"]) and summ["error_mm"]["mean"] > 0
    truth = np.load(example_path / "ground_truth" / "joints.npy")[[1, 2]]
    err = np.linalg.norm(joints - truth, axis=-1).mean(-1)
    np.testing.assert_allclose([t["error_mm"]["mean"] for t in summ["per_trial"]], err.mean(1), rtol=1e-5)
    # atol in mm: the two trials may end a few µm apart (the whole-body search, session 12: 0.003 mm), and float32
    # rounding of their errors is then a large part of that spread
    np.testing.assert_allclose(summ["error_mm"]["std_across_trials"], err.mean(1).std(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(summ["error_mm"]["std_across_frames"], err.std(), rtol=1e-4)
    for k in ("evaluations_per_frame", "seconds_per_frame"):
        assert summ[k] > 0
    assert summ["overlap"]["mean"] > 0 and summ["truncated_per_frame"] >= 0
    assert s["apsojax_version"] and s["machine"] and s["commit"] and s["config"]["tracker"]["n_particles"] == 4
    assert s["sequence"]["fps"] == 30.0 and s["sequence"]["up"] == [0.0, 0.0, 1.0]  # what `export` reads

    rows = (run_dir / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("trial,") and len(rows) == 3
    assert load_config(run_dir / "config.yaml") == load_config(files / "tiny.yaml")
    BodyDims.from_yaml(run_dir / "body.yaml")  # the dimensions tracked with (apsojax.viz reads them)


def test_export_of_the_tracked_run_reads_back(run_dir, tmp_path, capsys):
    """`apsojax export` of a tracked run: the BVH read back by apsojax.mocap gives the run's joints (< 1 mm),
    the TRC holds them with Y up."""
    from apsojax.export import axes_rotation, read_trc
    from apsojax.mocap import joints15, load_bvh

    joints = np.load(run_dir / "joints.npy")
    assert main(["export", str(run_dir), "--format", "bvh", "--trial", "1", "--out", str(tmp_path / "r.bvh")]) == 0
    back = joints15(load_bvh(tmp_path / "r.bvh"), scale_mm=1.0)
    assert np.linalg.norm(back - joints[1], axis=-1).max() < 1.0
    assert main(["export", str(run_dir), "--format", "trc", "--out", str(tmp_path / "r.trc")]) == 0
    assert "30 fps from summary.json" in capsys.readouterr().out
    t = read_trc(tmp_path / "r.trc")
    best = int(np.argmin(np.load(run_dir / "records" / "fitness.npy").mean(1)))
    assert np.abs(t.markers @ axes_rotation((0, 0, 1)) - joints[best]).max() < 1e-3


def test_track_keeps_what_was_computed_when_interrupted(run_dir, example_path, files, monkeypatch, capsys):
    real = Tracker.observations

    def failing(self, seq, frame, **kw):
        if frame == 2:
            raise RuntimeError("disk on fire")
        return real(self, seq, frame, **kw)

    monkeypatch.setattr(Tracker, "observations", failing)
    out = files / "interrupted"
    rc = main(_track_args(example_path, files, out))
    line = _one_error_line(capsys, rc)
    assert "interrupted after 1 of 2 frames" in line and "disk on fire" in line
    run = read_run(out)
    assert run.info["status"].startswith("interrupted: RuntimeError: disk on fire")
    assert run.info["frames_written"] == 1 and run.summary["frames"] == 1 and run.result.frames.tolist() == [1]
    assert np.load(out / "joints.npy").shape == (2, 1, 15, 3)


# ---------------------------------------------------------------------------------------------- error paths


def test_missing_sequence_folder(tmp_path, capsys):
    line = _one_error_line(capsys, main(["track", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]))
    assert "nope" in line and "not found" in line


def test_bad_config_key(example_path, tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("fitness: {silhuette: paper}\n")
    rc = main(["track", str(example_path), "--out", str(tmp_path / "o"), "--config", str(cfg)])
    line = _one_error_line(capsys, rc)
    assert str(cfg) in line and "fitness.silhuette" in line and "fitness.silhouette" in line


def test_unknown_method(example_path, tmp_path, capsys):
    line = _one_error_line(capsys, main(["track", str(example_path), "--out", str(tmp_path / "o"), "--method", "foo"]))
    assert "foo" in line and "apso" in line
    cfg = tmp_path / "m.yaml"
    cfg.write_text("tracker: {method: foo}\n")
    line = _one_error_line(capsys, main(["compare", str(example_path), "--config", str(cfg)]))
    assert "tracker.method" in line


def test_bad_frames(example_path, tmp_path, capsys):
    line = _one_error_line(capsys, main(["track", str(example_path), "--out", str(tmp_path / "o"), "--frames", "5:6"]))
    assert "--frames" in line


def test_no_ground_truth(no_truth, tmp_path, capsys):
    line = _one_error_line(capsys, main(["thresholds", str(no_truth), "--out", str(tmp_path / "t.yaml")]))
    assert "ground truth" in line and str(no_truth) in line
    line = _one_error_line(capsys, main(["track", str(no_truth), "--out", str(tmp_path / "o"), "--init-from-gt", "0"]))
    assert "--init-from-gt" in line and "ground truth" in line
    # (without --init-pose it self-initialises: tests/test_initialise.py)
    assert not (tmp_path / "t.yaml").exists()


def test_no_ground_truth_needs_a_body(no_truth, files, tmp_path, capsys):
    rc = main(["track", str(no_truth), "--out", str(tmp_path / "o"), "--init-pose", str(files / "pose.yaml")])
    assert "body" in _one_error_line(capsys, rc)


def test_calibration_error(no_truth, tmp_path, capsys):
    bad = tmp_path / "badcal"
    shutil.copytree(no_truth, bad)
    (bad / "calibration.yaml").write_text("cam0: {K: [1, 2]}\n")
    line = _one_error_line(capsys, main(["track", str(bad), "--out", str(tmp_path / "o")]))
    assert "calibration.yaml" in line


def test_missing_bvh_and_run_folder(tmp_path, example_path, capsys):
    line = _one_error_line(capsys, main(["render", str(tmp_path / "nope.bvh"), "--out", str(tmp_path / "s")]))
    assert "nope.bvh" in line
    rc = main(["overlay", str(tmp_path / "norun"), "--sequence", str(example_path), "--out", str(tmp_path / "v")])
    assert "norun" in _one_error_line(capsys, rc)


def test_debug_shows_the_traceback(tmp_path):
    from apsojax.sequence import SequenceError

    with pytest.raises(SequenceError):
        main(["track", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--debug"])


# ------------------------------------------------------------------------------------------------- compare


def test_compare_prints_both_methods_and_a_ci(run_dir, example_path, files, capsys):
    out = files / "compare"
    argv = [
        "compare",
        str(example_path),
        "--trials",
        "2",
        "--config",
        str(files / "tiny.yaml"),
        "--frames",
        "0:3",
        "--init-pose",
        str(files / "pose.yaml"),
        "--bootstrap",
        "200",
        "--out",
        str(out),
    ]
    with count_compiles() as counts:
        assert main(argv) == 0
    # all trials of a method in one compiled program, for every frame; APSO's is the `track` run's, so only
    # HPSO's can be new (none is when tests/test_track.py, which shares this configuration, ran first)
    assert frame_compiles(counts) <= 1
    text = capsys.readouterr().out
    assert "| error mm (mean ± std across trials) |" in text.splitlines()[0]
    rows = [line for line in text.splitlines() if line.startswith("| example_walk")]
    assert len(rows) == 2 and "| HPSO |" in rows[0] and "| APSO |" in rows[1]
    assert "APSO − HPSO mean joint error" in text and "95% bootstrap CI" in text and "0 is" in text
    doc = json.loads((out / "compare.json").read_text())
    assert [r["method"] for r in doc["rows"]] == ["hpso", "apso"]
    assert all(np.isfinite(r["summary"]["error_mm"]["mean"]) for r in doc["rows"])
    assert {c["quantity"] for c in doc["bootstrap"]} == {"mean joint error", "evaluations per frame"}
    assert (out / "compare.md").read_text().startswith("| sequence |")


# ---------------------------------------------------------------------------------------- render and overlay


def test_render_bad_bvh(tmp_path, capsys):
    bvh = tmp_path / "bad.bvh"
    bvh.write_text("HIERARCHY\nROOT Hips\n{\n")
    line = _one_error_line(capsys, main(["render", str(bvh), "--out", str(tmp_path / "seq")]))
    assert "bad.bvh" in line


@pytest.mark.parametrize(
    "flags, word",
    [
        (["--shadow", "1.5"], "--shadow"),
        (["--exposure-drift", "nan"], "--exposure-drift"),
        (["--clutter", "x"], "--clutter"),
    ],
)
def test_render_bad_looks(tmp_path, capsys, flags, word):
    bvh = tmp_path / "walk.bvh"
    bvh.write_text("HIERARCHY\n")
    line = _one_error_line(capsys, main(["render", str(bvh), "--out", str(tmp_path / "seq"), *flags]))
    assert word in line and not (tmp_path / "seq").exists()


def test_render_clutter_choices_are_the_renderers():
    from apsojax.cli import build_parser
    from apsojax.render import CLUTTER_LEVELS

    (render,) = [a for a in build_parser()._subparsers._group_actions[0].choices.items() if a[0] == "render"]
    (clutter,) = [a for a in render[1]._actions if a.dest == "clutter"]
    assert tuple(clutter.choices) == CLUTTER_LEVELS


def test_overlay(run_dir, example_path, tmp_path):
    out = tmp_path / "overlay"
    assert main(["overlay", str(run_dir), "--sequence", str(example_path), "--out", str(out), "--no-mp4"]) == 0
    assert any(out.rglob("*.png"))


_CACHE_PROBE = """
import sys, jax, jax.numpy as jnp
from apsojax.cli import enable_compilation_cache
folder = enable_compilation_cache()
jax.jit(lambda x: jnp.tanh(x @ x).sum())(jnp.ones((64, 64))).block_until_ready()
print(folder)
"""


@pytest.mark.parametrize("case", ["own", "jax", "off", "unwritable"])
def test_the_command_line_keeps_compiled_programs_in_a_cache(tmp_path, case):
    """The CLI's persistent compilation cache: its own folder (``APSOJAX_XLA_CACHE``), the user's JAX setting
    left alone, off, or skipped where the folder cannot be made."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    own, theirs = tmp_path / "own", tmp_path / "theirs"
    blocker = tmp_path / "file"
    blocker.write_text("")
    env["APSOJAX_XLA_CACHE"] = {"own": str(own), "jax": str(own), "off": "off", "unwritable": str(blocker / "x")}[case]
    if case == "jax":
        env["JAX_COMPILATION_CACHE_DIR"] = str(theirs)
    run = subprocess.run([sys.executable, "-c", _CACHE_PROBE], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    printed = run.stdout.strip().splitlines()[-1]
    if case == "own":
        assert printed == str(own) and any(own.iterdir())
    elif case == "jax":
        assert printed == str(theirs) and any(theirs.iterdir()) and not own.exists()
    else:
        assert printed == "None" and not own.exists()


def test_track_self_initialises_with_the_keypoints_the_import_used(tmp_path):
    """`track` without ground truth takes the keypoint folder of capture/report.yaml (if it still exists);
    --no-keypoints parses to False (then none are used); a report without keypoints, or unreadable, gives None."""
    from types import SimpleNamespace

    from apsojax.cli import _imported_keypoints, build_parser

    seq = SimpleNamespace(path=tmp_path / "seq")
    assert _imported_keypoints(seq) is None  # no report
    (seq.path / "capture").mkdir(parents=True)
    report = seq.path / "capture" / "report.yaml"
    kp = tmp_path / "pose2d"
    report.write_text(yaml.safe_dump({"keypoints": str(kp), "cameras": []}))
    assert _imported_keypoints(seq) is None  # the folder is gone
    kp.mkdir()
    assert _imported_keypoints(seq) == str(kp)
    report.write_text("keypoints: [unclosed\n")
    assert _imported_keypoints(seq) is None
    report.write_text(yaml.safe_dump({"keypoints": None}))
    assert _imported_keypoints(seq) is None
    parse = build_parser().parse_args
    assert parse(["track", "S", "--out", "R"]).keypoints is None
    assert parse(["track", "S", "--out", "R", "--no-keypoints"]).keypoints is False
    assert parse(["track", "S", "--out", "R", "--keypoints", "K"]).keypoints == "K"
