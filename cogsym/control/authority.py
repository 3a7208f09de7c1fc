"""Cognition-driven authority allocation, eqs. (25)-(31) of the paper.

    alpha_cog(A, T) = sig(k_A (A - A0)) sig(k_T (T - T0))                        (25)
    P = 1 - 1/2 (|tanh(k_a (A - A_d))| + |tanh(k_t (T - T_d))|)                  (26)-(28)
    sigma(P) = 1 if P >= P1;  (P - P2)/(P1 - P2) if P2 < P < P1;  0 if P <= P2    (30)
    alpha_d = sat_[eps, 1-eps](alpha_cog sigma(P))                                (29)
    alpha_dot = -k_alpha (alpha - alpha_d)                                        (31)

With Remark 12 switched on (``adaptive_thresholds``), P_i(t) = P_i + k_pi C(t).

Between samples alpha_d is held (zero-order hold) and (31) is integrated exactly,
alpha_{k+1} = alpha_d + (alpha_k - alpha_d) exp(-k_alpha dt): a convex combination of
two points of [eps, 1-eps], so alpha never leaves the interval (Proposition 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cogsym.declare.params import AuthorityParams, CognitiveParams


def _sig(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z))


@dataclass(frozen=True)
class AuthorityState:
    """alpha_d and the quantities it was computed from, at one sample."""

    alpha_d: float
    alpha_cog: float
    P: float
    sigma: float
    P1: float
    P2: float


class Authority:
    """Evaluates (25)-(31) for one parameter set."""

    def __init__(self, auth: AuthorityParams, cog: CognitiveParams):
        self.p = auth
        self.A_d, self.T_d = cog.A_d, cog.T_d

    def alpha_cog(self, A: float, T: float) -> float:
        """(25)."""
        p = self.p
        return _sig(p.k_A * (A - p.A0)) * _sig(p.k_T * (T - p.T0))

    def performance(self, A: float, T: float) -> float:
        """(26)-(28), in (0, 1]."""
        p = self.p
        return 1.0 - 0.5 * (abs(math.tanh(p.k_a * (A - self.A_d))) + abs(math.tanh(p.k_t * (T - self.T_d))))

    def thresholds(self, c_task: float) -> tuple[float, float]:
        """(P1, P2), complexity-dependent when Remark 12 is on."""
        p = self.p
        if p.adaptive_thresholds:
            return p.P1 + p.k_p1 * c_task, p.P2 + p.k_p2 * c_task
        return p.P1, p.P2

    @staticmethod
    def sigma(P: float, P1: float, P2: float) -> float:
        """(30)."""
        if P >= P1:
            return 1.0
        if P <= P2:
            return 0.0
        return (P - P2) / (P1 - P2)

    def target(self, A: float, T: float, c_task: float) -> AuthorityState:
        """alpha_d of (29) with the saturation to [eps, 1 - eps]."""
        P = self.performance(A, T)
        P1, P2 = self.thresholds(c_task)
        s = self.sigma(P, P1, P2)
        cog = self.alpha_cog(A, T)
        eps = self.p.eps
        return AuthorityState(min(1.0 - eps, max(eps, cog * s)), cog, P, s, P1, P2)

    def advance(self, alpha: float, alpha_d: float, dt: float) -> float:
        """Exact solution of (31) over dt with alpha_d held."""
        return alpha_d + (alpha - alpha_d) * math.exp(-self.p.k_alpha * dt)

    def rate(self, alpha: float, alpha_d: float) -> float:
        """alpha_dot of (31)."""
        return -self.p.k_alpha * (alpha - alpha_d)
