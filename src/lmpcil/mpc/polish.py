"""The active set of a QP's solution: how it is read off a solver's answer, made exact, certified.

The derivative of the solution is taken on the *active set* of the solution, found by the rule
:class:`ActiveSetRule` (named thresholds, documented there), then made exact by
:func:`polish`: the equality-constrained QP on that set is solved directly (a batched dense
KKT solve of :mod:`lmpcil.mpc.kkt`, to machine precision), and the set is corrected
primal-dual style (add violated rows, drop rows with a dual of the wrong sign) until the KKT
conditions hold to round-off. The solution handed to the user is this polished one, so the
gradient is exact for the QP that was solved. Where the active rows are linearly dependent
(LICQ fails) and the polish gives up, :func:`certify_with_lsq_multipliers` may still certify
a solver's point with least-squares multipliers of the right signs.

The QP and the dual sign convention are those of :mod:`lmpcil.mpc.kkt`; the batched solve that
calls these is :func:`lmpcil.mpc.qp.solve_batch`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._kernels import kernels
from .kkt import _plain, optimality_error, reduced_kkt_solve_numpy, solve_on_active_set
from .ops import numpy_fast_path, to_numpy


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

    def classify_numpy(self, cv, y, lower, upper):
        """:meth:`classify` on NumPy arrays (``m >= 1`` rows)."""
        scale = np.maximum(np.abs(y).max(axis=-1, keepdims=True), 1.0)
        strong = np.abs(y) > self.dual_tol * scale
        slack_up = (upper - cv) <= self.primal_tol * np.maximum(np.abs(upper), 1.0)
        slack_lo = (cv - lower) <= self.primal_tol * np.maximum(np.abs(lower), 1.0)
        at_upper = strong & (y > 0) & slack_up & np.isfinite(upper)
        at_lower = strong & (y < 0) & slack_lo & np.isfinite(lower)
        return at_lower, at_upper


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


def _checks_kernel():
    """The compiled round checks (``_kernels.round_checks``), or None (no numba)."""
    k = kernels()
    return None if k is None else k.round_checks


def _round_checks(Hs, gs, Cs, ls, us, fin_u, fin_l, lo, up, v, y, rule, exact=None):
    """The tests of a polish round at ``(v, y)`` on the set ``(lo, up)``: ``(ok, finite,
    solved_eq, has_wrong, wrong, worst, over_up, over_lo)``. ``solved_eq``: the active rows
    met (to ``rule.feas_tol``) and stationarity to ``LSQ_CERTIFY_TOL`` of its scale, or both
    to ``exact`` where given; ``ok``: that, finite, primal feasible, every active dual of its
    bound's sign. By one compiled pass per element where numba is present
    (:func:`_checks_kernel`), else in NumPy (:func:`_round_checks_numpy`)."""
    stat_tol = LSQ_CERTIFY_TOL if exact is None else exact
    row_tol = rule.feas_tol if exact is None else exact
    kernel = _checks_kernel()
    if kernel is None:
        return _round_checks_numpy(
            Hs, gs, Cs, ls, us, fin_u, fin_l, lo, up, v, y, rule.feas_tol, stat_tol, row_tol
        )
    # C-contiguous, writable float64 / bool: one compiled version of the kernel
    args = [_plain(a, np.float64) for a in (Hs, gs, Cs, ls, us)]
    args += [_plain(a, np.bool_) for a in (fin_u, fin_l, lo, up)]
    args += [_plain(a, np.float64) for a in (v, y)]
    return kernel(*args, np.array([rule.feas_tol, stat_tol, row_tol]))


def _round_checks_numpy(Hs, gs, Cs, ls, us, fin_u, fin_l, lo, up, v, y, feas, stat_tol, row_tol):
    """:func:`_round_checks` in NumPy (``feas``: ``rule.feas_tol``)."""
    act = lo | up
    bnd = np.where(up, np.where(fin_u, us, 0.0), np.where(lo, np.where(fin_l, ls, 0.0), 0.0))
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
    has_viol = worst.max(-1, initial=0.0) > feas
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
    solved_eq = (off_rows <= row_tol) & (stat <= stat_tol * stat_scale)
    ok = finite & solved_eq & ~has_wrong & ~has_viol
    return ok, finite, solved_eq, has_wrong, wrong, worst, over_up, over_lo


#: A solver's own answer is taken as it is, without a polish round, where it meets the KKT
#: conditions on its active set to this relative accuracy (an active-set solver's exact
#: answer, as a polish round's LU would give it).
EXACT_TOL = 1e-12


def accept_exact_numpy(H, g, C, lower, upper, v, y, at_lower, at_upper, rule: ActiveSetRule):
    """Where a solver's answer ``(v, y)`` already is the exact solution on the active set read
    off it (an active-set solver's: DAQP), the polish's answer without its LU solve: ``(v,
    y, at_lower, at_upper, ok)`` with ``y`` zero off the set; ``ok`` (B,) where every test of
    a polish round holds, the active rows met and stationarity to :data:`EXACT_TOL`."""
    lo, up = at_lower & ~at_upper, at_upper.copy()
    y = np.where(lo | up, y, 0.0)
    fin_u, fin_l = np.isfinite(upper), np.isfinite(lower)
    ok = _round_checks(H, g, C, lower, upper, fin_u, fin_l, lo, up, v, y, rule, EXACT_TOL)[0]
    return v, y, lo, up, ok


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
        chk = _round_checks(Hs, gs, Cs, ls, us, fin_u, fin_l, lo, up, v, y, rule)
        ok, finite, solved_eq, has_wrong, wrong, worst, over_up, over_lo = chk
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


def certify_with_lsq_multipliers(H, g, C, lower, upper, v, rule: ActiveSetRule):
    """Certify ``v`` (one element) without LICQ: sign-constrained least-squares multipliers.

    The rows at a bound of ``v`` (within ``rule.primal_tol``) get multipliers of the bound's
    sign (free on an equality row) that best satisfy stationarity ``H v + g + C_A' y_A = 0``
    (bounded least squares; the multipliers of dependent rows are not unique, a sign-correct
    set is enough). ``v`` is certified when the full KKT conditions
    (:func:`~lmpcil.mpc.kkt.optimality_error`) then hold to :data:`LSQ_CERTIFY_TOL` of the
    problem's scale; returns ``(v, y, at_lower, at_upper)`` or None. A wrong ``v`` never passes:
    the check is the complete set of optimality conditions, only the multipliers are estimated.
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
        lo_b = np.where(to_numpy(at_lo[rows]), -np.inf, 0.0)
        hi_b = np.where(to_numpy(at_up[rows]), np.inf, 0.0)
        fit = lsq_linear(to_numpy(C[rows].T), -to_numpy(grad), bounds=(lo_b, hi_b), method="bvls")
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


__all__ = [
    "LSQ_CERTIFY_TOL",
    "ActiveSetRule",
    "certify_with_lsq_multipliers",
    "polish",
    "polish_numpy",
    "polish_torch",
]
