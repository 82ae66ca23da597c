"""Cartesian reference generator: a path, a time law and an orientation law, sampled per tick.

Polylines stop at every corner (each segment has its own rest-to-rest time law), so velocity
stays continuous. The orientation is constant, or interpolated along the whole path on the
geodesic from the start to the end orientation, parameterised by the travelled fraction.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from planner.path import Polyline
from planner.time_law import SegmentTimeLaw, TimeLawLimits
from sas_base.messages import CartesianReference


@dataclass(frozen=True)
class PlannerSpec:
    """What to plan.

    Attributes:
        path: The geometric path.
        limits: Time-law limits.
        oRstart: Tool orientation at the start, (3, 3).
        oRend: Tool orientation at the end, (3, 3); equal to ``oRstart`` for constant.
        dwell: Time at rest before and after the motion [s].
        dt: Sample time [s].
    """

    path: Polyline
    limits: TimeLawLimits
    oRstart: np.ndarray
    oRend: np.ndarray
    dwell: float = 0.1
    dt: float = 0.002


class CartesianPlanner:
    """Samples the references of a :class:`PlannerSpec` tick by tick."""

    def __init__(self, spec: PlannerSpec) -> None:
        self.spec = spec
        self._laws = [SegmentTimeLaw(length, spec.limits) for length in spec.path.segment_lengths]
        self._starts = np.concatenate([[0.0], np.cumsum([law.duration for law in self._laws])])
        self._arc_starts = np.concatenate([[0.0], np.cumsum(spec.path.segment_lengths)])
        self.motion_duration = float(self._starts[-1])
        self.duration = self.motion_duration + 2.0 * spec.dwell
        self.n_ticks = int(np.ceil(self.duration / spec.dt)) + 1
        self._delta_local = pin.log3(spec.oRstart.T @ spec.oRend)  # in the start frame [rad]
        if np.linalg.norm(self._delta_local) < 1e-12:
            self._delta_local = np.zeros(3)  # constant orientation: exactly, not almost
        self._delta_world = spec.oRstart @ self._delta_local
        self._constant = not self._delta_local.any()
        # the same numbers as plain floats: a reference is 24 of them, too few for NumPy's
        # per-call cost (a sample and its encoding went from 86-130 to about 10 µs, bit for
        # bit the same values)
        self._starts_list = self._starts.tolist()
        self._segments = [
            (
                spec.path.points[i].tolist(),
                spec.path.segment_direction(i).tolist(),
                float(self._arc_starts[i]),
            )
            for i in range(len(self._laws))
        ]
        self._total = spec.path.length
        self._rotation_start = spec.oRstart.ravel().tolist()
        self._delta_world_list = self._delta_world.tolist()

    def reference(self, tick: int) -> CartesianReference:
        """The reference at cycle ``tick`` (t = tick · dt)."""
        return CartesianReference.from_checked_values(tick, *self.values(tick))

    def values(self, tick: int) -> tuple[float, list[float]]:
        """The reference at cycle ``tick`` as (t [s], its 24 floats: p, v, a, R row-major, ω, α).

        Raises:
            ValueError: A non-finite value (a planner bug).
        """
        spec = self.spec
        t = tick * spec.dt
        tm = min(max(t - spec.dwell, 0.0), self.motion_duration)
        seg = min(bisect.bisect_right(self._starts_list, tm) - 1, len(self._laws) - 1)
        s, sd, sdd = self._laws[seg].sample(tm - self._starts_list[seg])
        if t - spec.dwell > self.motion_duration or t < spec.dwell:
            sd, sdd = 0.0, 0.0
        point, direction, arc_start = self._segments[seg]
        total = self._total
        if self._constant:
            rotation = self._rotation_start
        else:
            fraction = (arc_start + s) / total
            rotation = (spec.oRstart @ pin.exp3(fraction * self._delta_local)).ravel().tolist()
        omega, alpha = sd / total, sdd / total
        values = [
            *(p + s * d for p, d in zip(point, direction, strict=True)),
            *(sd * d for d in direction),
            *(sdd * d for d in direction),
            *rotation,
            *(w * omega for w in self._delta_world_list),
            *(w * alpha for w in self._delta_world_list),
        ]
        if not all(map(math.isfinite, values)):  # a planner bug, not an input: say where
            raise ValueError(f"planner: non-finite reference at tick {tick}")
        return t, values
