"""One frame of an annealed particle filter as one XLA program (Deutscher, Blake & Reid 2000; Balan, Sigal &
Black 2005): the baseline PARSEC's bodytrack runs, on the same body, cameras and fitness as the PSO trackers.

Per frame, ``M = apf_layers`` annealing layers of ``N = apf_particles`` whole-body particles (31 DOF):

1. layer 0: ``N`` particles around the previous estimate, ``x + σ₀ ε`` (particle 0 is the estimate itself);
2. each layer's particles are weighted ``w ∝ exp(−β_m · fitness)``, with ``β_m`` found by bisection so that the
   particle survival rate ``(Σw)² / (N Σw²)`` is the target ``α`` (D&R's survival-rate rule);
3. the next layer resamples them (systematic resampling) and diffuses them with Gaussian noise, clipped to the
   joint limits: ``α`` times the layer's weighted particle covariance (``apf_noise="particles"``, D&R's
   adaptive diffusion, the default) or a fixed schedule whose variance shrinks by ``α`` per layer,
   ``σ_m = σ₀ α^{m/2}`` (``"schedule"``);
4. the estimate is the weighted mean of the last layer (``apf_estimate="mean"``, Balan et al. and bodytrack) or
   its fittest particle (``"best"``).

``M · N`` evaluations (plus 1: the estimate's own whole-body fitness, as the PSO frames count it); the default
10 × 843 = 8430 matches HPSO's 8426: 12 × 10 × 61 + its trunk search's 10 × 34 + its whole-body search's 20 × 34
+ the limb library's 85 (10 × 732, the hierarchy's 7320 alone, before session 12; 10 × 834 in session 12). The
loop over layers is a ``lax.scan`` and the bisection a ``lax.fori_loop``, so a frame compiles once per
configuration and trials are a ``vmap`` axis, as in `apsojax.track`; `apf_frame` has `track.track_frame`'s
signature and types, so the driver only dispatches.

# NOTE: choices the papers leave open (or this code makes differently), and why:
# * Fitness → weights: the Balan et al. fitness (edge + silhouette terms, each a mean squared difference in
#   [0, 1]) is their negative log-likelihood up to a scale, so ``w ∝ exp(−β f)``; the scale is absorbed by
#   ``β_m``, which the survival-rate rule sets per layer anyway. Weights are computed from ``f − min f``
#   normalised by its mean, so they never overflow, and the fittest particle always has weight 1 before
#   normalisation (no all-zero weights, no NaN).
# * Particles between frames: bodytrack resamples the previous frame's last weighted layer. Here the state
#   carries the estimate only (`TrackState` unchanged: the driver, records, resume and sharding need no special
#   case), and layer 0 is drawn around it with the widest noise σ₀. The previous frame's last layer is annealed
#   tight around that mean, so drawing around the mean loses little; it does lose a second mode the previous
#   frame kept alive (bodytrack's first layer also re-weights that layer on the new frame's images).
# * Noise: σ₀ per DOF = ``apf_spread × range_scale ×`` the hierarchy's half-range of that DOF (Table 2's
#   search boxes, `apsojax.hierarchy`); a DOF in no step is fixed. Measured on the example walk (frames 1-9,
#   one trial, 10 × 732): spread 0.05 / 0.1 / 0.15 / 0.25 / 0.5 gave 24.7 / 18.4 / 30.5 / 44.1 / 80.3 mm with
#   the particle covariance, and spread 0.1 / 0.05 gave 28.3 / 55.6 mm with the fixed schedule (HPSO: 18.9 mm):
#   732 particles cannot cover a wide 31-D prior, and the covariance lets each DOF shrink at its own pace.
# * Layers × particles at HPSO's 7320 evaluations, measured on the whole example walk (29 frames, 2 trials,
#   `apsojax track EXAMPLE --method apf --trials 2`): the default 10 × 732 23.7 ± 0.6 mm (worst frame 34 mm);
#   5 × 1464 75.4 mm (lost, worst 138 mm) and 20 × 366 39.4 mm (worst 58 mm) (both with the raw covariance
#   Cholesky of an earlier commit, same algorithm); at 10 × 732 the fixed schedule 68.7 ± 10.1 mm and the
#   "best" estimate 69.3 mm; HPSO 19.8 ± 1.0 mm (worst 26 mm). Each APF evaluation scores the whole body (no
#   partial evaluation), so a frame costs more time than HPSO's.
# * No motion model (bodytrack and Balan's APF use none either): the previous estimate is the prior's mean.
# * Records: APF has no steps, so the per-step fields are fill values: ``quality`` is the whole-body quality
#   ``2 − fitness`` in every step, ``start_level`` and ``next_level`` the state's levels (unchanged),
#   ``repeats`` 0 and ``result`` 0 (`pso.RESULTS.successful`: every layer runs, nothing is cut short).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from .body import N_DOF, joint_positions
from .fitness import swarm_fitness, view_weights
from .hierarchy import dof_half_ranges
from .track import FrameRecord, Problem, TrackerConfig, TrackerParams, TrackState

__all__ = ["apf_frame", "annealing_weights", "systematic_resample", "dof_half_ranges"]

BISECTION_STEPS = 40
"""Bisection steps on log β (over e^±12 times the inverse mean fitness gap: far beyond any survival rate)."""
_LOG_B = 12.0


def annealing_weights(fitness: Float[Array, " N"], survival) -> tuple[Float[Array, " N"], Float[Array, ""]]:
    """Normalised weights ``exp(−β f)`` with ``β`` set by bisection so the survival rate
    ``(Σw)² / (N Σw²)`` is ``survival`` (D&R 2000, §3); returns ``(weights, β)``. Non-finite fitness gets weight
    0; equal fitnesses give equal weights."""
    n = fitness.shape[0]
    ok = jnp.isfinite(fitness)
    f_min = jnp.min(jnp.where(ok, fitness, jnp.inf))
    gap = jnp.where(ok, fitness - f_min, 0.0)
    scale = jnp.sum(gap) / jnp.maximum(jnp.sum(ok, dtype=jnp.float32), 1.0)
    scale = jnp.where(scale > 0, scale, 1.0)
    d = jnp.where(ok, gap / scale, jnp.inf)  # the fittest particle: d = 0, weight 1

    def raw(log_b):
        return jnp.exp(-jnp.exp(log_b) * d)

    def rate(log_b):
        w = raw(log_b)
        return jnp.sum(w) ** 2 / (n * jnp.sum(w * w))

    def bisect(_, lo_hi):
        lo, hi = lo_hi
        mid = 0.5 * (lo + hi)
        above = rate(mid) > survival  # the rate falls as β grows
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, BISECTION_STEPS, bisect, (jnp.float32(-_LOG_B), jnp.float32(_LOG_B)))
    log_b = 0.5 * (lo + hi)
    w = raw(log_b)
    return w / jnp.sum(w), jnp.exp(log_b) / scale


def systematic_resample(key: PRNGKeyArray, weights: Float[Array, " N"]) -> Array:
    """Indices of ``N`` particles drawn by systematic resampling (one uniform offset, N even strata)."""
    n = weights.shape[0]
    cdf = jnp.cumsum(weights)
    u = (jax.random.uniform(key, ()) + jnp.arange(n, dtype=jnp.float32)) / n
    return jnp.minimum(jnp.searchsorted(cdf / cdf[-1], u, side="right"), n - 1)


def apf_frame(
    problem: Problem, params: TrackerParams, state: TrackState, config: TrackerConfig
) -> tuple[TrackState, FrameRecord]:
    """Estimate one frame's pose from ``state`` with the annealed particle filter. Pure; jit/vmap it.

    Layer m draws from ``fold_in(fold_in(state.key, state.frame), m)`` (split for resampling and noise)."""
    body, fcfg = problem.model.body, config.fitness
    n, n_layers = config.apf_particles, config.apf_layers
    k_frame = jax.random.fold_in(state.key, state.frame)
    sigma0 = dof_half_ranges(problem.hierarchy) * params.range_scale * params.apf_spread
    alpha = params.apf_survival

    def fitness(X):
        return swarm_fitness(problem.model, problem.cameras, problem.observations, X, None, fcfg)

    def noise(key, m):
        return (sigma0 * alpha ** (0.5 * jnp.asarray(m, jnp.float32))) * jax.random.normal(key, (n, N_DOF), jnp.float32)

    def particle_noise(key, X, w):
        # D&R's adaptive diffusion: Gaussian noise with α times the weighted covariance of the layer's particles.
        # Factored as the correlation matrix scaled by each DOF's std (mm and radians differ by 10⁴: a raw
        # float32 Cholesky would lose the small DOFs), with a little jitter for sets of fewer than 31 distinct
        # particles; a factor that is not finite falls back to the per-DOF stds.
        dX = X - jnp.sum(w[:, None] * X, axis=0)
        std = jnp.sqrt(jnp.sum(w[:, None] * dX * dX, axis=0) + (1e-3 * sigma0) ** 2 + 1e-12)
        z = dX / std
        corr = (w[:, None] * z).T @ z + 1e-4 * jnp.eye(N_DOF, dtype=jnp.float32)
        factor = std[:, None] * jnp.linalg.cholesky(corr)
        factor = jnp.where(jnp.all(jnp.isfinite(factor)), factor, jnp.diag(std))
        return jnp.sqrt(alpha) * jax.random.normal(key, (n, N_DOF), jnp.float32) @ factor.T

    X = body.clip(state.pose + noise(jax.random.fold_in(k_frame, 0), 0)).at[0].set(state.pose)
    f = fitness(X)

    def layer(carry, m):
        X, f = carry
        k_resample, k_noise = jax.random.split(jax.random.fold_in(k_frame, m))
        w, _ = annealing_weights(f, alpha)
        eps = particle_noise(k_noise, X, w) if config.apf_noise == "particles" else noise(k_noise, m)
        X = body.clip(X[systematic_resample(k_resample, w)] + eps)
        return (X, fitness(X)), None

    (X, f), _ = jax.lax.scan(layer, (X, f), jnp.arange(1, n_layers, dtype=jnp.int32))
    if config.apf_estimate == "best":
        pose = X[jnp.argmin(f)]
    else:
        w, _ = annealing_weights(f, alpha)
        pose = body.clip(jnp.sum(w[:, None] * X, axis=0))
    f_all = fitness(pose[None])[0]
    steps = state.level.shape[0]
    record = FrameRecord(
        pose,
        joint_positions(body, pose),
        f_all,
        jnp.full((steps,), 2.0 - f_all),
        state.level,
        jnp.zeros((steps,), jnp.int32),
        jnp.int32(n_layers * n + 1),
        jnp.zeros((steps,), jnp.int32),
        state.level,
        view_weights(problem.observations) > 0,
        jnp.bool_(False),  # no lost-track test or recovery pass in the APF baseline
        jnp.bool_(False),
        jnp.float32(0.0),
        state.memory.flat(),  # the running statistics pass through unchanged
    )
    return TrackState(pose, state.pose, state.level, state.key, state.frame + 1, state.memory), record
