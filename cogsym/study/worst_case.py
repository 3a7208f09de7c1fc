"""The worst-case safety matrix: every human family, human-torque bound and mass corner.

:func:`safety_matrix` runs, for one controller model, every combination of scenario x
method x human family x tau_h_max x plant (link masses at the corners of the box
[1 - r, 1 + r]^n, and optionally the model itself) and counts, per run, the samples and
the holds (sub-steps) with a hard barrier below 0, the fallbacks, the steps whose margins
were not met and the steps whose QP was infeasible (the hard rows relaxed): the
guarantee holds only where the rows are feasible, so a violation in a run with no
infeasible step would be a failure of the margins themselves. ``python examples/worst_case_matrix.py`` prints it with the
margins on and off; ``tests/test_worst_case.py`` asserts on it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.declare.params import Params, Settings
from cogsym.sim.compiled_loop import run_compiled
from cogsym.sim.humans import HUMANS
from cogsym.sim.loop import Signals
from cogsym.sim.references import Reference
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.status import Status
from cogsym.study.metrics import run_metrics, true_runs

MATRIX_TAU = (0.2, 1.0, 5.0)
MATRIX_METHODS = ("proposed", "fixed-weight")
def infeasible_mask(tr) -> np.ndarray:
    """Per step: the hard rows admitted no input together, so the step relaxed them
    (:attr:`Status.HARD_RELAXED <cogsym.status.Status.HARD_RELAXED>`; a fallback step, which has no
    QP solution, counts too)."""
    return (np.asarray(tr["status"]) & (Status.HARD_RELAXED | Status.FALLBACK)) != 0


def infeasible_steps(tr) -> int:
    """Steps of a trajectory whose hard rows admitted no input (:func:`infeasible_mask`)."""
    return int(np.sum(infeasible_mask(tr)))


#: an infeasible step up to this long before a barrier went below 0 counts as the violation's cause:
#: 1 / 5 s^-1, the time constant of the paper's class-K gains (the Panda's 20 and 40 are faster, so
#: for it the window is longer than the rows' own time constant)
CAUSE_WINDOW_S = 0.2


def violation_episodes(tr) -> list[tuple[int, int]]:
    """(first, end) samples of every episode: a run of consecutive holds with a hard barrier below 0
    at the sample or in the sub-steps after it."""
    hard = tr.hard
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


@dataclass(frozen=True)
class MatrixRow:
    run: RunSpec
    hard_violations: int  # samples with a hard barrier < 0
    hard_violations_substep: int  # holds whose sub-step minimum of a hard barrier is < 0
    min_h_obs_substep: float
    min_h_v_substep: float
    fallbacks: int
    margin_unmet: int
    #: steps whose hard rows admitted no input together (relaxed, or the fallback): the barrier rows
    #: cannot all hold there, so the guarantee's premise (Theorem 1: s = 0) fails
    infeasible: int
    J_e: float
    max_tau_h: float  # the largest ||tau_h|| applied
    #: violating holds of episodes with no infeasible step in or just before them (violating_while_feasible)
    violating_while_feasible: int


def safety_matrix(loaded: LoadedModel, settings: Settings | Params | None = None, *, scales, humans=HUMANS, taus=MATRIX_TAU,
                  scenarios=SCENARIOS, methods=MATRIX_METHODS, seed: int = 0, loop: str = "compiled",
                  progress=None) -> list[MatrixRow]:
    """One :class:`MatrixRow` per run of ``loaded`` with ``settings`` (``scales``: the plants' mass
    scales, None for the model)."""
    loaded = loaded.with_settings(settings, caller="safety_matrix")
    rows = []
    combos = list(itertools.product(scenarios, methods, humans, taus, scales))
    for i, (scen, method, human, tau, scale) in enumerate(combos):
        run = RunSpec(scen, method, tau, seed, human=human, mass_scale=scale)
        tr = simulate(loaded, None, run, loop=loop)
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


# ----------------------------------------------------------------------------------------------
# a closed loop from one state


@dataclass(frozen=True)
class LoopCheck:
    """What :func:`closed_loop_check` saw: ``infeasible`` steps (relaxed, short of their margins or
    braking), ``violating`` holds (a hard barrier below 0 at a sample or sub-step), the least hard h."""

    steps: int
    infeasible: int
    violating: int
    h_min: float


def closed_loop_check(loaded: LoadedModel, x0, alpha0: float, tau: float, *, steps: int,
                      mass_scale=None, reference=None, c_task: float | None = None,
                      disturbed: bool = False) -> LoopCheck:
    """The compiled closed loop for ``steps`` samples from the state ``x0`` and authority ``alpha0``,
    the worst-case human at ``tau`` (computed in C at every sample), the plant's link masses ``mass_scale``
    times the model's, the proposed method. The reference starts at ``reference = (q_d, qd_d, qdd_d)`` and
    keeps its acceleration, q_d(t) = q_d + qd_d t + qdd_d t^2 / 2 (default: held still at x0's angles); the
    task load is ``c_task`` (default scenario.c_task_base) and the regulator's disturbed flag ``disturbed``;
    the sample time and sub-steps are ``loaded``'s settings'."""
    params = loaded.params
    n = loaded.model.system.n
    x0 = np.asarray(x0, float)
    if reference is None:
        reference = (x0[:n], np.zeros(n), np.zeros(n))
    q0, qd0, qdd0 = (np.asarray(r, float) for r in reference)
    t = (np.arange(steps) * params.sim.dt_s)[:, None]
    p = np.zeros((steps, loaded.model.functions["kinematics"].size1_out("p")))
    ref = Reference(q0 + qd0 * t + 0.5 * qdd0 * t**2, qd0 + qdd0 * t, np.tile(qdd0, (steps, 1)), p)
    c = params.scenario.c_task_base if c_task is None else float(c_task)
    run = SimpleNamespace(mass_scale=mass_scale, human="worst-case", tau_h_max=float(tau), method="proposed",
                          label=lambda: "closed-loop check")
    signals = Signals(reference=ref, c_task=np.full(steps, c), f_int=np.zeros(steps),
                      disturbed=np.full(steps, float(disturbed)), tau_h=np.zeros((steps, n)))
    log = run_compiled(loaded, run, params.sim.dt_s, int(params.sim.substeps), x0, float(alpha0), signals).arrays
    hard = np.array([d.barrier.hard for d in loaded.model.derived])
    bad = (log["status"] & ~int(Status.MARGIN_BLENDED)) != 0
    h = np.minimum(log["h"][:, hard], log["h_substep_min"][:, hard])
    return LoopCheck(len(log["status"]), int(bad.sum()), int(np.sum(np.any(h < 0, axis=1))), float(h.min()))
