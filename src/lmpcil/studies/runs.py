"""Run directories: what ``lmpcil train`` writes (config, checkpoint, metrics, plots) and reads
back."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from .._io import check_target, output_dir, save_torch, verify_manifest, write_json
from ..errors import IncompleteOutputError, InvalidInputError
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
    overwrite: bool = False,
    extra_json: dict | None = None,
) -> None:
    """Write the run directory ``run_dir``: config.json, checkpoint.pt, metrics.json, loss.png,
    lap.png and, last, manifest.json, all or nothing (:func:`lmpcil._io.output_dir`: built
    aside and renamed into place when complete). An existing ``run_dir`` is refused unless
    ``overwrite`` (the old run is then replaced only at the end). ``extra_json``: more JSON
    files (name -> content) of the run, written inside it before the manifest (a sweep's
    ``row.json``).

    ``config.json`` records what the policy was built for: the dataset's lane width and the
    track (name, length, kind), which :func:`check_run_data` compares with the data a run is
    evaluated on.
    """
    from ..human import load_dataset
    from ..plots import plot_lap, save_figure

    check_target(run_dir, overwrite, kind="dir")
    ds = load_dataset(data_dir)
    config = {
        "experiment": kind,
        "data": str(data_dir),
        "train_laps": train_laps,
        "val_laps": val_laps,
        "settings": asdict(settings),
        "lane_width_m": ds.lane_width,
        "track": track_record(track),
    }
    loss = plot_loss({kind: result["history"].val_loss}, train={kind: result["history"].train_loss})
    lap = select_laps(ds, val_laps[:1])[0]
    runs = lap_trajectories([(kind, result["policy"])], lap, track, ds.lane_width)
    lap_fig = plot_lap(runs, track, ds.lane_width, title=f"{kind}: lap {lap.number}")
    with output_dir(run_dir, "train", overwrite) as tmp:
        write_json(tmp / "config.json", config)
        save_torch(
            {"experiment": kind, "state_dict": result["policy"].state_dict(), "config": config},
            tmp / "checkpoint.pt",
        )
        write_json(tmp / "metrics.json", metrics)
        save_figure(loss, tmp / "loss.png")
        save_figure(lap_fig, tmp / "lap.png")
        for name, content in (extra_json or {}).items():
            write_json(tmp / name, content)


def track_record(track) -> dict:
    """What a run records of its track: name, length [m], closed or open, and the curvature
    at 64 evenly spaced points (a fingerprint: a mirrored or another road of the same length
    differs)."""
    import numpy as np

    s = np.linspace(0.0, float(track.length), 64, endpoint=False)
    kappa = track.curvature(torch.as_tensor(s, dtype=torch.float64)).numpy()
    return {
        "name": track.name,
        "length_m": float(track.length),
        "closed": bool(track.closed),
        "curvature_samples": [float(k) for k in kappa],
    }


def check_run_data(cfg: dict, dataset, track, allow: bool = False) -> list[str]:
    """Compare what a run was trained for (its ``config.json``) with the data and track it is
    evaluated on.

    Returns
    -------
    list of str
        The differences (empty when they match). With ``allow``, they are returned for the
        report to name; without, any difference is an error.

    Raises
    ------
    InvalidInputError
        When they differ and not ``allow``: naming the run's lane width and track and the
        data's, and the flag that accepts it.
    """
    import numpy as np

    diffs = []
    lane = cfg.get("lane_width_m")
    if lane is not None and abs(float(lane) - dataset.lane_width) > 1e-9:
        diffs.append(
            f"the run's MPC holds a {float(lane):g} m lane but the data {dataset.name} "
            f"({dataset.path}) has a {dataset.lane_width:g} m lane"
        )
    rec = cfg.get("track")
    if isinstance(rec, dict):
        mine = track_record(track)
        same = (
            abs(float(rec["length_m"]) - mine["length_m"]) <= 1e-6 * max(1.0, mine["length_m"])
            and bool(rec["closed"]) == mine["closed"]
            and np.allclose(rec["curvature_samples"], mine["curvature_samples"], atol=1e-9)
        )
        if not same:
            diffs.append(
                f"the run was trained on track {rec['name']!r} ({float(rec['length_m']):.3f} m) "
                f"but is evaluated on track {track.name!r} ({track.length:.3f} m)"
                + (
                    " of the same length and another curvature"
                    if abs(float(rec["length_m"]) - mine["length_m"]) < 1e-6
                    else ""
                )
            )
    if diffs and not allow:
        raise InvalidInputError(
            "; ".join(diffs)
            + ". Evaluate it on the data and track it was trained for (--data DIR, --track "
            "FILE), or pass --other-data (check_run_data(..., allow=True)) to evaluate it "
            "there anyway (the report then says so)"
        )
    return diffs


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

    Only a complete run is read: its ``manifest.json`` must list every file with the size and
    checksum it has. Raises :class:`InvalidInputError` when the directory does not exist,
    :class:`~lmpcil.errors.IncompleteOutputError` (also a ``ValueError``) naming the missing
    or changed files when it is not complete.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InvalidInputError(
            f"run directory {run_dir} does not exist; give the --out "
            "directory of an `lmpcil train` run"
        )
    missing = [name for name in RUN_FILES if not (run_dir / name).is_file()]
    if missing:
        raise IncompleteOutputError(
            f"run directory {run_dir} is incomplete: missing "
            f"{', '.join(missing)} (an interrupted `lmpcil train`? run it "
            "again)"
        )
    verify_manifest(run_dir, required=RUN_FILES)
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
    "check_run_data",
    "track_record",
    "load_run",
    "plot_loss",
    "save_run",
]
