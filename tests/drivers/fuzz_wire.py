"""Fuzz harnesses for the wire: hypothesis strategies of byte streams and the promise each is held
to. Used by tests/drivers/test_frames_fuzz.py (a small deterministic budget) and
benchmarks/fuzz_records.py (a large one, with counts per outcome).

* ``check_parser(data, cuts)`` — ``drivers.serial.frames.FrameParser`` fed ``data`` cut at ``cuts``:
  only whole valid frames or FrameError (never another exception), each frame one that was on
  the wire byte for byte, the same frames and the same bytes discarded whatever the chunking,
  every byte accounted for (frames + discarded + still buffered), and what stays buffered at
  most one frame's worth.
* ``check_embedded(before, frame, after, cuts)`` — a valid frame inside garbage is found, unless
  the garbage and the frame's own bytes happen to form another valid frame over it (then that
  one, checked by an independent scan with its own CRC).
* ``check_serial(garbage, when, valid_before)`` — ``drivers.serial.SerialDAQ`` against a
  device on a pty that sends ``garbage`` instead of its INFO or after START: the host sees
  LinkProtocol, ReadTimeout or Disconnected only (another DAQFault only for a valid SAMPLE frame
  that the garbage happens to hold), and 0 V with the outputs low is the last command the device
  receives, before STOP.

The frame layout is written out here from docs/serial-protocol.md, not taken from
drivers.serial.frames:
A5 5A | type | len | payload | CRC-16/XMODEM (LE) over type, len and payload.
"""

from __future__ import annotations

import binascii
import dataclasses
import errno
import os
import select
import struct
import threading
import time
import tty

from hypothesis import strategies as st

from drivers.faults import DAQFault, Disconnected, LinkProtocol, ReadTimeout
from drivers.serial import frames as F

SYNC = b"\xa5\x5a"
MAX_BUFFERED = 4 + 255 + 2            # an incomplete frame: header, the longest payload, CRC
# Payload lengths by type, from docs/serial-protocol.md: a fixed length, or (least, step).
LENGTHS = {0x01: (2, 0), 0x02: (0, 0), 0x03: (4, 8), 0x04: (0, 0), 0x05: (10, 0),
           0x81: (29, 1), 0x82: (18, 8), 0x83: (6, 1)}


def wire_frame(kind: int, payload: bytes) -> bytes:
    body = bytes((kind, len(payload))) + payload
    return SYNC + body + struct.pack("<H", binascii.crc_hqx(body, 0))


def length_ok(kind: int, n: int) -> bool:
    if kind not in LENGTHS:
        return False
    least, step = LENGTHS[kind]
    return n == least if step == 0 else (n >= least and (n - least) % step == 0)


def valid_frames_in(data: bytes) -> list[tuple[int, int, int, bytes]]:
    """Every (start, end, kind, payload) in ``data`` that is a valid frame by the layout above,
    found by trying every sync position (the oracle for accidental frames in garbage)."""
    out = []
    i = data.find(SYNC)
    while i >= 0:
        if i + 4 <= len(data):
            kind, n = data[i + 2], data[i + 3]
            end = i + 4 + n + 2
            if length_ok(kind, n) and end <= len(data):
                body = data[i + 2:end - 2]
                if struct.unpack_from("<H", data, end - 2)[0] == binascii.crc_hqx(body, 0):
                    out.append((i, end, kind, bytes(body[2:])))
        i = data.find(SYNC, i + 1)
    return out


# ---- strategies ------------------------------------------------------------------------------


@st.composite
def valid_frames(draw):
    kind = draw(st.sampled_from(sorted(LENGTHS)))
    least, step = LENGTHS[kind]
    n = least if step == 0 else least + step * draw(st.integers(0, (255 - least) // step))
    return wire_frame(kind, draw(st.binary(min_size=n, max_size=n)))


# Garbage as a wire gives it: random bytes, runs of sync bytes, valid frames cut short or with a
# byte flipped, and whole valid frames among them.
@st.composite
def garbage(draw, max_parts: int = 8):
    parts = []
    for _ in range(draw(st.integers(0, max_parts))):
        how = draw(st.sampled_from(("bytes", "sync", "cut", "flip", "frame", "header")))
        if how == "bytes":
            parts.append(draw(st.binary(max_size=64)))
        elif how == "sync":
            parts.append(draw(st.sampled_from((SYNC, b"\xa5", b"\x5a", SYNC * 3, b"\xa5\xa5\x5a"))))
        elif how == "header":                       # a header that claims a long payload
            parts.append(SYNC + bytes((draw(st.sampled_from(sorted(LENGTHS) + [0x00, 0x7f, 0xff])),
                                       draw(st.integers(0, 255)))))
        else:
            fr = bytearray(draw(valid_frames()))
            if how == "cut":
                fr = fr[:draw(st.integers(0, len(fr) - 1))]
            elif how == "flip":
                fr[draw(st.integers(0, len(fr) - 1))] ^= draw(st.integers(1, 255))
            parts.append(bytes(fr))
    return b"".join(parts)


cuts = st.lists(st.integers(0, 4096), max_size=12)


def _chunks(data: bytes, cut_at) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cut_at} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])] or [b""]


# ---- the parser ------------------------------------------------------------------------------


def parse(chunks) -> tuple[list[tuple[int, bytes]], list[F.FrameError], F.FrameParser]:
    """Feed the chunks, draining after each; never more calls than bytes (each call that does not
    return None consumes at least one)."""
    p = F.FrameParser()
    out, errors = [], []
    fed = 0
    for chunk in chunks:
        p.feed(chunk)
        fed += len(chunk)
        for _ in range(fed + 2):
            try:
                fr = p.next()
            except F.FrameError as e:
                errors.append(e)
                continue
            if fr is None:
                break
            out.append(fr)
        else:
            raise AssertionError("FrameParser.next() made no progress")
    return out, errors, p


def check_parser(data: bytes, cut_at) -> str:
    chunked, errors, p = parse(_chunks(data, cut_at))
    whole, errors_whole, p_whole = parse([data])
    assert chunked == whole                                  # the chunking changes nothing
    assert p.discarded == p_whole.discarded and p.buffered == p_whole.buffered
    assert bool(errors) == (p.discarded > 0)
    for kind, payload in chunked:
        assert length_ok(kind, len(payload)) and wire_frame(kind, payload) in data
    for e in errors:
        assert isinstance(e, F.FrameError) and e.data and "\n" not in str(e) and len(str(e)) < 200
    used = sum(6 + len(payload) for _, payload in chunked)
    assert used + p.discarded + p.buffered == len(data)      # every byte accounted for
    assert p.buffered <= MAX_BUFFERED
    if p.buffered:                                           # what waits is the start of a frame
        assert data[len(data) - p.buffered:].startswith(SYNC[:min(2, p.buffered)])
    return "frames" if chunked and not errors else ("errors" if not chunked else "frames+errors")


def check_embedded(before: bytes, frame_bytes: bytes, after: bytes, cut_at) -> str:
    # The line then goes idle (zeros: no sync), so that no header in the garbage that claims a long
    # payload can leave the parser waiting over the frame for good.
    data = before + frame_bytes + after + bytes(MAX_BUFFERED)
    got, _, _ = parse(_chunks(data, cut_at))
    lo = len(before)
    kind, payload = frame_bytes[2], frame_bytes[4:-2]
    if (kind, payload) in got:
        return "found"
    # Excused only by an accidental valid frame that starts in the garbage before and runs into
    # this one (the parser, at its sync, took that frame and with it this one's sync), by the
    # independent scan.
    overlapping = [f for f in valid_frames_in(data) if f[0] < lo < f[1]]
    assert any((k, p) in got for _, _, k, p in overlapping), (before.hex(), frame_bytes.hex(), got)
    return "overlapped"


# ---- the serial backend against a device sending garbage -------------------------------------

INFO = F.DeviceInfo(version=F.VERSION, n_ai=2, n_ao=2, n_do=8, sample_rate_hz=1000.0,
                    watchdog_s=0.1, device_now=0.0, name="garbage device")
ARMED_V = (1.5, -2.0)
ALLOWED = (LinkProtocol, ReadTimeout, Disconnected)


class GarbageDevice:
    """A device on a pty master that answers HELLO with INFO (or, ``when="info"``, with the
    garbage) and after START sends ``valid_before`` good samples, then the garbage, then nothing;
    it records every CMD and STOP it receives."""

    def __init__(self, master: int, garbage_: bytes, when: str, valid_before: int) -> None:
        self.fd, self.garbage, self.when, self.valid_before = master, garbage_, when, valid_before
        self.parser = F.FrameParser()
        self.received: list[tuple[int, bytes]] = []
        self.lock = threading.Condition()
        self._out = bytearray()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True, name="garbage device")
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                r, w, _ = select.select([self.fd], [self.fd] if self._out else [], [], 0.01)
                if r:
                    try:
                        data = os.read(self.fd, 4096)
                    except OSError as e:
                        if e.errno == errno.EIO:
                            return
                        raise
                    self._handle(data)
                if self._out and w:
                    try:
                        n = os.write(self.fd, self._out)
                    except BlockingIOError:
                        n = 0
                    del self._out[:n]
        except BaseException as e:   # noqa: BLE001 - surfaced by stop()
            self.error = e

    def _handle(self, data: bytes) -> None:
        self.parser.feed(data)
        for fr in self.parser.drain():
            kind, payload = fr
            with self.lock:
                self.received.append(fr)
                self.lock.notify_all()
            if kind == F.HELLO:
                self._out += self.garbage if self.when == "info" else F.info(
                    dataclasses.replace(INFO, device_now=time.monotonic()))
            elif kind == F.START and self.when == "stream":
                for seq in range(self.valid_before):
                    self._out += F.sample(seq, time.monotonic(), 0, 0, [0.1 * seq, -0.2])
                self._out += self.garbage

    def wait_for_stop(self, timeout: float = 2.0) -> None:
        deadline = time.monotonic() + timeout
        with self.lock:
            while F.STOP not in [k for k, _ in self.received[1:]]:   # the first STOP is open's
                left = deadline - time.monotonic()
                assert left > 0, "the host never sent STOP"
                self.lock.wait(left)

    def commands(self) -> list[tuple[list[float], int]]:
        with self.lock:
            return [F.parse_command(p) for k, p in self.received if k == F.CMD]

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        assert not self.thread.is_alive()
        if self.error is not None:
            raise AssertionError(f"garbage device failed: {self.error!r}")


def check_serial(garbage_: bytes, when: str, valid_before: int) -> str:
    from drivers.serial import SerialDAQ

    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    dev = GarbageDevice(master, garbage_, when, valid_before)
    daq = SerialDAQ(os.ttyname(slave), n_ai=2, n_ao=2, n_do=8, watchdog_s=0.1,
                    sample_rate_hz=1000.0, open_timeout=0.2)
    accidental = {k for _, _, k, _ in valid_frames_in(garbage_)}
    try:
        try:
            daq.open()
        except DAQFault as e:
            assert isinstance(e, ALLOWED), repr(e)
            assert "\n" not in str(e)
            # nothing but 0 V was sent
            assert not [c for c in dev.commands() if c[0] != [0.0, 0.0]]
            return f"open: {type(e).__name__}"
        daq.write(list(ARMED_V), 0b1)                     # as an armed loop would
        fault = None
        for _ in range(valid_before + len(garbage_) + 4):
            try:
                daq.read(0.05)
            except DAQFault as e:
                fault = e
                break
        assert fault is not None, "the reads never ended in a fault"
        if not isinstance(fault, ALLOWED):
            # Only a valid SAMPLE frame inside the garbage (by the independent scan) can be a
            # sample the contract then refuses (stale, dropped, a device fault bit).
            assert F.SAMPLE in accidental, repr(fault)
        assert "\n" not in str(fault)
        daq.close()                                       # 0 V, outputs low, then STOP
        dev.wait_for_stop()
        cmds = dev.commands()
        assert cmds[-1] == ([0.0, 0.0], 0), cmds[-3:]
        assert (list(ARMED_V), 1) in cmds                  # the armed command did reach it, before
        return f"read: {type(fault).__name__}"
    finally:
        try:
            daq.close()
        except DAQFault:
            pass
        dev.stop()
        os.close(master)
        os.close(slave)


when_ = st.sampled_from(("info", "stream"))
valid_before_ = st.integers(0, 3)

