"""Helper of the warm-step tests (``tests/mpc/test_warm_step.py``,
``tests/problems/test_warm_step_lane.py``): which calls the warm step answered."""

from __future__ import annotations

import lmpcil.mpc.warm_step as warm_module


def served(monkeypatch) -> list[bool]:
    """A list that receives, per layer call, whether the warm step answered it (True) or left
    it to the general path (False)."""
    calls: list[bool] = []
    inner = warm_module.warm_step

    def counted(*args):
        out = inner(*args)
        calls.append(out is not None)
        return out

    monkeypatch.setattr("lmpcil.mpc.layer.warm_step", counted)
    return calls
