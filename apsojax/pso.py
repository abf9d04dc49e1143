"""Particle swarm optimisation with an exponentially decaying inertia weight.

PSO is due to Kennedy & Eberhart (1995), "Particle swarm optimization", Proc. IEEE ICNN; the inertia weight to
Shi & Eberhart (1998), "A modified particle swarm optimizer", Proc. IEEE ICEC. The update and the inertia
schedule follow Ivekovic, John & Trucco (2010), §3, eq. 1 and 2:

    v ← w_k v + φ1 (p − x) + φ2 (g − x),    x ← x + v,                    (eq. 1)
    w_k = A exp(−k Δα),   k = 0, 1, …, while w_k > stop,                   (eq. 2)

with φ = c U[0, 1] drawn afresh per particle and per dimension, p the particle's personal best, g the swarm's
global best.

One solver shape (as optimistix's `_iterate.py`): the configuration lives on the solver object (`PSO`: its
coefficients `params`, arrays, and the static cap `max_iterations`), and `init`, `step` and `terminate` all
take ``(fn, state, args, bounds)``; `minimise` is the one driver loop (`lax.while_loop`) and returns a
`PSOSolution` with a result code (`RESULTS`). The trip count depends on the (possibly traced) starting inertia
`A`, so the adaptive scheme can change `A` frame by frame, or vmap over it, without recompiling.

The fitness is a *batch* function ``fn(X, args) -> f`` mapping the whole swarm ``X`` of shape
``(particles, dims)`` to ``(particles,)``; vmap a per-particle fitness inside it (or use `minimise_box`, which
does this for you). `PSOMinimiser` adapts the same algorithm to `optimistix.minimise`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray, PyTree, Scalar

__all__ = [
    "DEFAULT_DELTA_ALPHA",
    "RESULTS",
    "PSO",
    "Bounds",
    "Swarm",
    "PSOMinimiser",
    "PSOParams",
    "PSOSolution",
    "SwarmState",
    "init_swarm",
    "minimise",
    "minimise_box",
    "n_iterations",
]

# Δα = ln(10 A)/C with A = 2 and C = 60 inertia values (Ivekovic et al. 2010, §3 and §7).
DEFAULT_DELTA_ALPHA: float = math.log(20.0) / 60.0

# NOTE: the count ln(A/stop)/Δα is an exact integer for the paper's A = 2 (60), but rounding can put it a few
# float32 ulps (~1e-5 at 60) above the integer, which `ceil` would turn into an extra iteration. A w_k within
# this many iterations' worth of `stop` is treated as having reached it. 1e-4 is above float32 rounding for
# counts up to ~1000 and far below any real schedule's resolution.
_COUNT_TOLERANCE = 1e-4
# Keeps the float → int cast defined when Δα is 0 or tiny (a count of "forever").
_COUNT_CAP = 2**30

FitnessFn = Callable[[Float[Array, "particles dims"], Any], Float[Array, " particles"]]


class RESULTS(enum.IntEnum):
    """How a search ended (stored as int32 on the device: in `PSOSolution.result`, per step in the tracker's
    records)."""

    successful = 0  # the inertia schedule ran to its end (eq. 2)
    max_iterations_reached = 1  # cut short by the solver's static `max_iterations`


def n_iterations(inertia_start: ArrayLike, delta_alpha: ArrayLike, inertia_stop: ArrayLike) -> Int[Array, ""]:
    """Number of swarm moves the schedule w_k = A exp(−k Δα) makes before w falls to `stop`.

    This is the number of k = 0, 1, … with w_k > stop, i.e. `ceil(ln(A/stop)/Δα)`, where a w_k equal to `stop`
    up to rounding counts as having reached it. With the default Δα = ln(20)/60 and stop = 0.1: A = 2 → 60,
    A = 1.2 → 50, A = 0.5 → 33; A ≤ stop → 0. Works on Python numbers and on traced arrays.
    """
    ratio = jnp.log(jnp.asarray(inertia_start) / inertia_stop) / delta_alpha
    ratio = jnp.where(jnp.isnan(ratio), 0.0, ratio)
    count = jnp.ceil(jnp.clip(ratio - _COUNT_TOLERANCE, 0.0, _COUNT_CAP))
    return count.astype(jnp.int32)


class PSOParams(eqx.Module):
    """Coefficients of the swarm; all arrays, so changing or vmapping them never recompiles.

    **Arguments:**

    - `c1`, `c2`: cognitive and social acceleration, φ = c U[0, 1]. The paper's 2.0.
    - `inertia_start`: A in eq. 2, the first inertia weight (2.0, 1.2 or 0.5 in the paper).
    - `delta_alpha`: the constant step Δα of eq. 2. Default ln(20)/60.
    - `inertia_stop`: the search stops once the inertia would fall to this value. Default 0.1.
    - `vmax_fraction`: velocity clamp |v_d| ≤ fraction·(upper_d − lower_d), a scalar or one per dimension;
      `inf` (default) means no clamp, as in the paper.
    """

    c1: Float[Array, ""] = eqx.field(default=2.0, converter=jnp.asarray)
    c2: Float[Array, ""] = eqx.field(default=2.0, converter=jnp.asarray)
    inertia_start: Float[Array, ""] = eqx.field(default=2.0, converter=jnp.asarray)
    delta_alpha: Float[Array, ""] = eqx.field(default=DEFAULT_DELTA_ALPHA, converter=jnp.asarray)
    inertia_stop: Float[Array, ""] = eqx.field(default=0.1, converter=jnp.asarray)
    vmax_fraction: Float[Array, "*dims"] = eqx.field(default=math.inf, converter=jnp.asarray)

    def with_inertia(self, inertia_start) -> "PSOParams":
        """The same coefficients with another starting inertia A (traced values welcome)."""
        return eqx.tree_at(lambda p: p.inertia_start, self, jnp.asarray(inertia_start, jnp.float32))


class Bounds(NamedTuple):
    """Per-dimension search bounds (scalars broadcast); ``lower == upper`` pins a dimension."""

    lower: Float[ArrayLike, "*dims"]
    upper: Float[ArrayLike, "*dims"]


class Swarm(NamedTuple):
    """An initial swarm: positions, velocities (``(particles, dims)``) and the key for its moves."""

    x: Float[Array, "particles dims"]
    v: Float[Array, "particles dims"]
    key: PRNGKeyArray


class SwarmState(eqx.Module):
    """The swarm between two moves.

    `iteration` is the number of moves made so far (k of eq. 2 for the next move); `n_evaluations` counts every
    particle evaluation, the initial swarm's included. `key` is never consumed: move k's random numbers are a
    function of (key, k) (see `_uniforms`).
    """

    x: Float[Array, "particles dims"]
    v: Float[Array, "particles dims"]
    pbest_x: Float[Array, "particles dims"]
    pbest_f: Float[Array, " particles"]
    gbest_x: Float[Array, " dims"]
    gbest_f: Float[Array, ""]
    iteration: Int[Array, ""]
    n_evaluations: Int[Array, ""]
    key: PRNGKeyArray


class PSOSolution(eqx.Module):
    """What `minimise` returns.

    - `x`, `f`: the global best position and its fitness.
    - `result`: a `RESULTS` code (int32): `successful`, or `max_iterations_reached` when the solver's cap
      stopped the loop before the schedule did.
    - `n_iterations`: swarm moves made (60 for A = 2 with the defaults).
    - `n_evaluations`: particle evaluations, `particles × (n_iterations + 1)`: the initial swarm is evaluated
      too. (The paper's "7200 evaluations per frame" = 12 hierarchy steps × 10 particles × 60 counts only the
      moves.)
    - `state`: the final `SwarmState`.
    """

    x: Float[Array, " dims"]
    f: Float[Array, ""]
    result: Int[Array, ""]
    n_iterations: Int[Array, ""]
    n_evaluations: Int[Array, ""]
    state: SwarmState


def _as_float(a: ArrayLike) -> Array:
    a = jnp.asarray(a)
    return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(float)


def _clean(f: Array) -> Array:
    # NaN compares false with everything but `argmin` picks it as the minimum: make it +inf so it can never
    # become a personal or global best.
    return jnp.where(jnp.isnan(f), jnp.inf, f)


def _evaluate(fn: FitnessFn, x: Array, args: Any) -> Array:
    f = fn(x, args)
    if not hasattr(f, "shape") or f.shape != x.shape[:1] or not jnp.issubdtype(f.dtype, jnp.floating):
        raise ValueError(
            f"fitness function must map a swarm of shape (particles, dims) = {x.shape} to floating-point fitness "
            f"of shape ({x.shape[0]},); got {getattr(f, 'shape', type(f))} {getattr(f, 'dtype', '')}."
        )
    return _clean(f)


def _inertia(iteration: Int[Array, ""], params: PSOParams, dtype) -> Float[Array, ""]:
    """w_k = A exp(−k Δα) for move k (eq. 2)."""
    return params.inertia_start * jnp.exp(-iteration.astype(dtype) * params.delta_alpha)


def _uniforms(key: PRNGKeyArray, iteration: Int[Array, ""], shape: tuple[int, ...], dtype, max_moves: int) -> Array:
    """U[0, 1) numbers of ``shape`` for move ``iteration``: a function of (key, iteration) alone.

    # NOTE: measured in experiments/bench_pso.py, random numbers were ~90% of a move's cost on CPU:
    # `jax.random.uniform` hashes once per number (partitionable threefry) inside a rolled loop. For threefry
    # keys, move k instead hashes the counters k·n .. k·n + n − 1 with one `threefry_2x32` call (each hash
    # gives 2 words): 7.6 -> 2.6 µs per move at the tracker's 10 particles × 3 DOFs. Other key types, and
    # counts that would wrap 2³², fall back to `uniform(fold_in(key, k))`.
    """
    n = math.prod(shape)
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    threefry = str(jax.random.key_impl(key)) == "threefry2x32" if typed else key.shape == (2,)
    if not threefry or n * (max_moves + 1) >= 2**32:
        return jax.random.uniform(jax.random.fold_in(key, iteration), shape, dtype)
    kd = jax.random.key_data(key) if typed else key
    counts = jnp.arange(n, dtype=jnp.uint32) + iteration.astype(jnp.uint32) * jnp.uint32(n)
    bits = jax.extend.random.threefry_2x32((kd[0], kd[1]), counts)
    # the 23 high bits as the mantissa of a float in [1, 2), minus 1: `jax.random.uniform`'s own mapping
    u = jax.lax.bitcast_convert_type((bits >> 9) | jnp.uint32(0x3F800000), jnp.float32) - 1.0
    return u.reshape(shape).astype(dtype)


def _move(state: SwarmState, params: PSOParams, lower: Array, upper: Array, max_moves: int):
    """Positions and velocities after one move (eq. 1), with the damping wall at the bounds."""
    shape, dtype = state.x.shape, state.x.dtype
    # every random number the move needs (φ1, φ2 and the wall's fractions) in one draw
    u = _uniforms(state.key, state.iteration, (3, *shape), dtype, max_moves)
    v = (
        _inertia(state.iteration, params, dtype) * state.v
        + params.c1 * u[0] * (state.pbest_x - state.x)
        + params.c2 * u[1] * (state.gbest_x - state.x)
    )
    width = upper - lower
    # NOTE: `inf * 0` would be NaN for a pinned dimension with no clamp; keep it `inf`.
    vmax = jnp.where(jnp.isinf(params.vmax_fraction), jnp.inf, params.vmax_fraction * width)
    v = jnp.clip(v, -vmax, vmax)
    x_free = state.x + v
    # NOTE: the bounds are a damping wall (cf. Huang & Mohan 2005, "A hybrid boundary condition for robust
    # particle swarm optimization"); the paper (§3) is silent. A coordinate that would cross a bound rebounds
    # inside by a random fraction r ~ U[0, 1) of its overshoot and its velocity is reversed and scaled by the
    # same r (the position is clipped should the rebound cross the whole box). Measured on spheres with the
    # optimum uniform in [-1, 1]^D, 10 particles, the paper's schedule, 500 seeds: an absorbing wall (stop on
    # the wall, zero the velocity) gets within 1e-2 in 80% of 3-D and ~20% of 6-D runs, because a dimension
    # whose particles and bests all land on the wall freezes there (p = g = x, v = 0); plain reflection keeps
    # the large w > 1 velocities and does little better; the damping wall gets 100% (3-D) and ~60% (6-D).
    overshoot = x_free - jnp.clip(x_free, lower, upper)
    outside = overshoot != 0
    x = jnp.clip(x_free - (1.0 + u[2]) * overshoot, lower, upper)
    v = jnp.where(outside, -u[2] * v, v)
    v = jnp.where(width > 0, v, jnp.zeros_like(v))  # a pinned dimension never moves
    return x, v


def _fold(state: SwarmState, x: Array, v: Array, f: Array, moved) -> tuple[SwarmState, Array, Array]:
    """Fold a freshly evaluated swarm into the bests; strict `<` keeps the old best on ties. ``moved`` (a bool,
    or a traced one): the swarm was moved, so the move count rises."""
    improved = f < state.pbest_f
    best = jnp.argmin(f)
    gbest_improved = f[best] < state.gbest_f
    new = SwarmState(
        x=x,
        v=v,
        pbest_x=jnp.where(improved[:, None], x, state.pbest_x),
        pbest_f=jnp.where(improved, f, state.pbest_f),
        gbest_x=jnp.where(gbest_improved, x[best], state.gbest_x),
        gbest_f=jnp.where(gbest_improved, f[best], state.gbest_f),
        iteration=state.iteration + jnp.asarray(moved, jnp.int32),
        n_evaluations=state.n_evaluations + x.shape[0],
        key=state.key,
    )
    return new, gbest_improved, best


def _unevaluated(swarm: Swarm) -> SwarmState:
    x = _as_float(swarm.x)
    v = jnp.asarray(swarm.v, dtype=x.dtype)
    if x.ndim != 2 or v.shape != x.shape:
        raise ValueError(f"x and v must both have shape (particles, dims); got {x.shape} and {v.shape}.")
    inf = jnp.full(x.shape[:1], jnp.inf, x.dtype)
    zero = jnp.array(0, jnp.int32)
    return SwarmState(x, v, x, inf, x[0], inf[0], zero, zero, swarm.key)


class PSO(eqx.Module):
    """The inertia-weight PSO of §3 as a solver: configuration on the object, one signature for its methods.

    **Arguments:**

    - `params`: a `PSOParams` (arrays; may be traced).
    - `max_iterations`: static cap on the number of moves (a safety net: a search it cuts short ends with
      `RESULTS.max_iterations_reached`).
    """

    params: PSOParams = eqx.field(default_factory=PSOParams)
    max_iterations: int = eqx.field(default=1000, static=True)

    def init(self, fn: FitnessFn, state: Swarm, args: PyTree, bounds: Bounds) -> SwarmState:
        """Evaluate the initial swarm (clipped to the bounds, so every evaluated position is feasible) and
        make it the personal bests."""
        lower, upper = jnp.asarray(bounds.lower), jnp.asarray(bounds.upper)
        s = _unevaluated(state)
        x = jnp.clip(s.x, lower, upper)
        return _fold(s, x, s.v, _evaluate(fn, x, args), moved=False)[0]

    def step(self, fn: FitnessFn, state: SwarmState, args: PyTree, bounds: Bounds) -> SwarmState:
        """One move of the swarm (eq. 1 with w_k of eq. 2), then one evaluation of it."""
        lower, upper = jnp.asarray(bounds.lower), jnp.asarray(bounds.upper)
        x, v = _move(state, self.params, lower, upper, self.max_iterations)
        return _fold(state, x, v, _evaluate(fn, x, args), moved=True)[0]

    def terminate(self, fn: FitnessFn, state: SwarmState, args: PyTree, bounds: Bounds):
        """(done, result): done once the schedule is exhausted or `max_iterations` moves were made."""
        p = self.params
        finished = state.iteration >= n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop)
        done = finished | (state.iteration >= self.max_iterations)
        result = jnp.where(finished, RESULTS.successful, RESULTS.max_iterations_reached).astype(jnp.int32)
        return done, result


def minimise(fn: FitnessFn, solver: PSO, swarm: Swarm, bounds: Bounds, *, args: PyTree = None) -> PSOSolution:
    """Minimise `fn` with `solver` from the initial `swarm` (see `init_swarm`) within `bounds`.

    The one driver loop: `solver.init`'s evaluation, then `solver.step` until `solver.terminate`. Not jitted; wrap
    the call in `jax.jit`/`eqx.filter_jit`, or vmap it. NaN fitness counts as +inf.
    """
    # NOTE: the schedule's length is computed once here, not in every trip's condition (a log and a ceil per
    # move); `solver.terminate` gives the same answer and the result code at the end.
    # NOTE (compile time): the initial evaluation is the loop's first trip (the move it computes is discarded),
    # so `fn` is traced once per search, not twice (`solver.init`, then `solver.step` in the loop): the
    # tracker's frame program holds a dozen searches, and each copy of the fitness is seconds of XLA
    # compilation. The same operations on the same values as `init` then `step`s (tests/test_pso.py).
    p = solver.params
    n_moves = jnp.minimum(n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop), solver.max_iterations)
    lower, upper = jnp.asarray(bounds.lower), jnp.asarray(bounds.upper)
    s0 = _unevaluated(swarm)
    s0 = eqx.tree_at(lambda t: t.x, s0, jnp.clip(s0.x, lower, upper))  # as `init` evaluates it

    def trip(c):
        s, started = c
        x, v = _move(s, p, lower, upper, solver.max_iterations)
        x, v = jnp.where(started, x, s.x), jnp.where(started, v, s.v)
        return _fold(s, x, v, _evaluate(fn, x, args), moved=started)[0], jnp.bool_(True)

    state, _ = jax.lax.while_loop(lambda c: ~c[1] | (c[0].iteration < n_moves), trip, (s0, jnp.bool_(False)))
    _, result = solver.terminate(fn, state, args, bounds)
    return PSOSolution(state.gbest_x, state.gbest_f, result, state.iteration, state.n_evaluations, state)


def init_swarm(
    key: PRNGKeyArray,
    centre: Float[ArrayLike, " dims"],
    half_range: Float[ArrayLike, "*dims"],
    bounds: Bounds,
    n_particles: int,
    *,
    include_centre: bool = False,
) -> Swarm:
    """An initial swarm uniform in the box `centre ± half_range`, clipped to the bounds.

    Velocities are uniform in `±half_range` (zero in pinned dimensions), so the first move can cross the whole
    initial box. With `include_centre=True` particle 0 sits exactly on `centre` (clipped), so the search can
    never end worse than its starting point, e.g. the previous frame's pose when tracking. The moves' key is
    ``fold_in(key, 1)``; the positions and velocities are drawn from ``fold_in(key, 0)``.
    """
    centre = _as_float(centre)
    lower, upper = jnp.asarray(bounds.lower), jnp.asarray(bounds.upper)
    if centre.ndim != 1:
        raise ValueError(f"centre must have shape (dims,); got {centre.shape}.")
    half_range = jnp.asarray(half_range, dtype=centre.dtype)
    unit = jax.random.uniform(jax.random.fold_in(key, 0), (2, n_particles, centre.shape[0]), centre.dtype, -1.0, 1.0)
    unit_x = unit[0].at[0].set(0.0) if include_centre else unit[0]
    x0 = jnp.clip(centre + unit_x * half_range, lower, upper)
    v0 = jnp.where(upper <= lower, 0.0, unit[1] * half_range)
    return Swarm(x0, v0, jax.random.fold_in(key, 1))


def minimise_box(
    fn: Callable[[Float[Array, " dims"], Any], Float[Array, ""]],
    lower: Float[ArrayLike, " dims"],
    upper: Float[ArrayLike, " dims"],
    key: PRNGKeyArray,
    n_particles: int = 10,
    *,
    solver: PSO | None = None,
    args: PyTree = None,
) -> PSOSolution:
    """Minimise a scalar `fn(x, args)` over the finite box `[lower, upper]`.

    Vmaps `fn` over the swarm and starts it uniformly in the box (`init_swarm` around the midpoint with half
    the width), velocities uniform in ± half the width.
    """
    lower = _as_float(lower)
    upper = jnp.asarray(upper, dtype=lower.dtype)
    if lower.ndim != 1 or upper.shape != lower.shape:
        raise ValueError(f"lower and upper must have the same shape (dims,); got {lower.shape}, {upper.shape}.")
    bounds = Bounds(lower, upper)
    swarm = init_swarm(key, (lower + upper) / 2, (upper - lower) / 2, bounds, n_particles)
    return minimise(jax.vmap(fn, in_axes=(0, None)), PSO() if solver is None else solver, swarm, bounds, args=args)


class _PSOMinimiserState(eqx.Module):
    # NOTE: `swarm.key` holds raw key data: optimistix's `throw=True` passes the solver state through a
    # `pure_callback`, which rejects typed PRNG key arrays.
    swarm: SwarmState
    aux: PyTree  # the auxiliary output of `fn` at the global best


class PSOMinimiser(optx.AbstractMinimiser):
    """The same PSO as an `optimistix` minimiser: `optx.minimise(fn, PSOMinimiser(...), y0)`.

    `y0` (an array of any shape) is the swarm's centre: the swarm starts uniform in `y0 ± half_range` clipped
    to the bounds (`init_swarm`, with particle 0 on `y0`), and `fn(y, args)` is a scalar fitness, vmapped over
    the swarm. One optimistix step is one move; the solve ends when the inertia schedule does (pass
    `max_steps` ≥ the schedule's length). `sol.value` is the global best; `sol.stats` adds `n_evaluations` and
    `gbest_f`; `sol.state.swarm` is the final `SwarmState` (its `key` as raw key data). `rtol`, `atol` and
    `norm` are required by optimistix but unused: PSO stops on its schedule.

    **Arguments:**

    - `key`: PRNG key for the initial swarm and the moves.
    - `lower`, `upper`, `half_range`: bounds and initial box, broadcastable to `y0`'s shape.
    - `n_particles`: swarm size (static).
    - `params`: a `PSOParams` (default: the paper's).
    """

    key: PRNGKeyArray
    lower: Array = eqx.field(converter=jnp.asarray)
    upper: Array = eqx.field(converter=jnp.asarray)
    half_range: Array = eqx.field(converter=jnp.asarray)
    n_particles: int = eqx.field(default=10, static=True)
    params: PSOParams = eqx.field(default_factory=PSOParams)
    rtol: float = 0.0
    atol: float = 0.0
    norm: Callable[[PyTree], Scalar] = optx.max_norm

    def _flat_bounds(self, y: Array) -> tuple[Array, Array, Array]:
        return tuple(
            jnp.broadcast_to(b, y.shape).reshape(-1).astype(y.dtype) for b in (self.lower, self.upper, self.half_range)
        )

    def _typed_key(self) -> bool:
        return jnp.issubdtype(self.key.dtype, jax.dtypes.prng_key)

    def _store_key(self, key: PRNGKeyArray) -> Array:
        return jax.random.key_data(key) if self._typed_key() else key

    def _load_key(self, data: Array) -> PRNGKeyArray:
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(self.key)) if self._typed_key() else data

    def _evaluate(self, fn, x: Array, shape: tuple[int, ...], args: PyTree):
        f, aux = jax.vmap(lambda xi: fn(xi.reshape(shape), args))(x)
        return _clean(f), aux

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _PSOMinimiserState:
        if not isinstance(y, jax.Array):
            raise ValueError("PSOMinimiser needs y0 to be a single array, not a pytree.")
        lower, upper, half_range = self._flat_bounds(y)
        swarm = init_swarm(
            self.key, y.reshape(-1), half_range, Bounds(lower, upper), self.n_particles, include_centre=True
        )
        s = _unevaluated(swarm)
        x = jnp.clip(s.x, lower, upper)
        f0, aux = self._evaluate(fn, x, y.shape, args)
        s, _, best = _fold(s, x, s.v, f0, moved=False)
        s = eqx.tree_at(lambda t: t.key, s, self._store_key(s.key))
        return _PSOMinimiserState(s, jax.tree.map(lambda a: a[best], aux))

    def step(self, fn, y, args, options, state, tags):
        lower, upper, _ = self._flat_bounds(y)
        stored = state.swarm
        swarm = eqx.tree_at(lambda s: s.key, stored, self._load_key(stored.key))
        x, v = _move(swarm, self.params, lower, upper, 2**20)  # optimistix's max_steps is not known here
        f, aux_batch = self._evaluate(fn, x, y.shape, args)
        swarm, improved, best = _fold(stored, x, v, f, moved=True)
        aux = jax.tree.map(lambda new, old: jnp.where(improved, new[best], old), aux_batch, state.aux)
        return swarm.gbest_x.reshape(y.shape), _PSOMinimiserState(swarm, aux), aux

    def terminate(self, fn, y, args, options, state, tags):
        p = self.params
        done = state.swarm.iteration >= n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop)
        return done, optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        # The driver's `y` is y0 when the schedule is empty; the global best is always right.
        stats = {"n_evaluations": state.swarm.n_evaluations, "gbest_f": state.swarm.gbest_f}
        return state.swarm.gbest_x.reshape(y.shape), state.aux, stats
