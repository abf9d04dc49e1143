"""Benchmark of apsojax on the bundled example walk: fitness throughput, frames, comparators, batching, scaling.

    python experiments/bench.py [--quick] [--out experiments/RESULTS_bench.md] [--json FILE] [--sections 1 2 ...]

Prints markdown tables and the machine (CPU, cores, load average, jax version, device, git commit), writes the
same markdown to ``--out`` and the scaling curves (section 5) as a PNG next to it (``--out`` with ``.png``).
``--quick`` (under ~3 minutes on 2 cores for sections 1-5) times shorter, runs fewer frames and only 1 and 5
batched trials, and section 6 without its 1001-frame run; the full run takes under ~15 minutes on 2 cores for
sections 1-5, plus section 6's `apsojax track` runs (several minutes). ``--sections`` runs a subset (default:
all six).

What is measured (all on `apsojax.EXAMPLE`: 4 views, 640×480, body from frame 0's joints, no radius
calibration):

1. Fitness throughput: the jitted `apsojax.fitness.evaluate` (whole body) on frame 1's observations, swarms of
   10 and 1000 poses uniform in the HPSO search box around frame 1's IK pose; default fitness (symmetric, 2d),
   the paper's term, the 3d sampler, and a "bodytrack-equivalent" sample count (250 + 250 per view), against
   PARSEC bodytrack's quoted 121,000 evaluations/s on 2 cores at ~1,900 samples per evaluation (a constant
   quoted from the literature, not measured here); and the C floor probe (`floor.py`) run in the same process.
2. Seconds per frame of `Tracker.run` (1 trial, frames 1..K, HPSO and APSO, partial evaluation on and off):
   median over the frames after the first; the first frame's excess over that median is the compile time.
   Asserts that the frame program is traced once per new configuration/shape, not per frame.
3. One frame side by side from the same start pose (IK of frame 0) on frame 1: the apsojax HPSO frame program
   (warm), the NumPy HPSO frame (`numpy_hpso.py`) and pyswarms' `GlobalBestPSO` driving the same 12 steps
   with the NumPy and with the JAX fitness (`pyswarms_hpso.py`).
4. Batched trials: trials × frames per second of one vmapped HPSO program per frame, 1 / 5 / 32 / 128 trials.
5. Scaling of the cost per evaluation (`evaluate`, default fitness) with particles, cameras (rigs sliced or
   repeated from the 4 cameras, observation maps stacked alike), points per view (surface = edge points) and
   image size (maps resized with cv2, K scaled): one curve each, plotted 2×2.
6. End to end (issue 12, `bench_e2e.py`'s functions): observation ms per frame, the compiled HPSO frame's ms,
   `apsojax track`'s end-to-end ms per frame, the floor probe's frame, the ratios end to end / compiled
   (target ≤ 1.15) and end to end / floor (target ≤ 1), and (full run) the cost per frame at frames 10 and
   1000 of a 1001-frame run.

Timing: every timed number is the median of repeated calls after a warm-up (compiling) call, each call
followed by `jax.block_until_ready` (`bench_fitness.time_calls`); frame times come from `Tracker.run`, which
blocks on each frame's records.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:  # the sibling experiment modules, whether run as a script or imported
    sys.path.insert(0, str(HERE))

import bench_e2e  # noqa: E402
import floor  # noqa: E402
import numpy_hpso  # noqa: E402
import pyswarms_hpso  # noqa: E402
from bench_fitness import swarm_around, time_calls  # noqa: E402

sys.path.insert(0, str(HERE.parent / "tests"))
from helpers import count_compiles, frame_compiles  # noqa: E402  (JAX's compile log, by function name)

import apsojax  # noqa: E402
from apsojax import Tracker, TrackerConfig  # noqa: E402
from apsojax.cameras import Cameras  # noqa: E402
from apsojax.fitness import FitnessConfig, Observations, evaluate, make_model  # noqa: E402
from apsojax.results import git_commit, machine  # noqa: E402

SEED = 0
FRAME = 1  # observations of this frame; the search of sections 2-4 starts from the IK of frame 0
BODYTRACK_EVALS_PER_S = 121_000  # PARSEC bodytrack, 2 cores (quoted, not measured here)
BODYTRACK_SAMPLES = 1_900  # its image samples per evaluation (quoted, approximate)
FITNESS_CONFIGS = {
    "default (symmetric, 2d)": FitnessConfig(),
    "paper (silhouette=paper, 2d)": FitnessConfig(silhouette="paper"),
    "3d sampler (symmetric, 3d)": FitnessConfig(sampler="3d"),
}
BODYTRACK_CONFIGS = {
    "bodytrack-equivalent (symmetric, 2d, 250+250)": FitnessConfig(surface_points=250, edge_points=250),
    "bodytrack-equivalent (paper, 2d, 250+250)": FitnessConfig(silhouette="paper", surface_points=250, edge_points=250),
}


@dataclasses.dataclass(frozen=True)
class Settings:
    quick: bool
    min_seconds: float  # time each evaluate() row for at least this long (and >= min_repeats calls)
    min_repeats: int
    swarms: tuple[int, ...]
    floor_evals: int
    floor_repeats: int
    frames: int  # section 2: frames 1..frames
    side_repeats: int  # section 3: NumPy / pyswarms frames timed (after one warm-up frame)
    batch_trials: tuple[int, ...]
    batch_frames: int
    scale_particles: tuple[int, ...] = (10, 100, 1000)
    scale_cameras: tuple[int, ...] = (1, 2, 4, 8)
    scale_points: tuple[int, ...] = (125, 250, 500, 1000, 2000)
    scale_sizes: tuple[float, ...] = (0.5, 1.0, 2.0)
    scale_swarm: int = 1000  # swarm of the cameras / points / image-size curves
    e2e_repeats: int = 2  # section 6: `apsojax track` runs of each length
    e2e_long: bool = True  # section 6: also the 1001-frame run (cost per frame at frame 10 vs 1000)

    @classmethod
    def make(cls, quick: bool) -> "Settings":
        if quick:
            return cls(True, 0.2, 3, (10, 1000), 720, 3, 4, 1, (1, 5), 3, e2e_repeats=1, e2e_long=False)
        return cls(False, 1.0, 5, (10, 1000), 7200, 5, 12, 3, (1, 5, 32, 128), 4)


# ------------------------------------------------------------------------------------------------- helpers


class Report:
    """Markdown lines, printed as they come and kept for ``--out``; raw numbers for ``--json``."""

    def __init__(self):
        self.lines: list[str] = []
        self.data: dict = {}

    def __call__(self, *lines: str) -> None:
        for line in lines:
            print(line, flush=True)
            self.lines.append(line)

    def table(self, header: list[str], rows: list[list], align: str | None = None) -> None:
        align = align or "l" + "r" * (len(header) - 1)
        self(f"| {' | '.join(header)} |", "|" + "|".join("---" if a == "l" else "---:" for a in align) + "|")
        for r in rows:
            self(f"| {' | '.join(str(c) for c in r)} |")
        self("")

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def log(msg: str) -> None:
    """Progress to stderr (not part of the markdown)."""
    print(f"  [{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def fmt(x: float, digits: int = 3) -> str:
    """Numbers for tables: thousands separators for big ones, ``digits`` significant figures for small."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def mega(x: float) -> str:
    return f"{x / 1e6:,.1f} M"


def compile_cell(d: dict) -> str:
    """First frame's excess over the median; "cached" when the program was compiled earlier in the run."""
    return fmt(d["compile_s"], 3) if d["traces"] else "cached"


def timed(fn, s: Settings) -> dict:
    """Warm-up (compiling) call, then repeated calls: ``{"compile_s", "median_s", "repeats", "value"}``."""
    compile_s, times, value = time_calls(fn, s.min_seconds, s.min_repeats)
    return {"compile_s": compile_s, "median_s": statistics.median(times), "repeats": len(times), "value": value}


class Bench:
    """Shared state: the sequence, the default HPSO tracker, frame 1's observations and poses, and which
    frame-program configurations have already been traced (for the recompilation check)."""

    def __init__(self, settings: Settings):
        self.s = settings
        self.seq = apsojax.load_sequence(apsojax.EXAMPLE)
        self.problem = numpy_hpso.load_problem(FRAME, self.seq)  # tracker (hpso), obs, IK poses, NumPy versions
        self.tracker = self.problem.tracker
        self.obs = self.problem.obs
        self.pose_gt = jnp.asarray(self.problem.pose_gt)  # IK of frame 1
        self.pose0 = jnp.asarray(self.problem.pose_start)  # IK of frame 0: where tracking starts
        self.traced: set = set()

    def tracker_for(self, **config) -> Tracker:
        cfg = TrackerConfig(**config)
        return Tracker(self.seq.cameras, self.tracker.dims, cfg, up=self.seq.up)

    def run(self, tracker: Tracker, trials: int, frames: int, batch: bool = True):
        """`Tracker.run` over frames 1..frames; asserts the frame program compiled once iff this
        (configuration, trials per call) is new, and never per frame."""
        key = (tracker.config, trials if batch else 1)
        with count_compiles() as counts:
            r = tracker.run(
                self.seq, self.pose0, trials=trials, seed=SEED, stop=frames + 1, progress=False, batch=batch
            )
        traces = frame_compiles(counts)
        expected = 0 if key in self.traced else 1
        assert traces == expected, (
            f"frame program compiled {traces} times over {frames} frames for "
            f"{tracker.config.method}/{trials} trials, expected {expected}"
        )
        self.traced.add(key)
        return r, traces

    def step_traced(self, tracker: Tracker, fn):
        """Run ``fn`` (calls of ``tracker.step`` with one trial) and check the compile count the same way."""
        key = (tracker.config, 1)
        with count_compiles() as counts:
            out = fn()
        traces = frame_compiles(counts)
        expected = 0 if key in self.traced else 1
        assert traces == expected, f"frame program compiled {traces} times, expected {expected}"
        self.traced.add(key)
        return out


def samples_per_eval(cfg: FitnessConfig, views: int) -> int:
    """Image samples one evaluation reads: (silhouette + edge) per view, plus the coverage points per view for
    the symmetric term."""
    cov = cfg.coverage_points if cfg.silhouette == "symmetric" else 0
    return (cfg.samples_per_view() + cov) * views


def check_layout(cfg: FitnessConfig, model) -> None:
    """`samples_per_view()` agrees with the model's sample arrays (what the kernel reads)."""
    S = model.seg_area.shape[0]
    sil = S * model.grid_u.shape[0] if cfg.sampler == "2d" else S * model.surf_u.shape[0]
    read = sil + S * 2 * model.edge_u.shape[0]
    assert read == cfg.samples_per_view(), (
        f"{cfg}: model reads {read} samples per view, samples_per_view() says {cfg.samples_per_view()}"
    )


def fitness_rate(b: Bench, cfg: FitnessConfig, n: int, cams=None, obs=None) -> dict:
    """Time `evaluate` (whole body) for a swarm of ``n`` with fitness ``cfg`` on rig ``cams`` / ``obs``."""
    cams = b.tracker.cameras if cams is None else cams
    obs = b.obs if obs is None else obs
    assert obs.coverage_xy.shape[1] == cfg.coverage_points, "observations sampled for another coverage count"
    model = make_model(b.tracker.body, cfg)
    check_layout(cfg, model)
    poses = swarm_around(b.pose_gt, n, jax.random.key(SEED))
    r = timed(lambda: evaluate(model, cams, obs, poses, None, cfg), b.s)
    f = np.asarray(r.pop("value"))
    assert f.shape == (n,) and np.all(np.isfinite(f)), "fitness must be finite for every particle"
    r.update(n=n, evals_per_s=n / r["median_s"], us_per_eval=1e6 * r["median_s"] / n, mean_fitness=float(f.mean()))
    return r


# ------------------------------------------------------------------------------------ 1. fitness throughput


def section_fitness(b: Bench, rep: Report) -> None:
    s = b.s
    C = b.tracker.cameras.n
    rep(
        "## 1. Fitness throughput",
        "",
        f"`apsojax.fitness.evaluate` (jitted, whole-body scoring) on frame {FRAME}'s observations, {C} views "
        f"{b.seq.cameras.width}×{b.seq.cameras.height}; swarms uniform in the HPSO search box around frame "
        f"{FRAME}'s IK pose (seed {SEED}). Samples/eval = (samples_per_view() + coverage points for the "
        "symmetric term) × views; projections/eval (3d sampler) = surface_points × views (the 2d sampler "
        "projects only the 2 axis ends of each cone per view, so it has no per-sample projection). 'first call "
        "s' is the warm-up call: it includes compilation unless the same program was compiled earlier in the "
        "run.",
        "",
    )
    log("section 1: C floor probe")
    try:
        fl = floor.measure(n_points=1000, n_evals=s.floor_evals, repeats=s.floor_repeats, frame=FRAME)
    except floor.FloorUnavailable as e:
        fl = None
        rep(f"C floor probe unavailable: {e}", "")
    # the all-threads row (the most threads measured)
    floor_all = max(fl["rows"], key=lambda r: r["threads"])["proj_per_s"] if fl else None
    rows, raw = [], []
    for name, cfg in {**FITNESS_CONFIGS, **BODYTRACK_CONFIGS}.items():
        for n in s.swarms:
            log(f"section 1: {name}, swarm {n}")
            r = fitness_rate(b, cfg, n)
            spe = samples_per_eval(cfg, C)
            ppe = cfg.surface_points * C if cfg.sampler == "3d" else None
            sps = spe * r["evals_per_s"]
            pps = ppe * r["evals_per_s"] if ppe else None
            r.update(
                config=name, samples_per_eval=spe, samples_per_s=sps, projections_per_eval=ppe, projections_per_s=pps
            )
            raw.append(r)
            rows.append(
                [
                    name,
                    n,
                    fmt(r["compile_s"], 2),
                    r["repeats"],
                    fmt(r["median_s"] * 1e3),
                    fmt(r["evals_per_s"]),
                    fmt(r["us_per_eval"]),
                    spe,
                    mega(sps),
                    "–" if ppe is None else ppe,
                    "–" if pps is None else mega(pps),
                    fmt(sps / floor_all, 2) if floor_all else "–",
                    fmt(pps / floor_all, 2) if (floor_all and pps) else "–",
                ]
            )
    rep.table(
        [
            "fitness",
            "swarm",
            "first call s",
            "repeats",
            "median ms/call",
            "evals/s",
            "µs/eval",
            "samples/eval",
            "samples/s",
            "projections/eval",
            "projections/s",
            "samples/s ÷ floor",
            "projections/s ÷ floor",
        ],
        rows,
    )
    rep.data["fitness"] = raw
    if fl:
        rep(
            f"C floor probe (`floor.py`, same run): {fl['n_points']} points × {fl['n_cameras']} cameras × "
            f"{fl['n_evals']} evaluations, median of {fl['repeats']} (gcc {fl['cflags']}); one projection = "
            "3×4 matrix, divide by depth, round and clamp, one silhouette and one edge byte read. The ratios "
            "above divide by its all-threads projections/s.",
            "",
        )
        rep.table(
            ["threads", "median s", "projections/s (median)", "projections/s (best)", "7200-eval frame ms"],
            [
                [
                    r["threads"],
                    f"{r['median_s']:.4f}",
                    mega(r["proj_per_s"]),
                    mega(r["proj_per_s_best"]),
                    f"{r['frame_ms_7200']:.1f}",
                ]
                for r in fl["rows"]
            ],
        )
        rep.data["floor"] = fl
    # bodytrack comparison
    bt_sps = BODYTRACK_EVALS_PER_S * BODYTRACK_SAMPLES
    rows = []
    for r in raw:
        if r["config"] in BODYTRACK_CONFIGS:
            rows.append(
                [
                    r["config"],
                    r["n"],
                    r["samples_per_eval"],
                    fmt(r["evals_per_s"]),
                    mega(r["samples_per_s"]),
                    fmt(r["evals_per_s"] / BODYTRACK_EVALS_PER_S, 2),
                    fmt(r["samples_per_s"] / bt_sps, 2),
                ]
            )
    rows.append(
        [
            f"PARSEC bodytrack (quoted: 2 cores, ~{BODYTRACK_SAMPLES:,} samples/eval)",
            "–",
            f"~{BODYTRACK_SAMPLES:,}",
            fmt(BODYTRACK_EVALS_PER_S),
            mega(bt_sps),
            "1",
            "1",
        ]
    )
    rep(
        "Bodytrack-equivalent sample count (250 silhouette + 250 edge samples requested per view; the 2d grid "
        "rounds up per segment). PARSEC bodytrack's 121,000 evaluations/s on 2 cores at ~1,900 samples per "
        "evaluation is a quoted constant, not measured on this machine.",
        "",
    )
    rep.table(
        [
            "fitness",
            "swarm",
            "samples/eval (exact)",
            "evals/s",
            "samples/s",
            "evals/s ÷ bodytrack",
            "samples/s ÷ bodytrack",
        ],
        rows,
    )
    for name, cfg in {**FITNESS_CONFIGS, **BODYTRACK_CONFIGS}.items():
        along, across, e = cfg.grid()
        sil = f"{along}×{across} grid per segment" if cfg.sampler == "2d" else f"{cfg.surface_points} surface points"
        cov = f" + {cfg.coverage_points} coverage points" if cfg.silhouette == "symmetric" else ""
        rep(
            f"- {name}: {sil} + 2×{e} outline samples per segment (18 segments) = {cfg.samples_per_view()} per "
            f"view{cov}"
        )
    rep("")


# -------------------------------------------------------------------------------------- 2. seconds per frame


def section_frames(b: Bench, rep: Report) -> None:
    K = b.s.frames
    rep(
        "## 2. Seconds and evaluations per frame",
        "",
        f"`Tracker.run`, 1 trial, frames 1..{K} from the IK pose of frame 0, default configuration "
        "(symmetric silhouette, 2d sampler, placed scoring, 10 particles). s/frame = median over frames 2.."
        f"{K} (the first includes compilation); compile s = first frame − that median. `traces` = increase of "
        "compilations of the frame program over the run (JAX's compile log, `tests/helpers.count_compiles`) "
        "(asserted: 1 for a new configuration, never per "
        "frame).",
        "",
    )
    rows, raw = [], {}
    for method in ("hpso", "apso"):
        for partial in (True, False):
            log(f"section 2: {method} partial={partial}")
            tr = b.tracker_for(method=method, partial=partial)
            r, traces = b.run(tr, 1, K)
            sec = np.asarray(r.seconds)
            med = float(np.median(sec[1:]))
            ev = float(np.mean(r.evaluations))
            raw[(method, partial)] = d = {
                "method": method,
                "partial": partial,
                "frames": len(sec),
                "seconds": sec.tolist(),
                "median_s": med,
                "compile_s": float(sec[0] - med),
                "evals_per_frame": ev,
                "evals_per_s": ev / med,
                "traces": traces,
                "fitness_mean": float(np.mean(r.fitness)),
            }
    for (method, partial), d in raw.items():
        full = raw[(method, False)]["median_s"]
        rows.append(
            [
                method.upper(),
                "yes" if partial else "no",
                d["frames"],
                compile_cell(d),
                fmt(d["median_s"], 3),
                fmt(min(d["seconds"][1:]), 3),
                fmt(max(d["seconds"][1:]), 3),
                fmt(d["evals_per_frame"]),
                fmt(d["evals_per_s"]),
                fmt(1e6 * d["median_s"] / d["evals_per_frame"]),
                fmt(full / d["median_s"], 3),
                fmt(d["fitness_mean"], 4),
                d["traces"],
            ]
        )
    rep.table(
        [
            "method",
            "partial",
            "frames",
            "compile s",
            "s/frame (median)",
            "min",
            "max",
            "evals/frame",
            "evals/s",
            "µs/eval",
            "speed-up vs partial=False",
            "mean whole-body fitness",
            "traces",
        ],
        rows,
        "ll" + "r" * 11,
    )
    rep.data["frames"] = list(raw.values())


# ------------------------------------------------------------------------------------------ 3. side by side


def section_side_by_side(b: Bench, rep: Report) -> None:
    p, s = b.problem, b.s
    rep(
        "## 3. One HPSO frame side by side",
        "",
        f"Frame {FRAME} of the example, every implementation starting from the IK pose of frame {FRAME - 1} with "
        "10 particles × 61 evaluations × 12 steps (+1 whole-body score). apsojax: the jitted frame program "
        f"(`Tracker.step`, 1 trial), warm, median of ≥{s.min_repeats} calls; NumPy and pyswarms: one warm-up "
        f"frame, then the median of {s.side_repeats} frame(s). apsojax's partial evaluation scores per particle "
        "only the segments a step moves; the others score every scored segment (same values up to rounding). "
        "Final fitness: whole-body `evaluate` (JAX) of each final pose.",
        "",
    )
    rows = {}
    for partial in (True, False):
        log(f"section 3: apsojax partial={partial}")
        tr = p.tracker if partial else b.tracker_for(method="hpso", partial=False)
        assert tr.config.method == "hpso" and tr.config.partial == partial
        states = tr.init(p.pose_start, 1, SEED)
        # time_calls blocks on (and converts) what fn returns: the final pose; the record comes from one more call
        r = b.step_traced(tr, lambda: timed(lambda: tr.step(states, p.obs)[1].pose, s))
        r.pop("value")
        _, rec = tr.step(states, p.obs)
        rows[f"apsojax HPSO (partial={partial})"] = {
            "seconds": r["median_s"],
            "repeats": r["repeats"],
            "evaluations": int(rec.evaluations[0]),
            "pose": np.asarray(rec.pose[0]),
        }
    np_args = (p.model_np, p.cams_np, p.obs_np, p.hier_np, p.pso_np, p.pose_start)
    jin = (p.tracker.model, p.tracker.cameras, p.obs)
    comparators = {
        "NumPy HPSO (numpy_hpso.py)": lambda rng: numpy_hpso.numpy_hpso_frame(*np_args, rng),
        "pyswarms + NumPy fitness": lambda rng: pyswarms_hpso.pyswarms_hpso_frame(*np_args, rng, fitness="numpy"),
        "pyswarms + JAX fitness": lambda rng: pyswarms_hpso.pyswarms_hpso_frame(
            *np_args, rng, fitness="jax", jax_inputs=jin
        ),
    }
    for name, fn in comparators.items():
        log(f"section 3: {name}")
        fn(np.random.default_rng(SEED + 1))  # warm-up (compiles the JAX fitness for pyswarms + JAX)
        secs = []
        for i in range(s.side_repeats):
            t0 = time.perf_counter()
            pose, ev = fn(np.random.default_rng(SEED))
            secs.append(time.perf_counter() - t0)
        rows[name] = {
            "seconds": statistics.median(secs),
            "repeats": len(secs),
            "evaluations": ev,
            "pose": np.asarray(pose),
        }
    names = list(rows)
    poses = jnp.asarray(np.stack([rows[n]["pose"] for n in names] + [p.pose_start, p.pose_gt]))
    f = np.asarray(evaluate(p.tracker.model, p.tracker.cameras, p.obs, poses, None, p.tracker.config.fitness))
    base = rows[names[0]]
    table, raw = [], []
    for i, n in enumerate(names):
        d = rows[n]
        table.append(
            [
                n,
                d["repeats"],
                fmt(d["seconds"], 3),
                d["evaluations"],
                fmt(1e6 * d["seconds"] / d["evaluations"]),
                f"{f[i]:.4f}",
                fmt(d["seconds"] / base["seconds"], 3),
            ]
        )
        raw.append(
            {
                "name": n,
                "seconds": d["seconds"],
                "repeats": d["repeats"],
                "evaluations": d["evaluations"],
                "fitness": float(f[i]),
                "ratio_vs_apsojax": d["seconds"] / base["seconds"],
                "pose": d["pose"].tolist(),
            }
        )
    rep.table(
        [
            "implementation",
            "repeats",
            "s/frame",
            "evaluations",
            "µs/eval",
            "final whole-body fitness",
            "× apsojax s/frame",
        ],
        table,
    )
    rep(
        f"Whole-body fitness at the start pose (IK of frame {FRAME - 1}): {f[-2]:.4f}; at frame {FRAME}'s IK pose: "
        f"{f[-1]:.4f}. Different random streams, so final poses differ.",
        "",
    )
    rep.data["side_by_side"] = raw


# -------------------------------------------------------------------------------------------- 4. batching


def section_batched(b: Bench, rep: Report) -> None:
    s = b.s
    rep(
        "## 4. Batched trials",
        "",
        f"`Tracker.run(trials=n)`: one vmapped HPSO frame program per frame (default configuration), frames "
        f"1..{s.batch_frames}; s/frame = median over the frames after the first; {len(jax.devices())} device(s) "
        "visible (`trial_mesh` shards only over several).",
        "",
    )
    tr = b.tracker_for(method="hpso")
    rows, raw, failures = [], [], {}
    one = None
    for n in s.batch_trials:
        for batch in (True, False):
            if not batch and (n == 1 or n not in failures):
                continue  # sequential trials only as the fallback for a batch that failed to compile
            log(f"section 4: {n} trial(s)" + ("" if batch else " one after another (batch=False)"))
            try:
                r, traces = b.run(tr, n, s.batch_frames, batch=batch)
            except jax.errors.JaxRuntimeError as e:
                failures[n] = str(e).splitlines()[0][:300]
                log(f"section 4: {n} trials failed: {failures[n]}")
                raw.append({"trials": n, "batch": batch, "error": str(e).splitlines()[0]})
                rows.append(
                    [n, "vmapped" if batch else "one after another", "–", "–", "failed (see below)", "–", "–", "–", "–"]
                )
                continue
            sec = np.asarray(r.seconds)
            med = float(np.median(sec[1:]))
            tfs = n / med
            one = tfs if n == 1 and batch else one
            ev = float(np.sum(r.evaluations[:, 1:]) / (sec.size - 1))
            d = {
                "trials": n,
                "batch": batch,
                "frames": int(sec.size),
                "seconds": sec.tolist(),
                "median_s": med,
                "compile_s": float(sec[0] - med),
                "trial_frames_per_s": tfs,
                "evals_per_s": ev / med,
                "traces": traces,
            }
            raw.append(d)
            rows.append(
                [
                    n,
                    "vmapped" if batch else "one after another",
                    d["frames"],
                    compile_cell(d),
                    fmt(med, 3),
                    fmt(tfs, 3),
                    fmt(d["evals_per_s"]),
                    fmt(tfs / one, 3) if one else "–",
                    traces,
                ]
            )
    rep.table(
        [
            "trials",
            "program",
            "frames",
            "compile s",
            "s/frame (all trials)",
            "trials × frames / s",
            "evals/s",
            "× 1-trial throughput",
            "traces",
        ],
        rows,
        "rl" + "r" * 7,
    )
    if failures:
        rep(
            "The vmapped program failed to compile for " + ", ".join(map(str, failures)) + " trials; those rows "
            "are followed by the same trials run one after another through the 1-trial program "
            "(`Tracker.run(batch=False)`), which is not the batched measurement. Error: `"
            + next(iter(failures.values()))
            + "`",
            "",
        )
    rep.data["batched"] = raw


# ----------------------------------------------------------------------------------------------- 5. scaling


def rig(cams: Cameras, obs: Observations, n_cameras: int) -> tuple[Cameras, Observations]:
    """A rig of ``n_cameras`` from the example's cameras: the first ``n`` if fewer, repeated (and renamed) if
    more; the observation maps are taken the same way."""
    idx = np.arange(n_cameras) % cams.n
    names = [f"{cams.names[i]}" if k < cams.n else f"{cams.names[i]}_{k // cams.n}" for k, i in enumerate(idx)]
    new = Cameras(
        names=names, image_size=cams.image_size, K=cams.K[idx], dist=cams.dist[idx], R=cams.R[idx], t=cams.t[idx]
    )
    return new, jax.tree.map(lambda a: a[idx], obs)


def resized(cams: Cameras, obs: Observations, scale: float) -> tuple[Cameras, Observations]:
    """The rig at ``scale`` × its image size: maps resized with cv2, K scaled about the pixel grid (pixel
    centres at integers: u' = s (u + ½) − ½). Coverage samples are normalised coordinates: unchanged."""
    import cv2

    if scale == 1.0:
        return cams, obs
    W, H = cams.image_size
    w, h = round(W * scale), round(H * scale)
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR

    def rs(maps):
        return jnp.asarray(np.stack([cv2.resize(np.asarray(x), (w, h), interpolation=interp) for x in maps]))

    K = np.asarray(cams.K, np.float64).copy()
    K[:, :2, :] *= scale
    K[:, :2, 2] += 0.5 * (scale - 1.0)
    new = Cameras(names=cams.names, image_size=(w, h), K=K, dist=cams.dist, R=cams.R, t=cams.t)
    return new, obs._replace(silhouette=rs(obs.silhouette), edges=rs(obs.edges))


def section_scaling(b: Bench, rep: Report, png: Path | None) -> None:
    s = b.s
    cams, obs = b.tracker.cameras, b.obs
    W, H = cams.image_size
    base = FitnessConfig()
    rep(
        "## 5. Scaling of the cost per evaluation",
        "",
        f"`evaluate` (default fitness, whole body) per evaluation. Unless varied: {cams.n} cameras, swarm "
        f"{s.scale_swarm}, surface_points = edge_points = {base.surface_points}, {W}×{H}. Rigs of 1–2 cameras "
        "are the first of the 4; 8 repeats them (maps stacked alike). Image sizes: maps resized with cv2, K "
        "scaled. ns/sample = µs/eval ÷ samples/eval. 'first call s' is small where section 1 (or another row) "
        "already compiled the same program.",
        "",
    )
    cache: dict = {}

    def point(n, C, pts, scale):
        key = (n, C, pts, scale)
        if key not in cache:
            log(f"section 5: swarm {n}, {C} cameras, {pts} points, scale {scale}")
            cfg = dataclasses.replace(base, surface_points=pts, edge_points=pts)
            c, o = resized(*rig(cams, obs, C), scale)
            r = fitness_rate(b, cfg, n, c, o)
            r.update(cameras=C, points=pts, scale=scale, size=c.image_size, samples_per_eval=samples_per_eval(cfg, C))
            cache[key] = r
        return cache[key]

    n0, C0, p0 = s.scale_swarm, cams.n, base.surface_points
    curves = {
        "particles": [(n, point(n, C0, p0, 1.0)) for n in s.scale_particles],
        "cameras": [(C, point(n0, C, p0, 1.0)) for C in s.scale_cameras],
        "points per view (surface = edge)": [(p, point(n0, C0, p, 1.0)) for p in s.scale_points],
        "image size": [(sc, point(n0, C0, p0, sc)) for sc in s.scale_sizes],
    }
    ref = cache[(n0, C0, p0, 1.0)]["mean_fitness"]
    for name, pts in curves.items():
        rep(f"**{name}**", "")
        rows = []
        for x, r in pts:
            label = f"{r['size'][0]}×{r['size'][1]}" if name == "image size" else x
            rows.append(
                [
                    label,
                    r["n"],
                    r["cameras"],
                    r["samples_per_eval"],
                    fmt(r["compile_s"], 2),
                    r["repeats"],
                    fmt(r["us_per_eval"]),
                    fmt(r["evals_per_s"]),
                    fmt(1e3 * r["us_per_eval"] / r["samples_per_eval"]),
                    f"{r['mean_fitness']:.4f}",
                ]
            )
        rep.table(
            [
                name,
                "swarm",
                "cameras",
                "samples/eval",
                "first call s",
                "repeats",
                "µs/eval",
                "evals/s",
                "ns/sample",
                "mean fitness",
            ],
            rows,
        )
    rep(
        f"Mean fitness of the swarm at the base point: {ref:.4f} (same poses in every row of a curve but the "
        "particles one; repeated cameras leave it unchanged, resized maps nearly so).",
        "",
    )
    rep.data["scaling"] = {k: [dict(x=x, **{kk: vv for kk, vv in r.items()}) for x, r in v] for k, v in curves.items()}
    if png is not None:
        plot_scaling(curves, png, W, H)
        rep(f"![scaling curves]({png.name})", "")


def plot_scaling(curves: dict, png: Path, W: int, H: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, (name, pts) in zip(axes.ravel(), curves.items()):
        xs = [x * W * x * H / 1e6 if name == "image size" else x for x, _ in pts]
        ys = [r["us_per_eval"] for _, r in pts]
        ax.plot(xs, ys, "o-")
        for x, y, (_, r) in zip(xs, ys, pts):
            ax.annotate(f"{y:.3g}", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        if name == "particles":
            ax.set_xscale("log")
        if name.startswith("points"):
            ax.set_xscale("log", base=2)
        if name == "image size":
            ax.set_xscale("log", base=2)
        if name != "particles":  # label the measured values themselves
            labels = [f"{r['size'][0]}×{r['size'][1]}" if name == "image size" else str(x) for x, r in pts]
            ax.set_xticks(xs, labels)
            ax.minorticks_off()
        ax.set_xlabel("image size per view (log pixel count)" if name == "image size" else name)
        ax.set_ylabel("µs per evaluation")
        ax.set_ylim(bottom=0)
        ax.set_title(f"cost per evaluation vs {name}")
        ax.grid(alpha=0.3)
    fig.suptitle("apsojax fitness: cost per evaluation (median of repeats, jax.block_until_ready)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------------------- 6. end to end


def section_e2e(b: Bench, rep: Report) -> None:
    """Issue 12's end-to-end line, from `bench_e2e` (its functions, not a copy)."""
    s = b.s
    rep(
        "## 6. End to end (issue 12)",
        "",
        "`apsojax track --method hpso --trials 1` as a user runs it (a subprocess: start-up, calibration, "
        "compilation, observations, search, writing) on the example played forwards and backwards "
        f"(`bench_e2e.pingpong`); end to end = (t(101 frames) − t(11)) / 90, median of {s.e2e_repeats} run(s) "
        "of each length; the compiled frame is the median of the same runs' own records; observations timed "
        "in-process; the floor probe's frame measured in the same section"
        + (
            "; the 1001-frame run gives the cost per frame at its start and end."
            if s.e2e_long
            else " (`--quick`: no 1001-frame run; `python experiments/bench_e2e.py --long` has it)."
        ),
        "",
    )
    r = bench_e2e.measure(long=s.e2e_long, repeats=s.e2e_repeats, log=log)
    rep(*bench_e2e.lines(r), "")
    rep.data["e2e"] = r


# --------------------------------------------------------------------------------------------------- main


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.generic,)):
        return x.item()
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter timings, fewer frames and trials (< ~3 min)")
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS_bench.md", help="markdown file (PNG beside it)")
    ap.add_argument("--json", type=Path, default=None, help="also write the raw numbers here")
    ap.add_argument("--sections", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6], choices=[1, 2, 3, 4, 5, 6])
    a = ap.parse_args(argv)
    s = Settings.make(a.quick)
    t_start = time.perf_counter()
    rep = Report()
    log("setup: sequence, tracker, IK of frames 0 and 1")
    b = Bench(s)
    cmd = "python experiments/bench.py " + " ".join(argv if argv is not None else sys.argv[1:])
    rep(
        "# apsojax benchmark" + (" (--quick)" if s.quick else ""),
        "",
        f"`{cmd.strip()}`",
        "",
        f"- Machine: {machine()}.",
        f"- Git commit: {git_commit()}.",
        f"- Sequence: {b.seq.name} (`apsojax.EXAMPLE`), {b.seq.cameras.n} views "
        f"{b.seq.cameras.width}×{b.seq.cameras.height}, observations of frame {FRAME}.",
        "- Timing: median of repeated calls after a warm-up (compiling) call, each followed by "
        f"`jax.block_until_ready`; evaluate() rows repeat ≥{s.min_repeats} times and ≥{s.min_seconds} s.",
        "",
    )
    rep.data["settings"] = dataclasses.asdict(s)
    rep.data["machine"] = machine()
    rep.data["commit"] = git_commit()
    png = a.out.with_suffix(".png")
    sections = {
        1: lambda: section_fitness(b, rep),
        2: lambda: section_frames(b, rep),
        3: lambda: section_side_by_side(b, rep),
        4: lambda: section_batched(b, rep),
        5: lambda: section_scaling(b, rep, png),
        6: lambda: section_e2e(b, rep),
    }
    for k in sorted(set(a.sections)):
        t0 = time.perf_counter()
        sections[k]()
        rep.data.setdefault("section_seconds", {})[k] = time.perf_counter() - t0
    total = time.perf_counter() - t_start
    rep(
        f"Total wall time {total:.0f} s (sections: "
        + ", ".join(f"{k}: {v:.0f} s" for k, v in rep.data["section_seconds"].items())
        + ")."
    )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(rep.text())
    log(f"wrote {a.out}" + (f" and {png}" if 5 in a.sections else ""))
    if a.json is not None:
        a.json.write_text(json.dumps(_jsonable(rep.data), indent=1))
        log(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
