"""References: what the nominal controller tracks, sampled at the simulation's times.

The paper's reference is a task-space circle (``scenario.ref_*``), mapped to joint space:

    p_d(t) = c + r [cos(phi0 + w t) e1 + sin(phi0 + w t) e2],   w = 2 pi / period,

with c = [x, y] and (e1, e2) = (x, y) for a planar arm, and for an arm in 3-D c = [x, y, z]
and (e1, e2) the axes of the plane normal to ``scenario.ref_normal`` (:func:`plane_axes`; for
the default z, again x and y). :func:`reference_for` does this for any model from the model's
own ``kinematics`` Function (:func:`task_space_reference`): at each sample q_d is the
configuration closest to the previous one that puts the end effector on the path
(Gauss-Newton on p(q) = p_d with minimum-norm steps, J^+ = J' (J J')^-1), and

    qd_d = J^+ pdot_d,    qdd_d = J^+ (pddot_d - Jdot qd_d),

the minimum-norm joint velocity and acceleration that move the end effector along
the path (for n = dim p the inverse). The first sample starts from the robot's home posture
(an arm from a URDF) or from the elbow posture ``scenario.elbow`` (a planar arm). A 2-link
planar arm uses the closed form instead (:func:`circle_reference`): the same solution, exact,
and the numbers the paper's study has always used.

``scenario.reference = "joint"`` is a joint-space trajectory instead: q_d = q_0 + a sin(w t) on
every joint (a = ``scenario.ref_joint_amplitude_rad``, q_0 the home posture), with its exact
derivatives; p_d is then the end effector's position along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import Params
from cogsym.declare.robots import PlanarArm, follow_path
from cogsym.errors import ParameterError

#: the inverse kinematics stops when ||p(q) - p_d|| is below this [m] (sub-nanometre:
#: the reference is then exact to the integrator's rounding)
IK_TOL_M = 1e-12
IK_MAX_ITER = 100


@dataclass(frozen=True)
class Reference:
    """Sampled joint-space reference; arrays of shape (N, n); ``p_d`` is (N, dim p)."""

    q_d: np.ndarray
    qd_d: np.ndarray
    qdd_d: np.ndarray
    p_d: np.ndarray


def plane_axes(normal) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal axes (e1, e2) of the plane normal to ``normal``, with e1 x e2 along it: e1 is
    the x axis projected on the plane (the y axis if the normal is along x), e2 = n x e1."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - a.dot(n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def circle_path(params: Params, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The circle p_d, pdot_d, pddot_d (each (N, len(ref_center_m))) at the times ``t``."""
    s = params.scenario
    c, r = np.asarray(s.ref_center_m), s.ref_radius_m
    w = 2 * np.pi / s.ref_period_s
    ph = s.ref_phase_rad + w * t
    e1, e2 = (np.eye(2)[0], np.eye(2)[1]) if c.size == 2 else plane_axes(s.ref_normal)
    cos, sin = np.cos(ph)[:, None], np.sin(ph)[:, None]
    p = c + r * (cos * e1 + sin * e2)
    pd = r * w * (-sin * e1 + cos * e2)
    pdd = -r * w**2 * (cos * e1 + sin * e2)
    return p, pd, pdd


def reference_for(loaded: LoadedModel, t: np.ndarray) -> Reference:
    """The scenario's reference in joint space for ``loaded``'s arm at the times ``t``, from its
    settings' ``scenario`` (see the module docstring)."""
    robot = loaded.model.spec.robot
    params = loaded.params
    if params.scenario.reference == "joint":
        return joint_reference(loaded, t)
    dim_p = loaded.model.functions["kinematics"].size1_out("p")
    if len(params.scenario.ref_center_m) != dim_p:
        raise ParameterError(f"scenario.ref_center_m = {list(params.scenario.ref_center_m)}: model "
                             f"{loaded.model.name!r} moves its end effector in {dim_p}-D; give {dim_p} coordinates")
    if isinstance(robot, PlanarArm) and robot.n == 2:
        return circle_reference(params, t, robot.lengths)
    return task_space_reference(loaded, *circle_path(params, t))


def _home(loaded: LoadedModel, p0) -> np.ndarray:
    """Where the inverse kinematics starts: the robot's home posture, or for a planar arm the
    elbow posture ``scenario.elbow`` pointing at the path's first point."""
    robot = loaded.model.spec.robot
    n = loaded.model.system.n
    if getattr(robot, "home", None) is not None:
        return np.asarray(robot.home, float)
    sign = 1.0 if loaded.params.scenario.elbow == "down" else -1.0
    return np.concatenate([[np.arctan2(p0[1], p0[0])], np.full(n - 1, sign * 0.5)])


def joint_reference(loaded: LoadedModel, t: np.ndarray) -> Reference:
    """q_d = q_0 + a sin(w t) on every joint with its derivatives (``scenario.reference = "joint"``)."""
    s = loaded.params.scenario
    n = loaded.model.system.n
    robot = loaded.model.spec.robot
    q0 = np.asarray(robot.home, float) if getattr(robot, "home", None) is not None else np.zeros(n)
    a, w = s.ref_joint_amplitude_rad, 2 * np.pi / s.ref_period_s
    sin, cos = np.sin(w * t)[:, None], np.cos(w * t)[:, None]
    q = q0 + a * sin * np.ones(n)
    qd, qdd = a * w * cos * np.ones(n), -a * w**2 * sin * np.ones(n)
    limits = robot.joint_limits()
    if limits is not None and (np.any(q < np.array(limits.lower)) or np.any(q > np.array(limits.upper))):
        raise ParameterError(f"scenario.ref_joint_amplitude_rad = {a:g}: the joint-space reference leaves the joint "
                             f"limits of {loaded.model.name!r} about its home posture; lower it")
    kin = loaded["kinematics"].bind()
    p = np.empty((len(t), kin.outputs["p"].size))
    for k in range(len(t)):
        kin.inputs["x"][:n] = q[k]
        kin()
        p[k] = kin.outputs["p"]
    return Reference(q, qd, qdd, p)


def task_space_reference(loaded: LoadedModel, p_d, pd_d, pdd_d) -> Reference:
    """Joint-space reference along the task-space path p_d (N, dim p) with its derivatives, by
    the model's kinematics (see the module docstring)."""
    n = loaded.model.system.n
    kin = loaded["kinematics"].bind()
    x = kin.inputs["x"]
    d = p_d.shape[1]

    def evaluate(q, qd):
        x[:n], x[n : 2 * n] = q, qd
        kin()
        return kin.outputs["p"][:d].copy(), kin.outputs["J"][:d].copy(), kin.outputs["Jdot_qd"][:d].copy()

    rest = np.zeros(n)
    Q, failed = follow_path(lambda q: evaluate(q, rest)[:2], _home(loaded, p_d[0]), p_d, tol=IK_TOL_M,
                            max_iter=IK_MAX_ITER)
    if failed is not None:
        raise ParameterError(
            f"scenario.ref_center_m / ref_radius_m: the reference path leaves the workspace of "
            f"{loaded.model.name!r} (or meets a singularity) at sample {failed}, p_d = {p_d[failed]}"
        )
    QD, QDD = np.empty_like(Q), np.empty_like(Q)
    for k, q in enumerate(Q):
        _, J, _ = evaluate(q, rest)
        J_pinv = J.T @ np.linalg.inv(J @ J.T)
        QD[k] = J_pinv @ pd_d[k]
        _, _, jdot_qd = evaluate(q, QD[k])
        QDD[k] = J_pinv @ (pdd_d[k] - jdot_qd)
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
