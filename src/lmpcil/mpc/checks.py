"""A declaration checked when a layer is built: every user function evaluated once.

:func:`check_declaration` evaluates the model (``ode``, ``step``) and every nonlinear row
(``h``) once at a sample point -- the zero state and input, or ``Dynamics(sample=(x, u))``
where the model is not defined at zero -- with every parameter at its default (or at the
value a :class:`~lmpcil.mpc.problem.Parametrization` fixes), and checks what comes back: the
shape (one entry per state, one per declared row), that it is finite, and that every
constant bound has ``lower <= upper``. Each error names the declaration item
(``Dynamics ode``, ``Nonlinear 'comfort'``, ``Box 'accel'``), what was expected and what came.
Bounds that depend on parameters are checked per call and per batch element (in
:mod:`lmpcil.mpc.condense`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ._validate import DTYPE
from .errors import InvalidInputError
from .ops import TORCH_OPS
from .problem import BoundParameters, MPCProblem, Nonlinear


def _kind(c) -> str:
    return type(c).__name__


def sample_point(problem: MPCProblem) -> tuple[torch.Tensor, torch.Tensor]:
    """The point user functions are evaluated at: ``(1, nx)`` state and ``(1, nu)`` input."""
    dyn = problem.dynamics
    if dyn.sample is None:
        return torch.zeros(1, dyn.nx, dtype=DTYPE), torch.zeros(1, dyn.nu, dtype=DTYPE)
    x, u = (torch.as_tensor(v, dtype=DTYPE).reshape(1, -1) for v in dyn.sample)
    return x, u


def default_parameters(bound: BoundParameters) -> dict[str, torch.Tensor]:
    """Every parameter at its default (or fixed) value, as ``(1, *shape)`` tensors."""
    out = {}
    for name, par in bound.declared.items():
        value = bound.fixed[name] if name in bound.fixed else par.default
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), par.dims)
        out[name] = torch.as_tensor(np.array(arr), dtype=DTYPE).reshape(1, *par.dims)
    return out


def _call(what: str, fn, *args) -> Any:
    try:
        return fn(*args)
    except InvalidInputError:
        raise
    except Exception as exc:
        raise InvalidInputError(
            f"{what} failed when evaluated at the sample point (state and input zero, or "
            f"Dynamics(sample=(x, u)), parameters at their defaults): {type(exc).__name__}: "
            f"{exc}"
        ) from exc


def _check_output(what: str, out, count: int, unit: str, hint: str) -> torch.Tensor:
    if not isinstance(out, torch.Tensor):
        raise InvalidInputError(
            f"{what} returned a {type(out).__name__}, expected a tensor of {count} {unit}; {hint}"
        )
    if out.ndim == 0 or out.shape[-1] != count or out.numel() != count:
        got = 1 if out.ndim == 0 else out.shape[-1]
        raise InvalidInputError(
            f"{what} returned {got} {unit} (shape {tuple(out.shape)} for a batch of one), "
            f"expected {count}; {hint}"
        )
    if not bool(torch.isfinite(out).all()):
        raise InvalidInputError(
            f"{what} is not finite at the sample point (state and input zero, parameters at "
            f"their defaults): {out.detach().reshape(-1).tolist()}; if the model is not "
            "defined there, give a point where it is: Dynamics(sample=(x, u))"
        )
    return out


def _constant(value) -> bool:
    return value is not None and not isinstance(value, str) and not callable(value)


def check_bounds(c) -> None:
    """``lower <= upper`` for a constraint whose bounds are both constants."""
    if not (_constant(c.lower) and _constant(c.upper)):
        return
    lo = np.asarray(c.lower, dtype=np.float64)
    hi = np.asarray(c.upper, dtype=np.float64)
    try:
        lo_b, hi_b = np.broadcast_arrays(lo, hi)
    except ValueError as exc:
        raise InvalidInputError(
            f"{_kind(c)} {c.name!r}: lower (shape {lo.shape}) and upper (shape {hi.shape}) "
            "bounds do not broadcast against each other"
        ) from exc
    bad = np.argwhere(np.atleast_1d(lo_b > hi_b))
    if bad.size:
        where = tuple(int(i) for i in bad[0]) if lo_b.ndim else ()
        at = f" at index {where}" if lo_b.ndim else ""
        raise InvalidInputError(
            f"{_kind(c)} {c.name!r}: lower bound {float(lo_b[where])} is above the upper bound "
            f"{float(hi_b[where])}{at}; no point satisfies it (a hard constraint would be "
            "infeasible): swap or correct the bounds"
        )


def check_declaration(problem: MPCProblem, bound: BoundParameters) -> None:
    """Evaluate every user function of ``problem`` once and check what it returns.

    Raises
    ------
    InvalidInputError
        Naming the declaration item, what was expected and what came.
    """
    dyn = problem.dynamics
    x, u = sample_point(problem)
    p = default_parameters(bound)
    states = ", ".join(dyn.states)
    if dyn.ode is not None:
        out = _call("Dynamics ode", dyn.ode, x, u, p, TORCH_OPS)
        _check_output(
            "Dynamics ode",
            out,
            dyn.nx,
            "components",
            f"return mx.stack([...]) with one derivative per state ({states}), in order",
        )
    if dyn.step is not None:
        out = _call("Dynamics step", dyn.step, x, u, p)
        _check_output(
            "Dynamics step",
            out,
            dyn.nx,
            "components",
            f"return the next state, one entry per state ({states}), in order",
        )
    if dyn.rollout is not None:  # must be repeated steps: two steps from the sample point
        inputs = u.unsqueeze(1).expand(1, 2, dyn.nu)
        with torch.no_grad():
            out = _call("Dynamics rollout", dyn.rollout, x, inputs, p)
            one = dyn(x, u, p)
            want = torch.stack((x, one, dyn(one, u, p)), dim=1)
        if not isinstance(out, torch.Tensor) or tuple(out.shape) != tuple(want.shape):
            got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
            raise InvalidInputError(
                f"Dynamics rollout returned {got} for x0 (1, {dyn.nx}) and inputs (1, 2, "
                f"{dyn.nu}); expected the states (1, 3, {dyn.nx}), x0 first"
            )
        gap = float((out - want).abs().max())
        if not gap <= 1e-9 * max(1.0, float(want.abs().max())):
            raise InvalidInputError(
                f"Dynamics rollout differs from repeated steps of the model by {gap:.3g} at the "
                "sample point; it must simulate the same discrete model (x0 first)"
            )
    for c in problem.constraints:
        check_bounds(c)
        if isinstance(c, Nonlinear):
            out = _call(f"Nonlinear {c.name!r} h", c.h, x, u, p, TORCH_OPS)
            _check_output(
                f"Nonlinear {c.name!r}: h",
                out,
                c.rows,
                "rows",
                "return one entry per declared row, or declare the rows h returns",
            )


def check_parametric_bounds(name: str, lo: torch.Tensor, hi: torch.Tensor) -> None:
    """Per call: ``lo <= hi`` for every batch element (``(B, rows)`` each; one comparison)."""
    bad = lo > hi
    if bool(bad.any()):
        b, j = (int(i) for i in torch.nonzero(bad)[0])
        elements = torch.nonzero(bad.any(dim=1)).reshape(-1).tolist()
        raise InvalidInputError(
            f"constraint {name!r}: lower bound {float(lo[b, j]):.6g} is above the upper bound "
            f"{float(hi[b, j]):.6g} for batch element(s) {elements[:10]} (first: element {b}, "
            f"row {j}); the parameters that give its bounds make it unsatisfiable there"
        )


__all__ = ["check_bounds", "check_declaration", "check_parametric_bounds", "default_parameters"]
