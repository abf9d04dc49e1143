"""Benchmark: apsojax's PSO beside evosax's, and where apsojax's time per swarm move goes (issue 8, item 4).

    python experiments/bench_pso.py [--rounds 7] [--round-ms 30] [--fitness-us 20] [--pso REV|worktree|PATH]
                                    [--baseline 664b2cb]

Tables (markdown, on stdout):

1. **Comparators.** Sphere, Rosenbrock, Rastrigin, Ackley in 10 D with 40 particles × 500 moves, and the
   tracker's shape (10 particles × 60 moves, 3 D) on a sphere and on a synthetic fitness that costs about
   ``--fitness-us`` µs per swarm evaluation. One whole run of each optimiser is jitted: apsojax's
   ``pso.init_swarm`` + ``pso.minimise`` (schedule A = 2 → 0.1 stretched to exactly the move count:
   Δα = ln 20 / moves), and evosax's ``PSO`` (its default coefficients, no bounds) from the initial positions
   of ``init_swarm`` at 664b2cb, driven by ``lax.fori_loop`` over ``ask``/``tell``. Both spend
   particles × (moves + 1) fitness evaluations (checked). "fitness only" is the floor: the same number of
   swarm evaluations in a ``fori_loop``, each next swarm depending on the last fitness, no optimiser.
2. **Variants.** A local copy of ``pso.minimise`` as of 664b2cb (``_local_minimise``; its row "same result"
   says whether it is bit-identical to that revision's ``minimise``) with one cost removed at a time, then in
   combination; for each, the time per move, whether the result is bit-identical to the original, and counts
   from the compiled HLO of the loop (top-level ops in the loop's body and condition, nested while loops, and
   thunks run per move, nested loops counted by their trip count). On XLA:CPU jax lowers threefry as a
   *rolled* 5-trip while loop, so each ``jax.random`` call inside the loop is a nested loop of ~16 thunks × 5.

Timing: every function of a table is compiled first, then all are timed interleaved in this one process
(``--rounds`` rounds, the order rotated each round, blocked calls for ``--round-ms`` per function per round); a
cell shows the median over all calls (and the minimum in the variant tables). µs per move = time per run / moves
(the initial evaluation, the swarm initialisation and the call overhead included).

The apsojax versions benchmarked: ``--baseline`` (default 664b2cb, the revision issue 8 measured), ``--pso``
(default HEAD) and the working tree's ``apsojax/pso.py`` when it differs, each read as text (``git show``) and
loaded standalone, so an edit in progress cannot break the run; ``minimise`` may have 664b2cb's signature or
the restructured ``minimise(fn, PSO, Swarm, Bounds)``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------------------------
# Machine, commit, the apsojax module under test
# --------------------------------------------------------------------------------------------------------------
def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def commit() -> str:
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    return _git("rev-parse", "--short", "HEAD") + ("-dirty" if dirty else "")


def cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def machine() -> str:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{cpu_model()}, {cores} cores, {jax.devices()[0].platform}, jax {jax.__version__}, "
        f"python {platform.python_version()}"
    )


def pso_source(source: str) -> tuple[str, str]:
    """(text, label) of a pso.py: "worktree", a path, or a git revision (read with ``git show``)."""
    if source == "worktree":
        return (ROOT / "apsojax" / "pso.py").read_text(), "working-tree apsojax/pso.py (uncommitted)"
    if Path(source).is_file():
        return Path(source).read_text(), source
    rev = _git("rev-parse", "--short", source)
    return _git("show", f"{rev}:apsojax/pso.py") + "\n", f"apsojax/pso.py at {rev}"


def load_pso(text: str, name: str):
    """A pso.py's text loaded as a standalone module (it has no relative imports)."""
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


# --------------------------------------------------------------------------------------------------------------
# Problems
# --------------------------------------------------------------------------------------------------------------
def sphere(x, args=None):
    return jnp.sum(x * x, -1)


def rosenbrock(x, args=None):
    return jnp.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, -1)


def rastrigin(x, args=None):
    return 10.0 * x.shape[-1] + jnp.sum(x * x - 10.0 * jnp.cos(2 * jnp.pi * x), -1)


def ackley(x, args=None):
    d = x.shape[-1]
    return (
        -20.0 * jnp.exp(-0.2 * jnp.sqrt(jnp.sum(x * x, -1) / d))
        - jnp.exp(jnp.sum(jnp.cos(2 * jnp.pi * x), -1) / d)
        + 20.0
        + jnp.e
    )


def synthetic(n_terms: int, dims: int) -> Callable:
    """A smooth, moderately expensive batch fitness: |x|² + mean_j z_j²/(1 + z_j²), z = a_j·x + b_j.

    Cost ∝ particles × terms and, being branch-free, independent of the data. (A sin² version cost ~1.6× more
    per evaluation on a PSO's changing swarms than on the nearly fixed swarm of the floor loop: XLA:CPU's sin
    branches on its argument, so a fitness-only floor under-states such a fitness's cost inside a search.)
    """
    rng = np.random.default_rng(0)
    a = jnp.asarray(rng.normal(size=(dims, n_terms)), jnp.float32)
    b = jnp.asarray(rng.uniform(-1.0, 1.0, n_terms), jnp.float32)

    def fn(x, args=None):
        z = x @ a.astype(x.dtype) + b.astype(x.dtype)
        z2 = z * z
        return jnp.sum(x * x, -1) + jnp.mean(z2 / (1.0 + z2), -1)

    return fn


class Problem(NamedTuple):
    name: str
    fn: Callable
    dims: int
    lower: float
    upper: float
    particles: int
    moves: int


def fitness_call_us(fn: Callable, particles: int, dims: int, calls: int = 2000) -> float:
    """Median µs per swarm evaluation of `fn`, in a jitted loop whose next swarm depends on the last fitness."""

    @jax.jit
    def loop(x):
        def body(_, c):
            x, s = c
            f = fn(x)
            return x + 1e-7 * f[:, None], s + jnp.sum(f)

        return jax.lax.fori_loop(0, calls, body, (x, jnp.float32(0)))

    x = jnp.full((particles, dims), 0.3, jnp.float32)
    jax.block_until_ready(loop(x))
    ts = []
    for _ in range(7):
        t = time.perf_counter()
        jax.block_until_ready(loop(x))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) / calls * 1e6


def calibrated_synthetic(target_us: float, particles: int, dims: int) -> tuple[Callable, int, float]:
    """The synthetic fitness with the number of terms (a multiple of 64) whose cost is nearest `target_us`."""
    cost = {}

    def measure(n: int) -> float:
        if n not in cost:
            cost[n] = fitness_call_us(synthetic(n, dims), particles, dims)
        return cost[n]

    lo, hi = 64, 512
    while measure(hi) < target_us and hi < 2**16:  # cost is not linear in n (caches): bracket, then bisect
        lo, hi = hi, 2 * hi
    for _ in range(5):
        mid = (lo + hi) // 128 * 64
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if measure(mid) < target_us else (lo, mid)
    n = min(cost, key=lambda k: abs(cost[k] - target_us))
    return synthetic(n, dims), n, measure(n)


# --------------------------------------------------------------------------------------------------------------
# Runners: key -> (best f, best x, fitness evaluations)
# --------------------------------------------------------------------------------------------------------------
def _initial(key, prob: Problem):
    """The initial swarm as `init_swarm` drew it at 664b2cb (uniform in the box, velocities in ± half the width)."""
    k_swarm, k_run = jax.random.split(key)
    centre = jnp.full((prob.dims,), (prob.lower + prob.upper) / 2)
    half = jnp.asarray((prob.upper - prob.lower) / 2, centre.dtype)
    shape = (prob.particles, prob.dims)
    key_x, key_v = jax.random.split(k_swarm)
    unit_x = jax.random.uniform(key_x, shape, centre.dtype, -1.0, 1.0)
    unit_v = jax.random.uniform(key_v, shape, centre.dtype, -1.0, 1.0)
    lower, upper = jnp.asarray(prob.lower), jnp.asarray(prob.upper)
    x0 = jnp.clip(centre + unit_x * half, lower, upper)
    v0 = jnp.where(upper <= lower, 0.0, unit_v * half)
    return x0, v0, k_run


def schedule(pso, moves: int):
    """The paper's A = 2 → 0.1 schedule stretched to exactly `moves` moves."""
    params = pso.PSOParams(inertia_start=2.0, delta_alpha=math.log(20.0) / moves, inertia_stop=0.1)
    assert int(pso.n_iterations(params.inertia_start, params.delta_alpha, params.inertia_stop)) == moves
    return params


def apsojax_runner(pso, prob: Problem) -> Callable:
    params = schedule(pso, prob.moves)
    restructured = hasattr(pso, "Swarm") and hasattr(pso, "PSO")  # else the API of 664b2cb

    def run(key):
        if restructured:  # minimise(fn, PSO, Swarm, Bounds): start from the same swarm as the committed API
            k_swarm, k_run = jax.random.split(key)
            centre = jnp.full((prob.dims,), (prob.lower + prob.upper) / 2)
            bounds = pso.Bounds(prob.lower, prob.upper)
            swarm = pso.init_swarm(k_swarm, centre, (prob.upper - prob.lower) / 2, bounds, prob.particles)
            sol = pso.minimise(prob.fn, pso.PSO(params, max_iterations=prob.moves), swarm, bounds)
        else:
            x0, v0, k_run = _initial(key, prob)
            sol = pso.minimise(prob.fn, x0, v0, prob.lower, prob.upper, params, k_run, max_iterations=prob.moves)
        return sol.f, sol.x, sol.n_evaluations

    return jax.jit(run)


def evosax_runner(prob: Problem) -> Callable:
    from evosax.algorithms import PSO

    es = PSO(prob.particles, jnp.zeros(prob.dims))
    es_params = es.default_params

    def run(key):
        x0, _, k_run = _initial(key, prob)
        state = es.init(k_run, x0, prob.fn(x0), es_params)

        def body(i, state):
            k_ask, k_tell = jax.random.split(jax.random.fold_in(k_run, i))
            x, state = es.ask(k_ask, state, es_params)
            state, _ = es.tell(k_tell, x, prob.fn(x), state, es_params)
            return state

        state = jax.lax.fori_loop(0, prob.moves, body, state)
        return state.best_fitness, state.best_solution, jnp.int32(prob.particles * (prob.moves + 1))

    return jax.jit(run)


def floor_runner(prob: Problem) -> Callable:
    """The same swarm evaluations with no optimiser: the floor of any PSO's time."""

    def run(key):
        x0, _, _ = _initial(key, prob)
        f0 = prob.fn(x0)

        def body(_, c):
            x, best = c
            f = prob.fn(x)
            return x * 0.999 + 1e-7 * jnp.tanh(f)[:, None], jnp.minimum(best, jnp.min(f))  # next x needs f

        x, best = jax.lax.fori_loop(0, prob.moves, body, (x0, jnp.min(f0)))
        return best, x[0], jnp.int32(prob.particles * (prob.moves + 1))

    return jax.jit(run)


# --------------------------------------------------------------------------------------------------------------
# The committed pso.minimise, copied, with switches that remove one cost at a time
# --------------------------------------------------------------------------------------------------------------
class Opts(NamedTuple):
    # split4 | split4_vmap | split2 | fold_in | fold_in_flat | counter | table_uniform | table_counter | none
    rng: str = "split4"
    impl: str = "threefry2x32"  # the PRNG implementation of the moves' key (fold_in only)
    count: str = "cond"  # cond: n_iterations(...) recomputed in every trip's condition | hoisted
    clean: bool = True  # NaN → inf in every evaluation
    invariants: str = "loop"  # loop: width/vmax/pinned recomputed per move | hoisted
    gbest: str = "argmin_gather"  # argmin_gather | onehot (min + masked sum, no dynamic gather)
    wall: str = "damping"  # damping | clip (no rebound, no r draw: a different algorithm)
    loop: str = "while"  # while | fori (static trip count: lax.fori_loop → scan)


class _State(NamedTuple):
    x: jax.Array
    v: jax.Array
    pbest_x: jax.Array
    pbest_f: jax.Array
    gbest_x: jax.Array
    gbest_f: jax.Array
    iteration: jax.Array
    n_evaluations: jax.Array
    key: jax.Array


def _n_iterations(inertia_start, delta_alpha, inertia_stop):
    """`pso.n_iterations` as at 664b2cb."""
    ratio = jnp.log(jnp.asarray(inertia_start) / inertia_stop) / delta_alpha
    ratio = jnp.where(jnp.isnan(ratio), 0.0, ratio)
    return jnp.ceil(jnp.clip(ratio - 1e-4, 0.0, 2**30)).astype(jnp.int32)


class _Params(NamedTuple):
    c1: jax.Array
    c2: jax.Array
    inertia_start: jax.Array
    delta_alpha: jax.Array
    inertia_stop: jax.Array
    vmax_fraction: jax.Array


def local_schedule(moves: int) -> _Params:
    """`PSOParams` of `schedule`, as plain arrays."""
    p = _Params(*(jnp.asarray(v) for v in (2.0, 2.0, 2.0, math.log(20.0) / moves, 0.1, math.inf)))
    assert int(_n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop)) == moves
    return p


def _local_minimise(fn, x0, v0, lower, upper, params, key, max_iterations: int, o: Opts):
    lower, upper = jnp.asarray(lower), jnp.asarray(upper)
    x0 = jnp.clip(x0, lower, upper)
    shape, dtype = x0.shape, x0.dtype
    n_particles = shape[0]

    def evaluate(x):
        f = fn(x, None)
        return jnp.where(jnp.isnan(f), jnp.inf, f) if o.clean else f

    def n_moves():
        return _n_iterations(params.inertia_start, params.delta_alpha, params.inertia_stop)

    def invariants():
        width = upper - lower
        vmax = jnp.where(jnp.isinf(params.vmax_fraction), jnp.inf, params.vmax_fraction * width)
        return width, vmax

    hoisted = invariants() if o.invariants == "hoisted" else None
    n_hoisted = jnp.minimum(n_moves(), max_iterations) if o.count == "hoisted" else None
    n_draws = 3 * math.prod(shape)
    if o.rng == "table_uniform":  # every move's randoms in one draw before the loop (XLA sinks it back in)
        table = jax.random.uniform(key, (max_iterations, 3, *shape), dtype)
    if o.rng == "table_counter":  # the same, as one flat threefry call (stays hoisted)
        table = _unit(threefry_2x32(key, jnp.arange(max_iterations * n_draws, dtype=jnp.uint32)), dtype)
        table = table.reshape(max_iterations, 3, *shape)
    if o.impl != "threefry2x32":
        key = jax.random.key(jax.random.bits(key, (), jnp.uint32), impl=o.impl)

    def draws(s: _State):
        """(φ1 unit, φ2 unit, wall r unit, next key)."""
        if o.rng == "split4":
            key, k1, k2, kw = jax.random.split(s.key, 4)
            return (
                jax.random.uniform(k1, shape, dtype),
                jax.random.uniform(k2, shape, dtype),
                jax.random.uniform(kw, shape, dtype),
                key,
            )
        if o.rng == "split4_vmap":  # the same numbers as split4, one batched threefry call for the three
            keys = jax.random.split(s.key, 4)
            u = jax.vmap(lambda k: jax.random.uniform(k, shape, dtype))(keys[1:])
            return u[0], u[1], u[2], keys[0]
        if o.rng == "split2":
            key, sub = jax.random.split(s.key)
            u = jax.random.uniform(sub, (3, *shape), dtype)
            return u[0], u[1], u[2], key
        if o.rng == "fold_in":
            u = jax.random.uniform(jax.random.fold_in(s.key, s.iteration), (3, *shape), dtype)
            return u[0], u[1], u[2], s.key
        if o.rng == "fold_in_flat":  # jax's non-partitionable threefry: n words from n/2 hashes
            with jax.threefry_partitionable(False):
                u = jax.random.uniform(jax.random.fold_in(s.key, s.iteration), (3, *shape), dtype)
            return u[0], u[1], u[2], s.key
        if o.rng == "none":  # no randomness at all (φ = c/2, r = 1/2): what the rest of the move costs
            half = jnp.full(shape, 0.5, dtype)
            return half, half, half, s.key
        if o.rng == "counter":  # one hash call per move on counters k·n + 0..n-1, both output words used
            counts = jnp.arange(n_draws, dtype=jnp.uint32) + s.iteration.astype(jnp.uint32) * jnp.uint32(n_draws)
            u = _unit(threefry_2x32(s.key, counts), dtype).reshape(3, *shape)
            return u[0], u[1], u[2], s.key
        if o.rng in ("table_uniform", "table_counter"):
            u = table[s.iteration]
            return u[0], u[1], u[2], s.key
        raise ValueError(o.rng)

    def gbest_of(f, x):
        best = jnp.argmin(f)
        if o.gbest == "argmin_gather":
            return f[best], x[best]
        onehot = jnp.arange(n_particles) == best
        return jnp.min(f), jnp.sum(jnp.where(onehot[:, None], x, jnp.zeros((), dtype)), 0)

    def step(s: _State) -> _State:
        u1, u2, uw, next_key = draws(s)
        w = params.inertia_start * jnp.exp(-s.iteration.astype(dtype) * params.delta_alpha)
        v = w * s.v + (params.c1 * u1) * (s.pbest_x - s.x) + (params.c2 * u2) * (s.gbest_x - s.x)
        width, vmax = hoisted if hoisted is not None else invariants()
        v = jnp.clip(v, -vmax, vmax)
        x_free = s.x + v
        if o.wall == "damping":
            overshoot = x_free - jnp.clip(x_free, lower, upper)
            outside = overshoot != 0
            x = jnp.clip(x_free - (1.0 + uw) * overshoot, lower, upper)
            v = jnp.where(outside, -uw * v, v)
        else:
            x = jnp.clip(x_free, lower, upper)
        v = jnp.where(width > 0, v, jnp.zeros_like(v))
        f = evaluate(x)
        improved = f < s.pbest_f
        f_best, x_best = gbest_of(f, x)
        gbest_improved = f_best < s.gbest_f
        return _State(
            x,
            v,
            jnp.where(improved[:, None], x, s.pbest_x),
            jnp.where(improved, f, s.pbest_f),
            jnp.where(gbest_improved, x_best, s.gbest_x),
            jnp.where(gbest_improved, f_best, s.gbest_f),
            s.iteration + 1,
            s.n_evaluations + n_particles,
            next_key,
        )

    f0 = evaluate(x0)
    f0_best, x0_best = gbest_of(f0, x0)
    s = _State(
        x0,
        jnp.asarray(v0, dtype),
        x0,
        f0,
        x0_best,
        f0_best,
        jnp.array(0, jnp.int32),
        jnp.array(n_particles, jnp.int32),
        key,
    )
    if o.loop == "fori":
        s = jax.lax.fori_loop(0, max_iterations, lambda _, s: step(s), s)
    else:

        def cond(s):
            if o.count == "hoisted":
                return s.iteration < n_hoisted
            return jnp.invert(s.iteration >= n_moves()) & (s.iteration < max_iterations)

        s = jax.lax.while_loop(cond, step, s)
    return s.gbest_f, s.gbest_x, s.n_evaluations


def threefry_2x32(key, counts):
    """The raw threefry-2x32 hash of uint32 `counts` under `key`: n words from n/2 hashes (both output words)."""
    import jax.extend.random as jxr

    data = jax.random.key_data(key)
    return jxr.threefry_2x32((data[0], data[1]), counts)


def _unit(bits, dtype):
    """32 random bits → U[0, 1) as `jax.random.uniform` maps them (float32: the top 23 bits as mantissa)."""
    mant = jax.lax.bitcast_convert_type((bits >> jnp.uint32(9)) | jnp.uint32(0x3F800000), jnp.float32) - 1.0
    return mant.astype(dtype)


def local_runner(prob: Problem, o: Opts) -> Callable:
    params = local_schedule(prob.moves)

    def run(key):
        x0, v0, k_run = _initial(key, prob)
        return _local_minimise(prob.fn, x0, v0, prob.lower, prob.upper, params, k_run, prob.moves, o)

    return jax.jit(run)


@contextlib.contextmanager
def unrolled_threefry():
    """Lower threefry on CPU unrolled (jax's default for GPU/TPU) instead of as a rolled 5-trip while loop.

    The same bits; changes only the compiled program. Applies to functions *lowered* inside the block.
    """
    from jax._src.interpreters import mlir
    from jax._src.random import threefry2x32 as tf

    mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_lowering_rule, platform="cpu")
    try:
        yield
    finally:
        mlir.register_lowering(tf.threefry2x32_p, tf._threefry2x32_cpu_lowering_rule, platform="cpu")


class X64Call:
    """Build, lower and call a runner with float64 enabled."""

    def __init__(self, build: Callable, key):
        with jax.enable_x64(True):
            self.fn = build()
            self.fn(key)

    def __call__(self, key):
        with jax.enable_x64(True):
            return self.fn(key)


# --------------------------------------------------------------------------------------------------------------
# HLO counts of the main loop
# --------------------------------------------------------------------------------------------------------------
_SKIP = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}


def _computations(hlo: str) -> tuple[dict[str, list[str]], str]:
    comps, entry, name = {}, None, None
    for line in hlo.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            head = line.split("(", 1)[0].split()
            name = head[-1].lstrip("%")
            if head[0] == "ENTRY":
                entry = name
            comps[name] = []
        elif line.startswith("  ") and name is not None and "=" in line:
            comps[name].append(line.strip())
    return comps, entry


def _op(instr: str) -> str:
    rhs = instr.split("=", 1)[1].strip()
    # "<type> op(...)": the type may be a tuple "(f32[..], ...)"
    depth, i = 0, 0
    for i, ch in enumerate(rhs):
        depth += ch == "("
        depth -= ch == ")"
        if depth == 0 and ch == " ":
            break
    return rhs[i + 1 :].split("(", 1)[0]


def _attr(instr: str, key: str) -> str | None:
    if f"{key}=" not in instr:
        return None
    return instr.split(f"{key}=", 1)[1].split(",", 1)[0].split(")", 1)[0].strip().lstrip("%")


def _trip(instr: str) -> int:
    if '"known_trip_count":{"n":"' in instr:
        return int(instr.split('"known_trip_count":{"n":"', 1)[1].split('"', 1)[0])
    return 1


def _thunks(comps, name: str) -> tuple[int, int, float]:
    """(top-level ops, nested while loops, thunks per execution) of a computation."""
    ops, loops, thunks = 0, 0, 0.0
    for instr in comps[name]:
        op = _op(instr)
        if op in _SKIP:
            continue
        ops += 1
        thunks += 1
        if op == "while":
            loops += 1
            body, cond = _attr(instr, "body"), _attr(instr, "condition")
            trips = _trip(instr)
            _, nb, tb = _thunks(comps, body)
            _, nc, tc = _thunks(comps, cond)
            loops += nb + nc
            thunks += trips * (tb + tc) + tc
    return ops, loops, thunks


def loop_counts(fn: Callable, key) -> str:
    comps, entry = _computations(fn.lower(key).compile().as_text())
    whiles = [i for i in comps[entry] if _op(i) == "while"]
    # NOTE: the rolled threefry loops (5 trips) of the initial swarm's draws are entry-level whiles too.
    whiles = [w for w in whiles if _trip(w) != 5] or whiles
    best = None
    for w in whiles:  # the PSO loop is the entry-level while with the most ops in its body
        body, cond = _attr(w, "body"), _attr(w, "condition")
        ob, nb, tb = _thunks(comps, body)
        oc, nc, tc = _thunks(comps, cond)
        cand = (ob + oc, nb + nc, tb + tc)
        best = cand if best is None or cand[0] > best[0] else best
    return f"{best[0]} | {best[1]} | {best[2]:.0f}"


# --------------------------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------------------------
def time_interleaved(fns: dict[str, Callable], key, rounds: int, round_s: float) -> dict[str, list[float]]:
    """Per function, the wall time of each blocked call: `rounds` rounds, the order rotated each round, each
    function called for at least `round_s` seconds (and twice) per round."""
    names = list(fns)
    for n in names:  # compiled and warm
        jax.block_until_ready(fns[n](key))
    samples: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        for n in names[r % len(names) :] + names[: r % len(names)]:
            start = time.perf_counter()
            while len(samples[n]) < 2 * (r + 1) or time.perf_counter() - start < round_s:
                t = time.perf_counter()
                jax.block_until_ready(fns[n](key))
                samples[n].append(time.perf_counter() - t)
    return samples


def comparator_table(modules: dict, problems: list[Problem], key, rounds: int, round_s: float) -> list[str]:
    rows = [
        "| problem | particles × moves, dims | optimiser | ms per run | µs per move | fitness evaluations | final f |",
        "|---|---|---|---:|---:|---:|---:|",
    ]
    for prob in problems:
        fns = {
            **{name: apsojax_runner(m, prob) for name, m in modules.items()},
            "evosax PSO": evosax_runner(prob),
            "fitness only (floor)": floor_runner(prob),
        }
        t = time_interleaved(fns, key, rounds, round_s)
        for name, fn in fns.items():
            f, x, n_eval = jax.block_until_ready(fn(key))
            assert bool(jnp.isfinite(f)) and bool(jnp.all(jnp.isfinite(x))), (prob.name, name, f)
            assert int(n_eval) == prob.particles * (prob.moves + 1), (prob.name, name, int(n_eval))
            med = statistics.median(t[name])
            final = "—" if "floor" in name else f"{float(f):.3g}"
            rows.append(
                f"| {prob.name} | {prob.particles} × {prob.moves}, {prob.dims} | {name} | {med * 1e3:.2f} "
                f"| {med / prob.moves * 1e6:.1f} | {int(n_eval)} | {final} |"
            )
    return rows


_HOIST = dict(count="hoisted", invariants="hoisted")
ORIGINAL = "local copy of pso.minimise at 664b2cb (original)"
# name → (options of the local copy, how to build it: "" plain, "unrolled" under `unrolled_threefry`, "x64")
VARIANTS: dict[str, tuple[Opts, str]] = {
    ORIGINAL: (Opts(), ""),
    "n_iterations hoisted out of the condition": (Opts(count="hoisted"), ""),
    "width/vmax hoisted": (Opts(invariants="hoisted"), ""),
    "no NaN cleaning": (Opts(clean=False), ""),
    "gbest by min + one-hot sum (no gather)": (Opts(gbest="onehot"), ""),
    "fori_loop, static count": (Opts(loop="fori"), ""),
    "float64 (jax.enable_x64)": (Opts(), "x64"),
    "split(4) + one vmapped uniform (same stream)": (Opts(rng="split4_vmap"), ""),
    "threefry lowered unrolled on CPU (same stream)": (Opts(), "unrolled"),
    "split(2) + one uniform (3,P,D)": (Opts(rng="split2"), ""),
    "fold_in(key, k) + one uniform (3,P,D)": (Opts(rng="fold_in"), ""),
    "fold_in + one uniform, philox2x32 key": (Opts(rng="fold_in", impl="philox2x32"), ""),
    "fold_in + one uniform, unsafe_rbg key": (Opts(rng="fold_in", impl="unsafe_rbg"), ""),
    "fold_in + one uniform, threefry_partitionable(False)": (Opts(rng="fold_in_flat"), ""),
    "counter hash: threefry_2x32(key, k·n + iota n)": (Opts(rng="counter"), ""),
    "table: uniform (N,3,P,D) before the loop": (Opts(rng="table_uniform"), ""),
    "table: threefry_2x32(key, iota N·n) before the loop": (Opts(rng="table_counter"), ""),
    "no damping wall (clip only, no r)": (Opts(wall="clip"), ""),
    "no random draws at all (u = 1/2; not PSO)": (Opts(rng="none"), ""),
    "A: hoisted + fold_in + one uniform": (Opts(rng="fold_in", **_HOIST), ""),
    "B: hoisted + counter hash": (Opts(rng="counter", **_HOIST), ""),
    "B': hoisted + fold_in + uniform, threefry_partitionable(False)": (Opts(rng="fold_in_flat", **_HOIST), ""),
    "C: hoisted + threefry_2x32 table": (Opts(rng="table_counter", **_HOIST), ""),
    "D: B + one-hot gbest + no cleaning + fori": (
        Opts(rng="counter", gbest="onehot", clean=False, loop="fori", **_HOIST),
        "",
    ),
}


def _build(prob: Problem, o: Opts, mode: str, key):
    if mode == "x64":
        return X64Call(lambda: local_runner(prob, o), key)
    fn = local_runner(prob, o)
    with unrolled_threefry() if mode == "unrolled" else contextlib.nullcontext():
        jax.block_until_ready(fn(key))  # compiled here, under the lowering rule of `mode`
    return fn


def _counts(fn, mode: str, key) -> str:
    try:
        if mode == "x64":
            with jax.enable_x64(True):
                return loop_counts(fn.fn, key)
        with unrolled_threefry() if mode == "unrolled" else contextlib.nullcontext():
            return loop_counts(fn, key)
    except Exception as e:  # noqa: BLE001 — counts are informative only
        return f"? | ? | ? ({type(e).__name__})"


def _same(f, x, ref_f, ref_x) -> str:
    f, x = np.asarray(f, np.float64), np.asarray(x, np.float64)
    rf, rx = np.asarray(ref_f, np.float64), np.asarray(ref_x, np.float64)
    if np.array_equal(f, rf) and np.array_equal(x, rx):
        return "yes"
    return f"no (max |Δx| {np.max(np.abs(x - rx)):.1e})"


def variant_table(modules: dict, prob: Problem, key, rounds: int, round_s: float) -> tuple[list[str], dict]:
    fns = {name: apsojax_runner(m, prob) for name, m in modules.items()}
    modes = {n: "" for n in fns}
    for name, (o, mode) in VARIANTS.items():
        fns[name], modes[name] = _build(prob, o, mode, key), mode
    fns["evosax PSO"], fns["fitness only (floor)"] = evosax_runner(prob), floor_runner(prob)
    modes["evosax PSO"] = modes["fitness only (floor)"] = ""
    t = time_interleaved(fns, key, rounds, round_s)
    orig = ORIGINAL
    ref_f, ref_x, _ = fns[orig](key)
    med = {n: statistics.median(s) / prob.moves * 1e6 for n, s in t.items()}
    rows = [
        f"**{prob.name}**: {prob.particles} particles × {prob.moves} moves, {prob.dims} D",
        "",
        "| variant | µs/move median | min | Δ median vs original | same result as original | final f "
        "| loop ops | nested loops | thunks/move |",
        "|---|---:|---:|---:|---|---:|---:|---:|---:|",
    ]
    for name, fn in fns.items():
        f, x, n_eval = fn(key)
        assert int(n_eval) == prob.particles * (prob.moves + 1) and bool(jnp.isfinite(f)), (name, int(n_eval), f)
        same = "—" if name in ("evosax PSO", "fitness only (floor)") else _same(f, x, ref_f, ref_x)
        lo = min(t[name]) / prob.moves * 1e6
        rows.append(
            f"| {name} | {med[name]:.1f} | {lo:.1f} | {med[name] - med[orig]:+.1f} "
            f"| {same} | {float(f):.3g} | {_counts(fn, modes[name], key)} |"
        )
    return rows, med


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--round-ms", type=float, default=30.0, help="time per function per round")
    ap.add_argument("--fitness-us", type=float, default=20.0, help="target cost of the synthetic fitness per swarm")
    ap.add_argument("--pso", default="HEAD", help="git revision (default HEAD), 'worktree', or a path to a pso.py")
    ap.add_argument("--baseline", default="664b2cb", help="also benchmark this revision's pso.py (issue 8's)")
    ap.add_argument("--skip-comparators", action="store_true")
    ap.add_argument("--skip-variants", action="store_true")
    args = ap.parse_args()
    round_s = args.round_ms / 1e3

    # The pso.py versions to benchmark: the baseline, --pso, and the working tree's if it differs; each must run.
    modules, texts = {}, set()
    for i, source in enumerate(dict.fromkeys([args.baseline, args.pso, "worktree"])):
        try:
            text, label = pso_source(source)
            if text in texts:
                continue
            m = load_pso(text, f"_bench_pso_{i}")
            apsojax_runner(m, Problem("probe", sphere, 2, -1.0, 1.0, 4, 3))(jax.random.key(0))
        except Exception as e:  # noqa: BLE001 — a version that does not run is reported, not benchmarked
            print(f"({source}: not benchmarked: {type(e).__name__}: {e})\n")
            continue
        texts.add(text)
        modules[f"pso.minimise, {label}"] = m
    label = "; ".join(modules)
    key = jax.random.key(0)
    expensive, n_terms, cost = calibrated_synthetic(args.fitness_us, 10, 3)
    big = [
        Problem("sphere", sphere, 10, -5.0, 5.0, 40, 500),
        Problem("Rosenbrock", rosenbrock, 10, -5.0, 10.0, 40, 500),
        Problem("Rastrigin", rastrigin, 10, -5.12, 5.12, 40, 500),
        Problem("Ackley", ackley, 10, -32.768, 32.768, 40, 500),
    ]
    small = [
        Problem("sphere, tracker shape", sphere, 3, -1.0, 1.0, 10, 60),
        Problem(f"synthetic ~{cost:.0f} µs/eval, tracker shape", expensive, 3, -1.0, 1.0, 10, 60),
    ]

    print(
        f"# PSO benchmark: apsojax vs evosax\n\nmachine: {machine()}; commit {commit()}; benchmarked: {label}; "
        f"evosax {_version('evosax')}\n\ntiming: {args.rounds} interleaved rounds of ≥ {args.round_ms:.0f} ms per "
        f"function, median (and min) over all calls; synthetic fitness: {n_terms} terms, {cost:.1f} µs per "
        f"swarm evaluation (10 × 3)\n"
    )
    if not args.skip_comparators:
        print("\n".join(comparator_table(modules, big + small, key, args.rounds, round_s)) + "\n", flush=True)
    if not args.skip_variants:
        for prob in (big[0], small[0], small[1]):
            rows, med = variant_table(modules, prob, key, args.rounds, round_s)
            print("\n".join(rows) + "\n", flush=True)
            if prob is small[1]:
                frame = 12 * 60
                floor = med["fitness only (floor)"]
                for name in (
                    *modules,
                    "A: hoisted + fold_in + one uniform",
                    "B: hoisted + counter hash",
                    "B': hoisted + fold_in + uniform, threefry_partitionable(False)",
                    "C: hoisted + threefry_2x32 table",
                    "evosax PSO",
                ):
                    print(
                        f"- per tracked frame (12 × 60 moves) with {name}: {med[name] * frame / 1e3:.1f} ms, of "
                        f"which {(med[name] - floor) * frame / 1e3:.1f} ms beyond the fitness-only floor "
                        f"({floor * frame / 1e3:.1f} ms)"
                    )
                print()


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "not installed"


if __name__ == "__main__":
    main()
