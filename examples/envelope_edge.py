"""A state that closes the paper's arm's envelope at +-30% masses, stepped with each margin on and off.

``cogsym envelope --config examples/configs/envelope_edge_masses30.toml`` reports 0 N m; the state
below (alpha = 0.15) is one where the step meets its rows at no bound. This script steps the
compiled controller there at tau_h_max = 0 for each
``uncertainty.masses_rel``, obstacle-point mode and sampled-data margin setting, and prints the
step's status and input: a status other than OK (MARGIN_UNMET, HARD_RELAXED, ...) means the step
found no input meeting every hard row with its margins (docs/theory/safety.md).

    python examples/envelope_edge.py [--masses-rel 0.2 0.25 0.3] [--obstacle-points end_effector links]
        [--sampled-data-margin on off]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from cogsym import FastStep, load, paper_2link, Params, Status, StepInputs

#: a state of the operating set where, at +-30% masses, the step meets its hard rows at no human-torque bound
X = [0.7455693709190947, -0.6672550131896342, -1.7637202492682595, 1.4617616849395245, 0.8316500573639056,
     0.05940061745434122]
ALPHA = 0.15


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses-rel", type=float, nargs="+", default=[0.2, 0.25, 0.3])
    ap.add_argument("--obstacle-points", nargs="+", default=["end_effector", "links"], choices=["end_effector", "links"])
    ap.add_argument("--sampled-data-margin", nargs="+", default=["on", "off"], choices=["on", "off"])
    ap.add_argument("--build-dir", default=None, help="where builds live (default: cogsym.default_build_dir())")
    args = ap.parse_args(argv)
    x = np.array(X)
    inp = StepInputs(x, ALPHA, 0.0, 0.0, False, x[:2].copy(), np.zeros(2), np.zeros(2))
    rows = []
    print(f"{'obstacle points':>15} {'sd margin':>9} {'masses_rel':>10}  status, input u (tau_r, u_A)")
    for points in args.obstacle_points:
        for sd in args.sampled_data_margin:
            for r in args.masses_rel:
                p = Params().override(uncertainty={"masses_rel": r},
                                      safety={"obstacle_points": points, "sampled_data_margin": sd == "on"})
                res = FastStep(load(paper_2link(p), build_dir=args.build_dir), tau_h_max=0.0, dt=p.sim.dt_s).step(inp)
                status = Status(int(res.status))
                name = "|".join(f.name for f in Status if f and f & status) or "OK"
                print(f"{points:>15} {sd:>9} {r:>10.2f}  {name}, u = {np.array2string(res.u, precision=2)}", flush=True)
                rows.append({"obstacle_points": points, "sampled_data_margin": sd == "on", "masses_rel": r,
                             "status": int(status), "u": res.u.tolist()})
    print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
