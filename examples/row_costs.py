"""What each row of a model costs in the control step: CasADi instructions, derived symbolically.

For a registered model (``--model``) or an arm of example-robot-data (``--urdf`` with one of the
arms of ``examples/urdf_arms.py``), with its registered or derived settings:

* the instructions of the step's ``control`` Function (the nominal input, the rows and the hold
  rows' state share with their common subexpressions merged), of ``rows`` and of ``hold_state``;
* the pieces every hold row shares (``cogsym.symbolic.hold_rows.HoldDynamics``: the Cholesky factor,
  M^-1, the acceleration and jerk coefficients, Mdot, dn/dqd) alone;
* each hard row's hold margin alone (its ``psi`` and everything it needs, the shared pieces
  included), and what it adds to those pieces.

No compiling and no timing: the counts are the same on every machine. The last line is one JSON
object (keys ``<model>_<key>``).

    python examples/row_costs.py [--model panda | --urdf xarm7]
"""

from __future__ import annotations

import argparse
import json
import time

import casadi as cs


def row_costs(model) -> dict:
    from cogsym.symbolic.hold_rows import HoldDynamics, position_hold_margin, speed_form, speed_hold_margin

    system, p = model.system, model.spec.params
    dyn = HoldDynamics.of(system, p.safety.hold_taylor_order)
    tau_h_max = next(v for d in model.derived for v in cs.symvar(d.b) if v.name() == "tau_h_max")
    dt = cs.SX.sym("dt")
    ins = [system.x, system.u, system.alpha, tau_h_max, dt, system.c_task, system.f_int]

    def count(*exprs) -> int:
        return cs.Function("f", ins, list(exprs), {"cse": True, "allow_free": True}).n_instructions()

    shared = count(cs.vec(dyn.R), cs.vec(dyn.Minv), dyn.a, dyn.jerk, cs.vec(dyn.Mdot), cs.vec(dyn.dn_dqd))
    out = {f"{f}_instructions": model.function(f).n_instructions() for f in ("control", "rows", "hold_state")}
    out["hold_shared_instructions"] = shared
    rows = {}
    for d in model.derived:
        if not d.barrier.hard:
            continue
        form = speed_form(d, system)
        margin = (speed_hold_margin(d, form, system, dyn, tau_h_max, dt, system.u) if form is not None
                  else position_hold_margin(d, system, dyn, tau_h_max, dt))
        alone = count(margin)
        rows[d.name] = {"kind": "speed" if form is not None else "position", "psi": count(d.psi[-1]),
                        "hold_margin": alone, "beyond_shared": max(0, alone - shared)}
    return out, rows


def main(argv: list[str] | None = None) -> dict:
    from cogsym import Params, build_model, example_robot_urdf, model_spec, urdf_model_name

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--model", default=None, help="a registered model (default: panda)")
    which.add_argument("--urdf", default=None, help="an arm of examples/urdf_arms.py (xarm7, z1, kinova)")
    args = ap.parse_args(argv)
    if args.urdf is not None:
        from urdf_arms import ARMS  # examples/ is the script's directory

        rel, ee = ARMS[args.urdf]
        spec = model_spec(urdf_model_name({"urdf": str(example_robot_urdf(rel)), "end_effector": ee}), Params())
        name = args.urdf
    else:
        name = args.model or "panda"
        spec = model_spec(name)
    t0 = time.perf_counter()
    model = build_model(spec)
    derive_s = time.perf_counter() - t0
    costs, rows = row_costs(model)
    print(f"{name}: derive {derive_s:.2f} s; control {costs['control_instructions']}, rows "
          f"{costs['rows_instructions']}, hold_state {costs['hold_state_instructions']} instructions; the hold "
          f"rows' shared pieces {costs['hold_shared_instructions']}")
    for row, c in rows.items():
        print(f"  {row:16s} {c['kind']:8s} psi {c['psi']:6d}  hold margin {c['hold_margin']:6d} "
              f"(+{c['beyond_shared']} beyond the shared pieces)")
    flat = {f"{name}_derive_s": derive_s} | {f"{name}_{k}": v for k, v in costs.items()}
    flat |= {f"{name}_{row}_{k}": v for row, c in rows.items() for k, v in c.items()}
    print(json.dumps(flat))
    return flat


if __name__ == "__main__":
    main()
