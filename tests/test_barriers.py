"""Barrier declarations: bad input is an error, any smooth class-K is differentiated right."""

import casadi as cs
import numpy as np
import pytest

from cogsym.declare.barriers import Barrier, ClassK
from cogsym.declare.params import Params
from cogsym.declare.robots import PlanarArm
from cogsym.declare.spec import ModelSpec, paper_barriers
from cogsym.declare.system import augmented_system
from cogsym.errors import BarrierError, ModelError
from cogsym.symbolic.hocbf import derive
from cogsym.symbolic.model import build_model


@pytest.fixture
def sys2():
    p = Params()
    return augmented_system(PlanarArm.from_params("t", p.arm), p.cognitive)


TMAX = cs.SX.sym("tau_h_max")


def test_input_never_appears_is_an_error(sys2):
    # T is not driven by u directly; u_A reaches it only through A (relative degree 2)
    trust = lambda s: s.T - 0.1
    with pytest.raises(BarrierError, match="does not appear in the first 1 time derivatives"):
        derive(Barrier(name="trust", h=trust, max_order=1), sys2, TMAX)
    assert derive(Barrier(name="trust", h=trust, max_order=2), sys2, TMAX).relative_degree == 2
    # the end-effector height with gravity: still degree 2; a barrier of a constant-in-x
    # combination that cancels structurally never sees u
    with pytest.raises(BarrierError, match="does not depend on the state"):
        derive(Barrier(name="zero", h=lambda s: s.A - s.A), sys2, TMAX)


def test_h_must_be_a_scalar_state_function(sys2):
    with pytest.raises(BarrierError, match="scalar"):
        derive(Barrier(name="vec", h=lambda s: s.qd), sys2, TMAX)
    with pytest.raises(BarrierError, match="does not depend on the state"):
        derive(Barrier(name="const", h=lambda s: cs.SX(1.0)), sys2, TMAX)
    with pytest.raises(BarrierError, match="input u"):
        derive(Barrier(name="uses_u", h=lambda s: s.A - s.u[0]), sys2, TMAX)
    with pytest.raises(BarrierError, match="time-varying parameter"):
        derive(Barrier(name="uses_alpha", h=lambda s: s.A - s.alpha), sys2, TMAX)
    with pytest.raises(BarrierError, match="evaluating h"):
        derive(Barrier(name="broken", h=lambda s: s.nonexistent), sys2, TMAX)


def test_wrong_number_of_class_k_functions(sys2):
    k = ClassK.linear(1.0)
    with pytest.raises(BarrierError, match="relative degree 1 but 2 class-K"):
        derive(Barrier(name="v", h=lambda s: 16 - cs.sumsqr(s.qd), class_k=(k, k)), sys2, TMAX)
    with pytest.raises(BarrierError, match="relative degree 2 but 1 class-K"):
        obstacle = lambda s: cs.sumsqr(s.robot.end_effector(s.q) - cs.vertcat(1.2, 0.3)) - 0.09
        derive(Barrier(name="obs", h=obstacle, class_k=(k,)), sys2, TMAX)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"name": "has space"}, "ASCII identifier"),
        ({"name": "1obs"}, "ASCII identifier"),
        ({"class_k": ClassK("neg", lambda s: -2 * s)}, "not increasing"),
        ({"class_k": ClassK("offset", lambda s: s + 1)}, "class_k(0) = 1"),
        ({"class_k": (ClassK.linear(1.0), "linear")}, "tuple of ClassK"),
        ({"class_k": ClassK("float", lambda s: float(s))}, "SX"),
        ({"slack_weight": 0.0}, "slack_weight"),
        ({"slack_weight": float("inf")}, "slack_weight"),
        ({"max_order": 0}, "max_order"),
        ({"h": 3.0}, "function of the system"),
    ],
)
def test_bad_declarations(kwargs, words):
    decl = {"name": "b", "h": lambda s: s.A - 0.4} | kwargs
    with pytest.raises(BarrierError) as err:
        Barrier(**decl)
    assert words in str(err.value)


def test_disturbance_before_input_is_an_error():
    """A system where tau_h drives a state that tau_r reaches only later has no robust row."""
    p = Params()
    sys = augmented_system(PlanarArm.from_params("t", p.arm), p.cognitive)
    # replace D so that the human torque enters the q rows directly (degree 1), the input at degree 2
    D = cs.vertcat(cs.SX.eye(2), cs.SX(4, 2))
    sys_bad = type(sys)(**{**sys.__dict__, "D": D})
    b = Barrier(name="q0", h=lambda s: 1.0 - s.q[0] ** 2, class_k=ClassK.linear(1.0))
    with pytest.raises(BarrierError, match="human torque enters derivative 1"):
        derive(b, sys_bad, TMAX)


def test_model_spec_checks():
    p = Params()
    robot = PlanarArm.from_params("x", p.arm)
    bars = paper_barriers(p)
    with pytest.raises(ModelError, match="unique"):
        ModelSpec("m", robot, p, bars + bars[:1])
    with pytest.raises(ModelError, match="lower-case"):
        ModelSpec("Bad-Name", robot, p, bars)
    with pytest.raises(ModelError, match="at least one barrier"):
        ModelSpec("m", robot, p, ())


def test_nonlinear_class_k_differentiated_by_ad(sys2, rng):
    """psi_1 = hdot + k1 h + k3 h^3  =>  row term d/dt(class_k_1(h)) = class_k_1'(h) hdot (NOTES.md on eq. (18))."""
    k1, k3, k2 = 2.0, 0.5, 3.0
    h = lambda s: cs.sumsqr(s.robot.end_effector(s.q) - cs.vertcat(1.2, 0.3)) - 0.09
    b = Barrier(name="obs", h=h, class_k=(ClassK.linear_cubic(k1, k3), ClassK.linear(k2)))
    d = derive(b, sys2, TMAX)
    assert d.relative_degree == 2
    s = sys2
    fn = cs.Function("t", [s.x, s.alpha, s.c_task, s.f_int, TMAX],
                     [d.h, d.Lf_h[0], d.Lf_h[1], d.b, d.delta])
    for _ in range(50):
        x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(0, 1, 2)])
        hv, Lf, Lf2, bv, dv = (float(v) for v in fn(x, 0.3, 0.1, 0.0, 1.0))
        psi1 = Lf + k1 * hv + k3 * hv**3
        expected = Lf2 + (k1 + 3 * k3 * hv**2) * Lf + k2 * psi1 - dv
        assert abs(bv - expected) <= 1e-9 * max(1.0, abs(expected))


def test_any_number_of_obstacles():
    p = Params.from_dict({"safety": {"obstacles_m": [[1.2, 0.3], [0.2, 1.1], [-0.8, 0.4]]}})
    m = build_model(ModelSpec("three_obs", PlanarArm.from_params("a", p.arm), p, paper_barriers(p)))
    points = ("", "_l0_100", "_l1_50")
    obstacles = tuple(f"obs{i}{p}" for i in range(3) for p in points)
    assert m.barrier_names == obstacles + ("v", "A")
    out = m.function("rows")(x=[0.2, 0.4, 0.1, 0.1, 0.7, 0.6], alpha=0.3, c_task=0.0, f_int=0.0, tau_h_max=1.0)
    assert np.array(out["A"]).shape == (11, 3)
    tip = Params.from_dict({"safety": {"obstacles_m": [[1.2, 0.3], [0.2, 1.1]], "obstacle_points": "end_effector"}})
    m_tip = build_model(ModelSpec("tip_obs", PlanarArm.from_params("a", tip.arm), tip, paper_barriers(tip)))
    assert m_tip.barrier_names == ("obs0", "obs1", "v", "A")
    no_obs = Params.from_dict({"safety": {"obstacles_m": []}})
    m0 = build_model(ModelSpec("no_obs", PlanarArm.from_params("a", no_obs.arm), no_obs, paper_barriers(no_obs)))
    assert m0.barrier_names == ("v", "A")


@pytest.fixture
def rng():
    return np.random.default_rng(7)
