"""Sharded trials and chunks (jax.sharding over 4 forced host devices) give the unsharded results."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parent / "scripts" / "sharded_vs_unsharded.py"


@pytest.fixture(scope="module")
def report():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, str(SCRIPT)], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_four_devices_are_used(report):
    assert report["devices"] == 4 and report["mesh_devices"] == 4


def test_sharded_trials_equal_unsharded_with_the_same_keys(report):
    assert report["trials_pose_maxdiff"] == 0.0
    assert report["trials_evals_equal"]


def test_sharded_chunks_equal_each_chunk_run_alone(report):
    assert report["chunk_frames"] == report["alone_frames"] == [1, 3, 5, 6, 8]
    assert report["chunks_pose_maxdiff"] == 0.0
    assert report["chunks_error_mm"] < 60.0  # a tiny swarm, but it tracks
    # the chunks' states are placed on the mesh as the program returns them: frame 2 does not compile again
    # (it did, 20-40 s in this test, until session 9)
    assert report["chunk_compilations"] == 1


def test_trial_mesh_uses_the_largest_dividing_device_count():
    import jax

    from apsojax.driver import trial_mesh

    cpus = jax.devices()[:1] * 1
    assert trial_mesh(6, cpus) is None  # one device: nothing to shard
    fake = [jax.devices()[0]] * 4  # the mesh only needs a device list; these are never run on
    assert trial_mesh(6, fake).devices.size == 3 and trial_mesh(8, fake).devices.size == 4
    assert trial_mesh(7, fake) is None
