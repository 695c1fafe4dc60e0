"""Closed laps and open roads described by a piecewise-linear curvature profile.

A :class:`Track` is a sequence of :class:`~lmpcil.road.geometry.Segment` objects (straights,
clothoids and circular arcs) whose curvature ``kappa(s)`` is continuous and piecewise linear
in the arc length ``s``. Everything else (heading, centerline, Frenet <-> Cartesian maps)
is derived from that profile.

Conventions (shared by the whole package)
-----------------------------------------
* Global frame: ``x`` east, ``y`` north, heading ``psi`` counter-clockwise from the ``x`` axis.
* Frenet frame: ``s`` is the arc length along the centerline (m), ``d`` the lateral offset
  (m, ``d > 0`` is LEFT of the centerline), ``th = psi - psi_road(s)`` the heading error
  (rad, positive counter-clockwise).
* ``kappa > 0`` is a LEFT turn (1/m).
* All tensors are ``torch.float64``. On a closed lap (the default) every query is periodic
  (``s mod length``, negative ``s`` allowed). On an open road (``closed=False``) nothing
  wraps: ``s`` runs from 0 at the start to ``length`` at the end, and beyond either end the
  road continues as the circular arc (or straight) of its end curvature, so a prediction
  horizon that looks past the end still sees a smooth road.

The file format (``.json``) is read and checked by :mod:`lmpcil.road.schema`; the paper's
lap and other layouts are built in :mod:`lmpcil.road.layouts`.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..mpc.validate import DTYPE, as_tensor, check_finite
from ..mpc.ops import PiecewiseLinear
from .centerline import DEFAULT_KNOT_SPACING_M, DEFAULT_SMOOTHING
from .schema import MAX_SEGMENTS, check_closure, read_track_file, track_to_dict

if TYPE_CHECKING:  # pragma: no cover
    pass
from .geometry import Curve, Segment

#: Default look-ahead distances (m) of :meth:`Track.lookahead`: 0, 5, ..., 30.
DEFAULT_LOOKAHEAD: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


_CONTINUITY_TOL = 1e-9


_TABLE_STEP = 0.25  # m, spacing of the centerline table


_SEARCH_WINDOW = 20.0  # m, local search half-width of to_frenet when s_guess is given


_SEARCH_STRIDE = 4  # to_frenet searches every 4th table point (~1 m), then refines


_NEWTON_ITERS = 2


_STRAIGHT_KAPPA = 1e-12  # 1/m: an open road's end this straight continues as a straight line


_CHUNK = 2048  # points per block in the global projection search


_MAX_LANE_WIDTH = 100.0  # m, the widest lane a track may carry


# 6-point Gauss-Legendre rule on [-1, 1] (exact for polynomials of degree <= 11).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


# --------------------------------------------------------------------------------------------
# Track
# --------------------------------------------------------------------------------------------
class Track:
    """A lap or an open road described by a continuous, piecewise-linear curvature ``kappa(s)``.

    Parameters
    ----------
    segments : sequence of Segment
        The pieces of the road in driving order (at least one).
    name : str, optional
        Human-readable name.
    x0, y0, psi0 : float, optional
        Start pose of the centerline at ``s = 0`` (m, m, rad). Default 0.
    closed : bool, optional
        True (default): a closed lap, driven periodically (every query wraps ``s mod
        length``). False: an open road from ``s = 0`` to ``s = length`` that never wraps;
        beyond its ends it continues as the arc of its end curvature (curvature held,
        ``d kappa / d s = 0``), which is what a prediction horizon sees near the end.
    lane_width : float or (stations, widths), optional
        The road's own lane width [m], when it has one (a CommonRoad road,
        :meth:`from_commonroad`, has it from its lane bounds): a number for a constant width,
        or two sequences, the stations ``s`` (m, increasing) and the width at each, linear in
        between and held beyond the ends. On a closed lap the stations run from 0 to the
        length and the width at both ends is the same. None (default): the road has no width
        of its own, and the lane is a setting of whatever drives it
        (:class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`'s ``lane_width``).

    Raises
    ------
    InvalidInputError
        If ``segments`` is empty or not made of :class:`Segment`, if the start pose is not
        finite, if ``closed`` is not a bool, or if the curvature jumps by more than 1e-9 1/m
        between consecutive segments (the last -> first wrap-around included on a closed lap);
        if ``lane_width`` is not a positive number or a valid width profile.

    Notes
    -----
    Knot tensors and a centerline table (every <= 0.25 m, integrated with a 6-point
    Gauss-Legendre rule per table interval) are precomputed once, so all queries are vectorized
    torch operations. Curvature, heading and centerline are differentiable w.r.t. ``s``.
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        name: str = "track",
        x0: float = 0.0,
        y0: float = 0.0,
        psi0: float = 0.0,
        closed: bool = True,
        lane_width: Any = None,
    ) -> None:
        if not isinstance(closed, (bool, np.bool_)):
            raise InvalidInputError(
                f"closed must be True (a lap) or False (an open road), got {closed!r}"
            )
        self.closed = bool(closed)
        segs = tuple(segments)
        if len(segs) == 0:
            raise InvalidInputError("a track needs at least one segment")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Segment):
                raise InvalidInputError(
                    f"segments[{i}] must be a Segment, got {type(seg).__name__}"
                )
        for name_, v in (("x0", x0), ("y0", y0), ("psi0", psi0)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
                raise InvalidInputError(f"{name_} must be a real number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise InvalidInputError(f"{name_} must be finite, got {v}")
        n = len(segs)
        for i in range(n if self.closed else n - 1):
            a, b = segs[i], segs[(i + 1) % n]
            jump = abs(a.kappa_end - b.kappa_start)
            if jump > _CONTINUITY_TOL:
                where = "last -> first (lap wrap-around)" if i == n - 1 else f"{i} -> {i + 1}"
                raise InvalidInputError(
                    f"curvature is discontinuous between segments {where}: "
                    f"{a.kappa_end} -> {b.kappa_start} (jump {jump:.3g} 1/m > "
                    f"{_CONTINUITY_TOL:g}); insert a clothoid transition"
                )
        self._segments = segs
        self.name = str(name)
        self.x0 = float(x0)
        self.y0 = float(y0)
        self.psi0 = float(psi0)

        lengths = np.array([s.length for s in segs], dtype=np.float64)
        k0 = np.array([s.kappa_start for s in segs], dtype=np.float64)
        slope = np.array([s.slope for s in segs], dtype=np.float64)
        s0 = np.concatenate([[0.0], np.cumsum(lengths)])
        dpsi = np.array([s.heading_change for s in segs], dtype=np.float64)
        psi_knot = self.psi0 + np.concatenate([[0.0], np.cumsum(dpsi)])
        self._length = float(s0[-1])
        self._heading_total = float(math.fsum(dpsi))
        self._kappa_max = float(max(max(abs(s.kappa_start), abs(s.kappa_end)) for s in segs))
        self._np = {"s0": s0, "k0": k0, "slope": slope, "psi": psi_knot}
        self._build_table()
        self._build_lookup()
        self._cache: dict[torch.device, dict[str, torch.Tensor]] = {}
        self._np_cache: dict[str, np.ndarray] = {}
        self._set_lane_width(lane_width)
        #: How the road was fitted, when it was (a :class:`~lmpcil.road.centerline.RoadFit`
        #: for :meth:`from_polyline` and :meth:`from_commonroad`), else None.
        self.source: Any = None

    # ---- construction helpers --------------------------------------------------------------
    def _build_table(self) -> None:
        """Integrate the centerline on a fine grid that contains every segment knot."""
        s0, k0, slope, psi = (self._np[k] for k in ("s0", "k0", "slope", "psi"))
        ts, tseg = [], []
        for i, seg in enumerate(self._segments):
            m = max(1, math.ceil(seg.length / _TABLE_STEP - 1e-9))
            ts.append(s0[i] + seg.length * np.arange(m) / m)
            tseg.append(np.full(m, i, dtype=np.int64))
        t = np.concatenate([*ts, [self._length]])
        seg_of = np.concatenate(tseg)  # segment of each table interval
        a, b = t[:-1], t[1:]
        h = b - a
        nodes = a[:, None] + 0.5 * h[:, None] * (1.0 + _GL_X[None, :])
        u = nodes - s0[seg_of][:, None]
        ph = psi[seg_of][:, None] + k0[seg_of][:, None] * u + 0.5 * slope[seg_of][:, None] * u**2
        dx = 0.5 * h * (np.cos(ph) @ _GL_W)
        dy = 0.5 * h * (np.sin(ph) @ _GL_W)
        x = self.x0 + np.concatenate([[0.0], np.cumsum(dx)])
        y = self.y0 + np.concatenate([[0.0], np.cumsum(dy)])
        ua = a - s0[seg_of]
        c0 = psi[seg_of] + k0[seg_of] * ua + 0.5 * slope[seg_of] * ua**2
        c1 = k0[seg_of] + slope[seg_of] * ua
        c2 = 0.5 * slope[seg_of]
        self._np.update(
            {"ts": t, "tseg": seg_of, "tx": x, "ty": y, "tc0": c0, "tc1": c1, "tc2": c2}
        )

    def _build_lookup(self) -> None:
        """Per-piece tables of the segment search: the curvature (:attr:`curvature_table`,
        ``k0 + slope u``) and the heading ``psi + u (k0 + slope u / 2)``, ``u = s - base``, on
        the piece found by searching the
        boundaries ``inner``. A closed lap searches ``s mod L`` among its inner knots. An
        open road searches ``s`` among all its knots, so that two extra pieces, before the
        start and after the end, hold the end curvatures (slope 0)."""
        s0, k0, slope, psi = (self._np[k] for k in ("s0", "k0", "slope", "psi"))
        if self.closed:
            inner, base, pk0, psl, ppsi = s0[1:-1], s0[:-1], k0, slope, psi[:-1]
        else:
            segs = self._segments
            k_first, k_last = segs[0].kappa_start, segs[-1].kappa_end
            inner = s0
            base = np.concatenate([[0.0], s0[:-1], [self._length]])
            pk0 = np.concatenate([[k_first], k0, [k_last]])
            psl = np.concatenate([[0.0], slope, [0.0]])
            ppsi = np.concatenate([[psi[0]], psi[:-1], [psi[-1]]])
        self._np.update(
            {
                "l_inner": np.ascontiguousarray(inner, dtype=np.float64),
                "l_base": base,
                "l_k0": pk0,
                "l_slope": psl,
                "l_psi": ppsi,
            }
        )
        # the curvature as the layer's generic lookup table (the MPC model's mx namespace,
        # the NumPy fast paths and CasADi all evaluate this one table)
        self.curvature_table = PiecewiseLinear(
            inner, base, pk0, psl, period=self._length if self.closed else None
        )

    def _set_lane_width(self, spec: Any) -> None:
        """Check the road's own lane width and build its table (:attr:`lane_width_table`)."""
        self.lane_width_table: PiecewiseLinear | None = None
        self._width_points: tuple[np.ndarray, np.ndarray] | None = None
        if spec is None:
            return
        if isinstance(spec, (bool, np.bool_)):
            raise InvalidInputError(
                f"lane_width must be a number or (stations, widths), got {spec}"
            )
        if isinstance(spec, numbers.Real) or (isinstance(spec, np.ndarray) and spec.ndim == 0):
            s_pts = np.array([0.0])
            w_pts = np.array([float(spec)])
        else:
            pair = (
                "lane_width must be a number [m] or a pair (stations, widths) of two "
                "equal-length 1-D sequences"
            )
            try:
                s_raw, w_raw = spec
                s_pts = np.asarray(s_raw, dtype=np.float64)
                w_pts = np.asarray(w_raw, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise InvalidInputError(f"{pair}, got {type(spec).__name__}") from exc
            if s_pts.ndim != 1 or w_pts.ndim != 1:
                raise InvalidInputError(
                    f"{pair}, got {s_pts.ndim}-D and {w_pts.ndim}-D parts (a list of two "
                    "numbers is not a profile: give ([s0, s1], [w0, w1]))"
                )
            if s_pts.shape != w_pts.shape or s_pts.size == 0:
                raise InvalidInputError(
                    f"lane_width: {s_pts.size} stations and {w_pts.size} widths; give one width "
                    "per station (at least one)"
                )
        if not (np.isfinite(s_pts).all() and np.isfinite(w_pts).all()):
            raise InvalidInputError("lane_width: the stations and widths must be finite")
        if not (w_pts > 0).all() or (w_pts > _MAX_LANE_WIDTH).any():
            raise InvalidInputError(
                f"lane_width: every width must be in (0, {_MAX_LANE_WIDTH:g}] m, got "
                f"{w_pts.min():g} .. {w_pts.max():g} m"
            )
        if s_pts.size > 1 and not (np.diff(s_pts) > 0).all():
            raise InvalidInputError("lane_width: the stations must be strictly increasing")
        length = self._length
        if s_pts.size > 1 and self.closed:
            tol = 1e-6 * max(1.0, length)
            if abs(s_pts[0]) > tol or abs(s_pts[-1] - length) > tol:
                raise InvalidInputError(
                    f"lane_width on a closed lap: the stations must run from 0 to the lap length "
                    f"{length:.6g} m, got {s_pts[0]:.6g} .. {s_pts[-1]:.6g} m"
                )
            if abs(w_pts[0] - w_pts[-1]) > 1e-9:
                raise InvalidInputError(
                    f"lane_width on a closed lap: the width at the end ({w_pts[-1]:g} m) must "
                    f"equal the width at the start ({w_pts[0]:g} m)"
                )
            s_pts = s_pts.copy()
            s_pts[0], s_pts[-1] = 0.0, length
        self._width_points = (s_pts, w_pts)
        if s_pts.size == 1:
            self.lane_width_table = PiecewiseLinear([], [0.0], w_pts, [0.0])
            return
        slope = np.diff(w_pts) / np.diff(s_pts)
        if self.closed:  # pieces [s_i, s_i+1), periodic
            self.lane_width_table = PiecewiseLinear(
                s_pts[1:-1], s_pts[:-1], w_pts[:-1], slope, period=length
            )
        else:  # held beyond both ends
            self.lane_width_table = PiecewiseLinear(
                s_pts,
                np.concatenate([[s_pts[0]], s_pts[:-1], [s_pts[-1]]]),
                np.concatenate([[w_pts[0]], w_pts[:-1], [w_pts[-1]]]),
                np.concatenate([[0.0], slope, [0.0]]),
            )

    @property
    def has_lane_width(self) -> bool:
        """Whether the road carries its own lane width (:meth:`lane_width`)."""
        return self.lane_width_table is not None

    @property
    def lane_width_points(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The road's own lane width as ``(stations, widths)`` (copies), or None."""
        if self._width_points is None:
            return None
        return self._width_points[0].copy(), self._width_points[1].copy()

    @property
    def lane_width_range(self) -> tuple[float, float] | None:
        """``(narrowest, widest)`` of the road's own lane width [m], or None."""
        if self._width_points is None:
            return None
        w = self._width_points[1]
        return float(w.min()), float(w.max())

    @property
    def lane_width_varies(self) -> bool:
        """Whether the road's own lane width changes along it (by more than 1e-9 m)."""
        rng = self.lane_width_range
        return rng is not None and rng[1] - rng[0] > 1e-9

    def lane_width(self, s: Any) -> torch.Tensor:
        """The road's own lane width ``w(s)`` [m] (same shape as ``s``; float64).

        Raises
        ------
        InvalidInputError
            If the road has no lane width of its own (``Track(..., lane_width=...)``), or on
            NaN/inf in ``s``.
        """
        if self.lane_width_table is None:
            raise InvalidInputError(
                f"track {self.name!r} has no lane width of its own; give a lane width to what "
                "drives it (e.g. LaneKeepingConfig(lane_width=3.5)), or build the track with "
                "Track(..., lane_width=...)"
            )
        return self.lane_width_table.torch(self._input(s, "s"))[0]

    def _tensors(self, device: torch.device) -> dict[str, torch.Tensor]:
        """Knot and table tensors on ``device`` (built once per device)."""
        cached = self._cache.get(device)
        if cached is None:
            cached = {
                k: torch.as_tensor(v, device=device)
                if v.dtype == np.int64
                else torch.as_tensor(v, dtype=DTYPE, device=device)
                for k, v in self._np.items()
            }
            # coarse copy of the table (~1 m) for the projection search
            for k in ("x", "y", "s"):
                cached["c" + k] = cached["t" + k][:-1:_SEARCH_STRIDE].contiguous()
            cached["gl_x"] = torch.as_tensor(_GL_X, dtype=DTYPE, device=device)
            cached["gl_w"] = torch.as_tensor(_GL_W, dtype=DTYPE, device=device)
            self._cache[device] = cached
        return cached

    @staticmethod
    def _input(s: Any, name: str) -> torch.Tensor:
        t = as_tensor(s, name)
        # fast path: a finite sum implies finite entries; otherwise run the full check
        if t.numel() == 0 or not math.isfinite(float(t.detach().sum())):
            check_finite(t, name)
        return t

    def _locate(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """Return ``s mod L`` (``s`` itself on an open road), the piece index of each entry
        in the ``l_*`` tables and the tensor dict."""
        T = self._tensors(s.device)
        sm = torch.remainder(s, self._length) if self.closed else s
        idx = torch.searchsorted(T["l_inner"], sm.detach().contiguous(), right=True)
        return sm, idx, T

    def _laps(self, s: torch.Tensor) -> torch.Tensor | float:
        """Whole laps in ``s`` (0 on an open road), for the unwrapped heading."""
        if not self.closed:
            return 0.0
        return torch.floor(s.detach() / self._length)

    # ---- basic properties ------------------------------------------------------------------
    @property
    def segments(self) -> tuple[Segment, ...]:
        """The segments of the lap (immutable)."""
        return self._segments

    @property
    def length(self) -> float:
        """Lap length, or the length of an open road from start to end (m)."""
        return self._length

    @property
    def heading_change(self) -> float:
        """Total heading change over one lap (or the whole open road), ``integral kappa ds``
        (rad)."""
        return self._heading_total

    @property
    def kappa_max(self) -> float:
        """Maximum absolute curvature over the lap or road (1/m)."""
        return self._kappa_max

    @property
    def knots(self) -> np.ndarray:
        """Arc length of the segment boundaries, shape ``(n_segments + 1,)`` (m)."""
        return self._np["s0"].copy()

    def __repr__(self) -> str:
        kind = "" if self.closed else ", open road"
        return (
            f"Track(name={self.name!r}, length={self._length:.3f} m, "
            f"segments={len(self._segments)}, curves={len(self.curves())}{kind})"
        )

    # ---- curvature -------------------------------------------------------------------------
    def curvature(self, s: Any) -> torch.Tensor:
        """Centerline curvature ``kappa(s)`` (1/m, > 0 left).

        Parameters
        ----------
        s : tensor, array or float
            Arc length (m), any shape; periodic over a closed lap, held at the end
            curvatures beyond the ends of an open road.

        Returns
        -------
        torch.Tensor
            float64 tensor of the same shape, differentiable w.r.t. ``s``.

        Raises
        ------
        InvalidInputError
            If ``s`` contains NaN/inf or cannot be converted.
        """
        return self.curvature_table.torch(self._input(s, "s"))[0]

    def curvature_unchecked(self, s: torch.Tensor) -> torch.Tensor:
        """:meth:`curvature` of a float64 tensor without the finiteness check.

        Safe under :mod:`torch.func` transforms (``vmap``, ``jacfwd``), which cannot run the
        check's data-dependent branch: :attr:`curvature_table` evaluated in torch.
        """
        return self.curvature_table.torch(s)[0]

    def curvature_and_slope_unchecked(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(kappa(s), dkappa/ds)`` of a float64 tensor with one segment search, unchecked
        (the models' inner loops call it with states validated upstream)."""
        return self.curvature_table.torch(s)

    def curvature_and_slope_numpy(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(kappa(s), dkappa/ds)`` of a float64 NumPy array, unchecked: the same table and
        segment search as :meth:`curvature_and_slope_unchecked`, for the no-autograd fast
        paths of the models and the plant (NumPy's per-call cost on tiny arrays is a fraction
        of torch's)."""
        return self.curvature_table.numpy(s)

    def curvature_derivative(self, s: Any) -> torch.Tensor:
        """Curvature rate ``d kappa / d s`` (1/m^2), piecewise constant, same shape as ``s``.

        At a knot the value of the segment that starts there is returned.
        """
        return self.curvature_table.torch(self._input(s, "s"))[1]

    def lookahead(self, s: Any, distances: Any = None) -> torch.Tensor:
        """Curvature at ``s + distances`` (the preview/context features).

        Parameters
        ----------
        s : tensor, array or float
            Arc length (m), any shape.
        distances : sequence of float or 1-D tensor, optional
            Look-ahead distances (m); default ``0, 5, ..., 30`` (7 values).

        Returns
        -------
        torch.Tensor
            Shape ``s.shape + (len(distances),)``; ``out[..., k] == curvature(s + distances[k])``.
        """
        s = self._input(s, "s")
        if distances is None:
            distances = DEFAULT_LOOKAHEAD
        dist = self._input(distances, "distances").to(s.device)
        if dist.ndim != 1:
            raise InvalidInputError(f"distances must be 1-D, got shape {tuple(dist.shape)}")
        return self.curvature(s.unsqueeze(-1) + dist)

    def max_lateral_acceleration(self, vx: Any) -> Any:
        """Peak lateral acceleration ``vx^2 * max|kappa|`` of the centerline at speed ``vx``.

        Parameters
        ----------
        vx : float, array or tensor
            Longitudinal speed (m/s).

        Returns
        -------
        float, ndarray or tensor
            Acceleration (m/s^2): a float for a Python number, a float64 tensor for a tensor.
        """
        if isinstance(vx, torch.Tensor):
            return check_finite(as_tensor(vx, "vx"), "vx") ** 2 * self._kappa_max
        elif not np.all(np.isfinite(np.asarray(vx, dtype=np.float64))):
            raise InvalidInputError("vx contains a non-finite value (NaN or inf)")
        if isinstance(vx, (int, float)):
            return float(vx) ** 2 * self._kappa_max
        return vx**2 * self._kappa_max

    # ---- centerline ------------------------------------------------------------------------
    def heading(self, s: Any) -> torch.Tensor:
        """Road heading ``psi_road(s)`` (rad), unwrapped.

        On a closed lap ``psi_road(s + L) = psi_road(s) + heading_change``, i.e. it is
        continuous in ``s``; on an open road it is continuous and never wraps.
        """
        s = self._input(s, "s")
        sm, idx, T = self._locate(s)
        u = sm - torch.take(T["l_base"], idx)
        return (
            torch.take(T["l_psi"], idx)
            + u * (torch.take(T["l_k0"], idx) + 0.5 * torch.take(T["l_slope"], idx) * u)
            + self._laps(s) * self._heading_total
        )

    def centerline(self, s: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Centerline pose at arc length ``s``.

        Parameters
        ----------
        s : tensor, array or float
            Arc length (m), any shape; periodic on a closed lap; beyond the ends of an open
            road, on the arcs that continue it.

        Returns
        -------
        x, y, psi : torch.Tensor
            Position (m) and road heading (rad, unwrapped as in :meth:`heading`), same shape
            as ``s``. Accuracy of ``x, y`` is ~1e-10 m (Gauss-Legendre on exact heading).
        """
        s = self._input(s, "s")
        T = self._tensors(s.device)
        if not self.closed:
            return self._open_centerline(s, T)
        return self._table_centerline(s, torch.remainder(s, self._length), T)

    def _table_centerline(
        self, s: torch.Tensor, sm: torch.Tensor, T: dict
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The centerline at ``sm`` in ``[0, L]`` from the table (``s`` only counts laps)."""
        j = torch.searchsorted(T["ts"], sm.detach().contiguous(), right=True) - 1
        j = j.clamp(0, T["tseg"].numel() - 1)
        # local phase on table interval j: psi = c0 + c1 v + c2 v^2, v = s - ts[j]
        h = sm - torch.take(T["ts"], j)
        c0 = torch.take(T["tc0"], j)
        c1 = torch.take(T["tc1"], j)
        c2 = torch.take(T["tc2"], j)
        v = (0.5 * h).unsqueeze(-1) * (1.0 + T["gl_x"])
        ph = c0.unsqueeze(-1) + v * (c1.unsqueeze(-1) + c2.unsqueeze(-1) * v)
        x = torch.take(T["tx"], j) + 0.5 * h * (torch.cos(ph) * T["gl_w"]).sum(-1)
        y = torch.take(T["ty"], j) + 0.5 * h * (torch.sin(ph) * T["gl_w"]).sum(-1)
        psi = c0 + h * (c1 + c2 * h) + self._laps(s) * self._heading_total
        return x, y, psi

    def _open_centerline(
        self, s: torch.Tensor, T: dict
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """An open road's centerline: the table on ``[0, L]``, and beyond each end the arc of
        the end curvature ``k`` from the end pose ``(xe, ye, pe)``, in closed form:
        ``x = xe + (sin(pe + k u) - sin(pe)) / k``, ``y = ye - (cos(pe + k u) - cos(pe)) / k``
        (the straight ``xe + u cos(pe)``, ... when ``k = 0``), ``u`` the distance past the end
        (negative before the start). Smooth in ``u`` to every order (no ``sinc``)."""
        L = self._length
        x, y, psi = self._table_centerline(s, s.clamp(0.0, L), T)
        if not bool(((s < 0.0) | (s > L)).any()):
            return x, y, psi
        for base, px, py, pp, k, side in self._ends():
            mask = s > base if side > 0 else s < base
            if not bool(mask.any()):
                continue
            # u past the end; 0 on the other side (no gradient flows from there)
            uu = torch.where(mask, s - base, torch.zeros_like(s))
            if abs(k) < _STRAIGHT_KAPPA:
                xa = px + uu * math.cos(pp)
                ya = py + uu * math.sin(pp)
                pa = pp + torch.zeros_like(uu)
            else:
                pa = pp + k * uu
                xa = px + (torch.sin(pa) - math.sin(pp)) / k
                ya = py - (torch.cos(pa) - math.cos(pp)) / k
            x = torch.where(mask, xa, x)
            y = torch.where(mask, ya, y)
            psi = torch.where(mask, pa, psi)
        return x, y, psi

    def _ends(self) -> tuple[tuple[float, float, float, float, float, float], ...]:
        """The two ends of an open road as ``(s, x, y, psi, kappa, side)``: the start
        (``side`` -1, the road continues backwards) and the end (``side`` +1)."""
        xe, ye, pe = self.end_pose()
        return (
            (0.0, self.x0, self.y0, self.psi0, self._segments[0].kappa_start, -1.0),
            (self._length, xe, ye, pe, self._segments[-1].kappa_end, 1.0),
        )

    def _end_feet(
        self, xf: torch.Tensor, yf: torch.Tensor
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Foot points of ``(xf, yf)`` on the two continuations of an open road, in closed
        form: ``(s, squared distance)`` before the start and after the end, the distance
        ``inf`` where the foot is not on that continuation. An arc's continuation is searched
        over its first half turn only: further on, the circle would come back over the road's
        own last (or first) arc, and the foot on the road is the one meant."""
        out = []
        for base, px, py, pp, k, side in self._ends():
            c, sn = math.cos(pp), math.sin(pp)
            ex, ey = xf - px, yf - py
            if abs(k) < _STRAIGHT_KAPPA:
                u = ex * c + ey * sn
                dist2 = (ey * c - ex * sn) ** 2
            else:
                cx, cy = px - sn / k, py + c / k  # the circle's centre, left of the road if k > 0
                v0x, v0y = px - cx, py - cy
                vx, vy = xf - cx, yf - cy
                ang = torch.atan2(v0x * vy - v0y * vx, v0x * vx + v0y * vy) * math.copysign(1.0, k)
                # signed angle travelled along the continuation, in (-pi, pi]
                u = ang / abs(k)
                dist2 = (torch.hypot(vx, vy) - 1.0 / abs(k)) ** 2
            on = u > 0.0 if side > 0 else u < 0.0
            out.append((base + u, torch.where(on, dist2, torch.full_like(dist2, math.inf))))
        return out

    def to_cartesian(
        self, s: Any, d: Any, th: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Map Frenet coordinates to the global frame.

        Parameters
        ----------
        s : tensor, array or float
            Arc length (m).
        d : tensor, array or float
            Lateral offset (m, > 0 left), broadcastable with ``s``.
        th : tensor, array or float, optional
            Heading error (rad); 0 if omitted.

        Returns
        -------
        x, y, psi : torch.Tensor
            Point ``centerline(s) + d * n(s)`` with the left normal ``n = (-sin, cos)`` and
            heading ``psi_road(s) + th`` (broadcast shape).
        """
        d = self._input(d, "d")
        xc, yc, pr = self.centerline(s)
        x = xc - d * torch.sin(pr)
        y = yc + d * torch.cos(pr)
        psi = pr + (self._input(th, "th") if th is not None else torch.zeros_like(d))
        x, y, psi = torch.broadcast_tensors(x, y, psi)
        return x, y, psi

    def to_frenet(
        self, x: Any, y: Any, psi: Any = None, s_guess: Any = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Project global positions onto the centerline.

        Parameters
        ----------
        x, y : tensor, array or float
            Global position (m), broadcastable shapes.
        psi : tensor, array or float, optional
            Global heading (rad). If given, the heading error is returned.
        s_guess : tensor, array or float, optional
            Previous arc length of each point; if given, only the centerline within +-20 m of
            it is searched (fast tracking in simulation). Otherwise the whole road is searched.

        Returns
        -------
        s : torch.Tensor
            Arc length of the foot point: in ``[0, length)`` on a closed lap; on an open road
            below 0 or above ``length`` for a point before the start or past the end (its foot
            on the arcs that continue the road).
        d : torch.Tensor
            Signed lateral offset (m, > 0 left).
        th : torch.Tensor or None
            ``psi - psi_road(s)`` wrapped to ``[-pi, pi)``; ``None`` if ``psi`` is None.

        Notes
        -----
        The nearest point of a ~1 m grid is refined by Newton iterations on
        ``(p - c(s)) . t(s) = 0``; the last step is taken with autograd enabled, so ``s`` and
        ``d`` carry the exact first-order sensitivity to ``x, y``.
        """
        x = self._input(x, "x")
        y = self._input(y, "y")
        x, y = torch.broadcast_tensors(x, y)
        T = self._tensors(x.device)
        tx, ty, ts = T["cx"], T["cy"], T["cs"]
        n_tab = tx.numel()
        with torch.no_grad():
            xf, yf = x.detach().reshape(-1), y.detach().reshape(-1)
            if s_guess is None:
                best = torch.empty(xf.shape, dtype=torch.long, device=x.device)
                best_d2 = torch.empty(xf.shape, dtype=DTYPE, device=x.device)
                for c in range(0, xf.numel(), _CHUNK):
                    ex = xf[c : c + _CHUNK, None] - tx
                    ey = yf[c : c + _CHUNK, None] - ty
                    d2_min, arg = (ex * ex + ey * ey).min(dim=1)
                    best[c : c + _CHUNK], best_d2[c : c + _CHUNK] = arg, d2_min
            else:
                g = self._input(s_guess, "s_guess").to(x.device)
                g = torch.broadcast_to(g, x.shape).reshape(-1).detach()
                if self.closed:
                    gm = torch.remainder(g, self._length)
                else:
                    gm = g.clamp(0.0, self._length)
                j0 = torch.searchsorted(ts.contiguous(), gm.contiguous(), right=True) - 1
                w = int(math.ceil(_SEARCH_WINDOW / (_TABLE_STEP * _SEARCH_STRIDE)))
                offs = torch.arange(-w, w + 1, device=x.device)
                if self.closed:
                    cand = torch.remainder(j0[:, None] + offs, n_tab)
                else:
                    cand = (j0[:, None] + offs).clamp(0, n_tab - 1)
                ex, ey = xf[:, None] - tx[cand], yf[:, None] - ty[cand]
                d2 = ex * ex + ey * ey
                best = cand.gather(1, d2.argmin(dim=1, keepdim=True)).squeeze(1)
            sk = ts[best].reshape(x.shape)
            if s_guess is None and not self.closed:
                # a point past an end has its foot on the continuation, not on the table
                (sb, db), (sa, da) = self._end_feet(xf, yf)
                cands = torch.stack([ts[best], sb, sa])
                pick = torch.stack([best_d2, db, da]).argmin(dim=0, keepdim=True)
                sk = cands.gather(0, pick).reshape(x.shape)
            if s_guess is not None and not self.closed:
                # past an end of an open road the table has no point near the car: start the
                # Newton iterations on the arc that continues the road, at the guess
                outside = (g < 0.0) | (g > self._length)
                sk = torch.where(outside.reshape(x.shape), g.reshape(x.shape), sk)
            for _ in range(_NEWTON_ITERS):
                sk = self._newton_step(sk, x, y)
        s = self._newton_step(sk, x, y)
        if self.closed:
            s = torch.remainder(s, self._length)
        xc, yc, pr = self.centerline(s)
        d = -(x - xc) * torch.sin(pr) + (y - yc) * torch.cos(pr)
        th = None
        if psi is not None:
            psi_t = self._input(psi, "psi")
            th = torch.remainder(psi_t - pr + math.pi, 2.0 * math.pi) - math.pi
        return s, d, th

    def track_frenet(
        self, x: np.ndarray, y: np.ndarray, psi: np.ndarray, s_guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`to_frenet` of float64 NumPy arrays ``(B,)`` near a previous arc length
        ``s_guess``, without autograd: the simulators' tracking projection (the same search,
        Newton steps and formulas, about 10x fewer operations' overhead). Agrees with
        :meth:`to_frenet` to round-off (tested). On an open road a guess beyond an end goes to
        :meth:`to_frenet` (the continuation arcs live there)."""
        x, y, psi, g = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x, y, psi, s_guess))
        if not self.closed and bool(np.any((g < 0.0) | (g > self._length))):
            s, d, th = self.to_frenet(x, y, psi, s_guess=g)
            assert th is not None
            return s.detach().numpy(), d.detach().numpy(), th.detach().numpy()
        T = self._np_tables()
        n_tab = T["cx"].size
        gm = np.remainder(g, self._length) if self.closed else np.clip(g, 0.0, self._length)
        j0 = np.searchsorted(T["cs"], gm, side="right") - 1
        w = int(math.ceil(_SEARCH_WINDOW / (_TABLE_STEP * _SEARCH_STRIDE)))
        cand = j0[:, None] + np.arange(-w, w + 1)
        cand = np.remainder(cand, n_tab) if self.closed else np.clip(cand, 0, n_tab - 1)
        ex, ey = x[:, None] - T["cx"][cand], y[:, None] - T["cy"][cand]
        best = cand[np.arange(cand.shape[0]), np.argmin(ex * ex + ey * ey, axis=1)]
        sk = T["cs"][best]
        for _ in range(_NEWTON_ITERS + 1):
            xc, yc, pr = self._np_centerline(sk, T)
            c, sn = np.cos(pr), np.sin(pr)
            fx, fy = x - xc, y - yc
            k = self.curvature_table.numpy(sk)[0]
            sk = sk + (fx * c + fy * sn) / (1.0 - k * (-fx * sn + fy * c))
        if not self.closed and bool(np.any((sk < 0.0) | (sk > self._length))):
            s, d, th = self.to_frenet(x, y, psi, s_guess=g)  # past an end: the arcs beyond it
            assert th is not None
            return s.detach().numpy(), d.detach().numpy(), th.detach().numpy()
        if self.closed:
            sk = np.remainder(sk, self._length)
        xc, yc, pr = self._np_centerline(sk, T)
        d = -(x - xc) * np.sin(pr) + (y - yc) * np.cos(pr)
        th = np.remainder(psi - pr + math.pi, 2.0 * math.pi) - math.pi
        return sk, d, th

    def _np_tables(self) -> dict[str, np.ndarray]:
        T = self._np_cache
        if not T:
            for k, v in self._tensors(torch.device("cpu")).items():
                T[k] = v.numpy()
        return T

    def _np_centerline(self, s: np.ndarray, T: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_table_centerline` in NumPy, for ``s`` on the table (``[0, L]``)."""
        sm = np.remainder(s, self._length) if self.closed else np.clip(s, 0.0, self._length)
        j = np.clip(np.searchsorted(T["ts"], sm, side="right") - 1, 0, T["tseg"].size - 1)
        h = sm - T["ts"][j]
        c0, c1, c2 = T["tc0"][j], T["tc1"][j], T["tc2"][j]
        v = (0.5 * h)[:, None] * (1.0 + T["gl_x"])
        ph = c0[:, None] + v * (c1[:, None] + c2[:, None] * v)
        xs = T["tx"][j] + 0.5 * h * (np.cos(ph) * T["gl_w"]).sum(-1)
        ys = T["ty"][j] + 0.5 * h * (np.sin(ph) * T["gl_w"]).sum(-1)
        laps = np.floor(s / self._length) if self.closed else 0.0
        return xs, ys, c0 + h * (c1 + c2 * h) + laps * self._heading_total

    def _newton_step(self, s: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        xc, yc, pr = self.centerline(s)
        c, sn = torch.cos(pr), torch.sin(pr)
        ex, ey = x - xc, y - yc
        f = ex * c + ey * sn
        d = -ex * sn + ey * c
        k = self.curvature(s)
        return s + f / (1.0 - k * d)

    # ---- structure -------------------------------------------------------------------------
    def curves(self) -> list[Curve]:
        """Group consecutive non-straight segments into curves.

        Returns
        -------
        list of Curve
            In driving order; a curve crossing the start line of a closed lap is reported once
            (first). An open road's curves never wrap.
        """
        segs, s0 = self._segments, self._np["s0"]
        n = len(segs)
        curved = [seg.kind != "straight" for seg in segs]
        if self.closed and all(curved):
            runs = [list(range(n))]
        else:
            if self.closed:  # scan once round, beginning after a straight
                start = next(i for i in range(n) if not curved[i])
                order = [(start + k) % n for k in range(1, n + 1)]
            else:
                order = list(range(n))
            runs, cur = [], []
            for i in order:
                if curved[i]:
                    cur.append(i)
                elif cur:
                    runs.append(cur)
                    cur = []
            if cur:
                runs.append(cur)

            def key(r: list[int]) -> float:
                return float(s0[r[0]]) - (self._length if r[0] > r[-1] else 0.0)

            runs.sort(key=key)
        out = []
        for num, run in enumerate(runs, start=1):
            a = s0[run[0]] - (self._length if run[0] > run[-1] else 0.0)
            b = s0[run[-1] + 1]
            kap = [k for i in run for k in (segs[i].kappa_start, segs[i].kappa_end)]
            peak = max(kap, key=abs)
            arc = sum(segs[i].length for i in run if segs[i].kind == "arc")
            dpsi = math.fsum(segs[i].heading_change for i in run)
            out.append(Curve(num, float(a), float(b), float(peak), float(arc), float(dpsi)))
        return out

    def end_pose(self) -> tuple[float, float, float]:
        """Pose reached by integrating the centerline over the whole lap (or road) from the
        start pose.

        Returns
        -------
        x, y, psi : float
            End position (m) and unwrapped heading ``psi0 + heading_change`` (rad).
        """
        return (
            float(self._np["tx"][-1]),
            float(self._np["ty"][-1]),
            self.psi0 + self._heading_total,
        )

    def closure_error(self) -> tuple[float, float]:
        """Mismatch between the end pose of the lap and the start pose.

        Returns
        -------
        position_error : float
            Distance between ``centerline(L)`` (integrated) and the start point (m).
        heading_error : float
            ``heading_change - 2 pi * turns`` with ``turns`` the nearest integer (rad, signed).
        """
        x_end, y_end, _ = self.end_pose()
        pos = math.hypot(x_end - self.x0, y_end - self.y0)
        turns = round(self._heading_total / (2.0 * math.pi))
        return float(pos), float(self._heading_total - 2.0 * math.pi * turns)

    # ---- persistence -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Return the JSON-ready description (format: :mod:`lmpcil.road.schema`)."""
        return track_to_dict(
            self.name,
            (self.x0, self.y0, self.psi0),
            self.closed,
            self._segments,
            self.lane_width_points,
        )

    def save(self, path: str | Path) -> Path:
        """Write the track as JSON (floats with full precision), atomically
        (:func:`lmpcil._io.write_text`).

        Parameters
        ----------
        path : str or Path
            Destination; must end in ``.json``.

        Returns
        -------
        Path
            The written path.
        """
        p = Path(path)
        if p.suffix.lower() != ".json":
            raise InvalidInputError(f"track files must have a .json extension, got {str(p)!r}")
        if len(self._segments) > MAX_SEGMENTS:
            raise InvalidInputError(
                f"track {self.name!r} has {len(self._segments)} segments, more than the "
                f"{MAX_SEGMENTS} a track file holds"
            )
        from .._io import write_text

        return write_text(p, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def from_polyline(
        cls,
        center: Any,
        left: Any = None,
        right: Any = None,
        *,
        closed: bool = False,
        name: str = "road",
        knot_spacing: float = DEFAULT_KNOT_SPACING_M,
        smoothing: float = DEFAULT_SMOOTHING,
        lane_width: float | None = None,
    ) -> Track:
        """A road fitted to a centreline polyline (and its lane's bounds).

        The curvature is fitted as a continuous piecewise-linear ``kappa(s)`` on knots every
        ``knot_spacing`` m, by least squares to the polyline's turning angles with a
        second-difference penalty of weight ``smoothing``; a closed loop is fitted
        periodically with its closure enforced; the lane width is the distance between the
        ``left`` and ``right`` bound vertices (one per centre vertex), per station when it
        varies, or ``lane_width`` (:mod:`lmpcil.road.centerline` describes the fit).
        ``track.source`` (a :class:`~lmpcil.road.centerline.RoadFit`) reports the fit and its
        error. NumPy and SciPy only.

        The road returned is always one that :meth:`save` writes and :meth:`load` reads back
        (the loader's own checks are run on it); what would not be is refused.

        Raises
        ------
        InvalidInputError
            Malformed vertices, fewer than 3 distinct vertices, a knot spacing or smoothing
            out of range, bounds that meet, a lane that does not contain its centreline (both
            bounds on one side of it, the bounds swapped, or the centre vertex off their
            middle by more than a quarter of the width), or a closed loop that does not turn
            or close. A fitted road a track file cannot hold: a curvature beyond ``|kappa| <=
            1`` 1/m (:data:`lmpcil.road.schema.MAX_ABS_KAPPA`; a staircase, a polyline that
            turns back on itself) or anything else the loader refuses (a name over 200
            characters, coordinates beyond 1e7 m). A fit that does not follow its data: a
            centre vertex further from the fitted centreline than the fit tolerance
            ``min(0.25 * w, max(0.5 * l, 0.1 m))``, ``w`` the lane width at the vertex (4 m
            without one) and ``l`` the longer of its chords (e.g. a U-turn of radius 0.5 m).
            Each error names the value measured, the limit and what to do.
        """
        from .centerline import fit_polyline

        return fit_polyline(
            cls,
            center,
            left,
            right,
            closed=closed,
            name=name,
            knot_spacing=knot_spacing,
            smoothing=smoothing,
            lane_width=lane_width,
        )

    @classmethod
    def from_commonroad(
        cls,
        path: str | Path,
        lanelets: Sequence[int] | None = None,
        route: Sequence[int] | None = None,
        *,
        knot_spacing: float = DEFAULT_KNOT_SPACING_M,
        smoothing: float = DEFAULT_SMOOTHING,
        closed: bool | None = None,
    ) -> Track:
        """A road from a CommonRoad scenario (``.xml`` or ``.pb``; the ``commonroad`` extra).

        The lanelets ``lanelets`` (ids in driving order) or ``route=(start, goal)`` (along
        successors; ``start == goal`` for a loop) are chained
        (:func:`lmpcil.road.commonroad.read_lanelets`; without either, a scenario whose
        lanelets form one chain or one loop is taken whole), and their centre and bound
        vertices fitted by :meth:`from_polyline`: the curvature on knots every
        ``knot_spacing`` m, the lane width from the bounds, per station when it varies. The
        result is a closed lap when the last lanelet's successor is the first (or
        ``closed=True``); ``track.source`` reports the fit, its error and the lanelets.

        Example
        -------
        >>> road = Track.from_commonroad("ZAM_Example-1.xml", lanelets=[3, 4, 7])
        ... # doctest: +SKIP
        >>> mpc = QPMPC(road, config=LaneKeepingConfig(lane_width="track"))  # doctest: +SKIP

        Raises
        ------
        MissingDependencyError
            Without ``commonroad-io``, naming the extra.
        DataFormatError, MissingFileError
            A file that is not a readable scenario.
        InvalidInputError
            Lanelets not in the scenario or not connected, a scenario that branches when
            neither ``lanelets`` nor ``route`` chooses, or a fit that fails or that
            :meth:`from_polyline` refuses (a lane not containing its centreline, a curvature
            or anything else a track file cannot hold, a fit error beyond the fit
            tolerance); a vertex is named with its lanelet.
        """
        from .centerline import fit_polyline
        from .commonroad import read_lanelets

        chain = read_lanelets(path, lanelets, route, closed)
        return fit_polyline(
            cls,
            chain.center,
            chain.left,
            chain.right,
            closed=chain.closed,
            name=chain.name,
            knot_spacing=knot_spacing,
            smoothing=smoothing,
            source=chain.source,
            lanelets=chain.lanelets,
            describe_vertex=chain.describe_vertex,
        )

    @classmethod
    def load(cls, path: str | Path) -> Track:
        """Read a track file written by :meth:`save` (format in the module docstring).

        Parameters
        ----------
        path : str or Path
            A ``.json`` file.

        Returns
        -------
        Track

        Raises
        ------
        DataFormatError
            If the file has the wrong extension, is not JSON, or any field is missing, of the
            wrong type or out of range; the message names the file and the field.
        MissingFileError
            If the file does not exist (also a ``FileNotFoundError``).
        """
        spec = read_track_file(path)
        try:
            track = cls(
                spec.segments,
                name=spec.name,
                x0=spec.x0,
                y0=spec.y0,
                psi0=spec.psi0,
                closed=spec.closed,
            )
        except InvalidInputError as exc:
            raise spec.fail("segments", str(exc)) from exc
        if spec.lane_width is not None:
            try:
                track._set_lane_width(spec.lane_width)
            except InvalidInputError as exc:
                raise spec.fail("lane_width", str(exc)) from exc
        check_closure(track, spec)
        return track


__all__ = [
    "DEFAULT_LOOKAHEAD",
    "Track",
]
