"""The layers' configurations (:mod:`lmpcil.mpc.config`) and result types
(:mod:`lmpcil.mpc.results`): each option where it applies, checked once; the NLP layer does
not import the QP layer; the old addresses still work."""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from conftest import F64

import lmpcil.mpc
from lmpcil.mpc import (
    LSQ,
    ActiveSetRule,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MapGradient,
    MPCProblem,
    NLPConfig,
    Parameter,
    QPGradient,
)
from lmpcil.mpc import config as config_module
from lmpcil.mpc import layer as layer_module
from lmpcil.mpc import results as results_module
from lmpcil.mpc.errors import InvalidInputError, UnknownOptionError

MPC_SRC = Path(__file__).resolve().parents[2] / "src" / "lmpcil" / "mpc"


def _imported_modules(path: Path) -> set[str]:
    """The sibling modules of ``lmpcil.mpc`` a file imports (``from .x import``,
    ``from lmpcil.mpc.x import``, ``from . import x``), anywhere in the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 1:
                found.update([mod.split(".")[0]] if mod else [a.name for a in node.names])
            elif mod.startswith("lmpcil.mpc."):
                found.add(mod.split(".")[2])
            elif mod == "lmpcil.mpc":
                found.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("lmpcil.mpc."):
                    found.add(a.name.split(".")[2])
    return found


def test_the_nlp_layer_does_not_import_the_qp_layer():
    nlp = _imported_modules(MPC_SRC / "nlp.py")
    assert "layer" not in nlp, sorted(nlp)
    assert {"config", "results"} <= nlp
    # the shared modules depend on neither layer
    for shared in ("config.py", "results.py"):
        assert not {"layer", "nlp"} & _imported_modules(MPC_SRC / shared), shared


def test_the_old_addresses_and_the_package_give_the_same_objects():
    for name in ("MPCResult", "MPCInfo", "WarmStart", "as_warm_start"):
        assert getattr(layer_module, name) is getattr(results_module, name)
    for name in ("LayerConfig", "DIFF_METHODS", "GRAD_MODES", "JACOBIAN_MODES", "MapGradient"):
        assert getattr(layer_module, name) is getattr(config_module, name)
    from lmpcil.mpc.layer import LayerConfig as OldAddress
    from lmpcil.mpc.layer import MPCResult as OldResult

    assert OldAddress is LayerConfig and OldResult is lmpcil.mpc.MPCResult
    for name in ("QPGradient", "MapGradient", "NLPConfig", "LayerConfig", "WarmStart"):
        assert name in lmpcil.mpc.__all__  # lmpcil's own: tests/problems/test_lane_keeping.py


# ------------------------------------------------------------------------------ LayerConfig
def test_the_gradient_is_an_object_and_the_strings_are_its_shorthand():
    assert LayerConfig().grad == QPGradient() == LayerConfig(grad="qp").grad
    assert LayerConfig(grad="map").grad == MapGradient() == MapGradient(tol=1e-12, iters=60)
    assert LayerConfig(grad="map") == LayerConfig(grad=MapGradient())
    own = LayerConfig(grad=MapGradient(tol=1e-13, iters=5), sqp_iters=3)
    assert own.map_gradient == MapGradient(1e-13, 5) and LayerConfig().map_gradient is None
    # dataclasses.replace re-checks and keeps the object
    assert replace(own, sqp_iters=4).grad == MapGradient(1e-13, 5)
    assert replace(own, grad="qp").grad == QPGradient()
    assert (QPGradient.mode, MapGradient.mode) == ("qp", "map")
    with pytest.raises(UnknownOptionError, match="gradient mode .* 'qp', 'map'"):
        LayerConfig(grad="whole")
    with pytest.raises(InvalidInputError, match="grad must be QPGradient"):
        LayerConfig(grad=1)
    # the adjoint's settings exist only where they apply
    with pytest.raises(TypeError, match="map_tol"):
        LayerConfig(map_tol=1e-10)
    with pytest.raises(TypeError):
        QPGradient(tol=1e-10)
    for bad in ({"iters": 0}, {"iters": 2.0}, {"iters": True}):
        with pytest.raises(InvalidInputError, match="MapGradient iters"):
            MapGradient(**bad)
    for tol in (0.0, -1.0, float("nan"), "1e-9"):
        with pytest.raises(InvalidInputError, match="MapGradient tol"):
            MapGradient(tol=tol)


def test_the_string_options_are_typed_and_checked_once():
    assert config_module.DIFF_METHODS == ("kkt", "cvxpylayers", "osqp")
    assert config_module.JACOBIAN_MODES == ("auto", "casadi", "compiled", "torch")
    assert config_module.GRAD_MODES == ("qp", "map")
    with pytest.raises(UnknownOptionError, match="diff method 'kk'.*'kkt', 'cvxpylayers'"):
        LayerConfig(diff="kk")
    with pytest.raises(UnknownOptionError, match="Jacobian mode"):
        LayerConfig(jacobians="jax")
    for name, bad in (("sqp_iters", 0), ("sqp_iters", 2.5), ("warm_rounds", 0)):
        with pytest.raises(InvalidInputError, match=f"{name} must be an integer >= 1"):
            LayerConfig(**{name: bad})
    with pytest.raises(InvalidInputError, match="active_set must be an ActiveSetRule"):
        LayerConfig(active_set={"dual_tol": 1e-7})
    with pytest.raises(InvalidInputError, match="diff='kkt'"):
        LayerConfig(grad=MapGradient(), diff="cvxpylayers")


def _tiny() -> MPCProblem:
    def ode(x, u, p, mx):
        th, om = mx.unstack(x)
        (tau,) = mx.unstack(u)
        return mx.stack([om, -2.0 * mx.sin(th) - p["damping"] * om + tau])

    return MPCProblem(
        dynamics=Dynamics(states=("th", "om"), inputs=("tau",), ode=ode, dt=0.1),
        horizon=8,
        cost=(
            LSQ("angle", states=("th", "om"), weight=[1.0, 0.1], stages=slice(1, None)),
            LSQ("torque", inputs=("tau",), weight=0.05),
        ),
        constraints=(Box("limit", inputs=("tau",), lower=-1.5, upper=1.5),),
        parameters=(Parameter("damping", 0.2, kind="learnable"),),
    )


def test_shorthand_and_object_give_the_same_numbers_bit_for_bit():
    """SQP with ``grad="map"``, where the adjoint's ``tol`` and ``iters`` are used."""
    x0 = torch.tensor([[2.0, 0.0], [0.5, 0.3]], dtype=F64)
    out = []
    for grad in ("map", MapGradient(tol=1e-12, iters=60)):
        cfg = LayerConfig(grad=grad, sqp_iters=30, sqp_tol=1e-12, jacobians="torch")
        mpc = LinearizedMPC(_tiny(), cfg)
        th = torch.tensor([[0.2], [0.3]], dtype=F64, requires_grad=True)
        res = mpc(x0, th)
        (res.u.sum() + res.x[..., 0].pow(2).sum()).backward()
        out.append((res.u.detach(), th.grad))
    assert torch.equal(out[0][0], out[1][0]) and torch.equal(out[0][1], out[1][1])


# ------------------------------------------------------------------------------ NLPConfig
def test_nlp_config_holds_what_the_nlp_layer_reads():
    assert NLPConfig() == NLPConfig(warm_start=True, active_set=ActiveSetRule())
    rule = ActiveSetRule(primal_tol=1e-6)
    layer = LayerConfig(warm_start=False, active_set=rule, sqp_iters=5, grad="map")
    assert NLPConfig.from_layer(layer) == NLPConfig(warm_start=False, active_set=rule)
    assert config_module.NLP_FIELDS == ("warm_start", "active_set")
    qp_only = config_module.qp_only_fields()
    assert "sqp_iters" in qp_only and "warm_start" not in qp_only
    assert len(qp_only) + len(config_module.NLP_FIELDS) == 11  # every LayerConfig field
