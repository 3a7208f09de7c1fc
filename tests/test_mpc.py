"""The MPC of problem (15): safety, tracking, compiled functions, fallback."""

import casadi as cs
import numpy as np
import pytest

from cogsym import buildtool
from cogsym.compile.runtime import load
from cogsym.control.mpc.controller import horizon_reference
from cogsym.control.mpc.rti import RtiMpc
from cogsym.control.mpc.solver import Mpc
from cogsym.status import Status
from cogsym.control.mpc.tightening import obstacle_tightening
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ParameterError
from cogsym.sim.references import reference_for
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.study.compare import run_compare
from cogsym.study.metrics import fallback_causes, hard_barrier_minima, run_metrics, safety_verdict
from cogsym.symbolic.model import build_model

# Without obstacle and disturbance both controllers follow the reference; the MPC
# pays w_tau ||tau||^2 for gravity compensation, which costs it ~1e-4 rad.
TRACK_TOL_RAD = 2e-3
# cogsym's oracle (an SX Jacobian and Hessian per stage, compiled by gcc -O1) against
# CasADi's MX forward-over-reverse derivatives of the whole NLP: the same derivatives by
# different operation orders, so they agree to rounding (observed <= 2e-15), not bitwise
ORACLE_RTOL = 1e-12
SOLVE_RTOL = 1e-9  # the same iterations on functions equal to rounding
N_POINTS = 40  # random points per oracle function (each evaluates all N stages)
RTI_CONVERGED_RTOL = 1e-5  # the RTI iterated at one state against the converged NLP (see its test)


@pytest.fixture(scope="module")
def loaded(build_dir):
    return load(paper_2link(), build_dir=build_dir)


#: the safety tests judge the MPC's own answers: a budget no solve of theirs comes near (their solves take
#: milliseconds), so that no step falls back to the CBF-QP because the machine was slow. The budget's
#: fallback itself is tested with a budget no solve meets (test_over_budget_solve_falls_back)
OWN_BUDGET_S = 60.0
#: seconds of the disturbance scenario the state form's test runs (its closest approach is at 4.2 s)
STATE_FORM_T_S = 10.0


def assert_safe_on_its_own(tr, only: str = "") -> None:
    """Every step is the MPC's own (no fallback, whatever its cause: a run whose safety came from the
    CBF-QP is not the MPC's), and every hard barrier (whose name starts with ``only``) >= 0 at every
    sample and sub-step."""
    assert not tr["fallback"].any(), f"{int(tr['fallback'].sum())} fallback steps, by cause {fallback_causes(tr)}"
    low = {name: h for name, h in hard_barrier_minima(tr).items() if name.startswith(only) and not h >= 0}
    assert not low, f"hard barriers below zero: {low}"


def own_budget(p: Params) -> Params:
    return p.override(mpc={"time_budget_s": OWN_BUDGET_S})


#: the fault scenario is left to the slow run (20 s; the state form's test runs the disturbance one too)
@pytest.mark.parametrize("scenario", ("disturbance", pytest.param("fault", marks=pytest.mark.slow)))
def test_mpc_never_enters_the_obstacle(loaded, scenario):
    tr = simulate(loaded, own_budget(Params()), RunSpec(scenario, "mpc", 1.0, 0))
    assert tr.meta["loop"] == "python" and tr.meta["mpc_solver"] == "fatrop"
    assert_safe_on_its_own(tr)


def test_state_form_never_enters_the_obstacle(build_dir):
    """The state form h(x_k+1) >= 0 tightens the obstacle against the human (obstacle_tightening) and
    nothing else: it keeps the obstacle, and its speed bound h_v, predicted without the human, is not
    claimed (the DCBF form keeps it). The first STATE_FORM_T_S of the scenario: its closest approach
    to the obstacle and the first passes along it."""
    p = Params().override(mpc={"safety_form": "state"})
    run = own_budget(p).override(sim={"T_total_s": STATE_FORM_T_S})
    tr = simulate(load(paper_2link(p), build_dir=build_dir), run, RunSpec("disturbance", "mpc", 1.0, 0))
    assert_safe_on_its_own(tr, only="obs")


def test_obstacle_tightening_is_the_worst_case_deviation():
    """e_p = 1/2 max_q sigma_max(J M^-1) (1 - eps) tau_h,max T^2, against the 2-link point-mass
    M(q) and J(q) written out in numpy and maximised over a fine grid of (q1, q2)."""
    p = Params()
    (m1, m2), (l1, l2) = p.arm.masses_kg, p.arm.lengths_m
    assert p.arm.mass_model == "point"
    q1, q2 = np.meshgrid(np.linspace(-np.pi, np.pi, 9), np.linspace(-np.pi, np.pi, 4001))
    worst = 0.0
    for a, b in zip(q1.ravel(), q2.ravel()):
        c2 = np.cos(b)
        M = np.array([[(m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2, m2 * l2**2 + m2 * l1 * l2 * c2],
                      [m2 * l2**2 + m2 * l1 * l2 * c2, m2 * l2**2]])
        J = np.array([[-l1 * np.sin(a) - l2 * np.sin(a + b), -l2 * np.sin(a + b)],
                      [l1 * np.cos(a) + l2 * np.cos(a + b), l2 * np.cos(a + b)]])
        worst = max(worst, np.linalg.norm(J @ np.linalg.inv(M), 2))
    T = p.mpc.tightening_time_s
    expected = 0.5 * worst * (1 - p.authority.eps) * p.safety.tau_h_max_Nm * T**2
    got = obstacle_tightening(build_model(paper_2link(p)), p, T)
    # cogsym refines its grid maximum, so it may only exceed the fine grid's (by its spacing)
    assert expected * (1 - 1e-12) <= got <= expected * (1 + 1e-5), (got, expected)


def _rk4(model, x, u, prm, dt):
    """One classical RK4 step of the model's xdot with tau_h = 0, written out in numpy."""
    def f(z):
        return np.array(model.function("xdot")(z, u, np.zeros(2), *prm)).ravel()

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_safety_forms_are_the_stated_rows(rng):
    """state: h(x_k+1) >= 0; dcbf: h(x_k+1) - (1 - gamma) h(x_k) >= 0, x_k+1 = RK4 of xdot (tau_h = 0)."""
    base = Params().override(mpc={"horizon": 3})
    model = build_model(paper_2link(base))
    mpcs = {form: Mpc(model, base.override(mpc={"safety_form": form}), compiled=False) for form in ("state", "dcbf")}
    # the model's barriers, the obstacle's radius d_safe tightened to d_safe + e_p
    d, e = base.safety.d_safe_m, mpcs["state"].margin
    shift = np.array([d**2 - (d + e) ** 2 if name.startswith("obs") else 0.0 for name in model.barrier_names])

    def h(x):
        return np.array(model.function("barriers")(x)).ravel() + shift

    gamma = base.mpc.gamma
    for _ in range(50):
        x = np.concatenate([rng.uniform(-3, 3, 4), rng.uniform(0, 1, 2)])
        u, pk = rng.uniform(-50, 50, 3), np.concatenate([[0.4, 0.5, 0.2], rng.uniform(-2, 2, 4)])
        x_next, _, s_state = (np.array(v).ravel() for v in mpcs["state"].problem.stages.stage(x, u, pk))
        s_dcbf = np.array(mpcs["dcbf"].problem.stages.stage(x, u, pk)[2]).ravel()
        h_k, h_next = h(x), h(x_next)
        np.testing.assert_allclose(x_next, _rk4(model, x, u, pk[:3], base.mpc.dt_s), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s_state, h_next, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s_dcbf, h_next - (1 - gamma) * h_k, rtol=1e-12, atol=1e-12)


def test_both_track_without_obstacle_and_disturbance(build_dir):
    p = Params().override(safety={"obstacles_m": [], "tau_h_max_Nm": 0.0}, scenario={"disturbance_windows_s": []},
                          sim={"T_total_s": 6.0})
    loaded = load(paper_2link(p), build_dir=build_dir)
    for method in ("proposed", "mpc"):
        tr = simulate(loaded, p, RunSpec("disturbance", method, 0.0, 0))
        err = np.linalg.norm(tr["q"] - tr["q_d"], axis=1)
        assert err.max() <= TRACK_TOL_RAD, f"{method}: max tracking error {err.max():.2e} rad"
        met = run_metrics(tr)  # no obstacle: nothing to violate, no distance to report
        assert met["J_s"] == 0.0 and met["obstacle_violations"] == 0 and np.isnan(met["min_h_obs"])


@pytest.mark.parametrize("solver", ("fatrop", "ipopt"))
def test_compiled_nlp_functions_equal_casadi(build_dir, rng, solver):
    """Every function the solver evaluates is the compiled, stage-by-stage oracle, and equals
    CasADi's own automatic derivatives of the same NLP (interpreted) at random points."""
    p = Params().override(mpc={"horizon": 5})
    mpc = Mpc(build_model(paper_2link(p)), p, solver=solver, build_dir=build_dir)
    assert mpc.library is not None and mpc.library.path.is_file()
    again = Mpc(build_model(paper_2link(p)), p, solver=solver, build_dir=build_dir)
    assert again.library.reused and again.library.path == mpc.library.path
    names = mpc.reference.get_function()
    assert {"nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"} <= set(names)
    nx, nu, N = mpc.nx, mpc.nu, mpc.N
    for name in names:
        compiled, casadi_ad = mpc.solver.get_function(name), mpc.reference.get_function(name)
        assert compiled.class_name() == "External", f"{name} is {compiled.class_name()}, not compiled"
        assert compiled.name_in() == casadi_ad.name_in() and compiled.name_out() == casadi_ad.name_out()
        for _ in range(N_POINTS):
            stage = [np.concatenate([rng.uniform(-3, 3, 4), rng.uniform(0, 1, 2), rng.uniform(-50, 50, nu)])
                     for _ in range(N)]
            x = np.concatenate([*stage, rng.uniform(-3, 3, nx)])
            prm = np.concatenate([[rng.uniform(0.15, 0.85), rng.uniform(0, 1), rng.uniform(0, 1)],
                                  rng.uniform(-2, 2, 4 * (N + 1))])
            values = {"x": x, "p": prm, "lam_f": rng.uniform(0.1, 2), "lam_g": rng.uniform(-10, 10, mpc.lbg.size)}
            args = [values[i] for i in casadi_ad.name_in()]
            for o, a, b in zip(casadi_ad.name_out(), compiled.call(args), casadi_ad.call(args)):
                a, b = np.array(cs.densify(a)), np.array(cs.densify(b))
                err = np.max(np.abs(a - b), initial=0.0)
                assert err <= ORACLE_RTOL * max(1.0, np.max(np.abs(b), initial=0.0)), f"{name}.{o}: {err:.2e}"
    # and a solve through the compiled oracle follows the same iterates as one through CasADi's
    interpreted = Mpc(build_model(paper_2link(p)), p, solver=solver, compiled=False)
    x, ref = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8]), np.tile([[0.6], [0.3], [0.0], [0.0]], (1, N + 1))
    c, r = (m.solve(x, 0.5, 0.3, 0.0, ref) for m in (mpc, interpreted))
    assert c.ok and r.ok and c.iterations == r.iterations
    assert np.max(np.abs(c.u - r.u)) <= SOLVE_RTOL * max(1.0, np.max(np.abs(r.u)))


def test_forced_solver_failure_takes_the_flagged_fallback(loaded):
    p = Params().override(mpc={"horizon": 5, "max_iter": 0}, sim={"T_total_s": 0.3})
    tr = simulate(loaded, p, RunSpec("disturbance", "mpc", 1.0, 0))
    assert tr["fallback"].all()
    assert np.all(tr["status"] & Status.MPC_FAILED) and not np.any(tr["status"] & Status.OVER_BUDGET)
    # the fallback is the CBF-QP: the same torque as the proposed method at the first step
    cbf = simulate(loaded, p, RunSpec("disturbance", "proposed", 1.0, 0), loop="python")
    np.testing.assert_allclose(tr["tau_r"][0], cbf["tau_r"][0], rtol=1e-12)


def test_over_budget_solve_falls_back(loaded):
    p = Params().override(mpc={"horizon": 5, "time_budget_s": 1e-9}, sim={"T_total_s": 0.2})
    tr = simulate(loaded, p, RunSpec("fault", "mpc", 1.0, 0))
    assert tr["fallback"].all() and np.all(tr["status"] & Status.OVER_BUDGET)


#: the stage Jacobian by the chain rule through RK4 and CasADi's SX Jacobian of the inlined
#: stage: the same derivative by different operation orders (observed <= 3e-15 relative)
STAGE_JAC_RTOL = 1e-12


@pytest.mark.parametrize("model_name, substeps", [("paper_2link", 1), ("paper_2link", 3), ("planar_3link", 1)])
def test_stage_jacobian_is_casadis_jacobian_of_the_stage(model_name, substeps, rng):
    """MultipleShooting.step_jacobian (the chain rule through RK4 of the inverse dynamics'
    derivative, cogsym.control.mpc.transcription) equals CasADi's Jacobian of step_function's
    inlined SX in (x, u) at 50 random states and inputs, and step_vjp (the adjoint through RK4)
    equals a random seed times that Jacobian."""
    from cogsym.declare.registry import model_spec

    model = build_model(model_spec(model_name))
    s = model.system
    tr = MultipleShooting(N=5, dt_s=0.05, substeps=substeps)
    F, J, V = tr.step_function(model), tr.step_jacobian(model), tr.step_vjp(model)
    x, u, a, c, f = (cs.SX.sym(k, n) for k, n in (("x", s.nx), ("u", s.nu), ("a", 1), ("c", 1), ("f", 1)))
    ref = cs.Function("ref", [x, u, a, c, f], [cs.jacobian(F(x, u, a, c, f), cs.vertcat(x, u))])
    for _ in range(50):
        args = (np.r_[rng.uniform(-2, 2, 2 * s.n), rng.uniform(0, 1, 2)], rng.uniform(-40, 40, s.nu),
                rng.uniform(0.15, 0.85), rng.uniform(0, 1), rng.uniform(0, 1))
        x_next, dF = J(*args)
        got, want = np.array(dF), np.array(ref(*args))
        err = np.max(np.abs(got - want))
        assert err <= STAGE_JAC_RTOL * max(1.0, np.max(np.abs(want))), f"{model_name}: {err:.2e}"
        assert np.array_equal(np.array(x_next), np.array(F(*args))), "step_jacobian's x_next is step_function's"
        seed = rng.uniform(-10, 10, s.nx)
        got, want = np.array(V(*args, seed)).ravel(), want.T @ seed
        err = np.max(np.abs(got - want))
        assert err <= STAGE_JAC_RTOL * max(1.0, np.max(np.abs(want))), f"{model_name} adjoint: {err:.2e}"


@pytest.mark.parametrize("form", ["dcbf", "state"])
def test_stage_jac_is_casadis_jacobian_of_the_stage_outputs(form, rng):
    """The MPC's stage_jac (x_next, the safety rows, dF/dw and the safety rows' dS/dw by the chain
    rule through x_next, cogsym.control.mpc.problem) equals the stage's x_next and safety rows and
    CasADi's SX Jacobian of them, for both safety forms, at 50 random points; its stage_vjp
    (the adjoint through RK4) is -lambda' dF/dw + mu' dS/dw of that Jacobian at random multipliers."""
    p = Params().override(mpc={"horizon": 5, "safety_form": form})
    pb = Mpc(build_model(paper_2link(p)), p, compiled=False).problem
    st = pb.stages
    x, u, prm = (cs.SX.sym(k, n) for k, n in (("x", pb.nx), ("u", pb.nu), ("p", 3 + 2 * pb.n)))
    x_next, _, safety = st.stage(x, u, prm)
    w = cs.vertcat(x, u)
    ref = cs.Function("ref", [x, u, prm], [x_next, safety, cs.jacobian(x_next, w), cs.jacobian(safety, w)])
    for _ in range(50):
        args = (np.r_[rng.uniform(-2, 2, 2 * pb.n), rng.uniform(0, 1, 2)], rng.uniform(-40, 40, pb.nu),
                np.r_[rng.uniform(0.15, 0.85), rng.uniform(0, 1, 2), rng.uniform(-2, 2, 2 * pb.n)])
        got_all, want_all = st.stage_jac(*args), ref(*args)
        assert len(got_all) == len(want_all) == 4
        for got, want in zip(got_all, want_all):
            got, want = np.array(got), np.array(want)
            err = np.max(np.abs(got - want))
            assert err <= STAGE_JAC_RTOL * max(1.0, np.max(np.abs(want))), f"{form}: {err:.2e}"
        lam, mu = rng.uniform(-10, 10, pb.nx), rng.uniform(-10, 10, pb.m)
        want = -np.array(want_all[2]).T @ lam + np.array(want_all[3]).T @ mu
        got = np.array(st.stage_vjp(*args, lam, mu)).ravel()
        err = np.max(np.abs(got - want))
        assert err <= STAGE_JAC_RTOL * max(1.0, np.max(np.abs(want))), f"{form} adjoint: {err:.2e}"


def test_transcription_and_solver_are_choices(build_dir):
    p = Params()
    model = build_model(paper_2link(p))
    mpc = Mpc(model, p, MultipleShooting(N=4, dt_s=0.02, substeps=2), solver="ipopt", compiled=False)
    assert mpc.N == 4 and mpc.solver_name == "ipopt"
    x = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8])
    sol = mpc.solve(x, 0.5, 0.3, 0.0, np.tile([[0.6], [0.3], [0.0], [0.0]], (1, 5)))
    assert sol.ok and sol.u.shape == (3,)
    with pytest.raises(ParameterError, match="mpc.solver"):
        Mpc(model, p, solver="snopt", compiled=False)
    with pytest.raises(ParameterError, match="loop python"):
        simulate(load(paper_2link(p), build_dir=build_dir), p, RunSpec("fault", "mpc", 1.0, 0), loop="compiled")


def test_compare_writes_table_and_figures(tmp_path, build_dir):
    p = Params().override(sim={"T_total_s": 0.3})
    res = run_compare(p, tmp_path, horizons=(5,), build_dir=build_dir, scenarios=("fault",), log=lambda *_: None)
    methods = [r["method"] for r in res["rows"]]
    assert methods == ["cbf-qp", "cbf-qp (compiled step)", "mpc N=5", "mpc-rti N=5"]
    for name in ("compare.md", "compare.csv", "figures/compare_paths.png", "figures/compare_time.png"):
        assert (tmp_path / name).is_file(), name
    assert all(r["t_median_us"] > 0 for r in res["rows"])
    assert all(r["safety"] == safety_verdict(r) for r in res["rows"])
    assert "safety" in (tmp_path / "compare.md").read_text().splitlines()[0]


class _Steps(dict):
    """The arrays of a trajectory that fallback_causes reads."""

    arrays = property(lambda self: self)


def test_fallbacks_are_counted_by_cause_and_a_run_saved_by_them_is_not_its_own():
    S = Status
    status = np.array([S.OK, S.FALLBACK | S.OVER_BUDGET, S.FALLBACK | S.MPC_FAILED,
                       S.FALLBACK | S.OVER_BUDGET | S.COLD_RESTART, S.COLD_RESTART, S.MARGIN_UNMET])
    tr = _Steps(status=status, fallback=(status & S.FALLBACK) != 0)
    assert fallback_causes(tr) == {"fallbacks_over_budget": 2, "fallbacks_failed": 1}
    m = {"hard_violations": 0, "hard_violations_substep": 0, "fallback_steps": 0}
    assert safety_verdict(m) == "held"
    assert safety_verdict(m | {"fallback_steps": 3}) == "held with 3 fallbacks"
    assert safety_verdict(m | {"fallback_steps": 3, "hard_violations_substep": 1}) == "violated"


@pytest.fixture
def rng():
    return np.random.default_rng(17)


def test_build_py_builds_and_checks_the_mpc_oracle(tmp_path, capsys):
    args = ["--build-dir", str(tmp_path), "--model", "paper_2link", "--mpc"]
    assert buildtool.main(["--check", *args]) == 1
    out = capsys.readouterr().out
    assert "paper_2link_mpc_fatrop_N20-" in out and "MISSING" in out
    assert buildtool.main(args) == 0
    assert "paper_2link_mpc_fatrop_N20-" in capsys.readouterr().out
    assert buildtool.main(["--check", *args]) == 0
    assert "MISSING" not in capsys.readouterr().out
    # the simulator's MPC (default parameters) reuses that build
    mpc = Mpc(build_model(paper_2link()), Params(), build_dir=tmp_path)
    assert mpc.library.reused


def test_failed_warm_start_restarts_cold(build_dir):
    # 8 iterations: enough for the cold start at this state (7), not from the bad warm start
    p = Params().override(mpc={"horizon": 5, "max_iter": 8})
    mpc = Mpc(build_model(paper_2link(p)), p, build_dir=build_dir)
    x, ref = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8]), np.tile([[0.6], [0.3], [0.0], [0.0]], (1, 6))
    cold = mpc.solve(x, 0.5, 0.3, 0.0, ref)  # no previous solution: a cold start
    assert cold.ok and not cold.cold_restart
    # a far-off previous solution, though not so far that the start check skips it
    # (test_unusable_starts_are_skipped_not_solved)
    mpc.set_warm_start(np.full_like(mpc.warm_start, 100.0))
    sol = mpc.solve(x, 0.5, 0.3, 0.0, ref)
    assert sol.ok and sol.cold_restart and sol.message.startswith("cold restart: ") and sol.iterations > 8, sol
    np.testing.assert_allclose(sol.u, cold.u, rtol=1e-12, atol=1e-12)


UNUSABLE_STARTS = """
import numpy as np
from cogsym.symbolic.model import build_model
from cogsym.control.mpc.solver import Mpc
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
p = Params().override(mpc={"horizon": 5})
mpc = Mpc(build_model(paper_2link(p)), p, build_dir=BUILD_DIR)
x, ref = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8]), np.tile([[0.6], [0.3], [0.0], [0.0]], (1, 6))
assert mpc.solve(x, 0.5, 0.3, 0.0, ref).ok
for bad in (1e4, np.nan):  # previous solutions from which fatrop stalls (1e4) or cannot start
    mpc.set_warm_start(np.full_like(mpc.warm_start, bad))
    sol = mpc.solve(x, 0.5, 0.3, 0.0, ref)
    assert sol.ok and sol.message.startswith("cold restart: "), sol
wild = np.array([0.6, 0.3, 1e4, -1e4, 0.85, 0.8])  # a state whose predicted motion blows up
sol = mpc.solve(wild, 0.5, 0.3, 0.0, ref)
assert not sol.ok and "unusable start" in sol.message, sol
print("OK")
"""


def test_unusable_starts_are_skipped_not_solved(build_dir):
    """Starts that violate the dynamics wildly never reach fatrop, which can stall on them
    inside an iteration without returning: run in a child process so a regression fails
    here on the timeout instead of hanging the suite."""
    import subprocess
    import sys

    code = UNUSABLE_STARTS.replace("BUILD_DIR", repr(str(build_dir)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("OK"), out.stdout + out.stderr


#: the Gauss-Newton and the exact solver stop at the same KKT point within mpc.tol = 1e-6 of the
#: NLP's optimality conditions; the inputs they return (torques of tens of N m) agree to that
#: tolerance's order relative to the largest torque
GN_SOLVE_RTOL = 1e-4


def test_gauss_newton_hessian_is_the_costs_and_finds_the_same_optimum(build_dir, rng):
    """mpc.hessian = "gauss-newton": the compiled Hessian of the Lagrangian is the costs' alone
    (CasADi's exact one at lam_g = 0, not at lam_g != 0), and a solve reaches the exact one's optimum."""
    exact_p = Params().override(mpc={"horizon": 5})
    gn_p = exact_p.override(mpc={"hessian": "gauss-newton"})
    gn = Mpc(build_model(paper_2link(gn_p)), gn_p, build_dir=build_dir)
    exact = Mpc(build_model(paper_2link(exact_p)), exact_p, build_dir=build_dir)
    assert gn.library.tag != exact.library.tag
    compiled, casadi_ad = gn.solver.get_function("nlp_hess_l"), exact.reference.get_function("nlp_hess_l")
    nx, nu, N = gn.nx, gn.nu, gn.N
    for lam_scale, same in ((0.0, True), (1.0, False)):
        stage = [np.concatenate([rng.uniform(-3, 3, 4), rng.uniform(0, 1, 2), rng.uniform(-50, 50, nu)]) for _ in range(N)]
        values = {"x": np.concatenate([*stage, rng.uniform(-3, 3, nx)]),
                  "p": np.concatenate([[0.5, 0.3, 0.0], rng.uniform(-2, 2, 4 * (N + 1))]),
                  "lam_f": 1.0, "lam_g": lam_scale * rng.uniform(-10, 10, gn.lbg.size)}
        args = [values[i] for i in casadi_ad.name_in()]
        out = casadi_ad.name_out().index("hess_gamma_x_x")
        a, b = (np.array(cs.densify(f.call(args)[out])) for f in (compiled, casadi_ad))
        err = np.max(np.abs(a - b))
        assert (err <= ORACLE_RTOL * max(1.0, np.max(np.abs(b)))) == same, f"lam_g x {lam_scale}: {err:.2e}"
    x, ref = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8]), np.tile([[0.6], [0.3], [0.0], [0.0]], (1, N + 1))
    g, e = (m.solve(x, 0.5, 0.3, 0.0, ref) for m in (gn, exact))
    assert g.ok and e.ok
    assert np.max(np.abs(g.u - e.u)) <= GN_SOLVE_RTOL * max(1.0, np.max(np.abs(e.u)))


@pytest.mark.parametrize("qp_solver", ["qrqp", "riccati"])
def test_rti_iterated_at_one_state_reaches_the_converged_mpc(build_dir, qp_solver):
    """The RTI's QP is the Gauss-Newton linearisation of the converged MPC's NLP: iterated at one state
    (no shift) it reaches the NLP's solution, and each QP answer meets its linearised constraints;
    by CasADi's sparse active set and by cogsym's stage-wise interior point alike."""
    p = Params().override(mpc={"horizon": 8})
    model = build_model(paper_2link(p))
    x = np.array([0.6, 0.3, 0.0, 0.0, 0.85, 0.8])
    ref = np.tile([[0.7], [0.2], [0.0], [0.0]], (1, 9))
    converged = Mpc(model, p, compiled=False).solve(x, 0.5, 0.3, 0.0, ref)
    rti = RtiMpc(model, p, qp_solver=qp_solver, build_dir=build_dir)
    first = rti.solve(x, 0.5, 0.3, 0.0, ref)
    assert first.ok and first.iterations == 1
    for _ in range(30):
        sol = rti.solve(x, 0.5, 0.3, 0.0, ref, shift=False)
        assert sol.ok, sol.message
    assert converged.ok
    scale = max(1.0, float(np.max(np.abs(converged.u))))
    # the NLP is solved to mpc.tol = 1e-6 (its KKT residual), which leaves its u off the exact optimum by
    # O(tol) of the scale; the iterates settle below 1e-7 of it, where the first is 1.6e-2 away
    assert np.max(np.abs(sol.u - converged.u)) <= RTI_CONVERGED_RTOL * scale, (sol.u, converged.u)
    assert np.max(np.abs(first.u - converged.u)) > np.max(np.abs(sol.u - converged.u)), "iterating improves it"
    assert rti.violation(rti.warm_start, 0.5, 0.3, 0.0, ref) <= 1e-6


def test_rti_refuses_an_unknown_qp_solver_and_runs_in_closed_loop(build_dir):
    p = Params()
    with pytest.raises(ParameterError, match="mpc.rti_qp_solver"):
        RtiMpc(build_model(paper_2link(p)), p, qp_solver="hpipm", build_dir=build_dir)
    q = own_budget(p.override(sim={"T_total_s": 3.0}))
    tr = simulate(load(paper_2link(q), build_dir=build_dir), q, RunSpec("fault", "mpc-rti", 1.0, 0, human="worst-case"),
                  loop="python")
    assert tr.meta["mpc_solver"] == "riccati" and tr.meta["mpc_horizon"] == 20
    assert_safe_on_its_own(tr)


def test_the_riccati_rti_takes_the_same_steps_as_qrqps_in_closed_loop(build_dir):
    """Along a closed-loop run of the RTI, the stage-wise interior point and qrqp, linearised at the
    same points, solve every QP and return the same step (the same strictly convex QP)."""
    p = Params().override(mpc={"horizon": 10})
    loaded = load(paper_2link(p), build_dir=build_dir)
    q = own_budget(p.override(sim={"T_total_s": 1.0}))
    tr = simulate(loaded, q, RunSpec("fault", "mpc-rti", 1.0, 0, human="worst-case"), loop="python")
    a, b = (RtiMpc(loaded.model, q, qp_solver=s, build_dir=build_dir) for s in ("qrqp", "riccati"))
    ref = reference_for(loaded.with_settings(q), np.arange(len(tr["t"]) + 11 * 10) * q.sim.dt_s)
    worst = 0.0
    for k in range(0, len(tr["t"]), 10):
        inp = tr.step_inputs(k)
        args = (inp.x, inp.alpha, inp.c_task, inp.f_int, horizon_reference(ref, k, 10, 10))
        w_bar, P = b.linearisation_point(inp.x), b.problem.parameters(*args[1:])
        bounds = b.problem.bounds(inp.x, inp.alpha)
        b.kernel.threads = 2  # the stages' second half on its own thread: the same numbers, bit for bit
        threaded = b.kernel.step(w_bar, P, *bounds)
        b.kernel.threads = 1
        assert np.array_equal(threaded[0], b.kernel.step(w_bar, P, *bounds)[0])
        ra, rb = a.solve(*args), b.solve(*args)
        assert ra.ok and rb.ok, (k, ra.message, rb.message)
        worst = max(worst, float(np.max(np.abs(ra.u - rb.u))))
        b.set_warm_start(a.warm_start)  # the next step linearises at the same point for both
    # qrqp stops at its active set's exact solution, the interior point at KKT residuals <= 1e-10,
    # which the Hessian's smallest weights (1e-6) turn into up to 1e-4 of u: 4e-6 N m measured
    assert worst <= 1e-4, worst


def test_the_rti_input_is_filtered_by_the_cbf_rows_with_their_margins(build_dir):
    """``mpc.safety_filter = "rti"`` (the default): a solved real-time iteration's input is replaced by the
    input nearest it that meets every hard row with its margins; ``"none"`` applies it as it is. Stepped on
    the same inputs, the two controllers' iterations are the same: the filtered step logs the RTI's input as
    its u_nom, meets every hard row with its margins, and moves the input exactly where the RTI's misses them."""
    from cogsym.control.base import StepInputs
    from cogsym.control.mpc.controller import MpcController
    from cogsym.sim.references import reference_for

    q = own_budget(Params().override(sim={"T_total_s": 4.0}, mpc={"horizon": 10}))  # the filter acts from 3.5 s
    loaded = load(paper_2link(q), build_dir=build_dir)
    tr = simulate(loaded, q, RunSpec("disturbance", "mpc-rti", 1.0, 0, human="worst-case"), loop="python")
    steps = len(tr["t"])
    ref = reference_for(loaded, np.arange(steps + q.mpc.horizon + 1) * q.sim.dt_s)
    filtered = MpcController(loaded, reference=ref, tau_h_max=1.0, rti=True)
    plain = MpcController(loaded, q.override(mpc={"safety_filter": "none"}), reference=ref, tau_h_max=1.0, rti=True)
    assert filtered.filtered and not plain.filtered
    hard = np.array([d.barrier.hard for d in loaded.model.derived])
    unguarded = Status.MARGIN_UNMET | Status.HARD_RELAXED | Status.FALLBACK
    moved = solved = 0
    for k in range(steps):
        x = np.concatenate([tr["q"][k], tr["qd"][k], [tr["A"][k], tr["T"][k]]])
        inp = StepInputs(x, float(tr["alpha"][k]), float(tr["c_task"][k]), float(tr["f_int"][k]),
                         bool(tr["disturbed"][k]), tr["q_d"][k], tr["qd_d"][k], tr["qdd_d"][k], k=k)
        rf, rn = filtered.step(inp), plain.step(inp)
        if rf.status & Status.FALLBACK and not rf.status & Status.MPC_FAILED:
            raise AssertionError(f"step {k}: the filter braked ({rf.status!r})")
        if rn.status & Status.FALLBACK:  # the RTI failed: both steps are the CBF-QP's own
            continue
        solved += 1
        np.testing.assert_array_equal(rf.u_nom, rn.u)
        assert not rf.status & unguarded, (k, rf.status)
        _, A, b, _, _ = filtered.cbf.evaluate(inp)  # the rows as declared (a step logs its binding cuts)

        def short(u):  # how far each hard row is from b - A u >= nu(u), relative to its size
            nu_sd, nu_unc = filtered.cbf.margins(u)
            return ((A @ u - b + nu_sd + nu_unc) / (1.0 + np.abs(b) + np.abs(A) @ np.abs(u)))[hard]

        assert np.all(short(rf.u) <= 1e-8), (k, short(rf.u))  # MARGIN_RTOL of the step's own check, 1e-9
        if np.max(np.abs(rf.u - rn.u)) > 1e-9 * (1.0 + np.max(np.abs(rn.u))):
            moved += 1
            assert np.max(short(rn.u)) > 0, f"step {k}: the filter moved an input that met its rows"
    assert solved > steps // 2 and moved > 0, (solved, moved)


def test_the_exported_rti_takes_the_python_rtis_steps(build_dir, tmp_path):
    """The export's real-time iteration (cogsym.control.mpc.rti_export: its C driver, the generated stage data
    and the stage-wise QP, compiled with -Wall -Wextra -Werror into one library) against RtiMpc with the same QP,
    along a closed-loop run of the RTI: each from the same state with its own warm start (the C one starts
    from its own answers), shifted by a stage at every other sample, the same input. Then a state that is
    not finite is reported, not looped on, and the next finite state solves again (from a cold start)."""
    import ctypes
    import subprocess

    from cogsym import export
    from cogsym.control.mpc.rti_export import rti_files

    p = Params().override(mpc={"horizon": 10})
    loaded = load(paper_2link(p), build_dir=build_dir)
    q = own_budget(p.override(sim={"T_total_s": 1.0}))
    tr = simulate(loaded, q, RunSpec("fault", "mpc-rti", 1.0, 0, human="worst-case"), loop="python")
    model = loaded.model
    where = export(model, tmp_path / "paper_2link")
    for name, text in rti_files(model).items():
        (where / name).write_text(text)
    sources = ["paper_2link_step.c", "paper_2link_casadi.c", "paper_2link_rti.c", "paper_2link_rti_data_casadi.c",
               "cogsym_ocp_qp.c"]
    subprocess.run(["cc", "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC", "-o", "librti.so",
                    *sources, "-lm", "-lpthread"], cwd=where, check=True, capture_output=True, text=True)
    lib = ctypes.CDLL(str(where / "librti.so"))
    dp, d = ctypes.POINTER(ctypes.c_double), ctypes.c_double
    lib.paper_2link_rti_solve.argtypes = [dp, d, d, d, dp, ctypes.c_int, dp]
    assert lib.paper_2link_rti_init() == 0
    rti = RtiMpc(model, q, qp_solver="riccati", build_dir=build_dir)
    ref = reference_for(loaded.with_settings(q), np.arange(len(tr["t"]) + 11 * 10) * q.sim.dt_s)
    ptr = lambda a: a.ctypes.data_as(dp)  # noqa: E731
    u_c = np.zeros(model.system.nu)
    worst = 0.0
    for k in range(len(tr["t"])):
        inp = tr.step_inputs(k)
        r = np.ascontiguousarray(horizon_reference(ref, k, 10, 10), dtype=float)
        x = np.ascontiguousarray(inp.x, dtype=float)
        shift = k % 2 == 0
        sol = rti.solve(x, inp.alpha, inp.c_task, inp.f_int, r, shift=shift)
        code = lib.paper_2link_rti_solve(ptr(x), inp.alpha, inp.c_task, inp.f_int, ptr(r.ravel(order="F")), int(shift),
                                         ptr(u_c))
        assert sol.ok and code == 0, (k, sol.message, code)
        worst = max(worst, float(np.max(np.abs(u_c - sol.u)) / max(1.0, float(np.max(np.abs(sol.u))))))
    # the same QPs from the same points, compiled apart (-O1 here, the solver at -O3 there): a compiler may
    # reorder the interior point's sums, which its stopping tolerance 1e-10 bounds
    assert worst <= 1e-9, worst
    x_bad = np.full(model.system.nx, np.nan)
    assert lib.paper_2link_rti_solve(ptr(x_bad), 0.5, 0.5, 0.0, ptr(r.ravel(order="F")), 1, ptr(u_c)) != 0
    assert lib.paper_2link_rti_solve(ptr(x), inp.alpha, inp.c_task, inp.f_int, ptr(r.ravel(order="F")), 1, ptr(u_c)) == 0
    rti.solve(x_bad, 0.5, 0.5, 0.0, r)
    assert rti.warm_start is None and rti.solve(x, inp.alpha, inp.c_task, inp.f_int, r).ok
