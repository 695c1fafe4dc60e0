"""Write the example notebooks (outputs stripped). Run: python scripts/make_notebooks.py"""

from pathlib import Path

import nbformat as nbf

SETUP = '''import os
import torch
import lmpcil
torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"


def show(fig):
    """Display a matplotlib Figure (the package's plots return Figures, not pyplot state)."""
    import io
    from IPython.display import Image, display
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    display(Image(buf.getvalue()))'''

NOTEBOOKS = {
    "01_qp_mpc_layer.ipynb": [
        (
            "md",
            "# The differentiable QP-MPC layer\n\nOne batched call: first inputs, planned "
            "trajectories, and the exact gradient of the QP's solution w.r.t. the cost "
            "parameters and the current state (kkt backward), checked against finite "
            "differences and against the OSQP-adjoint backend.",
        ),
        ("code", SETUP),
        (
            "code",
            """from lmpcil import QPMPC, MPCConfig, Parametrization, load_track
track = load_track()
par = Parametrization(learnable=("W_d", "dbar", "W_th", "W_dd"))
mpc = QPMPC(track, config=MPCConfig(lane_width=4.5), parametrization=par)
x0 = torch.zeros(4, 6, dtype=torch.float64)
x0[:, 2] = torch.tensor([50.0, 300.0, 600.0, 900.0])      # s along the lap [m]
x0[:, 3] = torch.tensor([0.0, 1.5, -1.8, 2.0])             # d [m], left positive
theta = torch.tensor([[1.0, 0.0, 1.0, 1.0], [1.0, 2.6, 1.0, 1.0],
                      [2.0, -0.5, 1.0, 5.0], [1.0, 2.6, 0.5, 1.0]],
                     dtype=torch.float64, requires_grad=True)
res = mpc(x0, theta)
print("u0 [rad/s]:", res.u0.squeeze(-1).tolist())
print("status:", res.info.status)
print("active lane rows per element:", res.info.active_lane.sum(1).tolist())""",
        ),
        (
            "code",
            """loss = res.x[..., 3].pow(2).sum()
(grad,) = torch.autograd.grad(loss, theta)
eps = 1e-6
fd = torch.zeros_like(theta)
with torch.no_grad():
    for i in range(theta.shape[1]):
        e = torch.zeros_like(theta); e[:, i] = eps
        # per element: each element's loss depends on its own row of theta only
        mpc.reset(); lp = mpc(x0, theta + e).x[..., 3].pow(2).sum(1)
        mpc.reset(); lm = mpc(x0, theta - e).x[..., 3].pow(2).sum(1)
        fd[:, i] = (lp - lm) / (2 * eps)
print("relative error vs central differences:", ((grad - fd).norm() / fd.norm()).item())""",
        ),
        (
            "code",
            """import matplotlib.pyplot as plt
fig, ax = plt.subplots(figsize=(7, 3))
for b in range(4):
    ax.plot(res.x[b, :, 3].detach(), label=f"element {b}")
ax.axhline(2.25, color="k"); ax.axhline(-2.25, color="k")
ax.set_xlabel("k"); ax.set_ylabel("planned d [m]"); ax.legend(fontsize=8)""",
        ),
    ],
    "02_d1_static_costs.ipynb": [
        (
            "md",
            "# D1: learning static MPC cost parameters by MPC-BCO\n\nThe paper's "
            "experiment 1 on our synthetic D1 demonstrations. The policy is the QP-MPC itself; "
            "its cost weights `(W_d, W_th, W_dd)` and offset reference `dbar` are learned from "
            "laps 1-2 by backpropagation through closed-loop rollouts (MPC-BCO), with epochs "
            "chosen on lap 9 and the result driven on lap 10.",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
from lmpcil.demos import load_dataset
from lmpcil.experiments import (ExperimentSettings, closed_loop_eval, evaluate, make_policy,
                                plot_loss, train_experiment)
from lmpcil.model import VehicleParams
from lmpcil.plant import NonlinearPlant
track = lmpcil.load_track()
d1 = load_dataset(name="D1")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(settings, epochs=1, max_batches_per_epoch=1, batch_size=2, window_s=2.0,
                       t_start_s=1.0, val_windows=2)
res = train_experiment("d1-static", d1, [1, 2], [9], settings, track, progress=False)
print("learned:", {k: round(v, 3) for k, v in res["learned"].items()})""",
        ),
        (
            "md",
            "The closed-loop imitation loss `sum_{t >= t_s} (d - d*)^2` on the validation "
            "lap's windows, per epoch (the kept parameters are the best epoch's):",
        ),
        (
            "code",
            """show(plot_loss({"MPC-BCO": res["history"].val_loss},
               train={"MPC-BCO": res["history"].train_loss}))""",
        ),
        (
            "md",
            "The learned MPC against the MPC before imitation and the demonstration, driving "
            "the whole test lap on the Pacejka plant. The hard lane constraint keeps both "
            "MPCs inside the lane; the static `dbar` is one offset for the whole lap.",
        ),
        (
            "code",
            """from lmpcil.plots import plot_lap
from lmpcil.simulate import Trajectory
import numpy as np
lap = d1.laps[-1]
steps = 150 if SMALL else lap.n - 1
x0 = torch.as_tensor(lap.states[0], dtype=torch.float64).unsqueeze(0)
plant = NonlinearPlant(VehicleParams(), track)
runs = {"demonstration": Trajectory(lap.t[:steps + 1], lap.states[:steps + 1],
                                    lap["steering_rate"][:steps, None],
                                    lap["lateral_acceleration"][:steps + 1])}
for name, pol in (("before imitation", make_policy("d1-static", track, d1.lane_width,
                                                   VehicleParams())),
                  ("MPC-BCO", res["policy"])):
    st, ay = closed_loop_eval(pol, plant, x0, steps, d1.lane_width)
    runs[name] = Trajectory(np.arange(steps + 1) * 0.1, st[0].numpy(), np.zeros((steps, 1)),
                            ay[0].numpy())
show(plot_lap(runs, track, d1.lane_width, title=f"D1, test lap {lap.number}"))""",
        ),
        (
            "code",
            """pol_m, human_m = evaluate(res["policy"], d1, [10], settings, track)
print("MPC-BCO on 5 test windows:", {k: round(v, 3) for k, v in pol_m.items()})
print("human:                    ", {k: round(v, 3) for k, v in human_m.items()})""",
        ),
    ],
    "03_d2_indirect_controller.ipynb": [
        (
            "md",
            "# D2: an indirect controller (MLP) for the MPC's terminal target\n\n"
            "Supervised pretraining on 2 s windows, then MPC-BCO refines the network in "
            "closed loop.",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
from lmpcil.demos import load_dataset
from lmpcil.experiments import ExperimentSettings, train_experiment, evaluate
track = lmpcil.load_track()
d2 = load_dataset(name="D2")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(settings, epochs=1, max_batches_per_epoch=1, batch_size=2, window_s=2.0,
                       t_start_s=1.0, val_windows=2, sl_epochs=50)
res = train_experiment("d2-indirect", d2, [1, 2], [9, 10], settings, track, progress=False)
print("SL loss: first", res["sl_loss"][0], "last", res["sl_loss"][-1])
print("closed-loop validation loss per epoch:", res["history"].val_loss)""",
        ),
        (
            "code",
            """import matplotlib.pyplot as plt
s = torch.linspace(0, track.length, 600, dtype=torch.float64)
with torch.no_grad():
    target = res["policy"].head.target(track.lookahead(s))
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot(s, target, label="learned terminal target dbar_N")
for lap in d2.laps[:2]:
    ax.plot(lap.s, lap.d, lw=0.8, alpha=0.6, label=f"demonstration lap {lap.number}")
ax.axhline(4, color="k"); ax.axhline(-4, color="k"); ax.legend(fontsize=8)
ax.set_xlabel("s [m]"); ax.set_ylabel("d [m]")""",
        ),
    ],
    "04_bco_baseline.ipynb": [
        (
            "md",
            "# The baselines: BC, BC + BCO and the paper's BCO\n\nThe same 2 x 32 MLP "
            "(state and curvature ahead in, steering rate out), no MPC and no constraints: "
            "**BC** is fitted to the demonstrated steering rates; **BC + BCO** starts from BC "
            "and is trained in closed loop exactly like MPC-BCO; **BCO** starts at random, as "
            "in the paper. Where does each keep or leave the lane?",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
import numpy as np
from lmpcil.demos import load_dataset
from lmpcil.experiments import ExperimentSettings, closed_loop_eval, evaluate, train_experiment
from lmpcil.model import VehicleParams
from lmpcil.plant import NonlinearPlant
from lmpcil.plots import plot_lap
from lmpcil.simulate import Trajectory
track = lmpcil.load_track()
d1 = load_dataset(name="D1")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(settings, epochs=1, max_batches_per_epoch=1, batch_size=2, window_s=2.0,
                       t_start_s=1.0, val_windows=2, bc_epochs=20)
runs = {kind: train_experiment(kind, d1, [1, 2], [9], settings, track, progress=False)
        for kind in ("bc", "bc-bco", "bco")}
print("BC held-out steering-rate MSE [(rad/s)^2]:", runs["bc"]["bc"]["held_out_loss"])""",
        ),
        (
            "code",
            """lap = d1.laps[-1]
steps = 150 if SMALL else lap.n - 1
x0 = torch.as_tensor(lap.states[0], dtype=torch.float64).unsqueeze(0)
plant = NonlinearPlant(VehicleParams(), track)
traj = {"demonstration": Trajectory(lap.t[:steps + 1], lap.states[:steps + 1],
                                    lap["steering_rate"][:steps, None],
                                    lap["lateral_acceleration"][:steps + 1])}
names = {"bc": "BC", "bc-bco": "BC + BCO", "bco": "BCO (random start)"}
for kind, r in runs.items():
    st, ay = closed_loop_eval(r["policy"], plant, x0, steps, d1.lane_width)
    traj[names[kind]] = Trajectory(np.arange(steps + 1) * 0.1, st[0].numpy(),
                                   np.zeros((steps, 1)), ay[0].numpy())
    out = np.abs(st[0, :, 3].numpy()) > d1.lane_width / 2
    print(f"{names[kind]:>20}: {int(out.sum())} samples outside the lane")
show(plot_lap(traj, track, d1.lane_width, title=f"baselines, test lap {lap.number}"))""",
        ),
        (
            "code",
            """for kind, r in runs.items():
    m, human = evaluate(r["policy"], d1, [10], settings, track)
    print(f"{names[kind]:>20}: imitation {m['imitation_sq']:.3g} m^2, "
          f"violations {m['safety_violations']}, comfort {m['comfort']:.3g}")
print(f"{'human':>20}: comfort {human['comfort']:.3g}")""",
        ),
    ],
}


def main() -> None:
    out = Path(__file__).resolve().parents[1] / "notebooks"
    out.mkdir(exist_ok=True)
    for name, cells in NOTEBOOKS.items():
        nb = nbf.v4.new_notebook()
        nb.cells = [
            nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
            for kind, src in cells
        ]
        nb.metadata["kernelspec"] = {
            "name": "python3",
            "display_name": "Python 3",
            "language": "python",
        }
        nbf.write(nb, out / name)
        print("wrote", out / name)


if __name__ == "__main__":
    main()
