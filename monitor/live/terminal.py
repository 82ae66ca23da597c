"""The monitor's terminal: alarms in colour, repeated warnings summed up, the status line.

The terminal shows every error, but only the first warnings of a kind; the later ones are
summed up in one line at most every :data:`WARNINGS_SUMMARY_EVERY` s (each is still in the
recording and on ``<prefix>/monitor/alarm``). A 10-minute bench printed 500 identical-looking
lines.
"""

from __future__ import annotations

import collections
import logging
import os
import sys
import time

from monitor.recording.alarms import Alarm

log = logging.getLogger("monitor")
ANSI = {"red": "\033[31m", "yellow": "\033[33m", "reset": "\033[0m"}
WARNINGS_PRINTED = 5
WARNINGS_SUMMARY_EVERY = 30.0  # [s]


def terminal_colours(stream=None) -> dict[str, str]:
    """ANSI colours for a terminal, empty strings for a pipe or a file.

    Colours if ``stream`` (stdout by default) is a terminal and ``NO_COLOR`` is not set, or if
    ``FORCE_COLOR`` is set; a log file then gets plain text.
    """
    stream = sys.stdout if stream is None else stream
    if os.environ.get("FORCE_COLOR"):
        return dict(ANSI)
    tty = hasattr(stream, "isatty") and stream.isatty()
    return dict(ANSI) if tty and not os.environ.get("NO_COLOR") else dict.fromkeys(ANSI, "")


class Terminal:
    """What the monitor prints, for a terminal (colours, a status line) or a log file.

    Args:
        status_line: Rewrite one status line in place (a terminal); else log it.
    """

    def __init__(self, status_line: bool) -> None:
        self.status_line = status_line
        self.colours = terminal_colours()
        self._cr = "\r" if self.colours["reset"] else ""  # over the status line, on a terminal
        self._last_status = 0.0
        self._warnings_printed: collections.Counter[str] = collections.Counter()
        self._warnings_held: collections.Counter[str] = collections.Counter()
        self._last_summary = time.monotonic()

    def alarm(self, alarm: Alarm) -> None:
        """An alarm's line (red, warnings yellow), unless it is a warning summed up later."""
        colours = self.colours
        color = colours["yellow"] if alarm.severity == "warning" else colours["red"]
        warning = alarm.severity == "warning"
        if warning and self._warnings_printed[alarm.kind] >= WARNINGS_PRINTED:
            self._warnings_held[alarm.kind] += 1
            return
        self._warnings_printed[alarm.kind] += warning
        line = f"{alarm.severity.upper()} {alarm.kind}: {alarm.message}"
        if warning and self._warnings_printed[alarm.kind] == WARNINGS_PRINTED:
            line += f" (later ones: a count every {WARNINGS_SUMMARY_EVERY:.0f} s)"
        print(f"{self._cr}{color}{line}{colours['reset']}", flush=True)

    def print_held_warnings(self, force: bool = False) -> None:
        """One line for the warnings not printed since the last such line (at most every 30 s)."""
        now = time.monotonic()
        recent = now - self._last_summary < WARNINGS_SUMMARY_EVERY
        if not self._warnings_held or (recent and not force):
            return
        self._last_summary = now
        counts = ", ".join(f"{n} {kind}" for kind, n in sorted(self._warnings_held.items()))
        self._warnings_held.clear()
        c = self.colours
        print(
            f"{self._cr}{c['yellow']}WARNING more since: {counts} (in the recording){c['reset']}",
            flush=True,
        )

    def print_status(self, tick: int, status: str, worst_joint, worst_fraction: float) -> None:
        """The live status line (at most twice a second)."""
        now = time.monotonic()
        if now - self._last_status < 0.5:
            return
        self._last_status = now
        line = (
            f"tick {tick:6d}  {status:8s}  worst joint {worst_joint} "
            f"at {100 * worst_fraction:5.1f} % of its bound"
        )
        if self.status_line:
            print(f"\r{line}", end="", flush=True)
        else:
            log.info(line)
