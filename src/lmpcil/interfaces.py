"""The declared interface between a road and what drives on it: :class:`Road`.

The road (:mod:`lmpcil.road`) and the vehicles (:mod:`lmpcil.vehicle`) sit side by side in
layer 2 and never import each other; the problems, the human driver model and learning sit
above both. What all of them read from a road is declared once, here, below them: the
:class:`Road` Protocol, which :class:`lmpcil.road.Track` satisfies structurally.

A road of the user's own may give less, down to a :class:`CurvatureProfile` (``kappa(s)`` and
``dkappa/ds``, all the MPC model needs). :func:`as_road` turns it, once, where it enters (a
model's, a plant's or a driver's constructor, a problem's builder), into a full :class:`Road`
(:class:`ProfileRoad`) whose missing members take explicit defaults: a closed lap named
``"road"``, no ``kappa_max``, no lane width, no fast tables; a member with no sensible default
(the length, the centerline, the Frenet projection) raises :class:`MissingRoadMemberError`
naming it when it is read. The code inside reads attributes and never probes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np
import torch

from .errors import InvalidInputError
from .mpc.ops import PiecewiseLinear

#: ``(kappa(s), dkappa/ds)`` of a float64 NumPy array (a road's NumPy fast path).
NumpyCurvature = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class CurvatureProfile(Protocol):
    """The least a road gives: ``kappa(s)`` and ``dkappa/ds`` (torch, batched); enough for
    the MPC model and the plants' Frenet dynamics (:func:`as_road` completes it)."""

    def curvature(self, s: torch.Tensor) -> torch.Tensor: ...

    def curvature_derivative(self, s: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class Road(Protocol):
    """What the vehicles, problems, the human driver model and learning read from a road.

    :class:`lmpcil.road.Track` has every member (``isinstance(track, Road)`` holds); a
    :class:`CurvatureProfile` is completed by :func:`as_road`. Conventions (``s``, ``d``,
    ``th``, ``kappa > 0`` left, float64) are those of :mod:`lmpcil.road.track`.
    """

    @property
    def name(self) -> str:
        """Human-readable name (messages)."""
        ...

    @property
    def length(self) -> float:
        """Lap length, or the length of an open road (m)."""
        ...

    @property
    def closed(self) -> bool:
        """True for a lap driven periodically (``s`` wraps), False for an open road."""
        ...

    @property
    def kappa_max(self) -> float | None:
        """Largest absolute curvature (1/m), or None when the road cannot say."""
        ...

    @property
    def curvature_table(self) -> PiecewiseLinear | None:
        """The curvature as the layer's lookup table (compiled kernels, CasADi), or None."""
        ...

    @property
    def curvature_and_slope_numpy(self) -> NumpyCurvature | None:
        """``(kappa, dkappa/ds)`` of a NumPy array (the no-autograd fast paths), or None."""
        ...

    @property
    def has_lane_width(self) -> bool:
        """Whether the road carries its own lane width."""
        ...

    @property
    def lane_width_table(self) -> PiecewiseLinear | None:
        """The road's own lane width as a lookup table, or None."""
        ...

    @property
    def lane_width_range(self) -> tuple[float, float] | None:
        """``(narrowest, widest)`` of the road's own lane width (m), or None."""
        ...

    @property
    def lane_width_varies(self) -> bool:
        """Whether the road's own lane width changes along it."""
        ...

    def curvature(self, s: Any) -> torch.Tensor:
        """``kappa(s)`` (1/m), checked, differentiable."""
        ...

    def curvature_derivative(self, s: Any) -> torch.Tensor:
        """``dkappa/ds`` (1/m^2), checked."""
        ...

    def curvature_unchecked(self, s: torch.Tensor) -> torch.Tensor:
        """``kappa(s)`` of a float64 tensor validated upstream (models' inner loops)."""
        ...

    def curvature_and_slope_unchecked(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(kappa, dkappa/ds)`` of a float64 tensor validated upstream."""
        ...

    def lookahead(self, s: Any, distances: Any = None) -> torch.Tensor:
        """Curvature at ``s + distances`` (the preview/context features)."""
        ...

    def lane_width(self, s: Any) -> torch.Tensor:
        """The road's own lane width ``w(s)`` (m)."""
        ...

    def centerline(self, s: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Centerline pose ``(x, y, psi)`` at arc length ``s``."""
        ...

    def to_cartesian(
        self, s: Any, d: Any, th: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Frenet ``(s, d, th)`` to the global ``(x, y, psi)``."""
        ...

    def to_frenet(
        self, x: Any, y: Any, psi: Any = None, s_guess: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Global ``(x, y, psi)`` to Frenet ``(s, d, th)`` (``th`` None without ``psi``)."""
        ...

    def track_frenet(
        self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, s_guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`to_frenet` of NumPy arrays ``(B,)`` near ``s_guess``, without autograd (the
        simulators' tracking projection)."""
        ...


class MissingRoadMemberError(InvalidInputError, AttributeError):
    """A road given as a bare profile lacks a member that is read (also an
    ``AttributeError``, so ``hasattr`` reads it as absent)."""


#: The members :class:`ProfileRoad` takes from its profile when the profile has them, with
#: the default when it does not (a method default is defined on :class:`ProfileRoad`).
_DEFAULTS: dict[str, Any] = {
    "name": "road",
    "closed": True,
    "kappa_max": None,
    "curvature_table": None,
    "curvature_and_slope_numpy": None,
    "lane_width_table": None,
    "lane_width_range": None,
    "lane_width_varies": False,
}
_FORWARDED = (
    "length",
    "curvature_unchecked",
    "curvature_and_slope_unchecked",
    "lookahead",
    "lane_width",
    "centerline",
    "to_cartesian",
    "to_frenet",
    "track_frenet",
)


class ProfileRoad:
    """A full :class:`Road` around a road of the user's own that gives less (at least
    ``curvature``; see :func:`as_road`).

    Each member of :class:`Road` the profile has is the profile's; the others are explicit
    defaults: ``name`` ``"road"``, ``closed`` True, ``kappa_max`` None, no curvature table
    and no NumPy curvature (the torch paths run), no lane width of its own;
    ``curvature_unchecked`` is ``curvature``, ``curvature_and_slope_unchecked`` is
    ``(curvature, curvature_derivative)``, ``track_frenet`` is :meth:`to_frenet` on tensors.
    ``curvature``, ``curvature_derivative``, ``length``, ``lookahead``, ``lane_width``,
    ``centerline``, ``to_cartesian`` and ``to_frenet`` have no default: reading one the
    profile lacks raises :class:`MissingRoadMemberError`.

    Parameters
    ----------
    profile : object
        The user's road: a :class:`CurvatureProfile` (``curvature(s)``,
        ``curvature_derivative(s)``), with any other members of :class:`Road` it has.
    """

    def __init__(self, profile: Any) -> None:
        self.profile = profile
        given = {k: getattr(profile, k) for k in (*_DEFAULTS, *_FORWARDED) if hasattr(profile, k)}
        for key, default in _DEFAULTS.items():
            setattr(self, key, given.get(key, default))
        self.has_lane_width = self.lane_width_table is not None
        self._curvature = getattr(profile, "curvature", None)
        self._derivative = getattr(profile, "curvature_derivative", None)
        for key in _FORWARDED:
            if key in given:
                setattr(self, key, given[key])

    def _missing(self, member: str) -> MissingRoadMemberError:
        return MissingRoadMemberError(
            f"the road {type(self.profile).__name__} has no {member}; give a road that has "
            f"one (e.g. a lmpcil.road.Track), or leave out what reads it"
        )

    def __getattr__(self, member: str) -> Any:  # only reached for a member not set
        if member == "length":
            raise self._missing("length")
        raise AttributeError(member)

    def curvature(self, s: Any) -> torch.Tensor:
        """The profile's ``curvature``."""
        if self._curvature is None:
            raise self._missing("curvature")
        return self._curvature(s)

    def curvature_derivative(self, s: Any) -> torch.Tensor:
        """The profile's ``curvature_derivative``."""
        if self._derivative is None:
            raise self._missing("curvature_derivative")
        return self._derivative(s)

    def curvature_unchecked(self, s: torch.Tensor) -> torch.Tensor:
        """The profile's ``curvature`` (a profile has no unchecked one)."""
        return self.curvature(s)

    def curvature_and_slope_unchecked(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(curvature(s), curvature_derivative(s))`` of the profile."""
        return self.curvature(s), self.curvature_derivative(s)

    def track_frenet(
        self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, s_guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The profile's ``to_frenet`` on tensors of ``x, y, psi`` and ``s_guess``, back as
        float64 NumPy arrays."""
        s, d, th = self.to_frenet(
            torch.as_tensor(x),
            torch.as_tensor(y),
            torch.as_tensor(psi),
            s_guess=torch.as_tensor(s_guess),
        )
        if th is None:
            raise self._missing("the heading of to_frenet")
        return (
            s.detach().numpy().astype(np.float64),
            d.detach().numpy().astype(np.float64),
            th.detach().numpy().astype(np.float64),
        )

    def lookahead(self, s: Any, distances: Any = None) -> torch.Tensor:
        """Not given by the profile: raises :class:`MissingRoadMemberError`."""
        raise self._missing("lookahead")

    def lane_width(self, s: Any) -> torch.Tensor:
        """Not given by the profile: raises :class:`MissingRoadMemberError`."""
        raise self._missing("lane_width")

    def centerline(self, s: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Not given by the profile: raises :class:`MissingRoadMemberError`."""
        raise self._missing("centerline")

    def to_cartesian(
        self, s: Any, d: Any, th: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Not given by the profile: raises :class:`MissingRoadMemberError`."""
        raise self._missing("to_cartesian")

    def to_frenet(
        self, x: Any, y: Any, psi: Any = None, s_guess: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Not given by the profile: raises :class:`MissingRoadMemberError`."""
        raise self._missing("to_frenet")

    def __repr__(self) -> str:
        return f"ProfileRoad({self.profile!r})"


def as_road(road: Any) -> Road:
    """``road`` as a full :class:`Road`: itself when it is one (a :class:`lmpcil.road.Track`,
    unchanged, so every fast path it has is the one taken), else a :class:`ProfileRoad`
    around it (explicit defaults for what it lacks; reading a member it lacks that has no
    default raises :class:`MissingRoadMemberError`). ``isinstance(as_road(p), Road)`` holds
    only when the profile gives what :class:`Road` requires (e.g. ``length``); a road that
    gives not even ``curvature(s)`` is refused here, not at its first use."""
    if isinstance(road, (ProfileRoad, Road)):
        return cast(Road, road)
    try:
        curvature = road.curvature
    except AttributeError:
        curvature = None
    if not callable(curvature):
        raise InvalidInputError(
            "a road must give at least curvature(s) (a lmpcil.road.Track, or an object with "
            f"curvature and curvature_derivative: a CurvatureProfile), got {type(road).__name__}"
        )
    return cast(Road, ProfileRoad(road))


__all__ = [
    "CurvatureProfile",
    "MissingRoadMemberError",
    "NumpyCurvature",
    "ProfileRoad",
    "Road",
    "as_road",
]
