"""The CBF-QP (24) with its hard rows as constraints, solved with clarabel.

Decision variable z = [u (nu), s (m)], one slack per barrier row; a hard row's slack is fixed
at its relaxation r_i (0 unless the hard rows admit no input together)::

    min  sum_k w_k (u_k - u_nom,k)^2 + sum_{i soft} pen_i(s_i)      (w = 1: the paper's ||u - u_nom||^2)
    s.t. A_i u <= b_i + r_i      (hard rows: constraints, not penalties)
         A_i u - s_i <= b_i      (soft rows)
         |tau_r,j| <= tau_r_max  (optional box)

with pen_i(s) = rho_i s^2 (the paper's quadratic penalty) or rho_i s (linear;
docs/assumptions.md). Theorem 1 needs s_obs = s_v = 0, which the paper's quadratic penalty on every
row never gives where a row binds (it pays s = lambda / (2 rho)); here a hard row holds exactly
whenever the hard rows together admit an input.

When they do not (clarabel proves the QP infeasible), the step relaxes them lexicographically
(:data:`cogsym.declare.barriers.RELAXATION_ORDER`): level by level, obstacles first, then joint
limits, then the speed bound, it finds the least slack on that level's rows that the levels before
it, held at their relaxations, allow (the QP with that level's slacks weighted by 1 /
LEVEL_WEIGHT^2 and the later levels left out), and adds it to r; the QP of every row at b + r is
then feasible. ``QpSolution.relaxed`` says so and ``s`` holds, per hard row, the slack it paid.

The slacks are solved for in the scaled variable v_i = sqrt(rho_i) s_i (soft rows) or v_i =
s_i / LEVEL_WEIGHT (the level relaxed), so the Hessian is 2 I. In clarabel's form
min 1/2 z'Pz + q'z s.t. Gz + r = h, r >= 0, with z = [d~, v], d = u - u_nom = S d~ (S = diag(1 /
sqrt(w)), the weights in the variable, as the C step has them; S = I in the paper's metric) and c_i
the slack coefficient of row i in that QP (0 for a hard row)::

    P = 2 diag(1_nu, 1_m) (quadratic) or with 0 for the soft slacks (linear)
    q = [0, 0] (quadratic) or [0, sqrt(rho)] for the soft slacks (linear)
    rows: A S d~ - c v <= b + r - A u_nom,    -v <= 0 (linear penalty only),
    box:  +-d~_j <= (tau_r_max -+ u_nom,j) / S_jj

Solving for the deviation d rather than u removes the linear term -2 u_nom, whose
size (torques of ~100 N m) otherwise sets clarabel's stopping scale (the "raw-u"
formulation of examples/qp_accuracy.py: 4 of 3000 random states not Solved).

With the quadratic penalty the bound s >= 0 is left out: it is implied (a negative
slack only tightens its row and costs more), and keeping it makes every inactive
row degenerate (v = 0 with a zero multiplier), which an interior-point method
resolves only to ~sqrt(tolerance) (examples/qp_accuracy.py, "s-bound").

A result is accepted when clarabel reports ``Solved`` or ``AlmostSolved`` and every entry is
finite; ``PrimalInfeasible`` (or ``AlmostPrimalInfeasible``) starts the relaxation; anything else
is returned with ``ok = False`` for the controller's fallback.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from cogsym.declare.barriers import LEVEL_WEIGHT, RELAX_CUSHION
from cogsym.errors import ParameterError

ACCEPTED = {"Solved", "AlmostSolved"}
INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}
PENALTIES = ("quadratic", "linear")
#: the QP of every row (the other QPs are level QPs of one relaxation level)
ALL = -1



@dataclass(frozen=True)
class QpSolution:
    """One step's QP. ``s``: per row, its slack (a soft row) or the relaxation it was given (a
    hard row: 0 unless ``relaxed``). ``duals`` are clarabel's multipliers of [rows, -v <= 0
    (linear penalty only), box, extra rows] in the last QP solved."""

    u: np.ndarray
    s: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    duals: np.ndarray
    ok: bool
    relaxed: bool = False
    #: whether the margin rows took their overshoot, and whether each row kept only its latest
    #: margin row (:meth:`CbfQp.solve`)
    overshoot: bool = False
    latest_only: bool = False


class CbfQp:
    """The QP (24) for ``nu`` inputs and ``m`` rows; ``n_tau`` leading inputs are torques.

    ``levels`` gives each row's relaxation level (:func:`cogsym.declare.barriers.relaxation_levels`:
    0, 1, .. for hard rows, -1 for soft ones); without it every row is soft (the paper's QP (24)
    exactly)."""

    def __init__(self, nu: int, n_tau: int, rho, *, levels=None, penalty: str = "quadratic", tau_r_max=math.inf,
                 scale=None):
        if penalty not in PENALTIES:
            raise ParameterError(f"control.slack_penalty = {penalty!r}: expected one of {', '.join(PENALTIES)}")
        rho = np.asarray(rho, float)
        if rho.ndim != 1 or np.any(rho <= 0) or not np.all(np.isfinite(rho)):
            raise ParameterError(f"slack weights must be finite and > 0, got {rho}")
        self.nu, self.n_tau, self.m = nu, n_tau, len(rho)
        self.levels = np.full(self.m, -1) if levels is None else np.asarray(levels, int)
        if self.levels.shape != (self.m,):
            raise ParameterError(f"levels must give one relaxation level per row ({self.m}), got {levels!r}")
        self.hard = self.levels >= 0
        # one limit per torque (a number: the same for all); the box has rows for the finite ones
        self.tau_r_max = np.broadcast_to(np.asarray(tau_r_max, float), (n_tau,)).copy()
        self.rho, self.penalty = rho, penalty
        self.boxed = np.flatnonzero(np.isfinite(self.tau_r_max))
        self.w = 1.0 / np.sqrt(rho)  # a soft row's s = w * v
        # the inputs' weights w (control.qp_metric), solved for in d~ = d / scale, scale = 1 / sqrt(w)
        # (cogsym.symbolic.model.Model.qp_scale, the C step's QP_SCALE): the Hessian stays 2 I
        scale = np.ones(nu) if scale is None else np.asarray(scale, float)
        if scale.shape != (nu,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ParameterError(f"QP input scales must be {nu} finite numbers > 0, got {scale}")
        self.scale = scale
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.max_threads = 1
        # the rows are normalised in _solve(); clarabel's own equilibration on top of that
        # changed nothing measurable ("equil" in examples/qp_accuracy.py), so it is off
        self.settings.equilibrate_enable = False
        # Tighter than clarabel's defaults (1e-8): at the defaults u lands up to 3.6e-5 x
        # max(1, |u_nom|) from the exact optimum, at these values 1.1e-8 (3000 random states,
        # python examples/qp_accuracy.py)
        self.settings.tol_gap_abs = 1e-12
        self.settings.tol_gap_rel = 1e-12
        self.settings.tol_feas = 1e-10
        self.settings.tol_ktratio = 1e-8
        self.settings_short_step = clarabel.DefaultSettings()
        for name in ("verbose", "max_threads", "equilibrate_enable", "tol_gap_abs", "tol_gap_rel", "tol_feas",
                     "tol_ktratio"):
            setattr(self.settings_short_step, name, getattr(self.settings, name))
        self.settings_short_step.max_step_fraction = 0.9

    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, extra=None, tau_r_max=None) -> QpSolution:
        """Solve for rows ``A`` (m, nu), ``b`` (m,) and the nominal input ``u_nom`` (nu,), relaxing
        the hard rows lexicographically if they admit no input (module docstring).

        ``extra = (A_x (k, nu), b_x (k,), owner (k,), overshoot (k,))`` adds rows A_x u - s_owner <=
        b_x - overshoot that share the slack (and relaxation) of row ``owner`` (the margin rows of
        :mod:`cogsym.control.cbf_qp`; without the overshoot where with it they admit no input, and
        ``QpSolution.overshoot`` says which; and where they then admit no input, each row's latest
        margin row alone); their multipliers come last in ``duals``.
        ``tau_r_max`` (n_tau,) replaces the box's limits for this solve (finite where the
        constructor's are)."""
        m = self.m
        A_all, b_all, owners, over = A, b, np.arange(m), np.zeros(m)
        if extra is not None and len(extra[1]):
            A_all = np.vstack([A, extra[0]])
            b_all = np.concatenate([b, extra[1]])
            owners = np.concatenate([owners, np.asarray(extra[2], int)])
            over = np.concatenate([over, np.asarray(extra[3], float)])
        limits = self.tau_r_max if tau_r_max is None else np.asarray(tau_r_max, float)
        relax = np.zeros(m)
        t0 = time.perf_counter()
        status, z, duals, iterations = self._solve(A_all, b_all - over, owners, u_nom, limits, relax, ALL)
        overshoot = bool(np.any(over))
        if status in INFEASIBLE and overshoot:
            # the overshoot only speeds the margins up: without it the margin rows are the margins'
            # linearisations, which hold wherever the (convex) margins do
            overshoot = False
            status, z, duals, it = self._solve(A_all, b_all, owners, u_nom, limits, relax, ALL)
            iterations += it
        latest_only = False
        if status in INFEASIBLE and len(owners) > m:
            # each row's latest margin row alone (the rows are given oldest first): with convex margins
            # no cut removes an input that meets them, yet the QP with every cut can report none where
            # this one finds an input that meets them (checked like any answer); which of the solver's
            # tolerance or a margin's kink causes it is not known
            latest = np.zeros(len(owners), bool)
            latest[:m] = True
            last = {int(o): k for k, o in enumerate(owners) if k >= m}
            latest[list(last.values())] = True
            A_all, b_all, owners, latest_only = A_all[latest], b_all[latest], owners[latest], True
            status, z, duals, it = self._solve(A_all, b_all, owners, u_nom, limits, relax, ALL)
            iterations += it
        relaxed = False
        if status in INFEASIBLE and self.hard.any():
            for level in range(int(self.levels.max()) + 1):
                status, z, duals, it = self._solve(A_all, b_all, owners, u_nom, limits, relax, level)
                iterations += it
                if status in ACCEPTED:
                    continue
                if status not in INFEASIBLE:
                    break
                status, z, duals, it = self._solve(A_all, b_all, owners, u_nom, limits, relax, level, slack_level=True)
                iterations += it
                if status not in ACCEPTED:
                    break
                # the slack paid: at the level QP's input (in the box), each row's violation (its own or a
                # margin row's) with a cushion of the solvers' accuracy, on this level's rows and any
                # earlier one that the solver met only to its tolerance, so that the input holds them all
                u = u_nom + self.scale * z[: self.nu]
                u[self.boxed] = np.clip(u[self.boxed], -limits[self.boxed], limits[self.boxed])
                paid = np.full(m, -np.inf)
                np.maximum.at(paid, owners, A_all @ u - b_all - relax[owners])
                held = (self.levels >= 0) & (self.levels <= level)
                relax[held] += np.maximum(0.0, paid[held] + RELAX_CUSHION * (1 + np.abs(b[held])))
                relaxed = True
            else:
                status, z, duals, it = self._solve(A_all, b_all, owners, u_nom, limits, relax, ALL)
                iterations += it
        nu = self.nu
        ok = status in ACCEPTED and bool(np.all(np.isfinite(z)))
        return QpSolution(u=u_nom + self.scale * z[:nu], s=np.where(self.hard, relax, self.w * z[nu:]), status=status,
                          iterations=iterations, solve_time_s=time.perf_counter() - t0, duals=duals, ok=ok,
                          relaxed=relaxed, overshoot=overshoot, latest_only=latest_only)

    def _solve(self, A_all, b_all, owners, u_nom, limits, relax, level, *, slack_level=False):
        """One QP: every row (``level = ALL``) or the level QP of ``level`` (module docstring).
        Returns (clarabel's status, z = [d~, v] (nu + m,), the multipliers, its iterations)."""
        m, nu = self.m, self.nu
        lv = self.levels[owners]
        if level == ALL:
            keep = np.ones(len(owners), bool)
            coef = np.where(self.hard[owners], 0.0, self.w[owners])
        else:
            # the level's slack in its own units (coefficient 1) and the inputs' cost scaled by
            # LEVEL_WEIGHT^2 (below): the same problem as the C step's slack coefficient LEVEL_WEIGHT,
            # in the scaling an interior-point method resolves
            keep = (lv >= 0) & (lv <= level)
            coef = np.where(slack_level & (lv == level), 1.0, 0.0)
        A_k, b_k, own, coef = A_all[keep], b_all[keep] + relax[owners[keep]], owners[keep], coef[keep]
        k = len(b_k)
        W = np.zeros((k, m))
        W[np.arange(k), own] = coef
        A_scaled = A_k * self.scale
        norms = np.sqrt(np.sum(A_scaled**2, axis=1) + coef**2)
        norms = np.where(norms > 0, norms, 1.0)
        blocks_G = [np.hstack([A_scaled, -W]) / norms[:, None]]
        blocks_h = [(b_k - A_k @ u_nom) / norms]
        scales = [norms]
        soft = ~self.hard
        linear = self.penalty == "linear" and level == ALL
        if linear and soft.any():  # -v <= 0 for the soft slacks
            blocks_G.append(np.hstack([np.zeros((soft.sum(), nu)), -np.eye(m)[soft]]))
            blocks_h.append(np.zeros(soft.sum()))
            scales.append(np.ones(soft.sum()))
        boxed = self.boxed
        if boxed.size:
            box = np.hstack([np.eye(nu)[boxed], np.zeros((boxed.size, m))])
            lim = limits[boxed]
            # a box row +-d_j <= c is +-scale_j d~_j <= c divided by scale_j
            for sign in (1.0, -1.0):
                blocks_G.append(sign * box)
                blocks_h.append((lim - sign * u_nom[boxed]) / self.scale[boxed])
                scales.append(self.scale[boxed])
        G = sparse.csc_matrix(np.vstack(blocks_G))
        h = np.concatenate(blocks_h)
        diag = np.concatenate([2.0 * np.ones(nu) * (LEVEL_WEIGHT**2 if slack_level else 1.0), 2.0 * np.ones(m)])
        q = np.zeros(nu + m)
        if linear:
            diag[nu:][soft] = 0.0
            q[nu:][soft] = np.sqrt(self.rho[soft])
        P = sparse.triu(sparse.diags(diag)).tocsc()
        cones = [clarabel.NonnegativeConeT(G.shape[0])]
        sol = clarabel.DefaultSolver(P, q, G, h, cones, self.settings).solve()
        status = str(sol.status)
        if status not in ACCEPTED and status not in INFEASIBLE:
            # clarabel can cycle (gap stuck near 1e-2, k/t ~ 1) on a row and its margin row, nearly
            # parallel and sharing a slack, or stop with InsufficientProgress on a QP of the Panda's
            # rows alone; a shorter step (0.9 of the way to the boundary instead of 0.99) solves them
            sol = clarabel.DefaultSolver(P, q, G, h, cones, self.settings_short_step).solve()
            status = str(sol.status)
        z = np.asarray(sol.x, float)
        if z.shape != (nu + m,):
            z = np.full(nu + m, np.nan)
        duals = np.asarray(sol.z, float) / np.concatenate(scales) if len(sol.z) == G.shape[0] else np.zeros(0)
        return status, z, duals, int(sol.iterations)
