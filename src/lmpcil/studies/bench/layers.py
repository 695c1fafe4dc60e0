"""The layers compared (ours with each forward solver, cvxpylayers, ``osqp.nn.torch``,
proxsuite's QPLayer, qpth, all fed the same condensed QP), why an optional one is missing,
and how one call of a layer is timed.
"""

from __future__ import annotations

import importlib
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from ...mpc.validate import DTYPE
from ...problems.lane_keeping import QPMPC
from .problem import BACKENDS, Problem, _make_mpc

OSQP_NN_EPS = 1e-7


# osqp.nn.torch ignores its max_iter argument (it never passes it to setup), so OSQP stops at
# its default 4000 iterations and the layer raises on the harder instances: retry looser.
OSQP_NN_EPS_FALLBACK = (1e-6, 1e-5)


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


def _missing(module: str, label: str, install: str) -> str | None:
    """None if ``module`` imports, else a note saying why not and how to install it."""
    try:
        importlib.import_module(module)
    except Exception as exc:  # noqa: BLE001 - any import failure is a note, not an error
        return f"{label} unavailable ({type(exc).__name__}: {exc}); {install}"
    return None


def _qpth_note() -> str | None:
    return _missing("qpth.qp", "qpth", "install it with pip install --no-deps qpth")


def _cvxpylayers_note() -> str | None:
    return _missing("cvxpylayers.torch", "cvxpylayers", "pip install 'lmpcil[cvxpylayers]'")


def _proxsuite_note() -> str | None:
    return _missing("proxsuite.torch.qplayer", "proxsuite QPLayer", "pip install 'lmpcil[peers]'")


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


__all__ = [
    "OSQP_NN_EPS",
    "OSQP_NN_EPS_FALLBACK",
]
