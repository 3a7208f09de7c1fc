"""``method = "mpc"`` and ``"mpc-rti"``: the MPC of (15) as a :class:`~cogsym.control.base.Controller`.

Each step solves the NLP from the current state over the reference of the next N
stages (read from the step's sample index ``k``): to convergence (``"mpc"``,
:class:`~cogsym.control.mpc.solver.Mpc`), or by one real-time iteration (``"mpc-rti"``,
:class:`~cogsym.control.mpc.rti.RtiMpc`). A step whose solve fails, or takes
longer than ``mpc.time_budget_s``, is replaced by the CBF-QP (the proposed method's
controller) and flagged ``FALLBACK`` with ``MPC_FAILED`` or ``OVER_BUDGET``; a warm
start that failed and was solved again cold sets ``COLD_RESTART``.

With ``mpc.safety_filter`` ("rti" by default: the real-time iteration's; "all"; "none") a solved
step's input is filtered by the CBF-QP (the compiled step's method "filter", :meth:`FastStep.filter
<cogsym.control.fast.FastStep.filter>`, for a compiled model; else
:meth:`~cogsym.control.cbf_qp.CbfQpController.filter`): the
input nearest it that meets every hard row with its margins, whatever the MPC's own constraints miss
(the hold, the human between stages, the model box, a real-time iteration's linearisation). A step so
filtered that reports no MARGIN_UNMET, HARD_RELAXED or FALLBACK meets the premise of the CBF-QP's hold
argument; that the filter finds such an input at every state is checked per step, not covered by the
envelope (searched for the CBF-QP's own nominal). The step's u_nom is then the MPC's input, and its
solve time the two together (the time budget is the MPC's alone).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from cogsym.compile.runtime import LoadedModel
from cogsym.control.base import Controller, StepInputs, StepResult
from cogsym.control.cbf_qp import CbfQpController
from cogsym.control.fast import FastStep
from cogsym.control.mpc.rti import RtiMpc
from cogsym.control.mpc.solver import Mpc
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params, Settings
from cogsym.errors import ControlInputError, ParameterError
from cogsym.status import Status


def horizon_reference(reference, k: int, N: int, stride: int = 1) -> np.ndarray:
    """[q_d; qd_d] (2n, N+1) at the N+1 stages from sample k of ``reference`` (sampled at
    sim.dt_s, stages ``stride`` samples apart), the last sample held past its end."""
    idx = np.minimum(k + stride * np.arange(N + 1), len(reference.q_d) - 1)
    return np.vstack([reference.q_d[idx].T, reference.qd_d[idx].T])


class MpcController(Controller):
    """The MPC, with the CBF-QP as its fallback:
    ``MpcController(loaded, settings=None, reference=..., tau_h_max=..., transcription=..., solver=...)``.

    ``reference`` has ``q_d``, ``qd_d`` sampled at sim.dt_s, long enough for the horizon after the
    last sample (N stages more); ``settings`` (run-time :class:`~cogsym.declare.params.Settings`)
    default to the model's own, ``tau_h_max`` to their ``tau_h_max_Nm``; ``rti``: one real-time iteration per step
    (``solver``: then the QP solver, ``mpc.rti_qp_solver`` by default)."""

    def __init__(self, loaded: LoadedModel, settings: Settings | Params | None = None, *, reference,
                 tau_h_max: float | None = None, transcription: MultipleShooting | None = None,
                 solver: str | None = None, rti: bool = False):
        loaded = loaded.with_settings(settings, caller="MpcController")
        params = loaded.params
        self.method = "mpc-rti" if rti else "mpc"
        if rti:
            self.mpc = RtiMpc(loaded.model, params, transcription, solver, build_dir=loaded.build_dir)
        else:
            self.mpc = Mpc(loaded.model, params, transcription, solver, compiled=loaded.backend == "c",
                           build_dir=loaded.build_dir)
        ratio = self.mpc.tr.dt_s / params.sim.dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ParameterError(f"mpc.dt_s = {self.mpc.tr.dt_s} must be a multiple of sim.dt_s = {params.sim.dt_s}")
        self.stride = int(round(ratio))
        self.ref = reference
        self.cbf = CbfQpController(loaded, tau_h_max=tau_h_max)
        self.budget = params.mpc.time_budget_s
        mode = params.mpc.safety_filter
        self.filtered = mode == "all" or (mode == "rti" and rti)
        # the filter: the compiled step's, the same QP (tests/test_fastloop.py) in microseconds
        self.fast = (FastStep(loaded, tau_h_max=tau_h_max, dt=params.sim.dt_s, strict=False)
                     if self.filtered and loaded.backend == "c" else None)

    def reset(self) -> None:
        self.mpc.reset()

    def _filter(self, inp: StepInputs, u: np.ndarray) -> StepResult:
        """The CBF-QP's filter of ``u``, timed; the Python one for an input the compiled step refuses (outside
        the model's domain), which it brakes from."""
        if self.fast is None:
            return self.cbf.filter(inp, u)
        t0 = time.perf_counter()
        try:
            rep = self.fast.filter(inp, u)
        except ControlInputError:
            return self.cbf.filter(inp, u)
        return dataclasses.replace(rep, solve_time_s=time.perf_counter() - t0)

    def step(self, inp: StepInputs) -> StepResult:
        ref = horizon_reference(self.ref, inp.k, self.mpc.N, self.stride)
        # the start shifted by a stage only when samples are a stage apart: for samples closer than half a
        # stage the last answer, unshifted, lies nearer the new horizon's stages
        sol = self.mpc.solve(np.asarray(inp.x, float), float(inp.alpha), float(inp.c_task), float(inp.f_int), ref,
                             shift=self.stride == 1)
        flags = Status.COLD_RESTART if sol.cold_restart else Status.OK
        if sol.ok and sol.wall_s <= self.budget and self.filtered:
            rep = self._filter(inp, sol.u)
            return dataclasses.replace(rep, status=flags | rep.status, message=f"{sol.message}; filter: {rep.message}",
                                       iterations=sol.iterations + rep.iterations,
                                       solve_time_s=sol.wall_s + rep.solve_time_s)
        if sol.ok and sol.wall_s <= self.budget:
            u_nom, A, b, h, delta = self.cbf.evaluate(inp)  # the CBF-QP's rows and nominal, logged beside it
            u = sol.u
            return StepResult(u=u, u_nom=u_nom, slack=np.zeros(len(b)), residual=A @ u - b, h=h, delta=delta, rows_A=A,
                              rows_b=b, status=flags, message=sol.message, iterations=sol.iterations,
                              solve_time_s=sol.wall_s)
        flags |= Status.FALLBACK | (Status.OVER_BUDGET if sol.ok else Status.MPC_FAILED)
        message = sol.message if not sol.ok else f"{sol.message} in {sol.wall_s * 1e3:.1f} ms"
        rep = self.cbf.step(inp)  # the CBF-QP takes over this step
        return dataclasses.replace(rep, status=flags | rep.status, message=message, iterations=sol.iterations,
                                   solve_time_s=sol.wall_s + rep.solve_time_s)
