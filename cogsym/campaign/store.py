"""``DIR/runs.parquet``: a campaign's rows, written as they finish, never lost.

``runs.parquet`` is a Parquet dataset, a directory of part files (``part-<n>-<token>.parquet``)
that pyarrow, pandas, polars and DuckDB read as one table. Each part is written to a
hidden temporary name and renamed into place (:func:`cogsym.files.atomic_open`), so a
reader, or a campaign killed at any instant, sees whole parts only. A run may appear in
several parts (re-run with ``--retry-errors``, or a compaction interrupted between its
write and its removals): :meth:`RunStore.read` keeps the last-written row of each run.
When a campaign completes, its parts are compacted into one.

The schema is fixed by the campaign before any run (:func:`schema`): the spec columns,
then the outcome columns of :mod:`cogsym.campaign.runner`, then ``min_h_<b>`` and
``max_slack_<b>`` for every barrier of every model in it (null where a model has no such
barrier, and in an error row).
"""

from __future__ import annotations

import os
import re
import secrets
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from cogsym.campaign.runner import BOOL_OUTCOMES, INT_OUTCOMES, OUTCOMES, STR_OUTCOMES
from cogsym.errors import ParameterError
from cogsym.files import atomic_open

RUNS = "runs.parquet"
SPEC_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("run", pa.int64()), ("run_id", pa.string()), ("model", pa.string()), ("point", pa.string()),
    ("scenario", pa.string()), ("method", pa.string()), ("human", pa.string()), ("tau_h_max", pa.float64()),
    ("seed", pa.int64()), ("mass_scale", pa.list_(pa.float64())), ("plant", pa.string()), ("params", pa.string()),
)
_PART = re.compile(r"part-(\d+)-[0-9a-f]+\.parquet")


def schema(barriers: tuple[str, ...]) -> pa.Schema:
    """The columns of a campaign whose models have ``barriers``."""
    def kind(name: str) -> pa.DataType:
        return (pa.int64() if name in INT_OUTCOMES else pa.bool_() if name in BOOL_OUTCOMES
                else pa.string() if name in STR_OUTCOMES else pa.float64())

    fields = [pa.field(n, t) for n, t in SPEC_COLUMNS] + [pa.field(n, kind(n)) for n in OUTCOMES]
    fields += [pa.field(f"{k}_{b}", pa.float64()) for b in barriers for k in ("min_h", "max_slack")]
    return pa.schema(fields)


class RunStore:
    """The part files of ``directory/runs.parquet`` (see the module docstring)."""

    def __init__(self, directory: Path, schema: pa.Schema | None):
        self.path = Path(directory) / RUNS
        self.schema = schema

    def parts(self) -> list[Path]:
        """The whole parts, oldest first."""
        if not self.path.is_dir():
            return []
        found = [(int(m.group(1)), p) for p in self.path.iterdir() if (m := _PART.fullmatch(p.name))]
        return [p for _, p in sorted(found)]

    def check(self) -> None:
        """ParameterError unless every part has this campaign's columns; removes the temporary
        files of writes that were killed (the caller holds the campaign's lock, so no write of
        another process is under way)."""
        if not self.path.is_dir():
            return
        for tmp in self.path.glob(".part-*.tmp-*"):
            tmp.unlink(missing_ok=True)
        for p in self.parts():
            if pq.read_schema(p) != self.schema:
                raise ParameterError(f"{p} has other columns than this campaign's (an older cogsym wrote it, or "
                                     f"another campaign): use another --out, or remove {self.path.parent}")

    def append(self, rows: list[dict[str, Any]]) -> Path | None:
        """Write ``rows`` as one new part; returns its path (None for no rows)."""
        if not rows:
            return None
        return self._write(pa.Table.from_pylist(rows, schema=self.schema))

    def _write(self, table: pa.Table) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        parts = self.parts()
        n = int(_PART.fullmatch(parts[-1].name).group(1)) + 1 if parts else 0
        path = self.path / f"part-{n:06d}-{secrets.token_hex(4)}.parquet"
        with atomic_open(path, "wb") as fh:
            pq.write_table(table, fh, compression="zstd")
        return path

    def read(self, columns: list[str] | None = None) -> pa.Table:
        """Every run's last-written row, in run order (an empty table if nothing is written)."""
        parts = self.parts()
        if not parts:
            return self.schema.empty_table() if columns is None else self.schema.empty_table().select(columns)
        table = pa.concat_tables([pq.read_table(p, columns=None if columns is None else sorted(set(columns) | {"run"}))
                                  for p in parts])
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
        fd = os.open(self.path, os.O_RDONLY)  # the new part's name is on disk before the old ones go
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        for p in old:
            if p != new:
                os.unlink(p)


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
    parts = store.parts()
    if not parts:
        raise ParameterError(f"--from-row {ref}: {path} holds no runs yet")
    found = None
    for p in parts:  # the last-written row of the run wins
        t = pq.read_table(p, filters=[("run", "=", int(run))])
        if t.num_rows:
            found = t.to_pylist()[-1]
    if found is None:
        raise ParameterError(f"--from-row {ref}: {path} has no run {run}")
    return found
