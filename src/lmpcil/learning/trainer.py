"""MPC-BCO: behavioural cloning from observations through a differentiable MPC (Algorithm 1).

* :class:`Trainer`: Adam on ``L = sum_{t >= t_s} (d_t - d*_t)^2`` (mean over the batch),
  validation each epoch, best checkpoint kept, progress bar.
* :func:`pretrain_indirect`: supervised learning of the indirect controller on 2 s windows.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import torch
from torch import nn

from ..errors import InvalidInputError
from ..paper import DT
from ..vehicle import FrenetBicycle
from .heads import ContextHead, IndirectHead
from .rollout import imitation_loss, rollout


@dataclass
class TrainConfig:
    """MPC-BCO / BCO training settings (paper: T = 10 s, t_s = 5 s, batches of 10, Adam).

    These are the trainer's defaults, for a policy trained on its own; the study's runs train
    with :data:`lmpcil.studies.settings.STUDY_TRAINING` (8 epochs, rate 0.1, the model's
    gradient, decay 0.85), which :class:`~lmpcil.studies.ExperimentSettings` holds. A
    study's settings become a config through :meth:`from_settings`, the one mapping.
    """

    epochs: int = 20
    batch_size: int = 10
    lr: float = 0.05
    window_s: float = 10.0
    t_start_s: float = 5.0
    dt: float = DT
    gradient: str = "plant"
    seed: int = 0
    max_batches_per_epoch: int | None = None
    grad_clip: float | None = 10.0
    lr_decay: float = 1.0  # learning rate multiplied by this after every epoch
    #: The rate of a head's static weights (its parameter ``z``: the cost weights of
    #: :class:`~lmpcil.learning.StaticHead` and :class:`~lmpcil.learning.ContextHead`) in a
    #: parameter group of their own; None: ``lr`` for every parameter. A context head's
    #: network and its static weights then learn at rates of their own scale.
    static_lr: float | None = None

    @classmethod
    def from_settings(cls, settings, base: TrainConfig | None = None, **changes) -> TrainConfig:
        """The config of a study's ``settings`` (a dataclass instance): each field of this
        class that ``settings`` has a field of the same name for is taken from it, the
        others from ``base`` (default: this class's defaults), then ``changes``.

        Raises :class:`InvalidInputError` if ``settings`` is not a dataclass instance or a
        key of ``changes`` is not a field of this class.

        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Sizes:
        ...     lr: float = 0.2
        ...     stride_s: float = 5.0
        >>> cfg = TrainConfig.from_settings(Sizes(), epochs=3)
        >>> cfg.lr, cfg.epochs, cfg.gradient
        (0.2, 3, 'plant')
        """
        if not is_dataclass(settings) or isinstance(settings, type):
            raise InvalidInputError(
                f"settings must be a dataclass instance (e.g. an ExperimentSettings), got "
                f"{type(settings).__name__}"
            )
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(changes) - set(names))
        if unknown:
            raise InvalidInputError(f"{unknown} are not TrainConfig fields; its fields are {names}")
        held = {f.name for f in fields(settings)}
        taken = {name: getattr(settings, name) for name in names if name in held}
        return replace(cls() if base is None else base, **{**taken, **changes})


@dataclass
class TrainHistory:
    """Per-epoch mean training loss, validation loss, and timing."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    best_epoch: int = -1
    step_seconds: list[float] = field(default_factory=list)


def _groups(policy: nn.Module, config: TrainConfig) -> list[dict]:
    """The optimizer's parameter groups: every trainable parameter at ``config.lr``, or, with
    ``config.static_lr``, the static weights (parameters named ``z``) at that rate and the
    others at ``lr``."""
    trainable = [(n, p) for n, p in policy.named_parameters() if p.requires_grad]
    if config.static_lr is None:
        return [{"params": [p for _, p in trainable]}]
    static = [p for n, p in trainable if n.rsplit(".", 1)[-1] == "z"]
    rest = [p for n, p in trainable if n.rsplit(".", 1)[-1] != "z"]
    groups: list[dict] = [{"params": rest}] if rest else []
    if static:
        groups.append({"params": static, "lr": float(config.static_lr)})
    return groups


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
        self.optimizer = torch.optim.Adam(_groups(policy, config), lr=config.lr)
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
    head: IndirectHead | ContextHead,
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
    "TrainConfig",
    "TrainHistory",
    "Trainer",
    "pretrain_indirect",
]
