"""The paper's experiments on our demonstrations: D1 static costs, D2 indirect controller, BCO.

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

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ._io import write_json, write_text
from .errors import InfeasibleError, InvalidInputError, UnknownOptionError
from .learning import (
    IndirectHead,
    MLPPolicy,
    MPCPolicyNet,
    StaticHead,
    TrainConfig,
    Trainer,
    pretrain_indirect,
)
from .metrics import comfort, safety
from .model import D, FrenetBicycle, S, VehicleParams
from .plant import NonlinearPlant
from .problems.lane_keeping import QPMPC, MPCConfig, Parametrization

EXPERIMENTS = ("d1-static", "d2-indirect", "bco")
D1_PARAMS = Parametrization(learnable=("W_d", "W_th", "W_dd", "dbar"), fixed={"W_N": 0.0})
D2_PARAMS = Parametrization(learnable=("dbar_N",),
                            fixed={"W_d": 0.0, "W_th": 1.0, "W_dd": 1.0, "W_N": 1.0})


@dataclass(frozen=True)
class ExperimentSettings:
    """Sizes of one experiment run (the paper's values where it gives them)."""

    epochs: int = 8
    lr: float = 0.1
    lr_mlp: float = 3e-3
    lr_decay: float = 0.85
    batch_size: int = 10
    window_s: float = 10.0
    t_start_s: float = 5.0
    stride_s: float = 5.0
    max_batches_per_epoch: int | None = None
    val_windows: int = 5
    sl_epochs: int = 400
    gradient: str = "model"
    seed: int = 0
    eval_laps: bool = True

    @classmethod
    def quick(cls) -> ExperimentSettings:
        """Reduced sizes for the README's main job (minutes on 2 cores)."""
        return cls(epochs=4, stride_s=10.0, max_batches_per_epoch=3, val_windows=5,
                   sl_epochs=300, eval_laps=False)


def parse_laps(text: str) -> list[int]:
    """``"1-2"`` -> [1, 2]; ``"9,10"`` -> [9, 10]; ``"3"`` -> [3]."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            if "-" in part:
                a, b = (int(v) for v in part.split("-"))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError as exc:
        raise InvalidInputError(f"laps must look like '1-2' or '9,10', got {text!r}") from exc
    return out


def select_laps(dataset, numbers: list[int]):
    """The laps of ``dataset`` with these numbers (error naming the missing ones)."""
    by_num = {lap.number: lap for lap in dataset.laps}
    missing = [n for n in numbers if n not in by_num]
    if missing:
        raise InvalidInputError(
            f"dataset {dataset.name} has no lap(s) {missing}; it has {sorted(by_num)}"
        )
    return [by_num[n] for n in numbers]


def _windows(laps, settings: ExperimentSettings, track, stride_s=None):
    from .demos import WindowDataset

    ds = WindowDataset(laps, window_s=settings.window_s,
                       stride_s=settings.stride_s if stride_s is None else stride_s, track=track)
    items = [ds[i] for i in range(len(ds))]
    if not items:
        raise InvalidInputError("no complete window in the selected laps")
    return (torch.stack([it["x"][0] for it in items]), torch.stack([it["d"] for it in items]),
            items)


def _sample_windows(laps, settings, track, count: int, seed: int):
    x0, d, items = _windows(laps, settings, track, stride_s=1.0)
    idx = torch.randperm(len(items), generator=torch.Generator().manual_seed(seed))[:count]
    return x0[idx], d[idx], [items[i] for i in idx.tolist()]


def make_policy(kind: str, track, lane_width: float, vehicle: VehicleParams, seed: int = 0):
    """A fresh policy for ``kind`` in :data:`EXPERIMENTS`."""
    if kind == "d1-static":
        mpc = QPMPC(track, vehicle, MPCConfig(lane_width=lane_width), D1_PARAMS)
        return MPCPolicyNet(StaticHead(lane_width), mpc, track)
    if kind == "d2-indirect":
        mpc = QPMPC(track, vehicle, MPCConfig(lane_width=lane_width), D2_PARAMS)
        return MPCPolicyNet(IndirectHead(seed=seed), mpc, track)
    if kind == "bco":
        return MLPPolicy(track, seed=seed)
    raise UnknownOptionError(f"unknown experiment {kind!r}; expected one of {EXPERIMENTS}")


def _centered(x: torch.Tensor) -> torch.Tensor:
    """The same ``s`` on the centerline, aligned with the road, wheels straight."""
    out = torch.zeros_like(x)
    out[:, S] = x[:, S]
    return out


def closed_loop_eval(policy, plant, x0: torch.Tensor, steps: int, lane_width: float):
    """Batched closed loop under no_grad; returns states (B, T+1, 6) and a_y (B, T+1).

    An element that leaves the road (``|d| > 3 w``) or whose MPC becomes infeasible is
    frozen from then on (its last state repeated), so the metrics stay finite and count it.
    """
    if hasattr(policy, "reset"):
        policy.reset()
    with torch.no_grad():
        xp = plant.initial_state(x0)
        xs, ays = [plant.observe(xp)], [plant.lateral_acceleration(xp)]
        alive = torch.ones(x0.shape[0], dtype=torch.bool)
        for _ in range(steps):
            x = plant.observe(xp)
            while True:  # a dead element is fed a centered state; its input is not applied
                safe = torch.where(alive.unsqueeze(-1), x, _centered(x))
                try:
                    u = policy(safe)
                    break
                except InfeasibleError as exc:
                    if not alive[exc.batch_index]:
                        raise  # infeasible even at the centered state: a real error
                    alive[exc.batch_index] = False
                    if hasattr(policy, "reset"):
                        policy.reset()
            nxt = plant.step(xp, u)
            xp = torch.where(alive.unsqueeze(-1), nxt, xp)
            x_new = plant.observe(xp)
            alive &= x_new[:, D].abs() <= 3 * lane_width
            xs.append(x_new)
            ays.append(torch.where(alive, plant.lateral_acceleration(xp), 0.0))
    return torch.stack(xs, 1), torch.stack(ays, 1)


def window_metrics(states, a_y, d_ref, lane_width: float, t_start: int, dt: float = 0.1):
    """The metric keys of this module's docstring for a batch of closed-loop windows."""
    d = states[:, :, D].numpy()
    ref = d_ref.numpy()
    err = d[:, t_start:] - ref[:, t_start:]
    sq = float(np.mean(np.sum(err**2, axis=1)))
    viol = sum(safety(row, lane_width).violations for row in d)
    exc = max(safety(row, lane_width).max_excursion_m for row in d)
    comf = float(np.mean([comfort(row, dt).integral_ay2 for row in a_y.numpy()]))
    return {"imitation_sq": sq, "imitation_rms_m": float(np.sqrt(np.mean(err**2))),
            "safety_violations": int(viol), "max_excursion_m": float(exc), "comfort": comf}


def human_metrics(items, lane_width: float, dt: float = 0.1):
    """Metrics of the demonstration windows themselves."""
    d = np.stack([it["d"].numpy() for it in items])
    ay_rows = []
    for it in items:
        x = it["x"].numpy()
        # a_y of the recorded car: vy_dot + vx r (the CSV's own a_y column is the same signal)
        ay_rows.append(np.gradient(x[:, 0], dt) + (50 / 3.6) * x[:, 1])
    return {"imitation_sq": 0.0, "imitation_rms_m": 0.0,
            "safety_violations": int(sum(safety(r, lane_width).violations for r in d)),
            "max_excursion_m": float(max(safety(r, lane_width).max_excursion_m for r in d)),
            "comfort": float(np.mean([comfort(r, dt).integral_ay2 for r in ay_rows]))}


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
    return head.values() if isinstance(head, StaticHead) else {}


def train_experiment(kind: str, dataset, train_laps: list[int], val_laps: list[int],
                     settings: ExperimentSettings, track, progress: bool = True,
                     policy=None, pretrain: bool = True) -> dict:
    """Train one experiment; returns a dict with the policy, history and timing."""
    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    w = dataset.lane_width
    tr = select_laps(dataset, train_laps)
    va = select_laps(dataset, val_laps)
    x0, d_ref, _ = _windows(tr, settings, track)
    # Model selection uses every window of the held-out laps (5 random windows, as reported
    # in Table 2, are too few to rank epochs); evaluate() reports the paper's 5 windows.
    vx0, vd, _ = _windows(va, settings, track)
    policy = policy or make_policy(kind, track, w, vehicle, settings.seed)
    out: dict = {"kind": kind}
    if kind == "d2-indirect" and settings.sl_epochs > 0 and pretrain:
        out["sl_loss"] = supervised_pretrain(policy.head, tr, settings, track)
        out["sl_state"] = {k: v.clone() for k, v in policy.head.state_dict().items()}
    lr = settings.lr_mlp if kind in ("bco", "d2-indirect") else settings.lr
    cfg = TrainConfig(epochs=settings.epochs, batch_size=settings.batch_size, lr=lr,
                      window_s=settings.window_s, t_start_s=settings.t_start_s,
                      gradient=settings.gradient, seed=settings.seed,
                      max_batches_per_epoch=settings.max_batches_per_epoch,
                      lr_decay=settings.lr_decay)
    trainer = Trainer(policy, plant, cfg, FrenetBicycle(vehicle, track))
    t0 = time.perf_counter()
    hist = trainer.train(x0, d_ref, vx0, vd, progress=progress)
    out.update(policy=policy, history=hist, wall_s=time.perf_counter() - t0,
               seconds_per_step=float(np.median(hist.step_seconds)) if hist.step_seconds else None,
               train_windows=int(x0.shape[0]), learned=learned_values(policy))
    return out


def supervised_pretrain(head: IndirectHead, laps, settings: ExperimentSettings, track):
    """SL of the indirect controller on 2 s windows (input: curvature ahead at the start,
    target: ``d`` at the end); returns the loss history."""
    _, _, items = _windows(laps, replace(settings, window_s=2.0), track, stride_s=0.5)
    chi = torch.stack([it["kappa_ahead"][0] for it in items])
    target = torch.stack([it["d"][-1] for it in items])
    return pretrain_indirect(head, chi, target, epochs=settings.sl_epochs, seed=settings.seed)


def evaluate(policy, dataset, laps: list[int], settings: ExperimentSettings, track,
             with_laps: bool | None = None) -> dict:
    """Closed-loop metrics on ``settings.val_windows`` random windows (seeded) and full laps."""
    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    w = dataset.lane_width
    sel = select_laps(dataset, laps)
    x0, d_ref, items = _sample_windows(sel, settings, track, settings.val_windows,
                                       settings.seed + 1)
    steps = d_ref.shape[1] - 1
    t_start = round(settings.t_start_s / 0.1)
    states, a_y = closed_loop_eval(policy, plant, x0, steps, w)
    res = window_metrics(states, a_y, d_ref, w, t_start)
    res.update(learned_values(policy))
    if settings.eval_laps if with_laps is None else with_laps:
        lap_m, _ = lap_metrics(policy, plant, sel, w, track)
        res.update(lap_m)
    return res, human_metrics(items, w)


# ------------------------------------------------------------------------------ run folders
def save_run(run_dir: Path, kind: str, data_dir: str, train_laps, val_laps,
             settings: ExperimentSettings, result: dict, metrics: dict, track) -> None:
    """Write config.json, checkpoint.pt, metrics.json, loss.png and lap.png into ``run_dir``."""
    from .plots import plot_lap, save_figure
    from .simulate import Trajectory

    run_dir.mkdir(parents=True, exist_ok=True)
    config = {"experiment": kind, "data": str(data_dir), "train_laps": train_laps,
              "val_laps": val_laps, "settings": asdict(settings)}
    write_json(run_dir / "config.json", config)
    torch.save({"experiment": kind, "state_dict": result["policy"].state_dict(),
                "config": config}, run_dir / "checkpoint.pt")
    write_json(run_dir / "metrics.json", metrics)
    save_figure(plot_loss({kind: result["history"].val_loss},
                          train={kind: result["history"].train_loss}), run_dir / "loss.png")
    policy = result["policy"]
    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    from .demos import load_dataset

    ds = load_dataset(data_dir)
    lap = select_laps(ds, val_laps[:1])[0]
    steps = lap.n - 1
    x0 = torch.as_tensor(lap.states[0], dtype=torch.float64).unsqueeze(0)
    states, a_y = closed_loop_eval(policy, plant, x0, steps, ds.lane_width)
    runs = {
        "demonstration": Trajectory(lap.t, lap.states, lap["steering_rate"][:-1, None],
                                    lap["lateral_acceleration"]),
        kind: Trajectory(np.arange(steps + 1) * 0.1, states[0].numpy(),
                         np.zeros((steps, 1)), a_y[0].numpy()),
    }
    save_figure(plot_lap(runs, track, ds.lane_width, title=f"{kind}: lap {lap.number}"),
                run_dir / "lap.png")


def plot_loss(curves: dict, train: dict | None = None, title: str = "closed-loop imitation loss"):
    """Validation (and training) loss per epoch; returns a Figure."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5), constrained_layout=True)
    ax = fig.subplots()
    for name, vals in curves.items():
        ax.plot(range(len(vals)), vals, marker="o", label=f"{name} (validation)")
    for name, vals in (train or {}).items():
        ax.plot(range(len(vals)), vals, ls="--", label=f"{name} (train)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("sum_{t>=t_s} (d - d*)^2 [m^2]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def load_run(run_dir: Path, track):
    """Policy and config of a saved run."""
    ck = torch.load(Path(run_dir) / "checkpoint.pt", weights_only=False)
    cfg = ck["config"]
    from .demos import load_dataset

    ds = load_dataset(cfg["data"])
    policy = make_policy(ck["experiment"], track, ds.lane_width, VehicleParams())
    policy.load_state_dict(ck["state_dict"])
    return policy, cfg


# ------------------------------------------------------------------------------ reproduce
def reproduce(out: Path, data_root: Path | None = None, quick: bool = False,
              progress: bool = True) -> dict:
    """Table 1, Table 2 and the D2 study; writes ``out/REPORT.md``, ``out/results.json``."""
    from .demos import SHIPPED_DEMOS, load_dataset
    from .plots import plot_lap, save_figure
    from .simulate import Trajectory
    from .track import load_track

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    root = Path(data_root) if data_root is not None else SHIPPED_DEMOS
    settings = ExperimentSettings.quick() if quick else ExperimentSettings()
    track = load_track()
    d1 = load_dataset(root / "D1")
    d2 = load_dataset(root / "D2")
    val = [9, 10]
    t_all = time.perf_counter()

    table1, d1_runs = [], {}
    for pair in ([1, 2], [3, 4], [5, 6], [7, 8]):
        res = train_experiment("d1-static", d1, pair, val, settings, track, progress)
        d1_runs[f"{pair[0]}-{pair[1]}"] = res
        table1.append({"laps": f"{pair[0]}-{pair[1]}", **res["learned"],
                       "val_loss": res["history"].val_loss[res["history"].best_epoch],
                       "seconds_per_step": res["seconds_per_step"]})

    bco = train_experiment("bco", d1, [1, 2], val, settings, track, progress)
    mpc_eval, human = evaluate(d1_runs["1-2"]["policy"], d1, val, settings, track)
    bco_eval, _ = evaluate(bco["policy"], d1, val, settings, track)
    table2 = {"human": human, "bco": bco_eval, "mpc_bco": mpc_eval}

    # D2: supervised pretraining, then MPC-BCO refines the same network.
    sl_policy = make_policy("d2-indirect", track, d2.lane_width, VehicleParams(), settings.seed)
    sl_loss = supervised_pretrain(sl_policy.head, select_laps(d2, [1, 2]), settings, track)
    sl_eval, d2_human = evaluate(sl_policy, d2, val, settings, track)
    refined = make_policy("d2-indirect", track, d2.lane_width, VehicleParams(), settings.seed)
    refined.head.load_state_dict(sl_policy.head.state_dict())
    d2_res = train_experiment("d2-indirect", d2, [1, 2], val, settings, track, progress,
                              policy=refined, pretrain=False)
    d2_eval, _ = evaluate(refined, d2, val, settings, track)
    hist = d2_res["history"]
    d2_out = {"human": d2_human, "sl": {**sl_eval, "sl_loss_final": sl_loss[-1]},
              "mpc_bco": d2_eval, "loss_history": hist.val_loss,
              "train_loss_history": hist.train_loss,
              "closed_loop_loss_change": (min(hist.val_loss) - hist.val_loss[0])
              / hist.val_loss[0]}

    # Figures.
    save_figure(plot_loss({"d1 laps 1-2": d1_runs["1-2"]["history"].val_loss,
                           "bco laps 1-2": bco["history"].val_loss,
                           "d2 MPC-BCO after SL": hist.val_loss}), out / "loss.png")
    plant = NonlinearPlant(VehicleParams(), track)
    lap = select_laps(d2, [val[0]])[0]
    steps = lap.n - 1
    x0 = torch.as_tensor(lap.states[0], dtype=torch.float64).unsqueeze(0)
    runs = {"demonstration": Trajectory(lap.t, lap.states, lap["steering_rate"][:-1, None],
                                        lap["lateral_acceleration"])}
    for name, pol in (("SL", sl_policy), ("MPC-BCO", refined)):
        st, ay = closed_loop_eval(pol, plant, x0, steps, d2.lane_width)
        runs[name] = Trajectory(np.arange(steps + 1) * 0.1, st[0].numpy(),
                                np.zeros((steps, 1)), ay[0].numpy())
    save_figure(plot_lap(runs, track, d2.lane_width, title=f"D2, lap {lap.number}"),
                out / "d2_lap.png")
    lap1 = select_laps(d1, [val[0]])[0]
    x0 = torch.as_tensor(lap1.states[0], dtype=torch.float64).unsqueeze(0)
    runs = {"demonstration": Trajectory(lap1.t, lap1.states, lap1["steering_rate"][:-1, None],
                                        lap1["lateral_acceleration"])}
    before = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    for name, pol in (("before imitation", before), ("MPC-BCO laps 1-2", d1_runs["1-2"]["policy"]),
                      ("BCO", bco["policy"])):
        st, ay = closed_loop_eval(pol, plant, x0, lap1.n - 1, d1.lane_width)
        runs[name] = Trajectory(np.arange(lap1.n) * 0.1, st[0].numpy(),
                                np.zeros((lap1.n - 1, 1)), ay[0].numpy())
    save_figure(plot_lap(runs, track, d1.lane_width, title=f"D1, lap {lap1.number}"),
                out / "d1_lap.png")

    results = {"data": _display_path(root), "quick": quick, "settings": asdict(settings),
               "table1": table1, "table2": table2, "d2": d2_out,
               "wall_s": time.perf_counter() - t_all}
    write_json(out / "results.json", results)
    write_text(out / "REPORT.md", report_markdown(results))
    return results


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (reports stay
    portable), else absolute."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(Path(path).resolve())


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def report_markdown(results: dict) -> str:
    """REPORT.md text from :func:`reproduce`'s results."""
    lines = ["# MPC-BCO on the synthetic demonstrations", "",
             f"Data: `{results['data']}`; quick = {results['quick']}; "
             f"wall time {results['wall_s']:.0f} s on this machine.", "",
             "Metric definitions: see `lmpcil.experiments` (imitation_sq = sum over t >= 5 s of "
             "(d - d*)^2 [m^2], mean over 5 seeded random validation windows of 10 s from laps "
             "9-10; comfort = integral of a_y^2 dt [m^2/s^3]; safety = samples with |d| > w/2).",
             "", "## Table 1: learned static parameters (D1)", "",
             "| laps | W_d | W_th | W_dd | dbar [m] | val loss [m^2] |",
             "|---|---|---|---|---|---|"]
    for row in results["table1"]:
        lines.append(f"| {row['laps']} | {_fmt(row['W_d'])} | {_fmt(row['W_th'])} | "
                     f"{_fmt(row['W_dd'])} | {_fmt(row['dbar'])} | {_fmt(row['val_loss'])} |")
    keys = ("imitation_sq", "imitation_rms_m", "safety_violations", "max_excursion_m", "comfort")
    lines += ["", "## Table 2: validation (D1)", "", "| metric | BCO | MPC-BCO | human |",
              "|---|---|---|---|"]
    t2 = results["table2"]
    for k in keys:
        lines.append(f"| {k} | {_fmt(t2['bco'][k])} | {_fmt(t2['mpc_bco'][k])} | "
                     f"{_fmt(t2['human'][k])} |")
    d2 = results["d2"]
    lines += ["", "## D2: indirect controller, SL then MPC-BCO", "",
              "| metric | SL | MPC-BCO | human |", "|---|---|---|---|"]
    for k in keys:
        lines.append(f"| {k} | {_fmt(d2['sl'][k])} | {_fmt(d2['mpc_bco'][k])} | "
                     f"{_fmt(d2['human'][k])} |")
    losses = [round(v, 3) for v in d2["loss_history"]]
    lines += ["", f"Closed-loop validation loss during MPC-BCO: {losses}"
              f" (change from the SL start: {100 * d2['closed_loop_loss_change']:.0f}%).", "",
              "![loss](loss.png)", "", "![D1 lap](d1_lap.png)", "", "![D2 lap](d2_lap.png)", ""]
    return "\n".join(lines)
