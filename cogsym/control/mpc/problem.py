"""The NLP of problem (15) for one model, parameters and transcription (no solver here).

Per solve, with the authority, C(t) and F_int(t) held at their current values over
the horizon::

    min  sum_{k=0}^{N-1} w_q ||q_k - q_d,k||^2 + w_qd ||qd_k - qd_d,k||^2 + w_tau ||tau_k||^2
                         + w_uA u_A,k^2 + w_A (A_k - A_d)^2   + (the same state terms at k = N)
    s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k)   (the transcription: RK4 multiple shooting),
         |tau_k| <= tau_max,
         safety, one of
           "state": h_i(x_{k+1}) >= 0                               for every barrier i,
           "dcbf":  h_i(x_{k+1}) >= (1 - gamma) h_i(x_k)             (discrete-time CBF)

with x_{k+1} substituted by F(x_k, u_k) so that every constraint is stage-wise
(fatrop's structure). Barriers of kind ``"obstacle"`` use the radius tightened by
:func:`~cogsym.control.mpc.tightening.obstacle_tightening`.

:class:`MpcProblem` holds the stage-wise SX Functions (:class:`StageFunctions`), the
bounds, the NLP as nlpsol's dict (:meth:`MpcProblem.nlp`) and its oracle assembled
stage by stage (:meth:`MpcProblem.oracle`, :meth:`MpcProblem.oracle_source`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from cogsym.control.mpc.tightening import obstacle_tightening
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import BuildError
from cogsym.symbolic.model import Model


@dataclass(frozen=True)
class StageFunctions:
    """The MPC's stage-wise SX Functions, w = (x, u) one stage's decision variables.

    stage(x, u, p) -> (x_next, cost, safety)           terminal(x, p) -> V_N
    stage_cost(x, u, p) -> cost                        (the objective without evaluating F)
    stage_grad(x, u, p) -> d cost/dw                   terminal_grad(x, p) -> dV_N/dx
    stage_jac(x, u, p) -> (x_next, safety, dF/dw, dS/dw)   (given: MpcProblem's chain rule through RK4)
    stage_vjp(x, u, p, lambda, mu) -> d/dw [-lambda' F + mu' S]   (given: MpcProblem's adjoint of RK4)
    stage_hess(x, u, p, lam_f, lambda, mu) -> d^2/dw^2 [lam_f cost - lambda' F + mu' S]
                                                (``hessian="gauss-newton"``: lam_f d^2 cost/dw^2 only)
    terminal_hess(x, p, lam_f) -> lam_f d^2 V_N/dx^2

    The costs of (15) are sums of squares of affine functions of w, so the Gauss-Newton Hessian
    is their exact Hessian: what it leaves out is the curvature of the dynamics F (through RK4
    of M(q)^-1) and of the safety rows, whose second derivatives are most of the exact
    Hessian's size (``mpc.hessian``).
    """

    stage: cs.Function
    stage_cost: cs.Function
    stage_grad: cs.Function
    stage_jac: cs.Function
    stage_vjp: cs.Function
    stage_hess: cs.Function
    terminal: cs.Function
    terminal_grad: cs.Function
    terminal_hess: cs.Function

    @classmethod
    def declare(cls, prefix: str, x, u, p, x_next, cost, safety, p_N, V_N, stage_jac: cs.Function,
                stage_vjp: cs.Function, hessian: str = "exact") -> StageFunctions:
        w = cs.vertcat(x, u)
        lam_f, lam, mu = cs.SX.sym("lam_f"), cs.SX.sym("lam", x.shape[0]), cs.SX.sym("mu", safety.shape[0])
        lagrangian = lam_f * cost
        if hessian == "exact":
            lagrangian += - cs.dot(lam, x_next) + cs.dot(mu, safety)
        fn = cs.Function
        return cls(
            fn(f"{prefix}_stage", [x, u, p], [x_next, cost, safety], ["x", "u", "p"], ["x_next", "cost", "safety"]),
            fn(f"{prefix}_stage_cost", [x, u, p], [cost], ["x", "u", "p"], ["cost"]),
            fn(f"{prefix}_stage_grad", [x, u, p], [cs.gradient(cost, w)], ["x", "u", "p"], ["dcost"]),
            stage_jac,
            stage_vjp,
            fn(f"{prefix}_stage_hess", [x, u, p, lam_f, lam, mu], [cs.hessian(lagrangian, w)[0]],
               ["x", "u", "p", "lam_f", "lam", "mu"], ["H"]),
            fn(f"{prefix}_terminal", [x, p_N], [V_N], ["x", "p"], ["cost"]),
            fn(f"{prefix}_terminal_grad", [x, p_N], [cs.gradient(V_N, x)], ["x", "p"], ["dcost"]),
            fn(f"{prefix}_terminal_hess", [x, p_N, lam_f], [lam_f * cs.hessian(V_N, x)[0]], ["x", "p", "lam_f"], ["H"]),
        )


class MpcProblem:
    """The NLP of (15): stage functions, bounds and the assembled oracle (see the module docstring).

    Decision variables are in stage order w = [x0, u0, x1, u1, ..., x_N] (fatrop's
    structure), constraints per stage [x_k+1 - F(x_k, u_k); safety_k], x0 pinned by
    its bounds; the parameter vector is P = [alpha, C, F_int, vec([q_d; qd_d] per stage)].
    """

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting):
        mp = params.mpc
        self.model, self.params, self.tr = model, params, transcription
        system = model.system
        n, nx, nu, N = system.n, system.nx, system.nu, transcription.N
        F = transcription.step_function(model)
        self.margin = obstacle_tightening(model, params, mp.tightening_time_s)
        hfun = self.barrier_function(model, self.margin)
        # the bounds of tau_r at authority alpha (Model.tau_r_max; mpc.tau_max_Nm where there is none),
        # set per solve by the solver (torque_bounds)
        self.tau_max_default = mp.tau_max_Nm
        tau_max = self.torque_bounds(0.5)

        # one stage: (x_k, u_k, [alpha, C, F_int, q_d,k, qd_d,k]) -> (x_k+1, stage cost, safety rows)
        xs, us = cs.SX.sym("x", nx), cs.SX.sym("u", nu)
        ps = cs.SX.sym("p", 3 + 2 * n)
        alpha, c, fi, rq, rqd = ps[0], ps[1], ps[2], ps[3 : 3 + n], ps[3 + n :]
        A_d = params.cognitive.A_d

        def state_cost(x, q_d, qd_d):
            return (mp.w_q * cs.sumsqr(x[:n] - q_d) + mp.w_qd * cs.sumsqr(x[n : 2 * n] - qd_d)
                    + mp.w_A * (x[2 * n] - A_d) ** 2)

        xn = F(xs, us, alpha, c, fi)

        def safety_rows(x_next):
            hn = hfun(x_next)
            return hn if mp.safety_form == "state" else hn - (1 - mp.gamma) * hfun(xs)

        safety = safety_rows(xn)
        cost = state_cost(xs, rq, rqd) + mp.w_tau * cs.sumsqr(us[:n]) + mp.w_uA * us[n] ** 2
        m = safety.shape[0]
        pt = cs.SX.sym("p", 2 * n)
        prefix = f"{model.name}_mpc"
        jac = self.stage_jacobian(prefix, transcription.step_jacobian(model), safety_rows, xs, us, ps)
        vjp = self.stage_adjoint(prefix, F, transcription.step_vjp(model), safety_rows, xs, us, ps)
        self.stages = StageFunctions.declare(prefix, xs, us, ps, xn, cost, safety,
                                             pt, state_cost(xs, pt[:n], pt[n:]), jac, vjp, hessian=mp.hessian)
        self.nx, self.nu, self.n, self.N, self.m = nx, nu, n, N, m

        inf = np.inf
        lbw, ubw = [], []
        for _ in range(N):
            lbw += [-inf] * nx + list(-tau_max) + [-inf]
            ubw += [inf] * nx + list(tau_max) + [inf]
        lbw += [-inf] * nx
        ubw += [inf] * nx
        self.lbw, self.ubw = np.array(lbw, float), np.array(ubw, float)
        #: where the torques are in w: stage k's tau_r at k (nx + nu) + nx + j
        self.tau_index = np.array([k * (nx + nu) + nx + j for k in range(N) for j in range(n)], int)
        self.lbg = np.array(([0.0] * nx + [0.0] * m) * N, float)
        self.ubg = np.array(([0.0] * nx + [inf] * m) * N, float)
        #: which constraints are equalities (fatrop's ``equality`` option)
        self.equality = ([True] * nx + [False] * m) * N
        self.nw, self.npar = (nx + nu) * N + nx, 3 + 2 * n * (N + 1)

    @staticmethod
    def stage_jacobian(prefix: str, F_jac: cs.Function, safety_rows, xs, us, ps) -> cs.Function:
        """stage_jac(x, u, p) -> (x_next, S, dF/dw, dS/dw) with x_next and dF/dw the transcription's
        (``F_jac``) and, for safety rows S(w, x_next) (``safety_rows`` of an x_next symbol), dS/dw =
        dS/dx_next dF/dw + dS/dw|_(x_next held): composed in MX and expanded into one SX Function with
        its common subexpressions merged (the calls inlined, so no MX call overhead per product; still
        smaller than CasADi's SX Jacobian of the inlined RK4 stage). It returns x_next and S, which it
        evaluates on the way, so that ``nlp_jac_g`` takes g from the same call (:meth:`oracle`)."""
        x_next = cs.SX.sym("x_next", xs.shape[0])
        S = safety_rows(x_next)
        w = cs.vertcat(xs, us)
        S_parts = cs.Function(f"{prefix}_safety_parts", [xs, us, ps, x_next],
                              [S, cs.jacobian(S, x_next), cs.jacobian(S, w)])
        x, u, p = cs.MX.sym("x", xs.shape[0]), cs.MX.sym("u", us.shape[0]), cs.MX.sym("p", ps.shape[0])
        x_next_mx, dF = F_jac(x, u, p[0], p[1], p[2])
        S_mx, dS_dxn, dS_dw = S_parts(x, u, p, x_next_mx)
        composed = cs.Function("composed", [x, u, p],
                               [x_next_mx, S_mx, dF, cs.mtimes(dS_dxn, dF) + dS_dw]).expand()
        ins = composed.sx_in()
        return cs.Function(f"{prefix}_stage_jac", ins, composed.call(ins), ["x", "u", "p"],
                           ["x_next", "safety", "dF", "dS"], {"cse": True})

    @staticmethod
    def stage_adjoint(prefix: str, F: cs.Function, F_vjp: cs.Function, safety_rows, xs, us, ps) -> cs.Function:
        """stage_vjp(x, u, p, lambda, mu) -> d/dw [-lambda' F + mu' S] (nx + nu,): the stage's part of
        (dg/dw)' lam_g without the x_k+1 identity block, by the transcription's adjoint ``F_vjp``
        seeded with -lambda + (dS/dx_next)' mu, plus (dS/dw|_(x_next held))' mu. Expanded into one
        SX Function with its common subexpressions merged, like :meth:`stage_jacobian` (``python
        examples/bench_scaling.py`` prints the sizes of both)."""
        nx = xs.shape[0]
        x_next = cs.SX.sym("x_next", nx)
        S = safety_rows(x_next)
        m = S.shape[0]
        w = cs.vertcat(xs, us)
        mu_s = cs.SX.sym("mu", m)
        S_adj = cs.Function(f"{prefix}_safety_adjoint", [xs, us, ps, x_next, mu_s],
                            [cs.jtimes(S, x_next, mu_s, True), cs.jtimes(S, w, mu_s, True)])
        x, u, p = cs.MX.sym("x", nx), cs.MX.sym("u", us.shape[0]), cs.MX.sym("p", ps.shape[0])
        lam, mu = cs.MX.sym("lam", nx), cs.MX.sym("mu", m)
        mu_dxn, mu_dw = S_adj(x, u, p, F(x, u, p[0], p[1], p[2]), mu)
        composed = cs.Function("composed", [x, u, p, lam, mu],
                               [F_vjp(x, u, p[0], p[1], p[2], mu_dxn - lam) + mu_dw]).expand()
        ins = composed.sx_in()
        return cs.Function(f"{prefix}_stage_vjp", ins, composed.call(ins), ["x", "u", "p", "lam", "mu"],
                           ["w_bar"], {"cse": True})

    def bounds(self, x: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """(lbw, ubw) of one solve: x_0 = x pinned by its bounds (fatrop's structure), the torques
        bounded at authority ``alpha`` (:meth:`torque_bounds`)."""
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        lbw[: self.nx] = ubw[: self.nx] = x
        tau = np.tile(self.torque_bounds(alpha), self.N)
        lbw[self.tau_index], ubw[self.tau_index] = -tau, tau
        return lbw, ubw

    @staticmethod
    def parameters(alpha: float, c_task: float, f_int: float, ref) -> np.ndarray:
        """P = [alpha, C, F_int, vec(ref)] with ref (2n, N+1) = [q_d; qd_d] per stage."""
        return np.concatenate([[alpha, c_task, f_int], np.asarray(ref).ravel(order="F")])

    def cold_start(self, x: np.ndarray) -> np.ndarray:
        """w with x held over the horizon and u = 0."""
        return np.concatenate([np.concatenate([x, np.zeros(self.nu)])] * self.N + [x])

    def shifted(self, w: np.ndarray, x: np.ndarray, shift: bool = True) -> np.ndarray:
        """The next solve's start from the last solution w: shifted by one stage (its last stage repeated),
        or with ``shift=False`` as it is (the nearer start for samples closer than half a stage), x_0 = x."""
        nx, stage = self.nx, self.nx + self.nu
        out = np.concatenate([w[stage:-nx], w[-nx - stage : -nx], w[-nx:]]) if shift else np.array(w, dtype=float)
        out[:nx] = x
        return out

    def violation(self, g: np.ndarray) -> float:
        """The largest violation max(lbg - g, g - ubg, 0) of constraint values g (NaN stays NaN)."""
        return float(np.max(np.concatenate([self.lbg - g, g - self.ubg, [0.0]])))

    def torque_bounds(self, alpha: float) -> np.ndarray:
        """Each joint's bound on tau_r at authority ``alpha`` (``mpc.tau_max_Nm`` where the model has none)."""
        limit = self.model.tau_r_max(alpha)
        return np.where(np.isfinite(limit), limit, self.tau_max_default)

    @staticmethod
    def barrier_function(model: Model, margin: float) -> cs.Function:
        """h(x) of every barrier; an obstacle's radius r is tightened to r + margin:
        h_tight = h + r^2 - (r + margin)^2."""
        hs = []
        for d in model.derived:
            r = d.barrier.radius_m
            hs.append(d.h + r**2 - (r + margin) ** 2 if d.barrier.kind == "obstacle" else d.h)
        return cs.Function(f"{model.name}_mpc_h", [model.system.x], [cs.vertcat(*hs)])

    def symbols(self) -> tuple[cs.MX, cs.MX]:
        return cs.MX.sym("x", self.nw), cs.MX.sym("p", self.npar)

    def split(self, w: cs.MX, P: cs.MX):
        """Stage views of the decision vector w and the parameter vector P = [alpha, C, F_int, vec(ref)]."""
        nx, nu, N = self.nx, self.nu, self.N
        X = [w[k * (nx + nu) : k * (nx + nu) + nx] for k in range(N + 1)]
        U = [w[k * (nx + nu) + nx : (k + 1) * (nx + nu)] for k in range(N)]
        ref = cs.reshape(P[3:], 2 * self.n, N + 1)
        stage_p = [cs.vertcat(P[:3], ref[:, k]) for k in range(N)]
        return X, U, stage_p, ref[:, N]

    def nlp(self, w: cs.MX, P: cs.MX) -> dict:
        """The NLP of (15) as nlpsol's dict: f = sum of stage costs + terminal cost, g per stage."""
        X, U, pk, pN = self.split(w, P)
        J, g = 0, []
        for k in range(self.N):
            x_next, cost, safety = self.stages.stage(X[k], U[k], pk[k])
            J += cost
            g += [X[k + 1] - x_next, safety]
        J += self.stages.terminal(X[self.N], pN)
        return {"x": w, "p": P, "f": J, "g": cs.vertcat(*g)}

    def oracle(self, reference: cs.Function) -> list[cs.Function]:
        """The functions nlpsol evaluates (its "oracle"), assembled stage by stage.

        With gamma = lam_f f + lam_g' g the Lagrangian, per stage k (w_k = (x_k, u_k)):

            d g / d w   rows of stage k:   [ -dF/dw_k    I ]     (x_k+1 - F(x_k, u_k))
                                           [  dS/dw_k    0 ]     (safety rows S_k)
            grad gamma  = lam_f grad f + (dg/dw)' lam_g,  stage k's part  d/dw_k [-lambda_k' F_k + mu_k' S_k]
                                                        + [lambda_(k-1); 0]  (the gap's identity block)
            hess gamma  = blockdiag_k( d^2/dw_k^2 [lam_f cost_k - lambda_k' F_k + mu_k' S_k] , lam_f d^2 V_N )

        with (lambda_k, mu_k) the entries of lam_g for stage k. The gradient's constraint part is
        the stage's adjoint (``stage_vjp``), not the transposed Jacobian times lam_g: ``nlp_hess_l``,
        which returns it beside the Hessian, then never evaluates a stage Jacobian (the adjoint is
        the smaller of the two), and ``nlp_f`` evaluates the costs alone,
        not F. The Hessian is one stage
        function (an SX Hessian of the scalar stage Lagrangian) per stage instead of CasADi's
        Jacobian of the reverse derivative of the stage call, which also differentiates with
        respect to the parameters and the seeds. ``nlp_jac_g`` returns g beside the Jacobian: it
        takes g from the x_next and S that the stage Jacobian computes, rather than evaluating
        each stage once more. Any oracle function whose outputs are not
        among these (nlpsol's ``nlp_grad``, which needs d gamma / dp) is CasADi's own, taken
        from ``reference``: the solver with CasADi's derivatives, which lists what the solver asks for.
        """
        nx, nu, N, m, st = self.nx, self.nu, self.N, self.m, self.stages
        w, P = self.symbols()
        lam_f, lam_g = cs.MX.sym("lam_f"), cs.MX.sym("lam_g", N * (nx + m))
        X, U, pk, pN = self.split(w, P)
        grad_f, jac_rows, hess, g_of_jac, adjoint = [], [], [], [], []
        cost = st.terminal(X[N], pN)
        lam_prev = cs.MX.zeros(nx)  # the multiplier of the gap x_k - F(x_k-1, u_k-1) (none at k = 0)
        for k in range(N):
            x_next, safety, dF, dS = st.stage_jac(X[k], U[k], pk[k])
            g_of_jac += [X[k + 1] - x_next, safety]
            lam, mu = lam_g[k * (nx + m) : k * (nx + m) + nx], lam_g[k * (nx + m) + nx : (k + 1) * (nx + m)]
            col = k * (nx + nu)
            jac_rows.append(cs.horzcat(cs.MX(nx + m, col), cs.vertcat(-dF, dS),
                                       cs.vertcat(cs.MX.eye(nx), cs.MX(m, nx)),
                                       cs.MX(nx + m, self.nw - col - (nx + nu) - nx)))
            adjoint.append(st.stage_vjp(X[k], U[k], pk[k], lam, mu) + cs.vertcat(lam_prev, cs.MX.zeros(nu)))
            lam_prev = lam
            cost += st.stage_cost(X[k], U[k], pk[k])
            grad_f.append(st.stage_grad(X[k], U[k], pk[k]))
            hess.append(st.stage_hess(X[k], U[k], pk[k], lam_f, lam, mu))
        grad_f.append(st.terminal_grad(X[N], pN))
        adjoint.append(lam_prev)
        hess.append(st.terminal_hess(X[N], pN, lam_f))
        nlp = self.nlp(w, P)
        jac = cs.vertcat(*jac_rows)
        H = cs.diagcat(*hess)
        grad_f = cs.vertcat(*grad_f)
        outputs = {"f": cost, "g": nlp["g"], "grad_f_x": grad_f, "jac_g_x": jac,
                   "grad_gamma_x": lam_f * grad_f + cs.vertcat(*adjoint),
                   "hess_gamma_x_x": H, "triu_hess_gamma_x_x": cs.triu(H)}
        inputs = {"x": w, "p": P, "lam_f": lam_f, "lam_g": lam_g}
        funs = [cs.Function("nlp", [w, P], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])]
        for fname in reference.get_function():
            ref = reference.get_function(fname)
            if all(o in outputs for o in ref.name_out()):
                mine = outputs | {"g": cs.vertcat(*g_of_jac)} if "jac_g_x" in ref.name_out() else outputs
                funs.append(cs.Function(fname, [inputs[i] for i in ref.name_in()],
                                        [mine[o] for o in ref.name_out()], ref.name_in(), ref.name_out()))
            else:
                funs.append(ref)
        return funs

    def oracle_source(self, solver_name: str, reference: cs.Function) -> tuple[str, dict[str, str]]:
        """The oracle (:meth:`oracle`) as one generated C file: (library name, {file: source})."""
        name = f"{self.model.name}_mpc_{solver_name}_N{self.N}"
        cg = cs.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in self.oracle(reference):
            cg.add(f)
        src = cg.dump()
        if "#error" in src:
            raise BuildError(f"CasADi could not generate the MPC functions of {self.model.name!r}")
        return name, {f"{name}.c": src}
