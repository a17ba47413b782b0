"""The fixed-rate controller loop: lifecycle, pacing, interlocks and recording of one slew.

Lifecycle (every exit passes through *safe*):

    connect (read only) → preflight → arm → run → safe → disconnect

* connect: ``Rig.open()`` — outputs 0 V, amplifier disabled, brake engaged.
* preflight: read ``preflight_samples`` samples while writing 0 V (the write is the device
  watchdog's keep-alive): sensors alive and in range, limit switches not tripped, a calibration
  (on the simulated rig the nominal constants, with a warning), the target inside the soft
  limits, gains finite, the design model closed with those gains stable (``--allow-unstable``
  arms it anyway, with a warning); with bias removal (the default) the last
  ``bias_removal.samples`` of them give the gauges' zero offsets at rest, removed before arming
  (labrig.bias; a moving beam refuses). Any failure refuses to arm.
* arm: ``Rig.enable()`` (explicit; recorded as an event).
* run: one tick per sample period — read → engineering units → e (angle from the target, as the
  paper's reference pot) → control law (labrig.control.law) → supervisor (labrig.safety) → write →
  record (and hand to the live stream without blocking).
* safe: ``Rig.safe()`` (0 V, disabled, brake) in a ``finally``; the recording's last row is that
  0 V command with the amplifier disabled.

Pacing. Real time: against the monotonic clock. By default the armed loop never sleeps: it spins
from the end of a tick's work to the next deadline (``spin_s=None``: the whole period). With
``spin_s`` set (``labrig slew --spin MS``) it sleeps until ``spin_s`` before the deadline, then
spins. The simulated rig is stepped in lockstep (one sample per read), so its time is the loop's
tick time. Virtual: no waiting at all, as fast as the loop runs. Real-time priority (SCHED_FIFO)
and CPU affinity are tried when asked for and reported; never required.

Why spin the whole period. A sleeping thread gives its CPU back, and getting it back is where the
overruns came from: on the 2-vCPU VM of docs/benchmarks.md, a vCPU that idles is descheduled by
the host (steal up to 36 % of a core while the loop slept, ~0 % while it spun) and power-saving
idle states do the same on a lab PC. Measured there on 2026-12-16 (10-s slews, simulated steel
beam): sleep-then-spin with 0.2 ms of spin, 11–210 overruns per run (the bare sleep-then-spin loop
4–298); the whole-period spin, 0–1 (bare 0–1), p99 period error 3–15 µs. The price is a busy core
for the length of a run (seconds), which a controller of a rig can afford. Two side effects: a
spinning loop holds the GIL, so the recorder's writer thread only gets it by a forced switch
(``sys.getswitchinterval()``, 0.1 ms while armed) at an arbitrary moment — a few bytecodes around
its system calls, ~10 times a second; and a sink that streams from a thread of this process
(labrig.live's fallback; the live view normally streams from its own process) sees no gap in the
loop (``next_wake`` is the deadline just passed) and falls back on its gate's time-outs.

When sleeping (``spin_s`` set): a sleep ends late by the thread's timer slack (50 µs by default on
Linux) plus the wake-up latency; while armed the loop sets its slack to 1 ns (``set_timer_slack``),
which on that VM cut the overshoot from ~95 to ~45 µs at the median (~155 → ~85 µs at p99 in quiet
runs), so 0.2 ms of spin leaves >100 µs of margin.

Signals. First SIGINT: controlled stop — the command ramps to 0 V within ``stop_ramp_s`` (40 ms)
and the rig goes safe (exit 130). Second SIGINT: 0 V at once. SIGTERM: 0 V at once (exit 130).
"""

from __future__ import annotations

import gc
import math
import operator
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from drivers.faults import DAQFault
from labrig import __version__
from labrig.bias import BiasWindow, remove_bias
from labrig.control.design import Design
from labrig.control.law import ControlLaw, LawOptions
from labrig.errors import BadInput, ExitCode, RecordingError
from labrig.metrics import slew_metrics
from labrig.ostime import RT_PRIORITY, rt_throttle, set_rt_priority, set_timer_slack
from labrig.rig import Rig
from labrig.safety import Supervisor, exit_code_for, interlock_for
from labrig.series import Column

# The armed phase kept real time if its wall time exceeded the time its rows covered by no more
# than this (the first wait and the stop's bookkeeping are a period or two).
REALTIME_SLACK_PERIODS, REALTIME_SLACK_FRACTION = 10, 0.01
SPIN_S = 2e-4              # a spin window when sleeping: sleeps overshoot by ~45 µs (p50), ~90 µs (p99)
TIMER_SLACK_NS = 1          # while armed (Linux): sleeps end when asked, not up to 50 µs later
# The OS knobs live in labrig.ostime (the simulated rig's device emulator uses them too).


class WallClock:
    """Real-time pacing: sleep, then spin for the last ``spin_s`` (a sleep ends ~50–100 µs late)."""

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


@dataclass
class SlewOptions:
    target: float                              # absolute hub angle, rad (pot zero)
    slew_time: float | None = None             # t_f − t_0, s (default: the rig file's)
    duration: float | None = None              # run time, s (default slew_time + settle)
    settle: float | None = None                # s past t_f (default: the rig file's controller.settle_time)
    rate_hz: float = 1000.0
    realtime: bool = True
    law: LawOptions = field(default_factory=LawOptions)
    slew_rate: float = 5000.0                  # V/s limit on e_a
    overrun_limit: int | None = None           # consecutive overruns that trip loop_watchdog (None: off;
                                               # the time between commands is bounded regardless)
    spin_s: float | None = None                # real time: spin this last stretch before a deadline (None: all)
    read_timeout: float = 0.05                 # s; a read that blocks longer trips loop_watchdog
    sample_margin_s: float = 2.5e-4            # real time: deadlines this long after the device's sample
                                               # instants (its frame's transfer), when it reports them
    preflight_samples: int = 20
    stop_ramp_s: float = 0.04
    record_root: Path | None = Path("runs")
    record_dir: Path | None = None             # exact directory (overrides record_root)
    calibration: dict | None = None
    calibration_note: str | None = None        # why there is none (where it was looked for), for the warning
    bias_removal: bool = True                  # measure and remove the gauges' zero offsets at rest (preflight)
    allow_unstable: bool = False               # arm a law whose predicted closed loop is unstable (experiments)
    rt_priority: bool = False
    cpu: int | None = None
    stream: Any = None                         # live sink with put_nowait(row) (labrig.live)
    on_tick: Callable[["SlewLoop", int], None] | None = None   # test hook, called before each read
    on_event: Callable[[dict], None] | None = None   # told of each event as it happens (the screen)
    install_signals: bool = True


@dataclass
class SlewResult:
    exit_code: int
    exit_status: str
    summary: dict
    record_dir: Path | None
    interlocks: list[dict]
    warnings: list[str]


COLUMNS = {"t_s": "float64", "wall_s": "float64", "tick": "int64", "seq": "int64", "angle_rad": "float64", "target_rad": "float64",
           "u_mu": "float64", "command_v": "float64", "dac_v": "float64", "amp_enabled": "bool",
           "limit_low": "bool", "limit_high": "bool", "phase": "int64", "period_s": "float64",
           "compute_s": "float64", "overrun": "bool"}


class SlewLoop:
    """One slew on one rig. ``run()`` returns a SlewResult; it never leaves the rig armed."""

    def __init__(self, rig: Rig, design: Design, opts: SlewOptions) -> None:
        self.rig, self.design, self.opts = rig, design, opts
        cfg = rig.cfg
        self.cfg = cfg
        self.dt = 1.0 / opts.rate_hz
        self.n_g = cfg.n_gauges
        self.slew_time = opts.slew_time if opts.slew_time is not None else cfg.controller.slew_time
        settle = opts.settle if opts.settle is not None else cfg.controller.settle_time
        self.duration = opts.duration if opts.duration is not None else self.slew_time + settle
        lim = cfg.limits
        margin = 0.05 * (lim.limit_switch_angle[1] - lim.limit_switch_angle[0])
        self.supervisor = Supervisor(soft_angle=tuple(lim.soft_angle),
                                     sensor_angle=(lim.limit_switch_angle[0] - margin,
                                                   lim.limit_switch_angle[1] + margin),
                                     v_max=lim.motor_voltage, slew_rate=opts.slew_rate, dt=self.dt,
                                     overrun_limit=opts.overrun_limit,
                                     limit_cycle_window=lim.limit_cycle_window,
                                     limit_cycle_fraction=lim.limit_cycle_fraction)
        self.unstable: list[dict] = []         # the predicted closed loop's unstable poles (check_request)
        self.bias_meta: dict = {"enabled": opts.bias_removal}   # bias removal's record (preflight)
        if opts.spin_s is not None and not (opts.spin_s >= 0.0 and math.isfinite(opts.spin_s)):
            raise BadInput(f"spin_s must be a finite number of seconds >= 0, got {opts.spin_s!r}")
        self.spin_s = 1.0 / opts.rate_hz if opts.spin_s is None else float(opts.spin_s)
        self.clock = WallClock(self.spin_s) if opts.realtime else VirtualClock()
        # A device that streams on its own clock paces the armed loop by its samples' arrival.
        self._paced = bool(opts.realtime and rig.daq.streams)
        self._loop_watchdog_s = float(cfg.wiring.loop_watchdog)
        # A read that blocks past the loop watchdog is that watchdog's trip (ReadTimeout).
        self._read_timeout = min(opts.read_timeout, self._loop_watchdog_s) if opts.realtime else opts.read_timeout
        self.armed_at: float | None = None     # clock time of arming and of the safe stop (the armed
        self.safe_at: float | None = None      # phase's wall time, in real time)
        self.run_time_s = 0.0                  # the time the armed rows covered (tick or device time)
        self._safe_error: BaseException | None = None     # why a safe stop could not reach the device
        self._record_error: BaseException | None = None   # why the recording stopped taking rows
        self.scale_e = np.concatenate([[cfg.signal_chain.c_p], cfg.signal_chain.c_s])
        # The per-tick helpers' constants: e's scales as floats, the rows' per-channel keys.
        self._scale_p, *self._scale_s = self.scale_e.tolist()
        self._strain_keys = tuple(f"strain_{k}" for k in range(self.n_g))
        self._ai_keys = tuple(f"ai_{k}" for k in range(rig.daq.n_ai))
        self.kappa = cfg.signal_chain.command_scale
        self.warnings: list[str] = []
        self.events: list[dict] = []
        self.recorder = None
        self.skipped_samples = 0               # samples a late tick skipped to use the newest (_realign)
        self.arrival_lag_s = 0.0               # median time from a sample's instant to its arrival (preflight)
        self.stop_request: str | None = None   # "soft", "hard" (Ctrl-C once, twice), "term", "hup", "quit"
        self._sigints = 0
        # work_cpu: the loop thread's own CPU time per tick (read → record → watchdog → the next
        # idle()), which excludes time it was runnable but not run (other threads and processes,
        # a hypervisor's steal): a tick over its period by this measure is the loop's own overrun.
        # Per-tick series in preallocated columns (labrig.series: no heap growth while armed).
        self.timing = {k: Column() for k in ("period_error", "compute", "overrun", "work_cpu")}
        self.stream_drops = 0
        self._rows: dict[str, Column] = {k: Column() for k in ("t_s", "angle_rad", "command_v", *self._strain_keys)}

    # ---- helpers ----------------------------------------------------------------------------

    def event(self, name: str, t_s: float, **details: Any) -> None:
        ev = {"name": name, "t_s": float(t_s), **details}
        self.events.append(ev)
        if self.recorder is not None:
            try:
                self.recorder.event(name, t_s, **details)
            except RecordingError as exc:
                if self._record_error is None:
                    self._record_error = exc
        if self.opts.on_event is not None:
            self.opts.on_event(ev)

    def _trip(self, name: str, t_s: float, detail: str, **extra: Any) -> None:
        """Latch a stopping interlock in the supervisor and record it as an event."""
        self.supervisor.trip_once(name, t_s, detail)
        self.event("interlock", t_s, interlock=name, detail=detail, **extra)

    def _stop_name(self) -> str:
        return "interrupted" if self.stop_request in ("soft", "hard") else "terminated"

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        self.event("warning", 0.0, text=text)

    def _e(self, theta: float, strains: np.ndarray, target: float) -> list[float]:
        # scale_e · (θ − target, strains) as a list of floats (what ControlLaw.step takes without
        # a conversion): element by element the products numpy's array expression gives.
        strains = strains.tolist()
        if len(strains) != len(self._scale_s):        # numpy's broadcasting (and its error) decides
            return (self.scale_e * np.concatenate([[theta - target], strains])).tolist()
        e = [self._scale_p * (theta - target)]
        e += map(operator.mul, self._scale_s, strains)
        return e

    def _record(self, row: dict, *, metrics: bool = True) -> None:
        if metrics:                                # the final safe row is the exit, not the control law
            for k, col in self._rows.items():
                col.append(row[k])
        rec = self.recorder
        if rec is not None:
            try:
                rec.append(row)
            except RecordingError as exc:              # the loop stops at the end of this tick
                if self._record_error is None:
                    self._record_error = exc
        stream = self.opts.stream
        if stream is not None:
            try:
                stream.put_nowait(row)
            except Exception:                      # a full or dead viewer never stops the run
                self.stream_drops += 1

    def _columns(self) -> dict:
        cols = dict(COLUMNS)
        for k in range(self.n_g):
            cols[f"strain_{k}"] = "float64"
        for k in range(self.rig.daq.n_ai):
            cols[f"ai_{k}"] = "float64"
        return cols

    def _row(self, tick: int, t: float, sample, reading, target: float, u: float, e_a: float, dac_v: float,
             period: float, compute: float, overrun: bool, phase: int) -> dict:
        rig = self.rig
        row = {"t_s": t, "wall_s": time.time(), "tick": tick, "seq": sample.seq if sample is not None else -1,
               "angle_rad": reading.theta if reading is not None else math.nan, "target_rad": target,
               "u_mu": u, "command_v": e_a, "dac_v": dac_v, "amp_enabled": rig.amplifier.enabled,
               "limit_low": rig.limit_low.tripped, "limit_high": rig.limit_high.tripped,
               "phase": phase, "period_s": period, "compute_s": compute, "overrun": overrun}
        strains = reading.strains if reading is not None else np.full(self.n_g, math.nan)
        row.update(zip(self._strain_keys, strains.tolist()))     # tolist: Python floats, as float() gives
        ai = sample.ai if sample is not None else np.full(rig.daq.n_ai, math.nan)
        row.update(zip(self._ai_keys, ai.tolist()))
        return row

    # ---- signals ----------------------------------------------------------------------------

    def _on_sigint(self, signum, frame) -> None:
        self._sigints += 1
        self.stop_request = "soft" if self._sigints == 1 else "hard"

    def _on_sigterm(self, signum, frame) -> None:
        # SIGTERM, SIGHUP (the terminal or the SSH session closed), SIGQUIT (Ctrl-\): 0 V at once.
        self.stop_request = _SIGNAL_STOPS.get(signum, "term")

    def _install_signals(self):
        if not self.opts.install_signals or threading.current_thread() is not threading.main_thread():
            return None
        saved = {signal.SIGINT: signal.signal(signal.SIGINT, self._on_sigint)}
        for sig in _SIGNAL_STOPS:
            saved[sig] = signal.signal(sig, self._on_sigterm)
        return saved

    @staticmethod
    def _restore_signals(saved) -> None:
        if saved is not None:
            for sig, handler in saved.items():
                signal.signal(sig, handler)

    def _realtime_setup(self) -> None:
        if self.opts.cpu is not None:
            try:
                os.sched_setaffinity(0, {self.opts.cpu})
                self.event("cpu_affinity", 0.0, cpu=self.opts.cpu)
            except (AttributeError, OSError, ValueError) as exc:
                self.warn(f"CPU affinity {self.opts.cpu} not set ({exc})")
        if self.opts.rt_priority:
            try:
                set_rt_priority()
                self.event("rt_priority", 0.0, policy="SCHED_FIFO", priority=RT_PRIORITY)
                throttle = rt_throttle()
                if throttle is not None and self.opts.spin_s is None and self.opts.realtime:
                    runtime, period = throttle
                    self.warn(f"real-time priority with the whole-period spin: the kernel's RT throttling "
                              f"(sched_rt_runtime_us {runtime} of {period}) takes the CPU away for "
                              f"{(period - runtime) / 1e3:g} ms every {period / 1e6:g} s, an overrun each time; "
                              "use --spin MS with --rt, or set kernel.sched_rt_runtime_us to -1")
            except (AttributeError, OSError) as exc:
                self.warn(f"real-time priority not available ({exc}); running at normal priority")

    # ---- lifecycle --------------------------------------------------------------------------

    def check_request(self, target: float) -> None:
        """The checks before arming that need no sample (and no open rig): target, gains,
        calibration, the predicted closed loop's stability. Raises BadInput (refuse, exit 2)
        before anything is recorded."""
        lim = self.cfg.limits
        if not lim.soft_angle[0] <= target <= lim.soft_angle[1]:
            raise BadInput(f"target {math.degrees(target):.3f}° is outside the soft limits "
                           f"[{math.degrees(lim.soft_angle[0]):.3f}°, {math.degrees(lim.soft_angle[1]):.3f}°] "
                           f"of {self.cfg.source}; refusing to arm")
        law = self.law
        for name, arr in (("g", law.g), ("schedule", None if law.schedule is None else law.schedule.g)):
            if arr is not None and not np.all(np.isfinite(arr)):
                raise BadInput(f"controller gains {name} are not finite; refusing to arm")
        if self.opts.calibration is None:
            if not self.rig.simulated:
                # The note says why (where it looked, what it skipped) and the command that fixes it.
                note = self.opts.calibration_note or "no valid calibration for this rig"
                advice = "" if "labrig calibrate" in note else "; run `labrig calibrate` before arming hardware"
                raise BadInput(f"{note}{advice}; refusing to arm")
            self.warn(self.opts.calibration_note or
                      "no calibration: using the rig file's nominal c_p, c_s and zero offsets (simulated rig)")
        elif self.opts.calibration_note:
            self.warn(self.opts.calibration_note)      # e.g. newer calibration files skipped as invalid
        # The design model closed with the gains that will run (for the time-varying law, the
        # constant gains it ends on): an unstable loop is refused unless asked for.
        from labrig.run_modes import describe_unstable, predicted_unstable

        self.unstable = predicted_unstable(self.design, law.g, law.torque)
        if self.unstable:
            o = self.opts.law
            what = (f"the predicted closed loop (design model; feedback {o.feedback}, {o.gains} gains"
                    f"{', rate gains' if law.g[self.n_g + 1:].any() else ''}"
                    f"{', torque shaping' if law.torque is not None else ''}) is unstable: "
                    f"{describe_unstable(self.unstable)}")
            if not self.opts.allow_unstable:
                raise BadInput(f"labrig slew: {what}; refusing to arm (--allow-unstable runs it, for experiments)")
            self.warn(f"{what}; armed anyway (--allow-unstable): the limit_cycle interlock is the guard")

    def _note_bias(self, meta: dict) -> None:
        self.bias_meta = meta
        if self.recorder is not None:
            self.recorder.meta["bias_removal"] = meta       # in the final meta.json, a refused run's too

    def preflight(self, target: float) -> float:
        """The device's sample rate and the sensor checks, the last thing before arming (from its
        last keep-alive write to the first tick the device watchdog must not expire); returns the
        start angle. Raises BadInput (refuse, exit 2) or a DAQFault."""
        lim = self.cfg.limits
        rate = self.rig.daq.sample_clock_hz          # a serial device's is known once it answered
        if rate is not None and not math.isclose(rate, self.opts.rate_hz, rel_tol=1e-9):
            raise BadInput(f"the device samples at {rate:g} Hz, the loop would run at {self.opts.rate_hz:g} Hz "
                           "(one sample per tick); refusing to arm")
        thetas, lags = [], []
        # Bias removal takes the preflight's last bias_removal.samples samples (labrig.bias).
        b = self.cfg.bias_removal
        bias = BiasWindow(self.rig.gauges, b.samples, b.blocks) if self.opts.bias_removal else None
        n_pre = max(self.opts.preflight_samples, bias.n if bias is not None else 0)
        for i in range(n_pre):
            self.rig.command(0.0)              # keep-alive for the device watchdog; amplifier still disabled
            sample = self.rig.read(self.opts.read_timeout)
            if bias is not None and i >= n_pre - bias.n:
                bias.add(sample)
            lags.append(self.rig.daq.now() - sample.t)
            reading = self.rig.read_engineering(sample)
            bad = self.supervisor.check_angle(reading.theta)
            if bad == "sensor_range":
                raise BadInput(f"pot reads {math.degrees(reading.theta):.3f}°, outside the plausible range; "
                               "refusing to arm")
            thetas.append(reading.theta)
        start = float(np.mean(thetas))
        if not lim.soft_angle[0] <= start <= lim.soft_angle[1]:
            raise BadInput(f"hub at {math.degrees(start):.3f}°, outside the soft limits; refusing to arm")
        if bias is not None:                   # the gauges' zeros at rest (refuses a moving beam)
            remove_bias(self.rig, bias, self.cfg.bias_removal, source=self.cfg.source, period_s=self.dt,
                        note=self._note_bias)
        # How late after its instant a sample is in hand (the later reads of preflight wait for each
        # frame, so their lag is its arrival): the deadlines go that far after the instants, so a
        # read finds its own sample, neither waiting long nor leaving it for the next tick.
        tail = sorted(lags[len(lags) // 2:])
        self.arrival_lag_s = tail[len(tail) // 2] if tail else 0.0
        return start

    def run(self) -> SlewResult:
        # The loop's signal handlers stay until the recording is closed: a SIGTERM during the
        # summary must not leave meta.json unfinished (it is noted; the run is already safe).
        saved = self._install_signals()
        try:
            return self._run()
        finally:
            self._restore_signals(saved)

    def _run(self) -> SlewResult:
        opts = self.opts
        target = float(opts.target)
        exit_status, code = "ok", 0
        run_dir = None
        gc_was_enabled = gc.isenabled()
        try:
            self.law = ControlLaw(self.design, self.dt, opts.law)
        except ValueError as exc:
            raise BadInput(f"labrig slew: {exc}") from None
        try:
            self._realtime_setup()
            self.check_request(target)
            # The slow steps before the rig is opened (the recording ~0.1 s, a full collection
            # ~35 ms): from the zeroing write of open on, a device on its own clock trips its
            # watchdog (50 ms) unless the host writes, through preflight to the first tick.
            run_dir = self._open_recording(target, None)
            for col in (*self.timing.values(), *self._rows.values()):
                col.reserve(self.n_ticks + 2)     # ~80 ms for 600 s: also before the rig is opened
            gc.collect()
            gc.disable()              # then off while armed (re-enabled below)
            with self.rig:
                start = self.preflight(target)
                if self.recorder is not None:
                    self.recorder.meta["slew"]["start_rad"] = start   # in the final meta.json
                self._run_armed(target, start)
        except BadInput:
            if self.recorder is not None:
                self.recorder.close(exit_status="refused", exit_code=2, summary={})
            raise
        except DAQFault as exc:
            if self.safe_at is None:                  # a fault in preflight: never armed
                self._trip(interlock_for(exc), 0.0, str(exc), armed=False)
            else:                                     # at the close, after the armed phase's own stop
                self.event("close_failed", self.run_time_s, detail=str(exc))
                if self.supervisor.trip is None:
                    self._trip(interlock_for(exc), self.run_time_s, f"at the close: {exc}")
        except BaseException as exc:                  # internal error outside the tick: still safe (with rig)
            exit_status, code = f"internal error: {exc.__class__.__name__}: {exc}", ExitCode.INTERNAL
            self.event("internal_error", 0.0, detail=str(exc))
            if not isinstance(exc, Exception):
                raise
        finally:
            if gc_was_enabled:
                gc.enable()
        trip = self.supervisor.trip
        if trip is not None and code == 0:
            code = exit_code_for(trip.name)
            exit_status = trip.name
        summary = self.summary(target)
        summary["exit_status"] = exit_status
        if self.recorder is not None:
            try:
                self.recorder.close(exit_status=exit_status, exit_code=code, summary=summary)
            except RecordingError as exc:              # the run is over and safe: say so, keep the result
                self.warnings.append(f"the recording could not be finalised: {exc}")
                summary["warnings"] = list(self.warnings)
                if code == 0:
                    code, exit_status = exit_code_for("recording_failed"), "recording_failed"
                    summary["exit_status"] = exit_status
        return SlewResult(exit_code=code, exit_status=exit_status, summary=summary, record_dir=run_dir,
                          interlocks=[e for e in self.events if e["name"] == "interlock"], warnings=self.warnings)

    def _open_recording(self, target: float, start: float | None):
        opts = self.opts
        if opts.record_dir is None and opts.record_root is None:
            return None
        from labrig.record import Recorder, new_run_dir

        run_dir = Path(opts.record_dir) if opts.record_dir is not None else new_run_dir(opts.record_root,
                                                                                           self.cfg.name)
        d = self.design
        meta = {"rig": self.cfg.to_dict(), "rig_source": self.cfg.source, "calibration": opts.calibration or
                {"source": "nominal (rig file)", "c_p": self.cfg.signal_chain.c_p,
                 "c_s": list(self.cfg.signal_chain.c_s)},
                "gains": {"source": opts.law.gains, "g": self.law.g.tolist(), "g_ss": d.g_ss.tolist(),
                          "feedback": opts.law.feedback, "time_varying": opts.law.time_varying,
                          "torque_shaping": opts.law.torque_shaping, "command_scale_v_per_mu": self.kappa},
                "slew": {"target_rad": target, "start_rad": start, "slew_time_s": self.slew_time,
                         "duration_s": self.duration, "rate_hz": opts.rate_hz, "realtime": opts.realtime,
                         "spin_s": self.spin_s if opts.realtime else None},
                "stability": {"predicted_unstable": self.unstable, "allow_unstable": opts.allow_unstable},
                "bias_removal": self.bias_meta,
                "backend": self.rig.backend, "labrig_version": __version__}
        self.recorder = Recorder(run_dir, self._columns(), meta, background=True)
        for w in self.warnings:
            self.recorder.event("warning", 0.0, text=w)
        return run_dir

    def _make_safe(self, t_s: float) -> None:
        """``Rig.safe()`` (0 V, amplifier disabled, brake), written to the device. If the device
        cannot be reached (the link is gone), the stop is still made on the host's side (its
        amplifier state disabled, its command 0 — what the recording's last row says was
        commanded) and recorded once, with when and why it could not be written
        (``safe_unreached``, and ``_safe_error``); the device's own watchdog zeroes its outputs."""
        try:
            self.rig.safe()
        except (DAQFault, OSError) as exc:
            if self._safe_error is None:
                self._safe_error = exc
                self.event("safe_unreached", t_s, detail=f"0 V and disable could not be written to the device "
                           f"({exc}); its watchdog ({self.rig.daq.watchdog_s:g} s) zeroes its outputs")

    _STOP_DETAIL = {"soft": "Ctrl-C: the command ramps to 0 V", "hard": "a second Ctrl-C: 0 V at once",
                    "term": "SIGTERM: 0 V at once", "hup": "SIGHUP (the terminal closed): 0 V at once",
                    "quit": "SIGQUIT (Ctrl-\\): 0 V at once"}

    def _stop_detail(self, before_arming: bool = False) -> str:
        detail = self._STOP_DETAIL.get(self.stop_request or "", f"{self.stop_request} stop")
        return f"{detail} (before arming)" if before_arming else detail

    def _stop_ramp(self, tick: int, e_a_from: float, t_from: float) -> None:
        """Controlled stop: ramp e_a to 0 V within stop_ramp_s, reading and recording each tick,
        paced as the armed ticks are (by the device's samples when it streams, else by a grid).
        A second Ctrl-C or a SIGTERM during the ramp ends it at once (recorded as a ``stop``
        event); so does the loop watchdog."""
        n = max(1, int(self.opts.stop_ramp_s / self.dt))
        clock, rig, dt = self.clock, self.rig, self.dt
        t0 = clock.now()
        target = self.opts.target
        last_write = t0
        for j in range(1, n + 1):
            t = t_from + j * dt
            if self.stop_request in HARD_STOPS:
                self.event("stop", t, request=self.stop_request, detail=self._stop_detail())
                return
            if self._paced:
                self.skipped_samples += rig.daq.skip_to_newest()
            else:
                clock.wait_until(t0 + j * dt)
            sample = rig.read(self._read_timeout)
            reading = rig.read_engineering(sample, check_limits=False)
            e_a = e_a_from * (1.0 - j / n)
            gap = clock.now() - last_write
            if clock.realtime and gap > self._loop_watchdog_s:
                self.event("stop", t, request="loop_watchdog",
                           detail=f"the ramp's command went unrefreshed for {gap * 1e3:.1f} ms: 0 V at once")
                return
            out = rig.command(e_a)
            last_write = clock.now()
            self._record(self._row(tick + j, t, sample, reading, target, e_a / self.kappa,
                                   out.armature_v, out.dac_v, dt, 0.0, False, 4))

    def _run_armed(self, target: float, start: float) -> None:
        rig, sup, law, opts = self.rig, self.supervisor, self.law, self.opts
        n_ticks = self.n_ticks
        if self.stop_request is not None:              # Ctrl-C / SIGTERM during preflight: never arm
            self._trip(self._stop_name(), 0.0, self._stop_detail(before_arming=True), armed=False)
            self._make_safe(0.0)
            self._record(self._row(0, 0.0, None, None, target, 0.0, 0.0, 0.0, self.dt, 0.0, False, -1),
                         metrics=False)
            self.event("safe", 0.0)
            return
        rig.enable()
        realtime = self.clock.realtime
        clock, dt, kappa = self.clock, self.dt, self.kappa
        # The loop watchdog bounds the time between two commands written to the device, whatever
        # the ticks counted (a stall in a wait, a read, the law or the OS is the same to the rig).
        wd_s = self._loop_watchdog_s
        last_write = clock.now()
        self.armed_at = last_write
        self.event("armed", 0.0, target_rad=target, start_rad=start)
        # The recorder's writer thread shares the GIL; a short switch interval bounds how long it can
        # hold the loop off a deadline (the default 5 ms is five periods at 1 kHz).
        old_switch = sys.getswitchinterval()
        old_slack = None
        if realtime:
            sys.setswitchinterval(1e-4)
            # The kernel may end a normal thread's sleep up to its timer slack (50 µs) late; with
            # the slack at 1 ns the sleep ends nearer the spin window's start (the spin then
            # absorbs only the wake-up latency).
            old_slack = set_timer_slack(TIMER_SLACK_NS)
        # The collector was run and switched off before preflight (a full collection can take 100 ms);
        # run() switches it back on.
        law.reset(self._e(start, np.zeros(self.n_g), target))
        # Pacing. A device that streams on its own clock paces the loop: each tick starts when its
        # sample is in hand (after dropping all but the newest, if the loop fell behind: an
        # overrun). Otherwise deadlines are kept on a fixed grid; a tick that starts more than a
        # period late is an overrun and the grid is re-anchored (missed slots are skipped, not run
        # back to back).
        paced = self._paced
        daq = rig.daq
        next_deadline = 0.0
        tick, last_tick_start, e_a, reading, sample = 0, None, 0.0, None, None
        t, seq0 = -dt, None                    # the tick's time from arming; paced: the first sample's seq
        t_last_tick = (n_ticks - 0.5) * dt
        t0_device, clock_tol = 0.0, 5 * dt     # paced: the first sample's stamp; the clocks' tolerance
        # A live sink that can use it is told when the loop next wants the GIL (labrig.live).
        wake_sink = opts.stream if realtime and hasattr(opts.stream, "next_wake") else None
        spin = self.spin_s
        cpu_mark, work_cpu = None, self.timing["work_cpu"]
        lag = self.arrival_lag_s
        read_timeout = self._read_timeout
        # The tick's constants and per-tick series, looked up once (none changes while armed).
        t_period_error, t_compute, t_overrun = (self.timing[k] for k in ("period_error", "compute", "overrun"))
        if paced and spin >= dt:
            daq.busy_wait = True               # the whole-period spin: the read polls, never sleeps
        check = daq.sample_check
        old_age = check.max_age_s
        try:
            try:
                next_deadline = self._first_deadline()      # drains the link: may meet a fault
                # From here on the law acts on fresh data or the run stops (StaleSample): a sample
                # older than wiring.max_sample_age when read (a device that lags, or one that
                # streams faster than it said, whose backlog grows) is stale_sample.
                if realtime:
                    check.max_age_s = self.cfg.wiring.max_sample_age
            except DAQFault as exc:
                self._make_safe(0.0)
                self._trip(interlock_for(exc), 0.0, str(exc))
                n_ticks = 0
            for tick in range(n_ticks):
                if self.stop_request is not None:
                    t_stop = t + dt
                    self._trip(self._stop_name(), t_stop, self._stop_detail())
                    if self.stop_request == "soft":
                        try:
                            self._stop_ramp(tick, e_a, t_stop)
                        except DAQFault as exc:       # the link failed during the ramp: 0 V at once
                            self._make_safe(t_stop)
                            self.event("stop", t_stop, request="fault", detail=f"the ramp met a fault: {exc}")
                    break
                deadline = next_deadline
                if realtime:
                    rig.daq.idle()                 # device-side work in the wait (DAQ.idle)
                    if cpu_mark is not None:
                        work_cpu.append(time.thread_time() - cpu_mark)
                if not paced:
                    clock.wait_until(deadline)
                elif spin < dt:                    # sleep until the spin window before the sample is due
                    clock.wait_until(deadline - spin)
                t = tick * dt if seq0 is None else t + dt
                try:
                    if paced:
                        if opts.on_tick is not None:
                            opts.on_tick(self, tick)
                        skipped = daq.skip_to_newest()  # act on the newest sample: behind is an overrun
                        sample = rig.read(read_timeout)
                        t_start = clock.now()
                        cpu_mark = time.thread_time()
                        # The run's time is the device's: samples skipped are time that passed.
                        if seq0 is None:
                            seq0, t0_device = sample.seq, sample.t
                        t = (sample.seq - seq0) * dt
                        if t > t_last_tick:         # the run's time is over (samples were skipped)
                            break
                        # Its sequence numbers and its clock must tell the same time at the rate it
                        # declared: a device that streams faster (or slower) than it said is refused.
                        clock_gap = (sample.t - t0_device) - t
                        if not -clock_tol - 1e-3 * t <= clock_gap <= clock_tol + 1e-3 * t:
                            raise _Interlock("link_protocol", f"the device's sample clock disagrees with its declared "
                                             f"rate: {sample.seq - seq0} samples are {t:.4f} s at "
                                             f"{opts.rate_hz:g} Hz, its stamps say {sample.t - t0_device:.4f} s")
                        deadline = sample.t + lag       # when it was due in hand
                        next_deadline = deadline + dt
                        late = skipped > 0
                        if late:
                            self.skipped_samples += skipped
                    else:
                        t_start = clock.now()
                        if realtime:
                            cpu_mark = time.thread_time()
                        next_deadline = deadline + dt
                        late = realtime and t_start > next_deadline
                        if opts.on_tick is not None:
                            opts.on_tick(self, tick)
                        if late:
                            next_deadline = self._realign(t_start)   # reads the link: inside the fault handling
                        sample = rig.read(read_timeout)
                    period = (t_start - last_tick_start) if last_tick_start is not None else dt
                    period_err = t_start - deadline
                    last_tick_start = t_start
                    reading = rig.read_engineering(sample)
                    bad = sup.check_angle(reading.theta)
                    if bad is not None:
                        raise _Interlock(bad, f"angle {math.degrees(reading.theta):.3f}°")
                    e = self._e(reading.theta, reading.strains, target)
                    try:
                        u = law.step(t, e)
                        e_a = sup.limit_command(kappa * u)
                    except Exception as exc:
                        raise _Interlock("control_exception", f"{exc.__class__.__name__}: {exc}") from exc
                    if sup.check_limit_cycle() is not None:
                        raise _Interlock("limit_cycle", sup.limit_cycle_detail())
                    if realtime:
                        gap = clock.now() - last_write
                        if gap > wd_s:
                            raise _Interlock("loop_watchdog", f"the command went unrefreshed for {gap * 1e3:.1f} ms "
                                                              f"(wiring.loop_watchdog {wd_s * 1e3:g} ms)")
                    out = rig.command(e_a)
                except (DAQFault, _Interlock) as exc:
                    self._make_safe(t)                 # 0 V and disabled in the tick it is seen
                    if isinstance(exc, _Interlock):
                        self._trip(exc.name, t, exc.detail)
                    else:
                        self._trip(interlock_for(exc), t, str(exc))
                    break
                if realtime:
                    last_write = clock.now()
                    compute = last_write - t_start
                    # Paced by the device, an overrun is a tick that found samples skipped (the loop
                    # fell behind its device); on the host's grid, one that ended past its next deadline.
                    overrun = late or (not paced and last_write > next_deadline)
                else:
                    compute, overrun = 0.0, False
                t_period_error.append(period_err if realtime else 0.0)
                t_compute.append(compute)
                t_overrun.append(1.0 if overrun else 0.0)
                if wake_sink is not None:
                    wake_sink.next_wake = next_deadline - spin
                self._record(self._row(tick, t, sample, reading, target, u, out.armature_v, out.dac_v,
                                       period, compute, bool(overrun), law.phase_code))
                if self._record_error is not None:   # the disk filled (or failed): stop, recorded
                    self._make_safe(t)
                    self._trip("recording_failed", t, f"{self._record_error}; the run was stopped")
                    break
                wd = sup.check_overrun(bool(overrun))
                if wd is not None:
                    self._make_safe(t)
                    self._trip(wd, t, f"{sup.consecutive_overruns} consecutive overruns")
                    break
            else:
                tick = n_ticks
        finally:
            daq.busy_wait = False
            check.max_age_s = old_age
            if wake_sink is not None:
                wake_sink.next_wake = math.inf
            sys.setswitchinterval(old_switch)
            if old_slack is not None:
                set_timer_slack(old_slack)
            # The run's own time: what its rows covered (on the grid, or on the device's sample clock).
            rows_t = self._rows["t_s"]
            t_end = (float(rows_t.values[-1]) + dt) if len(rows_t) else 0.0
            self._make_safe(t_end)
            self.safe_at = clock.now()
            self.run_time_s = t_end
            # The recording ends with the 0 V command, amplifier disabled.
            self._record(self._row(tick + 1, t_end, sample, reading, target, 0.0, 0.0, 0.0,
                                   self.dt, 0.0, False, -1), metrics=False)
            # _safe_error: a safe stop of this run (this one or an earlier) could not reach the device.
            self.event("safe", t_end, **({} if self._safe_error is None else {"reached": False}))

    def _first_deadline(self) -> float:
        """The first tick's deadline. In real time, with a device that streams on its own clock,
        the samples that arrived since preflight are dropped first (the loop would otherwise run
        that many samples behind for the whole slew), and the grid is put ``sample_margin_s`` after
        the device's sample instants, so each read finds its sample already there."""
        if not self.clock.realtime:
            return self.clock.now() + self.dt
        daq = self.rig.daq
        dropped = daq.discard_buffered()
        if dropped:
            self.event("buffer_flushed", 0.0, samples=dropped)
        if daq.next_sample_time() is not None:
            self.event("device_grid", 0.0, arrival_lag_s=self.arrival_lag_s, offset_s=self.sample_offset())
        return self._on_device_grid(self.clock.now())     # now: after the drain's I/O

    @property
    def n_ticks(self) -> int:
        """Ticks of the armed run (duration ÷ period)."""
        return int(round(self.duration / self.dt))

    def _on_device_grid(self, now: float) -> float:
        """The next deadline: ``sample_margin_s`` after the device's next sample instant — even
        when that is already past or close (the sample is then read at once: pushing the deadline
        a period on would leave it unread, and every later read would get the previous period's
        sample); a period after ``now`` if the device reports no instants, or reports one further
        ahead than two periods (a clock that cannot be the device's: waiting for it would hold the
        armed loop, deaf to Ctrl-C, as long as the bad stamp says)."""
        due = self.rig.daq.next_sample_time()
        if due is None or not due - now <= 2.0 * self.dt:
            return now + self.dt
        return due + self.sample_offset()

    def sample_offset(self) -> float:
        """How long after a device's sample instant a tick starts: ``sample_margin_s``, or the
        arrival lag measured in preflight + a tenth of a period if that is later (a device whose
        frames come late), at most 0.8 of a period (beyond it the loop waits on the device anyway)."""
        return min(max(self.opts.sample_margin_s, self.arrival_lag_s + 0.1 * self.dt), 0.8 * self.dt)

    def _realign(self, t_start: float) -> float:
        """After a tick that started more than a period late (an overrun): the samples the device
        took meanwhile are waiting; all but the newest are skipped (counted), so the loop does not
        run that many samples behind from then on, and the grid goes back onto the device's
        instants (re-anchored on ``t_start`` alone, the next reads could each wait up to a period,
        and one stall became a chain of overruns). With no device clock: ``t_start`` + a period."""
        self.skipped_samples += self.rig.daq.skip_to_newest()
        return self._on_device_grid(t_start)

    # ---- summary ----------------------------------------------------------------------------

    def timing_us(self) -> dict[str, np.ndarray]:
        """The per-tick timing series the summary's percentiles are taken from, in µs: |period
        error| (start − deadline), compute (read → command) and the thread's own CPU per tick."""
        return {"period_error": np.abs(np.asarray(self.timing["period_error"])) * 1e6,
                "compute": np.asarray(self.timing["compute"]) * 1e6,
                "work_cpu": np.asarray(self.timing["work_cpu"]) * 1e6}

    def summary(self, target: float) -> dict:
        r = {k: np.asarray(v, dtype=float) for k, v in self._rows.items()}
        m = slew_metrics(r["t_s"], r["angle_rad"], target, r["strain_0"], r["command_v"], self.dt)
        us = self.timing_us()
        pe, comp, work = us["period_error"], us["compute"], us["work_cpu"]
        trip = self.supervisor.trip
        realtime = self.opts.realtime
        wall = (self.safe_at - self.armed_at) if realtime and None not in (self.armed_at, self.safe_at) else None
        # Behind real time: the armed phase's wall time beyond the time its rows covered (a loop that
        # re-anchors its grid after each stall runs the whole slew late; a device-paced one does not).
        behind = max(0.0, wall - self.run_time_s) if wall is not None else None
        kept = None if behind is None else behind <= max(REALTIME_SLACK_PERIODS * self.dt,
                                                         REALTIME_SLACK_FRACTION * self.run_time_s)
        return {
            "target_deg": math.degrees(target),
            **m,
            "interlocks": [] if trip is None else [trip.name],
            "interlock_counts": dict(self.supervisor.counts),
            "limits": {"voltage_clamp": self.supervisor.clamps, "slew_rate": self.supervisor.slew_limited},
            "loop": {"ticks": int(len(self.timing["compute"])),
                     "overruns": int(np.sum(self.timing["overrun"])),
                     "period_error_us": {"p50": _pct(pe, 50), "p99": _pct(pe, 99), "max": _pct(pe, 100)},
                     "compute_us": {"p50": _pct(comp, 50), "p99": _pct(comp, 99), "max": _pct(comp, 100)},
                     "work_cpu_us": {"p50": _pct(work, 50), "p99": _pct(work, 99), "max": _pct(work, 100)},
                     "cpu_bound_ticks": int(np.count_nonzero(work > self.dt * 1e6)),
                     "skipped_samples": self.skipped_samples,
                     "arrival_lag_us": round(self.arrival_lag_s * 1e6, 1),
                     "rate_hz": self.opts.rate_hz, "realtime": self.opts.realtime,
                     "spin_s": self.spin_s if self.opts.realtime else None,
                     "paced_by": None if not realtime else ("device" if self._paced else "host"),
                     "run_s": round(self.run_time_s, 6),
                     "wall_s": None if wall is None else round(wall, 6),
                     "behind_s": None if behind is None else round(behind, 6),
                     "kept_real_time": kept},
            "stream_drops": self.stream_drops,
            "warnings": list(self.warnings),
            "modes": self._modes(r),
        }

    def _modes(self, r: dict) -> dict | None:
        """Closed-loop modes of the free decay after t_f (ERA), beside the design model's prediction."""
        law = getattr(self, "law", None)
        if law is None or r["t_s"].size == 0:
            return None
        from labrig.run_modes import predicted_modes, run_modes

        predicted = predicted_modes(self.design, law.g, law.torque)
        channels = np.column_stack([r["angle_rad"]] + [r[f"strain_{i}"] for i in range(self.n_g)])
        try:
            return run_modes(r["t_s"], channels, self.slew_time, self.dt, predicted)
        except np.linalg.LinAlgError:          # a record ERA cannot realise: no modes, not a failed run
            return None


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else 0.0


# The signals that end the process, besides SIGINT, and the stop request each makes (0 V at once).
_SIGNAL_STOPS = {signal.SIGTERM: "term",
                 **({signal.SIGHUP: "hup"} if hasattr(signal, "SIGHUP") else {}),
                 **({signal.SIGQUIT: "quit"} if hasattr(signal, "SIGQUIT") else {})}
HARD_STOPS = ("hard", "term", "hup", "quit")


class _Interlock(Exception):
    def __init__(self, name: str, detail: str) -> None:
        super().__init__(detail)
        self.name, self.detail = name, detail

