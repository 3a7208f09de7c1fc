"""Interrupts: Ctrl-C, SIGTERM and SIGHUP end a command the same way, and a few steps hold them.

A command-line entry point runs inside :func:`handled`. SIGTERM (what ``timeout``,
``docker stop``, Slurm and a Dask nanny send) and SIGHUP (a closed terminal or SSH
session) then raise :class:`Interrupted`, a ``KeyboardInterrupt``, as Python's own
handler does for SIGINT: every guard written against Ctrl-C (atomic files, staged
results, builds installed by rename) covers the three. A command ends with exit code
``128 + signal number`` (:func:`exit_code`: 130, 143, 129).

:func:`held` defers the three signals over a short step that must not be cut (a
directory made and recorded, a figure drawn, a results directory installed); the
signal is delivered when the step ends.

:func:`pause_point` marks a phase where a test may stop a command: with
``COGSYM_PAUSE_AT=<phase>`` in its environment the command writes
``$COGSYM_PAUSE_FILE`` on reaching the phase and waits there (at most
:data:`PAUSE_S`) for a signal, so that a test interrupts each phase, not a moment
guessed from timings. Without the variable it does nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

#: the signals a command treats as "stop now, leave every result whole"
SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                if s is not None)
PAUSE_AT, PAUSE_FILE = "COGSYM_PAUSE_AT", "COGSYM_PAUSE_FILE"
#: how long a paused command waits for its signal before it goes on
PAUSE_S = 60.0


class Interrupted(KeyboardInterrupt):
    """The command was stopped by ``signum`` (SIGTERM or SIGHUP; Ctrl-C raises a plain
    KeyboardInterrupt)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


def _raise(signum, frame) -> None:
    raise Interrupted(signum)


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """Over the block, SIGTERM and SIGHUP raise :class:`Interrupted` (a command's whole run); the
    previous handlers come back after it. In the main thread only (only it may set handlers); a
    signal that was ignored, as ``nohup`` ignores SIGHUP, stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS if s != signal.SIGINT}
    for s, h in previous.items():
        if h not in (signal.SIG_IGN, None):
            signal.signal(s, _raise)
    try:
        yield
    finally:
        for s, h in previous.items():
            if h not in (signal.SIG_IGN, None):
                signal.signal(s, h)


def exit_code(exc: BaseException) -> int:
    """The exit code of a command ended by ``exc`` (a KeyboardInterrupt): 128 + its signal."""
    return 128 + getattr(exc, "signum", int(signal.SIGINT))


def interrupt_in(exc: BaseException | None) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or :class:`Interrupted`) in ``exc``'s chain of causes and contexts,
    if any: an extension module whose import or cleanup an interrupt cut raises another error
    from it (ImportError "initialization failed", numpy's zip writer's ValueError)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


#: what each signal did before the outermost :func:`held` block (its handler then forwards to it)
_saved: dict[int, object] = {}
#: how many :func:`held` blocks are open, and the signals they recorded
_depth = 0
_caught: list[tuple[int, object]] = []


def _forward(signum: int, frame) -> None:
    """Do what ``signum`` did before :func:`held` took it."""
    handler = _saved.get(signum, signal.SIG_DFL)
    if callable(handler):
        handler(signum, frame)
    elif handler == signal.SIG_DFL:
        signal.signal(signum, signal.SIG_DFL)
        signal.raise_signal(signum)


def _dispatch(signum: int, frame) -> None:
    """The handler of a held signal: recorded while a block is open, forwarded otherwise (so that
    one left installed, by an interrupt between two restores, still does what it did)."""
    if _depth > 0:
        _caught.append((signum, frame))
    else:
        _forward(signum, frame)


@contextlib.contextmanager
def held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP over the block: one that comes is recorded and, when the
    outermost such block ends, delivered to the handler that was in place (only the first, if
    several came).

    In the main thread only (Python runs handlers there, and only it may set them); elsewhere
    nothing is held. A handler, not a blocked signal mask: a process-directed signal goes to any
    thread that does not block it (numpy's BLAS threads, a Dask client's), whose C handler then
    has the main thread run the Python handler at once, so a mask on the main thread held nothing
    (tests/test_run_results.py, the Ctrl-C the moment the stage exists)."""
    global _depth, _saved
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    outer = _depth == 0
    _depth += 1
    try:
        if outer:
            saved = {}
            for s in SIGNALS:
                handler = signal.getsignal(s)
                if handler is None:  # set outside Python: it cannot be put back, so leave it
                    continue
                # _dispatch itself: left by an interrupted restore, and forwarding to what it saved
                saved[s] = _saved.get(s, signal.SIG_DFL) if handler is _dispatch else handler
            _saved = saved
            for s in saved:
                signal.signal(s, _dispatch)
        yield
    finally:
        _depth -= 1
        if outer:
            caught, _caught[:] = list(_caught), []
            try:
                for s, handler in _saved.items():
                    signal.signal(s, handler)
            finally:
                if caught:
                    _forward(*caught[0])


def pause_point(phase: str) -> None:
    """Wait here for a signal when a test asked to pause at ``phase`` (see the module docstring)."""
    if os.environ.get(PAUSE_AT) != phase:
        return
    flag = os.environ.get(PAUSE_FILE)
    if flag:
        Path(flag).write_text(f"{os.getpid()} {phase}\n")
    deadline = time.monotonic() + PAUSE_S
    while time.monotonic() < deadline and not _caught:  # a signal not held raises here
        time.sleep(0.01)
