"""Robots: rigid-body dynamics declared symbolically in CasADi SX.

A robot supplies, as SX expressions of ``q`` (n,) and ``qd`` (n,),

    M(q) qdd + C(q, qd) qd + G(q) = tau,        p = p(q) (end effector, (2,) or (3,)).

The Jacobian ``J(q) = dp/dq`` and the drift term ``Jdot(q, qd) qd`` are derived by
automatic differentiation in :class:`Robot`; nothing here is differentiated by
hand. To add a robot, subclass :class:`Robot` and implement the four abstract
methods (or describe a planar chain with :class:`PlanarArm`).

:class:`PlanarArm` builds an n-link planar arm moving in the vertical plane
(gravity along -y): M from the link velocity Jacobians, C from the Christoffel
symbols of M (so Mdot - 2C is skew-symmetric by construction) and G as the
gradient of the potential energy.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import casadi as cs
import numpy as np

from cogsym.declare.params import ArmParams
from cogsym.errors import ModelError


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, each (n,); inf where there is none: positions, speeds and the motors'
    efforts (the torque a motor applies, (1 - alpha) tau_r)."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


@dataclass(frozen=True)
class PointMotion:
    """A point x(q) of a link moving with the arm, as SX of (q, qd): its position ``x`` (3,), its
    Jacobian ``J`` = dx/dq (3, n), ``Jdot`` = dJ/dq[qd], ``K`` = Jdot qd and ``L`` = dK/dq[qd], so that
    along q(t) with speed qd, acceleration a and jerk j the derivatives of x are

        x^(1) = J qd,   x^(2) = J a + K,   x^(3) = J j + 3 Jdot a + L

    (x^(3) collects the a-terms of d/dt (J a + Jdot qd) by the symmetry of x's second derivatives)."""

    x: cs.SX
    J: cs.SX
    Jdot: cs.SX
    K: cs.SX
    L: cs.SX


class Robot(ABC):
    """Interface of a robot model; ``n`` is the number of joints."""

    name: str
    n: int

    @abstractmethod
    def mass_matrix(self, q: cs.SX) -> cs.SX:
        """M(q), (n, n), symmetric positive definite."""

    @abstractmethod
    def coriolis(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        """C(q, qd), (n, n), such that the Coriolis/centrifugal torque is C qd."""

    @abstractmethod
    def gravity(self, q: cs.SX) -> cs.SX:
        """G(q), (n,)."""

    @abstractmethod
    def end_effector(self, q: cs.SX) -> cs.SX:
        """p(q), the end-effector position in task space, (2,) or (3,)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """Plain data that identifies the model (written to build metadata)."""

    def link_dynamics(self, q: cs.SX, qd: cs.SX) -> tuple[tuple[cs.SX, cs.SX], ...]:
        """Each link's share (M_i, n_i) of the dynamics, M = sum M_i and C qd + G = sum n_i,
        with M_i positive semidefinite and (M_i, n_i) linear in link i's mass (its inertia
        scaled with it). The mass-uncertainty margin and the plant's mass scales need it;
        a robot without it supports neither."""
        raise ModelError(
            f"robot {self.name!r} ({type(self).__name__}) does not give its per-link dynamics (Robot.link_dynamics), "
            "which uncertainty.masses_rel > 0 and a plant with other masses need"
        )

    def has_link_dynamics(self) -> bool:
        return type(self).link_dynamics is not Robot.link_dynamics

    def scaled_dynamics(self, q: cs.SX, qd: cs.SX, scale: cs.SX) -> tuple[cs.SX, cs.SX]:
        """(M, C qd + G) of the arm whose link i has ``scale[i]`` times the model's mass and inertia:
        sum_i scale_i (M_i, n_i) of :meth:`link_dynamics` (a robot may give it by one recursion, as
        :class:`~cogsym.declare.urdf.UrdfArm` does)."""
        links = self.link_dynamics(q, qd)
        M = sum((s * Mi for s, (Mi, _) in zip(cs.vertsplit(scale), links)), cs.SX.zeros(self.n, self.n))
        n = sum((s * ni for s, (_, ni) in zip(cs.vertsplit(scale), links)), cs.SX.zeros(self.n))
        return M, n

    def bias(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        """C(q, qd) qd + G(q), (n,): what every dynamics expression uses (a robot may give it
        more cheaply than from C, as :class:`~cogsym.declare.urdf.UrdfArm` does by RNEA)."""
        return self.coriolis(q, qd) @ qd + self.gravity(q)

    def inverse_dynamics(self, q: cs.SX, qd: cs.SX, a: cs.SX) -> cs.SX:
        """ID(q, qd, a) = M(q) a + bias(q, qd), (n,): the torque that gives acceleration ``a``
        (the MPC differentiates it; a robot may give it by a cheaper recursion, as
        :class:`~cogsym.declare.urdf.UrdfArm` does)."""
        return self.mass_matrix(q) @ a + self.bias(q, qd)

    def frame_position(self, frame: str, q: cs.SX, offset=(0.0, 0.0, 0.0)) -> cs.SX:
        """The world position of a point of link ``frame`` (sphere obstacles on links need it)."""
        raise ModelError(f"robot {self.name!r} ({type(self).__name__}) has no named frames; declare it from a URDF "
                         "(UrdfArm.from_urdf) to put control spheres on its links")

    def joint_limits(self):
        """The joints' position, speed and torque limits (:class:`JointLimits`), or None for a robot
        that has none."""
        return None

    def point_motion(self, frame: str, offset, q: cs.SX, qd: cs.SX) -> "PointMotion":
        """The motion of a point of link ``frame`` (:class:`PointMotion`), by differentiating
        :meth:`frame_position` (a robot may give it by a recursion over its joints, as
        :class:`~cogsym.declare.urdf.UrdfArm` does)."""
        x = self.frame_position(frame, q, offset)
        J = cs.jacobian(x, q)
        Jdot = cs.jtimes(J, q, qd)
        K = Jdot @ qd
        return PointMotion(x, J, Jdot, K, cs.jtimes(K, q, qd))

    # derived by automatic differentiation -------------------------------------------------
    def jacobian(self, q: cs.SX) -> cs.SX:
        """J(q) = dp/dq, (dim p, n)."""
        return cs.jacobian(self.end_effector(q), q)

    def jdot_qd(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        """Jdot(q, qd) qd = d(J(q) qd)/dq qd, (dim p,)."""
        return cs.jacobian(self.jacobian(q) @ qd, q) @ qd


# ASSUMPTION: the paper's arm moves in a vertical plane with gravity along -y (g = 9.81 m/s^2);
# its joint angles are relative, the first measured from +x; C(q, qd) comes from the Christoffel
# symbols of M, so that Mdot - 2C is skew-symmetric, as Theorem 2 assumes
class PlanarArm(Robot):
    """An n-link planar revolute arm in the vertical plane; joint angles are relative.

    Link i has mass m_i, length l_i, its centre of mass at c_i l_i along the link and
    rotational inertia I_i about it. ``mass_model="point"`` puts each mass at the link's
    distal end (c = 1, I = 0); ``"rod"`` uses uniform rods (c = 1/2, I = m l^2 / 12).
    ``effort_Nm``: each joint's motor limit on the torque it applies, (1 - alpha) tau_r (empty:
    none).
    """

    def __init__(self, name: str, masses_kg, lengths_m, *, gravity_m_s2: float = 9.81, mass_model: str = "point",
                 effort_Nm=(), joint_limits_rad=()):
        if len(masses_kg) != len(lengths_m) or len(masses_kg) == 0:
            raise ModelError(f"PlanarArm {name!r}: need one length per mass, got {len(masses_kg)} masses, {len(lengths_m)} lengths")
        if any(m <= 0 for m in masses_kg) or any(l <= 0 for l in lengths_m):
            raise ModelError(f"PlanarArm {name!r}: masses and lengths must be > 0, got {masses_kg}, {lengths_m}")
        if mass_model not in ("point", "rod"):
            raise ModelError(f"PlanarArm {name!r}: mass_model must be 'point' or 'rod', got {mass_model!r}")
        self.name = name
        self.n = len(masses_kg)
        self.masses = tuple(float(m) for m in masses_kg)
        self.lengths = tuple(float(l) for l in lengths_m)
        self.g0 = float(gravity_m_s2)
        self.mass_model = mass_model
        self.com_fraction = 1.0 if mass_model == "point" else 0.5
        self.inertias = tuple(0.0 if mass_model == "point" else m * l**2 / 12.0 for m, l in zip(self.masses, self.lengths))
        effort = tuple(float(e) for e in effort_Nm)
        if effort and (len(effort) != self.n or not all(e > 0 for e in effort)):
            raise ModelError(f"PlanarArm {name!r}: effort_Nm must give one motor limit > 0 N m per joint ({self.n}), "
                             f"got {list(effort)}")
        self.effort = effort
        ranges = tuple((float(lo), float(hi)) for lo, hi in joint_limits_rad)
        if ranges and (len(ranges) != self.n or not all(lo < hi for lo, hi in ranges)):
            raise ModelError(f"PlanarArm {name!r}: joint_limits_rad must give one [lower, upper] with lower < upper per "
                             f"joint ({self.n}), got {list(ranges)}")
        self.ranges = ranges

    @classmethod
    def from_params(cls, name: str, arm: ArmParams) -> "PlanarArm":
        return cls(name, arm.masses_kg, arm.lengths_m, gravity_m_s2=arm.gravity_m_s2, mass_model=arm.mass_model,
                   effort_Nm=arm.effort_Nm, joint_limits_rad=arm.joint_limits_rad)

    def joint_limits(self) -> JointLimits | None:
        """The joints' ranges and motor efforts where given (no speed limits: the speed barrier is
        declared apart), None where neither is."""
        if not self.effort and not self.ranges:
            return None
        free = (math.inf,) * self.n
        ranges = self.ranges or tuple((-math.inf, math.inf) for _ in range(self.n))
        return JointLimits(tuple(lo for lo, _ in ranges), tuple(hi for _, hi in ranges), free, self.effort or free)

    def describe(self) -> dict[str, Any]:
        return {
            "type": "PlanarArm",
            "n": self.n,
            "masses_kg": list(self.masses),
            "lengths_m": list(self.lengths),
            "gravity_m_s2": self.g0,
            "mass_model": self.mass_model,
            "effort_Nm": list(self.effort),
            "joint_limits_rad": [list(r) for r in self.ranges],
        }

    def _link_points(self, q: cs.SX):
        """Absolute angles, joint positions and centre-of-mass positions of every link."""
        theta, joint, coms = 0, cs.SX.zeros(2), []
        angles = []
        for i in range(self.n):
            theta = theta + q[i]
            angles.append(theta)
            direction = cs.vertcat(cs.cos(theta), cs.sin(theta))
            coms.append(joint + self.com_fraction * self.lengths[i] * direction)
            joint = joint + self.lengths[i] * direction
        return angles, joint, coms

    def end_effector(self, q: cs.SX) -> cs.SX:
        return self._link_points(q)[1]

    def link_point(self, q: cs.SX, link: int, fraction: float) -> cs.SX:
        """The point ``fraction`` of the way along link ``link`` (0-based) from its joint, (2,)."""
        theta, joint = 0, cs.SX.zeros(2)
        for i in range(link + 1):
            theta = theta + q[i]
            direction = cs.vertcat(cs.cos(theta), cs.sin(theta))
            joint = joint + (fraction if i == link else 1.0) * self.lengths[i] * direction
        return joint

    def _link_mass_matrix(self, q: cs.SX, i: int) -> cs.SX:
        angles, _, coms = self._link_points(q)
        Jv, Jw = cs.jacobian(coms[i], q), cs.jacobian(angles[i], q)
        return self.masses[i] * (Jv.T @ Jv) + self.inertias[i] * (Jw.T @ Jw)

    def _link_gravity(self, q: cs.SX, i: int) -> cs.SX:
        _, _, coms = self._link_points(q)
        return cs.gradient(self.masses[i] * self.g0 * coms[i][1], q)

    def mass_matrix(self, q: cs.SX) -> cs.SX:
        return sum((self._link_mass_matrix(q, i) for i in range(self.n)), cs.SX.zeros(self.n, self.n))

    def coriolis(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        return christoffel(self.mass_matrix(q), q, qd)

    def gravity(self, q: cs.SX) -> cs.SX:
        return sum((self._link_gravity(q, i) for i in range(self.n)), cs.SX.zeros(self.n))

    def link_dynamics(self, q: cs.SX, qd: cs.SX) -> tuple[tuple[cs.SX, cs.SX], ...]:
        out = []
        for i in range(self.n):
            Mi = self._link_mass_matrix(q, i)
            out.append((Mi, christoffel(Mi, q, qd) @ qd + self._link_gravity(q, i)))
        return tuple(out)


def follow_path(pj, q0, points, *, tol: float = 1e-12, max_iter: int = 100) -> tuple[np.ndarray, int | None]:
    """The joint path that puts the end effector on each of ``points`` (N, d) in turn: from ``q0``, at each
    point the configuration that Gauss-Newton with minimum-norm steps, q <- q + J' (J J')^-1 (p_d - p(q)),
    reaches from the previous one, to ``tol`` m (``pj(q)`` returns p (d,) and J (d, n)). Returns the path
    (N, n) and the index of the first point not reached in ``max_iter`` steps (None when every one is;
    the rows from it on are then undefined)."""
    q = np.asarray(q0, float).copy()
    Q = np.full((len(points), q.size), np.nan)
    for k, target in enumerate(np.asarray(points, float)):
        for _ in range(max_iter):
            p, J = pj(q)
            err = target - p
            if np.linalg.norm(err) <= tol:
                break
            q = q + J.T @ np.linalg.solve(J @ J.T, err)
        else:
            return Q, k
        Q[k] = q
    return Q, None


def christoffel(M: cs.SX, q: cs.SX, qd: cs.SX) -> cs.SX:
    """C(q, qd) from the Christoffel symbols of the first kind of M (linear in M):
    C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i, so Mdot - 2C is skew-symmetric."""
    n = q.shape[0]
    dM = [cs.jacobian(M[:, j], q) for j in range(n)]  # dM[j][k, i] = dM_kj / dq_i
    C = cs.SX.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sum(0.5 * (dM[j][k, i] + dM[i][k, j] - dM[j][i, k]) * qd[i] for i in range(n))
    return C


def _lower_solve(L: cs.SX, b: cs.SX) -> cs.SX:
    """x with L x = b for a lower-triangular L (n, n) and b (n, k), by forward substitution."""
    n = L.shape[0]
    rows = []
    for i in range(n):
        acc = b[i, :]
        for j in range(i):
            acc = acc - L[i, j] * rows[j]
        rows.append(acc / L[i, i])
    return cs.vertcat(*rows)


def _upper_solve(R: cs.SX, b: cs.SX) -> cs.SX:
    """x with R x = b for an upper-triangular R (n, n) and b (n, k), by back substitution."""
    n = R.shape[0]
    rows = [None] * n
    for i in reversed(range(n)):
        acc = b[i, :]
        for j in range(i + 1, n):
            acc = acc - R[i, j] * rows[j]
        rows[i] = acc / R[i, i]
    return cs.vertcat(*rows)


def chol_solve(R: cs.SX, y: cs.SX) -> cs.SX:
    """M^-1 y for M = R' R, R upper triangular (y: (n, k))."""
    return _upper_solve(R, _lower_solve(R.T, y))


def spd_inverse(M: cs.SX) -> cs.SX:
    """M^-1 of a symmetric positive definite M (a mass matrix), by its Cholesky factor."""
    return chol_solve(cs.chol(M), cs.SX.eye(M.shape[0]))
