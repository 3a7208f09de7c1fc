"""Whether any input meets every hard row with its margins: bounds by cutting planes.

The step (:mod:`cogsym.control.cbf_qp`) asks, at one state, for u with

    g_i(u) = a_i u + nu_i(u) - b_i <= 0      for every hard row i,   |tau_r,j| <= tau_r_max,j,

and, when it cannot find one, pays slack (Theorem 1's premise, a feasible QP, fails there). Its
cutting planes stop after MARGIN_SOLVES solves, so a step flagged infeasible does not by itself show
that no input exists. :func:`robust_feasibility` decides it: with each row on its own scale
c_i = max(1, |a_i| |u_nom| + |b_i|) it minimises

    phi(u) = max_i g_i(u) / c_i      over the torque box

by Kelley's cutting-plane method: each iterate u_j adds, per hard row, the plane
g_i(u_j) + dg_i/du (u - u_j) <= c_i t, and the linear program min t over the planes gives

    lower = min t  <=  min phi  <=  upper = min_j phi(u_j).

When every g_i is convex in u the planes lie below it, so ``lower > 0`` (above GAP_TOL) proves that no input in the box
meets every hard row (``"infeasible"``), and ``upper <= 0`` exhibits one that does (``"feasible"``).
Every margin is convex in u (the mass margin, a sum of norms and absolute values of affine functions of
tau_r, :mod:`cogsym.symbolic.margins`, and the hold rows, :mod:`cogsym.symbolic.hold_rows`), so the lower
bound is a proof. A joint without a torque limit is bounded at
UNBOUNDED_TORQUE_NM so that the linear program has a minimum; the bound found then holds for every
input up to that torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from cogsym.control.base import StepInputs
from cogsym.control.cbf_qp import CbfQpController
from cogsym.errors import ControlError, ParameterError

#: the box of a joint with no torque limit (N m), and of every joint with ``box=False``
UNBOUNDED_TORQUE_NM = 1e6
#: Kelley's method stops when upper - lower is below this (phi is in the rows' own scales); a lower
#: bound proves infeasibility only above it, 10x the LP solver's feasibility tolerance (HiGHS: 1e-7)
GAP_TOL = 1e-6
MAX_ITERATIONS = 300


@dataclass(frozen=True)
class FeasibilityBound:
    """``lower <= min_u max_i g_i(u) / c_i <= upper`` over the box (module docstring); ``u`` attains
    ``upper``; ``worst`` names the hard row of largest g_i(u) / c_i there. ``verdict`` is
    "infeasible" (lower > GAP_TOL), "feasible" (upper <= 0) or "undecided" (the iterations ran out)."""

    lower: float
    upper: float
    u: np.ndarray
    worst: str
    iterations: int

    @property
    def verdict(self) -> str:
        if self.upper <= 0:
            return "feasible"
        if self.lower > GAP_TOL:
            return "infeasible"
        return "undecided"


def robust_feasibility(controller: CbfQpController, inp: StepInputs, *, box: bool = True, without: tuple[str, ...] = (),
                       max_iterations: int = MAX_ITERATIONS) -> FeasibilityBound:
    """Bounds on the hard rows' best worst violation at ``inp`` (module docstring). ``box=False``
    drops the torque limits (every joint within UNBOUNDED_TORQUE_NM): whether the rows conflict
    whatever the motors could give. ``without`` leaves out the hard rows it names, to find
    which rows conflict."""
    if controller.method == "no-cbf":
        raise ParameterError("robust_feasibility: the controller's method is 'no-cbf', which has no QP rows; "
                             "make it with method 'proposed' or 'fixed-weight'")
    n = controller.n
    every = [d.barrier.name for d in controller.barriers]
    unknown = sorted(set(without) - set(every))
    if unknown:
        raise ParameterError(f"robust_feasibility: without = {unknown}: no such row; the rows are {', '.join(every)}")
    hard = np.array([d.barrier.hard and d.barrier.name not in without for d in controller.barriers], bool)
    if not hard.any():
        raise ParameterError(f"robust_feasibility: without = {list(without)} leaves no hard row to bound")
    names = [name for name, keep in zip(every, hard) if keep]
    u_nom, A, b, _, _ = controller.evaluate(inp)
    A, b = A[hard], b[hard]
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b)) and np.all(np.isfinite(u_nom))):
        raise ParameterError("robust_feasibility: the rows or u_nom are not finite at this state; the step takes "
                             "its fallback there (Status.ROWS_NOT_FINITE), and there is nothing to bound")
    limit = np.full(n, UNBOUNDED_TORQUE_NM)
    if box:
        limit = np.minimum(limit, controller.tau_r_max(inp.alpha))
    bounds = [(-lj, lj) for lj in limit] + [(None, None)] * (controller.nu - n) + [(None, None)]
    scale = np.maximum(1.0, np.abs(A) @ np.abs(u_nom) + np.abs(b))

    u = u_nom.copy()
    u[:n] = np.clip(u[:n], -limit, limit)
    planes_A, planes_b = [], []
    lower, upper, best_u, worst = -np.inf, np.inf, u, names[0]
    for iteration in range(1, max_iterations + 1):
        nu_sd, nu_unc = controller.margins(u)
        g = A @ u + (nu_sd + nu_unc)[hard] - b
        phi = g / scale
        if phi.max() < upper:
            upper, best_u, worst = float(phi.max()), u.copy(), names[int(np.argmax(phi))]
        if upper <= 0 or upper - lower <= GAP_TOL:
            break
        dg = A + controller.margin_jacobian(u)[hard]
        # g_i(u_j) + dg_i (v - u_j) <= c_i t  over the LP's (v, t):  [dg_i, -c_i] [v; t] <= dg_i u_j - g_i(u_j)
        planes_A.append(np.hstack([dg, -scale[:, None]]))
        planes_b.append(dg @ u - g)
        lp = linprog(np.r_[np.zeros(controller.nu), 1.0], A_ub=np.vstack(planes_A), b_ub=np.concatenate(planes_b),
                     bounds=bounds, method="highs")
        if lp.status != 0:
            raise ControlError(f"robust_feasibility: the cutting-plane LP ended with {lp.message!r}")
        lower, u = max(lower, float(lp.fun)), lp.x[: controller.nu]
        if lower > GAP_TOL:
            break
    return FeasibilityBound(lower, upper, best_u, worst, iteration)
