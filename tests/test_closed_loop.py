"""The closed loop of Section 4: safety, invariants, QP optimality, determinism, files."""

import itertools
import json
import math

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.control.base import StepInputs
from cogsym.status import Status
from cogsym.control.cbf_qp import CbfQpController
from cogsym.control.fast import FastStep
from cogsym.control.qp import CbfQp, QpSolution
from cogsym.declare.barriers import relaxation_levels
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ControlError, ParameterError
from cogsym.sim.humans import human_series
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import REQUIRED, read
from cogsym.study.paper import TABLE2_TAU

SEEDS = range(20)
# clarabel's default tolerances (gap 1e-8, feasibility 1e-8) on a problem whose
# inputs are O(100) N m: the KKT residuals and the distance to the exact optimum
# stay below 1e-6 relative to max(1, ||u_nom||).
KKT_TOL = 1e-6
AGREE_TOL = 1e-6


@pytest.fixture(scope="module")
def loaded(build_dir):
    return load(paper_2link(), build_dir=build_dir)


# The compiled loop runs every seed; the Python (clarabel) loop, ~7 s a run, runs one seed at the
# largest bound in the default test run and all 20 at every bound under `python -m pytest -m slow`.
# The two loops are held to each other step by step in tests/test_fastloop.py.
#: the model error the box tests' controller declares (the +-30 % of tests/test_worst_case.py's matrix)
#: and the plants drawn inside it per case: the four corners, then uniform draws
BOX_MASSES_REL = 0.3
BOX_SEEDS = 12
LOOP_SEEDS = [("compiled", SEEDS), pytest.param("python", SEEDS, marks=pytest.mark.slow, id="python-every-seed")]
SCENARIO_METHODS = list(itertools.product(("disturbance", "fault"), ("proposed", "fixed-weight")))


def _assert_safe_and_invariant(tr, where: str, tau: float, eps: float) -> None:
    """Every hard barrier >= 0 at every sample and at every sub-step of every hold (the plant's RK4
    sub-steps, ``h_substep_min``), the authority and the states A, T in their sets, no fallback, and
    the human inside its bound."""
    hard = tr.hard
    assert np.all(tr["h"][:, hard] >= 0.0), f"{where}: min hard h = {tr['h'][:, hard].min():.3e}"
    sub = tr["h_substep_min"][:, hard]
    assert np.all(sub >= 0.0), (f"{where}: min hard h between samples = {sub.min():.3e} "
                                f"({int(np.sum(np.any(sub < 0, axis=1)))} holds)")
    assert np.all((tr["alpha"] >= eps) & (tr["alpha"] <= 1 - eps)), where
    assert np.all((tr["A"] >= 0) & (tr["A"] <= 1) & (tr["T"] >= 0) & (tr["T"] <= 1)), where
    assert not tr["fallback"].any(), f"{where}: {tr['fallback'].sum()} fallback steps"
    assert np.all(np.linalg.norm(tr["tau_h"], axis=1) <= tau * (1 + 1e-12)), where


@pytest.mark.parametrize("loop, seeds", LOOP_SEEDS)
@pytest.mark.parametrize("scenario, method", SCENARIO_METHODS)
@pytest.mark.parametrize("tau", TABLE2_TAU)
@pytest.mark.parametrize("human", ("sine", "worst-case"))
def test_safe_and_invariant_for_every_seed(loaded, scenario, method, tau, loop, seeds, human):
    p = Params()
    # the worst-case human is state feedback and the scenarios draw nothing: its runs do not depend on the seed
    for seed in seeds if human == "sine" else seeds[:1]:
        tr = simulate(loaded, p, RunSpec(scenario, method, tau, seed, human=human), loop=loop)
        assert tr.meta["loop"] == loop and tr.meta["human"] == human
        _assert_safe_and_invariant(tr, f"{scenario}/{method}/tau={tau}/seed={seed}/{human}/{loop}", tau,
                                   p.authority.eps)


@pytest.fixture(scope="module")
def boxed(build_dir):
    """The paper's arm with a controller that declares BOX_MASSES_REL."""
    p = Params().override(uncertainty={"masses_rel": BOX_MASSES_REL})
    return load(paper_2link(p), build_dir=build_dir), p


@pytest.mark.parametrize("scenario, method", SCENARIO_METHODS)
@pytest.mark.parametrize("tau", TABLE2_TAU)
@pytest.mark.parametrize("human", ("sine", "worst-case"))
def test_safe_and_invariant_on_plants_inside_the_declared_box(boxed, scenario, method, tau, human):
    """A plant other than the model: link masses drawn inside the box the controller declares (one
    draw per seed, its corners included through the first seeds), under the paper's human and the
    worst-case one."""
    loaded, p = boxed
    r = p.uncertainty.masses_rel
    rng = np.random.default_rng(2026)
    corners = [(1 - r, 1 - r), (1 - r, 1 + r), (1 + r, 1 - r), (1 + r, 1 + r)]
    scales = corners + [tuple(rng.uniform(1 - r, 1 + r, 2)) for _ in range(BOX_SEEDS - len(corners))]
    for seed, scale in enumerate(scales):
        tr = simulate(loaded, p, RunSpec(scenario, method, tau, seed, human=human, mass_scale=scale), loop="compiled")
        assert tr.meta["loop"] == "compiled"
        _assert_safe_and_invariant(tr, f"{scenario}/{method}/tau={tau}/seed={seed}/{human}/masses x{scale}", tau,
                                   p.authority.eps)


@pytest.mark.parametrize("scenario, method", SCENARIO_METHODS)
def test_python_loop_safe_and_invariant_at_the_largest_bound(loaded, scenario, method):
    p, tau = Params(), max(TABLE2_TAU)
    tr = simulate(loaded, p, RunSpec(scenario, method, tau, SEEDS[0]), loop="python")
    assert tr.meta["loop"] == "python"
    _assert_safe_and_invariant(tr, f"{scenario}/{method}/tau={tau}/seed={SEEDS[0]}/python", tau, p.authority.eps)


@pytest.mark.parametrize("scenario", ("disturbance", "fault"))
def test_no_cbf_enters_the_obstacle(loaded, scenario):
    for seed in range(3):
        tr = simulate(loaded, Params(), RunSpec(scenario, "no-cbf", 1.0, seed), loop="python")
        assert np.sum(tr["h_obs"] < 0) > 50 and tr["h_obs"].min() < -0.05


def test_human_torque_is_bounded_smooth_and_seeded():
    p = Params()
    t = np.arange(3000) * 0.01
    a = human_series("sine", p, t, 2, 1.0, seed=5)
    assert np.max(np.linalg.norm(a, axis=1)) == pytest.approx(1.0, rel=1e-12)
    assert np.max(np.abs(np.diff(a, axis=0))) < 0.1, "a smooth signal moves little in 10 ms"
    assert np.array_equal(a, human_series("sine", p, t, 2, 1.0, seed=5))
    assert not np.array_equal(a, human_series("sine", p, t, 2, 1.0, seed=6))


# ---------------------------------------------------------------- the QP against its optimality conditions
def _enumerate_qp(H, c, G, h):
    """Exact solution of min 1/2 z'Hz + c'z s.t. Gz <= h (H > 0) by trying every active set."""
    best, best_obj = None, math.inf
    n = len(c)
    for k in range(0, min(n, len(h)) + 1):
        for S in itertools.combinations(range(len(h)), k):
            S = list(S)
            K = np.block([[H, G[S].T], [G[S], np.zeros((k, k))]])
            try:
                sol = np.linalg.solve(K, np.concatenate([-c, h[S]]))
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:n], sol[n:]
            if np.all(lam >= -1e-9) and np.all(G @ z <= h + 1e-9):
                obj = 0.5 * z @ H @ z + c @ z
                if obj < best_obj:
                    best, best_obj = z, obj
    return best


def _reference_qp(A, b, u_nom, rho, hard, tau_max=math.inf):
    """(24) with the hard rows as constraints: a hard row's slack enters no row, so it is 0."""
    m, nu = A.shape
    H = 2 * np.diag(np.concatenate([np.ones(nu), rho]))
    c = np.concatenate([-2 * u_nom, np.zeros(m)])
    G = [np.hstack([A, -np.diag(~hard * 1.0)]), np.hstack([np.zeros((m, nu)), -np.eye(m)])]
    h = [b, np.zeros(m)]
    if math.isfinite(tau_max):
        box = np.hstack([np.eye(nu - 1, nu), np.zeros((nu - 1, m))])
        G += [box, -box]
        h += [np.full(nu - 1, tau_max)] * 2
    z = _enumerate_qp(H, c, np.vstack(G), np.concatenate(h))
    return z[:nu], z[nu:]


def test_qp_solutions_meet_kkt_and_agree_with_an_independent_solver(build_dir):
    # the paper's rows alone, so that each logged step is one solve of its logged rows (with the
    # sampled-data margin a step may add margin rows; tests/test_worst_case.py holds those)
    p = Params().override(safety={"sampled_data_margin": False})
    model = load(paper_2link(p), build_dir=build_dir)
    tr = simulate(model, p, RunSpec("disturbance", "proposed", 1.0, 0), loop="python")
    barriers = [d.barrier for d in model.model.derived]
    rho = np.array([b.slack_weight for b in barriers])
    hard = tr.hard
    qp = CbfQp(3, 2, rho, levels=relaxation_levels(barriers))
    active = np.flatnonzero(tr["residual"][:, 0] > -1e-9)
    assert active.size > 20, "the scenario must activate the obstacle row"
    assert np.all(tr["slack"][:, hard] == 0.0), "a hard row is a constraint: no slack while feasible"
    steps = np.unique(np.concatenate([active[:: max(1, active.size // 40)], np.arange(0, 3000, 75)]))
    for k in steps:
        A, b, u_nom = tr["rows_A"][k], tr["rows_b"][k], tr["u_nom"][k]
        scale = max(1.0, np.linalg.norm(u_nom))
        sol = qp.solve(A, b, u_nom)
        assert sol.ok
        np.testing.assert_array_equal(sol.u, tr["tau_r"][k].tolist() + [tr["u_A"][k]])  # the logged step is this solve
        lam = sol.duals[: len(rho)]
        g = A @ sol.u - sol.s - b
        assert np.all(lam >= -KKT_TOL * scale), f"step {k}: dual infeasible {lam}"
        assert np.all(g <= KKT_TOL * scale), f"step {k}: primal infeasible {g}"
        assert np.max(np.abs(lam * g)) <= KKT_TOL * scale**2, f"step {k}: complementarity"
        stat_u = 2 * (sol.u - u_nom) + A.T @ lam
        stat_s = (2 * rho * sol.s - lam)[~hard]
        assert np.max(np.abs(stat_u)) <= KKT_TOL * scale and np.max(np.abs(stat_s)) <= KKT_TOL * scale, f"step {k}"
        u_ref, s_ref = _reference_qp(A, b, u_nom, rho, hard)
        assert np.max(np.abs(sol.u - u_ref)) <= AGREE_TOL * scale, f"step {k}: {sol.u} vs {u_ref}"
        assert np.max(np.abs(sol.s - s_ref)) <= AGREE_TOL * scale, f"step {k}: {sol.s} vs {s_ref}"


def test_linear_penalty_and_torque_box(build_dir):
    """The exact (linear) penalty keeps hard slacks at zero; the box bounds tau_r."""
    p = Params().override(control={"slack_penalty": "linear", "tau_r_max_Nm": 60.0})
    model = load(paper_2link(p), build_dir=build_dir)
    tr = simulate(model, p, RunSpec("disturbance", "proposed", 1.0, 0))
    assert tr.meta["loop"] == "python"  # the compiled step implements the quadratic penalty only
    assert np.max(np.abs(tr["tau_r"])) <= 60.0 * (1 + 1e-7)
    assert np.max(np.abs(tr["tau_r"])) > 55.0, "the box must be active somewhere for this test to mean anything"
    assert np.all(tr["h_obs"] >= 0)
    assert tr["slack"][:, 0].max() < 1e-6, "rho_obs exceeds the multiplier: the exact penalty gives s_obs = 0"
    k = int(np.argmax(np.abs(tr["tau_r"]).max(axis=1)))
    rho = np.array([d.barrier.slack_weight for d in model.model.derived])
    qp = CbfQp(3, 2, rho, penalty="linear", tau_r_max=60.0)
    sol = qp.solve(tr["rows_A"][k], tr["rows_b"][k], tr["u_nom"][k])
    assert sol.ok and np.all(np.abs(sol.u[:2]) <= 60.0 * (1 + 1e-7))


def test_qp_rejects_bad_configuration():
    with pytest.raises(ParameterError, match="slack_penalty"):
        CbfQp(3, 2, [1.0], penalty="cubic")
    with pytest.raises(ParameterError, match="slack weights"):
        CbfQp(3, 2, [1.0, -1.0])


# ---------------------------------------------------------------- failures are never silent
def test_solver_failure_takes_the_flagged_fallback(loaded, monkeypatch):
    p = Params()
    ctrl = CbfQpController(loaded, p, tau_h_max=1.0)
    failed = QpSolution(np.full(3, np.nan), np.full(3, np.nan), "NumericalError", 7, 1e-4, np.zeros(3), False)
    monkeypatch.setattr(ctrl.qp, "solve", lambda A, b, u, extra=None, tau_r_max=None: failed)
    x = np.array([0.3, 0.5, 0.4, -0.2, 0.8, 0.7])
    rep = ctrl.step(StepInputs(x, 0.4, 0.0, 0.0, False, x[:2], np.zeros(2), np.zeros(2)))
    assert rep.fallback and rep.message == "NumericalError" and np.all(np.isfinite(rep.u))
    assert rep.status == Status.QP_NOT_CONVERGED | Status.FALLBACK
    brake = loaded["nominal"](x=x, alpha=0.4, q_d=x[:2], qd_d=np.zeros(2), qdd_d=np.zeros(2))["tau_r_nom"]
    np.testing.assert_allclose(rep.u[:2], brake)
    with pytest.raises(ControlError, match="x = .* is not finite"):
        ctrl.step(StepInputs(np.full(6, np.nan), 0.4, 0.0, 0.0, False, x[:2], np.zeros(2), np.zeros(2)))


def test_fallback_steps_are_logged_in_the_trajectory(loaded, monkeypatch):
    calls = {"n": 0}
    real = CbfQp.solve

    def flaky(self, A, b, u, extra=None, tau_r_max=None):
        calls["n"] += 1
        sol = real(self, A, b, u, extra, tau_r_max)
        return sol if calls["n"] % 100 else QpSolution(sol.u, sol.s, "MaxIterations", 50, 0.0, sol.duals, False)

    monkeypatch.setattr(CbfQp, "solve", flaky)
    p = Params().override(sim={"T_total_s": 3.0})
    tr = simulate(loaded, p, RunSpec("disturbance", "proposed", 1.0, 0), loop="python")
    assert tr["fallback"].sum() == 3 and set(tr["qp_status"][tr["fallback"]]) == {"qp_not_converged+fallback: MaxIterations"}


# ---------------------------------------------------------------- determinism and files
def test_same_seed_same_trajectory(loaded):
    p = Params().override(sim={"T_total_s": 5.0})
    a = simulate(loaded, p, RunSpec("fault", "proposed", 0.5, 3), loop="python")
    b = simulate(loaded, p, RunSpec("fault", "proposed", 0.5, 3), loop="python")
    for k in a.arrays:
        if k != "solve_time_s":  # wall clock, not state
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = simulate(loaded, p, RunSpec("fault", "proposed", 0.5, 4), loop="python")
    assert not np.array_equal(a["tau_h"], c["tau_h"])
    d = simulate(loaded, p, RunSpec("fault", "proposed", 0.5, 3), loop="compiled")
    e = simulate(loaded, p, RunSpec("fault", "proposed", 0.5, 3), loop="compiled")
    for k in d.arrays:
        np.testing.assert_array_equal(d[k], e[k], err_msg=k)


@pytest.mark.parametrize("suffix", (".npz", ".csv"))
def test_trajectory_file_reads_back(loaded, tmp_path, suffix):
    p = Params().override(sim={"T_total_s": 1.0})
    tr = simulate(loaded, p, RunSpec("disturbance", "fixed-weight", 1.0, 1), loop="python")
    assert set(REQUIRED) <= set(tr.arrays)
    assert tr["slack"].shape == (100, len(loaded.model.barrier_names))
    back = read(tr.write(tmp_path / f"run{suffix}", full=True))  # a kept .npz: tests/test_view.py
    assert back.meta == json.loads(json.dumps(tr.meta))  # tuples come back as lists
    assert back.meta["params"]["arm"]["masses_kg"] == [1.0, 0.5]
    assert set(back.arrays) == set(tr.arrays)
    for k in tr.arrays:
        assert back[k].dtype == tr[k].dtype, k
        np.testing.assert_array_equal(back[k], tr[k], err_msg=k)


def test_a_setting_that_changes_the_build_is_refused_naming_it_and_the_rebuild(loaded):
    p = Params().override(control={"Kp": 50.0})
    for call, where in ((lambda: simulate(loaded, p, RunSpec("disturbance", "proposed", 1.0, 0)), "simulate"),
                        (lambda: CbfQpController(loaded, p), "CbfQpController"),
                        (lambda: FastStep(loaded, p), "FastStep"),
                        (lambda: loaded.with_settings(p), "")):
        with pytest.raises(ParameterError) as err:
            call()
        msg = str(err.value)
        assert msg.startswith(f"{where}: " if where else "control.Kp"), msg
        assert "control.Kp = 50.0 changes the build: model 'paper_2link' was built with 100.0" in msg
        assert "load(model_spec('paper_2link', params))" in msg and "--config FILE" in msg
    # the run-time half may differ, given as parameters or as Settings; the loaded model keeps its own
    short = Params().override(sim={"T_total_s": 0.1}, safety={"tau_h_max_Nm": 0.3})
    assert len(simulate(loaded, short, RunSpec("fault", "proposed", None, 0))["t"]) == 10
    tr = simulate(loaded, short.settings, RunSpec("fault", "proposed", None, 0))
    assert len(tr["t"]) == 10 and tr.meta["tau_h_max_Nm"] == 0.3
    assert loaded.params.sim.T_total_s == Params().sim.T_total_s
    assert loaded.with_settings(short.settings).params.compiled_part() == loaded.params.compiled_part()


def test_a_wrong_argument_is_a_type_error_naming_it_at_the_call(loaded):
    with pytest.raises(TypeError, match=r"FastStep: settings = 'proposed' is a str; expected cogsym.Settings"):
        FastStep(loaded, "proposed", tau_h_max=1.0, dt=0.01)
    with pytest.raises(TypeError, match=r"CbfQpController: settings = 0.5 is a float"):
        CbfQpController(loaded, 0.5)
    with pytest.raises(TypeError, match=r"simulate: settings = 'fault'"):
        simulate(loaded, "fault", RunSpec("fault", "proposed"))


def test_bad_run_specs_are_errors():
    with pytest.raises(ParameterError, match="method"):
        RunSpec("disturbance", "mpcc")
    with pytest.raises(ParameterError, match="tau_h_max"):
        RunSpec("disturbance", "proposed", -1.0)
    with pytest.raises(ParameterError, match="scenario"):
        simulate(load(paper_2link(), backend="casadi"), Params(), RunSpec("storm", "proposed", 1.0))


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_divergence_names_the_step_and_the_likely_cause(build_dir, loop):
    # the paper's rows alone: with the sampled-data margin the loop does not diverge at 50 N m
    # (it violates the velocity bound instead, which tests/test_worst_case.py reports)
    p = Params.from_dict({"sim": {"T_total_s": 3.0}, "safety": {"sampled_data_margin": False}})
    loaded = load(paper_2link(p), build_dir=build_dir)
    with pytest.raises(ControlError) as err:
        simulate(loaded, p, RunSpec(tau_h_max=50.0), loop=loop)
    msg = str(err.value)
    assert "non-finite during step" in msg and "t = " in msg and f"{loop} loop" in msg
    assert "human-torque bound 50 N m" in msg and "control.tau_r_max_Nm" in msg


def test_run_spec_checks_seed_and_human_bound():
    with pytest.raises(ParameterError, match="--seed"):
        RunSpec(seed=-5)
    with pytest.raises(ParameterError, match="--tau-h-max"):
        RunSpec(tau_h_max=1e308)
