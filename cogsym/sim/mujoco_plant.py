"""A plant whose arm is simulated by MuJoCo: a closed loop checked against dynamics no line
of cogsym computed.

:class:`MujocoPlant` has the plant interface of :mod:`cogsym.sim.plants` for a robot
declared from a URDF (:meth:`cogsym.declare.urdf.UrdfArm.from_urdf`). Over one sample,
with h = dt / substeps and the inputs held,

    M(q) qdd + bias(q, qd) = (1 - alpha) tau_r + alpha tau_h           (MuJoCo: qfrc_applied)
    A_dot = -(lambda0 + mu C) A + gamma T (1 - A) + u_A                 (the model's xdot Function)
    T_dot = -beta1 (T - T_base) + beta2 A (1 - T) - beta3 F_int

each integrated by one classical RK4 step per sub-step, and p(q) = the world position of
the end-effector body's origin. A state MuJoCo flags (a NaN, an inf or a value beyond 1e10 in
qpos, qvel or qacc, which it would reset to the initial state) ends the path with NaN rows: the
loop reports the divergence. The compiled loop runs the same plant through MuJoCo's C API
(:mod:`cogsym.sim.mujoco_loop`).

Independent of cogsym (computed by MuJoCo from the URDF text): the mass matrix M
(CRBA), the bias C qd + G (RNE), the link masses of ``mass_scale`` (MuJoCo's own bodies),
the integration (``mj_step``, integrator RK4) and the forward kinematics p
(``mj_kinematics``). Not independent: the attention and trust states A, T (they are not
part of the arm: their rows of the model's ``xdot`` Function, equations (2)-(3) with C and
F_int held, which depend on A, T and u_A alone); the URDF preparation (``urdf_text``
of :class:`~cogsym.declare.urdf.UrdfArm`: uncontrolled joints fixed, visuals, collisions,
dynamics and transmissions dropped), which MuJoCo and adam both read; and which bodies
make up "link i" for ``mass_scale`` (``UrdfArm.link_groups``, checked here against
MuJoCo's kinematic tree).

What the MuJoCo model is made to leave out so that it is the same rigid-body arm as
cogsym's (an arm with no passive forces and no constraints): joint damping, armature,
friction loss and stiffness are zeroed, joint limits, contacts and every constraint are
disabled, and gravity is (0, 0, -g0) of the robot (MuJoCo's default is 9.81). Fixed
links are kept as bodies of their own (``<compiler fusestatic="false"/>``, inserted into
the URDF text), so that each link of ``link_groups`` can be scaled and the end-effector
link is a body.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.errors import MissingExtraError, ModelError, ParameterError
from cogsym.files import unwritable_reason, write_text
from cogsym.integrate import rk4
from cogsym.sim.plants import check_mass_scale, mass_factors


def mujoco_urdf_text(urdf_text: str) -> str:
    """``urdf_text`` with ``<mujoco><compiler fusestatic="false"/></mujoco>`` as the first child
    of ``<robot>`` (an existing ``<mujoco>`` element keeps its other settings)."""
    root = ET.fromstring(urdf_text)
    ext = root.find("mujoco")
    if ext is None:
        ext = ET.Element("mujoco")
        root.insert(0, ext)
    compiler = ext.find("compiler")
    if compiler is None:
        compiler = ET.SubElement(ext, "compiler")
    compiler.set("fusestatic", "false")
    return ET.tostring(root, encoding="unicode")


def mujoco_model(robot, mass_scale=None):
    """MuJoCo's model of ``robot`` (a :class:`~cogsym.declare.urdf.UrdfArm`) made the same rigid-body
    arm as cogsym's (module docstring), its links' masses and inertias ``mass_scale`` (checked) times
    the URDF's: (model, the joints' qpos addresses, their dof addresses, the end-effector body), in
    cogsym's joint order."""
    import mujoco

    n = robot.n
    try:
        m = mujoco.MjModel.from_xml_string(mujoco_urdf_text(robot.urdf_text))
    except ValueError as exc:
        raise ModelError(f"robot {robot.name!r}: MuJoCo cannot load its URDF {robot.urdf_path}: {exc}") from None

    # the controlled joints: exactly n hinges, mapped to cogsym's order
    obj = mujoco.mjtObj
    names = [mujoco.mj_id2name(m, obj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    hinges = all(t == mujoco.mjtJoint.mjJNT_HINGE for t in m.jnt_type)
    if m.njnt != n or m.nv != n or m.nq != n or not hinges or sorted(names) != sorted(robot.joints):
        raise ModelError(f"robot {robot.name!r}: MuJoCo reads {m.njnt} joints ({', '.join(map(str, names))}; "
                         f"nq = {m.nq}, nv = {m.nv}) from its URDF, expected the {n} hinges "
                         f"{', '.join(robot.joints)}")
    jid = [mujoco.mj_name2id(m, obj.mjOBJ_JOINT, j) for j in robot.joints]
    qadr = np.array([m.jnt_qposadr[j] for j in jid])
    dadr = np.array([m.jnt_dofadr[j] for j in jid])

    # the same rigid-body arm as cogsym's: no passive forces, no constraints
    m.dof_damping[:] = 0.0
    m.dof_armature[:] = 0.0
    m.dof_frictionloss[:] = 0.0
    m.jnt_stiffness[:] = 0.0
    m.jnt_limited[:] = 0
    d = mujoco.mjtDisableBit
    m.opt.disableflags |= (d.mjDSBL_CONSTRAINT | d.mjDSBL_CONTACT | d.mjDSBL_LIMIT | d.mjDSBL_EQUALITY
                           | d.mjDSBL_FRICTIONLOSS | d.mjDSBL_SPRING | d.mjDSBL_DAMPER)
    m.opt.gravity[:] = (0.0, 0.0, -robot.g0)
    m.opt.density, m.opt.viscosity = 0.0, 0.0
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4

    # link i: the bodies of link_groups()[i], each moved by joint i in MuJoCo's tree too
    jnt_body = [m.jnt_bodyid[j] for j in jid]
    for i, group in enumerate(robot.link_groups()):
        for link in group:
            b = mujoco.mj_name2id(m, obj.mjOBJ_BODY, link)
            if b < 0:
                raise ModelError(f"robot {robot.name!r}: link {link!r} (of joint {robot.joints[i]!r}) is not a "
                                 "body of the MuJoCo model")
            mover = b
            while mover > 0 and m.body_jntnum[mover] == 0:
                mover = m.body_parentid[mover]
            if mover != jnt_body[i]:
                raise ModelError(f"robot {robot.name!r}: link {link!r} moves with joint {robot.joints[i]!r} in "
                                 "cogsym's link groups but not in MuJoCo's kinematic tree")
            if mass_scale is not None:
                m.body_mass[b] *= mass_scale[i]
                m.body_inertia[b] *= mass_scale[i]
    ee = mujoco.mj_name2id(m, obj.mjOBJ_BODY, robot.ee_frame)
    if ee < 0:
        raise ModelError(f"robot {robot.name!r}: the end-effector link {robot.ee_frame!r} is not a body of the "
                         "MuJoCo model")
    return m, qadr, dadr, ee


def mujoco_plant_xml(robot, mass_scale=None) -> str:
    """MuJoCo's model of ``robot`` (:func:`mujoco_model`, link masses and inertias ``mass_scale``
    times the URDF's) as MJCF text: the XML it loaded, with the model's values."""
    from cogsym.declare.urdf import UrdfArm

    if not isinstance(robot, UrdfArm):
        raise ParameterError(f"a MuJoCo plant is made from a URDF; robot {robot.name!r} is a {type(robot).__name__}")
    try:
        import mujoco
    except ImportError:
        raise MissingExtraError("the MuJoCo plant needs mujoco: pip install 'cogsym[robots]'") from None
    model = mujoco_model(robot, None if mass_scale is None else mass_factors(mass_scale, robot.n))[0]
    with tempfile.TemporaryDirectory(prefix="cogsym-plant-") as tmp:  # mj_saveLastXML writes only files
        mujoco.mj_saveLastXML(str(Path(tmp) / "plant.xml"), model)
        return (Path(tmp) / "plant.xml").read_text()


def save_mujoco_plant(robot, path, mass_scale=None) -> Path:
    """Write :func:`mujoco_plant_xml` to ``path``: the plant of the exported harness
    (``python build.py --export DIR --harness``), or one that differs from the model. Returns the path."""
    text = mujoco_plant_xml(robot, mass_scale)
    out = Path(path)
    why = unwritable_reason(out.parent)
    if why is not None:
        raise ParameterError(f"cannot write the MuJoCo plant {out}: {why}")
    return write_text(out, text)


class MujocoPlant:
    """The arm of ``loaded``'s URDF robot simulated by MuJoCo, link masses (and inertias)
    ``mass_scale`` times the URDF's; A and T by RK4 of the model's own (2)-(3) (see the module docstring)."""

    def __init__(self, loaded: LoadedModel, mass_scale=None):
        from cogsym.declare.urdf import UrdfArm

        robot = loaded.model.spec.robot
        if not isinstance(robot, UrdfArm):
            raise ParameterError(f"the MuJoCo plant needs a robot declared from a URDF (UrdfArm.from_urdf); robot "
                                 f"{robot.name!r} of model {loaded.model.name!r} is a {type(robot).__name__}")
        try:
            import mujoco
        except ImportError as exc:
            raise MissingExtraError(f"the MuJoCo plant needs mujoco: pip install 'cogsym[robots]' (or pip install "
                                 f"mujoco) ({exc})") from None
        self._mj = mujoco
        self.robot = robot
        self.mass_scale = check_mass_scale(loaded, mass_scale)
        self._xdot = loaded["xdot"].bind()  # only its A, T rows are used: (2)-(3)
        self.n = robot.n
        self.model, self._qadr, self._dadr, self._ee = mujoco_model(robot, self.mass_scale)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_setConst(self.model, self.data)  # the constants derived from the (scaled) masses
        # a NaN, an inf or a value beyond 1e10 in qpos, qvel or qacc: MuJoCo resets the state and warns
        w = mujoco.mjtWarning
        self._flags = (w.mjWARN_BADQPOS, w.mjWARN_BADQVEL, w.mjWARN_BADQACC)

    def _set(self, x) -> None:
        n = self.n
        x = np.asarray(x, dtype=float)
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = x[:n]
        self.data.qvel[self._dadr] = x[n : 2 * n]

    def _cognitive(self, s: np.ndarray) -> np.ndarray:
        """(A_dot, T_dot) at (A, T) = s: the model's (2)-(3), the other inputs as set by :meth:`path`."""
        n = self.n
        self._xdot.inputs["x"][2 * n :] = s
        self._xdot()
        return self._xdot.outputs["xdot"][2 * n :].copy()

    def path(self, x, u, tau_h, alpha, c_task, f_int, dt: float, substeps: int) -> np.ndarray:
        n, m, d = self.n, self.model, self.data
        x, u, tau_h = (np.asarray(v, dtype=float).ravel() for v in (x, u, tau_h))
        alpha, c_task, f_int = (float(np.asarray(v).reshape(-1)[0]) for v in (alpha, c_task, f_int))
        self._set(x)
        d.qfrc_applied[self._dadr] = (1.0 - alpha) * u[:n] + alpha * tau_h
        h = dt / substeps
        m.opt.timestep = h
        s = x[2 * n : 2 * n + 2].copy()
        i = self._xdot.inputs
        i["x"][:], i["u"][:], i["tau_h"][:], i["alpha"][:], i["c_task"][:], i["f_int"][:] = (
            x, u, tau_h, alpha, c_task, f_int)
        out = np.empty((substeps, 2 * n + 2))
        for j in range(substeps):
            self._mj.mj_step(m, d)
            if any(d.warning[w].number for w in self._flags):
                out[j:] = np.nan  # MuJoCo reset the state it flagged: the run diverged here
                return out
            s = rk4(self._cognitive, s, h)
            out[j, :n] = d.qpos[self._qadr]
            out[j, n : 2 * n] = d.qvel[self._dadr]
            out[j, 2 * n :] = s
        return out

    def end_effector(self, x) -> np.ndarray:
        self._set(x)
        self._mj.mj_kinematics(self.model, self.data)
        return self.data.xpos[self._ee].copy()

    def mass_matrix_bias(self, x) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's (M (n, n), bias (n,)) at x, in cogsym's joint order (for checks)."""
        m, d = self.model, self.data
        self._set(x)
        self._mj.mj_forward(m, d)
        full = np.zeros((m.nv, m.nv))
        self._mj.mj_fullM(m, d, full)
        return full[np.ix_(self._dadr, self._dadr)], d.qfrc_bias[self._dadr].copy()
