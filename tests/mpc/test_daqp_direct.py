"""DAQP's C function called directly (``lmpcil.mpc.backends._daqp_c``) against the Python
wrapper ``daqp.solve``: the same numbers bit for bit, the same statuses and iterations, and the
wrapper wherever the direct call does not apply."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from _random_qp import random_qp
from conftest import F64

from lmpcil.mpc import LayerConfig, LinearizedMPC
from lmpcil.mpc.backends import _daqp_c, make_backend
from lmpcil.mpc.backends.solvers import DAQPBackend
from lmpcil.mpc.polish import ActiveSetRule

pytest.importorskip("daqp")

needs_direct = pytest.mark.skipif(
    _daqp_c.load({}) is None, reason="the installed daqp is not a version this module knows"
)


def _qps(seed: int, batch: int = 24, infeasible: int = 3):
    """Random QPs with a known optimum, some with an equality row, some made infeasible."""
    H, g, C, lo, up, v, *_ = (t.numpy().copy() for t in random_qp(seed, batch=batch))
    lo[1, 0] = up[1, 0] = C[1, 0] @ v[1]  # an equality row, met at the known optimum
    for b in range(2, 2 + infeasible):  # lower above upper on one row: no feasible point
        lo[b, 3], up[b, 3] = 2.0, 1.0
    return H, g, C, lo, up


def _both(backend_options: dict, qp):
    """The raw solutions of the direct and the wrapped path on the same QPs."""
    direct = DAQPBackend(**backend_options)
    wrapped = DAQPBackend(**backend_options)
    wrapped._direct = None
    return direct.solve(*qp), wrapped.solve(*qp), direct


def _assert_same(a, b):
    assert np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y)  # bit for bit
    assert a.status == b.status
    assert np.array_equal(a.iterations, b.iterations)
    assert [r.tolist() for r in a.infeasible_rows] == [r.tolist() for r in b.infeasible_rows]


@needs_direct
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_direct_call_equals_the_wrapper_bit_for_bit(seed):
    a, b, backend = _both({}, _qps(seed))
    assert backend._direct is not None
    _assert_same(a, b)
    assert a.status.count("solved") == 21 and a.status[2:5] == ["infeasible"] * 3
    assert not a.x[2:5].any() and not a.y[2:5].any()  # nothing of a failed element is kept


@needs_direct
def test_options_and_their_exit_flags_are_the_wrappers():
    qp = _qps(3, infeasible=0)
    a, b, backend = _both({"iter_limit": 1}, qp)  # too few iterations for most elements
    assert backend._direct._settings.iter_limit == 1
    _assert_same(a, b)
    assert "daqp_exitflag_-4" in a.status
    a, b, _ = _both({"primal_tol": 1e-9, "cycle_tol": 5}, qp)
    _assert_same(a, b)


@needs_direct
def test_no_rows_and_a_batch_of_one():
    H, g, C, lo, up = _qps(4, infeasible=0)
    _assert_same(*_both({}, (H, g, C[:, :0], lo[:, :0], up[:, :0]))[:2])
    _assert_same(*_both({}, (H[:1], g[:1], C[:1], lo[:1], up[:1]))[:2])


def test_the_wrapper_stands_in_where_the_direct_call_does_not_apply(monkeypatch):
    here = _daqp_c.load({}) is not None  # on this machine, before the refusals below
    assert _daqp_c.load({"primal_start": np.zeros(8)}) is None  # a wrapper-only argument
    assert _daqp_c.load({"iter_limit": "many"}) is None  # the wrapper raises its own error
    with pytest.raises(TypeError):
        make_backend("daqp", iter_limit="many").solve(*_qps(0, infeasible=0))
    assert _daqp_c.load({"iter_limit": 2**32 + 3}) is None  # ctypes would wrap it to 3
    assert _daqp_c.load({"presolve": True}) is None  # nor decide what a bool means
    refusals = (  # what the library lookup (made once per process) refuses
        (_daqp_c.metadata, "version", lambda name: "0.0.1"),  # structures not checked
        (_daqp_c.sys, "byteorder", "big"),  # the words are written little-endian
        (_daqp_c, "_DEFAULTS", {**_daqp_c._DEFAULTS, "iter_limit": 7}),  # another layout
    )
    for owner, name, value in refusals:
        _daqp_c._library.cache_clear()
        monkeypatch.setattr(owner, name, value)
        assert _daqp_c.load({}) is None, name
        monkeypatch.undo()
    _daqp_c._library.cache_clear()
    assert (_daqp_c.load({}) is not None) == here  # the lookup is made again once restored
    monkeypatch.setattr(_daqp_c, "enabled", False)
    backend = make_backend("daqp")
    assert backend._direct is None
    sol = backend.solve(*_qps(0))
    assert sol.status.count("solved") == 21


@needs_direct
def test_a_pickled_backend_calls_the_c_function_again():
    backend = pickle.loads(pickle.dumps(make_backend("daqp", iter_limit=50)))
    assert backend._direct is not None and backend._direct._settings.iter_limit == 50
    wrapped = DAQPBackend(iter_limit=50)
    wrapped._direct = None
    _assert_same(backend.solve(*_qps(5)), wrapped.solve(*_qps(5)))


@needs_direct
def test_a_declared_problem_solves_the_same_through_either_path(monkeypatch):
    """The warm-step tests' declared cart (a wall on its position, an acceleration box): plans,
    active sets and gradients equal with the direct call and with the wrapper."""
    from test_warm_step import problem

    def run():
        mpc = LinearizedMPC(problem(), LayerConfig(solver="daqp"))
        x0 = torch.tensor([[0.0, 0.0], [0.3, 0.8], [0.5, 1.0]], dtype=F64, requires_grad=True)
        theta = torch.tensor([[3.0, 1.0], [0.5, 2.0], [2.0, 1.0]], dtype=F64)
        runtime = {"drag": torch.full((3,), 0.1, dtype=F64), "a_prev": torch.zeros(3, 1, dtype=F64)}
        res = mpc(x0, theta, runtime)
        (grad,) = torch.autograd.grad(res.u.square().sum() + res.x[..., 0].sum(), x0)
        return res, grad, mpc

    ra, ga, mpc = run()
    assert mpc.backend._direct is not None
    monkeypatch.setattr(_daqp_c, "enabled", False)
    rb, gb, mpc = run()
    assert mpc.backend._direct is None
    assert torch.equal(ra.u, rb.u) and torch.equal(ra.x, rb.x) and torch.equal(ga, gb)
    assert any(bool(a.any()) for a in ra.info.active.values())  # the wall or the box binds


def _solve(qp, monkeypatch, numpy_path: bool):
    """``solve_batch``'s answer with the NumPy cold solve on or off, and whether it answered."""
    import lmpcil.mpc.qp as qp_module

    served: list[bool] = []
    inner = qp_module._solve_cold_numpy

    def counted(*args):
        out = inner(*args)
        served.append(out[0] is not None)
        return out

    monkeypatch.setattr(qp_module, "_cold_numpy", numpy_path)
    monkeypatch.setattr(qp_module, "_solve_cold_numpy", counted)
    tensors = [torch.from_numpy(np.ascontiguousarray(a)) for a in qp]
    v, y, info = qp_module.solve_batch(make_backend("daqp"), *tensors, ActiveSetRule())
    return v, y, info, served


@pytest.mark.parametrize("infeasible", [0, 3])
def test_the_cold_solve_in_numpy_equals_the_general_path(monkeypatch, infeasible):
    """Every element solved (answered in NumPy) or some infeasible (the general path goes on
    from DAQP's answer, DAQP called once): the same solution and report either way."""
    for seed in range(3):
        qp = _qps(seed, infeasible=infeasible)
        va, ya, ia, served = _solve(qp, monkeypatch, True)
        vb, yb, ib, _ = _solve(qp, monkeypatch, False)
        assert served == [infeasible == 0]
        assert torch.equal(torch.isnan(va), torch.isnan(vb))
        torch.testing.assert_close(va, vb, rtol=0, atol=1e-12, equal_nan=True)
        torch.testing.assert_close(ya, yb, rtol=0, atol=1e-12, equal_nan=True)
        assert ia.status == ib.status and ia.solved_by == ib.solved_by
        for name in ("iterations", "at_lower", "at_upper", "polished"):
            assert torch.equal(getattr(ia, name), getattr(ib, name)), name
        torch.testing.assert_close(ia.kkt_error, ib.kkt_error, rtol=0, atol=1e-12, equal_nan=True)
        rows = [r.tolist() for r in ia.raw.infeasible_rows]
        assert rows == [r.tolist() for r in ib.raw.infeasible_rows]
        assert ia.status.count("solved") == 24 - infeasible


def test_a_polish_that_fails_leaves_daqps_answer_to_the_general_path(monkeypatch):
    """Every element solved by DAQP, one of them loosely (``primal_tol=0.3``: its answer
    overshoots the bound 0.3) and not certified within the polish's rounds: the general path
    goes on from DAQP's own answer, as it does without the NumPy cold solve."""
    import lmpcil.mpc.qp as qp_module

    H = torch.eye(2, dtype=F64).repeat(2, 1, 1)
    g = torch.tensor([[-2.0, -0.5], [-1.0, -1.0]], dtype=F64)
    up = torch.tensor([[1.8, 0.3], [5.0, 5.0]], dtype=F64)
    qp = (H, g, H.clone(), torch.full_like(up, -10.0), up)
    backend, rule = DAQPBackend(primal_tol=0.3), ActiveSetRule(polish_iters=2)
    out = {}
    for numpy_path in (True, False):
        monkeypatch.setattr(qp_module, "_cold_numpy", numpy_path)
        out[numpy_path] = qp_module.solve_batch(backend, *qp, rule)
    (va, ya, ia), (vb, yb, ib) = out[True], out[False]
    assert ia.status == ib.status == ["solved_inaccurate", "solved"]
    assert torch.equal(va, vb) and torch.equal(ya, yb) and ia.solved_by == ib.solved_by
    raw = backend.solve(*(t.numpy() for t in qp))
    torch.testing.assert_close(va[0], torch.from_numpy(raw.x[0]), rtol=0, atol=0)


def _loose_qp():
    """Two QPs on which DAQP with ``primal_tol=0.3`` overshoots a bound in the first: its
    answer is not exact on the set read off it."""
    H = np.stack([np.eye(2), np.eye(2)])
    g = np.array([[-2.0, -0.5], [-1.0, -1.0]])
    up = np.array([[1.8, 0.3], [5.0, 5.0]])
    return H, g, H.copy(), np.full_like(up, -10.0), up


@pytest.mark.parametrize("seed", [0, 1, 2, "loose", "loose-polished"])
def test_the_fused_acceptance_equals_the_numpy_one_bit_for_bit(seed):
    """DAQP's answer read by one compiled call (``qp._accept_fused``) and by the NumPy steps
    it fuses (cleaning, classification, acceptance, polish where needed, KKT error): the same
    solution, duals, masks, flags and errors, bit for bit. A loose DAQP overshooting a bound
    leaves an element to the polish: within 20 rounds it is certified (``loose-polished``),
    within 2 it is not, and the general path goes on from DAQP's answer (``loose``)."""
    import lmpcil.mpc.qp as qp_module
    from lmpcil.mpc.kkt import _optimality_error_numpy

    pytest.importorskip("numba")
    loose = str(seed).startswith("loose")
    H, g, C, lo, up = _loose_qp() if loose else _qps(int(seed), infeasible=0)
    rule = ActiveSetRule(polish_iters=2) if seed == "loose" else ActiveSetRule()
    raw = DAQPBackend(**({"primal_tol": 0.3} if loose else {})).solve(H, g, C, lo, up)
    fused, declined = qp_module._accept_fused(H, g, C, lo, up, raw, rule)
    x0, y0 = np.nan_to_num(raw.x), np.nan_to_num(raw.y)
    f_lo, f_up = rule.classify_numpy(np.matmul(C, x0[..., None])[..., 0], y0, lo, up)
    v, y, a_lo, a_up, ok = qp_module._accept_or_polish_numpy(
        H, g, C, lo, up, x0, y0, f_lo, f_up, rule
    )
    exact = qp_module.accept_exact_numpy(H, g, C, lo, up, x0, y0, f_lo, f_up, rule)[4]
    assert exact.all() != loose  # the loose answer needs the polish
    if seed == "loose":
        assert fused is None and declined and not ok.all()  # the polish did not certify it
        return
    assert fused is not None and not declined and ok.all()
    for got, want in zip(fused[:5], (v, y, a_lo, a_up, ok), strict=True):
        assert np.array_equal(got.numpy(), want), (got, want)
    err = _optimality_error_numpy(v, y, H, g, C, lo, up)
    assert np.array_equal(fused[-1].numpy(), err)
    assert int(a_lo.sum() + a_up.sum()) > 0  # some rows active
