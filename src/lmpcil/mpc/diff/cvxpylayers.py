"""The condensed MPC QP as a DPP cvxpy problem, differentiated by cvxpylayers (reference).

``1/2 v'Hv`` is written ``1/2 ||L' v||^2`` with ``H = L L'`` (Cholesky, in torch, so gradients
reach ``H``): a parameter times a variable keeps the problem DPP. Infinite bounds are replaced
by ``+-1e6`` (never active in this problem). cvxpylayers returns no duals here, so the active
set in ``info`` is read off the slacks only.
"""

from __future__ import annotations

import torch

from ..backends.base import RawSolution
from ..errors import import_optional
from ..kkt import optimality_error
from ..polish import ActiveSetRule
from ..qp import QPInfo

BIG = 1e6
DEFAULT_SOLVER_ARGS = {"solve_method": "Clarabel", "mode": "dense"}


class CvxpyQP:
    """A cvxpylayers layer for QPs with ``n`` variables and ``m`` two-sided rows."""

    def __init__(self, n: int, m: int, solver_args: dict | None = None):
        cp = import_optional("cvxpy", "cvxpylayers", "diff='cvxpylayers'")
        CvxpyLayer = import_optional(
            "cvxpylayers.torch", "cvxpylayers", "diff='cvxpylayers'"
        ).CvxpyLayer

        self.n, self.m = n, m
        v = cp.Variable(n)
        lt, g = cp.Parameter((n, n)), cp.Parameter(n)
        c, lo, up = cp.Parameter((m, n)), cp.Parameter(m), cp.Parameter(m)
        problem = cp.Problem(
            cp.Minimize(0.5 * cp.sum_squares(lt @ v) + g @ v), [c @ v <= up, c @ v >= lo]
        )
        if not problem.is_dpp():  # pragma: no cover - a construction invariant
            raise RuntimeError("internal: the condensed QP is not DPP")
        self.layer = CvxpyLayer(problem, parameters=[lt, g, c, lo, up], variables=[v])
        self.solver_args = {**DEFAULT_SOLVER_ARGS, **(solver_args or {})}

    def matches(self, qp) -> bool:
        """Whether this layer fits the shapes of ``qp``."""
        return qp.H.shape[-1] == self.n and qp.C.shape[1] == self.m

    def __call__(self, qp, rule: ActiveSetRule):
        """Solve ``qp`` (batched); returns ``(v, QPInfo)``."""
        lt = torch.linalg.cholesky(qp.H).transpose(-1, -2)
        lo = torch.clamp(qp.lower, min=-BIG)
        up = torch.clamp(qp.upper, max=BIG)
        args = self.solver_args
        needs_grad = torch.is_grad_enabled() and any(
            t.requires_grad for t in (lt, qp.g, qp.C, lo, up)
        )
        if not needs_grad:  # diffcp's solve-only path hands every option to the solver
            args = {k: v for k, v in args.items() if k != "mode"}
        (v,) = self.layer(lt, qp.g, qp.C, lo, up, solver_args=args)
        with torch.no_grad():
            cv = (qp.C @ v.unsqueeze(-1)).squeeze(-1)
            tol = 1e-6
            at_up = (qp.upper - cv) < tol * torch.clamp(qp.upper.abs(), min=1.0)
            at_lo = (cv - qp.lower) < tol * torch.clamp(qp.lower.abs(), min=1.0)
            y = torch.zeros_like(qp.lower)
            err = optimality_error(v, y, qp.H, qp.g, qp.C, qp.lower, qp.upper)
        batch = v.shape[0]
        status = ["solved" if torch.isfinite(v[b]).all() else "failed" for b in range(batch)]
        raw = RawSolution(v.detach().numpy(), y.numpy(), status, torch.zeros(batch).numpy())
        info = QPInfo(
            status,
            torch.zeros(batch, dtype=torch.long),
            at_lo,
            at_up,
            torch.zeros(batch, dtype=torch.bool),
            err,
            raw,
        )
        return v, info
