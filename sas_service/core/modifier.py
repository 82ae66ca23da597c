"""Orientation Modifier (OM), eqs. (6)-(10) of the paper.

A local search around the nominal orientation (Φ0 = 0) tries the 26 displacements
``r σ / ‖σ‖``, σ ∈ {-1, 0, 1}³ without 0, eq. (6), and keeps the one, σ*, that increases |q5| most.
The candidate deviation is then eq. (7) read as the gain times the *unit* direction:

    Φ̂ = c(q) σ*/‖σ*‖,     c(q) = (c1 ‖v_T‖ + c2) / (c3 + |q5|),   eq. (8).

(With Φ̂* of norm r, as eq. (7) literally reads, the deviation would stay below 0.03°, far
from the ±10° the paper reports; with the unit direction, c(q) is the deviation in radians.)
"""

from __future__ import annotations

import itertools
import math
import weakref
from dataclasses import dataclass

import numpy as np

from sas_base.kinematics import RobotModel
from sas_base.rotations import rpy_to_matrix_batch
from sas_service.core.bends import bends_kernel
from sas_service.core.errors import ParameterError

NEEDS = ("speed", "sweep")  # what sets the look-ahead's |q5| target (ModifierParams.need)


def search_directions() -> np.ndarray:
    """The 26 unit directions σ/‖σ‖ of eq. (6), shape (26, 3)."""
    sigma = np.array([s for s in itertools.product((-1, 0, 1), repeat=3) if any(s)], dtype=float)
    return sigma / np.linalg.norm(sigma, axis=1, keepdims=True)


@dataclass(frozen=True)
class ModifierParams:
    """Parameters of eqs. (6) and (8).

    Attributes:
        radius: Search radius r [rad].
        c1: Speed gain [rad²·s/m]; c_max = (c1 ‖v_max‖ + c2)/c3, eq. (9).
        c2: Minimum-deviation gain [rad²]; c_min = c2/c3, eq. (10).
        c3: Softening of 1/|q5| [rad]. With these units c(q) is a deviation in [rad].
        preview: Look-ahead (beyond the paper), in ticks, strictly increasing: the SD also
            runs on the references of those later ticks, and the OM picks Φ̂ for the whole
            horizon (:meth:`OrientationModifier.worst_case`, docs/sas.md). Empty (default):
            the paper's SAS, which reacts to the current reference only.
        q5_margin: With a preview: the look-ahead's Φ̂ keeps |q5| >= q5_margin ‖v_T‖ /
            sqrt(q̈_max) over the whole horizon, with the smallest magnitude that does
            (q̈_max the smallest joint acceleration bound [rad/s²]; joint 4's acceleration
            grows like (‖v_T‖ / sin|q5|)²; docs/sas.md, "Look-ahead"), [rad^1.5 / m].
        levels: With a preview: how many magnitudes, fractions 1/levels ... 1 of the paper's
            c(q), the look-ahead tries.
        need: With a preview: what sets the |q5| the horizon must keep. ``"speed"``:
            q5_margin ‖v_T‖ / sqrt(q̈_max); ``"sweep"``: q5_margin ω / sqrt(q̈_max), with ω
            [rad/s] the fastest rate of the nominal |q5| over the horizon, the speed at which
            the forearm axis sweeps past the flange axis (docs/sas.md, "Magnitudes").
        continuous: With a preview: the magnitude is interpolated between the two levels
            that bracket the need, so that the worst |q5| just reaches it (False: the first
            level that reaches it, as issue 10's look-ahead).
    """

    radius: float = 1e-3
    c1: float = 7.0 / 450.0
    c2: float = 2.0 / 4500.0
    c3: float = 17.0 / 1000.0
    preview: tuple[int, ...] = ()
    q5_margin: float = 2.0
    levels: int = 4
    need: str = "speed"
    continuous: bool = False

    def __post_init__(self) -> None:
        ticks = list(self.preview)
        valid = all(
            isinstance(t, int) and not isinstance(t, bool) and 1 <= t <= 1000 for t in ticks
        )
        if not valid or ticks != sorted(set(ticks)):
            raise ParameterError(
                f"modifier.preview: need strictly increasing whole ticks in [1, 1000], got {ticks}"
            )
        if not 0.0 < self.q5_margin <= 100.0:
            raise ParameterError(f"modifier.q5_margin: need (0, 100], got {self.q5_margin}")
        if isinstance(self.levels, bool) or not isinstance(self.levels, int):
            raise ParameterError(f"modifier.levels: need a whole number, got {self.levels!r}")
        if not 1 <= self.levels <= 64:
            raise ParameterError(f"modifier.levels: need 1 to 64, got {self.levels}")
        if self.need not in NEEDS:
            raise ParameterError(f"modifier.need: got {self.need!r}, allowed: {list(NEEDS)}")
        if not isinstance(self.continuous, bool):
            raise ParameterError(
                f"modifier.continuous: need true or false, got {self.continuous!r}"
            )
        for name in ("radius", "c3"):
            if not getattr(self, name) > 0.0:
                raise ParameterError(f"modifier.{name}: must be > 0, got {getattr(self, name)}")
        for name in ("c1", "c2"):
            if not getattr(self, name) >= 0.0:
                raise ParameterError(f"modifier.{name}: must be >= 0, got {getattr(self, name)}")

    def preview_ticks(self, tick: int, last: int | None) -> list[int]:
        """The later ticks whose references the cycle of ``tick`` looks at.

        ``last`` is the path's last tick, if known: a preview past it is the last one.
        """
        ahead = [tick + t for t in self.preview]
        if last is not None:
            ahead = sorted({min(t, last) for t in ahead if min(t, last) > tick})
        return ahead

    def gain(self, speed: float, q5: float) -> float:
        """c(q) of eq. (8) for tool speed ‖v_T‖ [m/s] and q5 [rad]; a deviation [rad]."""
        return (self.c1 * speed + self.c2) / (self.c3 + abs(q5))


@dataclass(frozen=True)
class ModifierResult:
    """Output of :func:`modify_orientation`.

    Attributes:
        phi_hat: Candidate deviation Φ̂ [rad], (3,); zero when no candidate increases |q5|.
        direction: Index into :func:`search_directions` of σ*, or -1.
        gain: c(q) [rad].
    """

    phi_hat: np.ndarray
    direction: int
    gain: float


class OrientationModifier:
    """The OM of eqs. (6)-(8); holds the 27 search displacements (Φ0 first).

    Args:
        model: Robot model (its vectorised |q5| is the search's inner loop).
        params: Parameters.
    """

    def __init__(self, model: RobotModel, params: ModifierParams) -> None:
        self.model = model
        self.params = params
        self.directions = search_directions()
        displacements = np.vstack([np.zeros(3), params.radius * self.directions])
        rotations = rpy_to_matrix_batch(displacements)  # R(Φ̂_i), (27, 3, 3)
        # wrist centre and flange axis of each candidate, in the nominal tool frame T
        self._wc_in_t = (rotations @ model.wrist_center_in_tool).copy()  # (27, 3)
        self._flange_in_t = (rotations @ model.flange_axis_in_tool).copy()  # (27, 3)

    def __call__(
        self,
        position_tool_in_base: np.ndarray,
        oRtool: np.ndarray,
        q_nominal: np.ndarray,
        speed: float,
    ) -> ModifierResult:
        """Candidate deviation for the nominal pose and its IK solution ``q_nominal``."""
        # candidate i is ⁰_TR · R(Φ̂_i): rotate the precomputed wrist points into the base frame
        wrist_centers = position_tool_in_base + self._wc_in_t @ oRtool.T
        bend = self.model.wrist_bend(wrist_centers, self._flange_in_t @ oRtool.T, q_nominal)
        best = int(np.argmax(bend[1:]))
        gain = self.params.gain(speed, q_nominal[4])
        if bend[1 + best] <= bend[0]:
            return ModifierResult(np.zeros(3), -1, gain)
        return ModifierResult(gain * self.directions[best], best, gain)


@dataclass(frozen=True)
class HorizonBends:
    """|q5| over a horizon of poses, nominal and for every look-ahead candidate.

    Attributes:
        nominal: |q5| [rad] at each pose without deviation, (m,).
        worst: The smallest |q5| [rad] over the poses for candidate (level l, direction i):
            Φ = gain (l + 1) / levels · σ_i/‖σ_i‖, shape (levels, 26).
        gain: The gain [rad] the candidates were scaled with.
    """

    nominal: np.ndarray
    worst: np.ndarray
    gain: float

    def candidate(self, level: float, direction: int) -> np.ndarray:
        """Φ [rad] of candidate (``level``, ``direction``), (3,); a fractional level scales it."""
        levels = self.worst.shape[0]
        return self.gain * (level + 1) / levels * _DIRECTIONS[direction]


_DIRECTIONS = search_directions()
_DIRECTIONS.setflags(write=False)


def horizon_bends(
    model: RobotModel,
    positions_tool_in_base: np.ndarray,
    o_r_tools: np.ndarray,
    q_near: np.ndarray,
    gain: float,
    levels: int,
) -> HorizonBends:
    """|q5| at ``m`` poses (positions (m, 3) [m], orientations (m, 3, 3)) for every candidate.

    One compiled call (:func:`sas_service.core.bends.bends_kernel`) over the m · (1 + 26 levels)
    wrist poses, the arithmetic of :meth:`RobotModel.wrist_bend`, on the arm branch nearest
    ``q_near``. ``levels`` = 0: the nominal |q5| only.
    """
    nominal, worst = bends_kernel(
        positions_tool_in_base,
        o_r_tools,
        q_near,
        _arm_constants(model),
        model.wrist_center_in_tool,
        model.flange_axis_in_tool,
        _DIRECTIONS,
        float(gain),
        int(levels),
    )
    return HorizonBends(nominal, worst.reshape(levels, 26), float(gain))


def _arm_constants(model: RobotModel) -> np.ndarray:
    """(a1, d1, a2, l3, δ) of ``model``'s arm.

    As :class:`sas_service.core.ik.BranchIk` takes them.
    """
    arm = _ARMS.get(model)
    if arm is None:
        g = model.geometry
        arm = np.array([g.a1, g.d1, g.a2, math.hypot(g.a3, g.d4), math.atan2(g.a3, g.d4)])
        arm.setflags(write=False)
        _ARMS[model] = arm
    return arm


_ARMS: weakref.WeakKeyDictionary[RobotModel, np.ndarray] = weakref.WeakKeyDictionary()
