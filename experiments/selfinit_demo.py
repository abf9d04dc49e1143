"""Self-initialisation of the Pose2Sim demo's frame 0 against its reference TRC (first row = video frame 0).

`python experiments/selfinit_demo.py SEQ [KEYPOINTS_DIR]` with SEQ from `apsojax import` (README, Real captures).
The TRC is Y up, the calibration's world Z up: world = (z, x, y), a cyclic permutation (checked: the pelvis
lands on the hull). Head is the TRC's top of head."""

import json
import sys

import numpy as np

import apsojax as aj
from apsojax.body import Body, joint_positions


def read_trc(path):
    lines = open(path).read().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    data = np.array([[float(v) for v in r.split("\t")[2 : 2 + 3 * len(names)]] for r in lines[5:] if r.strip()])
    return names, data.reshape(len(data), len(names), 3)


names, X = read_trc("/work/shared/data/pose2sim_demo/reference/S00_P00_T01_BalancingTrial_0-100.trc")
P = {n: X[0, i] * 1000.0 for i, n in enumerate(names)}
# TRC is Y up; the calibration world (Calib_scene.toml) is Z up: world = (z, x, y)
ref = {k: np.array([v[2], v[0], v[1]]) for k, v in P.items()}
J = {
    "pelvis": 0.5 * (ref["LHip"] + ref["RHip"]),
    "thorax": ref["Neck"],
    "head": ref["Head"],
    "lshoulder": ref["LShoulder"],
    "lelbow": ref["LElbow"],
    "lwrist": ref["LWrist"],
    "rshoulder": ref["RShoulder"],
    "relbow": ref["RElbow"],
    "rwrist": ref["RWrist"],
    "lhip": ref["LHip"],
    "lknee": ref["LKnee"],
    "lankle": ref["LAnkle"],
    "rhip": ref["RHip"],
    "rknee": ref["RKnee"],
    "rankle": ref["RAnkle"],
}
gt = np.stack([J[n] for n in aj.JOINT_NAMES])
seq = aj.load_sequence(sys.argv[1] if len(sys.argv) > 1 else "SEQ")
print("seq up", seq.up)
kp = sys.argv[2] if len(sys.argv) > 2 else None
res = aj.initialise(seq, 0, progress=print, keypoints=kp)
Jm = np.asarray(joint_positions(Body.create(res.dims, up=seq.up), res.pose))
e = np.linalg.norm(Jm - gt, axis=1)
print(
    "reference pelvis",
    gt[0],
    "hull root",
    res.hull.root,
    "ref height (head top - min ankle along up)",
    gt[2] @ seq.up - min(gt[11] @ seq.up, gt[14] @ seq.up),
)
print("chosen", res.chosen, "fitness", res.fitness, "evals", res.evaluations)
print("mean err vs reference", e.mean(), "without head", np.delete(e, 2).mean(), "per joint", np.round(e).astype(int))
print(json.dumps(res.info()))
np.save(sys.argv[1] + "_initial_pose.npy", res.pose)
res.dims.to_yaml(sys.argv[1] + "_body.yaml")
