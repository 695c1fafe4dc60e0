"""The human: a model of human steering and the demonstrations it drives.

* :mod:`~lmpcil.human.driver` -- :class:`HumanDriver` (two-point visual steering, individual
  styles D1 and D2), which stands in for the paper's unpublished human drivers.
* :mod:`~lmpcil.human.drive` -- driving whole laps with it on a plant (:func:`drive`).
* :mod:`~lmpcil.human.generate` -- the demonstrations D1 and D2 (:func:`generate_demos`).
* :mod:`~lmpcil.human.demos` -- their file format and validated loading (:func:`load_dataset`).
* :mod:`~lmpcil.human.windows` -- demonstrations cut into training windows
  (:class:`WindowDataset`).
"""

from .demos import (
    DATASETS,
    SHIPPED_DEMOS,
    Dataset,
    Lap,
    check_dataset_track,
    dataset_dir,
    dataset_summary,
    load_dataset,
    load_lap,
    plot_dataset,
)
from .drive import LapRecord, TorchPlantAdapter, drive
from .driver import DriverParams, HumanDriver, StyleD1, StyleD2, style_for
from .generate import generate_demos
from .minari_io import export_minari, load_minari
from .windows import WindowDataset, split_laps

__all__ = [
    "DATASETS",
    "SHIPPED_DEMOS",
    "Dataset",
    "DriverParams",
    "HumanDriver",
    "Lap",
    "LapRecord",
    "StyleD1",
    "StyleD2",
    "TorchPlantAdapter",
    "WindowDataset",
    "check_dataset_track",
    "dataset_dir",
    "dataset_summary",
    "drive",
    "export_minari",
    "generate_demos",
    "load_dataset",
    "load_lap",
    "load_minari",
    "plot_dataset",
    "split_laps",
    "style_for",
]
