"""cogsym.interrupts: signals held inside a block come when the outermost block ends, and every
handler comes back."""

from __future__ import annotations

import os
import signal
import time

import pytest




def test_held_signals_come_when_the_outermost_block_ends_and_every_handler_comes_back(sigint_raises):
    """A SIGTERM inside nested held() blocks (inside a command's handled()) is delivered once, when
    the outer block ends, as an Interrupted; afterwards each signal has its handler again, and a
    SIGTERM then raises at once."""
    from cogsym.interrupts import Interrupted, handled, held

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    reached = []
    with handled():
        with pytest.raises(Interrupted) as exc:
            with held():
                with held():
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.05)
                reached.append("inner ended")
                time.sleep(0.05)
                reached.append("outer's body ended")
        assert exc.value.signum == signal.SIGTERM and reached == ["inner ended", "outer's body ended"]
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
    assert {s: signal.getsignal(s) for s in before} == before
