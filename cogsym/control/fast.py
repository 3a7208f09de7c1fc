"""The compiled control step of a model, called from Python (see :mod:`cogsym.codegen.step`).

:class:`FastStep` calls ``<m>_step`` through cffi with preallocated buffers and a
caller-owned work struct. (The C closed loop ``<m>_simulate`` is run by
:mod:`cogsym.sim.compiled_loop`.)
"""

from __future__ import annotations

import math

import numpy as np

from cogsym.codegen.step import METHOD_CODES, STATUS, StepLayout, require_fast_loop
from cogsym.compile.builds import load_module
from cogsym.compile.runtime import LoadedModel
from cogsym.control.cbf_qp import StepReport, check_step_inputs
from cogsym.errors import ControlInputError, ModelError


def status_text(code: int, method: str) -> str:
    """The qp_status string of a compiled step (matches the Python loop's for success)."""
    if code == 0:
        return "nominal" if method == "no-cbf" else "Solved"
    return "+".join(name for name, bit in STATUS.items() if bit and code & bit)


class _Compiled:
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


class FastStep(_Compiled):
    """One compiled control step; ``step`` mirrors :meth:`cogsym.controller.Controller.step`."""

    def __init__(self, loaded: LoadedModel, method: str, tau_h_max: float, dt: float):
        super().__init__(loaded)
        self.method = method
        lay = self.layout
        self.inp = np.zeros(lay.n_in)
        self.out = np.zeros(lay.n_out)
        self.inp[lay.inputs["method"][0]] = METHOD_CODES[method]
        self.inp[lay.inputs["tau_h_max"][0]] = tau_h_max
        self.inp[lay.inputs["dt"][0]] = dt
        self._pin, self._pout = self.ptr(self.inp), self.ptr(self.out)
        self._c = getattr(self.lib, f"{self.name}_step")
        self._bench = getattr(self.lib, f"{self.name}_bench_step")
        self.inputs = {k: self.inp[o : o + s] for k, (o, s) in lay.inputs.items()}
        self.outputs = {k: self.out[o : o + s] for k, (o, s) in lay.outputs.items()}

    def __call__(self) -> int:
        """Evaluate in place (inputs in ``self.inputs``, results in ``self.outputs``)."""
        return self._c(self._pin, self._pout, self.work)

    def bench(self, reps: int) -> np.ndarray:
        """Per-call wall time in ns of ``reps`` consecutive calls timed inside C."""
        ns = np.zeros(reps)
        self._bench(reps, self._pin, self._pout, self.work, self.ptr(ns))
        return ns

    def set(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d) -> None:
        i = self.inputs
        i["x"][:], i["alpha"][:], i["c_task"][:], i["f_int"][:] = x, alpha, c_task, f_int
        i["disturbed"][:], i["q_d"][:], i["qd_d"][:], i["qdd_d"][:] = float(disturbed), q_d, qd_d, qdd_d

    def step(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d) -> StepReport:
        """One sample, as :meth:`cogsym.controller.Controller.step`; an input that the C step
        flags (non-finite, or outside the model's domain) raises ControlInputError naming it."""
        self.set(x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d)
        code = self()
        if code & (STATUS["nonfinite_input"] | STATUS["input_out_of_range"]):
            self._explain_input(code)
        o = self.outputs
        m, nu = self.layout.m, self.layout.nu
        return StepReport(
            u=o["u"].copy(), u_nom=o["u_nom"].copy(), slack=o["slack"].copy(), residual=o["residual"].copy(),
            h=o["h"].copy(), delta=o["delta"].copy(), A=o["rows_A"].reshape((m, nu), order="F").copy(),
            b=o["rows_b"].copy(), status=status_text(code, self.method), iterations=int(o["iterations"][0]),
            solve_time_s=math.nan, fallback=bool(code & STATUS["fallback"]),
        )


    def _explain_input(self, code: int):
        """Raise ControlInputError for the inputs now in ``self.inputs`` (flagged by ``code``)."""
        i = self.inputs
        check_step_inputs(i["x"], float(i["alpha"][0]), float(i["c_task"][0]), float(i["f_int"][0]),
                          i["q_d"], i["qd_d"], i["qdd_d"], n=self.layout.n, eps=self.model.spec.params.authority.eps)
        bad = [k for k in ("disturbed", "tau_h_max", "dt", "method") if not np.all(np.isfinite(i[k]))]
        raise ControlInputError(
            f"the compiled step flagged its input ({status_text(code, self.method)})"
            + (f": {', '.join(bad)} not finite" if bad else ": tau_h_max < 0, dt <= 0 or an unknown method")
        )
