"""The documentation site builds in strict mode (broken links or references fail), offline."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SNIPPET = re.compile(r'^--8<-- "README\.md:([a-z][-_0-9a-z]*)"$', re.M)


@pytest.mark.integration
def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    # the notebooks are executed by tests/test_notebooks.py: here their code is rendered only
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "LMPCIL_DOCS_EXECUTE": "false"}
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
        "api/mpc/layer/index.html",
        "ecosystem/index.html",
        "bad-input/index.html",
        "notebooks/01_qp_mpc_layer/index.html",
        "how-it-works/index.html",
        "results/index.html",
        "assets/how-it-works.svg",
    ):
        assert (site / page).is_file(), page
    api = (site / "api/mpc/layer/index.html").read_text()
    assert "LinearizedMPC" in api and "WarmStart" in api
    notebook = (site / "notebooks/01_qp_mpc_layer/index.html").read_text()
    assert "QPMPC" in notebook and "set_num_threads" in notebook


def _nav_files(entries) -> list[str]:
    files: list[str] = []
    for entry in entries:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        files += _nav_files(value) if isinstance(value, list) else [value]
    return files


def test_every_page_is_in_the_nav_once():
    yaml = pytest.importorskip("yaml")

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_constructor("!ENV", lambda loader, node: None)  # mkdocs' environment tag
    nav = _nav_files(yaml.load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"), Loader)["nav"])
    assert len(nav) == len(set(nav)), sorted(p for p in nav if nav.count(p) > 1)
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md")}
    pages |= {p.relative_to(DOCS).as_posix() for p in (DOCS / "notebooks").glob("[0-9]*.py")}
    assert pages == set(nav), (sorted(pages - set(nav)), sorted(set(nav) - pages))


_DIRECTIVE = re.compile(r"^::: (\S+)", re.M)


def _public_modules() -> dict[str, str]:
    """Every public module under src/lmpcil (no part starting with ``_``) and its API page."""
    src = ROOT / "src"
    modules = {}
    for path in sorted((src / "lmpcil").rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        package = parts[-1] == "__init__"
        parts = parts[:-1] if package else parts
        if any(p.startswith("_") for p in parts):
            continue
        page = "/".join(["api", *parts[1:], "index"] if package else ["api", *parts[1:]])
        modules[".".join(parts)] = page + ".md"
    return modules


def test_every_public_module_has_one_api_page():
    """One page per public module, at docs/api/<package path>/<module>.md (a package's at
    .../index.md), holding that module's directive and no other; no page documents a module that
    is gone or private. (A guide may show a module's docstring too, ``members: false``.)"""
    modules = _public_modules()
    found: dict[str, list[str]] = {}
    for page in sorted(DOCS.rglob("*.md")):
        rel = page.relative_to(DOCS).as_posix()
        for name in _DIRECTIVE.findall(page.read_text(encoding="utf-8")):
            assert name in modules, f"{rel} documents {name}, not a public module"
            if rel.startswith("api/"):
                found.setdefault(name, []).append(rel)
    missing = {m: p for m, p in modules.items() if m not in found}
    assert missing == {}, "add these API pages (and their nav entries in mkdocs.yml): " + "; ".join(
        f"{p} holding '::: {m}' with options heading_level: 1" for m, p in missing.items()
    )
    assert {m: ps for m, ps in found.items() if ps != [modules[m]]} == {}, "one page each"
    api = {p.relative_to(DOCS).as_posix() for p in (DOCS / "api").rglob("*.md")}
    assert api == set(modules.values()), sorted(api ^ set(modules.values()))


def test_readme_sections_and_their_includes_agree():
    """Every README section a page includes exists, and every README section is included."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    starts = re.findall(r"<!-- --8<-- \[start:([a-z][-_0-9a-z]*)\] -->", readme)
    ends = re.findall(r"<!-- --8<-- \[end:([a-z][-_0-9a-z]*)\] -->", readme)
    assert starts == ends and len(set(starts)) == len(starts), (starts, ends)
    included = [name for p in DOCS.rglob("*.md") for name in SNIPPET.findall(p.read_text())]
    assert set(included) <= set(starts), sorted(set(included) - set(starts))
    assert set(starts) <= set(included), sorted(set(starts) - set(included))


def test_how_it_works_figure_is_what_its_script_draws(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "how-it-works.svg"
    proc = subprocess.run(
        [sys.executable, str(DOCS / "draw_how_it_works.py"), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    committed = DOCS / "assets" / "how-it-works.svg"
    assert out.read_bytes() == committed.read_bytes(), (
        "docs/assets/how-it-works.svg is not what docs/draw_how_it_works.py draws: "
        "run `python docs/draw_how_it_works.py` and commit the figure"
    )
    assert "docs/draw_how_it_works.py" in (DOCS / "how-it-works.md").read_text()
    assert "assets/how-it-works.svg" in (DOCS / "how-it-works.md").read_text()


def test_own_problem_page_example_runs():
    """The full declaration example of docs/own-problem.md (the README's is a shorter one)."""
    blocks = re.findall(r"```python\n(.*?)```", (DOCS / "own-problem.md").read_text(), re.S)
    assert len(blocks) == 2
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        namespace: dict = {}
        exec(compile(blocks[0], "docs/own-problem.md", "exec"), namespace)  # noqa: S102
        if importlib.util.find_spec("casadi") is not None:  # the falling pole's NLP reference
            pole: dict = {}
            exec(compile(blocks[1], "docs/own-problem.md", "exec"), pole)  # noqa: S102
            assert pole["gap"]["zero input"] > 1.0 and pole["gap"]["PD law"] < 1e-2
    finally:
        torch.set_num_threads(threads)
    res = namespace["res"]
    assert all(s == "solved" for s in res.info.status)
    assert res.u.shape == (8, 20, 2) and res.x.shape == (8, 21, 4)
