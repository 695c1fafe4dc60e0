"""The per-stage reference tests' shared states (``tests/problems/test_stage_reference.py`` and
``tests/studies/test_stage_reference_policies.py``): the paper's horizon, the offset cost's
stages, the lane, and three starts, two near the lane edges and one inside."""

from __future__ import annotations

import torch
from conftest import F64

from lmpcil.paper import TH, D, S

N = 20
K = N - 1  # the stages of the offset cost
LANE = 4.5


def frenet_states(rows) -> torch.Tensor:
    """``(B, 6)`` states at rest in the lane from rows ``(s, d, th)``."""
    x0 = torch.zeros(len(rows), 6, dtype=F64)
    for i, (s, d, th) in enumerate(rows):
        x0[i, S], x0[i, D], x0[i, TH] = s, d, th
    return x0


X0 = frenet_states([(300.0, 1.5, 0.03), (620.0, -1.9, -0.04), (100.0, 0.2, 0.0)])
