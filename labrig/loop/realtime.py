"""The process's real-time settings for a slew, when asked for: CPU affinity (``--cpu``) and
SCHED_FIFO (``--rt``). Each is tried and reported (an event, or a warning); neither is required;
both are put back when the run ends.
"""

from __future__ import annotations

import os
from typing import Any

from labrig.ostime import RT_PRIORITY, rt_throttle, set_rt_priority

__all__ = ["RealtimeSetup"]


class RealtimeSetup:
    """SlewLoop's OS settings (a mixin). Set by SlewLoop: ``opts``; ``event``, ``warn``."""

    opts: Any
    event: Any
    warn: Any

    _saved_os: tuple[Any, Any] = (None, None)     # (affinity, (policy, param)) to put back

    def _realtime_setup(self) -> None:
        opts = self.opts
        self._saved_os = (None, None)
        if opts.cpu is not None:
            try:
                self._saved_os = (os.sched_getaffinity(0), self._saved_os[1])
                os.sched_setaffinity(0, {opts.cpu})
                self.event("cpu_affinity", 0.0, cpu=opts.cpu)
            except (AttributeError, OSError, ValueError) as exc:
                self.warn(f"CPU affinity {opts.cpu} not set ({exc})")
        if opts.rt_priority:
            try:
                self._saved_os = (self._saved_os[0],
                                  (os.sched_getscheduler(0), os.sched_getparam(0)))
                set_rt_priority()
                self.event("rt_priority", 0.0, policy="SCHED_FIFO", priority=RT_PRIORITY)
                throttle = rt_throttle()
                if throttle is not None and opts.spin_s is None and opts.realtime:
                    self.warn(_throttled(*throttle))
            except (AttributeError, OSError) as exc:
                self.warn(f"real-time priority not available ({exc}); running at normal priority")


    def _realtime_restore(self) -> None:
        """The affinity and scheduling the run found, put back: a process that runs more than one
        slew (a test session, a sweep's worker) and the children it starts afterwards must not
        stay pinned to one CPU or under SCHED_FIFO."""
        affinity, sched = self._saved_os
        self._saved_os = (None, None)
        try:
            if affinity is not None:
                os.sched_setaffinity(0, affinity)
            if sched is not None:
                os.sched_setscheduler(0, *sched)
        except (AttributeError, OSError) as exc:
            self.warn(f"the CPU affinity or scheduling before the run not restored ({exc})")


def _throttled(runtime: int, period: int) -> str:
    """The warning for SCHED_FIFO with the whole-period spin under the kernel's RT throttling."""
    return (f"real-time priority with the whole-period spin: the kernel's RT throttling "
            f"(sched_rt_runtime_us {runtime} of {period}) takes the CPU away for "
            f"{(period - runtime) / 1e3:g} ms every {period / 1e6:g} s, an overrun each time; "
            "use --spin MS with --rt, or set kernel.sched_rt_runtime_us to -1")
