"""The differentiable linearized QP-MPC layer, as a library.

The data's path, one module each:

* :mod:`lmpcil.mpc.problem` -- the declaration: :class:`Dynamics`, :class:`LSQ` cost terms,
  :class:`Box` / :class:`LinearRows` / :class:`Nonlinear` constraints (hard or :class:`Soft`),
  :class:`Parameter` and :class:`Parametrization`, gathered in an :class:`MPCProblem`.
* :mod:`lmpcil.mpc.ops` -- the math namespace models are written against (torch and CasADi).
* :mod:`lmpcil.mpc.linearize` -- Jacobians of the model and the nonlinear rows (analytic or
  :mod:`torch.func`), batched over batch and horizon.
* :mod:`lmpcil.mpc.condense` -- the linearized problem as a dense QP in the inputs.
* :mod:`lmpcil.mpc.qp` -- the batched QP core: active-set polish, KKT residual, implicit KKT
  backward; forward solvers and cross-check backward methods in :mod:`lmpcil.mpc.backends`.
* :mod:`lmpcil.mpc.layer` -- :class:`LinearizedMPC`, the torch module tying them together.
* :mod:`lmpcil.mpc.nlp` -- :class:`~lmpcil.mpc.nlp.NLPMPC`, the same declaration as an NLP
  (CasADi, extra ``nlp``).

The paper's problem is one instance (:mod:`lmpcil.problems.lane_keeping`); its names
(``QPMPC``, ``MPCConfig``, ``PARAM_NAMES``, ``condense``, ...) stay importable from here;
its :class:`~lmpcil.problems.lane_keeping.Parametrization` (names checked against the paper's
8 parameters) is ``lmpcil.Parametrization``, while ``lmpcil.mpc.Parametrization`` is the
generic one.
"""

from .condense import CompiledProblem, CondensedQP
from .layer import DIFF_METHODS, LayerConfig, LinearizedMPC, MPCInfo, MPCResult
from .ops import TORCH_OPS, CasadiOps, TorchOps, casadi_ops
from .problem import (
    LSQ,
    BoundParameters,
    Box,
    Dynamics,
    LinearRows,
    MPCProblem,
    Nonlinear,
    Parameter,
    Parametrization,
    Soft,
)

_PAPER = (
    "QPMPC",
    "MPCConfig",
    "PARAM_NAMES",
    "PARAM_DEFAULTS",
    "condense",
    "lane_keeping_problem",
    "LaneKeepingParametrization",
)


def __getattr__(name: str):
    # The paper's instance lives in lmpcil.problems (it imports this package): loaded lazily.
    if name in _PAPER:
        from ..problems import lane_keeping

        return getattr(lane_keeping, name)
    if name == "NLPMPC":  # imports CasADi only when constructed; kept off the import path
        from .nlp import NLPMPC

        return NLPMPC
    raise AttributeError(f"module 'lmpcil.mpc' has no attribute {name!r}")


__all__ = [
    "DIFF_METHODS",
    "LSQ",
    "TORCH_OPS",
    "BoundParameters",
    "Box",
    "CasadiOps",
    "CompiledProblem",
    "CondensedQP",
    "Dynamics",
    "LayerConfig",
    "LinearRows",
    "LinearizedMPC",
    "MPCInfo",
    "MPCProblem",
    "MPCResult",
    "Nonlinear",
    "NLPMPC",
    "Parameter",
    "Parametrization",
    "Soft",
    "TorchOps",
    "casadi_ops",
    *_PAPER,
]
