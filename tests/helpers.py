"""Helpers shared by tests: counting XLA compilations of named jitted functions; a reference FK."""

from __future__ import annotations

import collections
import contextlib
import logging
import re

import jax
import jax.numpy as jnp

_COMPILED = re.compile(r"Finished XLA compilation of jit\((\w+)\)")


class _Counter(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.counts: collections.Counter[str] = collections.Counter()

    def emit(self, record):
        m = _COMPILED.search(record.getMessage())
        if m:
            self.counts[m.group(1)] += 1


@contextlib.contextmanager
def count_compiles():
    """Count XLA compilations by jitted function name inside the block (``counts["_frame_batched"]``), from
    JAX's own compile log (``jax.log_compiles``), so nothing in the library has to count for the tests."""
    handler = _Counter()
    logger = logging.getLogger("jax")
    level, propagate = logger.level, logger.propagate
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False  # keep the compile log off the test output
    try:
        with jax.log_compiles(True):
            yield handler.counts
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        logger.propagate = propagate


def frame_compiles(counts) -> int:
    """Compilations of the frame program (batched, sharded or chunked)."""
    return sum(v for k, v in counts.items() if k.startswith("_frame_"))


def fk_chained(body, pose):
    """The node-by-node reference of :func:`apsojax.body.fk` (tests compare the two)."""
    from apsojax.body import NODES, _local_rotations

    pose = jnp.asarray(pose, dtype=jnp.float32)
    local = _local_rotations(pose)
    Rw: list = [None] * len(NODES)
    tw: list = [None] * len(NODES)
    for k, node in enumerate(NODES):
        if node.parent < 0:
            Rw[k] = body.base @ body.rest[k] @ local[k]
            tw[k] = pose[0:3] + body.base @ body.offsets[k]
        else:
            p = node.parent
            Rw[k] = Rw[p] @ body.rest[k] @ local[k]
            tw[k] = tw[p] + Rw[p] @ body.offsets[k]
    return jnp.stack(Rw), jnp.stack(tw)
