"""Learning: policies with the MPC as their last layer, rollouts, MPC-BCO and the baselines.

* :mod:`~lmpcil.learning.heads` -- parameter heads (:class:`StaticHead`, :class:`IndirectHead`,
  :class:`ContextHead`),
  :class:`MPCPolicyNet` and the MLP baseline :class:`MLPPolicy`.
* :mod:`~lmpcil.learning.rollout` -- closed-loop rollouts for backpropagation through time and
  the imitation loss.
* :mod:`~lmpcil.learning.trainer` -- MPC-BCO (Algorithm 1): :class:`Trainer`, and the
  supervised pretraining of the indirect controller.
* :mod:`~lmpcil.learning.bc` -- behavioural cloning (:func:`fit_bc`).
* :mod:`~lmpcil.learning.simulate` -- closed-loop simulation (:func:`closed_loop`), the
  baseline lane-keeping controller and :class:`MPCPolicy`.
"""

from .bc import BCResult, fit_bc
from .heads import (
    ContextHead,
    IndirectHead,
    MLPPolicy,
    MPCPolicyNet,
    StaticHead,
    StiffnessScaleHead,
    inverse_softplus,
)
from .rollout import GRADIENT_MODES, imitation_loss, rollout
from .simulate import BaselineController, MPCPolicy, Trajectory, closed_loop, lap_steps
from .trainer import TrainConfig, Trainer, TrainHistory, pretrain_indirect

__all__ = [
    "GRADIENT_MODES",
    "BCResult",
    "BaselineController",
    "ContextHead",
    "IndirectHead",
    "MLPPolicy",
    "MPCPolicy",
    "MPCPolicyNet",
    "StaticHead",
    "StiffnessScaleHead",
    "TrainConfig",
    "TrainHistory",
    "Trainer",
    "Trajectory",
    "closed_loop",
    "fit_bc",
    "imitation_loss",
    "inverse_softplus",
    "lap_steps",
    "pretrain_indirect",
    "rollout",
]
