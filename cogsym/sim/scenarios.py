"""Scenarios of Section 4 as data: the cognitive signals.

A :class:`Scenario` says when the operator is disturbed. Inside a disturbance
window (``disturbance``: 8-10 s and 18-20 s) or after the fault (``fault``: from
15 s on), the task complexity is ``c_task_disturbed`` and the composite
disturbance F_int is ``f_int_disturbance`` / ``f_int_fault``; elsewhere
C(t) = ``c_task_base`` and F_int = 0. The regulator (16) switches to its
"disturbance occurs" branch on the same indicator.

The reference is in :mod:`cogsym.sim.references`, the human torque in
:mod:`cogsym.sim.humans`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogsym.declare.params import Params
from cogsym.errors import ParameterError

SCENARIOS = ("disturbance", "fault")


@dataclass(frozen=True)
class Scenario:
    """Time-varying signals of one scenario; ``windows`` are [start, end) intervals in s."""

    name: str
    windows: tuple[tuple[float, float], ...]
    c_base: float
    c_disturbed: float
    f_int_level: float
    T_total_s: float

    @staticmethod
    def named(name: str, params: Params) -> "Scenario":
        s = params.scenario
        T = params.sim.T_total_s
        if name == "disturbance":
            return Scenario(name, tuple(s.disturbance_windows_s), s.c_task_base, s.c_task_disturbed, s.f_int_disturbance, T)
        if name == "fault":
            return Scenario(name, ((s.fault_start_s, np.inf),), s.c_task_base, s.c_task_disturbed, s.f_int_fault, T)
        raise ParameterError(f"scenario = {name!r}: expected one of {', '.join(SCENARIOS)}")

    def disturbed(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        on = np.zeros(t.shape, bool)
        for a, b in self.windows:
            on |= (t >= a) & (t < b)
        return on

    def signals(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """C(t), F_int(t) and the disturbance indicator at the sample times ``t``."""
        on = self.disturbed(t)
        return np.where(on, self.c_disturbed, self.c_base), np.where(on, self.f_int_level, 0.0), on
