"""The ``apsojax`` command line: track sequences with APSO / HPSO / PSO / APF, derive thresholds, compare methods.

```
apsojax demo       [--frames N] [--trials K] [--seed S] [--method M] [--config FILE] [--out DIR]
                                                        track the bundled example walk (default: APSO, 29 frames)
apsojax track      SEQ --out DIR [--method M] [--trials K] [--seed S] [--config FILE]
                   [--frames START:STOP] [--init-from-gt FRAME | --init-pose FILE] [--overwrite | --resume]
                   [--missing-views error|skip]     skip: a view lost at a frame is left out of that frame
                   [--keypoints DIR | --no-keypoints]   2D keypoints (OpenPose JSON): a fitness term while tracking,
                                         and without ground truth or --init-pose a cue of the first frame
apsojax thresholds SEQ --out FILE [--config FILE] [--frames START:STOP]     §6.2 from the ground truth
apsojax compare    SEQ... [--trials 5] [--methods hpso apso pso apf] [--config FILE] [--out DIR] [--bootstrap 2000]
                   [--seed S] [--frames START:STOP] [--init-pose FILE]       Tables 3 and 4, bootstrap CIs
apsojax render     BVH --out SEQ [--fps 30] [--start 1] [--stop N] [--max-frames N] [--seed 0]
                   [--clutter low|high|heavy] [--shadow [STRENGTH]] [--exposure-drift A]
apsojax overlay    RUN --sequence SEQ --out DIR [--trial 0] [--no-mp4]   the estimated model over the images
apsojax import     --videos DIR --calibration FILE --out SEQ [--scale S] [--frames A:B] [--cameras ...]
                                                        a real capture (videos + TOML/EasyMocap/OpenCV) to a sequence
apsojax export     RUN --format trc|bvh|csv [--trial K|all] [--out FILE] [--units mm|cm|m] [--axes yup|world]
                   [--fps F] [--up X Y Z] [--overwrite]     a run's joints (TRC), motion (BVH) or both (CSV) out
```

A run folder (`track`, `demo --out`; format in :mod:`apsojax.results`) holds joints.npy (trials, frames, 15, 3;
world mm, DATASET.md joint order), poses.npy (trials, frames, 31), records/ (the other TrackResult fields),
summary.json, summary.csv, config.yaml (`apsojax.config.dump_config`), body.yaml (the dimensions tracked
with) and initial_pose.npy, each frame appended as it is tracked; a run stopped by an error keeps what it
computed, marked ``"status": "interrupted: ..."``, and a killed one continues with ``--resume`` (bitwise the
uninterrupted run). An ``--out`` inside an input folder is refused; one holding another run needs
``--overwrite`` (which removes that run's files only). Seeds are 0 .. 2³² − 1.

``--missing-views skip`` (``track``, ``compare``, ``demo``; config ``observe.missing_views``) tracks a frame whose
view is missing or unreadable on its other views (at least 2), with one ``apsojax: warning: ...`` line naming
the file; records/views.npy and summary.json (``frames_with_skipped_views``, ``skipped_views``) record it.

Every command takes ``--config FILE`` where it tracks (see ``apsojax/configs/default.yaml``), ``--debug``
(show a traceback on error) and ``--progress/--no-progress`` (default: bars when stderr is a terminal).
Errors print one line, ``apsojax: error: ...``, to stderr and exit non-zero.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Any

__all__ = ["main", "build_parser"]


class CLIError(Exception):
    """A problem with what the user asked for; printed as one line."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors become one line (no usage dump), reported by `main`."""

    def error(self, message):
        raise _UsageError(f"{self.prog}: {message}")


# ------------------------------------------------------------------------------------------------- helpers


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text or type(e).__name__


def _progress(args) -> bool:
    p = getattr(args, "progress", None)
    return sys.stderr.isatty() if p is None else bool(p)


def _fmt_s(seconds: float) -> str:
    m, s = divmod(float(seconds), 60.0)
    return f"{int(m)} min {s:.0f} s" if m >= 1 else f"{s:.1f} s"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line on stderr, ``apsojax: warning: ...`` (through tqdm, so a progress bar stays whole)."""
    from tqdm.auto import tqdm

    tqdm.write(f"apsojax: warning: {_one_line(message)}", file=sys.stderr)


def _version() -> str:
    from . import __version__

    return __version__


def _frame_range(spec: str | None, n_frames: int) -> tuple[int, int]:
    """``START:STOP`` (either may be empty; negative counts from the end) as (start, stop): the pose at START
    is the initial one, frames START+1 .. STOP-1 are tracked."""
    if spec is None:
        return 0, n_frames
    parts = spec.split(":")
    if len(parts) != 2:
        raise CLIError(f"--frames must be START:STOP (e.g. 0:10), got {spec!r}", 2)
    try:
        start = int(parts[0]) if parts[0].strip() else 0
        stop = int(parts[1]) if parts[1].strip() else n_frames
    except ValueError:
        raise CLIError(f"--frames must be START:STOP with integers (e.g. 0:10), got {spec!r}", 2) from None
    start = start + n_frames if start < 0 else start
    stop = stop + n_frames if stop < 0 else stop
    if not (0 <= start and start + 2 <= stop <= n_frames):
        raise CLIError(
            f"--frames {spec}: need 0 <= START and START + 2 <= STOP <= {n_frames} (the sequence's "
            "frames), so that at least one frame after START is tracked",
            2,
        )
    return start, stop


_SEED_MAX = 2**32 - 1  # jax.random.key keeps 32 bits of a seed here: larger ones would repeat smaller ones' draws
_TRIALS_MAX = 10_000
_BOOTSTRAP_MAX = 1_000_000


def _int_arg(lo: int, hi: int | None = None):
    """An argparse ``type`` for an integer in lo..hi; a bad value is a one-line usage error naming the flag."""
    span = f"an integer >= {lo}" if hi is None else f"an integer in {lo}..{hi}"

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return v

    parse.__name__ = "integer"
    return parse


def _fps_arg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of frames per second, got {text!r}") from None
    from .sequence import FPS_TEXT, frame_rate_ok

    if not frame_rate_ok(v):
        raise argparse.ArgumentTypeError(f"must be a frame rate {FPS_TEXT} per second, got {text}")
    return v


def _trial_arg(text: str):
    """``all`` or an integer >= 0 (``export --trial``)."""
    if text == "all":
        return text
    try:
        return _int_arg(0)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'all' or an integer >= 0, got {text!r}") from None


def _range_arg(lo: float, hi: float, what: str, hi_open: bool = False):
    """An argparse ``type`` for a number in [lo, hi] (or [lo, hi) with ``hi_open``)."""
    span = f"a number in [{lo:g}, {hi:g}{')' if hi_open else ']'}"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, {span}, got {text!r}") from None
        if not (lo <= v < hi if hi_open else lo <= v <= hi):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be {what}, {span}, got {text}")
        return v

    return parse


def _check_out(args, out, *inputs, **kw) -> None:
    """`apsojax.runguard.check_out_dir` (or `check_out_file` with ``file=True``) of ``out`` against the
    command's inputs: ``inputs``, the --config file, --init-pose, and the body / thresholds files the
    configuration names (read here, cheaply, so that they are protected too); errors as one-line CLIErrors."""
    from .config import ConfigError, load_config
    from .runguard import OutputError, check_out_dir, check_out_file

    files = [*inputs, getattr(args, "config", None), getattr(args, "init_pose", None)]
    try:
        cfg = load_config(args.config) if getattr(args, "config", None) else None
    except ConfigError:
        cfg = None  # reported with its own message when the command reads it
    if cfg is not None:
        files += [cfg.body, cfg.apso.thresholds]
    as_file = kw.pop("file", False)
    overwrite = bool(getattr(args, "overwrite", False))
    try:
        if as_file:
            check_out_file(out, files, overwrite, **kw)
        else:
            check_out_dir(out, files, overwrite, **kw)
    except OutputError as e:
        raise CLIError(str(e), 2) from e


def _config(args, **overrides):
    from .config import load_config

    flat = {k: v for k, v in overrides.items() if v is not None}
    return load_config(getattr(args, "config", None), flat or None)


def _read_pose(path: str):
    """An initial pose: a .npy of 31 values, or a YAML / JSON mapping of DOF names (mm, radians)."""
    import numpy as np

    from .body import DOF_NAMES, pose_from_dict
    from .yamlio import load_yaml

    p = Path(path)
    if not p.is_file():
        raise CLIError(f"{p}: initial pose file not found")
    if p.suffix == ".npy":
        try:
            pose = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise CLIError(f"{p}: could not read as a .npy array: {_one_line(e)}") from e
        if pose.shape != (31,) or pose.dtype.kind not in "iuf":
            raise CLIError(f"{p}: an initial pose is 31 numbers, got shape {pose.shape} of {pose.dtype}")
        with np.errstate(over="ignore"):
            pose32 = pose.astype(np.float32)
        bad = np.flatnonzero(~np.isfinite(pose32))
        if bad.size:
            raise CLIError(f"{p}: DOF {DOF_NAMES[bad[0]]!r} must be a finite number, got {float(pose[bad[0]])}")
        return _within_limits(p, pose32)

    data = load_yaml(p, CLIError, "initial pose file")  # JSON is read as YAML
    if not isinstance(data, dict):
        raise CLIError(f"{p}: expected a mapping of DOF names to values (see apsojax.DOF_NAMES)")
    values = {}
    for k, v in data.items():
        if isinstance(v, str):  # PyYAML reads 1e-3 (no dot) as text
            try:
                v = float(v)
            except ValueError:
                pass
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CLIError(f"{p}: DOF {k!r} must be a number, got {v!r:.60}")
        if not abs(v) <= float(np.finfo(np.float32).max):  # NaN, ±inf, or beyond float32
            raise CLIError(f"{p}: DOF {k!r} must be a finite number, got {v!r}")
        values[k] = float(v)
    try:
        return _within_limits(p, pose_from_dict(values))
    except KeyError as e:
        raise CLIError(f"{p}: {e.args[0]}") from None


def _within_limits(p: Path, pose):
    from .track import check_pose

    try:
        check_pose(pose, "initial pose")
    except ValueError as e:
        raise CLIError(f"{p}: {e}") from None
    return pose


def _prepare(
    seq,
    cfg,
    *,
    start: int,
    stop: int | None = None,
    init_from_gt: int | None = None,
    init_pose: str | None = None,
    keypoints=None,
    keypoint_lengths: bool = True,
):
    """The tracker, the initial pose at frame ``start``, where that pose came from, and the body dimensions.

    The body is decided in one place (:func:`apsojax.calibrate.resolve_body`): the config's `body:` file, else
    estimated from the ground truth and its radii calibrated at the initial pose, whichever way it was given.
    Without ground truth and without ``init_pose`` the first frame is found from the images
    (:func:`apsojax.initialise.initialise`), reading no frame at or past ``stop`` (the run's end; default: the
    sequence's)."""
    gt = seq.ground_truth
    if init_from_gt is not None:
        if gt is None:
            raise CLIError(
                f"{seq.path}: --init-from-gt needs ground truth (ground_truth/joints.npy), and the "
                "sequence has none; give --init-pose FILE"
            )
        if not 0 <= init_from_gt < seq.n_frames:
            raise CLIError(f"--init-from-gt {init_from_gt}: frame out of range 0..{seq.n_frames - 1}", 2)
    elif gt is None and init_pose is None:
        return _self_initialise(
            seq, cfg, start=start, stop=stop, keypoints=keypoints, keypoint_lengths=keypoint_lengths
        )
    if gt is None and cfg.body is None:
        raise CLIError(
            f"{seq.path}: the sequence has no ground truth to estimate the body from; set body: in the "
            "--config to a BodyDims YAML"
        )
    folder = _keypoint_folder(seq, keypoints)  # checked before the body is estimated (a radius calibration)
    if init_pose is not None:
        pose0 = _read_pose(init_pose)
        tracker = cfg.tracker(seq, frame=start, pose=pose0)
        from .body import joint_positions

        _check_in_view(seq, joint_positions(tracker.body, pose0), f"frame {start} (--init-pose {init_pose})")
        _attach_keypoints(tracker, seq, folder, cfg)
        return tracker, pose0, f"pose file {init_pose}", tracker.dims
    frame = start if init_from_gt is None else init_from_gt
    _check_in_view(seq, gt[frame], f"ground-truth frame {frame}")  # before the radius calibration
    tracker = cfg.tracker(seq, frame=frame)
    _attach_keypoints(tracker, seq, folder, cfg)
    return tracker, tracker.pose_from_ground_truth(seq, frame), f"IK of ground-truth frame {frame}", tracker.dims


def _check_in_view(seq, joints, what: str) -> None:
    """The body to start from must be seen: at least half its 15 joints in front of and inside the image of two
    cameras or more. A hostile review tracked a rig whose every camera faced away (R and t flipped), and one with
    t in metres (cameras 5 mm from the origin), to exit 0 with fitness 2 in every frame."""
    from .cameras import check_in_view

    try:
        check_in_view(seq.cameras, joints, what, str(Path(seq.path) / "calibration.yaml"))
    except ValueError as e:
        raise CLIError(str(e)) from None


def _keypoint_folder(seq, keypoints) -> str | None:
    """The folder of 2D keypoints a run tracks with: ``--keypoints DIR``, else the import's (capture/report.yaml),
    none with ``--no-keypoints`` (False). A given folder that is not one is a CLIError naming it."""
    if keypoints is False:
        return None
    if keypoints is None:
        keypoints = _imported_keypoints(seq)
        if keypoints is not None:
            print(f"{seq.path}: using the 2D keypoints the import used, {keypoints} (--no-keypoints: without)")
    if keypoints is not None and not Path(keypoints).is_dir():
        raise CLIError(f"--keypoints {keypoints}: not a folder (expected DIR/<camera>/*.json, OpenPose)", 2)
    return keypoints


def _attach_keypoints(tracker, seq, folder: str | None, cfg) -> None:
    """Track with the keypoint term (`apsojax.fitness`, ``fitness.keypoint_weight``) of ``folder``'s keypoints,
    also where the first frame came from the ground truth or a pose file (issue 10: a cue while tracking, not
    only at the first frame). Nothing with no folder or a zero weight."""
    import numpy as np

    from .initialise import sequence_keypoints

    if folder is None or cfg.tracking.fitness.keypoint_weight <= 0:
        return
    if not any(any((Path(folder) / cam).glob("*.json")) for cam in seq.camera_names):
        raise CLIError(
            f"--keypoints {folder}: no OpenPose JSON for any camera (expected {folder}/<camera>/*.json, cameras "
            f"{', '.join(seq.camera_names)})",
            2,
        )
    try:
        track = sequence_keypoints(seq, folder)
    except ValueError as e:
        raise CLIError(_one_line(e)) from e
    tracker.keypoints = track
    tracker.keypoint_source = str(Path(folder).resolve())  # summary.json's `keypoints`: --resume reads it
    seen = float(np.mean(track[..., 2] > 0))
    print(
        f"keypoint term while tracking: {len(track)} frames, {100 * seen:.0f}% of (frame, camera, joint) "
        f"known (fitness.keypoint_weight {cfg.tracking.fitness.keypoint_weight:g}; --no-keypoints: without)",
        flush=True,
    )


def _imported_keypoints(seq) -> str | None:
    """The keypoint folder `apsojax import` masked the people with (``capture/report.yaml``'s ``keypoints``),
    if the sequence was imported with one and the folder still exists; else None."""
    from .capture import CaptureError, read_import_report

    try:
        doc = read_import_report(seq.path)
    except CaptureError:
        return None  # a report this cannot read only means no keypoints are taken from it
    folder = None if doc is None else doc.get("keypoints")
    return str(folder) if isinstance(folder, str) and Path(folder).is_dir() else None


def _self_initialise(seq, cfg, *, start: int, stop: int | None = None, keypoints=None, keypoint_lengths: bool = True):
    """The first frame and body from the images alone (`apsojax.initialise`), said in one line; the tracker
    carries what was done (``tracker.initialisation``) for the run's summary.json. With 2D keypoints (given,
    or the import's) they also give the body lengths (unless ``keypoint_lengths`` is False) and every frame's
    keypoint term while tracking (``tracker.keypoints``; `apsojax.fitness`, ``fitness.keypoint_weight``).
    The lengths' tracked window (``initialise.window``) stays within the run's frames: at most ``stop - start - 1``
    frames after ``start`` (a user who tracks 3 frames does not wait for 10 to be tracked 31 times)."""
    import dataclasses

    from .initialise import initialise

    dims = cfg.body_dims()
    init_config = cfg.initialise.init_config()
    if stop is not None and init_config.window > stop - start - 1:
        init_config = dataclasses.replace(init_config, window=max(stop - start - 1, 0))
    keypoints = _keypoint_folder(seq, keypoints)  # given, else the import's; --no-keypoints: none
    print(
        f"{seq.path}: no ground truth and no --init-pose: initialising frame {start} from the images "
        "(visual hull, global search)",
        flush=True,
    )
    try:
        res = initialise(
            seq, start, config=init_config, tracking=cfg.tracking, observe_config=cfg.observe,
            dims=dims, keypoints=keypoints, keypoint_lengths=keypoint_lengths, progress=print,
        )  # fmt: skip
    except ValueError as e:
        raise CLIError(_one_line(e)) from e
    tracker = cfg.tracker(seq, frame=start, pose=res.pose, dims=res.dims)
    tracker.initialisation = res
    _attach_keypoints(tracker, seq, keypoints, cfg)
    print(
        f"Self-initialised frame {start}: hull height {res.hull.height_mm:.0f} mm ({res.hull.voxel_mm:g} mm voxels), "
        f"hypothesis '{res.chosen}' of {len(res.hypotheses)}, fitness {res.fitness:.4f}, "
        f"{res.evaluations} evaluations",
        flush=True,
    )
    return tracker, res.pose, f"self-initialised from the images of frame {start} ({res.chosen})", res.dims


def _track_frames(tracker, seq, pose0, *, trials, seed, start, stop, progress, on_frame=None, state=None, first=None):
    """Frames START+1..STOP-1 through `Tracker.run` (all trials batched in one compiled call per frame, sharded
    over the visible devices), each frame handed to ``on_frame(frame, record, seconds)`` as it is done.
    Returns (TrackResult or None, frames done, the exception that stopped it or None)."""
    done = []

    def count(frame, record, seconds):
        done.append(frame)
        if on_frame is not None:
            on_frame(frame, record, seconds)

    try:
        result = tracker.run(
            seq,
            pose0,
            trials=trials,
            seed=seed,
            start=start,
            stop=stop,
            progress=progress,
            on_frame=count,
            state=state,
            first=first,
        )
    except (Exception, KeyboardInterrupt) as e:
        return None, len(done), e
    return result, len(done), None


def _summarise(result, seq) -> dict[str, Any]:
    """`apsojax.results.summarise` against the sequence's ground truth (error fields None without one)."""
    import numpy as np

    from .results import summarise

    gt = seq.ground_truth
    return summarise(result, None if gt is None else np.asarray(gt)[result.frames], seq.camera_names)


def _resume(args, seq, cfg, start: int, stop: int, out: Path):
    """For ``--resume``: the run folder ``out`` read back and checked against this command; returns the tracker
    (the run's own body.yaml), its initial pose (initial_pose.npy), how that pose was chosen, and the run."""
    import json

    import numpy as np

    from .body import BodyDims
    from .results import read_run, run_status, to_json

    if not (out / "summary.json").is_file():
        raise CLIError(f"{out}: no run to resume (no summary.json); run the command without --resume", 2)
    try:
        run = read_run(out)
    except (OSError, ValueError, KeyError) as e:
        raise CLIError(f"{out}: cannot resume, the run folder is not readable: {_one_line(e)}") from e
    info, status = run.info, run_status(run.info)
    if status == "complete":
        raise CLIError(f"{out}: the run is complete; nothing to resume")
    if status == "running":
        raise CLIError(f"{out}: the run is still running (pid {info.get('pid')} on {info.get('host')}); stop it first")
    seq_info = info.get("sequence") or {}
    want = {
        "sequence": str(Path(seq.path).resolve()),
        "method": cfg.method,
        "start": start,
        "stop": stop,
        "trials": args.trials,
        "seed": args.seed,
        "config": json.loads(to_json(cfg.to_dict())),
    }
    have = {
        "sequence": seq_info.get("path"),
        "method": info.get("method"),
        "start": info.get("start"),
        "stop": info.get("stop"),
        "trials": info.get("trials"),
        "seed": info.get("seed"),
        "config": info.get("config"),
    }
    bad = [k for k in want if want[k] != have[k]]
    if bad:
        k = bad[0]
        what = "the configuration differs" if k == "config" else f"the run has {have[k]!r}, this command {want[k]!r}"
        raise CLIError(f"{out}: --resume needs the run's own command: {k}: {what}", 2)
    for name in ("body.yaml", "initial_pose.npy"):
        if not (out / name).is_file():
            raise CLIError(f"{out / name}: missing; the run cannot be resumed (start it again without --resume)")
    _check_resumed_records(out, run.result, start, stop)
    dims = BodyDims.from_yaml(out / "body.yaml")
    pose0 = np.load(out / "initial_pose.npy", allow_pickle=False)
    if pose0.shape != (31,) or not np.all(np.isfinite(pose0)):
        raise CLIError(f"{out / 'initial_pose.npy'}: not a finite pose of 31 values; the run cannot be resumed")
    tracker = cfg.tracker(seq, frame=start, dims=dims)
    folder = info.get("keypoints")  # the run tracked with a keypoint term: the rest of it does too
    given = args.keypoints if isinstance(args.keypoints, str) else None
    if given is not None and (folder is None or Path(given).resolve() != Path(folder).resolve()):
        ran = f"with keypoints {folder}" if folder is not None else "without keypoints"
        what = f"the run tracked {ran}, not --keypoints {given}"
        raise CLIError(f"{out}: --resume needs the run's own command: {what}", 2)
    if folder is not None:
        if args.keypoints is False:
            raise CLIError(f"{out}: --resume needs the run's own command: the run tracked with keypoints {folder}", 2)
        if not Path(folder).is_dir():
            raise CLIError(f"{folder}: missing; the run tracked with these keypoints and cannot be resumed without")
        from .initialise import sequence_keypoints

        try:
            tracker.keypoints = sequence_keypoints(seq, folder)
        except ValueError as e:
            raise CLIError(_one_line(e)) from e
        tracker.keypoint_source = folder
    return tracker, pose0, str(info.get("initial_pose", "")), dims, run


def _check_resumed_records(out: Path, result, start: int, stop: int) -> None:
    """What a resumed run continues from must be what a run writes: its frames start+1, start+2, ... in order,
    finite poses, joints and running statistics, inertia levels 0..2 (a damaged or edited folder would be
    tracked on from a NaN pose and the run marked complete); CLIError naming the file."""
    import numpy as np

    from .adaptive import TOP_LEVEL
    from .results import _file

    k = len(result.frames)
    if k == 0:
        return
    want = np.arange(start + 1, start + 1 + k)
    if k > stop - start - 1 or not np.array_equal(np.asarray(result.frames), want):
        raise CLIError(
            f"{_file(out, 'frames')}: the frames recorded are not {start + 1}..{start + k} in order; the run "
            "folder is damaged and cannot be resumed (start it again with --overwrite)"
        )
    for field in ("poses", "joints", "memory"):
        a = np.asarray(getattr(result, field))
        if not np.all(np.isfinite(a)):
            t, f = np.argwhere((~np.isfinite(a.reshape(a.shape[0], a.shape[1], -1))).any(-1))[0]
            raise CLIError(
                f"{_file(out, field)}: non-finite values (trial {t}, frame {int(result.frames[f])}); the run folder "
                "is damaged and cannot be resumed (start it again with --overwrite)"
            )
    lv = np.asarray(result.next_level)
    if lv.size and (lv.min() < 0 or lv.max() > TOP_LEVEL):
        raise CLIError(
            f"{_file(out, 'next_level')}: inertia levels outside 0..{TOP_LEVEL} ({lv.min()}..{lv.max()}); the run "
            "folder is damaged and cannot be resumed (start it again with --overwrite)"
        )


def _run_to_dir(args, seq, cfg, tracker, pose0, init_desc, dims, start, stop, out: Path | None, resumed=None):
    """Track, appending each frame to the run folder ``out`` (if given) as it comes (`apsojax.results.RunWriter`);
    on failure the folder keeps the frames done, marked interrupted, and a one-line `CLIError` is raised.
    Returns (result, wall seconds)."""
    from .results import RunWriter, stop_reason

    n = stop - start - 1
    writer = None
    if out is not None:
        sequence = {"name": seq.name, "path": str(Path(seq.path).resolve()), "frames": seq.n_frames}
        sequence.update(fps=float(seq.fps), up=[float(v) for v in seq.up])  # what `export` needs
        meta = {"method": cfg.method, "sequence": {**sequence, "ground_truth": seq.ground_truth is not None}}
        meta.update(start=start, stop=stop, trials=args.trials, seed=args.seed, initial_pose=init_desc)
        if getattr(tracker, "initialisation", None) is not None:
            meta["initialisation"] = tracker.initialisation.info()
        meta["keypoints"] = tracker.keypoint_source  # the folder of the fitness' keypoint term
        if resumed is None:
            # every input is read and checked: --overwrite's earlier run goes now, not after a long run (a killed
            # run would leave it in the folder)
            from .runguard import finish_overwrite

            finish_overwrite(True)
            writer = RunWriter(
                out,
                n,
                ground_truth=seq.ground_truth,
                meta=meta,
                config=cfg,
                body=dims,
                initial_pose=pose0,
                cameras=seq.camera_names,
            )
        else:
            writer = RunWriter.reopen(out, ground_truth=seq.ground_truth)
    state = first = None
    if resumed is not None:
        state = tracker.resume_state(resumed.result, pose0, args.trials, args.seed)
        first = start + 1 + len(resumed.result.frames)
    t0 = time.perf_counter()
    append = None if writer is None else writer.append
    res, done, exc = _track_frames(
        tracker,
        seq,
        pose0,
        trials=args.trials,
        seed=args.seed,
        start=start,
        stop=stop,
        progress=_progress(args),
        on_frame=append,
        state=state,
        first=first,
    )
    wall = time.perf_counter() - t0
    reason = None if exc is None else stop_reason(exc)
    if writer is not None:
        writer.close(None if exc is None else f"interrupted: {reason}")
    if exc is not None:
        if getattr(args, "debug", False):
            raise exc
        where = f"; wrote the {done} finished frames to {out}" if out is not None else ""
        code = 130 if isinstance(exc, KeyboardInterrupt) else 1
        raise CLIError(f"interrupted after {done} of {n} frames ({reason}){where}", code) from exc
    return res, wall


# ----------------------------------------------------------------------------------------------- tables


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _run_table(summary: dict[str, Any]) -> str:
    """Per trial (and all together): the spread of each "±" is across frames; below it, across trials."""
    from .results import table

    rows = [({"trial": r["trial"]}, r) for r in summary["per_trial"]]
    if len(rows) > 1:
        rows.append(({"trial": "all"}, summary))
    text = table(rows, spread="frames")
    e = summary["error_mm"]
    if len(rows) > 1 and e["mean"] is not None:
        text += (
            f"\n\nOver the {summary['trials']} trials: error {e['mean']:.1f} ± {e['std_across_trials']:.1f} mm "
            "(mean ± std across trials, of the per-trial means)."
        )
    return text


# ---------------------------------------------------------------------------------------------- commands


def cmd_demo(args) -> int:
    from . import EXAMPLE
    from .results import machine
    from .sequence import load_sequence

    t_all = time.perf_counter()
    if args.out:
        _check_out(args, args.out, EXAMPLE)
    seq = load_sequence(EXAMPLE)
    if not 1 <= args.frames <= seq.n_frames - 1:
        raise CLIError(f"--frames must be 1..{seq.n_frames - 1} (frames tracked after frame 0), got {args.frames}", 2)
    cfg = _config(args, **{"tracker.method": args.method, "observe.missing_views": args.missing_views})
    start, stop = 0, args.frames + 1
    tracker, pose0, init, dims = _prepare(seq, cfg, start=start, stop=stop)
    print(
        f"apsojax demo: {cfg.method.upper()} on the bundled example '{seq.name}' ({len(seq.camera_names)} views), "
        f"{args.frames} frames, {args.trials} trial(s), initial pose: {init}",
        flush=True,
    )
    res, _ = _run_to_dir(args, seq, cfg, tracker, pose0, init, dims, start, stop, Path(args.out) if args.out else None)
    summary = _summarise(res, seq)
    total = time.perf_counter() - t_all
    print()
    print(_run_table(summary))
    print(
        f"\nTook {_fmt_s(total)} in all ({_fmt_s(summary['first_frame_seconds'])} for the first frame, which "
        f"includes compilation); {machine()}."
    )
    if args.out:
        print(f"Run written to {args.out}")
    return 0


def cmd_track(args) -> int:
    from .results import read_run
    from .sequence import load_sequence

    if args.trials < 1:
        raise CLIError(f"--trials must be >= 1, got {args.trials}", 2)
    _check_out(args, args.out, args.sequence, resume=bool(getattr(args, "resume", False)))
    seq = load_sequence(args.sequence)
    cfg = _config(args, **{"tracker.method": args.method, "observe.missing_views": args.missing_views})
    start, stop = _frame_range(args.frames, seq.n_frames)
    seq.check_frames(start, stop, cfg.observe.missing_views)
    out = Path(args.out)
    resumed = None
    if getattr(args, "resume", False):
        tracker, pose0, init, dims, resumed = _resume(args, seq, cfg, start, stop, out)
        print(f"Resuming {out}: {len(resumed.result.frames)} of {stop - start - 1} frames done", flush=True)
    else:
        tracker, pose0, init, dims = _prepare(
            seq, cfg, start=start, stop=stop, init_from_gt=args.init_from_gt, init_pose=args.init_pose,
            keypoints=args.keypoints, keypoint_lengths=args.keypoint_lengths,
        )  # fmt: skip
    _, wall = _run_to_dir(args, seq, cfg, tracker, pose0, init, dims, start, stop, out, resumed)
    print(_run_table(read_run(out).summary))
    print(
        f"\n{cfg.method.upper()} on {seq.name}: frames {start + 1}..{stop - 1}, {args.trials} trial(s) in "
        f"{_fmt_s(wall)}; written to {out}"
    )
    return 0


def cmd_thresholds(args) -> int:
    from .adaptive import derive_thresholds
    from .sequence import load_sequence

    _check_out(args, args.out, args.sequence, file=True)
    seq = load_sequence(args.sequence)
    if seq.ground_truth is None:
        raise CLIError(
            f"{seq.path}: the sequence has no ground truth (ground_truth/joints.npy), and thresholds "
            "are derived from the ground-truth poses (§6.2)"
        )
    start, stop = (0, seq.n_frames) if args.frames is None else _frame_range(args.frames, seq.n_frames)
    seq.check_frames(start, stop)
    cfg = _config(args, **{"tracker.method": "apso"})  # thresholds are for the 12-step hierarchy
    tracker = cfg.tracker(seq, frame=start)
    th = derive_thresholds(tracker, seq, frames=range(start, stop), progress=_progress(args))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    th.to_yaml(out)
    names = th.steps or tracker.hierarchy.names
    print(_table(["step", "tau0", "tau1"], [[n, f"{a:.4f}", f"{b:.4f}"] for n, a, b in zip(names, th.tau0, th.tau1)]))
    print(
        f"\nThresholds from {stop - start} ground-truth frames of {seq.name} (silhouette="
        f"{cfg.fitness.silhouette}, scoring={cfg.tracking.scoring}) written to {out}; use them with "
        f"`apso: {{thresholds: {out}}}`."
    )
    return 0


def cmd_compare(args) -> int:
    import numpy as np

    from .results import bootstrap_difference, git_commit, machine, table, write_json
    from .sequence import load_sequence

    if args.trials < 1:
        raise CLIError(f"--trials must be >= 1, got {args.trials}", 2)
    if args.bootstrap < 0:
        raise CLIError(f"--bootstrap must be >= 0, got {args.bootstrap}", 2)
    methods = list(dict.fromkeys(args.methods))
    if args.out:
        from .runguard import COMPARE_FILES

        _check_out(args, args.out, *args.sequences, writes=COMPARE_FILES, what="compare report")
    base = _config(args, **{"observe.missing_views": args.missing_views})
    seqs = [load_sequence(p) for p in args.sequences]  # every folder checked before the first long run
    for seq in seqs:
        seq.check_frames(*_frame_range(args.frames, seq.n_frames), base.observe.missing_views)
    rows, cis = [], []
    t_all = time.perf_counter()
    for seq in seqs:
        start, stop = _frame_range(args.frames, seq.n_frames)
        per_method = {}
        for m in methods:
            cfg = base.replace({"tracker": {"method": m}})
            tracker, pose0, init, _ = _prepare(seq, cfg, start=start, stop=stop, init_pose=args.init_pose)
            res, _, exc = _track_frames(
                tracker,
                seq,
                pose0,
                trials=args.trials,
                seed=args.seed,
                start=start,
                stop=stop,
                progress=_progress(args),
            )
            if exc is not None:
                if args.debug or isinstance(exc, KeyboardInterrupt):
                    raise exc
                raise CLIError(f"{m} on {seq.name}: {type(exc).__name__}: {_one_line(exc)}") from exc
            per_method[m] = _summarise(res, seq)
            rows.append({"sequence": seq.name, "method": m, "initial_pose": init, "summary": per_method[m]})
        if "apso" in per_method and "hpso" in per_method and args.bootstrap > 0:
            rng = np.random.default_rng(args.seed)
            for what, unit, key in (("mean joint error", "mm", "error_mm"), ("evaluations per frame", "", None)):
                xa, xh = (
                    [r[key]["mean"] if key else r["evaluations_per_frame"] for r in per_method[k]["per_trial"]]
                    for k in ("apso", "hpso")
                )
                if None in xa or None in xh:  # no ground truth (or a trial's error is not finite)
                    continue
                d, lo, hi = bootstrap_difference(xa, xh, args.bootstrap, rng)
                cis.append(
                    {
                        "sequence": seq.name,
                        "quantity": what,
                        "unit": unit,
                        "difference": d,
                        "ci95": [lo, hi],
                        "zero_inside": bool(lo <= 0.0 <= hi),
                        "resamples": args.bootstrap,
                        "trials": [len(xa), len(xh)],
                    }
                )

    labels = [
        {
            "sequence": r["sequence"],
            "method": r["method"].upper(),
            "trials": r["summary"]["trials"],
            "frames": r["summary"]["frames"],
        }
        for r in rows
    ]
    lines = [table(zip(labels, [r["summary"] for r in rows]), spread="trials"), ""]
    for c in cis:
        lo, hi = c["ci95"]
        verdict = (
            "0 is inside the interval: no significant difference at the 95% level"
            if c["zero_inside"]
            else "0 is outside the interval: significant at the 95% level"
        )
        if min(c["trials"]) < 5:
            verdict += f" (only {min(c['trials'])} trials per method: a rough interval)"
        unit = f" {c['unit']}" if c["unit"] else ""
        lines.append(
            f"- {c['sequence']}: APSO − HPSO {c['quantity']}: {c['difference']:+.1f}{unit}, 95% bootstrap "
            f"CI [{lo:+.1f}, {hi:+.1f}] ({c['resamples']} resamples of the trials); {verdict}."
        )
    if not cis and {"apso", "hpso"} <= set(methods) and args.bootstrap > 0:
        lines.append("- no bootstrap: no sequence had ground truth and both methods")
    wall = time.perf_counter() - t_all
    lines.append(
        f"\n{args.trials} trial(s) per method batched in one compiled call per frame; ± is the std across "
        "trials (of the per-trial means); s/frame is that call's wall time (first frame, with compilation, "
        f"left out). Total {_fmt_s(wall)}. {machine()}."
    )
    text = "\n".join(lines)
    print(text)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {
            "rows": rows,
            "bootstrap": cis,
            "methods": methods,
            "trials": args.trials,
            "seed": args.seed,
            "frames": args.frames,
            "config": base.to_dict(),
            "machine": machine(),
            "commit": git_commit(),
            "apsojax_version": _version(),
            "wall_seconds": wall,
        }
        write_json(out / "compare.json", doc)
        (out / "compare.md").write_text(text + "\n")
        print(f"\nWritten to {out / 'compare.md'} and {out / 'compare.json'}")
    return 0


def cmd_render(args) -> int:
    from .synth import sequence_from_bvh

    bvh = Path(args.bvh)
    if not bvh.is_file():
        raise CLIError(f"{bvh}: BVH file not found")
    _check_out(args, args.out, bvh, writes=(), what="sequence")
    kw = dict(
        fps=args.fps,
        start=args.start,
        stop=args.stop,
        max_frames=args.max_frames,
        seed=args.seed,
        clutter=args.clutter,
        shadow=args.shadow,
        exposure_drift=args.exposure_drift,
        progress=_progress(args),
    )
    t0 = time.perf_counter()
    seq = sequence_from_bvh(bvh, Path(args.out), **kw)
    print(f"Rendered {seq!r} in {_fmt_s(time.perf_counter() - t0)}")
    return 0


def cmd_overlay(args) -> int:
    from .runguard import check_run_for_overlay
    from .sequence import load_sequence
    from .viz import overlay_run

    run = Path(args.run)
    if not run.is_dir():
        raise CLIError(f"{run}: run folder not found (make one with `apsojax track SEQ --out DIR`)")
    if not (run / "summary.json").is_file():
        raise CLIError(f"{run}: not a run folder of `apsojax track` (no summary.json)")
    _check_out(args, args.out, run, args.sequence, writes=("overlay.mp4",), what="overlay", patterns=("frame_*.png",))
    seq = load_sequence(args.sequence)
    res = check_run_for_overlay(run, seq, args.trial)
    seq.check_frames(int(res.frames.min()), int(res.frames.max()) + 1)
    t0 = time.perf_counter()
    written = overlay_run(run, seq, Path(args.out), trial=args.trial, mp4=not args.no_mp4)
    n = len(written) if written is not None else 0
    print(
        f"Overlays of {run} (trial {args.trial}) on {seq.name}: {n} files written to {args.out} in "
        f"{_fmt_s(time.perf_counter() - t0)}"
    )
    return 0


def cmd_import(args) -> int:
    from .capture import import_capture

    t0 = time.perf_counter()
    res = import_capture(
        args.videos,
        args.calibration,
        args.out,
        scale=args.scale,
        frames=args.frames,
        cameras=args.cameras,
        progress=_progress(args),
        fit=args.fit,
        up=args.up,
        fps=args.fps,
        background_frames=args.background_frames,
        inpaint=args.inpaint,
        keypoints=args.keypoints,
    )
    print(res.report())
    print(f"Imported {res.sequence!r} in {_fmt_s(time.perf_counter() - t0)}")
    return 0


def cmd_export(args) -> int:
    from .export import axes_rotation, load_run, write_bvh, write_csv, write_trc
    from .runguard import _resolve, _within

    run, fmt = Path(args.run), args.format
    if fmt == "csv" and (args.units is not None or args.axes is not None):
        raise CLIError(
            "--units and --axes: for trc and bvh; a CSV holds the run's own numbers (world frame, mm, rad)", 2
        )
    if args.trial == "all" and fmt != "csv":
        raise CLIError(f"--trial all: only for --format csv (a {fmt.upper()} file holds one trial)", 2)
    data = load_run(run, fps=args.fps, up=args.up)
    n = data.joints.shape[0]
    trials = list(range(n)) if args.trial == "all" else [data.best_trial() if args.trial is None else args.trial]
    joints, poses = data.select(trials)
    if fmt == "bvh" and data.dims is None:
        raise CLIError(f"{run / 'body.yaml'}: missing; a BVH needs the subject's lengths (the dimensions tracked with)")
    label = "all" if args.trial == "all" else f"trial{trials[0]}"
    # the name in summary.json as a file name (a hand-edited "../x" or "/tmp/x" must not write outside export/)
    stem = re.sub(r"[^\w.+-]+", "_", str(data.name)).strip("._") or "run"
    out = Path(args.out) if args.out else run / "export" / f"{stem}_{label}.{fmt}"
    target, export_dir = _resolve(out), _resolve(run / "export")
    if _within(target, _resolve(run)) and not (_within(target, export_dir) and target != export_dir):
        raise CLIError(
            f"--out {out}: is inside the run folder {run}, an input; write under {run / 'export'} or outside it", 2
        )
    seq = data.sequence_path
    _check_out(args, out, *([seq] if seq is not None else []), file=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    units, axes = args.units or "mm", args.axes or "yup"
    if fmt == "trc":
        W = axes_rotation(data.up, axes)
        write_trc(
            out, joints[0], data.fps, frames=data.frames, units=units, rotation=W, orig_frames=data.sequence_frames
        )
    elif fmt == "bvh":
        write_bvh(out, poses[0], data.dims, data.fps, up=data.up, axes=axes, units=units)
    else:
        write_csv(out, joints, data.fps, frames=data.frames, poses=poses, trials=trials)
    which = (
        "all trials"
        if args.trial == "all"
        else f"trial {trials[0]}" + (" (the lowest mean fitness)" if args.trial is None and n > 1 else "")
    )
    frame = "world frame, mm and radians" if fmt == "csv" else f"{'Y up' if axes == 'yup' else 'world axes'}, {units}"
    print(
        f"Exported {which} of {run} ({len(data.frames)} frames at {data.fps:g} fps from {data.sources['fps']}; "
        f"{frame}) to {out}"
    )
    return 0


# ------------------------------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show the full traceback on error"
    )
    common.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=argparse.SUPPRESS,
        help="progress bars on stderr (default: when stderr is a terminal)",
    )
    config = _Parser(add_help=False)
    config.add_argument(
        "--config",
        metavar="FILE",
        help="YAML configuration (see apsojax/configs/default.yaml); default: apsojax/configs/default.yaml's values",
    )
    from .config import METHODS as methods  # the choices of TrackerConfig.method

    lost = _Parser(add_help=False)
    lost.add_argument(
        "--missing-views",
        choices=("error", "skip"),
        default=None,
        help="a view whose image (or mask) is missing or unreadable at a frame: stop with an error, or skip it "
        "for that frame (tracked on the other views, recorded in records/views.npy and summary.json) "
        "(default: the config's observe.missing_views, error)",
    )

    p = _Parser(
        prog="apsojax",
        description="Markerless multi-view human pose tracking with PSO / HPSO / APSO (Ivekovic, John & Trucco 2010).",
        epilog="Start with `apsojax demo`; `apsojax COMMAND --help` describes each command.",
    )
    p.add_argument("--version", action="version", version=f"apsojax {_version()}")
    p.add_argument("--debug", action="store_true", help="show the full traceback on error")
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars on stderr (default: when stderr is a terminal)",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    d = sub.add_parser(
        "demo",
        parents=[common, config, lost],
        help="track the bundled example walk with APSO",
        description="Track the bundled example walk (30 frames, 4 views, ground truth) with APSO and "
        "print the error, overlap, evaluations and time per frame.",
    )
    d.add_argument(
        "--frames", type=_int_arg(1), default=29, metavar="N", help="frames to track after frame 0 (default: 29, all)"
    )
    d.add_argument(
        "--trials", type=_int_arg(1, _TRIALS_MAX), default=1, metavar="K", help="trials, batched (default: 1)"
    )
    d.add_argument("--seed", type=_int_arg(0, _SEED_MAX), default=0, help="random seed, 0..2**32-1 (default: 0)")
    d.add_argument("--method", choices=methods, default="apso", help="default: apso")
    d.add_argument("--out", metavar="DIR", help="also write the run folder (as `track`)")
    d.add_argument("--overwrite", action="store_true", help="replace the run already in --out")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser(
        "track",
        parents=[common, config, lost],
        help="track a sequence and write a run folder",
        description="Track a sequence folder (DATASET.md) and write DIR/joints.npy (trials, frames, "
        "15, 3; world mm), poses.npy (trials, frames, 31), records/, summary.json, summary.csv, "
        "config.yaml and body.yaml, each frame appended as it is tracked.",
    )
    t.add_argument("sequence", metavar="SEQ", help="sequence folder")
    t.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    t.add_argument("--method", choices=methods, default=None, help="default: the config's tracker.method (apso)")
    t.add_argument(
        "--trials",
        type=_int_arg(1, _TRIALS_MAX),
        default=1,
        metavar="K",
        help="independent trials, batched (default: 1)",
    )
    t.add_argument(
        "--seed", type=_int_arg(0, _SEED_MAX), default=0, metavar="S", help="random seed, 0..2**32-1 (default: 0)"
    )
    t.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out (its files are removed first; never an input, nor a running run)",
    )
    t.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out that was killed or interrupted, from its last complete frame (the same "
        "command otherwise); the result is bitwise the uninterrupted run's",
    )
    t.add_argument(
        "--frames",
        metavar="START:STOP",
        help="initial pose at START, track START+1..STOP-1 (default: the whole sequence)",
    )
    g = t.add_mutually_exclusive_group()
    g.add_argument(
        "--init-from-gt",
        type=_int_arg(0),
        metavar="FRAME",
        help="initial pose: IK of this frame's ground truth (default: START's, when the sequence has ground truth)",
    )
    g.add_argument(
        "--init-pose",
        metavar="FILE",
        help="initial pose: a .npy of 31 values or a YAML mapping of DOF names (default without ground truth: "
        "found from the first frame's images, see apsojax.initialise)",
    )
    t.add_argument(
        "--keypoints",
        metavar="DIR",
        help="optional: OpenPose JSON files per camera (DIR/<camera>/*.json) whose every frame enters the "
        "fitness (fitness.keypoint_weight) while tracking; without ground truth and --init-pose their "
        "triangulation also seeds one more first-frame hypothesis and gives the body lengths (default: those "
        "`apsojax import` used, if any)",
    )
    t.add_argument(
        "--no-keypoints",
        dest="keypoints",
        action="store_false",
        help="track without keypoints, even those the import used",
    )
    t.add_argument(
        "--no-keypoint-lengths",
        dest="keypoint_lengths",
        action="store_false",
        help="with keypoints, still take the body lengths from the stature (the visual hull's height)",
    )
    t.set_defaults(func=cmd_track)

    h = sub.add_parser(
        "thresholds",
        parents=[common, config],
        help="derive APSO's thresholds from ground truth",
        description="§6.2: τ0, τ1 per hierarchical step from the qualities of the ground-truth poses "
        "(IK of each frame's joints), for the config's fitness and scoring.",
    )
    h.add_argument("sequence", metavar="SEQ", help="sequence folder with ground truth")
    h.add_argument("--out", required=True, metavar="FILE", help="thresholds YAML to write")
    h.add_argument("--frames", metavar="START:STOP", help="ground-truth frames to use (default: all)")
    h.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    h.set_defaults(func=cmd_thresholds)

    c = sub.add_parser(
        "compare",
        parents=[common, config, lost],
        help="compare methods over trials (Tables 3 and 4)",
        description="The paper's Tables 3 and 4 side by side: per sequence and method, joint error "
        "and overlap (mean ± std over trials), time and fitness evaluations per frame, and a 95% "
        "bootstrap CI of the APSO − HPSO differences.",
    )
    c.add_argument("sequences", nargs="+", metavar="SEQ", help="sequence folders")
    c.add_argument(
        "--trials",
        type=_int_arg(1, _TRIALS_MAX),
        default=5,
        metavar="K",
        help="trials per method, batched (default: 5)",
    )
    c.add_argument("--methods", nargs="+", choices=methods, default=["hpso", "apso"], help="default: hpso apso")
    c.add_argument(
        "--seed", type=_int_arg(0, _SEED_MAX), default=0, help="seed of the trials and of the bootstrap (default: 0)"
    )
    c.add_argument("--frames", metavar="START:STOP", help="frames of every sequence (default: all)")
    c.add_argument("--init-pose", metavar="FILE", help="initial pose for sequences without ground truth")
    c.add_argument(
        "--bootstrap",
        type=_int_arg(0, _BOOTSTRAP_MAX),
        default=2000,
        metavar="N",
        help="bootstrap resamples (default: 2000; 0: none)",
    )
    c.add_argument("--out", metavar="DIR", help="write compare.json and compare.md here")
    c.add_argument("--overwrite", action="store_true", help="replace compare.json and compare.md already in --out")
    c.set_defaults(func=cmd_compare)

    r = sub.add_parser(
        "render",
        parents=[common],
        help="render a BVH clip into a sequence folder",
        description="Render a BVH motion clip into a DATASET.md sequence folder (images, "
        "calibration, backgrounds, ground truth) with apsojax.synth.sequence_from_bvh.",
    )
    r.add_argument("bvh", metavar="BVH", help="BVH file (e.g. apsojax/data/cmu/02_01.bvh)")
    r.add_argument("--out", required=True, metavar="SEQ", help="sequence folder to create")
    r.add_argument("--fps", type=_fps_arg, default=30.0, help="frame rate of the sequence (default: 30)")
    r.add_argument("--start", type=_int_arg(0), default=1, help="first BVH frame (default: 1)")
    r.add_argument("--stop", type=_int_arg(1), default=None, help="BVH frame to stop before (default: the end)")
    r.add_argument("--max-frames", type=_int_arg(1), default=None, metavar="N", help="keep at most N frames")
    r.add_argument(
        "--seed",
        type=_int_arg(0, _SEED_MAX),
        default=0,
        help="seed of the render body, camera jitter, backgrounds and noise (default: 0)",
    )
    r.add_argument(
        "--clutter",
        choices=["low", "high", "heavy"],
        default="high",
        help="background clutter: a few faint boxes, many contrasting ones, or those and large dark and light "
        "boxes behind the subject (default: high)",
    )
    r.add_argument(
        "--shadow",
        type=_range_arg(0.0, 1.0, "a shadow strength", hi_open=True),
        nargs="?",
        const=0.45,
        default=0.0,
        metavar="STRENGTH",
        help="draw the body's cast shadow on the floor: the plate times 1 - STRENGTH under it (alone: 0.45; "
        "default: no shadow)",
    )
    r.add_argument(
        "--exposure-drift",
        type=_range_arg(0.0, 0.5, "the largest relative gain change"),
        default=0.0,
        metavar="A",
        help="a slow exposure drift: frame gains 1 + A sin(...), each camera at its own phase (default: 0)",
    )
    r.set_defaults(func=cmd_render)

    o = sub.add_parser(
        "overlay",
        parents=[common],
        help="draw a run's estimated model over the images",
        description="Draw the estimated model of a `track` run over each camera's images "
        "(PNG per frame and, unless --no-mp4, an MP4) with apsojax.viz.overlay_run.",
    )
    o.add_argument("run", metavar="RUN", help="run folder written by `apsojax track`")
    o.add_argument("--sequence", required=True, metavar="SEQ", help="the sequence folder the run tracked")
    o.add_argument("--out", required=True, metavar="DIR", help="folder for the overlays")
    o.add_argument("--trial", type=_int_arg(0), default=0, help="which trial of the run to draw (default: 0)")
    o.add_argument("--overwrite", action="store_true", help="replace the overlays already in --out")
    o.add_argument("--no-mp4", action="store_true", help="write only the PNG frames")
    o.set_defaults(func=cmd_overlay)

    im = sub.add_parser(
        "import",
        parents=[common],
        help="import a real capture (videos + calibration) as a sequence folder",
        description="Import one video (or image folder) per camera and their calibration as a sequence folder "
        "(DATASET.md): grey PNG frames at the calibrated size times --scale (K scaled with them), calibration.yaml "
        "in mm, a median background per camera (no plate needed) and capture/report.yaml; prints the per-camera "
        "report. See apsojax.capture.",
    )
    im.add_argument("--videos", required=True, metavar="DIR", help="folder with one video or image folder per camera")
    im.add_argument(
        "--calibration",
        required=True,
        metavar="FILE",
        help="Pose2Sim/anipose .toml, EasyMocap intri.yml/extri.yml (or their folder), Qualisys .qca.txt, "
        "calibration.yaml or OpenCV FileStorage",
    )
    im.add_argument("--out", required=True, metavar="SEQ", help="sequence folder to create (new or empty)")
    im.add_argument("--scale", type=float, default=1.0, metavar="S", help="image scale, K scaled too (default: 1)")
    im.add_argument("--frames", metavar="A:B", help="import frames A..B-1 (default: all)")
    im.add_argument(
        "--cameras",
        nargs="+",
        metavar="CAM[=CALIB]",
        help="the sources to import, in this order, optionally paired with their calibration names "
        "(default: all, matched by name: cam01.mp4 <-> int_cam01_img)",
    )
    im.add_argument(
        "--fit",
        choices=("auto", "letterbox", "stretch", "crop"),
        default="auto",
        help="how a video whose size differs from the calibrated one was made from it (default: auto: same "
        "aspect resized, letterbox bands cut, else an error)",
    )
    im.add_argument("--fps", type=_fps_arg, default=None, help="frame rate (default: the videos'; needed for images)")
    im.add_argument(
        "--up", type=float, nargs=3, metavar=("X", "Y", "Z"), help="world up (default: from the cameras' image-up)"
    )
    im.add_argument(
        "--background-frames",
        type=_int_arg(1, 10_000),
        default=50,
        metavar="N",
        help="frames per camera, spread over the capture, for the median background (default: 50)",
    )
    im.add_argument(
        "--inpaint",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="inpaint the background where the median shows the person (default: yes)",
    )
    kpg = im.add_mutually_exclusive_group()
    kpg.add_argument(
        "--keypoints",
        metavar="DIR",
        help="2D keypoints you already have (OpenPose JSON, DIR/<camera>/*.json): the people are left out of "
        "the background median, so a person who stays in place is not in the plate (default: a Pose2Sim "
        "project's ../pose2d or ../pose beside the videos folder, when it has a folder per camera)",
    )
    kpg.add_argument(
        "--no-keypoints", dest="keypoints", action="store_false", help="do not look for keypoints beside the videos"
    )
    im.set_defaults(func=cmd_import)

    from .export import FORMATS, UNITS_MM

    x = sub.add_parser(
        "export",
        parents=[common],
        help="write a run's results as TRC (OpenSim), BVH (Blender) or CSV",
        description="Write one trial of a `track` run as a TRC of the 15 joints (OpenSim markers named as the "
        "joints), a BVH of the 31-DOF model's motion (the subject's lengths from body.yaml; CMU joint names, "
        "read back by apsojax.mocap), or a CSV of the joints and the 31 DOF per frame (see apsojax.export).",
    )
    x.add_argument("run", metavar="RUN", help="run folder written by `apsojax track`")
    x.add_argument("--format", required=True, choices=FORMATS, help="trc, bvh or csv")
    x.add_argument(
        "--trial",
        type=_trial_arg,
        default=None,
        metavar="K",
        help="which trial (default: the one with the lowest mean fitness, i.e. the highest overlap; ground truth "
        "is not used); 'all' for a CSV of every trial",
    )
    x.add_argument("--out", metavar="FILE", help="file to write (default: RUN/export/<sequence>_trial<K>.<format>)")
    x.add_argument("--units", choices=tuple(UNITS_MM), default=None, help="length unit of a TRC or BVH (default: mm)")
    x.add_argument(
        "--axes",
        choices=("yup", "world"),
        default=None,
        help="axes of a TRC or BVH: yup (default: Y = the sequence's up, X forward, Z right; OpenSim's and BVH's "
        "convention) or world (the sequence's own)",
    )
    x.add_argument("--fps", type=_fps_arg, default=None, help="frame rate, for a run that does not record it")
    x.add_argument(
        "--up", type=float, nargs=3, metavar=("X", "Y", "Z"), help="world up, for a run that does not record it"
    )
    x.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    x.set_defaults(func=cmd_export)
    return p


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache for the command line; returns its folder (None: off).

    A command compiles the same frame program every time it is run with the same configuration and shapes (tens
    of seconds on 2 cores); the cache keeps the compiled program on disk, so a second run, or a run of another
    sequence with the same camera count and image size, starts searching at once. The folder is
    ``$APSOJAX_XLA_CACHE``, else ``$XDG_CACHE_HOME/apsojax/xla`` (``~/.cache/apsojax/xla``).
    ``APSOJAX_XLA_CACHE=off`` turns it off; a cache the user set up for JAX
    (``JAX_COMPILATION_CACHE_DIR``, or ``jax.config`` in a notebook) is left as it is. A folder that cannot be
    created or written is skipped silently: the cache only ever saves time, results are the same either way.
    """
    import jax

    setting = os.environ.get("APSOJAX_XLA_CACHE", "")
    if setting.lower() in {"off", "0", "no", "false", "none"}:
        return None
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = Path(setting) if setting else home / "apsojax" / "xla"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK | os.X_OK):
        return None
    # NOTE: no size cap: JAX's LRU eviction (jax_compilation_cache_max_size) needs the filelock package. A
    # configuration's programs take a few MB (the example's default run: ~2 MB); the folder can be deleted any time.
    jax.config.update("jax_compilation_cache_dir", str(folder))
    return folder


def main(argv: list[str] | None = None) -> int:
    """Run the command line with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        print(f"apsojax: error: {_one_line(e)} (see --help)", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help, --version
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    if getattr(args, "func", None) is None:
        print(
            "apsojax: error: choose a command: demo, track, thresholds, compare, render, overlay, import, export "
            "(see --help)",
            file=sys.stderr,
        )
        return 2
    from .observe import LostViewWarning
    from .runguard import finish_overwrite

    enable_compilation_cache()
    ok = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", LostViewWarning)  # every lost view, as a line of its own
            warnings.showwarning = _show_warning
            code = int(args.func(args) or 0)
            ok = code == 0
            return code
    except CLIError as e:
        if args.debug and e.__cause__ is not None:
            raise
        print(f"apsojax: error: {_one_line(e)}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        if args.debug:
            raise
        print("apsojax: error: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:  # SequenceError, CalibrationError, ConfigError, BVHError, ThresholdError,
        if args.debug:  # BodyError and the validation errors are all ValueErrors
            raise
        print(f"apsojax: error: {_one_line(e)}", file=sys.stderr)
        return 1
    except Exception as e:
        if args.debug:
            raise
        print(
            f"apsojax: error: unexpected {type(e).__name__}: {_one_line(e)} (rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
    finally:
        # --overwrite: the earlier output is removed only now, or put back if nothing new was written
        for folder in finish_overwrite(ok):
            print(
                f"apsojax: note: {folder}: nothing new was written; the earlier output is left as it was",
                file=sys.stderr,
            )


if __name__ == "__main__":
    sys.exit(main())
