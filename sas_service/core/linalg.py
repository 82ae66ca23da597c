"""Small dense linear algebra for the 2 ms cycle, compiled with numba.

NumPy pays 1-10 µs of Python overhead per call on 3-vectors and 6 x 6 matrices (20-30 µs for
``linalg.inv``), more than the arithmetic; these kernels do the same work in plain loops,
called from the other compiled kernels of the SAS (EBE, NFS, OS). The RPY maps T(Φ) and Ṫ of
eqs. (12)-(14) are here too: :mod:`sas_base.rotations` has the NumPy versions, which the tests
check these against.

Kernels called from Python go through :func:`kernel`: each has one explicit signature, with
arrays of any layout and read-only (a C, Fortran or strided, writable or not, array converts
to it), so that a call can never trigger a compilation inside a cycle: an argument that does
not convert is a TypeError. They are compiled, or loaded from numba's disk cache, on first
use or by :func:`compile_kernels`, which the SAS cycle's constructor calls.

Numba keys each cached kernel on its own file only: a kernel that calls another module's
compiled functions (the front kernel calls the look-ahead's, which calls the IK's) would keep
their old code after that module is edited. So before the first compilation of a process,
:func:`drop_stale_cache` compares one fingerprint of every ``sas_service`` source with the one
the cache was built from, and removes the cache when they differ.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, types

SINGULAR_LIMIT = 1e12  # an inverse with an entry beyond this counts as singular

# argument types of the kernels called from Python
F1 = types.Array(types.float64, 1, "A", readonly=True)  # a vector, any layout
F2 = types.Array(types.float64, 2, "A", readonly=True)  # a matrix, any layout
I1 = types.Array(types.intp, 1, "A", readonly=True)  # an index vector
F8 = types.float64
I8 = types.intp


class Kernel:
    """A numba kernel with one explicit signature, compiled on first use (not at import).

    Args:
        function: The Python function (numba-compatible), whose callees are ``njit`` ones.
        signature: Its argument types.
    """

    def __init__(self, function: Callable[..., Any], signature: tuple) -> None:
        self.py_func = function
        self.signature = signature
        self._dispatcher: Any = None
        self.__doc__ = function.__doc__
        self.__name__ = function.__name__

    def compile(self) -> Any:
        """Compile, or load from the disk cache, now; returns the dispatcher."""
        if self._dispatcher is None:
            drop_stale_cache()
            self._dispatcher = njit(self.signature, cache=True, nogil=True)(self.py_func)
        return self._dispatcher

    @property
    def signatures(self) -> list:
        """The compiled signatures (empty until compiled)."""
        return [] if self._dispatcher is None else list(self._dispatcher.signatures)

    def __call__(self, *args: Any) -> Any:
        """Run the kernel (compiling it first if needed)."""
        dispatcher = self._dispatcher or self.compile()
        return dispatcher(*args)


KERNELS: list[Kernel] = []


def kernel(*signature: Any) -> Callable[[Callable[..., Any]], Kernel]:
    """Decorator: a :class:`Kernel` with the argument types ``signature``, registered."""

    def wrap(function: Callable[..., Any]) -> Kernel:
        compiled = Kernel(function, signature)
        KERNELS.append(compiled)
        return compiled

    return wrap


_PACKAGE = Path(__file__).resolve().parents[1]  # sas_service/
_STAMP = "numba-sources.sha256"
_CHECKED: list[bool] = []  # once per process


def drop_stale_cache() -> bool:
    """Remove numba's cache of ``sas_service`` if its sources changed since; True if it did.

    The fingerprint is a SHA-256 of every ``.py`` file of the package (path and contents),
    kept beside the cache in each ``__pycache__`` folder that holds numba files. Checked once
    per process, before the first kernel compiles; a folder that cannot be written is left
    as it is (an installed, read-only package does not change).
    """
    if _CHECKED:
        return False
    _CHECKED.append(True)
    digest = hashlib.sha256()
    for source in sorted(_PACKAGE.rglob("*.py")):
        digest.update(str(source.relative_to(_PACKAGE)).encode())
        digest.update(source.read_bytes())
    fingerprint = digest.hexdigest()
    dropped = False
    for cache in sorted(_PACKAGE.rglob("__pycache__")):
        stamp = cache / _STAMP
        try:
            if stamp.is_file() and stamp.read_text() == fingerprint:
                continue
            for stale in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
                stale.unlink(missing_ok=True)
                dropped = True
            stamp.write_text(fingerprint)
        except OSError:
            continue
    return dropped


def compile_kernels() -> float:
    """Compile (or load from the cache) every registered kernel; the time it took [s]."""
    start = time.monotonic()
    for each in KERNELS:
        each.compile()
    return time.monotonic() - start


@njit(cache=True, nogil=True)
def invert(matrix: np.ndarray) -> tuple[bool, np.ndarray]:  # pragma: no cover - compiled
    """Gauss-Jordan inverse with partial pivoting of a square ``matrix``.

    Returns:
        (ok, inverse): ``ok`` is False when the matrix is singular to working precision (a
        zero pivot, or an inverse with an entry beyond :data:`SINGULAR_LIMIT`, or NaN).
    """
    n = matrix.shape[0]
    work = matrix.copy()
    inverse = np.eye(n)
    for col in range(n):
        pivot_row = col
        best = abs(work[col, col])
        for r in range(col + 1, n):
            value = abs(work[r, col])
            if value > best:
                best, pivot_row = value, r
        if not best > 0.0:  # also NaN
            return False, inverse
        if pivot_row != col:
            for k in range(n):
                work[col, k], work[pivot_row, k] = work[pivot_row, k], work[col, k]
                inverse[col, k], inverse[pivot_row, k] = inverse[pivot_row, k], inverse[col, k]
        scale = 1.0 / work[col, col]
        for k in range(n):
            work[col, k] *= scale
            inverse[col, k] *= scale
        for r in range(n):
            if r != col:
                factor = work[r, col]
                if factor != 0.0:
                    for k in range(n):
                        work[r, k] -= factor * work[col, k]
                        inverse[r, k] -= factor * inverse[col, k]
    for r in range(n):
        for k in range(n):
            if not abs(inverse[r, k]) < SINGULAR_LIMIT:
                return False, inverse
    return True, inverse


@njit(cache=True, nogil=True)
def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``a @ b`` for 2-D arrays."""
    rows, inner = a.shape
    cols = b.shape[1]
    out = np.zeros((rows, cols))
    for i in range(rows):
        for k in range(inner):
            aik = a[i, k]
            for j in range(cols):
                out[i, j] += aik * b[k, j]
    return out


@njit(cache=True, nogil=True)
def matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``a @ x`` for a 2-D ``a`` and a 1-D ``x``."""
    rows, cols = a.shape
    out = np.zeros(rows)
    for i in range(rows):
        total = 0.0
        for j in range(cols):
            total += a[i, j] * x[j]
        out[i] = total
    return out


@njit(cache=True, nogil=True)
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Cross product of two 3-vectors."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@njit(cache=True, nogil=True)
def rate_matrix(phi: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """T(Φ) of eq. (12) (:func:`sas_base.rotations.rpy_rate_matrix`)."""
    ca, sa, cb, sb = math.cos(phi[0]), math.sin(phi[0]), math.cos(phi[1]), math.sin(phi[1])
    out = np.zeros((3, 3))
    out[0, 0], out[0, 2] = 1.0, sb
    out[1, 1], out[1, 2] = ca, -sa * cb
    out[2, 1], out[2, 2] = sa, ca * cb
    return out


@njit(cache=True, nogil=True)
def rate_matrix_dot(phi: np.ndarray, phi_dot: np.ndarray) -> np.ndarray:  # pragma: no cover
    """Ṫ along Φ̇ (:func:`sas_base.rotations.rpy_rate_matrix_dot`)."""
    ca, sa, cb, sb = math.cos(phi[0]), math.sin(phi[0]), math.cos(phi[1]), math.sin(phi[1])
    da, db = phi_dot[0], phi_dot[1]
    out = np.zeros((3, 3))
    out[0, 2] = cb * db
    out[1, 1], out[1, 2] = -sa * da, -ca * cb * da + sa * sb * db
    out[2, 1], out[2, 2] = ca * da, -sa * cb * da - ca * sb * db
    return out


@njit(cache=True, nogil=True)
def rpy_matrix(phi0: float, phi1: float, phi2: float) -> np.ndarray:  # pragma: no cover
    """Rx(α) Ry(β) Rz(γ) (:func:`sas_base.rotations.rpy_to_matrix`)."""
    ca, cb, cg = math.cos(phi0), math.cos(phi1), math.cos(phi2)
    sa, sb, sg = math.sin(phi0), math.sin(phi1), math.sin(phi2)
    return rpy_from_sines(ca, cb, cg, sa, sb, sg)


@njit(cache=True, nogil=True)
def rpy_from_sines(ca, cb, cg, sa, sb, sg):  # pragma: no cover - compiled
    """Rx(α) Ry(β) Rz(γ) from the cosines and sines of α, β, γ."""
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = cb * cg, -cb * sg, sb
    out[1, 0] = ca * sg + sa * sb * cg
    out[1, 1] = ca * cg - sa * sb * sg
    out[1, 2] = -sa * cb
    out[2, 0] = sa * sg - ca * sb * cg
    out[2, 1] = sa * cg + ca * sb * sg
    out[2, 2] = ca * cb
    return out


_invert_entry = kernel(F2)(invert.py_func)


def inverse_or_raise(matrix: np.ndarray) -> np.ndarray:
    """The inverse of a square float matrix; :class:`numpy.linalg.LinAlgError` if singular."""
    ok, inverse = _invert_entry(np.asarray(matrix, dtype=np.float64))
    if not ok:
        raise np.linalg.LinAlgError(f"singular {matrix.shape[0]}x{matrix.shape[0]} matrix")
    return inverse
