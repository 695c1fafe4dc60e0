"""The per-stage reference in a policy (``LaneKeepingConfig(stage_reference=True)``; the problem
itself: ``tests/problems/test_stage_reference.py``): :class:`~lmpcil.learning.MPCPolicyNet`
reads the curvature ahead of each stage's predicted station and the head gives each stage its
reference; the study's rebuilt MPCs (conditions, the soft fallback) keep the option; an
experiment without an MPC cannot have it.
"""

from __future__ import annotations

import pytest
import torch
from _stage_reference import LANE, X0, K, N
from conftest import F64

from lmpcil.errors import InvalidInputError
from lmpcil.learning import ContextHead, MPCPolicyNet
from lmpcil.paper import S
from lmpcil.problems.lane_keeping import QPMPC, LaneKeepingConfig


def test_the_policy_reads_the_road_ahead_of_each_stage(track):
    from lmpcil.studies.experiments import D1_PARAMS

    head = ContextHead(LANE, seed=0)
    cfg = LaneKeepingConfig(lane_width=LANE, stage_reference=True)
    policy = MPCPolicyNet(head, QPMPC(track, config=cfg, parametrization=D1_PARAMS), track)
    x = X0.clone()
    stations = policy.stage_stations(x)
    step = 0.1 * policy.mpc.vehicle.vx
    expect = x[:, S, None] + step * torch.arange(1, N, dtype=F64)
    torch.testing.assert_close(stations, expect, rtol=0, atol=1e-12)
    chi = policy.context(x)
    assert chi.shape == (3, K, 7)
    torch.testing.assert_close(chi, track.lookahead(expect), rtol=0, atol=0)
    theta = head(chi)
    assert theta["dbar"].shape == (3, K, 1) and theta["W_d"].shape == (3,)
    # stage k's reference is the head's target at stage k's station
    torch.testing.assert_close(theta["dbar"][:, 4, 0], head.target(track.lookahead(expect[:, 4])))
    u = policy(x)
    assert u.shape == (3, 1)
    u.sum().backward()
    assert head.net[0].weight.grad.abs().sum() > 0
    # the paper's scalar reference: the road ahead of the car only
    plain = MPCPolicyNet(head, QPMPC(track, parametrization=D1_PARAMS), track)
    assert plain.stage_stations(x) is None and plain.context(x).shape == (3, 7)


def test_rebuilt_mpcs_keep_the_stage_reference(track):
    from dataclasses import replace

    from lmpcil.studies.conditions import adapt_policy
    from lmpcil.studies.evaluation import soft_twin
    from lmpcil.studies.experiments import EXPERIMENTS

    exp = replace(EXPERIMENTS["d1-indirect"], stage_reference=True, sl_target="here")
    policy = exp.make_policy(track, LANE, None, 0)
    assert policy.mpc.config.stage_reference
    assert soft_twin(policy).mpc.config.stage_reference
    adapted = adapt_policy(policy, "d1-indirect", track, 3.5, soft=True)
    assert adapted.mpc.config.stage_reference and adapted.mpc.config.soft
    assert adapted.context(X0).shape == (3, K, 7)


def test_an_experiment_without_an_mpc_has_no_stage_reference():
    from dataclasses import replace

    from lmpcil.studies.experiments import EXPERIMENTS

    with pytest.raises(InvalidInputError, match="stage_reference needs an MPC head"):
        replace(EXPERIMENTS["bc"], stage_reference=True)
