"""The end-to-end line's pieces that need no `apsojax track` run (experiments/bench_e2e.py, bench.py section 6)."""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import bench_e2e  # noqa: E402

import apsojax  # noqa: E402


def _result(**extra) -> dict:
    r = {"repeats": 2, "obs_ms": 20.0, "compiled_ms": 80.0, "e2e_ms": 96.0, "floor_ms": 120.0}
    r.update(e2e_over_compiled=r["e2e_ms"] / r["compiled_ms"], e2e_over_floor=r["e2e_ms"] / r["floor_ms"], **extra)
    return r


def test_lines_give_every_figure_and_both_ratios():
    text = "\n".join(bench_e2e.lines(_result()))
    for cell in ("| 20.0 |", "| 80.0 |", "| 96.0 |", "| 120.0 |", "median of 2"):
        assert cell in text
    assert "end to end / compiled frame = 1.20 (target ≤ 1.15)" in text
    assert "end to end / floor = 0.80 (target ≤ 1)" in text
    assert "1000-frame run" not in text  # only with the long run's numbers
    long = "\n".join(
        bench_e2e.lines(_result(long_compiled_ms_start=81.0, long_compiled_ms_end=83.5, long_e2e_ms_late=97.25))
    )
    assert "81.0 ms at frames 5-15, 83.5 ms at frames 990-1000" in long and "97.2 ms over frames 101-1000" in long


def test_pingpong_plays_the_example_forwards_and_backwards(tmp_path):
    seq = bench_e2e.pingpong(Path(apsojax.EXAMPLE), tmp_path / "seq", 70)
    meta = yaml.safe_load((seq / "sequence.yaml").read_text())
    m = yaml.safe_load((Path(apsojax.EXAMPLE) / "sequence.yaml").read_text())["frames"]
    assert meta["frames"] == 70
    cam = meta["cameras"][0]
    src = [Path((seq / "images" / cam / f"{i:06d}.png").readlink()).name for i in (0, m - 1, m, 2 * m - 2)]
    assert src == [f"{0:06d}.png", f"{m - 1:06d}.png", f"{m - 2:06d}.png", f"{0:06d}.png"]
