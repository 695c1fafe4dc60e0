"""Test-suite settings: the package's ops are tiny, so torch's intra-op threads only cost time."""

try:  # the layer's own tests run without matplotlib (tests/test_import_isolation.py)
    import matplotlib
except ImportError:  # pragma: no cover
    matplotlib = None
import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest
import torch

if matplotlib is not None:
    matplotlib.use("Agg")
torch.set_num_threads(1)
# compiled CasADi functions (LayerConfig(jacobians="compiled")) go to a private folder of this
# test process, not the user's cache
if "LMPCIL_CACHE_DIR" not in os.environ:
    _CACHE = tempfile.mkdtemp(prefix="lmpcil-tests-")
    os.environ["LMPCIL_CACHE_DIR"] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

#: The suite's float type (every tensor of the package is float64).
F64 = torch.float64


def _fingerprint(track) -> tuple:
    """What a test could change on a shared track: geometry, tables, lane width, placement."""

    def table(t) -> tuple:
        fields = ("breaks", "base", "value", "slope", "intercept", "period")
        return tuple(np.asarray(getattr(t, k, np.nan)).tobytes() for k in fields)

    width = track.lane_width_table
    return (
        track.name,
        track.closed,
        (track.x0, track.y0, track.psi0, track.length),
        tuple(track.segments),
        table(track.curvature_table),
        None if width is None else table(width),
        repr(track._width_points),
    )


@pytest.fixture(scope="session")
def track():
    """The paper's 1200 m lap, built once for the whole run (``paper_track()``; the shipped
    ``data/track.json`` that ``load_track()`` reads is the same track, field for field:
    ``road/test_track.py``). Shared, so no test may change it: checked at the end of the run."""
    from lmpcil.road import paper_track  # here, not at the top: tests/mpc runs with it blocked

    shared = paper_track()
    before = _fingerprint(shared)
    yield shared
    assert _fingerprint(shared) == before, "a test changed the shared `track` fixture"


@pytest.fixture(scope="session")
def bc_run(tmp_path_factory):
    """One `lmpcil train` run directory (BC, quick, 1 epoch, lap 1, validated on lap 9 of the
    shipped D1), trained once for the whole run. Read-only: a test that changes a run copies
    it first."""
    from lmpcil.cli import main  # here, not at the top: tests/mpc runs with the rest blocked
    from lmpcil.human import SHIPPED_DEMOS

    out = tmp_path_factory.mktemp("bc_run") / "run"
    rc = main(
        [
            "train", "--experiment", "bc", "--quick", "--epochs", "1", "--laps", "1",
            "--val-laps", "9", "--data", str(SHIPPED_DEMOS / "D1"), "--out", str(out),
            "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    return out


#: The suite's helper modules (``_gradcheck``, ``_isolation``, ...) are imported by the tests,
#: never collected: ``_isolation`` blocks imports when it is imported, and ``--doctest-modules``
#: (pyproject) would import every ``.py`` file it collects.
collect_ignore_glob = ["_*.py", "*/_*.py"]
