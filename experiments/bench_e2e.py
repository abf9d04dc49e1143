"""End to end: what a user's `apsojax track` costs per frame, beside the compiled frame it runs (issue 12).

The bundled example walk is played forwards and backwards into a long sequence (images linked, not copied);
`apsojax track --method hpso --trials 1` runs on its first 11, 101 (and, with ``--long``, 1001) frames as a
user runs it (a subprocess, the CLI end to end: start-up, calibration, compilation, observations, search,
writing). End-to-end ms per frame = (t(101) − t(11)) / 90, so start-up, calibration and compilation cancel;
the compiled frame's ms is the median of the same runs' own per-frame records (`records/seconds.npy`); the
observation cost is timed in-process (`Tracker.observations`); the floor probe's frame
(`experiments/floor.py`, 7200 evaluations at 1000 points) is measured in the same run. With ``--long``, the
cost per frame at the end of a 1000-frame run is compared with its start.

    python experiments/bench_e2e.py [--long] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import floor  # noqa: E402

import apsojax  # noqa: E402
from apsojax.results import git_commit, machine, read_run  # noqa: E402


def pingpong(src: Path, dst: Path, n: int) -> Path:
    """A sequence of ``n`` frames: ``src``'s frames forwards, backwards, forwards, ... (symlinked images)."""
    meta = yaml.safe_load((src / "sequence.yaml").read_text())
    m = int(meta["frames"])
    cycle = list(range(m)) + list(range(m - 2, 0, -1))
    order = [cycle[i % len(cycle)] for i in range(n)]
    dst.mkdir(parents=True)
    for cam in meta["cameras"]:
        (dst / "images" / cam).mkdir(parents=True)
        for i, f in enumerate(order):
            os.symlink(src / "images" / cam / f"{f:06d}.png", dst / "images" / cam / f"{i:06d}.png")
    os.symlink(src / "backgrounds", dst / "backgrounds")
    os.symlink(src / "calibration.yaml", dst / "calibration.yaml")
    (dst / "ground_truth").mkdir()
    np.save(dst / "ground_truth" / "joints.npy", np.load(src / "ground_truth" / "joints.npy")[order])
    (dst / "sequence.yaml").write_text(yaml.safe_dump({**meta, "name": f"pingpong_{n}", "frames": n}))
    return dst


def track(seq: Path, out: Path, frames: int) -> tuple[float, np.ndarray]:
    """Wall seconds of one `apsojax track` over frames 0..frames-1, and its records' per-frame seconds."""
    argv = [
        sys.executable,
        "-m",
        "apsojax.cli",
        "track",
        str(seq),
        "--out",
        str(out),
        "--method",
        "hpso",
        "--trials",
        "1",
        "--frames",
        f"0:{frames}",
        "--no-progress",
    ]
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(r.stderr)
    return wall, read_run(out).result.seconds


def observation_ms(seq_path: Path, frames: int = 20) -> float:
    seq = apsojax.load_sequence(seq_path)
    tr = apsojax.Tracker(seq.cameras, apsojax.BodyDims(), apsojax.TrackerConfig(method="hpso"), up=seq.up)
    tr.observations(seq, 1)
    t = []
    for f in range(1, frames + 1):
        t0 = time.perf_counter()
        tr.observations(seq, f)
        t.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(t)


def measure(long: bool = False, repeats: int = 2, floor_repeats: int = 3, log=None) -> dict:
    """Every number of the end-to-end line (see the module docstring): ``obs_ms``, ``compiled_ms``, ``e2e_ms``,
    ``floor_ms``, the two ratios, and with ``long`` the 1000-frame run's costs (``long_*``). ``log``: an
    optional progress callback (a message per `apsojax track` run)."""
    sizes = [11, 101] + ([1001] if long else [])
    with tempfile.TemporaryDirectory() as tmp:
        seq = pingpong(Path(apsojax.EXAMPLE), Path(tmp) / "seq", max(sizes))
        walls: dict[int, list[float]] = {n: [] for n in sizes}
        compiled: list[float] = []
        per_frame = {}
        # an untimed 3-frame run first: it fills the command line's compilation cache, so that no timed run pays
        # the compilation the others skip (with a cold cache and --repeats 1, the 11-frame run compiled and the
        # 101-frame run did not: (t(101) - t(11)) / 90 came out at a quarter of the true cost, RESULTS §12)
        if log is not None:
            log("end to end: an untimed 3-frame run (fills the compilation cache)")
        track(seq, Path(tmp) / "warm", 3)
        for r in range(repeats):
            for n in sizes:
                if log is not None:
                    log(f"end to end: apsojax track, {n} frames (repeat {r + 1} of {repeats})")
                wall, secs = track(seq, Path(tmp) / f"run_{n}_{r}", n)
                walls[n].append(wall)
                compiled += list(secs[1:])
                per_frame[n] = secs
        obs = observation_ms(seq)
        fl = floor.measure(repeats=floor_repeats)["rows"][-1]["frame_ms_7200"]
    w = {n: statistics.median(v) for n, v in walls.items()}
    e2e = 1e3 * (w[101] - w[11]) / 90
    comp = 1e3 * statistics.median(compiled)
    out = {
        "repeats": repeats,
        "walls_s": {n: v for n, v in walls.items()},
        "obs_ms": obs,
        "compiled_ms": comp,
        "e2e_ms": e2e,
        "floor_ms": fl,
        "e2e_over_compiled": e2e / comp,
        "e2e_over_floor": e2e / fl,
    }
    if long:
        s = per_frame[1001]
        out.update(
            long_compiled_ms_start=1e3 * float(np.median(s[5:15])),
            long_compiled_ms_end=1e3 * float(np.median(s[-10:])),
            long_e2e_ms_late=1e3 * (w[1001] - w[101]) / 900,
        )
    return out


def lines(r: dict) -> list[str]:
    """The end-to-end line as markdown: a table, the two ratios and (long runs) the cost at the end."""
    out = [
        "| what | ms per frame |",
        "|---|---|",
        f"| observations (`Tracker.observations`, 4 views 640×480, in-process median) | {r['obs_ms']:.1f} |",
        f"| compiled HPSO frame (median of the runs' own records) | {r['compiled_ms']:.1f} |",
        f"| `apsojax track` end to end, (t(101) − t(11)) / 90, median of {r['repeats']} | {r['e2e_ms']:.1f} |",
        f"| floor probe's frame (7200 evaluations × 1000 points × 4 views, all cores) | {r['floor_ms']:.1f} |",
        "",
        f"end to end / compiled frame = {r['e2e_over_compiled']:.2f} (target ≤ 1.15); end to end / floor = "
        f"{r['e2e_over_floor']:.2f} (target ≤ 1)",
    ]
    if "long_compiled_ms_end" in r:
        out += [
            "",
            f"1000-frame run: compiled frame {r['long_compiled_ms_start']:.1f} ms at frames 5-15, "
            f"{r['long_compiled_ms_end']:.1f} ms at frames 990-1000; end to end {r['e2e_ms']:.1f} ms per frame over "
            f"frames 11-100, {r['long_e2e_ms_late']:.1f} ms over frames 101-1000",
        ]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="also a 1001-frame run (cost per frame at its end)")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    r = measure(args.long, args.repeats)
    print(f"Machine: {machine()}; commit {git_commit()}\n")
    print("\n".join(lines(r)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
