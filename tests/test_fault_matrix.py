"""The fault matrix: every signal that ends the process, every fault the simulated device can be
made to have, and a lost link — each run ends at 0 V with the amplifier disabled *at the device*
(the simulated rig's own outputs, not the host's idea of them), the recording ends on the safe
row, and the cause is recorded."""

import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.loop import SlewLoop, SlewOptions
from labrig.record import load
from labrig.rig import build_rig
from labrig.sim import Fault

from rig_helpers import loose

SIGNALS = [("SIGINT", 1, "interrupted"), ("SIGINT", 2, "interrupted"), ("SIGTERM", 1, "terminated"),
           ("SIGHUP", 1, "terminated"), ("SIGQUIT", 1, "terminated")]


def _rig(cfg):
    return build_rig(cfg, sim_options=nominal_sensors(cfg.sim))


def _at_the_device_safe(rig):
    out = rig.sim.outputs
    assert out.armature_v == 0.0 and all(v == 0.0 for v in out.ao)
    assert not out.amplifier_live and out.brake_engaged


def _recorded_safe(r):
    run = load(r.record_dir)
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1] and run["phase"][-1] == -1
    assert run.meta["exit_status"] == r.exit_status and run.meta["exit_code"] == r.exit_code
    names = [e["name"] for e in run.events]
    assert names[-1] == "safe" or "safe" in names
    return run


@pytest.mark.parametrize("name,times,status", SIGNALS, ids=[f"{n}x{k}" for n, k, _ in SIGNALS])
def test_every_ending_signal_goes_through_the_safe_stop(tmp_path, name, times, status):
    sig = getattr(signal, name)
    cfg = loose(config.load("steel-beam"))      # the test is the signal, not this machine's stalls
    rig = _rig(cfg)
    timers = []

    def on_event(ev):
        if ev["name"] == "armed":               # 0.3 s into the armed run, from another thread
            def send():
                for k in range(times):
                    if k:
                        time.sleep(0.02)       # the second Ctrl-C halfway through the 40-ms ramp
                    os.kill(os.getpid(), sig)
            timers.append(threading.Timer(0.3, send))
            timers[-1].start()

    opts = SlewOptions(target=math.radians(30.0), realtime=True, duration=3.0,
                       record_dir=tmp_path / "run", record_root=None, install_signals=True,
                       on_event=on_event)
    before = {s: signal.getsignal(s)
              for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)}
    r = SlewLoop(rig, design(cfg), opts).run()
    for t in timers:
        t.join()
    assert r.exit_code == 130 and r.exit_status == status
    _at_the_device_safe(rig)
    run = _recorded_safe(r)
    trip = [e for e in run.events if e["name"] == "interlock"][0]
    # sent 0.3 s (wall) after arming
    assert trip["interlock"] == status and 0.0 < trip["t_s"] <= 0.35
    signame = {"SIGINT": "Ctrl-C"}.get(name, name)
    assert signame in trip["detail"]
    if name == "SIGINT" and times == 2:
        # the second Ctrl-C is recorded as what it did: 0 V at once, the ramp cut short
        stop = [e for e in run.events if e["name"] == "stop"]
        assert stop and stop[0]["request"] == "hard" and "second Ctrl-C" in stop[0]["detail"]
        ramp = run["phase"] == 4
        assert 0 < ramp.sum() < 40
    # the handlers are the process's own again
    assert {s: signal.getsignal(s) for s in before} == before


FAULTS = [
    (Fault(kind="limit_trip", at=0.6, switch="high"), "limit_switch"),
    (Fault(kind="open_bridge", at=0.6, channel=1), "open_bridge"),
    (Fault(kind="stuck", at=0.6, channel=0, volts=9.99), "sensor_rail"),
    (Fault(kind="stale", at=0.6, count=1), "stale_sample"),
    (Fault(kind="drop", at=0.6, count=3), "dropped_samples"),
    (Fault(kind="amp_fault", at=0.6), "device_fault"),
    (Fault(kind="disconnect", at=0.6), "disconnect"),
]


@pytest.mark.parametrize("fault,interlock", FAULTS, ids=[f.kind for f, _ in FAULTS])
def test_every_device_fault_stops_at_0v_at_the_device_and_is_recorded(tmp_path, fault, interlock):
    cfg = config.load("steel-beam")
    rig = _rig(cfg)
    rig.sim.inject(fault)
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       bias_removal=False)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert r.exit_code == 3 and r.exit_status == interlock
    run = _recorded_safe(r)
    trip = [e for e in run.events if e["name"] == "interlock"][0]
    assert trip["interlock"] == interlock and 0.5 < trip["t_s"] < 0.7
    assert np.all(run["t_s"][run["amp_enabled"]] <= trip["t_s"])      # nothing armed after the trip
    if interlock == "disconnect":
        # The link is gone: the safe stop could not be written. It is still made on the host's
        # side, recorded at the trip's time with why, and the device's watchdog does the rest.
        unreached = [e for e in run.events if e["name"] == "safe_unreached"]
        assert unreached and unreached[0]["t_s"] == pytest.approx(trip["t_s"])
        assert "watchdog" in unreached[0]["detail"]
        assert [e for e in run.events if e["name"] == "safe"][0].get("reached") is False
        # recorded as what it was: an armed run
        assert "armed" in [e["name"] for e in run.events]
        assert not rig.amplifier.enabled
    else:
        _at_the_device_safe(rig)


def test_a_link_lost_mid_run_is_recorded_as_an_armed_stop_not_a_pre_arm_fault(tmp_path):
    # The device hangs up at 1.5 s: rig.safe() then fails too (inside the fault's own handling and
    # again in the final stop and at the close). The run is recorded as armed, stopped at 1.5 s.
    cfg = config.load("steel-beam")
    rig = _rig(cfg)
    rig.sim.inject(Fault(kind="disconnect", at=1.5))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       bias_removal=False)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert r.exit_status == "disconnect" and r.exit_code == 3
    run = load(r.record_dir)
    trips = [e for e in run.events if e["name"] == "interlock"]
    # (1.5 s of sim time less the preflight's samples)
    assert len(trips) == 1 and trips[0]["t_s"] == pytest.approx(1.48, abs=0.01)
    assert "armed" not in trips[0]
    # the safe row, in the tick of the trip
    assert run["t_s"][-1] == pytest.approx(trips[0]["t_s"], abs=1e-9)
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    assert r.summary["loop"]["ticks"] == pytest.approx(1480, abs=10)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP", "SIGQUIT"])
def test_an_ending_signal_outside_the_armed_loop_exits_130_in_one_line(monkeypatch, capsys, name):
    # While the rig file is read (the loop's own handlers not yet installed) each ending signal is
    # an interruption: one line, exit 130, no traceback — never the default kill or core dump.
    from labrig import config
    from labrig.cli import main

    sig = getattr(signal, name)
    real_load = config.load

    def load_then_signal(rig):
        cfg = real_load(rig)
        os.kill(os.getpid(), sig)
        return cfg

    monkeypatch.setattr(config, "load", load_then_signal)
    before = signal.getsignal(sig)
    assert main(["slew", "--rig", "steel-beam", "--virtual", "--no-record"]) == 130
    assert capsys.readouterr().err.strip() == "terminated"
    assert signal.getsignal(sig) is before


@pytest.mark.parametrize("name", ["SIGHUP", "SIGTERM"])
def test_an_ending_signal_during_preflight_never_arms(tmp_path, name):
    # The signal lands while preflight reads (the bias window: 0.5 s of samples at rest, real time).
    cfg = loose(config.load("steel-beam"))
    rig = _rig(cfg)
    sent = []
    real_read = rig.read

    def read(timeout=None):
        if not sent:                          # the first read of preflight
            sent.append(True)
            os.kill(os.getpid(), getattr(signal, name))
        return real_read(timeout)

    rig.read = read
    opts = SlewOptions(target=math.radians(30.0), realtime=True, duration=1.0,
                       record_dir=tmp_path / "run", record_root=None, install_signals=True)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert sent and r.exit_code == 130 and r.exit_status == "terminated"
    run = load(r.record_dir)
    assert "armed" not in [e["name"] for e in run.events]
    assert not run["amp_enabled"].any() and run["command_v"][-1] == 0.0
    _at_the_device_safe(rig)


def _streaming_sim(monkeypatch, cfg):
    """The in-process simulated rig dressed as a device that streams on its own clock (the loop
    then paces itself by its samples, as with the serial backend), in real time."""
    from labrig.sim.daq import RigSim

    monkeypatch.setattr(RigSim, "streams", property(lambda self: True))
    return _rig(cfg)


def test_a_device_that_streams_faster_than_it_declared_is_stopped_not_followed(tmp_path,
                                                                              monkeypatch):
    # Its sequence numbers run twice as fast as its clock (two samples per declared period): the
    # loop would act on a time that is not the rig's. The two must agree at the declared rate.
    import dataclasses

    cfg = loose(config.load("steel-beam"))
    rig = _streaming_sim(monkeypatch, cfg)
    real_read = rig.read
    armed = []

    def read(timeout=None):
        s = real_read(timeout)
        return dataclasses.replace(s, seq=2 * s.seq) if armed else s

    rig.read = read
    opts = SlewOptions(target=math.radians(30.0), realtime=True, duration=1.0,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       bias_removal=False,
                       on_event=lambda ev: armed.append(1) if ev["name"] == "armed" else None)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert r.summary["loop"]["paced_by"] == "device"
    assert r.exit_status == "link_protocol" and r.exit_code == 2
    run = _recorded_safe(r)
    trip = [e for e in run.events if e["name"] == "interlock"][0]
    assert "disagrees with its declared rate" in trip["detail"] and trip["t_s"] < 0.05
    _at_the_device_safe(rig)


def test_a_sample_older_than_the_bound_stops_the_run(tmp_path, monkeypatch):
    # From 0.3 s on the device's samples reach the host 30 ms after their instants (a lagging
    # link): older than wiring.max_sample_age (20 ms) when read is stale_sample, at 0 V. (The
    # watchdogs loosened, the sample-age bound the shipped one.)
    cfg = config.load("steel-beam").replace(wiring={"watchdog": 2.0, "loop_watchdog": 1.0})
    rig = _streaming_sim(monkeypatch, cfg)
    sim = rig.daq
    real_now = sim.now
    t_arm = []

    def now():
        t = real_now()
        return t + 0.03 if t_arm and t - t_arm[0] > 0.3 else t

    monkeypatch.setattr(sim, "now", now)
    def note_arming(ev):
        if ev["name"] == "armed":
            t_arm.append(real_now())

    opts = SlewOptions(target=math.radians(30.0), realtime=True, duration=1.0,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       bias_removal=False, on_event=note_arming)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert cfg.wiring.max_sample_age == 0.02
    assert r.exit_status == "stale_sample" and r.exit_code == 3
    run = _recorded_safe(r)
    trip = [e for e in run.events if e["name"] == "interlock"][0]
    assert 0.29 < trip["t_s"] < 0.33
    _at_the_device_safe(rig)
