"""Columnar decoding of a batch of one stream's payloads, for the monitor.

The monitor receives 2,000 binary payloads a second (STATE, COMMAND, TELEMETRY, REFERENCE at
500 Hz). Decoding each into a message object cost about half of its CPU. Here a whole batch
of one stream is viewed as a NumPy structured array (the wire layout, ``docs/wire.md``) and
checked with vectorised versions of :mod:`sas_base.wire`'s checks.

A payload is accepted here exactly when the wire decoder accepts it. A row that fails a
vectorised check goes through the wire decoder itself: either it rejects the payload (and
its reason is returned), or, at a rounding boundary of the rotation check, it accepts it,
and so is the row.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sas_base import wire
from sas_base.messages import ROTATION_TOLERANCE
from sas_base.wire import MessageType

_HEADER_FIELDS = [
    ("magic", "<u2"),
    ("version", "u1"),
    ("type", "u1"),
    ("tick", "<u8"),
    ("t", "<f8"),
]
_BODY_FIELDS = {
    MessageType.STATE: [("status", "<u4"), ("epoch", "<u8"), ("v", "<f8", (18,))],
    MessageType.COMMAND: [("flags", "<u4"), ("epoch", "<u8"), ("v", "<f8", (18,))],
    MessageType.REFERENCE: [("flags", "<u4"), ("v", "<f8", (24,))],
    MessageType.TELEMETRY: [
        ("sd", "<u4"),
        ("sas", "<u4"),
        ("lp", "<u4"),
        ("case", "<u4"),
        ("iterations", "<u4"),
        ("compute_ns", "<u8"),
        ("v", "<f8", (wire.TELEMETRY_VALUES,)),
    ],
}
DTYPES = {kind: np.dtype(_HEADER_FIELDS + fields) for kind, fields in _BODY_FIELDS.items()}
_DECODERS: dict[MessageType, Callable[[bytes], object]] = {
    MessageType.STATE: wire.decode_state,
    MessageType.COMMAND: wire.decode_command,
    MessageType.REFERENCE: wire.decode_reference,
    MessageType.TELEMETRY: wire.decode_telemetry,
}
STATUS_CODES = len(wire.RobotStatus)


@dataclass(frozen=True)
class Batch:
    """The accepted rows of a batch, in arrival order, and the reasons of the rejected ones.

    Attributes:
        rows: Structured array of :data:`DTYPES` [kind], (n,).
        rejected: One reason per rejected payload (the wire decoder's words).
    """

    rows: np.ndarray
    rejected: list[str]


def _rotation_ok(rotations: np.ndarray) -> np.ndarray:
    """Per row-major 3 x 3 rotation (n, 9): R Rᵀ = I to the tolerance (NaN fails)."""
    r = rotations.reshape(-1, 3, 3)
    error = np.abs(r @ r.transpose(0, 2, 1) - np.eye(3)).reshape(-1, 9)
    # a hair stricter than the decoder's: a row at its boundary is left to the decoder
    return (error <= ROTATION_TOLERANCE * (1.0 - 1e-9)).all(axis=1)


def _vector_ok(kind: MessageType, rows: np.ndarray) -> np.ndarray:
    """The wire decoder's checks on every row at once (at least as strict as it is)."""
    ok = (
        (rows["magic"] == wire.MAGIC)
        & np.isin(rows["version"], wire.ACCEPTED_VERSIONS[kind])
        & (rows["type"] == int(kind))
        & (rows["tick"] <= wire.MAX_TICK)
        & np.isfinite(rows["t"])
        & np.isfinite(rows["v"]).all(axis=1)
    )
    if kind is MessageType.STATE:
        ok &= rows["status"] < STATUS_CODES
    elif kind is MessageType.TELEMETRY:
        ok &= (
            (rows["sas"] < len(wire.SAS_STATUS_CODES))
            & (rows["lp"] < len(wire.LP_STATUS_CODES))
            & (rows["case"] < len(wire.LP_CASE_CODES))
            # the path clock: 0 < ṡ <= 1 and 0 <= s <= t (the decoder allows s up to t + 1e-9)
            & (rows["v"][:, 27] > 0.0)
            & (rows["v"][:, 27] <= 1.0)
            & (rows["v"][:, 26] >= 0.0)
            & (rows["v"][:, 26] <= rows["t"])
        )
    elif kind is MessageType.REFERENCE:
        ok &= _rotation_ok(rows["v"][:, 9:18])
    return ok


def decode_batch(kind: MessageType, payloads: Sequence[bytes]) -> Batch:
    """Decode ``payloads`` of one stream ``kind`` at once; see the module docstring."""
    dtype = DTYPES[kind]
    decoder = _DECODERS[kind]
    rejected: list[str] = []
    sized = []
    for payload in payloads:
        if len(payload) == dtype.itemsize:
            sized.append(payload)
        else:  # the decoder names the size it expected
            rejected.append(_reason(decoder(payload)))
    rows = np.frombuffer(b"".join(sized), dtype=dtype)
    ok = _vector_ok(kind, rows)
    if not ok.all():
        for i in np.flatnonzero(~ok):
            decoded = decoder(sized[int(i)])
            if isinstance(decoded, wire.Rejection):
                rejected.append(decoded.reason)
            else:
                ok[i] = True
        rows = rows[ok]
    return Batch(rows, rejected)


def _reason(decoded: object) -> str:
    if not isinstance(decoded, wire.Rejection):  # pragma: no cover - a size the wire accepts
        raise RuntimeError("columns: a payload of a size the wire accepts was not decoded here")
    return decoded.reason
