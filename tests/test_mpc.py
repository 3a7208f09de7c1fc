"""The MPC of problem (15): safety, tracking, compiled functions, fallback."""

import numpy as np
import pytest

from cogsym.compare import run_compare
from cogsym.errors import ParameterError
from cogsym.model import build_model
from cogsym.mpc import Mpc, MultipleShooting
from cogsym.params import Params
from cogsym.registry import paper_2link
from cogsym.runtime import load
from cogsym.simulate import RunSpec, simulate

# Without obstacle and disturbance both controllers follow the reference; the MPC
# pays w_tau ||tau||^2 for gravity compensation, which costs it ~1e-4 rad.
TRACK_TOL_RAD = 2e-3
EXTERNAL_RTOL = 1e-12  # the same SX graph, compiled by gcc -O2


@pytest.fixture(scope="module")
def loaded(build_dir):
    return load(paper_2link(), build_dir=build_dir)


@pytest.mark.parametrize("scenario", ("disturbance", "fault"))
def test_mpc_never_enters_the_obstacle(loaded, scenario):
    tr = simulate(loaded, Params(), RunSpec(scenario, "mpc", 1.0, 0))
    assert tr.meta["loop"] == "python" and tr.meta["mpc_solver"] == "fatrop"
    assert np.all(tr["h_obs"] >= 0), f"min h_obs {tr['h_obs'].min():.3e}"
    assert not tr["fallback"].any(), f"{tr['fallback'].sum()} fallback steps"


def test_both_track_without_obstacle_and_disturbance(build_dir):
    p = Params().override(safety={"obstacles_m": [], "tau_h_max_Nm": 0.0}, scenario={"disturbance_windows_s": []},
                          sim={"T_total_s": 6.0})
    loaded = load(paper_2link(p), build_dir=build_dir)
    for method in ("proposed", "mpc"):
        tr = simulate(loaded, p, RunSpec("disturbance", method, 0.0, 0))
        err = np.linalg.norm(tr["q"] - tr["q_d"], axis=1)
        assert err.max() <= TRACK_TOL_RAD, f"{method}: max tracking error {err.max():.2e} rad"


def test_compiled_nlp_functions_equal_casadi(build_dir, rng):
    p = Params().override(mpc={"horizon": 5})
    mpc = Mpc(build_model(paper_2link(p)), p, build_dir=build_dir)
    assert mpc.library is not None
    again = Mpc(build_model(paper_2link(p)), p, build_dir=build_dir)
    assert again.library.reused and again.library.path == mpc.library.path
    for _ in range(200):
        x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(0, 1, 2)])
        u = rng.uniform(-50, 50, 3)
        pr = np.concatenate([[rng.uniform(0.15, 0.85), rng.uniform(0, 1), rng.uniform(0, 1)], rng.uniform(-2, 2, 4)])
        for f_c, f_sx in ((mpc.stage, mpc.stage_sx),):
            for a, b in zip(f_c(x, u, pr), f_sx(x, u, pr)):
                a, b = np.array(a), np.array(b)
                assert np.max(np.abs(a - b)) <= EXTERNAL_RTOL * max(1.0, np.max(np.abs(b)))
            ja, jb = f_c.jacobian(), f_sx.jacobian()
            outs = f_sx(x, u, pr)
            for a, b in zip(ja(x, u, pr, *outs), jb(x, u, pr, *outs)):
                a, b = np.array(a), np.array(b)
                assert np.max(np.abs(a - b)) <= EXTERNAL_RTOL * max(1.0, np.max(np.abs(b)))
        a, b = mpc.terminal(x, pr[3:]), mpc.terminal_sx(x, pr[3:])
        assert abs(float(a) - float(b)) <= EXTERNAL_RTOL * max(1.0, abs(float(b)))


def test_forced_solver_failure_takes_the_flagged_fallback(loaded):
    p = Params().override(mpc={"horizon": 5, "max_iter": 0}, sim={"T_total_s": 0.3})
    tr = simulate(loaded, p, RunSpec("disturbance", "mpc", 1.0, 0))
    assert tr["fallback"].all()
    assert all(s.startswith("fallback: ") and "budget" not in s for s in tr["qp_status"])
    # the fallback is the CBF-QP: the same torque as the proposed method at the first step
    cbf = simulate(loaded, p, RunSpec("disturbance", "proposed", 1.0, 0), loop="python")
    np.testing.assert_allclose(tr["tau_r"][0], cbf["tau_r"][0], rtol=1e-12)


def test_over_budget_solve_falls_back(loaded):
    p = Params().override(mpc={"horizon": 5, "time_budget_s": 1e-9}, sim={"T_total_s": 0.2})
    tr = simulate(loaded, p, RunSpec("fault", "mpc", 1.0, 0))
    assert tr["fallback"].all() and all("over budget" in s for s in tr["qp_status"])


def test_transcription_and_solver_are_choices(build_dir):
    p = Params()
    model = build_model(paper_2link(p))
    mpc = Mpc(model, p, MultipleShooting(N=4, dt_s=0.02, substeps=2), solver="ipopt", compiled=False)
    assert mpc.N == 4 and mpc.solver_name == "ipopt"
    x = np.array([0.3, 0.5, 0.0, 0.0, 0.85, 0.8])
    u, ok, status, iters, wall = mpc.solve(x, 0.5, 0.3, 0.0, np.tile([[0.3], [0.5], [0.0], [0.0]], (1, 5)))
    assert ok and u.shape == (3,)
    with pytest.raises(ParameterError, match="mpc.solver"):
        Mpc(model, p, solver="snopt", compiled=False)
    with pytest.raises(ParameterError, match="loop python"):
        simulate(load(paper_2link(p), build_dir=build_dir), p, RunSpec("fault", "mpc", 1.0, 0), loop="compiled")


def test_compare_writes_table_and_figures(tmp_path, build_dir):
    p = Params().override(sim={"T_total_s": 0.3})
    res = run_compare(p, tmp_path, horizons=(5,), build_dir=build_dir, scenarios=("fault",), log=lambda *_: None)
    methods = [r["method"] for r in res["rows"]]
    assert methods == ["cbf-qp", "cbf-qp (compiled step)", "mpc N=5"]
    for name in ("compare.md", "compare.csv", "figures/compare_paths.png", "figures/compare_time.png"):
        assert (tmp_path / name).is_file(), name
    assert all(r["t_median_us"] > 0 for r in res["rows"])


@pytest.fixture
def rng():
    return np.random.default_rng(17)
