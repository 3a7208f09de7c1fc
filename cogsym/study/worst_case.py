"""The worst-case safety matrix: every human family, human-torque bound and mass corner.

:func:`safety_matrix` runs, for one controller model, every combination of scenario x
method x human family x tau_h_max x plant (link masses at the corners of the box
[1 - r, 1 + r]^n, and optionally the model itself) and counts, per run, the samples and
the holds (sub-steps) with a hard barrier below 0, the fallbacks, the steps whose margins
were not met and the steps whose QP was infeasible (a hard row needed slack): the
guarantee holds only where the rows are feasible, so a violation in a run with no
infeasible step would be a failure of the margins themselves. ``python examples/worst_case_matrix.py`` prints it with the
margins on and off; ``tests/test_worst_case.py`` asserts on it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import Params
from cogsym.sim.humans import HUMANS
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.study.metrics import run_metrics, true_runs

MATRIX_TAU = (0.2, 1.0, 5.0)
MATRIX_METHODS = ("proposed", "fixed-weight")
#: a hard row's slack above this (in the row's units) means its QP was infeasible: the quadratic
#: penalty leaves slacks of lambda / (2 rho) on feasible active rows, at most 0.009 in this matrix at
#: tau_h_max <= 1, while the rows the margins make infeasible at 5 N m need slacks of 2 to 1760
INFEASIBLE_SLACK = 0.1


def infeasible_mask(tr) -> np.ndarray:
    """Per step: its QP needed more than :data:`INFEASIBLE_SLACK` of slack on a hard row."""
    hard = np.array(tr.meta["hard"], bool)
    return np.any(tr["slack"][:, hard] > INFEASIBLE_SLACK, axis=1)


def infeasible_steps(tr) -> int:
    """Steps of a trajectory whose QP needed more than :data:`INFEASIBLE_SLACK` of slack on a hard row."""
    return int(np.sum(infeasible_mask(tr)))


#: an infeasible step up to this long before a barrier went below 0 counts as the violation's cause:
#: 1 / 5 s^-1, the time constant of the paper's class-K gains (the Panda's 20 and 40 are faster, so
#: for it the window is longer than the rows' own time constant)
CAUSE_WINDOW_S = 0.2


def violation_episodes(tr) -> list[tuple[int, int]]:
    """(first, end) samples of every episode: a run of consecutive holds with a hard barrier below 0
    at the sample or in the sub-steps after it."""
    hard = np.array(tr.meta["hard"], bool)
    bad = np.any(tr["h_substep_min"][:, hard] < 0, axis=1) | np.any(tr["h"][:, hard] < 0, axis=1)
    return true_runs(bad)


def violating_while_feasible(tr) -> int:
    """Violating holds of the :func:`violation_episodes` with no infeasible step within them
    or in the :data:`CAUSE_WINDOW_S` before them: violations the margins should have prevented.
    A run-level count (a run with any infeasible step) would hide such an episode when the run
    was infeasible elsewhere, as the Panda's were at their start."""
    infeasible = infeasible_mask(tr)
    window = int(round(CAUSE_WINDOW_S / float(tr.meta["dt_s"])))
    return sum(end - k for k, end in violation_episodes(tr) if not infeasible[max(0, k - window) : end].any())


def max_human_torque(tr) -> float:
    """The largest ||tau_h|| a trajectory applied."""
    return float(np.max(np.linalg.norm(tr["tau_h"], axis=1)))


def mass_corners(n: int, r: float) -> list[tuple[float, ...]]:
    """Every corner of [1 - r, 1 + r]^n."""
    return [tuple(c) for c in itertools.product((1.0 - r, 1.0 + r), repeat=n)]


@dataclass(frozen=True)
class MatrixRow:
    run: RunSpec
    hard_violations: int  # samples with a hard barrier < 0
    hard_violations_substep: int  # holds whose sub-step minimum of a hard barrier is < 0
    min_h_obs_substep: float
    min_h_v_substep: float
    fallbacks: int
    margin_unmet: int
    #: steps whose QP had no solution without slack on a hard row (a slack above INFEASIBLE_SLACK):
    #: the barrier rows cannot all hold there, so the guarantee's premise (Theorem 1: s = 0) fails
    infeasible: int
    J_e: float
    max_tau_h: float  # the largest ||tau_h|| applied
    #: violating holds of episodes with no infeasible step in or just before them (violating_while_feasible)
    violating_while_feasible: int


def safety_matrix(loaded: LoadedModel, params: Params, *, scales, humans=HUMANS, taus=MATRIX_TAU,
                  scenarios=SCENARIOS, methods=MATRIX_METHODS, seed: int = 0, loop: str = "compiled",
                  progress=None) -> list[MatrixRow]:
    """One :class:`MatrixRow` per run (``scales``: the plants' mass scales, None for the model)."""
    rows = []
    combos = list(itertools.product(scenarios, methods, humans, taus, scales))
    for i, (scen, method, human, tau, scale) in enumerate(combos):
        run = RunSpec(scen, method, tau, seed, human=human, mass_scale=scale)
        tr = simulate(loaded, params, run, loop=loop)
        m = run_metrics(tr)
        rows.append(MatrixRow(run, m["hard_violations"], m["hard_violations_substep"], m["min_h_obs_substep"],
                              m["min_h_v_substep"], m["fallback_steps"], m["margin_unmet"], infeasible_steps(tr),
                              m["J_e"], max_human_torque(tr), violating_while_feasible(tr)))
        if progress is not None:
            progress(i + 1, len(combos))
    return rows


def summarise(rows: list[MatrixRow]) -> dict:
    """Totals over a matrix: runs, violating samples and holds, runs with any, fallbacks, unmet margins."""
    return {
        "runs": len(rows),
        "violating_samples": sum(r.hard_violations for r in rows),
        "violating_holds": sum(r.hard_violations_substep for r in rows),
        "runs_violating": sum(1 for r in rows if r.hard_violations or r.hard_violations_substep),
        "runs_infeasible": sum(1 for r in rows if r.infeasible),
        "runs_violating_while_feasible": sum(1 for r in rows if r.violating_while_feasible),
        "fallbacks": sum(r.fallbacks for r in rows),
        "margin_unmet": sum(r.margin_unmet for r in rows),
        "min_h_obs_substep": min(r.min_h_obs_substep for r in rows),
        "min_h_v_substep": min(r.min_h_v_substep for r in rows),
        "max_tau_h_over_bound": max(r.max_tau_h / r.run.tau_h_max for r in rows),
    }
