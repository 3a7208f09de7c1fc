"""The authority allocation (25)-(31) and the cognitive regulator (16) as SX Functions.

Both are also written independently in Python (:mod:`cogsym.control.authority`,
:class:`cogsym.control.cbf_qp.CbfQpController`); the tests hold them equal.
"""

from __future__ import annotations

import casadi as cs

from cogsym.declare.params import Params
from cogsym.symbolic.functions import named_function


def authority_function(nm: str, p: Params) -> cs.Function:
    """(25)-(31) as one SX Function (the compiled fast loop calls it)."""
    a, cg = p.authority, p.cognitive
    A, T, c, alpha, dt = (cs.SX.sym(k) for k in ("A", "T", "c_task", "alpha", "dt"))
    alpha_cog = 1 / (1 + cs.exp(-a.k_A * (A - a.A0))) * (1 / (1 + cs.exp(-a.k_T * (T - a.T0))))
    P = 1 - 0.5 * (cs.fabs(cs.tanh(a.k_a * (A - cg.A_d))) + cs.fabs(cs.tanh(a.k_t * (T - cg.T_d))))
    P1, P2 = (a.P1 + a.k_p1 * c, a.P2 + a.k_p2 * c) if a.adaptive_thresholds else (a.P1 + 0 * c, a.P2 + 0 * c)
    sigma = cs.if_else(P >= P1, 1, cs.if_else(P <= P2, 0, (P - P2) / (P1 - P2)))
    alpha_d = cs.fmin(1 - a.eps, cs.fmax(a.eps, alpha_cog * sigma))
    alpha_next = alpha_d + (alpha - alpha_d) * cs.exp(-a.k_alpha * dt)
    return named_function(
        nm,
        "authority",
        {"A": A, "T": T, "c_task": c, "alpha": alpha, "dt": dt},
        {"alpha_d": alpha_d, "P": P, "sigma": sigma, "alpha_cog": alpha_cog, "alpha_next": alpha_next},
    )


def regulator_function(nm: str, p: Params) -> cs.Function:
    """The cognitive regulator (16) as an SX Function."""
    r, A_d = p.regulator, p.cognitive.A_d
    A, disturbed = cs.SX.sym("A"), cs.SX.sym("disturbed")
    u = cs.if_else(disturbed > 0.5, -r.k4 * (A - A_d), r.k1 * r.R_recov - r.k2 * r.F_fatig - r.k3 * r.D_distb)
    return named_function(nm, "regulator", {"A": A, "disturbed": disturbed}, {"u_A_nom": u})
