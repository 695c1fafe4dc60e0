"""The README's Python examples run as written, its set-up commands are the ones CI runs, and it
stays short: at most 200 lines, the first Python example within its first 60.

The blocks are derived from the README (every fenced ``python`` block, named by the heading above
it), so an example added, moved or removed is tested without editing this file."""

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

# The two set-up commands; .ci/run runs the second one as written.
INSTALL_AND_MAIN_JOB = (
    "python3 -m venv .venv && .venv/bin/pip install torch==2.13.0 && .venv/bin/pip install -e . "
    "&& .venv/bin/lmpcil reproduce --quick --out out/reproduce"
)
INSTALL_AND_TEST = (
    "python3 -m venv .venv && .venv/bin/pip install -q torch==2.13.0 && .venv/bin/pip install -q "
    '-e ".[dev]" && .venv/bin/python -m pytest -q'
)


def _blocks(lang: str = "python") -> list[tuple[str, int, str]]:
    """``(heading, line, code)`` of every fenced ``lang`` block of the README."""
    text = README.read_text(encoding="utf-8")
    heading = "top"
    found = []
    lines = text.splitlines(keepends=True)
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#") and not line.startswith("#!"):
            heading = line.lstrip("#").strip()
        if line.rstrip("\n") == f"```{lang}":
            start = i + 1
            j = start
            while lines[j].rstrip("\n") != "```":
                j += 1
            found.append((heading, start, "".join(lines[start:j])))
            i = j
        elif line.startswith("```"):  # skip other fenced blocks (comments in bash are not headings)
            j = i + 1
            while lines[j].rstrip("\n") != "```":
                j += 1
            i = j
        i += 1
    return found


def _slug(heading: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", heading.lower()).strip("-")


BLOCKS = _blocks()


def test_readme_has_python_examples():
    assert len(BLOCKS) >= 2
    # the same count as a plain search of the file finds: no block is missed by the parser
    assert len(BLOCKS) == len(re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S))


def test_readme_is_short_and_starts_with_an_example():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; move detail to docs/"
    first = BLOCKS[0][1]  # 0-based index of the block's first code line = its fence's line number
    assert first <= 60, f"the first Python example starts at line {first}; keep it within 60"


def test_readme_setup_commands_are_the_ones_ci_runs():
    bash = "".join(code for _, _, code in _blocks("bash"))
    assert INSTALL_AND_MAIN_JOB in bash.splitlines()
    assert INSTALL_AND_TEST in bash.splitlines()
    assert INSTALL_AND_TEST in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert "lmpcil lap" in bash  # the first command to try


@pytest.mark.parametrize(
    "index", range(len(BLOCKS)), ids=[f"{i}-{_slug(h)}" for i, (h, _, _) in enumerate(BLOCKS)]
)
def test_readme_example_runs(index):
    heading, line, code = BLOCKS[index]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        namespace: dict = {}
        exec(compile(code, f"README.md:{line + 1} ({heading})", "exec"), namespace)  # noqa: S102
    finally:
        torch.set_num_threads(threads)
    if "res" in namespace:
        assert all(s == "solved" for s in namespace["res"].info.status)
