"""``method = "mpc"``: the MPC of (15) as a controller, with the CBF-QP as its fallback."""

from __future__ import annotations

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.control.cbf_qp import Controller, StepReport
from cogsym.control.mpc.solver import Mpc
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import ParameterError


def horizon_reference(reference, k: int, N: int, stride: int = 1) -> np.ndarray:
    """[q_d; qd_d] (2n, N+1) at the N+1 stages from sample k of ``reference`` (sampled at
    sim.dt_s, stages ``stride`` samples apart), the last sample held past its end."""
    idx = np.minimum(k + stride * np.arange(N + 1), len(reference.q_d) - 1)
    return np.vstack([reference.q_d[idx].T, reference.qd_d[idx].T])


class MpcController:
    """``method = "mpc"`` in the simulator: the MPC, with the CBF-QP as its fallback."""

    def __init__(self, loaded: LoadedModel, params: Params, tau_h_max: float, reference, *,
                 transcription: MultipleShooting | None = None, solver: str | None = None):
        build_dir = loaded.build.path.parent if loaded.build is not None else "generated"
        self.mpc = Mpc(loaded.model, params, transcription, solver, compiled=loaded.backend == "c", build_dir=build_dir)
        if abs(self.mpc.tr.dt_s - params.sim.dt_s) > 1e-12 and abs(
                self.mpc.tr.dt_s / params.sim.dt_s - round(self.mpc.tr.dt_s / params.sim.dt_s)) > 1e-9:
            raise ParameterError(f"mpc.dt_s = {self.mpc.tr.dt_s} must be a multiple of sim.dt_s = {params.sim.dt_s}")
        self.stride = int(round(self.mpc.tr.dt_s / params.sim.dt_s))
        self.ref = reference  # sampled at sim.dt_s, long enough for the horizon
        self.cbf = Controller(loaded, params, "proposed", tau_h_max)
        self.budget = params.mpc.time_budget_s

    def step(self, x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d, *, k: int) -> StepReport:
        refs = (x, alpha, c_task, f_int, disturbed, q_d, qd_d, qdd_d)
        u_nom, A, b, h, delta = self.cbf.evaluate(*refs)  # logged with every step
        ref = horizon_reference(self.ref, k, self.mpc.N, self.stride)
        u, ok, status, iters, wall = self.mpc.solve(np.asarray(x, float), float(alpha), float(c_task), float(f_int), ref)
        if ok and wall <= self.budget:
            return StepReport(u, u_nom, np.zeros(len(b)), A @ u - b, h, delta, A, b, status, iters, wall, False)
        why = status if not ok else f"over budget ({wall * 1e3:.1f} ms)" + (
            ", cold restart" if status.startswith("cold restart") else "")
        rep = self.cbf.step(*refs)  # the CBF-QP takes over this step
        return StepReport(rep.u, rep.u_nom, rep.slack, rep.residual, rep.h, rep.delta, rep.A, rep.b,
                          f"fallback: {why}"[:48], iters, wall + rep.solve_time_s, True)
