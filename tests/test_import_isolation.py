"""The generic layer stands alone: ``import lmpcil.mpc`` and the layer's whole test directory
(``tests/mpc``, every file; its ``slow`` variants, more seeds of tests that run here, are
left to the main suite) work with every other module of lmpcil (the car model, the problems, the
road, the human, learning, studies, errors, ...) and cvxpy, cvxpylayers, matplotlib and
CommonRoad's vehicle models blocked from import (in the style of cvxpylayers' import-isolation
test). Run it alone with ``python -m pytest tests/test_import_isolation.py``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, env=env, cwd=TESTS.parent
    )


def test_import_lmpcil_mpc_loads_nothing_else():
    code = (
        "import _isolation, sys\n"
        "import lmpcil.mpc\n"
        "from lmpcil.mpc import LinearizedMPC, MPCProblem, NLPMPC, PiecewiseLinear\n"
        "others = sorted(m for m in sys.modules if m.startswith('lmpcil.') "
        "and not m.startswith('lmpcil.mpc'))\n"
        "assert not others, others\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('cvxpy', 'matplotlib', 'vehiclemodels', 'casadi'))\n"
        "assert not heavy, heavy\n"
        "print('ok')\n"
    )
    r = _run("-c", code)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr


def test_the_blocker_blocks():
    r = _run("-c", "import _isolation\nimport lmpcil.road\n")
    assert r.returncode != 0 and "blocked by the isolation test" in r.stderr


def test_the_layers_tests_pass_with_the_rest_blocked():
    # every file of tests/mpc, imported and run; its `slow` tests (more seeds of the same
    # randomized checks, in files whose other tests run here) are left to the main suite:
    # what is imported, which is what this test is about, is the same
    r = _run(
        "-m", "pytest", "-q", "-p", "_isolation", "-p", "no:cacheprovider", "-m", "not slow",
        "tests/mpc",
    )  # fmt: skip
    tail = r.stdout[-4000:] + r.stderr[-2000:]
    assert r.returncode == 0, tail
    assert " passed" in r.stdout and " failed" not in r.stdout, tail
