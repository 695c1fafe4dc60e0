"""Physical sanity checks of a lane-keeping set-up: the lane against the car, the road against
the car's speed, tyres and steering. They run before any problem is built or any car driven.

* :func:`check_lane_width` -- the lane must be at least as wide as the car (lane rows on the
  centre of gravity), or wider than it when the rows hold the whole car
  (``hold_whole_car=True``: ``|d| <= (w - car_width)/2``).
* :func:`check_track_feasible` -- the road's tightest curve must be followable:

  (a) the Frenet frame is regular over the lane, ``1 - kappa d > 0`` for ``|d| <= w/2``, i.e.
      ``max|kappa| w/2 < 1`` (no curve of radius at most half the lane width);
  (b) the centreline's steady lateral acceleration ``vx^2 max|kappa|`` is at most
      :data:`FRICTION_MARGIN` ``* mu g`` (what the tyres give, with a reserve for the
      corrections of a controller; the Pacejka plant's lateral force saturates at ``mu F_z``,
      so ``|a_y| <= mu g`` is a hard physical bound);
  (c) the steady-state steering angle ``L kappa + K vx^2 kappa`` (kinematic part plus
      understeer, :meth:`~lmpcil.vehicle.VehicleParams.steady_state_steering`) is within the
      steering limit ``delta_max`` (the MPC's own "steer" rows).

  The checks are on the centreline at the car's constant speed ``vx`` (a driver may cut a
  corner inside a wide lane, so (b) and (c) are slightly conservative for wide lanes).

The car's width is not a field of :class:`~lmpcil.vehicle.VehicleParams`: :data:`CAR_WIDTH` is
that of the parameter set the car comes from (CommonRoad's vehicle 1, the Ford Escort:
``vehiclemodels`` ``parameters_vehicle1``, ``w = 1.674`` m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import InvalidInputError
from ..interfaces import as_road
from ..mpc.validate import check_number

if TYPE_CHECKING:  # pragma: no cover
    from ..vehicle import VehicleParams

#: Width of the car [m]: CommonRoad's vehicle 1 (Ford Escort), ``parameters_vehicle1.w``
#: (Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020, Tab. 6), the parameter set of
#: :class:`~lmpcil.vehicle.VehicleParams` and of the demonstrations' multi-body car.
CAR_WIDTH = 1.674
#: Share of the tyres' friction limit ``mu g`` that a road may ask for in steady cornering on
#: its centreline (check (b) of :func:`check_track_feasible`): 0.8, a 20 % reserve for the
#: controller's corrections (near ``mu g`` the Pacejka force is saturated and any offset or
#: heading error can no longer be corrected).
FRICTION_MARGIN = 0.8
#: Gravitational acceleration [m/s^2] (as ``lmpcil.vehicle.model.GRAVITY``).
GRAVITY = 9.81


def check_car_width(car_width: float = CAR_WIDTH, hold_whole_car: bool = False) -> float:
    """Check the car's width [m] (a finite number > 0) and ``hold_whole_car`` (a bool), and
    return the width.

    Raises
    ------
    InvalidInputError
        Naming the value that is wrong.
    """
    if not isinstance(hold_whole_car, bool):
        raise InvalidInputError(f"hold_whole_car must be True or False, got {hold_whole_car!r}")
    return check_number(car_width, "car_width", low=0.0, open_low=True)


def check_lane_width(
    lane_width: float,
    car_width: float = CAR_WIDTH,
    hold_whole_car: bool = False,
    name: str = "lane_width",
) -> float:
    """Check the lane against the car and return the half-width the lane rows allow [m].

    Returns ``w/2`` (rows on the centre of gravity) or ``(w - car_width)/2``
    (``hold_whole_car``: the whole car inside the lane, its heading neglected). ``name`` is how
    the caller spells the lane width in the message (``"--lane-width"`` on the command line).

    Raises
    ------
    InvalidInputError
        ``lane_width`` or ``car_width`` not a finite number > 0; a lane narrower than the car;
        with ``hold_whole_car``, a lane not wider than the car.
    """
    car = check_car_width(car_width, hold_whole_car)
    w = check_number(lane_width, name, low=0.0, open_low=True)
    if hold_whole_car:
        if w <= car:
            raise InvalidInputError(
                f"{name} {w:g} m is not wider than the car ({car:g} m wide): with "
                f"hold_whole_car=True the lane rows are |d| <= ({name} - car width)/2 = "
                f"{(w - car) / 2:g} m, which needs a lane wider than {car:g} m"
            )
        return (w - car) / 2.0
    if w < car:
        raise InvalidInputError(
            f"{name} {w:g} m is narrower than the car ({car:g} m wide): the lane rows and the "
            "violation count (|d| <= w/2) hold only the car's centre of gravity, so a car that "
            f"cannot fit in the lane would pass them; use a lane at least {car:g} m wide"
        )
    return w / 2.0


@dataclass(frozen=True)
class TrackFeasibility:
    """The numbers of :func:`check_track_feasible`'s checks for one road (all passed).

    ``kappa_max`` [1/m]; ``frenet_ratio = kappa_max w/2`` (< 1); ``lateral_acceleration =
    vx^2 kappa_max`` and its ``lateral_acceleration_limit = margin mu g`` [m/s^2];
    ``steady_steering = L kappa_max + K vx^2 kappa_max`` and ``steering_limit`` [rad].
    """

    kappa_max: float
    frenet_ratio: float
    lateral_acceleration: float
    lateral_acceleration_limit: float
    steady_steering: float
    steering_limit: float

    def to_dict(self) -> dict[str, float]:
        """The numbers as a JSON-ready dict (with units in the keys)."""
        return {
            "kappa_max_per_m": self.kappa_max,
            "frenet_kappa_half_lane": self.frenet_ratio,
            "lateral_acceleration_mps2": self.lateral_acceleration,
            "lateral_acceleration_limit_mps2": self.lateral_acceleration_limit,
            "steady_steering_rad": self.steady_steering,
            "steering_limit_rad": self.steering_limit,
        }


def check_track_feasible(
    track: Any,
    vehicle: VehicleParams | None = None,
    lane_width: float | None = None,
    friction_margin: float = FRICTION_MARGIN,
) -> TrackFeasibility:
    """Check that ``vehicle`` can follow ``track`` at its speed in a lane of ``lane_width``.

    The three checks (a) Frenet frame, (b) tyre friction, (c) steering limit of the module's
    docstring, on ``track.kappa_max`` (a :class:`~lmpcil.road.Track`; any object with a
    ``kappa_max`` attribute and optionally a ``name`` works, through
    :func:`~lmpcil.interfaces.as_road`).

    Parameters
    ----------
    track : Track
        The road (a closed lap or an open road).
    vehicle : VehicleParams, optional
        The car (default :class:`~lmpcil.vehicle.VehicleParams`): ``vx``, ``mu``, ``lf + lr``,
        the understeer gradient and ``delta_max``.
    lane_width : float, optional
        Lane width [m] (default :data:`lmpcil.paper.DEFAULT_LANE_WIDTH`).
    friction_margin : float
        Share of ``mu g`` allowed (default :data:`FRICTION_MARGIN`), in ``(0, 1]``.

    Returns
    -------
    TrackFeasibility
        The numbers of the checks.

    Raises
    ------
    InvalidInputError
        The first check that fails, with its numbers; or a ``track`` without ``kappa_max``.
    """
    if vehicle is None:
        from ..vehicle import VehicleParams

        vehicle = VehicleParams()
    if lane_width is None:
        from ..paper import DEFAULT_LANE_WIDTH

        lane_width = DEFAULT_LANE_WIDTH
    w = check_number(lane_width, "lane_width", low=0.0, open_low=True)
    margin = check_number(friction_margin, "friction_margin", low=0.0, high=1.0, open_low=True)
    road = as_road(track)
    if road.kappa_max is None:
        raise InvalidInputError(
            f"cannot check the road: {type(track).__name__} has no kappa_max (its largest "
            "absolute curvature); pass a lmpcil.road.Track"
        )
    kappa = abs(check_number(road.kappa_max, "track.kappa_max"))
    name = road.name
    vx, mu = float(vehicle.vx), float(vehicle.mu)
    radius = math.inf if kappa == 0 else 1.0 / kappa
    # (a) the Frenet frame: 1 - kappa d > 0 for every |d| <= w/2
    ratio = kappa * w / 2.0
    if not ratio < 1.0:
        raise InvalidInputError(
            f"track {name!r} is too tight for a {w:g} m lane: its tightest curve has radius "
            f"{radius:.4g} m (max |kappa| = {kappa:.4g} 1/m), at most half the lane width "
            f"({w / 2:g} m), so the Frenet frame is singular inside the lane "
            f"(max|kappa| * w/2 = {ratio:.3g} must be < 1 for 1 - kappa d > 0)"
        )
    # (b) the tyres: steady lateral acceleration on the centreline
    ay = vx**2 * kappa
    ay_limit = margin * mu * GRAVITY
    if ay > ay_limit:
        raise InvalidInputError(
            f"track {name!r} is too curvy for the car's speed: its tightest curve (radius "
            f"{radius:.4g} m) needs a lateral acceleration vx^2 * max|kappa| = {vx:.4g}^2 * "
            f"{kappa:.4g} = {ay:.3g} m/s^2 at vx = {vx:.4g} m/s, more than the "
            f"{margin:g} * mu * g = {ay_limit:.3g} m/s^2 the tyres give (mu = {mu:g}, margin "
            f"{margin:g}); at this speed a radius of at least {vx**2 / ay_limit:.4g} m is "
            f"needed (or a speed of at most {math.sqrt(ay_limit / kappa):.3g} m/s)"
        )
    # (c) the steering: steady-state wheel angle for the tightest curve
    wheelbase = float(vehicle.lf + vehicle.lr)
    steer = abs((wheelbase + vehicle.understeer_gradient * vx**2) * kappa)
    steer_limit = float(vehicle.delta_max)
    if steer > steer_limit:
        raise InvalidInputError(
            f"track {name!r} is too tight for the car's steering: its tightest curve (radius "
            f"{radius:.4g} m) needs a steady-state wheel angle (L + K vx^2) * max|kappa| = "
            f"{steer:.3g} rad at vx = {vx:.4g} m/s (wheelbase L = {wheelbase:.4g} m, "
            f"understeer gradient K = {vehicle.understeer_gradient:.3g} rad s^2/m), more than "
            f"the steering limit delta_max = {steer_limit:g} rad"
        )
    return TrackFeasibility(kappa, ratio, ay, ay_limit, steer, steer_limit)


__all__ = [
    "CAR_WIDTH",
    "FRICTION_MARGIN",
    "GRAVITY",
    "TrackFeasibility",
    "check_car_width",
    "check_lane_width",
    "check_track_feasible",
]
