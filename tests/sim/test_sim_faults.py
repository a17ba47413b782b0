"""Injected faults surface through the driver API (the Rig's read / sensors) as their typed
fault."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.daq import DeviceStatus
from drivers.faults import (
    DeviceFault,
    Disconnected,
    DroppedSamples,
    LimitSwitchTripped,
    OpenBridge,
    StaleSample,
)
from labrig.errors import ConfigError
from labrig.sim import Fault

from sim_helpers import build_rig, clean


def _tick(rig, n=1, volts=0.0):
    for _ in range(n):
        rig.command(volts)
        s = rig.read()
        rig.read_engineering(s)
    return s


def test_limit_switch_at_its_angle(steel):
    """Drive the hub past the high switch angle: after the wiring's debounce, LimitSwitchTripped."""
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    hi = steel.limits.limit_switch_angle[1]
    with rig:
        rig.sim.fixture.set_state(theta=hi - 0.002)
        rig.enable()
        with pytest.raises(LimitSwitchTripped) as e:
            for _ in range(2000):
                _tick(rig, volts=20.0)
        assert e.value.switch == "high limit" and e.value.bit == steel.wiring.limit_high_bit
        assert rig.sim.truth().theta >= hi
        # the debounce: the raw input must have been active for limit_debounce samples
        assert rig.limit_high.count == steel.wiring.limit_debounce
    # exit went through safe
    assert not rig.sim.outputs.amplifier_live and rig.sim.outputs.brake_engaged


def test_injected_limit_trip(steel):
    rig = build_rig(steel, sim_options=clean())
    with rig:
        rig.sim.inject(Fault(kind="limit_trip", switch="low", at=0.010))
        _tick(rig, 9)                          # samples up to t = 9 ms are clean
        with pytest.raises(LimitSwitchTripped, match="low limit"):
            _tick(rig, 5)
        assert rig.sim.now() == pytest.approx(0.010 + (steel.wiring.limit_debounce - 1) * 1e-3)
        assert not rig.limit_high.tripped


def test_open_bridge(steel):
    ch = steel.wiring.strain_channels[1]
    rig = build_rig(steel, sim_options=clean(faults=[{"kind": "open_bridge", "channel": ch,
                                                      "at": 0.005}]))
    with rig:
        _tick(rig, 4)
        s = rig.read()
        with pytest.raises(OpenBridge) as e:
            rig.read_engineering(s)
    assert e.value.sensor == rig.gauges[1].name
    assert s.ai[ch] == pytest.approx(9.9, abs=1e-3)  # the amplifier's rail, inside the ADC range
    assert s.status == DeviceStatus.OK               # not an overrange: the amp rails first


def test_stale_sample_then_gap(steel):
    """A repeated sample is a StaleSample; the fresh one after it shows the lost sample as a gap."""
    rig = build_rig(steel, sim_options=clean())
    with rig:
        rig.sim.inject(Fault(kind="stale", at=0.003))
        _tick(rig, 2)
        with pytest.raises(StaleSample, match="repeats") as e:
            _tick(rig)
        assert e.value.sample.seq == e.value.previous.seq == 1
        with pytest.raises(DroppedSamples) as e:
            _tick(rig)
        assert e.value.count == 1 and e.value.sample.seq == 3
        _tick(rig, 3)                          # and the stream continues


def test_late_sample_with_max_age(steel):
    rig = build_rig(steel, sim_options=clean(), max_sample_age=0.0002)
    with rig:
        rig.sim.inject(Fault(kind="late", at=0.004, delay=0.0005, count=2))
        _tick(rig, 3)
        with pytest.raises(StaleSample, match="old"):
            _tick(rig)


def test_late_beyond_a_period_does_not_advance(steel):
    rig = build_rig(steel, sim_options=clean())
    with rig:
        rig.sim.inject(Fault(kind="late", at=0.004, delay=0.0015))
        _tick(rig, 3)
        with pytest.raises(StaleSample, match="does not advance"):
            _tick(rig)


def test_dropped_samples(steel):
    rig = build_rig(steel, sim_options=clean(faults=[{"kind": "drop", "at": 0.010, "count": 7}]))
    with rig:
        _tick(rig, 9)
        with pytest.raises(DroppedSamples) as e:
            _tick(rig)
        assert e.value.count == 7 and e.value.sample.t == pytest.approx(0.017)
        _tick(rig, 2)


def test_disconnect_and_the_device_watchdog(steel):
    """read raises Disconnected; the host's writes are lost too, so the device watchdog zeroes the
    outputs; leaving the with-block still goes through safe (and does not mask the fault)."""
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    with pytest.raises(Disconnected):
        with rig:
            rig.enable()
            _tick(rig, 20, volts=5.0)
            rig.sim.inject(Fault(kind="disconnect", at=rig.sim.time + 0.0005))
            assert rig.sim.outputs.amplifier_live
            for _ in range(100):
                try:
                    rig.read()
                except Disconnected:
                    pass
            assert rig.sim.time > 0.020 + rig.cfg.wiring.watchdog
            out = rig.sim.outputs
            assert not out.amplifier_live and out.brake_engaged and out.armature_v == 0.0
            rig.command(5.0)                    # raises Disconnected
    assert not rig.is_open
    assert rig.exit_errors                     # safe could not reach the device: kept, not raised


def test_reconnect_after_a_bounded_disconnect(steel):
    rig = build_rig(steel, sim_options=clean())
    with rig:
        rig.sim.inject(Fault(kind="disconnect", at=0.003, duration=0.004))
        _tick(rig, 2)
        for _ in range(4):                     # samples at 3..6 ms: the link is down
            with pytest.raises(Disconnected):
                rig.read()
        with pytest.raises(Disconnected):
            rig.command(0.0)                   # (a failed write does not move virtual time)
        assert rig.sim.time == pytest.approx(0.006)
        with pytest.raises(DroppedSamples) as e:   # samples taken while the link was down are lost
            rig.read()
        assert e.value.count == 4 and e.value.sample.t == pytest.approx(0.007)
        _tick(rig, 2)


def test_amplifier_fault(steel):
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    with rig:
        rig.enable()
        _tick(rig, 10, volts=5.0)
        rig.sim.inject(Fault(kind="amp_fault", at=rig.sim.time + 0.001))
        with pytest.raises(DeviceFault) as e:
            _tick(rig, 3, volts=5.0)
        assert e.value.status & DeviceStatus.AMP_FAULT
        assert rig.sim.truth().armature_v == 0.0 and not rig.sim.outputs.amplifier_live


def test_watchdog_trips_without_writes(steel):
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    wd = steel.wiring.watchdog
    with rig:
        rig.enable()
        rig.command(5.0)                       # the last write, at t = 0
        ok = 0
        with pytest.raises(DeviceFault) as e:
            for _ in range(200):
                rig.read()
                ok += 1
        assert e.value.status == DeviceStatus.WATCHDOG_TRIPPED
        assert ok == round(wd / 1e-3)           # samples up to the timeout are fine
        assert rig.sim.outputs.ao == (0.0,) and rig.sim.outputs.do == 0
        rig.command(5.0)                       # ignored: latched until re-open
        assert rig.sim.truth().armature_v == 0.0
    with rig:                                  # re-open clears it
        rig.enable()
        rig.command(1.0)
        rig.read()
        assert rig.sim.truth().armature_v == pytest.approx(1.0, abs=1e-3)


def test_stuck_sensor_and_noise_burst(steel):
    pot = steel.wiring.pot_channel
    g0 = steel.wiring.strain_channels[0]
    rig = build_rig(steel, sim_options=clean(truth_modes=3))
    with rig:
        rig.enable()
        before = _tick(rig, 10, volts=5.0)
        t = rig.sim.time
        rig.sim.inject(Fault(kind="stuck", channel=pot, at=t + 0.0005, duration=0.005))
        rig.sim.inject(Fault(kind="noise_burst", channel=g0, sigma=0.5, at=t + 0.0005,
                             duration=0.005))
        stuck = []
        for _ in range(5):
            rig.command(5.0)
            stuck.append(rig.read())
        after = [_tick(rig, volts=5.0) for _ in range(3)]
    assert all(s.ai[pot] == before.ai[pot] for s in stuck)  # frozen at its last reading
    assert after[-1].ai[pot] != before.ai[pot]              # and moving again after
    burst = np.array([s.ai[g0] for s in stuck])
    assert np.std(burst) > 0.1                              # σ = 0.5 V on that channel only
    assert all(abs(s.ai[g0]) < 0.05 for s in after)


def test_bad_injected_fault_is_a_config_error(steel):
    rig = build_rig(steel, sim_options=clean())
    with pytest.raises(ConfigError, match="fault.channel is required"):
        rig.sim.inject(Fault(kind="stuck"))
    with pytest.raises(ConfigError, match="strain-gauge channel"):
        rig.sim.inject(Fault(kind="open_bridge", channel=steel.wiring.pot_channel))
    with pytest.raises(ConfigError, match="fault.at must be a finite number"):
        rig.sim.inject(Fault(kind="amp_fault", at=float("nan")))
