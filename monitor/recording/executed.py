"""What the robot executed, from its states: the backward differences of its commands.

A STATE of tick k carries the last command robot_sim accepted, the one it executed at tick
k − 1 (docs/wire.md, "Bodies"): q̇ and q̈ are its first and second backward differences, as
the controller checks them. The monitor plots and checks those, never the commands as sent.
"""

from __future__ import annotations

import numpy as np

from monitor.recording.alarms import Alarm, AlarmTracker
from monitor.recording.recorder import MonitorRecorder
from sas_base.wire import RobotStatus

MAX_FLAGS = 100_000  # SAS alarm flags of commands not yet executed, kept at most


class ExecutedCommands:
    """The executed commands of a motion, as its states report them.

    Args:
        recorder: Where they are drawn.
        tracker: Where they are checked against the bounds.
        dt: The tick [s].
    """

    def __init__(self, recorder: MonitorRecorder, tracker: AlarmTracker, dt: float) -> None:
        self.recorder, self.tracker, self.dt = recorder, tracker, dt
        self._sas_flags: dict[int, bool] = {}  # tick → SAS alarm flag of the command sent
        self._executed_tail: list[tuple[int, np.ndarray]] = []  # the last executed commands
        self._ended = False  # the robot reported STOPPED or FINISHED in this motion
        self._moved = False  # a state of this motion past READY came (a motion to forget)

    def keep_flags(self, ticks: np.ndarray, flagged: np.ndarray) -> None:
        """The SAS alarm flags of commands sent, until the robot reports them executed."""
        if len(self._sas_flags) < MAX_FLAGS:
            self._sas_flags.update(zip(ticks.tolist(), flagged.tolist(), strict=True))

    def on_states(
        self, ticks: np.ndarray, statuses: np.ndarray, q_command: np.ndarray
    ) -> list[Alarm]:
        """Plot and check what the robot executed: the backward differences of its commands.

        A STATE of tick k carries the last command robot_sim accepted, the one it executed at
        tick k − 1 (docs/wire.md, "Bodies"): q̇ and q̈ are its first and second backward
        differences, as the controller checks them. A command the controller refused never
        shows here (its ``controller_stop`` alarm says where it was); nor do the commands
        the SAS sent ahead of the robot, nor the ticks a stopped or finished robot holds (the
        first FINISHED state carries the last command executed).
        """
        tail, dt = self._executed_tail, self.dt
        out_ticks, out_qd, out_qdd = [], [], []
        for tick, status, q in zip(ticks.tolist(), statuses.tolist(), q_command, strict=True):
            if status == RobotStatus.READY:  # a new motion, from rest at the reset pose
                self._ended = False
                if self._moved:  # READY repeats until the motion starts: the telemetry of
                    self.recorder.drop_held()  # the coming motion may already be held
                    self._moved = False
                rest = np.array(q, dtype=float)
                tail[:] = [(-2, rest), (-1, rest)]
                continue
            # RUNNING: the command of the tick before; the first FINISHED: the last command.
            # STOPPED: the command the controller refused was not executed, and the last one
            # it accepted came with the RUNNING state of the stop's tick
            if status == RobotStatus.FINISHED and not self._ended:
                self._ended = True
            elif status != RobotStatus.RUNNING:
                continue
            self._moved = True
            k = tick - 1
            if k < 0 or (tail and k <= tail[-1][0]):
                continue  # before the first command, or a state seen already (READY repeats)
            if tail and k != tail[-1][0] + 1:
                tail.clear()  # a state the monitor never got: the differences start again
            tail.append((k, np.array(q, dtype=float)))
            del tail[:-3]
            if len(tail) == 3:
                (_, q0), (_, q1), (_, q2) = tail
                out_ticks.append(k)
                out_qd.append((q2 - q1) / dt)
                out_qdd.append((q2 - 2.0 * q1 + q0) / (dt * dt))
        if not out_ticks:
            return []
        exec_ticks = np.array(out_ticks)
        qd, qdd = np.array(out_qd), np.array(out_qdd)
        flags = np.array([self._sas_flags.pop(t, False) for t in out_ticks])
        if self._sas_flags and min(self._sas_flags) < out_ticks[0]:
            for old in [t for t in self._sas_flags if t < out_ticks[0]]:
                del self._sas_flags[old]
        self.recorder.add_commands(exec_ticks, qd, qdd)
        self.recorder.release_executed(out_ticks[-1])
        return self.tracker.on_commands(exec_ticks, qd, qdd, flags)
