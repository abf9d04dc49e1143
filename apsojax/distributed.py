"""Trials across processes on JAX's own multi-process runtime (`jax.distributed`), e.g. one process per host.

Every process calls :func:`run_distributed` with the same arguments after ``jax.distributed.initialize()``.
Process p owns the contiguous block ``trial_blocks(trials, jax.process_count())[p]`` of trial indices and runs
it on its own devices (``jax.local_devices()``, sharded over them as :meth:`apsojax.Tracker.run` does), trial i
drawing from ``fold_in(key, i)`` with its *global* index i (``key = jax.random.key(seed)``), so the union of the
blocks is a single-process run of all the trials. The processes do not talk while tracking; at the end the
records are gathered to every process (`jax.experimental.multihost_utils.process_allgather`) in global trial
order. With one process this is ``Tracker.run`` on the local devices.

Equality with a single-process run is bitwise where every compiled program runs the same batch shape (trials
per device): see ``tests/scripts/two_process.py``. Different batch shapes may round differently (XLA
vectorises differently), so results then agree to float tolerance, not bit for bit.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .results import TrackResult

__all__ = ["trial_blocks", "run_distributed"]


def trial_blocks(n_trials: int, n_processes: int) -> list[range]:
    """Contiguous blocks of ``range(n_trials)``, one per process, sizes differing by at most one (the first
    ``n_trials % n_processes`` blocks are the larger)."""
    if n_processes < 1 or n_trials < n_processes:
        raise ValueError(f"{n_trials} trials cannot give each of {n_processes} processes a trial")
    q, r = divmod(n_trials, n_processes)
    starts = [p * q + min(p, r) for p in range(n_processes + 1)]
    return [range(a, b) for a, b in zip(starts[:-1], starts[1:])]


def run_distributed(
    tracker,
    seq,
    pose0=None,
    *,
    trials: int,
    seed: int = 0,
    key=None,
    start: int = 0,
    stop: int | None = None,
    devices=None,
    progress: bool = False,
    **run_kw,
) -> TrackResult:
    """Track frames ``start+1 .. stop-1`` of ``seq`` with ``trials`` trials split over the processes of a
    ``jax.distributed`` job; every process returns the whole `TrackResult` (all trials, global order).

    Arguments as :meth:`apsojax.Tracker.run`'s (batched; ``key``, default ``jax.random.key(seed)``, is the
    run's key; other keywords, e.g. ``on_frame`` or ``prefetch``, go to it). ``pose0`` defaults to the IK of
    the ground truth at ``start``; process 0's is used by all. ``devices`` (default ``jax.local_devices()``)
    must be this process's own. ``on_frame(frame, record, seconds)`` gets this process's records (its
    block's trials) as they are tracked. The result's ``seconds`` are, per frame, the largest of the
    processes' own frame times (the processes do not wait for each other per frame; the gather at the end
    does).
    """
    n_proc, me = jax.process_count(), jax.process_index()
    blocks = trial_blocks(trials, n_proc)
    block = blocks[me]
    devices = list(jax.local_devices() if devices is None else devices)
    foreign = [d for d in devices if d.process_index != me]
    if foreign:
        raise ValueError(f"process {me} was given devices of other processes: {foreign}")
    stop = seq.n_frames if stop is None else stop
    if stop <= start + 1:
        raise ValueError(f"no frames to track between start={start} and stop={stop}")
    pose0 = tracker.pose_from_ground_truth(seq, start) if pose0 is None else pose0
    pose0 = np.asarray(pose0, np.float32)
    if n_proc > 1:  # the same start on every host, whatever its IK rounding
        from jax.experimental.multihost_utils import broadcast_one_to_all

        pose0 = np.asarray(broadcast_one_to_all(pose0))
    key = jax.random.key(seed) if key is None else key
    # Tracker.init's states for this block, with the keys of the trials' global indices
    state = tracker.init(pose0, len(block))
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(block.start, block.stop))
    state = eqx.tree_at(lambda s: s.key, state, keys)
    local = tracker.run(seq, start=start, stop=stop, state=state, devices=devices, progress=progress, **run_kw)
    return local if n_proc == 1 else _gather(local, blocks)


def _gather(local: TrackResult, blocks: list[range]) -> TrackResult:
    """Every process's block of ``local`` (trial axis first) gathered in global trial order, on every process."""
    from jax.experimental.multihost_utils import process_allgather

    return _unpack(process_allgather(_pack(local, blocks)), blocks, local)


def _pack(local: TrackResult, blocks: list[range]) -> list[np.ndarray]:
    """``local``'s per-trial fields padded to the largest block, and its seconds, as raw bytes: every dtype
    comes back exact (float64 seconds too, with jax's 64-bit mode off), and every process sends one shape."""
    width = max(len(b) for b in blocks)
    per_trial = [np.asarray(a) for a in local[:-2]]  # all but seconds and frames: (block trials, frames, ...)
    padded = [np.concatenate([a, np.zeros((width - len(a),) + a.shape[1:], a.dtype)]) for a in per_trial]
    return [_as_bytes(a) for a in padded] + [_as_bytes(np.asarray(local.seconds))]


def _unpack(gathered: list[np.ndarray], blocks: list[range], local: TrackResult) -> TrackResult:
    """The inverse of :func:`_pack` on the gathered (processes, ...) arrays: the blocks in order, the padding
    dropped; seconds per frame the largest over the processes."""
    fields = [
        np.concatenate([_from_bytes(g[p], np.asarray(like))[: len(b)] for p, b in enumerate(blocks)])
        for g, like in zip(gathered[:-1], local[:-2])
    ]
    secs = np.stack([_from_bytes(s, np.asarray(local.seconds)) for s in gathered[-1]]).max(0)
    return TrackResult(*fields, seconds=secs, frames=local.frames)


def _as_bytes(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a.reshape(a.shape + (1,)).view(np.uint8)


def _from_bytes(b: np.ndarray, like: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(b).view(like.dtype).reshape(b.shape[:-1])
