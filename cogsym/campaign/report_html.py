"""A campaign's report as a page, ``DIR/report.html``, beside ``DIR/summary.md``: the same tables
(:func:`~cogsym.campaign.report.report_tables`), each sortable by a click on a column's head, the
distribution figures embedded, and the worst runs linked to their replays.

The replays: a campaign keeps each run's outcomes, not its trajectory, and a row re-runs to the
same trajectory (``cogsym simulate --from-row`` checks it), so the report re-runs its worst runs
(:func:`replay_runs`: the worst of each hard barrier in turn, :data:`REPLAYS` runs at most) with
:func:`~cogsym.campaign.runner.simulate_row` and writes each one's replay
(:func:`cogsym.view.replay.write_replay`) to ``DIR/replays/run<N>.html``; ``DIR/replays/index.json``
records the build of each, and a replay of the same build is kept when the report is written again.
A worst run without a replay shows the command that writes one,
``cogsym simulate --from-row DIR/runs.parquet:N --view``.

The page is ``cogsym/view/templates/report.html`` with its script ``sortable.js``; it opens from
disk with no request (the figures are data: URLs, the replays files beside it).
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cogsym.campaign.report import ReportData, rerun_command, report_tables
from cogsym.campaign.spec import Campaign
from cogsym.campaign.layout import RUNS
from cogsym.files import write_text
from cogsym.study.tables import cell
from cogsym.view.pages import ascii_page, fill_template, template

#: the most worst runs the report re-runs for a replay each (a Panda run of 30 s takes a few seconds)
REPLAYS = 6
REPLAY_DIR = "replays"


def replay_runs(data: ReportData, limit: int = REPLAYS) -> list[int]:
    """The runs to replay: the worst run of each hard barrier, then the second worst of each, and so
    on, each run once, ``limit`` at most."""
    chosen: list[int] = []
    depth = 0
    while len(chosen) < limit and any(depth < len(w) for w in data.worst.values()):
        for b in data.hard:
            worst = data.worst[b]
            if depth < len(worst) and worst[depth]["run"] not in chosen and len(chosen) < limit:
                chosen.append(worst[depth]["run"])
        depth += 1
    return chosen


def write_replays(campaign: Campaign, data: ReportData, out: Path, runs: list[int], *, build_dir=None,
                  backend: str = "c") -> dict[int, tuple[str, str]]:
    """Write (or keep) the replay of each of ``runs``; returns, per run, ``("ok", relative path)`` or
    ``("error", why)`` (a run whose re-run or replay failed: the report says why instead of failing)."""
    from cogsym.campaign.runner import simulate_row
    from cogsym.view.replay import write_replay

    folder = out / REPLAY_DIR
    index_path = folder / "index.json"
    try:
        index = json.loads(index_path.read_text()) if index_path.is_file() else {}
    except (OSError, ValueError):
        index = {}
    by_run = {r["run"]: r for r in data.rows}
    result: dict[int, tuple[str, str]] = {}
    for run in runs:
        row, name = by_run[run], f"{REPLAY_DIR}/run{run}.html"
        if index.get(str(run)) == row["build"] and (out / name).is_file():
            result[run] = ("ok", name)
            continue
        try:
            tr = simulate_row(row, build_dir, backend)
            write_replay(tr, out / name, title=f"{campaign.name}, run {run}: {tr.meta['label']}")
        except Exception as exc:  # noqa: BLE001 - one replay that fails must not lose the report
            result[run] = ("error", f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
            continue
        index[str(run)] = row["build"]
        result[run] = ("ok", name)
    if index:
        write_text(index_path, json.dumps(index, indent=1, sort_keys=True) + "\n")
    return result


def _number(v: Any) -> float | None:
    """The value a column sorts by, or None for text."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, float, np.integer, np.floating)):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return None
    return None


def _td(v: Any) -> str:
    """One cell: its text as summary.md has it (:func:`cogsym.study.tables.cell`), a sort key for numbers."""
    if isinstance(v, str) and len(v) > 1 and v.startswith("`") and v.endswith("`"):
        return f"<td><code>{html.escape(v[1:-1])}</code></td>"
    num = _number(v)
    key = "" if num is None else f' data-v="{"NaN" if math.isnan(num) else repr(num)}"'
    text = v if isinstance(v, str) else cell(v)
    return f"<td{key}>{html.escape(text)}</td>"


def html_table(headers, rows, replays: list[str] | None = None) -> str:
    """A sortable table of ``rows`` under ``headers``; ``replays``: a first column of ready HTML cells."""
    head = ("<th>replay</th>" if replays is not None else "") + "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + (replays[i] if replays is not None else "") + "".join(_td(v) for v in row) + "</tr>"
                   for i, row in enumerate(rows))
    return f'<table class="sortable"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _figure(path: Path, alt: str) -> str:
    if not path.is_file():
        return f"<p>(figure {html.escape(path.name)} missing)</p>"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></figure>'


def report_page(campaign: Campaign, data: ReportData, out: Path, replays: dict[int, tuple[str, str]]) -> str:
    """report.html: see the module docstring."""
    tables = report_tables(data, out, table=lambda headers, rows: (list(headers), [list(r) for r in rows]))
    esc = html.escape
    n_err = sum(len(v) for v in data.errors.values())
    parts = [f"<p>{len(data.rows)} runs from <code>{esc(str(campaign.source))}</code> ({n_err} errors); models "
             f"{esc(', '.join(campaign.models))}; {len(campaign.points)} parameter point(s); builds "
             f"{esc(', '.join(data.builds) or 'none')}. Rows: <code>{esc(f'{out}/{RUNS}')}</code>. "
             "<a href=\"summary.md\">summary.md</a> says what each column means; click a column's head to "
             "sort by it.</p>",
             "<h2>Hard-barrier violations</h2>", f"<p>Hard barriers: {esc(', '.join(data.hard))}.</p>",
             html_table(*tables["points"])]
    if "envelope" in tables:
        parts += ["<h2>Inside the envelope</h2>", html_table(*tables["envelope"])]
    for key in data.keys:
        if f"group {' / '.join(key)}" in tables:
            parts += [f"<h3>{esc(key[0])}, {esc(key[1])}: per human family x method x tau_h_max</h3>",
                      html_table(*tables[f"group {' / '.join(key)}"])]
    parts += ["<h2>Distribution of min h</h2>", '<div class="figures">']
    parts += [_figure(out / "figures" / f"min_h_{b}.png", f"min h_{b}") for b in data.hard]
    parts += [_figure(out / "figures" / "violations.png", "runs violating"), "</div>", "<h2>The worst runs</h2>",
              f"<p>The replays of the {len([r for r in replays.values() if r[0] == 'ok'])} worst runs (re-run from "
              "their rows) open from the replay column; any other run's re-run command with <code>--view</code> "
              "writes its replay.</p>"]
    for b in data.hard:
        headers, rows = tables[f"worst {b}"]
        links = []
        for w in data.worst[b]:
            kind, what = replays.get(w["run"], ("none", ""))
            if kind == "ok":
                links.append(f'<td><a href="{esc(what)}">run {w["run"]}</a></td>')
            else:  # the command that writes it, in the cell's tooltip
                why = f"its replay failed ({what}); " if kind == "error" else ""
                links.append(f'<td title="{esc(why)}{esc(rerun_command(out, w["run"]))} --view">'
                             f'{"failed" if why else "--view"}</td>')
        parts += [f"<h3>min h_{esc(b)} (over samples and sub-steps)</h3>", html_table(headers, rows, links)]
    if data.errors:
        parts += ["<h2>Errors</h2>", "<ul>"] + [
            f"<li>{len(v)} x <code>{esc(k)}</code> (runs {esc(', '.join(map(str, v[:10])))}"
            f"{', ...' if len(v) > 10 else ''}); first: <code>{esc(rerun_command(out, v[0]))}</code></li>"
            for k, v in data.errors.items()] + ["</ul>"]
    if data.table2:
        parts += ["<h2>Distance to the paper's Table 2</h2>", html_table(*tables["table2"]),
                  f"<p>Closest: {esc(data.table2[0]['point'])} ({esc(data.table2[0]['model'])}), cogsym / paper:</p>",
                  html_table(*tables["table2 best"])]
    parts += ["<h2>Throughput</h2>", html_table(*tables["throughput"])]
    return fill_template("report.html", {"title": esc(f"Campaign {campaign.name}"), "body": "\n".join(parts),
                                         "script": template("sortable.js")})


def write_report_page(campaign: Campaign, data: ReportData, out: Path, *, build_dir=None, backend: str = "c",
                      replays: int = REPLAYS) -> list[Path]:
    """Write ``out/report.html`` and the replays of up to ``replays`` worst runs; returns the files."""
    written = write_replays(campaign, data, out, replay_runs(data, replays), build_dir=build_dir, backend=backend)
    page = write_text(out / "report.html", ascii_page(report_page(campaign, data, out, written)))
    return [page] + [out / what for kind, what in written.values() if kind == "ok"]
