"""A run's results on the host: the per-trial, per-frame records of a tracking run and the error measures.

Everything here is NumPy: the device side ends at :class:`apsojax.track.FrameRecord`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["TrackResult", "mean_joint_error"]


class TrackResult(NamedTuple):
    """Per trial and frame (arrays of shape (trials, frames, ...)); ``seconds`` per frame for the batch.

    The first eight fields are :class:`apsojax.track.FrameRecord`'s, stacked over frames (``poses`` is its
    ``pose``); ``result`` holds each step's PSO result code (:class:`apsojax.pso.RESULTS`, 0: the inertia
    schedule ran to its end; 1: cut short by ``max_iterations``).
    """

    poses: np.ndarray
    joints: np.ndarray
    fitness: np.ndarray
    quality: np.ndarray
    start_level: np.ndarray
    repeats: np.ndarray
    evaluations: np.ndarray
    result: np.ndarray
    seconds: np.ndarray  # (frames,) wall time of each frame's batched call (the first includes compilation)
    frames: np.ndarray  # (frames,) sequence frame indices

    @classmethod
    def from_records(cls, records, seconds, frames) -> "TrackResult":
        """Stack per-frame records (FrameRecords with a leading trial axis, in frame order)."""
        n = len(cls._fields) - 2
        if records:
            cols = [np.stack([np.asarray(r[i]) for r in records], axis=1) for i in range(n)]
        else:
            cols = [np.zeros((0, 0)) for _ in range(n)]
        return cls(*cols, seconds=np.asarray(seconds, np.float64), frames=np.asarray(frames, np.int64))

    def errors(self, truth: np.ndarray) -> np.ndarray:
        """Mean 15-joint 3D error (mm) per trial and frame against ``truth`` (frames, 15, 3)."""
        return mean_joint_error(self.joints, truth)


def mean_joint_error(joints: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean Euclidean distance (mm) over the 15 joints (the paper's Table 3 measure)."""
    return np.linalg.norm(np.asarray(joints) - np.asarray(truth), axis=-1).mean(-1)
