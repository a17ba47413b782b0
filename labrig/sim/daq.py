"""``RigSim``: the simulated rig behind the DAQ contract, at the electrical level.

Volts in through ``write()`` (the motor-command DAC and the digital outputs: amplifier enable,
brake release), volts out through ``read()`` (pot and strain-gauge converter volts, the limit
switches' digital inputs, device status) — exactly what a hardware backend exchanges, so the loop,
calibration and the CLI cannot tell the difference except through the fixtures.

Device behaviour (the drivers' contract, emulated on the device side):

* power-up / open: outputs 0 V, every digital output low (amplifier disabled, brake engaged); the
  zeroing write of ``DAQ.open`` arms the device watchdog;
* watchdog: no write for ``wiring.watchdog`` s → outputs to 0 V, digital outputs low (so the brake
  engages), status ``WATCHDOG_TRIPPED`` until re-opened; writes meanwhile are ignored;
* sample clock: one sample per ``1/sim.sample_rate`` s, ``seq`` +1 each (a gap means samples were
  lost), ``t`` strictly increasing on the DAQ timebase :meth:`now`;
* amplifier: live only when enabled, not faulted and not tripped; armature volts = DAC volts ×
  ``motor_gain`` clamped to ±``limits.motor_voltage``; a disabled amplifier leaves the armature
  open.

Two time modes. **Virtual** (default): ``now()`` is the sim clock and each ``read()`` advances the
mechanics by one sample period, as fast as the host can go; a write acts from the current sample
instant. **Real time**: ``now()`` is ``time.monotonic()``; ``read()`` waits for the next sample
instant (samples the host is late for are buffered, as in a hardware FIFO; more than
``FIFO_DEPTH`` behind and the device drops to the newest one with ``BUFFER_OVERRUN``); a write
acts from its own instant, on the T/2^k grid. The mechanics pause while the DAQ is closed.

Not part of the contract, for tests and calibration: :meth:`RigSim.truth` (what the rig really
does), :attr:`RigSim.fixture` (clamp the hub, load the tip, set a state), :meth:`RigSim.inject`
(faults at given sim times).
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from drivers.daq import DAQ, DeviceStatus, Sample, SampleCheck
from drivers.faults import ReadTimeout
from labrig.config.sim import SimConfig, check_fault, resolve, sim_config
from labrig.errors import ConfigError
from labrig.sim import kernels
from labrig.sim.faults import Fault, FaultSchedule
from labrig.sim.fixture import Fixture
from labrig.sim.physics import Truth, TruthModel
from labrig.sim.signals import Instruments
from labrig.sim.stepper import Stepper

if TYPE_CHECKING:  # annotations only: labrig.config may import labrig.config.sim
    from labrig.config import RigConfig

FIFO_DEPTH = 1000   # samples a real-time sim buffers for a late host before it overruns
_TRIPPED = int(DeviceStatus.WATCHDOG_TRIPPED)
_from_floats = Sample.from_floats   # the compiled sample's volts when one is not finite
_from_packed = Sample.from_packed   # ... and as the packed doubles it checked finite (the usual)
_unpack_d = struct.Struct("=d").unpack_from


@dataclass(frozen=True)
class DeviceOutputs:
    """What the device is putting out right now (after its watchdog and amplifier logic)."""

    ao: tuple[float, ...]   # DAC volts as last accepted (zeros after a trip)
    do: int                 # digital-output word as last accepted
    armature_v: float       # e_a reaching the motor, V
    amplifier_live: bool    # enabled, not faulted, not tripped, motor connected
    brake_engaged: bool


class RigSim(DAQ):
    """The simulated rig of one rig file (see the module docstring).

    cfg:          the rig (its ``sim:`` section is validated here unless ``options`` is given)
    seed:         overrides ``sim.seed``
    realtime:     pace ``read()`` by the monotonic clock instead of virtual time
    options:      a ``sim:`` mapping or SimConfig to use instead of ``cfg.sim``
    """

    def __init__(self, cfg: RigConfig, *, seed: int | None = None, realtime: bool = False,
                 options: SimConfig | Mapping | None = None, name: str = "sim rig",
                 sample_check: SampleCheck | None = None) -> None:
        sim = sim_config(cfg, options)
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ConfigError("RigSim", "seed", "must be an integer >= 0", seed)
            sim = dataclasses.replace(sim, seed=int(seed))
        res = resolve(cfg, sim)
        model = TruthModel(cfg, res)
        instruments = Instruments(cfg, res, model)
        w = cfg.wiring
        super().__init__(name=name, sample_check=sample_check, n_ai=instruments.n_ai,
                         n_ao=instruments.n_ao, n_do=max(8, w.enable_bit + 1, w.brake_bit + 1),
                         watchdog_s=w.watchdog)
        self.cfg = cfg
        self.config = sim
        self.model = model
        self.stepper = Stepper(self.model, sim.initial_angle)
        self.instruments = instruments
        self.fixture = Fixture(self)
        self.faults = FaultSchedule()
        for f in sim.faults:
            self.faults.add(f)
        self._realtime = bool(realtime)
        self._enable_bit, self._brake_bit = w.enable_bit, w.brake_bit
        self._motor_gain = cfg.signal_chain.motor_gain
        self._v_max = cfg.limits.motor_voltage
        # Device watchdog in integer ticks of the sim clock (exact; the drivers' Watchdog semantics:
        # armed by the first write, latched once expired, reset by open).
        self._wd_ticks = int(math.floor(w.watchdog / self.stepper.dt_tick))
        self._feed_tick: int | None = None
        self._tripped = False
        self._ready: tuple[int, Sample] | None = None   # the next sample, computed in idle()
        dac = self.instruments.dac
        self._dac_q = (dac.lsb_v, dac.min_count, dac.max_count) if dac.bits is not None else None
        self._dac_range = dac.range_v
        self._accepted: tuple[bytes, int] | None = None
        # The accepted DAC volts as their packed doubles (the key a write is compared by) and the
        # motor channel's volts as a float (what _apply reads); a trip or an open puts zeros.
        self._ao_pack = struct.Struct(f"={self.instruments.n_ao}d")
        self._zero_raw = bytes(8 * self.instruments.n_ao)
        self._ao_raw, self._motor_v = self._zero_raw, 0.0
        self._motor_ch = self.instruments.motor_channel
        self._connected = bool(sim.motor.connected)
        self._do = 0
        self._amp_fault = False
        self._k = 0                       # sample periods since open
        self._tick_open = 0
        self._mono_open = 0.0
        self._last: Sample | None = None
        self._stuck: dict[int, float] = {}
        # open() builds every transition the mechanics can need (Stepper.warm), so that a sample
        # never computes a matrix exponential inside a real-time period. A caller that runs in
        # virtual time, where a sample's wall time is no deadline (SlewLoop with realtime=False),
        # may switch it off: each transition is then built when first used — the same matrix
        # exponential of the same matrix, the same bits — and only the few a run meets (about 100
        # of the ~400 pieces × step sizes on a shipped rig's slew) are built at all.
        self.warm_on_open = True
        # The usual virtual-time sample compiled (labrig.sim.kernels): _acquire_compiled, the same
        # values as _acquire(True, False) in fewer Python steps. None: the numpy reference path.
        self._track = model._track if model.drag else None
        self._compiled_acquire = instruments.compiled and not self._realtime
        self._volts_sample = instruments._volts.packed if instruments.compiled else None
        # _apply's live command compiled (the DAC count, clip, gain and clamp, and z's held volts
        # stored): with the compiled step, for a DAC with bits; else the Python below.
        step = kernels.step_module()
        self._drive = None
        if step is not None and self.stepper.compiled and self._dac_q is not None:
            self._drive = step.drive
            lsb, lo, hi = self._dac_q
            self._drive_consts = (float(lsb), float(lo), float(hi), float(self._motor_gain),
                                  float(self._v_max))
        self._n_ao, self._nz, self._iu = self.instruments.n_ao, model.nz, model.iu

    @property
    def compiled(self) -> bool:
        """Whether the compiled step computes this sim's plain samples (labrig.sim.kernels says
        why, or why not: ``kernels.status()``)."""
        return self.stepper.compiled and self.instruments.compiled

    # ---- the contract's properties --------------------------------------------------------

    @property
    def sample_clock_hz(self) -> float:
        return self.config.sample_rate

    def now(self) -> float:
        """The DAQ timebase: the sim clock (virtual time) or ``time.monotonic()`` (real time)."""
        return time.monotonic() if self._realtime else self.stepper.time

    def next_sample_time(self) -> float | None:
        """Real time: the next sample instant (monotonic s). None in virtual time, where each read
        takes the next sample whenever it comes (the sim runs in lock step with its host)."""
        if not (self.is_open and self._realtime):
            return None
        return self._mono_open + (self._k + 1) * self.model.period

    # ---- not part of the contract ------------------------------------------------------------

    @property
    def realtime(self) -> bool:
        return self._realtime

    @property
    def time(self) -> float:
        """Sim time, s: the clock of fault times and of ``truth().t`` (0 when built)."""
        return self.stepper.time

    @property
    def period(self) -> float:
        return self.model.period

    def inject(self, fault: Fault) -> Fault:
        """Schedule a fault (validated like a rig-file entry; ConfigError if wrong). Returns it."""
        self.faults.add(check_fault(self.cfg, fault, f"{self.name}.inject"))
        self._ready = None                  # a sample computed in idle() may now be due a fault
        return fault

    def clear_faults(self) -> None:
        """Remove every fault, including those from the rig file (a repaired rig)."""
        self.faults.clear()
        self._stuck.clear()
        self._ready = None
        if self._amp_fault:
            self._amp_fault = False
            self._accepted = None
            self._apply()

    @property
    def outputs(self) -> DeviceOutputs:
        r = self.stepper.region
        return DeviceOutputs(ao=self._ao_pack.unpack(self._ao_raw), do=self._do,
                             armature_v=self.stepper.u if r.driven else 0.0,
                             amplifier_live=r.driven, brake_engaged=r.brake)

    def truth(self) -> Truth:
        """The true mechanical state now (test/calibration fixture, not part of the DAQ
        contract)."""
        m, st = self.model, self.stepper
        z = st.z
        q = z[m.iq].copy()
        dq = z[m.nq + m.iq.start:m.nq + m.iq.stop].copy()
        r = st.region
        return Truth(
            t=st.time, theta=float(z[m.ih]), theta_motor=float(z[m.im]),
            dtheta=float(z[m.nq + m.ih]),
            dtheta_motor=float(z[m.nq + m.im]), q=q, dq=dq, tip_deflection=float(m.tip_phi @ q),
            strain=m.strain_rows @ q, armature_v=st.u if r.driven else 0.0,
            armature_current=None if m.icur is None else float(z[m.icur]),
            energy=m.energy(z), contact=r.contact, clamped=r.clamp)

    # ---- device internals ----------------------------------------------------------------------

    def _link_down(self, t: float) -> bool:
        return not self.faults.quiet(t) and bool(self.faults.active("disconnect", t))

    def _apply(self) -> None:
        """Drive the mechanics from the accepted outputs (amplifier and brake logic)."""
        do = self._do
        live = ((do >> self._enable_bit) & 1 == 1 and self._connected and not self._amp_fault
                and not self._tripped)
        e_a = 0.0
        drive = self._drive
        if live and drive is not None:
            # The compiled drive (labrig/sim/_step.c): the count, clip, gain and clamp below, and
            # z's held volts stored (Stepper.set_drive's); None off its plain case.
            st = self.stepper
            lsb, lo, hi, gain, v_max = self._drive_consts
            if drive(self._motor_v, lsb, lo, hi, gain, v_max, st.z, self._nz,
                     self._iu) is not None:
                st.set_pieces(True, (do >> self._brake_bit) & 1 == 0)
                return
        if live:
            v = self._motor_v
            q = self._dac_q
            if q is None:        # AnalogChannel.quantize without bits: clip to the range
                r = self._dac_range
                dac = r if v > r else (-r if v < -r else v)
            else:                # AnalogChannel.volts_to_counts → counts_to_volts, inlined
                # (conditionals for min/max: the same count; an int count times lsb is
                # float(count) * lsb)
                lsb, lo, hi = q
                c = round(v / lsb)
                dac = (lo if c < lo else (hi if c > hi else c)) * lsb
            v_max = self._v_max
            e_a = self._motor_gain * dac
            # max(-v_max, min(v_max, e_a)) in conditionals (the builtins' result, NaN included:
            # min keeps v_max unless e_a < v_max, max keeps -v_max unless the value is above it)
            e_a = e_a if e_a < v_max else v_max
            e_a = e_a if e_a > -v_max else -v_max
        self.stepper.set_drive(e_a, live, (do >> self._brake_bit) & 1 == 0)

    def _trip(self) -> None:
        self._tripped = True
        self._ready = None
        self._ao_raw, self._motor_v = self._zero_raw, 0.0
        self._do = 0
        self._accepted = None
        self._apply()

    def _advance_to(self, target: int) -> None:
        """Advance the mechanics to tick ``target``, tripping the watchdog on the way if it
        expires."""
        st = self.stepper
        while st.tick < target:
            dl = None
            if self._feed_tick is not None and not self._tripped:
                dl = self._feed_tick + self._wd_ticks + 1     # first tick strictly past the timeout
            stop = target if dl is None or dl > target else max(dl, st.tick)
            if stop > st.tick:
                st.advance(stop - st.tick)
            if dl is not None and st.tick >= dl:
                self._trip()

    def _sample_tick(self, k: int) -> int:
        return self._tick_open + k * self.stepper.ticks_per_sample

    # ---- backend hooks ----------------------------------------------------------------------

    def _open(self) -> None:
        if self._link_down(self.stepper.time):
            raise ConnectionRefusedError(
                f"no device (injected disconnect at t={self.stepper.time:.6g} s)")
        # Every transition the mechanics can need, built first (before the real-time clock starts):
        # a regime switch or an event bisection inside a sample is then a few cached matrix
        # products, never a matrix exponential.
        if self.warm_on_open:
            self.stepper.warm()
        self._feed_tick = None
        self._tripped = False
        self._accepted = None
        self._k = 0
        P = self.stepper.ticks_per_sample
        self._tick_open = -(-self.stepper.tick // P) * P   # sample instants stay on the period grid
        self._mono_open = time.monotonic()
        self._last = None
        self._ready = None
        self._stuck.clear()
        self._ao_raw, self._motor_v = self._zero_raw, 0.0
        self._do = 0
        self._apply()

    def _close(self) -> None:
        # Nothing to release: the mechanics stay where they are (and pause) until re-opened.
        pass

    def _write(self, ao_volts: np.ndarray, do: int) -> None:
        self._accept(ao_volts.tobytes(), int(do), None)

    def _write_floats(self, ao: list[float], do: int) -> None:
        """DAQ.write's clean case (``DAQ._write_floats``: n_ao finite floats, a valid word): the
        same as ``_write`` of their float64 vector, from the floats themselves (no array)."""
        self._accept(self._ao_pack.pack(*ao), do, ao[self._motor_ch])

    def _accept(self, raw: bytes, do: int, motor_v: float | None) -> None:
        """A write of the DAC volts ``raw`` (packed doubles; the motor channel's as a float, or
        None: read from raw) and the digital-output word ``do``."""
        st = self.stepper
        if self._realtime:
            elapsed = time.monotonic() - self._mono_open
            tick = self._tick_open + int(math.ceil(elapsed / st.dt_tick))
            tick = min(tick, self._sample_tick(self._k + 1))
            if tick > st.tick:
                self._advance_to(tick)
        if self._link_down(st.time):
            raise ConnectionResetError(
                f"link down (injected disconnect), write at t={st.time:.6g} s lost")
        if self._tripped:
            return                      # tripped: outputs stay at 0 V until re-opened
        self._feed_tick = st.tick
        key = (raw, do)
        if key == self._accepted:
            return                      # same outputs again: only the keep-alive
        self._accepted = key
        self._ao_raw = raw
        self._motor_v = (motor_v if motor_v is not None
                         else _unpack_d(raw, 8 * self._motor_ch)[0])
        self._do = do
        self._apply()

    def _idle(self) -> None:
        """Advance the mechanics to the next sample instant now, under the command just written, so
        the read at that instant only converts (see ``DAQ.idle``). The physics is the same as the
        read's: the command of this period held from its write to the next instant. Only on the
        plain path — a fault due, the watchdog expiring within the period, or (real time) a sample
        already late are left to ``_read``, which handles them at their instants. A second write
        within the same period then acts from the next sample instant (one period of latency)."""
        if self._tripped:
            return
        st = self.stepper
        k_next = self._k + 1
        tick = self._sample_tick(k_next)
        if st.tick >= tick:
            return
        if not self._plain_until(tick):
            return
        if self._realtime and time.monotonic() - self._mono_open > k_next * self.model.period:
            return                          # already past the instant: _read's catch-up path
        self._advance_to(tick)
        # The converters too: the sample is what the device will hold at that instant.
        self._k = k_next
        try:
            self._ready = (k_next, self._acquire_compiled() if self._compiled_acquire
                           else self._acquire(True, False))
        finally:
            self._k = k_next - 1

    def _plain_until(self, tick: int) -> bool:
        """No fault due at ``tick`` and the watchdog not expiring before it: one plain period."""
        return (self.faults.quiet(tick * self.stepper.dt_tick)
                and (self._feed_tick is None or self._tripped
                     or self._feed_tick + self._wd_ticks + 1 > tick))

    def _wait_for(self, k: int, timeout: float) -> float:
        """Real time: sleep until sample k's instant (ReadTimeout if that is beyond ``timeout``).
        Returns how long before the instant this was called (negative: the host is late)."""
        wait = self._mono_open + k * self.model.period - time.monotonic()
        if wait > timeout:
            time.sleep(timeout)
            raise ReadTimeout(f"{self.name}: no sample within {timeout:g} s", timeout_s=timeout)
        if wait > 0:
            time.sleep(wait)
        return wait

    def _read(self, timeout: float) -> Sample:
        st = self.stepper
        k_next = self._k + 1
        ready, self._ready = self._ready, None
        if ready is not None and ready[0] == k_next:      # computed ahead in idle()
            if self._realtime:
                self._ready = ready                        # kept if the wait times out
                self._wait_for(k_next, timeout)
                self._ready = None
            self._k = k_next
            return ready[1]
        if not self._realtime:
            # Fast path: virtual time, no fault due, the watchdog not expiring within the period.
            P = st.ticks_per_sample
            tick = self._tick_open + k_next * P
            if st.tick == tick - P and self._plain_until(tick):
                st.advance(P)
                self._k = k_next
                if self._compiled_acquire:
                    return self._acquire_compiled()
                return self._acquire(True, False)
        T = self.model.period
        overrun = False
        if self._realtime:
            wait = self._wait_for(k_next, timeout)
            if -wait > FIFO_DEPTH * T:
                newest = int((time.monotonic() - self._mono_open) / T)
                k_next = max(k_next, newest)
                overrun = True
        t_next = (self._tick_open + k_next * st.ticks_per_sample) * st.dt_tick
        quiet = self.faults.quiet(t_next)
        if not quiet:
            if self._link_down(t_next):
                self._run_to(k_next)
                self.instruments.additive()     # the device sampled; the host never got it
                raise ConnectionResetError(
                    f"link down (injected disconnect), sample at t={t_next:.6g} s lost")
            drop = self.faults.pending("drop", t_next)
            if drop is not None:
                self.faults.consume_all(drop)
                k_next += drop.count
        self._run_to(k_next)
        return self._acquire(quiet, overrun)

    def _run_to(self, k: int) -> None:
        """Advance to sample k, one period at a time (the device consumes one noise row per
        period)."""
        inst = self.instruments
        while self._k < k - 1:
            self._k += 1
            self._advance_to(self._sample_tick(self._k))
            inst.additive()
        self._k = k
        self._advance_to(self._sample_tick(k))

    def _acquire(self, quiet: bool, overrun: bool) -> Sample:
        st, m, inst = self.stepper, self.model, self.instruments
        t = st.time
        z = st.z
        if m.drag and not self._k & 3:
            # The oscillatory-flow drag coefficient, every 4th sample (250 Hz: ≥ 37 points per
            # period of the highest design mode; the strokes it measures change over periods).
            m.drag_track(z)
        status = 0
        force_lo = force_hi = False
        got = inst.sample_volts(z) if quiet else None
        if got is not None:                 # the usual sample: noise, rail and ADC in one pass
            ai, over = got
        elif quiet:
            ai, over = inst.volts(z, inst.additive())
        else:
            add = inst.additive()
            ai, over, force_lo, force_hi = self._acquire_faulted(z, add, t)
            if self._amp_fault:
                status |= DeviceStatus.AMP_FAULT
        if over:
            status |= DeviceStatus.OVERRANGE
        if self._tripped:
            status |= DeviceStatus.WATCHDOG_TRIPPED
        if overrun:
            status |= DeviceStatus.BUFFER_OVERRUN
        di = inst.limit_di(z.item(m.ih), force_lo, force_hi)
        stamp = t if not self._realtime else self._mono_open + self._k * m.period
        if not quiet:
            late = self.faults.take("late", t)
            if late is not None:
                stamp -= late.delay
            if self.faults.take("stale", t) is not None and self._last is not None:
                return self._last           # the host gets the previous sample again
        sample = Sample(stamp, self._k - 1, ai, di, status)
        self._last = sample
        return sample

    def _acquire_compiled(self) -> Sample:
        """``_acquire(True, False)`` in virtual time on the compiled path: the drag coefficient's
        tracking every 4th sample, the volts and the limit switches in one call, the same
        Sample."""
        st = self.stepper
        z = st.z
        k = self._k
        if not k & 3:
            track = self._track
            if track is not None and track.track(z):
                m = self.model
                m._update_cd(m._track_amp)
        got = self._volts_sample(z)
        if got is None:                     # the noise block is used up: the next one
            self.instruments._refill()
            got = self._volts_sample(z)
        ai, di = got
        # The compiled volts come packed when all are finite (Volts.packed); a list otherwise,
        # which Sample's own checks refuse as they always did.
        if type(ai) is bytes:
            sample = _from_packed(st.tick * st.dt_tick, k - 1, ai, di,
                                  _TRIPPED if self._tripped else 0)
        else:
            sample = _from_floats(st.tick * st.dt_tick, k - 1, ai, di,
                                  _TRIPPED if self._tripped else 0)
        self._last = sample
        return sample

    def _acquire_faulted(self, z: np.ndarray, add: list[float], t: float):
        inst, fs = self.instruments, self.faults
        amp = bool(fs.active("amp_fault", t))
        if amp != self._amp_fault:
            self._amp_fault = amp
            self._accepted = None
            self._apply()
        raw = [v + a for v, a in zip((inst.C @ z).tolist(), add)]
        for f in fs.active("noise_burst", t):
            chans = range(inst.n_ai) if f.channel is None else (f.channel,)
            for ch in chans:
                raw[ch] += f.sigma * float(inst.rng_burst.standard_normal())
        for f in fs.active("open_bridge", t):
            raw[f.channel] = inst.rail if f.volts is None else f.volts
        ai, over = inst.convert(raw)
        active_stuck = set()
        for f in fs.active("stuck", t):
            ch = f.channel
            active_stuck.add(ch)
            if ch not in self._stuck:
                if f.volts is not None:
                    self._stuck[ch] = inst.convert([f.volts])[0][0]
                elif self._last is not None:
                    self._stuck[ch] = float(self._last.ai[ch])
                else:
                    self._stuck[ch] = ai[ch]
            ai[ch] = self._stuck[ch]
        for ch in list(self._stuck):
            if ch not in active_stuck:
                del self._stuck[ch]
        lo = hi = False
        for f in fs.active("limit_trip", t):
            lo = lo or f.switch == "low"
            hi = hi or f.switch == "high"
        return ai, over, lo, hi
