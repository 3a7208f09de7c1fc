"""The exported step as a robot's torque callback at the model's rate, against a MuJoCo plant.

Exports the model with its real-time harness (``python build.py --export DIR --harness``),
builds it with the export's Makefile, and runs ``<model>_harness`` (its header comment states
the loop): over ``--steps`` periods it times each callback (the step alone), counts deadline
misses and allocations, measures the period jitter and the hard barriers' minimum. With
``--mass-scale`` the plant's link masses and inertias differ from the model's (a MuJoCo model
written by ``cogsym.save_mujoco_plant``); with ``--compare-fifo`` a second run of the same length
at normal priority follows, to show what SCHED_FIFO changed. The last line is one JSON object:
the harness's summary (``steps``, ``deadline_misses``, ``step_median_us``, ``step_p99_us``,
``step_max_us``, ``period_jitter_p99_us``, ``h_min``, ...), the build time and, with
``--compare-fifo``, the normal-priority run under ``normal_priority``.

    python examples/bench_realtime.py [--model panda] [--steps 1000000] [--human worst-case]
        [--tau-h-max 1] [--mass-scale 1.2 ...] [--masses-rel 0.2] [--opt -O2] [--out DIR] [--compare-fifo] [--no-fifo]
        [--max-misses-in-a-row 20] [--method proposed|mpc-rti] [--deadline-us US]

With ``--method mpc-rti`` the callback is the MPC's real-time iteration filtered by the step
(``python build.py --export DIR --harness --method mpc-rti``); a step slower than the period is
measured by ``--deadline-us`` (its lateness is against the period's start, so it accumulates when the
loop falls behind) and ``--max-misses-in-a-row 0``.

A run that 20 missed deadlines in a row stop (exit 4) is a result: its summary says where
(``stopped``, ``steps``); ``--max-misses-in-a-row 0`` measures the whole run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cogsym import Params, build_model, export, model_spec, save_mujoco_plant


def build(model, out: Path, opt: str, method: str = "proposed") -> tuple[Path, float]:
    """Export ``model`` with its harness (its controller ``method``) into ``out`` and build it; (the harness,
    seconds)."""
    start = time.perf_counter()
    where = export(model, out / model.name, harness=True, method=method)
    subprocess.run(["make", "-j2", f"OPT={opt}", f"{model.name}_harness"], cwd=where, check=True,
                   capture_output=True, text=True)
    return where / f"{model.name}_harness", time.perf_counter() - start


def run(harness: Path, plant: Path, args, *, fifo: bool) -> dict:
    """One harness run; its summary (the JSON last line), its other lines echoed."""
    cmd = [str(harness), "--model", str(plant), "--steps", str(args.steps), "--human", args.human]
    if args.tau_h_max is not None:
        cmd += ["--tau-h-max", str(args.tau_h_max)]
    if args.rate is not None:
        cmd += ["--rate", str(args.rate)]
    if args.deadline_us is not None:
        cmd += ["--deadline-us", str(args.deadline_us)]
    if not fifo:
        cmd.append("--no-fifo")
    cmd += ["--max-misses-in-a-row", str(args.max_misses_in_a_row)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    for line in lines[:-1]:
        print(line)
    sys.stderr.write(proc.stderr)
    if proc.returncode not in (0, 4) or not lines:  # 4: stopped by missed deadlines, a result too
        raise SystemExit(f"{harness.name} exited {proc.returncode}")
    return json.loads(lines[-1]) | {"exit_code": proc.returncode}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="panda", help="a registered URDF arm (panda, ur5)")
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--rate", type=float, default=None, help="Hz (default: the model's, 1 / sim.dt_s)")
    ap.add_argument("--human", default="worst-case", choices=["zero", "sine", "step", "worst-case"])
    ap.add_argument("--tau-h-max", type=float, default=None, help="N m (default: the model's safety.tau_h_max_Nm)")
    ap.add_argument("--mass-scale", type=float, nargs="+", default=None,
                    help="the plant's link masses and inertias, times the model's (one per link)")
    ap.add_argument("--masses-rel", type=float, default=None,
                    help="the model-error box the controller declares (uncertainty.masses_rel; default the model's)")
    ap.add_argument("--opt", default="-O2", help="the compiler's optimisation flag")
    ap.add_argument("--method", default="proposed", choices=["proposed", "mpc-rti"],
                    help="the harness's controller: the step, or the MPC's real-time iteration filtered by it")
    ap.add_argument("--deadline-us", type=float, default=None,
                    help="the callback's deadline after each period's start (default: the period)")
    ap.add_argument("--out", type=Path, default=None, help="where the export goes (default: a temporary directory)")
    ap.add_argument("--no-fifo", action="store_true", help="do not ask for SCHED_FIFO")
    ap.add_argument("--max-misses-in-a-row", type=int, default=20,
                    help="stop after this many missed deadlines in a row, as libfranka does (0: never; a whole run)")
    ap.add_argument("--compare-fifo", action="store_true", help="then run again at normal priority")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        base = None if args.masses_rel is None else Params().override(uncertainty={"masses_rel": args.masses_rel})
        model = build_model(model_spec(args.model, base))
        harness, build_s = build(model, out, args.opt, args.method)
        plant = harness.parent / f"{args.model}_plant.xml"
        if args.mass_scale is not None:
            plant = save_mujoco_plant(model.spec.robot, harness.parent / f"{args.model}_plant_scaled.xml",
                                      args.mass_scale)
        print(f"{harness.name}: built in {build_s:.1f} s ({args.opt})")
        summary = run(harness, plant, args, fifo=not args.no_fifo)
        summary |= {"build_s": build_s, "opt": args.opt, "mass_scale": args.mass_scale,
                    "masses_rel": model.spec.params.uncertainty.masses_rel}
        if args.compare_fifo:
            summary["normal_priority"] = run(harness, plant, args, fifo=False)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
