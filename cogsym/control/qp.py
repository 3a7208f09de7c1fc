"""The CBF-QP (24), solved with clarabel.

Decision variable z = [u (nu), s (m)], one independent slack per barrier row::

    min  sum_k w_k (u_k - u_nom,k)^2 + sum_i pen_i(s_i)       (w = 1: the paper's ||u - u_nom||^2)
    s.t. A(x) u - s <= b(x),   s >= 0,   |tau_r,j| <= tau_r_max  (optional box)

with pen_i(s) = rho_i s^2 (the paper's quadratic penalty) or rho_i s (linear,
exact: s = 0 whenever rho_i exceeds the row's multiplier; README, "Assumptions").
The slacks are solved for in the scaled variable v_i = sqrt(rho_i) s_i, so the
Hessian is 2 I instead of spanning 2 .. 2 rho_obs (1e6). In clarabel's form min 1/2 z'Pz + q'z s.t. Gz + r = h, r >= 0,
with z = [d~, v], d = u - u_nom = S d~ (S = diag(1 / sqrt(w)), the weights in the variable, as the
C step has them; S = I in the paper's metric) and W = diag(1 / sqrt(rho))::

    P = 2 diag(1_nu, 1_m) (quadratic) or 2 diag(1_nu, 0) (linear)
    q = [0, 0] (quadratic) or [0, sqrt(rho)] (linear)
    rows: A S d~ - W v <= b - A u_nom,    -v <= 0 (linear penalty only),
    box:  +-d~_j <= (tau_r_max -+ u_nom,j) / S_jj

Solving for the deviation d rather than u removes the linear term -2 u_nom, whose
size (torques of ~100 N m) otherwise sets clarabel's stopping scale (the "raw-u"
formulation of examples/qp_accuracy.py: 4 of 3000 random states not Solved).

With the quadratic penalty the bound s >= 0 is left out: it is implied (a negative
slack only tightens its row and costs more), and keeping it makes every inactive
row degenerate (v = 0 with a zero multiplier), which an interior-point method
resolves only to ~sqrt(tolerance) (examples/qp_accuracy.py, "s-bound").

A result is accepted when clarabel reports ``Solved`` or ``AlmostSolved`` and
every entry is finite; anything else is returned with ``ok = False`` for the
controller's fallback.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from cogsym.errors import ParameterError

ACCEPTED = {"Solved", "AlmostSolved"}
PENALTIES = ("quadratic", "linear")


@dataclass(frozen=True)
class QpSolution:
    """One solve. ``duals`` are clarabel's multipliers of [rows, -v <= 0 (linear penalty only), box]
    in that order; the first m are the multipliers of A u - s <= b."""

    u: np.ndarray
    s: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    duals: np.ndarray
    ok: bool


class CbfQp:
    """The QP (24) for ``nu`` inputs and ``m`` rows; ``n_tau`` leading inputs are torques."""

    def __init__(self, nu: int, n_tau: int, rho, *, penalty: str = "quadratic", tau_r_max=math.inf, scale=None):
        if penalty not in PENALTIES:
            raise ParameterError(f"control.slack_penalty = {penalty!r}: expected one of {', '.join(PENALTIES)}")
        rho = np.asarray(rho, float)
        if rho.ndim != 1 or np.any(rho <= 0) or not np.all(np.isfinite(rho)):
            raise ParameterError(f"slack weights must be finite and > 0, got {rho}")
        self.nu, self.n_tau, self.m = nu, n_tau, len(rho)
        # one limit per torque (a number: the same for all); the box has rows for the finite ones
        self.tau_r_max = np.broadcast_to(np.asarray(tau_r_max, float), (n_tau,)).copy()
        self.rho, self.penalty = rho, penalty
        boxed = np.flatnonzero(np.isfinite(self.tau_r_max))
        self.boxed = boxed
        m = self.m
        self.w = 1.0 / np.sqrt(rho)  # s = w * v
        quad = np.ones(m) if penalty == "quadratic" else np.zeros(m)
        # the inputs' weights w (control.qp_metric), solved for in d~ = d / scale, scale = 1 / sqrt(w)
        # (cogsym.symbolic.model.Model.qp_scale, the C step's QP_SCALE): the Hessian stays 2 I
        scale = np.ones(nu) if scale is None else np.asarray(scale, float)
        if scale.shape != (nu,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ParameterError(f"QP input scales must be {nu} finite numbers > 0, got {scale}")
        self.scale = scale
        self.P = sparse.triu(sparse.diags(np.concatenate([2.0 * np.ones(nu), 2.0 * quad]))).tocsc()
        self.q_s = np.zeros(m) if penalty == "quadratic" else np.sqrt(rho)
        blocks_G, blocks_h = [], []
        if penalty == "linear":
            blocks_G.append(sparse.hstack([sparse.csc_matrix((m, nu)), -sparse.eye(m)]))
            blocks_h.append(np.zeros(m))
        if boxed.size:
            box = sparse.hstack([sparse.eye(nu, format="csr")[boxed], sparse.csc_matrix((boxed.size, m))])
            blocks_G += [box, -box]
            blocks_h += [self.tau_r_max[boxed]] * 2
        self.G_fixed = sparse.vstack(blocks_G).toarray() if blocks_G else None
        self.h_fixed = np.concatenate(blocks_h) if blocks_h else np.zeros(0)
        self.box_sign = np.concatenate([np.ones(boxed.size), -np.ones(boxed.size)])
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        self.settings.max_threads = 1
        # the rows are normalised in solve(); clarabel's own equilibration on top of that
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
        """Solve for rows ``A`` (m, nu), ``b`` (m,) and the nominal input ``u_nom`` (nu,).

        ``extra = (A_x (k, nu), b_x (k,), owner (k,))`` adds rows A_x u - s_owner <= b_x that
        share the slack of row ``owner`` (the margin rows of :mod:`cogsym.control.cbf_qp`);
        their multipliers come last in ``duals``. ``tau_r_max`` (n_tau,) replaces the box's
        limits for this solve (finite where the constructor's are)."""
        m, nu = self.m, self.nu
        # in the shifted variable d = u - u_nom (see module docstring); rows normalised
        A_all, b_all, owners = A, b, np.arange(m)
        if extra is not None and len(extra[1]):
            A_all = np.vstack([A, extra[0]])
            b_all = np.concatenate([b, extra[1]])
            owners = np.concatenate([owners, np.asarray(extra[2], int)])
        k = len(b_all)
        W = np.zeros((k, m))
        W[np.arange(k), owners] = self.w[owners]
        A_scaled = A_all * self.scale
        norms = np.sqrt(np.sum(A_scaled**2, axis=1) + self.w[owners] ** 2)
        G_rows = np.hstack([A_scaled, -W]) / norms[:, None]
        h_rows = (b_all - A_all @ u_nom) / norms
        blocks_G, blocks_h, scale = [G_rows], [h_rows], [norms]
        if self.G_fixed is not None:
            h_box = self.h_fixed.copy()
            if tau_r_max is not None and self.boxed.size:
                h_box[-len(self.box_sign):] = np.tile(np.asarray(tau_r_max, float)[self.boxed], 2)
            if self.box_sign.size:
                nb = len(self.box_sign)
                h_box[-nb:] -= self.box_sign * np.tile(u_nom[self.boxed], 2)
            # a box row +-d_j <= c is +-scale_j d~_j <= c divided by scale_j
            box_scale = np.concatenate([np.ones(len(h_box) - len(self.box_sign)), np.tile(self.scale[self.boxed], 2)])
            blocks_G.insert(1, self.G_fixed)
            blocks_h.insert(1, h_box / box_scale)
            scale.insert(1, box_scale)
        if len(blocks_G) > 1:
            # keep the order rows, fixed blocks, extra rows for the duals
            G = sparse.csc_matrix(np.vstack([G_rows[:m], *blocks_G[1:], G_rows[m:]]))
            h = np.concatenate([h_rows[:m], *blocks_h[1:], h_rows[m:]])
            norms = np.concatenate([norms[:m], *scale[1:], norms[m:]])
        else:
            G, h = sparse.csc_matrix(G_rows), h_rows
        q = np.concatenate([np.zeros(nu), self.q_s])
        cones = [clarabel.NonnegativeConeT(G.shape[0])]
        t0 = time.perf_counter()
        sol = clarabel.DefaultSolver(self.P, q, G, h, cones, self.settings).solve()
        if str(sol.status) not in ACCEPTED:
            # clarabel was seen to cycle (gap stuck near 1e-2, k/t ~ 1, 200 iterations) on a
            # row and its margin row, nearly parallel and sharing a slack, and to stop with
            # InsufficientProgress after 18 iterations on the Panda's rows alone, no margin row
            # yet (its campaign's run 21 at t = 7.671 s, joint-limit gains 40); a shorter step
            # (0.9 of the way to the boundary instead of 0.99) solved them in 17 and 29 iterations
            sol = clarabel.DefaultSolver(self.P, q, G, h, cones, self.settings_short_step).solve()
        elapsed = time.perf_counter() - t0
        z = np.asarray(sol.x, float)
        status = str(sol.status)
        ok = status in ACCEPTED and z.shape == (nu + m,) and bool(np.all(np.isfinite(z)))
        if z.shape != (nu + m,):
            z = np.full(nu + m, np.nan)
        return QpSolution(
            u=u_nom + self.scale * z[:nu], s=self.w * z[nu:], status=status, iterations=int(sol.iterations),
            solve_time_s=elapsed, duals=np.asarray(sol.z, float) / norms, ok=ok,
        )
