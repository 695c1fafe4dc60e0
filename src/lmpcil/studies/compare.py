"""QP-MPC versus NLP-MPC: one study, written to ``DIR/REPORT.md`` and ``DIR/results.json``.

Variants (all solve the problem of :mod:`lmpcil.mpc`, D1's parametrization
:data:`~lmpcil.studies.settings.D1_PARAMS`, lane 4.5 m):

* ``qp_rti``: :class:`~lmpcil.problems.lane_keeping.QPMPC` with one linearization per call
  (real-time iteration; along the previous solution when warm, along the zero-input rollout
  when cold);
* ``qp_sqp``: the same, re-linearized until ``max |u - ubar| < 1e-10`` (at most 50 QPs): a KKT
  point of the NLP; its gradient is the Gauss-Newton approximation (see :mod:`lmpcil.mpc`);
* ``nlp``: :class:`~lmpcil.mpc.nlp.NLPMPC` (IPOPT, polished), gradient by the implicit function
  theorem on the NLP's exact KKT system. ``nlp_sqpmethod`` (CasADi SQP + qrqp) is timed too.

Sections
--------
* Open loop, cold start, on states along the track (interior: on the centerline, parameters
  ``(1, 1, 1, 0)``; edge: ``0.1 m`` inside the lane edge heading outward with the offset target
  beyond the edge, see :func:`open_loop_states`): first input and planned ``d``, differences to
  the NLP, and the count of active lane rows of the NLP.
* Gradients of ``L = u_0 + mean_k d_k`` (planned ``d_0..d_N``) w.r.t. the 4 learnable
  parameters and ``x_0`` (10 numbers per state), for the three variants and by central finite
  differences of the NLP (re-solved from a cold start, IPOPT ``tol`` 1e-10, step ``fd_eps``);
  relative differences ``||g_a - g_b|| / ||g_b||``.
* Closed loop on :class:`~lmpcil.vehicle.NonlinearPlant` from ``s = 0`` with the initial
  parameters ``(1, 1, 1, 0)``: :meth:`lmpcil.learning.Trajectory.metrics` per variant.
* Learning: MPC-BCO (:class:`~lmpcil.learning.trainer.Trainer`, ``gradient="model"``) on D1 laps 1-2
  with the QP (RTI) layer and with the NLP layer: the same windows (one batch), steps, learning
  rate and seed.
* Timing: milliseconds per warm-started solve along a closed loop and per backward pass
  (batch 1), all variants in the same run.
* Second instance (``second_instance`` in ``results.json``): the same open-loop agreement
  check (QP-RTI and converged QP-SQP versus NLP, max ``|u0|`` differences) on the kinematic
  car of :mod:`lmpcil.problems.kinematic_car`, a different declared problem
  (:func:`compare_instance` runs it on any :class:`~lmpcil.mpc.MPCProblem`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .._io import check_target, one_thread, output_dir, write_json, write_text
from ..errors import InvalidInputError
from ..mpc.validate import DTYPE
from ..paper import DEFAULT_LANE_WIDTH, TH, D, S
from ..vehicle import FrenetBicycle, VehicleParams
from .tables import fmt, header
from .tables import row as table_row

if TYPE_CHECKING:
    from ..learning import TrainConfig

VARIANTS = ("qp_rti", "qp_sqp", "nlp")
GRAD_PAIRS = (
    ("rti_vs_nlp", "qp_rti", "nlp"),
    ("sqp_vs_nlp", "qp_sqp", "nlp"),
    ("rti_vs_sqp", "qp_rti", "qp_sqp"),
    ("nlp_vs_fd", "nlp", "fd"),
    ("sqp_vs_fd", "qp_sqp", "fd"),
    ("rti_vs_fd", "qp_rti", "fd"),
)
THETA0 = {"W_d": 1.0, "W_th": 1.0, "W_dd": 1.0, "dbar": 0.0}


@dataclass(frozen=True)
class CompareSettings:
    """Sizes of one comparison run.

    Attributes
    ----------
    n_positions : int
        Track positions of the open-loop states (each gives an interior and an edge state).
    closed_loop_steps : int or None
        Closed-loop length in steps of 0.1 s (None: one full lap).
    learn_windows : int
        D1 windows (laps 1-2) in the one MPC-BCO batch.
    learn_steps : int
        Adam steps per layer.
    window_s, t_start_s : float
        MPC-BCO window and start of the BPTT recursion [s].
    lr : float
        Adam learning rate.
    timing_calls : int
        Warm-started solves timed per variant.
    grad_calls : int
        Backward passes timed per variant.
    fd_eps : float
        Central finite-difference step.
    edge_heading : float
        Heading error of the edge states [rad], pointing out of the lane.
    edge_target : float
        ``|dbar|`` of the edge states [m] (beyond the lane edge: active lane rows).
    seed : int
        Seed of the window selection (and of the trainers).
    """

    n_positions: int = 6
    closed_loop_steps: int | None = None
    learn_windows: int = 10
    learn_steps: int = 5
    window_s: float = 10.0
    t_start_s: float = 5.0
    lr: float = 0.1
    timing_calls: int = 50
    grad_calls: int = 10
    fd_eps: float = 1e-6
    edge_heading: float = 0.02
    edge_target: float = 2.6
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("n_positions", "learn_windows", "timing_calls", "grad_calls"):
            if getattr(self, name) < 1:
                raise InvalidInputError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learn_steps < 0:
            raise InvalidInputError(f"learn_steps must be >= 0, got {self.learn_steps}")
        if self.closed_loop_steps is not None and self.closed_loop_steps < 1:
            raise InvalidInputError("closed_loop_steps must be >= 1 or None (a full lap)")
        if not 0 <= self.t_start_s < self.window_s:
            raise InvalidInputError("need 0 <= t_start_s < window_s")

    @classmethod
    def quick(cls) -> CompareSettings:
        """Minutes on 2 cores: 300 closed-loop steps, 4 learning steps on 5 windows."""
        return cls(
            n_positions=4,
            closed_loop_steps=300,
            learn_windows=5,
            learn_steps=4,
            timing_calls=25,
            grad_calls=5,
        )

    @classmethod
    def tiny(cls) -> CompareSettings:
        """Seconds: for the test suite and the notebook's small mode."""
        return cls(
            n_positions=1,
            closed_loop_steps=15,
            learn_windows=2,
            learn_steps=1,
            window_s=1.0,
            t_start_s=0.5,
            timing_calls=3,
            grad_calls=2,
        )

    def train_config(self, batch_size: int) -> TrainConfig:
        """The trainer's config of the learning section (:meth:`TrainConfig.from_settings
        <lmpcil.learning.TrainConfig.from_settings>`): the window, start, rate and seed of
        these settings, one batch of ``batch_size`` windows, the model's gradient, the
        trainer's other defaults (no rate decay)."""
        from ..learning import TrainConfig

        return TrainConfig.from_settings(self, epochs=1, batch_size=batch_size, gradient="model")


def _layers(track, vehicle: VehicleParams, lane_width: float) -> dict:
    from ..problems.lane_keeping import QPMPC, LaneKeepingConfig, LaneKeepingNLP
    from .settings import D1_PARAMS

    cfg = LaneKeepingConfig(lane_width=lane_width)
    sqp = replace(cfg, layer=replace(cfg.layer, sqp_iters=50, sqp_tol=1e-10))
    return {
        "qp_rti": QPMPC(track, vehicle, cfg, D1_PARAMS),
        "qp_sqp": QPMPC(track, vehicle, sqp, D1_PARAMS),
        "nlp": LaneKeepingNLP(track, vehicle, cfg, D1_PARAMS),
    }


def _theta(batch: int, requires_grad: bool = False) -> torch.Tensor:
    from .settings import D1_PARAMS

    learnable = D1_PARAMS.learnable or ()
    t = torch.tensor([[THETA0[n] for n in learnable]] * batch, dtype=DTYPE)
    return t.requires_grad_(requires_grad)


def open_loop_states(
    track, lane_width: float, n_positions: int, edge_heading: float = 0.02, edge_target: float = 2.6
) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """Open-loop states ``(2 n, 6)``, parameters ``(2 n, 4)`` and labels.

    Positions: 15 m before the start of the track's curves (cycled), so that the horizon
    reaches into the curve. Per position an *interior* state (``d = 0``, ``th = 0``, parameters
    ``(1, 1, 1, 0)``) and an *edge* state: ``d = +-(w/2 - 0.1)`` on the outer side of the curve,
    heading ``+-edge_heading`` outward and the offset target ``dbar = +-edge_target`` beyond the
    lane edge, so that the hard lane rows are active over part of the horizon. (With the
    target inside the lane an outward state is either infeasible, under the steering-rate
    limit, or steered back with the lane rows inactive.) Parameter order: ``D1_PARAMS``
    (``W_d, W_th, W_dd, dbar``).
    """
    curves = track.curves()
    rows, thetas, labels = [], [], []
    for i in range(n_positions):
        c = curves[i % len(curves)]
        s = (c.s_start - 15.0 + (i // len(curves)) * 7.0) % track.length
        side = -1.0 if c.kappa_peak > 0 else 1.0  # outside of a left curve is the right
        for kind, d, th, dbar in (
            ("interior", 0.0, 0.0, 0.0),
            ("edge", side * (lane_width / 2 - 0.1), side * edge_heading, side * edge_target),
        ):
            x = torch.zeros(6, dtype=DTYPE)
            x[S], x[D], x[TH] = s, d, th
            rows.append(x)
            thetas.append([THETA0["W_d"], THETA0["W_th"], THETA0["W_dd"], dbar])
            labels.append(f"{kind} s={s:.0f} d={d:+.2f} dbar={dbar:+.1f}")
    return torch.stack(rows), torch.tensor(thetas, dtype=DTYPE), labels


def _loss(res) -> torch.Tensor:
    """Per-element ``u_0 + mean_k d_k``, shape (B,)."""
    return res.u0[:, 0] + res.x[:, :, D].mean(dim=1)


def _gradients(layer, x0: torch.Tensor, theta: torch.Tensor) -> tuple[torch.Tensor, Any]:
    """``dL/d(theta, x0)`` (B, 10) from a cold start, and the result."""
    layer.reset()
    x = x0.clone().requires_grad_(True)
    th = theta.clone().requires_grad_(True)
    res = layer(x, th)
    gt, gx = torch.autograd.grad(_loss(res).sum(), (th, x))
    return torch.cat((gt, gx), dim=1).detach(), res


def _fd_gradients(layer, x0: torch.Tensor, theta: torch.Tensor, eps: float) -> torch.Tensor:
    """Central differences of the NLP's ``L`` w.r.t. ``(theta, x0)``, cold starts, (B, 10)."""
    batch = x0.shape[0]
    th0 = theta.clone()
    out = torch.zeros(batch, th0.shape[1] + 6, dtype=DTYPE)
    with torch.no_grad():
        for j in range(out.shape[1]):
            vals = []
            for sign in (1.0, -1.0):
                th, x = th0.clone(), x0.clone()
                if j < th0.shape[1]:
                    th[:, j] += sign * eps
                else:
                    x[:, j - th0.shape[1]] += sign * eps
                layer.reset()
                vals.append(_loss(layer(x, th)))
            out[:, j] = (vals[0] - vals[1]) / (2 * eps)
    return out


def _rel(a: torch.Tensor, b: torch.Tensor) -> list[float]:
    return ((a - b).norm(dim=1) / b.norm(dim=1).clamp_min(1e-300)).tolist()


def run_open_loop(
    layers: dict, x0: torch.Tensor, theta: torch.Tensor, labels: list[str], fd_eps: float
):
    """Open-loop solutions and gradients of the variants; returns (open_loop, gradients, plans)."""
    grads, plans = {}, {}
    for name, layer in layers.items():
        g, res = _gradients(layer, x0, theta)
        grads[name] = g
        plans[name] = {
            "u0": res.u0[:, 0].detach(),
            "d": res.x[:, :, D].detach(),
            "active_lane": res.info.active_lane.sum(1).tolist(),
        }
    grads["fd"] = _fd_gradients(layers["nlp"], x0, theta, fd_eps)
    nlp = plans["nlp"]
    open_loop: dict = {}
    for key, name in (("rti_vs_nlp", "qp_rti"), ("sqp_vs_nlp", "qp_sqp")):
        du = (plans[name]["u0"] - nlp["u0"]).abs()
        dd = (plans[name]["d"] - nlp["d"]).abs().amax(dim=1)
        open_loop[key] = {
            "max_abs_u0_diff": float(du.max()),
            "max_abs_d_diff": float(dd.max()),
            "per_state_u0": du.tolist(),
            "per_state_d": dd.tolist(),
        }
    open_loop["states"] = [
        {
            "label": lab,
            "s": float(x0[i, S]),
            "d": float(x0[i, D]),
            "th": float(x0[i, TH]),
            "theta": theta[i].tolist(),
            "nlp_active_lane_rows": int(nlp["active_lane"][i]),
            **{f"u0_{n}": float(plans[n]["u0"][i]) for n in layers},
        }
        for i, lab in enumerate(labels)
    ]
    gradients: dict = {
        "loss": "u0 + mean_k d_k (k = 0..N)",
        "wrt": ["W_d", "W_th", "W_dd", "dbar", "vy0", "r0", "s0", "d0", "th0", "delta0"],
        "fd_eps": fd_eps,
    }
    for key, a, b in GRAD_PAIRS:
        r = _rel(grads[a], grads[b])
        gradients[key] = {"max": float(np.max(r)), "median": float(np.median(r)), "per_state": r}
    gradients["values"] = {k: v.tolist() for k, v in grads.items()}
    return open_loop, gradients, plans


def run_closed_loop(
    layers: dict,
    track,
    vehicle: VehicleParams,
    lane_width: float,
    steps: int,
    progress: bool = False,
):
    """Closed loop of each variant from ``s = 0``; returns (metrics per variant, trajectories)."""
    from ..learning import MPCPolicy, closed_loop
    from ..vehicle import NonlinearPlant

    plant = NonlinearPlant(vehicle, track)
    x0 = torch.zeros(6, dtype=DTYPE)
    theta = dict(THETA0)
    runs, metrics = {}, {}
    for name, layer in layers.items():
        t0 = time.perf_counter()
        run = closed_loop(
            plant, MPCPolicy(layer, theta), x0, steps, progress=progress, desc=f"closed loop {name}"
        )
        wall = time.perf_counter() - t0
        runs[name] = run
        metrics[name] = {
            **run.metrics(lane_width, vx=vehicle.vx),
            "max_abs_d": float(np.abs(run.d).max()),
            "wall_s": wall,
            "ms_per_step": 1e3 * wall / steps,
        }
    for name in layers:
        metrics[name]["max_abs_d_diff_to_nlp"] = float(np.abs(runs[name].d - runs["nlp"].d).max())
    return metrics, runs


def run_learning(
    layers: dict,
    track,
    vehicle: VehicleParams,
    settings: CompareSettings,
    dataset=None,
    progress: bool = False,
) -> dict:
    """MPC-BCO with the QP (RTI) layer and the NLP layer on the same D1 windows."""
    from ..human import WindowDataset, load_dataset
    from ..learning import MPCPolicyNet, StaticHead, Trainer
    from ..vehicle import NonlinearPlant

    ds = dataset if dataset is not None else load_dataset(name="D1")
    laps = [lap for lap in ds.laps if lap.number in (1, 2)]
    windows = WindowDataset(laps, window_s=settings.window_s, track=track)
    gen = torch.Generator().manual_seed(settings.seed)
    idx = torch.randperm(len(windows), generator=gen)[: settings.learn_windows].tolist()
    x0 = torch.stack([windows[i]["x"][0] for i in idx])
    d_ref = torch.stack([windows[i]["d"] for i in idx])
    plant = NonlinearPlant(vehicle, track)
    out: dict = {
        "laps": [1, 2],
        "windows": len(idx),
        "steps": settings.learn_steps,
        "window_s": settings.window_s,
        "t_start_s": settings.t_start_s,
        "lr": settings.lr,
        "seed": settings.seed,
        "gradient": "model",
    }
    for name in ("qp_rti", "nlp"):
        layer = layers[name]
        layer.reset()
        torch.manual_seed(settings.seed)
        head = StaticHead(ds.lane_width)
        policy = MPCPolicyNet(head, layer, track)
        cfg = settings.train_config(batch_size=len(idx))
        trainer = Trainer(policy, plant, cfg, FrenetBicycle(vehicle, track))
        losses, secs = [], []
        steps = range(settings.learn_steps)
        if progress:
            from tqdm.auto import tqdm

            steps = tqdm(steps, desc=f"MPC-BCO {name}", unit="step", leave=False)
        for _ in steps:
            t0 = time.perf_counter()
            trainer.optimizer.zero_grad()
            loss = trainer.loss(x0, d_ref)
            loss.backward()
            if cfg.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
            trainer.optimizer.step()
            secs.append(time.perf_counter() - t0)
            losses.append(loss.item())
        final = trainer.evaluate(x0, d_ref)
        out[name] = {
            "learned": head.values(),
            "initial_loss": losses[0] if losses else final,
            "loss_history": losses,
            "final_loss": final,
            "seconds_per_step": float(np.mean(secs)) if secs else None,
        }
    a, b = out["qp_rti"], out["nlp"]
    out["qp_vs_nlp"] = {
        "max_abs_param_diff": max(abs(a["learned"][k] - b["learned"][k]) for k in a["learned"]),
        "final_loss_diff": abs(a["final_loss"] - b["final_loss"]),
    }
    return out


def run_timing(
    layers: dict,
    extra: dict,
    track,
    vehicle: VehicleParams,
    calls: int,
    grad_calls: int,
    x_grad: torch.Tensor,
    theta_grad: torch.Tensor,
) -> dict:
    """ms per warm-started solve along a closed loop and per backward pass, batch 1.

    The backward passes are timed at the open-loop states ``x_grad`` with ``theta_grad``
    (cycled), after a cold-start forward pass (not timed).
    """
    from ..vehicle import NonlinearPlant

    plant = NonlinearPlant(vehicle, track)
    timing = {}
    for name, layer in {**layers, **extra}.items():
        layer.reset()
        theta = _theta(1)
        with torch.no_grad():
            xp = plant.initial_state(torch.zeros(1, 6, dtype=DTYPE))
            warm = layer(plant.observe(xp), theta)  # first call: cold start, not timed
            times = []
            for _ in range(calls):
                x = plant.observe(xp)
                t0 = time.perf_counter()
                warm = layer(x, theta, warm=warm)
                times.append(time.perf_counter() - t0)
                xp = plant.step(xp, warm.u0)
        gtimes = []
        for i in range(grad_calls):
            x = x_grad[i % x_grad.shape[0]].unsqueeze(0).clone().requires_grad_(True)
            th = theta_grad[i % x_grad.shape[0]].unsqueeze(0).clone().requires_grad_(True)
            layer.reset()
            res = layer(x, th)
            loss = _loss(res).sum()
            t0 = time.perf_counter()
            torch.autograd.grad(loss, (th, x))
            gtimes.append(time.perf_counter() - t0)
        timing[name] = {
            "solve_ms": 1e3 * float(np.mean(times)),
            "solve_ms_median": 1e3 * float(np.median(times)),
            "gradient_ms": 1e3 * float(np.mean(gtimes)),
        }
    return timing


# ------------------------------------------------------------------------------ any problem
def _defaults(bound, names, batch: int) -> dict:
    """The declared defaults of ``names`` as ``(batch, *shape)`` tensors."""
    out = {}
    for n in names:
        par = bound.declared[n]
        value = np.broadcast_to(np.asarray(par.default, dtype=np.float64), par.shape).copy()
        out[n] = torch.as_tensor(value, dtype=DTYPE).expand(batch, *par.shape)
    return out


def compare_instance(problem, x0, theta=None, runtime=None, parametrization=None) -> dict:
    """QP (RTI and converged SQP) versus NLP on any declared problem, open loop, cold start.

    Builds :class:`~lmpcil.mpc.LinearizedMPC` with one linearization (``qp_rti``, along the
    zero-input rollout) and re-linearized to convergence (``qp_sqp``: ``sqp_iters=50``,
    ``sqp_tol=1e-10``) and :class:`~lmpcil.mpc.nlp.NLPMPC` (IPOPT, polished) on ``problem`` and
    solves from the states ``x0`` (B, nx). ``theta`` / ``runtime``: the learnable / runtime
    parameters (dicts or tensors as for the layers; None: the declared defaults).

    Returns
    -------
    dict
        ``rti_vs_nlp`` and ``sqp_vs_nlp``: ``max_abs_u0_diff``, ``max_abs_u_diff`` (whole
        plan), ``max_abs_x_diff`` and ``per_state_u0``; ``nlp_active_rows``: constraint name
        -> active rows per state; ``sqp_iterations``, ``nlp_status``, ``u0_nlp``.
    """
    from ..mpc import LayerConfig, LinearizedMPC
    from ..mpc.layer import check_state
    from ..mpc.nlp import NLPMPC

    dyn = problem.dynamics
    x0 = check_state(x0, dyn.nx, dyn.states)
    batch = x0.shape[0]
    layers: dict[str, Any] = {
        "qp_rti": LinearizedMPC(problem, LayerConfig(), parametrization),
        "qp_sqp": LinearizedMPC(problem, LayerConfig(sqp_iters=50, sqp_tol=1e-10), parametrization),
        "nlp": NLPMPC(problem, parametrization=parametrization),
    }
    bound = layers["nlp"].parametrization
    if theta is None:
        theta = _defaults(bound, bound.learnable, batch)
    if runtime is None:
        runtime = _defaults(bound, bound.runtime, batch)
    res = {}
    with torch.no_grad():
        for name, layer in layers.items():
            layer.reset()
            res[name] = layer(x0, theta, runtime)
    ref = res["nlp"]
    out: dict = {"problem": problem.name, "states": batch, "horizon": problem.horizon}
    for key, name in (("rti_vs_nlp", "qp_rti"), ("sqp_vs_nlp", "qp_sqp")):
        du0 = (res[name].u0 - ref.u0).abs().amax(dim=1)
        out[key] = {
            "max_abs_u0_diff": float(du0.max()),
            "max_abs_u_diff": float((res[name].u - ref.u).abs().max()),
            "max_abs_x_diff": float((res[name].x - ref.x).abs().max()),
            "per_state_u0": du0.tolist(),
        }
    out["nlp_active_rows"] = {k: v.flatten(1).sum(1).tolist() for k, v in ref.info.active.items()}
    out["sqp_iterations"] = int(res["qp_sqp"].info.sqp_iterations)
    out["nlp_status"] = list(ref.info.status)
    out["u0_nlp"] = ref.u0.tolist()
    return out


def run_second_instance(
    track, n_positions: int, lane_width: float = DEFAULT_LANE_WIDTH, edge_target: float = 2.6
) -> dict:
    """:func:`compare_instance` on :mod:`lmpcil.problems.kinematic_car` (when it is there).

    States as :func:`open_loop_states` (per position an interior one on the centerline and an
    edge one 0.1 m inside the lane heading outward with the offset target ``d_ref`` beyond the
    edge), at the problem's default speed reference; other parameters at their defaults.
    """
    try:
        from ..problems import kinematic_car as kc
    except ImportError as exc:  # pragma: no cover - depends on the installed tree
        return {"skipped": f"lmpcil.problems.kinematic_car is not available ({exc})"}
    problem = kc.kinematic_car_problem(track, lane_width=lane_width)
    speed = float(np.mean(problem.parameter("v_ref").default))
    curves = track.curves()
    rows, refs, labels = [], [], []
    for i in range(n_positions):
        c = curves[i % len(curves)]
        s = (c.s_start - 15.0 + (i // len(curves)) * 7.0) % track.length
        side = -1.0 if c.kappa_peak > 0 else 1.0
        for kind, d, th, dref in (
            ("interior", 0.0, 0.0, 0.0),
            ("edge", side * (lane_width / 2 - 0.1), side * 0.02, side * edge_target),
        ):
            x = torch.zeros(len(kc.STATES), dtype=DTYPE)
            x[kc.S], x[kc.D], x[kc.TH], x[kc.V] = s, d, th, speed
            rows.append(x)
            refs.append(dref)
            labels.append(f"{kind} s={s:.0f} d={d:+.2f} d_ref={dref:+.1f}")
    x0 = torch.stack(rows)
    theta = {"W_d": torch.ones(len(rows), dtype=DTYPE), "d_ref": torch.tensor(refs, dtype=DTYPE)}
    out = compare_instance(problem, x0, theta)
    out["labels"] = labels
    return out


# ------------------------------------------------------------------------------ plots
def plot_open_loop(plans: dict, labels: list[str], lane_width: float, which: list[int]):
    """Planned ``d_k`` of the variants (top) and their distance to the NLP's (bottom, log)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0 * len(which), 5.6), constrained_layout=True)
    axes = fig.subplots(2, len(which), squeeze=False, sharex=True)
    styles = {"qp_rti": ("tab:orange", "--"), "qp_sqp": ("tab:blue", "-"), "nlp": ("k", ":")}
    for col, i in enumerate(which):
        top, bottom = axes[0, col], axes[1, col]
        ref = plans["nlp"]["d"][i].numpy()
        for name, plan in plans.items():
            color, ls = styles.get(name, (None, "-"))
            d = plan["d"][i].numpy()
            top.plot(d, color=color, ls=ls, lw=1.6, label=name)
            if name != "nlp":
                bottom.semilogy(
                    np.maximum(np.abs(d - ref), 1e-17),
                    color=color,
                    ls=ls,
                    lw=1.4,
                    label=f"|{name} - nlp|",
                )
        for edge in (-lane_width / 2, lane_width / 2):
            top.axhline(edge, color="0.2", lw=1.2)
        top.set_title(labels[i], fontsize=9)
        top.set_ylabel("planned d [m]")
        bottom.set_ylabel("|d - d_nlp| [m]")
        bottom.set_xlabel("k")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    return fig


# ------------------------------------------------------------------------------ report
def _f(v, digits: int = 3) -> str:
    return fmt(v, digits + 1, sci=True)


#: The closed-loop metrics of the report's table, in its order (those every variant has).
_CLOSED_LOOP_ROWS = (
    "safety_violations",
    "max_excursion_m",
    "max_abs_d",
    "comfort",
    "max_abs_ay",
    "lateral_jerk_rms",
    "rms_steering_rate",
    "min_tlc_s",
    "max_abs_d_diff_to_nlp",
    "ms_per_step",
)


def _report_open_loop(ol: dict) -> list[str]:
    """The report's open-loop section: first inputs per state, differences per pair."""
    lines = [
        "## Open loop (cold start)",
        "",
        "| state | NLP active lane rows | u0 rti | u0 sqp | u0 nlp |",
        "|---|---|---|---|---|",
    ]
    for st in ol["states"]:
        lines.append(
            f"| {st['label']} | {st['nlp_active_lane_rows']} | {_f(st['u0_qp_rti'])} "
            f"| {_f(st['u0_qp_sqp'])} | {_f(st['u0_nlp'])} |"
        )
    lines += [
        "",
        "| pair | max abs u0 diff [rad/s] | max abs planned d diff [m] |",
        "|---|---|---|",
    ]
    for key in ("rti_vs_nlp", "sqp_vs_nlp"):
        lines.append(
            f"| {key} | {_f(ol[key]['max_abs_u0_diff'])} | {_f(ol[key]['max_abs_d_diff'])} |"
        )
    return lines


def _report_gradients(gr: dict, n_states: int) -> list[str]:
    """The report's gradient section: relative differences per pair of variants."""
    lines = [
        f"## Gradients of `{gr['loss']}` w.r.t. (W_d, W_th, W_dd, dbar, x0)",
        "",
        f"Relative difference `||g_a - g_b|| / ||g_b||` over the {n_states} "
        f"states; fd = central differences of the NLP (step {gr['fd_eps']:g}).",
        "",
        "| pair | median | max |",
        "|---|---|---|",
    ]
    for key, _, _ in GRAD_PAIRS:
        lines.append(f"| {key} | {_f(gr[key]['median'])} | {_f(gr[key]['max'])} |")
    return lines


def _report_closed_loop(cl: dict, steps: int, lap: int) -> list[str]:
    """The report's closed-loop section: the metrics of every variant over ``steps``."""
    length = (
        "one full lap"
        if steps >= lap
        else f"{steps} steps = {steps * 0.1:.0f} s, {100 * steps / lap:.0f}% of a lap"
    )
    names = list(cl)
    lines = [
        f"## Closed loop on the nonlinear plant ({length}, from s = 0)",
        "",
        *header("metric", *names),
    ]
    for k in _CLOSED_LOOP_ROWS:
        if all(k in cl[n] for n in names):
            lines.append(table_row(k, *(_f(cl[n][k]) for n in names)))
    return lines


def _report_learning(le: dict) -> list[str]:
    """The report's learning section: the parameters and losses learned through each layer."""
    lines = [
        f"## Learning: MPC-BCO on D1 laps 1-2 ({le['windows']} windows of "
        f"{le['window_s']:g} s, one batch, {le['steps']} Adam step(s), lr {le['lr']:g}, "
        f"seed {le['seed']}, gradient through the model)",
        "",
        "| layer | W_d | W_th | W_dd | dbar [m] | initial loss | final loss [m^2] | s / step |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in ("qp_rti", "nlp"):
        r = le[n]
        lv = r["learned"]
        lines.append(
            f"| {n} | {_f(lv['W_d'], 4)} | {_f(lv['W_th'], 4)} | {_f(lv['W_dd'], 4)} "
            f"| {_f(lv['dbar'], 4)} | {_f(r['initial_loss'], 4)} | "
            f"{_f(r['final_loss'], 4)} | {_f(r['seconds_per_step'])} |"
        )
    d = le["qp_vs_nlp"]
    lines += [
        "",
        f"QP vs NLP after learning: largest parameter difference "
        f"{_f(d['max_abs_param_diff'])}, final-loss difference {_f(d['final_loss_diff'])} "
        "m^2 (loss: sum over t >= t_s of (d - d*)^2, mean over the windows).",
    ]
    return lines


def _report_second_instance(second: dict) -> list[str]:
    """The report's section on the kinematic car (or why it was skipped)."""
    lines = ["## Second instance: QP vs NLP on `lmpcil.problems.kinematic_car`", ""]
    if "skipped" in second:
        return [*lines, f"Skipped: {second['skipped']}."]
    lines += [
        f"Problem `{second['problem']}`, N = {second['horizon']}, "
        f"{second['states']} states (interior and edge, cold start); converged "
        f"SQP in {second['sqp_iterations']} linearizations at most. Active rows "
        "of the NLP: "
        + ", ".join(f"{k} {sum(v)}" for k, v in second["nlp_active_rows"].items())
        + ".",
        "",
        "| pair | max abs u0 diff | max abs u diff (plan) |",
        "|---|---|---|",
    ]
    for key in ("rti_vs_nlp", "sqp_vs_nlp"):
        lines.append(
            f"| {key} | {_f(second[key]['max_abs_u0_diff'])} | "
            f"{_f(second[key]['max_abs_u_diff'])} |"
        )
    return lines


def _report_timing(tm: dict) -> list[str]:
    """The report's timing section: ms per warm solve and per backward pass, per variant."""
    lines = [
        "## Timing (batch 1, same run)",
        "",
        "| variant | ms per warm solve | median | ms per gradient (backward) |",
        "|---|---|---|---|",
    ]
    for n, t in tm.items():
        lines.append(
            f"| {n} | {_f(t['solve_ms'])} | {_f(t['solve_ms_median'])} | {_f(t['gradient_ms'])} |"
        )
    return lines


def report_markdown(res: dict) -> str:
    """REPORT.md text of :func:`run_comparison`'s results."""
    ol = res["open_loop"]
    lines = [
        "# QP-MPC versus NLP-MPC",
        "",
        f"quick = {res['quick']}; wall time {res['wall_s']:.0f} s on this machine "
        f"(torch threads 1). Settings: `{res['settings']}`.",
        "",
        "Variants: `qp_rti` one linearization per call; `qp_sqp` re-linearized to "
        "convergence (tol 1e-10, at most 50 QPs, Gauss-Newton gradient); `nlp` CasADi/IPOPT, "
        "gradient by the implicit function theorem on the exact KKT system. Parameters "
        "(W_d, W_th, W_dd, dbar) = (1, 1, 1, 0), lane 4.5 m, N = 20, dt = 0.1 s.",
        "",
        *_report_open_loop(ol),
        "",
        *_report_gradients(res["gradients"], len(ol["states"])),
        "",
        *_report_closed_loop(res["closed_loop"], res["closed_loop_steps"], res["lap_steps"]),
        "",
        *_report_learning(res["learning"]),
    ]
    second = res.get("second_instance")
    if second is not None:
        lines += ["", *_report_second_instance(second)]
    lines += ["", *_report_timing(res["timing"])]
    lines += ["", "![open loop](open_loop.png)", "", "![closed loop](closed_loop.png)", ""]
    return "\n".join(lines)


@one_thread()
def run_comparison(
    out_dir,
    quick: bool = False,
    progress: bool = True,
    settings: CompareSettings | None = None,
    dataset=None,
    overwrite: bool = False,
) -> dict:
    """Run the QP-versus-NLP study and write ``REPORT.md``, ``results.json`` and plots.

    Parameters
    ----------
    out_dir : str or Path
        Output folder, written all or nothing (:func:`lmpcil._io.output_dir`); an existing one
        is refused before anything runs unless ``overwrite``.
    quick : bool
        :meth:`CompareSettings.quick` sizes (a few minutes on 2 cores) instead of the full
        ones; ignored when ``settings`` is given.
    progress : bool
        Progress bars.
    settings : CompareSettings, optional
        Explicit sizes (e.g. :meth:`CompareSettings.tiny` for tests).
    dataset : Dataset, optional
        D1 demonstrations (default: the shipped ``D1``).

    Returns
    -------
    dict
        The content of ``results.json``: ``open_loop``, ``gradients``, ``closed_loop``,
        ``learning``, ``timing``, ``second_instance`` (:func:`run_second_instance`) and run
        information.

    Raises
    ------
    MissingDependencyError
        CasADi (extra ``nlp``) is not installed.
    """
    from ..road import load_track

    settings = settings or (CompareSettings.quick() if quick else CompareSettings())
    out = check_target(out_dir, overwrite, kind="dir")
    t_all = time.perf_counter()
    track = load_track()
    vehicle = VehicleParams()
    lane_width = DEFAULT_LANE_WIDTH
    layers = _layers(track, vehicle, lane_width)
    x0, theta, open_loop, gradients, open_fig = _open_loop_section(
        layers, track, lane_width, settings
    )
    closed, steps, full, closed_fig = _closed_loop_section(
        layers, track, vehicle, lane_width, settings.closed_loop_steps, progress
    )
    learning = run_learning(layers, track, vehicle, settings, dataset, progress)
    timing = _timing_section(layers, track, vehicle, lane_width, settings, x0, theta)
    second = run_second_instance(track, settings.n_positions, lane_width, settings.edge_target)
    results = {
        "quick": bool(quick),
        "settings": asdict(settings),
        "lane_width_m": lane_width,
        "parameters": dict(THETA0),
        "closed_loop_steps": steps,
        "lap_steps": full,
        "open_loop": open_loop,
        "gradients": gradients,
        "closed_loop": closed,
        "learning": learning,
        "timing": timing,
        "second_instance": second,
        "wall_s": time.perf_counter() - t_all,
    }
    figures = {"open_loop.png": open_fig, "closed_loop.png": closed_fig}
    _write_outputs(out, overwrite, figures, results)
    return results


def _open_loop_section(layers: dict, track, lane_width: float, settings: CompareSettings):
    """The open-loop states, their comparison and gradients (:func:`run_open_loop`) and
    the figure of the first plans: ``(x0, theta, open_loop, gradients, figure)``."""
    x0, theta, labels = open_loop_states(
        track, lane_width, settings.n_positions, settings.edge_heading, settings.edge_target
    )
    open_loop, gradients, plans = run_open_loop(layers, x0, theta, labels, settings.fd_eps)
    which = [0, 1] if len(labels) > 1 else [0]
    return x0, theta, open_loop, gradients, plot_open_loop(plans, labels, lane_width, which)


def _closed_loop_section(
    layers: dict, track, vehicle: VehicleParams, lane_width: float, steps, progress: bool
):
    """The closed loops of :func:`run_closed_loop` over ``steps`` (None: one lap) and their
    figure: ``(metrics, steps, steps of a lap, figure)``."""
    from ..learning import lap_steps
    from ..plots import plot_lap

    full = lap_steps(track.length, vehicle.vx)
    steps = steps or full
    closed, runs = run_closed_loop(layers, track, vehicle, lane_width, steps, progress)
    figure = plot_lap(
        runs, track, lane_width, title=f"closed loop, {steps} steps, params (1, 1, 1, 0)"
    )
    return closed, steps, full, figure


def _timing_section(
    layers: dict, track, vehicle, lane_width: float, settings: CompareSettings, x0, theta
) -> dict:
    """:func:`run_timing` of the variants and of the NLP solved by CasADi's SQP method."""
    from ..problems.lane_keeping import LaneKeepingConfig, LaneKeepingNLP
    from .settings import D1_PARAMS

    extra = {
        "nlp_sqpmethod": LaneKeepingNLP(
            track, vehicle, LaneKeepingConfig(lane_width=lane_width), D1_PARAMS, solver="sqpmethod"
        )
    }
    return run_timing(
        layers, extra, track, vehicle, settings.timing_calls, settings.grad_calls, x0, theta
    )


def _write_outputs(out, overwrite: bool, figures: dict, results: dict) -> None:
    """The figures, ``results.json`` and ``REPORT.md`` into ``out``, all or nothing."""
    from ..plots import save_figure

    with output_dir(out, "compare", overwrite) as tmp:
        for name, fig in figures.items():
            save_figure(fig, tmp / name)
        write_json(tmp / "results.json", results)
        write_text(tmp / "REPORT.md", report_markdown(results))


__all__ = [
    "CompareSettings",
    "compare_instance",
    "open_loop_states",
    "plot_open_loop",
    "report_markdown",
    "run_closed_loop",
    "run_comparison",
    "run_learning",
    "run_open_loop",
    "run_second_instance",
    "run_timing",
]
