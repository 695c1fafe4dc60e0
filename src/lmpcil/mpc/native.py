"""Jacobians of declared models evaluated in CasADi's virtual machine (no autograd needed).

A declared model (``Dynamics(ode=...)``) and a nonlinear row (``Nonlinear(h=...)``) are
functions written against the math namespace :mod:`lmpcil.mpc.ops`; the NLP layer already
evaluates them on CasADi symbols. Here the same functions are evaluated once on CasADi ``SX``
symbols when a layer is built, differentiated symbolically, and turned into one CasADi
``Function`` per use: the RK4 step ``F(x, u, p)`` with ``dF/dx`` and ``dF/du``, or a row
``h(x, u, p)`` with its two Jacobians. A call then evaluates that function over all
``batch x horizon`` points in one ``Function.map`` call into preallocated NumPy buffers: no
Python per operation, where :func:`torch.func.jacfwd` dispatches every operation of the model
through two functorch transforms. A cold start's rollout is one call too: the step accumulated
over the stages by CasADi's ``mapaccum`` (:meth:`NativeJacobians.rollout`), where a loop over
the stages made one call per stage.

With ``LayerConfig(jacobians="compiled")`` each of these functions is generated as C by
CasADi's code generator, compiled once by the system's C compiler (``$CC``, else ``cc``,
``gcc`` or ``clang``) into a shared library and loaded as an external function
(:func:`compiled_function`): the same operations in the same order (the same numbers), 5-7x
faster than the virtual machine on a model of about a thousand operations. The libraries are
cached under ``$LMPCIL_CACHE_DIR`` (default ``~/.cache/lmpcil``), named by a hash of the
function's serialized expression, the CasADi version and the compiler command, so a problem is
compiled once per machine (0.2-0.5 s a function), not once per layer.

Used by the layer (``LayerConfig(jacobians="auto")``, the default) when nothing at the point
needs a gradient (the parameters the model reads carry no ``requires_grad``, the point is a
constant: the common case, with the model's parameters fixed and the cost learned), CasADi is
installed (the ``nlp`` extra) and the tensors are float64 on the CPU; otherwise the layer uses
:mod:`torch.func`. Both give the same numbers to round-off (tested to 1e-12).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .errors import InvalidInputError
from .ops import casadi_ops, numpy_fast_path
from .problem import MPCProblem, Nonlinear, Parameter


def casadi_available() -> bool:
    """Whether CasADi can be imported (the ``nlp`` extra)."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


#: The compiler's flags for a generated function: no fast-math and no fused multiply-adds
#: (the virtual machine's numbers exactly, on every architecture).
COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-shared", "-fPIC")


class CompileError(InvalidInputError):
    """``jacobians="compiled"`` cannot be served: no C compiler, a failed compile, or a cache
    folder that is not the user's own."""


def c_compiler() -> list[str] | None:
    """The C compiler's command (a list: ``$CC`` may hold a wrapper, ``"ccache gcc"``):
    ``$CC`` if set and found, else ``cc``, ``gcc`` or ``clang``; None where there is none."""
    if os.environ.get("CC"):
        cmd = shlex.split(os.environ["CC"])
        found = shutil.which(cmd[0]) if cmd else None
        return [found, *cmd[1:]] if found else None
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    return None


@functools.cache
def _compiler_identity(cmd: tuple[str, ...]) -> str:
    """The compiler's first line of ``--version`` (part of a library's name)."""
    try:
        out = subprocess.run([*cmd, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return (out.stdout.splitlines() or [""])[0]


def _own_folder(folder: Path) -> Path:
    """``folder``, created private (0700) if missing; refused unless it belongs to this user
    and no one else can write into it (a library found there is loaded and run)."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = folder.stat()
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        raise CompileError(
            f"jacobians='compiled': the cache folder {folder} is not this user's own (owner "
            f"uid {st.st_uid}, mode {oct(st.st_mode & 0o777)}): a library there would be "
            "loaded and run; set LMPCIL_CACHE_DIR to a folder of your own"
        )
    return folder


def cache_dir() -> Path:
    """Where compiled functions are kept: ``$LMPCIL_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/lmpcil``, else ``~/.cache/lmpcil``."""
    env = os.environ.get("LMPCIL_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "lmpcil"


def compiled_function(ca: Any, fun: Any, rebuild: Callable[[str], Any]) -> Any:
    """``fun`` (a CasADi ``Function``) as an external function compiled to C, from the cache
    or compiled now. ``rebuild(name)`` gives the same function under another name (the C
    symbol: ``lmpcil_<hash>``). A compile writes into a temporary folder of the cache and moves
    the library in place only once it is whole (concurrent builds of the same function are
    safe; a failed one leaves nothing). Raises :class:`InvalidInputError` where no C compiler
    is found or the compile fails."""
    cc = c_compiler()
    if cc is None:
        raise CompileError(
            "jacobians='compiled' needs a C compiler (none of $CC, cc, gcc, clang was found); "
            "install one (e.g. gcc) or set CC, or use jacobians='auto' (CasADi's virtual "
            "machine)"
        )
    digest = hashlib.sha256()
    identity = (_compiler_identity(tuple(cc)), platform.machine(), sys.platform)
    for part in (fun.serialize(), ca.__version__, *cc, *COMPILE_FLAGS, *identity):
        digest.update(str(part).encode() + b"\0")
    name = f"lmpcil_{digest.hexdigest()[:24]}"
    try:
        folder = _own_folder(_own_folder(cache_dir()) / f"casadi-{ca.__version__}")
    except OSError as exc:
        raise CompileError(
            f"jacobians='compiled': the cache folder cannot be made ({exc}); set "
            "LMPCIL_CACHE_DIR to a writable folder, or use jacobians='auto'"
        ) from exc
    lib = folder / f"{name}.so"
    if not lib.exists():
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            gen = ca.CodeGenerator(f"{name}.c")
            gen.add(rebuild(name))
            gen.generate(tmp + os.sep)
            built = Path(tmp) / f"{name}.so"
            cmd = [*cc, *COMPILE_FLAGS, "-o", str(built), str(Path(tmp) / f"{name}.c")]
            try:
                run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise CompileError(
                    f"jacobians='compiled': the C compiler {cc[0]} could not run ({exc}); use "
                    "jacobians='auto'"
                ) from exc
            if run.returncode != 0 or not built.exists():
                raise CompileError(
                    f"jacobians='compiled': {cc[0]} failed on the generated function "
                    f"(exit {run.returncode}): {run.stderr.strip()[-400:]}; use "
                    "jacobians='auto'"
                )
            os.replace(built, lib)
    try:
        return ca.external(name, str(lib))
    except RuntimeError as exc:  # a damaged library: compiled again on the next build
        lib.unlink(missing_ok=True)
        raise CompileError(
            f"jacobians='compiled': the cached library {lib.name} could not be loaded ({exc}); "
            "it was removed and is compiled again on the next build"
        ) from exc


def map_size(count: int) -> int:
    """The size of the mapped function that serves ``count`` points: the next power of two
    (from 8), so that a layer whose batch changes from call to call (SQP on its unconverged
    elements, a last short batch) builds a few mapped functions, not one per size."""
    return max(8, 1 << (max(count, 1) - 1).bit_length())


class _Mapped:
    """``fun.map(count)`` with its inputs and outputs in preallocated NumPy buffers.

    CasADi is column-major: an input ``(rows, count)`` is the C array ``(count, rows)``, and
    an output declared as ``M'`` (``(b, a)`` per point) comes back as the C array
    ``(count, a, b)``, i.e. ``M`` per point, with no transpose or copy in between. A call
    with fewer points fills the first rows; the others hold earlier values, evaluated and
    dropped.
    """

    def __init__(self, fun: Any, count: int):
        mapped = fun.map(count, "serial")
        self.buf, self.eval = mapped.buffer()
        self.args = [np.zeros((count, fun.size1_in(i))) for i in range(fun.n_in())]
        self.res = [
            np.zeros((count, fun.size2_out(i), fun.size1_out(i))) for i in range(fun.n_out())
        ]
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, a.data)
        for i, r in enumerate(self.res):
            self.buf.set_res(i, r.data)
        self.lock = threading.Lock()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        count = args[0].shape[0]
        with self.lock:  # one set of buffers: threads sharing a layer take turns
            for dst, src in zip(self.args, args, strict=True):
                dst[:count] = src
            self.eval()
            return [r[:count].copy() for r in self.res]


def _param_symbols(ca: Any, parameters: tuple[Parameter, ...]):
    """One SX vector ``p`` (every declared parameter flattened, C order, declaration order) and
    the dict of model symbols of :mod:`lmpcil.mpc.transcription` (vectors as columns)."""
    size = sum(par.size for par in parameters)
    p = ca.SX.sym("p", size)
    out, off = {}, 0
    for par in parameters:
        flat = p[off : off + par.size]
        off += par.size
        if len(par.dims) == 2:
            out[par.name] = ca.reshape(flat, par.dims[1], par.dims[0]).T
        else:
            out[par.name] = flat
    return p, out


class NativeJacobians:
    """CasADi Functions of a problem's model and nonlinear rows with their Jacobians.

    Built once per layer (:meth:`build` returns None where CasADi is missing or the model is
    a torch ``step`` only). :meth:`dynamics` and :meth:`constraint` return ``None`` when the
    call needs autograd; the layer then uses :mod:`torch.func`.
    """

    def __init__(self, problem: MPCProblem, compiled: bool = False):
        import casadi as ca

        dyn = problem.dynamics
        mx = casadi_ops(ca)
        x, u = ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu)
        self.nx, self.nu = dyn.nx, dyn.nu

        def expressions(pm) -> dict[str, Any]:
            out = {}
            # A torch step= is the model the layer solves (the ode may only serve the NLP):
            # CasADi's RK4 of the ode stands in for it only where there is no such step.
            if dyn.jacobians is None and dyn.step is None:
                out[_DYNAMICS] = dyn.symbolic_step(x, u, pm, mx)
            for con in problem.constraints:
                if isinstance(con, Nonlinear) and con.jacobians is None:
                    out[_ROW + con.name] = ca.vertcat(con.h(x, u, pm, mx))
            return out

        _, pm_all = _param_symbols(ca, tuple(problem.parameters))
        probe = expressions(pm_all)
        # Only the parameters the functions read are packed (and checked for autograd): a
        # learnable cost weight leaves the model's Jacobians native.
        self.parameters = tuple(
            par
            for par in problem.parameters
            if any(ca.depends_on(e, ca.vec(pm_all[par.name])) for e in probe.values())
        )
        self.names = [par.name for par in self.parameters]
        p, pm = _param_symbols(ca, self.parameters)
        self.n_p = int(p.shape[0])
        exprs = expressions({**pm_all, **pm})  # the unused names never appear
        outputs: dict[str, list] = {}
        for key, e in exprs.items():
            # dense outputs: the buffers of _Mapped hold every entry (a structural zero would
            # otherwise be left unwritten)
            outs = [e.T, ca.jacobian(e, x).T, ca.jacobian(e, u).T]
            outputs[key] = [ca.densify(o) for o in outs]
        self._step_sx: Any = None  # the RK4 step alone, for rollouts (_rollout_function)
        if _DYNAMICS in exprs:
            outputs[_STEP] = [ca.densify(exprs[_DYNAMICS].T)]
            self._step_sx = ca.Function("step", [x, u, p], [exprs[_DYNAMICS]])
        self._rollouts: dict[int, Any] = {}
        self.functions: dict[str, Any] = {}
        for i, (key, outs) in enumerate(outputs.items()):
            fun: Any = ca.Function(f"f{i}", [x, u, p], outs)
            if compiled:

                def rebuild(name: str, outs: list = outs) -> Any:
                    return ca.Function(name, [x, u, p], outs)

                fun = compiled_function(ca, fun, rebuild)
            self.functions[key] = fun
        self._mapped: dict[tuple[str, int], _Mapped] = {}
        self._problem = problem
        self.compiled = compiled
        if self._step_sx is not None and problem.horizon > 1:
            # the cold start's rollout (N - 1 steps), built (compiled) with the others
            self._rollout_function(problem.horizon - 1)

    def __getstate__(self) -> dict:
        # CasADi's function buffers do not pickle or copy: rebuilt from the declaration (a
        # compiled one from the cache)
        return {"problem": self._problem, "compiled": self.compiled}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["problem"], state.get("compiled", False))  # type: ignore[misc]

    @classmethod
    def build(
        cls, problem: MPCProblem, required: bool = False, compiled: bool = False
    ) -> NativeJacobians | None:
        """The problem's native functions, or None (no CasADi, a torch-only model, or a
        function CasADi cannot evaluate: the layer then differentiates with torch.func).
        ``required``: raise instead, with the reason. ``compiled``: compiled to C
        (:func:`compiled_function`; a missing compiler or a failed compile raises)."""
        if not casadi_available():
            return None
        mode = "compiled" if compiled else "casadi"
        try:
            out = cls(problem, compiled)
        except CompileError:  # the compiler's, with its reason
            raise
        except Exception as exc:  # written with torch-only operations: torch.func will do
            if required:
                raise InvalidInputError(
                    f"jacobians={mode!r}: problem {problem.name!r} cannot be evaluated on "
                    f"CasADi symbols ({type(exc).__name__}: {exc}); write it against the math "
                    "namespace mx only, or use jacobians='auto' or 'torch'"
                ) from exc
            return None
        if not out.functions:
            if required:
                raise InvalidInputError(
                    f"jacobians={mode!r}: problem {problem.name!r} has no function CasADi can "
                    "differentiate (a torch step= model, or analytic Jacobians given for all); "
                    "use jacobians='auto' or 'torch'"
                )
            return None
        return out

    def _eval(self, key: str, x: torch.Tensor, u: torch.Tensor, p: Mapping[str, torch.Tensor]):
        """The outputs of function ``key`` at every point of ``x`` ``(B, ..., nx)``, ``u``
        (same leading shape), or None (no such function, or autograd needed)."""
        fun = self.functions.get(key)
        if fun is None:
            return None
        values = [p[n] for n in self.names]
        if not numpy_fast_path(x, u, *values):
            return None
        lead = tuple(x.shape[:-1])
        count = math.prod(lead)
        batch = x.shape[0] if lead else 1
        if count == 0:  # an empty batch: torch.func's shapes
            return None
        pv = np.empty((count, self.n_p))
        off = 0
        for par, val in zip(self.parameters, values, strict=True):
            arr = val.detach().numpy().reshape(batch, 1, par.size)
            pv[:, off : off + par.size] = np.broadcast_to(
                arr, (batch, count // batch, par.size)
            ).reshape(count, par.size)
            off += par.size
        size = map_size(count)
        mapped = self._mapped.get((key, size))
        if mapped is None:
            mapped = self._mapped[(key, size)] = _Mapped(fun, size)
        outs = mapped(
            x.detach().numpy().reshape(count, -1), u.detach().numpy().reshape(count, -1), pv
        )
        return lead, outs

    def _jacobians(self, key: str, x, u, p):
        got = self._eval(key, x, u, p)
        if got is None:
            return None
        lead, (val, jx, ju) = got
        r = val.shape[1]  # (count, r, 1): F or h per point
        return (
            torch.from_numpy(val.reshape(*lead, r)),
            torch.from_numpy(jx.reshape(*lead, r, self.nx)),
            torch.from_numpy(ju.reshape(*lead, r, self.nu)),
        )

    def dynamics(self, x, u, p):
        """``(F, A, B)`` at ``x`` ``(B, N, nx)``, ``u`` ``(B, N, nu)`` (``p`` values
        ``(B, *shape)``), or None where autograd is needed."""
        return self._jacobians(_DYNAMICS, x, u, p)

    def constraint(self, con, x, u, p):
        """``(h, Hx, Hu)`` of a nonlinear group at ``(B, K, .)`` points, or None."""
        return self._jacobians(_ROW + con.name, x, u, p)

    def _rollout_function(self, steps: int) -> Any:
        """``X(x0, U, p)``: the states ``x_1 .. x_T`` (``(nx, T)``, i.e. ``(T, nx)`` per
        point in C order) of ``T = steps`` RK4 steps from ``x0`` under ``U`` (the inputs
        ``(T, nu)`` flattened): the step function accumulated by CasADi's ``mapaccum`` (the
        same operations as ``T`` calls of the step, in one call), compiled like the others."""
        fun = self._rollouts.get(steps)
        if fun is not None:
            return fun
        import casadi as ca

        acc = self._step_sx.mapaccum("accumulate", steps)
        x0 = ca.MX.sym("x0", self.nx)
        uv = ca.MX.sym("u", self.nu * steps)
        pv = ca.MX.sym("p", self.n_p)
        out = acc(x0, ca.reshape(uv, self.nu, steps), ca.repmat(pv, 1, steps))

        def rebuild(name: str) -> Any:
            return ca.Function(name, [x0, uv, pv], [out])

        fun = rebuild(f"rollout{steps}")
        if self.compiled:
            fun = compiled_function(ca, fun, rebuild)
        else:  # the virtual machine runs the unrolled SX faster than the MX loop
            fun = fun.expand()
        self._rollouts[steps] = fun
        self.functions[f"{_ROLLOUT}{steps}"] = fun
        return fun

    def rollout(self, x0: torch.Tensor, inputs: torch.Tensor, p) -> torch.Tensor | None:
        """States ``(B, T, nx)`` after ``x0`` ``(B, nx)`` under ``inputs`` ``(B, T, nu)``,
        in one call; None where there is no native step or autograd is needed."""
        steps = inputs.shape[1]
        if self._step_sx is None or steps == 0 or x0.shape[0] == 0:
            return None
        self._rollout_function(steps)
        got = self._eval(f"{_ROLLOUT}{steps}", x0, inputs.reshape(inputs.shape[0], -1), p)
        if got is None:
            return None
        (batch,), (val,) = got
        return torch.from_numpy(val.reshape(batch, steps, self.nx))

    def step(self, x, u, p):
        """``F(x, u)`` at ``(B, nx)``, ``(B, nu)`` (a rollout's step), or None."""
        got = self._eval(_STEP, x, u, p)
        if got is None:
            return None
        lead, (val,) = got
        return torch.from_numpy(val.reshape(*lead, self.nx))


_DYNAMICS, _STEP, _ROW, _ROLLOUT = "dynamics", "step", "row:", "rollout:"


__all__ = [
    "CompileError",
    "NativeJacobians",
    "c_compiler",
    "cache_dir",
    "casadi_available",
    "compiled_function",
]
