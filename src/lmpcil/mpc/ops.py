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
* ``mx.curvature(track, s)`` is the road curvature ``kappa(s)`` of a
  :class:`~lmpcil.track.Track` (periodic, piecewise linear in ``s``).

Example
-------
>>> def ode(x, u, p, mx):
...     pos, vel = mx.unstack(x)
...     (acc,) = mx.unstack(u)
...     return mx.stack([vel, acc - p["drag"] * vel])
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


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
    def curvature(track, s: torch.Tensor) -> torch.Tensor:
        """``kappa(s)`` of ``track`` (vmap-safe: no input validation here)."""
        fast = getattr(track, "curvature_unchecked", None)
        return fast(s) if fast is not None else track.curvature(s)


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
    def curvature(track, s: np.ndarray) -> np.ndarray:
        """``kappa(s)`` of a :class:`~lmpcil.track.Track` (its NumPy tables)."""
        return track.curvature_and_slope_numpy(s)[0]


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

    def curvature(self, track, s):
        """``kappa(s)`` of a piecewise-linear track as a CasADi expression.

        ``s mod L`` on a closed lap; then, on the segment ``i`` with ``s0_i <= s < s0_{i+1}``,
        ``kappa = kappa_start_i + slope_i (s - s0_i)``. The segment is selected by indicator
        products (derivative zero), so the first derivative is the segment's slope and the
        second is zero, as in the torch version. On an open road ``s`` is not wrapped, and
        two more pieces hold the end curvatures for ``s < 0`` and ``s >= L`` (slope 0, the
        same pieces and the same side of each knot as the torch search).
        """
        ca = self.ca
        length = float(track.length)
        knots = np.asarray(track.knots, dtype=np.float64)
        segs = track.segments
        if not getattr(track, "closed", True):
            inner = self._segment_pieces(track, s, knots)
            return ca.if_else(
                s < 0.0,
                segs[0].kappa_start,
                ca.if_else(s >= length, segs[-1].kappa_end, inner),
            )
        return self._segment_pieces(track, s - length * ca.floor(s / length), knots)

    @staticmethod
    def _segment_pieces(track, sm, knots):
        """``sum_i [s0_i <= sm < s0_{i+1}] (kappa_start_i + slope_i (sm - s0_i))``, the first
        and last indicators open to the left and right."""
        n = len(track.segments)
        kappa = 0
        for i, seg in enumerate(track.segments):
            piece = seg.kappa_start + seg.slope * (sm - knots[i])
            if n == 1:
                return piece
            if i == 0:
                ind = sm < knots[1]
            elif i == n - 1:
                ind = sm >= knots[i]
            else:
                ind = (sm >= knots[i]) * (sm < knots[i + 1])
            kappa = kappa + ind * piece
        return kappa


TORCH_OPS = TorchOps()
NUMPY_OPS = NumpyOps()


def numpy_fast_path(*values) -> bool:
    """Whether a NumPy evaluation may stand in for torch on these values: every tensor is a
    plain (not :mod:`torch.func`-wrapped) float64 CPU tensor and none needs a gradient now
    (autograd off, or no ``requires_grad``). Non-tensors (numbers, None) do not count."""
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


def casadi_ops(ca: Any) -> CasadiOps:
    """The CasADi namespace for the ``casadi`` module ``ca``."""
    return CasadiOps(ca)


__all__ = [
    "NUMPY_OPS",
    "TORCH_OPS",
    "CasadiOps",
    "NumpyOps",
    "TorchOps",
    "casadi_ops",
    "numpy_fast_path",
]
