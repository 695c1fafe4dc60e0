"""Randomized tests of the layer against an independent solver (hypothesis, seeded).

* **QPs with a known optimum** (the QP core): random ``(H, g, C, l, u)`` built around a point
  ``v*`` and sign-correct multipliers ``y*`` (so ``v*`` is optimal by construction), in five
  kinds: generic, duplicated active rows, redundant active rows (a row that is the sum of two
  active ones), LP-like (zero curvature in the directions the active rows pin) and equality
  rows. Every one must come back certified (``"solved"``), with the optimal value of cvxpy +
  Clarabel and a full KKT error at round-off.
* **Wrong answers never certified**: a perturbed optimum given to the least-squares
  certification is refused.
* **Declared linear MPC problems** (random dimensions, horizons, weights, hard input boxes,
  hard or soft state boxes, some active), solved by the layer and by an independent sparse
  transcription of the same MPC in cvxpy + Clarabel (states as variables, not our condensing).
* **Infeasible declared problems** (a hard state box out of reach of the input box): every one
  raises :class:`InfeasibleError`.
* **Gradients** of a declared problem with a learnable weight and reference against central
  differences, at points with active and inactive constraints.

Sizes: ``N_CASES`` QPs (and as many wrong points), ``N_MPC`` declared problems in the default
run; the ``slow`` tests run ``N_CASES_SLOW`` and ``N_MPC_SLOW`` more.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

hypothesis = pytest.importorskip("hypothesis", reason="the 'dev' extra provides hypothesis")
cp = pytest.importorskip("cvxpy", reason="the reference solver (cvxpy + Clarabel) is missing")

from _gradcheck import central_difference  # noqa: E402
from conftest import F64  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lmpcil.mpc import LSQ, Box, Dynamics, LayerConfig, LinearizedMPC, MPCProblem, Parameter  # noqa: E402
from lmpcil.mpc.backends import make_backend  # noqa: E402
from lmpcil.mpc.errors import InfeasibleError  # noqa: E402
from lmpcil.mpc.kkt import optimality_error  # noqa: E402
from lmpcil.mpc.polish import ActiveSetRule, certify_with_lsq_multipliers  # noqa: E402
from lmpcil.mpc.qp import kkt_solve  # noqa: E402

N_CASES, N_CASES_SLOW = 300, 2000
N_MPC, N_MPC_SLOW = 120, 600
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
KINDS = ("generic", "duplicated", "redundant", "lp_like", "equality")
TALLY: dict[str, int] = {}
MPC_TALLY = {"active": 0, "inactive": 0, "infeasible": 0}


# ------------------------------------------------------------------------------ QPs
def known_optimum_qp(seed: int, kind: str):
    """``(H, g, C, l, u, v*)`` with ``v*`` optimal by construction (KKT with y* of the right
    signs; H positive semidefinite)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 6))
    k = int(rng.integers(1 if kind != "redundant" else 2, n + 1))  # active, nonzero dual
    m_free = int(rng.integers(0, 4))  # inactive rows
    v = rng.normal(size=n)
    if kind == "lp_like":  # zero curvature where unit rows pin the optimum
        d = rng.uniform(0.5, 2.0, size=n)
        zero = rng.choice(n, size=k, replace=False)
        d[zero] = 0.0
        H = np.diag(d)
        active = np.eye(n)[zero]
    else:
        q = rng.normal(size=(n, n))
        H = q @ q.T + 0.1 * np.eye(n)
        active = rng.normal(size=(k, n))
    y_act = rng.uniform(0.2, 2.0, size=k) * rng.choice([-1.0, 1.0], size=k)
    if kind == "redundant" and k >= 2:  # two rows at the same side: their sum is redundant
        y_act[:2] = np.abs(y_act[:2]) * rng.choice([-1.0, 1.0])
    rows, lo, up, ys = [], [], [], []
    for r, yr in zip(active, y_act, strict=True):
        val = r @ v
        rows.append(r)
        ys.append(yr)
        if kind == "equality":
            lo.append(val)
            up.append(val)
        elif yr > 0:  # at the upper bound
            lo.append(-np.inf if rng.random() < 0.5 else val - rng.uniform(0.5, 2))
            up.append(val)
        else:
            lo.append(val)
            up.append(np.inf if rng.random() < 0.5 else val + rng.uniform(0.5, 2))
    if kind == "duplicated":  # the same active row twice (LICQ fails)
        j = int(rng.integers(0, k))
        rows.append(rows[j])
        lo.append(lo[j])
        up.append(up[j])
        ys.append(0.0)
    built = kind
    if kind == "redundant":
        built = "generic"  # unless a redundant row can be added below
    if kind == "redundant" and k >= 2:  # a row that is the sum of two active rows
        i, j = 0, 1
        if np.sign(ys[i]) == np.sign(ys[j]):
            built = "redundant"
            rows.append(rows[i] + rows[j])
            if ys[i] > 0:
                lo.append(-np.inf)
                up.append(up[i] + up[j])
            else:
                lo.append(lo[i] + lo[j])
                up.append(np.inf)
            ys.append(0.0)
    for _ in range(m_free):  # inactive rows, with slack
        r = rng.normal(size=n)
        val = r @ v
        rows.append(r)
        lo.append(val - rng.uniform(0.3, 2.0))
        up.append(val + rng.uniform(0.3, 2.0))
        ys.append(0.0)
    C = np.array(rows)
    g = -H @ v - C.T @ np.array(ys)
    known_optimum_qp.built = built
    return H, g, C, np.array(lo), np.array(up), v


def reference_value(H, g, C, lo, up) -> float:
    """The optimal value by cvxpy + Clarabel (independent of the layer)."""
    x = cp.Variable(H.shape[0])
    cons = []
    for i in range(C.shape[0]):
        if np.isfinite(up[i]):
            cons.append(C[i] @ x <= up[i])
        if np.isfinite(lo[i]):
            cons.append(C[i] @ x >= lo[i])
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(H)) + g @ x), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == "optimal", prob.status
    return float(prob.value)


def _qp_property(seed: int, kind: str, solver: str):
    H, g, C, lo, up, v_star = known_optimum_qp(seed, kind)
    t = [torch.as_tensor(a, dtype=F64).unsqueeze(0) for a in (H, g, C, lo, up)]
    v, y, info = kkt_solve(make_backend(solver), *t)
    built = known_optimum_qp.built
    TALLY[built] = TALLY.get(built, 0) + 1
    assert info.status == ["solved"], (kind, seed, info.status, float(info.kkt_error[0]))
    f = lambda z: 0.5 * z @ H @ z + g @ z  # noqa: E731
    best = f(v_star)
    got = f(v[0].numpy())
    assert abs(got - best) <= 1e-8 * max(1.0, abs(best)), (kind, seed, got, best)
    assert abs(reference_value(H, g, C, lo, up) - best) <= 1e-6 * max(1.0, abs(best))
    cv = C @ v[0].numpy()
    assert (cv <= up + 1e-9).all() and (cv >= lo - 1e-9).all()
    scale = max(1.0, float(np.abs(g).max()))
    assert float(optimality_error(v, y, *t)[0]) <= 1e-8 * scale


@settings(max_examples=N_CASES, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.sampled_from(KINDS), st.sampled_from(["daqp", "osqp"]))
def test_qps_with_a_known_optimum_are_solved_and_certified(seed, kind, solver):
    _qp_property(seed, kind, solver)


@pytest.mark.slow
@settings(max_examples=N_CASES_SLOW, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.sampled_from(KINDS), st.sampled_from(["daqp", "osqp"]))
def test_qps_with_a_known_optimum_many(seed, kind, solver):
    _qp_property(seed, kind, solver)


@settings(max_examples=N_CASES, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.sampled_from(KINDS), st.floats(1e-5, 1e-1))
def test_a_wrong_point_is_never_certified(seed, kind, size):
    H, g, C, lo, up, v_star = known_optimum_qp(seed, kind)
    t = [torch.as_tensor(a, dtype=F64) for a in (H, g, C, lo, up)]
    rng = np.random.default_rng(seed + 1)
    wrong = v_star + size * rng.normal(size=v_star.shape) / np.sqrt(v_star.size)
    f = lambda z: 0.5 * z @ H @ z + g @ z  # noqa: E731
    if f(wrong) <= f(v_star) + 1e-12:  # (cannot happen for a unique optimum; for safety)
        return
    cert = certify_with_lsq_multipliers(*t, torch.as_tensor(wrong, dtype=F64), ActiveSetRule())
    assert cert is None
    right = certify_with_lsq_multipliers(*t, torch.as_tensor(v_star, dtype=F64), ActiveSetRule())
    assert right is not None  # the optimum itself is certified, whatever the degeneracy


# ------------------------------------------------------------------------------ declared MPCs
def random_linear_mpc(seed: int, soft: bool, infeasible: bool = False):
    """A random linear MPC, its independent cvxpy transcription and an initial state."""
    rng = np.random.default_rng(seed)
    nx, nu, n = int(rng.integers(1, 4)), int(rng.integers(1, 3)), int(rng.integers(3, 9))
    A = np.eye(nx) + 0.1 * rng.normal(size=(nx, nx))
    B = 0.1 * rng.normal(size=(nx, nu)) + 0.1 * np.eye(nx, nu)
    wx = rng.uniform(0.5, 2.0, size=nx)
    wu = rng.uniform(0.05, 0.5, size=nu)
    ref = rng.normal(size=nx) * 2.0
    umax = rng.uniform(0.3, 1.5, size=nu)
    xmax = rng.uniform(0.8, 2.0)
    x0 = rng.normal(size=nx) * (0.3 if not infeasible else 0.0)
    if infeasible:  # the first state is out of the box and the inputs cannot bring it back
        x0[0] = xmax + 10.0 * (1.0 + np.abs(A[0]).sum() + np.abs(B[0]).sum())
    At, Bt = torch.as_tensor(A), torch.as_tensor(B)

    def step(x, u, p):
        return x @ At.T.to(x.dtype) + u @ Bt.T.to(u.dtype)

    states = tuple(f"x{i}" for i in range(nx))
    inputs = tuple(f"u{i}" for i in range(nu))
    problem = MPCProblem(
        dynamics=Dynamics(states=states, inputs=inputs, step=step, dt=0.1),
        horizon=n,
        cost=(
            LSQ(
                "track",
                states=states,
                weight=wx.tolist(),
                reference=ref.tolist(),
                stages=slice(1, None),
            ),
            LSQ("effort", inputs=inputs, weight=wu.tolist()),
        ),
        constraints=(
            Box("u_box", inputs=inputs, lower=(-umax).tolist(), upper=umax.tolist()),
            Box(
                "x_box",
                states=(states[0],),
                lower=-xmax,
                upper=xmax,
                stages=slice(1, None),
                soft=soft,
            ),
        ),
    )

    def reference(l1=1e3, l2=10.0):
        x = cp.Variable((n + 1, nx))
        u = cp.Variable((n, nu))
        cons = [x[0] == x0]
        cost = 0
        for k in range(n):
            cons += [x[k + 1] == A @ x[k] + B @ u[k], cp.abs(u[k]) <= umax]
            cost += cp.sum(cp.multiply(wu, cp.square(u[k])))
        for k in range(1, n + 1):
            cost += cp.sum(cp.multiply(wx, cp.square(x[k] - ref)))
        if soft:
            e = cp.Variable((n, 2), nonneg=True)
            cons += [x[1:, 0] - e[:, 0] <= xmax, x[1:, 0] + e[:, 1] >= -xmax]
            cost += l1 * cp.sum(e) + 0.5 * l2 * cp.sum_squares(e)
        else:
            cons += [cp.abs(x[1:, 0]) <= xmax]
        prob = cp.Problem(cp.Minimize(cost), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        return prob, u.value

    def objective(u_val):
        """The same MPC's cost (and the largest constraint violation) of an input plan."""
        xs = [x0]
        for k in range(n):
            xs.append(A @ xs[-1] + B @ u_val[k])
        xs = np.array(xs)
        cost = float((wu * u_val**2).sum() + (wx * (xs[1:] - ref) ** 2).sum())
        over = np.maximum(np.abs(xs[1:, 0]) - xmax, 0.0)
        if soft:
            cost += float(1e3 * over.sum() + 0.5 * 10.0 * (over**2).sum())
            viol = float(np.maximum(np.abs(u_val) - umax, 0).max())
        else:
            viol = max(float(over.max()), float(np.maximum(np.abs(u_val) - umax, 0).max()))
        return cost, viol

    reference.objective = objective

    return problem, reference, torch.as_tensor(x0, dtype=F64).unsqueeze(0), umax, xmax


def _mpc_property(seed, soft):
    """Returns "active", "inactive" (a constraint active or not) or "infeasible" (the
    reference says so, and the layer must raise)."""
    problem, reference, x0, umax, xmax = random_linear_mpc(seed, soft)
    layer = LinearizedMPC(problem, LayerConfig(solver="daqp"))
    prob, u_ref = reference()
    if prob.status in ("infeasible", "infeasible_inaccurate"):  # (an unstable A, a hard box)
        with pytest.raises(InfeasibleError):
            layer(x0)
        return "infeasible"
    assert prob.status == "optimal", prob.status
    res = layer(x0)
    assert res.info.status == ["solved"]
    u = res.u[0].detach().numpy()
    mine, viol = reference.objective(u)
    theirs, _ = reference.objective(u_ref)
    scale = max(1.0, abs(theirs))
    # feasible, and at least as good as the interior point's answer (which meets active
    # bounds only to its tolerance); the unique optimum then agrees to that tolerance
    assert viol <= 1e-9, (seed, soft, viol)
    assert mine <= theirs + 1e-8 * scale, (seed, soft, mine, theirs)
    assert float(np.abs(u - u_ref).max()) <= 1e-4 * max(1.0, float(np.abs(u_ref).max()))
    active = res.info.active
    return "active" if bool(active["u_box"].any() or active["x_box"].any()) else "inactive"


@settings(max_examples=N_MPC, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_declared_linear_mpcs_equal_an_independent_transcription(seed, soft):
    MPC_TALLY[_mpc_property(seed, soft)] += 1


@pytest.mark.slow
@settings(max_examples=N_MPC_SLOW, **SETTINGS)
@given(st.integers(0, 2**31 - 1), st.booleans())
def test_declared_linear_mpcs_many(seed, soft):
    _mpc_property(seed, soft)


@settings(max_examples=max(N_CASES // 3, 20), **SETTINGS)
@given(st.integers(0, 2**31 - 1))
def test_infeasible_declared_mpcs_are_always_flagged(seed):
    problem, _, x0, _, _ = random_linear_mpc(seed, soft=False, infeasible=True)
    with pytest.raises(InfeasibleError) as err:
        LinearizedMPC(problem, LayerConfig(solver="daqp"))(x0)
    assert err.value.batch_index == 0


@pytest.mark.parametrize("seed", range(6))
def test_gradients_of_random_declared_problems_match_central_differences(seed):
    """d(sum u)/d(weight, reference) by the kkt backward vs central differences, at points
    where some input bounds are active and others not."""
    rng = np.random.default_rng(100 + seed)
    nx = 2
    n = 6
    A = np.eye(nx) + 0.1 * rng.normal(size=(nx, nx))
    B = 0.1 * np.eye(nx)
    At, Bt = torch.as_tensor(A), torch.as_tensor(B)
    problem = MPCProblem(
        dynamics=Dynamics(
            states=("a", "b"), inputs=("ua", "ub"), dt=0.1, step=lambda x, u, p: x @ At.T + u @ Bt.T
        ),
        horizon=n,
        cost=(
            LSQ("track", states=("a", "b"), weight="w", reference="r", stages=slice(1, None)),
            LSQ("effort", inputs=("ua", "ub"), weight=0.1),
        ),
        constraints=(Box("u_box", inputs=("ua", "ub"), lower=-1.0, upper=1.0),),
        parameters=(Parameter("w", 1.0, kind="learnable"), Parameter("r", 0.0, kind="learnable")),
    )
    mpc = LinearizedMPC(problem)
    x0 = torch.as_tensor(rng.normal(size=(4, nx)), dtype=F64)
    theta = torch.as_tensor(np.c_[rng.uniform(0.5, 2, 4), rng.uniform(-8, 8, 4)], dtype=F64)
    theta.requires_grad_(True)
    res = mpc(x0, theta)
    act = res.info.active["u_box"]
    assert bool(act.any()) and not bool(act.all())
    (grad,) = torch.autograd.grad(res.u.sum(), theta)
    fd = central_difference(lambda t: mpc(x0, t).u.sum((1, 2)), theta, 1e-6, batched=True)
    assert float((grad - fd).abs().max()) <= 1e-6 * max(1.0, float(fd.abs().max()))


@settings(max_examples=15, **SETTINGS)
@given(st.integers(0, 2**31 - 1))
def test_converged_sqp_equals_the_nlp_on_random_nonlinear_problems(seed):
    """A damped pendulum with random damping, gain, weights, horizon and torque limit: the QP
    layer iterated to convergence and the NLP layer (CasADi/IPOPT) of the same declaration
    find the same plan."""
    pytest.importorskip("casadi")
    from lmpcil.mpc import NLPMPC

    rng = np.random.default_rng(seed)
    damping, gain = rng.uniform(0.05, 0.5), rng.uniform(0.5, 2.0)
    tmax = rng.uniform(0.5, 2.0)
    n = int(rng.integers(5, 12))

    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -gain * mx.sin(th) - damping * om + tau])

    problem = MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=n,
        cost=(
            LSQ(
                "angle",
                states=("th", "om"),
                weight=[rng.uniform(0.5, 2), 0.1],
                reference=[rng.uniform(-1, 1), 0.0],
                stages=slice(1, None),
            ),
            LSQ("torque", inputs=("tau",), weight=rng.uniform(0.01, 0.2)),
        ),
        constraints=(Box("limit", inputs=("tau",), lower=-tmax, upper=tmax),),
    )
    x0 = torch.as_tensor([[rng.uniform(-2, 2), rng.uniform(-1, 1)]], dtype=F64)
    sqp = LinearizedMPC(problem, LayerConfig(sqp_iters=60, sqp_tol=1e-11))(x0)
    nlp = NLPMPC(problem)(x0)
    assert sqp.info.sqp_status == ["converged"] and nlp.info.status == ["solved"]
    assert float((sqp.u - nlp.u).abs().max()) <= 1e-7


def test_every_kind_was_drawn():
    """Run after the QP tests: the generator produced every degenerate kind."""
    if not TALLY:
        pytest.skip("the randomized QP tests did not run in this session")
    print(f"randomized QPs with a known optimum, by kind: {dict(sorted(TALLY.items()))}")
    print(f"random declared MPCs (an active constraint / none / infeasible): {MPC_TALLY}")
    assert set(TALLY) == set(KINDS), TALLY
    if sum(MPC_TALLY.values()):
        assert MPC_TALLY["active"] >= sum(MPC_TALLY.values()) // 2, MPC_TALLY


def test_a_singular_equality_solve_is_not_certified():
    """Found by a sweep over seeds: duplicated rows both taken active from OSQP's answer give
    an equality system that LU did not flag as singular; its finite point met neither its rows
    nor stationarity and used to be certified. Now the polish checks both, DAQP's active set
    is tried, and the right point comes back."""
    _qp_property(14, "duplicated", "osqp")
