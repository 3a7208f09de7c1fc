"""The compiled control step of a model, called from Python (see :mod:`cogsym.codegen.step`).

:class:`FastStep` calls ``<m>_step`` through cffi with preallocated buffers and a
caller-owned work struct. It is a :class:`~cogsym.control.base.Controller`
(``step(StepInputs) -> StepResult``, with every diagnostic), and it has two faster
calls for code that steps often:

* ``u = fast.u(x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d)``: the plain
  call; arrays are copied into the C input buffer with one ``memmove`` each and only
  u is returned (a new array); everything else the step computed is in
  ``fast.outputs`` and ``fast.status`` until the next call. A step whose input carries
  no guarantee (the brake, a relaxed hard row or an unmet margin: :data:`UNGUARDED`) raises
  :class:`~cogsym.errors.UnguardedInputError`, holding that input and the status, unless
  the step was made with ``strict=False``, whose caller reads ``fast.status`` instead;
* ``out = fast.batch(x, alpha, ...)``: many states (first axis) in one C call
  (``<m>_step_batch``), for campaigns and tests; returns a :class:`StepBatch`.

The C closed loop ``<m>_simulate`` is run by :mod:`cogsym.sim.compiled_loop`.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from cogsym.codegen.step import METHOD_CODES, StepLayout, require_fast_loop
from cogsym.compile.builds import load_module
from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import Controller, StepInputs, StepResult, check_step_inputs
from cogsym.control.cbf_qp import METHODS
from cogsym.declare.params import Params, Settings, check_tau_h_max
from cogsym.errors import ControlInputError, ModelError, ParameterError, UnguardedInputError
from cogsym.status import SOLVED_BITS, Status

_F64 = np.dtype(np.float64)
_OK = Status.OK
_INPUT_BITS = Status.NONFINITE_INPUT | Status.INPUT_OUT_OF_RANGE
#: the status bits of an input that carries no guarantee: the brake, a hard row relaxed, or a
#: margin left unmet
UNGUARDED = Status.FALLBACK | Status.HARD_RELAXED | Status.MARGIN_UNMET


#: the rows a thread of a threaded :meth:`FastStep.batch` takes at a time (a few milliseconds of steps
#: of a 7-joint arm: the lock is taken rarely, and no thread waits long for the last chunk)
BATCH_CHUNK = 64


def solved_message(method: str) -> str:
    """What a compiled step that solved says: the clarabel path's words for the same step."""
    return "nominal" if method == "no-cbf" else "Solved"


class CompiledModel:
    """A model's compiled extension, checked, with one work struct (shared by the step and the C loop)."""

    def __init__(self, loaded: LoadedModel):
        if loaded.backend != "c" or loaded.build is None:
            raise ModelError("the fast loop needs the compiled backend (backend='c'); use the Python loop otherwise")
        require_fast_loop(loaded.model)
        self.model = loaded.model
        self.module = load_module(loaded.build)
        self.ffi, self.lib = self.module.ffi, self.module.lib
        name = loaded.model.name
        if getattr(self.lib, f"{name}_check_step_work")() != 0:
            raise ModelError(f"{name}: the step's work struct is smaller than a Function needs (a cogsym bug)")
        self.work = self.ffi.new(f"{name}_work *")
        self.layout = StepLayout.of(loaded.model)
        self.name = name

    def ptr(self, arr: np.ndarray):
        if arr.dtype != np.float64 or not arr.flags.c_contiguous:
            raise ModelError("internal: buffers passed to C must be contiguous float64")
        return self.ffi.cast("double *", self.ffi.from_buffer(arr))


@dataclass(frozen=True)
class StepBatch:
    """The outputs of many steps: ``out`` (count, STEP_N_OUT) and named views of it."""

    out: np.ndarray
    layout: StepLayout

    def __getitem__(self, name: str) -> np.ndarray:
        """``batch["u"]`` (count, nu), ``batch["h"]`` (count, m), ..., ``batch["status"]`` (count,) ints."""
        off, size = self.layout.outputs[name]
        v = self.out[:, off : off + size]
        if name in ("status", "iterations"):
            return v[:, 0].astype(np.int64)
        return v[:, 0] if size == 1 else v


class FastStep(CompiledModel, Controller):
    """The compiled control step of one model and method (see the module docstring).

    ``FastStep(loaded, settings=None, method=..., tau_h_max=..., dt=...)``, like every controller:
    ``settings`` (run-time :class:`~cogsym.declare.params.Settings`) default to the model's own,
    ``tau_h_max`` to their ``tau_h_max_Nm`` and ``dt`` to their ``sim.dt_s``. ``strict`` (default):
    the plain call :meth:`u` raises :class:`~cogsym.errors.UnguardedInputError` for an input
    that carries no guarantee (see the module docstring)."""

    def __init__(self, loaded: LoadedModel, settings: Settings | Params | None = None, *, method: str = "proposed",
                 tau_h_max: float | None = None, dt: float | None = None, strict: bool = True):
        loaded = loaded.with_settings(settings, caller="FastStep")
        params = loaded.params
        tau_h_max = params.settings.bound(tau_h_max)
        dt = params.sim.dt_s if dt is None else dt
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: the compiled step runs {', '.join(METHODS)}")
        if (why := check_tau_h_max(tau_h_max)) is not None:
            raise ParameterError(f"tau_h_max = {tau_h_max!r}: {why}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt = {dt!r}: expected the sample time, a finite number > 0 s")
        super().__init__(loaded)
        self.method, self.strict = method, bool(strict)
        self.tau_h_max, self.dt = float(tau_h_max), float(dt)
        lay = self.layout
        self.inp = np.zeros(lay.n_in)
        self.out = np.zeros(lay.n_out)
        self.inp[lay.inputs["method"][0]] = METHOD_CODES[method]
        self.inp[lay.inputs["tau_h_max"][0]] = tau_h_max
        self.inp[lay.inputs["dt"][0]] = dt
        self._pin, self._pout = self.ptr(self.inp), self.ptr(self.out)
        self._c = getattr(self.lib, f"{self.name}_step")
        self._batch = getattr(self.lib, f"{self.name}_step_batch")
        self._check_batch = getattr(self.lib, f"{self.name}_step_check_batch")
        self._works: list = []  # the work structs of threaded batches (:meth:`batch`)
        self._bench = getattr(self.lib, f"{self.name}_bench_step")
        self.inputs = {k: self.inp[o : o + s] for k, (o, s) in lay.inputs.items()}
        self.outputs = {k: self.out[o : o + s] for k, (o, s) in lay.outputs.items()}
        # the plain call's destinations in the input buffer, and its output
        i = lay.inputs
        self._nx, self._n, self._bytes = lay.nx, lay.n, (8 * lay.nx, 8 * lay.n)
        self._p_x, self._p_q_d = self._pin + i["x"][0], self._pin + i["q_d"][0]
        self._p_qd_d, self._p_qdd_d = self._pin + i["qd_d"][0], self._pin + i["qdd_d"][0]
        self._memmove = self.ffi.memmove
        self._o_alpha, self._o_c, self._o_f, self._o_dist = (i[k][0] for k in ("alpha", "c_task", "f_int", "disturbed"))
        self._out_u = self.outputs["u"]
        self.status = Status.OK

    def __call__(self) -> int:
        """Evaluate in place (inputs in ``self.inputs``, results in ``self.outputs``); returns the status bits."""
        return self._c(self._pin, self._pout, self.work)

    def bench(self, reps: int) -> np.ndarray:
        """Per-call wall time in ns of ``reps`` consecutive calls timed inside C."""
        ns = np.zeros(reps)
        self._bench(reps, self._pin, self._pout, self.work, self.ptr(ns))
        return ns

    def set(self, inp: StepInputs) -> None:
        """Copy ``inp`` into the input buffer (arrays of the wrong shape are a ControlInputError)."""
        i = self.inputs
        self._put_checked(inp.x, inp.q_d, inp.qd_d, inp.qdd_d)
        i["alpha"][:], i["c_task"][:], i["f_int"][:] = inp.alpha, inp.c_task, inp.f_int
        i["disturbed"][:] = 1.0 if inp.disturbed else 0.0

    def u(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d) -> np.ndarray:
        """The plain call: u = [tau_r, u_A] (nu,) for one sample. The step's diagnostics stay in
        ``self.outputs`` and ``self.status``; an input the step flags raises ControlInputError; a
        strict step's input that carries no guarantee (:data:`UNGUARDED`) raises UnguardedInputError.

        Contiguous float64 arrays of the right size are copied into the input buffer by one
        ``memmove`` each (a non-contiguous one fails that copy and takes the checked path);
        anything else is converted by numpy and must have the slot's shape. ``disturbed``
        is read as a truth value, as by every controller."""
        nd, f64, nx, n = np.ndarray, _F64, self._nx, self._n
        if (type(x) is nd and x.dtype is f64 and x.size == nx and type(q_d) is nd and q_d.dtype is f64
                and q_d.size == n and type(qd_d) is nd and qd_d.dtype is f64 and qd_d.size == n
                and type(qdd_d) is nd and qdd_d.dtype is f64 and qdd_d.size == n):
            try:
                mm, b = self._memmove, self._bytes
                mm(self._p_x, x, b[0])
                mm(self._p_q_d, q_d, b[1])
                mm(self._p_qd_d, qd_d, b[1])
                mm(self._p_qdd_d, qdd_d, b[1])
            except (BufferError, ValueError, TypeError):
                self._put_checked(x, q_d, qd_d, qdd_d)
        else:
            self._put_checked(x, q_d, qd_d, qdd_d)
        pin = self._pin
        pin[self._o_alpha] = alpha
        pin[self._o_c] = c_task
        pin[self._o_f] = f_int
        pin[self._o_dist] = 1.0 if disturbed else 0.0
        code = self._c(pin, self._pout, self.work)
        if code:
            self.status = Status(code)
            if code & _INPUT_BITS:
                self._explain_input(code)
            if code & UNGUARDED and self.strict:
                raise UnguardedInputError(
                    f"the step's input carries no guarantee (status {self.status.describe()}), max |u| = "
                    f"{np.max(np.abs(self._out_u)):.3g}: the input is in the error's .u; FastStep(..., "
                    "strict=False) returns it and leaves the status in .status", self._out_u.copy(), self.status)
        else:
            self.status = _OK
        return self._out_u.copy()

    def _put_checked(self, x, q_d, qd_d, qdd_d) -> None:
        i = self.inputs
        for name, value in (("x", x), ("q_d", q_d), ("qd_d", qd_d), ("qdd_d", qdd_d)):
            v = np.asarray(value, dtype=float)
            if v.shape != i[name].shape:  # no broadcasting of a scalar across the slot
                raise ControlInputError(f"{name} has shape {v.shape}: expected {i[name].shape}")
            i[name][:] = v

    def step(self, inp: StepInputs) -> StepResult:
        """One sample with every diagnostic; an input that the C step flags (non-finite, or
        outside the model's domain) raises ControlInputError naming it."""
        self.set(inp)
        code = self()
        if code & (Status.NONFINITE_INPUT | Status.INPUT_OUT_OF_RANGE):
            self._explain_input(code)
        o = self.outputs
        m, nu = self.layout.m, self.layout.nu
        return StepResult(
            u=o["u"].copy(), u_nom=o["u_nom"].copy(), slack=o["slack"].copy(), residual=o["residual"].copy(),
            h=o["h"].copy(), delta=o["delta"].copy(), rows_A=o["rows_A"].reshape((m, nu), order="F").copy(),
            rows_b=o["rows_b"].copy(), status=Status(code), message="" if code & ~SOLVED_BITS else solved_message(self.method),
            iterations=int(o["iterations"][0]), solve_time_s=math.nan,
            margin_sd=o["margin_sd"].copy(), margin_unc=o["margin_unc"].copy(),
        )

    def filter(self, inp: StepInputs, u_nom) -> StepResult:
        """:meth:`step` with the nominal input ``u_nom`` (nu,) of another controller in place of (16)-(17): the
        input nearest it that meets every hard row with its margins, the C step's method "filter", logged as
        the step's u_nom. It is the proposed method's filter, what :meth:`CbfQpController.filter
        <cogsym.control.cbf_qp.CbfQpController.filter>` of a proposed controller computes, whatever this
        step's own method; a ``u_nom`` that is not finite is the ControlInputError of any input that is
        not (the Python filter brakes instead)."""
        u_nom = np.asarray(u_nom, dtype=float)
        slot = self.inputs["u_ext"]
        if u_nom.shape != slot.shape:
            raise ControlInputError(f"u_nom has shape {u_nom.shape}: expected {slot.shape} ([tau_r, u_A])")
        slot[:] = u_nom
        self.inputs["method"][:] = METHOD_CODES["filter"]
        try:
            return self.step(inp)
        finally:
            self.inputs["method"][:] = METHOD_CODES[self.method]
            slot[:] = 0.0

    def batch(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d, *, tau_h_max=None,
              check_only: bool = False, threads: int = 1) -> StepBatch:
        """Many samples in one C call: x (count, nx), q_d, qd_d, qdd_d (count, n), the rest
        (count,) or scalars; ``tau_h_max`` (count,) or a scalar replaces the step's own bound for
        the call. No input is checked in Python: read ``batch["status"]``, whose
        INPUT_OUT_OF_RANGE and NONFINITE_INPUT bits mark the rows the step refused.
        ``check_only``: the C ``step_check_batch``, for a search that reads only whether each step
        met its hard rows with their margins (a step proved unable to stops early; step.h says how).
        ``threads`` > 1 splits the rows over that many threads (cffi releases the GIL in the call), each
        with a work struct of its own, in chunks of :data:`BATCH_CHUNK` rows taken in turn so that rows
        that cost more do not leave a thread idle; each row's step depends on its own input alone, so
        the outputs are the same for any number of threads."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        count, lay = x.shape[0], self.layout
        inp = np.empty((count, lay.n_in))
        inp[:] = self.inp  # method, tau_h_max, dt
        cols = {"x": x, "alpha": alpha, "c_task": c_task, "f_int": f_int,
                "disturbed": np.asarray(disturbed).astype(bool).astype(float),
                "q_d": q_d, "qd_d": qd_d, "qdd_d": qdd_d}
        if tau_h_max is not None:
            cols["tau_h_max"] = tau_h_max
        for name, value in cols.items():
            off, size = lay.inputs[name]
            v = np.asarray(value, dtype=float)
            if v.ndim == 0 or (v.ndim == 1 and size > 1):  # one value for every row
                inp[:, off : off + size] = v
            elif v.ndim == 1:  # one scalar per row
                inp[:, off] = v
            else:
                inp[:, off : off + size] = v.reshape(count, size)
        out = np.empty((count, lay.n_out))
        call = self._check_batch if check_only else self._batch
        if threads <= 1 or count < 2 * BATCH_CHUNK:
            call(count, self.ptr(inp), self.ptr(out), self.work)
        else:
            self._threaded(call, inp, out, threads)
        return StepBatch(out, lay)

    def _threaded(self, call, inp: np.ndarray, out: np.ndarray, threads: int) -> None:
        """``call`` (a batch entry point) over the rows of ``inp`` into ``out`` on ``threads`` threads. Each
        thread holds the arrays it writes through, and whatever ends the wait (an interrupt too), every
        thread is stopped and joined before this returns: no thread outlives the call or its buffers."""
        count, n_in, n_out = inp.shape[0], inp.shape[1], out.shape[1]
        while len(self._works) < threads:
            self._works.append(self.ffi.new(f"{self.name}_work *"))
        starts = iter(range(0, count, BATCH_CHUNK))
        lock, stop = threading.Lock(), threading.Event()
        failures: list[BaseException] = []

        def worker(work, inp: np.ndarray, out: np.ndarray) -> None:
            pin, pout = self.ptr(inp), self.ptr(out)
            try:
                while not stop.is_set():
                    with lock:
                        i = next(starts, None)
                    if i is None:
                        return
                    call(min(BATCH_CHUNK, count - i), pin + i * n_in, pout + i * n_out, work)
            except BaseException as exc:  # re-raised in the caller's thread
                failures.append(exc)

        pool = [threading.Thread(target=worker, args=(w, inp, out), daemon=True) for w in self._works[:threads]]
        try:
            for t in pool:
                t.start()
            for t in pool:
                t.join()
        finally:
            stop.set()
            for t in pool:
                if t.ident is not None:
                    t.join()
        if failures:
            raise failures[0]

    def _explain_input(self, code: int):
        """Raise ControlInputError for the inputs now in ``self.inputs`` (flagged by ``code``)."""
        i = self.inputs
        check_step_inputs(StepInputs(i["x"], float(i["alpha"][0]), float(i["c_task"][0]), float(i["f_int"][0]),
                                     bool(i["disturbed"][0]), i["q_d"], i["qd_d"], i["qdd_d"]),
                          n=self.layout.n, eps=self.model.spec.params.authority.eps)
        bad = [k for k in ("disturbed", "tau_h_max", "dt", "method", "u_ext") if not np.all(np.isfinite(i[k]))]
        raise ControlInputError(
            f"the compiled step flagged its input ({Status(code).describe()})"
            + (f": {', '.join(bad)} not finite" if bad else ": tau_h_max < 0, dt <= 0 or an unknown method")
        )
