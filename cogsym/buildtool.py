"""``python build.py``: regenerate every registered model; ``--check`` reports missing or stale builds.

With ``--mpc`` the same is done for each model's MPC oracle (cogsym.control.mpc) at the
parameters' default horizon and solver (``mpc.horizon``, ``mpc.solver``); other
horizons are built on first use.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cogsym.compile.builds import (
    check_build,
    check_shared_library,
    default_build_dir,
    ensure_build,
    outcome,
    write_sources,
)
from cogsym.compile.toolchain import Toolchain
from cogsym.declare.registry import MODELS, model_spec
from cogsym.commands import run_command
from cogsym.errors import CompilerNotFoundError, ParameterError
from cogsym.symbolic.model import build_model


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="build.py", description=__doc__)
    ap.add_argument("--check", action="store_true", help="exit 1 when a registered model's build is missing, stale or corrupt")
    ap.add_argument("--build-dir", type=Path, default=None,
                    help="where builds live (default: generated/ in a cogsym checkout, else the user cache; $COGSYM_BUILD_DIR)")
    ap.add_argument("--model", action="append",
                    help=f"only this model (repeatable): {', '.join(MODELS)}, path/file.py:function or "
                         "package.module:function")
    ap.add_argument("--urdf", type=Path, action="append", default=[], metavar="FILE",
                    help="an arm from its URDF alone (repeatable; the end effector derived, see cogsym describe; "
                         "--model path/arm.urdf is the same)")
    ap.add_argument("--mpc", action="store_true",
                    help="also build (with --check: check) each model's MPC oracle at mpc.horizon with mpc.solver")
    ap.add_argument("--sources-only", type=Path, metavar="DIR", help="write the generated C of each model into DIR/<tag>/ without compiling")
    ap.add_argument("--export", type=Path, metavar="DIR",
                    help="write a standalone C library of each model's fast loop into DIR/<model>/ (see its README)")
    ap.add_argument("--harness", action="store_true",
                    help="with --export: also the real-time harness (the step in a fixed-rate loop against a MuJoCo "
                         "plant; URDF arms, needs cogsym[robots]) and a Makefile target for it")
    ap.add_argument("--method", choices=("proposed", "mpc-rti"), default="proposed",
                    help="with --harness: the harness's controller, the step (proposed) or the MPC's real-time "
                         "iteration filtered by the step (mpc-rti; its C beside the step's)")
    args = ap.parse_args(argv)
    args.build_dir = default_build_dir(args.build_dir)
    if args.mpc and (args.export or args.sources_only):
        ap.error("--mpc builds or checks the MPC oracle; it cannot be combined with --export or --sources-only")
    if args.harness and not args.export:
        ap.error("--harness is part of an export: give --export DIR too")
    if args.method != "proposed" and not args.harness:
        ap.error(f"--method {args.method} is the harness's controller: give --export DIR --harness too")
    names = [*(args.model or []), *(str(u) for u in args.urdf)] or list(MODELS)
    return run_command("build.py", lambda: _each_model(args, names), out=args.build_dir,
                       where=lambda: "; a build is installed whole or not at all, so run the same command again "
                                     "to build the rest")


def _each_model(args, names: list[str]) -> int:
    """What ``build.py`` does to each of ``names``; returns its exit status (1: a check failed)."""
    toolchain = Toolchain()
    status = 0
    if args.check or args.sources_only:
        try:  # a build is named by the compiler that made it: without one, no build can be matched
            toolchain.path()
        except CompilerNotFoundError as exc:
            raise CompilerNotFoundError(f"{'--check' if args.check else '--sources-only'} names each build by "
                                        f"this machine's C compiler, and there is none: {exc}") from None
    for name in names:
        model = build_model(model_spec(name))
        if args.check:
            state, source = check_build(model, args.build_dir, toolchain)
            print(f"{source.tag}: {state.describe()}")
            status |= 0 if state.ok else 1
        elif args.export:
            where = export(model, args.export / model.name, harness=args.harness, method=args.method)
            print(f"{model.name}: standalone library written to {where}")
        elif args.sources_only:
            _, source = check_build(model, args.build_dir, toolchain)
            write_sources(source, args.sources_only / source.tag)
            print(f"{source.tag}: sources written to {args.sources_only / source.tag}")
        else:
            info = ensure_build(model, args.build_dir, toolchain)
            print(f"{info.source.tag}: {outcome(info)} -> {info.path}")
        if args.mpc:
            status |= _mpc(model, args.build_dir, args.check)
    return status


def export(model, directory, *, harness: bool = False, samples: int = 25, method: str = "proposed") -> Path:
    """``python build.py --export DIR [--harness [--method mpc-rti]]``: the standalone C library of ``model``'s
    fast loop in ``directory`` (replaced whole; see its README) and, with ``harness``, the real-time harness
    with its MuJoCo plant ``<model>_plant.xml`` (the URDF arm as cogsym's MuJoCo plant makes it,
    :func:`cogsym.save_mujoco_plant`), its controller ``method`` (the step, or the MPC's real-time
    iteration filtered by it). Returns the directory."""
    from cogsym.codegen.export import export as write_export, harness_toolchain_check

    if method not in ("proposed", "mpc-rti"):
        raise ParameterError(f"method = {method!r} (--method): an export's harness runs proposed or mpc-rti")
    if method != "proposed" and not harness:  # before the iteration's C is generated
        raise ParameterError(f"--method {method} is the harness's controller: give --harness too")
    plant_xml = None
    if harness:
        harness_toolchain_check(model)  # its message before the plant's
        from cogsym.sim.mujoco_plant import mujoco_plant_xml

        plant_xml = mujoco_plant_xml(model.spec.robot)
    rti = None
    if method == "mpc-rti":
        from cogsym.control.mpc.rti_export import rti_files

        rti = rti_files(model)
    return write_export(model, directory, samples=samples, harness=harness, plant_xml=plant_xml, rti=rti)


def _mpc(model, build_dir: Path, check: bool) -> int:
    from cogsym.control.mpc.solver import Mpc

    params = model.spec.params
    if check:
        mpc = Mpc(model, params, compiled=False)
        state = check_shared_library(*mpc.oracle_source(), build_dir, mpc.toolchain)
        print(f"{state.tag}: {state.describe()}")
        return 0 if state.ok else 1
    lib = Mpc(model, params, build_dir=build_dir).library
    print(f"{lib.tag}: {outcome(lib)} -> {lib.path.parent}")
    return 0

