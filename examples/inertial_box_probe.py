"""How far a uniform-rod arm lies from the paper's point-mass model, in the margin's own metric.

The mass margin of :mod:`cogsym.symbolic.margins` bounds the true arm's extra acceleration through
rho = ||M^-1/2 (M_true - M) M^-1/2||, which is r for a box of link-mass factors [1 - r, 1 + r];
its argument that a larger torque gains more than its margin costs needs
r + r^2 sqrt(N) + r^3 / (1 - r) < 1 (N links). This script samples joint angles and prints rho
for the rod arm (same masses and lengths, centres of mass at mid-length, inertia m l^2 / 12) at
each mass corner, and the largest r that argument allows, so that a reader can see whether an
inertial box that contains the rod arm is one the margin can cover.

    python examples/inertial_box_probe.py [--samples 2000] [--masses-rel 0.3]
"""

from __future__ import annotations

import argparse
import json
import math

import casadi as cs
import numpy as np

from cogsym import Params, PlanarArm, mass_corners


def _largest_r(n_links: int) -> float:
    """The largest r with r + r^2 sqrt(N) + r^3 / (1 - r) < 1, by bisection."""
    lo, hi = 0.0, 1.0 - 1e-12
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid + mid * mid * math.sqrt(n_links) + mid ** 3 / (1.0 - mid) < 1.0 else (lo, mid)
    return lo


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--masses-rel", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    arm = Params().arm
    q = cs.SX.sym("q", len(arm.masses_kg))
    model = cs.Function("M", [q], [PlanarArm("model", arm.masses_kg, arm.lengths_m).mass_matrix(q)])
    rng = np.random.default_rng(args.seed)
    angles = rng.uniform(-math.pi, math.pi, (args.samples, len(arm.masses_kg)))
    rows = []
    for corner in [(1.0,) * len(arm.masses_kg)] + mass_corners(len(arm.masses_kg), args.masses_rel):
        masses = tuple(m * s for m, s in zip(arm.masses_kg, corner))
        rod = cs.Function("Mr", [q], [PlanarArm("rod", masses, arm.lengths_m, mass_model="rod").mass_matrix(q)])
        rho = []
        for qq in angles:
            M, Mt = np.array(model(qq)), np.array(rod(qq))
            w, V = np.linalg.eigh(M)
            half = V @ np.diag(w ** -0.5) @ V.T
            rho.append(float(np.abs(np.linalg.eigvalsh(half @ (Mt - M) @ half)).max()))
        rows.append({"mass_factors": list(corner), "rho_median": float(np.median(rho)), "rho_min": min(rho),
                     "rho_max": max(rho)})
        print(f"rod arm at mass factors {list(corner)}: rho median {np.median(rho):.3f}, "
              f"min {min(rho):.3f}, max {max(rho):.3f} over {args.samples} postures")
    limit = _largest_r(len(arm.masses_kg))
    print(f"the margin's argument holds for rho < {limit:.3f} ({len(arm.masses_kg)} links)")
    out = {"samples": args.samples, "masses_rel": args.masses_rel, "rho_limit": limit, "corners": rows,
           "rho_min_over_box": min(r["rho_min"] for r in rows)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
