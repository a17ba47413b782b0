"""The checks before arming: those that need no sample (``check_request``, before the rig is
opened) and those on the rig's first samples (``preflight``, with 0 V written: the write is the
device watchdog's keep-alive). Any failure refuses to arm: BadInput, one line, exit 2.

* check_request: the target inside the soft limits, gains finite, a calibration (on a simulated
  rig the nominal constants, with a warning), the design model closed with the gains that will
  run stable (``--allow-unstable`` arms it anyway, with a warning).
* preflight: the device's sample rate is the loop's; ``preflight_samples`` samples, sensors alive
  and in range, the hub inside the soft limits; with bias removal (the default) the last
  ``bias_removal.samples`` of them give the gauges' zero offsets at rest, removed before arming
  (labrig.loop.bias; a moving beam refuses); the samples' arrival lag, for the device grid.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labrig.errors import BadInput
from labrig.loop.bias import BiasWindow, remove_bias
from labrig.safety import Interlock

__all__ = ["Preflight"]


class Preflight:
    """SlewLoop's checks before arming (a mixin). Set by SlewLoop: ``cfg``, ``rig``, ``opts``,
    ``design``, ``dt``, ``n_g``, ``supervisor``, ``recorder``, ``law`` (run); ``warn``; sets
    ``unstable``, ``bias_meta`` and ``arrival_lag_s``."""

    cfg: Any
    rig: Any
    opts: Any
    design: Any
    dt: float
    n_g: int
    supervisor: Any
    recorder: Any
    law: Any
    warn: Any
    unstable: list[dict]
    bias_meta: dict
    arrival_lag_s: float

    def check_request(self, target: float) -> None:
        """The checks before arming that need no sample (and no open rig): target, gains,
        calibration, the predicted closed loop's stability. Raises BadInput (refuse, exit 2)
        before anything is recorded."""
        lim = self.cfg.limits
        if not lim.soft_angle[0] <= target <= lim.soft_angle[1]:
            low, high = (math.degrees(a) for a in lim.soft_angle[:2])
            raise BadInput(f"target {math.degrees(target):.3f}° is outside the soft limits "
                           f"[{low:.3f}°, {high:.3f}°] of {self.cfg.source}; refusing to arm")
        law = self.law
        schedule = None if law.schedule is None else law.schedule.g
        for name, arr in (("g", law.g), ("schedule", schedule)):
            if arr is not None and not np.all(np.isfinite(arr)):
                raise BadInput(f"controller gains {name} are not finite; refusing to arm")
        self._check_calibration()
        self._check_stability()

    def _check_calibration(self) -> None:
        opts = self.opts
        if opts.calibration is None:
            if not self.rig.simulated:
                # The note says why (where it looked, what it skipped) and the command that
                # fixes it.
                note = opts.calibration_note or "no valid calibration for this rig"
                advice = ("" if "labrig calibrate" in note
                          else "; run `labrig calibrate` before arming hardware")
                raise BadInput(f"{note}{advice}; refusing to arm")
            self.warn(opts.calibration_note or "no calibration: using the rig file's nominal "
                      "c_p, c_s and zero offsets (simulated rig)")
        elif opts.calibration_note:
            self.warn(opts.calibration_note)    # e.g. newer calibration files skipped as invalid

    def _check_stability(self) -> None:
        """The design model closed with the gains that will run (for the time-varying law, the
        constant gains it ends on): an unstable loop is refused unless asked for."""
        from labrig.analysis.run_modes import describe_unstable, predicted_unstable

        law = self.law
        self.unstable = predicted_unstable(self.design, law.g, law.torque)
        if self.unstable:
            o = self.opts.law
            what = (f"the predicted closed loop (design model; feedback {o.feedback}, {o.gains} "
                    f"gains{', rate gains' if law.g[self.n_g + 1:].any() else ''}"
                    f"{', torque shaping' if law.torque is not None else ''}) is unstable: "
                    f"{describe_unstable(self.unstable)}")
            if not self.opts.allow_unstable:
                raise BadInput(f"labrig slew: {what}; refusing to arm (--allow-unstable runs it, "
                               "for experiments)")
            self.warn(f"{what}; armed anyway (--allow-unstable): the limit_cycle interlock is "
                      "the guard")

    def _note_bias(self, meta: dict) -> None:
        self.bias_meta = meta
        if self.recorder is not None:
            self.recorder.meta["bias_removal"] = meta    # in the final meta.json, a refused run's

    def preflight(self, target: float) -> float:
        """The device's sample rate and the sensor checks, the last thing before arming (from its
        last keep-alive write to the first tick the device watchdog must not expire); returns
        the start angle. Raises BadInput (refuse, exit 2) or a DAQFault."""
        lim = self.cfg.limits
        rig, opts = self.rig, self.opts
        rate = rig.daq.sample_clock_hz          # a serial device's is known once it answered
        if rate is not None and not math.isclose(rate, opts.rate_hz, rel_tol=1e-9):
            raise BadInput(f"the device samples at {rate:g} Hz, the loop would run at "
                           f"{opts.rate_hz:g} Hz (one sample per tick); refusing to arm")
        thetas, lags = [], []
        # Bias removal takes the preflight's last bias_removal.samples samples (labrig.loop.bias).
        b = self.cfg.bias_removal
        bias = BiasWindow(rig.gauges, b.samples, b.blocks) if opts.bias_removal else None
        n_pre = max(opts.preflight_samples, bias.n if bias is not None else 0)
        # The tick's own paths (Rig.command_volts, Rig.read_tick): command's and
        # read_engineering's clamp, gate, write, updates, checks and faults, without building
        # the AmpOutput and the Reading nothing here reads.
        for i in range(n_pre):
            rig.command_volts(0.0)  # keep-alive for the device watchdog; amplifier still disabled
            sample = rig.read(opts.read_timeout)
            if bias is not None and i >= n_pre - bias.n:
                bias.add(sample)
            lags.append(rig.daq.now() - sample.t)
            theta = rig.read_tick(sample)[0]
            bad = self.supervisor.check_angle(theta)
            if bad == Interlock.SENSOR_RANGE:
                raise BadInput(f"pot reads {math.degrees(theta):.3f}°, outside the "
                               "plausible range; refusing to arm")
            thetas.append(theta)
        start = float(np.mean(thetas))
        if not lim.soft_angle[0] <= start <= lim.soft_angle[1]:
            raise BadInput(f"hub at {math.degrees(start):.3f}°, outside the soft limits; "
                           "refusing to arm")
        if bias is not None:                   # the gauges' zeros at rest (refuses a moving beam)
            remove_bias(rig, bias, self.cfg.bias_removal, source=self.cfg.source,
                        period_s=self.dt, note=self._note_bias)
        # How late after its instant a sample is in hand (the later reads of preflight wait for
        # each frame, so their lag is its arrival): the deadlines go that far after the
        # instants, so a read finds its own sample, neither waiting long nor leaving it for the
        # next tick.
        tail = sorted(lags[len(lags) // 2:])
        self.arrival_lag_s = tail[len(tail) // 2] if tail else 0.0
        return start
