"""Benchmark: fitness evaluations per second on the bundled example walk (4 views, real observations of frame 0).

For the default fitness (symmetric silhouette, 2d sampler), the paper's (one-directional silhouette, §4.3) and
the 3d surface-point sampler, at a swarm of 10 (the paper's) and of 1000 particles. Prints a markdown table,
the image samples one evaluation reads per view, the machine and the timing method.

    python experiments/bench_fitness.py [--swarms 10 1000] [--min-seconds 1.0]

Timing: the jitted `apsojax.fitness.evaluate` (whole-body scoring, ``seg_weights=None``) is compiled once by a
first call (reported separately), then called repeatedly on the same swarm with `jax.block_until_ready`
after each call; the table shows the median call time over the repeats (at least 5, and enough to fill
``--min-seconds``) and evaluations/s = swarm size / median.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from apsojax import Tracker, TrackerConfig
from apsojax.fitness import FitnessConfig, evaluate
from apsojax.hierarchy import hpso_hierarchy
from apsojax.ik import initial_pose
from apsojax.results import git_commit, machine
from apsojax.sequence import load_sequence

EXAMPLE = Path(__file__).resolve().parents[1] / "apsojax" / "data" / "example_walk"
CONFIGS = {
    "default (symmetric, 2d)": FitnessConfig(),
    "paper (silhouette=paper, 2d)": FitnessConfig(silhouette="paper"),
    "3d sampler (symmetric, 3d)": FitnessConfig(sampler="3d"),
}
SEED = 0


def samples(cfg: FitnessConfig, model) -> tuple[int, int, int]:
    """Per view and evaluation: `samples_per_view()` (silhouette + edge), the samples the kernel's layout
    actually reads (from the model's sample arrays), and the coverage samples (symmetric term only)."""
    S = model.seg_area.shape[0]
    sil = S * model.grid_u.shape[0] if cfg.sampler == "2d" else S * model.surf_u.shape[0]
    edge = S * 2 * model.edge_u.shape[0]
    return cfg.samples_per_view(), sil + edge, cfg.coverage_points if cfg.silhouette == "symmetric" else 0


def swarm_around(pose0, n: int, key) -> jnp.ndarray:
    """``n`` poses uniform in the HPSO search box (Table 2 half-ranges at A = 2) around ``pose0``."""
    h = hpso_hierarchy()
    half = np.zeros(31, np.float32)
    valid = np.asarray(h.dof_valid)
    half[np.asarray(h.dof_index)[valid]] = np.asarray(h.half_range)[valid]
    u = jax.random.uniform(key, (n, 31), minval=-1.0, maxval=1.0)
    return jnp.asarray(pose0, jnp.float32) + u * jnp.asarray(half)


def time_calls(fn, min_seconds: float, min_repeats: int = 5) -> tuple[float, list[float], np.ndarray]:
    t0 = time.perf_counter()
    first = jax.block_until_ready(fn())  # compiles
    compile_s = time.perf_counter() - t0
    times: list[float] = []
    while len(times) < min_repeats or sum(times) < min_seconds:
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return compile_s, times, np.asarray(first)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequence", default=str(EXAMPLE))
    ap.add_argument("--swarms", type=int, nargs="+", default=[10, 1000])
    ap.add_argument("--min-seconds", type=float, default=1.0, help="time each row for at least this long")
    args = ap.parse_args()

    seq = load_sequence(args.sequence)
    gt0 = np.asarray(seq.ground_truth[0], np.float32)
    # the body at frame 0: neutral pose at the ground-truth pelvis, turned to the hips' heading (no IK compile)
    pose0 = initial_pose(jnp.asarray(gt0), seq.up)
    rows = []
    for name, fcfg in CONFIGS.items():
        tracker = Tracker.for_sequence(seq, TrackerConfig(fitness=fcfg), calibrate=False)
        obs = tracker.observations(seq, 0)
        for n in args.swarms:
            poses = swarm_around(pose0, n, jax.random.key(SEED))
            fn = lambda: evaluate(tracker.model, tracker.cameras, obs, poses, None, fcfg)  # noqa: E731
            compile_s, times, f = time_calls(fn, args.min_seconds)
            assert f.shape == (n,) and np.all(np.isfinite(f)), "fitness must be finite for every particle"
            med = statistics.median(times)
            sv, read, cov = samples(fcfg, tracker.model)
            rows.append((name, n, sv, read, cov, compile_s, len(times), med, n / med))
            print(f"  {name:30s} swarm {n:5d}: {med * 1e3:9.3f} ms/call, {n / med:12.0f} evals/s", flush=True)

    print(
        f"\nSequence {seq.name}: {seq.cameras.n} views, observations of frame 0 (Tracker.observations, no radius "
        f"calibration); poses uniform in the HPSO search box around the frame-0 pelvis (seed {SEED})."
    )
    print(f"Machine: {machine()}; commit {git_commit()}.")
    print(
        "Timing: `apsojax.fitness.evaluate` (eqx.filter_jit, whole-body scoring) compiled once by a first call "
        "(column 'compile s', which includes that call), then repeated calls each followed by "
        "jax.block_until_ready; median over the repeats.\n"
    )
    print(
        "| fitness | swarm | samples_per_view() | read/view (sil+edge) | + coverage/view | compile s | repeats "
        "| median ms/call | evals/s | µs/eval |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, n, sv, read, cov, cs, reps, med, eps in rows:
        print(
            f"| {name} | {n} | {sv} | {read} | {cov} | {cs:.1f} | {reps} | {med * 1e3:.3f} | {eps:,.0f} "
            f"| {1e6 / eps:.1f} |"
        )
    for name, fcfg in CONFIGS.items():
        if fcfg.sampler == "2d":
            along, across, e = fcfg.grid()
            detail = f"2d grid {along}×{across} per segment + 2×{e} outline samples, 18 segments"
        else:
            _, _, e = fcfg.grid()
            detail = f"{fcfg.surface_points} surface points + 2×{e} outline samples per segment, 18 segments"
        print(
            f"- {name}: {detail}"
            + (f"; {fcfg.coverage_points} coverage points" if fcfg.silhouette == "symmetric" else "")
        )


if __name__ == "__main__":
    main()
