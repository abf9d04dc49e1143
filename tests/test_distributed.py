"""Trials across two `jax.distributed` processes (CPU, coordinator on 127.0.0.1) equal a single-process run."""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from apsojax.distributed import _pack, _unpack, trial_blocks
from apsojax.results import TrackResult

SCRIPT = Path(__file__).parent / "scripts" / "two_process.py"
# the whole job (240 s was too short at load ~25: a worker still compiling was killed); each process also bounds
# its own waits (initialize, heartbeat, shutdown)
TIMEOUT_S = 600
FIELDS = [f for f in TrackResult._fields if f != "seconds"]  # the records, exact


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_all(commands: list[tuple[list[str], dict]]) -> list[subprocess.CompletedProcess]:
    """Start every command at once; wait until all end, killing the rest if one fails or time runs out."""
    procs = [
        subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for cmd, env in commands
    ]
    deadline = time.monotonic() + TIMEOUT_S
    try:
        while any(p.poll() is None for p in procs):
            if time.monotonic() > deadline or any(p.poll() not in (None, 0) for p in procs):
                break
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    done = []
    for p, (cmd, _) in zip(procs, commands):
        out, err = p.communicate(timeout=30)
        done.append(subprocess.CompletedProcess(cmd, p.returncode, out, err))
    return done


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_process")
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    base.update(JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    port = str(free_port())
    env = dict(base, XLA_FLAGS="--xla_force_host_platform_device_count=1")
    py = [sys.executable, str(SCRIPT)]
    # the reference first, then the two workers together: the workers read its frame program from the session's
    # persistent compilation cache (tests/conftest.py) instead of all three compiling it at once
    done = run_all([(py + ["reference", str(out)], env)])
    done = run_all([(py + ["worker", str(i), port, str(out)], env) for i in range(2)]) + done
    for d in done:
        assert d.returncode == 0, f"{d.args[2:]} exited with {d.returncode}:\n{d.stderr[-3000:]}"
    info = [json.loads(d.stdout.strip().splitlines()[-1]) for d in done]
    return info, {p.stem: dict(np.load(p)) for p in out.glob("*.npz")}


def test_two_processes_each_own_their_block(runs):
    info, _ = runs
    workers = info[:2]
    assert [w["process_index"] for w in workers] == [0, 1]
    assert all(w["process_count"] == 2 and w["devices"] == 2 and w["local_devices"] == 1 for w in workers)
    assert [w["block"] for w in workers] == [[0, 1], [2, 3]]
    assert all(w["trials"] == 4 for w in workers)  # each has every trial after the gather
    assert info[2] == {"process_count": 1, "devices": 1}


def same(a: dict, b: dict, trials=slice(None)) -> list[str]:
    """The record fields where ``a`` and ``b`` (``b``'s ``trials``) differ in dtype or in any bit."""
    return [
        f
        for f in FIELDS
        if a[f].dtype != b[f].dtype or not np.array_equal(a[f], b[f] if f == "frames" else b[f][trials])
    ]


def test_gathered_results_equal_a_single_process_run_bitwise(runs):
    _, res = runs
    ref = res["reference"]
    assert ref["poses"].shape == (4, 2, 31)
    assert len(np.unique(ref["poses"][:, -1], axis=0)) == 4  # four different trials
    for name in ("worker0", "worker1"):
        assert same(res[name], ref) == [], name
        assert res[name]["seconds"].dtype == np.float64 and res[name]["seconds"].shape == (2,)
        assert np.all(res[name]["seconds"] > 0)


def test_one_process_equals_tracker_run(runs):
    _, res = runs
    assert same(res["run_2"], res["reference"], slice(0, 2)) == []
    assert same(res["distributed_2"], res["run_2"]) == []


@pytest.mark.parametrize("trials, procs", [(4, 2), (5, 2), (7, 3), (3, 3), (1, 1)])
def test_trial_blocks_are_contiguous_balanced_and_cover_every_trial(trials, procs):
    blocks = trial_blocks(trials, procs)
    assert [i for b in blocks for i in b] == list(range(trials))
    assert max(map(len, blocks)) - min(map(len, blocks)) <= 1


def test_trial_blocks_refuse_a_process_without_trials():
    with pytest.raises(ValueError, match="3 trials"):
        trial_blocks(3, 4)


def test_uneven_blocks_are_gathered_in_trial_order_with_exact_dtypes():
    # what process_allgather does, for 5 trials over 2 processes (blocks of 3 and 2): stack what each sends
    rng = np.random.default_rng(0)
    frames = np.arange(1, 4)

    def result(trials, seconds):  # every per-trial field of a TrackResult, float32 or int32
        shapes = {"poses": (31,), "joints": (15, 3), "fitness": (), "evaluations": ()}
        fields = [
            rng.normal(size=(trials, 3) + shapes[f]).astype(np.float32)
            if f in ("poses", "joints", "fitness")
            else rng.integers(0, 9, size=(trials, 3) + shapes.get(f, (12,))).astype(np.int32)
            for f in TrackResult._fields[:-2]
        ]
        return TrackResult(*fields, seconds=np.asarray(seconds), frames=frames)

    blocks = trial_blocks(5, 2)
    local = [result(3, [1.25, 0.5, 0.1]), result(2, [1.0, 0.75, 0.2])]
    sent = [_pack(r, blocks) for r in local]
    got = _unpack([np.stack(s) for s in zip(*sent)], blocks, local[1])
    for i, f in enumerate(TrackResult._fields[:-2]):
        want = np.concatenate([local[0][i], local[1][i]])
        assert got[i].dtype == want.dtype and np.array_equal(got[i], want), f
    assert got.seconds.dtype == np.float64 and got.seconds.tolist() == [1.25, 0.75, 0.2]
    assert np.array_equal(got.frames, frames)
