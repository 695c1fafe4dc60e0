"""The differentiable linearized QP-MPC layer (successive linearization, hard lane constraints).

Problem solved at every call, per batch element (state and input as in :mod:`lmpcil.model`)::

    min_{u_0..u_{N-1}}  sum_{k=1}^{N-1} [ W_d (d_k - dbar)^2 + W_th th_k^2 ]
                        + W_N (d_N - dbar_N)^2 + sum_{k=0}^{N-1} W_dd u_k^2
    s.t.  x_0 = current state,  x_{k+1} = A_k x_k + B_k u_k + c_k         (k = 0..N-1)
          -w/2 + margin <= d_k <= w/2 - margin                          (k = 1..N)  "lane"
          |delta_k| <= delta_max                                         (k = 1..N)  "steer"
          |u_k| <= delta_rate_max                                        (k = 0..N-1) "rate"

``A_k, B_k, c_k`` linearize the RK4 step of :class:`~lmpcil.model.FrenetBicycle` at a
trajectory ``(xbar_k, ubar_k)``: ``c_k = F(xbar_k, ubar_k) - A_k xbar_k - B_k ubar_k``. The
states are eliminated (condensing), leaving a dense QP in the ``N`` inputs with ``3 N`` rows,
solved by :mod:`lmpcil.qp`. We condense because the QP is tiny (``N = 20`` inputs) and dense
linear algebra batches in torch; PEERS.md reports the condensed problem solving about 5x faster
in OSQP than the sparse one (0.05 ms vs 0.24 ms), and ``lmpcil bench`` measures both.

Linearization point (real-time iteration)
-----------------------------------------
At each call the input sequence of the previous call is shifted by one step (last input
repeated) and the model is rolled out from the current state with it, giving
``(xbar, ubar)``; the first call (or after :meth:`QPMPC.reset`, or a change of batch size)
rolls out zero input. With ``sqp_iters > 1`` the QP is re-linearized at its own solution until
``max |u - ubar| < sqp_tol``: at that fixed point the solution is a KKT point of the nonlinear
MPC problem (single shooting, Gauss-Newton Hessian).

**The linearization point is treated as a constant of the QP.** Gradients are therefore exact
for the QP that produced the action (what the RTI policy really does); the dependence of the
linearization point on parameters and state (through earlier calls or through the SQP
iterations) is not differentiated. In converged SQP mode this gives the Gauss-Newton
approximation of the NLP's sensitivity: exact derivatives of the model Jacobians along the
solution enter, the second derivatives of the dynamics do not.

Soft lane constraints (``soft=True``)
-------------------------------------
Each lane row gets a slack ``e_k >= 0``: ``d_k <= w/2 - margin + e_k`` and
``d_k >= -w/2 + margin - e_k``, with cost ``rho1 sum e_k + rho2/2 sum e_k^2`` (exact L1
penalty: with ``rho1`` above the largest lane dual, the slack is zero whenever the hard problem
is feasible). ``info.slack`` reports the slack per element and step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch

from lmpcil.errors import InfeasibleError, InvalidInputError, SolverError, UnknownOptionError
from lmpcil.mpc.backends import QPBackend, make_backend
from lmpcil.mpc.qp import ActiveSetRule, kkt_solve
from lmpcil.mpc.validate import DTYPE, as_tensor, check_finite, check_option
from lmpcil.paper import DELTA, NU, NX, TH, D
from lmpcil.vehicle import FrenetBicycle, VehicleParams
from lmpcil.vehicle.model import check_batch_state

PARAM_NAMES = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N", "lane_margin", "stiffness_scale")
PARAM_DEFAULTS = {
    "W_d": 1.0,
    "dbar": 0.0,
    "W_th": 1.0,
    "W_dd": 1.0,
    "W_N": 0.0,
    "dbar_N": 0.0,
    "lane_margin": 0.0,
    "stiffness_scale": 1.0,
}
DIFF_METHODS = ("kkt", "cvxpylayers", "osqp")


@dataclass(frozen=True)
class Parametrization:
    """Which MPC parameters are learnable (given per call) and the values of the others.

    Parameters (all scalars per batch element): ``W_d`` lateral-offset weight, ``dbar`` offset
    reference [m], ``W_th`` heading-error weight, ``W_dd`` steering-rate weight, ``W_N``
    terminal offset weight, ``dbar_N`` terminal offset target [m], ``lane_margin`` [m] (shrinks
    the lane on both sides), ``stiffness_scale`` (scales both cornering stiffnesses of the
    model).

    Attributes
    ----------
    learnable : tuple of str
        Names supplied at call time, in this order when given as one ``(B, P)`` tensor.
    fixed : mapping
        Values of the other parameters (defaults :data:`PARAM_DEFAULTS`).
    """

    learnable: tuple[str, ...] = ("W_d", "dbar", "W_th", "W_dd")
    fixed: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in (*self.learnable, *self.fixed):
            if name not in PARAM_NAMES:
                raise UnknownOptionError(
                    f"unknown MPC parameter {name!r}; expected one of {', '.join(PARAM_NAMES)}"
                )
        both = set(self.learnable) & set(self.fixed)
        if both:
            raise InvalidInputError(f"parameters {sorted(both)} are both learnable and fixed")
        if len(set(self.learnable)) != len(self.learnable):
            raise InvalidInputError(f"learnable has duplicates: {self.learnable}")

    def resolve(self, theta, batch: int) -> dict[str, torch.Tensor]:
        """All parameters as ``(batch,)`` tensors from ``theta`` (dict or ``(B, P)`` tensor)."""
        values: dict[str, torch.Tensor] = {}
        if theta is None:
            theta = {}
        if isinstance(theta, Mapping):
            unknown = set(theta) - set(self.learnable)
            if unknown:
                raise UnknownOptionError(
                    f"theta has names {sorted(unknown)} that are not learnable here "
                    f"(learnable: {', '.join(self.learnable) or 'none'})"
                )
            missing = [n for n in self.learnable if n not in theta]
            if missing:
                raise InvalidInputError(f"theta is missing learnable parameters {missing}")
            items = {n: as_tensor(theta[n], f"theta[{n!r}]") for n in self.learnable}
        else:
            t = as_tensor(theta, "theta")
            if t.ndim != 2 or t.shape[1] != len(self.learnable) or t.shape[0] != batch:
                raise InvalidInputError(
                    f"theta must have shape (batch={batch}, {len(self.learnable)}) in the order "
                    f"{self.learnable}, got {tuple(t.shape)}"
                )
            items = {n: t[:, i] for i, n in enumerate(self.learnable)}
        for name, value in items.items():
            if value.ndim == 0:
                value = value.expand(batch)
            if value.shape != (batch,):
                raise InvalidInputError(
                    f"theta[{name!r}] must be a scalar or have shape ({batch},), "
                    f"got {tuple(value.shape)}"
                )
            values[name] = check_finite(value, f"theta[{name!r}]")
        for name in PARAM_NAMES:
            if name not in values:
                v = float(self.fixed.get(name, PARAM_DEFAULTS[name]))
                values[name] = torch.full((batch,), v, dtype=DTYPE)
        return values


@dataclass(frozen=True)
class MPCConfig:
    """Configuration of :class:`QPMPC`.

    Attributes
    ----------
    lane_width : float
        Lane width ``w`` [m] (constraint ``|d| <= w/2 - margin``).
    horizon : int
        ``N``, number of steps of ``dt``.
    dt : float
        Sample time [s].
    solver : str
        Forward QP solver: ``"osqp"`` (persistent, warm-started) or any ``qpsolvers`` name.
    solver_options : mapping
        Passed to the solver (e.g. ``{"eps_abs": 1e-8}`` for OSQP).
    diff : str
        Backward pass: ``"kkt"`` (ours), ``"cvxpylayers"`` or ``"osqp"`` (OSQP's adjoint).
    sqp_iters : int
        Maximal linearizations per call (1 = real-time iteration).
    sqp_tol : float
        SQP stops when ``max |u - ubar| < sqp_tol`` [rad/s].
    soft : bool
        Soft lane constraints (L1 + quadratic slack penalty) instead of hard ones.
    soft_l1, soft_l2 : float
        Slack penalty weights ``rho1``, ``rho2``.
    warm_start : bool
        Linearize along the previous solution shifted (True) or always along zero input.
    active_set : ActiveSetRule
        Thresholds used to read the active set off an iterative solver's solution.
    """

    lane_width: float = 4.5
    horizon: int = 20
    dt: float = 0.1
    solver: str = "osqp"
    solver_options: Mapping[str, float] = field(default_factory=dict)
    diff: str = "kkt"
    sqp_iters: int = 1
    sqp_tol: float = 1e-8
    soft: bool = False
    soft_l1: float = 1e3
    soft_l2: float = 10.0
    warm_start: bool = True
    active_set: ActiveSetRule = field(default_factory=ActiveSetRule)

    def __post_init__(self) -> None:
        check_option(self.diff, DIFF_METHODS, "diff method")
        if self.horizon < 1:
            raise InvalidInputError(f"horizon must be >= 1, got {self.horizon}")
        if self.sqp_iters < 1:
            raise InvalidInputError(f"sqp_iters must be >= 1, got {self.sqp_iters}")
        if not self.lane_width > 0:
            raise InvalidInputError(f"lane_width must be > 0, got {self.lane_width}")
        if self.diff == "osqp" and self.solver != "osqp":
            raise InvalidInputError(
                "diff='osqp' differentiates OSQP's own solution: use solver='osqp' with it "
                f"(got solver={self.solver!r}), or diff='kkt' for any solver"
            )
        if self.diff == "cvxpylayers" and self.soft:
            raise InvalidInputError(
                "diff='cvxpylayers' supports hard lane constraints only; use diff='kkt' with "
                "soft=True"
            )


@dataclass
class MPCInfo:
    """Per-element solver report of one :class:`QPMPC` call (batch leading).

    ``status``: ``"solved"`` (KKT point certified to round-off), ``"solved_inaccurate"`` (the
    solver's answer, not certified) or the solver's status; ``iterations``: solver iterations
    of the last QP; ``sqp_iterations``: linearizations done; ``sqp_step``: last
    ``max |u - ubar|``; ``active_lane``/``active_steer``/``active_rate``: (B, N) masks of
    active rows; ``slack``: (B, N) lane slack (zeros in hard mode); ``kkt_error``: largest KKT
    violation of the QP.
    """

    status: list[str]
    iterations: torch.Tensor
    sqp_iterations: int
    sqp_step: torch.Tensor
    active_lane: torch.Tensor
    active_steer: torch.Tensor
    active_rate: torch.Tensor
    slack: torch.Tensor
    kkt_error: torch.Tensor


@dataclass
class MPCResult:
    """Output of :class:`QPMPC`: ``u0`` (B, 1), ``u`` (B, N, 1), ``x`` (B, N+1, 6), ``info``."""

    u0: torch.Tensor
    u: torch.Tensor
    x: torch.Tensor
    info: MPCInfo


@dataclass
class CondensedQP:
    """The condensed QP and the affine state prediction ``x = z + G v[:N]``."""

    H: torch.Tensor
    g: torch.Tensor
    C: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    z: torch.Tensor  # (B, N+1, 6)
    G: torch.Tensor  # (B, N+1, 6, N)
    row_names: list[str]


def _eliminate_states(x0, a, bm, c):
    """States as an affine map of the inputs: ``x_k = z_k + G_k u`` (k = 0..N).

    The dynamics ``x_{k+1} - A_k x_k = B_k u_k + c_k`` stacked over k form one block
    lower-bidiagonal system with unit diagonal; a single batched triangular solve gives all
    ``G_k`` and ``z_k`` at once (instead of N small products in Python). Shapes: ``a``
    (B, N, 6, 6), ``bm`` (B, N, 6, 1), ``c`` (B, N, 6) -> ``z`` (B, N+1, 6), ``G``
    (B, N+1, 6, N).
    """
    batch, n = a.shape[0], a.shape[1]
    k = torch.arange(n)
    blocks = torch.zeros(batch, n, n, NX, NX, dtype=DTYPE)
    blocks[:, k[1:], k[:-1]] = -a[:, 1:]
    blocks[:, k, k] = torch.eye(NX, dtype=DTYPE)
    lhs = blocks.permute(0, 1, 3, 2, 4).reshape(batch, n * NX, n * NX)
    b_blocks = torch.zeros(batch, n, n, NX, NU, dtype=DTYPE)
    b_blocks[:, k, k] = bm
    rhs_u = b_blocks.permute(0, 1, 3, 2, 4).reshape(batch, n * NX, n * NU)
    first = (a[:, 0] @ x0.unsqueeze(-1)).squeeze(-1)
    rhs_0 = torch.cat((c[:, :1] + first.unsqueeze(1), c[:, 1:]), dim=1).reshape(batch, n * NX, 1)
    sol = torch.linalg.solve_triangular(
        lhs, torch.cat((rhs_u, rhs_0), dim=-1), upper=False, unitriangular=True
    )
    g_rest = sol[..., :n].reshape(batch, n, NX, n)
    G = torch.cat((torch.zeros(batch, 1, NX, n, dtype=DTYPE), g_rest), dim=1)
    z = torch.cat((x0.unsqueeze(1), sol[..., n].reshape(batch, n, NX)), dim=1)
    return z, G


def condense(
    model: FrenetBicycle,
    x0,
    xbar,
    ubar,
    p: dict[str, torch.Tensor],
    cfg: MPCConfig,
    vehicle: VehicleParams,
) -> CondensedQP:
    """Linearize along ``(xbar, ubar)`` and build the condensed QP (differentiable in x0, p).

    ``x0`` (B, 6); ``xbar`` (B, N, 6) and ``ubar`` (B, N, 1) are constants.
    """
    batch, n = x0.shape[0], cfg.horizon
    scale = p["stiffness_scale"].unsqueeze(-1)
    xb, ub = xbar.detach(), ubar.detach()
    x_next, a, bm = model.step_jacobians(xb, ub, scale)
    c = x_next - (a @ xb.unsqueeze(-1)).squeeze(-1) - (bm @ ub.unsqueeze(-1)).squeeze(-1)
    z, G = _eliminate_states(x0, a, bm, c)

    g_d, z_d = G[:, 1:, D, :], z[:, 1:, D]
    g_th, z_th = G[:, 1:n, TH, :], z[:, 1:n, TH]
    g_st, z_st = G[:, 1:, DELTA, :], z[:, 1:, DELTA]
    ones = torch.ones(batch, n - 1, dtype=DTYPE)
    w_d = torch.cat((p["W_d"].unsqueeze(-1) * ones, p["W_N"].unsqueeze(-1)), dim=-1)
    d_ref = torch.cat((p["dbar"].unsqueeze(-1) * ones, p["dbar_N"].unsqueeze(-1)), dim=-1)
    w_th = p["W_th"].unsqueeze(-1) * ones
    eye = torch.eye(n, dtype=DTYPE)
    H = 2.0 * (
        g_d.transpose(1, 2) @ (w_d.unsqueeze(-1) * g_d)
        + g_th.transpose(1, 2) @ (w_th.unsqueeze(-1) * g_th)
        + p["W_dd"].view(batch, 1, 1) * eye
    )
    g = 2.0 * (
        (g_d.transpose(1, 2) @ (w_d * (z_d - d_ref)).unsqueeze(-1)).squeeze(-1)
        + (g_th.transpose(1, 2) @ (w_th * z_th).unsqueeze(-1)).squeeze(-1)
    )

    half = cfg.lane_width / 2.0 - p["lane_margin"].unsqueeze(-1)
    lane_lo, lane_hi = -half - z_d, half - z_d
    st_lo, st_hi = -vehicle.delta_max - z_st, vehicle.delta_max - z_st
    rate = torch.full((batch, n), vehicle.delta_rate_max, dtype=DTYPE)
    eye_b = eye.expand(batch, n, n)
    ks = range(n)
    if not cfg.soft:
        C = torch.cat((g_d, g_st, eye_b), dim=1)
        lower = torch.cat((lane_lo, st_lo, -rate), dim=1)
        upper = torch.cat((lane_hi, st_hi, rate), dim=1)
        names = (
            [f"lane[k={k + 1}]" for k in ks]
            + [f"steer[k={k + 1}]" for k in ks]
            + [f"rate[k={k}]" for k in ks]
        )
        return CondensedQP(H, g, C, lower, upper, z, G, names)

    zero = torch.zeros(batch, n, n, dtype=DTYPE)
    inf = torch.full((batch, n), np.inf, dtype=DTYPE)
    C = torch.cat(
        (
            torch.cat((g_d, -eye_b), dim=2),  # d_k - e_k <= hi
            torch.cat((g_d, eye_b), dim=2),  # d_k + e_k >= lo
            torch.cat((g_st, zero), dim=2),
            torch.cat((eye_b, zero), dim=2),
            torch.cat((zero, eye_b), dim=2),  # e_k >= 0
        ),
        dim=1,
    )
    lower = torch.cat((-inf, lane_lo, st_lo, -rate, torch.zeros(batch, n, dtype=DTYPE)), dim=1)
    upper = torch.cat((lane_hi, inf, st_hi, rate, inf), dim=1)
    Hs = torch.cat(
        (torch.cat((H, zero), dim=2), torch.cat((zero, cfg.soft_l2 * eye_b), dim=2)), dim=1
    )
    gs_ = torch.cat((g, torch.full((batch, n), cfg.soft_l1, dtype=DTYPE)), dim=1)
    names = (
        [f"lane_upper[k={k + 1}]" for k in ks]
        + [f"lane_lower[k={k + 1}]" for k in ks]
        + [f"steer[k={k + 1}]" for k in ks]
        + [f"rate[k={k}]" for k in ks]
        + [f"slack[k={k + 1}]" for k in ks]
    )
    return CondensedQP(Hs, gs_, C, lower, upper, z, G, names)


class QPMPC(torch.nn.Module):
    """Differentiable linearized QP-MPC: ``result = mpc(x0, theta)``.

    Parameters
    ----------
    track : CurvatureProfile
        The road (``kappa(s)``), e.g. :func:`lmpcil.track.load_track`.
    vehicle : VehicleParams
        The car; its steering limits give the box constraints.
    config : MPCConfig
        Horizon, lane width, solver, differentiation method, SQP and soft-constraint options.
    parametrization : Parametrization
        Which parameters ``theta`` carries (the rest are fixed).

    Call
    ----
    ``x0``: (B, 6) current states (a single (6,) state is treated as B = 1 and the outputs keep
    the batch dimension). ``theta``: dict of (B,) tensors or a (B, P) tensor in the order of
    ``parametrization.learnable``. Returns :class:`MPCResult` with ``u0`` (B, 1), the planned
    inputs ``u`` (B, N, 1) and states ``x`` (B, N+1, 6) of the QP (the linear prediction),
    differentiable w.r.t. ``theta`` and ``x0`` by the chosen backward method, and ``info``.

    Raises
    ------
    InvalidInputError
        NaN/inf or wrongly shaped ``x0`` / ``theta``.
    InfeasibleError
        Hard lane constraints cannot be met (names batch index, state and rows); use
        ``MPCConfig(soft=True)`` to degrade gracefully instead.

    Example
    -------
    >>> from lmpcil.track import load_track
    >>> mpc = QPMPC(load_track())
    >>> res = mpc(torch.zeros(1, 6, dtype=torch.float64),
    ...           {"W_d": 1.0, "dbar": 0.0, "W_th": 1.0, "W_dd": 1.0})
    >>> res.u0.shape
    torch.Size([1, 1])
    """

    def __init__(
        self,
        track,
        vehicle: VehicleParams | None = None,
        config: MPCConfig | None = None,
        parametrization: Parametrization | None = None,
    ):
        super().__init__()
        self.vehicle = vehicle or VehicleParams()
        self.config = config or MPCConfig()
        self.parametrization = parametrization or Parametrization()
        self.model = FrenetBicycle(self.vehicle, track, self.config.dt)
        self.track = track
        opts = dict(self.config.solver_options)
        if self.config.diff == "osqp":
            opts.setdefault("eps_abs", 1e-10)
            opts.setdefault("eps_rel", 1e-10)
            opts.setdefault("max_iter", 400_000)
        self.backend: QPBackend = make_backend(self.config.solver, **opts)
        self._cvx = None
        self._prev_u: torch.Tensor | None = None
        self._prev_x: torch.Tensor | None = None

    def reset(self) -> None:
        """Forget the warm start (next call linearizes along zero input)."""
        self._prev_u = self._prev_x = None
        self.backend.reset()

    def _linearization_point(self, x0: torch.Tensor, p) -> tuple[torch.Tensor, torch.Tensor]:
        """``(xbar, ubar)`` of shapes (B, N, 6), (B, N, 1), constants (no autograd)."""
        batch, n = x0.shape[0], self.config.horizon
        x0 = x0.detach()
        if self.config.warm_start and self._prev_u is not None and self._prev_u.shape[0] == batch:
            ubar = torch.cat((self._prev_u[:, 1:], self._prev_u[:, -1:]), dim=1)
            xbar = torch.cat((x0.unsqueeze(1), self._prev_x[:, 2:]), dim=1)
            return xbar, ubar
        ubar = torch.zeros(batch, n, NU, dtype=DTYPE)
        with torch.no_grad():
            xbar = self.model.rollout(x0, ubar[:, :-1], p["stiffness_scale"].detach())
        return xbar, ubar

    def _solve_qp(self, qp: CondensedQP):
        diff = self.config.diff
        if diff == "kkt":
            v, y, info = kkt_solve(
                self.backend, qp.H, qp.g, qp.C, qp.lower, qp.upper, self.config.active_set
            )
            return v, info
        if diff == "osqp":
            from lmpcil.mpc.diff.osqp_adjoint import osqp_adjoint_solve

            return osqp_adjoint_solve(self.backend, qp, self.config.active_set)
        from lmpcil.mpc.diff.cvxpylayers import CvxpyQP

        if self._cvx is None or not self._cvx.matches(qp):
            self._cvx = CvxpyQP(qp.H.shape[-1], qp.C.shape[1])
        return self._cvx(qp, self.config.active_set)

    def forward(self, x0, theta=None) -> MPCResult:
        x0 = check_batch_state(x0)
        batch, n, cfg = x0.shape[0], self.config.horizon, self.config
        p = self.parametrization.resolve(theta, batch)
        xbar, ubar = self._linearization_point(x0, p)
        step = torch.full((batch,), float("inf"), dtype=DTYPE)
        for it in range(cfg.sqp_iters):
            qp = condense(self.model, x0, xbar, ubar, p, cfg, self.vehicle)
            v, qinfo = self._solve_qp(qp)
            self._raise_if_infeasible(qinfo.status, qinfo.raw, x0, qp.row_names)
            u = v[:, :n].unsqueeze(-1)
            x = qp.z + (qp.G @ u.unsqueeze(1)).squeeze(-1)
            # Step of the linearization point: inputs, and states scaled by 1 (SI units).
            step = torch.maximum(
                (u.detach() - ubar).abs().amax(dim=(1, 2)),
                (x[:, :n].detach() - xbar).abs().amax(dim=(1, 2)),
            )
            if it + 1 < cfg.sqp_iters and bool((step > cfg.sqp_tol).any()):
                ubar, xbar = u.detach(), x[:, :n].detach()
            else:
                break
        self._prev_u, self._prev_x = u.detach(), x.detach()
        info = self._make_info(qinfo, v.detach(), it + 1, step)
        return MPCResult(u[:, 0], u, x, info)

    def _make_info(self, qinfo, v, sqp_iterations: int, step) -> MPCInfo:
        n = self.config.horizon
        act = qinfo.at_lower | qinfo.at_upper
        if self.config.soft:
            lane = act[:, :n] | act[:, n : 2 * n]
            steer, rate = act[:, 2 * n : 3 * n], act[:, 3 * n : 4 * n]
            slack = v[:, n : 2 * n]
        else:
            lane, steer, rate = act[:, :n], act[:, n : 2 * n], act[:, 2 * n : 3 * n]
            slack = torch.zeros_like(v[:, :n])
        return MPCInfo(
            qinfo.status,
            qinfo.iterations,
            sqp_iterations,
            step,
            lane,
            steer,
            rate,
            slack,
            qinfo.kkt_error,
        )

    def _raise_if_infeasible(self, status, raw, x0, row_names) -> None:
        bad = [i for i, s in enumerate(status) if s not in ("solved", "solved_inaccurate")]
        if not bad:
            return
        b = bad[0]
        rows = []
        if raw is not None and raw.infeasible_rows and len(raw.infeasible_rows[b]):
            rows = [row_names[i] for i in raw.infeasible_rows[b]]
        state = x0[b].detach().tolist()
        pretty = ", ".join(
            f"{k}={v:.4g}" for k, v in zip(("vy", "r", "s", "d", "th", "delta"), state, strict=True)
        )
        self.reset()
        if status[b] != "infeasible":
            raise SolverError(
                f"MPC QP not solved for batch element {b} (solver status {status[b]!r}) at "
                f"state [{pretty}]; try a larger solver max_iter or another solver "
                "(MPCConfig(solver='daqp'))"
            )
        what = "infeasible"
        raise InfeasibleError(
            f"MPC QP {what} for batch element {b} (of {len(bad)} failing) at state [{pretty}]"
            f"{'; rows in the infeasibility certificate: ' + ', '.join(rows) if rows else ''}. "
            "The hard lane constraints cannot be met from this state; use MPCConfig(soft=True) "
            "to allow slack.",
            batch_index=b,
            state=state,
            rows=rows,
        )
