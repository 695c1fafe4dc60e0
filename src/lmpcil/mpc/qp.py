"""Batched dense QPs: the solve (backend, polish, certification) and its implicit (KKT) backward.

The problem, per batch element ``b`` (all tensors float64, batch leading)::

    minimize    1/2 v' H v + g' v          H: (B, n, n) symmetric positive definite, g: (B, n)
    subject to  l <= C v <= u              C: (B, m, n), l, u: (B, m) (entries may be -inf/+inf)

Duals ``y`` (B, m) follow OSQP's sign convention: ``y_i > 0`` when the upper bound of row ``i``
is active, ``y_i < 0`` when the lower bound is; the Lagrangian stationarity is
``H v + g + C' y = 0``.

Solve
-----
:func:`solve_batch` hands the QP to a forward solver (:mod:`lmpcil.mpc.backends`: DAQP, OSQP,
any qpsolvers name, a torch interior point), reads the active set off its answer and makes the
solution exact with the active-set polish of :mod:`lmpcil.mpc.polish` (a DAQP retry, then
least-squares multipliers, where the polish gives up). The solution handed to the user is this
polished one, so the gradient is exact for the QP that was solved. An expected active set (the
previous closed-loop step's, shifted) is tried first, without calling the solver.

Backward (``kkt``)
------------------
One KKT residual :func:`~lmpcil.mpc.kkt.kkt_residual` (:mod:`lmpcil.mpc.kkt`) serves the
polish, the diagnostics (:func:`~lmpcil.mpc.kkt.optimality_error`) and the backward pass of
:func:`kkt_solve`: with ``z = (v, y)`` and ``F(z; H, g, C, l, u)`` the residual on the active
set, ``dz/dtheta = -(dF/dz)^{-1} dF/dtheta``; the backward pass solves one (symmetric) system
``K lam = -grad_z`` and returns ``lam' dF/dtheta`` by a vector-Jacobian product of the same
residual.

The names of :mod:`lmpcil.mpc.kkt` and :mod:`lmpcil.mpc.polish` are importable from here too.
The cross-check backward methods (OSQP's adjoint, cvxpylayers), which use this module, are in
:mod:`lmpcil.mpc.diff`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._kernels import kernels
from .backends.base import QPBackend, RawSolution
from .backends.solvers import DAQPBackend
from .errors import SolverError

# The KKT system and the active-set polish have their own modules; their names are re-exported
# here, where callers have always imported them from.
from .kkt import (
    _optimality_error_numpy,
    _plain,
    kkt_matrix,
    kkt_residual,
    kkt_residual_vjp,
    optimality_error,
    reduced_kkt_solve,
    reduced_kkt_solve_numpy,
    solve_on_active_set,
)
from .ops import numpy_fast_path, to_numpy
from .polish import (
    EXACT_TOL,
    LSQ_CERTIFY_TOL,
    ActiveSetRule,
    accept_exact_numpy,
    certify_with_lsq_multipliers,
    polish,
    polish_numpy,
    polish_torch,
)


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
    # "warm_active_set", "hard_rows_first", "solver", "solver+daqp" or "solver+lsq"
    solved_by: list[str] | None = None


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


def _backend_solve(backend: QPBackend, H, g, C, lower, upper, raw: RawSolution | None = None):
    """``(v0, y0, status, iterations, certificate rows)`` of the backend's (unpolished) answer
    (``raw``: that answer, already computed).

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
    if raw is None:
        arrays = (to_numpy(t) for t in (H, g, C, lower, upper))
        raw = backend.solve(*arrays)
    v0 = torch.as_tensor(raw.x, dtype=H.dtype, device=H.device)
    y0 = torch.as_tensor(raw.y, dtype=H.dtype, device=H.device)
    return v0, y0, raw.status, torch.as_tensor(raw.iterations), raw.infeasible_rows


def _exact_or_polish(backend, H, g, C, lower, upper, v0, y0, lo, up, rule: ActiveSetRule):
    """:func:`polish` from the active set ``(lo, up)`` read off the solver's answer, except
    where DAQP (a dual active-set method: its answer is the exact solution on its final
    working set, whose rows it keeps linearly independent; the set read off its duals is part
    of it) gave one that already meets every test of a polish round to round-off
    (:func:`~lmpcil.mpc.polish.accept_exact_numpy`): there the polish's LU solve would only
    repeat it."""
    exact = isinstance(backend, DAQPBackend)
    if not exact or not numpy_fast_path(H, g, C, lower, upper, v0, y0):
        return polish(H, g, C, lower, upper, lo, up, rule)
    h, gg, c, lo_b, up_b = (t.detach().numpy() for t in (H, g, C, lower, upper))
    v0_, y0_ = np.nan_to_num(v0.numpy()), np.nan_to_num(y0.numpy())
    out = _accept_or_polish_numpy(h, gg, c, lo_b, up_b, v0_, y0_, lo.numpy(), up.numpy(), rule)
    return tuple(torch.from_numpy(np.ascontiguousarray(t)) for t in out)


def _accept_or_polish_numpy(h, gg, c, lo_b, up_b, v0, y0, f_lo, f_up, rule: ActiveSetRule):
    """DAQP's answer ``(v0, y0)`` accepted where it is exact on the set ``(f_lo, f_up)``,
    polished from that set elsewhere (NumPy): ``(v, y, at_lower, at_upper, ok)``."""
    v, y, a_lo, a_up, ok = accept_exact_numpy(h, gg, c, lo_b, up_b, v0, y0, f_lo, f_up, rule)
    if not ok.all():
        i = np.nonzero(~ok)[0]
        part = polish_numpy(h[i], gg[i], c[i], lo_b[i], up_b[i], f_lo[i], f_up[i], rule)
        for dst, src in zip((v, y, a_lo, a_up, ok), part, strict=True):
            dst[i] = src
    return v, y, a_lo, a_up, ok


#: Whether :func:`_solve_cold` may answer in NumPy (:func:`_solve_cold_numpy`; tests switch it
#: off to compare with the general path).
_cold_numpy = True


def _solve_cold_numpy(backend: QPBackend, H, g, C, lower, upper, rule: ActiveSetRule):
    """:func:`_solve_cold`'s answer where DAQP solves every element of float64 CPU tensors
    without autograd and its answers are exact on the set read off them (or polished from it),
    in NumPy end to end: ``(result, None)``; else ``(None, raw)`` with DAQP's answer ``raw``
    (None where DAQP was not called), for the general path to go on from. Each torch operator
    costs several microseconds of dispatch, some twenty of them here, NumPy's a fraction."""
    if not isinstance(backend, DAQPBackend) or not numpy_fast_path(H, g, C, lower, upper):
        return None, None
    h, gg, c, lo_b, up_b = (t.detach().numpy() for t in (H, g, C, lower, upper))
    raw = backend.solve(h, gg, c, lo_b, up_b)
    if any(st != "solved" for st in raw.status):
        return None, raw
    fused, declined = _accept_fused(h, gg, c, lo_b, up_b, raw, rule)
    if fused is not None:
        return fused, None
    if declined:  # a polish failed: the general path goes on from DAQP's own answer
        return None, raw
    # copies (the acceptance returns its point, and the polish writes into it; DAQP's answer
    # stays as it was for the general path), non-finite entries as the general path reads them
    x0, y0 = np.nan_to_num(raw.x), np.nan_to_num(raw.y)
    cv = np.matmul(c, x0[..., None])[..., 0]
    f_lo, f_up = rule.classify_numpy(cv, y0, lo_b, up_b)
    v, y, a_lo, a_up, ok = _accept_or_polish_numpy(h, gg, c, lo_b, up_b, x0, y0, f_lo, f_up, rule)
    if not ok.all():
        return None, raw
    return _cold_result(v, y, a_lo, a_up, ok, raw, None), None


def _cold_result(v, y, a_lo, a_up, ok, raw: RawSolution, err):
    """:func:`_solve_cold`'s tuple of a NumPy cold solve's arrays (``err``: the KKT error,
    or None where not computed)."""
    out = tuple(torch.from_numpy(np.ascontiguousarray(t)) for t in (v, y, a_lo, a_up, ok))
    by = ["solver"] * len(raw.status)
    return (*out, raw.status, torch.as_tensor(raw.iterations), raw.infeasible_rows, by, err)


def _accept_fused(h, gg, c, lo_b, up_b, raw: RawSolution, rule: ActiveSetRule):
    """:func:`_solve_cold_numpy`'s reading of DAQP's answer ``raw`` with one compiled call
    (``_kernels_jit.daqp_accept``: the same cleaning, classification, acceptance checks and
    KKT error), the polish (:func:`~lmpcil.mpc.polish.polish_numpy`) from the set read off
    the answer for the elements it does not accept as DAQP answered them: ``(result,
    declined)``. ``result`` is the cold solve's, with the KKT error, where every element is
    certified; ``declined`` where some is not (the general path goes on from ``raw``); both
    None without numba (the NumPy steps then)."""
    k = kernels()
    if k is None:
        return None, False
    arrays = [_plain(a, np.float64) for a in (h, gg, c, lo_b, up_b, raw.x, raw.y)]
    rule_t = np.array([rule.dual_tol, rule.primal_tol])
    tols = np.array([rule.feas_tol, EXACT_TOL, EXACT_TOL])
    v, y, a_lo, a_up, ok, err = k.daqp_accept(*arrays, rule_t, tols)
    if not ok.all():
        i = np.nonzero(~ok)[0]
        part = polish_numpy(h[i], gg[i], c[i], lo_b[i], up_b[i], a_lo[i], a_up[i], rule)
        for dst, src in zip((v, y, a_lo, a_up, ok), part, strict=True):
            dst[i] = src
        if not ok.all():
            return None, True
        err[i] = _optimality_error_numpy(v[i], y[i], h[i], gg[i], c[i], lo_b[i], up_b[i])
    return _cold_result(v, y, a_lo, a_up, ok, raw, torch.from_numpy(err)), False


def _solve_cold(
    backend: QPBackend, H, g, C, lower, upper, rule: ActiveSetRule, name_rows: bool = True
):
    """Backend solve, polish from its active set, DAQP retry; per element results, with the
    KKT error where the NumPy cold solve computed it on the way (else None). ``name_rows``:
    find the rows of an infeasible element's certificate when the solver gives none (an
    interior point's diverging duals); off where the answer only serves as a guess."""
    fast, raw = (None, None)
    if _cold_numpy:
        fast, raw = _solve_cold_numpy(backend, H, g, C, lower, upper, rule)
    if fast is not None:
        return fast  # with the KKT error where it was computed on the way
    v0, y0, raw_status, iters, certs = _backend_solve(backend, H, g, C, lower, upper, raw)
    dev = H.device
    bad = [
        i
        for i, st in enumerate(raw_status)
        if name_rows
        and st == "infeasible"
        and (certs is None or i >= len(certs) or len(certs[i]) == 0)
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
    v, y, at_lo, at_up, ok = _exact_or_polish(
        backend, H, g, C, lower, upper, v0, y0, guess_lo, guess_up, rule
    )
    ok = ok & solved
    by = ["solver" for _ in raw_status]
    exact_v: dict[int, torch.Tensor] = {}  # DAQP's exact answers, where it was asked
    retry = ~ok & solved
    if retry.any() and backend.name != "daqp":
        # A dual active-set solver returns an exact active set: polish again from it.
        idx = torch.nonzero(retry).squeeze(-1)
        exact = DAQPBackend().solve(*(to_numpy(t[idx]) for t in (H, g, C, lower, upper)))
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
    for st, good in zip(raw_status, ok.tolist(), strict=True):
        if good:
            status.append("solved")
        elif st == "solved":
            status.append("solved_inaccurate")
        else:  # neither the solver nor the polish reached a KKT point
            status.append("not_converged" if st == "approximate" else st)
    return v, y, at_lo, at_up, ok, status, iters, certs, by, None


def solve_batch(
    backend: QPBackend,
    H,
    g,
    C,
    lower,
    upper,
    rule: ActiveSetRule,
    guess: tuple | None = None,
    warm_rounds: int = 3,
    name_rows: bool = True,
):
    """Forward: backend solve + active-set polish. Returns ``(v, y, QPInfo)`` (no autograd).

    ``guess``: masks ``(at_lower, at_upper)`` (B, m) of an expected active set (e.g. the
    previous closed-loop step's, shifted by one stage), optionally with a label of where it
    came from and a (B,) mask of the elements it is for. Where
    :func:`~lmpcil.mpc.polish.polish` certifies a KKT point from it within ``warm_rounds``
    rounds the solver is not called at all (``info.solved_by`` that label, default
    ``"warm_active_set"``); the other elements go to the backend. ``name_rows``: see
    :func:`_solve_cold`.
    """
    if lower.shape[-1] == 0:
        return _solve_unconstrained(H, g)
    with torch.no_grad():
        batch, dev = g.shape[0], g.device
        by = ["solver"] * batch
        use = guess[3] if guess is not None and len(guess) > 3 else None
        if guess is not None and use is not None and not bool(use.any()):
            guess = None
        if guess is None:  # every element to the solver
            v, y, at_lo, at_up, ok, status, its, cts, by, err = _solve_cold(
                backend, H, g, C, lower, upper, rule, name_rows
            )
            iters = torch.as_tensor(its, dtype=torch.long).reshape(-1).cpu()
            none = np.zeros(0, dtype=int)
            certs = [cts[i] if cts is not None and i < len(cts) else none for i in range(batch)]
            return _solved(
                v, y, H, g, C, lower, upper, status, iters, at_lo, at_up, ok, certs, by, err
            )
        # the guess first: the elements it certifies are not sent to the solver
        lo, up = guess[0] & torch.isfinite(lower), guess[1] & torch.isfinite(upper)
        label = guess[2] if len(guess) > 2 else "warm_active_set"
        quick = ActiveSetRule(rule.dual_tol, rule.primal_tol, warm_rounds, rule.feas_tol)
        if use is None or bool(use.all()):
            v, y, at_lo, at_up, ok = polish(H, g, C, lower, upper, lo & ~up, up, quick)
        else:  # only the elements the guess is for
            v, y = torch.zeros_like(g), torch.zeros_like(lower)
            at_lo, at_up = lo & ~up, up.clone()
            ok = torch.zeros(batch, dtype=torch.bool, device=dev)
            idx = torch.nonzero(use).squeeze(-1)
            hs, gs, cs, ls, us = H[idx], g[idx], C[idx], lower[idx], upper[idx]
            part = polish(hs, gs, cs, ls, us, (lo & ~up)[idx], up[idx], quick)
            for dst, src in zip((v, y, at_lo, at_up, ok), part, strict=True):
                dst[idx] = src
        todo = ~ok
        for i in torch.nonzero(ok).squeeze(-1).tolist():
            by[i] = label
        status = ["" if b == "solver" else "solved" for b in by]
        iters = torch.zeros(batch, dtype=torch.long)
        certs = [np.zeros(0, dtype=int) for _ in range(batch)]
        if todo.any():
            idx = torch.nonzero(todo).squeeze(-1)
            full = bool(todo.all())
            sub = (
                (H, g, C, lower, upper)
                if full
                else (H[idx], g[idx], C[idx], lower[idx], upper[idx])
            )
            vs, ys, los, ups, oks, sts, its, cts, bys, _ = _solve_cold(
                backend, *sub, rule, name_rows
            )
            if full:
                v, y, at_lo, at_up, ok = vs, ys, los, ups, oks
            else:
                v, y, at_lo, at_up, ok = (t.clone() for t in (v, y, at_lo, at_up, ok))
                v[idx], y[idx], at_lo[idx], at_up[idx], ok[idx] = vs, ys, los, ups, oks
            iters[idx] = torch.as_tensor(its, dtype=torch.long).reshape(-1)
            for j, i in enumerate(idx.tolist()):  # plain lists: no tensor op per element
                status[i], by[i] = sts[j], bys[j]
                if cts is not None and j < len(cts):
                    certs[i] = cts[j]
        return _solved(v, y, H, g, C, lower, upper, status, iters, at_lo, at_up, ok, certs, by)


def _solved(v, y, H, g, C, lower, upper, status, iters, at_lo, at_up, ok, certs, by, err=None):
    """:func:`solve_batch`'s ``(v, y, QPInfo)`` of its per-element results (``err``: their KKT
    error, where already computed)."""
    if err is None:
        err = optimality_error(v, y, H, g, C, lower, upper)
    raw = RawSolution(np.zeros((0,)), np.zeros((0,)), status, iters.numpy(), certs)
    return v, y, QPInfo(status, iters, at_lo, at_up, ok, err, raw, by)


class KKTQPFunction(torch.autograd.Function):
    """Differentiable batched QP solve; the backward pass is the implicit KKT adjoint.

    ``forward(H, g, C, lower, upper, backend, rule, info_out) -> v`` (B, n). ``info_out`` is a
    list that receives the :class:`QPInfo`. ``given``: ``(v, y, info)`` of a
    :func:`solve_batch` of this very QP already made (not solved again). ``hess``: ``H`` in
    factored form (an object with ``weights``, a tuple of tensors that ``H`` depends on, and
    ``vjp(lam, v)``, their gradient for ``dH = lam v'``; e.g.
    :class:`~lmpcil.mpc.condense.CostHessian`), its ``weights`` passed after it: the
    backward then returns their gradients and none for ``H``, whose ``(B, n, n)`` gradient
    is never formed.
    """

    @staticmethod
    def forward(
        ctx,
        H,
        g,
        C,
        lower,
        upper,
        backend,
        rule,
        info_out,
        guess=None,
        warm_rounds=3,
        given=None,
        hess=None,
        *weights,
    ):
        if given is None:
            v, y, info = solve_batch(backend, H, g, C, lower, upper, rule, guess, warm_rounds)
        else:
            v, y, info = given
        info_out.append(info)
        ctx.save_for_backward(H, g, C, lower, upper, v, y, info.at_lower, info.at_upper)
        ctx.hess = hess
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
        needed = list(ctx.needs_input_grad[:5])
        extra: tuple = ()
        if ctx.hess is not None:  # H's gradient by its factors: dH = lam_v v'
            needed[0] = False
            wanted = ctx.needs_input_grad[12:]
            dw = ctx.hess.vjp(lam_v, v) if any(wanted) else (None,) * len(wanted)
            extra = tuple(d if want else None for d, want in zip(dw, wanted, strict=True))
        grads = kkt_residual_vjp(v, y, lam_v, lam_y, at_lo, at_up, needed)
        return (*grads, None, None, None, None, None, None, None, *extra)


def kkt_solve(
    backend: QPBackend,
    H,
    g,
    C,
    lower,
    upper,
    rule: ActiveSetRule | None = None,
    guess: tuple | None = None,
    warm_rounds: int = 3,
    given: tuple | None = None,
    hess=None,
):
    """Solve the batched QP and return ``(v, y, info)``; ``v`` is differentiable (``kkt``).

    ``guess``: an expected active set (see :func:`solve_batch`). ``given``: ``(v, y, info)``
    of a :func:`solve_batch` of this QP already made (only the backward is added).
    ``hess``: ``H`` in factored form (see :class:`KKTQPFunction`): ``H``'s gradient then
    reaches its weights through it, not through ``H``."""
    rule = rule or ActiveSetRule()
    info_out: list[QPInfo] = []
    weights = () if hess is None else tuple(hess.weights)
    v, y = KKTQPFunction.apply(
        H, g, C, lower, upper, backend, rule, info_out, guess, warm_rounds, given, hess, *weights
    )
    return v, y, info_out[0]


__all__ = [
    "LSQ_CERTIFY_TOL",
    "ActiveSetRule",
    "KKTQPFunction",
    "QPInfo",
    "certify_with_lsq_multipliers",
    "kkt_matrix",
    "kkt_residual",
    "kkt_residual_vjp",
    "kkt_solve",
    "optimality_error",
    "polish",
    "polish_numpy",
    "polish_torch",
    "reduced_kkt_solve",
    "reduced_kkt_solve_numpy",
    "solve_batch",
    "solve_on_active_set",
]
