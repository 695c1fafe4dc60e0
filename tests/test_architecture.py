"""The package's architecture, checked from its source: no import circle anywhere, and every
import runs from a higher layer to a lower one (or within one subpackage).

The layers, lowest first (a module may import its own layer and those below it):

0. ``lmpcil.mpc`` -- the generic layer (knows no car: see ``test_import_isolation.py``)
1. ``lmpcil.errors``, ``lmpcil._io``, ``lmpcil.paper``, ``lmpcil.interfaces`` -- the package's
   foundation (``interfaces``: the :class:`~lmpcil.interfaces.Road` Protocol the domain meets at)
2. ``lmpcil.road``, ``lmpcil.vehicle``, ``lmpcil.metrics``, ``lmpcil.plots`` -- the domain
3. ``lmpcil.problems`` -- problems declared with the layer (the paper's among them)
4. ``lmpcil.human`` -- the human driver model and its demonstrations
5. ``lmpcil.learning`` -- policies, rollouts, MPC-BCO, baselines, closed-loop simulation
6. ``lmpcil.studies`` -- what the command line runs (experiments, reproduction, comparisons);
   ``lmpcil.envs`` -- the task as a Gymnasium environment
7. ``lmpcil.cli``, then ``lmpcil`` itself (the public names, imported lazily)

Within layer 2, ``road`` and ``vehicle`` do not import each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "lmpcil"
LAYERS = {
    "mpc": 0,
    "errors": 1,
    "_io": 1,
    "paper": 1,
    "interfaces": 1,
    "road": 2,
    "vehicle": 2,
    "metrics": 2,
    "plots": 2,
    "problems": 3,
    "human": 4,
    "learning": 5,
    "studies": 6,
    "envs": 6,
    "cli": 7,
    "": 8,
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every lmpcil module ``name`` imports (module level or inside functions)."""
    is_pkg = path.name == "__init__.py"
    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names]
            targets = subs if any(t in modules for t in subs) else [mod]
        for t in targets:
            if t in modules and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def _layer(module: str) -> tuple[int, str]:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else ""
    return LAYERS[top], top


def test_every_module_has_a_layer():
    unknown = sorted(m for m in _graph() if _layer_or_none(m) is None)
    assert not unknown, f"modules outside the declared layers: {unknown}; add them to LAYERS"


def _layer_or_none(module: str):
    try:
        return _layer(module)
    except KeyError:
        return None


def test_no_import_runs_upward():
    upward = []
    for mod, deps in _graph().items():
        lm, pm = _layer(mod)
        for dep in deps:
            ld, pd = _layer(dep)
            sideways = ld == lm and pm != pd and {pm, pd} == {"road", "vehicle"}
            if ld > lm or sideways:
                upward.append(f"{mod} -> {dep}")
    assert not upward, "imports from a lower layer to a higher one:\n" + "\n".join(sorted(upward))


def test_no_import_circle():
    graph = _graph()
    # a module imported as `pkg.mod` runs `pkg/__init__` first: an edge to the package too
    # (unless the importer is inside that package, which is then already initialized)
    for mod, deps in graph.items():
        for d in list(deps):
            parts = d.split(".")
            for i in range(2, len(parts)):
                parent = ".".join(parts[:i])
                if parent in graph and not mod.startswith(parent + "."):
                    deps.add(parent)
    index, low, on_stack, stack, cycles = {}, {}, set(), [], []
    counter = [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import circles: {cycles}"


@pytest.mark.parametrize("name", ["lmpcil.mpc"])
def test_the_generic_layer_imports_nothing_else(name):
    graph = _graph()
    outside = sorted(
        f"{m} -> {d}"
        for m, deps in graph.items()
        if m == name or m.startswith(name + ".")
        for d in deps
        if not (d == name or d.startswith(name + "."))
    )
    assert not outside, "lmpcil.mpc imports outside itself:\n" + "\n".join(outside)
