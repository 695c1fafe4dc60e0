"""A batched primal-dual interior-point QP solver in torch (device-agnostic, no numpy).

Solves, for the whole batch at once (one vectorized Mehrotra predictor-corrector iteration for
all elements; converged elements are frozen by a mask)::

    min 1/2 v'Hv + g'v   s.t.   l <= C v <= u          H (B, n, n), C (B, m, n), l, u (B, m)

as ``G v + s = h``, ``s >= 0`` with ``G = [C; -C]``, ``h = [u; -l]``. An infinite bound becomes
the row ``0 v + s = 1`` (its dual goes to zero; no big-M constant). Each iteration factors the
reduced ``n x n`` system ``H + G' diag(z/s) G`` by a batched Cholesky (``n = 20`` here, so the
cost is a few small batched products). The answer is handed to :func:`lmpcil.mpc.polish.polish`,
which identifies the active set and makes the solution exact; so the tolerance only needs to
separate active from inactive rows.

Infeasibility: a primal-infeasible element does not converge and its duals grow without bound
along a Farkas certificate (``G'z -> 0``, ``h'z < 0``); it is reported ``"infeasible"`` with the
rows whose normalized dual exceeds ``1e-3`` as the certificate's rows.

Everything stays on the input tensors' device: the same code runs on CPU and CUDA.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class TorchSolution:
    """Batched result: primal ``v`` (B, n), duals ``y`` (B, m) in OSQP's sign convention
    (``y > 0`` at an active upper bound), ``converged`` and ``infeasible`` (B,) masks,
    ``iterations`` (B,), ``certificate`` (B, m) rows of an infeasibility certificate."""

    v: torch.Tensor
    y: torch.Tensor
    converged: torch.Tensor
    infeasible: torch.Tensor
    iterations: torch.Tensor
    certificate: torch.Tensor


def _max_step(x: torch.Tensor, dx: torch.Tensor) -> torch.Tensor:
    """Largest ``a <= 1`` with ``x + a dx >= 0`` per element (B,)."""
    ratio = torch.where(dx < 0, -x / dx, torch.full_like(x, float("inf")))
    return ratio.amin(-1).clamp(max=1.0)


def _direction(G, Gt, chol, rd, rp, s, z, rc):
    """Newton direction of the KKT system with complementarity right-hand side ``rc``."""
    rhs = -rd - (Gt @ ((z * rp - rc) / s).unsqueeze(-1)).squeeze(-1)
    dv = torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)
    ds = -rp - (G @ dv.unsqueeze(-1)).squeeze(-1)
    dz = (-rc - z * ds) / s
    return dv, ds, dz


def ipm_solve(
    H: torch.Tensor,
    g: torch.Tensor,
    C: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    tol: float = 1e-9,
    max_iter: int = 60,
) -> TorchSolution:
    """Solve the batched QP by Mehrotra's predictor-corrector method (no autograd)."""
    with torch.no_grad():
        batch, n = g.shape
        m = lower.shape[-1]
        fin_u, fin_l = torch.isfinite(upper), torch.isfinite(lower)
        G = torch.cat((C * fin_u.unsqueeze(-1), -C * fin_l.unsqueeze(-1)), dim=1)
        h = torch.cat(
            (
                torch.where(fin_u, upper, torch.ones_like(upper)),
                torch.where(fin_l, -lower, torch.ones_like(lower)),
            ),
            dim=1,
        )
        Gt = G.transpose(1, 2)
        scale = 1.0 + torch.maximum(g.abs().amax(-1), h.abs().amax(-1))
        chol = torch.linalg.cholesky_ex(H)[0]
        v = torch.cholesky_solve(-g.unsqueeze(-1), chol).squeeze(-1)
        s = (h - (G @ v.unsqueeze(-1)).squeeze(-1)).clamp(min=1.0)
        z = torch.ones_like(s)
        active = torch.ones(batch, dtype=torch.bool, device=g.device)
        iters = torch.zeros(batch, dtype=torch.long, device=g.device)
        k2 = 2 * m
        for _ in range(max_iter):
            rd = (H @ v.unsqueeze(-1)).squeeze(-1) + g + (Gt @ z.unsqueeze(-1)).squeeze(-1)
            rp = (G @ v.unsqueeze(-1)).squeeze(-1) + s - h
            mu = (s * z).sum(-1) / max(k2, 1)
            err = torch.maximum(torch.maximum(rd.abs().amax(-1), rp.abs().amax(-1)), mu)
            done = err <= tol * scale
            active = active & ~done
            if not bool(active.any()):
                break
            iters = iters + active.long()
            d = z / s
            K = H + Gt @ (d.unsqueeze(-1) * G)
            chol, info = torch.linalg.cholesky_ex(K)
            ok = info == 0
            active = active & ok

            # predictor (affine scaling)
            dv, ds, dz = _direction(G, Gt, chol, rd, rp, s, z, s * z)
            a_aff = torch.minimum(_max_step(s, ds), _max_step(z, dz))
            mu_aff = ((s + a_aff.unsqueeze(-1) * ds) * (z + a_aff.unsqueeze(-1) * dz)).sum(-1)
            sigma = (mu_aff / (mu * max(k2, 1))).clamp(min=0.0, max=1.0) ** 3
            # corrector
            rc = s * z + ds * dz - (sigma * mu).unsqueeze(-1)
            dv, ds, dz = _direction(G, Gt, chol, rd, rp, s, z, rc)
            alpha = 0.99 * torch.minimum(_max_step(s, ds), _max_step(z, dz))
            alpha = torch.where(active, alpha.clamp(max=1.0), torch.zeros_like(alpha))
            a = alpha.unsqueeze(-1)
            v = v + a * torch.nan_to_num(dv)
            s = (s + a * torch.nan_to_num(ds)).clamp(min=1e-300)
            z = (z + a * torch.nan_to_num(dz)).clamp(min=1e-300)
        rd = (H @ v.unsqueeze(-1)).squeeze(-1) + g + (Gt @ z.unsqueeze(-1)).squeeze(-1)
        rp = (G @ v.unsqueeze(-1)).squeeze(-1) + s - h
        mu = (s * z).sum(-1) / max(k2, 1)
        err = torch.maximum(torch.maximum(rd.abs().amax(-1), rp.abs().amax(-1)), mu)
        converged = err <= 1e3 * tol * scale
        # Farkas: z grows, G'z/|z| -> 0 and h'z/|z| < 0 for a primal-infeasible element.
        zn = z / z.abs().amax(-1, keepdim=True).clamp(min=1e-300)
        farkas = ((Gt @ zn.unsqueeze(-1)).squeeze(-1).abs().amax(-1) < 1e-6 * scale) & (
            (h * zn).sum(-1) < -1e-9
        )
        # Only a Farkas direction proves infeasibility: an element merely stopped early is
        # "approximate" and goes to the polish (and the DAQP retry), never reported infeasible.
        infeasible = ~converged & farkas
        cert = (zn[:, :m] > 1e-3) | (zn[:, m:] > 1e-3)
        y = z[:, :m] * fin_u - z[:, m:] * fin_l
        return TorchSolution(v, y, converged, infeasible, iters, cert & infeasible.unsqueeze(-1))


class TorchIPMBackend:
    """Forward backend ``solver="torch"``: :func:`ipm_solve` on the tensors' own device.

    ``torch_native = True`` tells :func:`lmpcil.mpc.qp.solve_batch` to keep the data in torch
    (no numpy round trip). Options: ``tol`` (default 1e-9) and ``max_iter`` (default 60).
    """

    name = "torch"
    torch_native = True

    def __init__(self, tol: float = 1e-9, max_iter: int = 60):
        self.tol, self.max_iter = float(tol), int(max_iter)

    def reset(self) -> None:
        """Nothing is cached."""

    def solve_torch(self, H, g, C, lower, upper) -> TorchSolution:
        """Solve on the tensors' device."""
        return ipm_solve(H, g, C, lower, upper, self.tol, self.max_iter)

    def solve(self, H, g, C, lower, upper):
        """numpy in, :class:`~lmpcil.mpc.backends.base.RawSolution` out (for generic use)."""
        import numpy as np

        from .base import RawSolution

        sol = self.solve_torch(
            *(torch.as_tensor(a, dtype=torch.float64) for a in (H, g, C, lower, upper))
        )
        status = [
            "infeasible" if bool(i) else ("solved" if bool(c) else "approximate")
            for c, i in zip(sol.converged, sol.infeasible, strict=True)
        ]
        certs = [np.nonzero(r.numpy())[0] for r in sol.certificate]
        return RawSolution(sol.v.numpy(), sol.y.numpy(), status, sol.iterations.numpy(), certs)


__all__ = ["TorchIPMBackend", "TorchSolution", "ipm_solve"]
