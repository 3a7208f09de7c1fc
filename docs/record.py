"""Record a benchmark's or a study's numbers for the documentation's results pages.

    python docs/record.py NAME -- python examples/bench_fast_loop.py
    python docs/record.py NAME --json results/summary.json -- cogsym run
    python docs/record.py NAME --json results/env.json --exit 1 -- cogsym envelope --json-out results/env.json

runs the command from the repository's root and writes ``docs/results/data/NAME.json``: the
command, the machine it ran on, its exit status and its results, read from the command's last line
of output (a JSON object, as every benchmark prints) or, with ``--json``, from the file the command
wrote. A command that exits with another status than ``--exit`` (0 by default; 1 for a check whose
failure is the finding, such as an envelope that is not valid) records nothing.

A results page shows them with a marker line ``<!-- results: NAME[.key.key] -->`` (docs/hooks.py),
so that every figure on it comes from a recorded run of a named command.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "results" / "data"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv:
        raise SystemExit("usage: python docs/record.py NAME [--json FILE] -- COMMAND ...")
    split = argv.index("--")
    ap = argparse.ArgumentParser(prog="docs/record.py")
    ap.add_argument("name", help="the record's name (docs/results/data/NAME.json)")
    ap.add_argument("--json", type=Path, help="read the results from this file (relative to the repository's root)")
    ap.add_argument("--exit", type=int, default=0, help="the exit status the command is expected to end with")
    args, command = ap.parse_args(argv[:split]), argv[split + 1:]
    if not command:
        raise SystemExit("docs/record.py: no command after --")
    t0 = time.perf_counter()
    res = subprocess.run(command, cwd=ROOT, stdout=subprocess.PIPE, text=True, check=False)
    wall = time.perf_counter() - t0
    sys.stdout.write(res.stdout)
    if res.returncode != args.exit:
        raise SystemExit(f"docs/record.py: {shlex.join(command)} exited {res.returncode} (expected {args.exit}); "
                         "nothing recorded")
    if args.json is not None:
        results = json.loads((ROOT / args.json).read_text())
    else:
        lines = [ln for ln in res.stdout.strip().splitlines() if ln.strip()]
        results = json.loads(lines[-1]) if lines else None
        if not isinstance(results, (dict, list)):
            raise SystemExit("docs/record.py: the command's last line is not a JSON object; pass --json FILE")
    import cogsym

    record = {
        "command": shlex.join(command),
        "recorded": datetime.date.today().isoformat(),
        "exit": res.returncode,
        "wall_s": round(wall, 1),
        "machine": {"cogsym": cogsym.__version__, "python": platform.python_version(),
                    "cpus": os.cpu_count(), "platform": platform.platform()},
        "results": results,
    }
    DATA.mkdir(parents=True, exist_ok=True)
    out = DATA / f"{args.name}.json"
    out.write_text(json.dumps(record, indent=1, sort_keys=True, allow_nan=True) + "\n")
    print(f"recorded {out.relative_to(ROOT)} ({wall:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
