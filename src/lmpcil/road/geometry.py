"""The pieces a road is made of: :class:`Segment` (straight, clothoid or arc, linear curvature)
and :class:`Curve` (a summary of one curve of a road).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidInputError

if TYPE_CHECKING:  # pragma: no cover
    pass


SEGMENT_KINDS: tuple[str, ...] = ("straight", "clothoid", "arc")


_KIND_TOL = 1e-12


# --------------------------------------------------------------------------------------------
# Segment
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """One piece of a track with a linear curvature profile.

    Parameters
    ----------
    kind : {"straight", "clothoid", "arc"}
        Segment type.
    length : float
        Arc length of the segment (m), finite and > 0.
    kappa_start, kappa_end : float
        Curvature (1/m, > 0 is a left turn) at the start and end of the segment. Straights must
        have both equal to 0, arcs must have them equal; a clothoid varies linearly between them.

    Raises
    ------
    InvalidInputError
        If any of the rules above is violated.
    """

    kind: str
    length: float
    kappa_start: float = 0.0
    kappa_end: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in SEGMENT_KINDS:
            raise InvalidInputError(
                f"segment kind must be one of {SEGMENT_KINDS}, got {self.kind!r}"
            )
        for field in ("length", "kappa_start", "kappa_end"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise InvalidInputError(
                    f"segment {field} must be a real number, got {type(value).__name__}"
                )
            if not math.isfinite(float(value)):
                raise InvalidInputError(f"segment {field} must be finite, got {value}")
            object.__setattr__(self, field, float(value))
        if self.length <= 0.0:
            raise InvalidInputError(f"segment length must be > 0, got {self.length}")
        if self.kind == "straight" and (
            abs(self.kappa_start) > _KIND_TOL or abs(self.kappa_end) > _KIND_TOL
        ):
            raise InvalidInputError(
                "a straight segment must have kappa_start = kappa_end = 0, got "
                f"{self.kappa_start}, {self.kappa_end}"
            )
        if self.kind == "arc" and abs(self.kappa_start - self.kappa_end) > _KIND_TOL:
            raise InvalidInputError(
                "an arc segment must have kappa_start == kappa_end, got "
                f"{self.kappa_start}, {self.kappa_end}"
            )

    @property
    def heading_change(self) -> float:
        """Integral of the curvature over the segment (rad)."""
        return 0.5 * (self.kappa_start + self.kappa_end) * self.length

    @property
    def slope(self) -> float:
        """Curvature rate d kappa / d s over the segment (1/m^2)."""
        return (self.kappa_end - self.kappa_start) / self.length

    def to_dict(self) -> dict[str, Any]:
        """Return the JSON representation of the segment."""
        return {
            "kind": self.kind,
            "length": self.length,
            "kappa_start": self.kappa_start,
            "kappa_end": self.kappa_end,
        }


@dataclass(frozen=True)
class Curve:
    """Summary of one curve (a maximal run of non-straight segments) of a track.

    Attributes
    ----------
    number : int
        1-based curve number in driving order.
    s_start, s_end : float
        Arc length at which the curve begins and ends (m); ``s_start`` is negative when the
        curve wraps over the start line.
    kappa_peak : float
        Signed curvature of largest magnitude in the curve (1/m).
    arc_length : float
        Length of the constant-curvature (arc) part (m).
    heading_change : float
        Integral of the curvature over the curve (rad).
    """

    number: int
    s_start: float
    s_end: float
    kappa_peak: float
    arc_length: float
    heading_change: float

    @property
    def direction(self) -> str:
        """``"left"`` or ``"right"``."""
        return "left" if self.kappa_peak > 0 else "right"

    @property
    def radius(self) -> float:
        """Minimum radius of the curve, ``1 / |kappa_peak|`` (m)."""
        return 1.0 / abs(self.kappa_peak)

    @property
    def length(self) -> float:
        """Total curve length including the clothoid transitions (m)."""
        return self.s_end - self.s_start


__all__ = [
    "Curve",
    "SEGMENT_KINDS",
    "Segment",
]
