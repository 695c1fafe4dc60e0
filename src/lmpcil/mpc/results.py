"""What a layer call returns, shared by the QP layer (:class:`~lmpcil.mpc.layer.LinearizedMPC`)
and the NLP layer (:class:`~lmpcil.mpc.nlp.NLPMPC`): :class:`MPCResult` (the plan and its
:class:`MPCInfo` report) and :class:`WarmStart` (where the next call may start).

Neither layer imports the other; both import these.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .errors import InvalidInputError
from .validate import DTYPE, as_tensor, check_finite


@dataclass
class MPCInfo:
    """Per-element solver report of one call (batch leading).

    ``status``: ``"solved"`` (KKT point certified to round-off), ``"solved_inaccurate"`` (the
    solver's finite answer, uncertified) or the solver's status; ``iterations``: solver iterations
    of the last QP; ``sqp_iterations``: linearizations done; ``sqp_step``: last change of the
    linearization point; ``active``: constraint name -> (B, K, rows) mask of active rows;
    ``slacks``: soft constraint name -> (B, K, rows) slack; ``slack``: all soft rows' slacks
    (B, S) side by side (zeros (B, N) when no group is soft); ``kkt_error``: largest KKT
    violation of the QP; ``solved_by``: per element ``"warm_active_set"`` (the shifted active set
    of the previous call, certified by the polish: no solver ran), ``"hard_rows_first"`` (a
    call with soft rows answered by the QP without its slack columns, solved by the solver:
    every slack at zero, the exact penalty holding), ``"solver"``, ``"solver+daqp"`` (the
    solver's active set needed DAQP's to certify) or ``"solver+lsq"`` (certified by
    least-squares multipliers).
    Per element, what is known of the successive linearization: ``sqp_status`` --
    ``"converged"`` (the last step of the linearization point is at most ``sqp_tol``),
    ``"not_converged"`` (``sqp_iters`` ran out; ``sqp_step`` is how far it still moved) or
    ``"rti"`` (one linearization, the real-time iteration); ``sqp_converged`` the same as a
    (B,) mask; ``sqp_iterations_each`` (B,) the linearizations of each element
    (``sqp_iterations`` is their largest); ``linearization`` the ``(xbar, ubar)`` of the QP
    that gave each answer.
    ``info.active_<name>`` is ``active[name]`` flattened to (B, K * rows), e.g.
    ``info.active_accel`` (B, N) for a group ``accel`` of one row per stage.
    """

    status: list[str]
    iterations: torch.Tensor
    sqp_iterations: int
    sqp_step: torch.Tensor
    active: dict[str, torch.Tensor]
    slacks: dict[str, torch.Tensor]
    slack: torch.Tensor
    kkt_error: torch.Tensor
    solved_by: list[str] = field(default_factory=list)
    linearization: tuple[torch.Tensor, torch.Tensor] | None = None
    sqp_converged: torch.Tensor | None = None
    sqp_iterations_each: torch.Tensor | None = None
    sqp_status: list[str] = field(default_factory=list)

    def __getattr__(self, name: str):
        if name.startswith("active_"):
            active = self.__dict__.get("active", {})
            group = name[len("active_") :]
            if group in active:
                return active[group].flatten(1)
        raise AttributeError(f"{type(self).__name__!s} has no attribute {name!r}")


@dataclass(frozen=True)
class WarmStart:
    """What a call may start from, given explicitly: ``mpc(x0, theta, warm=...)``.

    A layer holds nothing between calls: the same arguments give the same answer. Along a
    closed loop the previous step's answer is the natural start, and the layer returns it
    ready as ``result.warm`` (or pass the result itself: ``warm=result``): the next call
    linearizes along that solution shifted by one stage, and, with ``warm_active_set``, first
    tries its active set shifted by one stage. :meth:`from_inputs` is a start from outside
    (e.g. a demonstration's recent inputs): the call linearizes along those inputs from its own
    ``x0`` and guesses no active set. Nothing here is differentiated.

    Attributes
    ----------
    u : torch.Tensor
        ``(B, N, nu)`` inputs.
    x : torch.Tensor or None
        ``(B, N+1, nx)`` states of the solution that produced ``u`` (None: inputs only).
    active : tuple of torch.Tensor, optional
        The QP's rows at their lower and upper bound (the layer's own; ``(B, m)`` each).
    solutions : list, optional
        The NLP layer's per-element solutions (its primal-dual warm start).
    """

    u: torch.Tensor
    x: torch.Tensor | None = None
    active: tuple[torch.Tensor, torch.Tensor] | None = None
    solutions: list | None = None

    @classmethod
    def from_inputs(cls, u) -> WarmStart:
        """A start from inputs alone (``(B, N, nu)``): linearize along them from ``x0``."""
        t = as_tensor(u, "warm-start inputs")
        if t.ndim != 3:
            raise InvalidInputError(
                f"warm-start inputs must have shape (batch, N, nu), got {tuple(t.shape)}"
            )
        check_finite(t, "warm-start inputs")
        return cls(t.detach())


@dataclass
class MPCResult:
    """Output of a layer call: ``u0`` (B, nu), ``u`` (B, N, nu), ``x`` (B, N+1, nx), ``info``,
    and ``warm``, the :class:`WarmStart` for the next step of a closed loop."""

    u0: torch.Tensor
    u: torch.Tensor
    x: torch.Tensor
    info: MPCInfo
    warm: WarmStart | None = None


def as_warm_start(warm) -> WarmStart | None:
    """``warm`` as a :class:`WarmStart`: None, a WarmStart or an :class:`MPCResult`."""
    if warm is None or isinstance(warm, WarmStart):
        return warm
    if isinstance(warm, MPCResult):
        return warm.warm
    raise InvalidInputError(
        f"warm must be None, a WarmStart or the MPCResult of a previous call, got "
        f"{type(warm).__name__}"
    )


def attached_zeros(x0: torch.Tensor, p, *shapes) -> list[torch.Tensor]:
    """Zero tensors of ``shapes`` (float64, on ``x0``'s device) that depend on ``x0`` and on
    every parameter tensor of ``p`` that needs a gradient (with a factor 0): the empty answer
    of a batch of 0, through which a backward pass reaches the inputs with empty gradients."""
    anchor = x0.sum() * 0.0
    for t in p.values():
        if isinstance(t, torch.Tensor) and t.requires_grad and t.is_floating_point():
            anchor = anchor + t.sum().to(anchor.dtype) * 0.0
    return [torch.zeros(s, dtype=DTYPE, device=x0.device) + anchor for s in shapes]


__all__ = ["MPCInfo", "MPCResult", "WarmStart", "as_warm_start", "attached_zeros"]
