"""Gradient checks shared by the layer's tests: central differences of a layer's own output
against its autograd gradient, in ``x0`` and ``theta`` together (imports torch only, so the
layer's isolated tests can use it)."""

from __future__ import annotations

import torch
from conftest import F64


def fd_gradient(mpc, loss, x0, theta, runtime=None, scale=None):
    """Central differences of ``loss(mpc(x0, theta))`` (B,) in every column of ``x0`` and
    ``theta`` (per element: the elements are independent)."""
    nx = x0.shape[1]
    cols = nx + theta.shape[1]
    scale = scale if scale is not None else [1.0] * cols
    out = torch.zeros(x0.shape[0], cols, dtype=F64)
    with torch.no_grad():
        for j in range(cols):
            eps = 1e-6 * scale[j]
            vals = []
            for sgn in (1.0, -1.0):
                x, t = x0.clone(), theta.clone()
                if j < nx:
                    x[:, j] += sgn * eps
                else:
                    t[:, j - nx] += sgn * eps
                vals.append(loss(mpc(x, t, runtime)))
            out[:, j] = (vals[0] - vals[1]) / (2 * eps)
    return out


def gradient(mpc, loss, x0, theta, runtime=None):
    """``d loss(mpc(x0, theta)).sum() / d(x0, theta)``, ``(B, nx + P)``, and the result."""
    xr, tr = x0.clone().requires_grad_(True), theta.clone().requires_grad_(True)
    res = mpc(xr, tr, runtime)
    gx, gt = torch.autograd.grad(loss(res).sum(), (xr, tr))
    return torch.cat((gx, gt), dim=1), res


def rel_error(a, b):
    """The largest per-element relative error ``|a - b| / |b|``."""
    return ((a - b).norm(dim=1) / b.norm(dim=1)).max().item()
