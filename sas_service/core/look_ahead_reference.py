"""The look-ahead in Python: the reference the compiled search is tested against.

The cycle runs the compiled search (:mod:`sas_service.core.look_ahead`, inside the front
kernel); :class:`LookAheadReference` is the same search written out step by step, for
``tests/test_look_ahead.py`` and for a reader.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sas_base.kinematics import Branch, RobotModel
from sas_base.messages import CartesianReference
from sas_base.rotations import rpy_to_matrix
from sas_service.core.detector import singularity_alarm
from sas_service.core.ik import BranchIk
from sas_service.core.modifier import horizon_bends
from sas_service.core.state import SasParams

BUDGET_SHARE = 0.85  # the hybrid's look-ahead asks for at most 85 % of the deviation budget
# [rad] a candidate whose joint 4 has moved this far from its nominal value at the critical pose
# has a way round (the same-side test compares it with the nominal's)
SWEEP_MOVED = 0.2
# [rad] ... and the nominal joint 4 turns one way round by more than this over the horizon: it
# is passing the singular point (far from it, joint 4 turns less and either way is short)
SWEEP_TURN = 0.5 * math.pi


class LookAheadReference:
    """The look-ahead's search for one robot model and parameter set, in Python.

    Args:
        model: Robot model.
        params: The SAS parameters.
    """

    def __init__(self, model: RobotModel, params: SasParams) -> None:
        self.model, self.params = model, params
        self.ik = BranchIk(model)
        jb = params.joint_bounds
        self._qdd_min = float(min(np.min(-jb.qdd_lower), np.min(jb.qdd_upper)))  # [rad/s²]

    def look_ahead(
        self,
        ref: CartesianReference,
        later: Sequence[CartesianReference],
        q_nom: np.ndarray,
        branch: Branch,
        sd: bool,
        s_now: float,
    ) -> np.ndarray | None:
        """The look-ahead's Φ̂ for the horizon ``ref`` + ``later``, or None if the SD is quiet.

        With the hybrid on, a Φ̂ beyond its deviation budget is scaled down to it.

        The SD runs on every pose of the horizon (|q5| from the vectorised wrist bend, q̇5 as
        the difference to the current nominal q5). If it alarms anywhere, the gain is the
        paper's largest c(q) over the alarmed poses; the candidates are the 26 directions of
        eq. (6) at ``levels`` fractions of it. For each fraction, smallest first, the directions
        are tried in the order of their *worst* |q5| over the horizon, largest first (ties in
        a stable order); the first that improves on the nominal worst and keeps the tool on
        the same side of the singular point is kept (joint 4 within π/2 of
        its nominal value where the nominal passes closest, so joint 4 does not swing the
        other way round, towards its range); the first fraction whose worst |q5| reaches the
        need is Φ̂, else the largest one kept. The need is ``q5_margin`` · w / sqrt(q̈_max),
        q̈_max the smallest acceleration bound, w the horizon's top speed ‖v_T‖ (``need =
        "speed"``) or the fastest rate of the nominal |q5| over it [rad/s] (``"sweep"``: how
        fast the forearm axis sweeps past the flange axis). With ``continuous`` the magnitude
        is interpolated, in that direction, between the level below and that one, to where the
        worst |q5| just meets the need (zero if the nominal already meets it; docs/sas.md,
        "SAS modes").
        """
        params = self.params
        mod = params.modifier
        poses = [ref, *later]
        positions = np.array([r.position_tool_in_base for r in poses])
        rotations = np.array([r.oRtool for r in poses])
        speeds = [math.hypot(*r.velocity_tool_in_base.tolist()) for r in poses]
        gains = self._gains(later, positions, rotations, speeds, q_nom, branch, sd, s_now)
        if not gains:
            return None
        bends = horizon_bends(self.model, positions, rotations, q_nom, max(gains), mod.levels)
        critical = int(np.argmin(bends.nominal))
        q_critical = q_nom
        if critical > 0:
            solved = self.ik(
                positions[critical], rotations[critical], q_nom, branch, check_ranges=False
            )
            if not solved.ok:
                return None
            q_critical = solved.q
        sweep = float(q_critical[3] - q_nom[3])  # the nominal joint 4's way round, to the end
        if critical < len(poses) - 1:
            solved = self.ik(positions[-1], rotations[-1], q_critical, branch, check_ranges=False)
            if solved.ok:
                sweep = float(solved.q[3] - q_nom[3])
        target = self.need(ref, later, bends.nominal, speeds, s_now)
        pose = (positions[critical], rotations[critical], q_critical, q_nom, branch, sweep)
        chosen = self._search(bends, target, _SameSide(self, bends, pose))
        hybrid = params.time_scaling
        if hybrid.enabled and chosen is not None:
            # within the budget, less a reserve: the NFS may overshoot a Φ̂ that turns a little
            largest = float(np.abs(chosen).max())
            if largest > BUDGET_SHARE * hybrid.max_deviation:
                chosen = chosen * (BUDGET_SHARE * hybrid.max_deviation / largest)
        return chosen

    def _gains(self, later, positions, rotations, speeds, q_nom, branch, sd, s_now) -> list:
        """The paper's gain c(q) at each pose of the horizon where the SD alarms."""
        params, mod = self.params, self.params.modifier
        nominal = horizon_bends(self.model, positions, rotations, q_nom, 0.0, 0).nominal
        q5 = branch.wrist * nominal
        gains = [mod.gain(speeds[0], q_nom[4])] if sd else []
        for k, r in enumerate(later, start=1):
            q5_dot = (q5[k] - q_nom[4]) / ((r.tick - s_now) * params.dt)
            if singularity_alarm(float(q5[k]), q5_dot, params.detector):
                gains.append(mod.gain(speeds[k], float(q5[k])))
        return gains

    def _search(self, bends, target: float, keeps_side) -> np.ndarray | None:
        """The level loop: per fraction of the gain, the best direction that keeps its side."""
        mod = self.params.modifier
        base = float(bends.nominal.min())
        chosen = None
        for level in range(mod.levels):
            worst = bends.worst[level]
            picked = direction = -1
            for direction in np.argsort(-worst, kind="stable").tolist():
                if worst[direction] <= base:
                    break
                if keeps_side(direction):
                    picked = direction
                    chosen = bends.candidate(level, direction)
                    break
            if picked < 0:  # none kept here: the last level's stands if its test passes
                if not mod.continuous and chosen is not None and worst[direction] >= target:
                    break
                continue
            if worst[picked] >= target:
                short = float(bends.worst[level - 1, picked]) if level else base
                if mod.continuous and worst[picked] > short:
                    # the magnitude where the worst |q5| reaches the target, linear between
                    # the level below (or none) and this one, in this direction
                    share = max(target - short, 0.0) / (worst[picked] - short)
                    chosen = bends.candidate(level - 1 + share, picked)
                break
        return chosen

    def need(
        self,
        ref: CartesianReference,
        later: Sequence[CartesianReference],
        nominal: np.ndarray,
        speeds: Sequence[float],
        s_now: float,
    ) -> float:
        """The |q5| [rad] the look-ahead keeps over the horizon (``ModifierParams.need``).

        Joint 4's acceleration near the singular point grows like (w / sin|q5|)²: keep
        |q5| >= q5_margin w / sqrt(q̈_max) (docs/sas.md, "SAS modes"), w the horizon's top
        speed ‖v_T‖ or the fastest rate of the nominal |q5| over it (the forearm axis's sweep).
        """
        mod = self.params.modifier
        if mod.need == "sweep":
            ticks = np.array([s_now] + [r.tick for r in later], dtype=float)
            rates = np.abs(np.diff(nominal)) / (np.diff(ticks) * self.params.dt)
            return mod.q5_margin * float(rates.max()) / math.sqrt(self._qdd_min)
        return mod.q5_margin * max(speeds) / math.sqrt(self._qdd_min)


class _SameSide:
    """Whether a direction keeps the tool on the same side of the singular point (cached).

    Checked at the largest magnitude, where the nominal passes closest: joint 4 within π/2 of
    its nominal value there, (continuous) its whole swing inside joint 4's range, and, where
    the horizon sees the nominal joint 4 turn past the critical pose, the same way round.
    """

    def __init__(self, reference: LookAheadReference, bends, pose: tuple) -> None:
        self.reference, self.bends, self.pose = reference, bends, pose
        self.same_side: dict[int, bool] = {}  # per direction

    def __call__(self, direction: int) -> bool:
        if direction in self.same_side:
            return self.same_side[direction]
        ref = self.reference
        mod, model = ref.params.modifier, ref.model
        position, rotation, q_critical, q_nom, branch, sweep = self.pose
        side = ref.ik(
            position,
            rotation @ rpy_to_matrix(self.bends.candidate(mod.levels - 1, direction)),
            q_critical,
            branch,
            check_ranges=False,
        )
        kept = bool(side.ok and abs(side.q[3] - q_critical[3]) < 0.5 * math.pi)
        if kept and mod.continuous:
            # where the wrist passes closest, joint 4 has made about half of its swing: the
            # whole swing must end inside joint 4's range (on a line through p̄ the nominal's
            # joint 4 there tells neither way round apart)
            end = q_nom[3] + 2.0 * (side.q[3] - q_nom[3])
            kept = bool(model.lower[3] <= end <= model.upper[3])
        moved = float(side.q[3] - q_nom[3])
        if kept and abs(sweep) > SWEEP_TURN and abs(moved) > SWEEP_MOVED and moved * sweep < 0:
            # over the horizon the nominal joint 4 turns one way (its short way round): a
            # candidate that turns it the other way makes a turn 2π longer, which must end
            # inside joint 4's range (lines through p̄ ended in joint-4 range stops that way)
            end = q_nom[3] + sweep - math.copysign(2.0 * math.pi, sweep)
            kept = bool(model.lower[3] <= end <= model.upper[3])
        self.same_side[direction] = kept
        return kept
