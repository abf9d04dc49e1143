"""Ablations of the Pose2Sim demo's tracking from one self-initialisation (session 7, issue #10).

    python experiments/pose2sim_ablate.py --seq SEQ --init RUN --out OUT [--set tracker.keypoint_trunk=false ...]

Tracks frames 1-99 of the imported demo (``apsojax import ... --scale 0.5``) from ``RUN``'s self-initialised
frame 0 (``RUN/initial_pose.npy``) with ``RUN``'s body (``RUN/body.yaml``) and the capture's keypoints
(``pose2d/``, as `apsojax track` uses them), so that only the tracking differs between rows (the README command
self-initialises in every run: the same code gives the same frame 0). Prints and writes ``OUT/ablate.json``:
mean, worst, frames > 100 mm, per-joint worst and mean against the re-triangulated reference
(`pose2sim_demo.build_reference`), and evaluations per frame.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))

from pose2sim_demo import DEFAULT_DATA, build_reference  # noqa: E402

from apsojax import load_sequence  # noqa: E402
from apsojax.body import BodyDims  # noqa: E402
from apsojax.config import load_config  # noqa: E402
from apsojax.initialise import sequence_keypoints  # noqa: E402
from apsojax.joints import JOINT_NAMES  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seq", type=Path, required=True)
    ap.add_argument("--init", type=Path, required=True, help="a run of `apsojax track SEQ` (self-initialised)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--set", action="append", default=[], help="config override KEY=YAML_VALUE (repeatable)")
    ap.add_argument("--stop", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    overrides = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.set)}
    cfg = load_config(None, overrides)
    seq = load_sequence(args.seq)
    pose0 = np.load(args.init / "initial_pose.npy")
    dims = BodyDims.from_yaml(args.init / "body.yaml")
    tracker = cfg.tracker(seq, frame=0, pose=pose0, dims=dims)
    if cfg.tracking.fitness.keypoint_weight > 0:
        tracker.keypoints = sequence_keypoints(seq, DEFAULT_DATA / "pose2d")
    res = tracker.run(seq, pose0, trials=1, seed=args.seed, stop=args.stop, progress=False)
    frames = np.asarray(res.frames)
    est = np.asarray(res.joints)[0]
    truth, _, _ = build_reference(DEFAULT_DATA, list(seq.camera_names))
    err = np.linalg.norm(est - truth[frames], axis=-1)
    per_frame = err.mean(1)
    out = {
        "overrides": overrides,
        "mean_mm": float(per_frame.mean()),
        "worst_mm": float(per_frame.max()),
        "worst_frame": int(frames[per_frame.argmax()]),
        "frames_over_100mm": int((per_frame > 100).sum()),
        "evaluations_per_frame": float(np.asarray(res.evaluations).mean()),
        "lost_frames": int(np.asarray(res.lost).sum()),
        "repeats_per_frame": float(np.asarray(res.repeats).sum(-1).mean()),
        "per_joint_worst_mm": {j: round(float(e)) for j, e in zip(JOINT_NAMES, err.max(0))},
        "per_joint_mean_mm": {j: round(float(e)) for j, e in zip(JOINT_NAMES, err.mean(0))},
        "per_frame_mm": [round(float(e), 1) for e in per_frame],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablate.json").write_text(json.dumps(out, indent=1))
    np.save(args.out / "joints.npy", np.asarray(res.joints))
    np.save(args.out / "poses.npy", np.asarray(res.poses))
    print(json.dumps({k: v for k, v in out.items() if k != "per_frame_mm"}))
    print("per frame: " + " ".join(f"{int(f)}:{e:.0f}" for f, e in zip(frames, per_frame)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
