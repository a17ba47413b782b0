"""SLCAN over a real pseudo-terminal: the host's bus (python-can's stock ``slcanBus`` and the
bulk-reading :class:`drivers.can.slcan.FastSlcanBus`) against the adapter's side,
:class:`labrig.sim.slcan_device.SlcanDeviceBus`, in this process.

The truth is the Lawicel protocol's bytes, written out by hand here (the wire tests read and write
the pty's slave directly, without python-can), and the frames one side was handed to send. Where
the device must answer while the host waits (``V``/``N``), a thread plays the node and is stopped
by the test. Speed is ``benchmarks/slcan.py``'s, not a test's.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
import select
import struct
import threading
import time

import can
import pytest
from can.interfaces.slcan import slcanBus

from drivers.can.slcan import FastSlcanBus
from labrig.sim.emulator import open_pty
from labrig.sim.slcan_device import SlcanDeviceBus, decode, encode

HOSTS = {"stock": slcanBus, "fast": FastSlcanBus}
RECV_S = 2.0          # a guard against a hang, never a figure: every frame is on its way already


def open_host(cls, port: str, bitrate: int = 1_000_000):
    return cls(port, bitrate=bitrate, sleep_after_open=0)


def until(cond, step) -> bool:
    """Run ``step`` (a short recv that makes progress) until ``cond()`` holds, or RECV_S passed;
    whether it holds. A guard for a loaded machine, not a figure: bytes on a pty arrive soon, not
    at once."""
    deadline = time.monotonic() + RECV_S
    while not cond() and time.monotonic() < deadline:
        step()
    return cond()


@contextlib.contextmanager
def link(cls=FastSlcanBus, **device_kw):
    """A device on a new pty and a host of ``cls`` open on it; both shut down after."""
    dev = SlcanDeviceBus.on_new_pty(**device_kw)
    try:
        host = open_host(cls, dev.port)
        try:
            assert until(lambda: len(dev.commands) == 5, lambda: dev.recv(0.01))   # the open
            host.recv(0.05)          # the host takes the five OK replies (or later ones do)
            yield host, dev
        finally:
            if not host._is_shutdown:    # the stock driver's shutdown is not idempotent
                host.shutdown()
    finally:
        dev.shutdown()


@contextlib.contextmanager
def node_thread(dev: SlcanDeviceBus):
    """The device's reader, as the emulated node's loop runs it: answers every command; frames it
    receives are kept in ``got``."""
    got: list[can.Message] = []
    stop = threading.Event()

    def run():
        while not stop.is_set():
            m = dev.recv(0.01)
            if m is not None:
                got.append(m)

    t = threading.Thread(target=run, name="slcan device", daemon=True)
    t.start()
    try:
        yield got
    finally:
        stop.set()
        t.join(5.0)
        assert not t.is_alive()


def frames_to_check() -> list[can.Message]:
    """Standard and extended identifiers at both ends of their range, DLC 0–8 with random data,
    remote frames of every DLC."""
    rng = random.Random(16)
    out = []
    for ext, ids in ((False, (0x000, 0x080, 0x123, 0x7FF)),
                     (True, (0x0, 0x7FF, 0x800, 0x12345678, 0x1FFFFFFF))):
        for ident in ids:
            for dlc in range(9):
                data = bytes(rng.randrange(256) for _ in range(dlc))
                out.append(can.Message(arbitration_id=ident, is_extended_id=ext, data=data))
                out.append(can.Message(arbitration_id=ident, is_extended_id=ext,
                                       is_remote_frame=True, dlc=dlc))
    return out


def same_frame(got: can.Message | None, sent: can.Message) -> tuple:
    assert got is not None, f"{sent} did not arrive"
    return ((got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc,
             bytes(got.data)),
            (sent.arbitration_id, sent.is_extended_id, sent.is_remote_frame, sent.dlc,
             bytes(sent.data)))


# -- the open sequence and the Lawicel bytes -------------------------------------------------------

@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
@pytest.mark.parametrize("bitrate, code", [(1_000_000, b"S8"), (500_000, b"S6")])
def test_python_cans_open_sequence_is_accepted(host_cls, bitrate, code):
    dev = SlcanDeviceBus.on_new_pty()
    try:
        assert not dev.is_open
        host = open_host(host_cls, dev.port, bitrate)
        try:
            assert until(lambda: len(dev.commands) == 5, lambda: dev.recv(0.01))
            # python-can 4.6.1: close, bitrate, empty data bitrate, open (set_bitrate), open
            assert list(dev.commands) == [b"C", code, b"", b"O", b"O"]
            assert dev.is_open and not dev.listen_only
            assert dev.bitrate == bitrate
            assert dev.garbage == dev.refused == 0
            assert host.recv(0.05) is None          # OK replies, no frame
            if isinstance(host, FastSlcanBus):
                assert host.garbage == host.nacks == 0
        finally:
            host.shutdown()
    finally:
        dev.shutdown()


def _raw_slave(port: str) -> int:
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    return fd


def _read_answer(fd: int, dev: SlcanDeviceBus, n: int, frames: list | None = None) -> bytes:
    """Let the device handle what was written, then read ``n`` answer bytes from the slave. The
    first frame the host sent, if any, is put in ``frames`` (the rest wait in ``dev.recv``)."""
    out = b""
    deadline = time.monotonic() + RECV_S
    while len(out) < n and time.monotonic() < deadline:
        m = dev.recv(0.01)
        if frames is None:
            assert m is None
        elif m is not None:
            frames.append(m)
        if select.select((fd,), (), (), 0.01)[0]:
            out += os.read(fd, 4096)
    return out


def test_device_speaks_lawicel_bytes():
    dev = SlcanDeviceBus.on_new_pty()
    fd = _raw_slave(dev.port)
    try:
        os.write(fd, b"t1232AABB\r")                 # a frame before the channel is open
        assert _read_answer(fd, dev, 1) == b"\a"
        os.write(fd, b"C\rS8\r\rO\rO\r")
        assert _read_answer(fd, dev, 5) == b"\r" * 5
        os.write(fd, b"S6\r")                         # a bitrate change while open: refused
        assert _read_answer(fd, dev, 1) == b"\a"
        os.write(fd, b"V\rN\rF\r")
        assert _read_answer(fd, dev, 13) == b"V1013\rNLR01\rF00\r"

        os.write(fd, b"t1232AABB\rT1FFFFFFF80102030405060708\rr7FF8\rR000000000\rt0800\r")
        got: list[can.Message] = []
        assert _read_answer(fd, dev, 10, got) == b"z\rZ\rz\rZ\rz\r"
        got += [dev.recv(0.0) for _ in range(3)]
        expect = [(0x123, False, False, 2, b"\xaa\xbb"),
                  (0x1FFFFFFF, True, False, 8, bytes(range(1, 9))),
                  (0x7FF, False, True, 8, b""),
                  (0x0, True, True, 0, b"")]
        for m, e in zip(got, expect):
            assert (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc,
                    bytes(m.data)) == e
        sync = dev.recv(0.0)                         # CANopen SYNC: COB-ID 0x080, DLC 0
        assert (sync.arbitration_id, sync.dlc, sync.is_extended_id) == (0x080, 0, False)

        dev.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x03"))
        dev.send(can.Message(arbitration_id=0x285, is_extended_id=False,
                             data=struct.pack("<4h", 32767, -32768, 1, -1)))
        dev.send(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b""))
        dev.send(can.Message(arbitration_id=0x705, is_extended_id=False, is_remote_frame=True,
                             dlc=1))
        want = b"t185103\rt2858FF7F00800100FFFF\rT1ABCDEF00\rr7051\r"
        assert _read_answer(fd, dev, len(want)) == want

        os.write(fd, b"C\r")
        assert _read_answer(fd, dev, 1) == b"\r"
        assert not dev.is_open
        dev.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x03"))
        assert dev.tx_closed == 1
        assert not select.select((fd,), (), (), 0.05)[0]   # nobody hears a closed channel
    finally:
        os.close(fd)
        dev.shutdown()


def test_encode_decode_refuse_what_slcan_cannot_carry():
    with pytest.raises(ValueError, match="11 bits"):
        encode(can.Message(arbitration_id=0x800, is_extended_id=False))
    with pytest.raises(ValueError, match="29 bits"):
        encode(can.Message(arbitration_id=0x20000000, is_extended_id=True))
    with pytest.raises(can.CanOperationError):
        encode(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
    for bad in (b"t12", b"t1231", b"t1231AABB", b"t8001AA", b"t12G1AA", b"t1239" + b"00" * 9,
                b"T200000001AA", b"T1234567", b"t 231AA", b"r1231AA", b"x1"):
        assert decode(bad) is None, bad


# -- frames both ways ------------------------------------------------------------------------------

def _sent_arrive_bit_exact(sender, receiver) -> None:
    """Every frame of ``frames_to_check`` sent by ``sender`` arrives at ``receiver``, bit for
    bit and in order, and nothing else."""
    frames = frames_to_check()
    for m in frames:
        sender.send(m)
    for m in frames:
        got, want = same_frame(receiver.recv(RECV_S), m)
        assert got == want
    assert receiver.recv(0.02) is None


@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
def test_frames_host_to_device_bit_exact(host_cls):
    with link(host_cls) as (host, dev):
        _sent_arrive_bit_exact(host, dev)
        assert dev.received == len(frames_to_check()) and dev.garbage == dev.refused == 0


@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
def test_frames_device_to_host_bit_exact(host_cls):
    with link(host_cls) as (host, dev):
        _sent_arrive_bit_exact(dev, host)
        assert dev.tx_dropped == 0


def burst_frame(i: int) -> can.Message:
    """Frame ``i`` of a burst: standard and extended mixed, DLC 2–8, its index in the data."""
    ext = i % 3 == 0
    ident = (i * 7919) & (0x1FFFFFFF if ext else 0x7FF)
    return can.Message(arbitration_id=ident, is_extended_id=ext,
                       data=struct.pack("<H", i) + bytes(range(i % 7)))


@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
def test_burst_of_2000_frames_device_to_host_complete_and_in_order(host_cls):
    n = 2000
    frames = [burst_frame(i) for i in range(n)]
    with link(host_cls) as (host, dev):
        errors: list[BaseException] = []

        def device():
            try:
                for m in frames:
                    dev.send(m, timeout=RECV_S)   # wait for room: the burst is the host's to read
            except BaseException as e:           # noqa: BLE001 — reported by the test below
                errors.append(e)

        # The node's reader runs meanwhile, as in the device process: it writes out what the
        # FIFO holds as the host makes room.
        with node_thread(dev):
            t = threading.Thread(target=device, name="slcan burst", daemon=True)
            t.start()
            try:
                got = []
                while len(got) < n:
                    m = host.recv(RECV_S)
                    if m is None:
                        break
                    got.append(m)
            finally:
                t.join(5.0)
        assert not t.is_alive() and not errors
        assert len(got) == n
        for g, m in zip(got, frames):
            a, b = same_frame(g, m)
            assert a == b
        assert dev.tx_dropped == 0 and dev.sent == n
        if isinstance(host, FastSlcanBus):
            assert host.garbage == 0


def test_a_host_that_stops_reading_loses_whole_frames_never_a_torn_one():
    n = 5000                         # ~80 KB: more than the pty's buffer and the device's FIFO
    frames = [burst_frame(i) for i in range(n)]
    with link() as (host, dev):
        for m in frames:
            dev.send(m)              # no timeout: a device does not wait for its host
        assert dev.tx_dropped > 0
        with pytest.raises(can.CanOperationError, match="not reading"):
            dev.send(frames[0], timeout=0.01)
        got = []
        with node_thread(dev):       # the FIFO drains as the host reads again
            while len(got) + dev.tx_dropped < n and (m := host.recv(RECV_S)) is not None:
                got.append(struct.unpack_from("<H", m.data)[0])
        assert host.garbage == 0                     # every line arrived whole
        assert got == sorted(got) and len(set(got)) == len(got)
        assert len(got) + dev.tx_dropped == n
        assert got[0] == 0                           # the oldest frames begun go out first


# -- garbage on the line ---------------------------------------------------------------------------

GARBAGE = [b"hello\r", b"t12\r", b"t12G1AA\r", b"t8001AA\r", b"T200000001AA\r",
           b"t1239" + b"00" * 9 + b"\r", b"t1232AA\r", b"t1231AABB\r", b"\x80\xff\xfe\r",
           b"t 231AA\r", b"t12\a", b"Z1\r", b"y" * 300 + b"\r"]


def test_garbage_from_the_device_is_counted_and_skipped(caplog):
    caplog.set_level(logging.WARNING, logger="drivers.can.slcan")
    valid = [can.Message(arbitration_id=0x180 + k, is_extended_id=False, data=bytes([k]))
             for k in range(len(GARBAGE) + 1)]
    with link() as (host, dev):
        for k, junk in enumerate(GARBAGE):
            dev.send(valid[k])
            dev.inject(junk)
        dev.send(valid[-1])
        dev.inject(b"z\rZ\r\r\a")                    # replies, and one BELL: no garbage
        for m in valid:
            a, b = same_frame(host.recv(RECV_S), m)
            assert a == b
        assert until(lambda: host.nacks == 1, lambda: host.recv(0.01))
        assert host.garbage == len(GARBAGE)
        assert host.last_garbage == GARBAGE[-1][:40]

        # A run longer than any line, with no terminator yet: skipped, counted once, and the
        # stream resumes after its end.
        dev.inject(b"q" * 1000)
        assert host.recv(0.05) is None
        dev.inject(b"more noise\r")
        dev.send(valid[0])
        a, b = same_frame(host.recv(RECV_S), valid[0])
        assert a == b
        assert host.garbage == len(GARBAGE) + 1
    warnings = [r for r in caplog.records if r.name == "drivers.can.slcan"]
    # one line for the first garbage, one for the first BELL, nothing per later line
    assert len(warnings) == 2
    assert all(dev.port in r.getMessage() and "\n" not in r.getMessage() for r in warnings)


def test_garbage_from_the_host_is_refused_and_counted():
    junk = b"hello\rt12G1AA\rt8001AA\rt1239" + b"00" * 9 + b"\r\x80\xff\rw" + b"x" * 300 + b"\r"
    n_junk = 6
    not_emulated = b"Z1\rY2\rM00000000\rd1231AA\r"
    with link() as (host, dev):
        host.serialPortOrig.write(junk + not_emulated)
        m = can.Message(arbitration_id=0x205, is_extended_id=False, data=b"\x01")
        host.send(m)
        a, b = same_frame(dev.recv(RECV_S), m)
        assert a == b
        assert dev.garbage == n_junk
        assert dev.refused == n_junk + 4
        assert until(lambda: host.nacks == n_junk + 4, lambda: host.recv(0.01))   # BELLs, z
        assert host.garbage == 0
        assert dev.is_open                           # the link goes on


# -- version, serial number, close -----------------------------------------------------------------

@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
def test_version_and_serial_number_with_a_frame_in_between(host_cls):
    with link(host_cls) as (host, dev):
        m = can.Message(arbitration_id=0x705, is_extended_id=False, data=b"\x05")
        dev.send(m)                  # arrives before the reply: put back for recv
        with node_thread(dev):
            assert host.get_version(RECV_S) == (10, 13)
            assert host.get_serial_number(RECV_S) == "LR01"
        a, b = same_frame(host.recv(RECV_S), m)
        assert a == b


@pytest.mark.parametrize("host_cls", HOSTS.values(), ids=HOSTS.keys())
def test_close_is_taken_and_nothing_is_sent_after_it(host_cls):
    with link(host_cls) as (host, dev):
        host.shutdown()
        if isinstance(host, FastSlcanBus):
            host.shutdown()          # twice: harmless (the stock driver writes C to a closed port)
        assert until(lambda: not dev.is_open, lambda: dev.recv(0.01))
        assert dev.commands[-1] == b"C"
        fd = _raw_slave(dev.port)
        try:
            dev.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x01"))
            assert dev.tx_closed == 1
            assert _read_answer(fd, dev, 1) == b"\r"       # the answer to C, and no frame
            assert not select.select((fd,), (), (), 0.05)[0]
        finally:
            os.close(fd)


def test_host_shutdown_releases_the_port_when_the_device_is_gone(caplog):
    caplog.set_level(logging.WARNING, logger="drivers.can.slcan")
    dev = SlcanDeviceBus.on_new_pty()
    host = open_host(FastSlcanBus, dev.port)
    try:
        dev.shutdown()               # the adapter unplugged: the pty's master closed
        with pytest.raises(can.CanOperationError, match="shut down"):
            dev.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x01"))
        with pytest.raises(can.CanOperationError, match="shut down"):
            dev.recv(0.0)
        # the end of the pty: an empty read after readiness (Linux), or EIO
        with pytest.raises(can.CanOperationError,
                           match=f"slcan {dev.port}: (the port hung up|read failed)"):
            host.recv(0.5)
    finally:
        host.shutdown()              # C cannot be written: logged, the port closed all the same
        dev.shutdown()
    assert not host.serialPortOrig.is_open
    msgs = [r.getMessage() for r in caplog.records if r.name == "drivers.can.slcan"]
    assert len(msgs) == 1 and "close command" in msgs[0] and dev.port in msgs[0]


def test_device_sees_the_host_go_and_a_new_one_come():
    master, slave, port = open_pty()
    dev = SlcanDeviceBus(master, port=port)          # the slave is held by no one but hosts
    try:
        host = open_host(FastSlcanBus, port)
        os.close(slave)
        try:
            assert until(lambda: dev.is_open, lambda: dev.recv(0.01))
        finally:
            host.shutdown()          # the last holder of the slave: the pty hangs up
        assert until(lambda: dev.hung_up, lambda: dev.recv(0.01))
        assert not dev.is_open and dev.recv(0.0) is None
        dev.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x01"))
        assert dev.tx_closed == 1

        host = open_host(FastSlcanBus, port)         # a new host on the same pty
        try:
            assert until(lambda: dev.is_open, lambda: dev.recv(0.01))
            assert not dev.hung_up
            m = can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x02")
            dev.send(m)
            a, b = same_frame(host.recv(RECV_S), m)
            assert a == b
        finally:
            host.shutdown()
    finally:
        dev.shutdown()


def test_a_port_without_a_descriptor_reads_through_pyserial():
    """pyserial's ``loop://`` (no file descriptor, as ``socket://``): what is written comes back;
    the open commands that come back are no frames (counted), the frame is one."""
    host = FastSlcanBus("loop://", bitrate=1_000_000, sleep_after_open=0)
    try:
        m = can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01\x02\x03")
        host.send(m)
        a, b = same_frame(host.recv(RECV_S), m)
        assert a == b
        assert host.garbage == 4                     # C, S8, O, O (the empty line is an OK)
        assert host.recv(0.0) is None
    finally:
        host.shutdown()


def fd_frames() -> list[can.Message]:
    """CAN FD frames, with and without bit-rate switch, at every FD length."""
    rng = random.Random(401)
    return [can.Message(arbitration_id=ident, is_extended_id=ext, is_fd=True,
                        bitrate_switch=brs, data=bytes(rng.randrange(256) for _ in range(n)))
            for ext, ident in ((False, 0x7FF), (True, 0x1ABCDEF)) for brs in (False, True)
            for n in (0, 1, 8, 12, 16, 20, 24, 32, 48, 64)]


def _wire(cls, frames: list[can.Message], together: bool) -> list[bytes]:
    """The writes a host of ``cls`` makes to its port for ``frames`` (``send`` each, or one
    ``send_frames``), after the open sequence: pyserial's ``loop://`` port (no descriptor: every
    write goes through the port's ``write``), its ``write`` recording them."""
    host = cls("loop://", bitrate=1_000_000, sleep_after_open=0)
    writes: list[bytes] = []
    try:
        host.serialPortOrig.write = lambda data: writes.append(bytes(data)) or len(data)
        if together:
            host.send_frames(frames)
        else:
            for m in frames:
                host.send(m)
        return writes
    finally:
        del host.serialPortOrig.write
        host.shutdown()


def test_fast_send_writes_the_stock_drivers_bytes():
    """FastSlcanBus formats frames itself: the same bytes as python-can's slcanBus, classic,
    remote and FD; ``send_frames`` writes exactly what one ``send`` each would."""
    frames = frames_to_check() + fd_frames()
    stock = _wire(slcanBus, frames, False)
    assert len(stock) == len(frames) and all(w.count(b"\r") == 1 for w in stock)
    assert _wire(FastSlcanBus, frames, False) == stock
    assert _wire(FastSlcanBus, frames, True) == [b"".join(stock)]


def test_send_frames_reach_the_device_in_order_each_acknowledged():
    with link() as (host, dev):
        frames = frames_to_check()
        host.send_frames(frames)
        for m in frames:
            got, want = same_frame(dev.recv(RECV_S), m)
            assert got == want
        assert dev.recv(0.02) is None and dev.received == len(frames)
        assert dev.garbage == dev.refused == 0
        # the device's z / Z replies, one a frame, are no frames for the host and no garbage
        assert host.recv(0.05) is None and host.garbage == host.nacks == 0


# -- the CAN backend across the pty ----------------------------------------------------------------

def test_the_can_daq_reaches_the_emulated_node_across_the_pty():
    """CanOpenDAQ on FastSlcanBus ↔ the emulated CiA 401 node (labrig.sim.can_node) on
    SlcanDeviceBus, its thread in this process: the SDO set-up, SYNC/TPDOs carrying the sim's
    volts, RPDOs reaching its outputs, and a close that leaves them at 0 V, disabled."""
    import dataclasses

    import drivers.can.objects as obj
    from drivers.can import CanOpenDAQ, CanSettings
    from labrig import config
    from labrig.sim.can_node import DEFAULT_SCALE, CanOpenNode
    from labrig.sim.daq import RigSim

    cfg = config.load("steel-beam")
    cfg = dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=2.0))
    identity = (0x0000ABCD, 0x00004010, 0x00010002, 0x12345678)
    enable, brake = 1 << 0, 1 << 1                   # steel-beam's wiring bits
    dev = SlcanDeviceBus.on_new_pty()
    sim = RigSim(cfg, seed=3)
    node = CanOpenNode(sim, dev, node_id=5, identity=identity).start()   # owns dev: shuts it
    hosts: list[FastSlcanBus] = []

    def bus():
        hosts.append(FastSlcanBus(dev.port, bitrate=1_000_000, sleep_after_open=0))
        return hosts[-1]

    settings = CanSettings(interface="slcan", channel=dev.port, node_id=5,
                           vendor_id=identity[0], product_code=identity[1],
                           revision=identity[2], serial_number=identity[3],
                           host_heartbeat_s=0.05, node_heartbeat_s=0.2, consumer_timeout_s=1.0,
                           # no SYNC missed on a loaded machine: what is checked is the data
                           sync_window_s=1.0)
    daq = CanOpenDAQ(settings, bus_factory=bus)
    try:
        daq.open()
        assert node.state == obj.STATE_OPERATIONAL
        for k in range(50):
            daq.write([1.5], enable | brake)
            before = node.last_sample
            s = daq.read(2 * RECV_S)
            # the node's thread notes the sample just after sending its TPDOs
            assert until(lambda b=before: node.last_sample is not b, lambda: time.sleep(0.0005))
            truth = node.last_sample
            assert truth is not None and s.seq == k
            assert s.ai.tolist() == pytest.approx(truth.ai.tolist(), abs=DEFAULT_SCALE / 2 + 1e-12)
            assert s.di == truth.di & 0xFF
        out = sim.outputs
        assert out.ao[0] == pytest.approx(1.5, abs=DEFAULT_SCALE) and out.amplifier_live
        daq.close()
        assert until(lambda: node.state == obj.STATE_PRE_OPERATIONAL, lambda: time.sleep(0.005))
        out = sim.outputs
        assert (out.ao, out.do, out.amplifier_live) == ((0.0,), 0, False)
        assert hosts[-1].garbage == 0 and dev.garbage == 0
    finally:
        daq.close()
        node.stop()
    assert node.error is None


# ---- the SYNC's reply as its place in the stream (CanOpenDAQ's cyclic read on FastSlcanBus) ------

@contextlib.contextmanager
def can_daq_on_pty(node_cls=None, settings_kw=None, **device_kw):
    """CanOpenDAQ on FastSlcanBus ↔ an emulated node (``node_cls``, CanOpenNode by default) on
    SlcanDeviceBus (``device_kw``) over a new pty, open; yields (daq, node, dev)."""
    import dataclasses

    from drivers.can import CanOpenDAQ, CanSettings
    from labrig import config
    from labrig.sim.can_node import CanOpenNode
    from labrig.sim.daq import RigSim

    cfg = config.load("steel-beam")
    cfg = dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=2.0))
    dev = SlcanDeviceBus.on_new_pty(**device_kw)
    node = (node_cls or CanOpenNode)(RigSim(cfg, seed=5), dev, node_id=5).start()
    settings = CanSettings(interface="slcan", channel=dev.port, node_id=5,
                           host_heartbeat_s=0.05, node_heartbeat_s=0.2, consumer_timeout_s=1.0,
                           sync_window_s=1.0,      # no SYNC missed on a loaded machine
                           **(settings_kw or {}))
    daq = CanOpenDAQ(settings, bus_factory=lambda: FastSlcanBus(dev.port, bitrate=1_000_000,
                                                                sleep_after_open=0))
    try:
        daq.open()
        yield daq, node, dev
    finally:
        daq.close()
        node.stop()
    assert node.error is None


def _fresh(daq, node, k: int):
    """One tick (write, read) whose sample must be the node's newest (the SYNC it just took)."""
    from labrig.sim.can_node import DEFAULT_SCALE

    daq.write([0.0], 0)
    s = daq.read(2 * RECV_S)
    truth = node.last_sample
    assert s.seq == k
    assert s.ai.tolist() == pytest.approx(truth.ai.tolist(), abs=DEFAULT_SCALE / 2 + 1e-12)
    return s


@pytest.mark.parametrize("reply", [None, b"\r"], ids=["z", "cr"])
def test_a_tpdo_that_comes_before_the_syncs_reply_is_dropped_as_late(reply):
    """A stale TPDO2 (all counts at full scale: no sample of the rig at rest reads that) put on
    the line after one tick, before the host's next SYNC: the host reads it before the adapter's
    reply to that SYNC, so it answered an earlier SYNC and is dropped; the sample is the one
    the node took at the SYNC. With Lawicel's ``z`` and CANable 2's bare ``\\r`` alike."""
    import drivers.can.objects as obj

    stale = encode(can.Message(arbitration_id=obj.tpdo2(5), data=b"\xff\x7f" * 4,
                               is_extended_id=False))
    with can_daq_on_pty(frame_reply=reply) as (daq, node, dev):
        assert daq._marked        # the reply marks the SYNC: no look at the port before it
        _fresh(daq, node, 0)
        for k in range(1, 6):
            dev.inject(stale)
            _fresh(daq, node, k)
        assert daq.late_tpdos == 5


def test_a_tpdo_sent_twice_is_never_the_next_syncs_sample():
    """A node that sends each TPDO2 twice (the copy carries full-scale counts): the copy comes
    after the host has its sample, so it waits until the next read, before that SYNC's reply:
    dropped, every tick; each sample is the node's own at its SYNC."""
    import drivers.can.objects as obj
    from labrig.sim.can_node import CanOpenNode

    class Twice(CanOpenNode):
        def _sync(self) -> None:
            super()._sync()
            if self.state == obj.STATE_OPERATIONAL:
                self._send(obj.tpdo2(self.node_id), b"\xff\x7f" * 4)

    with can_daq_on_pty(Twice) as (daq, node, dev):
        assert daq._marked
        for k in range(20):
            _fresh(daq, node, k)
        assert daq.late_tpdos >= 19


def test_an_adapter_that_does_not_answer_frames_is_read_with_a_look_before_sync():
    """No reply to frames (``frame_reply=b""``): the SYNC's place in the stream is unknown, so
    the host looks at the port before each SYNC and drops the TPDOs waiting there."""
    import drivers.can.objects as obj

    stale = encode(can.Message(arbitration_id=obj.tpdo2(5), data=b"\xff\x7f" * 4,
                               is_extended_id=False))
    with can_daq_on_pty(frame_reply=b"") as (daq, node, dev):
        assert not daq._marked
        _fresh(daq, node, 0)
        for k in range(1, 4):
            dev.inject(stale)
            # the injected line reaches the host's port before it looks: wait for it there
            assert until(lambda: select.select((daq._bus._fd,), (), (), 0)[0],
                         lambda: time.sleep(0.001))
            _fresh(daq, node, k)
        assert daq.late_tpdos == 3


def _truths(seed: int, volts: list[float], enable: int):
    """The samples of a fresh RigSim (the node's rig, its seed) driven as the node drives its own:
    each SYNC samples, then the command held for it is applied (RPDO2, type 1: one period after
    the sample it answers); the digital outputs applied at once after the first sample (RPDO1).
    Returned for that one-period delay and, to show the test can tell, for none."""
    import dataclasses

    from labrig import config
    from labrig.sim.daq import RigSim

    cfg = config.load("steel-beam")
    cfg = dataclasses.replace(cfg, wiring=dataclasses.replace(cfg.wiring, watchdog=2.0))
    out = []
    for delay in (1, 0):
        sim = RigSim(cfg, seed=seed)
        sim.open()
        got = []
        for k in range(len(volts)):
            if delay == 0:
                sim.write([volts[k - 1] if k else 0.0], enable if k else 0)
            got.append(sim._read(1.0).ai.tolist())
            if delay == 1:
                sim.write([volts[k - 1] if k else 0.0], enable if k else 0)
                if k == 0:
                    sim.write([0.0], enable)
        sim.close()
        out.append(got)
    return out


def test_the_command_goes_out_with_the_next_sync_and_acts_one_period_after_its_sample():
    """``command_at_sync``: a tick's command (RPDO2, synchronous) rides in the next read's one
    write, before the SYNC, and the node applies it at that SYNC, after sampling: the samples are
    exactly those of the simulated rig with each command applied one period after the sample it
    answers (and not those of the command applied at once)."""
    from labrig.sim.can_node import DEFAULT_SCALE

    enable = 1 << 0 | 1 << 1
    counts = [round((9.0 if (k // 40) % 2 else -9.0) / DEFAULT_SCALE) for k in range(240)]
    volts = [c * DEFAULT_SCALE for c in counts]
    delayed, at_once = _truths(5, volts, enable)
    with can_daq_on_pty(settings_kw={"command_at_sync": True}) as (daq, node, dev):
        assert daq._marked
        writes0 = daq._bus.frames_out
        got = []
        for k in range(len(volts)):
            got.append(daq.read(2 * RECV_S).ai.tolist())
            daq.write([volts[k]], enable)
        # one write a tick: the pending RPDO2 (+ heartbeat) and SYNC go out together
        assert daq._bus.frames_out - writes0 < 2.5 * len(volts)
    half = DEFAULT_SCALE / 2 + 1e-12
    for k, (g, want) in enumerate(zip(got, delayed, strict=True)):
        assert g == pytest.approx(want, abs=half), k
    assert any(g != pytest.approx(w, abs=half) for g, w in zip(got, at_once, strict=True))


def test_with_the_command_at_sync_a_stop_and_a_close_put_the_node_at_0_v_at_once():
    """``command_at_sync``: a tick's command is held by the node until the next SYNC, but a stop
    (0 V and the amplifier off, after a read, as the loop's safe state is) is applied without
    one, and so is close's 0 V after a tick's command: the node's own outputs say so."""
    import drivers.can.objects as obj
    from labrig.sim.can_node import CanOpenNode

    class Recording(CanOpenNode):       # the commands the node applies from RPDO2, in order
        def _apply_rpdo(self, cob, data):
            super()._apply_rpdo(cob, data)
            if cob == obj.rpdo2(self.node_id):
                commands.append(obj.RPDO2_LAYOUT.unpack(data)[0])

    commands: list[int] = []
    enable = 1 << 0 | 1 << 1
    with can_daq_on_pty(Recording, settings_kw={"command_at_sync": True}) as (daq, node, dev):
        daq.read(2 * RECV_S)
        daq.write([4.0], enable)
        daq.read(2 * RECV_S)             # the SYNC that applies 4 V
        assert until(lambda: node.outputs[0] == pytest.approx(4.0, abs=1e-3),
                     lambda: time.sleep(0.001))
        daq.write([2.0], enable)         # a tick's command: held for the next SYNC, not applied
        time.sleep(0.05)
        assert node.outputs[0] == pytest.approx(4.0, abs=1e-3)
        daq.read(2 * RECV_S)
        daq.write([0.0], 0)              # the stop: no read follows
        assert until(lambda: node.outputs == (0.0, 0), lambda: time.sleep(0.001))
        daq.read(2 * RECV_S)
        daq.write([3.0], enable)
        daq.read(2 * RECV_S)
        assert until(lambda: node.outputs[0] == pytest.approx(3.0, abs=1e-3),
                     lambda: time.sleep(0.001))
        daq.write([3.0], enable)         # the last tick's command, then close
        daq.close()
        assert until(lambda: node.outputs == (0.0, 0), lambda: time.sleep(0.001))
        # 0 V applied from RPDO2 at a SYNC before NMT, not only the node's own fail-safe on
        # leaving operational (a real module need not have one); 3 V never applied twice
        assert commands[-2:] == [round(3.0 / obj.COUNT_V), 0]
        assert until(lambda: node.state == obj.STATE_PRE_OPERATIONAL, lambda: time.sleep(0.001))


@pytest.mark.parametrize("settings_kw", [None, {"sync_producer": "node"}],
                         ids=["host-sync", "node-sync"])
def test_a_ticks_rpdos_on_slcan_are_the_bytes_of_their_messages_and_the_node_applies_them(
        settings_kw):
    """The default write on FastSlcanBus formats RPDO1 and RPDO2 itself (one write, no
    python-can Message), with the host's SYNC or the node's: its bytes are :func:`frame_line` of
    the two messages the CiA 401 object map defines (the DO byte; the command's INTEGER16 counts,
    little-endian, clamped), for commands across and beyond the range and every enable/brake
    word; and the node applies each (its outputs after the write are the command's counts ×
    scale)."""
    import drivers.can.objects as obj
    from drivers.can.slcan import frame_line
    from labrig.sim.can_node import DEFAULT_SCALE

    rng = random.Random(16)
    volts = [0.0, -0.0, DEFAULT_SCALE, -DEFAULT_SCALE, 32767 * DEFAULT_SCALE,
             -32768 * DEFAULT_SCALE, 40000 * DEFAULT_SCALE, -1e6, 1e6, 3.3, -7.25]
    volts += [rng.uniform(-12.0, 12.0) for _ in range(40)]
    with can_daq_on_pty(settings_kw=settings_kw) as (daq, node, dev):
        assert daq._lines_out and daq._marked == (settings_kw is None)
        sent: list[bytes] = []
        raw = daq._bus.send_raw
        daq._bus.send_raw = lambda data, n: (sent.append(data), raw(data, n))[1]
        for k, v in enumerate(volts):
            do = (k % 4) & 0b11
            daq.read(2 * RECV_S)
            del sent[:]
            daq.write([v], do)
            counts = obj.clamp16(round((v - daq.settings.ao_offset) / daq.settings.ao_scale))
            want = (frame_line(can.Message(arbitration_id=obj.rpdo1(5), is_extended_id=False,
                                           data=obj.RPDO1_LAYOUT.pack(do)))
                    + frame_line(can.Message(arbitration_id=obj.rpdo2(5), is_extended_id=False,
                                             data=obj.RPDO2_LAYOUT.pack(counts))))
            assert len(sent) == 1 and sent[0].startswith(want), (v, sent)
            assert sent[0][len(want):] in (b"", frame_line(daq._msgs[1]))  # the heartbeat
            assert until(lambda do=do, counts=counts: node.outputs[1] == do
                         and node.outputs[0] == pytest.approx(counts * DEFAULT_SCALE),
                         lambda: time.sleep(0.001)), v
