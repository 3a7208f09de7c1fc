"""The exported real-time harness and the exports of the registry's arms (``build.py --export DIR
--harness``): every part compiles with -Wall -Wextra -Werror and runs, the loop allocates nothing,
the worst-case human leaves the hard barriers non-negative over a short run (1.5 s) on the model's
own plant (the Panda is registered without the sampled-data margin, so over long runs the hold can
take the speed barrier slightly below zero: docs/results/realtime.md), a violation is reported,
and bad input is refused by name. Nothing here asserts a time: the deadline is set far beyond any
step."""

from __future__ import annotations

import json
import math
import subprocess

import pytest

from cogsym import Status, build_model, export, model_spec, save_mujoco_plant
from cogsym.errors import ParameterError

pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'cogsym[robots]')")

#: -O0: the same code and warnings (-Wall -Wextra -Werror) in a fifth of -O2's compile time
FAST = "OPT=-O0"


@pytest.fixture(scope="module")
def panda_export(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    where = export(build_model(model_spec("panda")), out / "panda", harness=True)
    subprocess.run(["make", "-j2", FAST], cwd=where, check=True, capture_output=True, text=True)
    return where


def _harness(where, *args, check=True):
    proc = subprocess.run([str(where / "panda_harness"), "--no-fifo", "--deadline-us", "1e6", *args],
                          cwd=where, capture_output=True, text=True)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def _summary(proc) -> dict:
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_arms_exports_link_and_run(panda_export, tmp_path):
    """Every part of a split model's C is in the export and its Makefile; the example runs all 25 samples."""
    ur5 = export(build_model(model_spec("ur5")), tmp_path / "ur5")
    subprocess.run(["make", "-j2", FAST], cwd=ur5, check=True, capture_output=True, text=True)
    for where, name in ((panda_export, "panda"), (ur5, "ur5")):
        parts = sorted(p.name for p in where.glob("*_casadi.c"))
        assert len(parts) >= 1 and all(p[:-2] + ".o" in (where / "Makefile").read_text() for p in parts)
        run = subprocess.run([f"./{name}_example"], cwd=where, check=True, capture_output=True, text=True)
        lines = run.stdout.strip().splitlines()
        assert [int(line.split()[0]) for line in lines] == list(range(25)), name
        statuses = [Status(int(line.split()[1])) for line in lines]
        # the samples lie about q = 0, not the arm's home, so some start inside a barrier and are relaxed;
        # none may fail to evaluate, and every torque is finite
        assert not any(s & (Status.FUNCTION_FAILED | Status.NONFINITE_INPUT | Status.ROWS_NOT_FINITE) for s in statuses)
        n = build_model(model_spec(name)).system.n
        assert all(math.isfinite(float(v)) for line in lines for v in line.split()[2 : 2 + n + 1]), name
    assert len(list(panda_export.glob("*_casadi.c"))) > 1, "the Panda's C comes in parts"


def test_the_harness_runs_the_worst_case_human_without_allocating_or_violating(panda_export):
    proc = _harness(panda_export, "--model", "panda_plant.xml", "--steps", "1500", "--human", "worst-case",
                    "--json", "summary.json")
    s = _summary(proc)
    assert s == json.loads((panda_export / "summary.json").read_text())
    assert s["steps"] == 1500 and not s["stopped"]
    assert s["allocations_counted"] and s["allocations_in_loop"] == 0
    assert s["h_min"] >= 0.0 and s["h_min_between_samples"] >= 0.0 and not s["hard_violation"], s
    assert s["fallbacks"] == 0 and s["hard_relaxed"] == 0
    assert 0 < s["step_median_us"] <= s["step_p99_us"] <= s["step_p999_us"] <= s["step_max_us"]
    assert s["period_jitter_p99_us"] >= 0


def test_the_mpc_rti_harness_runs_the_filtered_iteration_without_allocating(tmp_path):
    """``--method mpc-rti``: the harness's callback is the MPC's real-time iteration (its C beside the step's,
    -Wall -Wextra -Werror) filtered by the step; on the UR5 under the worst-case human every iteration
    solves, nothing is allocated in the loop and no hard barrier goes below zero."""
    where = export(build_model(model_spec("ur5")), tmp_path / "ur5", harness=True, method="mpc-rti")
    subprocess.run(["make", "-j2", FAST], cwd=where, check=True, capture_output=True, text=True)
    proc = subprocess.run([str(where / "ur5_harness"), "--no-fifo", "--deadline-us", "1e6", "--model", "ur5_plant.xml",
                           "--steps", "300", "--human", "worst-case", "--max-misses-in-a-row", "0"], cwd=where, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    s = _summary(proc)
    assert s["controller"] == "mpc-rti" and s["mpc_failed"] == 0 and s["steps"] == 300, s
    assert s["allocations_counted"] and s["allocations_in_loop"] == 0
    assert s["h_min"] >= 0.0 and s["h_min_between_samples"] >= 0.0 and not s["hard_violation"], s
    with pytest.raises(ParameterError, match="--harness too"):
        export(build_model(model_spec("ur5")), tmp_path / "plain", method="mpc-rti")


def test_the_allocation_count_sees_an_allocation(panda_export):
    s = _summary(_harness(panda_export, "--model", "panda_plant.xml", "--steps", "5", "--probe-alloc"))
    assert s["allocations_in_loop"] >= 1


def test_a_violation_is_reported_whatever_the_status(panda_export):
    """A plant far heavier than the model (3x every link) under the worst-case human at 20 N m: the
    summary and stderr say the hard barrier went below zero."""
    plant = save_mujoco_plant(build_model(model_spec("panda")).spec.robot, panda_export / "heavy.xml", [3.0] * 7)
    proc = _harness(panda_export, "--model", str(plant), "--steps", "1500", "--tau-h-max", "20", "--max-misses-in-a-row",
                    "0", check=False)
    s = _summary(proc)
    assert s["hard_violation"] and s["h_min"] < 0, s
    assert "HARD BARRIER VIOLATED" in proc.stderr and proc.returncode == 0


@pytest.mark.parametrize("args, code, says", [
    (["--model", "missing.xml"], 2, "missing.xml"),
    (["--model", "panda_plant.xml", "--x0", ",".join(["nan"] + ["0"] * 15)], 2, "--x0"),
    (["--model", "panda_plant.xml", "--x0", ",".join(["inf"] + ["0"] * 15)], 2, "--x0"),
    (["--model", "panda_plant.xml", "--x0", "0,0"], 2, "needs 16 values"),
    (["--model", "panda_plant.xml", "--rate", "nan"], 2, "--rate"),
    (["--model", "panda_plant.xml", "--human", "angry"], 2, "--human"),
    (["--model", "panda_plant.xml", "--steps", "0"], 2, "--steps"),
    (["--steps", "10"], 2, "--model FILE is required"),
    (["--model", "panda_plant.xml", "--json", "/nonexistent-dir/summary.json"], 2, "--json /nonexistent-dir"),
    (["--model", "panda_plant.xml", "--max-misses-in-a-row", "-1"], 2, "--max-misses-in-a-row"),
    (["--model", "panda_plant.xml", "--x0", ",".join(["0"] * 7 + ["1e300"] + ["0"] * 6 + ["0.5", "0.5"])], 5,
     "nothing non-finite was sent"),
], ids=["missing-model", "nan-state", "inf-state", "short-state", "nan-rate", "bad-human", "zero-steps", "no-model",
        "unwritable-json", "negative-misses", "plant-blows-up"])
def test_bad_input_is_refused_by_name(panda_export, args, code, says):
    proc = _harness(panda_export, *args, check=False)
    assert proc.returncode == code, proc.stderr
    assert says in proc.stderr


def test_a_rate_the_step_cannot_meet_is_refused_before_the_run(panda_export):
    proc = subprocess.run([str(panda_export / "panda_harness"), "--no-fifo", "--model", "panda_plant.xml",
                           "--rate", "1e6", "--deadline-us", "0.001"], cwd=panda_export, capture_output=True, text=True)
    assert proc.returncode == 4 and "lower --rate" in proc.stderr
    assert proc.stdout == "", "the run did not start"


def test_the_harness_needs_a_urdf_arm_and_an_export(tmp_path, capsys):
    from cogsym import buildtool, paper_2link
    from cogsym.errors import ParameterError

    with pytest.raises(ParameterError, match="MuJoCo plant, which cogsym makes from a URDF"):
        export(build_model(paper_2link()), tmp_path / "paper_2link", harness=True)
    assert not (tmp_path / "paper_2link").exists()
    with pytest.raises(SystemExit):
        buildtool.main(["--harness"])
    assert "--harness is part of an export" in capsys.readouterr().err
