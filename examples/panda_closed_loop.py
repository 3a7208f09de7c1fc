"""The Panda in the paper's two scenarios: the proposed CBF-QP on cogsym's own plant and on
MuJoCo's, and the nominal controller alone; prints each run's closest approach (hard barriers
over every sub-step) and writes the figures.

    python examples/panda_closed_loop.py [--out results/panda] [--model panda]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cogsym import arm_figure, load, model_spec, RunSpec, simulate


def hard_minimum(tr) -> dict[str, float]:
    """Every hard barrier's minimum over the samples and sub-steps of a run."""
    hard = tr.hard
    names = np.array(tr.meta["barriers"])[hard]
    return dict(zip(names, np.min(tr["h_substep_min"][:, hard], axis=0)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="panda")
    ap.add_argument("--out", type=Path, default=Path("results/panda"))
    ap.add_argument("--T", type=float, default=None, help="seconds simulated (default sim.T_total_s)")
    args = ap.parse_args(argv)
    spec = model_spec(args.model)
    params = spec.params if args.T is None else spec.params.override(sim={"T_total_s": args.T})
    loaded = load(spec)
    args.out.mkdir(parents=True, exist_ok=True)
    for scenario in ("disturbance", "fault"):
        runs = {
            "proposed": simulate(loaded, params, RunSpec(scenario, "proposed")),
            "proposed, MuJoCo": simulate(loaded, params, RunSpec(scenario, "proposed", plant="mujoco")),
            "no-cbf": simulate(loaded, params, RunSpec(scenario, "no-cbf")),
        }
        for label, tr in runs.items():
            mins = hard_minimum(tr)
            worst = min(mins, key=mins.get)
            obs = min(v for k, v in mins.items() if k.startswith("obs"))
            print(f"{scenario:>11} {label:<17} min h_obs {obs:+.5f}  worst hard barrier {worst} {mins[worst]:+.5f}  "
                  f"fallbacks {int(tr['fallback'].sum())}  loop {tr.meta['loop']}")
        path = arm_figure(runs, args.out / f"{args.model}_{scenario}.png", f"{args.model}, {scenario} scenario")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
