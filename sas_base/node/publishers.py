"""The publishers every node shares: rate-limited alarms, bundles for the observers."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from sas_base import wire


class AlarmPublisher:
    """A node's alarms on ``<prefix>/alarm/<node>``: logged, counted, rate-limited per kind.

    The first ``burst`` alarms of a kind go out at once; after that at most one per
    ``interval`` seconds per kind, carrying ``"suppressed"``: how many of that kind were
    counted but not sent since the last one. A flood of bad payloads therefore costs the bus a
    few messages a second, and :attr:`counts` still says how many there were.

    Args:
        session: Zenoh session.
        key: The alarm key of the node.
        node_name: Put in every alarm's ``node`` field.
        logger: Where each sent alarm is logged (warning).
        burst: Alarms of a kind sent before rate limiting starts.
        interval: Minimum time between two alarms of a kind after the burst [s].
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        node_name: str,
        logger: logging.Logger,
        burst: int = 20,
        interval: float = 1.0,
    ) -> None:
        self._pub = session.declare_publisher(key)
        self._node, self._log, self._burst, self._interval = node_name, logger, burst, interval
        self.counts: dict[str, int] = {}  # every alarm raised, per kind (sent or not)
        self._suppressed: dict[str, int] = {}
        self._last_sent: dict[str, float] = {}
        self._lock = threading.Lock()

    def __call__(self, kind: str, message: str, tick: int = -1, **extra: Any) -> None:
        """Raise an alarm of ``kind`` at ``tick`` (sent now, or counted and summarised later)."""
        now = time.monotonic()
        with self._lock:
            count = self.counts[kind] = self.counts.get(kind, 0) + 1
            if count > self._burst and now - self._last_sent.get(kind, 0.0) < self._interval:
                self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
                return
            suppressed = self._suppressed.pop(kind, 0)
            self._last_sent[kind] = now
        if suppressed:
            extra["suppressed"] = suppressed
        self._log.warning(
            "ALARM %s: %s%s", kind, message, f" (+{suppressed} not sent)" * bool(suppressed)
        )
        body = {"node": self._node, "kind": kind, "tick": tick, "message": message, **extra}
        self._pub.put(wire.encode_json(body))

    def restart_counts(self) -> None:
        """Count from zero again (a new motion); alarms held back are dropped with them."""
        with self._lock:
            self.counts.clear()
            self._suppressed.clear()
            self._last_sent.clear()

    def undeclare(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()


class BundlePublisher:
    """Per-tick payloads sent a bundle at a time (:func:`wire.split_bundle`) on one key.

    For the observers (monitor, launcher): one sample every :data:`wire.BUNDLE_MAX_AGE` s
    instead of one a tick costs the sender, the router and every observer a few tens of
    samples fewer a second per stream. Bulk traffic: data priority, dropped under congestion,
    so it never holds up the control path. The caller adds payloads and calls :meth:`poll`
    now and then (both are cheap); :meth:`flush` sends at once (a status change, the end).

    Args:
        session: Zenoh session.
        key: The bundle's key.
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._pub = session.declare_publisher(
            key, priority=zenoh.Priority.DATA, congestion_control=zenoh.CongestionControl.DROP
        )
        self._parts: list[bytes] = []
        self._first_ns = 0
        self._lock = threading.Lock()  # the SAS adds from its compute thread and a callback

    def add(self, payload: bytes) -> None:
        """Add one payload; the bundle goes out when it is full or its first one is old."""
        with self._lock:
            if not self._parts:
                self._first_ns = time.perf_counter_ns()
            self._parts.append(payload)
            full = len(self._parts) >= wire.BUNDLE_MAX_PARTS
        if full:
            self.flush()
        else:
            self.poll()

    def poll(self) -> None:
        """Send the bundle if its first payload waited :data:`wire.BUNDLE_MAX_AGE` s."""
        if self._parts and time.perf_counter_ns() - self._first_ns >= _BUNDLE_AGE_NS:
            self.flush()

    def flush(self) -> None:
        """Send what is held, if anything."""
        with self._lock:
            parts, self._parts = self._parts, []
        if parts:
            self._pub.put(b"".join(parts))

    def undeclare(self) -> None:
        """Send what is held, then undeclare the publisher."""
        self.flush()
        self._pub.undeclare()


_BUNDLE_AGE_NS = int(wire.BUNDLE_MAX_AGE * 1e9)
