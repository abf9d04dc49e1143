"""Tests for the inertia-weight PSO (`apsojax.pso`): schedule, convergence, invariants, jit/vmap."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from apsojax import pso

TRACES: collections.Counter[str] = collections.Counter()

# --- problems -------------------------------------------------------------------------------

CENTRE = jnp.array([1.0, -2.0, 0.5])
LOWER3 = jnp.full(3, -5.0)
UPPER3 = jnp.full(3, 5.0)
BOX3 = pso.Bounds(LOWER3, UPPER3)
N_PARTICLES = 10


def sphere_batch(x, centre):
    return jnp.sum((x - centre) ** 2, axis=-1)


def sphere(y, centre):
    return jnp.sum((y - centre) ** 2)


def flat(x, args):
    return jnp.zeros(x.shape[0])


def partly_nan(x, args):
    return jnp.where(x[:, 0] < 0.0, jnp.nan, jnp.sum((x - 1.0) ** 2, axis=-1))


def rastrigin(x, args=None):
    return 10.0 * x.shape[-1] + jnp.sum(x**2 - 10.0 * jnp.cos(2.0 * jnp.pi * x), axis=-1)


def _run_sphere(key, inertia_start):
    TRACES["run_sphere"] += 1
    swarm = pso.init_swarm(key, jnp.zeros(3), 5.0, BOX3, N_PARTICLES)
    solver = pso.PSO(pso.PSOParams(inertia_start=inertia_start))
    return pso.minimise(sphere_batch, solver, swarm, BOX3, args=CENTRE)


run_sphere = jax.jit(_run_sphere)
run_sphere_keys = jax.jit(jax.vmap(_run_sphere, in_axes=(0, None)))
run_sphere_inertias = jax.jit(jax.vmap(_run_sphere, in_axes=(None, 0)))


def _run_from_swarm(swarm):
    return pso.minimise(sphere_batch, pso.PSO(), swarm, BOX3, args=CENTRE)


run_from_swarms = jax.jit(jax.vmap(_run_from_swarm))

LOWER_R = jnp.full(2, -5.12)
UPPER_R = jnp.full(2, 5.12)
run_rastrigin = jax.jit(jax.vmap(lambda key: pso.minimise_box(rastrigin, LOWER_R, UPPER_R, key, n_particles=30)))


def trajectory(fn, swarm, lower, upper, params, n_steps, args=None):
    """All states of a run, stepped with `lax.scan` (index 0 is the initial state)."""
    solver, bounds = pso.PSO(params), pso.Bounds(lower, upper)
    state = solver.init(fn, swarm, args, bounds)

    def body(state, _):
        state = solver.step(fn, state, args, bounds)
        return state, state

    _, states = jax.lax.scan(body, state, length=n_steps)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), state, states)


run_trajectory = jax.jit(trajectory, static_argnums=(0, 5))


# --- the inertia schedule ---------------------------------------------------------------------

PAPER_COUNTS = [(2.0, 60), (1.2, 50), (0.5, 33)]


@pytest.mark.parametrize("inertia_start, expected", PAPER_COUNTS)
def test_n_iterations_matches_paper(inertia_start, expected):
    da = pso.DEFAULT_DELTA_ALPHA
    assert int(pso.n_iterations(inertia_start, da, 0.1)) == expected
    assert int(jax.jit(pso.n_iterations)(inertia_start, da, 0.1)) == expected
    # The last move uses an inertia above the stop value, the next would not.
    assert inertia_start * np.exp(-(expected - 1) * da) > 0.1
    assert inertia_start * np.exp(-expected * da) <= 0.1 + 1e-9


def test_n_iterations_edge_cases():
    da = pso.DEFAULT_DELTA_ALPHA
    assert int(pso.n_iterations(0.1, da, 0.1)) == 0
    assert int(pso.n_iterations(0.05, da, 0.1)) == 0
    assert int(pso.n_iterations(2.0, 10.0, 0.1)) == 1
    assert int(pso.n_iterations(jnp.nan, da, 0.1)) == 0
    assert int(pso.n_iterations(2.0, 0.0, 0.1)) > 10**6  # "forever": the cap decides


@pytest.mark.parametrize("inertia_start, expected", PAPER_COUNTS)
def test_minimise_counts_iterations_and_evaluations(inertia_start, expected):
    sol = run_sphere(jax.random.key(0), inertia_start)
    assert int(sol.n_iterations) == expected
    assert int(sol.state.iteration) == expected
    assert int(sol.n_evaluations) == N_PARTICLES * (expected + 1)
    assert int(sol.result) == pso.RESULTS.successful


def test_evaluations_are_counted_honestly():
    rows = []

    def counting_sphere(x, centre):
        jax.debug.callback(lambda x: rows.append(x.shape[0]), x)
        return sphere_batch(x, centre)

    swarm = pso.init_swarm(jax.random.key(3), jnp.zeros(3), 5.0, BOX3, N_PARTICLES)
    solver = pso.PSO(pso.PSOParams(inertia_start=0.5))
    sol = jax.jit(lambda: pso.minimise(counting_sphere, solver, swarm, BOX3, args=CENTRE))()
    jax.effects_barrier()
    assert sum(rows) == int(sol.n_evaluations) == N_PARTICLES * (33 + 1)


def test_max_iterations_truncates_with_a_result_code():
    swarm = pso.init_swarm(jax.random.key(0), jnp.zeros(3), 5.0, BOX3, N_PARTICLES)
    run = jax.jit(lambda solver: pso.minimise(sphere_batch, solver, swarm, BOX3, args=CENTRE))
    sol = run(pso.PSO(max_iterations=7))
    assert int(sol.n_iterations) == 7 and int(sol.n_evaluations) == N_PARTICLES * 8
    assert int(sol.result) == pso.RESULTS.max_iterations_reached
    # a cap at the schedule's own length is not a truncation
    sol = run(pso.PSO(max_iterations=60))
    assert int(sol.n_iterations) == 60 and int(sol.result) == pso.RESULTS.successful


def test_solver_methods_share_one_signature_and_terminate_agrees_with_minimise():
    solver, bounds = pso.PSO(pso.PSOParams(inertia_start=0.5), max_iterations=100), BOX3
    swarm = pso.init_swarm(jax.random.key(9), jnp.zeros(3), 5.0, bounds, N_PARTICLES)
    state = solver.init(sphere_batch, swarm, CENTRE, bounds)
    steps = 0
    while not bool(solver.terminate(sphere_batch, state, CENTRE, bounds)[0]):
        state = solver.step(sphere_batch, state, CENTRE, bounds)
        steps += 1
    sol = jax.jit(lambda: pso.minimise(sphere_batch, solver, swarm, bounds, args=CENTRE))()
    assert steps == int(sol.n_iterations) == 33
    np.testing.assert_allclose(state.gbest_x, sol.x, atol=1e-5)  # eager vs jitted: float rounding only
    assert int(solver.terminate(sphere_batch, state, CENTRE, bounds)[1]) == pso.RESULTS.successful


# --- it finds minima --------------------------------------------------------------------------


def test_finds_shifted_sphere_minimum():
    # Measured with the defaults (10 particles, A = 2) over 3 x 1000 seeds: 98-99% within
    # 1e-2 of the minimum, median distance 6-7e-4, 90th percentile 3-4e-3.
    sols = run_sphere_keys(jax.random.split(jax.random.key(0), 10), 2.0)
    distance = np.asarray(jnp.linalg.norm(sols.x - CENTRE, axis=-1))
    assert np.sum(distance < 1e-2) >= 9, distance
    assert np.median(distance) < 3e-3, distance
    np.testing.assert_allclose(sols.f, jax.vmap(sphere, (0, None))(sols.x, CENTRE), rtol=1e-6)


def test_finds_rastrigin_global_minimum_in_most_seeds():
    # Measured over 1000 seeds (A = 2, 60 moves, |x| < 0.1): 57% with 10 particles, 84% with
    # 20, 93% with 30. With 30 particles, fewer than 15 of 20 has probability ~0.5%.
    sols = run_rastrigin(jax.random.split(jax.random.key(0), 20))
    found = np.asarray(jnp.linalg.norm(sols.x, axis=-1) < 0.1)
    assert found.sum() >= 15, found
    assert np.all(np.asarray(sols.n_iterations) == 60)


# --- invariants along a run -------------------------------------------------------------------


# Dim 0's optimum lies beyond the upper wall, dim 2 is pinned.
WALL_LOWER = jnp.array([-2.0, -2.0, 0.7, -2.0])
WALL_UPPER = jnp.array([2.0, 2.0, 0.7, 2.0])
WALL_CENTRE = jnp.array([6.0, -1.0, 0.0, 0.3])


def wall_trajectory(params, seed=42):
    swarm = pso.init_swarm(jax.random.key(seed), jnp.zeros(4), 2.0, pso.Bounds(WALL_LOWER, WALL_UPPER), 8)
    return run_trajectory(sphere_batch, swarm, WALL_LOWER, WALL_UPPER, params, 60, WALL_CENTRE)


def test_invariants_along_a_run():
    lower, upper = WALL_LOWER, WALL_UPPER
    states = wall_trajectory(pso.PSOParams())
    gbest_f = np.asarray(states.gbest_f)
    pbest_f = np.asarray(states.pbest_f)
    assert np.all(np.diff(gbest_f) <= 0)
    assert np.all(np.diff(pbest_f, axis=0) <= 0)
    np.testing.assert_array_equal(gbest_f, pbest_f.min(axis=1))
    for positions in (states.x, states.pbest_x, states.gbest_x):
        assert np.all(np.asarray(positions) >= np.asarray(lower))
        assert np.all(np.asarray(positions) <= np.asarray(upper))
        assert np.all(np.asarray(positions)[..., 2] == np.asarray(lower)[2])
    assert np.all(np.asarray(states.v)[..., 2] == 0.0)
    np.testing.assert_array_equal(np.asarray(states.iteration), np.arange(61))
    # The damping wall lets the swarm find the optimum on the bound.
    np.testing.assert_allclose(states.gbest_x[-1], jnp.array([2.0, -1.0, 0.7, 0.3]), atol=1e-2)


def test_ties_keep_the_old_best():
    swarm = pso.init_swarm(jax.random.key(5), jnp.zeros(3), 5.0, BOX3, N_PARTICLES)
    states = run_trajectory(flat, swarm, LOWER3, UPPER3, pso.PSOParams(), 5)
    np.testing.assert_array_equal(states.gbest_x, jnp.broadcast_to(swarm.x[0], (6, 3)))
    np.testing.assert_array_equal(states.pbest_x, jnp.broadcast_to(swarm.x, (6, N_PARTICLES, 3)))


def test_nan_is_never_a_best():
    # NaN wherever x_0 < 0; the finite part's minimum is at (1, 1).
    lower, upper = jnp.full(2, -3.0), jnp.full(2, 3.0)
    swarm = pso.init_swarm(jax.random.key(7), jnp.zeros(2), 3.0, pso.Bounds(lower, upper), N_PARTICLES)
    x0 = swarm.x
    assert bool(jnp.any(jnp.isnan(partly_nan(x0, None))))  # some NaN at the start
    states = run_trajectory(partly_nan, swarm, lower, upper, pso.PSOParams(), 60)
    pbest_f = np.asarray(states.pbest_f)
    assert not np.any(np.isnan(pbest_f)) and not np.any(np.isnan(states.gbest_f))
    assert np.all(np.isfinite(states.gbest_f))
    finite = np.isfinite(pbest_f)
    assert np.all(np.asarray(states.pbest_x)[..., 0][finite] >= 0.0)
    assert np.all(np.asarray(states.gbest_x)[:, 0] >= 0.0)
    np.testing.assert_allclose(states.gbest_x[-1], jnp.ones(2), atol=1e-2)

    # A swarm that starts entirely in the NaN region has no finite best, not a NaN one,
    # and recovers once a particle reaches the finite part (same compilation as above).
    x0_nan = x0.at[:, 0].set(-jnp.abs(x0[:, 0]) - 0.1)
    states = run_trajectory(partly_nan, swarm._replace(x=x0_nan), lower, upper, pso.PSOParams(), 60)
    assert np.all(np.isposinf(states.pbest_f[0])) and np.isposinf(states.gbest_f[0])
    assert not np.any(np.isnan(states.pbest_f)) and not np.any(np.isnan(states.gbest_f))
    assert np.isfinite(states.gbest_f[-1]) and float(states.gbest_x[-1, 0]) >= 0.0


def test_velocity_clamp_holds():
    width = np.asarray(WALL_UPPER - WALL_LOWER)
    clamped = wall_trajectory(pso.PSOParams(vmax_fraction=0.1))  # same compilation as above
    free = wall_trajectory(pso.PSOParams())
    assert np.all(np.abs(np.asarray(clamped.v)[1:]) <= 0.1 * width * (1 + 1e-6))
    assert np.any(np.abs(np.asarray(free.v)[1:]) > 0.1 * width)  # the clamp does something

    # One fraction per dimension; the first move from huge velocities hits every clamp.
    fraction = jnp.array([0.05, 0.1, 0.2])
    x0 = jnp.zeros((N_PARTICLES, 3))
    v0 = jnp.full((N_PARTICLES, 3), 100.0)

    @jax.jit
    def one_move(key):
        solver = pso.PSO(pso.PSOParams(vmax_fraction=fraction))
        state = solver.init(sphere_batch, pso.Swarm(x0, v0, key), CENTRE, BOX3)
        return solver.step(sphere_batch, state, CENTRE, BOX3)

    v = np.asarray(one_move(jax.random.key(0)).v)
    vmax = np.asarray(fraction * (UPPER3 - LOWER3))
    np.testing.assert_allclose(np.abs(v), np.broadcast_to(vmax, v.shape), rtol=1e-6)


# --- jit / vmap -------------------------------------------------------------------------------


def test_vmap_over_keys_matches_separate_runs():
    keys = jax.random.split(jax.random.key(1), 10)  # 10 as above: no recompilation
    batched = run_sphere_keys(keys, 1.2)
    for i, key in enumerate(keys):
        single = run_sphere(key, 1.2)
        np.testing.assert_allclose(batched.x[i], single.x, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(batched.f[i], single.f, rtol=1e-6, atol=1e-9)
        assert int(batched.n_evaluations[i]) == int(single.n_evaluations)


def test_vmap_over_initial_swarm_matches_separate_runs():
    # Build the swarms exactly as `_run_sphere` does, then vmap over them.
    keys = jax.random.split(jax.random.key(2), 3)
    swarms = jax.vmap(lambda k: pso.init_swarm(k, jnp.zeros(3), 5.0, BOX3, N_PARTICLES))(keys)
    batched = run_from_swarms(swarms)
    for i, key in enumerate(keys):
        single = run_sphere(key, 2.0)
        np.testing.assert_allclose(batched.x[i], single.x, rtol=1e-6, atol=1e-7)


def test_traced_inertia_under_vmap_compiles_once():
    before = TRACES["run_sphere"]
    key = jax.random.key(4)
    sols = run_sphere_inertias(key, jnp.array([2.0, 1.2, 0.5]))
    sols_again = run_sphere_inertias(key, jnp.array([0.5, 2.0, 1.2]))
    assert TRACES["run_sphere"] - before == 1
    np.testing.assert_array_equal(sols.n_iterations, [60, 50, 33])
    np.testing.assert_array_equal(sols.n_evaluations, [610, 510, 340])
    np.testing.assert_array_equal(sols_again.n_iterations, [33, 60, 50])
    # The batched lanes that finish early are not moved any further.
    single = run_sphere(key, 0.5)
    np.testing.assert_allclose(sols.x[2], single.x, rtol=1e-6, atol=1e-7)


def test_scalar_traced_inertia_does_not_recompile():
    run_sphere(jax.random.key(0), 2.0)  # make sure it is compiled
    before = TRACES["run_sphere"]
    for inertia_start in (1.2, 0.5, 0.7):
        run_sphere(jax.random.key(0), inertia_start)
    assert TRACES["run_sphere"] == before


# --- initial swarm, errors, optimistix --------------------------------------------------------


def test_init_swarm():
    lower = jnp.array([-1.0, 0.0, 2.0])
    upper = jnp.array([1.0, 4.0, 2.0])
    centre = jnp.array([0.9, 1.0, 2.0])
    x0, v0, _ = jax.jit(pso.init_swarm, static_argnames=("n_particles", "include_centre"))(
        jax.random.key(0), centre, 0.5, pso.Bounds(lower, upper), n_particles=50, include_centre=True
    )
    assert x0.shape == v0.shape == (50, 3)
    assert np.all(np.asarray(x0) >= np.asarray(lower))
    assert np.all(np.asarray(x0) <= np.asarray(upper))
    assert np.all(np.abs(np.asarray(x0 - centre)) <= 0.5 + 1e-6)
    assert np.all(np.abs(np.asarray(v0)) <= 0.5)
    np.testing.assert_array_equal(x0[0], centre)
    np.testing.assert_array_equal(v0[:, 2], 0.0)
    assert np.any(np.asarray(x0[:, 0]) == 1.0)  # some clipped onto the upper bound


def test_bad_fitness_shape_is_a_trace_time_error():
    x0, box, key = jnp.zeros((4, 2)), pso.Bounds(-1.0, 1.0), jax.random.key(0)
    with pytest.raises(ValueError, match="fitness function"):
        pso.PSO().init(lambda x, a: jnp.sum(x), pso.Swarm(x0, x0, key), None, box)
    with pytest.raises(ValueError, match="particles, dims"):
        pso.PSO().init(sphere_batch, pso.Swarm(jnp.zeros(3), jnp.zeros(3), key), None, box)


def sphere_with_aux(y, centre):
    return sphere(y, centre), 2.0 * y


def test_optimistix_adapter():
    # One compilation serves both solvers: they differ only in array leaves.
    def solve(inertia_start, seed):
        solver = pso.PSOMinimiser(
            key=jax.random.key(seed),
            lower=LOWER3,
            upper=UPPER3,
            half_range=5.0,
            params=pso.PSOParams(inertia_start=inertia_start),
        )
        y0 = jnp.zeros(3)
        return optx.minimise(sphere_with_aux, solver, y0, CENTRE, has_aux=True, max_steps=100)

    sol = solve(2.0, 0)
    assert int(sol.stats["num_steps"]) == 60
    assert int(sol.stats["n_evaluations"]) == 610
    np.testing.assert_allclose(sol.value, CENTRE, atol=2e-2)
    np.testing.assert_allclose(sol.stats["gbest_f"], sphere(sol.value, CENTRE), rtol=1e-5)
    np.testing.assert_allclose(sol.aux, 2.0 * sol.value, rtol=1e-6)  # aux follows gbest

    # An empty schedule returns the initial swarm's best, which includes y0 itself.
    sol = solve(0.05, 1)
    assert int(sol.stats["num_steps"]) == 0 and int(sol.stats["n_evaluations"]) == 10
    np.testing.assert_allclose(sol.aux, 2.0 * sol.value, rtol=1e-6)
    assert float(sphere(sol.value, CENTRE)) <= float(sphere(jnp.zeros(3), CENTRE))


def test_move_randoms_are_uniform_and_a_function_of_key_and_move():
    from apsojax.pso import _uniforms

    key = jax.random.key(0)
    u0 = np.asarray(_uniforms(key, jnp.int32(0), (3, 10, 4), jnp.float32, 60))
    u1 = np.asarray(_uniforms(key, jnp.int32(1), (3, 10, 4), jnp.float32, 60))
    np.testing.assert_array_equal(
        u0, np.asarray(jax.jit(_uniforms, static_argnums=(2, 3, 4))(key, 0, (3, 10, 4), jnp.float32, 60))
    )
    assert not np.any(u0 == u1) and u0.min() >= 0.0 and u0.max() < 1.0
    big = np.asarray(_uniforms(key, jnp.int32(5), (3, 100, 100), jnp.float32, 60))
    assert abs(big.mean() - 0.5) < 0.01 and abs(big.var() - 1 / 12) < 0.005  # U[0, 1)
    assert np.histogram(big, bins=10, range=(0, 1))[0].min() > 0.09 * big.size
    # other key types take jax.random's own path
    rbg = np.asarray(_uniforms(jax.random.key(0, impl="rbg"), jnp.int32(0), (3, 10, 4), jnp.float32, 60))
    assert rbg.shape == (3, 10, 4) and 0.0 <= rbg.min() and rbg.max() < 1.0
