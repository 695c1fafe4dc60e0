"""Policies ``a_t = MPC(s_t, theta(chi_t))`` and their parameter heads, and the MLP baseline.

* :class:`StaticHead` (the paper's projections: weights through softplus, offset
  ``(w/2) tanh(z)``) and :class:`IndirectHead` (an MLP from the 7 look-ahead curvatures to the
  terminal target ``dbar_N``), and :class:`ContextHead` (D1's cost with the road ahead: static
  weights and the offset reference ``dbar`` from an MLP of the look-ahead curvatures).
* :class:`MPCPolicyNet`: the MPC as the last layer, the context ``chi_t`` (curvature ahead)
  not differentiated; :class:`MLPPolicy`: the baseline (no MPC, no constraints).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, cast

import torch
from torch import nn

from ..errors import InvalidInputError
from ..mpc.validate import DTYPE
from ..paper import DELTA, TH, VY, D, R, S


def inverse_softplus(y: float) -> float:
    """``z`` with ``softplus(z) = y`` (``y > 0``)."""
    if y <= 0:
        raise InvalidInputError(f"softplus target must be > 0, got {y}")
    return y + math.log(-math.expm1(-y))


class StaticHead(nn.Module):
    """Static MPC cost parameters ``(W_d, W_th, W_dd, dbar)`` with the paper's projections.

    ``W = softplus(z_W)`` (non-negative) and ``dbar = (w/2) tanh(z_dbar)`` (inside the lane);
    initial values ``(1, 1, 1, 0)`` by default. ``forward(context)`` ignores the context and
    returns a dict of ``(B,)`` tensors for :class:`~lmpcil.problems.lane_keeping.QPMPC`.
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


class ContextHead(nn.Module):
    """D1's cost with the road ahead: ``dbar = (w/2) tanh(g(chi))`` and static weights.

    ``g`` is an MLP 7 -> ``hidden`` -> ``hidden`` -> 1 (ReLU) of the curvatures 0-30 m ahead
    every 5 m (D2's context, scaled by ``kappa_scale``); the weights ``W_d, W_th, W_dd`` are
    :class:`StaticHead`'s (``softplus``, initial ``init_weights``). The reference stays inside
    the lane by the same projection as the static ``dbar``, so the controller can cut a curve
    and never aim off the road.
    """

    names = ("W_d", "W_th", "W_dd", "dbar")

    def __init__(
        self,
        lane_width: float,
        hidden: int = 32,
        kappa_scale: float = 100.0,
        init_weights: tuple[float, float, float] = (1.0, 1.0, 1.0),
        seed: int = 0,
    ):
        super().__init__()
        torch.manual_seed(seed)
        self.net = _mlp((7, hidden, hidden, 1))
        self.kappa_scale = kappa_scale
        self.half_width = lane_width / 2.0
        self.z = nn.Parameter(
            torch.tensor([inverse_softplus(float(w)) for w in init_weights], dtype=DTYPE)
        )

    def target(self, context: torch.Tensor) -> torch.Tensor:
        """``dbar`` [m] of each context row: ``(B,)`` from ``(B, 7)``, ``(B, K)`` from
        ``(B, K, 7)`` (one context per stage)."""
        return self.half_width * torch.tanh(self.net(context * self.kappa_scale).squeeze(-1))

    def values(self) -> dict[str, float]:
        """The static weights as floats (``dbar`` depends on the road ahead)."""
        w = torch.nn.functional.softplus(self.z).detach()
        return {"W_d": float(w[0]), "W_th": float(w[1]), "W_dd": float(w[2])}

    def forward(self, context: torch.Tensor) -> dict[str, torch.Tensor]:
        """The cost's parameters from the context: ``(B, 7)`` gives ``dbar`` ``(B,)`` (the
        paper's one reference), ``(B, K, 7)`` gives ``(B, K, 1)`` (one per stage, for an MPC
        built with ``LaneKeepingConfig(stage_reference=True)``)."""
        if context.ndim not in (2, 3) or context.shape[-1] != 7:
            raise InvalidInputError(
                "the context must be (B, 7) look-ahead curvatures or (B, K, 7), one row per "
                f"stage, got shape {tuple(context.shape)}"
            )
        batch = context.shape[0]
        w = torch.nn.functional.softplus(self.z)
        dbar = self.target(context)
        return {
            "W_d": w[0].expand(batch),
            "W_th": w[1].expand(batch),
            "W_dd": w[2].expand(batch),
            "dbar": dbar if context.ndim == 2 else dbar.unsqueeze(-1),
        }


class StiffnessScaleHead(nn.Module):
    """Another head's parameters and a learned model term: ``stiffness_scale = exp(z)``, which
    multiplies both cornering stiffnesses of the MPC's model (initial ``init``, 1: the model as
    given). MPC-BCO then learns the model's tire stiffness with the cost, as the paper's
    parameter vector allows; the MPC's parametrization must list ``stiffness_scale`` as
    learnable (:meth:`lmpcil.studies.experiments.Experiment.make_policy` with
    ``learn_stiffness``).
    """

    def __init__(self, inner: nn.Module, init: float = 1.0):
        super().__init__()
        if not (isinstance(init, int | float) and math.isfinite(init) and init > 0):
            raise InvalidInputError(f"the initial stiffness scale must be > 0, got {init!r}")
        self.inner = inner
        self.z_scale = nn.Parameter(torch.tensor(math.log(float(init)), dtype=DTYPE))

    @property
    def names(self) -> tuple[str, ...]:
        return (*getattr(self.inner, "names", ()), "stiffness_scale")

    def scale(self) -> float:
        """The current stiffness scale."""
        return float(torch.exp(self.z_scale).detach())

    def target(self, context: torch.Tensor) -> torch.Tensor:
        """The inner head's target (an indirect or context head)."""
        return cast(Any, self.inner).target(context)

    def values(self) -> dict[str, float]:
        """The inner head's values (when it has them) and the stiffness scale."""
        inner = cast(Any, self.inner).values() if hasattr(self.inner, "values") else {}
        return {**inner, "stiffness_scale": self.scale()}

    def forward(self, context: torch.Tensor) -> dict[str, torch.Tensor]:
        out = self.inner(context)
        return {**out, "stiffness_scale": torch.exp(self.z_scale).expand(context.shape[0])}


class MPCPolicyNet(nn.Module):
    """``u = MPC(x, head(chi(x)))`` with ``chi`` the look-ahead curvature (not differentiated)."""

    def __init__(self, head: nn.Module, mpc, track):
        super().__init__()
        self.head = head
        self.mpc = mpc
        self.track = track
        self.last_info = None
        self._warm = None

    def reset(self, warm=None) -> None:
        """Start the next call cold, or from ``warm`` (call at the start of every rollout):
        along a rollout each call starts from the previous one's solution (``warm=``)."""
        self._warm = warm
        self.last_info = None

    def stage_stations(self, x: torch.Tensor) -> torch.Tensor | None:
        """The predicted station of each stage ``k = 1..N-1`` of the horizon, ``(B, N-1)``
        (``s_k = s_0 + k dt vx``, at the speed of the MPC's model), when the MPC declares one
        offset reference per stage (``LaneKeepingConfig(stage_reference=True)``); else None."""
        from ..problems.lane_keeping import LaneKeepingConfig

        cfg = getattr(self.mpc, "config", None)
        if not (isinstance(cfg, LaneKeepingConfig) and cfg.stage_reference):
            return None
        step = cfg.dt * float(self.mpc.vehicle.vx)
        k = torch.arange(1, cfg.horizon, dtype=x.dtype, device=x.device)
        return x[:, S].detach().unsqueeze(-1) + step * k

    def context(self, x: torch.Tensor) -> torch.Tensor:
        """The head's input, not differentiated: the curvatures 0-30 m ahead of the car
        ``(B, 7)``, or ahead of each stage's predicted station ``(B, N-1, 7)`` when the MPC
        declares one reference per stage (:meth:`stage_stations`)."""
        stations = self.stage_stations(x)
        s = x[:, S].detach() if stations is None else stations
        return self.track.lookahead(s).detach()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        chi = self.context(x)
        try:
            res = self.mpc(x, self.head(chi), warm=self._warm)
        except Exception:
            self._warm = None  # a failed call: the next one starts cold
            raise
        self._warm = res.warm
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


__all__ = [
    "ContextHead",
    "IndirectHead",
    "MLPPolicy",
    "MPCPolicyNet",
    "StaticHead",
    "inverse_softplus",
]
