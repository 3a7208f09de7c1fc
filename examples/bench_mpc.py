"""MPC solve time per step: the compiled oracle against CasADi's own derivatives.

Runs the MPC closed loop once (disturbance scenario, seed 0) to get its states,
then replays those states through several solvers of the same NLP, one after
the other in the same process, each warm-started from its own previous
solution as in the loop:

    compiled -O1, -O2, ...    cogsym's oracle (stage-wise SX Jacobian and Hessian,
                             generated C), built afresh at each optimisation level
                             (the build time is printed)
    reference                ``Mpc.reference``: CasADi's automatic derivatives,
                             interpreted (skip with --no-reference; ~50 s)

and prints, per solver, the median / p99 / max wall time per solve, the time
fatrop reports for its own part, the iterations, and how many solves failed.
The last line is one JSON object.

    python examples/bench_mpc.py [--horizon 20] [--T 30] [--opt O1 O2] [--no-reference]
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np

from cogsym import (
    circle_reference, horizon_reference, load, Mpc, paper_2link, Params, RunSpec, simulate,
    Toolchain,
)


def replay(mpc: Mpc, tr, ref) -> dict:
    """Solve the MPC at each logged state, in order."""
    wall, iters, inner, failed = [], [], [], 0
    for k in range(len(tr["t"])):
        inp = tr.step_inputs(k)
        x, alpha, c_task, f_int = inp.x, inp.alpha, inp.c_task, inp.f_int
        sol = mpc.solve(x, alpha, c_task, f_int, horizon_reference(ref, k, mpc.N))
        ok, it, w = sol.ok, sol.iterations, sol.wall_s
        wall.append(w)
        iters.append(it)
        failed += not ok
        stats = mpc.last_stats.get(mpc.solver_name)
        inner.append(stats.get("time_total", np.nan) if isinstance(stats, dict) else np.nan)
    w, inner = np.array(wall) * 1e3, np.array(inner, float) * 1e3
    return {"median_ms": float(np.median(w)), "p99_ms": float(np.percentile(w, 99)), "max_ms": float(w.max()),
            "solver_own_median_ms": float(np.nanmedian(inner)) if np.any(np.isfinite(inner)) else float("nan"),
            "iterations_median": float(np.median(iters)), "iterations_mean": float(np.mean(iters)), "failed": failed}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--T", type=float, default=30.0, help="simulated horizon [s] (3000 steps by default)")
    ap.add_argument("--opt", nargs="+", default=["O1", "O2"], help="gcc optimisation levels of the oracle (O1 O2 ...)")
    ap.add_argument("--no-reference", action="store_true", help="skip the interpreted CasADi derivatives")
    ap.add_argument("--build-dir", default=None, help="for the closed-loop run (the oracles build afresh)")
    args = ap.parse_args(argv)
    params = Params().override(mpc={"horizon": args.horizon}, sim={"T_total_s": args.T})
    loaded = load(paper_2link(params), build_dir=args.build_dir)
    tr = simulate(loaded, params, RunSpec("disturbance", "mpc", params.safety.tau_h_max_Nm, 0))
    ref = circle_reference(params, np.arange(len(tr["t"]) + args.horizon + 1) * params.sim.dt_s)
    res = {"horizon": args.horizon, "steps": len(tr["t"])}
    with tempfile.TemporaryDirectory() as tmp:
        solvers = []
        for level in (o.lstrip("-O") for o in args.opt):
            mpc = Mpc(loaded.model, params, build_dir=f"{tmp}/O{level}", toolchain=Toolchain().at_optimisation(level))
            solvers.append((f"compiled -O{level}", mpc, mpc.library.seconds))
        if not args.no_reference:
            solvers.append(("reference", Mpc(loaded.model, params, compiled=False), 0.0))
        for name, mpc, build_s in solvers:
            r = res[name] = replay(mpc, tr, ref) | {"build_s": build_s}
            print(f"{name:>12}: median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms "
                  f"(fatrop's own {r['solver_own_median_ms']:.3f} ms), iterations median "
                  f"{r['iterations_median']:.0f} / mean {r['iterations_mean']:.2f}, failed {r['failed']}, "
                  f"build {build_s:.1f} s")
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
