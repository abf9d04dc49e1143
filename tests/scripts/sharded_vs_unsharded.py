"""Run under XLA_FLAGS=--xla_force_host_platform_device_count=4: sharded trials/chunks equal unsharded runs.

Prints one JSON line with the comparisons; the test (tests/test_sharding.py) checks them. Every program here
vmaps over one trial per device, the same batch shape as the single-device reference runs, so the same float
operations run and the results must agree exactly.
"""

import json
import sys
from pathlib import Path

import jax
import numpy as np

import apsojax
from apsojax import Tracker, TrackerConfig
from apsojax.driver import trial_mesh
from apsojax.fitness import FitnessConfig
from apsojax.sequence import load_sequence

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import count_compiles, frame_compiles  # noqa: E402

# The suite's budget: less compile time. Both sides of every comparison are compiled alike, so the equalities
# are unchanged (as in two_process.py).
jax.config.update("jax_disable_most_optimizations", True)

seq = load_sequence(apsojax.EXAMPLE)
# the flat PSO (one step, 8 particles): what is tested is the trials' and chunks' placement on the devices, which
# is the same for every method; the 12-step hierarchy only adds compile time here
cfg = TrackerConfig(
    method="pso", flat_particles=8, fitness=FitnessConfig(surface_points=100, edge_points=100, coverage_points=32)
)
tr = Tracker.for_sequence(seq, cfg, calibrate=False)
one = jax.devices()[:1]
out = {"devices": len(jax.devices()), "mesh_devices": int(trial_mesh(4).devices.size)}

# 4 trials sharded over 4 devices vs the same keys one trial at a time on one device
sharded = tr.run(seq, trials=4, seed=3, stop=3, progress=False)
single = tr.run(seq, trials=4, seed=3, stop=3, progress=False, batch=False)
out["trials_pose_maxdiff"] = float(np.max(np.abs(sharded.poses - single.poses)))
out["trials_evals_equal"] = bool(np.array_equal(sharded.evaluations, single.evaluations))


# 4 chunks of frames 0..8 sharded over 4 devices vs each chunk run on its own from its first frame
with count_compiles() as counts:  # tests/helpers.py: from JAX's own compile log
    chunked = tr.run_chunks(seq, 4, trials=1, seed=5, stop=9, progress=False)
out["chunk_compilations"] = frame_compiles(counts)
bounds = np.linspace(0, 9, 5).round().astype(int)
alone = [
    tr.run(
        seq,
        trials=1,
        key=jax.random.fold_in(jax.random.key(5), c),
        start=int(a),
        stop=int(b),
        progress=False,
        devices=one,
    )
    for c, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))
]
out["chunk_frames"] = chunked.frames.tolist()
out["alone_frames"] = np.concatenate([r.frames for r in alone]).tolist()
out["chunks_pose_maxdiff"] = float(np.max(np.abs(chunked.poses - np.concatenate([r.poses for r in alone], 1))))
out["chunks_error_mm"] = float(chunked.errors(np.asarray(seq.ground_truth)[chunked.frames]).mean())
print(json.dumps(out))
