#!/usr/bin/env bash
# Build check: a wheel and an sdist, then the wheel installed (not editable) into a fresh
# environment outside the repository runs `lmpcil lap` on the shipped track.
# Usage: bash scripts/check_build.sh [PYTHON]   (default: .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
py="${1:-.venv/bin/python}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$py" -m build --outdir "$work/dist" . > "$work/build.log" 2>&1 || { cat "$work/build.log"; exit 1; }
ls "$work"/dist/*.whl "$work"/dist/*.tar.gz
python3 -m venv "$work/env"
"$work/env/bin/pip" install -q torch==2.13.0
"$work/env/bin/pip" install -q "$work"/dist/*.whl
cd "$work"   # away from the repository: nothing is found by relative path
"$work/env/bin/lmpcil" lap --out "$work/lap" --laps 0.1 --no-progress
test -f "$work/lap/lap.png" && test -f "$work/lap/metrics.json"
echo "build check: wheel and sdist built; the installed wheel ran lmpcil lap"
