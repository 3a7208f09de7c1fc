"""Generate the closed loop of a URDF model against a MuJoCo plant: ``<m>_simulate_mujoco`` in C.

``<m>_simulate_mujoco`` is ``<m>_simulate`` (:mod:`cogsym.codegen.step`) with the arm integrated
by MuJoCo, the loop :class:`cogsym.sim.mujoco_plant.MujocoPlant` runs in Python. Over one sample,
with h = dt / substeps and u, tau_h, alpha, C, F_int held::

    M(q) qdd + bias(q, qd) = (1 - alpha) tau_r + alpha tau_h     MuJoCo (qfrc_applied), one mj_step per sub-step
    (A_dot, T_dot)         = the A, T rows of the model's xdot   one classical RK4 step per sub-step

and p = the end-effector body's origin (``mj_kinematics``) at each sample; the barriers' minimum
over the sub-steps, the clipping of A and T and the authority's advance are ``<m>_simulate``'s.

Its library (:func:`mujoco_loop_sources`, built by
:func:`cogsym.compile.builds.ensure_shared_library` and linked with MuJoCo's C library from the
mujoco wheel, :func:`mujoco_c_library`) holds::

    <m>_step.h          the model's step header as generated (dimensions, offsets, the work struct)
    <m>_mujoco_loop.c   templates/mujoco_loop.c.in: opening the plant (an MJB buffer or MJCF text) and the loop
    <m>_cognitive.c     CasADi's C of ``<m>_cognitive_rate``: the A, T rows of ``xdot``, equations (2)-(3)
                        (the model's ``xdot`` would solve M(q) at every evaluation for rows that do not need it)

The loop calls the model's step, worst-case human and barriers through their addresses in the
model's build (``<m>_model_calls``), so the library depends on the step's header only: a model's
builds that share the header share it, and the model's own build (its hash) is not touched.
"""

from __future__ import annotations

from pathlib import Path
from string import Template

import casadi as cs

from cogsym.codegen.functions import CODEGEN_OPTIONS
from cogsym.codegen.step import generate_step, template
from cogsym.errors import BuildError, MissingExtraError, ParameterError
from cogsym.symbolic.functions import named_function
from cogsym.symbolic.model import Model


def _c_string(text: str) -> str:
    """``text`` as a C string literal: a URDF's names may hold quotes, backslashes or any byte, each
    written as a three-digit octal escape (letters, digits and `` _-./:`` as they are)."""
    return '"' + "".join(chr(b) if chr(b).isalnum() and b < 128 or chr(b) in " _-./:" else f"\\{b:03o}"
                         for b in text.encode()) + '"'


def mujoco_c_library() -> tuple[Path, str]:
    """(the installed mujoco wheel's directory, its libmujoco file name): what the loop links,
    or a MissingExtraError naming the extra that installs it."""
    try:
        import mujoco
    except ImportError:
        raise MissingExtraError("the MuJoCo plant needs mujoco: pip install 'cogsym[robots]' (or pip install "
                             "mujoco)") from None
    root = Path(mujoco.__file__).parent
    libs = sorted(p.name for p in root.glob("libmujoco.so*"))
    if not libs or not (root / "include" / "mujoco" / "mujoco.h").is_file():
        raise ParameterError(f"the compiled MuJoCo loop links MuJoCo's C library, but the mujoco wheel at {root} "
                             "has no libmujoco.so* and include/mujoco/mujoco.h; reinstall mujoco, or run the MuJoCo "
                             "plant in the Python loop (--loop python)")
    return root, libs[-1]


def mujoco_link_flags() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(include flags, link flags) of the loop's library: MuJoCo's header and library, found at run time by rpath."""
    root, lib = mujoco_c_library()
    return (f"-I{root / 'include'}",), (str(root / lib), f"-Wl,-rpath,{root}", "-lm")


def cognitive_function(model: Model) -> cs.Function:
    """``<m>_cognitive_rate(x, u, tau_h, alpha, c_task, f_int) -> AT_dot (2)``: the A, T rows of the
    model's ``xdot`` (the same expressions, so the same arithmetic)."""
    s = model.system
    n = s.n
    ins = {"x": s.x, "u": s.u, "tau_h": s.tau_h, "alpha": s.alpha, "c_task": s.c_task, "f_int": s.f_int}
    return named_function(model.name, "cognitive_rate", ins, {"AT_dot": s.xdot()[2 * n : 2 * n + 2]})


def mujoco_loop_sources(model: Model) -> tuple[str, dict[str, str]]:
    """(the library's name, {file: C source}) of ``model``'s compiled MuJoCo loop; a ParameterError
    for a model not declared from a URDF (the plant is MuJoCo's model of its URDF)."""
    from cogsym.declare.urdf import UrdfArm

    robot = model.spec.robot
    if not isinstance(robot, UrdfArm):
        raise ParameterError(f"the MuJoCo plant needs a robot declared from a URDF (UrdfArm.from_urdf); robot "
                             f"{robot.name!r} of model {model.name!r} is a {type(robot).__name__}")
    m = model.name
    header = generate_step(model)[f"{m}_step.h"]  # the build's own (cogsym.codegen.functions.generate)
    rate = cognitive_function(model)
    cg = cs.CodeGenerator(f"{m}_cognitive.c", CODEGEN_OPTIONS)
    cg.add(rate)
    cognitive_c = cg.dump()
    if "#error" in cognitive_c:
        raise BuildError(f"CasADi could not generate {rate.name()}: the C contains '#error'")
    subs = {
        "m": m, "M": m.upper(), "joint_names": ", ".join(_c_string(j) for j in robot.joints),
        "joint_list": ", ".join(robot.joints).replace("*/", "* /"), "ee_body": _c_string(robot.ee_frame)[1:-1],
        "cog_sz_arg": max(rate.sz_arg(), 1), "cog_sz_res": max(rate.sz_res(), 1), "cog_sz_iw": max(rate.sz_iw(), 1),
        "cog_sz_w": max(rate.sz_w(), 1),
    }
    files = {f"{m}_step.h": header, f"{m}_mujoco_loop.c": Template(template("mujoco_loop.c.in")).substitute(subs),
             f"{m}_cognitive.c": cognitive_c}
    return f"{m}_mujoco_loop", files


#: the model's C functions the loop calls (``<m>_<name>``, step.h), with the step's work as ``void *``
MODEL_CALLS = {
    "step": "(const double *in, double *out, void *work)",
    "worst_human": "(const double *x, double alpha, double tau_h_max, const double *out, double *tau_h, void *work)",
    "barrier_values": "(const double *x, double *h, void *work)",
}


def mujoco_loop_cdef(model: Model) -> str:
    """The cffi declarations of the library and of the model's calls it makes (the step's work as ``void *``)."""
    m = model.name
    return "\n".join([
        *(f"int {m}_{name}{args};" for name, args in MODEL_CALLS.items()),
        "typedef struct {",
        *(f"  int (*{name}){args};" for name, args in MODEL_CALLS.items()),
        f"}} {m}_model_calls;",
        f"typedef struct {m}_mujoco_plant {m}_mujoco_plant;",
        f"{m}_mujoco_plant *{m}_mujoco_open(const char *data, long size, int binary, char *error, int error_size);",
        f"void {m}_mujoco_close({m}_mujoco_plant *plant);",
        f"int {m}_simulate_mujoco({m}_mujoco_plant *plant, const {m}_model_calls *calls, int N, double dt,"
        " double tau_h_max, int method, int human, int substeps, const double *x0, double alpha0,"
        " const double *c_task, const double *f_int, const double *disturbed, const double *q_d, const double *qd_d,"
        " const double *qdd_d, const double *tau_h, double *log_x, double *log_out, double *log_p, double *log_tau_h,"
        " double *log_h_sub, void *work);",
    ])
