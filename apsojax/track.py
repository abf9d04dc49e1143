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

Following fast motion (issue 9; §8 suggests a motion model, e.g. auto-regressive): the frame's swarm centre is
the last estimate (``predict="none"``, the paper's), a constant-velocity, damped-velocity or per-DOF AR(1)
prediction of the velocity fitted online (``"ar"``: v_t ≈ a v_{t−1}, a ∈ [0, 1] by exponentially weighted least
squares, so a DOF whose estimates only jitter gets a ≈ 0). With a prediction, particle 1 sits on the last
estimate, so a step never ends worse than either. Each DOF's box is at least `box_growth` × its recent
prediction error (exponentially weighted |estimate − centre|), at most `box_cap` A = 2 boxes: the region
grows after large motion and shrinks back. Beside the last-pose particle, particle 4 (swarms of 6 or more) of
every step sits on the constant-velocity hypothesis (`velocity_hypothesis`: last + `velocity_gain` × the last
frame-to-frame change, on the step's DOFs), and the step's bounds widen to contain it: a punching arm or a kicking
leg that moves on as it moved is found even where it moved further than the step's box, while the centre (and so
the box) stays on the last estimate, which a reversing walk needs (RESULTS §1: a velocity-predicted *centre* cost
the walk 18 mm). With ``anchor="centroid"`` the root position follows the visual
evidence: it moves by the frame-to-frame shift of the silhouettes' centroid, triangulated from the views'
image-silhouette samples (a least-squares intersection of the rays through each view's sample mean), so the
pelvis cannot slide away from where the person is; ``anchor="torso"`` takes only the samples within the last
estimate's projected trunk band (`torso_band`), which a swinging leg or a punching arm does not pull.
# NOTE (fast11): torso is an option, not the default. It helped the jog and punch_mid (RESULTS §9.4), but the band
# comes from the last estimate, so after a 300 mm jump (tests/test_track.py) it lies beside the body and the
# recovery's root hypotheses (its centroid plus the running offset) with it: HPSO "recovered" 170 mm off. The centre's
root moves by `anchor_gain` × the centroid's shift, and (swarms of 6 or more) particles 2 and 3 of the root
steps sit on the two root positions the centroid alone points to (the last root plus the shift, and the centroid
plus the running root − centroid offset), so the swarm sees the anchor as hypotheses even where it is not the
centre.

The trunk search (issue 9; `trunk_search`, ``trunk_refine``): after each pass's hierarchy the trunk's 8 DOFs are
searched once more with the limbs held in the world (`apsojax.keypose.keep_limbs`), scored as the trunk steps
score: the move that undoes a coupled trunk drift (pelvis pitched, torso and thighs compensating) that no
single Table 2 step can (RESULTS §14, §16).

The limb library (issue 9; ``limb_hypotheses``, `apsojax.limbs`): the whole-body search after each pass also
scores, every frame, each limb set to each configuration of a fixed library (the rest of the body as estimated),
and starts one particle on each limb's best one where it beats the estimate: a kicking leg or a punching arm
that left every box within a frame or two is put back where the images show it (RESULTS §22).

The motion prior (issue 9; `MotionPrior`, ``hpso.motion_prior``): in the frame's first pass every search adds
λ Σ_d ρ((x_d − s_d) / h_d) to the fitness it minimises (s the frame's start, h_d the DOF's A = 2 half-range,
ρ saturating at c boxes): where the fitness cannot tell poses apart (an arm in front of the torso) the one the
motion predicts is kept, while a DOF the images move far pays at most λ c² (RESULTS §24).

Lost-track detection and recovery (issue 9): the whole-body fitness of the frame's estimate is compared with
its running statistics (`adaptive.RunningStats`); more than `lost_k` deviations worse is *lost*. A lost frame is
searched once more, inside the same program (a ``lax.while_loop`` of passes, so under vmap the extra pass
runs only when some trial is lost): from the best of a few hypotheses by whole-body fitness (the estimate, its
legs swapped left/right, its arms swapped, its arms hanging, the last frame's estimate, the prediction, and the
estimate, the last one and the last not lost, each with the root at the silhouette centroid plus the running
root − centroid offset of the frames not lost), every step at w2, the root steps' boxes × `recover_scale`.
The better pass by whole-body fitness is kept; *recovered* when it is no longer lost. Both flags are in the
record; the extra evaluations are counted.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from . import adaptive, limbs, pso
from .body import DOF_INDEX, N_DOF, SEGMENT_NAMES, fk, joint_positions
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
from .hierarchy import Hierarchy, dof_half_ranges, flat_hierarchy, hpso_hierarchy, scatter_dofs
from .keypose import TRUNK_DOFS, hold_torso, keep_limbs, keypoint_pose

__all__ = [
    "TrackerConfig",
    "TrackerParams",
    "TrackState",
    "FrameRecord",
    "Problem",
    "check_pose",
    "init_state",
    "track_frame",
    "Memory",
    "silhouette_centroid",
    "MotionPrior",
    "prior_terms",
]


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Static choices (changing one recompiles).

    **Arguments:**
    - `method`: ``"apso"`` (adaptive, §6), ``"hpso"`` (Table 2 with A = 2, §5), ``"pso"`` (flat 31-D baseline)
      or ``"apf"`` (annealed particle filter baseline, `apsojax.apf`).
    - `n_particles`: swarm size (paper: 10). The flat baseline uses `flat_particles` instead.
    - `scoring`: which segments a step scores, ``"placed"`` or ``"whole"`` (the paper's); see `hierarchy`.
    - `predict`: swarm centre ``"none"`` (last estimate), ``"velocity"`` (constant velocity), ``"damped"``
      (velocity × `TrackerParams.damping`) or ``"ar"`` (per-DOF AR(1) velocity model fitted online).
    - `anchor`: ``"centroid"``: the root position moves with the triangulated centroid of the whole
      silhouette; ``"torso"``: of the silhouette within the last estimate's trunk band (not the default: where
      the estimate is far off, the band is too; see the module docstring); ``"none"``: with `predict`.
    - `recover`: detect a lost frame (whole-body fitness against its running statistics) and search it again.
    - `keypoint_pose`: where a frame's 2D keypoints triangulate to a body (`apsojax.keypose.keypoint_pose`),
      start the frame from that pose when its whole-body fitness is better than the centre's, and add it to
      the recovery hypotheses. No effect on a frame without keypoints.
    - `trunk_refine`: after each pass's hierarchy, search the trunk's 8 DOFs (root position and orientation,
      torso) once more with the limbs keeping their world directions (`trunk_search`), scored on the whole body
      (``"whole"``), on the segments the hierarchy's trunk steps score (``"placed"``) or on those and the thighs
      (``"hips"``, the default: a pelvis turned under a still torso moves the hip joints, which only the legs
      show); ``"none"``: off.
    - `trunk_torso`: the trunk search's torso DOFs as they are (``"free"``) or ``"held"`` (the default): the
      pelvis turns under a torso kept in the world (`apsojax.keypose.hold_torso`; a walk's pelvis yaws and rolls
      against its torso), plus each particle's own torso move. With ``"hips"``: before the limb library it
      traded a kick (+11 mm) for the walks (RESULTS §20.3); with it, 10 trials a sequence, −0.7 mm [−2.2, +0.8]
      over the suite, the walks, the jog and the run 0.4-3.1 mm better (intervals clear of 0), no sequence worse
      clear of 0, trial-frames above 100 mm 18 → 7 (§23.1). ``"placed"`` + ``"free"`` is sessions 8-13's.
    - `body_refine`: after each pass's hierarchy (and trunk search), every DOF searched once more together on the
      whole body (`body_search`, `body_particles` particles; ours, not in the paper: RESULTS §20.4, §21). On by
      default for every hierarchy of more than one step (a flat hierarchy's one search is that search already);
      ``False`` (or `hpso_paper`'s settings) for the paper's algorithm.
    - `limb_hypotheses`: the whole-body search also tries each limb's configurations from a fixed library
      (`apsojax.limbs`: 85 whole-body evaluations a pass, the estimate's own included) and starts a particle on
      each limb's best one that beats the estimate: the fast limb that left every box (a kick, a punch). Needs
      `body_refine` and more than 4 `body_particles` (one particle a limb besides the estimate's).
    - `fitness`: the kernel's `FitnessConfig`.
    - `max_iterations`: static cap on PSO moves per search (the schedule stops at 60 for A = 2); a search it
      cuts short is recorded (`FrameRecord.result`).
    - `partial`: evaluate per particle only the segments a step moves (the rest of the scored body is a
      constant for the step, evaluated once at its start; same values up to float rounding). 2d sampler and
      hierarchies of more than one step only; otherwise every scored segment is evaluated.
    - `apf_layers`, `apf_particles`: the APF's annealing layers and particles per layer (10 × 843: HPSO's
      evaluations per frame); `apf_estimate`: its estimate, ``"mean"`` (weighted, Balan et al.) or ``"best"``;
      `apf_noise`: its diffusion, ``"schedule"`` (σ₀ α^{m/2}) or ``"particles"`` (α × the particles' covariance).
    """

    method: Literal["apso", "hpso", "pso", "apf"] = "apso"
    n_particles: int = dataclasses.field(default=10, metadata={"ge": 2, "le": 100_000})
    # 133: HPSO's 8426 evaluations a frame (12 x 10 x 61, trunk and whole-body searches 10 x 34 + 20 x 34, the
    # limb library's 84 + 1, + 1): 133 x 61 + the flat search's own trunk search 10 x 34 + 1 = 8454 (132: 8393)
    flat_particles: int = dataclasses.field(default=133, metadata={"ge": 2, "le": 100_000})
    scoring: Literal["placed", "whole"] = "placed"
    predict: Literal["none", "velocity", "damped", "ar"] = "none"
    anchor: Literal["none", "centroid", "torso"] = "centroid"
    recover: bool = True
    keypoint_pose: bool = True
    trunk_refine: Literal["none", "whole", "placed", "hips"] = "hips"
    trunk_torso: Literal["free", "held"] = "held"
    body_refine: bool = True
    limb_hypotheses: bool = True
    body_particles: int = dataclasses.field(default=20, metadata={"ge": 2, "le": 100_000})
    fitness: FitnessConfig = FitnessConfig()
    max_iterations: int = dataclasses.field(default=200, metadata={"ge": 1, "le": 100_000})
    partial: bool = True
    apf_layers: int = dataclasses.field(default=10, metadata={"ge": 1, "le": 1000})
    apf_particles: int = dataclasses.field(default=843, metadata={"ge": 2, "le": 1_000_000})
    apf_estimate: Literal["mean", "best"] = "mean"
    apf_noise: Literal["schedule", "particles"] = "particles"

    def __post_init__(self):
        if self.method not in ("apso", "hpso", "pso", "apf"):
            raise ValueError(f"unknown method {self.method!r}: choose apso, hpso, pso or apf")
        if self.scoring not in ("placed", "whole"):
            raise ValueError(f"scoring must be 'placed' or 'whole', got {self.scoring!r}")
        if self.predict not in ("none", "velocity", "damped", "ar"):
            raise ValueError(f"predict must be 'none', 'velocity', 'damped' or 'ar', got {self.predict!r}")
        if self.trunk_refine not in ("none", "whole", "placed", "hips"):
            raise ValueError(f"trunk_refine must be 'none', 'whole', 'placed' or 'hips', got {self.trunk_refine!r}")
        if self.trunk_torso not in ("free", "held"):
            raise ValueError(f"trunk_torso must be 'free' or 'held', got {self.trunk_torso!r}")
        if self.anchor not in ("none", "centroid", "torso"):
            raise ValueError(f"anchor must be 'none', 'centroid' or 'torso', got {self.anchor!r}")
        if self.n_particles < 2 or self.flat_particles < 2 or self.body_particles < 2:
            raise ValueError("a swarm needs at least 2 particles")
        if self.body_refine and self.limb_hypotheses and self.body_particles <= len(limbs.LIMBS):
            raise ValueError(
                f"limb_hypotheses needs body_particles > {len(limbs.LIMBS)} (a particle a limb besides the estimate's),"
                f" got {self.body_particles}; or limb_hypotheses: false"
            )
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


_F32_MAX = float(jnp.finfo(jnp.float32).max)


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
    online: Bool[Array, ""]  # APSO's thresholds: the online rule (True) or the fixed tau0/tau1 (§6.2)
    stats: adaptive.OnlineParams  # running statistics: the online rule and the lost-track test
    damping: Float[Array, ""]  # predict="damped": centre = last + damping × last velocity
    motion_rate: Float[Array, ""]  # weight of a new frame in the AR fit and the prediction-error average
    box_growth: Float[Array, ""]  # a DOF's box is at least box_growth × its recent prediction error (0: off)
    box_cap: Float[Array, ""]  # ... and at most box_cap × its A = 2 box
    lost_k: Float[Array, ""]  # lost: whole-body fitness > running mean + lost_k × deviation (inf: never)
    lost_floor: Float[Array, ""]  # ... the deviation at least lost_floor × the running mean (relative floor)
    lost_warmup: Int[Array, ""]  # ... tested only from the frame with this many frames of statistics behind it
    recover_scale: Float[Array, ""]  # the recovery pass's boxes: × this (A = 2)
    velocity_gain: Float[Array, ""]  # particle 4 (swarms of 6 or more) at last + velocity_gain × velocity (0: off)
    anchor_gain: Float[Array, ""]  # anchor: the centre's root moves by this × the centroid's shift
    anchor_radius: Float[Array, ""]  # anchor="torso": the trunk band's half-width (mm)
    trunk_inertia: Float[Array, ""]  # trunk_refine: the trunk search's starting inertia A (its box: A/2 × Table 2's)
    escape_scale: Float[Array, ""]  # APSO: > 1: the escape search (a level 3 after w2) with the A = 2 box × this
    motion_prior: Float[Array, ""]  # λ of the first pass's motion prior, λ Σ_d ρ((x_d − centre_d) / h_d) (0: off)
    prior_inv_c2: Float[Array, ""]  # ... ρ(u) = u² / (1 + u² prior_inv_c2): 1 / c² of `motion_prior_scale` c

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
        rule: Literal["online", "fixed"] | None = None,
        stats: adaptive.OnlineParams | None = None,
        damping: float = 0.5,
        motion_rate: float = 0.3,
        box_growth: float = 2.0,
        box_cap: float = 2.0,
        lost_k: float = 5.0,
        lost_floor: float = 0.02,
        lost_warmup: int = 3,
        recover_scale: float = 2.0,
        velocity_gain: float = 1.0,
        anchor_gain: float = 1.0,
        anchor_radius: float = 200.0,
        trunk_inertia: float = 0.5,
        escape_scale: float = 0.0,
        motion_prior: float = 0.01,
        motion_prior_scale: float = 1.0,
    ) -> "TrackerParams":
        """Without ``thresholds`` (HPSO, PSO) τ0 = τ1 = −inf: a step never repeats. ``rule`` (APSO): ``"fixed"``
        uses ``thresholds`` (§6.2), ``"online"`` the running statistics; default: fixed when ``thresholds``
        are given, else online."""
        rule = ("online" if thresholds is None else "fixed") if rule is None else rule
        if rule not in ("online", "fixed"):
            raise ValueError(f"rule must be 'online' or 'fixed', got {rule!r}")
        if rule == "fixed" and thresholds is None:
            raise ValueError("the fixed rule needs thresholds (adaptive.Thresholds)")
        if thresholds is None:
            tau0 = tau1 = jnp.full((n_steps,), -jnp.inf, jnp.float32)
        else:
            tau0, tau1 = thresholds.arrays()
            if tau0.shape != (n_steps,):
                raise ValueError(f"thresholds have {tau0.shape[0]} steps, the hierarchy has {n_steps}")
        f = jnp.float32
        return cls(
            levels=jnp.asarray(levels, jnp.float32),
            hpso_inertia=f(hpso_inertia),
            tau0=tau0,
            tau1=tau1,
            range_scale=f(range_scale),
            bound_factor=f(bound_factor),
            pso=pso.PSOParams() if pso_params is None else pso_params,
            apf_survival=jnp.float32(apf_survival),
            apf_spread=jnp.float32(apf_spread),
            online=jnp.asarray(rule == "online"),
            stats=adaptive.OnlineParams.create() if stats is None else stats,
            damping=f(damping),
            motion_rate=f(motion_rate),
            box_growth=f(box_growth),
            box_cap=f(box_cap),
            lost_k=f(lost_k),
            lost_floor=f(lost_floor),
            lost_warmup=jnp.int32(lost_warmup),
            recover_scale=f(recover_scale),
            velocity_gain=f(velocity_gain),
            anchor_gain=f(anchor_gain),
            anchor_radius=f(anchor_radius),
            trunk_inertia=f(trunk_inertia),
            escape_scale=f(escape_scale),
            motion_prior=f(motion_prior),
            # (clipped to float32's largest: a tiny c must not make 0 × inf = NaN at the centre)
            prior_inv_c2=f(min(1.0 / float(motion_prior_scale) / float(motion_prior_scale), _F32_MAX)),
        )


class Problem(eqx.Module):
    """Everything one frame's search is about: the model, the cameras, this frame's observations and the
    hierarchy of steps (leaves are arrays; a driver may stack ``observations`` over chunks)."""

    model: Model
    cameras: Cameras
    observations: Observations
    hierarchy: Hierarchy


class Memory(NamedTuple):
    """The running statistics one frame hands to the next (see the module docstring); `flat` / `from_flat`
    pack them into the one vector a `FrameRecord` keeps, so that a resumed run continues bitwise."""

    quality: adaptive.RunningStats  # each step's final quality (steps,): the online rule
    fitness: adaptive.RunningStats  # the whole-body fitness (): the lost-track test
    ar_xy: Float[Array, " 31"]  # AR(1) fit: weighted sums of v_t v_{t-1} ...
    ar_xx: Float[Array, " 31"]  # ... and of v_{t-1}²
    error: Float[Array, " 31"]  # weighted mean |estimate − swarm centre| per DOF
    centroid: Float[Array, " 3"]  # the last triangulated silhouette centroid (mm)
    offset: Float[Array, " 3"]  # weighted mean of root position − centroid over frames not lost
    good: Float[Array, " 31"]  # the estimate of the last frame not lost
    centroid_ok: Float[Array, ""]  # 1 where `centroid` and `offset` hold one

    @classmethod
    def zeros(cls, n_steps: int) -> "Memory":
        z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
        st = adaptive.RunningStats
        return cls(st(z(n_steps), z(n_steps)), st(z(), z()), z(N_DOF), z(N_DOF), z(N_DOF), z(3), z(3), z(N_DOF), z())

    def flat(self) -> Float[Array, " M"]:
        return jnp.concatenate([jnp.atleast_1d(a) for a in jax.tree.leaves(self)])

    @classmethod
    def from_flat(cls, v, n_steps: int) -> "Memory":
        """The inverse of `flat` (``v``: (..., M), e.g. a run's records with a trial axis)."""
        v = jnp.asarray(v, jnp.float32)
        sizes = [n_steps, n_steps, 1, 1, N_DOF, N_DOF, N_DOF, 3, 3, N_DOF, 1]
        if v.shape[-1] != sum(sizes):
            raise ValueError(f"a memory vector of {n_steps} steps has {sum(sizes)} values, got {v.shape[-1]}")
        parts, at = [], 0
        for n in sizes:
            parts.append(v[..., at : at + n] if n > 1 else v[..., at])
            at += n
        q, f = adaptive.RunningStats(parts[0], parts[1]), adaptive.RunningStats(parts[2], parts[3])
        return cls(q, f, *parts[4:])


class TrackState(eqx.Module):
    """What one frame hands to the next (one trial; vmap adds a leading trial axis)."""

    pose: Float[Array, " 31"]
    previous: Float[Array, " 31"]  # the estimate before, for the velocity predictions
    level: Int[Array, " steps"]  # APSO inertia level per step for the next frame
    key: PRNGKeyArray  # this trial's key; frame t draws from fold_in(key, t) (t counts frames tracked)
    frame: Int[Array, ""]
    memory: Memory  # running statistics (online thresholds, lost-track test, motion model, root anchor)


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
    lost: Bool[Array, ""]  # the first pass's estimate failed the lost-track test
    recovered: Bool[Array, ""]  # lost, and the recovery pass's estimate passes the test
    fitness_z: Float[Array, ""]  # deviations the first pass's whole-body fitness is above its running mean
    memory: Float[Array, " M"]  # `Memory.flat()` after this frame (what a resumed run continues from)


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
    scale: Float[Array, ""]  # multiplies the step's box (the recovery pass widens the root steps')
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
    level = jnp.full((n_steps,), start_level, jnp.int32)
    return TrackState(pose0, pose0, level, key, jnp.int32(0), Memory.zeros(n_steps))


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


def silhouette_centroid(
    cams: Cameras, obs: Observations, weights: Float[Array, "C K"] | None = None
) -> tuple[Float[Array, " 3"], Bool[Array, ""]]:
    """The 3D point nearest (least squares) to every view's ray through the mean of its image-silhouette
    samples, and whether at least two views had samples: where the person is, from the images alone.
    ``weights`` (per view and sample, e.g. `torso_band`) count only some samples."""
    w = obs.coverage_valid.astype(jnp.float32)
    w = w if weights is None else w * weights
    n = jnp.sum(w, 1)
    m = jnp.sum(obs.coverage_xy * w[..., None], 1) / jnp.maximum(n, 1.0)[:, None]
    d = jnp.einsum("cji,cj->ci", cams.R, jnp.concatenate([m, jnp.ones_like(m[:, :1])], -1))  # Rᵀ [x, y, 1]
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    o = -jnp.einsum("cji,cj->ci", cams.R, cams.t)  # camera centres
    use = (n >= 8).astype(jnp.float32)
    P = jnp.eye(3) - d[:, :, None] * d[:, None, :]
    A = jnp.einsum("c,cij->ij", use, P)
    b = jnp.einsum("c,cij,cj->i", use, P, o)
    c = jnp.linalg.solve(A + 1e-6 * jnp.eye(3), b)
    ok = (jnp.sum(use) >= 2) & jnp.all(jnp.isfinite(c))
    return jnp.where(ok, c, 0.0), ok


def torso_band(cams: Cameras, obs: Observations, joints: Float[Array, "15 3"], radius) -> Float[Array, "C K"]:
    """1 on the image-silhouette samples within the projected trunk band of ``joints`` (a pose's
    `joint_positions`): between the pelvis and the head along their image line and within ``radius`` mm
    (at the trunk's depth) of it; 0 elsewhere (the swinging legs and outstretched arms)."""
    from .cameras import to_camera

    x = to_camera(cams, joints[jnp.array([0, 2])])  # (C, 2, 3): pelvis, head
    z = jnp.maximum(x[..., 2], 1.0)
    p, h = x[:, 0, :2] / z[:, :1], x[:, 1, :2] / z[:, 1:]  # normalised image coordinates
    axis = h - p
    s = obs.coverage_xy - p[:, None]  # (C, K, 2)
    t = jnp.einsum("ckj,cj->ck", s, axis) / jnp.maximum(jnp.sum(axis * axis, -1), 1e-12)[:, None]
    off = s - t[..., None] * axis[:, None]
    r = radius / jnp.mean(z, -1)  # mm at the trunk's depth -> normalised units
    inside = (t >= 0.0) & (t <= 1.0) & (jnp.sum(off * off, -1) <= (r * r)[:, None])
    return inside.astype(jnp.float32)


# left/right mirror pairs for the recovery hypotheses: α and γ change sign between the sides, β does not
_LEGS = ((23, 24, 25, 26), (27, 28, 29, 30), (-1.0, 1.0, -1.0, 1.0))
_ARMS = ((8, 9, 10, 11, 12, 13), (14, 15, 16, 17, 18, 19), (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0))


def _swapped(pose, pairs):
    left, right, sign = (jnp.asarray(a) for a in pairs)
    return pose.at[left].set(sign * pose[right]).at[right].set(sign * pose[left])


def _predict(config: TrackerConfig, params: TrackerParams, state: TrackState, centroid, centroid_ok):
    """The frame's swarm centre (see the module docstring)."""
    mem, pose = state.memory, state.pose
    v = pose - state.previous
    if config.predict == "velocity":
        centre = pose + v
    elif config.predict == "damped":
        centre = pose + params.damping * v
    elif config.predict == "ar":
        a = jnp.clip(jnp.where(mem.ar_xx > 1e-12, mem.ar_xy / jnp.maximum(mem.ar_xx, 1e-12), 0.0), 0.0, 1.0)
        centre = pose + a * v
    else:
        centre = pose
    if config.anchor != "none":
        ok = centroid_ok & (mem.centroid_ok > 0) & (state.frame > 0)
        g = params.anchor_gain
        root = (1.0 - g) * centre[:3] + g * (pose[:3] + centroid - mem.centroid)
        centre = centre.at[:3].set(jnp.where(ok, root, centre[:3]))
    return centre


def velocity_hypothesis(state: TrackState, gain) -> Float[Array, " 31"]:
    """The constant-velocity hypothesis (issue 9, fast motion): the last estimate moved on by ``gain`` × its
    last frame-to-frame change, every DOF (the root's position and orientation and every limb)."""
    return state.pose + gain * (state.pose - state.previous)


def _velocity_particle(moved, dof_index, dof_valid, bounds: pso.Bounds, on) -> tuple[Float[Array, " D"], pso.Bounds]:
    """A step's DOFs (``dof_index``, ``dof_valid``) of the velocity hypothesis ``moved`` (particle 4), and the
    step's search bounds widened to contain it (where ``on``): a limb moving faster than the step's box is
    reachable, not clipped to the box's edge."""
    hyp = jnp.where(dof_valid, moved[dof_index], 0.0)
    on = on & (bounds.upper > bounds.lower)  # a pinned DOF (no box) stays pinned
    lower = jnp.where(on, jnp.minimum(bounds.lower, hyp), bounds.lower)
    upper = jnp.where(on, jnp.maximum(bounds.upper, hyp), bounds.upper)
    hyp = jnp.clip(hyp, lower, upper)
    return hyp, pso.Bounds(lower, upper)


def _anchor_hypotheses(state: TrackState, centroid, centroid_ok) -> tuple[Float[Array, "2 3"], Bool[Array, ""]]:
    """The root positions the visual evidence alone points to: the last root moved by the silhouette centroid's
    shift, and the centroid plus the running root − centroid offset; and whether they exist (both frames had a
    centroid)."""
    mem = state.memory
    ok = centroid_ok & (mem.centroid_ok > 0) & (state.frame > 0)
    return jnp.stack([state.pose[:3] + centroid - mem.centroid, centroid + mem.offset]), ok


def _keypoint_start(problem: Problem, config: TrackerConfig, centre):
    """The keypoints' pose (`apsojax.keypose.keypoint_pose` from ``centre``), whether it exists, the frame's
    first-pass start (that pose where it exists and its whole-body fitness is better than ``centre``'s, else
    ``centre``) and the evaluations spent (2 where it exists, else 0: no keypoints, no work, ``centre``)."""
    m, cams, obs = problem.model, problem.cameras, problem.observations
    if not config.keypoint_pose or obs.keypoints is None:
        return centre, jnp.bool_(False), centre, jnp.int32(0)
    hyp, ok = keypoint_pose(m.body, cams, obs.keypoints, centre, view_weights(obs))

    def compare():
        f = swarm_fitness(m, cams, obs, jnp.stack([centre, hyp]), None, config.fitness)
        return f[1] < f[0]

    take = jax.lax.cond(ok, compare, lambda: jnp.bool_(False))
    return hyp, ok, jnp.where(take, hyp, centre), jnp.where(ok, 2, 0).astype(jnp.int32)


def _last_trunk_step(hier: Hierarchy) -> int | None:
    """(static) The index of the hierarchy's last step that moves a trunk DOF; None where no step does (a
    user's hierarchy may not: then there is no trunk search)."""
    moves = [k for k, st in enumerate(hier.steps) if any(DOF_INDEX[d] in TRUNK_DOFS for d in st.dofs)]
    return moves[-1] if moves else None


def _trunk_segments(hier: Hierarchy, hips: bool = False) -> tuple[int, ...]:
    """(static) The segments the hierarchy's last step that moves a trunk DOF scores: with "placed" scoring,
    those placed by it and the steps before (Table 2: the trunk and the upper arms), with "whole" every one;
    ``hips``: and the thighs."""
    last = _last_trunk_step(hier)
    if hier.scoring == "whole":
        return tuple(range(len(SEGMENT_NAMES)))
    placed = {x for st in hier.steps[: last + 1] for x in st.segments}
    if hips:
        placed |= {"lupperleg", "rupperleg"}
    return tuple(i for i, n in enumerate(SEGMENT_NAMES) if n in placed)


class MotionPrior(NamedTuple):
    """The first pass's motion prior (``hpso.motion_prior`` = λ; ours, not in the paper): a pose P costs
    λ Σ_d ρ((P_d − centre_d) / h_d) on top of its fitness, ρ(u) = u² / (1 + u² / c²) (`prior_terms`; c =
    ``hpso.motion_prior_scale``, inf: u²), ``centre`` the frame's start (the swarms' centre: the prediction, or
    the keypoints' pose where it fits better) and h_d the DOF's A = 2 half-range (Table 2's box, ×
    ``range_scale``). Where the images cannot tell two poses apart (an arm in front of the torso, RESULTS §23.5)
    it keeps the one nearer the prediction; ρ saturates, so a move the images support costs at most λ c² a DOF
    (a fast leg pays a bounded price). Default λ = 0.01, c = 1 (one box): the suite −3.9 mm [−5.5, −2.4], 12 of
    14 sequences better (RESULTS §24.1); the quadratic form (c = inf) held the punches too but lost the kicks."""

    centre: Float[Array, " 31"]
    inv_h: Float[Array, " 31"]  # 1 / h_d, 0 for a DOF no step moves
    lam: Float[Array, ""]
    inv_c2: Float[Array, ""]  # 1 / c² (0: quadratic)

    def penalty(self, poses: Float[Array, "N D"]) -> Float[Array, " N"]:
        return prior_terms(poses - self.centre, self.inv_h, self.lam, self.inv_c2)

    def on(self, dof_index: Int[Array, " D"], dof_valid: Bool[Array, " D"]) -> "MotionPrior":
        """The prior of a step's DOFs (padded slots cost nothing; the other DOFs' terms are a constant of the
        step)."""
        take = lambda a: jnp.where(dof_valid, a[dof_index], 0.0)  # noqa: E731
        return self._replace(centre=take(self.centre), inv_h=take(self.inv_h))


def prior_terms(delta, inv_h, lam, inv_c2) -> Float[Array, " N"]:
    """λ Σ_d u_d² / (1 + u_d² / c²), u = delta × inv_h over the last axis: quadratic (c = inf) or saturating at
    λ c² a DOF (Geman-McClure), so that a move the images clearly support pays a bounded cost."""
    u2 = jnp.square(delta * inv_h)
    return lam * jnp.sum(u2 / (1.0 + u2 * inv_c2), axis=-1)


def _refine_box(params: TrackerParams, half, lower, upper, x0) -> tuple[Float[Array, " D"], pso.Bounds]:
    """The box of the searches after a pass (`trunk_search`, `body_search`): the hierarchy's A = 2 half-ranges
    ``half`` × ``trunk_inertia`` / 2, and their bounds, the joint limits narrowed to `bound_factor` boxes around
    ``x0`` (as a step's)."""
    box = half * params.range_scale * (params.trunk_inertia / 2.0)
    reach = jnp.where(box > 0, params.bound_factor * box, 0.0)
    return box, pso.Bounds(jnp.maximum(lower, x0 - reach), jnp.minimum(upper, x0 + reach))


def trunk_search(
    problem: Problem,
    params: TrackerParams,
    config: TrackerConfig,
    pose,
    key: PRNGKeyArray,
    prior: "MotionPrior | None" = None,
) -> tuple[Float[Array, " 31"], Int[Array, ""]]:
    """The trunk searched once more with the limbs held in the world (issue 9; not in the paper): one PSO over
    the 8 trunk DOFs (root position and orientation, torso: `apsojax.keypose.TRUNK_DOFS`) whose particles are
    ``pose`` with those DOFs replaced and the upper arms, head and thighs turned back to the world directions
    they have in ``pose`` (`apsojax.keypose.keep_limbs`), scored on the segments the hierarchy's trunk steps
    score (``trunk_refine="placed"``, partially evaluated where the steps are), on those and the thighs
    (``"hips"``) or on the whole body (``"whole"``); with ``trunk_torso="held"`` each particle's torso
    keeps its world orientation as the pelvis turns (`apsojax.keypose.hold_torso`), plus the particle's own torso
    move. Its box is the hierarchy's A = 2 box of each DOF × ``trunk_inertia`` / 2, its starting
    inertia ``trunk_inertia``; particle 0 is ``pose``, so the result is never worse by that fitness; the swarm
    has ``n_particles`` (the steps' size, also under the flat baseline); with ``prior``, its penalty of each
    particle's whole pose is added to the fitness it minimises. Returns the pose and the evaluations."""
    # NOTE (RESULTS §14, §16): Table 2 moves the root position, its orientation and the torso one step at a
    # time, each scored with the limbs as they are. Where the trunk drifts (a pelvis pitched 40° forward with
    # the torso and both thighs compensating, the root slid 110 mm: kick_left) every single step prefers to
    # keep the compensations, so no step undoes them. Turning the trunk with the limbs kept in the world is the
    # move that does: the legs and arms stay where the images put them while the trunk returns.
    m, cams, obs, hier = problem.model, problem.cameras, problem.observations, problem.hierarchy
    body = m.body
    idx = jnp.asarray(TRUNK_DOFS, jnp.int32)
    A = params.trunk_inertia
    x0 = pose[idx]
    box, bounds = _refine_box(params, dof_half_ranges(hier)[idx], body.lower[idx], body.upper[idx], x0)
    R_pose = fk(body, pose)[0]  # once for the swarm
    if config.trunk_torso == "held":
        # the pelvis turns under the torso: each particle's torso DOFs are the ones that keep the torso where it
        # was (`hold_torso`) plus the particle's own torso move from ``pose``
        tk = jnp.asarray([TRUNK_DOFS.index(d) for d in (DOF_INDEX["beta2"], DOF_INDEX["gamma2"])])
        ti = idx[tk]

        def one(x):
            p = hold_torso(body, pose, pose.at[idx].set(x), R_pose)
            return keep_limbs(body, pose, body.clip(p.at[ti].add(x[tk] - pose[ti])), R_pose)

        moved = jax.vmap(one)
    else:
        moved = jax.vmap(lambda x: keep_limbs(body, pose, pose.at[idx].set(x), R_pose))
    if config.trunk_refine in ("placed", "hips"):
        # the segments the last step that moves a trunk DOF scores (Table 2, "placed": the trunk and the upper
        # arms; "hips": and the thighs), the image silhouette the others cover at ``pose`` left out, as a step's
        # fitness does
        scored = _trunk_segments(hier, hips=config.trunk_refine == "hips")
        w = jnp.zeros(len(SEGMENT_NAMES), jnp.float32).at[jnp.asarray(scored, jnp.int32)].set(1.0)
        if config.partial and config.fitness.sampler == "2d":
            # every scored segment moves (the limbs move too, but are not scored): the partial evaluation of
            # Table 2's position step, whose seg_index is the same 8 segments
            index = jnp.asarray(scored, jnp.int32)
            fixed = fixed_part(m, cams, obs, pose, w, index, jnp.ones(len(scored), bool), config.fitness)
            score = lambda P: partial_swarm_fitness(m, cams, obs, P, fixed, config.fitness)  # noqa: E731
        else:
            covered = coverage(m, cams, obs, pose, w <= 0) if config.fitness.silhouette == "symmetric" else None
            score = lambda P: swarm_fitness(m, cams, obs, P, w, config.fitness, covered)  # noqa: E731
    else:
        score = lambda P: swarm_fitness(m, cams, obs, P, None, config.fitness)  # noqa: E731

    def fn(X, _):
        P = moved(X)
        return score(P) if prior is None else score(P) + prior.penalty(P)

    swarm = pso.init_swarm(key, x0, box, bounds, config.n_particles, include_centre=True)
    sol = pso.minimise(fn, pso.PSO(params.pso.with_inertia(A), config.max_iterations), swarm, bounds)
    # particle 0 is `pose` itself (not keep_limbs(pose, pose), which rounds): unchanged unless beaten
    new = jnp.where(jnp.all(sol.x == x0), pose, moved(sol.x[None])[0])
    return new, sol.n_evaluations


def body_search(
    problem: Problem,
    params: TrackerParams,
    config: TrackerConfig,
    pose,
    key: PRNGKeyArray,
    prior: "MotionPrior | None" = None,
) -> tuple[Float[Array, " 31"], Int[Array, ""]]:
    """Every DOF searched once more together, scored on the whole body (``body_refine``; not in the paper): one
    PSO of ``body_particles`` over the 31 DOFs from ``pose`` (particle 0), box the hierarchy's A = 2 box ×
    ``trunk_inertia`` / 2. The coupled moves no single step makes (RESULTS §20: the whole-body searches, APF and
    flat PSO, hold the punches and kicks the hierarchies lose); with ``prior``, its penalty is added to the
    fitness the swarm minimises (the library's candidates are picked on the fitness alone). Returns the pose and
    the evaluations."""
    m, cams, obs, hier = problem.model, problem.cameras, problem.observations, problem.hierarchy
    body = m.body
    A = params.trunk_inertia
    box, bounds = _refine_box(params, dof_half_ranges(hier), body.lower, body.upper, pose)

    def fn(X, _):
        f = swarm_fitness(m, cams, obs, X, None, config.fitness)
        return f if prior is None else f + prior.penalty(X)

    n_limbs = len(limbs.LIMBS)
    library = config.limb_hypotheses and config.body_particles > n_limbs  # static
    extra = jnp.int32(0)
    if library:
        # each limb's best library configuration (`apsojax.limbs`), where it beats ``pose`` on the whole body,
        # is particle 1 + limb, the bounds widened to contain it (as the velocity particle's are)
        cands, limb = limbs.candidates(pose, body.lower, body.upper)
        f = swarm_fitness(m, cams, obs, jnp.concatenate([pose[None], cands]), None, config.fitness)
        f = jnp.where(jnp.isnan(f), jnp.inf, f)  # a NaN (never expected) must not win argmin nor hide a limb
        per_limb = jnp.where(limb[None, :] == jnp.arange(n_limbs)[:, None], f[None, 1:], jnp.inf)
        best = jnp.argmin(per_limb, axis=1)
        use = per_limb[jnp.arange(n_limbs), best] < f[0]
        hyp = cands[best]
        bounds = pso.Bounds(
            jnp.minimum(bounds.lower, jnp.min(jnp.where(use[:, None], hyp, jnp.inf), axis=0)),
            jnp.maximum(bounds.upper, jnp.max(jnp.where(use[:, None], hyp, -jnp.inf), axis=0)),
        )
        extra = jnp.int32(f.shape[0])
    swarm = pso.init_swarm(key, pose, box, bounds, config.body_particles, include_centre=True)
    if library:
        seeded = swarm.x.at[1 : 1 + n_limbs].set(jnp.where(use[:, None], hyp, swarm.x[1 : 1 + n_limbs]))
        swarm = swarm._replace(x=seeded)
    sol = pso.minimise(fn, pso.PSO(params.pso.with_inertia(A), config.max_iterations), swarm, bounds)
    return sol.x, sol.n_evaluations + extra


class _Pass(NamedTuple):
    """The carry of the passes loop (pass 0: the frame's search; pass 1: the recovery search)."""

    i: Int[Array, ""]
    pose: Float[Array, " 31"]
    f: Float[Array, ""]
    out: StepOutputs
    evaluations: Int[Array, ""]
    lost: Bool[Array, ""]
    recovered: Bool[Array, ""]
    z: Float[Array, ""]


def track_frame(
    problem: Problem, params: TrackerParams, state: TrackState, config: TrackerConfig
) -> tuple[TrackState, FrameRecord]:
    """Estimate one frame's pose from ``state`` (the previous frame's). Pure; jit/vmap it."""
    body, hier, fcfg = problem.model.body, problem.hierarchy, config.fitness
    m, cams, obs = problem.model, problem.cameras, problem.observations
    adaptive_mode = config.method == "apso"
    use_partial = config.partial and fcfg.sampler == "2d" and hier.n_steps > 1
    k_frame = jax.random.fold_in(state.key, state.frame)
    mem, seen, last = state.memory, state.frame > 0, state.pose
    band = lambda p: torso_band(cams, obs, joint_positions(body, p), params.anchor_radius)  # noqa: E731
    # the anchor's centroid: of every silhouette sample, or (anchor="torso") of those in the last estimate's
    # trunk band; the memory keeps this frame's with the band of its final estimate, so the shift compares
    # two frames' centroids through one band
    centroid, centroid_ok = silhouette_centroid(cams, obs, band(last) if config.anchor == "torso" else None)
    centre = body.clip(_predict(config, params, state, centroid, centroid_ok))
    guard = config.predict != "none" or config.anchor != "none"  # particle 1 on the last estimate
    roots, roots_ok = _anchor_hypotheses(state, centroid, centroid_ok)
    velocity_particle = config.particles >= 6  # particle 4 on the constant-velocity hypothesis
    moved = body.clip(velocity_hypothesis(state, params.velocity_gain))
    root_particles = config.anchor != "none" and config.particles >= 6  # particles 2, 3 on `roots`
    on0, on1 = adaptive.online_thresholds(mem.quality, seen, params.stats)
    tau0, tau1 = jnp.where(params.online, on0, params.tau0), jnp.where(params.online, on1, params.tau1)
    grow = params.box_growth * mem.error
    anchored = centroid_ok & (mem.centroid_ok > 0)
    anchor = lambda p: p.at[:3].set(jnp.where(anchored, centroid + mem.offset, p[:3]))  # noqa: E731
    # the recovery pass widens the boxes of the steps that move the root (the limbs keep their A = 2 boxes)
    root_step = jnp.any(hier.dof_valid & (hier.dof_index < 6), axis=1)

    def hierarchy_pass(start_pose, levels, scales, salt, prior: MotionPrior):
        def step(pose, xs: StepInputs):
            lower = jnp.where(xs.dof_valid, body.lower[xs.dof_index], 0.0)
            upper = jnp.where(xs.dof_valid, body.upper[xs.dof_index], 0.0)
            data = _step_fitness(problem, pose, xs, fcfg, use_partial)
            step_prior = prior.on(xs.dof_index, xs.dof_valid)
            fn = lambda X, k: data(X, k) + step_prior.penalty(X)  # noqa: E731
            full = xs.half_range * params.range_scale * xs.scale  # the A = 2 box
            floor = jnp.where(xs.dof_valid, jnp.minimum(grow[xs.dof_index], params.box_cap * full), 0.0)

            def search(level, x_centre, key) -> adaptive.Search:
                # level 3 (APSO's escape search): w2 with the A = 2 box × escape_scale
                A = params.levels[jnp.minimum(level, adaptive.TOP_LEVEL)] if adaptive_mode else params.hpso_inertia
                wide = jnp.where(level > adaptive.TOP_LEVEL, params.escape_scale, 1.0)
                box = jnp.maximum(full * (A / 2.0) * wide, floor)
                # the search bounds: the joint limits, narrowed to `bound_factor` boxes around the centre
                reach = jnp.where(box > 0, params.bound_factor * box, 0.0)  # (inf × a pinned 0 would be NaN)
                bounds = pso.Bounds(jnp.maximum(lower, x_centre - reach), jnp.minimum(upper, x_centre + reach))
                if velocity_particle:
                    on = params.velocity_gain > 0
                    hyp, bounds = _velocity_particle(moved, xs.dof_index, xs.dof_valid, bounds, on)
                swarm = pso.init_swarm(key, x_centre, box, bounds, config.particles, include_centre=True)
                if guard:
                    alt = jnp.clip(jnp.where(xs.dof_valid, last[xs.dof_index], 0.0), bounds.lower, bounds.upper)
                    swarm = swarm._replace(x=swarm.x.at[1].set(alt))
                if velocity_particle:
                    swarm = swarm._replace(x=swarm.x.at[4].set(jnp.where(on, hyp, swarm.x[4])))
                if root_particles:
                    # the root position steps: particles 2 and 3 on the centroid's root hypotheses, the other
                    # DOFs of those particles where the swarm put them
                    is_root = xs.dof_valid & (xs.dof_index < 3) & roots_ok
                    hyp = roots[:, jnp.clip(xs.dof_index, 0, 2)]
                    hyp = jnp.clip(jnp.where(is_root, hyp, swarm.x[2:4]), bounds.lower, bounds.upper)
                    swarm = swarm._replace(x=swarm.x.at[2:4].set(hyp))
                solver = pso.PSO(params.pso.with_inertia(A), config.max_iterations)
                sol = pso.minimise(fn, solver, swarm, bounds)
                return adaptive.Search(sol.x, sol.f, sol.n_evaluations, sol.result)

            start = jnp.where(xs.dof_valid, pose[xs.dof_index], 0.0)
            key = jax.random.fold_in(k_frame, xs.step)
            if adaptive_mode:
                top = jnp.where(params.escape_scale > 1.0, adaptive.TOP_LEVEL + 1, adaptive.TOP_LEVEL)
                best, repeats = adaptive.search_with_repeats(search, start, xs.level, xs.tau1, key, top=top)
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
            tau0,
            tau1,
            levels,
            jnp.arange(hier.n_steps, dtype=jnp.int32) + salt,
            scales,
        )
        # partial evaluation: one scan per run of steps with the same static number of moving segments (the
        # hierarchy's `groups`); otherwise one scan over every step
        one = ((0,),) * hier.n_steps, ((True,),) * hier.n_steps
        groups = hier.groups if use_partial else ((0, hier.n_steps, *one),)
        pose, outs = start_pose, []
        for start, stop, seg_index, seg_valid in groups:
            xs = StepInputs(*(a[start:stop] for a in rows), jnp.asarray(seg_index, jnp.int32), jnp.asarray(seg_valid))
            pose, out = jax.lax.scan(step, pose, xs)
            outs.append(out)
        return pose, StepOutputs(*(jnp.concatenate(a) for a in zip(*outs)))

    whole = lambda poses: swarm_fitness(m, cams, obs, poses, None, fcfg)  # noqa: E731
    # NOTE (the lost-track test's false alarms, issue 9): the deviation of the whole-body fitness is estimated
    # from the run's own frames, so (a) the test waits `lost_warmup` frames (before, the deviation was the
    # 0.01 prior or one or two samples, and healthy early frames fired), and (b) the deviation has a floor
    # relative to the running mean (`lost_floor`; the absolute floor alone lets a steady run's deviation
    # shrink until float noise and small image changes fire). Measured on healthy tracks (example, walk02,
    # walk07; HPSO and APSO, 2 trials): the first-pass statistic reached z = 4.0-4.6 on frames of 12-26 mm
    # error (the fitness *level* rises for several frames with the images), so `lost_k` is 5; the 300 mm jump
    # of the tests gives z = 8.6-13.8.
    f_dev = jnp.maximum(jnp.maximum(mem.fitness.dev, params.stats.floor), params.lost_floor * jnp.abs(mem.fitness.mean))
    kp_hyp, kp_ok, start0, kp_evals = _keypoint_start(problem, config, centre)
    use_kp = config.keypoint_pose and obs.keypoints is not None  # static: off, the program is the one before
    h_all = dof_half_ranges(hier) * params.range_scale
    inv_h_all = jnp.where(h_all > 0, 1.0 / jnp.where(h_all > 0, h_all, 1.0), 0.0)
    trunk_on = config.trunk_refine != "none" and _last_trunk_step(hier) is not None  # static
    body_on = config.body_refine and hier.n_steps > 1  # static: a flat hierarchy already searches the whole body

    def one_pass(c: _Pass) -> _Pass:
        first = c.i == 0
        # recovery hypotheses around the first pass's estimate (evaluated, and counted, in the recovery pass)
        hyp = body.clip(
            jnp.stack(
                [
                    c.pose,
                    _swapped(c.pose, _LEGS),
                    _swapped(c.pose, _ARMS),
                    c.pose.at[8:20].set(0.0),
                    last,
                    centre,
                    anchor(c.pose),
                    anchor(last),
                    anchor(jnp.where(seen, mem.good, last)),
                ]
            )
        )
        if use_kp:  # the keypoints' pose (the centre itself where there is none: then never picked)
            hyp = jnp.concatenate([hyp, kp_hyp[None]])
        f_hyp = whole(hyp)
        if use_kp:
            f_hyp = f_hyp.at[-1].set(jnp.where(kp_ok, f_hyp[-1], jnp.inf))
        start = jnp.where(first, start0, hyp[jnp.argmin(f_hyp)])
        levels = jnp.where(first, state.level, adaptive.TOP_LEVEL)
        scale = jnp.where(first | ~root_step, jnp.float32(1.0), params.recover_scale)
        # the motion prior around the frame's start (first pass only: the recovery pass leaves the prediction)
        prior = MotionPrior(start0, inv_h_all, jnp.where(first, params.motion_prior, 0.0), params.prior_inv_c2)
        pose, out = hierarchy_pass(start, levels, scale, c.i * 1000, prior)
        refine_evals = jnp.int32(0)  # the trunk and whole-body searches after the hierarchy
        if trunk_on:
            k_trunk = jax.random.fold_in(k_frame, 999 + c.i)
            pose, refine_evals = trunk_search(problem, params, config, pose, k_trunk, prior)
        if body_on:
            k_body = jax.random.fold_in(k_frame, 1999 + c.i)
            pose, body_evals = body_search(problem, params, config, pose, k_body, prior)
            refine_evals = refine_evals + body_evals
        f = whole(pose[None])[0]
        z = jnp.where(seen, (f - mem.fitness.mean) / f_dev, 0.0)
        tested = state.frame >= params.lost_warmup
        is_lost = seen & tested & (z > params.lost_k)
        better = first | (f < c.f)
        pick = lambda new, old: jnp.where(better, new, old)  # noqa: E731
        best_f = pick(f, c.f)
        n_hyp = hyp.shape[0] - 1 + kp_ok.astype(jnp.int32) if use_kp else hyp.shape[0]
        evals = jnp.sum(out.evaluations) + refine_evals + 1 + jnp.where(first, kp_evals, n_hyp)
        return _Pass(
            c.i + 1,
            pick(pose, c.pose),
            best_f,
            jax.tree.map(pick, out, c.out),
            c.evaluations + evals,
            jnp.where(first, is_lost, c.lost),
            ~first & c.lost & ~(seen & ((best_f - mem.fitness.mean) / f_dev > params.lost_k)),
            jnp.where(first, z, c.z),
        )

    def more(c: _Pass):
        return (c.i == 0) | ((c.i == 1) & c.lost) if config.recover else c.i == 0

    S = hier.n_steps
    zi, zf = jnp.zeros(S, jnp.int32), jnp.zeros(S, jnp.float32)
    c0 = _Pass(
        jnp.int32(0),
        centre,
        jnp.float32(jnp.inf),
        StepOutputs(zf, zi, zi, zi, zi, zi),
        jnp.int32(0),
        *(jnp.bool_(False),) * 2,
        jnp.float32(0),
    )
    c = jax.lax.while_loop(more, one_pass, c0)
    pose, out, f_all = c.pose, c.out, c.f

    # the running statistics the next frame starts from
    if config.anchor == "torso":
        centroid, centroid_ok = silhouette_centroid(cams, obs, band(pose))
    r = params.motion_rate
    v_new, v_old = pose - last, last - state.previous
    new_mem = Memory(
        adaptive.running_update(mem.quality, out.quality, seen, params.stats),
        adaptive.running_update(mem.fitness, f_all, seen, params.stats),
        (1 - r) * mem.ar_xy + r * v_new * v_old,
        (1 - r) * mem.ar_xx + r * v_old * v_old,
        (1 - r) * mem.error + r * jnp.abs(pose - centre),
        jnp.where(centroid_ok, centroid, mem.centroid),
        jnp.where(
            centroid_ok & (~c.lost | c.recovered),
            jnp.where(mem.centroid_ok > 0, (1 - r) * mem.offset + r * (pose[:3] - centroid), pose[:3] - centroid),
            mem.offset,
        ),
        jnp.where(~c.lost | c.recovered, pose, jnp.where(seen, mem.good, last)),
        jnp.maximum(mem.centroid_ok, centroid_ok.astype(jnp.float32)),
    )
    record = FrameRecord(
        pose,
        joint_positions(body, pose),
        f_all,
        out.quality,
        out.start_level,
        out.repeats,
        c.evaluations,
        out.result,
        out.next_level,
        view_weights(problem.observations) > 0,
        c.lost,
        c.recovered,
        c.z,
        new_mem.flat(),
    )
    return TrackState(pose, last, out.next_level, state.key, state.frame + 1, new_mem), record
