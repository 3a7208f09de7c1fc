"""``DIR/runs.parquet``: a campaign's rows, written as they finish, never lost, never mixed.

``runs.parquet`` is a Parquet dataset, a directory of part files
(``part-<n>-<sha256>.parquet``) that pyarrow, pandas, polars and DuckDB read as one table.
Each part is written to a hidden temporary name and renamed into place
(:func:`cogsym.files.atomic_open`), so a reader, or a campaign killed at any instant, sees
whole parts only. A run may appear in several parts (re-run with ``--retry-errors``, or a
compaction interrupted between its write and its removals): :meth:`RunStore.read` keeps the
last-written row of each run. When a campaign completes, its parts are compacted into one.

Every part knows what it holds:

- its name ends in the first 16 hex digits of its content's sha256, checked when the part is
  read back after its write (it counts as done only then), so a part that changed on disk after
  it was written (truncated, a flipped byte) fails :meth:`RunStore.check`;
- its file metadata carries the campaign's identity (``cogsym.campaign``: a digest of every
  run's spec, which holds the base parameters, :meth:`~cogsym.campaign.spec.Campaign.identity`);
- each row carries its run's spec digest (``run_id``, :func:`~cogsym.campaign.spec.run_id`).

:meth:`RunStore.check`, before a campaign runs anything, moves a damaged part to
``DIR/quarantine/`` (its runs are then missing, so they run again) and refuses a part of
another campaign, or a row whose spec is not the campaign's, naming the file and what
differs. :func:`verify_store` (``cogsym campaign --verify DIR``) checks a finished store end
to end.

The schema is fixed by the campaign before any run (:func:`schema`): the spec columns,
then the outcome columns of :mod:`cogsym.campaign.runner`, then ``min_h_<b>`` and
``max_slack_<b>`` for every barrier of every model in it (null where a model has no such
barrier, and in an error row).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from cogsym.campaign.layout import LOCK, QUARANTINE, RECORD, RUNS
from cogsym.campaign.runner import BOOL_OUTCOMES, INT_OUTCOMES, OUTCOMES, STR_OUTCOMES
from cogsym.errors import ParameterError, StoreError
from cogsym.files import atomic_open, fsync_dir, locked, write_text

SPEC_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("run", pa.int64()), ("run_id", pa.string()), ("model", pa.string()), ("point", pa.string()),
    ("scenario", pa.string()), ("method", pa.string()), ("human", pa.string()), ("tau_h_max", pa.float64()),
    ("seed", pa.int64()), ("mass_scale", pa.list_(pa.float64())), ("plant", pa.string()), ("params", pa.string()),
)
#: the file metadata key of the campaign's identity
IDENTITY_KEY = b"cogsym.campaign"
#: hex digits of the content's sha256 in a part's name
DIGEST_CHARS = 16
_PART = re.compile(rf"part-(\d+)-([0-9a-f]{{{DIGEST_CHARS}}})\.parquet")
#: the parts of cogsym 0.1.0, named by a random token: they carry no digest and no identity
_OLD_PART = re.compile(r"part-\d+-[0-9a-f]{8}\.parquet")


def schema(barriers: tuple[str, ...]) -> pa.Schema:
    """The columns of a campaign whose models have ``barriers``."""
    def kind(name: str) -> pa.DataType:
        return (pa.int64() if name in INT_OUTCOMES else pa.bool_() if name in BOOL_OUTCOMES
                else pa.string() if name in STR_OUTCOMES else pa.float64())

    fields = [pa.field(n, t) for n, t in SPEC_COLUMNS] + [pa.field(n, kind(n)) for n in OUTCOMES]
    fields += [pa.field(f"{k}_{b}", pa.float64()) for b in barriers for k in ("min_h", "max_slack")]
    return pa.schema(fields)


def content_digest(data: bytes) -> str:
    """The part-name digest of a part's bytes."""
    return hashlib.sha256(data).hexdigest()[:DIGEST_CHARS]


def damage(path: Path) -> str | None:
    """Why the part ``path`` is not the file that was written under its name (None: it is)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return f"it cannot be read ({exc.strerror or exc})"
    named = _PART.fullmatch(path.name).group(2)
    if content_digest(data) != named:
        return f"its content changed after it was written: {len(data)} bytes whose sha256 begins " \
               f"{content_digest(data)}, not {named}"
    return None


class RunStore:
    """The part files of ``directory/runs.parquet`` of the campaign ``identity`` (see the module
    docstring); ``specs`` (run number -> run_id) are the runs it may hold (None: not checked)."""

    def __init__(self, directory: Path, schema: pa.Schema | None, identity: str | None = None,
                 specs: dict[int, str] | None = None):
        self.path = Path(directory) / RUNS
        self.schema = schema
        self.identity = identity
        self.specs = specs

    def parts(self) -> list[Path]:
        """The parts, oldest first."""
        if not self.path.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.path.iterdir() if (m := _PART.fullmatch(p.name))]
        return [p for _, p in sorted(found)]

    def check(self) -> list[tuple[Path, str]]:
        """Make the store one this campaign can resume (the caller holds the campaign's lock, so no
        write of another process is under way); returns the parts it moved to quarantine, each
        with why:

        - the temporary files of writes that were killed are removed;
        - a part whose content is not what was written (:func:`damage`) is moved to
          ``quarantine/`` (the runs no other part holds then run again);
        - a part of another campaign (its identity), with other columns, or with a row whose run
          or spec is not this campaign's, a file that is no part, or a part of cogsym 0.1.0, is a
          ParameterError naming the file and what differs: its rows would mix, or could not be
          checked."""
        if not self.path.is_dir():
            return []
        for tmp in self.path.glob(".part-*.tmp-*"):
            tmp.unlink(missing_ok=True)
        for p in self._strangers():
            if _OLD_PART.fullmatch(p.name):
                raise ParameterError(f"{p} was written by cogsym 0.1.0, whose parts carry no content digest and no "
                                     "campaign identity, so they cannot be checked: finish this campaign with that "
                                     "version, or run it again into another --out")
            raise ParameterError(f"{p} is not a part cogsym wrote (part-<n>-<digest>.parquet), yet readers of "
                                 f"{self.path} would take its rows: move it out of the directory")
        quarantined = []
        for p in self.parts():
            why = damage(p)
            if why is not None:
                quarantined.append((self.quarantine(p, why), why))
                continue
            self._check_foreign(p)
        return quarantined

    def _strangers(self) -> list[Path]:
        """The files of the dataset that are not parts (pyarrow and pandas skip names that begin
        with . or _, so those are not counted)."""
        parts = set(self.parts())
        return [p for p in sorted(self.path.iterdir()) if p not in parts and not p.name.startswith((".", "_"))]

    def quarantine(self, part: Path, why: str) -> Path:
        """Move ``part`` to ``DIR/quarantine/`` (out of the dataset) with a note of why; returns its new path."""
        qdir = self.path.parent / QUARANTINE
        qdir.mkdir(exist_ok=True)
        dest = qdir / part.name
        os.replace(part, dest)
        write_text(qdir / f"{part.name}.why.txt", f"{part} was moved here: {why}\n")
        return dest

    def _check_foreign(self, p: Path) -> None:
        """ParameterError unless the whole part ``p`` is this campaign's (see :meth:`check`)."""
        try:
            meta = pq.read_schema(p)
            table = pq.read_table(p, columns=["run", "run_id"]) if self.specs is not None else None
        except (OSError, ValueError, pa.ArrowException) as exc:  # whole bytes that were never a Parquet file
            raise ParameterError(f"{p} is not a Parquet file cogsym can read ({exc}): move it out of {self.path}") from None
        theirs = (meta.metadata or {}).get(IDENTITY_KEY, b"").decode() or None
        if self.identity is not None and theirs != self.identity:
            raise ParameterError(
                f"{p} belongs to another campaign (identity {theirs or 'none recorded: an older cogsym wrote it'}, "
                f"this one's is {self.identity}): its rows would mix with this campaign's. Move it out of {self.path}")
        if self.schema is not None and meta != self.schema:
            raise ParameterError(f"{p} has other columns than this campaign's (an older cogsym wrote it, or another "
                                 f"campaign): move it out of {self.path}, or use another --out")
        if table is not None:
            for run, rid in zip(table.column("run").to_pylist(), table.column("run_id").to_pylist()):
                if self.specs.get(run) != rid:
                    what = "is not a run of this campaign" if run not in self.specs else \
                        f"has spec {rid}, this campaign's run {run} is {self.specs[run]}"
                    raise ParameterError(f"{p}: row of run {run} {what}: its rows would mix with this campaign's. "
                                         f"Move it out of {self.path}")

    def append(self, rows: list[dict[str, Any]]) -> Path | None:
        """Write ``rows`` as one new part; returns its path (None for no rows)."""
        if not rows:
            return None
        return self._write(pa.Table.from_pylist(rows, schema=self.schema))

    def _write(self, table: pa.Table) -> Path:
        if self.identity is not None:
            table = table.replace_schema_metadata({IDENTITY_KEY: self.identity.encode()})
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd")
        data = sink.getvalue().to_pybytes()
        self.path.mkdir(parents=True, exist_ok=True)
        parts = self.parts()
        n = int(_PART.fullmatch(parts[-1].name).group(1)) + 1 if parts else 0
        path = self.path / f"part-{n:06d}-{content_digest(data)}.parquet"
        with atomic_open(path, "wb", needed=len(data)) as fh:
            fh.write(data)
        why = damage(path)  # read back: a part counts as done (and compaction removes parts) only once it is whole
        if why is not None:
            moved = self.quarantine(path, f"it was not stored whole: {why}")
            raise StoreError(f"{path} was not stored whole ({why}; moved to {moved.parent}/): the disk or file system "
                             "lost what was written; check it, and run the same command again")
        return path

    def read(self, columns: list[str] | None = None) -> pa.Table:
        """Every run's last-written row, in run order (an empty table if nothing is written)."""
        parts = self.parts()
        if not parts:
            return self.schema.empty_table() if columns is None else self.schema.empty_table().select(columns)
        tables = [_read_part(p, None if columns is None else sorted(set(columns) | {"run"})) for p in parts]
        try:
            table = pa.concat_tables(tables).replace_schema_metadata(None)
        except pa.ArrowException as exc:
            raise ParameterError(f"the parts of {self.path} have different columns ({exc}): run the campaign's "
                                 "command, which names the part that is not this campaign's") from None
        runs = table.column("run").to_pylist()
        last = {r: i for i, r in enumerate(runs)}  # the last-written row of each run
        keep = sorted(last.values(), key=lambda i: runs[i])
        table = table.take(pa.array(keep, pa.int64()))
        return table if columns is None else table.select(columns)

    def compact(self) -> None:
        """Replace the parts by one holding every run's last row (a reader sees the runs
        throughout: the new part is whole before any old one is removed)."""
        old = self.parts()
        if len(old) <= 1:
            return
        new = self._write(self.read())
        fsync_dir(self.path)  # the new part's name is on disk before the old ones go
        for p in old:
            if p != new:
                os.unlink(p)


def _read_part(p: Path, columns: list[str] | None = None, **kw) -> pa.Table:
    """The part ``p``'s rows; a part that cannot be decoded is a ParameterError naming it."""
    try:
        return pq.read_table(p, columns=columns, **kw)
    except (OSError, ValueError, pa.ArrowException) as exc:
        why = damage(p)
        if why is None:  # whole bytes, as written under this name: never a part of cogsym's
            raise ParameterError(f"{p} is not a Parquet file cogsym can read ({exc}): move it out of {p.parent}") \
                from None
        raise ParameterError(f"{p} is damaged, {why}: run the campaign's command again, which moves it to "
                             f"{p.parent.parent / QUARANTINE}/ and runs its runs again") from None


@dataclass
class Verified:
    """What :func:`verify_store` found: the problems (none: the store passed), the runs it holds and
    how many of them recorded an error (not a problem of the store: ``--retry-errors`` runs them)."""

    problems: list[str] = field(default_factory=list)
    runs: int = 0
    errors: int = 0


def verify_store(directory: str | Path) -> Verified:
    """Check the finished campaign in ``directory`` end to end (``cogsym campaign --verify``):
    ``campaign.json`` is readable; every part is whole (its content digest), of this campaign (its
    identity) and with its columns; no other file is in the dataset; every row's ``run_id`` is the
    digest of its own spec columns (:func:`~cogsym.campaign.spec.run_id`); and the runs it holds
    are exactly the campaign's (their digest is the identity). Nothing is changed, and a campaign
    writing into ``directory`` meanwhile is said instead (its lock is held)."""
    directory = Path(directory)
    try:
        rec = json.loads((directory / RECORD).read_text())
        identity, barriers = rec["identity"], tuple(rec["barriers"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return Verified([f"{directory / RECORD} cannot be read ({exc}): {directory} is not a campaign cogsym wrote"])
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(locked(directory / LOCK, wait=False))
        except BlockingIOError:
            return Verified([f"a cogsym campaign is writing into {directory}: verify it once that has ended"])
        except OSError:  # a directory this user may read but not lock in: checked as it is
            pass
        return _verify(RunStore(directory, schema(barriers), identity), rec)


def _verify(store: RunStore, rec: dict) -> Verified:
    """:func:`verify_store` of ``store``, whose campaign's record is ``rec``."""
    from cogsym.campaign.spec import run_id, runs_identity

    identity = store.identity
    if not store.path.is_dir():
        return Verified([f"{store.path} does not exist: the campaign wrote no run"])
    found = Verified([f"{p} is not a part cogsym wrote" for p in store._strangers()])
    for p in store.parts():
        why = damage(p)
        if why is not None:
            found.problems.append(f"{p} is damaged: {why}")
            continue
        try:
            store._check_foreign(p)
        except ParameterError as exc:
            found.problems.append(str(exc))
    if found.problems:
        return found
    if not store.parts():
        return Verified([f"{store.path} holds no part"])
    rows = store.read().to_pylist()
    found.runs, found.errors = len(rows), sum(1 for r in rows if r["error"])
    for r in rows:
        if run_id(r) != r["run_id"]:
            found.problems.append(f"run {r['run']}: its spec columns' digest is {run_id(r)}, its run_id "
                                  f"{r['run_id']}: the row was changed after it was written")
    if runs_identity(rows) != identity:
        found.problems.append(f"the {len(rows)} runs held are not the campaign's {rec.get('runs')} (their digest is "
                              f"{runs_identity(rows)}, the campaign's {identity}): the campaign is not finished, or "
                              "rows are missing")
    return found


def read_row(ref: str) -> dict[str, Any]:
    """The row ``RUN`` of ``DIR/runs.parquet:RUN`` (its last-written one)."""
    path, sep, run = str(ref).rpartition(":")
    if not sep or not run.isdigit():
        raise ParameterError(f"--from-row {ref}: expected DIR/runs.parquet:RUN, RUN a run number (the 'run' column)")
    path = Path(path)
    if path.name != RUNS and (path / RUNS).is_dir():
        path = path / RUNS
    if not path.is_dir():
        raise ParameterError(f"--from-row {ref}: {path} is not a campaign's {RUNS} (run cogsym campaign first)")
    store = RunStore(path.parent, None)
    for _ in range(3):  # a compaction that removes a part meanwhile: list the parts again
        parts = store.parts()
        if not parts:
            raise ParameterError(f"--from-row {ref}: {path} holds no runs yet")
        found, gone = None, False
        for p in parts:  # the last-written row of the run wins
            why = damage(p)
            if why is not None and not p.exists():
                gone = True
                break
            if why is not None:
                raise ParameterError(f"--from-row {ref}: {p} is damaged, {why}. Run the campaign's command again, "
                                     f"which moves it to {path.parent / QUARANTINE}/ and runs its runs again")
            t = _read_part(p, filters=[("run", "=", int(run))])
            if t.num_rows:
                found = t.to_pylist()[-1]
        if not gone:
            break
    if found is None:
        raise ParameterError(f"--from-row {ref}: {path} has no run {run}")
    return found
