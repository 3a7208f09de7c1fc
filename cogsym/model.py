"""From a declaration to named CasADi Functions: the contract of every numeric path.

A :class:`ModelSpec` is a plain declaration (a name, a robot, the parameters and
the barriers). :func:`build_model` turns it into an immutable :class:`Model`
whose ``functions`` are ``casadi.Function`` objects with named inputs and
outputs. The interpreted backend, the compiled C backend and (later) the MPC
all call these signatures; each output is dense, column-major.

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
barriers       x                                                   h (m)
margins        x, alpha, tau_h_max                                 delta (m)
kinematics     x                                                   p, J, Jdot_qd, M, C, G
lie_<barrier>  x, alpha, c_task, f_int, tau_h_max                  Lf_h (r), LgLf_h (nu), LdLf_h (n),
                                                                   psi (r), a (nu), b, delta
authority      A, T, c_task, alpha, dt                             alpha_d, P, sigma, alpha_cog,
                                                                   alpha_next
regulator      A, disturbed                                        u_A_nom
=============  ==================================================  =================================

``authority`` is (25)-(31) with (31) integrated exactly over dt with alpha_d held;
``regulator`` is the piecewise law (16) (``disturbed`` > 0.5 selects its second
branch). Both are also written independently in Python (:mod:`cogsym.authority`,
:class:`cogsym.controller.Controller`), and the tests hold them equal.

The nominal law is the computed torque (17) with the authority compensation::

    tau_nom = M (qdd_d - Kp e - Kd edot) + C qd + G,   e = q - q_d,   tau_r_nom = tau_nom / (1 - alpha)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as cs

from .barriers import Barrier, ClassK, DerivedBarrier, attention_barrier, derive, obstacle_barrier, velocity_barrier
from .errors import ModelError
from .params import Params
from .robots import PlanarArm, Robot
from .system import AugmentedSystem, augmented_system


@dataclass(frozen=True)
class ModelSpec:
    """Declaration of a controller model; nothing is derived until :func:`build_model`."""

    name: str
    robot: Robot
    params: Params
    barriers: tuple[Barrier, ...]

    def __post_init__(self) -> None:
        if not (self.name.isidentifier() and self.name.isascii() and self.name == self.name.lower()):
            raise ModelError(f"model name {self.name!r} must be a lower-case ASCII identifier (it prefixes C symbols)")
        names = [b.name for b in self.barriers]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ModelError(f"model {self.name!r}: barrier names must be unique, repeated: {sorted(dup)}")
        if not self.barriers:
            raise ModelError(f"model {self.name!r}: declare at least one barrier")


def paper_barriers(params: Params) -> tuple[Barrier, ...]:
    """The paper's barriers (12)-(14): one obstacle row per obstacle, velocity, attention."""
    c, s = params.control, params.safety
    obstacles = tuple(
        obstacle_barrier(
            f"obs{i}",
            center,
            s.d_safe_m,
            (ClassK.linear(c.class_k_obs[0]), ClassK.linear(c.class_k_obs[1])),
            slack_weight=c.rho_obs,
        )
        for i, center in enumerate(s.obstacles_m)
    )
    return obstacles + (
        velocity_barrier(s.v_max_rad_s, ClassK.linear(c.class_k_v), slack_weight=c.rho_v),
        attention_barrier(s.A_min, ClassK.linear(c.class_k_A), slack_weight=c.rho_A),
    )


def paper_spec(name: str = "paper_2link", params: Params | None = None) -> ModelSpec:
    """The paper's study model: a planar arm from ``params.arm`` (Table 1 by default)."""
    params = params or Params()
    return ModelSpec(name, PlanarArm.from_params(name, params.arm), params, paper_barriers(params))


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
        sys = self.system
        return {
            "model": self.name,
            "robot": self.spec.robot.describe(),
            "n": sys.n,
            "nx": sys.nx,
            "nu": sys.nu,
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


def _fn(model: str, short: str, inputs: dict[str, cs.SX], outputs: dict[str, cs.SX]) -> cs.Function:
    """A named Function with dense outputs (so flat C buffers map one-to-one)."""
    return cs.Function(
        f"{model}_{short}",
        list(inputs.values()),
        [cs.densify(e) for e in outputs.values()],
        list(inputs),
        list(outputs),
    )


def build_model(spec: ModelSpec) -> Model:
    """Derive every barrier row and build the Functions listed in the module docstring."""
    p = spec.params
    sys = augmented_system(spec.robot, p.cognitive)
    n = sys.n
    tau_h_max = cs.SX.sym("tau_h_max")
    q_d, qd_d, qdd_d = cs.SX.sym("q_d", n), cs.SX.sym("qd_d", n), cs.SX.sym("qdd_d", n)
    derived = tuple(derive(b, sys, tau_h_max) for b in spec.barriers)

    robot = spec.robot
    q, qd = sys.q, sys.qd
    M, C, G = robot.mass_matrix(q), robot.coriolis(q, qd), robot.gravity(q)
    e, edot = q - q_d, qd - qd_d
    tau_nom = M @ (qdd_d - p.control.Kp * e - p.control.Kd * edot) + C @ qd + G

    X = {"x": sys.x}
    W = {"alpha": sys.alpha, "c_task": sys.c_task, "f_int": sys.f_int, "tau_h_max": tau_h_max}
    row_in = X | W
    A = cs.vertcat(*(d.a for d in derived))
    b = cs.vertcat(*(d.b for d in derived))
    delta = cs.vertcat(*(d.delta for d in derived))
    h = cs.vertcat(*(d.h for d in derived))

    nm = spec.name
    fns = {
        "f": _fn(nm, "f", X | {"c_task": sys.c_task, "f_int": sys.f_int}, {"f": sys.f}),
        "g": _fn(nm, "g", X | {"alpha": sys.alpha}, {"g": sys.g}),
        "disturbance": _fn(nm, "disturbance", X | {"alpha": sys.alpha}, {"D": sys.D}),
        "xdot": _fn(
            nm,
            "xdot",
            X | {"u": sys.u, "tau_h": sys.tau_h, "alpha": sys.alpha, "c_task": sys.c_task, "f_int": sys.f_int},
            {"xdot": sys.xdot()},
        ),
        "nominal": _fn(
            nm,
            "nominal",
            X | {"alpha": sys.alpha, "q_d": q_d, "qd_d": qd_d, "qdd_d": qdd_d},
            {"tau_nom": tau_nom, "tau_r_nom": tau_nom / (1 - sys.alpha)},
        ),
        "rows": _fn(nm, "rows", row_in, {"A": A, "b": b, "delta": delta, "h": h}),
        "barriers": _fn(nm, "barriers", X, {"h": h}),
        "margins": _fn(nm, "margins", X | {"alpha": sys.alpha, "tau_h_max": tau_h_max}, {"delta": delta}),
        "kinematics": _fn(
            nm,
            "kinematics",
            X,
            {"p": robot.end_effector(q), "J": robot.jacobian(q), "Jdot_qd": robot.jdot_qd(q, qd), "M": M, "C": C, "G": G},
        ),
    }
    fns["authority"] = _authority_fn(nm, p)
    fns["regulator"] = _regulator_fn(nm, p)
    for d in derived:
        fns[f"lie_{d.name}"] = _fn(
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
    return Model(spec=spec, system=sys, derived=derived, functions=fns)


def _authority_fn(nm: str, p: Params) -> cs.Function:
    """(25)-(31) as one SX Function (the compiled fast loop calls it)."""
    a, cg = p.authority, p.cognitive
    A, T, c, alpha, dt = (cs.SX.sym(k) for k in ("A", "T", "c_task", "alpha", "dt"))
    alpha_cog = 1 / (1 + cs.exp(-a.k_A * (A - a.A0))) * (1 / (1 + cs.exp(-a.k_T * (T - a.T0))))
    P = 1 - 0.5 * (cs.fabs(cs.tanh(a.k_a * (A - cg.A_d))) + cs.fabs(cs.tanh(a.k_t * (T - cg.T_d))))
    P1, P2 = (a.P1 + a.k_p1 * c, a.P2 + a.k_p2 * c) if a.adaptive_thresholds else (a.P1 + 0 * c, a.P2 + 0 * c)
    sigma = cs.if_else(P >= P1, 1, cs.if_else(P <= P2, 0, (P - P2) / (P1 - P2)))
    alpha_d = cs.fmin(1 - a.eps, cs.fmax(a.eps, alpha_cog * sigma))
    alpha_next = alpha_d + (alpha - alpha_d) * cs.exp(-a.k_alpha * dt)
    return _fn(
        nm,
        "authority",
        {"A": A, "T": T, "c_task": c, "alpha": alpha, "dt": dt},
        {"alpha_d": alpha_d, "P": P, "sigma": sigma, "alpha_cog": alpha_cog, "alpha_next": alpha_next},
    )


def _regulator_fn(nm: str, p: Params) -> cs.Function:
    """The cognitive regulator (16) as an SX Function."""
    r, A_d = p.regulator, p.cognitive.A_d
    A, disturbed = cs.SX.sym("A"), cs.SX.sym("disturbed")
    u = cs.if_else(disturbed > 0.5, -r.k4 * (A - A_d), r.k1 * r.R_recov - r.k2 * r.F_fatig - r.k3 * r.D_distb)
    return _fn(nm, "regulator", {"A": A, "disturbed": disturbed}, {"u_A_nom": u})
