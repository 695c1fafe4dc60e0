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
            """from lmpcil import QPMPC, LaneKeepingConfig, Parametrization, load_track
track = load_track()
par = Parametrization(learnable=("W_d", "dbar", "W_th", "W_dd"))
mpc = QPMPC(track, config=LaneKeepingConfig(lane_width=4.5), parametrization=par)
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
        lp = mpc(x0, theta + e).x[..., 3].pow(2).sum(1)
        lm = mpc(x0, theta - e).x[..., 3].pow(2).sum(1)
        fd[:, i] = (lp - lm) / (2 * eps)
print("relative error vs central differences:", ((grad - fd).norm() / fd.norm()).item())""",
        ),
        (
            "code",
            """import matplotlib.pyplot as plt
fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
for b in range(4):
    line, = ax.plot(res.x[b, :, 3].detach(), label=f"element {b}")
    k = torch.nonzero(res.info.active_lane[b]).squeeze(-1) + 1   # lane rows are k = 1..N
    ax.scatter(k, res.x[b, k, 3].detach(), color=line.get_color(), marker="o", s=25)
    ax2.step(range(20), res.u[b, :, 0].detach(), where="post", color=line.get_color())
ax.axhline(2.25, color="k"); ax.axhline(-2.25, color="k")
ax.set_ylabel("planned d [m]"); ax.legend(fontsize=8)
ax.set_title("planned offsets; dots: lane constraint active")
ax2.axhline(0.4, color="k", ls="--"); ax2.axhline(-0.4, color="k", ls="--")
ax2.set_xlabel("k"); ax2.set_ylabel("steering rate [rad/s]")""",
        ),
    ],
    "02_d1_static_costs.ipynb": [
        (
            "md",
            "# D1: learning static MPC cost parameters by MPC-BCO\n\nThe paper's "
            "experiment 1 on our synthetic D1 demonstrations. The policy is the QP-MPC itself; "
            "its cost weights `(W_d, W_th, W_dd)` and offset reference `dbar` are learned from "
            "laps 1-2 by backpropagation through closed-loop rollouts (MPC-BCO), with epochs "
            "chosen on lap 9 and the result driven on lap 10. The closed loop runs on the "
            "demonstrator's car (CommonRoad's multi-body model, batched; the simulator "
            "gradient comes from the MPC's model), as the paper trained on the simulator its "
            "human drove. Then the same cost with the road ahead: `dbar` from an MLP of the "
            "curvature ahead (`d1-indirect`).",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
from lmpcil.human import load_dataset
from lmpcil.studies import (ExperimentSettings, evaluate, lap_trajectories, make_policy,
                                plot_loss, train_experiment)
from lmpcil.vehicle import VehicleParams, make_plant
track = lmpcil.load_track()
d1 = load_dataset(name="D1")
settings = ExperimentSettings.quick()  # train_plant="commonroad": the demonstrator's car
if SMALL:
    settings = replace(settings, epochs=1, max_batches_per_epoch=1, batch_size=2, window_s=2.0,
                       t_start_s=1.0, val_windows=2, sl_epochs=20)
car = make_plant("commonroad", track)  # the demonstrator's car, for the plots below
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
            "the whole test lap on the demonstrator's car. The hard lane constraint keeps both "
            "MPCs inside the lane; the static `dbar` is one offset for the whole lap.",
        ),
        (
            "code",
            """from lmpcil.plots import plot_lap
lap = d1.laps[-1]
before = make_policy("d1-static", track, d1.lane_width, VehicleParams())
runs = lap_trajectories([("before imitation", before), ("MPC-BCO", res["policy"])], lap,
                        track, d1.lane_width, steps=150 if SMALL else None, plant=car)
show(plot_lap(runs, track, d1.lane_width, title=f"D1, test lap {lap.number}"))""",
        ),
        (
            "code",
            """pol_m, human_m = evaluate(res["policy"], d1, [10], settings, track, plant="commonroad")
print("MPC-BCO on 5 test windows:", {k: round(v, 3) for k, v in pol_m.items()})
print("human:                    ", {k: round(v, 3) for k, v in human_m.items()})""",
        ),
        (
            "md",
            "## D1 with the road ahead\n\nThe D1 driver's offset follows the curvature ahead "
            "(they cut curves a little); one `dbar` for the whole lap cannot. `d1-indirect` "
            "keeps D1's cost and its hard lane constraint, but its reference is "
            "`dbar = (w/2) tanh(g(chi))`, an MLP of the curvatures 0-30 m ahead (D2's "
            "context), fitted by SL to the mean demonstrated offset over the next 2 s, then "
            "refined by MPC-BCO with the static weights:",
        ),
        (
            "code",
            """ctx = train_experiment("d1-indirect", d1, [1, 2], [9], settings, track, progress=False)
sl_ctx = make_policy("d1-indirect", track, d1.lane_width, VehicleParams())
sl_ctx.head.load_state_dict(ctx["sl_state"])
for name, pol in (("static MPC-BCO", res["policy"]), ("context SL", sl_ctx),
                  ("context MPC-BCO", ctx["policy"])):
    m, _ = evaluate(pol, d1, [10], settings, track, plant="commonroad")
    print(f"{name:>16}: imitation on 5 test windows {m['imitation_sq']:.3g} m^2, "
          f"violations {m['safety_violations']}")
import matplotlib.pyplot as plt
kappa = torch.linspace(-1 / 60, 1 / 60, 121, dtype=torch.float64)
chi = kappa.unsqueeze(-1).expand(-1, 7)
with torch.no_grad():
    after, before_ctx = ctx["policy"].head.target(chi), sl_ctx.head.target(chi)
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(kappa, before_ctx, label="context SL")
ax.plot(kappa, after, label="context MPC-BCO")
ax.axhline(res["learned"]["dbar"], color="C2", ls="--", label="static MPC-BCO")
ax.set_xlabel("curvature ahead kappa [1/m] (left turn > 0)"); ax.set_ylabel("dbar [m]")
ax.legend(); ax.grid(alpha=0.3)""",
        ),
    ],
    "03_d2_indirect_controller.ipynb": [
        (
            "md",
            "# D2: an indirect controller (MLP) for the MPC's terminal target\n\n"
            "The D2 driver cuts corners: their offset depends on the road ahead. An MLP maps "
            "the curvature 0-30 m ahead to the MPC's terminal target `dbar_N`. It is first "
            "fitted by supervised learning (SL) on 2 s windows, then MPC-BCO refines the same "
            "network in closed loop, through the MPC.",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
from lmpcil.human import load_dataset
from lmpcil.studies import (ExperimentSettings, evaluate, lap_trajectories, make_policy,
                                plot_loss, train_experiment)
from lmpcil.vehicle import VehicleParams, make_plant
track = lmpcil.load_track()
d2 = load_dataset(name="D2")
settings = ExperimentSettings.quick()
if SMALL:
    settings = replace(settings, epochs=1, max_batches_per_epoch=1, batch_size=2, window_s=2.0,
                       t_start_s=1.0, val_windows=2, sl_epochs=50)
res = train_experiment("d2-indirect", d2, [1, 2], [9], settings, track, progress=False)
sl = make_policy("d2-indirect", track, d2.lane_width, VehicleParams())
sl.head.load_state_dict(res["sl_state"])   # the supervised starting point
print("SL loss: first", round(res["sl_loss"][0], 4), "last", round(res["sl_loss"][-1], 4))
show(plot_loss({"MPC-BCO after SL": res["history"].val_loss},
               train={"MPC-BCO after SL": res["history"].train_loss}))""",
        ),
        (
            "md",
            "The learned target as a function of the curvature ahead (here: a road of constant "
            "curvature `kappa`, so every look-ahead feature is `kappa`), before and after "
            "MPC-BCO:",
        ),
        (
            "code",
            """import matplotlib.pyplot as plt
kappa = torch.linspace(-1 / 60, 1 / 60, 121, dtype=torch.float64)
chi = kappa.unsqueeze(-1).expand(-1, 7)
with torch.no_grad():
    after, before = res["policy"].head.target(chi), sl.head.target(chi)
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(kappa, before, label="SL")
ax.plot(kappa, after, label="MPC-BCO")
ax.axhline(d2.lane_width / 2, color="k", lw=0.8); ax.axhline(-d2.lane_width / 2, color="k", lw=0.8)
ax.set_xlabel("curvature ahead kappa [1/m] (left turn > 0)"); ax.set_ylabel("dbar_N [m]")
ax.legend(); ax.grid(alpha=0.3)""",
        ),
        (
            "md",
            "SL and MPC-BCO driving the test lap on the demonstrator's car (where both "
            "trained), against the demonstration:",
        ),
        (
            "code",
            """from lmpcil.plots import plot_lap
lap = d2.laps[-1]
runs = lap_trajectories([("SL", sl), ("MPC-BCO", res["policy"])], lap, track, d2.lane_width,
                        steps=150 if SMALL else None, plant=make_plant("commonroad", track))
show(plot_lap(runs, track, d2.lane_width, title=f"D2, test lap {lap.number}"))
for name, pol in (("SL", sl), ("MPC-BCO", res["policy"])):
    m, _ = evaluate(pol, d2, [10], settings, track, plant="commonroad")
    print(f"{name:>8}: imitation on 5 test windows {m['imitation_sq']:.3g} m^2, "
          f"violations {m['safety_violations']}")""",
        ),
    ],
    "04_bco_baseline.ipynb": [
        (
            "md",
            "# The baselines: BC, BC + BCO and the paper's BCO\n\nThe same 2 x 32 MLP "
            "(state and curvature ahead in, steering rate out), no MPC and no constraints: "
            "**BC** is fitted to the demonstrated steering rates; **BC + BCO** starts from BC "
            "and is trained in closed loop exactly like MPC-BCO; **BCO** starts at random, as "
            "in the paper. Trained and driven on the demonstrator's car. Where does each keep "
            "or leave the lane?",
        ),
        ("code", SETUP),
        (
            "code",
            """from dataclasses import replace
import numpy as np
from lmpcil.human import load_dataset
from lmpcil.studies import ExperimentSettings, evaluate, lap_trajectories, train_experiment
from lmpcil.plots import plot_lap
from lmpcil.vehicle import make_plant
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
names = {"bc": "BC", "bc-bco": "BC + BCO", "bco": "BCO (random start)"}
traj = lap_trajectories([(names[k], r["policy"]) for k, r in runs.items()], lap, track,
                        d1.lane_width, steps=150 if SMALL else None,
                        plant=make_plant("commonroad", track))  # the demonstrator's car
for name in names.values():
    out = np.abs(traj[name].x[:, 3]) > d1.lane_width / 2
    print(f"{name:>20}: {int(out.sum())} samples outside the lane")
show(plot_lap(traj, track, d1.lane_width, title=f"baselines, test lap {lap.number}"))""",
        ),
        (
            "code",
            """for kind, r in runs.items():
    m, human = evaluate(r["policy"], d1, [10], settings, track, plant="commonroad")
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
