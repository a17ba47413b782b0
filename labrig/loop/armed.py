"""The armed phase: one tick per sample period, from arming to the safe stop.

A tick: wait (pacing) → read → engineering units → e (the angle from the target, as the paper's
reference pot) → control law (labrig.control.law) → supervisor (labrig.safety) → write → record
(and hand to the live stream without blocking). In real time, after each write the loop calls
``DAQ.idle()`` before it waits: a hardware backend does nothing there; the simulated rig computes
its next sample, so its work is done in the time a device would be living through it.

Pacing (labrig.loop.grid). A device that streams on its own clock paces the loop by its samples'
arrival: each tick drops all but the newest sample that has arrived (an overrun when it dropped
some, counted as ``skipped_samples``) and reads the next, polling without sleeping under the
whole-period spin (``DAQ.busy_wait``); the run's time is the device's (sequence numbers × the
period), and the run ends when that time is up. Otherwise deadlines are kept on a fixed grid: a
tick that starts a period late is an overrun and the grid is re-anchored (``_realign``).

The loop watchdog bounds the time between two commands written to the device
(``wiring.loop_watchdog``): before each write the loop compares the clock with the last write, so
a stall anywhere — a wait, a read, the law, the OS — stops the run at 0 V in the tick it ends; a
read blocks at most that long (``ReadTimeout``). While armed the garbage collector is off and the
GIL's switch interval is 0.1 ms (the recorder's writer thread must not hold the loop past a
deadline); the per-tick series live in preallocated columns (labrig.loop.series). ``work_cpu`` is
the loop thread's own CPU per tick (read → record → watchdog → the next ``idle()``), which
leaves out the time it was runnable but not run: a tick over its period by that measure is the
loop's own overrun, not the machine's stall.
"""

from __future__ import annotations

import math
import operator
import sys
import time
from typing import Any

import numpy as np

from drivers.faults import DAQFault
from labrig.errors import RecordingError
from labrig.loop.clocks import TIMER_SLACK_NS, VirtualClock
from labrig.loop.lifecycle import LoopState
from labrig.loop.stops import TickInterlock
from labrig.ostime import set_timer_slack
from labrig.rig import Reading as _Reading
from labrig.safety import Interlock

__all__ = ["ArmedPhase"]

# Interlocks a tick raises, as globals (read faster than an enum's attribute, on the rare path).
_CONTROL_EXCEPTION, _LIMIT_CYCLE = Interlock.CONTROL_EXCEPTION, Interlock.LIMIT_CYCLE
_SWITCH_INTERVAL_S = 1e-4   # armed: the longest the recorder's thread may hold the GIL's switch
_wall_time = time.time       # the rows' wall_s


def _unrefreshed(gap: float, watchdog_s: float) -> TickInterlock:
    return TickInterlock(Interlock.LOOP_WATCHDOG,
                         f"the command went unrefreshed for {gap * 1e3:.1f} ms "
                         f"(wiring.loop_watchdog {watchdog_s * 1e3:g} ms)")


def _clock_disagrees(samples: int, t: float, stamped: float, rate_hz: float) -> TickInterlock:
    return TickInterlock(Interlock.LINK_PROTOCOL,
                         f"the device's sample clock disagrees with its declared rate: {samples} "
                         f"samples are {t:.4f} s at {rate_hz:g} Hz, its stamps say "
                         f"{stamped:.4f} s")


class ArmedPhase:
    """SlewLoop's armed phase (a mixin). Set by SlewLoop: ``rig``, ``supervisor``, ``law``,
    ``opts``, ``cfg``, ``clock``, ``dt``, ``kappa``, ``n_g``, ``spin_s``, ``lifecycle``,
    ``timing``, ``scale_e``, ``_scale_p``, ``_scale_s``, ``_paced``, ``_loop_watchdog_s``,
    ``_read_timeout``, ``arrival_lag_s``, ``skipped_samples``, ``stop_request``,
    ``_record_error``, ``armed_at``; the grid's, the rows' and the stops' methods."""

    rig: Any
    supervisor: Any
    law: Any
    opts: Any
    cfg: Any
    clock: Any
    dt: float
    kappa: float
    n_g: int
    n_ticks: int
    spin_s: float
    lifecycle: Any
    timing: dict
    scale_e: np.ndarray
    _scale_p: float
    _scale_s: list[float]
    _paced: bool
    _loop_watchdog_s: float
    _read_timeout: float
    arrival_lag_s: float
    skipped_samples: int
    stop_request: str | None
    _record_error: BaseException | None
    armed_at: float | None
    event: Any
    _trip: Any
    _row: Any
    _record: Any
    _first_deadline: Any
    _realign: Any
    _stop_at: Any
    _stop_on_fault: Any
    _stop_before_arming: Any
    _stop_requested: Any
    _end_safe: Any

    def _e(self, theta: float, strains: np.ndarray, target: float) -> list[float]:
        # scale_e · (θ − target, strains) as a list of floats (what ControlLaw.step takes without
        # a conversion): element by element the products numpy's array expression gives.
        strains = strains.tolist()
        if len(strains) != len(self._scale_s):     # numpy's broadcasting (and its error) decides
            return (self.scale_e * np.concatenate([[theta - target], strains])).tolist()
        e = [self._scale_p * (theta - target)]
        e += map(operator.mul, self._scale_s, strains)
        return e

    def _run_armed(self, target: float, start: float) -> None:
        """Arm, tick until the run's time is up or something stops it, end safe. A stop asked
        for during preflight (Ctrl-C, SIGTERM…) never arms."""
        if self.stop_request is not None:
            self._stop_before_arming()
            return
        restore = self._arm(target, start)
        self._ticks(target, restore)

    def _arm(self, target: float, start: float) -> tuple[float, int | None]:
        """``Rig.enable()`` (the motor is live from here), the armed phase's process settings,
        and the law's rate filter primed on the start angle. Returns the settings to restore:
        the GIL's switch interval and the timer slack before arming."""
        self.rig.enable()
        self.lifecycle.to(LoopState.ARMED)
        self.armed_at = self.clock.now()
        self.event("armed", 0.0, target_rad=target, start_rad=start)
        # The recorder's writer thread shares the GIL; a short switch interval bounds how long
        # it can hold the loop off a deadline (the default 5 ms is five periods at 1 kHz).
        old_switch = sys.getswitchinterval()
        old_slack = None
        if self.clock.realtime:
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
            # The kernel may end a normal thread's sleep up to its timer slack (50 µs) late;
            # with the slack at 1 ns the sleep ends nearer the spin window's start (the spin
            # then absorbs only the wake-up latency).
            old_slack = set_timer_slack(TIMER_SLACK_NS)
        # The collector was run and switched off before preflight (a full collection can take
        # 100 ms); run() switches it back on.
        self.law.reset(self._e(start, np.zeros(self.n_g), target))
        return old_switch, old_slack

    def _ticks(self, target: float, restore: tuple[float, int | None]) -> None:
        """The ticks, then the safe stop in a ``finally`` (whatever ends them)."""
        rig, sup, law, opts = self.rig, self.supervisor, self.law, self.opts
        clock, dt, kappa = self.clock, self.dt, self.kappa
        realtime, paced, daq = clock.realtime, self._paced, rig.daq
        # Virtual time's clock, kept here (VirtualClock's wait_until and now, the same values).
        virtual = type(clock) is VirtualClock
        n_ticks = self.n_ticks
        wd_s = self._loop_watchdog_s           # the longest two commands may be apart
        last_write = self.armed_at
        next_deadline = 0.0
        tick, last_tick_start, e_a, sample = 0, None, 0.0, None
        theta, strains, low, high = None, [], False, False      # the newest reading's values
        end_reading = None                     # a stop ramp's newest reading
        t, seq0 = -dt, None                    # the tick's time from arming; paced: first seq
        t_last_tick = (n_ticks - 0.5) * dt
        t0_device, clock_tol = 0.0, 5 * dt     # paced: the first sample's stamp; the tolerance
        # A live sink that can use it is told when the loop next wants the GIL (labrig.live).
        wake_sink = opts.stream if realtime and hasattr(opts.stream, "next_wake") else None
        spin = self.spin_s
        cpu_mark, work_cpu = None, self.timing["work_cpu"]
        lag = self.arrival_lag_s
        read_timeout = self._read_timeout
        on_tick = opts.on_tick
        # The constants of a tick's checks and its row. (Its calls are looked up each tick, as
        # attributes: a test may replace one, even during the run.)
        amp = rig.amplifier
        scale_p, scale_s = self._scale_p, self._scale_s
        n_scale = len(scale_s)
        # The supervisor's angle check, its two ranges as one: inside both, nothing to check; a
        # value outside either (or NaN) is judged by check_angle itself.
        angle_lo = max(sup.soft_angle[0], sup.sensor_angle[0])
        angle_hi = min(sup.soft_angle[1], sup.sensor_angle[1])
        overrun_every = sup.overrun_limit is not None and sup.overrun_limit < 1
        put_row, put_timing = self._row_table.put, self._timing_table.put
        untimed = 0                            # virtual-time ticks whose timing rows are due
        rec = self.recorder
        append = rec.append_values if rec is not None else None
        stream = opts.stream
        wall = _wall_time
        if paced and spin >= dt:
            daq.busy_wait = True               # the whole-period spin: the read polls, never sleeps
        check = daq.sample_check
        old_age = check.max_age_s
        try:
            try:
                next_deadline = self._first_deadline()      # drains the link: may meet a fault
                # From here on the law acts on fresh data or the run stops (StaleSample): a
                # sample older than wiring.max_sample_age when read (a device that lags, or one
                # that streams faster than it said, whose backlog grows) is stale_sample.
                if realtime:
                    check.max_age_s = self.cfg.wiring.max_sample_age
            except DAQFault as exc:
                self._stop_on_fault(0.0, exc)
                n_ticks = 0
            for tick in range(n_ticks):
                if self.stop_request is not None:      # a signal: stop here (soft: a ramp first)
                    ramp_end = self._stop_requested(tick, e_a, t + dt)
                    if ramp_end is not None:           # the safe row beside the ramp's newest
                        tick, sample, reading = ramp_end
                        tick += 1                      # as after the ticks: the one not run
                        end_reading = reading
                    break
                # Wait: the device-side work of the wait (DAQ.idle), then the deadline.
                deadline = next_deadline
                if realtime:
                    rig.daq.idle()
                    if cpu_mark is not None:
                        work_cpu.append(time.thread_time() - cpu_mark)
                if virtual:
                    if deadline > clock._t:            # VirtualClock.wait_until: max(_t, deadline)
                        clock._t = deadline
                elif not paced:
                    clock.wait_until(deadline)
                elif spin < dt:                # sleep until the spin window before the sample
                    clock.wait_until(deadline - spin)
                t = tick * dt if seq0 is None else t + dt
                try:
                    # Read: paced, the newest sample that arrived; on the grid, the tick's.
                    if paced:
                        if on_tick is not None:
                            on_tick(self, tick)
                        skipped = daq.skip_to_newest()  # act on the newest: behind is an overrun
                        sample = rig.read(read_timeout)
                        t_start = clock.now()
                        cpu_mark = time.thread_time()
                        # The run's time is the device's: samples skipped are time that passed.
                        if seq0 is None:
                            seq0, t0_device = sample.seq, sample.t
                        t = (sample.seq - seq0) * dt
                        if t > t_last_tick:         # the run's time is over (samples skipped)
                            break
                        # Its sequence numbers and its clock must tell the same time at the rate
                        # it declared: a device that streams faster (or slower) is refused.
                        clock_gap = (sample.t - t0_device) - t
                        if not -clock_tol - 1e-3 * t <= clock_gap <= clock_tol + 1e-3 * t:
                            raise _clock_disagrees(sample.seq - seq0, t, sample.t - t0_device,
                                                   opts.rate_hz)
                        deadline = sample.t + lag       # when it was due in hand
                        next_deadline = deadline + dt
                        late = skipped > 0
                        if late:
                            self.skipped_samples += skipped
                    else:
                        t_start = clock._t if virtual else clock.now()
                        if realtime:
                            cpu_mark = time.thread_time()
                        next_deadline = deadline + dt
                        late = realtime and t_start > next_deadline
                        if on_tick is not None:
                            on_tick(self, tick)
                        if late:                        # reads the link: inside the fault handling
                            next_deadline = self._realign(t_start)
                        sample = rig.read(read_timeout)
                    period = (t_start - last_tick_start) if last_tick_start is not None else dt
                    period_err = t_start - deadline
                    last_tick_start = t_start
                    # Engineering units, the angle's check, e, the law and the command's limits.
                    theta, strains, low, high = rig.read_tick(sample)
                    if not angle_lo <= theta <= angle_hi:
                        bad = sup.check_angle(theta)
                        if bad is not None:
                            raise TickInterlock(bad, f"angle {math.degrees(theta):.3f}°")
                    # e = scale_e · (θ − target, strains), as _e computes it
                    if len(strains) == n_scale:
                        e = [scale_p * (theta - target)]
                        e += map(operator.mul, scale_s, strains)
                    else:
                        e = self._e(theta, np.array(strains), target)
                    try:
                        u = law.step(t, e)
                        e_a = sup.limit_command_window(kappa * u)
                    except Exception as exc:
                        raise TickInterlock(_CONTROL_EXCEPTION,
                                            f"{exc.__class__.__name__}: {exc}") from exc
                    if sup.limit_cycling:
                        raise TickInterlock(_LIMIT_CYCLE, sup.limit_cycle_detail())
                    # Write, unless the loop watchdog has expired.
                    if realtime:
                        gap = clock.now() - last_write
                        if gap > wd_s:
                            raise _unrefreshed(gap, wd_s)
                    armature_v, dac_v = rig.command_volts(e_a)
                except (DAQFault, TickInterlock) as exc:
                    self._stop_on_fault(t, exc)         # 0 V and disabled in the tick it is seen
                    break
                # Timing. Paced by the device, an overrun is a tick that found samples skipped
                # (the loop fell behind its device); on the host's grid, one that ended past its
                # next deadline.
                if realtime:
                    last_write = clock.now()
                    compute = last_write - t_start
                    overrun = bool(late or (not paced and last_write > next_deadline))
                    put_timing((period_err, compute, 1.0 if overrun else 0.0))
                else:
                    # Virtual time: every tick's timing row is zeros; the finally below stores
                    # them all at once (one store instead of a put a tick).
                    compute, overrun = 0.0, False
                    untimed += 1
                if wake_sink is not None:
                    wake_sink.next_wake = next_deadline - spin
                # Record (the row, in the recording's columns: Rows._row's values, built only
                # when a recorder or a live stream takes it: a sweep's slew has neither), then
                # the stops a tick's end can call for.
                put_row((t, theta, armature_v, *strains))
                if append is not None or stream is not None:
                    row = (t, wall(), tick, sample.seq, theta, target, u, armature_v, dac_v,
                           amp.enabled, low, high, law.phase_code, period, compute, overrun,
                           *strains, *sample.ai.tolist())
                    if append is not None:
                        try:
                            append(row)
                        except RecordingError as exc:  # the loop stops at the end of this tick
                            if self._record_error is None:
                                self._record_error = exc
                    if stream is not None:
                        self._stream_row(row)
                if self._record_error is not None:   # the disk filled (or failed): stop, recorded
                    self._stop_at(t, Interlock.RECORDING_FAILED,
                                  f"{self._record_error}; the run was stopped")
                    break
                if overrun or sup.consecutive_overruns or overrun_every:
                    wd = sup.check_overrun(overrun)
                    if wd is not None:
                        self._stop_at(t, wd, f"{sup.consecutive_overruns} consecutive overruns")
                        break
            else:
                tick = n_ticks
        finally:
            self._timing_table.put_many((0.0, 0.0, 0.0), untimed)   # virtual time's zeros
            daq.busy_wait = False
            check.max_age_s = old_age
            if wake_sink is not None:
                wake_sink.next_wake = math.inf
            old_switch, old_slack = restore
            sys.setswitchinterval(old_switch)
            if old_slack is not None:
                set_timer_slack(old_slack)
            # The safe row stands beside the newest sample and its reading (built here: the
            # ticks keep its values, not a Reading a tick).
            reading = end_reading
            if reading is None and sample is not None and theta is not None:
                reading = _Reading(sample.t, sample.seq, theta, np.array(strains), low, high)
            self._end_safe(tick + 1, sample, reading)
