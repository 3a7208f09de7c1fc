"""The MPC's real-time iteration as plain C, for an export with ``--method mpc-rti``
(``python build.py --export DIR --harness --method mpc-rti``: :func:`cogsym.buildtool.export` passes these
files to :func:`cogsym.codegen.export.export`).

The files (:func:`rti_files`) are those of :class:`~cogsym.control.mpc.rti.RtiMpc` with the stage-wise
interior point, the same generated stage data and the same QP, and a driver of their own
(``<m>_rti.c``, its header stating the calls) that does in C what :meth:`RtiMpc.solve
<cogsym.control.mpc.rti.RtiMpc.solve>` does in Python: the shifted warm start, the parameters, the
bounds at the authority (the step's torque box, ``<m>_torque_limits``), one call of
``cogsym_rti_step`` on one thread and the acceptance test of its answer. Its memory is static:

    <m>_rti.h, <m>_rti.c                   the driver
    <m>_rti_data_casadi.inc, .c            the stage data by CasADi (the .c compiles the .inc with
                                           -Wunused-parameter off, as the step's)
    cogsym_ocp_qp.h, _api.h, cogsym_ocp_qp.c   cogsym's stage-wise QP
"""

from __future__ import annotations

from string import Template

import numpy as np

from cogsym.codegen.step import template
from cogsym.control.mpc.rti import QP_FEASIBILITY_TOL, RICCATI_MAX_ITER, RICCATI_TOL, RtiMpc
from cogsym.errors import ParameterError
from cogsym.symbolic.model import Model


def _c_list(values) -> str:
    """Numbers as a C initialiser: repr of each float (exact), HUGE_VAL for an infinity."""
    return ", ".join("HUGE_VAL" if v == np.inf else "-HUGE_VAL" if v == -np.inf else repr(float(v)) for v in values)


def rti_files(model: Model) -> dict[str, str]:
    """The export's RTI files of ``model`` with its own parameters (``mpc.horizon``, ``mpc.dt_s``, the
    costs, ``mpc.tau_max_Nm``); the QP solver must be "riccati", the one written in C."""
    params = model.spec.params
    if params.mpc.safety_filter == "none":
        raise ParameterError("mpc.safety_filter = \"none\": the export's harness filters every iteration's input by "
                             "the step; set mpc.safety_filter = \"rti\" (the default) or \"all\"")
    if params.mpc.rti_qp_solver != "riccati":
        raise ParameterError(f"mpc.rti_qp_solver = {params.mpc.rti_qp_solver!r}: an export's real-time iteration is "
                             "cogsym's stage-wise QP in C; set mpc.rti_qp_solver = \"riccati\"")
    rti = RtiMpc(model, params, compiled=False)
    pb, (f0, f1) = rti.problem, rti.functions
    N, nx, nu, m = rti.N, rti.nx, rti.nu, rti.m
    nw = pb.nw
    sizes = {}
    for i, f in enumerate((f0, f1)):
        sizes |= {f"sz_arg{i}": max(2, f.sz_arg()), f"sz_res{i}": max(6, f.sz_res()), f"sz_iw{i}": max(1, f.sz_iw()),
                  f"sz_w{i}": max(1, f.sz_w())}
    H = rti.hessian_blocks()
    subs = {
        "m": model.name, "M": model.name.upper(), "n": model.system.n, "N": N, "nx": nx, "nu": nu, "nc": m, "nw": nw,
        "npar": pb.npar, "dt_s": repr(float(rti.tr.dt_s)), "feas_tol": repr(QP_FEASIBILITY_TOL),
        "half": rti.half, "stage0": f0.name(), "stage1": f1.name(),
        "h_size": H.size, "h_list": _c_list(H), "lbw_list": _c_list(pb.lbw), "ubw_list": _c_list(pb.ubw),
        "tau_index": ", ".join(str(int(i)) for i in pb.tau_index), "tau_default": repr(float(pb.tau_max_default)),
        "max_iter": RICCATI_MAX_ITER, "tol": repr(RICCATI_TOL), **sizes,
    }
    m_ = model.name
    stem = f"{m_}_rti_data"
    return {
        f"{m_}_rti.h": Template(template("rti.h.in")).substitute(subs),
        f"{m_}_rti.c": Template(template("rti.c.in")).substitute(subs),
        f"{stem}_casadi.inc": rti.source,
        f"{stem}_casadi.c": Template(template("export_casadi.c.in")).substitute(subs | {"stem": stem}),
        **{name: template(name) for name in ("cogsym_ocp_qp.h", "cogsym_ocp_qp_api.h", "cogsym_ocp_qp.c")},
    }
