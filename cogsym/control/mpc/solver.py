"""Receding-horizon MPC of the paper's optimal-control problem (15), for comparison.

Built from the same declarations as the CBF-QP: the model's ``xdot`` Function
(the augmented system with tau_h = 0, i.e. the human torque is unknown to the
MPC), its barrier expressions h(x) and its parameters. Per solve, with the
authority, C(t) and F_int(t) held at their current values over the horizon::

    min  sum_{k=0}^{N-1} w_q ||q_k - q_d,k||^2 + w_qd ||qd_k - qd_d,k||^2 + w_tau ||tau_k||^2
                         + w_uA u_A,k^2 + w_A (A_k - A_d)^2   + (the same state terms at k = N)
    s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k)   (the transcription: RK4 multiple shooting),
         |tau_k| <= tau_max,
         safety, one of
           "state": h_i(x_{k+1}) >= 0                               for every barrier i,
           "dcbf":  h_i(x_{k+1}) >= (1 - gamma) h_i(x_k)             (discrete-time CBF)

with x_{k+1} substituted by F(x_k, u_k) so that every constraint is stage-wise
(fatrop's structure). The obstacle barriers use a tightened radius
d_safe + e_p, e_p = 1/2 a_d T^2: a_d bounds the end-effector acceleration the
human can cause, sigma_max(J(q) M(q)^-1) (1 - eps) tau_h,max maximised over the
configurations (:func:`obstacle_tightening`), and T = ``mpc.tightening_time_s`` is
how long that acceleration is allowed to act unobserved (the MPC re-plans every sample, so T of
a few samples covers the prediction error between re-plans; it is not a tube
over the whole horizon).

The solver does not differentiate the NLP itself: every function nlpsol evaluates
(its "oracle": objective, constraints, their gradient and Jacobian, the Hessian of
the Lagrangian) is assembled stage by stage from SX Functions of one stage
(:class:`StageFunctions`, :meth:`Mpc._oracle`), generated as one C file, compiled
once per (model, parameters, solver, N) and cached by content hash; passing
``casadi.external("nlp", lib)`` as the NLP makes nlpsol load each of them from the
library by name. ``Mpc.reference`` is the same NLP with CasADi's own automatic
derivatives, interpreted: the tests hold the compiled oracle against it.

The solution is warm-started from the previous one shifted by one stage; a failed
warm start is retried once from the cold start (:meth:`Mpc.solve`). A step whose
solve fails, or takes longer than ``mpc.time_budget_s``, is replaced by the CBF-QP
(the proposed method's controller) and flagged ``fallback``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import casadi as cs
import numpy as np

from cogsym.compile.builds import ensure_shared_library
from cogsym.compile.toolchain import Toolchain
from cogsym.control.mpc.problem import StageFunctions
from cogsym.control.mpc.tightening import obstacle_tightening
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import BuildError, ParameterError
from cogsym.symbolic.model import Model

SOLVERS = ("fatrop", "ipopt")
# The oracle is straight-line code of tens of thousands of operations, on which gcc
# -O2 spends ~60% more compile time than -O1 for solves 0-5% faster (python
# examples/bench_mpc.py builds and times both): -O1 gets an edited model's MPC ready sooner
ORACLE_TOOLCHAIN = Toolchain().at_optimisation("1")


class Mpc:
    """The NLP of (15) for one model and parameter set, solved with ``nlpsol``."""

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting | None = None,
                 solver: str | None = None, *, compiled: bool = True, build_dir: str | Path = "generated",
                 toolchain: Toolchain | None = None):
        mp = params.mpc
        self.solver_name = solver or mp.solver
        if self.solver_name not in SOLVERS:
            raise ParameterError(f"mpc.solver = {self.solver_name!r}: expected one of {', '.join(SOLVERS)}")
        self.tr = transcription or MultipleShooting(int(mp.horizon), mp.dt_s)
        self.model, self.params = model, params
        sys = model.system
        n, nx, nu, N = sys.n, sys.nx, sys.nu, self.tr.N
        F = self.tr.step_function(model)
        self.margin = obstacle_tightening(model, params, mp.tightening_time_s)
        hfun = self._barrier_function(model, params, self.margin)
        tau_max = params.control.tau_r_max_Nm if math.isfinite(params.control.tau_r_max_Nm) else mp.tau_max_Nm

        # one stage: (x_k, u_k, [alpha, C, F_int, q_d,k, qd_d,k]) -> (x_k+1, stage cost, safety rows)
        xs, us = cs.SX.sym("x", nx), cs.SX.sym("u", nu)
        ps = cs.SX.sym("p", 3 + 2 * n)
        alpha, c, fi, rq, rqd = ps[0], ps[1], ps[2], ps[3 : 3 + n], ps[3 + n :]
        A_d = params.cognitive.A_d

        def state_cost(x, q_d, qd_d):
            return (mp.w_q * cs.sumsqr(x[:n] - q_d) + mp.w_qd * cs.sumsqr(x[n : 2 * n] - qd_d)
                    + mp.w_A * (x[2 * n] - A_d) ** 2)

        xn = F(xs, us, alpha, c, fi)
        hk, hn = hfun(xs), hfun(xn)
        safety = hn if mp.safety_form == "state" else hn - (1 - mp.gamma) * hk
        cost = state_cost(xs, rq, rqd) + mp.w_tau * cs.sumsqr(us[:n]) + mp.w_uA * us[n] ** 2
        m = safety.shape[0]
        pt = cs.SX.sym("p", 2 * n)
        self.stages = StageFunctions.declare(f"{model.name}_mpc", xs, us, ps, xn, cost, safety,
                                              pt, state_cost(xs, pt[:n], pt[n:]))
        self.nx, self.nu, self.n, self.N, self.m = nx, nu, n, N, m

        # decision variables in stage order [x0, u0, x1, u1, ..., x_N] (fatrop's structure),
        # constraints per stage [x_k+1 - F(x_k, u_k); safety_k], x0 pinned by its bounds
        inf = np.inf
        lbw, ubw = [], []
        for _ in range(N):
            lbw += [-inf] * nx + [-tau_max] * n + [-inf]
            ubw += [inf] * nx + [tau_max] * n + [inf]
        lbw += [-inf] * nx
        ubw += [inf] * nx
        self.lbw, self.ubw = np.array(lbw, float), np.array(ubw, float)
        self.lbg = np.array(([0.0] * nx + [0.0] * m) * N, float)
        self.ubg = np.array(([0.0] * nx + [inf] * m) * N, float)
        self._lbg, self._ubg = cs.DM(self.lbg), cs.DM(self.ubg)
        eq = ([True] * nx + [False] * m) * N
        self.nw, self.npar = (nx + nu) * N + nx, 3 + 2 * n * (N + 1)

        def options(mu_init: float) -> dict:
            common = {"print_time": False, "calc_lam_p": False}
            if self.solver_name == "fatrop":
                return common | {"structure_detection": "auto", "equality": eq,
                                 "fatrop": {"print_level": 0, "max_iter": int(mp.max_iter), "tol": mp.tol,
                                            "mu_init": mu_init}}
            return common | {"ipopt": {"print_level": 0, "max_iter": int(mp.max_iter), "sb": "yes", "tol": mp.tol,
                                       "mu_init": mu_init, "warm_start_init_point": "yes"}}

        name = f"{model.name}_mpc"
        # CasADi's own NLP derivatives (MX automatic differentiation through the stage calls),
        # interpreted: the reference the compiled oracle is tested against, and the solver
        # when compiled=False
        nlp = self._nlp(*self._symbols())
        self.reference = cs.nlpsol(name, self.solver_name, nlp, options(mp.mu_init))
        self.library = None
        self.toolchain = toolchain or ORACLE_TOOLCHAIN
        if compiled:
            self.library = ensure_shared_library(*self.oracle_source(), build_dir, self.toolchain)
            nlp = cs.external("nlp", str(self.library.path))
            self.solver = cs.nlpsol(name, self.solver_name, nlp, options(mp.mu_init))
        else:
            self.solver = self.reference
        # the same NLP for cold starts, from the solvers' usual initial barrier parameter
        self.cold_solver = cs.nlpsol(f"{name}_cold", self.solver_name, nlp, options(mp.mu_init_cold))
        self.last_stats: dict = {}
        self._out = {name: i for i, name in enumerate(self.solver.name_out())}
        self._g = self.solver.get_function("nlp_g")
        self.w_prev: np.ndarray | None = None
        self.lam_prev: np.ndarray | None = None

    def _symbols(self) -> tuple[cs.MX, cs.MX]:
        return cs.MX.sym("x", self.nw), cs.MX.sym("p", self.npar)

    def _split(self, w: cs.MX, P: cs.MX):
        """Stage views of the decision vector w and the parameter vector P = [alpha, C, F_int, vec(ref)]."""
        nx, nu, N = self.nx, self.nu, self.N
        X = [w[k * (nx + nu) : k * (nx + nu) + nx] for k in range(N + 1)]
        U = [w[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(N)]
        ref = cs.reshape(P[3:], 2 * self.n, N + 1)
        stage_p = [cs.vertcat(P[:3], ref[:, k]) for k in range(N)]
        return X, U, stage_p, ref[:, N]

    def _nlp(self, w: cs.MX, P: cs.MX) -> dict:
        """The NLP of (15) as nlpsol's dict: f = sum of stage costs + terminal cost, g per stage."""
        X, U, pk, pN = self._split(w, P)
        J, g = 0, []
        for k in range(self.N):
            x_next, cost, safety = self.stages.stage(X[k], U[k], pk[k])
            J += cost
            g += [X[k + 1] - x_next, safety]
        J += self.stages.terminal(X[self.N], pN)
        return {"x": w, "p": P, "f": J, "g": cs.vertcat(*g)}

    def _oracle(self) -> list[cs.Function]:
        """The functions nlpsol evaluates (its "oracle"), assembled stage by stage.

        With gamma = lam_f f + lam_g' g the Lagrangian, per stage k (w_k = (x_k, u_k)):

            d g / d w   rows of stage k:   [ -dF/dw_k    I ]     (x_k+1 - F(x_k, u_k))
                                           [  dS/dw_k    0 ]     (safety rows S_k)
            grad gamma  = lam_f grad f + (dg/dw)' lam_g
            hess gamma  = blockdiag_k( d^2/dw_k^2 [lam_f cost_k - lambda_k' F_k + mu_k' S_k] , lam_f d^2 V_N )

        with (lambda_k, mu_k) the entries of lam_g for stage k. The Hessian is one stage
        function (an SX Hessian of the scalar stage Lagrangian) per stage instead of CasADi's
        Jacobian of the reverse derivative of the stage call, which also differentiates with
        respect to the parameters and the seeds. Any oracle function whose outputs are not
        among these (nlpsol's ``nlp_grad``, which needs d gamma / dp) is CasADi's own.
        """
        nx, nu, N, m, st = self.nx, self.nu, self.N, self.m, self.stages
        w, P = self._symbols()
        lam_f, lam_g = cs.MX.sym("lam_f"), cs.MX.sym("lam_g", N * (nx + m))
        X, U, pk, pN = self._split(w, P)
        grad_f, jac_rows, hess = [], [], []
        for k in range(N):
            dF, dS = st.stage_jac(X[k], U[k], pk[k])
            lam, mu = lam_g[k * (nx + m) : k * (nx + m) + nx], lam_g[k * (nx + m) + nx : (k + 1) * (nx + m)]
            col = k * (nx + nu)
            jac_rows.append(cs.horzcat(cs.MX(nx + m, col), cs.vertcat(-dF, dS),
                                       cs.vertcat(cs.MX.eye(nx), cs.MX(m, nx)),
                                       cs.MX(nx + m, self.nw - col - (nx + nu) - nx)))
            grad_f.append(st.stage_grad(X[k], U[k], pk[k]))
            hess.append(st.stage_hess(X[k], U[k], pk[k], lam_f, lam, mu))
        grad_f.append(st.terminal_grad(X[N], pN))
        hess.append(st.terminal_hess(X[N], pN, lam_f))
        nlp = self._nlp(w, P)
        jac = cs.vertcat(*jac_rows)
        H = cs.diagcat(*hess)
        grad_f = cs.vertcat(*grad_f)
        outputs = {"f": nlp["f"], "g": nlp["g"], "grad_f_x": grad_f, "jac_g_x": jac,
                   "grad_gamma_x": lam_f * grad_f + cs.mtimes(jac.T, lam_g),
                   "hess_gamma_x_x": H, "triu_hess_gamma_x_x": cs.triu(H)}
        inputs = {"x": w, "p": P, "lam_f": lam_f, "lam_g": lam_g}
        funs = [cs.Function("nlp", [w, P], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])]
        for fname in self.reference.get_function():
            ref = self.reference.get_function(fname)
            if all(o in outputs for o in ref.name_out()):
                funs.append(cs.Function(fname, [inputs[i] for i in ref.name_in()],
                                        [outputs[o] for o in ref.name_out()], ref.name_in(), ref.name_out()))
            else:
                funs.append(ref)
        return funs

    def oracle_source(self) -> tuple[str, dict[str, str]]:
        """The oracle (:meth:`_oracle`) as one generated C file: (library name, {file: source})."""
        name = f"{self.model.name}_mpc_{self.solver_name}_N{self.N}"
        cg = cs.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in self._oracle():
            cg.add(f)
        src = cg.dump()
        if "#error" in src:
            raise BuildError(f"CasADi could not generate the MPC functions of {self.model.name!r}")
        return name, {f"{name}.c": src}


    @staticmethod
    def _barrier_function(model: Model, params: Params, margin: float) -> cs.Function:
        """h(x) of every barrier, the obstacles with radius d_safe + margin."""
        sys = model.system
        hs = []
        d_safe = params.safety.d_safe_m
        for d in model.derived:
            if d.name.startswith("obs"):
                # h_tight = h + d_safe^2 - (d_safe + margin)^2
                hs.append(d.h + d_safe**2 - (d_safe + margin) ** 2)
            else:
                hs.append(d.h)
        return cs.Function(f"{model.name}_mpc_h", [sys.x], [cs.vertcat(*hs)])

    def solve(self, x: np.ndarray, alpha: float, c_task: float, f_int: float, ref: np.ndarray):
        """Solve from state ``x`` with reference ``ref`` (2n, N+1) = [q_d; qd_d] per stage.

        Warm-started from the previous solution shifted by one stage (barrier parameter
        ``mpc.mu_init``); if that solve fails, once more from the cold start (x held over the
        horizon, u = 0, ``mpc.mu_init_cold``), which is also the first solve's start: near a
        change of the active set (the end effector leaving the obstacle) a warm start with
        the small mu_init can stall where a cold start converges.

        A start whose constraint violation exceeds ``mpc.max_start_violation`` (or is not
        finite) is skipped: fatrop can stall inside its first iteration from such a start.

        Returns (u0, success, status text, iterations, wall seconds), iterations and wall
        time summed over both attempts.
        """
        nx, nu = self.nx, self.nu
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbw[:nx] = ubw[:nx] = x  # x_0 = x(t), pinned by its bounds (fatrop's structure)
        p = np.concatenate([[alpha, c_task, f_int], np.asarray(ref).ravel(order="F")])
        args = [None, cs.DM(p), cs.DM(lbw), cs.DM(ubw), self._lbg, self._ubg, cs.DM(), cs.DM()]
        cold = np.concatenate([np.concatenate([x, np.zeros(nu)])] * self.N + [x])
        if self.w_prev is None:
            starts = [("", cold, self.cold_solver)]
        else:
            stage = nx + nu
            warm = np.concatenate([self.w_prev[stage:-nx], self.w_prev[-nx - stage : -nx], self.w_prev[-nx:]])
            warm[:nx] = x
            starts = [("", warm, self.solver), ("cold restart: ", cold, self.cold_solver)]
        iterations, wall, status, ok, wopt = 0, 0.0, "", False, cold
        for label, w0, solver in starts:
            t0 = time.perf_counter()
            args[0] = cs.DM(w0)
            g = np.array(self._g.call(args[:2])[0].nonzeros())
            violation = float(np.max(np.concatenate([self.lbg - g, g - self.ubg, [0.0]])))  # NaN stays NaN
            if not violation <= self.params.mpc.max_start_violation:
                wall += time.perf_counter() - t0
                status = f"{label}unusable start (violation {violation:.1e})"
                continue
            args[7] = cs.DM(self.lam_prev) if solver is self.solver and self.lam_prev is not None \
                and self.solver_name == "ipopt" else cs.DM()
            # positional DM arguments: the keyword call's conversions cost ~0.1 ms per solve
            sol = solver.call(args)
            wall += time.perf_counter() - t0
            stats = self.last_stats = solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = label + str(stats.get("return_status", ""))
            wopt = np.array(sol[self._out["x"]]).ravel()
            ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(wopt)))
            if ok:
                self.w_prev = wopt
                self.lam_prev = np.array(sol[self._out["lam_g"]]).ravel()
                break
        return wopt[nx : nx + nu], ok, status, iterations, wall


