"""The look-ahead's Φ̂ for a whole horizon in one compiled call (numba).

:class:`sas_service.core.look_ahead_reference.LookAheadReference` is the reference: the same
search in Python (SD over the horizon, gain, the |q5| sweeps of :mod:`sas_service.core.bends`,
the same-side test by the branch IK, the level loop and the hybrid's budget; docs/sas.md,
"Look-ahead"). There it costs 100-150 µs a cycle, most of it interpreter overhead around a
dozen kernel calls; :class:`LookAhead` does it in one call, with every constant packed once.
``tests/test_look_ahead.py`` checks that both choose the same Φ̂ on the paper's paths and on
random horizons.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from sas_base.kinematics import Branch, RobotModel
from sas_service.core.bends import horizon_search, level_worst
from sas_service.core.detector import DetectorParams, eq5
from sas_service.core.ik import _ik
from sas_service.core.linalg import F1, F2, F8, I1, kernel, matmul, rpy_matrix
from sas_service.core.look_ahead_reference import SWEEP_MOVED, SWEEP_TURN
from sas_service.core.modifier import ModifierParams, search_directions

_alarm = njit(cache=True, nogil=True)(eq5)

# indices into the packed constants (LookAhead.consts)
_ARM, _SIX_R_TOOL, _WC, _FA, _LOWER, _UPPER = 0, 5, 14, 17, 20, 26
_DET_A1, _DET_A2, _DET_B, _C1, _C2, _C3, _MARGIN, _QDD_MIN, _DT, _MAX_DEV = range(32, 42)
N_CONSTS = 42
# indices into the packed flags
_LEVELS, _CONTINUOUS, _SWEEP, _HYBRID = range(4)
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def _candidate(gain, level, levels, direction):  # pragma: no cover - compiled
    """Φ of candidate (``level``, ``direction``), as :meth:`HorizonBends.candidate`."""
    return gain * (level + 1) / levels * direction


@njit(cache=True, nogil=True)
def _solve(position, rotation, q_near, branch, consts, check_ranges):  # pragma: no cover
    """(status code, q) of the branch IK for a pose (compiled), joint ranges checked or not."""
    code, q, _ = _ik(
        position,
        rotation,
        q_near,
        branch[0],
        branch[1],
        branch[2],
        consts[_ARM:_SIX_R_TOOL],
        np.ascontiguousarray(consts[_SIX_R_TOOL:_WC]).reshape(3, 3),
        consts[_WC:_FA],
        consts[_LOWER:_UPPER],
        consts[_UPPER:32],
        check_ranges,
    )
    return code, q


@kernel(F2, F1, F1, F8, types.boolean, I1, F1, F2, I1)
def look_ahead_kernel(
    horizon, ticks, q_nom, s_now, sd, branch, consts, directions, flags
):  # pragma: no cover - compiled
    """(found, Φ̂ (3,) [rad]) of the look-ahead over ``horizon`` (m, 24): ref first, then later.

    Size exception (100 lines): the compiled twin of
    :class:`~sas_service.core.look_ahead_reference.LookAheadReference`, step for step, so that
    the two read side by side (tests/test_look_ahead.py holds them equal); kept whole in the
    reshaping of issue 39 (bit-equal commands).

    Rows are the references' 24 values (p, v, a, R row-major, ω, α); ``ticks`` (m,) their
    path ticks (the first one unused: ``s_now`` is where the current reference is); ``branch``
    (shoulder, elbow, wrist); ``consts`` and ``flags`` as :class:`LookAhead` packs them.
    """
    m = horizon.shape[0]
    positions = np.ascontiguousarray(horizon[:, 0:3])
    rotations = np.ascontiguousarray(horizon[:, 9:18]).reshape(m, 3, 3)
    arm = consts[_ARM:_SIX_R_TOOL]
    wc_in_tool, fa_in_tool = consts[_WC:_FA], consts[_FA:_LOWER]
    lower, upper = consts[_LOWER:_UPPER], consts[_UPPER:32]
    a1, a2, b = consts[_DET_A1], consts[_DET_A2], consts[_DET_B]
    c1, c2, c3 = consts[_C1], consts[_C2], consts[_C3]
    dt = consts[_DT]
    levels, continuous = flags[_LEVELS], flags[_CONTINUOUS] != 0
    wrist = branch[2]
    none = np.zeros(3)
    speeds = np.empty(m)
    for k in range(m):
        vx, vy, vz = horizon[k, 3], horizon[k, 4], horizon[k, 5]
        speeds[k] = math.sqrt(vx * vx + vy * vy + vz * vz)
    nominal, search = horizon_search(
        positions, rotations, q_nom, arm, wc_in_tool, fa_in_tool, directions
    )
    alarmed = sd
    gain = (c1 * speeds[0] + c2) / (c3 + abs(q_nom[4])) if sd else 0.0
    for k in range(1, m):
        q5 = wrist * nominal[k]
        q5_dot = (q5 - q_nom[4]) / ((ticks[k] - s_now) * dt)
        if _alarm(q5, q5_dot, a1, a2, b):
            here = (c1 * speeds[k] + c2) / (c3 + abs(q5))
            gain = here if not alarmed else max(gain, here)
            alarmed = True
    if not alarmed:
        return False, none
    # the worst |q5| of a level's candidates, computed when the search below reaches it
    n = directions.shape[0]
    worst = np.full((levels, n), np.inf)
    critical = int(np.argmin(nominal))
    q_critical = q_nom
    if critical > 0:
        code, q_critical = _solve(
            positions[critical], rotations[critical], q_nom, branch, consts, False
        )
        if code != 0:
            return False, none
    sweep = q_critical[3] - q_nom[3]  # the nominal joint 4's way round, up to the horizon's end
    if critical < m - 1:
        code, q_last = _solve(positions[m - 1], rotations[m - 1], q_critical, branch, consts, False)
        if code == 0:
            sweep = q_last[3] - q_nom[3]
    base = nominal.min()
    top = 0.0
    if flags[_SWEEP] != 0:
        for k in range(1, m):
            start = s_now if k == 1 else ticks[k - 1]
            top = max(top, abs(nominal[k] - nominal[k - 1]) / ((ticks[k] - start) * dt))
    else:
        top = speeds.max()
    target = consts[_MARGIN] * top / math.sqrt(consts[_QDD_MIN])
    same_side = np.full(n, -1)  # per direction, checked at the largest magnitude: -1 unknown
    found = False
    chosen = np.zeros(3)
    for level in range(levels):
        worst[level] = level_worst(search, gain, level, levels)
        order = np.argsort(-worst[level], kind="mergesort")
        picked = direction = -1
        for rank in range(n):  # every direction that improves, best first (ties: stable)
            direction = order[rank]
            if worst[level, direction] <= base:
                break
            if same_side[direction] < 0:
                phi = _candidate(gain, levels - 1, levels, directions[direction])  # the largest
                turned = matmul(rotations[critical], rpy_matrix(phi[0], phi[1], phi[2]))
                code, side = _solve(positions[critical], turned, q_critical, branch, consts, False)
                kept = code == 0 and abs(side[3] - q_critical[3]) < _HALF_PI
                if kept and continuous:
                    end = q_nom[3] + 2.0 * (side[3] - q_nom[3])
                    kept = lower[3] <= end <= upper[3]
                moved = side[3] - q_nom[3]
                if kept and abs(sweep) > SWEEP_TURN and abs(moved) > SWEEP_MOVED:
                    if moved * sweep < 0.0:  # the other way round: a turn longer by 2π
                        end = q_nom[3] + sweep - math.copysign(_TWO_PI, sweep)
                        kept = lower[3] <= end <= upper[3]
                same_side[direction] = 1 if kept else 0
            if same_side[direction] == 1:
                picked = direction
                found = True
                chosen = _candidate(gain, level, levels, directions[direction])
                break
        if picked < 0:  # none kept here: the last level's stands if its test passes
            if not continuous and found and worst[level, direction] >= target:
                break
            continue
        if worst[level, picked] >= target:
            short = worst[level - 1, picked] if level else base
            if continuous and worst[level, picked] > short:
                share = max(target - short, 0.0) / (worst[level, picked] - short)
                chosen = _candidate(gain, level - 1 + share, levels, directions[picked])
            break
    if flags[_HYBRID] != 0 and found:
        largest = np.abs(chosen).max()
        budget = consts[_MAX_DEV]
        if largest > budget:
            chosen = chosen * (budget / largest)
    return found, chosen


class LookAhead:
    """The compiled look-ahead for one robot model and one parameter set.

    Args:
        model: Robot model (geometry and joint ranges).
        detector: SD thresholds.
        modifier: OM parameters (gain, levels, need, margin, continuous).
        qdd_min: The smallest acceleration bound [rad/s²].
        dt: Sample time [s].
        max_deviation: The hybrid's budget [rad] already shrunk by its reserve, or None when
            the hybrid is off.
    """

    def __init__(
        self,
        model: RobotModel,
        detector: DetectorParams,
        modifier: ModifierParams,
        qdd_min: float,
        dt: float,
        max_deviation: float | None,
    ) -> None:
        g = model.geometry
        arm = [g.a1, g.d1, g.a2, math.hypot(g.a3, g.d4), math.atan2(g.a3, g.d4)]
        consts = np.concatenate(
            [
                arm,
                np.asarray(model.sixRtool, dtype=float).ravel(),
                model.wrist_center_in_tool,
                model.flange_axis_in_tool,
                model.lower,
                model.upper,
                [detector.a1, detector.a2, detector.b],
                [modifier.c1, modifier.c2, modifier.c3],
                [modifier.q5_margin, qdd_min, dt],
                [0.0 if max_deviation is None else max_deviation],
            ]
        ).astype(float)
        assert consts.shape == (N_CONSTS,)
        consts.setflags(write=False)
        self.consts = consts  # read-only, the indices above
        flags = [modifier.levels, modifier.continuous, modifier.need == "sweep"]
        self.flags = np.array([*flags, max_deviation is not None], dtype=np.intp)
        self.directions = search_directions()
        self._last: tuple[Branch | None, np.ndarray] = (None, np.zeros(3, dtype=np.intp))

    def packed(self, branch: Branch) -> np.ndarray:
        """``branch`` as the kernel takes it: (shoulder, elbow, wrist), intp, read-only.

        The last one is kept (a motion keeps its branch): the same object is not packed again.
        """
        last, packed = self._last
        if branch is not last:
            packed = np.array([branch.shoulder, branch.elbow, branch.wrist], dtype=np.intp)
            packed.setflags(write=False)
            self._last = (branch, packed)
        return packed

    def __call__(
        self,
        horizon: np.ndarray,
        ticks: np.ndarray,
        q_nom: np.ndarray,
        s_now: float,
        sd: bool,
        branch: Branch,
    ) -> np.ndarray | None:
        """Φ̂ [rad] (3,) for the horizon (see :func:`look_ahead_kernel`), or None if quiet."""
        found, phi_hat = look_ahead_kernel(
            horizon,
            ticks,
            q_nom,
            s_now,
            sd,
            self.packed(branch),
            self.consts,
            self.directions,
            self.flags,
        )
        return phi_hat if found else None
