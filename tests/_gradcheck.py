"""The suite's one finite-difference helper, :func:`central_difference`, and the gradient checks
built on it: central differences of a layer's own output against its autograd gradient, in
``x0`` and ``theta`` together (imports torch only, so the layer's isolated tests can use it).

Every test that compares a derivative with finite differences calls :func:`central_difference`
with its own step (and, where it needs one, its own stencil); the tolerances stay in the tests.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import torch
from conftest import F64


def _as_tensor(value) -> torch.Tensor:
    """``value`` as a tensor (a Python number as a float64 one)."""
    return value if isinstance(value, torch.Tensor) else torch.tensor(value, dtype=F64)


def central_difference(
    fn: Callable[[torch.Tensor], torch.Tensor | float],
    z: torch.Tensor,
    eps: float | Sequence[float] = 1e-6,
    *,
    batched: bool = False,
    indices: Iterable[int] | None = None,
    stencil: int = 2,
) -> torch.Tensor:
    """Central differences of ``fn`` at ``z``, one column (the last dimension) per perturbed
    entry; ``z`` is not modified and ``fn`` runs under :func:`torch.no_grad`.

    Parameters
    ----------
    fn
        The function, ``z -> tensor`` (or a Python number).
    z
        The point. With ``batched=False`` every entry of ``z`` (flattened, row-major) is
        perturbed alone. With ``batched=True`` ``z`` is ``(B, n)`` and column ``j`` is perturbed
        in every row at once: the rows must be independent problems (row ``b`` of ``fn(z)``
        depends on ``z[b]`` only), so that one pair of calls gives the whole column.
    eps
        The step, one number or one per perturbed entry (column).
    indices
        Which entries (flat indices) or, batched, which columns to perturb; all by default.
    stencil
        ``2``: ``(f(z + h) - f(z - h)) / 2h``; ``4``: the fourth-order
        ``(8 (f(z + h) - f(z - h)) - (f(z + 2h) - f(z - 2h))) / 12h``.

    Returns
    -------
    torch.Tensor
        ``fn(z).shape + (k,)`` for ``k`` perturbed entries (columns).
    """
    if stencil not in (2, 4):
        raise ValueError(f"stencil must be 2 or 4, got {stencil!r}")
    if batched and z.dim() != 2:
        raise ValueError(
            f"batched central differences need z of shape (B, n), got {tuple(z.shape)}"
        )
    count = z.shape[1] if batched else z.numel()
    idx = list(range(count)) if indices is None else list(indices)
    steps = [eps] * len(idx) if isinstance(eps, int | float) else list(eps)
    if len(steps) != len(idx):
        raise ValueError(f"{len(steps)} steps for {len(idx)} perturbed entries")
    z = z.detach()
    cols = []
    with torch.no_grad():
        for i, h in zip(idx, steps, strict=True):
            e = torch.zeros_like(z)
            if batched:
                e[:, i] = h
            else:
                e.view(-1)[i] = h
            diff = _as_tensor(fn(z + e)) - _as_tensor(fn(z - e))
            if stencil == 2:
                cols.append(diff / (2 * h))
            else:
                far = _as_tensor(fn(z + 2 * e)) - _as_tensor(fn(z - 2 * e))
                cols.append((8 * diff - far) / (12 * h))
    return torch.stack(cols, dim=-1)


def fd_gradient(mpc, loss, x0, theta, runtime=None, scale=None):
    """Central differences of ``loss(mpc(x0, theta))`` (B,) in every column of ``x0`` and
    ``theta``, ``(B, nx + P)`` (per element: the elements are independent); step
    ``1e-6 * scale[j]`` in column ``j``."""
    nx = x0.shape[1]
    cols = nx + theta.shape[1]
    scale = scale if scale is not None else [1.0] * cols

    def fn(z):
        return loss(mpc(z[:, :nx].contiguous(), z[:, nx:].contiguous(), runtime))

    return central_difference(
        fn, torch.cat((x0, theta), dim=1), [1e-6 * s for s in scale], batched=True
    )


def gradient(mpc, loss, x0, theta, runtime=None):
    """``d loss(mpc(x0, theta)).sum() / d(x0, theta)``, ``(B, nx + P)``, and the result."""
    xr, tr = x0.clone().requires_grad_(True), theta.clone().requires_grad_(True)
    res = mpc(xr, tr, runtime)
    gx, gt = torch.autograd.grad(loss(res).sum(), (xr, tr))
    return torch.cat((gx, gt), dim=1), res


def rel_error(a, b):
    """The largest per-element relative error ``|a - b| / |b|``."""
    return ((a - b).norm(dim=1) / b.norm(dim=1)).max().item()
