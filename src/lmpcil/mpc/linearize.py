"""Linearization: the model and the nonlinear constraints along a trajectory, batched.

``x_{k+1} ~ A_k x_k + B_k u_k + c_k`` with ``c_k = F(xbar_k, ubar_k) - A_k xbar_k - B_k ubar_k``
and ``h(x_k, u_k) ~ h(xbar_k, ubar_k) + Hx_k (x_k - xbar_k) + Hu_k (u_k - ubar_k)``.

Jacobians are the model's analytic ones when it provides them; otherwise
:func:`torch.func.jacfwd` vmapped over batch and horizon together (one call: the leading
dimensions are flattened into the vmap dimension, never looped over in Python).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import torch
from torch.func import jacfwd, vmap

from .ops import TORCH_OPS


class BroadcastParams(Mapping):
    """Parameter values ``(B, *shape)`` seen as ``(B, *lead, *shape)`` (expanded on access)."""

    def __init__(self, p: Mapping[str, torch.Tensor], lead: tuple[int, ...]):
        self._p, self._lead = p, lead
        self._cache: dict[str, torch.Tensor] = {}

    def __getitem__(self, name: str) -> torch.Tensor:
        out = self._cache.get(name)
        if out is None:
            v = self._p[name]
            batch, shape = v.shape[0], tuple(v.shape[1:])
            view = v.reshape(batch, *([1] * len(self._lead)), *shape)
            out = view.expand(batch, *self._lead, *shape)
            self._cache[name] = out
        return out

    def __iter__(self):
        return iter(self._p)

    def __len__(self) -> int:
        return len(self._p)


def broadcast_params(p: Mapping[str, torch.Tensor], lead: tuple[int, ...]) -> BroadcastParams:
    """``p`` (values ``(B, *shape)``) broadcast over the extra leading dimensions ``lead``."""
    return BroadcastParams(p, lead)


def autodiff_jacobians(
    fn: Callable, x: torch.Tensor, u: torch.Tensor, p: Mapping[str, torch.Tensor]
):
    """``(fn(x, u, p), dfn/dx, dfn/du)`` by ``vmap(jacfwd)`` over all leading dimensions.

    ``x`` ``(..., nx)``, ``u`` ``(..., nu)``, ``p[name]`` ``(..., *shape)``; ``fn`` returns
    ``(..., r)``. Returns ``(..., r)``, ``(..., r, nx)``, ``(..., r, nu)``.
    """
    lead = x.shape[:-1]
    names = list(p)
    count = int(torch.tensor(lead).prod()) if len(lead) else 1
    xf = x.reshape(count, x.shape[-1])
    uf = u.reshape(count, u.shape[-1])
    pf = [p[n].reshape(count, *p[n].shape[len(lead) :]) for n in names]

    def one(xi, ui, *pv):
        out = fn(xi, ui, dict(zip(names, pv, strict=True)))
        return out, out

    jac = jacfwd(one, argnums=(0, 1), has_aux=True)
    (jx, ju), val = vmap(jac)(xf, uf, *pf)
    r = val.shape[-1]
    return (
        val.reshape(*lead, r),
        jx.reshape(*lead, r, x.shape[-1]),
        ju.reshape(*lead, r, u.shape[-1]),
    )


def dynamics_jacobians(dynamics, x: torch.Tensor, u: torch.Tensor, p: Mapping[str, torch.Tensor]):
    """``(F(x, u), A, B)`` of the problem's dynamics at ``x`` ``(B, N, nx)``, ``u`` ``(B, N, nu)``.

    ``p`` holds ``(B, *shape)`` values; they are broadcast over the horizon here.
    """
    pb = broadcast_params(p, tuple(x.shape[1:-1]))
    if dynamics.jacobians is not None:
        return dynamics.jacobians(x, u, pb)
    return autodiff_jacobians(dynamics.__call__, x, u, {k: pb[k] for k in pb})


def constraint_jacobians(con, x: torch.Tensor, u: torch.Tensor, p: Mapping[str, torch.Tensor]):
    """``(h, Hx, Hu)`` of a :class:`~lmpcil.mpc.problem.Nonlinear` at ``(B, K, .)`` points."""
    pb = broadcast_params(p, tuple(x.shape[1:-1]))
    if con.jacobians is not None:
        return con.jacobians(x, u, pb)

    def h(xi, ui, pi):
        return con.h(xi, ui, pi, TORCH_OPS)

    return autodiff_jacobians(h, x, u, {k: pb[k] for k in pb})


def rollout(
    dynamics, x0: torch.Tensor, inputs: torch.Tensor, p: Mapping[str, torch.Tensor], native=None
) -> torch.Tensor:
    """States ``(B, T+1, nx)`` from ``x0`` ``(B, nx)`` under ``inputs`` ``(B, T, nu)``.

    ``native``: a :class:`~lmpcil.mpc.native.NativeJacobians` whose CasADi step is used where
    no gradient is needed (the same numbers to round-off), in one call for the whole rollout
    (:meth:`~lmpcil.mpc.native.NativeJacobians.rollout`)."""
    whole = native.rollout(x0, inputs, p) if native is not None else None
    if whole is not None:
        return torch.cat((x0.unsqueeze(1), whole), dim=1)
    xs = [x0]
    for k in range(inputs.shape[1]):
        nxt = native.step(xs[-1], inputs[:, k], p) if native is not None else None
        xs.append(dynamics(xs[-1], inputs[:, k], p) if nxt is None else nxt)
    return torch.stack(xs, dim=1)


__all__ = [
    "BroadcastParams",
    "autodiff_jacobians",
    "broadcast_params",
    "constraint_jacobians",
    "dynamics_jacobians",
    "rollout",
]
