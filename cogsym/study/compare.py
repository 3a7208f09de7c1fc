"""``cogsym compare``: the CBF-QP against the MPC of problem (15), on both scenarios.

For each scenario it runs the proposed CBF-QP (Python loop, so clarabel's solve
time is logged per step; the compiled step is timed on the same states) and the
MPC for each horizon N, then writes into ``out_dir``::

    compare.md / compare.csv       violations (at samples, and over the holds' sub-steps, of the
                                   obstacle and of any hard barrier), the minimum of h_obs and
                                   h_v over the sub-steps, J_e, J_u, CSPI and the compute
                                   time per step (median, p99, max), fallbacks (all, and
                                   those over the time budget), MPC cold restarts (a failed
                                   warm start solved again), build time, and a safety verdict
                                   (held; held with k fallbacks, so not the MPC's own; violated)
    figures/compare_paths.png      task-space paths per scenario
    figures/compare_time.png       compute time per step
    runs/compare_*.npz             every trajectory
    compare.json                   the rows as numbers and the sha256 of every file above

CSPI is normalised over the methods of this comparison (per scenario). As for
``cogsym run``, the files are staged and moved into ``out_dir`` only when the
comparison has finished, ``compare.json`` last (:func:`cogsym.files.staged_output`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cogsym.compile.builds import outcome
from cogsym.compile.runtime import LoadedModel, load
from cogsym.control.fast import FastStep
from cogsym.declare.params import Params
from cogsym.declare.registry import DEFAULT_MODEL, model_spec
from cogsym.files import staged_output, write_text
from cogsym.sim.plants import plant_from_config
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.study.metrics import compare as normalise
from cogsym.study.metrics import run_metrics, safety_verdict
from cogsym.study.tables import markdown_table, write_csv

HORIZONS = (10, 20, 40)


def _times_us(values) -> dict[str, float]:
    v = np.asarray(values, float) * 1e6
    return {"t_median_us": float(np.median(v)), "t_p99_us": float(np.percentile(v, 99)), "t_max_us": float(np.max(v))}


def _fast_step_times(loaded: LoadedModel, tr, reps: int = 5) -> np.ndarray:
    fast = FastStep(loaded, tau_h_max=tr.meta["tau_h_max_Nm"], dt=tr.dt)
    out = []
    for k in range(len(tr["t"])):
        fast.set(tr.step_inputs(k))
        out.append(fast.bench(reps) * 1e-9)
    return np.concatenate(out)


def run_compare(
    params: Params | None = None,
    out_dir: str | Path = "results",
    *,
    model: str = DEFAULT_MODEL,
    horizons: tuple[int, ...] = HORIZONS,
    seed: int = 0,
    build_dir: str | Path | None = None,
    scenarios: tuple[str, ...] = SCENARIOS,
    human: str = "sine",
    plant_config: str | Path | None = None,
    log=print,
) -> dict:
    """Every method under the same human family (``human``) and the same simulated arm
    (``plant_config``: an ``[arm]`` TOML, as for ``cogsym simulate --plant-config``)."""
    spec = model_spec(model, params or Params())
    final = Path(out_dir)
    with staged_output(final, "compare.json") as stage:
        res = _run_compare(spec, stage.path, horizons, seed, build_dir, scenarios, log, human, plant_config, model)
        stage.summary = {"rows": res["rows"], "human": human,
                         "plant_config": str(plant_config) if plant_config else None}
    res["files"] = [final / f.relative_to(stage.path) for f in res["files"]] + [final / "compare.json"]
    return res


def _run_compare(spec, out: Path, horizons, seed, build_dir, scenarios, log, human, plant_config, model) -> dict:
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    params = spec.params
    loaded = load(spec, build_dir=build_dir)
    log(f"build {loaded.build.source.tag}: {outcome(loaded.build)}")
    tau = params.safety.tau_h_max_Nm
    scale, plant = None, None
    if plant_config is not None:
        scale, plant = plant_from_config(loaded, plant_config, lambda p: model_spec(model, p),
                                         build_dir=build_dir)

    def run_spec(scen: str, method: str) -> RunSpec:
        return RunSpec(scen, method, tau, seed, human=human, mass_scale=scale)

    rows, runs = [], {}
    for scen in scenarios:
        raw, extra, trs = {}, {}, {}
        t0 = time.perf_counter()
        tr = simulate(loaded, params, run_spec(scen, "proposed"), loop="python", plant=plant)
        log(f"{scen}: CBF-QP done ({time.perf_counter() - t0:.1f} s)")
        trs["cbf-qp"] = tr
        raw["cbf-qp"] = run_metrics(tr)
        extra["cbf-qp"] = _times_us(tr["solve_time_s"]) | _safety(raw["cbf-qp"]) | {
            "build_s": 0.0, "timed": "clarabel from Python"}
        raw["cbf-qp (compiled step)"] = raw["cbf-qp"]
        extra["cbf-qp (compiled step)"] = _times_us(_fast_step_times(loaded, tr)) | _safety(raw["cbf-qp"]) | {
            "build_s": loaded.build.seconds if loaded.build else 0.0,
            "timed": "generated C step, timed in C (same states)"}
        for N in horizons:
            p = params.override(mpc={"horizon": N})
            for method, timed in (("mpc", f"{p.mpc.solver} through nlpsol, per solve"),
                                  ("mpc-rti", f"one RTI step ({p.mpc.rti_qp_solver}), per solve")):
                t0 = time.perf_counter()
                tr = simulate(loaded, p, run_spec(scen, method), loop="python", plant=plant)
                label = f"{method} N={N}"
                log(f"{scen}: {label} done ({time.perf_counter() - t0:.1f} s)")
                trs[label] = tr
                raw[label] = run_metrics(tr)
                extra[label] = _times_us(tr["solve_time_s"]) | _safety(raw[label]) | {
                    "build_s": float(tr.meta.get("mpc_build_s", 0.0)), "timed": timed}
        table = normalise(raw)
        for label, met in table.items():
            rows.append({"scenario": scen, "method": label} | met | extra[label])
        for label, tr in trs.items():
            tr.write(out / "runs" / f"compare_{scen}_{label.replace(' ', '').replace('=', '')}.npz")
        runs[scen] = trs
    files = _write(out, rows)
    files += _figures(out, runs, rows)
    return {"rows": rows, "files": files}


COLUMNS = ("safety", "obstacle_violations", "obstacle_violations_substep", "hard_violations_substep", "min_h_obs_substep",
           "min_h_v_substep", "J_e", "J_u", "CSPI", "t_median_us", "t_p99_us", "t_max_us", "fallbacks",
           "fallbacks_over_budget", "cold_restarts", "build_s")


def _safety(m: dict) -> dict:
    """The run's safety verdict and its fallbacks (all, and those only over the time budget)."""
    return {"safety": safety_verdict(m), "fallbacks": m["fallback_steps"],
            "fallbacks_over_budget": m["fallbacks_over_budget"]}


def _write(out: Path, rows: list[dict]) -> list[Path]:
    cols = ("scenario", "method", *COLUMNS, "timed")
    table = [[r[c] for c in cols] for r in rows]
    write_text(out / "compare.md", markdown_table(cols, table) + "\n")
    return [out / "compare.md", write_csv(out / "compare.csv", cols, table)]


def _figures(out: Path, runs: dict, rows: list[dict]) -> list[Path]:
    from matplotlib.patches import Circle

    from cogsym.study.figures import save_figure, subplots

    fig, axes = subplots(1, len(runs), figsize=(6 * len(runs), 5))
    for ax, (scen, trs) in zip(np.atleast_1d(axes), runs.items()):
        any_tr = next(iter(trs.values()))
        prm = any_tr.meta["params"]["safety"]
        for c in prm["obstacles_m"]:
            ax.add_patch(Circle(c, prm["d_safe_m"], color="0.6", alpha=0.5))
        ax.plot(*any_tr["p_d"].T, "k--", lw=1, label="reference")
        for label, tr in trs.items():
            ax.plot(*tr["p"].T, lw=1, label=label)
        ax.set_aspect("equal")
        ax.set_title(f"CBF-QP vs MPC paths ({scen})")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8)
    p1 = save_figure(fig, out / "figures" / "compare_paths.png")

    fig, ax = subplots(figsize=(8, 4))
    labels = [f"{r['scenario']}\n{r['method']}" for r in rows]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["t_median_us"] for r in rows], 0.4, label="median")
    ax.bar(x + 0.2, [r["t_p99_us"] for r in rows], 0.4, label="p99")
    ax.set_yscale("log")
    ax.set_ylabel("compute time per step [us]")
    ax.set_xticks(x, labels, fontsize=7, rotation=35, ha="right")
    ax.set_title("compute time per control step")
    ax.legend()
    p2 = save_figure(fig, out / "figures" / "compare_time.png")
    return [p1, p2]
