"""The tests of a lower layer stay below the application: nothing under ``tests/mpc``,
``tests/problems``, ``tests/vehicle``, ``tests/road``, ``tests/human`` or ``tests/learning``
(nor a shared helper ``tests/_*.py`` they import) imports :mod:`lmpcil.studies`, directly, as a
name re-exported by ``lmpcil``, or in the code of a subprocess; the application's own tests live
under ``tests/studies`` (and the command line's beside it). And the suite's shared pieces are
defined once: no test file redefines ``F64`` or a ``track`` fixture of ``tests/conftest.py``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import lmpcil

TESTS = Path(__file__).resolve().parent
LOWER = ("mpc", "problems", "vehicle", "road", "human", "learning")
APP = "lmpcil.studies"


def _files() -> list[Path]:
    files = [p for d in LOWER for p in sorted((TESTS / d).rglob("*.py"))]
    return files + sorted(TESTS.glob("_*.py"))


def _is_app(module: str) -> bool:
    return module == APP or module.startswith(APP + ".")


def application_imports(source: str) -> list[str]:
    """Every place in ``source`` that reaches :mod:`lmpcil.studies`: ``line: what``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [f"{node.lineno}: import {a.name}" for a in node.names if _is_app(a.name)]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if _is_app(node.module):
                found.append(f"{node.lineno}: from {node.module} import ...")
            elif node.module == "lmpcil":
                for a in node.names:
                    target = lmpcil._EXPORTS.get(a.name, f"lmpcil.{a.name}")
                    if _is_app(target):
                        found.append(f"{node.lineno}: from lmpcil import {a.name} ({target})")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if APP in node.value and _code_reaching_app(node.value):  # a subprocess's code
                found.append(f"{node.lineno}: code in a string imports {APP}")
    return found


def _code_reaching_app(text: str) -> bool:
    """Whether ``text`` is Python code that imports the application (prose is not code)."""
    try:
        return bool(application_imports(text))
    except SyntaxError:
        return False


def test_the_check_finds_every_form():
    src = (
        "import lmpcil.studies.bench\nfrom lmpcil.studies.lap import run_lap\n"
        "from lmpcil import studies\nx = 'import lmpcil, lmpcil.studies.compare'\n"
        "'The benchmark (lmpcil.studies.bench) samples the same.'\n"
        "from lmpcil import QPMPC\nimport lmpcil.problems\n"
    )
    assert [f.split(":")[0] for f in application_imports(src)] == ["1", "2", "3", "4"]


@pytest.mark.parametrize("path", _files(), ids=lambda p: str(p.relative_to(TESTS)))
def test_lower_layer_tests_do_not_import_the_application(path):
    found = application_imports(path.read_text(encoding="utf-8"))
    assert not found, f"{path.relative_to(TESTS)} imports the application: {found}"


def _shared_duplicates(source: str) -> list[str]:
    """Module-level definitions that duplicate conftest's shared ones: ``F64`` or a ``track``
    fixture."""
    found = []
    for node in ast.parse(source).body:
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [t.id for t in targets if isinstance(t, ast.Name)]
            found += [f"{node.lineno}: {n} =" for n in names if n == "F64"]
        elif isinstance(node, ast.FunctionDef) and node.name == "track":
            found.append(f"{node.lineno}: def track")
    return found


def test_the_shared_fixtures_are_defined_once():
    assert _shared_duplicates("F64 = torch.float64\n@pytest.fixture\ndef track(): pass\n") == [
        "1: F64 =",
        "3: def track",
    ]
    for path in sorted(TESTS.rglob("*.py")):
        if path.name != "conftest.py" or path.parent != TESTS:
            found = _shared_duplicates(path.read_text(encoding="utf-8"))
            assert not found, f"{path.relative_to(TESTS)} redefines conftest's {found}"
