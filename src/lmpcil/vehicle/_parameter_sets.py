"""CommonRoad's vehicle parameter sets, read once per process.

``vehiclemodels.vehicle_parameters.setup_vehicle_parameters`` parses a YAML file through
OmegaConf on every call (about 0.2 s; a quick reproduction builds the multi-body car about a
hundred times). :func:`commonroad_parameters` reads each set once and hands out a deep copy
(about 0.1 ms), so that a caller may change its copy without changing anyone else's.
"""

from __future__ import annotations

import copy
import functools
from typing import Any


@functools.cache
def _read(vehicle_id: int) -> Any:
    from vehiclemodels.vehicle_parameters import setup_vehicle_parameters

    return setup_vehicle_parameters(vehicle_id=vehicle_id)


def commonroad_parameters(vehicle_id: int) -> Any:
    """A fresh copy of CommonRoad's parameter set ``vehicle_id`` (1-4), equal field for field
    to ``setup_vehicle_parameters(vehicle_id=vehicle_id)``."""
    return copy.deepcopy(_read(int(vehicle_id)))
