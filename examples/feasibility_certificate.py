"""Were a run's infeasible steps infeasible for every input, or did the step's cutting planes stop short?

A step is *infeasible* (``cogsym.study.worst_case.infeasible_mask``) when its hard rows, with the
margin rows its cutting planes had added, admitted no input, so that it relaxed them; the step stops
its margin's cutting planes after MARGIN_SOLVES solves and its cuts are tightened by an overshoot, so
that alone does not show that no input meets the rows with their margins. For every infeasible step of a campaign row's run this script
bounds the hard rows' best worst violation (``cogsym.certify.feasibility.robust_feasibility``,
Kelley's method on the convex mass margin) twice: within the torque box, and with no torque limit
(every joint within 1e6 N m), and prints how many steps each proves infeasible. For the first
infeasible step of every episode that it proves infeasible it also leaves out one hard row at a time and names the rows
without which the others could be met. Last, for every violation episode (consecutive holds with a
hard barrier below 0), the time since the last step proved infeasible.

    python examples/feasibility_certificate.py --from-row results/panda_safety/runs.parquet:18 \\
        [--trajectory run18.npz] [--stride 1]

``--trajectory`` takes the run as ``cogsym simulate --from-row ... --out run18.npz`` wrote it;
without it the row is simulated again first.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter

import numpy as np


def certify(row: dict, tr, build_dir: str | None = None, stride: int = 1) -> dict:
    """The bounds at every ``stride``-th infeasible step of ``tr``, the run of campaign row ``row``
    (every episode's first step is always bounded)."""
    from cogsym import (
        campaign_model as model_for, CbfQpController, infeasible_mask, robust_feasibility, true_runs,
    )

    loaded = model_for(row["model"], json.loads(row["params"]), build_dir, "c")
    controller = CbfQpController(loaded, method=row["method"], tau_h_max=float(row["tau_h_max"]))
    build = loaded.build.source.tag if loaded.build else "(interpreted)"
    if build != tr.meta.get("build"):
        print(f"the rows are those of build {build}; the run was made with {tr.meta.get('build')}: the model differs "
              "(a factory value or the code changed), so the bounds are this build's at the run's states", flush=True)
    infeasible = infeasible_mask(tr)
    starts = np.zeros(len(infeasible), bool)
    starts[[s for s, _ in true_runs(infeasible)]] = True
    every = np.flatnonzero(infeasible)
    steps = np.union1d(every[::stride], np.flatnonzero(starts))
    boxed, free, conflicts = {}, {}, {}
    for n_done, k in enumerate(steps):
        inp = tr.step_inputs(int(k))
        boxed[int(k)] = robust_feasibility(controller, inp)
        free[int(k)] = robust_feasibility(controller, inp, box=False)
        if starts[k] and boxed[int(k)].verdict == "infeasible":
            hard = [name for name, h in zip(tr.meta["barriers"], tr.meta["hard"]) if h]
            conflicts[int(k)] = [name for name in hard
                                 if robust_feasibility(controller, inp, without=(name,)).verdict == "feasible"]
        if (n_done + 1) % 20 == 0 or n_done + 1 == len(steps):
            print(f"  bounded {n_done + 1} of {len(steps)} infeasible steps", flush=True)
    return {"steps": steps, "infeasible": len(every), "starts": starts, "boxed": boxed, "free": free, "conflicts": conflicts}


def report(result: dict, tr) -> None:
    from cogsym import violation_episodes

    steps, boxed, free = result["steps"], result["boxed"], result["free"]
    t = tr["t"]
    print(f"{result['infeasible']} infeasible steps (a hard row's slack above 0.1), {len(steps)} of them bounded")
    for label, bounds in (("within the torque box", boxed), ("with no torque limit", free)):
        verdicts = [b.verdict for b in bounds.values()]
        print(f"  {label:<22} proved infeasible {verdicts.count('infeasible')}, feasible {verdicts.count('feasible')}, "
              f"undecided {verdicts.count('undecided')}; max iterations {max((b.iterations for b in bounds.values()), default=0)}")
    if len(steps):
        lows = np.array([boxed[int(k)].lower for k in steps])
        worst = [boxed[int(k)].worst for k in steps]
        print(f"  lower bound (box) median {np.median(lows):.4g}, min {lows.min():.4g}; the row of largest violation: "
              + ", ".join(f"{name} {worst.count(name)}" for name in sorted(set(worst))))
    n_episodes = int(np.sum(result["starts"]))
    print(f"  {len(result['conflicts'])} of {n_episodes} episodes of infeasible steps proved infeasible at their first step")
    groups = Counter(tuple(rows) for rows in result["conflicts"].values())
    for rows, count in groups.most_common():
        first = min(k for k, r in result["conflicts"].items() if tuple(r) == rows)
        print(f"    {count} (the first at t = {t[first]:.3f} s): "
              + (f"feasible without any one of {', '.join(rows)}" if rows else "no single row left out makes the rest feasible"))
    proved = np.array(sorted(k for k, b in boxed.items() if b.verdict == "infeasible"), int)
    episodes = violation_episodes(tr)
    print(f"{len(episodes)} violation episodes, {sum(e - s for s, e in episodes)} holds")
    for s, e in episodes:
        before = proved[proved <= s]
        since = f"{(t[s] - t[before[-1]]) * 1e3:.0f} ms after a step proved infeasible" if len(before) else \
            "no step proved infeasible before it"
        print(f"  t = {t[s]:.3f} .. {t[e - 1]:.3f} s ({e - s} holds): {since}")


def main(argv=None) -> int:
    from cogsym import (
        read_campaign_row as read_row, read_trajectory as read, simulate_campaign_row as
        simulate_row,
    )

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from-row", required=True, metavar="DIR/runs.parquet:RUN")
    ap.add_argument("--trajectory", default=None, help="the run's .npz (cogsym simulate --from-row ... --out)")
    ap.add_argument("--build-dir", default=None)
    ap.add_argument("--stride", type=int, default=1, help="bound every STRIDE-th infeasible step (and each episode's first)")
    args = ap.parse_args(argv)
    row = read_row(args.from_row)
    t0 = time.perf_counter()
    if args.trajectory:
        tr = read(args.trajectory)
    else:
        print(f"simulating row {row['run']} again ...", flush=True)
        tr = simulate_row(row, args.build_dir)
    if args.stride < 1:
        ap.error(f"--stride {args.stride}: expected an integer >= 1")
    result = certify(row, tr, args.build_dir, args.stride)
    report(result, tr)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
