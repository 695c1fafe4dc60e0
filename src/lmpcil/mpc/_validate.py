"""Input checks shared by the package (raise, never assert)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from .errors import InvalidInputError, UnknownOptionError

DTYPE = torch.float64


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
