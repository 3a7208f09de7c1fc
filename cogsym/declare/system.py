"""The cognitive-physical augmented system, eqs. (2)-(9) of the paper.

State and input (n joints)::

    x = [q (n), qd (n), A, T]  in R^{2n+2},        u = [tau_r (n), u_A]  in R^{n+1}

Control-affine form with the human torque as a matched, bounded disturbance::

    xdot = f(x) + g(x) u + D(x) tau_h,        ||tau_h||_2 <= tau_h_max

    f(x) = [ qd
             M^-1 (-C qd - G)
             -(lambda0 + mu C(t)) A + gamma T (1 - A)
             -beta1 (T - T_base) + beta2 A (1 - T) - beta3 F_int(t) ]

    g(x) = [ 0; M^-1 (1 - alpha); 0; 0 ]  (tau_r columns),  [0; 0; 1; 0]  (u_A column)
    D(x) = [ 0; M^-1 alpha; 0; 0 ]                         (eq. (9), read as in docs/assumptions.md)

The authority ``alpha``, the task complexity ``c_task`` = C(t) and the composite
disturbance ``f_int`` = F_int(t) are time-varying parameters: symbols of their own,
held constant when Lie derivatives are taken (as the paper does).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.declare.params import CognitiveParams
from cogsym.declare.robots import Robot, spd_inverse


@dataclass(frozen=True)
class AugmentedSystem:
    """Symbols and expressions of the augmented system; see the module docstring."""

    robot: Robot
    x: cs.SX
    u: cs.SX
    tau_h: cs.SX
    alpha: cs.SX
    c_task: cs.SX
    f_int: cs.SX
    f: cs.SX
    g: cs.SX
    D: cs.SX

    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def nx(self) -> int:
        return 2 * self.robot.n + 2

    @property
    def nu(self) -> int:
        return self.robot.n + 1

    @property
    def q(self) -> cs.SX:
        return self.x[: self.n]

    @property
    def qd(self) -> cs.SX:
        return self.x[self.n : 2 * self.n]

    @property
    def A(self) -> cs.SX:
        return self.x[2 * self.n]

    @property
    def T(self) -> cs.SX:
        return self.x[2 * self.n + 1]

    @property
    def tau_r(self) -> cs.SX:
        return self.u[: self.n]

    @property
    def u_A(self) -> cs.SX:
        return self.u[self.n]

    def xdot(self) -> cs.SX:
        """f + g u + D tau_h, (nx,)."""
        return self.f + self.g @ self.u + self.D @ self.tau_h


def augmented_system(robot: Robot, cog: CognitiveParams) -> AugmentedSystem:
    """Declare the symbols and build f, g, D of (6)-(9) for ``robot``."""
    n = robot.n
    x = cs.SX.sym("x", 2 * n + 2)
    u = cs.SX.sym("u", n + 1)
    tau_h = cs.SX.sym("tau_h", n)
    alpha = cs.SX.sym("alpha")
    c_task = cs.SX.sym("c_task")
    f_int = cs.SX.sym("f_int")
    q, qd, A, T = x[:n], x[n : 2 * n], x[2 * n], x[2 * n + 1]

    M = robot.mass_matrix(q)
    Minv = spd_inverse(M)
    qdd_free = Minv @ (-robot.bias(q, qd))
    A_dot = -(cog.lambda0 + cog.mu * c_task) * A + cog.gamma * T * (1 - A)
    T_dot = -cog.beta1 * (T - cog.T_base) + cog.beta2 * A * (1 - T) - cog.beta3 * f_int
    f = cs.vertcat(qd, qdd_free, A_dot, T_dot)

    # cs.SX(r, c) is a structurally zero block: the relative-degree search in
    # barriers.py reads the input's absence from this sparsity pattern.
    g_tau = cs.vertcat(cs.SX(n, n), Minv * (1 - alpha), cs.SX(2, n))
    g_uA = cs.vertcat(cs.SX(2 * n, 1), 1, cs.SX(1, 1))
    g = cs.horzcat(g_tau, g_uA)
    # ASSUMPTION: eq. (9) is garbled; the human torque tau_h enters only the joint accelerations, as
    # M^-1 alpha tau_h (the share alpha of the authority is the human's), with ||tau_h||_2 <= tau_h_max
    D = cs.vertcat(cs.SX(n, n), Minv * alpha, cs.SX(2, n))
    return AugmentedSystem(robot=robot, x=x, u=u, tau_h=tau_h, alpha=alpha, c_task=c_task, f_int=f_int, f=f, g=g, D=D)
