#!/usr/bin/env bash
# The 'commonroad' extra's tests in an environment of their own (.venv-commonroad):
# commonroad-io pins protobuf==3.20.2, which Ray (the 'sweep' and 'dev' extras) cannot share.
# Installs torch 2.13.0 first (the CPU wheel), then the package with .[commonroad,test], and runs
# the CommonRoad tests with LMPCIL_REQUIRE_COMMONROAD=1, so that a missing commonroad-io fails
# instead of skipping. Usage: bash .ci/test_commonroad.sh
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-commonroad
python3 -m venv "$VENV"
"$VENV/bin/pip" install -q torch==2.13.0
"$VENV/bin/pip" install -q -e ".[commonroad,test]"
# the extra installs beside the package without changing torch
"$VENV/bin/python" -c "import torch, google.protobuf as pb; from importlib.metadata import version; \
assert torch.__version__.startswith('2.13.0'), torch.__version__; \
print('torch', torch.__version__, 'protobuf', pb.__version__, 'commonroad-io', version('commonroad-io'))"
LMPCIL_REQUIRE_COMMONROAD=1 "$VENV/bin/python" -m pytest -q \
  tests/road/test_commonroad.py tests/road/test_road_fit.py tests/problems/test_track_width_rows.py
# its environment (a second torch) is not needed after its tests: the disk for the next step
rm -rf "$VENV"
