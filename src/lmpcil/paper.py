"""The paper's numbers, in one place (Acerbo et al. 2022, Sec. 3-4).

Every module of the domain and the studies takes these from here; none repeats them as a
literal. The generic layer (:mod:`lmpcil.mpc`) knows none of them.

State and input of the MPC's model (:mod:`lmpcil.vehicle.model`), in this order::

    x = (vy, r, s, d, th, delta)     u = (delta_dot,)

``vy`` lateral velocity [m/s], ``r`` yaw rate [rad/s], ``s`` arc length along the centerline
[m], ``d`` lateral offset (> 0 left) [m], ``th`` heading error (counter-clockwise positive)
[rad], ``delta`` steering angle [rad]; ``delta_dot`` steering rate [rad/s]. The demonstration
files spell two of them out as column names (``yaw_rate``, ``heading_error``:
:data:`FILE_COLUMNS`); everywhere in code the state names are the ones above.
"""

from __future__ import annotations

from types import MappingProxyType

#: Sample time of the MPC, the plants and the demonstrations [s].
DT = 0.1
#: MPC horizon N (steps of DT).
HORIZON = 20
#: Longitudinal speed, 50 km/h [m/s].
SPEED = 50.0 / 3.6
#: The MPC model's state names, in order.
STATES = ("vy", "r", "s", "d", "th", "delta")
#: The MPC model's input names.
INPUTS = ("delta_dot",)
#: Index of each state in :data:`STATES`.
VY, R, S, D, TH, DELTA = range(6)
NX, NU = len(STATES), len(INPUTS)
#: The plants' state: the MPC state with the commanded and the actual steering angle.
PLANT_STATES = ("vy", "r", "s", "d", "th", "delta_cmd", "delta")
#: The demonstration file's column for each state it records (see ``data/README.md``).
FILE_COLUMNS = MappingProxyType(
    {
        "vy": "vy",
        "r": "yaw_rate",
        "s": "s",
        "d": "d",
        "th": "heading_error",
        "delta": "steering_angle",
    }
)

#: Lane width of each dataset [m] (D1: "just keep the lane"; D2: the inner radius of curves).
LANE_WIDTH = MappingProxyType({"D1": 4.5, "D2": 8.0})
#: The instruction given to the driver of each dataset.
INSTRUCTION = MappingProxyType(
    {
        "D1": "just keep the lane",
        "D2": "keep the lane while travelling on the inner radius of the curves",
    }
)
#: The default lane (D1's) where none is given.
DEFAULT_LANE_WIDTH = LANE_WIDTH["D1"]

#: The MPC's 8 parameters and their defaults.
PARAM_DEFAULTS = MappingProxyType(
    {
        "W_d": 1.0,
        "dbar": 0.0,
        "W_th": 1.0,
        "W_dd": 1.0,
        "W_N": 0.0,
        "dbar_N": 0.0,
        "lane_margin": 0.0,
        "stiffness_scale": 1.0,
    }
)
PARAM_NAMES = tuple(PARAM_DEFAULTS)
#: What D1 learns (static costs) and what it fixes.
D1_LEARNABLE = ("W_d", "W_th", "W_dd", "dbar")
D1_FIXED = MappingProxyType({"W_N": 0.0})
#: What D2 learns (the terminal target, from an MLP of the curvature ahead) and what it fixes.
D2_LEARNABLE = ("dbar_N",)
D2_FIXED = MappingProxyType({"W_d": 0.0, "W_th": 1.0, "W_dd": 1.0, "W_N": 1.0})

__all__ = [
    "D1_FIXED",
    "D1_LEARNABLE",
    "D2_FIXED",
    "D2_LEARNABLE",
    "DEFAULT_LANE_WIDTH",
    "DELTA",
    "DT",
    "FILE_COLUMNS",
    "HORIZON",
    "INPUTS",
    "INSTRUCTION",
    "LANE_WIDTH",
    "NU",
    "NX",
    "PARAM_DEFAULTS",
    "PARAM_NAMES",
    "PLANT_STATES",
    "SPEED",
    "STATES",
    "D",
    "R",
    "S",
    "TH",
    "VY",
]
