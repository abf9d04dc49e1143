"""Self-initialisation against the ground truth on rendered sequences (issue #10 item 3).

    python experiments/selfinit_eval.py gt   SEQ [SEQ ...]   # HPSO from frame 0's ground truth (the reference)
    python experiments/selfinit_eval.py self SEQ [SEQ ...]   # aj.initialise(seq) (ground truth hidden), then HPSO
    INIT_SEED=1 python experiments/selfinit_eval.py self ...  # the self-initialisation's seed (default 0)
    INIT_CONFIG='{"window": 0}' python experiments/selfinit_eval.py self ...  # other InitConfig fields (JSON)

For each sequence one `RESULT {json}` line: the self-initialised frame 0's mean and per-joint errors (mm), the
chosen hypothesis, the length factors, and HPSO's mean error over frames 1..20 (1 trial, seed 0) with the found
body and pose; `gt` tracks the same frames from the ground truth's IK with the body `Tracker.for_sequence`
estimates. The sequences used in experiments/RESULTS.md §11 are the bundled example and renders of
experiments/robustness.py's SEQUENCES (`--data`: their cached renders, copied). Uses the command line's
compilation cache (`APSOJAX_XLA_CACHE`).
"""

import json
import os
import sys
import time

import numpy as np

import apsojax as aj
from apsojax.body import Body, joint_positions
from apsojax.cli import enable_compilation_cache

N_FRAMES = 20

enable_compilation_cache()
mode, paths = sys.argv[1], sys.argv[2:]
if mode not in ("gt", "self") or not paths:
    sys.exit(__doc__)
for path in paths:
    seq = aj.load_sequence(path)
    gt = np.asarray(seq.ground_truth)
    name = path.rstrip("/").split("/")[-1].split("_f")[0]
    cfg = aj.TrackerConfig(method="hpso")
    t = time.time()
    if mode == "gt":
        tr = aj.Tracker.for_sequence(seq, cfg)
        r = tr.run(seq, trials=1, seed=0, stop=N_FRAMES + 1, progress=False)
        e = r.errors(gt[r.frames])
        out = dict(seq=name, mode="gt")
    else:
        extra = json.loads(os.environ.get("INIT_CONFIG", "{}"))
        extra = {k: tuple(v) if isinstance(v, list) else v for k, v in extra.items()}
        init_cfg = aj.InitConfig(seed=int(os.environ.get("INIT_SEED", "0")), **extra)
        res = aj.initialise(seq, 0, config=init_cfg, progress=print)
        J = np.asarray(joint_positions(Body.create(res.dims, up=seq.up), res.pose))
        e0 = np.linalg.norm(J - gt[0], axis=1)
        out = dict(seq=name, mode="self", init_mean=float(e0.mean()), init_joints=np.round(e0).astype(int).tolist())
        out.update(config=extra, chosen=res.chosen, evaluations=res.evaluations, init_s=round(time.time() - t))
        out["info"] = res.info()
        tr = aj.Tracker.for_sequence(seq, cfg, dims=res.dims, calibrate=False)
        r = tr.run(seq, res.pose, trials=1, seed=0, stop=N_FRAMES + 1, progress=False)
        e = r.errors(gt[r.frames])
    out.update(track_mean=float(e.mean()), last=float(e[0, -1]), per_frame=np.round(e[0]).astype(int).tolist())
    out["s"] = round(time.time() - t)
    print("RESULT", json.dumps(out), flush=True)
