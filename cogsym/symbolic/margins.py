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

Sampled data (``safety.sampled_data_margin``). Along the hold, u fixed, r changes. With
rtilde = r + ||Ld psi|| tau_h_max (the row without its robust term, smooth), L = Ld psi,
F = f + g u + D tau_h and the Lie derivative along F written as a dot, Taylor's theorem gives
r(t_k + t) >= r(t_k) + t a + t^2 / 2 b with, at x_k and over every human torque in the ball,

    a = rtilde' (f + g u) - ||rtilde' D|| tau_h_max - tau_h_max (||L' (f + g u)|| + ||L' D||_F tau_h_max)
        - K ( ||drtilde/dqd||_{M^-1} + tau_h_max sum_k ||dL_k/dqd||_{M^-1} )

(|d/dt ||L||| <= ||dL/dt|| handles the norm; the K term is the true arm's extra rate) and b
the same kind of lower bound of the second derivative (rtilde'' and L'' along f + g u, each
term in tau_h bounded by norms; see ``_rate_bounds``). The smallest value over [0, dt] is
then at least dt min(0, a) + dt^2 / 2 min(0, b), so

    nu_sd = dt max(0, -a) + REMAINDER_FACTOR dt^2 / 2 max(0, -b),   REMAINDER_FACTOR = 3.

This keeps the row itself >= 0 at every instant of the hold (``safety.sampled_data_form =
"pointwise"``). Safety needs less: with the last class-K linear, class_k(psi) = kappa psi, the row
r(s) bounds psi' + kappa psi from below, so d/ds (exp(kappa s) psi) >= exp(kappa s) r(s) and psi(t) >=
exp(-kappa t) psi(t_k) >= 0 on the hold as soon as the weighted integral int_0^t exp(kappa s) r(s) ds
is >= 0 for every t in [0, dt] (and the next sample starts from psi >= 0). With r(s) >= c + s a +
REMAINDER_FACTOR s^2 b / 2, c = r(t_k) - nu_unc, and int_0^t exp(kappa s) ds >= t, that holds when

    c >= nu_sd = exp(kappa dt) [ dt / 2 max(0, -a) + REMAINDER_FACTOR dt^2 / 6 max(0, -b) ]

(``"integral"``; a row whose last class-K is not linear keeps the pointwise form, which is the
default for every row). It is
about half the pointwise margin: a hard braking torque makes the row fall fast within the hold (for
h_v the row holds -2 ||qdd||^2 dt) while psi itself barely moves, and the pointwise form charged
that fall in full. Same assumptions (a, b at x_k, the factor 3, nu_unc constant over the hold).

The argument takes a, b at x_k for the whole hold; the third-order remainder (the change of
b over dt) is covered by taking the second-order term three times, which assumes it is at
most twice that term (|d3r/dt3| dt / 3 <= 2 |b|): an assumption, checked, not proved. The
second-order effect of the mass error and the change of nu_unc over the hold are not
bounded either. The tests check the margin against dense sub-step
simulation at random states and inputs (tests/test_worst_case.py).

Both margins depend on u (through the state's rate and the torque); the
controllers solve first without them, evaluate them at the solution and re-solve while
the input does not satisfy its own margins (:mod:`cogsym.control.cbf_qp`, the C step).
Soft rows get none.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as cs

from cogsym.declare.system import AugmentedSystem
from cogsym.errors import ModelError
from cogsym.symbolic.hocbf import DerivedBarrier

#: the second-order term of the sampled-data margin is taken this many times, to cover the
#: third-order remainder that a, b at x_k leave out (assumed at most twice the second-order
#: term: |d3r/dt3| dt / 3 <= 2 |b|). The dense sub-step check (tests/test_worst_case.py: 200
#: random states, |qd| <= v_max, |tau_r| <= 60 N m, 11 held human torques each) found, at 1,
#: 226 of 4400 row-holds beyond the margin (by up to 4%), at 2, 9 (by up to 0.6%), at 3 none
REMAINDER_FACTOR = 3.0
#: the smallest square a norm of the margins takes the root of: far below any square that matters
#: (1e-300, root 1e-150), so that the margins' values are unchanged and their Jacobian finite
NORM_FLOOR = 1e-300
#: QP solves per step at most, the margins re-evaluated at each solution (both controllers)
MARGIN_SOLVES = 8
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


def _root(square: cs.SX) -> cs.SX:
    """sqrt(max(square, NORM_FLOOR)): the value sqrt(square) above the floor (so still a bound),
    and a finite derivative where square = 0 (sqrt's is infinite there, and times a zero
    derivative of the square, NaN: the margin Jacobian at rest or at a zero torque)."""
    return cs.sqrt(cs.fmax(square, NORM_FLOOR))


def _norm(v: cs.SX) -> cs.SX:
    """The 2-norm of a vector, the Frobenius norm of a matrix, by :func:`_root`."""
    return _root(cs.sumsqr(v))


def _mnorm(y: cs.SX, Minv: cs.SX) -> cs.SX:
    """||y||_{M^-1} = sqrt(y M^-1 y') of a row vector y, by :func:`_root`."""
    return _root(y @ Minv @ y.T)


@dataclass(frozen=True)
class _MassBox:
    """What every row's mass bound shares (module docstring): per link (Q_i, w_i^u), with Q_i =
    M_i M^-1 and w_i^u = c_i + Q_i (1 - alpha) tau_r, c_i = n_i - M_i M^-1 n, and the spread
    S = W + alpha tau_h_max sqrt(tr M^-1), convex in u."""

    r: float
    Minv: cs.SX
    links: tuple
    spread: cs.SX
    root_tr: cs.SX

    @staticmethod
    def of(system: AugmentedSystem, Minv: cs.SX, tau_h_max: cs.SX, r: float) -> "_MassBox":
        pairs = system.robot.link_dynamics(system.q, system.qd)
        n_all = sum((ni for _, ni in pairs), cs.SX.zeros(system.n))
        tau_r = (1 - system.alpha) * system.tau_r
        c = [ni - Mi @ Minv @ n_all for Mi, ni in pairs]
        Q = [Mi @ Minv for Mi, _ in pairs]
        links = tuple((Qi, ci + Qi @ tau_r) for Qi, ci in zip(Q, c))
        W = sum(_mnorm(ci.T, Minv) for ci in c) + _mnorm(tau_r.T, Minv)
        root_tr = cs.sqrt(cs.fmax(cs.trace(Minv), 0.0))
        return _MassBox(r, Minv, links, W + system.alpha * tau_h_max * root_tr, root_tr)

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
        first = sum(cs.fabs(y @ wi) for wi in w) + alpha * tau_h_max * sum(_norm(zi) for zi in z)
        second = (sum(cs.fabs(zi @ wk) for zi in z for wk in w)
                  + alpha * tau_h_max * jn * self.root_tr)
        return r * first + r * r * second + r ** 3 / (1.0 - r) * jn * self.spread


def _rate_bounds(r_smooth: cs.SX, L: cs.SX, system: AugmentedSystem, drift: cs.SX, tau_h_max: cs.SX):
    """(a, b): lower bounds at x of the first and second time derivative of r = rtilde - tau_h_max ||L||
    along the hold, over every human torque in the ball (each term in tau_h bounded by norms, so
    also for a torque that changes inside the hold), module docstring."""
    x, D = system.x, system.D

    def rate(e, v):
        return cs.jtimes(e, x, v)

    r1, rD = rate(r_smooth, drift), rate(r_smooth, D)  # rtilde's rate: r1 + rD tau
    L1, LD = rate(L, drift), rate(L, D)  # L's rate: L1 + LD tau (n,), (n, n)
    a = r1 - _norm(rD) * tau_h_max - tau_h_max * (_norm(L1) + _norm(LD) * tau_h_max)
    # second derivatives with tau held: d/dt (r1 + rD tau) = rate(r1, F) + rate(rD tau, F), F = drift + D tau
    r2 = rate(r1, drift)
    r2_tau = _norm(rate(r1, D)) + _norm(rate(rD.T, drift))
    r2_tau2 = _norm(rate(rD.T, D))
    L2 = _norm(rate(L1, drift))
    L2_tau = _norm(rate(L1, D)) + sum(_norm(rate(LD[:, j], drift)) for j in range(system.n))
    L2_tau2 = sum(_norm(rate(LD[:, j], D)) for j in range(system.n))
    b = (r2 - r2_tau * tau_h_max - r2_tau2 * tau_h_max**2
         - tau_h_max * (L2 + L2_tau * tau_h_max + L2_tau2 * tau_h_max**2))
    return a, b


def hold_margins(
    derived: tuple[DerivedBarrier, ...],
    system: AugmentedSystem,
    tau_h_max: cs.SX,
    dt: cs.SX,
    *,
    sampled: bool,
    masses_rel: float,
    form: str = "pointwise",
) -> tuple[cs.SX, cs.SX]:
    """(nu_sd, nu_unc), each (m,): the margins of the module docstring for every row; ``form``
    (``safety.sampled_data_form``) "integral" or "pointwise" (module docstring)."""
    u, qd = system.u, system.qd
    Minv = cs.inv(system.robot.mass_matrix(system.q))
    box = _MassBox.of(system, Minv, tau_h_max, masses_rel) if masses_rel > 0.0 else None
    drift = system.f + system.g @ u
    nu_sd, nu_unc = [], []
    for d in derived:
        if not d.barrier.hard or (not sampled and masses_rel == 0.0):
            nu_sd.append(cs.SX(0.0))
            nu_unc.append(cs.SX(0.0))
            continue
        psi = d.psi[-1]
        if masses_rel > 0.0 and any(cs.depends_on(p, qd) for p in d.psi[:-1]):
            raise ModelError(
                f"barrier {d.name!r}: psi_0 .. psi_{d.relative_degree - 2} depend on the joint speeds, so the mass "
                "error enters before the last derivative; the uncertainty margin (uncertainty.masses_rel > 0) "
                "does not cover this barrier"
            )
        L = d.Ld_psi  # (1, n)
        jq = cs.jacobian(psi, qd)
        nu_unc.append(box.row_margin(jq, system.alpha, tau_h_max) if box is not None else cs.SX(0.0))
        if not sampled:
            nu_sd.append(cs.SX(0.0))
            continue
        r_smooth = d.b + d.delta - d.a @ u
        a, b = _rate_bounds(r_smooth, L.T, system, drift, tau_h_max)
        if box is not None:
            dL = cs.jacobian(L.T, qd)  # (n, n): row k is dL_k / dqd
            a -= box.K * (_mnorm(cs.jacobian(r_smooth, qd), Minv)
                          + tau_h_max * sum(_mnorm(dL[k, :], Minv) for k in range(system.n)))
        kappa = _linear_gain(d.barrier.class_k_at(d.relative_degree - 1)) if form == "integral" else None
        if kappa is None:  # the row itself must hold at every instant of the hold
            nu_sd.append(dt * cs.fmax(0.0, -a) + REMAINDER_FACTOR * 0.5 * dt * dt * cs.fmax(0.0, -b))
        else:  # only its exp(kappa t)-weighted integral over [0, t] must stay >= 0 (module docstring)
            nu_sd.append(cs.exp(kappa * dt) * (0.5 * dt * cs.fmax(0.0, -a)
                                               + REMAINDER_FACTOR * dt * dt / 6.0 * cs.fmax(0.0, -b)))
    return cs.vertcat(*nu_sd), cs.vertcat(*nu_unc)
