"""The wrist singularity nearest the path, found from the robot model as the run goes.

Where the nominal pose's |q5| is smallest so far (the SAS's telemetry), the nearest tool
position with q5 = 0 at that orientation is the marker: the paper's p̄ for its test 1, not a
constant.
"""

from __future__ import annotations

import numpy as np

from sas_base.kinematics import RobotModel

NOMINAL_KEPT = 20_000  # nominal poses kept for the singular point (40 s at 500 Hz)
SINGULAR_ITERATIONS = 8  # Newton steps onto the singular surface (3-4 are enough here)
SINGULAR_STEP = 1e-4  # [m] for q5's gradient by central differences


class SingularPoint:
    """The singular point nearest the path so far.

    Args:
        robot: The robot model (its IK).

    Attributes:
        point: Where it is [m], (3,), once known (None before).
        label: Its label, set when it moved (None once drawn: :meth:`take_label`).
    """

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self._nominal: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # tick → p, ⁰_TR (recent)
        self._closest_q5 = np.inf  # [rad] the smallest |q5| of the nominal pose so far
        self.point: np.ndarray | None = None
        self.label: str | None = None

    def note_nominal(self, ticks: np.ndarray, positions: np.ndarray, rotations: np.ndarray) -> None:
        """Keep the nominal poses (p (n, 3) [m], ⁰_TR row-major (n, 9)) for the singular point."""
        for tick, p, r in zip(ticks.tolist(), positions, rotations, strict=True):
            self._nominal[tick] = (np.array(p, dtype=float), np.array(r, dtype=float).reshape(3, 3))
        if len(self._nominal) > NOMINAL_KEPT:
            for old in sorted(self._nominal)[: len(self._nominal) - NOMINAL_KEPT]:
                del self._nominal[old]

    def note_q5(self, ticks: np.ndarray, q5_nominal: np.ndarray, q_near: np.ndarray) -> None:
        """Draw the wrist singularity nearest the path, from the robot model.

        Where the nominal pose's |q5| is smallest so far (the SAS's telemetry), the nearest
        tool position with q5 = 0 at that orientation (:meth:`_singular_near`, from the IK
        near ``q_near`` [rad]) is the marker: the paper's p̄ for its test 1, not a constant.
        """
        if not len(ticks):
            return
        i = int(np.argmin(np.abs(q5_nominal)))
        tick, q5 = int(ticks[i]), float(q5_nominal[i])
        if not abs(q5) < self._closest_q5 or tick not in self._nominal:
            return
        p, o_r_t = self._nominal[tick]
        point = self._singular_near(p, o_r_t, q_near)
        if point is None:
            return
        self._closest_q5 = abs(q5)
        self.point = point
        self.label = f"nearest wrist singularity (path |q5| ≥ {np.degrees(abs(q5)):.1f}°)"

    def _singular_near(
        self, p: np.ndarray, o_r_t: np.ndarray, q_near: np.ndarray
    ) -> np.ndarray | None:
        """The tool position nearest ``p`` where q5 = 0 with the orientation ``o_r_t`` [m].

        Newton's method on q5(p), the IK's wrist bend as a function of the tool position (its
        gradient by central differences): the point of the singular surface the path passes.
        """
        point = np.array(p, dtype=float)
        for _ in range(SINGULAR_ITERATIONS):
            result = self.robot.inverse(point, o_r_t, q_near)
            if not result.ok:
                return None
            q_near, q5 = result.q, float(result.q[4])
            if abs(q5) < 1e-9:
                break
            grad = np.zeros(3)
            for axis in range(3):
                step = np.zeros(3)
                step[axis] = SINGULAR_STEP
                ahead = self.robot.inverse(point + step, o_r_t, q_near)
                behind = self.robot.inverse(point - step, o_r_t, q_near)
                if not (ahead.ok and behind.ok):
                    return None
                grad[axis] = (ahead.q[4] - behind.q[4]) / (2 * SINGULAR_STEP)
            norm2 = float(grad @ grad)
            if norm2 == 0.0:
                return None
            point = point - q5 * grad / norm2
        return point

    def take_label(self) -> str | None:
        """The label to draw if the point moved since it was drawn (then None until it moves)."""
        label, self.label = (self.label, None) if self.point is not None else (None, self.label)
        return label
