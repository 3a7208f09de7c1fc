"""How a command ends: its exit code and one line on stderr, whatever stopped it.

:func:`run_command` runs a command-line entry point's body (``cogsym ...``, ``build.py``)
with SIGTERM and SIGHUP raising as Ctrl-C does (:func:`cogsym.interrupts.handled`) and maps
its ending to the exit codes of :mod:`cogsym.errors`: 2 and the message of a
:class:`~cogsym.errors.CogsymError`; 3 and one line for a full disk, whichever code wrote;
3 and its message for a part of a campaign that read back otherwise than written; 128 + N for signal N, with a line that says where the results are. The line is best effort:
a terminal that hung up (SIGHUP) cannot take it, and the exit code still says what happened.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from cogsym.errors import DISK_FULL_ERRNOS, EXIT_BAD_INPUT, EXIT_DISK_FULL, CogsymError, DiskFullError, StoreError
from cogsym.files import disk_full
from cogsym.interrupts import exit_code, handled, interrupt_in


def say(line: str) -> None:
    """Print ``line`` on stderr, unless stderr is gone (a hung-up terminal, a closed pipe)."""
    try:
        print(line, file=sys.stderr)
    except OSError:
        pass


def run_command(prog: str, body: Callable[[], int], *, where: Callable[[], str] = lambda: "",
                out: object = None) -> int:
    """``body()``'s exit code, or the code of what stopped it (see the module docstring); ``where``
    says after "interrupted" where the results are, ``out`` is the path a full disk names when the
    failing write did not."""
    try:
        with handled():
            return body()
    except (DiskFullError, StoreError) as exc:
        say(f"{prog}: error: {exc}")
        return EXIT_DISK_FULL
    except CogsymError as exc:
        say(f"{prog}: error: {exc}")
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        if not _stdout_gone():  # another pipe (a cluster's connection): an error like any other
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the reader went away (cogsym rows | head)
        return 0
    except KeyboardInterrupt as exc:
        return _interrupted(prog, exc, where)
    except Exception as exc:
        if (interrupt := interrupt_in(exc)) is not None:  # Ctrl-C inside a C extension's import or cleanup
            return _interrupted(prog, interrupt, where)
        if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:  # a write no cogsym code wrapped
            say(f"{prog}: error: {disk_full(exc.filename or out or '.', whole=False)}")
            return EXIT_DISK_FULL
        raise


def _stdout_gone() -> bool:
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return True
    return False


def _interrupted(prog: str, exc: KeyboardInterrupt, where: Callable[[], str]) -> int:
    say(f"\n{prog}: interrupted{f' ({exc})' if str(exc) else ''}{where()}")
    return exit_code(exc)
