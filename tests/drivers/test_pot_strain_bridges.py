"""PotBridge (Eq. 21) and StrainBridge (Eq. 24): conversions by hand, rails, zeroing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.chain import AnalogChannel
from drivers.daq import Sample
from drivers.faults import OpenBridge, SensorRail
from drivers.sensors import PotBridge, StrainBridge, bridge_factor

THETA_NULL = 0.785398  # 45°: the reference pot nulled at the slew target


@pytest.fixture
def pot() -> PotBridge:
    ch = AnalogChannel(name="angle pot", gain=20.0, offset_v=0.01, index=0)
    return PotBridge(channel=ch, c_p_raw=0.085, theta_null=THETA_NULL)


@pytest.fixture
def root_gauge() -> StrainBridge:
    ch = AnalogChannel(name="strain gauge 1 (root)", gain=100.0, index=1)
    return StrainBridge.from_gage_factor(channel=ch, gage_factor=2.115, excitation_v=5.0)


# ---- pot --------------------------------------------------------------------------------------

def test_pot_c_p_at_the_converter(pot):
    assert pot.c_p == pytest.approx(1.7, rel=1e-15)     # 20 × 0.085 V/rad


def test_pot_volts_and_angle_by_hand(pot):
    # e_p = 20·0.085·(1.0 − 0.785398) + 0.01 = 1.7·0.214602 + 0.01
    e_p = 1.7 * 0.214602 + 0.01
    assert e_p == pytest.approx(0.3748234, abs=1e-12)
    assert pot.volts(1.0) == pytest.approx(e_p, rel=1e-14)
    assert pot.angle(0.3748234) == pytest.approx(1.0, abs=1e-12)
    assert pot.angle(0.01) == pytest.approx(THETA_NULL, abs=1e-15)  # offset only ⇒ at the null
    assert pot.angle(0.01 - 1.7) == pytest.approx(THETA_NULL - 1.0, abs=1e-12)


def test_pot_round_trip_vectorised(pot):
    theta = np.linspace(-0.26, 1.05, 300)   # between the limit switches
    np.testing.assert_allclose(pot.angle(pot.volts(theta)), theta, rtol=0, atol=1e-14)


def test_pot_from_adc_cp_in_machine_units():
    # Table 1's 0.17 MU/rad at the analog computer is 1.7 V/rad after the ×20 amplifier.
    ch = AnalogChannel(name="angle pot", gain=20.0)
    pot = PotBridge.from_adc_cp(channel=ch, c_p=0.17 * 10.0)
    assert pot.c_p_raw == pytest.approx(0.085, rel=1e-15)
    assert pot.angle(1.7) == pytest.approx(1.0, rel=1e-15)


def test_pot_with_null_moves_the_zero(pot):
    moved = pot.with_null(0.5)
    assert moved.theta_null == 0.5 and pot.theta_null == THETA_NULL
    assert moved.angle(0.01) == pytest.approx(0.5, abs=1e-15)


def test_pot_negative_c_p_is_a_reversed_wiring():
    ch = AnalogChannel(name="angle pot", gain=20.0)
    pot = PotBridge(channel=ch, c_p_raw=-0.085)
    assert pot.angle(-1.7) == pytest.approx(1.0, rel=1e-15)


def test_pot_read_from_sample(pot):
    s = Sample(t=0.0, seq=0, ai=[0.01 + 1.7 * 0.25, 0.0])
    assert pot.read(s) == pytest.approx(THETA_NULL + 0.25, abs=1e-13)


@pytest.mark.parametrize("volts, sign", [(9.99, "+"), (-9.85, "-"), (10.0, "+"), (-10.0, "-")])
def test_pot_at_rail_raises_sensor_rail(pot, volts, sign):
    with pytest.raises(SensorRail) as e:
        pot.angle(volts)
    assert type(e.value) is SensorRail   # not OpenBridge: it is a pot
    msg = str(e.value)
    assert msg.startswith(f"angle pot: input {volts:.2f} V at the {sign}10.0 V rail")
    assert e.value.sensor == "angle pot" and e.value.volts == volts and e.value.rail_v == 9.8


def test_pot_rail_threshold_is_configurable(pot):
    assert pot.angle(9.5) == pytest.approx(THETA_NULL + (9.5 - 0.01) / 1.7, rel=1e-14)
    tight = PotBridge(channel=pot.channel, c_p_raw=0.085, rail_fraction=0.9)
    assert tight.rail_v == 9.0
    with pytest.raises(SensorRail):
        tight.angle(9.5)
    assert tight.at_rail(np.array([0.0, 9.0, -8.99])).tolist() == [False, True, False]


def test_saturated_code_is_a_rail_even_with_fraction_one():
    # rail_fraction = 1 leaves only the converter's own full-scale codes as "rail".
    ch = AnalogChannel(name="angle pot", gain=20.0, bits=16)
    pot = PotBridge(channel=ch, c_p_raw=0.085, rail_fraction=1.0)
    with pytest.raises(SensorRail):
        pot.angle(10.0 - 10.0 / 32768)    # code 32767 < 10.0 V, but full scale
    assert pot.angle(9.99) == pytest.approx(9.99 / 1.7, rel=1e-14)


def test_array_rail_names_the_element(pot):
    with pytest.raises(SensorRail, match=r"input 9.90 V at the \+10.0 V rail \(element 2\)"):
        pot.angle(np.array([0.0, 1.0, 9.9]))


# ---- strain bridge --------------------------------------------------------------------------

def test_bridge_factor_is_Ge_i_over_4():
    assert bridge_factor(2.115, 5.0) == pytest.approx(2.64375, rel=1e-15)   # Table 1: 2.64
    with pytest.raises(ValueError, match="gage_factor must be > 0"):
        bridge_factor(-2.0, 5.0)


def test_strain_by_hand(root_gauge):
    # 500 µε: e_o = 100 · 2.64375 · 5e-4 = 0.1321875 V at the converter
    assert root_gauge.c_s == pytest.approx(2.64375, rel=1e-15)
    assert root_gauge.c_s_adc == pytest.approx(264.375, rel=1e-15)
    assert root_gauge.volts(5e-4) == pytest.approx(0.1321875, rel=1e-14)
    assert root_gauge.strain(0.1321875) == pytest.approx(5e-4, rel=1e-14)
    assert root_gauge.strain(-2.64375) == pytest.approx(-0.01, rel=1e-14)


def test_strain_round_trip(root_gauge):
    eps = np.linspace(-3e-2, 3e-2, 101)   # |e_o| up to 7.9 V, below the rail
    np.testing.assert_allclose(root_gauge.strain(root_gauge.volts(eps)), eps, rtol=1e-14,
                               atol=1e-18)


def test_zeroed_removes_the_bias(root_gauge):
    rest = [0.05, 0.07, 0.06]
    z = root_gauge.zeroed(rest)
    assert z.offset_v == pytest.approx(0.06, rel=1e-15)
    assert root_gauge.offset_v == 0.0                    # original unchanged
    assert z.strain(0.06) == pytest.approx(0.0, abs=1e-18)
    assert z.strain(0.06 + 0.1321875) == pytest.approx(5e-4, rel=1e-12)
    assert z.name == "strain gauge 1 (root)" and z.c_s == root_gauge.c_s


def test_read_from_sample(root_gauge):
    s = Sample(t=0.0, seq=0, ai=[9.0, 0.264375])   # the pot channel's value is irrelevant
    assert root_gauge.read(s) == pytest.approx(1e-3, rel=1e-14)


def test_open_bridge_message(root_gauge):
    with pytest.raises(OpenBridge) as e:
        root_gauge.strain(9.98)
    assert str(e.value) == "strain gauge 1 (root): input 9.98 V at the +10.0 V rail — open bridge?"
    assert isinstance(e.value, SensorRail)


def test_open_bridge_negative_rail(root_gauge):
    with pytest.raises(OpenBridge, match=r"input -9.99 V at the -10.0 V rail — open bridge\?"):
        root_gauge.strain(-9.99)


def test_zeroing_an_open_bridge_raises(root_gauge):
    with pytest.raises(OpenBridge, match=r"\(element 1\)"):
        root_gauge.zeroed([0.02, 9.97, 0.03])


def test_strain_rail_threshold_is_configurable():
    ch = AnalogChannel(name="strain gauge 2 (0.22l)", gain=100.0)
    g = StrainBridge(channel=ch, c_s=2.64, rail_fraction=0.5)
    assert g.rail_v == 5.0
    with pytest.raises(OpenBridge):
        g.strain(5.0)
    assert g.strain(4.9) == pytest.approx(4.9 / 264.0, rel=1e-14)


@pytest.mark.parametrize("kwargs, match", [
    (dict(c_s=0.0), "c_s must be non-zero, got 0.0"),
    (dict(c_s=math.nan), "c_s must be a finite number"),
    (dict(c_s=2.64, rail_fraction=0.0), r"rail_fraction must be within \(0, 1\]"),
    (dict(c_s=2.64, rail_fraction=1.5), "rail_fraction must be within"),
])
def test_strain_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        StrainBridge(channel=AnalogChannel(name="g"), **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    (dict(c_p_raw=0.0), "c_p_raw must be non-zero"),
    (dict(c_p_raw=0.085, theta_null=math.inf), "theta_null must be a finite number"),
    (dict(c_p_raw=0.085, channel="not a channel"), "channel must be an AnalogChannel"),
])
def test_pot_config_validation(kwargs, match):
    kwargs.setdefault("channel", AnalogChannel(name="angle pot"))
    with pytest.raises(ValueError, match=match):
        PotBridge(**kwargs)
