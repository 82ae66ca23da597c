"""The lead link's rejoin (sas_service.shell.lead_rejoin) against the controller's rule, without
Zenoh.

A small model of the robot's side (docs/wire.md, "Queued commands after a miss"): it runs the
queued command of each tick, or extrapolates it when a stall drops it; after such a tick a
command planned before the STATE that showed it runs only if it passes the checks, else it
is dropped as late. The client (LeadRejoin) sees each STATE and sends its replacements, which
arrive ``delay`` ticks later. Seeded draws of stalls on a trajectory that accelerates near
its bound: nothing executed breaks a bound, and the robot ends back on the own trajectory.
"""

import math

import numpy as np
import pytest

from sas_base.checks import CommandLimits, check_command
from sas_base.joint_bounds import JointBounds
from sas_base.rejoin import extrapolate
from sas_service.shell.lead_rejoin import LeadRejoin

DT = 0.002  # [s]
BOUNDS = JointBounds.symmetric(10.0, 100.0)
LIMITS = CommandLimits.of(np.full(6, -6.0), np.full(6, 6.0), BOUNDS, DT)


def own_trajectory(rng, ticks: int):
    """(q, q̇, q̈) per tick: sines whose acceleration peaks at 90 % of the bound."""
    t = np.arange(ticks) * DT
    q, qd, qdd = (np.zeros((ticks, 6)) for _ in range(3))
    for j in range(6):
        w = rng.uniform(10.0, 14.0)  # [rad/s]: the velocity peaks at 90/w <= 9 rad/s
        a = 0.9 * 100.0 / w**2  # [rad]: peak acceleration 90 rad/s²
        phase = rng.uniform(0, 2 * math.pi)
        q[:, j] = a * np.sin(w * t + phase)
        qd[:, j] = a * w * np.cos(w * t + phase)
        qdd[:, j] = -a * w * w * np.sin(w * t + phase)
    return [(q[k].tolist(), qd[k].tolist(), qdd[k].tolist()) for k in range(ticks)]


def simulate(own, stall_start, stall_count, delay):
    """Run the robot model and the client; the executed q per tick and the drops."""
    rates = (BOUNDS.qd_lower, BOUNDS.qd_upper)
    client = LeadRejoin(LIMITS, rates, (BOUNDS.qdd_lower, BOUNDS.qdd_upper), DT)
    queue = {}  # tick → (command, planned with the STATE of this tick)
    for k, command in enumerate(own):
        queue[k] = (client.computed(k, command), 0)
    executed = [own[0][0], own[1][0]]  # q at ticks 0 and 1, as planned
    last = own[1]
    reveal = -1  # the STATE tick that showed the last extrapolation
    in_flight = []  # (arrival tick, tick, command, seen)
    drops = 0
    q_exec = {}
    for k in range(2, len(own)):
        for item in [i for i in in_flight if i[0] <= k]:
            in_flight.remove(item)
            queue[item[1]] = (item[2], item[3])
        command, seen = queue[k]
        extrapolated = stall_start <= k < stall_start + stall_count
        if not extrapolated and seen < reveal:
            if check_command(LIMITS, k, *command, executed[-1], executed[-2]) is not None:
                extrapolated, drops = True, drops + 1
        if extrapolated:
            command = tuple(x.tolist() for x in extrapolate(last, "acceleration", DT))
        else:
            reason = check_command(LIMITS, k, *command, executed[-1], executed[-2])
            assert reason is None, reason.message
        last = command
        executed = [executed[-1], list(command[0])]
        q_exec[k] = np.array(command[0])
        if extrapolated:
            reveal = k + 1
        # the STATE of k + 1 says what ran at k; the client answers it
        client.note_state(k + 1, command[0])
        plan = client.plan(k + 1, delay)
        if plan is not None:
            for tick, q, qd, qdd in plan.commands:
                in_flight.append((k + 1 + delay, tick, (q, qd, qdd), k + 1))
    return q_exec, drops, client


@pytest.mark.parametrize("delay", [0, 4])
def test_stalls_are_rejoined_without_a_broken_bound(delay):
    rng = np.random.default_rng(11 + delay)
    held = stopped = 0
    for _ in range(40):
        own = own_trajectory(rng, 400)
        start, count = int(rng.integers(50, 200)), int(rng.integers(1, 20))
        q_exec, drops, client = simulate(own, start, count, delay)  # asserts every check
        misses = count + drops
        assert client.counts.infeasible == 0
        if delay == 0:
            assert drops == 0  # the replacements are there in time: only the stall's misses
        if misses < 20:
            held += 1
            # back on the own trajectory well before the end
            np.testing.assert_allclose(q_exec[len(own) - 1], own[-1][0], atol=1e-9)
        else:
            stopped += 1  # the robot's policy would stop here (20 in a row), in a controlled way
    assert held >= 30, (held, stopped)


def test_a_stall_without_the_rejoin_breaks_a_bound():
    """The same robot model runs the queued own commands after a 10-tick stall: a check fails
    (what the rule prevents: with it the command is dropped instead)."""
    rng = np.random.default_rng(3)
    own = own_trajectory(rng, 300)
    executed, last = [own[0][0], own[1][0]], own[1]
    failed = False
    for k in range(2, len(own)):
        command = own[k]
        if 100 <= k < 110:
            command = tuple(x.tolist() for x in extrapolate(last, "acceleration", DT))
        failed |= check_command(LIMITS, k, *command, executed[-1], executed[-2]) is not None
        last, executed = command, [executed[-1], list(command[0])]
    assert failed
