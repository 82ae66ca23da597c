"""Geometric paths: straight lines and polylines in the base frame [m]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class PathError(ValueError):
    """A path definition is invalid."""


@dataclass(frozen=True)
class Polyline:
    """A polyline through ``points`` (n >= 2, shape (n, 3)) [m]; a line when n = 2.

    Attributes:
        points: Vertices [m], (n, 3).
        segment_lengths: Length of each segment [m], (n - 1,).
    """

    points: np.ndarray
    segment_lengths: np.ndarray

    @classmethod
    def through(cls, points: object) -> Polyline:
        """Build the polyline through ``points``; raises :class:`PathError` on bad input."""
        try:
            array = np.asarray(points, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PathError(f"points: not a list of [x, y, z] triples ({exc})") from exc
        if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] < 2:
            raise PathError(f"points: need at least two [x, y, z] points, got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise PathError("points: non-finite coordinate")
        lengths = np.linalg.norm(np.diff(array, axis=0), axis=1)
        if np.any(lengths < 1e-9):
            i = int(np.argmin(lengths))
            raise PathError(f"points: points {i} and {i + 1} coincide")
        array.setflags(write=False)
        lengths.setflags(write=False)
        return cls(points=array, segment_lengths=lengths)

    @property
    def length(self) -> float:
        """Total length [m]."""
        return float(self.segment_lengths.sum())

    def segment_direction(self, index: int) -> np.ndarray:
        """Unit direction of segment ``index``."""
        return (self.points[index + 1] - self.points[index]) / self.segment_lengths[index]
