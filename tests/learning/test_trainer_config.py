"""``TrainConfig.from_settings``: the one mapping from a study's settings to the trainer's
config (fields of the same name taken, the rest from ``base``, then the changes)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import pytest

from lmpcil.errors import InvalidInputError
from lmpcil.learning import TrainConfig


@dataclass(frozen=True)
class _Sizes:
    lr: float = 0.2
    seed: int = 3
    stride_s: float = 5.0  # not a TrainConfig field: ignored


def test_fields_of_the_same_name_are_taken_the_rest_from_base():
    cfg = TrainConfig.from_settings(_Sizes())
    assert asdict(cfg) == {**asdict(TrainConfig()), "lr": 0.2, "seed": 3}
    base = TrainConfig(epochs=8, gradient="model", lr_decay=0.85)
    cfg = TrainConfig.from_settings(_Sizes(), base=base, epochs=2, lr=0.01)
    assert asdict(cfg) == {**asdict(base), "lr": 0.01, "seed": 3, "epochs": 2}
    assert base.epochs == 8 and base.lr == 0.05  # base itself is left as it was


@pytest.mark.parametrize("settings", [{"lr": 0.1}, _Sizes, None])
def test_settings_that_are_no_dataclass_instance_are_refused(settings):
    with pytest.raises(InvalidInputError, match="settings must be a dataclass instance"):
        TrainConfig.from_settings(settings)


def test_a_change_that_is_no_field_is_refused():
    with pytest.raises(InvalidInputError, match=r"\['stride_s'\] are not TrainConfig fields"):
        TrainConfig.from_settings(_Sizes(), stride_s=1.0)
