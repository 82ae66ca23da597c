"""Time scaling beside the orientation change: the hybrid SAS (issue 22; docs/sas.md, "Hybrid").

The paper's conclusion names the combination of the SAS with a trajectory scaling system as its
next step. Here the SAS keeps the path and changes only its time law where it must: the
command of robot tick k follows the nominal references at a reference time s_k [ticks], which
advances at ṡ ∈ [``min_rate``, 1] of the nominal speed:

    s_{k+1} = s_k + ṡ_k + ½ s̈_k dt,      ṡ_{k+1} = ṡ_k + s̈_k dt          (s in ticks)

The reference of tick k is the path at s_k, interpolated between the two buffered references
around it (cubic Hermite in position, geodesic in orientation, linear in the derivatives), with
its derivatives scaled by the time law:

    v = v(s) ṡ,   a = a(s) ṡ² + v(s) s̈,   ω = ω(s) ṡ,   α = α(s) ṡ² + ω(s) s̈.

The SAS chain then runs unchanged on that reference: its equivalent bounds, its NFS and the
controller's own checks see the scaled q̇ = J⁻¹ v ṡ and q̈ = J⁻¹ (a ṡ² + v s̈ − J̇ q̇).

Everything here is pure: :func:`reference_at`, :func:`rate_change_room` and
:func:`clock_step` on plain values, :class:`Playback` the small state machine that strings them
together for a runner (``simulate`` and the SAS service).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from sas_base.messages import CartesianReference
from sas_service.core.errors import ParameterError
from sas_service.core.linalg import F1, F2, F8, I1, I8, kernel
from sas_service.core.modifier import ModifierParams
from sas_service.core.time_law import RateLaw

RATE_SNAP = 1e-4  # ṡ this close to 1 is the nominal time law again


@dataclass(frozen=True)
class TimeScalingParams:
    """Parameters of the hybrid (``[time_scaling]`` in the configuration).

    Attributes:
        enabled: Whether the SAS may slow the path down (``--time-scaling on``).
        max_deviation_deg: The deviation budget: no component of Φ beyond it [deg]; 0: no
            orientation change at all, the path is held by the time law alone.
        min_rate: The slowest path speed, a share of the nominal (ṡ >= it).
        max_rate_change: |s̈| at most [1/s]: from full speed to a stop in 1/it seconds.
        share: Share of each joint's remaining acceleration room that a change of s̈ may take
            in one tick (the rest is the SAS's, for Φ̈ and for the nominal motion).
        time_constant: ṡ approaches its target as a first-order lag of this time constant
            [s] (within ``max_rate_change`` and the joints' room).
        plan_ticks: How far the SAS computes ahead of the commands it releases [ticks]: a
            controlled stop found in that plan is replaced by a slower replay.
        rewind_ticks: A stop at plan tick F replays from tick F - rewind_ticks (or the oldest
            command not yet released).
        cap_factor: Each replay of the same pass lowers the cap on ṡ by this factor.
        release_ticks: The cap holds until the path is this many reference ticks past the
            stop's point, then ṡ returns to 1.
        max_rewinds: Replays of one pass at most; then the stop stands.
        planned: Whether a stop found in the plan is answered by a planned time law
            (:mod:`sas_service.core.time_law`; False: by the caps alone, as issue 22's hybrid).
        law_margin: Share of the joint velocity and acceleration bounds the planned law may
            use for the path's own motion (the rest is the deviation's and the rounding's).
        law_window: While the SAS moves Φ, the planned law is smoothed over this many ticks
            each side (s̈ in ramps, not steps under the NFS); 0: never.
        max_laws: Planned laws of one pass at most; then the caps take over.
        law_ticks: The planned law covers the path this many ticks past the stop's point.
    """

    enabled: bool = True
    max_deviation_deg: float = 10.0
    min_rate: float = 0.02
    max_rate_change: float = 4.0
    share: float = 0.5
    time_constant: float = 0.1
    plan_ticks: int = 250
    rewind_ticks: int = 150
    cap_factor: float = 0.85
    release_ticks: int = 150
    max_rewinds: int = 24
    planned: bool = True
    law_margin: float = 0.85
    law_window: int = 10
    max_laws: int = 6
    law_ticks: int = 250

    def __post_init__(self) -> None:
        for flag in ("enabled", "planned"):
            value = getattr(self, flag)
            if not isinstance(value, bool):
                raise ParameterError(f"time_scaling.{flag}: need true or false, got {value!r}")
        budget = self.max_deviation_deg  # 0: no orientation change, the time law alone
        if not (isinstance(budget, int | float) and 0.0 <= budget <= 45.0):
            raise ParameterError(
                f"time_scaling.max_deviation_deg: need [0, 45] degrees, got {budget!r}"
            )
        checks = (
            ("min_rate", self.min_rate, 0.0, 1.0),
            ("max_rate_change", self.max_rate_change, 0.0, 100.0),
            ("share", self.share, 0.0, 1.0),
            ("time_constant", self.time_constant, 0.0, 10.0),
            ("cap_factor", self.cap_factor, 0.0, 0.99),
            ("law_margin", self.law_margin, 0.0, 1.0),
        )
        for name, value, low, high in checks:
            if not (isinstance(value, int | float) and low < value <= high):
                raise ParameterError(f"time_scaling.{name}: need ({low}, {high}], got {value!r}")

        whole = ("plan_ticks", "rewind_ticks", "release_ticks", "max_rewinds", "max_laws")
        for name in (*whole, "law_ticks", "law_window"):
            value = getattr(self, name)
            low = 0 if name == "law_window" else 1
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 5000:
                raise ParameterError(
                    f"time_scaling.{name}: need whole ticks in [{low}, 5000], got {value!r}"
                )
        if self.rewind_ticks > self.plan_ticks:
            raise ParameterError(
                f"time_scaling.rewind_ticks: {self.rewind_ticks} beyond"
                f" plan_ticks {self.plan_ticks}"
            )

    @property
    def max_deviation(self) -> float:
        """The deviation budget [rad]."""
        return math.radians(self.max_deviation_deg)


@dataclass(frozen=True)
class PathClock:
    """Where the commands are on the path's own time line.

    Attributes:
        s: Reference time [ticks of the nominal references] (a tick is ``dt`` of path time).
        rate: ṡ, path speed as a share of the nominal, in (0, 1].
        rate_change: s̈ [1/s] over the coming tick.
    """

    s: float
    rate: float = 1.0
    rate_change: float = 0.0

    @property
    def nominal(self) -> bool:
        """Whether the clock runs exactly at the nominal time law (ṡ = 1, s̈ = 0)."""
        return self.rate == 1.0 and self.rate_change == 0.0


def clock_step(
    clock: PathClock,
    target_rate: float,
    room: tuple[float, float],
    params: TimeScalingParams,
    dt: float,
    last: float | None = None,
) -> PathClock:
    """The clock one tick later, its ṡ heading for ``target_rate`` with s̈ within ``room``.

    Args:
        clock: This tick's clock.
        target_rate: ṡ wanted, clipped to [``min_rate``, 1].
        room: (lowest, highest) s̈ [1/s] the joints allow (:func:`rate_change_room`),
            intersected here with ±``max_rate_change``.
        params: Hybrid parameters.
        dt: Sample time [s].
        last: The path's last reference tick: s stops there.

    Returns:
        The next clock. At ṡ = 1 with a target of 1 it advances by exactly one tick.
    """
    target = min(1.0, max(params.min_rate, target_rate))
    low = max(room[0], -params.max_rate_change)
    high = min(room[1], params.max_rate_change)
    if low > high:  # no change the joints allow: keep s̈ (within its own bound)
        low = high = min(params.max_rate_change, max(-params.max_rate_change, clock.rate_change))
    # first order towards the target: s̈ fades out as ṡ gets there, so ending a slow-down or a
    # return to the nominal speed is no step of s̈ (each step of s̈ is a step of every q̈)
    change = min(high, max(low, (target - clock.rate) / max(params.time_constant, dt)))
    rate = clock.rate + change * dt
    if rate > 1.0 - RATE_SNAP:
        rate = 1.0  # back on the nominal time law
    rate = max(params.min_rate, rate)
    change = (rate - clock.rate) / dt  # what the snap and the floor leave
    s = clock.s + clock.rate + 0.5 * change * dt  # [ticks]: ∫ ṡ over the tick
    if last is not None and s >= last:
        s = float(last)
    return PathClock(s, rate, change)


def follow_step(
    clock: PathClock, law: RateLaw, params: TimeScalingParams, dt: float, last: float | None
) -> PathClock:
    """The clock one tick later, landing on a planned ``law``: ṡ_{k+1} = law(s_{k+1}).

    With s_{k+1} = s_k + ṡ_k + ½ s̈ dt and the law linear over the tick ahead, s̈ solves
    ṡ_k + s̈ dt = L(s*) + L' ½ s̈ dt (s* = s_k + ṡ_k, L' per tick), so that a clock on the law
    stays on it: near the singular point a joint's velocity per unit of path speed is large
    and a small error of s̈ is a large error of its acceleration. |s̈| within
    ``max_rate_change``, ṡ within [``min_rate``, 1].
    """
    ahead = clock.s + clock.rate
    target = law.rate_at(ahead)
    slope = law.rate_at(ahead + 1.0) - target  # [1 / tick]
    change = (target - clock.rate) / (dt * max(1.0 - 0.5 * slope, 0.5))
    change = min(params.max_rate_change, max(-params.max_rate_change, change))
    rate = min(1.0, max(params.min_rate, clock.rate + change * dt))
    if rate > 1.0 - RATE_SNAP:
        rate = 1.0
    change = (rate - clock.rate) / dt
    s = clock.s + clock.rate + 0.5 * change * dt
    if last is not None and s >= last:
        s = float(last)
    return PathClock(s, rate, change)


def rate_change_room(
    qd: np.ndarray,
    qdd: np.ndarray,
    clock: PathClock,
    qdd_lower: np.ndarray,
    qdd_upper: np.ndarray,
    share: float,
) -> tuple[float, float]:
    """The s̈ [1/s] the joints leave room for, from this tick's command.

    A change of s̈ by Δ changes each joint's acceleration by q'_j Δ, q' = q̇ / ṡ the joint
    velocity per unit of path speed. Each joint allows the Δ that keeps its acceleration
    within ``share`` of its remaining room to its bounds; the interval of all joints, around
    the current s̈. A joint already beyond that share restricts nothing in the direction
    that takes it back.

    Args:
        qd: Commanded joint velocities [rad/s], (6,).
        qdd: Commanded joint accelerations [rad/s²], (6,).
        clock: The clock they were commanded at.
        qdd_lower: Lower acceleration bounds [rad/s²], (6,).
        qdd_upper: Upper acceleration bounds [rad/s²], (6,).
        share: Share of the room a change may take, in (0, 1].

    Returns:
        (lowest, highest) s̈ [1/s]; possibly low > high when the joints disagree.
    """
    low, high = -math.inf, math.inf
    rate = clock.rate
    for q_prime, acc, lo, hi in zip(
        (np.asarray(qd) / rate).tolist(),
        np.asarray(qdd).tolist(),
        np.asarray(qdd_lower).tolist(),
        np.asarray(qdd_upper).tolist(),
        strict=True,
    ):
        if abs(q_prime) < 1e-9:
            continue
        up = max(0.0, share * (hi - acc))  # room above [rad/s²]
        down = max(0.0, share * (acc - lo))  # room below
        if q_prime > 0.0:
            low, high = max(low, -down / q_prime), min(high, up / q_prime)
        else:
            low, high = max(low, up / q_prime), min(high, -down / q_prime)
    return clock.rate_change + low, clock.rate_change + high


def reference_at(
    refs: Mapping[int, CartesianReference], clock: PathClock, tick: int, dt: float
) -> CartesianReference:
    """The reference of robot tick ``tick``: the path at ``clock.s``, on the clock's time law.

    With ``s`` whole, ṡ = 1, s̈ = 0 and ``tick`` == ``s`` it is the buffered reference itself.

    Args:
        refs: Buffered nominal references by tick; must hold floor(s) and, unless s is whole,
            the next one.
        clock: Where the commands are on the path's time line.
        tick: Robot tick the reference is for.
        dt: Sample time [s].

    Raises:
        KeyError: A reference needed is not buffered.
    """
    i = math.floor(clock.s)
    f = clock.s - i
    a = refs[i]
    if f == 0.0 and clock.nominal and tick == i:
        return a
    if f == 0.0:
        p, v, acc = a.position_tool_in_base, a.velocity_tool_in_base, a.acceleration_tool_in_base
        rot, w, alpha = a.oRtool, a.angular_velocity, a.angular_acceleration
    else:
        b = refs[i + 1]
        h = (b.tick - a.tick) * dt  # [s] of path time between them
        f2, f3 = f * f, f * f * f
        h00, h10 = 2 * f3 - 3 * f2 + 1, f3 - 2 * f2 + f
        h01, h11 = -2 * f3 + 3 * f2, f3 - f2
        p = (
            h00 * a.position_tool_in_base
            + h10 * h * a.velocity_tool_in_base
            + h01 * b.position_tool_in_base
            + h11 * h * b.velocity_tool_in_base
        )
        v = (1 - f) * a.velocity_tool_in_base + f * b.velocity_tool_in_base
        acc = (1 - f) * a.acceleration_tool_in_base + f * b.acceleration_tool_in_base
        rot = a.oRtool @ pin.exp3(f * pin.log3(a.oRtool.T @ b.oRtool))
        w = (1 - f) * a.angular_velocity + f * b.angular_velocity
        alpha = (1 - f) * a.angular_acceleration + f * b.angular_acceleration
    rate, change = clock.rate, clock.rate_change
    values = (
        *p.tolist(),
        *(v * rate).tolist(),
        *(acc * rate * rate + v * change).tolist(),
        *rot.ravel().tolist(),
        *(w * rate).tolist(),
        *(alpha * rate * rate + w * change).tolist(),
    )
    return CartesianReference.from_checked_values(tick, tick * dt, values)


class PlaybackTick(NamedTuple):
    """What the SAS runs at one robot tick.

    Attributes:
        reference: The reference of the robot tick (:func:`reference_at`).
        preview: Later nominal references of the look-ahead, counted from floor(s) (empty
            when ``horizon`` holds them).
        s: Reference time [ticks].
        last: Whether this is the path's end (the last command).
        horizon: The look-ahead's horizon already packed, as ``SasCycle.step`` takes it:
            (rows (m, 24): the reference's values, then the preview's; path ticks (m,)), or
            None (then ``preview`` has the references).
    """

    reference: CartesianReference
    preview: list[CartesianReference]
    s: float
    last: bool
    horizon: tuple[np.ndarray, np.ndarray] | None = None


RING_ROWS = 1024  # the preview's values kept by tick (rows of 24): above the longest preview


@kernel(F2, I1, F1, I8, I1, F8, I8)
def pack_horizon(ring, ring_ticks, first, base, offsets, s, last):  # pragma: no cover - compiled
    """(missing tick or -1, rows (m, 24), path ticks (m,)) of the horizon from the ring.

    Row 0 is ``first`` at path tick ``s``, then the ring's rows of ticks ``base + offsets``,
    each capped at ``last`` (the path's last tick; -1: not known yet) as
    :meth:`~sas_service.core.modifier.ModifierParams.preview_ticks` does: a capped tick that is not
    after ``base`` or repeats the one before is left out. The first of those not in the ring
    (``ring_ticks`` differs) is returned as missing.
    """
    n, size = offsets.shape[0], ring.shape[0]
    rows = np.empty((n + 1, 24))
    ticks = np.empty(n + 1)
    rows[0, :] = first
    ticks[0] = s
    m = 1
    for k in range(n):
        t = base + offsets[k]
        if 0 <= last < t:
            t = last
        if t <= base or (m > 1 and t == ticks[m - 1]):
            continue
        slot = t % size
        if ring_ticks[slot] != t:
            return t, rows, ticks
        rows[m, :] = ring[slot]
        ticks[m] = t
        m += 1
    return -1, rows[:m], ticks[:m]


class Playback:
    """The clock of one motion and the references it needs (``simulate``, the SAS service).

    Args:
        params: Hybrid parameters (disabled: the clock never leaves the nominal law).
        modifier: The OM's parameters, whose look-ahead (``preview_ticks``) counts from
            floor(s).
        dt: Sample time [s].
        first: The first reference tick.
    """

    def __init__(
        self, params: TimeScalingParams, modifier: ModifierParams, dt: float, first: int = 0
    ) -> None:
        self.params, self.modifier, self.dt = params, modifier, dt
        self.clock = PathClock(float(first))
        self._offsets = np.array(modifier.preview, dtype=np.intp)  # [ticks] after floor(s)
        self._top = int(self._offsets[-1]) if self._offsets.shape[0] else 0  # 0: no preview
        # the preview's reference values by tick, row t % RING_ROWS (tick -1: empty): each
        # reference is copied in once, when it first enters the preview, not every tick
        self._ring = np.zeros((RING_ROWS, 24))
        self._ring_ticks = np.full(RING_ROWS, -1, dtype=np.intp)
        # the planned time law reads the path at every tick: the ring then keeps each one
        self._dense = bool(params.enabled and params.planned and self._top)
        self._kept = first - 1  # every tick from the motion's first to this one is kept

    @property
    def base(self) -> int:
        """The oldest reference tick still needed (older ones may be dropped)."""
        return math.floor(self.clock.s)

    def needed(self, last: int | None) -> list[int]:
        """Reference ticks the next robot tick needs: floor(s), the next one, the preview's."""
        i = self.base
        ticks = [i] if self.clock.s == i else [i, i + 1]
        if last is not None:
            ticks = sorted({min(t, last) for t in ticks})
        ticks += [t for t in self.modifier.preview_ticks(i, last) if t not in ticks]
        if self._dense:  # every tick up to the preview's farthest, each once (the ring keeps it)
            top = max(ticks)
            ticks += [t for t in range(max(self._kept + 1, i), top) if t not in ticks]
        return ticks

    def _keep_dense(self, refs: Mapping[int, CartesianReference]) -> None:
        """Copy every reference from the last kept one to the preview's farthest into the ring."""
        top = self.base + self._top
        tick = max(self._kept + 1, self.base)
        while tick <= top:
            if not self._fill(refs, tick):
                break
            self._kept = tick
            tick += 1

    def row(self, tick: int) -> np.ndarray | None:
        """The reference values (24,) of ``tick`` kept in the ring, or None.

        None: not kept, or overwritten (older than :data:`RING_ROWS` ticks before the newest).
        """
        slot = tick % RING_ROWS
        return self._ring[slot] if self._ring_ticks[slot] == tick else None

    def tick(
        self, refs: Mapping[int, CartesianReference], robot_tick: int, last: int | None
    ) -> PlaybackTick:
        """The reference and the preview of ``robot_tick``.

        Raises:
            KeyError: A reference needed is not in ``refs``.
        """
        clock = self.clock
        reference = reference_at(refs, clock, robot_tick, self.dt)
        if self._dense:
            self._keep_dense(refs)
        end = last is not None and clock.s >= last
        base = self.base
        if self._top:  # packed from the ring; near the end, capped at the last tick
            horizon = self._horizon(refs, reference, base, last)
            if horizon is not None:
                return PlaybackTick(reference, [], clock.s, end, horizon)
        preview = [refs[t] for t in self.modifier.preview_ticks(base, last) if t in refs]
        return PlaybackTick(reference, preview, clock.s, end)

    def _horizon(
        self,
        refs: Mapping[int, CartesianReference],
        reference: CartesianReference,
        base: int,
        last: int | None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The packed horizon of ``reference`` and the preview from ``base`` (None: one missing).

        The references of a motion never change once buffered (the SAS service takes one per
        tick), so a row copied into the ring stays that tick's. Usually only the preview's
        farthest tick is new. ``last``: the path's last tick, if known (the preview is capped
        there).
        """
        ring, ring_ticks = self._ring, self._ring_ticks
        top = base + self._top if last is None else min(base + self._top, last)
        if top > base and ring_ticks[top % RING_ROWS] != top and not self._fill(refs, top):
            return None
        end = -1 if last is None else last
        while True:
            missing, rows, ticks = pack_horizon(
                ring, ring_ticks, reference.values(), base, self._offsets, self.clock.s, end
            )
            if missing < 0:
                return rows, ticks
            # a new stretch (a motion's first ticks, a replay): every tick of it at once
            for tick in self.modifier.preview_ticks(base, last):
                if tick >= missing and ring_ticks[tick % RING_ROWS] != tick:
                    if not self._fill(refs, tick):
                        return None

    def _fill(self, refs: Mapping[int, CartesianReference], tick: int) -> bool:
        """Copy the reference of ``tick`` into the ring; False if it is not buffered."""
        ref = refs.get(tick)
        if ref is None:
            return False
        self._ring[tick % RING_ROWS] = ref.values()
        self._ring_ticks[tick % RING_ROWS] = tick
        return True

    def advance(
        self,
        target_rate: float,
        qd: np.ndarray,
        qdd: np.ndarray,
        qdd_lower: np.ndarray,
        qdd_upper: np.ndarray,
        last: int | None,
        law: RateLaw | None = None,
    ) -> PathClock:
        """Move the clock one robot tick on, after the command (q̇, q̈) of this tick.

        With a planned ``law`` covering the next tick, ṡ follows it (capped at
        ``target_rate``); otherwise ṡ heads for ``target_rate`` (:func:`clock_step`).
        """
        clock = self.clock
        if not self.params.enabled:
            self.clock = PathClock(clock.s + 1.0)
            return self.clock
        ahead = clock.s + clock.rate  # [ticks]: about where the next tick is
        if law is not None and ahead <= law.end and target_rate >= 1.0:
            self.clock = follow_step(clock, law, self.params, self.dt, last)
            return self.clock
        if law is not None and ahead <= law.end:  # a cap below the law as well: the lower
            target_rate = min(target_rate, law.rate_at(ahead))
        if clock.nominal and target_rate >= 1.0:
            room = (0.0, 0.0)
        else:
            room = rate_change_room(qd, qdd, clock, qdd_lower, qdd_upper, self.params.share)
        self.clock = clock_step(clock, target_rate, room, self.params, self.dt, last)
        return self.clock
