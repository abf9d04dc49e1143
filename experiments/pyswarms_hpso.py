"""pyswarms' `GlobalBestPSO` driving the same 12 HPSO steps as `numpy_hpso.numpy_hpso_frame`.

Per step: a `GlobalBestPSO` over the step's DOFs with 10 particles, c1 = c2 = 2, bounds = apsojax's search
bounds (the joint limits narrowed to `bound_factor` boxes around the start, `numpy_hpso.step_setup`),
initial swarm as in `apsojax.pso.init_swarm` (particle 0 on the start, the rest uniform in the box, velocities
uniform in ± half-range), 61 evaluations (see the
NOTE on iterations), scored on the step's segments with ``covered_fixed`` of the unscored ones at the step's
start. The fitness is the NumPy one (`numpy_hpso.numpy_fitness`, ``fitness="numpy"``) or the jitted JAX
`apsojax.fitness.evaluate` (``fitness="jax"``): with JAX, what remains is pyswarms' own driver overhead.

    python experiments/pyswarms_hpso.py [--fitness numpy|jax] [--inertia exp_decay|paper|mean]

Inertia (``inertia=``): pyswarms has a constant ``w`` plus optional per-iteration "options strategies".
* ``"exp_decay"`` (default, as asked): ``oh_strategy={"w": "exp_decay"}``, pyswarms' Li & Gao (2009) schedule
  ``w_i = (w − 0.4 − 0.2) · exp(1 / (1 + 7 i / iters))``, which cannot reproduce A exp(−k Δα) (its end/start
  ratio is fixed at e^(1/8 − 1) ≈ 0.42, the paper's 0.05): ``w`` is set so that it starts at A = 2
  (w = 0.6 + 2/e ≈ 1.336), and it then decays to ≈ 0.83 at the last move.
* ``"paper"``: the exact w_k = A exp(−k Δα), registered as a custom strategy in pyswarms' `OptionsHandler`.
* ``"mean"``: the constant mean inertia of the paper's 60-move schedule (≈ 0.64).
The choice changes the search, not the cost per iteration.

# NOTE: boundaries: ``bh_strategy="reflective"`` (mirror at the bound, repeated until inside) stands in for
# apsojax's damping wall; pyswarms' default "periodic" would wrap a knee angle from one limit to the other.
# Velocities are left unmodified at a bound (vh "unmodified"; pyswarms' "invert" tests the *old* position,
# which is always inside, so it would do nothing either).
# NOTE: iterations: pyswarms' `optimize(iters)` evaluates, then moves, `iters` times, so iters = 61 gives the
# same 61 evaluations per step as apsojax (initial swarm + 60 moves), 7320 per frame (+1 whole-body score);
# its last move is never evaluated.
# NOTE: pyswarms draws from NumPy's global RNG; each step seeds it from ``rng`` (reproducible, but it
# changes the global state).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

try:  # imported as experiments.pyswarms_hpso, or run / imported from experiments/
    from .numpy_hpso import (
        F32,
        NpCams,
        NpHierarchy,
        NpModel,
        NpObs,
        NpPSO,
        init_swarm,
        load_problem,
        n_iterations,
        numpy_coverage,
        numpy_fitness,
        step_setup,
    )
except ImportError:
    from numpy_hpso import (
        F32,
        NpCams,
        NpHierarchy,
        NpModel,
        NpObs,
        NpPSO,
        init_swarm,
        load_problem,
        n_iterations,
        numpy_coverage,
        numpy_fitness,
        step_setup,
    )

INERTIA = ("exp_decay", "paper", "mean")


def mean_inertia(p: NpPSO) -> float:
    """Mean of w_k = A exp(−k Δα) over the schedule's moves (≈ 0.634 for A = 2, Δα = ln 20 / 60)."""
    n = n_iterations(p.inertia_start, p.delta_alpha, p.inertia_stop)
    return float(np.mean(p.inertia_start * np.exp(-np.arange(n) * p.delta_alpha)))


def _optimizer(n_particles: int, x0, v0, lower, upper, p: NpPSO, inertia: str):
    import pyswarms as ps

    A = p.inertia_start
    w = {"exp_decay": 0.6 + A / math.e, "paper": A, "mean": mean_inertia(p)}[inertia]
    oh = {"w": "exp_decay"} if inertia == "exp_decay" else None
    opt = ps.single.GlobalBestPSO(
        n_particles,
        x0.shape[1],
        options={"c1": p.c1, "c2": p.c2, "w": w},
        bounds=(lower, upper),
        oh_strategy=oh,
        bh_strategy="reflective",
        init_pos=x0,
    )
    opt.swarm.velocity = v0.astype(np.float64)  # pyswarms would draw U[0, 1) in every unit: use apsojax's
    if inertia == "paper":  # w_k = A exp(-k Δα) at move k (pyswarms calls the handler with iternow = k)
        opt.oh.strategies["paper"] = lambda start, opt_name, iternow, **_: A * math.exp(-iternow * p.delta_alpha)
        opt.oh.strategy = {"w": "paper"}
    return opt


def pyswarms_hpso_frame(
    model_np: NpModel,
    cams_np: NpCams,
    obs_np: NpObs,
    hier_np: NpHierarchy,
    pso_np: NpPSO,
    pose_start,
    rng: np.random.Generator,
    n_particles: int = 10,
    *,
    fitness: str = "numpy",
    jax_inputs=None,
    inertia: str = "exp_decay",
) -> tuple[np.ndarray, int]:
    """One HPSO frame with pyswarms' `GlobalBestPSO` for each of the 12 steps; returns (pose, evaluations).

    ``fitness="jax"`` needs ``jax_inputs=(model, cams, obs)`` (e.g. ``(tr.model, tr.cameras, obs)``) and scores
    with the jitted `apsojax.fitness.evaluate` (compiled on its first call: warm it up before timing);
    ``covered_fixed`` then comes from `apsojax.fitness.coverage` (jitted) too.
    """
    if inertia not in INERTIA:
        raise ValueError(f"inertia must be one of {INERTIA}, got {inertia!r}")
    if fitness == "jax":
        if jax_inputs is None:
            raise ValueError("fitness='jax' needs jax_inputs=(model, cams, obs)")
        import equinox as eqx
        import jax.numpy as jnp

        from apsojax.fitness import coverage, evaluate

        model, cams, obs = jax_inputs
        cover = eqx.filter_jit(coverage)
    elif fitness != "numpy":
        raise ValueError(f"fitness must be 'numpy' or 'jax', got {fitness!r}")
    n_moves = n_iterations(pso_np.inertia_start, pso_np.delta_alpha, pso_np.inertia_stop)
    pose = np.array(pose_start, F32)
    total = 0
    for k in range(hier_np.dof_index.shape[0]):
        w_seg = hier_np.seg_weights[k]
        dofs, lower, upper, half, start = step_setup(model_np, hier_np, pso_np, k, pose)
        lo, hi = lower, upper  # the same search bounds as apsojax's (step_setup)
        x0, v0 = init_swarm(rng, start, half, lo, hi, n_particles)
        base = pose.copy()
        if fitness == "jax":
            w_j = jnp.asarray(w_seg)
            cov = cover(model, cams, obs, jnp.asarray(pose), jnp.asarray(w_seg <= 0))

            def fn(X):
                poses = np.repeat(base[None], X.shape[0], axis=0)
                poses[:, dofs] = X
                return np.asarray(evaluate(model, cams, obs, jnp.asarray(poses), w_j, covered_fixed=cov))
        else:
            cov = numpy_coverage(model_np, cams_np, obs_np, pose, w_seg <= 0)

            def fn(X):
                poses = np.repeat(base[None], X.shape[0], axis=0)
                poses[:, dofs] = X
                return numpy_fitness(model_np, cams_np, obs_np, poses, w_seg, cov)

        np.random.seed(int(rng.integers(2**32)))
        opt = _optimizer(
            n_particles, x0.astype(np.float64), v0, lo.astype(np.float64), hi.astype(np.float64), pso_np, inertia
        )
        iters = n_moves + 1
        _, best = opt.optimize(fn, iters=iters, verbose=False)
        pose[dofs] = best
        total += iters * n_particles
    if fitness == "jax":
        evaluate(model, cams, obs, jnp.asarray(pose[None])).block_until_ready()
    else:
        numpy_fitness(model_np, cams_np, obs_np, pose[None])
    return pose, total + 1


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fitness", choices=("numpy", "jax"), default="numpy")
    ap.add_argument("--inertia", choices=INERTIA, default="exp_decay")
    a = ap.parse_args(argv)
    p = load_problem()
    jin = (p.tracker.model, p.tracker.cameras, p.obs)
    if a.fitness == "jax":  # compile evaluate / coverage outside the timing
        pyswarms_hpso_frame(
            p.model_np,
            p.cams_np,
            p.obs_np,
            p.hier_np._replace(dof_index=p.hier_np.dof_index[:1]),
            p.pso_np,
            p.pose_start,
            np.random.default_rng(1),
            fitness="jax",
            jax_inputs=jin,
        )
    t0 = time.perf_counter()
    pose, ev = pyswarms_hpso_frame(
        p.model_np,
        p.cams_np,
        p.obs_np,
        p.hier_np,
        p.pso_np,
        p.pose_start,
        np.random.default_rng(0),
        fitness=a.fitness,
        jax_inputs=jin,
        inertia=a.inertia,
    )
    dt = time.perf_counter() - t0
    fit = numpy_fitness(p.model_np, p.cams_np, p.obs_np, np.stack([p.pose_start, pose, p.pose_gt]))
    print(
        f"pyswarms HPSO frame ({a.fitness} fitness, inertia {a.inertia}): {dt:.2f} s, {ev} evaluations; "
        f"whole-body fitness start/result/gt = {fit}"
    )


if __name__ == "__main__":
    main()
