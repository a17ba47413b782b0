"""OS timing knobs (Linux; elsewhere they do nothing or say they cannot): a thread's timer slack,
SCHED_FIFO, and a child process's death with its parent. Used by the loop (labrig.loop) and by the
simulated rig's device emulator (labrig.sim.emulator); imports nothing of labrig."""

from __future__ import annotations

import os
import signal
import sys


def set_timer_slack(ns: int) -> int | None:
    """Set this thread's timer slack (Linux prctl PR_SET_TIMERSLACK); returns the previous value,
    or None where it cannot be set (then nothing changed)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        old = libc.prctl(30, 0, 0, 0, 0)             # PR_GET_TIMERSLACK
        if old < 0 or libc.prctl(29, int(ns), 0, 0, 0) != 0:   # PR_SET_TIMERSLACK
            return None
        return int(old)
    except (OSError, AttributeError, ValueError):
        return None


# SCHED_FIFO priority asked for by --rt (mid-range: above normal work, below the kernel's).
RT_PRIORITY = 50


def set_rt_priority(priority: int = RT_PRIORITY) -> None:
    """SCHED_FIFO for this thread's process (``--rt``); raises OSError (or AttributeError off Linux)
    where the OS refuses it."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (PR_SET_PDEATHSIG).
    True if set; a child that cannot set it must watch ``os.getppid()`` itself."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(1, int(sig), 0, 0, 0) == 0   # PR_SET_PDEATHSIG
    except (OSError, AttributeError, ValueError):
        return False


def rt_throttle(root: str = "/proc/sys/kernel") -> tuple[int, int] | None:
    """(sched_rt_runtime_us, sched_rt_period_us) when the kernel throttles real-time tasks — a
    SCHED_FIFO thread that never sleeps is then taken off its CPU for the difference every
    period, an overrun each time under the whole-period spin — else None."""
    try:
        with open(f"{root}/sched_rt_runtime_us") as f:
            runtime = int(f.read())
        with open(f"{root}/sched_rt_period_us") as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    return (runtime, period) if 0 <= runtime < period else None
