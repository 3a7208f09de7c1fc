"""Python access to the compiled fast loop of a model (see :mod:`cogsym.stepgen`).

:class:`FastStep` calls ``<m>_step`` through cffi with preallocated buffers and a
caller-owned work struct; :func:`run_compiled` runs a whole scenario in
``<m>_simulate`` and returns the same per-step log the Python loop produces.
"""

from __future__ import annotations

import math

import numpy as np

from .compile import load_module
from .controller import StepReport, check_step_inputs
from .errors import ControlError, ControlInputError, ModelError
from .runtime import LoadedModel
from .stepgen import METHOD_CODES, STATUS, StepLayout, require_fast_loop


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


def run_compiled(loaded: LoadedModel, method: str, tau_h_max: float, dt: float, x0, alpha0, signals, label: str) -> dict:
    """Run ``<m>_simulate``; returns the per-step log of :func:`cogsym.simulate.simulate`.

    If the state became non-finite after step k, the log holds steps 0..k and
    ``log["_diverged"] = k`` (the caller explains it)."""
    c = _Compiled(loaded)
    lay = c.layout
    c_task, f_int, disturbed, ref, tau_h = signals
    N = len(c_task)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in
              (x0, c_task, f_int, disturbed, ref.q_d, ref.qd_d, ref.qdd_d, tau_h)]
    log_x = np.zeros((N, lay.nx))
    log_out = np.zeros((N, lay.n_out))
    log_p = np.zeros((N, 2))
    rc = getattr(c.lib, f"{c.name}_simulate")(
        N, dt, tau_h_max, METHOD_CODES[method], c.ptr(arrays[0]), float(alpha0), *(c.ptr(a) for a in arrays[1:]),
        c.ptr(log_x), c.ptr(log_out), c.ptr(log_p), c.work,
    )
    diverged = None
    if rc != 0:
        diverged = -rc - 1
        N = diverged + 1
        log_x, log_out, log_p = log_x[:N], log_out[:N], log_p[:N]
    o = {k: log_out[:, off : off + s] for k, (off, s) in lay.outputs.items()}
    codes = o["status"][:, 0].astype(np.int64)
    if np.any(codes & STATUS["nonfinite_input"]):
        raise ControlError(f"{label}: a step got a non-finite input (compiled loop)")
    m, nu = lay.m, lay.nu
    return {
        "x": log_x, "u": o["u"].copy(), "u_nom": o["u_nom"].copy(), "slack": o["slack"].copy(),
        "residual": o["residual"].copy(), "h": o["h"].copy(), "delta": o["delta"].copy(),
        "rows_A": o["rows_A"].reshape(N, nu, m).transpose(0, 2, 1).copy(), "rows_b": o["rows_b"].copy(),
        "alpha_d": o["alpha_d"][:, 0].copy(), "alpha_cog": o["alpha_cog"][:, 0].copy(), "P": o["P"][:, 0].copy(),
        "sigma": o["sigma"][:, 0].copy(), "alpha_next": o["alpha_next"][:, 0].copy(),
        "qp_status": np.array([status_text(int(k), method) for k in codes], dtype="<U48"),
        "qp_iterations": o["iterations"][:, 0].astype(np.int64), "solve_time_s": np.full(N, np.nan),
        "fallback": (codes & STATUS["fallback"]).astype(bool), "p": log_p,
    } | ({"_diverged": diverged} if diverged is not None else {})
