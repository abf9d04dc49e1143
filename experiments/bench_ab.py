"""A/B of the compiled HPSO frame: an old revision of apsojax beside the working tree, interleaved in one process.

    python experiments/bench_ab.py [--rev 2cc7173] [--rounds 4] [--pairs 4]

The old revision's ``apsojax/`` (``git archive REV``) is unpacked into a temporary directory as the package
``apsojax_old``, so both versions live in one process and share its load (the package imports itself only
relatively). Each version's `Tracker.step` runs frame 1 of the example from frame 0's IK pose (HPSO, 1 trial,
``recover=False``, no calibration), compiled first; then ``--rounds`` rounds of ``--pairs`` alternated old/new
calls (the order flipped every call), and the floor probe's 7200-evaluation frame (`floor.py`, all cores) once per
round. Prints each version's evaluations and fitness (they must agree), ms per frame (median, min, CPU), the
ratios to the floor and new/old (median of the paired ratios, of the minima, of the CPU medians). Under load
only the paired figures mean anything (RESULTS.md §4).
"""

from __future__ import annotations

import argparse
import importlib
import io
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import floor  # noqa: E402


def unpack_old(rev: str, dest: Path) -> None:
    """``apsojax/`` at ``rev`` as the package ``dest/apsojax_old``."""
    tar = subprocess.run(["git", "archive", rev, "apsojax"], cwd=HERE.parent, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(dest, filter="data")
    (dest / "apsojax").rename(dest / "apsojax_old")


def frame_call(modname: str):
    """A timed call of one compiled HPSO frame with the package ``modname``, and the first call's record."""
    aj = importlib.import_module(modname)
    seq = aj.load_sequence(aj.EXAMPLE)
    tr = aj.Tracker.for_sequence(seq, aj.TrackerConfig(method="hpso", recover=False), calibrate=False)
    obs = tr.observations(seq, 1)
    st = tr.init(tr.pose_from_ground_truth(seq, 0), 1, seed=0)
    _, rec = tr.step(st, obs)
    jax.block_until_ready(rec)

    def call() -> tuple[float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(tr.step(st, obs))
        return time.perf_counter() - t0, time.process_time() - c0

    return call, rec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="2cc7173", help="the old revision (default: 2cc7173)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--pairs", type=int, default=4, help="alternated old/new calls per round")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="apsojax_ab_") as tmp:
        unpack_old(a.rev, Path(tmp))
        sys.path.insert(0, tmp)
        names = ("apsojax_old", "apsojax")
        calls = {}
        for n in names:
            calls[n], rec = frame_call(n)
            print(f"{n}: evaluations {int(np.asarray(rec.evaluations)[0])}, fitness {float(rec.fitness[0]):.8f}")
        wall = {n: [] for n in names}
        cpu = {n: [] for n in names}
        pair, fl = [], []
        for r in range(a.rounds):
            for p in range(a.pairs):
                t = {}
                for n in names if (r + p) % 2 == 0 else names[::-1]:
                    t[n], c = calls[n]()
                    wall[n].append(t[n])
                    cpu[n].append(c)
                pair.append(t["apsojax"] / t["apsojax_old"])
            fl.append(floor.measure(repeats=1, threads=[floor.usable_cores()])["rows"][0]["frame_ms_7200"])
    f = statistics.median(fl)
    med = {n: 1e3 * statistics.median(wall[n]) for n in names}
    print(f"floor frame ms: median {f:.1f}, all {[round(x) for x in fl]}")
    for n in names:
        print(
            f"{n}: HPSO frame ms median {med[n]:.1f}, min {1e3 * min(wall[n]):.1f}; CPU median "
            f"{1e3 * statistics.median(cpu[n]):.1f}, min {1e3 * min(cpu[n]):.1f}; median / floor {med[n] / f:.3f}"
        )
    print(
        f"new / old: paired median {statistics.median(pair):.3f}, minima "
        f"{min(wall['apsojax']) / min(wall['apsojax_old']):.3f}, CPU medians "
        f"{statistics.median(cpu['apsojax']) / statistics.median(cpu['apsojax_old']):.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
