"""Deadlines on a device's sample grid: where the armed loop's ticks start, in real time.

A device that streams on its own clock (``DAQ.streams``: SerialDAQ) paces the loop by its
samples' arrival; arming first drops the samples that arrived since preflight. Otherwise (the
in-process simulated rig, lock-step) deadlines are kept on a fixed grid: a tick that starts a
period late is an overrun and the grid is re-anchored — after the device's next instant when the
backend reports one (``DAQ.next_sample_time()``), else a period after the late start.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DeviceGrid"]


class DeviceGrid:
    """SlewLoop's deadlines (a mixin). Set by SlewLoop: ``rig``, ``clock``, ``dt``, ``opts``,
    ``arrival_lag_s`` (preflight), ``skipped_samples``, ``duration``; ``event``."""

    rig: Any
    clock: Any
    dt: float
    opts: Any
    duration: float
    arrival_lag_s: float
    skipped_samples: int
    event: Any

    @property
    def n_ticks(self) -> int:
        """Ticks of the armed run (duration ÷ period)."""
        return int(round(self.duration / self.dt))

    def _first_deadline(self) -> float:
        """The first tick's deadline. In real time, with a device that streams on its own clock,
        the samples that arrived since preflight are dropped first (the loop would otherwise run
        that many samples behind for the whole slew), and the grid is put ``sample_margin_s``
        after the device's sample instants, so each read finds its sample already there."""
        if not self.clock.realtime:
            return self.clock.now() + self.dt
        daq = self.rig.daq
        dropped = daq.discard_buffered()
        if dropped:
            self.event("buffer_flushed", 0.0, samples=dropped)
        if daq.next_sample_time() is not None:
            self.event("device_grid", 0.0, arrival_lag_s=self.arrival_lag_s,
                       offset_s=self.sample_offset())
        return self._on_device_grid(self.clock.now())     # now: after the drain's I/O

    def _on_device_grid(self, now: float) -> float:
        """The next deadline: ``sample_margin_s`` after the device's next sample instant — even
        when that is already past or close (the sample is then read at once: pushing the
        deadline a period on would leave it unread, and every later read would get the previous
        period's sample); a period after ``now`` if the device reports no instants, or reports
        one further ahead than two periods (a clock that cannot be the device's: waiting for it
        would hold the armed loop, deaf to Ctrl-C, as long as the bad stamp says)."""
        due = self.rig.daq.next_sample_time()
        if due is None or not due - now <= 2.0 * self.dt:
            return now + self.dt
        return due + self.sample_offset()

    def sample_offset(self) -> float:
        """How long after a device's sample instant a tick starts: ``sample_margin_s``, or the
        arrival lag measured in preflight + a tenth of a period if that is later (a device whose
        frames come late), at most 0.8 of a period (beyond it the loop waits on the device
        anyway)."""
        lagged = self.arrival_lag_s + 0.1 * self.dt
        return min(max(self.opts.sample_margin_s, lagged), 0.8 * self.dt)

    def _realign(self, t_start: float) -> float:
        """After a tick that started more than a period late (an overrun): the samples the device
        took meanwhile are waiting; all but the newest are skipped (counted), so the loop does
        not run that many samples behind from then on, and the grid goes back onto the device's
        instants (re-anchored on ``t_start`` alone, the next reads could each wait up to a
        period, and one stall became a chain of overruns). With no device clock: ``t_start`` + a
        period."""
        self.skipped_samples += self.rig.daq.skip_to_newest()
        return self._on_device_grid(t_start)
