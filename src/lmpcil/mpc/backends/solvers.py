"""Forward QP solvers: OSQP (persistent, warm-started) and any solver of ``qpsolvers``.

A backend takes the batched dense QP of :mod:`lmpcil.mpc.qp` as numpy arrays and returns a
:class:`RawSolution` (primal, duals in OSQP's sign convention, status, iterations,
infeasibility certificates); :func:`lmpcil.mpc.qp.solve_batch` then polishes and certifies it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import SolverError, UnknownOptionError
from .base import QPBackend, RawSolution


class OSQPBackend:
    """OSQP with one persistent solver per batch slot: ``update()`` + warm start, no re-setup.

    The dense pattern of ``H`` (upper triangle) and ``C`` is fixed at setup, so every later
    call only copies values (``Px``, ``Ax``, ``q``, ``l``, ``u``) and OSQP warm-starts from the
    slot's previous primal-dual solution, which in a closed-loop rollout is the previous
    time step of the same trajectory.

    The tolerances are loose (``1e-5``) on purpose: the answer only has to identify the
    active set, which :func:`polish` then makes exact and certifies. Measured on this machine
    (batch 128, N = 20, cold start): 173 ms at ``eps = 1e-5`` vs 209 ms at ``1e-7``, all 128
    elements certified either way; at N = 40, 1.2 s vs 4.5 s.
    """

    name = "osqp"

    def __init__(
        self,
        eps_abs: float = 1e-5,
        eps_rel: float = 1e-5,
        max_iter: int = 20000,
        persistent: bool = True,
        **settings,
    ):
        self.persistent = persistent
        self.settings = {
            "verbose": False,
            "polishing": False,
            "warm_starting": True,
            **settings,
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "max_iter": max_iter,
        }
        self._solvers: dict[int, Any] = {}
        self._shape: tuple[int, int] | None = None

    def reset(self) -> None:
        """Forget the warm starts (the solver objects and their factorizations are kept)."""
        for solver in self._solvers.values():
            solver.warm_start(x=np.zeros(solver.n), y=np.zeros(solver.m))

    def _pattern(self, n: int, m: int):
        cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        p_ptr = np.concatenate(([0], np.cumsum(np.arange(1, n + 1))))
        a_rows = np.tile(np.arange(m), n)
        a_ptr = np.arange(0, m * n + 1, m)
        return rows, cols, p_ptr, a_rows, a_ptr

    def solver(self, index: int):
        """The persistent OSQP object of batch slot ``index`` (after a solve)."""
        return self._solvers[index]

    def solve(self, H, g, C, lower, upper) -> RawSolution:
        import osqp
        import scipy.sparse as sp

        batch, n = g.shape
        m = lower.shape[1]
        if self._shape != (n, m):
            self._solvers.clear()
            self._shape = (n, m)
            self._pat = self._pattern(n, m)
        rows, cols, p_ptr, a_rows, a_ptr = self._pat
        xs, ys = np.zeros((batch, n)), np.zeros((batch, m))
        status, iters, certs = [], np.zeros(batch, dtype=int), []
        for b in range(batch):
            px = np.ascontiguousarray(H[b][rows, cols])
            ax = np.ascontiguousarray(C[b].T.reshape(-1))
            solver = self._solvers.get(b) if self.persistent else None
            bad = np.nonzero(lower[b] > upper[b])[0]
            if bad.size:  # OSQP refuses such data with a bare exception: say which rows
                status.append("infeasible")
                certs.append(bad)
                continue
            try:
                if solver is None:
                    solver = osqp.OSQP(algebra="builtin")
                    solver.setup(
                        sp.csc_matrix((px, rows, p_ptr), shape=(n, n)),
                        g[b],
                        sp.csc_matrix((ax, a_rows, a_ptr), shape=(m, n)),
                        lower[b],
                        upper[b],
                        **self.settings,
                    )
                    self._solvers[b] = solver
                else:
                    solver.update(Px=px, Ax=ax, q=g[b], l=lower[b], u=upper[b])
            except Exception as exc:  # OSQP's own exceptions carry only an error code
                self._solvers.pop(b, None)
                raise SolverError(
                    f"OSQP refused the QP of batch element {b} ({type(exc).__name__}: {exc}); "
                    "check the problem data (finite, H positive semidefinite) or use "
                    "solver='daqp'"
                ) from exc
            res = solver.solve(raise_error=False)
            text = str(res.info.status).lower()
            iters[b] = res.info.iter
            if "primal infeasible" in text:
                status.append("infeasible")
                cert = np.asarray(res.prim_inf_cert)
                certs.append(np.nonzero(np.abs(cert) > 1e-6 * max(np.abs(cert).max(), 1e-300))[0])
            else:
                # An unfinished ADMM answer is still a good active-set guess for the polish.
                approx = text in ("solved inaccurate", "maximum iterations reached")
                status.append("solved" if text == "solved" else ("approximate" if approx else text))
                certs.append(np.zeros(0, dtype=int))
            if res.x is not None:
                xs[b], ys[b] = res.x, res.y
        solvers = [self._solvers.get(b) for b in range(batch)]
        if not self.persistent:
            self._solvers.clear()
        return RawSolution(xs, ys, status, iters, certs, solvers)


_SPARSE_SOLVERS = ("clarabel", "scs", "highs", "osqp", "piqp", "qpalm", "ecos")


class QpsolversBackend:
    """Any solver of the ``qpsolvers`` package (e.g. ``daqp``, ``proxqp``, ``clarabel``).

    Two-sided rows become ``G = [C; -C]``, ``h = [u; -l]`` (infinite bounds dropped); the dual
    of row ``i`` is ``z_upper_i - z_lower_i``. These solvers are set up anew on every call.
    """

    def __init__(self, solver: str, **options):
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise UnknownOptionError(
                f"qpsolvers backend {solver!r} is not installed; available: "
                f"{', '.join(qpsolvers.available_solvers)}"
            )
        self.name = solver
        self.options = options

    def reset(self) -> None:
        """Nothing is cached."""

    def solve(self, H, g, C, lower, upper) -> RawSolution:
        import qpsolvers
        import scipy.sparse as sp

        batch, n = g.shape
        m = lower.shape[1]
        xs, ys = np.zeros((batch, n)), np.zeros((batch, m))
        status, iters, certs = [], np.zeros(batch, dtype=int), []
        for b in range(batch):
            up_rows = np.nonzero(np.isfinite(upper[b]))[0]
            lo_rows = np.nonzero(np.isfinite(lower[b]))[0]
            G = np.vstack((C[b][up_rows], -C[b][lo_rows]))
            h = np.concatenate((upper[b][up_rows], -lower[b][lo_rows]))
            if self.name in _SPARSE_SOLVERS:
                problem = qpsolvers.Problem(sp.csc_matrix(H[b]), g[b], sp.csc_matrix(G), h)
            else:
                problem = qpsolvers.Problem(H[b], g[b], G, h)
            sol = qpsolvers.solve_problem(problem, solver=self.name, **self.options)
            if not sol.found or sol.x is None:
                status.append("infeasible")
                certs.append(np.zeros(0, dtype=int))
                continue
            xs[b] = sol.x
            z = np.zeros(m)
            if sol.z is not None:
                z[up_rows] += sol.z[: len(up_rows)]
                z[lo_rows] -= sol.z[len(up_rows) :]
            ys[b] = z
            status.append("solved")
            certs.append(np.zeros(0, dtype=int))
        return RawSolution(xs, ys, status, iters, certs)


#: DAQP's "no bound" magnitude (its ``DAQP_INF``).
_DAQP_INF = 1e30


class DAQPBackend:
    """DAQP (Arnstrom, Bemporad & Axehill 2022: a dual active-set method in C for small dense
    QPs) called directly with the two-sided rows ``l <= C v <= u``.

    The rows are passed once each (not doubled as ``[C; -C]`` as through qpsolvers), infinite
    bounds as DAQP's ``+-1e30``; the dual of row ``i`` is DAQP's ``lam_i`` (positive at the
    upper bound, negative at the lower, as the layer's ``y``). Exit flags: ``1``/``2``
    solved, ``-1`` infeasible, any other negative flag is reported as ``"daqp_exitflag_<f>"``.
    ``options`` go to ``daqp.solve`` (e.g. ``iter_limit``, ``primal_tol``).

    Where the installed DAQP's C structures are known (:mod:`lmpcil.mpc.backends._daqp_c`),
    its C function is called directly, element by element, on the batch's arrays: the same
    solver on the same numbers without the wrapper's per-call cost (0.4 ms of 1.2 ms at batch
    128, N 20, the paper's problem, on the 2-core reference machine).
    """

    name = "daqp"

    def __init__(self, **options):
        import daqp

        from . import _daqp_c

        self._solve = daqp.solve
        self.options = options
        self._direct = _daqp_c.load(options)

    def __getstate__(self) -> dict:
        # the direct call holds ctypes pointers of this process: rebuilt where unpickled
        return {k: v for k, v in self.__dict__.items() if k != "_direct"}

    def __setstate__(self, state: dict) -> None:
        from . import _daqp_c

        self.__dict__.update(state)
        self._direct = _daqp_c.load(self.options)

    def reset(self) -> None:
        """Nothing is cached."""

    def solve(self, H, g, C, lower, upper) -> RawSolution:
        batch, n = g.shape
        m = lower.shape[1]
        hi, lo = _daqp_bounds(upper), _daqp_bounds(lower)
        H, g, C = (np.ascontiguousarray(t, dtype=np.float64) for t in (H, g, C))
        empty = np.zeros(0, dtype=int)
        if self._direct is not None:
            xs, ys, flags, its = self._direct.solve(H, g, C, hi, lo)
            status = [_daqp_status(f) for f in flags.tolist()]
            return RawSolution(xs, ys, status, its, [empty] * batch)
        xs, ys = np.zeros((batch, n)), np.zeros((batch, m))
        status, iters, certs = [], np.zeros(batch, dtype=int), []
        sense = np.zeros(m, dtype=np.int32)
        for b in range(batch):
            x, _, flag, info = self._solve(H[b], g[b], C[b], hi[b], lo[b], sense, **self.options)
            iters[b] = int(info.get("iterations", 0))
            certs.append(empty)
            if flag > 0:
                xs[b], ys[b] = x, info["lam"]
            status.append(_daqp_status(int(flag)))
        return RawSolution(xs, ys, status, iters, certs)


def _daqp_bounds(a: np.ndarray) -> np.ndarray:
    """Bounds as DAQP takes them (C-contiguous float64): an infinity as ``+-DAQP_INF``, a NaN
    as 0 (``np.nan_to_num``'s rule; only where one is present: the paper's rows are finite)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if np.isfinite(a).all():
        return a
    return np.nan_to_num(a, posinf=_DAQP_INF, neginf=-_DAQP_INF)


def _daqp_status(flag: int) -> str:
    """The layer's status of a DAQP exit flag."""
    if flag > 0:
        return "solved"
    return "infeasible" if flag == -1 else f"daqp_exitflag_{flag}"


__all__ = [
    "DAQPBackend",
    "OSQPBackend",
    "QPBackend",
    "QpsolversBackend",
    "RawSolution",
]
