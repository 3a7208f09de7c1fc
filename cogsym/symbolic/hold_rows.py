"""Exact-hold rows of the speed barriers: the whole zero-order hold covered, as a discrete-time CBF.

A speed barrier ``h = c - qd' W qd`` (W constant, symmetric, W >= 0: the ball of (13), or a URDF arm's
weighted joint speeds) has relative degree 1, and the paper's row asks only h' >= -class_k(h) at the
sample. Held over [t_k, t_k + dt], an input that meets that row can still take the speed out within the
hold (the term dt^2 ||qdd||_W^2 of ||qd + dt qdd||_W^2, and the jerk, which a light wrist makes large).
This row instead bounds the speed over the whole hold.

Write S = W^1/2 (S' S = W), v = qd_k, and for the model at the sample (M = M(q_k), n = n(q_k, qd_k))

    a(u)   = M^-1 ((1 - alpha) tau_r - n)                          the model acceleration, no human
    j_m(u) = -M^-1 (Mdot a + dn/dq qd + dn/dqd a)                   the model jerk along the model motion

(both affine in u, Mdot = dM/dq[qd]). Over [0, s] the true mean acceleration, to second order in s, is

    a + (s/2) j_m + eta + d + (s/2) e_j,

eta = M^-1 alpha tau_h (the human, any measurable ||tau_h(t)|| <= tau_h_max, jumps allowed), d the true arm's
acceleration error at the sample (``uncertainty.masses_rel``), and e_j what the human and the mass error add to
the jerk. With s <= dt, a + (s/2) j_m lies on the segment [a, a + (dt/2) j_m], so every qd(s) lies in
v + s K, with K = segment + the bounded sets: a fixed convex set. The map s -> max_{w in K} ||S (v + s w)|| is
convex, so the largest speed of the hold is at s = 0 or s = dt, and

    max_{0 <= s <= dt} ||S qd(s)|| <= max(||S v||, Phi(u)),   Phi = max over the two segment ends y_e of
    sqrt( (|vhat' y_e| + dt E_par)^2 + (||y_e - vhat vhat' y_e|| + dt E_all)^2 ),   y_e = S (v + dt w_e),

vhat = S v / ||S v|| (0 at rest), E_par a bound on |vhat' S e| and E_all on ||(I - vhat vhat') S e|| for the
error e = eta + d + (dt/2) e_j:

    eta:   alpha tau_h_max ||vhat' S M^-1||  and  alpha tau_h_max ||S M^-1||_F
    d:     the mass box's bounds of cogsym.symbolic.margins: the row bound with the row vhat' S (E_par) and
           the matrix bound with (I - vhat vhat') S (E_all)
    e_j:   alpha tau_h_max (||S M^-1 Mdot M^-1||_F + ||S M^-1 dn/dqd M^-1||_F)  (the human's jerk, both terms
           with their own human torque), and for a mass box the bound of cogsym.symbolic.margins._JerkShare
           with L = S: the true arm's jerk against the model's, and its human jerk against the model's

The row is the discrete-time CBF h(t_k + dt) >= max(0, h_k - dt class_k(h_k)), i.e.

    Phi(u)^2 <= rho^2 = min(c, ||S v||^2 + dt class_k(h_k)),

and then h >= 0 on the whole hold when h_k >= 0 (h(s) >= min(h_k, h(dt))). It is written in the units of the
paper's row, ``s(u) = (rho^2 - Phi(u)^2) / dt >= 0``, and enters the step as the margin

    nu_v(u) = max(0, (b - a u) - s(u)),

so that ``b - a u >= nu_v(u)`` is the paper's row and this one together. Phi is convex in u (|affine| and
norms of affine maps plus convex terms, composed with the nondecreasing norm of R^2_+), so nu_v is convex
and every margin row the step cuts from it is valid. The dt^2 ||S w_e||^2 term that a continuous-time row
misses is in Phi exactly, with its sign.

With ``order`` 3 (``safety.hold_taylor_order``) the mean acceleration's next term, (s^2 / 6) times the
snap along the model motion, is added to both error bounds, by the norms of its coefficients in the net
torque tau - n at the sample (the snap is quadratic in the torque).

What this row rests on (docs/theory/margins.md): the convexity in s and the bounds of eta, d and the mass
box's share of the jerk at the sample are proved; the model jerk is exact; the rest of the mean
acceleration beyond the expansion's order is not bounded: it is checked by tests/test_hold_rows.py (dense
holds against the worst human feedback on the model and the box's corners), not proved.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs
import numpy as np

from cogsym.declare.robots import chol_solve
from cogsym.declare.system import AugmentedSystem
from cogsym.errors import ModelError
from cogsym.symbolic.hocbf import DerivedBarrier, is_sphere, sphere_point

#: the smallest square a norm of the margins takes the root of: far below any square that matters
#: (1e-300, root 1e-150), so that the margins' values are unchanged and their Jacobian finite
NORM_FLOOR = 1e-300


def floored_root(square: cs.SX) -> cs.SX:
    """sqrt(max(square, NORM_FLOOR)): the value sqrt(square) above the floor (so still a bound),
    and a finite derivative where square = 0 (sqrt's is infinite there, and times a zero
    derivative of the square, NaN: the margin Jacobian at rest or at a zero torque)."""
    return cs.sqrt(cs.fmax(square, NORM_FLOOR))


def floored_norm(v: cs.SX) -> cs.SX:
    """The 2-norm of a vector, the Frobenius norm of a matrix, by :func:`floored_root`."""
    return floored_root(cs.sumsqr(v))


@dataclass(frozen=True)
class SpeedForm:
    """h = c - qd' W qd: the constant c and S = W^1/2 (n, n), numbers."""

    c: float
    S: np.ndarray


def speed_form(d: DerivedBarrier, system: AugmentedSystem) -> SpeedForm | None:
    """The form c - qd' W qd of a relative-degree-1 barrier of h, or None when h is not of that form
    (then the barrier keeps the row of :mod:`cogsym.symbolic.margins`)."""
    if d.relative_degree != 1 or cs.depends_on(d.h, system.q) or cs.depends_on(d.h, system.x[2 * system.n:]):
        return None
    qd = system.qd
    hess = cs.hessian(d.h, qd)[0]
    if cs.depends_on(hess, system.x):
        return None
    at_zero = cs.Function("h0", [system.x], [d.h, cs.gradient(d.h, qd), -0.5 * hess])
    h0, g0, W = (np.array(v, float) for v in at_zero(np.zeros(system.nx)))
    if np.abs(g0).max() > 0.0:
        return None
    W = 0.5 * (W + W.T)
    lam, V = np.linalg.eigh(W)
    if lam.min() < -1e-12 * max(1.0, lam.max()) or lam.max() <= 0.0:
        return None
    S = (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T
    return SpeedForm(float(h0.ravel()[0]), S)


def affine_in(expr: cs.SX, u: cs.SX) -> cs.SX:
    """``expr``, affine in ``u``, written as expr(0) + (d expr / du) u. Both coefficients depend on the
    state alone, so that the step's split (``casadi.extract_parametric``) computes them once per step and
    leaves a product with u to each input, whose Jacobian in u is the coefficient itself."""
    jac = cs.jacobian(expr, u)
    if cs.depends_on(jac, u):
        raise ValueError("affine_in: the expression is not affine in u")
    return cs.substitute(expr, u, cs.DM.zeros(u.shape)) + jac @ u


@dataclass(frozen=True)
class HoldDynamics:
    """What every hold row of a model shares at the sample: M^-1 (by the Cholesky factor of M), the model
    acceleration a(u) and jerk j_m(u), Mdot, dn/dqd, the two products M^-1 Mdot M^-1 and
    M^-1 dn/dqd M^-1 that the human's share of the jerk goes through, the net torque tau - n and (order 3)
    the snap's coefficients."""

    Minv: cs.SX
    a: cs.SX
    jerk: cs.SX
    Mdot: cs.SX
    dn_dqd: cs.SX
    Minv_Mdot_Minv: cs.SX
    Minv_dn_dqd_Minv: cs.SX
    net: cs.SX
    snap: tuple | None

    @staticmethod
    def of(system: AugmentedSystem, order: int) -> "HoldDynamics":
        """The pieces at the sample; the snap's coefficients only for ``order`` 3.

        With D = dn/dqd and the bias n = C qd + G, C of M's Christoffel symbols (quadratic in qd),
        D = 2 C and Mdot = C + C' = (D + D') / 2, so that the jerk's right-hand side is

            Mdot a + dn/dq qd + D a = dn/dq qd + (Mdot + D) a,

        one Jacobian of the bias and one directional derivative, with no derivative of M (whose
        graph, a 7-joint arm's CRBA differentiated along qd, is larger than the rest together).
        :func:`check_christoffel` holds the robot to that form.

        The torque is affine in u, tau = tau_0 + B u (B = (1 - alpha) [I 0]), so with
        a_0 = M^-1 (tau_0 - n) the acceleration and the jerk are, exactly,

            a(u) = a_0 + M^-1 B u,
            j_m(u) = -M^-1 (dn/dq qd + (Mdot + D) a_0) - (M^-1 Mdot M^-1 + M^-1 D M^-1) B u,

        their coefficients of u read off the two products the human's jerk needs as well, where
        differentiating the triangular solves in u would solve once per input. As M^-1 is symmetric,
        M^-1 Mdot M^-1 = (P + P') / 2 with P = M^-1 D M^-1."""
        robot, q, qd, u = system.robot, system.q, system.qd, system.u
        M = robot.mass_matrix(q)
        n_bias = robot.bias(q, qd)
        R = cs.chol(M)
        dn_dqd = cs.jacobian(n_bias, qd)
        Mdot = 0.5 * (dn_dqd + dn_dqd.T)
        check_christoffel(robot, M, Mdot, q, qd)
        dn_dq_qd = cs.jtimes(n_bias, q, qd)
        K = Mdot + dn_dqd
        tau = (1 - system.alpha) * system.tau_r
        B = cs.jacobian(tau, u)
        tau_0 = cs.substitute(tau, u, cs.DM.zeros(u.shape))
        solve = lambda y: chol_solve(R, y)  # noqa: E731
        Minv = solve(cs.SX.eye(system.n))  # spd_inverse(M), sharing R
        Minv_dn_dqd_Minv = Minv @ dn_dqd @ Minv
        Minv_Mdot_Minv = 0.5 * (Minv_dn_dqd_Minv + Minv_dn_dqd_Minv.T)  # M^-1 symmetric
        a_0 = solve(tau_0 - n_bias)
        a = a_0 + (Minv @ B) @ u
        jerk = -solve(dn_dq_qd + K @ a_0) - ((Minv_Mdot_Minv + Minv_dn_dqd_Minv) @ B) @ u
        net = affine_in(tau - n_bias, u)
        parts = (Minv, a, jerk, Mdot, dn_dqd, Minv_Mdot_Minv, Minv_dn_dqd_Minv, net)
        if order == 2:
            return HoldDynamics(*parts, None)
        # the snap along the model motion as a polynomial in the net torque Delta = tau - n: its
        # value, Jacobian and Hessians at Delta = 0 (the snap is quadratic in the torque)
        tau_s, delta = cs.SX.sym("tau", system.n), cs.SX.sym("delta", system.n)
        acc = solve(tau_s - n_bias)
        jerk_s = -solve(dn_dq_qd + K @ acc)
        snap_s = cs.jtimes(jerk_s, q, qd) + cs.jtimes(jerk_s, qd, acc)  # tau held, the state moving
        snap_d = cs.substitute(snap_s, tau_s, n_bias + delta)
        zero = cs.DM.zeros(system.n)
        c0 = cs.substitute(snap_d, delta, zero)
        c1 = cs.substitute(cs.jacobian(snap_d, delta), delta, zero)
        c2 = [cs.hessian(snap_d[i], delta)[0] for i in range(system.n)]
        return HoldDynamics(*parts, (c0, c1, c2))


#: the states :func:`check_christoffel` compares Mdot at, and its relative tolerance (a few hundred
#: round-offs of the largest entry: the two sides are the same quantity by two exact routes)
CHRISTOFFEL_STATES = 4
CHRISTOFFEL_RTOL = 1e-9


def check_christoffel(robot, M: cs.SX, Mdot: cs.SX, q: cs.SX, qd: cs.SX, *, part: str = "") -> None:
    """ModelError unless ``Mdot`` ((dn/dqd + dn/dqd') / 2) equals dM/dq[qd] at CHRISTOFFEL_STATES
    seeded random states: the hold rows' jerk takes Mdot from the bias, which holds when the bias is
    C qd + G with C of M's Christoffel symbols (a rigid-body model; no friction or damping in it).
    ``part`` names a share of the dynamics (a link's) in the message."""
    f = cs.Function("christoffel_check", [q, qd], [cs.jtimes(M, q, qd), Mdot])
    rng = np.random.default_rng(0)
    for _ in range(CHRISTOFFEL_STATES):
        qv, qdv = rng.uniform(-np.pi, np.pi, q.shape[0]), rng.uniform(-1.0, 1.0, q.shape[0])
        direct, from_bias = (np.array(v, float) for v in f(qv, qdv))
        scale = max(1.0, np.abs(direct).max())
        if not np.abs(direct - from_bias).max() <= CHRISTOFFEL_RTOL * scale:
            raise ModelError(
                f"robot {robot.name!r}: {part}its bias is not C(q, qd) qd + G(q) with C from M's Christoffel symbols "
                f"(dM/dq[qd] differs from (dn/dqd + dn/dqd')/2 by {np.abs(direct - from_bias).max():.3g} at "
                f"q = {np.round(qv, 3).tolist()}, qd = {np.round(qdv, 3).tolist()}); the hold rows need a rigid-body "
                "bias (no friction or damping in Robot.bias), or safety.sampled_data_margin = false")


def is_position_form(d: DerivedBarrier, system: AugmentedSystem) -> bool:
    """Whether the last chain element psi of ``d`` is a function of (q, qd) affine in qd (a position
    barrier's psi_{r-1}: h(q), or h' + class_k(h)), the form :func:`position_hold_margin` covers."""
    psi = d.psi[-1]
    if cs.depends_on(psi, system.x[2 * system.n:]) or not cs.depends_on(psi, system.q):
        return False
    return not cs.depends_on(cs.jacobian(psi, system.qd), system.qd)


def is_sphere_form(d: DerivedBarrier) -> bool:
    """Whether ``d`` is a sphere obstacle of relative degree 2, h = ||x(q) - c||^2 - R^2 for a point x of a link
    (:func:`cogsym.declare.barriers.sphere_obstacle_barrier`), whose terms :func:`sphere_terms` gives."""
    return is_sphere(d.barrier) and d.relative_degree == 2


def sphere_terms(d: DerivedBarrier, system: AugmentedSystem, acc: cs.SX, jrk: cs.SX):
    """(c_j, dc_j/dq[qd], dF/dqd, psi'') of a sphere row (:func:`is_sphere_form`) from the point's motion
    (``Robot.point_motion``: x, J, Jdot, K, L) instead of derivatives of psi in q. With e = x - c and the
    point's derivatives x1 = J qd, x2 = J acc + K, x3 = J jrk + 3 Jdot acc + L, h's derivatives along the
    motion are h0..h3 = ||e||^2 - R^2, 2 e.x1, 2 (x1.x1 + e.x2), 2 (3 x1.x2 + e.x3); psi_1 = h1 +
    class_k_0(h0) is a function P(h0, h1), and with P_0, P_1 its partial derivatives (e' the transpose)

        c_j = P_1 2 e'J,   dc_j/dq[qd] = (d/dt P_1) 2 e'J + P_1 2 (x1'J + e'Jdot),
        dF/dqd = P_0 2 e'J + P_1 2 (x1'J + e'Jdot) + dc_j/dq[qd]

    (F = psi_q qd and psi affine in qd: dF/dqd = psi_q + dc_j/dq[qd]; c_j depends on q alone, so its
    rate takes no acceleration), and psi'' is d^2/dt^2 of P along h0..h3."""
    b = d.barrier
    pm, e, v = sphere_point(b, system)
    x2 = pm.J @ acc + pm.K
    x3 = pm.J @ jrk + 3.0 * pm.Jdot @ acc + pm.L
    jets = cs.vertcat(cs.sumsqr(e) - b.radius_m ** 2, 2.0 * cs.dot(e, v), 2.0 * (cs.dot(v, v) + cs.dot(e, x2)),
                      2.0 * (3.0 * cs.dot(v, x2) + cs.dot(e, x3)))
    H = cs.SX.sym("H", 4)
    P = H[1] + b.class_k_at(0)(H[0])
    dt = lambda f: cs.jtimes(f, H[:3], H[1:])  # noqa: E731 (d/dt along the jets)
    P0, P1 = cs.jacobian(P, H[0]), cs.jacobian(P, H[1])
    at = lambda f: cs.substitute(f, H, jets)  # noqa: E731
    ej, grad_v = 2.0 * e.T @ pm.J, 2.0 * (v.T @ pm.J + e.T @ pm.Jdot)
    c_j = at(P1) * ej
    c_dot = at(dt(P1)) * ej + at(P1) * grad_v
    F_qd = at(P0) * ej + at(P1) * grad_v + c_dot
    return c_j, c_dot, F_qd, at(dt(dt(P)))


def second_time_derivative(psi: cs.SX, q: cs.SX, qd: cs.SX, acc: cs.SX, jrk: cs.SX) -> cs.SX:
    """d^2/dt^2 psi(q(t), qd(t)) at t = 0 along q(t) = q + t qd + t^2/2 acc + t^3/6 jrk, by two
    derivatives in the one scalar t (the same value as nested directional derivatives in q and qd,
    in fewer instructions)."""
    t = cs.SX.sym("t")
    moving = cs.substitute(psi, cs.vertcat(q, qd),
                           cs.vertcat(q + t * qd + t * t / 2 * acc + t ** 3 / 6 * jrk, qd + t * acc + t * t / 2 * jrk))
    return cs.substitute(cs.jacobian(cs.jacobian(moving, t), t), t, 0.0)


def position_hold_margin(d: DerivedBarrier, system: AugmentedSystem, dyn: HoldDynamics, tau_h_max: cs.SX,
                         dt: cs.SX, box=None) -> cs.SX:
    """nu_sd(x, u) of a position row (:func:`is_position_form`): along the hold, with R(x, u) the row's
    slowest rate of psi at the sample (human and mass box included, :mod:`cogsym.symbolic.margins`),

        psi(s) >= psi_k + s R + (s^2 / 2) Q(u),   Q = psi''_m(u) - (what the human and the mass error move it by),

    psi''_m the model's second derivative of psi along its own motion with no human (exact: affine in u
    through a(u) and the jerk j_m(u)), to second order in s. With the row R + class_k(psi_k) >= nu_sd,
    psi(s) >= psi_k - s class_k(psi_k) + s nu_sd + (s^2 / 2) Q >= 0 on the hold when

        nu_sd = (dt / 2) max(0, -Q(u)) + max(0, class_k(psi_k+) - psi_k+ / dt),   psi_k+ = max(psi_k, 0)

    (the second term is 0 for a linear class-K with gain * dt <= 1). With psi' = F(x) + c_j(q) qdd, F = psi_q qd,
    c_j = d psi / d qd (a function of q), and the human's acceleration M^-1 alpha tau_h(t), which may jump:
    psi'(s) >= R_k + s Q to first order in s, where the human acts through two channels, each with its own
    torque: the speed it has built up, through (F_qd - c_j M^-1 dn/dqd) M^-1, and its torque at the instant,
    whose term -||c_j M^-1 alpha|| tau_h_max of R_k changes at the rate of (dc_j/dq[qd] - c_j M^-1 Mdot) M^-1.
    Q subtracts tau_h_max alpha times the norm of each. On the true arm (``box``, with ``box.jerk`` its
    :class:`~cogsym.symbolic.margins._JerkShare`) psi'' = F_q qd + (F_qd + c_dot) a_t + c_j j_t differs from
    the model's by (F_qd + c_dot) delta + c_j (j_t - j_m), delta = a_t - a: the first bounded by the box's row
    bound with the row F_qd + c_dot, the second by the jerk share's bound with L = c_j; each human channel's
    matrices are the true arm's, which adds the jerk share's gain bound (L = c_j) and its inverse bound for
    the rows F_qd and c_dot. -Q is affine plus convex in u, so nu_sd is convex. The second-order rest is not
    bounded."""
    n, q, qd = system.n, system.q, system.qd
    psi = d.psi[-1]
    acc, jrk = cs.SX.sym("qdd", n), cs.SX.sym("qddd", n)
    if is_sphere_form(d):
        c_j, c_dot, F_qd, d2 = sphere_terms(d, system, acc, jrk)
    else:
        c_j = cs.jacobian(psi, qd)  # (1, n), a function of q
        c_dot = cs.jtimes(c_j, q, qd)
        F_qd = cs.jacobian(cs.jtimes(psi, q, qd), qd)
        d2 = second_time_derivative(psi, q, qd, acc, jrk)
    Q_model = affine_in(cs.substitute(d2, cs.vertcat(acc, jrk), cs.vertcat(dyn.a, dyn.jerk)), system.u)
    at = system.alpha * tau_h_max
    # the built-up speed's row (F_qd - c_j M^-1 dn/dqd) M^-1 and the rate of c_j M^-1,
    # (dc_j/dq[qd] - c_j M^-1 Mdot) M^-1, from the shared products
    human = at * (floored_norm(F_qd @ dyn.Minv - c_j @ dyn.Minv_dn_dqd_Minv)
                  + floored_norm(c_dot @ dyn.Minv - c_j @ dyn.Minv_Mdot_Minv))
    mass = cs.SX(0.0)
    if box is not None:
        jerk = box.jerk
        mass = (box.row_margin(F_qd + c_dot, system.alpha, tau_h_max) + jerk.size(c_j) * (jerk.free + at * jerk.gain)
                + at * jerk.inverse * (jerk.size(F_qd) + jerk.size(c_dot)))
    Q = Q_model - human - mass
    class_k = d.barrier.class_k_at(d.relative_degree - 1)
    psi_plus = cs.fmax(psi, 0.0)
    return 0.5 * dt * cs.fmax(0.0, -Q) + cs.fmax(0.0, class_k(psi_plus) - psi_plus / dt)


def speed_hold_margin(d: DerivedBarrier, form: SpeedForm, system: AugmentedSystem, dyn: HoldDynamics,
                      tau_h_max: cs.SX, dt: cs.SX, u: cs.SX, box=None, *, second_order: bool = True) -> cs.SX:
    """nu_v(x, u) of the module docstring for the speed barrier ``d`` (``box``: the mass box of
    :mod:`cogsym.symbolic.margins` made with ``dyn``, None for an exact model). ``second_order = False``
    drops the dt^2 content of Phi (it linearises ||S (v + dt w)||^2 in dt), which only the tests that show
    it is needed use."""
    n = system.n
    S = cs.DM(form.S)
    v = system.qd
    Sv = S @ v
    nv = floored_norm(Sv)
    vhat = Sv / nv
    at = system.alpha * tau_h_max
    SMinv = S @ dyn.Minv
    H_par = at * floored_norm(vhat.T @ SMinv)
    H_all = at * floored_norm(SMinv)
    H_jerk = at * (floored_norm(S @ dyn.Minv_Mdot_Minv) + floored_norm(S @ dyn.Minv_dn_dqd_Minv))
    E_par, E_all, J_mass = cs.SX(0.0), cs.SX(0.0), cs.SX(0.0)
    if box is not None:
        jerk = box.jerk
        E_par = box.row_margin(vhat.T @ S, system.alpha, tau_h_max)
        E_all = box.vector_margin((cs.SX.eye(n) - vhat @ vhat.T) @ S, system.alpha, tau_h_max)
        J_mass = jerk.size(S) * (jerk.free + at * jerk.gain)
    rest = cs.SX(0.0)
    if dyn.snap is not None:
        c0, c1, c2 = dyn.snap
        T_net = floored_norm(dyn.net) + at
        H2 = cs.vertcat(*[cs.vec(c).T for c in c2])  # (n, n^2): row i the Hessian of snap_i
        snap = floored_norm(S @ c0) + floored_norm(S @ c1) * T_net + 0.5 * T_net ** 2 * floored_norm(S @ H2)
        rest = dt * dt / 6.0 * snap
    e_par = H_par + E_par + 0.5 * dt * (H_jerk + J_mass) + rest
    e_all = H_all + E_all + 0.5 * dt * (H_jerk + J_mass) + rest
    class_k = d.barrier.class_k_at(0)
    h_k = d.h
    rho2 = cs.fmin(form.c, cs.sumsqr(Sv) + dt * class_k(h_k))
    phis = []
    for w in (dyn.a, dyn.a + 0.5 * dt * dyn.jerk):
        y = affine_in(S @ (v + dt * w), u)
        par = vhat.T @ y
        perp = y - vhat * par
        if second_order:
            phis.append(cs.sumsqr(cs.vertcat(cs.fabs(par) + dt * e_par, floored_norm(perp) + dt * e_all)))
        else:
            # the first-order part alone: ||S v||^2 + 2 dt (S v)' S w and the first-order error terms
            phis.append(cs.sumsqr(Sv) + 2.0 * dt * (Sv.T @ S @ w) + 2.0 * dt * nv * e_par)
    phi2 = cs.fmax(phis[0], phis[1])
    s = (rho2 - phi2) / dt
    return cs.fmax(0.0, d.b - d.a @ u - s)
