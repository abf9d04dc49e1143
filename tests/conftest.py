"""Shared test fixtures: paths to the bundled real data, and compiled programs reused across tests."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

# One persistent XLA compilation cache for the whole session, shared with the subprocesses the tests start
# (the CLI, resume, sharding, distributed and notebook tests compile the same frame programs again and again:
# each is compiled once per session instead of once per process). A fresh folder per session, removed at the
# end, so no test passes on a program compiled by an earlier run. Set before jax is imported (jax reads these
# variables at import). The compile log the compilation-counting tests read is written on cache hits too.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _CACHE = tempfile.mkdtemp(prefix="apsojax-test-xla-cache-")
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402
import pytest  # noqa: E402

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


# The slowest files first, so that under pytest-xdist's --dist loadfile --no-loadscope-reorder (pyproject's
# addopts) the long ones start at once and the short ones fill in around them (longest-first: the last file
# to start is a short one). Seconds per file: the sum of its tests' --durations, whole suite on the 2-core VM
# at 7d16200 under load 4-7 (1963 s in all): track 756, initialise 529, resume 338, driver 329, sharding 307,
# cli 228, notebooks 208, fitness 157, distributed 152, partial 82, lost_views 77, pso 63, apf 61, body 58,
# keypoints 56, export 49, config 42, the others under 40.
_SLOW_FIRST = (
    "test_track.py",
    "test_initialise.py",
    "test_resume.py",
    "test_driver.py",
    "test_sharding.py",
    "test_cli.py",
    "test_notebooks.py",
    "test_fitness.py",
    "test_distributed.py",
    "test_partial.py",
    "test_lost_views.py",
    "test_pso.py",
    "test_apf.py",
    "test_limbs.py",
    "test_body.py",
    "test_keypoints.py",
    "test_export.py",
    "test_config.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(_SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the order within a file is kept
