"""lmpcil: MPC-based imitation learning for safe, human-like driving.

The package in three layers, each importing only the ones below it:

* the generic layer -- :mod:`lmpcil.mpc`: the differentiable linearized QP-MPC (and its NLP)
  for any declared problem; it knows no car, road or experiment;
* the domain -- :mod:`lmpcil.road` (tracks and open roads), :mod:`lmpcil.vehicle` (the MPC's
  model and the plants), :mod:`lmpcil.metrics`, :mod:`lmpcil.problems` (problems declared
  with the layer: the paper's lane keeping, a kinematic car), :mod:`lmpcil.human` (the human
  driver model and the demonstrations) and :mod:`lmpcil.learning` (policies, rollouts,
  MPC-BCO, baselines, closed-loop simulation);
* the application -- :mod:`lmpcil.studies`: the paper's experiments and reproduction, the
  QP-vs-NLP study, the benchmark, sweeps; what :mod:`lmpcil.cli` runs.

:mod:`lmpcil.paper` holds the paper's numbers (lane widths, ``dt``, horizon, state names, the
D1/D2 parameters), :mod:`lmpcil.errors` the exceptions.

The names below are the public API, importable from here (``from lmpcil import QPMPC``); they
are loaded on first use, so ``import lmpcil.mpc`` imports nothing of the rest.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.8.0"

#: public name -> the module that defines it
_EXPORTS = {
    "DataFormatError": "lmpcil.errors",
    "IncompleteOutputError": "lmpcil.errors",
    "OutputExistsError": "lmpcil.errors",
    "InfeasibleError": "lmpcil.errors",
    "InvalidInputError": "lmpcil.errors",
    "LmpcilError": "lmpcil.errors",
    "MissingDependencyError": "lmpcil.errors",
    "MissingFileError": "lmpcil.errors",
    "NonFiniteLinearizationError": "lmpcil.errors",
    "SolverError": "lmpcil.errors",
    "UnknownOptionError": "lmpcil.errors",
    "ActiveSetRule": "lmpcil.mpc",
    "LayerConfig": "lmpcil.mpc",
    "LinearizedMPC": "lmpcil.mpc",
    "MapGradient": "lmpcil.mpc",
    "MPCInfo": "lmpcil.mpc",
    "MPCProblem": "lmpcil.mpc",
    "MPCResult": "lmpcil.mpc",
    "NLPConfig": "lmpcil.mpc",
    "NLPMPC": "lmpcil.mpc",
    "Parametrization": "lmpcil.mpc",
    "QPGradient": "lmpcil.mpc",
    "WarmStart": "lmpcil.mpc",
    "QPMPC": "lmpcil.problems.lane_keeping",
    "LaneKeepingConfig": "lmpcil.problems.lane_keeping",
    "LaneKeepingNLP": "lmpcil.problems.lane_keeping",
    "LaneKeepingParametrization": "lmpcil.problems.lane_keeping",
    "Road": "lmpcil.interfaces",
    "Track": "lmpcil.road",
    "load_track": "lmpcil.road",
    "paper_track": "lmpcil.road",
    "FrenetBicycle": "lmpcil.vehicle",
    "VehicleParams": "lmpcil.vehicle",
    "NonlinearPlant": "lmpcil.vehicle",
    "CommonRoadPlant": "lmpcil.vehicle",
    "Plant": "lmpcil.vehicle",
    "PlantNotNamedError": "lmpcil.vehicle",
    "MPCModelNotNamedError": "lmpcil.vehicle",
    "resolve_mpc_model": "lmpcil.vehicle",
    "resolve_plant": "lmpcil.vehicle",
    "trajectory_metrics": "lmpcil.metrics",
    "BaselineController": "lmpcil.learning",
    "MPCPolicy": "lmpcil.learning",
    "Trajectory": "lmpcil.learning",
    "closed_loop": "lmpcil.learning",
    "load_dataset": "lmpcil.human",
}


#: removed public name -> what to use instead (the AttributeError says so)
_REMOVED = {
    "MPCConfig": (
        "lmpcil.MPCConfig was removed (it was a deprecated alias): use "
        "lmpcil.LaneKeepingConfig(lane_width=..., layer=lmpcil.LayerConfig(solver=..., ...))"
    ),
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        if name in _REMOVED:
            raise AttributeError(_REMOVED[name], name=name, obj=None)
        raise AttributeError(f"module 'lmpcil' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])


if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from .errors import (
        DataFormatError,
        IncompleteOutputError,
        InfeasibleError,
        InvalidInputError,
        LmpcilError,
        MissingDependencyError,
        MissingFileError,
        NonFiniteLinearizationError,
        OutputExistsError,
        SolverError,
        UnknownOptionError,
    )
    from .human import load_dataset
    from .interfaces import Road
    from .learning import BaselineController, MPCPolicy, Trajectory, closed_loop
    from .metrics import trajectory_metrics
    from .mpc import (
        NLPMPC,
        ActiveSetRule,
        LayerConfig,
        LinearizedMPC,
        MapGradient,
        MPCInfo,
        MPCProblem,
        MPCResult,
        NLPConfig,
        Parametrization,
        QPGradient,
        WarmStart,
    )
    from .problems.lane_keeping import (
        QPMPC,
        LaneKeepingConfig,
        LaneKeepingNLP,
        LaneKeepingParametrization,
    )
    from .road import Track, load_track, paper_track
    from .vehicle import (
        CommonRoadPlant,
        FrenetBicycle,
        MPCModelNotNamedError,
        NonlinearPlant,
        Plant,
        PlantNotNamedError,
        VehicleParams,
        resolve_mpc_model,
        resolve_plant,
    )

__all__ = [
    "ActiveSetRule",
    "BaselineController",
    "CommonRoadPlant",
    "DataFormatError",
    "FrenetBicycle",
    "IncompleteOutputError",
    "InfeasibleError",
    "InvalidInputError",
    "LaneKeepingConfig",
    "LaneKeepingNLP",
    "LaneKeepingParametrization",
    "LayerConfig",
    "LinearizedMPC",
    "LmpcilError",
    "MPCInfo",
    "MPCModelNotNamedError",
    "MPCPolicy",
    "MPCProblem",
    "MPCResult",
    "MissingDependencyError",
    "MapGradient",
    "MissingFileError",
    "NLPConfig",
    "NLPMPC",
    "NonFiniteLinearizationError",
    "NonlinearPlant",
    "OutputExistsError",
    "Parametrization",
    "Plant",
    "PlantNotNamedError",
    "QPGradient",
    "QPMPC",
    "SolverError",
    "Road",
    "Track",
    "Trajectory",
    "UnknownOptionError",
    "VehicleParams",
    "WarmStart",
    "closed_loop",
    "load_dataset",
    "load_track",
    "paper_track",
    "resolve_mpc_model",
    "resolve_plant",
    "trajectory_metrics",
]
