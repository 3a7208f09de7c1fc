"""Robots from a URDF: rigid-body dynamics and kinematics as CasADi SX, by adam.

:class:`UrdfArm` reads a fixed-base serial arm from a URDF file and gives, as SX
expressions of the joint positions ``q`` (n,) and speeds ``qd`` (n,),

    M(q) qdd + bias(q, qd) = tau,   bias = C(q, qd) qd + G(q),   p_F(q), J_F(q) = dp_F/dq

for the end effector and any other link frame F (positions in the world frame, the
Jacobian of the frame origin's velocity in world axes: Pinocchio's
LOCAL_WORLD_ALIGNED). M and the frames come from adam (``adam-robotics[casadi]``: CRBA and
forward kinematics written in CasADi); adam is floating-base, so the base pose is the identity,
its velocity zero, and the joint blocks ``[6:]`` are taken. bias = ID(q, qd, 0) and
G = ID(q, 0, 0) are cogsym's own recursion (:func:`rnea`, below). There is no C matrix in
either; where the theory needs one (Mdot - 2C skew-symmetric) it is the Christoffel C of M
(:func:`cogsym.declare.robots.christoffel`).

The URDF text is prepared before adam (and the MuJoCo plant) read it:

* every joint not in ``joints`` becomes ``fixed`` (adam 0.5.0 fails on any prismatic
  joint in the file, even one it is not asked about, such as the Panda's fingers);
* ``<visual>``, ``<collision>``, ``<dynamics>`` (damping and friction: not modelled),
  ``<transmission>`` and ``<gazebo>`` elements are dropped, and every element of ``<robot>``
  but its links, joints and materials (a ``<ros2_control>`` block, which adam's parser reports);
* URDF's defaults are written out where the file leaves them (adam needs them): a joint's or
  an inertial's ``<origin>`` (the identity) and a revolute joint's ``<axis>`` (x).

Per-link dynamics (``link_dynamics``, which the mass-uncertainty margin and a plant with
other masses need): link i is every body that moves rigidly with joint i (its child link
and the links fixed to it). (M_i, n_i) is the dynamics of the same arm with every other
body's inertia set to zero: M and bias are linear in the bodies' inertial parameters, so
M = sum M_i and bias = sum n_i exactly, and scaling link i's mass with its inertia scales
(M_i, n_i).

The inverse dynamics ID(q, qd, a) = M(q) a + bias(q, qd) (``inverse_dynamics``, whose
derivative the MPC's stage Jacobian and the hold rows' jerk need) is cogsym's own recursive
Newton-Euler pass over the URDF's tree (:func:`rnea`), with the joint accelerations as an input,
which adam's RNEA does not take; it and its Jacobian in (q, qd) are smaller than adam's M a + bias
and its Jacobian (tests/test_urdf.py checks them against Pinocchio's rnea and its derivatives).

A control sphere's motion (``point_motion``: the point, its Jacobian, the Jacobian's rate and the two
rates the hold rows need) is a recursion over the joints' world axes (:func:`point_motion`), a few
cross products per joint, where differentiating adam's forward kinematics takes several times as
many instructions (tests/test_hold_rows.py holds the rows built on it to the derivatives of psi).

Limits come from each joint's ``<limit>``: ``lower``/``upper`` (a ``continuous`` joint
has none), ``velocity`` and ``effort`` (missing or 0: no limit).
"""

from __future__ import annotations

import functools
import hashlib
import math
import xml.etree.ElementTree as ET
from functools import cached_property
from pathlib import Path
from typing import Any

import casadi as cs
import numpy as np

from cogsym.declare.robots import JointLimits, PointMotion, Robot, christoffel
from cogsym.declare.urdf_tree import ACTUATED, check_urdf, model_name, read_urdf, rpy_matrix, xyz
from cogsym.errors import MissingExtraError, ModelError

#: the elements of <robot> kept in the URDF text (others, such as ros2_control, are dropped)
KEPT = ("link", "joint", "material")
#: elements dropped from the URDF text (see the module docstring)
DROPPED = ("visual", "collision", "dynamics", "transmission", "gazebo", "safety_controller", "calibration", "mimic")


def _rotation(e: cs.DM, angle: cs.SX) -> cs.SX:
    """Rot(e, angle) about the unit axis e, by Rodrigues' formula."""
    c, s = cs.cos(angle), cs.sin(angle)
    return c * cs.DM.eye(3) + (1 - c) * (e @ e.T) + s * cs.skew(e)


@functools.lru_cache(maxsize=16)
def _outward(urdf_text: str, joints: tuple[str, ...]) -> tuple[str, tuple]:
    """(the root link, the joints outward from it, breadth first): each joint as (parent link, child link,
    origin offset p (3, 1), origin rotation R0 (3, 3), unit axis e (3, 1) or None for a fixed joint,
    index k in ``joints`` or None), all numbers, read once per text (every sphere's motion and each RNEA
    walk the same tree; callers must not change the arrays). ModelError unless the tree has one root and
    reaches every joint of ``joints``."""
    root = ET.fromstring(urdf_text)
    index = {name: k for k, name in enumerate(joints)}
    children: dict[str, list] = {}
    for joint in root.findall("joint"):
        children.setdefault(joint.find("parent").get("link"), []).append(joint)
    child_links = {j.find("child").get("link") for js in children.values() for j in js}
    links = [link.get("name") for link in root.findall("link")]
    roots = [name for name in links if name not in child_links]
    if len(roots) != 1:
        raise ModelError(f"URDF: {len(roots)} root links ({', '.join(roots) or 'none'}); a fixed-base arm has one")
    base = roots[0]
    tree, todo = [], [base]
    while todo:
        parent = todo.pop(0)
        for joint in children.get(parent, []):
            origin, child = joint.find("origin"), joint.find("child").get("link")
            p = np.asarray(xyz(origin, "xyz", [0.0, 0.0, 0.0]), float).reshape(3, 1)
            R0 = rpy_matrix(xyz(origin, "rpy", [0.0, 0.0, 0.0]))
            k, e = index.get(joint.get("name")), None
            if k is not None:
                e = np.asarray(xyz(joint.find("axis"), "xyz", [1.0, 0.0, 0.0]), float).reshape(3, 1)
                e = e / np.linalg.norm(e)
            tree.append((parent, child, p, R0, e, k))
            todo.append(child)
    unreached = [j for j in joints if not any(k == index[j] for *_, k in tree)]
    if unreached:
        raise ModelError(f"URDF: joint {unreached[0]!r} is not reached from the root link {base!r}")
    return base, tuple(tree)


def point_motion(urdf_text: str, joints: tuple[str, ...], frame: str, offset, q: cs.SX, qd: cs.SX):
    """The :class:`~cogsym.declare.robots.PointMotion` of the point ``offset`` (in link ``frame``'s axes)
    by a recursion over the joints, in world axes. Joint k turns about its world axis z_k through o_k,
    both fixed on its parent link P_k, which turns at w_P = sum z_i qd_i (i: the joints that move P_k):

        z_k' = w_P x z_k,   z_k'' = w_P'|0 x z_k + w_P x z_k',   w_P'|0 = sum z_i' qd_i,

    a point y of a link B moves at y' = sum_{i moving B} z_i x (y - o_i) qd_i, and with no
    acceleration at y''|0 = sum [z_i' x (y - o_i) + z_i x (y' - o_i')] qd_i (o_i' and o_i''|0 those of
    o_i on P_i). For the point x: J[:, k] = z_k x (x - o_k), its rate z_k' x (x - o_k) + z_k x (x' - o_k'),
    K = Jdot qd and L = sum [z_k''|0 x (x - o_k) + 2 z_k' x (x' - o_k') + z_k x (K - o_k''|0)] qd_k.
    The derivatives of the forward kinematics in q that the same quantities take by automatic
    differentiation (Robot.point_motion) are many times these few cross products."""
    n = q.shape[0]
    base, tree = _outward(urdf_text, joints)
    R = {base: cs.SX.eye(3)}
    pos = {base: cs.SX.zeros(3)}
    moved = {base: []}  # the joints that move each link, base outward
    axes = {}  # k -> (z, z', z''|0, o, o', o''|0)

    def speeds(y, moving):
        """y' and y''|0 of a point y of a link moved by ``moving``."""
        v = sum((cs.cross(axes[i][0], y - axes[i][3]) * qd[i] for i in moving), cs.SX.zeros(3))
        a0 = sum(((cs.cross(axes[i][1], y - axes[i][3]) + cs.cross(axes[i][0], v - axes[i][4])) * qd[i]
                  for i in moving), cs.SX.zeros(3))
        return v, a0

    for parent, child, p, R0, e, k in tree:
        o = pos[parent] + R[parent] @ cs.DM(p)
        Rj = R[parent] @ cs.DM(R0)
        pos[child] = o
        if k is None:
            R[child], moved[child] = Rj, moved[parent]
            continue
        z = Rj @ cs.DM(e)
        w = sum((axes[i][0] * qd[i] for i in moved[parent]), cs.SX.zeros(3))
        dw0 = sum((axes[i][1] * qd[i] for i in moved[parent]), cs.SX.zeros(3))
        dz = cs.cross(w, z)
        ddz = cs.cross(dw0, z) + cs.cross(w, dz)
        axes[k] = (z, dz, ddz, o, *speeds(o, moved[parent]))
        R[child] = Rj @ _rotation(cs.DM(e), q[k])
        moved[child] = moved[parent] + [k]
    if frame not in R:
        raise ModelError(f"URDF: no link {frame!r} reached from the root link {base!r}")
    x = pos[frame] + R[frame] @ cs.DM(np.asarray(offset, float).reshape(3, 1))
    v, K = speeds(x, moved[frame])
    J, Jdot, L = cs.SX.zeros(3, n), cs.SX.zeros(3, n), cs.SX.zeros(3)
    for k in moved[frame]:
        z, dz, ddz, o, do, ddo = axes[k]
        r, dr = x - o, v - do
        J[:, k] = cs.cross(z, r)
        Jdot[:, k] = cs.cross(dz, r) + cs.cross(z, dr)
        L += (cs.cross(ddz, r) + 2 * cs.cross(dz, dr) + cs.cross(z, K - ddo)) * qd[k]
    return PointMotion(x, J, Jdot, K, L)


def rnea(urdf_text: str, joints: tuple[str, ...], g0: float, q: cs.SX, qd: cs.SX, a: cs.SX,
         scale: dict | None = None) -> cs.SX:
    """ID(q, qd, a) = M(q) a + C(q, qd) qd + G(q) of the tree in ``urdf_text`` (joints outside
    ``joints`` fixed), gravity g0 along -z, by the recursive Newton-Euler algorithm in each
    link's own axes (Craig's form). Outward, for joint k from link P to link L with origin
    (p, R0) and unit axis e, R = R0 Rot(e, q_k):

        w_L  = R' w_P + e qd_k
        dw_L = R' dw_P + e a_k + (R' w_P) x (e qd_k)
        a_L  = R' (a_P + dw_P x p + w_P x (w_P x p)),        a_base = (0, 0, g0)

    (a fixed joint has no e terms); each link with mass m, centre c and inertia I about c:
    F = m (a_L + dw_L x c + w_L x (w_L x c)), N = I dw_L + w_L x I w_L + c x F. Inward, each
    link's (F, N) is moved to its parent, (R F, R N + p x R F), and tau_k = e . N_L. ``scale`` maps a
    link's name to a factor on its mass and inertia (both (F, N) scale with it: the tree's ID is linear
    in each body's inertial parameters)."""
    root = ET.fromstring(urdf_text)
    links = {link.get("name"): link for link in root.findall("link")}
    base, tree = _outward(urdf_text, joints)
    zero = cs.SX.zeros(3)
    motion = {base: (zero, zero, cs.SX(cs.DM([0.0, 0.0, g0])))}
    passes = []
    for parent, child, p, R0, e, k in tree:
        p, R = cs.DM(p), cs.SX(cs.DM(R0))
        if k is not None:
            e = cs.DM(e)
            R = R @ _rotation(e, q[k])
        w, dw, acc = motion[parent]
        acc = R.T @ (acc + cs.cross(dw, p) + cs.cross(w, cs.cross(w, p)))
        w, dw = R.T @ w, R.T @ dw
        if e is not None:
            dw = dw + e * a[k] + cs.cross(w, e * qd[k])
            w = w + e * qd[k]
        motion[child] = (w, dw, acc)
        passes.append((parent, child, R, p, e, k))
    wrench = {}
    for name, link in links.items():
        inertial = link.find("inertial")
        if inertial is None or name not in motion:
            wrench[name] = (zero, zero)
            continue
        w, dw, acc = motion[name]
        origin = inertial.find("origin")
        c = cs.DM(xyz(origin, "xyz", [0.0, 0.0, 0.0]))
        Ri = rpy_matrix(xyz(origin, "rpy", [0.0, 0.0, 0.0]))
        el, mass = inertial.find("inertia"), inertial.find("mass")
        if el is None or mass is None:
            raise ModelError(f"URDF: link {name!r} has an <inertial> without <mass> or <inertia>")
        i = {key: float(el.get(key, 0.0)) for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        I = cs.DM(Ri @ np.array([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]],
                                 [i["ixz"], i["iyz"], i["izz"]]]) @ Ri.T)
        F = float(mass.get("value")) * (acc + cs.cross(dw, c) + cs.cross(w, cs.cross(w, c)))
        s = 1.0 if scale is None else scale.get(name, 1.0)
        wrench[name] = (s * F, s * (I @ dw + cs.cross(w, I @ w) + cs.cross(c, F)))
    tau = [cs.SX(0)] * len(joints)
    for parent, child, R, p, e, k in reversed(passes):  # inward
        F, N = wrench[child]
        if k is not None:
            tau[k] = cs.dot(e, N)
        RF = R @ F
        Fp, Np = wrench[parent]
        wrench[parent] = (Fp + RF, Np + R @ N + cs.cross(p, RF))
    return cs.vertcat(*tau)


def _fixed_base_urdf(path: Path, joints: tuple[str, ...]) -> tuple[str, JointLimits, dict[str, str], dict[str, str]]:
    """The prepared URDF text, the joints' limits, each link's parent joint and each joint's
    parent link (see the module docstring)."""
    root = read_urdf(path)
    found = {j.get("name"): j for j in root.findall("joint")}
    missing = [j for j in joints if j not in found]
    if missing:
        movable = [n for n, j in found.items() if j.get("type") in ACTUATED]
        raise ModelError(f"URDF {path}: no joint named {', '.join(map(repr, missing))}; its revolute joints are "
                         f"{', '.join(movable) or '(none)'}")
    for name in joints:
        kind = found[name].get("type")
        if kind not in ACTUATED:
            raise ModelError(f"URDF {path}: joint {name!r} is {kind!r}; cogsym controls revolute and continuous "
                             "joints only (leave it out of joints=, and it is fixed)")
    for name, joint in found.items():
        if name not in joints:
            joint.set("type", "fixed")
    for element in [*root.findall("joint"), *root.iter("inertial")]:  # URDF's defaults, written out for adam
        if element.find("origin") is None:
            ET.SubElement(element, "origin", {"xyz": "0 0 0", "rpy": "0 0 0"})
    for joint in root.findall("joint"):
        if joint.get("type") in ACTUATED and joint.find("axis") is None:
            ET.SubElement(joint, "axis", {"xyz": "1 0 0"})
    for parent in root.iter():
        for child in list(parent):
            if child.tag in DROPPED or (parent is root and child.tag not in KEPT):
                parent.remove(child)
    lower, upper, velocity, effort = [], [], [], []
    for name in joints:
        joint = found[name]
        limit = joint.find("limit")

        def read(key: str, default: float) -> float:
            value = limit.get(key) if limit is not None else None
            try:
                v = float(value) if value is not None else default
            except ValueError:
                raise ModelError(f"URDF {path}: joint {name!r} has <limit {key}={value!r}>, not a number") from None
            return v

        if joint.get("type") == "continuous":
            lo, hi = -math.inf, math.inf
        else:
            lo, hi = read("lower", -math.inf), read("upper", math.inf)
            if not lo < hi:
                raise ModelError(f"URDF {path}: joint {name!r} has lower = {lo} >= upper = {hi}")
        v, e = read("velocity", math.inf), read("effort", math.inf)
        lower.append(lo)
        upper.append(hi)
        velocity.append(v if v > 0 else math.inf)
        effort.append(e if e > 0 else math.inf)
    link_parent_joint = {j.find("child").get("link"): n for n, j in found.items() if j.find("child") is not None}
    joint_parent_link = {n: j.find("parent").get("link") for n, j in found.items() if j.find("parent") is not None}
    text = ET.tostring(root, encoding="unicode")
    return text, JointLimits(*(tuple(v) for v in (lower, upper, velocity, effort))), link_parent_joint, joint_parent_link


class UrdfArm(Robot):
    """A fixed-base arm read from a URDF (see the module docstring).

    ``joints``: the controlled joints, base to tip (every other joint is fixed);
    ``end_effector``: the link whose origin is p(q); ``gravity_m_s2``: gravity along -z
    (9.81 by default, as Pinocchio and MuJoCo use; adam's own default is 9.80665);
    ``home``: a posture inside the limits (default: the middle of each joint's range,
    0 for a continuous joint), where references start their inverse kinematics.
    """

    def __init__(self, name: str, urdf, joints, end_effector: str, *, gravity_m_s2: float = 9.81, home=None):
        try:
            from adam.casadi import KinDynComputations
        except ImportError as exc:
            raise MissingExtraError(f"robot {name!r} from a URDF needs adam: pip install 'cogsym[robots]' (or pip "
                                    f"install 'adam-robotics[casadi]') ({exc})") from None
        self._kdc = KinDynComputations
        self.name = name
        self.urdf_path = Path(urdf)
        self.joints = tuple(str(j) for j in joints)
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ModelError(f"robot {name!r}: joints = {list(self.joints)}; give each controlled joint once")
        self.n = len(self.joints)
        self.ee_frame = str(end_effector)
        if not (isinstance(gravity_m_s2, (int, float)) and math.isfinite(gravity_m_s2) and gravity_m_s2 >= 0):
            raise ModelError(f"robot {name!r}: gravity_m_s2 = {gravity_m_s2!r}; expected a finite number >= 0")
        self.g0 = float(gravity_m_s2)
        self.urdf_text, self.limits, self._link_joint, self._joint_link = _fixed_base_urdf(self.urdf_path, self.joints)
        links = {link.get("name") for link in ET.fromstring(self.urdf_text).findall("link")}
        self.frames = tuple(sorted(links))
        if self.ee_frame not in links:
            raise ModelError(f"robot {name!r}: end_effector = {self.ee_frame!r} is not a link of {self.urdf_path}; "
                             f"its links are {', '.join(self.frames)}")
        lo, hi = np.array(self.limits.lower), np.array(self.limits.upper)
        finite = np.isfinite(lo) & np.isfinite(hi)
        mid = np.where(finite, 0.5 * (np.where(finite, lo, 0.0) + np.where(finite, hi, 0.0)), 0.0)
        self.home = tuple(float(v) for v in (mid if home is None else np.asarray(home, float)))
        if len(self.home) != self.n or not np.all((np.array(self.home) >= lo) & (np.array(self.home) <= hi)):
            raise ModelError(f"robot {name!r}: home = {list(self.home)} must have {self.n} angles within the joint "
                             f"limits [{list(lo)}, {list(hi)}]")
        self._q, self._qd = cs.SX.sym("q", self.n), cs.SX.sym("qd", self.n)
        self._frame_fns: dict[str, cs.Function] = {}

    @classmethod
    def from_urdf(cls, urdf, joints=None, end_effector: str | None = None, *, name: str | None = None,
                  gravity: float = 9.81, home=None, base: str | None = None) -> "UrdfArm":
        """The arm of a URDF file, checked first (:func:`cogsym.declare.urdf_tree.check_urdf`: anything
        cogsym cannot take is a ModelError naming the joint, link or file): ``end_effector`` the link
        whose origin is p(q) (default: the arm's tool frame), ``joints`` the controlled joints base to
        tip (default: the revolute and continuous joints from ``base``, the root link by default, to
        the end effector), ``gravity`` along -z in m/s^2, ``name`` the model's (default: the file's)."""
        _, _, end_effector, joints = check_urdf(urdf, base, end_effector, joints, meshes=False)
        return cls(name or model_name(Path(urdf)), urdf, joints, end_effector, gravity_m_s2=gravity, home=home)

    # adam, once per text -------------------------------------------------------------
    def _adam(self, text: str):
        gravity = np.array([0.0, 0.0, -self.g0, 0.0, 0.0, 0.0])
        return self._kdc(text, list(self.joints), gravity=gravity)

    def _dynamics_of(self, text: str) -> cs.Function:
        """(q, qd) -> (M, bias) of the arm described by ``text``, as one SX Function."""
        kd = self._kinematics if text == self.urdf_text else self._adam(text)
        H, v0 = cs.SX.eye(4), cs.SX.zeros(6)
        q, qd = self._q, self._qd
        M = kd.mass_matrix(H, q)[6:, 6:]
        bias = kd.bias_force(H, q, v0, qd)[6:]
        return cs.Function("dynamics", [q, qd], [M, bias])

    @cached_property
    def _kinematics(self):
        """adam's model of the whole arm (frames and dynamics)."""
        return self._adam(self.urdf_text)

    @cached_property
    def _dynamics(self) -> cs.Function:
        return self._dynamics_of(self.urdf_text)

    @cached_property
    def _links(self) -> tuple[cs.Function, ...]:
        out = []
        for group in self.link_groups():
            mine = set(group)
            part = ET.fromstring(self.urdf_text)
            for link in part.findall("link"):
                inertial = link.find("inertial")
                if inertial is not None and link.get("name") not in mine:
                    link.remove(inertial)
            out.append(self._dynamics_of(ET.tostring(part, encoding="unicode")))
        return tuple(out)

    def link_groups(self) -> tuple[tuple[str, ...], ...]:
        """For each joint i, the links that move rigidly with it (its child and the links fixed
        to that child), which make up "link i"; links before the first joint move with none."""
        groups: list[list[str]] = [[] for _ in self.joints]
        index = {j: i for i, j in enumerate(self.joints)}
        for link in self.frames:
            at, seen = link, set()
            while at in self._link_joint and at not in seen:
                seen.add(at)
                joint = self._link_joint[at]
                if joint in index:
                    groups[index[joint]].append(link)
                    break
                at = self._joint_link[joint]
        return tuple(tuple(g) for g in groups)

    def _frame(self, frame: str) -> cs.Function:
        if frame not in self._frame_fns:
            if frame not in self.frames:
                raise ModelError(f"robot {self.name!r}: no frame {frame!r}; its links are {', '.join(self.frames)}")
            H, q = cs.SX.eye(4), self._q
            T = self._kinematics.forward_kinematics(frame, H, q)
            self._frame_fns[frame] = cs.Function(f"frame_{frame}", [q], [T[:3, 3], T[:3, :3]])
        return self._frame_fns[frame]

    # the Robot interface ---------------------------------------------------------------
    def mass_matrix(self, q: cs.SX) -> cs.SX:
        return self._dynamics(q, cs.SX.zeros(self.n))[0]

    def bias(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        """C(q, qd) qd + G(q) = ID(q, qd, 0), by :func:`rnea` (fewer instructions than adam's, and the
        same graph as its derivatives in the hold rows)."""
        return self._rnea(q, qd, cs.SX.zeros(self.n))

    def gravity(self, q: cs.SX) -> cs.SX:
        return self._rnea(q, cs.SX.zeros(self.n), cs.SX.zeros(self.n))

    def coriolis(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        return christoffel(self.mass_matrix(q), q, qd)

    def end_effector(self, q: cs.SX) -> cs.SX:
        return self.frame_position(self.ee_frame, q)

    def frame_position(self, frame: str, q: cs.SX, offset=(0.0, 0.0, 0.0)) -> cs.SX:
        """The world position of the point ``offset`` (in the frame's own axes) of link ``frame``."""
        p, R = self._frame(frame)(q)
        return p + R @ cs.DM(np.asarray(offset, float).reshape(3, 1))

    def link_dynamics(self, q: cs.SX, qd: cs.SX) -> tuple[tuple[cs.SX, cs.SX], ...]:
        return tuple(tuple(f(q, qd)) for f in self._links)

    def scaled_dynamics(self, q: cs.SX, qd: cs.SX, scale: cs.SX) -> tuple[cs.SX, cs.SX]:
        """By one :func:`rnea` with each link group's bodies scaled: M_s = d ID_s / d a, n_s = ID_s(q, qd, 0)."""
        factors = {link: scale[i] for i, group in enumerate(self.link_groups()) for link in group}
        a = cs.SX.sym("a", self.n)
        ID = rnea(self.urdf_text, self.joints, self.g0, q, qd, a, factors)
        zero = cs.DM.zeros(self.n)
        return cs.substitute(cs.jacobian(ID, a), a, zero), cs.substitute(ID, a, zero)

    def inverse_dynamics(self, q: cs.SX, qd: cs.SX, a: cs.SX) -> cs.SX:
        """M(q) a + bias(q, qd) by cogsym's RNEA of the prepared URDF (:func:`rnea`)."""
        return self._rnea(q, qd, a)

    @cached_property
    def _rnea(self) -> cs.Function:
        a = cs.SX.sym("a", self.n)
        return cs.Function("rnea", [self._q, self._qd, a],
                           [rnea(self.urdf_text, self.joints, self.g0, self._q, self._qd, a)])

    def joint_limits(self) -> JointLimits:
        return self.limits

    def jacobian(self, q: cs.SX) -> cs.SX:
        """The end effector's J(q), by :func:`point_motion`."""
        return self.point_motion(self.ee_frame, (0.0, 0.0, 0.0), q, cs.SX.zeros(self.n)).J

    def jdot_qd(self, q: cs.SX, qd: cs.SX) -> cs.SX:
        """The end effector's Jdot(q, qd) qd, by :func:`point_motion`."""
        return self.point_motion(self.ee_frame, (0.0, 0.0, 0.0), q, qd).K

    def point_motion(self, frame: str, offset, q: cs.SX, qd: cs.SX):
        """By the recursion over the joints of :func:`point_motion`."""
        if frame not in self.frames:
            raise ModelError(f"robot {self.name!r}: no frame {frame!r}; its links are {', '.join(self.frames)}")
        return point_motion(self.urdf_text, self.joints, frame, offset, q, qd)

    def describe(self) -> dict[str, Any]:
        return {
            "type": "UrdfArm",
            "n": self.n,
            "urdf": str(self.urdf_path),
            "urdf_sha256": hashlib.sha256(self.urdf_text.encode()).hexdigest(),
            "joints": list(self.joints),
            "end_effector": self.ee_frame,
            "gravity_m_s2": self.g0,
            "home": list(self.home),
        }


def example_robot_urdf(relative: str) -> Path:
    """A URDF of the installed ``example-robot-data`` package (``pip install cogsym[robots]``),
    e.g. ``"panda_description/urdf/panda.urdf"``; read in place, never copied."""
    import sysconfig

    roots = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    packages = [Path(root) / "cmeel.prefix" / "share" / "example-robot-data" / "robots" for root in sorted(roots)]
    for robots in packages:
        if (robots / relative).is_file():
            return robots / relative
    installed = [robots for robots in packages if robots.is_dir()]
    if installed:
        raise ModelError(f"example-robot-data has no URDF {relative} (under {installed[0]}); give one of its "
                         "robots/<name>_description/urdf/<file>.urdf, or the path of your own URDF")
    raise MissingExtraError(f"the URDF {relative} needs example-robot-data, which is not installed: pip install "
                            "'cogsym[robots]' (or pip install example-robot-data), or give the path of your own URDF")
