"""One control step: nominal input, HOCBF rows, the CBF-QP and its fallback.

Every sample, with the authority alpha held::

    tau_r,nom = tau_nom / (1 - alpha)                         (17) and its compensation
    u_A,nom   = k1 R_recov - k2 F_fatig - k3 D_distb          (16), no disturbance
              = -k4 (A - A_d)                                 (16), disturbance occurs
    u         = argmin (24) over the stacked rows A(x) u + nu(u) <= b(x) + s

where nu(u) >= 0 are the hard rows' sampled-data and mass-uncertainty margins
(:mod:`cogsym.symbolic.margins`, the model's ``hold_state`` and ``hold_input`` Functions). They depend on
u, so the step solves the paper's QP, evaluates the margins at its solution u_j and,
while some row's own margin is not met (b_i - a_i u_j + s_i < nu_i(u_j)), adds for that
row a margin row, its linearisation at u_j sharing the row's slack,

    (a_i + dnu_i/du) u <= b_i - nu_i(u_j) + dnu_i/du u_j - MARGIN_OVERSHOOT * shortfall,

(the row and its earlier margin rows stay; the Jacobian is the ``hold_input_jacobian``
Function; where with the overshoot the rows admit no input, without it) and solves again, at most
MARGIN_SOLVES times: a cutting-plane iteration in
which the QP sees that a smaller torque needs a smaller margin. Both margins are convex in u
(the mass margin, and the hold rows' margins: the speed row's second-order cone, the position
rows' affine-plus-convex -Q(u); docs/theory/margins.md), so every margin row is a valid cut; the
final input is re-checked against its own margins all the same. Where no solve meets them in MARGIN_SOLVES, the
solution least short of them (largest shortfall relative to max(1, |b| + |A| |u|)) is moved toward
an anchor that meets every hard row with its margins (:meth:`CbfQpController.solve`), to the
nearest point of that segment that does (BLEND_STEPS halvings; ``Status.MARGIN_BLENDED``, not a
failure), and without an anchor applied and flagged ``Status.MARGIN_UNMET``; a margin that is not finite takes
the fallback (``Status.ROWS_NOT_FINITE``). The returned A and b are, per row, its binding
constraint in the last solve (the row or one of its margin rows, whichever leaves the
least room at u); the margins returned are those at u. The C step does the same, with its
own tolerance (MARGIN_RTOL, round-off of an exact solver) where this one allows
QP_MARGIN_RTOL (clarabel's accuracy).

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

import dataclasses
import math
import time
import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import Controller, StepInputs, StepResult, check_step_inputs
from cogsym.control.qp import CbfQp
from cogsym.declare.barriers import relaxation_levels
from cogsym.declare.params import Params, Settings
from cogsym.errors import ParameterError
from cogsym.symbolic.margins import BLEND_STEPS, MARGIN_OVERSHOOT, MARGIN_SOLVES
from cogsym.status import Status

METHODS = ("proposed", "fixed-weight", "no-cbf")
#: a row meets its margin within this tolerance relative to max(1, |a| |u| + |b|): clarabel's
#: answer is accurate to ~1e-8 of that scale (cogsym.control.qp), the C step's to round-off
QP_MARGIN_RTOL = 1e-7


def _margin_tol(A: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per row, how far short of its margin a row may be and still count as met: QP_MARGIN_RTOL of
    the row's scale max(1, |A| |u| + |b|)."""
    return QP_MARGIN_RTOL * np.maximum(1.0, np.abs(A) @ np.abs(u) + np.abs(b))


class CbfQpController(Controller):
    """The CBF-QP shared controller of one model and method, clarabel solving (24).

    ``CbfQpController(loaded, settings=None, method=..., tau_h_max=...)``: ``settings`` (run-time
    :class:`~cogsym.declare.params.Settings`, :meth:`LoadedModel.with_settings`) default to the model's
    own, ``tau_h_max`` to their ``tau_h_max_Nm``."""

    def __init__(self, loaded: LoadedModel, settings: Settings | Params | None = None, *, method: str = "proposed",
                 tau_h_max: float | None = None):
        loaded = loaded.with_settings(settings, caller="CbfQpController")
        params = loaded.params
        tau_h_max = params.settings.bound(tau_h_max)
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
        system = loaded.model.system
        self.n, self.nu, self.method = system.n, system.nu, method
        self.params = params
        self.tau_h_max = float(tau_h_max)
        self.tau_r_max = loaded.model.tau_r_max  # per joint at an authority alpha, inf where there is none
        self.barriers = loaded.model.derived
        self._nominal = loaded["nominal"].bind()
        self._rows = loaded["rows"].bind()
        self._rows.inputs["tau_h_max"][:] = self.tau_h_max
        self._hold_state = loaded["hold_state"].bind()
        self._hold_state.inputs["tau_h_max"][:] = self.tau_h_max
        self._hold_state.inputs["dt"][:] = params.sim.dt_s
        self._hold = loaded["hold_input"].bind()
        self._hold_jac = loaded["hold_input_jacobian"].bind()
        self._hold_z_stale = True
        rho = [d.barrier.slack_weight for d in self.barriers]
        self.qp = (
            None
            if method == "no-cbf"
            else CbfQp(self.nu, self.n, rho, levels=relaxation_levels([d.barrier for d in self.barriers]),
                       penalty=params.control.slack_penalty, tau_r_max=self.tau_r_max(0.5), scale=loaded.model.qp_scale)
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

    def _clip(self, tau: np.ndarray, alpha: float) -> np.ndarray:
        limit = self.tau_r_max(alpha)
        return np.clip(tau, -limit, limit)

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
        state = self._hold_state
        state.inputs["x"][:], state.inputs["alpha"][:] = x, alpha
        state.inputs["c_task"][:], state.inputs["f_int"][:] = c_task, f_int
        self._hold_z_stale = True
        return u_nom, out["A"].copy(), out["b"].copy(), out["h"].copy(), out["delta"].copy()

    def _hold_z(self) -> None:
        """The margins' share of the state of the last :meth:`evaluate` (``hold_state``), evaluated at
        the first margin asked for there (a step whose rows need no margin never pays for it)."""
        if self._hold_z_stale:
            self._hold_state()
            self._hold.inputs["z"][:] = self._hold_state.outputs["z"]
            self._hold_jac.inputs["z"][:] = self._hold_state.outputs["z"]
            self._hold_z_stale = False

    def margins(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(nu_sd, nu_unc) at input ``u`` and the state of the last :meth:`evaluate`."""
        self._hold_z()
        self._hold.inputs["u"][:] = u
        self._hold()
        return self._hold.outputs["nu_sd"].copy(), self._hold.outputs["nu_unc"].copy()

    def margin_jacobian(self, u: np.ndarray) -> np.ndarray:
        """d(nu_sd + nu_unc)/du (m, nu) at ``u`` and the state of the last :meth:`evaluate`."""
        self._hold_z()
        jac = self._hold_jac
        jac.inputs["u"][:] = u
        jac()
        return jac.outputs["dnu_du"].copy()

    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, alpha: float):
        """The QP with the margins (module docstring): the last solution, per row its binding
        constraint in the last solve (the row or one of its margin rows), the margins at the
        solution, whether they were met (True, False, "blended"; None: a margin was not finite), the
        iterations, and whether a QP relaxed the hard rows (:class:`~cogsym.control.qp.CbfQp`).

        While the iteration from u_nom is short of the margins, an anchor that meets them is looked
        for: the iteration again from the hold input (:meth:`brake` at fraction 0: zero commanded
        acceleration, where its QPs move just as far as the rows ask and the sampled-data margin is
        smallest), or else, if the rows admitted an input, the brake; the input is the one nearest the
        first iteration's solution least short of the margins on the segment toward the anchor that meets
        them ("blended")."""
        first = self._iterate(A, b, u_nom, alpha)
        sol, _, _, _, met, iterations, relaxed = first
        if met is not False or not sol.ok:
            return first
        x = self._hold_state.inputs["x"].copy()
        anchor = None
        u_hold, finite = self.brake(x, alpha, u_nom, 0.0)
        if finite:
            second = self._iterate(A, b, u_hold, alpha)
            iterations += second[5]
            if second[4] is True and not second[6] and second[0].ok:
                anchor = second[0].u
        if anchor is None and not relaxed:
            u_b, finite = self.brake(x, alpha, u_nom)
            if finite and self._margins_met(A, b, np.zeros(len(b)), u_b)[0]:
                anchor = u_b
        relax = np.where(self.qp.hard, sol.s, 0.0)
        blended = self._blend_toward(A, b, sol.u, anchor) if anchor is not None else None
        soft = ~self.qp.hard
        if blended is not None:
            u, margins = blended
            s = np.where(soft, np.maximum(0.0, A @ u - b), 0.0)
            return (dataclasses.replace(sol, u=u, s=s, relaxed=False), A.copy(), b.copy(), margins, "blended",
                    iterations, False)
        s = np.where(soft, np.maximum(0.0, A @ sol.u - b), relax)
        return dataclasses.replace(sol, s=s), A.copy(), b.copy(), self.margins(sol.u), False, iterations, relaxed

    def _iterate(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, alpha: float):
        """Kelley's iteration of the margins from ``u_nom`` (module docstring); what :meth:`solve` returns."""
        m = len(b)
        cuts_A, cuts_b, owners, overshoots = [], [], [], []
        iterations, relaxed = 0, False
        best = None  # (shortfall, solution, margins): the solution least short of its margins
        for _ in range(MARGIN_SOLVES):
            extra = (np.array(cuts_A).reshape(-1, A.shape[1]), np.array(cuts_b), np.array(owners, int),
                     np.array(overshoots))
            sol = self.qp.solve(A, b, u_nom, extra=extra, tau_r_max=self.tau_r_max(alpha))
            iterations += sol.iterations
            relaxed = sol.relaxed
            if not sol.ok:
                return sol, A, b, (np.zeros(m), np.zeros(m)), True, iterations, relaxed
            nu_sd, nu_unc = self.margins(sol.u)
            need = nu_sd + nu_unc
            if not np.all(np.isfinite(need)):  # as the C step: rows not finite, the fallback
                return sol, A, b, (np.zeros(m), np.zeros(m)), None, iterations, relaxed
            have = b - A @ sol.u + sol.s
            tol = _margin_tol(A, b, sol.u)
            short = need > have + tol
            if not short.any():
                break
            shortfall = float(np.max((need - have) / (tol / QP_MARGIN_RTOL)))
            if best is None or shortfall < best[0]:
                best = (shortfall, sol, (nu_sd, nu_unc))
            dnu = self.margin_jacobian(sol.u)
            for i in np.flatnonzero(short):
                cuts_A.append(A[i] + dnu[i])
                cuts_b.append(b[i] - (need[i] - dnu[i] @ sol.u))
                overshoots.append(MARGIN_OVERSHOOT * (need[i] - have[i]))
                owners.append(i)
        else:
            short = np.ones(1, bool)
            _, sol, (nu_sd, nu_unc) = best
            relaxed = sol.relaxed
        A_eff, b_eff = A.copy(), b.copy()
        last = {int(i): k for k, i in enumerate(extra[2])}
        for k, (a_c, b_c, i, over) in enumerate(zip(*extra)):
            if sol.latest_only and last[int(i)] != k:
                continue
            b_c = b_c - over if sol.overshoot else b_c
            if b_c - a_c @ sol.u < b_eff[i] - A_eff[i] @ sol.u:
                A_eff[i], b_eff[i] = a_c, b_c
        return sol, A_eff, b_eff, (nu_sd, nu_unc), not short.any(), iterations, relaxed

    def _margins_met(self, A: np.ndarray, b: np.ndarray, relax: np.ndarray, u: np.ndarray):
        """(whether u meets every hard row with its margins, b + relax - A u >= nu(u); the margins at u)."""
        nu_sd, nu_unc = self.margins(u)
        need, hard = nu_sd + nu_unc, self.qp.hard
        have = b + relax - A @ u
        tol = _margin_tol(A, b, u)
        met = bool(np.all(np.isfinite(need[hard])) and np.all(need[hard] <= have[hard] + tol[hard]))
        return met, (nu_sd, nu_unc)

    def _blend_toward(self, A, b, u, anchor):
        """(the input nearest ``u`` on the segment toward ``anchor`` that meets every hard row with its
        margins, its margins), or None if not even its end found does (BLEND_STEPS halvings)."""
        relax = np.zeros(len(b))
        lo, hi = 0.0, 1.0
        for _ in range(BLEND_STEPS):
            mid = 0.5 * (lo + hi)
            if self._margins_met(A, b, relax, u + mid * (anchor - u))[0]:
                hi = mid
            else:
                lo = mid
        v = u + hi * (anchor - u)
        met, margins = self._margins_met(A, b, relax, v)
        return (v, margins) if met else None

    def step(self, inp: StepInputs) -> StepResult:
        """One sample: the QP's solution, or the flagged brake (see the module docstring)."""
        return self.filter(inp, None)

    def filter(self, inp: StepInputs, u_nom: np.ndarray | None) -> StepResult:
        """:meth:`step` with the nominal input ``u_nom`` (nu,) of another controller in place of (17):
        the input nearest it that meets every hard row with its margins (a safety filter; u_nom itself
        where it meets every row, the soft ones without slack, and the torque box), logged as the step's
        u_nom. None: the step's own nominal."""
        own, A, b, h, delta = self.evaluate(inp)
        u_nom = own if u_nom is None else np.array(u_nom, dtype=float).reshape(self.nu)
        n, m = self.n, len(b)
        finite_rows = bool(np.all(np.isfinite(A)) and np.all(np.isfinite(b)))

        if self.qp is None:
            u = u_nom.copy()
            u[:n] = self._clip(u[:n], inp.alpha)
            if np.all(np.isfinite(u)):
                nu_sd, nu_unc = self.margins(u)
                return StepResult(u=u, u_nom=u_nom, slack=np.zeros(m), residual=A @ u - b, h=h, delta=delta, rows_A=A,
                                  rows_b=b, status=Status.OK, message="nominal", iterations=0, solve_time_s=0.0,
                                  margin_sd=nu_sd, margin_unc=nu_unc)
            status, message, iters, secs = Status.ROWS_NOT_FINITE, "", 0, 0.0
        elif finite_rows and np.all(np.isfinite(u_nom)):
            t0 = time.perf_counter()
            sol, A, b, (nu_sd, nu_unc), met, iters, relaxed = self.solve(A, b, u_nom, inp.alpha)
            secs = time.perf_counter() - t0
            if met is None:
                status, message = Status.ROWS_NOT_FINITE, "margins not finite"
            elif sol.ok:
                status = ({True: Status.OK, False: Status.MARGIN_UNMET, "blended": Status.MARGIN_BLENDED}[met]
                          | (Status.HARD_RELAXED if relaxed else Status.OK))
                return StepResult(u=sol.u, u_nom=u_nom, slack=sol.s, residual=A @ sol.u - b, h=h, delta=delta, rows_A=A,
                                  rows_b=b, status=status, message=sol.status, iterations=iters, solve_time_s=secs,
                                  margin_sd=nu_sd, margin_unc=nu_unc)
            else:
                status, message = Status.QP_NOT_CONVERGED, sol.status
        else:
            status, message, iters, secs = Status.ROWS_NOT_FINITE, "", 0, 0.0
        t0 = time.perf_counter()
        u, finite = self.brake(inp.x, inp.alpha, u_nom)
        status |= Status.FALLBACK if finite else Status.FALLBACK | Status.BRAKE_NOT_FINITE
        secs += time.perf_counter() - t0
        with np.errstate(all="ignore"):  # rows that overflowed are logged as they are
            residual = A @ u - b
        zeros = np.zeros(m)
        return StepResult(u=u, u_nom=u_nom, slack=zeros, residual=residual, h=h, delta=delta, rows_A=A, rows_b=b,
                          status=status, message=message, iterations=iters, solve_time_s=secs, margin_sd=zeros, margin_unc=zeros)

    def brake(self, x, alpha, u_nom, fraction: float = 1.0) -> tuple[np.ndarray, bool]:
        """The fallback input (nu,): computed torque to the current position, compensated and
        clipped to the box, u_A = u_A,nom; and whether it was finite (zero torque if not). With
        ``fraction`` < 1 it brakes at that fraction of its rate (q_d = q, qd_d = (1 - fraction) qd):
        0 is the hold input, which commands no acceleration."""
        n = self.n
        u = np.zeros(self.nu)
        with np.errstate(over="ignore", invalid="ignore"):
            tau = self._tau_nominal(x, alpha, x[:n], (1.0 - fraction) * x[n : 2 * n], np.zeros(n))
            limit = self.tau_r_max(alpha)
            tau = np.where(np.isinf(tau) & np.isfinite(limit), np.sign(tau) * limit, tau)
        finite = bool(np.all(np.isfinite(tau)))
        if finite:
            u[:n] = self._clip(tau, alpha)
        u[n] = u_nom[n] if math.isfinite(u_nom[n]) else 0.0
        return u, finite
