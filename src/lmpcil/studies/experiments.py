"""The experiments, each described once: one :class:`Experiment` record per experiment, in the
registry :data:`EXPERIMENTS`.

Every other table of experiments is derived from it: the names (``settings.EXPERIMENTS``, the
choices of ``lmpcil train --experiment``), the base learning rates
(``ExperimentSettings.base_lr``), the policies (``training.make_policy``), the supervised
targets (``training.SL_TARGET``), the runs of the reproduction (``reproduction.REPRO_RUNS``,
``SL_STARTS``), the report's labels (``report._NAMES``) and the metrics key of a trained run
(``cli._POLICY_KEY``). Adding an experiment is adding one record here (and, if it needs one, its
head to :mod:`lmpcil.learning`); ``tests/studies/test_experiments.py`` checks that every one is
reachable from the command line and named in the report.

>>> EXPERIMENTS["d1-indirect"].results_key, EXPERIMENTS["d1-indirect"].label
('mpc_bco_context', 'context MPC-BCO')
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from ..errors import InvalidInputError, UnknownOptionError
from ..learning import ContextHead, IndirectHead, MLPPolicy, MPCPolicyNet, StaticHead
from ..paper import D1_FIXED, D1_LEARNABLE, D2_FIXED, D2_LEARNABLE
from ..problems.lane_keeping import QPMPC, LaneKeepingConfig, LaneKeepingParametrization
from .margin import LANE_MARGIN

if TYPE_CHECKING:
    from torch import nn

#: D1's parametrization: the static cost ``W_d, W_th, W_dd, dbar`` learned, the rest fixed;
#: the lane rows shrunk by the model's measured one-step mismatch
#: (:data:`~lmpcil.studies.margin.LANE_MARGIN`).
D1_PARAMS = LaneKeepingParametrization(
    learnable=D1_LEARNABLE, fixed={**D1_FIXED, "lane_margin": LANE_MARGIN}
)
#: D2's parametrization: the terminal offset target ``dbar_N`` learned, the rest fixed (the
#: same lane margin).
D2_PARAMS = LaneKeepingParametrization(
    learnable=D2_LEARNABLE, fixed={**D2_FIXED, "lane_margin": LANE_MARGIN}
)

#: The learning-rate kinds of :attr:`Experiment.lr`: the :class:`ExperimentSettings` field each
#: reads (``"mpc"``: ``lr``, the MPC cost's rate; ``"mlp"``: ``lr_mlp``, a network's
#: closed-loop rate; ``"bc"``: ``lr_bc``, the supervised rate of behaviour cloning).
LR_KINDS = {"mpc": "lr", "mlp": "lr_mlp", "bc": "lr_bc"}
#: The datasets an experiment trains on.
DATASETS = ("D1", "D2")
#: The supervised targets of :func:`lmpcil.studies.training.supervised_pretrain`.
SL_TARGETS = ("end", "mean", "ahead", "here")


def _static_head(lane_width: float, seed: int):
    return StaticHead(lane_width)


def _context_head(lane_width: float, seed: int):
    return ContextHead(lane_width, seed=seed)


def _indirect_head(lane_width: float, seed: int):
    return IndirectHead(seed=seed)


@dataclass(frozen=True)
class Experiment:
    """One experiment: what it trains, on which data, with which rate, and under which keys
    its results are stored and shown.

    ``name``: the command line's name (``lmpcil train --experiment NAME``). ``dataset``:
    ``"D1"`` or ``"D2"`` (a name starting ``"d2"`` for D2, the rule of
    :func:`lmpcil.human.dataset_dir`). ``head``: ``(lane_width, seed) -> head`` of an MPC
    policy (:class:`~lmpcil.learning.MPCPolicyNet`), or None for a network that outputs the
    input itself (:class:`~lmpcil.learning.MLPPolicy`). ``params``: the MPC's parametrization
    (None without MPC). ``learned``: the names :func:`~lmpcil.studies.evaluation.learned_values`
    reports for its policy. ``lr``: its base learning rate, a key of :data:`LR_KINDS`.
    ``bc_start``: cloned first (BC); ``closed_loop``: closed-loop (BCO / MPC-BCO) epochs, after
    the start. ``sl_target``: the target of its supervised start (None: no such start),
    ``sl_key`` and ``sl_label`` that start's key in the reproduction and its label in the report.
    ``results_key``: its key in the reproduction's results; ``train_key``: the key of its
    policy's metrics in ``lmpcil train``'s run; ``label``: its name in the report. ``what``: one
    line for the command line's help. ``static_lr_from``: the experiment whose rate the head's
    static weights learn at, in a parameter group of their own (the rate the reproduction's
    search chose for it; ``lmpcil train``: its base rate); None: one rate for all.
    ``stage_reference``: its MPC declares one offset reference per stage of the horizon
    (``LaneKeepingConfig(stage_reference=True)``), which its head gives from the curvature
    ahead of each stage's predicted station: the head must answer a ``(B, K, 7)`` context
    with ``dbar`` ``(B, K, 1)``, as :class:`~lmpcil.learning.ContextHead` does (a static or
    indirect head is refused by the layer at its first call, naming the shape).
    """

    name: str
    dataset: str
    head: Callable[[float, int], nn.Module] | None
    params: LaneKeepingParametrization | None
    learned: tuple[str, ...]
    lr: Literal["mpc", "mlp", "bc"]
    results_key: str
    train_key: str
    label: str
    what: str
    bc_start: bool = False
    closed_loop: bool = True
    sl_target: Literal["end", "mean", "ahead", "here"] | None = None
    sl_key: str | None = None
    sl_label: str | None = None
    static_lr_from: str | None = None
    stage_reference: bool = False

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> InvalidInputError:
            return InvalidInputError(f"experiment {self.name!r}: {field} {why}")

        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(
                f"an experiment's name must be a non-empty string, got {self.name!r}"
            )
        if self.dataset not in DATASETS:
            raise bad("dataset", f"must be one of {DATASETS}, got {self.dataset!r}")
        if self.lr not in LR_KINDS:
            raise bad("lr", f"must be one of {tuple(LR_KINDS)}, got {self.lr!r}")
        if (self.head is None) != (self.params is None):
            raise bad(
                "head and params",
                "must be given together (an MPC policy) or both None (a network policy)",
            )
        if self.sl_target is not None and self.sl_target not in SL_TARGETS:
            raise bad("sl_target", f"must be None or one of {SL_TARGETS}, got {self.sl_target!r}")
        if (self.sl_target is None) != (self.sl_key is None) or (
            (self.sl_key is None) != (self.sl_label is None)
        ):
            raise bad(
                "sl_target, sl_key and sl_label",
                "must be given together (a supervised start) or all None",
            )
        if self.sl_target is not None and self.head is None:
            raise bad("sl_target", "needs an MPC head to pretrain (head is None)")
        if not isinstance(self.stage_reference, bool):
            raise bad("stage_reference", f"must be True or False, got {self.stage_reference!r}")
        if self.stage_reference and self.head is None:
            raise bad("stage_reference", "needs an MPC head (head is None)")
        if not (self.bc_start or self.closed_loop):
            raise bad("bc_start and closed_loop", "are both False: nothing would be trained")

    @property
    def is_mpc(self) -> bool:
        """An MPC policy (a head and a QP-MPC) rather than a network."""
        return self.head is not None

    def make_policy(
        self, track, lane_width: float, vehicle, seed: int = 0, learn_stiffness: bool = False
    ):
        """A fresh policy of this experiment: its head over a :class:`QPMPC` with its
        parametrization and the lane of ``lane_width``, or an :class:`MLPPolicy`.

        ``learn_stiffness``: the MPC's model term ``stiffness_scale`` learned too
        (:class:`~lmpcil.learning.StiffnessScaleHead`); an MPC experiment only."""
        if self.head is None:
            if learn_stiffness:
                raise InvalidInputError(
                    f"experiment {self.name!r} is a network without an MPC: it has no model "
                    "term to learn (learn_stiffness is for the MPC experiments)"
                )
            return MLPPolicy(track, seed=seed)
        params, head = self.params, self.head(lane_width, seed)
        if learn_stiffness and params is not None:
            from dataclasses import replace

            from ..learning import StiffnessScaleHead

            params = replace(params, learnable=(*(params.learnable or ()), "stiffness_scale"))
            head = StiffnessScaleHead(head)
        cfg = LaneKeepingConfig(lane_width=lane_width, stage_reference=self.stage_reference)
        return MPCPolicyNet(head, QPMPC(track, vehicle, cfg, params), track)


#: Every experiment, by name, in the reproduction's order (its runs, its policies file).
EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            name="d1-static",
            dataset="D1",
            head=_static_head,
            params=D1_PARAMS,
            learned=("W_d", "W_th", "W_dd", "dbar"),
            lr="mpc",
            results_key="mpc_bco",
            train_key="mpc_bco",
            label="MPC-BCO",
            what="D1's static cost (W_d, W_th, W_dd, dbar) learned by MPC-BCO",
        ),
        Experiment(
            name="bco",
            dataset="D1",
            head=None,
            params=None,
            learned=(),
            lr="mlp",
            results_key="bco",
            train_key="bco",
            label="BCO (random start)",
            what="a network policy trained in closed loop from a random start",
        ),
        Experiment(
            name="bc",
            dataset="D1",
            head=None,
            params=None,
            learned=(),
            lr="bc",
            results_key="bc",
            train_key="bc",
            label="BC",
            what="a network policy cloned from the demonstrated inputs",
            bc_start=True,
            closed_loop=False,
        ),
        Experiment(
            name="bc-bco",
            dataset="D1",
            head=None,
            params=None,
            learned=(),
            lr="mlp",
            results_key="bc_bco",
            train_key="bc_bco",
            label="BC + BCO",
            what="BC, then trained in closed loop",
            bc_start=True,
        ),
        Experiment(
            name="d2-indirect",
            dataset="D2",
            head=_indirect_head,
            params=D2_PARAMS,
            learned=(),
            lr="mlp",
            results_key="d2_mpc_bco",
            train_key="mpc_bco",
            label="D2 MPC-BCO",
            what="D2's terminal target dbar_N from an MLP of the curvature ahead (SL, then "
            "MPC-BCO)",
            sl_target="end",
            sl_key="sl",
            sl_label="SL",
        ),
        Experiment(
            name="d1-indirect",
            dataset="D1",
            head=_context_head,
            params=D1_PARAMS,
            learned=("W_d", "W_th", "W_dd"),
            lr="mlp",
            results_key="mpc_bco_context",
            train_key="mpc_bco",
            label="context MPC-BCO",
            what="D1's cost with dbar from an MLP of the curvature ahead (SL, then MPC-BCO)",
            sl_target="mean",
            sl_key="sl_context",
            sl_label="context SL",
            static_lr_from="d1-static",
        ),
        Experiment(
            name="d2-bc",
            dataset="D2",
            head=None,
            params=None,
            learned=(),
            lr="bc",
            results_key="d2_bc",
            train_key="bc",
            label="D2 BC",
            what="a network policy cloned from D2's demonstrated inputs",
            bc_start=True,
            closed_loop=False,
        ),
        Experiment(
            name="d2-bc-bco",
            dataset="D2",
            head=None,
            params=None,
            learned=(),
            lr="mlp",
            results_key="d2_bc_bco",
            train_key="bc_bco",
            label="D2 BC + BCO",
            what="D2's BC, then trained in closed loop",
            bc_start=True,
        ),
    )
}


def get_experiment(name, registry: Mapping[str, Experiment] | None = None) -> Experiment:
    """The experiment ``name`` (an :class:`Experiment` is returned as it is); raises
    :class:`UnknownOptionError` naming the experiments of ``registry`` (default
    :data:`EXPERIMENTS`)."""
    if isinstance(name, Experiment):
        return name
    registry = EXPERIMENTS if registry is None else registry
    if isinstance(name, str) and name in registry:
        return registry[name]
    raise UnknownOptionError(f"unknown experiment {name!r}; expected one of {names(registry)}")


# -------------------------------------------------------------------- the derived tables
def names(registry: Mapping[str, Experiment] = EXPERIMENTS) -> tuple[str, ...]:
    """The experiments' names, in the registry's order (``settings.EXPERIMENTS``, the
    choices of ``lmpcil train --experiment``)."""
    return tuple(registry)


def sl_targets(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``name -> SL target`` of the experiments with a supervised start
    (``training.SL_TARGET``)."""
    return {n: e.sl_target for n, e in registry.items() if e.sl_target is not None}


def repro_runs(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, tuple[str, str]]:
    """``results key -> (name, dataset)``: the trained runs of the reproduction
    (``reproduction.REPRO_RUNS``)."""
    return {e.results_key: (n, e.dataset) for n, e in registry.items()}


def sl_starts(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``results key -> SL start key`` of the runs that start from a supervised pretraining
    (``reproduction.SL_STARTS``)."""
    return {e.results_key: e.sl_key for e in registry.values() if e.sl_key is not None}


def bc_sources(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``results key -> results key``: each run cloned first and then trained in closed loop
    (BC + BCO) and the BC run of the same dataset whose chosen supervised rate its start takes
    (``reproduction``'s searches)."""
    bc = {e.dataset: e.results_key for e in registry.values() if e.bc_start and not e.closed_loop}
    return {
        e.results_key: bc[e.dataset]
        for e in registry.values()
        if e.bc_start and e.closed_loop and e.dataset in bc
    }


def static_sources(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``results key -> results key``: each run whose static weights learn at another run's
    chosen rate (:attr:`Experiment.static_lr_from`) and that run (``reproduction``'s
    searches)."""
    return {
        e.results_key: registry[e.static_lr_from].results_key
        for e in registry.values()
        if e.static_lr_from is not None
    }


def report_names(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``key -> label`` of the report: the human, every run and every SL start
    (``report._NAMES``)."""
    out = {"human": "human"}
    out.update({e.results_key: e.label for e in registry.values()})
    for e in registry.values():
        if e.sl_key is not None and e.sl_label is not None:
            out[e.sl_key] = e.sl_label
    return out


def train_keys(registry: Mapping[str, Experiment] = EXPERIMENTS) -> dict[str, str]:
    """``name -> metrics key`` of a run of ``lmpcil train`` (``cli._POLICY_KEY``)."""
    return {n: e.train_key for n, e in registry.items()}


def check_registry(registry: Mapping[str, Experiment]) -> None:
    """Refuse a registry whose keys are not its records' names or whose results, SL start or
    report keys collide (two runs would overwrite each other's results)."""
    seen: dict[str, str] = {"human": "the human"}
    for key, e in registry.items():
        if e.static_lr_from is not None and e.static_lr_from not in registry:
            raise InvalidInputError(
                f"experiment {e.name!r}: static_lr_from {e.static_lr_from!r} is not an "
                f"experiment of the registry ({', '.join(registry)})"
            )
        if not isinstance(e, Experiment) or key != e.name:
            raise InvalidInputError(
                f"registry entry {key!r} must be the Experiment named {key!r}, got {e!r}"
            )
        for k in (e.results_key, e.sl_key):
            if k is None:
                continue
            if k in seen:
                raise InvalidInputError(
                    f"experiment {e.name!r}: key {k!r} is already used by {seen[k]}; each "
                    "run and SL start needs its own key"
                )
            seen[k] = f"experiment {e.name!r}"


check_registry(EXPERIMENTS)


__all__ = [
    "D1_PARAMS",
    "D2_PARAMS",
    "DATASETS",
    "EXPERIMENTS",
    "Experiment",
    "LR_KINDS",
    "SL_TARGETS",
    "bc_sources",
    "check_registry",
    "get_experiment",
    "names",
    "repro_runs",
    "report_names",
    "sl_starts",
    "sl_targets",
    "static_sources",
    "train_keys",
]
