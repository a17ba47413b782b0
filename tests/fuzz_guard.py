"""What every fuzz harness shares: a guard that turns a hang into a finding.

The harnesses (tests/fuzz_*.py, tests/drivers/fuzz_wire.py) call labrig in process; a call that
runs past its bound is interrupted (SIGALRM, which also interrupts a blocking open or read) with
:class:`Hang`. The bound is far above what the call takes: it catches hangs, it times nothing.
"""

from __future__ import annotations

import contextlib
import signal


class Hang(Exception):
    """The call under test ran past its bound."""


@contextlib.contextmanager
def hang_guard(seconds: float):
    """Interrupt the main thread's call after ``seconds`` with :class:`Hang`."""
    def on_alarm(signum, frame):
        raise Hang(f"still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
