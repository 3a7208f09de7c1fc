"""Numeric access to a model's Functions, interpreted (CasADi) or compiled (C via cffi).

Both backends expose the same :class:`NumericFunction` interface::

    fn = loaded["rows"]
    out = fn(x=x, alpha=0.3, c_task=0.0, f_int=0.0, tau_h_max=1.0)   # dict of numpy arrays
    out["A"].shape == (m, nu)

Column vectors come back with shape (k,), matrices (rows, cols). Missing inputs
are an error naming them. For the fast loop, the compiled backend offers
:meth:`CompiledFunction.bind`: preallocated flat buffers with numpy views of
each input and output, and a zero-argument call that evaluates in place
(no allocation, no argument conversion)::

    call = fn.bind()
    call.inputs["x"][:] = x
    call()                      # writes call.outputs["A"], ...
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import casadi as cs
import numpy as np

from cogsym.codegen.functions import Layout
from cogsym.compile.builds import BuildInfo, default_build_dir, ensure_build, load_module
from cogsym.compile.toolchain import Toolchain
from cogsym.declare.spec import ModelSpec
from cogsym.declare.params import BOUND_FIELDS, SETTINGS_SECTIONS, Params, Settings
from cogsym.errors import BuildError, ModelError, ParameterError
from cogsym.progress import ticking
from cogsym.symbolic.model import Model, build_model


def _shape(shp: tuple[int, int]) -> tuple[int, ...]:
    return (shp[0],) if shp[1] == 1 else shp


class NumericFunction(Protocol):
    name: str
    layout: Layout

    def __call__(self, **inputs: Any) -> dict[str, np.ndarray]: ...


def _check_inputs(layout: Layout, inputs: dict[str, Any]) -> None:
    names = [n for n, _, _ in layout.inputs]
    missing = [n for n in names if n not in inputs]
    extra = [k for k in inputs if k not in names]
    if missing or extra:
        raise ModelError(
            f"{layout.name}: inputs are {', '.join(names)}"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )


def _as_column_major(layout_shape, value, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    rows, cols = layout_shape
    if arr.size != rows * cols:
        raise ModelError(f"{where}: expected {rows * cols} values (shape {_shape(layout_shape)}), got shape {arr.shape}")
    if arr.ndim == 2 and cols > 1:
        return arr.reshape(rows, cols).ravel(order="F")
    return arr.ravel()


class CasadiFunction:
    """A model Function evaluated by CasADi's interpreter (works without a compiler)."""

    def __init__(self, f: cs.Function):
        self.f = f
        self.name = f.name()
        self.layout = Layout.of(f)

    def __call__(self, **inputs: Any) -> dict[str, np.ndarray]:
        _check_inputs(self.layout, inputs)
        args = {n: _as_column_major(s, inputs[n], f"{self.name}.{n}").reshape(s, order="F") for n, s, _ in self.layout.inputs}
        out = self.f(**args)
        return {n: np.asarray(cs.DM(out[n])).reshape(_shape(s)) for n, s, _ in self.layout.outputs}

    def bind(self) -> "CasadiBoundCall":
        """The same buffer interface as :meth:`CompiledFunction.bind` (evaluated by CasADi)."""
        return CasadiBoundCall.of(self)


@dataclass
class _Buffers:
    """Flat input/output buffers of one Function, with a numpy view per named input and output."""

    fn: Any
    inp: np.ndarray
    out: np.ndarray
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        """Hook for subclasses (set up once, after the buffers exist)."""

    @classmethod
    def of(cls, fn):
        inp = np.zeros(max(fn.layout.n_in, 1))
        out = np.zeros(max(fn.layout.n_out, 1))
        return cls(fn, inp, out, _views(inp, fn.layout.inputs), _views(out, fn.layout.outputs))


class CasadiBoundCall(_Buffers):
    """Buffers of one interpreted Function; calling it evaluates with CasADi and fills ``outputs``."""

    def __call__(self) -> None:
        lay = self.fn.layout
        args = [self.inp[off : off + s[0] * s[1]].reshape(s, order="F") for _, s, off in lay.inputs]
        res = self.fn.f(*args)
        res = res if isinstance(res, (list, tuple)) else [res]
        for (_, s, off), r in zip(lay.outputs, res):
            self.out[off : off + s[0] * s[1]] = np.asarray(r).ravel(order="F")


class BoundCall(_Buffers):
    """Preallocated buffers of one compiled Function; calling it evaluates in place."""

    def __post_init__(self) -> None:
        ffi = self.fn.ffi
        self._pin = ffi.cast("double *", ffi.from_buffer(self.inp))
        self._pout = ffi.cast("double *", ffi.from_buffer(self.out))
        self._c = self.fn.c

    def __call__(self) -> None:
        if self._c(self._pin, self._pout) != 0:
            raise BuildError(f"{self.fn.name}: generated function returned an error")


def _views(buf: np.ndarray, rows) -> dict[str, np.ndarray]:
    views = {}
    for n, s, off in rows:
        v = buf[off : off + s[0] * s[1]]
        views[n] = v if s[1] == 1 else v.reshape(s, order="F")
    return views


class CompiledFunction:
    """A model Function evaluated by its generated C through cffi."""

    def __init__(self, module, layout: Layout):
        self.ffi = module.ffi
        self.c = getattr(module.lib, f"{layout.name}_flat")
        self.name = layout.name
        self.layout = layout

    def bind(self) -> BoundCall:
        return BoundCall.of(self)

    def __call__(self, **inputs: Any) -> dict[str, np.ndarray]:
        _check_inputs(self.layout, inputs)
        call = self.bind()
        for n, s, off in self.layout.inputs:
            call.inp[off : off + s[0] * s[1]] = _as_column_major(s, inputs[n], f"{self.name}.{n}")
        call()
        return {n: (v.copy() if v.ndim == 1 else v.copy(order="C")) for n, v in call.outputs.items()}


#: threads a :class:`Batched` evaluation splits its columns over (each column is evaluated alone,
#: so the result does not depend on it)
MAP_THREADS = max(1, min(os.cpu_count() or 1, 8))


class Batched:
    """A Function of dense inputs mapped over ``count`` columns (its outputs made dense), evaluated on numpy buffers
    (``casadi.Function.buffer``): each call copies its arguments in and returns numpy arrays, with no DM
    in between (converting a DM of many columns to numpy goes through Python lists, and costs more than
    the evaluation). An argument of one column's size, or a number, is the same for every column, as
    ``Function.map`` takes it. One output is returned as an array (rows, count * columns), several as a
    tuple of them, as a call of the Function returns DMs."""

    def __init__(self, f: cs.Function, count: int):
        if not all(f.sparsity_in(i).is_dense() for i in range(f.n_in())):
            raise ModelError(f"Function {f.name()!r}: Batched takes dense inputs only")
        if not all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):  # a Jacobian's structural zeros
            ins = f.mx_in()
            f = cs.Function(f.name(), ins, [cs.densify(o) for o in f.call(ins)])
        self.count = count
        threaded = MAP_THREADS > 1 and count >= 2 * MAP_THREADS
        self.mapped = f.map(count, "thread", MAP_THREADS) if threaded else f.map(count)
        self._buffer, self._evaluate = self.mapped.buffer()
        self._args = [np.zeros(self.mapped.nnz_in(i)) for i in range(f.n_in())]
        self._res = [np.zeros(self.mapped.nnz_out(i)) for i in range(f.n_out())]
        self._shape_in = [f.size_in(i) for i in range(f.n_in())]
        self._shape_out = [self.mapped.size_out(i) for i in range(f.n_out())]
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buffer.set_res(i, memoryview(r))

    def __call__(self, *args):
        if len(args) != len(self._args):
            raise ValueError(f"{self.mapped.name()}: {len(args)} arguments, expected {len(self._args)}")
        for i, (arg, (rows, cols)) in enumerate(zip(args, self._shape_in)):
            a = np.asarray(arg, float)
            if a.size == rows * cols:  # one column's value, the same for every column
                a = np.tile(a.reshape((rows, cols), order="F"), (1, self.count))
            self._args[i][:] = a.reshape(rows, cols * self.count).ravel(order="F")
        self._evaluate()
        if self._buffer.ret() != 0:
            raise ModelError(f"{self.mapped.name()}: the evaluation failed (return code {self._buffer.ret()})")
        out = tuple(r.reshape(shape, order="F").copy() for r, shape in zip(self._res, self._shape_out))
        return out[0] if len(out) == 1 else out


@dataclass(frozen=True)
class LoadedModel:
    """A built model with numeric access to each of its Functions (by short name), run with
    :attr:`settings` (:meth:`with_settings`; None: the ones it was built with)."""

    model: Model
    backend: str
    functions: dict[str, NumericFunction]
    build: BuildInfo | None
    #: where this model's builds (and its MPC oracles) live (:func:`~cogsym.compile.builds.default_build_dir`)
    build_dir: Path | None = None

    #: the run-time half of its parameters (None: those it was built with)
    settings: Settings | None = None

    @functools.cached_property
    def params(self) -> Params:
        """The parameters it runs with: the compiled half it was built from, the run-time half of
        :meth:`with_settings` (by default its own)."""
        built = self.model.spec.params
        return built if self.settings is None else built.with_settings(self.settings)

    def with_settings(self, settings: Settings | Params | None, *, caller: str = "") -> "LoadedModel":
        """This model run with ``settings``: a :class:`~cogsym.declare.params.Settings`, or a Params
        whose compiled half is the build's (a value that would change the build is refused, naming
        it and how to rebuild), or None (its own)."""
        where = f"{caller}: " if caller else ""
        if settings is None:
            return self
        if isinstance(settings, Params):
            built = self.model.spec.params.compiled_part()
            for sec, fields in settings.compiled_part().items():
                for key, value in fields.items():
                    if built[sec][key] != value:
                        raise ParameterError(
                            f"{where}{sec}.{key} = {value!r} changes the build: model {self.model.name!r} was built with "
                            f"{built[sec][key]!r}, and only the run-time settings "
                            f"([{'], ['.join(SETTINGS_SECTIONS)}], "
                            f"safety.{', safety.'.join(BOUND_FIELDS)}) can differ; build the model with it: "
                            f"load(model_spec({self.model.name!r}, params)), or on the command line --config FILE "
                            "with the value in it (every command builds what it needs)")
            settings = settings.settings
        if not isinstance(settings, Settings):
            raise TypeError(f"{where}settings = {settings!r} is a {type(settings).__name__}; expected cogsym.Settings, "
                            "cogsym.Params or None (the other arguments are keyword-only)")
        out = dataclasses.replace(self, settings=settings)
        _ = out.params  # computed (and kept) now: a ParameterError where the sample time does not meet the gains
        return out

    def mapped(self, short: str, count: int) -> Batched:
        """The model's Function ``short`` over ``count`` columns at once, on numpy arrays (:class:`Batched`):
        its compiled C in the build's library (CasADi's external interface) for a compiled model, else the
        Function itself."""
        if self.backend == "c" and self.build is not None:
            f = cs.external(f"{self.model.name}_{short}", str(self.build.library))
        else:
            f = self.model.functions[short]
        return Batched(f, count)

    def __getitem__(self, short: str) -> NumericFunction:
        try:
            return self.functions[short]
        except KeyError:
            raise ModelError(f"model {self.model.name!r} has no function {short!r}; it has {', '.join(self.functions)}") from None


BACKENDS = ("c", "casadi")


def load(
    spec_or_model: ModelSpec | Model,
    *,
    backend: str = "c",
    build_dir: str | Path | None = None,
    toolchain: Toolchain | None = None,
) -> LoadedModel:
    """Build (or reuse) and load a model. ``backend``: ``"c"`` (compiled) or ``"casadi"`` (interpreted)."""
    if backend not in BACKENDS:
        raise ModelError(f"backend = {backend!r}: expected one of {', '.join(BACKENDS)}")
    build_dir = default_build_dir(build_dir)
    if isinstance(spec_or_model, Model):
        model = spec_or_model
    else:
        with ticking(f"deriving model {spec_or_model.name!r}", f"derived model {spec_or_model.name!r}", quiet_start=True):
            model = build_model(spec_or_model)
    if backend == "casadi":
        return LoadedModel(model, backend, {k: CasadiFunction(f) for k, f in model.functions.items()}, None, build_dir)
    info = ensure_build(model, build_dir, toolchain)
    module = load_module(info)
    fns = {short: CompiledFunction(module, info.source.layouts[short]) for short in model.functions}
    return LoadedModel(model, backend, fns, info, build_dir)
