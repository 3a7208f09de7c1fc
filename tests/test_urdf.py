"""Arms from a URDF (Panda, UR5) held against Pinocchio and against finite differences.

(a) M, bias, G, p, J, Jdot qd of ``kinematics`` and every control sphere's centre against
    Pinocchio (an independent rigid-body library reading the same prepared URDF);
(a') cogsym's RNEA ID(q, qd, a) and its Jacobian in (q, qd) against Pinocchio's rnea and
    computeRNEADerivatives;
(b) the Christoffel C (not unique, so not compared with Pinocchio's): C qd = bias - G and
    Mdot - 2C skew-symmetric;
(c) the HOCBF chain and row of the barriers obs0_ee, q1 and v against central differences;
(d) ``UrdfArm.link_dynamics`` sums to M and bias, each M_i positive semidefinite;
(e) bad declarations raise ModelError naming the bad thing.
States: q uniform within the URDF's joint limits (cut to [-pi, pi]), qd uniform in [-QD_MAX, QD_MAX].
"""

from __future__ import annotations

import itertools
import re
from types import SimpleNamespace

import casadi as cs
import numpy as np
import pytest
from conftest import N_STATES, pick, random_inputs, require_distribution

pin = pytest.importorskip("pinocchio", reason="pin is not installed (pip install 'cogsym[test]')")
pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")
require_distribution("example-robot-data", "robots")

from cogsym.declare.params import Params  # noqa: E402
from cogsym.declare.registry import ARMS, model_spec  # noqa: E402
from cogsym.declare.urdf import UrdfArm, example_robot_urdf  # noqa: E402
from cogsym.errors import ModelError  # noqa: E402
from cogsym.symbolic.model import build_model  # noqa: E402


#: M, bias, G: adam and Pinocchio run different recursions (CRBA/RNEA in other frames) in double
#: precision: measured <= 3e-14 N m, <= 3e-15 of max(1, |value|); 1e-12 leaves room for other
#: platforms and still fails on any modelling difference (gravity 9.80665 instead of 9.81: 3e-4)
PIN_RTOL = 1e-12
#: p, J, Jdot qd, the sphere centres and h: products of a few 4x4 transforms of O(1 m) values (<= 7e-15)
KIN_RTOL = 1e-12
#: the same quantity by two exact routes in double precision (Christoffel C qd vs RNEA bias - G,
#: sum of per-link models vs the arm's, `rows` vs `lie_<barrier>`): measured <= 3e-14 of the magnitude
ID_RTOL = 1e-11
#: central differences with step EPS: truncation ~EPS^2 |psi'''| |v|^3, round-off ~1e-16 |psi| / EPS;
#: with EPS = 1e-5 both stay below ~1e-6 of the magnitude (as in tests/test_symbolic.py; measured <= 8e-9)
FD_EPS = 1e-5
FD_RTOL = 1e-6
#: Mdot - 2C: Mdot by central differences of M along qd (|qd| <= 2 sqrt(n) ~ 5 rad/s), truncation
#: ~EPS^2 |qd|^3 |d3M| ~ 1e-8 |M|, round-off ~1e-16 |M| / EPS = 1e-11 |M|: 1e-6 of max(1, ||Mdot||)
#: (measured <= 2e-9; C 1e-6 too large already fails it)
SKEW_RTOL = 1e-6
#: M_i has rank < n, so its zero eigenvalues come out as round-off of ||M||: allow -1e-12 ||M||
PSD_RTOL = 1e-12
#: joint speeds sampled uniformly in [-QD_MAX, QD_MAX] rad/s
QD_MAX = 2.0
#: states of the link-dynamics check
N_LINK_STATES = 20
#: the spec of every arm: no sampled-data margin (the arms' default, and cheap to build)
PARAMS = {"safety": {"sampled_data_margin": False}}


def close(a, b, rtol, what, scale=None):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.max(np.abs(b)))) if scale is None else scale
    err = float(np.max(np.abs(a - b))) if a.size else 0.0
    assert err <= rtol * scale, f"{what}: max error {err:.3e} > {rtol:g} x {scale:.3g}"


def vec(v) -> np.ndarray:
    return np.array(v, float).ravel()


# ---------------------------------------------------------------- fixtures and references
@pytest.fixture(scope="module", params=("panda", "ur5"))
def arm(request):
    """The arm's model (built once per module) and its Pinocchio model of the same prepared URDF."""
    spec = model_spec(request.param, Params.from_dict(PARAMS))
    robot = spec.robot
    pm = pin.buildModelFromXML(robot.urdf_text)
    pm.gravity.linear = np.array([0.0, 0.0, -robot.g0])
    assert pm.nq == pm.nv == robot.n, "every controlled joint should be one revolute DOF in Pinocchio too"
    ids = [pm.getJointId(j) for j in robot.joints]
    assert all(i < pm.njoints for i in ids), f"Pinocchio lacks a joint of {robot.joints}"
    iq = np.array([pm.joints[i].idx_q for i in ids])  # cogsym's joint k is Pinocchio's coordinate iq[k]
    assert sorted(iq) == list(range(robot.n))
    lo = np.maximum(np.array(robot.limits.lower), -np.pi)
    hi = np.minimum(np.array(robot.limits.upper), np.pi)
    return SimpleNamespace(name=request.param, spec=spec, robot=robot, model=build_model(spec), pin=pm,
                           data=pm.createData(), iq=iq, lo=lo, hi=hi,
                           spheres=tuple(ARMS[request.param]["robot"]["spheres"]))


def random_state(rng, arm) -> np.ndarray:
    n = arm.robot.n
    return np.concatenate([rng.uniform(arm.lo, arm.hi), rng.uniform(-QD_MAX, QD_MAX, n), rng.uniform(0.0, 1.0, 2)])


def pin_reference(arm, q, qd) -> dict[str, np.ndarray]:
    """Pinocchio's p, J (LOCAL_WORLD_ALIGNED rows 0:3), Jdot qd, M, bias, G and sphere centres, in cogsym's joint order."""
    pm, data, iq, n = arm.pin, arm.data, arm.iq, arm.robot.n
    qp, vp, zero = np.zeros(n), np.zeros(n), np.zeros(n)
    qp[iq], vp[iq] = q, qd
    M = pin.crba(pm, data, qp)
    M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle only
    bias = pin.rnea(pm, data, qp, vp, zero)
    G = pin.computeGeneralizedGravity(pm, data, qp)
    pin.computeJointJacobians(pm, data, qp)
    pin.forwardKinematics(pm, data, qp, vp, zero)
    pin.updateFramePlacements(pm, data)
    ee = pm.getFrameId(arm.robot.ee_frame, pin.BODY)
    out = {
        "p": data.oMf[ee].translation.copy(),
        "J": pin.getFrameJacobian(pm, data, ee, pin.LOCAL_WORLD_ALIGNED)[:3][:, iq],
        "Jdot_qd": pin.getFrameClassicalAcceleration(pm, data, ee, pin.LOCAL_WORLD_ALIGNED).linear.copy(),
        "M": M[np.ix_(iq, iq)],
        "bias": bias[iq],
        "G": G[iq],
    }
    for sp in arm.spheres:
        oMf = data.oMf[pm.getFrameId(sp.frame, pin.BODY)]
        out[f"sphere {sp.name}"] = oMf.translation + oMf.rotation @ np.array(sp.offset)
    return out


# ---------------------------------------------------------------- (a) against Pinocchio
def test_dynamics_and_kinematics_match_pinocchio(arm, rng):
    robot, n = arm.robot, arm.robot.n
    kin = arm.model.function("kinematics")
    q_sym = cs.SX.sym("q", n)
    centres = cs.Function("centres", [q_sym], [cs.horzcat(*(robot.frame_position(sp.frame, q_sym, sp.offset)
                                                            for sp in arm.spheres))])
    tols = {"p": KIN_RTOL, "J": KIN_RTOL, "Jdot_qd": KIN_RTOL, "M": PIN_RTOL, "bias": PIN_RTOL, "G": PIN_RTOL}
    for _ in range(N_STATES):
        x = random_state(rng, arm)
        q, qd = x[:n], x[n : 2 * n]
        ref = pin_reference(arm, q, qd)
        out = kin(x=x)
        for key, tol in tols.items():
            close(np.array(out[key]).reshape(ref[key].shape), ref[key], tol, f"{arm.name}: {key}")
        for sp, c in zip(arm.spheres, np.array(centres(q)).T):
            close(c, ref[f"sphere {sp.name}"], KIN_RTOL, f"{arm.name}: sphere {sp.name}")


def test_inverse_dynamics_and_its_derivative_match_pinocchio(arm, rng):
    """(a') ``UrdfArm.inverse_dynamics`` (cogsym's RNEA, whose Jacobian the MPC's stage Jacobian
    uses) against Pinocchio's rnea, and CasADi's Jacobian of it in (q, qd) against Pinocchio's
    analytic RNEA derivatives, at N_STATES states with accelerations uniform in +-20 rad/s^2.
    Tolerance PIN_RTOL: the same double-precision comparison of two recursions as for M and bias."""
    robot, n, pm, data, iq = arm.robot, arm.robot.n, arm.pin, arm.data, arm.iq
    q, qd, a = (cs.SX.sym(k, n) for k in ("q", "qd", "a"))
    ID = robot.inverse_dynamics(q, qd, a)
    f = cs.Function("ID", [q, qd, a], [ID, cs.jacobian(ID, cs.vertcat(q, qd))])
    for _ in range(N_STATES):
        x = random_state(rng, arm)
        qv, qdv, av = x[:n], x[n : 2 * n], rng.uniform(-20.0, 20.0, n)
        qp, vp, ap = np.zeros(n), np.zeros(n), np.zeros(n)
        qp[iq], vp[iq], ap[iq] = qv, qdv, av
        tau = pin.rnea(pm, data, qp, vp, ap)[iq]
        dq, dv, _ = pin.computeRNEADerivatives(pm, data, qp, vp, ap)
        ours, dours = f(qv, qdv, av)
        close(vec(ours), tau, PIN_RTOL, f"{arm.name}: ID")
        close(np.array(dours), np.hstack([dq[np.ix_(iq, iq)], dv[np.ix_(iq, iq)]]), PIN_RTOL,
              f"{arm.name}: dID/d(q, qd)")


# ---------------------------------------------------------------- (b) the Coriolis matrix
def test_coriolis_gives_bias_and_skew_symmetry(arm, rng):
    n = arm.robot.n
    kin, cor = arm.model.function("kinematics"), arm.model.function("coriolis")

    def M_of(q):
        return np.array(kin(x=np.concatenate([q, np.zeros(n + 2)]))["M"])

    for _ in range(N_STATES):
        x = random_state(rng, arm)
        q, qd = x[:n], x[n : 2 * n]
        out = kin(x=x)
        C = np.array(cor(x=x)["C"])
        close(C @ qd, vec(out["bias"]) - vec(out["G"]), ID_RTOL, f"{arm.name}: C qd = bias - G")
        Mdot = (M_of(q + FD_EPS * qd) - M_of(q - FD_EPS * qd)) / (2 * FD_EPS)
        N = Mdot - 2 * C
        close(N + N.T, 0.0, SKEW_RTOL, f"{arm.name}: Mdot - 2C skew", scale=max(1.0, np.linalg.norm(Mdot)))


# ---------------------------------------------------------------- (c) HOCBF rows by finite differences
def _numeric(class_k):
    s = cs.SX.sym("s")
    fn = cs.Function("class_k", [s], [class_k(s)])
    return lambda v: float(fn(v))


def _h_reference(arm, barrier, x):
    """h from the declaration's formula with Pinocchio's geometry and the URDF's limits."""
    n, robot, safety = arm.robot.n, arm.robot, arm.spec.params.safety
    q, qd = x[:n], x[n : 2 * n]
    if barrier == "obs0_ee":
        sphere = next(sp for sp in arm.spheres if sp.name == "ee")
        centre = pin_reference(arm, q, qd)["sphere ee"]
        return np.sum((centre - np.array(safety.obstacles_m[0])) ** 2) - (safety.d_safe_m + sphere.radius_m) ** 2
    if barrier == "q1":
        return (robot.limits.upper[1] - q[1]) * (q[1] - robot.limits.lower[1])
    v = np.minimum(np.array(robot.limits.velocity), safety.v_max_rad_s)
    return 1.0 - np.sum((qd / v) ** 2)


# all N_STATES = 200 states: each is 2 (1 + nu + n) + 1 lie calls, < 1 s per arm and barrier here
@pytest.mark.parametrize("barrier, degree", [("obs0_ee", 2), ("q1", 2), ("v", 1)])
def test_hocbf_rows_equal_finite_differences(arm, barrier, degree, rng):
    model = arm.model
    d = next(d for d in model.derived if d.name == barrier)
    r = d.relative_degree
    assert r == degree
    lie, rows = model.function(f"lie_{barrier}"), model.function("rows")
    row = model.barrier_names.index(barrier)
    f_fn, g_fn, D_fn = (model.function(k) for k in ("f", "g", "disturbance"))
    ks = [_numeric(d.barrier.class_k_at(i)) for i in range(r)]
    what = f"{arm.name}, {barrier}"
    for _ in range(N_STATES):
        inp = random_inputs(rng, model) | {"x": random_state(rng, arm)}
        x, w = inp["x"], pick(inp, lie)
        fx = vec(f_fn(**pick(inp, f_fn))["f"])
        gx = np.array(g_fn(**pick(inp, g_fn))["g"])
        Dx = np.array(D_fn(**pick(inp, D_fn))["D"])

        def chain(xx):
            """[h, Lf h, .., Lf^{r-1} h, psi_0, .., psi_{r-1}] at xx (parameters fixed)."""
            out = lie(**(w | {"x": xx}))
            psi = vec(out["psi"])
            return np.concatenate([[psi[0]], vec(out["Lf_h"])[: r - 1], psi])

        def fd(v):
            return (chain(x + FD_EPS * v) - chain(x - FD_EPS * v)) / (2 * FD_EPS)

        dF = fd(fx)
        dG = np.column_stack([fd(gx[:, j]) for j in range(gx.shape[1])])
        dD = np.column_stack([fd(Dx[:, j]) for j in range(Dx.shape[1])])
        out = lie(**w)
        psi = vec(out["psi"])
        close(psi[0], _h_reference(arm, barrier, x), KIN_RTOL, f"{what}: h")
        # Lf^k h (k = 1..r), Lg Lf^{r-1} h and Ld Lf^{r-1} h, as in tests/test_symbolic.py
        close(vec(out["Lf_h"]), dF[:r], FD_RTOL, f"{what}: Lf^k h")
        close(vec(out["LgLf_h"]), dG[r - 1], FD_RTOL, f"{what}: Lg Lf^{r - 1} h")
        close(vec(out["LdLf_h"]), dD[r - 1], FD_RTOL, f"{what}: Ld Lf^{r - 1} h")
        # the chain psi_i = Lf psi_{i-1} + class_k_{i-1}(psi_{i-1})
        for i in range(1, r):
            close(psi[i], dF[r + i - 1] + ks[i - 1](psi[i - 1]), FD_RTOL, f"{what}: psi_{i}")
        # the row: a = -Lg psi_{r-1}, delta = ||Ld psi_{r-1}|| tau_h_max, b = Lf psi_{r-1} + class_k(psi_{r-1}) - delta
        last = 2 * r - 1
        delta = np.linalg.norm(dD[last]) * inp["tau_h_max"]
        close(vec(out["a"]), -dG[last], FD_RTOL, f"{what}: a")
        close(float(out["delta"]), delta, FD_RTOL, f"{what}: delta")
        close(float(out["b"]), dF[last] + ks[r - 1](psi[r - 1]) - delta, FD_RTOL, f"{what}: b")
        # and `rows` stacks this very row
        ro = rows(**pick(inp, rows))
        for key, mine in (("A", out["a"]), ("b", out["b"]), ("delta", out["delta"]), ("h", psi[0])):
            close(np.array(ro[key])[row], vec(mine), ID_RTOL, f"{what}: rows {key}")


# ---------------------------------------------------------------- (d) per-link dynamics
def test_scaled_dynamics_by_one_recursion_is_the_sum_of_the_links(arm, rng):
    """UrdfArm.scaled_dynamics (one RNEA with each link group's bodies scaled) against sum_i s_i (M_i, n_i)
    of link_dynamics, at random states and scales in the +-30 % box."""
    from cogsym.declare.robots import Robot

    robot, n = arm.robot, arm.robot.n
    q, qd, s = cs.SX.sym("q", n), cs.SX.sym("qd", n), cs.SX.sym("s", n)
    ours, links = robot.scaled_dynamics(q, qd, s), Robot.scaled_dynamics(robot, q, qd, s)
    fn = cs.Function("scaled", [q, qd, s], [*ours, *links])
    for _ in range(N_LINK_STATES):
        x = random_state(rng, arm)
        M, bias, M_links, bias_links = fn(x[:n], x[n : 2 * n], rng.uniform(0.7, 1.3, n))
        close(np.array(M), np.array(M_links), ID_RTOL, f"{arm.name}: scaled M")
        close(vec(bias), vec(bias_links), ID_RTOL, f"{arm.name}: scaled bias")


def test_link_dynamics_sum_to_the_arm(arm, rng):
    robot, n = arm.robot, arm.robot.n
    q, qd = cs.SX.sym("q", n), cs.SX.sym("qd", n)
    links = robot.link_dynamics(q, qd)
    assert len(links) == n
    fn = cs.Function("links", [q, qd], [e for pair in links for e in pair])
    kin = arm.model.function("kinematics")
    for _ in range(N_LINK_STATES):
        x = random_state(rng, arm)
        out = kin(x=x)
        M, bias = np.array(out["M"]), vec(out["bias"])
        parts = fn(x[:n], x[n : 2 * n])
        Ms, ns = [np.array(p) for p in parts[0::2]], [vec(p) for p in parts[1::2]]
        close(sum(Ms), M, ID_RTOL, f"{arm.name}: sum M_i")
        close(sum(ns), bias, ID_RTOL, f"{arm.name}: sum n_i")
        for i, Mi in enumerate(Ms):
            close(Mi, Mi.T, ID_RTOL, f"{arm.name}: M_{i} symmetric")
            assert np.trace(Mi) > 0.0, f"{arm.name}: link {i} contributes no inertia"
            close(min(np.linalg.eigvalsh(Mi).min(), 0.0), 0.0, PSD_RTOL, f"{arm.name}: M_{i} PSD",
                  scale=np.linalg.norm(M))


def test_mpc_xdot_jacobian_is_casadis(arm, rng):
    """(c') The MPC's xdot Jacobian (cogsym.control.mpc.transcription.xdot_jacobian: its qdd rows
    by the inverse dynamics' derivative) equals CasADi's Jacobian of xdot at tau_h = 0 at 20 random
    states, and its adjoint (xdot_vjp: one reverse sweep of the inverse dynamics) a random seed
    times that Jacobian; prints the sizes. Tolerance ID_RTOL x ||M^-1|| (x the seed's norm for the
    adjoint): the routes differ by a solve with M, whose round-off the wrists' small inertia amplifies."""
    from cogsym.control.mpc.transcription import xdot_jacobian, xdot_vjp

    s = arm.model.system
    xdot = cs.substitute(s.xdot(), s.tau_h, cs.SX.zeros(s.n))
    ins = [s.x, s.u, s.alpha, s.c_task, s.f_int]
    v = cs.SX.sym("v", s.nx)
    ours = cs.Function("ours", ins, list(xdot_jacobian(s)), {"cse": True})
    adjoint = cs.Function("adjoint", [*ins, v], list(xdot_vjp(s, v)), {"cse": True})
    ref = cs.Function("ref", ins, [cs.jacobian(xdot, s.x), cs.jacobian(xdot, s.u)], {"cse": True})
    kin = arm.model.function("kinematics")
    for _ in range(20):
        x = random_state(rng, arm)
        args = (x, np.r_[rng.uniform(-40, 40, s.n), 0.3], rng.uniform(0.15, 0.85), 0.4, 0.2)
        minv = np.linalg.norm(np.linalg.inv(np.array(kin(x=x)["M"])), 2)
        want = ref(*args)
        for a, b in zip(ours(*args), want):
            close(a, b, ID_RTOL * minv, f"{arm.name}: xdot Jacobian")
        seed = rng.uniform(-1, 1, s.nx)
        for a, b in zip(adjoint(*args, seed), want):
            close(vec(a), np.array(b).T @ seed, ID_RTOL * minv * np.linalg.norm(seed), f"{arm.name}: xdot adjoint")
    print(f"\n{arm.name}: xdot Jacobian {ours.n_instructions()} instructions, CasADi's {ref.n_instructions()}, "
          f"xdot adjoint {adjoint.n_instructions()}")


#: states of the mass-margin check, and human torques per state (0 and on the bound's sphere)
N_MARGIN_STATES, N_MARGIN_HUMANS = 12, 6
#: the mass box of the check, the safety campaigns' +-30%
MARGIN_R = 0.3


def test_mass_margin_covers_every_corner_of_the_box(arm, rng):
    """(d') The mass-uncertainty margin nu_unc (cogsym.symbolic.margins) of every hard row bounds
    |j (qdd_true - qdd_model)|, j = d psi_last / d qd, at every corner of the +-30% box of the link
    scales (2^n arms, solved in numpy from the per-link M_i, n_i) under 7 human torques, at seeded
    states with the torque near what holds the arm (a_k in [-5, 5] rad/s^2) or uniform within the
    motors' efforts (tolerance 1e-9 relative, round-off). Prints the largest and median ratio
    true / nu over the rows, which shows how far the bound is from the corners' worst case."""
    robot, n = arm.robot, arm.robot.n
    spec = model_spec(arm.name, Params.from_dict({**PARAMS, "uncertainty": {"masses_rel": MARGIN_R}}))
    model = build_model(spec)
    s = model.system
    hard = [i for i, d in enumerate(model.derived) if d.barrier.hard]
    jac = cs.Function("j", [s.x, s.alpha, s.c_task, s.f_int],
                      [cs.vertcat(*(cs.jacobian(model.derived[i].psi[-1], s.qd) for i in hard))])
    q, qd = cs.SX.sym("q", n), cs.SX.sym("qd", n)
    links = cs.Function("links", [q, qd], [e for pair in robot.link_dynamics(q, qd) for e in pair])
    hold = model.function("hold_margin")
    effort = np.array(robot.limits.effort)
    corners = np.array(list(itertools.product((1.0 - MARGIN_R, 1.0 + MARGIN_R), repeat=n)))
    ratios = []
    for k in range(N_MARGIN_STATES):
        x = random_state(rng, arm)
        alpha, c, tau_h_max = rng.uniform(0.15, 0.85), rng.uniform(0.0, 1.0), float(rng.choice([0.2, 1.0]))
        parts = links(x[:n], x[n : 2 * n])
        Ms, ns = np.array([np.array(p) for p in parts[0::2]]), np.array([vec(p) for p in parts[1::2]])
        M, bias = Ms.sum(0), ns.sum(0)
        motor = bias + M @ rng.uniform(-5.0, 5.0, n) if k % 2 == 0 else rng.uniform(-effort, effort)
        u = np.concatenate([motor / (1.0 - alpha), [0.0]])
        nu = vec(hold(x=x, u=u, alpha=alpha, c_task=c, f_int=0.0, tau_h_max=tau_h_max, dt=0.001)["nu_unc"])[hard]
        J = np.array(jac(x, alpha, c, 0.0))
        humans = [np.zeros(n)] + [tau_h_max * v / np.linalg.norm(v) for v in rng.normal(size=(N_MARGIN_HUMANS, n))]
        worst = np.zeros(len(hard))
        for tau_h in humans:
            tau = motor + alpha * tau_h
            qdd_m = np.linalg.solve(M, tau - bias)
            for sc in corners:
                qdd_t = np.linalg.solve(np.tensordot(sc, Ms, 1), tau - sc @ ns)
                worst = np.maximum(worst, np.abs(J @ (qdd_t - qdd_m)))
        assert np.all(worst <= nu * (1 + 1e-9) + 1e-12), f"{arm.name} state {k}: true {worst} > nu_unc {nu}"
        ratios.extend(worst / np.maximum(nu, 1e-300))
    print(f"\n{arm.name}: true / nu_unc over {N_MARGIN_STATES} states x {len(hard)} rows: largest "
          f"{max(ratios):.3f}, median {np.median(ratios):.3f}")
    assert max(ratios) > 0.3, "the corners must come near the bound for the check to mean something"


# ---------------------------------------------------------------- (e) bad declarations
PANDA = ARMS["panda"]["robot"]
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


@pytest.mark.parametrize("bad, named", [
    ("urdf", ["{missing}"]),
    ("joint", ["'panda_joint9'"]),
    ("prismatic", ["'panda_finger_joint1'", "prismatic"]),
    ("end_effector", ["'panda_joint7'"]),
])
def test_bad_declarations_raise_model_error_naming_it(bad, named, tmp_path):
    missing = tmp_path / "no_such_robot.urdf"
    urdf = missing if bad == "urdf" else example_robot_urdf(PANDA["urdf"])
    joints = list(PANDA_JOINTS)
    if bad == "joint":
        joints[-1] = "panda_joint9"
    if bad == "prismatic":
        joints.append("panda_finger_joint1")
    end_effector = "panda_joint7" if bad == "end_effector" else PANDA["end_effector"]  # a joint, not a link
    with pytest.raises(ModelError) as info:
        UrdfArm("panda", urdf, joints, end_effector)
    for word in named:
        assert re.search(re.escape(word.format(missing=missing)), str(info.value)), str(info.value)


BROKEN_LOOKUP = '''
import cogsym.declare.urdf as urdf
from cogsym.errors import ModelError


def pytest_configure(config):
    def broken(relative):
        raise ModelError(f"broken on purpose: {relative}")

    urdf.example_robot_urdf = broken
'''


def test_a_broken_urdf_lookup_fails_the_pinocchio_cross_check_instead_of_skipping_it(tmp_path):
    """cogsym's own lookup of the installed URDFs (``example_robot_urdf``) raising ModelError is a bug
    of cogsym's, so the cross-check must fail, not skip: run with the lookup replaced by one that
    raises (a pytest plugin loaded before this module is imported), in a fresh process."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "broken_lookup.py").write_text(BROKEN_LOOKUP)
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    test = f"{Path(__file__).name}::test_dynamics_and_kinematics_match_pinocchio"
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "broken_lookup", "-p", "no:cacheprovider", "-rA", test]
    res = subprocess.run(cmd, cwd=Path(__file__).parent, env=env, capture_output=True, text=True, timeout=600)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert "broken on purpose" in out and "skipped" not in out, out
