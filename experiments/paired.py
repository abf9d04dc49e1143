"""Two kept robustness-suite results side by side, paired by sequence: A − B per sequence and over the suite.

`experiments/robustness.py` keys every kept result by its commit, so its report compares variants run at one
commit. This script compares any two kept results, e.g. a variant screened at one commit against the default
run at another (where the tracking code between them is unchanged, say so beside the table):

    python experiments/paired.py --data /work/cache/robustness_data --a apso_body18 --b apso --b-commit 03e61e0

A and B name a variant (the kept file's ``<variant>_<key>.json`` stem without the key); ``--a-commit`` /
``--b-commit`` pick among several kept runs of one variant (a commit prefix; without one, the newest file).
Differences are of per-trial mean errors (percentile bootstrap, trials resampled within each sequence, as
`robustness.differences` does); evaluations as A's per-frame mean over B's.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from robustness import LOST_MM, _per_trial, suite_difference  # noqa: E402

from apsojax.results import bootstrap_difference  # noqa: E402


def _find(folder: Path, variant: str, commit: str | None) -> dict | None:
    """The kept result of ``variant`` in a sequence's results folder (the newest, or the one at ``commit``)."""
    hits = []
    for f in folder.glob(f"{variant}_*.json"):
        if f.stem.rsplit("_", 1)[0] != variant:  # apso_* also matches apso_body_*
            continue
        r = json.loads(f.read_text())
        if "summary" not in r or (commit and not str(r.get("commit", "")).startswith(commit)):
            continue
        hits.append((f.stat().st_mtime, r))
    return max(hits, key=lambda h: h[0])[1] if hits else None


def _lost(r: dict) -> int:
    return int(r.get("lost_frames", sum(int(np.sum(np.asarray(e) > LOST_MM)) for e in r["errors_mm"])))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="robustness.py's --data (its results/ folder)")
    p.add_argument("--a", required=True)
    p.add_argument("--b", required=True)
    p.add_argument("--a-commit")
    p.add_argument("--b-commit")
    p.add_argument("--bootstrap", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows, pairs, ratios = [], [], []
    for folder in sorted((args.data / "results").iterdir()):
        a, b = _find(folder, args.a, args.a_commit), _find(folder, args.b, args.b_commit)
        if a is None or b is None:
            continue
        xa, xb = np.asarray(_per_trial(a, "error")), np.asarray(_per_trial(b, "error"))
        d, lo, hi = bootstrap_difference(xa, xb, args.bootstrap, rng)
        ea, eb = a["summary"]["evaluations_per_frame"], b["summary"]["evaluations_per_frame"]
        ratios.append(ea / eb)
        pairs.append((xa, xb))
        name = re.sub(r"_f\d+_n\d+_[0-9a-f]+$", "", folder.name)  # robustness.py's <name>_f<first>_n<n>_<key>
        rows.append(
            f"| {name} | {xa.mean():.1f} | {xb.mean():.1f} | {d:+.1f} [{lo:+.1f}, {hi:+.1f}] | "
            f"{_lost(a)} / {_lost(b)} | {ea:.0f} / {eb:.0f} ({ea / eb:.3f}) | {a['commit'][:7]} / {b['commit'][:7]} |"
        )
    if not rows:
        print(f"no sequence has kept results of both {args.a} and {args.b}", file=sys.stderr)
        return 1
    d, lo, hi = suite_difference(pairs, args.bootstrap, rng)
    better = sum(xa.mean() < xb.mean() for xa, xb in pairs)
    print(f"| sequence | {args.a} mm | {args.b} mm | A − B mm [95% CI] | lost A / B | evaluations A / B | commits |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(
        f"| **suite ({len(pairs)})** | {np.mean([x.mean() for x, _ in pairs]):.1f} | "
        f"{np.mean([x.mean() for _, x in pairs]):.1f} | **{d:+.1f} [{lo:+.1f}, {hi:+.1f}]**, A better on "
        f"{better} of {len(pairs)} | | mean ratio {np.mean(ratios):.3f} | |"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
