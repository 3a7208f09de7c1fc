"""How the MPC discretises the dynamics: a transcription object passed to :class:`~cogsym.control.mpc.solver.Mpc`.

Its stage Jacobian is the chain rule through RK4 of xdot's Jacobian without the human
(:func:`xdot_jacobian`), whose qdd rows come from the derivative of the inverse dynamics rather
than of M^-1: with qdd = M^-1 ((1 - alpha) tau_r - n), ID(q, qd, a) = M(q) a + n(q, qd) and
ID(q, qd, qdd) = (1 - alpha) tau_r,

    d qdd / d(q, qd) = -M^-1 d ID / d(q, qd) |_(a = qdd),   d qdd / d tau_r = (1 - alpha) M^-1.

ID is the robot's ``inverse_dynamics`` (for an arm from a URDF, cogsym's RNEA with the
accelerations as an input, whose Jacobian is smaller than that of adam's M a + bias). The xdot
Jacobian built from it is smaller than CasADi's Jacobian of xdot (tests/test_urdf.py prints both),
and the stage Jacobian composed of four of them replaces CasADi's SX Jacobian of the four inlined
RK4 stages, which is too large to build for a 7-joint arm (``python examples/bench_scaling.py``);
tests/test_mpc.py holds the stage Jacobian against CasADi's.

A transcription is any object with ``N``, ``dt_s`` and three methods of a model, which the MPC
(:class:`~cogsym.control.mpc.problem.MpcProblem`) calls: ``step_function`` (F: x_next),
``step_jacobian`` (x_next and dF/dw, for ``nlp_jac_g``) and ``step_vjp`` (seed' dF/dw, for the
gradient of the Lagrangian in ``nlp_hess_l``). :class:`MultipleShooting` is the one cogsym has.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.declare.robots import spd_inverse
from cogsym.declare.system import AugmentedSystem
from cogsym.integrate import rk4
from cogsym.symbolic.model import Model


def xdot_jacobian(system: AugmentedSystem) -> tuple[cs.SX, cs.SX]:
    """(d xdot / dx, d xdot / du) at tau_h = 0, the qdd rows by the inverse dynamics' derivative
    (the module docstring), the others (qd, A, T) by CasADi's Jacobian of their few operations."""
    robot, n, x = system.robot, system.n, system.x
    q, qd = system.q, system.qd
    xdot = cs.substitute(system.xdot(), system.tau_h, cs.SX.zeros(n))
    M = robot.mass_matrix(q)
    a = cs.SX.sym("a", n)
    # by reverse mode, n adjoint sweeps of ID rather than 2n forward ones (the smaller expression)
    dID = cs.jtimes(robot.inverse_dynamics(q, qd, a), cs.vertcat(q, qd), cs.SX.eye(n), True).T
    dID = cs.substitute(dID, a, xdot[n : 2 * n])
    d_rest_dx = cs.jacobian(cs.vertcat(xdot[:n], xdot[2 * n :]), x)
    # M^-1 by its Cholesky factor, the same expression as g's (cogsym.declare.system), which a Function
    # with common subexpressions merged computes once
    dqdd_dx = cs.horzcat(-spd_inverse(M) @ dID, cs.SX.zeros(n, system.nx - 2 * n))
    # xdot is affine in u: its Jacobian in u is g, whose qdd block is (1 - alpha) M^-1
    return cs.vertcat(d_rest_dx[:n, :], dqdd_dx, d_rest_dx[n:, :]), system.g


def xdot_vjp(system: AugmentedSystem, v: cs.SX) -> tuple[cs.SX, cs.SX]:
    """(v' d xdot / dx, v' d xdot / du) at tau_h = 0 for a seed ``v`` (nx,), as columns: one
    reverse sweep of the inverse dynamics instead of :func:`xdot_jacobian`'s n. With s = M^-1 v_qd
    (v_qd the seed of the qdd rows; M is symmetric),

        v_qd' d qdd / d(q, qd) = -s' d ID / d(q, qd) |_(a = qdd),   v_qd' d qdd / d tau_r = (1 - alpha) s',

    and the few other rows (qd, A, T) by CasADi's reverse mode (smaller than the Jacobian;
    tests/test_urdf.py prints both and holds them against CasADi's Jacobian)."""
    robot, n, x = system.robot, system.n, system.x
    q, qd = system.q, system.qd
    xdot = cs.substitute(system.xdot(), system.tau_h, cs.SX.zeros(n))
    a = cs.SX.sym("a", n)
    s = cs.solve(robot.mass_matrix(q), v[n : 2 * n])
    sID = cs.substitute(cs.jtimes(robot.inverse_dynamics(q, qd, a), cs.vertcat(q, qd), s, True), a, xdot[n : 2 * n])
    rest, v_rest = cs.vertcat(xdot[:n], xdot[2 * n :]), cs.vertcat(v[:n], v[2 * n :])
    vx = cs.jtimes(rest, x, v_rest, True) + cs.vertcat(-sID, cs.SX.zeros(system.nx - 2 * n))
    # xdot is affine in u, with g's qdd block (1 - alpha) M^-1 (cogsym.declare.system)
    vu = cs.jtimes(rest, system.u, v_rest, True) + cs.vertcat((1 - system.alpha) * s, cs.SX.zeros(system.nu - n))
    return vx, vu


@dataclass(frozen=True)
class MultipleShooting:
    """RK4 multiple shooting with N stages of length dt (a transcription you pass to :class:`Mpc`)."""

    N: int
    dt_s: float
    substeps: int = 1

    def step_function(self, model: Model) -> cs.Function:
        """F(x, u, alpha, c_task, f_int) -> x_next over one stage, tau_h = 0."""
        system = model.system
        xdot = model.function("xdot")
        x, u = cs.SX.sym("x", system.nx), cs.SX.sym("u", system.nu)
        alpha, c, f = cs.SX.sym("alpha"), cs.SX.sym("c_task"), cs.SX.sym("f_int")
        zero = cs.SX.zeros(system.n)
        h = self.dt_s / self.substeps
        xk = x
        for _ in range(self.substeps):
            xk = rk4(lambda y: xdot(y, u, zero, alpha, c, f), xk, h)
        return cs.Function(f"{model.name}_mpc_step", [x, u, alpha, c, f], [xk], ["x", "u", "alpha", "c_task", "f_int"], ["x_next"])

    def step_jacobian(self, model: Model) -> cs.Function:
        """(x_next, dF/dw (nx, nx + nu)), w = (x, u): :meth:`step_function` and, by the chain rule
        through the same RK4 stages, its Jacobian,

            dk1 = J(x_k) [I 0; 0 I],   dk2 = J(x_k + h/2 k1) ([I 0] + h/2 dk1, [0 I]),  ...,
            dF  = [I 0] + h/6 (dk1 + 2 dk2 + 2 dk3 + dk4),

        J = (d xdot/dx, d xdot/du) of :func:`xdot_jacobian`: an MX Function calling ``xdot`` and J
        (the MPC expands it into SX, cogsym.control.mpc.problem), instead of CasADi's Jacobian of
        the four inlined stages (module docstring)."""
        system = model.system
        nx, nu = system.nx, system.nu
        xdot = model.function("xdot")
        xs, us = system.x, system.u
        jac = cs.Function(f"{model.name}_mpc_xdot_jac", [xs, us, system.alpha, system.c_task, system.f_int],
                          list(xdot_jacobian(system)), ["x", "u", "alpha", "c_task", "f_int"],
                          ["dxdot_dx", "dxdot_du"], {"cse": True})
        x, u = cs.MX.sym("x", nx), cs.MX.sym("u", nu)
        alpha, c, f = cs.MX.sym("alpha"), cs.MX.sym("c_task"), cs.MX.sym("f_int")
        zero = cs.MX.zeros(system.n)
        E = cs.MX(cs.DM.eye(nx + nu)[:nx, :])  # d x / dw
        Eu = cs.MX(cs.DM.eye(nx + nu)[nx:, :])  # d u / dw
        h = self.dt_s / self.substeps
        xk, dxk = x, E
        for _ in range(self.substeps):
            ks, dks = [], []
            for frac, prev in ((0.0, None), (0.5, 0), (0.5, 1), (1.0, 2)):
                xs = xk if prev is None else xk + frac * h * ks[prev]
                dxs = dxk if prev is None else dxk + frac * h * dks[prev]
                Jx, Ju = jac(xs, u, alpha, c, f)
                ks.append(xdot(xs, u, zero, alpha, c, f))
                dks.append(cs.mtimes(Jx, dxs) + cs.mtimes(Ju, Eu))
            xk = xk + h / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
            dxk = dxk + h / 6 * (dks[0] + 2 * dks[1] + 2 * dks[2] + dks[3])
        return cs.Function(f"{model.name}_mpc_step_jac", [x, u, alpha, c, f], [xk, dxk],
                           ["x", "u", "alpha", "c_task", "f_int"], ["x_next", "dF"])

    def step_vjp(self, model: Model) -> cs.Function:
        """F_vjp(x, u, alpha, c_task, f_int, seed) -> seed' dF/dw (nx + nu,), w = (x, u): the
        adjoint of :meth:`step_function`'s RK4 stages (what the gradient of the Lagrangian needs,
        without the whole Jacobian). Per substep, from the seed x_bar of its end state,

            k_bar = h/6 (1, 2, 2, 1) x_bar;   for i = 4, 3, 2, 1 (x_i the stage's state, x_1 = x_k):
                (a, b) = (J_x(x_i)' k_bar_i, J_u(x_i)' k_bar_i),  x_bar += a,  u_bar += b,
                k_bar_(i-1) += c_i h a   (c = 1/2, 1/2, 1 for i = 2, 3, 4),

        the products J' k by :func:`xdot_vjp`; an MX Function, expanded into SX by the MPC."""
        system = model.system
        nx, nu = system.nx, system.nu
        xdot = model.function("xdot")
        v = cs.SX.sym("v", nx)
        vjp = cs.Function(f"{model.name}_mpc_xdot_vjp", [system.x, system.u, system.alpha, system.c_task,
                          system.f_int, v], list(xdot_vjp(system, v)), {"cse": True})
        x, u, seed = cs.MX.sym("x", nx), cs.MX.sym("u", nu), cs.MX.sym("seed", nx)
        alpha, c, f = cs.MX.sym("alpha"), cs.MX.sym("c_task"), cs.MX.sym("f_int")
        zero = cs.MX.zeros(system.n)
        h = self.dt_s / self.substeps
        fracs = (0.0, 0.5, 0.5, 1.0)
        stages, xk = [], x  # the forward pass: each substep's four stage states
        for _ in range(self.substeps):
            xs, ks = [], []
            for i, frac in enumerate(fracs):
                xs.append(xk if i == 0 else xk + frac * h * ks[i - 1])
                ks.append(xdot(xs[i], u, zero, alpha, c, f))
            stages.append(xs)
            xk = xk + h / 6 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
        x_bar, u_bar = seed, cs.MX.zeros(nu)
        for xs in reversed(stages):
            k_bar = [h / 6 * x_bar, h / 3 * x_bar, h / 3 * x_bar, h / 6 * x_bar]
            for i in (3, 2, 1, 0):
                a, b = vjp(xs[i], u, alpha, c, f, k_bar[i])
                x_bar, u_bar = x_bar + a, u_bar + b
                if i:
                    k_bar[i - 1] = k_bar[i - 1] + fracs[i] * h * a
        return cs.Function(f"{model.name}_mpc_step_vjp", [x, u, alpha, c, f, seed], [cs.vertcat(x_bar, u_bar)],
                           ["x", "u", "alpha", "c_task", "f_int", "seed"], ["w_bar"])
