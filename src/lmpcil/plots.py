"""Plots as functions: each takes data and returns a matplotlib Figure (no global state)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def _figure(nrows: int, height: float = 2.6, width: float = 9.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height * nrows), constrained_layout=True)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def plot_lap(runs: Mapping[str, Any], track, lane_width: float | str, title: str = ""):
    """Lateral offset, heading error, steering and lateral acceleration over ``s``.

    ``runs`` maps a label to a :class:`lmpcil.learning.Trajectory`; the lane edges and the
    track curvature are drawn for reference. ``lane_width="track"``: the edges of the road's
    own width, station by station.
    """
    import torch

    fig, axes = _figure(4)
    for label, run in runs.items():
        s = run.s
        axes[0].plot(s, run.d, lw=1.2, label=label)
        axes[1].plot(s, np.degrees(run.x[:, 4]), lw=1.0, label=label)
        axes[2].plot(s, np.degrees(run.x[:, 5]), lw=1.0, label=label)
        axes[3].plot(s, run.a_y, lw=1.0, label=label)
    s_grid = np.linspace(0.0, track.length, 2000)
    if isinstance(lane_width, str):
        s_end = max([track.length, *(float(np.max(r.s)) for r in runs.values() if len(r.s))])
        s_edge = np.linspace(0.0, s_end, 2000)
        half = 0.5 * track.lane_width(torch.as_tensor(s_edge)).numpy()
        for sign in (-1.0, 1.0):
            axes[0].plot(s_edge, sign * half, color="k", lw=1.5)
        lane_width = float(2.0 * half.max())
    else:
        for edge in (-lane_width / 2, lane_width / 2):
            axes[0].axhline(edge, color="k", lw=1.5)
    axes[0].axhline(0.0, color="0.6", lw=0.8, ls="--")
    ax_k = axes[0].twinx()
    kappa = track.curvature(torch.as_tensor(s_grid)).numpy()
    ax_k.fill_between(s_grid, 0.0, kappa, color="tab:gray", alpha=0.15, lw=0)
    ax_k.set_ylabel("curvature [1/m]", color="tab:gray")
    axes[0].set_ylabel("d [m] (left +)")
    axes[0].set_ylim(-0.6 * lane_width, 0.6 * lane_width)
    axes[1].set_ylabel("heading error [deg]")
    axes[2].set_ylabel("wheel angle [deg]")
    axes[3].set_ylabel("a_y [m/s$^2$]")
    axes[3].set_xlabel("s [m]")
    axes[0].legend(loc="upper right", fontsize=8)
    if title:
        axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig


def save_figure(fig, path) -> None:
    """Write ``fig`` to ``path`` (the format from the extension, PNG by default), atomically
    (:func:`lmpcil._io.atomic_file`: a full disk or an interrupt never leaves a truncated
    image)."""
    from pathlib import Path

    from ._io import atomic_file

    path = Path(path)
    fmt = path.suffix[1:].lower() or "png"
    with atomic_file(path, "wb") as fh:
        fig.savefig(fh, dpi=110, format=fmt)
