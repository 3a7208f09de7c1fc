"""How the MPC discretises the dynamics: a transcription object passed to :class:`~cogsym.control.mpc.solver.Mpc`."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.symbolic.model import Model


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
