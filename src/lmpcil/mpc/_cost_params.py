"""The cost rows' weights and residuals from the parameters in one autograd node.

The condensing's compiled cost kernel (:class:`~lmpcil.mpc.condense._CostKernel`) takes the
weights and residuals of the cost rows: ``ws``, ``rs = zf[idx] - ref_s`` (state rows), ``wu``,
``ru = -ref_u`` (input rows, less the previous input of a rate row). Built with torch from the
parameters, each term's weight and reference is broadcast to its rows (an expand and two
reshapes), the terms are concatenated and the rows gathered: some twenty recorded operations
per call, each paid again in the backward. Where every weight, reference and previous input
is a number, a constant array or a parameter name, each row's value is one entry of the
parameters or a constant, known when the layer is built: :class:`CostGather` holds that map,
and :class:`_CostParams` applies it in NumPy with a closed-form backward (the gradients summed
back into the parameters' entries by one product with a 0/1 matrix).

A weight or reference declared as a function (a network's output, a learned map) keeps the
torch path, as do tensors on another device or dtype, :mod:`torch.func` transforms and
``with fast_paths(False)``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from .ops import numpy_forward


def _entries(value, dims_of, k: int, r: int, broadcasts):
    """``(names, src, base)`` of a declared value over its ``k * r`` rows: the parameter it
    reads (or none), each row's entry of that parameter (-1: none), and the constant rows; or
    None where the value is a function or does not broadcast (the torch path raises then)."""
    if isinstance(value, str):
        dims = tuple(dims_of(value))
        if len(dims) > 2 or not broadcasts(dims, (k, r)):
            return None
        size = int(np.prod(dims)) if dims else 1
        idx = np.arange(size).reshape((1,) * (2 - len(dims)) + dims)
        return value, np.broadcast_to(idx, (k, r)).reshape(-1).copy(), np.zeros(k * r)
    if value is None or callable(value) or isinstance(value, torch.Tensor):
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None  # the torch path says what is wrong with it
    if arr.ndim > 2 or not broadcasts(arr.shape, (k, r)):
        return None
    return None, np.full(k * r, -1, dtype=np.int64), np.broadcast_to(arr, (k, r)).reshape(-1)


def broadcasts(shape: tuple[int, ...], target: tuple[int, ...]) -> bool:
    """Whether ``shape`` broadcasts to ``target`` (plain Python: ``torch.broadcast_shapes`` costs
    tens of microseconds per call, and the condensing runs this for every value of every
    call)."""
    if len(shape) > len(target):
        return False
    return all(a in (1, b) for a, b in zip(reversed(shape), reversed(target), strict=False))


class CostGather:
    """The map from the parameters to the cost rows' weights, references and previous inputs
    of a compiled problem (:func:`build`), for :func:`cost_rows`.

    ``names``: the parameters it reads, in order; ``offsets``: where each starts in their
    flattened concatenation (``width`` entries per element); for each of ``w``, ``ref`` and
    ``prev`` (one entry per cost row, in the order of ``cp.costs``' rows): ``src`` (the entry
    of the concatenation, -1 for a constant) and ``base`` (the constants); ``scatter``: the
    ``(3 R, width)`` 0/1 matrix that sums a gradient of the rows back into the entries;
    ``zf_scatter``: the ``(R_s, n_x)`` one that sums the state residuals' into ``zf``."""

    def __init__(self, cp, names, sizes, tables):
        self.names = tuple(names)
        self.offsets = np.cumsum([0, *sizes])
        self.width = int(self.offsets[-1])
        (self.w_src, self.w_base), (self.ref_src, self.ref_base) = tables[:2]
        self.prev_src, self.prev_base = tables[2]
        self.spos = cp.cost_state_pos.numpy()
        self.ipos = cp.cost_input_pos.numpy()
        self.cidx = cp.cost_state_idx.numpy()
        self.has_rate = cp.has_rate
        rows = len(self.w_src)
        self.scatter = np.zeros((3 * rows, self.width))
        for block, src in enumerate((self.w_src, self.ref_src, self.prev_src)):
            used = np.nonzero(src >= 0)[0]
            self.scatter[block * rows + used, src[used]] = 1.0
        self.zf_scatter = np.zeros((len(self.cidx), cp.n_x))
        self.zf_scatter[np.arange(len(self.cidx)), self.cidx] = 1.0


def build(cp) -> CostGather | None:
    """The :class:`CostGather` of a compiled problem, or None where a weight or reference is
    a function (or a value the torch path must judge)."""
    declared = {par.name: par for par in cp.problem.parameters}
    names: list[str] = []
    sizes: list[int] = []
    parts: dict[str, list] = {"w": [], "ref": [], "prev": []}

    def add(kind: str, got, k: int, r: int) -> None:
        name, src, base = got
        if name is not None:
            if name not in names:
                names.append(name)
                sizes.append(declared[name].size)
            off = sum(sizes[: names.index(name)])
            src = np.where(src >= 0, src + off, -1)
        parts[kind].append((src, base))

    for term in cp.costs:
        k, r = len(term.ks), term.rows
        for kind, value in (("w", term.term.weight), ("ref", term.term.reference)):
            got = _entries(value, lambda n: declared[n].dims, k, r, broadcasts)
            if got is None:
                return None
            add(kind, got, k, r)
        prev: tuple = (None, np.full(k * r, -1, dtype=np.int64), np.zeros(k * r))
        previous = term.term.previous
        if cp.has_rate and term.prev_idx is not None and previous is not None and 0 in term.ks:
            if not isinstance(previous, str) or tuple(declared[previous].dims) != (r,):
                return None
            j = term.ks.index(0)  # u_{-1} enters the row of stage 0
            src = np.full((k, r), -1, dtype=np.int64)
            src[j] = np.arange(r)
            prev = (previous, src.reshape(-1), np.zeros(k * r))
        add("prev", prev, k, r)
    tables = [
        (np.concatenate([s for s, _ in parts[kind]]), np.concatenate([b for _, b in parts[kind]]))
        for kind in ("w", "ref", "prev")
    ]
    return CostGather(cp, names, sizes, tables)


def _rows(src: np.ndarray, base: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """``(B, R)``: each row's entry of ``flat`` where ``src >= 0``, else its constant."""
    out = np.broadcast_to(base, (flat.shape[0], base.shape[0])).copy()
    used = src >= 0
    if used.any():
        out[:, used] = flat[:, src[used]]
    return out


class _CostParams(torch.autograd.Function):
    """``(ws, rs, wu, ru, w, ref)`` of :func:`cost_rows` (``w``, ``ref``: every row's weight
    and reference, for the checks; not differentiable), with the closed-form backward."""

    @staticmethod
    def forward(ctx, zf, plan, *values):
        batch = zf.shape[0]
        flat = np.empty((batch, plan.width))
        for v, a, b in zip(values, plan.offsets[:-1], plan.offsets[1:], strict=True):
            flat[:, a:b] = v.detach().numpy().reshape(batch, -1)
        w = _rows(plan.w_src, plan.w_base, flat)
        ref = _rows(plan.ref_src, plan.ref_base, flat)
        spos, ipos = plan.spos, plan.ipos
        ws, wu = np.ascontiguousarray(w[:, spos]), np.ascontiguousarray(w[:, ipos])
        rs = zf.detach().numpy()[:, plan.cidx] - ref[:, spos]
        ru = -ref[:, ipos]
        if plan.has_rate:
            ru = ru - _rows(plan.prev_src, plan.prev_base, flat)[:, ipos]
        ctx.plan, ctx.batch, ctx.shapes = plan, batch, [v.shape for v in values]
        out = [torch.from_numpy(np.ascontiguousarray(t)) for t in (ws, rs, wu, ru, w, ref)]
        if any(ctx.needs_input_grad[2:]):
            ctx.mark_non_differentiable(out[4], out[5])
        else:  # only zf takes a gradient, and rs alone depends on it (no weight's kernels)
            ctx.mark_non_differentiable(out[0], out[2], out[3], out[4], out[5])
        return tuple(out)

    @staticmethod
    @once_differentiable
    def backward(ctx, dws, drs, dwu, dru, _dw, _dref):
        plan, batch = ctx.plan, ctx.batch
        rows = len(plan.w_src)
        d = np.zeros((batch, 3 * rows))
        spos, ipos = plan.spos, plan.ipos
        if dws is not None:
            d[:, spos] = dws.numpy()
        if dwu is not None:
            d[:, ipos] = dwu.numpy()
        if drs is not None:
            d[:, rows + spos] = -drs.numpy()
        if dru is not None:
            d[:, rows + ipos] = -dru.numpy()
            if plan.has_rate:
                d[:, 2 * rows + ipos] = -dru.numpy()
        dflat = d @ plan.scatter
        dzf = None
        if ctx.needs_input_grad[0] and drs is not None:
            dzf = torch.from_numpy(drs.numpy() @ plan.zf_scatter)
        grads = []
        for i, (a, b) in enumerate(zip(plan.offsets[:-1], plan.offsets[1:], strict=True)):
            want = ctx.needs_input_grad[2 + i]
            part = np.ascontiguousarray(dflat[:, a:b]).reshape(ctx.shapes[i])
            grads.append(torch.from_numpy(part) if want else None)
        return (dzf, None, *grads)


def cost_rows(cp, plan: CostGather | None, p, zf: torch.Tensor):
    """``(ws, rs, wu, ru, w, ref)`` by :class:`_CostParams` where ``plan`` serves the call
    (every value read is a float64 CPU tensor, the fast paths on), else None (the torch
    path). ``w`` and ``ref`` are every row's weight and reference (no gradient)."""
    if plan is None:
        return None
    values = [p[n] for n in plan.names]
    if not numpy_forward(zf, *values) or any(v.shape[0] != zf.shape[0] for v in values):
        return None
    return _CostParams.apply(zf, plan, *values)


__all__ = ["CostGather", "broadcasts", "build", "cost_rows"]
