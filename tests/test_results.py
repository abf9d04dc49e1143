"""apsojax.results: the summary's named spreads against hand-computed NumPy, the run folder written one frame at
a time and read back (complete, interrupted, killed), strict JSON, the bootstrap."""

from __future__ import annotations

import json

import numpy as np
import pytest

from apsojax import FrameRecord, TrackResult, results

# per trial (3) and frame (4): mean joint errors (mm) and whole-body fitness, chosen by hand
ERR = np.array([[1.0, 2.0, 3.0, 6.0], [2.0, 3.0, 2.0, 2.0], [0.0, 4.0, 4.0, 8.0]])
FIT = np.array([[0.6, 0.5, 0.5, 0.4], [0.5, 0.5, 0.5, 0.5], [0.7, 0.6, 0.6, 0.5]])
FRAMES = np.array([11, 12, 13, 14])
SECONDS = np.array([9.0, 1.0, 2.0, 3.0])  # the first frame compiles


@pytest.fixture(scope="module")
def run():
    """A synthetic 3-trial, 4-frame run: its records, the TrackResult they stack to, the sequence's truth."""
    rng = np.random.default_rng(0)
    truth = rng.normal(0.0, 300.0, (20, 15, 3)).astype(np.float32)  # a 20-frame sequence
    records = []
    for f in range(4):
        joints = truth[FRAMES[f]][None] + np.array([ERR[:, f], 0 * ERR[:, f], 0 * ERR[:, f]]).T[:, None]
        records.append(
            FrameRecord(
                pose=rng.normal(size=(3, 31)).astype(np.float32),
                joints=joints.astype(np.float32),
                fitness=FIT[:, f].astype(np.float32),
                quality=rng.uniform(1, 2, (3, 2)).astype(np.float32),
                start_level=np.full((3, 2), f % 3, np.int32),
                repeats=np.array([[0, 1], [0, 0], [2, 1]], np.int32) * f,
                evaluations=np.array([100, 200, 300 + f], np.int32),
                result=np.array([[0, 1], [0, 0], [1, 1]]) * (f % 2),
                next_level=np.full((3, 2), (f + 1) % 3, np.int32),
                views=np.ones((3, 4), bool),
                lost=np.array([f == 1, f >= 2, False]),
                recovered=np.array([f == 1, f == 3, False]),
                fitness_z=rng.normal(size=3).astype(np.float32),
                memory=rng.normal(size=(3, 5)).astype(np.float32),
            )
        )
    return records, TrackResult.from_records(records, SECONDS, FRAMES), truth


def test_summary_names_its_spreads(run):
    _, res, truth = run
    s = results.summarise(res, truth[FRAMES])
    e, o = s["error_mm"], s["overlap"]
    assert s["trials"] == 3 and s["frames"] == 4 and (s["first_frame"], s["last_frame"]) == (11, 14)
    np.testing.assert_allclose(e["mean"], 37.0 / 12, rtol=1e-6)
    np.testing.assert_allclose(e["std_across_trials"], np.std([3.0, 2.25, 4.0]), rtol=1e-6)  # per-trial means
    np.testing.assert_allclose(e["std_across_frames"], ERR.std(), rtol=1e-6)  # every frame of every trial
    assert (e["worst"], e["worst_frame"], e["worst_trial"]) == pytest.approx((8.0, 14, 2), rel=1e-6)
    np.testing.assert_allclose(
        [o["mean"], o["std_across_trials"], o["std_across_frames"]],
        [(2 - FIT).mean(), (2 - FIT).mean(1).std(), (2 - FIT).std()],
        rtol=1e-6,
    )
    assert s["evaluations_per_frame"] == pytest.approx((400 + 800 + 4 * 300 + 6) / 12)
    assert s["repeats_per_frame"] == pytest.approx((1 + 0 + 3) * (0 + 1 + 2 + 3) / 12)
    assert s["truncated_per_frame"] == pytest.approx((1 + 0 + 2) * 2 / 12)  # frames 12 and 14
    assert s["frames_lost"] == pytest.approx((1 + 2 + 0) / 3) and s["frames_recovered"] == pytest.approx(2 / 3)
    assert [r["frames_lost"] for r in s["per_trial"]] == [1, 2, 0]
    assert s["seconds_per_frame"] == 2.0 and s["first_frame_seconds"] == 9.0 and s["tracking_seconds"] == 15.0
    rows = s["per_trial"]
    assert [r["trial"] for r in rows] == [0, 1, 2]
    np.testing.assert_allclose([r["error_mm"]["mean"] for r in rows], ERR.mean(1), rtol=1e-6)
    np.testing.assert_allclose([r["error_mm"]["std_across_frames"] for r in rows], ERR.std(1), atol=1e-5)
    assert [r["error_mm"]["worst_frame"] for r in rows] == [14, 12, 14]
    assert [r["evaluations_per_frame"] for r in rows] == pytest.approx([100, 200, 301.5])


def test_summary_in_pieces_equals_the_summary_at_once(run):
    _, res, truth = run
    acc = results.RunningSummary()
    for lo, hi in ((0, 1), (1, 3), (3, 4)):
        part = TrackResult(*(a[lo:hi] if a.ndim == 1 else a[:, lo:hi] for a in res))
        acc.add(part, truth[FRAMES[lo:hi]])
    _close(acc.as_dict(), res, truth)


def _close(got, res, truth):
    want = results.summarise(res, truth[FRAMES])
    flat_got, flat_want = _flat(got), _flat(want)
    assert flat_got.keys() == flat_want.keys()
    for k, v in flat_want.items():
        assert flat_got[k] == pytest.approx(v, rel=1e-9), k


def _flat(x, prefix=""):
    if isinstance(x, dict):
        return {k2: v2 for k, v in x.items() for k2, v2 in _flat(v, f"{prefix}{k}.").items()}
    if isinstance(x, list):
        return {k2: v2 for i, v in enumerate(x) for k2, v2 in _flat(v, f"{prefix}{i}.").items()}
    return {prefix: x}


def test_summary_without_truth_or_frames(run):
    _, res, _ = run
    s = results.summarise(res)
    assert set(s["error_mm"].values()) == {None} and s["overlap"]["mean"] is not None
    assert all(set(r["error_mm"].values()) == {None} for r in s["per_trial"])
    empty = results.summarise(TrackResult.from_records([], [], []))
    assert empty["frames"] == 0 and empty["per_trial"] == [] and empty["seconds_per_frame"] is None
    table = results.table([({"method": "x"}, s), ({"method": "y"}, empty)], spread="frames")
    assert "error mm (mean ± std across frames)" in table.splitlines()[0] and "| y | — |" in table


def test_table_says_which_spread(run):
    _, res, truth = run
    s = results.summarise(res, truth[FRAMES])
    header, _, row = results.table([({"config": "c", "method": "HPSO"}, s)]).splitlines()
    assert header.startswith("| config | method | error mm (mean ± std across trials) |")
    assert f"| c | HPSO | 3.1 ± {np.std([3.0, 2.25, 4.0]):.1f} | 8.0 (frame 14) |" in row


def _strict(text: str):
    def no(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=no)


def test_writer_round_trip(run, tmp_path):
    from apsojax.body import BodyDims
    from apsojax.config import load_config

    records, res, truth = run
    cfg = load_config()
    with results.RunWriter(
        tmp_path / "run",
        4,
        ground_truth=truth,
        meta={"method": "apso", "nan": np.nan},
        config=cfg,
        body=BodyDims(),
        summary_every=0,
    ) as w:
        for f, rec, sec in zip(FRAMES, records, SECONDS):
            w.append(int(f), rec, float(sec))
            info = _strict((tmp_path / "run" / "summary.json").read_text())
            assert info["status"] == f"running: {w.k} of 4 frames" and info["frames_written"] == w.k
    back = results.read_run(tmp_path / "run")
    assert back.info["status"] == "complete" and back.info["method"] == "apso" and back.info["nan"] is None
    for name, a, b in zip(TrackResult._fields, back.result, res):
        np.testing.assert_array_equal(a, np.asarray(b, a.dtype), err_msg=name)
    assert back.result.joints.dtype == np.float32 and back.result.repeats.dtype == np.int32
    assert _flat(back.summary) == pytest.approx(_flat(results.summarise(res, truth[FRAMES])), rel=1e-9)
    np.testing.assert_array_equal(np.load(tmp_path / "run" / "joints.npy"), back.result.joints)
    assert np.isinf(cfg.to_dict()["pso"]["vmax_fraction"]) and back.info["config"]["pso"]["vmax_fraction"] is None
    assert load_config(tmp_path / "run" / "config.yaml") == cfg  # the exact configuration, infinity included
    csv = (tmp_path / "run" / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("trial,frames,error_mm.mean,") and len(csv) == 4
    assert _strict(results.to_json({"a": [np.float32(np.inf), np.int64(3), (1.0, -np.inf)]})) == {
        "a": [None, 3, [1.0, None]]
    }


def test_interrupted_run_reads_back_what_was_written(run, tmp_path):
    records, res, truth = run
    with pytest.raises(RuntimeError, match="boom"):
        with results.RunWriter(tmp_path / "run", 4, ground_truth=truth) as w:
            for f, rec, sec in zip(FRAMES[:2], records[:2], SECONDS[:2]):
                w.append(int(f), rec, float(sec))
            raise RuntimeError("boom\n  (two lines)")
    back = results.read_run(tmp_path / "run")
    assert back.info["status"] == "interrupted: RuntimeError: boom (two lines)"
    assert back.result.joints.shape == (3, 2, 15, 3) and back.result.frames.tolist() == [11, 12]
    assert np.load(tmp_path / "run" / "poses.npy").shape == (3, 2, 31)  # cut to the frames written
    assert back.summary["frames"] == 2 and back.summary["error_mm"]["worst"] == pytest.approx(4.0, rel=1e-6)

    killed = results.RunWriter(
        tmp_path / "killed", 4, summary_every=0
    )  # never closed: as if the process died after 3 frames
    for f, rec, sec in zip(FRAMES[:3], records[:3], SECONDS[:3]):
        killed.append(int(f), rec, float(sec))
    back = results.read_run(tmp_path / "killed")
    assert back.info["status"] == "running: 3 of 4 frames" and back.result.fitness.shape == (3, 3)
    np.testing.assert_array_equal(back.result.poses, res.poses[:, :3])
    assert np.isnan(np.load(tmp_path / "killed" / "poses.npy")[:, 3]).all()  # not written yet

    empty = results.RunWriter(tmp_path / "empty", 4)
    empty.close("interrupted: KeyboardInterrupt")
    back = results.read_run(tmp_path / "empty")
    assert back.result.frames.shape == (0,) and back.summary["frames"] == 0
    with pytest.raises(FileNotFoundError, match="summary.json"):
        results.read_run(tmp_path)


def test_bootstrap_difference_brackets_the_difference():
    rng = np.random.default_rng(0)
    d, lo, hi = results.bootstrap_difference([10.0, 11.0, 12.0], [20.0, 21.0, 22.0], 500, rng)
    assert d == -10.0 and lo <= d <= hi < 0
    d, lo, hi = results.bootstrap_difference([1.0, 3.0], [2.0, 2.0], 500, rng)
    assert lo <= 0.0 <= hi


def test_machine_commit_and_result_codes():
    from apsojax import RESULTS

    assert results.TRUNCATED == RESULTS.max_iterations_reached
    assert "CPU cores" in results.machine() and "jax" in results.machine()
    assert results.git_commit()


def test_summary_is_written_at_most_every_summary_every_seconds(run, tmp_path):
    records, _, _ = run
    w = results.RunWriter(tmp_path / "run", 4, summary_every=3600.0)
    for f, rec, sec in zip(FRAMES[:2], records[:2], SECONDS[:2]):
        w.append(int(f), rec, float(sec))
    assert results.read_run(tmp_path / "run").info["frames_written"] == 0  # the summary of the start
    w.close()
    back = results.read_run(tmp_path / "run")
    assert back.info["status"] == "interrupted: stopped after 2 of 4 frames" and back.result.frames.tolist() == [11, 12]
