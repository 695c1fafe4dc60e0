"""Behavioural cloning: :func:`fit_bc` fits an :class:`~lmpcil.learning.heads.MLPPolicy` to the
demonstrated steering rates (the BC baseline, and the start of BC + BCO).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch

from ..errors import InvalidInputError
from .heads import MLPPolicy


@dataclass
class BCResult:
    """Behavioural cloning (supervised) of :class:`MLPPolicy` on demonstrated steering rates.

    Losses are mean squared errors of the steering rate [(rad/s)^2]; ``held_out_loss`` is on
    the held-out laps' samples at the kept epoch (the one with the lowest held-out loss).
    """

    train_loss: list[float]
    held_out_loss: list[float]
    best_epoch: int
    lr: float

    @property
    def best_held_out(self) -> float:
        """Held-out loss of the kept parameters."""
        return self.held_out_loss[self.best_epoch]


def fit_bc(
    policy: MLPPolicy,
    states: torch.Tensor,
    inputs: torch.Tensor,
    held_out_states: torch.Tensor,
    held_out_inputs: torch.Tensor,
    epochs: int = 1500,
    lr: float = 3e-3,
    seed: int = 0,
) -> BCResult:
    """BC: fit ``policy(x_k) ~ u_k`` (the demonstrated steering-rate commands) by full-batch
    Adam on the MSE; keeps the epoch with the lowest loss on the held-out samples.

    ``states`` (M, 6) and ``inputs`` (M,) are the demonstration's samples (state at ``t_k``,
    command held over ``[t_k, t_k+1]``); the look-ahead features are computed once.
    """
    if states.ndim != 2 or inputs.shape != states.shape[:1]:
        raise InvalidInputError(
            f"states (M, 6) and inputs (M,) expected, got "
            f"{tuple(states.shape)} and {tuple(inputs.shape)}"
        )
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise InvalidInputError(f"epochs must be an integer >= 1, got {epochs!r}")
    torch.manual_seed(seed)
    feats = policy.features(states).detach()
    feats_ho = policy.features(held_out_states).detach()
    opt = torch.optim.Adam(policy.net.parameters(), lr=lr)
    train, held, best, best_state, best_epoch = [], [], math.inf, None, 0
    for epoch in range(epochs):
        opt.zero_grad()
        loss = (0.1 * policy.net(feats).squeeze(-1) - inputs).pow(2).mean()
        loss.backward()
        opt.step()
        with torch.no_grad():
            ho = float((0.1 * policy.net(feats_ho).squeeze(-1) - held_out_inputs).pow(2).mean())
        train.append(loss.item())
        held.append(ho)
        if ho < best:
            best, best_epoch = ho, epoch
            best_state = copy.deepcopy(policy.net.state_dict())
    if best_state is not None:
        policy.net.load_state_dict(best_state)
    return BCResult(train, held, best_epoch, lr)


__all__ = [
    "BCResult",
    "fit_bc",
]
