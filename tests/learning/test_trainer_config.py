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


def test_static_weights_learn_in_a_group_of_their_own(track):
    """``static_lr``: a context head's static weights (``z``) at their own rate, its network
    at ``lr``; both decay; without it, one group at ``lr``. A static head is all ``z``."""
    import torch

    from lmpcil import QPMPC, VehicleParams
    from lmpcil.learning import ContextHead, MPCPolicyNet, StaticHead, Trainer
    from lmpcil.problems.lane_keeping import LaneKeepingConfig

    mpc = QPMPC(track, VehicleParams(), LaneKeepingConfig(lane_width=4.5))
    policy = MPCPolicyNet(ContextHead(4.5), mpc, track)
    one = Trainer(policy, None, TrainConfig(lr=1e-3)).optimizer.param_groups
    assert len(one) == 1 and one[0]["lr"] == 1e-3
    two = Trainer(policy, None, TrainConfig(lr=1e-3, static_lr=0.3)).optimizer.param_groups
    assert [g["lr"] for g in two] == [1e-3, 0.3]
    assert two[1]["params"] == [policy.head.z]
    assert sum(p.numel() for g in two for p in g["params"]) == sum(
        p.numel() for p in policy.parameters()
    )
    static = MPCPolicyNet(StaticHead(4.5), mpc, track)
    groups = Trainer(static, None, TrainConfig(lr=1e-3, static_lr=0.3)).optimizer.param_groups
    assert [g["lr"] for g in groups] == [0.3] and torch.is_tensor(groups[0]["params"][0])
