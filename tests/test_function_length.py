"""No function or method in ``src/lmpcil`` is over 100 lines unless :data:`ALLOWED` says why.

A function's length is counted from its ``def`` (decorators excluded) to its last line,
docstring and comments included. A long function is split along the seams its comments
already mark; one that stays long is listed in :data:`ALLOWED` with a one-line reason, and an
entry whose function is no longer long fails the test too, so the list stays honest.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

#: Most lines a function may have without an entry in :data:`ALLOWED`.
MAX_LINES = 100

SRC = Path(__file__).resolve().parents[1] / "src" / "lmpcil"

#: ``"module:qualname" -> one-line justification`` of every function over :data:`MAX_LINES`.
ALLOWED: dict[str, str] = {}


def _functions(tree: ast.AST, prefix: str = ""):
    """``(qualname, node)`` of every function and method below ``tree``, nested ones included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = f"{prefix}{node.name}"
            yield name, node
            yield from _functions(node, f"{name}.<locals>.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def long_functions(root: Path = SRC, limit: int = MAX_LINES) -> dict[str, int]:
    """``"module:qualname" -> lines`` of every function under ``root`` over ``limit`` lines."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        module = path.relative_to(root).as_posix()
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for name, node in _functions(tree):
            lines = node.end_lineno - node.lineno + 1
            if lines > limit:
                out[f"{module}:{name}"] = lines
    return out


@pytest.fixture(scope="module")
def long() -> dict[str, int]:
    """The functions over :data:`MAX_LINES` lines today."""
    return long_functions()


def test_long_functions_are_justified(long):
    """Every function over the limit is in ALLOWED (split it, or say in one line why not)."""
    unjustified = {k: v for k, v in long.items() if k not in ALLOWED}
    assert not unjustified, (
        f"functions over {MAX_LINES} lines (module:qualname -> lines): {unjustified}; split "
        "them along the seams their comments mark, or add each to ALLOWED with a reason"
    )


def test_allowed_entries_are_still_long(long):
    """Every ALLOWED entry names a function that exists and is still over the limit."""
    stale = sorted(k for k in ALLOWED if k not in long)
    assert not stale, (
        f"ALLOWED entries no longer over {MAX_LINES} lines (or renamed/removed): {stale}; "
        "remove them from ALLOWED"
    )


def test_allowed_entries_have_a_reason():
    """Every justification is one non-empty line."""
    bad = [k for k, why in ALLOWED.items() if not why.strip() or "\n" in why]
    assert not bad, f"ALLOWED entries without a one-line reason: {bad}"


def test_counter_sees_nested_and_methods(tmp_path):
    """The counter finds methods and nested functions, and counts def to last line."""
    body = "\n".join(f"    x{i} = {i}" for i in range(4))
    (tmp_path / "m.py").write_text(
        f"class A:\n    def f(self):\n{body.replace('    ', '        ')}\n\n"
        f"def g():\n    def h():\n{body.replace('    ', '        ')}\n    return h\n"
    )
    assert long_functions(tmp_path, limit=4) == {
        "m.py:A.f": 5,
        "m.py:g": 7,
        "m.py:g.<locals>.h": 5,
    }
