"""The application imports without the 'nlp' extra (CasADi): its NLP rows are optional
(the layer's and the problem's side: tests/problems/test_lane_keeping_nlp.py)."""

from __future__ import annotations

import subprocess
import sys


def test_the_application_imports_without_casadi():
    code = (
        "import sys; sys.modules['casadi'] = None; "
        "import lmpcil, lmpcil.mpc.nlp, lmpcil.studies.compare; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout
