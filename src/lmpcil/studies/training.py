"""Training one experiment: the policy of each kind, MPC-BCO or a baseline, on demonstration
laps."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from ..errors import InvalidInputError, UnknownOptionError
from ..learning import (
    ContextHead,
    IndirectHead,
    StiffnessScaleHead,
    Trainer,
    fit_bc,
    pretrain_indirect,
)
from ..paper import DT
from ..vehicle import (
    CommonRoadBatch,
    FrenetBicycle,
    MultiBodyBatch,
    VehicleParams,
    make_plant,
)
from ..vehicle.plant import check_plant, describe_record
from ..vehicle.resolve import resolve_mpc_model, resolve_plant
from .evaluation import _windows, learned_values
from .experiments import SL_TARGETS, get_experiment, sl_targets
from .settings import (
    EXPERIMENTS,  # noqa: F401 (imported from here by studies.runs)
    ExperimentSettings,
    check_laps,
    select_laps,
)


def make_policy(
    kind: str,
    track,
    lane_width: float,
    vehicle: VehicleParams,
    seed: int = 0,
    learn_stiffness: bool = False,
):
    """A fresh policy for ``kind`` in :data:`EXPERIMENTS`
    (:meth:`lmpcil.studies.experiments.Experiment.make_policy`)."""
    return get_experiment(kind).make_policy(track, lane_width, vehicle, seed, learn_stiffness)


def _samples(laps) -> tuple[torch.Tensor, torch.Tensor]:
    """Every demonstrated ``(x_k, u_k)`` pair of ``laps``: states (M, 6), steering rates (M,)."""
    xs = [torch.as_tensor(lap.states[:-1], dtype=torch.float64) for lap in laps]
    us = [torch.as_tensor(lap["steering_rate"][:-1], dtype=torch.float64) for lap in laps]
    return torch.cat(xs), torch.cat(us)


def train_experiment(
    kind: str,
    dataset,
    train_laps: list[int],
    val_laps: list[int],
    settings: ExperimentSettings,
    track,
    progress: bool = True,
    policy=None,
    pretrain: bool = True,
    lr: float | None = None,
    bc_lr: float | None = None,
    allow_overlap: bool = False,
    plant=None,
    mpc_model=None,
    learn_stiffness: bool = False,
    static_lr: float | None = None,
) -> dict:
    """Train one experiment; returns a dict with the policy, history and timing.

    ``lr``: the learning rate (default :meth:`ExperimentSettings.base_lr`); for ``"bc"`` it is
    the supervised rate, for ``"bc-bco"`` the closed-loop one (its BC start uses ``bc_lr``,
    default ``settings.lr_bc``). ``"bc"`` has no closed-loop epochs: its history holds the
    validation loss of the cloned policy only. The closed loop runs on ``plant``: None (the
    default) for ``settings.train_plant``; else a :class:`~lmpcil.vehicle.Plant` object (a car
    of the user's own, ``docs/own-plant.md``) or what
    :func:`~lmpcil.vehicle.resolve_plant` takes (a plant's name, ``"auto"``: the car the
    dataset's ``meta.json`` names, a car file). The result's ``"train_plant"`` is the plant's
    name (``describe()["name"]``) and ``"train_plant_record"`` its whole ``describe()``.

    ``mpc_model``: the parameters of the MPC's model (and of the model gradient's), what
    :func:`~lmpcil.vehicle.resolve_mpc_model` takes: None or ``"paper"`` (``VehicleParams()``,
    the reproduction's), ``"auto"`` (the known car the dataset's ``meta.json`` names), a car
    file (``lmpcil identify``), a :class:`~lmpcil.vehicle.Car` or a ``VehicleParams``. The
    result's ``"mpc_model"`` is its record. A ``policy`` given keeps its own MPC, which must be
    of these parameters. ``learn_stiffness``: MPC-BCO learns the model term
    ``stiffness_scale`` (both cornering stiffnesses' factor) with the cost
    (:class:`~lmpcil.learning.StiffnessScaleHead`; a fresh policy only). ``static_lr``: the
    closed-loop rate of the head's static weights in a parameter group of their own
    (:attr:`~lmpcil.learning.TrainConfig.static_lr`; default: the base rate of the
    experiment's :attr:`~lmpcil.studies.experiments.Experiment.static_lr_from`, or ``lr`` for
    all when it has none); recorded as ``"static_lr"``.

    Raises :class:`InvalidInputError` when a lap of ``train_laps`` is also in ``val_laps``
    (the validation would see the training data), unless ``allow_overlap``, or when the
    dataset has no lap of that number (:func:`~lmpcil.studies.settings.check_laps`).
    """
    from ..human import check_dataset_track

    if not isinstance(settings, ExperimentSettings):
        raise InvalidInputError(
            f"settings must be an ExperimentSettings, got {type(settings).__name__}"
        )
    exp = get_experiment(kind)  # an unknown name is refused before anything runs
    check_laps(train_laps, val_laps, allow_overlap=allow_overlap, dataset=dataset)
    check_dataset_track(dataset, track)
    meta = getattr(dataset, "meta", None)
    vehicle, model_record = _mpc_model(policy, mpc_model, meta, learn_stiffness)
    plant, plant_name = _training_plant(plant, settings, track, meta)
    w = dataset.lane_width
    tr = select_laps(dataset, train_laps)
    va = select_laps(dataset, val_laps)
    x0, d_ref, _ = _windows(tr, settings, track)
    # Model selection uses every window of the held-out laps (5 random windows, as reported
    # in Table 2, are too few to rank epochs); evaluate() reports the paper's 5 windows.
    vx0, vd, _ = _windows(va, settings, track)
    policy = policy or make_policy(kind, track, w, vehicle, settings.seed, learn_stiffness)
    lr = settings.base_lr(kind) if lr is None else float(lr)
    out: dict = {"kind": kind, "lr": lr, "train_plant": plant_name, "mpc_model": model_record}
    if learn_stiffness or isinstance(getattr(policy, "head", None), StiffnessScaleHead):
        out["learn_stiffness"] = True  # what the policy learns (save_run records it)
    if exp.sl_target is not None and settings.sl_epochs > 0 and pretrain:
        head = getattr(policy.head, "inner", policy.head)  # under a learned stiffness scale
        out["sl_loss"] = supervised_pretrain(head, tr, settings, track, exp.sl_target)
        out["sl_state"] = {k: v.clone() for k, v in policy.head.state_dict().items()}
    if exp.bc_start and pretrain:
        first = lr if not exp.closed_loop else (settings.lr_bc if bc_lr is None else float(bc_lr))
        out["bc"] = _bc_start(policy, tr, va, settings, first)
    if static_lr is None and exp.static_lr_from is not None:
        static_lr = settings.base_lr(exp.static_lr_from)  # its own group, at D1's static rate
    if static_lr is not None:
        out["static_lr"] = float(static_lr)
    epochs = settings.epochs if exp.closed_loop else 0
    cfg = settings.train_config(lr=lr, epochs=epochs, static_lr=out.get("static_lr"))
    trainer = Trainer(policy, plant, cfg, FrenetBicycle(vehicle, track))
    t0 = time.perf_counter()
    hist = trainer.train(x0, d_ref, vx0, vd, progress=progress)
    out.update(
        policy=policy,
        history=hist,
        wall_s=time.perf_counter() - t0,
        seconds_per_step=float(np.median(hist.step_seconds)) if hist.step_seconds else None,
        train_windows=int(x0.shape[0]),
        learned=learned_values(policy),
        val_loss=hist.val_loss[hist.best_epoch],
        train_plant_record=describe_record(plant),
    )
    return out


def _training_plant(plant, settings: ExperimentSettings, track, meta):
    """``(plant, name)`` of :func:`train_experiment`'s closed loop: the settings' built-in
    plant for None (checked by the settings), else what
    :func:`~lmpcil.vehicle.resolve_plant` takes, checked for the loop's 0.1 s and, for the
    CommonRoad car, the model's gradient."""
    car = VehicleParams()  # the Pacejka plant's car when named (not the MPC's model)
    if plant is None:
        return make_plant(settings.train_plant, track, car), settings.train_plant
    plant = resolve_plant(plant, track, meta=meta, params=car)
    name = describe_record(check_plant(plant, dt=DT))["name"]
    if isinstance(plant, MultiBodyBatch | CommonRoadBatch) and settings.gradient != "model":
        raise InvalidInputError(
            "training on the CommonRoad car needs gradient='model' (it is not differentiable)"
        )
    return plant, name


def _mpc_model(policy, mpc_model, meta, learn_stiffness: bool) -> tuple[VehicleParams, dict]:
    """The MPC model of :func:`train_experiment` (:func:`~lmpcil.vehicle.resolve_mpc_model`):
    a given MPC policy keeps its own, and must be of ``mpc_model`` when both are given."""
    if learn_stiffness and policy is not None:
        if not isinstance(getattr(policy, "head", None), StiffnessScaleHead):
            raise InvalidInputError(
                "learn_stiffness=True with a policy that has no learned stiffness scale: pass "
                "no policy (one is built with it), or one of make_policy(..., learn_stiffness=True)"
            )
    own = getattr(getattr(policy, "mpc", None), "vehicle", None)
    if mpc_model is None and own is not None:
        mpc_model = own
    vehicle, record = resolve_mpc_model(mpc_model, meta=meta)
    if own is not None and own != vehicle:
        raise InvalidInputError(
            f"the policy's MPC model is not mpc_model ({record['name']!r}); build the "
            "policy with those VehicleParams, or leave mpc_model out to keep its own"
        )
    return vehicle, record


def _bc_start(policy, train, held_out, settings: ExperimentSettings, lr: float) -> dict:
    """Behaviour cloning of ``policy`` on the demonstrated inputs of the ``train`` laps at
    rate ``lr`` (the best epoch on the ``held_out`` laps kept); its summary for the run."""
    bc = fit_bc(
        policy,
        *_samples(train),
        *_samples(held_out),
        epochs=settings.bc_epochs,
        lr=lr,
        seed=settings.seed,
    )
    return {
        "lr": lr,
        "train_loss_final": bc.train_loss[bc.best_epoch],
        "held_out_loss": bc.best_held_out,
        "best_epoch": bc.best_epoch,
        "epochs": settings.bc_epochs,
    }


#: Factors of the base learning rate tried by the searches of :func:`reproduce`.
LR_FACTORS = (1 / 3, 1.0, 3.0)


#: The experiments whose head is pretrained by SL, and what its target is: ``"end"``, the
#: demonstrated ``d`` 2 s ahead (D2's terminal target ``dbar_N``), ``"mean"``, its mean over
#: the next 2 s (D1's reference ``dbar``, tracked at every stage of the horizon), or
#: ``"ahead"``, its mean 2-3 s ahead, or ``"here"``, the offset at the input's station (a
#: per-stage reference: the head is read at each stage's predicted station).
SL_TARGET = sl_targets()  # derived from lmpcil.studies.experiments.EXPERIMENTS
INDIRECT = tuple(SL_TARGET)


def supervised_pretrain(
    head: IndirectHead | ContextHead,
    laps,
    settings: ExperimentSettings,
    track,
    target: str = "end",
):
    """SL of an indirect controller on 2 s windows (input: curvature ahead at the start;
    target: ``d`` at the end, ``target="end"``, its mean over the window after the start,
    ``"mean"``, its mean 2-3 s ahead of the car, ``"ahead"``, on 3 s windows, or the offset at
    the start itself, ``"here"``, for a head read at each stage's predicted station); returns
    the loss history."""
    if target not in SL_TARGETS:
        raise UnknownOptionError(
            f"unknown SL target {target!r}; expected one of {', '.join(SL_TARGETS)}"
        )
    # 2 s windows, 3 s for "ahead" (the window's start is unused here: t_start_s is moved
    # inside the window)
    short = replace(settings, window_s=3.0 if target == "ahead" else 2.0, t_start_s=0.0)
    _, _, items = _windows(laps, short, track, stride_s=0.5)
    chi = torch.stack([it["kappa_ahead"][0] for it in items])
    if target == "end":
        target_d = torch.stack([it["d"][-1] for it in items])
    elif target == "ahead":  # the mean offset 2-3 s ahead of the car
        first = round(2.0 / DT)
        target_d = torch.stack([it["d"][first:].mean() for it in items])
    elif target == "here":  # the offset at the station whose curvature ahead is the input
        target_d = torch.stack([it["d"][0] for it in items])
    else:
        target_d = torch.stack([it["d"][1:].mean() for it in items])
    return pretrain_indirect(head, chi, target_d, epochs=settings.sl_epochs, seed=settings.seed)


__all__ = [
    "INDIRECT",
    "LR_FACTORS",
    "SL_TARGET",
    "make_policy",
    "supervised_pretrain",
    "train_experiment",
]
