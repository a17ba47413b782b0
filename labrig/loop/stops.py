"""How an armed run stops: at 0 V in the tick a fault or an interlock is seen, by a controlled
ramp to 0 V on the first Ctrl-C, and — whatever ended it — through the safe stop, whose row is
the recording's last: the 0 V command with the amplifier disabled.
"""

from __future__ import annotations

from typing import Any

from drivers.faults import DAQFault
from labrig.control.phases import PhaseCode
from labrig.loop.lifecycle import LoopState
from labrig.loop.signals import HARD_STOPS, StopRequest, stop_detail, stop_interlock
from labrig.safety import interlock_for

__all__ = ["Stops", "TickInterlock"]

_STOP_RAMP = int(PhaseCode.STOP_RAMP)    # the ramp rows' phase, as the plain int recorded


class TickInterlock(Exception):
    """A stopping interlock found inside a tick; the tick's fault handling stops the run."""

    def __init__(self, name: str, detail: str) -> None:
        super().__init__(detail)
        self.name, self.detail = name, detail


class Stops:
    """SlewLoop's stops (a mixin). Set by SlewLoop: ``rig``, ``clock``, ``dt``, ``kappa``,
    ``opts``, ``lifecycle``, ``stop_request``, ``_paced``, ``_read_timeout``,
    ``_loop_watchdog_s``, ``_rows``, ``_safe_error``, ``skipped_samples``, ``safe_at``,
    ``run_time_s``; ``event``, ``_trip``, ``_row``, ``_safe_row``, ``_record``."""

    rig: Any
    clock: Any
    dt: float
    kappa: float
    opts: Any
    lifecycle: Any
    stop_request: str | None
    _paced: bool
    _read_timeout: float
    _loop_watchdog_s: float
    _rows: dict
    _safe_error: BaseException | None
    skipped_samples: int
    safe_at: float | None
    run_time_s: float
    event: Any
    _trip: Any
    _row: Any
    _safe_row: Any
    _record: Any

    def _make_safe(self, t_s: float) -> None:
        """``Rig.safe()`` (0 V, amplifier disabled, brake), written to the device. If the device
        cannot be reached (the link is gone), the stop is still made on the host's side (its
        amplifier state disabled, its command 0 — what the recording's last row says was
        commanded) and recorded once, with when and why it could not be written
        (``safe_unreached``, and ``_safe_error``); the device's own watchdog zeroes its
        outputs."""
        try:
            self.rig.safe()
        except (DAQFault, OSError) as exc:
            if self._safe_error is None:
                self._safe_error = exc
                self.event("safe_unreached", t_s, detail=f"0 V and disable could not be written "
                           f"to the device ({exc}); its watchdog ({self.rig.daq.watchdog_s:g} s) "
                           "zeroes its outputs")

    def _stop_at(self, t: float, interlock: str, detail: str) -> None:
        """0 V and disabled in the tick the interlock is seen, then the interlock latched."""
        self._make_safe(t)
        self._trip(interlock, t, detail)

    def _stop_on_fault(self, t: float, exc: BaseException) -> None:
        """A DAQ fault or a TickInterlock met in a tick (or arming): stop with its interlock."""
        if isinstance(exc, TickInterlock):
            self._stop_at(t, exc.name, exc.detail)
        else:
            self._stop_at(t, interlock_for(exc), str(exc))

    def _stop_before_arming(self) -> None:
        """A stop asked for during preflight (Ctrl-C, SIGTERM…): never armed, recorded safe."""
        request = self.stop_request
        self._trip(stop_interlock(request), 0.0, stop_detail(request, before_arming=True),
                   armed=False)
        self._make_safe(0.0)
        self._record(self._safe_row(0, 0.0, None, None), metrics=False)
        self.event("safe", 0.0)
        self.lifecycle.to(LoopState.SAFE)

    def _stop_requested(self, tick: int, e_a: float, t_stop: float) -> tuple[int, Any, Any] | None:
        """A stop asked for while armed, seen at the tick it is due: latched as its interlock; a
        soft stop (the first Ctrl-C) ramps the command to 0 V first, in that tick and the ones
        after it. Returns the ramp's last tick and its newest sample and reading (what the safe
        stop's row stands beside), or None when no ramp read a sample."""
        self._trip(stop_interlock(self.stop_request), t_stop, stop_detail(self.stop_request))
        self._ramp_last: tuple[int, Any, Any] | None = None
        if self.stop_request == StopRequest.SOFT:
            self.lifecycle.to(LoopState.STOPPING)
            try:
                self._stop_ramp(tick, e_a, t_stop)
            except DAQFault as exc:       # the link failed during the ramp: 0 V at once
                self._make_safe(t_stop)
                self.event("stop", t_stop, request=StopRequest.FAULT,
                           detail=f"the ramp met a fault: {exc}")
        return self._ramp_last

    def _stop_ramp(self, tick: int, e_a_from: float, t_from: float) -> None:
        """Controlled stop: ramp e_a to 0 V within stop_ramp_s, reading and recording each tick,
        paced as the armed ticks are (by the device's samples when it streams, else by a grid).
        A second Ctrl-C or a SIGTERM during the ramp ends it at once (recorded as a ``stop``
        event); so does the loop watchdog."""
        n = max(1, int(self.opts.stop_ramp_s / self.dt))
        clock, rig, dt = self.clock, self.rig, self.dt
        t0 = clock.now()
        last_write = t0
        for j in range(1, n + 1):
            # The ramp's first tick is the one the stop was seen in (``tick`` at ``t_from``).
            k, t = tick + j - 1, t_from + (j - 1) * dt
            if self.stop_request in HARD_STOPS:
                self.event("stop", t, request=self.stop_request,
                           detail=stop_detail(self.stop_request))
                return
            if self._paced:
                self.skipped_samples += rig.daq.skip_to_newest()
            else:
                clock.wait_until(t0 + j * dt)
            sample = rig.read(self._read_timeout)
            reading = rig.read_engineering(sample, check_limits=False)
            self._ramp_last = (k, sample, reading)
            e_a = e_a_from * (1.0 - j / n)
            gap = clock.now() - last_write
            if clock.realtime and gap > self._loop_watchdog_s:
                self.event("stop", t, request=StopRequest.LOOP_WATCHDOG,
                           detail=f"the ramp's command went unrefreshed for {gap * 1e3:.1f} ms: "
                           "0 V at once")
                return
            out = rig.command(e_a)
            last_write = clock.now()
            self._record(self._row(k, t, sample, reading, u=e_a / self.kappa, out=out,
                                   period=dt, compute=0.0, overrun=False, phase=_STOP_RAMP))

    def _end_safe(self, tick: int, sample: Any, reading: Any) -> None:
        """The safe stop that ends every armed run (from the ticks' ``finally``), at the time the
        run's rows covered (on the grid, or on the device's sample clock); its row, the 0 V
        command with the amplifier disabled, is the recording's last."""
        rows_t = self._rows["t_s"]
        t_end = (float(rows_t.values[-1]) + self.dt) if len(rows_t) else 0.0
        self._make_safe(t_end)
        self.safe_at = self.clock.now()
        self.run_time_s = t_end
        self._record(self._safe_row(tick, t_end, sample, reading), metrics=False)
        # _safe_error: a safe stop of this run (this one or an earlier) could not reach the
        # device.
        self.event("safe", t_end, **({} if self._safe_error is None else {"reached": False}))
        self.lifecycle.to(LoopState.SAFE)      # last: bookkeeping never delays the safe stop
