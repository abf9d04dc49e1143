"""Benchmark: the host's observation cost per frame on the bundled example (4 views, 640x480), before and after.

Times, per frame over frames 1..20 of the example, each step of `apsojax.observe.observe` and
`apsojax.observe.device_observations` — image read/decode, grey conversion, exposure fit, background difference
(with the contrast test), shadow test, morphology / hole filling / components, edge map, silhouette map,
coverage sample, the two undistortion remaps, undistortPoints and the `jnp.asarray` transfer — summed over the
4 views, and the two functions' totals, for the path before the speed-up (`tests/observe_reference.py`, the
module as it was at commit 1018826, which also read every image twice) and the current one, in the same
process, interleaved frame by frame. Prints a markdown table with the machine and commit.

    python experiments/bench_observe.py [--repeats 7] [--frames 1 20] [--threads N]

Timing: every frame is observed `--repeats` times by each path (A, B, A, B, ...); a step's figure is the
median, over the repeats, of its time summed over the frames, divided by the frames; "min" columns take the
fastest repeat; "CPU" columns give the process's CPU time (`time.process_time`, all threads), which a busy
shared machine inflates less than wall time. The per-step figures come from a replay of each path's steps with
a timer between them (the replay's outputs are checked equal to the real functions'); the totals time the real
`observe()` and `device_observations()` calls, so they include what the steps leave out (allocation, stacking,
Python glue). `--threads` sets `cv2.setNumThreads` first (default: OpenCV's own choice, the usable cores).
"""

from __future__ import annotations

import argparse
import collections
import importlib
import statistics
import sys
import time
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import observe_reference as old  # noqa: E402  (the path before the speed-up, kept for the tests)

new = importlib.import_module("apsojax.observe")  # the module (apsojax.observe is also the function)
from apsojax.results import git_commit, machine  # noqa: E402
from apsojax.sequence import _frame_file, _read_grey, load_sequence  # noqa: E402

EXAMPLE = ROOT / "apsojax" / "data" / "example_walk"
STEPS = (
    "image read / decode",
    "grey conversion",
    "exposure fit",
    "background difference (+ contrast test)",
    "shadow test",
    "morphology, holes, components",
    "edge map (Sobel, blur, normalise)",
    "silhouette map",
    "coverage sample",
    "undistortion remap x2",
    "undistortPoints",
    "jnp.asarray transfer",
)


class _Timer:
    """Wall and CPU (this process, all threads) seconds per step, the step ending at each call."""

    def __init__(self):
        self.t = collections.Counter()
        self.last = (time.perf_counter(), time.process_time())

    def __call__(self, step: str) -> None:
        now = (time.perf_counter(), time.process_time())
        self.t[step] += now[0] - self.last[0]
        self.t["cpu " + step] += now[1] - self.last[1]
        self.last = now


class _SerialReads:
    """The sequence with `images(frame)` as it was (every view read in turn), for the "before" totals."""

    def __init__(self, seq):
        self._seq = seq

    def __getattr__(self, name):
        return getattr(self._seq, name)

    def images(self, frame: int) -> np.ndarray:
        return np.stack([self._seq.image(frame, c) for c in range(len(self._seq.camera_names))])


def _read(seq, frame: int) -> np.ndarray:
    f = frame % seq.n_frames
    return np.stack([_read_grey(seq.path / "images" / c / _frame_file(f), seq.image_size) for c in seq.camera_names])


def _device(tm, sil, edges, points, valid, cams, undistort):
    Ks, dists = np.asarray(cams.K, np.float64), np.asarray(cams.dist, np.float64)
    tm("undistortPoints")  # (the camera constants' transfer, once)
    sil_u, edges_u = undistort(sil, cams), undistort(edges, cams)
    tm("undistortion remap x2")
    pts = np.asarray(points, np.float64)
    norm = np.empty_like(pts)
    for c in range(cams.n):
        norm[c] = cv2.undistortPoints(pts[c].reshape(-1, 1, 2), Ks[c], dists[c]).reshape(-1, 2)
    ok = np.asarray(valid, bool) & np.all(np.isfinite(norm), -1)
    xy = np.where(ok[..., None], norm, 0.0)
    tm("undistortPoints")
    if undistort is old.undistort_maps:  # as old.device_observations: one jnp.asarray per array
        out = (jnp.asarray(sil_u, jnp.uint8), jnp.asarray(edges_u, jnp.uint8), jnp.asarray(xy, jnp.float32))
        out = (*out, jnp.asarray(ok))
    else:  # as new.device_observations: one device_put of the four
        out = jax.device_put((sil_u, edges_u, xy.astype(np.float32), ok))
    jax.block_until_ready(out)
    tm("jnp.asarray transfer")
    return out


def steps_old(seq, frame, cfg, k):
    """The reference path, step by step (`old.silhouette_from_background` and `old._observation` unrolled);
    the images are read twice, as `old.observe` did."""
    tm = _Timer()
    images = _read(seq, frame)
    tm("image read / decode")
    plates = seq.backgrounds()
    binary = []
    for image, background in zip(images, plates):
        image, plate = old._as_grey(image, "image"), old._as_grey(background, "background")
        tm("grey conversion")
        gain, offset, sigma = old._exposure_fit(image, plate, cfg)
        tm("exposure fit")
        frame0 = image.astype(np.float32) - np.float32(offset)
        plate0 = np.float32(gain) * plate.astype(np.float32)
        diff = cv2.absdiff(frame0, plate0)
        threshold = max(float(cfg.diff_threshold), float(cfg.diff_sigmas) * sigma)
        candidate = diff > threshold
        r = 2 * int(cfg.contrast_radius) + 1
        candidate &= diff >= np.float32(cfg.contrast_fraction) * cv2.dilate(diff, np.ones((r, r), np.uint8))
        out = np.zeros(image.shape, np.uint8)
        margin = max(int(cfg.shadow_window), int(cfg.open_size), int(cfg.close_size), 1) + 2
        box = old._bounding_box(candidate, margin)
        tm("background difference (+ contrast test)")
        candidate = candidate[box]
        candidate &= ~old._shadow(frame0[box], plate0[box], sigma, cfg)
        tm("shadow test")
        mask = np.where(candidate, 255, 0).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((cfg.open_size,) * 2, np.uint8))
        mask = old._fill_small_holes(mask, int(cfg.max_hole_area))
        out[box] = old._keep_large_components(mask, int(cfg.min_component_area))
        binary.append(out)
        tm("morphology, holes, components")
    binary = np.stack(binary)
    images = _read(seq, frame)
    tm("image read / decode")
    sil = np.stack([old.silhouette_map(m, cfg) for m in binary])
    tm("silhouette map")
    edges = np.stack([old.edge_map(i, m, cfg) for i, m in zip(images, binary)])
    tm("edge map (Sobel, blur, normalise)")
    samples = [old.sample_silhouette_pixels(m, k) for m in binary]
    points = np.stack([p for p, _ in samples]).astype(np.float32)
    valid = np.stack([v for _, v in samples])
    tm("coverage sample")
    obs = new.Observation(sil, edges, points, valid)
    return tm.t, obs, _device(tm, sil, edges, points, valid, seq.cameras, old.undistort_maps)


def steps_new(seq, frame, cfg, k):
    """The current path, step by step (`new._subtract` and `new._observation` unrolled)."""
    tm = _Timer()
    images = _read(seq, frame)
    tm("image read / decode")
    plates = seq.backgrounds()
    binary, boxes = np.zeros(images.shape, np.uint8), []
    for image, background, out in zip(images, plates, binary):
        image, plate = new._as_grey(image, "image"), new._as_grey(background, "background")
        tm("grey conversion")
        gain, offset, sigma = new._exposure_fit(image, plate, cfg)
        tm("exposure fit")
        gain32, offset32 = np.float32(gain), np.float32(offset)
        threshold = max(float(cfg.diff_threshold), float(cfg.diff_sigmas) * sigma)
        radius = int(cfg.contrast_radius)
        bound = threshold - abs(float(offset32)) - abs(float(gain32) - 1.0) * 255.0 - 1.0
        crop = (slice(0, image.shape[0]), slice(0, image.shape[1]))
        if bound > 0:
            crop = new._grow(new._box_of(cv2.absdiff(image, plate) > bound), radius, image.shape)

        def offset_free(box):
            frame0 = image[box].astype(np.float32)
            frame0 -= offset32
            return frame0, gain32 * plate[box].astype(np.float32)

        diff = cv2.absdiff(*offset_free(crop))
        candidate = diff > threshold
        box0 = new._grow(new._shift(new._box_of(candidate), crop), radius, image.shape)
        diff, candidate = diff[new._shift(box0, crop, -1)], candidate[new._shift(box0, crop, -1)]
        r = 2 * radius + 1
        candidate &= diff >= np.float32(cfg.contrast_fraction) * cv2.dilate(diff, np.ones((r, r), np.uint8))
        margin = max(int(cfg.shadow_window), int(cfg.open_size), int(cfg.close_size), 1) + 2
        tight = new._shift(new._box_of(candidate), box0)
        box = new._grow(tight, margin, image.shape)
        mask = np.zeros((box[0].stop - box[0].start, box[1].stop - box[1].start), np.uint8)
        mask[new._shift(tight, box, -1)] = candidate[new._shift(tight, box0, -1)]
        tm("background difference (+ contrast test)")
        mask[new._shadow(*offset_free(box), sigma, cfg)] = 0
        tm("shadow test")
        mask *= np.uint8(255)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((cfg.open_size,) * 2, np.uint8))
        mask = new._fill_small_holes(mask, int(cfg.max_hole_area))
        out[box] = new._keep_large_components(mask, int(cfg.min_component_area))
        boxes.append(new._box_of(out, box))
        tm("morphology, holes, components")
    C = len(binary)
    sil, edges = np.zeros(binary.shape, np.uint8), np.zeros(binary.shape, np.uint8)
    points, valid = np.zeros((C, k, 2), np.float32), np.zeros((C, k), bool)
    for c in range(C):
        new._silhouette_into(sil[c], binary[c], boxes[c], cfg)
    tm("silhouette map")
    for c in range(C):
        new._edges_into(edges[c], images[c], binary[c], boxes[c], cfg)
    tm("edge map (Sobel, blur, normalise)")
    for c in range(C):
        new._sample_into(points[c], valid[c], binary[c], boxes[c])
    tm("coverage sample")
    obs = new.Observation(sil, edges, points, valid)
    return tm.t, obs, _device(tm, sil, edges, points, valid, seq.cameras, new.undistort_maps)


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--frames", type=int, nargs=2, default=(1, 20), help="first and last frame (inclusive)")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's choice)")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    seq = load_sequence(EXAMPLE)
    cams, cfg, k = seq.cameras, new.ObserveConfig(), 128
    frames = range(args.frames[0], args.frames[1] + 1)
    serial = _SerialReads(seq)

    # Warm-up, and the check that the replays are the real paths and that both paths agree bit for bit.
    for f in frames:
        _, obs_old, dev_old = steps_old(seq, f, cfg, k)
        _, obs_new, dev_new = steps_new(seq, f, cfg, k)
        real_old, real_new = old.observe(serial, f, cfg, k), new.observe(seq, f, cfg, k)
        assert _same(obs_old, real_old) and _same(obs_new, real_new), f"frame {f}: a replay differs from its path"
        assert _same(dev_old, old.device_observations(real_old, cams))
        assert _same(dev_new, new.device_observations(real_new, cams))
        assert _same(real_old, real_new) and _same(dev_old, dev_new), f"frame {f}: old and new outputs differ"

    per = {p: collections.defaultdict(list) for p in ("before", "after")}
    for _ in range(args.repeats):
        sums = {p: collections.Counter() for p in per}
        for f in frames:
            for p, steps, mod, s in (("before", steps_old, old, serial), ("after", steps_new, new, seq)):
                t, _, _ = steps(seq, f, cfg, k)
                sums[p].update(t)
                tm = _Timer()
                obs = mod.observe(s, f, cfg, k)
                tm("observe()")
                jax.block_until_ready(mod.device_observations(obs, cams))
                tm("device_observations()")
                sums[p].update(tm.t)
        for p in per:
            for name, v in sums[p].items():
                per[p][name].append(v / len(frames) * 1e3)

    def cell(p, name, fn):
        return f"{fn(per[p][name]):.2f}" if per[p][name] else "-"

    both = "observe() + device_observations()"
    rows = [*STEPS, "sum of the steps", "observe()", "device_observations()", both]
    for p in per:
        for cpu in ("", "cpu "):
            per[p][cpu + "sum of the steps"] = [sum(per[p][cpu + s][i] for s in STEPS) for i in range(args.repeats)]
            per[p][cpu + both] = [
                a + b for a, b in zip(per[p][cpu + "observe()"], per[p][cpu + "device_observations()"])
            ]
    print(f"\nObservation cost per frame, example walk, 4 views 640x480, frames {frames.start}..{frames.stop - 1}, ")
    print(f"{args.repeats} repeats, cv2 threads {cv2.getNumThreads()}.")
    print(f"Machine: {machine()}; commit {git_commit()}.\n")
    print(
        "| step (4 views) | before ms (median) | after ms (median) | before ms (min) | after ms (min) "
        "| before CPU ms (median) | after CPU ms (median) |"
    )
    print("|---|---|---|---|---|---|---|")
    med = statistics.median
    for name in rows:
        cells = [cell("before", name, med), cell("after", name, med), cell("before", name, min)]
        cells += [cell("after", name, min), cell("before", "cpu " + name, med), cell("after", "cpu " + name, med)]
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
