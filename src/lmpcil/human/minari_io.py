"""Demonstrations as Minari datasets (the ``minari`` extra): :func:`export_minari` and
:func:`load_minari`, an exact round trip.

Each lap is one episode:

* ``observations`` ``(n, 6)``: the MPC state ``(vy, r, s, d, th, delta)`` per sample;
* ``actions`` ``(n - 1, 1)``: the steering rate held until the next sample;
* ``rewards``: the lane-keeping reward ``1 - (2 d / w)^2`` of the state reached (as in
  :class:`lmpcil.envs.LaneKeepingEnv` without a demonstration); ``terminations`` false,
  ``truncations`` true at the lap's last step;
* ``infos``: every column of the lap file (:data:`lmpcil.human.demos.COLUMNS`), so nothing is
  lost.

The dataset's metadata names the driver model, the car, the road and the lane width
(``lmpcil_driver``, ``lmpcil_car``, ``lmpcil_road``, ``lmpcil_lane_width_m``) and keeps the
whole ``meta.json`` (``lmpcil_meta_json``) and the lap numbers, from which :func:`load_minari`
rebuilds the :class:`~lmpcil.human.Dataset` bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .._io import check_target, output_dir
from ..errors import DataFormatError, import_optional
from ..vehicle import VehicleParams
from .demos import COLUMNS, Dataset, Lap, load_dataset

_STATE = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
_NAMES = tuple(c.name for c in COLUMNS)


def dataset_id(name: str) -> str:
    """The Minari id of dataset ``name``: ``lmpcil/<name>-v0``."""
    return f"lmpcil/{name}-v0"


@contextlib.contextmanager
def _datasets_path(root: Path) -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def export_minari(
    data: str | Path,
    out: str | Path,
    datasets: Sequence[str] = ("D1", "D2"),
    overwrite: bool = False,
) -> list[Path]:
    """Write the demonstration datasets under ``data`` (a root holding ``D1/``, ``D2/``, or one
    dataset directory) as Minari datasets under the root ``out``
    (``out/lmpcil/<name>-v0``); all or nothing (:func:`lmpcil._io.output_dir`), an existing
    ``out`` refused unless ``overwrite``. Returns the dataset directories."""
    minari = import_optional("minari", "minari", "exporting demonstrations as Minari datasets")
    gym = import_optional("gymnasium", "minari", "exporting demonstrations as Minari datasets")
    from minari.data_collector import EpisodeBuffer

    root = Path(data)
    if (root / "meta.json").is_file():
        loaded = [load_dataset(root)]
    else:
        loaded = [load_dataset(root / name) for name in datasets]
    out = check_target(out, overwrite, kind="dir")
    written = []
    with output_dir(out, "demos export", overwrite) as tmp, _datasets_path(tmp):
        for ds in loaded:
            w = ds.lane_width
            buffers = []
            for k, lap in enumerate(ds.laps):
                d_next = lap.d[1:]
                buffers.append(
                    EpisodeBuffer(
                        id=k,
                        observations=lap.states,
                        actions=lap["steering_rate"][:-1].reshape(-1, 1),
                        rewards=list(1.0 - (2.0 * d_next / w) ** 2),
                        terminations=[False] * (lap.n - 1),
                        truncations=[False] * (lap.n - 2) + [True],
                        infos={name: lap[name].copy() for name in _NAMES},
                    )
                )
            meta = ds.meta
            # the car's steering-rate limit, widened if the human's rates exceed it
            limit = max(
                float(VehicleParams().delta_rate_max),
                max(float(np.max(np.abs(lap["steering_rate"]))) for lap in ds.laps),
            )
            out_ds = minari.create_dataset_from_buffers(
                dataset_id(ds.name),
                buffers,
                observation_space=gym.spaces.Box(-np.inf, np.inf, (6,), np.float64),
                action_space=gym.spaces.Box(-limit, limit, (1,), np.float64),
                algorithm_name=str(meta.get("driver", {}).get("model", "human driver model")),
                description=(
                    f"lmpcil demonstrations {ds.name}: {meta.get('instruction', '')} "
                    f"(lane {w:g} m, track {meta.get('track', {}).get('name', '?')})"
                ),
                data_format="hdf5",
            )
            out_ds.storage.update_metadata(
                {
                    "lmpcil_format": "lmpcil-demos-minari",
                    "lmpcil_dataset": ds.name,
                    "lmpcil_lane_width_m": float(w),
                    "lmpcil_driver": json.dumps(meta.get("driver", {}), sort_keys=True),
                    "lmpcil_car": json.dumps(meta.get("plant", {}), sort_keys=True),
                    "lmpcil_road": json.dumps(meta.get("track", {}), sort_keys=True),
                    "lmpcil_meta_json": json.dumps(meta, sort_keys=True),
                    "lmpcil_lap_numbers": json.dumps([lap.number for lap in ds.laps]),
                }
            )
            written.append(out / dataset_id(ds.name))
    return written


def load_minari(path: str | Path) -> Dataset:
    """Read back a dataset written by :func:`export_minari` (its directory,
    ``out/lmpcil/<name>-v0``) as a :class:`~lmpcil.human.Dataset`, every column bit for bit.

    Raises
    ------
    DataFormatError
        If the directory is not a Minari dataset exported by lmpcil.
    """
    minari = import_optional("minari", "minari", "reading Minari datasets")
    p = Path(path)
    data = p / "data" if (p / "data").is_dir() else p
    try:
        mds = minari.MinariDataset(str(data))
        md = mds.storage.metadata
    except Exception as exc:  # noqa: BLE001 - any unreadable dataset
        raise DataFormatError(f"{str(p)!r} is not a Minari dataset ({exc})") from exc
    if md.get("lmpcil_format") != "lmpcil-demos-minari":
        raise DataFormatError(
            f"{str(p)!r} is a Minari dataset, but not one exported by lmpcil (no "
            "lmpcil_format in its metadata); export it with `lmpcil demos export`"
        )
    numbers = json.loads(md["lmpcil_lap_numbers"])
    laps = []
    for ep, number in zip(mds.iterate_episodes(), numbers, strict=True):
        cols = {name: np.asarray(ep.infos[name], dtype=np.float64) for name in _NAMES}
        laps.append(Lap(path=p / f"lap{number:02d}.csv", number=int(number), data=cols))
    return Dataset(
        name=str(md["lmpcil_dataset"]),
        laps=tuple(laps),
        lane_width=float(md["lmpcil_lane_width_m"]),
        meta=json.loads(md["lmpcil_meta_json"]),
        path=p,
    )


__all__ = ["dataset_id", "export_minari", "load_minari"]
