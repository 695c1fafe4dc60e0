"""lmpcil: MPC-based imitation learning for safe, human-like driving.

The public API re-exported here; see each module for details:

* :mod:`lmpcil.model` -- vehicle parameters and the MPC's Frenet bicycle model.
* :mod:`lmpcil.track` -- the track (curvature profile, Frenet projection, file format).
* :mod:`lmpcil.plant` -- higher-fidelity simulators (Pacejka plant, CommonRoad adapter).
* :mod:`lmpcil.mpc` -- the differentiable linearized QP-MPC layer for any declared problem.
* :mod:`lmpcil.problems` -- problems declared with it: the paper's lane keeping (``QPMPC``) and
  a kinematic car.
* :mod:`lmpcil.metrics` -- imitation, safety and comfort metrics.
* :mod:`lmpcil.simulate` -- closed-loop simulation and the baseline controller.
"""

from .errors import (
    DataFormatError,
    InfeasibleError,
    InvalidInputError,
    LmpcilError,
    MissingFileError,
    SolverError,
    UnknownOptionError,
)
from .metrics import trajectory_metrics
from .model import FrenetBicycle, VehicleParams
from .mpc import LinearizedMPC, MPCInfo, MPCProblem, MPCResult
from .mpc.qp import ActiveSetRule
from .plant import CommonRoadPlant, NonlinearPlant
from .problems.lane_keeping import QPMPC, MPCConfig, Parametrization
from .simulate import BaselineController, MPCPolicy, Trajectory, closed_loop
from .track import Track, load_track, paper_track

__version__ = "0.2.0"

__all__ = [
    "QPMPC",
    "LinearizedMPC",
    "MPCProblem",
    "ActiveSetRule",
    "BaselineController",
    "CommonRoadPlant",
    "DataFormatError",
    "FrenetBicycle",
    "InfeasibleError",
    "InvalidInputError",
    "LmpcilError",
    "MissingFileError",
    "MPCConfig",
    "MPCInfo",
    "MPCPolicy",
    "MPCResult",
    "NonlinearPlant",
    "Parametrization",
    "SolverError",
    "Track",
    "Trajectory",
    "UnknownOptionError",
    "VehicleParams",
    "closed_loop",
    "load_track",
    "paper_track",
    "trajectory_metrics",
]
