"""Evaluating a policy in closed loop on demonstration windows and full laps.

Definitions of the reported metrics (per policy, over the evaluated sub-trajectories)
-------------------------------------------------------------------------------------
Each evaluated window is a 10 s demonstration piece; the policy is run in closed loop on the
plant from the window's first state for ``T = 100`` steps.

* ``imitation_sq`` [m^2]: ``sum_{t >= t_s} (d_t - d*_t)^2`` (the training loss, ``t_s = 5 s``),
  averaged over the windows (the paper's ``||d - d*||^2``).
* ``imitation_rms_m`` [m]: RMS of ``d_t - d*_t`` over the same samples of all windows.
* ``safety_violations``: number of samples with ``|d| > w/2`` over all windows (summed).
* ``max_excursion_m`` [m]: largest ``|d| - w/2`` (0 when never outside).
* ``comfort`` [m^2/s^3]: ``integral a_y^2 dt`` over a window (trapezoidal), averaged.
* ``lap_*``: the same keys for full laps driven from each held-out lap's first state (``d*``
  interpolated at the policy's ``s``).

The human's entries are the demonstration's own (imitation 0 by definition).
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InfeasibleError, InvalidInputError
from ..learning import ContextHead, StaticHead, StiffnessScaleHead
from ..metrics import comfort, lateral_acceleration_frenet, safety
from ..mpc import WarmStart
from ..paper import DT, TH, VY, D, R, S
from ..vehicle import NonlinearPlant, VehicleParams
from ..vehicle.plant import check_plant
from ..vehicle.resolve import resolve_plant
from .settings import ExperimentSettings, select_laps


def _mean(values) -> float:
    """The mean of a list of numbers, as a float."""
    return float(np.mean(np.asarray(values, dtype=np.float64)))


def _windows(laps, settings: ExperimentSettings, track, stride_s=None):
    from ..human import WindowDataset

    ds = WindowDataset(
        laps,
        window_s=settings.window_s,
        stride_s=settings.stride_s if stride_s is None else stride_s,
        track=track,
    )
    items = [ds[i] for i in range(len(ds))]
    if not items:
        raise InvalidInputError("no complete window in the selected laps")
    return (
        torch.stack([it["x"][0] for it in items]),
        torch.stack([it["d"] for it in items]),
        items,
    )


def _sample_windows(laps, settings, track, count: int, seed: int):
    x0, d, items = _windows(laps, settings, track, stride_s=1.0)
    idx = torch.randperm(len(items), generator=torch.Generator().manual_seed(seed))[:count]
    return x0[idx], d[idx], [items[i] for i in idx.tolist()]


def _centered(x: torch.Tensor) -> torch.Tensor:
    """The same ``s`` on the centerline, aligned with the road, wheels straight."""
    out = torch.zeros_like(x)
    out[:, S] = x[:, S]
    return out


def soft_twin(policy):
    """The MPC policy ``policy`` with its lane rows soft (L1 + quadratic slack,
    ``LaneKeepingConfig(soft=True)``), sharing its head, model and parametrization: the
    fallback of :func:`closed_loop_eval` for a step whose hard QP is infeasible. None for a
    policy without a lane-keeping QP-MPC (a network) or one whose rows are already soft."""
    from dataclasses import replace as _replace

    from ..learning import MPCPolicyNet
    from ..problems.lane_keeping import QPMPC, LaneKeepingConfig

    mpc = getattr(policy, "mpc", None)
    cfg = getattr(mpc, "config", None)
    if not isinstance(policy, MPCPolicyNet) or not isinstance(mpc, QPMPC):
        return None
    if not isinstance(cfg, LaneKeepingConfig) or cfg.soft:
        return None
    from ..mpc.problem import Parametrization

    bound = mpc.parametrization  # the same roles and fixed values, rebound to the soft rows
    params = Parametrization(
        learnable=tuple(bound.learnable), runtime=tuple(bound.runtime), fixed=dict(bound.fixed)
    )
    soft = QPMPC(policy.track, mpc.vehicle, _replace(cfg, soft=True), params)
    return MPCPolicyNet(policy.head, soft, policy.track)


def closed_loop_eval(
    policy,
    plant,
    x0: torch.Tensor,
    steps: int,
    lane_width: float,
    initial_guess: torch.Tensor | None = None,
    observation_noise: tuple | None = None,
    noise_seed: int = 0,
    return_inputs: bool = False,
    events: dict | None = None,
    fallback: bool = True,
    disturbance=None,
):
    """Batched closed loop under no_grad; returns states (B, T+1, 6) and a_y (B, T+1) (and
    the inputs (B, T), the policy's steering rates, with ``return_inputs``).

    A step whose hard MPC QP is infeasible for an element (the car has drifted past the edge
    the model predicted it would hold) is solved for that element with the same policy's lane
    rows soft (``fallback``, :func:`soft_twin`), counted in ``events["fallback"]``; the
    element goes on. An element that leaves the road (``|d| > 3 w``), or whose MPC is
    infeasible with ``fallback=False`` (or with soft rows too), is frozen from then on (its
    last state repeated), so the metrics stay finite and count it. ``initial_guess``
    (B, N, 1): inputs along which an MPC policy linearizes its first call (default: zero
    input, the cold start). ``observation_noise``: the sd of white Gaussian noise added to
    the ``d`` [m] and heading error [rad] the policy sees (not to the plant), drawn from a
    generator seeded with ``noise_seed``; either may be a ``(B,)`` tensor, one sd per element.
    ``disturbance``: a callable ``(plant, step)`` called before each step (a wind gust that
    sets the multi-body car's external force, :class:`lmpcil.studies.ladders.WindGust`).
    ``events``: a dict filled with the elements frozen and the step,
    ``{"infeasible": {b: step}, "left_road": {b: step}, "fallback": {b: steps solved soft}}``.
    """
    if events is not None:
        events.update(infeasible={}, left_road={}, fallback={})
    twin = None  # the soft twin, built the first time a hard QP is infeasible
    if x0.shape[0] == 0:  # no window: empty results of the documented shapes
        empty = (x0.new_zeros(0, steps + 1, x0.shape[-1]), x0.new_zeros(0, steps + 1))
        return (*empty, x0.new_zeros(0, steps)) if return_inputs else empty
    if initial_guess is not None:
        policy.reset(WarmStart.from_inputs(initial_guess))
    elif hasattr(policy, "reset"):
        policy.reset()
    with torch.no_grad():
        xp = plant.initial_state(x0)
        xs, ays = [plant.observe(xp)], [plant.lateral_acceleration(xp)]
        alive = torch.ones(x0.shape[0], dtype=torch.bool)
        gen = torch.Generator().manual_seed(int(noise_seed))
        us = []
        for step in range(steps):
            x = plant.observe(xp)
            if observation_noise is not None:
                x = x.clone()
                x[:, D] += observation_noise[0] * torch.randn(
                    x.shape[0], generator=gen, dtype=x.dtype
                )
                x[:, TH] += observation_noise[1] * torch.randn(
                    x.shape[0], generator=gen, dtype=x.dtype
                )
            soft_now = torch.zeros_like(alive)
            while True:  # a dead element is fed a centered state; its input is not applied
                safe = torch.where((alive & ~soft_now).unsqueeze(-1), x, _centered(x))
                try:
                    u = policy(safe)
                    break
                except InfeasibleError as exc:
                    b = int(exc.batch_index)
                    if not alive[b] or soft_now[b]:
                        raise  # infeasible even at the centered state: a real error
                    if fallback and twin is None:
                        twin = soft_twin(policy)
                    if twin is not None:
                        soft_now[b] = True  # this step solved with soft rows, below
                    else:
                        alive[b] = False
                        if events is not None:
                            events["infeasible"][b] = step
                    if hasattr(policy, "reset"):
                        policy.reset()
            if soft_now.any():
                u = _soft_step(twin, x, u, soft_now, alive, events, step)
            us.append(torch.where(alive, u.flatten(1)[:, 0] if u.dim() > 1 else u, 0.0))
            if disturbance is not None:
                disturbance(plant, step)
            nxt = plant.step(xp, u)
            xp = torch.where(alive.unsqueeze(-1), nxt, xp)
            x_new = plant.observe(xp)
            off = alive & (x_new[:, D].abs() > 3 * lane_width)
            if events is not None:
                for b in torch.nonzero(off).flatten().tolist():
                    events["left_road"][b] = step + 1
            alive &= ~off
            xs.append(x_new)
            ays.append(torch.where(alive, plant.lateral_acceleration(xp), 0.0))
    if return_inputs:
        u_all = torch.stack(us, 1) if us else torch.zeros(x0.shape[0], 0, dtype=x0.dtype)
        return torch.stack(xs, 1), torch.stack(ays, 1), u_all
    return torch.stack(xs, 1), torch.stack(ays, 1)


def _soft_step(twin, x, u, soft_now, alive, events, step):
    """``u`` with the rows of ``soft_now`` (their hard QP infeasible) solved by the soft
    ``twin`` from a cold start; an element infeasible with soft rows too is frozen (``alive``
    cleared, counted as infeasible)."""
    idx = torch.nonzero(soft_now).flatten()
    u = u.clone()
    twin.reset()
    try:
        u_soft = twin(x[idx])
    except InfeasibleError as exc:  # soft rows cannot be infeasible; a real failure if so
        b = int(idx[int(exc.batch_index)])
        alive[b] = False
        if events is not None:
            events["infeasible"][b] = step
        return u
    u[idx] = u_soft.reshape(u[idx].shape)
    if events is not None:
        for b in idx.tolist():
            events["fallback"][b] = events["fallback"].get(b, 0) + 1
    return u


def window_metrics(states, a_y, d_ref, lane_width: float, t_start: int, dt: float = DT):
    """The metric keys of this module's docstring for a batch of closed-loop windows."""
    d = states[:, :, D].numpy()
    ref = d_ref.numpy()
    err = d[:, t_start:] - ref[:, t_start:]
    sq = float(np.mean(np.sum(err**2, axis=1)))
    viol = sum(safety(row, lane_width).violations for row in d)
    exc = max(safety(row, lane_width).max_excursion_m for row in d)
    ay = a_y.numpy()
    comf = _mean([comfort(row, dt).integral_ay2 for row in ay])
    late = _mean([comfort(row[t_start:], dt).integral_ay2 for row in ay])
    return {
        "imitation_sq": sq,
        "imitation_rms_m": float(np.sqrt(np.mean(err**2))),
        "safety_violations": int(viol),
        "max_excursion_m": float(exc),
        "comfort": comf,
        "comfort_after_ts": late,
    }


def _human_ay(items, dt: float = DT) -> np.ndarray:
    """``a_y = vy_dot + vx r`` of the demonstration windows (n, T+1) (the CSV's own a_y column
    is the same signal)."""
    x = np.stack([it["x"].numpy() for it in items])
    return lateral_acceleration_frenet(x[..., VY], x[..., R], VehicleParams().vx, dt)


def human_metrics(items, lane_width: float, dt: float = DT, t_start: int = 50):
    """Metrics of the demonstration windows themselves."""
    d = np.stack([it["d"].numpy() for it in items])
    ay_rows = _human_ay(items, dt)
    return {
        "imitation_sq": 0.0,
        "imitation_rms_m": 0.0,
        "safety_violations": int(sum(safety(r, lane_width).violations for r in d)),
        "max_excursion_m": float(max(safety(r, lane_width).max_excursion_m for r in d)),
        "comfort": _mean([comfort(r, dt).integral_ay2 for r in ay_rows]),
        "comfort_after_ts": _mean([comfort(r[t_start:], dt).integral_ay2 for r in ay_rows]),
    }


def lap_metrics(policy, plant, laps, lane_width: float, track):
    """Full-lap closed loop from each lap's first state; returns (metrics, states)."""
    x0 = torch.stack([torch.as_tensor(lap.states[0], dtype=torch.float64) for lap in laps])
    steps = min(lap.n for lap in laps) - 1
    states, a_y = closed_loop_eval(policy, plant, x0, steps, lane_width)
    refs = []
    for b, lap in enumerate(laps):
        s_pol = states[b, :, S].numpy()
        refs.append(np.interp(s_pol, lap.s, lap.d))
    m = window_metrics(states, a_y, torch.as_tensor(np.stack(refs)), lane_width, 0)
    return {f"lap_{k}": v for k, v in m.items()}, states


def learned_values(policy) -> dict:
    head = getattr(policy, "head", None)
    return head.values() if isinstance(head, (StaticHead, ContextHead, StiffnessScaleHead)) else {}


def evaluate(
    policy,
    dataset,
    laps: list[int],
    settings: ExperimentSettings,
    track,
    with_laps: bool | None = None,
    plant="nonlinear",
) -> tuple[dict, dict]:
    """Closed-loop metrics on ``settings.val_windows`` random windows (seeded) and full laps,
    on ``plant``; returns ``(policy metrics, the human's metrics on the same windows)``.

    ``plant``: a name of :data:`lmpcil.vehicle.PLANTS`, ``"auto"`` (the car the dataset's
    ``meta.json`` names), a car file, or a :class:`~lmpcil.vehicle.Plant` object built on
    ``track`` (:func:`~lmpcil.vehicle.resolve_plant`); its ``describe()`` says which car the
    numbers come from."""
    from ..human import check_dataset_track

    check_dataset_track(dataset, track)
    vehicle = VehicleParams()
    plant = resolve_plant(plant, track, meta=getattr(dataset, "meta", None), params=vehicle)
    check_plant(plant, dt=DT)
    w = dataset.lane_width
    sel = select_laps(dataset, laps)
    x0, d_ref, items = _sample_windows(
        sel, settings, track, settings.val_windows, settings.seed + 1
    )
    steps = d_ref.shape[1] - 1
    t_start = round(settings.t_start_s / DT)
    events: dict = {}
    states, a_y = closed_loop_eval(policy, plant, x0, steps, w, events=events)
    res = window_metrics(states, a_y, d_ref, w, t_start)
    res["fallback_steps"] = int(sum(events["fallback"].values()))
    res["infeasible"] = len(events["infeasible"])
    res.update(learned_values(policy))
    if settings.eval_laps if with_laps is None else with_laps:
        lap_m, _ = lap_metrics(policy, plant, sel, w, track)
        res.update(lap_m)
    return res, human_metrics(items, w, t_start=t_start)


# ------------------------------------------------------------------------------ run folders
def lap_trajectories(
    policies, lap, track, lane_width: float, steps: int | None = None, plant=None
) -> dict:
    """The demonstration of ``lap`` and each policy's closed loop from its first state.

    ``policies``: ``(label, policy)`` pairs; ``steps`` (default: the whole lap) 0.1 s steps on
    ``plant`` (default the Pacejka plant). Returns ``{label: Trajectory}`` with
    ``"demonstration"`` first, for :func:`lmpcil.plots.plot_lap`.
    """
    from ..learning import Trajectory

    steps = lap.n - 1 if steps is None else min(int(steps), lap.n - 1)
    plant = plant or NonlinearPlant(VehicleParams(), track)
    x0 = torch.as_tensor(lap.states[0], dtype=torch.float64).unsqueeze(0)
    runs = {
        "demonstration": Trajectory(
            lap.t[: steps + 1],
            lap.states[: steps + 1],
            lap["steering_rate"][:steps, None],
            lap["lateral_acceleration"][: steps + 1],
        )
    }
    for label, policy in policies:
        st, ay = closed_loop_eval(policy, plant, x0, steps, lane_width)
        runs[label] = Trajectory(
            np.arange(steps + 1) * 0.1, st[0].numpy(), np.zeros((steps, 1)), ay[0].numpy()
        )
    return runs


__all__ = [
    "closed_loop_eval",
    "evaluate",
    "human_metrics",
    "lap_metrics",
    "lap_trajectories",
    "learned_values",
    "window_metrics",
]
