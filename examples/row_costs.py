"""What each row of a model costs in the control step: CasADi instructions, derived symbolically.

For a registered model (``--model``) or an arm of example-robot-data (``--urdf`` with one of the
arms of ``examples/urdf_arms.py``), with its registered or derived settings:

* the instructions of every Function of the model, among them the step's ``control`` (the nominal
  input, the rows and the hold rows' state share with their common subexpressions merged), ``rows``
  and ``hold_margin`` (every row's hold margin at an input);
* per hard row, the instructions of its last chain element psi (``psi_last``), of its hold margin
  alone (everything it needs, the pieces it shares with the other rows included), and what it adds
  to the others' (``hold_margin`` with and without it).

No compiling and no timing: the counts are the same on every machine. The last line is one JSON
object (keys ``<model>_<key>``).

    python examples/row_costs.py [--model panda | --urdf xarm7] [--masses-rel 0.2]

``--masses-rel`` declares the model-error box (``uncertainty.masses_rel``) that the mass margins cover.
"""

from __future__ import annotations

import argparse
import json
import time

import casadi as cs


def row_costs(model) -> tuple[dict, dict]:
    """({function: instructions}, {row: {psi, hold_margin, added}}) of a built model."""
    margin = model.function("hold_margin")
    ins = [cs.SX.sym(margin.name_in(i), margin.sparsity_in(i)) for i in range(margin.n_in())]
    nu_sd, nu_unc = margin.call(ins)
    psi = model.function("psi_last")
    psi_ins = [cs.SX.sym(psi.name_in(i), psi.sparsity_in(i)) for i in range(psi.n_in())]
    psi_all = psi.call(psi_ins)[0]

    def count(exprs, inputs=ins) -> int:
        return cs.Function("f", inputs, [cs.vertcat(*exprs)], {"cse": True}).n_instructions() if exprs else 0

    hard = [i for i, d in enumerate(model.derived) if d.barrier.hard]
    every = [e for i in hard for e in (nu_sd[i], nu_unc[i])]
    together = count(every)
    functions = {f"{f}_instructions": fn.n_instructions() for f, fn in model.functions.items()}
    rows = {}
    for i in hard:
        others = [e for j in hard if j != i for e in (nu_sd[j], nu_unc[j])]
        rows[model.derived[i].name] = {"psi": count([psi_all[i]], psi_ins), "hold_margin": count([nu_sd[i], nu_unc[i]]),
                                       "added": together - count(others)}
    return functions, rows


def main(argv: list[str] | None = None) -> dict:
    from cogsym import Params, build_model, example_robot_urdf, model_spec, urdf_model_name

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--model", default=None, help="a registered model (default: panda)")
    which.add_argument("--urdf", default=None, help="an arm of examples/urdf_arms.py (xarm7, z1, kinova)")
    ap.add_argument("--masses-rel", type=float, default=None,
                    help="the link masses' box the controller declares (uncertainty.masses_rel; default the model's)")
    args = ap.parse_args(argv)
    base = None if args.masses_rel is None else Params().override(uncertainty={"masses_rel": args.masses_rel})
    if args.urdf is not None:
        from urdf_arms import ARMS  # examples/ is the script's directory

        rel, ee = ARMS[args.urdf]
        spec = model_spec(urdf_model_name({"urdf": str(example_robot_urdf(rel)), "end_effector": ee}), base or Params())
        name = args.urdf
    else:
        name = args.model or "panda"
        spec = model_spec(name, base)
    t0 = time.perf_counter()
    model = build_model(spec)
    derive_s = time.perf_counter() - t0
    functions, rows = row_costs(model)
    print(f"{name}: derive {derive_s:.2f} s; instructions: control {functions['control_instructions']}, rows "
          f"{functions['rows_instructions']}, hold_margin {functions['hold_margin_instructions']}")
    for row, c in rows.items():
        print(f"  {row:16s} psi {c['psi']:6d}  hold margin alone {c['hold_margin']:6d}, added to the others' "
              f"{c['added']:6d}")
    flat = {f"{name}_derive_s": derive_s} | {f"{name}_{k}": v for k, v in functions.items()}
    flat |= {f"{name}_{row}_{k}": v for row, c in rows.items() for k, v in c.items()}
    print(json.dumps(flat))
    return flat


if __name__ == "__main__":
    main()
