"""Run directories: what ``lmpcil train`` writes (config, checkpoint, metrics, plots) and reads
back."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from .._io import write_json
from ..errors import InvalidInputError
from ..vehicle import VehicleParams
from .evaluation import lap_trajectories
from .settings import ExperimentSettings, select_laps
from .training import make_policy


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
    from ..plots import plot_lap, save_figure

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
    from ..human import load_dataset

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
    from ..human import load_dataset

    ds = load_dataset(cfg["data"])
    policy = make_policy(ck["experiment"], track, ds.lane_width, VehicleParams())
    policy.load_state_dict(ck["state_dict"])
    return policy, cfg


__all__ = [
    "RUN_FILES",
    "load_run",
    "plot_loss",
    "save_run",
]
