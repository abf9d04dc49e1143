"""The body's lengths fitted over a tracked window (`apsojax.bodyfit`)."""

from __future__ import annotations

import numpy as np
import pytest

from apsojax.body import JOINT_NAMES, Body, BodyDims, joint_positions
from apsojax.bodyfit import fit_lengths_tracked
from apsojax.calibrate import keep_feet, with_lengths

_ANKLES = [JOINT_NAMES.index("lankle"), JOINT_NAMES.index("rankle")]


def test_keep_feet_lifts_the_root_with_longer_legs(example_tracker, example_gt_poses):
    dims, pose, up = example_tracker.dims, example_gt_poses[0], np.array([0.0, 0.0, 1.0])
    longer = with_lengths(dims, {"legs": 1.1})
    moved = keep_feet(dims, longer, pose, up)
    low = lambda d, p: float(np.asarray(joint_positions(Body.create(d), p))[_ANKLES, 2].min())  # noqa: E731
    assert low(longer, moved) == pytest.approx(low(dims, pose), abs=0.5)
    assert moved[2] > pose[2] + 40.0  # ~10% of a ~850 mm leg
    assert np.array_equal(moved[3:], pose[3:])


@pytest.mark.parametrize("search", ["coordinate", "parabolic"])
def test_a_short_torso_is_lengthened_by_tracking_a_window(example_seq, example_tracker, example_gt_poses, search):
    """The example's own body with its torso cut to 0.8: tracking three frames prefers it longer, and no other
    length moves (only the torso is searched, to keep the test short). (Measured: the window's fitness is 0.612
    at 0.8, 0.583 at 0.88-0.95 and 0.591 at 1.0 of the lengths estimated from the ground truth's joints.)"""
    dims = example_tracker.dims
    short = with_lengths(dims, {"torso": 0.8})
    fit = fit_lengths_tracked(
        example_seq,
        short,
        example_gt_poses[0],
        frames=3,
        trials=1,
        steps=(0.15,),
        groups=("torso",),
        search=search,
    )
    assert fit.frames == 3 and 2 <= fit.bodies <= 3 and fit.evaluations > 0
    assert fit.scales["torso"] == pytest.approx(1.15)  # 0.92 of the estimate's, against 0.8
    assert all(s == 1.0 for g, s in fit.scales.items() if g != "torso")
    assert fit.fitness_after < fit.fitness_before
    assert fit.dims.lengths["torso"] == pytest.approx(short.lengths["torso"] * 1.15)
    assert isinstance(fit.dims, BodyDims) and fit.dims.radii == short.radii
    # too short a sequence after the start: nothing is fitted, said by frames == 0
    none = fit_lengths_tracked(example_seq, short, example_gt_poses[0], start=example_seq.n_frames - 2)
    assert none.frames == 0 and none.dims is short and none.bodies == 0
    with pytest.raises(ValueError, match="shoulders"):
        fit_lengths_tracked(example_seq, short, example_gt_poses[0], groups=("shoulders",))
