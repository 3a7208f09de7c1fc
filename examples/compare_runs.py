"""Are two `cogsym run` result directories the same? Tables byte for byte, trajectories bit for bit.

    python examples/compare_runs.py OLD_RESULTS NEW_RESULTS

Compares every table of the study (``metrics_*.md/.csv``, ``table2.md/.csv``,
``claims.md``) as bytes and every trajectory in ``runs/`` array by array
(``numpy.array_equal``, NaN equal to NaN; text arrays by value). Prints one line
per file and a last line ``N same, M different``; exits 1 if anything differs or
is missing. Use it to check that a change to cogsym left the study's numbers
exactly as they were (run ``cogsym run --out OLD`` before the change and
``cogsym run --out NEW`` after).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

TABLES = ("metrics_disturbance.md", "metrics_disturbance.csv", "metrics_fault.md", "metrics_fault.csv",
          "table2.md", "table2.csv", "claims.md")


def _arrays_equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "fc" and b.dtype.kind in "fc":
        return bool(np.array_equal(a, b, equal_nan=True))
    return bool(np.array_equal(a, b))


def compare(old: Path, new: Path) -> dict[str, str]:
    """``{file: "same" | what differs}`` for the study's tables and trajectories."""
    out = {}
    for name in TABLES:
        a, b = old / name, new / name
        if not (a.is_file() and b.is_file()):
            out[name] = "missing in " + ("both" if not a.is_file() and not b.is_file() else
                                         str(old) if not a.is_file() else str(new))
            continue
        out[name] = "same" if a.read_bytes() == b.read_bytes() else "different bytes"
    for a in sorted((old / "runs").glob("*.npz")):
        b = new / "runs" / a.name
        key = f"runs/{a.name}"
        if not b.is_file():
            out[key] = f"missing in {new}"
            continue
        with np.load(a, allow_pickle=False) as da, np.load(b, allow_pickle=False) as db:
            names = [k for k in da.files if k != "meta_json"]
            diff = [k for k in names if k not in db.files or not _arrays_equal(da[k], db[k])]
        out[key] = "same" if not diff else "arrays differ: " + ", ".join(diff)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    args = ap.parse_args(argv)
    res = compare(args.old, args.new)
    for name, verdict in res.items():
        print(f"{name}: {verdict}")
    same = sum(v == "same" for v in res.values())
    print(f"{same} same, {len(res) - same} different")
    return 0 if same == len(res) and res else 1


if __name__ == "__main__":
    sys.exit(main())
