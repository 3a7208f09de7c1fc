"""Compile generated sources into a cffi extension and load it: a build is whole or absent.

A build lives in ``<build_dir>/<model>-<hash16>/``; the hash covers the generated
sources, the compiler and its flags, and the CasADi / cffi / Python versions, so an
edited model rebuilds and an unchanged one is reused. Its record ``build.json``
holds the hash, the compile commands and the sha256 of every file, the compiled
library included. A build is reused only when it verifies: the record names the
hash, every file has its recorded sha256, and the sources are those the model
generates now (:func:`verify`). A build that does not (truncated library, edited
source, lost record) is *corrupt*: ``python build.py --check`` says so and exits
non-zero, and the next use removes and recompiles it, saying so. An extension is
never loaded unverified.

Builds are compiled in an owned temporary directory beside the final one, loaded
once in a child process (a library that does not load is an error, not an
install), recorded and renamed into place; an interrupted compile leaves nothing
under the final name, and the temporary directories of dead builds are removed
by the next build.

Each C source is compiled to an object with the toolchain's flags
(:data:`cogsym.compile.toolchain.CFLAGS`) and ``-c``, with Python's include directory, up
to one per core at a time (a large model's Functions come in several files,
:func:`cogsym.codegen.functions.split_functions`, so that a large model's parts
compiles in parallel), then linked; a missing
compiler raises :class:`~cogsym.errors.CompilerNotFoundError`, a failed compile
:class:`~cogsym.errors.BuildError` showing the command and the compiler's message,
and a build directory that cannot be written a BuildError naming it and the ways out.
While a compile runs, a line on stderr says what is compiled and where, and every few
seconds how long it has taken (:func:`cogsym.progress.ticking`).

Where builds live (:func:`default_build_dir`): ``build_dir`` when given (``--build-dir``),
else ``$COGSYM_BUILD_DIR``, else ``generated/`` of the cogsym checkout that is running
(an editable install), else the user's cache directory (``platformdirs.user_cache_dir``).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import io
import json
import logging
import os
import subprocess
import sys
import sysconfig
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import cffi

from cogsym.codegen.functions import COLD_OPTIMISATION, GeneratedSource, content_hash, generate
from cogsym.compile.toolchain import Toolchain
from cogsym.errors import BuildError
from cogsym.progress import ticking
from cogsym.files import TEMP_SUFFIX, digest_tree, install_dir, locked, owned_workdir, remove_stale, write_text
from cogsym.symbolic.model import Model

log = logging.getLogger("cogsym.compile")

#: the cogsym checkout this package runs from, if it is one (build.py beside the package)
_CHECKOUT = Path(__file__).resolve().parents[2]


def default_build_dir(build_dir: str | Path | None = None) -> Path:
    """Where builds live: ``build_dir`` if given, else ``$COGSYM_BUILD_DIR``, else the running
    checkout's ``generated/``, else ``<user cache>/cogsym/builds``."""
    if build_dir is not None:
        return Path(build_dir)
    if os.environ.get("COGSYM_BUILD_DIR"):
        return Path(os.environ["COGSYM_BUILD_DIR"])
    if (_CHECKOUT / "build.py").is_file() and (_CHECKOUT / "pyproject.toml").is_file():
        return _CHECKOUT / "generated"
    import platformdirs

    return Path(platformdirs.user_cache_dir("cogsym")) / "builds"


@dataclass(frozen=True)
class CompileJob:
    """What a build compiles (files in its temporary directory): each C source to an object file,
    in parallel on up to every core, then one link into the shared library ``output``."""

    sources: tuple[str, ...]
    output: str
    includes: tuple[str, ...] = ()
    libs: tuple[str, ...] = ("-lm",)
    #: the sources compiled at COLD_OPTIMISATION instead of the toolchain's -O level
    cold: tuple[str, ...] = ()

    def commands(self, cc: str, cflags: tuple[str, ...]) -> tuple[list[list[str]], list[str]]:
        """(one compile command per source, in order, the link command)."""
        cold_flags = tuple(COLD_OPTIMISATION if f.startswith("-O") else f for f in cflags)
        objects = [Path(src).with_suffix(".o").name for src in self.sources]
        compiles = [[cc, *(cold_flags if src in self.cold else cflags), "-c", *self.includes, src, "-o", obj]
                    for src, obj in zip(self.sources, objects)]
        return compiles, [cc, *cflags, *objects, "-o", self.output, *self.libs]


def _compile(job: CompileJob, cc: str, cflags: tuple[str, ...], cwd: Path, tag: str) -> list[list[str]]:
    """Run ``job`` in ``cwd`` (the compiles side by side, one per core); its commands, or
    BuildError naming the first that failed and what the compiler said. Objects are removed."""
    compiles, link = job.commands(cc, cflags)

    def run(cmd: list[str]) -> subprocess.CompletedProcess:
        return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)

    def check(cmd: list[str], res: subprocess.CompletedProcess) -> None:
        if res.returncode != 0:
            raise BuildError(
                f"compiling {tag} failed (exit {res.returncode})\n  command: {' '.join(cmd)}\n  in: {cwd}\n"
                f"  compiler said:\n{res.stderr.strip() or res.stdout.strip()}"
            )

    with ThreadPoolExecutor(max_workers=max(1, min(len(compiles), os.cpu_count() or 1))) as pool:
        for cmd, res in zip(compiles, list(pool.map(run, compiles))):
            check(cmd, res)
    check(link, run(link))
    for cmd in compiles:
        (cwd / cmd[-1]).unlink(missing_ok=True)
    return [*compiles, link]


@dataclass(frozen=True)
class BuildInfo:
    """Where a build is, its hash, and whether it was reused or compiled now."""

    path: Path
    source: GeneratedSource
    reused: bool
    seconds: float
    #: why an existing build was found corrupt and compiled again (None: it was not)
    repaired: str | None = None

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


# ---------------------------------------------------------------------------- verified builds
#: the build record: tag, hash, compile command, toolchain and the sha256 of every file
RECORD = "build.json"


@dataclass(frozen=True)
class BuildStatus:
    """What is on disk for one build: ``state`` is ``"current"``, ``"missing"`` or ``"corrupt"``."""

    tag: str
    path: Path
    state: str
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.state == "current"

    def describe(self) -> str:
        return {"current": "current", "missing": "MISSING or STALE"}.get(self.state, f"CORRUPT ({self.reason})")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def verify(path: Path, tag: str, digest: str, expected: dict[str, str]) -> BuildStatus:
    """Check the build in ``path`` against its record and against ``expected`` (file name ->
    text: the sources the model generates now). Whole means: a record naming this hash,
    every recorded file present with its recorded sha256 (the compiled library included),
    and every expected source recorded with the sha256 of its expected text."""

    def corrupt(why: str) -> BuildStatus:
        return BuildStatus(tag, path, "corrupt", why)

    if not path.is_dir():
        return BuildStatus(tag, path, "missing")
    try:
        record = json.loads((path / RECORD).read_text())
    except FileNotFoundError:
        return corrupt(f"no {RECORD}")
    except (OSError, ValueError) as exc:
        return corrupt(f"{RECORD} unreadable: {exc}")
    if not isinstance(record, dict) or not isinstance(record.get("files"), dict):
        return corrupt(f"{RECORD} has no file hashes (written by an older cogsym, or edited)")
    files = record["files"]
    if record.get("hash") != digest:
        return corrupt(f"{RECORD} names hash {str(record.get('hash'))[:16]}, not {digest[:16]}")
    for name, text in expected.items():
        if files.get(name) != _sha256(text.encode()):
            return corrupt(f"{name} is not the source this build is named for")
    for name, sha in files.items():
        try:
            data = (path / name).read_bytes()
        except OSError:
            return corrupt(f"{name} is missing")
        if _sha256(data) != sha:
            return corrupt(f"{name} was changed after the build (sha256 differs)")
    return BuildStatus(tag, path, "current")


def check_build(model: Model, build_dir: str | Path | None = None,
                toolchain: Toolchain | None = None) -> tuple[BuildStatus, GeneratedSource]:
    """Is there a whole build for ``model`` as it is now under ``build_dir`` (:func:`default_build_dir`)?
    (Nothing is compiled or written.)"""
    source = generate_for(model, toolchain)
    return verify(build_path(default_build_dir(build_dir), source), source.tag, source.hash, source.files), source


def ensure_build(model: Model, build_dir: str | Path | None = None, toolchain: Toolchain | None = None) -> BuildInfo:
    """Reuse the verified build of ``model`` under ``build_dir`` (:func:`default_build_dir`), else
    compile it.

    A build that fails :func:`verify` (truncated library, edited source, lost record) is
    reported in ``BuildInfo.repaired`` and the log, removed and compiled again."""
    toolchain = toolchain or Toolchain()
    t0 = time.perf_counter()
    status, source = check_build(model, default_build_dir(build_dir), toolchain)
    if status.ok:
        log.info("build %s reused (no compile): %s", source.tag, status.path)
        return BuildInfo(status.path, source, reused=True, seconds=time.perf_counter() - t0)

    def prepare(tmp: Path) -> CompileJob:
        write_sources(source, tmp)
        ffi = cffi.FFI()
        ffi.cdef(source.cdef)
        ffi.set_source(source.module_name, source.preamble)
        module_c = tmp / f"{source.module_name}.c"
        with contextlib.redirect_stdout(io.StringIO()):  # cffi announces "generating ..." on stdout
            ffi.emit_c_code(str(module_c))
        # the largest sources first, so that the compiles side by side finish together
        sources = sorted((f for f in source.files if f.endswith(".c")), key=lambda f: -len(source.files[f]))
        return CompileJob((*sources, module_c.name), source.module_name + _ext_suffix(),
                          ("-I.", f"-I{sysconfig.get_paths()['include']}"),
                          cold=tuple(f for f in sources if f.startswith(f"{source.model}_cold")))

    probe = _PROBE_EXTENSION.format(name=source.module_name, lib=source.module_name + _ext_suffix(),
                                    check=f"{source.model}_check_work")
    repaired = _build(status, source.hash, source.files, prepare, toolchain, probe)
    seconds = time.perf_counter() - t0
    if repaired is None:  # another process installed it while this one waited for the lock
        log.info("build %s reused (another process compiled it): %s", source.tag, status.path)
        return BuildInfo(status.path, source, reused=True, seconds=seconds)
    log.info("build %s compiled in %.2f s: %s", source.tag, seconds, status.path)
    return BuildInfo(status.path, source, reused=False, seconds=seconds, repaired=repaired or None)


def outcome(build) -> str:
    """How a build (BuildInfo or SharedLibrary) came to be: reused, compiled, or repaired."""
    if build.reused:
        return "reused (no compile)"
    if build.repaired:
        return f"was corrupt ({build.repaired}): rebuilt, compiled in {build.seconds:.2f} s"
    return f"compiled in {build.seconds:.2f} s"


# The compiled library is loaded in a child process before it is installed, so that
# "compiled" is said only of a library that loads (and a crash cannot take the caller down).
_PROBE_EXTENSION = (
    "import importlib.machinery as m, importlib.util as u\n"
    "l = m.ExtensionFileLoader({name!r}, {lib!r}); s = u.spec_from_file_location({name!r}, {lib!r}, loader=l)\n"
    "mod = u.module_from_spec(s); l.exec_module(mod)\n"
    "raise SystemExit(0 if mod.lib.{check}() == 0 else 3)\n"
)
_PROBE_LIBRARY = "import ctypes\nctypes.CDLL('./{lib}')\n"


def _build(status: BuildStatus, digest: str, expected: dict[str, str], prepare, toolchain: Toolchain,
           probe: str) -> str | None:
    """Compile in an owned temporary directory beside ``status.path`` and rename it into place.

    ``prepare(tmp)`` writes the sources and returns the :class:`CompileJob`. The whole of
    it runs under an exclusive lock on ``.<tag>.lock``, and the build is verified again
    once the lock is held: concurrent users of one build compile it once, and a good
    build is never removed (only one found corrupt under the lock). Before the rename
    the library is loaded by ``probe`` in a child process and every file is recorded
    with its sha256; after it the installed build is verified. The temporary
    directories of dead builds are removed; a failure leaves nothing behind and says
    why (command and compiler message).

    Returns None if a whole build was found once the lock was held (nothing compiled),
    else the reason the previous build was corrupt ("" if there was none)."""
    path, tag = status.path, status.tag
    cc = toolchain.path()
    with contextlib.ExitStack() as stack:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            stack.enter_context(locked(path.parent / f".{tag}.lock"))
        except OSError as exc:
            raise _unwritable(path.parent, exc) from None
        status = verify(path, tag, digest, expected)
        if status.ok:
            return None
        _compile_and_install(status, digest, expected, prepare, toolchain, probe, cc)
        return status.reason


def _unwritable(parent: Path, exc: OSError) -> BuildError:
    return BuildError(
        f"cannot write builds into {parent}: {exc.strerror or exc}. Pass --build-dir DIR (build_dir=...) "
        "to build elsewhere, or --backend casadi (backend='casadi') to run without compiling"
    )


def _compile_and_install(status: BuildStatus, digest: str, expected, prepare, toolchain: Toolchain, probe: str,
                         cc: str) -> None:
    path, tag, parent = status.path, status.tag, status.path.parent
    # dead builds of any model: ".<model>-<hash16>-<random>" and ".<tag>.discard-<pid>-<hex>"
    remove_stale(parent, rf"\.[A-Za-z0-9_.]+-[0-9a-f]{{16}}(-{TEMP_SUFFIX}|\.discard-[0-9]+-[0-9a-f]{{8}})")
    with owned_workdir(parent, f".{tag}-", lambda exc: _unwritable(parent, exc)) as tmp:
        job = prepare(tmp)
        with ticking(f"compiling {tag} ({len(job.sources)} C files) into {parent}/", f"compiled {tag}"):
            cmds = _compile(job, cc, toolchain.cflags, tmp, tag)
        loaded = subprocess.run([sys.executable, "-c", probe], cwd=tmp, capture_output=True, text=True, check=False)
        if loaded.returncode != 0:
            raise BuildError(
                f"build {tag} compiled but its library does not load (exit {loaded.returncode}):\n"
                f"{loaded.stderr.strip()[-2000:]}"
            )
        record = {"tag": tag, "hash": digest, "commands": cmds, "toolchain": toolchain.identity,
                  "files": digest_tree(tmp, exclude=(RECORD,))}
        (tmp / RECORD).write_text(json.dumps(record, indent=1) + "\n")
        if status.state == "corrupt":
            log.warning("build %s was corrupt (%s): removed, rebuilding", tag, status.reason)
        install_dir(tmp, path)
    after = verify(path, tag, digest, expected)
    if not after.ok:
        raise BuildError(f"build {tag} was installed in {path} but does not verify: {after.describe()}")


def write_sources(source: GeneratedSource, directory: Path) -> None:
    """Write the generated files of ``source`` into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    for fname, text in source.files.items():
        write_text(directory / fname, text)


_MODULES: dict[str, ModuleType] = {}


def load_module(info: BuildInfo) -> ModuleType:
    """Import the compiled cffi extension of a build (cached per process)."""
    key = str(info.library.resolve())
    if key in _MODULES:
        return _MODULES[key]
    status = verify(info.path, info.source.tag, info.source.hash, info.source.files)
    if not status.ok:
        raise BuildError(
            f"build {info.source.tag} in {info.path} is {status.describe()}: not loaded. "
            "ensure_build (or any cogsym command) rebuilds it"
        )
    name = info.source.module_name
    loader = importlib.machinery.ExtensionFileLoader(name, key)
    spec = importlib.util.spec_from_file_location(name, key, loader=loader)
    if spec is None:
        raise BuildError(f"cannot load {key}: not an extension module")
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError as exc:
        raise BuildError(f"cannot load build {info.source.tag} from {key}: {exc}") from exc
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
    repaired: str | None = None


#: the shared libraries this process opened, by path: (ffi, lib)
_LIBRARIES: dict[str, tuple] = {}


def open_library(lib: SharedLibrary, cdef: str) -> tuple:
    """(ffi, lib) of a compiled :class:`SharedLibrary` through cffi's ABI mode, its declarations
    ``cdef``: opened once per path in a process."""
    import cffi

    key = str(lib.path.resolve())
    if key not in _LIBRARIES:
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        _LIBRARIES[key] = (ffi, ffi.dlopen(key))
    return _LIBRARIES[key]


def _library_tag(name: str, files: dict[str, str], toolchain: Toolchain, includes: tuple[str, ...] = (),
                 libs: tuple[str, ...] = ("-lm",)) -> tuple[str, str]:
    """(``<name>-<hash16>``, the full content hash) of a shared library built from ``files`` (and,
    when not the defaults, compiled with ``includes`` and linked with ``libs``)."""
    import casadi

    link = [] if (tuple(includes), tuple(libs)) == ((), ("-lm",)) else [" ".join(includes), " ".join(libs)]
    digest = content_hash([toolchain.identity, f"casadi {casadi.__version__}",
                           *(f"{k}\n{v}" for k, v in sorted(files.items())), *link])
    return f"{name}-{digest[:16]}", digest


def check_shared_library(
    name: str, files: dict[str, str], build_dir: str | Path | None = None, toolchain: Toolchain | None = None, *,
    includes: tuple[str, ...] = (), libs: tuple[str, ...] = ("-lm",)
) -> BuildStatus:
    """What :func:`ensure_shared_library` would find for ``files`` (compiling nothing)."""
    tag, digest = _library_tag(name, files, toolchain or Toolchain(), includes, libs)
    return verify(default_build_dir(build_dir) / tag, tag, digest, files)


def ensure_shared_library(
    name: str, files: dict[str, str], build_dir: str | Path | None = None, toolchain: Toolchain | None = None, *,
    includes: tuple[str, ...] = (), libs: tuple[str, ...] = ("-lm",)
) -> SharedLibrary:
    """Compile ``files`` (name -> C source) into ``<build_dir>/<name>-<hash16>/<name>.so``, or
    reuse it when it verifies (see :func:`verify`; a corrupt one is compiled again). ``includes``
    are added to each compile, ``libs`` end the link (both enter the hash)."""
    toolchain = toolchain or Toolchain()
    t0 = time.perf_counter()
    tag, digest = _library_tag(name, files, toolchain, includes, libs)
    status = verify(default_build_dir(build_dir) / tag, tag, digest, files)
    lib = status.path / f"{name}.so"
    if status.ok:
        log.info("build %s reused (no compile): %s", tag, status.path)
        return SharedLibrary(lib, tag, True, time.perf_counter() - t0)

    def prepare(tmp: Path) -> CompileJob:
        for fname, text in files.items():
            (tmp / fname).write_text(text)
        return CompileJob(tuple(sorted(f for f in files if f.endswith(".c"))), lib.name, tuple(includes), tuple(libs))

    repaired = _build(status, digest, files, prepare, toolchain, _PROBE_LIBRARY.format(lib=lib.name))
    seconds = time.perf_counter() - t0
    if repaired is None:
        return SharedLibrary(lib, tag, True, seconds)
    log.info("build %s compiled in %.2f s: %s", tag, seconds, status.path)
    return SharedLibrary(lib, tag, False, seconds, repaired=repaired or None)
