"""Two-process `jax.distributed` run on CPU (coordinator on 127.0.0.1) vs a single-process run of all trials.

    python two_process.py worker PROCESS_ID PORT OUT   # JAX_PLATFORMS=cpu, one CPU device per process
    python two_process.py reference OUT                # JAX_PLATFORMS=cpu, one CPU device, no jax.distributed

A worker tracks its block of the 4 trials (2 each) on its one device with `apsojax.distributed.run_distributed`
and saves the gathered 4-trial result to OUT/worker<id>.npz. The reference tracks the same 4 trials in one
process: `Tracker.init(pose0, 4, seed)` (the single-process keys, fold_in(key(seed), i)) run by `Tracker.run`
as two programs of 2 trials (trials 0-1, then 2-3), saved to OUT/reference.npz. Every
program runs the same batch shape (2 trials on one device), so the same float operations run and the results
must agree bit for bit; a 4-trial batch differs (by ~0.05 in a pose here: XLA vectorises another shape
differently). The reference also saves `Tracker.run(trials=2)` and a one-process `run_distributed(trials=2)`,
which must equal its trials 0-1. Each process prints one JSON line; tests/test_distributed.py compares.
"""

import json
import sys
import warnings
from pathlib import Path

import jax

jax.config.update("jax_numpy_dtype_promotion", "strict")  # as the suite (tests/conftest.py)
# Half the compile time (the suite's budget); every process compiles alike, so the comparison is unchanged
# (it holds bit for bit with XLA's optimisations on too, in twice the time).
jax.config.update("jax_disable_most_optimizations", True)
warnings.simplefilter("error")

TRIALS, SEED, STOP = 4, 3, 3  # frames 1 and 2


def tracker_and_sequence():
    import apsojax
    from apsojax import Tracker, TrackerConfig
    from apsojax.fitness import FitnessConfig

    seq = apsojax.load_sequence(apsojax.EXAMPLE)
    cfg = TrackerConfig(
        method="hpso", n_particles=4, fitness=FitnessConfig(surface_points=100, edge_points=100, coverage_points=32)
    )
    return Tracker.for_sequence(seq, cfg, calibrate=False), seq


def start_pose(seq):
    """A neutral pose at frame 0's pelvis and heading (no IK to compile: this test is about distribution)."""
    import numpy as np

    from apsojax.ik import initial_pose

    return np.asarray(initial_pose(np.asarray(seq.ground_truth[0]), seq.up))


def save(path, result):
    import numpy as np

    np.savez(path, **{k: np.asarray(v) for k, v in result._asdict().items()})


def worker(pid: int, port: int, out: Path) -> dict:
    jax.distributed.initialize(
        coordinator_address=f"127.0.0.1:{port}",
        num_processes=2,
        process_id=pid,
        initialization_timeout=60,
        heartbeat_timeout_seconds=30,
        shutdown_timeout_seconds=30,
    )
    from apsojax.distributed import run_distributed, trial_blocks

    tr, seq = tracker_and_sequence()
    res = run_distributed(tr, seq, start_pose(seq), trials=TRIALS, seed=SEED, stop=STOP)
    save(out / f"worker{pid}.npz", res)
    info = {
        "process_index": jax.process_index(),
        "process_count": jax.process_count(),
        "devices": len(jax.devices()),
        "local_devices": len(jax.local_devices()),
        "block": list(trial_blocks(TRIALS, jax.process_count())[jax.process_index()]),
        "trials": int(res.poses.shape[0]),
    }
    jax.distributed.shutdown()
    return info


def reference(out: Path) -> dict:
    import numpy as np

    from apsojax.distributed import run_distributed
    from apsojax.results import TrackResult

    tr, seq = tracker_and_sequence()
    pose0 = start_pose(seq)
    state = tr.init(pose0, TRIALS, SEED)  # the single-process keys: fold_in(key(seed), i), i = 0..3
    halves = [
        tr.run(seq, stop=STOP, state=jax.tree.map(lambda a: a[b], state), progress=False)
        for b in (slice(0, 2), slice(2, 4))
    ]
    both = [np.concatenate(f) for f in zip(*(h[:-2] for h in halves))]
    save(out / "reference.npz", TrackResult(*both, seconds=halves[0].seconds, frames=halves[0].frames))
    save(out / "run_2.npz", tr.run(seq, pose0, trials=2, seed=SEED, stop=STOP, progress=False))
    save(out / "distributed_2.npz", run_distributed(tr, seq, pose0, trials=2, seed=SEED, stop=STOP))
    return {"process_count": jax.process_count(), "devices": len(jax.devices())}


if __name__ == "__main__":
    mode, *args = sys.argv[1:]
    if mode == "worker":
        info = worker(int(args[0]), int(args[1]), Path(args[2]))
    else:
        info = reference(Path(args[0]))
    print(json.dumps(info), flush=True)
