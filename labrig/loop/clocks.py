"""Pacing: the clocks the loop waits on (real time, or virtual time as fast as it runs).

Real time is the monotonic clock. While armed the loop spins by default from the end of a tick's
work to the next deadline (``WallClock(spin_s=period)``): a thread that sleeps gives its CPU back,
and getting it back — a vCPU descheduled by its host, a lab PC's power-saving idle states — is
where the overruns came from (docs/benchmarks.md has the runs). The price is a busy core for the
length of a run, which a rig's controller can afford. Two side effects: a spinning loop holds the
GIL, so the recorder's writer thread gets it only by a forced switch (``sys.getswitchinterval()``,
0.1 ms while armed) at an arbitrary moment; and a sink that streams from a thread of this process
(labrig.live's fallback; the live view normally streams from its own process) sees no gap in the
loop (``next_wake`` is the deadline just passed) and falls back on its gate's time-outs.

With ``spin_s`` shorter than the period (``labrig slew --spin MS``) the loop sleeps until
``spin_s`` before the deadline, then spins. A sleep ends late by the thread's timer slack (50 µs
by default on Linux) plus the wake-up latency; while armed the loop sets its slack to 1 ns
(``TIMER_SLACK_NS``, labrig.ostime), so the default 0.2 ms of spin keeps a margin over both.
"""

from __future__ import annotations

import time

__all__ = ["SPIN_S", "TIMER_SLACK_NS", "VirtualClock", "WallClock"]

SPIN_S = 2e-4      # a spin window when sleeping: longer than a sleep's overshoot at 1 ns of slack
TIMER_SLACK_NS = 1   # while armed (Linux): sleeps end when asked, not up to 50 µs later


class WallClock:
    """Real-time pacing: sleep, then spin for the last ``spin_s`` (a sleep ends late)."""

    realtime = True

    def __init__(self, spin_s: float = SPIN_S) -> None:
        self.spin_s = float(spin_s)

    # time.monotonic: the DAQ timebase (Sample.t, DAQ.next_sample_time) is the monotonic clock, so
    # deadlines put on a device's sample grid are on the same clock (on Linux perf_counter is the
    # same CLOCK_MONOTONIC at the same resolution; elsewhere it need not be).
    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, deadline: float) -> None:
        spin = self.spin_s
        remaining = deadline - time.monotonic()
        if remaining > spin:
            time.sleep(remaining - spin)
        while time.monotonic() < deadline:
            pass


class VirtualClock:
    """As fast as possible: time is the tick count; nothing waits."""

    realtime = False

    def __init__(self) -> None:
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def wait_until(self, deadline: float) -> None:
        self._t = max(self._t, deadline)
