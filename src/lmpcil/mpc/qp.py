"""Batched dense QPs: solver backends, active-set polish and the implicit (KKT) backward pass.

The problem, per batch element ``b`` (all tensors float64, batch leading)::

    minimize    1/2 v' H v + g' v          H: (B, n, n) symmetric positive definite, g: (B, n)
    subject to  l <= C v <= u              C: (B, m, n), l, u: (B, m) (entries may be -inf/+inf)

Duals ``y`` (B, m) follow OSQP's sign convention: ``y_i > 0`` when the upper bound of row ``i``
is active, ``y_i < 0`` when the lower bound is; the Lagrangian stationarity is
``H v + g + C' y = 0``.

Active set
----------
The derivative of the solution is taken on the *active set* of the solution, found by the rule
:class:`ActiveSetRule` (named thresholds, documented there), then made exact by
:func:`polish`: the equality-constrained QP on that set is solved directly (a batched dense
KKT solve, to machine precision), and the set is corrected primal-dual style (add violated
rows, drop rows with a dual of the wrong sign) until the KKT conditions hold to round-off.
The solution handed to the user is this polished one, so the gradient is exact for the QP that
was solved.

Backward (``kkt``)
------------------
One KKT residual :func:`kkt_residual` serves the polish, the diagnostics
(:func:`optimality_error`) and the backward pass: with ``z = (v, y)`` and ``F(z; H, g, C, l, u)``
the residual on the active set, ``dz/dtheta = -(dF/dz)^{-1} dF/dtheta``; the backward pass
solves one (symmetric) system ``K lam = -grad_z`` and returns ``lam' dF/dtheta`` by a
vector-Jacobian product of the same residual.

Forward solvers live in :mod:`lmpcil.mpc.backends` (DAQP, OSQP, any qpsolvers name, a torch
interior point); the cross-check backward methods (OSQP's adjoint, cvxpylayers), which use
this module, in :mod:`lmpcil.mpc.diff`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .backends.base import QPBackend, RawSolution
from .backends.solvers import DAQPBackend
from .errors import SolverError
from .ops import numpy_fast_path


@dataclass(frozen=True)
class ActiveSetRule:
    """How a row is classified as active at a solution returned by an iterative solver.

    Row ``i`` is taken as active at its upper (lower) bound when its dual is positive
    (negative) with ``|y_i| > dual_tol * max(1, max_j |y_j|)`` **and** its slack to that
    bound is below ``primal_tol * max(1, |bound_i|)``. A row with zero dual at its bound
    (weakly active) is inactive, which gives the one-sided derivative in which that row
    leaves the bound. The guess is then corrected by :func:`polish`, so these thresholds only
    need to separate the solver's accuracy (about ``eps``) from true values.

    Attributes
    ----------
    dual_tol : float
        Relative dual threshold (default 1e-6, above OSQP's dual noise at ``eps = 1e-7``).
    primal_tol : float
        Relative slack threshold (default 1e-5).
    polish_iters : int
        Maximal primal-dual corrections of the active set in :func:`polish`.
    feas_tol : float
        Relative primal feasibility tolerance accepted after polishing.
    """

    dual_tol: float = 1e-6
    primal_tol: float = 1e-5
    polish_iters: int = 20
    feas_tol: float = 1e-9

    def classify(self, cv, y, lower, upper):
        """Masks ``(at_lower, at_upper)`` (B, m) of the rows active at the given solution."""
        scale = torch.clamp(y.abs().amax(dim=-1, keepdim=True), min=1.0)
        strong = y.abs() > self.dual_tol * scale
        slack_up = (upper - cv) <= self.primal_tol * torch.clamp(upper.abs(), min=1.0)
        slack_lo = (cv - lower) <= self.primal_tol * torch.clamp(lower.abs(), min=1.0)
        at_upper = strong & (y > 0) & slack_up & torch.isfinite(upper)
        at_lower = strong & (y < 0) & slack_lo & torch.isfinite(lower)
        return at_lower, at_upper


def _active_bound(lower, upper, at_lower, at_upper):
    zero = torch.zeros_like(lower)
    return torch.where(at_upper, upper, torch.where(at_lower, lower, zero))


def kkt_residual(v, y, H, g, C, lower, upper, at_lower, at_upper):
    """KKT residual on a given active set, ``(B, n + m)``.

    ``F1 = H v + g + C' (a * y)`` (stationarity) and
    ``F2 = a * (C v - b) - (1 - a) * y`` (active rows hold with equality, inactive duals are
    zero), where ``a`` marks the active rows and ``b`` is the active bound. Differentiable in
    every argument.
    """
    active = (at_lower | at_upper).to(v.dtype)
    b = _active_bound(lower, upper, at_lower, at_upper)
    f1 = (
        (H @ v.unsqueeze(-1)).squeeze(-1)
        + g
        + (C.transpose(-1, -2) @ (active * y).unsqueeze(-1)).squeeze(-1)
    )
    f2 = active * ((C @ v.unsqueeze(-1)).squeeze(-1) - b) - (1.0 - active) * y
    return torch.cat((f1, f2), dim=-1)


def kkt_residual_vjp(v, y, lam_v, lam_y, at_lower, at_upper, needed=(True,) * 5):
    """``lam' dF/d(H, g, C, lower, upper)`` of :func:`kkt_residual` in closed form.

    With ``a`` the active mask and ``lam = (lam_v, lam_y)``: ``dH = lam_v v'``, ``dg = lam_v``,
    ``dC = (a y) lam_v' + (a lam_y) v'``, ``d lower = -lam_y`` on rows active at their lower
    bound, ``d upper = -lam_y`` on rows active at their upper bound (zero elsewhere). The same
    numbers as autograd through the residual (tested), without building that graph.
    ``needed``: which of the five to compute (the others are None).
    """
    act = (at_lower | at_upper).to(v.dtype)
    out = [None] * 5
    if needed[0]:
        out[0] = lam_v.unsqueeze(-1) * v.unsqueeze(-2)
    if needed[1]:
        out[1] = lam_v
    if needed[2]:
        out[2] = (act * y).unsqueeze(-1) * lam_v.unsqueeze(-2) + (act * lam_y).unsqueeze(
            -1
        ) * v.unsqueeze(-2)
    if needed[3]:
        out[3] = -lam_y * (at_lower & ~at_upper).to(v.dtype)
    if needed[4]:
        out[4] = -lam_y * at_upper.to(v.dtype)
    return out


def kkt_matrix(H, C, at_lower, at_upper):
    """The symmetric Jacobian ``dF/dz`` of :func:`kkt_residual`, ``(B, n + m, n + m)``."""
    active = (at_lower | at_upper).to(H.dtype)
    ca = active.unsqueeze(-1) * C
    top = torch.cat((H, ca.transpose(-1, -2)), dim=-1)
    bottom = torch.cat((ca, torch.diag_embed(active - 1.0)), dim=-1)
    return torch.cat((top, bottom), dim=-2)


def optimality_error(v, y, H, g, C, lower, upper):
    """Largest violation of the full KKT conditions (no active set needed), per element (B,).

    Max of: stationarity ``|H v + g + C'y|``, primal infeasibility of ``l <= C v <= u``, dual
    sign (``|y_i|`` where it pushes on a side without a bound: ``y_i > 0`` needs a finite
    upper bound, ``y_i < 0`` a finite lower one) and complementarity ``|y_i| * slack_i``.
    float64 CPU tensors without autograd are evaluated in NumPy (the same formulas).
    """
    if numpy_fast_path(v, y, H, g, C, lower, upper):
        return torch.from_numpy(
            _optimality_error_numpy(*(t.detach().numpy() for t in (v, y, H, g, C, lower, upper)))
        )
    cv = (C @ v.unsqueeze(-1)).squeeze(-1)
    stat = (
        (H @ v.unsqueeze(-1)).squeeze(-1) + g + (C.transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1)
    )
    infeas = torch.clamp(torch.maximum(cv - upper, lower - cv), min=0.0)
    pos, neg = torch.clamp(y, min=0.0), torch.clamp(-y, min=0.0)
    fin_u, fin_l = torch.isfinite(upper), torch.isfinite(lower)
    zero = torch.zeros_like(cv)
    # a multiplier pushing on a side that has no bound is a dual-sign violation of its size
    sign = torch.maximum(torch.where(fin_u, zero, pos), torch.where(fin_l, zero, neg))
    comp_up = pos * torch.where(fin_u, upper - cv, zero).abs()
    comp_lo = neg * torch.where(fin_l, cv - lower, zero).abs()
    parts = [
        stat.abs().amax(-1),
        infeas.amax(-1),
        sign.amax(-1),
        comp_up.amax(-1),
        comp_lo.amax(-1),
    ]
    return torch.stack(parts, dim=-1).amax(-1)


def _optimality_error_numpy(v, y, H, g, C, lower, upper):
    """:func:`optimality_error` on NumPy arrays."""
    cv = np.einsum("bij,bj->bi", C, v)
    stat = np.einsum("bij,bj->bi", H, v) + g + np.einsum("bji,bj->bi", C, y)
    with np.errstate(invalid="ignore"):
        infeas = np.maximum(np.maximum(cv - upper, lower - cv), 0.0)
    pos, neg = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    fin_u, fin_l = np.isfinite(upper), np.isfinite(lower)
    sign = np.maximum(np.where(fin_u, 0.0, pos), np.where(fin_l, 0.0, neg))
    comp_up = pos * np.abs(np.where(fin_u, upper - cv, 0.0))
    comp_lo = neg * np.abs(np.where(fin_l, cv - lower, 0.0))
    parts = [np.abs(stat).max(-1, initial=0.0)]
    parts += [a.max(-1, initial=0.0) for a in (infeas, sign, comp_up, comp_lo)]
    return np.maximum.reduce(parts)


def reduced_kkt_solve(H, C, active, top, bottom):
    """Solve the KKT system of :func:`kkt_matrix` with only the active rows, batched.

    ``[[H, C_A'], [C_A, 0]] [x; y_A] = [top; bottom_A]`` and ``y_i = -bottom_i`` on inactive
    rows (which the full system's ``-y_i = bottom_i`` gives; callers pass zeros there). The
    active rows of every element are gathered to the front and padded to the batch's largest
    active count ``k`` (padding rows: ``-y = 0``), so the LU factors ``(n + k)`` instead of
    ``(n + m)`` unknowns: at N = 20 with 3 N rows, 20 + k against 80. Returns ``(x, y, info)``
    with ``y`` (B, m) and ``info`` (B,) nonzero where the system is singular. One step of
    iterative refinement with the same LU factors brings the residual to round-off. float64
    CPU tensors without autograd are solved in NumPy (:func:`reduced_kkt_solve_numpy`).
    """
    if numpy_fast_path(H, C, top, bottom):
        out = reduced_kkt_solve_numpy(*(t.detach().numpy() for t in (H, C, active, top, bottom)))
        return tuple(torch.from_numpy(o) for o in out)
    batch, m, n = C.shape
    k = int(active.sum(-1).max()) if m else 0
    if k == 0:
        x, info = torch.linalg.solve_ex(H, top)
        return x, -bottom * (~active), info
    order = torch.sort((~active).to(torch.uint8), dim=-1, stable=True).indices[:, :k]
    real = torch.gather(active, 1, order)
    realf = real.to(H.dtype)
    ca = torch.gather(C, 1, order.unsqueeze(-1).expand(batch, k, n)) * realf.unsqueeze(-1)
    kkt = torch.cat(
        (
            torch.cat((H, ca.transpose(-1, -2)), dim=-1),
            torch.cat((ca, torch.diag_embed(realf - 1.0)), dim=-1),
        ),
        dim=-2,
    )
    rhs = torch.cat((top, torch.gather(bottom, 1, order) * realf), dim=-1).unsqueeze(-1)
    lu, piv, info = torch.linalg.lu_factor_ex(kkt)
    z = torch.linalg.lu_solve(lu, piv, rhs)
    # one step of iterative refinement with the same factors: residuals to round-off
    z = (z + torch.linalg.lu_solve(lu, piv, rhs - kkt @ z)).squeeze(-1)
    y = (-bottom * (~active)).scatter(
        1, order, z[:, n:] * realf + torch.gather(-bottom * (~active), 1, order) * (1.0 - realf)
    )
    return z[:, :n], y, info


def solve_on_active_set(H, g, C, lower, upper, at_lower, at_upper):
    """Exact solution ``(v, y)`` of the equality-constrained QP on the given active set.

    Only the active rows enter the factorization (:func:`reduced_kkt_solve`). Elements whose
    KKT matrix is singular (active rows linearly dependent: LICQ fails) come back as NaN.
    """
    active = at_lower | at_upper
    b = _active_bound(lower, upper, at_lower, at_upper)
    v, y, info = reduced_kkt_solve(H, C, active, -g, active.to(H.dtype) * b)
    singular = info != 0
    if singular.any():
        nan = float("nan")
        v = torch.where(singular.unsqueeze(-1), torch.full_like(v, nan), v)
        y = torch.where(singular.unsqueeze(-1), torch.full_like(y, nan), y)
    return v, y


#: A certified point meets stationarity (and, certified by least-squares multipliers, the full
#: KKT conditions) to this relative accuracy of the problem's scale: round-off.
LSQ_CERTIFY_TOL = 1e-9


def polish(H, g, C, lower, upper, at_lower, at_upper, rule: ActiveSetRule):
    """Make a solver's solution exact by a primal-dual active-set correction.

    Each round solves the equality-constrained QP on the current set (batched); an element is
    done when that solution is primal feasible and every active dual has the sign of its bound.
    Otherwise one row changes per round: the row whose dual has the most wrong sign is dropped,
    or, if none, the most violated row is added (at the violated bound, its other flag
    cleared). Returns ``(v, y, at_lower, at_upper, converged)``; ``converged`` (B,) is False
    where no KKT point was certified within ``rule.polish_iters`` rounds or the active rows
    were dependent.

    float64 CPU tensors without autograd run the same algorithm in NumPy
    (:func:`polish_numpy`: a torch operator's dispatch costs several microseconds, NumPy's a
    fraction of that, and a round is some fifty operations on tiny arrays); other tensors (a
    GPU, float32) run it in torch.
    """
    if numpy_fast_path(H, g, C, lower, upper):
        h, gg, c, lo, up, a_lo, a_up = (
            t.detach().numpy() for t in (H, g, C, lower, upper, at_lower, at_upper)
        )
        out = polish_numpy(h, gg, c, lo, up, a_lo, a_up, rule)
        return tuple(torch.from_numpy(o) for o in out)
    return polish_torch(H, g, C, lower, upper, at_lower, at_upper, rule)


def _lu_solve_batch(kkt: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``kkt z = rhs`` for a batch (``(B, s, s)``, ``(B, s)``) by LU, with one step of
    iterative refinement where the residual is above round-off; ``info`` (B,) nonzero where
    the matrix is singular (those ``z`` are NaN). The batch is solved together; only when
    LAPACK reports a singular element are the elements solved one by one to find it."""
    batch = kkt.shape[0]
    info = np.zeros(batch, dtype=np.int64)
    try:
        z = np.linalg.solve(kkt, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        z = np.full(rhs.shape, np.nan)
        for b in range(batch):
            try:
                z[b] = np.linalg.solve(kkt[b], rhs[b])
            except np.linalg.LinAlgError:
                info[b] = 1
    ok = info == 0
    res = rhs - np.einsum("bij,bj->bi", kkt, np.where(ok[:, None], z, 0.0))
    scale = np.maximum(np.abs(rhs).max(-1, initial=0.0), 1.0)
    need = ok & (np.abs(res).max(-1, initial=0.0) > 1e-13 * scale)
    if need.any():
        idx = np.nonzero(need)[0]
        z[idx] += np.linalg.solve(kkt[idx], res[idx][..., None])[..., 0]
    return z, info


def reduced_kkt_solve_numpy(H, C, active, top, bottom):
    """:func:`reduced_kkt_solve` on NumPy arrays (the same reduction to the active rows).

    The elements are solved in groups of similar active counts (``0``, ``<= 2``, ``<= 4``,
    ``<= 8``, ...), each padded to its own largest count rather than the batch's: in a batch
    most elements have few active rows (at N = 40, batch 128, median 0 and at most 20), so the
    factorized systems are mostly ``n`` instead of ``n + max k``."""
    batch, m = C.shape[0], C.shape[1]
    counts = active.sum(-1) if m else np.zeros(batch, dtype=np.int64)
    group = np.where(counts == 0, 0, np.ceil(np.log2(np.maximum(counts, 1))).astype(np.int64) + 1)
    kinds = np.unique(group)
    if len(kinds) == 1:
        return _reduced_kkt_solve_numpy(H, C, active, top, bottom)
    x = np.empty_like(top)
    y = np.empty_like(bottom)
    info = np.zeros(batch, dtype=np.int64)
    for kind in kinds:
        idx = np.nonzero(group == kind)[0]
        x[idx], y[idx], info[idx] = _reduced_kkt_solve_numpy(
            H[idx], C[idx], active[idx], top[idx], bottom[idx]
        )
    return x, y, info


def _reduced_kkt_solve_numpy(H, C, active, top, bottom):
    batch, m, n = C.shape
    k = int(active.sum(-1).max()) if m else 0
    inactive_y = -bottom * (~active)
    if k == 0:
        z, info = _lu_solve_batch(H, top)
        return z, inactive_y, info
    order = np.argsort(~active, axis=-1, kind="stable")[:, :k]
    realf = np.take_along_axis(active, order, 1).astype(H.dtype)
    ca = np.take_along_axis(C, order[..., None], 1) * realf[..., None]
    kkt = np.empty((batch, n + k, n + k))
    kkt[:, :n, :n] = H
    kkt[:, :n, n:] = ca.transpose(0, 2, 1)
    kkt[:, n:, :n] = ca
    kkt[:, n:, n:] = 0.0
    diag = np.arange(k)
    kkt[:, n + diag, n + diag] = realf - 1.0
    rhs = np.concatenate((top, np.take_along_axis(bottom, order, 1) * realf), axis=-1)
    z, info = _lu_solve_batch(kkt, rhs)
    y = inactive_y.copy()
    keep = np.take_along_axis(inactive_y, order, 1) * (1.0 - realf)
    np.put_along_axis(y, order, z[:, n:] * realf + keep, 1)
    return z[:, :n], y, info


def polish_numpy(H, g, C, lower, upper, at_lower, at_upper, rule: ActiveSetRule):
    """:func:`polish` on NumPy arrays (the same rounds, tests and corrections)."""
    batch, m = H.shape[0], lower.shape[-1]
    converged = np.zeros(batch, dtype=bool)
    v_out = np.zeros_like(g)
    y_out = np.zeros_like(lower)
    lo_out, up_out = at_lower.copy(), at_upper.copy()
    todo = np.arange(batch)
    lo, up = at_lower & ~at_upper, at_upper.copy()
    rows = np.arange(m)
    fin_u_all, fin_l_all = np.isfinite(upper), np.isfinite(lower)
    for _ in range(max(rule.polish_iters, 1)):
        full = len(todo) == batch
        Hs, gs, Cs, ls, us = (
            (H, g, C, lower, upper)
            if full
            else (H[todo], g[todo], C[todo], lower[todo], upper[todo])
        )
        fin_u, fin_l = (fin_u_all, fin_l_all) if full else (fin_u_all[todo], fin_l_all[todo])
        act = lo | up
        bnd = np.where(up, np.where(fin_u, us, 0.0), np.where(lo, np.where(fin_l, ls, 0.0), 0.0))
        v, y, info = reduced_kkt_solve_numpy(Hs, Cs, act, -gs, act * bnd)
        singular = info != 0
        if singular.any():
            v[singular], y[singular] = np.nan, np.nan
        finite = np.isfinite(v).all(-1) & np.isfinite(y).all(-1)
        vn, yn = np.nan_to_num(v), np.nan_to_num(y)
        cv = np.einsum("bij,bj->bi", Cs, vn)
        scale_u = np.where(fin_u, np.maximum(np.abs(np.where(fin_u, us, 0.0)), 1.0), 1.0)
        scale_l = np.where(fin_l, np.maximum(np.abs(np.where(fin_l, ls, 0.0)), 1.0), 1.0)
        over_up = np.where(~up & fin_u, (cv - np.where(fin_u, us, 0.0)) / scale_u, 0.0)
        over_lo = np.where(~lo & fin_l, (np.where(fin_l, ls, 0.0) - cv) / scale_l, 0.0)
        ytol = 1e-12 * np.maximum(np.abs(yn).max(-1, keepdims=True, initial=0.0), 1.0)
        wrong = np.nan_to_num(np.where(up, -y, np.where(lo, y, 0.0)))
        has_wrong = (wrong > ytol).any(-1)
        worst = np.maximum(over_up, over_lo)
        has_viol = worst.max(-1, initial=0.0) > rule.feas_tol
        off_rows = np.where(act, np.abs(cv - bnd), 0.0) / np.where(up, scale_u, scale_l)
        off_rows = off_rows.max(-1, initial=0.0)
        hv = np.einsum("bij,bj->bi", Hs, vn)
        cy = np.einsum("bji,bj->bi", Cs, yn)
        stat = np.abs(hv + gs + cy).max(-1, initial=0.0)
        stat_scale = np.maximum(
            np.maximum(np.abs(gs).max(-1, initial=0.0), np.abs(hv).max(-1, initial=0.0)),
            np.abs(cy).max(-1, initial=0.0),
        )
        stat_scale = np.maximum(stat_scale, 1.0)
        solved_eq = (off_rows <= rule.feas_tol) & (stat <= LSQ_CERTIFY_TOL * stat_scale)
        ok = finite & solved_eq & ~has_wrong & ~has_viol
        v_out[todo], y_out[todo] = v, y
        lo_out[todo], up_out[todo] = lo, up
        converged[todo[ok]] = True
        keep = ~ok & finite & solved_eq  # a failed equality solve cannot be steered
        if not keep.any():
            break
        drop = rows == wrong.argmax(-1)[:, None]
        add = rows == worst.argmax(-1)[:, None]
        add_up = add & (over_up >= over_lo)
        add_lo = add & ~add_up
        dropping = has_wrong[:, None]
        new_up = np.where(dropping, up & ~drop, (up | add_up) & ~add_lo)
        new_lo = np.where(dropping, lo & ~drop, (lo | add_lo) & ~add_up)
        todo, lo, up = todo[keep], new_lo[keep], new_up[keep]
    return v_out, y_out, lo_out, up_out, converged


def polish_torch(H, g, C, lower, upper, at_lower, at_upper, rule: ActiveSetRule):
    """:func:`polish` in torch (any device and dtype)."""
    batch, m = H.shape[0], lower.shape[-1]
    dev = H.device
    converged = torch.zeros(batch, dtype=torch.bool, device=dev)
    v_out = torch.zeros_like(g)
    y_out = torch.zeros_like(lower)
    lo_out, up_out = at_lower.clone(), at_upper.clone()
    todo = torch.arange(batch, device=dev)
    lo, up = at_lower & ~at_upper, at_upper.clone()
    rows = torch.arange(m, device=dev)
    for _ in range(max(rule.polish_iters, 1)):
        sel = (H[todo], g[todo], C[todo], lower[todo], upper[todo])
        v, y = solve_on_active_set(*sel, lo, up)
        finite = torch.isfinite(v).all(-1) & torch.isfinite(y).all(-1)
        cv = (sel[2] @ torch.nan_to_num(v).unsqueeze(-1)).squeeze(-1)
        zero = torch.zeros_like(cv)
        fin_u, fin_l = torch.isfinite(sel[4]), torch.isfinite(sel[3])
        scale_u = torch.where(fin_u, torch.clamp(sel[4].abs(), min=1.0), 1.0)
        scale_l = torch.where(fin_l, torch.clamp(sel[3].abs(), min=1.0), 1.0)
        over_up = torch.where(~up & fin_u, (cv - torch.where(fin_u, sel[4], 0.0)) / scale_u, zero)
        over_lo = torch.where(~lo & fin_l, (torch.where(fin_l, sel[3], 0.0) - cv) / scale_l, zero)
        ytol = 1e-12 * torch.clamp(torch.nan_to_num(y).abs().amax(-1, keepdim=True), min=1.0)
        wrong = torch.where(up, -y, torch.where(lo, y, torch.zeros_like(y)))
        wrong = torch.nan_to_num(wrong)
        has_wrong = (wrong > ytol).any(-1)
        worst_violation = torch.maximum(over_up, over_lo).amax(-1)
        has_viol = worst_violation > rule.feas_tol
        # the equality solve must really meet its rows and stationarity: an LU that does not
        # flag a (numerically) singular system returns a finite point that does neither
        bound = torch.where(up, sel[4], torch.where(lo, sel[3], zero))
        off_rows = torch.where(lo | up, (cv - torch.nan_to_num(bound)).abs(), zero)
        off_rows = (off_rows / torch.where(up, scale_u, scale_l)).amax(-1)
        vn, yn = torch.nan_to_num(v), torch.nan_to_num(y)
        hv = (sel[0] @ vn.unsqueeze(-1)).squeeze(-1)
        cy = (sel[2].transpose(-1, -2) @ yn.unsqueeze(-1)).squeeze(-1)
        stat = (hv + sel[1] + cy).abs().amax(-1)
        stat_scale = torch.stack(
            (sel[1].abs().amax(-1), hv.abs().amax(-1), cy.abs().amax(-1)), dim=-1
        ).amax(-1)
        stat_scale = torch.clamp(stat_scale, min=1.0)
        solved_eq = (off_rows <= rule.feas_tol) & (stat <= LSQ_CERTIFY_TOL * stat_scale)
        ok = finite & solved_eq & ~has_wrong & ~has_viol
        v_out[todo], y_out[todo] = v, y
        lo_out[todo], up_out[todo] = lo, up
        converged[todo[ok]] = True
        keep = ~ok & finite & solved_eq  # a failed equality solve cannot be steered
        if not keep.any():
            break
        drop = rows == wrong.argmax(-1, keepdim=True)
        add = rows == torch.maximum(over_up, over_lo).argmax(-1, keepdim=True)
        add_up = add & (over_up >= over_lo)
        add_lo = add & ~add_up
        dropping = has_wrong.unsqueeze(-1)
        new_up = torch.where(dropping, up & ~drop, (up | add_up) & ~add_lo)
        new_lo = torch.where(dropping, lo & ~drop, (lo | add_lo) & ~add_up)
        todo, lo, up = todo[keep], new_lo[keep], new_up[keep]
    return v_out, y_out, lo_out, up_out, converged


# ---------------------------------------------------------------------------------- autograd
@dataclass
class QPInfo:
    """Per-element diagnostics of the last batched solve (all tensors (B, ...))."""

    status: list[str]
    iterations: torch.Tensor
    at_lower: torch.Tensor
    at_upper: torch.Tensor
    polished: torch.Tensor
    kkt_error: torch.Tensor
    raw: RawSolution | None = None
    solved_by: list[str] | None = None  # "warm_active_set", "solver" or "solver+daqp"


def _to_np(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


def _solve_unconstrained(H, g):
    """A QP without rows: ``H v = -g`` (exact), reported like a certified solve."""
    with torch.no_grad():
        v, err = torch.linalg.solve_ex(H, -g)
        batch = g.shape[0]
        ok = err == 0
        v = torch.where(ok.unsqueeze(-1), v, torch.full_like(v, float("nan")))
        y = torch.zeros(batch, 0, dtype=g.dtype, device=g.device)
        empty = torch.zeros(batch, 0, dtype=torch.bool, device=g.device)
        status = ["solved" if bool(o) else "singular" for o in ok]
        resid = ((H @ v.unsqueeze(-1)).squeeze(-1) + g).abs().amax(-1)
        raw = RawSolution(v.cpu().numpy(), y.cpu().numpy(), status, np.zeros(batch, dtype=int))
    return (
        v,
        y,
        QPInfo(status, torch.zeros(batch, dtype=torch.long), empty, empty.clone(), ok, resid, raw),
    )


def _backend_solve(backend: QPBackend, H, g, C, lower, upper):
    """``(v0, y0, status, iterations, certificate rows)`` of the backend's (unpolished) answer.

    A torch-native backend (``backend.torch_native``) solves on the tensors' device; the
    others get numpy arrays (on the CPU).
    """
    if getattr(backend, "torch_native", False):
        sol = backend.solve_torch(H, g, C, lower, upper)  # type: ignore[attr-defined]
        status = [
            "infeasible" if bool(i) else ("solved" if bool(c) else "approximate")
            for c, i in zip(sol.converged.tolist(), sol.infeasible.tolist(), strict=True)
        ]
        certs = None
        if not bool(sol.converged.all()):
            certs = [np.nonzero(r)[0] for r in sol.certificate.cpu().numpy()]
        return sol.v, sol.y, status, sol.iterations, certs
    raw = backend.solve(_to_np(H), _to_np(g), _to_np(C), _to_np(lower), _to_np(upper))
    v0 = torch.as_tensor(raw.x, dtype=H.dtype, device=H.device)
    y0 = torch.as_tensor(raw.y, dtype=H.dtype, device=H.device)
    return v0, y0, raw.status, torch.as_tensor(raw.iterations), raw.infeasible_rows


def certify_with_lsq_multipliers(H, g, C, lower, upper, v, rule: ActiveSetRule):
    """Certify ``v`` (one element) without LICQ: sign-constrained least-squares multipliers.

    The rows at a bound of ``v`` (within ``rule.primal_tol``) get multipliers of the bound's
    sign (free on an equality row) that best satisfy stationarity ``H v + g + C_A' y_A = 0``
    (bounded least squares; the multipliers of dependent rows are not unique, a sign-correct
    set is enough). ``v`` is certified when the full KKT conditions
    (:func:`optimality_error`) then hold to :data:`LSQ_CERTIFY_TOL` of the problem's scale;
    returns ``(v, y, at_lower, at_upper)`` or None. A wrong ``v`` never passes: the check is the
    complete set of optimality conditions, only the multipliers are estimated.
    """
    from scipy.optimize import lsq_linear

    v = v.detach()
    if not bool(torch.isfinite(v).all()):
        return None
    cv = C @ v
    fin_u, fin_l = torch.isfinite(upper), torch.isfinite(lower)
    tol_u = rule.primal_tol * torch.clamp(upper.abs(), min=1.0)
    tol_l = rule.primal_tol * torch.clamp(lower.abs(), min=1.0)
    at_up = fin_u & ((cv - torch.where(fin_u, upper, 0.0)).abs() <= tol_u)
    at_lo = fin_l & ((cv - torch.where(fin_l, lower, 0.0)).abs() <= tol_l)
    act = at_up | at_lo
    y = torch.zeros_like(lower)
    grad = H @ v + g
    if bool(act.any()):
        rows = torch.nonzero(act).reshape(-1)
        lo_b = np.where(_to_np(at_lo[rows]), -np.inf, 0.0)
        hi_b = np.where(_to_np(at_up[rows]), np.inf, 0.0)
        fit = lsq_linear(_to_np(C[rows].T), -_to_np(grad), bounds=(lo_b, hi_b), method="bvls")
        y[rows] = torch.as_tensor(fit.x, dtype=y.dtype, device=y.device)
    scale = max(
        1.0,
        float(g.abs().max()) if g.numel() else 0.0,
        float((H @ v).abs().max()) if v.numel() else 0.0,
        float((C.T @ y).abs().max()) if y.numel() else 0.0,
    )
    err = float(optimality_error(*(t.unsqueeze(0) for t in (v, y, H, g, C, lower, upper)))[0])
    if not err <= LSQ_CERTIFY_TOL * scale:
        return None
    return v, y, at_lo & ~at_up, at_up


def _solve_cold(backend: QPBackend, H, g, C, lower, upper, rule: ActiveSetRule):
    """Backend solve, polish from its active set, DAQP retry; per element results."""
    v0, y0, raw_status, iters, certs = _backend_solve(backend, H, g, C, lower, upper)
    dev = H.device
    bad = [
        i
        for i, st in enumerate(raw_status)
        if st == "infeasible" and (certs is None or i >= len(certs) or len(certs[i]) == 0)
    ]
    if bad:  # name the rows: the interior point's duals diverge along a Farkas certificate
        from .backends.torch_ipm import ipm_solve

        idx = torch.as_tensor(bad, device=dev)
        sol = ipm_solve(H[idx], g[idx], C[idx], lower[idx], upper[idx])
        certs = list(certs) if certs else [np.zeros(0, dtype=int) for _ in raw_status]
        certs += [np.zeros(0, dtype=int)] * (len(raw_status) - len(certs))
        for j, i in enumerate(bad):
            certs[i] = np.nonzero(sol.certificate[j].cpu().numpy())[0]
    solved = torch.tensor([s in ("solved", "approximate") for s in raw_status], device=dev)
    cv = (C @ torch.nan_to_num(v0).unsqueeze(-1)).squeeze(-1)
    guess_lo, guess_up = rule.classify(cv, torch.nan_to_num(y0), lower, upper)
    v, y, at_lo, at_up, ok = polish(H, g, C, lower, upper, guess_lo, guess_up, rule)
    ok = ok & solved
    by = ["solver" for _ in raw_status]
    exact_v: dict[int, torch.Tensor] = {}  # DAQP's exact answers, where it was asked
    retry = ~ok & solved
    if retry.any() and backend.name != "daqp":
        # A dual active-set solver returns an exact active set: polish again from it.
        idx = torch.nonzero(retry).squeeze(-1)
        exact = DAQPBackend().solve(*(_to_np(t[idx]) for t in (H, g, C, lower, upper)))
        ve = torch.as_tensor(exact.x, dtype=H.dtype, device=dev)
        ye = torch.as_tensor(exact.y, dtype=H.dtype, device=dev)
        ce = (C[idx] @ ve.unsqueeze(-1)).squeeze(-1)
        glo, gup = rule.classify(ce, ye, lower[idx], upper[idx])
        sub = polish(H[idx], g[idx], C[idx], lower[idx], upper[idx], glo, gup, rule)
        for dst, src in zip((v, y, at_lo, at_up, ok), sub, strict=True):
            dst[idx] = src
        for j, i in enumerate(idx.tolist()):
            by[i] = "solver+daqp"
            exact_v[i] = ve[j]
    # Where the polish gives up (active rows linearly dependent: LICQ fails; LP-like faces),
    # a least-squares estimate of sign-correct multipliers may still certify the solver's point.
    lsq = ~ok & solved
    if lsq.any():
        for i in torch.nonzero(lsq).reshape(-1).tolist():
            point = exact_v.get(i, v0[i])
            cert = certify_with_lsq_multipliers(H[i], g[i], C[i], lower[i], upper[i], point, rule)
            if cert is not None:
                v[i], y[i], at_lo[i], at_up[i] = cert
                ok[i] = True
                by[i] = "solver+lsq"
    # Elements no check could certify keep the solver's own answer, flagged, with the active
    # set read off that answer (so the backward pass matches what is returned).
    keep_raw = ~ok
    v = torch.where(keep_raw.unsqueeze(-1), v0, v)
    y = torch.where(keep_raw.unsqueeze(-1), y0, y)
    at_lo = torch.where(keep_raw.unsqueeze(-1), guess_lo, at_lo)
    at_up = torch.where(keep_raw.unsqueeze(-1), guess_up, at_up)
    v[~solved] = float("nan")
    y[~solved] = float("nan")
    status = []
    for i, st in enumerate(raw_status):
        if bool(ok[i]):
            status.append("solved")
        elif st == "solved":
            status.append("solved_inaccurate")
        else:  # neither the solver nor the polish reached a KKT point
            status.append("not_converged" if st == "approximate" else st)
    return v, y, at_lo, at_up, ok, status, iters, certs, by


def solve_batch(
    backend: QPBackend,
    H,
    g,
    C,
    lower,
    upper,
    rule: ActiveSetRule,
    guess: tuple[torch.Tensor, torch.Tensor] | None = None,
    warm_rounds: int = 3,
):
    """Forward: backend solve + active-set polish. Returns ``(v, y, QPInfo)`` (no autograd).

    ``guess``: masks ``(at_lower, at_upper)`` (B, m) of an expected active set (e.g. the
    previous closed-loop step's, shifted by one stage). Where :func:`polish` certifies a KKT
    point from it within ``warm_rounds`` rounds the solver is not called at all
    (``info.solved_by`` ``"warm_active_set"``); the other elements go to the backend.
    """
    if lower.shape[-1] == 0:
        return _solve_unconstrained(H, g)
    with torch.no_grad():
        batch, dev = g.shape[0], g.device
        by = ["solver"] * batch
        todo = torch.ones(batch, dtype=torch.bool, device=dev)
        if guess is not None:
            lo, up = guess[0] & torch.isfinite(lower), guess[1] & torch.isfinite(upper)
            quick = ActiveSetRule(rule.dual_tol, rule.primal_tol, warm_rounds, rule.feas_tol)
            v, y, at_lo, at_up, ok = polish(H, g, C, lower, upper, lo & ~up, up, quick)
            todo = ~ok
            for i in torch.nonzero(ok).squeeze(-1).tolist():
                by[i] = "warm_active_set"
        else:
            v, y = torch.zeros_like(g), torch.zeros_like(lower)
            at_lo = at_up = torch.zeros_like(lower, dtype=torch.bool)
            ok = torch.zeros(batch, dtype=torch.bool, device=dev)
        status = ["solved" if b == "warm_active_set" else "" for b in by]
        iters = torch.zeros(batch, dtype=torch.long)
        certs: list = [np.zeros(0, dtype=int) for _ in range(batch)]
        if todo.any():
            idx = torch.nonzero(todo).squeeze(-1)
            full = bool(todo.all())
            sub = (
                (H, g, C, lower, upper)
                if full
                else (H[idx], g[idx], C[idx], lower[idx], upper[idx])
            )
            vs, ys, los, ups, oks, sts, its, cts, bys = _solve_cold(backend, *sub, rule)
            if full:
                v, y, at_lo, at_up, ok = vs, ys, los, ups, oks
            else:
                v, y, at_lo, at_up, ok = (t.clone() for t in (v, y, at_lo, at_up, ok))
                v[idx], y[idx], at_lo[idx], at_up[idx], ok[idx] = vs, ys, los, ups, oks
            for j, i in enumerate(idx.tolist()):
                status[i], by[i] = sts[j], bys[j]
                iters[i] = int(its[j])
                if cts is not None and j < len(cts):
                    certs[i] = cts[j]
        err = optimality_error(v, y, H, g, C, lower, upper)
        raw = RawSolution(np.zeros((0,)), np.zeros((0,)), status, iters.numpy(), certs)
    info = QPInfo(status, iters, at_lo, at_up, ok, err, raw, by)
    return v, y, info


class KKTQPFunction(torch.autograd.Function):
    """Differentiable batched QP solve; the backward pass is the implicit KKT adjoint.

    ``forward(H, g, C, lower, upper, backend, rule, info_out) -> v`` (B, n). ``info_out`` is a
    list that receives the :class:`QPInfo`.
    """

    @staticmethod
    def forward(ctx, H, g, C, lower, upper, backend, rule, info_out, guess=None, warm_rounds=3):
        v, y, info = solve_batch(backend, H, g, C, lower, upper, rule, guess, warm_rounds)
        info_out.append(info)
        ctx.save_for_backward(H, g, C, lower, upper, v, y, info.at_lower, info.at_upper)
        ctx.mark_non_differentiable(y)
        return v, y

    @staticmethod
    def backward(ctx, grad_v, grad_y):
        H, g, C, lower, upper, v, y, at_lo, at_up = ctx.saved_tensors
        if grad_v is None:
            grad_v = torch.zeros_like(v)
        lam_v, lam_y, err = reduced_kkt_solve(H, C, at_lo | at_up, -grad_v, torch.zeros_like(y))
        if (err != 0).any():
            bad = torch.nonzero(err != 0).squeeze(-1).tolist()
            raise SolverError(
                f"KKT backward: singular KKT matrix for batch elements {bad} (the active rows "
                "are linearly dependent, LICQ fails); declare those constraints soft or use "
                "another parametrization at such points"
            )
        grads = kkt_residual_vjp(v, y, lam_v, lam_y, at_lo, at_up, ctx.needs_input_grad[:5])
        return (*grads, None, None, None, None, None)


def kkt_solve(
    backend: QPBackend,
    H,
    g,
    C,
    lower,
    upper,
    rule: ActiveSetRule | None = None,
    guess: tuple[torch.Tensor, torch.Tensor] | None = None,
    warm_rounds: int = 3,
):
    """Solve the batched QP and return ``(v, y, info)``; ``v`` is differentiable (``kkt``).

    ``guess``: an expected active set (see :func:`solve_batch`)."""
    rule = rule or ActiveSetRule()
    info_out: list[QPInfo] = []
    v, y = KKTQPFunction.apply(H, g, C, lower, upper, backend, rule, info_out, guess, warm_rounds)
    return v, y, info_out[0]
