"""Backward through OSQP's own adjoint derivative (``adjoint_derivative_compute``).

A cross-check of the ``kkt`` backward: OSQP solves each QP anew (tight tolerances, fresh solver
objects kept with the autograd node, so a later solve cannot overwrite them before the
backward pass) and its adjoint gives the gradients w.r.t. ``P``, ``q``, ``A``, ``l`` and ``u``.
The forward solution is OSQP's, not polished: it differs from the ``kkt`` one by the solver
tolerance.
"""

from __future__ import annotations

import numpy as np
import torch

from ..backends.solvers import OSQPBackend
from ..errors import SolverError
from ..kkt import optimality_error
from ..polish import ActiveSetRule
from ..qp import QPInfo


class OSQPAdjointFunction(torch.autograd.Function):
    """``forward(H, g, C, lower, upper, backend, rule, info_out) -> v``; OSQP adjoint backward."""

    @staticmethod
    def forward(ctx, H, g, C, lower, upper, backend, rule, info_out):
        fresh = OSQPBackend(persistent=False, **backend.settings)
        raw = fresh.solve(*(t.detach().numpy() for t in (H, g, C, lower, upper)))
        v = torch.as_tensor(raw.x, dtype=H.dtype)
        y = torch.as_tensor(raw.y, dtype=H.dtype)
        cv = (C @ v.unsqueeze(-1)).squeeze(-1)
        at_lo, at_up = rule.classify(cv, y, lower, upper)
        err = optimality_error(v, y, H, g, C, lower, upper)
        info_out.append(
            QPInfo(
                raw.status,
                torch.as_tensor(raw.iterations),
                at_lo,
                at_up,
                torch.zeros(len(raw.status), dtype=torch.bool),
                err,
                raw,
            )
        )
        ctx.solvers = raw.solvers
        ctx.status = raw.status
        return v

    @staticmethod
    def backward(ctx, grad_v):
        grads = {k: [] for k in ("H", "g", "C", "l", "u")}
        for b, solver in enumerate(ctx.solvers):
            if ctx.status[b] != "solved":
                raise SolverError(f"osqp backward: element {b} not solved ({ctx.status[b]})")
            solver.adjoint_derivative_compute(
                dx=grad_v[b].detach().numpy().copy(), dy=np.zeros(solver.m)
            )
            dP, dA = solver.adjoint_derivative_get_mat(as_dense=True, dP_as_triu=False)
            dq, dl, du = solver.adjoint_derivative_get_vec()
            for key, val in zip(grads, (dP, dq, dA, dl, du), strict=True):
                grads[key].append(torch.as_tensor(np.asarray(val), dtype=grad_v.dtype))
        out = [torch.stack(grads[k]) for k in ("H", "g", "C", "l", "u")]
        return (*out, None, None, None)


def osqp_adjoint_solve(backend: OSQPBackend, qp, rule: ActiveSetRule):
    """Solve ``qp`` (a :class:`~lmpcil.mpc.CondensedQP`) with OSQP; returns ``(v, QPInfo)``."""
    info_out: list[QPInfo] = []
    v = OSQPAdjointFunction.apply(qp.H, qp.g, qp.C, qp.lower, qp.upper, backend, rule, info_out)
    return v, info_out[0]
