"""Campaigns (cogsym.campaign): the declaration, Dask against the plain loop, resuming, errors, the report.

Runs here last 1 s of simulated time (base config ``sim.T_total_s = 1``) so that a
campaign of a hundred runs takes a second or two; the shipped campaigns run in
``examples/bench_campaign.py`` and ``cogsym campaign examples/campaigns/*.toml``.
"""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from cogsym.campaign.engine import run_campaign
from cogsym.campaign.spec import campaign_from_dict, load_campaign
from cogsym.campaign.layout import RUNS
from cogsym.cli import main
from cogsym.errors import ParameterError

ROOT = Path(__file__).resolve().parent.parent
#: 1 s runs and a small envelope search (each run's inside_envelope is recorded, not what these tests check)
BASE = {"sim": {"T_total_s": 1.0}, "envelope": {"samples": 500, "refine_rounds": 1, "hold_states": 10}}
SMALL = {
    "campaign": {
        "scenarios": ["disturbance", "fault"], "methods": ["proposed", "fixed-weight"], "tau_h_max": [0.5, 5.0],
        "humans": ["sine", "worst-case", "bang-bang"], "seeds": 2,
        "plant": {"masses_rel": 0.3},
        # a runtime parameter: two points, one build
        "params": {"scenario.tau_h_max_freq_hz": [1.0, 0.5]},
    }
}
N_SMALL = 2 * 2 * 2 * 3 * 2 * 2


def _toml(data: dict) -> str:
    """The few TOML shapes these tests need (tables of scalars and lists)."""
    lines = []

    def table(name, t):
        lines.append(f"[{name}]")
        sub = []
        for k, v in t.items():
            if isinstance(v, dict):
                sub.append((f"{name}.{k}", v))
            else:
                lines.append(f"{json.dumps(k)} = {json.dumps(v)}")
        for n, s in sub:
            table(n, s)

    for name, t in data.items():
        table(name, t)
    return "\n".join(lines) + "\n"


def _rows(out: Path) -> list[dict]:
    t = pq.read_table(out / RUNS)
    return sorted(t.drop(["wall_s"]).to_pylist(), key=lambda r: r["run"])


@pytest.fixture(scope="module")
def reference(tmp_path_factory, build_dir):
    """The small campaign in this process (no Dask): the rows every other path must give."""
    out = tmp_path_factory.mktemp("campaign") / "ref"
    camp = campaign_from_dict(SMALL, BASE, name="small")
    session = run_campaign(camp, out, workers=0, build_dir=build_dir, stream=io.StringIO())
    assert session.complete and session.ran == N_SMALL and session.errors == 0
    return out


def test_a_campaign_declares_its_product_and_plants():
    camp = campaign_from_dict(SMALL, BASE, name="small")
    runs = camp.runs()
    assert camp.size == len(runs) == N_SMALL
    assert [r["run"] for r in runs] == list(range(N_SMALL))
    assert len({r["run_id"] for r in runs}) == N_SMALL
    scales = np.array([r["mass_scale"] for r in runs])
    assert scales.shape == (N_SMALL, 2) and np.all((scales >= 0.7) & (scales <= 1.3)) and np.std(scales) > 0.1
    # both points meet the same plants: the plant does not depend on the parameter point
    by_point = {}
    for r in runs:
        by_point.setdefault(r["point"], []).append(r["mass_scale"])
    a, b = by_point.values()
    assert a == b
    # a sample keeps the runs' numbers and specs (the seed draws the sample and the plants)
    sampled = campaign_from_dict({"campaign": SMALL["campaign"] | {"samples": 10, "seed": 3}}, BASE).runs()
    full = campaign_from_dict({"campaign": SMALL["campaign"] | {"seed": 3}}, BASE).runs()
    assert len(sampled) == 10 and all(s == full[s["run"]] for s in sampled)
    assert full != runs
    corners = campaign_from_dict({"campaign": SMALL["campaign"] | {"plant": {"masses_rel": 0.3, "masses": "corners"}}},
                                 BASE).runs()
    assert {v for r in corners for v in r["mass_scale"]} == {0.7, 1.3}


BAD = [
    ({"campaign": {"model": ["paper_2link"]}}, "unknown key campaign.model"),
    ({"campaign": {"methods": []}}, "campaign.methods = [] is not allowed: expected a non-empty list of proposed"),
    ({"campaign": {"humans": ["sine", "nobody"]}}, "campaign.humans = ['sine', 'nobody']: 'nobody' is not allowed: "
                                                   "expected one of sine"),
    ({"campaign": {"tau_h_max": [1.0, -2.0]}}, "campaign.tau_h_max = [1.0, -2.0]: -2.0 is not allowed: "),
    ({"campaign": {"tau_h_max": []}}, "campaign.tau_h_max = [] is not allowed"),
    ({"campaign": {"seeds": [1, "two"]}}, "campaign.seeds = [1, 'two']: expected a count in [1, 2^63 - 1]"),
    ({"campaign": {"samples": 2.5}}, "campaign.samples = 2.5: expected an integer"),
    ({"campaign": {"plant": {"mass": 0.1}}}, "unknown key campaign.plant.mass: valid keys of [campaign.plant] are"),
    ({"campaign": {"plant": 0.1}}, "campaign.plant = 0.1: expected a table"),
    ({"campaign": {"seeds": 0}}, "campaign.seeds = 0"),
    ({"campaign": {"params": {"control.Kpp": [1.0]}}}, "unknown parameter control.Kpp"),
    ({"campaign": {"params": {"control.Kp": [100.0, -1.0]}}}, "campaign.params.\"control.Kp\" = -1.0"),
    ({"campaign": {"params": {"control.Kp": 100.0}}}, "expected a list"),
    ({"campaign": {"plant": {"masses_rel": 1.5}}}, "campaign.plant.masses_rel = 1.5"),
    ({"campaign": {"samples": 100000}}, "campaign.samples = 100000 is more than"),
    ({"campaign": {"tau_h_max": [1, 1.0]}}, "campaign.tau_h_max lists 1.0 twice"),
    ({"campaign": {"params": {"control.Kp": [100, 100.0]}}}, "lists 100.0 twice"),
    ({"campaign": {"params": {"safety.tau_h_max_Nm": [1.0, 2.0]}}}, "list the bounds there"),
    ({"campaign": {}, "control": {"Kp": 1.0}}, "unknown table [control]"),
    ({"campaign": {"params": {"control.Kp": [1e5]}}}, "the sampled computed-torque loop is unstable"),
    # planar_3link's factory sets its own obstacle radius: a sweep of it would run 0.2 every time
    ({"campaign": {"models": ["planar_3link"], "params": {"safety.d_safe_m": [0.25, 0.3]}}},
     "model 'planar_3link' sets safety.d_safe_m itself (0.2)"),
    ({"campaign": {"plant": {"engine": "mujoco"}}}, "model 'paper_2link' is not declared from a URDF"),
    # each value valid alone, but not together (P2 < P1): the point is checked whole
    ({"campaign": {"params": {"authority.P1": [0.7, 0.6], "authority.P2": [0.5, 0.65]}}},
     "model 'paper_2link' at authority.P1=0.6, authority.P2=0.65"),
]


@pytest.mark.parametrize("data, message", BAD, ids=[m for _, m in BAD])
def test_a_bad_campaign_fails_before_any_run(tmp_path, capsys, data, message):
    path = tmp_path / "bad.toml"
    path.write_text(_toml(data))
    out = tmp_path / "out"
    assert main(["campaign", str(path), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists(), "nothing may be created before the campaign is valid"


@pytest.mark.parametrize("command, out", ((["simulate"], "run.npz"), (["compare", "--horizons", "5"], "cmp")))
def test_a_config_value_the_factory_replaces_is_refused_by_every_command(tmp_path, capsys, command, out):
    """cogsym simulate and compare refuse a --config value the model's factory sets itself (here
    planar_3link's obstacle radius), as campaigns do, instead of silently running the factory's."""
    path = tmp_path / "radius.toml"
    path.write_text("[safety]\nd_safe_m = 0.25\n")
    out = tmp_path / out
    assert main([*command, "--model", "planar_3link", "--config", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "model 'planar_3link' sets safety.d_safe_m itself (0.2), so 0.25 would not be run" in err, err
    assert not out.exists()


def test_arm_values_a_urdf_arm_does_not_use_are_refused(tmp_path, capsys):
    """[arm] masses for a URDF arm (whose masses are the URDF's) are refused; its gravity is used."""
    pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")
    path = tmp_path / "arm.toml"
    path.write_text("[arm]\nmasses_kg = [2.0, 1.0]\n")
    assert main(["simulate", "--model", "panda", "--config", str(path), "--out", str(tmp_path / "r.npz")]) == 2
    assert "so arm.masses_kg would not be used" in capsys.readouterr().err


def test_dask_on_a_local_cluster_gives_the_rows_of_the_plain_loop(reference, tmp_path, build_dir):
    from distributed import LocalCluster

    camp = campaign_from_dict(SMALL, BASE, name="small")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        s = run_campaign(camp, tmp_path / "dask", scheduler=cluster.scheduler_address, build_dir=build_dir,
                         stream=io.StringIO())
    assert s.complete and s.ran == N_SMALL and s.errors == 0
    assert _rows(tmp_path / "dask") == _rows(reference)
    rows = _rows(reference)
    assert all(r["error"] == "" and r["loop"] == "compiled" and r["build"].startswith("paper_2link-") for r in rows)
    assert any(r["violating_substeps"] for r in rows) or all(r["min_h_v"] >= 0 for r in rows)


def test_a_killed_campaign_resumes_with_one_row_per_run(tmp_path, build_dir, monkeypatch):
    """SIGKILL (no chance to clean up) part-way, then the same command: every run once, the same results.

    The campaign's second model's runs block while a marker file exists (its factory, imported by the
    campaign, wraps the runner's simulate: the 13th run of the process is the second model's first),
    so the kill lands, deterministically, once the first model's 12 runs are written and before any
    of the second's."""
    marker, calls = tmp_path / "block", tmp_path / "calls"
    factory = tmp_path / "blocker.py"
    factory.write_text(textwrap.dedent(f"""
        import os, time
        from pathlib import Path
        import cogsym.campaign.runner as runner
        from cogsym.declare.registry import paper_2link

        def _blocking(simulate):
            def run(*args, **kw):
                counter = Path({str(calls)!r})
                n = int(counter.read_text() or 0) + 1 if counter.exists() else 1
                counter.write_text(str(n))
                if n > 12 and os.path.exists({str(marker)!r}):
                    time.sleep(3600)
                return simulate(*args, **kw)
            run.blocking = True
            return run

        if not getattr(runner.simulate, "blocking", False):  # the file is executed at each import
            runner.simulate = _blocking(runner.simulate)

        def arm(params=None):
            return paper_2link(params)
    """))
    data = {"campaign": {"models": ["paper_2link", f"{factory}:arm"], "scenarios": ["disturbance"],
                         "humans": ["sine", "bang-bang"], "seeds": 6, "batch_size": 1, "plant": {"masses_rel": 0.3}}}
    spec = tmp_path / "two.toml"
    spec.write_text(_toml(data))
    base = tmp_path / "base.toml"
    base.write_text(_toml(BASE))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cogsym.cli", "campaign", str(spec), "--out", str(out), "--config", str(base),
           "--workers", "0", "--build-dir", str(build_dir)]
    marker.write_text("")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while proc.poll() is None and len(list((out / RUNS).glob("part-*"))) < 12 and time.monotonic() < deadline:
        time.sleep(0.05)
    while proc.poll() is None and not (calls.exists() and calls.read_text() == "13") and time.monotonic() < deadline:
        time.sleep(0.05)  # the second model's first run has started, and blocks
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert len(pq.read_table(out / RUNS)) == 12
    marker.unlink()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "24 runs, 12 already in" in res.stderr
    rows = _rows(out)
    assert [r["run"] for r in rows] == list(range(24))
    ref = tmp_path / "ref"
    import cogsym.campaign.runner as runner

    monkeypatch.setattr(runner, "simulate", runner.simulate)  # the factory wraps it in this process too: undone after
    run_campaign(campaign_from_dict(data, BASE, name="two"), ref, workers=0, build_dir=build_dir, stream=io.StringIO())
    assert rows == _rows(ref)
    assert len(list((out / RUNS).glob("part-*"))) == 1, "a finished campaign is compacted into one part"
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "nothing to run" in again.stdout and _rows(out) == rows


def test_a_run_that_raises_is_an_error_row_and_retry_errors_reruns_it(reference, tmp_path, build_dir, monkeypatch):
    import cogsym.campaign.runner as runner

    real = runner.simulate

    def flaky(loaded, params, run, **kw):
        if run.seed == 1 and run.human == "bang-bang":
            raise RuntimeError("injected failure")
        return real(loaded, params, run, **kw)

    camp = campaign_from_dict(SMALL, BASE, name="small")
    monkeypatch.setattr(runner, "simulate", flaky)
    s = run_campaign(camp, tmp_path / "out", workers=0, build_dir=build_dir, stream=io.StringIO())
    bad = [r for r in _rows(tmp_path / "out") if r["error"]]
    assert s.complete and s.errors == len(bad) == N_SMALL // 6
    assert all(r["error"] == "RuntimeError: injected failure" and r["J_e"] is None and r["build"] for r in bad)
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert f"{len(bad)} runs raised" in summary and "RuntimeError: injected failure" in summary
    monkeypatch.setattr(runner, "simulate", real)
    s = run_campaign(camp, tmp_path / "out", workers=0, build_dir=build_dir, stream=io.StringIO(), retry_errors=True)
    assert s.ran == len(bad) and s.errors == 0
    assert _rows(tmp_path / "out") == _rows(reference)


def test_a_worker_that_dies_is_replaced_and_its_runs_retried(tmp_path, build_dir):
    from distributed import LocalCluster

    marker = tmp_path / "die-once"
    marker.write_text("")
    factory = tmp_path / "fragile.py"
    factory.write_text(textwrap.dedent(f"""
        import os
        from cogsym.declare.registry import paper_2link

        def arm(params=None):
            try:
                from distributed import get_worker
                get_worker()
            except ValueError:  # not in a worker: the campaign's own checks
                return paper_2link(params)
            if os.path.exists({str(marker)!r}):
                os.remove({str(marker)!r})
                os._exit(1)  # the worker process dies while loading the model
            return paper_2link(params)
    """))
    data = {"campaign": {"models": [f"{factory}:arm"], "scenarios": ["disturbance"], "seeds": 4,
                         "humans": ["sine", "noise"]}}
    camp = campaign_from_dict(data, BASE, name="fragile")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        s = run_campaign(camp, tmp_path / "out", scheduler=cluster.scheduler_address, build_dir=build_dir,
                         stream=io.StringIO())
    assert not marker.exists(), "the worker never died: the test tested nothing"
    rows = _rows(tmp_path / "out")
    assert s.complete and len(rows) == 8 and all(r["error"] == "" for r in rows)


def test_a_run_that_kills_every_worker_is_an_error_row_and_the_rest_finish(tmp_path, build_dir):
    import dask
    from distributed import LocalCluster

    factory = tmp_path / "deadly.py"
    factory.write_text(textwrap.dedent("""
        import os
        from cogsym.declare.registry import paper_2link

        def arm(params=None):
            try:
                from distributed import get_worker
                get_worker()
            except ValueError:  # not in a worker: the campaign's own checks
                return paper_2link(params)
            if params.control.Kp == 77.0:
                os._exit(1)  # every worker that loads this point dies
            return paper_2link(params)
    """))
    data = {"campaign": {"models": [f"{factory}:arm"], "scenarios": ["disturbance"], "seeds": 2,
                         "params": {"control.Kp": [100.0, 77.0]}}}
    camp = campaign_from_dict(data, BASE, name="deadly")
    # a task may take part in no worker death before Dask gives up on it (default 3: the test would take 4x as long)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            s = run_campaign(camp, tmp_path / "out", scheduler=cluster.scheduler_address, build_dir=build_dir,
                             stream=io.StringIO())
    rows = _rows(tmp_path / "out")
    assert s.complete and len(rows) == 4
    for r in rows:
        if "Kp=77" in r["point"]:
            assert r["error"].startswith("KilledWorker: the run killed every worker that ran it, alone"), r["error"]
        else:
            assert r["error"] == "" and r["J_e"] > 0


def test_from_row_reruns_a_row_and_says_it_matches(reference, tmp_path, capsys, build_dir):
    worst = min(_rows(reference), key=lambda r: r["min_h_v"])
    code = main(["simulate", "--from-row", f"{reference / RUNS}:{worst['run']}", "--build-dir", str(build_dir),
                 "--out", str(tmp_path / "again.npz")])
    out = capsys.readouterr().out
    assert code == 0 and "matches the row (25 outcome columns)" in out, out  # 15 + min_h, max_slack of 5 rows
    assert (tmp_path / "again.npz").is_file()
    assert main(["simulate", "--from-row", f"{reference / RUNS}:{worst['run']}", "--human", "noise"]) == 2
    assert "--from-row gives the run's --human" in capsys.readouterr().err
    assert main(["simulate", "--from-row", f"{reference / RUNS}:{N_SMALL}"]) == 2
    assert f"has no run {N_SMALL}" in capsys.readouterr().err


def test_the_report_counts_what_the_rows_say(reference):
    rows = _rows(reference)
    summary = json.loads((reference / "summary.json").read_text())
    total = sum(p["runs_violating_substeps"] for p in summary["points"].values())
    assert total == sum(1 for r in rows if r["violating_substeps"])
    assert sum(g["runs"] for g in summary["groups"].values()) == N_SMALL
    worst = summary["worst"]["v"]
    assert [w["run"] for w in worst] == [r["run"] for r in sorted(rows, key=lambda r: r["min_h_v"])[:10]]
    md = (reference / "summary.md").read_text()
    for section in ("## Hard-barrier violations", "## Distribution of min h", "## The worst runs", "## Throughput"):
        assert section in md
    assert f"cogsym simulate --from-row {reference}/{RUNS}:{worst[0]['run']}" in md
    for fig in ("violations.png", "min_h_obs0.png", "min_h_v.png"):
        assert (reference / "figures" / fig).stat().st_size > 1000


def test_another_campaign_is_refused_in_the_same_directory(reference, capsys, tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(_toml({"campaign": SMALL["campaign"] | {"seeds": 3}}))
    base = tmp_path / "base.toml"
    base.write_text(_toml(BASE))
    before = _rows(reference)
    assert main(["campaign", str(other), "--out", str(reference), "--config", str(base), "--workers", "0"]) == 2
    assert "holds another campaign" in capsys.readouterr().err
    assert _rows(reference) == before


def test_the_shipped_campaigns_are_valid():
    for path in sorted((ROOT / "examples" / "campaigns").glob("*.toml")):
        camp = load_campaign(path)
        assert camp.size >= 1, path
    safety = load_campaign(ROOT / "examples" / "campaigns" / "safety.toml")
    assert safety.size >= 10_000 and set(safety.tau_h_max) == {0.2, 0.5, 1.0, 1.5, 2.0, 5.0}
    with pytest.raises(ParameterError):
        load_campaign(ROOT / "examples" / "campaigns" / "missing.toml")


def test_the_eta_counts_from_the_first_run_done_not_from_the_build(monkeypatch):
    """A campaign's first run carries the model's build and envelope (28 s here), the next ones 2 s each: the
    time left after 2 of 12 is 10 runs at 2 s, not 10 runs at the 15 s a run has taken on average."""
    import io

    from cogsym import progress

    now = [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    bar = progress.Progress(12, unit="runs", stream=io.StringIO())
    now[0] = 28.0
    bar.update(1)
    assert "ETA --" in bar._text
    now[0] = 30.0
    bar.update(2)
    assert "0.5 runs/s  ETA 0m20s" in bar._text, bar._text


def test_a_campaigns_first_line_after_its_builds_is_its_verdict_and_dask_says_the_same(tmp_path, build_dir):
    """Before any run: how many runs lie inside their envelope, and why the others do not, grouped by
    kind with a count and the first run of each; the same line from the cluster as from this process."""
    from distributed import LocalCluster

    # two builds: the cluster finishes their checks in any order, and the line is the same
    data = {"campaign": {"scenarios": ["disturbance"], "methods": ["proposed", "no-cbf"], "tau_h_max": [0.5, 50.0],
                         "humans": ["sine"], "seeds": 2, "params": {"control.Kp": [100.0, 90.0]}}}
    camp = campaign_from_dict(data, BASE, name="verdict")
    stream = io.StringIO()
    s = run_campaign(camp, tmp_path / "here", workers=0, build_dir=build_dir, stream=stream)
    lines = stream.getvalue().splitlines()
    at = next(i for i, line in enumerate(lines) if "to run (this process)" in line)
    assert lines[at + 1 : at + 4] == ["campaign verdict: envelopes 1/2 checked", "campaign verdict: envelopes 2/2 checked",
                                      f"campaign verdict: {s.verdict}"], lines
    rows = _rows(tmp_path / "here")
    inside = [r["run"] for r in rows if r["inside_envelope"]]
    assert inside and all(r["method"] == "proposed" and r["tau_h_max"] == 0.5 for r in rows if r["run"] in inside)
    assert s.verdict.startswith(f"verdict: {len(inside)} of {len(rows)} runs inside their envelope, every step "
                                "feasible and every hard barrier >= 0"), s.verdict
    no_cbf = [r["run"] for r in rows if r["method"] == "no-cbf"]
    assert f"{len(no_cbf)} runs (e.g. run {no_cbf[0]}): method 'no-cbf' is not the CBF-QP the envelope covers" \
        in s.verdict, s.verdict
    above = [r["run"] for r in rows if r["method"] == "proposed" and r["tau_h_max"] == 50.0]
    assert f"{len(above)} runs (e.g. run {above[0]}): tau_h_max = 50 N m is above the envelope's" in s.verdict
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        d = run_campaign(camp, tmp_path / "dask", scheduler=cluster.scheduler_address, build_dir=build_dir,
                         stream=io.StringIO())
    assert d.verdict == s.verdict


def test_a_campaigns_last_line_is_its_verdict_over_every_run(reference, tmp_path, build_dir):
    """It counts the runs with a hard barrier below zero at a sample or between samples (not the obstacle's
    count alone), says how many lay inside their envelope and how many are no-cbf's, and names a run to simulate
    again; --strict counts only the runs of a safety filter."""
    from cogsym.cli import _campaign_verdict

    rows = _rows(reference)
    assert not any(r["violating_samples"] or r["violating_substeps"] for r in rows)
    assert _campaign_verdict(reference) == (f"verdict: every hard barrier held in all {len(rows)} runs (at the "
                                            "samples and between them)", 0)
    # no CBF and a low speed bound: h_v goes below zero in every run, the obstacle may hold
    slow = campaign_from_dict({"campaign": {"scenarios": ["disturbance"], "methods": ["no-cbf", "proposed"],
                                            "tau_h_max": [0.5], "humans": ["sine"], "seeds": 1}},
                              {"sim": {"T_total_s": 1.0}, "safety": {"v_max_rad_s": 0.5}, "envelope": BASE["envelope"]},
                              name="slow")
    out = tmp_path / "slow"
    assert run_campaign(slow, out, workers=0, build_dir=build_dir, stream=io.StringIO()).complete
    bad = [r for r in _rows(out) if r["violating_samples"] or r["violating_substeps"]]
    assert [r["method"] for r in bad][:1] == ["no-cbf"]
    line, guarded = _campaign_verdict(out)
    inside = sum(1 for r in bad if r["inside_envelope"])
    assert line.startswith(f"verdict: HARD BARRIER VIOLATED in {len(bad)} of 2 runs: {inside} of them inside their "
                           f"envelope, 1 no-cbf (the unfiltered baseline)"), line
    assert guarded == len(bad) - 1
