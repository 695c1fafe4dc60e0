# %% [markdown]
# # Your own MPC problem
#
# The layer is not tied to the paper's problem: declare a model, least-squares costs,
# constraints and parameters with `lmpcil.mpc`, and `LinearizedMPC` solves, differentiates and
# learns it like `QPMPC`. Here: a unicycle in Cartesian coordinates (position, heading, speed;
# inputs acceleration and yaw rate) that keeps a lane, tracks a speed and a lateral target, and
# limits its lateral acceleration `|v omega|` by a nonlinear row. The model is written once
# against the math namespace `mx`, so torch (and CasADi, for `NLPMPC`) evaluate the same
# function; its Jacobians come from `torch.func`.

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Nonlinear,
    Parameter,
)


def unicycle(x, u, p, mx):  # x = (px, py, psi, v), u = (a, omega)
    px, py, psi, v = mx.unstack(x)
    a, omega = mx.unstack(u)
    return mx.stack([v * mx.cos(psi), v * mx.sin(psi), omega, a])


def lateral_acc(x, u, p, mx):  # v * omega, one row
    return mx.stack([mx.unstack(x)[3] * mx.unstack(u)[1]])


problem = MPCProblem(
    dynamics=Dynamics(states=("px", "py", "psi", "v"), inputs=("a", "omega"), ode=unicycle, dt=0.1),
    horizon=20,
    cost=(
        LSQ("lateral", states=("py",), weight="W_y", reference="y_ref", stages=slice(1, None)),
        LSQ("heading", states=("psi",), weight=1.0, stages=slice(1, None)),
        LSQ("speed", states=("v",), weight=0.5, reference="v_ref", stages=slice(1, None)),
        LSQ("effort", inputs=("a", "omega"), weight=0.2),
    ),
    constraints=(
        Box("lane", states=("py",), lower=-1.75, upper=1.75, stages=slice(1, None)),
        Box("accel", inputs=("a",), lower=-3.0, upper=2.0),
        Box("yaw_rate", inputs=("omega",), lower=-0.5, upper=0.5),
        Nonlinear("comfort", h=lateral_acc, rows=1, lower=-2.0, upper=2.0),
    ),
    parameters=(
        Parameter("W_y", 1.0, kind="learnable"),
        Parameter("y_ref", 0.0, kind="learnable"),
        Parameter("v_ref", 10.0, kind="runtime"),
    ),
)
mpc = LinearizedMPC(problem, LayerConfig(solver="daqp"))
print("learnable:", mpc.parametrization.learnable, "runtime:", mpc.parametrization.runtime)

# %% [markdown]
# ## Solve a batch
#
# Three cars: one asked to move 1.5 m left, one asked for a target beyond the lane edge (its lane
# row becomes active), one fast and asked to cross the lane. The comfort row binds whenever a car
# turns at speed.

# %%
x0 = torch.tensor(
    [[0.0, 0.0, 0.0, 8.0], [0.0, 1.0, 0.1, 10.0], [0.0, -1.0, 0.0, 12.0]], dtype=torch.float64
)
theta = {
    "W_y": torch.tensor([1.0, 3.0, 5.0], dtype=torch.float64, requires_grad=True),
    "y_ref": torch.tensor([1.5, 2.5, 1.0], dtype=torch.float64, requires_grad=True),
}
runtime = {"v_ref": torch.tensor([8.0, 10.0, 12.0], dtype=torch.float64)}
res = mpc(x0, theta, runtime)
print("status:", res.info.status)
active = {name: m.flatten(1).sum(1).tolist() for name, m in res.info.active.items()}
print("active rows per car:", active)

import matplotlib.pyplot as plt

fig, ax = plt.subplots(figsize=(7, 3))
for b in range(3):
    ax.plot(res.x[b, :, 0].detach(), res.x[b, :, 1].detach(), marker=".", label=f"car {b}")
ax.axhline(1.75, color="k")
ax.axhline(-1.75, color="k")
ax.set_xlabel("x [m]")
ax.set_ylabel("y [m]")
ax.set_title("planned paths and the lane")
ax.legend(fontsize=8)

# %% [markdown]
# ## Differentiate
#
# The exact gradient of the QP's solution (active-set KKT backward), against central finite
# differences through the layer (stateless: each evaluation linearizes along the same cold
# rollout).

# %%
loss = res.x[..., 1].pow(2).sum() + res.u[..., 1].sum()
grads = torch.autograd.grad(loss, list(theta.values()))
eps = 1e-6
for name, g in zip(theta, grads, strict=True):
    fd = torch.zeros(3, dtype=torch.float64)
    for b in range(3):
        vals = []
        for sign in (1, -1):
            t = {k: v.detach().clone() for k, v in theta.items()}
            t[name][b] += sign * eps
            with torch.no_grad():
                r = mpc(x0, t, runtime)
            vals.append(float(r.x[..., 1].pow(2).sum() + r.u[..., 1].sum()))
        fd[b] = (vals[0] - vals[1]) / (2 * eps)
    print(
        f"d loss / d {name}: relative error vs central differences",
        float((g - fd).norm() / fd.norm()),
    )

# %% [markdown]
# ## Learn one parameter back
#
# A demonstration driven in closed loop by this MPC with `y_ref = 0.8` m; the learner starts at
# `y_ref = 0` and fits the driven lateral positions by backpropagation through the closed loop
# (the model itself as simulator), with L-BFGS.

# %%
steps = 10 if SMALL else 30
sim = problem.dynamics


def drive(y_ref, x0):
    xs, res = [x0], None  # each step starts from the previous step's answer (warm=)
    for _ in range(steps):
        res = mpc(xs[-1], {"W_y": 1.0, "y_ref": y_ref}, {"v_ref": 10.0}, warm=res)
        xs.append(sim(xs[-1], res.u0, {}))
    return torch.stack(xs, 1)


start = torch.tensor([[0.0, -0.5, 0.0, 10.0], [0.0, 0.5, 0.0, 9.0]], dtype=torch.float64)
with torch.no_grad():
    demo = drive(torch.tensor(0.8, dtype=torch.float64), start)
y_ref = torch.tensor(0.0, dtype=torch.float64, requires_grad=True)
# one scalar with exact gradients: L-BFGS with a line search converges in a few iterations
opt = torch.optim.LBFGS([y_ref], max_iter=3 if SMALL else 15, line_search_fn="strong_wolfe")
history = []


def closure():
    opt.zero_grad()
    loss = (drive(y_ref, start)[..., 1] - demo[..., 1]).pow(2).mean()
    loss.backward()
    history.append((float(loss.detach()), float(y_ref.detach())))
    return loss


opt.step(closure)
print("learned y_ref:", round(float(y_ref.detach()), 4), "(true 0.8)")
fig, ax = plt.subplots(figsize=(5, 2.5))
ax.plot([h[1] for h in history], marker="o")
ax.axhline(0.8, color="k", ls="--")
ax.set_xlabel("closed-loop evaluation")
ax.set_ylabel("y_ref [m]")
