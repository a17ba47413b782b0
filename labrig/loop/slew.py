"""``SlewLoop``: one slew on one rig, from the checks to the closed recording.

The class is put together from the package's parts (each a mixin holding one concern): the
checks before arming (labrig.loop.preflight), the device grid (grid), the armed phase (armed),
its stops (stops), the rows (rows), the summary (summary), the signal handlers (signals) and the
OS settings (realtime). This module holds the state they share and the lifecycle's sequence.
"""

from __future__ import annotations

import gc
import math
from pathlib import Path
from typing import Any

import numpy as np

from drivers.faults import DAQFault
from labrig import __version__
from labrig.control.design import Design
from labrig.control.law import ControlLaw
from labrig.errors import BadInput, ExitCode, RecordingError
from labrig.loop.armed import ArmedPhase
from labrig.loop.clocks import VirtualClock, WallClock
from labrig.loop.grid import DeviceGrid
from labrig.loop.lifecycle import Lifecycle, LoopState
from labrig.loop.options import SlewOptions, SlewResult
from labrig.loop.preflight import Preflight
from labrig.loop.realtime import RealtimeSetup
from labrig.loop.rows import Rows
from labrig.loop.series import Column, Table
from labrig.loop.signals import SignalHandlers
from labrig.loop.stops import Stops
from labrig.loop.summary import Summary
from labrig.rig import Rig
from labrig.safety import Interlock, Supervisor, exit_code_for, interlock_for

__all__ = ["SlewLoop"]


class SlewLoop(Preflight, ArmedPhase, Stops, DeviceGrid, Rows, Summary, SignalHandlers,
               RealtimeSetup):
    """One slew on one rig. ``run()`` returns a SlewResult; it never leaves the rig armed."""

    def __init__(self, rig: Rig, design: Design, opts: SlewOptions) -> None:
        self.rig, self.design, self.opts = rig, design, opts
        cfg = rig.cfg
        self.cfg = cfg
        self.dt = 1.0 / opts.rate_hz
        self.n_g = cfg.n_gauges
        ctl = cfg.controller
        self.slew_time = opts.slew_time if opts.slew_time is not None else ctl.slew_time
        settle = opts.settle if opts.settle is not None else ctl.settle_time
        self.duration = opts.duration if opts.duration is not None else self.slew_time + settle
        lim = cfg.limits
        margin = 0.05 * (lim.limit_switch_angle[1] - lim.limit_switch_angle[0])
        self.supervisor = Supervisor(soft_angle=tuple(lim.soft_angle),
                                     sensor_angle=(lim.limit_switch_angle[0] - margin,
                                                   lim.limit_switch_angle[1] + margin),
                                     v_max=lim.motor_voltage, slew_rate=opts.slew_rate,
                                     dt=self.dt, overrun_limit=opts.overrun_limit,
                                     limit_cycle_window=lim.limit_cycle_window,
                                     limit_cycle_fraction=lim.limit_cycle_fraction)
        self.lifecycle = Lifecycle()
        self.unstable: list[dict] = []     # the predicted closed loop's unstable poles
        self.bias_meta: dict = {"enabled": opts.bias_removal}   # bias removal's record
        if opts.spin_s is not None and not (opts.spin_s >= 0.0 and math.isfinite(opts.spin_s)):
            raise BadInput(f"spin_s must be a finite number of seconds >= 0, got {opts.spin_s!r}")
        self.spin_s = 1.0 / opts.rate_hz if opts.spin_s is None else float(opts.spin_s)
        self.clock: WallClock | VirtualClock = (WallClock(self.spin_s) if opts.realtime
                                                else VirtualClock())
        # A device that streams on its own clock paces the armed loop by its samples' arrival.
        self._paced = bool(opts.realtime and rig.daq.streams)
        self._loop_watchdog_s = float(cfg.wiring.loop_watchdog)
        # A read that blocks past the loop watchdog is that watchdog's trip (ReadTimeout): in real
        # time an armed read may block as long as the watchdog, and no longer (a read_timeout
        # shorter than the rig's own watchdog would trip "loop_watchdog" before it is due).
        self._read_timeout = self._loop_watchdog_s if opts.realtime else opts.read_timeout
        self.armed_at: float | None = None     # clock time of arming and of the safe stop (the
        self.safe_at: float | None = None      # armed phase's wall time, in real time)
        self.run_time_s = 0.0                  # the time the armed rows covered (tick or device)
        self._safe_error: BaseException | None = None     # why a safe stop missed the device
        self._record_error: BaseException | None = None   # why the recording stopped taking rows
        self.scale_e = np.concatenate([[cfg.signal_chain.c_p], cfg.signal_chain.c_s])
        # The per-tick helpers' constants: e's scales as floats, the rows' per-channel keys.
        self._scale_p, *self._scale_s = self.scale_e.tolist()
        self._strain_keys = tuple(f"strain_{k}" for k in range(self.n_g))
        self._ai_keys = tuple(f"ai_{k}" for k in range(rig.daq.n_ai))
        self._target = math.nan                # the rows' target_rad (run)
        self.kappa = cfg.signal_chain.command_scale
        self.warnings: list[str] = []
        self.events: list[dict] = []
        self.recorder: Any = None
        self.skipped_samples = 0       # samples a late tick skipped to use the newest (_realign)
        self.arrival_lag_s = 0.0       # median time from a sample's instant to its arrival
        self.stop_request: str | None = None   # a StopRequest (labrig.loop.signals)
        self._sigints = 0
        # Per-tick series in preallocated columns (labrig.loop.series: no heap growth while armed);
        # work_cpu is the loop thread's own CPU per tick (labrig.loop.armed).
        # A tick's series are rows of two tables (one pack a row each: labrig.loop.series), read
        # as columns; the stop ramp's rows go to _rows only, so the timing has a row per tick.
        self._timing_table = Table(("period_error", "compute", "overrun"))
        self.timing: dict[str, Any] = {**self._timing_table.columns, "work_cpu": Column()}
        self.stream_drops = 0
        self._row_table = Table(("t_s", "angle_rad", "command_v", *self._strain_keys))
        self._rows: dict[str, Any] = dict(self._row_table.columns)
        self._column_names = tuple(self._columns())      # a row's values, in this order

    # ---- events -----------------------------------------------------------------------------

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

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        self.event("warning", 0.0, text=text)

    # ---- the lifecycle ------------------------------------------------------------------------

    def run(self) -> SlewResult:
        # The loop's signal handlers stay until the recording is closed: a SIGTERM during the
        # summary must not leave meta.json unfinished (it is noted; the run is already safe).
        self.lifecycle = Lifecycle()
        saved = self._install_signals(self.opts.install_signals)
        try:
            return self._run()
        finally:
            self._restore_signals(saved)
            self.lifecycle.to(LoopState.CLOSED)

    def _run(self) -> SlewResult:
        """checks → recording → connect → preflight → arm → ticks → safe → disconnect →
        summary; every exit after connect passes through safe."""
        opts = self.opts
        target = float(opts.target)
        self._target = target
        exit_status, code = "ok", ExitCode.OK
        run_dir = None
        gc_was_enabled = gc.isenabled()
        warm_on_open = getattr(self.rig.daq, "warm_on_open", None)   # put back at the end
        try:
            self.law = ControlLaw(self.design, self.dt, opts.law)
        except ValueError as exc:
            raise BadInput(f"labrig slew: {exc}") from None
        try:
            self._realtime_setup()
            self.check_request(target)
            # The slow steps come before the rig is opened: from the zeroing write of open on, a
            # device on its own clock trips its watchdog unless the host writes, through
            # preflight to the first tick.
            run_dir = self._open_recording(target, None)
            for col in (*self.timing.values(), *self._rows.values()):
                col.reserve(self.n_ticks + 2)
            if opts.realtime:
                # A full collection can take 100 ms: done now, not inside some armed tick. In
                # virtual time no tick has a deadline, and a sweep's worker would pay it every slew.
                gc.collect()
            gc.disable()              # then off while armed (re-enabled below)
            if warm_on_open is not None and not opts.realtime:
                # Virtual time has no deadline a matrix exponential could miss: the simulated
                # rig builds its transitions as the run first needs them (the same bits), not
                # all ~400 at open (labrig.sim.daq.RigSim.warm_on_open).
                self.rig.daq.warm_on_open = False
            with self.rig:
                self.lifecycle.to(LoopState.CONNECTED)
                start = self.preflight(target)
                if self.recorder is not None:
                    self.recorder.meta["slew"]["start_rad"] = start   # in the final meta.json
                self._run_armed(target, start)
        except BadInput:
            if self.recorder is not None:
                self.recorder.close(exit_status="refused", exit_code=ExitCode.BAD_INPUT,
                                    summary={})
            raise
        except DAQFault as exc:
            if self.safe_at is None:                  # a fault in preflight: never armed
                self._trip(interlock_for(exc), 0.0, str(exc), armed=False)
            else:                                     # at the close, after the armed stop
                self.event("close_failed", self.run_time_s, detail=str(exc))
                if self.supervisor.trip is None:
                    self._trip(interlock_for(exc), self.run_time_s, f"at the close: {exc}")
        except BaseException as exc:    # an internal error outside the tick: still safe (rig)
            exit_status = f"internal error: {exc.__class__.__name__}: {exc}"
            code = ExitCode.INTERNAL
            self.event("internal_error", 0.0, detail=str(exc))
            if not isinstance(exc, Exception):
                raise
        finally:
            if gc_was_enabled:
                gc.enable()
            if warm_on_open is not None:
                self.rig.daq.warm_on_open = warm_on_open
            self._realtime_restore()
        trip = self.supervisor.trip
        if trip is not None and code == ExitCode.OK:
            code = exit_code_for(trip.name)
            exit_status = trip.name
        summary = self.summary(target)
        summary["exit_status"] = exit_status
        if self.recorder is not None:
            try:
                self.recorder.close(exit_status=exit_status, exit_code=code, summary=summary)
            except RecordingError as exc:    # the run is over and safe: say so, keep the result
                self.warnings.append(f"the recording could not be finalised: {exc}")
                summary["warnings"] = list(self.warnings)
                if code == ExitCode.OK:
                    exit_status = Interlock.RECORDING_FAILED
                    code = exit_code_for(exit_status)
                    summary["exit_status"] = exit_status
        interlocks = [e for e in self.events if e["name"] == "interlock"]
        return SlewResult(exit_code=code, exit_status=exit_status, summary=summary,
                          record_dir=run_dir, interlocks=interlocks, warnings=self.warnings)

    def _open_recording(self, target: float, start: float | None) -> Path | None:
        opts = self.opts
        if opts.record_dir is None and opts.record_root is None:
            return None
        from labrig.record import Recorder, new_run_dir

        if opts.record_dir is not None:
            run_dir = Path(opts.record_dir)
        else:
            run_dir = new_run_dir(opts.record_root, self.cfg.name)
        # In virtual time the ticks may outrun the writer thread: at most 2 batches unwritten,
        # so that a failing disk stops the run within them (in real time never waiting on disk).
        self.recorder = Recorder(run_dir, self._columns(), self._meta(target, start),
                                 background=True, max_ahead=None if opts.realtime else 2)
        for w in self.warnings:
            self.recorder.event("warning", 0.0, text=w)
        return run_dir

    def _meta(self, target: float, start: float | None) -> dict:
        """The recording's meta.json at its opening (the recorder adds how the run ended)."""
        opts, cfg, d = self.opts, self.cfg, self.design
        chain = cfg.signal_chain
        nominal = {"source": "nominal (rig file)", "c_p": chain.c_p, "c_s": list(chain.c_s)}
        return {"rig": cfg.to_dict(), "rig_source": cfg.source,
                "calibration": opts.calibration or nominal,
                "gains": {"source": opts.law.gains, "g": self.law.g.tolist(),
                          "g_ss": d.g_ss.tolist(), "feedback": opts.law.feedback,
                          "time_varying": opts.law.time_varying,
                          "torque_shaping": opts.law.torque_shaping,
                          "command_scale_v_per_mu": self.kappa},
                "slew": {"target_rad": target, "start_rad": start, "slew_time_s": self.slew_time,
                         "duration_s": self.duration, "rate_hz": opts.rate_hz,
                         "realtime": opts.realtime,
                         "spin_s": self.spin_s if opts.realtime else None},
                "stability": {"predicted_unstable": self.unstable,
                              "allow_unstable": opts.allow_unstable},
                "bias_removal": self.bias_meta,
                "backend": self.rig.backend, "labrig_version": __version__}
