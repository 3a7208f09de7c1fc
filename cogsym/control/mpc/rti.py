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

The QP's data are one generated C Function of (w_bar, P), compiled once per (model, parameters, N)
and cached by content hash, and a sample is one call from Python to (w_bar + dw, the largest
violation of the linearised constraints at dw), by ``mpc.rti_qp_solver``:

* "riccati" (the default): the data per stage, dense (:meth:`RtiMpc.stage_data`: A_k, B_k, c_k,
  D_k, S_k), and cogsym's stage-wise interior point (cogsym_ocp_qp.h, a Riccati recursion per
  Newton step), both inside one C call (:class:`~cogsym.control.mpc.stage_qp.RtiKernel`);
* "qrqp", "daqp", "osqp", "piqp": the data as one sparse QP (:meth:`RtiMpc.qp_data`) through a
  CasADi ``conic`` plugin, both inside one MX Function.

``python examples/bench_scaling.py --rti-qp-solvers riccati qrqp daqp osqp piqp`` times each (the
default is the fastest it measured on the 2-link arm and the Panda). A QP answer whose violation
exceeds :data:`QP_FEASIBILITY_TOL` (an infeasible linearisation, or a solver stopped at an infeasible
iterate) is a failed solve; a feasible iterate of a conic plugin stopped at its iteration cap is
taken as it is, while the interior point's answer counts only when it converged.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import casadi as cs
import numpy as np

from cogsym.compile.builds import ensure_shared_library
from cogsym.compile.toolchain import Toolchain
from cogsym.control.mpc.problem import MpcProblem
from cogsym.control.mpc.solver import ORACLE_TOOLCHAIN, MpcSolution
from cogsym.control.mpc.stage_qp import RtiKernel
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import BuildError, ParameterError
from cogsym.symbolic.model import Model

#: the QP solvers of the RTI: cogsym's stage-wise interior point ("riccati",
#: cogsym.control.mpc.stage_qp) and the CasADi conic plugins it accepts inside its step Function
#: (CasADi 3.8.2's hpipm plugin, which would use the QP's optimal-control structure, crashes when
#: called inside an MX Function)
QP_SOLVERS = ("qrqp", "riccati", "daqp", "osqp", "piqp")
#: the stage-wise interior point's stopping tolerance (absolute, on each KKT residual). The costs'
#: weights go down to HESSIAN_REGULARISATION, so a stationarity residual r leaves the answer up to
#: r / 1e-6 off the optimum: at 1e-10 the steps agree with qrqp's within the 1e-4 N m that
#: tests/test_mpc.py holds them to
RICCATI_TOL = 1e-10
#: the second half of the stages' data is evaluated on a thread of its own when it has more
#: instructions than this: a thread's start and join cost tens of microseconds, which only a large
#: arm's data (the Panda's at N = 20: 800k) repays
THREADED_DATA_INSTRUCTIONS = 200_000
#: the stage-wise interior point's iteration cap (RtiKernel's, and the export's: cogsym.control.mpc.rti_export)
RICCATI_MAX_ITER = 50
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
    returns an :class:`~cogsym.control.mpc.solver.MpcSolution` (``iterations`` is 1: one QP). With
    ``compiled=False`` nothing is compiled: the object holds the generated C (``source``, its Functions
    ``functions`` split at stage ``half``) and the Hessian, which :mod:`cogsym.control.mpc.rti_export`
    exports, and does not solve."""

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting | None = None,
                 qp_solver: str | None = None, *, build_dir: str | Path | None = None,
                 toolchain: Toolchain | None = None, compiled: bool = True):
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
        riccati = self.solver_name == "riccati"
        if riccati:  # the stages in two halves, which the kernel evaluates side by side
            lib_name, half = f"{name}_stages", (self.N + 1) // 2
            functions = [self.stage_data(f"{lib_name}_{i}", a, b) for i, (a, b) in enumerate(((0, half), (half, self.N)))]
        else:
            lib_name, functions = name, [self.qp_data(name)]
        cg = cs.CodeGenerator(f"{lib_name}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        src = cg.dump()
        if "#error" in src:
            raise BuildError(f"CasADi could not generate the RTI functions of {model.name!r}")
        self.functions, self.half, self.source = functions, (half if riccati else None), src
        self.H = self.hessian()
        if not compiled:  # the C alone, for an export (cogsym.control.mpc.rti_export)
            self.build_s = time.perf_counter() - t0
            return
        self.library = ensure_shared_library(lib_name, {f"{lib_name}.c": src}, build_dir, toolchain or ORACLE_TOOLCHAIN)
        if riccati:
            second = self.problem.stages.stage_jac.n_instructions() * (self.N - half)
            threads = 2 if second > THREADED_DATA_INSTRUCTIONS and (os.cpu_count() or 1) > 1 else 1
            self.kernel = RtiKernel(self.N, self.nx, self.nu, self.m, pb.npar, self.library.path,
                                    [f.name() for f in functions], half, self.hessian_blocks(), threads=threads,
                                    max_iter=RICCATI_MAX_ITER, tol=RICCATI_TOL, build_dir=build_dir)
            self.step_function = self._riccati_step
        else:
            self.data = cs.external(name, str(self.library.path))
            self.step_function = self.step(_qp_options(self.solver_name))
        self.build_s = time.perf_counter() - t0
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

    def stage_data(self, name: str, first: int, last: int) -> cs.Function:
        """(w, P) -> the stage-wise QP's data of stages first .. last - 1, dense, stage after stage
        (cogsym.control.mpc.stage_qp's layout): the gaps c_k = F(x_k, u_k) - x_k+1 (nx per stage),
        A_k = dF_k/dx (nx, nx per stage), B_k = dF_k/du (nx, nu per stage), the safety rows S_k (m per
        stage), D_k = dS_k/dw_k (m, nx + nu per stage) and the cost gradient (the terminal's with the
        last stage)."""
        pb, st, N = self.problem, self.problem.stages, self.N
        w, P = pb.symbols()
        X, U, pk, pN = pb.split(w, P)
        c, A, B, S, D, grad = [], [], [], [], [], []
        for k in range(first, last):
            x_next, safety, dF, dS = st.stage_jac(X[k], U[k], pk[k])
            c.append(x_next - X[k + 1])
            A.append(dF[:, : self.nx])
            B.append(dF[:, self.nx :])
            S.append(safety)
            D.append(dS)
            grad.append(st.stage_grad(X[k], U[k], pk[k]))
        if last == N:
            grad.append(st.terminal_grad(X[N], pN))
        outs = [cs.densify(cs.horzcat(*v)) for v in (c, A, B, S, D)] + [cs.densify(cs.vertcat(*grad))]
        return cs.Function(name, [w, P], outs, ["w", "p"], ["c", "A", "B", "S", "D", "grad"])

    def hessian_blocks(self) -> np.ndarray:
        """:meth:`hessian`'s diagonal blocks, column-major, stage after stage (N of nx + nu, then nx)."""
        H = np.array(cs.densify(self.H))
        nz, blocks = self.nx + self.nu, []
        for k in range(self.N + 1):
            n = nz if k < self.N else self.nx
            block = H[k * nz : k * nz + n, k * nz : k * nz + n]
            off = H[k * nz : k * nz + n].copy()
            off[:, k * nz : k * nz + n] = 0.0
            if np.any(off):
                raise BuildError("internal: the RTI's Hessian couples two stages; the stage-wise QP needs it block diagonal")
            blocks.append(block.ravel(order="F"))
        return np.concatenate(blocks)

    def _riccati_step(self, w_bar, P, lbw, ubw) -> tuple[np.ndarray, float]:
        """:meth:`step`'s (w_bar + dw, violation) by the stage-wise interior point, in one C call
        (:class:`~cogsym.control.mpc.stage_qp.RtiKernel`): the QP in dw with the dynamics
        dx_k+1 = A_k dx_k + B_k du_k + c_k, the rows S_k + D_k dw_k >= 0 and the bounds
        lbw - w_bar <= dw <= ubw - w_bar (dx_0 = 0). A QP it does not solve has violation inf."""
        w, worst, _ = self.kernel.step(w_bar, P, lbw, ubw)
        return w, worst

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
        return pb.shifted(self._w_prev, x, shift)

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
        # the next sample starts from here: the QP's answer, or (a failed QP) the point it was
        # linearised at, unless that is not finite (a state that was not): then cold
        self._w_prev = w if ok else (w_bar if np.all(np.isfinite(w_bar)) else None)
        message = "solved" if ok else f"QP answer violates its constraints by {worst:.1e}"
        return MpcSolution(w[nx : nx + nu], ok, message, 1, time.perf_counter() - t0, False)

    def objective(self, w: np.ndarray, alpha, c_task, f_int, ref) -> float:
        """The NLP's objective at w (to compare with the converged MPC's)."""
        return float(self._nlp_f(w, self.problem.parameters(alpha, c_task, f_int, ref)))

    def violation(self, w: np.ndarray, alpha, c_task, f_int, ref) -> float:
        """The NLP's largest constraint violation at w: max |gap|, max(0, -safety row)."""
        pb = self.problem
        return pb.violation(np.array(self._nlp_g(w, pb.parameters(alpha, c_task, f_int, ref))).ravel())
