"""The simulated rig as a device in its own process (``--backend emulator``), driven through the
serial backend exactly as hardware would be: the protocol, the device's behaviour over the wire,
a closed-loop slew, and that the child never outlives its host.

These run in real time (a child process on a pty), so each is kept to a second or two."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
import tty

import numpy as np
import pytest
from wait_helpers import alive, end_by_signal

from drivers.daq import DeviceStatus
from drivers.faults import DAQFault, DeviceFault, ReadTimeout
from drivers.serial import frames
from labrig import config
from labrig.rig import build_rig
from labrig.sim import emulator
from labrig.sim.daq import RigSim
from labrig.sim.emulator import placement

from rig_helpers import loose_rig_file


@pytest.fixture
def emulated():
    rigs = []

    def make(name="steel-beam", **kw):
        _, cpus = placement(None)
        rig = build_rig(name, "emulator", realtime=True, sample_rate=1000.0, device_cpus=cpus, **kw)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        if rig.daq.is_open:
            rig.daq.close()
        rig.release()


def test_the_device_reports_the_rig_files_channels_and_clock(emulated):
    rig = emulated("solar-panel")
    cfg = rig.cfg
    with rig:
        info = rig.daq.info
        sim = RigSim(cfg)           # what the in-process sim says the device has
        assert (info.n_ai, info.n_ao, info.sample_rate_hz, info.watchdog_s) == (
            sim.n_ai, sim.n_ao, 1000.0, cfg.wiring.watchdog)
        assert info.n_do >= 1 + max(cfg.wiring.enable_bit, cfg.wiring.brake_bit)


def test_samples_over_the_wire_are_the_in_process_sims_bit_for_bit(emulated):
    # At rest (amplifier disabled, brake engaged) the mechanics do not move, so what differs
    # between the two is only how the samples travel: the volts (noise, drift, quantisation from
    # the same seed) must be the same numbers, the stamps exactly one period apart.
    rig = emulated("solar-panel", seed=7)
    with rig:
        got = []
        for _ in range(60):
            rig.command(0.0)
            got.append(rig.read(0.05))
        now = time.monotonic()      # before building the reference (~1 s on a loaded machine)
    ref = RigSim(rig.cfg, seed=7)
    with ref:
        want = []
        for _ in range(60):
            ref.write([0.0], 0)
            want.append(ref.read(1.0))
    assert [s.seq for s in got] == list(range(60))
    assert np.array_equal(np.array([s.ai for s in got]), np.array([s.ai for s in want]))
    assert [s.di for s in got] == [s.di for s in want] and not any(s.status for s in got)
    assert np.allclose(np.diff([s.t for s in got]), 1e-3, rtol=0, atol=1e-9)
    # Stamped on the host's monotonic clock, through the offset taken at open.
    assert abs(got[-1].t - now) < 0.5


def test_the_device_watchdog_trips_over_the_wire_when_commands_stop(emulated):
    rig = emulated("steel-beam")
    wd = rig.cfg.wiring.watchdog
    with rig:
        rig.command(0.0)
        t0 = time.monotonic()
        with pytest.raises(DeviceFault) as ei:
            for _ in range(int(10 * wd * 1000)):
                rig.read(0.05)                        # reads only: no keep-alive
        waited = time.monotonic() - t0
    assert int(ei.value.status) & int(DeviceStatus.WATCHDOG_TRIPPED)
    assert wd <= waited < wd + 0.5


def test_garbage_from_the_host_is_ignored_and_the_stream_goes_on(emulated):
    rig = emulated("steel-beam")
    with rig:
        rig.command(0.0)
        rig.read(0.05)
        os.write(rig.daq._fd, b"\xa5\x5a\x03\x0cnot a command at all" + bytes(range(40)))
        seqs = []
        for _ in range(30):
            rig.command(0.0)
            seqs.append(rig.read(0.05).seq)
    assert seqs == list(range(seqs[0], seqs[0] + 30))     # no sample lost, no fault
    dev = rig._device               # release() lets go of it
    rig.release()
    line = dev.stderr_tail.splitlines()[-1]
    ignored = int(line.split(" ignored")[0].split()[-1])
    assert ignored >= 1, line
    assert dev.proc.stdout.closed and dev.proc.stderr.closed


def test_the_device_runs_in_a_session_of_its_own(emulated):
    # A terminal's Ctrl-C goes to its foreground process group: it must reach the host (whose soft
    # stop still talks to the device), not the device.
    rig = emulated("steel-beam")
    pid = rig._device.proc.pid
    assert os.getsid(pid) != os.getsid(0)
    assert os.getpgid(pid) != os.getpgid(0)


def test_stop_and_start_during_an_injected_disconnect_leave_the_device_serving(emulated):
    cfg = config.load("steel-beam")
    sim = {**cfg.sim, "faults": [{"kind": "disconnect", "at": 0.2, "duration": 10.0}]}
    rig = emulated("steel-beam", sim_options=sim)
    dev = rig._device
    rig.daq.open()
    with pytest.raises(ReadTimeout):
        for _ in range(2000):                 # 0.2 s of samples, then the link goes down
            rig.command(0.0)
            rig.read(0.05)
    rig.daq.close()                           # STOP: the sim's zero write fails on the downed link
    failed = None
    try:
        rig.daq.open()                        # STOP, HELLO (answered), START (the link still down)
    except DAQFault as e:                     # the child gone: no INFO
        failed = e
    assert dev.proc.poll() is None, dev.proc.stderr.read().decode()
    assert failed is None and rig.daq.info.name == "labrig emulator"
    rig.daq.close()
    rig.release()
    assert "Traceback" not in dev.stderr_tail and "frames sent" in dev.stderr_tail, dev.stderr_tail


def _link(kind: str) -> tuple[int, int]:
    """(device end, host end), non-blocking: a raw pty as the emulator's, or a 4-KB pipe."""
    if kind == "pty":
        dev, host = os.openpty()
        tty.setraw(host)
    else:
        host, dev = os.pipe()
        fcntl.fcntl(dev, fcntl.F_SETPIPE_SZ, 4096)
    os.set_blocking(dev, False)
    os.set_blocking(host, False)
    return dev, host


@pytest.mark.parametrize("kind", ["pty", "pipe"])
def test_the_transmit_fifo_loses_whole_frames_and_never_tears_one(kind):
    # A host that stops reading: the fd takes part of a frame (a pty does; a pipe takes a small
    # write whole or not at all), and the FIFO overflows. What arrives must parse, in order.
    dev, host = _link(kind)
    try:
        fifo = emulator._TxFifo(dev, limit=2048)
        n = 500
        for k in range(n):
            fifo.send(frames.sample(k, k * 1e-3, 0, 0, [0.1 * k, -1.0, 2.5]))
        assert fifo.dropped > 0 and fifo.queued <= 2048 + 100
        begun = fifo._head > 0           # the fd took part of a frame: the case that tore frames
        parser, got = _drain(fifo, host)
        seqs = []
        for kind_, payload in got:
            assert kind_ == frames.SAMPLE
            seq, t, _, _, ai = frames.parse_sample(payload)
            assert (t, ai) == (seq * 1e-3, (0.1 * seq, -1.0, 2.5))
            seqs.append(seq)
        assert parser.buffered == 0 and parser.errors == 0
        assert seqs == sorted(set(seqs)) and seqs[0] == 0 and seqs[-1] == n - 1
        assert len(seqs) + fifo.dropped == n and fifo.sent == len(seqs)
        assert begun or kind == "pipe"   # a pipe takes a write of <= PIPE_BUF whole or not at all
    finally:
        os.close(dev)
        os.close(host)


def _drain(fifo, host: int):
    """Read the host end while the FIFO flushes, until both are empty; (parser, frames). A
    FrameError (a torn frame) fails the calling test."""
    parser, got = frames.FrameParser(), []
    while True:
        fifo.flush()
        try:
            data = os.read(host, 65536)
        except BlockingIOError:
            data = b""
        if not data and not fifo.queued:
            return parser, got
        parser.feed(data)
        while (fr := parser.next()) is not None:
            got.append(fr)


@pytest.mark.parametrize("kind", ["pty"])
def test_a_new_stream_never_follows_frames_of_the_old_one(kind):
    # A host that stopped reading, then sends STOP and START: the frames of the old stream still
    # queued are dropped (a frame begun on the wire is finished), so nothing of it arrives after
    # the new stream's first sample (its seq would go backwards on the host).
    dev, host = _link(kind)
    try:
        fifo = emulator._TxFifo(dev, limit=1 << 20)
        for k in range(2000):
            fifo.send(frames.sample(5000 + k, k * 1e-3, 0, 0, [1.0, 2.0, 3.0]))
        assert fifo.queued > 0
        begun = 1 if fifo._head else 0
        waiting, on_the_wire = len(fifo._q) - begun, fifo.sent
        assert fifo.discard_waiting() == waiting and len(fifo._q) == begun
        fifo.send(frames.sample(0, 0.0, 0, 0, [1.0, 2.0, 3.0]))     # the new stream's first
        parser, got = _drain(fifo, host)
        seqs = [frames.parse_sample(payload)[0] for _, payload in got]
        assert parser.errors == 0 and seqs[-1] == 0 and all(s >= 5000 for s in seqs[:-1])
        assert len(seqs) - 1 == on_the_wire + begun < 2000     # the waiting ones never came
    finally:
        os.close(dev)
        os.close(host)


def test_an_interrupted_start_up_ends_the_child_and_closes_its_fds(monkeypatch):
    started = []

    def interrupted(proc):
        started.append(proc)
        raise KeyboardInterrupt

    monkeypatch.setattr(emulator, "_ready_line", interrupted)
    fds = set(os.listdir("/proc/self/fd"))
    with pytest.raises(KeyboardInterrupt):
        emulator.spawn(config.load("steel-beam"))
    (proc,) = started
    assert proc.poll() is not None and proc.stdout.closed and proc.stderr.closed
    assert set(os.listdir("/proc/self/fd")) <= fds


def test_the_device_watches_for_its_parents_death_while_streaming():
    # PR_SET_PDEATHSIG is the first line; the pid check is the second (it stops serving when the
    # pid it was given is no longer the parent), also while the stream runs.
    cfg = config.load("steel-beam")
    sim = RigSim(cfg, realtime=True, options={**cfg.sim, "sample_rate": 1000.0})
    dev, host = _link("pty")
    try:
        emu = emulator.DeviceEmulator(sim, dev, parent=-1)
        os.write(host, frames.frame(frames.START))
        t0 = time.monotonic()
        emu.serve(until=t0 + 10.0)
        took = time.monotonic() - t0
    finally:
        os.close(dev)
        os.close(host)
    # Streaming all along (no CMD: the watchdog is unarmed), ended at the first check: after
    # PARENT_CHECK_PERIODS periods of 1 ms, not at ``until``.
    assert emu.streaming and emu.sent > 0
    assert emulator.PARENT_CHECK_PERIODS * 1e-3 * 0.9 < took < 5.0


def test_a_closed_loop_slew_through_the_emulator_reaches_the_target(emulated, tmp_path):
    from labrig.control import design
    from labrig.control.law import LawOptions
    from labrig.loop import SlewLoop, SlewOptions
    from labrig.record import load

    rig = emulated("steel-beam")
    cfg = rig.cfg
    loop_cpu, _ = placement(None)
    # Table 2's design: the steel beam's default law (strain weight raised) overshoots 2.7° and
    # is still swinging ±0.7° at 3 s; this test is of the link, so it runs the well-damped angle.
    opts = SlewOptions(target=cfg.controller.slew_angle, duration=3.0, realtime=True,
                       record_dir=tmp_path / "run", record_root=None, install_signals=False,
                       cpu=loop_cpu, law=LawOptions(gains="table2"))
    r = SlewLoop(rig, design(config.with_gains(cfg, "table2")), opts).run()
    # On a loaded machine the device can fall behind (its samples too old: stale_sample; a gap
    # between commands: the loop watchdog) or the host can stall past the device's watchdog:
    # safety stops, which must still end at 0 V; anything else is a failure.
    assert r.exit_status in ("ok", "loop_watchdog", "device_watchdog",
                             "stale_sample"), r.exit_status
    run = load(r.record_dir)
    assert run.meta["backend"] == "emulator"
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    if r.exit_status == "ok":
        assert abs(r.summary["final_angle_deg"] - np.degrees(cfg.controller.slew_angle)) < 0.2


def test_the_emulator_dies_with_its_host():
    code = ("import os, sys; from labrig.rig import build_rig; "
            "rig = build_rig('steel-beam', 'emulator', realtime=True); "
            "print(rig._device.proc.pid, flush=True); os._exit(0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 5.0
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not alive(pid)


def test_sigterm_mid_slew_on_the_emulator_exits_130_with_0_v_recorded(tmp_path):
    from labrig.record import load

    # A loaded machine's stalls must not end the run first: the watchdogs loosened (the test is the
    # signal's), in a copy of the rig file that keeps its name.
    rig = loose_rig_file(tmp_path / "rig")
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "slew", "--rig", str(rig),
                             "--backend", "emulator", "--duration", "20", "--record", str(tmp_path),
                             "--json", "--rerun", "off"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30

    def armed() -> bool:
        return any('"armed"' in p.read_text() for p in tmp_path.glob("*-steel-beam/events.jsonl"))

    while not armed() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    assert proc.poll() is None, proc.communicate()
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                              text=True).stdout.split()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    doc = json.loads(out)
    assert doc["exit_status"] == "terminated"
    run = load(doc["record_dir"])
    assert run["command_v"][-1] == 0.0 and not run["amp_enabled"][-1]
    assert children and not any(alive(int(pid)) for pid in children)


@pytest.mark.parametrize("argv, needle", [
    (["--backend", "emulator", "--virtual"], "--virtual needs the in-process simulated rig"),
    (["--backend", "serial"], "the serial backend needs a port"),
    (["--backend", "serial", "--port", "/dev/no-such-tty"],
     "--port /dev/no-such-tty: no such device"),
    (["--port", "/dev/ttyS0"], "--port is for --backend serial"),
    (["--backend", "serial", "--port", "/dev/null"],
     "--port /dev/null: not a serial port (not a terminal device)"),
])
def test_backend_arguments_are_checked_one_line_exit_2(argv, needle, capsys):
    from labrig.cli import main

    assert main(["slew", "--no-record", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_labrig_emulate_serves_a_pty_for_the_serial_backend_and_ctrl_c_ends_it():
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "emulate", "--rig", "steel-beam",
                             "--seed", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        port = line.split(" on ")[1].split(":")[0]
        assert port.startswith("/dev/pts/"), line
        rig = build_rig("steel-beam", "serial", port=port, realtime=True, sample_rate=1000.0)
        with rig:
            seqs = []
            for _ in range(20):
                rig.command(0.0)
                seqs.append(rig.read(0.05).seq)
        assert seqs == list(range(20)) and rig.daq.info.name == "labrig emulator"
    finally:
        out, err = end_by_signal(proc, signal.SIGINT, 10)
    assert proc.returncode == 130
    assert "frames sent" in err.strip().splitlines()[-1]


@pytest.mark.parametrize("argv, needle", [
    (["--rig", "no-such-rig"], "no such rig"),
    (["--spin", "-1"], "--spin must be milliseconds >= 0, got '-1'"),
])
def test_labrig_emulate_bad_input_is_one_line_exit_2(argv, needle):
    out = subprocess.run([sys.executable, "-m", "labrig.cli", "emulate", *argv],
                         capture_output=True, text=True, timeout=60)
    assert (out.returncode == 2 and needle in out.stderr
            and len(out.stderr.strip().splitlines()) == 1)


# ---- the device's identity and its fixture (FIXTURE frames) ----------------------------------

def test_the_device_names_the_rig_it_serves_and_says_it_is_an_emulator(emulated):
    rig = emulated("steel-beam")
    with rig:
        info = rig.daq.info
    assert (info.rig, info.emulated, info.version) == ("steel-beam", True, frames.VERSION)


def _quiet(cfg) -> dict:
    """The rig file's sim without noise, drift or quantization: every sample a function of the
    mechanics alone, so the emulator's and an in-process sim's can be compared to rounding."""
    return {**cfg.sim, "noise": [0.0], "drift": [0.0], "quantization": False}


def test_a_point_set_over_the_link_is_the_in_process_fixtures_point(emulated):
    # The emulator applies FIXTURE with the same Fixture.set_point as the in-process setter: a
    # clamped static point reads the same volts from both (backlash: the two approaches differ by
    # the half gap on the pot; loads and deflections on the gauges).
    cfg = config.load("steel-beam")
    rig = emulated("steel-beam", sim_options=_quiet(cfg), device_fixture=True)
    ref = RigSim(cfg, options=_quiet(cfg))
    points = [("angle", 0.3, 1), ("angle", 0.3, -1), ("rest", 0.0, 0), ("load", -0.6, 0),
              ("deflection", 0.012, 0), ("angle", -0.1, 1)]
    got, want = [], []
    with rig:            # the link first (nothing slow between its reads: its watchdog is 50 ms)
        for op, value, direction in points:
            first = rig.daq.fixture(op, value, direction)
            rig.command(0.0)
            s = rig.read(0.05)
            assert s.seq == first  # the first sample under the point, nothing older
            got.append(s.ai)
        rig.daq.fixture("release")
        rig.command(0.0)
        rig.read(0.05)
    with ref:
        for op, value, direction in points:
            ref.fixture.set_point(op, value, direction)
            ref.write([0.0], 0)
            want.append(ref.read(1.0).ai)
    got, want = np.array(got), np.array(want)
    assert np.allclose(got, want, rtol=0, atol=1e-9), got - want
    pot_gap = got[0, 0] - got[1, 0]                  # approached from below reads half a gap low
    c_p = cfg.sim["true_c_p"] * cfg.signal_chain.machine_unit
    assert pot_gap == pytest.approx(-c_p * cfg.sim["backlash"]["gap"], rel=1e-6)
    # The root gauge against the static cantilever's closed forms (Eq. 22): a tip load F strains it
    # h F ℓ / EI, a tip deflection δ 3 h δ / ℓ² (6 truth modes: within a few per mille).
    b, chain = cfg.beam, cfg.signal_chain
    per_strain = chain.strain_gain * cfg.sim["true_c_s"][0]
    assert got[3, 1] - got[2, 1] == pytest.approx(per_strain * b.h * -0.6 * b.length / b.EI,
                                                  rel=0.01)
    assert got[4, 1] - got[2, 1] == pytest.approx(per_strain * 3 * b.h * 0.012 / b.length**2,
                                                  rel=0.01)


def test_a_point_the_fixture_cannot_set_is_refused_in_the_ack(emulated):
    from drivers.faults import LinkProtocol

    rig = emulated("steel-beam", device_fixture=True)
    with rig:
        with pytest.raises(LinkProtocol,
                           match="refused the fixture angle nan .*must be a finite number"):
            rig.daq.fixture("angle", float("nan"), 1)
        rig.command(0.0)
        assert rig.read(0.05).status == 0            # the stream goes on


def test_keep_safe_holds_the_emulated_device_for_a_long_wait(emulated):
    # A person's pause, twenty watchdog times long: the device's own watchdog is the judge.
    rig = emulated("steel-beam")
    wd = rig.cfg.wiring.watchdog
    with rig:
        rig.command(0.0)
        rig.read(0.05)
        with rig.daq.keep_safe():
            time.sleep(20 * wd)
            t_end = time.monotonic()
        reads = []
        for _ in range(20):
            rig.command(0.0)
            reads.append(rig.read(0.05))
    assert not any(s.status for s in reads)          # no WATCHDOG_TRIPPED
    assert reads[0].t > t_end - 0.02                 # fresh: not a sample buffered during the wait
    assert [s.seq for s in reads] == list(range(reads[0].seq, reads[0].seq + 20))
