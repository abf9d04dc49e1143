"""Tests for the HPSO hierarchy (`apsojax.hierarchy`): the 12 steps of the paper's Table 2, the padded index
tables, `scatter_dofs` under jit/vmap, segment weights of the two scoring modes, and the flat baseline."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax.body import DOF_INDEX, DOF_NAMES, SEGMENT_NAMES
from apsojax.hierarchy import TABLE2, flat_hierarchy, hpso_hierarchy, scatter_dofs

# Written out from the paper's Table 2 (names and DOFs, in order).
PAPER_TABLE2 = (
    ("position", ("rx", "ry", "rz")),
    ("orientation", ("alpha1", "beta1", "gamma1")),
    ("torso", ("beta2", "gamma2")),
    ("left upper arm", ("alpha3", "beta3", "alpha4", "beta4")),
    ("left lower arm", ("gamma4", "beta5")),
    ("right upper arm", ("alpha6", "beta6", "alpha7", "beta7")),
    ("right lower arm", ("gamma7", "beta8")),
    ("head", ("alpha9", "beta9", "gamma9")),
    ("left upper leg", ("alpha10", "beta10")),
    ("left lower leg", ("gamma10", "beta11")),
    ("right upper leg", ("alpha12", "beta12")),
    ("right lower leg", ("gamma12", "beta13")),
)
SEED = 2009


@pytest.fixture(scope="module", params=["placed", "whole"])
def hier(request):
    return hpso_hierarchy(request.param)


def test_table2_steps_names_and_dofs_in_order():
    assert len(TABLE2) == 12
    assert [(s.name, tuple(s.dofs)) for s in TABLE2] == list(PAPER_TABLE2)
    assert hpso_hierarchy().names == tuple(n for n, _ in PAPER_TABLE2)
    assert flat_hierarchy().names == ("all",)
    # spot checks quoted in the paper
    assert TABLE2[3].dofs == ("alpha3", "beta3", "alpha4", "beta4")
    assert TABLE2[4].dofs == ("gamma4", "beta5")
    assert TABLE2[7].name == "head" and TABLE2[7].dofs == ("alpha9", "beta9", "gamma9")
    assert TABLE2[9].dofs == ("gamma10", "beta11")
    for s in TABLE2:
        assert len(s.half_range) == len(s.dofs) and all(r > 0 for r in s.half_range)


def test_every_dof_appears_exactly_once(hier):
    names = [d for s in TABLE2 for d in s.dofs]
    assert sorted(names) == sorted(DOF_NAMES) and len(names) == len(set(names)) == 31
    idx = np.asarray(hier.dof_index)[np.asarray(hier.dof_valid)]
    assert sorted(idx.tolist()) == list(range(31))


def test_index_tables_match_table2_and_padding_is_pinned(hier):
    assert hier.n_steps == 12 and hier.max_dofs == 4
    idx, valid, rng = (np.asarray(a) for a in (hier.dof_index, hier.dof_valid, hier.half_range))
    assert idx.shape == valid.shape == rng.shape == (12, 4)
    assert valid.dtype == bool
    for k, (_, dofs) in enumerate(PAPER_TABLE2):
        n = len(dofs)
        assert valid[k].tolist() == [True] * n + [False] * (4 - n)
        assert idx[k, :n].tolist() == [DOF_INDEX[d] for d in dofs]
        assert np.all(rng[k, :n] > 0)
        assert np.all(rng[k, n:] == 0.0), f"step {k + 1}: padded slots must have zero search range"
        assert np.all((idx[k] >= 0) & (idx[k] < 31))
    # ranges: mm for the position, radians (converted from degrees) for angles
    np.testing.assert_allclose(rng[0, :3], TABLE2[0].half_range)
    np.testing.assert_allclose(rng[1, :3], np.deg2rad(TABLE2[1].half_range), rtol=1e-6)


def test_unknown_scoring_is_rejected():
    with pytest.raises(ValueError, match="scoring"):
        hpso_hierarchy("everything")


# --- scatter_dofs -----------------------------------------------------------------------------------


def test_scatter_dofs_writes_only_valid_slots(hier):
    rng = np.random.default_rng(SEED)
    pose = jnp.asarray(rng.normal(size=31), jnp.float32)
    scatter = jax.jit(scatter_dofs)
    for k in range(hier.n_steps):
        idx, valid = hier.dof_index[k], hier.dof_valid[k]
        values = jnp.asarray(rng.normal(size=4) + 10.0, jnp.float32)  # padded values differ from the pose
        out = np.asarray(scatter(pose, idx, valid, values))
        expect = np.asarray(pose).copy()
        for j in range(4):
            if bool(valid[j]):
                expect[int(idx[j])] = float(values[j])
        np.testing.assert_allclose(out, expect, rtol=1e-6, err_msg=f"step {k + 1}")


def test_scatter_dofs_with_padding_duplicating_a_valid_index():
    """A padded slot that repeats a valid slot's index (here both point at rx) must not change what the valid
    slot writes, whatever value the padded slot carries."""
    pose = jnp.arange(31, dtype=jnp.float32)
    idx = jnp.asarray([0, 1, 2, 0], jnp.int32)
    valid = jnp.asarray([True, True, True, False])
    values = jnp.asarray([100.0, 101.0, 102.0, -555.0], jnp.float32)
    out = np.asarray(jax.jit(scatter_dofs)(pose, idx, valid, values))
    expect = np.arange(31, dtype=np.float32)
    expect[:3] = [100.0, 101.0, 102.0]
    np.testing.assert_array_equal(out, expect)
    # padded slot duplicating a DOF that is *not* in the step: the pose keeps its value
    idx2 = jnp.asarray([5, 6, 0, 0], jnp.int32)
    valid2 = jnp.asarray([True, True, False, False])
    out2 = np.asarray(scatter_dofs(pose, idx2, valid2, values))
    expect2 = np.arange(31, dtype=np.float32)
    expect2[[5, 6]] = [100.0, 101.0]
    np.testing.assert_array_equal(out2, expect2)


def test_scatter_dofs_under_vmap_and_scan(hier):
    """All 12 steps applied in a `lax.scan` (as the tracker does) write every DOF exactly once."""
    pose0 = jnp.zeros(31, jnp.float32)
    target = jnp.arange(1.0, 32.0, dtype=jnp.float32)

    def step(pose, xs):
        idx, valid = xs
        return scatter_dofs(pose, idx, valid, target[idx]), None

    final, _ = jax.jit(lambda p: jax.lax.scan(step, p, (hier.dof_index, hier.dof_valid)))(pose0)
    np.testing.assert_array_equal(np.asarray(final), np.asarray(target))
    # vmap over a batch of particles' values for one step (step 2: 3 DOFs + 1 padded slot)
    vals = jnp.asarray(np.random.default_rng(SEED + 1).normal(size=(8, 4)), jnp.float32)
    out = jax.vmap(scatter_dofs, in_axes=(None, None, None, 0))(pose0, hier.dof_index[1], hier.dof_valid[1], vals)
    assert out.shape == (8, 31)
    np.testing.assert_allclose(np.asarray(out[:, 3:6]), np.asarray(vals[:, :3]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out[:, :3]), 0.0)
    np.testing.assert_array_equal(np.asarray(out[:, 6:]), 0.0)


# --- segment weights ---------------------------------------------------------------------------------


def test_whole_scoring_weights_every_segment_in_every_step():
    w = np.asarray(hpso_hierarchy("whole").seg_weights)
    assert w.shape == (12, len(SEGMENT_NAMES))
    np.testing.assert_array_equal(w, 1.0)


def test_placed_scoring_grows_monotonically_to_the_whole_body():
    w = np.asarray(hpso_hierarchy("placed").seg_weights)
    assert w.shape == (12, len(SEGMENT_NAMES))
    assert set(np.unique(w).tolist()) <= {0.0, 1.0}
    assert np.all(np.diff(w, axis=0) >= 0), "a segment once placed must stay scored"
    np.testing.assert_array_equal(w[-1], 1.0)
    assert w[0].sum() > 0 and w[0].sum() < len(SEGMENT_NAMES)
    seg = {s: i for i, s in enumerate(SEGMENT_NAMES)}
    # the trunk is scored from step 1; a limb's lower segments only from its lower-limb step
    assert w[0, seg["torso"]] == 1.0 and w[0, seg["pelvis"]] == 1.0
    assert w[3, seg["llowerarm"]] == 0.0 and w[4, seg["llowerarm"]] == 1.0
    assert w[8, seg["lupperleg"]] == 1.0 and w[8, seg["llowerleg"]] == 0.0 and w[9, seg["llowerleg"]] == 1.0
    assert w[10, seg["rupperleg"]] == 1.0 and w[10, seg["rlowerleg"]] == 0.0


# --- flat baseline ------------------------------------------------------------------------------------


def test_flat_hierarchy_is_one_31_dof_step():
    h = flat_hierarchy()
    assert h.n_steps == 1 and h.max_dofs == 31
    assert np.asarray(h.dof_index)[0].tolist() == list(range(31))
    assert np.all(np.asarray(h.dof_valid))
    assert np.all(np.asarray(h.half_range) > 0)
    np.testing.assert_array_equal(np.asarray(h.seg_weights), 1.0)
    # its ranges are the hierarchy's ranges, DOF by DOF
    hh = hpso_hierarchy()
    valid = np.asarray(hh.dof_valid)
    flat_rng = np.asarray(h.half_range)[0]
    np.testing.assert_allclose(flat_rng[np.asarray(hh.dof_index)[valid]], np.asarray(hh.half_range)[valid])
