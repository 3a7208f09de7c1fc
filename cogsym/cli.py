"""The ``cogsym`` command line.

    cogsym run                       the paper's study into results/ (no arguments needed)
    cogsym simulate --scenario S --method M [--tau-h-max X] [--seed N] [--human H] [--plant-config F]
                    [--out FILE] [--horizon N]
    cogsym compare [--human H] [--plant-config F]   CBF-QP against the MPC of (15), horizons 10, 20, 40
    cogsym rows                      print a model's rows at a sample state
    cogsym plot RUN.npz [--out DIR]  the figures of a run (simulate --plot writes them too)
    cogsym view RUN.npz [--out FILE.html]   the run's 3-D replay, one HTML file (simulate --view writes it too)
    cogsym params [--model M]        every parameter with its value, unit and rule, as TOML
    cogsym envelope [--tau-h-max X]  the human-torque bound up to which every step is feasible and every
                                     hard barrier holds (computed once per build), and what limits it
    cogsym campaign FILE.toml --out DIR [--workers N | --scheduler ADDRESS] [--retry-errors]
                                     many runs on Dask into DIR/runs.parquet, resumable; DIR/summary.md
    cogsym simulate --from-row DIR/runs.parquet:RUN   re-run one row of a campaign

Every command but ``campaign`` (whose file names its models) takes ``--model NAME`` (a registered model, default ``paper_2link``,
or ``package.module:function`` for a factory of your own), ``--config FILE.toml``
(any parameter; unknown keys are an error listing the valid ones), ``--build-dir``
and ``--backend {c,casadi}``. The model's factory turns the parameters given into
its own (``planar_3link`` sets its arm and obstacle), which the command then uses.

Exit codes (:mod:`cogsym.errors`): 0 done; 1 done with a "no" (incomplete, differs, invalid);
2 bad input; 3 the disk is full or lost a write; 130, 143, 129 stopped by SIGINT, SIGTERM, SIGHUP, every result
left whole (:mod:`cogsym.interrupts`).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import numpy as np

from cogsym.declare.params import Params, read_toml
from cogsym.declare.registry import DEFAULT_MODEL, MODELS, model_spec
from cogsym.commands import run_command
from cogsym.errors import CogsymError, ParameterError, require_extra
from cogsym.files import check_output_dir
from cogsym.interrupts import pause_point
from cogsym.sim.humans import HUMANS
from cogsym.sim.scenarios import SCENARIOS
from cogsym.sim.simulate import SIM_METHODS
from cogsym.study.metrics import hard_barrier_line, safety_verdict


def _params(args, **overrides) -> Params:
    """The model's parameters: ``--config`` (and ``overrides``) through the model's factory, which
    must not replace any of them with its own (model_spec refuses that, naming the value)."""
    tables = read_toml(args.config) if args.config else {}
    tables.pop("robot", None)  # the arm's own table (_urdf_model)
    for sec, values in overrides.items():
        mine = tables.get(sec, {})
        if not isinstance(mine, dict):
            raise ParameterError(f"--config {args.config}: [{sec}] must be a table of values, not {mine!r}")
        tables = tables | {sec: dict(mine) | dict(values)}
    spec = model_spec(args.model, overrides=tables)
    args.spec_of_params = spec  # what _load builds when asked for these parameters: not declared twice
    return spec.params


def _load(args, params):
    from cogsym.compile.builds import outcome
    from cogsym.compile.runtime import load

    spec = getattr(args, "spec_of_params", None)
    if spec is None or spec.params != params:
        spec = model_spec(args.model, params)
    loaded = load(spec, backend=args.backend, build_dir=args.build_dir)
    if loaded.build is not None:
        print(f"build {loaded.build.source.tag}: {outcome(loaded.build)}")
    return loaded


def _nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0 (checked before anything is built or written)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{v} is negative: expected an integer >= 0")
    return v


def _tau_h_max(text: str) -> float:
    """argparse type: a human-torque bound [N m] (finite, >= 0)."""
    from cogsym.declare.params import check_tau_h_max

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of N m") from None
    if (why := check_tau_h_max(v)) is not None:
        raise argparse.ArgumentTypeError(f"{text}: {why}")
    return v


def _pos_int(text: str) -> int:
    v = _nonneg_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v}: expected an integer >= 1")
    return v


def _envelope(args, loaded):
    """The model's envelope (``cogsym envelope``, computed once per build and kept beside it; its
    progress on stderr), and why there is none (None with --no-envelope or where none is searched)."""
    from cogsym.certify.envelope import envelope_for, why_no_envelope
    from cogsym.progress import Stages

    if args.no_envelope:
        return None, "no envelope was searched (--no-envelope)"
    reason = why_no_envelope(loaded)
    if reason is not None:
        return None, f"no envelope ({reason})"
    progress = Stages("envelope: ")
    env, _ = envelope_for(loaded, progress=progress)
    progress.close()
    return env, None


def _verdict_before(env, no_env: str | None, loaded, taus, method: str = "proposed", mass_scale=None) -> str:
    """The line before a closed loop: whether its human-torque bounds ``taus`` lie inside the envelope,
    what is then guaranteed, and, outside it, the bound that would be inside."""
    from cogsym.certify.envelope import inside_envelope
    from cogsym.declare.derive import two_digits_down

    if env is None:
        return f"verdict: nothing is guaranteed: {no_env}"
    params = loaded.params
    where = (f"link masses within +-{100 * params.uncertainty.masses_rel:g}%, dt = {params.sim.dt_s:g} s, "
             f"at every state the search visited; docs/theory/safety.md")
    checks = [(tau, *inside_envelope(env, params, tau, method, mass_scale, build=loaded.build.source.tag))
              for tau in taus]
    out = [(tau, why) for tau, inside, why in checks if not inside]
    bounds = " ".join(f"{tau:g}" for tau in taus)
    if not out:
        return (f"verdict: inside the envelope: tau_h_max = {bounds} N m <= {env.tau_h_max_guaranteed:g} N m: every "
                f"step feasible and every hard barrier >= 0 at the samples and between them ({where})")
    usable = env.valid and env.tau_h_max_guaranteed > 0
    hint = (f"; inside: --tau-h-max {two_digits_down(env.tau_h_max_guaranteed):g} or below" if usable
            else "; no bound is inside (cogsym envelope says why)")
    first = out[0][1]
    return (f"verdict: OUTSIDE the envelope, nothing is guaranteed: {first}"
            + (f" (and {len(out) - 1} more of the bounds {bounds})" if len(out) > 1 else "") + hint)


#: the run's safety counts, printed before its other metrics
SAFETY_METRICS = ("hard_violations", "hard_violations_substep", "obstacle_violations", "obstacle_violations_substep",
                  "min_h_obs", "min_h_obs_substep", "min_h_v", "min_h_v_substep", "fallback_steps", "margin_unmet")
#: the metrics taken per barrier (name_<barrier>), printed as their largest over the barriers
PER_BARRIER = ("max_slack", "mean_margin_sd", "mean_margin_unc")


def _metric_lines(met: dict, barriers) -> list[str]:
    """A run's metrics, its safety counts first and each per-barrier metric as one line: its largest
    value over the barriers and the barrier it is at."""
    per = {f"{family}_{b}" for family in PER_BARRIER for b in barriers}
    keys = [k for k in SAFETY_METRICS if k in met] + [k for k in met if k not in SAFETY_METRICS and k not in per]

    def line(key, v, note=""):
        return (f"  {key:<27} {v:.6g}" if isinstance(v, float) else f"  {key:<27} {v}") + note

    out = [line(k, met[k]) for k in keys]
    for family in PER_BARRIER:
        vals = {b: met[f"{family}_{b}"] for b in barriers if f"{family}_{b}" in met}
        if vals:
            top = max(vals, key=lambda b: vals[b])
            out.append(line(family, vals[top], f"  (the largest of {len(vals)} barriers', at {top})"))
    return out


def _verdict_after(tr, met: dict, strict: bool) -> int:
    """Print the line after a closed loop (every hard barrier held, or which went below zero, how far,
    in how many holds) and return the exit code: 1 with ``strict`` when one went below zero, else 0."""
    print(hard_barrier_line(tr))
    return 1 if strict and safety_verdict(met) == "violated" else 0


def _runs_verdict(total: int, bad: list[str], runs: str = "runs") -> str:
    """The line after many closed loops: every hard barrier held in all ``total`` ``runs``, or in which
    (``bad``, their labels) one went below zero, at a sample or between samples."""
    if not bad:
        return f"verdict: every hard barrier held in all {total} {runs} (at the samples and between them)"
    return f"verdict: HARD BARRIER VIOLATED in {len(bad)} of {total} {runs}: {', '.join(bad)}"


def _cmd_envelope(args) -> int:
    import json

    from cogsym.certify.envelope import envelope_for, inside_envelope
    from cogsym.progress import Stages

    params = _params(args)
    if args.json_out is not None:
        from cogsym.files import check_output_file

        check_output_file(args.json_out, "--json-out", (".json",), flag="--json-out")
    loaded = _load(args, params)
    progress = Stages()
    env, cached = envelope_for(loaded, progress=progress)
    progress.close()
    print(f"model {env.model} ({env.build}){', kept from an earlier search' if cached else ''}:")
    if not env.valid:
        rows = ("the hold rows" if params.safety.sampled_data_margin
                else "the paper's rows alone (safety.sampled_data_margin = false)")
        print("  no guarantee: " + ("the hold certificate checked no hold" if env.hold_checks == 0 else
                                    f"a checked hold took a row below 0: {rows} do not cover the hold there"))
    elif env.tau_h_max_guaranteed <= 0:
        print("  no guarantee: the step meets its rows at no bound above 0 at the state below")
    else:
        print(f"  tau_h_max guaranteed: {env.tau_h_max_guaranteed:g} N m at dt = {env.dt:g} s, link masses within "
              f"+-{100 * env.masses_rel:g}% of the model's")
    print(f"  limited by: {'; '.join(env.limited_by)}")
    for limit in (env.physical, env.sampled):
        if limit and limit["sentence"] not in env.limited_by:
            print(f"  {limit['sentence']}")
    w = env.witness
    print(f"  where: x = {np.round(w['x'], 4).tolist()}, alpha = {w['alpha']:.4g} (rows above it: {w['verdict_above']})")
    claim = f", margin's claim used up to {env.hold_ratio:.3g}" if np.isfinite(env.hold_ratio) else ""
    print(f"  searched: {env.states} states of the operating set; hold certificate: {env.hold_checks} holds, least "
          f"psi {env.hold_psi_min:.3g} (relative){claim}")
    if args.tau_h_max is not None:
        inside, why = inside_envelope(env, params, args.tau_h_max, "proposed")
        print(f"  tau_h_max = {args.tau_h_max:g} N m: {why}")
    if args.json_out is not None:
        from cogsym.files import write_text

        write_text(args.json_out, json.dumps(env.to_dict() | {"valid": env.valid}, indent=1) + "\n")
        print(f"wrote {args.json_out}")
    print(json.dumps(env.summary()))
    return 0 if env.valid else 1


def _cmd_run(args) -> int:
    from cogsym.study.paper import TABLE2_TAU, run_study

    check_output_dir(args.out)  # before anything is built
    params = _params(args)
    pause_point("build")
    loaded = _load(args, params)
    pause_point("envelope")
    env, no_env = _envelope(args, loaded)
    print(_verdict_before(env, no_env, loaded, tuple(sorted({params.safety.tau_h_max_Nm, *TABLE2_TAU}))))
    res = run_study(params, args.out, loaded=loaded, seed=args.seed, loop=args.loop, envelope=env)
    print(f"\nwrote {len(res.files)} files to {res.out_dir}/")
    print((res.out_dir / "metrics_disturbance.md").read_text())
    print((res.out_dir / "table2.md").read_text())
    print((res.out_dir / "claims.md").read_text())
    runs = {f"{sc}/{m}": r for sc, by_method in res.tables.items() for m, r in by_method.items()}
    runs |= {f"Table 2 at {tau:g} N m": r for tau, r in res.table2.items()}
    violated = {k for k, r in runs.items() if safety_verdict(r) == "violated"}
    guarded = [k for k in runs if not k.endswith("/no-cbf")]
    bad = [k for k in guarded if k in violated]
    print(_runs_verdict(len(guarded), bad, "CBF-QP runs") + f"; no-cbf, the unfiltered baseline, went below zero in "
          f"{len(violated) - len(bad)} of {len(runs) - len(guarded)}")
    return 1 if args.strict and bad else 0


def _cmd_simulate(args) -> int:
    from cogsym.sim.simulate import RunSpec, simulate
    from cogsym.sim.trajectory import check_path
    from cogsym.study.metrics import run_metrics
    from cogsym.progress import Progress

    if args.out is not None:
        check_path(args.out)  # before the run, not after it
        if args.view:
            _replay_path(args.out)
    if args.from_row is not None:
        return _simulate_row(args)
    params = _params(args, **({"mpc": {"horizon": args.horizon}} if args.horizon is not None else {}))
    run = RunSpec(args.scenario, args.method, args.tau_h_max, args.seed, human=args.human,
                  plant=args.plant)  # checked before the build
    loaded = _load(args, params)
    run, plant = _plant(args, loaded, run)
    env, no_env = _envelope(args, loaded)
    if run.tau_h_max is None:
        from cogsym.certify.envelope import default_tau_h_max

        run = dataclasses.replace(run, tau_h_max=default_tau_h_max(env, params))
    print(_verdict_before(env, no_env, loaded, (run.tau_h_max,), run.method, run.mass_scale), flush=True)
    n = int(round(params.sim.T_total_s / params.sim.dt_s))
    bar = Progress(n, rate=False)
    tr = simulate(loaded, None, run, loop="python" if plant else args.loop, plant=plant,
                  progress=bar.task(f"{args.scenario}/{args.method}"), envelope=env)
    bar.close()
    print(f"{tr.meta['loop']} loop: {tr.meta['loop_wall_s'] * 1e3:.1f} ms")
    path = tr.write(args.out or Path(f"{dataclasses.replace(run, tau_h_max=tr.meta['tau_h_max_Nm']).label()}.npz"),
                    full=args.full_file)
    met = run_metrics(tr)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    if "mpc_obstacle_margin_m" in tr.meta:
        print(f"  MPC: {tr.meta['mpc_solver']}, N = {tr.meta['mpc_horizon']}, obstacle tightened by "
              f"{tr.meta['mpc_obstacle_margin_m'] * 1e3:.2f} mm, oracle {tr.meta['mpc_build']} "
              f"({'reused' if tr.meta['mpc_build_reused'] else 'compiled'}, {tr.meta['mpc_build_s']:.1f} s)")
    st = tr["solve_time_s"]
    if np.all(np.isfinite(st)) and np.any(st > 0):
        print(f"  solve time per step: median {np.median(st) * 1e6:.1f} us, p99 {np.percentile(st, 99) * 1e6:.1f} us, "
              f"max {np.max(st) * 1e6:.1f} us")
    for line in _metric_lines(met, tr.meta["barriers"]):
        print(line)
    if args.plot:
        _plot(tr, path.parent, path.stem)
    if args.view:
        _view(tr, _replay_path(path))
    return _verdict_after(tr, met, args.strict)


def _replay_path(run: Path) -> Path:
    """Where ``--view`` writes a run's replay: beside it, as ``<run>.html`` (checked before the run)."""
    from cogsym.view.replay import check_html_path

    return check_html_path(Path(run).with_suffix(".html"))


def _view(tr, out: Path) -> None:
    from cogsym.files import size_text
    from cogsym.view.replay import write_replay

    replay = write_replay(tr, out)
    print(f"wrote {replay.path} ({size_text(replay.size)}, {replay.frames} frames of {len(tr['t'])} samples; "
          "open it in a browser)")
    for note in replay.notes:
        print(f"  note: {note}")


def _cmd_view(args) -> int:
    from cogsym.sim.trajectory import read
    from cogsym.view.replay import check_html_path

    out = check_html_path(args.out if args.out is not None else Path(args.run).with_suffix(".html"))
    _view(read(args.run), out)
    return 0


def _plot(tr, out: Path, stem: str | None = None) -> None:
    from cogsym.study.figures import run_figures

    for f in run_figures(tr, out, stem):
        print(f"wrote {f}")


def _cmd_plot(args) -> int:
    from cogsym.sim.trajectory import read

    for path in args.runs:
        tr = read(path)
        _plot(tr, args.out if args.out is not None else Path(path).parent, Path(path).stem)
    return 0


def _cmd_describe(args) -> int:
    from cogsym.declare.registry import describe_model

    print(describe_model(args.model, _params(args)), end="")
    return 0


def _cmd_params(args) -> int:
    params = _params(args)
    print(f"# every parameter of model {args.model}" + (f" with {args.config}" if args.config else "") +
          ": its value, what it means, its unit and rule.\n# Save as FILE.toml, keep what you change and "
          "pass --config FILE.toml.")
    print(params.to_toml(), end="")
    return 0


#: simulate's options that a --from-row row gives instead (option -> its default)
_ROW_GIVES = {"scenario": "disturbance", "method": "proposed", "horizon": None, "tau_h_max": None, "seed": 0,
              "human": "sine", "plant_config": None, "model": DEFAULT_MODEL, "config": None, "loop": "auto"}


def _simulate_row(args) -> int:
    """``simulate --from-row DIR/runs.parquet:RUN``: the row's run again, and whether it matches the row."""
    require_extra("campaign", "cogsym simulate --from-row")
    from cogsym.campaign.runner import outcomes, rerun_label, simulate_row
    from cogsym.campaign.store import read_row

    given = [f"--{k.replace('_', '-')}" for k, v in _ROW_GIVES.items() if getattr(args, k) != v]
    if given:
        raise CogsymError(f"--from-row gives the run's {', '.join(given)}: drop {'them' if len(given) > 1 else 'it'}")
    row = read_row(args.from_row)
    print(f"row {row['run']} of {args.from_row.rpartition(':')[0]}: {row['model']}, {row['point']}, {row['scenario']}, "
          f"{row['method']}, human {row['human']}, tau_h_max {row['tau_h_max']:g}, seed {row['seed']}, masses "
          + ("as the model" if row["mass_scale"] is None else " x ".join(f"{v:.4f}" for v in row["mass_scale"])))
    tr = simulate_row(row, args.build_dir, args.backend)
    path = tr.write(args.out or Path(f"{rerun_label(row)}.npz"))
    print(f"{tr.meta['loop']} loop: {tr.meta['loop_wall_s'] * 1e3:.1f} ms; wrote {path}")
    if args.view:
        _view(tr, _replay_path(path))
    print(hard_barrier_line(tr))
    now = outcomes(tr)
    if row["error"]:
        print(f"the row recorded an error ({row['error']}); this time the run finished")
        return 0
    diff = [k for k, v in now.items() if k in row and not _same(v, row[k])]
    for k, v in now.items():
        print(f"  {k:<22} {v:.6g}" if isinstance(v, float) else f"  {k:<22} {v}")
    if diff:
        print("differs from the row in " + ", ".join(f"{k} ({row[k]!r} then, {now[k]!r} now)" for k in diff)
              + (": the build differs" if "build" in diff else ""))
        return 1
    print(f"matches the row ({len(now)} outcome columns)")
    return 0


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (np.isnan(a) and np.isnan(b))
    return a == b


def _cmd_campaign(args) -> int:
    require_extra("campaign", "cogsym campaign")
    from cogsym.campaign.engine import run_campaign
    from cogsym.campaign.spec import load_campaign
    from cogsym.declare.params import read_toml

    if args.verify is not None:
        return _verify_campaign(args)
    if args.file is None or args.out is None:
        raise CogsymError("cogsym campaign needs the campaign file and --out DIR (or --verify DIR to check a finished "
                          "campaign)")
    if args.workers is not None and args.scheduler is not None:
        raise CogsymError("give --workers (a LocalCluster of this machine) or --scheduler (an existing cluster), not both")
    check_output_dir(args.out)
    campaign = load_campaign(args.file, read_toml(args.config) if args.config else {})  # every check, before any run
    session = run_campaign(campaign, args.out, workers=args.workers, scheduler=args.scheduler,
                           build_dir=args.build_dir, backend=args.backend, retry_errors=args.retry_errors,
                           yes=args.yes, config=str(args.config.resolve()) if args.config else None)
    if session.skipped == session.total:
        print(f"nothing to run: all {session.total} runs are in {args.out}/runs.parquet (the report is rewritten)")
    else:
        print(f"ran {session.ran} runs in {session.wall_s:.1f} s ({session.runs_per_s:.1f} runs/s), "
              f"{session.errors} errors")
    if not session.complete:
        print(f"incomplete: run the same command again to run the rest into {args.out}/")
        return 1
    print((Path(args.out) / "summary.md").read_text().split("\n### ")[0])
    print(f"report: {args.out}/summary.md, {args.out}/figures/, {args.out}/report.html (its worst runs' replays in "
          f"{args.out}/replays/)")
    line, bad = _campaign_verdict(Path(args.out))
    print(line)
    return 1 if args.strict and bad else 0


def _campaign_verdict(out: Path) -> tuple[str, int]:
    """A campaign's last line: in how many of its runs a hard barrier went below zero (at a sample or
    between samples), how many of those lay inside their envelope (where the guarantee claims none) and
    how many are the unfiltered no-cbf baseline; and the violating runs that are not no-cbf's."""
    import pyarrow.parquet as pq

    from cogsym.campaign.layout import RUNS

    t = pq.read_table(out / RUNS, columns=["run", "method", "error", "violating_samples", "violating_substeps",
                                           "inside_envelope"]).to_pylist()
    done = [r for r in t if not r["error"]]
    bad = [r for r in done if (r["violating_samples"] or 0) > 0 or (r["violating_substeps"] or 0) > 0]
    guarded = [r for r in bad if r["method"] != "no-cbf"]
    inside = [r for r in bad if r["inside_envelope"]]
    if not bad:
        return _runs_verdict(len(done), []), 0
    return (f"verdict: HARD BARRIER VIOLATED in {len(bad)} of {len(done)} runs: {len(inside)} of them inside their "
            f"envelope, {len(bad) - len(guarded)} no-cbf (the unfiltered baseline); the first: run "
            f"{(guarded or bad)[0]['run']} (cogsym simulate --from-row {out / RUNS}:{(guarded or bad)[0]['run']})",
            len(guarded))


def _verify_campaign(args) -> int:
    """``cogsym campaign --verify DIR``: every check of the store, and exit 1 if one fails."""
    from cogsym.campaign.store import verify_store

    if args.file is not None or args.out is not None:
        raise CogsymError("--verify DIR checks a finished campaign: give no campaign file and no --out")
    found = verify_store(args.verify)
    for p in found.problems:
        print(f"  {p}")
    if found.problems:
        print(f"{args.verify}: {len(found.problems)} problem{'s' * (len(found.problems) > 1)} found")
        return 1
    print(f"{args.verify}: every part is whole and of this campaign, every row's spec is its own, and the store "
          f"holds exactly the campaign's {found.runs} runs"
          + (f"; {found.errors} of them recorded an error (--retry-errors runs them again)" if found.errors else ""))
    return 0


def _plant(args, loaded, run):
    """``--plant-config``: (run with the plant's mass scale, None) or (run, a plant of its own)."""
    if args.plant_config is None:
        return run, None
    import dataclasses as dc

    from cogsym.sim.plants import plant_from_config

    scale, plant = plant_from_config(loaded, args.plant_config, lambda p: model_spec(args.model, p),
                                     backend=getattr(args, "backend", "c"), build_dir=args.build_dir)
    if plant is not None and args.loop == "compiled":
        raise CogsymError(f"--plant-config {args.plant_config} changes more than the masses, so the plant is a model "
                          "of its own, which runs in the Python loop (--loop python)")
    print(f"plant: {args.plant_config} (" + (f"link masses x {', '.join(f'{v:g}' for v in scale)})"
                                              if scale else "a model of its own)" if plant else "as the model)"))
    return dc.replace(run, mass_scale=scale), plant


def _cmd_compare(args) -> int:
    from cogsym.study.compare import run_compare

    check_output_dir(args.out)  # before anything is built
    res = run_compare(_params(args), args.out, model=args.model, horizons=tuple(args.horizons), seed=args.seed,
                      build_dir=args.build_dir, human=args.human, plant_config=args.plant_config)
    print((Path(args.out) / "compare.md").read_text())
    print(f"wrote {len(res['files'])} files to {args.out}/")
    bad = [f"{r['scenario']}/{r['method']}" for r in res["rows"] if r["safety"] == "violated"]
    print(_runs_verdict(len(res["rows"]), bad))
    return 1 if args.strict and bad else 0


def _cmd_rows(args) -> int:
    params = _params(args)
    loaded = _load(args, params)
    n = loaded.model.system.n
    x = np.concatenate([np.linspace(0.3, 0.5, n), np.linspace(0.1, -0.2, n), [0.8, 0.7]])
    out = loaded["rows"](x=x, alpha=0.4, c_task=0.0, f_int=0.0, tau_h_max=params.safety.tau_h_max_Nm)
    np.set_printoptions(precision=5, suppress=True)
    print(f"rows a(x) u <= b(x) of model {loaded.model.name} at x = {x}, alpha = 0.4:")
    for i, name in enumerate(loaded.model.barrier_names):
        print(f"  {name:>5}: a = {out['A'][i]}, b = {out['b'][i]: .5f}, delta = {out['delta'][i]:.5f}, h = {out['h'][i]: .5f}")
    return 0


def _human_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--human", choices=HUMANS, default="sine",
                   help="the human-torque family (cogsym.sim.humans; default sine, the paper's)")
    p.add_argument("--plant-config", type=Path, default=None,
                   help="TOML with an [arm] table: the simulated arm's values where they differ from the "
                        "controller's model (masses, lengths, mass model)")


def _loop_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loop", choices=("auto", "compiled", "python"), default="auto",
                   help="closed loop in generated C, or the Python/clarabel reference (default auto: compiled when available)")


def _urdf_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--urdf", type=Path, default=None, metavar="FILE",
                   help="any fixed-base arm from its URDF alone: every choice cogsym needs is derived (cogsym describe)")
    p.add_argument("--end-effector", default=None, metavar="FRAME",
                   help="with --urdf: the end-effector link (default: the leaf link reached through the most joints)")
    p.add_argument("--base", default=None, metavar="FRAME", help="with --urdf: the base link (default: the root link)")


def _urdf_model(args) -> None:
    """``--urdf FILE [--end-effector F] [--base F]`` and a ``--config`` file's ``[robot]`` table (the
    options win) become ``args.model`` (:func:`cogsym.declare.registry.urdf_model_name`)."""
    from cogsym.declare.derive import DERIVED
    from cogsym.declare.registry import urdf_model_name

    config = getattr(args, "config", None)
    table = dict(read_toml(config).get("robot", {})) if config else {}
    if not isinstance(table, dict):
        raise ParameterError(f"--config {config}: [robot] must be a table (urdf = ..., end_effector = ...)")
    for key, value in (("urdf", args.urdf), ("end_effector", args.end_effector), ("base", args.base)):
        if value is not None:
            table[key] = str(value)
    if not table:
        return
    if "urdf" not in table:
        raise ParameterError("--end-effector and --base go with --urdf FILE (or urdf = ... in a --config's [robot] table)")
    if args.model != DEFAULT_MODEL:
        raise ParameterError(f"--model {args.model} and --urdf {table['urdf']}: give one model")
    tables = read_toml(config) if config else {}
    for sec, keys in DERIVED.items():  # the --config's values of what would be derived: the arm's own
        mine = {k: v for k, v in tables.get(sec, {}).items() if k in keys} if isinstance(tables.get(sec), dict) else {}
        if mine:
            table.setdefault("params", {}).setdefault(sec, {}).update(mine)
    args.model = urdf_model_name(table)


def _common(p: argparse.ArgumentParser, backend: bool = True, envelope: bool = False,
            loops: bool = False) -> None:
    p.add_argument("--model", default=DEFAULT_MODEL,
                   help=f"a registered model ({', '.join(MODELS)}), path/file.py:function or package.module:function "
                        f"(default {DEFAULT_MODEL})")
    p.add_argument("--config", type=Path, help="TOML file overriding any parameter (and a [robot] table: the arm's URDF "
                                                   "and any of its derived choices, see cogsym describe)")
    _urdf_options(p)
    p.add_argument("--build-dir", type=Path, default=None,
                   help="where builds live (default: generated/ in a cogsym checkout, else the user cache; $COGSYM_BUILD_DIR)")
    if envelope or loops:
        p.add_argument("--strict", action="store_true",
                       help="exit 1 when a hard barrier went below zero (at a sample or between samples)")
    if envelope:
        p.add_argument("--no-envelope", action="store_true",
                       help="skip the envelope (cogsym envelope): no warning, no inside_envelope in the output")
    if backend:
        p.add_argument("--backend", choices=("c", "casadi"), default="c", help="compiled C (default) or CasADi-interpreted")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cogsym", description="Robust CBF shared control with attention and trust in the loop.",
                                 epilog="exit codes: 0 done; 1 done with a no (a failed check, an incomplete campaign, "
                                        "a re-run that differs); 2 bad input; 3 the disk is full or lost a write; 130, 143, 129 stopped by "
                                        "SIGINT, SIGTERM, SIGHUP (every result left whole)")
    ap.add_argument("-v", "--verbose", action="store_true", help="log build decisions")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="reproduce the paper's study (both scenarios, three methods, Table 2) into results/")
    run.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results/)")
    run.add_argument("--seed", type=_nonneg_int, default=0, help="seed of the human torque (default 0)")
    _common(run, envelope=True)
    _loop_option(run)
    run.set_defaults(func=_cmd_run)
    sim = sub.add_parser("simulate", help="run one scenario with one method and write its trajectory")
    sim.add_argument("--scenario", choices=SCENARIOS, default="disturbance")
    sim.add_argument("--method", choices=SIM_METHODS, default="proposed")
    sim.add_argument("--horizon", type=_pos_int, default=None, help="MPC horizon N (method mpc; default mpc.horizon)")
    sim.add_argument("--tau-h-max", type=float, default=None, help="human torque bound [N m] (default: safety.tau_h_max_Nm)")
    sim.add_argument("--seed", type=_nonneg_int, default=0)
    _human_options(sim)
    sim.add_argument("--plant", choices=("model", "mujoco"), default="model",
                   help="what integrates the arm: the model's own dynamics (default) or MuJoCo's, loaded from "
                        "the model's URDF (models from a URDF, e.g. --model panda; either loop, the compiled one "
                        "through MuJoCo's C API)")
    sim.add_argument("--out", type=Path, help="trajectory file, .npz or .csv (default: <label>.npz)")
    sim.add_argument("--full-file", action="store_true",
                     help="keep every array of the run in the .npz as computed (float64, the step's QP data too), "
                          "to re-run its steps from the file to the last digit; by default the file is float32 "
                          "without the QP data (cogsym.sim.trajectory)")
    sim.add_argument("--plot", action="store_true",
                     help="also write the run's figures (cogsym plot) beside the trajectory")
    sim.add_argument("--view", action="store_true",
                     help="also write the run's 3-D replay (cogsym view) beside the trajectory, as <out>.html")
    sim.add_argument("--from-row", metavar="DIR/runs.parquet:RUN", default=None,
                     help="re-run row RUN of a campaign (its model, parameters, run and plant) and compare")
    _common(sim, envelope=True)
    _loop_option(sim)
    sim.set_defaults(func=_cmd_simulate)
    cmp_ = sub.add_parser("compare", help="CBF-QP against the MPC of (15) on both scenarios: table and figures")
    cmp_.add_argument("--out", type=Path, default=Path("results"), help="output directory (default: results/)")
    cmp_.add_argument("--horizons", type=_pos_int, nargs="+", default=[10, 20, 40], help="MPC horizons (default 10 20 40)")
    cmp_.add_argument("--seed", type=_nonneg_int, default=0)
    _human_options(cmp_)
    _common(cmp_, backend=False, loops=True)
    cmp_.set_defaults(func=_cmd_compare)
    camp = sub.add_parser("campaign", help="many runs (a TOML product) on Dask into DIR/runs.parquet, with a report")
    camp.add_argument("file", type=Path, metavar="CAMPAIGN.toml", nargs="?",
                      help="the campaign (examples/campaigns/*.toml)")
    camp.add_argument("--out", type=Path, help="campaign directory (rerun to resume)")
    camp.add_argument("--verify", type=Path, metavar="DIR", default=None,
                      help="check the finished campaign in DIR end to end (every part whole and of this campaign, "
                           "every row its run's); exit 1 if a check fails")
    camp.add_argument("--yes", action="store_true",
                      help="run a campaign larger than campaign.max_runs (its size is printed first)")
    camp.add_argument("--config", type=Path, help="TOML file of base parameters (the campaign's sweep overrides it)")
    camp.add_argument("--workers", type=_nonneg_int, default=None,
                      help="LocalCluster worker processes (default: one per core; 0: this process, no Dask)")
    camp.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster at ADDRESS "
                      "(tcp://host:8786) instead of a LocalCluster; its workers need cogsym installed")
    camp.add_argument("--retry-errors", action="store_true", help="run the rows that recorded an error again")
    camp.add_argument("--strict", action="store_true",
                      help="exit 1 when a hard barrier went below zero in a run of a method other than no-cbf")
    camp.add_argument("--build-dir", type=Path, default=None,
                   help="where builds live (default: generated/ in a cogsym checkout, else the user cache; $COGSYM_BUILD_DIR)")
    camp.add_argument("--backend", choices=("c", "casadi"), default="c", help="compiled C (default) or CasADi-interpreted")
    camp.set_defaults(func=_cmd_campaign)
    env = sub.add_parser("envelope", help="the largest human-torque bound at which every step is feasible and every "
                         "hard barrier holds (a search of the operating set), and what limits it")
    env.add_argument("--tau-h-max", type=_tau_h_max, default=None, help="also say whether this bound [N m] is inside")
    env.add_argument("--json-out", type=Path, default=None, help="write the whole result (witness included) as JSON")
    _common(env, backend=False)
    env.set_defaults(func=_cmd_envelope, backend="c")
    plot = sub.add_parser("plot", help="figures of runs (barriers, authority, torques, human torque, path) as PNGs")
    plot.add_argument("runs", type=Path, nargs="+", metavar="RUN.npz", help="trajectory files (.npz or .csv)")
    plot.add_argument("--out", type=Path, default=None, help="directory of the figures (default: beside each run)")
    plot.set_defaults(func=_cmd_plot)
    view = sub.add_parser("view", help="a run's 3-D replay (the arm, its barriers and authority over time) as one "
                          "HTML file that any browser opens from disk")
    view.add_argument("run", type=Path, metavar="RUN.npz", help="a trajectory file (.npz or .csv)")
    view.add_argument("--out", type=Path, default=None, help="the replay file (default: RUN.html beside the run)")
    view.set_defaults(func=_cmd_view)
    prm = sub.add_parser("params", help="print every parameter of a model with its value, unit and rule, as TOML")
    prm.add_argument("--model", default=DEFAULT_MODEL, help=f"a registered model ({', '.join(MODELS)}) or a factory "
                     f"(default {DEFAULT_MODEL})")
    prm.add_argument("--config", type=Path, help="TOML file overriding any parameter")
    _urdf_options(prm)
    prm.set_defaults(func=_cmd_params)
    desc = sub.add_parser("describe", help="every choice of a model from a URDF (derived or given) and how it was "
                          "found, as TOML to copy into a --config and change")
    _common(desc, backend=False)
    desc.set_defaults(func=_cmd_describe)
    rows = sub.add_parser("rows", help="print a model's HOCBF rows at a sample state")
    _common(rows)
    rows.set_defaults(func=_cmd_rows)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")

    def body() -> int:
        if hasattr(args, "urdf"):
            _urdf_model(args)
        return args.func(args)

    return run_command("cogsym", body, where=lambda: _where_results_are(args), out=getattr(args, "out", None))


def _where_results_are(args) -> str:
    """What an interrupted command adds to "interrupted": where its results are."""
    out = getattr(args, "out", None)
    if args.command in ("run", "compare"):
        return (f"; results are moved into {out}/ only when complete, so it holds the last complete run (its "
                "summary lists every file)")
    if args.command == "campaign":
        return f"; every finished run is in {out}/runs.parquet: run the same command again to run the rest"
    return ""


if __name__ == "__main__":
    sys.exit(main())
