"""Benchmark of the differentiable QP-MPC layer against peer differentiable QP layers.

The measured problem: the linearized Frenet bicycle QP of :mod:`lmpcil.mpc`
(condensed to the ``N`` inputs, ``3 N`` two-sided rows, hard lane constraints, lane 4.5 m),
for a batch of states sampled along :func:`lmpcil.road.paper_track` (seeded; about a third
placed near a lane edge, heading outward, and some offset targets beyond the lane, so that
lane constraints are active). The loss is ``sum(u0 * w)`` with fixed random weights ``w``;
its gradient is taken w.r.t. the six cost parameters ``W_d, dbar, W_th, W_dd, W_N, dbar_N``
(one set per batch element, a ``(B, 6)`` tensor).

Every forward call is a cold start: ``reset()`` before each repeat, so each call linearizes
along zero input at the same point (the same QP every repeat, OSQP set up anew).

The modules: :mod:`.problem` (the problem and the reference gradient), :mod:`.layers` (the
layers compared and the timing of one call), :mod:`.extras` (the rows beyond the grid),
:mod:`.run` (:func:`run_benchmark`), :mod:`.summary` (:func:`summarize`).

Rows of the JSON file written by :func:`run_benchmark` (a list of dicts):

``backend``
    ``kkt`` (ours, the default configuration: whatever forward solver that uses, active-set
    polish, implicit KKT backward), ``kkt-daqp`` / ``kkt-osqp`` / ``kkt-torch`` (the same with
    the DAQP, OSQP or torch interior-point forward), ``cvxpylayers`` (our condensed QP in
    cvxpylayers, Clarabel),
    ``osqp.nn.torch`` (``osqp.nn.torch.OSQP``, eps 1e-7, fed the same condensed QP),
    ``proxsuite`` (``proxsuite.torch.qplayer.QPFunction``, if importable), ``qpth``
    (OptNet's batched interior point ``qpth.qp.QPFunction``, if importable; it pins
    ``numpy<2`` but runs on numpy 2: install it with ``pip install --no-deps qpth``), and the
    extra rows ``kkt-closed-loop-step`` (batch 1, warm RTI, no grad), ``plant-step`` (batch 1,
    the Pacejka plant, ``forward_ms`` per step), ``kinematic-car`` (the second instance,
    batch 128), ``osqp-sparse-vs-condensed`` and ``train-step-*``.
``batch``, ``horizon``
    Batch size ``B`` and horizon ``N``.
``forward_ms``
    Median wall time of the layer call for the whole batch, including linearization and
    condensing (for the peers: our condensing + their layer).
``backward_ms``
    Median wall time of ``loss.backward()`` (through the layer and our condensing).
``grad_rel_err``
    ``||grad - grad_fd|| / ||grad_fd||`` over the ``(B, 6)`` gradient, ``grad_fd`` by central
    differences (step 1e-6) of the same loss with the ``kkt`` backend at tight tolerance. The
    batch elements are independent, so one batched forward per perturbed parameter column gives
    every element's partial derivative: 12 forward calls per ``(B, N)``, shared by all backends.
``repeats``
    Timed repeats (fewer for slow backends: each cell gets a time budget).
``n_active_lane``
    Batch elements with at least one active lane row (of the ``kkt`` solution).
``error``
    Present when a backend failed on that cell (the message), timings then null.

``torch_threads``, ``machine``
    1 (the run sets ``torch.set_num_threads(1)``), and a short machine description.
``run_id``
    The run's id, the same in ``<out>.meta.json``: a rows file and a metadata file of
    different runs (an interrupted ``--overwrite``) have different ids.

The file stays a plain list of rows; the metadata (machine and package versions, thread count,
notes such as why proxsuite is missing) goes to ``<out>.meta.json`` next to it.
"""

from .extras import (
    closed_loop_step_times,
    kinematic_car_times,
    plant_step_times,
    sparse_vs_condensed,
    training_step_times,
)
from .problem import (
    BACKENDS,
    FD_STEP,
    LANE_WIDTH,
    LEARNABLE,
    REF_SOLVER,
    Problem,
    finite_difference_grad,
    make_problem,
)
from .run import CELL_BUDGET_S, ROW_KEYS, run_benchmark
from .summary import summarize

__all__ = [
    "BACKENDS",
    "CELL_BUDGET_S",
    "FD_STEP",
    "LANE_WIDTH",
    "LEARNABLE",
    "REF_SOLVER",
    "ROW_KEYS",
    "Problem",
    "closed_loop_step_times",
    "finite_difference_grad",
    "kinematic_car_times",
    "make_problem",
    "plant_step_times",
    "run_benchmark",
    "sparse_vs_condensed",
    "summarize",
    "training_step_times",
]
