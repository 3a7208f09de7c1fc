"""An arm from its URDF alone: the file checked (:func:`cogsym.declare.urdf_tree.check_urdf`), then
every choice a controller needs derived.

:func:`derive_arm` then derives, from the file alone (each choice can be given instead,
the ``[robot]`` table of :data:`ROBOT_KEYS`, or a parameter of ``params``):

* **joints**: the revolute and continuous joints on the path from ``base`` (default: the
  root link) to ``end_effector`` (default: the arm's tool frame, the leaf reached through the
  most such joints that no joint of :func:`gripper_joints` leads to); every other joint
  (a gripper's, mimic joints) is fixed;
* **control spheres**: every moving link's collision geometry (boxes, cylinders and
  spheres through their bounding boxes, meshes through their vertices, read by trimesh) is
  covered by at most :data:`MAX_SPHERES_PER_LINK` spheres: the points lie in a cylinder of
  radius r about their principal axis, of length L; cut into k = min(MAX, ceil(L / 2r))
  slabs of length s = L / k, each slab lies in the sphere of radius sqrt(r^2 + (s/2)^2)
  about its centre, so the spheres cover the geometry's convex hull (a sphere whose centre
  the joints do not move is left out: its distance to an obstacle is a constant). The end
  effector's origin is a sphere of radius 0;
* **home**: the posture of largest manipulability sqrt(det(J J^T)) (J the end effector's
  position Jacobian) inside the middle half of each joint's range (continuous joints in
  [-pi, pi]) with the end effector above the base and 0.3-0.5 reach out from it (reach: the
  sum of the chain's joint offsets), from a fixed set of starts;
* **task and obstacle** (derived together, or given together: ``scenario.ref_center_m``,
  ``ref_radius_m``, ``ref_normal``, ``ref_phase_rad``, ``safety.obstacles_m``, ``d_safe_m``):
  a horizontal circle (the study's period) of radius r = min(0.15 m, reach / 6) through the
  end effector's home position, its centre r further out from the base (else in, else
  aside); the obstacle sphere (radius r / 3) sits at the circle's far point, r / 5 aside
  along the tangent; r halves (at most 3 times) until the run's own reference (the
  minimum-norm continuation of :func:`~cogsym.declare.robots.follow_path` from home, over the
  run's turns at :data:`PATH_SAMPLES` points a turn) stays within the middle 90 % of the joint
  ranges, away from singularities (J's least singular value at least :data:`PATH_SINGULAR` of
  home's) and on one branch (no joint jumps by more than :data:`PATH_JUMP_RAD`), and, at home,
  every control sphere but the end effector's is clear of the obstacle by its radius. Positions are
  measured from the base link's origin (its axes are the world's);
* **rate and gains**: a 1 kHz loop (``sim.dt_s = 0.001``, a torque controller's usual
  rate); linear class-K gains k = min(0.02 / dt, sqrt(a_min / r), k_b / 2) for the obstacles and
  the joint speeds and 2 k for the joint limits. a_min = min_j (tau_max_j - |G_j|) / M_jj
  at home is the smallest joint acceleration the motors give against gravity (a relative-degree-2 row
  asks k^2 times its distance of acceleration where it starts), k dt <= 0.02 keeps the sampled row
  close to the continuous one, and k_b is the braking rate (:meth:`_Kinematics.braking_rate`): the
  largest rate at which the motors, at the human's largest authority alpha = 1 - eps, can brake the
  whole arm, qdd = -k_b qd, at every one of :data:`BRAKE_STATES` seeded states of the joint box at the
  speed bound. Braking at a rate k_b' in [k_0, k_0 + k_1] meets a joint-limit row of gains (k_0, k_1)
  wherever its chain is >= 0 (it asks qdd_j <= -k_0 qd_j + k_1 psi_1 toward the limit), the speed row
  everywhere (it lowers every speed), and a sphere row of gains (k, k) at k_b' = 2 k up to its
  velocity-product term 2 e'(Jdot qd): braking at 2 k <= k_b meets them all; with larger gains a
  state of the operating set near a joint limit at speed asks more deceleration than the motors
  have, and the envelope is 0. k_b is a sampled minimum, not a bound: the envelope checks the rest;
* as for every URDF arm: the inertia-weighted QP metric, the Gauss-Newton MPC Hessian and
  the hold rows' speed row to order 2 (see docs/guides/urdf-arms.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.declare.barriers import ControlSphere
from cogsym.declare.robots import follow_path
from cogsym.declare.urdf_tree import (UrdfTree, c_identifier, check_urdf, gripper_joints, model_name, origin_transform,
                                      read_mesh, resolve_mesh, urdf_error, xyz)
from cogsym.errors import ModelError

#: the keys of a ``[robot]`` table (TOML) / a registry entry: the file, its frames and the
#: derived choices that can be given instead
ROBOT_KEYS = ("urdf", "end_effector", "base", "joints", "home", "spheres", "params")
# ASSUMPTION (arms from a URDF, not in the paper): the derivation's rules of thumb, each a default a
# [robot] table or --config overrides (cogsym describe prints them): at most 2 covering spheres a
# link; home in the middle half of the ranges, 0.3-0.5 reach out; a circle of min(0.15 m, reach / 6)
# (the registered arms' 0.15 m) with an obstacle of a third of its radius, r / 5 aside; its reference
# within 90 % of the ranges, no joint jumping more than 0.2 rad between 200 points a turn and J's least
# singular value above 5 % of home's; a 1 kHz loop (a torque controller's usual rate); class-K gains
# k = min(0.02 / dt, sqrt(a_min / r), k_b / 2) (k_b: the braking rate) and 2 k for the joint limits
# (the Panda's ratio); a gripper's joints told by mimic tags and names (GRIPPER_WORDS), which URDFs share
# by habit, not by rule; and the human-torque bound taken from the arm's envelope (tau_h_max_rule =
# "envelope"), since Table 1's 1 N m lies outside the envelope of every URDF arm measured.
MAX_SPHERES_PER_LINK = 2
#: parameters every URDF arm takes unless told otherwise (see the module docstring)
URDF_ARM_PARAMS = {
    "safety": {"hold_taylor_order": 2},
    "mpc": {"hessian": "gauss-newton"},
    "control": {"qp_metric": "inertia"},
}
DT_S = 0.001
#: every parameter :func:`derive_arm` may set (those a caller sets itself are not derived)
DERIVED = {"safety": ("hold_taylor_order", "obstacles_m", "d_safe_m", "tau_h_max_rule"), "mpc": ("hessian",),
           "control": ("qp_metric", "class_k_obs", "class_k_joint", "class_k_v"), "sim": ("dt_s",),
           "scenario": ("ref_center_m", "ref_radius_m", "ref_normal", "ref_phase_rad")}
INNER = 0.9  # the fraction of each joint's range the task's reference keeps to
HOME_INNER = 0.5  # and home
#: the check of a derived task: the run's reference followed at this many points a turn of the circle,
#: no joint moving more than PATH_JUMP_RAD between two of them, J's least singular value at least
#: PATH_SINGULAR of home's
PATH_SAMPLES, PATH_JUMP_RAD, PATH_SINGULAR = 200, 0.2, 0.05
BRAKE_STATES = 2000  # the states the braking rate is taken over (each at two speeds)


def _origin(element) -> tuple[np.ndarray, np.ndarray]:
    T = origin_transform(element.find("origin") if element is not None else None)
    return T[:3, 3], T[:3, :3]


def collision_points(tree: UrdfTree, link: str) -> np.ndarray:
    """Points (k, 3) in ``link``'s axes whose convex hull contains its collision geometry."""
    pts = []
    for col in tree.links[link].findall("collision"):
        p, R = _origin(col)
        geo = col.find("geometry")
        shape = geo[0] if geo is not None and len(geo) else None
        if shape is None:
            continue
        if shape.tag == "mesh":
            file = resolve_mesh(tree.path, shape.get("filename"))
            try:
                local = read_mesh(file, xyz(shape, "scale", [1, 1, 1]))[0]
            except ModelError as exc:
                raise urdf_error(tree.path, f"link {link!r}: {exc}") from None
        else:
            if shape.tag == "box":
                half = 0.5 * xyz(shape, "size", [0, 0, 0])
            elif shape.tag in ("cylinder", "capsule"):
                r, length = (_length(tree, link, shape, k) for k in ("radius", "length"))
                half = np.array([r, r, 0.5 * length + (r if shape.tag == "capsule" else 0.0)])
            elif shape.tag == "sphere":
                half = np.full(3, _length(tree, link, shape, "radius"))
            else:
                raise urdf_error(tree.path, f"link {link!r}: collision geometry <{shape.tag}> is not a URDF shape")
            local = half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        pts.append(local @ R.T + p)
    return np.vstack(pts) if pts else np.zeros((0, 3))


def cover(points: np.ndarray, max_spheres: int = MAX_SPHERES_PER_LINK) -> list[tuple[np.ndarray, float]]:
    """At most ``max_spheres`` spheres (centre, radius) whose union contains the convex hull of
    ``points`` (k, 3): the slabs of their bounding cylinder about the principal axis (its sign
    fixed so that its largest component is positive: the same spheres, in the same order, on
    every machine). Centres are rounded to 0.1 mm and radii up to the next 0.1 mm above what the
    rounding of the centre can cost, so the rounded spheres still cover."""
    c0 = points.mean(axis=0)
    d = points - c0
    axis = np.linalg.svd(d, full_matrices=False)[2][0] if len(points) > 1 else np.array([1.0, 0.0, 0.0])
    axis = axis * (1.0 if axis[np.argmax(np.abs(axis))] > 0 else -1.0)
    t = d @ axis
    r = float(np.max(np.linalg.norm(d - np.outer(t, axis), axis=1)))
    t0, t1 = float(t.min()), float(t.max())
    length = t1 - t0
    k = 1 if length <= 2 * r else max_spheres if r == 0 else min(max_spheres, math.ceil(length / (2 * r)))
    s = length / k
    radius = math.sqrt(r**2 + (s / 2) ** 2)
    out = []
    for i in range(k):
        c = np.round(c0 + (t0 + (i + 0.5) * s) * axis, 4)
        grown = radius + float(np.linalg.norm(c - (c0 + (t0 + (i + 0.5) * s) * axis)))
        out.append((c, math.ceil(grown * 1e4) / 1e4))
    return out


def _length(tree: UrdfTree, link: str, shape, key: str) -> float:
    try:
        v = float(shape.get(key))
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        raise urdf_error(tree.path, f"link {link!r}: <{shape.tag} {key}={shape.get(key)!r}> in <collision>; expected a "
                                "length >= 0 m")
    return v


def covering_spheres(tree: UrdfTree, links: list[str], end_effector: str) -> tuple[ControlSphere, ...]:
    """The control spheres of :func:`cover` on each of ``links``, and the end effector's origin."""
    out = [ControlSphere("ee", end_effector, (0.0, 0.0, 0.0), 0.0)]
    for link in links:
        pts = collision_points(tree, link)
        if len(pts):
            for i, (c, r) in enumerate(cover(pts)):
                out.append(ControlSphere(f"{c_identifier(link)}_{i}", link, tuple(float(v) for v in c), r))
    return tuple(out)


# the derivation -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArmDerivation:
    """Every choice of an arm from its URDF: the robot table (``robot``: urdf, base, end_effector,
    joints, home, spheres), the parameters derived (``params``: tables), and how each was found
    (``notes``: key -> text, for ``cogsym describe``)."""

    name: str
    robot: dict
    params: dict
    notes: dict
    arm: Any = field(default=None, repr=False, compare=False)


def robot_table(table: Mapping, where: str = "[robot]") -> dict:
    """``table`` checked: only :data:`ROBOT_KEYS`, ``urdf`` given, each value of its type; the URDF's
    path made absolute (it names the model, so one file is one model from any directory)."""
    if not isinstance(table, Mapping):
        raise ModelError(f"{where} = {table!r}: expected a table (urdf = \"arm.urdf\", end_effector = ...)")
    unknown = sorted(set(table) - set(ROBOT_KEYS))
    if unknown:
        raise ModelError(f"{where}: unknown key {unknown[0]!r}; the keys are {', '.join(ROBOT_KEYS)}")
    if not isinstance(table.get("urdf"), (str, Path)):
        raise ModelError(f"{where}: urdf = {table.get('urdf')!r}; expected the path of the arm's URDF file")
    out = dict(table)
    out["urdf"] = str(Path(out["urdf"]).expanduser().resolve())
    for key in ("end_effector", "base"):
        if key in out and not isinstance(out[key], str):
            raise ModelError(f"{where}: {key} = {out[key]!r}; expected a link name")
    if "joints" in out and not (isinstance(out["joints"], (list, tuple)) and out["joints"]
                                and all(isinstance(j, str) for j in out["joints"])):
        raise ModelError(f"{where}: joints = {out['joints']!r}; expected a non-empty list of joint names")
    if "home" in out and not (isinstance(out["home"], (list, tuple))
                              and all(isinstance(v, (int, float)) and math.isfinite(v) for v in out["home"])):
        raise ModelError(f"{where}: home = {out['home']!r}; expected a list of joint angles (rad)")
    if "params" in out:
        tables = out["params"]
        if not isinstance(tables, Mapping) or not all(isinstance(v, Mapping) for v in tables.values()):
            raise ModelError(f"{where}: params = {tables!r}; expected tables of parameters ({{ sim = {{ dt_s = ... }} }})")
        bad = [f"{sec}.{key}" for sec, values in tables.items() for key in values if key not in DERIVED.get(sec, ())]
        if bad:
            raise ModelError(f"{where}: params sets {bad[0]}, which is not derived for an arm (set it in its own "
                             f"[{bad[0].split('.')[0]}] table); derived: "
                             + ", ".join(f"{sec}.{k}" for sec, keys in DERIVED.items() for k in keys))
    if "spheres" in out:
        if not isinstance(out["spheres"], (list, tuple)):
            raise ModelError(f"{where}: spheres = {out['spheres']!r}; expected a list of tables")
        spheres = []
        for i, sp in enumerate(out["spheres"]):
            if isinstance(sp, ControlSphere):
                spheres.append(sp)
                continue
            if not isinstance(sp, Mapping) or not {"name", "frame"} <= set(sp) or set(sp) - {"name", "frame", "offset", "radius_m"}:
                raise ModelError(f"{where}: spheres[{i}] = {sp!r}; expected a table with name, frame, offset "
                                 "([x, y, z] m) and radius_m")
            try:
                spheres.append(ControlSphere(sp["name"], sp["frame"], tuple(sp.get("offset", (0.0, 0.0, 0.0))),
                                             sp.get("radius_m", 0.0)))
            except TypeError:
                raise ModelError(f"{where}: spheres[{i}] = {sp!r}; offset is [x, y, z] m and radius_m a number") from None
        out["spheres"] = tuple(spheres)
    return out


def derive_arm(table: Mapping, params=None, chosen: Mapping[str, Mapping] | None = None) -> ArmDerivation:
    """Every choice of the arm of ``table`` (a ``[robot]`` table: :data:`ROBOT_KEYS`, urdf required)
    that it does not give, and every parameter of the module docstring that ``chosen`` (tables of
    parameters the caller sets itself) does not set; ``params`` (default Params()) supplies the
    rest (the human-torque bound, the period of the task)."""
    from cogsym.declare.params import Params
    from cogsym.declare.urdf import UrdfArm

    table = robot_table(table)
    table.pop("params", None)
    chosen = {sec: dict(v) for sec, v in (chosen or {}).items()}
    path = Path(table["urdf"])
    tree, base, ee, actuated = check_urdf(path, table.get("base"), table.get("end_effector"), table.get("joints"),
                                          meshes="spheres" not in table)
    gripper = {name: why for name, why in gripper_joints(tree).items() if name not in actuated}
    notes = {"base": "the root link" if "base" not in table else "given",
             "end_effector": ("the tool frame: the leaf reached through the most joints, not behind a gripper's joint"
                              if "end_effector" not in table else "given")}
    joints = tuple(actuated)
    notes["joints"] = ("the revolute and continuous joints from base to end effector (the others fixed)"
                       if "joints" not in table else "given")
    if gripper:
        notes["gripper"] = "fixed as a gripper's: " + "; ".join(f"{n} ({why})" for n, why in gripper.items())
    links = tree.below(tree.joints[joints[0]].child)
    base_params = params or Params()
    params = Params.from_dict(chosen, base=base_params)
    robot = UrdfArm.from_urdf(path, joints, ee, name=model_name(path), gravity=params.arm.gravity_m_s2,
                            home=table.get("home"), base=base)
    kin = _Kinematics(robot)
    lo, hi = (np.array(v, float) for v in (robot.limits.lower, robot.limits.upper))
    box_lo, box_hi = _inner(lo, hi, INNER)
    chain = tree.path_joints(base, ee)
    first = min(i for i, j in enumerate(chain) if j.name in joints)
    reach = sum(float(np.linalg.norm(_origin(j.element)[0])) for j in chain[first + 1:])
    kin.origin = np.asarray(robot.frame_position(base, np.zeros(robot.n)), float).ravel()
    if "home" in table:
        home, notes["home"] = np.asarray(table["home"], float), "given"
    else:
        home = kin.most_manipulable(*_inner(lo, hi, HOME_INNER), reach)
        robot.home = tuple(float(v) for v in home)
        notes["home"] = "the most manipulable posture in the middle half of the ranges, end effector above the base"
    if "spheres" in table:
        spheres, notes["spheres"] = tuple(table["spheres"]), "given"
    else:
        spheres = tuple(sp for sp in covering_spheres(tree, links, ee) if kin.moves(sp, lo, hi))
        notes["spheres"] = (f"the collision geometry of each moving link covered by <= {MAX_SPHERES_PER_LINK} "
                            "spheres, and the end effector's origin")
    derived: dict[str, dict] = {sec: dict(v) for sec, v in URDF_ARM_PARAMS.items()}

    def unset(sec: str, key: str) -> bool:
        return key not in chosen.get(sec, {})

    dt = params.sim.dt_s if not unset("sim", "dt_s") else DT_S
    if unset("sim", "dt_s"):
        derived.setdefault("sim", {})["dt_s"] = DT_S
        notes["sim.dt_s"] = "a 1 kHz torque loop"
    scen = ("ref_center_m", "ref_radius_m", "ref_normal", "ref_phase_rad")
    task_keys = [("scenario", k) for k in scen] + [("safety", "obstacles_m"), ("safety", "d_safe_m")]
    given = [f"{sec}.{k}" for sec, k in task_keys if not unset(sec, k)]
    if given and len(given) < len(task_keys):
        raise ModelError(f"robot {robot.name!r}: {', '.join(given)} given, but not "
                         + ", ".join(f"{sec}.{k}" for sec, k in task_keys if unset(sec, k))
                         + ": the task and its obstacle are derived together or given together")
    if not given:
        task = kin.task(home, box_lo, box_hi, reach, spheres, params.sim.T_total_s / params.scenario.ref_period_s)
        derived.setdefault("scenario", {}).update({k: task[k] for k in scen})
        derived.setdefault("safety", {}).update({"obstacles_m": task["obstacles_m"], "d_safe_m": task["d_safe_m"]})
        notes["task"] = (f"a horizontal circle of radius {task['ref_radius_m']:g} m through the home position, the "
                         f"obstacle (radius {task['d_safe_m']:g} m) at its far point")
        length = task["ref_radius_m"]
    else:
        length = params.scenario.ref_radius_m
    gains = ("class_k_obs", "class_k_joint", "class_k_v")
    if any(unset("control", k) for k in gains):
        a_min, joint = kin.acceleration_authority(home)
        if a_min <= 0:
            raise ModelError(f"robot {robot.name!r}: joint {joint!r} cannot hold the arm against gravity at home "
                             f"(its <limit effort> is below the gravity torque there); give [robot] home, or "
                             "[control] class_k_obs, class_k_joint and class_k_v")
        speeds = np.minimum(np.asarray(robot.limits.velocity, float), params.safety.v_max_rad_s)
        k_b = kin.braking_rate(lo, hi, speeds, _applied_torque(robot, params))
        if k_b <= 0:
            raise ModelError(f"robot {robot.name!r}: its motors' efforts do not cover the bias (gravity and the "
                             "velocity products) everywhere in the joint ranges at the speed bound; lower "
                             "[safety] v_max_rad_s, or give [control] class_k_obs, class_k_joint and class_k_v")
        k = two_digits_down(min(0.02 / dt, math.sqrt(a_min / length), k_b / 2))
        derived.setdefault("control", {}).update({key: v for key, v in (("class_k_obs", [k, k]),
                                                  ("class_k_joint", [2 * k, 2 * k]), ("class_k_v", k)) if unset("control", key)})
        notes["control.class_k"] = (f"k = min(0.02/dt = {0.02 / dt:g}, sqrt(a_min / r) = "
                                    f"{math.sqrt(a_min / length):.3g}, k_b / 2 = {k_b / 2:.3g}) with a_min = "
                                    f"{a_min:.3g} rad/s^2 ({joint}) and the braking rate k_b = {k_b:.3g} /s")
    if unset("safety", "tau_h_max_Nm") and unset("safety", "tau_h_max_rule"):
        derived.setdefault("safety", {})["tau_h_max_rule"] = "envelope"
        notes["safety.tau_h_max_rule"] = ("a run that gives no --tau-h-max takes the envelope's bound, rounded down to "
                                          "two digits (tau_h_max_Nm where there is none)")
    for sec, values in chosen.items():  # what the caller sets is not derived
        for key in values:
            derived.get(sec, {}).pop(key, None)
    derived = {sec: v for sec, v in derived.items() if v}
    robot_out = {"urdf": str(path), "base": base, "end_effector": ee, "joints": list(joints),
                 "home": [float(v) for v in home], "spheres": spheres}
    return ArmDerivation(model_name(path), robot_out, derived, notes, robot)


def _applied_torque(robot, params) -> np.ndarray:
    """Each joint's bound on the torque the motor applies, (1 - alpha) tau_r, at alpha = 1 - eps (the
    human's largest authority): (1 - alpha) :func:`~cogsym.declare.params.tau_r_bound` of its effort."""
    from cogsym.declare.params import tau_r_bound

    eps = params.authority.eps
    return eps * tau_r_bound(params, robot.limits.effort, 1.0 - eps)


def two_digits_down(k: float) -> float:
    """k rounded down to two significant digits (a gain that is not above the bound it was taken from)."""
    if not k > 0:
        return k
    digits = 1 - math.floor(math.log10(k))
    return math.floor(k * 10.0**digits + 1e-9) / 10.0**digits


def _inner(lo: np.ndarray, hi: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The middle ``fraction`` of each joint's range ([-pi, pi] scaled alike for a continuous joint)."""
    lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
    return lo + 0.5 * (1 - fraction) * (hi - lo), hi - 0.5 * (1 - fraction) * (hi - lo)


class _Kinematics:
    """Numeric forward kinematics, Jacobian and dynamics of a UrdfArm (CasADi Functions of q)."""

    def __init__(self, robot):
        import casadi as cs

        self.robot = robot
        q = cs.SX.sym("q", robot.n)
        p = robot.end_effector(q)
        self.fk = cs.Function("fk", [q], [p, cs.jacobian(p, q)])
        self.dyn = cs.Function("dyn", [q], [robot.mass_matrix(q), robot.gravity(q)])
        qd = cs.SX.sym("qd", robot.n)
        self.net = cs.Function("net", [q, qd], [robot.mass_matrix(q) @ qd, robot.bias(q, qd)])
        self.origin = np.zeros(3)  # the base link's origin: positions are measured from it

    def moves(self, sphere, lo, hi) -> bool:
        """Whether the centre of ``sphere`` moves with the joints (one on the first joint's axis
        does not: its barrier would be a constant)."""
        import casadi as cs

        q = cs.SX.sym("q", self.robot.n)
        J = cs.Function("J", [q], [cs.jacobian(self.robot.frame_position(sphere.frame, q, sphere.offset), q)])
        rng = np.random.default_rng(0)
        lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
        return any(np.max(np.abs(np.asarray(J(rng.uniform(lo, hi)), float))) > 1e-9 for _ in range(4))

    def p(self, q) -> np.ndarray:
        return np.asarray(self.fk(q)[0], float).ravel()

    def manipulability(self, q) -> float:
        J = np.asarray(self.fk(q)[1], float)
        return math.sqrt(max(np.linalg.det(J @ J.T), 0.0))

    def most_manipulable(self, lo: np.ndarray, hi: np.ndarray, reach: float) -> np.ndarray:
        from scipy.optimize import minimize

        z0 = self.origin[2]
        mid = 0.5 * (lo + hi)
        starts = [mid] + [mid + s * 0.4 * (hi - lo) * np.array([(-1) ** (i + j) for i in range(len(mid))])
                          for j, s in enumerate((1.0, -1.0, 0.5, -0.5))]

        def cost(q):
            w = self.manipulability(q)
            p = self.p(q) - self.origin
            d = math.hypot(p[0], p[1])
            off = max(0.0, 0.05 - p[2]) ** 2 + max(0.0, d - 0.5 * reach) ** 2 + max(0.0, 0.3 * reach - d) ** 2
            return -math.log(w + 1e-9) + 1e3 * off + 1e-2 * float(np.sum(((q - mid) / (hi - lo)) ** 2))

        best = None
        for q0 in starts:
            res = minimize(cost, np.clip(q0, lo, hi), method="L-BFGS-B", bounds=list(zip(lo, hi)),
                           options={"maxiter": 200})
            if best is None or res.fun < best.fun:
                best = res
        if self.p(best.x)[2] < z0:
            raise ModelError(f"robot {self.robot.name!r}: no posture in the middle of the joint ranges puts the end "
                             "effector above the base; give [robot] home")
        return np.round(best.x, 4)

    def _follows(self, home, center, r, phase, e1, e2, lo, hi, turns: float) -> bool:
        """Whether the run's reference (:func:`~cogsym.declare.robots.follow_path` from ``home``, as
        :mod:`cogsym.sim.references` computes it) follows ``turns`` turns of the circle, sampled at
        :data:`PATH_SAMPLES` points a turn, inside [lo, hi], without a jump of more than :data:`PATH_JUMP_RAD`
        between points (a change of branch) and with the smallest singular value of J at least
        :data:`PATH_SINGULAR` of home's (no singularity near the path)."""
        ph = phase + 2 * np.pi * np.arange(int(math.ceil(turns * PATH_SAMPLES)) + 1) / PATH_SAMPLES
        points = center + r * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)

        def pj(q):
            p, J = self.fk(q)
            return np.asarray(p, float).ravel(), np.asarray(J, float)

        Q, failed = follow_path(pj, home, points)
        if failed is not None or np.any(Q < lo) or np.any(Q > hi):
            return False
        if np.max(np.abs(np.diff(np.vstack([home, Q]), axis=0))) > PATH_JUMP_RAD:
            return False
        floor = PATH_SINGULAR * np.linalg.svd(pj(home)[1], compute_uv=False)[-1]
        return all(np.linalg.svd(pj(q)[1], compute_uv=False)[-1] >= floor for q in Q)

    def _clear(self, home, obstacle, radius: float, spheres) -> bool:
        """Whether every control sphere but the end effector's is at least ``radius`` clear of the
        obstacle sphere (centre ``obstacle``, radius ``radius``) at ``home``."""
        import casadi as cs

        q = cs.DM(np.asarray(home, float))
        for sp in spheres:
            if sp.name == "ee":
                continue
            c = np.asarray(self.robot.frame_position(sp.frame, q, sp.offset), float).ravel()
            if np.linalg.norm(c - obstacle) - sp.radius_m - radius < radius:
                return False
        return True

    def task(self, home, lo, hi, reach: float, spheres, turns: float) -> dict:
        p0 = self.p(home)
        out = np.array([p0[0] - self.origin[0], p0[1] - self.origin[1], 0.0])
        u = out / np.linalg.norm(out) if np.linalg.norm(out) > 1e-6 else np.array([1.0, 0.0, 0.0])
        normal = np.array([0.0, 0.0, 1.0])
        e1, e2 = np.eye(3)[0], np.eye(3)[1]  # the circle's axes for this normal (cogsym.sim.references.plane_axes)
        r = min(0.15, reach / 6)
        tangent = np.cross(normal, u)
        for _ in range(4):
            for side in (u, -u, tangent, -tangent):  # the centre out from the base first, then in, then aside
                center = p0 + r * side
                phase = math.atan2(-side @ e2, -side @ e1)
                obstacle = center + r * side + 0.2 * r * np.cross(normal, side)
                if (self._clear(home, obstacle, r / 3, spheres)
                        and self._follows(home, center, r, phase, e1, e2, lo, hi, turns)):
                    return {"ref_center_m": [round(float(v), 4) for v in center], "ref_radius_m": round(r, 4),
                            "ref_normal": [0.0, 0.0, 1.0], "ref_phase_rad": round(phase, 5),
                            "obstacles_m": [[round(float(v), 4) for v in obstacle]], "d_safe_m": round(r / 3, 4)}
            r /= 2
        raise ModelError(f"robot {self.robot.name!r}: the reference follows no horizontal circle through the home "
                         "posture's end effector within the joint ranges; give the task ([scenario] ref_center_m, "
                         "ref_radius_m, [safety] obstacles_m, d_safe_m) or [robot] home")

    def braking_rate(self, lo: np.ndarray, hi: np.ndarray, speeds: np.ndarray, torque: np.ndarray,
                     states: int = BRAKE_STATES) -> float:
        """The largest rate k_b at which the arm can brake, qdd = -k_b qd, that is tau = n - k_b M qd with
        |tau_j| <= ``torque``_j, at every one of ``states`` seeded states: q uniform in the joint box, qd on the
        boundary of the speed bound (sum_j (qd_j / v_j)^2 = 1) and at half of it; 0 where the torque does
        not cover the bias n (gravity and the velocity products) at some state."""
        rng = np.random.default_rng(0)
        lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
        q = rng.uniform(lo, hi, (states, len(lo)))
        d = rng.normal(size=(states, len(lo)))
        d /= np.linalg.norm(d / speeds, axis=1, keepdims=True)
        Mqd, n = (np.asarray(v, float).T for v in self.net.map(2 * states)(np.concatenate([q, q]).T,
                                                                         np.concatenate([d, 0.5 * d]).T))
        room = torque - np.abs(n)
        if np.any(room <= 0):
            return 0.0
        return float((room / np.maximum(np.abs(Mqd), 1e-300)).min())

    def acceleration_authority(self, home) -> tuple[float, str]:
        """min_j (tau_max_j - |G_j|) / M_jj at ``home``, and the joint j that gives it."""
        M, G = (np.asarray(v, float) for v in self.dyn(home))
        tau = np.array(self.robot.limits.effort, float)
        a = (tau - np.abs(G.ravel())) / np.diag(M)
        return float(np.min(a)), self.robot.joints[int(np.argmin(a))]
