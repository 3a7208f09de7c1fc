"""Symbolic derivation held against independent numeric references.

(b) the automatically derived rows of the 2-link arm against the paper's
    hand-derived formulas of Section 3.1, written out here in numpy;
(c) every Lie derivative against central finite differences of h along f, g, D;
(d) M symmetric positive definite and Mdot - 2C skew-symmetric on both arms.
All at N_STATES seeded random states per model.
"""

import numpy as np
from conftest import N_STATES, pick, random_inputs

# Same quantity computed by two different formulas in double precision: values reach
# ~1e3, so allow a few hundred ulps relative to the magnitude.
HAND_RTOL = 1e-9
# Central differences with step EPS have truncation error ~EPS^2 |h'''| and round-off
# ~1e-16 |h| / EPS; with EPS = 1e-5 both stay below ~1e-6 of the magnitude here.
FD_EPS = 1e-5
FD_RTOL = 1e-6
SYM_TOL = 1e-10  # symmetry / skew-symmetry residual relative to ||M||


def close(a, b, rtol, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b))) if a.size else 0.0
    assert err <= rtol * scale, f"{what}: max error {err:.3e} > {rtol:g} x {scale:.3g}"


# ---------------------------------------------------------------- hand formulas (2-link, point masses)
def arm2(q, qd, m1=1.0, m2=0.5, l1=1.0, l2=0.7, g0=9.81):
    """Point masses at the link ends (cogsym's documented default mass model)."""
    c1, s1, c2, s2 = np.cos(q[0]), np.sin(q[0]), np.cos(q[1]), np.sin(q[1])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    p = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12])
    J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    w1, w12 = qd[0], qd[0] + qd[1]
    Jdot = np.array([[-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12], [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12]])
    M = np.array([
        [(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2, m2 * l2**2 + m2 * l1 * l2 * c2],
        [m2 * l2**2 + m2 * l1 * l2 * c2, m2 * l2**2],
    ])
    hh = -m2 * l1 * l2 * s2
    C = np.array([[hh * qd[1], hh * (qd[0] + qd[1])], [-hh * qd[0], 0.0]])
    G = np.array([(m1 + m2) * g0 * l1 * c1 + m2 * g0 * l2 * c12, m2 * g0 * l2 * c12])
    return p, J, Jdot @ qd, M, C, G


def test_kinematics_and_dynamics_match_hand_formulas(paper_model, rng):
    kin = paper_model.function("kinematics")
    for _ in range(N_STATES):
        inp = random_inputs(rng, paper_model)
        x = inp["x"]
        out = kin(x=x) | paper_model.function("coriolis")(x=x)
        ref = arm2(x[:2], x[2:4])
        p, J, Jdot_qd, M, C, G = ref
        ref = ref + (C @ x[2:4] + G,)
        for name, r in zip(("p", "J", "Jdot_qd", "M", "C", "G", "bias"), ref):
            close(np.array(out[name]).reshape(r.shape, order="F") if r.ndim > 1 else np.array(out[name]).ravel(), r, HAND_RTOL, name)


def test_rows_match_section_3_1_hand_derivation(paper_model, rng):
    p = paper_model.spec.params
    po = np.array(p.safety.obstacles_m[0])
    k1, k2 = p.control.class_k_obs
    kv, kA = p.control.class_k_v, p.control.class_k_A
    cg = p.cognitive
    lie = {b: paper_model.function(f"lie_{b}") for b in ("obs0", "v", "A")}
    rows = paper_model.function("rows")
    for _ in range(N_STATES):
        inp = random_inputs(rng, paper_model)
        x, al, C_t, tmax = inp["x"], inp["alpha"], inp["c_task"], inp["tau_h_max"]
        q, qd, A, T = x[:2], x[2:4], x[4], x[5]
        pp, J, Jdqd, M, Cm, G = arm2(q, qd)
        Minv = np.linalg.inv(M)
        acc = Minv @ (-Cm @ qd - G)
        r = pp - po
        h_obs = r @ r - p.safety.d_safe_m**2
        Lf_h_obs = 2 * r @ J @ qd
        Lf2_h_obs = 2 * qd @ J.T @ J @ qd + 2 * r @ Jdqd + 2 * r @ J @ acc
        LgLf_h_obs = 2 * r @ J @ Minv * (1 - al)
        delta_obs = np.linalg.norm(2 * r @ J @ Minv * al) * tmax
        h_v = p.safety.v_max_rad_s**2 - qd @ qd
        Lf_h_v = -2 * qd @ acc
        Lg_h_v = -2 * qd @ Minv * (1 - al)
        delta_v = np.linalg.norm(2 * qd @ Minv * al) * tmax
        h_A = A - p.safety.A_min
        Lf_h_A = -(cg.lambda0 + cg.mu * C_t) * A + cg.gamma * T * (1 - A)

        lo = lie["obs0"](**pick(inp, lie["obs0"]))
        close(np.array(lo["Lf_h"]).ravel(), [Lf_h_obs, Lf2_h_obs], HAND_RTOL, "Lf h_obs, Lf^2 h_obs")
        close(np.array(lo["LgLf_h"]).ravel(), [*LgLf_h_obs, 0.0], HAND_RTOL, "Lg Lf h_obs")
        close(float(lo["delta"]), delta_obs, HAND_RTOL, "delta_obs")
        lv = lie["v"](**pick(inp, lie["v"]))
        close(np.array(lv["Lf_h"]).ravel(), [Lf_h_v], HAND_RTOL, "Lf h_v")
        close(np.array(lv["LgLf_h"]).ravel(), [*Lg_h_v, 0.0], HAND_RTOL, "Lg h_v")
        close(float(lv["delta"]), delta_v, HAND_RTOL, "delta_v")
        la = lie["A"](**pick(inp, lie["A"]))
        close(np.array(la["Lf_h"]).ravel(), [Lf_h_A], HAND_RTOL, "Lf h_A")
        close(np.array(la["LgLf_h"]).ravel(), [0.0, 0.0, 1.0], HAND_RTOL, "Lg h_A")
        close(float(la["delta"]), 0.0, HAND_RTOL, "delta_A")

        # the stacked rows (19), (21), (23) with linear class-K functions
        out = rows(**pick(inp, rows))
        paper_rows = [paper_model.barrier_names.index(b) for b in ("obs0", "v", "A")]
        out = {k: np.array(v)[paper_rows] for k, v in out.items() if k in ("A", "b", "delta", "h")}
        A_ref = np.array([[*(-LgLf_h_obs), 0.0], [*(-Lg_h_v), 0.0], [0.0, 0.0, -1.0]])
        psi1 = Lf_h_obs + k1 * h_obs
        b_ref = np.array([
            Lf2_h_obs + k1 * Lf_h_obs + k2 * psi1 - delta_obs,
            Lf_h_v + kv * h_v - delta_v,
            Lf_h_A + kA * h_A,
        ])
        close(np.array(out["A"]), A_ref, HAND_RTOL, "A(x)")
        close(np.array(out["b"]).ravel(), b_ref, HAND_RTOL, "b(x)")
        close(np.array(out["delta"]).ravel(), [delta_obs, delta_v, 0.0], HAND_RTOL, "delta")
        close(np.array(out["h"]).ravel(), [h_obs, h_v, h_A], HAND_RTOL, "h")


# ---------------------------------------------------------------- finite differences (both models)
def _fd(fun, x, v):
    return (fun(x + FD_EPS * v) - fun(x - FD_EPS * v)) / (2 * FD_EPS)


def test_lie_derivatives_equal_finite_differences(model, rng):
    f_fn, g_fn, D_fn = (model.function(k) for k in ("f", "g", "disturbance"))
    for d in model.derived:
        lie = model.function(f"lie_{d.name}")
        r = d.relative_degree
        for _ in range(N_STATES):
            inp = random_inputs(rng, model)
            x = inp["x"]
            w = pick(inp, lie)
            fx = np.array(f_fn(x, inp["c_task"], inp["f_int"])).ravel()
            gx = np.array(g_fn(x, inp["alpha"]))
            Dx = np.array(D_fn(x, inp["alpha"]))

            def chain(xx, k):
                """[h, Lf h, ..., Lf^{r-1} h][k] and psi_k at xx (parameters fixed)."""
                out = lie(**(w | {"x": xx}))
                lf = np.concatenate([[float(model.function("barriers")(xx)[list(model.barrier_names).index(d.name)])],
                                     np.array(out["Lf_h"]).ravel()])
                return lf[k], float(np.array(out["psi"]).ravel()[k])

            out = lie(**w)
            Lf = np.array(out["Lf_h"]).ravel()
            for k in range(r):
                close(Lf[k], _fd(lambda xx: chain(xx, k)[0], x, fx), FD_RTOL, f"{d.name}: Lf^{k + 1} h")
            LgLf = np.array(out["LgLf_h"]).ravel()
            LdLf = np.array(out["LdLf_h"]).ravel()
            fd_g = [_fd(lambda xx: chain(xx, r - 1)[0], x, gx[:, j]) for j in range(gx.shape[1])]
            fd_d = [_fd(lambda xx: chain(xx, r - 1)[0], x, Dx[:, j]) for j in range(Dx.shape[1])]
            close(LgLf, fd_g, FD_RTOL, f"{d.name}: Lg Lf^{r - 1} h")
            close(LdLf, fd_d, FD_RTOL, f"{d.name}: Ld Lf^{r - 1} h")
            # the row itself: a = -Lg psi_{r-1}, delta = ||Ld psi_{r-1}|| tau_h_max
            a = np.array(out["a"]).ravel()
            fd_gpsi = [_fd(lambda xx: chain(xx, r - 1)[1], x, gx[:, j]) for j in range(gx.shape[1])]
            fd_dpsi = [_fd(lambda xx: chain(xx, r - 1)[1], x, Dx[:, j]) for j in range(Dx.shape[1])]
            close(a, -np.array(fd_gpsi), FD_RTOL, f"{d.name}: a")
            close(float(out["delta"]), np.linalg.norm(fd_dpsi) * inp["tau_h_max"], FD_RTOL, f"{d.name}: delta")


# ---------------------------------------------------------------- dynamics identities (both models)
def test_mass_matrix_spd_and_skew_symmetry(model, rng):
    kin = model.function("kinematics")
    n = model.system.n

    def M_of(q):
        return np.array(kin(np.concatenate([q, np.zeros(n + 2)]))[3])

    for _ in range(N_STATES):
        x = random_inputs(rng, model)["x"]
        q, qd = x[:n], x[n : 2 * n]
        M, C = np.array(kin(x)[3]), np.array(model.function("coriolis")(x))
        scale = np.linalg.norm(M)
        assert np.linalg.norm(M - M.T) <= SYM_TOL * scale
        assert np.linalg.eigvalsh(M).min() > 0.0
        Mdot = (M_of(q + FD_EPS * qd) - M_of(q - FD_EPS * qd)) / (2 * FD_EPS)
        N = Mdot - 2 * C
        assert np.linalg.norm(N + N.T) <= FD_RTOL * max(1.0, np.linalg.norm(Mdot)), "Mdot - 2C is not skew-symmetric"


def test_relative_degrees_found_from_structure(model):
    degrees = {d.name: d.relative_degree for d in model.derived}
    assert {n: r for n, r in degrees.items() if not n.startswith("obs")} == {"v": 1, "A": 1}
    assert {r for n, r in degrees.items() if n.startswith("obs")} == {2}
    assert len(degrees) == len(model.barrier_names)
