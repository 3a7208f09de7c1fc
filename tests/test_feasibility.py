"""Bounds on whether any input meets the hard rows with their margins (cogsym.certify.feasibility)."""

import numpy as np
import pytest

from cogsym.compile.runtime import load
from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.certify.feasibility import robust_feasibility
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ParameterError
from cogsym.sim.references import reference_for
from cogsym.sim.scenarios import Scenario
from cogsym.sim.simulate import initial_state

#: the mass margin only (convex in u, so the lower bound is a proof); a torque box, as a real arm has
CONVEX = {"uncertainty": {"masses_rel": 0.3}, "control": {"tau_r_max_Nm": 150.0}, "safety": {"sampled_data_margin": False}}
#: inputs drawn in the torque box to look for one the bound says cannot exist
SAMPLES = 4000


@pytest.fixture(scope="module")
def two_link(build_dir):
    p = Params().override(**CONVEX)
    return load(paper_2link(p), build_dir=build_dir), p


def _start(loaded, p) -> StepInputs:
    """The study's first sample, moving: the reference's first state with qd = 1 rad/s on each joint."""
    t = np.zeros(1)
    ref = reference_for(loaded.with_settings(p), t)
    c_task, f_int, disturbed = Scenario.named("disturbance", p).signals(t)
    x, alpha = initial_state(p, ref, c_task[0])
    x[2:4] = 1.0
    return StepInputs(x, alpha, c_task[0], f_int[0], bool(disturbed[0]), ref.q_d[0], ref.qd_d[0], ref.qdd_d[0])


def _worst_violation(controller, inp, u):
    """max over the hard rows of a_i u + nu_i(u) - b_i (> 0: some row is not met)."""
    _, A, b, _, _ = controller.evaluate(inp)
    hard = np.array([d.barrier.hard for d in controller.barriers])
    nu_sd, nu_unc = controller.margins(u)
    return float(np.max((A @ u + nu_sd + nu_unc - b)[hard]))


def test_a_feasible_state_gets_an_input_that_meets_every_row(two_link):
    loaded, p = two_link
    controller = CbfQpController(loaded, p, tau_h_max=0.2)
    inp = _start(loaded, p)
    bound = robust_feasibility(controller, inp)
    assert bound.verdict == "feasible" and bound.lower <= bound.upper <= 0
    assert _worst_violation(controller, inp, bound.u) <= 0
    assert np.all(np.abs(bound.u[:2]) <= controller.tau_r_max(inp.alpha))


def test_an_infeasible_state_is_proved_so_and_no_input_in_the_box_meets_the_rows(two_link, rng):
    """At 15 N m of human torque the obstacle rows and the speed row, moving at 1 rad/s, cannot all
    be met: the lower bound is positive, and neither the QP's own answer nor any of SAMPLES inputs
    drawn in the box meets every row (a wrong plane would let the bound pass above a point that
    does). The obstacle rows alone, and the speed row alone, can be met: the bound without the others
    finds the input."""
    loaded, p = two_link
    controller = CbfQpController(loaded, p, tau_h_max=15.0)
    inp = _start(loaded, p)
    bound = robust_feasibility(controller, inp)
    assert bound.verdict == "infeasible" and bound.lower > 0 and bound.lower <= bound.upper
    limit = controller.tau_r_max(inp.alpha)
    tried = [controller.step(inp).u] + [np.r_[rng.uniform(-limit, limit), rng.uniform(-5, 5)] for _ in range(SAMPLES)]
    assert min(_worst_violation(controller, inp, u) for u in tried) > 0
    obstacles = tuple(n for n in loaded.model.barrier_names if n.startswith("obs"))
    for without in (("v",), obstacles):
        alone = robust_feasibility(controller, inp, without=without)
        assert alone.verdict == "feasible" and alone.upper <= 0, without
    # with the hold rows on (convex in u too) the rows only tighten: the bound proves it again
    p_sd = p.override(safety={"sampled_data_margin": True})
    sd = CbfQpController(load(paper_2link(p_sd), build_dir=loaded.build_dir), p_sd, tau_h_max=15.0)
    assert robust_feasibility(sd, inp).verdict == "infeasible"


def test_bad_requests_name_the_field(two_link):
    loaded, p = two_link
    inp = _start(loaded, p)
    names = ", ".join(loaded.model.barrier_names)
    with pytest.raises(ParameterError, match=f"without = \\['hv'\\]: no such row; the rows are {names}"):
        robust_feasibility(CbfQpController(loaded, p, tau_h_max=0.2), inp, without=("hv",))
    with pytest.raises(ParameterError, match="leaves no hard row"):
        robust_feasibility(CbfQpController(loaded, p, tau_h_max=0.2), inp, without=loaded.model.barrier_names[:-1])
    with pytest.raises(ParameterError, match="'no-cbf', which has no QP rows"):
        robust_feasibility(CbfQpController(loaded, p, method="no-cbf", tau_h_max=0.2), inp)
