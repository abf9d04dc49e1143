"""Helpers shared by tests: counting XLA compilations of named jitted functions."""

from __future__ import annotations

import collections
import contextlib
import logging
import re

import jax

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
