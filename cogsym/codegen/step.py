"""Generate the fast loop of a model: one self-contained C control step and a C closed loop.

``<m>_step(in, out, work)`` does everything one sample needs, in C, with no
allocation and no globals (all scratch lives in the caller's ``<m>_work``)::

    authority   (25)-(31)                      the model's ``authority`` Function
    nominal     tau_r,nom (17), u_A,nom (16)   ``control`` and ``regulator`` Functions
    rows        A(x), b(x), delta, h           ``control`` (``nominal`` and ``rows`` as one)
    QP (24)     hard rows exact, soft rows with the quadratic slack penalty, optional torque box,
                solved by cogsym_qp.h; when the hard rows admit no input, the lexicographic
                relaxation (obstacles, joint limits, speed) first, flagged HARD_RELAXED
    check       solved, every row A u - s <= b + tol, multipliers >= 0
    fallback    the computed-torque brake of cogsym.control.cbf_qp if the check fails

The C is written as C: template files in ``cogsym/codegen/templates/`` (package data),
substituted only for names, sizes and compiled-in numbers:

    cogsym_qp.h   the QP, header only, its method and correctness argument (copied as is)
    step.h.in     dimensions, offsets, the status enum, the work struct, signatures
    step.c.in     the step, its batched form, the closed loop ``<m>_simulate``
    bench.c.in    a timing harness (benchmarks only, not exported)

The QP is solved, as in :mod:`cogsym.control.qp`, in scaled slacks v = sqrt(rho) s of the soft rows
and scaled inputs u / QP_SCALE (QP_SCALE = 1 / sqrt(w), ``Model.qp_scale``; 1 in the paper's metric),
where it is the Euclidean projection of z0 = [u_nom / QP_SCALE, 0] onto {z : G z <= h}::

    min 1/2 ||z - z0||^2   s.t.   a_i u <= b_i (hard),   a_i u - v_i / sqrt(rho_i) <= b_i (soft),
                                  |tau_j| <= tau_max,   u = QP_SCALE z_u

The rows' margins are re-evaluated at each QP solution, as in
:meth:`cogsym.control.cbf_qp.CbfQpController.solve`: their share of the state once per step (``control``'s
``hold_z``, ``hold_state``'s z), then ``hold_input`` at
each input (``hold_input_jacobian`` for a row short of its margin).

``<m>_simulate`` runs a whole scenario in C: the step, the human torque (a given series
or the worst case from ``human_directions``), RK4 of ``plant_xdot`` over ``substeps``
sub-steps of the hold with every barrier's minimum over them, A and T clipped to [0, 1],
alpha advanced by the step, exactly as :func:`cogsym.sim.simulate.simulate` does in Python.
The status word is :class:`cogsym.status.Status`, emitted as the header's enum.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from string import Template

from cogsym.declare.barriers import LEVEL_WEIGHT, RELAX_CUSHION, relaxation_levels
from cogsym.errors import ModelError
from cogsym.status import C_STEP_BITS, Status
from cogsym.symbolic.margins import BLEND_STEPS, MARGIN_OVERSHOOT, MARGIN_RTOL, MARGIN_SOLVES
from cogsym.symbolic.model import Model

#: the step's methods; "filter" is the proposed method with the nominal input given (``u_ext``) in place of
#: (16)-(17): the safety filter of another controller (the MPC's, ``mpc.safety_filter``)
METHOD_CODES = {"proposed": 0, "fixed-weight": 1, "no-cbf": 2, "filter": 3}
#: how ``<m>_simulate`` gets the human torque: a given series, or the worst case computed in C
HUMAN_CODES = {"series": 0, "worst-case": 1}
STEP_FUNCTIONS = ("authority", "control", "nominal", "regulator", "hold_input", "hold_input_jacobian",
                  "human_directions", "plant_xdot", "barriers", "kinematics")


@dataclass(frozen=True)
class StepLayout:
    """Offsets of the step's flat input and output arrays (doubles)."""

    n: int
    nx: int
    nu: int
    m: int
    dim_p: int  # the end effector's position: 2 (planar) or 3
    inputs: dict[str, tuple[int, int]]  # name -> (offset, size)
    outputs: dict[str, tuple[int, int]]

    @property
    def n_in(self) -> int:
        return sum(s for _, s in self.inputs.values())

    @property
    def n_out(self) -> int:
        return sum(s for _, s in self.outputs.values())

    @staticmethod
    def of(model: Model) -> "StepLayout":
        system = model.system
        n, nx, nu, m = system.n, system.nx, system.nu, len(model.derived)

        def lay(items):
            off, out = 0, {}
            for name, size in items:
                out[name] = (off, size)
                off += size
            return out

        ins = lay([("x", nx), ("alpha", 1), ("c_task", 1), ("f_int", 1), ("disturbed", 1), ("q_d", n), ("qd_d", n),
                   ("qdd_d", n), ("tau_h_max", 1), ("dt", 1), ("method", 1), ("u_ext", nu)])
        outs = lay([("u", nu), ("u_nom", nu), ("slack", m), ("residual", m), ("h", m), ("delta", m), ("rows_A", m * nu),
                    ("rows_b", m), ("alpha_next", 1), ("alpha_d", 1), ("P", 1), ("sigma", 1), ("alpha_cog", 1),
                    ("status", 1), ("iterations", 1), ("margin_sd", m), ("margin_unc", m)])
        dim_p = model.functions["kinematics"].size1_out("p")
        return StepLayout(n, nx, nu, m, dim_p, ins, outs)


def _macros(model: Model, lay: StepLayout, kin_size: int) -> str:
    M = model.name.upper()
    lines = [f"#define {M}_N {lay.n}", f"#define {M}_NX {lay.nx}", f"#define {M}_NU {lay.nu}", f"#define {M}_M {lay.m}", f"#define {M}_DIM_P {lay.dim_p}",
             f"#define {M}_STEP_N_IN {lay.n_in}", f"#define {M}_STEP_N_OUT {lay.n_out}"]
    for name, (off, _) in lay.inputs.items():
        lines.append(f"#define {M}_IN_{name.upper()} {off}")
    for name, (off, _) in lay.outputs.items():
        lines.append(f"#define {M}_OUT_{name.upper()} {off}")
    for meth, code in METHOD_CODES.items():
        lines.append(f"#define {M}_METHOD_{meth.upper().replace('-', '_')} {code}")
    for human, code in HUMAN_CODES.items():
        lines.append(f"#define {M}_HUMAN_{human.upper().replace('-', '_')} {code}")
    nz, nc = lay.nu + lay.m, lay.m * MARGIN_SOLVES + 2 * lay.n
    lines += ["/* the QP: z = [u, v] (NZ), rows, box and up to MARGIN_SOLVES - 1 margin rows per row (NC), and its scratch */",
              f"#define {M}_QP_NZ {nz}", f"#define {M}_QP_NC {nc}", f"#define {M}_QP_DWORK {2 * nz * nz + 4 * nz + nc}",
              f"#define {M}_QP_IWORK {nz + nc}", f"#define {M}_KIN_SIZE {kin_size}",
              f"#define {M}_MARGIN_SOLVES {MARGIN_SOLVES}",
              f"#define {M}_HOLD_NZ {max(1, model.functions['hold_state'].nnz_out(0))}"]
    return "\n".join(lines)


def _status_enum(M: str) -> str:
    bits = [f for f in Status if f and f in C_STEP_BITS]
    return ",\n".join([f"  {M}_STATUS_OK = 0"] + [f"  {M}_STATUS_{f.name} = {int(f)}" for f in bits])


def template(name: str) -> str:
    """The text of a C template shipped in ``cogsym/codegen/templates/``."""
    return resources.files("cogsym.codegen").joinpath("templates", name).read_text()


def casadi_decls(model: Model) -> str:
    out = []
    for f in model.functions.values():
        out.append(f"int {f.name()}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);")
        out.append(f"int {f.name()}_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w);")
    return "\n".join(out)


def supports_fast_loop(model: Model) -> bool:
    """The compiled step implements the quadratic slack penalty of (24) only."""
    return model.spec.params.control.slack_penalty == "quadratic"


def require_fast_loop(model: Model) -> None:
    if not supports_fast_loop(model):
        raise ModelError(
            "the compiled fast loop implements the quadratic slack penalty of (24); with "
            "control.slack_penalty = 'linear' use the Python loop (--loop python)"
        )


#: the C of Model.tau_r_max for each safety.correction_authority
TAU_MAX_C = {"scaled": "fmin(TAU_CAP, MOTOR[k] / (1.0 - alpha))", "full": "fmin(TAU_CAP, MOTOR[k]) / (1.0 - alpha)"}


def generate_step(model: Model) -> dict[str, str]:
    """Header, step/loop source and bench source of ``model``'s fast loop."""
    require_fast_loop(model)
    fns = [model.functions[k] for k in STEP_FUNCTIONS]
    sizes = {
        "sz_arg": max(max(f.sz_arg() for f in fns), 8),
        "sz_res": max(max(f.sz_res() for f in fns), 8),
        "sz_iw": max(max(f.sz_iw() for f in fns), 1),
        "sz_w": max(max(f.sz_w() for f in fns), 1),
    }
    lay = StepLayout.of(model)
    m = model.name
    cap = model.spec.params.control.tau_r_max_Nm
    motors = model.motor_limits
    tau_c = "INFINITY" if cap == float("inf") else repr(float(cap))
    motor_c = ", ".join("INFINITY" if t == float("inf") else repr(float(t)) for t in motors)
    eps = model.spec.params.authority.eps
    levels = relaxation_levels([d.barrier for d in model.derived])
    w_list = ", ".join(repr(1.0 / d.barrier.slack_weight**0.5) for d in model.derived)
    qp_scale_list = ", ".join(repr(float(v)) for v in model.qp_scale)
    kin = model.functions["kinematics"]
    kin_sizes = [kin.nnz_out(i) for i in range(kin.n_out())]
    kin_offsets = [sum(kin_sizes[:i]) for i in range(len(kin_sizes))]
    checks = "\n".join(
        f"  if ({f.name()}_work(&a, &r, &i, &w)) return -1;\n"
        f"  bad += (a > {sizes['sz_arg']}) || (r > {sizes['sz_res']}) || (i > {sizes['sz_iw']}) || (w > {sizes['sz_w']});"
        for f in fns
    )
    subs = {
        "m": m, "M": m.upper(), "barriers": ", ".join(model.barrier_names), "tau_r_max": f"{cap:g}", "tau_r_max_c": tau_c,
        "motor_limits": ", ".join(f"{t:g}" for t in motors), "motor_limits_c": motor_c,
        "correction_authority": model.spec.params.safety.correction_authority,
        "tau_max_formula": TAU_MAX_C[model.spec.params.safety.correction_authority],
        "macros": _macros(model, lay, sum(kin_sizes)), "casadi_decls": casadi_decls(model), **sizes,
        "w_list": w_list, "qp_scale_list": qp_scale_list, "eps": eps, "one_minus_eps": 1.0 - eps, "eps_c": repr(float(eps)),
        "n_kin_res": len(kin_sizes), "kin_offsets": ", ".join(map(str, kin_offsets)), "work_checks": checks,
        "status_enum": _status_enum(m.upper()),
        "hard_list": ", ".join("1" if d.barrier.hard else "0" for d in model.derived),
        "level_list": ", ".join(str(v) for v in levels), "levels": max(levels, default=-1) + 1,
        "level_w": repr(LEVEL_WEIGHT), "relax_cushion": repr(RELAX_CUSHION),
        "margin_solves": MARGIN_SOLVES, "margin_rtol": repr(MARGIN_RTOL),
        "margin_overshoot": repr(MARGIN_OVERSHOOT), "blend_steps": BLEND_STEPS,
    }
    return {
        "cogsym_qp.h": template("cogsym_qp.h"),
        f"{m}_step.h": Template(template("step.h.in")).substitute(subs),
        f"{m}_step.c": Template(template("step.c.in")).substitute(subs),
        f"{m}_bench.c": Template(template("bench.c.in")).substitute(subs),
    }


def step_cdef(model: Model) -> str:
    m = model.name
    return "\n".join([
        f"typedef struct {{ ...; }} {m}_work;",
        f"int {m}_step(const double *in, double *out, {m}_work *work);",
        f"int {m}_step_batch(int count, const double *in, double *out, {m}_work *work);",
        f"int {m}_step_check_batch(int count, const double *in, double *out, {m}_work *work);",
        f"size_t {m}_work_size(void);",
        f"int {m}_simulate(int N, double dt, double tau_h_max, int method, int human, int substeps,"
        " const double *mass_scale, const double *x0, double alpha0, const double *c_task, const double *f_int,"
        " const double *disturbed, const double *q_d, const double *qd_d, const double *qdd_d,"
        " const double *tau_h, double *log_x, double *log_out, double *log_p, double *log_tau_h,"
        f" double *log_h_sub, {m}_work *work);",
        f"int {m}_check_step_work(void);",
        f"int {m}_bench_step(int reps, const double *in, double *out, {m}_work *work, double *ns);",
    ])
