"""``cogsym run``: the paper's simulation study (Section 4) end to end.

Runs both scenarios x the three methods at the default tau_h_max, the Table 2
sweep of the proposed method over tau_h_max in {0.2, 0.5, 1.0, 1.5}
(disturbance scenario), and writes into ``out_dir``::

    runs/<scenario>_<method>_tau<X>_seed<N>.npz   every trajectory (see cogsym.sim.trajectory)
    figures/fig1_paths.png .. fig8_metrics.png     Figures 1-8
    metrics_<scenario>.md / .csv                   Figure 8's metrics and the safety counts
    table2.md / .csv                               Table 2 next to the paper's values, and beside it
                                                   what the paper's margin alone gives (the same
                                                   sweep with safety.sampled_data_margin = false)
    claims.md                                      each claim of Section 4: reproduced or not
    summary.json                                   all of the above as numbers, and the sha256
                                                   of every file above ("files")

Everything is written into a staging directory beside ``out_dir`` and moved into
``out_dir`` only when the whole study has finished, ``summary.json`` last
(:func:`cogsym.files.staged_output`): a run interrupted before that leaves ``out_dir``
as it was, one interrupted while the files are moved in (milliseconds) leaves it
without ``summary.json``, and a ``summary.json`` in ``out_dir`` means every file it
lists is from that run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cogsym.compile.runtime import LoadedModel, load
from cogsym.control.cbf_qp import METHODS
from cogsym.declare.params import Params
from cogsym.declare.registry import DEFAULT_MODEL, model_spec
from cogsym.files import staged_output, write_text
from cogsym.interrupts import pause_point
from cogsym.progress import Progress
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import RunSpec, simulate
from cogsym.sim.trajectory import Trajectory
from cogsym.study import figures
from cogsym.study.metrics import compare, run_metrics
from cogsym.study.tables import markdown_table, write_csv

TABLE2_TAU = (0.2, 0.5, 1.0, 1.5)
#: Table 2 of the paper: tau_h_max -> (mean delta_obs, max delta_obs, RMS error, violations)
PAPER_TABLE2 = {0.2: (0.65, 2.91, 1.27, 0), 0.5: (1.41, 6.69, 1.95, 0), 1.0: (2.01, 10.24, 2.39, 0), 1.5: (2.83, 11.95, 2.43, 0)}


@dataclass
class StudyResult:
    out_dir: Path
    tables: dict[str, dict[str, dict[str, float]]]
    table2: dict[float, dict[str, float]]
    claims: list[dict]
    files: list[Path]


def run_study(
    params: Params | None = None,
    out_dir: str | Path = "results",
    *,
    loaded: LoadedModel | None = None,
    model: str = DEFAULT_MODEL,
    build_dir: str | Path | None = None,
    backend: str = "c",
    seed: int = 0,
    sweep: tuple[float, ...] = TABLE2_TAU,
    show_progress: bool = True,
    loop: str = "auto",
    envelope=None,
) -> StudyResult:
    """Reproduce the paper's study (``cogsym run``) into ``out_dir``: both scenarios with the three
    methods, Table 2's sweep of ``tau_h_max`` over ``sweep``, the figures, the claims and
    ``summary.json`` (written last; ``out_dir`` changes only when every file is ready).

    ``loaded`` reuses a loaded model (else ``model`` is built from ``params`` into ``build_dir``);
    ``envelope`` (a :func:`~cogsym.certify.envelope.compute_envelope` result) records whether each
    run lies inside it. Returns the tables, claims and files written."""
    if loaded is None:
        spec = model_spec(model, params or Params())
        params = spec.params
    else:
        params = params or loaded.model.spec.params
    out = Path(out_dir)
    with staged_output(out, "summary.json") as stage:
        result, stage.summary = _run_study(params, stage.path, loaded or load(spec, backend=backend,
                                                                              build_dir=build_dir),
                                           seed, sweep, show_progress, loop, envelope)
    result.files = [out / f.relative_to(stage.path) for f in result.files] + [out / "summary.json"]
    result.out_dir = out
    return result


def _run_study(params, out: Path, loaded, seed, sweep, show_progress, loop, envelope) -> tuple[StudyResult, dict]:
    """Every run, table, figure and claim into ``out``; returns them and what summary.json records
    (with ``envelope``, whether each run lay inside it)."""
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    tau0 = params.safety.tau_h_max_Nm
    jobs = [RunSpec(s, m, tau0, seed) for s in SCENARIOS for m in METHODS]
    jobs += [RunSpec("disturbance", "proposed", tau, seed) for tau in sweep if tau != tau0]
    n_steps = int(round(params.sim.T_total_s / params.sim.dt_s))
    extra_runs = len(sweep) if params.safety.sampled_data_margin else 0
    bar = Progress(n_steps * (len(jobs) + extra_runs), rate=False) if show_progress else None
    runs: dict[tuple[str, str, float], Trajectory] = {}
    files: list[Path] = []
    for job in jobs:
        tick = bar.task(job.label()) if bar else None
        tr = simulate(loaded, params, job, loop=loop, progress=tick, envelope=envelope)
        runs[(job.scenario, job.method, job.tau_h_max)] = tr
        files.append(tr.write(out / "runs" / f"{job.label()}.npz"))
        pause_point("simulate")
    paper_only = _paper_margin_sweep(params, loaded, seed, sweep, loop, out, bar) if extra_runs else {}
    if bar:
        bar.close()

    tables = {
        s: compare({m: run_metrics(runs[(s, m, tau0)]) for m in METHODS}) for s in SCENARIOS
    }
    table2 = {tau: run_metrics(runs[("disturbance", "proposed", tau)]) for tau in sweep}
    files += [p for _, p in paper_only.values()]
    paper_only = {tau: run_metrics(tr) for tau, (tr, _) in paper_only.items()}
    for s, tab in tables.items():
        files += _write_table(out / f"metrics_{s}", tab)
    files += _write_table2(out / "table2", table2, paper_only)

    pause_point("figures")
    fig = out / "figures"
    dist = {m: runs[("disturbance", m, tau0)] for m in METHODS}
    fault = {m: runs[("fault", m, tau0)] for m in METHODS}
    files += [
        figures.fig1_paths(dist, fig / "fig1_paths.png"),
        figures.fig2_human_torque(dist["proposed"], fig / "fig2_human_torque.png"),
        figures.fig3_barriers(dist, fig / "fig3_barriers.png"),
        figures.fig4_authority(dist["proposed"], fig / "fig4_authority.png"),
        figures.fig5_torques(dist, fig / "fig5_torques.png"),
        figures.fig6_tracking(dist, fig / "fig6_tracking.png"),
        figures.fig4_authority(fault["proposed"], fig / "fig7_fault.png",
                               title="Fig. 7: fault at 15 s: performance and authority (proposed)"),
        figures.fig1_paths(fault, fig / "fig7b_fault_paths.png", title="Fig. 7b: end-effector paths"),
        figures.fig8_metrics(tables["disturbance"], fig / "fig8_metrics.png"),
    ]
    claims = evaluate_claims(params, runs, tables, table2, tau0)
    files.append(_write_claims(out / "claims.md", claims))
    summary = {
        "params": params.to_dict(),
        "seed": seed,
        "loop": next(iter(runs.values())).meta["loop"],
        "tables": tables,
        "table2": {str(k): v for k, v in table2.items()},
        "table2_paper_margin_only": {str(k): v for k, v in paper_only.items()},
        "claims": claims,
    }
    if envelope is not None:
        summary["envelope"] = envelope.summary() | {"runs_inside": {tr.meta["label"]: tr.meta["inside_envelope"]
                                                                    for tr in runs.values()}}
    return StudyResult(out, tables, table2, claims, files), summary


# ---------------------------------------------------------------------------- tables
METRIC_COLUMNS = (
    "J_e", "J_s", "J_u", "CSPI", "AAE", "CCI", "HRAI", "CSPI_final",
    "hard_violations", "hard_violations_substep", "obstacle_violations", "obstacle_violations_substep", "min_h_obs",
    "min_h_obs_substep", "min_h_v_substep",
    "mean_delta_obs", "max_delta_obs",
)


def _write_table(stem: Path, table: dict[str, dict[str, float]]) -> list[Path]:
    slack_cols = sorted({k for row in table.values() for k in row if k.startswith("max_slack_")})
    cols = ["method", *METRIC_COLUMNS, *slack_cols, "fallback_steps"]
    rows = [[m, *(row[c] for c in cols[1:])] for m, row in table.items()]
    write_text(stem.with_suffix(".md"), markdown_table(cols, rows) + "\n")
    return [stem.with_suffix(".md"), write_csv(stem.with_suffix(".csv"), cols, rows)]


def _paper_margin_sweep(params, loaded, seed, sweep, loop, out, bar) -> dict:
    """The Table 2 sweep with the paper's robust rows alone (safety.sampled_data_margin = false):
    tau -> (trajectory, its file)."""
    import dataclasses

    paper = params.override(safety={"sampled_data_margin": False})
    spec = dataclasses.replace(loaded.model.spec, params=paper)
    other = load(spec, backend=loaded.backend, build_dir=loaded.build_dir)
    res = {}
    for tau in sweep:
        job = RunSpec("disturbance", "proposed", tau, seed)
        tr = simulate(other, paper, job, loop=loop, progress=bar.task(f"{job.label()} (paper's margin alone)")
                      if bar else None)
        res[tau] = (tr, tr.write(out / "runs" / f"{job.label()}_paper_margin_only.npz"))
    return res


#: Table 2's Markdown columns (cogsym beside the paper) and its CSV columns
TABLE2_MD = ("tau_h_max [N m]", "mean delta_obs (cogsym / paper)", "max delta_obs (cogsym / paper)",
             "RMS error J_e [rad] (cogsym / paper)", "violations (cogsym / paper)", "min h_obs",
             "violating holds (sub-steps)", "min h_obs (sub-steps)",
             "paper's margin alone: J_e, violations, violating holds, min h_obs (sub-steps)")
TABLE2_CSV = ("tau_h_max", "mean_delta_obs", "paper_mean_delta_obs", "max_delta_obs", "paper_max_delta_obs", "J_e",
              "paper_rms_error", "obstacle_violations", "paper_violations", "min_h_obs", "obstacle_violations_substep",
              "min_h_obs_substep", "paper_margin_only_J_e", "paper_margin_only_violations",
              "paper_margin_only_violations_substep", "paper_margin_only_min_h_obs_substep")


def _write_table2(stem: Path, table2: dict[float, dict[str, float]], paper_only: dict) -> list[Path]:
    md, rows = [], []
    nan = float("nan")
    for tau, r in table2.items():
        p = PAPER_TABLE2.get(tau, (nan,) * 4)
        q = paper_only.get(tau)
        alone = (f"{q['J_e']:.3f}, {q['obstacle_violations']}, {q['obstacle_violations_substep']}, "
                 f"{q['min_h_obs_substep']:.3g}" if q else "not run (the margin is off)")
        md.append([f"{tau:g}", f"{r['mean_delta_obs']:.3f} / {p[0]}", f"{r['max_delta_obs']:.3f} / {p[1]}",
                   f"{r['J_e']:.3f} / {p[2]}", f"{r['obstacle_violations']} / {p[3]}", f"{r['min_h_obs']:.4f}",
                   r["obstacle_violations_substep"], f"{r['min_h_obs_substep']:.4f}", alone])
        rows.append([tau, r["mean_delta_obs"], p[0], r["max_delta_obs"], p[1], r["J_e"], p[2], r["obstacle_violations"],
                     p[3], r["min_h_obs"], r["obstacle_violations_substep"], r["min_h_obs_substep"],
                     *((q["J_e"], q["obstacle_violations"], q["obstacle_violations_substep"], q["min_h_obs_substep"])
                       if q else (nan,) * 4)])
    write_text(stem.with_suffix(".md"), markdown_table(TABLE2_MD, md) + "\n")
    return [stem.with_suffix(".md"), write_csv(stem.with_suffix(".csv"), TABLE2_CSV, rows)]


# ---------------------------------------------------------------------------- claims
def _claim(text: str, ok: bool, evidence: str) -> dict:
    return {"claim": text, "reproduced": bool(ok), "evidence": evidence}


def evaluate_claims(params, runs, tables, table2, tau0) -> list[dict]:
    """Each claim of Section 4, checked on the numbers of this study."""
    claims = []
    v = {(s, m): tables[s][m]["obstacle_violations"] for s in SCENARIOS for m in METHODS}
    ok = all(v[(s, "no-cbf")] > 0 and v[(s, "proposed")] == 0 and v[(s, "fixed-weight")] == 0 for s in SCENARIOS)
    claims.append(_claim(
        "no-CBF violates the obstacle constraint while proposed and fixed-weight do not", ok,
        "; ".join(f"{s}: violating steps no-cbf {v[(s, 'no-cbf')]}, proposed {v[(s, 'proposed')]}, "
                  f"fixed-weight {v[(s, 'fixed-weight')]}" for s in SCENARIOS),
    ))
    taus = sorted(table2)
    for key, label in (("mean_delta_obs", "mean delta_obs"), ("max_delta_obs", "max delta_obs"), ("J_e", "RMS error J_e")):
        vals = [table2[t][key] for t in taus]
        claims.append(_claim(
            f"{label} grows with tau_h_max (Table 2)", all(b > a for a, b in zip(vals, vals[1:])),
            ", ".join(f"{t:g}: {x:.4g}" for t, x in zip(taus, vals)),
        ))
    viol = [table2[t]["obstacle_violations"] for t in taus]
    claims.append(_claim("no safety violation at any tau_h_max of Table 2", all(x == 0 for x in viol),
                         ", ".join(f"{t:g}: {x}" for t, x in zip(taus, viol))))
    tab = tables["disturbance"]
    best = min(tab, key=lambda m: tab[m]["CSPI_final"])
    claims.append(_claim(
        "the proposed method has the lowest CSPI_final (Fig. 8C)", best == "proposed",
        ", ".join(f"{m}: {tab[m]['CSPI_final']:.4f}" for m in tab),
    ))
    best_cspi = min(tab, key=lambda m: tab[m]["CSPI"])
    claims.append(_claim(
        "fixed-weight has the lowest CSPI, proposed slightly higher (Fig. 8B)", best_cspi == "fixed-weight",
        ", ".join(f"{m}: {tab[m]['CSPI']:.4f}" for m in tab),
    ))
    claims.append(_claim(
        "proposed has a higher AAE and a lower CCI than fixed-weight (Fig. 8A)",
        tab["proposed"]["AAE"] > tab["fixed-weight"]["AAE"] and tab["proposed"]["CCI"] < tab["fixed-weight"]["CCI"],
        f"AAE proposed {tab['proposed']['AAE']:.4f} vs fixed {tab['fixed-weight']['AAE']:.4f}; "
        f"CCI proposed {tab['proposed']['CCI']:.4f} vs fixed {tab['fixed-weight']['CCI']:.4f}",
    ))
    tr = runs[("disturbance", "proposed", tau0)]
    t, alpha = tr["t"], tr["alpha"]
    parts, falls = [], []
    for a, b in params.scenario.disturbance_windows_s:
        if a >= t[-1]:
            parts.append(f"window {a:g}-{b:g} s lies beyond the simulated horizon")
            falls.append(False)
            continue
        k0 = int(np.searchsorted(t, a))
        sl = (t >= a) & (t <= b + 1.0)
        drop = alpha[k0] - alpha[sl].min()
        falls.append(drop > 0.1)
        parts.append(f"window {a:g}-{b:g} s: alpha {alpha[k0]:.3f} -> min {alpha[sl].min():.3f}")
    claims.append(_claim("alpha falls during the disturbance windows (by more than 0.1)", all(falls), "; ".join(parts)))
    trf = runs[("fault", "proposed", tau0)]
    eps, t0f = params.authority.eps, params.scenario.fault_start_s
    after = trf["t"] >= t0f
    reach = np.flatnonzero(after & (trf["alpha"] <= eps + 1e-3))
    claims.append(_claim(
        "the fault drives alpha to eps", reach.size > 0,
        f"eps = {eps}; min alpha after {t0f:g} s = {trf['alpha'][after].min() if after.any() else float('nan'):.4f}"
        + (f", within 1e-3 of eps from t = {trf['t'][reach[0]]:.2f} s" if reach.size else ""),
    ))
    if not after.any():
        claims.append(_claim("after the fault trust falls sharply and attention gradually", False,
                             f"the fault at {t0f:g} s lies beyond the simulated horizon"))
        return claims
    k0 = int(np.searchsorted(trf["t"], t0f))
    k2 = min(int(np.searchsorted(trf["t"], t0f + 2.0)), len(trf["t"]) - 1)
    dT = trf["T"][k0] - trf["T"][k2]
    dA = trf["A"][k0] - trf["A"][k2]
    dT_end = trf["T"][k0] - trf["T"][after].min()
    dA_end = trf["A"][k0] - trf["A"][after].min()
    claims.append(_claim(
        "after the fault trust falls sharply and attention gradually",
        dT > 0 and dA > 0 and dT > 2 * dA and (dT / max(dT_end, 1e-12)) > (dA / max(dA_end, 1e-12)),
        f"in the first 2 s: T falls by {dT:.3f} ({100 * dT / max(dT_end, 1e-12):.0f}% of its total drop {dT_end:.3f}), "
        f"A by {dA:.3f} ({100 * dA / max(dA_end, 1e-12):.0f}% of {dA_end:.3f})",
    ))
    return claims


def _write_claims(path: Path, claims: list[dict]) -> Path:
    rows = [[c["claim"], "yes" if c["reproduced"] else "NO", c["evidence"]] for c in claims]
    return write_text(path, markdown_table(("claim of Section 4", "reproduced", "evidence"), rows) + "\n")
