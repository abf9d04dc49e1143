"""Shared test fixtures: paths to the bundled real data, and compiled programs reused across tests."""

from __future__ import annotations

from pathlib import Path

import jax
import pytest

# As optimistix's test conftest: strict dtype promotion, so no test passes on a silent int -> float or
# float32 -> float64 promotion (warnings are errors too: pyproject's filterwarnings).
jax.config.update("jax_numpy_dtype_promotion", "strict")

DATA = Path(__file__).resolve().parents[1] / "apsojax" / "data"
EXAMPLE = DATA / "example_walk"
EXAMPLE_TRUTH = Path(__file__).resolve().parent / "data" / "example_walk_truth"
CMU = DATA / "cmu"


@pytest.fixture(scope="session")
def example_path() -> Path:
    return EXAMPLE


@pytest.fixture(scope="session")
def example_truth_path() -> Path:
    return EXAMPLE_TRUTH


@pytest.fixture(scope="session")
def cmu_path() -> Path:
    return CMU


# ---- shared, expensive objects (compiled once per session) ----------------------------------------------


@pytest.fixture(scope="session")
def example_seq():
    from apsojax.sequence import load_sequence

    return load_sequence(EXAMPLE)


@pytest.fixture(scope="session")
def example_tracker(example_seq):
    """The default-configuration tracker of the example (body estimated and radii calibrated at frame 0)."""
    from apsojax import Tracker, TrackerConfig

    return Tracker.for_sequence(example_seq, TrackerConfig(method="hpso"))


@pytest.fixture(scope="session")
def example_gt_poses(example_seq, example_tracker):
    """IK of every ground-truth frame of the example, (30, 31)."""
    import numpy as np

    from apsojax.ik import fit_sequence

    return np.asarray(fit_sequence(example_tracker.body, np.asarray(example_seq.ground_truth), n_starts=8).pose)


@pytest.fixture(scope="session")
def example_obs(example_seq, example_tracker):
    """Device observations of every frame of the example (background subtraction)."""
    return [example_tracker.observations(example_seq, f) for f in range(example_seq.n_frames)]
