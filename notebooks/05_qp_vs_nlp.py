# %% [markdown]
# # QP-MPC versus NLP-MPC
#
# The QP layer linearizes the Frenet bicycle along the previous solution (one QP per call: real-time
# iteration, or iterated to convergence: SQP). The paper's MPC was an NLP. `lmpcil.LaneKeepingNLP`
# (the generic `lmpcil.mpc.NLPMPC` on the paper's declaration) solves the same problem (same cost,
# parameters and constraints) with CasADi/IPOPT, differentiable by the implicit function theorem on
# the NLP's KKT conditions. Here we compare the two, open loop, in their gradients, and run the full
# study at a small size.

# %%
# %matplotlib inline
import os

import torch

torch.set_num_threads(1)
# The test suite sets LMPCIL_NOTEBOOK_SMALL=1 to execute this notebook at a small size.
SMALL = os.environ.get("LMPCIL_NOTEBOOK_SMALL") == "1"

# %%
try:
    import casadi  # noqa: F401  (the 'nlp' extra)

    HAVE_CASADI = True
except ImportError:
    HAVE_CASADI = False
    print("CasADi is missing: pip install lmpcil[nlp]; the NLP cells are skipped")

# %%
from lmpcil import QPMPC, LaneKeepingConfig, LaneKeepingNLP, LayerConfig, load_track
from lmpcil.studies import D1_PARAMS
from lmpcil.studies.compare import open_loop_states

track = load_track()
x0, theta, labels = open_loop_states(track, 4.5, 1 if SMALL else 3)
layers = {
    "qp_rti": QPMPC(track, config=LaneKeepingConfig(), parametrization=D1_PARAMS),
    "qp_sqp": QPMPC(
        track,
        config=LaneKeepingConfig(layer=LayerConfig(sqp_iters=50, sqp_tol=1e-10)),
        parametrization=D1_PARAMS,
    ),
}
if HAVE_CASADI:
    layers["nlp"] = LaneKeepingNLP(track, config=LaneKeepingConfig(), parametrization=D1_PARAMS)
plans = {}
for name, layer in layers.items():
    plans[name] = layer(x0, theta)
for i, lab in enumerate(labels):
    print(lab, {n: round(float(r.u0[i]), 6) for n, r in plans.items()})

# %%
if HAVE_CASADI:
    for name in ("qp_rti", "qp_sqp"):
        du = (plans[name].u0 - plans["nlp"].u0).abs().max().item()
        dd = (plans[name].x[..., 3] - plans["nlp"].x[..., 3]).abs().max().item()
        print(f"{name} vs nlp: max |u0 diff| = {du:.2e} rad/s, max |d diff| = {dd:.2e} m")
    print("active lane rows (NLP):", plans["nlp"].info.active_lane.sum(1).tolist())


# %% [markdown]
# ## Gradients: NLP (exact KKT) vs QP-SQP (Gauss-Newton) vs finite differences


# %%
def grad(layer, x0, theta):
    x = x0.clone().requires_grad_(True)
    th = theta.clone().requires_grad_(True)
    res = layer(x, th)
    loss = (res.u0[:, 0] + res.x[:, :, 3].mean(1)).sum()
    return torch.cat(torch.autograd.grad(loss, (th, x)), dim=1)


if HAVE_CASADI:
    g = {n: grad(l, x0, theta) for n, l in layers.items()}
    eps, fd = 1e-6, torch.zeros_like(g["nlp"])
    with torch.no_grad():
        for j in range(fd.shape[1]):
            vals = []
            for sgn in (1.0, -1.0):
                th, x = theta.clone(), x0.clone()
                if j < 4:
                    th[:, j] += sgn * eps
                else:
                    x[:, j - 4] += sgn * eps
                r = layers["nlp"](x, th)
                vals.append(r.u0[:, 0] + r.x[:, :, 3].mean(1))
            fd[:, j] = (vals[0] - vals[1]) / (2 * eps)

    def rel(a, b):
        return ((a - b).norm(dim=1) / b.norm(dim=1)).max().item()

    print("nlp vs fd:", f"{rel(g['nlp'], fd):.1e}")
    print("sqp vs nlp:", f"{rel(g['qp_sqp'], g['nlp']):.1e}", "(Gauss-Newton approximation)")
    print("rti vs nlp:", f"{rel(g['qp_rti'], g['nlp']):.1e}")

# %% [markdown]
# ## The whole study
#
# `lmpcil compare --out DIR` runs the same function: open loop, gradients, closed loop, MPC-BCO with
# both layers and timing, written to `DIR/REPORT.md` and `DIR/results.json`.

# %%
import tempfile
from pathlib import Path

from IPython.display import Markdown, display

if HAVE_CASADI:
    from lmpcil.studies.compare import CompareSettings, run_comparison

    out = Path(tempfile.mkdtemp(prefix="lmpcil_compare_")) / "compare"
    settings = CompareSettings.tiny() if SMALL else CompareSettings.quick()
    res = run_comparison(out, settings=settings, progress=False)
    display(Markdown((out / "REPORT.md").read_text().split("![open loop]")[0]))

# %%
if HAVE_CASADI:
    from IPython.display import Image

    display(Image(filename=str(out / "open_loop.png")))
    display(Image(filename=str(out / "closed_loop.png")))
