"""Running a campaign into ``DIR``: resumable, in one process or on Dask.

:func:`run_campaign` lists the campaign's runs, skips those already in
``DIR/runs.parquet`` (:mod:`cogsym.campaign.store`), checks the envelope of each build with runs
to run once (:func:`check_envelopes`) to say first which runs lie inside it (:func:`envelope_verdict`),
cuts the runs left into batches of runs that share a build, and runs them with
:func:`cogsym.campaign.runner.run_batch`:

- ``workers=0``: in this process, one batch after another (the plain loop);
- otherwise on Dask: a ``distributed.LocalCluster`` of ``workers`` single-threaded
  worker processes (default: one per core), or the existing cluster at ``scheduler``.

Each finished batch is written as its own part at once, so an interrupt (Ctrl-C, a
killed client, a lost worker or node) loses only runs that had not finished; running the
same command again runs only what is missing. Dask reschedules the batch of a worker that
died (up to its ``distributed.scheduler.allowed-failures``); a batch that still kills its
workers is split into single runs, and a run that kills its worker on its own is recorded
as an error row. A finished campaign gets its parts compacted and its report
(:mod:`cogsym.campaign.report`).

``DIR/campaign.json`` records the campaign (its identity, a digest of every run's spec)
and each session's throughput; a different campaign is refused in the same ``DIR``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import math
import os
import re
import secrets
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cogsym.campaign.runner import envelope_checks, run_batch
from cogsym.campaign.spec import MAX_RUNS, Campaign, build_key, load_campaign
from cogsym.campaign.store import RunStore, schema
from cogsym.compile.builds import default_build_dir
from cogsym.errors import CogsymError, DiskFullError, ParameterError
from cogsym.campaign.layout import LOCK, RECORD, RUN_TIMES
from cogsym.files import check_output_dir, free_bytes, locked, size_text, write_text
from cogsym.progress import Progress

#: a batch is at most this many runs (a few seconds of work in the compiled loop), so a
#: kill loses little and the progress bar moves
MAX_BATCH = 100
#: and there are at least this many batches per worker, so that the workers stay busy to the end
BATCHES_PER_WORKER = 8
#: the kinds of reason the first line gives for the runs outside their envelope (the rest are counted)
VERDICT_REASONS = 3
#: the bytes a row's text outcomes (loop, build, error) take at most in the disk estimate
OUTCOME_TEXT_BYTES = 128


@dataclass
class Session:
    """What one invocation did: runs already there, runs it ran, errors among them, its wall time, and
    its first line (:func:`envelope_verdict`: which runs lie inside their envelope)."""

    workers: str
    total: int
    skipped: int
    ran: int = 0
    errors: int = 0
    wall_s: float = 0.0
    complete: bool = False
    verdict: str = ""

    @property
    def runs_per_s(self) -> float:
        return self.ran / self.wall_s if self.wall_s > 0 else math.nan

    def record(self) -> dict[str, Any]:
        return {"workers": self.workers, "total": self.total, "skipped": self.skipped, "ran": self.ran,
                "errors": self.errors, "wall_s": round(self.wall_s, 3), "runs_per_s": round(self.runs_per_s, 3),
                "complete": self.complete, "finished": time.strftime("%Y-%m-%d %H:%M:%S")}


def default_workers() -> int:
    """One worker per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def by_point(specs: list[dict]) -> list[list[dict]]:
    """``specs`` grouped by model and parameter point (one build and one set of run-time settings), in
    the order each group first appears."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in specs:
        groups[(s["model"], s["params"])].append(s)
    return list(groups.values())


def batches_of(specs: list[dict], workers: int, batch_size: int | None = None) -> list[list[dict]]:
    """``specs`` cut into batches of one build each (see :data:`MAX_BATCH`)."""
    size = batch_length(len(specs), workers, batch_size)
    return [group[i : i + size] for group in by_point(specs) for i in range(0, len(group), size)]


def batch_length(runs: int, workers: int, batch_size: int | None = None) -> int:
    """The runs per batch of ``runs`` on ``workers`` (``batch_size`` if given; see :data:`MAX_BATCH`)."""
    return batch_size or max(1, min(MAX_BATCH, math.ceil(runs / (max(1, workers) * BATCHES_PER_WORKER))))


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """One campaign process per directory (the lock dies with its process)."""
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(locked(out / LOCK, wait=False))
        except BlockingIOError:
            raise ParameterError(f"another cogsym campaign is writing into {out}: wait for it, or use another "
                                 "--out") from None
        yield


def _read_record(out: Path) -> dict | None:
    """``out/campaign.json`` (None if there is none); unreadable is a ParameterError."""
    path = out / RECORD
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ParameterError(f"{path} cannot be read ({exc}): use another --out, or remove the directory") from None


def _flat(base: dict) -> dict[str, Any]:
    return {f"{sec}.{k}": v for sec, values in (base or {}).items() for k, v in values.items()}


def _check_record(out: Path, rec: dict | None, campaign: Campaign, identity: str, store: RunStore) -> dict:
    """The record of the campaign in ``out`` (a new one if there is none), unless ``out`` holds
    another campaign: a ParameterError then, naming the base parameters that differ when they do
    and the finished runs of ``store`` that removing ``out`` would lose."""
    if rec is None:
        if (out / "runs.parquet").exists():
            raise ParameterError(f"{out}/runs.parquet exists without {RECORD}: it is not a campaign cogsym can "
                                 "resume; use another --out, or remove the directory")
        return {"sessions": []}
    if rec.get("identity") == identity:
        return rec
    try:
        done = f"its {len(store.read(['run']))} finished runs"
    except CogsymError:
        done = "its finished runs"
    keep = f"use another --out (removing {out} would delete {done})"
    if "base" in rec and rec.get("source") == str(campaign.source) and rec["base"] != campaign.base:
        then, now = _flat(rec["base"]), _flat(campaign.base)
        diff = [f"{k} ({json.dumps(then[k]) if k in then else 'not given'} in {out}, "
                f"{json.dumps(now[k]) if k in now else 'not given'} now)"
                for k in sorted(set(then) | set(now)) if then.get(k, ...) != now.get(k, ...)]
        raise ParameterError(
            f"{out} holds campaign {rec.get('name')!r} run with other base parameters (--config): {'; '.join(diff)}. "
            + (f"To resume it, pass the --config it was started with, {rec['config']}" if rec.get("config") else
               "To resume it, run it without --config, as it was started") + f"; or {keep}")
    raise ParameterError(
        f"{out} holds another campaign ({rec.get('name')!r} from {rec.get('source')}, {rec.get('runs')} runs, "
        f"identity {rec.get('identity')}); this one ({campaign.name!r}, {campaign.size} runs, identity "
        f"{identity}) would mix rows with it: {keep}")


def estimate(campaign: Campaign, rec: dict | None, free_bytes: int | None, workers: int | None,
             run_times: dict[str, list[float]] | None = None, backend: str = "c") -> list[str]:
    """Lines that say, before anything starts, what ``campaign`` will take:

    - its runs;
    - the time: each build's mean time per run as earlier campaigns on this machine measured it
      (``run_times``: :func:`read_run_times`, by :func:`run_times_key`), for the runs of each build,
      shared over the ``workers`` (None: a cluster of unknown size, so the work in all); else at the
      rate of this directory's last session (``rec``);
    - the disk its rows need: a part's own size (a one-row part, written to memory) per batch,
      plus each row as Arrow holds it uncompressed (its outcomes null, whose fixed-width buffers
      count all the same, and :data:`OUTCOME_TEXT_BYTES` of text), plus the rows once more while
      they are compacted."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = campaign.size
    lines = [f"{n} runs ({' x '.join(str(k) for k in campaign.shape)}"
             + (f", a sample of {n} of {campaign.product_size}" if campaign.samples is not None else "") + ")"]
    rates = [s["runs_per_s"] for s in (rec or {}).get("sessions", []) if s.get("ran") and s.get("runs_per_s")]
    runs_of = _runs_per_build(campaign)
    times = {b: (run_times or {}).get(run_times_key(campaign.builds[b].key, backend, campaign.engine))
             for b in runs_of}
    missing = sum(1 for t in times.values() if t is None)
    if runs_of and not missing:
        work = sum(runs_of[b] * total / count for b, (total, count) in times.items())
        measured = f"at {work / n * 1e3:.0f} ms per run, as earlier campaigns on this machine measured these builds " \
                   f"({sum(c for _, c in times.values()):.0f} runs; building and starting the workers not counted)"
        lines.append(f"time: about {_duration(work)} of work in all (the cluster's workers share it) {measured}"
                     if workers is None else
                     f"time: about {_duration(work / max(1, workers))} on {max(1, workers)} worker"
                     f"{'s' * (workers > 1)} {measured}")
    elif rates:
        lines.append(f"time: about {_duration(n / rates[-1])} for all {n} at the {rates[-1]:.1f} runs/s of this "
                     "directory's last session")
    else:
        lines.append(f"time: not measured yet for {missing} of its {len(runs_of)} builds (the progress bar shows the "
                     "rate and the time left once runs finish)")
    sample = pa.Table.from_pylist(campaign.runs(limit=50), schema=schema(campaign.barriers))
    sink = pa.BufferOutputStream()
    pq.write_table(sample.slice(0, 1), sink, compression="zstd")
    parts = math.ceil(n / batch_length(n, workers or default_workers(), campaign.batch_size))
    rows = n * (sample.nbytes / sample.num_rows + OUTCOME_TEXT_BYTES)
    need = parts * sink.getvalue().size + rows
    lines.append(f"disk: about {size_text(need)} for the rows in {parts} parts, {size_text(need + rows)} while they "
                 "are compacted" + ("" if free_bytes is None else f" ({size_text(free_bytes)} free)"
                                    + (": NOT ENOUGH, free some space first" if need + rows > free_bytes else "")))
    return lines


def _runs_per_build(campaign: Campaign) -> dict[int, int]:
    """How many of the campaign's runs each build (its index in ``campaign.builds``) has: the model
    and the parameter point lead the product, so a build's runs are one block of it. A sample
    larger than :data:`~cogsym.campaign.spec.MAX_RUNS` is taken as spread evenly (not drawn)."""
    per_build = campaign.product_size // len(campaign.builds)
    if campaign.samples is None or campaign.samples > MAX_RUNS:
        return {b: campaign.size // len(campaign.builds) or 1 for b in range(len(campaign.builds))}
    return dict(Counter(int(i) // per_build for i in campaign.indices()))


def run_times_key(build: str, backend: str, engine: str) -> str:
    """The key of a build's run times: its :attr:`~cogsym.campaign.spec.Build.key`, the backend
    and the plant's engine (each changes the time of a run)."""
    return f"{build}|{backend}|{engine}"


def _load_run_times(path: Path) -> dict[str, list[float]] | None:
    """The entries of ``path`` that are run times (a finite total >= 0 s over > 0 runs); {} if there
    is no file, None if it cannot be read (so that it is not written over)."""
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError):
        return None
    out = {}
    for key, value in (data.items() if isinstance(data, dict) else ()):
        try:
            total, count = float(value[0]), float(value[1])
        except (TypeError, ValueError, IndexError, KeyError):
            continue
        if math.isfinite(total) and total >= 0 and math.isfinite(count) and count > 0:
            out[str(key)] = [total, count]
    return out


def read_run_times(build_dir: str | Path) -> dict[str, list[float]]:
    """The time per run that campaigns measured on this machine, by :func:`run_times_key` ->
    [seconds in all, runs], kept in the build directory (:data:`RUN_TIMES`); a run's time is its
    simulation's (``wall_s``), its build's load not counted. Entries that are not run times are
    left out; nothing if there is no file or it cannot be read."""
    return _load_run_times(Path(build_dir) / RUN_TIMES) or {}


def _add_run_times(build_dir: str | Path, times: dict[str, list[float]]) -> None:
    """Add this session's run times to :data:`RUN_TIMES` (best effort: an estimate is never a reason
    to fail a campaign, and a file that cannot be read is left as it is)."""
    if not times:
        return
    path = Path(build_dir) / RUN_TIMES
    with contextlib.suppress(OSError, CogsymError), locked(Path(build_dir) / f".{RUN_TIMES}.lock"):
        merged = _load_run_times(path)
        if merged is None:
            return
        for key, (total, count) in times.items():
            old = merged.get(key, [0.0, 0.0])
            merged[key] = [old[0] + total, old[1] + count]
        write_text(path, json.dumps(merged, indent=1) + "\n")


def _duration(s: float) -> str:
    return (f"{s:.1f} s" if s < 10 else f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min" if s < 7200
            else f"{s / 3600:.1f} h")


def run_campaign(campaign: Campaign | str | Path, out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
                 build_dir: str | Path | None = None, backend: str = "c", retry_errors: bool = False,
                 stream=None, report: bool = True, yes: bool = False, config: str | None = None) -> Session:
    """Run what is missing of ``campaign`` into ``out`` (see the module docstring). A campaign of
    more than its ``max_runs`` runs is refused unless ``yes``; ``config`` names the base
    parameters' file in the record (said when a resume is given other ones). ``campaign`` is a
    :class:`~cogsym.campaign.spec.Campaign` or the path of its TOML file (read by
    :func:`~cogsym.campaign.spec.load_campaign`)."""
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    stream = stream or sys.stderr
    out = Path(out)
    check_output_dir(out)
    build_dir = str(default_build_dir(build_dir).resolve())
    rec = _read_record(out) if out.is_dir() else None
    n_workers = 0 if scheduler is None and workers == 0 else workers or default_workers()
    for line in estimate(campaign, rec, free_bytes(out), None if scheduler else n_workers, read_run_times(build_dir),
                         backend):
        print(f"campaign {campaign.name}: {line}", file=stream)
    if campaign.size > campaign.max_runs and not yes:
        raise ParameterError(f"campaign {campaign.name} has {campaign.size} runs, more than campaign.max_runs = "
                             f"{campaign.max_runs}: pass --yes (or set campaign.max_runs) to run it, or make it "
                             "smaller (campaign.samples draws a sample of the product)")
    out.mkdir(parents=True, exist_ok=True)
    with _exclusive(out):
        if campaign.size > MAX_RUNS:
            print(f"campaign {campaign.name}: listing {campaign.size} runs", file=stream)
        specs = campaign.runs()
        identity = campaign.identity(specs)
        store = RunStore(out, schema(campaign.barriers), identity, {s["run"]: s["run_id"] for s in specs})
        rec = _check_record(out, _read_record(out), campaign, identity, store)
        quarantined = store.check()  # every part whole and of this campaign, before any run
        for part, why in quarantined:
            print(f"campaign {campaign.name}: moved {part.name} to {part.parent}/, as {why}; the runs no other "
                  "part holds run again", file=stream)
        stored = store.read(["run", "error", "inside_envelope"]).to_pylist()
        done = {r["run"]: r["error"] for r in stored}
        # a quarantined part may have held the retry of a run whose error row is now its last: run those
        # too, in this session or (if it is cut short) the next, until the campaign completes
        retry = retry_errors or bool(quarantined) or bool(rec.get("retry_errors_after_quarantine"))
        if quarantined:
            rec["retry_errors_after_quarantine"] = True
        if retry and not retry_errors and any(done.values()):
            print(f"campaign {campaign.name}: the {sum(1 for e in done.values() if e)} runs whose row is an error run "
                  "again too, as the quarantined part may have held their retry", file=stream)
        pending = [s for s in specs if s["run"] not in done or (retry and done[s["run"]])]
        where = "this process" if n_workers == 0 else scheduler or f"LocalCluster, {n_workers} workers"
        session = Session(where, len(specs), len(specs) - len(pending))
        rec |= {"name": campaign.name, "source": str(campaign.source), "identity": identity, "runs": len(specs),
                "barriers": list(campaign.barriers), "hard": campaign.hard_barriers(), "base": campaign.base,
                "config": config}
        write_text(out / RECORD, json.dumps(rec, indent=1) + "\n")  # before any row: a killed campaign resumes
        print(f"campaign {campaign.name}: {len(specs)} runs, {session.skipped} already in {store.path}, "
              f"{len(pending)} to run ({where})", file=stream)
        with contextlib.ExitStack() as cluster:
            client = cluster.enter_context(dask_client(n_workers, scheduler, stream)) if pending and n_workers else None
            checks = check_envelopes(pending, client, build_dir, backend, campaign.name, stream)
            checks += _stored_checks(stored, {s["run"] for s in pending})
            session.verdict = envelope_verdict(sorted(checks, key=lambda c: c["run"]))
            print(f"campaign {campaign.name}: {session.verdict}", file=stream, flush=True)
            _run_pending(campaign, pending, specs, store, rec, session, client, build_dir, backend, stream, out)
        if session.complete:
            store.compact()
            if report:
                from cogsym.campaign.report import write_summary
                from cogsym.campaign.report_html import write_report_page

                data, _ = write_summary(campaign, store.read(), out, rec["sessions"])
                write_report_page(campaign, data, out, build_dir=build_dir, backend=backend)
        return session


def _run_pending(campaign: Campaign, pending: list[dict], specs: list[dict], store: RunStore, rec: dict,
                 session: Session, client, build_dir: str, backend: str, stream, out: Path) -> None:
    """Run ``pending`` (in this process, or on ``client``'s cluster), each batch's rows stored as it
    finishes, and the session's record written whatever stops the runs."""
    bar = Progress(len(specs), unit="runs", start=session.skipped, stream=stream)

    times: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])  # build key -> [s, runs] of this session

    def finished(rows: list[dict]) -> None:
        store.append(rows)
        for r in rows:
            if not r["error"] and math.isfinite(r["wall_s"]):
                key = run_times_key(build_key(r["model"], r["params"]), backend, campaign.engine)
                times[key][0] += r["wall_s"]
                times[key][1] += 1
        session.ran += len(rows)
        session.errors += sum(1 for r in rows if r["error"])
        bar.update(session.ran + session.skipped, f"errors {session.errors}" if session.errors else "")

    t0 = time.perf_counter()
    stopped = True  # until the runs end: then the record's own write failing is the error to report
    try:
        if pending and client is None:
            for batch in batches_of(pending, 1, campaign.batch_size):
                finished(run_batch(batch, build_dir, backend))
        elif pending:
            run_on_dask(client, pending, finished, build_dir=build_dir, backend=backend,
                        batch_size=campaign.batch_size)
        stopped = False
    finally:
        bar.close()
        session.wall_s = time.perf_counter() - t0
        _add_run_times(build_dir, times)
        try:
            present = {r["run"] for r in store.read(["run"]).to_pylist()}
        except CogsymError:
            if not stopped:
                raise
            present = set()  # what stopped the runs is what is said
        session.complete = all(s["run"] in present for s in specs)
        if not stopped:  # every pending run ran, the error rows' retries among them
            rec.pop("retry_errors_after_quarantine", None)
        rec["sessions"] = rec.get("sessions", []) + ([session.record()] if pending else [])
        try:
            write_text(out / RECORD, json.dumps(rec, indent=1) + "\n")
        except DiskFullError:
            if not stopped:  # else what stopped the runs (a full disk at a part, Ctrl-C) is what is said
                raise


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None, stream) -> Iterator[Any]:
    """A Dask client of a ``distributed.LocalCluster`` of ``workers`` single-threaded worker processes
    (``scheduler`` None), or of the existing cluster at ``scheduler`` (its workers checked)."""
    import dask
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        quiet = logging.getLogger("distributed")  # its INFO lines (scheduler, nannies) would bury the progress bar
        stack.callback(quiet.setLevel, quiet.level)
        quiet.setLevel(logging.ERROR)
        if scheduler is None:
            dashboard = ":0" if importlib.util.find_spec("bokeh") else None
            # the workers' statistical profiler samples every thread's stack, which slows each run
            # (python examples/bench_campaign.py); nothing of cogsym's reads it
            try:
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                               dashboard_address=dashboard, silence_logs=logging.ERROR))
            except (OSError, RuntimeError, TimeoutError) as exc:
                raise CogsymError(f"could not start a LocalCluster of {workers} workers ({type(exc).__name__}: {exc}); "
                                  "--workers 0 runs the campaign in this process") from None
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout="30s"))
            except (OSError, TimeoutError) as exc:
                raise CogsymError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
            _check_workers(client, scheduler)
        print(f"Dask dashboard: {client.dashboard_link}" if importlib.util.find_spec("bokeh") else
              "Dask dashboard: not available (pip install 'bokeh>=3.1' to get one)", file=stream)
        yield client


def check_envelopes(specs: list[dict], client, build_dir: str, backend: str, name: str, stream) -> list[dict]:
    """:func:`~cogsym.campaign.runner.envelope_checks` of every run of ``specs`` (the runs to run), one task
    per model and parameter point: in this process (``client`` None) or on the cluster, a line each as they
    finish. A task that kills its worker gives its runs no verdict (the runs record what happens)."""
    groups = by_point(specs)
    checks: list[dict] = []

    def done(rows: list[dict], k: int) -> None:
        checks.extend(rows)
        if len(groups) > 1:
            print(f"campaign {name}: envelopes {k}/{len(groups)} checked", file=stream, flush=True)

    if client is None:
        for k, group in enumerate(groups, 1):
            done(envelope_checks(group, build_dir, backend), k)
        return checks
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = secrets.token_hex(4)
    of = {client.submit(envelope_checks, g, build_dir, backend, pure=False, key=f"cogsym-envelope-{i}-{token}"): g
          for i, g in enumerate(groups)}
    for k, fut in enumerate(as_completed(list(of)), 1):
        try:
            rows = fut.result()
        except KilledWorker as exc:
            rows = [{"run": s["run"], "inside": None, "why": f"loading the model killed its worker ({exc})"}
                    for s in of[fut]]
        except Exception as exc:  # not a build's failure (envelope_checks records those): the cluster's
            raise CogsymError(f"the cluster failed while checking the envelopes ({type(exc).__name__}: {exc}); "
                              "run the same command again") from None
        done(rows, k)
    return checks


def _stored_checks(rows: list[dict], pending: set[int]) -> list[dict]:
    """The checks of the runs already stored (``rows``: run, error, inside_envelope) and not run again,
    from their rows: their builds are not loaded again for the first line."""
    return [{"run": r["run"], "inside": bool(r["inside_envelope"]),
             "why": ("an earlier session ran it: its row says it lay outside its envelope (or has none)"
                     if not r["error"] else "an earlier session recorded an error for it")}
            for r in rows if r["run"] not in pending]


def envelope_verdict(checks: list[dict]) -> str:
    """The campaign's first line: how many of its runs (``checks``, in the order of their runs) lie inside
    their build's envelope, what is then guaranteed, and for the others why not: their reasons grouped by
    kind (the text with its numbers left out), the commonest first (ties: the kind met first), each with
    its count and its first run's reason in full."""
    total = len(checks)
    inside = sum(1 for c in checks if c["inside"])
    guaranteed = ("every step feasible and every hard barrier >= 0 at the samples and between them (within each "
                  "build's declared mass box, at its dt, at every state its search visited; docs/theory/safety.md)")
    if inside == total:
        return f"verdict: all {total} runs inside their envelope: {guaranteed}"
    kinds: dict[str, list[dict]] = defaultdict(list)
    for c in checks:
        if not c["inside"]:
            kinds[re.sub(r"\d[\d.e+-]*", "#", c["why"])].append(c)
    common = sorted(kinds.values(), key=lambda cs: (-len(cs), cs[0]["run"]))
    shown = [f"{_runs(len(cs))} (e.g. run {cs[0]['run']}): {cs[0]['why']}" for cs in common[:VERDICT_REASONS]]
    rest = sum(len(cs) for cs in common[VERDICT_REASONS:])
    why = "; ".join(shown) + (f"; {_runs(rest)} for other reasons" if rest else "")
    if inside == 0:
        return f"verdict: OUTSIDE the envelope, nothing is guaranteed for any of the {total} runs: {why}"
    return (f"verdict: {inside} of {total} runs inside their envelope, {guaranteed}; nothing is guaranteed for the "
            f"other {total - inside}: {why}")


def _runs(k: int) -> str:
    return f"{k} run{'s' * (k != 1)}"


def run_on_dask(client, specs: list[dict], finished: Callable[[list[dict]], None], *, build_dir: str, backend: str,
                batch_size: int | None = None) -> None:
    """Run ``specs`` on ``client``'s cluster in batches sized for its workers, handing each batch's rows
    to ``finished`` as it completes."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    batches = batches_of(specs, sum(client.nthreads().values()) or 1, batch_size)  # the cluster's threads
    token = secrets.token_hex(4)
    of = {}

    def submit(batch: list[dict], tag: str):
        fut = client.submit(run_batch, batch, build_dir, backend, pure=False, key=f"cogsym-batch-{tag}-{token}")
        of[fut.key] = batch
        return fut

    pending = as_completed([submit(b, str(i)) for i, b in enumerate(batches)])
    suspects = []
    for fut in pending:
        batch = of.pop(fut.key)
        try:
            rows = fut.result()
        except KilledWorker:
            if len(batch) > 1:  # find the run that kills its workers: each on its own
                for spec in batch:
                    pending.add(submit([spec], f"run{spec['run']}"))
            else:  # Dask also charges a death to the runs queued beside the culprit: try it alone, later
                suspects.append(batch[0])
            continue
        except Exception as exc:  # not a run's failure (run_batch records those): the cluster's
            raise CogsymError(f"the cluster failed while running a batch ({type(exc).__name__}: {exc}); the "
                              "finished runs are kept: run the same command again to run the rest") from None
        finished(rows)
    for spec in suspects:  # one at a time, nothing else on the cluster: a death now is this run's own
        fut = submit([spec], f"alone{spec['run']}")
        try:
            rows = fut.result()
        except KilledWorker as exc:
            rows = [dict(spec) | {"error": f"KilledWorker: the run killed every worker that ran it, alone ({exc})",
                                  "wall_s": math.nan}]
        finished(rows)


def _worker_version() -> str:
    """Run on a worker: unpickling this function imports cogsym there; returns its version."""
    from importlib.metadata import version

    return version("cogsym")


def _check_workers(client, scheduler: str) -> None:
    """Fail early, naming the fix, when the cluster's workers cannot run cogsym."""
    try:
        n = len(client.scheduler_info()["workers"])
        if n == 0:
            raise CogsymError(f"--scheduler {scheduler} has no workers: start some (dask worker {scheduler})")
        client.submit(_worker_version, pure=False).result(timeout=60)
    except CogsymError:
        raise
    except Exception as exc:
        raise CogsymError(f"--scheduler {scheduler}: its workers cannot run cogsym ({type(exc).__name__}: {exc}); "
                          "install cogsym (pip install -e .) where they run") from None
