"""Margins that make each hard row hold between samples and for a wrong model.

The paper's robust row (:mod:`cogsym.symbolic.hocbf`) asks, at the sample t_k,

    r(x, u) = Lf psi + Lg psi u + class_k(psi) - ||Ld psi|| tau_h_max >= 0,

which keeps psi = psi_{r-1} (and so h) non-negative only if it holds at every
instant, for the true arm. Two margins nu(x, u) >= 0 are subtracted from b so that it
does, with u held over [t_k, t_k + dt] (zero-order hold) and any human torque
||tau_h(t)|| <= tau_h_max, even one that jumps inside the hold.

Mass uncertainty (``uncertainty.masses_rel = r``). The true arm has
M_t = sum_i s_i M_i, n_t = sum_i s_i n_i with s_i in [1 - r, 1 + r] (``Robot.link_dynamics``:
M_i >= 0, sum M_i = M, sum n_i = C qd + G). With tau = (1 - alpha) tau_r + alpha tau_h and
the model's acceleration qdd_m = M^-1 (tau - n), the true one differs by

    M_t (qdd_t - qdd_m) = -sum_i eps_i w_i,   eps_i = s_i - 1,   w_i = n_i + M_i qdd_m.

With E = M^-1/2 (M_t - M) M^-1/2, ||E|| <= r (because -r M <= sum eps_i M_i <= r M), and
P_i = M^-1/2 M_i M^-1/2 (P_i >= 0, sum P_i = I, so ||sum eps_i P_i|| <= r):

    ||M^1/2 (qdd_t - qdd_m)|| <= K = r / (1 - r) [ W + alpha tau_h_max sqrt(tr M^-1) ],

    W = sum_i ||c_i||_{M^-1} + ||(1 - alpha) tau_r||_{M^-1},   c_i = n_i - M_i M^-1 n,

where ||y||_{M^-1} = sqrt(y' M^-1 y) and sqrt(tr M^-1) bounds ||M^-1/2|| (w_i split into c_i and
its torque part, on which ||sum eps_i P_i|| <= r acts). For the row itself a sharper bound is used.
With j = d psi / d qd, y = j M^-1, e = sum_i eps_i w_i (so qdd_t - qdd_m = -M_t^-1 e), Delta M =
sum_i eps_i M_i and M_t^-1 = M^-1 - M^-1 Delta M M^-1 + M^-1 Delta M M^-1 Delta M M_t^-1,

    j (qdd_t - qdd_m) = -y e + y Delta M M^-1 e + y Delta M M^-1 Delta M (qdd_t - qdd_m).

Split the torque part of w_i into the robot's, w_i^u = c_i + Q_i (1 - alpha) tau_r = n_i + M_i
M^-1 ((1 - alpha) tau_r - n) with Q_i = M_i M^-1, and the human's, Q_i alpha tau_h; with z_i =
y Q_i (so ||z_i|| = ||M^-1 M_i y'||) and ||M^-1/2 Delta M M^-1/2|| <= r, term by term:

    |j (qdd_t - qdd_m)| <= r [ sum_i |y w_i^u| + alpha tau_h_max sum_i ||z_i|| ]  (first order, sharp in the robot's part)
                         + r^2 [ sum_i sum_k |z_i w_k^u| + alpha tau_h_max ||j||_{M^-1} sqrt(tr M^-1) ]
                                          (second order; each eps_i eps_k taken with either sign, so a bound)
                         + r^2 ||j||_{M^-1} K = r^3 / (1 - r) ||j||_{M^-1} [ W + alpha tau_h_max sqrt(tr M^-1) ]   (the rest)

(each robot term keeps w_i^u whole: the bias and the torque that holds it against gravity cancel
in it, where a bound of each alone, c_i and (1 - alpha) tau_r, would add two large numbers; on the
Panda holding its weight the split bound was several times this one, which
tests/test_urdf.py holds against the box's corners).  The mass error enters psi's derivative only
through qdd (psi_0 .. psi_{r-2} must not depend on qd, checked), so nu_unc is this bound. It is
convex in u (a sum of norms and absolute values of affine functions of tau_r) and needs no
torque bound. Along the direction of tau_r that raises the row most, the row gains ||j||_{M^-1}
per unit of ||M^-1/2 (1 - alpha) d tau_r|| and the margin at most r + r^2 sqrt(N) + r^3 / (1 - r)
of that (N links: sum_i ||P_i a|| <= sqrt(N) ||a||), which is below 1 for r = 0.3 up to
N = 54 links, so a larger torque still gains more than its margin costs. Above it (r > 0.47 for
2 links, r > 0.41 for 7; uncertainty.masses_rel allows up to 0.5) the bound still holds but that
argument does not.

Sampled data (``safety.sampled_data_margin``). Along the hold [t_k, t_k + dt] the input u is
fixed and the state moves. Write psi for the row's last chain element psi_{r-1} and

    R(x, u) = Lf psi + Lg psi u - ||Ld psi|| tau_h_max - nu_unc(x, u)

for the slowest rate of psi at the state x: psi' >= R(x(t), u) at every instant, whatever the human
torque in the ball does (it may jump inside the hold) and for every arm in the model-error box. The
QP's row with its margins reads R(x_k, u) + class_k(psi_k) >= nu_sd. Along the hold R itself moves,
at a rate no less than

    S(x, u) = dR/dx (f + g u) - alpha tau_h_max ||M^-1 dR/dqd'|| - K ||dR/dqd||_{M^-1}

(the human's share of the state's rate bounded by its norm, the true arm's extra acceleration by
K, as in the mass bound above; R is Lipschitz, its derivative exists almost everywhere). If S >= S_min
on the hold, then psi(s) >= psi_k + s R(x_k, u) + s^2 S_min / 2, and with the row,

    psi(s) >= psi_k - s class_k(psi_k) + s nu_sd + s^2 S_min / 2   for 0 <= s <= dt,

which is >= 0 when psi_k >= 0 and

    nu_sd = dt / 2 max(0, -S_min) + max(0, class_k(psi_k+) - psi_k+ / dt),   psi_k+ = max(psi_k, 0).

The second term is 0 for a linear last class-K with gain kappa dt <= 1 (every row cogsym declares);
it makes the argument hold for any class-K and sample time. The earlier chain elements psi_0 ..
psi_{r-2} follow from psi >= 0 in continuous time (the chain's identities), so h >= 0 on the hold and
the next sample starts inside.

S_min, the least rate over the hold, is taken from S at two states: x_k and the state the model
reaches by the end of the hold at its own rate, x_e = x_k + dt (f + g u), as

    S_min = min(S(x_k), S(x_e)) - |S(x_e) - S(x_k)|,

the least of the two less their difference once more, and the first term of nu_sd is taken
F = ``safety.sampled_data_factor`` times. S at x_k is exact (a lower bound there); the variation
of S over the hold, which S_min extrapolates from its ends, is not bounded symbolically: the true
arm and the human move the state off the model's path (on an ill-conditioned M a 30% mass error
can turn the light joint's acceleration around), and S with it. That F covers it is checked, not
proved, by the hold certificate of :func:`cogsym.certify.envelope.hold_certificate` (dense
integration of the hold on plants at the model-error box's corners, against the worst human
feedback at every sub-step and held torques) over the states ``cogsym envelope`` visits.

Both margins depend on u (through the state's rate and the torque); the
controllers solve first without them, evaluate them at the solution and re-solve while
the input does not satisfy its own margins (:mod:`cogsym.control.cbf_qp`, the C step).
Soft rows get none.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as cs

from cogsym.declare.robots import spd_inverse
from cogsym.declare.system import AugmentedSystem
from cogsym.errors import ModelError
from cogsym.symbolic.hocbf import DerivedBarrier
from cogsym.symbolic.hold_rows import (HoldDynamics, affine_in, check_christoffel, floored_norm, floored_root,
                                      is_position_form, position_hold_margin, speed_form, speed_hold_margin)

#: QP solves per step at most, the margins re-evaluated at each solution (both controllers)
MARGIN_SOLVES = 12
#: halvings of the segment from a QP input still short of its margins toward the brake, when the
#: brake meets them (both controllers): the blended input is within 2^-12 of the segment's length of
#: the nearest that meets them
BLEND_STEPS = 12

#: the C step's tolerance for a margin met (round-off of its exact QP's answer; the Python
#: controller allows clarabel's accuracy instead, cogsym.control.cbf_qp.QP_MARGIN_RTOL)
MARGIN_RTOL = 1e-9
#: a row short of its margin is re-solved with need + MARGIN_OVERSHOOT (need - enforced):
#: the next solution meets it at once when the margin grows by at most 0.2 per unit of
#: enforced margin (its rate in u times dt is small), and converges otherwise
MARGIN_OVERSHOOT = 0.25


def _linear_gain(k) -> float | None:
    """The gain of a linear class-K function, None for any other."""
    return float(k.gains[0]) if k.name == "linear" and len(k.gains) == 1 else None


def _mnorm(y: cs.SX, Minv: cs.SX) -> cs.SX:
    """||y||_{M^-1} = sqrt(y M^-1 y') of a row vector y, by :func:`~cogsym.symbolic.hold_rows.floored_root`."""
    return floored_root(y @ Minv @ y.T)


@dataclass(frozen=True)
class _JerkShare:
    """What the mass box adds to the jerk terms of the hold rows (:mod:`cogsym.symbolic.hold_rows`), each
    a bound for a left matrix L (k, n) in units of its size ||L M^-1/2||_F (:meth:`size`). With the true
    arm's M_t = M + dM, dM = sum_i eps_i M_i (and so for every quantity linear in the masses: the bias
    n, D = dn/dqd, Mdot = (D + D') / 2, K = Mdot + D, c = dn/dq qd), |eps_i| <= r, the true jerk of the
    motion without human, j_t = -M_t^-1 (K_t a_t + c_t), differs from the model's j_m by

        j_t - j_m = -M_t^-1 y,   y = sum_i eps_i (K_i a + c_i + M_i j_m) + (sum_i eps_i K_i + K) delta,

    delta = a_t - a the true arm's acceleration error (||M^1/2 delta|| <= the box's K). With
    M_t^-1 = M^-1/2 R M^-1/2, R = (I + E)^-1, ||R|| <= 1 / (1 - r), ||R - I|| <= r / (1 - r):

        ||L (j_t - j_m)|| <= size(L) * free,   free = [r sum_i ||p_i||_M^-1 + (r sum_i |K_i| + |K|) K_box] / (1 - r),

    p_i = K_i a + c_i + M_i j_m (affine in u), |A| = ||M^-1/2 A M^-1/2||_F. The human's jerk goes
    through M_t^-1 X_t M_t^-1 (X = D: the speed it builds up; X = Mdot: its gain moving), and

        M_t^-1 X_t M_t^-1 - M^-1 X M^-1 = M^-1/2 [(R - I) X~ R + X~ (R - I) + R dX~ R] M^-1/2,

    X~ = M^-1/2 X M^-1/2, so per unit of ||w|| (||M^-1/2 w|| <= sqrt(tr M^-1) ||w||), summed over both X:

        gain = sqrt(tr M^-1) sum_X [ (r / (1 - r)) (1 / (1 - r) + 1) |X| + r / (1 - r)^2 sum_i |X_i| ],

    and a row P acting on the human's acceleration through M_t^-1 instead of M^-1 moves by at most
    size(P) * inverse ||w||, inverse = r / (1 - r) sqrt(tr M^-1). Every step is a norm inequality: the
    bounds hold at the sample for every arm in the box and every torque in the human's ball."""

    Minv: cs.SX
    free: cs.SX
    gain: cs.SX
    inverse: cs.SX

    def size(self, L: cs.SX) -> cs.SX:
        """||L M^-1/2||_F."""
        return floored_root(cs.trace(L @ self.Minv @ L.T))


@dataclass(frozen=True)
class _MassBox:
    """What every row's mass bound shares (module docstring): per link (Q_i, w_i^u), with Q_i =
    M_i M^-1 and w_i^u = c_i + Q_i (1 - alpha) tau_r, c_i = n_i - M_i M^-1 n, and the spread
    S = W + alpha tau_h_max sqrt(tr M^-1), convex in u; with the hold rows' dynamics, its share of
    their jerk terms (``jerk``, :meth:`jerk_share`)."""

    r: float
    Minv: cs.SX
    links: tuple
    spread: cs.SX
    root_tr: cs.SX
    jerk: "_JerkShare | None" = None

    @staticmethod
    def of(system: AugmentedSystem, Minv: cs.SX, tau_h_max: cs.SX, r: float,
           dyn: HoldDynamics | None = None) -> "_MassBox":
        pairs = system.robot.link_dynamics(system.q, system.qd)
        n_all = sum((ni for _, ni in pairs), cs.SX.zeros(system.n))
        tau_r = (1 - system.alpha) * system.tau_r
        c = [ni - Mi @ Minv @ n_all for Mi, ni in pairs]
        Q = [Mi @ Minv for Mi, _ in pairs]
        links = tuple((Qi, ci + Qi @ tau_r) for Qi, ci in zip(Q, c))
        W = sum(_mnorm(ci.T, Minv) for ci in c) + _mnorm(tau_r.T, Minv)
        root_tr = cs.sqrt(cs.fmax(cs.trace(Minv), 0.0))
        box = _MassBox(r, Minv, links, W + system.alpha * tau_h_max * root_tr, root_tr)
        return box if dyn is None else replace(box, jerk=box.jerk_share(system, dyn))

    @property
    def K(self) -> cs.SX:
        """A bound on ||M^1/2 (qdd_true - qdd_model)||."""
        return self.r / (1.0 - self.r) * self.spread

    def row_margin(self, j: cs.SX, alpha: cs.SX, tau_h_max: cs.SX) -> cs.SX:
        """nu_unc of a row whose last psi has d psi / d qd = j (1, n): a bound on
        |j (qdd_true - qdd_model)| over the mass box, sharp to first order, a bound of the second, plus
        a bounded third-order rest (module docstring)."""
        r = self.r
        y = j @ self.Minv  # (1, n)
        jn = _mnorm(j, self.Minv)
        z = [y @ Qi for Qi, _ in self.links]
        w = [wi for _, wi in self.links]
        first = sum(cs.fabs(y @ wi) for wi in w) + alpha * tau_h_max * sum(floored_norm(zi) for zi in z)
        second = (sum(cs.fabs(zi @ wk) for zi in z for wk in w)
                  + alpha * tau_h_max * jn * self.root_tr)
        return r * first + r * r * second + r ** 3 / (1.0 - r) * jn * self.spread


    def vector_margin(self, J: cs.SX, alpha: cs.SX, tau_h_max: cs.SX) -> cs.SX:
        """A bound on ||J (qdd_true - qdd_model)|| over the mass box for a matrix J (k, n): the bound of
        :meth:`row_margin` with each absolute value of a row's term replaced by the norm of J's (the same
        expansion, each eps_i and eps_i eps_k taken with either sign)."""
        r = self.r
        Y = J @ self.Minv  # (k, n)
        Z = [Y @ Qi for Qi, _ in self.links]
        w = [wi for _, wi in self.links]
        JR = floored_root(cs.trace(J @ self.Minv @ J.T))  # ||J M^-1/2||_F
        first = sum(floored_norm(Y @ wi) for wi in w) + alpha * tau_h_max * sum(floored_norm(Zi) for Zi in Z)
        second = sum(floored_norm(Zi @ wk) for Zi in Z for wk in w) + alpha * tau_h_max * JR * self.root_tr
        return r * first + r * r * second + r ** 3 / (1.0 - r) * JR * self.spread

    def jerk_share(self, system: AugmentedSystem, dyn: HoldDynamics) -> _JerkShare:
        """The bounds of :class:`_JerkShare` for this box at the sample, from each link's share of the
        bias (its D_i = dn_i/dqd and c_i = dn_i/dq qd) and the hold dynamics' a(u), j_m(u), Mdot and D.
        Mdot_i = (D_i + D_i') / 2 holds link by link as it does for the whole arm (each link's share is the
        dynamics of that link alone), which :func:`~cogsym.symbolic.hold_rows.check_christoffel` checks."""
        r, Minv, q, qd = self.r, self.Minv, system.q, system.qd
        rho = r / (1.0 - r)

        def tilde(A: cs.SX) -> cs.SX:  # ||M^-1/2 A M^-1/2||_F
            return floored_root(cs.trace(Minv @ A @ Minv @ A.T))

        p_sum = K_sum = D_sum = Mdot_sum = cs.SX(0.0)
        for i, (Mi, ni) in enumerate(system.robot.link_dynamics(q, qd)):
            Di = cs.jacobian(ni, qd)
            Mdot_i = 0.5 * (Di + Di.T)
            check_christoffel(system.robot, Mi, Mdot_i, q, qd, part=f"link {i}'s share of ")
            Ki = Mdot_i + Di
            p_i = affine_in(Ki @ dyn.a + cs.jtimes(ni, q, qd) + Mi @ dyn.jerk, system.u)
            p_sum += _mnorm(p_i.T, Minv)
            K_sum += tilde(Ki)
            D_sum += tilde(Di)
            Mdot_sum += tilde(Mdot_i)
        free = (r * p_sum + (r * K_sum + tilde(dyn.Mdot + dyn.dn_dqd)) * self.K) / (1.0 - r)
        gain = self.root_tr * sum(rho * (1.0 / (1.0 - r) + 1.0) * tilde(X) + r / (1.0 - r) ** 2 * X_sum
                                  for X, X_sum in ((dyn.dn_dqd, D_sum), (dyn.Mdot, Mdot_sum)))
        return _JerkShare(Minv, free, gain, rho * self.root_tr)


def hold_margins(
    derived: tuple[DerivedBarrier, ...],
    system: AugmentedSystem,
    tau_h_max: cs.SX,
    dt: cs.SX,
    *,
    sampled: bool,
    masses_rel: float,
    order: int = 3,
) -> tuple[cs.SX, cs.SX]:
    """(nu_sd, nu_unc), each (m,): the margins of the module docstring for every row. With ``sampled``
    (``safety.sampled_data_margin``) every hard row gets its exact-hold margin of
    :mod:`cogsym.symbolic.hold_rows`: a speed barrier c - qd' W qd the end-of-hold row (to Taylor
    ``order`` 2 or 3, ``safety.hold_taylor_order``; its mass error inside it, its nu_unc 0), a position
    row the margin of psi'' at the sample."""
    qd = system.qd
    hard = [d for d in derived if d.barrier.hard]
    forms = {d.name: speed_form(d, system) for d in hard} if sampled else {}
    dyn = HoldDynamics.of(system, order) if sampled and hard else None
    Minv = dyn.Minv if dyn is not None else spd_inverse(system.robot.mass_matrix(system.q))
    box = _MassBox.of(system, Minv, tau_h_max, masses_rel, dyn) if masses_rel > 0.0 else None
    nu_sd, nu_unc = [], []
    for d in derived:
        if not d.barrier.hard:
            nu_sd.append(cs.SX(0.0))
            nu_unc.append(cs.SX(0.0))
            continue
        if sampled and forms[d.name] is not None:
            nu_sd.append(speed_hold_margin(d, forms[d.name], system, dyn, tau_h_max, dt, system.u, box))
            nu_unc.append(cs.SX(0.0))
            continue
        if masses_rel > 0.0 and any(cs.depends_on(p, qd) for p in d.psi[:-1]):
            raise ModelError(
                f"barrier {d.name!r}: psi_0 .. psi_{d.relative_degree - 2} depend on the joint speeds, so the mass "
                "error enters before the last derivative; the uncertainty margin (uncertainty.masses_rel > 0) "
                "does not cover this barrier"
            )
        unc = box.row_margin(cs.jacobian(d.psi[-1], qd), system.alpha, tau_h_max) if box is not None else cs.SX(0.0)
        nu_unc.append(unc)
        if not sampled:
            nu_sd.append(cs.SX(0.0))
            continue
        if not is_position_form(d, system):
            raise ModelError(
                f"hard barrier {d.name!r}: its last chain element is neither a speed bound c - qd' W qd nor affine in "
                "the joint speeds (a function of the joint angles and speeds only), so it has no exact-hold row "
                "(cogsym.symbolic.hold_rows); make it soft, or set safety.sampled_data_margin = false for the "
                "paper's rows alone"
            )
        nu_sd.append(position_hold_margin(d, system, dyn, tau_h_max, dt, box))
    return cs.vertcat(*nu_sd), cs.vertcat(*nu_unc)
