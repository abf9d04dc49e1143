"""`python experiments/selfinit_track.py SEQ N`: self-init frame 0 of a sequence with ground truth (hidden from
the search), then HPSO-track N frames from it
and from the ground truth's IK (1 trial, seed 0); mean joint errors."""

import json
import sys
import time

import numpy as np

import apsojax as aj
from apsojax.body import Body, joint_positions

path, n = sys.argv[1], int(sys.argv[2])
seq = aj.load_sequence(path)
gt = np.asarray(seq.ground_truth)
t = time.time()
res = aj.initialise(seq, 0, progress=print)
J = np.asarray(joint_positions(Body.create(res.dims, up=seq.up), res.pose))
e = np.linalg.norm(J - gt[0], axis=1)
print(
    f"INIT {seq.name}: first-frame mean error {e.mean():.1f} mm, per joint {np.round(e).astype(int).tolist()}, "
    f"chosen {res.chosen}, fitness {res.fitness:.4f}, evaluations {res.evaluations}, {time.time() - t:.0f} s",
    flush=True,
)
print(json.dumps(res.info()), flush=True)

cfg = aj.TrackerConfig(method="hpso")
tr_self = aj.Tracker.for_sequence(seq, cfg, dims=res.dims, calibrate=False)
r_self = tr_self.run(seq, res.pose, trials=1, seed=0, stop=n + 1, progress=False)
tr_gt = aj.Tracker.for_sequence(seq, cfg)
r_gt = tr_gt.run(seq, trials=1, seed=0, stop=n + 1, progress=False)
es, eg = r_self.errors(gt[r_self.frames]), r_gt.errors(gt[r_gt.frames])
print(
    f"TRACK {seq.name}: frames 1..{n}: self-initialised {es.mean():.1f} mm (last frame {es[0, -1]:.1f}), "
    f"ground-truth-initialised {eg.mean():.1f} mm (last {eg[0, -1]:.1f}); per frame "
    f"self {np.round(es[0]).astype(int).tolist()} gt {np.round(eg[0]).astype(int).tolist()}",
    flush=True,
)
