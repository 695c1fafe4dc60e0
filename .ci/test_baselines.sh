#!/usr/bin/env bash
# The 'baselines' extra (d3rlpy) beside the others: installed into the main environment after
# its tests ran (d3rlpy pins gymnasium==1.0.0, inside the envs extra's range; torch stays
# 2.13.0), then the tests that use it, and the environment's and Minari's on that gymnasium,
# with LMPCIL_REQUIRE_BASELINES=1 so that a missing d3rlpy fails instead of skipping.
# Usage: bash .ci/test_baselines.sh PYTHON   (the main environment's python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
"$PY" -m pip install -q -e ".[dev,baselines]"
"$PY" -c "import torch, gymnasium, d3rlpy; \
assert torch.__version__.startswith('2.13.0'), torch.__version__; \
print('torch', torch.__version__, 'gymnasium', gymnasium.__version__, 'd3rlpy', d3rlpy.__version__)"
"$PY" -m pip check
LMPCIL_REQUIRE_BASELINES=1 "$PY" -m pytest -q tests/learning/test_offline.py tests/studies/test_offline_rows.py \
  tests/human/test_minari_env.py tests/human/test_minari.py tests/test_envs.py
