"""Hard rows are constraints; when together they admit no input, the lexicographic relaxation."""

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.certify.envelope import _Stepper, sample_operating_set
from cogsym.control.fast import FastStep
from cogsym.certify.feasibility import robust_feasibility
from cogsym.declare.barriers import relaxation_levels
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.status import Status

#: the C step's exact active-set QP and clarabel agree to STEP_RTOL (tests/test_fastloop.py) on the QP of
#: every row; a relaxed step adds level QPs whose slack costs 1e8 times the inputs' deviation, whose
#: minimiser clarabel resolves to ~1e-4 of the input's scale
RELAXED_RTOL = 1e-3


@pytest.fixture(scope="module")
def boxed(build_dir):
    # +-30% masses and a 5 N m bound on tau_r: at 5 N m of human torque many states of the operating set
    # admit no input that meets every hard row
    p = Params().override(uncertainty={"masses_rel": 0.3}, control={"tau_r_max_Nm": 5.0})
    return load(paper_2link(p), build_dir=build_dir), p


def test_relaxed_steps_keep_the_obstacles_first_and_agree_with_clarabel(boxed):
    loaded, p = boxed
    states = sample_operating_set(loaded.with_settings(p), 3000, np.random.default_rng(8))
    out = _Stepper(loaded.with_settings(p)).outputs(states, np.full(len(states), 5.0))
    lay = loaded.model
    status = out[:, _Stepper(loaded.with_settings(p)).layout.outputs["status"][0]].astype(int)
    relaxed = np.flatnonzero(status & Status.HARD_RELAXED)
    assert relaxed.size > 30, "the box must make some states infeasible for the test to mean anything"
    fast, ref = FastStep(loaded, tau_h_max=5.0, dt=p.sim.dt_s), CbfQpController(loaded, p, tau_h_max=5.0)
    levels = np.array(relaxation_levels([d.barrier for d in lay.derived]))
    obstacles = levels == 0
    paid_on_obstacles = 0
    for k in relaxed[:40]:
        inp = StepInputs(states.x[k], float(states.alpha[k]), float(states.c_task[k]), 0.0, bool(states.disturbed[k]),
                         states.q_d[k], states.qd_d[k], states.qdd_d[k])
        rf, rr = fast.step(inp), ref.step(inp)
        assert rf.status & Status.HARD_RELAXED and rr.status & Status.HARD_RELAXED, (rf.status, rr.status)
        scale = max(1.0, float(np.max(np.abs(rf.u_nom))))
        assert np.max(np.abs(rf.u - rr.u)) <= RELAXED_RTOL * scale, (k, rf.u, rr.u)
        assert np.all(rf.slack[levels >= 0] >= 0) and np.any(rf.slack[levels >= 0] > 0), rf.slack
        # a hard row holds at its relaxation: a_i u - b_i <= slack_i
        assert np.all(rf.residual[levels >= 0] <= rf.slack[levels >= 0] + 1e-9 * scale), (rf.residual, rf.slack)
        if np.any(rf.slack[obstacles] > 0):
            # the obstacles paid only because their rows (with their margins, in the torque box) admit no
            # input even alone: no bound above 0 shows an input that meets them
            paid_on_obstacles += 1
            others = tuple(d.name for d, lv in zip(lay.derived, levels) if lv > 0)
            assert robust_feasibility(ref, inp, without=others).verdict != "feasible", k
    print(f"\n{relaxed.size} of {len(states)} states relaxed; of 40 checked, {paid_on_obstacles} paid on an obstacle")
