"""The documentation site builds in strict mode (broken links or references fail), offline."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = tmp_path / "site"
    for page in (
        "index.html",
        "api/mpc/index.html",
        "bad-input/index.html",
        "notebooks/01_qp_mpc_layer/index.html",
    ):
        assert (site / page).is_file(), page
    api = (site / "api/mpc/index.html").read_text()
    assert "LinearizedMPC" in api and "WarmStart" in api
