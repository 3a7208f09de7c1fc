"""The ``cogsym`` command line."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from .errors import CogsymError
from .params import Params


def _cmd_run(args: argparse.Namespace) -> int:
    from .registry import paper_2link
    from .runtime import load

    params = Params.from_toml(args.config) if args.config else Params()
    loaded = load(paper_2link(params), backend=args.backend, build_dir=args.build_dir)
    if loaded.build is not None:
        b = loaded.build
        print(f"build {b.source.tag}: {'reused (no compile)' if b.reused else f'compiled in {b.seconds:.2f} s'}")
    x = np.array([0.3, 0.5, 0.1, -0.2, 0.8, 0.7])
    inputs = dict(x=x, alpha=0.4, c_task=0.0, f_int=0.0, tau_h_max=params.safety.tau_h_max_Nm)
    out = loaded["rows"](**inputs)
    np.set_printoptions(precision=5, suppress=True)
    print(f"rows a(x) u <= b(x) of model {loaded.model.name} at x = {x}, alpha = 0.4:")
    for i, name in enumerate(loaded.model.barrier_names):
        print(f"  {name:>5}: a = {out['A'][i]}, b = {out['b'][i]: .5f}, delta = {out['delta'][i]:.5f}, h = {out['h'][i]: .5f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cogsym", description="Robust CBF shared control with attention and trust in the loop.")
    ap.add_argument("-v", "--verbose", action="store_true", help="log build decisions")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="build the paper's model and print its rows at a sample state")
    run.add_argument("--config", type=Path, help="TOML file overriding parameters")
    run.add_argument("--build-dir", type=Path, default=Path("generated"))
    run.add_argument("--backend", choices=("c", "casadi"), default="c")
    run.set_defaults(func=_cmd_run)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    try:
        return args.func(args)
    except CogsymError as exc:
        print(f"cogsym: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
