"""The obstacle tightening of the MPC: how far the unmodelled human torque can push the end effector."""

from __future__ import annotations

import numpy as np

from cogsym.declare.params import Params
from cogsym.symbolic.model import Model


def obstacle_tightening(model: Model, params: Params, T: float, grid: int = 72) -> float:
    """e_p = 1/2 a_d T^2 with a_d = max_q sigma_max(J M^-1) (1 - eps) tau_h,max (see module docstring).

    For a planar arm M depends on q_2..q_n only and J(q) = R(q_1) J(0, q_2..q_n), so
    sigma_max(J M^-1) does not depend on q_1: the maximum is taken over q_2..q_n, on a
    grid of ``grid`` angles per joint and then refined by a local maximisation
    (Nelder-Mead) from the best grid point, so that the margin is not the grid's
    underestimate of the peak.
    """
    from scipy.optimize import minimize

    n = model.system.n
    kin = model.function("kinematics")

    def sigma(q_rest) -> float:
        out = kin(np.concatenate([[0.0], q_rest, np.zeros(n + 2)]))
        J, M = np.array(out[1]), np.array(out[3])
        return float(np.linalg.norm(J @ np.linalg.inv(M), 2))

    if n == 1:
        worst = sigma(np.zeros(0))
    else:
        qs = np.linspace(-np.pi, np.pi, grid, endpoint=False)
        points = np.array(np.meshgrid(*([qs] * (n - 1)))).reshape(n - 1, -1).T
        best = max(points, key=sigma)
        refined = minimize(lambda q: -sigma(q), best, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
        worst = max(sigma(best), -float(refined.fun))
    a_d = worst * (1.0 - params.authority.eps) * params.safety.tau_h_max_Nm
    return 0.5 * a_d * T**2
