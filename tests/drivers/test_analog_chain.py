"""AnalogChannel: counts ↔ volts, gain/offset, saturation and machine units, against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.chain import MACHINE_UNIT_V, AnalogChannel, mu_to_volts, volts_to_mu

LSB16 = 10.0 / 32768  # ±10 V, 16 bits: 305.17578125 µV, exact in binary


@pytest.fixture
def adc() -> AnalogChannel:
    return AnalogChannel(name="adc test", range_v=10.0, bits=16)


# ---- converter ------------------------------------------------------------------------------

def test_code_range_and_lsb(adc):
    assert adc.lsb_v == LSB16
    assert (adc.min_count, adc.max_count) == (-32768, 32767)


@pytest.mark.parametrize("counts, volts", [
    (0, 0.0),
    (16384, 5.0),
    (-16384, -5.0),
    (1, LSB16),
    (-32768, -10.0),
    (32767, 10.0 - LSB16),
])
def test_counts_to_volts(adc, counts, volts):
    assert adc.counts_to_volts(counts) == volts


@pytest.mark.parametrize("volts, counts", [
    (5.0, 16384),
    (0.3, 983),            # 0.3 / LSB = 983.04
    (-0.3, -983),
    (LSB16 * 0.49, 0),
    (LSB16 * 0.51, 1),
    (12.0, 32767),         # beyond range: clipped, like the ADC
    (-12.0, -32768),
])
def test_volts_to_counts(adc, volts, counts):
    assert adc.volts_to_counts(volts) == counts


def test_counts_round_trip_is_exact(adc):
    codes = np.arange(-32768, 32768, 7, dtype=np.int64)
    assert np.array_equal(adc.volts_to_counts(adc.counts_to_volts(codes)), codes)


def test_quantize_error_within_half_lsb(adc):
    v = np.linspace(-9.99, 9.99, 2001)
    err = np.abs(adc.quantize(v) - v)
    assert err.max() <= LSB16 / 2 + 1e-15


def test_unquantized_channel_only_clips(adc):
    ideal = AnalogChannel(name="ideal", range_v=10.0, bits=None)
    assert ideal.quantize(1.23456789) == 1.23456789
    assert ideal.quantize(11.0) == 10.0
    with pytest.raises(ValueError, match="has no converter resolution"):
        ideal.volts_to_counts(1.0)


@pytest.mark.parametrize("bad, match", [
    (32768, r"count 32768 is outside the 16-bit range \[-32768, 32767\]"),
    (-32769, "outside the 16-bit range"),
    (1.5, "counts must be integers, got 1.5"),
])
def test_counts_to_volts_rejects_bad_codes(adc, bad, match):
    with pytest.raises(ValueError, match=match):
        adc.counts_to_volts(bad)


# ---- saturation -------------------------------------------------------------------------------

@pytest.mark.parametrize("volts, saturated", [
    (0.0, False),
    (9.99, False),                   # code 32735
    (10.0 - 1.5 * LSB16, False),     # rounds half-even to 32766
    (10.0 - LSB16, True),            # full-scale code
    (10.0, True),
    (15.0, True),
    (-10.0 + LSB16, False),          # code −32767
    (-10.0, True),
    (-15.0, True),
])
def test_is_saturated_matches_full_scale_code(adc, volts, saturated):
    assert adc.is_saturated(volts) is saturated


def test_counts_saturated(adc):
    assert adc.counts_saturated(32767) and adc.counts_saturated(-32768)
    assert not adc.counts_saturated(32766) and not adc.counts_saturated(0)
    assert adc.counts_saturated(np.array([0, 32767, -32768])).tolist() == [False, True, True]


def test_unquantized_channel_saturates_at_range():
    ideal = AnalogChannel(name="ideal", range_v=5.0, bits=None)
    assert not ideal.is_saturated(4.999999)
    assert ideal.is_saturated(5.0) and ideal.is_saturated(-5.0)


# ---- amplifier gain and offset ------------------------------------------------------------

def test_gain_and_offset_by_hand():
    ch = AnalogChannel(name="gauge amp", gain=100.0, offset_v=0.25)
    assert ch.adc_from_input(0.01) == pytest.approx(1.25, rel=1e-15)    # 100·0.01 + 0.25
    assert ch.input_from_adc(1.25) == pytest.approx(0.01, rel=1e-15)    # (1.25 − 0.25)/100
    assert ch.input_from_adc(0.25) == 0.0


def test_gain_offset_round_trip_to_float_precision():
    ch = AnalogChannel(name="pot amp", gain=20.0, offset_v=-0.0375)
    x = np.random.default_rng(0).uniform(-0.4, 0.4, 1000)
    back = ch.input_from_adc(ch.adc_from_input(x))
    np.testing.assert_allclose(back, x, rtol=0, atol=4 * np.finfo(float).eps)
    assert isinstance(back, np.ndarray) and isinstance(ch.adc_from_input(0.1), float)


# ---- machine units --------------------------------------------------------------------------

def test_machine_units_are_tenths_of_volts():
    assert MACHINE_UNIT_V == 10.0
    assert volts_to_mu(7.5) == 0.75
    assert mu_to_volts(0.17) == pytest.approx(1.7, rel=1e-15)
    assert mu_to_volts(-1.0) == -10.0
    assert volts_to_mu(2.0, mu_volts=100.0) == 0.02    # a 100 V-reference analog computer


def test_machine_unit_round_trip():
    ch = AnalogChannel(name="mu")
    v = np.linspace(-10.0, 10.0, 401)
    np.testing.assert_allclose(ch.mu_to_volts(ch.volts_to_mu(v)), v, rtol=1e-15, atol=0)
    assert ch.volts_to_mu(3.0) == 0.3


# ---- reading from a sample vector and validation ------------------------------------------------

def test_volts_in_uses_index():
    ch = AnalogChannel(name="strain gauge 2 (0.22l)", index=2)
    assert ch.volts_in([0.0, 1.0, 2.5, 3.0]) == 2.5
    with pytest.raises(ValueError, match="index 2 is beyond the 2 analog inputs"):
        ch.volts_in([0.0, 1.0])
    with pytest.raises(ValueError, match="has no index"):
        AnalogChannel(name="x").volts_in([0.0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(gain=0.0), "gain must be > 0, got 0.0"),
    (dict(gain=-20.0), "gain must be > 0, got -20.0"),
    (dict(gain=math.nan), "gain must be a finite number, got nan"),
    (dict(range_v=0.0), "range_v must be > 0"),
    (dict(range_v=math.inf), "range_v must be a finite number"),
    (dict(bits=1), "bits must be >= 2"),
    (dict(bits=33), "bits must be <= 32"),
    (dict(bits=True), "bits must be an integer"),
    (dict(bits=16.0), "bits must be an integer"),
    (dict(offset_v=10.0), r"offset_v must lie inside ±10.0 V, got 10.0"),
    (dict(mu_volts=0.0), "mu_volts must be > 0"),
    (dict(index=-1), "index must be >= 0"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AnalogChannel(name="pot (hub)", **kwargs)


def test_config_error_names_the_channel():
    with pytest.raises(ValueError,
                       match=r"^AnalogChannel 'strain gauge 3 \(mid\)': "
                             r"gain must be > 0, got -1.0$"):
        AnalogChannel(name="strain gauge 3 (mid)", gain=-1.0)
    with pytest.raises(ValueError, match="name must be a non-empty"):
        AnalogChannel(name="")


def test_nan_input_is_refused(adc):
    with pytest.raises(ValueError, match="volts must be finite, got nan"):
        adc.volts_to_counts(math.nan)
    with pytest.raises(ValueError, match="must be finite"):
        adc.input_from_adc(np.array([0.0, np.inf]))
    with pytest.raises(ValueError, match="must be finite"):
        volts_to_mu(math.nan)
