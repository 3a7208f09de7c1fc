"""From a declaration to named CasADi Functions: the contract of every numeric path.

A :class:`ModelSpec` is a plain declaration (a name, a robot, the parameters and
the barriers). :func:`build_model` turns it into an immutable :class:`Model`
whose ``functions`` are ``casadi.Function`` objects with named inputs and
outputs. The interpreted backend, the compiled C backend and the MPC all call
these signatures; each output is dense, column-major.

Functions (``<name>_`` prefix omitted; m rows, nx = 2n+2, nu = n+1):

=============  ==================================================  =================================
function       inputs                                              outputs
=============  ==================================================  =================================
f              x, c_task, f_int                                    f (nx)
g              x, alpha                                            g (nx, nu)
disturbance    x, alpha                                            D (nx, n)
xdot           x, u, tau_h, alpha, c_task, f_int                   xdot (nx)
nominal        x, alpha, q_d, qd_d, qdd_d                          tau_nom (n), tau_r_nom (n)
rows           x, alpha, c_task, f_int, tau_h_max                  A (m, nu), b (m), delta (m), h (m)
control        x, alpha, q_d, qd_d, qdd_d, c_task, f_int,          nominal's and rows' outputs and
               tau_h_max, dt                                       hold_state's z (one evaluation)
barriers       x                                                   h (m)
margins        x, alpha, tau_h_max                                 delta (m)
kinematics     x                                                   p, J, Jdot_qd, M, bias, G
coriolis       x                                                   C (n, n)
lie_<barrier>  x, alpha, c_task, f_int, tau_h_max                  Lf_h (r), LgLf_h (nu), LdLf_h (n),
                                                                   psi (r), a (nu), b, delta
hold_margin    x, u, alpha, c_task, f_int, tau_h_max, dt           nu_sd (m), nu_unc (m)
hold_state     x, alpha, c_task, f_int, tau_h_max, dt              z: what the margins take from the state
hold_input     z, u                                                nu_sd (m), nu_unc (m), as hold_margin
hold_input_jacobian  z, u                                          dnu_du (m, nu), of nu_sd + nu_unc
human_directions x, alpha                                          Ld (m, n)
psi_last       x, alpha                                            psi (m): each row's last chain element
plant_xdot     x, u, tau_h, alpha, c_task, f_int, mass_scale (n)   xdot (nx)
authority      A, T, c_task, alpha, dt                             alpha_d, P, sigma, alpha_cog,
                                                                   alpha_next
regulator      A, disturbed                                        u_A_nom
=============  ==================================================  =================================

``control`` is ``nominal``, ``rows`` and ``hold_state`` as one Function with their common subexpressions
merged, so that M(q), the bias and the kinematics, which all need, are computed once per step (the C step
calls it; ``python examples/bench_scaling.py`` prints the instruction counts).
``authority`` is (25)-(31) with (31) integrated exactly over dt with alpha_d held;
``hold_margin`` gives the hold and mass-uncertainty margins of every row at an input u
(:mod:`cogsym.symbolic.margins`; zero for soft rows and for margins switched off); the step evaluates
it as ``hold_input(hold_state(...), u)``, the state's share once per step (``casadi.extract_parametric``:
every largest subexpression of the state alone is an entry of z);
``human_directions`` the rows Ld psi_{r-1} along which the human torque moves each last psi
(the worst-case human of :mod:`cogsym.sim.humans`), ``psi_last`` the last psi itself (what the
hold certificate of :mod:`cogsym.certify.envelope` follows through a hold); ``plant_xdot`` the dynamics of an arm
whose link masses are ``mass_scale`` times the model's (the simulated plant; all ones is
the model). ``regulator`` is the piecewise law (16) (``disturbed`` > 0.5 selects its second
branch). Both are also written independently in Python (:mod:`cogsym.control.authority`,
:class:`cogsym.control.cbf_qp.CbfQpController`), and the tests hold them equal.

The nominal law is the computed torque (17) with the authority compensation::

    tau_nom = M (qdd_d - Kp e - Kd edot) + C qd + G,   e = q - q_d,   tau_r_nom = tau_nom / (1 - alpha)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as cs
import numpy as np

from cogsym.declare.params import tau_r_bound
from cogsym.declare.spec import ModelSpec
from cogsym.declare.system import AugmentedSystem, augmented_system
from cogsym.errors import ModelError
from cogsym.symbolic.functions import named_function
from cogsym.symbolic.hocbf import DerivedBarrier, derive
from cogsym.symbolic.laws import authority_function, regulator_function
from cogsym.symbolic.hold_rows import speed_form
from cogsym.symbolic.margins import hold_margins


@dataclass(frozen=True)
class Model:
    """The built model: the system, its derived barriers and its named Functions."""

    spec: ModelSpec
    system: AugmentedSystem
    derived: tuple[DerivedBarrier, ...]
    functions: dict[str, cs.Function] = field(repr=False)

    @property
    def name(self) -> str:
        return self.spec.name

    def tau_r_max(self, alpha: float) -> np.ndarray:
        """Each joint's bound on tau_r (N m; inf: none) at authority ``alpha``
        (:func:`cogsym.declare.params.tau_r_bound` of the robot's motor limits, a URDF's efforts). In
        "full" the filter's correction is applied at the motor's whole authority: the applied torque
        (1 - alpha) tau_r,nom + c of a correction c is (1 - alpha) tau_r with tau_r = tau_r,nom + c / (1 - alpha),
        so the rows, the step and the plant are the paper's, and only the box differs."""
        limits = self.spec.robot.joint_limits()
        motors = np.full(self.system.n, np.inf) if limits is None else np.asarray(limits.effort, float)
        return tau_r_bound(self.spec.params, motors, alpha)

    @property
    def motor_limits(self) -> tuple[float, ...]:
        """The motors' torque limits e_j (N m, inf: none) of :meth:`tau_r_max`."""
        limits = self.spec.robot.joint_limits()
        return tuple(limits.effort) if limits is not None else (float("inf"),) * self.system.n

    @property
    def qp_weights(self) -> np.ndarray:
        """The QP's weight of each input (nu,) in sum_k w_k (u_k - u_nom,k)^2 (``control.qp_metric``):
        1 for every input in the paper's "torque" metric; for "inertia", w_j = min_k M_kk / M_jj for
        the torques, M at the robot's reference posture (a URDF arm's ``home``, else q = 0), and 1
        for u_A. A diagonal approximation of Gauss's metric tau' M^-1 tau (exact where M is diagonal;
        1 / M_jj is not (M^-1)_jj on a coupled arm): a torque that moves a light joint (a
        wrist, whose M_jj is a small fraction of the shoulder's) costs as much as the acceleration it
        gives, so the QP no longer favours it for every correction; no torque costs more than in
        the paper's metric, so slack is at least as dear relative to torque as there."""
        w = np.ones(self.system.nu)
        if self.spec.params.control.qp_metric == "inertia":
            robot, n = self.spec.robot, self.system.n
            q = cs.SX.sym("q", n)
            q_ref = np.asarray(getattr(robot, "home", np.zeros(n)), float)
            d = np.diag(np.array(cs.Function("M", [q], [robot.mass_matrix(q)])(q_ref)))
            w[:n] = d.min() / d
        return w

    @property
    def qp_scale(self) -> np.ndarray:
        """1 / sqrt(qp_weights): the QP's variable is (u - u_nom) / qp_scale, in the C step and in
        :class:`~cogsym.control.qp.CbfQp` alike (one expression, the same bits)."""
        return 1.0 / np.sqrt(self.qp_weights)

    @property
    def speed_rows(self) -> tuple[bool, ...]:
        """Per row, whether it is a hard speed barrier c - qd' W qd, whose exact-hold row is the end-of-hold
        one of :mod:`cogsym.symbolic.hold_rows` (the others' is the margin of psi'' at the sample)."""
        return tuple(d.barrier.hard and speed_form(d, self.system) is not None for d in self.derived)

    @property
    def barrier_names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.derived)

    def function(self, short: str) -> cs.Function:
        """The Function ``<model>_<short>``."""
        try:
            return self.functions[short]
        except KeyError:
            raise ModelError(f"model {self.name!r} has no function {short!r}; it has {', '.join(self.functions)}") from None

    def meta(self) -> dict[str, Any]:
        """Plain description written beside each build (what the generated code contains)."""
        system = self.system
        return {
            "model": self.name,
            "robot": self.spec.robot.describe(),
            "n": system.n,
            "nx": system.nx,
            "nu": system.nu,
            "barriers": [
                {
                    "name": d.name,
                    "relative_degree": d.relative_degree,
                    "hard": d.barrier.hard,
                    "slack_weight": d.barrier.slack_weight,
                    "class_k": [
                        {"name": d.barrier.class_k_at(i).name, "gains": list(d.barrier.class_k_at(i).gains)}
                        for i in range(d.relative_degree)
                    ],
                }
                for d in self.derived
            ],
            "functions": {
                short: {"inputs": f.name_in(), "outputs": f.name_out()} for short, f in self.functions.items()
            },
        }


def build_model(spec: ModelSpec) -> Model:
    """Derive every barrier row and build the Functions listed in the module docstring."""
    p = spec.params
    system = augmented_system(spec.robot, p.cognitive)
    n = system.n
    tau_h_max = cs.SX.sym("tau_h_max")
    q_d, qd_d, qdd_d = cs.SX.sym("q_d", n), cs.SX.sym("qd_d", n), cs.SX.sym("qdd_d", n)
    derived = tuple(derive(b, system, tau_h_max) for b in spec.barriers)

    robot = spec.robot
    q, qd = system.q, system.qd
    M, bias, G = robot.mass_matrix(q), robot.bias(q, qd), robot.gravity(q)
    e, edot = q - q_d, qd - qd_d
    tau_nom = M @ (qdd_d - p.control.Kp * e - p.control.Kd * edot) + bias

    X = {"x": system.x}
    W = {"alpha": system.alpha, "c_task": system.c_task, "f_int": system.f_int, "tau_h_max": tau_h_max}
    row_in = X | W
    A = cs.vertcat(*(d.a for d in derived))
    b = cs.vertcat(*(d.b for d in derived))
    delta = cs.vertcat(*(d.delta for d in derived))
    h = cs.vertcat(*(d.h for d in derived))

    nominal_out = {"tau_nom": tau_nom, "tau_r_nom": tau_nom / (1 - system.alpha)}
    rows_out = {"A": A, "b": b, "delta": delta, "h": h}
    nominal_in = X | {"alpha": system.alpha, "q_d": q_d, "qd_d": qd_d, "qdd_d": qdd_d}
    nm = spec.name
    fns = {
        "f": named_function(nm, "f", X | {"c_task": system.c_task, "f_int": system.f_int}, {"f": system.f}),
        "g": named_function(nm, "g", X | {"alpha": system.alpha}, {"g": system.g}),
        "disturbance": named_function(nm, "disturbance", X | {"alpha": system.alpha}, {"D": system.D}),
        "xdot": named_function(
            nm,
            "xdot",
            X | {"u": system.u, "tau_h": system.tau_h, "alpha": system.alpha, "c_task": system.c_task, "f_int": system.f_int},
            {"xdot": system.xdot()},
        ),
        "nominal": named_function(nm, "nominal", nominal_in, nominal_out),
        "rows": named_function(nm, "rows", row_in, rows_out),
        "barriers": named_function(nm, "barriers", X, {"h": h}),
        "margins": named_function(nm, "margins", X | {"alpha": system.alpha, "tau_h_max": tau_h_max}, {"delta": delta}),
        "kinematics": named_function(
            nm,
            "kinematics",
            X,
            {"p": robot.end_effector(q), "J": robot.jacobian(q), "Jdot_qd": robot.jdot_qd(q, qd), "M": M, "bias": bias,
             "G": G},
        ),
        # C(q, qd) of M's Christoffel symbols (Mdot - 2C skew-symmetric), for analysis: no loop needs it
        "coriolis": named_function(nm, "coriolis", X, {"C": robot.coriolis(q, qd)}),
    }
    dt = cs.SX.sym("dt")
    nu_sd, nu_unc = hold_margins(derived, system, tau_h_max, dt, sampled=p.safety.sampled_data_margin,
                                 masses_rel=p.uncertainty.masses_rel, order=p.safety.hold_taylor_order)
    hold_in = X | {"u": system.u} | W | {"dt": dt}
    fns["hold_margin"] = named_function(nm, "hold_margin", hold_in, {"nu_sd": nu_sd, "nu_unc": nu_unc}, cse=True)
    # the step's form of the same margins: what depends on the state alone (z, once per step), then the
    # rest at each input and its Jacobian in u (a step needs it only for a row short of its margin)
    m = len(derived)
    slow_in = X | W | {"dt": dt}
    fast, z_syms, z_exprs = cs.extract_parametric(cs.vertcat(nu_sd, nu_unc), cs.vertcat(*slow_in.values()),
                                                  {"extract_trivial": True})
    z = cs.vertcat(*z_syms) if z_syms else cs.SX.sym("z", 0)
    z_state = cs.vertcat(*z_exprs) if z_exprs else z
    fns["hold_state"] = named_function(nm, "hold_state", slow_in, {"z": z_state}, cse=True)
    fns["control"] = named_function(nm, "control", nominal_in | W | {"dt": dt},
                                    nominal_out | rows_out | {"hold_z": z_state}, cse=True)
    fns["hold_input"] = named_function(nm, "hold_input", {"z": z, "u": system.u},
                                       {"nu_sd": fast[:m], "nu_unc": fast[m:]}, cse=True)
    # row by row in reverse mode: each row's gradient touches its own terms and the ones it shares, where
    # the forward mode's sweep per input runs over every row's terms
    total = fast[:m] + fast[m:]
    dnu_du = cs.vertcat(*(cs.gradient(total[i], system.u).T for i in range(m)))
    fns["hold_input_jacobian"] = named_function(nm, "hold_input_jacobian", {"z": z, "u": system.u},
                                                {"dnu_du": dnu_du}, cse=True)
    fns["human_directions"] = named_function(
        nm, "human_directions", X | {"alpha": system.alpha}, {"Ld": cs.vertcat(*(d.Ld_psi for d in derived))})
    fns["psi_last"] = named_function(
        nm, "psi_last", X | {"alpha": system.alpha}, {"psi": cs.vertcat(*(d.psi[-1] for d in derived))})
    mass_scale = cs.SX.sym("mass_scale", n)
    fns["plant_xdot"] = named_function(
        nm,
        "plant_xdot",
        X | {"u": system.u, "tau_h": system.tau_h, "alpha": system.alpha, "c_task": system.c_task,
             "f_int": system.f_int, "mass_scale": mass_scale},
        {"xdot": plant_xdot(system, mass_scale)},
    )
    fns["authority"] = authority_function(nm, p)
    fns["regulator"] = regulator_function(nm, p)
    for d in derived:
        fns[f"lie_{d.name}"] = named_function(
            nm,
            f"lie_{d.name}",
            row_in,
            {
                "Lf_h": cs.vertcat(*d.Lf_h),
                "LgLf_h": d.LgLf_h.T,
                "LdLf_h": d.LdLf_h.T,
                "psi": cs.vertcat(*d.psi),
                "a": d.a.T,
                "b": d.b,
                "delta": d.delta,
            },
        )
    return Model(spec=spec, system=system, derived=derived, functions=fns)


def plant_xdot(system: AugmentedSystem, mass_scale: cs.SX) -> cs.SX:
    """xdot of an arm whose link i has ``mass_scale[i]`` times the model's mass (and inertia):
    qdd = (sum s_i M_i)^-1 ((1 - alpha) tau_r + alpha tau_h - sum s_i n_i). A robot without
    per-link dynamics gives the model's xdot (and :func:`cogsym.sim.plants` refuses other scales)."""
    xdot = system.xdot()
    robot = system.robot
    if not robot.has_link_dynamics():
        return xdot
    n = system.n
    M, bias = robot.scaled_dynamics(system.q, system.qd, mass_scale)
    tau = (1 - system.alpha) * system.tau_r + system.alpha * system.tau_h
    xdot[n : 2 * n] = cs.solve(M, tau - bias)
    return xdot


