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

import math
from typing import Any

import numpy as np
import torch

from .errors import InvalidInputError
from .ops import TORCH_OPS
from .problem import BoundParameters, MPCProblem, Nonlinear, real_array
from .validate import DTYPE, all_finite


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
    """No constant bound is NaN, and ``lower <= upper`` for a constraint whose bounds are both
    constants."""
    for value, which in ((c.lower, "lower"), (c.upper, "upper")):
        if (
            _constant(value)
            and np.isnan(real_array(value, f"{_kind(c)} {c.name!r}: {which}")).any()
        ):
            raise InvalidInputError(
                f"{_kind(c)} {c.name!r}: its {which} bound is NaN; give a number (or None, "
                f"-inf / inf, for no {which} bound)"
            )
    if not (_constant(c.lower) and _constant(c.upper)):
        return
    lo = real_array(c.lower, f"{_kind(c)} {c.name!r}: lower")
    hi = real_array(c.upper, f"{_kind(c)} {c.name!r}: upper")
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
    """Per call: ``lo <= hi`` for every batch element (``(B, rows)`` each; one comparison,
    which a NaN bound fails too)."""
    bad = ~(lo <= hi)
    if bool(bad.any()):
        b, j = (int(i) for i in torch.nonzero(bad)[0])
        elements = torch.nonzero(bad.any(dim=1)).reshape(-1).tolist()
        nan = torch.isnan(lo) | torch.isnan(hi)
        if bool(nan.any()):
            b, j = (int(i) for i in torch.nonzero(nan)[0])
            which = "lower" if bool(torch.isnan(lo[b, j])) else "upper"
            raise InvalidInputError(
                f"constraint {name!r}: its {which} bound is NaN for batch element(s) "
                f"{torch.nonzero(nan.any(dim=1)).reshape(-1).tolist()[:10]} (first: element {b}, "
                f"row {j}); the parameters (or the function of them) that give its bounds "
                "produce NaN there"
            )
        raise InvalidInputError(
            f"constraint {name!r}: lower bound {float(lo[b, j]):.6g} is above the upper bound "
            f"{float(hi[b, j]):.6g} for batch element(s) {elements[:10]} (first: element {b}, "
            f"row {j}); the parameters that give its bounds make it unsatisfiable there"
        )


# ------------------------------------------------------------------ finiteness of a linearization
_JACOBIAN_HINT = (
    "{what} is not differentiable at this point (sqrt, abs or a norm at 0, e.g. a distance "
    "sqrt((px - cx)^2 + (py - cy)^2) to a point the trajectory passes through): smooth it "
    "there (e.g. sqrt(d^2 + eps^2)) or give analytic jacobians="
)
_VALUE_HINT = (
    "{what} is not defined at this point (a division by zero, the log or sqrt of a negative "
    "number, an overflow): check the function and the state it is evaluated at"
)
_COST_HINT = (
    "the value of the term (a parameter, or a function of the parameters) is not finite for "
    "this element"
)


def _fmt(values: list[float], names) -> str:
    return ", ".join(f"{n}={v:.6g}" for n, v in zip(names, values, strict=True))


class _Piece:
    """One quantity of a linearization, for the search: ``tensor`` has the batch leading, then
    ``len(stages)`` stages of entries in row-major order (``(B, K, *entry)`` or
    ``(B, K * r)``); ``entry(i)`` names the flat entry ``i`` of a stage; ``point``: ``(x (B, K,
    nx), u (B, K, nu) or None)``, the linearization point of each stage, or None."""

    __slots__ = ("item", "quantity", "tensor", "stages", "entry", "point", "hint")

    def __init__(self, item, quantity, tensor, stages, entry, point, hint):
        self.item, self.quantity, self.tensor = item, quantity, tensor
        self.stages, self.entry, self.point, self.hint = stages, entry, point, hint


class LinearizationCheck:
    """Every quantity one condensing computes from the user's functions, kept by reference,
    and one check that they are finite (:meth:`check`).

    Recording keeps references only. The check is one ``isfinite`` per quantity (in NumPy on
    the CPU) and one answer for them all; only when it fails are the quantities named and
    searched stage by stage, to name the item, the batch element and the stage. ``elements``:
    the call's index of each batch element (None: the identity), for a condensing of a subset
    of the call's elements.
    """

    def __init__(self, dynamics, elements=None) -> None:
        self.states, self.inputs = tuple(dynamics.states), tuple(dynamics.inputs)
        self.elements = None if elements is None else list(elements)
        self.checked: list[torch.Tensor] = []
        self._recorded: list[tuple[Any, tuple]] = []  # (piece builder, its arguments)

    # ---- recording (on the hot path: references only)
    def dynamics(self, x_next, a, bm, xbar, ubar) -> None:
        """The model's ``F(xbar, ubar)``, ``A``, ``B`` ``(B, N, ...)`` at the point ``(xbar,
        ubar)``."""
        self.checked += [x_next, a, bm]
        self._recorded.append((self._dynamics_pieces, (x_next, a, bm, xbar, ubar)))

    def cost(self, terms, weights, refs, w, ref) -> None:
        """Each cost term's weight and reference ``(B, K * r)``; ``w``, ``ref`` all of them
        side by side (checked once)."""
        self.checked += [w, ref]
        self._recorded.append((self._cost_pieces, (terms, weights, refs)))

    def nonlinear(self, con, ks, h0, hx, hu, xk, uk) -> None:
        """A :class:`~lmpcil.mpc.problem.Nonlinear` group's ``h``, ``dh/dx``, ``dh/du`` at its
        stages ``ks`` (``(B, K, r, ...)``), taken at the points ``xk``, ``uk``."""
        self.checked += [h0, hx, hu] if con.uses_inputs else [h0, hx]
        self._recorded.append((self._nonlinear_pieces, (con, ks, h0, hx, hu, xk, uk)))

    # ---- the check
    def finite(self) -> bool:
        """Whether every checked quantity is finite (one ``isfinite`` per quantity, no
        search)."""
        if all(t.device.type == "cpu" for t in self.checked):
            # NumPy's isfinite costs a fraction of torch's on these arrays (measured: 45 us
            # against 330 us for the paper's problem at batch 128, 16 against 28 at batch 1)
            return all(all_finite(t) for t in self.checked)
        dev = self.checked[0].device
        flags = torch.stack([torch.isfinite(t.detach()).all().to(dev) for t in self.checked])
        return bool(flags.all())

    def check(self) -> None:
        """Raise :class:`~lmpcil.mpc.errors.NonFiniteLinearizationError` if a recorded
        quantity holds a NaN or an infinity."""
        if self.checked and not self.finite():
            self._search()

    # ---- the search (only when the check failed)
    def _call_index(self, b: int) -> int:
        return b if self.elements is None else self.elements[b]

    def _search(self) -> None:
        from .errors import NonFiniteLinearizationError

        first = None
        others: list[str] = []
        elements: set[int] = set()
        pieces = [pc for build, args in self._recorded for pc in build(*args)]
        for pc in pieces:
            t = pc.tensor.detach()
            if t.numel() == 0:
                continue
            batch, k = t.shape[0], len(pc.stages)
            flat = t.reshape(batch, k, -1)
            bad_entry = ~torch.isfinite(flat)
            bad = bad_entry.any(-1)
            if not bool(bad.any()):
                continue
            where = [self._call_index(b) for b in torch.nonzero(bad.any(1)).reshape(-1).tolist()]
            elements.update(where)
            if first is not None:
                others.append(f"{pc.item} ({pc.quantity}; elements {where[:10]})")
                continue
            b, j = (int(i) for i in torch.nonzero(bad)[0])
            e = int(torch.nonzero(bad_entry[b, j])[0])
            first = (pc, b, j, e, float(flat[b, j, e]))
        if first is None:  # pragma: no cover - a checked quantity failed, so one is found
            return
        pc, b, j, e, value = first
        stage = pc.stages[j]
        entry = f" ({pc.entry(e)})" if pc.entry is not None else ""
        at = ""
        if pc.point is not None:
            xs, us = pc.point
            at = f", at the linearization point [{_fmt(xs[b, j].detach().tolist(), self.states)}"
            if us is not None:
                at += f"; {_fmt(us[b, j].detach().tolist(), self.inputs)}"
            at += "]"
        call_b = self._call_index(b)
        also = f"; also not finite: {', '.join(others)}" if others else ""
        shown = "NaN" if math.isnan(value) else f"{value}"
        raise NonFiniteLinearizationError(
            f"the linearized MPC problem is not finite: {pc.item}: {pc.quantity} is {shown} for "
            f"batch element {call_b} at stage k={stage}{entry}{at}{also}. Batch elements with a "
            f"non-finite linearization: {sorted(elements)[:10]}"
            f"{' ...' if len(elements) > 10 else ''}. {pc.hint.format(what=pc.item)}. No QP is "
            "solved with such data (its answer would be NaN or arbitrary, hard or soft rows "
            "alike).",
            item=pc.item,
            quantity=pc.quantity,
            batch_index=call_b,
            stage=stage,
            elements=sorted(elements),
        )

    def _dynamics_pieces(self, x_next, a, bm, xbar, ubar) -> list[_Piece]:
        st, ins = self.states, self.inputs
        nx, nu = len(st), len(ins)
        ks = range(x_next.shape[1])
        point = (xbar, ubar)
        return [
            _Piece(
                "Dynamics",
                "F(x, u), the next state",
                x_next,
                ks,
                lambda i: f"component {st[i]}",
                point,
                _VALUE_HINT,
            ),
            _Piece(
                "Dynamics",
                "the Jacobian A = dF/dx",
                a,
                ks,
                lambda i: f"d{st[i // nx]}_next/d{st[i % nx]}",
                point,
                _JACOBIAN_HINT,
            ),
            _Piece(
                "Dynamics",
                "the Jacobian B = dF/du",
                bm,
                ks,
                lambda i: f"d{st[i // nu]}_next/d{ins[i % nu]}",
                point,
                _JACOBIAN_HINT,
            ),
            # the point itself (not checked: a non-finite state of the rollout shows in F one
            # stage before it)
            _Piece(
                "Dynamics",
                "the linearization point (the rollout of the model from x0)",
                xbar,
                ks,
                lambda i: f"state {st[i]}",
                None,
                "the model's rollout from x0 diverges (check the model and x0, or give a "
                "warm start)",
            ),
        ]

    def _cost_pieces(self, terms, weights, refs) -> list[_Piece]:
        out = []
        for term, wt, rf in zip(terms, weights, refs, strict=True):
            names = (*term.term.states, *term.term.inputs)
            r = len(names)
            for tensor, what in ((wt, "its weight"), (rf, "its reference")):
                out.append(
                    _Piece(
                        f"cost term {term.term.name!r}",
                        what,
                        tensor,
                        term.ks,
                        lambda i, names=names, r=r: f"row {names[i % r]}",
                        None,
                        _COST_HINT,
                    )
                )
        return out

    def _nonlinear_pieces(self, con, ks, h0, hx, hu, xk, uk) -> list[_Piece]:
        st, ins = self.states, self.inputs
        nx, nu = len(st), len(ins)
        item = f"Nonlinear {con.name!r}"
        point = (xk, uk if con.uses_inputs else None)
        out = [
            _Piece(item, "its value h", h0, ks, lambda i: f"row {i}", point, _VALUE_HINT),
            _Piece(
                item,
                "its Jacobian dh/dx",
                hx,
                ks,
                lambda i: f"row {i // nx}, d/d{st[i % nx]}",
                point,
                _JACOBIAN_HINT,
            ),
        ]
        if con.uses_inputs:
            out.append(
                _Piece(
                    item,
                    "its Jacobian dh/du",
                    hu,
                    ks,
                    lambda i: f"row {i // nu}, d/d{ins[i % nu]}",
                    point,
                    _JACOBIAN_HINT,
                )
            )
        return out


__all__ = [
    "LinearizationCheck",
    "check_bounds",
    "check_declaration",
    "check_parametric_bounds",
    "default_parameters",
]
