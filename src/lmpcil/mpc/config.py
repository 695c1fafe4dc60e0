"""How the layers solve and differentiate: :class:`LayerConfig` (the QP layer,
:class:`~lmpcil.mpc.layer.LinearizedMPC`) and :class:`NLPConfig` (the NLP layer,
:class:`~lmpcil.mpc.nlp.NLPMPC`); the problem itself is declared apart
(:mod:`lmpcil.mpc.problem`).

Each option lives where it applies: the gradient of the QP layer is a :class:`QPGradient`
(default) or a :class:`MapGradient`, and only the latter has the tolerances of its fixed-point
adjoint (``LayerConfig(grad=MapGradient(tol=1e-13, iters=100))``; the strings ``"qp"`` and
``"map"`` are shorthand for the defaults). The NLP layer reads two settings of its own
(:class:`NLPConfig`); a :class:`LayerConfig` given to it is refused, never half read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import ClassVar, Literal, get_args

from .errors import InvalidInputError
from .polish import ActiveSetRule
from .validate import check_count, check_number, check_option

#: The backward passes of :class:`~lmpcil.mpc.layer.LinearizedMPC` (``LayerConfig.diff``).
DiffMethod = Literal["kkt", "cvxpylayers", "osqp"]
#: How the model's Jacobians are computed (``LayerConfig.jacobians``).
JacobianMode = Literal["auto", "casadi", "compiled", "torch"]
#: The shorthand strings of ``LayerConfig.grad``: ``"qp"`` is ``QPGradient()``, ``"map"``
#: ``MapGradient()``.
GradMode = Literal["qp", "map"]

DIFF_METHODS: tuple[str, ...] = get_args(DiffMethod)
JACOBIAN_MODES: tuple[str, ...] = get_args(JacobianMode)
GRAD_MODES: tuple[str, ...] = get_args(GradMode)


@dataclass(frozen=True)
class QPGradient:
    """The gradient of the QP that produced the answer, its linearization point held constant
    (``LayerConfig(grad=QPGradient())``, the default; shorthand ``grad="qp"``).

    Exact for that QP; the dependence of the linearization point on the parameters and the
    state (the cold rollout from ``x0``, the SQP iterations) is not differentiated. In
    converged SQP mode this is the Gauss-Newton approximation of the NLP's sensitivity.
    """

    #: The shorthand string of this gradient.
    mode: ClassVar[str] = "qp"


@dataclass(frozen=True)
class MapGradient:
    """The gradient of the whole map the call computes, ``(x0, theta) -> answer``
    (``LayerConfig(grad=MapGradient())``; shorthand ``grad="map"``; needs ``diff="kkt"``).

    With the real-time iteration the linearization point's own dependence on ``x0`` and the
    parameters is included (second derivatives of the model and of the nonlinear rows, by
    autograd); with ``sqp_iters > 1`` the converged SQP point is differentiated as a fixed
    point of the linearize-and-solve map (implicit function theorem): the exact sensitivity
    of the nonlinear MPC problem, the same as :class:`~lmpcil.mpc.nlp.NLPMPC`'s.

    Attributes
    ----------
    tol : float
        With SQP, the fixed-point adjoint is iterated until its relative change is below this
        (> 0).
    iters : int
        At most this many adjoint iterations (>= 1); then the adjoint system is solved
        directly.
    """

    tol: float = 1e-12
    iters: int = 60

    #: The shorthand string of this gradient.
    mode: ClassVar[str] = "map"

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "tol", check_number(self.tol, "MapGradient tol", low=0.0, open_low=True)
        )
        object.__setattr__(self, "iters", check_count(self.iters, "MapGradient iters", 1))


#: What ``LayerConfig.grad`` holds once checked.
Gradient = QPGradient | MapGradient


def as_gradient(grad) -> QPGradient | MapGradient:
    """``grad`` as a :class:`QPGradient` or :class:`MapGradient`: one of them, or the shorthand
    ``"qp"`` / ``"map"`` for their defaults; anything else raises."""
    if isinstance(grad, QPGradient | MapGradient):
        return grad
    if isinstance(grad, str):
        check_option(grad, GRAD_MODES, "gradient mode (grad)")
        return QPGradient() if grad == "qp" else MapGradient()
    if grad in (QPGradient, MapGradient):
        raise InvalidInputError(
            f"grad={grad.__name__} is the class: call it, grad={grad.__name__}()"
        )
    raise InvalidInputError(
        f"grad must be QPGradient(), MapGradient(tol=..., iters=...) or the shorthand 'qp' / "
        f"'map', got {type(grad).__name__}"
    )


@dataclass(frozen=True)
class LayerConfig:
    """How :class:`~lmpcil.mpc.layer.LinearizedMPC` solves and differentiates (the problem is
    declared apart). Checked once, when built.

    Attributes
    ----------
    solver : str or None
        Forward QP solver: ``"daqp"`` (exact dual active set, called directly), ``"osqp"``
        (persistent, warm-started), ``"torch"`` (batched interior point in torch, on the
        tensors' device) or any other ``qpsolvers`` name. ``None`` (default): the fastest that
        certifies, DAQP (``lmpcil bench``), or OSQP with ``diff="osqp"``.
    solver_options : mapping
        Passed to the solver (e.g. ``{"eps_abs": 1e-8}`` for OSQP).
    diff : {"kkt", "cvxpylayers", "osqp"}
        Backward pass: ``"kkt"`` (ours), ``"cvxpylayers"`` or ``"osqp"`` (OSQP's adjoint).
    sqp_iters : int
        Maximal linearizations per call (1 = real-time iteration).
    sqp_tol : float
        SQP stops when the largest change of the linearization point is below this.
    warm_start : bool
        Linearize along the previous solution shifted (True) or always along zero input.
    warm_active_set : bool
        With ``diff="kkt"`` and a warm start: first try the previous call's active set shifted
        by one stage; where :func:`~lmpcil.mpc.polish.polish` certifies a KKT point from it within
        ``warm_rounds`` rounds, no solver runs (``info.solved_by``). Also switches a problem
        with soft rows to be solved hard rows first: its hard twin (the QP without slack
        columns) is condensed and solved, and is the soft answer with every slack at zero
        wherever the exact penalty holds (``"hard_rows_first"``); the soft QP is built only
        for the other elements.
    warm_rounds : int
        Polish rounds allowed from the shifted active set before the solver is called.
    active_set : ActiveSetRule
        Thresholds used to read the active set off an iterative solver's solution.
    grad : QPGradient or MapGradient
        Which derivative the backward pass returns (see :mod:`lmpcil.mpc.layer`, "Which
        gradient"): :class:`QPGradient` (default), that of the QP that produced the answer,
        its linearization point held constant; :class:`MapGradient`, that of the whole map
        the call computes, with the tolerances of its fixed-point adjoint. The strings
        ``"qp"`` and ``"map"`` are accepted as shorthand for their defaults (the field then
        holds the object).
    jacobians : {"auto", "casadi", "compiled", "torch"}
        How a declared model's and nonlinear rows' Jacobians are computed when the model gives
        no analytic ones: ``"casadi"`` (the same functions evaluated on CasADi symbols once,
        differentiated symbolically, and evaluated over all points in CasADi's virtual
        machine: :mod:`lmpcil.mpc.native`; needs the ``nlp`` extra), ``"compiled"`` (those
        functions generated as C and compiled once by the system's C compiler, cached on
        disk: the same numbers, 5-7x faster; for training and closed loops), ``"torch"``
        (:func:`torch.func.jacfwd`) or ``"auto"`` (default: CasADi where it is installed and
        can evaluate the model). Calls that need autograd through the Jacobians (a learnable
        parameter inside the model, ``grad="map"``) always use torch.func.
    """

    solver: str | None = None
    solver_options: Mapping[str, float] = field(default_factory=dict)
    diff: DiffMethod = "kkt"
    sqp_iters: int = 1
    sqp_tol: float = 1e-8
    warm_start: bool = True
    active_set: ActiveSetRule = field(default_factory=ActiveSetRule)
    warm_active_set: bool = True
    warm_rounds: int = 3
    grad: QPGradient | MapGradient | GradMode = field(default_factory=QPGradient)
    jacobians: JacobianMode = "auto"

    def __post_init__(self) -> None:
        check_option(self.diff, DIFF_METHODS, "diff method")
        check_option(self.jacobians, JACOBIAN_MODES, "Jacobian mode (jacobians)")
        object.__setattr__(self, "grad", as_gradient(self.grad))
        if isinstance(self.grad, MapGradient) and self.diff != "kkt":
            raise InvalidInputError(
                f"grad=MapGradient(...) (or 'map') differentiates through the linearization with "
                f"the layer's own KKT "
                f"backward pass: use diff='kkt' with it (got diff={self.diff!r})"
            )
        if not isinstance(self.active_set, ActiveSetRule):
            raise InvalidInputError(
                f"active_set must be an ActiveSetRule, got {type(self.active_set).__name__}"
            )
        check_count(self.warm_rounds, "warm_rounds", 1)
        check_count(self.sqp_iters, "sqp_iters", 1)
        object.__setattr__(self, "sqp_tol", check_number(self.sqp_tol, "sqp_tol", low=0.0))
        for name in ("warm_start", "warm_active_set"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInputError(
                    f"{name} must be True or False, got {getattr(self, name)!r}"
                )
        if not isinstance(self.solver_options, Mapping):
            raise InvalidInputError(
                f"solver_options must be a mapping (option name -> value), got "
                f"{type(self.solver_options).__name__}"
            )
        if self.solver is None:
            object.__setattr__(self, "solver", "osqp" if self.diff == "osqp" else "daqp")
        if self.diff == "osqp" and self.solver != "osqp":
            raise InvalidInputError(
                "diff='osqp' differentiates OSQP's own solution: use solver='osqp' with it "
                f"(got solver={self.solver!r}), or diff='kkt' for any solver"
            )

    @property
    def map_gradient(self) -> MapGradient | None:
        """``grad`` when it is a :class:`MapGradient` (the whole map's), else None."""
        return self.grad if isinstance(self.grad, MapGradient) else None


#: The fields of a :class:`LayerConfig` that the NLP layer reads too (:meth:`NLPConfig.from_layer`).
NLP_FIELDS = ("warm_start", "active_set")


@dataclass(frozen=True)
class NLPConfig:
    """How :class:`~lmpcil.mpc.nlp.NLPMPC` starts and differentiates (its solver, tolerances
    and polish are keywords of :class:`~lmpcil.mpc.nlp.NLPMPC` itself). Checked when built.

    Attributes
    ----------
    warm_start : bool
        Start a call given ``warm=`` from that solution and its multipliers, shifted by one
        stage (True, default), or always from the zero-input rollout.
    active_set : ActiveSetRule
        The rule that reads the active set off the solver's solution for the polish and the
        backward pass (its ``dual_tol``, ``primal_tol``, ``polish_iters``, ``feas_tol``).

    The two are :class:`LayerConfig`'s fields of the same names: ``NLPConfig.from_layer(cfg)``
    takes them from one (the other fields are the QP layer's).
    """

    warm_start: bool = True
    active_set: ActiveSetRule = field(default_factory=ActiveSetRule)

    def __post_init__(self) -> None:
        if not isinstance(self.warm_start, bool):
            raise InvalidInputError(
                f"NLPConfig warm_start must be True or False, got {self.warm_start!r}"
            )
        if not isinstance(self.active_set, ActiveSetRule):
            raise InvalidInputError(
                f"NLPConfig active_set must be an ActiveSetRule, got "
                f"{type(self.active_set).__name__}"
            )

    @classmethod
    def from_layer(cls, config: LayerConfig) -> NLPConfig:
        """The NLP layer's settings of a :class:`LayerConfig`: its ``warm_start`` and
        ``active_set`` (:data:`NLP_FIELDS`); its other fields (solver, ``diff``, SQP, warm
        active set, ``grad``, ``jacobians``) are the QP layer's and are not carried over.

        For one configuration that drives both layers, e.g. the lane-keeping problem's
        :class:`~lmpcil.problems.lane_keeping.LaneKeepingConfig`.
        """
        if not isinstance(config, LayerConfig):
            raise InvalidInputError(
                f"NLPConfig.from_layer needs a LayerConfig, got {type(config).__name__}"
            )
        return cls(**{name: getattr(config, name) for name in NLP_FIELDS})


def qp_only_fields() -> tuple[str, ...]:
    """The fields of :class:`LayerConfig` that the NLP layer has no use for."""
    return tuple(f.name for f in fields(LayerConfig) if f.name not in NLP_FIELDS)


__all__ = [
    "DIFF_METHODS",
    "GRAD_MODES",
    "JACOBIAN_MODES",
    "NLP_FIELDS",
    "DiffMethod",
    "GradMode",
    "Gradient",
    "JacobianMode",
    "LayerConfig",
    "MapGradient",
    "NLPConfig",
    "QPGradient",
    "as_gradient",
    "qp_only_fields",
]
