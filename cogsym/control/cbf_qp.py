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

Inputs are checked (:func:`check_step_inputs`): alpha outside [eps, 1 - eps], A or T
outside [0, 1], or any non-finite entry raises :class:`~cogsym.errors.ControlInputError`
naming the input. A QP that clarabel does not solve, or non-finite rows, never
yields a silent torque: the step applies the documented fallback (a computed-torque
brake to the current position, tau_nom with q_d = q, qd_d = qdd_d = 0, compensated
by 1/(1 - alpha) and clipped to the box, with u_A = u_A,nom) and is flagged
``fallback = True``. The torque is always finite: a brake that is not (a state so
large that M, C, G overflow) is replaced by zero torque, status ``"...; brake not
finite: zero torque"``. The compiled step (cogsym.stepgen) does the same in C.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.control.qp import CbfQp
from cogsym.declare.params import Params
from cogsym.errors import ControlInputError, ParameterError

METHODS = ("proposed", "fixed-weight", "no-cbf")
#: alpha may exceed [eps, 1 - eps] by this much: the authority law's rounding (the C step allows the same)
ALPHA_ROUNDING = 1e-12


def check_step_inputs(x, alpha, c_task, f_int, q_d, qd_d, qdd_d, *, n: int, eps: float) -> None:
    """Raise :class:`~cogsym.errors.ControlInputError` naming the first input that is not
    finite or outside the model's domain: x (2n+2,) with A, T in [0, 1]; alpha in
    [eps, 1 - eps]; c_task, f_int scalars; references (n,)."""
    x = np.asarray(x, dtype=float)
    if x.shape != (2 * n + 2,):
        raise ControlInputError(f"x has shape {x.shape}: expected ({2 * n + 2},) = [q, qd, A, T]")
    for name, v in (("x", x), ("alpha", alpha), ("c_task", c_task), ("f_int", f_int), ("q_d", q_d),
                    ("qd_d", qd_d), ("qdd_d", qdd_d)):
        if not np.all(np.isfinite(v)):
            raise ControlInputError(f"{name} = {np.asarray(v)} is not finite: every controller input must be finite")
    if not (eps - ALPHA_ROUNDING <= alpha <= 1.0 - eps + ALPHA_ROUNDING):
        raise ControlInputError(f"alpha = {alpha!r} is outside [eps, 1 - eps] = [{eps:g}, {1 - eps:g}] "
                                "(authority.eps): the authority law never leaves it")
    for name, v in (("A", x[2 * n]), ("T", x[2 * n + 1])):
        if not 0.0 <= v <= 1.0:
            raise ControlInputError(f"{name} = x[{2 * n + (name == 'T')}] = {v!r} is outside [0, 1], "
                                    "the domain of attention and trust")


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
        check_step_inputs(x, alpha, c_task, f_int, q_d, qd_d, qdd_d, n=self.n, eps=self.params.authority.eps)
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
            if np.all(np.isfinite(u)):
                return StepReport(u, u_nom, np.zeros(m), A @ u - b, h, delta, A, b, "nominal", 0, 0.0, False)
            status, iters, secs = "non-finite nominal input", 0, 0.0
        elif finite_rows and np.all(np.isfinite(u_nom)):
            sol = self.qp.solve(A, b, u_nom)
            if sol.ok:
                return StepReport(sol.u, u_nom, sol.s, A @ sol.u - b, h, delta, A, b, sol.status, sol.iterations,
                                  sol.solve_time_s, False)
            status, iters, secs = sol.status, sol.iterations, sol.solve_time_s
        else:
            status, iters, secs = "non-finite rows", 0, 0.0
        t0 = time.perf_counter()
        u, finite = self.brake(x, alpha, u_nom)
        if not finite:
            status += "; brake not finite: zero torque"
        secs += time.perf_counter() - t0
        with np.errstate(all="ignore"):  # rows that overflowed are logged as they are
            residual = A @ u - b
        return StepReport(u, u_nom, np.zeros(m), residual, h, delta, A, b, status, iters, secs, True)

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
