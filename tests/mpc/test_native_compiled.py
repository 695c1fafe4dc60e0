"""``LayerConfig(jacobians="compiled")``: a declared model's and nonlinear rows' CasADi
functions generated as C, compiled once by the system's C compiler and loaded from a cache.

Checked: the compiled functions give the virtual machine's numbers (the layer's answers and
gradients equal to 1e-13, the Jacobians bit for bit); a second layer of the same problem loads
the library without compiling; a copied (pickled) layer keeps working; where no compiler is
found, or the compile fails, the layer is refused with the reason and nothing is left in the
cache.
"""

from __future__ import annotations

import copy
import shutil

import pytest
import torch
from conftest import F64

import lmpcil.mpc.native as native
from lmpcil.mpc import (
    LSQ,
    Box,
    Dynamics,
    LayerConfig,
    LinearizedMPC,
    MPCProblem,
    Nonlinear,
    Parameter,
)
from lmpcil.mpc.errors import InvalidInputError

pytest.importorskip("casadi")
pytestmark = pytest.mark.skipif(native.c_compiler() is None, reason="no C compiler")


def _ode(x, u, p, mx):
    px, py, th, v = mx.unstack(x)
    a, om = mx.unstack(u)
    return mx.stack([v * mx.cos(th), v * mx.sin(th), om, a - p["drag"] * v * v])


def _clearance(x, u, p, mx):
    px, py, _, _ = mx.unstack(x)
    return mx.stack([(px - 2.0) * (px - 2.0) + (py - 0.3) * (py - 0.3)])


def problem(name: str = "compiled_car") -> MPCProblem:
    return MPCProblem(
        name=name,
        dynamics=Dynamics(states=("px", "py", "th", "v"), inputs=("a", "om"), ode=_ode, dt=0.1),
        horizon=12,
        cost=(
            LSQ("lateral", states=("py",), weight=1.0, reference="y_ref", stages=slice(1, None)),
            LSQ("speed", states=("v",), weight=0.5, reference=3.0, stages=slice(1, None)),
            LSQ("effort", inputs=("a", "om"), weight=0.1),
        ),
        constraints=(
            Box("yaw", inputs=("om",), lower=-1.0, upper=1.0),
            Nonlinear("clear", h=_clearance, rows=1, lower=0.25, stages=slice(1, None)),
        ),
        parameters=(
            Parameter("y_ref", 0.0, kind="learnable"),
            Parameter("drag", 0.05, kind="runtime"),
        ),
    )


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LMPCIL_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _inputs(batch: int = 6):
    gen = torch.Generator().manual_seed(2)
    x0 = torch.zeros(batch, 4, dtype=F64)
    x0[:, 1] = torch.rand(batch, generator=gen, dtype=F64) * 0.4 - 0.2
    x0[:, 3] = 2.5 + torch.rand(batch, generator=gen, dtype=F64)
    theta = torch.rand(batch, 1, generator=gen, dtype=F64) * 0.6 - 0.3
    return x0, theta, {"drag": torch.full((batch,), 0.05, dtype=F64)}


def _solve(mpc, x0, theta, runtime):
    th = theta.clone().requires_grad_(True)
    res = mpc(x0, th, runtime)
    (grad,) = torch.autograd.grad(res.u.sum(), th)
    return res, grad


def test_compiled_functions_give_the_virtual_machines_numbers(cache):
    x0, theta, runtime = _inputs()
    vm = LinearizedMPC(problem(), LayerConfig(jacobians="casadi"))
    cc = LinearizedMPC(problem(), LayerConfig(jacobians="compiled"))
    assert cc.compiled.native.compiled and not vm.compiled.native.compiled
    assert list(cache.glob("casadi-*/lmpcil_*.so"))  # the libraries, cached
    res_vm, grad_vm = _solve(vm, x0, theta, runtime)
    res_cc, grad_cc = _solve(cc, x0, theta, runtime)
    assert res_cc.info.active["clear"].any()  # a nonlinear row at its bound somewhere
    torch.testing.assert_close(res_cc.u, res_vm.u, rtol=0, atol=1e-13)
    torch.testing.assert_close(grad_cc, grad_vm, rtol=0, atol=1e-13)
    xr, p = cc.resolve(x0, theta, runtime)
    xbar, ubar = cc.linearization_point(xr, p, None)
    for a, b in zip(
        cc.compiled.native.dynamics(xbar, ubar, p),
        vm.compiled.native.dynamics(xbar, ubar, p),
        strict=True,
    ):
        assert torch.equal(a, b)


def test_a_second_layer_loads_the_library_without_compiling(cache, monkeypatch):
    LinearizedMPC(problem(), LayerConfig(jacobians="compiled"))
    runs = []
    inner = native.subprocess.run

    def counted(*args, **kwargs):
        runs.append(args)
        return inner(*args, **kwargs)

    monkeypatch.setattr(native.subprocess, "run", counted)
    mpc = LinearizedMPC(problem(), LayerConfig(jacobians="compiled"))
    twin = copy.deepcopy(mpc)  # rebuilt from its declaration, from the cache
    assert runs == []
    x0, theta, runtime = _inputs(2)
    torch.testing.assert_close(twin(x0, theta, runtime).u, mpc(x0, theta, runtime).u)


def test_no_compiler_is_refused_with_the_reason(cache, monkeypatch):
    monkeypatch.setattr(native, "c_compiler", lambda: None)
    with pytest.raises(InvalidInputError, match="needs a C compiler"):
        LinearizedMPC(problem(), LayerConfig(jacobians="compiled"))
    assert not cache.exists() or not any(cache.rglob("*"))


def test_a_failed_compile_leaves_nothing_behind(cache, monkeypatch):
    false = shutil.which("false")
    if false is None:
        pytest.skip("no `false` command")
    monkeypatch.setenv("CC", false)
    with pytest.raises(InvalidInputError, match="failed on the generated function"):
        LinearizedMPC(problem("compiled_fails"), LayerConfig(jacobians="compiled"))
    assert not [f for f in cache.rglob("*") if f.is_file()]
    assert not list(cache.rglob(".build-*"))


def test_a_cache_folder_others_can_write_is_refused(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # as a folder under /tmp anyone may write into
    monkeypatch.setenv("LMPCIL_CACHE_DIR", str(shared))
    with pytest.raises(native.CompileError, match="not this user's own"):
        LinearizedMPC(problem("compiled_shared"), LayerConfig(jacobians="compiled"))
    assert not list(shared.rglob("*.so"))


def test_a_compiler_command_with_a_wrapper_is_understood(cache, monkeypatch):
    cc = native.c_compiler()
    monkeypatch.setenv("CC", f"env {cc[0]}")  # a wrapper before the compiler, as ccache
    assert native.c_compiler() == [shutil.which("env"), cc[0]]
    mpc = LinearizedMPC(problem("compiled_wrapped"), LayerConfig(jacobians="compiled"))
    assert mpc.compiled.native.compiled
