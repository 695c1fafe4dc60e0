"""The layer's compiled kernels are found again in numba's disk cache by the next process (a
kernel defined inside a function and calling another one so defined was compiled anew, and
cached again, in every process: ten to twenty seconds at each process's first layer call)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("numba")

# Calls two kernels that call other kernels (the range-space KKT solve, the optimality error
# with its NaN-propagating maxima) and prints each one's cache hits and misses.
_SCRIPT = """
import json
import numpy as np
from lmpcil.mpc._kernels import kernels
k = kernels()
b, n, m = 2, 3, 2
H = np.stack([np.eye(n)] * b); C = np.ones((b, m, n)); g = np.zeros((b, n))
lo, up = -np.ones((b, m)), np.ones((b, m)); v, y = np.zeros((b, n)), np.zeros((b, m))
k.kkt_range_space(H, C, np.zeros((b, m), dtype=bool), g, lo)
k.optimality_error(v, y, H, g, C, lo, up)
stats = {name: getattr(k, name).stats for name in ("kkt_range_space", "optimality_error")}
print(json.dumps({name: [sum(s.cache_hits.values()), sum(s.cache_misses.values())]
                  for name, s in stats.items()}))
"""


def _run(cache_dir) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_kernels_from_the_disk_cache(tmp_path):
    first = _run(tmp_path)
    assert all(misses == 1 for _, misses in first.values()), first  # compiled, then cached
    second = _run(tmp_path)
    assert second == {name: [1, 0] for name in first}, second  # loaded, nothing compiled
