"""The obstacle tightening of the MPC: how far the unmodelled human torque can push the end effector."""

from __future__ import annotations

import numpy as np

from cogsym.declare.params import Params
from cogsym.symbolic.model import Model


#: joints above which the grid gives way to random samples (72^(n-1) points: 5184 for n = 3,
#: 1.4e11 for the Panda's n = 7)
GRID_MAX_JOINTS = 3
#: random postures searched for an arm with more joints (seeded: the margin is reproducible)
SAMPLES = 4000


def obstacle_tightening(model: Model, params: Params, T: float, grid: int = 72) -> float:
    """e_p = 1/2 a_d T^2 with a_d = max_q sigma_max(J M^-1) (1 - eps) tau_h,max (see module docstring).

    For a planar arm M depends on q_2..q_n only and J(q) = R(q_1) J(0, q_2..q_n), so
    sigma_max(J M^-1) does not depend on q_1: the maximum is taken over q_2..q_n, on a
    grid of ``grid`` angles per joint and then refined by a local maximisation
    (Nelder-Mead) from the best grid point, so that the margin is not the grid's
    underestimate of the peak. An arm with more than ``GRID_MAX_JOINTS`` joints (a URDF
    arm, whose first axis need not be vertical) is searched over all its joints within their
    limits ([-pi, pi] where none): ``SAMPLES`` seeded random postures, then the same
    refinement within the limits. Either way the maximum is found by search, not proved.
    """
    from scipy.optimize import minimize

    n = model.system.n
    kin = model.function("kinematics")
    if n > GRID_MAX_JOINTS:
        return 0.5 * _sampled_peak(model, kin) * (1.0 - params.authority.eps) * params.safety.tau_h_max_Nm * T**2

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


def _sampled_peak(model: Model, kin) -> float:
    """max_q sigma_max(J M^-1) over the joint ranges by seeded random postures and a bounded
    Nelder-Mead refinement from the best (see :func:`obstacle_tightening`)."""
    from scipy.optimize import minimize

    n = model.system.n
    limits = model.spec.robot.joint_limits()
    lo = np.full(n, -np.pi) if limits is None else np.maximum(np.array(limits.lower), -np.pi)
    hi = np.full(n, np.pi) if limits is None else np.minimum(np.array(limits.upper), np.pi)
    fun = kin.map(SAMPLES)
    rng = np.random.default_rng(20261214)
    Q = rng.uniform(lo, hi, (SAMPLES, n))
    out = fun(np.vstack([Q.T, np.zeros((n + 2, SAMPLES))]))
    J_all, M_all = np.array(out[1]), np.array(out[3])  # (dim p, n * SAMPLES), (n, n * SAMPLES)

    def sigma_of(J, M) -> float:
        return float(np.linalg.norm(J @ np.linalg.inv(M), 2))

    values = [sigma_of(J_all[:, k * n : (k + 1) * n], M_all[:, k * n : (k + 1) * n]) for k in range(SAMPLES)]
    best = Q[int(np.argmax(values))]

    def sigma(q) -> float:
        o = kin(np.concatenate([q, np.zeros(n + 2)]))
        return sigma_of(np.array(o[1]), np.array(o[3]))

    refined = minimize(lambda q: -sigma(q), best, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                       options={"xatol": 1e-8, "fatol": 1e-12, "maxiter": 2000})
    return max(max(values), -float(refined.fun))
