"""Real arms in closed loop (issue 13): the Panda in the paper's two scenarios.

The proposed CBF-QP keeps every hard barrier (the obstacle against both control spheres,
the joint limits, the joint speeds) non-negative at every sample and sub-step on cogsym's
own plant under the worst-case human and on MuJoCo's under the paper's (same controller), the
nominal controller alone enters the obstacle, and the two plants agree while no barrier acts.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("adam", reason="adam is not installed (pip install 'cogsym[robots]')")
pytest.importorskip("mujoco", reason="mujoco is not installed (pip install 'cogsym[robots]')")

from cogsym.compile.runtime import load  # noqa: E402
from cogsym.declare.params import Params  # noqa: E402
from cogsym.declare.registry import model_spec  # noqa: E402
from cogsym.sim.simulate import RunSpec, simulate  # noqa: E402
from cogsym.study.figures import arm_figure  # noqa: E402
from cogsym.study.metrics import hard_barrier_minima  # noqa: E402

#: the nominal controller alone (no barrier) on the two plants: both integrate the same dynamics
#: with RK4 at the same sub-steps (cogsym's plant_xdot, MuJoCo's own M and bias, equal to 2e-15
#: in tests/test_mujoco_plant.py), so the runs differ by round-off grown by the closed loop; 1e-8 rad
#: over 5 s leaves room for that and fails on a modelling difference (MuJoCo's gravity or a link's mass
#: off moved the dynamics by 4e-4 and the path by 2e-3 in the one-off checks noted in tests/test_mujoco_plant.py)
PLANTS_AGREE_RAD = 1e-8
#: seconds of the nominal controller's run (it enters the obstacle 4.3 s into both scenarios)
NOMINAL_T_S = 8.0
#: seconds of each scenario run in the agreement check (the nominal tracks the same circle throughout)
AGREEMENT_T_S = 5.0


@pytest.fixture(scope="module")
def panda():
    spec = model_spec("panda")
    return spec, load(spec)


def _hard_min(tr) -> float:
    return min(hard_barrier_minima(tr).values())


def _obstacle_min(tr) -> float:
    obs = [i for i, name in enumerate(tr.meta["barriers"]) if name.startswith("obs")]
    return float(np.min(tr["h_substep_min"][:, obs]))


@pytest.mark.parametrize("scenario", ["disturbance", "fault"])
def test_panda_proposed_is_safe_on_both_plants_and_the_nominal_is_not(panda, scenario, tmp_path):
    """The whole 30 s scenario at 1 kHz, the paper's human on MuJoCo's plant and the worst-case human
    (1 N m) on cogsym's: every hard barrier >= 0 at every sample and sub-step, no fallback."""
    spec, loaded = panda
    own = simulate(loaded, spec.params, RunSpec(scenario, "proposed", human="worst-case"))
    mj = simulate(loaded, spec.params, RunSpec(scenario, "proposed", plant="mujoco"))
    nominal = simulate(loaded, spec.params.override(sim={"T_total_s": NOMINAL_T_S}), RunSpec(scenario, "no-cbf"))
    assert mj.meta["plant"] == "mujoco" and mj.meta["loop"] == "compiled" and own.meta["plant"] == "model"
    assert own["t"][-1] >= 30.0 - 2 * own.dt and own.meta["human"] == "worst-case" and mj.meta["human"] == "sine"
    for tr in (own, mj):
        where = f"{tr.meta['plant']}, {tr.meta['human']}"
        assert _hard_min(tr) >= 0.0, f"{where}: a hard barrier went below zero ({_hard_min(tr):g})"
        assert not tr["fallback"].any(), f"{where}: {int(tr['fallback'].sum())} fallback steps"
    assert _obstacle_min(nominal) < 0.0, "the nominal controller alone should enter the obstacle"
    path = arm_figure({"proposed": own, "proposed, MuJoCo": mj, "no-cbf": nominal}, tmp_path / "panda.png")
    assert path.stat().st_size > 10_000


def test_panda_plants_agree_while_no_barrier_acts(panda):
    spec, loaded = panda
    params = spec.params.override(sim={"T_total_s": AGREEMENT_T_S})
    own = simulate(loaded, params, RunSpec("disturbance", "no-cbf"), loop="python")
    mj = simulate(loaded, params, RunSpec("disturbance", "no-cbf", plant="mujoco"))
    gap = float(np.max(np.abs(own["q"] - mj["q"])))
    assert gap <= PLANTS_AGREE_RAD, f"the plants' joint paths differ by {gap:g} rad"
    assert float(np.max(np.abs(own["q"][-1] - own["q"][0]))) > 0.05  # the arm did move


#: run 18 of the Panda campaign with joint-limit gains of 20 (fault, worst-case human at 1 N m, +-30%
#: masses; `python examples/feasibility_certificate.py --from-row ...:18`) at t = 3.181 s: the wrist
#: (joint 7) at 2.106 rad, 0.79 rad from its upper limit, turning away from it at 1.18 rad/s
RUN18_STATE = {
    "q": [-0.1841030648585057, -0.18280727181691808, -0.04061323267396223, -2.1659843053763916, -0.370095796427194,
          2.0602706005494653, 2.1056856897570384],
    "qd": [0.009824091498816873, 0.03315248688622193, 0.08554041081278424, -0.07935052750275891,
           -0.02523719743065882, 0.20346357683262503, -1.1838400069789172],
    "A": 0.8477313030554633, "T": 0.7174848322825804, "alpha": 0.8322898409674135, "c_task": 0.3, "f_int": 0.0,
}


def test_panda_joint_limit_gains_of_40_leave_room_for_the_speed_row_where_20_did_not():
    """The reason for the Panda's joint-limit gains of 40 (cogsym/declare/registry.py:ARMS): at a
    state of the campaign's run that violated h_v with gains of 20, no input meets every hard row
    with the 1 N m human and the +-30% mass margin, even with no torque limit, and only the joint-7
    limit row and the speed row conflict (either left out, the rest can be met). With 40, the
    registered gains, the same state's rows are met by an input the bound exhibits. The reference
    is the current position at rest: it only sets u_nom, where the bound starts and its scales."""
    from cogsym.control.base import StepInputs
    from cogsym.control.cbf_qp import CbfQpController
    from cogsym.certify.feasibility import robust_feasibility
    from cogsym.declare.registry import redeclared_arm

    spec = model_spec("panda", Params.from_dict({"uncertainty": {"masses_rel": 0.3}}))
    gains_20 = spec.params.override(control={"class_k_joint": [20.0, 20.0]})
    s = RUN18_STATE
    q = np.array(s["q"])
    inp = StepInputs(np.concatenate([q, s["qd"], [s["A"], s["T"]]]), s["alpha"], s["c_task"], s["f_int"], False,
                     q, np.zeros(7), np.zeros(7))
    before = CbfQpController(load(redeclared_arm(spec, gains_20), backend="casadi"), gains_20, tau_h_max=1.0)
    for box in (True, False):
        bound = robust_feasibility(before, inp, box=box)
        assert bound.verdict == "infeasible", (box, bound)
    for row in ("q6", "v"):
        assert robust_feasibility(before, inp, without=(row,)).verdict == "feasible", row
    assert robust_feasibility(before, inp, without=("obs0_hand",)).verdict == "infeasible"
    now = CbfQpController(load(spec, backend="casadi"), spec.params, tau_h_max=1.0)
    assert now.params.control.class_k_joint == (40.0, 40.0)
    assert robust_feasibility(now, inp).verdict == "feasible"


def test_only_a_registered_arm_is_redeclared():
    from cogsym.declare.registry import redeclared_arm
    from cogsym.errors import ParameterError

    spec = model_spec("panda")
    again = redeclared_arm(spec, spec.params.override(control={"class_k_joint": [20.0, 20.0]}))
    assert again.params.control.class_k_joint == (20.0, 20.0) and again.robot is spec.robot
    with pytest.raises(ParameterError, match="'paper_2link' is not a registered URDF arm"):
        redeclared_arm(model_spec("paper_2link"), Params())
