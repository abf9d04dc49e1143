"""Tests for APSO's adaptive starting inertia (`apsojax.adaptive`): the Fig. 2 state machine, the §6.1 repeat
rule, the §6.2 thresholds (three equal bands), threshold files and the bundled defaults."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax import adaptive
from apsojax.adaptive import ThresholdError, Thresholds, default_thresholds, next_level, should_repeat
from apsojax.hierarchy import hpso_hierarchy

TAU0, TAU1 = 1.2, 1.5


def levels(q, tau0=TAU0, tau1=TAU1):
    return np.asarray(next_level(jnp.asarray(q, jnp.float32), jnp.float32(tau0), jnp.float32(tau1))).tolist()


# --- Fig. 2 ----------------------------------------------------------------------------------------------


def test_inertia_values_are_ordered():
    assert adaptive.W0 < adaptive.W1 < adaptive.W2
    assert adaptive.TOP_LEVEL == 2


def test_next_level_follows_fig2_with_inclusive_boundaries():
    # good: f >= tau1 -> w0; average: tau0 <= f < tau1 -> w1; bad: f < tau0 -> w2
    assert levels([2.0, 1.6, TAU1]) == [0, 0, 0]
    assert levels([TAU0, 1.3, 1.4999]) == [1, 1, 1]
    assert levels([1.1999, 0.5, -3.0]) == [2, 2, 2]
    # tau0 == tau1: no average band
    assert levels([0.9, 1.0, 1.1], tau0=1.0, tau1=1.0) == [2, 0, 0]
    out = next_level(jnp.asarray([1.0]), TAU0, TAU1)
    assert out.dtype == jnp.int32


def test_next_level_per_step_thresholds_under_jit_and_vmap():
    tau0 = jnp.asarray([1.0, 1.2, 1.4], jnp.float32)
    tau1 = jnp.asarray([1.1, 1.3, 1.6], jnp.float32)
    q = jnp.asarray([1.1, 1.25, 1.3], jnp.float32)  # step 0 good, step 1 average, step 2 bad
    np.testing.assert_array_equal(np.asarray(jax.jit(next_level)(q, tau0, tau1)), [0, 1, 2])
    batch = jnp.stack([q, q + 1.0, q - 1.0])  # trials × steps
    out = jax.jit(jax.vmap(next_level, in_axes=(0, None, None)))(batch, tau0, tau1)
    np.testing.assert_array_equal(np.asarray(out), [[0, 1, 2], [0, 0, 0], [2, 2, 2]])


def test_should_repeat_only_below_tau1_and_below_top_level():
    q = jnp.asarray([2.0, TAU1, 1.4, 1.0, 1.4, 1.0, 2.0], jnp.float32)
    lv = jnp.asarray([0, 1, 0, 1, 2, 2, 2], jnp.int32)
    want = [False, False, True, True, False, False, False]
    assert np.asarray(jax.jit(should_repeat)(q, TAU1, lv)).tolist() == want
    # exhaustive over a grid of qualities and levels
    for qq in (0.0, TAU0, 1.3, TAU1, 1.8):
        for level in (0, 1, 2):
            assert bool(should_repeat(jnp.float32(qq), TAU1, jnp.int32(level))) == (qq < TAU1 and level < 2)


# A toy step: the search at level L finds the fitness FITNESS[L] (quality 2 − f) at position x = centre + L + 1,
# costing 10 × (L + 1) evaluations; the real loop (adaptive.search_with_repeats) runs on it under jit and vmap.
def _toy_search(fitness_by_level, results=(0, 0, 0)):
    table = jnp.asarray(fitness_by_level, jnp.float32)
    codes = jnp.asarray(results, jnp.int32)

    def search(level, centre, key):
        noise = jax.random.uniform(key, centre.shape) * 1e-3  # keys differ per repeat
        return adaptive.Search(
            centre + level.astype(centre.dtype) + 1.0 + noise, table[level], 10 * (level + 1), codes[level]
        )

    return search


def _repeat(fitness_by_level, level0=0, results=(0, 0, 0), top=adaptive.TOP_LEVEL):
    run = jax.jit(
        lambda lv: adaptive.search_with_repeats(
            _toy_search(fitness_by_level, results), jnp.zeros(2), lv, jnp.float32(TAU1), jax.random.key(0), top=top
        )
    )
    best, repeats = run(jnp.int32(level0))
    return best, int(repeats)


def test_repeat_loop_ends_at_good_estimate_or_top_level():
    """§6.1 as the real loop: the level rises one step per repeat until the estimate is good or the level is w2;
    every search's evaluations count, the best estimate over the repeats is kept."""
    q = lambda *qs: [2.0 - x for x in qs]  # noqa: E731  qualities -> fitness
    best, rep = _repeat(q(2.0, 0.0, 0.0))  # good at once: no repeat
    assert rep == 0 and int(best.evaluations) == 10
    best, rep = _repeat(q(1.3, 1.6, 0.0))  # average, then good
    assert rep == 1 and int(best.evaluations) == 10 + 20
    np.testing.assert_allclose(best.f, 2.0 - 1.6)
    assert float(best.x[0]) > 1.5  # the second search's estimate (it started from the first one's)
    best, rep = _repeat(q(0.0, 1.0, 0.5))  # never good: stops at the top level, keeps the best (level 1)
    assert rep == 2 and int(best.evaluations) == 10 + 20 + 30
    np.testing.assert_allclose(best.f, 2.0 - 1.0)
    best, rep = _repeat(q(0.0, 0.0, 2.0))
    assert rep == 2 and float(best.f) == 0.0
    best, rep = _repeat(q(0.0, 0.0, 0.0), level0=2)  # already at the top: no repeat whatever the quality
    assert rep == 0 and int(best.evaluations) == 30
    _, rep = _repeat(q(1.3, 1.3, 1.3), level0=1)
    assert rep == 1


def test_escape_level_runs_only_when_w2_is_still_not_good():
    """The tracker's escape search (a level 3 above §6.1's w2, `top=3`): reached only after a w2 search below τ1,
    never from a good estimate; `top` may be an array (the tracker gates it on a parameter)."""
    q = lambda *qs: [2.0 - x for x in qs]  # noqa: E731
    best, rep = _repeat(q(0.0, 0.0, 0.5, 1.0), results=(0, 0, 0, 0), top=jnp.int32(3))
    assert rep == 3 and int(best.evaluations) == 10 + 20 + 30 + 40
    np.testing.assert_allclose(best.f, 2.0 - 1.0)
    best, rep = _repeat(q(0.0, 0.0, 1.6, 1.9), results=(0, 0, 0, 0), top=jnp.int32(3))  # w2 was good: no escape
    assert rep == 2 and int(best.evaluations) == 60
    best, rep = _repeat(q(2.0, 0.0, 0.0, 0.0), results=(0, 0, 0, 0), top=jnp.int32(3))
    assert rep == 0
    best, rep = _repeat(q(0.0, 0.0, 0.5, 1.0), results=(0, 0, 0, 0), top=jnp.int32(2))  # escape off
    assert rep == 2 and int(best.evaluations) == 60


def test_repeat_loop_keeps_the_worst_result_code_and_vmaps():
    best, _ = _repeat([2.0 - 1.0, 2.0 - 1.0, 0.0], results=(0, 1, 0))  # the second search was cut short
    assert int(best.result) == 1
    fits = jnp.asarray([[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [2.0, 2.0, 2.0]], jnp.float32)  # trials × levels

    def one(f):
        search = lambda lv, c, k: adaptive.Search(c + lv.astype(c.dtype), f[lv], jnp.int32(1), jnp.int32(0))  # noqa: E731
        return adaptive.search_with_repeats(search, jnp.zeros(1), jnp.int32(0), jnp.float32(TAU1), jax.random.key(1))

    best, reps = jax.jit(jax.vmap(one))(fits)
    np.testing.assert_array_equal(np.asarray(reps), [0, 1, 2])
    np.testing.assert_array_equal(np.asarray(best.evaluations), [1, 2, 3])


# --- §6.2: thresholds from ground-truth qualities ---------------------------------------------------------


def test_from_qualities_splits_min_max_into_three_equal_bands():
    q = np.array([[1.0, 0.0, 5.0], [1.3, 3.0, 5.0], [1.6, 1.5, 5.0], [1.45, 2.0, 5.0]])  # frames × steps
    th = Thresholds.from_qualities(q, steps=("a", "b", "c"), source="hand-made")
    np.testing.assert_allclose(th.tau0, [1.2, 1.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(th.tau1, [1.4, 2.0, 5.0], atol=1e-12)
    lo, hi = q.min(0), q.max(0)
    t0, t1 = np.array(th.tau0), np.array(th.tau1)
    np.testing.assert_allclose(t0 - lo, t1 - t0, atol=1e-12)
    np.testing.assert_allclose(t1 - t0, hi - t1, atol=1e-12)
    assert th.steps == ("a", "b", "c") and th.source == "hand-made"
    tau0, tau1 = th.arrays()
    assert tau0.shape == tau1.shape == (3,) and tau0.dtype == jnp.float32
    with pytest.raises(ThresholdError, match="frames, steps"):
        Thresholds.from_qualities(np.zeros(5))
    with pytest.raises(ThresholdError, match="finite"):
        Thresholds.from_qualities(np.array([[1.0], [np.nan]]))


def test_thresholds_validation():
    with pytest.raises(ThresholdError, match="tau0"):
        Thresholds((1.0, 2.0), (1.5,))
    with pytest.raises(ThresholdError):
        Thresholds((), ())
    with pytest.raises(ThresholdError, match="<="):
        Thresholds((1.6,), (1.5,))
    with pytest.raises(ThresholdError, match="finite"):
        Thresholds((float("nan"),), (1.5,))


# --- files -----------------------------------------------------------------------------------------------


def test_thresholds_yaml_round_trip(tmp_path):
    th = Thresholds((1.1, 1.2), (1.3, 1.2), steps=("position", "orientation"), source="test: 2 frames")
    path = tmp_path / "thresholds.yaml"
    th.to_yaml(path)
    assert Thresholds.from_yaml(path) == th


@pytest.mark.parametrize(
    "text, match",
    [
        ("- 1.0\n- 2.0\n", "mapping"),
        ("tau0: [1.0, 1.1]\n", "mapping"),
        ("tau0: [1.0\n", "not valid YAML"),
        ("tau0: [1.0, 1.6]\ntau1: [1.5, 1.5]\n", "<="),
        ("tau0: [.nan]\ntau1: [1.5]\n", "finite"),
        ("tau0: [1.0, 1.1]\ntau1: [1.5]\n", "one value per step"),
        ("tau0: []\ntau1: []\n", "one value per step"),
        ("tau0: [abc]\ntau1: [1.5]\n", "abc"),
        ("tau0: 1.0\ntau1: 1.5\n", "iterable"),
    ],
)
def test_bad_threshold_files_raise_naming_the_file(tmp_path, text, match):
    path = tmp_path / "bad_thresholds.yaml"
    path.write_text(text)
    with pytest.raises(ThresholdError, match=match) as e:
        Thresholds.from_yaml(path)
    assert str(path) in str(e.value)


def test_threshold_file_with_step_names_of_the_wrong_length_is_rejected(tmp_path):
    path = tmp_path / "mismatch.yaml"
    path.write_text("steps: [position, orientation, torso]\ntau0: [1.0]\ntau1: [1.5]\n")
    with pytest.raises(ThresholdError) as e:
        Thresholds.from_yaml(path)
    assert str(path) in str(e.value)


def test_missing_threshold_file_names_the_file(tmp_path):
    path = tmp_path / "absent.yaml"
    with pytest.raises(ThresholdError, match="not found") as e:
        Thresholds.from_yaml(path)
    assert str(path) in str(e.value)


# --- bundled defaults ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("silhouette, scoring", [("symmetric", "placed"), ("paper", "whole")])
def test_bundled_defaults_load_with_12_steps(silhouette, scoring):
    th = default_thresholds(silhouette, scoring)
    assert len(th.tau0) == len(th.tau1) == 12
    assert th.steps == hpso_hierarchy().names
    assert all(a <= b for a, b in zip(th.tau0, th.tau1))
    assert all(np.isfinite(th.tau0)) and all(np.isfinite(th.tau1))
    assert all(t <= 2.0 for t in th.tau1)  # quality = 2 − fitness is at most 2
    # the file records which scoring it was derived for (the bands differ per step even for "whole": later
    # steps' DOFs are scored at the previous frame's ground truth, see adaptive.step_qualities)
    assert f"silhouette={silhouette}" in th.source and f"scoring={scoring}" in th.source


def test_default_thresholds_default_arguments():
    assert default_thresholds() == default_thresholds("symmetric", "placed")


@pytest.mark.parametrize("silhouette, scoring", [("symmetric", "everything"), ("chamfer", "placed")])
def test_unknown_default_combination_raises(silhouette, scoring):
    with pytest.raises(ThresholdError, match="no bundled thresholds") as e:
        default_thresholds(silhouette, scoring)
    assert silhouette in str(e.value) and scoring in str(e.value)


# --- the online rule: thresholds from the run's own qualities ----------------------------------------------

ONLINE = adaptive.OnlineParams.create()


def _online_levels(stream, p=ONLINE):
    """Feed a (frames, steps) quality stream through the online rule as the tracker does: each frame's levels
    from the statistics of the frames before, then the frame folded in. Returns (levels, last τ0, last τ1)."""

    def frame(stats, qs):
        q, seen = qs
        tau0, tau1 = adaptive.online_thresholds(stats, seen, p)
        return adaptive.running_update(stats, q, seen, p), (next_level(q, tau0, tau1), tau0, tau1)

    stream = jnp.asarray(stream, jnp.float32)
    seen = jnp.arange(len(stream)) > 0
    zero = adaptive.RunningStats(jnp.zeros(stream.shape[1:]), jnp.zeros(stream.shape[1:]))
    _, (lv, t0, t1) = jax.jit(lambda s: jax.lax.scan(frame, zero, (s, seen)))(stream)
    return np.asarray(lv), np.asarray(t0), np.asarray(t1)


def _steady(n=40, level=1.4, wiggle=0.004, steps=3):
    t = np.arange(n)[:, None] + np.arange(steps)[None]
    return level + wiggle * np.sin(1.7 * t)  # a steady stream with a small, irregular wiggle


def test_online_steady_stream_settles_at_w0():
    lv, t0, t1 = _online_levels(_steady())
    assert np.all(lv[0] == 0)  # the first frame has no statistics: no repeat, the next frame at w0
    assert np.all(lv[10:] == 0)
    assert np.all(t0[-1] <= t1[-1]) and np.all(t1[-1] < 1.4 - 0.004)
    # the decisions are the same for a stream shifted by a constant (another clutter, body or rig)
    np.testing.assert_array_equal(_online_levels(_steady() + 0.25)[0], lv)


def test_online_sudden_drop_repeats_at_w1_then_w2():
    q = _steady()
    _, t0, t1 = _online_levels(q)
    tau1 = float(t1[-1, 0])
    # after the steady stream a frame's step falls well below what the run usually reaches: the §6.1 loop
    # searches it again at w1, then at w2
    drop = 1.4 - 10 * ONLINE.floor
    best, reps = _repeat_with(2.0 - np.array([drop, drop, drop]), tau1)
    assert reps == 2 and int(best.evaluations) == 10 + 20 + 30
    # ... and the next frame of that step starts at w2 (Fig. 2: below τ0)
    stream = np.concatenate([q, np.full((1, 3), drop)])
    assert np.all(_online_levels(stream)[0][-1] == 2)
    # a smaller dip (between τ0 and τ1) starts the next frame at w1
    mid = (float(t0[-1, 0]) + tau1) / 2
    assert _online_levels(np.concatenate([q, np.full((1, 3), mid)]))[0][-1, 0] == 1


def _repeat_with(fitness_by_level, tau1):
    run = jax.jit(
        lambda: adaptive.search_with_repeats(
            _toy_search(fitness_by_level), jnp.zeros(2), jnp.int32(0), jnp.float32(tau1), jax.random.key(0)
        )
    )
    best, reps = run()
    return best, int(reps)


def test_online_statistics_are_robust_to_one_outlier_and_follow_a_lasting_change():
    q = _steady(steps=1)
    one = np.concatenate([q, [[0.5]], _steady(10, steps=1)])  # one lost frame, then back to normal
    lv, _, t1 = _online_levels(one)
    assert lv[len(q), 0] == 2  # the outlier itself: bad
    assert np.all(lv[len(q) + 2 :, 0] == 0)  # back at w0 at once: the outlier hardly moved the statistics
    assert abs(float(t1[len(q) + 1, 0]) - float(t1[len(q) - 1, 0])) < 0.01
    shifted = np.concatenate([q, _steady(40, level=1.3, steps=1)])  # the quality level drops for good
    lv, _, _ = _online_levels(shifted)
    assert lv[len(q), 0] == 2 and np.all(lv[-10:, 0] == 0)  # noticed, then learned as the new normal


def test_online_params_are_checked():
    with pytest.raises(ValueError, match="k1 <= k0"):
        adaptive.OnlineParams.create(k1=2.0, k0=1.0)
    with pytest.raises(ValueError, match="rate"):
        adaptive.OnlineParams.create(rate=0.0)
