"""Sensors on top of the analog chain: the angle-pot bridge (Eq. 21) and strain bridges (Eq. 24).

Both are frozen dataclasses: a sensor is its calibration. Re-nulling the pot at a new target or
zeroing a gauge returns a new object (``with_null``, ``zeroed``), so a run's calibration is a value
that can be recorded, compared and restored, never a hidden mutation.

Volts here are converter volts (``Sample.ai``) unless named otherwise. A reading whose volts sit
at the rail raises (``SensorRail`` / ``OpenBridge``) instead of returning an angle or strain: a
saturated channel says only "at least this much", and an open bridge arm looks exactly like a
huge strain.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

import drivers._checks as _checks
from drivers.chain import AnalogChannel, ArrayLike, FloatOrArray
from drivers.faults import OpenBridge, SensorRail
from drivers.sample import Sample

DEFAULT_RAIL_FRACTION = 0.98
"""|V| >= this fraction of the converter range counts as "at the rail": a railed amplifier sits a
little inside the converter's range (9.98 V on a ±10 V input), not exactly at full scale."""


def bridge_factor(gage_factor: float, excitation_v: float) -> float:
    """c_s = G·e_i/4, V per unit strain at a full bridge's output, four active arms (Eq. 24).

    The paper's gauges: G = 2.115, e_i = 5.0 V → c_s = 2.644 V/strain (Table 1).
    """
    g = _checks.positive("bridge_factor", "gage_factor", gage_factor)
    e = _checks.positive("bridge_factor", "excitation_v", excitation_v)
    return g * e / 4.0


def _check_rail(channel: AnalogChannel, rail_fraction: float, volts: ArrayLike,
                exc: type[SensorRail], hint: str) -> None:
    arr, _ = _checks.finite_array(channel.name, "input volts", volts)
    rail_v = rail_fraction * channel.range_v
    flat = arr.reshape(-1)
    at = (np.abs(flat) >= rail_v) | np.asarray(channel.is_saturated(flat), dtype=bool)
    if np.any(at):
        k = int(np.flatnonzero(at)[0])
        v = float(flat[k])
        sign = "+" if v >= 0 else "-"
        where = "" if arr.ndim == 0 else f" (element {k})"
        raise exc(f"{channel.name}: input {v:.2f} V at the {sign}{channel.range_v:.1f} V rail"
                  f"{where} — {hint}", sensor=channel.name, volts=v, rail_v=rail_v)


def _is_at_rail(channel: AnalogChannel, rail_fraction: float,
                volts: ArrayLike) -> bool | np.ndarray:
    arr, scalar = _checks.finite_array(channel.name, "input volts", volts)
    at = (np.abs(arr) >= rail_fraction * channel.range_v) | np.asarray(channel.is_saturated(arr))
    return bool(at) if scalar else at


def _fast_band(channel: AnalogChannel, rail_fraction: float) -> tuple | None:
    """What ``read`` needs to take one converter reading in plain float arithmetic, exactly as
    ``_check_rail`` and ``AnalogChannel.is_saturated`` would judge it: (index, rail_v, lsb_v,
    q_lo, q_hi), or None if the channel has no index or is a subclass (its methods may differ).

    A reading v is clear of the rails iff |v| < rail_v and, for a quantized channel, its code
    round(v / lsb_v) lies strictly between min_count and max_count. With round-half-even (numpy's
    rint and Python's round alike) and min_count even, max_count odd, that is exactly
    min_count + 0.5 < v / lsb_v <= max_count − 0.5 — no rounding, no clipping needed. (An
    unquantized channel saturates at |v| >= range_v, already implied by |v| >= rail_v.)
    """
    if type(channel) is not AnalogChannel or channel.index is None:
        return None
    rail_v = rail_fraction * channel.range_v
    if channel.bits is None:
        return (channel.index, rail_v, None, 0.0, 0.0)
    return (channel.index, rail_v, channel.lsb_v, channel.min_count + 0.5, channel.max_count - 0.5)


@dataclass(frozen=True, kw_only=True)
class PotBridge:
    """The angle potentiometer bridge, Eq. 21 with the reference pot's null:

        e_p = gain · c_p_raw · (θ − θ_null) + offset_v

    The shaft pot and the reference pot form a bridge that reads 0 V at θ_null, where the
    reference pot is set (the slew target: "the other potentiometer is used to balance the
    circuit output at the desired null position").

    channel:       the pot's chain (gain ×20 in the paper; offset_v = bridge/amplifier offset)
    c_p_raw:       V/rad at the bridge output, before the channel gain (non-zero; the sign is the
                   wiring polarity)
    theta_null:    rad, the angle at which the bridge reads 0 V (before offset)
    rail_fraction: |V| >= rail_fraction·range_v raises SensorRail
    """

    channel: AnalogChannel
    c_p_raw: float
    theta_null: float = 0.0
    rail_fraction: float = DEFAULT_RAIL_FRACTION
    # read()'s constants: each instance sets its own in __post_init__. Declared ClassVar so that
    # the dataclass (and its type checkers) do not take it for a field.
    _read_consts: ClassVar[tuple[Any, ...] | None] = None

    def __post_init__(self) -> None:
        if not isinstance(self.channel, AnalogChannel):
            raise ValueError(f"PotBridge: channel must be an AnalogChannel, got {self.channel!r}")
        owner = f"PotBridge {self.channel.name!r}"
        set_ = object.__setattr__
        set_(self, "c_p_raw", _checks.nonzero(owner, "c_p_raw", self.c_p_raw))
        set_(self, "theta_null", _checks.finite(owner, "theta_null", self.theta_null))
        set_(self, "rail_fraction", _checks.fraction(owner, "rail_fraction", self.rail_fraction))
        # read()'s constants, computed once as angle() computes them every call (not fields:
        # repr, ==, hash and replace() see only the four above). None: read() takes the general
        # path — a channel subclass, no index, or a subclass overriding angle().
        band = _fast_band(self.channel, self.rail_fraction)
        set_(self, "_read_consts",
             None if band is None or type(self).angle is not PotBridge.angle
             else (*band, self.channel.offset_v, self.theta_null, self.c_p))

    @classmethod
    def from_adc_cp(cls, *, channel: AnalogChannel, c_p: float, theta_null: float = 0.0,
                    rail_fraction: float = DEFAULT_RAIL_FRACTION) -> PotBridge:
        """Build from c_p in V/rad *at the converter* (after the channel gain), the number a
        calibration slope gives: c_p_raw = c_p / gain. (A c_p in machine units per rad, as in
        Table 1, is c_p·mu_volts V/rad.)"""
        c_p = _checks.nonzero(f"PotBridge {channel.name!r}", "c_p", c_p)
        return cls(channel=channel, c_p_raw=c_p / channel.gain, theta_null=theta_null,
                   rail_fraction=rail_fraction)

    @property
    def name(self) -> str:
        """The channel's label."""
        return self.channel.name

    @property
    def c_p(self) -> float:
        """V/rad at the converter: gain · c_p_raw (Eq. 21's c_p)."""
        return self.channel.gain * self.c_p_raw

    @property
    def rail_v(self) -> float:
        """|converter volts| at or above which a reading raises SensorRail."""
        return self.rail_fraction * self.channel.range_v

    def volts(self, theta: ArrayLike) -> FloatOrArray:
        """θ [rad] → converter volts e_p (Eq. 21, nulled at theta_null). Not clipped."""
        arr, scalar = _checks.finite_array(self.name, "angle", theta)
        return _checks.unwrap(self.c_p * (arr - self.theta_null) + self.channel.offset_v, scalar)

    def angle(self, volts: ArrayLike) -> FloatOrArray:
        """Converter volts e_p → θ [rad]; raises SensorRail if the volts sit at a rail."""
        _check_rail(self.channel, self.rail_fraction, volts, SensorRail,
                    "pot beyond its range or wiper open?")
        arr, scalar = _checks.finite_array(self.name, "volts", volts)
        return _checks.unwrap(self.theta_null + (arr - self.channel.offset_v) / self.c_p, scalar)

    def read(self, sample: Sample) -> float:
        """θ [rad] from this channel (``channel.index``) of a sample."""
        k = self._read_consts
        if k is not None and type(sample) is Sample:
            # The 1 kHz path: a Sample's ai is a 1-D float64 array of finite volts, so this is
            # volts_in + angle in floats — the same IEEE operations in the same order. Anything
            # else (a rail, an index beyond ai) takes the general path, which raises.
            index, rail_v, lsb, q_lo, q_hi, offset_v, theta_null, c_p = k
            ai = sample.ai
            if index < ai.shape[0]:
                v = ai.item(index)
                if -rail_v < v < rail_v and (lsb is None or q_lo < v / lsb <= q_hi):
                    return theta_null + (v - offset_v) / c_p
        return float(self.angle(self.channel.volts_in(sample.ai)))

    def at_rail(self, volts: ArrayLike) -> bool | np.ndarray:
        """True where the volts would raise SensorRail."""
        return _is_at_rail(self.channel, self.rail_fraction, volts)

    def with_null(self, theta_null: float) -> PotBridge:
        """The same bridge with the reference pot re-nulled at ``theta_null`` rad."""
        return dataclasses.replace(self, theta_null=theta_null)


@dataclass(frozen=True, kw_only=True)
class StrainBridge:
    """One full-bridge strain gauge and its amplifier, Eq. 24:

        e_o = gain · c_s · ε + offset_v,   c_s = G·e_i/4 (V per strain at the bridge)

    channel:       the gauge's chain (gain ×100 in the paper; offset_v = bias at zero strain,
                   set by :meth:`zeroed`); name it for messages, e.g. "strain gauge 1 (root)"
    c_s:           V per unit strain at the bridge output, before the gain (non-zero; sign =
                   polarity). :meth:`from_gage_factor` gives the specification value.
    rail_fraction: |V| >= rail_fraction·range_v raises OpenBridge
    """

    channel: AnalogChannel
    c_s: float
    rail_fraction: float = DEFAULT_RAIL_FRACTION
    _read_consts: ClassVar[tuple[Any, ...] | None] = None   # see PotBridge

    def __post_init__(self) -> None:
        if not isinstance(self.channel, AnalogChannel):
            raise ValueError("StrainBridge: channel must be an AnalogChannel, "
                             f"got {self.channel!r}")
        owner = f"StrainBridge {self.channel.name!r}"
        set_ = object.__setattr__
        set_(self, "c_s", _checks.nonzero(owner, "c_s", self.c_s))
        set_(self, "rail_fraction", _checks.fraction(owner, "rail_fraction", self.rail_fraction))
        # read()'s constants (see PotBridge.__post_init__).
        band = _fast_band(self.channel, self.rail_fraction)
        set_(self, "_read_consts",
             None if band is None or type(self).strain is not StrainBridge.strain
             else (*band, self.channel.offset_v, self.c_s_adc))

    @classmethod
    def from_gage_factor(cls, *, channel: AnalogChannel, gage_factor: float, excitation_v: float,
                         rail_fraction: float = DEFAULT_RAIL_FRACTION) -> StrainBridge:
        """Build with the specification c_s = G·e_i/4 (Eq. 24)."""
        return cls(channel=channel, c_s=bridge_factor(gage_factor, excitation_v),
                   rail_fraction=rail_fraction)

    @property
    def name(self) -> str:
        """The channel's label."""
        return self.channel.name

    @property
    def c_s_adc(self) -> float:
        """V per unit strain at the converter: gain · c_s."""
        return self.channel.gain * self.c_s

    @property
    def offset_v(self) -> float:
        """Converter volts at zero strain (the bias removed by :meth:`zeroed`)."""
        return self.channel.offset_v

    @property
    def rail_v(self) -> float:
        """|converter volts| at or above which a reading raises OpenBridge."""
        return self.rail_fraction * self.channel.range_v

    def volts(self, strain: ArrayLike) -> FloatOrArray:
        """ε (dimensionless) → converter volts e_o (Eq. 24 after the amplifier). Not clipped."""
        arr, scalar = _checks.finite_array(self.name, "strain", strain)
        return _checks.unwrap(self.c_s_adc * arr + self.channel.offset_v, scalar)

    def strain(self, volts: ArrayLike) -> FloatOrArray:
        """Converter volts e_o → ε; raises OpenBridge if the volts sit at a rail."""
        _check_rail(self.channel, self.rail_fraction, volts, OpenBridge, "open bridge?")
        arr, scalar = _checks.finite_array(self.name, "volts", volts)
        return _checks.unwrap((arr - self.channel.offset_v) / self.c_s_adc, scalar)

    def read(self, sample: Sample) -> float:
        """ε from this channel (``channel.index``) of a sample."""
        k = self._read_consts
        if k is not None and type(sample) is Sample:
            # As PotBridge.read: volts_in + strain in floats; a rail takes the general path.
            index, rail_v, lsb, q_lo, q_hi, offset_v, c_s_adc = k
            ai = sample.ai
            if index < ai.shape[0]:
                v = ai.item(index)
                if -rail_v < v < rail_v and (lsb is None or q_lo < v / lsb <= q_hi):
                    return (v - offset_v) / c_s_adc
        return float(self.strain(self.channel.volts_in(sample.ai)))

    def at_rail(self, volts: ArrayLike) -> bool | np.ndarray:
        """True where the volts would raise OpenBridge."""
        return _is_at_rail(self.channel, self.rail_fraction, volts)

    def zeroed(self, rest_volts: ArrayLike) -> StrainBridge:
        """A copy whose zero-strain offset is the mean of ``rest_volts`` (converter volts read
        with the beam at rest): bias removal. Raises OpenBridge if any of them sits at a rail.

        Returns a new bridge — use the result; the original is unchanged.
        """
        _check_rail(self.channel, self.rail_fraction, rest_volts, OpenBridge, "open bridge?")
        arr, _ = _checks.finite_array(self.name, "rest volts", rest_volts)
        if arr.size == 0:
            raise ValueError(f"{self.name}: zeroed() needs at least one rest reading")
        offset = float(np.mean(arr))
        return dataclasses.replace(self, channel=dataclasses.replace(self.channel, offset_v=offset))
