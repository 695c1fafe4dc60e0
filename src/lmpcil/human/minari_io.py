"""Demonstrations as Minari datasets (the ``minari`` extra): :func:`export_minari` and
:func:`load_minari`, an exact round trip.

Each dataset is the data of the environment ``lmpcil/LaneKeeping-v0``
(:class:`lmpcil.envs.LaneKeepingEnv`): its ``env_spec`` (and ``eval_env_spec``) names the
dataset's car (``meta.json``'s plant record), road (the track's description), lane width and
speed as keyword arguments, so ``minari.load_dataset(...).recover_environment()`` builds the
environment the laps were driven in. Each lap is one episode, in the environment's layout:

* ``observations`` ``(n, 6 + K)``: the MPC state ``(vy, r, s, d, th, delta)`` per sample and
  the road's curvature at the ``K`` look-ahead distances (``lmpcil_lookahead_m``; the
  environment's default :data:`lmpcil.road.DEFAULT_LOOKAHEAD`, K = 7), computed as the
  environment computes them (names: ``lmpcil_observation``);
* ``actions`` ``(n - 1, 1)``: the steering rate held until the next sample, as the
  environment takes it (within its action space);
* ``rewards``: the lane-keeping reward ``1 - (2 d / w)^2`` of the state reached (as in
  :class:`lmpcil.envs.LaneKeepingEnv` without a demonstration); ``terminations`` false,
  ``truncations`` true at the lap's last step;
* ``infos``: every column of the lap file (:data:`lmpcil.human.demos.COLUMNS`), the 6-state
  layout and the human's own steering rate included, so nothing is lost.

Replaying an episode in the recovered environment, from its first state
(``env.reset(options={"x0": obs[0, :6]})``) with its actions, gives its observations: bit for
bit for a lap that starts at rest on the Pacejka plant in laps written with every digit
(``generate_demos(digits=17)``). A lap that continues a drive (laps 2.. of a dataset) starts
with the car's hidden states (the steering actuator's command, the multi-body car's wheels)
that the lap files do not record, so its open-loop replay drifts from it.

The dataset's metadata names the driver model, the car, the road and the lane width
(``lmpcil_driver``, ``lmpcil_car``, ``lmpcil_road``, ``lmpcil_lane_width_m``) and keeps the
whole ``meta.json`` (``lmpcil_meta_json``) and the lap numbers, from which :func:`load_minari`
rebuilds the :class:`~lmpcil.human.Dataset` bit for bit.

Checks
------
Every name that becomes part of a path or an id (a dataset's name, the Minari id
``lmpcil/<name>-v0``) must be a plain name (:data:`lmpcil.human.demos.NAME_PATTERN`): it is
checked before anything is written, so nothing is created outside ``out``. :func:`load_minari`
validates a dataset as :func:`lmpcil.human.load_dataset` validates the CSV files, with the
same functions (:func:`~lmpcil.human.demos.check_meta` on the ``meta.json`` copy,
:func:`~lmpcil.human.demos.check_columns` on each episode's columns,
:func:`~lmpcil.human.demos.check_laps` on the laps: units, lengths, speed, the track length,
the kinematics), so a dataset refused as CSV is refused as Minari; and it checks what only a
Minari dataset has: the metadata copies (lane width, name, driver, car, road, lap numbers)
agree with ``lmpcil_meta_json``, and each episode's observations, actions and rewards agree
with its columns.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._io import check_target, output_dir
from ..errors import DataFormatError, InvalidInputError, import_optional
from ..paper import DT
from ..road import Track, load_track
from .demos import (
    COLUMNS,
    Dataset,
    Lap,
    Source,
    check_columns,
    check_dataset_track,
    check_laps,
    check_meta,
    lap_number,
    load_dataset,
    name_problem,
)

_STATE = ("vy", "yaw_rate", "s", "d", "heading_error", "steering_angle")
#: The observation's first entries: the Frenet state, as the environment names them.
STATE_LAYOUT = ("vy", "r", "s", "d", "th", "delta")
#: The environment the datasets are the data of.
ENV_ID = "lmpcil/LaneKeeping-v0"
ENTRY_POINT = "lmpcil.envs.lane_keeping:LaneKeepingEnv"
_NAMES = tuple(c.name for c in COLUMNS)

#: How far a stored reward may differ from ``1 - (2 d / w)^2`` recomputed from the columns.
_REWARD_TOL = 1e-9


def dataset_id(name: str) -> str:
    """The Minari id of dataset ``name``: ``lmpcil/<name>-v0``.

    Raises
    ------
    InvalidInputError
        If ``name`` is not a plain name (:func:`lmpcil.human.demos.name_problem`): the id
        becomes a directory path.
    """
    why = name_problem(name)
    if why is not None:
        raise InvalidInputError(f"dataset name {why}")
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


def _requested(datasets: Sequence[str] | None) -> list[str] | None:
    """The dataset names asked for, checked: plain names, each once."""
    if datasets is None:
        return None
    if isinstance(datasets, (str, bytes)) or not isinstance(datasets, Sequence):
        raise InvalidInputError(
            f"datasets must be a list of dataset names, e.g. ['D1', 'D2'], got {datasets!r}"
        )
    names = list(datasets)
    if not names:
        raise InvalidInputError("--datasets names no dataset; name one or more, or leave it out")
    for k, n in enumerate(names):
        why = name_problem(n)
        if why is not None:
            raise InvalidInputError(f"--datasets: {why}")
        if n in names[:k]:
            raise InvalidInputError(
                f"--datasets names {n!r} twice ({' '.join(names)}); name each dataset once"
            )
    return names


def _to_export(root: Path, datasets: Sequence[str] | None) -> list[Dataset]:
    """The datasets to export from ``root`` (one dataset directory, or a directory holding
    several), loaded and validated; refused if ``datasets`` names one that is not there."""
    names = _requested(datasets)
    if not root.is_dir():
        raise InvalidInputError(
            f"--data {str(root)!r} is not a directory: give a dataset directory (holding "
            "meta.json) or a directory holding dataset directories"
        )
    if (root / "meta.json").is_file():
        ds = load_dataset(root)
        if names is not None and names != [ds.name]:
            raise InvalidInputError(
                f"--data {str(root)!r} is the single dataset {ds.name!r}, but --datasets "
                f"names {' '.join(names)}: give --data the directory holding "
                f"{', '.join(names)}, or leave out --datasets (or name {ds.name} alone)"
            )
        loaded = [ds]
    else:
        found = sorted(
            c.name
            for c in root.iterdir()
            if not c.name.startswith(".") and (c / "meta.json").is_file()
        )
        if names is None:
            if not found:
                raise InvalidInputError(
                    f"--data {str(root)!r} holds no dataset: no meta.json in it nor in a "
                    "directory under it"
                )
            names = found
        for n in names:
            if n not in found:
                raise InvalidInputError(
                    f"--data {str(root)!r} holds no dataset {n!r} (no "
                    f"{str(root / n / 'meta.json')!r}); it holds "
                    f"{', '.join(found) if found else 'none'}"
                )
        loaded = []
        for n in names:
            ds = load_dataset(root / n)
            if ds.name != n:
                raise DataFormatError(
                    f"dataset directory {str(root / n)!r}: its meta.json names the dataset "
                    f"{ds.name!r}, not {n!r}; rename the directory or correct meta.json's "
                    "'dataset'"
                )
            loaded.append(ds)
    for ds in loaded:
        why = name_problem(ds.name)
        if why is not None:  # a directory's name (meta.json without 'dataset')
            raise InvalidInputError(
                f"dataset {str(ds.path)!r}: its name, the directory's (its meta.json has no "
                f'\'dataset\'), {why}; add "dataset": "NAME" to its meta.json or rename '
                "the directory"
            )
    return loaded


def export_minari(
    data: str | Path,
    out: str | Path,
    datasets: Sequence[str] | None = None,
    overwrite: bool = False,
    track: Track | str | Path | None = None,
) -> list[Path]:
    """Write demonstration datasets as Minari datasets under the root ``out``
    (``out/lmpcil/<name>-v0``); all or nothing (:func:`lmpcil._io.output_dir`), an existing
    ``out`` refused unless ``overwrite``. Returns the dataset directories.

    Parameters
    ----------
    data : str or Path
        One dataset directory (holding ``meta.json``) or a directory holding dataset
        directories (``D1/``, ``D2/``).
    out : str or Path
        The Minari datasets root to write.
    datasets : sequence of str, optional
        The datasets to export, each named once: subdirectories of ``data``, or the name of
        the single dataset ``data`` is. Default: every dataset there.
    overwrite : bool
        Replace an existing ``out`` (an lmpcil output) once the new one is complete.
    track : Track or path, optional
        The road the datasets were recorded on (default the shipped lap); checked against
        each dataset (:func:`~lmpcil.human.check_dataset_track`). The environment spec
        carries it, so ``recover_environment()`` drives the same road.

    Raises
    ------
    InvalidInputError
        If ``track`` is not the road a dataset was recorded on; if ``datasets`` names a
        dataset twice, or one ``data`` does not hold (or ``data`` is
        one dataset of another name); if a dataset's name is not a plain name
        (:func:`lmpcil.human.demos.name_problem`). Nothing is written then.
    DataFormatError
        If a dataset is invalid (:func:`lmpcil.human.load_dataset`; a ``dataset`` in
        ``meta.json`` that is not a plain name, e.g. ``../../x``, included), or its
        ``meta.json`` names another dataset than its directory.
    """
    minari = import_optional("minari", "minari", "exporting demonstrations as Minari datasets")
    gym = import_optional("gymnasium", "minari", "exporting demonstrations as Minari datasets")
    from minari.data_collector import EpisodeBuffer

    road = track if isinstance(track, Track) else load_track(track)
    loaded = _to_export(Path(data), datasets)
    ids = [dataset_id(ds.name) for ds in loaded]  # plain names, checked again
    envs = []
    for ds in loaded:
        check_dataset_track(ds, road, speed=float(ds.meta["speed_mps"]))
        envs.append(_environment(gym, ds, road))  # the plant built: refused before writing
    out = check_target(out, overwrite, kind="dir")
    written = []
    with output_dir(out, "demos export", overwrite) as tmp, _datasets_path(tmp.resolve()):
        for ds, did, env in zip(loaded, ids, envs, strict=True):
            if (tmp / did).resolve().parent != (tmp / "lmpcil").resolve():
                raise InvalidInputError(f"Minari id {did!r} would leave the output {out}")
            w = ds.lane_width
            lookahead = list(env.unwrapped.lookahead)
            buffers = _episodes(EpisodeBuffer, ds, env, road)
            meta = ds.meta
            out_ds = minari.create_dataset_from_buffers(
                did,
                buffers,
                env=env,
                eval_env=env.spec,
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
                    "lmpcil_observation": json.dumps(
                        list(STATE_LAYOUT) + [f"kappa(s + {v:g} m)" for v in lookahead]
                    ),
                    "lmpcil_lookahead_m": json.dumps(lookahead),
                }
            )
            env.close()
            written.append(out / did)
    return written


def _episodes(buffer_type, ds: Dataset, env, road: Track) -> list:
    """Each lap of ``ds`` as a Minari episode in the environment's layout (module docstring)."""
    limit = float(env.unwrapped.action_space.high[0])
    lookahead = list(env.unwrapped.lookahead)
    w = ds.lane_width
    return [
        buffer_type(
            id=k,
            observations=environment_observations(lap.states, road, lookahead),
            actions=np.clip(lap["steering_rate"][:-1], -limit, limit).reshape(-1, 1),
            rewards=list(1.0 - (2.0 * lap.d[1:] / w) ** 2),
            terminations=[False] * (lap.n - 1),
            truncations=[False] * (lap.n - 2) + [True],
            infos={name: lap[name].copy() for name in _NAMES},
        )
        for k, lap in enumerate(ds.laps)
    ]


def _environment(gym, ds: Dataset, road: Track):
    """The environment of dataset ``ds``: ``lmpcil/LaneKeeping-v0`` with its car (the plant
    record of ``meta.json``), road, lane width and speed as keyword arguments (JSON, so its
    spec is the dataset's ``env_spec``), and episodes long enough for its longest lap."""
    meta = ds.meta
    record = meta.get("plant")
    if not isinstance(record, dict) or not record.get("name"):
        raise InvalidInputError(
            f"dataset {ds.name} ({ds.path}) names no car (its meta.json has no 'plant' with a "
            "'name'): its Minari environment could not drive the car that drove the laps; "
            "record the plant in meta.json"
        )
    vx = float(meta["speed_mps"])
    params = (
        record.get("vehicle_params", record.get("params"))
        if record["name"] in ("nonlinear", "model")
        else None
    )
    vehicle = {**(params or {}), "vx": vx}
    longest = max(lap.n - 1 for lap in ds.laps)
    laps = 1.0
    if road.closed and longest * vx * DT > road.length:  # a slow lap: room for all of it
        laps = math.ceil(1000.0 * longest * vx * DT / road.length) / 1000.0
    kwargs = {
        "track": road.to_dict(),
        "plant": json.loads(json.dumps(record)),
        "lane_width": float(ds.lane_width),
        "vehicle": vehicle,
        "laps": laps,
    }
    # named, not imported: the environment lives a layer above the demonstrations, and the
    # dataset's readers build it from this spec (Gymnasium imports the entry point)
    spec = gym.envs.registration.EnvSpec(id=ENV_ID, entry_point=ENTRY_POINT, kwargs=kwargs)
    try:
        return gym.make(spec)
    except InvalidInputError as exc:
        raise InvalidInputError(
            f"dataset {ds.name} ({ds.path}): its environment cannot be built ({exc})"
        ) from exc


def environment_observations(
    states: np.ndarray, road: Track, lookahead: Sequence[float]
) -> np.ndarray:
    """The environment's observations of Frenet states ``(n, 6)`` on ``road``: the states and
    the curvature at the look-ahead distances, computed as
    :class:`~lmpcil.envs.LaneKeepingEnv` computes them; ``(n, 6 + len(lookahead))``."""
    rows = []
    for x in np.asarray(states, dtype=np.float64):  # one at a time, as the environment does
        xt = torch.as_tensor(x).reshape(1, 6)
        kap = road.lookahead(xt[:, 2], list(lookahead))
        rows.append(torch.cat([xt, kap], dim=1)[0].numpy())
    return np.stack(rows).astype(np.float64)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


#: The metadata fields that copy a part of ``meta.json``: (field, key in meta.json).
_COPIES = (("lmpcil_driver", "driver"), ("lmpcil_car", "plant"), ("lmpcil_road", "track"))


def load_minari(path: str | Path) -> Dataset:
    """Read back a dataset written by :func:`export_minari` (its directory,
    ``out/lmpcil/<name>-v0``) as a :class:`~lmpcil.human.Dataset`, every column bit for bit,
    validated as :func:`lmpcil.human.load_dataset` validates the CSV files (the same checks;
    see the module docstring).

    Raises
    ------
    DataFormatError
        If the directory is not a Minari dataset exported by lmpcil; if a metadata field is
        missing, not JSON or of the wrong kind (a lane width that is not a positive number,
        lap numbers that are not unique whole numbers >= 0, one per episode); if the copies
        disagree (``lmpcil_lane_width_m``, ``lmpcil_dataset``, ``dataset_id``,
        ``lmpcil_driver``, ``lmpcil_car``, ``lmpcil_road``, ``lmpcil_lap_numbers`` against
        ``lmpcil_meta_json``; an episode's observations, actions, rewards against its
        columns); if ``lmpcil_meta_json`` fails :func:`~lmpcil.human.demos.check_meta`; or if
        an episode's columns fail :func:`~lmpcil.human.demos.check_columns` or
        :func:`~lmpcil.human.demos.check_laps`. The message names the dataset, the field or
        the episode, lap and column.
    """
    minari = import_optional("minari", "minari", "reading Minari datasets")
    p = Path(path)
    where = f"Minari dataset {str(p)!r}"
    mds, md = _open_minari(minari, p)
    f = _Fields(md, where)
    name = f.field("lmpcil_dataset")
    why = name_problem(name)
    if why is not None:
        raise f.bad("lmpcil_dataset", why)
    meta = f.from_json("lmpcil_meta_json")
    if not isinstance(meta, dict):
        raise f.bad("lmpcil_meta_json", f"expected a JSON object (meta.json), got {meta!r:.80}")
    check_meta(meta, lambda key, msg: f.bad("lmpcil_meta_json", f"field {key!r}: {msg}"))
    width = _check_metadata_copies(f, md, name, meta)
    numbers, files = _check_lap_numbers(f, meta, mds)
    dt = float(meta["dt_s"])
    width = float(width)
    layout = _Layout.of(f, mds, meta)
    laps, items, copies = _read_episodes(mds, numbers, files, where, p, dt)
    check_laps(meta, items)  # the physics first: it says more than a disagreeing copy
    _check_spec_is_the_datas(f, layout.kwargs, layout.road, meta)
    for (src, lap), (obs, actions, rewards) in zip(items, copies, strict=True):
        _check_episode_copies(src, lap, obs, actions, rewards, width, layout)
    return Dataset(name=name, laps=tuple(laps), lane_width=width, meta=meta, path=p)


#: The largest ``metadata.json`` read before Minari opens a dataset [bytes].
_MAX_METADATA_BYTES = 16 * 2**20


def check_minari_metadata(data: Path, where: str) -> None:
    """Refuse a Minari dataset directory (``data``, holding ``metadata.json``) before Minari
    opens it, unless lmpcil exported it and opening it builds nothing: its ``lmpcil_format``,
    both spaces stored (else Minari builds the environment its ``env_spec`` names, running
    whatever entry point the file gives), and an ``env_spec`` (if any) naming this package's
    environment, :data:`ENTRY_POINT`, with no wrappers. Reading a dataset never runs code the
    file names.

    Raises
    ------
    DataFormatError
        Naming the file and what it holds.
    """
    path = data / "metadata.json"
    if not path.is_file():
        raise DataFormatError(f"{where} is not a Minari dataset: no {str(path)!r}")
    if path.stat().st_size > _MAX_METADATA_BYTES:
        raise DataFormatError(f"{where}: {str(path)!r} is over {_MAX_METADATA_BYTES} bytes")
    try:
        md = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(f"{where}: {str(path)!r} is not JSON ({exc})") from None
    if not isinstance(md, dict) or md.get("lmpcil_format") != "lmpcil-demos-minari":
        raise DataFormatError(
            f"{where} is a Minari dataset, but not one exported by lmpcil (no "
            "lmpcil_format in its metadata); export it with `lmpcil demos export`"
        )
    missing = [k for k in ("observation_space", "action_space") if not md.get(k)]
    if missing:
        raise DataFormatError(
            f"{where}: its metadata has no {' and no '.join(missing)}, so Minari would build "
            "the environment its env_spec names to find them; lmpcil does not open it: export "
            "it again with `lmpcil demos export`"
        )
    raw = md.get("env_spec")
    if raw in (None, ""):
        return
    try:
        spec = json.loads(raw) if isinstance(raw, str) else raw
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{where}: metadata field 'env_spec' is not JSON ({exc})") from None
    if not isinstance(spec, dict) or spec.get("entry_point") != ENTRY_POINT:
        got = spec.get("entry_point") if isinstance(spec, dict) else spec
        raise DataFormatError(
            f"{where}: metadata field 'env_spec' names the entry point {got!r:.80}, not "
            f"lmpcil's environment {ENTRY_POINT!r}; lmpcil does not open a dataset whose "
            "environment would run other code"
        )
    if spec.get("additional_wrappers"):
        raise DataFormatError(
            f"{where}: metadata field 'env_spec' adds wrappers "
            f"({spec['additional_wrappers']!r:.80}); an lmpcil export has none"
        )


def _open_minari(minari, p: Path):
    """``(dataset, metadata)`` of the Minari dataset at ``p``, refused unless lmpcil wrote it
    (checked before Minari reads it: :func:`check_minari_metadata`)."""
    data = p / "data" if (p / "data").is_dir() else p
    check_minari_metadata(data, repr(str(p)))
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
    return mds, md


class _Fields:
    """A Minari dataset's metadata, read field by field; errors name the dataset and field."""

    def __init__(self, md, where: str) -> None:
        self.md, self.where = md, where

    def bad(self, key: str, msg: str) -> DataFormatError:
        """The error of metadata field ``key``."""
        return DataFormatError(
            f"{self.where}: metadata field {key!r}: {msg}; export the dataset again with "
            "`lmpcil demos export`"
        )

    def field(self, key: str) -> Any:
        """Metadata field ``key`` (an error when it is missing)."""
        if key not in self.md:
            raise self.bad(key, "missing")
        return self.md[key]

    def from_json(self, key: str) -> Any:
        """Metadata field ``key``, a JSON text, decoded."""
        raw = self.field(key)
        if not isinstance(raw, str):
            raise self.bad(key, f"expected a JSON text, got {type(raw).__name__} {raw!r:.80}")
        try:
            return json.loads(raw)
        except json.JSONDecodeError as exc:
            raise self.bad(key, f"not valid JSON ({exc}): {raw!r:.80}") from None


def _check_metadata_copies(f: _Fields, md, name: str, meta: dict):
    """The lane width, checked with the other copies of meta.json's fields against it."""
    width = f.field("lmpcil_lane_width_m")
    if not _is_number(width) or not math.isfinite(width) or width <= 0:
        raise f.bad("lmpcil_lane_width_m", f"must be a positive lane width in m, got {width!r}")
    if width != meta["lane_width_m"]:
        raise f.bad(
            "lmpcil_lane_width_m",
            f"{width:g} m, but lmpcil_meta_json's lane_width_m is {meta['lane_width_m']:g} m: "
            "the two copies of the lane width disagree",
        )
    if meta.get("dataset", name) != name:
        raise f.bad(
            "lmpcil_dataset",
            f"{name!r}, but lmpcil_meta_json's dataset is {meta['dataset']!r}: the two copies "
            "of the name disagree",
        )
    if md.get("dataset_id") != dataset_id(name):
        raise f.bad(
            "dataset_id",
            f"{md.get('dataset_id')!r}, but the dataset is {name!r} (lmpcil_dataset), whose "
            f"id is {dataset_id(name)!r}",
        )
    for key, part in _COPIES:
        if f.from_json(key) != meta.get(part, {}):
            raise f.bad(key, f"differs from lmpcil_meta_json's {part!r}: the two copies disagree")
    return width


def _check_lap_numbers(f: _Fields, meta: dict, mds) -> tuple[list, list]:
    """``(numbers, files)``: the lap numbers, one per episode, and meta.json's lap files."""
    numbers = f.from_json("lmpcil_lap_numbers")
    if not isinstance(numbers, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in numbers
    ):
        raise f.bad(
            "lmpcil_lap_numbers", f"expected a list of lap numbers >= 0, got {numbers!r:.80}"
        )
    for k, n in enumerate(numbers):
        if n in numbers[:k]:
            raise f.bad("lmpcil_lap_numbers", f"lap number {n} is given twice: {numbers!r:.80}")
    total = mds.total_episodes
    if total != len(numbers):
        raise f.bad(
            "lmpcil_lap_numbers",
            f"{len(numbers)} lap numbers for {total} episodes: one lap number per episode",
        )
    files = list(meta["laps"])
    if numbers != [lap_number(fn) for fn in files]:
        raise f.bad(
            "lmpcil_lap_numbers",
            f"{numbers!r:.80} are not the numbers of lmpcil_meta_json's laps {files!r:.80}",
        )
    return numbers, files


def _read_episodes(mds, numbers: list, files: list, where: str, p: Path, dt: float):
    """``(laps, items, copies)``: each episode's lap (its columns checked), ``(source, lap)``
    and its observations, actions and rewards."""
    laps = []
    items = []
    copies = []
    episodes = iter(mds.iterate_episodes())
    for k, (number, fname) in enumerate(zip(numbers, files, strict=True)):
        src = Source(f"{where}, episode {k} (lap {number})", csv=False)
        try:
            ep = next(episodes)
            infos, obs = ep.infos, np.asarray(ep.observations)
            actions, rewards = np.asarray(ep.actions), np.asarray(ep.rewards)
        except Exception as exc:  # noqa: BLE001 - an unreadable episode
            raise DataFormatError(
                f"{src.label}: cannot be read ({type(exc).__name__}: {exc})"
            ) from exc
        cols = check_columns(src, infos, dt)
        lap = Lap(path=p / fname, number=number, data=cols)
        laps.append(lap)
        items.append((src, lap))
        copies.append((obs, actions, rewards))
    return laps, items, copies


class _Layout:
    """What an episode's observations and actions hold: the environment's layout (the state
    and the curvature at ``lookahead`` on ``road``, actions within ``limit``)."""

    def __init__(self, lookahead, road, limit) -> None:
        self.lookahead, self.road, self.limit = lookahead, road, limit
        self.kwargs: dict = {}  # the env_spec's keyword arguments

    @property
    def width(self) -> int:
        return len(_STATE) + len(self.lookahead)

    @classmethod
    def of(cls, f: _Fields, mds, meta: dict) -> _Layout:
        if "lmpcil_lookahead_m" not in f.md:
            raise f.bad(
                "lmpcil_lookahead_m",
                "missing: the dataset was exported before its observations were the "
                "environment's (lmpcil 0.8 and older)",
            )
        ahead = f.from_json("lmpcil_lookahead_m")
        if not isinstance(ahead, list) or not all(
            _is_number(v) and math.isfinite(v) for v in ahead
        ):
            raise f.bad("lmpcil_lookahead_m", f"expected a list of distances, got {ahead!r:.80}")
        spec = getattr(mds, "env_spec", None)
        kwargs = getattr(spec, "kwargs", None) or {}
        if (
            spec is None
            or getattr(spec, "id", None) != ENV_ID
            or getattr(spec, "entry_point", None) != ENTRY_POINT
            or "track" not in kwargs
        ):
            raise f.bad("env_spec", f"expected the environment {ENV_ID!r} with its road ('track')")
        road = Track.from_dict(kwargs["track"], where=f"{f.where}: env_spec's track")
        high = getattr(mds.action_space, "high", None)
        if high is None or np.asarray(high).size != 1:
            raise f.bad("action_space", f"expected a Box of one steering rate, got {high!r:.80}")
        layout = cls([float(v) for v in ahead], road, float(np.asarray(high).reshape(-1)[0]))
        layout.kwargs = kwargs
        return layout


def _check_spec_is_the_datas(f: _Fields, kwargs: dict, road: Track, meta: dict) -> None:
    """Refuse an ``env_spec`` whose environment is not the data's: another lane width, car,
    speed or road than ``lmpcil_meta_json`` records."""
    rec = meta.get("track", {})
    pairs = (
        ("lane_width", kwargs.get("lane_width"), meta["lane_width_m"]),
        ("plant", kwargs.get("plant"), meta.get("plant")),
        ("vehicle vx", (kwargs.get("vehicle") or {}).get("vx"), meta["speed_mps"]),
        ("track length", road.length, rec.get("length_m", road.length)),
    )
    for name, got, want in pairs:
        same = got == want
        if isinstance(got, (int, float)) and isinstance(want, (int, float)):
            same = abs(float(got) - float(want)) <= 1e-6 * max(1.0, abs(float(want)))
        if not same:
            raise f.bad(
                "env_spec",
                f"its environment's {name} {got!r:.80} is not the data's {want!r:.80} "
                "(lmpcil_meta_json): recover_environment() would drive another lane, car or road",
            )


def _check_episode_copies(
    src: Source,
    lap: Lap,
    obs: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    w: float,
    layout: _Layout,
) -> None:
    """Refuse an episode whose observations, actions or rewards (what Minari users read)
    differ from its columns (what :func:`load_minari` returns)."""

    def differ(what: str, msg: str) -> DataFormatError:
        return DataFormatError(
            f"{src.label}: the episode's {what} {msg}; the copies of the data disagree "
            "(edited after the export?): export the dataset again"
        )

    n = lap.n
    if obs.shape != (n, layout.width):
        raise differ("observations", f"have shape {obs.shape}, expected {(n, layout.width)}")
    for j, key in enumerate(_STATE):
        if not np.array_equal(obs[:, j], lap[key]):
            i = int(np.argmax(~(obs[:, j] == lap[key])))
            raise differ(
                "observations",
                f"hold {key} = {float(obs[i, j])!r} at sample {i}, the column {key!r} "
                f"{float(lap[key][i])!r}",
            )
    k = len(_STATE)
    want_obs = environment_observations(obs[:, :k], layout.road, layout.lookahead)
    gap = np.abs(obs[:, k:] - want_obs[:, k:])
    if not np.all(gap <= _REWARD_TOL):
        at, ahead = (int(v) for v in np.unravel_index(int(np.argmax(gap)), gap.shape))
        raise differ(
            "observations",
            f"hold the curvature {float(obs[at, k + ahead])!r} at sample {at}, "
            f"{layout.lookahead[ahead]:g} m ahead, but the road of env_spec has "
            f"{float(want_obs[at, k + ahead])!r} there",
        )
    rate = np.clip(lap["steering_rate"][:-1], -layout.limit, layout.limit)
    if actions.shape != (n - 1, 1) or not np.array_equal(actions[:, 0], rate):
        raise differ(
            "actions",
            "are not the column 'steering_rate' (but its last sample), within the action space",
        )
    want = 1.0 - (2.0 * lap.d[1:] / w) ** 2
    if rewards.shape != want.shape or not np.all(np.abs(rewards - want) <= _REWARD_TOL):
        raise differ(
            "rewards", f"are not 1 - (2 d / w)^2 of the column 'd' and the lane width {w:g} m"
        )


__all__ = ["check_minari_metadata", "dataset_id", "export_minari", "load_minari"]
