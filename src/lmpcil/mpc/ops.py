"""A small math namespace that both torch and CasADi satisfy.

A model, a nonlinear constraint or a bound written against this namespace (the argument
conventionally called ``mx``) is the single definition of that function: the QP layer
evaluates it on batched torch tensors, :class:`~lmpcil.mpc.nlp.NLPMPC` on CasADi symbols. There is
no second hand-written copy of any model.

Conventions
-----------
* A vector is unpacked into its components with ``mx.unstack(x)`` and packed with
  ``mx.stack([...])``. In torch a component is a tensor of the leading (batch) shape, in CasADi
  a scalar expression.
* Plain arithmetic (``+ - * / **``) works on both, so formulas need nothing else; the
  elementary functions below are the ones allowed.
* ``mx.piecewise_linear(table, s)`` evaluates a :class:`PiecewiseLinear` function of one
  variable (a lookup table: pieces ``value_i + slope_i (s - base_i)``, optionally periodic),
  e.g. a road's curvature ``kappa(s)``, which a road hands over as such a table.

Example
-------
>>> def ode(x, u, p, mx):
...     pos, vel = mx.unstack(x)
...     (acc,) = mx.unstack(u)
...     return mx.stack([vel, acc - p["drag"] * vel])
"""

from __future__ import annotations

import contextvars
from typing import Any

import numpy as np
import torch


class PiecewiseLinear:
    """A piecewise-linear function of one variable, evaluated by every namespace.

    ``f(s) = value_i + slope_i (s - base_i)`` on piece ``i``, where piece ``i`` holds
    ``breaks_{i-1} <= s < breaks_i`` (the first piece is open to the left, the last to the
    right). With ``period`` the argument is first taken modulo the period. A road hands its
    curvature over as such a table (``mx.piecewise_linear(road.curvature_table, s)``), so the
    layer's math knows tables, not roads.

    Parameters
    ----------
    breaks : array_like, shape (n - 1,)
        Sorted boundaries between the ``n`` pieces.
    base, value, slope : array_like, shape (n,)
        Per piece: the point ``base_i``, the value there and the slope.
    period : float, optional
        Period of ``s`` (``None``: not periodic; pieces beyond the ends extrapolate).
    """

    def __init__(self, breaks, base, value, slope, period: float | None = None):
        self.breaks = np.ascontiguousarray(breaks, dtype=np.float64).reshape(-1)
        self.base = np.asarray(base, dtype=np.float64).reshape(-1)
        self.value = np.asarray(value, dtype=np.float64).reshape(-1)
        self.slope = np.asarray(slope, dtype=np.float64).reshape(-1)
        n = self.value.shape[0]
        if (
            not (self.base.shape[0] == self.slope.shape[0] == n >= 1)
            or self.breaks.shape[0] != n - 1
        ):
            raise ValueError(
                f"PiecewiseLinear: {n} pieces need {n} bases and slopes and {n - 1} breaks, got "
                f"{self.base.shape[0]}, {self.slope.shape[0]} and {self.breaks.shape[0]}"
            )
        if n > 1 and not bool(np.all(np.diff(self.breaks) >= 0)):
            raise ValueError("PiecewiseLinear: breaks must be sorted")
        if period is not None and not period > 0:
            raise ValueError(f"PiecewiseLinear: period must be > 0, got {period}")
        self.period = None if period is None else float(period)
        self.intercept = self.value - self.slope * self.base  # f = intercept_i + slope_i s
        self._cache: dict[torch.device, tuple[torch.Tensor, ...]] = {}

    def _tensors(self, device: torch.device) -> tuple[torch.Tensor, ...]:
        cached = self._cache.get(device)
        if cached is None:
            cached = tuple(
                torch.as_tensor(a, dtype=torch.float64, device=device)
                for a in (self.breaks, self.intercept, self.slope)
            )
            self._cache[device] = cached
        return cached

    def torch(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f(s), df/ds)`` of a float64 tensor of any shape, unchecked and vmap-safe (the
        piece search is on ``s.detach()``; ``index_select`` batches under vmap)."""
        breaks, intercept, slope = self._tensors(s.device)
        sm = torch.remainder(s, self.period) if self.period is not None else s
        idx = torch.searchsorted(breaks, sm.detach().contiguous(), right=True)
        flat = idx.reshape(-1)
        a = torch.index_select(intercept, 0, flat).reshape(idx.shape)
        b = torch.index_select(slope, 0, flat).reshape(idx.shape)
        return a + b * sm, b

    def numpy(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(f(s), df/ds)`` of a float64 NumPy array (the same search as :meth:`torch`)."""
        sm = np.remainder(s, self.period) if self.period is not None else s
        idx = np.searchsorted(self.breaks, sm, side="right")
        b = self.slope[idx]
        return self.intercept[idx] + b * sm, b

    def __repr__(self) -> str:
        per = "" if self.period is None else f", period={self.period:g}"
        return f"PiecewiseLinear({len(self.value)} pieces{per})"


class TorchOps:
    """The namespace on torch tensors (batched over any leading dimensions).

    Every function is vmap-compatible (no data-dependent Python control flow), so models
    written against it can be differentiated by :mod:`torch.func`.
    """

    name = "torch"
    sin = staticmethod(torch.sin)
    cos = staticmethod(torch.cos)
    tan = staticmethod(torch.tan)
    atan = staticmethod(torch.atan)
    atan2 = staticmethod(torch.atan2)
    sqrt = staticmethod(torch.sqrt)
    exp = staticmethod(torch.exp)
    log = staticmethod(torch.log)
    tanh = staticmethod(torch.tanh)
    fabs = staticmethod(torch.abs)
    where = staticmethod(torch.where)
    minimum = staticmethod(torch.minimum)
    maximum = staticmethod(torch.maximum)

    @staticmethod
    def unstack(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Components of a ``(..., n)`` tensor, each ``(...)``."""
        return x.unbind(-1)

    @staticmethod
    def stack(parts) -> torch.Tensor:
        """A ``(..., n)`` tensor from ``n`` components (scalars are broadcast)."""
        parts = list(parts)
        ref = next((p for p in parts if isinstance(p, torch.Tensor) and p.ndim > 0), None)
        if ref is None:
            ref = next(p for p in parts if isinstance(p, torch.Tensor))
        shape = torch.broadcast_shapes(*(p.shape for p in parts if isinstance(p, torch.Tensor)))
        return torch.stack(
            [torch.as_tensor(p, dtype=ref.dtype, device=ref.device).expand(shape) for p in parts],
            dim=-1,
        )

    @staticmethod
    def piecewise_linear(table: PiecewiseLinear, s: torch.Tensor) -> torch.Tensor:
        """``table(s)`` (vmap-safe: no input validation here)."""
        return table.torch(s)[0]


class NumpyOps:
    """The namespace on NumPy arrays: the no-autograd fast paths of the built-in models and
    the plant (a NumPy call on a tiny array costs a fraction of a torch operator's dispatch).

    Same functions as :class:`TorchOps`; components are arrays of the leading shape.
    """

    name = "numpy"
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tan = staticmethod(np.tan)
    atan = staticmethod(np.arctan)
    atan2 = staticmethod(np.arctan2)
    sqrt = staticmethod(np.sqrt)
    exp = staticmethod(np.exp)
    log = staticmethod(np.log)
    tanh = staticmethod(np.tanh)
    fabs = staticmethod(np.abs)
    where = staticmethod(np.where)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)

    @staticmethod
    def unstack(x: np.ndarray) -> tuple[np.ndarray, ...]:
        """Components of a ``(..., n)`` array, each ``(...)`` (views)."""
        return tuple(x[..., i] for i in range(x.shape[-1]))

    @staticmethod
    def stack(parts) -> np.ndarray:
        """A ``(..., n)`` array from ``n`` components (scalars are broadcast)."""
        parts = np.broadcast_arrays(*parts)
        return np.stack(parts, axis=-1)

    @staticmethod
    def piecewise_linear(table: PiecewiseLinear, s: np.ndarray) -> np.ndarray:
        """``table(s)`` on a NumPy array."""
        return table.numpy(s)[0]


class CasadiOps:
    """The namespace on CasADi symbols (``SX``/``MX``); built by :func:`casadi_ops`."""

    name = "casadi"

    def __init__(self, ca: Any):
        self.ca = ca
        for fn in ("sin", "cos", "tan", "atan", "atan2", "sqrt", "exp", "log", "tanh", "fabs"):
            setattr(self, fn, getattr(ca, fn))
        self.where, self.minimum, self.maximum = ca.if_else, ca.fmin, ca.fmax

    def unstack(self, x) -> tuple:
        """Components of a CasADi column vector."""
        return tuple(x[i] for i in range(int(x.shape[0])))

    def stack(self, parts):
        """A CasADi column vector from components."""
        return self.ca.vertcat(*parts)

    def piecewise_linear(self, table: PiecewiseLinear, s):
        """``table(s)`` as a CasADi expression.

        ``s - P floor(s / P)`` for a periodic table; then, with piece ``i`` holding
        ``breaks_{i-1} <= s < breaks_i``, ``f(s) = A(s) + B(s) s`` where ``A`` and ``B`` are the
        first piece's intercept and slope plus, for every break ``k`` at or below ``s``, the
        change of intercept and slope there (a step ``s >= breaks_k`` times a constant): the
        sum telescopes to piece ``i``'s ``value_i + slope_i (s - base_i)``. The steps have
        derivative zero, so the first derivative is ``B(s)``, the piece's slope (the same
        subexpression: the Jacobian costs nothing more), the second zero, as in the torch
        version, and each break belongs to the piece on its right, as in the torch search.
        One comparison and two multiply-adds per break, where a sum of one indicator product
        per piece took about twice that and again as much in its derivative.
        """
        ca = self.ca
        if table.period is not None:
            s = s - table.period * ca.floor(s / table.period)
        intercept = table.value - table.slope * table.base  # piece i: intercept_i + slope_i s
        a, b = float(intercept[0]), float(table.slope[0])
        if len(table.value) == 1:
            return a + b * s
        da, db = np.diff(intercept), np.diff(table.slope)
        for k, brk in enumerate(table.breaks.tolist()):
            step = s >= brk
            a = a + step * float(da[k])
            b = b + step * float(db[k])
        return a + b * s


TORCH_OPS = TorchOps()
NUMPY_OPS = NumpyOps()


_FAST_PATHS: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "lmpcil_fast_paths", default=True
)


class fast_paths:  # noqa: N801 - used like a function: ``with fast_paths(False): ...``
    """Switch the NumPy / compiled no-autograd paths off (``with fast_paths(False): ...``) or on.

    Every fast path of the package (the models' NumPy and numba kernels, CasADi-evaluated
    Jacobians, the NumPy polish and elimination) asks :func:`numpy_fast_path`; with the paths
    off, everything runs in torch, as on a GPU. For checking that both give the same answers
    (tested to 1e-12) and for debugging. The switch holds for the current thread (or asyncio
    task) only.
    """

    def __init__(self, enabled: bool = True):
        self.enabled = bool(enabled)

    def __enter__(self) -> fast_paths:
        self._token = _FAST_PATHS.set(self.enabled)
        return self

    def __exit__(self, *exc) -> None:
        _FAST_PATHS.reset(self._token)


def numpy_fast_path(*values) -> bool:
    """Whether a NumPy evaluation may stand in for torch on these values: every tensor is a
    plain (not :mod:`torch.func`-wrapped) float64 CPU tensor and none needs a gradient now
    (autograd off, or no ``requires_grad``). Non-tensors (numbers, None) do not count. Always
    False inside ``with fast_paths(False)``."""
    if not _FAST_PATHS.get():
        return False
    grad = torch.is_grad_enabled()
    wrapped = getattr(torch._C._functorch, "is_functorch_wrapped_tensor", None)
    for v in values:
        if not isinstance(v, torch.Tensor):
            continue
        if (
            v.dtype != torch.float64
            or v.device.type != "cpu"
            or (grad and v.requires_grad)
            or (wrapped is not None and wrapped(v))
        ):
            return False
    return True


def numpy_forward(*values) -> bool:
    """Whether an autograd function with its own backward may compute its forward in NumPy:
    every tensor a plain (not :mod:`torch.func`-wrapped) float64 CPU tensor, with or without
    ``requires_grad``. Always False inside ``with fast_paths(False)``."""
    if not _FAST_PATHS.get():
        return False
    wrapped = getattr(torch._C._functorch, "is_functorch_wrapped_tensor", None)
    return all(
        v.dtype == torch.float64
        and v.device.type == "cpu"
        and not (wrapped is not None and wrapped(v))
        for v in values
    )


def to_numpy(t: torch.Tensor) -> np.ndarray:
    """A tensor's values as a NumPy array (detached, on the CPU; no copy where it is there)."""
    return t.detach().cpu().numpy()


def casadi_ops(ca: Any) -> CasadiOps:
    """The CasADi namespace for the ``casadi`` module ``ca``."""
    return CasadiOps(ca)


__all__ = [
    "NUMPY_OPS",
    "PiecewiseLinear",
    "TORCH_OPS",
    "CasadiOps",
    "NumpyOps",
    "TorchOps",
    "casadi_ops",
    "fast_paths",
    "numpy_fast_path",
    "numpy_forward",
    "to_numpy",
]
