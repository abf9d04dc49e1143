"""What a command checks about where it writes and what it reads back, before it starts any work.

- :func:`check_out_dir`: an output folder (``track``/``demo --out``, ``compare --out``, ``overlay --out``) is
  refused when it is, or lies inside, an input folder (the sequence, the run being drawn), when it is an input
  file or would overwrite one, when it is a file, when it cannot be written, or when it already holds output
  (another run, compare report or overlays) — unless ``overwrite``, which then removes that output's own files
  (and nothing else) so no earlier file is left beside the new ones. A run still running is never replaced.
- :func:`check_out_file`: the same for an output file (``thresholds --out``).
- :func:`check_run_for_overlay`: a run folder read back for ``overlay``: readable, its arrays consistent with
  summary.json, finite, of the sequence given.

Every problem raises :class:`OutputError` or :class:`RunFolderError` (ValueErrors) with one line naming the
flag or file and what is wrong; nothing here writes anything that stays (the writability probe is removed).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = [
    "OutputError",
    "RunFolderError",
    "RUN_FILES",
    "COMPARE_FILES",
    "check_out_dir",
    "check_out_file",
    "check_run_for_overlay",
]

RUN_FILES: tuple[str, ...] = (
    "summary.json",
    "summary.csv",
    "joints.npy",
    "poses.npy",
    "records",
    "config.yaml",
    "body.yaml",
    "initial_pose.npy",
    "export",
)
"""What a run folder (:class:`apsojax.results.RunWriter`) holds, with ``export/`` (``apsojax export``'s default
place, whose files describe the old run); ``--overwrite`` removes these (and their ``.tmp`` siblings), nothing
else."""

COMPARE_FILES: tuple[str, ...] = ("compare.json", "compare.md")
"""What ``compare --out`` writes."""

_RUN_MARKERS = ("summary.json", "joints.npy", "poses.npy", "records")


class OutputError(ValueError):
    """An output path would destroy an input or earlier output, or cannot be written."""


class RunFolderError(ValueError):
    """A run folder cannot be read back, or does not belong to the sequence it is used with."""


def _resolve(p: Path) -> Path:
    return Path(os.path.abspath(Path(p).expanduser())).resolve()


def _within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _inputs(inputs: Iterable[Any]) -> list[tuple[Path, Path]]:
    """(as given, resolved) of the inputs that exist (a missing one is its reader's error)."""
    pairs = [(Path(p), _resolve(Path(p))) for p in inputs if p is not None and str(p) != ""]
    return [(g, r) for g, r in pairs if r.exists()]


def _check_inputs(flag: str, out: Path, target: Path, inputs, writes: tuple[str, ...]) -> None:
    """Refuse ``target`` (resolved ``out``) inside an input folder, equal to an input file, or holding an
    input file among the names it writes."""
    for given, real in _inputs(inputs):
        if real.is_dir():
            if _within(target, real):
                where = "is" if target == real else "is inside"
                raise OutputError(
                    f"{flag} {out}: {where} the input folder {given}; the output would be written into (and could "
                    "overwrite) the input: choose a folder outside it"
                )
        else:
            if target == real:
                raise OutputError(f"{flag} {out}: is the input file {given}; choose another path")
            written = real.name in writes or real.name.endswith(".tmp")
            if (real.parent == target and written) or ("records" in writes and target / "records" in real.parents):
                raise OutputError(
                    f"{flag} {out}: holds the input file {given}, which the output would overwrite; move the input "
                    "or write elsewhere"
                )


def _check_writable(flag: str, out: Path, folder: bool) -> None:
    """Create ``out`` (a folder, or a file's parent) and a probe file in it, then remove what was created."""
    target = out if folder else out.parent
    made = []
    p = _resolve(target)
    while not p.exists():
        made.append(p)
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"{flag} {out}: cannot create it: {p} is a file, not a folder")
    probe = None
    try:
        for d in reversed(made):
            d.mkdir()
        probe = _resolve(target) / f".apsojax-write-test-{os.getpid()}"
        probe.write_bytes(b"")
    except OSError as e:
        raise OutputError(f"{flag} {out}: cannot write there: {e.strerror or e}") from None
    finally:
        if probe is not None:
            probe.unlink(missing_ok=True)
        for d in made:  # innermost first
            try:
                d.rmdir()
            except OSError:
                break


def _status(folder: Path) -> tuple[str, dict]:
    """A run folder's state from its summary.json: (status word, info), "" when unreadable."""
    try:
        info = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return "", {}
    if not isinstance(info, dict):
        return "", {}
    try:
        from .results import run_status
    except ImportError:  # pragma: no cover - older results.py
        return str(info.get("status", "")).split(":")[0], info
    try:
        return run_status(info), info
    except (TypeError, ValueError):
        return "", info


# --overwrite's earlier output, moved aside (not removed) when the folder is checked: the command may still fail
# on an input it reads later (a --frames range, a config key, a missing pose file), and then the earlier output
# must still be there. `finish_overwrite` removes it once the command has succeeded or has started writing.
# (folder, stash folder, the names and globs the new output uses)
_STASHED: list[tuple[Path, Path, tuple[str, ...], tuple[str, ...]]] = []
STASH_PREFIX = ".apsojax-replaced-"


def _stash(folder: Path, names: Iterable[str], writes: Iterable[str], patterns: Iterable[str]) -> None:
    """Move ``names`` (and their ``.tmp`` siblings) of ``folder`` into a hidden folder beside them (renames on one
    file system: nothing is copied), to be removed or put back by `finish_overwrite`."""
    stash = folder / f"{STASH_PREFIX}{os.getpid()}"
    if stash.exists():
        shutil.rmtree(stash)
    stash.mkdir()
    for name in names:
        for p in (folder / name, folder / (name + ".tmp")):
            if p.exists() or p.is_symlink():
                p.rename(stash / p.name)
    _STASHED.append((folder, stash, tuple(writes), tuple(patterns)))


def finish_overwrite(ok: bool) -> list[Path]:
    """End what ``--overwrite`` started: after a command that succeeded, or that failed after it began writing
    its new output, the earlier output is removed; after one that failed before writing anything, it is moved
    back. Returns the folders whose earlier output was put back."""
    restored = []
    while _STASHED:
        folder, stash, writes, patterns = _STASHED.pop()
        started = any((folder / n).exists() or (folder / (n + ".tmp")).exists() for n in writes)
        started = started or any(True for pat in patterns for _ in folder.glob(pat))
        if not ok and not started and stash.is_dir():
            for p in stash.iterdir():
                if not (folder / p.name).exists():
                    p.rename(folder / p.name)
            restored.append(folder)
        shutil.rmtree(stash, ignore_errors=True)
    return restored


def check_out_dir(
    out: Path | str,
    inputs: list[Path],
    overwrite: bool,
    *,
    resume: bool = False,
    flag: str = "--out",
    writes: tuple[str, ...] = RUN_FILES,
    what: str = "run",
    patterns: tuple[str, ...] = (),
) -> None:
    """Check the output folder ``out`` of a command before it does any work; raise :class:`OutputError` (one line
    naming ``flag``) if

    - it is, or is inside, one of the ``inputs`` folders (a sequence: ``--out SEQ/ground_truth`` would write
      over the ground truth), is one of the ``inputs`` files, or holds one under a name it writes;
    - it is an existing file, or cannot be created or written;
    - it already holds output (``writes``: a run folder's files by default; ``patterns``: globs such as
      ``frame_*.png``), unless ``overwrite`` (which removes those files first, so none of the earlier output
      is left beside the new) or ``resume`` (a run to continue: left as it is). A run that is still running
      is refused either way, and a folder whose files collide with ``writes`` but is not a run is never
      cleared.
    """
    if not str(out).strip():
        raise OutputError(f"{flag} {str(out)!r}: an empty path; give a folder")
    out = Path(out)
    target = _resolve(out)
    _check_inputs(flag, out, target, inputs, writes)
    if target.exists() and not target.is_dir():
        raise OutputError(f"{flag} {out}: exists and is not a folder")
    if target.is_dir():
        present = [n for n in writes if (target / n).exists() or (target / n).is_symlink()]
        present += sorted(p.name for pat in patterns for p in target.glob(pat))
        if present:
            is_run = what != "run" or any((target / m).exists() for m in _RUN_MARKERS)
            status, info = _status(target) if what == "run" else ("", {})
            if what == "run" and status == "running":
                pid = f" (pid {info.get('pid')})" if info.get("pid") is not None else ""
                raise OutputError(f"{flag} {out}: holds a run that is still running{pid}; stop it or write elsewhere")
            if resume and what == "run":
                return
            if not is_run or what == "run" and not (target / "summary.json").is_file():
                raise OutputError(
                    f"{flag} {out}: already holds {', '.join(present[:3])} but is not a {what} folder; choose "
                    "another folder"
                )
            if not overwrite:
                desc = f"another {what}" + (f" (status: {status})" if status else "")
                raise OutputError(
                    f"{flag} {out}: holds {desc}; add --overwrite to replace it, or choose another folder"
                )
            _check_writable(flag, out, folder=True)
            # moved aside, removed once the command succeeds or starts writing (`finish_overwrite`)
            names = [n for n in writes if n in present] + [n for n in present if n not in writes]
            _stash(target, names, writes, patterns)
            return
    _check_writable(flag, out, folder=True)


def check_out_file(out: Path | str, inputs: list[Path], overwrite: bool, *, flag: str = "--out") -> None:
    """Check an output file ``out`` (e.g. ``thresholds --out FILE``): not inside an input folder, not an input
    file, not a folder, writable, and not an existing file unless ``overwrite``; :class:`OutputError` else."""
    if not str(out).strip():
        raise OutputError(f"{flag} {str(out)!r}: an empty path; give a file name")
    out = Path(out)
    target = _resolve(out)
    _check_inputs(flag, out, target, inputs, ())
    if target.is_dir():
        raise OutputError(f"{flag} {out}: is a folder; give a file name")
    if target.exists() and not overwrite:
        raise OutputError(f"{flag} {out}: exists; add --overwrite to replace it, or choose another file")
    _check_writable(flag, out, folder=False)


# ------------------------------------------------------------------------------------------- run folders


def read_run_summary(run: Path | str, error: type[Exception] = RunFolderError) -> dict:
    """The summary.json of run folder ``run``, checked to be a run's with at least one frame written; raises
    ``error`` (one line naming the file and the problem) otherwise."""
    run = Path(run)
    if not run.is_dir():
        raise error(f"{run}: run folder not found (make one with `apsojax track SEQ --out DIR`)")
    summary = run / "summary.json"
    if not summary.is_file():
        raise error(f"{run}: not a run folder of `apsojax track` (no summary.json)")
    try:
        info = json.loads(summary.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise error(f"{summary}: not readable as JSON: {' '.join(str(e).split())}") from None
    if not isinstance(info, dict):
        raise error(f"{summary}: expected a JSON object (a run's summary), got {type(info).__name__}")
    k = info.get("frames_written")
    if isinstance(k, bool) or not isinstance(k, int) or k < 0 or "summary" not in info:
        raise error(f"{summary}: not a run's summary (no valid 'frames_written' / 'summary')")
    if k == 0:
        raise error(f"{run}: the run has no frames written yet (status: {info.get('status', '?')})")
    return info


def check_run_for_overlay(run: Path | str, seq, trial: int):
    """The run folder ``run`` read back (:func:`apsojax.results.read_run`) and checked for drawing ``trial``
    over ``seq``: summary.json is a run's and names this sequence (path, or name and frame count), the arrays
    are there, readable, of the shapes summary.json says, their frames inside the sequence, and the trial's
    poses finite. Returns the `Run`; raises :class:`RunFolderError` naming the file and the problem."""
    import numpy as np

    from .results import TrackResult, read_run

    run = Path(run)
    info = read_run_summary(run)
    summary, k = run / "summary.json", info["frames_written"]

    recorded = info.get("sequence")
    if isinstance(recorded, dict):
        path, name, frames = recorded.get("path"), recorded.get("name"), recorded.get("frames")
        here = _resolve(Path(seq.path))
        same_path = path is not None and _resolve(Path(str(path))) == here
        if not same_path and (name != seq.name or frames != seq.n_frames):
            raise RunFolderError(
                f"{summary}: the run tracked sequence {name!r} ({frames} frames, {path}), not {seq.name!r} "
                f"({seq.n_frames} frames, {seq.path}); give the run's own --sequence"
            )
        if frames is not None and frames != seq.n_frames:
            raise RunFolderError(
                f"{summary}: the run tracked {frames} frames of {path}, but {seq.path} now has {seq.n_frames}"
            )

    from .results import _file  # the run folder's layout, in one place

    for field in ("poses", "frames"):
        p = _file(run, field)
        if not p.is_file():
            raise RunFolderError(f"{p}: missing from the run folder")
        try:
            m = np.load(p, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            size = p.stat().st_size
            why = "empty file (0 bytes)" if size == 0 else " ".join(str(e).split())
            raise RunFolderError(f"{p}: not a readable .npy array: {why}") from None
        need = 1 if field == "frames" else 2
        if m.ndim < need or m.shape[need - 1] < k:
            raise RunFolderError(
                f"{p}: shape {m.shape}, but {summary.name} says {k} frames were written; the run folder is damaged"
            )
        del m
    try:
        res: TrackResult = read_run(run).result
    except (OSError, ValueError, EOFError, KeyError, TypeError, IndexError) as e:
        raise RunFolderError(f"{run}: the run folder is not readable: {' '.join(str(e).split())}") from None
    poses, frames = np.asarray(res.poses), np.asarray(res.frames)
    if poses.dtype.kind != "f":
        raise RunFolderError(f"{_file(run, 'poses')}: dtype {poses.dtype}, expected float poses")
    if poses.ndim != 3 or poses.shape[2] != 31:
        raise RunFolderError(f"{_file(run, 'poses')}: shape {poses.shape}, expected (trials, frames, 31)")
    if frames.shape != (poses.shape[1],) or frames.dtype.kind not in "iu":
        raise RunFolderError(f"{_file(run, 'frames')}: {frames.shape} {frames.dtype}, expected {poses.shape[1]} ints")
    if frames.size and (frames.min() < 0 or frames.max() >= seq.n_frames):
        raise RunFolderError(
            f"{_file(run, 'frames')}: frames {int(frames.min())}..{int(frames.max())}, outside the "
            f"{seq.n_frames} frames of {seq.path}"
        )
    if isinstance(trial, bool) or not isinstance(trial, int) or not 0 <= trial < poses.shape[0]:
        raise RunFolderError(
            f"--trial {trial}: out of range; {run} holds {poses.shape[0]} trial(s) (0..{poses.shape[0] - 1})"
        )
    bad = np.argwhere(~np.isfinite(poses[trial]))
    if bad.size:
        raise RunFolderError(
            f"{_file(run, 'poses')}: trial {trial} has non-finite poses (NaN or inf), first at sequence frame "
            f"{int(frames[bad[0][0]])}; the run folder is damaged"
        )
    return res
