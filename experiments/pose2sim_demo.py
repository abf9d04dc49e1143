"""Track the real Pose2Sim demo capture from its reference's frame-0 pose and measure the error (issue #10, item 4).

    python experiments/pose2sim_demo.py --seq /tmp/demo --out /tmp/demo_run [--config my.yaml] [--frames 0:100]

1. Imports the demo (``apsojax import --videos .../videos --calibration .../Calib_scene.toml --scale 0.5``) into
   ``--seq`` unless it is there already.
2. Builds the 15-joint reference in the world frame of ``Calib_scene.toml`` (the frame the images are tracked
   in) by re-triangulating the demo's OpenPose BODY_25B keypoints (``pose2d/``) with that calibration
   (:func:`apsojax.reference.triangulate_people`: the person chosen per frame among the detections, views that
   disagree dropped), mapped by :func:`apsojax.reference.joints15`: pelvis = mid(LHip, RHip), thorax = Neck,
   head = mid(LEar, REar) (else mid(Head top, Nose)). It is written as the sequence's
   ``ground_truth/joints.npy``, so that ``apsojax track`` starts from its frame-0 IK (``ik.fit_pose``),
   calibrates the radii there and reports errors against it.
   # NOTE: the shipped TRC was triangulated with the Qualisys calibration, whose world frame differs from
   # Calib_scene.toml's by 5-14 cm and 1-2.7 deg (and it is Y up). We re-triangulate rather than align the TRC
   # rigidly, because the reference must sit where the tracked images put the person; the TRC, rigidly aligned
   # (Kabsch over all frames and markers) to the re-triangulation, is reported as a second reference (its
   # residual says how uncertain either is).
3. Tracks with ``apsojax track SEQ --out OUT [--config ...]`` and prints the per-frame error, mean, worst,
   per joint, against both references; writes ``OUT/pose2sim_demo.json`` and appends a row to ``--table``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apsojax import reference as ref  # noqa: E402
from apsojax.joints import JOINT_NAMES  # noqa: E402
from apsojax.rigcal import read_calibration  # noqa: E402

DEFAULT_DATA = ROOT.parent / "shared" / "data" / "pose2sim_demo"


def build_reference(data: Path, seq_cams: list[str]) -> tuple[np.ndarray, np.ndarray, dict]:
    """(reference (F, 15, 3) re-triangulated, TRC aligned (F, 15, 3), info) in Calib_scene.toml's world, mm."""
    import cv2

    cal = read_calibration(data / "calibration" / "Calib_scene.toml")
    cams, dets = [], []
    for name in seq_cams:  # the sequence's camera names are the video stems (cam01 ...)
        c = next(c for c in cal.cameras if name in c.name)
        cap = cv2.VideoCapture(str(data / "videos" / f"{name}.mp4"))
        size = (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        cap.release()
        cams.append(c)
        dets.append([ref.to_calibrated_pixels(p, size, c.size) for p in ref.read_openpose(data / "pose2d" / name)])
    points, person = ref.triangulate_people(cams, dets)
    joints = ref.joints15(points)
    # the TRC (Qualisys world, Y up), rigidly aligned to the re-triangulated keypoints of the same names
    trc = ref.read_trc(next((data / "reference").glob("*_0-100.trc")))
    idx = [ref.BODY_25B.index(n) for n in trc.names]
    A, B = trc.markers.reshape(-1, 3), points[: len(trc.markers), idx].reshape(-1, 3)
    ok = np.isfinite(A).all(1) & np.isfinite(B).all(1)
    ma, mb = A[ok].mean(0), B[ok].mean(0)
    U, _, Vt = np.linalg.svd((A[ok] - ma).T @ (B[ok] - mb))
    d = np.sign(np.linalg.det(U @ Vt))
    R = (U @ np.diag([1.0, 1.0, d]) @ Vt).T
    aligned = (trc.markers - ma) @ R.T + mb
    resid = np.linalg.norm(aligned.reshape(-1, 3)[ok] - B[ok], axis=1)
    info = {
        "people_chosen": {str(k): int(v) for k, v in zip(*np.unique(person, return_counts=True))},
        "unknown_joints": int(np.isnan(joints[..., 0]).sum()),
        "trc_alignment_residual_mm": {"mean": float(resid.mean()), "median": float(np.median(resid))},
    }
    return joints, ref.joints15(aligned, trc.names), info


def errors(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(frames, 15) joint errors, mm (NaN where the reference is unknown)."""
    return np.linalg.norm(est - truth, axis=-1)


def report(name: str, err: np.ndarray, frames: np.ndarray) -> dict:
    per_frame = np.nanmean(err, axis=1)
    worst = int(np.nanargmax(per_frame))
    print(f"\n[{name}] per-frame mean 15-joint error (mm):")
    for i in range(0, len(frames), 10):
        print("  " + " ".join(f"{int(f):3d}:{e:5.0f}" for f, e in zip(frames[i : i + 10], per_frame[i : i + 10])))
    per_joint = np.nanmean(err, axis=0)
    print(f"  mean {np.nanmean(per_frame):.1f} mm, worst {per_frame[worst]:.1f} mm (frame {int(frames[worst])}), "
          f"frames > 100 mm: {int((per_frame > 100).sum())}")  # fmt: skip
    print("  per joint: " + ", ".join(f"{j} {e:.0f}" for j, e in zip(JOINT_NAMES, per_joint)))
    return {
        "mean_mm": float(np.nanmean(per_frame)),
        "worst_mm": float(per_frame[worst]),
        "worst_frame": int(frames[worst]),
        "frames_over_100mm": int((per_frame > 100).sum()),
        "per_frame_mm": [float(v) for v in per_frame],
        "per_joint_mm": {j: float(e) for j, e in zip(JOINT_NAMES, per_joint)},
    }


def write_clip(overlay: Path, clip: Path, scale: float = 1 / 3, strip_every: int = 20) -> None:
    """A small MP4 of the overlay PNGs (``scale`` of their size) and a PNG strip of every ``strip_every``-th."""
    import cv2

    pngs = sorted(overlay.glob("frame_*.png"))
    clip.parent.mkdir(parents=True, exist_ok=True)
    writer, strip = None, []
    for i, p in enumerate(pngs):
        im = cv2.imread(str(p))
        small = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if writer is None:
            size = (small.shape[1] // 2 * 2, small.shape[0] // 2 * 2)
            writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, size)
        writer.write(np.ascontiguousarray(small[: size[1], : size[0]]))
        if i % strip_every == 0:
            strip.append(cv2.resize(im, None, fx=scale / 1.5, fy=scale / 1.5, interpolation=cv2.INTER_AREA))
    if writer is not None:
        writer.release()
        cv2.imwrite(str(clip.with_suffix(".png")), np.hstack(strip))
        print(f"clip: {clip} ({clip.stat().st_size / 1e6:.1f} MB), strip {clip.with_suffix('.png')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the pose2sim_demo folder")
    ap.add_argument("--seq", type=Path, required=True, help="imported sequence folder (imported here if missing)")
    ap.add_argument("--out", type=Path, required=True, help="run folder (replaced)")
    ap.add_argument("--config", type=Path, help="apsojax YAML configuration for the track")
    ap.add_argument("--frames", default=None, help="START:STOP for apsojax track (default: all)")
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--label", default="", help="what this run changes (for the table)")
    ap.add_argument("--table", type=Path, help="markdown file to append a result row to")
    ap.add_argument("--eval-only", action="store_true", help="evaluate the run already in --out")
    ap.add_argument("--overlay", type=Path, help="also run `apsojax overlay` into this folder, and write --clip")
    ap.add_argument("--clip", type=Path, help="small overlay MP4 (1/3 size) and a PNG strip beside it (.png)")
    args = ap.parse_args(argv)

    if not (args.seq / "sequence.yaml").is_file():
        subprocess.run(
            ["apsojax", "import", "--videos", str(args.data / "videos"), "--calibration",
             str(args.data / "calibration" / "Calib_scene.toml"), "--scale", "0.5", "--out", str(args.seq)],
            check=True,
        )  # fmt: skip
    import yaml

    seq_cams = yaml.safe_load((args.seq / "sequence.yaml").read_text())["cameras"]
    truth, trc_truth, info = build_reference(args.data, seq_cams)
    if args.eval_only:
        # only scored: the sequence is left as imported, so a later `apsojax track SEQ` still starts by itself
        print(f"reference: triangulated keypoints ({info})")
    else:
        gt = args.seq / "ground_truth" / "joints.npy"
        gt.parent.mkdir(exist_ok=True)
        np.save(gt, np.nan_to_num(truth).astype(np.float32))  # (no NaN here on the demo: unknown_joints == 0)
        print(f"reference: {gt} ({info})")
        cmd = ["apsojax", "track", str(args.seq), "--out", str(args.out), "--overwrite", "--no-progress",
               "--trials", str(args.trials), "--seed", str(args.seed)]  # fmt: skip
        if args.config:
            cmd += ["--config", str(args.config)]
        if args.frames:
            cmd += ["--frames", args.frames]
        t0 = time.time()
        subprocess.run(cmd, check=True)
        print(f"tracked in {time.time() - t0:.0f} s: {' '.join(cmd)}")
    est = np.load(args.out / "joints.npy")  # (trials, frames, 15, 3)
    from apsojax.results import read_run

    frames = np.asarray(read_run(args.out).result.frames)
    results = {}
    for t in range(est.shape[0]):
        results[f"trial{t}"] = report(f"trial {t} vs re-triangulated", errors(est[t], truth[frames]), frames)
        results[f"trial{t}_trc"] = report(f"trial {t} vs TRC aligned", errors(est[t], trc_truth[frames]), frames)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    meta = {
        "machine": f"{platform.node()} {platform.machine()} ({platform.processor() or 'cpu'})",
        "commit": commit.stdout.strip(),
        "config": str(args.config) if args.config else "default",
        "label": args.label,
        "reference": info,
    }
    if args.overlay:
        subprocess.run(["apsojax", "overlay", str(args.out), "--sequence", str(args.seq), "--out", str(args.overlay),
                        "--overwrite"], check=True)  # fmt: skip
        if args.clip:
            write_clip(args.overlay, args.clip)
    (args.out / "pose2sim_demo.json").write_text(json.dumps({"meta": meta, **results}, indent=1))
    if args.table:
        new = not args.table.is_file()
        with args.table.open("a") as fh:
            if new:
                fh.write("| change | config | commit | trial | mean mm | worst mm | frames > 100 mm | "
                         "mean vs TRC mm | machine |\n|---|---|---|---|---|---|---|---|---|\n")  # fmt: skip
            for t in range(est.shape[0]):
                r, rt = results[f"trial{t}"], results[f"trial{t}_trc"]
                cells = [args.label, meta["config"], meta["commit"], t, f"{r['mean_mm']:.1f}", f"{r['worst_mm']:.1f}",
                         r["frames_over_100mm"], f"{rt['mean_mm']:.1f}", meta["machine"]]  # fmt: skip
                fh.write("| " + " | ".join(str(c) for c in cells) + " |\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
