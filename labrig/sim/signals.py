"""The simulated rig's electrical side: sensor volts at the ADC, noise and drift, converters,
switches.

Readings follow the signal chain of the rig files (and of :mod:`drivers.sensors`):

* pot (Eq. 21 with the reference pot's null): e_p = true_c_p · machine_unit · (θ − pot_null) V at
  the ADC — c_p = 0.17 MU/rad is 1.7 V/rad after the ×20 amplifier;
* strain gauge k (Eqs. 22–24): e_k = strain_gain · true_c_s,k · ε_k V at the ADC,
  ε_k = h Σ φ_i''(x_k) q_i on the *truth* modes;
* each channel adds its amplifier offset, a slow Gauss–Markov drift and white noise (σ, V), then
  saturates at the conditioning amplifier's rail (±amp_rail, a little inside the ADC range, as a
  real railed amplifier does — so an open bridge reads 9.9 V, not an overrange code), and is
  quantized by the ADC (range and bits of :class:`drivers.AnalogChannel`).

Why the converter arithmetic is inlined: ``AnalogChannel.quantize`` validates its input on every
call, which costs more than the whole physics step; the sim uses the same channel's ``lsb_v``,
``min_count`` and ``max_count`` with the identical formula (round half to even, clip, scale), and
a test pins the two together.

Noise and drift are drawn in blocks from generators seeded by ``sim.seed`` — one row per sample
period that elapses on the device, whatever the host does — so a run is reproducible sample for
sample. Only the draws are made in blocks; the drift recursion and the sums are done per sample
(a few float operations), so no sample pays for a whole block's filtering.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from drivers.chain import AnalogChannel
from labrig.config.sim import Resolved
from labrig.sim import kernels
from labrig.sim.physics import TruthModel

if TYPE_CHECKING:  # annotations only: labrig.config may import labrig.config.sim
    from labrig.config import RigConfig

# The converters' product uses the ndarray.dot method: the very routine np.dot calls (the same
# bits), without np.dot's __array_function__ dispatch (~0.5 µs a call).

# Samples of noise/drift drawn at a time (small: a refill must fit in a sample period; the streams
# are the same whatever the block size).
BLOCK = 64


class Instruments:
    """Sensor volts, converters and limit switches of one simulated rig."""

    def __init__(self, cfg: RigConfig, res: Resolved, model: TruthModel) -> None:
        sim = res.sim
        chain, w = cfg.signal_chain, cfg.wiring
        self.cfg, self.res, self.model = cfg, res, model
        self.sensor_channels = [w.pot_channel, *w.strain_channels]     # sensor s → AI index
        self.n_ai = 1 + max(self.sensor_channels)
        self.n_ao = 1 + w.motor_channel
        self.motor_channel = w.motor_channel
        self.rail = float(sim.amp_rail)
        bits = chain.adc_bits if sim.quantization else None
        self.adc = AnalogChannel(name="sim ADC", range_v=chain.adc_range, bits=bits)
        self.dac = AnalogChannel(name="sim motor DAC", range_v=chain.dac_range,
                                 bits=sim.dac_bits if sim.quantization else None)
        self._adc_q = (self.adc.lsb_v, self.adc.min_count, self.adc.max_count) if bits else None
        self.can_overrange = self.rail >= chain.adc_range
        # State → ideal volts (no offset/noise), rows in AI order.
        C = np.zeros((self.n_ai, model.nz))
        cp = res.true_c_p * chain.machine_unit                         # V/rad at the ADC
        C[w.pot_channel, model.ih] = cp
        C[w.pot_channel, model.ic] = -cp * sim.pot_null
        for k, ch in enumerate(w.strain_channels):
            C[ch, model.iq] = chain.strain_gain * res.true_c_s[k] * model.strain_rows[k]
        self.C = C
        # Offsets, drift and noise, per AI channel (zero on unused inputs).
        self.offsets = np.zeros(self.n_ai)
        self.sigma = np.zeros(self.n_ai)
        self.drift_sigma = np.zeros(self.n_ai)
        for s, ch in enumerate(self.sensor_channels):
            self.offsets[ch] = res.offsets[s]
            self.sigma[ch] = res.noise[s]
            self.drift_sigma[ch] = res.drift[s]
        T = model.period
        self._a = math.exp(-T / sim.drift_time)
        self._b = math.sqrt(1.0 - self._a**2)
        seqs = np.random.SeedSequence(sim.seed).spawn(3)
        self._rng_noise = np.random.default_rng(seqs[0])
        self._rng_drift = np.random.default_rng(seqs[1])
        self.rng_burst = np.random.default_rng(seqs[2])
        drift0 = self.drift_sigma * self._rng_drift.standard_normal(self.n_ai)   # stationary start
        # The drift of the last sample, per channel: one buffer, which the compiled sample_volts
        # updates in place too.
        self._drift = np.ascontiguousarray(drift0, dtype=np.float64)
        self._any_noise = bool(np.any(self.sigma) or np.any(self.drift_sigma))
        # Rows of white noise and of drift innovations (V), one per sample, drawn BLOCK at a time
        # into these same buffers (a refill allocates nothing: the loop's heap keeps growing while
        # it runs, and fresh pages cost a page fault each).
        self._white = np.empty((BLOCK, self.n_ai))
        self._xi = np.empty((BLOCK, self.n_ai))
        self._xi_scale = self._b * self.drift_sigma
        self._block = BLOCK
        self._volts = None                              # the compiled step (set below)
        self._i = BLOCK                                 # empty: the first sample draws
        self._const = self.offsets.tolist()
        # Limit switches (wired per cfg.wiring).
        lo, hi = cfg.limits.limit_switch_angle
        self.limit_lo, self.limit_hi = float(lo), float(hi)
        self.bit_lo, self.bit_hi = w.limit_low_bit, w.limit_high_bit
        self.active_high = w.limit_active_high
        # The compiled sample_volts and limit_di (labrig.sim.kernels; None: the numpy reference
        # path), over the same buffers: the state → volts rows, the offsets, the drift, the noise
        # blocks. It serves the usual sample only (sample_volts' case).
        step = kernels.step_module()
        if (step is not None and self._adc_q is not None and not self.can_overrange
                and self._any_noise):
            lsb, lo_count, hi_count = self._adc_q
            self._volts = step.Volts(
                self.n_ai, model.nz, BLOCK, self.C, self.offsets, self._drift, self._xi,
                self._white, self._a, self.rail, float(lsb), float(lo_count), float(hi_count),
                (model.ih, self.limit_lo, self.limit_hi, int(bool(self.active_high)),
                 int(self.bit_lo), int(self.bit_hi)))
            self._volts.i = self._i_py               # the noise block's next row: C's from now

    # ---- per-sample additive terms -------------------------------------------------------------

    def _refill(self) -> None:
        """Draw the next rows of white noise and drift innovations into their buffers (two generator
        calls; the streams are the same whatever the block size, as each generator's draws are
        sequential)."""
        white, xi = self._white, self._xi
        self._rng_noise.standard_normal(out=white)
        np.multiply(white, self.sigma, out=white)
        self._rng_drift.standard_normal(out=xi)
        np.multiply(xi, self._xi_scale, out=xi)
        # The rows as Python floats, once a block: a sample then reads its row without making a
        # row view and its tolist (the same floats). The previous block's lists are freed here,
        # so the heap they take does not grow over a run. The compiled path reads the buffers.
        if self._volts is None:
            self._white_rows = white.tolist()
            self._xi_rows = xi.tolist()
        self._i = 0

    def _noise_rows(self, i: int) -> tuple[list[float], list[float]]:
        """Row i of the drift innovations and of the white noise, as Python floats."""
        if self._volts is None:
            return self._xi_rows[i], self._white_rows[i]
        return self._xi[i].tolist(), self._white[i].tolist()

    def additive(self) -> list[float]:
        """Offset + drift + noise of the next sample period, per AI channel (consumes one row).

        The drift is the Gauss–Markov recursion d ← a·d + ξ, one step per sample: the same
        operations, in the same order, as the first-order filter lfilter([1], [1, −a]) that once
        filtered a whole block at a refill (its cold-cache cost, ~0.3 ms, was a sample's budget)."""
        if not self._any_noise:
            return self._const
        i = self._i
        if i >= self._block:
            self._refill()
            i = 0
        self._i = i + 1
        a = self._a
        xi, white = self._noise_rows(i)
        d = [a * p + x for p, x in zip(self._drift.tolist(), xi)]
        self._drift[:] = d
        return [o + dk + w for o, dk, w in zip(self._const, d, white)]

    def sample_volts(self, z: np.ndarray) -> tuple[list[float], bool] | None:
        """``volts(z, additive())`` of the usual sample in one pass (noise on, the ADC quantizing,
        the rail inside its range): the same operations in the same order — the drift step, the
        sum offset + drift + noise, added to the ideal volts, the rail, the ADC — without the two
        intermediate lists. None (nothing consumed) where that case does not hold: the caller
        then takes ``additive`` and ``volts``."""
        q = self._adc_q
        if q is None or self.can_overrange or not self._any_noise:
            return None
        if self._volts is not None:         # compiled: the same operations, in C
            return self.sample_compiled(z)[0], False
        i = self._i
        if i >= self._block:
            self._refill()
            i = 0
        self._i = i + 1
        a, rail = self._a, self.rail
        lsb, lo, hi = q
        drift = []
        out = []
        for v, o, p, x, w in zip(self.C.dot(z).tolist(), self._const, self._drift.tolist(),
                                 self._xi_rows[i], self._white_rows[i]):
            d = a * p + x
            drift.append(d)
            v += o + d + w
            v = rail if v > rail else (-rail if v < -rail else v)
            c = round(v / lsb)
            out.append((lo if c < lo else (hi if c > hi else c)) * lsb)
        self._drift[:] = drift
        return out, False

    def sample_compiled(self, z: np.ndarray) -> tuple[list[float], int]:
        """The usual sample's volts and the limit switches' inputs at z's hub angle, compiled:
        ``sample_volts(z)[0]`` and ``limit_di(θ)`` in one call. Only when ``compiled``."""
        got = self._volts.sample(z)
        if got is None:
            self._refill()
            got = self._volts.sample(z)
        return got

    @property
    def _i(self) -> int:
        """The next row of the noise block (the compiled step's count when it is used)."""
        v = self._volts
        return self._i_py if v is None else v.i

    @_i.setter
    def _i(self, value: int) -> None:
        v = self._volts
        if v is None:
            self._i_py = value
        else:
            v.i = value

    @property
    def compiled(self) -> bool:
        """Whether the usual sample is converted by the compiled step (else the numpy path)."""
        return self._volts is not None

    # ---- converters ------------------------------------------------------------------------------

    def volts(self, z: np.ndarray, add: list[float]) -> tuple[list[float], bool]:
        """Converter volts of the sensors for state z: ideal + add, amplifier rail, ADC. Also
        returns whether any input was beyond the ADC's range (the OVERRANGE status bit)."""
        q = self._adc_q
        if q is None or self.can_overrange:
            return self.convert([v + a for v, a in zip((self.C @ z).tolist(), add)])
        # The usual case in one pass: amplifier rail, then the ADC (as convert()).
        # Conditional expressions instead of min/max calls (the same values: clip to the counts;
        # an int count times lsb is float(count) * lsb), for a few µs less per sample.
        rail = self.rail
        lsb, lo, hi = q
        out = []
        for v, a in zip(self.C.dot(z).tolist(), add):
            v += a
            v = rail if v > rail else (-rail if v < -rail else v)
            c = round(v / lsb)
            out.append((lo if c < lo else (hi if c > hi else c)) * lsb)
        return out, False

    def convert(self, raw: list[float]) -> tuple[list[float], bool]:
        rail = self.rail
        vals = [rail if v > rail else (-rail if v < -rail else v) for v in raw]
        over = False
        if self.can_overrange:
            r = self.adc.range_v
            over = any(v >= r or v <= -r for v in vals)
        q = self._adc_q
        if q is None:
            r = self.adc.range_v
            return [r if v > r else (-r if v < -r else v) for v in vals], over
        lsb, lo, hi = q
        # AnalogChannel.volts_to_counts/counts_to_volts: clip(rint(v / lsb)) · lsb.
        return [float(min(max(round(v / lsb), lo), hi)) * lsb for v in vals], over

    def dac_volts(self, v: float) -> float:
        """What the motor-command DAC puts out for ``v`` volts (clipped to its range, quantized)."""
        d = self.dac
        if d.bits is None:
            r = d.range_v
            return r if v > r else (-r if v < -r else v)
        lsb = d.lsb_v
        return float(min(max(round(v / lsb), d.min_count), d.max_count)) * lsb

    # ---- limit switches ------------------------------------------------------------------------

    def limit_di(self, theta: float, force_lo: bool = False, force_hi: bool = False) -> int:
        """Digital-input word of the two limit switches at hub angle θ (active at or beyond their
        angle)."""
        lo_active = force_lo or theta <= self.limit_lo
        hi_active = force_hi or theta >= self.limit_hi
        ah = self.active_high
        return (int(lo_active == ah) << self.bit_lo) | (int(hi_active == ah) << self.bit_hi)
