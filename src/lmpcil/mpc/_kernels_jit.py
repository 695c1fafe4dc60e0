"""The compiled kernels behind :func:`lmpcil.mpc._kernels.kernels` (numba), defined at module
level so that numba's on-disk cache (``cache=True``) finds them again in the next process: a
kernel defined inside a function and calling another one so defined was compiled anew, and
cached again, in every process (ten to twenty seconds at a process's first layer call).

Imported only where numba is importable (:func:`lmpcil.mpc._kernels.kernels`).
"""

# ruff: noqa: N803, N806

from __future__ import annotations

import numpy as np
from numba import njit

#: The largest float64 (``nan_to_num``'s bound for an infinity).
_BIG = float(np.finfo(np.float64).max)


# ---- eliminate kernel
# The state elimination's recursion, compiled.
@njit(cache=True)
def eliminate(x0, a, bm, c, lead):
    """``x_k = z_k + G_k U`` (with ``lead`` leading columns of ``G`` for ``x0`` when
    ``lead = nx``: ``G_0 = [I | 0]``): the recursion of
    :func:`lmpcil.mpc.condense.eliminate_states_numpy`, on the nonzero columns only."""
    batch, n, nx, nu = a.shape[0], a.shape[1], a.shape[3], bm.shape[3]
    z = np.empty((batch, n + 1, nx))
    G = np.zeros((batch, n + 1, nx, lead + n * nu))
    for b in range(batch):
        for i in range(nx):
            z[b, 0, i] = x0[b, i]
        if lead:
            for i in range(nx):
                G[b, 0, i, i] = 1.0
        for k in range(n):
            width = lead + k * nu
            for i in range(nx):
                acc = c[b, k, i]
                for j in range(nx):
                    acc += a[b, k, i, j] * z[b, k, j]
                z[b, k + 1, i] = acc
                for j in range(nx):
                    aij = a[b, k, i, j]
                    for col in range(width):
                        G[b, k + 1, i, col] += aij * G[b, k, j, col]
                for q in range(nu):
                    G[b, k + 1, i, width + q] = bm[b, k, i, q]
    return z, G


# ---- kkt parts
# The range-space solve's pieces: a Cholesky factorization, the solve from the factors,
# the residual with its scale.
@njit(cache=True)
def _chol(a, k):
    """In-place lower Cholesky factor of ``a[:k, :k]``; False where a pivot is not
    positive beyond round-off of the largest diagonal entry."""
    big = 0.0
    for i in range(k):
        big = max(big, abs(a[i, i]))
    floor = 1e-14 * max(big, 1e-300)
    for j in range(k):
        d = a[j, j]
        for q in range(j):
            d -= a[j, q] * a[j, q]
        if not d > floor:
            return False
        d = np.sqrt(d)
        a[j, j] = d
        for i in range(j + 1, k):
            s = a[i, j]
            for q in range(j):
                s -= a[i, q] * a[j, q]
            a[i, j] = s / d
    return True


@njit(cache=True)
def _solve(L, S, W, n, k, t, bb, x, y):
    """``[[H, A'], [A, 0]] [x; y] = [t; bb]`` from ``L L' = H``, ``W = L^-1 A'``,
    ``S = chol(W' W)``."""
    u = t.copy()
    for i in range(n):  # u = L^-1 t
        for q in range(i):
            u[i] -= L[i, q] * u[q]
        u[i] /= L[i, i]
    r = np.empty(k)
    for j in range(k):  # W' u - bb
        acc = -bb[j]
        for i in range(n):
            acc += W[i, j] * u[i]
        r[j] = acc
    for i in range(k):  # S y = r (two triangular solves)
        for q in range(i):
            r[i] -= S[i, q] * r[q]
        r[i] /= S[i, i]
    for i in range(k - 1, -1, -1):
        for q in range(i + 1, k):
            r[i] -= S[q, i] * r[q]
        r[i] /= S[i, i]
    for j in range(k):
        y[j] = r[j]
    for i in range(n):  # x = L^-T (u - W y)
        acc = u[i]
        for j in range(k):
            acc -= W[i, j] * r[j]
        u[i] = acc
    for i in range(n - 1, -1, -1):
        for q in range(i + 1, n):
            u[i] -= L[q, i] * u[q]
        u[i] /= L[i, i]
    for i in range(n):
        x[i] = u[i]


@njit(cache=True)
def _residual(Hb, A, n, k, t, bb, x, y, r1, r2):
    """``r = [t; bb] - K [x; y]``; returns the scale ``max(1, |rhs|, (|K| |z|)_i)``."""
    big = 1.0
    for i in range(n):
        acc = t[i]
        mag = abs(t[i])
        for q in range(n):
            acc -= Hb[i, q] * x[q]
            mag += abs(Hb[i, q] * x[q])
        for j in range(k):
            acc -= A[j, i] * y[j]
            mag += abs(A[j, i] * y[j])
        r1[i] = acc
        big = max(big, mag)
    for j in range(k):
        acc = bb[j]
        mag = abs(bb[j])
        for q in range(n):
            acc -= A[j, q] * x[q]
            mag += abs(A[j, q] * x[q])
        r2[j] = acc
        big = max(big, mag)
    return big


# ---- kkt kernel
# The equality-constrained KKT solve on the active rows by the range-space method,
# compiled.
@njit(cache=True)
def _kkt_element(Hb, Cb, act, t, bot, L, xb_out, yb_out):
    """One element of :func:`kkt_range_space` (``yb_out`` holds ``-bottom`` already);
    False where it is not certified."""
    n = Cb.shape[1]
    rows = np.nonzero(act)[0]
    k = len(rows)
    L[:, :] = Hb
    if not _chol(L, n):
        return False
    A = np.empty((k, n))
    bb = np.empty(k)
    for j in range(k):
        A[j] = Cb[rows[j]]
        bb[j] = bot[rows[j]]
    W = np.empty((n, k))
    for j in range(k):  # W = L^-1 A'
        for i in range(n):
            acc = A[j, i]
            for q in range(i):
                acc -= L[i, q] * W[q, j]
            W[i, j] = acc / L[i, i]
    S = np.empty((k, k))
    for i in range(k):
        for j in range(i + 1):
            acc = 0.0
            for q in range(n):
                acc += W[q, i] * W[q, j]
            S[i, j] = acc
            S[j, i] = acc
    if k and not _chol(S, k):
        return False
    xb, yb = np.empty(n), np.empty(k)
    _solve(L, S, W, n, k, t, bb, xb, yb)
    r1, r2 = np.empty(n), np.empty(k)
    _residual(Hb, A, n, k, t, bb, xb, yb, r1, r2)
    dx, dy = np.empty(n), np.empty(k)
    _solve(L, S, W, n, k, r1, r2, dx, dy)
    xb += dx
    yb += dy
    tol = 1e-13 * _residual(Hb, A, n, k, t, bb, xb, yb, r1, r2)
    good = tol == tol  # a NaN anywhere fails (NaN compares false)
    for i in range(n):
        good = good and abs(r1[i]) <= tol
    for j in range(k):
        good = good and abs(r2[j]) <= tol
    if not good:
        return False
    xb_out[:] = xb
    for j in range(k):
        yb_out[rows[j]] = yb[j]
    return True


@njit(cache=True)
def kkt_range_space(H, C, active, top, bottom):
    """Per element, ``[[H, C_A'], [C_A, 0]] [x; y_A] = [top; bottom_A]`` over the active
    rows ``A``, and ``y_i = -bottom_i`` on the others (the convention of
    :func:`lmpcil.mpc.kkt.reduced_kkt_solve`): ``H = L L'`` (Cholesky), ``W = L^-1 C_A'``,
    the Schur complement ``S = W' W`` (Cholesky), then ``y_A`` and ``x`` by triangular
    solves, and one step of iterative refinement with the same factors. ``ok`` (B,) is
    False where a factorization meets a pivot at round-off (``H`` not positive definite,
    dependent active rows) or the refined residual is above ``1e-13`` of the system's
    scale: the caller solves those elements by LU (which also decides singularity)."""
    batch, m, n = C.shape
    x = np.zeros((batch, n))
    y = -bottom.copy()
    ok = np.zeros(batch, dtype=np.bool_)
    L = np.empty((n, n))
    for b in range(batch):  # an element writes x[b], y[b] only once it is certified
        ok[b] = _kkt_element(H[b], C[b], active[b], top[b], bottom[b], L, x[b], y[b])
    return x, y, ok


# ---- nan helpers
# ``(clean, mx)``: NumPy's ``nan_to_num`` of one value and ``maximum`` of two (NaN if
# either is), compiled.


@njit(cache=True, inline="always")
def _clean(a):
    if a != a:
        return 0.0
    return min(max(a, -_BIG), _BIG)


@njit(cache=True, inline="always")
def _mx(a, b):
    if a != a or b != b:
        return a + b
    return a if a >= b else b


# ---- optimality kernel
# :func:`lmpcil.mpc.kkt._optimality_error_numpy`, one pass per element.
@njit(cache=True)
def optimality_error(v, y, H, g, C, lower, upper):
    batch, m, n = C.shape
    out = np.empty(batch)
    for b in range(batch):
        err = 0.0
        cy = np.zeros(n)
        for i in range(m):
            cv = 0.0
            for j in range(n):
                cv += C[b, i, j] * v[b, j]
                cy[j] += C[b, i, j] * y[b, i]
            lo, up, yi = lower[b, i], upper[b, i], y[b, i]
            infeas = _mx(_mx(cv - up, lo - cv), 0.0)
            pos, neg = _mx(yi, 0.0), _mx(-yi, 0.0)
            fu, fl = np.isfinite(up), np.isfinite(lo)
            sign = _mx(0.0 if fu else pos, 0.0 if fl else neg)
            comp_up = pos * abs(up - cv if fu else 0.0)
            comp_lo = neg * abs(cv - lo if fl else 0.0)
            err = _mx(_mx(_mx(err, infeas), _mx(sign, comp_up)), comp_lo)
        for j in range(n):
            hv = 0.0
            for q in range(n):
                hv += H[b, j, q] * v[b, q]
            err = _mx(err, abs(hv + g[b, j] + cy[j]))
        out[b] = err
    return out


# ---- checks kernel
# The tests of a polish round (:func:`lmpcil.mpc.polish._round_checks`), one pass per
# element: the same quantities, NaN and infinity handled as there (``nan_to_num`` of the
# point, NaN-propagating maxima).
@njit(cache=True)
def _checks_element(Hb, gb, Cb, lb, ub, fu, fl, lo, up, vb, yb, tols, wrong, worst, ov_u, ov_l):
    """``(ok, finite, solved_eq, has_wrong)`` of one element; fills its four rows."""
    n, m = vb.shape[0], yb.shape[0]
    feas_tol, stat_tol, row_tol = tols[0], tols[1], tols[2]
    finite = True
    for j in range(n):
        finite = finite and np.isfinite(vb[j])
    ymax = 0.0
    for i in range(m):
        finite = finite and np.isfinite(yb[i])
        ymax = _mx(ymax, abs(_clean(yb[i])))
    vn = np.empty(n)
    for j in range(n):
        vn[j] = _clean(vb[j])
    ytol = 1e-12 * _mx(ymax, 1.0)
    has_wrong, viol, off = False, 0.0, 0.0
    cy = np.zeros(n)
    for i in range(m):
        cv = 0.0
        for j in range(n):
            cv += Cb[i, j] * vn[j]
        yi = _clean(yb[i])
        for j in range(n):
            cy[j] += Cb[i, j] * yi
        su = max(abs(ub[i]), 1.0) if fu[i] else 1.0
        sl = max(abs(lb[i]), 1.0) if fl[i] else 1.0
        ov_u[i] = (cv - ub[i]) / su if (not up[i] and fu[i]) else 0.0
        ov_l[i] = (lb[i] - cv) / sl if (not lo[i] and fl[i]) else 0.0
        w = -yb[i] if up[i] else (yb[i] if lo[i] else 0.0)
        wrong[i] = _clean(w)
        has_wrong = has_wrong or wrong[i] > ytol
        worst[i] = _mx(ov_u[i], ov_l[i])
        viol = _mx(viol, worst[i])
        if up[i] or lo[i]:
            bnd = (ub[i] if fu[i] else 0.0) if up[i] else (lb[i] if fl[i] else 0.0)
            off = _mx(off, abs(cv - bnd) / (su if up[i] else sl))
    stat, scale = 0.0, 1.0
    for j in range(n):
        hv = 0.0
        for q in range(n):
            hv += Hb[j, q] * vn[q]
        stat = _mx(stat, abs(hv + gb[j] + cy[j]))
        scale = _mx(scale, _mx(_mx(abs(gb[j]), abs(hv)), abs(cy[j])))
    solved_eq = off <= row_tol and stat <= stat_tol * scale
    ok = finite and solved_eq and not has_wrong and not viol > feas_tol
    return ok, finite, solved_eq, has_wrong


@njit(cache=True)
def round_checks(H, g, C, lower, upper, fin_u, fin_l, lo, up, v, y, tols):
    """``(ok, finite, solved_eq, has_wrong, wrong, worst, over_up, over_lo)`` of a
    round at ``(v, y)`` on the set ``(lo, up)``; ``tols``: ``(feas, stat, row)``."""
    batch, m = y.shape
    flags = np.zeros((4, batch), dtype=np.bool_)
    wrong, worst = np.empty((batch, m)), np.empty((batch, m))
    over_up, over_lo = np.empty((batch, m)), np.empty((batch, m))
    for b in range(batch):
        out = _checks_element(
            H[b], g[b], C[b], lower[b], upper[b], fin_u[b], fin_l[b], lo[b], up[b], v[b],
            y[b], tols, wrong[b], worst[b], over_up[b], over_lo[b],
        )  # fmt: skip
        for k in range(4):
            flags[k, b] = out[k]
    return flags[0], flags[1], flags[2], flags[3], wrong, worst, over_up, over_lo


# ---- rows kernel
# A nonlinear row group's matrix on the inputs, compiled.
@njit(cache=True)
def nonlinear_rows(hx, hu, G, ks, nu, with_inputs):
    """``Cg[b, k] = hx[b, k] G[b, ks[k]]`` (+ ``hu[b, k]`` on the columns of ``u_{ks[k]}``
    where ``with_inputs``), ``(B, K, r, N nu)``, over the nonzero columns of ``G_k`` only
    (the inputs before stage ``k``: the first ``k nu``), without gathering ``G``'s
    stages: :func:`lmpcil.mpc.condense._nonlinear_rows`'s products."""
    batch, kk, r, nx = hx.shape
    n_u = G.shape[3]
    out = np.zeros((batch, kk, r, n_u))
    for b in range(batch):
        for k in range(kk):
            st = ks[k]
            width = min(st * nu, n_u)
            for i in range(r):
                for j in range(nx):
                    h = hx[b, k, i, j]
                    if h == 0.0:
                        continue
                    for c in range(width):
                        out[b, k, i, c] += h * G[b, st, j, c]
                if with_inputs:
                    for q in range(nu):
                        out[b, k, i, st * nu + q] += hu[b, k, i, q]
    return out


# ---- cost kernels
# The cost's ``(H, g)`` and its vector-Jacobian product with a dense ``dH``, compiled.
@njit(cache=True)
def cost_hg(Gf, idx, width, ws, rs, su_cols, su_vals, wu, ru):
    """``H = 2 (M' diag(ws) M + Su' diag(wu) Su)``, ``g = 2 (M' (ws rs) + Su' (wu ru))``
    with ``M_j = Gf[:, idx[j]]`` (nonzero in its first ``width[j]`` columns only: a state
    row at stage ``k`` depends on ``u_0 .. u_{k-1}``) and ``Su`` given by its nonzeros
    (``su_cols[j]``, -1 where none, ``su_vals[j]``)."""
    batch, n = Gf.shape[0], Gf.shape[2]
    H = np.zeros((batch, n, n))
    g = np.zeros((batch, n))
    kmax = su_cols.shape[1]
    for b in range(batch):
        for j in range(idx.shape[0]):
            w = 2.0 * ws[b, j]
            row = idx[j]
            for a in range(width[j]):
                ma = w * Gf[b, row, a]
                if ma == 0.0:
                    continue
                g[b, a] += ma * rs[b, j]
                for c in range(a + 1):
                    H[b, a, c] += ma * Gf[b, row, c]
        for j in range(su_cols.shape[0]):
            w = 2.0 * wu[b, j]
            for p in range(kmax):
                a = su_cols[j, p]
                if a < 0:
                    continue
                va = w * su_vals[j, p]
                g[b, a] += va * ru[b, j]
                for q in range(kmax):
                    c = su_cols[j, q]
                    if 0 <= c <= a:
                        H[b, a, c] += va * su_vals[j, q]
        for a in range(n):
            for c in range(a):
                H[b, c, a] = H[b, a, c]
    return H, g


@njit(cache=True)
def cost_hg_vjp(Gf, idx, width, ws, rs, su_cols, su_vals, wu, ru, dH, dg):
    """The vector-Jacobian product of :func:`cost_hg` in ``(ws, rs, wu, ru)``: with
    ``t_j = M_j . dg`` and ``q_j = M_j' dH M_j``, ``dws = 2 (q + rs t)``, ``drs = 2 ws t``
    (and likewise for the input rows)."""
    batch = Gf.shape[0]
    dws, drs = np.zeros(ws.shape), np.zeros(rs.shape)
    dwu, dru = np.zeros(wu.shape), np.zeros(ru.shape)
    kmax = su_cols.shape[1]
    for b in range(batch):
        for j in range(idx.shape[0]):
            row, wd = idx[j], width[j]
            t = 0.0
            q = 0.0
            for a in range(wd):
                ma = Gf[b, row, a]
                if ma == 0.0:
                    continue
                t += ma * dg[b, a]
                s = 0.0
                for c in range(wd):
                    s += dH[b, a, c] * Gf[b, row, c]
                q += ma * s
            dws[b, j] = 2.0 * (q + rs[b, j] * t)
            drs[b, j] = 2.0 * ws[b, j] * t
        for j in range(su_cols.shape[0]):
            t = 0.0
            q = 0.0
            for p in range(kmax):
                a = su_cols[j, p]
                if a < 0:
                    continue
                va = su_vals[j, p]
                t += va * dg[b, a]
                for r in range(kmax):
                    c = su_cols[j, r]
                    if c >= 0:
                        q += va * dH[b, a, c] * su_vals[j, r]
            dwu[b, j] = 2.0 * (q + ru[b, j] * t)
            dru[b, j] = 2.0 * wu[b, j] * t
    return dws, drs, dwu, dru


# ---- cost factor kernels
# The cost's vector-Jacobian products in ``g`` alone and in ``H`` for ``dH = lam v'``
# (the KKT adjoint's), compiled.
@njit(cache=True)
def cost_g_vjp(Gf, idx, width, ws, rs, su_cols, su_vals, wu, ru, dg):
    """:func:`cost_hg_vjp` with ``dH = 0``: ``dws = 2 rs t``, ``drs = 2 ws t`` with
    ``t_j = M_j . dg`` (one pass over each row's ``width`` columns, not its square)."""
    batch = Gf.shape[0]
    dws, drs = np.zeros(ws.shape), np.zeros(rs.shape)
    dwu, dru = np.zeros(wu.shape), np.zeros(ru.shape)
    kmax = su_cols.shape[1]
    for b in range(batch):
        for j in range(idx.shape[0]):
            row = idx[j]
            t = 0.0
            for a in range(width[j]):
                t += Gf[b, row, a] * dg[b, a]
            dws[b, j] = 2.0 * rs[b, j] * t
            drs[b, j] = 2.0 * ws[b, j] * t
        for j in range(su_cols.shape[0]):
            t = 0.0
            for p in range(kmax):
                a = su_cols[j, p]
                if a >= 0:
                    t += su_vals[j, p] * dg[b, a]
            dwu[b, j] = 2.0 * ru[b, j] * t
            dru[b, j] = 2.0 * wu[b, j] * t
    return dws, drs, dwu, dru


@njit(cache=True)
def cost_h_outer_vjp(Gf, idx, width, su_cols, su_vals, lam, v):
    """The vector-Jacobian product of ``H`` of :func:`cost_hg` in ``(ws, wu)`` for
    ``dH = lam v'``: ``m_j' dH m_j = (m_j . lam)(m_j . v)``, so ``dws_j = 2 (M_j . lam)
    (M_j . v)`` (and likewise for the input rows), in ``O(rows x width)`` instead of the
    ``O(rows x width^2)`` of a dense ``dH``. ``lam``, ``v``: ``(B, n)`` (the inputs'
    part of the QP's adjoint and solution)."""
    batch = Gf.shape[0]
    dws = np.zeros((batch, idx.shape[0]))
    dwu = np.zeros((batch, su_cols.shape[0]))
    kmax = su_cols.shape[1]
    for b in range(batch):
        for j in range(idx.shape[0]):
            row = idx[j]
            ta = 0.0
            tb = 0.0
            for a in range(width[j]):
                m = Gf[b, row, a]
                ta += m * lam[b, a]
                tb += m * v[b, a]
            dws[b, j] = 2.0 * ta * tb
        for j in range(su_cols.shape[0]):
            ta = 0.0
            tb = 0.0
            for p in range(kmax):
                a = su_cols[j, p]
                if a >= 0:
                    ta += su_vals[j, p] * lam[b, a]
                    tb += su_vals[j, p] * v[b, a]
            dwu[b, j] = 2.0 * ta * tb
    return dws, dwu


# ---- the warm closed-loop step's QP, fused
# :func:`lmpcil.mpc.warm_step._step` from the model's step to the plan, in one call.
@njit(cache=True)
def _warm_constant_terms(x_next, a, bm, xbar, ubar):
    """``c = x_next - A xbar - B ubar`` per stage, and whether ``x_next``, ``A``, ``B`` are
    all finite."""
    batch, n, nx = xbar.shape
    nu = ubar.shape[2]
    c = np.empty((batch, n, nx))
    finite = True
    for b in range(batch):
        for k in range(n):
            for i in range(nx):
                acc = x_next[b, k, i]
                finite = finite and np.isfinite(acc)
                for j in range(nx):
                    finite = finite and np.isfinite(a[b, k, i, j])
                    acc -= a[b, k, i, j] * xbar[b, k, j]
                for q in range(nu):
                    finite = finite and np.isfinite(bm[b, k, i, q])
                    acc -= bm[b, k, i, q] * ubar[b, k, q]
                c[b, k, i] = acc
    return c, finite


@njit(cache=True)
def _pd_by_trace(H, wu, pd):
    """Whether every element's ``trace(H) < pd[0] (pd[1] min(wu))`` (the trace bound of
    :func:`lmpcil.mpc.condense.pd_by_bound`)."""
    for b in range(H.shape[0]):
        trace, wmin = 0.0, np.inf
        for i in range(H.shape[1]):
            trace += H[b, i, i]
        for j in range(wu.shape[1]):
            wmin = min(wmin, wu[b, j])
        if not trace < pd[0] * (pd[1] * wmin):
            return False
    return True


@njit(cache=True)
def _warm_rows(Gf, zf, row_state, row_e, lo_c, hi_c, prev_lo, prev_up, perm):
    """The rows ``(C, lower, upper)`` (row ``i``: state row ``row_state[i]`` of ``x = zf + Gf
    U``, or the constant ``row_e[i]`` where ``row_state[i] < 0``; bounds less the state's
    ``zf``), the shifted set ``(lo, up)`` kept where its bound is finite, the bounds'
    finiteness, the set's rows and the polish's right-hand side on them."""
    batch, n_u, m = Gf.shape[0], Gf.shape[2], row_state.shape[0]
    C = np.empty((batch, m, n_u))
    lower, upper = np.empty((batch, m)), np.empty((batch, m))
    lo, up = np.zeros((batch, m), dtype=np.bool_), np.zeros((batch, m), dtype=np.bool_)
    fin_u = np.empty((batch, m), dtype=np.bool_)
    fin_l = np.empty((batch, m), dtype=np.bool_)
    act = np.empty((batch, m), dtype=np.bool_)
    bottom = np.empty((batch, m))
    for b in range(batch):
        for i in range(m):
            s = row_state[i]
            shift = 0.0
            if s >= 0:
                shift = zf[b, s]
                for col in range(n_u):
                    C[b, i, col] = Gf[b, s, col]
            else:
                for col in range(n_u):
                    C[b, i, col] = row_e[i, col]
            lower[b, i] = lo_c[b, i] - shift
            upper[b, i] = hi_c[b, i] - shift
            fu, fl = np.isfinite(upper[b, i]), np.isfinite(lower[b, i])
            fin_u[b, i], fin_l[b, i] = fu, fl
            u_act = prev_up[b, perm[i]] and fu
            l_act = prev_lo[b, perm[i]] and fl and not u_act
            up[b, i], lo[b, i] = u_act, l_act
            act[b, i] = u_act or l_act
            bnd = 0.0
            if u_act:
                bnd = upper[b, i]
            elif l_act:
                bnd = lower[b, i]
            bottom[b, i] = bnd
    return C, lower, upper, lo, up, fin_u, fin_l, act, bottom


@njit(cache=True)
def warm_plan(z, G, v, xbar, ubar):
    """The plan's states ``x = z + G v`` and the step of the linearization point: the
    largest change of a state (stages ``0..N-1``) or an input from ``(xbar, ubar)``."""
    batch, nn, nx, n_u = G.shape
    n, nu = nn - 1, ubar.shape[2]
    x = np.zeros((batch, nn, nx))
    step = np.zeros(batch)
    for b in range(batch):
        worst = 0.0
        for k in range(nn):
            for i in range(nx):
                acc = z[b, k, i]
                for col in range(n_u):
                    acc += G[b, k, i, col] * v[b, col]
                x[b, k, i] = acc
                if k < n:
                    worst = max(worst, abs(acc - xbar[b, k, i]))
        for k in range(n):
            for q in range(nu):
                worst = max(worst, abs(v[b, k * nu + q] - ubar[b, k, q]))
        step[b] = worst
    return x, step


@njit(cache=True)
def warm_qp(x_next, a, bm, cidx, cwidth, ws, ref_s, su_cols, su_vals, wu, ru, row_state, row_e,
            lo_c, hi_c, prev_lo, prev_up, perm, pd, tols, ubar, xbar):  # fmt: skip
    """The warm step's QP and its first polish round: the model's step ``x_next`` and
    Jacobians ``a``, ``bm`` at ``(xbar, ubar)`` checked finite, the states eliminated
    (:func:`eliminate`, ``x = z + G U``), the cost's ``(H, g)`` (:func:`cost_hg` with ``rs =
    zf[cidx] - ref_s``), the certificate of positive definiteness by the trace bound
    (:func:`_pd_by_trace`), the rows and the shifted active set (:func:`_warm_rows`: ``prev_lo``,
    ``prev_up`` permuted by ``perm``), one polish round on it (:func:`kkt_range_space`,
    :func:`round_checks` with ``tols``), the KKT error (:func:`optimality_error`) and the plan
    with its step (:func:`warm_plan`).

    Returns ``(status, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step)``: status 0
    where every element is certified (the answer is the polish's), 1 where the trace bound
    does not certify ``H``, 3 where the model's step or Jacobians are not finite (the rest is
    not computed after either), 2 where the round does not certify every element (the rounds
    then go on in NumPy from ``lo``, ``up``)."""
    batch, n, nx = xbar.shape
    nn, n_u, m = n + 1, n * ubar.shape[2], row_state.shape[0]
    c, finite = _warm_constant_terms(x_next, a, bm, xbar, ubar)
    z, G = np.zeros((batch, nn, nx)), np.zeros((batch, nn, nx, n_u))
    H, g = np.zeros((batch, n_u, n_u)), np.zeros((batch, n_u))
    C, lower, upper = np.zeros((batch, m, n_u)), np.zeros((batch, m)), np.zeros((batch, m))
    lo, up = np.zeros((batch, m), dtype=np.bool_), np.zeros((batch, m), dtype=np.bool_)
    v, y, err = np.zeros((batch, n_u)), np.zeros((batch, m)), np.zeros(batch)
    x, step = np.zeros((batch, nn, nx)), np.zeros(batch)
    if not finite:
        return 3, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step
    z, G = eliminate(np.ascontiguousarray(xbar[:, 0]), a, bm, c, 0)
    Gf, zf = G.reshape(batch, nn * nx, n_u), z.reshape(batch, nn * nx)
    rs = np.empty((batch, cidx.shape[0]))
    for b in range(batch):
        for j in range(cidx.shape[0]):
            rs[b, j] = zf[b, cidx[j]] - ref_s[b, j]
    H, g = cost_hg(Gf, cidx, cwidth, ws, rs, su_cols, su_vals, wu, ru)
    if not _pd_by_trace(H, wu, pd):
        return 1, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step
    rows = _warm_rows(Gf, zf, row_state, row_e, lo_c, hi_c, prev_lo, prev_up, perm)
    C, lower, upper, lo, up, fin_u, fin_l, act, bottom = rows
    v, y, solved = kkt_range_space(H, C, act, -g, bottom)
    ok = round_checks(H, g, C, lower, upper, fin_u, fin_l, lo, up, v, y, tols)[0]
    for b in range(batch):
        good = solved[b] and ok[b]
        for col in range(n_u):
            good = good and np.isfinite(v[b, col])
        if not good:
            return 2, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step
    err = optimality_error(v, y, H, g, C, lower, upper)
    x, step = warm_plan(z, G, v, xbar, ubar)
    return 0, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step


# ---- a cold solve's acceptance of DAQP's answer, fused
# :func:`lmpcil.mpc.qp._solve_cold_numpy`'s reading of DAQP's answer, in one call.
@njit(cache=True)
def daqp_accept(H, g, C, lower, upper, x, y, rule, tols):
    """DAQP's answer ``(x, y)`` read as :func:`lmpcil.mpc.qp._solve_cold_numpy` reads it:
    non-finite entries cleaned (``nan_to_num``), the active set classified
    (:meth:`~lmpcil.mpc.polish.ActiveSetRule.classify_numpy` with ``rule = (dual_tol,
    primal_tol)``), the duals kept on that set only, the checks of a polish round at the
    answer (:func:`round_checks` with ``tols``: the exact acceptance's), and the KKT error of
    the answer (:func:`optimality_error`).

    Returns ``(v, y, at_lower, at_upper, ok, err)``: the elements not ``ok`` are the polish's
    to correct from the set ``(at_lower, at_upper)``."""
    batch, m, n = C.shape
    v = np.empty((batch, n))
    yk = np.zeros((batch, m))
    y0 = np.empty(m)
    at_lo = np.zeros((batch, m), dtype=np.bool_)
    at_up = np.zeros((batch, m), dtype=np.bool_)
    fin_u = np.empty((batch, m), dtype=np.bool_)
    fin_l = np.empty((batch, m), dtype=np.bool_)
    for b in range(batch):
        for j in range(n):
            v[b, j] = _clean(x[b, j])
        scale = 1.0
        for i in range(m):
            y0[i] = _clean(y[b, i])
            scale = max(scale, abs(y0[i]))
        for i in range(m):
            cv = 0.0
            for j in range(n):
                cv += C[b, i, j] * v[b, j]
            lo_i, up_i, yi = lower[b, i], upper[b, i], y0[i]
            fu, fl = np.isfinite(up_i), np.isfinite(lo_i)
            fin_u[b, i], fin_l[b, i] = fu, fl
            strong = abs(yi) > rule[0] * scale
            on_up = (up_i - cv) <= rule[1] * max(abs(up_i), 1.0)
            on_lo = (cv - lo_i) <= rule[1] * max(abs(lo_i), 1.0)
            a_up = strong and yi > 0 and on_up and fu
            a_lo = strong and yi < 0 and on_lo and fl and not a_up
            at_up[b, i], at_lo[b, i] = a_up, a_lo
            if a_up or a_lo:
                yk[b, i] = yi
    ok = round_checks(H, g, C, lower, upper, fin_u, fin_l, at_lo, at_up, v, yk, tols)[0]
    err = optimality_error(v, yk, H, g, C, lower, upper)
    return v, yk, at_lo, at_up, ok, err
