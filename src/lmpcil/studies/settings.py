"""What an experiment is: its name, the parameters it learns, its sizes, and the laps it uses."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Real
from typing import Any

from ..errors import InvalidInputError
from ..learning import GRADIENT_MODES, TrainConfig
from ..mpc.validate import check_count, check_number
from ..vehicle import PLANTS
from .experiments import D1_PARAMS, D2_PARAMS, Experiment, get_experiment, names

#: The experiments' names, derived from the registry
#: :data:`lmpcil.studies.experiments.EXPERIMENTS`.
EXPERIMENTS = names()

#: The study's closed-loop training (the values of the reproduction's results): the
#: trainer's :class:`~lmpcil.learning.TrainConfig` with the study's four values where they
#: differ from the trainer's defaults (20 epochs, rate 0.05, the plant's gradient, no
#: decay). :class:`ExperimentSettings` takes the default of every field it shares with
#: ``TrainConfig`` from here, and :meth:`ExperimentSettings.train_config` starts from it.
STUDY_TRAINING = TrainConfig(epochs=8, lr=0.1, gradient="model", lr_decay=0.85)


@dataclass(frozen=True)
class ExperimentSettings:
    """Sizes of one experiment run (the paper's values where it gives them).

    The fields the closed-loop trainer reads (``epochs``, ``lr``, ``lr_decay``,
    ``batch_size``, ``window_s``, ``t_start_s``, ``max_batches_per_epoch``, ``gradient``,
    ``seed``) default to :data:`STUDY_TRAINING`'s and reach the trainer through
    :meth:`train_config`; the others are the experiment's own (the windows' stride, the
    validation windows, the SL and BC starts, the networks' rates, the training car).
    """

    epochs: int = STUDY_TRAINING.epochs
    lr: float = STUDY_TRAINING.lr
    lr_mlp: float = 3e-3
    lr_decay: float = STUDY_TRAINING.lr_decay
    batch_size: int = STUDY_TRAINING.batch_size
    window_s: float = STUDY_TRAINING.window_s
    t_start_s: float = STUDY_TRAINING.t_start_s
    stride_s: float = 5.0
    max_batches_per_epoch: int | None = STUDY_TRAINING.max_batches_per_epoch
    val_windows: int = 5
    sl_epochs: int = 400
    gradient: str = STUDY_TRAINING.gradient
    seed: int = STUDY_TRAINING.seed
    eval_laps: bool = True
    lr_bc: float = 3e-3
    bc_epochs: int = 1500
    train_plant: str = "commonroad"

    def __post_init__(self) -> None:
        for name, least in _COUNTS.items():
            check_count(getattr(self, name), name, least, what=_WHY.get(name, ""))
        if self.max_batches_per_epoch is not None:
            _as_stated(
                check_count,
                self.max_batches_per_epoch,
                "max_batches_per_epoch",
                "None or an integer >= 1",
                least=1,
            )
        for name, bounds in _REALS.items():
            _as_stated(check_number, getattr(self, name), name, _real_bound(**bounds), **bounds)
        if not self.t_start_s < self.window_s:
            raise InvalidInputError(
                f"t_start_s must be smaller than window_s (the loss is measured after "
                f"t_start_s in each window), got t_start_s={self.t_start_s!r}, "
                f"window_s={self.window_s!r}"
            )
        if not isinstance(self.eval_laps, bool):
            raise InvalidInputError(f"eval_laps must be True or False, got {self.eval_laps!r}")
        if self.gradient not in GRADIENTS:
            raise InvalidInputError(f"gradient must be one of {GRADIENTS}, got {self.gradient!r}")
        if self.train_plant not in PLANTS:
            raise InvalidInputError(
                f"train_plant must be one of {PLANTS}, got {self.train_plant!r}"
            )
        if self.train_plant.startswith("commonroad") and self.gradient != "model":
            raise InvalidInputError(
                "training on the CommonRoad car needs gradient='model' (it is not differentiable)"
            )

    @classmethod
    def quick(cls) -> ExperimentSettings:
        """Reduced sizes for the README's main job (minutes on 2 cores)."""
        return cls(
            epochs=4,
            stride_s=10.0,
            max_batches_per_epoch=3,
            val_windows=5,
            sl_epochs=300,
            eval_laps=False,
            bc_epochs=600,
        )

    def base_lr(self, kind: str | Experiment) -> float:
        """The learning rate of experiment ``kind`` before any search (BC: its supervised
        rate): the field its :attr:`~lmpcil.studies.experiments.Experiment.lr` names."""
        rates = {"mpc": self.lr, "mlp": self.lr_mlp, "bc": self.lr_bc}
        return rates[get_experiment(kind).lr]

    def train_config(self, **changes) -> TrainConfig:
        """The trainer's config of these settings (:meth:`TrainConfig.from_settings` from
        :data:`STUDY_TRAINING`): every field they share, then ``changes`` (a run's rate,
        no closed-loop epochs for BC alone).

        >>> ExperimentSettings.quick().train_config(lr=0.02).epochs
        4
        """
        return TrainConfig.from_settings(self, base=STUDY_TRAINING, **changes)


#: The most laps one lap text (``parse_laps``) may name, ranges and lists together: a bound
#: far above any dataset (D1 and D2 hold 10 laps each), checked before a range is expanded,
#: so that ``"1-200000000"`` is refused at once instead of filling the memory.
MAX_LAPS = 1000

_LAP_PART = re.compile(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?")
_LAP_FORM = "lap numbers from 1, as '3', '1-2' or '9,10' (ranges 'a-b' with a <= b)"


def parse_laps(text: str) -> list[int]:
    """``"1-2"`` -> [1, 2]; ``"9,10"`` -> [9, 10]; ``"3"`` -> [3].

    Raises :class:`InvalidInputError` naming ``text`` and the expected form for malformed text
    (``"a-b"``, ``"3-1"``, ``"0"``, ``"-2"``, ``""``), a lap named twice, or more than
    :data:`MAX_LAPS` laps in all (checked before any range is expanded).
    """
    out: list[int] = []
    raw = str(text)
    shown = raw if len(raw) <= 60 else raw[:57] + "..."
    for part in raw.split(","):
        m = _LAP_PART.fullmatch(part)
        try:
            a = int(m.group(1)) if m else 0
            b = int(m.group(2)) if m and m.group(2) is not None else a
        except ValueError:  # more digits than Python converts
            m = None
        if m is None:
            raise InvalidInputError(
                f"laps {shown!r}: cannot read {part.strip()[:40]!r}; expected {_LAP_FORM}"
            )
        if a < 1:
            raise InvalidInputError(
                f"laps {shown!r}: lap {a} does not exist, laps are numbered from 1; "
                f"expected {_LAP_FORM}"
            )
        if b < a:
            raise InvalidInputError(
                f"laps {shown!r}: the range {part.strip()!r} ends before it starts; "
                f"expected {_LAP_FORM}"
            )
        if len(out) + (b - a + 1) > MAX_LAPS:
            raise InvalidInputError(
                f"laps {shown!r} name {len(out) + (b - a + 1)} or more laps, more than "
                f"MAX_LAPS = {MAX_LAPS}; a dataset holds far fewer (D1 and D2: 1-10)"
            )
        out.extend(range(a, b + 1))
    repeated = sorted({n for n in out if out.count(n) > 1})
    if repeated:
        raise InvalidInputError(f"laps {shown!r} name lap(s) {repeated} more than once")
    return out


def check_laps(
    train_laps: list[int],
    val_laps: list[int],
    allow_overlap: bool = False,
    dataset=None,
    hint: str = "choose other laps, or allow_overlap=True (lmpcil train --allow-overlap) to "
    "train on them anyway",
) -> None:
    """Refuse training laps that are also validation laps (the epoch selection would then
    see the training data), naming the laps in both, unless ``allow_overlap``; with
    ``dataset``, also refuse laps it does not hold (:func:`select_laps`'s message)."""
    if dataset is not None:
        select_laps(dataset, list(train_laps))
        select_laps(dataset, list(val_laps))
    both = sorted(set(train_laps) & set(val_laps))
    if both and not allow_overlap:
        where = "" if dataset is None else f" of dataset {dataset.name}"
        raise InvalidInputError(
            f"lap(s) {both}{where} are both training laps {list(train_laps)} and validation "
            f"laps {list(val_laps)}; validation must be held out: {hint}"
        )


def select_laps(dataset, numbers: list[int]):
    """The laps of ``dataset`` with these numbers (error naming the missing ones)."""
    by_num = {lap.number: lap for lap in dataset.laps}
    missing = [n for n in numbers if n not in by_num]
    if missing:
        raise InvalidInputError(
            f"dataset {dataset.name} has no lap(s) {missing}; it has {sorted(by_num)}"
        )
    return [by_num[n] for n in numbers]


#: The closed-loop gradient modes (:data:`lmpcil.learning.rollout.GRADIENT_MODES`).
GRADIENTS = GRADIENT_MODES  # the trainer's, one source

#: The integer fields of :class:`ExperimentSettings` and their least value (``epochs`` >= 1:
#: zero epochs would report the untrained parameters as learned, :data:`_WHY`; ``sl_epochs``
#: 0 skips the supervised start).
_COUNTS = {
    "epochs": 1,
    "batch_size": 1,
    "val_windows": 1,
    "sl_epochs": 0,
    "seed": 0,
    "bc_epochs": 1,
}
#: Why a count has its bound, appended to its error (:func:`~lmpcil.mpc.validate.check_count`'s
#: ``what``).
_WHY = {"epochs": "no training epoch would report the untrained weights as learned"}
#: The real fields and their bounds (:func:`~lmpcil.mpc.validate.check_number`'s keywords);
#: every one must be finite.
_REALS: dict[str, dict[str, Any]] = {
    "lr": {"low": 0.0, "open_low": True},
    "lr_mlp": {"low": 0.0, "open_low": True},
    "lr_bc": {"low": 0.0, "open_low": True},
    "lr_decay": {"low": 0.0, "high": 1.0, "open_low": True},
    "window_s": {"low": 0.0, "open_low": True},
    "t_start_s": {"low": 0.0},
    "stride_s": {"low": 0.0, "open_low": True},
}


def _real_bound(low: float, high: float | None = None, open_low: bool = False) -> str:
    """The bound of a real field in words: ``"a finite number > 0 and <= 1"``."""
    side = ">" if open_low else ">="
    return f"a finite number {side} {low:g}" + ("" if high is None else f" and <= {high:g}")


def _as_stated(check: Callable[..., Any], value, name: str, must: str, **bounds) -> None:
    """``check(value, name, **bounds)``, a check of :mod:`lmpcil.mpc.validate`, with its error
    restated as ``"{name} must be {must}, got {value!r}"`` (the whole bound in one sentence).
    A value that is no plain real number (a string, a tensor) is refused too: the settings
    are stored as given and written to a run's JSON record."""
    try:
        if not isinstance(value, Real):
            raise InvalidInputError(f"{name} is not a real number")
        check(value, name, **bounds)
    except InvalidInputError:
        raise InvalidInputError(f"{name} must be {must}, got {value!r}") from None


#: The policies of the reproduction's tables, per dataset, and the metrics they report.
D1_POLICIES = ("human", "bc", "bc_bco", "bco", "mpc_bco", "sl_context", "mpc_bco_context")
D2_POLICIES = ("human", "sl", "bc", "bc_bco", "mpc_bco")

METRIC_KEYS = (
    "imitation_sq",
    "imitation_rms_m",
    "safety_violations",
    "max_excursion_m",
    "comfort",
    "comfort_after_ts",
)
#: The reproduction's training lap pairs (Table 1).
TRAIN_PAIRS = ([1, 2], [3, 4], [5, 6], [7, 8])


__all__ = [
    "D1_POLICIES",
    "D2_POLICIES",
    "METRIC_KEYS",
    "TRAIN_PAIRS",
    "D1_PARAMS",
    "D2_PARAMS",
    "EXPERIMENTS",
    "ExperimentSettings",
    "GRADIENTS",
    "MAX_LAPS",
    "STUDY_TRAINING",
    "check_laps",
    "parse_laps",
    "select_laps",
]
