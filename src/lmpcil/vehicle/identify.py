"""The car identified from its laps: car parameters fitted to demonstrations.

:func:`identify` fits the parameters of a car model to recorded laps by the multi-step
prediction error of the recorded states under the recorded steering:

* **Windows.** From every ``stride_s`` (1 s) of each training lap the model starts at the
  recorded state ``(vy, r, s, d, heading_error, steering_angle)`` and is simulated
  ``horizon_s`` (3 s) under the recorded ``steering_rate`` column, the driver's command
  (the input of every plant of the package, held over each 0.1 s sample), not the recorded
  angle. The Pacejka plant's own actuator acts on it (rate and angle limits, first-order
  lag ``T``); its wheel angle starts at the recorded one, its commanded angle (not recorded)
  at the lap's first angle plus the integral of the recorded rate, shifted so that over the
  lap it exceeds the recorded angle on average by ``T`` times the mean rate (what a lag
  gives; on a car without a lag the integral is the recorded angle to 1e-10 rad). The
  linear bicycle, the MPC's model, integrates the rate as it is.
* **Loss.** The mean square of the prediction errors of ``d``, ``heading_error`` and
  ``yaw_rate`` at every step of every window, each divided by its scale (:data:`SCALES`:
  0.1 m, 0.01 rad, 0.01 rad/s), plus a Gaussian prior toward the start values:
  ``prior_weight * sum((theta_i / prior_std)^2)``, ``theta`` the parameters' log-ratios to
  their start values (``pacejka_e`` its difference, it may be negative), so what the data
  cannot determine stays at its start value.
* **Fit.** L-BFGS-B (SciPy) in ``theta / STEP`` (:data:`STEP`: a first trial step changes
  the parameters by about 10 %) inside the box :data:`BOUNDS` (a trial point where the model
  diverges counts as a high loss, so the line search steps back), the gradient by
  autograd through the torch model (float64): the Pacejka plant's equations
  (:func:`~lmpcil.vehicle._formulas.plant_rhs`, the one definition
  :class:`~lmpcil.vehicle.NonlinearPlant` integrates, by the same RK4 substeps) or the
  linear bicycle's (:func:`~lmpcil.vehicle._formulas.frenet_bicycle_terms`, one RK4 step
  of ``dt`` as :class:`~lmpcil.vehicle.FrenetBicycle`).
* **What the data cannot determine.** The Gauss-Newton curvature of the data term at the
  optimum, ``2 J^T J`` in ``theta`` (``J`` by autograd), is eigen-decomposed;
  each direction whose eigenvalue is below ``rcond`` times the largest is reported as a
  combination of parameters (:attr:`Identification.unidentifiable`). The Pacejka model
  always has one: ``m``, ``iz``, ``cf`` and ``cr`` scaled together leave every prediction
  unchanged (the axle loads scale with ``m``).
* **Report.** Prediction RMS of ``d``, heading and yaw rate 1 s and 3 s ahead on held-out
  laps (3 s windows every 1 s), for the identified car, the default car
  (:class:`VehicleParams`) and, when given, a reference car, all in the same model.

This module is in the car layer: it takes a loaded dataset (:func:`lmpcil.human.load_dataset`)
and optionally the road (any :class:`~lmpcil.interfaces.CurvatureProfile`); without a road
the curvature is interpolated from the laps' own ``curvature`` column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..interfaces import as_road
from ..mpc.ops import TORCH_OPS
from ..mpc.problem import rk4
from ..mpc.validate import DTYPE, check_count, check_number, check_option
from ..paper import DT
from ._formulas import (
    PlantConstants,
    frenet_bicycle_terms,
    plant_rhs,
    saturated_rate,
    wheel_angle,
)
from .carfile import CAR_MODELS, Car, params_dict
from .model import VehicleParams, bicycle_coefficients
from .pacejka import plant_constants

#: The parameters fitted by default, per model.
FIT_PARAMS: dict[str, tuple[str, ...]] = {
    "pacejka": ("m", "iz", "lf", "lr", "cf", "cr", "mu", "pacejka_c", "pacejka_e", "steer_lag_s"),
    "linear-bicycle": ("cf", "cr"),
}

#: The box of each parameter: ``(low, high)`` as factors of its start value, except
#: ``pacejka_e`` (absolute, the magic formula needs ``E < 1``) and ``steer_lag_s``
#: (absolute seconds: the lag's mode must stay resolved by the 20 ms RK4 substeps).
BOUNDS: dict[str, tuple[float, float]] = {
    "m": (1 / 3, 3.0),
    "iz": (1 / 3, 3.0),
    "lf": (1 / 2, 2.0),
    "lr": (1 / 2, 2.0),
    "cf": (1 / 4, 4.0),
    "cr": (1 / 4, 4.0),
    "mu": (1 / 3, 3.0),
    "pacejka_c": (1 / 2, 1.5),
    "pacejka_e": (-3.0, 0.9),
    "steer_lag_s": (0.01, 0.5),
}

#: The fitted channels and their scales (a prediction error of this size counts 1).
SCALES: dict[str, float] = {"d": 0.1, "heading_error": 0.01, "yaw_rate": 0.01}

#: The report's prediction horizons [s].
REPORT_HORIZONS_S = (1.0, 3.0)

_ADDITIVE = ("pacejka_e",)
_STATE_COLUMNS = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
_CHANNEL_INDEX = {"d": 3, "heading_error": 4, "yaw_rate": 1}


@dataclass(frozen=True)
class Identification:
    """The result of :func:`identify`.

    Attributes
    ----------
    car : Car
        The identified car (``source`` holds the fit's summary).
    report : dict
        The fit (losses, optimizer, start and identified parameters, prior, the curvature's
        eigen-decomposition) and the prediction RMS tables (``prediction_rms``).
    unidentifiable : list of str
        The parameter combinations the data cannot determine (held by the prior).
    """

    car: Car
    report: dict[str, Any] = field(repr=False)
    unidentifiable: list[str] = field(default_factory=list)

    def table(self) -> str:
        """The prediction RMS table as markdown (one row per car)."""
        return rms_table(self.report["prediction_rms"])


# ============================================================================================
# windows of the recorded laps
# ============================================================================================
@dataclass(frozen=True)
class Windows:
    """Start states, inputs and recorded states of prediction windows (torch float64).

    Attributes
    ----------
    x0 : (B, 6)
        Recorded state ``(vy, r, s, d, th, delta)`` at each window's start.
    cmd0 : (B,)
        The commanded wheel angle at the start as the recorded rates give it: the lap's first
        angle plus the integral of its steering rate (clipped to the rate limit), shifted by
        the lap's mean of ``delta - that integral`` [rad].
    rate0 : (B,)
        The lap's mean wheel-angle rate [rad/s]; a steering lag ``T`` adds ``T * rate0`` to
        ``cmd0`` (the lag's ``cmd = delta + T delta'`` averaged over the lap).
    u : (B, T)
        Recorded steering-rate command of each step.
    target : (B, T, 6)
        Recorded states after each step.
    """

    x0: torch.Tensor
    cmd0: torch.Tensor
    rate0: torch.Tensor
    u: torch.Tensor
    target: torch.Tensor

    @property
    def count(self) -> int:
        """Number of windows."""
        return int(self.x0.shape[0])


def make_windows(
    laps: list[Any], steps: int, stride: int, dt: float = DT, rate_max: float = math.inf
) -> Windows:
    """Windows of ``steps`` samples every ``stride`` samples of each lap (those that fit)."""
    x0, cmd0, rate0, u, target = [], [], [], [], []
    for lap in laps:
        states = np.stack([np.asarray(lap[c], dtype=np.float64) for c in _STATE_COLUMNS], axis=1)
        cmd = np.asarray(lap["steering_rate"], dtype=np.float64)
        delta = states[:, 5]
        steps_taken = np.clip(cmd, -rate_max, rate_max)[:-1] * dt
        integral = delta[0] + np.concatenate(([0.0], np.cumsum(steps_taken)))
        integral += float(np.mean(delta - integral))
        rate = float(delta[-1] - delta[0]) / (dt * max(delta.size - 1, 1))
        for k in range(0, states.shape[0] - steps, stride):
            x0.append(states[k])
            cmd0.append(integral[k])
            rate0.append(rate)
            u.append(cmd[k : k + steps])
            target.append(states[k + 1 : k + steps + 1])
    if not x0:
        raise InvalidInputError(
            f"the laps are too short for a {steps}-sample prediction window: give longer laps "
            "or a shorter horizon_s"
        )

    def t(a: list) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a), dtype=DTYPE)

    return Windows(t(x0), t(cmd0), t(rate0), t(u), t(target))


class _LapCurvature:
    """``kappa(s)`` interpolated linearly from the laps' recorded ``(s, curvature)``."""

    def __init__(self, laps: list[Any]) -> None:
        s = np.concatenate([np.asarray(lap["s"], dtype=np.float64) for lap in laps])
        k = np.concatenate([np.asarray(lap["curvature"], dtype=np.float64) for lap in laps])
        s, idx = np.unique(s, return_index=True)
        self.s = torch.as_tensor(s, dtype=DTYPE)
        self.k = torch.as_tensor(k[idx], dtype=DTYPE)

    def __call__(self, s: torch.Tensor) -> torch.Tensor:
        n = self.s.shape[0]
        if n == 1:
            return self.k[0] + 0.0 * s
        i = torch.searchsorted(self.s, s.detach().contiguous()).clamp(1, n - 1)
        s0, s1, k0, k1 = self.s[i - 1], self.s[i], self.k[i - 1], self.k[i]
        w = ((s - s0) / (s1 - s0)).clamp(0.0, 1.0)
        return k0 + w * (k1 - k0)


# ============================================================================================
# the models, differentiable in their parameters
# ============================================================================================
class _Params:
    """The parameter vector ``theta`` and the car it gives."""

    def __init__(self, start: VehicleParams, names: tuple[str, ...]) -> None:
        self.names = names
        base = {}
        for n in names:
            v = float(getattr(start, n))
            if n == "steer_lag_s":
                v = min(max(v, BOUNDS[n][0]), BOUNDS[n][1])  # an ideal actuator starts at 10 ms
            base[n] = v
        self.start = replace(start, **base)
        self.base = base

    def bounds(self) -> list[tuple[float, float]]:
        """The box of ``theta``."""
        out = []
        for n in self.names:
            lo, hi = BOUNDS[n]
            b = self.base[n]
            if n in _ADDITIVE:
                out.append((min(lo - b, 0.0), max(hi - b, 0.0)))
            elif n == "steer_lag_s":
                out.append((math.log(min(lo / b, 1.0)), math.log(max(hi / b, 1.0))))
            else:
                out.append((math.log(lo), math.log(hi)))
        return out

    def values(self, theta: Any) -> dict[str, Any]:
        """The parameters (tensors when ``theta`` is one) by name."""
        out = {}
        for i, n in enumerate(self.names):
            b = self.base[n]
            out[n] = (
                b + theta[i]
                if n in _ADDITIVE
                else b * (theta[i].exp() if torch.is_tensor(theta) else math.exp(theta[i]))
            )
        return out

    def car_params(self, theta: np.ndarray) -> VehicleParams:
        """The :class:`VehicleParams` at ``theta`` (plain floats)."""
        return replace(self.start, **{k: float(v) for k, v in self.values(theta).items()})

    def term(self, i: int) -> str:
        """How parameter ``i`` enters ``theta``: ``log m`` or ``pacejka_e``."""
        n = self.names[i]
        return n if n in _ADDITIVE else f"log {n}"


def _constants(p: VehicleParams, v: dict[str, Any]) -> PlantConstants:
    """The Pacejka plant's constants with the fitted ones from ``v`` (tensors)."""
    return plant_constants({**params_dict(p), **v})


def _pacejka_rollout(c: PlantConstants, kappa: Any, w: Windows, dt: float, substeps: int):
    """The Pacejka plant from each window's start under its inputs: states ``(B, T, 6)``."""
    x0 = w.x0
    lag = c.steer_lag_s
    cmd0 = w.cmd0 + lag * w.rate0 if float(torch.as_tensor(lag).detach()) > 0 else x0[:, 5]
    xp = torch.cat((x0, cmd0.unsqueeze(-1)), dim=-1)[:, [0, 1, 2, 3, 4, 6, 5]]
    vx_t = torch.as_tensor(float(c.vx), dtype=DTYPE)

    def f(z: torch.Tensor, u: torch.Tensor, _p: Any, _mx: Any) -> torch.Tensor:
        comps = z.unbind(-1)
        rate = saturated_rate(u, comps[5], c, TORCH_OPS)
        return torch.stack(plant_rhs(comps, rate, kappa(comps[2]), vx_t, c, TORCH_OPS), dim=-1)

    out = []
    for k in range(w.u.shape[1]):
        xp = rk4(f, xp, w.u[:, k], None, None, dt, substeps)
        act = wheel_angle(xp[:, 5], xp[:, 6], c)
        out.append(torch.cat((xp[:, :5], act.unsqueeze(-1)), dim=-1))
    return torch.stack(out, dim=1)


def _bicycle_rollout(p: VehicleParams, v: dict[str, Any], kappa: Any, w: Windows, dt: float):
    """The linear bicycle (one RK4 step of ``dt`` per sample): states ``(B, T, 6)``."""
    car = SimpleNamespace(**{**params_dict(p), **v})
    coeffs = bicycle_coefficients(car, 1.0)  # type: ignore[arg-type]  # plain arithmetic

    def f(x: torch.Tensor, u: torch.Tensor, _p: Any, _mx: Any) -> torch.Tensor:
        vy, r, s, d, th, delta = x.unbind(-1)
        parts = frenet_bicycle_terms(vy, r, d, th, delta, u, kappa(s), coeffs, p.vx, TORCH_OPS)
        return torch.stack(parts[0], dim=-1)

    x = w.x0
    out = []
    for k in range(w.u.shape[1]):
        x = rk4(f, x, w.u[:, k], None, None, dt, 1)
        out.append(x)
    return torch.stack(out, dim=1)


class _Problem:
    """The prediction problem of one model on one set of windows."""

    def __init__(self, model: str, kappa: Any, dt: float, substeps: int) -> None:
        self.model, self.kappa, self.dt, self.substeps = model, kappa, dt, substeps
        self.scale = torch.tensor([SCALES[c] for c in SCALES], dtype=DTYPE)
        self.index = [_CHANNEL_INDEX[c] for c in SCALES]

    def predict(self, p: VehicleParams, v: dict[str, Any], w: Windows) -> torch.Tensor:
        """Predicted states ``(B, T, 6)`` of car ``p`` with the fitted values ``v``."""
        if self.model == "pacejka":
            c = _constants(p, v)
            return _pacejka_rollout(c, self.kappa, w, self.dt, self.substeps)
        return _bicycle_rollout(p, v, self.kappa, w, self.dt)

    def residuals(self, p: VehicleParams, v: dict[str, Any], w: Windows) -> torch.Tensor:
        """Scaled prediction errors of the channels, flattened, divided by ``sqrt(N)``."""
        pred = self.predict(p, v, w)[..., self.index]
        err = (pred - w.target[..., self.index]) / self.scale
        return err.reshape(-1) / math.sqrt(err.numel())


# ============================================================================================
# the fit
# ============================================================================================
def _select(dataset: Any, numbers: Any, what: str) -> list[Any]:
    laps = list(getattr(dataset, "laps", ()))
    if not laps:
        raise InvalidInputError("dataset must have laps (a lmpcil.human.Dataset)")
    if numbers is None:
        return laps
    want = [int(n) for n in numbers]
    have = {int(lap.number): lap for lap in laps}
    missing = [n for n in want if n not in have]
    if missing or not want:
        raise InvalidInputError(
            f"{what} {missing or want} not in the dataset (it has laps {sorted(have)})"
        )
    return [have[n] for n in want]


#: The optimizer's variable is ``theta / STEP``: its first trial step (of unit length)
#: changes the parameters by about 10 %, not by a factor e (where the linear bicycle's single
#: RK4 step of 0.1 s may already diverge).
STEP = 0.1


def _fit(prob: _Problem, par: _Params, w: Windows, opts: dict, bar: Any) -> tuple[np.ndarray, dict]:
    """L-BFGS-B on ``theta`` (the loss and its gradient by autograd)."""
    from scipy.optimize import minimize

    weight, std = opts["prior_weight"], opts["prior_std"]
    calls = {"n": 0, "diverged": 0, "first": 0.0}

    def loss(z_np: np.ndarray) -> tuple[float, np.ndarray]:
        z = torch.tensor(z_np, dtype=DTYPE, requires_grad=True)
        theta = STEP * z
        r = prob.residuals(par.start, par.values(theta), w)
        val = (r * r).sum() + weight * ((theta / std) ** 2).sum()
        (g,) = torch.autograd.grad(val, z)
        calls["n"] += 1
        value, grad = float(val.detach()), g.numpy().astype(np.float64)
        high = 1e3 * (1.0 + abs(calls["first"]))
        if calls["n"] > 1 and not (value < high and np.all(np.isfinite(grad))):
            # a trial point where the model diverges (e.g. the linear bicycle's single RK4
            # step unstable at a large stiffness): a moderately high loss makes the line
            # search step back (a huge one defeats its interpolation)
            calls["diverged"] += 1
            return 10.0 * (1.0 + abs(calls["first"])), np.zeros_like(grad)
        if calls["n"] == 1:
            calls["first"] = value
        return value, grad

    def step(_xk: np.ndarray) -> None:
        if bar is not None:
            bar.update(1)

    z0 = np.zeros(len(par.names))
    start_loss = loss(z0)[0]
    res = minimize(
        loss,
        z0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(lo / STEP, hi / STEP) for lo, hi in par.bounds()],
        callback=step,
        options={"maxiter": opts["max_iter"], "ftol": 1e-12, "gtol": 1e-9},
    )
    info = {
        "method": "L-BFGS-B (scipy), gradient by autograd (torch float64)",
        "iterations": int(res.nit),
        "evaluations": calls["n"],
        "diverged_evaluations": calls["diverged"],
        "converged": bool(res.success),
        "message": str(res.message),
        "loss_start": start_loss,
        "loss_final": float(res.fun),
    }
    return STEP * np.asarray(res.x, dtype=np.float64), info


def _jacobian(prob: _Problem, par: _Params, w: Windows, theta: np.ndarray) -> torch.Tensor:
    """``d residuals / d theta`` ``(N, P)``, exact, by reverse mode twice: ``g(v) = J^T v``
    is linear in ``v``, so ``d g_i / d v`` is column ``i`` of ``J`` (one backward pass through
    the backward graph per parameter)."""
    th = torch.as_tensor(theta, dtype=DTYPE).requires_grad_(True)
    r = prob.residuals(par.start, par.values(th), w)
    v = torch.zeros_like(r, requires_grad=True)
    (g,) = torch.autograd.grad(r, th, grad_outputs=v, create_graph=True)
    cols = []
    for i in range(th.shape[0]):
        (col,) = torch.autograd.grad(g[i], v, retain_graph=True, allow_unused=True)
        cols.append(torch.zeros_like(r) if col is None else col)
    return torch.stack(cols, dim=1).detach()


def curvature_report(jac: torch.Tensor, par: _Params, rcond: float) -> tuple[dict, list[str]]:
    """The eigen-decomposition of ``2 J^T J`` and the directions below ``rcond`` (named)."""
    h = 2.0 * (jac.T @ jac)
    evals, evecs = torch.linalg.eigh(h)
    evals = evals.clamp(min=0.0)
    top = float(evals.max()) if evals.numel() else 0.0
    rel = [float(e) / top if top > 0 else 0.0 for e in evals]
    weak = []
    for j, r in enumerate(rel):
        if r >= rcond:
            continue
        v = evecs[:, j]
        v = v if float(v[int(v.abs().argmax())]) > 0 else -v
        order = sorted(range(v.numel()), key=lambda i: -abs(float(v[i])))
        parts = [f"{float(v[i]):+.2f} {par.term(i)}" for i in order if abs(float(v[i])) >= 0.2]
        names = ", ".join(par.names[i] for i in order if abs(float(v[i])) >= 0.2)
        weak.append(f"{names}: {' '.join(parts)} (curvature {r:.1e} of the largest)")
    info = {
        "rcond": rcond,
        "coordinates": [par.term(i) for i in range(len(par.names))],
        "eigenvalues": [float(e) for e in evals],
        "relative": rel,
        "eigenvectors": [[float(x) for x in evecs[:, j]] for j in range(evecs.shape[1])],
    }
    return info, weak


def _prediction_rms(prob: _Problem, params: VehicleParams, w: Windows, dt: float) -> dict:
    """RMS of the prediction errors of ``d``, heading and yaw rate 1 s and 3 s ahead."""
    with torch.no_grad():
        pred = prob.predict(params, {}, w)
    out = {}
    for h in REPORT_HORIZONS_S:
        k = int(round(h / dt)) - 1
        if k >= pred.shape[1]:
            continue
        out[f"{h:g}s"] = {
            c: float(((pred[:, k, i] - w.target[:, k, i]) ** 2).mean().sqrt())
            for c, i in _CHANNEL_INDEX.items()
        }
    return out


def _speed_dt(dataset: Any, laps: list[Any]) -> tuple[float, float]:
    meta = getattr(dataset, "meta", {}) or {}
    dt = check_number(meta.get("dt_s", DT), "dt_s", low=0.0, open_low=True)
    speed = meta.get("speed_mps")
    return (float(np.mean(laps[0]["vx"])) if speed is None else float(speed)), dt


def prediction_error(
    dataset: Any,
    car: VehicleParams | Car,
    laps: Any = None,
    *,
    model: str | None = None,
    track: Any = None,
    substeps: int = 5,
) -> dict[str, dict[str, float]]:
    """RMS of a car's prediction errors of ``d``, heading and yaw rate 1 s and 3 s ahead.

    The windows and the input are :func:`identify`'s (3 s every 1 s of each lap, the recorded
    steering rate); the car runs at the data's speed.

    Parameters
    ----------
    dataset : lmpcil.human.Dataset
        The demonstrations.
    car : VehicleParams or Car
        The car.
    laps : sequence of int, optional
        Lap numbers (default: every lap).
    model : {"pacejka", "linear-bicycle"}, optional
        The model (default: the car's, ``"pacejka"`` for a :class:`VehicleParams`).
    track : CurvatureProfile, optional
        The road (default: the laps' ``curvature`` column).
    substeps : int
        RK4 substeps per sample of the Pacejka plant.

    Returns
    -------
    dict
        ``{"1s": {"d", "heading_error", "yaw_rate"}, "3s": {...}}`` [m, rad, rad/s].
    """
    model = (car.model if isinstance(car, Car) else "pacejka") if model is None else model
    check_option(model, CAR_MODELS, "model")
    sel = _select(dataset, laps, "laps")
    speed, dt = _speed_dt(dataset, sel)
    kappa = _LapCurvature(sel) if track is None else as_road(track).curvature_unchecked
    prob = _Problem(model, kappa, dt, check_count(substeps, "substeps", 1))
    params = replace(_car_params(car, "car"), vx=speed)
    hold = int(round(max(REPORT_HORIZONS_S) / dt))
    w = make_windows(sel, hold, int(round(1.0 / dt)), dt, params.delta_rate_max)
    return _prediction_rms(prob, params, w, dt)


def rms_table(rms: dict[str, dict]) -> str:
    """A markdown table of :func:`prediction_rms` results by car."""
    head = "| car | " + " | ".join(
        f"{c} RMS @ {h}"
        for h in ("1s", "3s")
        for c in ("d [m]", "heading [rad]", "yaw rate [rad/s]")
    )
    lines = [head + " |", "|---" * 7 + "|"]
    for car, by_h in rms.items():
        cells = [
            f"{by_h[h][c]:.4g}" if h in by_h else "-"
            for h in ("1s", "3s")
            for c in ("d", "heading_error", "yaw_rate")
        ]
        lines.append(f"| {car} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _options(model: str, fit: Any, horizon_s: Any, stride_s: Any, kw: dict) -> dict:
    check_option(model, CAR_MODELS, "model")
    names = tuple(FIT_PARAMS[model] if fit is None else fit)
    allowed = FIT_PARAMS[model]
    for n in names:
        check_option(n, allowed, f"fitted parameter of the {model} model")
    if not names or len(set(names)) != len(names):
        raise InvalidInputError(f"fit must name distinct parameters of {allowed}, got {names}")
    return {
        "names": names,
        "horizon_s": check_number(horizon_s, "horizon_s", low=DT, high=30.0),
        "stride_s": check_number(stride_s, "stride_s", low=DT, high=60.0),
        "prior_weight": check_number(kw["prior_weight"], "prior_weight", low=0.0),
        "prior_std": check_number(kw["prior_std"], "prior_std", low=0.0, open_low=True),
        "max_iter": check_count(kw["max_iter"], "max_iter", 1),
        "substeps": check_count(kw["substeps"], "substeps", 1),
        "rcond": check_number(kw["rcond"], "rcond", low=0.0, high=1.0),
    }


def _car_params(car: Any, what: str) -> VehicleParams:
    if isinstance(car, Car):
        return car.params
    if isinstance(car, VehicleParams):
        return car
    raise InvalidInputError(f"{what} must be a Car or VehicleParams, got {type(car).__name__}")


def identify(
    dataset: Any,
    laps: Any = None,
    *,
    val_laps: Any = None,
    model: str = "pacejka",
    track: Any = None,
    start: VehicleParams | Car | None = None,
    reference: VehicleParams | Car | None = None,
    fit: Any = None,
    horizon_s: float = 3.0,
    stride_s: float = 1.0,
    prior_weight: float = 1e-3,
    prior_std: float = 0.5,
    max_iter: int = 100,
    substeps: int = 5,
    rcond: float = 1e-4,
    name: str | None = None,
    progress: bool = False,
) -> Identification:
    """Fit a car's parameters to demonstrations (method in the module docstring).

    Parameters
    ----------
    dataset : lmpcil.human.Dataset
        The demonstrations (:func:`lmpcil.human.load_dataset`; any object with ``laps``,
        each with ``number`` and the columns of :data:`lmpcil.human.demos.COLUMNS` by name,
        and ``meta`` with ``speed_mps`` and ``dt_s``).
    laps : sequence of int, optional
        Lap numbers fitted to (default: every lap).
    val_laps : sequence of int, optional
        Held-out lap numbers of the report (default: the fitted laps, said in the report).
    model : {"pacejka", "linear-bicycle"}
        The Pacejka plant (:class:`~lmpcil.vehicle.NonlinearPlant`) or the MPC's linear-tire
        bicycle (:class:`~lmpcil.vehicle.FrenetBicycle`).
    track : CurvatureProfile, optional
        The road (default: the laps' own ``curvature`` column, interpolated in ``s``).
    start : VehicleParams or Car, optional
        Start values and prior means (default :class:`VehicleParams`, at the data's speed);
        the parameters not fitted (speed, steering limits) are taken from it.
    reference : VehicleParams or Car, optional
        A car also reported (e.g. the known car, :func:`~lmpcil.vehicle.car_of_commonroad`).
    fit : sequence of str, optional
        The fitted parameters (default :data:`FIT_PARAMS` of the model).
    horizon_s, stride_s : float
        Prediction window length and spacing [s].
    prior_weight, prior_std : float
        The prior's weight and standard deviation (in log-ratio, ``pacejka_e`` absolute).
    max_iter : int
        L-BFGS-B iterations at most.
    substeps : int
        RK4 substeps per sample of the Pacejka plant (5: :class:`NonlinearPlant`'s).
    rcond : float
        Relative curvature below which a direction counts as not determined by the data.
    name : str, optional
        The car's name (default ``"identified from <dataset> laps ..."``).
    progress : bool
        Show a progress bar of the optimizer's iterations.

    Returns
    -------
    Identification
    """
    kw = dict(prior_weight=prior_weight, prior_std=prior_std, max_iter=max_iter)
    opts = _options(model, fit, horizon_s, stride_s, {**kw, "substeps": substeps, "rcond": rcond})
    train = _select(dataset, laps, "laps")
    val = train if val_laps is None else _select(dataset, val_laps, "val_laps")
    speed, dt = _speed_dt(dataset, train)
    base = VehicleParams() if start is None else _car_params(start, "start")
    base = replace(base, vx=speed)
    par = _Params(base, opts["names"])
    kappa = _LapCurvature(train + val) if track is None else as_road(track).curvature_unchecked
    prob = _Problem(model, kappa, dt, opts["substeps"])
    steps, stride = int(round(opts["horizon_s"] / dt)), int(round(opts["stride_s"] / dt))
    w_fit = make_windows(train, steps, stride, dt, base.delta_rate_max)
    hold = int(round(max(REPORT_HORIZONS_S) / dt))
    w_val = make_windows(val, hold, int(round(1.0 / dt)), dt, base.delta_rate_max)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=opts["max_iter"], desc=f"identify ({model})", unit="it", leave=False)
    try:
        theta, info = _fit(prob, par, w_fit, opts, bar)
    finally:
        if bar is not None:
            bar.close()
    found = par.car_params(theta)
    curv, weak = curvature_report(_jacobian(prob, par, w_fit, theta), par, opts["rcond"])
    rms = {"identified": _prediction_rms(prob, found, w_val, dt)}
    rms["default"] = _prediction_rms(prob, replace(VehicleParams(), vx=speed), w_val, dt)
    if reference is not None:
        ref = replace(_car_params(reference, "reference"), vx=speed)
        rms["reference"] = _prediction_rms(prob, ref, w_val, dt)
    ids = ([int(lap.number) for lap in train], [int(lap.number) for lap in val])
    fitted = {"found": found, "info": info, "curv": curv, "weak": weak, "rms": rms}
    counts = {"fit": w_fit.count, "val": w_val.count}
    held = val_laps is not None
    return _identification(dataset, name, model, par, opts, fitted, ids, held, counts)


def _identification(
    dataset: Any,
    name: str | None,
    model: str,
    par: _Params,
    opts: dict,
    fitted: dict,
    ids: tuple[list[int], list[int]],
    held_out: bool,
    counts: dict,
) -> Identification:
    """The :class:`Identification` of a finished fit: its report and its car."""
    train_ids, val_ids = ids
    found, weak, rms = fitted["found"], fitted["weak"], fitted["rms"]
    report = {
        "model": model,
        "dataset": str(getattr(dataset, "name", "")),
        "laps": train_ids,
        "val_laps": val_ids,
        "held_out": held_out,
        "windows": counts,
        "horizon_s": opts["horizon_s"],
        "stride_s": opts["stride_s"],
        "input": "recorded steering_rate through the model's actuator",
        "scales": dict(SCALES),
        "prior": {"weight": opts["prior_weight"], "std": opts["prior_std"]},
        "fitted": list(par.names),
        "bounds": {n: list(BOUNDS[n]) for n in par.names},
        "optimizer": fitted["info"],
        "params": {"start": params_dict(par.start), "identified": params_dict(found)},
        "curvature": fitted["curv"],
        "unidentifiable": weak,
        "prediction_rms": rms,
    }
    label = name or f"identified from {report['dataset'] or 'data'} laps {train_ids}"
    source = {
        "kind": "identified",
        "model": model,
        "dataset": report["dataset"],
        "laps": train_ids,
        "val_laps": val_ids,
        "fitted": list(par.names),
        "unidentifiable": weak,
        "prediction_rms": rms,
    }
    return Identification(Car(label, model, found, source), report, weak)


__all__ = [
    "BOUNDS",
    "FIT_PARAMS",
    "Identification",
    "REPORT_HORIZONS_S",
    "SCALES",
    "STEP",
    "Windows",
    "curvature_report",
    "identify",
    "make_windows",
    "prediction_error",
    "rms_table",
]
