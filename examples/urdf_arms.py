"""Three arms from their URDF and end-effector frame alone, under the worst-case human.

For each arm of example-robot-data that no test of the registry names (the uFactory xArm 7,
the Unitree Z1, the Kinova Jaco 2 j2s6s200), with every other choice derived
(cogsym.declare.derive; ``cogsym describe --urdf FILE`` prints them):

* the build's wall time (derivation, generation and compilation; reused builds say so: give a
  fresh ``--build-dir`` to time them from scratch);
* one closed loop (the disturbance scenario, the proposed method, the compiled loop) against
  the worst-case human at ``--tau-h-max``: samples where any hard barrier is below zero (at
  the sample or between samples), steps whose hard rows the QP had to relax or that fell back,
  each hard barrier's minimum;
* with ``--envelope``, the human-torque bound ``cogsym envelope`` guarantees (its search takes
  minutes per arm, and is kept beside the build), what limits it first, the physical limit (no
  controller guarantees more), the sampled-data limit (no controller sampled at dt guarantees more)
  and whether the run lies inside it; with
  ``--at-envelope`` each arm runs at that bound, inside the envelope.

The last line is one JSON object (keys ``<arm>_<key>``).

    python examples/urdf_arms.py [--tau-h-max 0.5] [--envelope [--at-envelope]] [--paper-rows] [--opt 0]
                                 [--arms xarm7 z1 kinova] [--T 10] [--build-dir DIR]

``--paper-rows`` turns the hold rows off (``safety.sampled_data_margin = false``: the paper's rows
alone), for comparison.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

ARMS = {"xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef"),
        "z1": ("z1_description/urdf/z1.urdf", "gripperStator"),
        "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector")}


def run_arm(name: str, args) -> dict:
    from cogsym import (Params, RunSpec, Status, Toolchain, example_robot_urdf, load, model_spec, simulate,
                        urdf_model_name)
    from cogsym import hard_barrier_minima

    rel, ee = ARMS[name]
    table = {"urdf": str(example_robot_urdf(rel)), "end_effector": ee}
    t0 = time.perf_counter()
    base = Params().override(sim={"T_total_s": args.T}, safety={"sampled_data_margin": not args.paper_rows})
    spec = model_spec(urdf_model_name(table), base)
    loaded = load(spec, build_dir=args.build_dir,
                  toolchain=None if args.opt is None else Toolchain().at_optimisation(args.opt))
    build_s = time.perf_counter() - t0
    params = spec.params
    out = {"build_s": round(build_s, 1), "build": loaded.build.source.tag, "reused": loaded.build.reused,
           "n": spec.robot.n, "spheres": sum(b.kind == "obstacle" for b in spec.barriers),
           "dt_s": params.sim.dt_s, "class_k_obs": params.control.class_k_obs[0]}
    env = None
    if args.envelope:
        from cogsym import envelope_for, inside_envelope

        env, _ = envelope_for(loaded, params, progress=lambda m, step=None: print(f"{name}: envelope: {m}", flush=True))
        out["envelope_tau_h_max_Nm"] = env.tau_h_max_guaranteed if env.valid else 0.0
        out["envelope_valid"] = env.valid
        out["physical_limit_Nm"] = env.tau_h_max_physical
        out["sampled_limit_Nm"] = env.tau_h_max_sampled
        out["envelope_limited_by"] = env.limited_by[0] if env.limited_by else ""
    tau = out["envelope_tau_h_max_Nm"] if args.at_envelope else args.tau_h_max
    out["tau_h_max_Nm"] = tau
    if env is not None:
        out["inside_envelope"] = bool(inside_envelope(env, params, tau, "proposed")[0])
    run = RunSpec("disturbance", "proposed", tau, 0, human="worst-case")
    t0 = time.perf_counter()
    tr = simulate(loaded, params, run, loop="auto", envelope=env)
    out["run_s"] = round(time.perf_counter() - t0, 1)
    hard = tr.hard
    H = np.minimum(tr["h"][:, hard], tr["h_substep_min"][:, hard])
    codes = tr["status"].astype(np.int64)
    out["samples"] = len(tr["t"])
    out["hard_violations"] = int(np.sum(np.any(H < 0, axis=1)))
    out["relaxed_or_fallback_steps"] = int(np.sum((codes & (Status.HARD_RELAXED | Status.FALLBACK)) != 0))
    out["margin_unmet_steps"] = int(np.sum((codes & Status.MARGIN_UNMET) != 0))
    minima = hard_barrier_minima(tr)
    out["below_zero"] = {k: float(f"{v:.3g}") for k, v in minima.items() if v < 0}
    out["min_h_v"] = float(f"{minima['v']:.3g}")
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tau-h-max", type=float, default=0.5, help="the human-torque bound [N m] (default 0.5)")
    ap.add_argument("--envelope", action="store_true", help="also search each arm's envelope (minutes per arm)")
    ap.add_argument("--at-envelope", action="store_true",
                    help="with --envelope: run each arm at its envelope's guaranteed bound instead of --tau-h-max")
    ap.add_argument("--paper-rows", action="store_true",
                    help="the paper's rows alone: no hold rows (safety.sampled_data_margin = false)")
    ap.add_argument("--opt", choices=("0", "1", "2"), default=None, help="the compiler's -O level (default: cogsym's)")
    ap.add_argument("--build-dir", default=None, help="where the arms are built (default: cogsym's; a fresh "
                    "directory times each build from scratch)")
    ap.add_argument("--arms", nargs="+", choices=list(ARMS), default=list(ARMS))
    ap.add_argument("--T", type=float, default=10.0, help="scenario horizon [s] (default 10)")
    args = ap.parse_args(argv)
    if args.at_envelope and not args.envelope:
        ap.error("--at-envelope runs at the envelope's bound: give --envelope too")
    results = {}
    for name in args.arms:
        results[name] = run_arm(name, args)
        print(f"{name}: {json.dumps(results[name])}", flush=True)
    summary = {"tau_h_max_Nm": args.tau_h_max, "sampled_data_margin": not args.paper_rows, "opt": args.opt}
    for name, res in results.items():  # flat keys <arm>_<key>, one row per arm on the results page
        for key, value in res.items():
            summary[f"{name}_{key}"] = ", ".join(f"{k} {v:.3g}" for k, v in value.items()) or "none" \
                if isinstance(value, dict) else value
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
