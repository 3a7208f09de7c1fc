"""Files that are whole or absent: atomic writes, owned temporary directories, writability probes.

Every file cogsym writes goes through :func:`atomic_open` (or :func:`write_text`):
the content is written to a hidden temporary name in the target's directory
(``.<name>.tmp-<pid>-<token>``) and moved onto the final name with ``os.replace``,
which POSIX makes atomic; an exception (Ctrl-C included) removes the temporary
file. A reader therefore sees the previous file or the new one, never a part.

Directories that are filled and then renamed into place (builds, the staging
directory of ``cogsym run``, an export) are made by :func:`owned_workdir` (an
:func:`owned_tempdir`, removed if the block that fills it raises), which records the
owning process (``.owner``: host and pid). :func:`remove_stale` removes such directories whose owner is dead (same host) or, without an owner record,
older than :data:`STALE_AGE_S`; a live owner's directory is never touched.

:func:`staged_output` gives a command (``cogsym run``, ``cogsym compare``) a staging
directory whose files replace those of the results directory only when the command
has finished, with a marker file (``summary.json``) that lists them, written last.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import secrets
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from cogsym.errors import DISK_FULL_ERRNOS, DiskFullError, ParameterError
from cogsym.interrupts import held, pause_point

OWNER = ".owner"
#: a temporary directory without an owner record (an older cogsym, or an owner record
#: that was never written) is taken for dead after this long; no build takes an hour
STALE_AGE_S = 3600.0
#: the random part ``tempfile.mkdtemp`` appends to a prefix
TEMP_SUFFIX = "[a-z0-9_]{8}"


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", needed: int | None = None, **kwargs) -> Iterator[IO]:
    """``open(path, mode)`` whose content appears under ``path`` only when the block completes (its
    directory made if need be).

    A full disk (ENOSPC, or a quota's EDQUOT) while writing is a :class:`~cogsym.errors.DiskFullError`
    naming ``path`` and the space it needed (``needed`` bytes when the caller knows them, else at
    least what had been written); the temporary file is removed, so the old file stays."""
    if not mode.startswith("w"):
        raise ValueError(f"atomic_open writes whole files: mode {mode!r} must start with 'w'")
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        written = _size(tmp)
        with contextlib.suppress(OSError):
            tmp.unlink()
        if exc.errno in DISK_FULL_ERRNOS and not isinstance(exc, DiskFullError):
            raise disk_full(path, needed if needed is not None else written, at_least=needed is None) from exc
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def disk_full(path: str | Path, needed: int | None = None, *, at_least: bool = False,
              whole: bool = True) -> DiskFullError:
    """The :class:`~cogsym.errors.DiskFullError` of a write to ``path`` that found its file system
    full: the path, the space it needed (``needed`` bytes; ``at_least``: only what had been written
    when it failed) and what is free there; ``whole``: the write left nothing half-written (an atomic write's)."""
    free = free_bytes(Path(path).parent)
    need = "" if not needed else (f" after {size_text(needed)} of it had been written" if at_least else
                                   f", needing {size_text(needed)}")
    has = "" if free is None else f" ({size_text(free)} free there)"
    return DiskFullError(f"disk full: writing {path} failed{need}{has}"
                         + ("; nothing was half-written" if whole else "")
                         + ": free some space and run the same command again")


def free_bytes(path: str | Path) -> int | None:
    """The bytes free on the file system of ``path`` (or of its nearest existing ancestor); None if
    that cannot be read."""
    try:
        return shutil.disk_usage(first_existing(Path(path))).free
    except OSError:
        return None


def size_text(size: float) -> str:
    """A size in bytes as ``1.23 MB`` (10^6 bytes), ``4.5 kB`` below 0.1 MB, ``12.3 GB`` from 10 GB,
    ``12.3 TB`` from 10 TB."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9)):
        if size >= 10 * scale:
            return f"{size / scale:.1f} {unit}"
    return f"{size / 1e6:.2f} MB" if size >= 1e5 else f"{size / 1e3:.1f} kB"


def fsync_dir(directory: str | Path) -> None:
    """Flush ``directory``'s entries (names made, renamed or removed) to disk."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


@contextlib.contextmanager
def locked(lock_path: Path, wait: bool = True) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``lock_path`` (created if need be) for the block;
    ``wait=False``: raise BlockingIOError at once if another process holds it.

    The kernel releases it when the process dies, so a killed holder never blocks the
    next one. The lock file itself stays (a few bytes, hidden): removing it while another
    process waits on it would let two processes hold "the" lock at once."""
    import fcntl

    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        yield
    finally:
        os.close(fd)


def owned_tempdir(parent: Path, prefix: str) -> Path:
    """A new directory ``parent/<prefix><random>`` with an owner record (this host, this pid)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    (tmp / OWNER).write_text(json.dumps({"host": socket.gethostname(), "pid": os.getpid()}) + "\n")
    return tmp


@contextlib.contextmanager
def owned_workdir(parent: Path, prefix: str, unwritable: Callable[[OSError], Exception] | None = None) -> Iterator[Path]:
    """An :func:`owned_tempdir` for the block, removed if the block raises, Ctrl-C included: the
    interrupts are held while the directory is made (:func:`cogsym.interrupts.held`), so one that comes the moment it
    exists lands inside the block. A block that renames it into place (:func:`install_dir`) leaves
    nothing to remove. ``unwritable`` maps an OSError of the creation to the error to raise."""
    path = None
    try:
        with held():
            try:
                path = owned_tempdir(parent, prefix)
            except OSError as exc:
                if unwritable is None:
                    raise
                raise unwritable(exc) from None
        yield path
    except BaseException:
        if path is not None:
            shutil.rmtree(path, ignore_errors=True)
        raise


def _young(directory: Path) -> bool:
    try:
        return time.time() - directory.stat().st_mtime < STALE_AGE_S
    except OSError:
        return False


def _owner_alive(directory: Path) -> bool:
    try:
        owner = json.loads((directory / OWNER).read_text())
        host, pid = str(owner["host"]), int(owner["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return _young(directory)
    if host != socket.gethostname():
        # another machine's process (a shared build directory): judged by age only
        return _young(directory)
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return True


def remove_stale(parent: Path, pattern: str) -> list[Path]:
    """Remove the directories in ``parent`` whose names match the regular expression
    ``pattern`` (in full) and whose owner is dead; returns them.

    Only names cogsym makes should match ``pattern`` (a user may point a build directory
    at any folder). Errors (a read-only parent, a directory removed meanwhile) are
    ignored: cleaning up is never a reason to fail."""
    removed = []
    regex = re.compile(pattern)
    with contextlib.suppress(OSError):
        for d in Path(parent).iterdir():
            if regex.fullmatch(d.name) and d.is_dir() and not d.is_symlink() and not _owner_alive(d):
                shutil.rmtree(d, ignore_errors=True)
                if not d.exists():
                    removed.append(d)
    return removed


def discard_dir(path: Path) -> None:
    """Remove the directory ``path``: renamed aside first (atomic), so that no reader ever
    sees it half-deleted; a directory that another process removed meanwhile is no error."""
    aside = path.with_name(f".{path.name}.discard-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return
    shutil.rmtree(aside, ignore_errors=True)


def install_dir(tmp: Path, path: Path) -> None:
    """Put the filled :func:`owned_tempdir` ``tmp`` in place as ``path``: its owner record
    goes, a directory already at ``path`` is discarded (:func:`discard_dir`), and ``tmp``
    is renamed to ``path``, so ``path`` is the old directory, absent, or the new one."""
    (tmp / OWNER).unlink()
    discard_dir(path)
    tmp.rename(path)


def first_existing(path: Path) -> Path:
    """``path`` or its nearest existing ancestor."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_file(path: str | Path, what: str, suffixes: tuple[str, ...], flag: str = "--out") -> Path:
    """``path`` as a Path if it names a ``what`` (a file ending in one of ``suffixes``) that can be
    written (its directory exists or can be made, and files can be created there), else
    ParameterError saying which (and to choose another ``flag``). Nothing is created."""
    path = Path(path)
    names = " or ".join(suffixes)
    if path.suffix not in suffixes:
        raise ParameterError(f"{what} {path}: the name must end in {names}")
    if path.is_dir():
        raise ParameterError(f"{what} {path} is a directory: name a file ending in {names}")
    why = unwritable_reason(path.parent)
    if why is not None:
        raise ParameterError(f"{what} {path} cannot be written: {why}; choose another {flag}")
    return path


def unwritable_reason(directory: str | Path) -> str | None:
    """Why files cannot be created in ``directory`` (made on demand), or None if they can.

    Nothing is created: the nearest existing ancestor must be a directory in which a
    temporary file can be made (a real probe, since ``os.access`` says yes to root on
    a read-only directory whatever the file system will do)."""
    directory = Path(directory)
    base = first_existing(directory)
    if not base.is_dir():
        return f"{base} is not a directory"
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as exc:
        return f"cannot create files in {base}: {exc.strerror or exc}"
    return None


# ---------------------------------------------------------------------------- staged output directories
def digest_tree(directory: Path, exclude: tuple[str, ...] = ()) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``directory`` (owner records and ``exclude`` left out)."""
    directory = Path(directory)
    out = {}
    for p in sorted(directory.rglob("*")):
        rel = p.relative_to(directory).as_posix()
        if p.is_file() and p.name != OWNER and rel not in exclude:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _listed(record_path: Path) -> set[str]:
    """The files a marker lists (``{"files": {relative path: sha256}}``), or none if unreadable."""
    try:
        files = json.loads(record_path.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    return {f for f in files if isinstance(f, str) and not f.startswith("/") and ".." not in Path(f).parts}


@dataclass
class Stage:
    """A staging directory (``path``) and what its marker will say besides the files (``summary``)."""

    path: Path
    summary: dict = field(default_factory=dict)


def check_output_dir(out: str | Path) -> None:
    """ParameterError unless results can be staged beside ``out`` and moved into it (both
    ``out``, followed if it is a symlink, and its parent must take new files). Nothing is created."""
    real = Path(out).resolve()
    for where in (real, real.parent):
        why = unwritable_reason(where)
        if why is not None:
            raise ParameterError(f"output directory {out} cannot be written: {why}; choose another --out")


@contextlib.contextmanager
def staged_output(out: str | Path, marker: str) -> Iterator[Stage]:
    """Yield a :class:`Stage` beside ``out``; when the block completes, install it into ``out``.

    The block writes every file into ``stage.path`` and puts what the marker should
    record in ``stage.summary``. When it completes, the marker is written: the summary
    with ``"files"`` mapping every file's relative path to its sha256
    (:func:`digest_tree`). Installing removes ``out/marker`` first, moves each file onto
    its final name (``os.replace``), removes the files the previous marker listed that
    this one does not, and moves the marker in last: a directory whose marker is
    present is one complete run, and other files in ``out`` (another command's) are
    kept. An exception (Ctrl-C included) before the install leaves ``out`` untouched and
    removes the stage. During the install the interrupts are held (:func:`cogsym.interrupts.held`),
    so a signal lets it end; a failure or a SIGKILL during it (a few renames) leaves ``out``
    without its marker, so that it does not pass for a complete run, and with a journal of the
    files involved, which the next install cleans by (:func:`_install_stage`). Installs into one
    directory are serialised by a lock (``.<name>.lock`` beside it).
    """
    given = Path(out)
    check_output_dir(given)
    out = given.resolve()  # a symlinked --out: stage beside its target, on the same file system

    def unwritable(exc: OSError) -> ParameterError:
        return ParameterError(f"output directory {given} cannot be written: {exc.strerror or exc}; choose another --out")

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise unwritable(exc) from None
    remove_stale(out.parent, rf"\.{re.escape(out.name)}\.staging-{TEMP_SUFFIX}")
    with owned_workdir(out.parent, f".{out.name}.staging-", unwritable) as path:
        stage = Stage(path)
        try:
            yield stage
            files = digest_tree(stage.path)
            write_text(stage.path / marker, json.dumps(stage.summary | {"files": files}, indent=1, default=float) + "\n")
            pause_point("staged")
            # one install at a time into one directory: two runs into the same --out never interleave;
            # an interrupt waits for the install's few renames to end
            with locked(out.parent / f".{out.name}.lock"), held():
                try:
                    _install_stage(stage.path, out, marker, set(files))
                except OSError as exc:
                    if exc.errno not in DISK_FULL_ERRNOS:
                        raise
                    raise DiskFullError(f"disk full while moving the results into {given}: it holds no {marker} now "
                                        "(not a complete run), and the next run into it removes what this one moved: "
                                        "free some space and run the same command again") from exc
        finally:
            shutil.rmtree(stage.path, ignore_errors=True)


def _install_stage(stage: Path, out: Path, marker: str, new: set[str]) -> None:
    """Move the stage's files into ``out`` (see :func:`staged_output`). A journal
    (``.<marker>.installing``, listing the old and the new files) lives in ``out`` while the
    marker is absent: an install that a SIGKILL or a power cut stopped leaves it, and the next
    install removes every file it lists that the new run does not write."""
    out.mkdir(parents=True, exist_ok=True)
    journal = out / f".{marker}.installing"
    old = _listed(out / marker) | _listed(journal)
    write_text(journal, json.dumps({"files": sorted(old | new)}) + "\n")
    fsync_dir(out)  # the journal is on disk before the marker goes
    with contextlib.suppress(FileNotFoundError):
        (out / marker).unlink()
    for i, rel in enumerate(sorted(new)):
        if i == len(new) // 2:
            pause_point("install")
        dst = out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(stage / rel, dst)
    for rel in sorted(old - new - {marker}):
        with contextlib.suppress(OSError):
            (out / rel).unlink()
    os.replace(stage / marker, out / marker)
    journal.unlink()
