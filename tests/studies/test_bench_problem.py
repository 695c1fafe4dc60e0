"""The benchmark measures on the seeded batch the layer's tests use: one definition,
:mod:`lmpcil.problems.seeded`, under the bench's names."""

from __future__ import annotations

import torch

from lmpcil.paper import D
from lmpcil.problems import seeded
from lmpcil.studies import bench


def test_the_benchmarks_batch_is_the_problems_seeded_batch():
    assert bench.make_problem is seeded.seeded_batch and bench.Problem is seeded.SeededBatch
    assert bench.LEARNABLE == seeded.LEARNABLE and bench.LANE_WIDTH == seeded.LANE_WIDTH


def test_the_seeded_batch_has_active_lane_states_and_targets_beyond_the_lane(track):
    p = seeded.seeded_batch(track, 64, seed=64)
    assert p.x0.shape == (64, 6) and p.theta.shape == (64, 6) and p.w.shape == (64, 1)
    half = seeded.LANE_WIDTH / 2
    near_edge = (p.x0[:, D].abs() > half - 0.6) & (p.x0[:, D].abs() < half - 0.3 + 1e-12)
    assert 0 < int(near_edge.sum()) < 64
    assert bool((p.theta[:, 1].abs() == 2.6).any())  # targets beyond the lane
    assert p.x0[0, D].abs() <= 1.0 and p.theta[0, 1].abs() <= 1.0  # element 0 interior
    again = seeded.seeded_batch(track, 64, seed=64)
    assert all(torch.equal(getattr(p, k), getattr(again, k)) for k in ("x0", "theta", "w"))
