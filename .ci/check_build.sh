#!/usr/bin/env bash
# Build check: a wheel and an sdist; then, outside the repository,
#  1. the wheel installed (not editable) into a fresh environment runs the main job,
#     `lmpcil reproduce --quick`, on the demonstrations shipped inside it, and `lmpcil lap`;
#  2. the wheel installed without its dependencies into a second fresh environment that has
#     only the layer's (torch, numpy, scipy, osqp, qpsolvers, daqp) imports `lmpcil.mpc` and
#     solves and differentiates a declared problem, with cvxpy, cvxpylayers, matplotlib and
#     CommonRoad's vehicle models absent.
# Usage: bash .ci/check_build.sh [PYTHON]   (default: .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
py="${1:-.venv/bin/python}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$py" -m build --outdir "$work/dist" . > "$work/build.log" 2>&1 || { cat "$work/build.log"; exit 1; }
ls "$work"/dist/*.whl "$work"/dist/*.tar.gz
wheel="$(ls "$work"/dist/*.whl)"
python3 -c 'import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["lmpcil/data/track.json", "lmpcil/data/demos/D1/lap01.csv", "lmpcil/data/demos/D2/meta.json",
        "lmpcil/data/roads/tight-lap.json", "lmpcil/data/roads/hairpin-road/D2/lap06.csv",
        "lmpcil/data/transfer/vehicle2/D2/lap10.csv", "lmpcil/data/transfer/vehicle3/D1/meta.json",
        "lmpcil/data/transfer/pacejka/D1/lap01.csv"]
missing = [n for n in need if n not in names]
sys.exit(f"build check: the wheel lacks {missing}" if missing else 0)' "$wheel"

# 1. the complete product
python3 -m venv "$work/env"
"$work/env/bin/pip" install -q torch==2.13.0
"$work/env/bin/pip" install -q "$wheel"
cd "$work"   # away from the repository: nothing is found by relative path
"$work/env/bin/lmpcil" lap --out "$work/lap" --laps 0.1 --no-progress
test -f "$work/lap/lap.png" && test -f "$work/lap/metrics.json"
# as the README runs it: the default workers (the machine's cores, local processes: no Ray here)
"$work/env/bin/lmpcil" reproduce --quick --out "$work/reproduce" --no-progress
test -f "$work/reproduce/REPORT.md" && test -f "$work/reproduce/results.json"
grep -q "## Generalization" "$work/reproduce/REPORT.md"  # the unseen roads ship in the wheel
grep -q "## Transfer between cars" "$work/reproduce/REPORT.md"  # so do the other cars' laps
test -f "$work/reproduce/transfer.png"

# the product's environment is not needed past this point: free its disk before the next one
# (a CI machine's disk can be small; two environments of torch at once once ran it out of space)
rm -rf "$work/env" "$work/reproduce" "$work/lap"

# 2. the layer alone
python3 -m venv "$work/layer"
"$work/layer/bin/pip" install -q torch==2.13.0
"$work/layer/bin/pip" install -q numpy scipy "osqp>=1.0,<2" "qpsolvers>=4.0" "daqp>=0.5"
"$work/layer/bin/pip" install -q --no-deps "$wheel"
"$work/layer/bin/python" - <<'EOF'
import importlib.util
import sys

absent = [m for m in ("cvxpy", "cvxpylayers", "matplotlib", "vehiclemodels", "casadi")
          if importlib.util.find_spec(m) is not None]
assert not absent, f"the layer-only environment should not have {absent}"
import torch

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter

problem = MPCProblem(
    dynamics=Dynamics(states=("p", "v"), inputs=("a",), dt=0.1,
                      ode=lambda x, u, p, mx: mx.stack([mx.unstack(x)[1], mx.unstack(u)[0]])),
    horizon=10,
    cost=(LSQ("pos", states=("p",), weight=1.0, reference="target"), LSQ("effort", inputs=("a",), weight=0.1)),
    constraints=(Box("accel", inputs=("a",), lower=-1.0, upper=1.0),),
    parameters=(Parameter("target", 1.0, kind="learnable"),),
)
mpc = LinearizedMPC(problem, LayerConfig())
theta = {"target": torch.full((4,), 2.0, dtype=torch.float64, requires_grad=True)}
res = mpc(torch.zeros(4, 2, dtype=torch.float64), theta)
res.u0.sum().backward()
assert theta["target"].grad is not None and bool(torch.isfinite(theta["target"].grad).all())
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("cvxpy", "matplotlib", "vehiclemodels"))
assert not heavy, heavy
try:
    LinearizedMPC(problem, LayerConfig(diff="cvxpylayers"))
except ImportError as exc:
    assert "lmpcil[cvxpylayers]" in str(exc), exc
else:
    raise AssertionError("diff='cvxpylayers' without cvxpylayers should name the extra")
print("layer alone: import lmpcil.mpc, solve and backward without cvxpy, matplotlib, commonroad")
EOF
echo "build check: wheel and sdist built; the installed wheel ran lmpcil reproduce --quick and lmpcil lap; lmpcil.mpc works alone"
