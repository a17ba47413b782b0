"""The DAQ contract, one suite run on every backend (as python-can's test/back2back_test.py runs
one suite on every bus): power-up and exit safety, validation, typed faults, the device watchdog.

Backends (the ``backend`` fixture, one harness each):

* ``fake``    the in-memory fake (tests/fake_daq.py): scripted samples, injected hook failures;
* ``sim``     the in-process simulated rig (``labrig.sim.RigSim``, virtual time);
* ``serial``  ``drivers.serial.SerialDAQ`` on a pty, the device being the emulator
              (``labrig.sim.emulator.DeviceEmulator``, a real-time RigSim) served from a thread,
              so that the test sees what the device puts out;
* ``can``     ``drivers.can.CanOpenDAQ`` on python-can's virtual bus, the device being the emulated
              CiA 401 node (``labrig.sim.can_node.CanOpenNode``) served from a thread;
* ``can-slcan`` the same DAQ on ``drivers.can.slcan.FastSlcanBus`` over a pty, the node on the
              adapter's side (``labrig.sim.slcan_device.SlcanDeviceBus``) in a thread: the path of
              a USB SLCAN adapter (the frames as Lawicel lines through the kernel's tty layer).

A harness arranges a situation (a sample with status bits, a gap, a repeat, a lost link, silence,
no keep-alive) the way its backend can; the tests assert the contract's answer, the same for all.
What a backend cannot do by its nature is a test parametrised over those that can, with the reason.
A new backend (CAN) is one more harness.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
import uuid

import can
import numpy as np
import pytest

from drivers.can import CanOpenDAQ, CanSettings
from drivers.can.slcan import FastSlcanBus
from drivers.daq import (
    DAQ,
    DeviceFault,
    DeviceStatus,
    Disconnected,
    DroppedSamples,
    NotOpen,
    ReadTimeout,
    Sample,
    SampleCheck,
    StaleSample,
)
from drivers.serial import SerialDAQ
from labrig import config
from labrig.sim import Fault, RigSim
from labrig.sim.can_node import CanOpenNode
from labrig.sim.emulator import DeviceEmulator, open_pty
from labrig.sim.slcan_device import SlcanDeviceBus

from fake_daq import FakeDAQ

WATCHDOG_S = 0.25   # the sim's and the emulator's: long enough for a loaded machine's hiccups
FAULT_TICKS = 500   # reads within which an arranged fault must show (a streaming device's
                    # samples already on their way come first)

_CFG: dict[str, config.RigConfig] = {}


def _rig() -> config.RigConfig:
    """steel-beam with a longer device watchdog (the contract does not fix its length)."""
    if "rig" not in _CFG:
        cfg = config.load("steel-beam")
        _CFG["rig"] = dataclasses.replace(
            cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=WATCHDOG_S))
    return _CFG["rig"]


# ---- the harnesses ---------------------------------------------------------------------------

class Harness:
    """One backend under test: ``daq`` (closed), what its device puts out, and the situations."""

    name = ""
    daq: DAQ

    def outputs(self) -> tuple[tuple[float, ...], int]:
        """(analog-output volts, digital-output word) the device applies now."""
        raise NotImplementedError

    def settled(self, want: tuple[tuple[float, ...], int]) -> tuple[tuple[float, ...], int]:
        """The outputs, once they are ``want`` (a device behind a link applies a write when it
        arrives) or after a second."""
        return self.outputs()

    def sample_ready(self) -> None:
        """Make the device's next sample available (a device with its own clock needs nothing)."""

    def status_fault(self) -> None:
        """From the next sample on, the device reports AMP_FAULT."""
        raise NotImplementedError

    def drop(self, n: int) -> None:
        """The next ``n`` samples are lost."""
        raise NotImplementedError

    def repeat(self) -> None:
        """The next read returns the previous sample again."""
        raise NotImplementedError

    def lose_link(self) -> None:
        """The link to the device goes (read and write fail at the OS level)."""
        raise NotImplementedError

    def silence(self) -> None:
        """The device sends nothing more."""
        raise NotImplementedError

    def starve(self) -> None:
        """Time passes without a write, beyond the watchdog, and a read is made."""
        raise NotImplementedError

    def hold(self) -> None:
        """Time passes inside ``keep_safe`` (several keep-alive periods)."""
        time.sleep(0.1)

    def cleanup(self) -> None:
        try:
            self.daq.close()
        except Disconnected:
            pass                         # the link is gone on purpose; the device is released


class FakeHarness(Harness):
    name = "fake"

    def __init__(self) -> None:
        self.daq = self.fake = FakeDAQ()

    def outputs(self):
        return self.fake.outputs

    def sample_ready(self):
        self.fake.push()

    def status_fault(self):
        self.fake.push(status=DeviceStatus.AMP_FAULT)

    def drop(self, n):
        self.fake.push(seq=self.fake._next_seq + n)

    def repeat(self):
        last = self.fake.sample_check.last
        assert last is not None
        self.fake.queue.append(last)

    def lose_link(self):
        self.fake.read_error = ConnectionResetError("peer reset")
        self.fake.write_error = OSError("port vanished")

    def silence(self):
        self.fake.queue.clear()

    def starve(self):
        fake = self.fake
        fake.advance(2 * fake.watchdog_s)
        fake.push(status=fake.device_status)
        fake.read(0.1)

    def hold(self):
        self.fake.advance(0.01)
        time.sleep(0.1)


class SimHarness(Harness):
    name = "sim"

    def __init__(self) -> None:
        self.daq = self.sim = RigSim(_rig(), name="sim rig")

    def outputs(self):
        out = self.sim.outputs
        return out.ao, out.do

    def _inject(self, kind: str, **kw) -> None:
        self.sim.inject(Fault(kind=kind, at=self.sim.time, **kw))

    def status_fault(self):
        self._inject("amp_fault")

    def drop(self, n):
        self._inject("drop", count=n)

    def repeat(self):
        self._inject("stale", count=1)

    def lose_link(self):
        self._inject("disconnect")

    def starve(self):
        for _ in range(int(4 * WATCHDOG_S * self.sim.config.sample_rate)):
            self.daq.read(1.0)       # virtual time: each read is one sample period, no write


class SerialHarness(SimHarness):
    """The emulator on a pty, served from a thread; ``SerialDAQ`` on the pty's slave. The device is
    a real-time RigSim: its outputs and its faults are arranged as the in-process sim's are."""

    name = "serial"

    def __init__(self) -> None:
        cfg = _rig()
        self.sim = RigSim(cfg, realtime=True, name="emulated rig")
        self.master, self.slave, port = open_pty()
        self.emu = DeviceEmulator(self.sim, self.master)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name="emulator", daemon=True)
        self._thread.start()
        sim = self.sim
        self.daq = SerialDAQ(port, n_ai=sim.n_ai, n_ao=sim.n_ao, n_do=sim.n_do,
                             watchdog_s=sim.watchdog_s, sample_rate_hz=sim.sample_clock_hz,
                             rig=cfg.name, name="serial rig")

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                self.emu.serve(time.monotonic() + 0.05)
        except EOFError:
            pass                         # the link closed (a hang-up)
        except BaseException as e:       # noqa: BLE001 - raised by cleanup, in the test
            self.error = e

    def settled(self, want):
        deadline = time.monotonic() + 1.0
        got = self.outputs()
        while got != want and time.monotonic() < deadline:
            time.sleep(0.002)
            got = self.outputs()
        return got

    # _inject, from SimHarness, runs on the test's thread into the device's sim: a fault schedule's
    # add is safe beside the reads of the thread that serves.

    def lose_link(self):
        self._stop.set()                 # the device goes away: its side of the pty closes
        self._thread.join(2.0)
        os.close(self.master)
        self.master = -1

    def silence(self):
        self.emu.streaming = False       # the device stops sending (and applying) frames

    def starve(self):
        deadline = time.monotonic() + 10 * WATCHDOG_S
        while time.monotonic() < deadline:
            self.daq.read(0.5)
        raise AssertionError("the device's watchdog did not trip")

    def hold(self):
        time.sleep(3 * WATCHDOG_S)       # several watchdog times: only the keep-alive feeds it

    def cleanup(self):
        try:
            super().cleanup()
        finally:
            self._stop.set()
            self._thread.join(2.0)
            if self.master >= 0:
                os.close(self.master)
            os.close(self.slave)
        if self.error is not None:
            raise AssertionError(f"the emulator thread failed: {self.error!r}") from self.error


class CanHarness(SimHarness):
    """``drivers.can.CanOpenDAQ`` on python-can's virtual bus, the device being the emulated CiA 401
    node (``labrig.sim.can_node.CanOpenNode``, a virtual-time RigSim: one sample per SYNC) served
    from its thread. The converters' scale is 2⁻¹² V per count on both sides, so the contract's
    volts are whole counts and come back exact. The device watchdog is the node's consumer
    heartbeat (WATCHDOG_S)."""

    name = "can"
    SCALE = 2.0 ** -12

    def __init__(self) -> None:
        self.channel = f"labrig-contract-{uuid.uuid4().hex}"
        self._start(can.Bus(interface="virtual", channel=self.channel), "virtual", None)

    def _start(self, node_bus: can.BusABC, interface: str, bus_factory) -> None:
        self.sim = RigSim(_rig(), name="CAN node rig")
        self.node = CanOpenNode(self.sim, node_bus, node_id=5, ai_scale=(self.SCALE,) * 4,
                                ao_scale=self.SCALE)
        self.node.start()
        self.daq = CanOpenDAQ(CanSettings(
            interface=interface, channel=self.channel, node_id=5, host_heartbeat_s=0.02,
            node_heartbeat_s=0.05, consumer_timeout_s=WATCHDOG_S, sync_window_s=0.05,
            ai_scale=(self.SCALE,) * 4, ao_scale=self.SCALE), name="can rig",
            bus_factory=bus_factory)

    settled = SerialHarness.settled

    def drop(self, n):
        self.node.skip_syncs(n)          # a SYNC the node does not answer is a lost sample

    def repeat(self):
        pytest.skip("the host numbers samples by its own SYNCs: a TPDO that comes twice is a late "
                    "one, dropped before the next SYNC (tests/test_can_backend.py)")

    def lose_link(self):
        self.daq._bus.shutdown()         # the host's interface goes (python-can: CanOperationError)

    def silence(self):
        self.node.skip_syncs(1 << 30)

    def starve(self):
        deadline = time.monotonic() + 10 * WATCHDOG_S
        while time.monotonic() < deadline:
            self.daq.read(0.5)           # reads send no heartbeat: only writes feed the node
        raise AssertionError("the node's consumer heartbeat did not trip")

    def hold(self):
        time.sleep(3 * WATCHDOG_S)

    def cleanup(self):
        try:
            super().cleanup()
        finally:
            self.node.stop()
        if self.node.error is not None:
            raise AssertionError(f"the node's thread failed: {self.node.error!r}") from \
                self.node.error


class CanSlcanHarness(CanHarness):
    """``CanOpenDAQ`` on ``FastSlcanBus`` across a pty, as on a USB SLCAN adapter; the node (as in
    ``can``) on ``SlcanDeviceBus``, the pty's master, from its thread. Each open is a new host bus
    on the same pty (python-can's open sequence; the device answers it). The link is lost as on
    the serial backend: the device goes, its side of the pty closed (the host's read sees EIO)."""

    name = "can-slcan"

    def __init__(self) -> None:
        dev = SlcanDeviceBus.on_new_pty()    # the node owns it: node.stop() shuts it down
        self.channel = dev.port
        try:
            self._start(dev, "slcan",
                        lambda: FastSlcanBus(dev.port, bitrate=1_000_000, sleep_after_open=0))
        except BaseException:
            dev.shutdown()
            raise

    def lose_link(self):
        self.node.stop()                     # the adapter's end of the pty closed

class CanNodeSyncHarness(CanSlcanHarness):
    """As ``can-slcan``, with the node the SYNC producer (``sync_producer`` "node", 1 kHz): the
    node sends SYNC and its TPDOs on its own clock, the DAQ streams (``drivers.can.daq``)."""

    name = "can-node-sync"

    def _start(self, node_bus: can.BusABC, interface: str, bus_factory) -> None:
        super()._start(node_bus, interface, bus_factory)
        self.daq = CanOpenDAQ(dataclasses.replace(self.daq.settings, sync_producer="node",
                                                  sync_period_s=0.001),
                              name="can rig", bus_factory=bus_factory)


HARNESSES = {h.name: h for h in (FakeHarness, SimHarness, SerialHarness, CanHarness,
                                   CanSlcanHarness, CanNodeSyncHarness)}


@pytest.fixture(params=list(HARNESSES))
def backend(request):
    h = HARNESSES[request.param]()
    try:
        yield h
    finally:
        h.cleanup()


def only(*names: str, why: str):
    """Run on the backends ``names`` only: ``why`` says what the others cannot do (kept with the
    test, not printed as a skip on every run)."""
    assert set(names) <= set(HARNESSES) and why
    return pytest.mark.parametrize("backend", names, indirect=True)


def zeros(daq: DAQ) -> tuple[tuple[float, ...], int]:
    return (0.0,) * daq.n_ao, 0


def live(daq: DAQ) -> tuple[list[float], int]:
    """A command that is not the safe state: volts on every output, the low digital bits set."""
    return [-4.25] + [0.5] * (daq.n_ao - 1), 0b1010_0101


def powered(h: Harness) -> tuple[tuple[float, ...], int]:
    """Open the backend's DAQ (unless open) and put a live command out, as the device shows it;
    returns that command."""
    if not h.daq.is_open:
        h.daq.open()
    ao, do = live(h.daq)
    h.daq.write(ao, do)
    want = (tuple(ao), do)
    assert h.settled(want) == want
    return want


def tick(h: Harness) -> Sample:
    """One loop tick: the keep-alive write, then a read."""
    h.daq.write([0.0] * h.daq.n_ao, 0)
    h.sample_ready()
    return h.daq.read(1.0)


def tick_until_fault(h: Harness) -> None:
    """Tick until the fault arranged shows (samples already on their way come first)."""
    for _ in range(FAULT_TICKS):
        tick(h)
    raise AssertionError(f"no fault within {FAULT_TICKS} ticks")


def until_fault(h: Harness, kind: type[BaseException]) -> BaseException:
    with pytest.raises(kind) as ei:
        tick_until_fault(h)
    return ei.value


def read_until_fault(h: Harness, kind: type[BaseException], timeout: float,
                     feed: bool = True) -> BaseException:
    """Read, without writing, until the fault arranged shows (what was already on its way comes
    first); ``feed``: make a sample available before each read (see ``sample_ready``)."""
    with pytest.raises(kind) as ei:
        for _ in range(FAULT_TICKS):
            if feed:
                h.sample_ready()
            h.daq.read(timeout)
    return ei.value


def streaming(h: Harness) -> DAQ:
    """The backend's DAQ, opened, one tick read."""
    h.daq.open()
    tick(h)
    return h.daq


# ---- power-up and exit safety --------------------------------------------------------------

def test_open_zeroes_outputs_before_returning(backend):
    daq = backend.daq
    daq.open()
    assert daq.is_open
    assert backend.settled(zeros(daq)) == zeros(daq)   # 0 V, every digital output (enable) low


def test_close_zeroes_outputs_then_releases(backend):
    daq = backend.daq
    powered(backend)
    daq.close()
    assert not daq.is_open
    assert backend.settled(zeros(daq)) == zeros(daq)


def test_close_is_idempotent(backend):
    daq = backend.daq
    daq.open()
    daq.close()
    daq.close()
    assert not daq.is_open and backend.outputs() == zeros(daq)


def test_context_manager_zeroes_outputs_when_body_raises(backend):
    with pytest.raises(RuntimeError, match="controller blew up"):
        with backend.daq as daq:
            assert daq is backend.daq and daq.is_open
            powered(backend)
            raise RuntimeError("controller blew up")
    assert not backend.daq.is_open
    assert backend.settled(zeros(backend.daq)) == zeros(backend.daq)


def test_context_manager_zeroes_outputs_on_keyboard_interrupt(backend):
    with pytest.raises(KeyboardInterrupt):
        with backend.daq as daq:
            daq.write(*live(daq))
            raise KeyboardInterrupt
    assert backend.settled(zeros(backend.daq)) == zeros(backend.daq)


def test_context_manager_zeroes_outputs_when_a_fault_is_raised(backend):
    with pytest.raises(DeviceFault):
        with backend.daq as daq:
            daq.write(*live(daq))
            backend.status_fault()
            tick_until_fault(backend)
    assert not backend.daq.is_open
    assert backend.settled(zeros(backend.daq)) == zeros(backend.daq)


def test_close_releases_the_device_even_if_zeroing_fails(backend):
    daq = streaming(backend)
    backend.lose_link()
    with pytest.raises(Disconnected, match="close failed"):
        daq.close()
    assert not daq.is_open
    daq.close()                          # and it stays closed: nothing more is tried


def test_open_twice_is_an_error(backend):
    backend.daq.open()
    with pytest.raises(RuntimeError, match="already open"):
        backend.daq.open()


def test_read_and_write_when_not_open_raise_not_open(backend):
    daq = backend.daq
    with pytest.raises(NotOpen, match="cannot read"):
        daq.read(0.1)
    with pytest.raises(NotOpen, match="cannot write"):
        daq.write([0.0] * daq.n_ao, 0)
    daq.open()
    daq.close()
    with pytest.raises(NotOpen, match="cannot read"):
        daq.read(0.1)
    assert issubclass(NotOpen, Disconnected)


def test_reopen_after_close_starts_a_fresh_sequence(backend):
    daq = backend.daq
    with daq:
        seqs = [tick(backend).seq for _ in range(5)]
    assert seqs == list(range(seqs[0], seqs[0] + 5))
    with daq:                            # the device restarted its counter: not "backwards"
        assert tick(backend).seq == 0


def test_the_contract_properties_are_what_open_checks(backend):
    daq = backend.daq
    assert isinstance(daq.n_ai, int) and daq.n_ai >= 1
    assert isinstance(daq.n_ao, int) and daq.n_ao >= 1
    assert isinstance(daq.n_do, int) and 0 <= daq.n_do <= 64
    assert math.isfinite(daq.watchdog_s) and daq.watchdog_s > 0
    assert daq.sample_clock_hz is None or daq.sample_clock_hz > 0


# ---- write validation ----------------------------------------------------------------------

BAD_WRITES = [
    ("one too many", lambda n, n_do: ([0.0] * (n + 1), 0),
     "got {m} analog outputs, expected n_ao = {n}"),
    ("nan", lambda n, n_do: ([math.nan] * n, 0), "analog output 0 must be finite volts, got nan"),
    ("inf", lambda n, n_do: ([math.inf] * n, 0), "must be finite"),
    ("negative word", lambda n, n_do: ([0.0] * n, -1), "digital-output word must be >= 0"),
    ("wide word", lambda n, n_do: ([0.0] * n, 1 << n_do), "bits beyond n_do = {n_do}"),
    ("float word", lambda n, n_do: ([0.0] * n, 1.0), "must be an integer"),
]


@pytest.mark.parametrize("what, bad, match", BAD_WRITES, ids=[b[0] for b in BAD_WRITES])
def test_write_rejects_bad_values(backend, what, bad, match):
    daq = backend.daq
    daq.open()
    ao, do = bad(daq.n_ao, daq.n_do)
    with pytest.raises(ValueError, match=match.format(m=len(ao), n=daq.n_ao, n_do=daq.n_do)):
        daq.write(ao, do)
    time.sleep(0.01)                     # a write that went out would have arrived by now
    assert backend.outputs() == zeros(daq)   # nothing reached the device


def test_write_passes_volts_and_bits_through(backend):
    daq = backend.daq
    daq.open()
    ao, do = live(daq)
    daq.write(np.array(ao), do)
    assert backend.settled((tuple(ao), do)) == (tuple(ao), do)


# ---- read --------------------------------------------------------------------------------

def test_read_returns_validated_consecutive_samples(backend):
    daq = backend.daq
    daq.open()
    got = [tick(backend) for _ in range(10)]
    assert [s.seq for s in got] == list(range(got[0].seq, got[0].seq + 10))
    assert all(b.t > a.t for a, b in zip(got, got[1:]))
    assert all(type(s) is Sample and s.n_ai == daq.n_ai for s in got)
    assert all(np.isfinite(s.ai).all() and not s.ai.flags.writeable for s in got)
    assert got[-1].t <= daq.now() + 0.05         # on the DAQ's own timebase


@only("fake", "serial", "can", "can-slcan", "can-node-sync",
      why="the sim in virtual time takes a sample whenever it is read")
def test_read_timeout_is_a_stale_sample(backend):
    streaming(backend)
    backend.silence()
    e = read_until_fault(backend, ReadTimeout, 0.02, feed=False)
    assert isinstance(e, StaleSample) and e.timeout_s == 0.02


@only("serial", "can-node-sync", why="the others take a sample when read (lock step)")
def test_a_streaming_device_keeps_the_newest_and_counts_what_skip_to_newest_dropped(backend):
    daq = streaming(backend)
    assert daq.streams and daq.sample_clock_hz == 1000.0
    first = tick(backend)
    time.sleep(0.05)                     # its clock goes on: samples arrive unread
    dropped = daq.skip_to_newest()
    newest = daq.read(1.0)
    assert dropped >= 1
    assert newest.seq - first.seq == dropped + 1     # every sample between them counted
    assert daq.next_sample_time() == pytest.approx(newest.t + 1e-3, abs=1e-12)
    assert tick(backend).seq == newest.seq + 1         # and reading goes on from the newest


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_read_rejects_bad_timeout(backend, bad):
    backend.daq.open()
    with pytest.raises(ValueError, match="read timeout"):
        backend.daq.read(bad)


def test_a_lost_link_is_disconnected(backend):
    daq = streaming(backend)
    backend.lose_link()
    e = read_until_fault(backend, Disconnected, 0.5)
    assert type(e) is Disconnected and str(e).startswith(daq.name) and "\n" not in str(e)


# ---- typed faults from read -----------------------------------------------------------------

def test_device_status_bits_raise_device_fault(backend):
    streaming(backend)
    backend.status_fault()
    e = until_fault(backend, DeviceFault)
    assert e.status & DeviceStatus.AMP_FAULT
    assert e.sample is not None and e.sample.status & DeviceStatus.AMP_FAULT
    assert f"device status AMP_FAULT at sample seq {e.sample.seq}" in str(e)


def test_seq_gap_raises_dropped_samples_with_count(backend):
    streaming(backend)
    backend.drop(3)
    e = until_fault(backend, DroppedSamples)
    assert e.count == 3 and e.sample.seq == e.previous.seq + 4
    assert f"jumped {e.previous.seq} → {e.sample.seq}: 3 samples dropped" in str(e)
    assert isinstance(e, StaleSample)
    assert tick(backend).seq == e.sample.seq + 1   # a caller that tolerates the gap carries on


def test_repeated_sample_is_stale(backend):
    streaming(backend)
    backend.repeat()
    e = until_fault(backend, StaleSample)
    assert type(e) is StaleSample and "repeats the previous one" in str(e)
    assert e.sample.seq == e.previous.seq


# ---- the device watchdog and keep_safe -----------------------------------------------------

def test_without_writes_the_device_watchdog_zeroes_the_outputs(backend):
    daq = backend.daq
    ao, do = powered(backend)
    with pytest.raises(DeviceFault, match="WATCHDOG_TRIPPED") as e:
        backend.starve()
    assert e.value.status & DeviceStatus.WATCHDOG_TRIPPED
    assert backend.outputs() == zeros(daq)
    daq.write(ao, do)                    # a late write does not re-power the outputs
    time.sleep(0.01)
    assert backend.outputs() == zeros(daq)


def test_keep_safe_holds_the_outputs_at_zero_and_the_next_read_is_fresh(backend):
    daq = backend.daq
    daq.open()
    daq.write(*live(daq))
    tick(backend)
    with daq.keep_safe() as hold:
        backend.hold()
        assert backend.outputs() == zeros(daq)
    assert hold.writes >= 1 and hold.error is None
    assert backend.outputs() == zeros(daq)
    a, b = tick(backend), tick(backend)  # no stale sample, no false gap, no tripped watchdog
    assert b.seq == a.seq + 1 and not a.status and not b.status


# ---- what only the fake can arrange ----------------------------------------------------------

ONLY_FAKE = "scripts a backend hook's result or failure, which only the fake lets a test do"


@only("fake", why=ONLY_FAKE)
def test_hooks_run_in_the_safe_order(backend):
    fake = backend.fake
    zero = ("write", (0.0,), 0)
    assert fake.outputs == ((99.0,), 0xFF)          # whatever the device held before
    fake.open()
    assert fake.events == [("open",), zero]
    fake.write([3.5], 0b11)
    fake.close()
    assert fake.events[-2:] == [zero, ("close",)] and not fake.device_open
    n = len(fake.events)
    fake.close()
    assert len(fake.events) == n


@only("fake", why=ONLY_FAKE)
def test_open_that_cannot_zero_outputs_releases_the_device(backend):
    fake = backend.fake
    fake.write_error = OSError("bus off")
    with pytest.raises(Disconnected):
        fake.open()
    assert not fake.is_open
    assert fake.events == [("open",), ("close",)]
    fake.write_error = None


@only("fake", why=ONLY_FAKE)
def test_os_errors_of_the_hooks_are_typed(backend):
    fake = backend.fake
    fake.open()
    fake.read_error = ConnectionResetError("peer reset")
    with pytest.raises(Disconnected, match="fake DAQ: read failed: peer reset"):
        fake.read(0.1)
    fake.read_error = TimeoutError("serial read timed out")
    with pytest.raises(ReadTimeout, match="no sample within 0.05 s") as e:
        fake.read(0.05)
    assert not isinstance(e.value, Disconnected) and e.value.timeout_s == 0.05
    fake.read_error = Disconnected("fake DAQ: CAN bus-off")
    with pytest.raises(Disconnected, match="bus-off"):
        fake.read(0.1)
    fake.write_error = OSError("port vanished")
    with pytest.raises(Disconnected, match="close failed: port vanished"):
        fake.close()
    assert fake.events[-1] == ("close",)


@only("fake", why=ONLY_FAKE)
def test_scripted_samples_come_back_as_pushed(backend):
    fake = backend.fake
    fake.open()
    pushed = fake.push([0.1, 0.2, 0.3, 0.4], di=0b10)
    got = fake.read(0.1)
    assert got == pushed
    assert got.ai.tolist() == [0.1, 0.2, 0.3, 0.4]
    assert fake.sample_clock_hz is None  # software-paced unless a backend says otherwise
    fake.write(np.array([-4.25]), 0b1010_0101)
    assert fake.outputs == ((-4.25,), 0xA5)


@only("fake", why=ONLY_FAKE)
def test_status_bits_named_and_unnamed_are_device_faults(backend):
    fake = backend.fake
    fake.open()
    fake.push(status=DeviceStatus.AMP_FAULT | DeviceStatus.OVERRANGE, seq=7)
    with pytest.raises(DeviceFault,
                       match=r"device status AMP_FAULT\|OVERRANGE at sample seq 7") as e:
        fake.read(0.1)
    assert e.value.status == DeviceStatus.AMP_FAULT | DeviceStatus.OVERRANGE
    assert e.value.sample.seq == 7
    fake.close()
    fake.open()
    fake.push(status=0x200)
    with pytest.raises(DeviceFault, match="0x200"):
        fake.read(0.1)


@only("fake", why=ONLY_FAKE)
def test_seq_gap_counts_from_the_last_good_sample(backend):
    fake = backend.fake
    fake.open()
    fake.push(seq=10)
    fake.push(seq=14)
    fake.push(seq=15)
    assert fake.read(0.1).seq == 10
    with pytest.raises(DroppedSamples, match=r"jumped 10 → 14: 3 samples dropped") as e:
        fake.read(0.1)
    assert e.value.count == 3 and e.value.sample.seq == 14 and e.value.previous.seq == 10
    assert fake.read(0.1).seq == 15


STALE = [  # two samples pushed; the second is stale after the first
    ("repeated seq", dict(seq=3), dict(seq=3), "seq 3 repeats the previous one"),
    ("backwards seq", dict(seq=8), dict(seq=2), "went backwards 8 → 2"),
    ("unmoving time", dict(t=5.0), dict(t=5.0), r"timestamp 5.0 s does not advance past 5.0 s"),
]


@only("fake", why=ONLY_FAKE)
@pytest.mark.parametrize("what, first, second, match", STALE, ids=[s[0] for s in STALE])
def test_a_sample_not_after_the_previous_is_stale(backend, what, first, second, match):
    fake = backend.fake
    fake.open()
    fake.push(**first)
    fake.push(**second)
    fake.read(0.1)
    with pytest.raises(StaleSample, match=match):
        fake.read(0.1)


@only("fake", why=ONLY_FAKE)
def test_wrong_channel_count_from_backend_is_rejected(backend):
    fake = backend.fake
    fake.open()
    fake.queue.append(Sample(t=fake.t + 1, seq=0, ai=[0.0, 0.0]))
    with pytest.raises(ValueError,
                       match="returned 2 analog inputs at seq 0, the contract says n_ai = 4"):
        fake.read(0.1)


def test_old_sample_is_stale_when_max_age_set():
    """The fake's clock is the test's: a sample waits in a buffer exactly as long as asked."""
    daq = FakeDAQ(sample_check=SampleCheck("fake DAQ", max_age_s=0.05))
    daq.open()
    daq.push()            # t = now
    daq.read(0.1)
    daq.push()
    daq.advance(0.2)      # the sample waited 0.2 s in a buffer
    with pytest.raises(StaleSample, match=r"is 0.2 s old \(max 0.05 s\)"):
        daq.read(0.1)


def test_invalid_watchdog_refuses_to_open():
    """The fake's watchdog is an argument; the sim's and a serial device's are the rig file's,
    validated when it is loaded."""
    for bad in (0.0, -1.0, math.inf, math.nan):
        daq = FakeDAQ(watchdog_s=bad)
        with pytest.raises(ValueError, match="watchdog_s"):
            daq.open()
        assert not daq.device_open
