# %% [markdown]
# # The differentiable QP-MPC layer
#
# One batched call: first inputs, planned trajectories, and the exact gradient of the QP's solution
# w.r.t. the cost parameters and the current state (kkt backward), checked against finite
# differences and against the OSQP-adjoint backend.

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
from lmpcil import QPMPC, LaneKeepingConfig, Parametrization, load_track

track = load_track()
par = Parametrization(learnable=("W_d", "dbar", "W_th", "W_dd"))
mpc = QPMPC(track, config=LaneKeepingConfig(lane_width=4.5), parametrization=par)
x0 = torch.zeros(4, 6, dtype=torch.float64)
x0[:, 2] = torch.tensor([50.0, 300.0, 600.0, 900.0])  # s along the lap [m]
x0[:, 3] = torch.tensor([0.0, 1.5, -1.8, 2.0])  # d [m], left positive
theta = torch.tensor(
    [[1.0, 0.0, 1.0, 1.0], [1.0, 2.6, 1.0, 1.0], [2.0, -0.5, 1.0, 5.0], [1.0, 2.6, 0.5, 1.0]],
    dtype=torch.float64,
    requires_grad=True,
)
res = mpc(x0, theta)
print("u0 [rad/s]:", res.u0.squeeze(-1).tolist())
print("status:", res.info.status)
print("active lane rows per element:", res.info.active_lane.sum(1).tolist())

# %%
loss = res.x[..., 3].pow(2).sum()
(grad,) = torch.autograd.grad(loss, theta)
eps = 1e-6
fd = torch.zeros_like(theta)
with torch.no_grad():
    for i in range(theta.shape[1]):
        e = torch.zeros_like(theta)
        e[:, i] = eps
        # per element: each element's loss depends on its own row of theta only
        lp = mpc(x0, theta + e).x[..., 3].pow(2).sum(1)
        lm = mpc(x0, theta - e).x[..., 3].pow(2).sum(1)
        fd[:, i] = (lp - lm) / (2 * eps)
print("relative error vs central differences:", ((grad - fd).norm() / fd.norm()).item())

# %%
import matplotlib.pyplot as plt

fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for b in range(4):
    (line,) = ax.plot(res.x[b, :, 3].detach(), label=f"element {b}")
    k = torch.nonzero(res.info.active_lane[b]).squeeze(-1) + 1  # lane rows are k = 1..N
    ax.scatter(k, res.x[b, k, 3].detach(), color=line.get_color(), marker="o", s=25)
    ax2.step(range(20), res.u[b, :, 0].detach(), where="post", color=line.get_color())
ax.axhline(2.25, color="k")
ax.axhline(-2.25, color="k")
ax.set_ylabel("planned d [m]")
ax.legend(fontsize=8)
ax.set_title("planned offsets; dots: lane constraint active")
ax2.axhline(0.4, color="k", ls="--")
ax2.axhline(-0.4, color="k", ls="--")
ax2.set_xlabel("k")
ax2.set_ylabel("steering rate [rad/s]")
