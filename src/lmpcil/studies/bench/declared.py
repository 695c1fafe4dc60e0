"""The benchmark's rows for problems a user declares, and for the whole-map gradient options.

* ``declared-step``: a warm closed-loop step (batch 1, real-time iteration, no gradient) of a
  declared 2-state pendulum and of the kinematic car (:mod:`lmpcil.problems.kinematic_car`),
  each with CasADi-evaluated Jacobians (``jacobians="casadi"``, the default where CasADi is
  installed) and with :mod:`torch.func` (``jacobians="torch"``), and the CasADi NLP layer
  (:class:`~lmpcil.mpc.nlp.NLPMPC`, IPOPT, warm) of the same declaration as the reference.
  The plant is the declared model itself.
* ``declared-fwd-bwd``: forward + backward of both declared problems at batch 1 and 128, cold.
* ``grad-*``: the paper's problem (batch 128, N 20) with ``grad="qp"`` and ``grad="map"``, in
  the real-time iteration and in converged SQP: forward + backward time and the gradient's
  relative error against central differences of the layer's own output (the map the call
  computes), and, for SQP, against the NLP layer's exact gradient; the same errors for the two
  declared problems (batch 8).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np
import torch

from ...mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Parameter,
    Parametrization,
)
from ...mpc.validate import DTYPE


def bench_pendulum(horizon: int = 20) -> MPCProblem:
    """A damped pendulum with a torque limit, tracking a learnable angle ``target``; the
    damping is a declared parameter (fixed by default, learnable in the whole-map rows)."""

    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) - p["damping"] * om + tau])

    return MPCProblem(
        name="pendulum",
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=horizon,
        cost=(
            LSQ("angle", states=("th",), weight=1.0, reference="target", stages=slice(1, None)),
            LSQ("rate", states=("om",), weight=0.1, stages=slice(1, None)),
            LSQ("torque", inputs=("tau",), weight=0.05),
        ),
        constraints=(Box("limit", inputs=("tau",), lower=-1.5, upper=1.5),),
        parameters=(
            Parameter("target", 0.0, kind="learnable", doc="angle to hold [rad]"),
            Parameter("damping", 0.2, doc="viscous damping [1/s]"),
        ),
    )


class _Case:
    """One declared problem: a layer factory, seeded states and parameters, a loss."""

    def __init__(self, name: str, problem: MPCProblem, x0_fn, theta_fn, runtime_fn):
        self.name, self.problem = name, problem
        self.x0, self.theta, self.runtime = x0_fn, theta_fn, runtime_fn

    def layer(self, parametrization=None, **config) -> LinearizedMPC:
        return LinearizedMPC(self.problem, LayerConfig(**config), parametrization)


def _cases(track, horizon: int = 20) -> list[_Case]:
    def pend_x0(b, g):
        return torch.stack(
            (
                1.2 * (2 * torch.rand(b, generator=g, dtype=DTYPE) - 1),
                0.5 * (2 * torch.rand(b, generator=g, dtype=DTYPE) - 1),
            ),
            dim=1,
        )

    def car_x0(b, g):
        x0 = torch.zeros(b, 5, dtype=DTYPE)
        x0[:, 0] = torch.rand(b, generator=g, dtype=DTYPE) * float(track.length)
        x0[:, 1] = torch.rand(b, generator=g, dtype=DTYPE) * 2 - 1
        x0[:, 3] = 10 + 4 * torch.rand(b, generator=g, dtype=DTYPE)
        return x0

    def car_runtime(b):
        return {
            "v_ref": torch.full((b, horizon, 1), 12.0, dtype=DTYPE),
            "a_prev": torch.zeros(b, 1, dtype=DTYPE),
        }

    from ...problems.kinematic_car import kinematic_car_problem

    return [
        _Case(
            "pendulum",
            bench_pendulum(horizon),
            pend_x0,
            lambda b: torch.full((b, 1), 0.3, dtype=DTYPE),
            lambda b: None,
        ),
        _Case(
            "kinematic-car",
            kinematic_car_problem(track, horizon=horizon),
            car_x0,
            lambda b: torch.tensor([[1.0, 0.3]], dtype=DTYPE).expand(b, 2).clone(),
            car_runtime,
        ),
    ]


def _closed_loop(call, step, x0, steps: int) -> dict:
    """Median / p90 of ``call(x, warm) -> result`` along ``x <- step(x, result.u0)``."""
    times, warm, x = [], None, x0
    with torch.no_grad():
        for _ in range(steps):
            t0 = time.perf_counter()
            res = call(x, warm)
            times.append((time.perf_counter() - t0) * 1e3)
            warm, x = res, step(x, res.u0)
    rest = times[1:]
    return {
        "median_ms": statistics.median(rest),
        "p90_ms": float(np.percentile(rest, 90)),
        "first_call_ms": times[0],
        "steps": steps,
    }


def declared_step_times(track, steps: int = 200) -> list[dict]:
    """``declared-step`` rows (see the module docstring)."""
    from ...mpc.native import casadi_available

    rows = []
    for case in _cases(track):
        x0 = case.x0(1, torch.Generator().manual_seed(5))
        theta, runtime = case.theta(1), case.runtime(1)
        plant = case.layer(jacobians="torch")  # the declared model steps the closed loop
        p = plant.parametrization.resolve(theta, 1, runtime)

        def step(x, u, plant=plant, p=p):
            return plant.problem.dynamics(x, u, p)

        callers: list[tuple[str, Any, int, dict]] = [
            (jac, case.layer(jacobians=jac), steps, {})
            for jac in (["casadi", "torch"] if casadi_available() else ["torch"])
        ]
        if casadi_available():
            from ...mpc.nlp import NLPMPC

            nlp_steps = max(steps // 4, 10)  # IPOPT per step: a shorter loop
            callers.append(
                ("nlp", NLPMPC(case.problem), nlp_steps, {"solver": "NLPMPC (IPOPT, warm)"})
            )
        for label, layer, count, extra in callers:

            def call(x, warm, layer=layer, theta=theta, runtime=runtime):
                return layer(x, theta, runtime, warm=warm)

            rows.append(
                {
                    "backend": f"declared-step-{case.name}-{label}",
                    "batch": 1,
                    "horizon": 20,
                    **extra,
                    **_closed_loop(call, step, x0, count),
                }
            )
    for row in rows:
        row.update(
            forward_ms=row["median_ms"], backward_ms=None, grad_rel_err=None, repeats=row["steps"]
        )
    return rows


def _fwd_bwd(mpc, x0, theta, runtime, repeats: int) -> tuple[float, float]:
    fw, bw = [], []
    for i in range(repeats + 1):
        th = theta.clone().requires_grad_(True)
        t0 = time.perf_counter()
        res = mpc(x0, th, runtime)
        t1 = time.perf_counter()
        res.u0.sum().backward()
        t2 = time.perf_counter()
        if i:  # the first call builds CasADi's mapped functions / torch.func's transforms
            fw.append((t1 - t0) * 1e3)
            bw.append((t2 - t1) * 1e3)
    return statistics.median(fw), statistics.median(bw)


def declared_fwd_bwd_times(
    track, batches=(1, 128), repeats: int = 7, jacobians=("auto",)
) -> list[dict]:
    """``declared-fwd-bwd`` rows: cold forward + backward of ``sum(u0)`` w.r.t. the learnable
    cost parameters."""
    rows = []
    for case in _cases(track):
        for batch in batches:
            g = torch.Generator().manual_seed(batch)
            x0, theta, runtime = case.x0(batch, g), case.theta(batch), case.runtime(batch)
            for jac in jacobians:
                mpc = case.layer(jacobians=jac)
                f, b = _fwd_bwd(mpc, x0, theta, runtime, repeats)
                rows.append(
                    {
                        "backend": f"declared-fwd-bwd-{case.name}-{jac}",
                        "batch": batch,
                        "horizon": 20,
                        "forward_ms": f,
                        "backward_ms": b,
                        "grad_rel_err": None,
                        "repeats": repeats,
                    }
                )
    return rows


def _layer_fd(call, x0, theta, eps: float = 1e-6) -> torch.Tensor:
    """Central differences of ``call(x0, theta) -> loss (B,)`` in every column of ``theta``
    then of ``x0``, ``(B, P + nx)`` (the elements of a batch are independent, so one pass per
    column serves all)."""
    p = theta.shape[1]
    out = torch.zeros(theta.shape[0], p + x0.shape[1], dtype=theta.dtype)
    with torch.no_grad():
        for j in range(out.shape[1]):
            et, ex = torch.zeros_like(theta), torch.zeros_like(x0)
            if j < p:
                et[:, j] = eps
            else:
                ex[:, j - p] = eps
            out[:, j] = (call(x0 + ex, theta + et) - call(x0 - ex, theta - et)) / (2 * eps)
    return out


def _grad(loss, x0, theta) -> torch.Tensor:
    """``d loss.sum() / d(theta, x0)``, ``(B, P + nx)``, for ``loss(x0, theta) -> (B,)``."""
    th, xr = theta.clone().requires_grad_(True), x0.clone().requires_grad_(True)
    gt, gx = torch.autograd.grad(loss(xr, th).sum(), (th, xr))
    return torch.cat((gt, gx), dim=1)


def _rel(g: torch.Tensor, ref: torch.Tensor) -> float:
    return float(((g - ref).norm(dim=1) / ref.norm(dim=1).clamp(min=1e-300)).max())


def whole_map_rows(track, batch: int = 128, repeats: int = 5, small_batch: int = 8) -> list[dict]:
    """``grad-*`` rows (see the module docstring)."""
    from ...mpc.native import casadi_available
    from ...problems.lane_keeping import QPMPC, LaneKeepingConfig
    from .problem import LANE_WIDTH, make_problem

    rows = []
    problem = make_problem(track, batch, seed=20)
    w = torch.randn(batch, 20, 1, generator=torch.Generator().manual_seed(9), dtype=DTYPE)
    nlp_grad = None
    for sqp in (False, True):
        for mode in ("qp", "map"):
            cfg: dict[str, Any] = {"sqp_iters": 50, "sqp_tol": 1e-11} if sqp else {}
            mpc = QPMPC(
                track,
                config=LaneKeepingConfig(
                    lane_width=LANE_WIDTH, layer=LayerConfig(grad=mode, **cfg)
                ),
            )
            theta = problem.theta[:, : len(mpc.parametrization.learnable)].contiguous()

            def loss(res):
                return (res.u * w).sum(dim=(1, 2))

            fw, bw = [], []
            grad = torch.zeros(0)
            for i in range(repeats + 1):
                th = theta.clone().requires_grad_(True)
                t0 = time.perf_counter()
                res = mpc(problem.x0, th)
                t1 = time.perf_counter()
                (grad,) = torch.autograd.grad(loss(res).sum(), th)
                t2 = time.perf_counter()
                if i:
                    fw.append((t1 - t0) * 1e3)
                    bw.append((t2 - t1) * 1e3)
            full = _grad(lambda x, t, mpc=mpc: loss(mpc(x, t)), problem.x0, theta)
            fd = _layer_fd(lambda x, t, mpc=mpc: loss(mpc(x, t)), problem.x0, theta)
            row = {
                "backend": f"grad-{mode}-{'sqp' if sqp else 'rti'}",
                "batch": batch,
                "horizon": 20,
                "forward_ms": statistics.median(fw),
                "backward_ms": statistics.median(bw),
                "grad_rel_err": _rel(full, fd),
                "grad_rel_err_vs": "central differences of the layer's output, d/d(theta, x0)",
                "repeats": repeats,
                "n_active_lane": int(res.info.active_lane.any(-1).sum()),
            }
            if sqp and casadi_available():
                if nlp_grad is None:
                    from ...problems.lane_keeping import LaneKeepingNLP

                    nlp = LaneKeepingNLP(track, config=LaneKeepingConfig(lane_width=LANE_WIDTH))
                    nlp_grad = _grad(lambda x, t, m=nlp: loss(m(x, t)), problem.x0, theta)
                row["grad_rel_err_vs_nlp"] = _rel(full, nlp_grad)
            rows.append(row)
    # the declared problems, with a parameter inside the model learnable (pendulum: damping)
    for case in _cases(track):
        par = Parametrization(learnable=("target", "damping")) if case.name == "pendulum" else None
        g = torch.Generator().manual_seed(3)
        x0, runtime = case.x0(small_batch, g), case.runtime(small_batch)
        theta = case.theta(small_batch)
        if par is not None:
            theta = torch.cat((theta, torch.full((small_batch, 1), 0.2, dtype=DTYPE)), dim=1)
        for sqp in (False, True):
            for mode in ("qp", "map"):
                opts: dict[str, Any] = {"sqp_iters": 50, "sqp_tol": 1e-11} if sqp else {}
                layer = case.layer(par, grad=mode, **opts)
                wu = torch.randn(small_batch, 20, case.problem.nu, generator=g, dtype=DTYPE)

                def small_loss(res, wu=wu):
                    return (res.u * wu).sum(dim=(1, 2))

                grad = _grad(
                    lambda x, t, m=layer, f=small_loss, r=runtime: f(m(x, t, r)), x0, theta
                )
                fd = _layer_fd(
                    lambda x, t, m=layer, f=small_loss, r=runtime: f(m(x, t, r)), x0, theta
                )
                rows.append(
                    {
                        "backend": f"grad-{mode}-{'sqp' if sqp else 'rti'}-{case.name}",
                        "batch": small_batch,
                        "horizon": 20,
                        "forward_ms": None,
                        "backward_ms": None,
                        "grad_rel_err": _rel(grad, fd),
                        "grad_rel_err_vs": "central differences of the layer's output, "
                        "d/d(theta, x0)",
                        "learnable": list(layer.parametrization.learnable),
                        "repeats": 1,
                    }
                )
    return rows


__all__ = [
    "bench_pendulum",
    "declared_fwd_bwd_times",
    "declared_step_times",
    "whole_map_rows",
]
