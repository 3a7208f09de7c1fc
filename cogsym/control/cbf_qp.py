"""One control step: nominal input, HOCBF rows, the CBF-QP and its fallback.

Every sample, with the authority alpha held::

    tau_r,nom = tau_nom / (1 - alpha)                         (17) and its compensation
    u_A,nom   = k1 R_recov - k2 F_fatig - k3 D_distb          (16), no disturbance
              = -k4 (A - A_d)                                 (16), disturbance occurs
    u         = argmin (24) over the stacked rows A(x) u <= b(x) + s

Methods: ``proposed`` and ``fixed-weight`` solve the QP (they differ only in how
alpha is chosen, see :mod:`cogsym.sim.simulate`); ``no-cbf`` applies u_nom (clipped to
the torque box when one is set) and still evaluates the rows so that h and delta
are logged; it takes the fallback only when u_nom itself is not finite.

Inputs are checked (:func:`~cogsym.control.base.check_step_inputs`): alpha outside [eps, 1 - eps], A or T
outside [0, 1], or any non-finite entry raises :class:`~cogsym.errors.ControlInputError`
naming the input. A QP that clarabel does not solve, or non-finite rows, never
yields a silent torque: the step applies the documented fallback (a computed-torque
brake to the current position, tau_nom with q_d = q, qd_d = qdd_d = 0, compensated
by 1/(1 - alpha) and clipped to the box, with u_A = u_A,nom), flagged
``Status.FALLBACK`` with the reason's bit. The torque is always finite: a brake
that is not (a state so large that M, C, G overflow) is replaced by zero torque,
``Status.BRAKE_NOT_FINITE``. The compiled step (:mod:`cogsym.codegen.step`) does the
same in C.
"""

from __future__ import annotations

import math
import time
import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import Controller, StepInputs, StepResult, check_step_inputs
from cogsym.control.qp import CbfQp
from cogsym.declare.params import Params
from cogsym.errors import ParameterError
from cogsym.status import Status

METHODS = ("proposed", "fixed-weight", "no-cbf")


class CbfQpController(Controller):
    """The CBF-QP shared controller of one model and method, clarabel solving (24)."""

    def __init__(self, loaded: LoadedModel, params: Params, method: str, tau_h_max: float):
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
        system = loaded.model.system
        self.n, self.nu, self.method = system.n, system.nu, method
        self.params = params
        self.tau_h_max = float(tau_h_max)
        self.tau_r_max = params.control.tau_r_max_Nm
        self.barriers = loaded.model.derived
        self._nominal = loaded["nominal"].bind()
        self._rows = loaded["rows"].bind()
        self._rows.inputs["tau_h_max"][:] = self.tau_h_max
        rho = [d.barrier.slack_weight for d in self.barriers]
        self.qp = (
            None
            if method == "no-cbf"
            else CbfQp(self.nu, self.n, rho, penalty=params.control.slack_penalty, tau_r_max=self.tau_r_max)
        )

    def u_A_nominal(self, A: float, disturbed: bool) -> float:
        """The piecewise regulator (16)."""
        r, A_d = self.params.regulator, self.params.cognitive.A_d
        if disturbed:
            return -r.k4 * (A - A_d)
        return r.k1 * r.R_recov - r.k2 * r.F_fatig - r.k3 * r.D_distb

    def _tau_nominal(self, x, alpha, q_d, qd_d, qdd_d) -> np.ndarray:
        nom = self._nominal
        nom.inputs["x"][:] = x
        nom.inputs["alpha"][:] = alpha
        nom.inputs["q_d"][:] = q_d
        nom.inputs["qd_d"][:] = qd_d
        nom.inputs["qdd_d"][:] = qdd_d
        nom()
        return nom.outputs["tau_r_nom"].copy()

    def _clip(self, tau: np.ndarray) -> np.ndarray:
        return tau if math.isinf(self.tau_r_max) else np.clip(tau, -self.tau_r_max, self.tau_r_max)

    def evaluate(self, inp: StepInputs):
        """u_nom (nu,), A (m, nu), b, h, delta (m,) at one sample, without solving the QP."""
        check_step_inputs(inp, n=self.n, eps=self.params.authority.eps)
        x, alpha, c_task, f_int = inp.x, inp.alpha, inp.c_task, inp.f_int
        q_d, qd_d, qdd_d, disturbed = inp.q_d, inp.qd_d, inp.qdd_d, inp.disturbed
        n = self.n
        u_nom = np.empty(self.nu)
        u_nom[:n] = self._tau_nominal(x, alpha, q_d, qd_d, qdd_d)
        u_nom[n] = self.u_A_nominal(float(x[2 * n]), bool(disturbed))
        rows = self._rows
        rows.inputs["x"][:] = x
        rows.inputs["alpha"][:] = alpha
        rows.inputs["c_task"][:] = c_task
        rows.inputs["f_int"][:] = f_int
        rows()
        out = rows.outputs
        return u_nom, out["A"].copy(), out["b"].copy(), out["h"].copy(), out["delta"].copy()

    def step(self, inp: StepInputs) -> StepResult:
        """One sample: the QP's solution, or the flagged brake (see the module docstring)."""
        u_nom, A, b, h, delta = self.evaluate(inp)
        n, m = self.n, len(b)
        finite_rows = bool(np.all(np.isfinite(A)) and np.all(np.isfinite(b)))

        if self.qp is None:
            u = u_nom.copy()
            u[:n] = self._clip(u[:n])
            if np.all(np.isfinite(u)):
                return StepResult(u, u_nom, np.zeros(m), A @ u - b, h, delta, A, b, Status.OK, "nominal", 0, 0.0)
            status, message, iters, secs = Status.ROWS_NOT_FINITE, "", 0, 0.0
        elif finite_rows and np.all(np.isfinite(u_nom)):
            sol = self.qp.solve(A, b, u_nom)
            if sol.ok:
                return StepResult(sol.u, u_nom, sol.s, A @ sol.u - b, h, delta, A, b, Status.OK, sol.status,
                                  sol.iterations, sol.solve_time_s)
            status, message, iters, secs = Status.QP_NOT_CONVERGED, sol.status, sol.iterations, sol.solve_time_s
        else:
            status, message, iters, secs = Status.ROWS_NOT_FINITE, "", 0, 0.0
        t0 = time.perf_counter()
        u, finite = self.brake(inp.x, inp.alpha, u_nom)
        status |= Status.FALLBACK if finite else Status.FALLBACK | Status.BRAKE_NOT_FINITE
        secs += time.perf_counter() - t0
        with np.errstate(all="ignore"):  # rows that overflowed are logged as they are
            residual = A @ u - b
        return StepResult(u, u_nom, np.zeros(m), residual, h, delta, A, b, status, message, iters, secs)

    def brake(self, x, alpha, u_nom) -> tuple[np.ndarray, bool]:
        """The fallback input (nu,): computed torque to the current position, compensated and
        clipped to the box, u_A = u_A,nom; and whether it was finite (zero torque if not)."""
        n = self.n
        u = np.zeros(self.nu)
        with np.errstate(over="ignore", invalid="ignore"):
            tau = self._tau_nominal(x, alpha, x[:n], np.zeros(n), np.zeros(n))
            if not math.isinf(self.tau_r_max):
                tau = np.where(np.isinf(tau), np.sign(tau) * self.tau_r_max, tau)
        finite = bool(np.all(np.isfinite(tau)))
        if finite:
            u[:n] = self._clip(tau)
        u[n] = u_nom[n] if math.isfinite(u_nom[n]) else 0.0
        return u, finite
