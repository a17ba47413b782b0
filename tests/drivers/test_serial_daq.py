"""SerialDAQ against a fake labrig I/O device on a pseudo-terminal (no hardware, no network).

The fake device owns the pty master: a thread reads it with ``select`` and a deadline, parses the
host's frames with :mod:`drivers.serial.frames`, answers HELLO with INFO, and after START streams
SAMPLE frames (every 1 ms, or one by one on the test's demand); it records every frame it
received. The host (``SerialDAQ``) opens the pty slave's path through pyserial like a real port.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import select
import struct
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import replace

import pytest

from drivers.daq import DeviceStatus, SampleCheck
from drivers.faults import (
    DAQFault,
    DeviceFault,
    Disconnected,
    DroppedSamples,
    LinkProtocol,
    NotOpen,
    ReadTimeout,
    StaleSample,
)
from drivers.serial import SerialDAQ
from drivers.serial import frames as F

DEVICE_CLOCK_OFFSET = 5000.25          # device clock = host monotonic + this (a different timebase)
RATE = 1000.0
INFO = F.DeviceInfo(version=F.VERSION, n_ai=2, n_ao=2, n_do=8, sample_rate_hz=RATE, watchdog_s=0.1,
                    device_now=0.0, name="fake labrig µC")


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def ai_of(seq: int) -> list[float]:
    """Volts the fake device reports for sample ``seq``: awkward floats, to check bit-exactness."""
    return [seq / 3.0 - 1e-300, -math.pi * (seq + 1) + 5e-324 * (seq % 2)]


class FakeDevice:
    """A labrig I/O device behind the master side of a pty (see the module docstring).

    on_hello:  bytes to answer HELLO with (called with the host's version); default an INFO frame
               built from ``info`` with the device clock's now. Return b"" to stay silent.
    period:    stream a sample every ``period`` s after START (None: only on :meth:`emit`).
    on_fixture: bytes to answer FIXTURE with (called with (op, value, direction) under the device's
               lock, so it may send samples of its own first with ``_sample_frame``); None: ignored,
               as a real device must.
    """

    def __init__(self, master_fd: int, info: F.DeviceInfo = INFO, *, period: float | None = None,
                 on_hello: Callable[[int], bytes] | None = None,
                 on_fixture: Callable[[str, float, int], bytes] | None = None) -> None:
        self.fd = master_fd
        self.info = info
        self.period = period
        self.on_hello = on_hello
        self.on_fixture = on_fixture
        self.parser = F.FrameParser()
        self.received: list[tuple[int, bytes]] = []      # every frame from the host, in order
        self.rx_errors: list[F.FrameError] = []
        self.emitted: dict[int, float] = {}              # raw seq → host monotonic at emission
        self.streaming = False
        self.seq = 0
        self._last_t = -math.inf
        self._next_due = math.inf
        self._out = bytearray()
        self._cond = threading.Condition()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="fake labrig device", daemon=True)
        self._thread.start()

    # ---- the device's clock and frames ------------------------------------------------------

    @staticmethod
    def clock() -> float:
        return time.monotonic() + DEVICE_CLOCK_OFFSET

    def _sample_frame(self, seq: int, *, ai=None, di: int | None = None, status: int = 0) -> bytes:
        t = self.clock()
        if t <= self._last_t:
            t = math.nextafter(self._last_t, math.inf)
        self._last_t = t
        self.emitted[seq & 0xFFFFFFFF] = t - DEVICE_CLOCK_OFFSET
        return F.sample(seq, t, status, seq & 0xFF if di is None else di,
                        ai_of(seq) if ai is None else ai)

    # ---- what the test does -----------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Queue raw bytes for the host (written by the device thread, in order)."""
        with self._cond:
            self._out += data
        self._wake()

    def emit(self, n: int = 1, *, seq: int | None = None, **kw) -> list[bytes]:
        """Send ``n`` SAMPLE frames now (seq continues from the stream's unless given).

        Waits until the device has seen START (the host's open() returns once START is written,
        maybe before the device thread has read it): a device streams only after START.
        """
        self.wait_for(lambda: self.streaming)
        out = []
        with self._cond:
            for _ in range(n):
                s = self.seq if seq is None else seq
                out.append(self._sample_frame(s, **kw))
                self.seq = s + 1
                seq = None
        self.send(b"".join(out))
        return out

    def kinds(self) -> list[int]:
        with self._cond:
            return [k for k, _ in self.received]

    def commands(self) -> list[tuple[list[float], int]]:
        with self._cond:
            return [F.parse_command(p) for k, p in self.received if k == F.CMD]

    def wait_for(self, pred: Callable[[], bool], timeout: float = 2.0) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"fake device: condition not met; received {self._names()}")
                self._cond.wait(left)

    def wait_kinds(self, *kinds: int, timeout: float = 2.0) -> None:
        """Wait until the frames received so far are exactly ``kinds`` (then a bit more: none
        extra)."""
        self.wait_for(lambda: len(self.received) >= len(kinds), timeout)
        assert self.kinds() == list(kinds), self._names()

    def _names(self) -> list[str]:
        return [F.NAMES.get(k, hex(k)) for k, _ in self.received]

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        self._thread.join(2.0)
        assert not self._thread.is_alive(), "fake device thread did not stop"
        os.close(self._wake_r)
        os.close(self._wake_w)
        if self.error is not None:
            raise AssertionError(f"fake device thread failed: {self.error!r}") from self.error

    # ---- the thread ---------------------------------------------------------------------------

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except BlockingIOError:
            pass                                  # already awake

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:                # surfaced by stop(), i.e. in the test's teardown
            self.error = e

    def _loop(self) -> None:
        fd = self.fd
        while not self._stop.is_set():
            with self._cond:
                pending = bool(self._out)
                due = self._next_due if self.streaming and self.period else math.inf
            wait = 0.05 if due == math.inf else min(0.05, max(0.0, due - time.monotonic()))
            r, w, _ = select.select([fd, self._wake_r], [fd] if pending else [], [], wait)
            if self._wake_r in r:
                os.read(self._wake_r, 4096)
            if fd in r:
                try:
                    data = os.read(fd, 4096)
                except OSError as e:              # EIO: no process has the slave open
                    if e.errno != errno.EIO:
                        raise
                    return
                self._handle(data)
            with self._cond:
                if self.streaming and self.period:
                    now = time.monotonic()
                    while self._next_due <= now:
                        self._out += self._sample_frame(self.seq)
                        self.seq += 1
                        self._next_due += self.period
                if self._out:
                    try:
                        n = os.write(fd, self._out)
                    except BlockingIOError:
                        n = 0                     # the host is not draining: keep it for later
                    del self._out[:n]

    def _handle(self, data: bytes) -> None:
        self.parser.feed(data)
        for fr in self.parser.drain(self.rx_errors.append):
            kind, payload = fr
            with self._cond:
                self.received.append(fr)
                if kind == F.HELLO:
                    version = F.parse_hello(payload)
                    reply = (self.on_hello(version) if self.on_hello is not None
                             else F.info(replace(self.info, device_now=self.clock())))
                    self._out += reply
                elif kind == F.START:
                    self.streaming, self.seq, self._last_t = True, 0, -math.inf
                    self._next_due = time.monotonic()
                elif kind == F.STOP:
                    self.streaming, self._next_due = False, math.inf
                elif kind == F.FIXTURE and self.on_fixture is not None:
                    self._out += self.on_fixture(*F.parse_fixture(payload))
                self._cond.notify_all()


class Rig:
    """One pty, its fake device, and the SerialDAQs a test built on it (all cleaned up)."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)            # before anything is written: no echo, no line discipline
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.device: FakeDevice | None = None
        self.daqs: list[SerialDAQ] = []
        self.master_closed = False

    def start(self, info: F.DeviceInfo = INFO, **kw) -> FakeDevice:
        self.device = FakeDevice(self.master, info, **kw)
        return self.device

    def opened(self, info: F.DeviceInfo = INFO, **kw) -> tuple[FakeDevice, SerialDAQ]:
        """The fake device started (``kw`` as ``start`` takes them) and a DAQ opened on it."""
        device = self.start(info, **kw)
        daq = self.daq()
        daq.open()
        return device, daq

    def daq(self, **kw) -> SerialDAQ:
        args = dict(n_ai=2, n_ao=2, n_do=8, watchdog_s=0.1, sample_rate_hz=RATE, open_timeout=1.0)
        args.update(kw)
        port = args.pop("port", self.path)
        d = SerialDAQ(port, **args)
        self.daqs.append(d)
        return d

    def hang_up(self) -> None:
        """The device side goes away: its thread stops and the pty master is closed."""
        if self.device is not None:
            self.device.stop()
            self.device = None
        os.close(self.master)
        self.master_closed = True

    def close(self) -> None:
        try:
            for d in self.daqs:
                try:
                    d.close()
                except DAQFault:
                    pass  # the link may be gone on purpose; the port is released anyway
        finally:
            if self.device is not None:
                self.device.stop()
            if not self.master_closed:
                os.close(self.master)
            os.close(self.slave)
            for fd in getattr(self, "extra_fds", []):
                os.close(fd)


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def port_is_free(rig: Rig) -> bool:
    """True if nobody holds pyserial's exclusive lock (flock) on the rig's pty slave.

    Tried on the test's own slave fd (its own open file description, so pyserial's lock on its
    descriptor conflicts with it), which works even after the master is gone and the path with it.
    """
    try:
        fcntl.flock(rig.slave, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    fcntl.flock(rig.slave, fcntl.LOCK_UN)
    return True


# ---- open ------------------------------------------------------------------------------------

def test_open_handshake_info_and_zero_command(rig):
    dev = rig.start()
    daq = rig.daq()
    assert daq.info is None and not daq.is_open
    daq.open()
    assert daq.is_open
    assert not port_is_free(rig)                     # pyserial's exclusive lock is held
    dev.wait_kinds(F.STOP, F.HELLO, F.START, F.CMD)
    assert F.parse_hello(dev.received[1][1]) == F.VERSION
    assert dev.received[0][1] == dev.received[2][1] == b""
    volts, do = dev.commands()[0]
    assert [bits(v) for v in volts] == [bits(0.0)] * 2 and do == 0      # +0.0, not -0.0
    info = daq.info
    assert (info.version, info.n_ai, info.n_ao, info.n_do) == (F.VERSION, 2, 2, 8)
    assert (info.sample_rate_hz, info.watchdog_s, info.name) == (RATE, 0.1, "fake labrig µC")
    assert abs(info.device_now - (time.monotonic() + DEVICE_CLOCK_OFFSET)) < 1.0
    assert daq.sample_clock_hz == RATE
    assert daq.next_sample_time() is None
    assert dev.rx_errors == [] and daq.link_errors == 0


def test_device_with_more_digital_outputs_is_accepted(rig):
    rig.start(replace(INFO, n_do=32))
    daq = rig.daq(n_do=8)
    daq.open()
    assert daq.info.n_do == 32 and daq.n_do == 8


def test_rate_not_given_is_taken_from_info(rig):
    rig.start(replace(INFO, sample_rate_hz=250.0))
    daq = rig.daq(sample_rate_hz=None)
    assert daq.sample_clock_hz is None
    daq.open()
    assert daq.sample_clock_hz == 250.0


def test_stale_stream_frames_before_info_are_skipped(rig):
    """A device still streaming answers HELLO after a few whole SAMPLEs of the old stream."""
    old = b"".join(F.sample(900 + k, 1.0 + k, 0, 0, [0.0, 0.0]) for k in range(3))
    rig.start(on_hello=lambda v: old + F.info(replace(INFO, device_now=FakeDevice.clock())))
    daq = rig.daq()
    daq.open()
    rig.device.emit(1)
    assert daq.read(1.0).seq == 0


# ---- read --------------------------------------------------------------------------------------

def test_read_returns_device_samples_bit_exact_on_host_clock(rig):
    dev = rig.start()
    daq = rig.daq(sample_check=SampleCheck("serial rig", fault_mask=0))   # status passed through
    daq.open()
    sent = dev.emit(1, di=0xDEADBEEF, status=0x0105)
    sent += dev.emit(4)
    got = [daq.read(1.0) for _ in range(5)]
    now = time.monotonic()
    for k, (s, fr) in enumerate(zip(got, sent)):
        seq, t_dev, status, di, ai = F.parse_sample(fr[4:-2])
        assert s.seq == seq == k
        assert [bits(v) for v in s.ai] == [bits(v) for v in ai_of(k)]
        assert s.di == di and s.status == status
        # mapped onto time.monotonic: no earlier than the device took it, at most one transfer late
        assert -1e-6 <= s.t - dev.emitted[k] < 0.05
        assert s.t <= now + 0.05
    assert got[0].di == 0xDEADBEEF
    assert got[0].status == DeviceStatus.AMP_FAULT | DeviceStatus.WATCHDOG_TRIPPED | 0x100
    assert [s.di for s in got[1:]] == [1, 2, 3, 4]
    assert all(s.status == DeviceStatus.OK for s in got[1:])
    assert daq.next_sample_time() == got[-1].t + 1.0 / RATE


def test_streamed_reads_are_consecutive_and_prompt(rig):
    dev, daq = rig.opened(period=1e-3)
    got = []
    for _ in range(30):
        s = daq.read(0.5)
        got.append(s)
        assert abs(time.monotonic() - s.t) < 0.05            # read promptly: a few ms at most
        assert daq.next_sample_time() == s.t + 1e-3
    assert [s.seq for s in got] == list(range(30))
    assert all(b.t > a.t for a, b in zip(got, got[1:]))
    for s in got:
        assert [bits(v) for v in s.ai] == [bits(v) for v in ai_of(s.seq)]
    assert dev.rx_errors == []


def test_device_status_bit_is_a_device_fault(rig):
    dev, daq = rig.opened()
    dev.emit(1)
    dev.emit(1, status=int(DeviceStatus.WATCHDOG_TRIPPED))
    daq.read(1.0)
    with pytest.raises(DeviceFault, match="WATCHDOG_TRIPPED") as ei:
        daq.read(1.0)
    assert ei.value.sample.seq == 1


def test_seq_wraps_around_32_bits(rig):
    dev, daq = rig.opened()
    for raw in (0xFFFFFFFE, 0xFFFFFFFF, 0, 1, 2):
        dev.emit(1, seq=raw)
    got = [daq.read(1.0) for _ in range(5)]     # SampleCheck raises on a backwards or skipped seq
    assert [s.seq for s in got] == [0xFFFFFFFE + k for k in range(5)]
    assert [bits(v) for v in got[3].ai] == [bits(v) for v in ai_of(1)]


def test_backwards_or_repeated_raw_seq_is_stale_not_a_wrap(rig):
    """Only a step back by more than half the 32-bit range is a wrap; a small one is stale."""
    dev, daq = rig.opened()
    for raw in (0, 1, 2, 1, 2, 3):
        dev.emit(1, seq=raw)
    assert [daq.read(1.0).seq for _ in range(3)] == [0, 1, 2]
    with pytest.raises(StaleSample, match="went backwards 2 → 1"):
        daq.read(1.0)
    with pytest.raises(StaleSample, match="seq 2 repeats"):
        daq.read(1.0)
    assert daq.read(1.0).seq == 3


def test_seq_restarts_after_reopen(rig):
    dev, daq = rig.opened()
    for raw in (0xFFFFFFFF, 0):
        dev.emit(1, seq=raw)
    assert [daq.read(1.0).seq for _ in range(2)] == [0xFFFFFFFF, 1 << 32]
    daq.close()
    daq.open()                                   # START: the device's seq restarts at 0
    dev.emit(1)
    assert daq.read(1.0).seq == 0


def test_non_sample_frames_during_stream_are_ignored(rig):
    dev, daq = rig.opened()
    dev.send(F.info(INFO) + F.frame(F.STOP))
    dev.emit(1)
    assert daq.read(1.0).seq == 0
    assert daq.link_errors == 0


# ---- write / close ---------------------------------------------------------------------------

def test_write_sends_exactly_those_volts_and_word(rig):
    dev, daq = rig.opened()
    cmds = [([1.25, -0.1], 0b101), ([-10.0, 1e-300], 0xFF), ([math.pi, -0.0], 0)]
    for ao, do in cmds:
        daq.write(ao, do)
    dev.wait_for(lambda: len(dev.commands()) == 1 + len(cmds))
    got = dev.commands()[1:]
    for (ao, do), (volts, gdo) in zip(cmds, got):
        assert [bits(v) for v in volts] == [bits(v) for v in ao]
        assert gdo == do
    with pytest.raises(ValueError, match="bits beyond"):
        daq.write([0.0, 0.0], 1 << 8)            # the contract's check: nothing is sent
    time.sleep(0.02)
    assert len(dev.commands()) == 1 + len(cmds)


def test_close_sends_zero_then_stop_and_releases_the_port(rig):
    dev, daq = rig.opened(period=1e-3)
    daq.write([2.0, -3.0], 0b11)
    daq.read(0.5)
    daq.close()
    assert not daq.is_open
    dev.wait_for(lambda: dev.kinds()[-1:] == [F.STOP] and len(dev.received) >= 6)
    assert dev.kinds() == [F.STOP, F.HELLO, F.START, F.CMD, F.CMD, F.CMD, F.STOP]
    volts, do = dev.commands()[-1]
    assert volts == [0.0, 0.0] and do == 0
    assert not dev.streaming
    assert port_is_free(rig)
    with pytest.raises(NotOpen):
        daq.read(0.1)
    daq.close()                                  # idempotent: nothing more is sent
    time.sleep(0.02)
    assert len(dev.received) == 7
    # reopening works, with this DAQ and with another one on the same port
    daq.open()
    assert daq.read(0.5).seq == 0
    daq.close()
    other = rig.daq()
    other.open()
    assert other.read(0.5).seq == 0
    other.close()
    assert port_is_free(rig)


def test_second_open_of_a_held_port_is_disconnected(rig):
    rig.start()
    daq = rig.daq()
    daq.open()
    other = rig.daq()
    with pytest.raises(Disconnected, match=f"cannot open {rig.path}"):
        other.open()
    assert not other.is_open and daq.is_open


def test_context_manager_closes_on_error(rig):
    dev = rig.start()
    with pytest.raises(RuntimeError, match="boom"):
        with rig.daq() as daq:
            daq.write([1.0, 1.0], 1)
            raise RuntimeError("boom")
    dev.wait_for(lambda: len(dev.received) == 7)
    assert dev.kinds() == [F.STOP, F.HELLO, F.START, F.CMD, F.CMD, F.CMD, F.STOP]
    assert dev.commands()[-1] == ([0.0, 0.0], 0)
    assert port_is_free(rig)


# ---- open failures -----------------------------------------------------------------------------

MISMATCHES = {
    # name: (device INFO, rig kwargs, text the message must contain)
    "n_ai": (replace(INFO, n_ai=3), {}, "has 3 analog inputs, the rig file's wiring needs 2"),
    "n_ao": (replace(INFO, n_ao=1), {}, "has 1 analog outputs, the rig file's wiring needs 2"),
    "n_do too small": (replace(INFO, n_do=4), {},
                       "has 4 digital outputs, the rig file's wiring needs 8"),
    "watchdog": (replace(INFO, watchdog_s=0.25), {}, "has a 0.25-s watchdog, the rig file says "
                                                    "wiring.watchdog = 0.1 s"),
    "sample rate": (replace(INFO, sample_rate_hz=500.0), {},
                    "samples at 500 Hz, the host needs 1000 Hz (one sample per loop tick)"),
    "old version": (replace(INFO, version=1), {}, "speaks protocol version 1, labrig speaks 2"),
    "new version": (replace(INFO, version=3), {}, "speaks protocol version 3, labrig speaks 2"),
    "another rig": (replace(INFO, rig="steel-beam"), {"rig": "solar-panel"},
                    "serves rig 'steel-beam', the rig file is 'solar-panel'"),
    "no rig": (INFO, {"rig": "solar-panel"},
               "does not say which rig it serves, the rig file is 'solar-panel'"),
}


@pytest.mark.parametrize("name", list(MISMATCHES))
def test_info_mismatch_is_link_protocol_and_open_fails_cleanly(rig, name):
    info, kw, text = MISMATCHES[name]
    dev = rig.start(info)
    daq = rig.daq(**kw)
    with pytest.raises(DAQFault) as ei:
        daq.open()
    e = ei.value
    assert type(e) is LinkProtocol
    msg = str(e)
    assert text in msg and rig.path in msg and "fake labrig µC" in msg
    assert "\n" not in msg
    assert not daq.is_open
    assert port_is_free(rig)
    dev.wait_kinds(F.STOP, F.HELLO)
    time.sleep(0.02)
    assert dev.kinds() == [F.STOP, F.HELLO]      # no START, no CMD: the device never armed
    with pytest.raises(NotOpen):
        daq.write([0.0, 0.0], 0)


def test_no_answer_to_hello_is_disconnected(rig):
    dev = rig.start(on_hello=lambda v: b"")
    daq = rig.daq(open_timeout=0.2)
    t0 = time.monotonic()
    with pytest.raises(Disconnected) as ei:
        daq.open()
    elapsed = time.monotonic() - t0
    assert type(ei.value) is Disconnected
    assert rig.path in str(ei.value) and "0.2 s" in str(ei.value)
    assert 0.15 <= elapsed < 1.0
    assert not daq.is_open and port_is_free(rig)
    assert dev.kinds() == [F.STOP, F.HELLO]


def test_no_device_at_all_is_disconnected(rig):
    daq = rig.daq(open_timeout=0.1)              # nothing reads the master: silence
    with pytest.raises(Disconnected, match=rig.path):
        daq.open()
    assert port_is_free(rig)


@pytest.mark.parametrize("garbage", [b"AT OK\r\n", b"\xa5\x5a\x99\x00\x00\x00", bytes(range(40))])
def test_garbage_instead_of_info_is_link_protocol(rig, garbage):
    rig.start(on_hello=lambda v: garbage)
    daq = rig.daq(open_timeout=0.5)
    with pytest.raises(LinkProtocol) as ei:
        daq.open()
    msg = str(ei.value)
    assert rig.path in msg and garbage[:16].hex(" ") in msg and "\n" not in msg
    assert not daq.is_open and port_is_free(rig)


def test_tail_of_an_old_stream_frame_before_info_is_tolerated(rig):
    tail = F.sample(77, 1.0, 0, 0, [0.0, 0.0])[15:]
    rig.start(on_hello=lambda v: tail + F.info(replace(INFO, device_now=FakeDevice.clock())))
    daq = rig.daq()
    daq.open()


def test_bad_port_path_is_disconnected():
    path = "/dev/does-not-exist/labrig-tty"
    daq = SerialDAQ(path, n_ai=2, n_ao=2, n_do=8, watchdog_s=0.1)
    with pytest.raises(Disconnected) as ei:
        daq.open()
    assert type(ei.value) is Disconnected and path in str(ei.value)
    assert not daq.is_open


# ---- faults while streaming -------------------------------------------------------------------

def test_corrupt_frame_in_stream_is_link_protocol_then_resyncs(rig):
    dev, daq = rig.opened()
    dev.emit(5)
    assert [daq.read(1.0).seq for _ in range(5)] == [0, 1, 2, 3, 4]
    bad = bytearray(F.sample(5, FakeDevice.clock(), 0, 5, ai_of(5)))
    bad[10] ^= 0x40                              # one bit of seq 5's timestamp
    dev.send(bytes(bad))
    dev.emit(1, seq=6)
    with pytest.raises(LinkProtocol) as ei:
        daq.read(1.0)
    msg = str(ei.value)
    assert "SAMPLE frame with a bad CRC" in msg
    assert bytes(bad[:16]).hex(" ") in msg
    assert "after sample seq 4" in msg and rig.path in msg and "\n" not in msg
    assert daq.link_errors == 1
    with pytest.raises(DroppedSamples) as ei2:   # resynced: the next good frame is seq 6
        daq.read(1.0)
    assert ei2.value.count == 1 and ei2.value.sample.seq == 6


def test_sample_with_wrong_channel_count_is_link_protocol(rig):
    dev, daq = rig.opened()
    dev.emit(1, ai=[1.0, 2.0, 3.0])
    with pytest.raises(LinkProtocol, match="SAMPLE with 3 analog inputs .* expected 2"):
        daq.read(1.0)


def test_no_sample_within_timeout_is_read_timeout(rig):
    rig.start()                                  # on-demand device: nothing is streamed
    daq = rig.daq()
    daq.open()
    t0 = time.monotonic()
    with pytest.raises(ReadTimeout) as ei:
        daq.read(0.05)
    elapsed = time.monotonic() - t0
    assert ei.value.timeout_s == 0.05
    assert rig.path in str(ei.value) and "0.05 s" in str(ei.value)
    assert 0.04 <= elapsed < 0.5
    rig.device.emit(1)
    assert daq.read(1.0).seq == 0                # a timeout does not break the link


def test_device_hang_up_is_disconnected(rig):
    """The master closed: on Linux the slave then reads EOF and writes fail with EIO."""
    rig.start(period=1e-3)
    daq = rig.daq()
    daq.open()
    daq.read(0.5)
    rig.hang_up()
    with pytest.raises(Disconnected) as ei:
        for _ in range(1000):                    # samples already buffered come first
            daq.read(0.5)
    assert type(ei.value) is Disconnected
    assert f"{rig.path} closed" in str(ei.value)
    with pytest.raises(Disconnected):  # the zero write fails: re-raised, port still released
        daq.close()
    assert not daq.is_open
    assert port_is_free(rig)


def _arrived(daq: SerialDAQ, n: int, timeout: float = 2.0) -> None:
    """Wait until n SAMPLE frames' bytes are in the host's input (without reading them)."""
    import fcntl
    import termios

    need = n * len(F.sample(0, 0.0, 0, 0, ai_of(0)))
    deadline = time.monotonic() + timeout
    buf = bytearray(4)
    while time.monotonic() < deadline:
        fcntl.ioctl(daq._fd, termios.FIONREAD, buf)
        if int.from_bytes(buf, "little") + daq._parser.buffered >= need:
            return
        time.sleep(0.002)
    raise AssertionError(f"{n} samples did not arrive")


def test_discard_buffered_drops_what_arrived_and_the_next_read_is_the_next_sample(rig):
    dev, daq = rig.opened()
    dev.emit(4)
    _arrived(daq, 4)
    assert daq.discard_buffered() == 4
    dev.emit(1)
    s = daq.read(1.0)                          # seq 4 after 0..3 dropped: no DroppedSamples
    assert s.seq == 4 and daq.next_sample_time() == pytest.approx(s.t + 1.0 / INFO.sample_rate_hz)
    assert daq.discard_buffered() == 0


def test_skip_to_newest_keeps_only_the_newest_for_the_next_read(rig):
    dev, daq = rig.opened()
    dev.emit(1)
    assert daq.read(1.0).seq == 0
    dev.emit(5)
    _arrived(daq, 5)
    assert daq.skip_to_newest() == 4           # seq 1..4 skipped
    assert daq.read(1.0).seq == 5              # the newest, then the stream goes on
    dev.emit(1)
    assert daq.read(1.0).seq == 6
    dev.emit(1)
    _arrived(daq, 1)
    assert daq.skip_to_newest() == 0           # one waiting: nothing skipped, and it is not lost
    assert daq.read(1.0).seq == 7


def test_link_errors_count_across_reopens_and_a_failed_open_leaves_no_info(rig):
    dev, daq = rig.opened()
    dev.send(b"\x00\x01garbage")
    dev.emit(1)
    with pytest.raises(LinkProtocol):
        daq.read(1.0)
    assert daq.link_errors == 1
    daq.close()
    daq.open()
    assert daq.link_errors == 1                # counted since the DAQ was built
    daq.close()
    rig2 = Rig()
    try:
        rig2.start(replace(INFO, n_ai=7))
        bad = rig2.daq()
        with pytest.raises(LinkProtocol):
            bad.open()
        # the rig file's, not the device's
        assert bad.info is None and bad.sample_clock_hz == 1000.0
    finally:
        rig2.close()


def test_a_sample_stamped_in_the_future_or_with_nan_volts_is_link_protocol(rig):
    dev, daq = rig.opened()
    dev.emit(1)
    assert daq.read(1.0).seq == 0
    dev.send(F.sample(1, FakeDevice.clock() + 3000.0, 0, 0, ai_of(1)))
    with pytest.raises(LinkProtocol, match=r"SAMPLE seq 1 .* s ahead of the host clock"):
        daq.read(1.0)
    dev.send(F.sample(2, FakeDevice.clock(), 0, 0, [float("nan"), 1.0]))
    with pytest.raises(LinkProtocol,
                       match=r"SAMPLE seq 2 .* volts that are not numbers: \[nan, 1.0\]"):
        daq.read(1.0)
    dev.send(F.sample(3, float("inf"), 0, 0, ai_of(3)))
    with pytest.raises(LinkProtocol, match="SAMPLE seq 3 .* stamped inf s"):
        daq.read(1.0)


def test_an_info_with_a_clock_that_is_not_a_number_is_link_protocol(rig):
    rig.start(on_hello=lambda v: F.info(replace(INFO, device_now=float("nan"))))
    daq = rig.daq()
    with pytest.raises(LinkProtocol, match="reports a clock of nan in its INFO"):
        daq.open()
    assert not daq.is_open and port_is_free(rig)


def test_a_sample_with_status_bits_is_never_skipped_or_discarded_unseen(rig):
    dev, daq = rig.opened()
    dev.emit(1)
    daq.read(1.0)
    dev.emit(1)
    dev.emit(1, status=int(DeviceStatus.WATCHDOG_TRIPPED))
    dev.emit(2)
    _arrived(daq, 4)
    daq.skip_to_newest()
    with pytest.raises(DeviceFault):
        daq.read(1.0)                           # the faulted sample, not the newest
    dev.emit(1, status=int(DeviceStatus.AMP_FAULT))
    dev.emit(1)
    _arrived(daq, 2)
    daq.discard_buffered()
    with pytest.raises(DeviceFault):
        daq.read(1.0)


def test_a_port_without_a_file_descriptor_is_disconnected_in_one_line():
    daq = SerialDAQ("loop://", n_ai=2, n_ao=2, n_do=8, watchdog_s=0.1)
    with pytest.raises(Disconnected) as ei:
        daq.open()
    assert "cannot use loop://" in str(ei.value) and "\n" not in str(ei.value) and not daq.is_open


# ---- identify, fixture, keep_safe ------------------------------------------------------------

def test_identify_says_who_is_there_without_starting_the_stream(rig):
    dev = rig.start(replace(INFO, rig="solar-panel", emulated=True))
    daq = rig.daq(rig="solar-panel")
    info = daq.identify()
    assert (info.rig, info.emulated, info.name, info.version) == ("solar-panel", True,
                                                                  "fake labrig µC", F.VERSION)
    dev.wait_kinds(F.STOP, F.HELLO)
    time.sleep(0.02)
    assert dev.kinds() == [F.STOP, F.HELLO]           # no START, no CMD: left stopped at 0 V
    assert not daq.is_open and port_is_free(rig)
    daq.open()                                        # and the port opens as usual afterwards
    assert daq.is_open and daq.info.rig == "solar-panel"


def test_identify_refuses_what_open_refuses(rig):
    rig.start(replace(INFO, rig="steel-beam"))
    with pytest.raises(LinkProtocol,
                       match="serves rig 'steel-beam', the rig file is 'solar-panel'"):
        rig.daq(rig="solar-panel").identify()
    assert port_is_free(rig)
    with pytest.raises(Disconnected, match="no labrig device answered"):
        rig.daq(open_timeout=0.1, port=_silent_pty(rig)).identify()


def _silent_pty(rig: Rig) -> str:
    """A second pty nobody answers on (its master kept open and silent until the test ends)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    rig.extra_fds = getattr(rig, "extra_fds", []) + [master, slave]
    return os.ttyname(slave)


EMULATED = replace(INFO, emulated=True, rig="solar-panel")


def _acking(dev_ref: list, extra: int = 3, result: int = 0, why: str = ""):
    """A fixture answer: ``extra`` samples taken before the point was set, then the ACK."""
    def answer(op: str, value: float, direction: int) -> bytes:
        dev = dev_ref[0]
        dev.fixtures = getattr(dev, "fixtures", []) + [(op, value, direction)]
        out = b""
        for _ in range(extra):
            out += dev._sample_frame(dev.seq)
            dev.seq += 1
        return out + F.ack(F.FIXTURE, result, dev.seq, why)
    return answer


def test_fixture_drops_the_samples_before_the_ack_and_the_next_read_is_fresh(rig):
    ref: list = []
    dev = rig.start(EMULATED, on_fixture=_acking(ref))
    ref.append(dev)
    daq = rig.daq()
    daq.open()
    dev.emit(5)
    for k in range(2):                                # two read; three stay buffered, old
        assert daq.read(0.5).seq == k
    first = daq.fixture("angle", -0.25, -1)
    assert dev.fixtures == [("angle", -0.25, -1)]
    assert first == 8                                 # 5 emitted + 3 before the ACK
    dev.emit(2)
    # no DroppedSamples for the gap: it was the fixture's
    s = daq.read(0.5)
    assert s.seq == first and daq.read(0.5).seq == first + 1


def test_fixture_with_a_status_sample_before_the_ack_keeps_it_for_the_next_read(rig):
    ref: list = []

    def answer(op, value, direction):
        dev = ref[0]
        out = dev._sample_frame(dev.seq, status=int(DeviceStatus.AMP_FAULT))
        dev.seq += 1
        return out + F.ack(F.FIXTURE, 0, dev.seq)

    dev = rig.start(EMULATED, on_fixture=answer)
    ref.append(dev)
    daq = rig.daq()
    daq.open()
    daq.fixture("load", 1.5)
    with pytest.raises(DeviceFault, match="AMP_FAULT"):
        daq.read(0.5)


def test_fixture_is_never_sent_to_a_device_that_is_not_emulated(rig):
    dev = rig.start()                                 # INFO without the EMULATED flag
    daq = rig.daq()
    daq.open()
    with pytest.raises(RuntimeError, match="not an emulator"):
        daq.fixture("rest")
    daq.write([0.0, 0.0], 0)
    dev.wait_kinds(F.STOP, F.HELLO, F.START, F.CMD, F.CMD)     # no FIXTURE among them


def test_a_fixture_ignored_or_refused_is_link_protocol_and_the_link_stays_fed(rig):
    dev = rig.start(EMULATED)                         # emulated, but ignores FIXTURE: no ACK
    daq = rig.daq()
    daq.open()
    with pytest.raises(LinkProtocol, match="no ACK of the fixture rest 0 .* within 0.3 s"):
        daq.fixture("rest", timeout=0.3)
    # after open's own zero CMD: the waits' keep-alives
    zeros = [c for c in dev.commands()[1:]]
    assert zeros and all(c == ([0.0, 0.0], 0) for c in zeros)
    rig2 = Rig()
    try:
        ref: list = []
        dev2 = rig2.start(EMULATED,
                          on_fixture=_acking(ref, extra=0, result=1, why="sim fixture: no"))
        ref.append(dev2)
        d2 = rig2.daq()
        d2.open()
        with pytest.raises(LinkProtocol,
                           match="refused the fixture deflection 0.01 .*sim fixture: no"):
            d2.fixture("deflection", 0.01)
    finally:
        rig2.close()


def test_keep_safe_writes_zero_outputs_drops_samples_and_the_next_read_is_fresh(rig):
    dev = rig.start(period=1e-3)                      # streams on its own clock
    daq = rig.daq()
    daq.open()
    daq.write([1.0, -2.0], 3)                         # some outputs live before the wait
    for _ in range(3):
        daq.read(0.5)
    before = len(dev.commands())
    with daq.keep_safe() as hold:
        time.sleep(0.5)                               # five watchdog times
        t_end = time.monotonic()
    after = dev.commands()[before:]
    assert hold.writes >= 1 and hold.dropped >= 1
    assert after and all(c == ([0.0, 0.0], 0) for c in after)      # 0 V, every digital output low
    s = daq.read(0.5)                                 # no DroppedSamples for the pause's gap
    assert s.t > t_end - 0.05                         # taken at the end of the wait, not ~0.5 s old
    assert daq.read(0.5).seq == s.seq + 1


def test_keep_safe_raises_on_exit_what_the_link_did_meanwhile(rig):
    rig.start(period=1e-3)
    daq = rig.daq()
    daq.open()
    with pytest.raises(Disconnected):
        with daq.keep_safe():
            rig.hang_up()                             # the device goes away during the wait
            time.sleep(0.3)
