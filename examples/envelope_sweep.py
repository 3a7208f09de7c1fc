"""The paper's arm's envelope across model-error boxes and search seeds.

For each ``uncertainty.masses_rel`` and seed this runs ``cogsym envelope``'s search
(:func:`cogsym.certify.envelope.compute_envelope`) and prints one line: the bound, what limits it,
and the hold certificate's result; then per box the spread of its seeds' bounds, (max - min) / min.
The search is a finite search (docs/theory/safety.md): a bound that differs between seeds has not
converged, and the least over the seeds is the one to trust. The last line is one JSON object: ``rows``
(one per box and seed) and ``spread`` (per box, keyed by its masses_rel).

    python examples/envelope_sweep.py [--masses-rel 0 0.1 0.2 0.3] [--seeds 0 1] [--dt 0.01]
        [--obstacle-points links] [--samples 50000] [--rounds 40] [--hold-states 300]
"""

from __future__ import annotations

import argparse
import json
import time

from cogsym import compute_envelope, load, paper_2link, Params


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--masses-rel", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--obstacle-points", default="links", choices=["links", "end_effector"])
    ap.add_argument("--samples", type=int, default=50000)
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--hold-states", type=int, default=300)
    ap.add_argument("--build-dir", default=None, help="where builds live (default: cogsym.default_build_dir())")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'masses_rel':>10} {'seed':>4} {'tau_h_max (N m)':>15} {'hold ratio':>10} {'time':>6}  limited by")
    for r in args.masses_rel:
        for seed in args.seeds:
            p = Params().override(uncertainty={"masses_rel": r}, sim={"dt_s": args.dt},
                                  safety={"obstacle_points": args.obstacle_points},
                                  envelope={"samples": args.samples, "refine_states": 200,
                                            "refine_rounds": args.rounds, "hold_states": args.hold_states,
                                            "seed": seed})
            loaded = load(paper_2link(p), build_dir=args.build_dir)
            t0 = time.perf_counter()
            env = compute_envelope(loaded, p)
            took = time.perf_counter() - t0
            print(f"{r:>10.2f} {seed:>4d} {env.tau_h_max_guaranteed:>15.4f} {env.hold_ratio:>10.3f} {took:>5.0f}s  "
                  f"{'; '.join(env.limited_by)}{'' if env.valid else '  (hold certificate FAILED)'}", flush=True)
            rows.append({"masses_rel": r, "seed": seed, "tau_h_max_guaranteed": env.tau_h_max_guaranteed,
                         "valid": env.valid, "hold_ratio": env.hold_ratio, "limited_by": env.limited_by,
                         "witness_x": env.witness["x"], "witness_alpha": env.witness["alpha"]})
    spread = {}
    for r in args.masses_rel:
        bounds = [row["tau_h_max_guaranteed"] for row in rows if row["masses_rel"] == r]
        lo, hi = min(bounds), max(bounds)
        spread[str(r)] = (hi - lo) / lo if lo > 0 else (0.0 if hi == 0 else float("inf"))
        print(f"masses_rel {r:.2f}: {lo:.4g} to {hi:.4g} N m over {len(bounds)} seeds, spread {spread[str(r)]:.1%}")
    out = {"rows": rows, "spread": spread}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
