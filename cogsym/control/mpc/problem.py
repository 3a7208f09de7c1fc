"""The MPC's stage-wise SX Functions: the pieces its NLP and the NLP's derivatives are assembled from."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs


@dataclass(frozen=True)
class StageFunctions:
    """The MPC's stage-wise SX Functions, w = (x, u) one stage's decision variables.

    stage(x, u, p) -> (x_next, cost, safety)           terminal(x, p) -> V_N
    stage_grad(x, u, p) -> d cost/dw                   terminal_grad(x, p) -> dV_N/dx
    stage_jac(x, u, p) -> (dF/dw, dS/dw)
    stage_hess(x, u, p, lam_f, lambda, mu) -> d^2/dw^2 [lam_f cost - lambda' F + mu' S]
    terminal_hess(x, p, lam_f) -> lam_f d^2 V_N/dx^2
    """

    stage: cs.Function
    stage_grad: cs.Function
    stage_jac: cs.Function
    stage_hess: cs.Function
    terminal: cs.Function
    terminal_grad: cs.Function
    terminal_hess: cs.Function

    @classmethod
    def declare(cls, prefix: str, x, u, p, x_next, cost, safety, p_N, V_N) -> StageFunctions:
        w = cs.vertcat(x, u)
        lam_f, lam, mu = cs.SX.sym("lam_f"), cs.SX.sym("lam", x.shape[0]), cs.SX.sym("mu", safety.shape[0])
        lagrangian = lam_f * cost - cs.dot(lam, x_next) + cs.dot(mu, safety)
        fn = cs.Function
        return cls(
            fn(f"{prefix}_stage", [x, u, p], [x_next, cost, safety], ["x", "u", "p"], ["x_next", "cost", "safety"]),
            fn(f"{prefix}_stage_grad", [x, u, p], [cs.gradient(cost, w)], ["x", "u", "p"], ["dcost"]),
            fn(f"{prefix}_stage_jac", [x, u, p], [cs.jacobian(x_next, w), cs.jacobian(safety, w)],
               ["x", "u", "p"], ["dF", "dS"]),
            fn(f"{prefix}_stage_hess", [x, u, p, lam_f, lam, mu], [cs.hessian(lagrangian, w)[0]],
               ["x", "u", "p", "lam_f", "lam", "mu"], ["H"]),
            fn(f"{prefix}_terminal", [x, p_N], [V_N], ["x", "p"], ["cost"]),
            fn(f"{prefix}_terminal_grad", [x, p_N], [cs.gradient(V_N, x)], ["x", "p"], ["dcost"]),
            fn(f"{prefix}_terminal_hess", [x, p_N, lam_f], [lam_f * cs.hessian(V_N, x)[0]], ["x", "p", "lam_f"], ["H"]),
        )
