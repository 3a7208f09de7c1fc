"""One control step: nominal input, HOCBF rows, the CBF-QP and its fallback.

Every sample, with the authority alpha held::

    tau_r,nom = tau_nom / (1 - alpha)                         (17) and its compensation
    u_A,nom   = k1 R_recov - k2 F_fatig - k3 D_distb          (16), no disturbance
              = -k4 (A - A_d)                                 (16), disturbance occurs
    u         = argmin (24) over the stacked rows A(x) u <= b(x) + s

Methods: ``proposed`` and ``fixed-weight`` solve the QP (they differ only in how
alpha is chosen, see :mod:`cogsym.simulate`); ``no-cbf`` applies u_nom (clipped to
the torque box when one is set) and still evaluates the rows so that h and delta
are logged; it never takes the fallback.

Failure handling: a non-finite state or authority raises
:class:`~cogsym.errors.ControlError`. A QP that clarabel does not solve, or
non-finite rows, never yields a silent torque: the step applies the documented
fallback (a computed-torque brake to the current position, tau_nom with q_d = q,
qd_d = qdd_d = 0, compensated by 1/(1 - alpha) and clipped to the box, with
u_A = u_A,nom) and is flagged ``fallback = True``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import ControlError, ParameterError
from .params import Params
from .qp import CbfQp
from .runtime import LoadedModel

METHODS = ("proposed", "fixed-weight", "no-cbf")


@dataclass
class StepReport:
    """Everything one control step decided, for logging (shapes: nu, m, (m, nu))."""

    u: np.ndarray
    u_nom: np.ndarray
    slack: np.ndarray
    residual: np.ndarray  # a_i u - b_i: > 0 means the row needed slack
    h: np.ndarray
    delta: np.ndarray
    A: np.ndarray
    b: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    fallback: bool


class Controller:
    """The shared controller of one model and method."""

    def __init__(self, loaded: LoadedModel, params: Params, method: str, tau_h_max: float):
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
        sys = loaded.model.system
        self.n, self.nu, self.method = sys.n, sys.nu, method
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

    def evaluate(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d):
        """u_nom (nu,), A (m, nu), b, h, delta (m,) at one sample, without solving the QP."""
        if not (np.all(np.isfinite(x)) and math.isfinite(alpha)):
            raise ControlError(f"non-finite controller input: x = {np.asarray(x)}, alpha = {alpha}")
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

    def step(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d, *, k: int = 0) -> StepReport:
        """One sample; ``x`` (nx,), references (n,), the rest scalars.

        ``k`` is the sample index; the CBF-QP does not need it (the MPC controller,
        which shares this signature, reads its horizon's reference by it).
        """
        u_nom, A, b, h, delta = self.evaluate(x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d)
        n, m = self.n, len(b)
        finite_rows = bool(np.all(np.isfinite(A)) and np.all(np.isfinite(b)))

        if self.qp is None:
            u = u_nom.copy()
            u[:n] = self._clip(u[:n])
            return StepReport(u, u_nom, np.zeros(m), A @ u - b, h, delta, A, b, "nominal", 0, 0.0, False)

        if finite_rows and np.all(np.isfinite(u_nom)):
            sol = self.qp.solve(A, b, u_nom)
            if sol.ok:
                return StepReport(sol.u, u_nom, sol.s, A @ sol.u - b, h, delta, A, b, sol.status, sol.iterations,
                                  sol.solve_time_s, False)
            status, iters, secs = sol.status, sol.iterations, sol.solve_time_s
        else:
            status, iters, secs = "non-finite rows", 0, 0.0
        t0 = time.perf_counter()
        u = np.empty(self.nu)
        u[:n] = self._clip(self._tau_nominal(x, alpha, x[:n], np.zeros(n), np.zeros(n)))
        u[n] = u_nom[n] if math.isfinite(u_nom[n]) else 0.0
        secs += time.perf_counter() - t0
        return StepReport(u, u_nom, np.zeros(m), A @ u - b, h, delta, A, b, status, iters, secs, True)
