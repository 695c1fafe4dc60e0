"""The example of docs/own-plant.md runs as written: a car of the user's own (a kinematic
bicycle with a steering lag) is a lmpcil.vehicle.Plant, MPC-BCO trains on it through the Python
API and the result records it."""

from __future__ import annotations

import math
import re
from pathlib import Path

import torch

PAGE = Path(__file__).resolve().parents[1] / "docs" / "own-plant.md"


def test_own_plant_page_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", PAGE.read_text(encoding="utf-8"), re.S)
    assert len(blocks) == 1
    threads = torch.get_num_threads()
    try:
        namespace: dict = {}
        exec(compile(blocks[0], "docs/own-plant.md", "exec"), namespace)  # noqa: S102
    finally:
        torch.set_num_threads(threads)
    car, res, metrics = namespace["car"], namespace["res"], namespace["metrics"]
    assert res["train_plant"] == "kinematic-lag"
    assert res["train_plant_record"] == car.describe()
    assert len(res["history"].val_loss) == 2  # before training and after its one epoch
    assert math.isfinite(metrics["imitation_sq"]) and metrics["safety_violations"] == 0
    out = capsys.readouterr().out
    assert "kinematic-lag" in out and "imitation" in out
