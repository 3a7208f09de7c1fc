"""The whole closed loop in generated C: ``<m>_simulate`` (see :mod:`cogsym.codegen.step`).

:func:`run_compiled` runs one scenario in C and returns the same per-step log the
Python loop of :mod:`cogsym.sim.simulate` produces.
"""

from __future__ import annotations

import numpy as np

from cogsym.codegen.step import HUMAN_CODES, METHOD_CODES
from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import status_text
from cogsym.control.fast import CompiledModel, solved_message
from cogsym.errors import ControlInputError
from cogsym.sim.humans import FEEDBACK_HUMANS
from cogsym.sim.loop import LoopLog
from cogsym.status import SOLVED_BITS, Status


def run_compiled(loaded: LoadedModel, run, dt: float, substeps: int, x0, alpha0, signals):
    """Run ``<m>_simulate`` for ``run`` (a :class:`~cogsym.sim.simulate.RunSpec`) on ``signals``
    (:class:`~cogsym.sim.loop.Signals`); returns its :class:`~cogsym.sim.loop.LoopLog`,
    whose ``diverged_at = k`` if the state became non-finite after step k (the caller explains it)."""
    c = CompiledModel(loaded)
    lay = c.layout
    c_task, f_int, disturbed = signals.c_task, signals.f_int, signals.disturbed
    ref, tau_h = signals.reference, signals.tau_h
    N, n = len(c_task), lay.n
    scale = np.ones(n) if run.mass_scale is None else np.asarray(run.mass_scale, float)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in
              (scale, x0, c_task, f_int, disturbed, ref.q_d, ref.qd_d, ref.qdd_d, tau_h)]
    log_x = np.zeros((N, lay.nx))
    log_out = np.zeros((N, lay.n_out))
    log_p = np.zeros((N, lay.dim_p))
    log_tau_h = np.zeros((N, n))
    log_h_sub = np.zeros((N, lay.m))
    human = HUMAN_CODES["worst-case" if run.human in FEEDBACK_HUMANS else "series"]
    rc = getattr(c.lib, f"{c.name}_simulate")(
        N, dt, run.tau_h_max, METHOD_CODES[run.method], human, substeps, c.ptr(arrays[0]), c.ptr(arrays[1]),
        float(alpha0), *(c.ptr(a) for a in arrays[2:]), c.ptr(log_x), c.ptr(log_out), c.ptr(log_p), c.ptr(log_tau_h),
        c.ptr(log_h_sub), c.work,
    )
    return compiled_log(c, run, rc, log_x, log_out, log_p, log_tau_h, log_h_sub)


def compiled_log(c: CompiledModel, run, rc: int, log_x, log_out, log_p, log_tau_h, log_h_sub) -> LoopLog:
    """The :class:`~cogsym.sim.loop.LoopLog` of a C loop that returned ``rc`` (0, or -(k+1) when the
    state became non-finite in step k) with these logs (N rows each; ``log_out`` the step's outputs)."""
    lay = c.layout
    label = run.label()
    diverged, N = None, len(log_x)
    if rc != 0:
        diverged = -rc - 1
        N = diverged + 1
        log_x, log_out, log_p, log_tau_h, log_h_sub = log_x[:N], log_out[:N], log_p[:N], log_tau_h[:N], log_h_sub[:N]
    o = {k: log_out[:, off : off + s] for k, (off, s) in lay.outputs.items()}
    codes = o["status"][:, 0].astype(np.int64)
    bad = np.flatnonzero(codes & (Status.NONFINITE_INPUT | Status.INPUT_OUT_OF_RANGE))
    if bad.size:
        raise ControlInputError(f"{label}: step {bad[0]} of the compiled loop refused its input "
                                f"({Status(int(codes[bad[0]])).describe()})")
    m, nu = lay.m, lay.nu
    return LoopLog({
        "x": log_x, "u": o["u"].copy(), "u_nom": o["u_nom"].copy(), "slack": o["slack"].copy(),
        "residual": o["residual"].copy(), "h": o["h"].copy(), "delta": o["delta"].copy(),
        "rows_A": o["rows_A"].reshape(N, nu, m).transpose(0, 2, 1).copy(), "rows_b": o["rows_b"].copy(),
        "alpha_d": o["alpha_d"][:, 0].copy(), "alpha_cog": o["alpha_cog"][:, 0].copy(), "P": o["P"][:, 0].copy(),
        "sigma": o["sigma"][:, 0].copy(), "alpha_next": o["alpha_next"][:, 0].copy(),
        "status": codes,
        "qp_status": _status_texts(codes, solved_message(run.method)),
        "qp_iterations": o["iterations"][:, 0].astype(np.int64), "solve_time_s": np.full(N, np.nan),
        "fallback": (codes & Status.FALLBACK).astype(bool), "p": log_p, "tau_h": log_tau_h,
        "h_substep_min": log_h_sub, "margin_sd": o["margin_sd"].copy(), "margin_unc": o["margin_unc"].copy(),
    }, diverged_at=diverged)


def _status_texts(codes: np.ndarray, solved: str) -> np.ndarray:
    """The log's words for every step's status code (each distinct code is described once)."""
    unique, inverse = np.unique(codes, return_inverse=True)
    words = [status_text(Status(int(k)), "" if k & ~SOLVED_BITS else solved) for k in unique]
    return np.array(words)[inverse.reshape(-1)]
