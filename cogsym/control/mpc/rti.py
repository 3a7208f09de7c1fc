"""The MPC of (15) by real-time iteration: one Gauss-Newton SQP step per sample.

The NLP is today's (:class:`~cogsym.control.mpc.problem.MpcProblem`: the same transcription,
costs, tightened obstacle and discrete-time CBF rows). At each sample, from the previous
solution shifted by one stage with its first state set to the measured x (w_bar), one QP in the
step dw is solved and w_bar + dw is both the applied input's source and the next warm start:

    min  1/2 dw' H dw + grad f(w_bar)' dw
    s.t. F(x_k, u_k) - x_k+1 + dF_k dw_k - dx_k+1 = 0        (the gaps, linearised; k = 0 .. N-1)
         S_k(w_bar_k) + dS_k dw_k >= 0                         (the safety rows, linearised)
         lbw - w_bar <= dw <= ubw - w_bar                      (torque bounds; dx_0 = 0)

with dF_k, dS_k the stage Jacobians of ``stage_jac`` and H the Gauss-Newton Hessian: the costs of
(15) are sums of squares of affine functions of w, so H is their exact, constant Hessian, and the
curvature of the dynamics and of the safety rows is left out (as RTI schemes do). The linearised
gaps and rows hold at the QP's solution; the nonlinear ones are met only to first order, which
:meth:`RtiMpc.violation` measures against the converged MPC (``examples/bench_scaling.py``).

The QP data (gaps, rows, their Jacobian in stage order, the cost gradient) are one generated C
Function of (w_bar, P), compiled once per (model, parameters, N) and cached by content hash. One
MX Function, the step, takes (w_bar, P, lbw, ubw) through that data and a CasADi ``conic`` plugin
(``mpc.rti_qp_solver``: "qrqp", CasADi's own sparse active-set solver, by default, the fastest of
those that take it on the 2-link arm and the Panda: ``python examples/bench_scaling.py
--rti-qp-solvers qrqp daqp osqp piqp`` times each) to (w_bar + dw, the largest violation of the
linearised constraints at dw), so that a sample costs one call from Python. A QP answer whose violation exceeds :data:`QP_FEASIBILITY_TOL`
(an infeasible linearisation, or a solver stopped at an infeasible iterate) is a failed solve; a
feasible iterate of a solver stopped at its iteration cap is taken as it is.
"""

from __future__ import annotations

import time
from pathlib import Path

import casadi as cs
import numpy as np

from cogsym.compile.builds import ensure_shared_library
from cogsym.compile.toolchain import Toolchain
from cogsym.control.mpc.problem import MpcProblem
from cogsym.control.mpc.solver import ORACLE_TOOLCHAIN, MpcSolution
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import BuildError, ParameterError
from cogsym.symbolic.model import Model

#: the conic plugins RTI accepts inside its step Function (CasADi 3.8.2's hpipm plugin, which would
#: use the QP's optimal-control structure, crashes when called inside an MX Function)
QP_SOLVERS = ("qrqp", "daqp", "osqp", "piqp")
#: a QP solution whose linearised constraints are violated by more than this (relative to
#: max(1, |bound|)) is not taken: the step falls back as a failed solve does
QP_FEASIBILITY_TOL = 1e-6
#: added to the Hessian's diagonal: the costs leave T (and A when w_A = 0) unweighted, so H is only
#: semidefinite, which the dense active-set solver (daqp) cannot factor; the dynamics fix those states,
#: and against the costs' weights of 1e-5 .. 1e2 the term leaves the iterated RTI at the converged
#: MPC's input (tests/test_mpc.py holds them to 1e-3)
HESSIAN_REGULARISATION = 1e-6


def _qp_options(solver: str) -> dict:
    """The conic plugin's options: no exception on failure (the step checks the answer), quiet."""
    common = {"error_on_fail": False}
    if solver == "osqp":
        return common | {"osqp": {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000,
                                  "polish": True}, "warm_start_primal": True}
    if solver == "qrqp":
        return common | {"print_iter": False, "print_header": False, "print_info": False, "max_iter": 200}
    return common


class RtiMpc:
    """Real-time iteration of the MPC of (15) for one model and parameter set (module docstring).

    ``solve(x, alpha, c_task, f_int, ref)`` has :class:`~cogsym.control.mpc.solver.Mpc`'s form and
    returns an :class:`~cogsym.control.mpc.solver.MpcSolution` (``iterations`` is 1: one QP)."""

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting | None = None,
                 qp_solver: str | None = None, *, build_dir: str | Path | None = None,
                 toolchain: Toolchain | None = None):
        mp = params.mpc
        self.solver_name = qp_solver or mp.rti_qp_solver
        if self.solver_name not in QP_SOLVERS:
            raise ParameterError(f"mpc.rti_qp_solver = {self.solver_name!r}: expected one of {', '.join(QP_SOLVERS)}")
        self.params = params
        self.problem = pb = MpcProblem(model, params, transcription or MultipleShooting(int(mp.horizon), mp.dt_s))
        self.tr, self.margin = pb.tr, pb.margin
        self.nx, self.nu, self.N, self.m = pb.nx, pb.nu, pb.N, pb.m
        t0 = time.perf_counter()
        name = f"{model.name}_mpc_rti_N{self.N}"
        data = self.qp_data(name)
        cg = cs.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(data)
        src = cg.dump()
        if "#error" in src:
            raise BuildError(f"CasADi could not generate the RTI functions of {model.name!r}")
        self.library = ensure_shared_library(name, {f"{name}.c": src}, build_dir, toolchain or ORACLE_TOOLCHAIN)
        self.data = cs.external(name, str(self.library.path))
        self.build_s = time.perf_counter() - t0
        self.H = self.hessian()
        self.step_function = self.step(_qp_options(self.solver_name))
        w_s, P_s = pb.symbols()
        nlp = pb.nlp(w_s, P_s)
        self._nlp_g = cs.Function("g", [w_s, P_s], [nlp["g"]])
        self._nlp_f = cs.Function("f", [w_s, P_s], [nlp["f"]])
        self.reset()

    def qp_data(self, name: str) -> cs.Function:
        """(w, P) -> (r, J, grad): per stage the gap F(x_k, u_k) - x_k+1 and the safety rows S_k, in
        g's order; their Jacobian J = [[dF_k, -I], [dS_k, 0]] in stage order; the cost gradient."""
        pb, st, nx, nu, N, m = self.problem, self.problem.stages, self.nx, self.nu, self.N, self.m
        w, P = pb.symbols()
        X, U, pk, pN = pb.split(w, P)
        r, rows, grad = [], [], []
        for k in range(N):
            x_next, safety, dF, dS = st.stage_jac(X[k], U[k], pk[k])
            r += [x_next - X[k + 1], safety]
            col = k * (nx + nu)
            rows.append(cs.horzcat(cs.MX(nx + m, col), cs.vertcat(dF, dS), cs.vertcat(-cs.MX.eye(nx), cs.MX(m, nx)),
                                   cs.MX(nx + m, pb.nw - col - (nx + nu) - nx)))
            grad.append(st.stage_grad(X[k], U[k], pk[k]))
        grad.append(st.terminal_grad(X[N], pN))
        return cs.Function(name, [w, P], [cs.vertcat(*r), cs.vertcat(*rows), cs.vertcat(*grad)],
                           ["w", "p"], ["r", "J", "grad"])

    def step(self, options: dict) -> cs.Function:
        """(w_bar, P, lbw, ubw) -> (w_bar + dw, the largest violation of the QP's constraints at dw,
        relative to 1 + |bound|)."""
        pb = self.problem
        w_bar, P = pb.symbols()
        lbw, ubw = cs.MX.sym("lbw", pb.nw), cs.MX.sym("ubw", pb.nw)
        r, J, grad = self.data(w_bar, P)
        gap = cs.DM(np.tile(np.r_[np.ones(self.nx), np.zeros(self.m)], self.N))
        lba, uba = -r, cs.if_else(gap, -r, cs.inf)
        qp = cs.conic(f"{self.data.name()}_qp", self.solver_name, {"h": self.H.sparsity(), "a": J.sparsity()}, options)
        dw = qp(h=self.H, g=grad, a=J, lba=lba, uba=uba, lbx=lbw - w_bar, ubx=ubw - w_bar)["x"]
        Jdw = cs.mtimes(J, dw)
        scale_a, scale_x = 1 + cs.fabs(r), 1 + cs.fabs(w_bar)
        worst = cs.mmax(cs.vertcat((lba - Jdw) / scale_a, gap * (Jdw - lba) / scale_a,
                                   (lbw - w_bar - dw) / scale_x, (dw - ubw + w_bar) / scale_x))
        return cs.Function(f"{self.data.name()}_step", [w_bar, P, lbw, ubw], [w_bar + dw, worst],
                           ["w_bar", "p", "lbw", "ubw"], ["w", "violation"])

    def hessian(self) -> cs.DM:
        """The Gauss-Newton Hessian of the costs (constant: they are sums of squares of affine terms),
        plus :data:`HESSIAN_REGULARISATION` on its diagonal."""
        pb, st = self.problem, self.problem.stages
        w, P = pb.symbols()
        X, U, pk, pN = pb.split(w, P)
        zeros_l, zeros_m = cs.MX.zeros(self.nx), cs.MX.zeros(self.m)
        blocks = [st.stage_hess(X[k], U[k], pk[k], 1.0, zeros_l, zeros_m) for k in range(self.N)]
        blocks.append(st.terminal_hess(X[self.N], pN, 1.0))
        H = cs.Function("H", [w, P], [cs.diagcat(*blocks)])(np.zeros(pb.nw), np.zeros(pb.npar))
        return cs.DM(cs.sparsify(H)) + HESSIAN_REGULARISATION * cs.DM.eye(pb.nw)

    def reset(self) -> None:
        """Forget the warm start: the next solve linearises at x held over the horizon, u = 0."""
        self._w_prev: np.ndarray | None = None

    @property
    def warm_start(self) -> np.ndarray | None:
        return None if self._w_prev is None else self._w_prev.copy()

    def set_warm_start(self, w: np.ndarray) -> None:
        self._w_prev = np.asarray(w, dtype=float).copy()

    def linearisation_point(self, x: np.ndarray, shift: bool = True) -> np.ndarray:
        """w_bar: the previous solution shifted by one stage (its last stage repeated; ``shift=False``:
        not shifted), x_0 = x; or x held over the horizon with u = 0 before the first solve."""
        pb = self.problem
        if self._w_prev is None:
            return pb.cold_start(x)
        if shift:
            return pb.shifted(self._w_prev, x)
        w = self._w_prev.copy()
        w[: self.nx] = x
        return w

    def solve(self, x: np.ndarray, alpha: float, c_task: float, f_int: float, ref: np.ndarray, *,
              shift: bool = True) -> MpcSolution:
        """One RTI step from state ``x`` with reference ``ref`` (2n, N+1) = [q_d; qd_d] per stage
        (``shift=False``: linearised at the last solution itself, so that repeated calls at one state
        are the SQP's iterations)."""
        t0 = time.perf_counter()
        pb, nx, nu = self.problem, self.nx, self.nu
        x = np.asarray(x, float)
        w_bar = self.linearisation_point(x, shift)
        P = pb.parameters(alpha, c_task, f_int, ref)
        lbw, ubw = pb.bounds(x, alpha)
        w, worst = self.step_function(w_bar, P, lbw, ubw)
        w, worst = np.array(w).ravel(), float(worst)
        ok = worst <= QP_FEASIBILITY_TOL and bool(np.all(np.isfinite(w)))
        # the next sample shifts from here: the QP's answer, or (a failed QP) the point it was
        # linearised at, so that the warm start stays one stage behind whichever it is
        self._w_prev = w if ok else w_bar
        message = "solved" if ok else f"QP answer violates its constraints by {worst:.1e}"
        return MpcSolution(w[nx : nx + nu], ok, message, 1, time.perf_counter() - t0, False)

    def objective(self, w: np.ndarray, alpha, c_task, f_int, ref) -> float:
        """The NLP's objective at w (to compare with the converged MPC's)."""
        return float(self._nlp_f(w, self.problem.parameters(alpha, c_task, f_int, ref)))

    def violation(self, w: np.ndarray, alpha, c_task, f_int, ref) -> float:
        """The NLP's largest constraint violation at w: max |gap|, max(0, -safety row)."""
        pb = self.problem
        return pb.violation(np.array(self._nlp_g(w, pb.parameters(alpha, c_task, f_int, ref))).ravel())
