"""The warm closed-loop step without autograd, in NumPy and the compiled kernels.

Along a closed loop the layer is called once per step, for one vehicle (or a few), with the
previous step's answer as its warm start and nothing to differentiate. The general path of
:meth:`~lmpcil.mpc.layer.LinearizedMPC.solve` serves that call too, but its cost there is
its generality: torch tensors and autograd functions around each compiled kernel, a check
object per call, the solver's wrapper (about 1200 Python calls a step). :func:`warm_step` does
the same computation with the same functions and kernels on NumPy arrays:

1. the linearization point: the warm solution shifted by one stage;
2. the model's Jacobians (the compiled or native ones the general path uses);
3. in one compiled call (``_kernels_jit.warm_qp``, calling the general path's kernels): the
   state elimination (``eliminate``), the cost's ``H`` and ``g`` (``cost_hg``), the rows of
   the groups that gather states or inputs (the lane, a steering box, an input box: what a
   lane-keeping MPC declares), the first polish round from the shifted active set
   (``kkt_range_space``, ``round_checks``), the KKT error and the plan;
4. where that round does not certify every element, the further rounds
   (:func:`~lmpcil.mpc.polish.polish_numpy`), within ``warm_rounds`` rounds;
5. the result and its report, as the general path writes them.

It answers only where that is the whole computation, and otherwise returns None for the
general path to run from the start: a problem with soft rows, with nonlinear or general linear
rows, SQP iterations, a backward method other than ``kkt``, a call that needs a gradient,
tensors other than float64 on the CPU, no numba, a guess of another batch size; or, once
started, a non-finite linearization or warm start, a weight that is negative, a Hessian
whose positive definiteness its trace bound does not certify (the general path's Cholesky
check then decides), a shifted set the polish does not certify for every element (the
general path then calls the solver), or any error (the general path raises it, in its own
words). The answers are the general path's to round-off (tested along closed loops, step by
step: ``tests/mpc/test_warm_step.py``, ``tests/problems/test_warm_step_lane.py``).

The values the QP takes from the parameters alone (the cost's weights and references, the
rows' bounds), where they are declared as numbers, arrays, parameter names or functions marked
:func:`~lmpcil.mpc.problem.of_parameters`, are kept from one call to the next while the
parameters' values are the same (:func:`_constants`), as along a closed loop with fixed
parameters; a value declared as a plain function is evaluated at every call.
A model or a declared value that holds a tensor taking a gradient sends the call to the general
path.
"""

from __future__ import annotations

import numpy as np
import torch

from ._kernels import kernels
from .backends.base import RawSolution
from .condense import SAFE_CONDITION, _bounds, _cost_values
from .errors import LmpcilError
from .kkt import _optimality_error_numpy
from .linearize import dynamics_jacobians
from .ops import numpy_fast_path
from .polish import LSQ_CERTIFY_TOL, ActiveSetRule, polish_numpy
from .problem import is_parameter_function
from .qp import QPInfo

_KINDS = ("states", "inputs")


def _served_by_design(layer) -> bool:
    """Whether the layer's problem and configuration are ones :func:`warm_step` serves: the
    ``kkt`` backward, one linearization (RTI), the warm start and its active set used, hard
    rows only, each group gathering states or inputs, the PD bound available, numba."""
    cfg, cp = layer.layer_config, layer.compiled
    if kernels() is None:
        return False
    if cfg.diff != "kkt" or cfg.sqp_iters != 1 or not cfg.warm_start or not cfg.warm_active_set:
        return False
    if cp.n_slack or cp.m == 0 or not cp.inputs_span:
        return False
    return all(grp.kind in _KINDS and grp.soft is None for grp in cp.groups)


def _pure(layer) -> tuple[bool, list[bool]]:
    """Whether the cost's weights and references, and each group's bounds, are declared as
    numbers, arrays, parameter names or :func:`~lmpcil.mpc.problem.of_parameters` functions
    (not plain functions): those are kept between calls."""
    cp = layer.compiled
    pure = is_parameter_function
    cost = all(pure(t.term.weight) and pure(t.term.reference) for t in cp.costs)
    return cost, [pure(g.con.lower) and pure(g.con.upper) for g in cp.groups]


def eligible(layer, x0: torch.Tensor, p, warm) -> bool:
    """Whether :func:`warm_step` may serve this call (before any work)."""
    if warm is None or warm.x is None or warm.active is None:
        return False
    if not all(isinstance(t, torch.Tensor) for t in (warm.u, warm.x, *warm.active)):
        return False  # the general path says what it must be
    cfg = layer.layer_config  # the design's answer kept per configuration object
    kept = layer.__dict__.get("_warm_design")
    if kept is None or kept[0] is not cfg:
        kept = layer.__dict__["_warm_design"] = (cfg, _served_by_design(layer), *_pure(layer))
    if not kept[1]:
        return False
    cp = layer.compiled
    if torch.is_grad_enabled() and (x0.requires_grad or any(v.requires_grad for v in p.values())):
        return False
    batch, n, nx, nu = x0.shape[0], layer.horizon, layer.problem.nx, layer.problem.nu
    if tuple(warm.u.shape) != (batch, n, nu) or tuple(warm.x.shape) != (batch, n + 1, nx):
        return False
    if warm.active[0].shape[0] != batch or warm.active[0].shape[1] != cp.m:
        return False
    if warm.active[0].device.type != "cpu" or warm.active[1].device.type != "cpu":
        return False
    return numpy_fast_path(x0, warm.u, warm.x, *p.values())


def warm_step(layer, x0: torch.Tensor, p, warm):
    """The :class:`~lmpcil.mpc.results.MPCResult` of a warm, gradient-free RTI call, or None
    (see the module's text)."""
    if not eligible(layer, x0, p, warm):
        return None
    # no gradient is wanted here, but tensors may still carry requires_grad (under no_grad)
    x0, p = x0.detach(), {k: v.detach() for k, v in p.items()}
    try:
        return _step(layer, x0, p, warm)
    except LmpcilError:
        return None  # the general path raises it, in its own words


def _linearization(layer, x0: torch.Tensor, p, warm):
    """The shifted point and the model's step and Jacobians there: ``(xbar, ubar, x_next, A,
    B)`` (``xbar``, ``ubar`` tensors, the rest NumPy), or None where the warm start is not
    finite or a model holds learnable tensors (their finiteness is
    :func:`~lmpcil.mpc._kernels_jit.warm_qp`'s to check)."""
    cp = layer.compiled
    wu, wx = warm.u.detach().numpy(), warm.x.detach().numpy()
    if not (np.isfinite(wu).all() and np.isfinite(wx).all()):
        return None  # the general path names the entry
    ub = np.concatenate((wu[:, 1:], wu[:, -1:]), axis=1)
    xb = np.concatenate((x0.numpy()[:, None], wx[:, 2:]), axis=1)
    xbar, ubar = torch.from_numpy(xb), torch.from_numpy(ub)
    fast = cp.native.dynamics(xbar, ubar, p) if cp.native is not None else None
    got = fast if fast is not None else dynamics_jacobians(layer.problem.dynamics, xbar, ubar, p)
    if any(t.requires_grad for t in got):  # a model holding learnable tensors
        return None
    x_next, a, bm = (np.ascontiguousarray(t.numpy(), dtype=np.float64) for t in got)
    return xbar, ubar, x_next, a, bm


def _cost_part(cp, p, batch: int, like: torch.Tensor):
    """``(ws, wu, ref_s, ru)``: the cost's weights, the state rows' references and the input
    rows' constant residuals, as new NumPy arrays; None where a weight is negative or a value
    not finite, or a value takes a gradient (a declared value reading a learnable tensor)."""
    weights, refs, prevs = _cost_values(cp, p, batch, like)
    if any(t.requires_grad for t in (*weights, *refs, *prevs)):
        return None
    w = (torch.cat(weights, dim=1) if len(weights) > 1 else weights[0]).numpy()
    ref = (torch.cat(refs, dim=1) if len(refs) > 1 else refs[0]).numpy()
    if not (np.isfinite(w).all() and (w >= 0).all() and np.isfinite(ref).all()):
        return None
    spos, ipos = cp.cost_state_pos.numpy(), cp.cost_input_pos.numpy()
    ru = -ref[:, ipos]  # fancy indexing: copies, nothing shares the caller's memory
    if cp.has_rate:
        ru = ru - torch.cat(prevs, dim=1).numpy()[:, ipos]
    wu = np.ascontiguousarray(w[:, ipos])
    return np.ascontiguousarray(w[:, spos]), wu, np.ascontiguousarray(ref[:, spos]), ru


def _bound_part(grp, p, batch: int, like: torch.Tensor):
    """A group's ``(lower, upper)`` as new NumPy arrays (copies: a parameter's tensor may be
    changed in place later), or None where they take a gradient."""
    lo, hi = _bounds(grp.con, p, batch, len(grp.ks), grp.rows, like)
    if lo.requires_grad or hi.requires_grad:
        return None
    return np.array(lo.numpy(), copy=True, order="C"), np.array(hi.numpy(), copy=True, order="C")


def _constants(layer, p, batch: int):
    """What the call's QP takes from the parameters alone: the cost's part
    (:func:`_cost_part`) and each group's bounds, or None (see there).

    A declared number, parameter name or :func:`~lmpcil.mpc.problem.of_parameters` function
    depends on the parameters' values only: those parts are kept for the next call and reused
    while the values (compared entry by entry) and the batch size are the same, as along a
    closed loop with fixed parameters. A plain declared function is evaluated at every call (it
    may read more than the parameters)."""
    cp = layer.compiled
    cost_pure, pure = layer.__dict__["_warm_design"][2:]
    names = tuple((k, tuple(v.shape)) for k, v in p.items())
    flat = np.concatenate([v.numpy().ravel() for v in p.values()]) if p else np.zeros(0)
    kept = layer.__dict__.get("_warm_constants")
    like = torch.zeros(batch, 1, dtype=torch.float64)
    if kept is not None and kept[0] == (names, batch) and np.array_equal(kept[1], flat):
        cost, bounds = kept[2]
    else:
        cost = _cost_part(cp, p, batch, like) if cost_pure else None
        bounds = [
            _bound_part(g, p, batch, like) if q else None
            for g, q in zip(cp.groups, pure, strict=True)
        ]
        if (cost is None and cost_pure) or any(
            b is None for b, q in zip(bounds, pure, strict=True) if q
        ):
            return None
        layer.__dict__["_warm_constants"] = ((names, batch), flat.copy(), (cost, bounds))
    if cost is None:
        cost = _cost_part(cp, p, batch, like)
    fresh = [
        b if b is not None else _bound_part(g, p, batch, like)
        for g, b in zip(cp.groups, bounds, strict=True)
    ]
    if cost is None or any(b is None for b in fresh):
        return None
    return (*cost, fresh)


def _row_map(layer):
    """``(row_state, row_e)`` of :func:`~lmpcil.mpc._kernels_jit.warm_qp`: per row of the QP
    (the groups in order), the row of ``(z, G)`` flattened that a state group gathers (-1 for
    an input group's row), and an input group's constant row on the inputs (zeros
    elsewhere); kept per compiled problem."""
    cp = layer.compiled
    kept = layer.__dict__.get("_warm_rows")
    if kept is not None and kept[0] is cp:
        return kept[1]
    states, consts = [], []
    for grp in cp.groups:
        if grp.kind == "states":
            idx = grp.idx_t.numpy().astype(np.int64)
            states.append(idx)
            consts.append(np.zeros((idx.shape[0], cp.n_u)))
        else:
            e = grp.E.numpy()
            states.append(np.full(e.shape[0], -1, dtype=np.int64))
            consts.append(e)
    rows = (
        np.ascontiguousarray(np.concatenate(states)),
        np.ascontiguousarray(np.concatenate(consts)),
    )
    layer.__dict__["_warm_rows"] = (cp, rows)
    return rows


def _qp(layer, lin, consts, warm):
    """The QP from the model's step to the plan: :func:`~lmpcil.mpc._kernels_jit.warm_qp`
    (one compiled call), then, where its first polish round does not certify every element,
    the further rounds (:func:`~lmpcil.mpc.polish.polish_numpy` from the shifted set).
    ``(v, y, at_lower, at_upper, err, x, step)``, or None (the general path decides)."""
    cfg, cp = layer.layer_config, layer.compiled
    xbar, ubar, x_next, a, bm = lin
    ws, wu, ref_s, ru, bounds = consts
    row_state, row_e = _row_map(layer)
    lo_c = np.ascontiguousarray(np.concatenate([b[0] for b in bounds], axis=1))
    hi_c = np.ascontiguousarray(np.concatenate([b[1] for b in bounds], axis=1))
    rule = cfg.active_set
    xb, ub = xbar.numpy(), ubar.numpy()
    out = kernels().warm_qp(
        x_next, a, bm, cp.cost_state_idx.numpy(), cp.cost_width, ws, ref_s, cp.su_cols,
        cp.su_vals, wu, ru, row_state, row_e, lo_c, hi_c,
        np.ascontiguousarray(warm.active[0].numpy()),
        np.ascontiguousarray(warm.active[1].numpy()), cp.shift_perm.numpy(),
        np.array([SAFE_CONDITION, 2.0 * cp.su_sigma2]),
        np.array([rule.feas_tol, LSQ_CERTIFY_TOL, rule.feas_tol]), ub, xb,
    )  # fmt: skip
    status, z, G, H, g, C, lower, upper, lo, up, v, y, err, x, step = out
    if status in (1, 3):  # the general path decides (its Cholesky factorization), or names
        return None  # the entry that is not finite
    if status == 2:  # the further rounds, as the polish runs them
        quick = ActiveSetRule(rule.dual_tol, rule.primal_tol, cfg.warm_rounds, rule.feas_tol)
        v, y, lo, up, ok = polish_numpy(H, g, C, lower, upper, lo, up, quick)
        if not ok.all() or not np.isfinite(v).all():
            return None  # the solver is needed: the general path calls it
        err = _optimality_error_numpy(v, y, H, g, C, lower, upper)
        x, step = kernels().warm_plan(z, G, np.ascontiguousarray(v), xb, ub)
    return v, y, lo, up, err, x, step


def _step(layer, x0: torch.Tensor, p, warm):
    batch, n, nu = x0.shape[0], layer.horizon, layer.problem.nu
    lin = _linearization(layer, x0, p, warm)
    if lin is None:
        return None
    consts = _constants(layer, p, batch)
    if consts is None:
        return None
    got = _qp(layer, lin, consts, warm)
    if got is None:
        return None
    v, _, at_lo, at_up, err, x, step = got
    xbar, ubar = lin[:2]
    u = v.reshape(batch, n, nu)
    status = ["solved"] * batch
    iters = torch.zeros(batch, dtype=torch.long)
    qinfo = QPInfo(
        status,
        iters,
        torch.from_numpy(at_lo),
        torch.from_numpy(at_up),
        torch.ones(batch, dtype=torch.bool),
        torch.from_numpy(err),
        _raw(status, iters, batch),
        ["warm_active_set"] * batch,
    )
    ones = torch.ones(batch, dtype=torch.long)
    return layer._result(
        qinfo, torch.from_numpy(u), torch.from_numpy(x), torch.from_numpy(v), ones,
        torch.from_numpy(step), (xbar, ubar),
    )  # fmt: skip


def _raw(status, iters, batch: int):
    certs = [np.zeros(0, dtype=int) for _ in range(batch)]
    return RawSolution(np.zeros((0,)), np.zeros((0,)), status, iters.numpy(), certs)


__all__ = ["eligible", "warm_step"]
