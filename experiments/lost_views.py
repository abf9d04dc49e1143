"""Lost views (issue 11, item 4) on the bundled example: the same APSO run, unbroken and with views lost.

12 frames of the example (frame 0 the initial pose: IK of its ground truth), the tiny search of the tests
(4 particles, paper silhouette term, 100/100/32 samples), 3 trials, seed 0; the broken copy has cam2's image
deleted at frames 3, 5, 7, 9 and cam0's corrupted (a flipped IDAT byte) at frame 8, tracked with
``missing_views="skip"``. Prints the mean 15-joint error per run, per trial and per frame.

    python experiments/lost_views.py
"""

import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import yaml

from apsojax import EXAMPLE, load_sequence
from apsojax.body import BodyDims
from apsojax.config import load_config

N = 12
TINY = """\
tracker: {n_particles: 4}
fitness: {silhouette: paper, surface_points: 100, edge_points: 100, coverage_points: 32}
"""


def copy(dst: Path) -> Path:
    meta = yaml.safe_load((EXAMPLE / "sequence.yaml").read_text())
    meta["frames"] = N
    dst.mkdir(parents=True)
    (dst / "sequence.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    shutil.copy(EXAMPLE / "calibration.yaml", dst / "calibration.yaml")
    shutil.copytree(EXAMPLE / "backgrounds", dst / "backgrounds")
    for cam in meta["cameras"]:
        (dst / "images" / cam).mkdir(parents=True)
        for f in range(N):
            shutil.copy(EXAMPLE / "images" / cam / f"{f:06d}.png", dst / "images" / cam / f"{f:06d}.png")
    (dst / "ground_truth").mkdir()
    np.save(dst / "ground_truth" / "joints.npy", np.load(EXAMPLE / "ground_truth" / "joints.npy")[:N])
    return dst


def main() -> None:
    d = Path(tempfile.mkdtemp(prefix="lost_views_"))
    good, lost = copy(d / "good"), copy(d / "lost")
    for f in (3, 5, 7, 9):
        (lost / "images" / "cam2" / f"{f:06d}.png").unlink()
    p = lost / "images" / "cam0" / "000008.png"
    b = bytearray(p.read_bytes())
    b[b.index(b"IDAT") + 40] ^= 0xFF
    p.write_bytes(bytes(b))
    BodyDims.from_joints(np.load(EXAMPLE / "ground_truth" / "joints.npy")[0]).to_yaml(d / "body.yaml")
    (d / "c.yaml").write_text(TINY + "body: body.yaml\n")
    cfg = load_config(d / "c.yaml")
    sg, sl = load_sequence(good), load_sequence(lost)
    tr = cfg.tracker(sg)
    pose0 = tr.pose_from_ground_truth(sg, 0)
    ref = tr.run(sg, pose0, trials=3, seed=0, progress=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = tr.run(sl, pose0, trials=3, seed=0, progress=False, missing_views="skip")
    print(f"lost-view warnings: {len(caught)}")
    for name, r in (("unbroken", ref), ("lost views", res)):
        e = r.errors(sg.ground_truth[r.frames])
        print(
            f"{name}: error {e.mean():.1f} mm (per trial {np.round(e.mean(1), 1).tolist()}), worst frame "
            f"{e.max():.1f} mm; evaluations/frame {r.evaluations.mean():.0f}; frames with a skipped view "
            f"{int((~r.views[0]).any(1).sum())}"
        )
        print("  per frame (mean over trials):", np.round(e.mean(0), 1).tolist())
    shutil.rmtree(d)


if __name__ == "__main__":
    main()
