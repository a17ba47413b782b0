"""The analog signal chain of one channel: converter counts ↔ volts, conditioning gain and offset,
saturation, and the analog computer's machine units.

Picture of an input channel (pot or strain bridge)::

    sensor volts ──▶ [amplifier: × gain, + offset_v] ──▶ converter volts ──▶ [ADC] ──▶ counts
       ("input")                                          (Sample.ai)     bits, ±range_v

The DAQ contract delivers converter volts (``Sample.ai``); a backend that receives raw codes
(a CANopen node sends counts) converts them with :meth:`AnalogChannel.counts_to_volts`. For an
output channel (the motor command DAC) keep ``gain = 1`` and ``offset_v = 0``; the counts, range
and saturation methods apply unchanged.

Machine units: the paper's EAI 2000 analog computer works in machine units, "one-tenth of the
actual input and output units" — 1 MU is its 10 V reference, so MU = V / 10 ('Discussion of
Results'). ``mu_volts`` keeps that scale configurable.

All conversions accept a float (returning a float) or an array (returning an array), and refuse
non-finite input: a NaN turned into a plausible count would be a silent wrong number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

import drivers._checks as _checks

MACHINE_UNIT_V = 10.0
"""Volts per analog-computer machine unit (EAI 2000 reference: 1 MU = 10 V)."""

ArrayLike = float | int | npt.ArrayLike
"""A float or anything numpy turns into an array of floats."""
FloatOrArray = float | np.ndarray
"""A float for scalar input, an array for array input."""


def volts_to_mu(volts: ArrayLike, mu_volts: float = MACHINE_UNIT_V) -> FloatOrArray:
    """Volts → analog-computer machine units (1 MU = ``mu_volts`` V, 10 V on the EAI 2000)."""
    mu_volts = _checks.positive("volts_to_mu", "mu_volts", mu_volts)
    arr, scalar = _checks.finite_array("volts_to_mu", "volts", volts)
    return _checks.unwrap(arr / mu_volts, scalar)


def mu_to_volts(mu: ArrayLike, mu_volts: float = MACHINE_UNIT_V) -> FloatOrArray:
    """Analog-computer machine units → volts (1 MU = ``mu_volts`` V)."""
    mu_volts = _checks.positive("mu_to_volts", "mu_volts", mu_volts)
    arr, scalar = _checks.finite_array("mu_to_volts", "machine units", mu)
    return _checks.unwrap(arr * mu_volts, scalar)


@dataclass(frozen=True, kw_only=True)
class AnalogChannel:
    """One analog channel: converter (bits, ±range_v), conditioning amplifier (gain, offset_v).

    name:      label used in every message, e.g. ``"strain gauge 1 (root)"``
    range_v:   bipolar converter range, ±V (> 0)
    bits:      converter resolution (2..32), or None for an unquantized (ideal/simulated) channel
    gain:      conditioning-amplifier gain, converter V per input V (> 0; ×20 pot, ×100 gauges)
    offset_v:  converter volts when the input is 0 V (amplifier offset, bridge imbalance), V
    mu_volts:  volts per machine unit (> 0; 10 V)
    index:     position of this channel in ``Sample.ai`` (or in the ``write`` vector), if any
    """

    name: str
    range_v: float = 10.0
    bits: int | None = 16
    gain: float = 1.0
    offset_v: float = 0.0
    mu_volts: float = MACHINE_UNIT_V
    index: int | None = None

    def __post_init__(self) -> None:
        owner = f"AnalogChannel {self.name!r}"
        _checks.name("AnalogChannel", "name", self.name)
        set_ = object.__setattr__
        set_(self, "range_v", _checks.positive(owner, "range_v", self.range_v))
        if self.bits is not None:
            set_(self, "bits", _checks.integer(owner, "bits", self.bits, lo=2, hi=32))
        set_(self, "gain", _checks.positive(owner, "gain", self.gain))
        set_(self, "offset_v", _checks.finite(owner, "offset_v", self.offset_v))
        if abs(self.offset_v) >= self.range_v:
            raise ValueError(f"{owner}: offset_v must lie inside ±{self.range_v} V, "
                             f"got {self.offset_v!r}")
        set_(self, "mu_volts", _checks.positive(owner, "mu_volts", self.mu_volts))
        if self.index is not None:
            set_(self, "index", _checks.integer(owner, "index", self.index, lo=0))

    # ---- converter: counts ↔ volts ------------------------------------------------------

    def _require_bits(self) -> int:
        if self.bits is None:
            raise ValueError(f"AnalogChannel {self.name!r}: has no converter resolution "
                             f"(bits is None), so it has no counts")
        return self.bits

    @property
    def lsb_v(self) -> float:
        """Volts per count: range_v / 2**(bits-1) (two's-complement bipolar converter)."""
        return self.range_v / 2 ** (self._require_bits() - 1)

    @property
    def min_count(self) -> int:
        """Most negative code, −2**(bits-1) (↔ −range_v)."""
        return -(2 ** (self._require_bits() - 1))

    @property
    def max_count(self) -> int:
        """Most positive code, 2**(bits-1) − 1 (↔ range_v − 1 LSB)."""
        return 2 ** (self._require_bits() - 1) - 1

    def counts_to_volts(self, counts: ArrayLike) -> FloatOrArray:
        """Converter code(s) → converter volts; ValueError for a non-integer or out-of-range
        code."""
        owner = f"AnalogChannel {self.name!r}"
        arr = np.asarray(counts)
        scalar = arr.ndim == 0
        if not (np.issubdtype(arr.dtype, np.integer)
                or (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr))
                    and np.all(arr == np.round(arr)))):
            raise ValueError(f"{owner}: counts must be integers, got {_checks.show(counts)}")
        flat = arr.reshape(-1)
        out_of_range = (flat < self.min_count) | (flat > self.max_count)
        if np.any(out_of_range):
            raise ValueError(f"{owner}: count {flat[out_of_range][0].item()!r} is outside the "
                             f"{self.bits}-bit range [{self.min_count}, {self.max_count}]")
        return _checks.unwrap(arr.astype(np.float64) * self.lsb_v, scalar)

    def volts_to_counts(self, volts: ArrayLike) -> int | np.ndarray:
        """Converter volts → nearest code, clipped to the converter's range (as the ADC does)."""
        arr, scalar = _checks.finite_array(f"AnalogChannel {self.name!r}", "volts", volts)
        codes = np.clip(np.rint(arr / self.lsb_v), self.min_count, self.max_count).astype(np.int64)
        return int(codes) if scalar else codes

    def quantize(self, volts: ArrayLike) -> FloatOrArray:
        """The volts the converter would report for ``volts``: rounded to a code and back, or
        only clipped to ±range_v if ``bits`` is None."""
        if self.bits is None:
            arr, scalar = _checks.finite_array(f"AnalogChannel {self.name!r}", "volts", volts)
            return _checks.unwrap(np.clip(arr, -self.range_v, self.range_v), scalar)
        return self.counts_to_volts(self.volts_to_counts(volts))

    def counts_saturated(self, counts: ArrayLike) -> bool | np.ndarray:
        """True where a code sits at either end of the converter's range."""
        arr = np.asarray(counts)
        sat = (arr <= self.min_count) | (arr >= self.max_count)
        return bool(sat) if arr.ndim == 0 else sat

    def is_saturated(self, volts: ArrayLike) -> bool | np.ndarray:
        """True where converter volts reach the range: the converter would give a full-scale
        code (or |V| >= range_v for an unquantized channel). Such a value is not a measurement."""
        arr, scalar = _checks.finite_array(f"AnalogChannel {self.name!r}", "volts", volts)
        if self.bits is None:
            sat = np.abs(arr) >= self.range_v
        else:
            codes = np.clip(np.rint(arr / self.lsb_v), self.min_count, self.max_count)
            sat = (codes <= self.min_count) | (codes >= self.max_count)
        return bool(sat) if scalar else sat

    # ---- conditioning amplifier: input volts ↔ converter volts ---------------------------

    def adc_from_input(self, input_v: ArrayLike) -> FloatOrArray:
        """Sensor (amplifier-input) volts → converter volts: gain·input_v + offset_v."""
        arr, scalar = _checks.finite_array(f"AnalogChannel {self.name!r}", "input volts", input_v)
        return _checks.unwrap(self.gain * arr + self.offset_v, scalar)

    def input_from_adc(self, adc_v: ArrayLike) -> FloatOrArray:
        """Converter volts → sensor (amplifier-input) volts: (adc_v − offset_v) / gain."""
        arr, scalar = _checks.finite_array(f"AnalogChannel {self.name!r}", "converter volts", adc_v)
        return _checks.unwrap((arr - self.offset_v) / self.gain, scalar)

    # ---- machine units ------------------------------------------------------------------

    def volts_to_mu(self, volts: ArrayLike) -> FloatOrArray:
        """Volts → machine units of this channel's analog computer (÷ mu_volts)."""
        return volts_to_mu(volts, self.mu_volts)

    def mu_to_volts(self, mu: ArrayLike) -> FloatOrArray:
        """Machine units → volts (× mu_volts)."""
        return mu_to_volts(mu, self.mu_volts)

    # ---- reading from a Sample ----------------------------------------------------------

    def volts_in(self, ai: npt.ArrayLike) -> float:
        """This channel's converter volts from a ``Sample.ai`` vector (needs ``index``)."""
        if self.index is None:
            raise ValueError(f"AnalogChannel {self.name!r}: has no index into Sample.ai")
        ai = np.asarray(ai, dtype=np.float64)
        if self.index >= ai.shape[0]:
            raise ValueError(f"AnalogChannel {self.name!r}: index {self.index} is beyond the "
                             f"{ai.shape[0]} analog inputs of the sample")
        return float(ai[self.index])
