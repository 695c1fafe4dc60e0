"""Input checks shared by the package (raise, never assert).

The one place every layer's checks come from (the generic layer, the vehicles, the road, the
human model, learning and the studies): tensors (:func:`as_tensor`, :func:`check_finite`,
:func:`check_last_dim`, :func:`check_batched`, :func:`check_state`), options
(:func:`check_option`) and scalars (:func:`check_number`, :func:`check_count`). Each raises
:class:`~lmpcil.mpc.errors.InvalidInputError` (or :class:`UnknownOptionError`) naming the input,
what it must be and what it was.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Integral
from typing import Any

import numpy as np
import torch

from .errors import InvalidInputError, UnknownOptionError

__all__ = [
    "DTYPE",
    "all_finite",
    "as_tensor",
    "check_batched",
    "check_count",
    "check_finite",
    "check_last_dim",
    "check_number",
    "check_option",
    "check_real",
    "check_state",
]

DTYPE = torch.float64

#: what :func:`check_number` refuses outright (never cast to a float)
_NOT_NUMBERS = (
    bool,
    str,
    bytes,
    bytearray,
    memoryview,
    complex,
    np.bool_,
    np.complexfloating,
    np.datetime64,
    np.timedelta64,
)


def _complex_refused(name: str, what: str) -> InvalidInputError:
    return InvalidInputError(
        f"{name} is complex ({what}); the layer takes real numbers only (a cast would drop the "
        f"imaginary part silently): pass real values (e.g. its .real, if the imaginary part is "
        "zero)"
    )


def check_real(x, name: str) -> None:
    """Raise :class:`InvalidInputError` naming ``name`` if ``x`` is complex (a complex tensor,
    NumPy array or number, or a sequence holding one): casting it would drop the imaginary
    part with at most a warning."""
    if isinstance(x, torch.Tensor):
        if x.is_complex():
            raise _complex_refused(name, f"dtype {x.dtype}")
        return
    dtype = getattr(x, "dtype", None)
    if isinstance(x, complex) or (isinstance(dtype, np.dtype) and dtype.kind == "c"):
        raise _complex_refused(name, type(x).__name__ if dtype is None else f"dtype {dtype}")
    if isinstance(x, (list, tuple)):
        for item in x:
            check_real(item, name)


def as_tensor(x, name: str, dtype: torch.dtype = DTYPE) -> torch.Tensor:
    """Convert ``x`` to a tensor of ``dtype`` (keeping autograd history if it already is one).

    A complex ``x`` is refused (:func:`check_real`), never cast."""
    if isinstance(x, torch.Tensor):
        if x.dtype == dtype:
            return x
        check_real(x, name)
        return x.to(dtype)
    check_real(x, name)
    try:
        return torch.as_tensor(x, dtype=dtype)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InvalidInputError(
            f"{name}: cannot convert {type(x).__name__} to a tensor of real numbers ({exc})"
        ) from exc


def all_finite(x: torch.Tensor) -> bool:
    """Whether every entry of the real tensor ``x`` is finite: NumPy's ``isfinite`` on the CPU
    (a fraction of torch's cost per call on the layer's small arrays), torch's elsewhere."""
    if x.device.type == "cpu" and not x.is_conj() and not x.is_neg():
        return bool(np.isfinite((x.detach() if x.requires_grad else x).numpy()).all())
    return bool(torch.isfinite(x).all())


def check_finite(x: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`InvalidInputError` naming the first non-finite entry of ``x``."""
    if not all_finite(x):
        bad = torch.nonzero(~torch.isfinite(x))[0].tolist()
        raise InvalidInputError(
            f"{name} contains a non-finite value (NaN or inf) at index {tuple(bad)}"
        )
    return x


def check_last_dim(x: torch.Tensor, n: int, name: str, what: str = "") -> torch.Tensor:
    """Raise unless ``x`` has shape ``(..., n)`` with at least one dimension."""
    if x.ndim == 0 or x.shape[-1] != n:
        extra = f" ({what})" if what else ""
        raise InvalidInputError(f"{name} must have shape (..., {n}){extra}, got {tuple(x.shape)}")
    return x


def check_batched(x: torch.Tensor, trailing: Sequence[int], name: str) -> torch.Tensor:
    """Raise unless ``x`` has shape ``(batch, *trailing)``."""
    if x.ndim != len(trailing) + 1 or tuple(x.shape[1:]) != tuple(trailing):
        want = ", ".join(["batch", *map(str, trailing)])
        raise InvalidInputError(f"{name} must have shape ({want}), got {tuple(x.shape)}")
    return x


def check_option(value: str, allowed: Sequence[str], name: str) -> str:
    """Raise :class:`UnknownOptionError` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise UnknownOptionError(
            f"unknown {name} {value!r}; expected one of: {', '.join(map(repr, allowed))}"
        )
    return value


def check_state(x0, nx: int, names) -> torch.Tensor:
    """``x0`` as a float64 ``(batch, nx)`` tensor (a ``(nx,)`` state becomes batch 1)."""
    x0 = as_tensor(x0, "x0")
    what = f"state ({', '.join(names)})"
    if x0.ndim == 0 or x0.shape[-1] != nx:
        raise InvalidInputError(f"x0 must have shape (..., {nx}) ({what}), got {tuple(x0.shape)}")
    x0 = check_finite(x0, "x0")
    if x0.ndim == 1:
        x0 = x0.unsqueeze(0)
    if x0.ndim != 2:
        raise InvalidInputError(
            f"x0 must have shape (batch, {nx}) or ({nx},), got {tuple(x0.shape)}"
        )
    return x0


def check_number(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    open_low: bool = False,
    open_high: bool = False,
) -> float:
    """``value`` as a finite Python float, in ``[low, high]`` (``open_low`` / ``open_high``
    exclude the bound); raise :class:`InvalidInputError` naming ``name`` otherwise.

    A bool, a string or a complex number is refused (never cast); a NumPy or torch scalar
    (one element) is accepted.

    >>> check_number(2, "dt", low=0.0, open_low=True)
    2.0
    >>> check_number(0.0, "dt", low=0.0, open_low=True)
    Traceback (most recent call last):
    ...
    lmpcil.mpc.errors.InvalidInputError: dt must be > 0, got 0.0
    """
    if isinstance(value, _NOT_NUMBERS):
        raise InvalidInputError(f"{name} must be a real number, got {value!r}")
    if isinstance(value, (torch.Tensor, np.ndarray)):
        if isinstance(value, torch.Tensor):
            if value.requires_grad:
                raise InvalidInputError(
                    f"{name} must be a plain number, got a tensor that requires grad (its "
                    "gradient would be dropped): pass float(value.detach())"
                )
            real = not (value.dtype.is_complex or value.dtype == torch.bool)
        else:
            real = value.dtype.kind in "iuf"
        if not real:
            raise InvalidInputError(f"{name} must be a real number, got dtype {value.dtype}")
        if math.prod(value.shape) != 1:
            raise InvalidInputError(f"{name} must be a scalar, got shape {tuple(value.shape)}")
        value = value.item() if isinstance(value, np.ndarray) else value.cpu().item()
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(out):
        raise InvalidInputError(f"{name} must be finite, got {value!r}")
    if low is not None and (out <= low if open_low else out < low):
        raise InvalidInputError(f"{name} must be {'>' if open_low else '>='} {low:g}, got {out}")
    if high is not None and (out >= high if open_high else out > high):
        raise InvalidInputError(f"{name} must be {'<' if open_high else '<='} {high:g}, got {out}")
    return out


def check_count(value: Any, name: str, least: int = 0, *, what: str = "") -> int:
    """``value`` as a Python int ``>= least`` (a bool, a float such as ``2.0`` or a string is
    refused); ``what`` is appended to the message, e.g. why the bound is there.

    >>> check_count(3, "epochs", 1)
    3
    >>> check_count(0, "epochs", 1)
    Traceback (most recent call last):
    ...
    lmpcil.mpc.errors.InvalidInputError: epochs must be an integer >= 1, got 0
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Integral) or value < least:
        raise InvalidInputError(
            f"{name} must be an integer >= {least}, got {value!r}" + (f" ({what})" if what else "")
        )
    return int(value)
