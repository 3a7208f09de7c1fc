"""How close clarabel gets to the exact QP optimum, per formulation of the CBF-QP (24).

The exact optimum comes from the generated C step's active-set solver (which
tests/test_closed_loop.py and tests/test_fastloop.py hold against an enumeration
of active sets). On random states of the paper's 2-link model (its rows without the
sampled-data margin, so that a step is one QP) where the step solves
its hard rows exactly (no relaxation), the same rows A, b and nominal input u_nom are
solved by clarabel in these formulations (a hard row without slack):

  cogsym     d = u - u_nom, rows normalised, equilibration off, gaps 1e-12 (cogsym.control.qp)
  defaults   the same with clarabel's default tolerances (1e-8)
  equil      defaults with clarabel's own equilibration switched back on
  raw-u      variable u (linear term -2 u_nom), clarabel's defaults and equilibration
  s-bound    cogsym's formulation plus the bound s >= 0 that the quadratic penalty implies

and the worst distance |u_clarabel - u_exact|_inf / max(1, |u_nom|_inf, |u_exact|_inf) is
printed with the number of solves clarabel did not report Solved. The last line is JSON.

    python examples/qp_accuracy.py [--states 3000]
"""

from __future__ import annotations

import argparse
import json
import tempfile

import clarabel
import numpy as np
from scipy import sparse

from cogsym import CbfQpController, FastStep, load, paper_2link, Params, Status, StepInputs


def _slack_scale(rho, hard):
    """s = w z_s: 1 / sqrt(rho) for a soft row, 0 for a hard one (its slack enters no row)."""
    return np.where(hard, 0.0, 1 / np.sqrt(rho))


def _raw_u(A, b, u_nom, w):
    """(24) in the variable z = [u, sqrt(rho) s], clarabel's defaults: the first formulation tried."""
    m, nu = A.shape
    P = sparse.triu(sparse.diags(2.0 * np.ones(nu + m))).tocsc()
    q = np.concatenate([-2 * u_nom, np.zeros(m)])
    G = sparse.csc_matrix(np.hstack([A, -np.diag(w)]))
    s = clarabel.DefaultSettings()
    s.verbose = False
    sol = clarabel.DefaultSolver(P, q, G, b, [clarabel.NonnegativeConeT(m)], s).solve()
    return np.array(sol.x[:nu]), str(sol.status)


def _with_slack_bound(A, b, u_nom, w):
    """cogsym's formulation with the (implied) bound s >= 0 kept: returns u and s."""
    m, nu = A.shape
    norms = np.sqrt(np.sum(A**2, axis=1) + w**2)
    G = np.vstack([np.hstack([A, -np.diag(w)]) / norms[:, None], np.hstack([np.zeros((m, nu)), -np.eye(m)])])
    h = np.concatenate([(b - A @ u_nom) / norms, np.zeros(m)])
    s = clarabel.DefaultSettings()
    s.verbose, s.equilibrate_enable = False, False
    s.tol_gap_abs = s.tol_gap_rel = 1e-12
    s.tol_feas, s.tol_ktratio = 1e-10, 1e-8
    P = sparse.triu(sparse.diags(2.0 * np.ones(nu + m))).tocsc()
    sol = clarabel.DefaultSolver(P, np.zeros(nu + m), sparse.csc_matrix(G), h, [clarabel.NonnegativeConeT(2 * m)], s).solve()
    z = np.array(sol.x)
    return u_nom + z[:nu], w * z[nu:], str(sol.status)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=3000)
    args = ap.parse_args(argv)
    # the paper's rows alone: with the sampled-data margin a step may end with several margin rows of one
    # row active, and its logged A, b (one constraint per row) would not be the QP it solved
    p = Params().override(safety={"sampled_data_margin": False})
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load(paper_2link(p), build_dir=tmp)
        barriers = [d.barrier for d in loaded.model.derived]
        w = _slack_scale(np.array([b.slack_weight for b in barriers]), np.array([b.hard for b in barriers]))
        relaxed = 0
        fast = FastStep(loaded, tau_h_max=1.0, dt=p.sim.dt_s)
        tight = CbfQpController(loaded, p, tau_h_max=1.0)
        loose = CbfQpController(loaded, p, tau_h_max=1.0)
        equil = CbfQpController(loaded, p, tau_h_max=1.0)
        for ctrl in (loose, equil):
            for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
                setattr(ctrl.qp.settings, name, 1e-8)
        equil.qp.settings.equilibrate_enable = True
        rng = np.random.default_rng(11)
        worst = {"cogsym": 0.0, "defaults": 0.0, "equil": 0.0, "raw-u": 0.0, "s-bound": 0.0}
        failed = {k: 0 for k in worst}
        inactive_slack = {"cogsym": 0.0, "s-bound": 0.0}
        for _ in range(args.states):
            n = 2
            q = rng.uniform(-np.pi, np.pi, n)
            x = np.concatenate([q, rng.uniform(-4, 4, n), rng.uniform(0, 1, 2)])
            case = (x, rng.uniform(0.15, 0.85), rng.uniform(0, 1), rng.uniform(0, 1), bool(rng.integers(0, 2)),
                    q + rng.normal(0, 0.3, n), rng.normal(0, 1, n), rng.normal(0, 3, n))
            exact = fast.step(StepInputs(*case))
            if exact.status & (Status.HARD_RELAXED | Status.MARGIN_UNMET | Status.MARGIN_BLENDED):  # not one QP's optimum
                relaxed += 1
                continue
            scale = max(1.0, float(np.max(np.abs(exact.u_nom))), float(np.max(np.abs(exact.u))))
            for label, ctrl in (("cogsym", tight), ("defaults", loose), ("equil", equil)):
                r = ctrl.step(StepInputs(*case))
                if r.fallback:
                    failed[label] += 1
                else:
                    worst[label] = max(worst[label], float(np.max(np.abs(r.u - exact.u))) / scale)
            u, status = _raw_u(exact.rows_A, exact.rows_b, exact.u_nom, w)
            if status != "Solved":
                failed["raw-u"] += 1
            else:
                worst["raw-u"] = max(worst["raw-u"], float(np.max(np.abs(u - exact.u))) / scale)
            inactive = exact.residual < -1e-6  # rows the exact optimum satisfies without slack
            r = tight.step(StepInputs(*case))
            if inactive.any():
                inactive_slack["cogsym"] = max(inactive_slack["cogsym"], float(np.max(r.slack[inactive])))
            u, sl, status = _with_slack_bound(exact.rows_A, exact.rows_b, exact.u_nom, w)
            if status != "Solved":
                failed["s-bound"] += 1
            else:
                worst["s-bound"] = max(worst["s-bound"], float(np.max(np.abs(u - exact.u))) / scale)
                if inactive.any():
                    inactive_slack["s-bound"] = max(inactive_slack["s-bound"], float(np.max(sl[inactive])))
    print(f"clarabel vs the exact optimum on {args.states - relaxed} of {args.states} random states (the rest relaxed, "
          "blended or short of their margins), worst |du| / max(1, |u_nom|, |u|)")
    for k in worst:
        print(f"  {k:<9} worst {worst[k]:.2e}   not Solved: {failed[k]}")
    for k, v in inactive_slack.items():
        print(f"  largest slack on a row the optimum leaves inactive, {k}: {v:.2e}")
    res = {"states": args.states, "compared": args.states - relaxed, "worst": worst, "not_solved": failed, "inactive_row_slack": inactive_slack}
    print(json.dumps(res, sort_keys=True))
    return res


if __name__ == "__main__":
    main()
