"""Pre-flight: before any motion, the whole path is checked in-process on its IK branch.

The SAS keeps the IK on the branch (shoulder, elbow, wrist) of the start configuration and
never switches to another one mid-motion (:mod:`sas_service.core.cycle`). So whether a path can be
run at all is decided at the start: the nominal path is solved tick by tick on the branch of
the start configuration, every joint unwrapped continuously, and must stay within reach and
within every joint range. When it does not, every other start configuration of the start pose
(other branches, other turns of joint 4) is tried and the feasible ones are listed, as ABB's
confdata or KUKA's Status/Turn let a programmer pick one; ``[robot] branch = "auto"`` picks
the feasible one nearest the seed.

This is a check of the nominal geometry (ranges and reach), not of the velocity and
acceleration bounds: those are the SAS's job, and the run's own checks judge them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sas_base.checks import StopReason, position_stop
from sas_base.config import ConfigError
from sas_base.kinematics import Branch, IkStatus, RobotModel
from sas_base.messages import CartesianReference
from sas_service.core.ik import BranchIk

SEED, AUTO = "seed", "auto"


# [rad] a path that starts or ends with the nominal |q5| below this is on the wrist's singular
# locus: joint 4 is undetermined there and must jump as soon as the tool moves. Measured on a
# line of paper-test1's orientation at 0.2 m/s: from p̄ (0°) and from 0.01 mm (0.001°) it stops
# at its first motion tick in every mode; from 0.1 mm (0.008°) the hybrid holds it
Q5_ON_LOCUS = math.radians(0.004)


class StartPoseError(ConfigError):
    """The start pose has no IK solution (within the ranges, or on the asked branch)."""


@dataclass(frozen=True)
class PathCheck:
    """The nominal path from one start configuration.

    Attributes:
        q_start: Start configuration [rad], (6,).
        branch: Its IK branch.
        problem: The first tick where the path leaves reach or a joint range (None: feasible).
    """

    q_start: np.ndarray
    branch: Branch
    problem: StopReason | None

    @property
    def ok(self) -> bool:
        """Whether the path stays within reach and every range on this branch."""
        return self.problem is None

    def describe(self) -> str:
        """One line: branch, start configuration in degrees, verdict."""
        q = ", ".join(f"{v:.1f}" for v in np.degrees(self.q_start))
        verdict = "feasible" if self.ok else self.problem.message
        return f"{self.branch} (initial_q_deg = [{q}]): {verdict}"

    def as_dict(self) -> dict:
        """For the summary."""
        return {
            "branch": self.branch.name,
            "q_start_deg": np.degrees(self.q_start).tolist(),
            "feasible": self.ok,
            "problem": self.problem.as_dict() if self.problem else None,
        }


@dataclass(frozen=True)
class Preflight:
    """Outcome of :func:`preflight`.

    Attributes:
        selection: What the scenario asked for: "seed", "auto" or a branch name.
        configured: The start configuration the selection gives (for "auto": the seed's).
        chosen: The start configuration the run uses (None: no feasible one to use).
        alternatives: The other start configurations, checked when the configured one failed.
    """

    selection: str
    configured: PathCheck
    chosen: PathCheck | None
    alternatives: list[PathCheck] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether the run can start."""
        return self.chosen is not None

    @property
    def reason(self) -> StopReason | None:
        """Why the run must not start (None if it can)."""
        if self.ok:
            return None
        feasible = [c for c in self.alternatives if c.ok]
        problem = self.configured.problem
        hint = (
            f"feasible start configurations: {'; '.join(c.describe() for c in feasible)}"
            f' (set [robot] branch = "{feasible[0].branch}" or "auto")'
            if feasible
            else "no start configuration of the start pose makes the path feasible"
        )
        return StopReason(
            kind="preflight",
            tick=problem.tick,
            joint=problem.joint,
            quantity=problem.quantity,
            value=problem.value,
            bound=problem.bound,
            message=f"pre-flight: on branch {self.configured.branch}, {problem.message}; {hint}",
        )

    def lines(self) -> list[str]:
        """Human-readable report."""
        out = [f"configured ({self.selection}): {self.configured.describe()}"]
        out += [f"alternative: {c.describe()}" for c in self.alternatives]
        if self.chosen is not None:
            out.append(f"start configuration: {self.chosen.describe()}")
        return out

    def as_dict(self) -> dict:
        """For the summary."""
        return {
            "ok": self.ok,
            "selection": self.selection,
            "configured": self.configured.as_dict(),
            "chosen": self.chosen.as_dict() if self.chosen else None,
            "alternatives": [c.as_dict() for c in self.alternatives],
        }


def check_path(
    model: RobotModel, references: Sequence[CartesianReference], q_start: np.ndarray
) -> PathCheck:
    """Solve the nominal path on the branch of ``q_start`` [rad]; the first problem, if any.

    With the SAS service's compiled IK (:class:`sas_service.core.ik.BranchIk`, the same results as
    ``RobotModel.inverse_on_branch``, checked by ``tests/test_ik.py``): a tick of every path
    is solved once more here.
    """
    branch = model.branch_of(q_start)
    q = np.asarray(q_start, dtype=float)
    solve = BranchIk(model)
    for ref in references:
        result = solve(ref.position_tool_in_base, ref.oRtool, q, branch)
        if result.status is IkStatus.UNREACHABLE:
            p = ", ".join(f"{v:.4f}" for v in ref.position_tool_in_base)
            message = f"the pose at tick {ref.tick} (p = [{p}] m) is out of reach"
            return PathCheck(q_start, branch, StopReason("preflight", ref.tick, message))
        if result.status is IkStatus.JOINT_LIMIT:
            joint = result.joint
            value = float(result.q[joint - 1])
            bound = model.limit_beyond(joint, value)
            message = (
                f"joint {joint} leaves its range at tick {ref.tick}"
                f" ({value:+.4f} rad beyond {bound:+.4f} rad)"
            )
            reason = position_stop("preflight", ref.tick, joint, value, bound, message)
            return PathCheck(q_start, branch, reason)
        q = result.q
        if ref is references[0] or ref is references[-1]:
            problem = _on_locus(ref, q, ref is references[0])
            if problem is not None:
                return PathCheck(q_start, branch, problem)
    return PathCheck(np.asarray(q_start, dtype=float), branch, None)


def _on_locus(ref: CartesianReference, q: np.ndarray, start: bool) -> StopReason | None:
    """The problem of a path that starts (``start``) or ends on the singular locus, or None."""
    q5 = float(q[4])
    if abs(q5) >= Q5_ON_LOCUS:
        return None
    where = "starts" if start else "ends"
    message = (
        f"the path {where} on the wrist's singular locus (|q5| = {math.degrees(abs(q5)):.3f}°"
        f" < {math.degrees(Q5_ON_LOCUS):.3f}° at tick {ref.tick}): joint 4 is undetermined"
        f" there and would have to jump when the tool moves; move the path's {where[:-1]}"
        " off the locus (0.1 mm from p̄ is enough for the hybrid) or tilt the tool there"
    )
    return StopReason("preflight", ref.tick, message, joint=5, value=q5, bound=Q5_ON_LOCUS)


def start_configurations(
    model: RobotModel, ref0: CartesianReference, seed: np.ndarray, where: str = "scenario"
) -> list[np.ndarray]:
    """Every start configuration of the first reference, nearest ``seed`` first.

    Raises:
        StartPoseError: If there is none (one line naming the pose).
    """
    configs = model.configurations(ref0.position_tool_in_base, ref0.oRtool, seed)
    if not configs:
        p = ", ".join(f"{v:.4f}" for v in ref0.position_tool_in_base)
        any_branch = model.inverse(ref0.position_tool_in_base, ref0.oRtool, seed)
        why = (
            "out of the arm's reach"
            if any_branch.status is IkStatus.UNREACHABLE
            else "every IK solution breaks a joint range"
        )
        raise StartPoseError(f"{where}: the start pose (p = [{p}] m) has no IK solution: {why}")
    return configs


def preflight(
    model: RobotModel,
    references: Sequence[CartesianReference],
    seed: np.ndarray,
    selection: str = SEED,
    where: str = "scenario",
) -> Preflight:
    """Check the path before any motion (module docstring).

    Args:
        model: Robot model.
        references: The whole nominal trajectory, tick 0 first.
        seed: The scenario's ``initial_q`` [rad]: the start configuration nearest it is the
            configured one.
        selection: "seed", "auto", or a branch name (``front/up/q5+``).
        where: Names the scenario in error messages.

    Raises:
        StartPoseError: The start pose has no IK solution, or none on the named branch.
    """
    configs = start_configurations(model, references[0], seed, where)
    if selection in (SEED, AUTO):
        configured_q = configs[0]
    else:
        wanted = Branch.parse(selection)
        on_branch = [q for q in configs if model.branch_of(q) == wanted]
        if not on_branch:
            have = sorted({model.branch_of(q).name for q in configs})
            raise StartPoseError(
                f"{where} [robot].branch: the start pose has no solution on branch {wanted}"
                f" (it has: {have})"
            )
        configured_q = on_branch[0]
    configured = check_path(model, references, configured_q)
    if configured.ok:
        return Preflight(selection, configured, configured)
    alternatives = [
        check_path(model, references, q) for q in configs if not np.array_equal(q, configured_q)
    ]
    feasible = [c for c in alternatives if c.ok]
    chosen = feasible[0] if selection == AUTO and feasible else None
    return Preflight(selection, configured, chosen, alternatives)
