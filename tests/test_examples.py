"""Every example runs (with a short horizon) so that none of them rots."""

import json
import math
import runpy
import tomllib
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _main(name: str):
    return runpy.run_path(str(EXAMPLES / name), run_name="cogsym_example")["main"]


def _printed(capsys) -> dict:
    """The JSON object a benchmark prints as its last line (what docs/record.py keeps)."""
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _timing(t: dict) -> None:
    """A timing summary: finite, non-negative, its median at most its p99."""
    assert 0 <= t["median_us"] <= t["p99_us"] < math.inf, t


def test_row_costs_counts_every_hard_row_of_a_model():
    res = _main("row_costs.py")(["--model", "paper_2link"])
    hard = [k[: -len("_hold_margin")] for k in res if k.endswith("_hold_margin")]
    assert "paper_2link_v" in hard and "paper_2link_obs0" in hard, hard
    for row in hard:
        assert res[f"{row}_hold_margin"] >= res[f"{row}_added"] > 0 and res[f"{row}_psi"] > 0
    assert res["paper_2link_control_instructions"] > res["paper_2link_rows_instructions"] > 0


def test_bench_rows_runs_and_reports_every_number(capsys):
    res = _main("bench_rows.py")(["--samples", "20", "--batch", "5"])
    for key in ("rows_cffi_bound", "rows_cffi_dict", "rows_casadi_function", "python_empty_call"):
        _timing(res[key])
    assert 0 <= res["derive_s"] <= res["derive_generate_compile_s"] < math.inf
    # the timed paths compute the same rows: compiled C against CasADi's interpreter, equal to rounding
    assert res["paths_max_rel_diff"] <= 1e-12, res["paths_max_rel_diff"]
    assert _printed(capsys) == json.loads(json.dumps(res))


def test_bench_closed_loop_runs(capsys):
    res = _main("bench_closed_loop.py")(["--runs", "1", "--T", "0.3"])
    assert set(res) == {"proposed", "fixed-weight", "no-cbf"}
    assert all(r["steps"] == 30 and 0 <= r["wall_min_s"] <= r["wall_median_s"] < math.inf for r in res.values())
    assert res["proposed"]["qp_median_us"] > 0 and res["no-cbf"]["qp_median_us"] == 0  # no-cbf solves no QP
    assert res["proposed"]["min_hard_h"] >= 0 and res["fixed-weight"]["min_hard_h"] >= 0, res
    assert _printed(capsys) == json.loads(json.dumps(res))


def test_bench_fast_loop_prints_the_required_keys(capsys):
    res = _main("bench_fast_loop.py")(["--reps", "2", "--scenario-runs", "1", "--python-runs", "1", "--T", "0.3",
                                       "--stride", "5"])
    for path in ("step_c", "step_c_margins_off", "step_c_uncertainty", "step_py", "step_py_call", "step_clarabel"):
        _timing({"median_us": res[f"{path}_median_us"], "p99_us": res[f"{path}_p99_us"]})
    assert res["states"] == res["steps_per_scenario"] // 5 == 6  # --T 0.3 at dt 0.01, every 5th state
    # the timed C step answers what the Python controller does on the same states, to the fast loop's
    # tolerance for a replayed closed-loop step (REPLAY_RTOL, tests/test_fastloop.py)
    assert res["agree_max_rel"] <= 1e-5 and res["agree_states_over_1e-6"] <= res["states"], res
    assert 0 < res["scenario_compiled_ms"] < math.inf and 0 < res["scenario_python_ms"] < math.inf
    assert _printed(capsys) == json.loads(json.dumps(res))


def test_qp_accuracy_runs_and_cogsym_formulation_is_accurate():
    res = _main("qp_accuracy.py")(["--states", "60"])
    assert res["not_solved"]["cogsym"] == 0
    assert res["worst"]["cogsym"] <= 1e-6  # the agreement tests/test_fastloop.py relies on


def test_envelope_sweep_prints_a_line_per_box_and_seed(capsys, build_dir):
    res = _main("envelope_sweep.py")(["--masses-rel", "0", "0.1", "--seeds", "0", "1", "--samples", "300",
                                      "--rounds", "1", "--hold-states", "10", "--build-dir", str(build_dir)])
    rows = res["rows"]
    assert [r["masses_rel"] for r in rows] == [0.0, 0.0, 0.1, 0.1]
    assert all(r["valid"] and 0 <= r["tau_h_max_guaranteed"] < 20 for r in rows), rows
    for r, spread in res["spread"].items():
        bounds = [row["tau_h_max_guaranteed"] for row in rows if row["masses_rel"] == float(r)]
        assert spread == pytest.approx((max(bounds) - min(bounds)) / min(bounds)), (r, bounds)
    assert _printed(capsys) == json.loads(json.dumps(res))


def test_envelope_edge_steps_the_state_that_closes_the_envelope(capsys, build_dir):
    """At +-30% masses the step finds no input meeting every hard row with its margins at the
    witness (docs/theory/safety.md, "Measured envelopes"), and with the sampled-data margin off it does."""
    rows = _main("envelope_edge.py")(["--masses-rel", "0.3", "--obstacle-points", "end_effector",
                                      "--build-dir", str(build_dir)])
    on, off = rows
    assert on["sampled_data_margin"] and on["status"] != 0 and not off["sampled_data_margin"] and off["status"] == 0
    assert "MARGIN_UNMET" in capsys.readouterr().out


def test_bench_mpc_replays_both_solvers(capsys, build_dir):
    res = _main("bench_mpc.py")(["--horizon", "5", "--T", "0.3", "--opt", "O1", "--build-dir", str(build_dir)])
    assert res["steps"] == 30
    for name in ("compiled -O1", "reference"):
        assert res[name]["failed"] == 0 and 0 < res[name]["median_ms"] < math.inf, name
    assert 0 <= res["compiled -O1"]["build_s"] < math.inf
    # the same NLP and derivatives (to rounding) take the same iterations on the same states;
    # rounding can move one marginal solve by an iteration (1 of 3000 at N = 20, T = 30 s)
    diff = abs(res["compiled -O1"]["iterations_mean"] - res["reference"]["iterations_mean"]) * res["steps"]
    assert diff <= 2, f"{diff:.0f} iterations apart over {res['steps']} solves"
    assert _printed(capsys)["steps"] == res["steps"]


def test_compare_runs_finds_equal_and_different_studies(tmp_path, build_dir, capsys):
    import numpy as np

    from cogsym.declare.params import Params
    from cogsym.study.paper import run_study

    p = Params.from_dict({"sim": {"T_total_s": 0.3}})
    for name in ("a", "b"):
        run_study(p, tmp_path / name, build_dir=build_dir, sweep=(1.0,), show_progress=False)
    compare_runs = _main("compare_runs.py")
    assert compare_runs([str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    assert capsys.readouterr().out.strip().endswith(" same, 0 different")
    run = next((tmp_path / "b" / "runs").glob("*.npz"))
    with np.load(run) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["q"] = np.nextafter(arrays["q"], np.inf)  # one unit in the last place of the file's dtype
    np.savez_compressed(run, **arrays)
    assert compare_runs([str(tmp_path / "a"), str(tmp_path / "b")]) == 1
    assert "arrays differ: q" in capsys.readouterr().out


def test_bench_campaign_times_every_way(capsys, build_dir, tmp_path):
    # the shipped campaign with a small envelope search (its [campaign.params] is the file's last table)
    campaign = tmp_path / "safety.toml"
    campaign.write_text((EXAMPLES / "campaigns" / "safety.toml").read_text()
                        + '"envelope.samples" = [500]\n"envelope.refine_rounds" = [1]\n"envelope.hold_states" = [10]\n')
    res = _main("bench_campaign.py")(["--campaign", str(campaign), "--runs", "6", "--repeats", "1",
                                      "--build-dir", str(build_dir)])
    assert res["runs"] == 6  # every way ran every run (the script asserts each session completed)
    assert all(0 < res[f"{w}_runs_per_s"] < math.inf for w in ("plain", "dask1", "dask2"))
    assert _printed(capsys)["runs"] == 6


def test_shipped_configs_are_valid():
    """Every examples/configs/*.toml reads as parameters (a --config or a --plant-config); the
    plant configs change only the masses of the default model's arm."""
    from cogsym.declare.params import Params
    from cogsym.sim.plants import plant_arm

    configs = sorted((EXAMPLES / "configs").glob("*.toml"))
    assert configs
    for path in configs:
        params = Params.from_toml(path)
        if path.name.startswith("plant_"):
            assert set(tomllib.loads(path.read_text())) == {"arm"}, f"{path}: a --plant-config has only [arm]"
            scale, same_otherwise = plant_arm(Params(), params)
            assert scale is not None and same_otherwise, path


def test_robust_budget_finds_the_panda_rows_the_paper_gains_leave_short(capsys):
    """The reason the Panda's class-K gains are 20 (cogsym/declare/registry.py:ARMS): with the
    human at 1 N m and +-30% masses, the paper's 5 leave rows short where the study starts, 20 none."""
    budget = _main("robust_budget.py")
    ours = {r["row"]: r for r in budget(["--model", "panda"])}
    paper = {r["row"]: r for r in budget(["--model", "panda", "--class-k", "5"])}
    assert min(r["left"] for r in ours.values()) > 0.0, ours
    short = {name for name, r in paper.items() if r["left"] < 0.0}
    assert {"obs0_ee", "obs0_hand", "q6"} <= short, short
    # the same state and torque: only the class-K part of each row differs
    for name, r in ours.items():
        assert r["human"] == pytest.approx(paper[name]["human"]) and r["masses"] == pytest.approx(paper[name]["masses"])
    assert "rows with left < 0: 0 of 10" in capsys.readouterr().out


def test_feasibility_certificate_sorts_a_runs_infeasible_steps(build_dir, capsys):
    """The 2-link arm against the worst-case human at 10 N m, +-30% masses (the mass margin only,
    convex in u): every step that relaxed its hard rows is proved infeasible for every input in the
    box by the script's certificate; the step never relaxes rows that an input could meet."""
    import json

    from cogsym.compile.runtime import load
    from cogsym.declare.params import Params
    from cogsym.declare.registry import paper_2link
    from cogsym.sim.simulate import RunSpec, simulate

    tables = {"uncertainty": {"masses_rel": 0.3}, "control": {"tau_r_max_Nm": 150.0},
              "safety": {"sampled_data_margin": False}}
    p = Params().override(**tables)
    tr = simulate(load(paper_2link(p), build_dir=build_dir), p, RunSpec("disturbance", "proposed", 10.0, 0,
                                                                          human="worst-case"))
    script = runpy.run_path(str(EXAMPLES / "feasibility_certificate.py"), run_name="cogsym_example")
    row = {"model": "paper_2link", "params": json.dumps(tables), "method": "proposed", "tau_h_max": 10.0}
    result = script["certify"](row, tr, str(build_dir), stride=50)
    verdicts = [b.verdict for b in result["boxed"].values()]
    assert result["infeasible"] > len(result["steps"]) > 0
    assert verdicts and set(verdicts) == {"infeasible"}, verdicts
    assert all(b.lower <= b.upper for b in result["boxed"].values())
    script["report"](result, tr)
    out = capsys.readouterr().out
    assert f"{result['infeasible']} infeasible steps" in out and f"proved infeasible {verdicts.count('infeasible')}," in out
