"""Kinematics of the Smart SiX on pinocchio, and its closed-form inverse kinematics.

Forward kinematics, the geometric Jacobian and the bias acceleration ``J̇ q̇`` are pinocchio's
(``LOCAL_WORLD_ALIGNED``: linear velocity of the tool point and angular velocity, both in the
base frame). The inverse kinematics is closed form for the spherical wrist; it reads every
length it needs from the loaded model, and checks at start-up that it reproduces pinocchio's
forward kinematics, so a URDF with another structure is rejected instead of mis-solved.

Notation: ``oMtool`` is the pose of the tool frame in the base frame, ``oRtool`` its rotation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from sas_base.errors import ModelError
from sas_base.rotations import rot_x, rot_y, rot_z

JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 7))
TWO_PI = 2.0 * math.pi
_ALIGNED = pin.LOCAL_WORLD_ALIGNED  # tool-frame Jacobians and accelerations in base axes
_NO_ACCELERATION = np.zeros(6)  # q̈ = 0 for J̇q̇ (read-only)
_NO_ACCELERATION.setflags(write=False)


class IkStatus(enum.Enum):
    """Outcome of an inverse-kinematics request."""

    OK = "ok"
    UNREACHABLE = "unreachable"  # the wrist centre is outside the arm's reach
    JOINT_LIMIT = "joint_limit"  # reachable, but the solution(s) break a joint range


@dataclass(frozen=True)
class IkResult:
    """Result of :meth:`RobotModel.inverse` and :meth:`RobotModel.inverse_on_branch`.

    Attributes:
        status: Outcome.
        q: Joint positions [rad], shape (6,). When not OK: the previous configuration, except
            for :meth:`RobotModel.inverse_on_branch` with ``JOINT_LIMIT``, where it is the
            branch's solution that leaves the range (so the caller can say by how much).
        joint: With ``JOINT_LIMIT`` from :meth:`RobotModel.inverse_on_branch`, the first joint
            (1..6) outside its range; 0 otherwise.
    """

    status: IkStatus
    q: np.ndarray
    joint: int = 0

    @property
    def ok(self) -> bool:
        """Whether a solution was found."""
        return self.status is IkStatus.OK


_SHOULDER = {1: "front", -1: "back"}
_ELBOW = {1: "up", -1: "down"}
_WRIST = {1: "q5+", -1: "q5-"}


@dataclass(frozen=True)
class Branch:
    """One of the eight closed-form IK solution families (like ABB's cfx or KUKA's Status).

    Attributes:
        shoulder: +1 "front" (the wrist centre ahead of axis 1, q1 = atan2(y, x) of the wrist
            centre), -1 "back" (q1 turned by π).
        elbow: +1 "up" (cos(q3 + δ) >= 0, the family of the zero pose), -1 "down".
        wrist: +1 "q5+" (q5 >= 0), -1 "q5-" (q5 < 0: q4 and q6 turned by π, the flipped
            wrist).

    The text form is ``"front/up/q5+"``.
    """

    shoulder: int
    elbow: int
    wrist: int

    def __post_init__(self) -> None:
        for name in ("shoulder", "elbow", "wrist"):
            if getattr(self, name) not in (1, -1):
                raise ValueError(f"branch.{name}: must be +1 or -1, got {getattr(self, name)!r}")

    @property
    def name(self) -> str:
        """Text form, e.g. ``front/up/q5+``."""
        return f"{_SHOULDER[self.shoulder]}/{_ELBOW[self.elbow]}/{_WRIST[self.wrist]}"

    def __str__(self) -> str:
        return self.name

    @classmethod
    def parse(cls, text: str) -> Branch:
        """The branch named ``text`` (``front|back / up|down / q5+|q5-``); ValueError if not."""
        parts = str(text).strip().split("/")
        inverse = [{v: k for k, v in table.items()} for table in (_SHOULDER, _ELBOW, _WRIST)]
        if len(parts) != 3 or any(p not in t for p, t in zip(parts, inverse, strict=False)):
            raise ValueError(
                f"branch {text!r}: expected shoulder/elbow/wrist such as 'front/up/q5+'"
                " (shoulder front|back, elbow up|down, wrist q5+|q5-)"
            )
        return cls(*(t[p] for p, t in zip(parts, inverse, strict=True)))

    @classmethod
    def every(cls) -> tuple[Branch, ...]:
        """The eight branches."""
        return tuple(cls(s, e, w) for s in (1, -1) for e in (1, -1) for w in (1, -1))


@dataclass(frozen=True)
class ArmGeometry:
    """Lengths of the anthropomorphic arm [m], read from the model (DH names of the paper)."""

    d1: float
    a1: float
    a2: float
    a3: float
    d4: float
    d6: float


class RobotModel:
    """The Smart SiX (or any arm of the same structure) loaded from a URDF.

    The object owns a pinocchio ``Data``; it is not thread-safe.

    Args:
        urdf_path: Path of the URDF; joints must be named ``joint_1``..``joint_6``.
        tool_frame: Name of the fixed frame of the tool centre point.
    """

    def __init__(self, urdf_path: str | Path, tool_frame: str = "tool") -> None:
        urdf_path = Path(urdf_path)
        self.urdf_path = urdf_path
        if not urdf_path.is_file():
            raise ModelError(f"robot model: no URDF file at {urdf_path}")
        try:
            self.model = pin.buildModelFromUrdf(str(urdf_path))
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"robot model: cannot load {urdf_path}: {exc}") from exc
        names = tuple(self.model.names[1:])
        if names != JOINT_NAMES or self.model.nq != 6:
            raise ModelError(
                f"robot model {urdf_path}: joints are {list(names)}, expected {list(JOINT_NAMES)}"
            )
        if not self.model.existFrame(tool_frame):
            frames = [f.name for f in self.model.frames]
            raise ModelError(f"robot model {urdf_path}: no frame '{tool_frame}' (have {frames})")
        self.data = self.model.createData()
        self.tool_frame_id = self.model.getFrameId(tool_frame)
        self.lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.array(self.model.upperPositionLimit, dtype=float)
        self._lower, self._upper = self.lower.tolist(), self.upper.tolist()
        self._read_geometry(urdf_path)

    # ------------------------------------------------------------------ set-up
    def _read_geometry(self, urdf_path: Path) -> None:
        jp = self.model.jointPlacements
        base = np.array(jp[1].translation)
        self.geometry = ArmGeometry(
            d1=float(base[2] + jp[2].translation[2]),
            a1=float(jp[2].translation[0]),
            a2=float(jp[3].translation[2]),
            a3=float(jp[4].translation[2]),
            d4=float(jp[5].translation[0]),
            d6=float(jp[6].translation[0]),
        )
        g = self.geometry
        tool = self.model.frames[self.tool_frame_id].placement  # pose of tool in joint_6 frame
        self.sixRtool = np.array(tool.rotation)
        # wrist centre (joint_5 origin) in tool coordinates
        wc_in_six = np.array([-g.d6, 0.0, 0.0])
        self.wrist_center_in_tool = self.sixRtool.T @ (wc_in_six - tool.translation)
        # flange axis (x of joint_6 frame) in tool coordinates
        self.flange_axis_in_tool = self.sixRtool.T @ np.array([1.0, 0.0, 0.0])
        self._l3 = math.hypot(g.a3, g.d4)
        self._delta = math.atan2(g.a3, g.d4)
        rng = np.random.default_rng(0)
        for _ in range(5):
            q = rng.uniform(self.lower, self.upper)
            p, rot = self.forward(q)
            p_arm, rot_arm = self._forward_closed_form(q)
            if not (np.allclose(p, p_arm, atol=1e-9) and np.allclose(rot, rot_arm, atol=1e-9)):
                raise ModelError(
                    f"robot model {urdf_path}: not the anthropomorphic spherical-wrist structure"
                    " the closed-form IK expects (docs/robot-model.md)"
                )

    def _forward_closed_form(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The geometry the IK inverts (used once, to check it against pinocchio)."""
        g = self.geometry
        theta = q[1] - q[2]
        r03 = rot_z(q[0]) @ rot_y(theta)
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        elbow = np.array([c1 * g.a1, s1 * g.a1, g.d1]) + g.a2 * np.array(
            [c1 * math.sin(q[1]), s1 * math.sin(q[1]), math.cos(q[1])]
        )
        wc = elbow + r03 @ np.array([g.d4, 0.0, g.a3])
        r6 = r03 @ rot_x(q[3]) @ rot_y(q[4]) @ rot_x(q[5])
        rot = r6 @ self.sixRtool
        return wc - rot @ self.wrist_center_in_tool, rot

    # ------------------------------------------------------------------ pinocchio
    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool position [m] (3,) and orientation (3, 3) at joints ``q`` [rad]."""
        pin.framesForwardKinematics(self.model, self.data, q)
        o_m_tool = self.data.oMf[self.tool_frame_id]
        return np.array(o_m_tool.translation), np.array(o_m_tool.rotation)

    def tool_position(self, q: np.ndarray) -> list[float]:
        """Tool position [m] at joints ``q`` [rad], three floats.

        The tool frame's placement alone: 2.7 µs here, against 6.4 µs for :meth:`forward`'s
        every frame and its copies.
        """
        pin.forwardKinematics(self.model, self.data, q)
        placement = pin.updateFramePlacement(self.model, self.data, self.tool_frame_id)
        return placement.translation.tolist()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6, 6) of the tool frame, [v; ω] in base axes.

        Pinocchio returns a new array each call (not a view of its data): no copy here.
        """
        return pin.computeFrameJacobian(self.model, self.data, q, self.tool_frame_id, _ALIGNED)

    def jacobian_dot_qd(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``J̇ q̇`` (6,) of the tool frame at (``q`` [rad], ``qd`` [rad/s]), [a; α] in base axes.

        It is the classical acceleration of the tool frame when q̈ = 0.
        """
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, qd, _NO_ACCELERATION)
        bias = pin.getFrameClassicalAcceleration(model, data, self.tool_frame_id, _ALIGNED)
        return np.array(bias.vector)

    # ------------------------------------------------------------------ inverse
    def wrist_center(self, position_tool_in_base: np.ndarray, oRtool: np.ndarray) -> np.ndarray:
        """Wrist centre [m] for a tool pose; ``oRtool`` may be (3, 3) or (n, 3, 3)."""
        return position_tool_in_base + oRtool @ self.wrist_center_in_tool

    def _arm_candidates(self, wc: list[float]) -> list[tuple[float, float, float]]:
        g = self.geometry
        out = []
        base_angle = math.atan2(wc[1], wc[0])
        for q1 in (base_angle, _wrap(base_angle + math.pi)):
            rho = math.cos(q1) * wc[0] + math.sin(q1) * wc[1]
            u, w = rho - g.a1, wc[2] - g.d1
            s = (u * u + w * w - g.a2 * g.a2 - self._l3 * self._l3) / (2.0 * g.a2 * self._l3)
            if abs(s) > 1.0:
                continue
            asin_s = math.asin(s)
            for beta in (asin_s, math.pi - asin_s):
                p_ = g.a2 + self._l3 * math.sin(beta)
                q_ = self._l3 * math.cos(beta)
                q2 = math.atan2(p_ * u - q_ * w, p_ * w + q_ * u)
                q3 = _wrap(beta - self._delta)
                out.append((q1, q2, q3))
        return out

    def inverse(
        self, position_tool_in_base: np.ndarray, oRtool: np.ndarray, q_near: np.ndarray
    ) -> IkResult:
        """Closed-form IK: the solution within the joint ranges nearest to ``q_near`` [rad].

        Joints 4 and 6 are unwrapped to the turn nearest ``q_near``; at the wrist singularity
        (q5 = 0) joint 4 keeps its value from ``q_near``.
        """
        wc = self.wrist_center(position_tool_in_base, oRtool).tolist()
        arms = self._arm_candidates(wc)
        if not arms:
            return IkResult(IkStatus.UNREACHABLE, np.array(q_near, dtype=float))
        r6 = (oRtool @ self.sixRtool.T).tolist()  # rows of ⁰R₆
        near = [float(v) for v in q_near]
        lo, hi = self._lower, self._upper
        best, best_cost = None, math.inf
        arm_costs = [
            ((a[0] - near[0]) ** 2 + (a[1] - near[1]) ** 2 + (a[2] - near[2]) ** 2, a) for a in arms
        ]
        for arm_cost, (q1, q2, q3) in sorted(arm_costs):
            if not (lo[0] <= q1 <= hi[0] and lo[1] <= q2 <= hi[1] and lo[2] <= q3 <= hi[2]):
                continue
            if arm_cost >= best_cost:
                break
            for q4, q5, q6 in _wrist_solutions(_wrist_matrix(q1, q2 - q3, r6), near[3]):
                q4 = _nearest_turn(q4, near[3], lo[3], hi[3])
                q6 = _nearest_turn(q6, near[5], lo[5], hi[5])
                if q4 is None or q6 is None or not (lo[4] <= q5 <= hi[4]):
                    continue
                cost = arm_cost + (q4 - near[3]) ** 2 + (q5 - near[4]) ** 2 + (q6 - near[5]) ** 2
                if cost < best_cost:
                    best, best_cost = (q1, q2, q3, q4, q5, q6), cost
        if best is None:
            return IkResult(IkStatus.JOINT_LIMIT, np.array(q_near, dtype=float))
        return IkResult(IkStatus.OK, np.array(best))

    def limit_beyond(self, joint: int, value: float) -> float:
        """The range limit [rad] of ``joint`` (1..6) that ``value`` [rad] is nearer or beyond."""
        j = joint - 1
        return float(
            self.upper[j] if value > 0.5 * (self.lower[j] + self.upper[j]) else self.lower[j]
        )

    def branch_of(self, q: np.ndarray) -> Branch:
        """The IK branch of configuration ``q`` [rad]."""
        g = self.geometry
        q2, q3 = float(q[1]), float(q[2])
        theta = q2 - q3
        # wrist centre along the direction (cos q1, sin q1): negative when turned back
        rho = g.a1 + g.a2 * math.sin(q2) + g.d4 * math.cos(theta) + g.a3 * math.sin(theta)
        shoulder = 1 if rho >= 0.0 else -1
        elbow = 1 if math.cos(q3 + self._delta) >= 0.0 else -1
        wrist = 1 if q[4] >= 0.0 else -1
        return Branch(shoulder, elbow, wrist)

    def inverse_on_branch(
        self,
        position_tool_in_base: np.ndarray,
        oRtool: np.ndarray,
        q_near: np.ndarray,
        branch: Branch,
        check_ranges: bool = True,
    ) -> IkResult:
        """Closed-form IK restricted to ``branch``, every joint unwrapped nearest ``q_near``.

        It never switches to another branch or another turn of a joint: if the branch's
        solution is outside a joint range the status is ``JOINT_LIMIT`` with that joint and the
        out-of-range solution (unless ``check_ranges`` is False). At the wrist singularity
        (q5 = 0) joint 4 keeps its value from ``q_near``.
        """
        g = self.geometry
        wc = self.wrist_center(position_tool_in_base, oRtool).tolist()
        near = [float(v) for v in q_near]
        base_angle = math.atan2(wc[1], wc[0])
        q1 = base_angle if branch.shoulder > 0 else base_angle + math.pi
        rho = math.cos(q1) * wc[0] + math.sin(q1) * wc[1]
        u, w = rho - g.a1, wc[2] - g.d1
        s = (u * u + w * w - g.a2 * g.a2 - self._l3 * self._l3) / (2.0 * g.a2 * self._l3)
        if abs(s) > 1.0:
            return IkResult(IkStatus.UNREACHABLE, np.array(near))
        asin_s = math.asin(s)
        beta = asin_s if branch.elbow > 0 else math.pi - asin_s
        p_ = g.a2 + self._l3 * math.sin(beta)
        q_ = self._l3 * math.cos(beta)
        q2 = math.atan2(p_ * u - q_ * w, p_ * w + q_ * u)
        q3 = beta - self._delta
        r6 = (oRtool @ self.sixRtool.T).tolist()
        wrists = _wrist_solutions(_wrist_matrix(q1, q2 - q3, r6), near[3])
        q4, q5, q6 = wrists[0] if branch.wrist > 0 or len(wrists) == 1 else wrists[1]
        q = [_unwrap(a, n) for a, n in zip((q1, q2, q3, q4, q5, q6), near, strict=True)]
        q[4] = q5  # in (-π, π): its sign is the wrist branch, never unwrapped
        if check_ranges:
            lo, hi = self._lower, self._upper
            for j in range(6):
                if not lo[j] <= q[j] <= hi[j]:
                    return IkResult(IkStatus.JOINT_LIMIT, np.array(q), joint=j + 1)
        return IkResult(IkStatus.OK, np.array(q))

    def configurations(
        self, position_tool_in_base: np.ndarray, oRtool: np.ndarray, q_seed: np.ndarray
    ) -> list[np.ndarray]:
        """Every IK solution within the joint ranges, nearest ``q_seed`` first.

        One per branch and per turn of joint 4 that fits its range (joint 6 takes the turn
        nearest the seed): the start configurations a path may begin from.
        """
        out: list[np.ndarray] = []
        lo, hi = self._lower, self._upper
        for branch in Branch.every():
            result = self.inverse_on_branch(
                position_tool_in_base, oRtool, q_seed, branch, check_ranges=False
            )
            if result.status is IkStatus.UNREACHABLE:
                continue
            q = result.q.copy()
            turns = [_nearest_turn(q[j], q_seed[j], lo[j], hi[j]) for j in range(6)]
            if any(t is None for t in turns):
                continue
            base = np.array(turns, dtype=float)
            for k in (-1, 0, 1):
                candidate = base.copy()
                candidate[3] = q[3] + k * TWO_PI
                if lo[3] <= candidate[3] <= hi[3] and not any(
                    np.allclose(candidate, other, atol=1e-9) for other in out
                ):
                    out.append(candidate)
        out.sort(key=lambda c: float(np.sum((c - q_seed) ** 2)))
        return out

    def wrist_bend(
        self, wrist_centers: np.ndarray, flange_axes: np.ndarray, q_near: np.ndarray
    ) -> np.ndarray:
        """|q5| [rad] for many wrist poses: centres (n, 3) [m] and flange axes (n, 3).

        Uses the arm branch (shoulder and elbow) nearest ``q_near``, so it is the |q5| that
        :meth:`inverse` would return for small changes of the tool pose. Vectorised and free of
        trigonometry but one square root: it is the inner loop of the orientation modifier's
        26-candidate search. Poses out of reach are clipped to the nearest reachable bend.
        """
        g = self.geometry
        x, y, z = wrist_centers[:, 0], wrist_centers[:, 1], wrist_centers[:, 2]
        rho = np.hypot(x, y)
        if abs(_wrap(math.atan2(y[0], x[0]) - q_near[0])) > math.pi / 2:
            rho = -rho  # shoulder turned back
        c1, s1 = x / rho, y / rho
        u, w = rho - g.a1, z - g.d1
        sin_b = np.clip((u * u + w * w - g.a2**2 - self._l3**2) / (2.0 * g.a2 * self._l3), -1, 1)
        cos_b = np.sqrt(1.0 - sin_b * sin_b)
        # elbow branch: β = asin(s) (cos β >= 0) or π - asin(s), the one nearer q_near's
        beta0 = math.asin(float(sin_b[0]))
        if abs(_wrap(q_near[2] + self._delta - (math.pi - beta0))) < abs(
            _wrap(q_near[2] + self._delta - beta0)
        ):
            cos_b = -cos_b
        p_ = g.a2 + self._l3 * sin_b
        q_ = self._l3 * cos_b
        norm = p_ * p_ + q_ * q_
        sin_q2 = (p_ * u - q_ * w) / norm
        cos_q2 = (p_ * w + q_ * u) / norm
        cd, sd = math.cos(self._delta), math.sin(self._delta)
        cos_q3 = cos_b * cd + sin_b * sd  # q3 = β - δ
        sin_q3 = sin_b * cd - cos_b * sd
        cos_t = cos_q2 * cos_q3 + sin_q2 * sin_q3  # θ = q2 - q3, the forearm pitch
        sin_t = sin_q2 * cos_q3 - cos_q2 * sin_q3
        dot = (c1 * flange_axes[:, 0] + s1 * flange_axes[:, 1]) * cos_t - sin_t * flange_axes[:, 2]
        return np.arccos(np.clip(dot, -1.0, 1.0))


def _wrist_matrix(q1: float, theta: float, r6: list[list[float]]) -> list[list[float]]:
    """``W = (Rz(q1) Ry(θ))ᵀ ⁰R₆`` as rows, with θ = q2 - q3 the forearm pitch."""
    c1, s1, ct, st = math.cos(q1), math.sin(q1), math.cos(theta), math.sin(theta)
    a0 = [c1 * x + s1 * y for x, y in zip(r6[0], r6[1], strict=True)]
    a1 = [-s1 * x + c1 * y for x, y in zip(r6[0], r6[1], strict=True)]
    a2 = r6[2]
    return [
        [ct * x - st * z for x, z in zip(a0, a2, strict=True)],
        a1,
        [st * x + ct * z for x, z in zip(a0, a2, strict=True)],
    ]


def _wrist_solutions(w: list[list[float]], q4_near: float) -> list[tuple[float, float, float]]:
    """Both solutions of ``w = Rx(q4) Ry(q5) Rx(q6)``; one when q5 = 0."""
    sb = math.hypot(w[1][0], w[2][0])
    if sb < 1e-12:
        total = math.atan2(w[2][1], w[1][1])
        return [(q4_near, 0.0, total - q4_near)]
    q5 = math.atan2(sb, w[0][0])
    q4 = math.atan2(w[1][0], -w[2][0])
    q6 = math.atan2(w[0][1], w[0][2])
    return [(q4, q5, q6), (_wrap(q4 + math.pi), -q5, _wrap(q6 + math.pi))]


def _nearest_turn(angle: float, near: float, lo: float, hi: float) -> float | None:
    """``angle + 2πk`` nearest ``near`` within [lo, hi], or None."""
    k = round((near - angle) / TWO_PI)
    for cand in (angle + k * TWO_PI, angle + (k - 1) * TWO_PI, angle + (k + 1) * TWO_PI):
        if lo <= cand <= hi:
            return cand
    return None


def _unwrap(angle: float, near: float) -> float:
    """``angle + 2πk`` nearest ``near``."""
    return angle + TWO_PI * round((near - angle) / TWO_PI)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % TWO_PI - math.pi
