"""The compiled fast loop against the Python/clarabel reference."""

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.control.authority import Authority
from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.control.fast import FastStep
from cogsym.control.qp import CbfQp
from cogsym.declare.barriers import relaxation_levels
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link, planar_3link
from cogsym.errors import ControlError, ControlInputError, ModelError
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.status import Status

# The 1e-6, relative to max(1, ||u_nom||_inf, ||u||_inf) (a solver is accurate relative to
# the size of its answer, which at random states past the bounds is 100 x u_nom's): clarabel runs at
# gap 1e-12 (cogsym.control.qp) and lands within ~1e-8 of the exact optimum the active-set step returns.
STEP_RTOL = 1e-6
# One step of a closed loop replayed: the margins' iteration stops at the first solve that meets them,
# which with the overshoot lies inside them by up to MARGIN_OVERSHOOT x the last shortfall, and the two
# solvers' stopping tolerances (MARGIN_RTOL 1e-9, QP_MARGIN_RTOL 1e-7) can end it on different cuts:
# both inputs meet every margin, 3.4e-6 apart at most on the paper's runs (measured).
REPLAY_RTOL = 1e-5
#: steps with no guarantee to agree on: the hierarchy relaxed the hard rows and still no solve met the
#: margins, so the input is the iteration's least-short solve, which depends on the solver's path
GAVE_UP = Status.HARD_RELAXED | Status.MARGIN_UNMET
# One closed loop against the other: per-step differences of ~1e-6 are fed back
# through the dynamics for 3000 steps and switch active sets a step earlier or later
# near the obstacle, so states agree to about 1e-4 and torques at switching steps less.
TRAJ_TOL = {"q": 1e-3, "qd": 1e-2, "A": 1e-4, "T": 1e-4, "alpha": 1e-4, "h_obs": 1e-3}


@pytest.fixture(scope="module")
def loaded(build_dir):
    return load(paper_2link(), build_dir=build_dir)


def _random_case(rng, n, safe_bias=True):
    q = rng.uniform(-np.pi, np.pi, n)
    qd = rng.uniform(-4.0, 4.0, n)
    A, T = rng.uniform(0, 1, 2)
    return (np.concatenate([q, qd, [A, T]]), rng.uniform(0.15, 0.85), rng.uniform(0, 1), rng.uniform(0, 1),
            bool(rng.integers(0, 2)), q + rng.normal(0, 0.3, n), rng.normal(0, 1, n), rng.normal(0, 3, n))


def _agree(r_fast, r_ref, what, rtol=STEP_RTOL) -> float:
    """Assert the two steps agree to ``rtol`` relative to max(1, |u_nom|); returns the largest
    relative difference."""
    scale = max(1.0, float(np.max(np.abs(r_ref.u_nom))), float(np.max(np.abs(r_ref.u))))
    worst = 0.0
    # not b: per row it is the binding constraint of the margins' last solve (the row or one of
    # its margin rows), which C and clarabel may pick differently where a margin is met to round-off
    for k in ("u", "slack", "u_nom", "h", "delta", "margin_sd", "margin_unc"):
        err = float(np.max(np.abs(getattr(r_fast, k) - getattr(r_ref, k))))
        # a margin is a function of u, so it differs by its slope times u's difference: held to its
        # own size where that exceeds u_nom's (1e5 at random states far past the speed bound)
        field_scale = max(scale, float(np.max(np.abs(getattr(r_ref, k))))) if k.startswith("margin") else scale
        assert err <= rtol * field_scale, f"{what}: {k} differs by {err:.3e} (scale {field_scale:.3g})"
        worst = max(worst, err / field_scale)
    return worst


def _meets_its_relaxed_rows(ref, case, r_fast, what) -> None:
    """The C step's input meets every hard row at its relaxation with its margins, b + s - a u >= nu(u),
    with the rows and margins the Python controller evaluates (tolerance 1e-9 relative to their terms)."""
    _, A, b, _, _ = ref.evaluate(case)
    nu_sd, nu_unc = ref.margins(r_fast.u)
    hard = ref.qp.hard
    have, need = b + r_fast.slack - A @ r_fast.u, nu_sd + nu_unc
    tol = 1e-9 * (1.0 + np.abs(b) + np.abs(A) @ np.abs(r_fast.u) + np.abs(need))
    assert np.all(have[hard] >= need[hard] - tol[hard]), f"{what}: {(have - need)[hard]}"


def _no_guarantee(r_fast, r_ref, what, ref, case) -> bool:
    """Whether the two need not agree: the reference gave up (GAVE_UP) or fell back (clarabel's own
    failure at such states), or both relaxed the hard rows, where the least relaxation that meets the
    hold rows' margins (which grow with |u|) is found by cutting planes whose path is the solver's. There
    the C step must say it relaxed too and its input must meet its relaxed rows with their margins;
    otherwise both report the same status."""
    ref_status, fast_status = Status(int(r_ref.status)), Status(int(r_fast.status))
    if ref_status & GAVE_UP == GAVE_UP or r_ref.fallback or (ref_status & fast_status & Status.HARD_RELAXED):
        assert fast_status & Status.HARD_RELAXED, f"{what}: {fast_status!r}"
        if not fast_status & Status.MARGIN_UNMET:
            _meets_its_relaxed_rows(ref, case, r_fast, what)
        return True
    assert int(r_fast.status) == int(r_ref.status), f"{what}: {Status(int(r_fast.status))!r}"
    return False


@pytest.mark.parametrize("method", ("proposed", "no-cbf"))
def test_ten_thousand_random_states_agree_with_clarabel(loaded, method):
    p = Params()
    fast = FastStep(loaded, method=method, tau_h_max=1.0, dt=p.sim.dt_s)
    ref = CbfQpController(loaded, p, method=method, tau_h_max=1.0)
    auth = Authority(p.authority, p.cognitive)
    rng = np.random.default_rng(11)
    active = slack_needed = beyond = gave_up = 0
    for i in range(10_000):
        case = _random_case(rng, 2)
        rf, rr = fast.step(StepInputs(*case)), ref.step(StepInputs(*case))
        assert not rf.fallback, f"state {i}: fallback"
        if _no_guarantee(rf, rr, f"state {i}", ref, StepInputs(*case)):
            gave_up += 1
            continue
        # STEP_RTOL on all but 1 in 1000: where rows need slacks of ~10 (random states past the
        # speed bound) the margin rows take clarabel's iterates through |u| ~ 1e3 and its answer
        # is accurate to ~1e-7 of that (measured: 1 of 10,000 states beyond 1e-6, at 2.3e-6)
        beyond += _agree(rf, rr, f"state {i}", rtol=10 * STEP_RTOL) > STEP_RTOL
        active += bool(np.any(rr.residual > -1e-9)) if method != "no-cbf" else 0
        slack_needed += bool(np.any(rr.slack > 1e-6))
        x, alpha, c = case[0], case[1], case[2]
        tgt = auth.target(x[4], x[5], c)
        o = fast.outputs
        assert o["alpha_d"][0] == pytest.approx(tgt.alpha_d, abs=1e-14)
        assert o["P"][0] == pytest.approx(tgt.P, abs=1e-14)
        assert o["alpha_next"][0] == pytest.approx(auth.advance(alpha, tgt.alpha_d, p.sim.dt_s), abs=1e-14)
    assert beyond <= 10, f"{beyond} of 10,000 states agree only to 10 x STEP_RTOL"
    assert gave_up <= 100, f"{gave_up} of 10,000 states compared on their status only"
    if method == "proposed":
        assert active > 500 and slack_needed > 100, (active, slack_needed)


def test_the_c_filter_agrees_with_the_python_filter(loaded):
    """FastStep.filter (the C step's method "filter": another controller's input in place of the nominal)
    against CbfQpController.filter at random states, the input to filter the controller's own nominal plus a
    push of a few N m, so that the rows cut it; the status alike, the answers to STEP_RTOL."""
    p = Params()
    fast = FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s)
    ref = CbfQpController(loaded, p, tau_h_max=1.0)
    rng = np.random.default_rng(12)
    moved = 0
    for i in range(2000):
        case = StepInputs(*_random_case(rng, 2))
        u_in = ref.evaluate(case)[0] + rng.normal(0.0, 5.0, 3)
        rf, rr = fast.filter(case, u_in), ref.filter(case, u_in)
        assert not rf.fallback, f"state {i}: fallback"
        assert np.array_equal(rf.u_nom, u_in)
        if _no_guarantee(rf, rr, f"state {i}", ref, case):
            continue
        _agree(rf, rr, f"state {i}", rtol=10 * STEP_RTOL)
        moved += bool(np.max(np.abs(rr.u - u_in)) > 1e-6)
    assert moved > 200, moved
    # the step's own method is back, and a filter input of the wrong shape is refused by name
    assert np.array_equal(fast.step(case).u_nom, ref.step(case).u_nom)
    with pytest.raises(ControlInputError, match="u_nom has shape"):
        fast.filter(case, np.zeros(2))


def test_inertia_metric_steps_agree_with_clarabel_and_change_the_answer(loaded, build_dir):
    """control.qp_metric = "inertia": the weights are min_k M_kk / M_jj at q = 0 (1 for u_A), the C
    step and clarabel (both solve in d~ = (u - u_nom) / QP_SCALE, Hessian 2 I) agree at 2,000 random states
    as in the paper's metric, and where a row is active the answer differs from that metric's."""
    p = Params().override(control={"qp_metric": "inertia"})
    heavy = load(paper_2link(p), build_dir=build_dir)
    (m1, m2), (l1, l2) = p.arm.masses_kg, p.arm.lengths_m
    d = np.array([m1 * l1**2 + m2 * (l1 + l2) ** 2, m2 * l2**2])  # point masses, q = 0
    assert np.allclose(heavy.model.qp_weights, np.r_[d.min() / d, 1.0], rtol=1e-12, atol=0)
    assert np.array_equal(loaded.model.qp_weights, np.ones(3))
    fast, ref = FastStep(heavy, tau_h_max=1.0, dt=p.sim.dt_s), CbfQpController(heavy, p, tau_h_max=1.0)
    paper = FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s)
    rng = np.random.default_rng(12)
    beyond = differ = 0
    for i in range(2_000):
        case = StepInputs(*_random_case(rng, 2))
        rf, rr = fast.step(case), ref.step(case)
        assert not rf.fallback, f"state {i}: fallback"
        if _no_guarantee(rf, rr, f"state {i}", ref, case):
            continue
        beyond += _agree(rf, rr, f"state {i}", rtol=10 * STEP_RTOL) > STEP_RTOL
        if np.any(rr.residual > -1e-9):
            differ += np.max(np.abs(paper.step(case).u - rf.u)) > 1e-3 * max(1.0, np.max(np.abs(rf.u_nom)))
    assert beyond <= 2, f"{beyond} of 2,000 states agree only to 10 x STEP_RTOL"
    assert differ > 100, f"the metric changed the answer at only {differ} states with an active row"


@pytest.fixture(scope="module")
def python_runs(loaded):
    """The Python loop's run of each scenario and method (seed 0, 1 N m), shared by the tests below."""
    p = Params()
    return {(scenario, method): simulate(loaded, p, RunSpec(scenario, method, 1.0, 0), loop="python")
            for scenario in ("disturbance", "fault") for method in ("proposed", "fixed-weight", "no-cbf")}


def test_every_step_of_the_scenarios_agrees(loaded, python_runs):
    """Replay every state of the Python-loop trajectories through the compiled step."""
    p = Params()
    for scenario in ("disturbance", "fault"):
        for method in ("proposed", "fixed-weight", "no-cbf"):
            tr = python_runs[scenario, method]
            fast = FastStep(loaded, method=method, tau_h_max=1.0, dt=p.sim.dt_s)
            for k in range(len(tr["t"])):
                rf = fast.step(tr.step_inputs(k))
                assert not rf.fallback
                u_ref = np.concatenate([tr["tau_r"][k], [tr["u_A"][k]]])
                scale = max(1.0, float(np.max(np.abs(tr["u_nom"][k]))), float(np.max(np.abs(u_ref))))
                assert np.max(np.abs(rf.u - u_ref)) <= REPLAY_RTOL * scale, f"{scenario}/{method} step {k}"
                assert np.max(np.abs(rf.slack - tr["slack"][k])) <= REPLAY_RTOL * scale


@pytest.mark.parametrize("scenario", ("disturbance", "fault"))
@pytest.mark.parametrize("method", ("proposed", "fixed-weight", "no-cbf"))
def test_compiled_loop_reproduces_python_loop(loaded, python_runs, scenario, method):
    p = Params()
    py = python_runs[scenario, method]
    c = simulate(loaded, p, RunSpec(scenario, method, 1.0, 0), loop="compiled")
    assert c.meta["loop"] == "compiled" and py.meta["loop"] == "python"
    assert set(c.arrays) == set(py.arrays)
    for key, tol in TRAJ_TOL.items():
        err = float(np.max(np.abs(c[key] - py[key])))
        assert err <= tol, f"{key}: {err:.2e} > {tol}"
    assert not c["fallback"].any()
    assert np.all(c["h_obs"] >= 0) if method != "no-cbf" else np.any(c["h_obs"] < 0)


def test_compiled_step_checks_itself_and_falls_back(loaded):
    """A QP the active set cannot satisfy (rows contradicting the torque box) is flagged, never silent."""
    p = Params().override(control={"tau_r_max_Nm": 1e-3})
    boxed = load(paper_2link(p), build_dir=loaded.build.path.parent)
    fast = FastStep(boxed, tau_h_max=1.0, dt=p.sim.dt_s)
    x = np.array([0.3, 0.5, 0.4, -0.2, 0.8, 0.7])
    r = fast.step(StepInputs(x, 0.4, 0.0, 0.0, False, x[:2], np.zeros(2), np.zeros(2)))
    assert np.all(np.abs(r.u[:2]) <= 1e-3 + 1e-12), "the box holds"
    assert np.all(r.slack >= 0) and not r.fallback  # slacks make any box feasible: solved, not failed
    with pytest.raises(ControlError, match="x = .* is not finite"):
        fast.step(StepInputs(np.full(6, np.nan), 0.4, 0.0, 0.0, False, x[:2], np.zeros(2), np.zeros(2)))


def test_full_correction_authority_bounds_the_applied_torque(build_dir):
    """safety.correction_authority = "full" moves control.tau_r_max_Nm from tau_r to the torque the motor
    applies: at alpha = 0.85 a nominal far past the bound is cut to (1 - alpha) tau_r = 150 N m at most,
    where "scaled" (the paper's) leaves (1 - alpha) 150 = 22.5 N m; the compiled step and the Python
    controller give the same torques."""
    x = np.array([-1.2, 0.9, 0.0, 0.0, 0.8, 0.7])
    inp = StepInputs(x, 0.85, 0.0, 0.0, False, x[:2], np.zeros(2), np.array([-300.0, 300.0]))
    applied = {}
    for mode in ("scaled", "full"):
        p = Params().override(control={"tau_r_max_Nm": 150.0}, safety={"correction_authority": mode})
        boxed = load(paper_2link(p), build_dir=build_dir)
        fast, ref = FastStep(boxed, tau_h_max=1.0, dt=p.sim.dt_s), CbfQpController(boxed, p, tau_h_max=1.0)
        r, rr = fast.step(inp), ref.step(inp)
        assert np.allclose(r.u[:2], rr.u[:2], rtol=1e-6, atol=1e-6), (mode, r.u, rr.u)
        applied[mode] = 0.15 * np.abs(r.u[:2])
    assert applied["scaled"].max() == pytest.approx(22.5) and applied["full"].max() <= 150.0 + 1e-9
    assert applied["full"].max() > 100.0, applied


def test_two_models_step_in_one_process(loaded, build_dir):
    three = load(planar_3link(), build_dir=build_dir)
    f2 = FastStep(loaded, tau_h_max=1.0, dt=0.01)
    f3 = FastStep(three, tau_h_max=1.0, dt=0.01)
    c3 = CbfQpController(three, Params.from_dict({"arm": {"masses_kg": [1.0, 0.7, 0.4], "lengths_m": [0.6, 0.5, 0.4]},
                                             "safety": {"obstacles_m": [[1.0, 0.6]], "d_safe_m": 0.2}}), tau_h_max=1.0)
    rng = np.random.default_rng(5)
    for _ in range(200):
        r2 = f2.step(StepInputs(*_random_case(rng, 2)))
        case3 = _random_case(rng, 3)
        r3, rr3 = f3.step(StepInputs(*case3)), c3.step(StepInputs(*case3))
        assert r2.u.shape == (3,) and r3.u.shape == (4,)
        _agree(r3, rr3, "3-link")


def test_linear_penalty_has_no_fast_loop(build_dir):
    p = Params().override(control={"slack_penalty": "linear"})
    loaded = load(paper_2link(p), build_dir=build_dir)
    with pytest.raises(ModelError, match="quadratic slack penalty"):
        FastStep(loaded, tau_h_max=1.0, dt=0.01)
    tr = simulate(loaded, p.override(sim={"T_total_s": 0.2}), RunSpec("disturbance", "proposed", 1.0, 0))
    assert tr.meta["loop"] == "python"  # auto falls back to the reference loop


def test_qp_reference_and_fast_step_share_the_formulation(loaded):
    """Same rows, same weights, hard rows exact: the fast step's QP equals CbfQp's where a hard row
    binds, and the paper's QP (24) with every row soft pays slack there instead."""
    p = Params()
    fast = FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s)
    x = np.array([0.0, 0.35, 0.0, 0.0, 0.8, 0.7])
    r = fast.step(StepInputs(x, 0.5, 0.0, 0.0, False, x[:2] + 0.5, np.zeros(2), np.zeros(2)))
    barriers = [d.barrier for d in loaded.model.derived]
    rho = [b.slack_weight for b in barriers]
    hard = np.array([b.hard for b in barriers])
    levels = relaxation_levels(barriers)
    kinds = [b.kind for b in barriers]
    assert levels == tuple(0 if k == "obstacle" else 1 if k == "velocity" else -1 for k in kinds)
    sol = CbfQp(3, 2, rho, levels=levels).solve(r.rows_A, r.rows_b, r.u_nom)
    assert np.max(np.abs(sol.u - r.u)) <= STEP_RTOL * max(1.0, np.max(np.abs(r.u_nom)))
    assert np.max(r.residual[hard]) > -1e-9 and np.all(r.slack[hard] == 0.0), "a hard row binds, with no slack"
    soft = CbfQp(3, 2, rho).solve(r.rows_A, r.rows_b, r.u_nom)
    assert np.max(soft.s[hard]) > 1e-4, "the paper's quadratic penalty pays slack on the binding row"
    assert np.max(np.abs(soft.u - r.u)) > 1e-3


def test_export_works_for_every_registered_model(tmp_path, build_dir):
    """`python build.py --export DIR`: every model's library builds with -Wall -Wextra -Werror,
    runs, prints what the cffi step computes and what clarabel solves, and replaces an older export."""
    import subprocess

    from cogsym import buildtool
    from cogsym.codegen.export import _sample_inputs
    from cogsym.declare.registry import MODELS

    (tmp_path / "paper_2link").mkdir()
    (tmp_path / "paper_2link" / "notes.txt").write_text("a user's directory, not an export")
    assert buildtool.main(["--export", str(tmp_path), "--model", "paper_2link"]) == 2, "never replaces a non-export"
    (tmp_path / "paper_2link" / "notes.txt").unlink()
    (tmp_path / "paper_2link").rmdir()
    assert buildtool.main(["--export", str(tmp_path), "--model", "paper_2link"]) == 0
    (tmp_path / "paper_2link" / "stale.txt").write_text("from an older export")
    assert buildtool.main(["--export", str(tmp_path), "--model", "paper_2link", "--model", "planar_3link"]) == 0
    assert not list(tmp_path.glob(".*")), "no temporary export left"
    for name, spec in ((k, MODELS[k]) for k in ("paper_2link", "planar_3link")):  # the arms: test_harness.py
        out = tmp_path / name
        assert not (out / "stale.txt").exists(), "an export replaces the old one whole"
        readme = (out / "README.md").read_text().splitlines()
        command = next(line.strip() for line in readme if line.strip().startswith("cc "))  # as a user reads it
        subprocess.run(command.split(), cwd=out, check=True, capture_output=True, text=True)
        run = subprocess.run([f"./{name}_example"], cwd=out, check=True, capture_output=True, text=True)
        lines = run.stdout.strip().splitlines()
        loaded = load(spec(), build_dir=build_dir)
        inputs = _sample_inputs(loaded.model, loaded.model.spec.params, len(lines))
        assert len(lines) == 25
        fast = FastStep(loaded, tau_h_max=1.0, dt=0.01)
        ref = CbfQpController(loaded, loaded.model.spec.params, tau_h_max=1.0)
        lay = fast.layout
        solved = 0
        for line, vec in zip(lines, inputs):
            vals = np.array([float(v) for v in line.split()[2:]])
            fast.inp[:] = vec
            status = fast()
            assert int(line.split()[1]) == status, name
            np.testing.assert_allclose(vals, fast.out, rtol=1e-12, atol=1e-12)  # same C, another compile
            if status != 0:  # a sample state inside a link point's safety distance: no guarantee to compare
                continue
            solved += 1
            i = {k: vec[o : o + s] for k, (o, s) in lay.inputs.items()}
            rr = ref.step(StepInputs(i["x"], i["alpha"][0], i["c_task"][0], i["f_int"][0], i["disturbed"][0] > 0.5,
                                     i["q_d"], i["qd_d"], i["qdd_d"]))
            u = vals[lay.outputs["u"][0] : lay.outputs["u"][0] + lay.nu]
            assert np.max(np.abs(u - rr.u)) <= STEP_RTOL * max(1.0, np.max(np.abs(rr.u_nom))), name
        assert solved >= 20, f"{name}: {solved} of 25 sample steps solved"


def test_plain_call_and_batch_equal_the_full_step(loaded):
    p = Params()
    # strict=False: random states include steps that relax a hard row, whose input is compared too
    fast = FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s, strict=False)
    rng = np.random.default_rng(3)
    cases = [_random_case(rng, 2) for _ in range(200)]
    for case in cases:
        u = fast.u(*case)
        full = fast.step(StepInputs(*case))
        np.testing.assert_array_equal(u, full.u)  # the same C on the same inputs: bit for bit
        assert fast.status == full.status
    # a list or a strided view takes the checked path and gives the same numbers
    x, *rest = cases[0]
    np.testing.assert_array_equal(fast.u(list(x), *rest), fast.u(x, *rest))
    np.testing.assert_array_equal(fast.u(np.repeat(x, 2)[::2], *rest), fast.u(x, *rest))
    cols = [np.array([c[i] for c in cases]) for i in range(8)]
    batch = fast.batch(*cols)
    for k, case in enumerate(cases):
        full = fast.step(StepInputs(*case))
        np.testing.assert_array_equal(batch["u"][k], full.u)
        np.testing.assert_array_equal(batch["slack"][k], full.slack)
        assert batch["status"][k] == int(full.status)
    with pytest.raises(ControlInputError, match="alpha"):
        fast.u(cases[0][0], 1.0, *cases[0][2:])


def test_a_threaded_and_a_check_only_batch_give_the_full_steps_answers(loaded):
    """Threads change no output (bit for bit); the check-only batch (the envelope's search) says "met"
    exactly where the full step does at these states, with the same outputs there, and where it stops
    early it says HARD_RELAXED | MARGIN_UNMET and never "met"."""
    from cogsym.control.fast import BATCH_CHUNK

    fast = FastStep(loaded, tau_h_max=1.0, dt=Params().sim.dt_s, strict=False)
    rng = np.random.default_rng(5)
    count = 4 * BATCH_CHUNK + 7
    cases = [_random_case(rng, 2) for _ in range(count)]
    cols = [np.array([c[i] for c in cases]) for i in range(8)]
    tau = 10.0 ** rng.uniform(-1.0, 3.0, count)  # many steps that fail at their bound, many that succeed
    one = fast.batch(*cols, tau_h_max=tau)
    np.testing.assert_array_equal(fast.batch(*cols, tau_h_max=tau, threads=3).out, one.out)
    check = fast.batch(*cols, tau_h_max=tau, check_only=True)
    np.testing.assert_array_equal(fast.batch(*cols, tau_h_max=tau, check_only=True, threads=2).out, check.out)

    def met(status):
        return (status.astype(np.int64) & ~int(Status.MARGIN_BLENDED)) == 0

    full_met, check_met = met(one["status"]), met(check["status"])
    assert 0.1 * count < full_met.sum() < 0.9 * count, full_met.sum()
    assert not (check_met & ~full_met).any()
    np.testing.assert_array_equal(check_met, full_met)  # at these states no full step meets them by its tolerance
    np.testing.assert_array_equal(check.out[check_met], one.out[check_met])
    stopped = check["status"] != one["status"]
    assert stopped.any(), "no step stopped early: the check-only path was not taken"
    assert np.all(check["status"][stopped].astype(np.int64) == int(Status.HARD_RELAXED | Status.MARGIN_UNMET))
    assert check["iterations"][stopped].sum() < one["iterations"][stopped].sum()


def test_any_controller_runs_in_the_python_loop(loaded):
    """The simulator does not know which controller it runs: the C step as a Controller in the
    Python loop reproduces the compiled closed loop."""
    p = Params().override(sim={"T_total_s": 5.0})
    run = RunSpec("disturbance", "proposed", 1.0, 0)
    c = simulate(loaded, p, run, loop="compiled")
    py = simulate(loaded, p, run, controller=FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s))
    assert py.meta["loop"] == "python"
    for key in ("q", "qd", "A", "T", "alpha", "tau_r", "h_obs"):
        np.testing.assert_allclose(py[key], c[key], rtol=0, atol=1e-9, err_msg=key)  # numpy RK4 vs C RK4
    assert np.array_equal(py["status"], c["status"])
