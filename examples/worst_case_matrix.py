"""The worst-case safety matrix, with the sampled-data and mass margins on and off, in one run.

Both scenarios x proposed and fixed-weight x every human family x tau_h_max in {0.2, 1, 5}
N m x plants with every link mass at the corners of the +-30% box, in the compiled loop.
The controller declares ``uncertainty.masses_rel = 0.3`` with a torque bound of
``--tau-r-max`` N m; "margins off" is the same controller with the paper's rows alone
(``safety.sampled_data_margin = false``, ``uncertainty.masses_rel = 0``). Also printed:
the exact-model plant with the paper's defaults (margins on / off), and J_e and the mean
margins of the proposed method's disturbance run (the price). The last line is one JSON
object.

    python examples/worst_case_matrix.py [--tau-r-max 150] [--masses-rel 0.3] [--no-sampled-data-margin]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np

from cogsym import (
    load, mass_corners, paper_2link, Params, run_metrics, RunSpec, safety_matrix, simulate,
    summarise_safety as summarise,
)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tau-r-max", type=float, default=150.0, help="the controller's torque bound [N m]")
    ap.add_argument("--masses-rel", type=float, default=0.3, help="the declared (and simulated) mass error")
    ap.add_argument("--no-sampled-data-margin", action="store_true",
                    help="the robust controller with the mass margin only (the sampled-data margin off)")
    args = ap.parse_args(argv)
    r = args.masses_rel
    robust = Params().override(uncertainty={"masses_rel": r}, control={"tau_r_max_Nm": args.tau_r_max},
                               safety={"sampled_data_margin": not args.no_sampled_data_margin})
    off = robust.override(uncertainty={"masses_rel": 0.0}, safety={"sampled_data_margin": False})
    defaults, paper = Params(), Params().override(safety={"sampled_data_margin": False})
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("masses +-30%, margins on", robust, mass_corners(2, r)),
                 ("masses +-30%, margins off", off, mass_corners(2, r)),
                 ("exact model, defaults (sampled-data margin on)", defaults, [None]),
                 ("exact model, paper's margin alone", paper, [None])]
        print("| controller and plants | runs | violating samples | violating holds | runs violating | runs infeasible "
              "| runs violating while feasible | fallbacks | margin unmet | min h_obs (sub-steps) | min h_v (sub-steps) "
              "| max ||tau_h|| / bound | wall |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for label, params, scales in cases:
            loaded = load(paper_2link(params), build_dir=tmp)
            t0 = time.perf_counter()
            rows = safety_matrix(loaded, params, scales=scales)
            s = summarise(rows)
            wall = time.perf_counter() - t0
            out[label] = s
            for row in rows:
                if row.hard_violations or row.hard_violations_substep or row.infeasible:
                    out.setdefault(f"{label}: runs violating or infeasible", []).append(
                        f"{row.run.label()}: {row.hard_violations} samples, {row.hard_violations_substep} holds, "
                        f"{row.infeasible} infeasible steps, min h_v {row.min_h_v_substep:.3g}")
            print(f"| {label} | {s['runs']} | {s['violating_samples']} | {s['violating_holds']} | {s['runs_violating']} "
                  f"| {s['runs_infeasible']} | {s['runs_violating_while_feasible']} | {s['fallbacks']} | {s['margin_unmet']} | {s['min_h_obs_substep']:.4g} | {s['min_h_v_substep']:.4g} "
                  f"| {s['max_tau_h_over_bound']:.12g} | {wall:.1f} s |")
        print("\nThe price: J_e and the mean margins (proposed, disturbance scenario, seed 0, exact plant)")
        print("| controller | human | J_e [rad] | mean nu_sd obs | mean nu_sd v | mean nu_unc obs | mean nu_unc v | "
              "mean delta_obs |")
        print("|---|---|---|---|---|---|---|---|")
        for label, params in (("paper's margin alone", paper), ("+ sampled-data margin (default)", defaults),
                              (f"+ masses_rel = {r:g}, tau_r_max = {args.tau_r_max:g}", robust)):
            loaded = load(paper_2link(params), build_dir=tmp)
            for human in ("sine", "worst-case"):
                m = run_metrics(simulate(loaded, params, RunSpec("disturbance", "proposed", 1.0, 0, human=human)))
                key = f"price {label} {human}"
                out[key] = {k: m[k] for k in ("J_e", "mean_margin_sd_obs0", "mean_margin_sd_v", "mean_margin_unc_obs0",
                                              "mean_margin_unc_v", "mean_delta_obs", "min_h_obs_substep")}
                print(f"| {label} | {human} | {m['J_e']:.4f} | {m['mean_margin_sd_obs0']:.4f} | "
                      f"{m['mean_margin_sd_v']:.4f} | {m['mean_margin_unc_obs0']:.4f} | {m['mean_margin_unc_v']:.4f} | "
                      f"{m['mean_delta_obs']:.4f} |")
    for key, lines in out.items():
        if key.endswith("runs violating or infeasible"):
            print(f"\n{key}:\n  " + "\n  ".join(lines))
    print(json.dumps(out, default=float))
    return out


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
