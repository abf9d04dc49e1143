"""What writing a run folder costs per frame, early and late in a long run (issue 8: append per frame).

A synthetic 2,000-frame, 5-trial run (random records of the tracker's shapes: 31 DOF, 15 joints, 12 steps;
the default configuration; ground truth, so the error summary is kept too) goes through
`apsojax.results.RunWriter` one frame at a time, as `Tracker.run`'s `on_frame` would feed it. Prints a markdown
table of the milliseconds per `append` (records in place, running summary; summary.json and summary.csv
replaced at most once a second, the default, or after every frame) for frames 1–100 and 1901–2000, the cost of
closing the run, the machine and the git commit.

    python experiments/bench_records.py [--frames 2000] [--trials 5] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from apsojax import FrameRecord
from apsojax.body import BodyDims
from apsojax.config import load_config
from apsojax.results import RunWriter, git_commit, machine, read_run
from apsojax.track import Memory

STEPS = 12


def record(rng, trials: int, truth) -> FrameRecord:
    return FrameRecord(
        pose=rng.normal(size=(trials, 31)).astype(np.float32),
        joints=(truth + rng.normal(0, 20, (trials, 15, 3))).astype(np.float32),
        fitness=rng.uniform(0.5, 0.7, trials).astype(np.float32),
        quality=rng.uniform(1.2, 1.5, (trials, STEPS)).astype(np.float32),
        start_level=rng.integers(0, 3, (trials, STEPS)).astype(np.int32),
        repeats=rng.integers(0, 2, (trials, STEPS)).astype(np.int32),
        evaluations=np.full(trials, 7321, np.int32),
        result=rng.integers(0, 2, (trials, STEPS)).astype(np.int32),
        next_level=rng.integers(0, 3, (trials, STEPS)).astype(np.int32),
        views=np.ones((trials, 4), bool),
        lost=np.zeros(trials, bool),
        recovered=np.zeros(trials, bool),
        fitness_z=rng.normal(size=trials).astype(np.float32),
        memory=rng.normal(size=(trials, Memory.zeros(STEPS).flat().shape[0])).astype(np.float32),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="run folder to write (default: a temporary one)")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 300, (a.frames + 1, 15, 3)).astype(np.float32)
    # records made beforehand: the loop times the writer alone
    records = [record(rng, a.trials, truth[f]) for f in range(1, a.frames + 1)]
    k = min(100, a.frames // 2)
    print(f"Machine: {machine()}; commit {git_commit()}.\n")
    print(f"| {a.frames}-frame, {a.trials}-trial run | frames | median ms/frame | mean ms/frame | max ms/frame |")
    print("|---|---|---:|---:|---:|")
    for every, what in ((1.0, "summary at most once a second (default)"), (0.0, "summary after every frame")):
        ms, close_ms = write(records, truth, a, every)
        for name, x in ((f"1–{k}", ms[:k]), (f"{a.frames - k + 1}–{a.frames}", ms[-k:])):
            print(f"| {what} | {name} | {np.median(x):.3f} | {x.mean():.3f} | {x.max():.3f} |")
        print(f"| {what} | closing the run | {close_ms:.1f} | | |")
    return 0


def write(records, truth, a, every: float) -> tuple[np.ndarray, float]:
    """Milliseconds per append, and to close the run."""
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp) / "run"
        ms = np.empty(a.frames)
        w = RunWriter(
            out,
            a.frames,
            ground_truth=truth,
            meta={"method": "apso"},
            config=load_config(),
            body=BodyDims(),
            summary_every=every,
        )
        for i, rec in enumerate(records):
            t0 = time.perf_counter()
            w.append(i + 1, rec, 0.3)
            ms[i] = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        w.close()
        close_ms = 1e3 * (time.perf_counter() - t0)
        assert read_run(out).result.joints.shape == (a.trials, a.frames, 15, 3)
    return ms, close_ms


if __name__ == "__main__":
    raise SystemExit(main())
