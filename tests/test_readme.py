"""The README's Python examples run as written."""

import re
from pathlib import Path

import pytest
import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_python_examples():
    assert len(_blocks()) >= 2


@pytest.mark.parametrize("index", range(2))
def test_readme_example_runs(index):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        namespace: dict = {}
        exec(compile(_blocks()[index], f"README block {index}", "exec"), namespace)  # noqa: S102
    finally:
        torch.set_num_threads(threads)
    if "res" in namespace:
        assert all(s == "solved" for s in namespace["res"].info.status)
