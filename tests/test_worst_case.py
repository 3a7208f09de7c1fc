"""Safety in the worst case: the human families, the sampled-data margin, a wrong model."""

import itertools
import subprocess
import sys

import casadi as cs
import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.declare.params import Params, mass_corners
from cogsym.declare.registry import paper_2link
from cogsym.errors import ParameterError
from cogsym.sim.humans import FEEDBACK_HUMANS, HUMANS, human_series, worst_case_torque
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.status import Status
from cogsym.certify.envelope import hold_certificate, sample_operating_set
from cogsym.study.metrics import run_metrics
from cogsym.study.worst_case import CAUSE_WINDOW_S, safety_matrix, summarise, violating_while_feasible

#: the controller of the matrix: it declares the +-30% mass box; 150 N m is a torque bound an
#: arm of this size would have (the margins do not need one: the same matrix runs without)
ROBUST = {"uncertainty": {"masses_rel": 0.3}, "control": {"tau_r_max_Nm": 150.0}}
OFF = {"uncertainty": {"masses_rel": 0.0}, "control": {"tau_r_max_Nm": 150.0}, "safety": {"sampled_data_margin": False}}
#: the steps a run of the matrices may spend with its hard rows relaxed: only the proposed method at 5 N m,
#: where the human holds up to 1 - eps = 85 % authority and the obstacle and speed rows with their margins
#: cannot always both be met (1 % of a run's 3,000 steps; CHANGELOG.md has what the matrix relaxed); the
#: relaxation must still keep every barrier (asserted), and a regression that relaxes more often fails here
INFEASIBLE_CAP_STEPS = 30
BOUND_RTOL = 1e-12  # ||tau_h|| <= tau_h_max up to the rounding of a scaled unit vector


@pytest.fixture(scope="module")
def robust(build_dir):
    p = Params().override(**ROBUST)
    return load(paper_2link(p), build_dir=build_dir), p


@pytest.fixture(scope="module")
def default(build_dir):
    return load(paper_2link(), build_dir=build_dir), Params()


def test_every_series_family_respects_the_bound_and_is_seeded():
    p, t = Params(), np.arange(3000) * 0.01
    for name in HUMANS:
        if name in FEEDBACK_HUMANS:
            continue
        for tau in (0.2, 1.0, 5.0):
            a = human_series(name, p, t, 2, tau, seed=3)
            norms = np.linalg.norm(a, axis=1)
            assert a.shape == (3000, 2) and np.all(norms <= tau * (1 + BOUND_RTOL)), name
            assert norms.max() >= tau * (1 - 1e-9), f"{name} never reaches its bound"
            assert np.array_equal(a, human_series(name, p, t, 2, tau, seed=3)), name
            assert not np.array_equal(a, human_series(name, p, t, 2, tau, seed=4)), name
    bang = human_series("bang-bang", p, t, 2, 1.0, 0)
    assert np.allclose(np.linalg.norm(bang, axis=1), 1.0) and len(np.unique(bang, axis=0)) > 1
    imp = np.linalg.norm(human_series("impulse", p, t, 2, 1.0, 0), axis=1)
    assert 0 < np.mean(imp > 0) < 0.5 and np.allclose(imp[imp > 0], 1.0)
    with pytest.raises(ParameterError, match="--human"):
        RunSpec(human="adversary")


def _closed_form(loaded, tr, k):
    """The worst-case torque at sample k written out from the lie_<barrier> Functions (not from
    human_directions, which the loops use)."""
    model = loaded.model
    x = np.concatenate([tr["q"][k], tr["qd"][k], [tr["A"][k], tr["T"][k]]])
    args = dict(x=x, alpha=tr["alpha"][k], c_task=tr["c_task"][k], f_int=tr["f_int"][k], tau_h_max=tr.meta["tau_h_max_Nm"])
    Ld = np.array([np.asarray(loaded[f"lie_{name}"](**args)["LdLf_h"]).ravel() for name in model.barrier_names])
    best, tau = np.inf, np.zeros(model.system.n)
    for i, d in enumerate(model.derived):
        norm = float(np.sqrt(np.sum(Ld[i] ** 2)))
        if not d.barrier.hard or norm == 0:
            continue
        crit = (tr["delta"][k, i] - tr["residual"][k, i]) / norm
        if crit < best:
            best, tau = crit, -tr.meta["tau_h_max_Nm"] * Ld[i] / norm
    return tau


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_worst_case_torque_equals_its_closed_form(default, loop):
    loaded, _ = default
    p = Params().override(sim={"T_total_s": 4.0})
    tr = simulate(loaded, p, RunSpec("disturbance", "proposed", 1.0, 0, human="worst-case"), loop=loop)
    for k in range(0, len(tr["t"]), 7):
        np.testing.assert_allclose(tr["tau_h"][k], _closed_form(loaded, tr, k), rtol=0, atol=1e-12)
    assert np.all(np.linalg.norm(tr["tau_h"], axis=1) <= 1.0 * (1 + BOUND_RTOL))
    # and the helper the Python loop uses is the same formula
    Ld = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]])
    hard = np.array([True, True, False])
    np.testing.assert_allclose(worst_case_torque(Ld, hard, np.ones(3), np.zeros(3), 2.0), [-1.2, -1.6])


def test_both_loops_run_the_same_worst_case_human(default):
    loaded, _ = default
    p = Params().override(sim={"T_total_s": 3.0})
    run = RunSpec("fault", "fixed-weight", 1.0, 0, human="worst-case", mass_scale=(1.1, 0.9))
    a, b = (simulate(loaded, p, run, loop=loop) for loop in ("compiled", "python"))
    for key in ("tau_h", "q", "h_substep_min", "margin_sd"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-6, atol=1e-6, err_msg=key)


@pytest.mark.parametrize("scenario", ["disturbance", "fault"])
def test_the_worst_case_family_is_adversarial(default, scenario):
    loaded, p = default
    paper = Params().override(safety={"sampled_data_margin": False})
    for lp, pp in ((loaded, p), (load(paper_2link(paper), build_dir=loaded.build_dir), paper)):
        h = {human: run_metrics(simulate(lp, pp, RunSpec(scenario, "proposed", 1.0, 0, human=human)))["min_h_obs_substep"]
             for human in ("sine", "worst-case")}
        assert h["worst-case"] < h["sine"], h


def _report(label, rows):
    s = summarise(rows)
    print(f"\n{label}: {s}")
    for r in rows:
        if r.hard_violations or r.hard_violations_substep or r.infeasible:
            print(f"  {r.run.label()}: {r.hard_violations} samples, {r.hard_violations_substep} holds below 0, "
                  f"{r.infeasible} infeasible steps, min h_v {r.min_h_v_substep:.3g}")
    return s


class _Run(dict):
    """The few arrays and meta of a trajectory that violating_while_feasible reads."""

    def __init__(self, h, status, dt):
        super().__init__(h=h, h_substep_min=h, status=status)
        self.meta = {"hard": [True, False], "dt_s": dt}
        self.hard = np.array(self.meta["hard"])


def test_violating_while_feasible_counts_episodes_with_no_infeasible_step_before_them():
    """An episode of violating holds counts unless a step within it or in the CAUSE_WINDOW_S before
    it was infeasible (HARD_RELAXED, or the fallback); a soft row's violation or a step short of its
    margins counts for nothing."""
    dt, K = 0.01, 200
    w = int(round(CAUSE_WINDOW_S / dt))
    h, status = np.ones((K, 2)), np.zeros(K, int)
    h[50:55, 0] = -0.1  # episode 1 (5 holds): infeasible step w - 1 steps before it -> caused
    status[50 - (w - 1)] = Status.HARD_RELAXED
    h[120:123, 0] = -0.1  # episode 2 (3 holds): infeasible w + 5 steps before it -> counted
    status[120 - (w + 5)] = Status.HARD_RELAXED
    h[180:182, 0] = -0.1  # episode 3 (2 holds): no infeasible step near, a soft row's violation -> counted
    h[170, 1], status[175] = -1.0, Status.MARGIN_UNMET
    assert violating_while_feasible(_Run(h, status, dt)) == 3 + 2
    status[181] = Status.FALLBACK | Status.QP_NOT_CONVERGED  # a fallback inside episode 3 makes it caused too
    assert violating_while_feasible(_Run(h, status, dt)) == 3


def test_safety_matrix_in_the_compiled_loop(robust, build_dir):
    """Both scenarios x proposed, fixed-weight x every human x tau_h_max 0.2, 1, 5 x the four mass
    corners of +-30%, the controller at masses_rel = 0.3. No hard barrier goes below 0 at a sample or a
    sub-step in any run; only the proposed method at 5 N m may relax its hard rows, in at most
    INFEASIBLE_CAP_STEPS steps a run. The same matrix with the paper's rows alone violates."""
    loaded, p = robust
    rows = safety_matrix(loaded, p, scales=mass_corners(2, 0.3))
    s = _report("margins on", rows)
    assert s["runs"] == 240 and s["fallbacks"] == 0
    assert s["max_tau_h_over_bound"] <= 1 + BOUND_RTOL
    assert s["violating_samples"] == s["violating_holds"] == 0, "no hard barrier below 0 in any run, feasible or not"
    for r in rows:
        assert r.hard_violations == r.hard_violations_substep == 0, r.run.label()
        if r.run.tau_h_max < 5.0 or r.run.method == "fixed-weight":
            assert r.infeasible == 0, r.run.label()
        else:
            assert r.infeasible <= INFEASIBLE_CAP_STEPS, f"{r.run.label()}: {r.infeasible} infeasible steps"
    p_off = Params().override(**OFF)
    off = _report("margins off", safety_matrix(load(paper_2link(p_off), build_dir=build_dir), p_off,
                                                 scales=mass_corners(2, 0.3)))
    assert off["runs_violating"] > 100 and off["min_h_obs_substep"] < -0.01


def test_exact_model_matrix_holds_with_the_default_margin_and_not_without(default, build_dir):
    """On the exact model with the default margins no hard barrier goes below 0 at a sample or a
    sub-step in any run; only the proposed method at 5 N m may relax its hard rows (at most
    INFEASIBLE_CAP_STEPS steps a run). With the paper's continuous-time margin alone the obstacle is
    entered between samples."""
    loaded, p = default
    rows = safety_matrix(loaded, p, scales=[None])
    s = _report("exact model, defaults", rows)
    assert s["violating_samples"] == s["violating_holds"] == 0 and s["fallbacks"] == 0
    for r in rows:
        assert r.hard_violations == r.hard_violations_substep == 0, r.run.label()
        if r.run.tau_h_max < 5.0 or r.run.method == "fixed-weight":
            assert r.infeasible == 0, r.run.label()
        else:
            assert r.infeasible <= INFEASIBLE_CAP_STEPS, f"{r.run.label()}: {r.infeasible} infeasible steps"
    paper = Params().override(safety={"sampled_data_margin": False})
    off = _report("exact model, paper's margin alone",
                  safety_matrix(load(paper_2link(paper), build_dir=build_dir), paper, scales=[None]))
    assert off["violating_holds"] > 0 and off["min_h_obs_substep"] < 0


def test_safety_matrix_subset_in_the_python_loop(robust):
    loaded, p = robust
    # two of the compiled matrix's runs, each method and scenario once (the matrix covers the rest)
    runs = [("disturbance", "proposed", "worst-case", (0.7, 1.3)), ("fault", "fixed-weight", "bang-bang", (1.3, 0.7))]
    for scen, method, human, scale in runs:
        tr = simulate(loaded, p, RunSpec(scen, method, 1.0, 0, human=human, mass_scale=scale), loop="python")
        m = run_metrics(tr)
        assert tr.meta["loop"] == "python" and m["hard_violations"] == m["hard_violations_substep"] == 0, tr.meta
        assert not tr["fallback"].any() and m["min_h_v_substep"] > 0


def _psi_gradient(model):
    s = model.system
    return cs.Function("g", [s.x, s.alpha, s.c_task, s.f_int], [cs.vertcat(*(cs.jacobian(d.psi[-1], s.x) for d in model.derived))])


def test_uncertainty_margin_covers_the_mass_box_at_200_states(robust):
    """At 200 seeded random states and inputs, the true last-psi rate of arms sampled densely in the
    mass box (its 4 corners and 28 uniform points) under 9 human torques (0 and 8 on the bound's
    circle) never differs from the model's by more than nu_unc (tolerance: 1e-9 relative). The speed row
    carries its mass error inside its exact-hold row (nu_unc 0), which tests/test_hold_rows.py holds."""
    loaded, _ = robust
    model = loaded.model
    grad = _psi_gradient(model)
    F = model.functions
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(200):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-3, 3, 2), rng.uniform(0, 1, 2)])
        u = np.concatenate([rng.uniform(-60, 60, 2), [rng.uniform(-1, 1)]])
        alpha, tau, c = rng.uniform(0.15, 0.85), float(rng.choice([0.2, 1.0, 5.0])), rng.uniform(0, 1)
        nu = np.asarray(F["hold_margin"](x=x, u=u, alpha=alpha, c_task=c, f_int=0.0, tau_h_max=tau, dt=0.01)["nu_unc"]).ravel()
        scales = np.vstack([mass_corners(2, 0.3), rng.uniform(0.7, 1.3, (28, 2))])
        humans = np.vstack([[0.0, 0.0]] + [tau * np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
        S, H = (np.repeat(scales, len(humans), axis=0), np.tile(humans, (len(scales), 1)))
        K = len(S)
        xt = np.asarray(F["plant_xdot"].map(K)(np.tile(x, (K, 1)).T, np.tile(u, (K, 1)).T, H.T, alpha, c, 0.0, S.T))
        xm = np.asarray(F["xdot"].map(K)(np.tile(x, (K, 1)).T, np.tile(u, (K, 1)).T, H.T, alpha, c, 0.0))
        g = np.asarray(grad(x, alpha, c, 0.0))
        diff = np.max(np.abs(g @ (xt - xm)), axis=1)
        hard = np.array([d.barrier.hard for d in model.derived]) & ~np.array(model.speed_rows)
        assert np.all(diff[hard] <= nu[hard] * (1 + 1e-9) + 1e-12), (diff, nu)
        worst = max(worst, float(np.max(diff[hard] / np.maximum(nu[hard], 1e-300))))
    print(f"\nlargest |true - model| / nu_unc over 200 states: {worst:.4f}")
    assert worst > 0.5, "the sampling must come near the bound for the check to mean something"


def test_margin_jacobian_is_finite_at_rest_and_at_zero_torque(robust):
    """Where a norm in the margins is 0 (the speed direction at rest, the torque's norm at tau_r = 0)
    its derivative is a subgradient (0), not sqrt's infinity times 0 (NaN, which the cutting planes
    cannot use); the mass margins there are no smaller than a nearby state's. (The speed row's hold
    margin at rest bounds its error by the triangle inequality, nearby by its components along and
    across qd: two valid bounds, neither below the other everywhere, so it is not compared.)"""
    loaded, _ = robust
    F = loaded.model.functions
    for qd, tau in (((0.0, 0.0), (0.0, 0.0)), ((0.0, 0.0), (3.0, -2.0)), ((0.4, -0.2), (0.0, 0.0))):
        x = np.array([0.3, 0.5, *qd, 0.85, 0.8])
        args = dict(x=x, u=np.array([*tau, 0.0]), alpha=0.5, c_task=0.3, f_int=0.0, tau_h_max=1.0, dt=0.01)
        z = F["hold_state"](**{k: v for k, v in args.items() if k != "u"})["z"]
        jac = np.asarray(F["hold_input_jacobian"](z=z, u=args["u"])["dnu_du"])
        assert np.all(np.isfinite(jac)), (qd, tau, jac)
        near = dict(args, x=x + 1e-7, u=args["u"] + 1e-7)
        at, by = (np.asarray(F["hold_margin"](**a)["nu_unc"]).ravel() for a in (args, near))
        assert np.all(at >= by - 1e-5 * (1.0 + np.abs(by))), (at, by)


def test_hold_certificate_keeps_every_chain_nonnegative_at_boundary_states(build_dir):
    """At 80 seeded states of the operating set (half on the speed bound, a third on psi_1 = 0 of a
    position row, alpha at eps or 1 - eps for two thirds) with random references, the hold certificate
    integrates the compiled step's held input on the model and the four corners of +-30% masses under
    the worst human at every sub-step, a held and a reversed one, at 1 N m: no row's last chain element
    goes below 0 over any hold that started it >= 0, and the certificate is not trivial (some holds come
    within 1% of their psi's scale of 0, and the margin's first-order claim is used by some hold)."""
    p = Params().override(uncertainty={"masses_rel": 0.3})
    loaded = load(paper_2link(p), build_dir=build_dir)
    states = sample_operating_set(loaded.with_settings(p), 80, np.random.default_rng(4))
    cert = hold_certificate(loaded.with_settings(p), states, 1.0)
    print(f"\n{cert.checks} holds: least psi / (1 + |psi_k|) = {cert.psi_min:.3g}, largest share of nu_1 used = "
          f"{cert.ratio:.3g}")
    assert cert.checks > 80 * 5 * 3 and cert.holds, cert.worst
    assert cert.psi_min < 0.01 and cert.ratio > 0.1


def test_margins_off_give_the_papers_rows(build_dir):
    p = Params().override(safety={"sampled_data_margin": False})
    loaded = load(paper_2link(p), build_dir=build_dir)
    args = dict(x=[0.3, 0.5, 1.0, -2.0, 0.5, 0.5], u=[40.0, -30.0, 0.1], alpha=0.5, c_task=0.3, f_int=0.0, tau_h_max=1.0,
                dt=0.01)
    out = loaded["hold_margin"](**args)
    assert np.all(out["nu_sd"] == 0) and np.all(out["nu_unc"] == 0)
    z = loaded["hold_state"](**{k: v for k, v in args.items() if k != "u"})["z"]
    assert np.all(loaded["hold_input_jacobian"](z=z, u=args["u"])["dnu_du"] == 0)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cogsym.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_plant_config_changes_the_plant_only(tmp_path, build_dir):
    heavy = tmp_path / "heavy.toml"
    heavy.write_text("[arm]\nmasses_kg = [1.3, 0.35]\n")
    rod = tmp_path / "rod.toml"
    rod.write_text('[arm]\nmass_model = "rod"\n')
    bad = tmp_path / "bad.toml"
    bad.write_text("[control]\nKp = 10.0\n")
    common = ["simulate", "--build-dir", str(build_dir), "--config", str(tmp_path / "short.toml")]
    (tmp_path / "short.toml").write_text("[sim]\nT_total_s = 1.0\n[envelope]\nsamples = 500\nrefine_rounds = 1\n"
                                         "hold_states = 10\n")
    r = _cli(*common, "--plant-config", str(heavy), "--human", "worst-case", "--out", "h.npz", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "link masses x 1.3, 0.7" in r.stdout
    from cogsym.sim.trajectory import read

    tr = read(tmp_path / "h.npz")
    assert tr.meta["mass_scale"] == pytest.approx([1.3, 0.7]) and tr.meta["human"] == "worst-case"
    assert tr.meta["loop"] == "compiled"
    r = _cli(*common, "--plant-config", str(rod), "--out", "r.npz", cwd=tmp_path)
    assert r.returncode == 0 and "a model of its own" in r.stdout, r.stderr
    assert read(tmp_path / "r.npz").meta["loop"] == "python"
    r = _cli(*common, "--plant-config", str(rod), "--loop", "compiled", cwd=tmp_path)
    assert r.returncode == 2 and "--loop python" in r.stderr
    r = _cli(*common, "--plant-config", str(bad), cwd=tmp_path)
    assert r.returncode == 2 and "only an [arm] table" in r.stderr and "[control]" in r.stderr


def test_mass_scale_is_checked():
    with pytest.raises(ParameterError, match="mass_scale"):
        RunSpec(mass_scale=(1.0, -1.0))
    with pytest.raises(ParameterError, match="uncertainty.masses_rel"):
        Params().override(uncertainty={"masses_rel": 0.5})


def test_every_matrix_combination_is_distinct():
    combos = list(itertools.product(("disturbance", "fault"), ("proposed", "fixed-weight"), HUMANS, (0.2, 1.0, 5.0),
                                    mass_corners(2, 0.3)))
    assert len({RunSpec(s, m, t, 0, human=h, mass_scale=c).label() for s, m, h, t, c in combos}) == 240


def test_plant_config_refuses_a_factory_that_overrides_the_arm(default, tmp_path):
    from cogsym.sim.plants import plant_from_config

    loaded, p = default
    rod = tmp_path / "rod.toml"
    rod.write_text('[arm]\nmass_model = "rod"\n')
    with pytest.raises(ParameterError, match="sets its own"):
        plant_from_config(loaded.with_settings(p), rod, lambda _: paper_2link(Params()), build_dir=loaded.build_dir)
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm]\nmasses = [1.0, 0.5]\n")
    with pytest.raises(ParameterError, match=f"--plant-config {bad}: unknown parameter arm.masses"):
        plant_from_config(loaded.with_settings(p), bad, paper_2link, build_dir=loaded.build_dir)
