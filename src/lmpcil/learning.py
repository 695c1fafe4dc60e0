"""MPC-BCO: behavioural cloning from observations through a differentiable MPC (Algorithm 1).

* Parameter heads: :class:`StaticHead` (the paper's projections: weights through softplus,
  offset ``(w/2) tanh(z)``) and :class:`IndirectHead` (an MLP from the 7 look-ahead curvatures
  to the terminal target ``dbar_N``).
* Policies ``a_t = MPC(s_t, theta(chi_t))``: :class:`MPCPolicyNet`, with the context
  ``chi_t`` (curvature ahead) not differentiated; and the baseline :class:`MLPPolicy`
  (no MPC, no constraints).
* :func:`rollout`: closed loop from a demonstration's first state for ``T`` steps, through the
  differentiable plant (``gradient="plant"``) or, as the paper's alternative, forward on the
  plant and backward through the MPC model's Jacobians at the visited states
  (``gradient="model"``). The BPTT recursion stops at ``t_s``: states before it are constants.
* :class:`Trainer`: Adam on ``L = sum_{t >= t_s} (d_t - d*_t)^2`` (mean over the batch),
  validation each epoch, best checkpoint kept, progress bar.
* :func:`pretrain_indirect`: supervised learning of the indirect controller on 2 s windows.
* :func:`fit_bc`: behavioural cloning of :class:`MLPPolicy` on the demonstrated steering rates
  (the BC baseline, and the start of BC + BCO).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from ._validate import DTYPE, check_option
from .errors import InvalidInputError
from .model import DELTA, TH, VY, D, FrenetBicycle, R, S

GRADIENT_MODES = ("plant", "model")


def inverse_softplus(y: float) -> float:
    """``z`` with ``softplus(z) = y`` (``y > 0``)."""
    if y <= 0:
        raise InvalidInputError(f"softplus target must be > 0, got {y}")
    return y + math.log(-math.expm1(-y))


class StaticHead(nn.Module):
    """Static MPC cost parameters ``(W_d, W_th, W_dd, dbar)`` with the paper's projections.

    ``W = softplus(z_W)`` (non-negative) and ``dbar = (w/2) tanh(z_dbar)`` (inside the lane);
    initial values ``(1, 1, 1, 0)`` by default. ``forward(context)`` ignores the context and
    returns a dict of ``(B,)`` tensors for :class:`~lmpcil.mpc.QPMPC`.
    """

    names = ("W_d", "W_th", "W_dd", "dbar")

    def __init__(self, lane_width: float, init: tuple[float, float, float, float] = (1, 1, 1, 0)):
        super().__init__()
        half = lane_width / 2.0
        if not abs(init[3]) < half:
            raise InvalidInputError(f"initial dbar {init[3]} must lie inside the lane (+-{half})")
        z = [inverse_softplus(float(w)) for w in init[:3]] + [math.atanh(init[3] / half)]
        self.z = nn.Parameter(torch.tensor(z, dtype=DTYPE))
        self.half_width = half  # not "half": nn.Module.half() is the float16 cast

    def values(self) -> dict[str, float]:
        """The current parameters as floats."""
        w = torch.nn.functional.softplus(self.z[:3]).detach()
        return {
            "W_d": float(w[0]),
            "W_th": float(w[1]),
            "W_dd": float(w[2]),
            "dbar": float(self.half_width * torch.tanh(self.z[3]).detach()),
        }

    def forward(self, context: torch.Tensor) -> dict[str, torch.Tensor]:
        batch = context.shape[0]
        w = torch.nn.functional.softplus(self.z[:3])
        dbar = self.half_width * torch.tanh(self.z[3])
        return {
            "W_d": w[0].expand(batch),
            "W_th": w[1].expand(batch),
            "W_dd": w[2].expand(batch),
            "dbar": dbar.expand(batch),
        }


def _mlp(sizes: Iterable[int]) -> nn.Sequential:
    sizes = list(sizes)
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1], dtype=DTYPE))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class IndirectHead(nn.Module):
    """Indirect controller: ``dbar_N = g(chi)``, an MLP 7 -> 50 -> 50 -> 1 with ReLU.

    ``chi`` are the curvatures 0-30 m ahead every 5 m [1/m], scaled by ``kappa_scale`` (100 m)
    before the network. The output is unconstrained (the MPC's lane constraint keeps the car
    inside; the learned target itself may leave the lane, as in the paper).
    """

    def __init__(self, hidden: int = 50, kappa_scale: float = 100.0, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.net = _mlp((7, hidden, hidden, 1))
        self.kappa_scale = kappa_scale

    def target(self, context: torch.Tensor) -> torch.Tensor:
        """``dbar_N`` [m], shape ``(B,)``."""
        return self.net(context * self.kappa_scale).squeeze(-1)

    def forward(self, context: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"dbar_N": self.target(context)}


class MPCPolicyNet(nn.Module):
    """``u = MPC(x, head(chi(x)))`` with ``chi`` the look-ahead curvature (not differentiated)."""

    def __init__(self, head: nn.Module, mpc, track):
        super().__init__()
        self.head = head
        self.mpc = mpc
        self.track = track
        self.last_info = None

    def reset(self) -> None:
        """Reset the MPC's warm start (call at the start of every rollout)."""
        self.mpc.reset()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        chi = self.track.lookahead(x[:, S].detach()).detach()
        res = self.mpc(x, self.head(chi))
        self.last_info = res.info
        return res.u0


class MLPPolicy(nn.Module):
    """BCO baseline: an MLP (two hidden layers of 32, ReLU) from state and curvature ahead to
    the steering rate. Inputs ``(vy, r, d, th, delta)`` and the 7 look-ahead curvatures,
    scaled to order one; no MPC, no constraints (the plant saturates the rate)."""

    def __init__(self, track, hidden: int = 32, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.net = _mlp((12, hidden, hidden, 1))
        self.track = track
        self.scale: torch.Tensor
        self.register_buffer(
            "scale", torch.tensor([1.0, 5.0, 1.0, 10.0, 10.0] + [100.0] * 7, dtype=DTYPE)
        )

    def reset(self) -> None:
        """Stateless."""

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Scaled network inputs ``(B, 12)``: ``(vy, r, d, th, delta)`` and ``chi``."""
        chi = self.track.lookahead(x[:, S].detach()).detach()
        return torch.cat((x[:, [VY, R, D, TH, DELTA]], chi), dim=-1) * self.scale

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 0.1 * self.net(self.features(x))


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


@dataclass
class TrainConfig:
    """MPC-BCO / BCO training settings (paper: T = 10 s, t_s = 5 s, batches of 10, Adam)."""

    epochs: int = 20
    batch_size: int = 10
    lr: float = 0.05
    window_s: float = 10.0
    t_start_s: float = 5.0
    dt: float = 0.1
    gradient: str = "plant"
    seed: int = 0
    max_batches_per_epoch: int | None = None
    grad_clip: float | None = 10.0
    lr_decay: float = 1.0  # learning rate multiplied by this after every epoch


@dataclass
class TrainHistory:
    """Per-epoch mean training loss, validation loss, and timing."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    best_epoch: int = -1
    step_seconds: list[float] = field(default_factory=list)


def _batches(x0, d_ref, batch_size: int, gen: torch.Generator):
    order = torch.randperm(x0.shape[0], generator=gen)
    for i in range(0, len(order), batch_size):
        idx = order[i : i + batch_size]
        yield x0[idx], d_ref[idx]


class Trainer:
    """MPC-BCO (or BCO) trainer: Adam on the closed-loop imitation loss.

    ``train`` takes tensors of windows: first states ``x0`` (M, 6) and demonstrated offsets
    ``d_ref`` (M, T+1) for training and validation; keeps the parameters of the best
    validation epoch (restored at the end) and returns a :class:`TrainHistory`.
    """

    def __init__(
        self, policy: nn.Module, plant, config: TrainConfig, model: FrenetBicycle | None = None
    ):
        self.policy, self.plant, self.config, self.model = policy, plant, config, model
        self.optimizer = torch.optim.Adam(
            [p for p in policy.parameters() if p.requires_grad], lr=config.lr
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, config.lr_decay)

    @property
    def steps(self) -> int:
        return round(self.config.window_s / self.config.dt)

    @property
    def t_start(self) -> int:
        return round(self.config.t_start_s / self.config.dt)

    def loss(self, x0, d_ref) -> torch.Tensor:
        """The imitation loss of one batch of windows (differentiable)."""
        states = rollout(
            self.policy, self.plant, x0, self.steps, self.t_start, self.config.gradient, self.model
        )
        return imitation_loss(states, d_ref, self.t_start)

    def evaluate(self, x0, d_ref) -> float:
        """Mean imitation loss over windows, no gradients."""
        with torch.no_grad():
            losses = [
                self.loss(xb, db).item() * len(xb)
                for xb, db in _batches(x0, d_ref, self.config.batch_size, torch.Generator())
            ]
        return sum(losses) / x0.shape[0]

    def train(self, x0, d_ref, val_x0, val_d_ref, progress: bool = True) -> TrainHistory:
        cfg = self.config
        if d_ref.shape[1] != self.steps + 1:
            raise InvalidInputError(
                f"windows must have {self.steps + 1} samples (window {cfg.window_s} s at "
                f"{cfg.dt} s), got {d_ref.shape[1]}"
            )
        gen = torch.Generator().manual_seed(cfg.seed)
        hist = TrainHistory()
        best = self.evaluate(val_x0, val_d_ref)
        hist.val_loss.append(best)
        hist.train_loss.append(float("nan"))
        hist.seconds.append(0.0)
        hist.best_epoch = 0
        best_state = copy.deepcopy(self.policy.state_dict())
        bar: Any = range(1, cfg.epochs + 1)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(bar, desc="MPC-BCO", unit="epoch")
        for epoch in bar:
            t0 = time.perf_counter()
            losses = []
            for i, (xb, db) in enumerate(_batches(x0, d_ref, cfg.batch_size, gen)):
                if cfg.max_batches_per_epoch is not None and i >= cfg.max_batches_per_epoch:
                    break
                ts = time.perf_counter()
                self.optimizer.zero_grad()
                loss = self.loss(xb, db)
                loss.backward()
                if cfg.grad_clip is not None:
                    torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.grad_clip)
                self.optimizer.step()
                hist.step_seconds.append(time.perf_counter() - ts)
                losses.append(loss.item())
            self.scheduler.step()
            val = self.evaluate(val_x0, val_d_ref)
            hist.train_loss.append(sum(losses) / max(len(losses), 1))
            hist.val_loss.append(val)
            hist.seconds.append(time.perf_counter() - t0)
            if val < best:
                best, hist.best_epoch = val, epoch
                best_state = copy.deepcopy(self.policy.state_dict())
            if progress:
                bar.set_postfix(
                    train=f"{hist.train_loss[-1]:.3f}", val=f"{val:.3f}", best=f"{best:.3f}"
                )
        self.policy.load_state_dict(best_state)
        return hist


def pretrain_indirect(
    head: IndirectHead,
    context: torch.Tensor,
    target_d: torch.Tensor,
    epochs: int = 300,
    lr: float = 1e-2,
    seed: int = 0,
) -> list[float]:
    """Supervised learning of ``dbar_N = g(chi)``: ``chi`` (M, 7) at a 2 s window's start,
    ``target_d`` (M,) the demonstrated ``d`` at its end. Full-batch Adam on the MSE; returns
    the loss history."""
    torch.manual_seed(seed)
    opt = torch.optim.Adam(head.parameters(), lr=lr)
    hist = []
    for _ in range(epochs):
        opt.zero_grad()
        loss = (head.target(context) - target_d).pow(2).mean()
        loss.backward()
        opt.step()
        hist.append(loss.item())
    return hist


__all__ = [
    "BCResult",
    "IndirectHead",
    "MLPPolicy",
    "MPCPolicyNet",
    "StaticHead",
    "TrainConfig",
    "TrainHistory",
    "Trainer",
    "fit_bc",
    "imitation_loss",
    "pretrain_indirect",
    "rollout",
]
