"""The controller loop on the simulated rig: lifecycle, interlocks, recording (mock-rig tests)."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labrig import config
from labrig.config.sim import nominal_sensors
from labrig.control import design
from labrig.control.law import LawOptions
from labrig.errors import BadInput
from labrig.loop import SlewLoop, SlewOptions
from labrig.record import load
from labrig.rig import build_rig
from labrig.sim import Fault

from rig_helpers import loose, loose_rig_file

ROOT = Path(__file__).resolve().parents[1]


def _clean_sim(cfg, **extra):
    """The rig file's sim with the true sensor constants and offsets equal to nominal (no
    calibration yet)."""
    return nominal_sensors(cfg.sim, **extra)


def _run(name="steel-beam", tmp_path=None, faults=(), law=None, on_tick=None, target=None, **kw):
    law = law or LawOptions()
    cfg = config.with_gains(config.load(name), law.gains)
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    for f in faults:
        rig.sim.inject(f)
    d = design(cfg, torque_shaping=law.torque_shaping)
    opts = SlewOptions(target=cfg.controller.slew_angle if target is None else target,
                       realtime=False, record_dir=None if tmp_path is None else tmp_path / "run",
                       record_root=None, law=law, on_tick=on_tick, install_signals=False, **kw)
    loop = SlewLoop(rig, d, opts)
    return loop, loop.run(), rig


def _ends_safe(result, rig):
    run = load(result.record_dir)
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    assert not rig.amplifier.enabled and rig.sim.outputs.armature_v == 0.0
    assert run.meta["exit_status"] == result.exit_status
    return run


def test_time_varying_slew_lands_on_target_and_is_recorded(tmp_path):
    # Table 2's design (--gains table2), the schedule's own case: its constant loop leaves the beam
    # undamped (the default law's strain gains end this slew 0.24° off: docs/reproduction.md).
    loop, r, rig = _run("steel-beam", tmp_path, law=LawOptions(time_varying=True, gains="table2"))
    assert r.exit_code == 0 and r.exit_status == "ok"
    assert abs(r.summary["final_error_deg"]) < 0.2
    run = _ends_safe(r, rig)
    for col in ("t_s", "angle_rad", "target_rad", "strain_0", "strain_1", "strain_2", "command_v",
                "amp_enabled"):
        assert col in run.columns
    assert np.all(np.diff(run["t_s"]) > 0)
    assert run.meta["gains"]["time_varying"] is True and run.meta["rig"]["name"] == "steel-beam"
    # The recorded angle is what the pot reports; the simulated rig's truth agrees within the
    # chain's noise.
    assert rig.sim.truth().theta == pytest.approx(run["angle_rad"][-1], abs=math.radians(0.05))
    names = [e["name"] for e in run.events]
    assert names.index("armed") < names.index("safe")


@pytest.mark.parametrize("fault,interlock", [
    (Fault(kind="limit_trip", at=0.6, switch="high"), "limit_switch"),
    (Fault(kind="open_bridge", at=0.6, channel=1), "open_bridge"),
    (Fault(kind="stale", at=0.6, count=1), "stale_sample"),
    (Fault(kind="drop", at=0.6, count=3), "dropped_samples"),
    (Fault(kind="disconnect", at=0.6), "disconnect"),
    (Fault(kind="amp_fault", at=0.6), "device_fault"),
])
def test_each_fault_trips_its_interlock_and_ends_at_0v(tmp_path, fault, interlock):
    # Bias removal off: its 0.5-s window would move the armed run's clock off the fault's sim time.
    loop, r, rig = _run("steel-beam", tmp_path, faults=[fault], bias_removal=False)
    assert r.exit_code == 3 and r.exit_status == interlock
    assert r.summary["interlocks"] == [interlock]
    if interlock != "disconnect":
        run = _ends_safe(r, rig)
        trips = [e for e in run.events if e["name"] == "interlock"]
        assert trips and trips[0]["interlock"] == interlock
        assert 0.5 < trips[0]["t_s"] < 0.7
    else:
        assert not rig.amplifier.enabled


def test_limit_switch_at_its_angle_stops_a_slew_past_it(tmp_path):
    cfg = config.load("steel-beam")
    # Aim inside the soft limits but past a (moved) limit switch: the switch must stop it.
    low, high = cfg.limits.limit_switch_angle
    cfg2 = cfg.replace(limits={"limit_switch_angle": [low, math.radians(56.0)],
                               "soft_angle": [cfg.limits.soft_angle[0], math.radians(55.5)]})
    rig = build_rig(cfg2, sim_options=_clean_sim(cfg2))
    opts = SlewOptions(target=math.radians(55.0), realtime=False, record_dir=tmp_path / "run",
                       record_root=None, install_signals=False, law=LawOptions(gains="paper"),
                       duration=4.0)
    r = SlewLoop(rig, design(cfg2), opts).run()
    # Either the switch or the soft limit catches the overshoot; the rig ends safe either way.
    assert r.exit_code in (0, 3)
    _ends_safe(r, rig)


def test_target_outside_soft_limits_is_refused_before_arming(tmp_path):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    opts = SlewOptions(target=math.radians(80), realtime=False, record_dir=tmp_path / "run",
                       record_root=None, install_signals=False)
    with pytest.raises(BadInput, match="outside the soft limits"):
        SlewLoop(rig, design(cfg), opts).run()
    assert not rig.amplifier.enabled and rig.sim.outputs.armature_v == 0.0
    assert not (tmp_path / "run").exists()          # refused before a recording was started


def test_an_exception_in_the_control_law_stops_at_0v(tmp_path):
    def hook(loop, tick):
        if tick == 400:
            def boom(t, e):
                raise ZeroDivisionError("injected")
            loop.law.step = boom
    loop, r, rig = _run("steel-beam", tmp_path, on_tick=hook)
    assert r.exit_code == 3 and r.exit_status == "control_exception"
    run = _ends_safe(r, rig)
    assert "injected" in [e for e in run.events if e["name"] == "interlock"][0]["detail"]


def test_a_stalled_loop_trips_the_device_watchdog(tmp_path):
    # The loop stops writing for longer than wiring.watchdog: the device zeroes its outputs and
    # says so.
    def hook(loop, tick):
        if tick == 300:
            real = loop.rig._write
            loop.rig._write = lambda *a: None                     # writes stop reaching the device
            loop._restore_write = real
        if tick == 400:
            loop.rig._write = loop._restore_write
    loop, r, rig = _run("steel-beam", tmp_path, on_tick=hook)
    assert r.exit_status == "device_watchdog" and r.exit_code == 3
    _ends_safe(r, rig)


def test_soft_limit_interlock(tmp_path):
    cfg = config.load("steel-beam")
    # Soft limit just above the start: any motion towards the target leaves it.
    cfg2 = cfg.replace(limits={"soft_angle": [math.radians(-10), math.radians(50)]})
    rig = build_rig(cfg2, sim_options=_clean_sim(cfg2))
    rig.sim.fixture.set_state(theta=0.0)
    opts = SlewOptions(target=math.radians(49.9), realtime=False, record_dir=tmp_path / "run",
                       record_root=None, install_signals=False, law=LawOptions(gains="paper"))
    r = SlewLoop(rig, design(cfg2), opts).run()
    assert r.exit_status in ("soft_limit", "ok")
    _ends_safe(r, rig)


def _slew_process(tmp_path, *extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # a loaded CI machine must not trip the loop watchdog before the signal (the rig's name and its
    # run directories' are steel-beam's)
    rig = loose_rig_file(tmp_path)
    return subprocess.Popen([sys.executable, "-m", "labrig.cli", "slew", "--rig", str(rig),
                             "--duration", "8", "--record", str(tmp_path), "--json", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=tmp_path)


def _wait_armed(tmp_path, timeout=60.0, proc=None):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        for d in tmp_path.glob("*-steel-beam"):
            ev = d / "events.jsonl"
            if ev.exists() and '"armed"' in ev.read_text():
                return d
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"the slew ended before arming (exit {proc.returncode}): "
                                 f"{err.strip()[-500:]}")
        time.sleep(0.05)
    raise AssertionError("the slew never armed")


@pytest.mark.parametrize("sig,times", [(signal.SIGINT, 1), (signal.SIGINT, 2), (signal.SIGTERM, 1),
                                       (signal.SIGHUP, 1), (signal.SIGQUIT, 1)])
def test_signals_stop_through_safe_with_exit_130(tmp_path, sig, times):
    p = _slew_process(tmp_path)
    run_dir = _wait_armed(tmp_path, proc=p)
    time.sleep(0.8)
    for _ in range(times):
        p.send_signal(sig)
        time.sleep(0.002)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    res = json.loads(out)
    expect = "interrupted" if sig == signal.SIGINT else "terminated"
    assert res["exit_status"] == expect and res["interlocks"] == [expect]
    run = load(run_dir)
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    assert run.meta["exit_status"] == expect and run.meta["exit_code"] == 130
    if sig == signal.SIGINT and times == 1:
        ramp = run["phase"] == 4                     # the controlled-stop ramp
        assert 0 < ramp.sum() <= 50                  # within 50 ms at 1 kHz
        assert abs(run["command_v"][ramp][-1]) < 1e-9 or abs(run["command_v"][ramp]).min() < 1.0


def test_kill_9_during_a_realtime_run_leaves_a_readable_recording(tmp_path):
    p = _slew_process(tmp_path)
    run_dir = _wait_armed(tmp_path, proc=p)
    time.sleep(1.5)
    killed_at = time.time()
    p.kill()
    p.communicate(timeout=30)
    run = load(run_dir)
    assert run.meta["exit_status"] == "incomplete"
    t = run["t_s"]
    assert np.all(np.diff(t) > 0)
    # Everything up to the last 0.25 s of the run is there (wall_s: the wall clock of each tick).
    assert run["wall_s"][0] >= 0 and killed_at - run["wall_s"][-1] <= 0.25


def test_loop_watchdog_trips_on_consecutive_overruns(tmp_path):
    def hook(loop, tick):
        if tick >= 200:
            time.sleep(0.003)                       # every tick now takes three periods
    cfg = loose(config.load("steel-beam"))    # the rule on its own (no time bound to meet first)
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_dir=tmp_path / "run",
                       record_root=None, install_signals=False, on_tick=hook, overrun_limit=5,
                       duration=1.0)
    r = SlewLoop(rig, design(cfg), opts).run()
    assert r.exit_status == "loop_watchdog" and r.exit_code == 3
    assert r.summary["loop"]["overruns"] >= 5
    _ends_safe(r, rig)


def _stall_run(tmp_path, **kw):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_dir=tmp_path / "run",
                       record_root=None, install_signals=False, duration=1.0, **kw)
    loop = SlewLoop(rig, design(cfg), opts)
    return loop, loop.run(), rig, cfg


@pytest.mark.parametrize("where", ["in the tick", "in the wait"])
def test_a_stall_longer_than_the_loop_watchdog_stops_at_0v_whatever_the_ticks_counted(
        tmp_path, monkeypatch, where):
    # One stall of 0.15 s, longer than wiring.loop_watchdog (20 ms) and than the device's watchdog:
    # the consecutive-overrun rule is off (the default); in the tick, the stall comes after the
    # tick was found on time (it is not counted late); in the wait, the tick starts late.
    stalled = {}

    def hook(loop, tick):
        if tick == 300 and where == "in the tick":
            stalled["at"] = loop.clock.now()
            time.sleep(0.15)

    if where == "in the wait":
        from labrig.loop import WallClock

        real_wait = WallClock.wait_until

        def wait_until(self, deadline):
            stalled["waits"] = stalled.get("waits", 0) + 1
            if stalled["waits"] == 301:            # tick 300's wait (one wait a tick, from tick 0)
                stalled["at"] = time.monotonic()
                time.sleep(0.15)
            real_wait(self, deadline)
        monkeypatch.setattr(WallClock, "wait_until", wait_until)
    loop, r, rig, cfg = _stall_run(tmp_path, on_tick=hook)
    assert cfg.wiring.loop_watchdog == 0.02 and loop.supervisor.overrun_limit is None
    assert r.exit_status == "loop_watchdog" and r.exit_code == 3
    run = _ends_safe(r, rig)
    trip = [e for e in run.events if e["name"] == "interlock"][0]
    assert trip["interlock"] == "loop_watchdog" and "unrefreshed for" in trip["detail"]
    gap_ms = float(trip["detail"].split("unrefreshed for ")[1].split(" ms")[0])
    assert 150.0 <= gap_ms < 1000.0
    assert trip["t_s"] == pytest.approx(0.3, abs=0.0015)      # the tick of the stall, not later
    assert "at" in stalled
    # Nothing was written after the stall but the stop: the last armed command precedes it.
    assert np.all(run["t_s"][run["amp_enabled"]] < 0.3)


def test_the_loop_watchdog_must_act_before_the_devices(tmp_path):
    from labrig.errors import ConfigError

    text = ((config.RIGS_DIR / "steel-beam.yaml").read_text()
            + "wiring:\n  watchdog: 0.05\n  loop_watchdog: 0.05\n")
    with pytest.raises(ConfigError,
                       match=r"wiring.loop_watchdog.*must be shorter than wiring.watchdog"):
        config.loads(text, "x.yaml")


def test_a_run_that_falls_behind_real_time_does_not_call_itself_real_time(tmp_path):
    # Every tick 1.5 periods of work: the grid re-anchors after each late tick, so 1 s of run
    # takes ~1.5 s of wall time; the summary says so, and the text does not claim real time.
    from labrig.report.slew import format_slew

    def hook(loop, tick):
        if tick >= 1:
            time.sleep(0.0015)
    loop, r, rig, cfg = _stall_run(tmp_path, on_tick=hook)
    lp = r.summary["loop"]
    assert lp["paced_by"] == "host" and lp["run_s"] == pytest.approx(1.0, abs=1e-9)
    assert lp["wall_s"] > 1.3 and lp["behind_s"] > 0.3 and lp["kept_real_time"] is False
    text = format_slew(r)
    assert "FELL BEHIND real time" in text and "(real time" not in text
    # A run without the extra work: whatever this machine's stalls made of it, the label follows
    # the figures (kept real time exactly when it fell behind by no more than the slack).
    _, calm, _, _ = _stall_run(tmp_path / "calm")
    c = calm.summary["loop"]
    assert c["wall_s"] >= c["run_s"] - 0.002 and c["wall_s"] < lp["wall_s"]
    assert c["kept_real_time"] == (c["behind_s"] <= max(0.01, 0.01 * c["run_s"]))


def test_hardware_without_a_calibration_refuses_to_arm(tmp_path):
    # A rig that is not a simulated one (rig.simulated False: a hardware backend) must not arm on
    # nominal constants.
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    sim = rig.sim
    rig.sim, rig.simulated = None, False
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       calibration=None)
    with pytest.raises(BadInput, match="no valid calibration"):
        SlewLoop(rig, design(cfg), opts).run()
    assert not rig.amplifier.enabled and sim.outputs.armature_v == 0.0


def test_a_signal_during_preflight_never_arms(tmp_path):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False)
    loop = SlewLoop(rig, design(cfg), opts)
    loop.stop_request = "term"          # as if SIGTERM arrived while preflight was reading
    r = loop.run()
    assert r.exit_code == 130 and r.exit_status == "terminated"
    run = load(r.record_dir)
    assert "armed" not in [e["name"] for e in run.events]
    assert not run["amp_enabled"].any() and run["command_v"][-1] == 0.0


class _WakeSink:
    """A live sink that, like labrig.live.LiveStream, takes the loop's next wake-up instant."""

    def __init__(self):
        self.next_wake = math.inf
        self.seen = []

    def put_nowait(self, row):
        self.seen.append((row["tick"], self.next_wake, row["overrun"]))


def test_a_realtime_loop_tells_the_live_sink_when_it_next_wakes(tmp_path):
    """next_wake is the next deadline less the spin window: on the loop's deadline grid (one period
    apart while no tick overruns), and back to +inf once the run is over."""
    cfg = loose(config.load("steel-beam"))
    sink = _WakeSink()
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_root=None,
                       install_signals=False, stream=sink, duration=0.3, overrun_limit=10**9,
                       spin_s=2e-4)
    r = SlewLoop(build_rig(cfg, sim_options=_clean_sim(cfg)), design(cfg), opts).run()
    assert r.exit_code == 0
    ticks = [(t, w, o) for t, w, o in sink.seen if t < 300]
    assert len(ticks) == 300 and all(math.isfinite(w) for _, w, _ in ticks)
    for (_, w0, _), (_, w1, over) in zip(ticks, ticks[1:]):
        if not over:                                   # a late tick re-anchors the grid
            assert w1 - w0 == pytest.approx(1e-3, abs=1e-9)
    assert sink.next_wake == math.inf


def test_virtual_time_leaves_the_sink_ungated_and_spin_must_be_sane(tmp_path):
    cfg = config.load("steel-beam")
    sink = _WakeSink()
    _run(tmp_path=None, stream=sink, duration=0.05)
    assert sink.seen and all(w == math.inf for _, w, _ in sink.seen)
    for bad in (-1e-4, math.nan, math.inf):
        with pytest.raises(BadInput):
            SlewLoop(build_rig(cfg), design(cfg), SlewOptions(target=0.1, spin_s=bad))


def test_the_loop_thread_cpu_per_tick_counts_its_work_and_not_its_wait():
    """work_cpu: the loop thread's CPU from a tick's start to the next wait (here an idle() that
    burns 0.3 ms of CPU), not the spin before the deadline (a full-period spin would count 1 ms)."""
    cfg = loose(config.load("steel-beam"))
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    idle = rig.daq.idle

    def burning_idle():
        idle()
        c0 = time.thread_time()
        while time.thread_time() - c0 < 3e-4:
            pass

    rig.daq.idle = burning_idle
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_root=None,
                       install_signals=False, duration=0.3, overrun_limit=10**9, spin_s=1e-3)
    loop = SlewLoop(rig, design(cfg), opts)
    r = loop.run()
    assert r.exit_code == 0
    work = np.asarray(loop.timing["work_cpu"]) * 1e6
    assert work.size == 299             # every tick but the last, which has no next wait
    assert np.percentile(work, 50) >= 300.0
    assert np.percentile(work, 50) < 900.0
    lp = r.summary["loop"]
    assert lp["work_cpu_us"]["p50"] == pytest.approx(np.percentile(work, 50))
    assert lp["cpu_bound_ticks"] == int(np.count_nonzero(work > 1000.0))


class _DeviceClock:
    """Stand-ins for a DAQ that streams on its own clock: when its next sample is due, and how many
    samples it had waiting (what SerialDAQ reports)."""

    def __init__(self, due, waiting=0):
        self.due, self.waiting, self.calls = due, waiting, []

    def next_sample_time(self):
        return self.due

    def discard_buffered(self):
        self.calls.append("discard")
        return self.waiting

    def skip_to_newest(self):
        self.calls.append("skip")
        return max(0, self.waiting - 1)


def _loop_with(monkeypatch, dev, **opts):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))
    for name in ("next_sample_time", "discard_buffered", "skip_to_newest"):
        monkeypatch.setattr(rig.daq, name, getattr(dev, name))
    o = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_root=None,
                    install_signals=False, **opts)
    return SlewLoop(rig, design(cfg), o)


def test_deadlines_go_onto_the_devices_sample_grid(monkeypatch):
    dev = _DeviceClock(due=10.0)
    loop = _loop_with(monkeypatch, dev, sample_margin_s=2.5e-4)
    # the margin after the next instant, also when that is already past: the sample due then is
    # unread, and a deadline a period later would leave the loop one sample behind for good
    assert loop._on_device_grid(9.9990) == pytest.approx(10.00025, abs=1e-12)
    assert loop._on_device_grid(10.0003) == pytest.approx(10.00025, abs=1e-12)
    assert loop._on_device_grid(10.0123) == pytest.approx(10.00025, abs=1e-12)
    # a next instant more than two periods ahead is not a clock to wait for (a bad stamp would hold
    # the armed loop that long): a period after now
    assert loop._on_device_grid(9.9979) == pytest.approx(9.9989, abs=1e-12)
    assert loop._on_device_grid(10.0 - 3000.0) == pytest.approx(10.0 - 3000.0 + 0.001, abs=1e-9)
    dev.due = None                              # no device clock: a period after now, as before
    assert loop._on_device_grid(5.0) == pytest.approx(5.001, abs=1e-12)


def test_a_device_whose_frames_come_late_gets_its_deadlines_that_late(monkeypatch):
    dev = _DeviceClock(due=10.0)
    loop = _loop_with(monkeypatch, dev, sample_margin_s=2.5e-4)
    loop.arrival_lag_s = 6e-4           # preflight: frames in hand 0.6 ms after their instants
    assert loop._on_device_grid(9.9995) == pytest.approx(10.0007, abs=1e-12)
    loop.arrival_lag_s = 5e-3           # later than the period: capped, the read waits anyway
    assert loop._on_device_grid(9.9995) == pytest.approx(10.0008, abs=1e-12)


def test_preflight_measures_when_samples_arrive(tmp_path):
    # The lock-step sim: a sample is there at its instant. The lag is preflight's measurement,
    # before arming, so a 50-ms armed run shows it as well as the whole default slew did.
    _, r, _ = _run("steel-beam", tmp_path, duration=0.05)
    assert r.summary["loop"]["arrival_lag_us"] == 0.0


def test_arming_flushes_what_arrived_and_an_overrun_skips_to_the_newest_sample(monkeypatch):
    dev = _DeviceClock(due=None, waiting=7)
    loop = _loop_with(monkeypatch, dev)
    loop._first_deadline()
    assert dev.calls == ["discard"]
    assert [e for e in loop.events if e["name"] == "buffer_flushed"][0]["samples"] == 7
    dev.due = 20.0
    assert loop._realign(20.0004) == pytest.approx(20.00025, abs=1e-12)
    assert dev.calls == ["discard", "skip"] and loop.skipped_samples == 6


def test_a_device_sampling_at_another_rate_than_the_loop_is_refused(monkeypatch, tmp_path):
    cfg = config.load("steel-beam")
    rig = build_rig(cfg, sim_options=_clean_sim(cfg))        # its sample clock: 1000 Hz
    opts = SlewOptions(target=cfg.controller.slew_angle, realtime=False, rate_hz=500.0,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False)
    with pytest.raises(BadInput,
                       match="the device samples at 1000 Hz, the loop would run at 500 Hz"):
        SlewLoop(rig, design(cfg), opts).run()
    assert not rig.amplifier.enabled and rig.sim.outputs.armature_v == 0.0


def test_rt_throttling_is_read_from_the_kernel_and_warned_about_with_the_whole_period_spin(
        tmp_path, monkeypatch):
    from labrig.loop import realtime as loop_mod
    from labrig.ostime import rt_throttle

    (tmp_path / "sched_rt_runtime_us").write_text("950000\n")
    (tmp_path / "sched_rt_period_us").write_text("1000000\n")
    assert rt_throttle(str(tmp_path)) == (950000, 1000000)
    (tmp_path / "sched_rt_runtime_us").write_text("-1\n")         # throttling off
    assert rt_throttle(str(tmp_path)) is None
    assert rt_throttle(str(tmp_path / "missing")) is None

    cfg = config.load("steel-beam")
    monkeypatch.setattr(loop_mod, "set_rt_priority", lambda: None)
    monkeypatch.setattr(loop_mod, "rt_throttle", lambda: (950000, 1000000))
    for spin, warned in ((None, True), (2e-4, False)):
        opts = SlewOptions(target=cfg.controller.slew_angle, realtime=True, record_root=None,
                           install_signals=False, rt_priority=True, spin_s=spin)
        lp = SlewLoop(build_rig(cfg, sim_options=_clean_sim(cfg)), design(cfg), opts)
        lp._realtime_setup()
        throttled = "RT throttling (sched_rt_runtime_us 950000 of 1000000)"
        assert any(throttled in w for w in lp.warnings) == warned


def test_a_run_pinned_to_a_cpu_leaves_the_process_as_it_found_it():
    """--cpu pins the loop for the run only: a process that runs more than one slew (a test
    session, a sweep's worker) and the children it starts after must not stay on one CPU."""
    before = os.sched_getaffinity(0)
    cpu = min(before)
    loop, result, _ = _run(duration=0.05, cpu=cpu)
    assert any(e["name"] == "cpu_affinity" for e in loop.events)
    assert os.sched_getaffinity(0) == before
