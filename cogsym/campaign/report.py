"""A finished campaign's report: ``DIR/summary.md``, ``DIR/summary.json``, ``DIR/figures/``, and the
same as a page, ``DIR/report.html``, with replays of the worst runs (:mod:`cogsym.campaign.report_html`).

From the rows of ``runs.parquet`` alone (so it can be rebuilt by running the same
command again):

- the hard-barrier violations per parameter point, and per human family x method x
  tau_h_max: runs violating at samples and at sub-steps, the counts, the runs with
  infeasible steps (where Theorem 1's premise fails) and those violating while feasible;
- the distribution of each hard barrier's minimum (an ECDF per human family,
  ``figures/min_h_<b>.png``) and the share of runs violating (``figures/violations.png``);
- the 10 worst runs of each hard barrier with the command that re-runs each;
- the errors, grouped by message;
- when the campaign holds the paper's Table 2 runs (disturbance, proposed, sine human,
  tau_h_max 0.2 / 0.5 / 1 / 1.5 N m), each parameter point's distance to the paper's
  Table 2 (:func:`table2_distance`);
- the throughput of every session.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.figure import Figure

from cogsym.campaign.spec import Campaign
from cogsym.campaign.layout import RUNS
from cogsym.files import write_text
from cogsym.study.figures import save_figure
from cogsym.study.paper import PAPER_TABLE2
from cogsym.study.tables import markdown_table
from cogsym.study.worst_case import CAUSE_WINDOW_S

WORST = 10
#: with more parameter points than this, the figures pool the points into one panel and
#: summary.md leaves the per-point detail to summary.json (a sweep of 648 points would draw
#: 648 panels)
MAX_POINT_PANELS = 12
#: Table 2's columns that the distance compares: (cogsym's outcome column, index in PAPER_TABLE2's tuples)
TABLE2_COLUMNS = (("mean_delta_obs", 0), ("max_delta_obs", 1), ("J_e", 2))


def rerun_command(out: Path, run: int) -> str:
    return f"cogsym simulate --from-row {out}/{RUNS}:{run}"


def _violating(r: dict) -> bool:
    return bool(r["violating_samples"] or r["violating_substeps"])


def _group_stats(rows: list[dict], hard: list[str]) -> dict[str, Any]:
    ok = [r for r in rows if not r["error"]]
    out = {
        "runs": len(rows),
        "errors": len(rows) - len(ok),
        "runs_violating_samples": sum(1 for r in ok if r["violating_samples"]),
        "runs_violating_substeps": sum(1 for r in ok if r["violating_substeps"]),
        "violating_samples": sum(r["violating_samples"] for r in ok),
        "violating_substeps": sum(r["violating_substeps"] for r in ok),
        "runs_infeasible": sum(1 for r in ok if r["infeasible_steps"]),
        "runs_violating_while_feasible": sum(1 for r in ok if r["violating_while_feasible"]),
        "fallbacks": sum(r["fallbacks"] for r in ok),
    }
    for b in hard:
        vals = [r[f"min_h_{b}"] for r in ok if r[f"min_h_{b}"] is not None]
        out[f"min_h_{b}"] = min(vals) if vals else math.nan
    return out


def _base(campaign: Campaign) -> str:
    """The --config overrides as ``section.field = value``, or "the defaults"."""
    items = [f"`{sec}.{k} = {json.dumps(v)}`" for sec, values in sorted(campaign.base.items())
             for k, v in sorted(values.items())]
    return ", ".join(items) or "the defaults"


def table2_distance(rows: list[dict]) -> dict[str, Any] | None:
    """The distance of one parameter point's Table 2 runs (``rows``: the point's runs of the
    disturbance scenario, proposed method, sine human, one seed, the model's own arm) to the
    paper's Table 2.

    d = sqrt(mean over tau in {0.2, 0.5, 1, 1.5} and the columns mean delta_obs, max delta_obs,
    RMS error of ln(cogsym / paper)^2): 0 is the paper's table, ln 2 = 0.69 a factor 2 on
    average. None if a run is missing or failed."""
    by_tau = {r["tau_h_max"]: r for r in rows}
    if any(t not in by_tau or by_tau[t]["error"] for t in PAPER_TABLE2):
        return None
    logs, ratios = [], {c: [] for c, _ in TABLE2_COLUMNS}
    for tau, paper in PAPER_TABLE2.items():
        for col, i in TABLE2_COLUMNS:
            ratio = by_tau[tau][col] / paper[i]
            ratios[col].append(ratio)
            logs.append(math.log(ratio) if ratio > 0 else math.inf)
    return {
        "distance": math.sqrt(float(np.mean(np.square(logs)))),
        **{f"ratio_{c}": float(np.exp(np.mean(np.log(v)))) if min(v) > 0 else math.nan for c, v in ratios.items()},
        "violations": sum(by_tau[t]["violating_samples"] for t in PAPER_TABLE2),
        "table": {str(t): [by_tau[t][c] for c, _ in TABLE2_COLUMNS] for t in PAPER_TABLE2},
    }


@dataclass
class ReportData:
    """What a campaign's report says, computed from its rows alone (summary.json holds it)."""

    rows: list[dict]
    hard: list[str]
    keys: list[tuple[str, str]]
    by_point: dict[tuple[str, str], list[dict]]
    builds: list[str]
    #: per (model, point): the counts of :func:`_group_stats`
    points: dict[tuple[str, str], dict]
    #: per (model, point, human, method, tau_h_max)
    groups: dict[tuple[str, str, str, str, float], dict]
    #: per (model, point): :func:`_envelope_stats`
    envelope: dict[tuple[str, str], dict]
    #: per hard barrier: the WORST runs with the least minimum, and the command that re-runs each
    worst: dict[str, list[dict]]
    #: error message (its first line) -> the runs that raised it
    errors: dict[str, list[int]]
    table2: list[dict]
    sessions: list[dict]

    @property
    def brief(self) -> bool:
        """Too many model x point combinations for a table (and a panel) each."""
        return len(self.keys) > MAX_POINT_PANELS


DETAIL_COLUMNS = ("runs", "runs_violating_samples", "runs_violating_substeps", "violating_samples",
                  "violating_substeps", "runs_infeasible", "runs_violating_while_feasible")
POINT_COLUMNS = ("runs", "errors", *DETAIL_COLUMNS[1:], "fallbacks")


def report_data(campaign: Campaign, table: pa.Table, out: Path, sessions: list[dict]) -> ReportData:
    """The numbers of the report of the finished campaign whose rows are ``table``."""
    rows = table.to_pylist()
    hard = campaign.hard_barriers()
    by_point = defaultdict(list)
    for r in rows:
        by_point[(r["model"], r["point"])].append(r)
    keys = [(m, p.label()) for m in campaign.models for p in campaign.points]
    points = {key: _group_stats(by_point[key], hard) for key in keys}
    groups = {}
    for key in keys:
        by_group = defaultdict(list)
        for r in by_point[key]:
            by_group[(r["human"], r["method"], r["tau_h_max"])].append(r)
        for h in campaign.humans:
            for m in campaign.methods:
                for t in campaign.tau_h_max:
                    if (h, m, t) in by_group:
                        groups[(*key, h, m, t)] = _group_stats(by_group[(h, m, t)], hard)
    ok = [r for r in rows if not r["error"]]
    worst = {}
    for b in hard:
        ranked = sorted((r for r in ok if r[f"min_h_{b}"] is not None), key=lambda r: r[f"min_h_{b}"])[:WORST]
        worst[b] = [{"run": r["run"], f"min_h_{b}": r[f"min_h_{b}"], "command": rerun_command(out, r["run"])}
                    for r in ranked]
    errors = defaultdict(list)
    for r in rows:
        if r["error"]:
            errors[r["error"].splitlines()[0][:200]].append(r["run"])
    return ReportData(rows=rows, hard=hard, keys=keys, by_point=by_point,
                      builds=sorted({r["build"] for r in rows if r["build"]}), points=points, groups=groups,
                      envelope=_envelope_stats(by_point, keys), worst=worst, errors=dict(errors),
                      table2=_table2_results(by_point, keys), sessions=sessions)


def report_tables(data: ReportData, out: Path, table=markdown_table) -> dict[str, Any]:
    """The report's tables by name: ``points``, ``group <model / point>``, ``envelope``,
    ``worst <barrier>``, ``table2``, ``table2 best``, ``throughput``, each ``table(headers, rows)``:
    Markdown by default; report.html takes the headers and rows as they are."""
    hard_min = [f"min_h_{b}" for b in data.hard]
    tables = {"points": table(("model", "parameter point", *POINT_COLUMNS, *hard_min),
                              [[*key, *(data.points[key][c] for c in (*POINT_COLUMNS, *hard_min))]
                               for key in data.keys])}
    if not data.brief:
        for key in data.keys:
            rows = [[h, m, f"{t:g}", *(st[c] for c in (*DETAIL_COLUMNS, *hard_min))]
                    for (*point, h, m, t), st in data.groups.items() if tuple(point) == key]
            tables[f"group {' / '.join(key)}"] = table(("human", "method", "tau_h_max", *DETAIL_COLUMNS,
                                                        *hard_min), rows)
    if data.envelope:
        tables["envelope"] = table(
            ("model", "parameter point", "guaranteed tau_h_max", "runs inside", "violating", "infeasible",
             "margin unmet", "fallbacks", "runs outside", "violating"),
            [[*key, ", ".join(f"{b:g}" for b in st["tau_h_max_guaranteed"]) + " N m",
              st["runs_inside"], st["inside_violating"], st["inside_infeasible"], st["inside_margin_unmet"],
              st["inside_fallbacks"], st["runs_outside"], st["outside_violating"]] for key, st in data.envelope.items()])
    by_run = {r["run"]: r for r in data.rows}
    for b in data.hard:
        rows = []
        for w in data.worst[b]:
            r = by_run[w["run"]]
            masses = "model" if r["mass_scale"] is None else " x ".join(f"{v:.3f}" for v in r["mass_scale"])
            rows.append([r["run"], r["model"], r["point"], r["scenario"], r["method"], r["human"], f"{r['tau_h_max']:g}",
                         r["seed"], masses, r[f"min_h_{b}"], f"{r['violating_samples']} / {r['violating_substeps']}",
                         r["infeasible_steps"], f"`{w['command']}`"])
        tables[f"worst {b}"] = table(
            ("run", "model", "point", "scenario", "method", "human", "tau_h_max", "seed", "masses", "min h",
             "violating samples / sub-steps", "infeasible steps", "re-run"), rows)
    if data.table2:
        tables["table2"] = table(
            ("rank", "model", "parameter point", "seed", "distance", "x factor", "mean delta_obs ratio",
             "max delta_obs ratio", "RMS error ratio", "violations"),
            [[i + 1, d["model"], d["point"], d["seed"], f"{d['distance']:.3f}", f"{math.exp(d['distance']):.2f}",
              d["ratio_mean_delta_obs"], d["ratio_max_delta_obs"], d["ratio_J_e"], d["violations"]]
             for i, d in enumerate(data.table2)])
        tables["table2 best"] = table(
            ("tau_h_max", "mean delta_obs", "max delta_obs", "RMS error"),
            [[tau, *(f"{v:.3f} / {PAPER_TABLE2[float(tau)][i]}" for (_, i), v in zip(TABLE2_COLUMNS, vals))]
             for tau, vals in data.table2[0]["table"].items()])
    tables["throughput"] = table(
        ("session", "where", "runs run", "wall [s]", "runs/s", "errors", "complete"),
        [[i + 1, s["workers"], s["ran"], f"{s['wall_s']:.1f}", f"{s['runs_per_s']:.1f}", s["errors"], s["complete"]]
         for i, s in enumerate(data.sessions)])
    return tables


def report_figures(campaign: Campaign, data: ReportData, fig_dir: Path) -> list[Path]:
    """``violations.png`` and ``min_h_<b>.png`` per hard barrier (one panel per point, or all
    points pooled into one when there are too many)."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    panels, panel_keys = data.by_point, data.keys
    if data.brief:
        panel_keys = [("all", f"{len(data.keys)} points pooled")]
        panels = {panel_keys[0]: data.rows}
    files = [_violations_figure(campaign, panels, panel_keys, fig_dir / "violations.png")]
    files += [_ecdf_figure(campaign, panels, panel_keys, b, fig_dir / f"min_h_{b}.png") for b in data.hard]
    return files


def report_document(campaign: Campaign, data: ReportData, tables: dict[str, str], out: Path) -> str:
    """summary.md: the tables of :func:`report_tables` with what they mean and the figures."""
    n_err = sum(len(v) for v in data.errors.values())
    md = [f"# Campaign {campaign.name}", "",
          f"{len(data.rows)} runs from `{campaign.source}` ({n_err} errors); models {', '.join(campaign.models)}; "
          f"{len(campaign.points)} parameter point(s); builds: {', '.join(f'`{b}`' for b in data.builds) or 'none'}.",
          f"Base parameters (`--config`): {_base(campaign)}.",
          f"Rows: `{out}/{RUNS}`. Re-run any row with `cogsym simulate --from-row {out}/{RUNS}:RUN` (and `--view` "
          "for its 3-D replay).",
          "The same report as a page, with sortable tables and the replays of the worst runs: `report.html`.", ""]
    if len(data.builds) > len(data.keys):
        md += [f"**Note**: {len(data.builds)} builds for {len(data.keys)} model x point combinations: rows from an "
               "older cogsym are mixed in (the `build` column says which); remove the directory to run them all again.",
               ""]
    md += ["## Hard-barrier violations", "",
           f"Hard barriers: {', '.join(data.hard)}. A run violates at samples (sub-steps) if a hard barrier is below 0 "
           "at a sample (anywhere in a hold, sub-steps included). Infeasible: a step whose hard rows admitted no "
           "input together, so that it relaxed them (obstacles kept first, then joint limits, then speed) or braked "
           f"(`python examples/feasibility_certificate.py --from-row {out}/{RUNS}:RUN` bounds, step by step, "
           "whether any input meets them with their margins). Violating while feasible: a run with "
           "a violation episode (consecutive violating holds) that had no infeasible step within it or in the "
           f"{CAUSE_WINDOW_S:g} s before it.", "", tables["points"], ""]
    if "envelope" in tables:
        md += ["## Inside the envelope", "",
               "The envelope (`cogsym envelope`) is the largest human-torque bound at which the model's step met every "
               "hard row with its margins at every state its search of the operating set visited; a run is inside it "
               "if its bound is at most that, its plant's link masses lie in the declared box and its method is the "
               "CBF-QP. Inside, the guarantee is no violation, no infeasible step and no unmet margin.", "",
               tables["envelope"], ""]
    if data.brief:
        md += [f"{len(data.keys)} model x point combinations: the per human family x method x tau_h_max tables of "
               "each are in summary.json (`groups`); the figures pool the points.", ""]
    else:
        for key in data.keys:
            md += [f"### {key[0]}, {key[1]}: per human family x method x tau_h_max", "",
                   tables[f"group {' / '.join(key)}"], ""]
    md += ["## Distribution of min h", ""]
    md += [f"![min h_{b}](figures/min_h_{b}.png)" for b in data.hard]
    md += ["", "![runs violating](figures/violations.png)", "", "## The worst runs", ""]
    for b in data.hard:
        md += [f"### min h_{b} (over samples and sub-steps)", "", tables[f"worst {b}"], ""]
    if data.errors:
        md += ["## Errors", "", f"{n_err} runs raised (rerun with `--retry-errors` after a fix):", ""]
        md += [f"- {len(v)} x `{k}` (runs {', '.join(map(str, v[:10]))}{', ...' if len(v) > 10 else ''}); "
               f"first: `{rerun_command(out, v[0])}`" for k, v in data.errors.items()]
        md.append("")
    if data.table2:
        best = data.table2[0]
        md += ["## Distance to the paper's Table 2", "",
               "Per parameter point: the disturbance scenario, proposed method, sine human at tau_h_max = 0.2, 0.5, 1, "
               "1.5 N m. distance = sqrt(mean of ln(cogsym / paper)^2) over the 4 bounds and 3 columns (mean "
               "delta_obs, max delta_obs, RMS error); the ratios are geometric means of cogsym / paper per column.", "",
               tables["table2"], "",
               f"Closest: {best['point']} ({best['model']}), distance {best['distance']:.3f}: cogsym's values are on "
               f"average a factor {math.exp(best['distance']):.2f} from the paper's. Its table (cogsym / paper):", "",
               tables["table2 best"], ""]
    md += ["## Throughput", "", tables["throughput"]]
    walls = [r["wall_s"] for r in data.rows if r["wall_s"] is not None and math.isfinite(r["wall_s"])]
    if walls:
        md += ["", f"Per run (in its worker): median {np.median(walls) * 1e3:.1f} ms, p99 "
               f"{np.percentile(walls, 99) * 1e3:.1f} ms, total {sum(walls):.1f} s."]
    return "\n".join(md) + "\n"


def write_summary(campaign: Campaign, table: pa.Table, out: Path, sessions: list[dict]) -> tuple[ReportData, list[Path]]:
    """Write the summary of the finished campaign whose rows are ``table`` into ``out`` (its data,
    tables, figures and document, in that order); returns its data (what
    :func:`cogsym.campaign.report_html.write_report_page` draws the page from) and its files."""
    data = report_data(campaign, table, out, sessions)
    files = report_figures(campaign, data, out / "figures")
    write_text(out / "summary.md", report_document(campaign, data, report_tables(data, out), out))
    summary = {"name": campaign.name, "source": str(campaign.source), "base": campaign.base, "runs": len(data.rows),
               "errors": sum(len(v) for v in data.errors.values()), "hard_barriers": data.hard, "builds": data.builds,
               "points": _named(data.points), "groups": _named(data.groups), "worst": data.worst,
               "envelope": _named(data.envelope),
               "table2_distance": data.table2, "sessions": data.sessions}
    write_text(out / "summary.json", json.dumps(summary, indent=1, default=float) + "\n")
    return data, files + [out / "summary.md", out / "summary.json"]


def _named(stats: dict[tuple, dict]) -> dict[str, dict]:
    """summary.json's keys: ``model / point[ / human / method / tau_h_max]``."""
    return {" / ".join(f"{k:g}" if isinstance(k, float) else k for k in key): st for key, st in stats.items()}


def _envelope_stats(by_point, keys) -> dict[tuple[str, str], dict]:
    """Per model and point: its envelope's bound (``cogsym envelope``), the runs inside and outside it,
    and what the runs inside it did (the guarantee is that they violate nothing, are never infeasible
    and always meet their margins)."""
    out = {}
    for key in keys:
        ok = [r for r in by_point[key] if not r["error"] and r.get("inside_envelope") is not None]
        if not ok:
            continue
        inside = [r for r in ok if r["inside_envelope"]]
        outside = [r for r in ok if not r["inside_envelope"]]
        out[key] = {
            "tau_h_max_guaranteed": sorted({r["envelope_tau_h_max"] for r in ok}), "runs_inside": len(inside),
            "inside_violating": sum(1 for r in inside if _violating(r)),
            "inside_infeasible": sum(1 for r in inside if r["infeasible_steps"]),
            "inside_margin_unmet": sum(r["margin_unmet"] for r in inside),
            "inside_fallbacks": sum(r["fallbacks"] for r in inside), "runs_outside": len(outside),
            "outside_violating": sum(1 for r in outside if _violating(r))}
    return out


def _table2_results(by_point, keys) -> list[dict]:
    """Each point's distance to the paper's Table 2 (:func:`table2_distance`), closest first."""
    results = []
    for key in keys:
        sel = defaultdict(list)
        for r in by_point[key]:
            # the paper's sweep: on the model's own arm (a perturbed plant differs per bound)
            if (r["scenario"], r["method"], r["human"], r["mass_scale"]) == ("disturbance", "proposed", "sine", None):
                sel[r["seed"]].append(r)
        for seed, runs in sel.items():
            d = table2_distance(runs)
            if d is not None:
                results.append({"model": key[0], "point": key[1], "seed": seed, **d})
    return sorted(results, key=lambda d: d["distance"])


def _violations_figure(campaign: Campaign, by_point, keys, path: Path) -> Path:
    """Share of runs violating at sub-steps, per human family x tau_h_max, one panel per (point, method)."""
    panels = [(k, m) for k in keys for m in campaign.methods]
    cols = min(len(panels), 4)
    nrows = math.ceil(len(panels) / cols)
    fig = Figure(figsize=(3.4 * cols, 2.6 * nrows + 0.4))
    for i, (key, method) in enumerate(panels):
        ax = fig.add_subplot(nrows, cols, i + 1)
        share = np.full((len(campaign.humans), len(campaign.tau_h_max)), np.nan)
        for a, h in enumerate(campaign.humans):
            for b, t in enumerate(campaign.tau_h_max):
                sel = [r for r in by_point[key] if r["human"] == h and r["method"] == method and r["tau_h_max"] == t
                       and not r["error"]]
                if sel:
                    share[a, b] = sum(1 for r in sel if _violating(r)) / len(sel)
        ax.imshow(share, vmin=0, vmax=1, cmap="Reds", aspect="auto")
        for a in range(share.shape[0]):
            for b in range(share.shape[1]):
                if np.isfinite(share[a, b]):
                    ax.text(b, a, f"{share[a, b]:.2f}", ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(campaign.tau_h_max)), [f"{t:g}" for t in campaign.tau_h_max], fontsize=7)
        ax.set_yticks(range(len(campaign.humans)), campaign.humans, fontsize=7)
        ax.set_xlabel("tau_h_max [N m]", fontsize=7)
        ax.set_title(f"{method}\n{key[1][:48]}", fontsize=7)
    fig.suptitle(f"{campaign.name}: runs with a hard barrier < 0 (samples or sub-steps)", fontsize=9)
    return save_figure(fig, path)


def _ecdf_figure(campaign: Campaign, by_point, keys, barrier: str, path: Path) -> Path:
    """ECDF of min h_<barrier> per human family, one panel per parameter point."""
    cols = min(len(keys), 3)
    nrows = math.ceil(len(keys) / cols)
    fig = Figure(figsize=(4.2 * cols, 3.0 * nrows + 0.3))
    for i, key in enumerate(keys):
        ax = fig.add_subplot(nrows, cols, i + 1)
        drawn = False
        for h in campaign.humans:
            v = np.sort([r[f"min_h_{barrier}"] for r in by_point[key] if r["human"] == h and not r["error"]
                         and r[f"min_h_{barrier}"] is not None])
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=h)
                drawn = True
        ax.axvline(0.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel(f"min h_{barrier} over samples and sub-steps", fontsize=8)
        ax.set_ylabel("share of runs", fontsize=8)
        ax.set_title(f"{key[0]}, {key[1][:60]}", fontsize=8)
        if drawn:
            ax.legend(fontsize=7)
    fig.suptitle(f"{campaign.name}: distribution of min h_{barrier} per human family", fontsize=9)
    return save_figure(fig, path)
