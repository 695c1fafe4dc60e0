"""What an experiment is: its name, the parameters it learns, its sizes, and the laps it uses."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from numbers import Integral, Real

from ..errors import InvalidInputError
from ..vehicle import PLANTS
from .experiments import D1_PARAMS, D2_PARAMS, Experiment, get_experiment, names

#: The experiments' names, derived from the registry
#: :data:`lmpcil.studies.experiments.EXPERIMENTS`.
EXPERIMENTS = names()


@dataclass(frozen=True)
class ExperimentSettings:
    """Sizes of one experiment run (the paper's values where it gives them)."""

    epochs: int = 8
    lr: float = 0.1
    lr_mlp: float = 3e-3
    lr_decay: float = 0.85
    batch_size: int = 10
    window_s: float = 10.0
    t_start_s: float = 5.0
    stride_s: float = 5.0
    max_batches_per_epoch: int | None = None
    val_windows: int = 5
    sl_epochs: int = 400
    gradient: str = "model"
    seed: int = 0
    eval_laps: bool = True
    lr_bc: float = 3e-3
    bc_epochs: int = 1500
    train_plant: str = "commonroad"

    def __post_init__(self) -> None:
        for name, least in _COUNTS.items():
            _check_count(name, getattr(self, name), least)
        if self.max_batches_per_epoch is not None:
            _check_count("max_batches_per_epoch", self.max_batches_per_epoch, 1, "None or ")
        for name, (low, high, open_low) in _REALS.items():
            _check_real(name, getattr(self, name), low, high, open_low)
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
GRADIENTS = ("plant", "model")

#: The integer fields of :class:`ExperimentSettings` and their least value (``epochs`` >= 1:
#: zero epochs would report the untrained parameters as learned; ``sl_epochs`` 0 skips the
#: supervised start).
_COUNTS = {
    "epochs": 1,
    "batch_size": 1,
    "val_windows": 1,
    "sl_epochs": 0,
    "seed": 0,
    "bc_epochs": 1,
}
#: The real fields: ``(lower, upper, lower excluded)``; every one must be finite.
_REALS = {
    "lr": (0.0, math.inf, True),
    "lr_mlp": (0.0, math.inf, True),
    "lr_bc": (0.0, math.inf, True),
    "lr_decay": (0.0, 1.0, True),
    "window_s": (0.0, math.inf, True),
    "t_start_s": (0.0, math.inf, False),
    "stride_s": (0.0, math.inf, True),
}


def _check_count(name: str, value, least: int, also: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < least:
        raise InvalidInputError(
            f"{name} must be {also}an integer >= {least}, got {value!r}"
            + (
                " (no training epoch would report the untrained weights as learned)"
                if name == "epochs" and isinstance(value, Integral) and not isinstance(value, bool)
                else ""
            )
        )


def _check_real(name: str, value, low: float, high: float, open_low: bool) -> None:
    ok = not isinstance(value, bool) and isinstance(value, Real)
    if ok:
        x = float(value)
        ok = math.isfinite(x) and (x > low if open_low else x >= low) and x <= high
    if not ok:
        side = ">" if open_low else ">="
        bound = f"a finite number {side} {low:g}" + (
            "" if high == math.inf else f" and <= {high:g}"
        )
        raise InvalidInputError(f"{name} must be {bound}, got {value!r}")


#: The policies of the reproduction's tables, per dataset, and the metrics they report.
D1_POLICIES = ("human", "bc", "bc_bco", "bco", "mpc_bco", "sl_context", "mpc_bco_context")
D2_POLICIES = ("human", "sl", "mpc_bco")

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
    "check_laps",
    "parse_laps",
    "select_laps",
]
