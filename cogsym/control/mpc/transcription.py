"""How the MPC discretises the dynamics: a transcription object passed to :class:`~cogsym.control.mpc.solver.Mpc`.

Its stage Jacobian is the chain rule through RK4 of xdot's Jacobian without the human
(:func:`xdot_jacobian`), whose qdd rows come from the derivative of the inverse dynamics rather
than of M^-1: with qdd = M^-1 ((1 - alpha) tau_r - n), ID(q, qd, a) = M(q) a + n(q, qd) and
ID(q, qd, qdd) = (1 - alpha) tau_r,

    d qdd / d(q, qd) = -M^-1 d ID / d(q, qd) |_(a = qdd),   d qdd / d tau_r = (1 - alpha) M^-1.

ID is the robot's ``inverse_dynamics`` (for an arm from a URDF, cogsym's RNEA with the
accelerations as an input, 1,327 instructions on the Panda, whose Jacobian is half the size of
that of adam's M a + bias). On the Panda the xdot Jacobian has 19,562 instructions against 43,733
for CasADi's Jacobian of xdot (tests/test_urdf.py prints both), and the stage Jacobian composed of four of them replaces
CasADi's SX Jacobian of the four inlined RK4 stages, with which the Panda's MPC had not built
and replayed in 600 s (``python examples/bench_scaling.py``, README "Real arms from a URDF");
tests/test_mpc.py holds the stage Jacobian against CasADi's.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.declare.system import AugmentedSystem
from cogsym.symbolic.model import Model


def xdot_jacobian(system: AugmentedSystem) -> tuple[cs.SX, cs.SX]:
    """(d xdot / dx, d xdot / du) at tau_h = 0, the qdd rows by the inverse dynamics' derivative
    (the module docstring), the others (qd, A, T) by CasADi's Jacobian of their few operations."""
    robot, n, x = system.robot, system.n, system.x
    q, qd = system.q, system.qd
    xdot = cs.substitute(system.xdot(), system.tau_h, cs.SX.zeros(n))
    M = robot.mass_matrix(q)
    a = cs.SX.sym("a", n)
    # by reverse mode, n adjoint sweeps of ID rather than 2n forward ones (Panda: 10,009 instructions
    # against 12,878)
    dID = cs.jtimes(robot.inverse_dynamics(q, qd, a), cs.vertcat(q, qd), cs.SX.eye(n), True).T
    dID = cs.substitute(dID, a, xdot[n : 2 * n])
    d_rest_dx = cs.jacobian(cs.vertcat(xdot[:n], xdot[2 * n :]), x)
    dqdd_dx = cs.horzcat(-cs.inv(M) @ dID, cs.SX.zeros(n, system.nx - 2 * n))
    # xdot is affine in u: its Jacobian in u is g, whose qdd block is (1 - alpha) M^-1
    return cs.vertcat(d_rest_dx[:n, :], dqdd_dx, d_rest_dx[n:, :]), system.g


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
            k1 = xdot(xk, u, zero, alpha, c, f)
            k2 = xdot(xk + 0.5 * h * k1, u, zero, alpha, c, f)
            k3 = xdot(xk + 0.5 * h * k2, u, zero, alpha, c, f)
            k4 = xdot(xk + h * k3, u, zero, alpha, c, f)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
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
