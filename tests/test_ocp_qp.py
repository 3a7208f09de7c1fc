"""cogsym's stage-wise QP (cogsym_ocp_qp.h, the RTI's Riccati interior point) against clarabel.

Random stage-wise QPs, each feasible by construction (a random trajectory meets every bound), are
solved by both. The KKT conditions are recomputed here in numpy from cogsym's (z, pi, lam), not
taken from its own residuals; the optimum and the active set are compared with clarabel's.
Infeasible and unbounded problems must be reported as such within the iteration limit."""

import numpy as np
import pytest
import scipy.sparse as sp

from cogsym.control.mpc.stage_qp import INFEASIBLE, MAX_ITER, NUMERICAL, SOLVED, UNBOUNDED, StageQp
from cogsym.errors import ParameterError


def random_problem(rng, N, nx, nu, nc, free_fraction=0.3):
    nz = nx + nu
    H, g, A, B, c, D, dlo, dup, zlo, zup = ([] for _ in range(10))
    x = rng.normal(size=nx)
    x0 = x.copy()
    for k in range(N + 1):
        n = nz if k < N else nx
        M = rng.normal(size=(n, n))
        H.append((M.T @ M / n + 0.05 * np.eye(n)).ravel(order="F"))
        g.append(3.0 * rng.normal(size=n))
        u = rng.uniform(-1, 1, size=nu)
        z = np.r_[x, u] if k < N else x
        lo = z - rng.uniform(0.05, 1.0, size=n)
        hi = z + rng.uniform(0.05, 1.0, size=n)
        free = rng.random(n) < free_fraction
        lo[free], hi[free] = -np.inf, np.inf
        zlo.append(lo)
        zup.append(hi)
        if k < N:
            Ak = np.eye(nx) + 0.1 * rng.normal(size=(nx, nx)) / np.sqrt(nx)  # |A| about 1.2 at most
            Bk = 0.5 * rng.normal(size=(nx, nu))
            ck = 0.1 * rng.normal(size=nx)
            Dk = rng.normal(size=(nc, nz))
            Dz = Dk @ z
            rlo, rhi = Dz - rng.uniform(0.05, 1.0, nc), Dz + rng.uniform(0.05, 1.0, nc)
            one_sided = rng.random(nc) < 0.5
            rhi[one_sided] = np.inf
            A.append(Ak.ravel(order="F"))
            B.append(Bk.ravel(order="F"))
            c.append(ck)
            D.append(Dk.ravel(order="F"))
            dlo.append(rlo)
            dup.append(rhi)
            x = Ak @ x + Bk @ u + ck
    cat = np.concatenate
    return dict(H=cat(H), g=cat(g), A=cat(A), B=cat(B), c=cat(c), D=cat(D) if nc else np.zeros(0),
                dlo=cat(dlo) if nc else np.zeros(0), dup=cat(dup) if nc else np.zeros(0),
                zlo=cat(zlo), zup=cat(zup), x0=x0)


def blocks(p, N, nx, nu, nc):
    """The stage blocks as matrices (the test's own reading of the layout)."""
    nz = nx + nu
    H = [p["H"][k * nz * nz:(k + 1) * nz * nz].reshape(nz, nz, order="F") for k in range(N)]
    H.append(p["H"][N * nz * nz:].reshape(nx, nx, order="F"))
    A = [p["A"][k * nx * nx:(k + 1) * nx * nx].reshape(nx, nx, order="F") for k in range(N)]
    B = [p["B"][k * nx * nu:(k + 1) * nx * nu].reshape(nx, nu, order="F") for k in range(N)]
    D = [p["D"][k * nc * nz:(k + 1) * nc * nz].reshape(nc, nz, order="F") for k in range(N)]
    return H, A, B, D


def assembled(p, N, nx, nu, nc):
    """(P, q, E, f, G, h): the whole QP, min 1/2 z'Pz + q'z, E z = f, G z <= h (finite bounds only)."""
    nz, nw = nx + nu, N * (nx + nu) + nx
    H, A, B, D = blocks(p, N, nx, nu, nc)
    P = sp.block_diag(H, format="csc")
    E = sp.lil_matrix((nx * (N + 1), nw))
    f = np.zeros(nx * (N + 1))
    E[:nx, :nx] = np.eye(nx)
    f[:nx] = p["x0"]
    for k in range(N):
        r = nx * (k + 1)
        E[r:r + nx, k * nz:k * nz + nx] = A[k]
        E[r:r + nx, k * nz + nx:(k + 1) * nz] = B[k]
        E[r:r + nx, (k + 1) * nz:(k + 1) * nz + nx] = -np.eye(nx)
        f[r:r + nx] = -p["c"][k * nx:(k + 1) * nx]
    rows, h = [], []
    I = np.eye(nw)
    for i in range(nw):
        if i < nx:
            continue  # x_0 is pinned by E
        if np.isfinite(p["zup"][i]):
            rows.append(I[i]); h.append(p["zup"][i])
        if np.isfinite(p["zlo"][i]):
            rows.append(-I[i]); h.append(-p["zlo"][i])
    for k in range(N):
        for r in range(nc):
            row = np.zeros(nw)
            row[k * nz:(k + 1) * nz] = D[k][r]
            if np.isfinite(p["dup"][k * nc + r]):
                rows.append(row); h.append(p["dup"][k * nc + r])
            if np.isfinite(p["dlo"][k * nc + r]):
                rows.append(-row); h.append(-p["dlo"][k * nc + r])
    return P, p["g"], sp.csc_matrix(E), f, np.array(rows).reshape(-1, nw), np.array(h)


def clarabel_solve(P, q, E, f, G, h):
    import clarabel

    Aall = sp.vstack([E, sp.csc_matrix(G)]).tocsc()
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-11
    solver = clarabel.DefaultSolver(sp.csc_matrix(P), q, Aall, np.r_[f, h],
                                    [clarabel.ZeroConeT(E.shape[0]), clarabel.NonnegativeConeT(G.shape[0])], settings)
    sol = solver.solve()
    return str(sol.status), np.array(sol.x)


def kkt_residual(p, N, nx, nu, nc, res):
    """The largest KKT residual of cogsym's answer, recomputed from the blocks: stationarity in every
    variable but x_0, the dynamics, every bound, lam >= 0 and complementarity."""
    nz = nx + nu
    H, A, B, D = blocks(p, N, nx, nu, nc)
    z, pi, lam = res.z, res.pi, res.lam
    worst = 0.0
    ioff = 0
    for k in range(N + 1):
        n = nz if k < N else nx
        zk = z[k * nz:k * nz + n]
        grad = H[k] @ zk + p["g"][k * nz:k * nz + n]
        lo, hi = p["zlo"][k * nz:k * nz + n], p["zup"][k * nz:k * nz + n]
        l_lo, l_hi = lam[ioff:ioff + n], lam[ioff + n:ioff + 2 * n]
        grad += l_hi - l_lo
        viol = np.r_[np.maximum(lo - zk, 0), np.maximum(zk - hi, 0)]
        slack = np.r_[zk - lo, hi - zk]
        mult = np.r_[l_lo, l_hi]
        if k < N:
            Dz = D[k] @ zk
            r_lo, r_hi = lam[ioff + 2 * n:ioff + 2 * n + nc], lam[ioff + 2 * n + nc:ioff + 2 * n + 2 * nc]
            grad += D[k].T @ (r_hi - r_lo)
            dlo, dup = p["dlo"][k * nc:(k + 1) * nc], p["dup"][k * nc:(k + 1) * nc]
            viol = np.r_[viol, np.maximum(dlo - Dz, 0), np.maximum(Dz - dup, 0)]
            slack = np.r_[slack, Dz - dlo, dup - Dz]
            mult = np.r_[mult, r_lo, r_hi]
            grad[:nx] += A[k].T @ pi[k]
            grad[nx:] += B[k].T @ pi[k]
            ioff += 2 * n + 2 * nc
        if k > 0:
            grad[:nx] -= pi[k - 1]
        if k == 0:
            grad = grad[nx:]
        finite = np.isfinite(slack)
        if k == 0:  # x_0's bounds are not used
            finite[np.r_[np.arange(nx), n + np.arange(nx)]] = False
        worst = max(worst, np.max(np.abs(grad)), np.max(viol[finite], initial=0.0),
                    np.max(np.abs(mult[finite] * slack[finite]), initial=0.0), -np.min(mult, initial=0.0))
        assert np.all(mult[~finite] == 0.0), "a bound that does not exist has a multiplier"
    dyn = [z[(k + 1) * nz:(k + 1) * nz + nx] - A[k] @ z[k * nz:k * nz + nx] - B[k] @ z[k * nz + nx:(k + 1) * nz]
           - p["c"][k * nx:(k + 1) * nx] for k in range(N)]
    return max(worst, np.max(np.abs(np.concatenate(dyn))), np.max(np.abs(z[:nx] - p["x0"])))


def active_sets(res, G, h, z_ref):
    """(cogsym's, clarabel's) active inequalities (slack <= 1e-6 at each one's answer), as indices of G."""
    return set(np.flatnonzero(h - G @ res.z <= 1e-6)), set(np.flatnonzero(h - G @ z_ref <= 1e-6))


@pytest.mark.parametrize("N, nx, nu, nc", [(1, 2, 1, 0), (5, 3, 2, 2), (12, 6, 3, 4), (20, 16, 8, 11)])
def test_the_stage_qp_meets_its_kkt_conditions_and_finds_clarabels_optimum_and_active_set(N, nx, nu, nc, build_dir):
    rng = np.random.default_rng(100 * N + nx)
    qp = StageQp(N, nx, nu, nc, tol=1e-10, max_iter=100, build_dir=build_dir)
    solved = active = 0
    for trial in range(6):
        p = random_problem(rng, N, nx, nu, nc)
        res = qp.solve(**p)
        assert res.status == SOLVED, (trial, res.message, res.iterations, res.residuals)
        assert kkt_residual(p, N, nx, nu, nc, res) <= 1e-8
        P, q, E, f, G, h = assembled(p, N, nx, nu, nc)
        status, z_ref = clarabel_solve(P, q, E, f, G, h)
        assert status == "Solved"
        assert np.max(np.abs(res.z - z_ref)) <= 1e-6 * (1 + np.max(np.abs(z_ref)))
        ours, theirs = active_sets(res, G, h, z_ref)
        assert ours == theirs, (len(ours), len(theirs))
        active += len(ours)
        # a warm start from the answer converges to it again (both answers are interior points with
        # complementarity <= 1e-10, each off the optimum by about that over the smallest active
        # multiplier: held to the same 1e-6 as clarabel's)
        again = qp.solve(**p, z0=res.z)
        assert again.status == SOLVED and np.max(np.abs(again.z - z_ref)) <= 1e-6 * (1 + np.max(np.abs(z_ref)))
        solved += 1
    assert solved == 6 and active > 0


def test_an_infeasible_stage_qp_is_reported_not_looped_on(build_dir):
    rng = np.random.default_rng(7)
    N, nx, nu, nc = 6, 3, 2, 2
    p = random_problem(rng, N, nx, nu, nc, free_fraction=0.0)
    # stage 2's first row asks D z >= 1 + the most D z can be on stage 2's box
    k, r, nz = 2, 0, nx + nu
    Dk = p["D"][k * nc * nz:(k + 1) * nc * nz].reshape(nc, nz, order="F")
    lo, hi = p["zlo"][k * nz:(k + 1) * nz], p["zup"][k * nz:(k + 1) * nz]
    p["dlo"][k * nc + r] = np.sum(np.maximum(Dk[r] * lo, Dk[r] * hi)) + 1.0
    p["dup"][k * nc + r] = np.inf
    qp = StageQp(N, nx, nu, nc, max_iter=100, build_dir=build_dir)
    res = qp.solve(**p)
    assert res.status == INFEASIBLE, (res.message, res.iterations)
    assert res.iterations < 100
    # a row whose lower bound is above its upper one: found before any iteration
    p["dup"][k * nc + r] = p["dlo"][k * nc + r] - 1.0
    res = qp.solve(**p)
    assert res.status == INFEASIBLE and res.iterations == 0


def test_an_unbounded_stage_qp_is_reported(build_dir):
    rng = np.random.default_rng(8)
    N, nx, nu, nc = 4, 2, 2, 0
    p = random_problem(rng, N, nx, nu, nc, free_fraction=0.0)
    nz = nx + nu
    # stage 1's last input: no curvature, no bound, no effect on the dynamics, a linear cost
    k, i = 1, nx + nu - 1
    Hk = p["H"][k * nz * nz:(k + 1) * nz * nz].reshape(nz, nz, order="F")
    Hk[i, :] = Hk[:, i] = 0.0
    p["H"][k * nz * nz:(k + 1) * nz * nz] = Hk.ravel(order="F")
    Bk = p["B"][k * nx * nu:(k + 1) * nx * nu].reshape(nx, nu, order="F")
    Bk[:, i - nx] = 0.0
    p["B"][k * nx * nu:(k + 1) * nx * nu] = Bk.ravel(order="F")
    p["zlo"][k * nz + i], p["zup"][k * nz + i] = -np.inf, np.inf
    p["g"][k * nz + i] = 1.0
    res = StageQp(N, nx, nu, nc, build_dir=build_dir).solve(**p)
    assert res.status == UNBOUNDED, res.message


def test_a_block_of_the_wrong_size_names_it(build_dir):
    qp = StageQp(3, 2, 1, 1, build_dir=build_dir)
    p = random_problem(np.random.default_rng(1), 3, 2, 1, 1)
    p["B"] = p["B"][:-1]
    with pytest.raises(ParameterError, match="B has 5 entries, expected 6"):
        qp.solve(**p)
    with pytest.raises(ParameterError, match="nx = 0"):
        StageQp(3, 0, 1, 1, build_dir=build_dir)


def test_the_stage_qp_compiles_as_strict_c99(tmp_path):
    """The header and its entry points compile with every warning an error (the export's flags)."""
    import subprocess

    from cogsym.codegen.step import template
    from cogsym.control.mpc.stage_qp import SOURCES

    for name in SOURCES:
        (tmp_path / name).write_text(template(name))
    cmd = ["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", str(tmp_path / "cogsym_ocp_qp.c"),
           "-o", str(tmp_path / "cogsym_ocp_qp.o")]
    run = subprocess.run(cmd, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


@pytest.mark.parametrize("free_fraction", [1.0, 0.3])
def test_data_that_is_not_a_number_is_a_numerical_failure_never_solved(build_dir, free_fraction):
    """A NaN in the dynamics, with or without bounds (fmax would drop it from every residual's max)."""
    N, nx, nu, nc = 4, 3, 2, 0
    p = random_problem(np.random.default_rng(11), N, nx, nu, nc, free_fraction=free_fraction)
    p["A"][5] = np.nan
    res = StageQp(N, nx, nu, nc, build_dir=build_dir).solve(**p)
    assert res.status == NUMERICAL, (res.message, res.residuals)


def test_the_iteration_limit_is_reported_and_kept(build_dir):
    N, nx, nu, nc = 6, 3, 2, 2
    p = random_problem(np.random.default_rng(12), N, nx, nu, nc)
    res = StageQp(N, nx, nu, nc, max_iter=2, build_dir=build_dir).solve(**p)
    assert res.status == MAX_ITER and res.iterations == 2
