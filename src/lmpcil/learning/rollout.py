"""Closed-loop rollouts for backpropagation through time, and the imitation loss.

:func:`rollout`: closed loop from a demonstration's first state for ``T`` steps, through the
differentiable plant (``gradient="plant"``) or, as the paper's alternative, forward on the
plant and backward through the MPC model's Jacobians at the visited states
(``gradient="model"``). The BPTT recursion stops at ``t_s``: states before it are constants.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from ..errors import InvalidInputError
from ..mpc.validate import check_option
from ..paper import D
from ..vehicle import FrenetBicycle

GRADIENT_MODES = ("plant", "model")


def rollout(
    policy: Callable,
    plant,
    x0: torch.Tensor,
    steps: int,
    t_start: int = 0,
    gradient: str = "plant",
    model: FrenetBicycle | None = None,
) -> torch.Tensor:
    """Closed-loop states ``(B, steps + 1, 6)`` from ``x0`` (B, 6); differentiable from ``t_start``.

    Before ``t_start`` the loop runs without autograd (the BPTT recursion of Algorithm 1 stops
    at ``t_s``). ``gradient="plant"`` differentiates through the plant;
    ``gradient="model"`` takes the plant's next state as the value and the MPC model's
    Jacobians ``A, B`` at the visited state and input as its derivative (straight-through:
    ``x' = plant(x, u) + A (x - x.detach()) + B (u - u.detach())``, value unchanged).
    """
    check_option(gradient, GRADIENT_MODES, "gradient mode")
    if gradient == "model" and model is None:
        raise InvalidInputError("gradient='model' needs the MPC model (model=FrenetBicycle)")
    if hasattr(policy, "reset"):
        policy.reset()
    xp = plant.initial_state(x0.detach())
    states = [plant.observe(xp)]
    x = states[0]
    for t in range(steps):
        grad_on = t >= t_start
        with torch.set_grad_enabled(grad_on and torch.is_grad_enabled()):
            if t == t_start:
                xp, x = xp.detach(), x.detach()
            u = policy(x)
            if gradient == "plant":
                xp = plant.step(xp, u)
                x = plant.observe(xp)
            else:
                xp = plant.step(xp.detach(), u.detach())
                obs = plant.observe(xp)
                if grad_on:
                    assert model is not None  # checked above
                    _, a, b = model.step_jacobians(x.detach(), u.detach())
                    dx = (
                        a @ (x - x.detach()).unsqueeze(-1) + b @ (u - u.detach()).unsqueeze(-1)
                    ).squeeze(-1)
                    x = obs + dx
                else:
                    x = obs
        states.append(x)
    return torch.stack(states, dim=1)


def imitation_loss(states: torch.Tensor, d_ref: torch.Tensor, t_start: int) -> torch.Tensor:
    """``mean_b sum_{t >= t_s} (d_t - d*_t)^2`` [m^2]; states (B, T+1, 6), d_ref (B, T+1)."""
    if d_ref.shape != states.shape[:2]:
        raise InvalidInputError(
            f"d_ref must have shape {tuple(states.shape[:2])}, got {tuple(d_ref.shape)}"
        )
    err = states[:, t_start:, D] - d_ref[:, t_start:]
    return err.pow(2).sum(dim=1).mean()


__all__ = [
    "GRADIENT_MODES",
    "imitation_loss",
    "rollout",
]
