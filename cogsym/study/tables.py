"""Tables of results as Markdown (through ``tabulate``) and CSV (through ``csv``), one cell format.

Every table cogsym writes (``cogsym run``'s metrics, Table 2 and claims, ``cogsym compare``'s
table, a campaign's summary.md) goes through :func:`markdown_table`, and the CSV beside it through
:func:`write_csv`: integers as they are, other numbers to 4 significant digits, NaN as ``nan``,
booleans as yes / no.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tabulate import tabulate

from cogsym.files import atomic_open


def cell(v: Any) -> str:
    """One table cell: ints as they are, floats to 4 significant digits (``nan``), bools yes / no,
    anything else as its text with ``|`` escaped (a Markdown column separator)."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, np.integer):
        return f"{int(v):d}"
    if isinstance(v, int):
        return f"{v:d}"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def markdown_table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` (each a sequence of cells, see :func:`cell`)."""
    return tabulate([[cell(v) for v in row] for row in rows], headers=list(headers), tablefmt="github",
                    disable_numparse=True)


def write_csv(path: Path, headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write ``rows`` under ``headers`` to ``path`` as CSV (atomically); the values as they are."""
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(headers))
        w.writerows(rows)
    return path
