"""Random batched QPs with a known primal-dual solution (the QP core's tests share them).

The QPs are built around a known solution with a prescribed active set (strict
complementarity, some infinite bounds), so the exact answer is known.
"""

from __future__ import annotations

import torch
from conftest import F64

INF = float("inf")
# Row kinds: 0 inactive (finite bounds), 1 active upper, 2 active lower, 3 inactive with
# lower = -inf, 4 inactive with upper = +inf, 5 active upper with lower = -inf,
# 6 active lower with upper = +inf.
KINDS = (0, 1, 2, 3, 4, 5, 6, 0, 1, 2, 3, 4)


def random_qp(seed: int, batch: int = 3, n: int = 8, kinds=KINDS):
    """``(H, g, C, l, u, v*, y*, at_lower*, at_upper*)`` with a known solution."""
    gen = torch.Generator().manual_seed(seed)
    m = len(kinds)
    M = torch.randn(batch, n, n, dtype=F64, generator=gen)
    H = M @ M.transpose(-1, -2) / n + 0.5 * torch.eye(n, dtype=F64)
    C = torch.randn(batch, m, n, dtype=F64, generator=gen)
    v = torch.randn(batch, n, dtype=F64, generator=gen)
    cv = (C @ v.unsqueeze(-1)).squeeze(-1)
    gap = 0.2 + torch.rand(batch, m, dtype=F64, generator=gen)
    mag = 0.5 + torch.rand(batch, m, dtype=F64, generator=gen)
    kinds_t = torch.tensor(kinds).expand(batch, m)
    lower, upper = cv - gap, cv + gap
    y = torch.zeros(batch, m, dtype=F64)
    up_act = (kinds_t == 1) | (kinds_t == 5)
    lo_act = (kinds_t == 2) | (kinds_t == 6)
    upper = torch.where(up_act, cv, upper)
    lower = torch.where(lo_act, cv, lower)
    y = torch.where(up_act, mag, torch.where(lo_act, -mag, y))
    lower = torch.where((kinds_t == 3) | (kinds_t == 5), -INF, lower)
    upper = torch.where((kinds_t == 4) | (kinds_t == 6), INF, upper)
    g = -(H @ v.unsqueeze(-1)).squeeze(-1) - (C.transpose(-1, -2) @ y.unsqueeze(-1)).squeeze(-1)
    return H, g, C, lower, upper, v, y, lo_act, up_act
