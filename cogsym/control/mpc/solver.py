"""Solving the MPC's NLP with ``nlpsol``: the compiled oracle, warm and cold starts.

The solver does not differentiate the NLP itself: every function nlpsol evaluates
(its "oracle": objective, constraints, their gradient and Jacobian, the Hessian of
the Lagrangian) is assembled stage by stage by :class:`~cogsym.control.mpc.problem.MpcProblem`,
generated as one C file, compiled once per (model, parameters, solver, N) and cached
by content hash; passing ``casadi.external("nlp", lib)`` as the NLP makes nlpsol load
each of them from the library by name. ``Mpc.reference`` is the same NLP with
CasADi's own automatic derivatives, interpreted: the tests hold the compiled oracle
against it.

The solution is warm-started from the previous one shifted by one stage; a failed
warm start is retried once from the cold start (:meth:`Mpc.solve`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import casadi as cs
import numpy as np

from cogsym.compile.builds import ensure_shared_library
from cogsym.compile.toolchain import Toolchain
from cogsym.control.mpc.problem import MpcProblem
from cogsym.control.mpc.transcription import MultipleShooting
from cogsym.declare.params import Params
from cogsym.errors import ParameterError
from cogsym.symbolic.model import Model

SOLVERS = ("fatrop", "ipopt")
# The oracle is straight-line code of tens of thousands of operations, on which gcc -O2 spends
# much more compile time than -O1 for solves little faster (python examples/bench_mpc.py builds
# and times both): -O1 gets an edited model's MPC ready sooner
ORACLE_TOOLCHAIN = Toolchain().at_optimisation("1")


@dataclass(frozen=True)
class MpcSolution:
    """One solve: the first input u0 (nu,), whether it succeeded, the solver's words, and
    iterations and wall time summed over the attempts (a cold restart is a second one)."""

    u: np.ndarray
    ok: bool
    message: str
    iterations: int
    wall_s: float
    cold_restart: bool


class Mpc:
    """The NLP of (15) for one model and parameter set, solved with ``nlpsol``."""

    def __init__(self, model: Model, params: Params, transcription: MultipleShooting | None = None,
                 solver: str | None = None, *, compiled: bool = True, build_dir: str | Path | None = None,
                 toolchain: Toolchain | None = None):
        mp = params.mpc
        self.solver_name = solver or mp.solver
        if self.solver_name not in SOLVERS:
            raise ParameterError(f"mpc.solver = {self.solver_name!r}: expected one of {', '.join(SOLVERS)}")
        self.params = params
        self.problem = pb = MpcProblem(model, params, transcription or MultipleShooting(int(mp.horizon), mp.dt_s))
        self.tr, self.margin = pb.tr, pb.margin
        self.nx, self.nu, self.N, self.lbg = pb.nx, pb.nu, pb.N, pb.lbg
        self._lbg, self._ubg = cs.DM(pb.lbg), cs.DM(pb.ubg)

        def options(mu_init: float) -> dict:
            common = {"print_time": False, "calc_lam_p": False}
            if self.solver_name == "fatrop":
                return common | {"structure_detection": "auto", "equality": pb.equality,
                                 "fatrop": {"print_level": 0, "max_iter": int(mp.max_iter), "tol": mp.tol,
                                            "mu_init": mu_init}}
            return common | {"ipopt": {"print_level": 0, "max_iter": int(mp.max_iter), "sb": "yes", "tol": mp.tol,
                                       "mu_init": mu_init, "warm_start_init_point": "yes"}}

        name = f"{model.name}_mpc"
        # CasADi's own NLP derivatives (MX automatic differentiation through the stage calls),
        # interpreted: the reference the compiled oracle is tested against, and the solver
        # when compiled=False
        nlp = pb.nlp(*pb.symbols())
        self.reference = cs.nlpsol(name, self.solver_name, nlp, options(mp.mu_init))
        self.library = None
        self.toolchain = toolchain or ORACLE_TOOLCHAIN
        if compiled:
            self.library = ensure_shared_library(*self.oracle_source(), build_dir, self.toolchain)
            nlp = cs.external("nlp", str(self.library.path))
            self.solver = cs.nlpsol(name, self.solver_name, nlp, options(mp.mu_init))
        else:
            self.solver = self.reference
        # the same NLP for cold starts, from the solvers' usual initial barrier parameter
        self.cold_solver = cs.nlpsol(f"{name}_cold", self.solver_name, nlp, options(mp.mu_init_cold))
        self.last_stats: dict = {}
        self._out = {name: i for i, name in enumerate(self.solver.name_out())}
        self._g = self.solver.get_function("nlp_g")
        self.reset()

    def oracle_source(self) -> tuple[str, dict[str, str]]:
        """The compiled oracle's (library name, {file: C source})."""
        return self.problem.oracle_source(self.solver_name, self.reference)

    def reset(self) -> None:
        """Forget the warm start: the next solve starts cold."""
        self._w_prev: np.ndarray | None = None
        self._lam_prev: np.ndarray | None = None

    def set_warm_start(self, w: np.ndarray) -> None:
        """Make ``w`` (the decision vector, nw) the previous solution the next solve shifts
        (to test what a bad start does; the closed loop never needs it)."""
        self._w_prev = np.asarray(w, dtype=float).copy()

    @property
    def warm_start(self) -> np.ndarray | None:
        """The previous solution (a copy), or None before the first successful solve."""
        return None if self._w_prev is None else self._w_prev.copy()

    def solve(self, x: np.ndarray, alpha: float, c_task: float, f_int: float, ref: np.ndarray, *,
              shift: bool = True) -> MpcSolution:
        """Solve from state ``x`` with reference ``ref`` (2n, N+1) = [q_d; qd_d] per stage.

        Warm-started from the previous solution, its first state x, shifted by one stage unless ``shift``
        is false (samples closer than half a stage: the unshifted one is the nearer start), with the
        barrier parameter ``mpc.mu_init``; if that solve fails, once more from the cold start (x held over the
        horizon, u = 0, ``mpc.mu_init_cold``), which is also the first solve's start: near a
        change of the active set (the end effector leaving the obstacle) a warm start with
        the small mu_init can stall where a cold start converges.

        A start whose constraint violation exceeds ``mpc.max_start_violation`` (or is not
        finite) is skipped: fatrop can stall inside its first iteration from such a start.

        Iterations and wall time are summed over both attempts.
        """
        nx, nu, pb = self.nx, self.nu, self.problem
        lbw, ubw = pb.bounds(x, alpha)
        p = pb.parameters(alpha, c_task, f_int, ref)
        args = [None, cs.DM(p), cs.DM(lbw), cs.DM(ubw), self._lbg, self._ubg, cs.DM(), cs.DM()]
        cold = pb.cold_start(x)
        if self._w_prev is None:
            starts = [("", cold, self.cold_solver)]
        else:
            starts = [("", pb.shifted(self._w_prev, x, shift), self.solver), ("cold restart: ", cold, self.cold_solver)]
        iterations, wall, status, ok, wopt, cold_restart = 0, 0.0, "", False, cold, False
        for label, w0, solver in starts:
            cold_restart = bool(label)
            t0 = time.perf_counter()
            args[0] = cs.DM(w0)
            violation = pb.violation(np.array(self._g.call(args[:2])[0].nonzeros()))
            if not violation <= self.params.mpc.max_start_violation:
                wall += time.perf_counter() - t0
                status = f"{label}unusable start (violation {violation:.1e})"
                continue
            args[7] = cs.DM(self._lam_prev) if solver is self.solver and self._lam_prev is not None \
                and self.solver_name == "ipopt" else cs.DM()
            # positional DM arguments: the keyword call converts every argument on each solve
            sol = solver.call(args)
            wall += time.perf_counter() - t0
            stats = self.last_stats = solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = label + str(stats.get("return_status", ""))
            wopt = np.array(sol[self._out["x"]]).ravel()
            ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(wopt)))
            if ok:
                self._w_prev = wopt
                self._lam_prev = np.array(sol[self._out["lam_g"]]).ravel()
                break
        return MpcSolution(wopt[nx : nx + nu], ok, status, iterations, wall, cold_restart)


