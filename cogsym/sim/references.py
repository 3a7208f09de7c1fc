"""References: what the nominal controller tracks, sampled at the simulation's times.

The paper's reference is a task-space circle p_d(t) = c + r [cos(phi0 + w t), sin(phi0 + w t)],
w = 2 pi / period, mapped to joint space by the 2-link arm's closed-form inverse
kinematics (q_d), its Jacobian (qd_d = J^-1 pdot_d) and qdd_d = J^-1 (pddot_d - Jdot qd_d).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogsym.declare.params import Params
from cogsym.errors import ParameterError


@dataclass(frozen=True)
class Reference:
    """Sampled joint-space reference; arrays of shape (N, n); ``p_d`` is (N, 2)."""

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    p_d: np.ndarray


def circle_reference(params: Params, t: np.ndarray) -> Reference:
    """The circular task-space reference through the obstacle, for a 2-link arm."""
    arm, s = params.arm, params.scenario
    if len(arm.lengths_m) != 2:
        raise ParameterError(
            f"arm has {len(arm.lengths_m)} links: the circular reference uses 2-link inverse kinematics; "
            "give a joint-space reference for other arms"
        )
    l1, l2 = arm.lengths_m
    c, r = np.asarray(s.ref_center_m), s.ref_radius_m
    w = 2 * np.pi / s.ref_period_s
    ph = s.ref_phase_rad + w * t
    p = c + r * np.stack([np.cos(ph), np.sin(ph)], axis=1)
    pd = r * w * np.stack([-np.sin(ph), np.cos(ph)], axis=1)
    pdd = -r * w**2 * np.stack([np.cos(ph), np.sin(ph)], axis=1)
    d2 = np.sum(p**2, axis=1)
    cos2 = (d2 - l1**2 - l2**2) / (2 * l1 * l2)
    if np.any(np.abs(cos2) >= 1.0 - 1e-6):
        raise ParameterError(
            "scenario.ref_center_m / ref_radius_m: the reference circle leaves the arm's reachable annulus "
            f"[{abs(l1 - l2):.3g}, {l1 + l2:.3g}] m or touches a singularity"
        )
    sign = 1.0 if s.elbow == "down" else -1.0
    q2 = sign * np.arccos(cos2)
    q1 = np.arctan2(p[:, 1], p[:, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    q = np.unwrap(np.stack([q1, q2], axis=1), axis=0)
    qd = np.empty_like(q)
    qdd = np.empty_like(q)
    for k in range(len(t)):
        J, _ = _jacobians(q[k], None, l1, l2)
        qd[k] = np.linalg.solve(J, pd[k])
        _, Jdot = _jacobians(q[k], qd[k], l1, l2)
        qdd[k] = np.linalg.solve(J, pdd[k] - Jdot @ qd[k])
    return Reference(q, qd, qdd, p)


def _jacobians(q, qd, l1, l2):
    s1, c1 = np.sin(q[0]), np.cos(q[0])
    s12, c12 = np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    if qd is None:
        return J, None
    w1, w12 = qd[0], qd[0] + qd[1]
    Jdot = np.array([[-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12], [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12]])
    return J, Jdot
