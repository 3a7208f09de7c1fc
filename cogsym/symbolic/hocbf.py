"""The automatic high-order robust CBF row of a declared barrier (Section 3.1).

For a :class:`~cogsym.declare.barriers.Barrier`, :func:`derive` finds the relative degree r of h with respect to u
from the symbolic dependency structure and builds the chain

    psi_0 = h,        psi_i = Lf psi_{i-1} + class_k_i(psi_{i-1}),   i = 1 .. r-1,

where Lg psi_i = 0 (structurally) for i < r - 1. The robust HOCBF condition on the
last element,

    Lf psi_{r-1} + Lg psi_{r-1} u + Ld psi_{r-1} tau_h + class_k_r(psi_{r-1}) >= 0
    for every ||tau_h|| <= tau_h_max,

is written as one affine row ``a(x) u <= b(x)`` with

    a = -Lg psi_{r-1},   delta = ||Ld psi_{r-1}||_2 tau_h_max,
    b = Lf psi_{r-1} + class_k_r(psi_{r-1}) - delta.

For r = 2 and linear class-K this is eq. (18)-(19) of the paper; for r = 1, (20)-(23).
Lie derivatives treat alpha, C(t) and F_int(t) as constant parameters, as the paper
does. A barrier whose input never appears up to ``max_order`` derivatives, or whose
disturbance appears before its input (no robust HOCBF exists), is an error.

Naming: the human authority is ``alpha``; class-K functions are ``class_k``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.declare.barriers import Barrier
from cogsym.declare.system import AugmentedSystem
from cogsym.errors import BarrierError


@dataclass(frozen=True)
class DerivedBarrier:
    """The HOCBF row of one barrier; every field is an SX expression of the system's symbols.

    ``Lf_h[k-1]`` = Lf^k h for k = 1..r; ``LgLf_h`` = Lg Lf^{r-1} h (1, nu);
    ``LdLf_h`` = Ld Lf^{r-1} h (1, n); ``psi`` = (psi_0, .., psi_{r-1});
    ``Ld_psi`` = Ld psi_{r-1} (1, n), the direction in which the human torque moves the last psi;
    ``a`` (1, nu), ``b``, ``delta`` as in the module docstring (delta uses the symbol ``tau_h_max``).
    """

    barrier: Barrier
    relative_degree: int
    h: cs.SX
    psi: tuple
    Lf_h: tuple
    LgLf_h: cs.SX
    LdLf_h: cs.SX
    Ld_psi: cs.SX
    a: cs.SX
    b: cs.SX
    delta: cs.SX

    @property
    def name(self) -> str:
        return self.barrier.name


def _lie(expr: cs.SX, system: AugmentedSystem, field_: cs.SX) -> cs.SX:
    return cs.jacobian(expr, system.x) @ field_


def _enters(row: cs.SX, var: cs.SX) -> bool:
    """Does ``var`` appear structurally in ``row @ var``?"""
    return bool(cs.depends_on(row @ var, var))


def is_sphere(barrier: Barrier) -> bool:
    """A sphere obstacle h = ||x(q) - c||^2 - R^2 of a point of a link (``sphere_obstacle_barrier``)."""
    return barrier.sphere is not None and barrier.center_m is not None and barrier.radius_m is not None


def sphere_point(barrier: Barrier, system: AugmentedSystem):
    """(the point's motion, e = x - c, x1 = J qd) of a sphere obstacle (:func:`is_sphere`), from
    ``Robot.point_motion``: what its row here and its hold row (cogsym.symbolic.hold_rows) are built from."""
    q, qd = system.q, system.qd
    pm = system.robot.point_motion(barrier.sphere.frame, barrier.sphere.offset, q, qd)
    return pm, pm.x - cs.DM(barrier.center_m).reshape((3, 1)), pm.J @ qd


def _sphere_row(barrier: Barrier, system: AugmentedSystem, tau_h_max: cs.SX) -> DerivedBarrier:
    """The row of a sphere obstacle (relative degree 2) from the point's motion (``Robot.point_motion``),
    the same quantities as the Lie derivatives of the general chain without differentiating the forward
    kinematics: with e = x - c, x1 = J qd and K = Jdot qd,

        h = ||e||^2 - R^2,   Lf h = 2 e'x1,   Lf^2 h = 2 (x1'x1 + e'K) + c qdd_f,   c = 2 e'J,
        psi_1 = Lf h + class_k_0(h),   Lf psi_1 = Lf^2 h + class_k_0'(h) Lf h,
        Lg psi_1 = c g_qdd,   Ld psi_1 = c D_qdd

    (qdd_f, g_qdd and D_qdd: the joint-acceleration rows of f, g and D)."""
    n = system.n
    pm, e, x1 = sphere_point(barrier, system)
    c = 2.0 * e.T @ pm.J
    h = cs.sumsqr(e) - barrier.radius_m ** 2
    Lf_h = 2.0 * cs.dot(e, x1)
    Lf2_h = 2.0 * (cs.dot(x1, x1) + cs.dot(e, pm.K)) + c @ system.f[n:2 * n]
    s = cs.SX.sym("s")
    k0 = barrier.class_k_at(0)
    slope = cs.substitute(cs.jacobian(k0(s), s), s, h)
    psi_1 = Lf_h + k0(h)
    Lf_psi = Lf2_h + slope * Lf_h
    LgLf_h, LdLf_h = c @ system.g[n:2 * n, :], c @ system.D[n:2 * n, :]
    delta = cs.norm_2(LdLf_h) * tau_h_max
    return DerivedBarrier(barrier=barrier, relative_degree=2, h=h, psi=(h, psi_1), Lf_h=(Lf_h, Lf2_h),
                          LgLf_h=LgLf_h, LdLf_h=LdLf_h, Ld_psi=LdLf_h, a=-LgLf_h,
                          b=Lf_psi + barrier.class_k_at(1)(psi_1) - delta, delta=delta)


def derive(barrier: Barrier, system: AugmentedSystem, tau_h_max: cs.SX) -> DerivedBarrier:
    """Relative degree, HOCBF chain and the robust row of ``barrier`` (see module docstring)."""
    name = barrier.name
    try:
        h = barrier.h(system)
    except Exception as exc:
        raise BarrierError(f"barrier {name!r}: evaluating h(system) failed: {exc}") from exc
    if not isinstance(h, cs.SX) or h.shape != (1, 1):
        shape = getattr(h, "shape", type(h).__name__)
        raise BarrierError(f"barrier {name!r}: h must be a scalar casadi.SX expression of system.x, got {shape}")
    if not cs.depends_on(h, system.x):
        raise BarrierError(f"barrier {name!r}: h does not depend on the state x; it cannot be a barrier")
    others = (
        (system.u, "the input u"),
        (system.tau_h, "the human torque tau_h"),
        (cs.vertcat(system.alpha, system.c_task, system.f_int), "a time-varying parameter (alpha, c_task or f_int)"),
    )
    for sym, label in others:
        if cs.depends_on(h, sym):
            raise BarrierError(f"barrier {name!r}: h must be a function of the state only, but it depends on {label}")

    psi = [h]
    for i in range(barrier.max_order):
        Lg = _lie(psi[-1], system, system.g)
        if _enters(Lg, system.u):
            r = i + 1
            break
        if _enters(_lie(psi[-1], system, system.D), system.tau_h):
            raise BarrierError(
                f"barrier {name!r}: the human torque enters derivative {i + 1} of h before the input does; "
                "no robust HOCBF row exists for this barrier"
            )
        psi.append(_lie(psi[-1], system, system.f) + barrier.class_k_at(i)(psi[-1]))
    else:
        raise BarrierError(
            f"barrier {name!r}: the input u does not appear in the first {barrier.max_order} time derivatives of h; "
            "check that h depends on states the input drives, or raise max_order"
        )
    if isinstance(barrier.class_k, tuple) and len(barrier.class_k) != r:
        raise BarrierError(
            f"barrier {name!r} has relative degree {r} but {len(barrier.class_k)} class-K functions were given; give {r}"
        )

    if is_sphere(barrier) and r == 2:
        return _sphere_row(barrier, system, tau_h_max)
    last = psi[-1]
    Lf_psi, Lg_psi, Ld_psi = (_lie(last, system, v) for v in (system.f, system.g, system.D))
    # ASSUMPTION: the robust margin is delta = ||Ld psi_{r-1}|| tau_h_max (Section 3.1's tighter bound,
    # the one its Table 2 reports), not Remark 5's ||grad h|| d_max
    delta = cs.norm_2(Ld_psi) * tau_h_max
    a = -Lg_psi
    b = Lf_psi + barrier.class_k_at(r - 1)(last) - delta

    lf = [h]
    for _ in range(r):
        lf.append(_lie(lf[-1], system, system.f))
    return DerivedBarrier(
        barrier=barrier,
        relative_degree=r,
        h=h,
        psi=tuple(psi),
        Lf_h=tuple(lf[1:]),
        LgLf_h=_lie(lf[r - 1], system, system.g),
        LdLf_h=_lie(lf[r - 1], system, system.D),
        Ld_psi=Ld_psi,
        a=a,
        b=b,
        delta=delta,
    )
