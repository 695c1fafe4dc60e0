"""The resolved settings of every experiment, pinned: the values each run of
:data:`lmpcil.studies.experiments.EXPERIMENTS` trains with (the trainer's
:class:`~lmpcil.learning.TrainConfig`, the BC start, the SL start, the base learning rate) for
the full and the quick sizes, written out as literals so that a default moved anywhere (in
``TrainConfig``, in ``ExperimentSettings``, in the study's training defaults) shows here. Fast:
the training itself is stubbed out at the point where it would start."""

from __future__ import annotations

from dataclasses import asdict, fields
from types import SimpleNamespace

import pytest
import torch

from lmpcil.learning import TrainConfig
from lmpcil.studies import training
from lmpcil.studies.compare import CompareSettings
from lmpcil.studies.experiments import EXPERIMENTS
from lmpcil.studies.settings import STUDY_TRAINING, ExperimentSettings

FULL = {
    "epochs": 8,
    "lr": 0.1,
    "lr_mlp": 0.003,
    "lr_decay": 0.85,
    "batch_size": 10,
    "window_s": 10.0,
    "t_start_s": 5.0,
    "stride_s": 5.0,
    "max_batches_per_epoch": None,
    "val_windows": 5,
    "sl_epochs": 400,
    "gradient": "model",
    "seed": 0,
    "eval_laps": True,
    "lr_bc": 0.003,
    "bc_epochs": 1500,
    "train_plant": "commonroad",
}
QUICK = {
    **FULL,
    "epochs": 4,
    "stride_s": 10.0,
    "max_batches_per_epoch": 3,
    "sl_epochs": 300,
    "eval_laps": False,
    "bc_epochs": 600,
}

#: The trainer's config of a full run (the closed-loop epochs and the rate vary per run).
TRAIN_FULL = {
    "epochs": 8,
    "batch_size": 10,
    "lr": 0.1,
    "window_s": 10.0,
    "t_start_s": 5.0,
    "dt": 0.1,
    "gradient": "model",
    "seed": 0,
    "max_batches_per_epoch": None,
    "grad_clip": 10.0,
    "lr_decay": 0.85,
    "static_lr": None,
}
TRAIN_QUICK = {**TRAIN_FULL, "epochs": 4, "max_batches_per_epoch": 3}

#: name -> (base lr, closed-loop epochs of a full run or 0, BC start or None, SL target or None)
RUNS = {
    "d1-static": (0.1, True, False, None),
    "bco": (0.003, True, False, None),
    "bc": (0.003, False, True, None),
    "bc-bco": (0.003, True, True, None),
    "d2-indirect": (0.003, True, False, "end"),
    "d1-indirect": (0.003, True, False, "mean"),
    "d2-bc": (0.003, False, True, None),
    "d2-bc-bco": (0.003, True, True, None),
}


#: The static weights' own rate of a run (issue 35: D1's context controller, at D1's static
#: base rate); the others have none.
STATIC_LR = {"d1-indirect": 0.1}


class _Reached(Exception):
    pass


def _resolve(kind: str, settings: ExperimentSettings, monkeypatch, **kwargs) -> dict:
    """What ``train_experiment`` resolves for ``kind``: stubs record the BC and SL starts and
    the trainer's config, and stop the run where the closed loop would start."""
    import lmpcil.human

    rec: dict = {}

    def trainer(policy, plant, cfg, model=None):
        rec["train_config"] = asdict(cfg)
        raise _Reached

    def fit_bc(policy, *samples, epochs, lr, seed):
        rec["bc"] = {"epochs": epochs, "lr": lr, "seed": seed}
        return SimpleNamespace(train_loss=[0.0], best_epoch=0, best_held_out=0.0)

    def pretrain(head, laps, settings, track, target):
        rec["sl"] = {"target": target, "epochs": settings.sl_epochs, "seed": settings.seed}
        return []

    z = torch.zeros(2, 6, dtype=torch.float64)
    monkeypatch.setattr(training, "Trainer", trainer)
    monkeypatch.setattr(training, "fit_bc", fit_bc)
    monkeypatch.setattr(training, "supervised_pretrain", pretrain)
    monkeypatch.setattr(training, "_windows", lambda *a, **k: (z, torch.zeros(2, 101), []))
    monkeypatch.setattr(training, "_samples", lambda laps: (z, torch.zeros(2)))
    monkeypatch.setattr(training, "make_plant", lambda *a: None)
    monkeypatch.setattr(training, "FrenetBicycle", lambda *a: None)
    monkeypatch.setattr(lmpcil.human, "check_dataset_track", lambda ds, track: None)
    policy = SimpleNamespace(head=SimpleNamespace(state_dict=dict))
    laps = [SimpleNamespace(number=i) for i in range(1, 11)]
    ds = SimpleNamespace(name="D", lane_width=4.5, laps=laps)
    with pytest.raises(_Reached):
        training.train_experiment(
            kind, ds, [1, 2], [9], settings, None, progress=False, policy=policy, **kwargs
        )
    rec["base_lr"] = settings.base_lr(kind)
    return rec


def test_the_default_and_quick_settings_are_pinned():
    assert asdict(ExperimentSettings()) == FULL
    assert asdict(ExperimentSettings.quick()) == QUICK
    assert list(asdict(ExperimentSettings())) == list(FULL)  # the order of a run's record


@pytest.mark.parametrize("size", ["full", "quick"])
@pytest.mark.parametrize("kind", list(EXPERIMENTS))
def test_every_experiment_resolves_to_its_pinned_values(kind, size, monkeypatch):
    settings = ExperimentSettings() if size == "full" else ExperimentSettings.quick()
    sizes = QUICK if size == "quick" else FULL
    lr, closed_loop, bc_start, sl = RUNS[kind]
    want = {
        "train_config": {
            **(TRAIN_QUICK if size == "quick" else TRAIN_FULL),
            "lr": lr,
            "epochs": sizes["epochs"] if closed_loop else 0,
            # the context controller's static weights: their own group at D1's static rate
            "static_lr": STATIC_LR.get(kind),
        },
        "base_lr": lr,
    }
    if bc_start:
        want["bc"] = {"epochs": sizes["bc_epochs"], "lr": 0.003, "seed": 0}
    if sl is not None:
        want["sl"] = {"target": sl, "epochs": sizes["sl_epochs"], "seed": 0}
    assert _resolve(kind, settings, monkeypatch) == want


@pytest.mark.parametrize("kind", list(EXPERIMENTS))
def test_given_rates_override_the_base_rates(kind, monkeypatch):
    got = _resolve(kind, ExperimentSettings(), monkeypatch, lr=0.02, bc_lr=0.004)
    assert got["train_config"]["lr"] == 0.02
    if "bc" in got:  # BC alone trains at lr; BC + BCO starts at bc_lr
        assert got["bc"]["lr"] == (0.02 if kind in ("bc", "d2-bc") else 0.004)


def test_the_study_states_its_training_defaults_once():
    """Every field ``ExperimentSettings`` shares with ``TrainConfig`` takes its default from
    ``STUDY_TRAINING``, which differs from ``TrainConfig``'s defaults only where the study's
    do (epochs 8 / 20, lr 0.1 / 0.05, gradient "model" / "plant", lr_decay 0.85 / 1.0)."""
    shared = {f.name for f in fields(TrainConfig)} & {f.name for f in fields(ExperimentSettings)}
    assert shared == set(TRAIN_FULL) - {"dt", "grad_clip", "static_lr"}
    for name in shared:
        assert getattr(ExperimentSettings(), name) == getattr(STUDY_TRAINING, name)
    lib, study = asdict(TrainConfig()), asdict(STUDY_TRAINING)
    assert {k: (study[k], lib[k]) for k in lib if lib[k] != study[k]} == {
        "epochs": (8, 20),
        "lr": (0.1, 0.05),
        "gradient": ("model", "plant"),
        "lr_decay": (0.85, 1.0),
    }
    assert asdict(ExperimentSettings().train_config()) == TRAIN_FULL


def test_the_comparison_trains_with_its_pinned_config():
    assert asdict(CompareSettings().train_config(batch_size=10)) == {
        **TRAIN_FULL,
        "epochs": 1,
        "lr_decay": 1.0,
    }
    got = CompareSettings(lr=0.3, window_s=6.0, t_start_s=2.0, seed=4).train_config(7)
    assert (got.lr, got.window_s, got.t_start_s, got.seed, got.batch_size) == (0.3, 6.0, 2.0, 4, 7)
