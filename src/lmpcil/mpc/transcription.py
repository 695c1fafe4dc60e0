"""A declared :class:`~lmpcil.mpc.problem.MPCProblem` as a CasADi NLP (:class:`NLPTranscription`),
the part of the NLP layer (:mod:`lmpcil.mpc.nlp`) that writes the problem down; solving,
polishing and differentiating it are :class:`~lmpcil.mpc.nlp.NLPMPC`'s.

How the declaration is transcribed
----------------------------------
Nothing of a model, a cost or a constraint is written a second time here: every function of
the declaration is *evaluated* on CasADi symbols.

* **Dynamics**: ``x_{k+1} = problem.dynamics.symbolic_step(x_k, u_k, p, casadi_ops(ca))``, the
  RK4 step (``dt``, ``substeps``) of the declared ``ode`` written against the math namespace
  :mod:`lmpcil.mpc.ops`; dynamics given only as a torch ``step`` are refused
  (:class:`~lmpcil.errors.InvalidInputError`).
* **Cost**: each :class:`~lmpcil.mpc.problem.LSQ` term adds ``sum_k sum_i w_ki (r_ki - ref_ki)^2``
  with the stage conventions of :mod:`lmpcil.mpc.condense` (state-only terms over stages
  ``0..N``, terms with inputs over ``0..N-1``; a rate term's residual is ``u_k - u_{k-1}``,
  with the ``previous`` parameter at ``k = 0``, or ``k = 0`` left out when ``previous`` is None).
  Weights and references are evaluated by :func:`~lmpcil.mpc.problem.evaluate_value` on the
  CasADi parameter symbols and broadcast against ``(stages, rows)`` with numpy's rules (a
  scalar for all, a ``(rows,)`` parameter per component, ``(K, 1)`` per stage, ``(K, rows)``
  both). This is the QP layer's objective exactly (its QP has ``H = 2 M'WM``): no factor 1/2.
* **Constraints**: :class:`~lmpcil.mpc.problem.Box`, :class:`~lmpcil.mpc.problem.LinearRows`
  and :class:`~lmpcil.mpc.problem.Nonlinear` (``h`` evaluated with the CasADi namespace), over
  the same stages. A hard :class:`Box` with constant bounds on decision variables becomes
  variable bounds (``lbx/ubx``). Every other group is rows of ``g``: with constant bounds, one
  row ``lo <= c <= hi`` per entry; with parametric bounds, upper rows ``c - hi(p) <= 0`` then
  lower rows ``c - lo(p) >= 0``, the parameters inside the *expressions* (never in ``lbg/ubg``,
  where their derivatives would be lost: Opti moves such right-hand sides into ``lbg/ubg`` and
  ``du0/dx0`` comes out zero). A soft group (:class:`~lmpcil.mpc.problem.Soft`) gets
  one slack ``e >= 0`` per row and its rows become ``c - e <= hi`` and ``c + e >= lo``, cost
  ``l1 sum e + l2/2 sum e^2``, as in the QP layer.
* **Parameters**: the CasADi parameter vector is ``p = (x_0, every declared parameter
  flattened, in declaration order)``; learnable, runtime and fixed values come from
  :meth:`Parametrization.bind(problem.parameters).resolve(...)
  <lmpcil.mpc.problem.BoundParameters.resolve>`, and the backward pass returns the gradient
  for ``x_0`` and every parameter (autograd keeps the learnable ones).

Why the namespace route: one function of ``(x, u, p, mx)`` is the model for torch (the QP
layer, the simulator) and for CasADi, so the two layers cannot drift apart; CasADi sees the
model as an expression graph (SX), so IPOPT gets exact Hessians of the Lagrangian and the
backward pass exact second derivatives; and no torch callback is evaluated inside the solver
(no Python round trip per function or derivative evaluation).

Transcription: multiple shooting. The decision vector is ``w = (u_0, x_1, u_1, x_2, ...,
u_{N-1}, x_N)``, then the slacks of the soft groups (in declaration order, stage-major).
Rows of ``g``: the ``nx N`` dynamics defects, then the constraint groups in declaration order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .errors import (
    InvalidInputError,
    import_optional,
)
from .ops import casadi_ops
from .problem import (
    Box,
    LinearRows,
    MPCProblem,
    Nonlinear,
    evaluate_value,
    involves_inputs,
    stage_indices,
)


def import_casadi() -> Any:
    """Import CasADi, or raise :class:`MissingDependencyError` naming the ``nlp`` extra."""
    return import_optional("casadi", "nlp", "the NLP-MPC layer")


# ------------------------------------------------------------------------------ helpers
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
            self.buf.set_arg(i, a.data)  # the buffer of the array itself
        for i, r in enumerate(self.res):
            self.buf.set_res(i, r.data)

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = np.asarray(src, dtype=np.float64).ravel()
        self.eval()
        return [r.T.copy() for r in self.res]


def _as_sx(ca: Any, value, owner: str, attr: str):
    """A declared value evaluated at the CasADi parameters, as an SX matrix (numpy's 2-D view:
    a number is 1 x 1, a vector a row)."""
    if isinstance(value, ca.SX):
        return value
    if isinstance(value, ca.DM):
        return ca.SX(value)
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return ca.SX(float(arr))
    if arr.ndim == 1:
        return ca.SX(ca.DM(arr.reshape(1, -1)))
    if arr.ndim == 2:
        return ca.SX(ca.DM(arr))
    raise InvalidInputError(
        f"{owner!r}: {attr} has shape {arr.shape}; values broadcast "
        "against (stages, rows) and have at most 2 dimensions"
    )


def _broadcast(ca: Any, value, k: int, r: int, owner: str, attr: str) -> list:
    """A value (SX of numpy's 2-D shape) broadcast to ``(k, r)``, its entries stage-major.

    The CasADi counterpart of ``_bkr`` in :mod:`lmpcil.mpc.condense`: ``1 x 1`` for all,
    ``1 x r`` per component (a ``(r,)`` parameter), ``k x 1`` per stage, ``k x r`` both.
    """
    m = _as_sx(ca, value, owner, attr)
    a, b = int(m.shape[0]), int(m.shape[1])
    if (a, b) == (1, 1):
        m = ca.repmat(m, k, r)
    elif a == 1 and b == r:
        m = ca.repmat(m, k, 1)
    elif a == k and b == 1:
        m = ca.repmat(m, 1, r)
    elif (a, b) != (k, r):
        raise InvalidInputError(
            f"{owner!r}: {attr} of shape ({a}, {b}) does not broadcast against its "
            f"(stages, rows) = ({k}, {r})"
        )
    return [m[i, j] for i in range(k) for j in range(r)]


def _symbolic(what: str, fn, *args):
    """A user function on CasADi symbols, with an error that says what to write instead of
    what CasADi cannot do (``p["c"][..., 0]``: use ``mx.unstack(p["c"])[0]``)."""
    try:
        return fn(*args)
    except (NotImplementedError, TypeError, IndexError) as exc:
        raise InvalidInputError(
            f"{what} cannot be evaluated on CasADi symbols for the NLP layer "
            f"({type(exc).__name__}: {str(exc).strip().splitlines()[0]}); write it against the "
            "math namespace only: take "
            "the components of a vector (a state, an input or a vector parameter) with "
            "mx.unstack(v) rather than v[..., i], and combine them with mx.stack([...])"
        ) from exc


@dataclass
class _GroupRows:
    """Where a constraint group's rows are: variable bounds (``x_idx``) or rows of ``g``.

    ``sides``: arrays of ``g`` row indices, one entry per (stage, component), stage-major (one
    array for ``lo <= c <= hi`` rows, or the upper then the lower rows); ``slack``: the indices
    of the group's slacks in ``w`` (soft groups).
    """

    name: str
    ks: list[int]
    rows: int
    x_idx: np.ndarray | None = None
    sides: list[np.ndarray] = field(default_factory=list)
    slack: np.ndarray | None = None


@dataclass
class _Rows:
    """Entries of ``w`` or of ``g`` as they are laid out: what each is (``key``) and its stage,
    for the warm-start shift; for ``g`` also the expressions (``parts``) and their bounds."""

    key: list[tuple] = field(default_factory=list)
    stage: list[int] = field(default_factory=list)
    parts: list = field(default_factory=list)
    lower: list[float] = field(default_factory=list)
    upper: list[float] = field(default_factory=list)


@dataclass
class _Symbols:
    """The NLP's symbols by stage: states ``xs`` (``xs[0] = x_0``, from ``p``), inputs ``us``,
    the slacks ``e``, the parameter vector ``p`` and the declared parameters for models
    (``model``: vectors as columns) and for values (``values``: vectors as rows)."""

    xs: list
    us: list
    e: Any
    p: Any
    model: dict
    values: dict


# ------------------------------------------------------------------------------ transcription
class NLPTranscription:
    """The multiple-shooting NLP of an :class:`MPCProblem` and its derivative functions (SX).

    Attributes
    ----------
    problem : MPCProblem
    nw, ng, n_p : int
        Numbers of variables, of rows of ``g`` and of CasADi parameters (``nx`` + the declared
        parameters' sizes).
    lbx, ubx, lbg, ubg : numpy arrays
        Bounds (constant; everything parametric is inside ``g``).
    n_dyn : int
        The first ``n_dyn = nx N`` rows of ``g`` are the dynamics equalities.
    groups : list of _GroupRows
        Per constraint group (declaration order), where its rows are.
    param_slices : dict
        Parameter name -> slice of ``p``.
    """

    def __init__(self, problem: MPCProblem):
        ca = import_casadi()
        dyn = problem.dynamics
        if dyn.ode is None:
            raise InvalidInputError(
                f"NLPMPC needs the dynamics of problem {problem.name!r} as a continuous model "
                "Dynamics(ode=f(x, u, p, mx)) written against lmpcil.mpc.ops (so that CasADi "
                "can evaluate it); a torch step= function alone serves the QP layer only"
            )
        mx = casadi_ops(ca)
        self.ca, self.problem = ca, problem
        n, nx, nu = problem.horizon, dyn.nx, dyn.nu
        self.n, self.nx, self.nu = n, nx, nu
        self.block = nx + nu

        # ---- parameters: p = (x0, declared parameters flattened in declaration order)
        self.param_slices: dict[str, slice] = {}
        off = nx
        for par in problem.parameters:
            self.param_slices[par.name] = slice(off, off + par.size)
            off += par.size
        self.n_p = off

        # ---- stages of the constraint groups, slack columns; the symbols
        plan = self._plan_groups()
        w = ca.SX.sym("w", self.nw)
        p = ca.SX.sym("p", self.n_p)
        sym = self._stage_symbols(ca, w, p)
        self.symbols = {"model": sym.model, "values": sym.values}

        # ---- w tables (stage and what each entry is) for the warm-start shift
        w_rows = _Rows()
        for k in range(n):
            w_rows.key += [("u", i) for i in range(nu)] + [("x", i) for i in range(nx)]
            w_rows.stage += [k] * nu + [k + 1] * nx

        # ---- dynamics defects
        g_rows = _Rows()
        for k in range(n):
            g_rows.parts.append(
                sym.xs[k + 1]
                - _symbolic("Dynamics ode", dyn.symbolic_step, sym.xs[k], sym.us[k], sym.model, mx)
            )
            g_rows.lower += [0.0] * nx
            g_rows.upper += [0.0] * nx
            g_rows.key += [("dyn", i) for i in range(nx)]
            g_rows.stage += [k] * nx
        self.n_dyn = nx * n

        # ---- cost
        cost = self._lsq_cost(ca, sym.xs, sym.us, p, sym.values)

        # ---- constraints
        self.groups: list[_GroupRows] = []
        self.lbx, self.ubx = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        bounded = np.zeros(self.nw, dtype=bool)
        for gi, (c, ks, r, slack) in enumerate(plan):
            cost = self._add_group(ca, mx, gi, c, ks, r, slack, sym, cost, g_rows, w_rows, bounded)

        g = ca.vertcat(*g_rows.parts)
        self.ng = int(g.shape[0])
        self.lbg = np.array(g_rows.lower, dtype=np.float64)
        self.ubg = np.array(g_rows.upper, dtype=np.float64)
        self.shift_w = _shift_table(w_rows.key, w_rows.stage)
        self.shift_g = _shift_table(g_rows.key, g_rows.stage)
        self.w, self.p, self.f, self.g = w, p, cost, g
        self._compile_functions(ca, w, p, cost, g)

    # -------------------------------------------------------------- building helpers
    def _plan_groups(self) -> list[tuple[Any, list[int], int, np.ndarray | None]]:
        """Each constraint group's stages, rows and slack columns; sets the sizes of ``w``."""
        problem, n = self.problem, self.n
        plan: list[tuple[Any, list[int], int, np.ndarray | None]] = []
        n_slack = 0
        for c in problem.constraints:
            count = n if involves_inputs(c) else n + 1
            ks = stage_indices(c.stages, count, c.name)
            rows = c.rows
            slack: np.ndarray | None = None
            if c.soft is not None:
                slack = np.arange(n_slack, n_slack + len(ks) * rows)
                n_slack += len(ks) * rows
            plan.append((c, ks, rows, slack))
        self.n_main = self.block * n
        self.n_slack = n_slack
        self.nw = self.n_main + n_slack
        return plan

    def _stage_symbols(self, ca: Any, w: Any, p: Any) -> _Symbols:
        """The stage variables of ``w`` (``x_0`` from ``p``) and the parameters' symbols."""
        n, nx, nu = self.n, self.nx, self.nu
        x0 = p[:nx]
        us = [w[self.block * k : self.block * k + nu] for k in range(n)]
        xs = [x0] + [w[self.block * k + nu : self.block * (k + 1)] for k in range(n)]
        e_all = w[self.n_main :]
        pm, pv = {}, {}  # parameter symbols for models (vectors as columns) and for values
        for par in self.problem.parameters:
            flat = p[self.param_slices[par.name]]
            if len(par.dims) == 1:
                pm[par.name], pv[par.name] = flat, flat.T
            elif len(par.dims) == 2:
                pm[par.name] = pv[par.name] = ca.reshape(flat, par.dims[1], par.dims[0]).T
            else:
                pm[par.name] = pv[par.name] = flat
        return _Symbols(xs, us, e_all, p, pm, pv)

    def _x_index(self, k: int, i: int) -> int | None:
        """Index in ``w`` of state ``i`` at stage ``k`` (None for ``x_0``, a parameter)."""
        return None if k == 0 else self.block * (k - 1) + self.nu + i

    def _u_index(self, k: int, i: int) -> int:
        """Index in ``w`` of input ``i`` at stage ``k``."""
        return self.block * k + i

    def _add_group(
        self,
        ca: Any,
        mx: Any,
        gi: int,
        c: Any,
        ks: list[int],
        r: int,
        slack: np.ndarray | None,
        sym: _Symbols,
        cost: Any,
        g_rows: _Rows,
        w_rows: _Rows,
        bounded: np.ndarray,
    ) -> Any:
        """Constraint group ``gi``: variable bounds or rows of ``g`` (and slacks); the new cost."""
        kk = len(ks)
        entries, var_idx = self._group_entries(
            ca, mx, c, ks, r, sym.xs, sym.us, sym.model, self._x_index, self._u_index
        )
        comps = list(range(r))
        pv, p = sym.values, sym.p
        lo = (
            None
            if c.lower is None
            else _broadcast(ca, evaluate_value(c.lower, pv), kk, r, c.name, "lower")
        )
        hi = (
            None
            if c.upper is None
            else _broadcast(ca, evaluate_value(c.upper, pv), kk, r, c.name, "upper")
        )
        const_lo = lo is None or not any(ca.depends_on(b, p) for b in lo)
        const_hi = hi is None or not any(ca.depends_on(b, p) for b in hi)
        grp = _GroupRows(c.name, ks, r)
        self.groups.append(grp)

        idx = np.array([-1 if j is None else j for j in var_idx], dtype=np.int64)
        if (
            isinstance(c, Box)
            and c.soft is None
            and const_lo
            and const_hi
            and (idx >= 0).all()
            and not bounded[idx].any()
        ):
            self._bound_variables(ca, grp, idx, lo, hi, bounded)
            return cost

        row_keys = [(k, ci) for k in ks for ci in comps]
        if c.soft is None and const_lo and const_hi:
            lows = [-np.inf] * len(entries) if lo is None else [_number(ca, b) for b in lo]
            ups = [np.inf] * len(entries) if hi is None else [_number(ca, b) for b in hi]
            sides: list[tuple[str, list, list, list]] = [("both", entries, lows, ups)]
        else:
            sides = []
            es = None if slack is None else [sym.e[int(j)] for j in slack]
            for side, bound in (("upper", hi), ("lower", lo)):
                if bound is not None:
                    sides.append((side, *_side_rows(ca, p, entries, bound, es, side)))
        for side, exprs, lows, ups in sides:
            grp.sides.append(np.arange(len(g_rows.lower), len(g_rows.lower) + len(exprs)))
            g_rows.parts.append(ca.vertcat(*exprs))
            g_rows.lower += lows
            g_rows.upper += ups
            g_rows.key += [("g", gi, side, ci) for _, ci in row_keys]
            g_rows.stage += [k for k, _ in row_keys]
        if slack is not None:
            e = ca.vertcat(*[sym.e[int(j)] for j in slack])
            soft: Any = c.soft  # a Soft wherever slacks exist
            cost = cost + soft.l1 * ca.sum1(e) + 0.5 * soft.l2 * ca.sumsqr(e)
            grp.slack = self.n_main + slack
            self.lbx[grp.slack] = 0.0
            w_rows.key += [("e", gi, ci) for _, ci in row_keys]
            w_rows.stage += [k for k, _ in row_keys]
        return cost

    def _bound_variables(
        self, ca: Any, grp: _GroupRows, idx: np.ndarray, lo, hi, bounded: np.ndarray
    ) -> None:
        """A hard box with constant bounds on decision variables, as ``lbx``/``ubx``."""
        lov = np.full(len(idx), -np.inf) if lo is None else np.array([_number(ca, b) for b in lo])
        hiv = np.full(len(idx), np.inf) if hi is None else np.array([_number(ca, b) for b in hi])
        self.lbx[idx], self.ubx[idx] = lov, hiv
        bounded[idx] = True
        grp.x_idx = idx

    def _compile_functions(self, ca: Any, w: Any, p: Any, cost: Any, g: Any) -> None:
        """The derivative functions the solver and the backward pass evaluate (dense, numpy)."""
        lam = ca.SX.sym("lam_g", self.ng)
        lag = cost + ca.dot(lam, g)
        hess, grad = ca.hessian(lag, w)
        dense = ca.densify
        self.derivatives = _NumpyFunction(
            ca.Function(
                "nlp_kkt",
                [w, p, lam],
                [
                    dense(hess),
                    dense(ca.jacobian(g, w)),
                    dense(ca.jacobian(grad, p)),
                    dense(ca.jacobian(g, p)),
                    dense(grad),
                    dense(g),
                ],
            )
        )
        self.first_order = _NumpyFunction(
            ca.Function(
                "nlp_first_order",
                [w, p],
                [dense(ca.gradient(cost, w)), dense(ca.jacobian(g, w)), dense(g)],
            )
        )
        self.evaluate = _NumpyFunction(ca.Function("nlp_fg", [w, p], [dense(cost), dense(g)]))

    # -------------------------------------------------------------- packing helpers
    def _lsq_cost(self, ca: Any, xs: list, us: list, p: Any, pv: dict) -> Any:
        """The least-squares terms' cost on the stage symbols (the QP layer's objective)."""
        problem = self.problem
        dyn, n = problem.dynamics, problem.horizon
        cost: Any = 0
        for t in problem.cost:
            count = n if involves_inputs(t) else n + 1
            ks = stage_indices(t.stages, count, t.name)
            if t.rate and t.previous is None:
                ks = [k for k in ks if k > 0]
            if not ks:
                continue
            r = len(t.states) + len(t.inputs)
            res = []
            for k in ks:
                for s in t.states:
                    res.append(xs[k][dyn.states.index(s)])
                for j, s in enumerate(t.inputs):
                    i = dyn.inputs.index(s)
                    if not t.rate:
                        res.append(us[k][i])
                    elif k > 0:
                        res.append(us[k][i] - us[k - 1][i])
                    else:
                        assert t.previous is not None  # stage 0 of a rate term needs u_{-1}
                        res.append(us[0][i] - p[self.param_slices[t.previous]][j])
            wts = _broadcast(ca, evaluate_value(t.weight, pv), len(ks), r, t.name, "weight")
            refs = _broadcast(ca, evaluate_value(t.reference, pv), len(ks), r, t.name, "reference")
            for rj, wj, fj in zip(res, wts, refs, strict=True):
                cost = cost + wj * (rj - fj) ** 2
        return cost

    def _group_entries(
        self,
        ca: Any,
        mx: Any,
        c: Any,
        ks: list[int],
        r: int,
        xs: list,
        us: list,
        pm: dict,
        x_index: Any,
        u_index: Any,
    ) -> tuple[list, list[int | None]]:
        """The constrained quantity of group ``c`` at its stages ``ks`` (stage-major), and for a
        :class:`Box` the index in ``w`` of each entry (``None`` for ``x_0``)."""
        dyn, n = self.problem.dynamics, self.problem.horizon
        entries: list = []  # the constrained quantity, stage-major
        var_idx: list[int | None] = []
        for k in ks:
            if isinstance(c, Box):
                entries += [xs[k][dyn.states.index(s)] for s in c.states]
                entries += [us[k][dyn.inputs.index(s)] for s in c.inputs]
                var_idx += [x_index(k, dyn.states.index(s)) for s in c.states]
                var_idx += [u_index(k, dyn.inputs.index(s)) for s in c.inputs]
            elif isinstance(c, LinearRows):
                v: Any = 0
                if c.Cx is not None:
                    v = v + ca.mtimes(ca.DM(c.Cx), xs[k])
                if c.Cu is not None:
                    v = v + ca.mtimes(ca.DM(c.Cu), us[k])
                entries += [v[i] for i in range(r)]
            elif isinstance(c, Nonlinear):
                uk = us[k] if c.uses_inputs else us[min(k, n - 1)]
                v = _symbolic(f"Nonlinear {c.name!r}: h", c.h, xs[k], uk, pm, mx)
                v = _as_sx(ca, v, c.name, "h(x, u, p)")
                if int(v.numel()) != r:
                    raise InvalidInputError(
                        f"constraint {c.name!r}: h returned {int(v.numel())} rows, declared "
                        f"rows={r}"
                    )
                v = ca.reshape(v, r, 1)
                entries += [v[i] for i in range(r)]
            else:  # pragma: no cover - MPCProblem only holds the three kinds
                raise TypeError(f"unknown constraint type {type(c).__name__}")
        return entries, var_idx

    @property
    def soft(self) -> bool:
        """Whether the problem has soft rows (slack variables)."""
        return self.n_slack > 0

    def pack(self, u: np.ndarray, x: np.ndarray, e: np.ndarray | None = None) -> np.ndarray:
        """``w`` from inputs ``u`` (N, nu), states ``x`` (N+1, nx) (``x[0]`` dropped), slacks."""
        blocks = np.concatenate(
            (
                np.asarray(u, dtype=np.float64).reshape(self.n, self.nu),
                np.asarray(x, dtype=np.float64)[1:].reshape(self.n, self.nx),
            ),
            axis=1,
        )
        w = blocks.reshape(-1)
        if self.n_slack:
            w = np.concatenate((w, np.zeros(self.n_slack) if e is None else e))
        return w

    def unpack(self, w: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inputs (N, nu) and states (N+1, nx) of ``w`` (``x0`` prepended)."""
        blocks = w[: self.n_main].reshape(self.n, self.block)
        return (
            blocks[:, : self.nu].copy(),
            np.concatenate((np.asarray(x0).reshape(1, self.nx), blocks[:, self.nu :]), axis=0),
        )

    def shift(self, w: np.ndarray, lam_g: np.ndarray, lam_x: np.ndarray):
        """The guess one stage later: each entry takes the value of the same quantity at the
        next stage (the last stage keeps its own)."""
        return w[self.shift_w], lam_g[self.shift_g], lam_x[self.shift_w]


def _number(ca: Any, b) -> float:
    """A constant SX as a float."""
    return float(ca.evalf(b))


def _side_rows(
    ca: Any, p, entries: list, bound: list, slacks: list | None, side: str
) -> tuple[list, list, list]:
    """One side of a group: ``c - e - b <= 0`` (upper) or ``c + e - b >= 0`` (lower).

    A parametric bound ``b(p)`` goes into the expression (bound 0), a constant one stays in
    ``lbg``/``ubg``. Returns ``(expressions, lbg, ubg)``.
    """
    upper = side == "upper"
    exprs, lows, ups = [], [], []
    for j, (cj, bj) in enumerate(zip(entries, bound, strict=True)):
        ej = cj if slacks is None else (cj - slacks[j] if upper else cj + slacks[j])
        if ca.depends_on(bj, p):
            ej, bval = ej - bj, 0.0
        else:
            bval = _number(ca, bj)
        exprs.append(ej)
        lows.append(-np.inf if upper else bval)
        ups.append(bval if upper else np.inf)
    return exprs, lows, ups


def _shift_table(keys: list[tuple], stages: list[int]) -> np.ndarray:
    """Index of the same quantity (key) one stage later, or the entry itself if none."""
    where = {(key, k): j for j, (key, k) in enumerate(zip(keys, stages, strict=True))}
    return np.array(
        [where.get((key, k + 1), j) for j, (key, k) in enumerate(zip(keys, stages, strict=True))],
        dtype=np.int64,
    )


__all__ = [
    "NLPTranscription",
    "import_casadi",
]
