"""Authority allocation (25)-(31) against its definition."""

import math

import numpy as np
import pytest

from cogsym.control.authority import Authority
from cogsym.declare.params import Params


@pytest.fixture
def auth():
    p = Params()
    return Authority(p.authority, p.cognitive)


def test_sigma_is_piecewise_linear(auth):
    assert auth.sigma(0.8, 0.7, 0.5) == 1.0
    assert auth.sigma(0.7, 0.7, 0.5) == 1.0
    assert auth.sigma(0.5, 0.7, 0.5) == 0.0
    assert auth.sigma(0.3, 0.7, 0.5) == 0.0
    assert auth.sigma(0.6, 0.7, 0.5) == pytest.approx(0.5)


def test_alpha_cog_and_performance_follow_their_formulas(auth):
    A, T = 0.7, 0.4
    expected = 1 / (1 + math.exp(-10 * (A - 0.6))) / (1 + math.exp(-10 * (T - 0.5)))
    assert auth.alpha_cog(A, T) == pytest.approx(expected, rel=1e-15)
    P = 1 - 0.5 * (abs(math.tanh(1.0 * (A - 0.85))) + abs(math.tanh(2.0 * (T - 0.8))))
    assert auth.performance(A, T) == pytest.approx(P, rel=1e-15)
    assert auth.performance(0.85, 0.8) == 1.0


def test_target_is_saturated_and_advance_stays_in_interval(auth):
    rng = np.random.default_rng(3)
    eps = 0.15
    alpha = 0.5
    for _ in range(2000):
        A, T, C = rng.uniform(0, 1, 3)
        tgt = auth.target(A, T, C)
        assert eps <= tgt.alpha_d <= 1 - eps
        assert 0 < tgt.P <= 1
        alpha = auth.advance(alpha, tgt.alpha_d, rng.uniform(0.001, 1.0))
        assert eps <= alpha <= 1 - eps


def test_degraded_cognition_gives_minimum_authority(auth):
    tgt = auth.target(0.3, 0.0, 0.0)
    assert tgt.P <= 0.5 and tgt.sigma == 0.0 and tgt.alpha_d == 0.15


def test_remark_12_thresholds():
    p = Params().override(authority={"adaptive_thresholds": True, "k_p1": 0.1, "k_p2": 0.2})
    a = Authority(p.authority, p.cognitive)
    assert a.thresholds(0.0) == (0.7, 0.5)
    assert a.thresholds(1.0) == pytest.approx((0.8, 0.7))
    off = Authority(Params().authority, Params().cognitive)
    assert off.thresholds(1.0) == (0.7, 0.5)


def test_advance_is_the_exact_solution_of_31(auth):
    a0, ad, dt = 0.8, 0.2, 0.37
    assert auth.advance(a0, ad, dt) == pytest.approx(ad + (a0 - ad) * math.exp(-3.0 * dt), rel=1e-15)
