"""The equality-constrained KKT system of a batched dense QP, and its solves.

The QP, per batch element (all tensors float64, batch leading)::

    minimize    1/2 v' H v + g' v          H: (B, n, n) symmetric positive definite, g: (B, n)
    subject to  l <= C v <= u              C: (B, m, n), l, u: (B, m) (entries may be -inf/+inf)

Duals ``y`` (B, m) follow OSQP's sign convention: ``y_i > 0`` when the upper bound of row ``i``
is active, ``y_i < 0`` when the lower bound is; the Lagrangian stationarity is
``H v + g + C' y = 0``.

On a given active set (masks ``at_lower``, ``at_upper``), with ``z = (v, y)``, the KKT
conditions are one residual ``F(z; H, g, C, l, u)`` (:func:`kkt_residual`), whose Jacobian
``dF/dz`` is :func:`kkt_matrix` and whose vector-Jacobian product in the data is
:func:`kkt_residual_vjp`. :func:`reduced_kkt_solve` solves ``dF/dz`` with only the active rows
(torch, or NumPy for float64 CPU tensors without autograd); :func:`solve_on_active_set` is the
equality-constrained QP's exact solution. :func:`optimality_error` measures the full KKT
conditions (no active set needed). The active-set polish that uses these solves is
:mod:`lmpcil.mpc.polish`, the batched solve and its backward pass :mod:`lmpcil.mpc.qp`.
"""

from __future__ import annotations

import numpy as np
import torch

from ._kernels import kernels
from .ops import numpy_fast_path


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


def _plain(a: np.ndarray, dtype) -> np.ndarray:
    """``a`` as a C-contiguous, writable array of ``dtype`` for a compiled kernel (one
    compiled version of it): itself where it is one."""
    flags = a.flags
    if a.dtype == dtype and flags.c_contiguous and flags.writeable:
        return a
    return np.require(a, dtype, ("C", "W"))


def _optimality_kernel():
    """The compiled optimality error (``_kernels.optimality_error``), or None (no numba)."""
    k = kernels()
    return None if k is None else k.optimality_error


def _optimality_error_numpy(v, y, H, g, C, lower, upper):
    """:func:`optimality_error` on NumPy arrays (one compiled pass per element where numba is
    present: :func:`_optimality_kernel`)."""
    kernel = _optimality_kernel()
    if kernel is not None:
        return kernel(*(_plain(a, np.float64) for a in (v, y, H, g, C, lower, upper)))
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


#: ``|K| |z| / |rhs|`` above which a KKT solve is taken as singular (:func:`_lu_solve_batch`):
#: past ``1 / eps`` the solution has no correct digit (a round-off pivot of a singular matrix
#: gives ``1e16`` and more).
SINGULAR_GROWTH = 1e15


def _lu_solve_batch(kkt: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``kkt z = rhs`` for a batch (``(B, s, s)``, ``(B, s)``) by LU, with one step of
    iterative refinement where the residual is above round-off; ``info`` (B,) nonzero where
    the matrix is singular (those ``z`` are NaN). The batch is solved together; only when
    LAPACK reports a singular element are the elements solved one by one to find it.

    A matrix singular in exact arithmetic (two active rows that bound one variable) can keep
    a pivot of round-off size, which LAPACK does not report: such an element answers with
    ``|K| |z| > SINGULAR_GROWTH |rhs|`` (a condition number past what float64 resolves), and
    is reported singular too (finite systems only: NaN data is passed on as NaN, as before)."""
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
    with np.errstate(invalid="ignore", over="ignore"):
        growth = np.abs(kkt).max((-2, -1), initial=0.0) * np.abs(z).max(-1, initial=0.0)
        huge = ~(growth <= SINGULAR_GROWTH * np.abs(rhs).max(-1, initial=0.0))
    # only finite systems: a NaN in the data (an upstream NaN gradient) is not a singular matrix
    huge &= (info == 0) & np.isfinite(rhs).all(-1) & np.isfinite(kkt).all((-2, -1))
    if huge.any():
        info[huge] = 1
        z[huge] = np.nan
    ok = info == 0
    res = rhs - np.einsum("bij,bj->bi", kkt, np.where(ok[:, None], z, 0.0))
    scale = np.maximum(np.abs(rhs).max(-1, initial=0.0), 1.0)
    need = ok & (np.abs(res).max(-1, initial=0.0) > 1e-13 * scale)
    if need.any():
        idx = np.nonzero(need)[0]
        z[idx] += np.linalg.solve(kkt[idx], res[idx][..., None])[..., 0]
    return z, info


def reduced_kkt_solve_numpy(H, C, active, top, bottom):
    """:func:`reduced_kkt_solve` on NumPy arrays (the same reduction to the active rows), with
    the active variable bounds eliminated.

    An active row with one nonzero entry (a bound on one variable: an input box, the rate
    limit, a soft row's slack at ``e >= 0``) fixes that variable; it leaves the system with
    its variable (:func:`_eliminate_bounds`), and its multiplier is recovered from that
    variable's stationarity row afterwards. A soft problem whose slacks are all at zero so
    factorizes the hard problem's system, not one with a column per slack and a row per
    ``e >= 0``. The elements are then solved in groups of similar active counts (``0``,
    ``<= 2``, ``<= 4``, ``<= 8``, ...), each padded to its own largest count rather than the
    batch's: in a batch most elements have few active rows (at N = 40, batch 128, median 0 and
    at most 20), so the factorized systems are mostly ``n`` instead of ``n + max k``.

    Where numba is installed, every element is first solved by the range-space method in one
    compiled loop (``_kernels.kkt_range_space``: Cholesky factors of ``H`` and of the Schur
    complement ``C_A H^-1 C_A'``, one step of iterative refinement, no Python per element
    or per group); the elements it does not certify (a pivot at round-off: ``H`` singular,
    dependent rows; a refined residual above round-off) are solved as above."""
    if C.shape[1] and C.shape[0]:
        solve = _range_space()
        if solve is not None:
            x, y, ok = solve(*(np.ascontiguousarray(t) for t in (H, C, active, top, bottom)))
            if ok.all():
                return x, y, np.zeros(H.shape[0], dtype=np.int64)
            if ok.any():
                info = np.zeros(H.shape[0], dtype=np.int64)
                i = np.nonzero(~ok)[0]
                x[i], y[i], info[i] = _lu_kkt_solve_numpy(H[i], C[i], active[i], top[i], bottom[i])
                return x, y, info
        return _lu_kkt_solve_numpy(H, C, active, top, bottom)
    return _grouped_kkt_solve_numpy(H, C, active, top, bottom)


def _range_space():
    """The compiled range-space KKT solve (``_kernels.kkt_range_space``), or None without
    numba (the tests switch it off here to reach the LU path)."""
    compiled = kernels()
    return None if compiled is None else compiled.kkt_range_space


def _lu_kkt_solve_numpy(H, C, active, top, bottom):
    """:func:`reduced_kkt_solve_numpy` by LU: the bounds eliminated, then the groups."""
    out = _eliminate_bounds(H, C, active, top, bottom)
    if out is not None:
        return out
    return _grouped_kkt_solve_numpy(H, C, active, top, bottom)


def _eliminate_bounds(H, C, active, top, bottom):
    """:func:`reduced_kkt_solve_numpy` with the variables that an active one-variable row fixes
    in every element of the batch eliminated, or None when there are none (bounds active in
    some elements only stay rows: removing them would not shrink the system). An element where
    two active rows bound the same variable (dependent rows: LICQ fails) keeps them all and is
    solved as it is (so reported singular as before).

    With ``F`` the fixed variables (``x_j = bottom_r / C_rj`` for the active bound row ``r`` on
    ``j``) and ``R`` the others, the system left is ``[[H_RR, C_AR'], [C_AR, 0]] [x_R; y_A] =
    [top_R - H_RF x_F; bottom_A - C_AF x_F]`` over the other active rows ``A`` (a bound row
    has no entry in ``R``); then ``y_r = (top_j - H_j x - sum_A C_Aj y_A) / C_rj``."""
    batch, m, n = C.shape
    ai, ar = np.nonzero(active)  # only the active rows can fix a variable
    if not len(ai):
        return None
    nonzero = C[ai, ar] != 0
    one = nonzero.sum(-1) == 1
    if not one.any():
        return None
    fixing = np.zeros((batch, m), dtype=bool)
    col = np.zeros((batch, m), dtype=np.int64)  # the variable of an active one-variable row
    fixing[ai[one], ar[one]] = True
    col[ai[one], ar[one]] = nonzero[one].argmax(-1)
    count = np.zeros((batch, n), dtype=np.int64)
    bi, ri = np.nonzero(fixing)
    np.add.at(count, (bi, col[bi, ri]), 1)
    plain = (count > 1).any(-1)
    if plain.any():
        return _split_plain(plain, H, C, active, top, bottom)
    common = (count > 0).all(0)  # fixed in every element
    if not common.any():
        return None
    fixing &= common[col]
    bi, ri = np.nonzero(fixing)
    j = col[bi, ri]
    coef = C[bi, ri, j]
    xf = np.zeros((batch, n))
    xf[bi, j] = bottom[bi, ri] / coef
    keep, fix = np.nonzero(~common)[0], np.nonzero(common)[0]
    x_fix = xf[:, fix]
    rest = active & ~fixing
    # the other active rows, gathered first (a few per element), then their kept columns:
    # the full C is never copied
    k = int(rest.sum(-1).max())
    order = np.argsort(~rest, axis=-1, kind="stable")[:, :k]
    real = np.take_along_axis(rest, order, 1)
    c_rows = np.take_along_axis(C, order[..., None], 1) * real[..., None]
    c_fix = c_rows[:, :, fix]
    b_rows = np.take_along_axis(bottom, order, 1) * real
    h_keep = H[:, keep]
    top_k = top[:, keep]
    if x_fix.any():  # (bounds at zero, a soft row's slack or the backward's, move nothing)
        top_k = top_k - np.einsum("bij,bj->bi", h_keep[:, :, fix], x_fix)
        b_rows = b_rows - np.einsum("bij,bj->bi", c_fix, x_fix) * real
    xs, y_rows, info = _grouped_kkt_solve_numpy(
        h_keep[:, :, keep], c_rows[:, :, keep], real, top_k, b_rows
    )
    x = xf
    x[:, keep] = xs
    y = -bottom * ~active  # inactive rows: -y = bottom (the full system's rule)
    np.put_along_axis(y, order, np.where(real, y_rows, np.take_along_axis(y, order, 1)), 1)
    # the fixed variables' stationarity rows give the bounds' multipliers
    resid = top[:, fix] - np.einsum("bij,bj->bi", H[:, fix], x)
    resid -= np.einsum("bji,bj->bi", c_fix, y_rows * real)
    where = np.searchsorted(fix, j)
    y[bi, ri] = resid[bi, where] / coef
    return x, y, info


def _split_plain(plain, H, C, active, top, bottom):
    """The elements of ``plain`` solved with every row, the others with their bounds
    eliminated (:func:`_eliminate_bounds`)."""
    x, y = np.empty_like(top), np.empty_like(bottom)
    info = np.zeros(H.shape[0], dtype=np.int64)
    for idx, eliminate in ((np.nonzero(plain)[0], False), (np.nonzero(~plain)[0], True)):
        if len(idx):
            part = (H[idx], C[idx], active[idx], top[idx], bottom[idx])
            out = _eliminate_bounds(*part) if eliminate else None
            x[idx], y[idx], info[idx] = out if out is not None else _grouped_kkt_solve_numpy(*part)
    return x, y, info


def _grouped_kkt_solve_numpy(H, C, active, top, bottom):
    """:func:`reduced_kkt_solve_numpy` without the bound elimination: the elements in groups of
    similar active counts."""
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


__all__ = [
    "kkt_matrix",
    "kkt_residual",
    "kkt_residual_vjp",
    "optimality_error",
    "reduced_kkt_solve",
    "reduced_kkt_solve_numpy",
    "solve_on_active_set",
]
