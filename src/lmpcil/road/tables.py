"""The lookup tables of a road (:class:`TrackTables`, the base of
:class:`~lmpcil.road.Track`): the segment knots, the centerline table, the curvature as the
layer's :class:`~lmpcil.mpc.PiecewiseLinear` (and every read of it), the road's own lane width.

Built once per road from its segments (``TrackTables._build_tables``), so that every query
is a vectorized lookup; the Frenet frame (:mod:`lmpcil.road.frenet`) reads the same tables.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError
from ..mpc.ops import PiecewiseLinear
from ..mpc.validate import DTYPE, as_tensor, check_finite
from .geometry import Segment

#: Default look-ahead distances (m) of :meth:`TrackTables.lookahead`: 0, 5, ..., 30.
DEFAULT_LOOKAHEAD: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


TABLE_STEP = 0.25  # m, spacing of the centerline table


SEARCH_STRIDE = 4  # to_frenet searches every 4th table point (~1 m), then refines


_MAX_LANE_WIDTH = 100.0  # m, the widest lane a track may carry


# 6-point Gauss-Legendre rule on [-1, 1] (exact for polynomials of degree <= 11).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


class TrackTables:
    """The tables of a road and the reads of its curvature (see the module docstring).

    The attributes below are set by :class:`~lmpcil.road.Track` before
    ``_build_tables`` runs.
    """

    closed: bool
    name: str
    x0: float
    y0: float
    psi0: float
    _segments: tuple[Segment, ...]

    def _build_tables(self, lane_width: Any) -> None:
        """The knots, the centerline table, the curvature table and the lane width."""
        segs = self._segments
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

    # ---- construction helpers --------------------------------------------------------------
    def _build_table(self) -> None:
        """Integrate the centerline on a fine grid that contains every segment knot."""
        s0, k0, slope, psi = (self._np[k] for k in ("s0", "k0", "slope", "psi"))
        ts, tseg = [], []
        for i, seg in enumerate(self._segments):
            m = max(1, math.ceil(seg.length / TABLE_STEP - 1e-9))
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

    # ---- the road's own lane width ---------------------------------------------------------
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

    # ---- the tables as tensors and checked inputs -------------------------------------------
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
                cached["c" + k] = cached["t" + k][:-1:SEARCH_STRIDE].contiguous()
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

    def _np_tables(self) -> dict[str, np.ndarray]:
        T = self._np_cache
        if not T:
            for k, v in self._tensors(torch.device("cpu")).items():
                T[k] = v.numpy()
        return T

    # ---- curvature -------------------------------------------------------------------------
    # every read below evaluates the one table, curvature_table (checked or not, torch or
    # NumPy, with or without the slope, at look-ahead points)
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


__all__ = ["DEFAULT_LOOKAHEAD", "TrackTables"]
