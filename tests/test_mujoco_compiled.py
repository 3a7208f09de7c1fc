"""The MuJoCo plant in the compiled loop (<m>_simulate_mujoco, cogsym.sim.mujoco_loop) against the
Python loop's MuJoCo plant, on a UR5 with the speed row alone (a build of ~10 s)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'cogsym[robots]')")
pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")

from cogsym.codegen.mujoco_loop import mujoco_c_library, mujoco_loop_sources  # noqa: E402
from cogsym.compile.runtime import load  # noqa: E402
from cogsym.control.fast import FastStep  # noqa: E402
from cogsym.declare.barriers import ClassK, velocity_barrier  # noqa: E402
from cogsym.declare.params import Params  # noqa: E402
from cogsym.declare.spec import ModelSpec  # noqa: E402
from cogsym.declare.urdf import UrdfArm, example_robot_urdf  # noqa: E402
from cogsym.errors import ControlError, MissingExtraError, ModelError, ParameterError  # noqa: E402
from cogsym.sim.mujoco_loop import MujocoLoop  # noqa: E402
from cogsym.sim.mujoco_plant import MujocoPlant, mujoco_plant_xml  # noqa: E402
from cogsym.sim.simulate import RunSpec, initial_state, simulate  # noqa: E402
from cogsym.symbolic.model import build_model  # noqa: E402

JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
#: 1 s at 100 Hz, 10 sub-steps a sample: 1,000 mj_step calls a run; the joint-space reference moves the arm
PARAMS = Params.from_dict({"safety": {"sampled_data_margin": False}, "sim": {"T_total_s": 1.0},
                           "scenario": {"reference": "joint"}})
SCALE = (1.3, 0.7, 1.3, 0.7, 1.3, 0.7)
#: the compiled loop and the Python loop with clarabel's QP: the plants are the same MuJoCo model
#: stepped on the same inputs, so they differ by the two QP solutions alone (the speed row never
#: binds here; measured 2e-11 N m in tau_r, 2e-14 rad in q over the proposed run): 1e-10 rad leaves
#: that a factor 4000 and fails on a plant off by MJCF's 6 significant digits (the masses and
#: inertias of mujoco_plant_xml's text move q by 4e-8 rad in the same run)
CLARABEL_Q_ATOL = 1e-10


@pytest.fixture(scope="module")
def loaded(build_dir):
    robot = UrdfArm.from_urdf(example_robot_urdf("ur_description/urdf/ur5_robot.urdf"), JOINTS, "tool0", name="ur5v")
    spec = ModelSpec("ur5v", robot, PARAMS, (velocity_barrier(2.0, ClassK.linear(5.0), slack_weight=1e4),))
    return load(build_model(spec), build_dir=build_dir)


def _python_mujoco(loaded, run):
    """The Python loop with the compiled step as its controller and the Python MuJoCo plant."""
    own = RunSpec(run.scenario, run.method, run.tau_h_max, run.seed, human=run.human)
    step = FastStep(loaded, PARAMS, method=run.method, tau_h_max=run.tau_h_max)
    return simulate(loaded, PARAMS, own, controller=step, plant=MujocoPlant(loaded, run.mass_scale))


@pytest.mark.parametrize("mass_scale,human", [(None, "sine"), (SCALE, "sine"), (None, "worst-case")])
def test_the_compiled_mujoco_loop_is_the_python_one(loaded, mass_scale, human):
    """The same step, the same MuJoCo model (its MJB), the same arithmetic in the same order (the RK4 of
    A and T as numpy evaluates it): bit for bit, with and without mass_scale."""
    run = RunSpec("disturbance", "proposed", 1.0, 0, human=human, mass_scale=mass_scale, plant="mujoco")
    c = simulate(loaded, PARAMS, run, loop="compiled")
    py = _python_mujoco(loaded, run)
    assert (c.meta["loop"], py.meta["loop"]) == ("compiled", "python")
    assert c.meta["plant"] == "mujoco" and c.meta["mujoco_loop_build"].startswith("ur5v_mujoco_loop-")
    for key in ("q", "qd", "A", "T", "alpha", "tau_r", "u_A", "tau_h", "p", "h", "h_substep_min", "slack", "status"):
        np.testing.assert_array_equal(c[key], py[key], err_msg=key)
    assert np.max(np.abs(c["q"][-1] - c["q"][0])) > 0.1  # the arm moved


def test_mass_scale_moves_the_compiled_mujoco_plant_as_the_python_one(loaded):
    runs = {s: RunSpec("disturbance", "no-cbf", 1.0, 0, mass_scale=s, plant="mujoco") for s in (None, SCALE)}
    c = {s: simulate(loaded, PARAMS, r, loop="compiled") for s, r in runs.items()}
    moved = np.max(np.abs(c[SCALE]["q"] - c[None]["q"]))
    assert moved > 1e-4, f"mass_scale moved the compiled MuJoCo run by {moved:g} rad only"
    clarabel = simulate(loaded, PARAMS, runs[SCALE], loop="python")
    gap = np.max(np.abs(clarabel["q"] - c[SCALE]["q"]))
    print(f"mass_scale moved q by {moved:.2e} rad; the clarabel loop is {gap:.2e} rad from the compiled one")
    assert clarabel.meta["loop"] == "python"
    assert gap <= CLARABEL_Q_ATOL


def test_auto_takes_the_compiled_mujoco_loop_and_reuses_its_build(loaded):
    run = RunSpec("disturbance", "proposed", 1.0, 0, plant="mujoco")
    auto = simulate(loaded, PARAMS, run)
    assert auto.meta["loop"] == "compiled" and auto.meta["plant"] == "mujoco"
    assert MujocoLoop(loaded, MujocoPlant(loaded)).library.reused
    clarabel = simulate(loaded, PARAMS, run, loop="python")
    gap = np.max(np.abs(clarabel["q"] - auto["q"]))
    print(f"proposed: the clarabel loop is {gap:.2e} rad from the compiled one")
    assert clarabel.meta["loop"] == "python" and "mujoco_loop_build" not in clarabel.meta
    assert gap <= CLARABEL_Q_ATOL


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_divergence_is_reported_by_both_loops_at_the_same_step(loaded, loop, tmp_path, monkeypatch):
    """A 10 kN m bang-bang human drives the UR5 past MuJoCo's 1e10 within 0.1 s; MuJoCo flags the state
    (and would reset it): both loops end the run there and explain it, as run_compiled's caller does."""
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to MUJOCO_LOG.TXT in the working directory
    run = RunSpec("disturbance", "no-cbf", 1e4, 0, human="bang-bang", plant="mujoco")
    with pytest.raises(ControlError) as err:
        simulate(loaded, PARAMS, run, loop=loop)
    msg = str(err.value)
    assert "non-finite during step 9 " in msg and f"{loop} loop" in msg and "10 v_max" in msg, msg


def test_the_plant_as_mjcf_text_is_read_and_bad_text_is_named(loaded):
    """MJCF text (mujoco_plant_xml's, 6 significant digits) is a plant too, though not bit for bit the
    Python loop's; text MuJoCo cannot read is a ModelError with MuJoCo's reason."""
    from cogsym.sim.loop import Signals
    from cogsym.sim.references import reference_for
    from cogsym.sim.scenarios import Scenario

    robot = loaded.model.spec.robot
    run = RunSpec("disturbance", "no-cbf", 1.0, 0)
    dt, N = PARAMS.sim.dt_s, int(round(PARAMS.sim.T_total_s / PARAMS.sim.dt_s))
    t = np.arange(N) * dt
    ref = reference_for(loaded.with_settings(PARAMS), t)
    c_task, f_int, disturbed = Scenario.named(run.scenario, PARAMS).signals(t)
    x0, alpha0 = initial_state(PARAMS, ref, c_task[0], run.method)
    signals = Signals(reference=ref, c_task=c_task, f_int=f_int, disturbed=disturbed, tau_h=np.zeros((N, robot.n)))
    args = (run, dt, int(PARAMS.sim.substeps), x0, alpha0, signals)
    exact = MujocoLoop(loaded, MujocoPlant(loaded)).run(*args)
    text = MujocoLoop(loaded, mujoco_plant_xml(robot)).run(*args)
    gap = np.max(np.abs(exact.arrays["x"] - text.arrays["x"]))
    print(f"the plant from MJCF text is {gap:.2e} from its MJB")
    assert exact.diverged_at is None and text.diverged_at is None
    assert 0.0 < gap < 1e-3, gap
    with pytest.raises(ModelError, match="cannot open the MJCF text given: .*"):
        MujocoLoop(loaded, "<mujoco><worldbody><body name='b'><joint/><geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(ModelError, match="cannot open"):
        MujocoLoop(loaded, "<mujoco><not-an-element/></mujoco>")


def test_the_loop_sources_are_the_same_bytes_and_refuse_a_planar_arm(loaded, paper_model):
    name, files = mujoco_loop_sources(loaded.model)
    assert name == "ur5v_mujoco_loop" and files == mujoco_loop_sources(loaded.model)[1]
    assert files["ur5v_step.h"] == loaded.build.source.files["ur5v_step.h"]  # the build's work struct and offsets
    assert not any(str(loaded.build_dir) in text for text in files.values())
    with pytest.raises(ParameterError, match="URDF"):
        mujoco_loop_sources(paper_model)


def test_a_missing_mujoco_names_the_extra(loaded, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(MissingExtraError, match=r"cogsym\[robots\]"):
        mujoco_c_library()
    for loop in ("compiled", "auto"):
        with pytest.raises(MissingExtraError, match=r"cogsym\[robots\]"):
            simulate(loaded, PARAMS, RunSpec(plant="mujoco"), loop=loop)
