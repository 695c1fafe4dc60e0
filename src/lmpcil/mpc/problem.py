"""Declaring an MPC problem: dynamics, least-squares costs, constraints and parameters.

A problem is plain data (frozen dataclasses) plus a few functions; the layer
:class:`~lmpcil.mpc.layer.LinearizedMPC` turns it into a differentiable QP-MPC, and
:class:`~lmpcil.mpc.nlp.NLPMPC` into an NLP, from the same declaration.

The problem, per batch element, over the horizon ``N`` (states ``x_0..x_N``, inputs
``u_0..u_{N-1}``)::

    min   sum_terms sum_{k in stages} || W^(1/2) (r_k - ref) ||^2   (+ slack penalties)
    s.t.  x_0 given,  x_{k+1} = F(x_k, u_k, p)
          lo <= sel(x_k, u_k) <= hi            (Box)
          lo <= Cx x_k + Cu u_k <= hi          (LinearRows)
          lo <= h(x_k, u_k, p) <= hi           (Nonlinear, linearized by the QP layer)

Stages
------
``stages`` is a Python slice (or an int, or a sequence of ints) over the stage indices of the
trajectory: ``0..N`` for declarations on states only, ``0..N-1`` for any declaration that
involves inputs. So ``slice(1, None)`` is ``k = 1..N`` (a state constraint after the given
state), ``slice(1, -1)`` is ``k = 1..N-1``, ``slice(-1, None)`` is the terminal stage ``N``
and ``slice(None)`` is every stage. Stage 0 of a state-only constraint is the given state
``x_0``, which no decision can change: it is refused.

Values (weights, references, bounds)
------------------------------------
A value is a number, the name of a declared parameter, or a function ``fn(p) -> value`` of the
dict of parameter values (plain arithmetic, so that it works on torch tensors and on CasADi
symbols alike). A tensor value has the batch as its leading dimension and broadcasts against
``(stages, rows)`` with numpy's rules: a scalar parameter gives one value for all, a parameter
of shape ``(rows,)`` one per component, ``(K, 1)`` one per stage and ``(K, rows)`` both.

A function wrapped by :func:`of_parameters` says that it reads the parameters alone (no other
state, nothing that changes between calls): the layer's warm closed-loop step then keeps its
value from one call to the next while the parameters' values are the same, where a plain
function is evaluated at every call (it may read a clock, a map or an object the user
changes). Every other path evaluates both alike.

Declared parameters
-------------------
Every name a value or the dynamics use is declared as a :class:`Parameter`, with its shape and
default and one of three kinds: ``"learnable"`` (given per call and differentiated),
``"runtime"`` (given per call, not differentiated: a measured quantity) or ``"fixed"`` (its
default, or the value a :class:`Parametrization` fixes). A :class:`Parametrization` chosen when
the layer is built may re-assign the kinds.

Example (a double integrator that tracks a learnable position)
---------------------------------------------------------------
>>> from lmpcil.mpc import Dynamics, LSQ, Box, Parameter, MPCProblem
>>> def ode(x, u, p, mx):
...     pos, vel = mx.unstack(x)
...     return mx.stack([vel, mx.unstack(u)[0]])
>>> problem = MPCProblem(
...     dynamics=Dynamics(states=("pos", "vel"), inputs=("acc",), ode=ode, dt=0.1),
...     horizon=10,
...     cost=(LSQ("track", states=("pos",), weight=1.0, reference="target", stages=slice(1, None)),
...           LSQ("effort", inputs=("acc",), weight=0.1)),
...     constraints=(Box("acc_limit", inputs=("acc",), lower=-1.0, upper=1.0),),
...     parameters=(Parameter("target", default=1.0, kind="learnable"),),
... )
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from .errors import InvalidInputError, UnknownOptionError
from .ops import TORCH_OPS
from .validate import DTYPE, all_finite, as_tensor, check_finite, check_real

Value = float | int | str | Callable[[Mapping[str, Any]], Any]
Stages = slice | int | Sequence[int]
KINDS = ("learnable", "runtime", "fixed")


class ParameterFunction:
    """A declared value ``fn(p)`` that reads the parameters alone (:func:`of_parameters`).

    Called like ``fn`` (on torch tensors and on CasADi symbols alike); its only difference
    from a plain function is the promise, which lets a warm closed-loop step keep its value
    while the parameters' values are the same."""

    __slots__ = ("fn",)
    fn: Callable[[Mapping[str, Any]], Any]

    def __init__(self, fn: Callable[[Mapping[str, Any]], Any]):
        if isinstance(fn, ParameterFunction):
            fn = fn.fn
        if not callable(fn):
            raise InvalidInputError(
                f"of_parameters needs a function fn(p) of the parameters' dict, got "
                f"{type(fn).__name__} {fn!r}"
            )
        self.fn = fn

    def __call__(self, p: Mapping[str, Any]) -> Any:
        return self.fn(p)

    def __repr__(self) -> str:
        return f"of_parameters({getattr(self.fn, '__qualname__', repr(self.fn))})"


def of_parameters(fn: Callable[[Mapping[str, Any]], Any]) -> ParameterFunction:
    """Declare a value as a function of the parameters alone: ``lower=of_parameters(lambda p:
    -p["half"])``.

    The function must give the same value for the same parameter values and read nothing
    else (no clock, no object changed between calls). A warm closed-loop step
    (:mod:`lmpcil.mpc.warm_step`) then keeps the value while the parameters' values are the
    same, as it does for numbers and parameter names; a plain function is evaluated at every
    call. Raises :class:`InvalidInputError` where ``fn`` is not callable."""
    return ParameterFunction(fn)


def is_parameter_function(value) -> bool:
    """Whether a declared value depends on the parameters alone: a number, an array, a
    parameter name, None, or an :func:`of_parameters` function (not a plain function)."""
    return isinstance(value, ParameterFunction) or not callable(value)


# ------------------------------------------------------------------------------ parameters
def real_array(value, what: str) -> np.ndarray:
    """``value`` as a float64 array; a complex or non-numeric value is refused naming ``what``
    (NumPy would drop an imaginary part with only a warning)."""
    check_real(value, what)
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{what} must be real numbers, got {value!r} ({exc})") from exc


@dataclass(frozen=True)
class Parameter:
    """A named problem parameter.

    Attributes
    ----------
    name : str
        The name values and models refer to.
    default : float or array-like
        Its value when fixed (also its shape when ``shape`` is not given).
    shape : tuple of int, optional
        Shape per batch element; ``()`` for a scalar. Inferred from ``default`` if None.
    kind : {"learnable", "runtime", "fixed"}
        Default role (a :class:`Parametrization` can change it).
    doc : str
        One line for error messages and docs (unit, meaning).
    """

    name: str
    default: Any = 0.0
    shape: tuple[int, ...] | None = None
    kind: Literal["learnable", "runtime", "fixed"] = "fixed"
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise InvalidInputError(f"parameter name {self.name!r} must be an identifier")
        if self.kind not in KINDS:
            raise UnknownOptionError(
                f"parameter {self.name!r}: unknown kind {self.kind!r}; expected one of {KINDS}"
            )
        default = real_array(self.default, f"parameter {self.name!r}: default")
        shape = tuple(default.shape) if self.shape is None else tuple(self.shape)
        try:
            np.broadcast_to(default, shape)
        except ValueError as exc:
            raise InvalidInputError(
                f"parameter {self.name!r}: default of shape {default.shape} does not fit the "
                f"declared shape {shape}"
            ) from exc
        if not np.isfinite(default).all():
            raise InvalidInputError(f"parameter {self.name!r}: default must be finite")
        object.__setattr__(self, "shape", shape)

    @property
    def dims(self) -> tuple[int, ...]:
        """The shape per batch element (``shape`` after the declaration is checked)."""
        assert self.shape is not None  # set by __post_init__
        return self.shape

    @property
    def size(self) -> int:
        """Number of scalars per batch element."""
        return int(math.prod(self.dims))


@dataclass(frozen=True)
class Parametrization:
    """Which parameters are learnable, which are runtime, and the values of the fixed ones.

    ``None`` keeps the problem's declared kinds. A parameter named in ``fixed`` is fixed at
    that value; one named in ``learnable`` (``runtime``) becomes learnable (runtime). Checked
    against the problem when a layer is built (:meth:`bind`).

    Attributes
    ----------
    learnable : tuple of str or None
        Names given per call in ``theta``, in this order when ``theta`` is one tensor.
    runtime : tuple of str or None
        Names given per call in ``runtime`` (not differentiated).
    fixed : mapping
        Values of fixed parameters (others keep their defaults).
    """

    learnable: tuple[str, ...] | None = None
    runtime: tuple[str, ...] | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for attr in ("learnable", "runtime"):
            names = getattr(self, attr)
            if names is None:
                continue
            if isinstance(names, str):
                raise InvalidInputError(
                    f"{attr} must be a tuple of names, got the string "
                    f"{names!r} (write ({names!r},))"
                )
            names = tuple(names)
            object.__setattr__(self, attr, names)
            if len(set(names)) != len(names):
                raise InvalidInputError(f"{attr} has duplicates: {names}")
        learn, run = set(self.learnable or ()), set(self.runtime or ())
        for a, b, what in (
            (learn, set(self.fixed), "learnable and fixed"),
            (run, set(self.fixed), "runtime and fixed"),
            (learn, run, "learnable and runtime"),
        ):
            if a & b:
                raise InvalidInputError(f"parameters {sorted(a & b)} are both {what}")

    def bind(self, parameters: Sequence[Parameter]) -> BoundParameters:
        """Check the names against the declared ``parameters`` and fix every role."""
        declared = {p.name: p for p in parameters}
        for name in (*(self.learnable or ()), *(self.runtime or ()), *self.fixed):
            if name not in declared:
                raise UnknownOptionError(
                    f"unknown MPC parameter {name!r}; expected one of {', '.join(declared)}"
                )
        named = set(self.learnable or ()) | set(self.runtime or ()) | set(self.fixed)
        if self.learnable is not None:
            learnable = self.learnable
        else:
            learnable = tuple(
                p.name for p in parameters if p.kind == "learnable" and p.name not in named
            )
        if self.runtime is not None:
            runtime = self.runtime
        else:
            runtime = tuple(
                p.name for p in parameters if p.kind == "runtime" and p.name not in named
            )
        fixed = {}
        for p in parameters:
            if p.name in learnable or p.name in runtime:
                continue
            value = self.fixed.get(p.name, p.default)
            arr = real_array(value, f"fixed value of {p.name!r}")
            try:
                arr = np.array(np.broadcast_to(arr, p.dims))
            except ValueError as exc:
                raise InvalidInputError(
                    f"fixed value of {p.name!r} has shape {arr.shape}, expected {p.shape}"
                ) from exc
            if not np.isfinite(arr).all():
                raise InvalidInputError(f"fixed value of {p.name!r} must be finite")
            fixed[p.name] = arr
        return BoundParameters(declared, tuple(learnable), tuple(runtime), fixed)


class BoundParameters:
    """A :class:`Parametrization` checked against a problem: resolves per-call values.

    Attributes ``learnable``, ``runtime`` (tuples of names) and ``fixed`` (name -> array).
    """

    def __init__(
        self,
        declared: Mapping[str, Parameter],
        learnable: tuple[str, ...],
        runtime: tuple[str, ...],
        fixed: Mapping[str, np.ndarray],
    ):
        self.declared = dict(declared)
        self.learnable = learnable
        self.runtime = runtime
        self.fixed = dict(fixed)
        self._fixed_t: dict[tuple, torch.Tensor] = {}

    def _layout(self, names: tuple[str, ...]) -> tuple[int, list[int], bool]:
        """``(width, sizes, all scalars)`` of ``names`` given as one ``(B, P)`` tensor."""
        layouts = self.__dict__.setdefault("_layouts", {})
        got = layouts.get(names)
        if got is None:
            sizes = [self.declared[n].size for n in names]
            scalars = all(tuple(self.declared[n].dims) == () for n in names)
            got = layouts[names] = (sum(sizes), sizes, scalars)
        return got

    @property
    def theta_size(self) -> int:
        """Width of ``theta`` given as one ``(B, P)`` tensor."""
        return sum(self.declared[n].size for n in self.learnable)

    def _named(
        self, values, names: tuple[str, ...], batch: int, what: str, device=None
    ) -> dict[str, torch.Tensor]:
        if values is None:
            values = {}
        checked = False  # every value already known finite (one check of a (B, P) theta)
        if isinstance(values, Mapping):
            unknown = set(values) - set(names)
            if unknown:
                kind = "learnable" if what == "theta" else "runtime"
                raise UnknownOptionError(
                    f"{what} has names {sorted(unknown)} that are not {kind} here "
                    f"({kind}: {', '.join(names) or 'none'})"
                )
            missing = [n for n in names if n not in values]
            if missing:
                raise InvalidInputError(
                    f"{what} is missing {'learnable' if what == 'theta' else 'runtime'} "
                    f"parameters {missing}"
                )
            items = {n: as_tensor(values[n], f"{what}[{n!r}]") for n in names}
            if device is not None:
                items = {n: v.to(device) for n, v in items.items()}
        else:
            t = as_tensor(values, what)
            if device is not None:
                t = t.to(device)
            width, sizes, scalars = self._layout(names)
            if t.ndim != 2 or t.shape[1] != width or t.shape[0] != batch:
                raise InvalidInputError(
                    f"{what} must have shape (batch={batch}, {width}) in the order "
                    f"{names}, got {tuple(t.shape)}"
                )
            checked = all_finite(t)  # else each name's check below names the entry
            if checked and scalars:  # every name a scalar: one view per column, no checks
                return dict(zip(names, t.unbind(1), strict=True))
            if checked:  # the views of t, each shaped (batch, *dims)
                out = {}
                for n, part in zip(names, torch.split(t, sizes, dim=1), strict=True):
                    dims = self.declared[n].dims
                    out[n] = part if tuple(dims) == (part.shape[1],) else part.reshape(batch, *dims)
                return out
            items, start = {}, 0
            for n in names:
                size = self.declared[n].size
                items[n] = t[:, start : start + size].reshape(batch, *self.declared[n].dims)
                start += size
        out = {}
        for name, value in items.items():
            shape = self.declared[name].dims
            if tuple(value.shape) == tuple(shape):
                value = value.expand(batch, *shape)
            if tuple(value.shape) != (batch, *shape):
                want = ", ".join(map(str, (batch, *shape)))
                alone = "a scalar or " if shape == () else f"shape {shape} or "
                raise InvalidInputError(
                    f"{what}[{name!r}] must be {alone}have shape ({want},), "
                    f"got {tuple(value.shape)}"
                )
            out[name] = value if checked else check_finite(value, f"{what}[{name!r}]")
        return out

    def resolve(
        self, theta=None, batch: int = 1, runtime=None, device=None
    ) -> dict[str, torch.Tensor]:
        """Every parameter as a ``(batch, *shape)`` tensor.

        ``theta``: dict name -> tensor, or one ``(batch, P)`` tensor (learnable names in order,
        each flattened); ``runtime``: the same for runtime names (detached).
        """
        values = self._named(theta, self.learnable, batch, "theta", device)
        run = self._named(runtime, self.runtime, batch, "runtime", device)
        values.update({k: v.detach() for k, v in run.items()})
        for name, arr in self.fixed.items():
            key = (name, batch, device)
            t = self._fixed_t.get(key)
            if t is None:
                t = torch.as_tensor(arr, dtype=DTYPE, device=device).expand(batch, *arr.shape)
                self._fixed_t[key] = t
            values[name] = t
        return values


# ------------------------------------------------------------------------------ dynamics
def rk4(ode: Callable, x, u, p, mx, dt: float, substeps: int = 1):
    """``substeps`` classical RK4 steps of ``dt / substeps`` with ``u`` held."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = ode(x, u, p, mx)
        k2 = ode(x + 0.5 * h * k1, u, p, mx)
        k3 = ode(x + 0.5 * h * k2, u, p, mx)
        k4 = ode(x + h * k3, u, p, mx)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


@dataclass(frozen=True)
class Dynamics:
    """The discrete model ``x_{k+1} = F(x_k, u_k, p)``.

    Give ``ode`` (continuous ``f(x, u, p, mx)`` written against the math namespace
    :mod:`lmpcil.mpc.ops`, integrated by RK4 over ``dt``; usable by the QP and the NLP
    layer) or ``step`` (a discrete torch function ``F(x, u, p)``; QP layer only). Given both,
    ``step`` is the torch evaluation of the RK4 step of ``ode`` (a faster implementation of
    the same function, e.g. with shared subexpressions) and ``ode`` serves the NLP layer.

    Shapes: ``x`` ``(..., nx)``, ``u`` ``(..., nu)``, each ``p[name]`` ``(..., *shape)`` with the
    same leading dimensions (the layer broadcasts the parameters over batch and horizon).

    Attributes
    ----------
    states, inputs : tuple of str
        Names (their number gives ``nx`` and ``nu``).
    ode, step : callable, optional
        The model (at least one of them).
    dt : float
        Sample time of the RK4 discretization of ``ode`` [s].
    substeps : int
        RK4 steps per sample (``ode`` only).
    jacobians : callable, optional
        Analytic ``(x, u, p) -> (x_next, A, B)`` with ``A`` ``(..., nx, nx)`` and ``B``
        ``(..., nx, nu)``; without it the layer uses :func:`torch.func.jacfwd` vmapped over
        batch and horizon (one call, no Python loop).
    sample : (state, input), optional
        A point where the model is defined, at which the layer evaluates every user function
        once when it is built (:func:`lmpcil.mpc.checks.check_declaration`); default: the
        zero state and input.
    rollout : callable, optional
        A faster ``(x0 (B, nx), inputs (B, T, nu), p) -> states (B, T+1, nx)`` equal to
        repeated ``step`` (e.g. one compiled call); the layer uses it for its cold-start
        rollouts, where no gradient is needed (``p`` values ``(B, *shape)``).
    """

    states: tuple[str, ...]
    inputs: tuple[str, ...]
    ode: Callable | None = None
    step: Callable | None = None
    dt: float = 0.1
    substeps: int = 1
    jacobians: Callable | None = None
    sample: tuple[Any, Any] | None = None
    rollout: Callable | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", tuple(self.states))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        if self.ode is None and self.step is None:
            raise InvalidInputError(
                "Dynamics needs ode= (continuous, integrated by RK4) or step= (discrete), or both"
            )
        if not self.states or not self.inputs:
            raise InvalidInputError("Dynamics needs at least one state and one input name")
        for names, what in ((self.states, "state"), (self.inputs, "input")):
            if len(set(names)) != len(names):
                raise InvalidInputError(f"duplicate {what} names: {names}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise InvalidInputError(f"Dynamics.dt must be finite and > 0, got {self.dt}")
        if self.substeps < 1:
            raise InvalidInputError(f"Dynamics.substeps must be >= 1, got {self.substeps}")
        if self.sample is not None:
            x, u = (real_array(v, "Dynamics.sample").reshape(-1) for v in self.sample)
            if x.size != self.nx or u.size != self.nu or not np.isfinite([*x, *u]).all():
                raise InvalidInputError(
                    f"Dynamics.sample must be a finite (state, input) pair of sizes "
                    f"({self.nx}, {self.nu}), got sizes ({x.size}, {u.size})"
                )

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    def __call__(self, x: torch.Tensor, u: torch.Tensor, p: Mapping[str, torch.Tensor]):
        """``F(x, u, p)`` in torch."""
        if self.step is not None:
            return self.step(x, u, p)
        assert self.ode is not None  # a Dynamics has a step or an ode (checked when declared)
        return rk4(self.ode, x, u, p, TORCH_OPS, self.dt, self.substeps)

    def symbolic_step(self, x, u, p, mx):
        """``F`` on CasADi symbols (needs ``ode``)."""
        if self.ode is None:
            raise InvalidInputError(
                "this problem's dynamics are a torch step function; the NLP layer needs them "
                "as Dynamics(ode=f(x, u, p, mx)) written against lmpcil.mpc.ops"
            )
        return rk4(self.ode, x, u, p, mx, self.dt, self.substeps)


# ------------------------------------------------------------------------------ cost
@dataclass(frozen=True)
class LSQ:
    """A weighted least-squares cost term ``sum_k sum_i w_ki (r_ki - ref_ki)^2``.

    The residual ``r_k`` is the selected states and inputs at stage ``k`` (one row per name),
    or, with ``rate=True`` (inputs only), the input change ``u_k - u_{k-1}``; at ``k = 0`` the
    previous input is the parameter named by ``previous`` (shape ``(len(inputs),)``), or, with
    ``previous=None``, stage 0 is left out (so a per-stage value then has ``K`` = the number of
    selected stages other than 0).

    Attributes
    ----------
    name : str
    states, inputs : tuple of str
        The selected components.
    weight, reference : value
        See the module docstring (broadcast against ``(stages, rows)``).
    stages : slice, int or sequence
        See the module docstring.
    rate : bool
        Penalize input changes instead of inputs.
    previous : str, optional
        Parameter holding ``u_{-1}`` for ``rate=True``.
    """

    name: str
    states: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    weight: Value = 1.0
    reference: Value = 0.0
    stages: Stages = field(default_factory=lambda: slice(None))
    rate: bool = False
    previous: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", _names_tuple(self.states, "states", self.name))
        object.__setattr__(self, "inputs", _names_tuple(self.inputs, "inputs", self.name))
        if not self.states and not self.inputs:
            raise InvalidInputError(f"cost term {self.name!r} selects no state and no input")
        if self.rate and self.states:
            raise InvalidInputError(f"cost term {self.name!r}: rate=True applies to inputs only")
        if self.previous is not None and not self.rate:
            raise InvalidInputError(f"cost term {self.name!r}: previous= needs rate=True")


# ------------------------------------------------------------------------------ constraints
@dataclass(frozen=True)
class Soft:
    """Soft constraint rows: slack ``e >= 0`` per row, cost ``l1 sum e + l2/2 sum e^2``.

    With ``l1`` above the largest dual of the hard problem the L1 penalty is exact: the slack
    is zero whenever the hard constraints can be met.
    """

    l1: float = 1e3
    l2: float = 10.0

    def __post_init__(self) -> None:
        if not (self.l1 >= 0 and self.l2 > 0):
            raise InvalidInputError(f"Soft needs l1 >= 0 and l2 > 0, got {self.l1}, {self.l2}")


@dataclass(frozen=True)
class Box:
    """Bounds ``lower <= (selected states and inputs at stage k) <= upper``.

    ``lower``/``upper`` are values (see the module docstring; None or inf for none). ``soft``:
    False (hard), True (default :class:`Soft` penalty) or a :class:`Soft`.
    """

    name: str
    states: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    lower: Value | None = None
    upper: Value | None = None
    stages: Stages = field(default_factory=lambda: slice(None))
    soft: bool | Soft = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", _names_tuple(self.states, "states", self.name))
        object.__setattr__(self, "inputs", _names_tuple(self.inputs, "inputs", self.name))
        if not self.states and not self.inputs:
            raise InvalidInputError(f"constraint {self.name!r} selects no state and no input")
        _check_bounds(self)

    @property
    def rows(self) -> int:
        """Rows per stage."""
        return len(self.states) + len(self.inputs)


@dataclass(frozen=True)
class LinearRows:
    """General linear rows ``lower <= Cx x_k + Cu u_k <= upper`` (``Cx`` (r, nx), ``Cu`` (r, nu);
    either may be None for zero)."""

    name: str
    Cx: Any = None
    Cu: Any = None
    lower: Value | None = None
    upper: Value | None = None
    stages: Stages = field(default_factory=lambda: slice(None))
    soft: bool | Soft = False

    def __post_init__(self) -> None:
        if self.Cx is None and self.Cu is None:
            raise InvalidInputError(f"constraint {self.name!r} needs Cx, Cu or both")
        for attr in ("Cx", "Cu"):
            m = getattr(self, attr)
            if m is not None:
                arr = np.atleast_2d(real_array(m, f"constraint {self.name!r}: {attr}"))
                if arr.ndim != 2 or not np.isfinite(arr).all():
                    raise InvalidInputError(
                        f"constraint {self.name!r}: {attr} must be a finite 2-D matrix"
                    )
                object.__setattr__(self, attr, arr)
        if self.Cx is not None and self.Cu is not None and self.Cx.shape[0] != self.Cu.shape[0]:
            raise InvalidInputError(
                f"constraint {self.name!r}: Cx has {self.Cx.shape[0]} rows "
                f"and Cu {self.Cu.shape[0]}"
            )
        _check_bounds(self)

    @property
    def rows(self) -> int:
        """Rows per stage."""
        return int((self.Cx if self.Cx is not None else self.Cu).shape[0])


@dataclass(frozen=True)
class Nonlinear:
    """Nonlinear path rows ``lower <= h(x_k, u_k, p) <= upper``, ``h`` returning ``(..., rows)``.

    ``h(x, u, p, mx)`` is written against the math namespace :mod:`lmpcil.mpc.ops` (so the NLP
    layer can use it too). The QP layer linearizes it along the same trajectory as the
    dynamics: ``h(xbar, ubar) + Hx (x - xbar) + Hu (u - ubar)``, with ``jacobians`` (analytic
    ``(x, u, p) -> (h, Hx, Hu)``) or :func:`torch.func.jacfwd`.

    With ``uses_inputs=False`` (``h`` of the state only) its stages run over ``0..N`` like any
    state-only declaration (so ``slice(1, None)`` reaches the terminal state), and ``h`` is
    called with ``u`` the nearest linearization input, which it must ignore.
    """

    name: str
    h: Callable
    rows: int
    lower: Value | None = None
    upper: Value | None = None
    stages: Stages = field(default_factory=lambda: slice(None))
    soft: bool | Soft = False
    jacobians: Callable | None = None
    uses_inputs: bool = True

    def __post_init__(self) -> None:
        if self.rows < 1:
            raise InvalidInputError(f"constraint {self.name!r}: rows must be >= 1")
        _check_bounds(self)


Constraint = Box | LinearRows | Nonlinear


def _names_tuple(names, attr: str, owner: str) -> tuple[str, ...]:
    if isinstance(names, str):
        raise InvalidInputError(
            f"{owner!r}: {attr} must be a tuple of names, got the string "
            f"{names!r} (write ({names!r},))"
        )
    return tuple(names)


def _check_bounds(c) -> None:
    if c.lower is None and c.upper is None:
        raise InvalidInputError(f"constraint {c.name!r} has neither a lower nor an upper bound")
    if isinstance(c.soft, bool):
        object.__setattr__(c, "soft", Soft() if c.soft else None)
    elif not isinstance(c.soft, Soft):
        raise InvalidInputError(f"constraint {c.name!r}: soft must be a bool or a Soft")


def involves_inputs(item) -> bool:
    """Whether a cost term or constraint has an input part (its stages run over 0..N-1)."""
    if isinstance(item, (LSQ, Box)):
        return bool(item.inputs)
    if isinstance(item, LinearRows):
        return item.Cu is not None
    return bool(item.uses_inputs)  # Nonlinear


def stage_indices(stages: Stages, count: int, owner: str) -> list[int]:
    """The stage indices ``list(range(count))[stages]`` (a slice, an int or a sequence)."""
    every = list(range(count))
    if isinstance(stages, slice):
        for end in (stages.start, stages.stop):
            if end is not None and not -count <= end <= count:
                raise InvalidInputError(
                    f"{owner!r}: stages {stages!r} reach stage {end}, outside 0..{count - 1} "
                    "(a slice is not clipped: use None for 'to the end', e.g. slice(1, None))"
                )
        ks = every[stages]
    elif isinstance(stages, (int, np.integer)):
        k = int(stages)
        if not -count <= k < count:
            raise InvalidInputError(f"{owner!r}: stage {k} is outside 0..{count - 1}")
        ks = [every[k]]
    else:
        ks = []
        for k in stages:
            if not -count <= int(k) < count:
                raise InvalidInputError(f"{owner!r}: stage {k} is outside 0..{count - 1}")
            ks.append(every[int(k)])
    if not ks:
        raise InvalidInputError(
            f"{owner!r}: its stages {stages!r} select no stage of 0..{count - 1}"
        )
    if len(set(ks)) != len(ks):
        raise InvalidInputError(f"{owner!r}: its stages {stages!r} repeat a stage")
    return ks


# ------------------------------------------------------------------------------ the problem
def check_horizon(horizon, minimum: int = 1) -> int:
    """``horizon`` as an int, checked: an integer >= ``minimum`` (a bool, or a float such as
    2.5 or 2.0, is refused with a message naming it: a horizon counts steps of ``dt``)."""
    if isinstance(horizon, bool) or not isinstance(horizon, numbers.Integral):
        raise InvalidInputError(
            f"horizon must be an integer >= {minimum} (steps of dt), got {horizon!r} "
            f"({type(horizon).__name__})"
        )
    if horizon < minimum:
        raise InvalidInputError(
            f"horizon must be an integer >= {minimum} (steps of dt), got {horizon!r}"
        )
    return int(horizon)


@dataclass(frozen=True)
class MPCProblem:
    """A complete MPC problem: model, horizon, cost terms, constraints and parameters.

    Attributes
    ----------
    dynamics : Dynamics
    horizon : int
        ``N``, an integer >= 1 (:func:`check_horizon`: a bool or a float such as 2.5 or 2.0 is
        refused, not rounded).
    cost : tuple of LSQ
    constraints : tuple of Box, LinearRows, Nonlinear
        Their rows in this order (names appear in error messages as ``name[k=..]``).
    parameters : tuple of Parameter
    name : str
    initial_guess : array-like, callable or None
        The inputs of the first linearization of every call made without a warm start
        (the layer rolls the model out along them from ``x0``; the NLP layer starts its
        solver there). None (default): zero input. A nominal input, shape ``(nu,)`` (held
        over the horizon) or ``(N, nu)`` (one per stage), finite. Or a function
        ``fn(x0, p) -> inputs`` of the batch of states ``x0`` ``(B, nx)`` and the dict of
        parameter values ``p`` (each ``(B, *shape)``), returning a tensor ``(B, N, nu)`` (or
        ``(N, nu)`` / ``(nu,)`` for all); its answer is checked (shape, finite) at every call.
        It is evaluated without gradients, except with ``grad="map"`` (the whole map the call
        computes, the first point's dependence on ``x0`` and the parameters included). For a
        system that falls or drifts under zero input (an inverted pendulum), the zero-input
        rollout is a poor first point: give the inputs of a stabilizing law.
    """

    dynamics: Dynamics
    horizon: int = 20
    cost: tuple[LSQ, ...] = ()
    constraints: tuple[Constraint, ...] = ()
    parameters: tuple[Parameter, ...] = ()
    name: str = "mpc"
    initial_guess: Any = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cost", tuple(self.cost))
        object.__setattr__(self, "constraints", tuple(self.constraints))
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "horizon", check_horizon(self.horizon))
        if not self.cost:
            raise InvalidInputError("the problem needs at least one cost term")
        names = [p.name for p in self.parameters]
        if len(set(names)) != len(names):
            raise InvalidInputError(f"duplicate parameter names: {names}")
        for what, items in (("cost terms", self.cost), ("constraints", self.constraints)):
            labels = [t.name for t in items]
            if len(set(labels)) != len(labels):
                raise InvalidInputError(f"{what} need distinct names: {labels}")
        dyn, n = self.dynamics, int(self.horizon)
        for item in (*self.cost, *self.constraints):
            for attr, known in (("states", dyn.states), ("inputs", dyn.inputs)):
                for nm in getattr(item, attr, ()):
                    if nm not in known:
                        raise InvalidInputError(
                            f"{item.name!r}: unknown {attr[:-1]} {nm!r}; the model has "
                            f"{', '.join(known)}"
                        )
            for attr in ("weight", "reference", "lower", "upper", "previous"):
                v = getattr(item, attr, None)
                if isinstance(v, str) and v not in names:
                    raise InvalidInputError(
                        f"{item.name!r}: {attr} refers to undeclared parameter {v!r}; "
                        f"declared: {', '.join(names) or 'none'}"
                    )
            count = n if involves_inputs(item) else n + 1
            ks = stage_indices(item.stages, count, item.name)
            if isinstance(item, LSQ) and item.rate:
                if item.previous is None and ks == [0]:
                    raise InvalidInputError(
                        f"cost term {item.name!r}: a rate term at stage 0 alone needs "
                        "previous= (the parameter holding u_-1); without it stage 0 is left out"
                    )
                if item.previous is not None and item.previous in names:
                    size = self.parameters[names.index(item.previous)].size
                    if size != len(item.inputs):
                        raise InvalidInputError(
                            f"cost term {item.name!r}: previous={item.previous!r} has {size} "
                            f"entries, one per selected input ({len(item.inputs)}) is needed"
                        )
            if not involves_inputs(item) and 0 in ks and not isinstance(item, LSQ):
                raise InvalidInputError(
                    f"constraint {item.name!r} involves states only and includes stage 0, the "
                    "given state x0, which no decision can change: start its stages at 1"
                )
            if isinstance(item, LinearRows):
                if item.Cx is not None and item.Cx.shape[1] != dyn.nx:
                    raise InvalidInputError(f"{item.name!r}: Cx needs {dyn.nx} columns")
                if item.Cu is not None and item.Cu.shape[1] != dyn.nu:
                    raise InvalidInputError(f"{item.name!r}: Cu needs {dyn.nu} columns")
        object.__setattr__(self, "horizon", int(self.horizon))
        object.__setattr__(self, "initial_guess", self._checked_guess(self.initial_guess))

    def _checked_guess(self, guess):
        """``initial_guess`` checked: None, a callable, or a finite ``(N, nu)`` array."""
        if guess is None or callable(guess):
            return guess
        n, nu = check_horizon(self.horizon), self.dynamics.nu
        want = f"None, a function fn(x0, p), or finite inputs of shape ({nu},) or ({n}, {nu})"
        if isinstance(guess, (str, bytes, bool)) or np.asarray(guess).dtype == bool:
            raise InvalidInputError(f"initial_guess must be {want}, got {guess!r:.80}")
        arr = real_array(guess, "initial_guess")
        if arr.ndim == 0 and nu == 1:
            arr = arr.reshape(1)
        if arr.shape not in ((nu,), (n, nu)):
            raise InvalidInputError(
                f"initial_guess must be {want} (inputs {', '.join(self.dynamics.inputs)}), "
                f"got shape {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise InvalidInputError(f"initial_guess must be finite, got {arr.tolist()!r:.120}")
        return torch.as_tensor(np.array(arr), dtype=DTYPE)  # (nu,) held, or (N, nu)

    def initial_inputs(self, x0: torch.Tensor, p: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The first linearization's inputs ``(B, N, nu)`` for states ``x0`` ``(B, nx)``
        (:attr:`initial_guess`; zeros without one).

        Raises
        ------
        InvalidInputError
            The function's answer is not a real tensor of shape ``(B, N, nu)``, ``(N, nu)``
            or ``(nu,)``, or holds a NaN or an infinity.
        """
        batch, n, nu = x0.shape[0], self.horizon, self.nu
        guess = self.initial_guess
        if guess is None:
            return torch.zeros(batch, n, nu, dtype=DTYPE, device=x0.device)
        if not callable(guess):  # a copy: the plan's linearization point is the caller's
            return guess.to(x0.device).expand(batch, n, nu).clone()
        got = guess(x0, p)
        want = f"({batch}, {n}, {nu}), ({n}, {nu}) or ({nu},)"
        if not isinstance(got, torch.Tensor) or got.dtype.is_complex or got.dtype == torch.bool:
            raise InvalidInputError(
                f"problem {self.name!r}: initial_guess(x0, p) must return a real tensor of "
                f"shape {want} (the inputs), got {type(got).__name__}"
            )
        got = got.to(dtype=DTYPE, device=x0.device)
        if got.ndim == 0 and nu == 1:
            got = got.reshape(1)
        if got.shape == (nu,) or got.shape == (n, nu):
            got = got.expand(batch, n, nu).clone()
        if tuple(got.shape) != (batch, n, nu):
            raise InvalidInputError(
                f"problem {self.name!r}: initial_guess(x0, p) must return shape {want} (batch, "
                f"horizon, inputs), got {tuple(got.shape)}"
            )
        if not bool(torch.isfinite(got).all()):
            bad = int((~torch.isfinite(got)).any(-1).any(-1).nonzero()[0, 0])
            raise InvalidInputError(
                f"problem {self.name!r}: initial_guess(x0, p) returned a NaN or an infinity "
                f"(batch element {bad}); it must give finite inputs"
            )
        return got

    @property
    def nx(self) -> int:
        """Number of states."""
        return self.dynamics.nx

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return self.dynamics.nu

    def parameter(self, name: str) -> Parameter:
        """The declared parameter ``name``."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise UnknownOptionError(f"unknown parameter {name!r}")


def evaluate_value(value, p: Mapping[str, Any]):
    """A declared value (number, parameter name or function of ``p``) at the parameters ``p``."""
    if value is None:
        return None
    if isinstance(value, str):
        return p[value]
    if callable(value):
        return value(p)
    return value


__all__ = [
    "LSQ",
    "Box",
    "BoundParameters",
    "Constraint",
    "Dynamics",
    "LinearRows",
    "MPCProblem",
    "Nonlinear",
    "Parameter",
    "ParameterFunction",
    "Parametrization",
    "Soft",
    "check_horizon",
    "evaluate_value",
    "involves_inputs",
    "is_parameter_function",
    "of_parameters",
    "rk4",
    "stage_indices",
]
