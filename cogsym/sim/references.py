"""References: what the nominal controller tracks, sampled at the simulation's times.

The paper's reference is a task-space circle p_d(t) = c + r [cos(phi0 + w t), sin(phi0 + w t)],
w = 2 pi / period (``scenario.ref_*``), mapped to joint space. :func:`reference_for`
does this for any model from the model's own ``kinematics`` Function
(:func:`task_space_reference`): at each sample q_d is the configuration closest to
the previous one that puts the end effector on the path (Gauss-Newton on
p(q) = p_d with minimum-norm steps, J^+ = J' (J J')^-1), and

    qd_d = J^+ pdot_d,    qdd_d = J^+ (pddot_d - Jdot qd_d),

the minimum-norm joint velocity and acceleration that move the end effector along
the path (for n = 2 the inverse). The first sample starts from the elbow posture
``scenario.elbow``. A 2-link planar arm uses the closed form instead
(:func:`circle_reference`): the same solution, exact, and the numbers the paper's
study has always used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import Params
from cogsym.declare.robots import PlanarArm
from cogsym.errors import ParameterError

#: the inverse kinematics stops when ||p(q) - p_d|| is below this [m] (sub-nanometre:
#: the reference is then exact to the integrator's rounding)
IK_TOL_M = 1e-12
IK_MAX_ITER = 100


@dataclass(frozen=True)
class Reference:
    """Sampled joint-space reference; arrays of shape (N, n); ``p_d`` is (N, 2)."""

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    p_d: np.ndarray


def circle_path(params: Params, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's circle p_d, pdot_d, pddot_d (each (N, 2)) at the times ``t``."""
    s = params.scenario
    c, r = np.asarray(s.ref_center_m), s.ref_radius_m
    w = 2 * np.pi / s.ref_period_s
    ph = s.ref_phase_rad + w * t
    p = c + r * np.stack([np.cos(ph), np.sin(ph)], axis=1)
    pd = r * w * np.stack([-np.sin(ph), np.cos(ph)], axis=1)
    pdd = -r * w**2 * np.stack([np.cos(ph), np.sin(ph)], axis=1)
    return p, pd, pdd


def reference_for(loaded: LoadedModel, params: Params, t: np.ndarray) -> Reference:
    """The paper's circle in joint space for ``loaded``'s arm (see the module docstring)."""
    robot = loaded.model.spec.robot
    if isinstance(robot, PlanarArm) and robot.n == 2:
        return circle_reference(params, t, robot.lengths)
    return task_space_reference(loaded, params, *circle_path(params, t))


def task_space_reference(loaded: LoadedModel, params: Params, p_d, pd_d, pdd_d) -> Reference:
    """Joint-space reference along the task-space path p_d (N, 2) with its derivatives, by
    the model's kinematics (see the module docstring)."""
    n = loaded.model.system.n
    kin = loaded["kinematics"].bind()
    x = kin.inputs["x"]

    def evaluate(q, qd):
        x[:n], x[n : 2 * n] = q, qd
        kin()
        return kin.outputs["p"][:2].copy(), kin.outputs["J"][:2].copy(), kin.outputs["Jdot_qd"][:2].copy()

    sign = 1.0 if params.scenario.elbow == "down" else -1.0
    q = np.concatenate([[np.arctan2(p_d[0, 1], p_d[0, 0])], np.full(n - 1, sign * 0.5)])
    N = len(p_d)
    Q, QD, QDD = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    for k in range(N):
        for _ in range(IK_MAX_ITER):
            p, J, _ = evaluate(q, np.zeros(n))
            err = p_d[k] - p
            if np.linalg.norm(err) <= IK_TOL_M:
                break
            q = q + J.T @ np.linalg.solve(J @ J.T, err)
        else:
            raise ParameterError(
                f"scenario.ref_center_m / ref_radius_m: the reference path leaves the workspace of "
                f"{loaded.model.name!r} (or meets a singularity) at sample {k}, p_d = {p_d[k]}"
            )
        _, J, _ = evaluate(q, np.zeros(n))
        J_pinv = J.T @ np.linalg.inv(J @ J.T)
        qd = J_pinv @ pd_d[k]
        _, _, jdot_qd = evaluate(q, qd)
        Q[k], QD[k], QDD[k] = q, qd, J_pinv @ (pdd_d[k] - jdot_qd)
    return Reference(Q, QD, QDD, np.asarray(p_d))


def circle_reference(params: Params, t: np.ndarray, lengths_m=None) -> Reference:
    """The circular task-space reference through the obstacle, for a 2-link planar arm of
    link lengths ``lengths_m`` (default ``params.arm.lengths_m``), in closed form."""
    arm, s = params.arm, params.scenario
    lengths = tuple(lengths_m if lengths_m is not None else arm.lengths_m)
    if len(lengths) != 2:
        raise ParameterError(f"the closed-form circle is for 2-link arms, not {len(lengths)} links: use reference_for")
    l1, l2 = lengths
    p, pd, pdd = circle_path(params, t)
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
    J, _ = _jacobians(q, None, l1, l2)
    qd = np.linalg.solve(J, pd[..., None])[..., 0]
    _, Jdot = _jacobians(q, qd, l1, l2)
    qdd = np.linalg.solve(J, (pdd[..., None] - Jdot @ qd[..., None]))[..., 0]
    return Reference(q, qd, qdd, p)


def _jacobians(q, qd, l1, l2):
    """J(q) and Jdot(q, qd) of the 2-link arm at every sample: q, qd (N, 2) -> (N, 2, 2)."""
    s1, c1 = np.sin(q[:, 0]), np.cos(q[:, 0])
    s12, c12 = np.sin(q[:, 0] + q[:, 1]), np.cos(q[:, 0] + q[:, 1])
    J = np.stack([np.stack([-l1 * s1 - l2 * s12, -l2 * s12], -1), np.stack([l1 * c1 + l2 * c12, l2 * c12], -1)], -2)
    if qd is None:
        return J, None
    w1, w12 = qd[:, 0], qd[:, 0] + qd[:, 1]
    Jdot = np.stack([np.stack([-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12], -1),
                     np.stack([-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12], -1)], -2)
    return J, Jdot
