"""labrig.rig: the one way the CLI and the tests assemble the stack from a rig file."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from drivers import LimitSwitch, MotorAmplifier, PotBridge, StrainBridge
from drivers.faults import LimitSwitchTripped, OpenBridge
from labrig import config
from labrig.errors import BadInput, ConfigError
from labrig.rig import Reading, Rig, build_rig
from labrig.sim import Fault, RigSim

ROOT = Path(__file__).resolve().parents[1]
CLEAN = {"quantization": False}


@pytest.fixture(scope="module")
def steel():
    return config.load("steel-beam")


def test_build_rig_wires_the_chain_from_the_rig_file(steel):
    rig = build_rig(steel)
    chain, w = steel.signal_chain, steel.wiring
    assert isinstance(rig, Rig) and isinstance(rig.daq, RigSim) and rig.sim is rig.daq
    # 1.7 V/rad at the ADC
    assert isinstance(rig.pot, PotBridge) and rig.pot.c_p == pytest.approx(0.17 * 10.0)
    assert rig.pot.channel.gain == chain.pot_gain and rig.pot.channel.index == w.pot_channel
    assert len(rig.gauges) == 3 and all(isinstance(g, StrainBridge) for g in rig.gauges)
    assert [g.channel.index for g in rig.gauges] == w.strain_channels
    assert rig.gauges[0].c_s_adc == pytest.approx(100 * 2.64) and "root" in rig.gauges[0].name
    assert isinstance(rig.amplifier, MotorAmplifier)
    assert rig.amplifier.config.stage_gain == 2.7 and rig.amplifier.config.limit_v == 27.0
    assert (rig.amplifier.config.enable_bit, rig.amplifier.config.brake_bit) == (w.enable_bit,
                                                                                 w.brake_bit)
    assert all(isinstance(s, LimitSwitch) for s in rig.limits)
    assert rig.limit_low.config.bit == w.limit_low_bit
    assert rig.limit_high.config.bit == w.limit_high_bit
    assert rig.limit_low.config.debounce == w.limit_debounce
    assert rig.limit_low.config.active_high is w.limit_active_high


def test_build_rig_by_name_and_path(steel):
    assert build_rig("solar-panel").cfg.name == "solar-panel"
    assert build_rig(config.RIGS_DIR / "steel-beam.yaml").cfg.name == "steel-beam"
    with pytest.raises(ConfigError, match="no such rig"):
        build_rig("no-such-rig")


def test_unknown_backends_are_refused_naming_the_available_ones(steel):
    with pytest.raises(BadInput,
                       match=r"backend 'usb' is not available "
                             r"\(available: sim, emulator, serial, can, can-emulator\)"):
        build_rig(steel, backend="usb")
    with pytest.raises(BadInput, match="the serial backend needs a port"):
        build_rig(steel, backend="serial")
    with pytest.raises(BadInput, match="real time only"):
        build_rig(steel, backend="emulator", realtime=False)


def test_the_sim_samples_at_the_rate_asked_for(steel):
    # The device's sample clock is the loop's rate: at 500 Hz a read is 2 ms of the rig's life.
    rig = build_rig(steel, sample_rate=500.0)
    assert rig.daq.sample_clock_hz == 500.0
    with rig:
        t0 = rig.read().t
        assert rig.read().t - t0 == pytest.approx(2e-3, abs=1e-12)


def test_read_engineering(steel):
    rig = build_rig(steel, sim_options=CLEAN)
    rig.sim.fixture.set_angle(0.25)
    rig.sim.fixture.tip_deflection(0.02)
    with rig:
        rig.command(0.0)
        r = rig.read_engineering(rig.read())
    assert isinstance(r, Reading)
    assert r.theta == pytest.approx(0.25, abs=1e-12)
    assert np.allclose(r.strains, rig.sim.truth().strain, rtol=1e-12, atol=0)
    assert r.limits == (False, False) and r.seq == 0 and r.t == pytest.approx(1e-3)


def test_command_is_gated_until_enable_and_safe_brakes(steel):
    rig = build_rig(steel, sim_options=CLEAN)
    with rig:
        out = rig.command(5.0)
        assert out.armature_v == 0.0 and not rig.sim.outputs.amplifier_live
        rig.enable()
        out = rig.command(5.0)
        assert out.live and rig.sim.truth().armature_v == pytest.approx(5.0)
        out = rig.command(100.0)
        assert out.clamped and rig.sim.truth().armature_v == pytest.approx(27.0, abs=1e-3)
        rig.safe()
        o = rig.sim.outputs
        assert o.ao == (0.0,) and o.do == 0 and o.brake_engaged and not o.amplifier_live


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_exit_always_passes_through_safe(steel, exc):
    rig = build_rig(steel, sim_options=CLEAN)
    with pytest.raises(exc):
        with rig:
            rig.enable()
            rig.command(10.0)
            rig.read()
            assert rig.sim.outputs.amplifier_live
            raise exc("stop")
    o = rig.sim.outputs
    assert o.ao == (0.0,) and o.do == 0 and o.brake_engaged and not o.amplifier_live
    assert not rig.is_open and rig.exit_errors == []


def test_a_sensor_fault_propagates_and_still_leaves_safe(steel):
    rig = build_rig(steel, sim_options={**CLEAN, "faults": [
        {"kind": "open_bridge", "channel": steel.wiring.strain_channels[0], "at": 0.002}]})
    with pytest.raises(OpenBridge):
        with rig:
            rig.enable()
            for _ in range(5):
                rig.command(3.0)
                rig.read_engineering(rig.read())
    assert not rig.sim.outputs.amplifier_live and rig.sim.outputs.brake_engaged


def test_reset_limit_after_moving_off(steel):
    rig = build_rig(steel, sim_options=CLEAN)
    with rig:
        rig.sim.inject(Fault(kind="limit_trip", switch="high", at=0.0, duration=0.003))
        with pytest.raises(LimitSwitchTripped):
            for _ in range(3):
                rig.command(0.0)
                rig.read_engineering(rig.read())
        rig.command(0.0)
        s = rig.read()
        rig.command(0.0)
        s = rig.read()                       # the switch input released
        rig.limit_high.reset(s.di)
        assert not rig.read_engineering(s).limit_high


@pytest.mark.parametrize("path", [ROOT / "labrig" / "rig.py",
                                  *sorted((ROOT / "labrig" / "sim").glob("*.py")),
                                  *sorted((ROOT / "labrig" / "backends").glob("*.py"))],
                         ids=lambda p: f"{p.parent.name}/{p.name}")
def test_layering(path):
    """labrig.rig, labrig.backends and labrig.sim may use labrig.sim/model/config/schema/errors and
    drivers; never labrig.control or labrig.cli (docs/architecture.md)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module)
        elif isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
    bad = {m for m in mods if m.startswith(("labrig.control", "labrig.cli", "labrig.loop",
                                            "labrig.live"))}
    assert not bad


# ---- the backend registry: a backend is one entry and a module with build(cfg, request)

def build(cfg, request):
    """This module as a backend's (the registry's test entry below): the simulated rig."""
    from labrig.backends import Parts

    sim = RigSim(cfg, sample_check=request.sample_check)
    return Parts(daq=sim, sim=sim)


def test_a_backend_is_one_registry_entry_and_its_module(steel, monkeypatch):
    from labrig import backends

    entry = backends.Backend("bench", __name__, "a test bench", simulated=True, in_process=True,
                             takes=("port",))
    monkeypatch.setitem(backends.REGISTRY, "bench", entry)
    rig = build_rig(steel, backend="bench")
    assert isinstance(rig.daq, RigSim) and rig.sim is rig.daq and rig.simulated
    assert backends.is_simulated("bench") and backends.takes("bench", "port")
    assert "bench (a test bench)" in backends.help_text()
    assert not backends.is_simulated("can") and not backends.in_process("can")
    with pytest.raises(BadInput, match="--port is for --backend serial or bench, not sim"):
        backends.check_options("labrig slew", "sim", {"port": "/dev/ttyUSB0"})
