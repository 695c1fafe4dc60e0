"""The benchmark's rows for problems a user declares, and for the whole-map gradient options.

* ``declared-step``: a warm closed-loop step (batch 1, real-time iteration, no gradient) of a
  declared 2-state pendulum and of the kinematic car (:mod:`lmpcil.problems.kinematic_car`),
  each with CasADi-evaluated Jacobians (``jacobians="casadi"``, the default where CasADi is
  installed) and with :mod:`torch.func` (``jacobians="torch"``), and the CasADi NLP layer
  (:class:`~lmpcil.mpc.nlp.NLPMPC`, IPOPT, warm) of the same declaration as the reference.
  The plant is the declared model itself.
* ``declared-fwd-bwd``: forward + backward of the declared problems at batch 1 and 128, cold:
  the two above and three more of a user's kind: an underactuated cart-pole (4 states, one
  force, N 25, a force limit and a rail on the cart position; :func:`bench_cartpole`) and a
  planar car passing two circular obstacles (4 states, N 30, one nonlinear clearance row per
  obstacle and stage, the centres runtime parameters; :func:`bench_obstacles`), the obstacles
  hard (``obstacles-hard``) and soft (``obstacles-soft``, the same rows with slack). Every row
  carries ``us_per_element_stage`` (forward + backward per batch element and stage of the
  horizon, in microseconds, comparable across horizons and with the paper model's grid row),
  the soft obstacle row ``soft_over_hard`` (its forward + backward over the hard row's, same
  run, batch and Jacobians).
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
    Nonlinear,
    Parameter,
    Parametrization,
)
from ...mpc.ops import NUMPY_OPS, TORCH_OPS, numpy_fast_path, to_numpy
from ...mpc.problem import rk4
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


# the cart-pole: cart 1 kg, pole 0.1 kg at 0.5 m, th = 0 upright
CART_MASS, POLE_MASS, POLE_LENGTH, GRAVITY = 1.0, 0.1, 0.5, 9.81
FORCE_MAX, RAIL = 8.0, 0.5  # N, m
# 25 steps of 0.05 s: at 0.1 s the open-loop growth of the pole over the horizon (e^(4.65 t))
# leaves the condensed QP so ill-conditioned that the layer's answer carries noise near 1e-6
CARTPOLE_DT = 0.05
# an LQR gain of the upright linearization (Q = diag(1, 1, 0.1, 0.1), R = 0.01), rounded
CARTPOLE_GAIN = (10.0, 59.7, 10.5, 13.4)


def cartpole_ode(x, u, p, mx):
    """The cart-pole ``(x, th, v, om)`` under a force ``f`` on the cart (pole angle from
    upright, a point mass at the pole's end)."""
    _, th, v, om = mx.unstack(x)
    (f,) = mx.unstack(u)
    s, c = mx.sin(th), mx.cos(th)
    m, length = POLE_MASS, POLE_LENGTH
    acc = (f + m * s * (length * om * om - GRAVITY * c)) / (CART_MASS + m * s * s)
    return mx.stack([v, om, acc, (GRAVITY * s - acc * c) / length])


def _cartpole_guess(horizon: int):
    """The first point of a cold call: the clamped LQR law along its own rollout of the
    declared model (zero force lets the pole fall, a poor point to linearize at), in NumPy
    where no gradient is needed."""

    def guess(x0, p):
        target = p["target"].reshape(-1)
        if numpy_fast_path(x0, target):
            x, t, mx, lib = to_numpy(x0), to_numpy(target), NUMPY_OPS, np
        else:
            x, t, mx, lib = x0, target, TORCH_OPS, torch
        inputs = []
        k_x, k_th, k_v, k_om = CARTPOLE_GAIN
        for _ in range(horizon):
            f = k_x * (x[:, 0] - t) + k_th * x[:, 1] + k_v * x[:, 2] + k_om * x[:, 3]
            u = lib.clip(f, -FORCE_MAX, FORCE_MAX)[:, None]
            inputs.append(u)
            x = rk4(cartpole_ode, x, u, p, mx, CARTPOLE_DT)
        out = lib.stack(inputs, 1)
        return torch.as_tensor(out, dtype=DTYPE) if lib is np else out

    return guess


def bench_cartpole(horizon: int = 25) -> MPCProblem:
    """An underactuated cart-pole (4 states, one force) holding the pole upright while the
    cart tracks a learnable position ``target``; a force limit and a rail (``|x| <= 0.5`` m,
    stages 1..N); the cold first point is a clamped LQR law (:func:`_cartpole_guess`)."""
    return MPCProblem(
        name="cartpole",
        dynamics=Dynamics(
            states=("x", "th", "v", "om"), inputs=("f",), ode=cartpole_ode, dt=CARTPOLE_DT
        ),
        horizon=horizon,
        cost=(
            LSQ("cart", states=("x",), weight=1.0, reference="target", stages=slice(1, None)),
            LSQ("upright", states=("th",), weight=1.0, stages=slice(1, None)),
            LSQ("rates", states=("v", "om"), weight=0.1, stages=slice(1, None)),
            LSQ("force", inputs=("f",), weight=0.01),
        ),
        constraints=(
            Box("force_limit", inputs=("f",), lower=-FORCE_MAX, upper=FORCE_MAX),
            Box("rail", states=("x",), lower=-RAIL, upper=RAIL, stages=slice(1, None)),
        ),
        parameters=(Parameter("target", 0.0, kind="learnable", doc="cart position [m]"),),
        initial_guess=_cartpole_guess(horizon),
    )


# the obstacles: centres beside the straight path y = 0, radius 1 m
OBSTACLE_CENTRES = ((6.0, 1.3), (11.0, -1.3))


def unicycle_ode(x, u, p, mx):
    """A planar car ``(px, py, psi, v)`` under acceleration ``a`` and yaw rate ``om``."""
    _, _, psi, v = mx.unstack(x)
    a, om = mx.unstack(u)
    return mx.stack([v * mx.cos(psi), v * mx.sin(psi), om, a])


def clearance(x, u, p, mx):
    """Squared distance of the car to each obstacle centre (``c1``, ``c2``), ``(..., 2)``."""
    px, py, _, _ = mx.unstack(x)
    rows = []
    for name in ("c1", "c2"):
        cx, cy = mx.unstack(p[name])
        rows.append((px - cx) * (px - cx) + (py - cy) * (py - cy))
    return mx.stack(rows)


def bench_obstacles(horizon: int = 30, soft: bool = False) -> MPCProblem:
    """A planar car driving along ``y = 0`` past two circular obstacles: tracks a learnable
    lateral reference ``y_ref`` and speed ``v_ref``, a yaw-rate limit, and per obstacle a
    nonlinear row ``(px - cx)^2 + (py - cy)^2 >= radius^2`` (stages 1..N) with the centres
    ``c1``, ``c2`` runtime parameters; ``soft=True`` gives the obstacle rows slack."""
    (c1, c2) = OBSTACLE_CENTRES
    return MPCProblem(
        name="obstacles-soft" if soft else "obstacles-hard",
        dynamics=Dynamics(
            states=("px", "py", "psi", "v"), inputs=("a", "om"), ode=unicycle_ode, dt=0.1
        ),
        horizon=horizon,
        cost=(
            LSQ("lateral", states=("py",), weight=1.0, reference="y_ref", stages=slice(1, None)),
            LSQ("heading", states=("psi",), weight=0.5, stages=slice(1, None)),
            LSQ("speed", states=("v",), weight=0.5, reference="v_ref", stages=slice(1, None)),
            LSQ("effort", inputs=("a", "om"), weight=0.1),
        ),
        constraints=(
            Box("yaw_rate", inputs=("om",), lower=-1.0, upper=1.0),
            Nonlinear(
                "clearance",
                h=clearance,
                rows=2,
                lower=lambda p: p["radius"] * p["radius"],
                stages=slice(1, None),
                uses_inputs=False,
                soft=soft,
            ),
        ),
        parameters=(
            Parameter("y_ref", 0.0, kind="learnable", doc="lateral reference [m]"),
            Parameter("v_ref", 5.0, kind="learnable", doc="speed reference [m/s]"),
            Parameter("c1", c1, kind="runtime", doc="first obstacle's centre [m]"),
            Parameter("c2", c2, kind="runtime", doc="second obstacle's centre [m]"),
            Parameter("radius", 1.0, doc="obstacle radius [m]"),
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


def _user_cases() -> list[_Case]:
    """The cart-pole and the obstacle problems (hard and soft), seeded starts near their
    operating points: the pole near upright, the car near ``y = 0`` heading along the path."""

    def spread(b, g, half):
        return half * (2 * torch.rand(b, generator=g, dtype=DTYPE) - 1)

    def cart_x0(b, g):
        return torch.stack(
            (spread(b, g, 0.3), spread(b, g, 0.1), spread(b, g, 0.2), spread(b, g, 0.2)), dim=1
        )

    def car_x0(b, g):
        return torch.stack(
            (
                0.5 + spread(b, g, 0.5),
                spread(b, g, 0.3),
                spread(b, g, 0.05),
                4.5 + spread(b, g, 0.5),
            ),
            dim=1,
        )

    def centres(b):
        return {
            name: torch.tensor(c, dtype=DTYPE).expand(b, 2).clone()
            for name, c in zip(("c1", "c2"), OBSTACLE_CENTRES, strict=True)
        }

    cases = [
        _Case(
            "cartpole",
            bench_cartpole(),
            cart_x0,
            lambda b: torch.full((b, 1), 0.3, dtype=DTYPE),
            lambda b: None,
        )
    ]
    for soft in (False, True):
        problem = bench_obstacles(soft=soft)
        cases.append(
            _Case(
                problem.name,
                problem,
                car_x0,
                lambda b: torch.tensor([[0.0, 5.0]], dtype=DTYPE).expand(b, 2).clone(),
                centres,
            )
        )
    return cases


def _case_inputs(case: _Case, batch: int) -> tuple:
    """``(x0, theta, runtime)`` of the ``declared-fwd-bwd`` rows for ``case`` at ``batch``
    (seeded by the batch size)."""
    g = torch.Generator().manual_seed(batch)
    return case.x0(batch, g), case.theta(batch), case.runtime(batch)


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
    cost parameters, per case, batch and Jacobian mode (see the module docstring)."""
    rows = []
    for case in _cases(track) + _user_cases():
        horizon = case.problem.horizon
        for batch in batches:
            x0, theta, runtime = _case_inputs(case, batch)
            for jac in jacobians:
                mpc = case.layer(jacobians=jac)
                f, b = _fwd_bwd(mpc, x0, theta, runtime, repeats)
                rows.append(
                    {
                        "backend": f"declared-fwd-bwd-{case.name}-{jac}",
                        "batch": batch,
                        "horizon": horizon,
                        "forward_ms": f,
                        "backward_ms": b,
                        "grad_rel_err": None,
                        "repeats": repeats,
                        "us_per_element_stage": (f + b) * 1e3 / (batch * horizon),
                    }
                )
    by = {(r["backend"], r["batch"]): r for r in rows}
    for (name, batch), row in by.items():
        if "-obstacles-soft-" in name:
            hard = by[(name.replace("-obstacles-soft-", "-obstacles-hard-"), batch)]
            row["soft_over_hard"] = (row["forward_ms"] + row["backward_ms"]) / (
                hard["forward_ms"] + hard["backward_ms"]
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
    "OBSTACLE_CENTRES",
    "bench_cartpole",
    "bench_obstacles",
    "bench_pendulum",
    "cartpole_ode",
    "clearance",
    "declared_fwd_bwd_times",
    "declared_step_times",
    "unicycle_ode",
    "whole_map_rows",
]
