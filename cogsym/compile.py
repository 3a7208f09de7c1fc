"""Compile generated sources into a cffi extension and load it.

A build lives in ``<build_dir>/<model>-<hash16>/`` and is reused whenever a
directory of that name holds a loadable extension: an edited model hashes
differently and rebuilds, an unchanged one is loaded without compiling.
Builds are written to a temporary directory and renamed into place, so an
interrupted compile never leaves a half-written build behind.

The compile command is ``cc -O2 -fPIC -shared`` (no ``-ffast-math``: generated
solver code relies on inf and NaN) with Python's include directory; a missing
compiler raises :class:`~cogsym.errors.CompilerNotFoundError`, a failed compile
:class:`~cogsym.errors.BuildError` showing the command and the compiler's message.
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import importlib.util
import io
import json
import logging
import shutil
import subprocess
import sysconfig
import tempfile
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from types import ModuleType

import cffi

from .codegen import GeneratedSource, content_hash, generate
from .errors import BuildError, CompilerNotFoundError
from .model import Model

log = logging.getLogger("cogsym.build")

CFLAGS = ("-O2", "-fPIC", "-shared", "-std=gnu11")


@dataclass(frozen=True)
class Toolchain:
    """The C compiler used for builds; ``identity`` enters the build hash."""

    cc: str = "cc"
    cflags: tuple[str, ...] = CFLAGS

    def path(self) -> str:
        found = shutil.which(self.cc)
        if found is None:
            raise CompilerNotFoundError(
                f"no C compiler found: {self.cc!r} is not on PATH. Install one (Debian: apt-get install gcc) "
                "or pass backend='casadi' to use the CasADi-interpreted functions"
            )
        return found

    @property
    def identity(self) -> str:
        return _compiler_identity(self.cc) + " | " + " ".join(self.cflags)

    def at_optimisation(self, level: str) -> Toolchain:
        """The same compiler and flags with ``-O<level>`` (e.g. ``"1"``) in place of the -O flag."""
        return replace(self, cflags=(f"-O{level}", *(f for f in self.cflags if not f.startswith("-O"))))


@lru_cache(maxsize=8)
def _compiler_identity(cc: str) -> str:
    found = shutil.which(cc)
    if found is None:
        return f"{cc}: not found"
    out = subprocess.run([found, "--version"], capture_output=True, text=True, check=False)
    return out.stdout.splitlines()[0] if out.stdout else cc


@dataclass(frozen=True)
class BuildInfo:
    """Where a build is, its hash, and whether it was reused or compiled now."""

    path: Path
    source: GeneratedSource
    reused: bool
    seconds: float

    @property
    def library(self) -> Path:
        return self.path / (self.source.module_name + _ext_suffix())


def _ext_suffix() -> str:
    return sysconfig.get_config_var("EXT_SUFFIX") or ".so"


def generate_for(model: Model, toolchain: Toolchain | None = None) -> GeneratedSource:
    """Generate ``model``'s sources hashed for ``toolchain`` (no files written)."""
    return generate(model, (toolchain or Toolchain()).identity)


def build_path(build_dir: Path, source: GeneratedSource) -> Path:
    return Path(build_dir) / source.tag


def is_current(model: Model, build_dir: Path, toolchain: Toolchain | None = None) -> tuple[bool, GeneratedSource]:
    """Is there a compiled build for ``model`` as it is now?"""
    source = generate_for(model, toolchain)
    lib = build_path(build_dir, source) / (source.module_name + _ext_suffix())
    return lib.is_file(), source


def ensure_build(model: Model, build_dir: str | Path = "generated", toolchain: Toolchain | None = None) -> BuildInfo:
    """Reuse the build of ``model`` if its hash exists under ``build_dir``, else compile it."""
    toolchain = toolchain or Toolchain()
    t0 = time.perf_counter()
    source = generate_for(model, toolchain)
    path = build_path(Path(build_dir), source)
    if (path / (source.module_name + _ext_suffix())).is_file():
        log.info("build %s reused (no compile): %s", source.tag, path)
        return BuildInfo(path, source, reused=True, seconds=time.perf_counter() - t0)

    def prepare(tmp: Path) -> list[str]:
        write_sources(source, tmp)
        ffi = cffi.FFI()
        ffi.cdef(source.cdef)
        ffi.set_source(source.module_name, source.preamble)
        module_c = tmp / f"{source.module_name}.c"
        with contextlib.redirect_stdout(io.StringIO()):  # cffi announces "generating ..." on stdout
            ffi.emit_c_code(str(module_c))
        sources = [f for f in source.files if f.endswith(".c")]
        return ["-I.", f"-I{sysconfig.get_paths()['include']}", module_c.name, *sources,
                "-o", source.module_name + _ext_suffix(), "-lm"]

    _compile_atomically(source.tag, path, prepare, toolchain, {"hash": source.hash})
    seconds = time.perf_counter() - t0
    log.info("build %s compiled in %.2f s: %s", source.tag, seconds, path)
    return BuildInfo(path, source, reused=False, seconds=seconds)


def _compile_atomically(tag: str, path: Path, prepare, toolchain: Toolchain, info: dict) -> None:
    """Write sources (``prepare(tmp)`` returns the compiler arguments) and compile them in a
    temporary directory beside ``path``, then rename it to ``path``; nothing is left behind on
    failure, and the BuildError shows the command and the compiler's message."""
    cc = toolchain.path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{tag}-", dir=path.parent))
    try:
        cmd = [cc, *toolchain.cflags, *prepare(tmp)]
        res = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise BuildError(
                f"compiling {tag} failed (exit {res.returncode})\n  command: {' '.join(cmd)}\n  in: {tmp}\n"
                f"  compiler said:\n{res.stderr.strip() or res.stdout.strip()}"
            )
        (tmp / "build.json").write_text(
            json.dumps({"tag": tag, **info, "command": cmd, "toolchain": toolchain.identity}, indent=1) + "\n"
        )
        try:
            tmp.rename(path)
        except OSError:  # another process finished the same build first: theirs is identical
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_sources(source: GeneratedSource, directory: Path) -> None:
    """Write the generated files of ``source`` into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    for fname, text in source.files.items():
        (directory / fname).write_text(text)


_MODULES: dict[str, ModuleType] = {}


def load_module(info: BuildInfo) -> ModuleType:
    """Import the compiled cffi extension of a build (cached per process)."""
    key = str(info.library.resolve())
    if key in _MODULES:
        return _MODULES[key]
    name = info.source.module_name
    loader = importlib.machinery.ExtensionFileLoader(name, key)
    spec = importlib.util.spec_from_file_location(name, key, loader=loader)
    if spec is None:
        raise BuildError(f"cannot load {key}: not an extension module")
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError as exc:
        raise BuildError(f"cannot load build {info.source.tag} from {key}: {exc}; delete the directory to rebuild") from exc
    bad = getattr(module.lib, f"{info.source.model}_check_work")()
    if bad != 0:
        raise BuildError(
            f"build {info.source.tag}: {bad} function(s) need more work memory than the flat wrappers reserve; "
            "this is a cogsym bug, please report it"
        )
    _MODULES[key] = module
    return module


@dataclass(frozen=True)
class SharedLibrary:
    """A plain shared library (no Python module) built from generated C, named by content hash."""

    path: Path
    tag: str
    reused: bool
    seconds: float


def _library_tag(name: str, files: dict[str, str], toolchain: Toolchain) -> tuple[str, str]:
    """(``<name>-<hash16>``, the full content hash) of a shared library built from ``files``."""
    import casadi

    digest = content_hash([toolchain.identity, f"casadi {casadi.__version__}", *(f"{k}\n{v}" for k, v in sorted(files.items()))])
    return f"{name}-{digest[:16]}", digest


def shared_library_current(
    name: str, files: dict[str, str], build_dir: str | Path = "generated", toolchain: Toolchain | None = None
) -> tuple[bool, str]:
    """(whether :func:`ensure_shared_library` would reuse a build of ``files``, its tag), compiling nothing."""
    tag, _ = _library_tag(name, files, toolchain or Toolchain())
    return (Path(build_dir) / tag / f"{name}.so").is_file(), tag


def ensure_shared_library(
    name: str, files: dict[str, str], build_dir: str | Path = "generated", toolchain: Toolchain | None = None
) -> SharedLibrary:
    """Compile ``files`` (name -> C source) into ``<build_dir>/<name>-<hash16>/<name>.so``, or reuse it."""
    toolchain = toolchain or Toolchain()
    t0 = time.perf_counter()
    tag, digest = _library_tag(name, files, toolchain)
    path = Path(build_dir) / tag
    lib = path / f"{name}.so"
    if lib.is_file():
        log.info("build %s reused (no compile): %s", tag, path)
        return SharedLibrary(lib, tag, True, time.perf_counter() - t0)

    def prepare(tmp: Path) -> list[str]:
        for fname, text in files.items():
            (tmp / fname).write_text(text)
        return [*sorted(f for f in files if f.endswith(".c")), "-o", lib.name, "-lm"]

    _compile_atomically(tag, path, prepare, toolchain, {"hash": digest})
    seconds = time.perf_counter() - t0
    log.info("build %s compiled in %.2f s: %s", tag, seconds, path)
    return SharedLibrary(lib, tag, False, seconds)
