"""Robustness suite (issue 9, item 5): every bundled CMU clip, rendered by `apsojax.synth` with a body unlike the
tracked model over low clutter, plus variants with high and heavy clutter, a cast shadow and an exposure drift;
every method variant, K trials each, from frame 0's ground truth, with the default configuration a new user gets.

    python experiments/robustness.py                                  # every sequence and variant, 30 frames, 5 trials
    python experiments/robustness.py --sequences walk02 kick_left --methods hpso apso_6.2 --frames 10 --trials 2
    python experiments/robustness.py --render-only                    # render (and check) the sequences only
    python experiments/robustness.py --kept-only                      # the report of the results kept so far
    python experiments/robustness.py --variant apso_wide tracker.method=apso hpso.range_scale=1.5

Sequences are rendered once into `--data` (default `experiments/robustness_data/`, git-ignored) and each
(sequence, variant) result is kept there too (keyed by the variant's settings, frames, trials, seed and the
commit), so an interrupted run continues where it stopped and the report can be rebuilt (`--fresh`: ignore
kept results). A variant that fails on a sequence is reported as a failed row; nothing is left out.

Writes a markdown report to `--out` (default `experiments/robustness.md`) and every summary, per-trial and
per-frame error to `--json` (default: beside `--out`, `.json`).

# NOTE: the variants are data (`VARIANTS`: name -> `RunConfig` overrides, dotted keys as in a config YAML, on top
# of `--config`), so a new method or rule is one line there or a `--variant NAME KEY=VALUE ...` on the command
# line. `apso_6.2` and `hpso_paper` are the paper's methods (the bundled §6.2 thresholds, derived from the example
# walk's ground truth and reused everywhere as the paper reuses the Lee walk's; no root anchor, box growth,
# recovery, trunk or whole-body search; the steps still score the segments placed so far, `tracker.scoring`'s
# default, not the paper's whole body); `apso` and `hpso` are the library's defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import hashlib
import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np
import yaml

from apsojax.config import ConfigError, load_config
from apsojax.mocap import load_bvh, load_clip
from apsojax.results import bootstrap_difference, git_commit, machine, summarise, write_json

ROOT = Path(__file__).resolve().parents[1]
CMU = ROOT / "apsojax" / "data" / "cmu"
DEFAULT_DATA = ROOT / "experiments" / "robustness_data"
DEFAULT_OUT = ROOT / "experiments" / "robustness.md"
FPS = 30.0
LOST_MM = 100.0  # a frame whose mean joint error is above this counts as lost (issue 9's bar)
RENDER_FRAMES = 30  # every sequence is rendered this long (or --frames, if longer); --frames tracks its first frames
LEAD_IN = 10  # frames before a `peak_in` window's fastest frame
# The bundled example's exact silhouettes (kept out of the package, so a tracker cannot read them by accident).
EXAMPLE_MASKS = Path("/work/shared/data/example_walk_truth/silhouettes")

# name -> RunConfig overrides (dotted keys of a config YAML). One line per variant.
# no extras of ours: no root anchor, recovery, box growth, trunk or whole-body search, motion prior (before
# session 12 the trunk search, on by default since session 8, stayed on in these two variants)
_PAPER = {
    "tracker.anchor": "none",
    "tracker.recover": False,
    "hpso.box_growth": 0.0,
    "tracker.trunk_refine": "none",
    "tracker.body_refine": False,
    "tracker.limb_hypotheses": False,
    "hpso.motion_prior": 0.0,
}
VARIANTS: dict[str, dict] = {
    "hpso": {"tracker.method": "hpso"},  # Table 2, A = 2, with the library's defaults (anchor, growth, recovery)
    "hpso_paper": {"tracker.method": "hpso", **_PAPER},  # §5 as the paper has it
    "apso": {"tracker.method": "apso"},  # the default: online thresholds (issue 9 item 1) and the extras
    "apso_6.2": {"tracker.method": "apso", "apso.rule": "fixed", **_PAPER},  # §6 with the bundled §6.2 thresholds
    "apf": {"tracker.method": "apf"},  # annealed particle filter, HPSO's evaluations per frame (apsojax.apf)
    "pso": {"tracker.method": "pso"},  # flat 31-D PSO, HPSO's evaluations per frame
}
BASELINE = "hpso"  # differences are (every variant whose name starts with "apso") − this


@dataclasses.dataclass(frozen=True)
class Spec:
    """One suite sequence: a window of a clip (30 fps frames, 0 = the clip's first motion frame) and its looks.

    The window starts at `start`, or — with `peak_in = (a, b)` — `LEAD_IN` frames before the frame of largest
    joint speed within frames a..b-1 (the tracker starts before the fast motion; `--frames` of at least
    LEAD_IN + 2 reach it)."""

    clip: str
    motion: str
    seed: int
    start: int | None = None
    peak_in: tuple[int, int] | None = None
    clutter: str = "low"
    shadow: float = 0.0
    exposure_drift: float = 0.0
    note: str = ""
    bundled: bool = False  # the bundled example sequence itself (apsojax.EXAMPLE), not rendered here


# NOTE: the base clutter is "low". With "high" (`synth`'s default: 25-40 boxes of any grey from 40 to 220) the
# light shirt vanishes over light boxes and background subtraction loses the torso in some view (IoU 0.45-0.68
# against the exact masks on jog, punch and walk windows, against 0.96 with "low"): a loss there is in the images,
# not in the search. The clutter variants below measure that separately; the report gives each sequence's IoU.
_WALK02 = Spec("02_01", "walk", 21, start=55, clutter="low", note="another window than the example's (frames 101..217)")
_PUNCH = Spec(
    "02_05", "punch", 24, peak_in=(0, 464), clutter="low", note="the clip's fastest punch (largest joint speed)"
)
SEQUENCES: dict[str, Spec] = {
    "example": Spec(
        "02_01", "walk", 0, start=25, bundled=True, note="the bundled example as it is (capsules, its own renderer)"
    ),
    "walk02": _WALK02,
    "walk02_high": dataclasses.replace(_WALK02, clutter="high", note="walk02 with high clutter"),
    "walk02_shadow": dataclasses.replace(
        _WALK02, shadow=0.45, exposure_drift=0.1, note="walk02 with a cast shadow and an exposure drift"
    ),
    "walk07": Spec("07_01", "walk", 22, start=10, clutter="low"),
    "jog": Spec("02_03", "jog", 23, start=10, clutter="low"),
    "punch_fast": _PUNCH,
    "punch_fast_high": dataclasses.replace(_PUNCH, clutter="high", note="punch_fast with high clutter"),
    "punch_fast_heavy": dataclasses.replace(
        _PUNCH, clutter="heavy", note="punch_fast in heavy clutter (large dark and light boxes behind the person)"
    ),
    "punch_mid": Spec("02_05", "punch", 25, peak_in=(150, 180), clutter="low"),
    "punch_late": Spec("02_05", "punch", 26, peak_in=(380, 395), clutter="low"),
    "run": Spec("09_01", "run", 27, start=5, clutter="low"),
    # NOTE: 135_04 holds three front kicks, right / left / right (foot peaks near 30-fps frames 90, 140, 200,
    # feet up to ~1.2 m, 6-10 m/s); "both kicks" = one per leg: the left and the faster right one.
    "kick_right": Spec(
        "135_04", "kick", 28, peak_in=(190, 215), clutter="low", note="right front kick (the faster right one)"
    ),
    "kick_left": Spec(
        "135_04", "kick", 29, peak_in=(130, 160), clutter="low", note="left front kick (the clip's fastest joint speed)"
    ),
}


def _say(msg: str) -> None:
    print(f"[robustness] {msg}", file=sys.stderr, flush=True)


def peak_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """(F,) the largest joint speed (mm/s) of each frame (central differences)."""
    return np.linalg.norm(np.gradient(np.asarray(joints, np.float64), axis=0) * fps, axis=-1).max(-1)


def window(spec: Spec, frames: int) -> tuple[int, int]:
    """(first 30-fps frame, frames) of `spec`'s window, `frames` long or the clip's rest, whichever is shorter."""
    joints, _ = load_clip(CMU / f"{spec.clip}.bvh", fps=FPS)
    n = len(joints)
    if spec.peak_in is not None:
        a, b = spec.peak_in
        v = peak_speed(joints, FPS)
        peak = a + int(np.argmax(v[a : min(b, n)]))
        first = peak - LEAD_IN
    else:
        first = int(spec.start)
    first = max(0, min(first, n - min(frames, n)))
    return first, min(frames, n - first)


def _key(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def make_sequence(name: str, spec: Spec, frames: int, data: Path):
    """The cached sequence (rendered on first use at the DATASET.md default size, 4 views 640x480)."""
    from apsojax import EXAMPLE
    from apsojax.sequence import load_sequence
    from apsojax.synth import sequence_from_bvh

    if spec.bundled:
        return load_sequence(EXAMPLE), int(spec.start), 0.0
    first, n = window(spec, frames)
    bvh = CMU / f"{spec.clip}.bvh"
    ratio = load_bvh(bvh).fps / FPS
    start = 1 + int(round(first * ratio))  # file frame (frame 0 of a CMU file is its rest pose)
    looks = {k: v for k, v in dataclasses.asdict(spec).items() if k != "note"}
    folder = data / "sequences" / f"{name}_f{first}_n{n}_{_key(looks)}"
    if (folder / "sequence.yaml").is_file():
        return load_sequence(folder), first, 0.0
    t0 = time.perf_counter()
    seq = sequence_from_bvh(
        bvh,
        folder,
        start=start,
        max_frames=n,
        seed=spec.seed,
        clutter=spec.clutter,
        shadow=spec.shadow,
        exposure_drift=spec.exposure_drift,
        name=name,
        progress=True,
    )
    return seq, first, time.perf_counter() - t0


def silhouette_check(seq, picks: int = 3) -> dict:
    """IoU of the default background subtraction against the exact masks of the drawn body, on `picks` frames
    (first, middle, last) in every view: whether a loss is in the images or in the search."""
    cached = Path(seq.path) / "silhouette_iou.json"
    if cached.is_file():
        return json.loads(cached.read_text())
    if not (Path(seq.path) / "render_body.yaml").is_file():  # the bundled example: its masks are kept apart
        return _example_iou(seq, picks)
    from apsojax.body import Body, BodyDims
    from apsojax.observe import ObserveConfig, silhouette_from_background
    from apsojax.render import render_silhouettes

    body = Body.create(BodyDims.from_yaml(Path(seq.path) / "render_body.yaml"))
    poses = np.load(Path(seq.path) / "render_poses.npy")
    plates = seq.backgrounds()
    ious = []
    for f in np.unique(np.linspace(0, seq.n_frames - 1, picks).round().astype(int)):
        exact = render_silhouettes(body, seq.cameras, poses[f], supersample=2) > 0
        images = seq.images(int(f))
        for c in range(seq.cameras.n):
            got = silhouette_from_background(images[c], plates[c], ObserveConfig()) > 0
            ious.append(float((got & exact[c]).sum() / max((got | exact[c]).sum(), 1)))
    out = {"min": min(ious), "mean": float(np.mean(ious)), "frames": picks, "views": seq.cameras.n}
    cached.write_text(json.dumps(out))
    return out


def _example_iou(seq, picks: int) -> dict | None:
    """`silhouette_check` for the bundled example, against its exact masks in the shared data (None without)."""
    import cv2

    from apsojax.observe import ObserveConfig, silhouette_from_background

    truth = EXAMPLE_MASKS
    if not truth.is_dir():
        return None
    plates, ious = seq.backgrounds(), []
    for f in np.unique(np.linspace(0, seq.n_frames - 1, picks).round().astype(int)):
        images = seq.images(int(f))
        for c, cam in enumerate(seq.camera_names):
            exact = cv2.imread(str(truth / cam / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
            if exact is None:
                return None
            exact = exact > 0
            got = silhouette_from_background(images[c], plates[c], ObserveConfig()) > 0
            ious.append(float((got & exact).sum() / max((got | exact).sum(), 1)))
    return {"min": min(ious), "mean": float(np.mean(ious)), "frames": picks, "views": seq.cameras.n}


def run_variant(seq, overrides: dict, base_config, trials: int, seed: int, frames: int, progress: bool) -> dict:
    """Track frames 1..frames-1 of `seq` from the IK of frame 0's ground truth, all trials batched; the summary
    plus the per-trial, per-frame errors (mm)."""
    cfg = load_config(base_config, overrides)
    tracker = cfg.tracker(seq, frame=0)
    pose0 = tracker.pose_from_ground_truth(seq, 0)
    t0 = time.perf_counter()
    res = tracker.run(seq, pose0, trials=trials, seed=seed, stop=min(frames, seq.n_frames), progress=progress)
    wall = time.perf_counter() - t0
    truth = np.asarray(seq.ground_truth)[res.frames]
    errors = res.errors(truth)
    s = summarise(res, truth)
    return {
        "summary": s,
        "errors_mm": errors.tolist(),
        "lost_frames": int((errors > LOST_MM).sum()),
        "trial_frames": int(errors.size),
        "wall_seconds": wall,
    }


def parse_variant(words: list[str]) -> tuple[str, dict]:
    """`NAME KEY=VALUE ...` (values read as YAML) -> (name, overrides)."""
    if not words:
        raise ValueError("--variant needs a name and KEY=VALUE settings")
    name, out = words[0], {}
    for w in words[1:]:
        key, eq, value = w.partition("=")
        if not eq or not key:
            raise ValueError(f"--variant {name}: expected KEY=VALUE, got {w!r}")
        out[key] = yaml.safe_load(value)
    return name, out


def _per_trial(result: dict, what: str) -> list[float]:
    rows = result["summary"]["per_trial"]
    return [r["error_mm"]["mean"] if what == "error" else r["evaluations_per_frame"] for r in rows]


def suite_difference(pairs, n_resamples: int, rng) -> tuple[float, float, float]:
    """A − B over a suite: the mean over sequences of each sequence's mean difference, and its 95% percentile
    bootstrap interval, trials resampled within each sequence; ``pairs``: per sequence (A's, B's per-trial values)."""
    boots = np.zeros(n_resamples)
    for xa, xb in pairs:
        ia = rng.integers(0, len(xa), (n_resamples, len(xa)))
        ib = rng.integers(0, len(xb), (n_resamples, len(xb)))
        boots += xa[ia].mean(1) - xb[ib].mean(1)
    boots /= len(pairs)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return float(np.mean([xa.mean() - xb.mean() for xa, xb in pairs])), float(lo), float(hi)


def differences(results: dict, seqs: list[str], n_resamples: int, seed: int) -> list[dict]:
    """APSO-variant − BASELINE on each sequence (per-trial means, percentile bootstrap) and over the suite (the
    mean over sequences of each sequence's mean, trials resampled within each sequence)."""
    rng = np.random.default_rng(seed)
    rows = []
    names = sorted({m for s in seqs for m in results.get(s, {}) if m.startswith("apso")})
    for m in names:
        for what in ("error", "evaluations"):
            pairs = []
            for s in seqs:
                a, b = results.get(s, {}).get(m), results.get(s, {}).get(BASELINE)
                if not a or not b or "error" in a or "error" in b:
                    continue
                xa, xb = _per_trial(a, what), _per_trial(b, what)
                if None in xa or None in xb:
                    continue
                d, lo, hi = bootstrap_difference(xa, xb, n_resamples, rng)
                rows.append({"variant": m, "sequence": s, "quantity": what, "difference": d, "ci95": [lo, hi]})
                pairs.append((np.asarray(xa), np.asarray(xb)))
            if len(pairs) > 1:
                d, lo, hi = suite_difference(pairs, n_resamples, rng)
                rows.append(
                    {"variant": m, "sequence": f"suite ({len(pairs)} sequences)", "quantity": what}
                    | {"difference": d, "ci95": [float(lo), float(hi)]}
                )
    return rows


def _finite(x):
    return x if x is not None and np.isfinite(x) else None


def _cell(x, fmt: str) -> str:
    return "—" if x is None else f"{x:{fmt}}"


def report(args, argv, seq_rows, results, diffs, total_s, render_s) -> str:
    first = next((r for r in seq_rows if "seq" in r), None)
    size = f"{first['seq'].image_size[0]}x{first['seq'].image_size[1]}" if first else "?"
    scale = (
        "RENDERED AND CHECKED ONLY (--render-only): no tracking"
        if args.render_only
        else f"PARTIAL RUN: {len(args.missing)} (sequence, variant) results missing (listed at the end)"
        if getattr(args, "missing", None)
        else "FULL RUN"
        if args.frames >= 30 and args.trials >= 5 and set(args.sequences) == set(SEQUENCES)
        else f"SMALL-SCALE RUN ({args.frames} frames, {args.trials} trials, {len(args.sequences)} of "
        f"{len(SEQUENCES)} sequences): a check that the suite runs end to end, not its result"
    )
    lines = [
        "# Robustness suite (issue 9): HPSO, APSO and baselines on every bundled CMU clip",
        "",
        f"**{scale}.**",
        "",
        f"Generated by `python experiments/robustness.py {' '.join(argv)}` on {datetime.date.today().isoformat()}: "
        f"{total_s / 60:.1f} min in all, of which rendering {render_s / 60:.1f} min.",
        "",
        f"- Machine: {machine()}; commit {git_commit()}.",
        f"- Every sequence but `example` (the bundled one, as it is): 4 views {size} (the DATASET.md default size),"
        " rendered by `apsojax.synth.sequence_from_bvh`"
        " from the CMU clip with a drawn body unlike the tracked model (radii, torso, head, hands, feet), noise σ 2,"
        " blur σ 0.7, lens distortion; ground truth = the mocap joints. Tracking starts from the IK of frame 0's ground"
        " truth with the default configuration (body lengths from frame 0's joints, radii calibrated on frame 0's"
        f" images) and tracks frames 1..{args.frames - 1} (of {max(args.frames, RENDER_FRAMES)} rendered, fewer where a"
        f" clip is shorter); {args.trials} trials per variant (seeds from {args.seed}), batched.",
        "- Error: mean 15-joint distance per frame; mean ± std across trials; worst = the largest single-trial frame"
        f" error; lost = (trial, frame) pairs above {LOST_MM:.0f} mm. Seconds per frame are for all trials together,"
        " the compiling first frame excluded, on a shared CPU: count evaluations, not seconds.",
        "",
        "## Sequences",
        "",
        "| sequence | clip | motion | 30-fps frames | frames | clutter | shadow | exposure drift | seed | peak joint "
        "speed m/s | IK residual mm | silhouette IoU min / mean | note |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in seq_rows:
        spec = r["spec"]
        if "seq" not in r:
            lines.append(
                f"| {r['name']} | {spec.clip} | {spec.motion} | — | — | {spec.clutter} | | | | | | | FAILED: "
                f"{r['failed']} |"
            )
            continue
        iou = r["iou"] or {"min": float("nan"), "mean": float("nan")}
        lines.append(
            f"| {r['name']} | {spec.clip} | {spec.motion} | {r['first']}..{r['first'] + r['seq'].n_frames - 1} | "
            f"{r['seq'].n_frames} | {spec.clutter} | {spec.shadow or '—'} | {spec.exposure_drift or '—'} | "
            f"{spec.seed} | {r['speed'] / 1000:.1f} | {_cell(_finite(r['ik_rms']), '.1f')} | "
            f"{_cell(_finite(iou['min']), '.3f')} / {_cell(_finite(iou['mean']), '.3f')} | "
            f"{spec.note} |"
        )
    lines += [
        "",
        "## Results",
        "",
        "| sequence | variant | error mm (mean ± std across trials) | worst frame mm | lost frames (> 100 mm) | "
        "evaluations/frame | × HPSO evals | repeats/frame | s/frame (all trials) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in args.sequences:
        for m in args.methods:
            r = results.get(name, {}).get(m)
            if r is None:
                continue
            if "error" in r:
                lines.append(f"| {name} | {m} | FAILED: {r['error']} | | | | | | |")
                continue
            s = r["summary"]
            e = s["error_mm"]
            base = results.get(name, {}).get(BASELINE)
            ratio = (
                s["evaluations_per_frame"] / base["summary"]["evaluations_per_frame"]
                if base and "error" not in base
                else None
            )
            worst = "—" if e["worst"] is None else f"{e['worst']:.1f} (frame {e['worst_frame']})"
            lines.append(
                f"| {name} | {m} | {_cell(e['mean'], '.1f')} ± {_cell(e['std_across_trials'], '.1f')} | {worst} | "
                f"{r['lost_frames']} / {r['trial_frames']} | {_cell(s['evaluations_per_frame'], '.0f')} | "
                f"{_cell(ratio, '.2f')} | {_cell(s['repeats_per_frame'], '.2f')} | "
                f"{_cell(s['seconds_per_frame'], '.3g')} |"
            )
    lines += ["", "## Over the suite", ""]
    lines += [
        "Mean of the per-sequence means; worst of the worst frames; lost (trial, frame) pairs summed; evaluations "
        "relative to HPSO on the same sequences. Issue 9's bar for default APSO: every sequence ≤ 35 mm and no frame "
        "above 100 mm, walks ≤ 25 mm (the example ≤ 20 mm), ≤ 0.7× HPSO's evaluations.",
        "",
        "| variant | sequences | mean error mm | worst sequence (mean mm) | worst frame mm | lost frames | "
        "sequences ≤ 35 mm and none lost | walks ≤ 25 mm | evaluations × HPSO |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in args.methods:
        ok = {n: results[n][m] for n in args.sequences if m in results.get(n, {}) and "error" not in results[n][m]}
        failed = sum(1 for n in args.sequences if "error" in results.get(n, {}).get(m, {}))
        if not ok:
            lines.append(f"| {m} | 0 ({failed} failed) | | | | | | | |")
            continue
        means = {n: r["summary"]["error_mm"]["mean"] for n, r in ok.items()}
        worst_seq = max(means, key=means.get)
        good = sum(1 for n, r in ok.items() if means[n] <= 35.0 and r["lost_frames"] == 0)
        walks = [n for n in ok if SEQUENCES[n].motion == "walk"]
        walk_ok = sum(1 for n in walks if means[n] <= 25.0)
        ratios = [
            r["summary"]["evaluations_per_frame"] / results[n][BASELINE]["summary"]["evaluations_per_frame"]
            for n, r in ok.items()
            if BASELINE in results[n] and "error" not in results[n][BASELINE]
        ]
        lines.append(
            f"| {m} | {len(ok)}{f' ({failed} failed)' if failed else ''} | {np.mean(list(means.values())):.1f} | "
            f"{worst_seq} ({means[worst_seq]:.1f}) | {max(r['summary']['error_mm']['worst'] for r in ok.values()):.1f}"
            " | "
            f"{sum(r['lost_frames'] for r in ok.values())} / {sum(r['trial_frames'] for r in ok.values())} | "
            f"{good} / {len(ok)} | {walk_ok} / {len(walks)} | {_cell(np.mean(ratios) if ratios else None, '.2f')} |"
        )
    if diffs:
        lines += [
            "",
            f"## APSO − {BASELINE.upper()} (95% percentile bootstrap CI, {args.bootstrap} resamples of the trials)",
            "",
            "| variant | sequence | mean error mm | CI | evaluations/frame | CI |",
            "|---|---|---|---|---|---|",
        ]
        keyed = {(d["variant"], d["sequence"], d["quantity"]): d for d in diffs}
        for v, s in dict.fromkeys((d["variant"], d["sequence"]) for d in diffs):
            cells = []
            for q, fmt in (("error", "+.1f"), ("evaluations", "+.0f")):
                d = keyed.get((v, s, q))
                cells += (
                    ["—", ""]
                    if d is None
                    else [f"{d['difference']:{fmt}}", f"[{d['ci95'][0]:{fmt}}, {d['ci95'][1]:{fmt}}]"]
                )
            lines.append(f"| {v} | {s} | " + " | ".join(cells) + " |")
        lines += [
            "",
            f"With {args.trials} trials per variant the intervals resample very few values: read them as rough.",
        ]
    lines += [
        "",
        "## Variants",
        "",
        "| variant | settings (RunConfig overrides" + (f" over {args.config}" if args.config else "") + ") |",
        "|---|---|",
    ]
    lines += [f"| {m} | `{json.dumps(args.variants[m])}` |" for m in args.methods]
    lines += [
        "",
        "Motion data: CMU Graphics Lab Motion Capture Database. The data used in this project was obtained from "
        "mocap.cs.cmu.edu. The database was created with funding from NSF EIA-0196217.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="rendered sequences and kept results")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="markdown report")
    ap.add_argument("--json", type=Path, default=None, help="every result (default: --out with .json)")
    ap.add_argument("--sequences", nargs="+", default=list(SEQUENCES), choices=list(SEQUENCES), metavar="NAME")
    ap.add_argument(
        "--methods", nargs="+", default=None, metavar="VARIANT", help=f"default: all ({', '.join(VARIANTS)})"
    )
    ap.add_argument(
        "--variant",
        nargs="+",
        action="append",
        default=[],
        metavar="NAME KEY=VALUE",
        help="add a variant: a name and RunConfig overrides (dotted config keys, YAML values)",
    )
    ap.add_argument("--config", type=Path, default=None, help="base configuration YAML under every variant")
    ap.add_argument("--frames", type=int, default=30, help="frames per sequence, frame 0 included (default 30)")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples")
    ap.add_argument("--render-only", action="store_true", help="render and check the sequences, track nothing")
    ap.add_argument(
        "--kept-only",
        action="store_true",
        help="report the kept results only (e.g. of runs split over processes); run nothing, list what is missing",
    )
    ap.add_argument("--fresh", action="store_true", help="ignore kept results (sequences are still reused)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        variants = dict(VARIANTS)
        for words in args.variant:
            name, overrides = parse_variant(words)
            variants[name] = overrides
        args.variants = variants
        args.methods = list(dict.fromkeys(args.methods or list(variants)))
        unknown = [m for m in args.methods if m not in variants]
        if unknown:
            raise ValueError(f"--methods: unknown variant(s) {', '.join(unknown)}; known: {', '.join(variants)}")
        if args.frames < 2 or args.trials < 1 or args.bootstrap < 1:
            raise ValueError("--frames must be >= 2, --trials and --bootstrap >= 1")
        for m in args.methods:  # every variant's settings checked before the first long run
            load_config(args.config, variants[m])
    except (ValueError, ConfigError) as e:
        print(f"robustness.py: error: {e}", file=sys.stderr)
        return 2
    args.sequences = list(dict.fromkeys(args.sequences))
    data = args.data
    data.mkdir(parents=True, exist_ok=True)
    (data / ".gitignore").write_text("# scratch of experiments/robustness.py\n*\n")
    progress = not args.no_progress
    t_all = time.perf_counter()

    seq_rows, render_s = [], 0.0
    for name in args.sequences:
        spec = SEQUENCES[name]
        row = {"name": name, "spec": spec}
        try:
            seq, first, secs = make_sequence(name, spec, max(args.frames, RENDER_FRAMES), data)
            render_s += secs
            gt = np.asarray(seq.ground_truth)
            poses_rms = (Path(seq.path) / "README.md").read_text()
            row |= {"seq": seq, "first": first, "speed": float(peak_speed(gt, seq.fps).max())}
            row["ik_rms"] = _ik_rms(poses_rms)
            row["iou"] = silhouette_check(seq)
            _say(
                f"{name}: {seq.n_frames} frames from 30-fps frame {first} of {spec.clip} "
                f"(rendered in {secs:.0f} s; silhouette IoU min {(row['iou'] or {'min': float('nan')})['min']:.3f})"
            )
        except Exception as e:  # reported as a failed row
            row["failed"] = f"{type(e).__name__}: {e}".splitlines()[0]
            _say(f"{name}: rendering FAILED: {row['failed']}")
        seq_rows.append(row)

    results: dict[str, dict[str, dict]] = {}
    commit = git_commit()
    missing: list[str] = []
    if not args.render_only:
        for row in seq_rows:
            if "seq" not in row:
                continue
            name, seq = row["name"], row["seq"]
            for m in args.methods:
                stop = min(args.frames, seq.n_frames)
                key = _key([variants[m], str(args.config), stop, args.trials, args.seed, commit])
                kept = data / "results" / Path(seq.path).name / f"{m}_{key}.json"
                if kept.is_file() and not args.fresh:
                    results.setdefault(name, {})[m] = json.loads(kept.read_text())
                    continue
                if args.kept_only:
                    missing.append(f"{name}/{m}")
                    continue
                _say(f"{name} / {m}: {args.trials} trials x {stop - 1} frames")
                try:
                    r = run_variant(seq, variants[m], args.config, args.trials, args.seed, stop, progress)
                except Exception as e:  # a failed variant is a row of the report, not the end of the suite
                    traceback.print_exc()
                    r = {"error": f"{type(e).__name__}: {e}".splitlines()[0]}
                r |= {"variant": m, "settings": variants[m], "commit": commit}
                results.setdefault(name, {})[m] = r
                if "error" not in r:
                    kept.parent.mkdir(parents=True, exist_ok=True)
                    write_json(kept, r)
                    e = r["summary"]["error_mm"]
                    _say(
                        f"{name} / {m}: {e['mean']:.1f} mm (worst {e['worst']:.1f}), lost {r['lost_frames']}, "
                        f"{r['summary']['evaluations_per_frame']:.0f} evals/frame, {r['wall_seconds']:.0f} s"
                    )
    diffs = differences(results, [r["name"] for r in seq_rows], args.bootstrap, args.seed)
    total = time.perf_counter() - t_all
    args.missing = missing
    text = report(args, argv, seq_rows, results, diffs, total, render_s)
    if missing:
        text += f"\n**Not run (no kept result at this commit, --kept-only): {', '.join(missing)}.**\n"
        _say(f"{len(missing)} (sequence, variant) results missing: {', '.join(missing)}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    doc = {
        "command": f"python experiments/robustness.py {' '.join(argv)}",
        "machine": machine(),
        "commit": commit,
        "frames": args.frames,
        "trials": args.trials,
        "seed": args.seed,
        "variants": {m: variants[m] for m in args.methods},
        "sequences": [
            {"name": r["name"], "spec": dataclasses.asdict(r["spec"])}
            | (
                {"failed": r["failed"]}
                if "seq" not in r
                else {
                    "path": str(r["seq"].path),
                    "first_frame_30fps": r["first"],
                    "frames": r["seq"].n_frames,
                    "peak_joint_speed_mm_s": r["speed"],
                    "ik_rms_mm": r["ik_rms"],
                    "silhouette_iou": r["iou"],
                }
            )
            for r in seq_rows
        ],
        "results": results,
        "differences": diffs,
        "missing": missing,
        "seconds": total,
    }
    write_json(args.json or args.out.with_suffix(".json"), doc)
    print(text)
    _say(f"wrote {args.out} in {total / 60:.1f} min")
    return 0


def _ik_rms(readme: str) -> float:
    """The mean IK residual (mm) the sequence's README records (the drawn body's fit to the mocap joints)."""
    import re

    m = re.search(r"residual RMS ([0-9.]+) mm mean", readme)
    return float(m.group(1)) if m else float("nan")


if __name__ == "__main__":
    sys.exit(main())
