"""The benchmark's seeded problem batch (``lmpcil.studies.bench.make_problem``) is the batch the
lower layers' tests build without the application (``tests/_lane_batch.py``)."""

from __future__ import annotations

import pytest
import torch
from _lane_batch import LEARNABLE, lane_batch

from lmpcil.studies.bench import LEARNABLE as BENCH_LEARNABLE
from lmpcil.studies.bench import make_problem


@pytest.mark.parametrize(("batch", "seed"), [(1, 0), (16, 3), (32, 5), (64, 64)])
def test_the_tests_lane_batch_is_the_benchmarks(track, batch, seed):
    ours, bench = lane_batch(track, batch, seed), make_problem(track, batch, seed)
    for name in ("x0", "theta", "w"):
        assert torch.equal(getattr(ours, name), getattr(bench, name)), name
    assert ours.loss(ours.x0[:, :1]) == bench.loss(bench.x0[:, :1])
    assert LEARNABLE == BENCH_LEARNABLE
