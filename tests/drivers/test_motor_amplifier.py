"""MotorAmplifier: ×2.7 stage, clamp, enable/disable, brake, DAC volts and digital-out bits."""

from __future__ import annotations

import math

import pytest

from drivers.amplifier import AmplifierConfig, AmpOutput, MotorAmplifier


@pytest.fixture
def amp() -> MotorAmplifier:
    return MotorAmplifier(AmplifierConfig(stage_gain=2.7, v_max=24.0, enable_bit=0, brake_bit=1))


def test_initial_state_is_safe(amp):
    assert not amp.enabled and amp.brake and not amp.live
    assert amp.do_bits == 0
    assert amp.last == AmpOutput(0.0, 0.0, 0.0, False, False)


def test_disabled_output_is_exactly_zero(amp):
    for v in (1.0, -3.0, 100.0):
        out = amp.command(v)
        assert out.dac_v == 0.0 and out.armature_v == 0.0 and not out.live
        assert math.copysign(1.0, out.armature_v) == 1.0   # not −0.0 either
    assert amp.command(-3.0).requested_v == pytest.approx(-8.1, rel=1e-15)


def test_enable_releases_brake_and_passes_gain(amp):
    amp.enable()
    assert amp.enabled and not amp.brake and amp.live
    assert amp.do_bits == 0b11
    out = amp.command(2.0)
    assert out.armature_v == pytest.approx(5.4, rel=1e-15)   # 2.7 × 2.0
    assert out.dac_v == pytest.approx(2.0, rel=1e-15)
    assert not out.clamped and out.live


def test_clamp_reports_and_limits(amp):
    amp.enable()
    out = amp.command(10.0)                 # asks 27 V, limit 24 V
    assert out.requested_v == pytest.approx(27.0, rel=1e-15)
    assert out.armature_v == 24.0 and out.clamped
    assert out.dac_v == pytest.approx(24.0 / 2.7, rel=1e-15)
    neg = amp.command(-9.0)
    assert neg.armature_v == -24.0 and neg.clamped
    at_limit = amp.drive(24.0)
    assert at_limit.armature_v == 24.0 and not at_limit.clamped


def test_machine_unit_command(amp):
    amp.enable()
    out = amp.command_mu(0.5)               # 0.5 MU = 5 V → 13.5 V
    assert out.armature_v == pytest.approx(13.5, rel=1e-15)
    assert out.dac_v == pytest.approx(5.0, rel=1e-15)


def test_dac_volts_for_desired_armature(amp):
    amp.enable()
    assert amp.dac_volts_for(13.5) == pytest.approx(5.0, rel=1e-15)   # 13.5 / 2.7
    assert amp.dac_volts_for(-2.7) == pytest.approx(-1.0, rel=1e-15)
    assert amp.dac_volts_for(30.0) == pytest.approx(24.0 / 2.7, rel=1e-15)
    amp.disable()
    assert amp.dac_volts_for(13.5) == 0.0


def test_disable_zeroes_and_engages_brake(amp):
    amp.enable()
    amp.command(3.0)
    amp.disable()
    assert not amp.enabled and amp.brake and amp.do_bits == 0
    assert amp.last.armature_v == 0.0 and amp.last.dac_v == 0.0
    assert amp.command(3.0).armature_v == 0.0


def test_enabled_with_brake_engaged_outputs_nothing(amp):
    amp.enable(release_brake=False)
    assert amp.enabled and amp.brake and not amp.live
    assert amp.do_bits == 0b01
    assert amp.command(1.0).armature_v == 0.0
    amp.release_brake()
    assert amp.command(1.0).armature_v == pytest.approx(2.7, rel=1e-15)
    amp.engage_brake()
    assert amp.last.armature_v == 0.0 and amp.do_bits == 0b01


def test_disable_can_leave_brake_released(amp):
    amp.enable()
    amp.disable(engage_brake=False)
    assert not amp.brake and amp.do_bits == 0b10
    assert amp.command(1.0).armature_v == 0.0


def test_configurable_bit_positions_and_merge():
    amp = MotorAmplifier(AmplifierConfig(v_max=27.0, enable_bit=4, brake_bit=7))
    amp.enable()
    assert amp.do_bits == 0x90
    assert amp.merge_do(0b0000_0101) == 0x95            # other lines kept
    amp.disable()
    assert amp.merge_do(0xFF) == 0x6F                   # amplifier bits cleared, others kept


def test_rig_without_brake():
    amp = MotorAmplifier(AmplifierConfig(v_max=27.0, brake_bit=None))
    assert not amp.brake
    amp.enable()
    assert amp.live and amp.do_bits == 0b1
    assert amp.command(1.0).armature_v == pytest.approx(2.7, rel=1e-15)


def test_dac_range_limits_the_clamp():
    cfg = AmplifierConfig(stage_gain=2.7, v_max=50.0, dac_range_v=10.0)
    assert cfg.limit_v == pytest.approx(27.0, rel=1e-15)
    amp = MotorAmplifier(cfg)
    amp.enable()
    out = amp.drive(40.0)
    assert out.clamped and out.dac_v == pytest.approx(10.0, rel=1e-15)


def test_zero_command_is_positive_zero(amp):
    amp.enable()
    out = amp.command(-0.0)
    assert math.copysign(1.0, out.armature_v) == 1.0 and math.copysign(1.0, out.dac_v) == 1.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_refused(amp, bad):
    amp.enable()
    with pytest.raises(ValueError, match=r"motor amplifier: command \(V\) must be a finite number"):
        amp.command(bad)
    with pytest.raises(ValueError, match="armature command"):
        amp.drive(bad)


@pytest.mark.parametrize("kwargs, match", [
    (dict(v_max=0.0), "v_max must be > 0"),
    (dict(v_max=27.0, stage_gain=-2.7), "stage_gain must be > 0, got -2.7"),
    (dict(v_max=27.0, stage_gain=math.nan), "stage_gain must be a finite number"),
    (dict(v_max=27.0, enable_bit=1, brake_bit=1), "brake_bit and enable_bit must differ"),
    (dict(v_max=27.0, enable_bit=-1), "enable_bit must be >= 0"),
    (dict(v_max=27.0, dac_range_v=0.0), "dac_range_v must be > 0"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AmplifierConfig(**kwargs)
