"""The body's lengths fitted over a tracked window: what one frame cannot tell (issue #10, item 3).

A self-initialised body (`apsojax.initialise`) takes its lengths from the stature and average proportions,
fitted to one frame's silhouettes at fixed joint angles. One frame barely tells lengths apart: a torso 10%
short is made up for by the hips and shoulders placed a little differently, and a length changed at fixed
angles misplaces every limb below it, so that fit rarely moves (RESULTS §19: walk07's torso was 0.90 of the
truth's, and a fit over six tracked frames at their angles did not move at all). The lengths, not the first
pose, are what costs the tracked sequence its accuracy (walk07, HPSO over 20 frames: 28 mm with the estimated
lengths from the true first pose, 22 mm with the true lengths from the estimated first pose).

`fit_lengths_tracked` scores a body by **tracking a short window with it**: the tracker's own frame program
(HPSO, §5: the same full search in every frame whatever the body, where APSO's starting levels would follow
each candidate's own running statistics) over the first frames from the first pose, and the mean whole-body
fitness of the tracked frames is the body's score. The pose is thereby re-searched for every candidate body,
which a fit at fixed angles cannot do. The `LENGTH_GROUPS` factors are searched in steps of ±8% then ±4%
(within ``bounds``): by default every factor's ±step from the same body, each moved to the vertex of the parabola
through its three scores, all at once, and the best body scored kept (``search="parabolic"``); or one factor at a
time, the first better step kept (``"coordinate"``). Every candidate is tracked with the same key (common random
numbers: the differences between candidates are the bodies', not the swarms' draws), and the window's frames are
observed once for all of them (the observations do not depend on the body). A run of the window costs
``frames × trials`` tracked frames; the default search scores at most 31 bodies.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from .body import BodyDims
from .calibrate import LENGTH_GROUPS, keep_feet, with_lengths

__all__ = ["SEARCHES", "WindowFit", "fit_lengths_tracked"]

SEARCHES = ("parabolic", "coordinate")
"""The searches of the length factors `fit_lengths_tracked` offers (the first is the default)."""


class WindowFit(NamedTuple):
    """What `fit_lengths_tracked` found."""

    dims: BodyDims  # the lengths fitted (radii unchanged)
    pose: np.ndarray  # (31,) the first pose, its root moved so that the lower ankle stays where it was
    scales: dict[str, float]  # per group of LENGTH_GROUPS, against the given dims
    fitness_before: float  # mean whole-body fitness of the window tracked with the given dims
    fitness_after: float  # ... with the fitted ones
    bodies: int  # bodies scored (window runs)
    evaluations: int  # fitness evaluations of all those runs
    frames: int  # frames of the window (after the first)
    moves: tuple[tuple[str, float, float], ...]  # (group, factor, fitness) of each accepted move


def fit_lengths_tracked(
    seq,
    dims: BodyDims,
    pose,
    *,
    start: int = 0,
    frames: int = 10,
    trials: int = 2,
    steps: tuple[float, ...] = (0.08, 0.04),
    bounds: tuple[float, float] = (0.85, 1.2),
    groups: tuple[str, ...] | None = None,
    search: str = "parabolic",
    tracking=None,
    observe_config=None,
    seed: int = 0,
    progress=None,
) -> WindowFit:
    """Fit ``dims``' lengths by tracking frames ``start+1 .. start+frames`` of ``seq`` from ``pose`` (see the
    module docstring); ``tracking`` is the `TrackerConfig` whose fitness and hierarchy score (run as HPSO).

    ``search``: ``"coordinate"`` (each factor in turn, ±step, the first better kept) or ``"parabolic"`` (every
    factor's ±step from the same body, all moved to their parabolas' vertices at once, the best body scored
    kept). ``groups``: the `LENGTH_GROUPS` searched (default: all; the others keep their factor 1). Stops early with
    the given dims when the sequence has fewer than 2 frames after ``start``. ``progress``: a
    callable taking one line of text, or None.
    """
    from .driver import Tracker
    from .track import TrackerConfig

    say = progress or (lambda _msg: None)
    groups = tuple(LENGTH_GROUPS) if groups is None else tuple(groups)
    unknown = [g for g in groups if g not in LENGTH_GROUPS]
    if search not in SEARCHES:
        raise ValueError(f"fit_lengths_tracked: search must be one of {SEARCHES}, got {search!r}")
    if unknown:
        raise ValueError(f"fit_lengths_tracked: unknown length groups {unknown}; known: {list(LENGTH_GROUPS)}")
    tracking = TrackerConfig() if tracking is None else tracking
    tracking = dataclasses.replace(tracking, method="hpso")
    n = min(int(frames), seq.n_frames - 1 - start)
    pose = np.asarray(pose, np.float32)
    if n < 2 or not steps:
        return WindowFit(dims, pose, {g: 1.0 for g in LENGTH_GROUPS}, float("nan"), float("nan"), 0, 0, 0, ())
    counts = {"bodies": 0, "evaluations": 0}
    most = 1 + len(steps) * (2 * len(groups) + (search == "parabolic"))
    say(f"fitting the body's lengths by tracking frames {start + 1}-{start + n} with each candidate body "
        f"(at most {most} bodies, {trials} trials each)")  # fmt: skip

    seen: dict = {}  # (frame, missing_views) -> (observations, lost-view lines), shared by every candidate

    class SameFrames(Tracker):
        def observations(self, seq, frame, *, missing_views=None, lost=None):
            if (frame, missing_views) not in seen:
                lines: list[str] = []
                obs = super().observations(seq, frame, missing_views=missing_views, lost=lines)
                seen[frame, missing_views] = obs, tuple(lines)
            obs, lines = seen[frame, missing_views]
            if lost is not None:
                lost.extend(lines)
            return obs

    def score(d: BodyDims) -> float:
        tracker = SameFrames(seq.cameras, d, tracking, observe_config=observe_config, up=seq.up)
        r = tracker.run(seq, keep_feet(dims, d, pose, seq.up), trials=trials, seed=seed, start=start,
                        stop=start + n + 1, progress=False)  # fmt: skip
        counts["bodies"] += 1
        counts["evaluations"] += int(np.asarray(r.evaluations).sum())
        return float(np.mean(r.fitness))

    scales = {g: 1.0 for g in LENGTH_GROUPS}
    before = best = score(dims)
    moves = []
    clip = lambda v: float(np.clip(v, bounds[0], bounds[1]))  # noqa: E731
    for step in steps:
        if search == "coordinate":
            for g in groups:
                for sign in (1.0, -1.0):
                    s = clip(scales[g] + sign * step)
                    if s == scales[g]:
                        continue
                    f = score(with_lengths(dims, {**scales, g: s}))
                    if f < best:
                        best, scales[g] = f, s
                        moves.append((g, s, f))
                        break  # the other direction cannot be better as well (one optimum per factor)
            continue
        # "parabolic": every factor's ±step from the same point, a parabola through each factor's three scores,
        # all factors moved to their vertices at once (within ±step), and the best of every body scored kept
        tried = [(best, dict(scales), None)]
        delta = {}
        for g in groups:
            f_at = {}
            for sign in (1.0, -1.0):
                s = clip(scales[g] + sign * step)
                if s != scales[g]:
                    f_at[sign] = score(with_lengths(dims, {**scales, g: s}))
                    tried.append((f_at[sign], {**scales, g: s}, g))
            fp, fm = f_at.get(1.0, np.inf), f_at.get(-1.0, np.inf)
            curv = fp + fm - 2.0 * best
            if np.isfinite(curv) and curv > 0:
                delta[g] = float(np.clip(step * (fm - fp) / (2.0 * curv), -step, step))
            else:
                delta[g] = step if fp < min(best, fm) else (-step if fm < best else 0.0)
        joint = {g: clip(scales[g] + delta.get(g, 0.0)) for g in scales}
        if sum(joint[g] != scales[g] for g in groups) > 1:
            tried.append((score(with_lengths(dims, joint)), joint, "all"))
        f, sc, g = min(tried, key=lambda t: t[0])
        if g is not None:
            best, scales = f, sc
            moves.append((g, sc[g] if g != "all" else float("nan"), f))
    fitted = with_lengths(dims, scales)
    said = ", ".join(f"{g} {s:.2f}" for g, s in scales.items() if s != 1.0) or "none moved"
    say(
        f"lengths over {n} tracked frames ({counts['bodies']} bodies, {trials} trials each): {said}; "
        f"window fitness {before:.4f} -> {best:.4f}"
    )
    return WindowFit(
        fitted, keep_feet(dims, fitted, pose, seq.up), scales, before, best, counts["bodies"],
        counts["evaluations"], n, tuple(moves),
    )  # fmt: skip
