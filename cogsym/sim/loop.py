"""The closed loop in Python, for any controller and any plant: one object that holds what a run
is given (:class:`ClosedLoop`, with its :class:`Signals`) and the per-step log it returns
(:class:`LoopLog`); :func:`cogsym.sim.simulate.simulate` builds it from a run's declaration, and
the compiled loop (:mod:`cogsym.sim.compiled_loop`) returns the same log. The equations of one
sample are those of :mod:`cogsym.sim.simulate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cogsym.control.authority import Authority
from cogsym.control.base import Controller, StepInputs
from cogsym.sim.humans import WorstCaseHuman
from cogsym.sim.references import Reference


@dataclass(frozen=True, kw_only=True)
class Signals:
    """What a run's closed loop is given at each sample k: the reference (``q_d``, ``qd_d``,
    ``qdd_d``, ``p_d``), the task complexity c_task, the interaction force f_int, the disturbance
    flag and the human torque series tau_h (N, n)."""

    reference: Reference
    c_task: np.ndarray
    f_int: np.ndarray
    disturbed: np.ndarray
    tau_h: np.ndarray


@dataclass
class LoopLog:
    """A closed loop's per-step arrays (one row per sample) and, if the state became
    non-finite during step k, ``diverged_at = k`` (the arrays then hold steps 0..k)."""

    arrays: dict[str, np.ndarray]
    diverged_at: int | None = None


@dataclass(frozen=True, kw_only=True)
class ClosedLoop:
    """The closed loop of :mod:`cogsym.sim.simulate`'s docstring, for any controller and any plant.

    ``rows`` is the number of the model's rows (m); ``human`` (a feedback human) replaces the
    series ``signals.tau_h``; ``barriers`` (the model's bound ``barriers`` Function) gives each
    barrier's minimum over the plant's ``substeps`` sub-steps of each hold."""

    controller: Controller
    plant: Any
    authority: Authority
    method: str
    x0: np.ndarray
    alpha0: float
    signals: Signals
    dt: float
    rows: int
    substeps: int = 1
    human: WorstCaseHuman | None = None
    barriers: Any = None

    def run(self, progress=None) -> LoopLog:
        """Run the loop from (x0, alpha0) over every sample of ``signals``; ``progress(k, N)``
        is called after each step."""
        return _run_loop(self, progress)


def _run_loop(loop: ClosedLoop, progress) -> LoopLog:
    controller, plant, auth, method = loop.controller, loop.plant, loop.authority, loop.method
    x, alpha, dt, m, human, barriers, substeps = loop.x0, loop.alpha0, loop.dt, loop.rows, loop.human, \
        loop.barriers, loop.substeps
    sig = loop.signals
    ref, c_task, f_int, disturbed, tau_h = sig.reference, sig.c_task, sig.f_int, sig.disturbed, sig.tau_h
    N, nx = len(c_task), len(x)
    n = (nx - 2) // 2
    nu = n + 1
    dim_p = ref.p_d.shape[1]
    log = {
        "x": np.empty((N, nx)), "alpha": np.empty(N), "alpha_d": np.empty(N), "alpha_cog": np.empty(N),
        "P": np.empty(N), "sigma": np.empty(N), "u": np.empty((N, nu)), "u_nom": np.empty((N, nu)),
        "slack": np.empty((N, m)), "residual": np.empty((N, m)), "h": np.empty((N, m)), "delta": np.empty((N, m)),
        "rows_A": np.empty((N, m, nu)), "rows_b": np.empty((N, m)), "status": np.empty(N, dtype=np.int64),
        "qp_status": np.empty(N, dtype=object), "qp_iterations": np.empty(N, dtype=np.int64),
        "solve_time_s": np.empty(N), "fallback": np.empty(N, dtype=bool), "p": np.empty((N, dim_p)),
        "tau_h": np.empty((N, n)), "h_substep_min": np.full((N, m), np.nan), "margin_sd": np.zeros((N, m)),
        "margin_unc": np.zeros((N, m)),
    }

    def h_of(state):
        barriers.inputs["x"][:] = state
        barriers()
        return barriers.outputs["h"].copy()

    controller.reset()
    for k in range(N):
        target = auth.target(x[2 * n], x[2 * n + 1], c_task[k])
        rep = controller.step(StepInputs(x, alpha, c_task[k], f_int[k], disturbed[k], ref.q_d[k], ref.qd_d[k],
                                         ref.qdd_d[k], k))
        log["p"][k] = plant.end_effector(x)[:dim_p]
        log["x"][k], log["alpha"][k] = x, alpha
        log["alpha_d"][k], log["alpha_cog"][k], log["P"][k], log["sigma"][k] = (
            target.alpha_d, target.alpha_cog, target.P, target.sigma)
        log["u"][k], log["u_nom"][k], log["slack"][k], log["residual"][k] = rep.u, rep.u_nom, rep.slack, rep.residual
        log["h"][k], log["delta"][k], log["rows_A"][k], log["rows_b"][k] = rep.h, rep.delta, rep.rows_A, rep.rows_b
        log["status"][k], log["qp_status"][k], log["qp_iterations"][k] = int(rep.status), rep.status_text, rep.iterations
        log["solve_time_s"][k], log["fallback"][k] = rep.solve_time_s, rep.fallback
        if rep.margin_sd is not None:
            log["margin_sd"][k], log["margin_unc"][k] = rep.margin_sd, rep.margin_unc
        th = tau_h[k] if human is None else human.torque(x, alpha, rep.delta, rep.residual)
        log["tau_h"][k] = th
        path = plant.path(x, rep.u, th, alpha, c_task[k], f_int[k], dt, substeps)
        if barriers is not None:
            log["h_substep_min"][k] = np.min([h_of(state) for state in (x, *path)], axis=0)
        x = path[-1].copy()
        if not np.all(np.isfinite(x)):
            log = {key: v[: k + 1] for key, v in log.items()}
            log["qp_status"] = log["qp_status"].astype(str)
            return LoopLog(log, diverged_at=k)
        x[2 * n : 2 * n + 2] = np.clip(x[2 * n : 2 * n + 2], 0.0, 1.0)
        if method != "fixed-weight":
            alpha = auth.advance(alpha, target.alpha_d, dt)
        if progress is not None:
            progress(k + 1, N)
    log["qp_status"] = log["qp_status"].astype(str)
    return LoopLog(log)
