"""Issue 3's acceptance run: HPSO and APSO on the bundled example walk, 5 trials each, default and
paper-faithful configurations. Prints a markdown table (`apsojax.results.table`: error and overlap as mean ± std
across trials, worst frame, evaluations, repeats, truncated searches and seconds per frame), the machine and
the commit; ``--json`` writes each row's `apsojax.results.summarise`.

    python experiments/track_example.py [--trials 5] [--configs default paper] [--methods hpso apso]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from apsojax import FitnessConfig, Tracker, TrackerConfig, load_sequence
from apsojax.results import git_commit, machine, summarise, table, write_json

EXAMPLE = Path(__file__).resolve().parents[1] / "apsojax" / "data" / "example_walk"
CONFIGS = {
    "default": dict(fitness=FitnessConfig(silhouette="symmetric"), scoring="placed"),
    "paper": dict(fitness=FitnessConfig(silhouette="paper"), scoring="whole"),
    "symmetric+whole": dict(fitness=FitnessConfig(silhouette="symmetric"), scoring="whole"),
    "paper+placed": dict(fitness=FitnessConfig(silhouette="paper"), scoring="placed"),
    "default+velocity": dict(fitness=FitnessConfig(silhouette="symmetric"), scoring="placed", predict="velocity"),
    # the paper's search space too: the joint limits alone bound each step's search (TrackerParams.bound_factor)
    "paper+limits": dict(fitness=FitnessConfig(silhouette="paper"), scoring="whole"),
}
BOUND_FACTOR = {"paper+limits": float("inf")}  # configurations whose search bounds differ from the default (2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequence", default=str(EXAMPLE))
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--configs", nargs="+", default=["default", "paper"], choices=sorted(CONFIGS))
    ap.add_argument("--methods", nargs="+", default=["hpso", "apso"])
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument(
        "--sequential",
        action="store_true",
        help="run the trials one after another (single-trial program) instead of one vmapped batch",
    )
    args = ap.parse_args()
    seq = load_sequence(args.sequence)
    truth = np.asarray(seq.ground_truth)
    rows = []
    for cname in args.configs:
        for method in args.methods:
            cfg = TrackerConfig(method=method, **CONFIGS[cname])
            tr = Tracker.for_sequence(seq, cfg)
            if cname in BOUND_FACTOR:
                tr.params = eqx.tree_at(lambda p: p.bound_factor, tr.params, jnp.float32(BOUND_FACTOR[cname]))
            t0 = time.perf_counter()
            res = tr.run(seq, trials=args.trials, seed=args.seed, batch=not args.sequential)
            wall = time.perf_counter() - t0
            s = summarise(res, truth[res.frames])
            err = res.errors(truth[res.frames])  # (trials, frames)
            row = dict(
                config=cname,
                method=method,
                sequential=args.sequential,
                wall_seconds=wall,
                summary=s,
                per_frame_error_mm=err.mean(0),
            )
            rows.append(row)
            print(json.dumps({k: row[k] for k in ("config", "method")} | {"error_mm": s["error_mm"]}), flush=True)
    how = "run one after another" if args.sequential else "batched in one call per frame"
    print(
        f"\nMachine: {machine()}; commit {git_commit()}; sequence {seq.name}, {len(res.frames)} tracked frames, "
        f"{args.trials} trials {how} (seconds per frame are for all trials together, compilation excluded).\n"
    )
    print(table([({"config": r["config"], "method": r["method"].upper()}, r["summary"]) for r in rows], "trials"))
    if args.json:
        write_json(args.json, rows)


if __name__ == "__main__":
    main()
