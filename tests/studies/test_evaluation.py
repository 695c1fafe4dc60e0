"""The closed-loop evaluation of a policy (``lmpcil.studies.evaluation``; moved here from
``tests/learning/test_learning.py``, whose tests stay below the application)."""

from __future__ import annotations

import torch

from lmpcil import QPMPC, NonlinearPlant, VehicleParams
from lmpcil.learning import MPCPolicyNet, StaticHead
from lmpcil.problems.lane_keeping import LaneKeepingConfig
from lmpcil.studies.evaluation import closed_loop_eval


def _edge_case(track):
    """A static MPC policy, the Pacejka plant and three starts, the second at the left edge
    heading out (its hard QP infeasible)."""
    veh = VehicleParams()
    mpc = QPMPC(track, veh, LaneKeepingConfig(lane_width=4.5))
    policy = MPCPolicyNet(StaticHead(4.5, (1.0, 1.0, 1.0, -0.2)), mpc, track)
    x0 = torch.zeros(3, 6, dtype=torch.float64)
    x0[:, 2] = torch.linspace(40.0, 600.0, 3)
    x0[:, 3] = torch.linspace(-0.5, 0.5, 3)
    x0[1, 3], x0[1, 4] = 2.2, 0.2  # at the left edge heading out: infeasible
    return policy, NonlinearPlant(veh, track), x0


def test_closed_loop_eval_freezes_an_infeasible_element(track):
    """Without the soft fallback, an element that starts where the hard lane cannot be kept
    is frozen, not fatal."""
    policy, plant, x0 = _edge_case(track)
    events: dict = {}
    states, a_y = closed_loop_eval(policy, plant, x0, 5, 4.5, fallback=False, events=events)
    assert states.shape == (3, 6, 6) and torch.isfinite(states).all()
    assert torch.equal(states[1, 1], states[1, -1])  # frozen after the first step
    assert not torch.equal(states[0, 1], states[0, -1])
    assert events["infeasible"] == {1: 0} and events["fallback"] == {}


def test_an_infeasible_step_is_solved_with_soft_rows_and_counted(track):
    """The default: a step whose hard QP is infeasible is solved for that element with the
    policy's lane rows soft; the car goes on (back towards the lane), the step is counted, no
    element is frozen, and the others' inputs are the hard policy's."""
    policy, plant, x0 = _edge_case(track)
    events: dict = {}
    states, _, u = closed_loop_eval(policy, plant, x0, 20, 4.5, events=events, return_inputs=True)
    assert events["infeasible"] == {} and events["fallback"].get(1, 0) >= 1
    assert set(events["fallback"]) == {1}
    assert not torch.equal(states[1, 1], states[1, -1])  # not frozen
    assert u[1, 0] < 0  # steering back towards the lane
    assert states[1, -1, 3] < states[1, :, 3].max()  # and coming back
    # the other elements are driven as without the fallback (to the linearization: a step
    # retried after an infeasible element starts the whole batch cold)
    frozen, _, u_frozen = closed_loop_eval(
        policy, plant, x0, 20, 4.5, fallback=False, return_inputs=True
    )
    assert torch.allclose(u[[0, 2], 0], u_frozen[[0, 2], 0], atol=1e-9)
    assert (u[[0, 2]] - u_frozen[[0, 2]]).abs().max() < 0.02
