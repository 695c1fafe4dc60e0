"""The Frenet frame of a road (:class:`FrenetFrame`, a base of :class:`~lmpcil.road.Track`):
the heading and the centerline, the maps between the Frenet frame ``(s, d, th)`` and the global
one ``(x, y, psi)``, and the simulators' tracking projection.

Conventions as in :mod:`lmpcil.road.track`: ``d > 0`` left of the centerline, ``th = psi -
psi_road(s)``. The centerline is read from the table of :mod:`lmpcil.road.tables` (exact
heading, 6-point Gauss-Legendre positions); an open road continues beyond its ends on the arcs
of its end curvatures, in closed form.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from ..mpc.validate import DTYPE
from .tables import SEARCH_STRIDE, TABLE_STEP, TrackTables

_SEARCH_WINDOW = 20.0  # m, local search half-width of to_frenet when s_guess is given


_NEWTON_ITERS = 2


_STRAIGHT_KAPPA = 1e-12  # 1/m: an open road's end this straight continues as a straight line


_CHUNK = 2048  # points per block in the global projection search


class FrenetFrame(TrackTables):
    """The heading, the centerline and the Frenet <-> Cartesian maps of a road (module
    docstring), on the tables of :class:`~lmpcil.road.tables.TrackTables`."""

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
                w = int(math.ceil(_SEARCH_WINDOW / (TABLE_STEP * SEARCH_STRIDE)))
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
        w = int(math.ceil(_SEARCH_WINDOW / (TABLE_STEP * SEARCH_STRIDE)))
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


__all__ = ["FrenetFrame"]
