"""The exact-hold rows (cogsym.symbolic.hold_rows) against dense integration of the hold.

Layer 1: the speed form is read off the barrier. Layer 2: the speed row is convex in u, and it
refuses an input that the row without its dt^2 content accepts and that breaks the barrier inside
the hold. Layer 3: for the planar arms (the real arms and a URDF arm: tests/test_hold_rows_arms.py),
holds integrated densely (RK4, 40 sub-steps) from states of the operating set, on the model and the mass
box's corners, under the human feedback that lowers each hard row fastest at every sub-step (and two held
programs), never take a hard barrier below zero when the step met its rows
(cogsym.certify.envelope.hold_certificate); without the hold rows they do.
"""

from __future__ import annotations

import dataclasses

import casadi as cs
import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.certify.envelope import CERT_TOL, _States, _Stepper, hold_certificate, sample_operating_set
from cogsym.declare.barriers import ClassK, joint_speed_barrier, obstacle_barrier, velocity_barrier
from cogsym.declare.registry import MODELS, model_spec
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.symbolic.hocbf import derive
from cogsym.symbolic.hold_rows import (HoldDynamics, is_position_form, is_sphere_form, second_time_derivative, speed_form,
                                      speed_hold_margin, sphere_terms)
from cogsym.symbolic.model import build_model


# layer 1 ----------------------------------------------------------------------------------------
def test_the_speed_form_is_read_off_the_ball_and_the_weighted_joints(paper_model):
    system = paper_model.system
    k = ClassK.linear(5.0)
    ball = speed_form(derive(velocity_barrier(4.0, k, slack_weight=1.0), system, cs.SX.sym("t")), system)
    assert ball.c == pytest.approx(16.0) and np.allclose(ball.S, np.eye(2))
    joints = speed_form(derive(joint_speed_barrier([2.0, 4.0], k, slack_weight=1.0), system, cs.SX.sym("t")), system)
    assert joints.c == pytest.approx(1.0) and np.allclose(joints.S, np.diag([0.5, 0.25]))
    obstacle = derive(obstacle_barrier("o", (1.2, 0.3), 0.3, (k, k), slack_weight=1.0), system, cs.SX.sym("t"))
    assert speed_form(obstacle, system) is None


@pytest.mark.parametrize("name", ["paper_2link", "planar_3link", "ur5", "panda"])
def test_the_jerk_from_the_bias_is_the_jerk_from_the_mass_matrix(name, rng):
    """HoldDynamics takes Mdot = (D + D') / 2 from D = dn/dqd, and M^-1 Mdot M^-1 = (P + P') / 2 from
    P = M^-1 D M^-1; here the jerk -M^-1 (Mdot a + dn/dq qd + D a) with Mdot = dM/dq[qd] differentiated from M
    itself and a = M^-1 ((1 - alpha) tau_r - n) solved directly, and the two products by numpy's solves of M,
    at random states and torques."""
    system = build_model(model_spec(name)).system
    dyn = HoldDynamics.of(system, 2)
    q, qd, M = system.q, system.qd, system.robot.mass_matrix(system.q)
    nb = system.robot.bias(q, qd)
    a = cs.solve(M, (1 - system.alpha) * system.tau_r - nb)
    direct = -cs.solve(M, cs.jtimes(M, q, qd) @ a + cs.jtimes(nb, q, qd) + cs.jacobian(nb, qd) @ a)
    f = cs.Function("j", [system.x, system.u, system.alpha],
                    [dyn.jerk, direct, dyn.Mdot, cs.jtimes(M, q, qd), dyn.a, a, M, cs.jacobian(nb, qd),
                     dyn.Minv_Mdot_Minv, dyn.Minv_dn_dqd_Minv])
    n = system.n
    for _ in range(20):
        x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), 0.5, 0.5]
        (jerk, jerk_direct, Mdot, Mdot_direct, acc, acc_direct, Mv, D, MiMdotMi,
         MiDMi) = (np.array(v, float) for v in f(x, rng.normal(0, 20, n + 1), 0.4))
        # the same quantity by two exact routes: round-off of the largest term
        for got, want in ((Mdot, Mdot_direct), (acc, acc_direct)):
            assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
        assert np.allclose(jerk, jerk_direct, rtol=1e-8, atol=1e-8 * np.abs(jerk_direct).max())
        for got, middle in ((MiMdotMi, Mdot_direct), (MiDMi, D)):
            want = np.linalg.solve(Mv, np.linalg.solve(Mv, middle).T).T  # M^-1 middle M^-1, M symmetric
            assert np.allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())


@pytest.mark.parametrize("name, corners", [("paper_2link", True), ("ur5", True), ("panda", False)])
def test_the_mass_boxs_share_of_the_jerk_bounds_the_true_arms_jerk(name, corners, rng):
    """_JerkShare's bounds against the true arm's jerk by its definition: with a_t(q, qd, w) = M_s^-1
    ((1 - alpha) tau_r + alpha w - n_s) of the arm whose links are scaled by s (Robot.scaled_dynamics, the
    plant's own route), the first-order change of a_t(w1) along the motion whose speed moves at a_t(w2),
    CasADi's directional derivative; against it the model's jerk j_m(u) plus its human terms
    -M^-1 (Mdot M^-1 w1 + D M^-1 w2) alpha. ||L (true - model)|| <= size(L) (free + alpha tau_h_max gain) for
    random left matrices L, and ||P (M_s^-1 - M^-1) alpha w|| <= size(P) inverse alpha ||w||, at the box's
    corners (every one for the 2- and 6-joint arms; 24 drawn for the Panda) and arms drawn inside it, at
    random states, torques, authorities and human torques on the ball's sphere. The estimate the bound
    replaced, 2 r / (1 - r) ||L j_m||, is exceeded by the human-free jerk's error somewhere among them, on
    each arm: the reason for the bound."""
    from cogsym.symbolic.margins import _MassBox

    r, tau_h = 0.3, 1.0
    system = build_model(model_spec(name)).system
    n, q, qd, alpha = system.n, system.q, system.qd, system.alpha
    dyn = HoldDynamics.of(system, 2)
    share = _MassBox.of(system, dyn.Minv, cs.DM(tau_h), r, dyn).jerk
    L, P = cs.SX.sym("L", 3, n), cs.SX.sym("P", 1, n)
    s, w1, w2 = cs.SX.sym("s", n), cs.SX.sym("w1", n), cs.SX.sym("w2", n)
    M_s, n_s = system.robot.scaled_dynamics(q, qd, s)
    acc = lambda w: cs.solve(M_s, (1 - alpha) * system.tau_r[:n] + alpha * w - n_s)  # noqa: E731
    true = cs.jtimes(acc(w1), cs.vertcat(q, qd), cs.vertcat(qd, acc(w2)))
    model = dyn.jerk - (dyn.Minv_Mdot_Minv @ w1 + dyn.Minv_dn_dqd_Minv @ w2) * alpha
    free = cs.jtimes(acc(cs.DM.zeros(n)), cs.vertcat(q, qd), cs.vertcat(qd, acc(cs.DM.zeros(n))))
    f = cs.Function("jerk_share", [system.x, system.u, alpha, s, w1, w2, L, P],
                    [cs.norm_2(L @ (true - model)), share.size(L) * (share.free + alpha * tau_h * share.gain),
                     cs.norm_2(P @ (cs.solve(M_s, w1) - dyn.Minv @ w1)) * alpha,
                     share.size(P) * share.inverse * alpha * tau_h,
                     cs.norm_2(L @ (free - dyn.jerk)) - 2.0 * r / (1.0 - r) * cs.norm_2(L @ dyn.jerk)])
    if corners:
        plants = [np.array(c) for c in np.ndindex(*(2,) * n)]
    else:
        plants = [rng.integers(0, 2, n) for _ in range(24)]
    plants = [1.0 + r * (2.0 * c - 1.0) for c in plants] + [rng.uniform(1 - r, 1 + r, n) for _ in range(8)]
    worst, estimate_exceeded = [0.0, 0.0], 0
    for _ in range(12):
        x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), 0.5, 0.5]
        u, a = rng.normal(0.0, 20.0, system.nu), rng.uniform(0.05, 0.95)
        Lv, Pv = rng.normal(size=(3, n)), rng.normal(size=(1, n))
        for sv in plants:
            h1, h2 = rng.normal(size=n), rng.normal(size=n)
            h1, h2 = tau_h * h1 / np.linalg.norm(h1), tau_h * h2 / np.linalg.norm(h2)
            got, bound, got_inv, bound_inv, over = (float(v) for v in f(x, u, a, sv, h1, h2, Lv, Pv))
            estimate_exceeded += over > 0.0
            assert got <= bound, (sv, got, bound)
            assert got_inv <= bound_inv, (sv, got_inv, bound_inv)
            worst = [max(worst[0], got / bound), max(worst[1], got_inv / bound_inv)]
    print(f"{name}: largest share of the jerk bound used {worst[0]:.3f}, of the inverse bound {worst[1]:.3f}; "
          f"the old estimate exceeded at {estimate_exceeded} of {12 * len(plants)}")
    assert worst[0] > 0.0 and worst[1] > 0.0 and estimate_exceeded > 0


@pytest.mark.parametrize("name", ["paper_2link", "ur5"])
def test_the_second_time_derivative_of_psi_matches_central_differences(name, rng):
    """second_time_derivative (two derivatives in t) against (psi(h) - 2 psi(0) + psi(-h)) / h^2 along the
    same cubic motion, for every position row's psi."""
    model = build_model(model_spec(name))
    system, n = model.system, model.system.n
    q, qd = system.q, system.qd
    acc, jrk, t = cs.SX.sym("acc", n), cs.SX.sym("jrk", n), cs.SX.sym("t")
    rows = [d.psi[-1] for d in model.derived if d.barrier.hard and is_position_form(d, system)]
    psi = cs.vertcat(*rows)
    exact = cs.Function("d2", [system.x, acc, jrk], [second_time_derivative(psi, q, qd, acc, jrk)])
    along = cs.Function("psi_t", [system.x, acc, jrk, t], [cs.substitute(
        psi, cs.vertcat(q, qd), cs.vertcat(q + t * qd + t * t / 2 * acc + t ** 3 / 6 * jrk, qd + t * acc + t * t / 2 * jrk))])
    h = 1e-4
    for _ in range(10):
        x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), 0.5, 0.5]
        a, j = rng.normal(0, 5, n), rng.normal(0, 50, n)
        fd = (np.array(along(x, a, j, h)) - 2 * np.array(along(x, a, j, 0.0)) + np.array(along(x, a, j, -h))) / h ** 2
        # central differences: truncation O(h^2) times psi's fourth derivative, round-off eps |psi| / h^2
        assert np.allclose(np.array(exact(x, a, j)), fd, rtol=1e-4, atol=1e-4 * (1.0 + np.abs(fd).max()))
    assert len(rows) > 0


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_the_sphere_rows_terms_from_the_points_motion_are_the_derivatives_of_psi(name, rng):
    """sphere_terms (the point's motion by the URDF recursion, the chain in h's derivatives) against the
    derivatives of psi in (q, qd) that the other position rows take: c_j, its rate, dF/dqd and psi''."""
    model = build_model(model_spec(name))
    system, n = model.system, model.system.n
    q, qd = system.q, system.qd
    acc, jrk = cs.SX.sym("acc", n), cs.SX.sym("jrk", n)
    spheres = [d for d in model.derived if is_sphere_form(d)]
    assert spheres
    for d in spheres:
        psi = d.psi[-1]
        c_j = cs.jacobian(psi, qd)
        ref = [c_j, cs.jtimes(c_j, q, qd), cs.jacobian(cs.jtimes(psi, q, qd), qd),
               second_time_derivative(psi, q, qd, acc, jrk)]
        f = cs.Function("f", [system.x, acc, jrk], [*sphere_terms(d, system, acc, jrk), *ref])
        for _ in range(5):
            x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), 0.5, 0.5]
            out = [np.array(v, float) for v in f(x, rng.normal(0, 5, n), rng.normal(0, 50, n))]
            for ours, theirs in zip(out[:4], out[4:]):
                # the same quantities by two exact routes: round-off of the largest term
                assert np.allclose(ours, theirs, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(theirs).max())), d.name


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_a_sphere_rows_chain_from_the_points_motion_is_the_general_chains(name, rng):
    """derive's sphere row (the point's motion) against the general chain of Lie derivatives of the same
    barrier (its centre withheld, so that derive differentiates h itself): every field of the row."""
    model = build_model(model_spec(name))
    system, n = model.system, model.system.n
    tau = cs.SX.sym("tau_h_max")
    fields = ("h", "a", "b", "delta", "Ld_psi", "LgLf_h", "LdLf_h")
    for b in (b for b in model.spec.barriers if b.sphere is not None):
        ours, general = derive(b, system, tau), derive(dataclasses.replace(b, center_m=None), system, tau)
        row = lambda d: [getattr(d, k) for k in fields] + [cs.vertcat(*d.psi, *d.Lf_h)]  # noqa: E731
        f = cs.Function("f", [system.x, system.alpha, tau], row(ours) + row(general))
        for _ in range(5):
            x = np.r_[rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), 0.5, 0.5]
            out = [np.array(v, float) for v in f(x, rng.uniform(0.15, 0.85), 1.0)]
            for mine, theirs in zip(out[: len(out) // 2], out[len(out) // 2:]):
                # the same quantities by two exact routes: round-off of the largest term
                assert np.allclose(mine, theirs, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(theirs).max())), b.name


def test_a_bias_with_damping_is_refused_by_the_hold_rows():
    """A viscous term in the bias breaks Mdot = (D + D') / 2; the derivation says so instead of a wrong jerk."""
    from cogsym.declare.robots import PlanarArm
    from cogsym.declare.params import Params
    from cogsym.declare.system import augmented_system
    from cogsym.errors import ModelError

    class Damped(PlanarArm):
        def bias(self, q, qd):
            return super().bias(q, qd) + 0.5 * qd

    system = augmented_system(Damped("damped", (1.0, 1.0), (1.0, 1.0)), Params().cognitive)
    with pytest.raises(ModelError, match="no friction or damping"):
        HoldDynamics.of(system, 2)


# layer 2 ----------------------------------------------------------------------------------------
def _speed_margin(model, second_order: bool) -> cs.Function:
    system = model.system
    tau, dt = cs.SX.sym("tau_h_max"), cs.SX.sym("dt")
    d = derive(next(d for d in model.derived if d.barrier.kind == "velocity").barrier, system, tau)
    nu = speed_hold_margin(d, speed_form(d, system), system, HoldDynamics.of(system, 3), tau, dt, system.u,
                           second_order=second_order)
    return cs.Function("nu_v", [system.x, system.u, system.alpha, tau, dt], [nu, d.b - d.a @ system.u])


def test_the_speed_row_is_convex_in_u(paper_model, rng):
    nu = _speed_margin(paper_model, True)
    worst = 0.0
    for _ in range(300):
        q, d = rng.uniform(-np.pi, np.pi, 2), rng.normal(size=2)
        x = np.r_[q, 4.0 * rng.uniform(0.5, 1.0) * d / np.linalg.norm(d), 0.8, 0.5]
        u1, u2 = rng.normal(0, 60, 3), rng.normal(0, 60, 3)
        th = rng.uniform()
        args = (rng.uniform(0.15, 0.85), 1.0, 0.01)
        mid = float(nu(x, th * u1 + (1 - th) * u2, *args)[0])
        ends = th * float(nu(x, u1, *args)[0]) + (1 - th) * float(nu(x, u2, *args)[0])
        worst = max(worst, (mid - ends) / (1.0 + abs(ends)))
    assert worst <= 1e-9


def test_the_row_without_its_dt2_term_accepts_an_input_that_leaves_the_speed_bound(paper_model):
    """On the speed bound, a large acceleration across qd with a small one against it keeps the
    first-order part of ||qd + dt a||^2 from growing while the whole grows by dt^2 ||a||^2: the row
    without its dt^2 content accepts such an input, the hold takes h_v below zero, the row refuses it."""
    model = paper_model
    F = model.functions
    full, first = _speed_margin(model, True), _speed_margin(model, False)
    alpha, dt = 0.5, 0.01
    x = np.r_[0.3, 1.1, 4.0 / np.sqrt(2), -4.0 / np.sqrt(2), 0.8, 0.5]  # ||qd|| = v_max: h_v = 0
    kin = F["kinematics"](x)
    M, bias = np.array(kin[3]), np.array(kin[4]).ravel()
    across, along = np.array([1.0, 1.0]) / np.sqrt(2), x[2:4] / 4.0

    def u_of(size, brake):  # the input whose model acceleration is size across - brake along
        return np.r_[(M @ (size * across - brake * along) + bias) / (1 - alpha), 0.0]

    def accepted(f, u):
        nu, room = (float(v) for v in f(x, u, alpha, 0.0, dt))
        return room >= nu

    def hold_min(u):
        xs, h, low = x.copy(), dt / 40, np.inf
        f = lambda z: np.array(F["plant_xdot"](z, u, np.zeros(2), alpha, 0.3, 0.0, np.ones(2))).ravel()  # noqa: E731
        for _ in range(40):
            k1 = f(xs); k2 = f(xs + h / 2 * k1); k3 = f(xs + h / 2 * k2); k4 = f(xs + h * k3)  # noqa: E702
            xs = xs + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            low = min(low, 16.0 - np.sum(xs[2:4] ** 2))
        return low

    found = []
    for size in (100.0, 200.0, 400.0, 800.0):
        lo, hi = 0.0, 4.0 * size  # the least brake the first-order row accepts, by bisection
        if not accepted(first, u_of(size, hi)):
            continue
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if accepted(first, u_of(size, mid)) else (mid, hi)
        u = u_of(size, hi)
        found.append((size, hold_min(u), accepted(full, u)))
    print(found)
    bad = [(size, low) for size, low, refused_not in found if low < -1e-3]
    assert bad, f"no input accepted without the dt^2 term broke the barrier: {found}"
    assert all(not ok for _, low, ok in found if low < 0.0)  # the row refuses every such input


# layer 3 ----------------------------------------------------------------------------------------
#: (model, states, masses_rel of the box checked, tau_h_max): the planar arms at +-30 % masses, the
#: real arms (tests/test_hold_rows_arms.py) with their exact model
DENSE = {
    "paper_2link": (300, 0.3, 1.0),
    "planar_3link": (100, 0.3, 1.0),
}


def dense(spec, params, states_n, tau, build_dir):
    """(whether the step met its rows, per state; the hold certificate) at states of the operating set."""
    loaded = load(spec, build_dir=build_dir)
    rng = np.random.default_rng(7)
    states = sample_operating_set(loaded.with_settings(params), states_n, rng)
    met = _Stepper(loaded.with_settings(params)).feasible(states, np.full(len(states), tau))
    cert = hold_certificate(loaded.with_settings(params), states, tau, substeps=40)
    return met, cert


def check_dense(name, states_n, r, tau, build_dir):
    spec = MODELS[name]()
    params = spec.params.override(uncertainty={"masses_rel": r})
    spec = dataclasses.replace(spec, params=params)
    met, cert = dense(spec, params, states_n, tau, build_dir)
    print(f"{name}: the step met its rows at {met.mean():.3f} of {met.size} states; {cert.checks} holds, "
          f"psi_min {cert.psi_min:.3g}, worst {cert.worst}")
    assert cert.checks >= 0.9 * met.sum() * 3  # every met state was integrated, three programs a row
    assert cert.psi_min >= -CERT_TOL


@pytest.mark.parametrize("name", sorted(DENSE))
def test_dense_holds_never_take_a_hard_barrier_below_zero(name, build_dir):
    check_dense(name, *DENSE[name], build_dir)


def test_the_paper_rows_alone_break_a_hard_barrier_inside_the_hold(build_dir):
    """The same dense check without the hold rows (safety.sampled_data_margin = false) on the paper's arm
    with its exact model: the check bites (a hold takes a hard barrier below zero), so its passes are the
    rows' doing."""
    spec = model_spec("paper_2link")
    params = spec.params.override(safety={"sampled_data_margin": False})
    spec = dataclasses.replace(spec, params=params)
    _, cert = dense(spec, params, 200, 1.0, build_dir)
    assert cert.psi_min < -1e-3, cert.psi_min


#: the active samples checked, spread evenly over the runs' (about 4,000)
ACTIVE_STATES = 600


def _active_states(loaded, params, human: str, tau: float) -> _States:
    """The step inputs of a closed loop's samples where a hard row is active (its residual >= 0): the
    states where the obstacle is met and the arm slides along it, which the operating set's sampling
    rarely draws (psi_0 and psi_1 of one barrier both near zero)."""
    parts = []
    for scenario in ("disturbance", "fault"):
        tr = simulate(loaded, params, RunSpec(scenario, "proposed", tau, 0, human=human))
        hard = tr.hard
        ks = np.flatnonzero(np.any(tr["residual"][:, hard] >= -1e-9, axis=1))
        inputs = [tr.step_inputs(int(k)) for k in ks]
        parts.append(_States(np.array([i.x for i in inputs]), np.array([i.alpha for i in inputs]),
                             np.array([i.q_d for i in inputs]), np.array([i.qd_d for i in inputs]),
                             np.array([i.qdd_d for i in inputs]), np.array([i.c_task for i in inputs]),
                             np.array([i.disturbed for i in inputs], bool)))
    return _States.concat(parts)


def test_dense_holds_from_where_a_worst_case_loop_meets_its_rows(build_dir):
    """The paper's arm, its exact model, the worst-case human at 1 N m: from every sample of both
    scenarios at which a hard row is active, the held step keeps every hard row's chain >= 0 over the
    hold (dense RK4, the human that lowers each row fastest at every sub-step); the states the position
    rows' hold margin is for."""
    spec = model_spec("paper_2link")
    loaded = load(spec, build_dir=build_dir)
    states = _active_states(loaded, spec.params, "worst-case", 1.0)
    assert len(states) > 1000, f"only {len(states)} samples with an active hard row"
    states = states.take(np.arange(0, len(states), len(states) // ACTIVE_STATES))
    cert = hold_certificate(loaded.with_settings(spec.params), states, 1.0, substeps=40)
    print(f"{len(states)} active samples, {cert.checks} holds, psi_min {cert.psi_min:.3g}, worst {cert.worst}")
    assert cert.checks >= len(states) and cert.psi_min >= -CERT_TOL, cert
