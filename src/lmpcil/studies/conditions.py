"""Named conditions a trained policy is evaluated under: unseen roads and stresses.

Every table of the reproduction before this module is measured on the lap the policies trained
on, from the human's own states. A :class:`Condition` changes one thing, by a stated amount,
and :func:`evaluate_condition` drives a policy under it on the demonstrator's car (CommonRoad's
multi-body model, :class:`lmpcil.vehicle.MultiBodyBatch`), from the starts of the human's
windows, with the metrics of :mod:`lmpcil.studies.evaluation` (imitation against the human's
demonstration of the same window, safety against the condition's lane, comfort).

The conditions (:data:`CONDITIONS`; ``lmpcil evaluate --condition NAME``; a sweep's
``condition`` key):

==================  =====================================================================
``nominal``         nothing changed: the test lap of the training road
``displaced``       each start moved by ``(+1 m, +3 deg)``, ``(-1 m, -3 deg)``, ``(+1 m, -3 deg)``,
                    ``(-1 m, +3 deg)`` in turn (lateral offset ``d``, heading error)
``narrow-lane``     the lane 1 m narrower (D1 4.5 -> 3.5 m, D2 8 -> 7 m): the MPC's lane rows and
                    the safety metric follow; the learned references stay in metres
``low-friction``    the tire's friction coefficients ``p_dx1``, ``p_dy1`` x 0.6 (wet asphalt)
``heavy-load``      250 kg more sprung mass (three adults), inertias scaled with it
``cross-slope``     a 5 % cross-slope falling to the car's right: ``g sin(atan 0.05)``
                    ``= 0.49 m/s^2`` on every mass, towards the right
``sensor-noise``    white noise on what the policy sees: ``d`` (sd 0.1 m), heading error (sd 1 deg)
``unseen-lap``      ``examples/roads/tight-lap.json``: radii 50-60 m, curves up to 162 deg, S-bends
``unseen-road``     ``examples/roads/hairpin-road.json``: a 180 deg hairpin (radius 40 m), S-bend
==================  =====================================================================

Why each is drivable at 50 km/h: the largest centerline lateral acceleration is 2.8 m/s^2 on
the training lap, 3.9 on ``tight-lap`` and 4.8 on ``hairpin-road``, against a friction limit of
about 10 m/s^2 dry (CommonRoad's ``p_dy1`` = 1.05) and 6 m/s^2 at 0.6 (``low-friction`` is run on
the training lap); the cross-slope's 0.49 m/s^2 needs about 0.002 rad of extra steering (the
rate limit is 0.4 rad/s); a 1 m, 3 deg offset is 1.2 m inside a 4.5 m lane's edge for a centred
car; the human driver model drives both unseen roads inside D1's 4.5 m lane
(``examples/roads/*/D1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .._io import shipped
from ..errors import InvalidInputError
from ..paper import DT, TH, VY, D, R, S

#: The folder of the unseen roads and their demonstrations (package data; the repository's
#: ``examples/roads`` links here).
ROADS = shipped("roads")


@dataclass(frozen=True)
class Condition:
    """One named change to the evaluation (see the module's table).

    ``road``: an unseen road of :data:`ROADS` (its track file ``ROADS/road.json`` and its
    demonstrations ``ROADS/road/D1``, ``D2``), None for the training road; ``start_offsets``:
    ``(d [m], heading [rad])`` added to the window starts, in turn; ``lane_narrowing`` [m];
    ``friction_scale`` on ``p_dx1, p_dy1``; ``added_mass`` [kg] on the sprung mass;
    ``lateral_accel`` [m/s^2] on every mass, positive to the car's left; ``noise`` the sd of
    the observation noise on ``(d [m], heading [rad])``.
    """

    name: str
    what: str
    why: str
    road: str | None = None
    start_offsets: tuple[tuple[float, float], ...] = ()
    lane_narrowing: float = 0.0
    friction_scale: float = 1.0
    added_mass: float = 0.0
    lateral_accel: float = 0.0
    noise: tuple[float, float] = (0.0, 0.0)
    gust_accel: float = 0.0
    speed_kmh: float | None = None

    @property
    def changes_car(self) -> bool:
        return (
            self.friction_scale != 1.0
            or self.added_mass != 0.0
            or self.lateral_accel != 0.0
            or self.gust_accel != 0.0
            or self.speed_kmh is not None
        )

    @property
    def shared(self) -> tuple:
        """Everything of the condition but its starts and its observation noise: conditions
        with the same ``shared`` run as one batch (:func:`evaluate_conditions`)."""
        return (
            self.road,
            self.lane_narrowing,
            self.friction_scale,
            self.added_mass,
            self.lateral_accel,
            self.gust_accel,
            self.speed_kmh,
        )

    def lane_width(self, trained: float) -> float:
        """The lane width under this condition for a lane of ``trained`` metres."""
        return trained - self.lane_narrowing

    def car_overrides(self, params_id: int = 1) -> dict[str, float]:
        """The CommonRoad parameters this condition changes (:class:`MultiBodyBatch`'s
        ``overrides``)."""
        if not self.changes_car:
            return {}
        from ..vehicle import commonroad_parameters

        p = commonroad_parameters(params_id)
        out: dict[str, float] = {}
        if self.friction_scale != 1.0:
            out["p_dx1"] = float(p.tire.p_dx1) * self.friction_scale
            out["p_dy1"] = float(p.tire.p_dy1) * self.friction_scale
        if self.added_mass != 0.0:
            ratio = (float(p.m_s) + self.added_mass) / float(p.m_s)
            out["m"] = float(p.m) + self.added_mass
            out["m_s"] = float(p.m_s) + self.added_mass
            for name in ("I_z", "I_Phi_s", "I_y_s", "I_xz_s"):
                out[name] = float(getattr(p, name)) * ratio
        if self.lateral_accel != 0.0:
            out["a_y_ext"] = self.lateral_accel
        return out

    def speed_mps(self, trained: float) -> float:
        """The car's speed under this condition [m/s] (``trained``: the data's speed)."""
        return trained if self.speed_kmh is None else self.speed_kmh / 3.6


#: When a condition's wind gust blows in each window, and for how long [s]: from the start of
#: the measured part (``t_start_s`` = 5 s), so the imitation and safety metrics see the push
#: and the recovery.
GUST_START_S, GUST_S = 5.0, 1.0


class WindGust:
    """A lateral wind gust on the multi-body car: ``accel`` [m/s^2] (positive to the car's
    left) on every mass from ``start_s`` for ``duration_s`` of a closed loop, on top of the
    car's own external acceleration (a cross-slope): the ``disturbance`` of
    :func:`~lmpcil.studies.evaluation.closed_loop_eval`."""

    def __init__(self, accel: float, start_s: float = GUST_START_S, duration_s: float = GUST_S):
        self.accel, self.start_s, self.duration_s = float(accel), float(start_s), float(duration_s)
        self._base: float | None = None

    def __call__(self, plant, step: int) -> None:
        from ..vehicle.multibody import _IDX, MultiBodyBatch

        if not isinstance(plant, MultiBodyBatch):
            raise InvalidInputError(
                "a wind gust pushes CommonRoad's multi-body car (its external lateral "
                f"acceleration); the plant is a {type(plant).__name__}: evaluate on 'commonroad'"
            )
        i = _IDX["a_y_ext"]
        if self._base is None:
            self._base = float(plant.q[i])
        t = step * DT
        on = self.start_s - 1e-9 <= t < self.start_s + self.duration_s - 1e-9
        plant.q[i] = self._base + (self.accel if on else 0.0)


_DEG = math.pi / 180.0

#: The named conditions, in the order of the generalization table.
CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("nominal", "nothing changed (the training road's test lap)", "it was driven"),
        Condition(
            "displaced",
            "starts moved by +-1 m laterally and +-3 deg in heading (four combinations in turn)",
            "a centred car starts 1.2 m inside D1's lane edge; two of the four combinations head "
            "towards it at 0.7 m/s",
            start_offsets=((1.0, 3 * _DEG), (-1.0, -3 * _DEG), (1.0, -3 * _DEG), (-1.0, 3 * _DEG)),
        ),
        Condition(
            "narrow-lane",
            "the lane 1 m narrower (D1 4.5 -> 3.5 m, D2 8 -> 7 m); MPC lane rows follow",
            "the human's D1 drives stay within 1.41 m of the centre (+-1.75 m allowed)",
            lane_narrowing=1.0,
        ),
        Condition(
            "low-friction",
            "tire friction p_dx1, p_dy1 x 0.6 (wet asphalt)",
            "friction limit ~6 m/s^2 against 2.8 m/s^2 needed on the lap",
            friction_scale=0.6,
        ),
        Condition(
            "heavy-load",
            "+250 kg sprung mass (three adults), I_z, I_Phi_s, I_y_s, I_xz_s scaled with it",
            "within the car's payload; the tires' load sensitivity changes the balance only",
            added_mass=250.0,
        ),
        Condition(
            "cross-slope",
            "a 5% cross-slope to the right: 0.49 m/s^2 lateral on every mass",
            "about 0.002 rad more steering; roads are built with 2-7% cross-slopes",
            lateral_accel=-9.81 * math.sin(math.atan(0.05)),
        ),
        Condition(
            "sensor-noise",
            "white noise on the observed d (sd 0.1 m) and heading error (sd 1 deg)",
            "lane-keeping cameras report d to about 0.1 m",
            noise=(0.1, 1.0 * _DEG),
        ),
        Condition(
            "unseen-lap",
            "tight-lap: radii 50-60 m, curves up to 162 deg, two S-bends (978 m)",
            "3.9 m/s^2 at 50 km/h; the human model drives it inside D1's lane",
            road="tight-lap",
        ),
        Condition(
            "unseen-road",
            "hairpin-road: a 180 deg hairpin of radius 40 m and an S-bend (601 m, open)",
            "4.8 m/s^2 at 50 km/h; the human model drives it inside D1's lane",
            road="hairpin-road",
        ),
    )
}


def get_condition(name: str) -> Condition:
    """The condition named ``name`` (a clear error listing the names otherwise)."""
    try:
        return CONDITIONS[name]
    except KeyError:
        raise InvalidInputError(
            f"unknown condition {name!r}; expected one of {', '.join(CONDITIONS)}"
        ) from None


def road_files(name: str) -> tuple[Path, Path]:
    """The track file and the demonstrations' root (``D1/``, ``D2/``) of unseen road
    ``name``."""
    track, demos = ROADS / f"{name}.json", ROADS / name
    if not track.is_file() or not demos.is_dir():
        raise InvalidInputError(
            f"unseen road {name!r} is not installed: expected {track} and {demos}/ "
            "(regenerate with provenance/design_roads.py and `lmpcil demos generate`)"
        )
    return track, demos


def check_condition(condition: Condition, plant="commonroad", meta=None) -> None:
    """Refuse, before anything runs, a condition that cannot be evaluated on ``plant`` or whose
    unseen road is not installed.

    A condition that changes the car needs the multi-body car: ``"commonroad"``, or
    ``"auto"`` on a dataset (``meta``, its ``meta.json``; not checked without it) whose car is
    CommonRoad's. A :class:`~lmpcil.vehicle.Plant` object is refused under a condition that
    changes the car (lmpcil cannot change a car of the user's own) or the road (the object
    drives the road it was built on); a car file likewise under a car condition.
    """
    if condition.road is not None:
        road_files(condition.road)
    if isinstance(plant, str) and not plant.lower().endswith(".json"):
        if condition.changes_car and plant == "auto" and meta is not None:
            _auto_car(condition, meta)
        elif condition.changes_car and plant not in ("commonroad", "auto"):
            raise InvalidInputError(
                f"condition {condition.name!r} changes the demonstrator's car; evaluate it on "
                f"plant 'commonroad', not {plant!r}"
            )
        return
    if condition.changes_car:
        what = "a car file" if isinstance(plant, str | Path) else "a plant object"
        raise InvalidInputError(
            f"condition {condition.name!r} changes the car (CommonRoad's multi-body parameters), "
            f"which lmpcil cannot do to {what}; evaluate it on plant 'commonroad' (or 'auto' on "
            "data driven by CommonRoad's car)"
        )
    if condition.road is not None and not isinstance(plant, str | Path):
        raise InvalidInputError(
            f"condition {condition.name!r} drives the unseen road {condition.road!r}, and a "
            "plant object drives the road it was built on; pass a plant's name, 'auto' or a car "
            "file instead"
        )


def _auto_car(condition: Condition, meta) -> dict:
    """The record of the dataset's car (``meta["plant"]``) for a car condition, with the
    condition's overrides; refused unless it is CommonRoad's multi-body car."""
    from ..vehicle import PlantNotNamedError
    from ..vehicle.resolve import PLANT_ADVICE

    meta = getattr(meta, "meta", meta)  # a Dataset or its meta.json
    record = meta.get("plant") if isinstance(meta, dict) else None
    if not record or not record.get("name"):
        raise PlantNotNamedError(
            f"the data names no car (its meta.json has no 'plant'); {PLANT_ADVICE}"
        )
    if record["name"] not in ("commonroad", "commonroad-reference"):
        raise InvalidInputError(
            f"condition {condition.name!r} changes the demonstrator's car; the data's car is "
            f"{record['name']!r}, not CommonRoad's multi-body car; evaluate it on 'commonroad'"
        )
    values = {**record, **(record.get("params") or {})}
    pid = int(values.get("params_id", 1))
    overrides = {**(values.get("overrides") or {}), **condition.car_overrides(pid)}
    return {**values, "name": "commonroad", "params_id": pid, "overrides": overrides}


def condition_data(condition: Condition, dataset: str, track, data):
    """``(track, dataset)`` a condition is evaluated on: the unseen road's own for a road
    condition, else the given ones (``data``: the training dataset ``dataset`` ("D1"/"D2")."""
    if condition.road is None:
        return track, data
    if dataset not in ("D1", "D2"):
        raise InvalidInputError(
            f"the unseen road {condition.road!r} has D1- and D2-style demonstrations; the "
            f"policy's dataset is named {dataset!r} (its meta.json 'dataset'), neither of them"
        )
    from ..human import load_dataset
    from ..road import load_track

    track_file, root = road_files(condition.road)
    return load_track(track_file), load_dataset(root / dataset)


def adapt_policy(
    policy,
    kind: str,
    track,
    lane_width: float,
    soft: bool = False,
    vehicle=None,
    margin_scale: float = 1.0,
):
    """``policy`` (built for its training road) for another ``track`` and ``lane_width``: an
    MPC policy gets a new QP-MPC (lane rows at ``+-lane_width/2``, the road's curvature; soft
    rows, an L1 + quadratic slack penalty, with ``soft``; its model's parameters ``vehicle``,
    default the policy's own; its fixed ``lane_margin`` times ``margin_scale``) with its
    learned head unchanged; a network's inputs are re-read from ``track``."""
    from ..learning import MLPPolicy, MPCPolicyNet
    from ..problems.lane_keeping import QPMPC, LaneKeepingConfig
    from ..vehicle import VehicleParams
    from .experiments import get_experiment

    if isinstance(policy, MPCPolicyNet):
        params = get_experiment(kind).params
        bound = getattr(policy.mpc, "parametrization", None)
        if bound is not None and params is not None:  # what it learns (a model term too)
            params = replace(params, learnable=tuple(bound.learnable))
        if params is not None and margin_scale != 1.0 and "lane_margin" in params.fixed:
            margin = float(params.fixed["lane_margin"]) * float(margin_scale)
            params = replace(params, fixed={**params.fixed, "lane_margin": margin})
        old = getattr(policy.mpc, "config", None)
        stage = isinstance(old, LaneKeepingConfig) and old.stage_reference
        cfg = LaneKeepingConfig(lane_width=lane_width, soft=soft, stage_reference=stage)
        if vehicle is None:
            vehicle = getattr(policy.mpc, "vehicle", None) or VehicleParams()
        policy.mpc = QPMPC(track, vehicle, cfg, params)
        policy.track = track
    elif isinstance(policy, MLPPolicy):
        policy.track = track
    return policy


def condition_plant(condition: Condition, track, plant="commonroad", meta=None):
    """The plant of a condition on ``track``: ``plant`` (a name of
    :data:`lmpcil.vehicle.PLANTS`, ``"auto"``: the car of the dataset whose ``meta.json`` is
    ``meta``, a car file, or a :class:`~lmpcil.vehicle.Plant` object;
    :func:`~lmpcil.vehicle.resolve_plant`); a condition that changes the car needs the
    multi-body car (:func:`check_condition`), whose parameters it changes."""
    from ..vehicle import MultiBodyBatch, plant_from_record, resolve_plant

    check_condition(condition, plant, meta)
    if condition.changes_car:
        if plant == "auto":
            record = _auto_car(condition, meta)
            if condition.speed_kmh is not None:
                record["speed_set_point_mps"] = condition.speed_kmh / 3.6
            return plant_from_record(record, track)
        if condition.speed_kmh is None:
            return MultiBodyBatch(track, overrides=condition.car_overrides())
        return MultiBodyBatch(
            track, overrides=condition.car_overrides(), vx=condition.speed_kmh / 3.6
        )
    return resolve_plant(plant, track, meta=meta)


def displaced_starts(condition: Condition, x0: torch.Tensor) -> torch.Tensor:
    """The window starts ``x0`` (B, 6) moved by the condition's offsets, in turn."""
    if not condition.start_offsets:
        return x0
    x0 = x0.clone()
    for b in range(x0.shape[0]):
        dd, dth = condition.start_offsets[b % len(condition.start_offsets)]
        x0[b, D] += dd
        x0[b, TH] += dth
    return x0


def evaluate_condition(
    policy,
    kind: str,
    condition: Condition | str,
    dataset,
    track,
    settings,
    laps: list[int] | None = None,
    windows: int = 8,
    plant="commonroad",
    seed: int | None = None,
    soft: bool = False,
) -> tuple[dict, dict]:
    """Closed-loop metrics of ``policy`` (trained as experiment ``kind`` on ``dataset``,
    ``track``) under ``condition``: ``windows`` random 10 s windows (seeded) of ``laps`` (every
    lap of an unseen road's demonstrations; default the training road's test lap 10), from the
    human's states (displaced by the condition), on the condition's plant and lane. Returns
    ``(policy metrics, the human's metrics on the same windows)``; the human's safety is
    measured against the condition's lane (his path was driven in the original one).
    ``soft``: an MPC policy's lane rows soft (:func:`adapt_policy`). ``policy`` is adapted to
    the condition's road and lane for the evaluation only, and left as it was given.
    ``plant``: see :func:`condition_plant` (``"auto"``: the car of ``dataset``'s
    ``meta.json``, also on an unseen road).

    Besides the metrics of :func:`~lmpcil.studies.evaluation.window_metrics`:
    ``max_deviation_m``, the largest ``|d - d*|`` over the whole window (from the first
    sample: a displaced start's offset and overshoot included), ``max_deviation_after_ts_m``
    the same from ``t_s`` on (what is left after the recovery); ``start_outside_lane``, the
    windows that start outside the condition's lane; ``infeasible``, the windows where an
    MPC's QP became infeasible even with the soft fallback (the car is frozen there and
    counted by the safety metrics); ``fallback_steps`` and ``fallback_windows``, the steps
    whose hard QP was infeasible and that were solved with soft lane rows, and the windows
    that had any; ``left_road``, the windows frozen past ``|d| > 3 w`` (``w`` the trained
    lane's width); ``failed_cars``, the multi-body car's failed integrations;
    ``windows_requested`` and ``windows``, the windows asked for and those run (every window
    the laps hold, at a 1 s stride, when they hold fewer: the request is then recorded, not
    silently cut).

    A condition at another speed (``speed_kmh``) drives the car and the MPC's model at that
    speed, from the human's starts with their lateral velocity and yaw rate scaled by the
    speed ratio, and measures the imitation against the human's offset at the same station
    (his path in metres, not in time); an MPC policy's lane margin (the model's one-step
    mismatch measured at the data's speed, :mod:`lmpcil.studies.margin`) is scaled by the
    speed ratio squared above the data's speed, as the lateral acceleration the mismatch
    grows with.
    """
    return evaluate_conditions(
        policy, kind, [condition], dataset, track, settings, laps, windows, plant, seed, soft
    )[0]


def evaluate_conditions(
    policy,
    kind: str,
    conditions,
    dataset,
    track,
    settings,
    laps: list[int] | None = None,
    windows: int = 8,
    plant="commonroad",
    seed: int | None = None,
    soft: bool = False,
) -> list[tuple[dict, dict]]:
    """:func:`evaluate_condition` of several conditions that differ only in their starts and
    their observation noise (the same :attr:`Condition.shared`: the sizes of a displaced-start
    or a sensor-noise ladder), driven as one batch of ``len(conditions) x windows`` cars: the
    same windows for each, each condition's noise drawn for its own cars. One
    ``(metrics, human)`` pair per condition, in order."""
    from .evaluation import _sample_windows, closed_loop_eval
    from .settings import select_laps

    if isinstance(windows, bool) or not isinstance(windows, int) or windows < 1:
        raise InvalidInputError(
            f"windows (--windows) must be an integer >= 1 (random 10 s windows per "
            f"condition), got {windows!r}"
        )
    conds = [get_condition(c) if isinstance(c, str) else c for c in conditions]
    if not conds:
        raise InvalidInputError("conditions must name at least one condition")
    if len({c.shared for c in conds}) > 1:
        raise InvalidInputError(
            "conditions evaluated as one batch may differ only in their starts and their "
            f"noise; {[c.name for c in conds]} differ in more (evaluate them one by one)"
        )
    cond = conds[0]
    road, data = condition_data(cond, dataset.name, track, dataset)
    width = cond.lane_width(dataset.lane_width)
    if cond.road is not None:
        laps = [lap.number for lap in data.laps]
    sel = select_laps(data, [10] if laps is None else laps)
    seed = settings.seed if seed is None else seed
    x0, d_ref, items = _sample_windows(sel, settings, road, windows, seed + 1)
    n = x0.shape[0]
    car = condition_plant(cond, road, plant, getattr(dataset, "meta", None))
    vx_data = _data_speed(dataset)
    ratio = cond.speed_mps(vx_data) / vx_data
    starts = torch.cat([displaced_starts(c, x0) for c in conds])
    starts[:, VY] *= ratio  # at another speed, the same path: v_y and r scale with v
    starts[:, R] *= ratio
    noise: tuple | None = None
    if any(any(c.noise) for c in conds):
        noise = tuple(
            torch.tensor([c.noise[k] for c in conds for _ in range(n)], dtype=torch.float64)
            for k in (0, 1)
        )
    events: dict = {}
    saved = {k: getattr(policy, k) for k in ("mpc", "track") if hasattr(policy, k)}
    try:
        vehicle = _model_at_speed(policy, cond)
        # the model's mismatch grows with the lateral acceleration, ~ v^2: the lane margin
        # measured at the data's speed, scaled by the speed ratio squared (never below it)
        scale = max(1.0, ratio**2)
        adapt_policy(policy, kind, road, width, soft=soft, vehicle=vehicle, margin_scale=scale)
        states, a_y = closed_loop_eval(
            policy,
            car,
            starts,
            d_ref.shape[1] - 1,
            data.lane_width,  # the road-departure cut-off (3 w) of the trained lane, always
            observation_noise=noise,
            noise_seed=seed + 7,
            events=events,
            disturbance=WindGust(cond.gust_accel) if cond.gust_accel else None,
        )
    finally:  # the caller's policy is left for its own road and lane
        for k, v in saved.items():
            setattr(policy, k, v)
    if cond.speed_kmh is not None:  # the human's offset at the car's own stations
        d_ref = _reference_by_station(states, items, sel, road).repeat(len(conds), 1)
    else:
        d_ref = d_ref.repeat(len(conds), 1)
    return [
        _condition_metrics(
            states, a_y, d_ref, starts, items, events, car, width, settings, windows, i, n
        )
        for i in range(len(conds))
    ]


def _data_speed(dataset) -> float:
    """The demonstrations' speed [m/s] (``meta.json``'s ``speed_mps``, else the paper's)."""
    from ..vehicle import VehicleParams

    meta = getattr(dataset, "meta", None) or {}
    speed = meta.get("speed_mps") if isinstance(meta, dict) else None
    return float(speed) if speed else float(VehicleParams().vx)


def _model_at_speed(policy, cond: Condition):
    """The MPC's model of ``policy`` at the condition's speed (None: the policy's own)."""
    if cond.speed_kmh is None:
        return None
    vehicle = getattr(getattr(policy, "mpc", None), "vehicle", None)
    if vehicle is None:
        return None  # a network: nothing to tell it
    return replace(vehicle, vx=cond.speed_kmh / 3.6)


def _reference_by_station(states, items, laps, track) -> torch.Tensor:
    """``(n, T+1)``: the human's offset of each window's lap (``items``, ``n`` of them) at the
    stations of the first ``n`` cars (the lap's ``d`` against its ``s``, periodic on a closed
    road). A speed condition never shares its batch (the speed is part of
    :attr:`Condition.shared`), so its cars are these ``n``."""
    by_lap = {lap.number: lap for lap in laps}
    period = float(track.length) if track.closed else None
    out = [
        np.interp(states[b, :, S].numpy(), lap.s, lap.d, period=period)
        for b, lap in enumerate(by_lap[int(it["lap"])] for it in items)
    ]
    return torch.as_tensor(np.stack(out), dtype=torch.float64)


def _condition_metrics(
    states, a_y, d_ref, starts, items, events, car, width, settings, windows, i, n
) -> tuple[dict, dict]:
    """The metrics of the ``i``-th condition of a batch (its ``n`` cars)."""
    from .evaluation import human_metrics, window_metrics

    lo, hi = i * n, (i + 1) * n
    t_start = round(settings.t_start_s / DT)
    st, ay, ref = states[lo:hi], a_y[lo:hi], d_ref[lo:hi]
    res = window_metrics(st, ay, ref, width, t_start)
    dev = (st[:, :, D] - ref).abs()
    res["max_deviation_m"] = float(dev.max())  # from the human, over the whole window
    res["max_deviation_after_ts_m"] = float(dev[:, t_start:].max())
    res["start_outside_lane"] = int((starts[lo:hi, D].abs() > width / 2).sum())

    def mine(d: dict) -> dict:
        return {b: v for b, v in d.items() if lo <= b < hi}

    res["infeasible"] = len(mine(events["infeasible"]))
    fallback = mine(events["fallback"])
    res["fallback_steps"] = int(sum(fallback.values()))
    res["fallback_windows"] = len(fallback)
    res["left_road"] = len(mine(events["left_road"]))
    res["failed_cars"] = len([b for b in getattr(car, "failed", []) if lo <= b < hi])
    res["windows_requested"] = windows
    res["windows"] = len(items)  # fewer than requested when the laps hold fewer windows
    human = human_metrics(items, width, t_start=t_start)
    human["max_deviation_m"] = human["max_deviation_after_ts_m"] = 0.0
    return res, human


__all__ = [
    "CONDITIONS",
    "Condition",
    "ROADS",
    "adapt_policy",
    "check_condition",
    "condition_data",
    "condition_plant",
    "displaced_starts",
    "GUST_S",
    "GUST_START_S",
    "WindGust",
    "evaluate_condition",
    "evaluate_conditions",
    "get_condition",
    "road_files",
]
