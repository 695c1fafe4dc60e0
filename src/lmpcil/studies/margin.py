"""The lane margin of the study's MPC policies, from the measured mismatch of the MPC's model.

The MPC predicts with the Frenet bicycle (:class:`~lmpcil.vehicle.model.FrenetBicycle`, the
paper's car); the demonstrations were driven by CommonRoad's multi-body car. Where the MPC
plans the car exactly onto the lane's edge, the car it drives ends the step up to the model's
one-step error beyond it, the next QP starts outside its own rows, and is infeasible. The lane
rows of the study's policies are therefore shrunk by that error (``lane_margin``), measured
once on the training laps, before any policy is trained (:func:`one_step_mismatch`), and
rounded up to the millimetre: :data:`LANE_MARGIN`. It is not tuned on any result.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..paper import D

#: The lane margin of the study's MPC policies [m]: the largest one-step error in ``d`` of the
#: MPC's model on the demonstrator's car, training laps 1-2 of D1 and D2 (4.97 mm on the
#: shipped data, :func:`one_step_mismatch`), rounded up to the millimetre.
LANE_MARGIN = 0.005


def one_step_mismatch(laps, track, vehicle=None) -> dict:
    """The one-step prediction error of the MPC's model ``vehicle`` (default the paper's car,
    :class:`~lmpcil.vehicle.VehicleParams`) on demonstrated ``laps``: from each recorded state
    and steering rate, one 0.1 s RK4 step against the next recorded state. Returns the
    lateral offset's error ``{"max_m", "p99_m", "mean_m", "samples"}`` and
    ``"margin_m"``, the largest error rounded up to the millimetre."""
    from ..vehicle import VehicleParams
    from ..vehicle.model import FrenetBicycle

    model = FrenetBicycle(vehicle or VehicleParams(), track)
    errors = []
    for lap in laps:
        x = torch.as_tensor(lap.states, dtype=torch.float64)
        u = torch.as_tensor(lap["steering_rate"], dtype=torch.float64)[: x.shape[0] - 1, None]
        with torch.no_grad():
            nxt = model.step(x[:-1], u)
        errors.append((nxt[:, D] - x[1:, D]).abs().numpy())
    e = np.concatenate(errors)
    return {
        "max_m": float(e.max()),
        "p99_m": float(np.quantile(e, 0.99)),
        "mean_m": float(e.mean()),
        "samples": int(e.size),
        "margin_m": math.ceil(float(e.max()) * 1000.0 - 1e-9) / 1000.0,
    }


__all__ = ["LANE_MARGIN", "one_step_mismatch"]
