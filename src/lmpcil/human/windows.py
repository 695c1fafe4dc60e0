"""Demonstrations as training data: :class:`WindowDataset` cuts laps into sub-trajectories (10 s
for MPC-BCO, 2 s for the supervised pretraining) as a torch ``Dataset``; :func:`split_laps`
splits by laps, seeded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..errors import InvalidInputError
from ..mpc.validate import DTYPE
from ..road import DEFAULT_LOOKAHEAD, Track, load_track

if TYPE_CHECKING:  # pragma: no cover
    pass
from .demos import _DT, Lap


# ============================================================================================
# windows and splits
# ============================================================================================
class WindowDataset(torch.utils.data.Dataset):
    """Sub-trajectories of ``window_s`` seconds cut from laps (never across laps).

    Parameters
    ----------
    laps : sequence of Lap
        The laps (e.g. ``dataset.laps`` or one side of :func:`split_laps`).
    window_s : float
        Window length [s]: 10 for MPC-BCO, 2 for the supervised pretraining.
    stride_s : float, optional
        Distance between window starts [s] (default ``window_s``: non-overlapping).
    dt : float
        Sample period [s] (0.1).
    track : Track, optional
        For the curvature look-ahead (default :func:`lmpcil.road.load_track`).
    lookahead : sequence of float
        Look-ahead distances [m] of the curvature features (default 0, 5, ..., 30).

    Notes
    -----
    With ``T = round(window_s / dt)`` each item is a dict of float64 tensors

    * ``"x"``: ``(T+1, 6)`` MPC state ``(vy, r, s, d, th, delta)``;
    * ``"d"``: ``(T+1,)`` lateral offset [m];
    * ``"kappa_ahead"``: ``(T+1, 7)`` curvature at ``s + lookahead`` [1/m];
    * ``"u"``: ``(T,)`` steering rate [rad/s];
    * ``"t"``: ``(T+1,)`` time in the lap [s];
    * ``"lap"`` and ``"start"``: lap number and first sample index (int64 scalars).

    A lap of ``n`` samples gives the windows starting at ``0, stride, 2 stride, ...`` with
    ``start + T <= n - 1``.
    """

    def __init__(
        self,
        laps: Sequence[Lap],
        window_s: float = 10.0,
        stride_s: float | None = None,
        dt: float = _DT,
        track: Track | None = None,
        lookahead: Sequence[float] = DEFAULT_LOOKAHEAD,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be > 0, got {dt}")
        if not (math.isfinite(window_s) and window_s >= dt):
            raise InvalidInputError(f"window_s must be >= dt, got {window_s}")
        stride_s = window_s if stride_s is None else stride_s
        if not (math.isfinite(stride_s) and stride_s >= dt):
            raise InvalidInputError(f"stride_s must be >= dt, got {stride_s}")
        if len(laps) == 0:
            raise InvalidInputError("laps must not be empty")
        self.steps = int(round(window_s / dt))
        self.stride = int(round(stride_s / dt))
        self.laps = list(laps)
        track = load_track() if track is None else track
        self._x, self._kap, self._u, self._t = [], [], [], []
        self.index: list[tuple[int, int]] = []
        for i, lap in enumerate(self.laps):
            self._x.append(torch.as_tensor(lap.states, dtype=DTYPE))
            self._kap.append(track.lookahead(torch.as_tensor(lap.s, dtype=DTYPE), list(lookahead)))
            self._u.append(torch.as_tensor(lap["steering_rate"], dtype=DTYPE))
            self._t.append(torch.as_tensor(lap.t, dtype=DTYPE))
            for start in range(0, lap.n - self.steps, self.stride):
                self.index.append((i, start))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= k < len(self):
            raise IndexError(f"window index {k} out of range for {len(self)} windows")
        i, a = self.index[k]
        b = a + self.steps + 1
        x = self._x[i][a:b]
        return {
            "x": x,
            "d": x[:, 3],
            "kappa_ahead": self._kap[i][a:b],
            "u": self._u[i][a : b - 1],
            "t": self._t[i][a:b],
            "lap": torch.tensor(self.laps[i].number),
            "start": torch.tensor(a),
        }


def split_laps(
    laps: Sequence[Lap],
    val_fraction: float = 0.2,
    seed: int = 0,
    val_laps: int | None = None,
) -> tuple[list[Lap], list[Lap]]:
    """Seeded split of laps into disjoint training and validation lists.

    Parameters
    ----------
    laps : sequence of Lap
        At least 2 laps.
    val_fraction : float
        Fraction of laps for validation (rounded, at least 1 and at most ``n - 1``).
    seed : int
        Seed of the permutation.
    val_laps : int, optional
        Number of validation laps (overrides ``val_fraction``).

    Returns
    -------
    train, val : list of Lap
        Each in lap order.
    """
    n = len(laps)
    if n < 2:
        raise InvalidInputError(f"need at least 2 laps to split, got {n}")
    if val_laps is None:
        if not (0.0 < val_fraction < 1.0):
            raise InvalidInputError(f"val_fraction must be in (0, 1), got {val_fraction}")
        k = min(max(int(round(val_fraction * n)), 1), n - 1)
    else:
        if isinstance(val_laps, bool) or not 1 <= int(val_laps) <= n - 1:
            raise InvalidInputError(f"val_laps must be in [1, {n - 1}], got {val_laps!r}")
        k = int(val_laps)
    perm = np.random.default_rng(seed).permutation(n)
    val_idx = set(int(i) for i in perm[:k])
    train = [lap for i, lap in enumerate(laps) if i not in val_idx]
    val = [lap for i, lap in enumerate(laps) if i in val_idx]
    return train, val


__all__ = [
    "WindowDataset",
    "split_laps",
]
