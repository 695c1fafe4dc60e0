"""The NLP-MPC layer: the QP layer's problem solved as a nonlinear program with CasADi.

Problem (the same as :mod:`lmpcil.mpc`, per batch element, no linearization)::

    min  sum_{k=1}^{N-1} [ W_d (d_k - dbar)^2 + W_th th_k^2 ]
         + W_N (d_N - dbar_N)^2 + sum_{k=0}^{N-1} W_dd u_k^2
    s.t. x_0 = current state,  x_{k+1} = F(x_k, u_k; stiffness_scale)    (k = 0..N-1)
         -w/2 + margin <= d_k <= w/2 - margin                          (k = 1..N)  "lane"
         |delta_k| <= delta_max                                         (k = 1..N)  "steer"
         |u_k| <= delta_rate_max                                        (k = 0..N-1) "rate"

``F`` is the RK4 step (``dt``) of :class:`~lmpcil.model.FrenetBicycle`, written a second time
with CasADi operations (:func:`casadi_dynamics`, mirrored line by line from
``FrenetBicycle._f``; the tests check both agree to round-off, and that the NLP's optimum equals
the converged QP-SQP's). The cost terms, their index ranges, the parameters (names
:data:`~lmpcil.mpc.PARAM_NAMES`) and the constraint rows are those of the QP layer; with
``MPCConfig(soft=True)`` the lane rows get the same L1 + quadratic slack penalty.

Transcription
-------------
Multiple shooting: the decision vector is ``w = (u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N)``
(then the slacks ``e_1..e_N`` in soft mode), ``7 N`` variables. ``x_0`` and the 8 parameters are
CasADi parameters ``p = (x_0, theta)`` entering the *expressions* of the constraints (never
their bounds), so every derivative with respect to them is kept (PEERS.md: Opti moves such
right-hand sides into ``lbg/ubg`` and ``du0/dx0`` comes out zero). Rows of ``g``: the ``6 N``
dynamics defects, then the upper lane rows ``d_k - half <= 0`` and the lower lane rows
``d_k + half >= 0`` (``half = w/2 - margin``). Steering and rate limits are simple bounds.

Solvers: IPOPT (``solver="ipopt"``, exact Hessian) or CasADi's ``sqpmethod`` with ``qrqp``
(``solver="sqpmethod"``, exact Hessian, active-set QPs: exact multipliers). Along a rollout the
previous solution (and its multipliers) shifted by one step is the initial guess;
:meth:`NLPMPC.reset` forgets it (the next call starts from the zero-input rollout, as
:class:`~lmpcil.mpc.QPMPC` does). The batch is solved by a Python loop.

Gradient (implicit function theorem on the NLP's KKT conditions)
----------------------------------------------------------------
CasADi's own ``nlpsol`` sensitivities read the active set off multiplier signs, which fails with
IPOPT's tiny inactive multipliers (PEERS.md, casadi #2545), so the backward pass is ours. At
the solution ``(w, lam_g, lam_x)``:

* the **active set** is: all dynamics rows (equalities), and each inequality row (lane row or
  variable bound) that :class:`~lmpcil.qp.ActiveSetRule` (``config.active_set``) classifies as
  active -- multiplier of the bound's sign with ``|lam_i| > dual_tol * max(1, max_j |lam_j|)``
  (over the inequality rows) **and** slack ``<= primal_tol * max(1, |bound_i|)``;
* with ``L = f + lam_g' g``, ``H = d2L/dw2``, ``A`` the Jacobian of the active rows and
  ``F = (dL/dw + lam_x, c_A) = 0``, the sensitivity is ``dz/dp = -K^{-1} dF/dp`` with the
  symmetric ``K = [[H, A'], [A, 0]]``. The backward pass solves ``K a = (grad_w, 0)`` (dense,
  torch LU, ``7 N`` unknowns plus the active rows; least squares if ``K`` is singular) and
  returns ``-a' dF/dp`` for ``x_0`` and all 8 parameters (autograd maps these to the learnable
  ones). All derivative matrices are CasADi
  functions built once.

**Polish** (both solvers, ``polish=True``): the thresholds only give a first guess. Newton's
method on ``F = 0`` with that active set brings IPOPT's interior-point answer (active rows met
only to about ``tol``, weakly active rows ambiguous) to round-off; then, as
:func:`lmpcil.qp.polish` does for the QP, a row whose multiplier has the wrong sign is dropped or
the most violated inactive row is added, and Newton is repeated, until the point is feasible
with multipliers of the right sign (at most ``active_set.polish_iters`` rounds; else the
solver's point is kept). The returned solution, its active set and the gradient are then exact
for the NLP to round-off (measured: 1e-9 relative to central differences). A solution is
reported ``"solved"`` when its KKT error (``info.kkt_error``: stationarity, feasibility,
complementarity) is at most ``accept_tol``.

CasADi is an optional dependency (extra ``nlp``): without it ``import lmpcil`` works and
constructing :class:`NLPMPC` raises :class:`MissingDependencyError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ._validate import DTYPE, check_option
from .errors import InfeasibleError, LmpcilError, SolverError
from .model import (
    DELTA,
    NU,
    NX,
    TH,
    D,
    FrenetBicycle,
    VehicleParams,
    bicycle_coefficients,
    check_batch_state,
)
from .mpc.layer import MPCInfo, MPCResult
from .problems.lane_keeping import PARAM_NAMES, MPCConfig, Parametrization

NLP_SOLVERS = ("ipopt", "sqpmethod")
NP = NX + len(PARAM_NAMES)  # CasADi parameter vector p = (x0, theta in PARAM_NAMES order)
_INFEASIBLE = ("Infeasible_Problem_Detected", "Restoration_Failed", "Infeasible_Problem",
               "QP infeasible")


class MissingDependencyError(LmpcilError, ImportError):
    """An optional dependency is not installed (the message names the extra)."""


def import_casadi() -> Any:
    """Import CasADi, or raise :class:`MissingDependencyError` naming the ``nlp`` extra."""
    try:
        import casadi
    except ImportError as exc:
        raise MissingDependencyError(
            "the NLP-MPC layer needs CasADi, which is not installed: install the 'nlp' extra: "
            "pip install lmpcil[nlp]"
        ) from exc
    return casadi


# ------------------------------------------------------------------------------ the model
def casadi_curvature(ca: Any, track, s):
    """``kappa(s)`` of a :class:`~lmpcil.track.Track` as a CasADi expression (periodic).

    Mirrors :meth:`Track.curvature`: ``s mod L`` then, on the segment ``i`` with
    ``s0_i <= s < s0_{i+1}``, ``kappa = kappa_start_i + slope_i (s - s0_i)``. The segment is
    selected by indicator products (their derivative is zero), so the first derivative is the
    segment's slope and the second derivative is zero, as in the torch version.
    """
    length = float(track.length)
    knots = np.asarray(track.knots, dtype=np.float64)
    sm = s - length * ca.floor(s / length)
    kappa = 0
    n = len(track.segments)
    for i, seg in enumerate(track.segments):
        piece = seg.kappa_start + seg.slope * (sm - knots[i])
        if n == 1:
            return piece
        if i == 0:
            ind = sm < knots[1]
        elif i == n - 1:
            ind = sm >= knots[i]
        else:
            ind = (sm >= knots[i]) * (sm < knots[i + 1])
        kappa = kappa + ind * piece
    return kappa


def casadi_dynamics(ca: Any, vehicle: VehicleParams, track, x, u, stiffness_scale):
    """Continuous dynamics ``f(x, u)`` of :class:`~lmpcil.model.FrenetBicycle` in CasADi.

    Shares :func:`lmpcil.model.bicycle_coefficients`; mirrors ``FrenetBicycle._f`` line by line
    (same parameter names, same formulas); ``x`` (6,), ``u`` (1,) CasADi vectors.
    """
    a11, a12, b1, a21, a22, b2 = bicycle_coefficients(vehicle, stiffness_scale)
    vx = vehicle.vx
    vy, r, s, d, th, delta = (x[i] for i in range(NX))
    kappa = casadi_curvature(ca, track, s)
    cth, sth = ca.cos(th), ca.sin(th)
    den = 1.0 - kappa * d
    s_dot = (vx * cth - vy * sth) / den
    return ca.vertcat(
        a11 * vy + a12 * r + b1 * delta,
        a21 * vy + a22 * r + b2 * delta,
        s_dot,
        vx * sth + vy * cth,
        r - kappa * s_dot,
        u[0],
    )


def casadi_step(ca: Any, vehicle: VehicleParams, track, dt: float, x, u, stiffness_scale):
    """One classical RK4 step of ``dt`` with ``u`` held (as :meth:`FrenetBicycle.step`)."""

    def f(z):
        return casadi_dynamics(ca, vehicle, track, z, u, stiffness_scale)

    h = dt
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


# ------------------------------------------------------------------------------ transcription
class _NumpyFunction:
    """A CasADi Function with dense outputs evaluated into preallocated numpy buffers.

    ``Function.buffer()`` avoids CasADi's element-by-element DM -> numpy conversion (about
    1.5 ms for a 140 x 140 matrix, more than the evaluation itself). Returns copies.
    """

    def __init__(self, fun: Any):
        self.fun = fun
        self.buf, self.eval = fun.buffer()
        self.args = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        # CasADi is column-major: fill a (ncol, nrow) C array and read it transposed.
        self.res = [np.zeros((fun.size2_out(i), fun.size1_out(i))) for i in range(fun.n_out())]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = np.asarray(src, dtype=np.float64).ravel()
        self.eval()
        return [r.T.copy() for r in self.res]


class NLPTranscription:
    """The multiple-shooting NLP and its derivative functions (built once, CasADi SX).

    Attributes
    ----------
    nw, ng : int
        Numbers of variables and of constraint rows ``g``.
    lbx, ubx, lbg, ubg : numpy arrays
        Bounds (constant; everything parametric is inside ``g``).
    n_dyn : int
        The first ``n_dyn = 6 N`` rows of ``g`` are the dynamics equalities.
    """

    def __init__(self, track, vehicle: VehicleParams, config: MPCConfig):
        ca = import_casadi()
        self.ca = ca
        n = config.horizon
        self.n = n
        self.soft = bool(config.soft)
        self.block = NX + NU
        self.nw = self.block * n + (n if self.soft else 0)
        w = ca.SX.sym("w", self.nw)
        p = ca.SX.sym("p", NP)
        x0 = p[:NX]
        par = {name: p[NX + i] for i, name in enumerate(PARAM_NAMES)}
        us = [w[self.block * k] for k in range(n)]
        xs = [x0] + [w[self.block * k + 1:self.block * (k + 1)] for k in range(n)]
        dyn = [xs[k + 1] - casadi_step(ca, vehicle, track, config.dt, xs[k], us[k],
                                       par["stiffness_scale"]) for k in range(n)]
        cost = 0
        for k in range(1, n):
            cost += par["W_d"] * (xs[k][D] - par["dbar"]) ** 2 + par["W_th"] * xs[k][TH] ** 2
        cost += par["W_N"] * (xs[n][D] - par["dbar_N"]) ** 2
        for k in range(n):
            cost += par["W_dd"] * us[k] ** 2
        half = config.lane_width / 2.0 - par["lane_margin"]
        if self.soft:
            e = w[self.block * n:]
            upper = [xs[k][D] - e[k - 1] - half for k in range(1, n + 1)]
            lower = [xs[k][D] + e[k - 1] + half for k in range(1, n + 1)]
            cost += config.soft_l1 * ca.sum1(e) + 0.5 * config.soft_l2 * ca.sumsqr(e)
        else:
            upper = [xs[k][D] - half for k in range(1, n + 1)]
            lower = [xs[k][D] + half for k in range(1, n + 1)]
        g = ca.vertcat(*dyn, *upper, *lower)
        self.n_dyn = NX * n
        self.ng = int(g.shape[0])
        inf = np.inf
        lbx, ubx = np.full(self.nw, -inf), np.full(self.nw, inf)
        for k in range(n):
            i = self.block * k
            lbx[i], ubx[i] = -vehicle.delta_rate_max, vehicle.delta_rate_max
            lbx[i + 1 + DELTA], ubx[i + 1 + DELTA] = -vehicle.delta_max, vehicle.delta_max
        if self.soft:
            lbx[self.block * n:] = 0.0
        self.lbx, self.ubx = lbx, ubx
        self.lbg = np.concatenate((np.zeros(self.n_dyn), np.full(n, -inf), np.zeros(n)))
        self.ubg = np.concatenate((np.zeros(self.n_dyn), np.zeros(n), np.full(n, inf)))
        self.w, self.p, self.f, self.g = w, p, cost, g
        lam = ca.SX.sym("lam_g", self.ng)
        lag = cost + ca.dot(lam, g)
        hess, grad = ca.hessian(lag, w)
        dense = ca.densify
        self.derivatives = _NumpyFunction(ca.Function(
            "nlp_kkt", [w, p, lam],
            [dense(hess), dense(ca.jacobian(g, w)), dense(ca.jacobian(grad, p)),
             dense(ca.jacobian(g, p)), dense(grad), dense(g)],
        ))
        self.first_order = _NumpyFunction(ca.Function(
            "nlp_first_order", [w, p],
            [dense(ca.gradient(cost, w)), dense(ca.jacobian(g, w)), dense(g)]))
        self.evaluate = _NumpyFunction(ca.Function("nlp_fg", [w, p], [dense(cost), dense(g)]))

    # -------------------------------------------------------------- packing helpers
    def pack(self, u: np.ndarray, x: np.ndarray, e: np.ndarray | None = None) -> np.ndarray:
        """``w`` from inputs ``u`` (N,), states ``x`` (N+1, 6) (``x[0]`` dropped), slacks."""
        blocks = np.concatenate((u.reshape(self.n, 1), x[1:].reshape(self.n, NX)), axis=1)
        w = blocks.reshape(-1)
        if self.soft:
            w = np.concatenate((w, np.zeros(self.n) if e is None else e))
        return w

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inputs (N,) and states (N+1, 6) of ``w`` (``x0`` prepended)."""
        blocks = w[:self.block * self.n].reshape(self.n, self.block)
        return blocks[:, 0].copy(), np.concatenate((x0.reshape(1, NX), blocks[:, 1:]), axis=0)

    def shift(self, w: np.ndarray, lam_g: np.ndarray, lam_x: np.ndarray):
        """The guess one step later: every block moved forward, the last one repeated."""
        n, b = self.n, self.block

        def blocks(v: np.ndarray, size: int) -> np.ndarray:
            m = v.reshape(n, size)
            return np.concatenate((m[1:], m[-1:]), axis=0).reshape(-1)

        def split_w(v: np.ndarray) -> np.ndarray:
            out = blocks(v[:b * n], b)
            if self.soft:
                out = np.concatenate((out, blocks(v[b * n:], 1)))
            return out

        nd = self.n_dyn
        lg = np.concatenate((blocks(lam_g[:nd], NX), blocks(lam_g[nd:nd + n], 1),
                             blocks(lam_g[nd + n:], 1)))
        return split_w(w), lg, split_w(lam_x)


# ------------------------------------------------------------------------------ solution
@dataclass
class NLPSolution:
    """One element's solution: primal ``w``, multipliers, parameters and solver report."""

    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    p: np.ndarray
    status: str
    iterations: int
    active_g: np.ndarray | None = None
    active_x: np.ndarray | None = None
    bound_g: np.ndarray | None = None
    bound_x: np.ndarray | None = None
    kkt_error: float = float("nan")


def _dense_solve(k: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """``k^{-1} rhs`` by torch's LU (single-threaded, unlike numpy's BLAS here), None if singular.

    (numpy's threaded OpenBLAS took 90 ms for a 260 x 260 solve on the 2-core test machine.)
    """
    sol, info = torch.linalg.solve_ex(torch.as_tensor(k), torch.as_tensor(rhs))
    if int(info) != 0 or not bool(torch.isfinite(sol).all()):
        return None
    return sol.numpy()


def _classify(rule, values: np.ndarray, lam: np.ndarray, lower: np.ndarray,
              upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ActiveSetRule.classify` on numpy rows (one element)."""
    t = [torch.as_tensor(a, dtype=DTYPE).unsqueeze(0) for a in (values, lam, lower, upper)]
    lo, up = rule.classify(*t)
    return lo[0].numpy(), up[0].numpy()


class NLPMPC(torch.nn.Module):
    """Differentiable NLP-MPC (CasADi, IPOPT or SQP): ``result = mpc(x0, theta)``.

    Parameters
    ----------
    track : Track
        The road; its segments give ``kappa(s)`` in CasADi (:func:`casadi_curvature`).
    vehicle : VehicleParams, optional
        The car (default :class:`~lmpcil.model.VehicleParams`).
    config : MPCConfig, optional
        Horizon, ``dt``, lane width, soft lane rows, warm start and ``active_set`` (the rule of
        the backward pass) are used; the QP-only fields (``solver``, ``diff``, ``sqp_iters``)
        are ignored.
    parametrization : Parametrization, optional
        Which parameters ``theta`` carries (as for :class:`~lmpcil.mpc.QPMPC`).
    solver : {"ipopt", "sqpmethod"}
        CasADi ``nlpsol`` plugin: IPOPT (default) or ``sqpmethod`` with ``qrqp``.
    tol : float
        Solver tolerance (IPOPT ``tol``; ``sqpmethod`` ``tol_pr``/``tol_du``).
    max_iter : int
        Solver iteration limit.
    polish : bool
        Newton-polish the solution on its active set (see the module docstring).
    accept_tol : float
        A solution whose KKT error (:meth:`kkt_error`, after polishing) is at most this is
        reported ``"solved"`` (certified), whatever the solver's own status (``sqpmethod``
        reports ``Search_Direction_Becomes_Too_Small`` at a converged point when ``tol`` is
        below round-off); a solver success above it is ``"solved_inaccurate"``; anything
        else raises.
    solver_options : dict, optional
        Extra ``nlpsol`` options, merged over ours (e.g. ``{"ipopt.max_iter": 5}``).

    Call
    ----
    As :class:`~lmpcil.mpc.QPMPC`: ``x0`` (B, 6) or (6,), ``theta`` dict or (B, P) tensor;
    returns :class:`~lmpcil.mpc.MPCResult` (``u0`` (B, 1), ``u`` (B, N, 1), ``x`` (B, N+1, 6),
    ``info``), differentiable w.r.t. ``theta`` and ``x0`` by the implicit function theorem.
    ``info.sqp_iterations`` holds the largest solver iteration count of the batch.

    Raises
    ------
    MissingDependencyError
        CasADi is not installed (extra ``nlp``).
    InfeasibleError
        The solver reports the problem infeasible (status in the message).
    SolverError
        Any other solver failure (the solver's return status is in the message).
    """

    def __init__(self, track, vehicle: VehicleParams | None = None,
                 config: MPCConfig | None = None, parametrization: Parametrization | None = None,
                 solver: str = "ipopt", tol: float = 1e-10, max_iter: int = 200,
                 polish: bool = True, accept_tol: float = 1e-8,
                 solver_options: dict | None = None):
        super().__init__()
        check_option(solver, NLP_SOLVERS, "NLP solver")
        self.vehicle = vehicle or VehicleParams()
        self.config = config or MPCConfig()
        self.parametrization = parametrization or Parametrization()
        self.track = track
        self.model = FrenetBicycle(self.vehicle, track, self.config.dt)
        self.solver_name = solver
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.polish = bool(polish)
        self.accept_tol = float(accept_tol)
        self.solver_options = dict(solver_options or {})
        self.nlp = NLPTranscription(track, self.vehicle, self.config)
        self._solvers: dict[bool, Any] = {}
        self._prev: list[NLPSolution] | None = None

    # -------------------------------------------------------------- solvers
    def _options(self, warm: bool) -> dict:
        if self.solver_name == "ipopt":
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                    "ipopt.tol": self.tol, "ipopt.max_iter": self.max_iter,
                    "ipopt.acceptable_iter": 0, "ipopt.bound_relax_factor": 0.0}
            if warm:
                opts.update({"ipopt.warm_start_init_point": "yes",
                             "ipopt.warm_start_bound_push": 1e-8,
                             "ipopt.warm_start_mult_bound_push": 1e-8,
                             "ipopt.mu_init": 1e-4})
        else:
            opts = {"qpsol": "qrqp", "print_time": False, "print_header": False,
                    "print_iteration": False, "print_status": False,
                    "qpsol_options": {"print_iter": False, "print_header": False,
                                      "print_info": False, "error_on_fail": False},
                    "tol_pr": self.tol, "tol_du": self.tol, "max_iter": self.max_iter,
                    "error_on_fail": False}
        opts.update(self.solver_options)
        return opts

    def _solver(self, warm: bool):
        key = warm and self.solver_name == "ipopt"
        if key not in self._solvers:
            ca, nlp = self.nlp.ca, self.nlp
            prob = {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}
            self._solvers[key] = ca.nlpsol(f"nmpc_{self.solver_name}", self.solver_name, prob,
                                           self._options(warm))
        return self._solvers[key]

    def reset(self) -> None:
        """Forget the warm start (the next call starts from the zero-input rollout)."""
        self._prev = None

    # -------------------------------------------------------------- forward
    def _cold_guess(self, x0: np.ndarray, scale: float) -> np.ndarray:
        n = self.config.horizon
        with torch.no_grad():
            x = self.model.rollout(torch.as_tensor(x0, dtype=DTYPE),
                                   torch.zeros(n, NU, dtype=DTYPE),
                                   torch.tensor(scale, dtype=DTYPE)).numpy()
        return self.nlp.pack(np.zeros(n), x)

    def solve_one(self, x0: np.ndarray, params: np.ndarray,
                  guess: NLPSolution | None = None) -> NLPSolution:
        """Solve one element (numpy in: ``x0`` (6,), ``params`` (8,) in PARAM_NAMES order)."""
        nlp = self.nlp
        p = np.concatenate((x0, params))
        args = {"p": p, "lbx": nlp.lbx, "ubx": nlp.ubx, "lbg": nlp.lbg, "ubg": nlp.ubg}
        warm = guess is not None
        if warm:
            w0, lg0, lx0 = nlp.shift(guess.w, guess.lam_g, guess.lam_x)
            args.update(x0=w0, lam_g0=lg0, lam_x0=lx0)
        else:
            scale = params[PARAM_NAMES.index("stiffness_scale")]
            args["x0"] = self._cold_guess(x0, float(scale))
        solver = self._solver(warm)
        sol = solver(**args)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        res = NLPSolution(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                          np.asarray(sol["lam_x"]).ravel(), p, status, iters)
        success = bool(stats.get("success", False))
        if status not in _INFEASIBLE and np.isfinite(res.w).all():
            self._finish(res)
        certified = res.kkt_error <= self.accept_tol
        if certified:
            res.status = "solved"
        elif success:
            res.status = "solved_inaccurate"
        elif warm:
            # A poor shifted guess can derail the solver: retry once from the cold guess.
            return self.solve_one(x0, params, None)
        return res

    def _finish(self, sol: NLPSolution) -> None:
        """Active set, optional Newton polish and KKT error of a successful solution."""
        nlp, rule = self.nlp, self.config.active_set
        g = np.asarray(nlp.evaluate(sol.w, sol.p)[1]).ravel()
        nd = nlp.n_dyn
        values = np.concatenate((g[nd:], sol.w))
        lam = np.concatenate((sol.lam_g[nd:], sol.lam_x))
        lower = np.concatenate((nlp.lbg[nd:], nlp.lbx))
        upper = np.concatenate((nlp.ubg[nd:], nlp.ubx))
        lo, up = _classify(rule, values, lam, lower, upper)
        act = lo | up
        sol.active_g = np.concatenate((np.ones(nd, dtype=bool), act[:nlp.ng - nd]))
        sol.active_x = act[nlp.ng - nd:]
        bound = np.where(up, upper, np.where(lo, lower, 0.0))
        sol.bound_g = np.concatenate((np.zeros(nd), bound[:nlp.ng - nd]))
        sol.bound_x = bound[nlp.ng - nd:]
        if self.polish:
            self._polish(sol, lower, upper)
        sol.kkt_error = self.kkt_error(sol)

    def kkt_error(self, sol: NLPSolution) -> float:
        """Largest violation of stationarity, feasibility, dual sign and complementarity."""
        nlp = self.nlp
        gf, jg, g = (np.asarray(v) for v in nlp.first_order(sol.w, sol.p))
        g = g.ravel()
        stat = np.abs(gf.ravel() + jg.T @ sol.lam_g + sol.lam_x).max()
        feas = max(np.max(np.maximum(g - nlp.ubg, nlp.lbg - g)),
                   np.max(np.maximum(sol.w - nlp.ubx, nlp.lbx - sol.w)), 0.0)

        def comp(v, lam, lb, ub):
            # |multiplier x slack|; a nonzero multiplier on an infinite bound counts as inf
            up = np.zeros_like(v)
            pos, neg = lam > 0, lam < 0
            up[pos] = lam[pos] * (ub[pos] - v[pos])
            lo = np.zeros_like(v)
            lo[neg] = -lam[neg] * (v[neg] - lb[neg])
            return max(np.abs(up).max(initial=0.0), np.abs(lo).max(initial=0.0))

        nd = nlp.n_dyn
        c = max(comp(g[nd:], sol.lam_g[nd:], nlp.lbg[nd:], nlp.ubg[nd:]),
                comp(sol.w, sol.lam_x, nlp.lbx, nlp.ubx))
        return float(max(stat, feas, c))

    def _kkt_system(self, sol: NLPSolution):
        """``K``, ``dF/dp`` and the residual ``F`` on the solution's active set."""
        nlp = self.nlp
        hess, jg, lwp, jgp, grad, g = (np.asarray(v) for v in
                                       nlp.derivatives(sol.w, sol.p, sol.lam_g))
        ag, ax = sol.active_g, sol.active_x
        bound_rows = np.eye(nlp.nw)[ax]
        a = np.concatenate((jg[ag], bound_rows), axis=0)
        na = a.shape[0]
        k = np.block([[hess, a.T], [a, np.zeros((na, na))]])
        fp = np.concatenate((lwp, jgp[ag], np.zeros((int(ax.sum()), NP))), axis=0)
        resid = np.concatenate((grad.ravel() + sol.lam_x, g.ravel()[ag] - sol.bound_g[ag],
                                sol.w[ax] - sol.bound_x[ax]))
        return k, fp, resid

    def _newton(self, sol: NLPSolution, steps: int = 4) -> NLPSolution | None:
        """Newton steps on the KKT conditions with ``sol``'s active set held fixed."""
        nlp = self.nlp
        ag, ax = sol.active_g, sol.active_x
        lg, lx = sol.lam_g.copy(), sol.lam_x.copy()
        lg[~ag], lx[~ax] = 0.0, 0.0
        trial = NLPSolution(sol.w.copy(), lg, lx, sol.p, sol.status, sol.iterations, ag, ax,
                            sol.bound_g, sol.bound_x)
        nga = int(ag.sum())
        for _ in range(steps):
            k, _, resid = self._kkt_system(trial)
            if np.abs(resid).max() < 1e-13:
                break
            step = _dense_solve(k, -resid)
            if step is None:
                return None
            trial.w = trial.w + step[:nlp.nw]
            trial.lam_g[ag] += step[nlp.nw:nlp.nw + nga]
            trial.lam_x[ax] += step[nlp.nw + nga:]
        if not (np.isfinite(trial.w).all() and np.isfinite(trial.lam_g).all()):
            return None
        return trial

    def _polish(self, sol: NLPSolution, lower: np.ndarray, upper: np.ndarray) -> None:
        """Certify the active set: Newton on it, then primal-dual corrections.

        As :func:`lmpcil.qp.polish` for the QP: after Newton's method on the KKT conditions of
        the current active set, an active row whose multiplier has the wrong sign is dropped
        (the most wrong first), else the most violated inactive row is added, until the point
        is feasible (``rule.feas_tol``, relative) with multipliers of the right sign, for at
        most ``rule.polish_iters`` rounds. If no such point is found, the solver's is kept.
        """
        nlp, rule = self.nlp, self.config.active_set
        nd, ng = nlp.n_dyn, nlp.ng
        fin_u, fin_l = np.isfinite(upper), np.isfinite(lower)
        scale_u = np.where(fin_u, np.maximum(1.0, np.abs(np.where(fin_u, upper, 0.0))), 1.0)
        scale_l = np.where(fin_l, np.maximum(1.0, np.abs(np.where(fin_l, lower, 0.0))), 1.0)
        cur = sol
        for _ in range(max(rule.polish_iters, 1)):
            trial = self._newton(cur)
            if trial is None:
                return
            g = nlp.evaluate(trial.w, trial.p)[1].ravel()
            values = np.concatenate((g[nd:], trial.w))
            lam = np.concatenate((trial.lam_g[nd:], trial.lam_x))
            act = np.concatenate((trial.active_g[nd:], trial.active_x))
            at_up = act & (np.concatenate((trial.bound_g[nd:], trial.bound_x)) == upper)
            at_lo = act & ~at_up
            ytol = 1e-12 * max(1.0, float(np.abs(lam).max(initial=0.0)))
            wrong = np.where(at_up, -lam, np.where(at_lo, lam, 0.0))
            over_up = np.where(~act & fin_u, (values - np.where(fin_u, upper, 0.0)) / scale_u, 0.0)
            over_lo = np.where(~act & fin_l, (np.where(fin_l, lower, 0.0) - values) / scale_l, 0.0)
            over = np.maximum(over_up, over_lo)
            if wrong.max(initial=0.0) <= ytol and over.max(initial=0.0) <= rule.feas_tol:
                sol.w, sol.lam_g, sol.lam_x = trial.w, trial.lam_g, trial.lam_x
                sol.active_g, sol.active_x = trial.active_g, trial.active_x
                sol.bound_g, sol.bound_x = trial.bound_g, trial.bound_x
                return
            act = act.copy()
            bound = np.concatenate((trial.bound_g[nd:], trial.bound_x))
            if wrong.max(initial=0.0) > ytol:
                i = int(np.argmax(wrong))
                act[i], bound[i] = False, 0.0
            else:
                i = int(np.argmax(over))
                act[i] = True
                bound[i] = upper[i] if over_up[i] >= over_lo[i] else lower[i]
            trial.active_g = np.concatenate((np.ones(nd, dtype=bool), act[:ng - nd]))
            trial.active_x = act[ng - nd:]
            trial.bound_g = np.concatenate((np.zeros(nd), bound[:ng - nd]))
            trial.bound_x = bound[ng - nd:]
            cur = trial

    def vjp(self, sol: NLPSolution, grad_w: np.ndarray) -> np.ndarray:
        """``(dw/dp)' grad_w`` by the implicit function theorem, shape (14,) = (x0, theta)."""
        k, fp, _ = self._kkt_system(sol)
        rhs = np.concatenate((grad_w, np.zeros(k.shape[0] - self.nlp.nw)))
        a = _dense_solve(k, rhs)
        if a is None:  # singular KKT matrix (LICQ fails): least-squares adjoint
            a = torch.linalg.lstsq(torch.as_tensor(k), torch.as_tensor(rhs).unsqueeze(-1),
                                   driver="gelsd").solution.squeeze(-1).numpy()
        return -(a @ fp)

    def forward(self, x0, theta=None) -> MPCResult:
        x0 = check_batch_state(x0)
        batch = x0.shape[0]
        p = self.parametrization.resolve(theta, batch)
        params = torch.stack([p[name] for name in PARAM_NAMES], dim=-1)
        x0_np = x0.detach().numpy().astype(np.float64)
        par_np = params.detach().numpy().astype(np.float64)
        prev = self._prev if (self.config.warm_start and self._prev is not None
                              and len(self._prev) == batch) else None
        sols = []
        for b in range(batch):
            sol = self.solve_one(x0_np[b], par_np[b], None if prev is None else prev[b])
            if sol.status not in ("solved", "solved_inaccurate"):
                self._raise(b, sol, x0_np[b])
            sols.append(sol)
        self._prev = sols
        u, x = _NLPFunction.apply(x0, params, self, sols)
        return MPCResult(u[:, 0], u, x, self._info(sols))

    def _raise(self, b: int, sol: NLPSolution, state: np.ndarray) -> None:
        self.reset()
        pretty = ", ".join(f"{k}={v:.4g}" for k, v in zip(("vy", "r", "s", "d", "th", "delta"),
                                                         state.tolist(), strict=True))
        msg = (f"NLP-MPC ({self.solver_name}) failed for batch element {b} with status "
               f"{sol.status!r} after {sol.iterations} iterations at state [{pretty}]")
        if sol.status in _INFEASIBLE:
            raise InfeasibleError(msg + "; the hard lane constraints cannot be met from this "
                                  "state (use MPCConfig(soft=True))", batch_index=b,
                                  state=state.tolist(), rows=[])
        raise SolverError(msg + "; try a larger max_iter or the other solver")

    def _info(self, sols: list[NLPSolution]) -> MPCInfo:
        nlp, n = self.nlp, self.config.horizon
        nd = nlp.n_dyn
        lane = torch.tensor(np.stack([s.active_g[nd:nd + n] | s.active_g[nd + n:nd + 2 * n]
                                      for s in sols]))
        ax = np.stack([s.active_x[:nlp.block * n].reshape(n, nlp.block) for s in sols])
        rate = torch.tensor(ax[:, :, 0])
        steer = torch.tensor(ax[:, :, 1 + DELTA])
        if nlp.soft:
            slack = torch.tensor(np.stack([s.w[nlp.block * n:] for s in sols]), dtype=DTYPE)
        else:
            slack = torch.zeros(len(sols), n, dtype=DTYPE)
        iters = [s.iterations for s in sols]
        return MPCInfo([s.status for s in sols], torch.tensor(iters), max(iters),
                       torch.zeros(len(sols), dtype=DTYPE), lane, steer, rate, slack,
                       torch.tensor([s.kkt_error for s in sols], dtype=DTYPE))


class _NLPFunction(torch.autograd.Function):
    """Packs solved NLPs as tensors; backward by the implicit function theorem."""

    @staticmethod
    def forward(ctx, x0, params, layer, sols):
        nlp = layer.nlp
        us, xs = [], []
        for b, sol in enumerate(sols):
            u, x = nlp.unpack(sol.w, x0[b].detach().numpy())
            us.append(u)
            xs.append(x)
        ctx.layer, ctx.sols = layer, sols
        u = torch.tensor(np.stack(us), dtype=DTYPE).unsqueeze(-1)
        x = torch.tensor(np.stack(xs), dtype=DTYPE)
        x[:, 0] = x0.detach()
        return u, x

    @staticmethod
    def backward(ctx, grad_u, grad_x):
        layer, sols = ctx.layer, ctx.sols
        nlp = layer.nlp
        batch = len(sols)
        gu = (grad_u if grad_u is not None else torch.zeros(batch, nlp.n, 1, dtype=DTYPE))
        gx = (grad_x if grad_x is not None
              else torch.zeros(batch, nlp.n + 1, NX, dtype=DTYPE))
        gp = np.zeros((batch, NP))
        for b, sol in enumerate(sols):
            gw = nlp.pack(gu[b, :, 0].detach().numpy(), gx[b].detach().numpy(),
                          np.zeros(nlp.n) if nlp.soft else None)
            gp[b] = layer.vjp(sol, gw)
        gp_t = torch.tensor(gp, dtype=DTYPE)
        grad_x0 = gp_t[:, :NX] + gx[:, 0]
        return grad_x0, gp_t[:, NX:], None, None


__all__ = ["NLPMPC", "NLPSolution", "NLPTranscription", "MissingDependencyError",
           "casadi_curvature", "casadi_dynamics", "casadi_step", "import_casadi"]
