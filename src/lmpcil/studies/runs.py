"""Run directories: what ``lmpcil train`` writes (config, checkpoint, metrics, plots) and reads
back."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import torch

from .._io import (
    check_target,
    load_torch,
    output_dir,
    read_text,
    save_torch,
    verify_manifest,
    write_json,
)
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
    plant=None,
) -> None:
    """Write the run directory ``run_dir``: config.json, checkpoint.pt, metrics.json, loss.png,
    lap.png and, last, manifest.json, all or nothing (:func:`lmpcil._io.output_dir`: built
    aside and renamed into place when complete). An existing ``run_dir`` is refused unless
    ``overwrite`` (the old run is then replaced only at the end). ``extra_json``: more JSON
    files (name -> content) of the run, written inside it before the manifest (a sweep's
    ``row.json``).

    ``config.json`` records what the policy was built for: the dataset's lane width and the
    track (name, length, kind), which :func:`check_run_data` compares with the data a run is
    evaluated on; and the plant it was trained on (``plant``, default the settings'
    ``train_plant``), its ``describe()`` as ``"plant"``, which ``lmpcil evaluate`` drives by
    default (:func:`~lmpcil.studies.plant_choice.run_plant`). The lap figure is on that plant.
    """
    from ..human import load_dataset
    from ..plots import plot_lap, save_figure
    from ..vehicle import make_plant
    from ..vehicle.plant import describe_record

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
    plant = make_plant(settings.train_plant, track) if plant is None else plant
    config["plant"] = describe_record(plant)
    if "mpc_model" in result:  # the MPC's model (VehicleParams), which load_run builds again
        config["mpc_model"] = result["mpc_model"]
    if result.get("learn_stiffness"):  # the policy has a learned stiffness scale
        config["learn_stiffness"] = True
    loss = plot_loss({kind: result["history"].val_loss}, train={kind: result["history"].train_loss})
    lap = select_laps(ds, val_laps[:1])[0]
    runs = lap_trajectories([(kind, result["policy"])], lap, track, ds.lane_width, plant=plant)
    lap_fig = plot_lap(
        runs, track, ds.lane_width, title=f"{kind}: lap {lap.number} ({config['plant']['name']})"
    )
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
    checksum it has, and be of a version this lmpcil reads. The checkpoint is read with
    ``torch.load(weights_only=True)`` (:func:`lmpcil._io.load_torch`): one that carries any
    other object than tensors, numbers, strings, lists and dicts is refused and nothing of it
    runs (a manifest does not vouch for it: whoever hands over a run hands over its manifest).
    Then it is checked against the policy it claims to be: the experiment a known one and the
    same in the checkpoint, its config and ``config.json``; the config's fields present and of
    their types; every weight of the policy there, of its shape and dtype, finite, and no other.

    Raises :class:`InvalidInputError` when the directory does not exist or the checkpoint is
    not one of these, :class:`~lmpcil.errors.IncompleteOutputError` (also a ``ValueError``)
    naming the missing or changed files when it is not complete,
    :class:`~lmpcil.errors.DataFormatError` when its manifest is of a newer lmpcil or the
    checkpoint is refused.
    """
    import json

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
    path = run_dir / "checkpoint.pt"
    ck = load_torch(path, "checkpoint")

    def bad(what: str) -> InvalidInputError:
        return InvalidInputError(
            f"{path} is not an lmpcil checkpoint: {what}; give the --out directory of an "
            "`lmpcil train` run, as it wrote it"
        )

    if not isinstance(ck, dict) or set(ck) != {"experiment", "state_dict", "config"}:
        have = sorted(map(str, ck)) if isinstance(ck, dict) else type(ck).__name__
        raise bad(f"it must hold 'experiment', 'state_dict' and 'config' only, it holds {have}")
    cfg = ck["config"]
    check_run_config(cfg, where=str(path))
    kind = ck["experiment"]
    if kind != cfg["experiment"]:
        raise bad(f"its experiment {kind!r} is not its config's {cfg['experiment']!r}")
    try:
        on_disk = json.loads(read_text(run_dir / "config.json", "run config"))
    except ValueError as exc:
        raise bad(f"its config.json is not JSON ({exc})") from None
    if on_disk != json.loads(json.dumps(cfg)):
        raise bad("its config.json and the config inside checkpoint.pt differ")
    lane = cfg.get("lane_width_m")
    if lane is None:  # a run of before 0.7: the lane of its data
        from ..human import load_dataset

        lane = load_dataset(cfg["data"]).lane_width
    learn = cfg.get("learn_stiffness", False)
    if not isinstance(learn, bool):
        raise bad(f"its config's 'learn_stiffness' must be true or false, got {learn!r}")
    policy = make_policy(kind, track, float(lane), run_model(cfg, where=str(path)), 0, learn)
    check_state_dict(ck["state_dict"], policy.state_dict(), kind, path)
    policy.load_state_dict(ck["state_dict"])
    return policy, cfg


#: The fields of a run's config, and their types (config.json, and the checkpoint's copy).
CONFIG_FIELDS: dict[str, tuple[type, ...]] = {
    "experiment": (str,),
    "data": (str,),
    "train_laps": (list,),
    "val_laps": (list,),
    "settings": (dict,),
}


def check_run_config(cfg, where: str) -> None:
    """Refuse a run config (``config.json`` or the checkpoint's copy) that lacks a field, has
    one of another type, names an unknown experiment or setting, or a lane width that is not
    a finite positive number.

    Raises
    ------
    InvalidInputError
        Naming ``where``, the field and what it must be.
    """
    import math
    from dataclasses import fields

    from .training import EXPERIMENTS

    def bad(what: str) -> InvalidInputError:
        return InvalidInputError(
            f"{where}: the run's config {what}; is this an `lmpcil train` run?"
        )

    if not isinstance(cfg, dict):
        raise bad(f"is a {type(cfg).__name__}, not a dict")
    for name, types in CONFIG_FIELDS.items():
        if name not in cfg:
            raise bad(f"has no {name!r}")
        if not isinstance(cfg[name], types):
            raise bad(
                f"field {name!r} is a {type(cfg[name]).__name__}, expected {types[0].__name__}"
            )
    if cfg["experiment"] not in EXPERIMENTS:
        raise bad(f"names experiment {cfg['experiment']!r}; expected one of {list(EXPERIMENTS)}")
    for key in ("train_laps", "val_laps"):
        if not cfg[key] or not all(
            isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in cfg[key]
        ):
            raise bad(f"field {key!r} must be a non-empty list of lap numbers, got {cfg[key]!r}")
    known = {f.name for f in fields(ExperimentSettings)}
    unknown = sorted(set(map(str, cfg["settings"])) - known)
    if unknown:
        raise bad(f"has settings this lmpcil does not know: {unknown}")
    try:
        ExperimentSettings(**cfg["settings"])
    except (InvalidInputError, TypeError) as exc:
        raise bad(f"has settings that are not valid ({exc})") from None
    lane = cfg.get("lane_width_m")
    if lane is not None and (
        isinstance(lane, bool)
        or not isinstance(lane, int | float)
        or not math.isfinite(lane)
        or lane <= 0
    ):
        raise bad(f"field 'lane_width_m' must be a finite number > 0 [m], got {lane!r}")
    if "plant" in cfg:  # runs of 0.9 on: the training plant's describe()
        from .plant_choice import check_plant_record

        check_plant_record(cfg["plant"], where)
    if "mpc_model" in cfg:
        run_model(cfg, where)


def run_model(cfg: dict, where: str) -> VehicleParams:
    """The MPC model's parameters a run's config records (``"mpc_model"``: its record's
    ``params``); a run without one (before 0.9) had ``VehicleParams()``."""
    from ..vehicle.resolve import vehicle_params_from

    record = cfg.get("mpc_model")
    if record is None:
        return VehicleParams()
    if not isinstance(record, dict) or not isinstance(record.get("params"), dict):
        raise InvalidInputError(
            f"{where}: the run's config 'mpc_model' must be a dict with 'params', got {record!r}"
        )
    try:
        return vehicle_params_from(record["params"], f"{where}: the run's config 'mpc_model'")
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"{where}: the run's config 'mpc_model' has parameters that are not valid ({exc})"
        ) from None


def check_state_dict(state, expected: dict, kind: str, path) -> None:
    """Refuse weights that are not exactly those of the policy of experiment ``kind``: a key
    missing or extra, a value that is not a tensor, another shape or dtype, a NaN or inf.

    Raises
    ------
    InvalidInputError
        Naming the checkpoint, the experiment and the first mismatch.
    """

    def bad(what: str) -> InvalidInputError:
        return InvalidInputError(
            f"{path}: its weights are not those of experiment {kind!r} ({what}); the "
            "checkpoint was written for another policy, or changed"
        )

    if not isinstance(state, dict):
        raise bad(f"state_dict is a {type(state).__name__}")
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(map(str, state)) - set(expected))
    if missing or extra:
        raise bad(f"missing {missing}, unexpected {extra}")
    for key, ref in expected.items():
        val = state[key]
        if not isinstance(val, torch.Tensor):
            raise bad(f"{key!r} is a {type(val).__name__}, not a tensor")
        if val.shape != ref.shape or val.dtype != ref.dtype:
            raise bad(
                f"{key!r} is {val.dtype} {tuple(val.shape)}, "
                f"expected {ref.dtype} {tuple(ref.shape)}"
            )
        if val.is_floating_point() and not bool(torch.isfinite(val).all()):
            raise bad(f"{key!r} holds NaN or inf")


__all__ = [
    "CONFIG_FIELDS",
    "RUN_FILES",
    "check_run_config",
    "check_run_data",
    "check_state_dict",
    "track_record",
    "load_run",
    "plot_loss",
    "save_run",
]
