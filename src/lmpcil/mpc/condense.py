"""Condensing: a declared problem, linearized, as a dense QP in the inputs (and slacks).

With the dynamics linearized along ``(xbar, ubar)``, the states are an affine map of the
stacked inputs ``U = (u_0, .., u_{N-1})``: ``x_k = z_k + G_k U`` (:func:`eliminate_states`).
Every cost row and constraint row is then affine in ``U``. All trajectory variables
``w = (x_0, .., x_N, U)`` are written ``w = Zw + Mw U``. A row that selects one state (a
:class:`~lmpcil.mpc.problem.Box` row, a cost term's row) is one gather from ``(z, G)``; rows on
inputs (input and input-rate cost rows, input boxes) are constant matrices on ``U``; general
linear rows are one constant matrix product with ``Mw``, nonlinear rows one batched product with
their Jacobians. The index tables are built once per problem (:class:`CompiledProblem`), so a
call is a few batched tensor operations whatever the number of terms.

The QP handed to :mod:`lmpcil.mpc.qp` is ``min 1/2 v'Hv + g'v  s.t.  l <= C v <= u`` with
``v = (U, e)``, ``e`` the slacks of the soft groups (``e >= 0``, cost ``l1 e + l2/2 e^2``):
a soft row ``lo <= c'U <= hi`` becomes ``c'U - e <= hi`` and ``c'U + e >= lo``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from ._cost_params import broadcasts as _broadcasts
from ._cost_params import build as build_cost_gather
from ._cost_params import cost_rows
from ._kernels import kernels
from .checks import LinearizationCheck, check_parametric_bounds
from .errors import InvalidInputError
from .linearize import constraint_jacobians, dynamics_jacobians
from .ops import numpy_fast_path
from .problem import (
    LSQ,
    Box,
    LinearRows,
    MPCProblem,
    Nonlinear,
    evaluate_value,
    involves_inputs,
    stage_indices,
)
from .validate import DTYPE


@dataclass
class CondensedQP:
    """The condensed QP and the affine state prediction ``x = z + G U``.

    ``H`` (B, nv, nv), ``g`` (B, nv), ``C`` (B, m, nv), ``lower``/``upper`` (B, m), ``z``
    (B, N+1, nx), ``G`` (B, N+1, nx, N nu); ``row_names`` (m,).
    """

    H: torch.Tensor
    g: torch.Tensor
    C: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    z: torch.Tensor
    G: torch.Tensor
    row_names: list[str]
    x_next: torch.Tensor | None = None  # F(xbar_k, ubar_k), (B, N, nx)
    #: False for a soft problem's hard twin (``condense(..., slacks=False)``): the columns
    #: are ``U`` only and the rows the groups' (``CompiledProblem.m_groups``), every soft row
    #: held hard; :func:`add_slacks` gives the soft QP. ``row_names`` are the soft QP's.
    slacks: bool = True
    #: ``H``'s dependence on the cost weights in factored form (:class:`CostHessian`), where
    #: the compiled cost kernel built it: the KKT backward takes the weights' gradient from it
    #: directly (``kkt_solve(hess=...)``) instead of through a dense ``dH``; None elsewhere.
    hess: Any = None


@dataclass
class _Cost:
    term: LSQ
    ks: list[int]
    idx: np.ndarray  # (K*r,) rows of w = (X, U)
    prev_idx: np.ndarray | None  # rate terms: index of u_{k-1} (-1 at k = 0)
    rows: int


@dataclass
class _Group:
    con: Any  # the declared Box, LinearRows or Nonlinear
    kind: str  # "gather", "linear", "nonlinear"
    ks: list[int]
    rows: int
    idx: np.ndarray | None = None  # gather: (K*r,)
    S: torch.Tensor | None = None  # linear: (K*r, nw) constant
    E: torch.Tensor | None = None  # gather on inputs only: (K*r, N nu) constant selection
    idx_t: torch.Tensor | None = None  # gather on states only: rows of (z, G) flattened
    soft: Any = None  # a Soft, or None for hard rows
    names: list[str] = field(default_factory=list)
    ks_array: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class CompiledProblem:
    """Index tables of a :class:`~lmpcil.mpc.problem.MPCProblem` (built once)."""

    def __init__(self, problem: MPCProblem):
        dyn = problem.dynamics
        self.problem = problem
        n, nx, nu = problem.horizon, dyn.nx, dyn.nu
        self.n, self.nx, self.nu = n, nx, nu
        self.n_u = n * nu
        self.n_x = (n + 1) * nx
        self.nw = self.n_x + self.n_u
        self._compile_costs()
        self._compile_groups()
        self._lay_out_rows()
        self._eye_u = torch.eye(self.n_u, dtype=DTYPE)
        self.device = torch.device("cpu")
        #: CasADi-evaluated Jacobians of the model and rows (:mod:`lmpcil.mpc.native`), set by
        #: the layer (``LayerConfig(jacobians=...)``); None: :mod:`torch.func` only.
        self.native: Any = None

    def _xi(self, k: int, name: str) -> int:
        """Index in ``w = (X, U)`` of state ``name`` at stage ``k``."""
        return k * self.nx + self.problem.dynamics.states.index(name)

    def _ui(self, k: int, name: str) -> int:
        """Index in ``w = (X, U)`` of input ``name`` at stage ``k``."""
        return self.n_x + k * self.nu + self.problem.dynamics.inputs.index(name)

    def _compile_costs(self) -> None:
        """The cost terms' rows of ``w``, split into state rows and the constant input map."""
        problem, n, xi, ui = self.problem, self.n, self._xi, self._ui
        self.costs: list[_Cost] = []
        for t in problem.cost:
            count = n if involves_inputs(t) else n + 1
            ks = stage_indices(t.stages, count, t.name)
            if t.rate and t.previous is None:
                ks = [k for k in ks if k > 0]
            idx = [
                j for k in ks for j in ([xi(k, s) for s in t.states] + [ui(k, s) for s in t.inputs])
            ]
            prev = None
            if t.rate:
                prev = np.array(
                    [ui(k - 1, s) if k > 0 else -1 for k in ks for s in t.inputs], dtype=np.int64
                )
            self.costs.append(
                _Cost(t, ks, np.array(idx, dtype=np.int64), prev, len(t.states) + len(t.inputs))
            )
        # Cost rows: state rows are gathers from (z, G); input rows (and input-rate rows) are a
        # constant matrix Su on U, so they need no per-call gather.
        all_idx = np.concatenate([c.idx for c in self.costs])
        prev = np.concatenate(
            [
                c.prev_idx if c.prev_idx is not None else np.full(len(c.idx), -1, dtype=np.int64)
                for c in self.costs
            ]
        )
        is_state = all_idx < self.n_x
        self.cost_state_pos = torch.as_tensor(np.nonzero(is_state)[0])
        self.cost_input_pos = torch.as_tensor(np.nonzero(~is_state)[0])
        self.cost_state_idx = torch.as_tensor(all_idx[is_state])
        su = np.zeros((int((~is_state).sum()), self.n_u))
        for row, (j, q) in enumerate(zip(all_idx[~is_state], prev[~is_state], strict=True)):
            su[row, j - self.n_x] += 1.0
            if q >= 0:
                su[row, q - self.n_x] -= 1.0
        self.cost_su = torch.as_tensor(su, dtype=DTYPE)
        self.cost_su_t = self.cost_su.T.contiguous()
        # the compiled cost kernel's tables (_CostKernel): a state row at stage k depends on
        # u_0 .. u_{k-1} only; Su by its nonzeros (-1: none)
        self.cost_width = (all_idx[is_state] // self.nx * self.nu).astype(np.int64)
        kmax = max(1, int((su != 0).sum(-1).max(initial=0)))
        self.su_cols = np.full((su.shape[0], kmax), -1, dtype=np.int64)
        self.su_vals = np.zeros((su.shape[0], kmax))
        for row in range(su.shape[0]):
            nz = np.nonzero(su[row])[0]
            self.su_cols[row, : len(nz)], self.su_vals[row, : len(nz)] = nz, su[row, nz]
        self.has_rate = any(c.prev_idx is not None for c in self.costs)
        self.n_cost_state = int(is_state.sum())
        self.n_cost_input = int((~is_state).sum())
        #: the input rows alone span every input direction (``Su`` of full column rank), and
        #: the square of ``Su``'s smallest singular value: ``lambda_min(H) >= 2 min(wu) *
        #: su_sigma2`` (:func:`_check_positive_definite`)
        sigma = np.linalg.svd(su, compute_uv=False) if su.size else np.zeros(0)
        self.inputs_span = len(sigma) == self.n_u and bool(sigma.min() > 1e-12 * sigma.max())
        self.su_sigma2 = float(sigma.min()) ** 2 if self.inputs_span else 0.0

    def _compile_groups(self) -> None:
        """Each constraint group's kind (a gather, a linear map, nonlinear), tables and names."""
        problem, n, nx, nu, xi, ui = self.problem, self.n, self.nx, self.nu, self._xi, self._ui
        self.groups: list[_Group] = []
        for c in problem.constraints:
            count = n if involves_inputs(c) else n + 1
            ks = stage_indices(c.stages, count, c.name)
            comps: list[str]
            if isinstance(c, Box):
                idx = [
                    j
                    for k in ks
                    for j in ([xi(k, s) for s in c.states] + [ui(k, s) for s in c.inputs])
                ]
                arr = np.array(idx, dtype=np.int64)
                grp = _Group(c, "gather", ks, c.rows, idx=arr)
                if (arr < self.n_x).all():
                    grp.kind, grp.idx_t = "states", torch.as_tensor(arr)
                elif (arr >= self.n_x).all():
                    sel = np.zeros((len(arr), self.n_u))
                    sel[np.arange(len(arr)), arr - self.n_x] = 1.0
                    grp.kind, grp.E = "inputs", torch.as_tensor(sel, dtype=DTYPE)
                comps = [*c.states, *c.inputs]
            elif isinstance(c, LinearRows):
                r = c.rows
                S = np.zeros((len(ks) * r, self.nw))
                for j, k in enumerate(ks):
                    if c.Cx is not None:
                        S[j * r : (j + 1) * r, k * nx : (k + 1) * nx] = c.Cx
                    if c.Cu is not None:
                        S[j * r : (j + 1) * r, self.n_x + k * nu : self.n_x + (k + 1) * nu] = c.Cu
                grp = _Group(c, "linear", ks, r, S=torch.as_tensor(S, dtype=DTYPE))
                comps = [str(i) for i in range(r)]
            elif isinstance(c, Nonlinear):
                grp = _Group(c, "nonlinear", ks, c.rows, ks_array=np.asarray(ks, dtype=np.int64))
                comps = [str(i) for i in range(c.rows)]
            else:  # pragma: no cover - MPCProblem only holds the three kinds
                raise TypeError(f"unknown constraint type {type(c).__name__}")
            grp.soft = c.soft
            if grp.rows == 1:
                grp.names = [f"[k={k}]" for k in ks]
            else:
                grp.names = [f"[k={k},{comp}]" for k in ks for comp in comps]
            self.groups.append(grp)

    def _lay_out_rows(self) -> None:
        """The QP's rows and columns: names, slices per group, the slacks' constant tables."""
        # Rows of the QP: each hard group's rows; a soft group's upper rows then lower rows;
        # then e >= 0 for every slack. Columns: U, then each soft group's slacks.
        self.row_names: list[str] = []
        self.row_slices: dict[str, tuple] = {}
        self.slack_slices: dict[str, slice] = {}
        start, col = 0, self.n_u
        signs: list[tuple[int, int, float]] = []  # (row, column, sign) of slack entries
        for grp in self.groups:
            name, size = grp.con.name, len(grp.names)
            if grp.soft is None:
                self.row_slices[name] = (slice(start, start + size),)
                self.row_names += [name + s for s in grp.names]
                start += size
            else:
                up, lo = slice(start, start + size), slice(start + size, start + 2 * size)
                self.row_slices[name] = (up, lo)
                self.row_names += [f"{name}_upper{s}" for s in grp.names]
                self.row_names += [f"{name}_lower{s}" for s in grp.names]
                for j in range(size):
                    signs.append((up.start + j, col + j, -1.0))
                    signs.append((lo.start + j, col + j, 1.0))
                self.slack_slices[name] = slice(col, col + size)
                start += 2 * size
                col += size
        self.n_slack = col - self.n_u
        self.shift_perm = torch.as_tensor(self._shift_permutation(), dtype=torch.long)
        self.nv = col
        self.m_groups = start
        self.m = start + self.n_slack
        for grp in self.groups:  # the e >= 0 rows, named after their group
            if grp.soft is not None:
                self.row_names += [f"{grp.con.name}_slack{s}" for s in grp.names]
        if self.n_slack:
            cs = np.zeros((self.m, self.n_slack))
            for row, column, sgn in signs:
                cs[row, column - self.n_u] = sgn
            cs[start:, :] = np.eye(self.n_slack)
            self.C_slack = torch.as_tensor(cs, dtype=DTYPE)
            l1 = np.concatenate(
                [np.full(len(g.names), g.soft.l1) for g in self.groups if g.soft is not None]
            )
            l2 = np.concatenate(
                [np.full(len(g.names), g.soft.l2) for g in self.groups if g.soft is not None]
            )
            self.slack_l1 = torch.as_tensor(l1, dtype=DTYPE)
            self.slack_l2 = torch.as_tensor(np.diag(l2), dtype=DTYPE)

    def _shift_permutation(self) -> np.ndarray:
        """Row ``i`` of the QP one stage later takes the value of row ``perm[i]`` now.

        Rows of stage ``k`` of a group take those of stage ``k + 1`` (the last stage keeps its
        own); used to shift the active set of a closed-loop step to the next one.
        """
        perm: list[int] = []
        start = 0
        blocks = []
        for grp in self.groups:
            blocks += [grp] * (1 if grp.soft is None else 2)
        blocks += [g for g in self.groups if g.soft is not None]  # the e >= 0 rows
        for grp in blocks:
            ks, r = grp.ks, grp.rows
            where = {k: j for j, k in enumerate(ks)}
            for j, k in enumerate(ks):
                src = where.get(k + 1, j)
                perm += [start + src * r + c for c in range(r)]
            start += len(ks) * r
        return np.asarray(perm, dtype=np.int64)

    def to(self, device) -> CompiledProblem:
        """Move the constant tables to ``device``."""
        for attr in (
            "cost_state_pos",
            "cost_input_pos",
            "cost_state_idx",
            "cost_su",
            "cost_su_t",
            "C_slack",
            "slack_l1",
            "slack_l2",
            "_eye_u",
            "shift_perm",
        ):
            if hasattr(self, attr):
                setattr(self, attr, getattr(self, attr).to(device))
        for grp in self.groups:
            for attr in ("S", "E", "idx_t"):
                if getattr(grp, attr) is not None:
                    setattr(grp, attr, getattr(grp, attr).to(device))
        self.device = torch.device(device)
        return self


# Below this batch size one block-triangular solve (few, larger operations) is faster than the
# forward recursion (2 N small batched products); above it the recursion wins by far, since the
# block system is O(N^2 nx^2) per element. Measured on the development machine (ms, N = 20 /
# 40): batch 1: 0.26 / 0.65 vs 0.86 / 1.6; batch 10: 1.0 / 3.3 vs 1.0 / 2.1; batch 128:
# 11 / 81 vs 2.4 / 6.2; batch 1024: 151 / 843 vs 12 / 79. Both are exact (equal to round-off).
RECURSION_MIN_BATCH = 8


def eliminate_states(x0, a, bm, c):
    """States as an affine map of the inputs: ``x_k = z_k + G_k U`` (k = 0..N).

    ``a`` (B, N, nx, nx), ``bm`` (B, N, nx, nu), ``c`` (B, N, nx) -> ``z`` (B, N+1, nx), ``G``
    (B, N+1, nx, N nu). Small batches use :func:`eliminate_states_block`, larger ones
    :func:`eliminate_states_recursive` (see :data:`RECURSION_MIN_BATCH`).

    When the linearization ``(a, bm, c)`` carries no gradient (the model's parameters are
    constants: the common case) but ``x0`` does, the recursion runs once without autograd
    with ``x0`` as ``nx`` extra input columns, ``z_k = z^c_k + Phi_k x0``, and only that last
    product is recorded: the backward pass then has one node instead of ``2 N``.
    """
    grad = torch.is_grad_enabled() and x0.requires_grad
    if grad and not (a.requires_grad or bm.requires_grad or c.requires_grad):
        with torch.no_grad():
            zc, phi, G = _eliminate_affine(a, bm, c)
        z = zc + (phi @ x0.reshape(x0.shape[0], 1, -1, 1)).squeeze(-1)
        return z, G
    if numpy_fast_path(x0, a, bm, c):
        zn, gn = eliminate_states_numpy(*(t.numpy() for t in (x0, a, bm, c)))
        return torch.from_numpy(zn), torch.from_numpy(gn)
    if a.shape[0] >= RECURSION_MIN_BATCH:
        return eliminate_states_recursive(x0, a, bm, c)
    return eliminate_states_block(x0, a, bm, c)


def eliminate_states_numpy(x0, a, bm, c, x0_columns: bool = False):
    """:func:`eliminate_states_recursive` in NumPy (no autograd; the same recursion), which
    multiplies only the nonzero columns of ``G_k`` (the inputs before stage ``k``): per stage
    one batched ``(nx, nx) x (nx, k nu)`` product into a preallocated ``G``. NumPy's per-call
    cost on these small arrays is a fraction of torch's. Where numba is installed the same
    recursion runs compiled (:mod:`lmpcil.mpc._kernels`)."""
    batch, n, nx, nu = a.shape[0], a.shape[1], a.shape[-1], bm.shape[-1]
    lead = nx if x0_columns else 0
    compiled = kernels()
    if compiled is not None:  # the same loop compiled (numba): 20x faster at batch 1
        return compiled.eliminate(
            *(np.ascontiguousarray(t, dtype=np.float64) for t in (x0, a, bm, c)), lead
        )
    z = np.empty((batch, n + 1, nx))
    z[:, 0] = x0
    G = np.zeros((batch, n + 1, nx, lead + n * nu))
    if x0_columns:
        G[:, 0, :, :nx] = np.eye(nx)
    for k in range(n):
        z[:, k + 1] = np.einsum("bij,bj->bi", a[:, k], z[:, k]) + c[:, k]
        width = lead + k * nu
        if width:
            np.matmul(a[:, k], G[:, k, :, :width], out=G[:, k + 1, :, :width])
        G[:, k + 1, :, width : width + nu] = bm[:, k]
    return z, G


def _eliminate_affine(a, bm, c):
    """``(z^c, Phi, G)`` with ``x_k = z^c_k + Phi_k x0 + G_k U``: the elimination of
    ``[x0 | U]`` together (``Phi_0 = I``, ``z^c_0 = 0``)."""
    batch, nx = a.shape[0], a.shape[-1]
    zero = torch.zeros(batch, nx, dtype=a.dtype, device=a.device)
    if numpy_fast_path(a, bm, c):
        zn, gn = eliminate_states_numpy(zero.numpy(), a.numpy(), bm.numpy(), c.numpy(), True)
        return torch.from_numpy(zn), torch.from_numpy(gn[..., :nx]), torch.from_numpy(gn[..., nx:])
    if batch >= RECURSION_MIN_BATCH:
        zc, gaug = eliminate_states_recursive(zero, a, bm, c, x0_columns=True)
    else:
        zc, gaug = eliminate_states_block(zero, a, bm, c, x0_columns=True)
    phi = gaug[..., :nx].clone()
    phi[:, 0] = torch.eye(nx, dtype=a.dtype, device=a.device)  # the block solve leaves G_0 = 0
    return zc, phi, gaug[..., nx:]


def eliminate_states_recursive(x0, a, bm, c, x0_columns: bool = False):
    """``z_{k+1} = A_k z_k + c_k``, ``G_{k+1} = A_k G_k + [0 .. B_k .. 0]``: 2 N batched products
    of ``(nx, nx)`` by ``(nx, k nu)`` blocks, no ``O(N^2 nx^2)`` tensor. ``x0_columns``: ``G``
    gets ``nx`` leading columns, the map of ``x0`` (``G_0 = [I | 0]``; used with ``x0 = 0`` by
    :func:`_eliminate_affine`)."""
    batch, n, nx, nu = a.shape[0], a.shape[1], a.shape[-1], bm.shape[-1]
    zs = [x0]
    for k in range(n):
        zs.append(torch.baddbmm(c[:, k].unsqueeze(-1), a[:, k], zs[-1].unsqueeze(-1)).squeeze(-1))
    lead = nx if x0_columns else 0
    g0 = x0.new_zeros(batch, nx, lead + n * nu)
    if x0_columns:
        g0[..., :nx] = torch.eye(nx, dtype=x0.dtype, device=x0.device)
    gs = [g0]
    for k in range(n):
        gn = a[:, k] @ gs[-1]
        gn[..., lead + k * nu : lead + (k + 1) * nu] += bm[:, k]
        gs.append(gn)
    return torch.stack(zs, dim=1), torch.stack(gs, dim=1)


def eliminate_states_block(x0, a, bm, c, x0_columns: bool = False):
    """States as an affine map of the inputs by one block-triangular solve.

    The dynamics ``x_{k+1} - A_k x_k = B_k u_k + c_k`` stacked over k form one block
    lower-bidiagonal system with unit diagonal; a single batched triangular solve gives all
    ``G_k`` and ``z_k`` at once (instead of N small products in Python). Shapes: ``a``
    (B, N, nx, nx), ``bm`` (B, N, nx, nu), ``c`` (B, N, nx) -> ``z`` (B, N+1, nx), ``G``
    (B, N+1, nx, N nu). ``x0_columns``: ``G`` gets ``nx`` leading columns, the map of ``x0``
    (used with ``x0 = 0`` by :func:`_eliminate_affine`).
    """
    batch, n, nx, nu = a.shape[0], a.shape[1], a.shape[-1], bm.shape[-1]
    dt, dev = a.dtype, a.device
    k = torch.arange(n, device=dev)
    blocks = torch.zeros(batch, n, n, nx, nx, dtype=dt, device=dev)
    blocks[:, k[1:], k[:-1]] = -a[:, 1:]
    blocks[:, k, k] = torch.eye(nx, dtype=dt, device=dev)
    lhs = blocks.permute(0, 1, 3, 2, 4).reshape(batch, n * nx, n * nx)
    b_blocks = torch.zeros(batch, n, n, nx, nu, dtype=dt, device=dev)
    b_blocks[:, k, k] = bm
    rhs_u = b_blocks.permute(0, 1, 3, 2, 4).reshape(batch, n * nx, n * nu)
    if x0_columns:
        rhs_x = torch.zeros(batch, n * nx, nx, dtype=dt, device=dev)
        rhs_x[:, :nx] = a[:, 0]
        rhs_u = torch.cat((rhs_x, rhs_u), dim=-1)
    first = (a[:, 0] @ x0.unsqueeze(-1)).squeeze(-1)
    rhs_0 = torch.cat((c[:, :1] + first.unsqueeze(1), c[:, 1:]), dim=1).reshape(batch, n * nx, 1)
    sol = torch.linalg.solve_triangular(
        lhs, torch.cat((rhs_u, rhs_0), dim=-1), upper=False, unitriangular=True
    )
    cols = rhs_u.shape[-1]
    g_rest = sol[..., :cols].reshape(batch, n, nx, cols)
    G = torch.cat((torch.zeros(batch, 1, nx, cols, dtype=dt, device=dev), g_rest), dim=1)
    z = torch.cat((x0.unsqueeze(1), sol[..., cols].reshape(batch, n, nx)), dim=1)
    return z, G


def _weight_values(cp: CompiledProblem, p, b: int) -> str:
    out = []
    for term in cp.costs:
        wv = term.term.weight
        if isinstance(wv, str) and wv in p:
            out.append(f"{wv}={float(p[wv].detach().reshape(p[wv].shape[0], -1)[b, 0]):.4g}")
    return ", ".join(out)


def _raise_bad_weight(cp: CompiledProblem, weights, p) -> None:
    """Name the cost term, its weight parameter and the batch element of a negative weight."""
    for term, wt in zip(cp.costs, weights, strict=True):
        bad = ~(wt.detach() >= 0)
        if bool(bad.any()):
            b = int(torch.nonzero(bad.any(-1))[0])
            value = float(wt.detach()[b][bad[b]][0])
            src = term.term.weight
            what = f"parameter {src!r}" if isinstance(src, str) else "its weight"
            raise InvalidInputError(
                f"cost term {term.term.name!r}: weight {value:.4g} < 0 (or NaN) for batch "
                f"element {b} ({what}); cost weights must be >= 0 for a convex QP. A network "
                "output used as a weight needs a non-negative map such as softplus."
            )


def _raise_not_positive_definite(cp: CompiledProblem, H, p) -> None:
    """The condensed Hessian is singular: say which elements and with which weights."""
    info = torch.linalg.cholesky_ex(H.detach()).info
    bad = torch.nonzero(info).reshape(-1).tolist()
    raise InvalidInputError(
        f"the condensed QP's Hessian is not positive definite for batch element(s) {bad[:10]}"
        f"{' ...' if len(bad) > 10 else ''} (weights {_weight_values(cp, p, bad[0])}): the "
        "cost does not penalize every input direction, so the QP has no unique solution. "
        "Give the input (or input-rate) weights positive values."
    )


#: Below this bound on ``H``'s condition number (:func:`_check_positive_definite`) its
#: Cholesky factorization cannot fail in float64: the check is skipped.
SAFE_CONDITION = 1e8


def pd_by_bound(cp: CompiledProblem, trace, wu_min) -> bool:
    """Whether every element's ``H`` is certified positive definite by its bound (see
    :func:`_check_positive_definite`; ``cp.inputs_span`` must hold): ``trace(H)`` below
    :data:`SAFE_CONDITION` times ``2 min(wu) sigma_min(Su)^2``. Tensors or NumPy arrays."""
    return bool((trace < SAFE_CONDITION * (2.0 * cp.su_sigma2 * wu_min)).all())


def _check_positive_definite(cp: CompiledProblem, H, w, p) -> None:
    """Raise where the condensed Hessian is not positive definite (numerically: where its
    Cholesky factorization fails). ``H = 2 (M'WM + Su' Wu Su)`` with ``W >= 0`` (checked
    before): where the input rows span the inputs (``cp.inputs_span``), ``lambda_min(H) >= 2
    min(wu) sigma_min(Su)^2`` and ``lambda_max(H) <= trace(H)``; where that bounds the
    condition number below :data:`SAFE_CONDITION` for every element (the common case: an
    effort or rate weight on every input, a model of moderate gain) no factorization is
    needed. Elsewhere (a zero input weight, an input without a row, a wild linearization
    whose state rows swamp the input weights) a Cholesky factorization decides."""
    if cp.inputs_span:
        with torch.no_grad():
            trace = H.diagonal(dim1=-2, dim2=-1).sum(-1)
            if pd_by_bound(cp, trace, w[:, cp.cost_input_pos].amin(-1)):
                return
    if bool(torch.linalg.cholesky_ex(H.detach()).info.any()):
        _raise_not_positive_definite(cp, H, p)


def _bkr(
    value, batch: int, k: int, r: int, like: torch.Tensor, owner: str = "a value"
) -> torch.Tensor:
    """A declared value as ``(B, K*r)``.

    Numbers and constant arrays broadcast against ``(K, r)``; tensors (from parameters) have
    the batch leading: ``(B,)``, ``(B, r)``, ``(B, K, 1)``, ``(B, K, r)``.
    """
    if isinstance(value, (int, float)):
        return torch.full((batch, k * r), float(value), dtype=like.dtype, device=like.device)
    if not isinstance(value, torch.Tensor):  # a constant array: no batch dimension
        const = torch.as_tensor(value, dtype=like.dtype, device=like.device)
        try:
            return torch.broadcast_to(const, (k, r)).reshape(1, k * r).expand(batch, k * r)
        except RuntimeError as exc:
            raise InvalidInputError(
                f"{owner} of shape {tuple(const.shape)} does not broadcast "
                f"to (stages={k}, rows={r})"
            ) from exc
    value = value.to(dtype=like.dtype, device=like.device)
    if value.ndim == 0:
        return value.expand(batch, k * r)
    extra = value.ndim - 1
    shape = tuple(value.shape[1:])
    try:
        if extra > 2:
            raise RuntimeError
        if not _broadcasts(shape, (k, r)):
            raise RuntimeError
        view = value.reshape(value.shape[0], *([1] * (2 - extra)), *shape)
        return view.expand(batch, k, r).reshape(batch, k * r)
    except RuntimeError as exc:
        raise InvalidInputError(
            f"{owner}: a value of shape {shape} per batch element does not broadcast to "
            f"(stages={k}, rows={r}); give a scalar, ({r},), ({k}, 1) or ({k}, {r})"
        ) from exc


def _bounds(con, p, batch, k, r, like):
    lo = evaluate_value(con.lower, p)
    hi = evaluate_value(con.upper, p)
    lo = _bkr(-np.inf if lo is None else lo, batch, k, r, like, f"constraint {con.name!r}: lower")
    hi = _bkr(np.inf if hi is None else hi, batch, k, r, like, f"constraint {con.name!r}: upper")
    if (
        isinstance(con.lower, str)
        or callable(con.lower)
        or isinstance(con.upper, str)
        or callable(con.upper)
    ):  # constant bounds were checked when the layer was built
        check_parametric_bounds(con.name, lo, hi)
    return lo, hi


def condense(
    cp: CompiledProblem,
    x0: torch.Tensor,
    xbar: torch.Tensor,
    ubar: torch.Tensor,
    p,
    through_point: bool = False,
    elements=None,
    slacks: bool = True,
) -> CondensedQP:
    """Linearize along ``(xbar, ubar)`` and build the condensed QP (differentiable in x0, p).

    ``x0`` (B, nx); ``xbar`` (B, N, nx) and ``ubar`` (B, N, nu) are constants (detached) unless
    ``through_point``: then the QP is differentiable in the linearization point too (the
    Jacobians' own derivatives, i.e. second derivatives of the model and of the nonlinear rows,
    enter by autograd); ``p`` holds the parameter values ``(B, *shape)``.

    Raises :class:`~lmpcil.mpc.errors.NonFiniteLinearizationError` (a
    :class:`~lmpcil.mpc.errors.SolverError`) when a quantity of the linearization (the
    model's next state and Jacobians, a nonlinear row's value and Jacobians, a cost weight or
    reference) holds a NaN or an infinity, naming the item, the element and the stage
    (``elements``: the call's index of each batch element, when ``x0`` holds a subset).

    ``slacks=False`` builds a soft problem's hard twin instead (:attr:`CondensedQP.slacks`):
    no slack columns and no ``e >= 0`` rows; :func:`add_slacks` turns it into the soft QP.
    """
    problem = cp.problem
    batch = x0.shape[0]
    xb, ub = (xbar, ubar) if through_point else (xbar.detach(), ubar.detach())
    fast = cp.native.dynamics(xb, ub, p) if cp.native is not None else None
    x_next, a, bm = fast if fast is not None else dynamics_jacobians(problem.dynamics, xb, ub, p)
    finite = LinearizationCheck(problem.dynamics, elements)
    finite.dynamics(x_next, a, bm, xb, ub)
    c = x_next - (a @ xb.unsqueeze(-1)).squeeze(-1) - (bm @ ub.unsqueeze(-1)).squeeze(-1)
    z, G = eliminate_states(x0, a, bm, c)
    Gf = G.reshape(batch, cp.n_x, cp.n_u)
    zf = z.reshape(batch, cp.n_x)
    lin = _Linearization(xb, ub, x_next, z, G, Gf, zf, through_point)

    # ---- cost: residual rows r = M U + c - ref, H = 2 M'WM, g = 2 M'W(c - ref)
    w, H, g, hess = _cost(cp, lin, p, finite)

    # ---- constraints
    Cs, los, his = _constraint_rows(cp, lin, p, finite)
    finite.check()  # one comparison; the items are searched only when it fails
    _check_positive_definite(cp, H, w, p)
    C, lower, upper = _stack_rows(cp, Cs, los, his, zf)
    qp = CondensedQP(
        H, g, C, lower, upper, z, G, cp.row_names, x_next, slacks=not cp.n_slack, hess=hess
    )
    return add_slacks(cp, qp) if slacks and cp.n_slack else qp


def _cost(cp: CompiledProblem, lin: _Linearization, p, finite: LinearizationCheck):
    """``(w, H, g, hess)`` of the cost rows (``w``: every row's weight, checked ``>= 0``).

    The rows' weights and residuals come from the parameters by one autograd node
    (:func:`~lmpcil.mpc._cost_params.cost_rows`) where every weight and reference is a number,
    an array or a parameter name and the compiled kernel builds ``H`` and ``g``; else by
    torch (:func:`_cost_values`)."""
    batch, zf = lin.zf.shape[0], lin.zf
    rows = None
    if _compiled_cost(lin.Gf, zf):
        rows = cost_rows(cp, _cost_plan(cp), p, zf)
    if rows is None:
        weights, refs, prevs = _cost_values(cp, p, batch, zf)
        w = torch.cat(weights, dim=1) if len(weights) > 1 else weights[0]
        if not bool((w >= 0).all()):  # negative or NaN: the QP would not be convex
            _raise_bad_weight(cp, weights, p)
        ref = torch.cat(refs, dim=1) if len(refs) > 1 else refs[0]
        finite.cost(cp.costs, weights, refs, w, ref)
        return (w, *_cost_hessian_gradient(cp, lin, w, ref, prevs))
    ws, rs, wu, ru, w, ref = rows
    widths = np.cumsum([0] + [len(t.ks) * t.rows for t in cp.costs])
    weights = [w[:, a:b] for a, b in zip(widths[:-1], widths[1:], strict=True)]
    if not bool((w.numpy() >= 0).all()):  # negative or NaN: the QP would not be convex
        _raise_bad_weight(cp, weights, p)
    refs = [ref[:, a:b] for a, b in zip(widths[:-1], widths[1:], strict=True)]
    finite.cost(cp.costs, weights, refs, w, ref)
    return (w, *_kernel_cost(cp, lin.Gf, ws, rs, wu, ru))


def _cost_plan(cp: CompiledProblem):
    """The compiled problem's :class:`~lmpcil.mpc._cost_params.CostGather` (or None), built
    on first use."""
    plan = cp.__dict__.get("_cost_gather", False)
    if plan is False:
        plan = cp.__dict__["_cost_gather"] = build_cost_gather(cp)
    return plan


@dataclass
class _Linearization:
    """One call's linearization point and state prediction, as the row builders read them.

    ``xb``, ``ub``: the point (detached unless ``through_point``); ``x_next``: ``F(xb, ub)``;
    ``z`` (B, N+1, nx), ``G`` (B, N+1, nx, N nu): ``x = z + G U``; ``Gf``, ``zf``: the same
    flattened over the stages; ``mw``: ``(Mw, Zw)`` of ``w = Zw + Mw U``, built on first use.
    """

    xb: torch.Tensor
    ub: torch.Tensor
    x_next: torch.Tensor
    z: torch.Tensor
    G: torch.Tensor
    Gf: torch.Tensor
    zf: torch.Tensor
    through_point: bool
    mw: tuple[torch.Tensor, torch.Tensor] | None = None
    xext: torch.Tensor | None = None  # (xb, x_N): the states a state-only row is taken at

    def full_map(self, cp: CompiledProblem) -> tuple[torch.Tensor, torch.Tensor]:
        """``w = (X, U) = Zw + Mw U`` (built only for mixed or general linear rows)."""
        if self.mw is None:
            batch, n_u, z = self.zf.shape[0], cp.n_u, self.z
            eye = cp._eye_u.expand(batch, n_u, n_u)
            self.mw = (
                torch.cat((self.Gf, eye), dim=1),
                torch.cat(
                    (self.zf, torch.zeros(batch, n_u, dtype=z.dtype, device=z.device)), dim=1
                ),
            )
        return self.mw


def _cost_values(cp: CompiledProblem, p, batch: int, like: torch.Tensor):
    """Each cost term's weights, references and (rate terms) previous inputs, ``(B, K*r)``."""
    weights, refs, prevs = [], [], []
    for term in cp.costs:
        k, r = len(term.ks), term.rows
        weights.append(
            _bkr(
                evaluate_value(term.term.weight, p),
                batch,
                k,
                r,
                like,
                f"cost term {term.term.name!r}: weight",
            )
        )
        refs.append(
            _bkr(
                evaluate_value(term.term.reference, p),
                batch,
                k,
                r,
                like,
                f"cost term {term.term.name!r}: reference",
            )
        )
        if cp.has_rate:
            pv = torch.zeros(batch, k, r, dtype=like.dtype, device=like.device)
            if term.prev_idx is not None and term.term.previous is not None and 0 in term.ks:
                j = term.ks.index(0)  # u_{-1} enters the row of stage 0, wherever it is listed
                pv = torch.cat(
                    (
                        pv[:, :j],
                        p[term.term.previous].reshape(batch, 1, r).to(like.dtype),
                        pv[:, j + 1 :],
                    ),
                    dim=1,
                )
            prevs.append(pv.reshape(batch, k * r))
    return weights, refs, prevs


class _CostKernel(torch.autograd.Function):
    """``(H, g)`` of the cost rows by one compiled kernel per batch, and their closed-form
    vector-Jacobian product in the weights and residuals (``_kernels.cost_hg``,
    ``cost_hg_vjp``): for ``H = 2 sum_j w_j m_j m_j'``, ``g = 2 sum_j w_j r_j m_j``,
    ``dw_j = 2 (m_j' dH m_j + r_j m_j . dg)`` and ``dr_j = 2 w_j m_j . dg``. The rows ``m_j``
    (of the constant ``Gf`` and ``Su``) take no gradient: used only where ``Gf`` needs none.
    Differentiable once (its backward is NumPy): for higher derivatives (``create_graph``)
    run the layer inside ``with lmpcil.mpc.ops.fast_paths(False)``, the torch path."""

    @staticmethod
    def forward(ctx, ws, rs, wu, ru, Gf, cp):
        k = kernels()
        arrays = (
            Gf.detach().numpy(),
            cp.cost_state_idx.numpy(),
            cp.cost_width,
            ws.detach().numpy(),
            rs.detach().numpy(),
            cp.su_cols,
            cp.su_vals,
            wu.detach().numpy(),
            ru.detach().numpy(),
        )
        H, g = k.cost_hg(*arrays)
        ctx.arrays = arrays
        ctx.set_materialize_grads(False)  # an H without a gradient comes back as None
        H, g = torch.from_numpy(H), torch.from_numpy(g)
        if not (ctx.needs_input_grad[0] or ctx.needs_input_grad[2]):
            ctx.mark_non_differentiable(H)  # constant weights: H takes no gradient
        return H, g

    @staticmethod
    @once_differentiable
    def backward(ctx, dH, dg):
        batch, n = ctx.arrays[0].shape[0], ctx.arrays[0].shape[2]
        dgn = np.zeros((batch, n)) if dg is None else np.ascontiguousarray(dg.numpy())
        if dH is None:  # H's gradient went by its factors (CostHessian) or is not needed
            grads = kernels().cost_g_vjp(*ctx.arrays, dgn)
        else:
            grads = kernels().cost_hg_vjp(*ctx.arrays, np.ascontiguousarray(dH.numpy()), dgn)
        return (*(torch.from_numpy(t) for t in grads), None, None)


class CostHessian:
    """The cost's Hessian in factored form, ``H = 2 (M' diag(ws) M + Su' diag(wu) Su)`` (the
    rows ``M`` of the constant ``Gf``, ``Su`` constant), for the KKT backward.

    The QP's backward gives ``dH = lam v'`` (its adjoint and solution), and ``m' dH m =
    (m . lam)(m . v)``: the weights' gradient through ``H`` is one pass over each row
    (:meth:`vjp`, ``_kernels.cost_h_outer_vjp``) where a dense ``dH`` costs a pass over its
    square, and no ``(B, n, n)`` tensor is formed. :func:`~lmpcil.mpc.qp.kkt_solve` takes it
    as ``hess=``: it then returns no gradient for ``H`` and these weights' instead (``H``'s
    other uses, e.g. the cross-check backward methods, still differentiate ``H`` itself)."""

    def __init__(self, ws: torch.Tensor, wu: torch.Tensor, Gf: np.ndarray, cp: CompiledProblem):
        self.weights = (ws, wu)
        self.Gf, self.cp = Gf, cp

    def take(self, index: torch.Tensor) -> CostHessian:
        """The factors of the elements ``index``."""
        ws, wu = self.weights
        idx = index.cpu()
        return CostHessian(ws[idx], wu[idx], self.Gf[idx.numpy()], self.cp)

    def vjp(self, lam: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(dws, dwu)`` for ``dH = lam v'``; ``lam``, ``v``: ``(B, nv)`` (the columns past
        the inputs, slacks, have no cost row here)."""
        cp, n_u = self.cp, self.cp.n_u
        lam_u = np.ascontiguousarray(lam.detach().numpy()[:, :n_u])
        v_u = np.ascontiguousarray(v.detach().numpy()[:, :n_u])
        dws, dwu = kernels().cost_h_outer_vjp(
            self.Gf, cp.cost_state_idx.numpy(), cp.cost_width, cp.su_cols, cp.su_vals, lam_u, v_u
        )
        return torch.from_numpy(dws), torch.from_numpy(dwu)


def _kernel_cost(cp: CompiledProblem, Gf, ws, rs, wu, ru):
    """``(H, g, hess)`` of the cost rows by :class:`_CostKernel`; ``hess`` the factored
    Hessian (:class:`CostHessian`) where the weights take a gradient, else None."""
    hk, gk = _CostKernel.apply(ws, rs, wu, ru, Gf, cp)
    hess = None
    if torch.is_grad_enabled() and (ws.requires_grad or wu.requires_grad):
        hess = CostHessian(ws, wu, np.ascontiguousarray(Gf.detach().numpy()), cp)
    return hk, gk, hess


def _compiled_cost(Gf, *values) -> bool:
    """Whether :class:`_CostKernel` may build the cost: numba present, the fast paths on,
    every tensor a plain float64 CPU one, and ``Gf`` needing no gradient."""
    if kernels() is None or not numpy_fast_path(Gf):
        return False
    wrapped = getattr(torch._C._functorch, "is_functorch_wrapped_tensor", None)
    return all(
        v.dtype == torch.float64 and v.device.type == "cpu" and not (wrapped and wrapped(v))
        for v in values
    )


def _cost_hessian_gradient(cp: CompiledProblem, lin: _Linearization, w, ref, prevs):
    """``H = 2 M'WM`` and ``g = 2 M'W(c - ref)`` of the cost rows (state rows, then input
    rows), and ``H``'s :class:`CostHessian` where the compiled kernel built it with weights
    that take a gradient (else None)."""
    Gf, zf = lin.Gf, lin.zf
    if _compiled_cost(Gf, w, ref, zf, *prevs):
        ws = w[:, cp.cost_state_pos]
        rs = zf[:, cp.cost_state_idx] - ref[:, cp.cost_state_pos]
        wu = w[:, cp.cost_input_pos]
        ru = -ref[:, cp.cost_input_pos]
        if cp.has_rate:
            ru = ru - torch.cat(prevs, dim=1)[:, cp.cost_input_pos]
        return _kernel_cost(cp, Gf, ws, rs, wu, ru)
    H: Any = None
    g: Any = None
    if cp.n_cost_state:
        Ms = Gf[:, cp.cost_state_idx]
        ws = w[:, cp.cost_state_pos]
        rs = zf[:, cp.cost_state_idx] - ref[:, cp.cost_state_pos]
        wm = ws.unsqueeze(-1) * Ms
        H = Ms.transpose(1, 2) @ wm
        g = (wm.transpose(1, 2) @ rs.unsqueeze(-1)).squeeze(-1)
    if cp.n_cost_input:
        wu = w[:, cp.cost_input_pos]
        ru = -ref[:, cp.cost_input_pos]
        if cp.has_rate:
            ru = ru - torch.cat(prevs, dim=1)[:, cp.cost_input_pos]
        sw = cp.cost_su_t.unsqueeze(0) * wu.unsqueeze(1)  # (B, n_u, R_u)
        Hu = sw @ cp.cost_su
        gu = (sw @ ru.unsqueeze(-1)).squeeze(-1)
        H = Hu if H is None else H + Hu
        g = gu if g is None else g + gu
    return 2.0 * H, 2.0 * g, None


def _constraint_rows(cp: CompiledProblem, lin: _Linearization, p, finite: LinearizationCheck):
    """Each group's rows ``lo - Zg <= Cg U <= hi - Zg`` (a soft group's upper, then lower)."""
    batch, like = lin.zf.shape[0], lin.zf
    Cs, los, his = [], [], []
    for grp in cp.groups:
        k, r = len(grp.ks), grp.rows
        if grp.kind == "states":
            Cg, Zg = lin.Gf[:, grp.idx_t], lin.zf[:, grp.idx_t]
        elif grp.kind == "inputs":
            assert grp.E is not None
            Cg = grp.E.expand(batch, -1, -1)
            Zg = torch.zeros(batch, k * r, dtype=like.dtype, device=like.device)
        elif grp.kind == "gather":
            Mw, Zw = lin.full_map(cp)
            Cg, Zg = Mw[:, grp.idx], Zw[:, grp.idx]
        elif grp.kind == "linear":
            assert grp.S is not None
            Mw, Zw = lin.full_map(cp)
            Cg = grp.S @ Mw
            Zg = Zw @ grp.S.T
        else:
            Cg, Zg = _nonlinear_rows(cp, grp, lin, p, finite)
        lo, hi = _bounds(grp.con, p, batch, k, r, Zg)
        lo, hi = lo - Zg, hi - Zg
        if grp.soft is None:
            Cs.append(Cg)
            los.append(lo)
            his.append(hi)
        else:
            inf = torch.full_like(lo, np.inf)
            Cs += [Cg, Cg]
            los += [-inf, lo]
            his += [hi, inf]
    return Cs, los, his


def _compiled_rows(G, hx, hu) -> bool:
    """Whether the compiled kernel may build a nonlinear group's rows: numba present and no
    gradient through ``G`` or the rows' Jacobians (float64 CPU tensors, the fast paths on)."""
    return kernels() is not None and numpy_fast_path(G, hx, hu)


def _nonlinear_rows(cp: CompiledProblem, grp: _Group, lin: _Linearization, p, finite):
    """A nonlinear group linearized at its stages: ``(Cg, Zg)`` with ``h ~ Cg U + Zg``."""
    batch, n_u, z, G = lin.zf.shape[0], cp.n_u, lin.z, lin.G
    k, r = len(grp.ks), grp.rows
    con = grp.con
    ks = torch.as_tensor(grp.ks, device=z.device)
    if con.uses_inputs:
        xk, uk = lin.xb[:, ks], lin.ub[:, ks]
    else:
        if lin.xext is None:
            last = lin.x_next[:, -1:] if lin.through_point else lin.x_next[:, -1:].detach()
            lin.xext = torch.cat((lin.xb, last), dim=1)
        xk, uk = lin.xext[:, ks], lin.ub[:, ks.clamp(max=cp.n - 1)]
    fast = cp.native.constraint(con, xk, uk, p) if cp.native is not None else None
    h0, hx, hu = fast if fast is not None else constraint_jacobians(con, xk, uk, p)
    finite.nonlinear(con, grp.ks, h0, hx, hu, xk, uk)
    const = h0 + (hx @ (z[:, ks] - xk).unsqueeze(-1)).squeeze(-1)
    if con.uses_inputs:
        const = const - (hu @ uk.unsqueeze(-1)).squeeze(-1)
    if _compiled_rows(G, hx, hu):
        arrays = (np.ascontiguousarray(t.numpy()) for t in (hx, hu, G))
        Cn = kernels().nonlinear_rows(*arrays, grp.ks_array, cp.nu, con.uses_inputs)
        return torch.from_numpy(Cn).reshape(batch, k * r, n_u), const.reshape(batch, k * r)
    Gk = G[:, ks]  # (B, K, nx, n_u)
    Cg = hx @ Gk  # (B, K, r, n_u)
    if con.uses_inputs:
        cols = ks.view(-1, 1) * cp.nu + torch.arange(cp.nu, device=z.device)
        sel = torch.zeros(k, cp.nu, n_u, dtype=Cg.dtype, device=Cg.device)
        sel[torch.arange(k).view(-1, 1), torch.arange(cp.nu).view(1, -1), cols] = 1.0
        Cg = Cg + hu @ sel
    return Cg.reshape(batch, k * r, n_u), const.reshape(batch, k * r)


def _stack_rows(cp: CompiledProblem, Cs, los, his, like: torch.Tensor):
    """The groups' rows side by side: ``(C, lower, upper)``, ``(B, m_groups, N nu)``."""
    batch, n_u = like.shape[0], cp.n_u
    if not Cs:
        C = torch.zeros(batch, 0, n_u, dtype=like.dtype, device=like.device)
        lower = torch.zeros(batch, 0, dtype=like.dtype, device=like.device)
        return C, lower, lower.clone()
    if len(Cs) == 1:
        return Cs[0], los[0], his[0]
    return torch.cat(Cs, dim=1), torch.cat(los, dim=1), torch.cat(his, dim=1)


def add_slacks(cp: CompiledProblem, twin: CondensedQP, index=None) -> CondensedQP:
    """The soft QP of a hard twin (``condense(..., slacks=False)``), of the elements ``index``
    (a (K,) tensor; None: all): the slack columns (``-e`` on a soft row's upper copy, ``+e``
    on its lower copy), the ``e >= 0`` rows, and ``l1 e + l2/2 e^2`` in the cost."""
    if twin.slacks:
        raise ValueError("add_slacks: this QP already has its slack columns")
    H, g, C, lower, upper, z, G, x_next = (
        twin.H, twin.g, twin.C, twin.lower, twin.upper, twin.z, twin.G, twin.x_next
    )  # fmt: skip
    hess = twin.hess
    if index is not None:
        H, g, C, lower, upper, z, G = (t[index] for t in (H, g, C, lower, upper, z, G))
        x_next = None if x_next is None else x_next[index]
        hess = None if hess is None else hess.take(index)
    batch, n_u, ns = g.shape[0], cp.n_u, cp.n_slack
    like = g
    zero = torch.zeros(batch, ns, dtype=like.dtype, device=like.device)
    C = torch.cat(
        (
            torch.cat((C, torch.zeros(batch, ns, n_u, dtype=C.dtype, device=C.device)), dim=1),
            cp.C_slack.expand(batch, cp.m, ns),
        ),
        dim=2,
    )
    lower = torch.cat((lower, zero), dim=1)
    upper = torch.cat((upper, torch.full_like(zero, np.inf)), dim=1)
    zb = torch.zeros(batch, n_u, ns, dtype=H.dtype, device=H.device)
    H = torch.cat(
        (
            torch.cat((H, zb), dim=2),
            torch.cat((zb.transpose(1, 2), cp.slack_l2.expand(batch, ns, ns)), dim=2),
        ),
        dim=1,
    )
    g = torch.cat((g, cp.slack_l1.expand(batch, ns)), dim=1)
    return CondensedQP(H, g, C, lower, upper, z, G, twin.row_names, x_next, True, hess)


__all__ = [
    "RECURSION_MIN_BATCH",
    "CompiledProblem",
    "CondensedQP",
    "CostHessian",
    "add_slacks",
    "condense",
    "eliminate_states",
    "eliminate_states_block",
    "eliminate_states_numpy",
    "eliminate_states_recursive",
]
