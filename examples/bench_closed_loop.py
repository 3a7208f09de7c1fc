"""Wall time of one 30 s closed-loop run (3000 steps) per method: median of 5.

The loop is cogsym's Python reference loop (``--loop python``; the compiled loop
is measured by bench_fast_loop.py) (compiled rows, nominal law and
dynamics through cffi; the QP with clarabel from Python). Per-step QP solve
times come from the runs' own logs. The last line is one JSON object.

    python examples/bench_closed_loop.py [--runs 5] [--T 30]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from cogsym import hard_barrier_minima, load, METHODS, paper_2link, Params, RunSpec, simulate


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--T", type=float, default=30.0, help="simulated horizon [s]")
    args = ap.parse_args(argv)
    params = Params().override(sim={"T_total_s": args.T})
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        loaded = load(paper_2link(params), build_dir=tmp)
        for method in METHODS:
            walls, solves = [], []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                tr = simulate(loaded, params, RunSpec("disturbance", method, 1.0, 0), loop="python")
                walls.append(time.perf_counter() - t0)
                solves.append(tr["solve_time_s"])
            st = np.concatenate(solves) * 1e6
            res[method] = {
                "wall_median_s": float(np.median(walls)),
                "wall_min_s": float(np.min(walls)),
                "steps": int(len(tr["t"])),
                "qp_median_us": float(np.median(st)),
                "qp_p99_us": float(np.percentile(st, 99)),
                # the timed run's least hard barrier, at the samples and between them
                "min_hard_h": min(hard_barrier_minima(tr).values()),
            }
    print(f"one {args.T:g} s run of the disturbance scenario, median of {args.runs} (Python loop, clarabel QP)")
    for m, r in res.items():
        print(f"  {m:<13} {r['wall_median_s']:7.3f} s   QP per step median {r['qp_median_us']:7.1f} us, "
              f"p99 {r['qp_p99_us']:7.1f} us; least hard h {r['min_hard_h']:.3g}")
    print(json.dumps(res, sort_keys=True))
    return res


if __name__ == "__main__":
    main()
