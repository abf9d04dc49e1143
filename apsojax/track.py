"""One frame of PSO / HPSO / APSO as one XLA program (Ivekovic et al. 2010, §5–§6).

A frame is a ``lax.scan`` over the hierarchy's steps (Table 2, or any `Hierarchy`); each step runs the
inertia-weight PSO (`apsojax.pso`, a ``lax.while_loop``) on its DOFs with all others fixed; APSO wraps each
step's search in the repeat loop of `apsojax.adaptive.search_with_repeats` (§6.1). Everything that varies
between frames or trials (poses, inertia levels, keys, observation maps) is an array, so the program compiles
once per configuration. The driver that runs it over a sequence is `apsojax.driver`.

# NOTE: choices the paper leaves open, and what we chose:
# * Swarm initialisation (§3 "random positions and velocities"): uniform in a box around the swarm centre
#   (last frame's estimate, or its constant-velocity prediction) of half-width ``half_range × A / 2``, so the
#   region grows with the starting inertia A: HPSO's A = 2 uses the full box, APSO's w0 = 0.5 a quarter of it
#   (§6: "the search region in the next frame is kept small / expanded"). Particle 0 sits on the centre, so
#   a step never ends worse than where it started.
# * Search bounds (§3/§5 search "the whole range"): the joint limits narrowed to `bound_factor` (default 2)
#   boxes around the centre, so bounds too grow with the inertia. Measured on the example walk, 20 HPSO
#   trials: with the limits alone 1 trial flipped the right arm overhead (α⁷ −91°, β⁷ −139° in one frame,
#   a spurious optimum the A = 2 swarm flies to) and lost the body (190 mm), another reached 75 mm; with
#   `bound_factor = 2` all 20 stayed under 28 mm. `bound_factor = inf` gives the paper's behaviour.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from . import adaptive, pso
from .body import N_DOF, joint_positions
from .cameras import Cameras
from .fitness import (
    FitnessConfig,
    Model,
    Observations,
    coverage,
    fixed_part,
    partial_swarm_fitness,
    swarm_fitness,
    view_weights,
)
from .hierarchy import Hierarchy, flat_hierarchy, hpso_hierarchy, scatter_dofs

__all__ = [
    "TrackerConfig",
    "TrackerParams",
    "TrackState",
    "FrameRecord",
    "Problem",
    "check_pose",
    "init_state",
    "track_frame",
]


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Static choices (changing one recompiles).

    **Arguments:**
    - `method`: ``"apso"`` (adaptive, §6), ``"hpso"`` (Table 2 with A = 2, §5), ``"pso"`` (flat 31-D baseline)
      or ``"apf"`` (annealed particle filter baseline, `apsojax.apf`).
    - `n_particles`: swarm size (paper: 10). The flat baseline uses `flat_particles` instead.
    - `scoring`: which segments a step scores, ``"placed"`` or ``"whole"`` (the paper's); see `hierarchy`.
    - `predict`: swarm centre ``"none"`` (last estimate) or ``"velocity"`` (constant-velocity prediction).
    - `fitness`: the kernel's `FitnessConfig`.
    - `max_iterations`: static cap on PSO moves per search (the schedule stops at 60 for A = 2); a search it
      cuts short is recorded (`FrameRecord.result`).
    - `partial`: evaluate per particle only the segments a step moves (the rest of the scored body is a
      constant for the step, evaluated once at its start; same values up to float rounding). 2d sampler and
      hierarchies of more than one step only; otherwise every scored segment is evaluated.
    - `apf_layers`, `apf_particles`: the APF's annealing layers and particles per layer (10 × 732: HPSO's
      evaluations per frame); `apf_estimate`: its estimate, ``"mean"`` (weighted, Balan et al.) or ``"best"``;
      `apf_noise`: its diffusion, ``"schedule"`` (σ₀ α^{m/2}) or ``"particles"`` (α × the particles' covariance).
    """

    method: Literal["apso", "hpso", "pso", "apf"] = "apso"
    n_particles: int = dataclasses.field(default=10, metadata={"ge": 2, "le": 100_000})
    # 120: HPSO's 7320 evaluations a frame
    flat_particles: int = dataclasses.field(default=120, metadata={"ge": 2, "le": 100_000})
    scoring: Literal["placed", "whole"] = "placed"
    predict: Literal["none", "velocity"] = "none"
    fitness: FitnessConfig = FitnessConfig()
    max_iterations: int = dataclasses.field(default=200, metadata={"ge": 1, "le": 100_000})
    partial: bool = True
    apf_layers: int = dataclasses.field(default=10, metadata={"ge": 1, "le": 1000})
    apf_particles: int = dataclasses.field(default=732, metadata={"ge": 2, "le": 1_000_000})
    apf_estimate: Literal["mean", "best"] = "mean"
    apf_noise: Literal["schedule", "particles"] = "particles"

    def __post_init__(self):
        if self.method not in ("apso", "hpso", "pso", "apf"):
            raise ValueError(f"unknown method {self.method!r}: choose apso, hpso, pso or apf")
        if self.scoring not in ("placed", "whole"):
            raise ValueError(f"scoring must be 'placed' or 'whole', got {self.scoring!r}")
        if self.predict not in ("none", "velocity"):
            raise ValueError(f"predict must be 'none' or 'velocity', got {self.predict!r}")
        if self.n_particles < 2 or self.flat_particles < 2:
            raise ValueError("a swarm needs at least 2 particles")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if self.apf_layers < 1 or self.apf_particles < 2:
            raise ValueError(
                f"APF needs apf_layers >= 1 and apf_particles >= 2, got {self.apf_layers}, {self.apf_particles}"
            )
        if self.apf_estimate not in ("mean", "best") or self.apf_noise not in ("schedule", "particles"):
            raise ValueError(
                f"apf_estimate must be mean or best and apf_noise schedule or particles, got "
                f"{self.apf_estimate!r}, {self.apf_noise!r}"
            )

    @property
    def particles(self) -> int:
        return self.flat_particles if self.method == "pso" else self.n_particles

    def hierarchy(self) -> Hierarchy:
        """The default hierarchy of this method: Table 2 with this scoring, or the flat 31-D step."""
        return flat_hierarchy() if self.method == "pso" else hpso_hierarchy(self.scoring)


class TrackerParams(eqx.Module):
    """Coefficients (arrays: changing or vmapping them does not recompile)."""

    levels: Float[Array, " 3"]  # APSO starting inertias w0, w1, w2
    hpso_inertia: Float[Array, ""]  # HPSO / flat PSO starting inertia A
    tau0: Float[Array, " steps"]
    tau1: Float[Array, " steps"]
    range_scale: Float[Array, ""]  # multiplies every step's search half-range
    bound_factor: Float[Array, ""]  # search bounds: joint limits ∩ centre ± bound_factor × box (inf: limits)
    pso: pso.PSOParams
    apf_survival: Float[Array, ""]  # APF: target particle survival rate α per layer (`apsojax.apf`)
    apf_spread: Float[Array, ""]  # APF: layer-0 noise σ₀ as a fraction of each DOF's half-range

    @classmethod
    def create(
        cls,
        thresholds: adaptive.Thresholds | None = None,
        n_steps: int = 12,
        levels=(adaptive.W0, adaptive.W1, adaptive.W2),
        hpso_inertia: float = 2.0,
        range_scale: float = 1.0,
        bound_factor: float = 2.0,
        pso_params: pso.PSOParams | None = None,
        apf_survival: float = 0.5,
        apf_spread: float = 0.1,
    ) -> "TrackerParams":
        """Without ``thresholds`` (HPSO, PSO) τ0 = τ1 = −inf: a step never repeats."""
        if thresholds is None:
            tau0 = tau1 = jnp.full((n_steps,), -jnp.inf, jnp.float32)
        else:
            tau0, tau1 = thresholds.arrays()
            if tau0.shape != (n_steps,):
                raise ValueError(f"thresholds have {tau0.shape[0]} steps, the hierarchy has {n_steps}")
        return cls(
            levels=jnp.asarray(levels, jnp.float32),
            hpso_inertia=jnp.float32(hpso_inertia),
            tau0=tau0,
            tau1=tau1,
            range_scale=jnp.float32(range_scale),
            bound_factor=jnp.float32(bound_factor),
            pso=pso.PSOParams() if pso_params is None else pso_params,
            apf_survival=jnp.float32(apf_survival),
            apf_spread=jnp.float32(apf_spread),
        )


class Problem(eqx.Module):
    """Everything one frame's search is about: the model, the cameras, this frame's observations and the
    hierarchy of steps (leaves are arrays; a driver may stack ``observations`` over chunks)."""

    model: Model
    cameras: Cameras
    observations: Observations
    hierarchy: Hierarchy


class TrackState(eqx.Module):
    """What one frame hands to the next (one trial; vmap adds a leading trial axis)."""

    pose: Float[Array, " 31"]
    previous: Float[Array, " 31"]  # the estimate before, for constant-velocity prediction
    level: Int[Array, " steps"]  # APSO inertia level per step for the next frame
    key: PRNGKeyArray  # this trial's key; frame t draws from fold_in(key, t) (t counts frames tracked)
    frame: Int[Array, ""]


class FrameRecord(NamedTuple):
    pose: Float[Array, " 31"]
    joints: Float[Array, "15 3"]
    fitness: Float[Array, ""]  # whole-body fitness of the final pose
    quality: Float[Array, " steps"]  # each step's quality (2 − its fitness) after its search
    start_level: Int[Array, " steps"]  # inertia level each step started with (0/1/2 → w0/w1/w2)
    repeats: Int[Array, " steps"]  # APSO repeats per step
    evaluations: Int[Array, ""]  # fitness evaluations this frame (initial swarms included)
    result: Int[Array, " steps"]  # worst apsojax.pso.RESULTS code of each step's searches
    next_level: Int[Array, " steps"]  # inertia level each step starts the next frame with (Fig. 2)
    views: Bool[Array, " C"]  # the views the frame was scored on (False: a lost view, skipped; see fitness)


class StepInputs(NamedTuple):
    """The scan's per-step inputs (rows of the hierarchy and of the parameters)."""

    dof_index: Int[Array, " D"]
    dof_valid: Bool[Array, " D"]
    half_range: Float[Array, " D"]
    seg_weights: Float[Array, " S"]
    tau0: Float[Array, ""]
    tau1: Float[Array, ""]
    level: Int[Array, ""]  # starting inertia level
    step: Int[Array, ""]  # the step's index (its key is fold_in(frame key, step))
    seg_index: Int[Array, " K"]  # partial evaluation: the segments the step moves and scores
    seg_valid: Bool[Array, " K"]


class StepOutputs(NamedTuple):
    quality: Float[Array, ""]
    start_level: Int[Array, ""]
    repeats: Int[Array, ""]
    evaluations: Int[Array, ""]
    next_level: Int[Array, ""]
    result: Int[Array, ""]


def check_pose(pose, what: str = "initial pose", limits=None) -> None:
    """Raise ValueError (one line, naming the first bad DOF) unless ``pose`` (host values; a traced pose is
    not checked) is 31 finite float32 numbers within the joint limits (default: `body.default_limits`;
    a tolerance of 1e-3 plus 1e-5 of the limit, for rounding)."""
    import numpy as np

    from .body import DOF_NAMES, default_limits

    if isinstance(pose, jax.core.Tracer):
        return
    p = np.asarray(pose)
    if p.shape != (N_DOF,):
        raise ValueError(f"{what} must have shape (31,), got {p.shape}")
    if p.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be numbers, got dtype {p.dtype}")
    with np.errstate(over="ignore", invalid="ignore"):
        p32 = p.astype(np.float32)
    bad = np.flatnonzero(~np.isfinite(p32))
    if bad.size:
        raise ValueError(f"{what}: DOF {DOF_NAMES[bad[0]]!r} is {float(p[bad[0]])!r}, not a finite float32 number")
    lim = default_limits() if limits is None else np.asarray(limits, np.float64)
    tol = 1e-3 + 1e-5 * np.abs(lim)  # float32 rounding of a pose on a limit (rx at 20 m: 2e-3 mm)
    out = np.flatnonzero((p32 < lim[:, 0] - tol[:, 0]) | (p32 > lim[:, 1] + tol[:, 1]))
    if out.size:
        i = out[0]
        raise ValueError(
            f"{what}: DOF {DOF_NAMES[i]!r} = {float(p32[i]):.6g} is outside its joint limits "
            f"[{lim[i, 0]:.6g}, {lim[i, 1]:.6g}] (mm, radians)"
        )


def init_state(pose0, key: PRNGKeyArray, n_steps: int, start_level: int = 0) -> TrackState:
    """The state of one trial before its first frame; ``pose0`` is checked with `check_pose` (finite,
    within the joint limits)."""
    check_pose(pose0)
    pose0 = jnp.asarray(pose0, jnp.float32)
    if pose0.shape != (N_DOF,):
        raise ValueError(f"initial pose must have shape (31,), got {pose0.shape}")
    return TrackState(pose0, pose0, jnp.full((n_steps,), start_level, jnp.int32), key, jnp.int32(0))


def _step_fitness(problem: Problem, pose, xs: StepInputs, fcfg: FitnessConfig, partial: bool):
    """The batch fitness of one step's swarm over its DOFs (the other DOFs at ``pose``)."""
    m, cams, obs = problem.model, problem.cameras, problem.observations
    scatter = jax.vmap(scatter_dofs, in_axes=(None, None, None, 0))
    if partial:
        # the scored segments this step does not move, and the image silhouette covered by every segment but
        # the moving ones, evaluated once at the step's start
        fixed = fixed_part(m, cams, obs, pose, xs.seg_weights, xs.seg_index, xs.seg_valid, fcfg)
        return lambda X, _: partial_swarm_fitness(
            m, cams, obs, scatter(pose, xs.dof_index, xs.dof_valid, X), fixed, fcfg
        )
    # image silhouette already covered by the segments this step does not score, at the step's start
    covered = coverage(m, cams, obs, pose, xs.seg_weights <= 0) if fcfg.silhouette == "symmetric" else None
    return lambda X, _: swarm_fitness(
        m, cams, obs, scatter(pose, xs.dof_index, xs.dof_valid, X), xs.seg_weights, fcfg, covered
    )


def track_frame(
    problem: Problem, params: TrackerParams, state: TrackState, config: TrackerConfig
) -> tuple[TrackState, FrameRecord]:
    """Estimate one frame's pose from ``state`` (the previous frame's). Pure; jit/vmap it."""
    body, hier, fcfg = problem.model.body, problem.hierarchy, config.fitness
    adaptive_mode = config.method == "apso"
    use_partial = config.partial and fcfg.sampler == "2d" and hier.n_steps > 1
    k_frame = jax.random.fold_in(state.key, state.frame)
    centre = state.pose
    if config.predict == "velocity":
        centre = body.clip(state.pose + (state.pose - state.previous))

    def step(pose, xs: StepInputs):
        lower = jnp.where(xs.dof_valid, body.lower[xs.dof_index], 0.0)
        upper = jnp.where(xs.dof_valid, body.upper[xs.dof_index], 0.0)
        fn = _step_fitness(problem, pose, xs, fcfg, use_partial)

        def search(level, x_centre, key) -> adaptive.Search:
            A = params.levels[level] if adaptive_mode else params.hpso_inertia
            box = xs.half_range * params.range_scale * (A / 2.0)
            # the search bounds: the joint limits, narrowed to `bound_factor` boxes around the centre
            reach = jnp.where(box > 0, params.bound_factor * box, 0.0)  # (inf × a pinned 0 would be NaN)
            bounds = pso.Bounds(jnp.maximum(lower, x_centre - reach), jnp.minimum(upper, x_centre + reach))
            swarm = pso.init_swarm(key, x_centre, box, bounds, config.particles, include_centre=True)
            solver = pso.PSO(params.pso.with_inertia(A), config.max_iterations)
            sol = pso.minimise(fn, solver, swarm, bounds)
            return adaptive.Search(sol.x, sol.f, sol.n_evaluations, sol.result)

        start = jnp.where(xs.dof_valid, pose[xs.dof_index], 0.0)
        key = jax.random.fold_in(k_frame, xs.step)
        if adaptive_mode:
            best, repeats = adaptive.search_with_repeats(search, start, xs.level, xs.tau1, key)
            next_level = adaptive.next_level(2.0 - best.f, xs.tau0, xs.tau1)
        else:
            best, repeats = search(xs.level, start, jax.random.fold_in(key, 0)), jnp.int32(0)
            next_level = xs.level
        pose = scatter_dofs(pose, xs.dof_index, xs.dof_valid, best.x)
        return pose, StepOutputs(2.0 - best.f, xs.level, repeats, best.evaluations, next_level, best.result)

    rows = (
        hier.dof_index,
        hier.dof_valid,
        hier.half_range,
        hier.seg_weights,
        params.tau0,
        params.tau1,
        state.level,
        jnp.arange(hier.n_steps, dtype=jnp.int32),
    )
    # partial evaluation: one scan per run of steps with the same static number of moving segments (the
    # hierarchy's `groups`); otherwise one scan over every step
    groups = hier.groups if use_partial else ((0, hier.n_steps, ((0,),) * hier.n_steps, ((True,),) * hier.n_steps),)
    pose, outs = centre, []
    for start, stop, seg_index, seg_valid in groups:
        xs = StepInputs(*(a[start:stop] for a in rows), jnp.asarray(seg_index, jnp.int32), jnp.asarray(seg_valid))
        pose, out = jax.lax.scan(step, pose, xs)
        outs.append(out)
    out = StepOutputs(*(jnp.concatenate(a) for a in zip(*outs)))
    f_all = swarm_fitness(problem.model, problem.cameras, problem.observations, pose[None], None, fcfg)[0]
    record = FrameRecord(
        pose,
        joint_positions(body, pose),
        f_all,
        out.quality,
        out.start_level,
        out.repeats,
        jnp.sum(out.evaluations) + 1,
        out.result,
        out.next_level,
        view_weights(problem.observations) > 0,
    )
    return TrackState(pose, state.pose, out.next_level, state.key, state.frame + 1), record
