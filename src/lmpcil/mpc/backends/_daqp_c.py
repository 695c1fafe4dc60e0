"""DAQP's C entry point ``daqp_quadprog`` called once per batch element through ``ctypes``,
without the Python wrapper's per-call arrays, dictionaries and argument checks.

The C structures (``DAQPProblem``, ``DAQPResult``, ``DAQPSettings``) are those of DAQP 0.11.0
(``include/types.h``, ``include/api.h``; ``c_float`` is ``double``, integers are 32-bit). They
are used only where

- the machine is little-endian with 64-bit pointers (x86-64, aarch64),
- the installed ``daqp`` is a version whose layout was checked (``VERIFIED_VERSIONS``),
- its shared library exports ``daqp_quadprog`` and ``daqp_default_settings``, and
- ``daqp_default_settings`` fills this module's ``DAQPSettings`` with DAQP's documented
  defaults, field by field (a check of the layout on the machine itself),

and every option the backend was given is a settings field. Anywhere else :func:`load` returns
None and :class:`lmpcil.mpc.backends.solvers.DAQPBackend` calls ``daqp.solve`` per element, as
before. Both give the same numbers bit for bit (``tests/mpc/test_daqp_direct.py``): the same C
function runs on the same arrays.
"""

from __future__ import annotations

import ctypes
import sys
from functools import cache
from importlib import metadata

import numpy as np

#: daqp releases whose C structures were checked against this module's.
VERIFIED_VERSIONS = frozenset({"0.11.0"})

#: Whether the direct call may be used at all (tests switch it off to compare the two paths).
enabled = True

_D, _I = ctypes.c_double, ctypes.c_int
_DOUBLES_A = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol")
_DOUBLES_B = ("fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt", "abs_subopt")
_DOUBLES_C = ("sing_tol", "refactor_tol", "time_limit", "w_soft")
_SETTINGS_FIELDS = (
    [(k, _D) for k in _DOUBLES_A]
    + [("cycle_tol", _I), ("iter_limit", _I)]
    + [(k, _D) for k in _DOUBLES_B + _DOUBLES_C]
    + [("eq_reduction", _I), ("presolve", _I)]
)
_SETTINGS_NAMES = frozenset(k for k, _ in _SETTINGS_FIELDS)


class DAQPSettings(ctypes.Structure):
    """DAQP 0.11.0's ``DAQPSettings`` (136 bytes on x86-64 and aarch64)."""

    _fields_ = _SETTINGS_FIELDS


#: DAQP 0.11.0's defaults (``daqp_default_settings``), the layout check.
_DEFAULTS = {
    "primal_tol": 1e-6, "dual_tol": 1e-12, "zero_tol": 1e-11, "pivot_tol": 1e-8,
    "progress_tol": 1e-14, "cycle_tol": 10, "iter_limit": 10000, "fval_bound": 1e30,
    "eps_prox": -1e-6, "eta_prox": -1.0, "rho_soft": 1e-6, "rel_subopt": 0.0,
    "abs_subopt": 0.0, "sing_tol": 3.7e-11, "refactor_tol": 1e-9, "time_limit": 0.0,
    "w_soft": 0.0, "eq_reduction": 0, "presolve": 1,
}  # fmt: skip

# ``DAQPProblem`` (80 bytes): int n, m, ms (+ 4 bytes of padding), then the pointers H, f, A,
# bupper, blower, sense, break_points, then int nh, problem_type. ``DAQPResult`` (64 bytes):
# the pointers x, lam, then double fval, soft_slack, int exitflag, iter, nodes (+ 4), double
# solve_time, setup_time.


class DirectDAQP:
    """``daqp_quadprog`` on a batch of dense QPs ``lo <= C v <= hi`` (no simple bounds)."""

    def __init__(self, quadprog, settings: DAQPSettings):
        self._quadprog = quadprog
        self._settings = settings
        self._settings_ptr = ctypes.addressof(settings)

    def solve(self, H, g, C, hi, lo):
        """``(x, lam, exitflag, iterations)`` of each element; ``H, g, C, hi, lo`` C-contiguous
        float64 ``(B, n, n)``, ``(B, n)``, ``(B, m, n)``, ``(B, m)``, ``(B, m)`` with DAQP's
        ``+-1e30`` for no bound. ``x`` and ``lam`` are zero where the exit flag is not positive
        (DAQP leaves them unwritten or partial there)."""
        batch, n = g.shape
        m = hi.shape[1]
        xs, lam = np.zeros((batch, n)), np.zeros((batch, m))
        sense = np.zeros(max(m, 1), dtype=np.int32)  # read only by DAQP (copied)
        # the structures as rows of 64-bit words: the pointer fields of element b are the
        # arrays' addresses plus b times the element's size in bytes
        qp, res = np.zeros((batch, 10), np.uint64), np.zeros((batch, 8), np.uint64)
        qp[:, 0] = n | (m << 32)  # n, m; ms = 0, nh = 0, problem_type = 0 (a QP)
        b = np.arange(batch, dtype=np.uint64)[:, None]
        if m:
            arrays, sizes = (H, g, C, hi, lo), (n * n, n, m * n, m, m)
            res[:, 1] = _address(lam) + b[:, 0] * np.uint64(8 * m)
        else:  # no rows: no A, bounds or sense
            arrays, sizes = (H, g), (n * n, n)
        base = np.array([_address(a) for a in arrays], dtype=np.uint64)
        qp[:, 2 : 2 + len(arrays)] = base + b * np.array(sizes, dtype=np.uint64) * np.uint64(8)
        if m:
            qp[:, 7] = _address(sense)
        res[:, 0] = _address(xs) + b[:, 0] * np.uint64(8 * n)
        call, settings = self._quadprog, self._settings_ptr
        p_res, p_qp = _address(res), _address(qp)
        for k in range(batch):
            call(p_res + 64 * k, p_qp + 80 * k, settings)
        words = res.view(np.int32)  # exitflag at byte 32, iter at byte 36
        flags, iters = words[:, 8].astype(int), words[:, 9].astype(int)
        bad = flags <= 0
        if bad.any():
            xs[bad], lam[bad] = 0.0, 0.0
        return xs, lam, flags, iters


def _address(a: np.ndarray) -> int:
    """The address of an array's first byte."""
    return a.__array_interface__["data"][0]


@cache
def _library():
    """``(daqp_quadprog, daqp_default_settings)`` of the installed DAQP where it is a verified
    release whose library exports them and whose defaults read back as documented through
    this module's ``DAQPSettings``, else None (decided once per process)."""
    if sys.byteorder != "little" or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None  # the structures are written as little-endian 64-bit words
    try:
        import daqp

        if metadata.version("daqp") not in VERIFIED_VERSIONS:
            return None
        lib = ctypes.CDLL(daqp.__file__)
        quadprog, defaults = lib.daqp_quadprog, lib.daqp_default_settings
    except (ImportError, OSError, AttributeError, metadata.PackageNotFoundError):
        return None
    defaults.argtypes, defaults.restype = [ctypes.c_void_p], None
    quadprog.argtypes, quadprog.restype = [ctypes.c_void_p] * 3, None
    settings = DAQPSettings()
    defaults(ctypes.addressof(settings))
    if any(getattr(settings, k) != v for k, v in _DEFAULTS.items()):
        return None  # another layout than this module's
    return quadprog, defaults


def load(options: dict) -> DirectDAQP | None:
    """The direct call for a backend with these ``daqp.solve`` options, or None where it does
    not apply (see the module's docstring)."""
    functions = _library() if enabled else None
    if functions is None or not set(options) <= _SETTINGS_NAMES:
        return None  # or primal_start, dual_start, ...: the wrapper's own arguments
    quadprog, defaults = functions
    settings = DAQPSettings()
    defaults(ctypes.addressof(settings))
    try:
        for k, v in options.items():
            setattr(settings, k, v)
            if getattr(settings, k) != v or isinstance(v, bool):
                return None  # wrapped or cast by ctypes: the wrapper decides on such a value
    except (TypeError, ValueError):
        return None  # the wrapper raises its own error for such a value
    return DirectDAQP(quadprog, settings)
