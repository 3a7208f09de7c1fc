"""`cogsym run` and `cogsym simulate` end to end, on a short horizon."""

import csv

import numpy as np
import pytest

from cogsym import cli
from cogsym.declare.params import Params
from cogsym.sim.trajectory import read
from cogsym.study.paper import run_study

SHORT = {
    "sim": {"T_total_s": 2.0},
    "scenario": {"disturbance_windows_s": [[0.5, 1.0]], "fault_start_s": 1.0},
}
FIGURES = ("fig1_paths", "fig2_human_torque", "fig3_barriers", "fig4_authority", "fig5_torques",
           "fig6_tracking", "fig7_fault", "fig7b_fault_paths", "fig8_metrics")


def test_study_writes_every_figure_table_and_run(tmp_path, build_dir):
    res = run_study(Params.from_dict(SHORT), tmp_path, build_dir=build_dir, sweep=(0.2, 1.0), show_progress=False)
    for name in FIGURES:
        f = tmp_path / "figures" / f"{name}.png"
        assert f.is_file() and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for name in ("metrics_disturbance.md", "metrics_disturbance.csv", "metrics_fault.md", "table2.md", "table2.csv",
                 "claims.md", "summary.json"):
        assert (tmp_path / name).is_file(), name
    runs = sorted((tmp_path / "runs").glob("*.npz"))
    assert len(runs) == 9  # 2 scenarios x 3 methods + tau 0.2, and the sweep with the paper's margin alone
    assert len([r for r in runs if r.name.endswith("_paper_margin_only.npz")]) == 2
    assert "paper's margin alone" in (tmp_path / "table2.md").read_text()
    tr = read(runs[0])
    assert tr.meta["params"]["sim"]["T_total_s"] == 2.0
    with (tmp_path / "metrics_disturbance.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["method"] for r in rows] == ["proposed", "fixed-weight", "no-cbf"]
    cspi = {r["method"]: float(r["CSPI"]) for r in rows}
    assert all(0.0 <= v <= 1.0 for v in cspi.values())
    assert len(res.claims) == 11 and all(c["evidence"] for c in res.claims)


def test_cli_simulate_writes_csv(tmp_path, build_dir, capsys):
    cfg = tmp_path / "short.toml"
    cfg.write_text("[sim]\nT_total_s = 0.5\n")
    out = tmp_path / "one.csv"
    rc = cli.main(["simulate", "--scenario", "fault", "--method", "no-cbf", "--tau-h-max", "0.5", "--seed", "2",
                   "--out", str(out), "--config", str(cfg), "--build-dir", str(build_dir), "--no-envelope"])
    assert rc == 0  # the envelope is not what this test holds: tests/test_envelope.py does
    tr = read(out)
    assert tr.meta["method"] == "no-cbf" and tr.meta["tau_h_max_Nm"] == 0.5 and len(tr["t"]) == 50
    assert np.max(np.linalg.norm(tr["tau_h"], axis=1)) <= 0.5 + 1e-12
    assert "violations" in capsys.readouterr().out


def test_cli_unknown_config_key_lists_valid_ones(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[control]\nKpp = 3\n")
    assert cli.main(["simulate", "--config", str(cfg), "--backend", "casadi"]) == 2
    err = capsys.readouterr().err
    assert "control.Kpp" in err and "Kp, Kd" in err


def test_cli_rejects_unknown_method():
    with pytest.raises(SystemExit):
        cli.main(["simulate", "--method", "magic"])


def test_every_command_takes_a_registered_or_a_users_model(tmp_path, build_dir, capsys):
    cfg = tmp_path / "short.toml"
    # a small envelope search: what is tested here is that each command takes the model
    cfg.write_text("[sim]\nT_total_s = 0.5\n[envelope]\nsamples = 500\nrefine_rounds = 1\nhold_states = 10\n")
    out = tmp_path / "three.npz"
    assert cli.main(["simulate", "--model", "planar_3link", "--config", str(cfg), "--out", str(out),
                     "--build-dir", str(build_dir)]) == 0
    tr = read(out)
    assert tr.meta["model"] == "planar_3link" and tr["q"].shape == (50, 3) and np.all(tr["h_obs"] >= 0)
    # a user's own arm in a file of their own, with every command
    user = tmp_path / "myarm.py"
    user.write_text(
        "from cogsym.declare.params import Params\n"
        "from cogsym.declare.spec import paper_spec\n"
        "def arm(params=None):\n"
        "    return paper_spec('myarm', Params.from_dict({'arm': {'masses_kg': [1.2, 0.4]}}, base=params))\n"
    )
    model = f"{user}:arm"
    assert cli.main(["rows", "--model", model, "--build-dir", str(build_dir)]) == 0
    assert "model myarm" in capsys.readouterr().out
    assert cli.main(["simulate", "--model", model, "--config", str(cfg), "--out", str(tmp_path / "u.npz"),
                     "--build-dir", str(build_dir)]) == 0
    assert read(tmp_path / "u.npz").meta["params"]["arm"]["masses_kg"] == [1.2, 0.4]
    assert cli.main(["rows", "--model", "nosuch", "--backend", "casadi"]) == 2
    assert "registered models are paper_2link, planar_3link" in capsys.readouterr().err


def test_the_default_study_reproduces_each_claim_with_its_numbers(tmp_path, build_dir):
    """`cogsym run`'s study with the defaults: every claim of Section 4 is reproduced, and each
    verdict agrees with the numbers recomputed here from the study's own tables and runs (a claim
    whose verdict is flipped, or whose numbers move out of range, fails)."""
    res = run_study(Params(), tmp_path, build_dir=build_dir, show_progress=False)
    verdict = {c["claim"]: c["reproduced"] for c in res.claims}
    assert len(verdict) == 11 and all(verdict.values()), [c for c in res.claims if not c["reproduced"]]
    tabs, t2 = res.tables, res.table2
    v = {(s, m): tabs[s][m]["obstacle_violations"] for s in tabs for m in tabs[s]}
    assert all(v[(s, "no-cbf")] > 100 and v[(s, "proposed")] == 0 == v[(s, "fixed-weight")] for s in tabs)
    taus = sorted(t2)
    assert taus == [0.2, 0.5, 1.0, 1.5]
    for key in ("mean_delta_obs", "max_delta_obs", "J_e"):
        assert np.all(np.diff([t2[t][key] for t in taus]) > 0), key
    assert all(t2[t]["obstacle_violations"] == 0 for t in taus)
    dist = tabs["disturbance"]
    assert min(dist, key=lambda m: dist[m]["CSPI_final"]) == "proposed"
    assert min(dist, key=lambda m: dist[m]["CSPI"]) == "fixed-weight"
    assert dist["proposed"]["AAE"] > dist["fixed-weight"]["AAE"] and dist["proposed"]["CCI"] < dist["fixed-weight"]["CCI"]
    assert 0.0 <= dist["proposed"]["CSPI_final"] < dist["no-cbf"]["CSPI_final"] < dist["fixed-weight"]["CSPI_final"]
    fault = read(tmp_path / "runs" / "fault_proposed_tau1_seed0.npz")
    after = fault["t"] >= Params().scenario.fault_start_s
    assert abs(fault["alpha"][after].min() - Params().authority.eps) < 1e-3


def test_the_barrier_figure_of_many_barriers_is_one_panel_per_kind_naming_the_worst():
    """A 7-joint arm's run has dozens of barriers: the figure groups them by kind (obstacle spheres as
    their least, joint limits, speed, attention), names the barrier that went lowest in each panel's
    title, keeps its legend outside the data and its height capped."""
    from cogsym.sim.trajectory import Trajectory
    from cogsym.study.figures import MAX_HEIGHT_IN, barrier_figure

    kinds = ["obstacle"] * 27 + ["joint_limit"] * 14 + ["velocity", "attention"]
    names = [f"obs0_s{i}" for i in range(27)] + [f"q{i}" for i in range(14)] + ["v", "A"]
    N = 200
    t = np.arange(N) * 0.01
    h = np.ones((N, len(names))) + np.linspace(0, 1, len(names))
    h[120, 13] = -0.02  # obs0_s13 dips below zero once, between samples
    tr = Trajectory({"t": t, "h": h + 0.01, "h_substep_min": h, "disturbed": np.zeros(N, bool)},
                    {"barriers": names, "hard": [True] * 42 + [False], "barrier_kinds": kinds, "label": "many"})
    fig = barrier_figure(tr, "many")
    axes = fig.axes
    assert len(axes) == 4 and fig.get_size_inches()[1] <= MAX_HEIGHT_IN
    titles = [ax.get_title(loc="left") for ax in axes]
    assert titles[0].startswith("obstacles: lowest obs0_s13: -0.02 at t = 1.20 s"), titles
    assert titles[1].startswith("joint limits: lowest q0") and titles[3].startswith("attention (soft)")
    fig.canvas.draw()
    legend = axes[0].get_legend().get_window_extent()
    assert not any(legend.overlaps(ax.get_window_extent()) for ax in axes)  # outside every panel's data
