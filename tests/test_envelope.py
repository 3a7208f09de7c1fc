"""The envelope: its search, its tightness, its records, and the errors of a request it cannot serve."""

import dataclasses
import json

import numpy as np
import pytest

from cogsym import cli
from cogsym.compile.runtime import load
from cogsym.certify.envelope import (RESOLUTION, TAU_CAP, _in_operating_set, _least_bounds, _perturb, _pieces, _polish,
                                     _States, _Stepper, _strata, compute_envelope, envelope_for,
                                     inside_envelope, resolution, sample_operating_set, why_no_envelope)
from cogsym.declare.barriers import Barrier, ClassK
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.declare.robots import PlanarArm
from cogsym.declare.spec import ModelSpec
from cogsym.errors import ModelError
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.declare.params import mass_corners
from cogsym.study.worst_case import closed_loop_check

#: a search small enough for the test suite (the command's default searches 50,000 states)
QUICK = {"samples": 4000, "refine_states": 100, "refine_rounds": 4, "hold_states": 40}
#: +-10% masses: a box where the paper's arm has an envelope above zero (at +-30% a state near the speed bound has
#: no input meeting the speed row even at tau_h = 0, see docs/theory/safety.md)
MASSES_REL = 0.1
BOX = {"uncertainty": {"masses_rel": MASSES_REL}}


def _quick_envelope(build_dir, **override):
    """(loaded, params, envelope) of the paper's arm with ``override`` and the QUICK search."""
    p = Params().override(envelope=QUICK, **override)
    loaded = load(paper_2link(p), build_dir=build_dir)
    env, _ = envelope_for(loaded, p)
    return loaded, p, env


@pytest.fixture(scope="module")
def robust(build_dir):
    return _quick_envelope(build_dir, **BOX)


def _witness(env) -> tuple[_States, int]:
    w = env.witness
    one = _States(np.array([w["x"]]), np.array([w["alpha"]]), np.array([w["q_d"]]), np.array([w["qd_d"]]),
                  np.array([w["qdd_d"]]), np.array([w["c_task"]]), np.array([w["disturbed"]]))
    return one, 0


def test_the_envelope_is_tight_found_infeasible_just_above_and_clean_just_below(robust):
    """Just above the reported bound the witness state's step is not feasible and a worst-case closed loop from
    it meets infeasible steps on a plant at a mass corner; just below, a second search of the operating set
    (another seed, as many states) finds no state where the step fails, and the closed loops from the witness
    on the model and every mass corner meet no infeasible step and no violation."""
    loaded, p, env = robust
    tau = env.tau_h_max_guaranteed
    assert env.valid and tau > 0, env.summary()
    stepper = _Stepper(loaded.with_settings(p))
    one, _ = _witness(env)
    above, below = tau + 2 * resolution(tau), max(0.0, tau - 2 * resolution(tau))
    assert not stepper.feasible(one, np.array([above]))[0] and stepper.feasible(one, np.array([below]))[0]
    corners = [None] + mass_corners(2, MASSES_REL)
    w = env.witness
    start = dict(steps=100, reference=(w["q_d"], w["qd_d"], w["qdd_d"]), c_task=w["c_task"], disturbed=w["disturbed"])
    x0, a0 = np.array(w["x"]), w["alpha"]
    outside = [closed_loop_check(loaded.with_settings(p), x0, a0, above, mass_scale=s, **start) for s in corners]
    assert any(c.infeasible for c in outside), outside
    inside = [closed_loop_check(loaded.with_settings(p), x0, a0, below, mass_scale=s, **start) for s in corners]
    assert all(c.infeasible == 0 and c.violating == 0 for c in inside), inside
    other = sample_operating_set(loaded.with_settings(p), QUICK["samples"], np.random.default_rng(99))
    ok = stepper.feasible(other, np.full(len(other), below))
    assert ok.all(), f"{np.sum(~ok)} of {len(other)} states fail below the envelope"


class _KnownBounds:
    """A stepper whose step succeeds at a state exactly when tau <= that state's known bound; it counts its
    failing probes (each costs the compiled step a hundred succeeding ones)."""

    def __init__(self, bounds):
        self.bounds, self.failed, self.probes = np.asarray(bounds), 0, 0

    def feasible(self, states, tau):
        ok = np.asarray(tau) <= self.bounds[states.x[:, 0].astype(int)]
        self.failed += int(np.sum(~ok))
        self.probes += len(ok)
        return ok


def test_the_bound_search_is_exact_for_the_least_of_each_stratum_and_a_lower_bound_elsewhere():
    """The least ``keep`` bounds of each stratum come out to the resolution of the truth (RESOLUTION, or a tenth
    of the bound where that is finer: a bound of a few mN m is found, not floored to 0; so the least of all does),
    with states failing at 0 at 0 and states above TAU_CAP at the cap; every other state gets a lower bound of
    its own that is at least the keep-th least of its stratum; and no state fails more than a few probes."""
    rng = np.random.default_rng(3)
    count, keep = 20_000, 30
    bounds = np.exp(rng.normal(0.0, 1.5, count))
    bounds[:40] = 0.0  # fail at 0
    bounds[40:80] = 3 * TAU_CAP
    bounds[80:90] = rng.uniform(2e-3, 8e-3, 10)  # bounds below RESOLUTION: each found to a tenth of itself
    strata = rng.integers(0, 3, count)
    one = np.zeros((count, 1))
    states = _States(np.arange(count, dtype=float)[:, None], one[:, 0], one, one, one, one[:, 0], one[:, 0])
    stepper = _KnownBounds(bounds)
    got = _least_bounds(stepper, states, strata, keep)
    truth = np.minimum(bounds, TAU_CAP)
    assert np.all(got <= truth + 1e-12), "a reported bound above the truth"
    for k in range(3):
        idx = np.flatnonzero(strata == k)
        least = idx[np.argsort(truth[idx])[:keep]]
        assert np.all(truth[least] - got[least] <= resolution(truth[least]) + 1e-12), k
        others = np.setdiff1d(idx, least)
        assert np.all(got[others] >= np.max(got[least]) - 1e-12), k
    assert got.min() == 0.0 and abs(got[np.argsort(truth)[80]] - truth[np.argsort(truth)[80]]) <= RESOLUTION
    assert stepper.failed <= 0.05 * stepper.probes, (stepper.failed, stepper.probes)
    # a ceiling (the least bounds known before): no state is refined above its stratum's
    ceiling = np.array([0.5, 1.0, 2.0])
    capped = _least_bounds(_KnownBounds(bounds), states, strata, keep, ceiling)
    assert np.all(capped <= np.maximum(ceiling[strata], 0.0) + 1e-12)
    below = truth < ceiling[strata] - RESOLUTION
    exact = np.concatenate([np.flatnonzero((strata == k) & below)[np.argsort(truth[(strata == k) & below])[:keep]]
                            for k in range(3)])
    assert np.all(truth[exact] - capped[exact] <= RESOLUTION)


def test_the_polish_takes_each_valley_to_its_bottom_and_stays_in_the_operating_set(build_dir):
    """From the least bounds of 4,000 sampled states of the paper's arm, the polish finds a state whose bound is
    lower by more than the search's resolution; no state near it, by any move, lies lower by more than twice the
    resolution (a valley's bottom, to the resolution its bounds are found to); and every state it visits lies in
    the operating set."""
    p = Params()
    loaded = load(paper_2link(p), build_dir=build_dir)
    eps = p.authority.eps
    pieces, stepper = _pieces(loaded), _Stepper(loaded)
    states = sample_operating_set(loaded, 4000, np.random.default_rng(2))
    strata = _strata(states.alpha, eps)
    best = _least_bounds(stepper, states, strata, 30)
    visited, found, bottoms, least = _polish(loaded, pieces, stepper, states, best, strata, np.random.default_rng(1),
                                            lambda *a, **k: None)
    k = int(np.argmin(found))
    assert found[k] < best.min() - RESOLUTION, (found[k], best.min())
    assert least.min() == found[k] and np.all(_in_operating_set(pieces, visited.x, visited.alpha))
    bottom = visited.take(np.full(100, k))
    rng = np.random.default_rng(2)
    for move in ("q", "qd", "alpha"):
        for sigma in (0.01, 0.002):
            moved, kept = _perturb(loaded, pieces, bottom, sigma, rng, move)
            own = bottom.take(kept)  # the bottom's references: a state's bound as a function of x and alpha
            near_states = _States(moved.x, moved.alpha, own.q_d, own.qd_d, own.qdd_d, own.c_task, own.disturbed)
            near = _least_bounds(stepper, near_states, _strata(near_states.alpha, eps), len(near_states))
            assert near.min() >= found[k] - 2 * RESOLUTION, (move, sigma, near.min(), found[k])


def test_the_envelope_is_kept_and_runs_record_it(robust, build_dir):
    """A second request reads the kept envelope; a run records whether it lay inside it (its bound, its
    plant's masses, its method)."""
    loaded, p, env = robust
    again, cached = envelope_for(loaded, p)
    assert cached and again == env
    tau = env.tau_h_max_guaranteed
    short = p.override(sim={"T_total_s": 0.5})
    assert simulate(loaded, short, RunSpec(tau_h_max=tau), envelope=env).meta["inside_envelope"]
    out = simulate(loaded, short, RunSpec(tau_h_max=tau + 0.5), envelope=env).meta
    assert not out["inside_envelope"] and "above the envelope" in out["envelope_reason"]
    assert not inside_envelope(env, p, 0.2, "proposed", (1.15, 1.0))[0], "a plant outside the mass box is outside"
    assert not inside_envelope(env, p, 0.2, "no-cbf")[0]
    assert inside_envelope(env, p, 0.2, "fixed-weight", (0.91, 1.09))[0]
    # the envelope holds for its own build, sample time and declared box, and only when it is not empty
    for other, field in ((p.override(sim={"dt_s": 0.005}), "sim.dt_s"),
                         (p.override(uncertainty={"masses_rel": 0.05}), "uncertainty.masses_rel")):
        inside, why = inside_envelope(env, other, 0.2, "proposed")
        assert not inside and field in why, why
    assert "build" in inside_envelope(env, p, 0.2, "proposed", build="paper_2link-0000")[1]
    assert not inside_envelope(dataclasses.replace(env, tau_h_max_guaranteed=0.0), p, 0.0, "proposed")[0]
    unchecked = dataclasses.replace(env, hold_checks=0)
    assert not unchecked.valid and "checked no hold" in inside_envelope(unchecked, p, 0.2, "proposed")[1]


def test_envelope_command_prints_its_json_last_and_refuses_bad_requests(robust, build_dir, tmp_path, capsys):
    loaded, p, env = robust
    cfg = tmp_path / "box.toml"
    cfg.write_text(f"[uncertainty]\nmasses_rel = {MASSES_REL}\n[envelope]\n" + "".join(f"{k} = {v}\n" for k, v in QUICK.items()))
    assert cli.main(["envelope", "--config", str(cfg), "--build-dir", str(build_dir), "--tau-h-max", "0.5"]) == 0
    out = capsys.readouterr().out
    last = json.loads(out.strip().splitlines()[-1])
    assert last["model"] == "paper_2link" and last["tau_h_max_guaranteed"] == env.tau_h_max_guaranteed
    assert {"masses_rel", "dt", "limited_by"} <= set(last) and "inside the envelope" in out
    # --json-out into a directory that does not exist yet: made, as --out's are (the search is kept)
    json_out = tmp_path / "results" / "env.json"
    assert cli.main(["envelope", "--config", str(cfg), "--build-dir", str(build_dir), "--json-out", str(json_out)]) == 0
    assert json.loads(json_out.read_text())["tau_h_max_guaranteed"] == env.tau_h_max_guaranteed
    capsys.readouterr()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert cli.main(["envelope", "--config", str(cfg), "--build-dir", str(tmp_path / "gen"),
                     "--json-out", str(blocker / "env.json")]) == 2
    assert "--json-out" in capsys.readouterr().err and not (tmp_path / "gen").exists(), "refused before the build"
    for bad in ("-1", "nan", "inf"):
        with pytest.raises(SystemExit):
            cli.main(["envelope", "--tau-h-max", bad])
        assert "--tau-h-max" in capsys.readouterr().err
    cfg.write_text("[uncertainty]\nmasses_rel = 1.2\n")
    assert cli.main(["envelope", "--config", str(cfg), "--build-dir", str(build_dir)]) == 2
    assert "uncertainty.masses_rel" in capsys.readouterr().err


def test_an_envelope_without_a_guarantee_prints_no_bound_and_names_only_margins_that_are_on(robust, build_dir,
                                                                                             tmp_path, capsys,
                                                                                             monkeypatch):
    """An envelope whose hold certificate failed says "no guarantee" first, with no number called guaranteed, and
    blames the rows that are on (the paper's rows alone when safety.sampled_data_margin is off), not a margin that
    is off; an infinite share of the margin's claim is not printed."""
    import cogsym.certify.envelope as envelope

    _, _, env = robust
    failed = dataclasses.replace(env, tau_h_max_guaranteed=0.009766, hold_psi_min=-0.2, hold_ratio=float("inf"))
    monkeypatch.setattr(envelope, "envelope_for", lambda loaded, settings=None, progress=None: (failed, True))
    cfg = tmp_path / "off.toml"
    cfg.write_text(f"[uncertainty]\nmasses_rel = {MASSES_REL}\n[safety]\nsampled_data_margin = false\n")
    assert cli.main(["envelope", "--config", str(cfg), "--build-dir", str(build_dir)]) == 1
    out = capsys.readouterr().out
    report = out.split(":\n", 1)[1].splitlines()
    assert report[0].startswith("  no guarantee:") and "paper's rows alone" in report[0], report[0]
    assert "guaranteed: 0.009766" not in out and "sampled-data margin is short" not in out
    assert "claim used up to inf" not in out


#: the paper's arm with motors of 150 N m: the physical limit binds (docs/theory/safety.md)
TORQUE_LIMITED = {"control": {"tau_r_max_Nm": 150.0}}


@pytest.fixture(scope="module")
def limited(build_dir):
    return _quick_envelope(build_dir, **TORQUE_LIMITED)


def test_the_physical_limit_is_a_witness_no_controller_beats(limited):
    """At the physical limit's witness (at rest on a barrier's boundary, alpha at 1 - eps), the model's own mass
    matrix and gravity (the ``kinematics`` Function, not the plant's) give the best torque's h'' against the
    worst human: >= 0 just below the limit, < 0 just above; and the compiled closed loop from that state under
    the worst-case human 20 % above the limit takes a hard barrier below zero."""
    loaded, p, env = limited
    phys = env.physical
    tau_phys = env.tau_h_max_physical
    assert tau_phys is not None and 0.0 < tau_phys < TAU_CAP, phys
    n = loaded.model.system.n
    x, alpha = np.array(phys["x"]), phys["alpha"]
    assert np.allclose(x[n : 2 * n], 0.0) and alpha == pytest.approx(1.0 - p.authority.eps)
    kin = loaded["kinematics"](x=x)
    M, G = kin["M"], kin["G"].ravel()
    d = next(d for d in loaded.model.derived if d.name == phys["barrier"])
    import casadi as cs

    c = np.asarray(cs.Function("g", [loaded.model.system.q], [cs.gradient(d.h, loaded.model.system.q)])(x[:n])).ravel()
    h = float(cs.Function("h", [loaded.model.system.q], [d.h])(x[:n]))
    assert abs(h) < 1e-8
    w = np.linalg.solve(M.T, c)  # c M^-1
    T = (1.0 - alpha) * loaded.model.tau_r_max(alpha)

    def best_h2(tau_bar):  # the torque box's best against the ball's worst, by brute force over the box's corners
        corners = np.array(np.meshgrid(*[[-t, t] for t in T])).reshape(n, -1).T
        return max(w @ (tr - G) for tr in corners) - alpha * tau_bar * np.linalg.norm(w)

    assert best_h2(0.99 * tau_phys) >= 0.0 > best_h2(1.01 * tau_phys)
    check = closed_loop_check(loaded.with_settings(p), x, alpha, 1.2 * tau_phys, steps=20)
    assert check.violating > 0, check


def test_the_guaranteed_bound_never_exceeds_the_physical_limit(limited, capsys, build_dir):
    """The envelope's guaranteed bound is at most the physical limit, and ``cogsym envelope`` prints both (the
    limit also as its JSON key ``tau_h_max_physical``)."""
    loaded, p, env = limited
    assert env.tau_h_max_guaranteed <= env.tau_h_max_physical
    assert env.summary()["tau_h_max_physical"] == env.tau_h_max_physical
    _, _, exact = _quick_envelope(build_dir)
    assert exact.tau_h_max_physical is None and "no torque is limited" in exact.physical["sentence"]


def test_the_sampled_data_limit_is_a_witness_no_sampled_controller_beats(build_dir):
    """At the sampled-data limit's state, a hold of dt under the humans +tau and -tau (constant, along the worst
    direction, the same input held) ends at speeds further apart than the speed set is wide once tau is 20 % above
    the limit (one of the two is outside, whatever the input), and closer than that 20 % below it; the envelope's
    guaranteed bound is at most the limit and ``cogsym envelope`` states it (JSON key ``tau_h_max_sampled``)."""
    from cogsym.certify.envelope import _joint_box, _pieces, _plants
    from cogsym.certify.physical import sampled_limit
    from cogsym.symbolic.hold_rows import speed_form

    loaded, p, env = _quick_envelope(build_dir)
    lim = sampled_limit(loaded.with_settings(p), _plants(loaded.with_settings(p), np.random.default_rng(0)), chain=_pieces(loaded).chain,
                        joint_box=_joint_box(loaded))
    assert lim.limited and env.tau_h_max_sampled == pytest.approx(lim.tau_h_max)
    assert env.tau_h_max_guaranteed <= lim.tau_h_max and env.summary()["tau_h_max_sampled"] == env.tau_h_max_sampled
    system = loaded.model.system
    n = system.n
    d = next(d for d in loaded.model.derived if d.name == lim.barrier)
    form = speed_form(d, system)
    x0 = np.zeros(system.nx)
    x0[:n], x0[2 * n:] = lim.q, 0.5
    M = np.asarray(loaded["kinematics"](x=x0)["M"])
    _, _, Vt = np.linalg.svd(form.S @ np.linalg.inv(M))
    xdot = loaded.mapped("plant_xdot", 2)
    u = np.zeros((system.nu, 2))

    def spread(tau: float) -> float:
        th = np.stack([tau * Vt[0], -tau * Vt[0]], axis=1)
        f = lambda x: np.asarray(xdot(x, u, th, np.full((1, 2), lim.alpha), np.zeros((1, 2)), np.zeros((1, 2)),
                                      np.ones((n, 2))))  # noqa: E731
        x, h = np.repeat(x0[:, None], 2, axis=1), lim.dt / 40
        for _ in range(40):
            k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)  # noqa: E702
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return float(np.linalg.norm(form.S @ (x[n:2 * n, 0] - x[n:2 * n, 1])) / (2 * np.sqrt(form.c)))

    assert spread(1.2 * lim.tau_h_max) > 1.0 > spread(0.8 * lim.tau_h_max)
    assert "sampled-data limit" in lim.sentence() and "\n" not in lim.sentence()


def test_motors_too_weak_for_gravity_give_a_physical_limit_of_zero_said_in_one_line(build_dir):
    """With motors of 20 N m the paper's arm at alpha = 1 - eps cannot keep a barrier from crossing against
    gravity even with no human torque: the limit is 0 and its sentence says so."""
    from cogsym.certify.envelope import _joint_box, _pieces, _plants
    from cogsym.certify.physical import physical_limit

    p = Params().override(control={"tau_r_max_Nm": 20.0})
    loaded = load(paper_2link(p), build_dir=build_dir)
    lim = physical_limit(loaded.with_settings(p), _plants(loaded.with_settings(p), np.random.default_rng(0)), chain=_pieces(loaded).chain,
                         joint_box=_joint_box(loaded))
    assert lim.tau_h_max == 0.0 and lim.motors + lim.gravity < 0.0, lim
    assert "even with no human torque" in lim.sentence() and "\n" not in lim.sentence()


def test_a_model_without_a_hard_barrier_has_no_envelope(build_dir):
    p = Params().override(envelope=QUICK)
    soft = Barrier(name="A", h=lambda s: s.A - 0.4, class_k=ClassK.linear(1.0), hard=False, kind="attention")
    loaded = load(ModelSpec("soft_only", PlanarArm.from_params("soft_only", p.arm), p, (soft,)), build_dir=build_dir)
    with pytest.raises(ModelError, match="no hard barrier"):
        compute_envelope(loaded, p)
    # a run of it states no guarantee and still runs
    assert "no hard barrier" in why_no_envelope(loaded)
    assert why_no_envelope(load(paper_2link(p), build_dir=build_dir)) is None


def test_full_correction_authority_lifts_the_physical_limit_of_a_capped_arm(build_dir):
    """With control.tau_r_max_Nm = 150 the paper's arm keeps (1 - alpha) 150 N m at alpha = 1 - eps
    ("scaled"), the whole 150 N m with "full": the same witness search gives a higher limit, and each is the
    closed form of cogsym.certify.physical with that torque."""
    from cogsym.certify.envelope import _joint_box, _pieces, _plants
    from cogsym.certify.physical import physical_limit

    limits = {}
    for mode in ("scaled", "full"):
        p = Params().override(control={"tau_r_max_Nm": 150.0}, safety={"correction_authority": mode})
        loaded = load(paper_2link(p), build_dir=build_dir)
        lim = physical_limit(loaded.with_settings(p), _plants(loaded.with_settings(p), np.random.default_rng(0)), chain=_pieces(loaded).chain,
                             joint_box=_joint_box(loaded), seed=0)
        T = (1.0 - lim.alpha) * loaded.model.tau_r_max(lim.alpha)
        assert np.allclose(T, 150.0 * (1.0 - lim.alpha) if mode == "scaled" else 150.0)
        limits[mode] = lim.tau_h_max
    assert limits["full"] > limits["scaled"] > 0.0, limits
