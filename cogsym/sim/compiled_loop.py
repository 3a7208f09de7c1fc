"""The whole closed loop in generated C: ``<m>_simulate`` (see :mod:`cogsym.codegen.step`).

:func:`run_compiled` runs one scenario in C and returns the same per-step log the
Python loop of :mod:`cogsym.sim.simulate` produces.
"""

from __future__ import annotations

import numpy as np

from cogsym.codegen.step import METHOD_CODES
from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import status_text
from cogsym.control.fast import CompiledModel, solved_message
from cogsym.errors import ControlInputError
from cogsym.status import Status


def run_compiled(loaded: LoadedModel, method: str, tau_h_max: float, dt: float, x0, alpha0, signals, label: str) -> dict:
    """Run ``<m>_simulate``; returns the per-step log of :func:`cogsym.sim.simulate.simulate`.

    If the state became non-finite after step k, the log holds steps 0..k and
    ``log["_diverged"] = k`` (the caller explains it)."""
    c = CompiledModel(loaded)
    lay = c.layout
    c_task, f_int, disturbed, ref, tau_h = signals
    N = len(c_task)
    arrays = [np.ascontiguousarray(a, dtype=float) for a in
              (x0, c_task, f_int, disturbed, ref.q_d, ref.qd_d, ref.qdd_d, tau_h)]
    log_x = np.zeros((N, lay.nx))
    log_out = np.zeros((N, lay.n_out))
    log_p = np.zeros((N, 2))
    rc = getattr(c.lib, f"{c.name}_simulate")(
        N, dt, tau_h_max, METHOD_CODES[method], c.ptr(arrays[0]), float(alpha0), *(c.ptr(a) for a in arrays[1:]),
        c.ptr(log_x), c.ptr(log_out), c.ptr(log_p), c.work,
    )
    diverged = None
    if rc != 0:
        diverged = -rc - 1
        N = diverged + 1
        log_x, log_out, log_p = log_x[:N], log_out[:N], log_p[:N]
    o = {k: log_out[:, off : off + s] for k, (off, s) in lay.outputs.items()}
    codes = o["status"][:, 0].astype(np.int64)
    bad = np.flatnonzero(codes & (Status.NONFINITE_INPUT | Status.INPUT_OUT_OF_RANGE))
    if bad.size:
        raise ControlInputError(f"{label}: step {bad[0]} of the compiled loop refused its input "
                                f"({Status(int(codes[bad[0]])).describe()})")
    m, nu = lay.m, lay.nu
    return {
        "x": log_x, "u": o["u"].copy(), "u_nom": o["u_nom"].copy(), "slack": o["slack"].copy(),
        "residual": o["residual"].copy(), "h": o["h"].copy(), "delta": o["delta"].copy(),
        "rows_A": o["rows_A"].reshape(N, nu, m).transpose(0, 2, 1).copy(), "rows_b": o["rows_b"].copy(),
        "alpha_d": o["alpha_d"][:, 0].copy(), "alpha_cog": o["alpha_cog"][:, 0].copy(), "P": o["P"][:, 0].copy(),
        "sigma": o["sigma"][:, 0].copy(), "alpha_next": o["alpha_next"][:, 0].copy(),
        "status": codes,
        "qp_status": np.array([status_text(Status(int(k)), "" if k else solved_message(method)) for k in codes]),
        "qp_iterations": o["iterations"][:, 0].astype(np.int64), "solve_time_s": np.full(N, np.nan),
        "fallback": (codes & Status.FALLBACK).astype(bool), "p": log_p,
    } | ({"_diverged": diverged} if diverged is not None else {})
