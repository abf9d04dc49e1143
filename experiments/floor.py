"""Floor probe: how fast a plain scalar C loop does the fitness's unavoidable per-sample work.

For ``n_points`` model points and the sequence's 4 real cameras, every evaluation projects each point with
its 3×4 matrix ``P = K [R | t]``, divides by depth, rounds and clamps to the 640×480 image and reads the
frame's real silhouette and edge maps (uint8), accumulating ``(1 − s)²`` and ``(1 − e)²``
(`floor_probe.c`). Reported as point-camera projections per second, for 1 thread and for all usable
threads; an HPSO frame (7200 evaluations at 1000 points, 4 views) costs ``7200·1000·4 / rate`` at the floor.

    python experiments/floor.py [--quick] [--points 1000] [--evals 7200] [--repeats 5]

The C file is compiled at run time (``$CC``, default ``gcc``, ``-O2 -pthread``) into a temporary directory and
called through ctypes; without a compiler :func:`measure` raises :class:`FloorUnavailable` with a message.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("floor_probe.c")
CFLAGS = ("-O2", "-pthread", "-shared", "-fPIC")
# NOTE: plain -O2, no -march=native and no -ffast-math: the "plain scalar loop" of the issue, portable to
# the machine the numbers are quoted for. (gcc 12's -O2 vectoriser leaves this gather loop scalar.)
_LIB: ctypes.CDLL | None = None
_LIB_DIR: tempfile.TemporaryDirectory | None = None


class FloorUnavailable(RuntimeError):
    """No C compiler, or the probe did not build."""


def build() -> ctypes.CDLL:
    """Compile `floor_probe.c` once per process into a temporary directory and load it."""
    global _LIB, _LIB_DIR
    if _LIB is not None:
        return _LIB
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        raise FloorUnavailable(f"floor probe skipped: no C compiler {cc!r} on PATH (install gcc or set CC)")
    _LIB_DIR = tempfile.TemporaryDirectory(prefix="apsojax_floor_")
    so = Path(_LIB_DIR.name) / "floor_probe.so"
    cmd = [cc, *CFLAGS, "-o", str(so), str(SOURCE)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise FloorUnavailable(f"floor probe skipped: {' '.join(cmd)} failed:\n{r.stderr.strip()}")
    lib = ctypes.CDLL(str(so))
    f32p, u8p, f64p = (np.ctypeslib.ndpointer(t, flags="C_CONTIGUOUS") for t in (np.float32, np.uint8, np.float64))
    lib.floor_run.restype = ctypes.c_double
    lib.floor_run.argtypes = [
        f32p,
        ctypes.c_int,
        f32p,
        ctypes.c_int,
        u8p,
        u8p,
        ctypes.c_int,
        ctypes.c_int,
        f32p,
        ctypes.c_int,
        ctypes.c_int,
        f64p,
    ]
    _LIB = lib
    return lib


def usable_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def probe_data(n_points: int, n_evals: int, frame: int = 1, seed: int = 0) -> dict:
    """Real cameras and maps of the bundled walk, and points around its ground-truth joints.

    # NOTE: each point is a random ground-truth joint of ``frame`` plus N(0, 80 mm) per axis, so the points
    # fill a body-sized volume where a model's cone samples fall (most land on or near the silhouette);
    # evaluation ``e`` shifts them all by its own offset, uniform in ±20 mm (a swarm's spread).
    """
    import apsojax
    from apsojax.observe import observe
    from apsojax.sequence import load_sequence

    seq = load_sequence(apsojax.EXAMPLE)
    cams = seq.cameras
    K, R, t = (np.asarray(a, np.float64) for a in (cams.K, cams.R, cams.t))
    P = np.einsum("cij,cjk->cik", K, np.concatenate([R, t[:, :, None]], axis=2)).astype(np.float32)
    obs = observe(seq, frame)
    rng = np.random.default_rng(seed)
    joints = np.asarray(seq.ground_truth[frame], np.float64)
    pts = joints[rng.integers(0, len(joints), n_points)] + rng.normal(0.0, 80.0, (n_points, 3))
    return {
        "pts": np.ascontiguousarray(pts, np.float32),
        "P": np.ascontiguousarray(P),
        "sil": np.ascontiguousarray(obs.silhouette, np.uint8),
        "edge": np.ascontiguousarray(obs.edges, np.uint8),
        "shift": np.ascontiguousarray(rng.uniform(-20.0, 20.0, (n_evals, 3)), np.float32),
        "size": cams.image_size,
    }


def measure(
    n_points: int = 1000, n_evals: int = 7200, threads=None, repeats: int = 5, frame: int = 1, seed: int = 0
) -> dict:
    """Time the floor loop; one row per thread count (default: 1 and all usable cores).

    Returns ``{"n_points", "n_cameras", "n_evals", "repeats", "cflags", "rows": [...]}``, each row with
    ``threads``, ``seconds`` (every repeat), ``median_s``, ``proj_per_s`` (at the median), ``proj_per_s_best``
    (at the fastest repeat), ``frame_ms_7200`` (a 7200-evaluation frame at this ``n_points`` at the median
    rate) and ``checksum`` (the two sums, printed so the work cannot be optimised away; identical for every
    thread count up to float rounding). Raises :class:`FloorUnavailable` without a C compiler.
    """
    lib = build()
    if threads is None:
        threads = sorted({1, usable_cores()})
    threads = [threads] if isinstance(threads, int) else list(threads)
    d = probe_data(n_points, n_evals, frame, seed)
    W, H = d["size"]
    C = d["P"].shape[0]
    out = np.zeros(2, np.float64)

    def run(t: int, evals: int) -> float:
        s = lib.floor_run(d["pts"], n_points, d["P"], C, d["sil"], d["edge"], W, H, d["shift"], evals, t, out)
        if s < 0:
            raise RuntimeError("floor_run failed (bad arguments or out of memory)")
        return s

    rows = []
    for t in threads:
        run(t, max(1, n_evals // 10))  # warm-up: page in the maps, start the threads once
        secs = [run(t, n_evals) for _ in range(repeats)]
        med = statistics.median(secs)
        work = n_points * C * n_evals
        rows.append(
            {
                "threads": t,
                "seconds": secs,
                "median_s": med,
                "proj_per_s": work / med,
                "proj_per_s_best": work / min(secs),
                "frame_ms_7200": 1e3 * 7200 * n_points * C / (work / med),
                "checksum": (float(out[0]), float(out[1])),
            }
        )
    return {
        "n_points": n_points,
        "n_cameras": C,
        "n_evals": n_evals,
        "repeats": repeats,
        "cflags": " ".join(CFLAGS),
        "rows": rows,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--evals", type=int, default=7200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, nargs="*", default=None)
    ap.add_argument("--quick", action="store_true", help="720 evaluations, 3 repeats")
    a = ap.parse_args(argv)
    if a.quick:
        a.evals, a.repeats = 720, 3
    try:
        r = measure(a.points, a.evals, a.threads, a.repeats)
    except FloorUnavailable as e:
        print(e)
        return 1
    print(
        f"floor probe: {r['n_points']} points x {r['n_cameras']} cameras x {r['n_evals']} evaluations, "
        f"median of {r['repeats']} (gcc {r['cflags']})"
    )
    print("| threads | median s | projections/s (median) | projections/s (best) | 7200-eval frame ms | checksum |")
    print("|---:|---:|---:|---:|---:|---|")
    for row in r["rows"]:
        print(
            f"| {row['threads']} | {row['median_s']:.4f} | {row['proj_per_s'] / 1e6:.1f} M | "
            f"{row['proj_per_s_best'] / 1e6:.1f} M | {row['frame_ms_7200']:.1f} | "
            f"{row['checksum'][0]:.6g}, {row['checksum'][1]:.6g} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
