"""The differentiable linearized QP-MPC layer for any declared problem.

``LinearizedMPC(problem, config)`` solves, per batch element and call, the QP obtained by
linearizing the declared :class:`~lmpcil.mpc.problem.MPCProblem` along a trajectory
``(xbar, ubar)`` (:mod:`lmpcil.mpc.linearize`) and eliminating the states
(:mod:`lmpcil.mpc.condense`), with a forward solver and a backward method of
:mod:`lmpcil.mpc.qp` (``kkt``: our active-set polish and implicit KKT adjoint), OSQP's adjoint
(``osqp``) or cvxpylayers (``cvxpylayers``).

Linearization point (real-time iteration)
-----------------------------------------
At each call the input sequence of the previous call is shifted by one step (last input
repeated) and the states with it, the first state replaced by the current one; the first call
(after :meth:`LinearizedMPC.reset`, or a change of batch size) rolls the model out from the
current state with zero input. With ``sqp_iters > 1`` the QP is re-linearized at its own
solution until ``max |w - wbar| < sqp_tol``: at that fixed point the solution is a KKT point
of the nonlinear MPC problem (single shooting, Gauss-Newton Hessian).

**The linearization point is treated as a constant of the QP.** Gradients are therefore exact
for the QP that produced the action (what the RTI policy really does); the dependence of the
linearization point on parameters and state (through earlier calls or the SQP iterations) is
not differentiated. In converged SQP mode this is the Gauss-Newton approximation of the NLP's
sensitivity.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch

from ._validate import DTYPE, check_option, check_state
from .backends import QPBackend, make_backend
from .condense import CompiledProblem, CondensedQP, condense
from .errors import InfeasibleError, InvalidInputError, SolverError, import_optional
from .linearize import rollout
from .problem import BoundParameters, MPCProblem, Parametrization
from .qp import ActiveSetRule, kkt_solve

DIFF_METHODS = ("kkt", "cvxpylayers", "osqp")


@dataclass(frozen=True)
class LayerConfig:
    """How :class:`LinearizedMPC` solves and differentiates (the problem is declared apart).

    Attributes
    ----------
    solver : str or None
        Forward QP solver: ``"daqp"`` (exact dual active set, called directly), ``"osqp"``
        (persistent, warm-started), ``"torch"`` (batched interior point in torch, on the
        tensors' device) or any other ``qpsolvers`` name. ``None`` (default): the fastest that
        certifies, DAQP (``lmpcil bench``), or OSQP with ``diff="osqp"``.
    solver_options : mapping
        Passed to the solver (e.g. ``{"eps_abs": 1e-8}`` for OSQP).
    diff : str
        Backward pass: ``"kkt"`` (ours), ``"cvxpylayers"`` or ``"osqp"`` (OSQP's adjoint).
    sqp_iters : int
        Maximal linearizations per call (1 = real-time iteration).
    sqp_tol : float
        SQP stops when the largest change of the linearization point is below this.
    warm_start : bool
        Linearize along the previous solution shifted (True) or always along zero input.
    warm_active_set : bool
        With ``diff="kkt"`` and a warm start: first try the previous call's active set shifted
        by one stage; where :func:`~lmpcil.mpc.qp.polish` certifies a KKT point from it within
        ``warm_rounds`` rounds, no solver runs (``info.solved_by``).
    warm_rounds : int
        Polish rounds allowed from the shifted active set before the solver is called.
    active_set : ActiveSetRule
        Thresholds used to read the active set off an iterative solver's solution.
    """

    solver: str | None = None
    solver_options: Mapping[str, float] = field(default_factory=dict)
    diff: str = "kkt"
    sqp_iters: int = 1
    sqp_tol: float = 1e-8
    warm_start: bool = True
    active_set: ActiveSetRule = field(default_factory=ActiveSetRule)
    warm_active_set: bool = True
    warm_rounds: int = 3

    def __post_init__(self) -> None:
        check_option(self.diff, DIFF_METHODS, "diff method")
        if self.warm_rounds < 1:
            raise InvalidInputError(f"warm_rounds must be >= 1, got {self.warm_rounds}")
        if self.sqp_iters < 1:
            raise InvalidInputError(f"sqp_iters must be >= 1, got {self.sqp_iters}")
        if self.solver is None:
            object.__setattr__(self, "solver", "osqp" if self.diff == "osqp" else "daqp")
        if self.diff == "osqp" and self.solver != "osqp":
            raise InvalidInputError(
                "diff='osqp' differentiates OSQP's own solution: use solver='osqp' with it "
                f"(got solver={self.solver!r}), or diff='kkt' for any solver"
            )


@dataclass
class MPCInfo:
    """Per-element solver report of one call (batch leading).

    ``status``: ``"solved"`` (KKT point certified to round-off), ``"solved_inaccurate"`` (the
    solver's answer, not certified) or the solver's status; ``iterations``: solver iterations
    of the last QP; ``sqp_iterations``: linearizations done; ``sqp_step``: last change of the
    linearization point; ``active``: constraint name -> (B, K, rows) mask of active rows;
    ``slacks``: soft constraint name -> (B, K, rows) slack; ``slack``: all soft rows' slacks
    (B, S) side by side (zeros (B, N) when no group is soft); ``kkt_error``: largest KKT
    violation of the QP; ``solved_by``: per element ``"warm_active_set"`` (the shifted active set
    of the previous call, certified by the polish: no solver ran), ``"solver"`` or
    ``"solver+daqp"`` (the solver's active set needed DAQP's to certify).
    ``info.active_<name>`` is ``active[name]`` flattened to (B, K * rows), e.g.
    ``info.active_accel`` (B, N) for a group ``accel`` of one row per stage.
    """

    status: list[str]
    iterations: torch.Tensor
    sqp_iterations: int
    sqp_step: torch.Tensor
    active: dict[str, torch.Tensor]
    slacks: dict[str, torch.Tensor]
    slack: torch.Tensor
    kkt_error: torch.Tensor
    solved_by: list[str] = field(default_factory=list)

    def __getattr__(self, name: str):
        if name.startswith("active_"):
            active = self.__dict__.get("active", {})
            group = name[len("active_") :]
            if group in active:
                return active[group].flatten(1)
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")


@dataclass
class MPCResult:
    """Output of a layer call: ``u0`` (B, nu), ``u`` (B, N, nu), ``x`` (B, N+1, nx), ``info``."""

    u0: torch.Tensor
    u: torch.Tensor
    x: torch.Tensor
    info: MPCInfo


class LinearizedMPC(torch.nn.Module):
    """Differentiable linearized QP-MPC of a declared problem: ``mpc(x0, theta, runtime)``.

    Parameters
    ----------
    problem : MPCProblem
        The declaration (:mod:`lmpcil.mpc.problem`).
    config : LayerConfig
        Solver, differentiation method, SQP and warm-start options.
    parametrization : Parametrization
        Re-assigns parameter kinds / fixes values (default: the declared kinds).

    Call
    ----
    ``x0``: (B, nx) current states (a (nx,) state is batch 1). ``theta``: dict of the learnable
    parameters (each (B, *shape) or (*shape)) or one (B, P) tensor in the order of
    ``self.parametrization.learnable`` (each flattened). ``runtime``: dict (or tensor) of the
    runtime parameters (not differentiated). Returns :class:`MPCResult`; ``u``, ``x`` (the
    QP's linear prediction) are differentiable w.r.t. ``theta`` and ``x0``.

    Raises
    ------
    InvalidInputError
        NaN/inf or wrongly shaped ``x0`` / ``theta`` / ``runtime``.
    InfeasibleError
        Hard constraints cannot be met (names batch index, state and rows).
    SolverError
        The QP solver failed for another reason.
    """

    def __init__(
        self,
        problem: MPCProblem,
        config: LayerConfig | None = None,
        parametrization: Parametrization | None = None,
    ):
        super().__init__()
        if not isinstance(problem, MPCProblem):
            raise InvalidInputError(
                f"LinearizedMPC needs an MPCProblem, got {type(problem).__name__}"
            )
        self.problem = problem
        self.layer_config = config or LayerConfig()
        if self.layer_config.diff == "cvxpylayers":
            soft = [c.name for c in problem.constraints if c.soft is not None]
            if soft:
                raise InvalidInputError(
                    "diff='cvxpylayers' supports hard constraints only, but "
                    f"{', '.join(repr(n) for n in soft)} are soft; use diff='kkt' with soft "
                    "constraints"
                )
            import_optional("cvxpylayers.torch", "cvxpylayers", "diff='cvxpylayers'")
        self.compiled = CompiledProblem(problem)
        self.parametrization: BoundParameters = (parametrization or Parametrization()).bind(
            problem.parameters
        )
        opts = dict(self.layer_config.solver_options)
        if self.layer_config.diff == "osqp":
            opts.setdefault("eps_abs", 1e-10)
            opts.setdefault("eps_rel", 1e-10)
            opts.setdefault("max_iter", 400_000)
        solver = self.layer_config.solver
        assert solver is not None  # LayerConfig.__post_init__ picks the default
        self.backend: QPBackend = make_backend(solver, **opts)
        self._cvx: Any = None
        self._prev_u: torch.Tensor | None = None
        self._prev_x: torch.Tensor | None = None
        self._prev_active: tuple[torch.Tensor, torch.Tensor] | None = None
        self.last_linearization: tuple[torch.Tensor, torch.Tensor] | None = None
        self._guess_u: torch.Tensor | None = None

    @property
    def horizon(self) -> int:
        """``N``."""
        return self.problem.horizon

    def reset(self) -> None:
        """Forget the warm start (next call linearizes along zero input)."""
        self._prev_u = self._prev_x = None
        self._prev_active = None
        self._guess_u = None
        self.backend.reset()

    def set_initial_guess(self, u) -> None:
        """Linearize the next call along the inputs ``u`` (B, N, nu) from its own ``x0``
        (instead of zero input after :meth:`reset`, or the shifted previous solution): a warm
        start from outside, e.g. a demonstration's recent inputs. Used once."""
        u = torch.as_tensor(u, dtype=DTYPE)
        want = (self.horizon, self.problem.nu)
        if u.ndim != 3 or tuple(u.shape[1:]) != want or not bool(torch.isfinite(u).all()):
            raise InvalidInputError(
                f"initial guess must be a finite (batch, {want[0]}, "
                f"{want[1]}) tensor of inputs, got {tuple(u.shape)}"
            )
        self._guess_u = u.detach()

    def resolve(self, x0, theta=None, runtime=None):
        """``(x0 (B, nx), parameter values)`` of a call, checked."""
        dyn = self.problem.dynamics
        x0 = check_state(x0, dyn.nx, dyn.states)
        p = self.parametrization.resolve(theta, x0.shape[0], runtime, device=x0.device)
        return x0, p

    def linearization_point(self, x0: torch.Tensor, p) -> tuple[torch.Tensor, torch.Tensor]:
        """``(xbar, ubar)`` of shapes (B, N, nx), (B, N, nu), constants (no autograd)."""
        batch, n = x0.shape[0], self.horizon
        x0 = x0.detach()
        prev, guess = self._prev_u, self._guess_u
        if guess is None and (
            self.layer_config.warm_start
            and prev is not None
            and prev.shape[0] == batch
            and self._prev_x is not None
        ):
            ubar = torch.cat((prev[:, 1:], prev[:, -1:]), dim=1)
            xbar = torch.cat((x0.unsqueeze(1), self._prev_x[:, 2:]), dim=1)
            return xbar, ubar
        if guess is None:  # cold start: along zero input
            ubar = torch.zeros(batch, n, self.problem.nu, dtype=DTYPE, device=x0.device)
        elif guess.shape[0] != batch:
            self._guess_u = None  # refused: not kept for a later call
            raise InvalidInputError(
                f"initial guess has batch {guess.shape[0]}, the call {batch}; set it again "
                "with the call's batch"
            )
        else:
            ubar = guess.to(x0.device)
        with torch.no_grad():
            xbar = rollout(
                self.problem.dynamics, x0, ubar[:, :-1], {k: v.detach() for k, v in p.items()}
            )
        return xbar, ubar

    def condense(self, x0, xbar, ubar, p) -> CondensedQP:
        """The condensed QP at the linearization point ``(xbar, ubar)``."""
        return condense(self.compiled, x0, xbar, ubar, p)

    def _active_guess(self, batch: int):
        """The previous call's active set shifted by one stage, or None."""
        cfg, prev = self.layer_config, self._prev_active
        if not (cfg.warm_active_set and cfg.warm_start) or prev is None:
            return None
        if prev[0].shape[0] != batch or self._prev_u is None:
            return None
        perm = self.compiled.shift_perm.to(prev[0].device)
        return prev[0][:, perm], prev[1][:, perm]

    def _solve_qp(self, qp: CondensedQP, guess=None):
        cfg = self.layer_config
        if cfg.diff == "kkt":
            v, _, info = kkt_solve(
                self.backend,
                qp.H,
                qp.g,
                qp.C,
                qp.lower,
                qp.upper,
                cfg.active_set,
                guess,
                cfg.warm_rounds,
            )
            return v, info
        if cfg.diff == "osqp":
            from .diff.osqp_adjoint import osqp_adjoint_solve

            return osqp_adjoint_solve(self.backend, qp, cfg.active_set)  # type: ignore[arg-type]
        from .diff.cvxpylayers import CvxpyQP

        if self._cvx is None or not self._cvx.matches(qp):
            self._cvx = CvxpyQP(qp.H.shape[-1], qp.C.shape[1])
        return self._cvx(qp, cfg.active_set)

    def forward(self, x0, theta=None, runtime=None) -> MPCResult:
        x0, p = self.resolve(x0, theta, runtime)
        return self.solve(x0, p)

    def solve(self, x0: torch.Tensor, p) -> MPCResult:
        """Solve from checked ``x0`` (B, nx) and resolved parameter values ``p``."""
        cfg, cp = self.layer_config, self.compiled
        if cp.device != x0.device:  # the constant tables follow the data
            cp.to(x0.device)
        batch, n, nu = x0.shape[0], self.horizon, self.problem.nu
        xbar, ubar = self.linearization_point(x0, p)
        self._guess_u = None  # an initial guess serves one call
        step = torch.full((batch,), float("inf"), dtype=DTYPE, device=x0.device)
        guess = self._active_guess(batch)
        for it in range(cfg.sqp_iters):
            qp = self.condense(x0, xbar, ubar, p)
            v, qinfo = self._solve_qp(qp, guess)
            if cfg.warm_active_set:
                guess = (qinfo.at_lower, qinfo.at_upper)  # next SQP iteration: same point
            self._raise_if_infeasible(qinfo.status, qinfo.raw, x0, qp.row_names)
            u = v[:, : cp.n_u].reshape(batch, n, nu)
            x = qp.z + (qp.G @ v[:, : cp.n_u].unsqueeze(1).unsqueeze(-1)).squeeze(-1)
            # Step of the linearization point: inputs and states (in their own units).
            step = torch.maximum(
                (u.detach() - ubar).abs().amax(dim=(1, 2)),
                (x[:, :n].detach() - xbar).abs().amax(dim=(1, 2)),
            )
            if it + 1 < cfg.sqp_iters and bool((step > cfg.sqp_tol).any()):
                ubar, xbar = u.detach(), x[:, :n].detach()
            else:
                break
        self.last_linearization = (xbar, ubar)  # of the QP that produced this answer
        self._prev_u, self._prev_x = u.detach(), x.detach()
        self._prev_active = (qinfo.at_lower, qinfo.at_upper)
        info = self._make_info(qinfo, v.detach(), it + 1, step)
        return MPCResult(u[:, 0], u, x, info)

    def _make_info(self, qinfo, v, sqp_iterations: int, step) -> MPCInfo:
        cp = self.compiled
        act = qinfo.at_lower | qinfo.at_upper
        batch = act.shape[0]
        active, slacks = {}, {}
        for grp in cp.groups:
            name, k, r = grp.con.name, len(grp.ks), grp.rows
            sl = cp.row_slices[name]
            mask = act[:, sl[0]]
            if len(sl) == 2:
                mask = mask | act[:, sl[1]]
                slacks[name] = v[:, cp.slack_slices[name]].reshape(batch, k, r)
            active[name] = mask.reshape(batch, k, r)
        if slacks:
            slack = torch.cat([s.flatten(1) for s in slacks.values()], dim=1)
        else:
            slack = torch.zeros(batch, self.horizon, dtype=v.dtype, device=v.device)
        by = list(qinfo.solved_by) if qinfo.solved_by else ["solver"] * batch
        return MPCInfo(
            qinfo.status,
            qinfo.iterations,
            sqp_iterations,
            step,
            active,
            slacks,
            slack,
            qinfo.kkt_error,
            by,
        )

    def _raise_if_infeasible(self, status, raw, x0, row_names) -> None:
        bad = [i for i, s in enumerate(status) if s not in ("solved", "solved_inaccurate")]
        if not bad:
            return
        b = bad[0]
        rows = []
        if raw is not None and raw.infeasible_rows and len(raw.infeasible_rows[b]):
            rows = [row_names[i] for i in raw.infeasible_rows[b]]
        state = x0[b].detach().tolist()
        pretty = ", ".join(
            f"{k}={v:.4g}" for k, v in zip(self.problem.dynamics.states, state, strict=True)
        )
        self.reset()
        if status[b] != "infeasible":
            raise SolverError(
                f"MPC QP not solved for batch element {b} (solver status {status[b]!r}) at "
                f"state [{pretty}]; try a larger solver max_iter or another solver "
                "(solver='daqp')"
            )
        hard = [g.con.name for g in self.compiled.groups if g.soft is None]
        raise InfeasibleError(
            f"MPC QP infeasible for batch element {b} (of {len(bad)} failing) at state [{pretty}]"
            f"{'; rows in the infeasibility certificate: ' + ', '.join(rows) if rows else ''}. "
            f"The hard constraints ({', '.join(hard)}) cannot be met from this state; "
            f"{self._soft_hint()}",
            batch_index=b,
            state=state,
            rows=rows,
        )

    def _soft_hint(self) -> str:
        return "declare the constraint groups soft=True to allow slack."


__all__ = ["DIFF_METHODS", "LayerConfig", "LinearizedMPC", "MPCInfo", "MPCResult"]
