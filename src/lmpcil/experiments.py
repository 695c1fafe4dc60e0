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

import math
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
    fit_bc,
    pretrain_indirect,
)
from .metrics import comfort, lateral_acceleration_frenet, safety
from .model import VY, D, FrenetBicycle, R, S, VehicleParams
from .plant import PLANTS, NonlinearPlant, make_plant
from .problems.lane_keeping import QPMPC, MPCConfig, Parametrization

EXPERIMENTS = ("d1-static", "d2-indirect", "bco", "bc", "bc-bco")
D1_PARAMS = Parametrization(learnable=("W_d", "W_th", "W_dd", "dbar"), fixed={"W_N": 0.0})
D2_PARAMS = Parametrization(
    learnable=("dbar_N",), fixed={"W_d": 0.0, "W_th": 1.0, "W_dd": 1.0, "W_N": 1.0}
)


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
    lr_bc: float = 3e-3
    bc_epochs: int = 1500
    train_plant: str = "nonlinear"

    def __post_init__(self) -> None:
        if self.train_plant not in PLANTS:
            raise InvalidInputError(
                f"train_plant must be one of {PLANTS}, got {self.train_plant!r}"
            )
        if self.train_plant == "commonroad" and self.gradient != "model":
            raise InvalidInputError(
                "training on the CommonRoad car needs gradient='model' (it is not differentiable)"
            )

    @classmethod
    def quick(cls) -> ExperimentSettings:
        """Reduced sizes for the README's main job (minutes on 2 cores)."""
        return cls(
            epochs=4,
            stride_s=10.0,
            max_batches_per_epoch=3,
            val_windows=5,
            sl_epochs=300,
            eval_laps=False,
            bc_epochs=600,
        )

    def base_lr(self, kind: str) -> float:
        """The learning rate of ``kind`` before any search (BC: its supervised rate)."""
        if kind == "bc":
            return self.lr_bc
        return self.lr_mlp if kind in ("bco", "bc-bco", "d2-indirect") else self.lr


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


def make_policy(kind: str, track, lane_width: float, vehicle: VehicleParams, seed: int = 0):
    """A fresh policy for ``kind`` in :data:`EXPERIMENTS`."""
    if kind == "d1-static":
        mpc = QPMPC(track, vehicle, MPCConfig(lane_width=lane_width), D1_PARAMS)
        return MPCPolicyNet(StaticHead(lane_width), mpc, track)
    if kind == "d2-indirect":
        mpc = QPMPC(track, vehicle, MPCConfig(lane_width=lane_width), D2_PARAMS)
        return MPCPolicyNet(IndirectHead(seed=seed), mpc, track)
    if kind in ("bco", "bc", "bc-bco"):
        return MLPPolicy(track, seed=seed)
    raise UnknownOptionError(f"unknown experiment {kind!r}; expected one of {EXPERIMENTS}")


def _centered(x: torch.Tensor) -> torch.Tensor:
    """The same ``s`` on the centerline, aligned with the road, wheels straight."""
    out = torch.zeros_like(x)
    out[:, S] = x[:, S]
    return out


def closed_loop_eval(
    policy,
    plant,
    x0: torch.Tensor,
    steps: int,
    lane_width: float,
    initial_guess: torch.Tensor | None = None,
):
    """Batched closed loop under no_grad; returns states (B, T+1, 6) and a_y (B, T+1).

    An element that leaves the road (``|d| > 3 w``) or whose MPC becomes infeasible is
    frozen from then on (its last state repeated), so the metrics stay finite and count it.
    ``initial_guess`` (B, N, 1): inputs along which an MPC policy linearizes its first call
    (default: zero input, the cold start).
    """
    if hasattr(policy, "reset"):
        policy.reset()
    if initial_guess is not None:
        policy.mpc.set_initial_guess(initial_guess)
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
    ay = a_y.numpy()
    comf = float(np.mean([comfort(row, dt).integral_ay2 for row in ay]))
    late = float(np.mean([comfort(row[t_start:], dt).integral_ay2 for row in ay]))
    return {
        "imitation_sq": sq,
        "imitation_rms_m": float(np.sqrt(np.mean(err**2))),
        "safety_violations": int(viol),
        "max_excursion_m": float(exc),
        "comfort": comf,
        "comfort_after_ts": late,
    }


def _human_ay(items, dt: float = 0.1) -> np.ndarray:
    """``a_y = vy_dot + vx r`` of the demonstration windows (n, T+1) (the CSV's own a_y column
    is the same signal)."""
    x = np.stack([it["x"].numpy() for it in items])
    return lateral_acceleration_frenet(x[..., VY], x[..., R], VehicleParams().vx, dt)


def human_metrics(items, lane_width: float, dt: float = 0.1, t_start: int = 50):
    """Metrics of the demonstration windows themselves."""
    d = np.stack([it["d"].numpy() for it in items])
    ay_rows = _human_ay(items, dt)
    return {
        "imitation_sq": 0.0,
        "imitation_rms_m": 0.0,
        "safety_violations": int(sum(safety(r, lane_width).violations for r in d)),
        "max_excursion_m": float(max(safety(r, lane_width).max_excursion_m for r in d)),
        "comfort": float(np.mean([comfort(r, dt).integral_ay2 for r in ay_rows])),
        "comfort_after_ts": float(
            np.mean([comfort(r[t_start:], dt).integral_ay2 for r in ay_rows])
        ),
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
    return head.values() if isinstance(head, StaticHead) else {}


def _samples(laps) -> tuple[torch.Tensor, torch.Tensor]:
    """Every demonstrated ``(x_k, u_k)`` pair of ``laps``: states (M, 6), steering rates (M,)."""
    xs = [torch.as_tensor(lap.states[:-1], dtype=torch.float64) for lap in laps]
    us = [torch.as_tensor(lap["steering_rate"][:-1], dtype=torch.float64) for lap in laps]
    return torch.cat(xs), torch.cat(us)


def train_experiment(
    kind: str,
    dataset,
    train_laps: list[int],
    val_laps: list[int],
    settings: ExperimentSettings,
    track,
    progress: bool = True,
    policy=None,
    pretrain: bool = True,
    lr: float | None = None,
    bc_lr: float | None = None,
) -> dict:
    """Train one experiment; returns a dict with the policy, history and timing.

    ``lr``: the learning rate (default :meth:`ExperimentSettings.base_lr`); for ``"bc"`` it is
    the supervised rate, for ``"bc-bco"`` the closed-loop one (its BC start uses ``bc_lr``,
    default ``settings.lr_bc``). ``"bc"`` has no closed-loop epochs: its history holds the
    validation loss of the cloned policy only. The closed loop runs on
    ``settings.train_plant``.
    """
    from .demos import check_dataset_track

    check_dataset_track(dataset, track)
    vehicle = VehicleParams()
    plant = make_plant(settings.train_plant, track, vehicle)
    w = dataset.lane_width
    tr = select_laps(dataset, train_laps)
    va = select_laps(dataset, val_laps)
    x0, d_ref, _ = _windows(tr, settings, track)
    # Model selection uses every window of the held-out laps (5 random windows, as reported
    # in Table 2, are too few to rank epochs); evaluate() reports the paper's 5 windows.
    vx0, vd, _ = _windows(va, settings, track)
    policy = policy or make_policy(kind, track, w, vehicle, settings.seed)
    lr = settings.base_lr(kind) if lr is None else float(lr)
    out: dict = {"kind": kind, "lr": lr, "train_plant": settings.train_plant}
    if kind == "d2-indirect" and settings.sl_epochs > 0 and pretrain:
        out["sl_loss"] = supervised_pretrain(policy.head, tr, settings, track)
        out["sl_state"] = {k: v.clone() for k, v in policy.head.state_dict().items()}
    if kind in ("bc", "bc-bco") and pretrain:
        first = lr if kind == "bc" else (settings.lr_bc if bc_lr is None else float(bc_lr))
        bc = fit_bc(
            policy,
            *_samples(tr),
            *_samples(va),
            epochs=settings.bc_epochs,
            lr=first,
            seed=settings.seed,
        )
        out["bc"] = {
            "lr": first,
            "train_loss_final": bc.train_loss[bc.best_epoch],
            "held_out_loss": bc.best_held_out,
            "best_epoch": bc.best_epoch,
            "epochs": settings.bc_epochs,
        }
    cfg = TrainConfig(
        epochs=0 if kind == "bc" else settings.epochs,
        batch_size=settings.batch_size,
        lr=lr,
        window_s=settings.window_s,
        t_start_s=settings.t_start_s,
        gradient=settings.gradient,
        seed=settings.seed,
        max_batches_per_epoch=settings.max_batches_per_epoch,
        lr_decay=settings.lr_decay,
    )
    trainer = Trainer(policy, plant, cfg, FrenetBicycle(vehicle, track))
    t0 = time.perf_counter()
    hist = trainer.train(x0, d_ref, vx0, vd, progress=progress)
    out.update(
        policy=policy,
        history=hist,
        wall_s=time.perf_counter() - t0,
        seconds_per_step=float(np.median(hist.step_seconds)) if hist.step_seconds else None,
        train_windows=int(x0.shape[0]),
        learned=learned_values(policy),
        val_loss=hist.val_loss[hist.best_epoch],
    )
    return out


#: Factors of the base learning rate tried by the searches of :func:`reproduce`.
LR_FACTORS = (1 / 3, 1.0, 3.0)


def supervised_pretrain(head: IndirectHead, laps, settings: ExperimentSettings, track):
    """SL of the indirect controller on 2 s windows (input: curvature ahead at the start,
    target: ``d`` at the end); returns the loss history."""
    _, _, items = _windows(laps, replace(settings, window_s=2.0), track, stride_s=0.5)
    chi = torch.stack([it["kappa_ahead"][0] for it in items])
    target = torch.stack([it["d"][-1] for it in items])
    return pretrain_indirect(head, chi, target, epochs=settings.sl_epochs, seed=settings.seed)


def evaluate(
    policy,
    dataset,
    laps: list[int],
    settings: ExperimentSettings,
    track,
    with_laps: bool | None = None,
    plant: str = "nonlinear",
) -> tuple[dict, dict]:
    """Closed-loop metrics on ``settings.val_windows`` random windows (seeded) and full laps,
    on the plant named ``plant`` (:data:`lmpcil.plant.PLANTS`); returns ``(policy metrics,
    the human's metrics on the same windows)``."""
    from .demos import check_dataset_track

    check_dataset_track(dataset, track)
    vehicle = VehicleParams()
    plant = make_plant(plant, track, vehicle)
    w = dataset.lane_width
    sel = select_laps(dataset, laps)
    x0, d_ref, items = _sample_windows(
        sel, settings, track, settings.val_windows, settings.seed + 1
    )
    steps = d_ref.shape[1] - 1
    t_start = round(settings.t_start_s / 0.1)
    states, a_y = closed_loop_eval(policy, plant, x0, steps, w)
    res = window_metrics(states, a_y, d_ref, w, t_start)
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
    from .simulate import Trajectory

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


def save_run(
    run_dir: Path,
    kind: str,
    data_dir: str,
    train_laps,
    val_laps,
    settings: ExperimentSettings,
    result: dict,
    metrics: dict,
    track,
) -> None:
    """Write config.json, checkpoint.pt, metrics.json, loss.png and lap.png into ``run_dir``."""
    from .plots import plot_lap, save_figure

    run_dir.mkdir(parents=True, exist_ok=True)
    config = {
        "experiment": kind,
        "data": str(data_dir),
        "train_laps": train_laps,
        "val_laps": val_laps,
        "settings": asdict(settings),
    }
    write_json(run_dir / "config.json", config)
    torch.save(
        {"experiment": kind, "state_dict": result["policy"].state_dict(), "config": config},
        run_dir / "checkpoint.pt",
    )
    write_json(run_dir / "metrics.json", metrics)
    save_figure(
        plot_loss({kind: result["history"].val_loss}, train={kind: result["history"].train_loss}),
        run_dir / "loss.png",
    )
    from .demos import load_dataset

    ds = load_dataset(data_dir)
    lap = select_laps(ds, val_laps[:1])[0]
    runs = lap_trajectories([(kind, result["policy"])], lap, track, ds.lane_width)
    save_figure(
        plot_lap(runs, track, ds.lane_width, title=f"{kind}: lap {lap.number}"), run_dir / "lap.png"
    )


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


RUN_FILES = ("config.json", "checkpoint.pt", "metrics.json")


def load_run(run_dir: Path, track):
    """Policy and config of a saved run (``lmpcil train``'s directory layout).

    Raises :class:`InvalidInputError` naming the directory and the missing files when it is not
    a complete run directory.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InvalidInputError(
            f"run directory {run_dir} does not exist; give the --out "
            "directory of an `lmpcil train` run"
        )
    missing = [name for name in RUN_FILES if not (run_dir / name).is_file()]
    if missing:
        raise InvalidInputError(
            f"run directory {run_dir} is incomplete: missing "
            f"{', '.join(missing)} (an interrupted `lmpcil train`? run it "
            "again)"
        )
    try:
        ck = torch.load(run_dir / "checkpoint.pt", weights_only=False)
        cfg = ck["config"]
        ck["experiment"], ck["state_dict"]  # noqa: B018 - the keys a checkpoint must have
    except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint
        raise InvalidInputError(
            f"{run_dir / 'checkpoint.pt'} is not an lmpcil checkpoint ({type(exc).__name__}: {exc})"
        ) from exc
    from .demos import load_dataset

    ds = load_dataset(cfg["data"])
    policy = make_policy(ck["experiment"], track, ds.lane_width, VehicleParams())
    policy.load_state_dict(ck["state_dict"])
    return policy, cfg


# ------------------------------------------------------------------------------ reproduce
#: Laps of :func:`reproduce`: training pairs, the validation lap (epoch selection and the
#: learning-rate searches) and the test lap (every reported table).
TRAIN_PAIRS = ([1, 2], [3, 4], [5, 6], [7, 8])
VAL_LAPS, TEST_LAPS = [9], [10]
D1_POLICIES = ("human", "bc", "bc_bco", "bco", "mpc_bco")
D2_POLICIES = ("human", "sl", "mpc_bco")
METRIC_KEYS = (
    "imitation_sq",
    "imitation_rms_m",
    "safety_violations",
    "max_excursion_m",
    "comfort",
    "comfort_after_ts",
)


#: The trained policies of :func:`reproduce`: ``key -> (experiment, dataset)``.
REPRO_RUNS = {
    "mpc_bco": ("d1-static", "D1"),
    "bco": ("bco", "D1"),
    "bc": ("bc", "D1"),
    "bc_bco": ("bc-bco", "D1"),
    "d2_mpc_bco": ("d2-indirect", "D2"),
}


@dataclass(frozen=True)
class _Source:
    """Where the tasks of :func:`reproduce` read their data: the root with ``D1/`` and
    ``D2/``, and the track file (None: the shipped track)."""

    root: str
    track: str | None = None


def _load(root: _Source, name: str):
    from .demos import load_dataset
    from .track import load_track

    return load_track(root.track), load_dataset(Path(root.root) / name)


def _policy_from(kind: str, state: dict, track, dataset, seed: int):
    policy = make_policy(kind, track, dataset.lane_width, VehicleParams(), seed)
    policy.load_state_dict(state)
    return policy


def _train_task(
    key: str,
    root: _Source,
    pair: list[int],
    settings: ExperimentSettings,
    lr: float,
    bc_lr: float | None = None,
    init_state: dict | None = None,
) -> dict:
    """One training run of :func:`reproduce` (a task: plain data in, plain data out)."""
    kind, name = REPRO_RUNS[key]
    track, ds = _load(root, name)
    policy = (
        None if init_state is None else _policy_from(kind, init_state, track, ds, settings.seed)
    )
    res = train_experiment(
        kind,
        ds,
        pair,
        VAL_LAPS,
        settings,
        track,
        progress=False,
        policy=policy,
        pretrain=init_state is None,
        lr=lr,
        bc_lr=bc_lr,
    )
    h = res["history"]
    return {
        "key": key,
        "lr": res["lr"],
        "val_loss": res["val_loss"],
        "learned": res["learned"],
        "seconds_per_step": res["seconds_per_step"],
        "bc": res.get("bc"),
        "history": {"val_loss": h.val_loss, "train_loss": h.train_loss, "best_epoch": h.best_epoch},
        "state": {k: v.detach().clone() for k, v in res["policy"].state_dict().items()},
    }


def _eval_task(
    kind: str, name: str, root: _Source, state: dict, settings: ExperimentSettings, plant: str
) -> tuple[dict, dict]:
    """:func:`evaluate` of a saved policy on the test lap (a task)."""
    track, ds = _load(root, name)
    return evaluate(
        _policy_from(kind, state, track, ds, settings.seed),
        ds,
        TEST_LAPS,
        settings,
        track,
        plant=plant,
    )


def _transient_task(root: _Source, state: dict, settings: ExperimentSettings) -> dict:
    track, ds = _load(root, "D1")
    return transient_study(
        _policy_from("d1-static", state, track, ds, settings.seed), ds, TEST_LAPS, settings, track
    )


def _sl_start(root: _Source, settings: ExperimentSettings) -> tuple[dict, list[float]]:
    """D2's supervised starting point (state dict, loss history)."""
    track, d2 = _load(root, "D2")
    policy = make_policy("d2-indirect", track, d2.lane_width, VehicleParams(), settings.seed)
    loss = supervised_pretrain(policy.head, select_laps(d2, TRAIN_PAIRS[0]), settings, track)
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}, loss


def _run_all(
    root: _Source, settings: ExperimentSettings, seeds: list[int], lr_factors, ex, progress: bool
) -> tuple[dict, list[dict]]:
    """Every training and evaluation of :func:`reproduce`, as independent tasks on ``ex``.

    Phases: (1) the learning-rate searches of the first seed (every key x factor); (2) BC + BCO
    (it starts from the chosen BC) and Table 1's other lap pairs; (3) every run of the other
    seeds with the chosen rates; (4) every evaluation and the transient study.
    """
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc=f"reproduce [{ex.backend}]", unit="task", total=0)

    def run(calls):
        if bar is not None:
            bar.total += len(calls)
            bar.refresh()
        return ex.map(calls, on_result=(lambda i, r: bar.update(1)) if bar is not None else None)

    sts = {s: replace(settings, seed=s) for s in seeds}
    sl = {s: _sl_start(root, sts[s]) for s in seeds}
    first, pair = seeds[0], TRAIN_PAIRS[0]
    runs: dict[int, dict] = {s: {} for s in seeds}
    table1: dict[int, dict] = {s: {} for s in seeds}
    lrs: dict = {}

    def call(key, s, lr, p=pair, **kw):
        if key == "d2_mpc_bco":
            kw["init_state"] = sl[s][0]
        return (_train_task, (key, root, p, sts[s], lr), kw)

    def choose(key, results):
        best = min(results, key=lambda r: r["val_loss"])  # first minimum, in factor order
        lrs[key] = {
            "lr": best["lr"],
            "search": [{"lr": r["lr"], "val_loss": r["val_loss"]} for r in results],
        }
        runs[first][key] = best

    keys = ("mpc_bco", "bco", "bc", "d2_mpc_bco")
    base = {k: settings.base_lr(REPRO_RUNS[k][0]) for k in REPRO_RUNS}
    res = run([call(k, first, base[k] * f) for k in keys for f in lr_factors])
    for j, k in enumerate(keys):
        choose(k, res[j * len(lr_factors) : (j + 1) * len(lr_factors)])
    calls = [call("bc_bco", first, base["bc_bco"] * f, bc_lr=lrs["bc"]["lr"]) for f in lr_factors]
    calls += [call("mpc_bco", first, lrs["mpc_bco"]["lr"], p=p) for p in TRAIN_PAIRS[1:]]
    res = run(calls)
    choose("bc_bco", res[: len(lr_factors)])
    table1[first] = dict(
        zip((f"{p[0]}-{p[1]}" for p in TRAIN_PAIRS[1:]), res[len(lr_factors) :], strict=True)
    )
    calls, where = [], []
    for s in seeds[1:]:
        for k in REPRO_RUNS:
            kw = {"bc_lr": lrs["bc"]["lr"]} if k == "bc_bco" else {}
            calls.append(call(k, s, lrs[k]["lr"], **kw))
            where.append((s, k))
        for p in TRAIN_PAIRS[1:]:
            calls.append(call("mpc_bco", s, lrs["mpc_bco"]["lr"], p=p))
            where.append((s, f"{p[0]}-{p[1]}"))
    for (s, k), r in zip(where, run(calls), strict=True):
        (runs if k in REPRO_RUNS else table1)[s][k] = r
    for s in seeds:
        table1[s]["1-2"] = runs[s]["mpc_bco"]
    calls = []
    where_eval: list[tuple[int, str | None, str]] = []
    for s in seeds:
        for plant in PLANTS:
            for k in ("bc", "bc_bco", "bco", "mpc_bco", "d2_mpc_bco", "sl"):
                kind, name = REPRO_RUNS.get(k, ("d2-indirect", "D2"))
                state = sl[s][0] if k == "sl" else runs[s][k]["state"]
                calls.append((_eval_task, (kind, name, root, state, sts[s], plant), {}))
                where_eval.append((s, plant, k))
        calls.append((_transient_task, (root, runs[s]["mpc_bco"]["state"], sts[s]), {}))
        where_eval.append((s, None, "transient"))
    evals: dict = {}
    for key, r in zip(where_eval, run(calls), strict=True):
        evals[key] = r
    if bar is not None:
        bar.close()
    per_seed = []
    for s in seeds:
        table2, d2_tab = {}, {}
        for plant in PLANTS:
            row = {k: evals[(s, plant, k)][0] for k in ("bc", "bc_bco", "bco", "mpc_bco")}
            table2[plant] = {"human": evals[(s, plant, "mpc_bco")][1], **row}
            sl_m, d2_human = evals[(s, plant, "sl")]
            d2_tab[plant] = {
                "human": d2_human,
                "sl": {**sl_m, "sl_loss_final": sl[s][1][-1]},
                "mpc_bco": evals[(s, plant, "d2_mpc_bco")][0],
            }
        hist = runs[s]["d2_mpc_bco"]["history"]["val_loss"]
        train_hist = runs[s]["d2_mpc_bco"]["history"]["train_loss"]
        per_seed.append(
            {
                "seed": s,
                "table1": [
                    {
                        "laps": lp,
                        **table1[s][lp]["learned"],
                        "val_loss": table1[s][lp]["val_loss"],
                        "seconds_per_step": table1[s][lp]["seconds_per_step"],
                    }
                    for lp in (f"{p[0]}-{p[1]}" for p in TRAIN_PAIRS)
                ],
                "table2": table2,
                "d2": d2_tab,
                "bc": {k: runs[s][k]["bc"] for k in ("bc", "bc_bco")},
                "transient": evals[(s, None, "transient")],
                "d2_training": {
                    "loss_history": hist,
                    "train_loss_history": train_hist,
                    "closed_loop_loss_change": (min(hist) - hist[0]) / hist[0],
                },
                "histories": {
                    "d1 MPC-BCO": runs[s]["mpc_bco"]["history"]["val_loss"],
                    "BCO": runs[s]["bco"]["history"]["val_loss"],
                    "BC + BCO": runs[s]["bc_bco"]["history"]["val_loss"],
                    "d2 MPC-BCO after SL": hist,
                },
                "seconds_per_step": {
                    k: runs[s][k]["seconds_per_step"] for k in ("mpc_bco", "bco", "bc_bco")
                },
            }
        )
    states = {k: runs[first][k]["state"] for k in REPRO_RUNS}
    states["sl"] = sl[first][0]
    return {"lrs": lrs, "states": states}, per_seed


def transient_study(policy, dataset, laps, settings: ExperimentSettings, track) -> dict:
    """Does a warm start from the demonstration's recent inputs remove the start transient?

    On the test windows of :func:`evaluate` (Pacejka plant), the MPC policy's first call is
    linearized (a) along zero input (the cold start of every table) and (b) along the
    demonstrated input just before the window, held over the horizon. Reported: comfort over
    the first second and over the window, and the peak ``|a_y|`` in the first second, for
    both and for the human.
    """
    from .metrics import comfort as comfort_of

    vehicle = VehicleParams()
    plant = NonlinearPlant(vehicle, track)
    sel = select_laps(dataset, laps)
    x0, d_ref, items = _sample_windows(
        sel, settings, track, settings.val_windows, settings.seed + 1
    )
    steps = d_ref.shape[1] - 1
    by_lap = {lap.number: lap for lap in sel}
    prev = torch.tensor(
        [
            float(by_lap[int(it["lap"])]["steering_rate"][max(int(it["start"]) - 1, 0)])
            for it in items
        ],
        dtype=torch.float64,
    )
    horizon = policy.mpc.horizon
    guess = prev.reshape(-1, 1, 1).expand(-1, horizon, 1).clone()
    # the human's own next N inputs: an oracle linearization point, to see whether the
    # linearization matters at all
    nxt = []
    for it in items:
        u = by_lap[int(it["lap"])]["steering_rate"]
        seg = u[int(it["start"]) : int(it["start"]) + horizon]
        nxt.append(np.concatenate([seg, np.full(horizon - len(seg), seg[-1])]))
    oracle = torch.as_tensor(np.stack(nxt), dtype=torch.float64).unsqueeze(-1)
    first = round(1.0 / 0.1)
    out = {}
    human_ay = _human_ay(items)
    out["human"] = {
        "comfort_first_s": float(
            np.mean([comfort_of(a[: first + 1]).integral_ay2 for a in human_ay])
        ),
        "peak_ay_first_s": float(np.mean([np.abs(a[: first + 1]).max() for a in human_ay])),
    }
    u_first = {}
    for name, g in (
        ("cold", None),
        ("warm_recent_input", guess),
        ("warm_demo_next_inputs", oracle),
    ):
        _, a_y = closed_loop_eval(policy, plant, x0, steps, dataset.lane_width, initial_guess=g)
        ay = a_y.numpy()
        policy.reset()
        if g is not None:
            policy.mpc.set_initial_guess(g)
        with torch.no_grad():
            u_first[name] = policy(x0).reshape(-1)
        out[name] = {
            "comfort_first_s": float(
                np.mean([comfort_of(r[: first + 1]).integral_ay2 for r in ay])
            ),
            "peak_ay_first_s": float(np.mean(np.abs(ay[:, : first + 1]).max(axis=1))),
            "comfort": float(np.mean([comfort_of(r).integral_ay2 for r in ay])),
            "mean_abs_guess": 0.0 if g is None else float(g.abs().mean()),
            "first_input_change_vs_cold": float((u_first[name] - u_first["cold"]).abs().max()),
        }
    return out


def _aggregate(values: list):
    """One number per seed -> the number (one seed) or ``{"mean", "sd"}`` (sample sd)."""
    first = values[0]
    if isinstance(first, dict):
        return {k: _aggregate([v[k] for v in values]) for k in first}
    if isinstance(first, list):
        if all(isinstance(v, list) and len(v) == len(first) for v in values):
            return [_aggregate([v[i] for v in values]) for i in range(len(first))]
        return first
    if isinstance(first, bool) or not isinstance(first, (int, float)):
        return first
    if len(values) == 1:
        return first
    arr = np.asarray(values, dtype=np.float64)
    return {"mean": float(arr.mean()), "sd": float(arr.std(ddof=1))}


def _mean_sd(v) -> tuple[float, float]:
    if isinstance(v, dict):
        return v["mean"], v["sd"]
    return float(v), 0.0


def significant_differences(results: dict) -> list[dict]:
    """MPC-BCO against each other policy, per plant and metric, where the difference of the
    means exceeds twice the standard deviation of that difference,
    ``|m_a - m_b| > 2 sqrt(sd_a^2 + sd_b^2)`` (needs several seeds)."""
    out = []
    for table, others in (("table2", ("bc", "bc_bco", "bco", "human")), ("d2", ("sl", "human"))):
        for plant, rows in results[table].items():
            for other in others:
                for k in METRIC_KEYS:
                    if k not in rows["mpc_bco"] or k not in rows[other]:
                        continue
                    ma, sa = _mean_sd(rows["mpc_bco"][k])
                    mb, sb = _mean_sd(rows[other][k])
                    sd = math.sqrt(sa**2 + sb**2)
                    if sd > 0 and abs(ma - mb) > 2 * sd:
                        out.append(
                            {
                                "table": table,
                                "plant": plant,
                                "metric": k,
                                "mpc_bco": ma,
                                "other": other,
                                "other_value": mb,
                                "difference": ma - mb,
                                "sd_of_difference": sd,
                            }
                        )
    return out


def reproduce(
    out: Path,
    data_root: Path | None = None,
    quick: bool = False,
    progress: bool = True,
    seeds: int | None = None,
    train_plant: str = "nonlinear",
    lr_factors=LR_FACTORS,
    workers: int = 1,
    address: str | None = None,
    track_path: str | Path | None = None,
) -> dict:
    """Table 1, Table 2 (BC, BC + BCO, BCO, MPC-BCO) and the D2 study on both plants, over
    ``seeds`` seeds (default 3, quick 1); writes ``out/REPORT.md``, ``out/results.json`` and
    the figures.

    The learning rates are searched on the first seed (the lowest closed-loop loss on validation lap
    :data:`VAL_LAPS`) and kept for the others; every table is on the test lap
    :data:`TEST_LAPS`. ``lr_factors``: the multiples of each base rate tried
    (:data:`LR_FACTORS`). The independent runs and evaluations are tasks of a
    :class:`lmpcil.parallel.Executor`: in this process (``workers=1``), on a local Ray instance
    (``workers > 1``) or on the cluster at ``address``; the results do not depend on which.
    ``track_path``: the track file the demonstrations were recorded on (default: the shipped
    track).
    """
    from .demos import SHIPPED_DEMOS, check_dataset_track, load_dataset
    from .parallel import Executor
    from .track import load_track

    torch.set_num_threads(1)
    seeds = (1 if quick else 3) if seeds is None else seeds
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InvalidInputError(f"seeds must be an integer >= 1, got {seeds!r}")
    out = Path(out)
    root = Path(data_root) if data_root is not None else SHIPPED_DEMOS
    settings = ExperimentSettings.quick() if quick else ExperimentSettings()
    settings = replace(settings, train_plant=train_plant)
    if track_path is not None:
        track_path = Path(track_path).resolve()  # the tasks may run in another directory
    track = load_track(track_path)
    d1 = load_dataset(root / "D1")
    d2 = load_dataset(root / "D2")
    for ds in (d1, d2):  # before any task starts or anything is written
        check_dataset_track(ds, track)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    seed_list = [settings.seed + i for i in range(seeds)]
    with Executor(workers, address, name="lmpcil reproduce") as ex:
        backend = ex.backend
        shared, per_seed = _run_all(
            _Source(str(root.resolve()), None if track_path is None else str(track_path)),
            settings,
            seed_list,
            tuple(lr_factors),
            ex,
            progress,
        )
    agg = _aggregate(
        [
            {
                k: r[k]
                for k in (
                    "table1",
                    "table2",
                    "d2",
                    "bc",
                    "transient",
                    "d2_training",
                    "seconds_per_step",
                )
            }
            for r in per_seed
        ]
    )
    results = {
        "data": _display_path(root),
        "track": track.name + ("" if track.closed else " (open road)"),
        "quick": quick,
        "settings": asdict(settings),
        "seeds": seed_list,
        "train_plant": train_plant,
        "val_laps": VAL_LAPS,
        "test_laps": TEST_LAPS,
        "lr": shared["lrs"],
        "backend": backend,
        "workers": workers,
        **agg,
        "per_seed": [{k: r[k] for k in ("seed", "table2", "d2")} for r in per_seed],
    }
    results["significant"] = significant_differences(results) if seeds > 1 else []
    states = shared["states"]
    policies = {
        k: _policy_from(
            REPRO_RUNS[k][0], states[k], track, d1 if REPRO_RUNS[k][1] == "D1" else d2, seed_list[0]
        )
        for k in REPRO_RUNS
    }
    policies["sl"] = _policy_from("d2-indirect", states["sl"], track, d2, seed_list[0])
    _reproduce_figures(out, per_seed[0]["histories"], policies, d1, d2, track)
    results["wall_s"] = time.perf_counter() - t_all
    write_json(out / "results.json", results)
    write_text(out / "REPORT.md", report_markdown(results))
    return results


def _reproduce_figures(out: Path, histories: dict, policies: dict, d1, d2, track) -> None:
    from .plots import plot_lap, save_figure

    save_figure(plot_loss(histories), out / "loss.png")

    def lap_runs(dataset, named):
        lap = select_laps(dataset, [TEST_LAPS[0]])[0]
        return lap, lap_trajectories(named, lap, track, dataset.lane_width)

    lap, runs = lap_runs(d2, (("SL", policies["sl"]), ("MPC-BCO", policies["d2_mpc_bco"])))
    save_figure(
        plot_lap(runs, track, d2.lane_width, title=f"D2, lap {lap.number}"), out / "d2_lap.png"
    )
    before = make_policy("d1-static", track, d1.lane_width, VehicleParams())
    lap, runs = lap_runs(
        d1,
        (
            ("before imitation", before),
            ("MPC-BCO", policies["mpc_bco"]),
            ("BC", policies["bc"]),
            ("BC + BCO", policies["bc_bco"]),
            ("BCO", policies["bco"]),
        ),
    )
    save_figure(
        plot_lap(runs, track, d1.lane_width, title=f"D1, lap {lap.number} (Pacejka plant)"),
        out / "d1_lap.png",
    )


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (reports stay
    portable), else absolute."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(Path(path).resolve())


def _fmt(v) -> str:
    if isinstance(v, dict) and "mean" in v:
        return f"{v['mean']:.4g} +- {v['sd']:.2g}"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


_NAMES = {
    "human": "human",
    "bc": "BC",
    "bc_bco": "BC + BCO",
    "bco": "BCO (random start)",
    "mpc_bco": "MPC-BCO",
    "sl": "SL",
}
_PLANT_NAMES = {
    "commonroad": "CommonRoad multi-body car (the demonstrator's)",
    "nonlinear": "Pacejka plant",
}


def report_markdown(results: dict) -> str:
    """REPORT.md text from :func:`reproduce`'s results."""
    seeds = results["seeds"]
    several = len(seeds) > 1
    spread = (
        f"mean +- sample standard deviation over seeds {seeds}"
        if several
        else f"one seed ({seeds[0]})"
    )
    lines = [
        "# MPC-BCO on the synthetic demonstrations",
        "",
        f"Data: `{results['data']}`"
        + (f" on track `{results['track']}`" if "track" in results else "")
        + f"; quick = {results['quick']}; {spread}; "
        f"wall time {results['wall_s']:.0f} s on this machine, "
        f"{results.get('backend', 'in-process')}.",
        "",
        f"Policies trained on laps 1-2 with the closed loop on the "
        f"**{_PLANT_NAMES[results['train_plant']]}** (`train_plant = "
        f"{results['train_plant']}`, simulator gradient from the MPC model); epochs and "
        f"learning rates chosen on validation lap {results['val_laps']}; every table on "
        f"test lap {results['test_laps']} (5 seeded random 10 s windows; seeds change "
        "the initialisation, the window order and these windows).",
        "",
        "Metric definitions: see `lmpcil.experiments` (imitation_sq = sum over t >= 5 s of "
        "(d - d*)^2 [m^2]; comfort = integral of a_y^2 dt [m^2/s^3] over the window, "
        "comfort_after_ts the same over t >= 5 s; safety = samples with |d| > w/2).",
        "",
        "## Table 1: learned static parameters (D1)",
        "",
        "| laps | W_d | W_th | W_dd | dbar [m] | val loss [m^2] |",
        "|---|---|---|---|---|---|",
    ]
    for row in results["table1"]:
        lines.append(
            f"| {row['laps']} | {_fmt(row['W_d'])} | {_fmt(row['W_th'])} | "
            f"{_fmt(row['W_dd'])} | {_fmt(row['dbar'])} | {_fmt(row['val_loss'])} |"
        )
    for title, table, cols in (
        ("Table 2: test lap (D1)", "table2", D1_POLICIES),
        ("D2: indirect controller, SL then MPC-BCO", "d2", D2_POLICIES),
    ):
        for plant in ("commonroad", "nonlinear"):
            rows = results[table][plant]
            lines += [
                "",
                f"## {title}, on the {_PLANT_NAMES[plant]}",
                "",
                "| metric | " + " | ".join(_NAMES[c] for c in cols) + " |",
                "|---" * (len(cols) + 1) + "|",
            ]
            for k in METRIC_KEYS:
                lines.append(f"| {k} | " + " | ".join(_fmt(rows[c][k]) for c in cols) + " |")
    lines += [
        "",
        "## Baselines and learning rates",
        "",
        "BC: the 2 x 32 MLP fitted to the demonstrated steering rates (state and "
        "look-ahead curvature in); BC + BCO: BC, then the closed-loop training of "
        "MPC-BCO (same data, windows, loss); BCO: the paper's random start. "
        "Learning rates searched on the first seed (closed-loop loss on the validation "
        "lap; BC's is its supervised rate):",
        "",
        "| policy | tried: validation loss [m^2] | chosen |",
        "|---|---|---|",
    ]
    for key, v in results["lr"].items():
        tried = ", ".join(f"{r['lr']:.3g}: {r['val_loss']:.4g}" for r in v["search"])
        lines.append(f"| {key} | {tried} | {v['lr']:.3g} |")
    bc = results["bc"]["bc"]
    lines += [
        "",
        f"BC held-out (validation lap) steering-rate MSE: {_fmt(bc['held_out_loss'])} "
        f"(rad/s)^2 (training {_fmt(bc['train_loss_final'])}).",
    ]
    tr = results["transient"]
    lines += [
        "",
        "## The start transient",
        "",
        "Comfort of MPC-BCO in the first second of each test window, cold start (zero "
        "input linearization, as in the tables) against a warm start from the "
        "demonstration's input just before the window, held over the horizon:",
        "",
        "| | comfort, first 1 s [m^2/s^3] | mean peak abs(a_y), first 1 s [m/s^2] | "
        "comfort, window | max change of the first input vs cold [rad/s] |",
        "|---|---|---|---|---|",
    ]
    for name in ("human", "cold", "warm_recent_input", "warm_demo_next_inputs"):
        r = tr[name]
        lines.append(
            f"| {name} | {_fmt(r['comfort_first_s'])} | {_fmt(r['peak_ay_first_s'])} "
            f"| {_fmt(r.get('comfort', '-'))} | "
            f"{_fmt(r.get('first_input_change_vs_cold', '-'))} |"
        )
    lines += [
        "",
        "(`warm_demo_next_inputs` linearizes along the human's own next N inputs, an "
        "oracle no controller has: it shows how much the linearization point can matter "
        "at all.)",
    ]
    if several:
        sig = results["significant"]
        lines += [
            "",
            "## Differences beyond two standard deviations",
            "",
            "MPC-BCO against each other policy where |difference of means| > 2 sqrt(sd_a^2 "
            "+ sd_b^2) over the seeds:",
            "",
        ]
        if sig:
            lines += [
                "| table | plant | metric | MPC-BCO | other | other's value |",
                "|---|---|---|---|---|---|",
            ]
            for r in sig:
                lines.append(
                    f"| {r['table']} | {r['plant']} | {r['metric']} | "
                    f"{r['mpc_bco']:.4g} | {_NAMES[r['other']]} | "
                    f"{r['other_value']:.4g} |"
                )
        else:
            lines.append("None.")
    else:
        lines += [
            "",
            "One seed: no spread, so no difference is called significant (`--seeds K` for K > 1).",
        ]
    d2t = results["d2_training"]
    losses = [round(v["mean"] if isinstance(v, dict) else v, 3) for v in d2t["loss_history"]]
    change = d2t["closed_loop_loss_change"]
    change = change["mean"] if isinstance(change, dict) else change
    lines += [
        "",
        f"D2 closed-loop validation loss during MPC-BCO: {losses}"
        f" (change from the SL start: {100 * change:.0f}%).",
        "",
        "![loss](loss.png)",
        "",
        "![D1 lap](d1_lap.png)",
        "",
        "![D2 lap](d2_lap.png)",
        "",
    ]
    return "\n".join(lines)
