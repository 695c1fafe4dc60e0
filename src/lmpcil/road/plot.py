"""A figure of a road: centerline, lane edges, numbered curves."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import torch

from ..errors import InvalidInputError
from ..mpc.validate import DTYPE

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
from .track import Track


# --------------------------------------------------------------------------------------------
# Plotting
# --------------------------------------------------------------------------------------------
def plot_track(track: Track, ax: Axes | None = None, lane_width: float | None = None) -> Figure:
    """Plot the centerline (and lane edges) with numbered curves.

    Parameters
    ----------
    track : Track
        Track to draw.
    ax : matplotlib Axes, optional
        Axes to draw into; a new :class:`matplotlib.figure.Figure` is created if omitted
        (no pyplot state is touched).
    lane_width : float, optional
        If given, lane edges at ``d = +-lane_width / 2`` are drawn.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    fig: Any  # a Figure, or the SubFigure holding a given Axes
    if ax is None:
        fig = Figure(figsize=(7, 6))
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    n = max(400, int(track.length / 1.0))
    s = torch.linspace(0.0, track.length, n + 1, dtype=DTYPE)
    x, y, _ = track.centerline(s)
    ax.plot(x.numpy(), y.numpy(), color="0.3", lw=1.0, ls="--", label="centerline")
    if lane_width is not None:
        if not (math.isfinite(lane_width) and lane_width > 0):
            raise InvalidInputError(f"lane_width must be a positive number, got {lane_width}")
        for sign in (1.0, -1.0):
            xe, ye, _ = track.to_cartesian(s, sign * 0.5 * lane_width)
            ax.plot(xe.numpy(), ye.numpy(), color="k", lw=1.2)
    ax.plot([track.x0], [track.y0], marker="o", color="tab:green", ls="none", label="start")
    if not track.closed:
        x_end, y_end, _ = track.end_pose()
        ax.plot([x_end], [y_end], marker="s", color="tab:red", ls="none", label="end")
    span = float(max(x.max() - x.min(), y.max() - y.min()))
    for c in track.curves():
        sm = 0.5 * (c.s_start + c.s_end)
        off = (1.0 if c.kappa_peak > 0 else -1.0) * 0.06 * span
        xm, ym, _ = track.to_cartesian(sm, off)
        ax.annotate(
            str(c.number),
            (float(xm), float(ym)),
            ha="center",
            va="center",
            fontsize=10,
            color="tab:red" if c.direction == "right" else "tab:blue",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    kind = "" if track.closed else ", open road"
    ax.set_title(f"{track.name}: {track.length:.0f} m{kind}")
    ax.legend(loc="best", fontsize=8)
    return fig


__all__ = [
    "plot_track",
]
