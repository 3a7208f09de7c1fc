"""The controllers' inputs and outputs at the edges (cogsym.control.fast, cogsym.control.cbf_qp): a
bad input is a named error (and a flagged status in C), a huge speed or the domain's edge never gives a
non-finite torque, and the plain call never hands back an unguarded input unannounced."""

from __future__ import annotations


import numpy as np
import pytest

from cogsym.status import Status
from cogsym.compile.runtime import load
from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.control.fast import FastStep
from cogsym.declare.params import Params
from cogsym.declare.registry import paper_2link
from cogsym.errors import ControlInputError



# ---------------------------------------------------------------------------- controller inputs and outputs
@pytest.fixture(scope="module")
def steps(build_dir):
    loaded = load(paper_2link(), build_dir=build_dir)
    p = Params()
    return loaded, FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s), CbfQpController(loaded, p, tau_h_max=1.0)


X = np.array([0.3, 0.5, 0.4, -0.2, 0.8, 0.7])
BAD_INPUTS = [  # (what, x, alpha, the field the error must name)
    ("alpha = 1", X, 1.0, "alpha"), ("alpha = -0.1", X, -0.1, "alpha"), ("alpha = 2", X, 2.0, "alpha"),
    ("alpha = 0.999999", X, 0.999999, "alpha"), ("A = 2", np.r_[X[:4], 2.0, 0.7], 0.4, "A ="),
    ("T = -1", np.r_[X[:5], -1.0], 0.4, "T ="), ("x nan", np.r_[np.nan, X[1:]], 0.4, "x ="),
]


@pytest.mark.parametrize("what,x,alpha,field", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_controller_inputs_are_named_errors_and_flagged_finite_in_c(steps, what, x, alpha, field):
    loaded, fast, ref = steps
    args = (x, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2))
    for ctrl in (fast, ref):
        with pytest.raises(ControlInputError, match=field):
            ctrl.step(StepInputs(*args))
    fast.set(StepInputs(*args))
    code = fast()  # the C call itself: a status bit and a finite, documented output
    u = fast.outputs["u"]
    assert code & Status.FALLBACK and np.all(np.isfinite(u)), what
    if np.all(np.isfinite(x)):
        assert code & Status.INPUT_OUT_OF_RANGE
        eps = Params().authority.eps
        clamped = min(1 - eps, max(eps, alpha))
        xc = np.r_[x[:4], np.clip(x[4:], 0, 1)]
        brake = loaded["nominal"](x=xc, alpha=clamped, q_d=xc[:2], qd_d=np.zeros(2), qdd_d=np.zeros(2))["tau_r_nom"]
        np.testing.assert_allclose(u[:2], brake, rtol=1e-12)  # the documented brake at the clamped inputs
    else:
        assert code & Status.NONFINITE_INPUT and np.all(u == 0.0)


@pytest.mark.parametrize("alpha", [0.15, 0.85])  # eps and 1 - eps: the ends of the domain
@pytest.mark.parametrize("tau_r_max", [np.inf, 50.0])
def test_huge_velocity_never_gives_a_non_finite_torque(build_dir, alpha, tau_r_max):
    p = Params().override(control={"tau_r_max_Nm": tau_r_max})
    loaded = load(paper_2link(p), build_dir=build_dir)
    x = np.array([0.3, 0.5, 1e160, -1e160, 0.8, 0.7])
    args = (x, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2))
    inp = StepInputs(*args)
    for rep in (FastStep(loaded, tau_h_max=1.0, dt=0.01).step(inp), CbfQpController(loaded, p, tau_h_max=1.0).step(inp)):
        assert rep.fallback and np.all(np.isfinite(rep.u)), rep.status
        assert np.all(np.abs(rep.u[:2]) <= tau_r_max)


def test_fallback_brake_is_never_infinite_at_the_domain_edge(steps):
    loaded, fast, ref = steps
    eps = Params().authority.eps
    for alpha in (eps, 1 - eps):
        for ctrl in (fast, ref):
            rep = ctrl.step(StepInputs(X, alpha, 0.0, 0.0, False, X[:2], np.zeros(2), np.zeros(2)))
            assert np.all(np.isfinite(rep.u)) and not rep.fallback


@pytest.mark.parametrize("speed", [100.0, 1e4])
def test_the_plain_call_never_hands_back_an_unguarded_input_unannounced(steps, speed):
    """At an extreme joint speed the step relaxes a hard row or leaves a margin unmet (a torque of
    1e3 to 1e7 N m, no torque bound being set): the strict plain call raises, holding the input and
    the status; a step made with strict=False returns the same input and flags it in .status."""
    from cogsym.control.fast import UNGUARDED
    from cogsym.errors import UnguardedInputError

    loaded, fast, _ = steps
    x = np.array([0.3, 0.5, speed, -speed, 0.8, 0.7])
    args = (x, 0.4, 0.0, 0.0, False, x[:2].copy(), np.zeros(2), np.zeros(2))
    with pytest.raises(UnguardedInputError, match="carries no guarantee") as exc:
        fast.u(*args)
    assert exc.value.status & UNGUARDED and np.max(np.abs(exc.value.u)) > 1e3
    lax = FastStep(loaded, tau_h_max=1.0, strict=False)
    np.testing.assert_array_equal(lax.u(*args), exc.value.u)
    assert lax.status == exc.value.status
