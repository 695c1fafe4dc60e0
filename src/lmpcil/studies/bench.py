"""Benchmark of the differentiable QP-MPC layer against peer differentiable QP layers.

The measured problem (as in PEERS.md): the linearized Frenet bicycle QP of :mod:`lmpcil.mpc`
(condensed to the ``N`` inputs, ``3 N`` two-sided rows, hard lane constraints, lane 4.5 m),
for a batch of states sampled along :func:`lmpcil.road.paper_track` (seeded; about a third
placed near a lane edge, heading outward, and some offset targets beyond the lane, so that
lane constraints are active). The loss is ``sum(u0 * w)`` with fixed random weights ``w``;
its gradient is taken w.r.t. the six cost parameters ``W_d, dbar, W_th, W_dd, W_N, dbar_N``
(one set per batch element, a ``(B, 6)`` tensor).

Every forward call is a cold start: ``reset()`` before each repeat, so each call linearizes
along zero input at the same point (the same QP every repeat, OSQP set up anew).

Rows of the JSON file written by :func:`run_benchmark` (a list of dicts):

``backend``
    ``kkt`` (ours, the default configuration: whatever forward solver that uses, active-set
    polish, implicit KKT backward), ``kkt-daqp`` / ``kkt-osqp`` / ``kkt-torch`` (the same with
    the DAQP, OSQP or torch interior-point forward), ``cvxpylayers`` (our condensed QP in
    cvxpylayers, Clarabel),
    ``osqp.nn.torch`` (``osqp.nn.torch.OSQP``, eps 1e-7, fed the same condensed QP),
    ``proxsuite`` (``proxsuite.torch.qplayer.QPFunction``, if importable), ``qpth``
    (OptNet's batched interior point ``qpth.qp.QPFunction``, if importable; it pins
    ``numpy<2`` but runs on numpy 2: install it with ``pip install --no-deps qpth``), and the
    extra rows ``kkt-closed-loop-step`` (batch 1, warm RTI, no grad), ``plant-step`` (batch 1,
    the Pacejka plant, ``forward_ms`` per step), ``kinematic-car`` (the second instance,
    batch 128), ``osqp-sparse-vs-condensed`` and ``train-step-*``.
``batch``, ``horizon``
    Batch size ``B`` and horizon ``N``.
``forward_ms``
    Median wall time of the layer call for the whole batch, including linearization and
    condensing (for the peers: our condensing + their layer).
``backward_ms``
    Median wall time of ``loss.backward()`` (through the layer and our condensing).
``grad_rel_err``
    ``||grad - grad_fd|| / ||grad_fd||`` over the ``(B, 6)`` gradient, ``grad_fd`` by central
    differences (step 1e-6) of the same loss with the ``kkt`` backend at tight tolerance. The
    batch elements are independent, so one batched forward per perturbed parameter column gives
    every element's partial derivative: 12 forward calls per ``(B, N)``, shared by all backends.
``repeats``
    Timed repeats (fewer for slow backends: each cell gets a time budget).
``n_active_lane``
    Batch elements with at least one active lane row (of the ``kkt`` solution).
``error``
    Present when a backend failed on that cell (the message), timings then null.

``torch_threads``, ``machine``
    1 (the run sets ``torch.set_num_threads(1)``), and a short machine description.

The file stays a plain list of rows; the metadata (machine and package versions, thread count,
notes such as why proxsuite is missing) goes to ``<out>.meta.json`` next to it.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._io import write_json
from ..errors import InfeasibleError
from ..mpc import LayerConfig, Parametrization
from ..mpc._validate import DTYPE
from ..paper import DEFAULT_LANE_WIDTH, DELTA, NX, TH, VY, D, R, S
from ..problems.lane_keeping import QPMPC, LaneKeepingConfig
from ..vehicle import FrenetBicycle, VehicleParams
from .tables import fmt

LEARNABLE = ("W_d", "dbar", "W_th", "W_dd", "W_N", "dbar_N")
BACKENDS = (
    "kkt",
    "kkt-daqp",
    "kkt-osqp",
    "kkt-torch",
    "cvxpylayers",
    "osqp.nn.torch",
    "proxsuite",
    "qpth",
)
LANE_WIDTH = DEFAULT_LANE_WIDTH
FD_STEP = 1e-6
OSQP_NN_EPS = 1e-7
# osqp.nn.torch ignores its max_iter argument (it never passes it to setup), so OSQP stops at
# its default 4000 iterations and the layer raises on the harder instances: retry looser.
OSQP_NN_EPS_FALLBACK = (1e-6, 1e-5)
CELL_BUDGET_S = 8.0
# The finite-difference reference: our kkt pipeline with DAQP (an exact dual active-set solver)
# forward, polished to round-off. OSQP at eps 1e-10 stalls ("solved inaccurate" after 20000
# iterations) on some N = 40 instances.
REF_SOLVER = "daqp"
ROW_KEYS = ("backend", "batch", "horizon", "forward_ms", "backward_ms", "grad_rel_err")


# ------------------------------------------------------------------------------- the problem
class Problem:
    """A seeded batch: states ``x0`` (B, 6), parameters ``theta`` (B, 6), loss weights ``w``."""

    def __init__(self, x0: torch.Tensor, theta: torch.Tensor, w: torch.Tensor):
        self.x0, self.theta, self.w = x0, theta, w

    def loss(self, u0: torch.Tensor) -> torch.Tensor:
        """``sum(u0 * w)``."""
        return (u0 * self.w).sum()


def make_problem(
    track,
    batch: int,
    seed: int = 0,
    vehicle: VehicleParams | None = None,
    lane_width: float = LANE_WIDTH,
) -> Problem:
    """Sample ``batch`` states along ``track`` and cost parameters (seeded).

    About a third of the states lie 0.3-0.6 m inside a lane edge heading outward (up to
    0.03 rad); the others within 1 m of the centerline. The yaw rate and wheel angle follow the
    local curvature (steady cornering) plus noise. Parameters: ``W_d, W_th`` in [0.5, 2],
    ``W_dd`` in [5, 20] (with ``W_dd`` about 1 most first inputs sit at the rate limit, where
    the gradient is zero), ``W_N`` in [1, 5], ``dbar, dbar_N`` in [-1, 1] except for about one
    element in eight whose targets lie beyond the lane edge (|dbar| = 2.6 m), which activates
    the lane. Element 0 (the whole batch when ``batch = 1``) is always an interior state with
    targets inside the lane.
    """
    vehicle = vehicle or VehicleParams()
    rng = np.random.default_rng(seed)
    half = lane_width / 2.0
    s = rng.uniform(0.0, float(track.length), batch)
    kappa = track.curvature(torch.as_tensor(s, dtype=DTYPE)).numpy()
    edge = rng.uniform(size=batch) < 1.0 / 3.0
    edge[0] = False
    side = rng.choice([-1.0, 1.0], batch)
    d = np.where(edge, side * (half - rng.uniform(0.3, 0.6, batch)), rng.uniform(-1, 1, batch))
    th = np.where(edge, side * rng.uniform(0.0, 0.03, batch), rng.normal(0.0, 0.02, batch))
    vx = vehicle.vx
    x0 = np.zeros((batch, NX))
    x0[:, VY] = rng.normal(0.0, 0.05, batch)
    x0[:, R] = kappa * vx + rng.normal(0.0, 0.01, batch)
    x0[:, S], x0[:, D], x0[:, TH] = s, d, th
    x0[:, DELTA] = np.array([vehicle.steady_state_steering(1.0)]) * kappa + rng.normal(
        0.0, 0.005, batch
    )
    theta = np.column_stack(
        (
            rng.uniform(0.5, 2.0, batch),
            rng.uniform(-1.0, 1.0, batch),
            rng.uniform(0.5, 2.0, batch),
            rng.uniform(5.0, 20.0, batch),
            rng.uniform(1.0, 5.0, batch),
            rng.uniform(-1.0, 1.0, batch),
        )
    )
    beyond = rng.uniform(size=batch) < 1.0 / 8.0
    beyond[0] = False
    theta[beyond, 1] = side[beyond] * 2.6
    theta[beyond, 5] = side[beyond] * 2.6
    w = rng.normal(size=(batch, 1))
    return Problem(
        torch.as_tensor(x0, dtype=DTYPE),
        torch.as_tensor(theta, dtype=DTYPE),
        torch.as_tensor(w, dtype=DTYPE),
    )


def _make_mpc(track, horizon: int, **config) -> QPMPC:
    cfg = LaneKeepingConfig(lane_width=LANE_WIDTH, horizon=horizon, layer=LayerConfig(**config))
    return QPMPC(track, config=cfg, parametrization=Parametrization(learnable=LEARNABLE))


def _make_feasible(mpc: QPMPC, problem: Problem, tries: int = 50) -> None:
    """Pull infeasible states toward the centerline (in place) until the batch solves."""
    for _ in range(tries):
        mpc.reset()
        try:
            with torch.no_grad():
                mpc(problem.x0, problem.theta)
            return
        except InfeasibleError as exc:
            b = exc.batch_index
            problem.x0[b, D] *= 0.5
            problem.x0[b, TH] = 0.0
    raise RuntimeError("could not make the benchmark batch feasible")  # pragma: no cover


def finite_difference_grad(mpc: QPMPC, problem: Problem, step: float = FD_STEP) -> torch.Tensor:
    """Central differences of the loss w.r.t. ``theta`` (B, 6), 2 batched calls per column."""
    grad = torch.zeros_like(problem.theta)
    with torch.no_grad():
        for j in range(problem.theta.shape[1]):
            u = []
            for sign in (1.0, -1.0):
                theta = problem.theta.clone()
                theta[:, j] += sign * step
                mpc.reset()
                u.append(mpc(problem.x0, theta).u0)
            grad[:, j] = (problem.w * (u[0] - u[1]) / (2.0 * step)).squeeze(-1)
    return grad


# ------------------------------------------------------------------------------- the layers
class _Layer:
    """A backend under test: ``forward(x0, theta) -> u0`` (B, 1) and ``reset()``."""

    def __init__(
        self, forward: Callable, reset: Callable[[], None], backward_ctx: Callable | None = None
    ):
        self.forward, self.reset = forward, reset
        self.backward_ctx = backward_ctx


class _default_float64:
    """Context: ``torch.get_default_dtype()`` is float64 inside (proxsuite's backward allocates
    its gradients with ``torch.empty`` without a dtype, i.e. float32 otherwise)."""

    def __enter__(self):
        self.old = torch.get_default_dtype()
        torch.set_default_dtype(torch.float64)

    def __exit__(self, *exc):
        torch.set_default_dtype(self.old)


def _condensed(mpc: QPMPC, x0, theta):
    """The condensed QP of a cold ``QPMPC`` call (zero-input rollout), with the layer's own
    compiled problem (so a peer's timing includes exactly our linearization and condensing)."""
    mpc.reset()
    x0, p = mpc.resolve(x0, theta)
    xbar, ubar = mpc.linearization_point(x0, p)
    return mpc.condense(x0, xbar, ubar, p)


def _qpmpc_layer(track, horizon: int, **config) -> _Layer:
    mpc = _make_mpc(track, horizon, **config)
    return _Layer(lambda x0, theta: mpc(x0, theta).u0, mpc.reset)


def _osqp_nn_layer(track, horizon: int, eps: float = OSQP_NN_EPS) -> _Layer:
    from osqp.nn.torch import OSQP

    mpc = _make_mpc(track, horizon)
    n, m = horizon, 3 * horizon
    # Dense patterns in column-major (CSC) order, so that the value vectors line up with the
    # CSC data arrays that osqp.nn.torch's backward returns. P is given in full: its backward
    # returns dP for the full symmetric matrix (``dP_as_triu=False``).
    p_idx = (np.tile(np.arange(n), n), np.repeat(np.arange(n), n))
    a_idx = (np.tile(np.arange(m), n), np.repeat(np.arange(n), m))
    layer = OSQP(p_idx, (n, n), a_idx, (m, n), eps_abs=eps, eps_rel=eps)

    def forward(x0, theta):
        qp = _condensed(mpc, x0, theta)
        batch = x0.shape[0]
        p_val = qp.H.transpose(1, 2).reshape(batch, -1)
        a_val = qp.C.transpose(1, 2).reshape(batch, -1)
        v = layer(p_val, qp.g, a_val, qp.lower, qp.upper)
        return v[:, :1]

    return _Layer(forward, mpc.reset)


def _proxsuite_layer(track, horizon: int) -> _Layer:
    from proxsuite.torch.qplayer import QPFunction

    mpc = _make_mpc(track, horizon)
    layer = QPFunction()  # eps 1e-9 (its default), structural feasibility, no OpenMP

    def forward(x0, theta):
        qp = _condensed(mpc, x0, theta)
        batch, n = qp.g.shape
        a = torch.empty(batch, 0, n, dtype=DTYPE)
        b = torch.empty(batch, 0, dtype=DTYPE)
        with _default_float64():
            v, _, _ = layer(qp.H, qp.g, a, b, qp.C, qp.lower, qp.upper)
        return v[:, :1]

    return _Layer(forward, mpc.reset, _default_float64)


def _qpth_layer(track, horizon: int) -> _Layer:
    from qpth.qp import QPFunction, QPSolvers

    mpc = _make_mpc(track, horizon)

    def forward(x0, theta):
        qp = _condensed(mpc, x0, theta)
        batch, n = qp.g.shape
        fin_u, fin_l = torch.isfinite(qp.upper), torch.isfinite(qp.lower)
        G = torch.cat((qp.C[:, :, :] * fin_u.unsqueeze(-1), -qp.C * fin_l.unsqueeze(-1)), 1)
        h = torch.cat((torch.where(fin_u, qp.upper, 1.0), torch.where(fin_l, -qp.lower, 1.0)), 1)
        e = torch.empty(0, dtype=DTYPE)
        v = QPFunction(verbose=-1, solver=QPSolvers.PDIPM_BATCHED, maxIter=40)(
            qp.H, qp.g, G, h, e, e
        )
        return v[:, :1]

    return _Layer(forward, mpc.reset)


def _make_layer(name: str, track, horizon: int, **options) -> _Layer:
    if name == "kkt":
        return _qpmpc_layer(track, horizon)
    if name in ("kkt-daqp", "kkt-osqp", "kkt-torch"):
        return _qpmpc_layer(track, horizon, solver=name.split("-", 1)[1])
    if name == "qpth":
        return _qpth_layer(track, horizon)
    if name == "cvxpylayers":
        return _qpmpc_layer(track, horizon, diff="cvxpylayers")
    if name == "osqp.nn.torch":
        return _osqp_nn_layer(track, horizon, **options)
    if name == "proxsuite":
        return _proxsuite_layer(track, horizon)
    raise ValueError(f"unknown benchmark backend {name!r}; expected one of {BACKENDS}")


def _qpth_note() -> str | None:
    """None if qpth imports, else why not."""
    try:
        import qpth.qp  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any import failure is a note, not an error
        return (
            f"qpth unavailable ({type(exc).__name__}: {exc}); install it with "
            "pip install --no-deps qpth"
        )
    return None


def plant_step_times(track, steps: int = 300) -> dict:
    """Median time of one :class:`lmpcil.vehicle.NonlinearPlant` step (batch 1, no grad)."""
    from ..vehicle import NonlinearPlant

    plant = NonlinearPlant(VehicleParams(), track)
    x = torch.zeros(1, NX, dtype=DTYPE)
    x[0, D] = 0.5
    xp = plant.initial_state(x)
    u = torch.full((1, 1), 0.01, dtype=DTYPE)
    times = []
    with torch.no_grad():
        for _ in range(steps):
            t0 = time.perf_counter()
            xp = plant.step(xp, u)
            times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times[1:]), "steps": steps}


def kinematic_car_times(track, batch: int = 128, horizon: int = 20, repeats: int = 7) -> dict:
    """Forward + backward of the second instance (:mod:`lmpcil.problems.kinematic_car`,
    ``torch.func`` Jacobians, default configuration), cold start, loss ``sum(u0)`` w.r.t.
    ``(W_d, d_ref)``; seeded states along the track."""
    from ..mpc import LinearizedMPC
    from ..problems.kinematic_car import kinematic_car_problem

    mpc = LinearizedMPC(kinematic_car_problem(track, horizon=horizon))
    g = torch.Generator().manual_seed(batch)
    x0 = torch.zeros(batch, 5, dtype=DTYPE)
    x0[:, 0] = torch.rand(batch, generator=g, dtype=DTYPE) * float(track.length)
    x0[:, 1] = torch.rand(batch, generator=g, dtype=DTYPE) * 2 - 1
    x0[:, 3] = 10 + 4 * torch.rand(batch, generator=g, dtype=DTYPE)
    runtime = {
        "v_ref": torch.full((batch, horizon, 1), 12.0, dtype=DTYPE),
        "a_prev": torch.zeros(batch, 1, dtype=DTYPE),
    }
    fw, bw = [], []
    for i in range(repeats + 1):
        theta = {
            "W_d": torch.ones(batch, dtype=DTYPE, requires_grad=True),
            "d_ref": torch.zeros(batch, dtype=DTYPE, requires_grad=True),
        }
        mpc.reset()
        t0 = time.perf_counter()
        res = mpc(x0, theta, runtime)
        t1 = time.perf_counter()
        res.u0.sum().backward()
        t2 = time.perf_counter()
        if i:  # the first call compiles torch.func's transforms
            fw.append((t1 - t0) * 1e3)
            bw.append((t2 - t1) * 1e3)
    return {
        "forward_ms": statistics.median(fw),
        "backward_ms": statistics.median(bw),
        "repeats": repeats,
    }


def _cvxpylayers_note() -> str | None:
    """None if cvxpylayers imports, else why not (the extra to install)."""
    try:
        import cvxpylayers.torch  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any import failure is a note, not an error
        return (
            f"cvxpylayers unavailable ({type(exc).__name__}: {exc}): pip install "
            "'lmpcil[cvxpylayers]' to measure it"
        )
    return None


def _proxsuite_note() -> str | None:
    """None if proxsuite's torch layer imports, else why not."""
    try:
        import proxsuite.torch.qplayer  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any import failure is a note, not an error
        return f"proxsuite QPLayer unavailable: {type(exc).__name__}: {exc}"
    return None


def _one_call(layer: _Layer, problem: Problem) -> tuple[float, float, torch.Tensor]:
    layer.reset()
    theta = problem.theta.clone().requires_grad_(True)
    t0 = time.perf_counter()
    u0 = layer.forward(problem.x0, theta)
    t1 = time.perf_counter()
    loss = problem.loss(u0)
    if layer.backward_ctx is not None:
        with layer.backward_ctx():
            t2 = time.perf_counter()
            loss.backward()
            t3 = time.perf_counter()
    else:
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
    assert theta.grad is not None  # the loss depends on theta
    return (t1 - t0) * 1e3, (t3 - t2) * 1e3, theta.grad.detach().clone()


def _measure(
    name: str,
    track,
    horizon: int,
    problem: Problem,
    grad_fd: torch.Tensor,
    repeats: int,
    budget_s: float,
) -> dict:
    """Time one backend on one cell; the row's measured keys (``error`` if it failed)."""
    variants: list[dict] = [{}]
    if name == "osqp.nn.torch":
        variants = [{"eps": e} for e in (OSQP_NN_EPS, *OSQP_NN_EPS_FALLBACK)]
    failures = []
    for options in variants:
        try:
            layer = _make_layer(name, track, horizon, **options)
            fw, bw, grad, reps = _time_layer(layer, problem, repeats, budget_s)
        except Exception as exc:  # noqa: BLE001 - a failing peer is a result
            failures.append(f"{options or ''} {type(exc).__name__}: {exc}"[:300].strip())
            continue
        err = float(torch.linalg.norm(grad - grad_fd) / torch.linalg.norm(grad_fd))
        row = {"forward_ms": fw, "backward_ms": bw, "grad_rel_err": err, "repeats": reps, **options}
        if failures:
            row["failed_first"] = failures
        return row
    return {"error": "; ".join(failures)[:800]}


def _time_layer(layer: _Layer, problem: Problem, repeats: int, budget_s: float):
    """Warm-up call, then up to ``repeats`` timed calls within ``budget_s``."""
    fw, bw, grad = _one_call(layer, problem)  # warm-up: imports, layer construction, caches
    per_call = (fw + bw) / 1e3
    reps = max(1, min(repeats, int(budget_s / max(per_call, 1e-9))))
    fws, bws = [], []
    for _ in range(reps):
        fw, bw, grad = _one_call(layer, problem)
        fws.append(fw)
        bws.append(bw)
    return statistics.median(fws), statistics.median(bws), grad, reps


# ---------------------------------------------------------------------------- closed loop
def closed_loop_step_times(track, steps: int = 200, horizon: int = 20) -> dict:
    """Median / p90 of warm-started single-instance ``QPMPC`` calls (RTI) in a closed loop.

    The plant is :class:`lmpcil.vehicle.NonlinearPlant` (Pacejka tires, steering lag); the MPC
    uses the default cost with ``W_N = 1``. Also returns the QPs' linearization data, reused by
    :func:`sparse_vs_condensed`.
    """
    from ..vehicle import NonlinearPlant

    vehicle = VehicleParams()
    mpc = _make_mpc(track, horizon)
    plant = NonlinearPlant(vehicle, track, dt=mpc.config.dt)
    x = torch.zeros(1, NX, dtype=DTYPE)
    x[0, D] = 0.5
    xp = plant.initial_state(x)
    theta = torch.tensor([[1.0, 0.0, 1.0, 1.0, 1.0, 0.0]], dtype=DTYPE)
    times, records, solved_by = [], [], []
    mpc.reset()
    with torch.no_grad():
        for _ in range(steps):
            x = plant.observe(xp)
            p = mpc.parametrization.resolve(theta, 1)
            xbar, ubar = mpc.linearization_point(x, p)  # what the call below linearizes at
            t0 = time.perf_counter()
            res = mpc(x, theta)
            times.append((time.perf_counter() - t0) * 1e3)
            records.append((x.clone(), xbar.clone(), ubar.clone(), res.u.clone()))
            solved_by.append(res.info.solved_by[0])
            xp = plant.step(xp, res.u0)
    warm = times[1:]
    return {
        "median_ms": statistics.median(warm),
        "p90_ms": float(np.percentile(warm, 90)),
        "first_call_ms": times[0],
        "steps": steps,
        "final_d": float(plant.observe(xp)[0, D]),
        "warm_active_set_share": solved_by.count("warm_active_set") / max(len(solved_by), 1),
        "plant": "lmpcil.vehicle.NonlinearPlant",
        "records": records,
        "mpc": mpc,
        "theta": theta,
    }


def _sparse_qp(model: FrenetBicycle, x0, xbar, ubar, p, cfg: LaneKeepingConfig, vehicle):
    """The non-condensed QP (states and inputs as variables) of one linearization, numpy.

    Variables ``w = (x_0..x_N, u_0..u_{N-1})`` (``6 (N+1) + N``); rows: ``x_0 = x0``, the
    ``6 N`` dynamics equalities, then a box row on every variable (lane on ``d_k``, steering
    on ``delta_k``, rate on ``u_k``, infinite elsewhere). Returns ``(P_diag, q, A_data_coo,
    A_rows, A_cols, l, u, shape)``.
    """
    n = cfg.horizon
    x_next, a, bm = model.step_jacobians(xbar, ubar, p["stiffness_scale"])
    c = x_next - (a @ xbar.unsqueeze(-1)).squeeze(-1) - (bm @ ubar.unsqueeze(-1)).squeeze(-1)
    a, bm, c = a[0].numpy(), bm[0].numpy(), c[0].numpy()
    nxv = NX * (n + 1)
    nv = nxv + n
    pd = np.zeros(nv)
    q = np.zeros(nv)
    val = {k: float(v[0]) for k, v in p.items()}
    for k in range(1, n + 1):
        wd, ref = (val["W_d"], val["dbar"]) if k < n else (val["W_N"], val["dbar_N"])
        pd[NX * k + D] = 2.0 * wd
        q[NX * k + D] = -2.0 * wd * ref
        if k < n:
            pd[NX * k + TH] = 2.0 * val["W_th"]
    pd[nxv:] = 2.0 * val["W_dd"]
    rows, cols, data = [], [], []
    for i in range(NX):  # x_0 = x0
        rows.append(i)
        cols.append(i)
        data.append(1.0)
    for k in range(n):  # x_{k+1} - A_k x_k - B_k u_k = c_k
        r0 = NX * (k + 1)
        for i in range(NX):
            rows.append(r0 + i)
            cols.append(NX * (k + 1) + i)
            data.append(1.0)
            for j in range(NX):
                rows.append(r0 + i)
                cols.append(NX * k + j)
                data.append(-a[k, i, j])
            rows.append(r0 + i)
            cols.append(nxv + k)
            data.append(-bm[k, i, 0])
    neq = NX * (n + 1)
    for i in range(nv):
        rows.append(neq + i)
        cols.append(i)
        data.append(1.0)
    lo = np.full(neq + nv, -np.inf)
    up = np.full(neq + nv, np.inf)
    lo[:NX], up[:NX] = x0[0].numpy(), x0[0].numpy()
    lo[NX:neq], up[NX:neq] = c.reshape(-1), c.reshape(-1)
    half = cfg.lane_width / 2.0 - val["lane_margin"]
    for k in range(1, n + 1):
        lo[neq + NX * k + D], up[neq + NX * k + D] = -half, half
        lo[neq + NX * k + DELTA] = -vehicle.delta_max
        up[neq + NX * k + DELTA] = vehicle.delta_max
    lo[neq + nxv :], up[neq + nxv :] = -vehicle.delta_rate_max, vehicle.delta_rate_max
    return (pd, q, np.array(data), np.array(rows), np.array(cols), lo, up, (neq + nv, nv))


def sparse_vs_condensed(closed_loop: dict, eps: float = 1e-6, qps: int = 100) -> dict:
    """OSQP warm update+solve of the sparse vs the condensed QP along the closed loop (N=20).

    The QPs are the first ``qps`` linearizations of :func:`closed_loop_step_times`, solved in
    sequence by one persistent OSQP object per form (``update`` of all values, warm start),
    ``eps_abs = eps_rel = eps``, no polishing. DAQP on the condensed QP for comparison.
    """
    import daqp
    import osqp
    import scipy.sparse as sp

    mpc, theta = closed_loop["mpc"], closed_loop["theta"]
    cfg, vehicle, model = mpc.config, mpc.vehicle, mpc.model
    settings = {
        "verbose": False,
        "polishing": False,
        "warm_starting": True,
        "eps_abs": eps,
        "eps_rel": eps,
        "max_iter": 20000,
    }
    sparse_s, cond_s, daqp_s, assemble_s, cond_build_s, diffs = [], [], [], [], [], []
    sparse_it, cond_it = [], []
    sp_solver: Any = None
    cd_solver: Any = None
    perm = None
    n = cfg.horizon
    lo_c, lo_r = np.tril_indices(n)  # swapped: the upper triangle in column-major order
    ut = (lo_r, lo_c)
    for x0, xbar, ubar, _ in closed_loop["records"][:qps]:
        p = mpc.parametrization.resolve(theta, 1)
        t0 = time.perf_counter()
        pd, q, data, rows, cols, lo, up, shape = _sparse_qp(model, x0, xbar, ubar, p, cfg, vehicle)
        assemble_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        qp = mpc.condense(x0, xbar, ubar, p)
        cond_build_s.append(time.perf_counter() - t0)
        H, g, C = qp.H[0].numpy(), qp.g[0].numpy(), qp.C[0].numpy()
        cl, cu = qp.lower[0].numpy(), qp.upper[0].numpy()
        if sp_solver is None:
            a_csc = sp.csc_matrix((np.arange(1.0, len(data) + 1), (rows, cols)), shape=shape)
            perm = a_csc.data.astype(int) - 1
            sp_solver = osqp.OSQP()
            sp_solver.setup(
                sp.diags(pd, format="csc"),
                q,
                sp.csc_matrix((data[perm], a_csc.indices, a_csc.indptr), shape=shape),
                lo,
                up,
                **settings,
            )
            cd_solver = osqp.OSQP()
            # Dense patterns (explicit zeros kept), as lmpcil.mpc.backends.OSQPBackend sets them up.
            c_rows, c_cols = np.tile(np.arange(3 * n), n), np.repeat(np.arange(n), 3 * n)
            cd_solver.setup(
                sp.csc_matrix((H[ut], ut), shape=(n, n)),
                g,
                sp.csc_matrix((C.T.reshape(-1), (c_rows, c_cols)), shape=(3 * n, n)),
                cl,
                cu,
                **settings,
            )
            res_s, res_c = sp_solver.solve(), cd_solver.solve()
        else:
            t0 = time.perf_counter()
            sp_solver.update(q=q, l=lo, u=up, Ax=data[perm])
            res_s = sp_solver.solve()
            sparse_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            cd_solver.update(
                Px=np.ascontiguousarray(H[ut]),
                q=g,
                Ax=np.ascontiguousarray(C.T.reshape(-1)),
                l=cl,
                u=cu,
            )
            res_c = cd_solver.solve()
            cond_s.append(time.perf_counter() - t0)
            sparse_it.append(res_s.info.iter)
            cond_it.append(res_c.info.iter)
        gd = np.vstack((C, -C))
        t0 = time.perf_counter()
        xd, *_ = daqp.solve(H, g, gd, np.concatenate((cu, -cl)))
        daqp_s.append(time.perf_counter() - t0)
        u_sparse = res_s.x[NX * (n + 1) :]
        diffs.append(
            max(
                float(np.abs(u_sparse - res_c.x).max()),
                float(np.abs(np.asarray(xd) - res_c.x).max()),
            )
        )
    return {
        "sparse_vars": int(shape[1]),
        "sparse_rows": int(shape[0]),
        "condensed_vars": n,
        "condensed_rows": 3 * n,
        "sparse_solve_ms": 1e3 * statistics.median(sparse_s),
        "condensed_solve_ms": 1e3 * statistics.median(cond_s),
        "condensed_daqp_ms": 1e3 * statistics.median(daqp_s),
        "sparse_osqp_iters": statistics.median(sparse_it),
        "condensed_osqp_iters": statistics.median(cond_it),
        "sparse_assembly_ms_numpy_loops": 1e3 * statistics.median(assemble_s),
        "condense_torch_ms": 1e3 * statistics.median(cond_build_s),
        "max_solution_diff": max(diffs),
        "qps": len(cond_s),
        "eps": eps,
    }


# ------------------------------------------------------------------------------- the driver
def _machine() -> dict:
    import osqp

    info = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "osqp": osqp.__version__,
    }
    for mod in ("cvxpylayers", "cvxpy", "proxsuite", "daqp"):
        try:
            info[mod] = getattr(__import__(mod), "__version__", "?")
        except Exception:  # noqa: BLE001
            info[mod] = None
    return info


def training_step_times(
    track,
    diffs: Sequence[str] = ("kkt", "cvxpylayers"),
    batch: int = 10,
    steps: int = 100,
    t_start: int = 50,
    repeats: int = 2,
) -> list[dict]:
    """Time one MPC-BCO training step (closed-loop rollout + BPTT + Adam) per backward method.

    Batch ``batch`` windows of ``steps`` steps (the paper's 10 s at 0.1 s), BPTT from
    ``t_start`` (5 s), static cost head, the Pacejka plant with the MPC model's Jacobians for
    the simulator gradient (``gradient="model"``, the experiments' default).
    """
    from ..learning import MPCPolicyNet, StaticHead, imitation_loss, rollout
    from ..vehicle import FrenetBicycle, NonlinearPlant

    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    model = FrenetBicycle(vehicle, track)
    problem = make_problem(track, batch, seed=7)
    x0 = problem.x0.clone()
    x0[:, D] = x0[:, D].clamp(-1.0, 1.0)
    x0[:, TH] = 0.0
    d_ref = torch.full((batch, steps + 1), -0.3, dtype=DTYPE)
    rows = []
    for diff in diffs:
        mpc = QPMPC(
            track, vehicle, LaneKeepingConfig(lane_width=LANE_WIDTH, layer=LayerConfig(diff=diff))
        )
        policy = MPCPolicyNet(StaticHead(LANE_WIDTH), mpc, track)
        opt = torch.optim.Adam(policy.parameters(), lr=0.05)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            opt.zero_grad()
            loss = imitation_loss(
                rollout(policy, plant, x0, steps, t_start, "model", model), d_ref, t_start
            )
            loss.backward()
            opt.step()
            times.append(time.perf_counter() - t0)
        rows.append(
            {
                "backend": f"train-step-{diff}",
                "batch": batch,
                "horizon": 20,
                "forward_ms": None,
                "backward_ms": None,
                "grad_rel_err": None,
                "step_ms": 1e3 * float(np.median(times)),
                "rollout_steps": steps,
                "bptt_from_step": t_start,
                "repeats": repeats,
            }
        )
    return rows


def run_benchmark(
    out: str | Path,
    batches: Sequence[int] = (1, 10, 128, 1024),
    horizons: Sequence[int] = (10, 20, 40),
    repeats: int = 15,
    backends: Sequence[str] = BACKENDS,
    progress: bool = True,
    quick: bool = False,
    seed: int = 0,
    budget_s: float = CELL_BUDGET_S,
    closed_loop_steps: int = 200,
    train_steps: int = 100,
) -> list[dict]:
    """Run the benchmark grid and write the rows (a JSON list) to ``out``.

    Parameters
    ----------
    out : path
        JSON file of rows (see the module docstring); ``<out>.meta.json`` gets the metadata
        (machine, versions, thread count, notes).
    batches, horizons : sequences of int
        The grid (every pair is measured for every backend).
    repeats : int
        Maximal timed repeats per cell (median reported); fewer when a call is slow, so that a
        cell stays within about ``budget_s`` seconds. One untimed warm-up call precedes them.
    backends : sequence of str
        Subset of :data:`BACKENDS`. ``proxsuite`` is skipped (with a note) if not importable.
    progress : bool
        Show a tqdm progress bar.
    quick : bool
        Reduced grid for smoke use: batches (1, 10), horizons (10, 20), 2 repeats, 30
        closed-loop steps, training steps of 20 steps.
    train_steps : int
        Rollout length of the timed MPC-BCO training steps (kkt and cvxpylayers rows,
        ``backend = "train-step-..."``; the paper's T = 10 s is 100).

    Returns
    -------
    list of dict
        The rows, also written to ``out``. ``torch.set_num_threads(1)`` holds during the run
        (the ops are tiny; more threads only add overhead) and is restored afterwards.
    """
    from tqdm.auto import tqdm

    from ..road import paper_track

    if quick:
        batches = tuple(b for b in batches if b <= 10) or (1,)
        horizons = tuple(h for h in horizons if h <= 20) or (10,)
        repeats = min(repeats, 2)
        closed_loop_steps = min(closed_loop_steps, 30)
        budget_s = min(budget_s, 2.0)
    notes = [
        f"osqp.nn.torch: if it raises at eps {OSQP_NN_EPS} (it ignores max_iter), it is "
        f"retried at {OSQP_NN_EPS_FALLBACK}; the row's 'eps' is the one measured",
        "forward_ms includes linearization and condensing; every forward is a cold start "
        "(reset before each repeat)",
        "torch.set_num_threads(1) during the run",
        f"grad_fd: central differences, step {FD_STEP}, of the kkt pipeline with the "
        f"{REF_SOLVER} forward (exact active set, polished to round-off)",
        f"osqp.nn.torch: eps_abs = eps_rel = {OSQP_NN_EPS}, joblib threads "
        f"(n_jobs = cpu_count = {os.cpu_count()})",
    ]
    backends = list(backends)
    optional = {
        "cvxpylayers": (_cvxpylayers_note, "cvxpylayers: diffcp with Clarabel, dense mode"),
        "qpth": (
            _qpth_note,
            "qpth: QPFunction(PDIPM_BATCHED, maxIter 40), fed the same "
            "condensed QP as G v <= h (infinite bounds as 0 v <= 1)",
        ),
        "proxsuite": (
            _proxsuite_note,
            "proxsuite: QPFunction defaults (eps 1e-9, omp_parallel "
            "False); its backward runs with torch default dtype float64 (it allocates "
            "gradients without a dtype)",
        ),
    }
    for name, (missing, used) in optional.items():  # optional peers: measured, or a note why not
        if name in backends:
            why = missing()
            if why is not None:
                backends.remove(name)
            notes.append(used if why is None else why)
    track = paper_track()
    old_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows: list[dict] = []
    cells = [(b, n) for n in horizons for b in batches]
    bar = tqdm(
        total=len(cells) * (len(backends) + 1) + 1, disable=not progress, desc="lmpcil bench"
    )
    try:
        for batch, horizon in cells:
            problem = make_problem(track, batch, seed=seed + 1000 * horizon + batch)
            ref = _make_mpc(track, horizon, solver=REF_SOLVER)
            _make_feasible(ref, problem)
            bar.set_postfix_str(f"B={batch} N={horizon} finite differences")
            grad_fd = finite_difference_grad(ref, problem)
            ref.reset()
            with torch.no_grad():
                res = ref(problem.x0, problem.theta)
            n_active = int(res.info.active_lane.any(-1).sum())
            n_sat = int((res.u0.abs() >= ref.vehicle.delta_rate_max - 1e-9).sum())
            bar.update(1)
            for name in backends:
                bar.set_postfix_str(f"B={batch} N={horizon} {name}")
                row = {
                    "backend": name,
                    "batch": batch,
                    "horizon": horizon,
                    "forward_ms": None,
                    "backward_ms": None,
                    "grad_rel_err": None,
                    "repeats": 0,
                    "n_active_lane": n_active,
                    "n_rate_saturated_u0": n_sat,
                    "grad_fd_norm": float(torch.linalg.norm(grad_fd)),
                }
                row.update(_measure(name, track, horizon, problem, grad_fd, repeats, budget_s))
                rows.append(row)
                bar.update(1)
        bar.set_postfix_str("closed loop")
        cl = closed_loop_step_times(track, steps=closed_loop_steps)
        rows.append(
            {
                "backend": "kkt-closed-loop-step",
                "batch": 1,
                "horizon": 20,
                "forward_ms": cl["median_ms"],
                "backward_ms": None,
                "grad_rel_err": None,
                "p90_ms": cl["p90_ms"],
                "first_call_ms": cl["first_call_ms"],
                "steps": cl["steps"],
                "plant": cl["plant"],
                "final_d": cl["final_d"],
                "warm_active_set_share": cl["warm_active_set_share"],
                "repeats": cl["steps"] - 1,
            }
        )
        ps = plant_step_times(track, steps=max(closed_loop_steps, 30))
        rows.append(
            {
                "backend": "plant-step",
                "batch": 1,
                "horizon": None,
                "forward_ms": ps["median_ms"],
                "backward_ms": None,
                "grad_rel_err": None,
                "plant": "lmpcil.vehicle.NonlinearPlant",
                "repeats": ps["steps"] - 1,
            }
        )
        kc_batch = max(b for b in batches)
        kc_batch = 128 if 128 in batches else kc_batch
        kc = kinematic_car_times(track, batch=kc_batch, repeats=min(repeats, 7))
        rows.append(
            {
                "backend": "kinematic-car",
                "batch": kc_batch,
                "horizon": 20,
                "grad_rel_err": None,
                **kc,
            }
        )
        svc = sparse_vs_condensed(cl, qps=min(100, closed_loop_steps))
        rows.append(
            {
                "backend": "osqp-sparse-vs-condensed",
                "batch": 1,
                "horizon": 20,
                "forward_ms": svc["condensed_solve_ms"],
                "backward_ms": None,
                "grad_rel_err": None,
                "repeats": svc["qps"],
                **svc,
            }
        )
        bar.update(1)
        bar.set_postfix_str("training step")
        steps = min(train_steps, 20) if quick else train_steps
        rows.extend(
            training_step_times(
                track,
                diffs=("kkt", "cvxpylayers") if _cvxpylayers_note() is None else ("kkt",),
                steps=steps,
                t_start=steps // 2,
                repeats=1 if quick else 2,
            )
        )
    finally:
        bar.close()
        torch.set_num_threads(old_threads)
    machine = f"{platform.machine()} {os.cpu_count()} cpus, {platform.system()}"
    for row in rows:
        row.update(torch_threads=1, machine=machine)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, rows, indent=1)
    meta = {
        "machine": _machine(),
        "torch_threads": 1,
        "restored_torch_threads": old_threads,
        "seed": seed,
        "repeats_max": repeats,
        "cell_budget_s": budget_s,
        "backends": list(backends),
        "lane_width": LANE_WIDTH,
        "learnable": LEARNABLE,
        "notes": notes,
    }
    write_json(out.with_name(out.name + ".meta.json"), meta, indent=1)
    return rows


# ------------------------------------------------------------------------------- the summary
def _fmt(x, digits: int = 3) -> str:
    return fmt(x, digits)


def _cell(rows, backend, batch, horizon):
    for r in rows:
        if r["backend"] == backend and r["batch"] == batch and r["horizon"] == horizon:
            return r
    return None


def _total(r) -> float | None:
    if r is None or r.get("forward_ms") is None or r.get("backward_ms") is None:
        return None
    return r["forward_ms"] + r["backward_ms"]


def summarize(rows: list[dict]) -> str:
    """Markdown table of the rows plus the headline ratios (batch 128, N = 20)."""
    lines = [
        "| backend | batch | N | forward ms | backward ms | fwd+bwd ms | grad rel. err | "
        "repeats | active-lane elems |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    grid = [r for r in rows if r["backend"] in BACKENDS]
    grid.sort(key=lambda r: (r["horizon"], r["batch"], BACKENDS.index(r["backend"])))
    for r in grid:
        total = _total(r)
        err = r.get("error")
        label = r["backend"] + (f" (eps {r['eps']:g})" if "eps" in r else "")
        lines.append(
            f"| {label} | {r['batch']} | {r['horizon']} | {_fmt(r['forward_ms'])} | "
            f"{_fmt(r['backward_ms'])} | {_fmt(total)} | "
            f"{_fmt(r['grad_rel_err'], 2) if not err else 'error: ' + err[:60]} | "
            f"{r.get('repeats', '-')} | {r.get('n_active_lane', '-')} |"
        )
    out = ["\n".join(lines), ""]
    batches = sorted({r["batch"] for r in grid})
    horizons = sorted({r["horizon"] for r in grid})
    bh = (128 if 128 in batches else max(batches)) if batches else None
    nh = 20 if 20 in horizons else (horizons[-1] if horizons else None)
    if bh is not None:
        kkt = _cell(rows, "kkt", bh, nh)
        kt = _total(kkt)
        out.append(f"Headline (batch {bh}, N = {nh}):")
        for peer in (
            "cvxpylayers",
            "osqp.nn.torch",
            "proxsuite",
            "qpth",
            "kkt-daqp",
            "kkt-osqp",
            "kkt-torch",
        ):
            pr = _cell(rows, peer, bh, nh)
            pt = _total(pr)
            if pt is not None and kt:
                eps = f" at eps {pr['eps']:g}" if "eps" in pr else ""
                out.append(
                    f"- (forward+backward) {peer}{eps} / kkt: {pt / kt:.2f}x "
                    f"({pt:.1f} ms vs {kt:.1f} ms)"
                )
            elif pr is not None and pr.get("error"):
                out.append(f"- {peer} failed: {pr['error'][:120]}")
        if kkt is not None and kkt.get("grad_rel_err") is not None:
            out.append(f"- kkt grad_rel_err: {kkt['grad_rel_err']:.2g}")
        big = max(batches)
        if big > bh:
            for name in ("kkt", "kkt-torch"):
                a, b = _total(_cell(rows, name, bh, nh)), _total(_cell(rows, name, big, nh))
                if a and b:
                    out.append(
                        f"- {name} per element: batch {big} {1e3 * b / big:.1f} us vs "
                        f"batch {bh} {1e3 * a / bh:.1f} us"
                    )
        out.append(f"- forward+backward vs N at batch {bh}:")
        for name in ("kkt", "kkt-daqp", "cvxpylayers", "osqp.nn.torch", "proxsuite"):
            ts = [(n, t) for n in horizons if (t := _total(_cell(rows, name, bh, n))) is not None]
            if len(ts) >= 2:
                (n0, t0), (n1, t1) = ts[0], ts[-1]
                slope = math.log(t1 / t0) / math.log(n1 / n0)
                pts = ", ".join(f"N={n}: {t:.1f} ms" for n, t in ts)
                out.append(f"  - {name}: {pts} (log-log slope {slope:.2f}; 1 = linear)")
    cl = next((r for r in rows if r["backend"] == "kkt-closed-loop-step"), None)
    if cl is not None:
        warm = cl.get("warm_active_set_share")
        out.append(
            f"- closed-loop step (kkt, B=1, N=20, warm RTI, no_grad): median "
            f"{cl['forward_ms']:.2f} ms, p90 {cl['p90_ms']:.2f} ms over {cl['steps']} "
            f"steps (first call {cl['first_call_ms']:.1f} ms)"
            + (
                f"; solved by the shifted active set alone: {100 * warm:.0f}% of steps"
                if warm is not None
                else ""
            )
        )
    kc = next((r for r in rows if r["backend"] == "kinematic-car"), None)
    if kc is not None:
        out.append(
            f"- second instance (kinematic car, torch.func Jacobians, B={kc['batch']}, "
            f"N={kc['horizon']}): forward {kc['forward_ms']:.1f} ms + backward "
            f"{kc['backward_ms']:.1f} ms"
        )
    ps = next((r for r in rows if r["backend"] == "plant-step"), None)
    if ps is not None:
        out.append(f"- plant step (NonlinearPlant, B=1, no_grad): median {ps['forward_ms']:.2f} ms")
    svc = next((r for r in rows if r["backend"] == "osqp-sparse-vs-condensed"), None)
    if svc is not None:
        ratio = svc["sparse_solve_ms"] / svc["condensed_solve_ms"]
        out.append(
            f"- single QP N=20, OSQP warm update+solve (eps {svc['eps']:g}): sparse "
            f"({svc['sparse_vars']} vars, {svc['sparse_rows']} rows) "
            f"{svc['sparse_solve_ms']:.3f} ms ({svc['sparse_osqp_iters']:g} iters) vs condensed "
            f"({svc['condensed_vars']} vars, {svc['condensed_rows']} rows) "
            f"{svc['condensed_solve_ms']:.3f} ms ({svc['condensed_osqp_iters']:g} iters; "
            f"{ratio:.1f}x); DAQP condensed {svc['condensed_daqp_ms']:.3f} ms; torch condensing "
            f"{svc['condense_torch_ms']:.2f} ms; max solution diff "
            f"{svc['max_solution_diff']:.1e}"
        )
    steps = {r["backend"]: r for r in rows if r["backend"].startswith("train-step-")}
    if steps:
        parts = [f"{k[len('train-step-') :]} {r['step_ms'] / 1e3:.2f} s" for k, r in steps.items()]
        first = next(iter(steps.values()))
        line = (
            f"- MPC-BCO training step (batch {first['batch']}, T = {first['rollout_steps']}, "
            f"BPTT from step {first['bptt_from_step']}): " + ", ".join(parts)
        )
        if "train-step-kkt" in steps and "train-step-cvxpylayers" in steps:
            ratio = steps["train-step-cvxpylayers"]["step_ms"] / steps["train-step-kkt"]["step_ms"]
            line += f" (cvxpylayers / kkt: {ratio:.1f}x)"
        out.append(line)
    return "\n".join(out)
