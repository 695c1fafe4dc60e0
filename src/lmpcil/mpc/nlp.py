"""The NLP-MPC layer: a declared MPC problem solved as a nonlinear program with CasADi.

``NLPMPC(problem)`` transcribes an :class:`~lmpcil.mpc.problem.MPCProblem` -- the same
declaration :class:`~lmpcil.mpc.LinearizedMPC` linearizes and condenses -- into a CasADi NLP
and solves it per batch element, without linearization. The converged QP-SQP of the QP layer
and this NLP solve the same problem: their optima agree to round-off (tested). The paper's
lane-keeping problem is one instance of it, built from a track in
:class:`lmpcil.problems.lane_keeping.LaneKeepingNLP`.

How the declaration is transcribed (multiple shooting, every function of the declaration
evaluated on CasADi symbols, nothing written twice): :mod:`lmpcil.mpc.transcription`.

Solvers: IPOPT (``solver="ipopt"``, exact Hessian) or CasADi's ``sqpmethod`` with ``qrqp``
(``solver="sqpmethod"``, exact Hessian, active-set QPs: exact multipliers; where the Hessian of
the Lagrangian is indefinite, e.g. with bilinear rows, pass
``solver_options={"convexify_strategy": "regularize"}``). Along a rollout the previous
call's solution (and its multipliers), passed as ``warm=previous_result``, shifted by one stage
is the initial guess: every variable and row is tabled by (stage, what it is), and takes the
value of the same quantity one stage later (the last stage keeps its own). Without ``warm`` a
call starts from the zero-input rollout of the torch model, as
:class:`~lmpcil.mpc.LinearizedMPC` does. The batch is solved by a Python loop.

Gradient (implicit function theorem on the NLP's KKT conditions)
----------------------------------------------------------------
CasADi's own ``nlpsol`` sensitivities read the active set off multiplier signs, which fails with
IPOPT's tiny inactive multipliers (CasADi issue #2545), so the backward pass is ours. At
the solution ``(w, lam_g, lam_x)``:

* the **active set** is: all dynamics rows (equalities), and each inequality row (constraint
  row or variable bound) that :class:`~lmpcil.mpc.polish.ActiveSetRule` (``config.active_set``)
  classifies as active -- multiplier of the bound's sign with
  ``|lam_i| > dual_tol * max(1, max_j |lam_j|)`` (over the inequality rows) **and** slack
  ``<= primal_tol * max(1, |bound_i|)``;
* with ``L = f + lam_g' g``, ``H = d2L/dw2``, ``A`` the Jacobian of the active rows and
  ``F = (dL/dw + lam_x, c_A) = 0``, the sensitivity is ``dz/dp = -K^{-1} dF/dp`` with the
  symmetric ``K = [[H, A'], [A, 0]]``. The backward pass solves ``K a = (grad_w, 0)`` (dense,
  torch LU; least squares if ``K`` is singular) and returns ``-a' dF/dp`` for ``x_0`` and all
  parameters. All derivative matrices are CasADi functions built once.

**Polish** (both solvers, ``polish=True``): the thresholds only give a first guess. Newton's
method on ``F = 0`` with that active set brings IPOPT's interior-point answer (active rows met
only to about ``tol``, weakly active rows ambiguous) to round-off; then, as
:func:`lmpcil.mpc.polish.polish` does for the QP, a row whose multiplier has the wrong sign is
dropped or the most violated inactive row is added, and Newton is repeated, until the point is
feasible with multipliers of the right sign (at most ``active_set.polish_iters`` rounds; else the
solver's point is kept). The returned solution, its active set and the gradient are then exact
for the NLP to round-off (measured: 1e-9 relative to central differences). A solution is
reported ``"solved"`` when its KKT error (``info.kkt_error``: stationarity, feasibility,
complementarity) is at most ``accept_tol``.

CasADi is an optional dependency (extra ``nlp``): without it ``import lmpcil`` works and
constructing :class:`NLPMPC` raises :class:`MissingDependencyError`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .checks import check_declaration
from .config import NLP_FIELDS, LayerConfig, NLPConfig, qp_only_fields
from .errors import (
    InfeasibleError,
    InvalidInputError,
    MissingDependencyError,
    SolverError,
)
from .linearize import rollout
from .problem import (
    MPCProblem,
)
from .problem import Parametrization as _GenericParametrization
from .results import MPCInfo, MPCResult, WarmStart, as_warm_start, attached_zeros
from .transcription import NLPTranscription, import_casadi
from .validate import DTYPE, check_option, check_state

NLP_SOLVERS = ("ipopt", "sqpmethod")


_INFEASIBLE = (
    "Infeasible_Problem_Detected",
    "Restoration_Failed",
    "Infeasible_Problem",
    "QP infeasible",
)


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


def _classify(
    rule, values: np.ndarray, lam: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ActiveSetRule.classify` on numpy rows (one element)."""
    t = [torch.as_tensor(a, dtype=DTYPE).unsqueeze(0) for a in (values, lam, lower, upper)]
    lo, up = rule.classify(*t)
    return lo[0].numpy(), up[0].numpy()


def _check_config(config) -> NLPConfig:
    """``NLPMPC``'s ``config``: an :class:`NLPConfig` (None: the default); a
    :class:`LayerConfig` or anything else is refused, saying what to pass."""
    if config is None:
        return NLPConfig()
    if isinstance(config, NLPConfig):
        return config
    if isinstance(config, LayerConfig):
        carried = ", ".join(NLP_FIELDS)
        raise InvalidInputError(
            f"NLPMPC takes an NLPConfig, not a LayerConfig (the QP layer's: its "
            f"{', '.join(qp_only_fields())} do not apply to an NLP). Of a LayerConfig only "
            f"{carried} carry over: pass NLPConfig(warm_start=..., active_set=...), or "
            f"NLPConfig.from_layer(config) to take them from this one"
        )
    raise InvalidInputError(
        f"NLPMPC(problem, config): config must be an NLPConfig, got {type(config).__name__}"
    )


class NLPMPC(torch.nn.Module):
    """Differentiable NLP-MPC (CasADi, IPOPT or SQP) of a declared problem: ``mpc(x0, theta)``.

    Parameters
    ----------
    problem : MPCProblem
        The declaration (:mod:`lmpcil.mpc.problem`); its dynamics need ``ode=``.
    config : NLPConfig, optional
        The warm start and the active-set rule of the polish and the backward pass (default
        ``NLPConfig()``). A :class:`~lmpcil.mpc.LayerConfig` (the QP layer's) is refused:
        ``NLPConfig.from_layer(layer_config)`` takes the two fields that apply from one.
    parametrization : Parametrization, optional
        Which parameters ``theta`` (and ``runtime``) carry, as for
        :class:`~lmpcil.mpc.LinearizedMPC` (default: the declared kinds).
    solver : {"ipopt", "sqpmethod"}
        CasADi ``nlpsol`` plugin: IPOPT (default) or ``sqpmethod`` with ``qrqp`` (on a
        nonconvex problem add ``solver_options={"convexify_strategy": "regularize"}``: its
        exact-Hessian QPs are otherwise indefinite and it stops early).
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
    As :class:`~lmpcil.mpc.LinearizedMPC`: ``x0`` (B, nx) or (nx,), ``theta`` dict or (B, P)
    tensor of the learnable parameters, ``runtime`` dict or tensor of the runtime ones;
    returns :class:`~lmpcil.mpc.MPCResult` (``u0`` (B, nu), ``u`` (B, N, nu), ``x``
    (B, N+1, nx), ``info`` with the QP layer's keys: ``info.active[name]`` (B, K, rows) per
    constraint group, ``info.slacks``, ``info.slack``), differentiable w.r.t. ``theta`` and
    ``x0`` by the implicit function theorem. ``info.sqp_iterations`` holds the largest solver
    iteration count of the batch.

    Raises
    ------
    MissingDependencyError
        CasADi is not installed (extra ``nlp``).
    InvalidInputError
        The problem's dynamics have no ``ode``; bad ``x0`` / ``theta`` / ``runtime``.
    InfeasibleError
        The solver reports the problem infeasible (status in the message).
    SolverError
        Any other solver failure (the solver's return status is in the message).
    """

    def __init__(
        self,
        problem: MPCProblem,
        config: NLPConfig | None = None,
        parametrization: _GenericParametrization | None = None,
        solver: str = "ipopt",
        tol: float = 1e-10,
        max_iter: int = 200,
        polish: bool = True,
        accept_tol: float = 1e-8,
        solver_options: dict | None = None,
    ):
        super().__init__()
        if not isinstance(problem, MPCProblem):
            raise InvalidInputError(
                f"NLPMPC needs an MPCProblem, got {type(problem).__name__}; for the paper's "
                "lane-keeping problem on a track use "
                "lmpcil.problems.lane_keeping.LaneKeepingNLP(track, vehicle, config)"
            )
        self.nlp_config = _check_config(config)
        check_option(solver, NLP_SOLVERS, "NLP solver")
        import_casadi()
        par = parametrization or _GenericParametrization()
        self.problem = problem
        self.parametrization = par.bind(problem.parameters)
        check_declaration(problem, self.parametrization)
        self.solver_name = solver
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.polish = bool(polish)
        self.accept_tol = float(accept_tol)
        self.solver_options = dict(solver_options or {})
        self.nlp = NLPTranscription(problem)
        self._solvers: dict[bool, Any] = {}

    @property
    def horizon(self) -> int:
        """``N``."""
        return self.problem.horizon

    # -------------------------------------------------------------- solvers
    def _options(self, warm: bool) -> dict:
        if self.solver_name == "ipopt":
            opts = {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
                "ipopt.tol": self.tol,
                "ipopt.max_iter": self.max_iter,
                "ipopt.acceptable_iter": 0,
                "ipopt.bound_relax_factor": 0.0,
            }
            if warm:
                opts.update(
                    {
                        "ipopt.warm_start_init_point": "yes",
                        "ipopt.warm_start_bound_push": 1e-8,
                        "ipopt.warm_start_mult_bound_push": 1e-8,
                        "ipopt.mu_init": 1e-4,
                    }
                )
        else:
            opts = {
                "qpsol": "qrqp",
                "print_time": False,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "qpsol_options": {
                    "print_iter": False,
                    "print_header": False,
                    "print_info": False,
                    "error_on_fail": False,
                },
                "tol_pr": self.tol,
                "tol_du": self.tol,
                "max_iter": self.max_iter,
                "error_on_fail": False,
            }
        opts.update(self.solver_options)
        return opts

    def _solver(self, warm: bool):
        key = warm and self.solver_name == "ipopt"
        if key not in self._solvers:
            ca, nlp = self.nlp.ca, self.nlp
            prob = {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": nlp.g}
            self._solvers[key] = ca.nlpsol(
                f"nmpc_{self.solver_name}", self.solver_name, prob, self._options(warm)
            )
        return self._solvers[key]

    def reset(self) -> None:
        """Nothing to forget: the layer keeps no warm start between calls (pass ``warm=``)."""

    # -------------------------------------------------------------- forward
    def _param_dict(self, params: np.ndarray) -> dict[str, torch.Tensor]:
        """Flat parameters (declaration order) as ``(1, *shape)`` tensors."""
        out = {}
        for par in self.problem.parameters:
            sl = self.nlp.param_slices[par.name]
            sl = slice(sl.start - self.nlp.nx, sl.stop - self.nlp.nx)
            out[par.name] = torch.as_tensor(params[sl], dtype=DTYPE).reshape(1, *par.dims)
        return out

    def _cold_guess(self, x0: np.ndarray, params: np.ndarray) -> np.ndarray:
        """The rollout of the torch model along the problem's initial guess (zero input by
        default, :attr:`MPCProblem.initial_guess`), zero slacks."""
        with torch.no_grad():
            state = torch.as_tensor(x0, dtype=DTYPE).reshape(1, -1)
            p = self._param_dict(params)
            u = self.problem.initial_inputs(state, p)
            x = rollout(self.problem.dynamics, state, u, p)[0]
        return self.nlp.pack(u[0].numpy(), x.numpy())

    def solve_one(
        self, x0: np.ndarray, params: np.ndarray, guess: NLPSolution | None = None
    ) -> NLPSolution:
        """Solve one element (numpy in: ``x0`` (nx,), ``params`` every declared parameter
        flattened, in declaration order)."""
        nlp = self.nlp
        x0 = np.asarray(x0, dtype=np.float64).ravel()
        params = np.asarray(params, dtype=np.float64).ravel()
        if params.shape[0] != nlp.n_p - nlp.nx:
            raise InvalidInputError(
                f"params must hold {nlp.n_p - nlp.nx} numbers (every "
                f"parameter in declaration order), got {params.shape[0]}"
            )
        p = np.concatenate((x0, params))
        args = {"p": p, "lbx": nlp.lbx, "ubx": nlp.ubx, "lbg": nlp.lbg, "ubg": nlp.ubg}
        warm = guess is not None
        if guess is not None:
            w0, lg0, lx0 = nlp.shift(guess.w, guess.lam_g, guess.lam_x)
            args.update(x0=w0, lam_g0=lg0, lam_x0=lx0)
        else:
            args["x0"] = self._cold_guess(x0, params)
        solver = self._solver(warm)
        sol = solver(**args)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        res = NLPSolution(
            np.asarray(sol["x"]).ravel(),
            np.asarray(sol["lam_g"]).ravel(),
            np.asarray(sol["lam_x"]).ravel(),
            p,
            status,
            iters,
        )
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
        nlp, rule = self.nlp, self.nlp_config.active_set
        g = np.asarray(nlp.evaluate(sol.w, sol.p)[1]).ravel()
        nd = nlp.n_dyn
        values = np.concatenate((g[nd:], sol.w))
        lam = np.concatenate((sol.lam_g[nd:], sol.lam_x))
        lower = np.concatenate((nlp.lbg[nd:], nlp.lbx))
        upper = np.concatenate((nlp.ubg[nd:], nlp.ubx))
        lo, up = _classify(rule, values, lam, lower, upper)
        act = lo | up
        sol.active_g = np.concatenate((np.ones(nd, dtype=bool), act[: nlp.ng - nd]))
        sol.active_x = act[nlp.ng - nd :]
        bound = np.where(up, upper, np.where(lo, lower, 0.0))
        sol.bound_g = np.concatenate((np.zeros(nd), bound[: nlp.ng - nd]))
        sol.bound_x = bound[nlp.ng - nd :]
        if self.polish:
            self._polish(sol, lower, upper)
        sol.kkt_error = self.kkt_error(sol)

    def kkt_error(self, sol: NLPSolution) -> float:
        """Largest violation of stationarity, feasibility, dual sign and complementarity."""
        nlp = self.nlp
        gf, jg, g = (np.asarray(v) for v in nlp.first_order(sol.w, sol.p))
        g = g.ravel()
        stat = np.abs(gf.ravel() + jg.T @ sol.lam_g + sol.lam_x).max()
        feas = max(
            np.max(np.maximum(g - nlp.ubg, nlp.lbg - g)),
            np.max(np.maximum(sol.w - nlp.ubx, nlp.lbx - sol.w)),
            0.0,
        )

        def comp(v, lam, lb, ub):
            # |multiplier x slack|; a nonzero multiplier on an infinite bound counts as inf
            up = np.zeros_like(v)
            pos, neg = lam > 0, lam < 0
            up[pos] = lam[pos] * (ub[pos] - v[pos])
            lo = np.zeros_like(v)
            lo[neg] = -lam[neg] * (v[neg] - lb[neg])
            return max(np.abs(up).max(initial=0.0), np.abs(lo).max(initial=0.0))

        nd = nlp.n_dyn
        c = max(
            comp(g[nd:], sol.lam_g[nd:], nlp.lbg[nd:], nlp.ubg[nd:]),
            comp(sol.w, sol.lam_x, nlp.lbx, nlp.ubx),
        )
        return float(max(stat, feas, c))

    def _kkt_system(self, sol: NLPSolution):
        """``K``, ``dF/dp`` and the residual ``F`` on the solution's active set."""
        nlp = self.nlp
        hess, jg, lwp, jgp, grad, g = (
            np.asarray(v) for v in nlp.derivatives(sol.w, sol.p, sol.lam_g)
        )
        ag, ax = sol.active_g, sol.active_x
        assert ag is not None and ax is not None and sol.bound_g is not None
        assert sol.bound_x is not None  # set by the active-set classification
        bound_rows = np.eye(nlp.nw)[ax]
        a = np.concatenate((jg[ag], bound_rows), axis=0)
        na = a.shape[0]
        k = np.block([[hess, a.T], [a, np.zeros((na, na))]])
        fp = np.concatenate((lwp, jgp[ag], np.zeros((int(ax.sum()), nlp.n_p))), axis=0)
        resid = np.concatenate(
            (grad.ravel() + sol.lam_x, g.ravel()[ag] - sol.bound_g[ag], sol.w[ax] - sol.bound_x[ax])
        )
        return k, fp, resid

    def _newton(self, sol: NLPSolution, steps: int = 4) -> NLPSolution | None:
        """Newton steps on the KKT conditions with ``sol``'s active set held fixed."""
        nlp = self.nlp
        ag, ax = sol.active_g, sol.active_x
        assert ag is not None and ax is not None  # set by the active-set classification
        lg, lx = sol.lam_g.copy(), sol.lam_x.copy()
        lg[~ag], lx[~ax] = 0.0, 0.0
        trial = NLPSolution(
            sol.w.copy(),
            lg,
            lx,
            sol.p,
            sol.status,
            sol.iterations,
            ag,
            ax,
            sol.bound_g,
            sol.bound_x,
        )
        nga = int(ag.sum())
        for _ in range(steps):
            k, _, resid = self._kkt_system(trial)
            if np.abs(resid).max() < 1e-13:
                break
            step = _dense_solve(k, -resid)
            if step is None:
                return None
            trial.w = trial.w + step[: nlp.nw]
            trial.lam_g[ag] += step[nlp.nw : nlp.nw + nga]
            trial.lam_x[ax] += step[nlp.nw + nga :]
        if not (np.isfinite(trial.w).all() and np.isfinite(trial.lam_g).all()):
            return None
        return trial

    def _polish(self, sol: NLPSolution, lower: np.ndarray, upper: np.ndarray) -> None:
        """Certify the active set: Newton on it, then primal-dual corrections.

        As :func:`lmpcil.mpc.polish.polish` for the QP: after Newton's method on the KKT
        conditions of the current active set, an active row whose multiplier has the wrong sign
        is dropped (the most wrong first), else the most violated inactive row is added, until
        the point is feasible (``rule.feas_tol``, relative) with multipliers of the right sign,
        for at most ``rule.polish_iters`` rounds. If no such point is found, the solver's is kept.
        """
        nlp, rule = self.nlp, self.nlp_config.active_set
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
            assert trial.active_g is not None and trial.active_x is not None
            assert trial.bound_g is not None and trial.bound_x is not None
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
            trial.active_g = np.concatenate((np.ones(nd, dtype=bool), act[: ng - nd]))
            trial.active_x = act[ng - nd :]
            trial.bound_g = np.concatenate((np.zeros(nd), bound[: ng - nd]))
            trial.bound_x = bound[ng - nd :]
            cur = trial

    def vjp(self, sol: NLPSolution, grad_w: np.ndarray) -> np.ndarray:
        """``(dw/dp)' grad_w`` by the implicit function theorem, shape (n_p,) = (x0, parameters)."""
        k, fp, _ = self._kkt_system(sol)
        rhs = np.concatenate((grad_w, np.zeros(k.shape[0] - self.nlp.nw)))
        a = _dense_solve(k, rhs)
        if a is None:  # singular KKT matrix (LICQ fails): least-squares adjoint
            a = (
                torch.linalg.lstsq(
                    torch.as_tensor(k), torch.as_tensor(rhs).unsqueeze(-1), driver="gelsd"
                )
                .solution.squeeze(-1)
                .numpy()
            )
        return -(a @ fp)

    def forward(self, x0, theta=None, runtime=None, warm=None) -> MPCResult:
        """As :class:`~lmpcil.mpc.LinearizedMPC`: ``warm`` (the previous call's result or its
        ``warm``) starts every element from that solution and its multipliers, shifted by one
        stage; without it every call starts cold (the zero-input rollout)."""
        dyn = self.problem.dynamics
        x0 = check_state(x0, dyn.nx, dyn.states)
        batch = x0.shape[0]
        p = self.parametrization.resolve(theta, batch, runtime)
        if batch == 0:
            return self._empty_result(x0, p)
        parts = [p[par.name].reshape(batch, par.size) for par in self.problem.parameters]
        params = torch.cat(parts, dim=1) if parts else torch.zeros(batch, 0, dtype=DTYPE)
        x0_np = x0.detach().numpy().astype(np.float64)
        par_np = params.detach().numpy().astype(np.float64)
        start = as_warm_start(warm)
        prev = start.solutions if start is not None and self.nlp_config.warm_start else None
        if prev is not None and len(prev) != batch:
            raise InvalidInputError(
                f"warm start has {len(prev)} solutions, the call's batch is {batch}"
            )
        sols = []
        for b in range(batch):
            sol = self.solve_one(x0_np[b], par_np[b], None if prev is None else prev[b])
            if sol.status not in ("solved", "solved_inaccurate"):
                self._raise(b, sol, x0_np[b])
            sols.append(sol)
        u, x = _NLPFunction.apply(x0, params, self, sols)
        nxt = WarmStart(u.detach(), x.detach(), solutions=sols)
        return MPCResult(u[:, 0], u, x, self._info(sols), nxt)

    def _empty_result(self, x0: torch.Tensor, p) -> MPCResult:
        """A call with a batch of 0: nothing to solve; empty answers and reports of the shapes
        a batch of ``B`` gets (``B = 0``), attached to ``x0`` and the parameters (empty
        gradients)."""
        n, nx, nu = self.horizon, self.problem.nx, self.problem.nu
        u, x = attached_zeros(x0, p, (0, n, nu), (0, n + 1, nx))
        active, slacks = {}, {}
        for grp in self.nlp.groups:
            k, r = len(grp.ks), grp.rows
            active[grp.name] = torch.zeros(0, k, r, dtype=torch.bool)
            if grp.slack is not None:
                slacks[grp.name] = torch.zeros(0, k, r, dtype=DTYPE)
        if slacks:
            slack = torch.cat([v.flatten(1) for v in slacks.values()], dim=1)
        else:
            slack = torch.zeros(0, n, dtype=DTYPE)
        info = MPCInfo(
            [],
            torch.zeros(0, dtype=torch.long),
            0,
            torch.zeros(0, dtype=DTYPE),
            active,
            slacks,
            slack,
            torch.zeros(0, dtype=DTYPE),
        )
        return MPCResult(u[:, 0], u, x, info, WarmStart(u.detach(), x.detach(), solutions=[]))

    def _raise(self, b: int, sol: NLPSolution, state: np.ndarray) -> None:
        pretty = ", ".join(
            f"{k}={v:.4g}"
            for k, v in zip(self.problem.dynamics.states, state.tolist(), strict=True)
        )
        msg = (
            f"NLP-MPC ({self.solver_name}) failed for batch element {b} with status "
            f"{sol.status!r} after {sol.iterations} iterations at state [{pretty}]"
        )
        if sol.status in _INFEASIBLE:
            hint = self._infeasible_hint()
            raise InfeasibleError(f"{msg}; {hint}", batch_index=b, state=state.tolist(), rows=[])
        raise SolverError(msg + "; try a larger max_iter or the other solver")

    def _infeasible_hint(self) -> str:
        hard = [c.name for c in self.problem.constraints if c.soft is None]
        return (
            f"the hard constraints ({', '.join(hard)}) cannot be met from this "
            "state; declare them soft=True to allow slack"
        )

    def _info(self, sols: list[NLPSolution]) -> MPCInfo:
        nlp, batch = self.nlp, len(sols)
        active, slacks = {}, {}
        for grp in nlp.groups:
            k, r = len(grp.ks), grp.rows
            masks = []
            for s in sols:
                if s.active_g is None:
                    m = np.zeros(k * r, dtype=bool)
                elif grp.x_idx is not None:
                    assert s.active_x is not None
                    m = s.active_x[grp.x_idx]
                else:
                    m = np.zeros(k * r, dtype=bool)
                    for side in grp.sides:
                        m = m | s.active_g[side]
                masks.append(m)
            active[grp.name] = torch.tensor(np.stack(masks)).reshape(batch, k, r)
            if grp.slack is not None:
                slacks[grp.name] = torch.tensor(
                    np.stack([s.w[grp.slack] for s in sols]), dtype=DTYPE
                ).reshape(batch, k, r)
        if slacks:
            slack = torch.cat([v.flatten(1) for v in slacks.values()], dim=1)
        else:
            slack = torch.zeros(batch, self.horizon, dtype=DTYPE)
        iters = [s.iterations for s in sols]
        return MPCInfo(
            [s.status for s in sols],
            torch.tensor(iters),
            max(iters),
            torch.zeros(batch, dtype=DTYPE),
            active,
            slacks,
            slack,
            torch.tensor([s.kkt_error for s in sols], dtype=DTYPE),
        )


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
        u = torch.tensor(np.stack(us), dtype=DTYPE)
        x = torch.tensor(np.stack(xs), dtype=DTYPE)
        x[:, 0] = x0.detach()
        return u, x

    @staticmethod
    def backward(ctx, grad_u, grad_x):
        layer, sols = ctx.layer, ctx.sols
        nlp = layer.nlp
        batch = len(sols)
        gu = grad_u if grad_u is not None else torch.zeros(batch, nlp.n, nlp.nu, dtype=DTYPE)
        gx = grad_x if grad_x is not None else torch.zeros(batch, nlp.n + 1, nlp.nx, dtype=DTYPE)
        gp = np.zeros((batch, nlp.n_p))
        for b, sol in enumerate(sols):
            gw = nlp.pack(gu[b].detach().numpy(), gx[b].detach().numpy())
            gp[b] = layer.vjp(sol, gw)
        gp_t = torch.tensor(gp, dtype=DTYPE)
        grad_x0 = gp_t[:, : nlp.nx] + gx[:, 0]
        return grad_x0, gp_t[:, nlp.nx :], None, None


__all__ = [
    "NLPMPC",
    "NLPSolution",
    "NLPTranscription",
    "NLP_SOLVERS",
    "MissingDependencyError",
    "import_casadi",
]
