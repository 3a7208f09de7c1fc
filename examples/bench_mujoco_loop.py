"""The MuJoCo plant in the compiled loop against the model's own plant: time per step (the Panda).

Per model, one run (the disturbance scenario, ``--method``, default the proposed one, seed 0, ``--T``
seconds) in the compiled loop with each plant, ``--repeats`` times, the two interleaved:

    model    <m>_simulate: RK4 of the model's plant_xdot in C, sim.substeps sub-steps per sample
    mujoco   <m>_simulate_mujoco: MuJoCo's mj_step through its C API (RK4, the same sub-steps) and
             RK4 of the model's attention and trust rows

The time per step is the loop's wall time (the trajectory's ``loop_wall_s``: the loop alone, no
build, no set-up) over its samples; the median over the repeats is reported (``--method no-cbf``
solves no QP, so the plants' share of a step shows). The last line is one
JSON object with, per model, ``<model>_compiled_mujoco_step_us``, ``<model>_compiled_model_step_us``,
their ratio ``<model>_mujoco_over_model``, ``<model>_steps``, ``<model>_repeats``, the largest joint
gap between the two plants' runs ``<model>_plants_q_gap_rad`` and each loop's build outcome.

    python examples/bench_mujoco_loop.py [--models panda ur5] [--method no-cbf] [--T 5] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from cogsym import METHODS, RunSpec, load, model_spec, simulate


def bench_model(name: str, T: float, repeats: int, method: str = "proposed") -> dict:
    spec = model_spec(name)
    params = spec.params.override(sim={"T_total_s": T})
    loaded = load(spec)
    runs = {plant: RunSpec("disturbance", method, seed=0, plant=plant) for plant in ("model", "mujoco")}
    simulate(loaded, params, runs["mujoco"], loop="compiled")  # builds (or reuses) the MuJoCo loop's library
    wall: dict[str, list[float]] = {plant: [] for plant in runs}
    last = {}
    for _ in range(repeats):
        for plant, run in runs.items():
            last[plant] = tr = simulate(loaded, params, run, loop="compiled")
            assert tr.meta["loop"] == "compiled" and tr.meta["plant"] == plant, tr.meta
            wall[plant].append(tr.meta["loop_wall_s"])
    steps = len(last["model"]["q"])
    mujoco_us, model_us = (1e6 * float(np.median(wall[p])) / steps for p in ("mujoco", "model"))
    return {
        f"{name}_compiled_mujoco_step_us": mujoco_us,
        f"{name}_compiled_model_step_us": model_us,
        f"{name}_mujoco_over_model": mujoco_us / model_us,
        f"{name}_steps": steps,
        f"{name}_repeats": repeats,
        f"{name}_method": method,
        f"{name}_plants_q_gap_rad": float(np.max(np.abs(last["mujoco"]["q"] - last["model"]["q"]))),
        f"{name}_build": loaded.build.source.tag,
        f"{name}_mujoco_loop_build": last["mujoco"].meta["mujoco_loop_build"],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["panda"], help="models from a URDF (default: panda)")
    ap.add_argument("--method", default="proposed", choices=METHODS, help="the controller (default proposed)")
    ap.add_argument("--T", type=float, default=5.0, help="seconds of each run (default 5)")
    ap.add_argument("--repeats", type=int, default=7, help="runs per plant; the median is reported (default 7)")
    args = ap.parse_args(argv)
    res: dict = {}
    for name in args.models:
        r = bench_model(name, args.T, args.repeats, args.method)
        res |= r
        print(f"{name}: compiled loop, MuJoCo plant {r[f'{name}_compiled_mujoco_step_us']:.2f} us/step, model plant "
              f"{r[f'{name}_compiled_model_step_us']:.2f} us/step: x {r[f'{name}_mujoco_over_model']:.2f} "
              f"(median of {args.repeats} runs of {r[f'{name}_steps']} steps)")
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
