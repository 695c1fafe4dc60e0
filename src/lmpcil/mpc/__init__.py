"""The differentiable linearized QP-MPC layer, as a library.

The data's path, one module each:

* :mod:`lmpcil.mpc.problem` -- the declaration: :class:`Dynamics`, :class:`LSQ` cost terms,
  :class:`Box` / :class:`LinearRows` / :class:`Nonlinear` constraints (hard or :class:`Soft`),
  :class:`Parameter` and :class:`Parametrization`, gathered in an :class:`MPCProblem`.
* :mod:`lmpcil.mpc.ops` -- the math namespace models are written against (torch and CasADi).
* :mod:`lmpcil.mpc.linearize` -- Jacobians of the model and the nonlinear rows (analytic or
  :mod:`torch.func`), batched over batch and horizon.
* :mod:`lmpcil.mpc.condense` -- the linearized problem as a dense QP in the inputs.
* :mod:`lmpcil.mpc.kkt` -- the equality-constrained KKT system (residual, reduced solves,
  optimality error); :mod:`lmpcil.mpc.polish` -- the active-set rule, polish and
  certification; :mod:`lmpcil.mpc.qp` -- the batched solve and its implicit KKT backward;
  forward solvers in :mod:`lmpcil.mpc.backends` (below it), the cross-check
  backward methods in :mod:`lmpcil.mpc.diff` (above it).
* :mod:`lmpcil.mpc.config` -- how the layers solve and differentiate: :class:`LayerConfig`
  (its gradient a :class:`QPGradient` or a :class:`MapGradient`) and :class:`NLPConfig`.
* :mod:`lmpcil.mpc.results` -- what a call returns: :class:`MPCResult`, :class:`MPCInfo`,
  :class:`WarmStart` (shared by both layers).
* :mod:`lmpcil.mpc.layer` -- :class:`LinearizedMPC`, the torch module tying them together.
* :mod:`lmpcil.mpc.nlp` -- :class:`NLPMPC`, the same declaration as an NLP (CasADi, extra
  ``nlp``).
* :mod:`lmpcil.mpc.errors` -- the exceptions (re-exported by :mod:`lmpcil.errors`).

This package knows no car, road or experiment: it imports nothing from the rest of
:mod:`lmpcil` (a test blocks every other module and runs the layer's tests). Problems declared
with it live in :mod:`lmpcil.problems`, the paper's among them.
"""

from .condense import CompiledProblem, CondensedQP
from .config import DIFF_METHODS, LayerConfig, MapGradient, NLPConfig, QPGradient
from .errors import (
    InfeasibleError,
    InvalidInputError,
    LmpcilError,
    MissingDependencyError,
    NonFiniteLinearizationError,
    SolverError,
    UnknownOptionError,
)
from .layer import LinearizedMPC
from .nlp import NLPMPC
from .ops import TORCH_OPS, CasadiOps, PiecewiseLinear, TorchOps, casadi_ops
from .problem import (
    LSQ,
    BoundParameters,
    Box,
    Dynamics,
    LinearRows,
    MPCProblem,
    Nonlinear,
    Parameter,
    ParameterFunction,
    Parametrization,
    Soft,
    of_parameters,
)
from .qp import ActiveSetRule
from .results import MPCInfo, MPCResult, WarmStart

__all__ = [
    "DIFF_METHODS",
    "LSQ",
    "NLPMPC",
    "TORCH_OPS",
    "ActiveSetRule",
    "BoundParameters",
    "Box",
    "CasadiOps",
    "CompiledProblem",
    "CondensedQP",
    "Dynamics",
    "InfeasibleError",
    "InvalidInputError",
    "LayerConfig",
    "LinearRows",
    "LinearizedMPC",
    "LmpcilError",
    "MPCInfo",
    "MPCProblem",
    "MPCResult",
    "MapGradient",
    "MissingDependencyError",
    "NLPConfig",
    "NonFiniteLinearizationError",
    "Nonlinear",
    "Parameter",
    "ParameterFunction",
    "Parametrization",
    "PiecewiseLinear",
    "QPGradient",
    "SolverError",
    "Soft",
    "TorchOps",
    "UnknownOptionError",
    "WarmStart",
    "casadi_ops",
    "of_parameters",
]
