"""What an experiment is: its name, the parameters it learns, its sizes, and the laps it uses."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InvalidInputError
from ..paper import D1_FIXED, D1_LEARNABLE, D2_FIXED, D2_LEARNABLE
from ..problems.lane_keeping import LaneKeepingParametrization
from ..vehicle import PLANTS

EXPERIMENTS = ("d1-static", "d1-indirect", "d2-indirect", "bco", "bc", "bc-bco")


D1_PARAMS = LaneKeepingParametrization(learnable=D1_LEARNABLE, fixed=dict(D1_FIXED))


D2_PARAMS = LaneKeepingParametrization(learnable=D2_LEARNABLE, fixed=dict(D2_FIXED))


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

    def base_lr(self, kind: str) -> float:
        """The learning rate of ``kind`` before any search (BC: its supervised rate)."""
        if kind == "bc":
            return self.lr_bc
        return self.lr_mlp if kind in ("bco", "bc-bco", "d2-indirect", "d1-indirect") else self.lr


def parse_laps(text: str) -> list[int]:
    """``"1-2"`` -> [1, 2]; ``"9,10"`` -> [9, 10]; ``"3"`` -> [3]."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            if "-" in part:
                a, b = (int(v) for v in part.split("-"))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
    except ValueError as exc:
        raise InvalidInputError(f"laps must look like '1-2' or '9,10', got {text!r}") from exc
    return out


def select_laps(dataset, numbers: list[int]):
    """The laps of ``dataset`` with these numbers (error naming the missing ones)."""
    by_num = {lap.number: lap for lap in dataset.laps}
    missing = [n for n in numbers if n not in by_num]
    if missing:
        raise InvalidInputError(
            f"dataset {dataset.name} has no lap(s) {missing}; it has {sorted(by_num)}"
        )
    return [by_num[n] for n in numbers]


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
    "parse_laps",
    "select_laps",
]
