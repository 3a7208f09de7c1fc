"""Progress on stderr for the long things cogsym does: one :class:`Progress` bar for counted work
(the steps of a study's runs, the runs of a campaign) and :func:`ticking` for one long job of
unknown length (a derivation, a compile).

On a terminal the bar is redrawn in place; elsewhere (a log file, CI) it writes a line when a
labelled task finishes and at most every :data:`LINE_EVERY_S` seconds otherwise.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator

#: seconds between progress lines when the stream is not a terminal, and between ticking's lines
LINE_EVERY_S = 10.0
TICK_EVERY_S = 15.0


class Progress:
    """A bar over ``total`` units (``unit``: "steps", "runs"), ``start`` of them done before, with
    the rate and the estimated time left; :meth:`update` sets how many are done, :meth:`task`
    gives the callback ``tick(k, n)`` of one labelled task of n units. The rate is taken from the
    first unit done on, so that what comes before it (a build, an envelope search) is not counted
    as the time every unit takes."""

    def __init__(self, total: int, *, unit: str = "steps", start: int = 0, stream=None, rate: bool = True):
        self.total, self.unit, self.start, self.done = int(total), unit, int(start), int(start)
        self.stream = stream or sys.stderr
        self.show_rate = rate
        self.t0 = time.perf_counter()
        self._first: tuple[float, int] | None = None  # (time, units done) at the first unit done
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self._last_line, self._text = self.t0, ""

    def _line(self, note: str) -> str:
        now = time.perf_counter()
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(25 * frac) + "." * (25 - int(25 * frac))
        text = f"[{bar}] {self.done}/{self.total} {self.unit}"
        if self.show_rate:
            t1, d1 = self._first or (now, self.done)
            rate = (self.done - d1) / (now - t1) if now > t1 and self.done > d1 else math.nan
            left = (self.total - self.done) / rate if rate > 0 else math.nan
            eta = "--" if not math.isfinite(left) else f"{int(left // 60)}m{int(left % 60):02d}s"
            text += f"  {rate:.1f} {self.unit}/s  ETA {eta}" if math.isfinite(rate) else f"  ETA {eta}"
        return text + (f"  {note}" if note else "")

    def update(self, done: int, note: str = "", *, finished_task: bool = False) -> None:
        """``done`` units are done; ``note`` is shown after the bar (a label, an error count)."""
        self.done = int(done)
        if self._first is None and self.done > self.start:
            self._first = (time.perf_counter(), self.done)
        self._text = self._line(note)
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self._text.ljust(100))
            self.stream.flush()
        elif finished_task or now - self._last_line >= LINE_EVERY_S or self.done == self.total:
            self.stream.write(self._text + f" ({now - self.t0:.1f} s)\n")
            self.stream.flush()
            self._last_line = now

    def task(self, label: str) -> Callable[[int, int], None]:
        """The callback ``tick(k, n)`` of a task of n units starting at the units done now."""
        base, last = self.done, [-1]

        def tick(k: int, n: int) -> None:
            pct = int(100 * (base + k) / self.total) if self.total else 100
            if k == n or pct != last[0]:
                self.update(base + k, f"{label} done" if k == n else label, finished_task=k == n)
            last[0] = pct

        return tick

    def close(self) -> None:
        if self.tty and self._text:
            self.stream.write("\n")
            self.stream.flush()


@contextlib.contextmanager
def ticking(doing: str, done: str, *, quiet_start: bool = False, stream=None) -> Iterator[None]:
    """Say ``cogsym: <doing>``, then every :data:`TICK_EVERY_S` seconds how long it has taken, and at
    the end ``cogsym: <done> in <s> s``. With ``quiet_start`` nothing is said of work that ends
    before the first tick is due."""
    stream = stream or sys.stderr
    t0 = time.perf_counter()
    finished = threading.Event()
    said = [not quiet_start]
    if said[0]:
        print(f"cogsym: {doing}", file=stream, flush=True)

    def tick() -> None:
        while not finished.wait(TICK_EVERY_S):
            print(f"cogsym: {doing} ({time.perf_counter() - t0:.0f} s so far)", file=stream, flush=True)
            said[0] = True

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        yield
    finally:
        finished.set()
        ticker.join()
    if said[0]:
        print(f"cogsym: {done} in {time.perf_counter() - t0:.1f} s", file=stream, flush=True)


class Stages:
    """The progress callback ``say(message, step=None)`` of a job in stages (an envelope search): a
    line ``<prefix><message>`` per stage, and for a counted stage (``step = (done, total)``) one
    :class:`Progress` bar over it, redrawn in place with its ETA and ``message`` beside it."""

    def __init__(self, prefix: str = "", *, unit: str = "rounds", stream=None):
        self.prefix, self.unit, self.stream = prefix, unit, stream or sys.stderr
        self.bar: Progress | None = None

    def __call__(self, message: str, step: tuple[int, int] | None = None) -> None:
        if step is None:
            self.close()
            print(f"{self.prefix}{message}", file=self.stream, flush=True)
            return
        done, total = step
        if self.bar is None or self.bar.total != total:
            self.close()
            self.bar = Progress(total, unit=self.unit, stream=self.stream)
        self.bar.update(done, f"{self.prefix}{message}")
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
