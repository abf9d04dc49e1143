"""The paper's HPSO vs APSO comparison (Ivekovic et al. 2010, §7.1: Table 3, Table 4, Fig. 3) on walk, jog and
punch sequences rendered from CMU mocap with a body unlike the tracked model (`apsojax.synth`).

    python experiments/paper_comparison.py                      # 50 frames (jog: its 44), 5 trials, HPSO + APSO
    python experiments/paper_comparison.py --methods hpso apso pso --sequences walk punch
    python experiments/paper_comparison.py --quick              # 4 frames, 1 trial, tiny swarm: a smoke test

Sequences are rendered once and cached under `--work` (default `experiments/_work`, which gets a
`.gitignore` of its own). All trials of a method run batched, one compiled call per frame. As in the paper,
APSO's thresholds τ0, τ1 come from the ground-truth poses of the walk (`--thresholds walk`) and are used for
every sequence. Writes a markdown report to `--out` (default `experiments/paper_comparison.md`; with
`--quick`, `<work>/paper_comparison_quick.md`) with Fig. 3-style PNGs in a folder beside it.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from apsojax import FitnessConfig, Thresholds, Tracker, TrackerConfig, derive_thresholds, load_sequence, viz
from apsojax.results import git_commit, machine, summarise, table, write_json
from apsojax.synth import sequence_from_bvh

ROOT = Path(__file__).resolve().parents[1]
CMU = ROOT / "apsojax" / "data" / "cmu"
DEFAULT_OUT = ROOT / "experiments" / "paper_comparison.md"
# name -> (clip, first BVH file frame): the walk and jog from their start, the punch from its first punch.
SEQUENCES = {
    "walk": ("02_01", 1),
    "jog": ("02_03", 1),
    "punch": ("02_05", 81),
}
TINY = dict(n_particles=4, fitness=FitnessConfig(surface_points=100, edge_points=100, coverage_points=32))

# The paper's numbers (Lee walk: Table 3; Surrey sequences: Table 4, real images, 10 cameras).
PAPER = {
    "lee_walk": {"hpso": (52.5, 11.7), "apso": (50.8, 10.4), "time_min": {"hpso": 95, "apso": 65}},
    "overlap": {"jon walk": (1.38, 1.39), "tony kick": (1.29, 1.31), "tony punch": (1.32, 1.34)},
}


# NOTE: "low" clutter, as in the bundled example. Measured with the renderer's first palette (dark trousers):
# with "high" clutter (rectangles of any grey from 40 to 220) HPSO ended at 195 mm on the walk, with "low"
# clutter at 295 mm — the dark, flat legs over a smooth plate look exactly like a cast shadow and
# background subtraction removed them (see `render._BASE_GREY`, since made lighter than the plates).
CLUTTER = "low"


def make_sequence(name: str, work: Path, frames: int, seed: int, progress: bool):
    """The cached sequence for `name` (rendered on first use)."""
    clip, start = SEQUENCES[name]
    folder = work / "sequences" / f"{name}_{clip}_s{start}_f{frames}_seed{seed}_{CLUTTER}"
    if (folder / "sequence.yaml").is_file():
        return load_sequence(folder)
    return sequence_from_bvh(
        CMU / f"{clip}.bvh",
        folder,
        start=start,
        max_frames=frames,
        seed=seed,
        name=f"{name}_{clip}",
        clutter=CLUTTER,
        progress=progress,
    )


def run_method(seq, method: str, base: TrackerConfig, thresholds, trials: int, seed: int, progress: bool):
    cfg = dataclasses.replace(base, method=method)
    tracker = Tracker.for_sequence(seq, cfg, thresholds=thresholds if method == "apso" else None)
    t0 = time.perf_counter()
    res = tracker.run(seq, trials=trials, seed=seed, progress=progress)
    return res, time.perf_counter() - t0


def _pct_change(a: float, b: float) -> float:
    """`a` relative to `b`, in percent (−30: 30% less)."""
    return 100.0 * (a / b - 1.0)


def comparison_paragraph(summaries: dict[str, dict[str, dict]]) -> str:
    """What our numbers say next to the paper's (`apsojax.results.summarise` per sequence and method)."""
    out = []
    pw = PAPER["lee_walk"]
    paper_saving = -_pct_change(pw["time_min"]["apso"], pw["time_min"]["hpso"])
    if "walk" in summaries and {"hpso", "apso"} <= set(summaries["walk"]):
        h, a = summaries["walk"]["hpso"]["error_mm"], summaries["walk"]["apso"]["error_mm"]
        out.append(
            f"On the walk, HPSO's mean error is {h['mean']:.1f} ± {h['std_across_frames']:.1f} mm and APSO's "
            f"{a['mean']:.1f} ± {a['std_across_frames']:.1f} mm (± the std across frames, over every frame of every "
            f"trial; paper, Lee walk at 30 fps: HPSO {pw['hpso'][0]} ± {pw['hpso'][1]} mm, APSO {pw['apso'][0]} ± "
            f"{pw['apso'][1]} mm)."
        )
    savings = []
    for name, s in summaries.items():
        if {"hpso", "apso"} <= set(s):
            a, h = s["apso"], s["hpso"]
            savings.append(
                f"{name}: time per frame {_pct_change(a['seconds_per_frame'], h['seconds_per_frame']):+.0f}%, "
                f"evaluations {_pct_change(a['evaluations_per_frame'], h['evaluations_per_frame']):+.0f}%, "
                f"error {a['error_mm']['mean'] - h['error_mm']['mean']:+.1f} mm"
            )
    if savings:
        out.append(
            "APSO relative to HPSO, per sequence: " + "; ".join(savings) + f". The paper reports about "
            f"{paper_saving:.0f}% less time on the Lee walk (1 h 35 min vs 1 h 05 min for 5 trials) and 7–17% "
            "on the Surrey sequences (Table 4), with the same or slightly better accuracy."
        )
    overlaps = [f"{name} {m.upper()} {s[m]['overlap']['mean']:.2f}" for name, s in summaries.items() for m in s]
    if overlaps:
        lo, hi = min(v[0] for v in PAPER["overlap"].values()), max(v[1] for v in PAPER["overlap"].values())
        out.append(
            f"Overlaps (2 − fitness): {', '.join(overlaps)}; the paper's Table 4 gives {lo:.2f}–{hi:.2f} on the "
            "Surrey sequences. The absolute values are not comparable: those are real colour images from 10 "
            "cameras with their own silhouettes and edges, ours 4 synthetic grey views with a cluttered "
            "background, and our fitness variant and sampling differ (see `apsojax.fitness`)."
        )
    out.append(
        "Caveats: our sequences are synthetic (CMU mocap drawn with cones whose radii and shapes differ from "
        "the tracked model's, so no pose explains the images exactly) and the ground truth is the mocap, which "
        "the cone model cannot reproduce to better than the IK residual recorded in each sequence's README; "
        "our times are for all trials batched on one device, the paper's for one trial at a time in MATLAB."
    )
    return "\n\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "experiments" / "_work", help="sequence cache and scratch")
    ap.add_argument("--out", type=Path, default=None, help="markdown report (default experiments/paper_comparison.md)")
    ap.add_argument("--frames", type=int, default=50, help="frames per sequence (capped at the clip's length)")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES), choices=list(SEQUENCES))
    ap.add_argument("--methods", nargs="+", default=["hpso", "apso"], choices=["hpso", "apso", "pso"])
    ap.add_argument(
        "--thresholds",
        choices=["walk", "bundled", "own"],
        default="walk",
        help="APSO's τ0/τ1: from the walk's ground truth (the paper's way), the bundled example's, "
        "or each sequence's own",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="4 frames, 1 trial, a tiny swarm: checks the pipeline")
    ap.add_argument("--json", type=Path, default=None, help="also write every summary here")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.trials = min(args.frames, 4), 1
    out = args.out or (args.work / "paper_comparison_quick.md" if args.quick else DEFAULT_OUT)
    figs = out.with_name(out.stem + "_figs")
    args.work.mkdir(parents=True, exist_ok=True)
    (args.work / ".gitignore").write_text("# scratch of experiments/paper_comparison.py\n*\n")
    progress = not args.no_progress
    base = TrackerConfig(**TINY) if args.quick else TrackerConfig()
    t_start = time.perf_counter()

    seqs = {name: make_sequence(name, args.work, args.frames, args.seed, progress) for name in args.sequences}
    walk_thresholds = None
    if "apso" in args.methods and args.thresholds == "walk":
        walk = seqs.get("walk") or make_sequence("walk", args.work, args.frames, args.seed, progress)
        cached = args.work / f"thresholds_{walk.path.name}{'_quick' if args.quick else ''}.yaml"
        if cached.is_file():
            walk_thresholds = Thresholds.from_yaml(cached)
        else:
            tracker = Tracker.for_sequence(walk, dataclasses.replace(base, method="apso"))
            walk_thresholds = derive_thresholds(tracker, walk, progress=progress)
            walk_thresholds.to_yaml(cached)

    summaries: dict[str, dict[str, dict]] = {}
    walls: dict[tuple[str, str], float] = {}
    figures: dict[str, list[Path]] = {}
    for name, seq in seqs.items():
        thresholds: Thresholds | None = None
        if args.thresholds == "walk":
            thresholds = walk_thresholds
        elif args.thresholds == "own" and "apso" in args.methods:
            thresholds = derive_thresholds(
                Tracker.for_sequence(seq, dataclasses.replace(base, method="apso")), seq, progress=progress
            )
        results = {}
        for method in args.methods:
            res, wall = run_method(seq, method, base, thresholds, args.trials, args.seed, progress)
            results[method] = res
            s = summarise(res, np.asarray(seq.ground_truth)[res.frames])
            summaries.setdefault(name, {})[method] = s
            walls[name, method] = wall
            print(json.dumps({"sequence": name, "method": method, "error_mm": s["error_mm"]}), flush=True)
        truth = np.asarray(seq.ground_truth)[results[args.methods[0]].frames]
        errors = {m: r.errors(truth) for m, r in results.items()}
        frames = results[args.methods[0]].frames
        figures[name] = [
            viz.plot_error(
                errors, frames, figs / f"{name}_error.png", title=f"{name} ({seq.name}): mean joint error per frame"
            )
        ]
        if "apso" in results:
            figures[name].append(viz.plot_inertia(results["apso"].start_level, frames, figs / f"{name}_inertia.png"))

    total = time.perf_counter() - t_start
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report(args, seqs, summaries, figures, out, total, walk_thresholds), encoding="utf-8")
    if args.json:
        rows = [
            {"sequence": n, "method": m, "wall_seconds": walls[n, m], "summary": s}
            for n, per in summaries.items()
            for m, s in per.items()
        ]
        write_json(args.json, rows)
    print(f"wrote {out}", file=sys.stderr)


def report(args, seqs, summaries, figures, out: Path, total: float, walk_thresholds) -> str:
    first = next(iter(seqs.values()))
    cfg = (
        "tiny (--quick: 4 particles, 100 + 100 fitness samples)"
        if args.quick
        else "the paper's (10 particles, A = 2, w0/w1/w2 = 0.5/1.2/2.0, stop at w = 0.1)"
    )
    thr = {
        "walk": "derived from the ground-truth poses of the walk, used for every sequence, as the paper did with "
        "the Lee walk",
        "bundled": "the bundled ones (derived on apsojax's example walk)",
        "own": "derived from each sequence's own ground truth",
    }[args.thresholds]
    lines = [
        "# HPSO vs APSO on sequences rendered from CMU mocap (Ivekovic et al. 2010, §7.1)",
        "",
        f"Generated by `python experiments/{Path(__file__).name} {' '.join(sys.argv[1:])}` on "
        f"{datetime.date.today().isoformat()} in {total / 60:.1f} min.",
        "",
        f"- Machine: {machine()}; commit {git_commit()}.",
        f"- Trials: {args.trials} per method, all trials of a method batched (one compiled call per frame); "
        f"seed {args.seed}. Seconds per frame are for the whole batch, compilation (the first frame) excluded.",
        f"- Configuration: {cfg}; APSO thresholds {thr}.",
        f"- Sequences: {first.cameras.n} views {first.image_size[0]}x{first.image_size[1]}, rendered by "
        "`apsojax.synth.sequence_from_bvh` (cluttered background, noise, blur; the drawn body's radii, torso, "
        "hands, feet and head differ from the tracked model; ground truth = the mocap joints). Each tracks "
        "from the IK fit of its frame 0.",
        "",
        "## Results",
        "",
        "± is the std across frames (over every frame of every trial, as the paper's Table 3); the per-sequence "
        "tables below give the std across trials (of the per-trial means).",
        "",
        table(
            [
                ({"sequence": n, "frames": s["frames"], "method": m.upper()}, s)
                for n, per in summaries.items()
                for m, s in per.items()
            ],
            spread="frames",
        ),
    ]
    lines += ["", "Per sequence, ± across trials:", ""]
    for name, per in summaries.items():
        seq = seqs[name]
        rows = [({"method": m.upper(), "trials": s["trials"]}, s) for m, s in per.items()]
        lines += [f"### {name}: {seq.name}", "", f"Source: {seq.source}.", "", table(rows, spread="trials"), ""]
        for fig in figures.get(name, []):
            lines.append(f"![{fig.stem}]({os.path.relpath(fig, out.parent)})")
        lines.append("")
    lines += ["## Compared with the paper", "", comparison_paragraph(summaries), ""]
    paper = PAPER["lee_walk"]
    lines += [
        "Paper's numbers: Table 3 (Lee walk, 30 fps, 4 grey cameras 640x480, 5 trials): HPSO "
        f"{paper['hpso'][0]} ± {paper['hpso'][1]} mm in 1 h 35 min, APSO {paper['apso'][0]} ± {paper['apso'][1]} mm "
        "in 1 h 05 min. Table 4 (Surrey, overlap 2 − fitness, bigger is better): Jon walk 1.38 / 1.39, Tony kick "
        "1.29 / 1.31, Tony punch 1.32 / 1.34 (HPSO / APSO).",
        "",
    ]
    if walk_thresholds is not None:
        lines += ["## APSO thresholds used", "", "| step | τ0 | τ1 |", "|---|---|---|"]
        t = walk_thresholds
        for n, a, b in zip(t.steps or [str(i + 1) for i in range(len(t.tau0))], t.tau0, t.tau1):
            lines.append(f"| {n} | {a:.3f} | {b:.3f} |")
        lines.append("")
    lines += [
        "Motion data: CMU Graphics Lab Motion Capture Database. The data used in this project was obtained "
        "from mocap.cs.cmu.edu. The database was created with funding from NSF EIA-0196217.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
