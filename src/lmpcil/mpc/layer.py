"""The differentiable linearized QP-MPC layer for any declared problem.

``LinearizedMPC(problem, config)`` solves, per batch element and call, the QP obtained by
linearizing the declared :class:`~lmpcil.mpc.problem.MPCProblem` along a trajectory
``(xbar, ubar)`` (:mod:`lmpcil.mpc.linearize`) and eliminating the states
(:mod:`lmpcil.mpc.condense`), with a forward solver and a backward method of
:mod:`lmpcil.mpc.qp` (``kkt``: our active-set polish and implicit KKT adjoint), OSQP's adjoint
(``osqp``) or cvxpylayers (``cvxpylayers``).

Linearization point (real-time iteration)
-----------------------------------------
The layer holds nothing between calls. A call given ``warm=`` (the previous call's
:class:`~lmpcil.mpc.results.MPCResult` along a closed loop, or a
:class:`~lmpcil.mpc.results.WarmStart`) linearizes along that solution shifted by one step
(last input repeated, the states with it, the first state replaced by the current one); a call
without it rolls the model out from the current state along the problem's initial guess
(``MPCProblem(initial_guess=...)``: zero input by default). With
``sqp_iters > 1`` the QP is re-linearized at its own solution until
``max |w - wbar| < sqp_tol``: at that fixed point the solution is a KKT point of the nonlinear
MPC problem (single shooting, Gauss-Newton Hessian).

Which gradient
--------------
``LayerConfig(grad=QPGradient())`` (default; shorthand ``grad="qp"``): **the linearization
point is treated as a constant of the QP.** Gradients are exact for the QP that produced the
action; the dependence of the linearization point on parameters and state (the cold rollout
from ``x0``, the SQP iterations) is not differentiated. In converged SQP mode this is the
Gauss-Newton approximation of the NLP's sensitivity.

``LayerConfig(grad=MapGradient(tol, iters))`` (shorthand ``grad="map"``, the defaults
``tol=1e-12``, ``iters=60``): the derivative of the whole map the call computes. In the
real-time iteration the linearization point keeps its dependence on ``x0`` and the parameters
(the rollout and the Jacobians are evaluated with autograd, so second derivatives of the model
and of the nonlinear rows enter). With SQP the converged answer ``w*`` is differentiated as the
fixed point of ``w -> S(Phi(w, x0, theta))`` (``Phi``: linearize at ``w`` and solve the QP;
``S``: the answer's states ``0..N-1`` and inputs): ``dw*/dtheta = (I - dPhi/dw S)^-1
dPhi/dtheta``, the exact sensitivity of the nonlinear MPC's KKT point on its active set, equal
to :class:`~lmpcil.mpc.nlp.NLPMPC`'s. The adjoint is iterated (one vector-Jacobian product of
``Phi`` per iteration, converging at the SQP's own rate) until its relative change is below
``tol``, and solved directly when it has not settled after ``iters`` iterations. Elements
whose SQP did not converge get the fixed point's gradient, with a warning.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from .backends import QPBackend, make_backend
from .backends.base import RawSolution
from .checks import check_declaration
from .condense import CompiledProblem, CondensedQP, add_slacks, condense
from .config import (
    DIFF_METHODS,
    GRAD_MODES,
    JACOBIAN_MODES,
    LayerConfig,
    MapGradient,
    QPGradient,
)
from .errors import (
    InfeasibleError,
    InvalidInputError,
    LmpcilError,
    NonFiniteLinearizationError,
    SolverError,
    import_optional,
)
from .linearize import rollout
from .ops import numpy_forward
from .polish import EXACT_TOL
from .problem import BoundParameters, MPCProblem, Parametrization
from .qp import QPInfo, kkt_solve, solve_batch

# The configuration and the result types live in config.py and results.py (the NLP layer
# shares them); importable from here too (``from lmpcil.mpc.layer import MPCResult``).
from .results import MPCInfo, MPCResult, WarmStart, as_warm_start, attached_zeros
from .validate import DTYPE, all_finite, check_finite, check_real, check_state
from .warm_step import warm_step


def _warm_tensor(t, name: str, label: str, want: tuple[int, ...], dims: str, device):
    """A warm start's ``u`` or ``x`` (``name``; ``label``: "inputs" or "states"), checked (a
    real tensor of shape ``want``, i.e. ``dims``, finite), as float64 on ``device``."""
    if not isinstance(t, torch.Tensor):
        raise InvalidInputError(
            f"warm start {name} must be a tensor of shape {want} {dims}, got {type(t).__name__}"
        )
    check_real(t, f"warm start {name} ({label})")
    if tuple(t.shape) != want:
        raise InvalidInputError(
            f"warm start has {label} of shape {tuple(t.shape)}, the call needs {want} {dims}"
        )
    if t.requires_grad:
        t = t.detach()
    if t.dtype != DTYPE or t.device != device:
        t = t.to(device=device, dtype=DTYPE)
    return check_finite(t, f"warm start {name} ({label})")


def _merge_info(full: QPInfo, part: QPInfo, index: list[int]) -> QPInfo:
    """``full`` with the elements ``index`` replaced by ``part``'s (a re-solved subset)."""
    idx = torch.as_tensor(index, device=full.at_lower.device)

    def put(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        a = a.clone()
        a[idx.to(a.device)] = b.to(a.dtype)
        return a

    status, by = list(full.status), list(full.solved_by or ["solver"] * len(full.status))
    for j, i in enumerate(index):
        status[i] = part.status[j]
        by[i] = (part.solved_by or ["solver"] * len(index))[j]
    return QPInfo(
        status,
        put(full.iterations, part.iterations),
        put(full.at_lower, part.at_lower),
        put(full.at_upper, part.at_upper),
        put(full.polished, part.polished),
        put(full.kkt_error, part.kkt_error),
        None,
        by,
    )


def _take_info(info: QPInfo, index: list[int]) -> QPInfo:
    """The elements ``index`` of ``info``."""
    idx = torch.as_tensor(index, dtype=torch.long)
    raw = info.raw
    if raw is not None:
        certs = raw.infeasible_rows
        raw = RawSolution(
            raw.x,
            raw.y,
            [raw.status[i] for i in index],
            raw.iterations[index],
            None if certs is None else [certs[i] for i in index],
        )
    return QPInfo(
        [info.status[i] for i in index],
        info.iterations[idx],
        info.at_lower[idx.to(info.at_lower.device)],
        info.at_upper[idx.to(info.at_upper.device)],
        info.polished[idx.to(info.polished.device)],
        info.kkt_error[idx.to(info.kkt_error.device)],
        raw,
        None if info.solved_by is None else [info.solved_by[i] for i in index],
    )


def _scatter_info(batch: int, m: int, parts: list[tuple[list[int], QPInfo]], device) -> QPInfo:
    """One :class:`QPInfo` of ``batch`` elements (``m`` rows) from parts for the elements
    ``index`` each (together every element once)."""
    status, by = [""] * batch, ["solver"] * batch
    certs: list = [np.zeros(0, dtype=int) for _ in range(batch)]
    iterations = torch.zeros(batch, dtype=torch.long)
    at_lower = torch.zeros(batch, m, dtype=torch.bool, device=device)
    at_upper = torch.zeros_like(at_lower)
    polished = torch.zeros(batch, dtype=torch.bool, device=device)
    kkt_error = torch.zeros(batch, dtype=DTYPE, device=device)
    for index, part in parts:
        if not index:
            continue
        idx = torch.as_tensor(index, dtype=torch.long, device=device)
        iterations[idx.cpu()] = part.iterations.cpu()
        at_lower[idx], at_upper[idx] = part.at_lower, part.at_upper
        polished[idx] = part.polished.to(device)
        kkt_error[idx] = part.kkt_error.to(device=device, dtype=DTYPE)
        part_by = part.solved_by or ["solver"] * len(index)
        part_certs = part.raw.infeasible_rows if part.raw is not None else None
        for j, i in enumerate(index):
            status[i], by[i] = part.status[j], part_by[j]
            if part_certs is not None and j < len(part_certs):
                certs[i] = part_certs[j]
    raw = RawSolution(np.zeros((0,)), np.zeros((0,)), status, iterations.numpy(), certs)
    return QPInfo(status, iterations, at_lower, at_upper, polished, kkt_error, raw, by)


class _FixedPointAdjoint(torch.autograd.Function):
    """Identity on the converged SQP answer ``(u*, x*)`` whose backward pass is the implicit
    adjoint of the fixed point ``w* = S(Phi(w*))`` (``S`` picks ``(x_{0..N-1}, u)`` of an answer).

    ``forward(uf, xf, u_star, x_star, closure)``: ``uf, xf = Phi(zx, zu)`` evaluated with
    autograd at the fixed point (leaves ``zx``, ``zu`` in ``closure``); returns copies of the
    values ``u_star, x_star``. ``backward(gu, gx)`` iterates ``mu = g + S' Phi_w' mu`` (one
    vector-Jacobian product of ``Phi`` per iteration; the rate is the SQP's own contraction),
    solving the linear system directly when that does not settle within
    :class:`~lmpcil.mpc.config.MapGradient`'s ``iters`` (relative change ``tol``), and
    hands ``mu`` to ``(uf, xf)``, whose graph then carries it to ``x0`` and the parameters.
    """

    @staticmethod
    def forward(ctx, uf, xf, u_star, x_star, closure):
        ctx.graph = (uf, xf)
        ctx.closure = closure
        return u_star.clone(), x_star.clone()

    @staticmethod
    def backward(ctx, gu, gx):
        uf, xf = ctx.graph
        zx, zu, grad = ctx.closure  # grad: the layer's MapGradient
        n = zx.shape[1]
        gu = torch.zeros_like(uf) if gu is None else gu
        gx = torch.zeros_like(xf) if gx is None else gx

        def phi_t(mu_u, mu_x):
            """``Phi_w' mu`` split as ``(d/dzx, d/dzu)``."""
            ax, au = torch.autograd.grad(
                (uf, xf), (zx, zu), (mu_u, mu_x), retain_graph=True, allow_unused=True
            )
            return (torch.zeros_like(zx) if ax is None else ax), (
                torch.zeros_like(zu) if au is None else au
            )

        def lift(ax, au):
            """``g + S' a``."""
            mx = gx.clone()
            mx[:, :n] += ax
            return gu + au, mx

        mu_u, mu_x = gu, gx
        scale = max(float(gu.abs().max()), float(gx.abs().max()), 1e-300)
        settled = False
        for _ in range(grad.iters):
            nu_, nx_ = lift(*phi_t(mu_u, mu_x))
            change = max(float((nu_ - mu_u).abs().max()), float((nx_ - mu_x).abs().max()))
            mu_u, mu_x = nu_, nx_
            if change <= grad.tol * scale:
                settled = True
                break
        if not settled:
            mu_u, mu_x = _fixed_point_direct(phi_t, lift, zx, zu)
        return mu_u, mu_x, None, None, None


class _PlanStates(torch.autograd.Function):
    """``x = z + G U`` for a constant ``G`` (B, N+1, nx, n_u): one autograd node, NumPy on
    float64 CPU tensors (the torch form is five operators, each recorded for the backward);
    the backward is ``dz = dx``, ``dU = G' dx``."""

    @staticmethod
    def forward(ctx, z, vu, G):
        ctx.G = G
        gn = G.detach().numpy()
        x = z.detach().numpy() + np.einsum("bkij,bj->bki", gn, vu.detach().numpy())
        return torch.from_numpy(x)

    @staticmethod
    def backward(ctx, gx):
        G = ctx.G
        gz = gx if ctx.needs_input_grad[0] else None
        gv = None
        if ctx.needs_input_grad[1]:
            flat = G.reshape(G.shape[0], -1, G.shape[-1])
            gv = torch.bmm(flat.transpose(1, 2), gx.reshape(gx.shape[0], -1, 1)).squeeze(-1)
        return gz, gv, None


def _plan_states(z: torch.Tensor, G: torch.Tensor, vu: torch.Tensor) -> torch.Tensor:
    """The plan's states ``x = z + G U`` (``z`` (B, N+1, nx), ``U`` (B, n_u)): one autograd
    node where ``G`` takes no gradient and every tensor is float64 on the CPU, else torch's
    batched product."""
    if not G.requires_grad and numpy_forward(z, G, vu):
        return _PlanStates.apply(z, vu, G)
    xg = torch.bmm(G.reshape(G.shape[0], -1, G.shape[-1]), vu.unsqueeze(-1))
    return z + xg.reshape(z.shape)


def _step(u, x, xbar, ubar, n: int) -> torch.Tensor:
    """The step of the linearization point, per element: the largest change of an input or
    a state (in their own units) from ``(xbar, ubar)`` to the plan ``(x, u)``; in NumPy for
    float64 CPU tensors (a fraction of torch's per-operation cost), else in torch."""
    u, x, xbar, ubar = (t.detach() for t in (u, x, xbar, ubar))
    if all(t.device.type == "cpu" and t.dtype == torch.float64 for t in (u, x, xbar, ubar)):
        un, xn = u.numpy(), x.numpy()
        du = np.abs(un - ubar.numpy()).max(axis=(1, 2))
        dx = np.abs(xn[:, :n] - xbar.numpy()).max(axis=(1, 2))
        return torch.from_numpy(np.maximum(du, dx))
    return torch.maximum(
        (u - ubar).abs().amax(dim=(1, 2)), (x[:, :n] - xbar).abs().amax(dim=(1, 2))
    )


def _fixed_point_direct(phi_t, lift, zx, zu):
    """Solve ``(I - Phi_w' S') a = Phi_w' g`` for ``a`` (the adjoint in the linearization
    point's coordinates, ``nz = N (nx + nu)`` per element) by building the matrix column by
    column (``nz`` vector-Jacobian products, the batch together), then ``mu = g + S' a``."""
    batch = zx.shape[0]
    shapes = (zx.shape[1:], zu.shape[1:])
    sizes = (zx[0].numel(), zu[0].numel())
    nz = sum(sizes)

    def split(a):
        return a[:, : sizes[0]].reshape(batch, *shapes[0]), a[:, sizes[0] :].reshape(
            batch, *shapes[1]
        )

    zero_u, zero_x = lift(torch.zeros_like(zx), torch.zeros_like(zu))
    # lift(0, 0) is g itself; S' e_j without g: lift(e) - g
    cols = []
    for j in range(nz):
        e = torch.zeros(batch, nz, dtype=zx.dtype, device=zx.device)
        e[:, j] = 1.0
        lu, lx = lift(*split(e))
        ax, au = phi_t(lu - zero_u, lx - zero_x)
        cols.append(torch.cat((ax.reshape(batch, -1), au.reshape(batch, -1)), dim=1))
    k = torch.stack(cols, dim=2)  # (B, nz, nz): column j is Phi_w' S' e_j
    bx, bu = phi_t(zero_u, zero_x)
    rhs = torch.cat((bx.reshape(batch, -1), bu.reshape(batch, -1)), dim=1)
    eye = torch.eye(nz, dtype=k.dtype, device=k.device)
    a, info = torch.linalg.solve_ex(eye - k, rhs)
    if bool((info != 0).any()):
        raise SolverError(
            "grad='map': the fixed-point adjoint is singular (I - dPhi/dw has no inverse: the "
            "SQP iteration is not a contraction at this point); use grad='qp' here"
        )
    return lift(*split(a))


class LinearizedMPC(torch.nn.Module):
    """Differentiable linearized QP-MPC of a declared problem: ``mpc(x0, theta, runtime)``.

    Parameters
    ----------
    problem : MPCProblem
        The declaration (:mod:`lmpcil.mpc.problem`).
    config : LayerConfig
        Solver, differentiation method, SQP and warm-start options.
    parametrization : Parametrization
        Re-assigns parameter kinds / fixes values (default: the declared kinds).

    Call
    ----
    ``x0``: (B, nx) current states (a (nx,) state is batch 1). ``theta``: dict of the learnable
    parameters (each (B, *shape) or (*shape)) or one (B, P) tensor in the order of
    ``self.parametrization.learnable`` (each flattened). ``runtime``: dict (or tensor) of the
    runtime parameters (not differentiated). ``warm``: where to start (:class:`WarmStart`, or
    the previous call's :class:`MPCResult` along a closed loop); without it every call starts
    cold, from the rollout along the problem's initial guess (zero input by default), so a
    call depends on its arguments only. Returns
    :class:`MPCResult`; ``u``, ``x`` (the QP's linear prediction) are differentiable w.r.t.
    ``theta`` and ``x0``; ``result.warm`` is the next step's start.

    Raises
    ------
    InvalidInputError
        NaN/inf, complex or wrongly shaped ``x0`` / ``theta`` / ``runtime`` / warm start.
    InfeasibleError
        Hard constraints cannot be met (names batch index, state and rows).
    NonFiniteLinearizationError
        A :class:`SolverError`: the linearization of the call holds a NaN or an infinity (the
        model's next state or Jacobians, a nonlinear row's value or Jacobians, a cost weight
        or reference; e.g. a distance ``sqrt(dx^2 + dy^2)`` whose centre lies on the
        trajectory). Names the item, the batch element and the stage; no QP is solved, nothing
        is returned (hard and soft rows alike). The check is one ``isfinite`` per quantity and
        SQP iteration.
    SolverError
        The QP solver failed for another reason, or answered with a NaN or an infinity under
        a status that claims a solution. A result never holds a NaN plan.
    """

    #: A warm, gradient-free real-time iteration (a closed loop's step) is served by
    #: :func:`~lmpcil.mpc.warm_step.warm_step` where it can be (the same answers, NumPy end to
    #: end); False: always the general path.
    _warm_step: bool = True

    def __init__(
        self,
        problem: MPCProblem,
        config: LayerConfig | None = None,
        parametrization: Parametrization | None = None,
    ):
        super().__init__()
        if not isinstance(problem, MPCProblem):
            raise InvalidInputError(
                f"LinearizedMPC needs an MPCProblem, got {type(problem).__name__}"
            )
        self.problem = problem
        self.layer_config = config or LayerConfig()
        if self.layer_config.diff == "cvxpylayers":
            soft = [c.name for c in problem.constraints if c.soft is not None]
            if soft:
                raise InvalidInputError(
                    "diff='cvxpylayers' supports hard constraints only, but "
                    f"{', '.join(repr(n) for n in soft)} are soft; use diff='kkt' with soft "
                    "constraints"
                )
            import_optional("cvxpylayers.torch", "cvxpylayers", "diff='cvxpylayers'")
        self.compiled = CompiledProblem(problem)
        if self.layer_config.jacobians != "torch":
            from .native import NativeJacobians

            mode = self.layer_config.jacobians
            if mode in ("casadi", "compiled"):
                import_optional("casadi", "nlp", f"LayerConfig(jacobians={mode!r})")
            self.compiled.native = NativeJacobians.build(
                problem, required=mode in ("casadi", "compiled"), compiled=mode == "compiled"
            )
        self.parametrization: BoundParameters = (parametrization or Parametrization()).bind(
            problem.parameters
        )
        check_declaration(problem, self.parametrization)
        opts = dict(self.layer_config.solver_options)
        if self.layer_config.diff == "osqp":
            opts.setdefault("eps_abs", 1e-10)
            opts.setdefault("eps_rel", 1e-10)
            opts.setdefault("max_iter", 400_000)
        solver = self.layer_config.solver
        assert solver is not None  # LayerConfig.__post_init__ picks the default
        self.backend: QPBackend = make_backend(solver, **opts)
        self._twin: QPBackend | None = None  # the soft QP's hard twin's (_solve_by_twin)
        self._cvx: Any = None

    @property
    def horizon(self) -> int:
        """``N``."""
        return self.problem.horizon

    def reset(self) -> None:
        """Drop the solver's caches (e.g. OSQP's persistent objects). The layer keeps no warm
        start between calls (pass ``warm=`` instead), so this never changes an answer."""
        self.backend.reset()
        if self._twin is not None:
            self._twin.reset()

    def resolve(self, x0, theta=None, runtime=None):
        """``(x0 (B, nx), parameter values)`` of a call, checked."""
        dyn = self.problem.dynamics
        x0 = check_state(x0, dyn.nx, dyn.states)
        p = self.parametrization.resolve(theta, x0.shape[0], runtime, device=x0.device)
        return x0, p

    def linearization_point(
        self, x0: torch.Tensor, p, warm: WarmStart | None = None, attached: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(xbar, ubar)`` of shapes (B, N, nx), (B, N, nu): the ``warm`` solution shifted by
        one stage (unless ``warm_start=False``), the rollout along ``warm``'s inputs when it has
        inputs only, else the rollout along the problem's initial guess
        (:attr:`MPCProblem.initial_guess`; zero input by default). Constants (no autograd)
        unless ``attached``: then ``xbar`` keeps its dependence on ``x0`` and the parameters
        (``grad="map"``)."""
        batch, n = x0.shape[0], self.horizon
        if not attached:
            x0 = x0.detach()
        if warm is not None and (self.layer_config.warm_start or warm.x is None):
            want = (batch, n, self.problem.nu)
            ubar = _warm_tensor(warm.u, "u", "inputs", want, "(batch, N, nu)", x0.device)
            if warm.x is not None:  # a previous solution: shifted by one stage
                want_x = (batch, n + 1, self.problem.nx)
                wx = _warm_tensor(warm.x, "x", "states", want_x, "(batch, N+1, nx)", x0.device)
                ubar = torch.cat((ubar[:, 1:], ubar[:, -1:]), dim=1)
                xbar = torch.cat((x0.unsqueeze(1), wx[:, 2:]), dim=1)
                return xbar, ubar
        elif attached:  # cold start: the declared initial guess (zero input by default)
            ubar = self.problem.initial_inputs(x0, p)
        else:
            with torch.no_grad():
                pd = {k: v.detach() for k, v in p.items()}
                ubar = self.problem.initial_inputs(x0, pd).detach()
        if attached:
            return rollout(self.problem.dynamics, x0, ubar[:, :-1], p), ubar
        dyn = self.problem.dynamics
        pd = {k: v.detach() for k, v in p.items()}
        with torch.no_grad():
            if dyn.rollout is not None:  # the model's own (e.g. compiled) rollout
                xbar = dyn.rollout(x0, ubar[:, :-1], pd)
            else:
                xbar = rollout(dyn, x0, ubar[:, :-1], pd, self.compiled.native)
        return xbar, ubar

    def condense(
        self, x0, xbar, ubar, p, through_point: bool = False, elements=None, slacks: bool = True
    ) -> CondensedQP:
        """The condensed QP at the linearization point ``(xbar, ubar)`` (differentiable in it
        too when ``through_point``); ``elements``: the call's index of each element (a
        subset), for the errors; ``slacks=False``: a soft problem's hard twin
        (:func:`~lmpcil.mpc.condense.condense`). A non-finite linearization raises
        :class:`~lmpcil.mpc.errors.NonFiniteLinearizationError`."""
        return condense(self.compiled, x0, xbar, ubar, p, through_point, elements, slacks)

    def _active_guess(self, batch: int, warm: WarmStart | None):
        """The warm start's active set shifted by one stage, or None."""
        cfg = self.layer_config
        if not (cfg.warm_active_set and cfg.warm_start) or warm is None or warm.active is None:
            return None
        if warm.active[0].shape[0] != batch:
            return None
        perm = self.compiled.shift_perm.to(warm.active[0].device)
        return warm.active[0][:, perm], warm.active[1][:, perm]

    def _twin_first(self, guess) -> bool:
        """Whether this call's QP is solved hard rows first (:meth:`_solve_by_twin`): a
        ``kkt`` call of a problem with soft rows and ``warm_active_set`` (cold, or warm from
        the shifted active set, whose twin rows start the twin)."""
        cfg = self.layer_config
        return bool(self.compiled.n_slack) and cfg.diff == "kkt" and cfg.warm_active_set

    def _solve_by_twin(self, twin: CondensedQP, guess=None):
        """A soft problem's QP solved hard rows first: ``(v, info)`` of the soft QP.

        The twin (the QP without its slack columns, every soft row held hard) has the hard
        problem's size. Where it is solved and its soft rows' multipliers are at most ``l1``
        (``l1 - y_upper - |y_lower| >= 0`` for every slack, to round-off), its answer with
        every slack at zero is the soft QP's: the exact-penalty
        property of the L1 term, with the ``e >= 0`` rows active and their multipliers
        ``l1 - y_upper - |y_lower|``. There the soft QP is never built, and the gradient is the
        twin's: with every slack fixed at its bound the soft KKT system, slacks eliminated, is
        the twin's. The other elements (a start outside the lane, a slack that pays) are solved
        as the soft QP, built for them alone (``info.solved_by`` ``"solver"``). ``guess``: a
        warm call's expected active set of the soft QP; its rows of the twin start the twin
        (``"warm_active_set"`` where it is certified), all of it the soft QP's elements."""
        cp, cfg = self.compiled, self.layer_config
        rows, batch, dev = cp.m_groups, twin.g.shape[0], twin.g.device
        data = (twin.H, twin.g, twin.C, twin.lower, twin.upper)
        first = None if guess is None else (guess[0][:, :rows], guess[1][:, :rows])
        with torch.no_grad():
            v0, y0, info0 = solve_batch(
                self._twin_backend(),
                *data,
                cfg.active_set,
                first,
                cfg.warm_rounds,
                name_rows=False,
            )
            dual = cp.slack_l1 + y0 @ cp.C_slack[:rows]  # the e >= 0 rows' -multipliers
            # the polish's own sign test (a dual of the wrong sign beyond round-off): the
            # active-set rule's dual_tol would admit a slack that pays
            scale = torch.maximum(y0.abs().amax(-1, keepdim=True), cp.slack_l1.max()).clamp(min=1.0)
            holds = (dual >= -EXACT_TOL * scale).all(-1)
            solved = torch.tensor([st == "solved" for st in info0.status], device=dev)
            ok = (solved & holds).cpu()
        if bool(ok.all()):
            vh, _, ih = kkt_solve(
                self._twin_backend(),
                *data,
                cfg.active_set,
                given=(v0, y0, info0),
                hess=twin.hess,
            )
            zero = torch.zeros(batch, cp.n_slack, dtype=vh.dtype, device=dev)
            return torch.cat((vh, zero), dim=1), self._lift_twin_info(ih)
        try:
            return self._solve_split(twin, ok, (v0, y0, info0), guess)
        except LmpcilError as exc:
            exc.add_note(
                "(a soft problem solved in two parts: batch element j above is element "
                f"{torch.nonzero(ok).reshape(-1).tolist()}[j] of this QP where its hard twin "
                f"answered, {torch.nonzero(~ok).reshape(-1).tolist()}[j] where the soft QP "
                "was solved)"
            )
            raise

    def _solve_split(self, twin: CondensedQP, ok: torch.Tensor, first, guess=None):
        """:meth:`_solve_by_twin` where the twin answers some elements (``ok``) only: those
        from the twin's ``first`` solve ``(v0, y0, info0)``, the others as the soft QP (from
        their part of ``guess``, the soft QP's expected active set, if any)."""
        cp, cfg = self.compiled, self.layer_config
        v0, y0, info0 = first
        batch, dev = twin.g.shape[0], twin.g.device
        data = (twin.H, twin.g, twin.C, twin.lower, twin.upper)
        v = torch.zeros(batch, cp.nv, dtype=twin.g.dtype, device=dev)
        parts: list[tuple[list[int], QPInfo]] = []
        good = torch.nonzero(ok).reshape(-1)
        if good.numel():
            hs, gs, cs, ls, us = (t[good.to(dev)] for t in data)
            given = (v0[good], y0[good], _take_info(info0, good.tolist()))
            hess = None if twin.hess is None else twin.hess.take(good.to(dev))
            vh, _, ih = kkt_solve(
                self._twin_backend(), hs, gs, cs, ls, us, cfg.active_set, given=given, hess=hess
            )
            zero = torch.zeros(good.numel(), cp.n_slack, dtype=vh.dtype, device=dev)
            v = v.index_put((good.to(dev),), torch.cat((vh, zero), dim=1))
            parts.append((good.tolist(), self._lift_twin_info(ih)))
        bad = torch.nonzero(~ok).reshape(-1)
        soft = add_slacks(cp, twin, bad.to(dev))
        sub_guess = None if guess is None else tuple(t[bad.to(t.device)] for t in guess[:2])
        vs, _, info_s = kkt_solve(
            self.backend,
            soft.H,
            soft.g,
            soft.C,
            soft.lower,
            soft.upper,
            cfg.active_set,
            sub_guess,
            cfg.warm_rounds,
            hess=soft.hess,
        )
        v = v.index_put((bad.to(dev),), vs)
        parts.append((bad.tolist(), info_s))
        return v, _scatter_info(batch, cp.m, parts, dev)

    def _lift_twin_info(self, info: QPInfo) -> QPInfo:
        """The twin's :class:`QPInfo` in the soft QP's rows: every ``e >= 0`` row active at
        its lower bound; ``solved_by`` ``"warm_active_set"`` where a warm call's shifted set
        was certified, else ``"hard_rows_first"``."""
        cp = self.compiled
        batch, ns = info.at_lower.shape[0], cp.n_slack
        on = torch.ones(batch, ns, dtype=torch.bool, device=info.at_lower.device)
        raw = info.raw
        return QPInfo(
            list(info.status),
            info.iterations,
            torch.cat((info.at_lower, on), dim=1),
            torch.cat((info.at_upper, ~on), dim=1),
            info.polished,
            info.kkt_error,
            raw,
            [
                "warm_active_set" if by == "warm_active_set" else "hard_rows_first"
                for by in (info.solved_by or ["solver"] * batch)
            ],
        )

    def _twin_backend(self) -> QPBackend:
        """The hard twin's solver: a backend of its own (a persistent solver's objects are
        sized for one QP; sharing them with the soft QP would rebuild them at every call)."""
        if self._twin is None:
            solver = self.layer_config.solver
            assert solver is not None  # LayerConfig.__post_init__ picks the default
            self._twin = make_backend(solver, **dict(self.layer_config.solver_options))
        return self._twin

    def _solve_qp(self, qp: CondensedQP, guess=None):
        cfg = self.layer_config
        if not qp.slacks:  # a soft problem's hard twin (_twin_first)
            return self._solve_by_twin(qp, guess)
        if cfg.diff == "kkt":
            v, _, info = kkt_solve(
                self.backend,
                qp.H,
                qp.g,
                qp.C,
                qp.lower,
                qp.upper,
                cfg.active_set,
                guess,
                cfg.warm_rounds,
                hess=qp.hess,
            )
            return v, info
        if cfg.diff == "osqp":
            from .diff.osqp_adjoint import osqp_adjoint_solve

            return osqp_adjoint_solve(self.backend, qp, cfg.active_set)  # type: ignore[arg-type]
        from .diff.cvxpylayers import CvxpyQP

        if self._cvx is None or not self._cvx.matches(qp):
            self._cvx = CvxpyQP(qp.H.shape[-1], qp.C.shape[1])
        return self._cvx(qp, cfg.active_set)

    def forward(self, x0, theta=None, runtime=None, warm=None) -> MPCResult:
        x0, p = self.resolve(x0, theta, runtime)
        return self.solve(x0, p, warm)

    def _iterate(self, x0, p, xbar, ubar, guess, index=None, through_point=False):
        """One linearization: condense at ``(xbar, ubar)``, solve, the new plan and its step."""
        cp, n, nu = self.compiled, self.horizon, self.problem.nu
        batch = x0.shape[0]
        try:
            twin = self._twin_first(guess)
            qp = self.condense(x0, xbar, ubar, p, through_point, index, slacks=not twin)
            v, qinfo = self._solve_qp(qp, guess)
        except LmpcilError as exc:
            # a subset was solved again: say which elements it holds (a non-finite
            # linearization already names the call's elements)
            if index is not None and not isinstance(exc, NonFiniteLinearizationError):
                exc.add_note(
                    f"(SQP iteration on the unconverged elements only: batch element j above "
                    f"is element {index}[j] of the call)"
                )
            raise
        self._raise_if_infeasible(qinfo.status, qinfo.raw, x0, qp.row_names, index, v)
        vu = v if v.shape[1] == cp.n_u else v[:, : cp.n_u]
        u = vu.reshape(batch, n, nu)
        x = _plan_states(qp.z, qp.G, vu)
        return u, x, v, qinfo, _step(u, x, xbar, ubar, n)

    def solve(self, x0: torch.Tensor, p, warm=None) -> MPCResult:
        """Solve from checked ``x0`` (B, nx) and resolved parameter values ``p``.

        With ``sqp_iters > 1`` an element whose linearization point moved less than
        ``sqp_tol`` stops iterating while the others go on (only they are condensed and
        solved again); ``info.sqp_converged`` and ``info.sqp_step`` say, per element, where
        each stopped.
        """
        cfg, cp = self.layer_config, self.compiled
        if cp.device != x0.device:  # the constant tables follow the data
            cp.to(x0.device)
        batch, n = x0.shape[0], self.horizon
        warm = as_warm_start(warm)
        if batch == 0:
            return self._empty_result(x0, p, warm)
        whole = (
            isinstance(cfg.grad, MapGradient)
            and torch.is_grad_enabled()
            and (x0.requires_grad or any(t.requires_grad for t in p.values()))
        )
        if whole and cfg.sqp_iters > 1:
            return self._solve_fixed_point(x0, p, warm)
        if not whole and self._warm_step:  # a warm closed-loop step: NumPy end to end
            fast = warm_step(self, x0, p, warm)
            if fast is not None:
                return fast
        rti_map = whole  # the real-time iteration: autograd through the linearization point
        xbar, ubar = self.linearization_point(x0, p, warm, attached=rti_map)
        guess = self._active_guess(batch, warm)
        u, x, v, qinfo, step = self._iterate(x0, p, xbar, ubar, guess, through_point=rti_map)
        xbar, ubar = xbar.detach(), ubar.detach()
        iterations = torch.ones(batch, dtype=torch.long)
        if cfg.sqp_iters > 1:  # the elements still moving (none in a real-time iteration)
            todo = torch.nonzero(step > cfg.sqp_tol).reshape(-1)
        for _ in range(cfg.sqp_iters - 1):
            if todo.numel() == 0:
                break
            if todo.numel() == batch:  # every element goes on: no gather or scatter needed
                g = (qinfo.at_lower, qinfo.at_upper) if cfg.warm_active_set else None
                xbar, ubar = x[:, :n].detach(), u.detach()
                u, x, v, qinfo, step = self._iterate(x0, p, xbar, ubar, g)
                iterations += 1
                todo = torch.nonzero(step > cfg.sqp_tol).reshape(-1)
                continue
            sub = todo.to(x0.device)
            g = (qinfo.at_lower[sub], qinfo.at_upper[sub]) if cfg.warm_active_set else None
            xb, ub = x[sub, :n].detach(), u[sub].detach()
            ps = {k: val[sub] for k, val in p.items()}
            us, xs, vs, qs, steps = self._iterate(x0[sub], ps, xb, ub, g, todo.tolist())
            u, x, v = u.clone(), x.clone(), v.clone()
            u[sub], x[sub], v[sub] = us, xs, vs
            xbar, ubar = xbar.clone(), ubar.clone()
            xbar[sub], ubar[sub] = xb, ub
            step = step.clone()
            step[sub] = steps
            qinfo = _merge_info(qinfo, qs, todo.tolist())
            iterations[todo] += 1
            todo = todo[(steps > cfg.sqp_tol).cpu()]
        return self._result(qinfo, u, x, v.detach(), iterations, step, (xbar, ubar))

    def _result(self, qinfo, u, x, v, iterations, step, linearization) -> MPCResult:
        """The call's result and report from its last QP (``qinfo``, solution ``v``), the plan
        ``(u, x)``, each element's linearizations and last step, and the ``(xbar, ubar)`` of
        that QP (also :func:`~lmpcil.mpc.warm_step.warm_step`'s)."""
        cfg = self.layer_config
        info = self._make_info(qinfo, v, int(iterations.max()), step)
        info.linearization = linearization  # of the QP that produced this answer
        if step.device.type == "cpu":  # NumPy's comparison: a fraction of torch's cost
            info.sqp_converged = torch.from_numpy(step.numpy() <= cfg.sqp_tol)
        else:
            info.sqp_converged = step <= cfg.sqp_tol
        info.sqp_iterations_each = iterations
        if cfg.sqp_iters > 1:
            info.sqp_status = [
                "converged" if bool(c) else "not_converged" for c in info.sqp_converged
            ]
        else:
            info.sqp_status = ["rti"] * u.shape[0]
        nxt = WarmStart(u.detach(), x.detach(), (qinfo.at_lower, qinfo.at_upper))
        return MPCResult(u[:, 0], u, x, info, nxt)

    def _empty_result(self, x0: torch.Tensor, p, warm: WarmStart | None) -> MPCResult:
        """A call with a batch of 0: nothing to solve. Answers and reports of the shapes and
        types a batch of ``B`` gets, with ``B = 0``; ``u`` and ``x`` stay attached to ``x0``
        and the parameters, so a backward pass through them gives empty gradients."""
        cp, n, nx, nu = self.compiled, self.horizon, self.problem.nx, self.problem.nu
        if warm is not None and warm.u.shape[0] != 0:
            raise InvalidInputError(
                f"warm start has inputs of shape {tuple(warm.u.shape)}, the call needs "
                f"{(0, n, nu)} (batch, N, nu)"
            )
        u, x = attached_zeros(x0, p, (0, n, nu), (0, n + 1, nx))
        dev = x0.device
        none = torch.zeros(0, cp.m, dtype=torch.bool, device=dev)
        qinfo = QPInfo(
            [],
            torch.zeros(0, dtype=torch.long),
            none,
            none.clone(),
            torch.zeros(0, dtype=torch.bool, device=dev),
            torch.zeros(0, dtype=DTYPE, device=dev),
            None,
            [],
        )
        v = torch.zeros(0, cp.n_u + cp.n_slack, dtype=DTYPE, device=dev)
        info = self._make_info(qinfo, v, 0, torch.zeros(0, dtype=DTYPE, device=dev))
        info.linearization = (
            torch.zeros(0, n, nx, dtype=DTYPE, device=dev),
            torch.zeros(0, n, nu, dtype=DTYPE, device=dev),
        )
        info.sqp_converged = torch.zeros(0, dtype=torch.bool, device=dev)
        info.sqp_iterations_each = torch.zeros(0, dtype=torch.long)
        info.sqp_status = []
        nxt = WarmStart(u.detach(), x.detach(), (none, none.clone()))
        return MPCResult(u[:, 0], u, x, info, nxt)

    def _solve_fixed_point(self, x0: torch.Tensor, p, warm) -> MPCResult:
        """``grad="map"`` with SQP: solve without autograd, then differentiate the answer as
        the fixed point ``w* = Phi(w*, x0, theta)`` of one linearize-and-solve step.

        ``Phi`` is evaluated once more at ``w* = (x*_{0..N-1}, u*)`` with autograd through the
        linearization point; the backward pass (:class:`_FixedPointAdjoint`) solves
        ``mu = g + S' Phi_w' mu`` for the incoming gradient ``g`` and sends ``mu`` back
        through that evaluation, which gives ``g' (I - Phi_w S)^{-1} Phi_theta``: the
        derivative of the fixed point, i.e. of the nonlinear MPC's KKT point.
        """
        n = self.horizon
        with torch.no_grad():
            res = self.solve(x0.detach(), {k: v.detach() for k, v in p.items()}, warm)
        info = res.info
        assert info.sqp_converged is not None  # set by every solve
        bad = [i for i, c in enumerate(info.sqp_converged.tolist()) if not c]
        if bad:
            warnings.warn(
                f"grad='map': SQP did not converge for batch element(s) {bad[:10]} "
                f"(largest step {float(info.sqp_step.max()):.3g} > sqp_tol "
                f"{self.layer_config.sqp_tol:g}); their gradient is that of the fixed point the "
                "iteration is heading to, not of the returned answer. Raise sqp_iters.",
                RuntimeWarning,
                stacklevel=3,
            )
        zx = res.x[:, :n].detach().clone().requires_grad_(True)
        zu = res.u.detach().clone().requires_grad_(True)
        guess = (res.warm.active[0], res.warm.active[1]) if res.warm and res.warm.active else None
        uf, xf, _, qinfo, _ = self._iterate(x0, p, zx, zu, guess, through_point=True)
        if guess is not None and not (
            torch.equal(qinfo.at_lower, guess[0]) and torch.equal(qinfo.at_upper, guess[1])
        ):
            warnings.warn(
                "grad='map': the active set moved at the fixed point (a row is weakly active "
                "there); the gradient is a one-sided derivative",
                RuntimeWarning,
                stacklevel=3,
            )
        grad = self.layer_config.map_gradient
        assert grad is not None  # only grad=MapGradient() solves for the fixed point
        u, x = _FixedPointAdjoint.apply(uf, xf, res.u.detach(), res.x.detach(), (zx, zu, grad))
        return MPCResult(u[:, 0], u, x, info, res.warm)

    def _make_info(self, qinfo, v, sqp_iterations: int, step) -> MPCInfo:
        cp = self.compiled
        lo_m, up_m = qinfo.at_lower, qinfo.at_upper
        batch = lo_m.shape[0]
        active, slacks = {}, {}
        # the masks by NumPy slices on the CPU (a fraction of torch's cost per operation)
        cpu = lo_m.device.type == "cpu" and up_m.device.type == "cpu"
        an = lo_m.numpy() | up_m.numpy() if cpu else None
        act = None if cpu else lo_m | up_m
        for grp in cp.groups:
            name, k, r = grp.con.name, len(grp.ks), grp.rows
            sl = cp.row_slices[name]
            if len(sl) == 2:
                slacks[name] = v[:, cp.slack_slices[name]].reshape(batch, k, r)
            if an is not None:
                mask_n = an[:, sl[0]] if len(sl) == 1 else an[:, sl[0]] | an[:, sl[1]]
                active[name] = torch.from_numpy(np.ascontiguousarray(mask_n).reshape(batch, k, r))
                continue
            assert act is not None
            mask = act[:, sl[0]]
            if len(sl) == 2:
                mask = mask | act[:, sl[1]]
            active[name] = mask.reshape(batch, k, r)
        if slacks:
            slack = torch.cat([s.flatten(1) for s in slacks.values()], dim=1)
        else:
            slack = torch.zeros(batch, self.horizon, dtype=v.dtype, device=v.device)
        by = list(qinfo.solved_by) if qinfo.solved_by else ["solver"] * batch
        return MPCInfo(
            qinfo.status,
            qinfo.iterations,
            sqp_iterations,
            step,
            active,
            slacks,
            slack,
            qinfo.kkt_error,
            by,
        )

    def _raise_if_infeasible(self, status, raw, x0, row_names, index=None, v=None) -> None:
        bad = [i for i, s in enumerate(status) if s not in ("solved", "solved_inaccurate")]
        if not bad:
            if v is not None and not all_finite(v):
                self._raise_nonfinite_answer(status, v, x0, index)
            return
        b = bad[0]
        b_call = b if index is None else index[b]  # the element's index in the call
        rows = []
        if raw is not None and raw.infeasible_rows and len(raw.infeasible_rows[b]):
            rows = [row_names[i] for i in raw.infeasible_rows[b]]
        state = x0[b].detach().tolist()
        pretty = ", ".join(
            f"{k}={v:.4g}" for k, v in zip(self.problem.dynamics.states, state, strict=True)
        )
        self.backend.reset()  # a failed solve leaves no solver state behind
        if self._twin is not None:
            self._twin.reset()
        if status[b] != "infeasible":
            raise SolverError(
                f"MPC QP not solved for batch element {b_call} (solver status {status[b]!r}) at "
                f"state [{pretty}]; try a larger solver max_iter or another solver "
                "(solver='daqp')"
            )
        hard = [g.con.name for g in self.compiled.groups if g.soft is None]
        raise InfeasibleError(
            f"MPC QP infeasible for batch element {b_call} (of {len(bad)} failing) at state "
            f"[{pretty}]"
            f"{'; rows in the infeasibility certificate: ' + ', '.join(rows) if rows else ''}. "
            f"The hard constraints ({', '.join(hard)}) cannot be met from this state; "
            f"{self._soft_hint()}",
            batch_index=b_call,
            state=state,
            rows=rows,
        )

    def _raise_nonfinite_answer(self, status, v, x0, index) -> None:
        """A QP of finite data answered with a NaN or an infinity under a status that claims a
        solution: never returned as one."""
        rows = ~torch.isfinite(v.detach()).all(dim=1)
        bad = torch.nonzero(rows).reshape(-1).tolist()
        b = bad[0]
        call = [i if index is None else index[i] for i in bad]
        state = x0[b].detach().tolist()
        pretty = ", ".join(
            f"{k}={val:.4g}" for k, val in zip(self.problem.dynamics.states, state, strict=True)
        )
        self.backend.reset()
        if self._twin is not None:
            self._twin.reset()
        raise SolverError(
            f"MPC QP for batch element {call[0]} (solver status {status[b]!r}) returned a "
            f"non-finite answer from finite data, at state [{pretty}]; elements with a "
            f"non-finite answer: {call[:10]}. Try another solver (solver='daqp' or 'osqp') or "
            "soften the constraints"
        )

    def _soft_hint(self) -> str:
        return "declare the constraint groups soft=True to allow slack."


__all__ = [
    "DIFF_METHODS",
    "GRAD_MODES",
    "JACOBIAN_MODES",
    "LayerConfig",
    "LinearizedMPC",
    "MPCInfo",
    "MPCResult",
    "MapGradient",
    "QPGradient",
    "WarmStart",
    "as_warm_start",
]
