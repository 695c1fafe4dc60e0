"""The application: what the command line runs, each study writing its own report.

* :mod:`~lmpcil.studies.settings`, :mod:`~lmpcil.studies.training`,
  :mod:`~lmpcil.studies.evaluation`, :mod:`~lmpcil.studies.runs` -- one experiment: its
  settings, training, closed-loop evaluation and run directory (``lmpcil train``,
  ``lmpcil evaluate``).
* :mod:`~lmpcil.studies.reproduction` and :mod:`~lmpcil.studies.report` -- the paper's
  reproduction (``lmpcil reproduce``) and its report.
* :mod:`~lmpcil.studies.compare` -- the QP-MPC vs NLP-MPC study (``lmpcil compare``).
* :mod:`~lmpcil.studies.bench` -- the layer's benchmark against its peers (``lmpcil bench``).
* :mod:`~lmpcil.studies.sweep` and :mod:`~lmpcil.studies.parallel` -- grids of runs, in
  process or on Ray (``lmpcil sweep``).
* :mod:`~lmpcil.studies.lap` -- one closed-loop lap (``lmpcil lap``).
* :mod:`~lmpcil.studies.tables` -- the markdown tables and numbers every report uses.

The experiment's API (settings, training, evaluation, run directories, the reproduction) is
importable from here (``from lmpcil.studies import ExperimentSettings, train_experiment``);
the comparison, benchmark and sweep from their modules. ``import lmpcil`` imports none of it.
"""

from .evaluation import closed_loop_eval, evaluate, lap_metrics, lap_trajectories
from .report import report_markdown
from .reproduction import reproduce, significant_differences
from .runs import load_run, plot_loss, save_run
from .settings import (
    D1_PARAMS,
    D2_PARAMS,
    EXPERIMENTS,
    ExperimentSettings,
    parse_laps,
    select_laps,
)
from .training import make_policy, supervised_pretrain, train_experiment

__all__ = [
    "D1_PARAMS",
    "D2_PARAMS",
    "EXPERIMENTS",
    "ExperimentSettings",
    "closed_loop_eval",
    "evaluate",
    "lap_metrics",
    "lap_trajectories",
    "load_run",
    "make_policy",
    "parse_laps",
    "plot_loss",
    "report_markdown",
    "reproduce",
    "save_run",
    "select_laps",
    "significant_differences",
    "supervised_pretrain",
    "train_experiment",
]
