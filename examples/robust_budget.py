"""Is each hard row's class-K budget larger than its robust margins where the study starts?

At the first sample of the study (the reference's first state, the authority's first alpha),
for the input u_0 that gives the model zero joint acceleration, (1 - alpha) tau_r = bias(q, qd)
and u_A = 0, every hard row prints

    row at u_0    b - a u_0 + delta: the row without its human term, Lf psi + Lg psi u_0 + class_k(psi)
                  (at rest, k1 k2 h for a relative-degree-2 barrier with linear gains)
    human         delta = ||Ld psi|| tau_h_max (the paper's robust term)
    masses        nu_unc(u_0), the mass-uncertainty margin (uncertainty.masses_rel, cogsym.symbolic.margins)
    left          row at u_0 - human - masses: negative means the row asks for more than holding still

A negative "left" is not infeasibility by itself (a torque can raise the row), but several at
once ask the torques for conflicting corrections, and the QP then pays slack: with the paper's
gains of 5 on the Panda with +-30% masses the obstacle and joint-limit rows start negative, and
the Panda campaign's runs were infeasible from the first sample (docs/guides/urdf-arms.md).

    python examples/robust_budget.py [--model panda] [--config FILE.toml] [--tau-h-max 1.0]
                                     [--masses-rel 0.3] [--class-k 5]

``--config`` takes any parameters as ``cogsym simulate`` does (values a registered model's factory
sets are refused); ``--masses-rel`` and ``--tau-h-max`` override uncertainty.masses_rel and
safety.tau_h_max_Nm.
"""

from __future__ import annotations

import argparse

import numpy as np


def budget(model_name: str, tables: dict, class_k: float | None = None) -> list[dict]:
    from cogsym import ARMS, initial_state, load, model_spec, redeclared_arm, reference_for, Scenario

    spec = model_spec(model_name, overrides=tables)
    if class_k is not None:  # the registered arm's robot and spheres declared again with other gains
        if model_name not in ARMS:
            raise SystemExit(f"--class-k redeclares a registered URDF arm ({', '.join(ARMS)}), not {model_name!r}")
        gains = spec.params.override(control={"class_k_obs": [class_k] * 2, "class_k_joint": [class_k] * 2,
                                              "class_k_v": class_k})
        spec = redeclared_arm(spec, gains)
    params = spec.params
    loaded = load(spec, backend="casadi")
    model = loaded.model
    t = np.zeros(1)
    ref = reference_for(loaded.with_settings(params), t)
    c_task, f_int, _ = Scenario.named("disturbance", params).signals(t)
    x, alpha = initial_state(params, ref, c_task[0])
    bias = np.array(model.function("kinematics")(x=x)["bias"]).ravel()
    u0 = np.concatenate([bias / (1.0 - alpha), [0.0]])
    tau_h_max = params.safety.tau_h_max_Nm
    rows = model.function("rows")(x=x, alpha=alpha, c_task=c_task[0], f_int=f_int[0], tau_h_max=tau_h_max)
    A, b = np.array(rows["A"]), np.array(rows["b"]).ravel()
    delta, h = np.array(rows["delta"]).ravel(), np.array(rows["h"]).ravel()
    margins = model.function("hold_margin")(x=x, u=u0, alpha=alpha, c_task=c_task[0], f_int=f_int[0],
                                           tau_h_max=tau_h_max, dt=params.sim.dt_s)
    nu_unc = np.array(margins["nu_unc"]).ravel()
    out = []
    for i, d in enumerate(model.derived):
        if not d.barrier.hard:
            continue
        row = b[i] + delta[i] - A[i] @ u0
        out.append({"row": d.name, "h": h[i], "row_at_u0": row, "human": delta[i], "masses": nu_unc[i],
                    "left": row - delta[i] - nu_unc[i], "alpha": alpha})
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    from cogsym import read_toml

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="panda")
    ap.add_argument("--config", default=None, help="TOML file overriding any parameter")
    ap.add_argument("--tau-h-max", type=float, default=1.0, help="safety.tau_h_max_Nm (default 1 N m)")
    ap.add_argument("--masses-rel", type=float, default=0.3, help="uncertainty.masses_rel (default 0.3)")
    ap.add_argument("--class-k", type=float, default=None,
                    help="a registered URDF arm declared again (arm_spec) with this gain for its obstacle, "
                         "joint-limit and speed rows (the registered ones are the factory's)")
    args = ap.parse_args(argv)
    tables = read_toml(args.config) if args.config else {}
    tables = tables | {"safety": dict(tables.get("safety", {})) | {"tau_h_max_Nm": args.tau_h_max},
                       "uncertainty": dict(tables.get("uncertainty", {})) | {"masses_rel": args.masses_rel}}
    res = budget(args.model, tables, args.class_k)
    gains = f"class-K gains {args.class_k:g}" if args.class_k is not None else "the model's class-K gains"
    print(f"{args.model} ({gains}): tau_h_max {args.tau_h_max:g} N m, masses +-{args.masses_rel:g}, "
          f"alpha {res[0]['alpha']:.3f} at the first sample")
    print(f"{'row':>10} {'h':>9} {'row at u0':>10} {'human':>9} {'masses':>9} {'left':>10}")
    for r in res:
        print(f"{r['row']:>10} {r['h']:9.4f} {r['row_at_u0']:10.3f} {r['human']:9.3f} {r['masses']:9.3f} "
              f"{r['left']:10.3f}")
    print(f"rows with left < 0: {sum(r['left'] < 0 for r in res)} of {len(res)}")
    return res


if __name__ == "__main__":
    main()
