"""APSO's adaptive starting inertia (Ivekovic et al. 2010, §6, Fig. 2) and its thresholds (§6.2).

Per hierarchical step s, the starting inertia of the next frame is chosen from the quality q of this frame's
estimate: q ≥ τ1 → w0, τ0 ≤ q < τ1 → w1, q < τ0 → w2 (w0 < w1 < w2). Within a frame, while q < τ1 and the
inertia used was not w2, the step is searched again from the next higher inertia. The state is an inertia
*level* 0/1/2 per step, so the machine is a few integer `jnp.where`s that `lax` control flow can carry.

Here: the state machine (`next_level`, `should_repeat`), the repeat loop (`search_with_repeats`), the two
threshold rules and the running statistics the online rule (and the tracker's lost-track test) keeps.

**Two rules for τ0/τ1.**

- ``"fixed"`` (§6.2, the paper's): per step, the range [min, max] of the qualities at a sequence's ground-truth
  poses split into three equal bands (`Thresholds`: derive from qualities, save, load; `derive_thresholds`
  via `step_qualities`; the bundled ones from the example walk). These are *absolute* quality levels, and the
  paper itself calls them "by no means the final solution" (§6.2): the quality a good estimate reaches shifts
  with the clutter, the body model, the rig and the motion, so thresholds from one walk fire (or fail to) for
  the wrong reasons on another sequence (issue 9: 1.04–1.37× HPSO's evaluations, the punch in clutter lost).
- ``"online"`` (the default; ours): per step, τ1 = m − k1·d and τ0 = m − k0·d, with m and d a running mean and
  mean absolute deviation of *this run's own* final qualities of that step (`RunningStats`,
  `running_update`, `online_thresholds`). A quality typical of the run is "good" (next frame at w0, §6.1's
  small search region); one clearly below what this run usually reaches is "average" or "bad" and is
  searched again (§6.1's repeats). Nothing needs ground truth or calibration, and a constant offset or scale of
  the quality (another clutter, body or rig) moves m and d with it, so the decisions transfer.

# NOTE: the statistics are exponentially weighted (weight `rate` on each new frame, ~1/rate frames of
# memory), and a new quality enters them clipped to m ± clip·d (a Huber-style update), so one lost frame moves
# them by at most rate·clip·d while a lasting change of the quality level is followed within ~1/rate frames.
# d has a floor (`floor`) so that a very steady stream does not turn float noise into repeats. The first
# frame has no statistics: τ0 = τ1 = −inf (no repeat, the next frame at w0, as APSO starts); its qualities
# seed m, with d at its prior (`prior`).

# NOTE (issue 9, fast11): k1 = 4, k0 = 6 (were 2 and 4). Counted per cause on 9 sequences (30 frames, 2 trials):
# with k1 = 2 the repeats were the largest extra over the all-w0 floor (4081 evaluations a frame): 600-1700 a
# frame, against 110 for the first frame at w2, 120-600 for the start levels and 0-1040 for the recovery passes.
# k1 = 4 cut APSO to 0.57-0.76x HPSO's evaluations there (0.79x -> 0.62x, mean of the per-sequence ratios, 4
# trials) with the error against HPSO over the nine not worse (-4.4 mm, CI [-8.8, +0.1]); but worse than k1 = 2 on
# punch_late (+9 mm) and punch_fast_high (+6 mm) (experiments/RESULTS.md §9.4). Qualities 4 deviations below the
# run's own are still repeated; with k1 = 4 most frames search every step once at w0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import yaml
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

W0, W1, W2 = 0.5, 1.2, 2.0  # the paper's starting inertia values (§7)
TOP_LEVEL = 2


def next_level(quality: Float[Array, "..."], tau0, tau1) -> Int[Array, "..."]:
    """Fig. 2: the inertia level (0, 1, 2 → w0, w1, w2) the next frame starts this step with."""
    return jnp.where(quality >= tau1, 0, jnp.where(quality >= tau0, 1, 2)).astype(jnp.int32)


def should_repeat(quality, tau1, level, top=TOP_LEVEL) -> Bool[Array, "..."]:
    """§6.1: search the step again, one level up, if the estimate is not good and the top level (``top``: §6.1's
    w2, or the tracker's escape level above it) is unused."""
    return (quality < tau1) & (level < top)


class ThresholdError(ValueError):
    """A thresholds file is missing or malformed."""


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """τ0 and τ1 per hierarchical step (quality scale: 2 − fitness, bigger is better)."""

    tau0: tuple[float, ...]
    tau1: tuple[float, ...]
    steps: tuple[str, ...] = ()
    source: str = ""

    def __post_init__(self):
        if len(self.tau0) != len(self.tau1) or not self.tau0:
            raise ThresholdError(f"tau0 and tau1 need one value per step, got {len(self.tau0)} and {len(self.tau1)}")
        with np.errstate(over="ignore"):
            finite = all(np.isfinite(np.float32(x)) for x in (*self.tau0, *self.tau1))
        if not finite:
            raise ThresholdError("thresholds must be finite numbers (within float32)")
        if any(a > b for a, b in zip(self.tau0, self.tau1)):
            raise ThresholdError("every tau0 must be <= its tau1")
        if self.steps and len(self.steps) != len(self.tau0):
            raise ThresholdError(f"{len(self.steps)} step names for {len(self.tau0)} thresholds")

    @classmethod
    def from_qualities(cls, qualities, steps=(), source="") -> "Thresholds":
        """§6.2: per step, split [min, max] of the ground-truth qualities (frames, steps) into three equal
        bands; τ0 and τ1 are the middle band's bounds."""
        q = np.asarray(qualities, dtype=np.float64)
        if q.ndim != 2 or q.shape[0] < 1 or not np.all(np.isfinite(q)):
            raise ThresholdError(f"qualities must be a finite (frames, steps) array, got shape {q.shape}")
        lo, hi = q.min(0), q.max(0)
        band = (hi - lo) / 3.0
        return cls(tuple(map(float, lo + band)), tuple(map(float, lo + 2 * band)), tuple(steps), source)

    def arrays(self) -> tuple[Float[Array, " steps"], Float[Array, " steps"]]:
        return jnp.asarray(self.tau0, jnp.float32), jnp.asarray(self.tau1, jnp.float32)

    def to_yaml(self, path: str | Path) -> None:
        data = {"source": self.source, "steps": list(self.steps), "tau0": list(self.tau0), "tau1": list(self.tau1)}
        Path(path).write_text(yaml.safe_dump(data, sort_keys=False))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Thresholds":
        from .yamlio import load_yaml

        path = Path(path)
        data = load_yaml(path, ThresholdError, "thresholds file")
        if not isinstance(data, dict) or "tau0" not in data or "tau1" not in data:
            raise ThresholdError(f"{path}: expected a mapping with 'tau0' and 'tau1' lists")
        try:
            return cls(
                tuple(float(x) for x in data["tau0"]),
                tuple(float(x) for x in data["tau1"]),
                tuple(data.get("steps") or ()),
                str(data.get("source") or ""),
            )
        except (TypeError, ValueError) as e:
            raise ThresholdError(f"{path}: {e}") from e


CONFIGS = Path(__file__).parent / "configs"


def default_thresholds(silhouette: str = "symmetric", scoring: str = "placed") -> Thresholds:
    """Thresholds derived (§6.2) from the bundled example walk's ground truth, for the fitness configuration
    they will be compared with (quality depends on the silhouette term and on which segments a step scores)."""
    path = CONFIGS / f"thresholds_example_walk_{silhouette}_{scoring}.yaml"
    if not path.is_file():
        raise ThresholdError(
            f"{path}: no bundled thresholds for silhouette={silhouette!r}, scoring={scoring!r}; "
            "derive them with `apsojax thresholds SEQ` and pass them explicitly"
        )
    return Thresholds.from_yaml(path)


# ----------------------------------------------------------------------------------- the online rule


class OnlineParams(eqx.Module):
    """Coefficients of the running statistics and of the online rule (arrays: no recompilation)."""

    rate: Float[Array, ""]  # weight of a new frame in the running statistics
    k1: Float[Array, ""]  # τ1 = mean − k1 × deviation
    k0: Float[Array, ""]  # τ0 = mean − k0 × deviation (k0 ≥ k1)
    floor: Float[Array, ""]  # least deviation (quality units)
    prior: Float[Array, ""]  # deviation before any frame has been seen
    clip: Float[Array, ""]  # a new value enters the statistics clipped to mean ± clip × deviation

    @classmethod
    def create(cls, rate=0.2, k1=4.0, k0=6.0, floor=0.002, prior=0.01, clip=3.0) -> "OnlineParams":
        if not (0 < rate <= 1 and 0 <= k1 <= k0 and floor > 0 and prior > 0 and clip > 0):
            raise ValueError(
                f"online rule: need 0 < rate <= 1, 0 <= k1 <= k0, floor, prior and clip > 0; got rate={rate}, "
                f"k1={k1}, k0={k0}, floor={floor}, prior={prior}, clip={clip}"
            )
        f = jnp.float32
        return cls(f(rate), f(k1), f(k0), f(floor), f(prior), f(clip))


class RunningStats(NamedTuple):
    """An exponentially weighted mean and mean absolute deviation (any shape, e.g. one per step)."""

    mean: Float[Array, "..."]
    dev: Float[Array, "..."]


def running_update(stats: RunningStats, x, seen, p: OnlineParams) -> RunningStats:
    """Fold one frame's values ``x`` in; ``seen`` False (no frame yet) seeds the mean with ``x`` and the deviation
    with the prior (the statistics before are unused)."""
    d = jnp.maximum(stats.dev, p.floor)
    xc = jnp.clip(x, stats.mean - p.clip * d, stats.mean + p.clip * d)
    mean = stats.mean + p.rate * (xc - stats.mean)
    dev = stats.dev + p.rate * (jnp.abs(xc - stats.mean) - stats.dev)
    x = jnp.asarray(x, jnp.float32)
    return RunningStats(jnp.where(seen, mean, x), jnp.where(seen, dev, p.prior))


def online_thresholds(stats: RunningStats, seen, p: OnlineParams) -> tuple[Array, Array]:
    """The online rule's (τ0, τ1) from a step's running statistics of its own final qualities; −inf before
    any frame was seen (no repeat, next frame at w0)."""
    d = jnp.maximum(stats.dev, p.floor)
    ninf = jnp.float32(-jnp.inf)
    return jnp.where(seen, stats.mean - p.k0 * d, ninf), jnp.where(seen, stats.mean - p.k1 * d, ninf)


# ------------------------------------------------------------------------------------------ the repeat loop


class Search(NamedTuple):
    """What one PSO search of a step returns (see `search_with_repeats`)."""

    x: Float[Array, " dims"]  # the best position
    f: Float[Array, ""]  # its fitness
    evaluations: Int[Array, ""]
    result: Int[Array, ""]  # apsojax.pso.RESULTS code


class _Repeats(NamedTuple):
    best: Search
    level: Int[Array, ""]  # the inertia level of the latest search
    repeats: Int[Array, ""]


def search_with_repeats(
    search: Callable[[Int[Array, ""], Float[Array, " dims"], PRNGKeyArray], Search],
    centre: Float[Array, " dims"],
    level: Int[Array, ""],
    tau1: Float[Array, ""],
    key: PRNGKeyArray,
    quality: Callable[[Array], Array] = lambda f: 2.0 - f,
    top=TOP_LEVEL,
) -> tuple[Search, Int[Array, ""]]:
    """§6.1, Fig. 2: one step's search at inertia ``level``, repeated one level up while the estimate's quality
    is below τ1 and the top level is unused. Returns the best search (evaluations summed over every repeat,
    the worst result code kept) and the number of repeats.

    ``search(level, centre, key)`` runs one search; ``quality`` maps a fitness to the quality the thresholds
    are on (default: §4.3's 2 − fitness); ``top``: the highest level a repeat may reach (§6.1: w2's level 2;
    the tracker's escape search is a level 3, see `apsojax.track`). Pure ``lax`` control flow: jit, vmap, scan it.

    # NOTE: the paper does not say where a repeat starts; it restarts around the best estimate so far (the
    # search region grows with the inertia), and the best over all repeats is kept.
    """
    # NOTE (compile time): the first search is the loop's first trip, so `search` (a whole PSO with its fitness)
    # is traced once, not twice; the trips are the same searches as "search, then repeat while not good".
    level = jnp.asarray(level, jnp.int32)
    none = Search(jnp.asarray(centre), jnp.asarray(jnp.inf, jnp.float32), jnp.int32(0), jnp.int32(0))

    def cond(c: _Repeats):
        return (c.repeats < 0) | should_repeat(quality(c.best.f), tau1, c.level, top)

    def body(c: _Repeats):
        started = c.repeats >= 0
        lv = jnp.where(started, c.level + 1, c.level)
        new = search(lv, jnp.where(started, c.best.x, centre), jax.random.fold_in(key, c.repeats + 1))
        better = ~started | (new.f < c.best.f)
        best = Search(
            jnp.where(better, new.x, c.best.x),
            jnp.where(better, new.f, c.best.f).astype(c.best.f.dtype),
            c.best.evaluations + new.evaluations,
            jnp.maximum(c.best.result, new.result),
        )
        return _Repeats(best, lv, c.repeats + 1)

    # repeats = -1: the first search has not run yet (its key is fold_in(key, 0), a repeat r's fold_in(key, r))
    out = jax.lax.while_loop(cond, body, _Repeats(none, level, jnp.int32(-1)))
    return out.best, out.repeats


# ---------------------------------------------------------------------------- §6.2: thresholds from truth


def step_qualities(problem, config, pose, previous=None) -> Float[Array, " steps"]:
    """Each hierarchical step's quality at a (e.g. ground-truth) pose, scored as the tracker scores it.

    The tracker scores step s with the DOFs of steps 1..s placed in this frame and the others still at the
    previous frame's estimate (they also decide which image silhouette counts as already covered). With
    ``previous`` (the previous frame's pose) that state is reproduced: the DOFs of the later steps are taken
    from ``previous``. Without it every DOF is at ``pose``. ``problem`` is an :class:`apsojax.track.Problem`,
    ``config`` its `FitnessConfig`.
    """
    from .fitness import coverage, fitness_one

    h = problem.hierarchy
    pose = jnp.asarray(pose, jnp.float32)
    previous = pose if previous is None else jnp.asarray(previous, jnp.float32)
    n_dof = pose.shape[-1]
    # the step at which each DOF is placed (DOFs no step searches stay at `previous`)
    placed_at = (
        jnp.full(n_dof, h.n_steps, jnp.int32)
        .at[h.dof_index]
        .min(jnp.where(h.dof_valid, jnp.arange(h.n_steps)[:, None], h.n_steps).astype(jnp.int32))
    )
    m, cams, obs = problem.model, problem.cameras, problem.observations

    def one(s, w):
        p = jnp.where(placed_at <= s, pose, previous)
        cov = coverage(m, cams, obs, p, w <= 0) if config.silhouette == "symmetric" else None
        return 2.0 - fitness_one(m, cams, obs, p, w, config, cov)

    return jax.vmap(one)(jnp.arange(h.n_steps), h.seg_weights)


_step_qualities = eqx.filter_jit(step_qualities)


def derive_thresholds(tracker, seq, *, frames=None, progress: bool = True) -> Thresholds:
    """§6.2: τ0, τ1 per step of ``tracker``'s hierarchy from the qualities at ``seq``'s ground-truth poses (IK
    of each frame's joints)."""
    from tqdm.auto import tqdm

    from .ik import fit_pose

    if seq.ground_truth is None:
        raise ValueError(f"{seq.path}: thresholds need ground truth (ground_truth/joints.npy)")
    frames = range(seq.n_frames) if frames is None else frames
    # NOTE: each frame's steps are scored with the later steps' DOFs at the previous frame's ground truth,
    # the state the tracker scores them in when it tracks perfectly (see step_qualities); the first frame
    # has no previous frame and uses its own pose throughout.
    q, guess = [], None
    fc = tracker.config.fitness
    for f in tqdm(frames, desc="thresholds", disable=not progress, unit="frame"):
        fit = fit_pose(
            tracker.body, np.asarray(seq.ground_truth[f]), guess=guess, n_starts=1 if guess is not None else 8
        )
        previous = fit.pose if guess is None else guess
        guess = fit.pose
        q.append(np.asarray(_step_qualities(tracker.problem(tracker.observations(seq, f)), fc, fit.pose, previous)))
    h = tracker.hierarchy
    return Thresholds.from_qualities(
        np.stack(q),
        h.names,
        source=f"{seq.name}: {len(q)} ground-truth frames; silhouette={fc.silhouette}, scoring={h.scoring}",
    )
