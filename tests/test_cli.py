"""The command line's checks and summaries (cogsym.cli): integers and output paths are checked before
anything is built or written, and a run that violates only the speed barrier says so."""

from __future__ import annotations


import pytest

from cogsym import cli
from cogsym.sim.trajectory import read



def test_cli_checks_integers_and_out_before_building_or_writing(tmp_path, capsys):
    out = tmp_path / "res"
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--seed", "-5", "--out", str(out), "--build-dir", str(tmp_path / "gen")])
    assert exc.value.code == 2 and "--seed" in capsys.readouterr().err
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert cli.main(["simulate", "--out", str(blocker / "x.npz"), "--build-dir", str(tmp_path / "gen")]) == 2
    assert "cannot be written" in capsys.readouterr().err
    assert cli.main(["run", "--out", str(blocker / "r"), "--build-dir", str(tmp_path / "gen")]) == 2
    assert not out.exists() and not (tmp_path / "gen").exists(), "nothing was built or made"


def test_a_run_that_violates_only_the_speed_barrier_says_so_in_its_summary(tmp_path, build_dir, capsys):
    """No CBF and a low speed bound: h_v goes below zero, the obstacle holds. The first safety count
    is ``hard_violations`` (every hard barrier), not the obstacle's alone; the verdict that ends the
    summary names h_v; --strict exits 1; and a campaign row of the run counts its violating samples."""
    pytest.importorskip("pyarrow", reason="pyarrow is not installed (pip install 'cogsym[campaign]')")
    from cogsym.campaign.runner import outcomes

    cfg = tmp_path / "slow.toml"
    cfg.write_text("[sim]\nT_total_s = 1.0\n[safety]\nv_max_rad_s = 0.5\n")
    run = tmp_path / "run.npz"
    assert cli.main(["simulate", "--method", "no-cbf", "--config", str(cfg), "--out", str(run), "--no-envelope",
                     "--build-dir", str(build_dir)]) == 0
    out = capsys.readouterr().out
    counts = [ln.split() for ln in out.splitlines() if ln.startswith("  ")]
    assert counts[0][0] == "hard_violations" and int(counts[0][1]) > 0, out
    assert ["obstacle_violations", "0"] in counts, out
    assert [ln for ln in out.splitlines() if not ln.startswith("build ")][0].startswith("verdict: nothing is guaranteed")
    status = out.strip().splitlines()[-1]
    assert status.startswith("verdict: HARD BARRIER VIOLATED: 1 of 4 went below zero: v (min -"), status
    assert status.endswith("; held: obs0, obs0_l0_100, obs0_l1_50"), status
    assert cli.main(["simulate", "--method", "no-cbf", "--config", str(cfg), "--out", str(run), "--no-envelope",
                     "--build-dir", str(build_dir), "--strict"]) == 1
    row = outcomes(read(run))
    assert row["violating_samples"] > 0 and row["min_h_v"] < 0 <= row["min_h_obs0"]
