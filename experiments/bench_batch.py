"""Benchmark: the compiled HPSO frame with K trials batched (one vmapped program), on whatever device JAX has.

    python experiments/bench_batch.py [--trials 1 32 256 1024] [--method hpso] [--min-seconds 2]
                                      [--out FILE.md] [--json FILE.json]

On the bundled example (4 views, 640×480; body from frame 0's joints, no radius calibration; default
configuration): ``Tracker.step`` on frame 1's observations from K trials at the IK of frame 0 (keys
``fold_in(key(0), i)``), the trials sharded over the visible devices when there are several
(`apsojax.driver.trial_mesh`). The first call compiles; then the same call is repeated (at least 3 times and
``--min-seconds``), each followed by `jax.block_until_ready`. Reported per K: ms per call (median), frames/s
summed over the batch (K / median), fitness evaluations per frame (mean over the trials), compile seconds
(first call − median), and the machine and commit. Prints a markdown table (also to ``--out``). On a 2-core CPU
use small counts (``--trials 1 8``); the GPU check (`experiments/gpu_check.sh`) runs 1, 32, 256 and 1024.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

import apsojax
from apsojax import Tracker, TrackerConfig
from apsojax.driver import trial_mesh
from apsojax.results import git_commit, machine

FRAME = 1  # observations of this frame; the search starts from the IK of the frame before
SEED = 0
TARGET = 1000  # HPSO frames/s summed over a batch on one H100 (issue 12)


def time_batch(tracker: Tracker, obs, pose0, trials: int, min_seconds: float) -> dict:
    states = tracker.init(pose0, trials, SEED)
    mesh = trial_mesh(trials)
    t0 = time.perf_counter()
    _, rec = jax.block_until_ready(tracker.step(states, obs, mesh))
    first = time.perf_counter() - t0
    times: list[float] = []
    while len(times) < 3 or sum(times) < min_seconds:
        t0 = time.perf_counter()
        jax.block_until_ready(tracker.step(states, obs, mesh))
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {
        "trials": trials,
        "devices": 1 if mesh is None else int(mesh.devices.size),
        "calls": len(times),
        "ms_per_call": 1e3 * med,
        "ms_per_call_min": 1e3 * min(times),
        "frames_per_s": trials / med,
        "evaluations_per_frame": float(np.mean(np.asarray(rec.evaluations))),
        "compile_s": first - med,
    }


def table(rows: list[dict]) -> str:
    lines = [
        "| trials batched | devices | ms per call (median) | frames/s summed over the batch | evaluations / frame "
        "| compile s | calls timed |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['trials']} | – | failed: {r['error']} | – | – | – | – |")
            continue
        lines.append(
            f"| {r['trials']} | {r['devices']} | {r['ms_per_call']:.1f} | {r['frames_per_s']:.1f} "
            f"| {r['evaluations_per_frame']:.0f} | {r['compile_s']:.1f} | {r['calls']} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, nargs="+", default=[1, 32, 256, 1024], help="batch sizes K")
    ap.add_argument("--method", default="hpso", choices=["hpso", "apso", "pso"])
    ap.add_argument("--min-seconds", type=float, default=2.0, help="time each K for at least this long")
    ap.add_argument("--out", type=Path, default=None, help="also write the markdown here")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    a = ap.parse_args(argv)

    t_all = time.perf_counter()
    seq = apsojax.load_sequence(apsojax.EXAMPLE)
    tracker = Tracker.for_sequence(seq, TrackerConfig(method=a.method), calibrate=False)
    obs = tracker.observations(seq, FRAME)
    pose0 = np.asarray(tracker.pose_from_ground_truth(seq, FRAME - 1), np.float32)
    rows = []
    for k in a.trials:
        print(f"bench_batch: {k} trial(s) ...", file=sys.stderr, flush=True)
        try:
            rows.append(time_batch(tracker, obs, pose0, k, a.min_seconds))
        except jax.errors.JaxRuntimeError as e:  # e.g. out of device memory: report it, go on
            rows.append({"trials": k, "error": str(e).splitlines()[0][:200]})
        print(f"bench_batch: {rows[-1]}", file=sys.stderr, flush=True)
    best = max((r["frames_per_s"] for r in rows if "error" not in r), default=float("nan"))
    md = "\n".join(
        [
            f"## Batched {a.method.upper()} frames (`python experiments/bench_batch.py --trials "
            f"{' '.join(map(str, a.trials))} --method {a.method}`)",
            "",
            f"- Machine: {machine()}; devices: {', '.join(str(d) for d in jax.devices())}.",
            f"- Commit: {git_commit()}.",
            f"- `Tracker.step` on the example's frame {FRAME} from the IK of frame {FRAME - 1}, default "
            f"configuration ({a.method}), K trials in one vmapped program; median of ≥ 3 calls and ≥ "
            f"{a.min_seconds:g} s after the compiling call.",
            "",
            table(rows),
            "",
            f"Best: {best:.1f} frames/s summed over a batch (target on one H100: ≥ {TARGET}). "
            f"Took {time.perf_counter() - t_all:.0f} s in all.",
        ]
    )
    print(md)
    if a.out:
        a.out.write_text(md + "\n")
    if a.json:
        a.json.write_text(
            json.dumps({"machine": machine(), "commit": git_commit(), "method": a.method, "rows": rows}, indent=1)
            + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
