"""Hostile input (issue 11): every malformed input is refused before any work is done, with one line that
names the file or flag and the problem, a non-zero exit, and nothing written that looks valid.

One table (`CASES`) of malformed inputs, each built from a small valid one: a 3-frame copy of the bundled
example (`S`), a tiny configuration, a pose file, a BVH clip of 3 frames and a run folder (written with
`apsojax.results.RunWriter` from made-up records, so no tracking runs in this file). For every case the test
checks the exit code, that stderr (at the file-descriptor level, so a C library's stray line would show) is
exactly one line ``apsojax: error: ...`` matching the case's pattern, and that nothing under the case's folder
changed: no file written, none modified (the sequence, its ground truth, an earlier run, the inputs).

The second half calls the API directly: non-finite poses in the fitness kernel and the tracker, body sizes
beyond float32, thresholds, a strong barrel lens's field of view, strict JSON in summary.json.

Silhouettes (issue 11, item 5), decided: a view whose silhouette is empty, or covers more than
``observe.max_foreground_fraction`` (default 0.5) of its image, is refused (`apsojax.sequence.SilhouetteError`,
naming the file, camera and frame) rather than tracked with a warning: tracking on it gives a plausible-looking,
wrong pose.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from apsojax.cli import main
from apsojax.runguard import STASH_PREFIX, finish_overwrite

N = 3  # frames of the small sequence
CAMS = ("cam0", "cam1", "cam2", "cam3")
TINY = """\
tracker: {n_particles: 4}
fitness: {silhouette: paper, surface_points: 100, edge_points: 100, coverage_points: 32}
"""


# ------------------------------------------------------------------------------------------------ fixtures


@dataclasses.dataclass
class Env:
    """One case's folder ``T``: ``S`` (a fresh copy of the valid sequence), the tiny config, a pose file, a
    BVH clip, a run folder of S and ``out`` (where a command is told to write; absent)."""

    T: Path
    S: Path
    tiny: Path
    pose: Path
    bvh: Path
    run: Path

    @property
    def out(self) -> Path:
        return self.T / "out"


def _fake_record(trials: int, pose: np.ndarray):
    """A FrameRecord-shaped tuple of numpy arrays (leading trial axis), field by field."""
    from apsojax.track import FrameRecord, Memory

    def field(name):
        if name == "pose":
            return np.tile(pose.astype(np.float32), (trials, 1))
        if name == "joints":
            return np.zeros((trials, 15, 3), np.float32)
        if name == "fitness":
            return np.full((trials,), 0.5, np.float32)
        if name == "evaluations":
            return np.full((trials,), 7321, np.int32)
        if name == "quality":
            return np.full((trials, 12), 1.5, np.float32)
        if name == "views":
            return np.ones((trials, 4), bool)
        if name in ("lost", "recovered"):
            return np.zeros((trials,), bool)
        if name == "fitness_z":
            return np.zeros((trials,), np.float32)
        if name == "memory":
            return np.zeros((trials, Memory.zeros(12).flat().shape[0]), np.float32)
        return np.zeros((trials, 12), np.int32)

    return FrameRecord(*(field(f) for f in FrameRecord._fields))


def _write_run(run: Path, seq_dir: Path, *, trials: int = 1, name: str = "example_walk", frames: int = N) -> None:
    from apsojax.body import BodyDims, zero_pose
    from apsojax.results import RunWriter

    pose = zero_pose()
    pose[:3] = np.load(seq_dir / "ground_truth" / "joints.npy")[0, 0]
    meta = {
        "method": "hpso",
        "sequence": {"name": name, "path": str(seq_dir.resolve()), "frames": frames, "ground_truth": True},
        "start": 0,
        "stop": N,
        "trials": trials,
        "seed": 0,
        "initial_pose": "test",
    }
    w = RunWriter(run, N - 1, meta=meta, body=BodyDims(), summary_every=0.0)
    for f in range(1, N):
        w.append(f, _fake_record(trials, pose), 0.1)
    w.close()


def _bvh_text(src: Path, frames: int = 3) -> str:
    lines = src.read_text().splitlines()
    m = lines.index("MOTION")
    return "\n".join([*lines[: m + 1], f"Frames: {frames}", lines[m + 2], *lines[m + 3 + 100 : m + 3 + 100 + frames]])


@pytest.fixture(scope="module")
def base(tmp_path_factory, example_path, cmu_path) -> Env:
    import jax

    jax.devices()  # any backend message is printed now, not inside a case
    T = tmp_path_factory.mktemp("hostile_base")
    S = T / "S"
    meta = yaml.safe_load((example_path / "sequence.yaml").read_text())
    meta["frames"] = N
    S.mkdir()
    (S / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    shutil.copy(example_path / "calibration.yaml", S / "calibration.yaml")
    shutil.copytree(example_path / "backgrounds", S / "backgrounds")
    for cam in CAMS:
        (S / "images" / cam).mkdir(parents=True)
        for f in range(N):
            shutil.copy(example_path / "images" / cam / f"{f:06d}.png", S / "images" / cam / f"{f:06d}.png")
    (S / "ground_truth").mkdir()
    np.save(S / "ground_truth" / "joints.npy", np.load(example_path / "ground_truth" / "joints.npy")[:N])
    (T / "tiny.yaml").write_text(TINY)
    pelvis = np.load(S / "ground_truth" / "joints.npy")[0, 0]
    (T / "pose.yaml").write_text(yaml.safe_dump({k: float(v) for k, v in zip(("rx", "ry", "rz"), pelvis)}))
    (T / "clip.bvh").write_text(_bvh_text(cmu_path / "02_01.bvh"))
    _write_run(T / "run", S)
    return Env(T, S, T / "tiny.yaml", T / "pose.yaml", T / "clip.bvh", T / "run")


@pytest.fixture
def env(base, tmp_path) -> Env:
    for name in ("S", "run"):
        shutil.copytree(base.T / name, tmp_path / name)
    for name in ("tiny.yaml", "pose.yaml", "clip.bvh"):
        shutil.copy(base.T / name, tmp_path / name)
    e = Env(
        tmp_path,
        tmp_path / "S",
        tmp_path / "tiny.yaml",
        tmp_path / "pose.yaml",
        tmp_path / "clip.bvh",
        tmp_path / "run",
    )
    # the run folder records this copy of S
    info = json.loads((e.run / "summary.json").read_text())
    info["sequence"]["path"] = str(e.S.resolve())
    (e.run / "summary.json").write_text(json.dumps(info))
    return e


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_dir():
            out[rel] = "<dir>"
        elif p.is_file():
            out[rel] = hashlib.sha1(p.read_bytes()).hexdigest()
        else:  # a FIFO (reading it would block) or a dangling link
            out[rel] = "<special>"
    return out


# ------------------------------------------------------------------------------------------ building cases


def track(e: Env, *extra: str, init: bool = True) -> list[str]:
    argv = ["track", str(e.S), "--out", str(e.out), "--config", str(e.tiny), "--frames", f"0:{N}"]
    return argv + (["--init-pose", str(e.pose)] if init else []) + list(extra)


def track_cfg(e: Env) -> list[str]:
    return ["track", str(e.S), "--out", str(e.out), "--config", str(e.T / "c.yaml"), "--init-pose", str(e.pose)]


def export(e: Env, *extra: str, fmt: str = "trc") -> list[str]:
    return ["export", str(e.run), "--format", fmt, *extra]


def overlay(e: Env, *extra: str) -> list[str]:
    return ["overlay", str(e.run), "--sequence", str(e.S), "--out", str(e.T / "ov"), "--no-mp4", *extra]


def render(e: Env, *extra: str) -> list[str]:
    return ["render", str(e.bvh), "--out", str(e.T / "rendered"), *extra]


def edit_meta(**changes):
    def build(e: Env):
        p = e.S / "sequence.yaml"
        data = yaml.safe_load(p.read_text())
        for k, v in changes.items():
            if v is _DROP:
                data.pop(k)
            else:
                data[k] = v
        p.write_text(yaml.safe_dump(data, sort_keys=False))

    return build


_DROP = object()


def write(rel: str, text: str | bytes):
    def build(e: Env):
        p = e.T / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(text.encode() if isinstance(text, str) else text)

    return build


def edit_cal(cam: str, **changes):
    def build(e: Env):
        p = e.S / "calibration.yaml"
        data = yaml.safe_load(p.read_text())
        for k, v in changes.items():
            if v is _DROP:
                data[cam].pop(k)
            else:
                data[cam][k] = v
        p.write_text(yaml.safe_dump(data, sort_keys=False))

    return build


def drop_cam(cam: str):
    def build(e: Env):
        p = e.S / "calibration.yaml"
        data = yaml.safe_load(p.read_text())
        data.pop(cam)
        p.write_text(yaml.safe_dump(data, sort_keys=False))

    return build


def fifo(rel: str):
    """A named pipe where a file should be (a hostile review: `track` blocked on it forever)."""

    def build(e: Env):
        p = e.T / rel
        p.unlink()
        os.mkfifo(p)

    return build


def flip_cams(e: Env):
    """Every camera turned half a turn about its own y axis: each faces away from the person."""
    p = e.S / "calibration.yaml"
    data = yaml.safe_load(p.read_text())
    F = np.diag([-1.0, 1.0, -1.0])
    for c in data.values():
        c["R"] = (F @ np.asarray(c["R"], float)).tolist()
        c["t"] = (F @ np.asarray(c["t"], float)).tolist()
    p.write_text(yaml.safe_dump(data, sort_keys=False))


def cal_t_scaled(f: float):
    def build(e: Env):
        p = e.S / "calibration.yaml"
        data = yaml.safe_load(p.read_text())
        for c in data.values():
            c["t"] = (np.asarray(c["t"], float) * f).tolist()
        p.write_text(yaml.safe_dump(data, sort_keys=False))

    return build


def dup_cam0(e: Env):
    """A second cam0 entry (2 m off) at the end: YAML would let it win silently."""
    p = e.S / "calibration.yaml"
    text = p.read_text()
    block = text[text.index("cam0:") : text.index("cam1:")]
    p.write_text(text + re.sub(r"t: \[[^,]*,", "t: [2000.0,", block))


def image(cam: str, frame: int, fn: Callable[[Path, np.ndarray], None], kind: str = "images"):
    def build(e: Env):
        p = e.S / kind / cam / f"{frame:06d}.png" if kind != "backgrounds" else e.S / "backgrounds" / f"{cam}.png"
        fn(p, cv2.imread(str(p), cv2.IMREAD_UNCHANGED))

    return build


def truncate(p: Path, im) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def as_jpeg(p: Path, im) -> None:
    ok, buf = cv2.imencode(".jpg", im)
    p.write_bytes(buf.tobytes())


def resize(p: Path, im) -> None:
    cv2.imwrite(str(p), cv2.resize(im, (10, 8)))


def to_16bit(p: Path, im) -> None:
    cv2.imwrite(str(p), im.astype(np.uint16) * 256)


def zero_bytes(p: Path, im) -> None:
    p.write_bytes(b"")


def flip_idat_byte(p: Path, im) -> None:
    b = bytearray(p.read_bytes())
    i = b.index(b"IDAT") + 40
    b[i] ^= 0xFF
    p.write_bytes(bytes(b))


def make_dir(p: Path, im) -> None:
    p.unlink()
    p.mkdir()


def npy_content(p: Path, im) -> None:
    p.unlink()
    np.save(p.with_suffix(".npy"), im)
    p.with_suffix(".npy").rename(p)


def noise(p: Path, im) -> None:
    cv2.imwrite(str(p), np.random.default_rng(0).integers(0, 256, im.shape).astype(np.uint8))


def remove(rel: str):
    def build(e: Env):
        p = e.T / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()

    return build


def masks(fn: Callable[[str, int, np.ndarray], np.ndarray]):
    """Given silhouettes for S: a box around the person (from its ground-truth bounding box in each view,
    coarse), passed through ``fn(cam, frame, mask)``."""

    def build(e: Env):
        for cam in CAMS:
            (e.S / "silhouettes" / cam).mkdir(parents=True)
            for f in range(N):
                m = np.zeros((480, 640), np.uint8)
                m[120:360, 260:380] = 255
                cv2.imwrite(str(e.S / "silhouettes" / cam / f"{f:06d}.png"), fn(cam, f, m))

    return build


def same_as_plate(cam: str, frame: int):
    def build(e: Env):
        shutil.copy(e.S / "backgrounds" / f"{cam}.png", e.S / "images" / cam / f"{frame:06d}.png")

    return build


def gt(array_fn):
    def build(e: Env):
        p = e.S / "ground_truth" / "joints.npy"
        a = np.load(p)
        out = array_fn(a)
        if isinstance(out, bytes):
            p.write_bytes(out)
        else:
            np.save(p, out, allow_pickle=True)

    return build


def nan_at(a):
    a = a.copy()
    a[1, 4, 2] = np.nan
    return a


def torso_zero(a):
    a = a.copy()
    a[0, 1] = a[0, 0]  # thorax on the pelvis
    return a


def yaml_bomb(key: str) -> str:
    """A "billion laughs" value for ``key``: 9 levels of 9 aliases, 9^9 values once expanded."""
    lines = [f"{key}:", '  - &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi"):
        lines.append(f"  - &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def config(text: str):
    return write("c.yaml", text)


def bvh_edit(fn: Callable[[str], str]):
    def build(e: Env):
        e.bvh.write_text(fn(e.bvh.read_text()))

    return build


def motion_value(value: str, channel: int = 5):
    """Channel ``channel`` of the clip's frame 1 (of 0..2) set to ``value``."""

    def edit(text: str) -> str:
        lines = text.splitlines()
        parts = lines[-2].split()
        parts[channel] = value
        lines[-2] = " ".join(parts)
        return "\n".join(lines)

    return edit


def summary(**changes):
    def build(e: Env):
        p = e.run / "summary.json"
        info = json.loads(p.read_text())
        for k, v in changes.items():
            if isinstance(v, dict) and isinstance(info.get(k), dict):
                info[k].update(v)
            else:
                info[k] = v
        p.write_text(json.dumps(info))

    return build


def run_array(rel: str, fn):
    def build(e: Env):
        p = e.run / rel
        out = fn(np.load(p))
        if isinstance(out, bytes):
            p.write_bytes(out)
        else:
            np.save(p, out)

    return build


def nan_pose(a):
    a = a.copy()
    a[0, 1, 7] = np.nan
    return a


def both(*builds):
    def build(e: Env):
        for b in builds:
            b(e)

    return build


# ----------------------------------------------------------------------------------------------------- table


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    build: Callable[[Env], None] | None
    argv: Callable[[Env], list[str]]
    code: int
    message: str  # a regex searched in the one error line; it names the file or the flag


def C(id, build, argv, code, message):
    return Case(id, build, argv, code, message)


SEQ = r"S/sequence\.yaml"
CAL = r"S/calibration\.yaml"
GT = r"S/ground_truth/joints\.npy"
RUN = r"run"

CASES = [
    # -------------------------------------------------------------------------------- sequence.yaml
    C("seq-missing", remove("S/sequence.yaml"), track, 1, SEQ + r": file not found"),
    C("seq-missing-key", edit_meta(fps=_DROP), track, 1, SEQ + r": missing required key\(s\) \['fps'\]"),
    C("seq-not-mapping", write("S/sequence.yaml", "- a\n- b\n"), track, 1, SEQ + r": expected a mapping"),
    C("seq-empty", write("S/sequence.yaml", ""), track, 1, SEQ + r": expected a mapping .* got NoneType"),
    C("seq-bad-yaml", write("S/sequence.yaml", "name: [walk\n"), track, 1, SEQ + r": not valid YAML \(line \d+"),
    C(
        "seq-duplicate-key",
        write(
            "S/sequence.yaml", "name: w\nfps: 30\nframes: 3\ncameras: [cam0, cam1, cam2, cam3]\ncameras: [cam0, cam1]\n"
        ),
        track,
        1,
        SEQ + r": duplicate key 'cameras' at line 5 \(first at line 4\)",
    ),
    C("seq-frames-text", edit_meta(frames="3"), track, 1, SEQ + r": 'frames' must be a positive integer, got '3'"),
    C("seq-frames-float", edit_meta(frames=2.5), track, 1, SEQ + r": 'frames' must be a positive integer, got 2.5"),
    C("seq-frames-zero", edit_meta(frames=0), track, 1, SEQ + r": 'frames' must be a positive integer, got 0"),
    C("seq-frames-more", edit_meta(frames=5), track, 1, r"images/cam0/000004\.png: file not found, but .*frames: 5"),
    C(
        "seq-frames-huge",
        edit_meta(frames=10**20),
        track,
        1,
        r"images/cam0/0*99999999999999999999\.png: file not found",
    ),
    C("seq-fps-zero", edit_meta(fps=0), track, 1, SEQ + r": 'fps' must be a frame rate from .*, got 0"),
    C("seq-fps-nan", edit_meta(fps=float("nan")), track, 1, SEQ + r": 'fps' must be a frame rate from .*, got nan"),
    C("seq-fps-negative", edit_meta(fps=-30.0), track, 1, SEQ + r": 'fps' must be a frame rate from .*, got -30"),
    C("seq-fps-text", edit_meta(fps="fast"), track, 1, SEQ + r": 'fps' must be a frame rate from .*, got 'fast'"),
    C("seq-fps-tiny", edit_meta(fps=1e-300), track, 1, SEQ + r": 'fps' must be a frame rate from 0\.01 to 10000"),
    C("seq-key-case", edit_meta(Up=[0, 1, 0]), track, 1, SEQ + r": unknown key\(s\) 'Up' \(did you mean 'up'\?\)"),
    C(
        "seq-key-misspelled",
        edit_meta(joint_names=_DROP, joint_name=["pelvis"]),
        track,
        1,
        SEQ + r": unknown key\(s\) 'joint_name' \(did you mean 'joint_names'\?\)",
    ),
    C("seq-cameras-text", edit_meta(cameras="cam0"), track, 1, SEQ + r": 'cameras' must be a non-empty list"),
    C("seq-camera-dotdot", edit_meta(cameras=["cam0", ".."]), track, 1, SEQ + r": 'cameras' must be a non-empty list"),
    C("seq-camera-twice", edit_meta(cameras=["cam0", "cam0"]), track, 1, SEQ + r": 'cameras' lists \['cam0'\] more"),
    C("seq-unknown-camera", edit_meta(cameras=["cam0", "cam9"]), track, 1, CAL + r": camera\(s\) \['cam9'\] not found"),
    C("seq-up-zero", edit_meta(up=[0, 0, 0]), track, 1, SEQ + r": 'up' must not be the zero vector"),
    C("seq-up-nan", edit_meta(up=[0, float("nan"), 1]), track, 1, SEQ + r": 'up' must be a list of 3 finite numbers"),
    C(
        "seq-joint-names",
        edit_meta(joint_names=[f"j{i}" for i in range(14)]),
        track,
        1,
        SEQ + r": 'joint_names' has 14",
    ),
    C("seq-name-empty", edit_meta(name=""), track, 1, SEQ + r": 'name' must be a non-empty string"),
    # a hostile review: a name with a path in it sent `export`'s default file outside the run folder
    C("img-fifo", fifo("S/images/cam1/000001.png"), track, 1, r"S/images/cam1/000001\.png: not a regular file"),
    C("img-fifo-last", fifo("S/images/cam1/000002.png"), track, 1, r"S/images/cam1/000002\.png: not a regular file"),
    C("seq-name-path", edit_meta(name="/tmp/elsewhere"), track, 1, SEQ + r": 'name' must not contain '/'"),
    C("seq-name-dotdot", edit_meta(name=".."), track, 1, SEQ + r": 'name' must not contain .* nor be '\.' or"),
    C(
        "seq-yaml-bomb",
        write("S/sequence.yaml", yaml_bomb("cameras")),
        track,
        1,
        SEQ + r": not valid YAML .*\(a YAML bomb",
    ),
    C(
        "seq-camera-names-huge",
        edit_meta(cameras=["x/y"] * 100000),
        track,
        1,
        SEQ + r": 'cameras' must be a non-empty list .{0,200}$",
    ),
    C(
        "seq-utf16",
        write("S/sequence.yaml", "name: w\n".encode("utf-16")),
        track,
        1,
        SEQ + r": could not read: .*UTF-16",
    ),
    C("seq-folder-missing", remove("S"), track, 1, r"/S: sequence folder not found"),
    # -------------------------------------------------------------------------------- calibration
    C("cal-missing", remove("S/calibration.yaml"), track, 1, CAL + r": file not found"),
    C(
        "cal-not-mapping",
        write("S/calibration.yaml", "[1, 2]\n"),
        track,
        1,
        CAL + r": could not parse: expected a mapping",
    ),
    C(
        "cal-K-nan",
        edit_cal("cam1", K=[[float("nan"), 0, 319.5], [0, 600, 239.5], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam1': K contains NaN",
    ),
    # a hostile review: both spellings given, the first silently won
    C("cal-R-and-rvec", edit_cal("cam1", rvec=[0.1, 0.2, 0.3]), track, 1, CAL + r": camera 'cam1' gives 'R' twice"),
    C(
        "cal-size-twice",
        edit_cal("cam1", image_width=640, image_height=480),
        track,
        1,
        CAL + r": camera 'cam1' gives its size twice",
    ),
    C("cal-t-inf", edit_cal("cam2", t=[float("inf"), 0, 0]), track, 1, CAL + r": camera 'cam2': t contains NaN or inf"),
    C(
        "cal-R-huge",
        edit_cal("cam2", R=[[1e39, 0, 0], [0, 1, 0], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam2': R/rvec contains .*beyond float32",
    ),
    C(
        "cal-R-not-orthonormal",
        edit_cal("cam0", R=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam0': R is not a rotation: not orthonormal",
    ),
    C(
        "cal-R-reflection",
        edit_cal("cam0", R=[[-1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam0': R is not a rotation: determinant is -1",
    ),
    C(
        "cal-negative-focal",
        edit_cal("cam3", K=[[-600, 0, 319.5], [0, 600, 239.5], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam3': K focal lengths must be positive",
    ),
    C(
        "cal-singular-K",
        edit_cal("cam3", K=[[1e-30, 0, 319.5], [0, 600, 239.5], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam3': K is \(nearly\) singular",
    ),
    C(
        "cal-K-last-row",
        edit_cal("cam3", K=[[600, 0, 319.5], [0, 600, 239.5], [0, 0, 0]]),
        track,
        1,
        CAL + r": camera 'cam3': K must be \[\[fx, s, cx\]",
    ),
    C(
        "cal-principal-point",
        edit_cal("cam1", K=[[600, 0, 1e9], [0, 600, 239.5], [0, 0, 1]]),
        track,
        1,
        CAL + r": camera 'cam1': principal point \(1e\+09, 239.5\) lies",
    ),
    C("cal-K-shape", edit_cal("cam1", K=[1, 2, 3]), track, 1, CAL + r": camera 'cam1': K must be a 3x3 matrix"),
    C("cal-K-text", edit_cal("cam1", K="identity"), track, 1, CAL + r": camera 'cam1': K must be numbers"),
    C(
        "cal-dist-count",
        edit_cal("cam1", dist=[0.1, 0.2, 0.3]),
        track,
        1,
        CAL + r": camera 'cam1': dist must have 4, 5, 8",
    ),
    C(
        "cal-dist-huge",
        edit_cal("cam1", dist=[1e30, 0, 0, 0, 0]),
        track,
        1,
        CAL + r": camera 'cam1': dist coefficients beyond ±1000",
    ),
    C(
        "cal-t-far",
        edit_cal("cam1", t=[0, 0, 1e30]),
        track,
        1,
        CAL + r": camera 'cam1': t = .* puts the camera beyond 1e\+08 mm",
    ),
    C(
        "cal-image-size-huge",
        edit_cal("cam1", image_size=[10**12, 480]),
        track,
        1,
        CAL + r": camera 'cam1': image size must be two positive integers .* up to 65536",
    ),
    C("cal-missing-camera", drop_cam("cam3"), track, 1, CAL + r": camera\(s\) \['cam3'\] not found"),
    C("cal-duplicate-camera", dup_cam0, track, 1, CAL + r": duplicate key 'cam0' at line \d+ \(first at line 1\)"),
    C("cal-missing-t", edit_cal("cam2", t=_DROP), track, 1, CAL + r": camera 'cam2' is missing key 't'"),
    C(
        "cal-image-size-zero",
        edit_cal("cam0", image_size=[0, 480]),
        track,
        1,
        CAL + r": camera 'cam0': image size must be two positive",
    ),
    C(
        "cal-image-size-other",
        both(*(edit_cal(c, image_size=[320, 240]) for c in CAMS)),
        track,
        1,
        r"images/cam0/000000\.png: image is 640x480 .* calibration\.yaml says 320x240",
    ),
    C(
        "cal-sizes-differ",
        edit_cal("cam2", image_size=[320, 240]),
        track,
        1,
        CAL + r": all cameras in one stack must share",
    ),
    # -------------------------------------------------------------------------------- images
    C("img-missing-frame", remove("S/images/cam1/000001.png"), track, 1, r"images/cam1/000001\.png: file not found"),
    C("img-truncated-frame1", image("cam2", 1, truncate), track, 1, r"images/cam2/000001\.png: truncated PNG"),
    C("img-truncated-frame0", image("cam0", 0, truncate), track, 1, r"images/cam0/000000\.png: truncated PNG"),
    C(
        "img-jpeg-frame2",
        image("cam2", 2, as_jpeg),
        track,
        1,
        r"images/cam2/000002\.png: not a PNG file \(its content is JPEG",
    ),
    C(
        "img-jpeg-frame0",
        image("cam1", 0, as_jpeg),
        track,
        1,
        r"images/cam1/000000\.png: not a PNG file \(its content is JPEG",
    ),
    C(
        "img-wrong-size",
        image("cam1", 1, resize),
        track,
        1,
        r"images/cam1/000001\.png: image is 10x8 \(width x height\) but",
    ),
    C(
        "img-16-bit",
        image("cam3", 1, to_16bit),
        track,
        1,
        r"images/cam3/000001\.png: expected an 8-bit .* bit depth 16",
    ),
    C("img-zero-bytes", image("cam2", 2, zero_bytes), track, 1, r"images/cam2/000002\.png: empty file \(0 bytes\)"),
    C(
        "img-crc-frame0",
        image("cam0", 0, flip_idat_byte),
        track,
        1,
        r"images/cam0/000000\.png: could not read as an image: corrupt PNG \(CRC mismatch",
    ),
    C("img-folder-missing", remove("S/images/cam3"), track, 1, r"images/cam3: image folder of camera 'cam3' not found"),
    # lost views (--missing-views skip) need 2 usable views a frame: found by the frame check, or (a CRC) at the
    # initial frame's read
    C(
        "img-lost-views-too-many",
        both(*(remove(f"S/images/{cam}/000001.png") for cam in CAMS[:3])),
        lambda e: track(e, "--missing-views", "skip"),
        1,
        r"S: frame 1: only 1 of 4 views usable, and tracking needs at least 2 .*cam0/000001\.png: file not found",
    ),
    C(
        "img-lost-views-corrupt-too-many",
        both(*(image(cam, 0, flip_idat_byte) for cam in CAMS[1:])),
        lambda e: track(e, "--missing-views", "skip"),
        1,
        r"S: frame 0: only 1 of 4 views usable, and tracking needs at least 2 .*cam1/000000\.png: .*CRC mismatch",
    ),
    C("img-is-folder", image("cam1", 1, make_dir), track, 1, r"images/cam1/000001\.png: is a folder, not a PNG"),
    C(
        "img-npy-content",
        image("cam1", 2, npy_content),
        track,
        1,
        r"images/cam1/000002\.png: not a PNG file \(its content is \.npy",
    ),
    # -------------------------------------------------------------------------------- backgrounds
    C(
        "bg-missing",
        remove("S/backgrounds/cam2.png"),
        track,
        1,
        r"backgrounds/cam2\.png: background plate of camera 'cam2' not found",
    ),
    C("bg-wrong-size", image("cam1", 0, resize, "backgrounds"), track, 1, r"backgrounds/cam1\.png: image is 10x8"),
    C(
        "bg-jpeg",
        image("cam0", 0, as_jpeg, "backgrounds"),
        track,
        1,
        r"backgrounds/cam0\.png: not a PNG file \(its content is JPEG",
    ),
    C(
        "bg-truncated",
        image("cam3", 0, truncate, "backgrounds"),
        track,
        1,
        r"backgrounds/cam3\.png: could not read as an image: truncated PNG",
    ),
    C(
        "bg-other-scene",
        image("cam2", 0, noise, "backgrounds"),
        track,
        1,
        r"images/cam2/000000\.png: camera 'cam2', frame 0: the silhouette from background subtraction .* is empty",
    ),
    C(
        "bg-frame-is-plate",
        same_as_plate("cam1", 0),
        track,
        1,
        r"images/cam1/000000\.png: camera 'cam1', frame 0: the silhouette .* is empty",
    ),
    # -------------------------------------------------------------------------------- silhouettes
    C(
        "sil-empty-one-view",
        masks(lambda c, f, m: m * (c != "cam1")),
        track,
        1,
        r"silhouettes/cam1/000000\.png: camera 'cam1', frame 0: the silhouette from the given mask is empty",
    ),
    C(
        "sil-empty-all-views",
        masks(lambda c, f, m: m * 0),
        track,
        1,
        r"silhouettes/cam0/000000\.png: camera 'cam0', frame 0: .* is empty",
    ),
    C(
        "sil-inverted",
        masks(lambda c, f, m: 255 - m),
        track,
        1,
        r"silhouettes/cam0/000000\.png: .* covers 9\d% of the image .* inverted",
    ),
    C(
        "sil-missing-camera",
        both(masks(lambda c, f, m: m), remove("S/silhouettes/cam2")),
        track,
        1,
        r"silhouettes/cam2: silhouette folder of camera 'cam2' not found",
    ),
    C(
        "sil-missing-frame",
        both(masks(lambda c, f, m: m), remove("S/silhouettes/cam0/000002.png")),
        track,
        1,
        r"silhouettes/cam0/000002\.png: file not found",
    ),
    C(
        "sil-wrong-size",
        both(masks(lambda c, f, m: m), image("cam3", 1, resize, "silhouettes")),
        track,
        1,
        r"silhouettes/cam3/000001\.png: image is 10x8",
    ),
    # -------------------------------------------------------------------------------- ground truth
    C("gt-shape", gt(lambda a: a[:, :14]), track, 1, GT + r": shape \(3, 14, 3\), expected \(frames, 15, 3\)"),
    C("gt-frames", gt(lambda a: a[:2]), track, 1, GT + r": shape \(2, 15, 3\), expected"),
    C("gt-nan", gt(nan_at), track, 1, GT + r": non-finite values \(NaN or inf\), first at frame 1, joint 4"),
    C("gt-zeros", gt(np.zeros_like), track, 1, GT + r": frame 0 has all 15 joints at one point"),
    C(
        "gt-huge",
        gt(lambda a: a.astype(np.float64) * 1e300),
        track,
        1,
        GT + r": frame 0, joint 0 .* not world millimetres",
    ),
    C("gt-torso-zero", gt(torso_zero), track, 1, GT + r": frame 0: cannot estimate the body .* 'torso'"),
    # a hostile review: joints in metres were tracked (a 0.3 mm torso, 252 mm of error, exit 0)
    C("gt-metres", gt(lambda a: a / 1000.0), track, 1, GT + r": frame 0: these joints give a body 9\d\.?\d* mm tall"),
    # ... and rigs that cannot see the body: every camera turned to face away (R, t flipped), t in metres
    C(
        "cal-facing-away",
        flip_cams,
        lambda e: track(e, init=False),
        1,
        CAL + r": the body at ground-truth frame 0 is in view of 0 camera",
    ),
    C(
        "cal-t-metres",
        cal_t_scaled(1e-3),
        lambda e: track(e, init=False),
        1,
        CAL + r": the body at .* in view of [01] camera",
    ),
    C("cal-facing-away-pose", flip_cams, track, 1, CAL + r": the body at frame 0 \(--init-pose .*\) is in view of 0"),
    C("gt-zero-bytes", gt(lambda a: b""), track, 1, GT + r": could not read as a \.npy array"),
    C("gt-text", gt(lambda a: b"1 2 3\n"), track, 1, GT + r": could not read as a \.npy array"),
    C(
        "gt-pickle",
        gt(lambda a: np.array([{"x": 1}] * 3, dtype=object)),
        track,
        1,
        GT + r": could not read as a \.npy array",
    ),
    C(
        "gt-complex",
        gt(lambda a: a.astype(np.complex64)),
        track,
        1,
        GT + r": expected a float array, got dtype complex64",
    ),
    # -------------------------------------------------------------------------------- configs
    C("cfg-1e400", config("pso: {c1: 1e400}\n"), track_cfg, 1, r"c\.yaml: pso\.c1: must be a number >= 0, got '1e400'"),
    C("cfg-inf", config("pso: {c1: .inf}\n"), track_cfg, 1, r"c\.yaml: pso\.c1: must be a number >= 0, got inf"),
    C(
        "cfg-nan",
        config("hpso: {inertia: .nan}\n"),
        track_cfg,
        1,
        r"c\.yaml: hpso\.inertia: must be a number > 0, got nan",
    ),
    C(
        "cfg-float32",
        config("pso: {delta_alpha: 1.0e+39}\n"),
        track_cfg,
        1,
        r"c\.yaml: pso\.delta_alpha: .*within float32",
    ),
    C(
        "cfg-int-text",
        config("tracker: {n_particles: ten}\n"),
        track_cfg,
        1,
        r"c\.yaml: tracker\.n_particles: must be an integer >= 2, <= 100000, got 'ten'",
    ),
    C(
        "cfg-int-bool",
        config("tracker: {n_particles: true}\n"),
        track_cfg,
        1,
        r"c\.yaml: tracker\.n_particles: must be an integer",
    ),
    C(
        "cfg-int-float",
        config("tracker: {max_iterations: 2.5}\n"),
        track_cfg,
        1,
        r"c\.yaml: tracker\.max_iterations: must be an integer",
    ),
    C(
        "cfg-int-huge",
        config("tracker: {n_particles: 100000000000}\n"),
        track_cfg,
        1,
        r"c\.yaml: tracker\.n_particles: .*at most 2,147,483,647",
    ),
    C("cfg-unknown-key", config("pso: {c3: 1.0}\n"), track_cfg, 1, r"c\.yaml: unknown key 'pso\.c3'"),
    C("cfg-section-list", config("pso: [1, 2]\n"), track_cfg, 1, r"c\.yaml: pso: expected a mapping"),
    C(
        "cfg-duplicate-key",
        config("pso: {c1: 1.0}\npso: {c1: 2.0}\n"),
        track_cfg,
        1,
        r"c\.yaml: duplicate key 'pso' at line 2",
    ),
    C(
        "cfg-method",
        config("tracker: {method: foo}\n"),
        track_cfg,
        1,
        r"c\.yaml: tracker\.method: must be one of apso, hpso, pso",
    ),
    C("cfg-not-mapping", config("- 1\n"), track_cfg, 1, r"c\.yaml: expected a mapping of sections"),
    C("cfg-w-order", config("apso: {w0: 1.5}\n"), track_cfg, 1, r"c\.yaml: apso\.w0 < apso\.w1 < apso\.w2 is required"),
    C(
        "cfg-fraction",
        config("observe: {max_foreground_fraction: 0}\n"),
        track_cfg,
        1,
        r"observe\.max_foreground_fraction: must be a number > 0",
    ),
    C(
        "cfg-blur-huge",
        config("observe: {edge_blur: 1.0e+30}\n"),
        track_cfg,
        1,
        r"c\.yaml: observe\.edge_blur: must be a number >= 0, <= 100",
    ),
    C(
        "cfg-iterations-huge",
        config("observe: {exposure_iterations: 2000000000}\n"),
        track_cfg,
        1,
        r"c\.yaml: observe\.exposure_iterations: must be an integer >= 1, <= 100",
    ),
    C(
        "cfg-samples-huge",
        config("fitness: {surface_points: 2000000000}\n"),
        track_cfg,
        1,
        r"c\.yaml: fitness\.surface_points: must be an integer >= \d+, <= 100000",
    ),
    C("cfg-yaml-bomb", config(yaml_bomb("pso")), track_cfg, 1, r"c\.yaml: not valid YAML .*\(a YAML bomb"),
    C("cfg-missing", None, track_cfg, 1, r"c\.yaml: configuration file not found"),
    C(
        "cfg-missing-views",
        config("observe: {missing_views: ignore}\n"),
        track_cfg,
        1,
        r"c\.yaml: observe\.missing_views: must be one of error, skip, got 'ignore'",
    ),
    C(
        "cfg-not-utf8",
        config(b"pso: {c1: \xff}\n"),
        track_cfg,
        1,
        r"c\.yaml: could not read as UTF-8 text: byte 0xff at line 1",
    ),
    C(
        "cfg-body-overflow",
        both(write("b.yaml", "lengths: {torso: 3.0e+38}\n"), config("body: b.yaml\n")),
        track_cfg,
        1,
        r"b\.yaml: body length 'torso' must be a number in \(0, 100000\] mm",
    ),
    C(
        "cfg-body-nan",
        both(write("b.yaml", "radii: {torso: [.nan, 80]}\n"), config("body: b.yaml\n")),
        track_cfg,
        1,
        r"b\.yaml: radii of 'torso' must be two numbers",
    ),
    C("cfg-body-missing", config("body: nobody.yaml\n"), track_cfg, 1, r"nobody\.yaml: body file not found"),
    C(
        "cfg-thresholds-steps",
        both(write("t.yaml", "tau0: [0.1, 0.2]\ntau1: [0.2, 0.3]\n"), config("apso: {thresholds: t.yaml}\n")),
        track_cfg,
        1,
        r"t\.yaml: APSO thresholds for 2 steps, but the hierarchy has 12",
    ),
    C(
        "cfg-thresholds-nan",
        both(write("t.yaml", "tau0: [.nan]\ntau1: [0.3]\n"), config("apso: {thresholds: t.yaml}\n")),
        track_cfg,
        1,
        r"t\.yaml: thresholds must be finite",
    ),
    C(
        "cfg-thresholds-float32",
        both(write("t.yaml", "tau0: [1.0e+39]\ntau1: [2.0e+39]\n"), config("apso: {thresholds: t.yaml}\n")),
        track_cfg,
        1,
        r"t\.yaml: thresholds must be finite numbers \(within float32\)",
    ),
    # -------------------------------------------------------------------------------- CLI flags
    C(
        "flag-missing-views",
        None,
        lambda e: track(e, "--missing-views", "ignore"),
        2,
        r"argument --missing-views: invalid choice: 'ignore'",
    ),
    C(
        "flag-trials-0",
        None,
        lambda e: track(e, "--trials", "0"),
        2,
        r"argument --trials: must be an integer in 1\.\.10000, got 0",
    ),
    C(
        "flag-trials-negative",
        None,
        lambda e: ["demo", "--trials", "-1"],
        2,
        r"argument --trials: must be an integer in 1\.\.10000, got -1",
    ),
    C(
        "flag-trials-huge",
        None,
        lambda e: track(e, "--trials", "99999999999"),
        2,
        r"argument --trials: must be an integer in 1\.\.10000",
    ),
    C(
        "flag-trials-text",
        None,
        lambda e: track(e, "--trials", "two"),
        2,
        r"argument --trials: must be an integer in 1\.\.10000, got 'two'",
    ),
    C(
        "flag-seed-int64",
        None,
        lambda e: track(e, "--seed", str(2**70)),
        2,
        r"argument --seed: must be an integer in 0\.\.4294967295",
    ),
    C(
        "flag-seed-negative",
        None,
        lambda e: track(e, "--seed", "-1"),
        2,
        r"argument --seed: must be an integer in 0\.\.4294967295, got -1",
    ),
    C(
        "flag-seed-2**32",
        None,
        lambda e: ["demo", "--seed", str(2**32)],
        2,
        r"argument --seed: must be an integer in 0\.\.4294967295",
    ),
    C("flag-frames-text", None, lambda e: track(e, "--frames", "a:b"), 2, r"--frames must be START:STOP with integers"),
    C(
        "flag-frames-parts",
        None,
        lambda e: track(e, "--frames", "0:1:2"),
        2,
        r"--frames must be START:STOP \(e\.g\. 0:10\), got '0:1:2'",
    ),
    C(
        "flag-frames-empty",
        None,
        lambda e: track(e, "--frames", "2:2"),
        2,
        r"--frames 2:2: need 0 <= START and START \+ 2 <= STOP <= 3",
    ),
    C("flag-frames-beyond", None, lambda e: track(e, "--frames", "0:99"), 2, r"--frames 0:99: need"),
    C(
        "flag-frames-float",
        None,
        lambda e: track(e, "--frames", "0:2.5"),
        2,
        r"--frames must be START:STOP with integers",
    ),
    C(
        "flag-demo-frames-0",
        None,
        lambda e: ["demo", "--frames", "0"],
        2,
        r"argument --frames: must be an integer >= 1, got 0",
    ),
    C("flag-demo-frames-many", None, lambda e: ["demo", "--frames", "400"], 2, r"--frames must be 1\.\.29"),
    C(
        "flag-init-from-gt",
        None,
        lambda e: track(e, "--init-from-gt", "7", init=False),
        2,
        r"--init-from-gt 7: frame out of range 0\.\.2",
    ),
    C(
        "flag-init-from-gt-negative",
        None,
        lambda e: track(e, "--init-from-gt", "-1", init=False),
        2,
        r"argument --init-from-gt: must be an integer >= 0",
    ),
    C("flag-method", None, lambda e: track(e, "--method", "bogus"), 2, r"argument --method: invalid choice: 'bogus'"),
    C("flag-out-required", None, lambda e: ["track", str(e.S)], 2, r"the following arguments are required: --out"),
    C(
        "flag-bootstrap-negative",
        None,
        lambda e: ["compare", str(e.S), "--bootstrap", "-5"],
        2,
        r"argument --bootstrap: must be an integer in 0\.\.1000000",
    ),
    C(
        "flag-render-fps-0",
        None,
        lambda e: render(e, "--fps", "0"),
        2,
        r"argument --fps: must be a frame rate from 0\.01 to 10000",
    ),
    C("flag-render-fps-nan", None, lambda e: render(e, "--fps", "nan"), 2, r"argument --fps: must be a frame rate"),
    C(
        "flag-render-max-frames",
        None,
        lambda e: render(e, "--max-frames", "0"),
        2,
        r"argument --max-frames: must be an integer >= 1",
    ),
    C(
        "pose-yaml-nan",
        write("p.yaml", "rx: .nan\n"),
        lambda e: track(e, "--init-pose", str(e.T / "p.yaml"), init=False),
        1,
        r"p\.yaml: DOF 'rx' must be a finite number",
    ),
    C(
        "pose-yaml-1e30",
        write("p.yaml", "alpha1: 1.0e+30\n"),
        lambda e: track(e, "--init-pose", str(e.T / "p.yaml"), init=False),
        1,
        r"p\.yaml: initial pose: DOF 'alpha1' = 1e\+30 is outside its joint limits",
    ),
    C(
        "pose-yaml-limits",
        write("p.yaml", "beta11: -2.0\n"),
        lambda e: track(e, "--init-pose", str(e.T / "p.yaml"), init=False),
        1,
        r"p\.yaml: initial pose: DOF 'beta11' = -2 is outside its joint limits \[-0\.0872665, 2\.61799\]",
    ),
    C(
        "pose-yaml-unknown",
        write("p.yaml", "alpha99: 0.1\n"),
        lambda e: track(e, "--init-pose", str(e.T / "p.yaml"), init=False),
        1,
        r"p\.yaml: unknown DOF 'alpha99'",
    ),
    C(
        "pose-yaml-bool",
        write("p.yaml", "rx: yes\n"),
        lambda e: track(e, "--init-pose", str(e.T / "p.yaml"), init=False),
        1,
        r"p\.yaml: DOF 'rx' must be a number, got True",
    ),
    C(
        "pose-npy-shape",
        lambda e: np.save(e.T / "p.npy", np.zeros(30)),
        lambda e: track(e, "--init-pose", str(e.T / "p.npy"), init=False),
        1,
        r"p\.npy: an initial pose is 31 numbers, got shape \(30,\)",
    ),
    C(
        "pose-npy-inf",
        lambda e: np.save(e.T / "p.npy", np.r_[np.inf, np.zeros(30)]),
        lambda e: track(e, "--init-pose", str(e.T / "p.npy"), init=False),
        1,
        r"p\.npy: DOF 'rx' must be a finite number, got inf",
    ),
    C(
        "pose-npy-limits",
        lambda e: np.save(e.T / "p.npy", np.r_[np.zeros(30), 9.0]),
        lambda e: track(e, "--init-pose", str(e.T / "p.npy"), init=False),
        1,
        r"p\.npy: initial pose: DOF 'beta13' = 9 is outside its joint limits",
    ),
    C(
        "pose-missing",
        None,
        lambda e: track(e, "--init-pose", str(e.T / "nope.yaml"), init=False),
        1,
        r"nope\.yaml: initial pose file not found",
    ),
    # -------------------------------------------------------------------------------- --out
    C(
        "out-in-ground-truth",
        None,
        lambda e: track(e)[:3] + [str(e.S / "ground_truth")] + track(e)[4:],
        2,
        r"--out .*S/ground_truth: is inside the input folder .*S; ",
    ),
    C(
        "out-is-sequence",
        None,
        lambda e: track(e)[:3] + [str(e.S)] + track(e)[4:],
        2,
        r"--out .*S: is the input folder .*S;",
    ),
    C(
        "out-holds-run",
        None,
        lambda e: track(e)[:3] + [str(e.run)] + track(e)[4:],
        2,
        r"--out .*run: holds another run \(status: complete\); add --overwrite to replace it",
    ),
    C("out-empty", None, lambda e: track(e)[:3] + [""] + track(e)[4:], 2, r"--out '': an empty path"),
    C("out-is-file", write("out", "x"), track, 2, r"--out .*/out: exists and is not a folder"),
    C(
        "out-under-file",
        write("afile", "x"),
        lambda e: track(e)[:3] + [str(e.T / "afile" / "run")] + track(e)[4:],
        2,
        r"--out .*afile/run: cannot create it: .*afile is a file",
    ),
    C(
        "out-unwritable",
        None,
        lambda e: track(e)[:3] + ["/proc/apsojax-hostile/run"] + track(e)[4:],
        2,
        r"--out /proc/apsojax-hostile/run: cannot write there",
    ),
    C(
        "out-holds-input",
        lambda e: shutil.copy(e.tiny, e.run / "config.yaml"),
        lambda e: ["track", str(e.S), "--out", str(e.run), "--config", str(e.run / "config.yaml"), "--overwrite"],
        2,
        r"--out .*run: holds the input file .*run/config\.yaml, which the output would overwrite",
    ),
    C(
        "out-not-a-run",
        write("out/config.yaml", "mine\n"),
        track,
        2,
        r"--out .*out: already holds config\.yaml but is not a run folder",
    ),
    C(
        "out-not-a-run-overwrite",
        write("out/config.yaml", "mine\n"),
        lambda e: track(e, "--overwrite"),
        2,
        r"--out .*out: already holds config\.yaml but is not a run folder",
    ),
    C(
        "out-demo-in-package",
        None,
        lambda e: [
            "demo",
            "--out",
            str(Path(__file__).resolve().parents[1] / "apsojax" / "data" / "example_walk" / "run"),
        ],
        2,
        r"--out .*example_walk/run: is inside the input folder",
    ),
    C(
        "out-compare-in-sequence",
        None,
        lambda e: ["compare", str(e.S), "--out", str(e.S / "images")],
        2,
        r"--out .*S/images: is inside the input folder",
    ),
    C(
        "out-compare-exists",
        write("out/compare.json", "{}"),
        lambda e: ["compare", str(e.S), "--out", str(e.out)],
        2,
        r"--out .*out: holds another compare report; add --overwrite",
    ),
    C(
        "out-thresholds-in-sequence",
        None,
        lambda e: ["thresholds", str(e.S), "--out", str(e.S / "sequence.yaml")],
        2,
        r"--out .*S/sequence\.yaml: is inside the input folder",
    ),
    C(
        "out-thresholds-exists",
        write("t.yaml", "tau0: [0.1]\n"),
        lambda e: ["thresholds", str(e.S), "--out", str(e.T / "t.yaml")],
        2,
        r"--out .*t\.yaml: exists; add --overwrite",
    ),
    C(
        "out-render-is-bvh",
        None,
        lambda e: ["render", str(e.bvh), "--out", str(e.bvh)],
        2,
        r"--out .*clip\.bvh: is the input file",
    ),
    # -------------------------------------------------------------------------------- BVH
    C(
        "bvh-missing",
        None,
        lambda e: ["render", str(e.T / "none.bvh"), "--out", str(e.T / "r")],
        1,
        r"none\.bvh: BVH file not found",
    ),
    C("bvh-empty", write("clip.bvh", ""), render, 1, r"clip\.bvh: empty file, not a BVH file"),
    C("bvh-truncated-hierarchy", bvh_edit(lambda t: t[: len(t) // 5]), render, 1, r"clip\.bvh(, line \d+)?: .*"),
    C(
        "bvh-truncated-motion",
        bvh_edit(lambda t: t[: t.rindex("\n") + 40]),
        render,
        1,
        r"clip\.bvh.*(values, expected|truncated)",
    ),
    C("bvh-no-motion", bvh_edit(lambda t: t[: t.index("MOTION")]), render, 1, r"clip\.bvh: no MOTION section"),
    C(
        "bvh-bad-channel",
        bvh_edit(lambda t: t.replace("Xposition", "Qposition", 1)),
        render,
        1,
        r"clip\.bvh, line 5: unknown channel 'Qposition' for joint 'Hips'",
    ),
    C(
        "bvh-channel-count",
        bvh_edit(lambda t: t.replace("CHANNELS 6", "CHANNELS six", 1)),
        render,
        1,
        r"clip\.bvh, line 5: expected a channel count",
    ),
    C("bvh-nan", bvh_edit(motion_value("nan")), render, 1, r"clip\.bvh, line \d+: non-finite motion value in frame 1"),
    C(
        "bvh-text-value",
        bvh_edit(motion_value("1.2.3")),
        render,
        1,
        r"clip\.bvh, line \d+: non-numeric motion value '1\.2\.3' in frame 1",
    ),
    C(
        "bvh-huge-value",
        bvh_edit(motion_value("1e300", 0)),
        render,
        1,
        r"clip\.bvh: frame 1: joint positions not finite or beyond",
    ),
    C(
        "bvh-frame-count",
        bvh_edit(lambda t: t.replace("Frames: 3", "Frames: 1000")),
        render,
        1,
        r"clip\.bvh: header says Frames: 1000 but the file has 3 motion lines \(truncated\?\)",
    ),
    C(
        "bvh-frame-time",
        bvh_edit(lambda t: re.sub(r"Frame Time: .*", "Frame Time: 0", t)),
        render,
        1,
        r"clip\.bvh, line \d+: frame time must be positive",
    ),
    C(
        "bvh-not-cmu",
        write(
            "clip.bvh",
            "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
            "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 3\nFrame Time: 0.1\n0 0 0\n0 0 0\n0 0 0\n",
        ),
        render,
        1,
        r"clip\.bvh: .*",
    ),
    C("bvh-binary", write("clip.bvh", bytes(range(256)) * 4), render, 1, r"clip\.bvh"),
    # -------------------------------------------------------------------------------- run folders (overlay)
    C("run-missing", remove("run"), overlay, 1, RUN + r": run folder not found"),
    C(
        "run-no-summary",
        remove("run/summary.json"),
        overlay,
        1,
        RUN + r": not a run folder of `apsojax track` \(no summary\.json\)",
    ),
    C(
        "run-summary-not-json",
        write("run/summary.json", "{status: "),
        overlay,
        1,
        RUN + r"/summary\.json: not readable as JSON",
    ),
    C(
        "run-summary-list",
        write("run/summary.json", "[1, 2]"),
        overlay,
        1,
        RUN + r"/summary\.json: expected a JSON object",
    ),
    C(
        "run-summary-frames-written",
        summary(frames_written="two"),
        overlay,
        1,
        RUN + r"/summary\.json: not a run's summary",
    ),
    C("run-nothing-written", summary(frames_written=0), overlay, 1, RUN + r": the run has no frames written yet"),
    C(
        "run-other-sequence",
        summary(sequence={"name": "jog", "path": "/elsewhere/jog", "frames": 39}),
        overlay,
        1,
        RUN + r"/summary\.json: the run tracked sequence 'jog' \(39 frames, /elsewhere/jog\), not 'example_walk'",
    ),
    C(
        "run-longer-sequence",
        summary(sequence={"frames": 30}),
        overlay,
        1,
        RUN + r"/summary\.json: the run tracked 30 frames of .*, but .*S now has 3",
    ),
    C(
        "run-trial-out-of-range",
        None,
        lambda e: overlay(e, "--trial", "5"),
        1,
        r"--trial 5: out of range; .*run holds 1 trial\(s\)",
    ),
    C(
        "run-trial-negative",
        None,
        lambda e: overlay(e, "--trial", "-1"),
        2,
        r"argument --trial: must be an integer >= 0",
    ),
    C(
        "run-poses-zero-bytes",
        run_array("poses.npy", lambda a: b""),
        overlay,
        1,
        RUN + r"/poses\.npy: not a readable \.npy array: empty file \(0 bytes\)",
    ),
    C("run-poses-missing", remove("run/poses.npy"), overlay, 1, RUN + r"/poses\.npy: missing from the run folder"),
    C(
        "run-poses-nan",
        run_array("poses.npy", nan_pose),
        overlay,
        1,
        RUN + r"/poses\.npy: trial 0 has non-finite poses \(NaN or inf\), first at sequence frame 2",
    ),
    C(
        "run-poses-text",
        run_array("poses.npy", lambda a: a.astype(str)),
        overlay,
        1,
        RUN + r"/poses\.npy: dtype <U\d+, expected float poses",
    ),
    C(
        "run-poses-short",
        run_array("poses.npy", lambda a: a[:, :1]),
        overlay,
        1,
        RUN + r"/poses\.npy: shape \(1, 1, 31\), but summary\.json says 2 frames",
    ),
    C(
        "run-joints-other-trials",
        run_array("joints.npy", lambda a: np.concatenate([a, a])),  # joints of a 2-trial run copied in
        export,
        1,
        RUN + r"/joints\.npy: holds 2 trials, .*poses\.npy 1",
    ),
    C(
        "run-record-short",
        run_array("records/fitness.npy", lambda a: a[:, :1]),
        export,
        1,
        RUN + r"/records/fitness\.npy: holds 1 frames, summary\.json counts 2",
    ),
    C(
        "run-joints-shape",
        run_array("joints.npy", lambda a: a[..., :2]),
        export,
        1,
        RUN + r"/joints\.npy: shape \(1, 2, 15, 2\), expected \(trials, frames, 15, 3\)",
    ),
    C(
        "run-frames-beyond",
        run_array("records/frames.npy", lambda a: a + 5),
        overlay,
        1,
        RUN + r"/records/frames\.npy: frames 6\.\.7, outside the 3 frames",
    ),
    C(
        "run-out-inside-run",
        None,
        lambda e: overlay(e)[:5] + [str(e.run / "overlays")] + overlay(e)[6:],
        2,
        r"--out .*run/overlays: is inside the input folder .*run",
    ),
    C(
        "run-out-has-overlays",
        write("ov/frame_000001.png", b"x"),
        overlay,
        2,
        r"--out .*ov: holds another overlay; add --overwrite",
    ),
    # ------------------------------------------------------------------------------- export (run folders out)
    C("run-export-not-a-run", None, lambda e: ["export", str(e.S), "--format", "trc"], 1, r"S: not a run folder"),
    C("run-export-nothing", summary(frames_written=0), export, 1, RUN + r": the run has no frames written yet"),
    # a hostile review exported these damaged folders with exit 0
    C(
        "run-export-frames-twice",
        run_array("records/frames.npy", lambda a: np.where(a == 2, 1, a)),
        export,
        1,
        RUN + r"/records/frames\.npy: the frames recorded \(1, 1\) are not 1, 2, \.\.\.",
    ),  # fmt: skip
    C(
        "run-export-frames-beyond",
        run_array("records/frames.npy", lambda a: a + 90),
        export,
        1,
        RUN + r"/records/frames\.npy: the frames recorded \(91, 92\)",
    ),  # fmt: skip
    C(
        "run-export-huge-angle",
        run_array("poses.npy", lambda a: np.where(np.arange(31) == 5, 1e30, a)),
        export,
        1,
        RUN + r"/poses\.npy: an angle of 1e\+30 rad \(trial 0, frame 1\)",
    ),  # fmt: skip
    C("run-export-trial", None, lambda e: export(e, "--trial", "5"), 1, r"--trial 5: out of range; .*holds 1 trial"),
    C("run-export-format", None, lambda e: export(e, fmt="fbx"), 2, r"argument --format: invalid choice: 'fbx'"),
    C(
        "run-export-poses-nan",
        run_array("poses.npy", nan_pose),
        lambda e: export(e, fmt="bvh"),
        1,
        RUN + r"/poses\.npy: trial 0 has non-finite values \(NaN or inf\), first at sequence frame 2",
    ),
    C(
        "run-export-no-fps",
        remove("S/sequence.yaml"),
        export,
        1,
        RUN + r"/summary\.json: the run records no valid frame rate of its sequence .*; give --fps",
    ),
    C(
        "run-export-bad-fps",
        summary(sequence={"fps": -30.0}),
        export,
        1,
        RUN + r"/summary\.json: the run's sequence\.fps -30\.0 is not a frame rate from 0\.01 to 10000; give --fps",
    ),
    C(
        "run-export-out-in-run",
        None,
        lambda e: export(e, "--out", str(e.run / "joints.npy")),
        2,
        r"--out .*run/joints\.npy: is inside the run folder",
    ),
    C(
        "run-export-out-in-seq",
        None,
        lambda e: export(e, "--out", str(e.S / "x.trc")),
        2,
        r"--out .*S/x\.trc: is inside the input folder",
    ),
    C(
        "run-export-out-exists",
        write("x.trc", "mine"),
        lambda e: export(e, "--out", str(e.T / "x.trc")),
        2,
        r"--out .*x\.trc: exists; add --overwrite",
    ),
]


def test_table_is_big_and_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))
    assert len(CASES) >= 60
    categories = {i.split("-")[0] for i in ids}
    assert {"seq", "cal", "img", "bg", "sil", "gt", "cfg", "flag", "pose", "out", "bvh", "run"} <= categories


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_malformed_input_is_refused(case: Case, env: Env, capfd):
    if case.build is not None:
        case.build(env)
    before = _snapshot(env.T)
    capfd.readouterr()
    rc = main(case.argv(env))
    captured = capfd.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert rc == case.code, captured.err
    assert len(lines) == 1, captured.err  # one line, no traceback, no stray line of a C library
    line = lines[0]
    assert line.startswith("apsojax: error: ") and "Traceback" not in captured.err
    assert "unexpected" not in line, line
    assert re.search(case.message, line), line
    assert str(env.T) in line or re.search(r"(^|\s)--[a-z]", line) or "argument --" in line, line
    # nothing written, nothing changed: the sequence, its ground truth, the run folder, the inputs
    assert _snapshot(env.T) == before


def test_valid_run_folder_draws(env: Env, capfd):
    """The control for the run-folder cases: the made-up run folder they all start from is drawn."""
    rc = main(overlay(env))
    assert rc == 0, capfd.readouterr().err
    assert sorted(p.name for p in (env.T / "ov").glob("*.png")) == ["frame_000001.png", "frame_000002.png"]


def test_valid_run_folder_exports(env: Env, capfd):
    """The control for the export cases: the made-up run folder is exported (fps and up from S/sequence.yaml)."""
    for fmt in ("trc", "bvh", "csv"):
        assert main(export(env, fmt=fmt)) == 0, capfd.readouterr().err
        assert (env.run / "export" / f"example_walk_trial0.{fmt}").is_file()


def test_overwrite_replaces_a_run_and_keeps_nothing_of_it(env: Env):
    """--overwrite removes the previous run's files before the new run writes (defect 4: a failed run must not
    leave the previous run's arrays beside its summary), and never an input or a file that is not a run's."""
    from apsojax.runguard import OutputError, check_out_dir

    (env.run / "notes.txt").write_text("mine")
    (env.run / "export").mkdir()  # `apsojax export`'s files describe the old run: they go with it
    (env.run / "export" / "old.trc").write_text("old")
    with pytest.raises(OutputError, match="holds another run"):
        check_out_dir(env.run, [env.S], overwrite=False)
    assert (env.run / "joints.npy").is_file()
    check_out_dir(env.run, [env.S], overwrite=True)
    # moved aside until the command ends (finish_overwrite): removed once it succeeded
    assert sorted(p.name for p in env.run.iterdir() if not p.name.startswith(STASH_PREFIX)) == ["notes.txt"]
    assert finish_overwrite(True) == []
    assert sorted(p.name for p in env.run.iterdir()) == ["notes.txt"]
    check_out_dir(env.T / "new" / "deeper", [env.S], overwrite=False)  # a new folder is fine, and not created
    assert not (env.T / "new").exists()


def test_overwrite_keeps_the_earlier_run_when_the_command_fails_before_writing(env: Env, capfd):
    """--overwrite with an input that fails after --out was checked (a --frames range beyond the sequence, an
    unknown config key, a missing --init-pose file): the earlier run is left exactly as it was, and the user is
    told. Once the new run has started writing, a failure leaves the new run (resumable), not a mix of the two."""
    from apsojax.runguard import check_out_dir

    before = {p.relative_to(env.run): p.read_bytes() for p in env.run.rglob("*") if p.is_file()}
    (env.T / "typo.yaml").write_text("tracker: {n_particle: 10}\n")
    for extra in (
        ["--frames", "0:99"],
        ["--config", str(env.T / "typo.yaml")],
        ["--init-pose", str(env.T / "missing.npy")],
    ):
        argv = ["track", str(env.S), "--out", str(env.run), "--config", str(env.tiny), "--frames", f"0:{N}"]
        assert main([*argv, "--init-pose", str(env.pose), "--overwrite", *extra]) != 0
        err = capfd.readouterr().err
        assert "apsojax: error:" in err and "the earlier output is left as it was" in err, err
        after = {p.relative_to(env.run): p.read_bytes() for p in env.run.rglob("*") if p.is_file()}
        assert after == before, extra
    # the new output begun: the earlier run is not put back beside it
    check_out_dir(env.run, [env.S], overwrite=True)
    (env.run / "summary.json").write_text("{}")
    assert finish_overwrite(False) == []
    assert sorted(p.name for p in env.run.iterdir()) == ["summary.json"]


def test_out_is_checked_before_any_work(env: Env, capfd, monkeypatch):
    """--out is validated before the sequence is opened or the body calibrated (defect 11)."""
    import apsojax.sequence

    def boom(*a, **k):
        raise AssertionError("the sequence was opened before --out was checked")

    monkeypatch.setattr(apsojax.sequence, "load_sequence", boom)
    rc = main(track(env)[:3] + ["/proc/apsojax-hostile/run"] + track(env)[4:])
    assert rc == 2 and "cannot write there" in capfd.readouterr().err


# ---------------------------------------------------------------------------------------------------- API


@pytest.fixture(scope="module")
def kernel(base):
    """A model, the cameras and frame 0's observations of S, with a tiny fitness configuration."""
    from apsojax.body import Body, BodyDims, zero_pose
    from apsojax.fitness import FitnessConfig, make_model
    from apsojax.observe import device_observations, observe
    from apsojax.sequence import load_sequence

    seq = load_sequence(base.S)
    config = FitnessConfig(surface_points=64, edge_points=64, coverage_points=16)
    model = make_model(Body.create(BodyDims()), config)
    obs = device_observations(observe(seq, 0, coverage_points=16), seq.cameras)
    pose = zero_pose()
    pose[:3] = np.asarray(seq.ground_truth[0, 0])
    return model, seq.cameras, obs, pose, config


def test_fitness_of_non_finite_poses_is_the_worst_finite_value(kernel):
    import jax.numpy as jnp

    from apsojax.fitness import WORST_FITNESS, evaluate

    model, cams, obs, pose, config = kernel
    poses = np.tile(pose, (6, 1))
    poses[1, 7] = np.nan  # one angle (issue: it scored a plausible 0.72)
    poses[2, 0] = np.inf  # the root (issue: inf fitness)
    poses[3, 2] = -np.inf
    poses[4, 3:] = np.nan
    poses[5, 0] = 1e30  # finite but absurd: off every image, a finite penalty
    f = np.asarray(evaluate(model, cams, obs, jnp.asarray(poses, jnp.float32), None, config))
    assert np.all(np.isfinite(f)), f
    assert f[0] < WORST_FITNESS
    np.testing.assert_array_equal(f[1:5], WORST_FITNESS)
    assert f[5] <= WORST_FITNESS


def test_tracker_refuses_a_non_finite_or_impossible_initial_pose(kernel):
    from apsojax import Tracker, TrackerConfig
    from apsojax.body import BodyDims

    _, cams, _, pose, _ = kernel
    tr = Tracker(cams, BodyDims(), TrackerConfig(method="hpso", n_particles=4))
    for i, value, message in (
        (7, np.nan, r"initial pose: DOF 'gamma2' is nan, not a finite float32 number"),
        (0, np.inf, r"DOF 'rx' is inf"),
        (1, 1e39, r"DOF 'ry' is 1e\+39, not a finite float32"),
        (3, 1e30, r"DOF 'alpha1' = 1e\+30 is outside its joint limits"),
    ):
        bad = pose.astype(np.float64).copy()
        bad[i] = value
        with pytest.raises(ValueError, match=message):
            tr.init(bad, 2)
    with pytest.raises(ValueError, match=r"shape \(31,\)"):
        tr.init(pose[:30], 1)
    tr.init(pose, 2)  # the valid pose passes


def test_body_sizes_beyond_float32_are_refused(tmp_path):
    from apsojax.body import BodyDims, BodyError

    for lengths in ({"torso": 3.0e38}, {"thigh": float("inf")}, {"shin": -1.0}, {"shoulder_drop": 400.0}):
        with pytest.raises(BodyError, match=repr(next(iter(lengths)))):
            BodyDims(lengths=lengths)
    with pytest.raises(BodyError, match=r"radii of 'head'"):
        BodyDims(radii={"head": (1e38, 1.0)})
    p = tmp_path / "body.yaml"
    p.write_text("lengths: {torso: 3.0e+38}\n")
    with pytest.raises(BodyError, match=re.escape(str(p)) + r": body length 'torso'"):
        BodyDims.from_yaml(p)


def test_thresholds_beyond_float32_are_refused():
    from apsojax.adaptive import ThresholdError, Thresholds

    with pytest.raises(ThresholdError, match="within float32"):
        Thresholds((1e39,), (2e39,))


def test_strong_barrel_lens_sees_its_image_corners():
    """Defect 13: the field-of-view bound undistorts the image corners first."""
    import jax.numpy as jnp

    from apsojax.cameras import Cameras, project

    K = [[1200.0, 0.0, 639.5], [0.0, 1200.0, 479.5], [0.0, 0.0, 1.0]]
    d = [-0.32, -0.15, 0.0, 0.0, 0.11]
    cams = Cameras.from_opencv(["c"], (1280, 960), [K], [d], [np.eye(3)], [[0.0, 0.0, 0.0]])
    X = np.array([[-2824.523, -2112.271, 3000.0]])
    uv, valid = project(cams, jnp.asarray(X, jnp.float32))
    ref = cv2.projectPoints(X, np.zeros(3), np.zeros(3), np.asarray(K), np.asarray(d))[0].reshape(2)
    assert bool(np.asarray(valid)[0, 0])
    np.testing.assert_allclose(np.asarray(uv)[0, 0], ref, atol=0.01)
    np.testing.assert_allclose(ref, [5.0, 5.0], atol=0.01)


def test_summary_json_is_strict_json(env: Env):
    """Defect 8: summary.json parses with a parser that refuses NaN / Infinity, configuration values
    included (pso.vmax_fraction is .inf by default)."""
    from apsojax.config import load_config
    from apsojax.results import RunWriter

    w = RunWriter(env.T / "strict", 1, meta={"x": float("nan")}, config=load_config(), summary_every=0.0)
    w.close()
    info = json.loads((env.T / "strict" / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert info["config"]["pso"]["vmax_fraction"] is None and info["x"] is None


def test_check_frames_finds_damage_before_tracking(env: Env):
    from apsojax.sequence import SequenceError, load_sequence

    seq = load_sequence(env.S)
    seq.check_frames()
    truncate(env.S / "images" / "cam3" / "000002.png", None)
    seq.check_frames(0, 2)  # the frames asked for are fine
    with pytest.raises(SequenceError, match=r"cam3/000002\.png: truncated PNG"):
        seq.check_frames()


def test_silhouette_error_says_which_view(env: Env):
    from apsojax.observe import silhouettes
    from apsojax.sequence import SilhouetteError, load_sequence

    same_as_plate("cam2", 1)(env)
    seq = load_sequence(env.S)
    silhouettes(seq, 0)
    with pytest.raises(SilhouetteError) as info:
        silhouettes(seq, 1)
    assert (info.value.camera, info.value.frame) == ("cam2", 1)


def test_non_finite_calibration_names_the_file(tmp_path, example_path):
    from apsojax.cameras import CalibrationError, load_calibration

    p = tmp_path / "calibration.yaml"
    p.write_text((example_path / "calibration.yaml").read_text().replace("600.0", ".nan", 1))
    with pytest.raises(CalibrationError, match=re.escape(str(p)) + r": camera 'cam0': K contains NaN"):
        load_calibration(p)
