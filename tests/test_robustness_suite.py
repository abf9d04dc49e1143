"""The robustness suite's pieces that need no rendering or tracking (experiments/robustness.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import robustness as suite  # noqa: E402

from apsojax.config import load_config  # noqa: E402
from apsojax.mocap import load_clip  # noqa: E402
from apsojax.render import CLUTTER_LEVELS  # noqa: E402


def test_sequences_cover_every_bundled_clip_and_look():
    clips = {s.clip for s in suite.SEQUENCES.values()}
    assert clips == {p.stem for p in suite.CMU.glob("*.bvh")}
    assert len(suite.SEQUENCES) >= 10
    specs = list(suite.SEQUENCES.values())
    assert {s.clutter for s in specs} == set(CLUTTER_LEVELS)
    assert any(s.shadow > 0 for s in specs) and any(s.exposure_drift > 0 for s in specs)
    assert sum(s.motion == "punch" and s.clutter == "low" for s in specs) >= 3  # three windows, same looks


def test_fastest_punch_and_both_kicks_are_in_their_windows():
    joints, _ = load_clip(suite.CMU / "02_05.bvh", fps=suite.FPS)
    first, n = suite.window(suite.SEQUENCES["punch_fast"], 30)
    speed = suite.peak_speed(joints, suite.FPS)
    assert first <= int(np.argmax(speed)) < first + n and n == 30
    kicks, _ = load_clip(suite.CMU / "135_04.bvh", fps=suite.FPS)
    for name, ankle, other in (("kick_right", 14, 11), ("kick_left", 11, 14)):
        first, n = suite.window(suite.SEQUENCES[name], 30)
        j = kicks[first : first + n]
        assert j[:, ankle, 2].max() > 700.0 > j[:, other, 2].max()  # that leg's foot goes up, the other stays
        assert j[0, ankle, 2] < 300.0  # the window starts before the kick


def test_variants_are_configurations():
    for overrides in suite.VARIANTS.values():
        load_config(None, overrides)
    name, overrides = suite.parse_variant(["wide", "tracker.method=apso", "hpso.range_scale=1.5"])
    assert name == "wide" and overrides == {"tracker.method": "apso", "hpso.range_scale": 1.5}
    assert load_config(None, overrides).hpso.range_scale == 1.5
    with pytest.raises(ValueError, match="KEY=VALUE"):
        suite.parse_variant(["wide", "range_scale"])


def _result(errors, evals):
    rows = [{"error_mm": {"mean": e}, "evaluations_per_frame": v} for e, v in zip(errors, evals)]
    return {"summary": {"per_trial": rows}}


def test_differences_per_sequence_and_over_the_suite():
    rng = np.random.default_rng(0)
    results = {}
    for s in ("a", "b"):
        h = rng.normal(30.0, 1.0, 5)
        results[s] = {"hpso": _result(h, [7000] * 5), "apso_x": _result(h + 5.0, [5000] * 5), "pso": _result(h, h)}
    rows = suite.differences(results, ["a", "b"], 500, 0)
    assert {r["variant"] for r in rows} == {"apso_x"}
    for r in rows:
        lo, hi = r["ci95"]
        want = 5.0 if r["quantity"] == "error" else -2000.0
        assert r["difference"] == pytest.approx(want) and lo <= want <= hi
    assert sum(r["sequence"].startswith("suite") for r in rows) == 2


def test_kept_only_reports_what_is_kept_and_runs_nothing(tmp_path, capsys):
    """--kept-only (results of runs split over processes): no tracking; a result not kept at this commit is listed
    as missing and the report says the run is partial."""
    out = tmp_path / "r.md"
    argv = ["--data", str(tmp_path), "--out", str(out), "--sequences", "example", "--methods", "hpso", "apso"]
    assert suite.main([*argv, "--kept-only", "--no-progress"]) == 0
    text = out.read_text()
    assert "PARTIAL RUN: 2 (sequence, variant) results missing" in text and "example/hpso, example/apso" in text
    import json

    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["missing"] == ["example/hpso", "example/apso"] and doc["results"] == {}
    assert not (tmp_path / "results").exists()  # nothing was tracked
