"""A run's results on the host: its records, their one summary, and the run folder they are written to.

Everything here is NumPy: the device side ends at :class:`apsojax.track.FrameRecord`.

- :class:`TrackResult` (per trial and frame) and :func:`mean_joint_error` (the paper's error measure);
- :func:`summarise` (= a :class:`RunningSummary` fed every frame at once) and :func:`table`, its markdown;
- :class:`RunWriter` (a run folder written one frame at a time) and :func:`read_run`;
- :func:`bootstrap_difference`, :func:`machine`, :func:`git_commit` and :func:`to_json` for reports.

**The summary** (:func:`summarise`'s keys; every std is the population std, ddof = 0):

- ``error_mm``: the mean 15-joint distance (mm) of each trial and frame, as ``mean`` (over every frame of every
  trial), ``std_across_trials`` (std of the per-trial means: how much a result depends on the seed),
  ``std_across_frames`` (std over every frame of every trial: how much the error varies along the sequence),
  ``worst`` (the largest frame error of any trial), ``worst_frame`` (its sequence frame) and ``worst_trial``;
  every value None without ground truth.
- ``overlap``: 2 − the whole-body fitness of each trial and frame (the paper's Table 4), with ``mean``,
  ``std_across_trials``, ``std_across_frames``.
- ``frames_lost`` and ``frames_recovered``: frames that failed the lost-track test, and those of them its
  recovery pass re-acquired (:mod:`apsojax.track`), per trial, mean over trials.
- ``evaluations_per_frame`` (fitness evaluations), ``repeats_per_frame`` (APSO's repeated steps),
  ``truncated_per_frame`` (steps whose PSO search was cut short by ``max_iterations``): means over trials
  and frames.
- ``seconds_per_frame``: the wall time of one frame's call for all trials together, the first frame (which
  compiles) left out when there are others; ``first_frame_seconds``; ``tracking_seconds`` (the sum).
- ``trials``, ``frames`` (counts), ``first_frame``, ``last_frame`` (sequence indices), and ``per_trial``: a
  row per trial with the same keys (``error_mm``: mean, std_across_frames, worst, worst_frame; ``overlap``:
  mean, std_across_frames).
- ``frames_with_skipped_views`` (how many frames were scored without some view: a lost view, see
  ``observe.missing_views``) and ``skipped_views``, the ``[frame, camera]`` pairs skipped (camera names when
  the summary knows them, else indices), from the ``views`` record.

**A run folder** (:class:`RunWriter`): ``joints.npy`` (trials, frames, 15, 3; world mm), ``poses.npy``
(trials, frames, 31), ``records/<field>.npy`` for the other :class:`TrackResult` fields (``fitness``,
``quality``, ``start_level``, ``repeats``, ``evaluations``, ``result``, ``next_level``, ``views``: (trials,
frames, ...); ``frames``,
``seconds``: (frames,)), ``summary.json``, ``summary.csv`` (a row per trial), ``config.yaml`` and
``body.yaml``. The arrays are preallocated for the run's frames (NaN, or −1 for integers, until written) and
each frame is written in place, so a frame costs the same at the end of a long run as at its start. The
summary is kept as running sums; summary.json and summary.csv are replaced atomically at most once a second
(``summary_every``) and when the writer closes. summary.json holds ``"status"`` (``"running: k of n
frames"``, ``"interrupted: REASON"`` or ``"complete"``), ``"frames_written"`` (k: the frames valid in the
arrays), ``"frames_total"``, the caller's facts (``meta``), ``"summary"`` (:func:`summarise`'s dict),
``"config"``, ``"machine"``, ``"commit"``, ``"apsojax_version"`` and ``"wall_seconds"``. A run that stops
early is cut to its k frames when the writer closes; a process killed outright leaves the full-length
arrays, of which :func:`read_run` reads the first ``frames_written`` (frames after the last summary, at most
a second's, are not counted). summary.json is strict JSON: every NaN or infinity, configuration values
included, is null (config.yaml keeps those exactly, e.g. ``.inf``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "TrackResult",
    "mean_joint_error",
    "RunningSummary",
    "summarise",
    "table",
    "RunWriter",
    "Run",
    "read_run",
    "bootstrap_difference",
    "machine",
    "git_commit",
    "to_json",
    "write_json",
    "stop_reason",
    "run_status",
    "TRUNCATED",
]

TRUNCATED = 1  # the PSO result code of a search cut short by max_iterations (0: the inertia schedule ran out)
SPREADS = {"trials": "std_across_trials", "frames": "std_across_frames"}


class TrackResult(NamedTuple):
    """Per trial and frame (arrays of shape (trials, frames, ...)); ``seconds`` per frame for the batch.

    The first fourteen fields are :class:`apsojax.track.FrameRecord`'s, stacked over frames (``poses`` is its
    ``pose``); ``result`` holds each step's PSO result code (:class:`apsojax.pso.RESULTS`, 0: the inertia
    schedule ran to its end; 1: cut short by ``max_iterations``).
    """

    poses: np.ndarray
    joints: np.ndarray
    fitness: np.ndarray
    quality: np.ndarray
    start_level: np.ndarray
    repeats: np.ndarray
    evaluations: np.ndarray
    result: np.ndarray
    next_level: np.ndarray  # the inertia level each step starts the next frame with (with `poses` and
    # `memory`, what a resumed run needs: see `resume_state`)
    views: np.ndarray  # (trials, frames, C) bool: the views each frame was scored on (False: lost, skipped)
    # NOTE: per trial although every trial of a frame reads the same views: it is a FrameRecord field like the
    # others, so the run folder, resume, chunks and multi-host gathering carry it with no code of their own.
    lost: np.ndarray  # the frame failed the lost-track test (apsojax.track)
    recovered: np.ndarray  # ... and its recovery pass passed it
    fitness_z: np.ndarray  # the lost-track test's statistic
    memory: np.ndarray  # (trials, frames, M) the running statistics after each frame (apsojax.track.Memory)
    seconds: np.ndarray  # (frames,) wall time of each frame's batched call (the first includes compilation)
    frames: np.ndarray  # (frames,) sequence frame indices

    @classmethod
    def from_records(cls, records, seconds, frames) -> "TrackResult":
        """Stack per-frame records (FrameRecords with a leading trial axis, in frame order)."""
        n = len(cls._fields) - 2
        bad = next((len(r) for r in records if len(r) != n), None)
        if bad is not None:
            raise ValueError(f"a frame record has {bad} fields, apsojax.track.FrameRecord has {n}")
        if records:
            cols = [np.stack([np.asarray(r[i]) for r in records], axis=1) for i in range(n)]
        else:
            cols = [np.zeros((0, 0)) for _ in range(n)]
        return cls(*cols, seconds=np.asarray(seconds, np.float64), frames=np.asarray(frames, np.int64))

    def errors(self, truth: np.ndarray) -> np.ndarray:
        """Mean 15-joint 3D error (mm) per trial and frame against ``truth`` (frames, 15, 3)."""
        return mean_joint_error(self.joints, truth)


def mean_joint_error(joints: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean Euclidean distance (mm) over the 15 joints (the paper's Table 3 measure)."""
    return np.linalg.norm(np.asarray(joints) - np.asarray(truth), axis=-1).mean(-1)


# ----------------------------------------------------------------------------------------------- summary


def _num(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


class _Moments:
    """Per-trial mean, variance and maximum of one (trials, frames) quantity, from running sums: adding frames
    costs what they are, not what came before. The sums are shifted by each trial's first value, so the
    variance keeps its precision."""

    def __init__(self, worst: bool = False):
        self.n, self.worst = 0, worst

    def add(self, x: np.ndarray, frames: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        if self.n == 0:
            self.shift, self.s1, self.s2 = x[:, 0].copy(), np.zeros(len(x)), np.zeros(len(x))
            self.max, self.at = np.full(len(x), -np.inf), np.zeros(len(x), np.int64)
        d = x - self.shift[:, None]
        self.s1 += d.sum(1)
        self.s2 += (d * d).sum(1)
        i = np.argmax(x, 1)
        m = x[np.arange(len(x)), i]
        better = m > self.max
        self.max, self.at = np.where(better, m, self.max), np.where(better, frames[i], self.at)
        self.n += x.shape[1]

    def stats(self, t: int | None = None) -> dict[str, Any]:
        """Overall (``t`` None) or trial ``t``'s mean, spreads and worst value; all None before any frame."""
        keys = ["mean", "std_across_trials", "std_across_frames"] if t is None else ["mean", "std_across_frames"]
        keys += ["worst", "worst_frame", "worst_trial"][: 3 if t is None else 2] if self.worst else []
        if not self.n:
            return dict.fromkeys(keys)
        d = self.s1 / self.n
        mean, var = self.shift + d, np.maximum(self.s2 / self.n - d * d, 0.0)
        if t is not None:
            values = [mean[t], math.sqrt(var[t]), self.max[t], self.at[t]]
        else:  # every trial has the same frames: the law of total variance
            w = int(np.argmax(self.max))
            values = [mean.mean(), mean.std(), math.sqrt(var.mean() + mean.var()), self.max[w], self.at[w], w]
        return {k: int(v) if k.startswith("worst_") else _num(v) for k, v in zip(keys, values)}


_COUNTS = ("evaluations", "repeats", "truncated")  # summed per frame: fitness evaluations, repeats, truncations
_FLAGS = ("lost", "recovered")  # counted per trial: frames lost, frames recovered


class RunningSummary:
    """The summary of a run (see the module docstring) fed frames in order, any number at a time, at a cost
    per frame that does not grow with the frames before; :meth:`as_dict` reads it at any point. ``cameras``:
    the sequence's camera names, for ``skipped_views`` (None: camera indices)."""

    def __init__(self, cameras=None):
        self.cameras = None if cameras is None else tuple(cameras)
        self.skipped: list[list] = []
        self.frames_skipping = 0
        self.error, self.overlap = _Moments(worst=True), _Moments()
        self.trials = self.frames = 0
        self.first = self.last = self.first_seconds = None
        self.rest_seconds, self.sums = 0.0, dict.fromkeys(_COUNTS + _FLAGS, 0.0)

    def add(self, chunk: TrackResult, truth: np.ndarray | None = None) -> RunningSummary:
        """Add ``chunk``'s frames; ``truth`` (chunk frames, 15, 3) aligned with ``chunk.frames``, or None."""
        frames = np.asarray(chunk.frames, np.int64)
        if len(frames) == 0:
            return self
        if truth is not None:
            self.error.add(mean_joint_error(chunk.joints, truth), frames)
        self.overlap.add(2.0 - np.asarray(chunk.fitness, np.float64), frames)
        counts = (chunk.evaluations, np.sum(chunk.repeats, -1), np.sum(np.asarray(chunk.result) == TRUNCATED, -1))
        counts += tuple(np.asarray(getattr(chunk, k)) != 0 for k in _FLAGS)
        for k, v in zip(_COUNTS + _FLAGS, counts):
            self.sums[k] = self.sums[k] + np.asarray(v, np.float64).sum(1)
        # every trial of a frame reads the same observations: the first trial's views are the frame's
        lost = ~np.asarray(chunk.views, bool)[0]  # (frames, C)
        self.frames_skipping += int(np.any(lost, 1).sum())
        for i, c in zip(*np.nonzero(lost)):
            self.skipped.append([int(frames[i]), self.cameras[c] if self.cameras else int(c)])
        secs = np.asarray(chunk.seconds, np.float64)
        if self.first_seconds is None:
            self.first_seconds, secs, self.first = float(secs[0]), secs[1:], int(frames[0])
        self.rest_seconds += float(secs.sum())
        self.trials, self.last, self.frames = len(chunk.fitness), int(frames[-1]), self.frames + len(frames)
        return self

    def as_dict(self) -> dict[str, Any]:
        n = self.frames
        per = {f"{k}_per_frame": self.sums[k] / max(n, 1) for k in _COUNTS}
        per |= {f"frames_{k}": self.sums[k] for k in _FLAGS}
        spf = _num(self.rest_seconds / (n - 1) if n > 1 else self.first_seconds)
        rows = [
            {"trial": t, "frames": n, "error_mm": self.error.stats(t), "overlap": self.overlap.stats(t)}
            | {k: _num(v[t]) for k, v in per.items()}
            | {"seconds_per_frame": spf}
            for t in range(self.trials)
        ]
        return (
            {"trials": self.trials, "frames": n, "first_frame": self.first, "last_frame": self.last}
            | {"error_mm": self.error.stats(), "overlap": self.overlap.stats()}
            | {k: _num(np.mean(v)) if n else None for k, v in per.items()}
            | {"seconds_per_frame": spf, "first_frame_seconds": _num(self.first_seconds)}
            | {"tracking_seconds": _num(self.first_seconds + self.rest_seconds) if n else None}
            | {"frames_with_skipped_views": self.frames_skipping, "skipped_views": list(self.skipped)}
            | {"per_trial": rows}
        )


def summarise(result: TrackResult, truth: np.ndarray | None = None, cameras=None) -> dict[str, Any]:
    """The summary of ``result`` (keys in the module docstring); ``truth`` (frames, 15, 3) aligned with
    ``result.frames`` (e.g. ``seq.ground_truth[result.frames]``), or None: error fields None; ``cameras``: the
    sequence's camera names (for ``skipped_views``), or None."""
    return RunningSummary(cameras).add(result, truth).as_dict()


def _pm(mean, std, fmt: str) -> str:
    if mean is None:
        return "—"
    return f"{mean:{fmt}}" if std is None else f"{mean:{fmt}} ± {std:{fmt}}"


def _f(x, fmt: str) -> str:
    return "—" if x is None else f"{x:{fmt}}"


def table(rows: Iterable[tuple[Mapping[str, Any], Mapping[str, Any]]], spread: str = "trials") -> str:
    """A markdown table of summaries: one row per ``(labels, summary)``, the labels' values first (their keys
    are the first columns' names), then error, worst frame, overlap, evaluations, repeats, truncated searches
    and seconds per frame. ``spread``: which std each "±" shows, ``"trials"`` or ``"frames"`` (the header says
    which; a per-trial row has only the spread across frames)."""
    rows, key = list(rows), SPREADS[spread]
    words = key.replace("_", " ")
    header = [
        *(rows[0][0] if rows else ()),
        f"error mm (mean ± {words})",
        "worst frame mm",
        f"overlap (mean ± {words})",
        "evaluations/frame",
        "repeats/frame",
        "truncated searches/frame",
        "s/frame (all trials)",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for labels, s in rows:
        e, o = s["error_mm"], s["overlap"]
        worst = "—" if e["worst"] is None else f"{e['worst']:.1f} (frame {e['worst_frame']})"
        cells = [
            *map(str, labels.values()),
            _pm(e["mean"], e.get(key), ".1f"),
            worst,
            _pm(o["mean"], o.get(key), ".3f"),
            _f(s["evaluations_per_frame"], ".0f"),
            _f(s["repeats_per_frame"], ".2f"),
            _f(s["truncated_per_frame"], ".2f"),
            _f(s["seconds_per_frame"], ".3g"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------- run folder


def to_json(obj: Any) -> str:
    """Strict JSON (indented): NumPy values as Python ones, every NaN or infinity as null."""

    def clean(x):
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple, np.ndarray)):
            return [clean(v) for v in x]
        if isinstance(x, np.generic):
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return str(x) if isinstance(x, Path) else x

    return json.dumps(clean(obj), indent=1, allow_nan=False) + "\n"


# Fault injection for tests: with APSOJAX_KILL_AT_REPLACE=N the process SIGKILLs itself in the middle of its
# N-th atomic file replacement (the new file written, not yet renamed), as a power cut would stop it; with
# APSOJAX_KILL_AFTER_FRAMES=K, right after a RunWriter has written its K-th frame.
_REPLACES = [0]


def _replace(path: Path, data: bytes) -> None:
    """Write ``path`` atomically and durably (write a temporary file, fsync, rename, fsync the folder): a reader,
    or a run resumed after a crash, sees the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    _REPLACES[0] += 1
    if os.environ.get("APSOJAX_KILL_AT_REPLACE") == str(_REPLACES[0]):
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # a folder that cannot be opened (some platforms): the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json(path: str | Path, obj: Any) -> None:
    """:func:`to_json` of ``obj``, written atomically."""
    _replace(Path(path), to_json(obj).encode())


def stop_reason(e: BaseException) -> str:
    """What stopped a run, in one line (for ``"interrupted: ..."``)."""
    if isinstance(e, KeyboardInterrupt):
        return "KeyboardInterrupt"
    return f"{type(e).__name__}: {' '.join(str(e).split()) or '(no message)'}"


def _flat(row: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, Mapping) else {f"{prefix}{k}": v})
    return out


_ARRAYS = {"joints": "joints.npy", "poses": "poses.npy"}  # the rest under records/: see the module docstring


def _file(run: Path, field: str) -> Path:
    return run / _ARRAYS.get(field, f"records/{field}.npy")


class RunWriter:
    """Write a run folder (format in the module docstring) one frame at a time, at a constant cost per frame.

    ``append(frame, record, seconds)`` is :meth:`apsojax.Tracker.run`'s ``on_frame``; :meth:`close` (or leaving
    a ``with`` block, which marks an exception as ``"interrupted: ..."``) ends it. ``ground_truth``: the
    sequence's (n_frames, 15, 3) joints indexed by sequence frame, or None; ``meta``: JSON-able facts of the
    run for summary.json; ``cameras``: the sequence's camera names (summary.json's ``"cameras"``, and the names
    in ``skipped_views``); ``config`` (:class:`apsojax.config.RunConfig`) and ``body``
    (:class:`apsojax.BodyDims`) are written as config.yaml and body.yaml; ``summary_every``: the least seconds
    between two summary writes (0: after every frame).
    """

    def __init__(
        self,
        path,
        n_frames: int,
        *,
        ground_truth=None,
        meta: Mapping[str, Any] | None = None,
        config=None,
        body=None,
        initial_pose=None,
        summary_every: float = 1.0,
        cameras=None,
    ):
        from . import __version__

        self.path, self.n, self.k = Path(path), int(n_frames), 0
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "records").mkdir(exist_ok=True)
        for field in TrackResult._fields:  # a previous run's arrays would pass for this one's
            _file(self.path, field).unlink(missing_ok=True)
        self.truth, self.summary, self.closed, self.every = ground_truth, RunningSummary(cameras), False, summary_every
        self._arrays: dict[str, np.ndarray] | None = None
        self._t0 = time.perf_counter()
        self.info: dict[str, Any] = {"status": "", "frames_written": 0, "frames_total": self.n, **(meta or {})}
        if cameras is not None:
            self.info["cameras"] = list(cameras)
        if config is not None:
            from .config import dump_config

            _replace(self.path / "config.yaml", dump_config(config).encode())
            self.info["config"] = config.to_dict()
        if body is not None:
            body.to_yaml(self.path / "body.yaml")
        if initial_pose is not None:  # what a resumed run starts its first frame's `previous` from
            buf = io.BytesIO()
            np.save(buf, np.asarray(initial_pose, np.float32), allow_pickle=False)
            _replace(self.path / "initial_pose.npy", buf.getvalue())
        self.info.update(
            machine=machine(),
            commit=git_commit(),
            apsojax_version=__version__,
            notes="statistics: see apsojax.results; NaN and infinity are written as null",
        )
        self._write(f"running: 0 of {self.n} frames")

    def _allocate(self, chunk: TrackResult, keep: int = 0) -> dict[str, np.ndarray]:
        """Full-length memory-mapped arrays, their first ``keep`` frames from ``chunk`` (a resumed run's)."""
        arrays = {}
        for field, a in chunk._asdict().items():
            dtype = np.float32 if field in _ARRAYS else a.dtype
            shape = (self.n,) if a.ndim == 1 else (a.shape[0], self.n, *a.shape[2:])
            path = _file(self.path, field)
            if keep:
                old = np.load(path, mmap_mode="r", allow_pickle=False)
                if old.shape == shape and old.dtype == dtype:  # a killed run's arrays: continue them in place
                    del old
                    arrays[field] = np.lib.format.open_memmap(path, mode="r+")
                    continue
                del old
            # a new file beside the old one, renamed over it once it holds the kept frames (a kill in between
            # leaves the old file, which holds the same frames)
            tmp = path.with_name(path.name + ".tmp")
            m = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=shape)
            # "not written": never a valid value (a bool record has none; the frames and evaluations tell)
            m[...] = np.nan if np.issubdtype(dtype, np.floating) else False if np.dtype(dtype).kind == "b" else -1
            if keep:
                if a.ndim == 1:
                    m[:keep] = a[:keep]
                else:
                    m[:, :keep] = a[:, :keep]
            m.flush()
            os.replace(tmp, path)
            arrays[field] = m
        return arrays

    def append(self, frame: int, record, seconds: float) -> None:
        """Write one frame's record (a FrameRecord with a leading trial axis) and update the summary."""
        if self.closed or self.k >= self.n:
            raise ValueError(f"{self.path}: the run is {'closed' if self.closed else 'full'} ({self.k} of {self.n})")
        chunk = TrackResult.from_records([record], [seconds], [frame])
        if self._arrays is None:
            self._arrays = self._allocate(chunk)
        for field, m in self._arrays.items():
            a = getattr(chunk, field)
            if a.ndim == 1:
                m[self.k] = a[0]
            else:
                m[:, self.k] = a[:, 0]
        self.k += 1  # the memory-mapped pages are the file's: they outlive this process, so count them now
        truth = None if self.truth is None else np.asarray(self.truth[int(frame)])[None]
        self.summary.add(chunk, truth)
        if time.perf_counter() - self._written >= self.every:
            self._write(f"running: {self.k} of {self.n} frames")
        if os.environ.get("APSOJAX_KILL_AFTER_FRAMES") == str(self.k):
            import signal

            os.kill(os.getpid(), signal.SIGKILL)

    @classmethod
    def reopen(cls, path, *, ground_truth=None, summary_every: float = 1.0) -> "RunWriter":
        """Continue writing a run folder that stopped (killed, interrupted) after its last complete frame: the
        frames it holds are kept and counted into the summary, the next :meth:`append` writes the frame after
        them. See :func:`resume_state` for the state a tracker continues from."""
        path = Path(path)
        run = read_run(path)
        self = cls.__new__(cls)
        self.path, self.k, self.info = path, len(run.result.frames), run.info
        self.n = int(run.info["frames_total"])
        cameras = run.info.get("cameras")
        self.truth, self.summary, self.closed, self.every = ground_truth, RunningSummary(cameras), False, summary_every
        if self.k:
            truth = None if ground_truth is None else np.asarray(ground_truth)[run.result.frames]
            self.summary.add(run.result, truth)
        self._t0 = time.perf_counter() - float(run.info.get("wall_seconds") or 0.0)
        self._arrays = self._allocate(run.result, keep=self.k) if self.k else None
        self._write(f"running: {self.k} of {self.n} frames (resumed)")
        return self

    def _write(self, status: str) -> None:
        self._written = time.perf_counter()
        for m in (self._arrays or {}).values():  # the frames counted below are on disk before the count is
            m.flush()
        s = self.summary.as_dict()
        self.info.update(status=status, frames_written=self.k, wall_seconds=time.perf_counter() - self._t0, summary=s)
        self.info.update(pid=os.getpid(), host=platform.node(), heartbeat=time.time())
        rows = [_flat(r) for r in s["per_trial"]]
        text = io.StringIO()
        w = csv.DictWriter(text, list(rows[0]) if rows else ["trial"], lineterminator="\n")
        w.writeheader()
        w.writerows({k: "" if v is None else v for k, v in r.items()} for r in rows)
        _replace(self.path / "summary.csv", text.getvalue().encode())
        write_json(self.path / "summary.json", self.info)

    def close(self, status: str | None = None) -> dict[str, Any]:
        """End the run: cut the arrays to the frames written, then write the final summary.json with ``status``
        (default: ``"complete"`` when every frame was written, else ``"interrupted: ..."``). Returns it."""
        if self.closed:
            return self.info
        self.closed = True
        if status is None:
            status = "complete" if self.k == self.n else f"interrupted: stopped after {self.k} of {self.n} frames"
        arrays, self._arrays = self._arrays or {}, None
        while arrays:
            field, m = arrays.popitem()
            m.flush()
            if self.k < self.n:  # once per run: a shorter .npy has to be rewritten
                part = np.array(m[: self.k] if m.ndim == 1 else m[:, : self.k])
                del m  # unmapped before it is replaced
                buf = io.BytesIO()
                np.save(buf, part, allow_pickle=False)
                _replace(_file(self.path, field), buf.getvalue())
        self._write(status)
        return self.info

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, kind, e, tb) -> None:
        self.close(None if e is None else f"interrupted: {stop_reason(e)}")


def run_status(info: Mapping[str, Any]) -> str:
    """``"complete"``, ``"interrupted"`` (stopped by an error or Ctrl-C, and said so), ``"running"`` (its process
    is alive) or ``"died"`` (it says running, but the process that wrote it is gone: killed, or the machine
    stopped) — from a run's summary.json. On another host than the writer's, a run whose heartbeat is older
    than 10 minutes counts as died."""
    status = str(info.get("status", ""))
    if status == "complete":
        return "complete"
    if status.startswith("interrupted"):
        return "interrupted"
    pid, host = info.get("pid"), info.get("host")
    if pid is not None and host == platform.node():
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return "died"
        except PermissionError:  # alive, another user's
            return "running"
        return "running"
    beat = info.get("heartbeat")
    return "running" if beat is not None and time.time() - float(beat) < 600 else "died"


class Run(NamedTuple):
    """A run folder read back: its records, its summary (:func:`summarise`'s keys) and all of summary.json."""

    result: TrackResult
    summary: dict[str, Any]
    info: dict[str, Any]


def read_run(path) -> Run:
    """Read a run folder written by :class:`RunWriter`, finished or not: the first ``frames_written`` frames."""
    path = Path(path)
    if not (path / "summary.json").is_file():
        raise FileNotFoundError(f"{path / 'summary.json'}: not found; is {path} a run folder (`apsojax track`)?")
    try:
        return _read_run(path)
    except (OSError, EOFError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a readable run folder: {type(e).__name__}: {' '.join(str(e).split())}") from e


def _read_run(path: Path) -> Run:
    info = json.loads((path / "summary.json").read_text())
    k = int(info["frames_written"])
    if k:  # only frames whose every record was written (a crash may lose pages the summary counted)
        frames = np.load(_file(path, "frames"), mmap_mode="r", allow_pickle=False)
        evals = np.load(_file(path, "evaluations"), mmap_mode="r", allow_pickle=False)
        ok = (np.asarray(frames[:k]) >= 0) & np.all(np.asarray(evals[:, :k]) >= 0, axis=0)
        k = int(np.argmin(ok)) if not ok.all() else k
        del frames, evals
    if k == 0:
        return Run(TrackResult.from_records([], [], []), info["summary"], info)
    cols = {}
    for field in TrackResult._fields:
        m = np.load(_file(path, field), mmap_mode="r", allow_pickle=False)
        cols[field] = np.array(m[:k] if m.ndim == 1 else m[:, :k])
        del m
    _check_shapes(path, cols, k)
    return Run(TrackResult(**cols), info["summary"], info)


def _check_shapes(path: Path, cols: dict[str, np.ndarray], k: int) -> None:
    """Every record holds the ``k`` frames summary.json counts, and every per-trial record the same trials; the
    joints are (trials, frames, 15, 3) and the poses (trials, frames, 31). A hostile review's run folder with
    records of different lengths (an array from another run copied in) was read to its shortest silently."""
    trials = cols["poses"].shape[0] if cols["poses"].ndim >= 2 else None
    for field, a in cols.items():
        per_trial = field not in ("seconds", "frames")
        got = a.shape[1] if per_trial and a.ndim >= 2 else a.shape[0] if not per_trial else None
        if got != k:
            raise ValueError(f"{_file(path, field)}: holds {got} frames, summary.json counts {k}")
        if per_trial and a.shape[0] != trials:
            raise ValueError(f"{_file(path, field)}: holds {a.shape[0]} trials, {_file(path, 'poses')} {trials}")
    for field, tail in {"poses": "31", "joints": "15, 3"}.items():
        if ", ".join(map(str, cols[field].shape[2:])) != tail:
            raise ValueError(f"{_file(path, field)}: shape {cols[field].shape}, expected (trials, frames, {tail})")


# ------------------------------------------------------------------------------------------------ reports


def bootstrap_difference(a, b, n_resamples: int, rng) -> tuple[float, float, float]:
    """mean(a) − mean(b) and its 95% percentile bootstrap interval, resampling each set of trials with
    replacement (the two methods' trials are independent)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ia = rng.integers(0, len(a), (n_resamples, len(a)))
    ib = rng.integers(0, len(b), (n_resamples, len(b)))
    d = a[ia].mean(1) - b[ib].mean(1)
    lo, hi = np.percentile(d, [2.5, 97.5])
    return float(a.mean() - b.mean()), float(lo), float(hi)


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({platform.machine()})"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """The machine a number was measured on: OS, CPU, cores (usable by this process), load, device, versions."""
    import jax

    cores = os.cpu_count()
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else cores
    load = ", load average %.2f %.2f %.2f" % os.getloadavg() if hasattr(os, "getloadavg") else ""
    dev = jax.devices()[0]
    kind = dev.platform if dev.device_kind.lower() == dev.platform.lower() else f"{dev.platform} {dev.device_kind}"
    return (
        f"{platform.system()} {_cpu()}, {cores} CPU cores ({usable} usable){load}; {len(jax.devices())} × {kind} "
        f"device; jax {jax.__version__}, Python {platform.python_version()}"
    )


def git_commit() -> str:
    """The commit of apsojax's working tree (short hash, marked if apsojax/ has uncommitted changes), or
    ``"unknown"`` outside a git checkout."""
    here = Path(__file__).resolve().parent

    def git(*args):
        return subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, check=True).stdout.strip()

    try:
        if not git("ls-files", "__init__.py"):  # an installed copy inside some other checkout
            return "unknown"
        rev = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", ".")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + (" (apsojax/ has uncommitted changes)" if dirty else "")
