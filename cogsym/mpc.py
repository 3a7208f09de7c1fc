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
human can cause, sigma_max(J(q) M(q)^-1) (1 - eps) tau_h,max maximised over a grid
of configurations, and T = ``mpc.tightening_time_s`` is how long that
acceleration is allowed to act unobserved (the MPC re-plans every sample, so T of
a few samples covers the prediction error between re-plans; it is not a tube
over the whole horizon).

The solution is warm-started from the previous one shifted by one stage. A solve
that fails, or takes longer than ``mpc.time_budget_s``, is replaced by the CBF-QP
(the proposed method's controller) for that step and flagged ``fallback``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as cs
import numpy as np

from .compile import ensure_shared_library
from .controller import Controller, StepReport
from .errors import BuildError, ParameterError
from .model import Model
from .params import Params
from .runtime import LoadedModel

SOLVERS = ("fatrop", "ipopt")


@dataclass(frozen=True)
class MultipleShooting:
    """RK4 multiple shooting with N stages of length dt (a transcription you pass to :class:`Mpc`)."""

    N: int
    dt_s: float
    substeps: int = 1

    def step_function(self, model: Model) -> cs.Function:
        """F(x, u, alpha, c_task, f_int) -> x_next over one stage, tau_h = 0."""
        sys = model.system
        xdot = model.function("xdot")
        x, u = cs.SX.sym("x", sys.nx), cs.SX.sym("u", sys.nu)
        alpha, c, f = cs.SX.sym("alpha"), cs.SX.sym("c_task"), cs.SX.sym("f_int")
        zero = cs.SX.zeros(sys.n)
        h = self.dt_s / self.substeps
        xk = x
        for _ in range(self.substeps):
            k1 = xdot(xk, u, zero, alpha, c, f)
            k2 = xdot(xk + 0.5 * h * k1, u, zero, alpha, c, f)
            k3 = xdot(xk + 0.5 * h * k2, u, zero, alpha, c, f)
            k4 = xdot(xk + h * k3, u, zero, alpha, c, f)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return cs.Function(f"{model.name}_mpc_step", [x, u, alpha, c, f], [xk], ["x", "u", "alpha", "c_task", "f_int"], ["x_next"])


def obstacle_tightening(model: Model, params: Params, T: float, grid: int = 24) -> float:
    """e_p = 1/2 a_d T^2 with a_d = max_q sigma_max(J M^-1) (1 - eps) tau_h,max (see module docstring)."""
    n = model.system.n
    kin = model.function("kinematics")
    alpha_max = 1.0 - params.authority.eps
    qs = np.linspace(-np.pi, np.pi, grid)
    worst = 0.0
    for q in np.array(np.meshgrid(*([qs] * n))).reshape(n, -1).T:
        out = kin(np.concatenate([q, np.zeros(n + 2)]))
        J, M = np.array(out[1]), np.array(out[3])
        worst = max(worst, float(np.linalg.norm(J @ np.linalg.inv(M), 2)))
    a_d = worst * alpha_max * params.safety.tau_h_max_Nm
    return 0.5 * a_d * T**2


class Mpc:
    """The NLP of (15) for one model and parameter set, solved with ``nlpsol``."""

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting | None = None,
                 solver: str | None = None, *, compiled: bool = True, build_dir: str | Path = "generated"):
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
        stage = cs.Function(
            f"{model.name}_mpc_stage", [xs, us, ps],
            [xn, state_cost(xs, rq, rqd) + mp.w_tau * cs.sumsqr(us[:n]) + mp.w_uA * us[n] ** 2, safety],
            ["x", "u", "p"], ["x_next", "cost", "safety"],
        )
        pt = cs.SX.sym("p", 2 * n)
        terminal = cs.Function(f"{model.name}_mpc_terminal", [xs, pt], [state_cost(xs, pt[:n], pt[n:])],
                               ["x", "p"], ["cost"])
        self.stage_sx, self.terminal_sx = stage, terminal
        self.library = None
        if compiled:
            stage, terminal = self._compile(stage, terminal, build_dir)
        self.stage, self.terminal = stage, terminal

        m = safety.shape[0]
        x0p = cs.MX.sym("x0", nx)
        prm = cs.MX.sym("prm", 3)
        ref = cs.MX.sym("ref", 2 * n, N + 1)
        X = [cs.MX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [cs.MX.sym(f"u{k}", nu) for k in range(N)]
        J = 0
        g, lbg, ubg, eq = [], [], [], []
        w, lbw, ubw = [], [], []
        inf = np.inf
        for k in range(N):
            w += [X[k], U[k]]
            lbw += ([None] * nx if k == 0 else [-inf] * nx) + [-tau_max] * n + [-inf]
            ubw += ([None] * nx if k == 0 else [inf] * nx) + [tau_max] * n + [inf]
            xn_k, cost_k, safe_k = stage(X[k], U[k], cs.vertcat(prm, ref[:, k]))
            J += cost_k
            g += [X[k + 1] - xn_k, safe_k]
            lbg += [0.0] * nx + [0.0] * m
            ubg += [0.0] * nx + [inf] * m
            eq += [True] * nx + [False] * m
        w.append(X[N])
        lbw += [-inf] * nx
        ubw += [inf] * nx
        J += terminal(X[N], ref[:, N])
        P = cs.vertcat(x0p, prm, cs.vec(ref))
        nlp = {"x": cs.vertcat(*w), "p": P, "f": J, "g": cs.vertcat(*g)}
        self.nx, self.nu, self.n, self.N = nx, nu, n, N
        self.lbw_template = lbw
        self.ubw = np.array(ubw, float)
        self.lbg, self.ubg = np.array(lbg, float), np.array(ubg, float)
        common = {"print_time": False}
        if self.solver_name == "fatrop":
            opts = common | {"structure_detection": "auto", "equality": eq,
                             "fatrop": {"print_level": 0, "max_iter": int(mp.max_iter), "tol": mp.tol,
                                        "mu_init": mp.mu_init}}
        else:
            opts = common | {"ipopt": {"print_level": 0, "max_iter": int(mp.max_iter), "sb": "yes", "tol": mp.tol,
                                       "mu_init": mp.mu_init,
                                       "warm_start_init_point": "yes"}}
        self.solver = cs.nlpsol(f"{model.name}_mpc", self.solver_name, nlp, opts)
        self.w_prev: np.ndarray | None = None
        self.lam_prev: np.ndarray | None = None

    def _compile(self, stage: cs.Function, terminal: cs.Function, build_dir) -> tuple[cs.Function, cs.Function]:
        """Generate the stage and terminal Functions, their Jacobians, reverse derivatives and
        the Jacobians of those (CasADi's names jac_F, adj1_F, jac_adj1_F, which nlpsol uses for
        the constraint Jacobian and the Lagrangian Hessian) as C, compile them once (cached by
        content hash) and load them with ``casadi.external``:
        the NLP is assembled from N calls of one small compiled stage instead of one
        expanded, compiled NLP (which took minutes to build)."""
        name = f"{self.model.name}_mpc"
        cg = cs.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in (stage, terminal):
            adj = f.reverse(1)  # gradients of the Lagrangian; its Jacobian gives the Hessian
            for g in (f, f.jacobian(), adj, adj.jacobian()):
                cg.add(g)
        src = cg.dump()
        if "#error" in src:
            raise BuildError(f"CasADi could not generate the MPC functions of {self.model.name!r}")
        self.library = ensure_shared_library(name, {f"{name}.c": src}, build_dir)
        lib = str(self.library.path)
        return cs.external(stage.name(), lib), cs.external(terminal.name(), lib)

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

        Returns (u0, success, status text, iterations, wall seconds).
        """
        nx, nu = self.nx, self.nu
        lbw = np.array([np.nan if v is None else v for v in self.lbw_template], float)
        ubw = self.ubw.copy()
        lbw[:nx] = x
        ubw[:nx] = x
        if self.w_prev is None:
            w0 = np.concatenate([np.concatenate([x, np.zeros(nu)])] * self.N + [x])
        else:
            stage = nx + nu
            w0 = np.concatenate([self.w_prev[stage:-nx], self.w_prev[-nx - stage : -nx], self.w_prev[-nx:]])
            w0[:nx] = x
        p = np.concatenate([x, [alpha, c_task, f_int], np.asarray(ref).ravel(order="F")])
        t0 = time.perf_counter()
        args = dict(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg)
        if self.lam_prev is not None and self.solver_name == "ipopt":
            args["lam_g0"] = self.lam_prev
        sol = self.solver(**args)
        wall = time.perf_counter() - t0
        stats = self.solver.stats()
        ok = bool(stats.get("success", False))
        wopt = np.array(sol["x"]).ravel()
        if ok and np.all(np.isfinite(wopt)):
            self.w_prev = wopt
            self.lam_prev = np.array(sol["lam_g"]).ravel()
        return wopt[nx : nx + nu], ok and bool(np.all(np.isfinite(wopt))), str(stats.get("return_status", "")), \
            int(stats.get("iter_count", 0)), wall


class MpcController:
    """``method = "mpc"`` in the simulator: the MPC, with the CBF-QP as its fallback."""

    def __init__(self, loaded: LoadedModel, params: Params, tau_h_max: float, reference, *,
                 transcription: MultipleShooting | None = None, solver: str | None = None):
        build_dir = loaded.build.path.parent if loaded.build is not None else "generated"
        self.mpc = Mpc(loaded.model, params, transcription, solver, compiled=loaded.backend == "c", build_dir=build_dir)
        if abs(self.mpc.tr.dt_s - params.sim.dt_s) > 1e-12 and abs(
                self.mpc.tr.dt_s / params.sim.dt_s - round(self.mpc.tr.dt_s / params.sim.dt_s)) > 1e-9:
            raise ParameterError(f"mpc.dt_s = {self.mpc.tr.dt_s} must be a multiple of sim.dt_s = {params.sim.dt_s}")
        self.stride = int(round(self.mpc.tr.dt_s / params.sim.dt_s))
        self.ref = reference  # sampled at sim.dt_s, long enough for the horizon
        self.cbf = Controller(loaded, params, "proposed", tau_h_max)
        self.budget = params.mpc.time_budget_s

    def step(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d, *, k: int) -> StepReport:
        refs = (x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d)
        u_nom, A, b, h, delta = self.cbf.evaluate(*refs)  # logged with every step
        idx = np.minimum(k + self.stride * np.arange(self.mpc.N + 1), len(self.ref.q_d) - 1)
        ref = np.vstack([self.ref.q_d[idx].T, self.ref.qd_d[idx].T])
        u, ok, status, iters, wall = self.mpc.solve(np.asarray(x, float), float(alpha), float(c_task), float(f_int), ref)
        if ok and wall <= self.budget:
            return StepReport(u, u_nom, np.zeros(len(b)), A @ u - b, h, delta, A, b, status, iters, wall, False)
        why = status if not ok else f"over budget ({wall * 1e3:.1f} ms)"
        rep = self.cbf.step(*refs)  # the CBF-QP takes over this step
        return StepReport(rep.u, rep.u_nom, rep.slack, rep.residual, rep.h, rep.delta, rep.A, rep.b,
                          f"fallback: {why}"[:48], iters, wall + rep.solve_time_s, True)
