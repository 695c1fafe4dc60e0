"""DAQP's C entry point ``daqp_quadprog`` called once per batch element through ``ctypes``,
without the Python wrapper's per-call arrays, dictionaries and argument checks.

The C structures (``DAQPProblem``, ``DAQPResult``, ``DAQPSettings``) are those of DAQP 0.11.0
(``include/types.h``, ``include/api.h``; ``c_float`` is ``double``, integers are 32-bit). They
are used only where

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

#: ``DAQPProblem``: n, m, ms, H, f, A, bupper, blower, sense, break_points, nh, problem_type.
_PROBLEM = np.dtype(
    {
        "names": ["n", "m", "ms", "H", "f", "A", "bu", "bl", "sense", "bp", "nh", "type"],
        "formats": ["i4", "i4", "i4"] + ["u8"] * 7 + ["i4", "i4"],
        "offsets": [0, 4, 8, 16, 24, 32, 40, 48, 56, 64, 72, 76],
        "itemsize": 80,
    }
)
#: ``DAQPResult``: x, lam, fval, soft_slack, exitflag, iter, nodes, solve_time, setup_time.
_RESULT = np.dtype(
    {
        "names": ["x", "lam", "fval", "soft", "exitflag", "iter", "nodes", "t_solve", "t_setup"],
        "formats": ["u8", "u8", "f8", "f8", "i4", "i4", "i4", "f8", "f8"],
        "offsets": [0, 8, 16, 24, 32, 36, 40, 48, 56],
        "itemsize": 64,
    }
)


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
        qp, res = np.zeros(batch, _PROBLEM), np.zeros(batch, _RESULT)
        b = np.arange(batch, dtype=np.uint64)
        qp["n"], qp["m"] = n, m
        qp["H"] = H.ctypes.data + b * np.uint64(8 * n * n)
        qp["f"] = g.ctypes.data + b * np.uint64(8 * n)
        if m:
            qp["A"] = C.ctypes.data + b * np.uint64(8 * m * n)
            qp["bu"] = hi.ctypes.data + b * np.uint64(8 * m)
            qp["bl"] = lo.ctypes.data + b * np.uint64(8 * m)
            qp["sense"] = sense.ctypes.data
            res["lam"] = lam.ctypes.data + b * np.uint64(8 * m)
        res["x"] = xs.ctypes.data + b * np.uint64(8 * n)
        call, settings = self._quadprog, self._settings_ptr
        p_res, p_qp = res.ctypes.data, qp.ctypes.data
        for k in range(batch):
            call(p_res + 64 * k, p_qp + 80 * k, settings)
        flags, iters = res["exitflag"].astype(int), res["iter"].astype(int)
        bad = flags <= 0
        if bad.any():
            xs[bad], lam[bad] = 0.0, 0.0
        return xs, lam, flags, iters


def load(options: dict) -> DirectDAQP | None:
    """The direct call for a backend with these ``daqp.solve`` options, or None where it does
    not apply (see the module's docstring)."""
    if not enabled:
        return None
    try:
        import daqp

        if metadata.version("daqp") not in VERIFIED_VERSIONS:
            return None
        lib = ctypes.CDLL(daqp.__file__)
        quadprog, defaults = lib.daqp_quadprog, lib.daqp_default_settings
    except (ImportError, OSError, AttributeError, metadata.PackageNotFoundError):
        return None
    names = {k for k, _ in _SETTINGS_FIELDS}
    if not set(options) <= names:
        return None  # primal_start, dual_start, ...: the wrapper's own arguments
    defaults.argtypes, defaults.restype = [ctypes.c_void_p], None
    quadprog.argtypes, quadprog.restype = [ctypes.c_void_p] * 3, None
    settings = DAQPSettings()
    defaults(ctypes.addressof(settings))
    if any(getattr(settings, k) != v for k, v in _DEFAULTS.items()):
        return None  # another layout than this module's
    try:
        for k, v in options.items():
            setattr(settings, k, v)
    except (TypeError, ValueError):
        return None  # the wrapper raises its own error for such a value
    return DirectDAQP(quadprog, settings)
