"""CommonRoad's parameter sets read once: each copy equals a fresh read field for field, and a
change to one copy reaches neither the cache nor another copy."""

from __future__ import annotations

import pytest

pytest.importorskip("vehiclemodels")

from vehiclemodels.vehicle_parameters import setup_vehicle_parameters  # noqa: E402

from lmpcil.vehicle._parameter_sets import commonroad_parameters  # noqa: E402


def _fields(obj, prefix=""):
    """Every leaf attribute of a parameter set as ``{dotted name: value}``."""
    out = {}
    for name, value in vars(obj).items():
        if hasattr(value, "__dict__"):
            out.update(_fields(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


@pytest.mark.parametrize("vehicle_id", [1, 2, 3])
def test_a_copy_equals_a_fresh_read(vehicle_id):
    fresh = _fields(setup_vehicle_parameters(vehicle_id=vehicle_id))
    got = _fields(commonroad_parameters(vehicle_id))
    assert len(fresh) > 50 and got == fresh


def test_copies_are_independent():
    a = commonroad_parameters(1)
    a.m = -1.0
    a.tire.p_ky1 = 0.0
    b = commonroad_parameters(1)
    assert b.m == setup_vehicle_parameters(vehicle_id=1).m > 0
    assert b.tire.p_ky1 != 0.0
    assert commonroad_parameters(2).m != b.m  # another set, not the first one's copy
