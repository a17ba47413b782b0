"""The labrig serial wire protocol: framed, checksummed messages between host and I/O device.

One frame::

    A5 5A | type u8 | len u8 | payload (len bytes) | crc u16 LE

The CRC is CRC-16/XMODEM (``binascii.crc_hqx``, initial value 0) over ``type``, ``len`` and the
payload. All numbers are little-endian; volts and seconds are IEEE-754 float64 (the DAQ contract's
units, so no scaling is agreed between the two ends and nothing is lost to it).

Host → device:

* ``HELLO``   u16 protocol version.                        The device answers ``INFO``.
* ``START``   (empty) outputs to 0 V, digital outputs low, sample seq restarts at 0, stream on.
* ``CMD``     u32 digital-output word, n_ao × f64 volts.   Applied on arrival; feeds the watchdog.
* ``STOP``    (empty) outputs to 0 V, digital outputs low, stream off.
* ``FIXTURE`` u8 op, i8 direction, f64 value: put the rig at a known calibration point. Only an
              emulated device (INFO flag ``EMULATED``) acts on it and answers ``ACK``; a real device
              must ignore it (the host never sends it one).

Device → host:

* ``INFO``   u16 version, u8 n_ai, u8 n_ao, u8 n_do, u8 flags, f64 sample rate Hz, f64 watchdog s,
             f64 device clock now s, u8 length of the rig name, the rig name (UTF-8), then the
             device's name (UTF-8, the rest of the payload).
* ``SAMPLE`` u32 seq, f64 t (device clock, s), u16 status (``drivers.daq.DeviceStatus``),
             u32 digital inputs, n_ai × f64 volts.
* ``ACK``    u8 type acknowledged (FIXTURE), u8 result (0 applied), u32 seq of the first sample
             taken under the new state, then why not (UTF-8, when the result is not 0). Sent after
             every sample taken before the point was set and before any taken after it.

:class:`FrameParser` takes bytes as they come (any chunking) and yields whole frames. Bytes that
are not a valid frame (no sync, a bad CRC, an unknown type, a length that disagrees with the
type) are discarded up to the next sync and reported as one :class:`FrameError` naming what was
wrong and the bytes themselves — never turned into a plausible number.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass

VERSION = 2                      # 2: INFO carries flags and the rig's name; FIXTURE and ACK
SYNC = b"\xa5\x5a"
HEADER = 4                       # sync (2) + type + len
OVERHEAD = HEADER + 2            # + crc
MAX_PAYLOAD = 255

HELLO, START, CMD, STOP, FIXTURE = 0x01, 0x02, 0x03, 0x04, 0x05
INFO, SAMPLE, ACK = 0x81, 0x82, 0x83
NAMES = {HELLO: "HELLO", START: "START", CMD: "CMD", STOP: "STOP", FIXTURE: "FIXTURE", INFO: "INFO",
         SAMPLE: "SAMPLE", ACK: "ACK"}

EMULATED = 0x01                  # INFO flag: the device is an emulator (it has a fixture: FIXTURE)
# FIXTURE ops, by code: the known points of calibration.points.Point (its kind) and taking them off.
FIXTURE_OPS = ("release", "rest", "angle", "load", "deflection")

_HELLO = struct.Struct("<H")
_INFO_V1 = struct.Struct("<HBBBddd")   # version 1 (no flags, no rig name): parsed to be refused
_INFO = struct.Struct("<HBBBBdddB")
_FIXTURE = struct.Struct("<Bbd")
_ACK = struct.Struct("<BBI")
_CMD_HEAD = struct.Struct("<I")
_SAMPLE_HEAD = struct.Struct("<IdHI")
_CRC = struct.Struct("<H")
_crc = binascii.crc_hqx


class FrameError(ValueError):
    """Bytes on the wire that are not a valid frame (already discarded by the parser)."""

    def __init__(self, why: str, data: bytes) -> None:
        self.why = why
        self.data = bytes(data)
        shown = self.data[:16].hex(" ") + (" …" if len(self.data) > 16 else "")
        n = len(self.data)
        super().__init__(f"{why} ({n} byte{'s' if n != 1 else ''} discarded: {shown})")


@dataclass(frozen=True)
class DeviceInfo:
    """The device's answer to HELLO: what it has and how fast it samples."""

    version: int
    n_ai: int
    n_ao: int
    n_do: int
    sample_rate_hz: float
    watchdog_s: float
    device_now: float
    name: str
    rig: str = ""                # the rig the device serves ("" from a device that does not say)
    emulated: bool = False       # an emulator: it accepts FIXTURE (INFO flag EMULATED)


def frame(kind: int, payload: bytes = b"") -> bytes:
    """One frame of ``kind`` around ``payload``."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes is longer than {MAX_PAYLOAD}")
    body = bytes((kind, len(payload))) + payload
    return SYNC + body + _CRC.pack(_crc(body, 0))


def hello(version: int = VERSION) -> bytes:
    return frame(HELLO, _HELLO.pack(version))


def _cut(text: str, n: int) -> bytes:
    """``text`` as UTF-8 in at most ``n`` bytes, cut at a character boundary (never half a
    sequence)."""
    return text.encode("utf-8")[:max(0, n)].decode("utf-8", errors="ignore").encode("utf-8")


def info(d: DeviceInfo) -> bytes:
    """An INFO frame: the rig's name first, the device's name in what is left (``d.version`` 1: the
    old layout, without flags or rig, as a device of that version sends it)."""
    if d.version == 1:
        return frame(INFO, _INFO_V1.pack(1, d.n_ai, d.n_ao, d.n_do, d.sample_rate_hz,
                                         d.watchdog_s, d.device_now)
                     + _cut(d.name, MAX_PAYLOAD - _INFO_V1.size))
    rig = _cut(d.rig, min(255, MAX_PAYLOAD - _INFO.size))
    name = _cut(d.name, MAX_PAYLOAD - _INFO.size - len(rig))
    flags = EMULATED if d.emulated else 0
    return frame(INFO, _INFO.pack(d.version, d.n_ai, d.n_ao, d.n_do, flags, d.sample_rate_hz,
                                  d.watchdog_s, d.device_now, len(rig)) + rig + name)


def fixture(op: str, value: float = 0.0, direction: int = 0) -> bytes:
    """A FIXTURE frame: ``op`` one of FIXTURE_OPS, ``value`` the point's (rad, N or m),
    ``direction`` the approach of an angle point (+1 from below, −1 from above, 0 none)."""
    return frame(FIXTURE, _FIXTURE.pack(FIXTURE_OPS.index(op), int(direction), float(value)))


def ack(kind: int, result: int, next_seq: int, why: str = "") -> bytes:
    """An ACK frame of a ``kind`` frame: ``result`` 0 applied (else refused, ``why``)."""
    return frame(ACK, _ACK.pack(kind, result, next_seq & 0xFFFFFFFF)
                 + _cut(why, MAX_PAYLOAD - _ACK.size))


def command(ao_volts, do: int) -> bytes:
    """A CMD frame: the digital-output word and one float64 per analog output."""
    ao = [float(v) for v in ao_volts]
    return frame(CMD, _CMD_HEAD.pack(do) + struct.pack(f"<{len(ao)}d", *ao))


def sample(seq: int, t: float, status: int, di: int, ai) -> bytes:
    """A SAMPLE frame (seq wraps at 2**32; the host unwraps it)."""
    ai = [float(v) for v in ai]
    return frame(SAMPLE, _SAMPLE_HEAD.pack(seq & 0xFFFFFFFF, t, status, di)
                 + struct.pack(f"<{len(ai)}d", *ai))


def parse_hello(payload: bytes) -> int:
    return _HELLO.unpack(payload)[0]


def parse_info(payload: bytes) -> DeviceInfo:
    """The INFO of a version-2 device, or of a version-1 one (no flags, no rig name: a host refuses
    it by its version, and names it). ValueError if the payload is too short for its version."""
    (v,) = _HELLO.unpack_from(payload)
    if v == 1:
        v, n_ai, n_ao, n_do, rate, wd, now = _INFO_V1.unpack_from(payload)
        return DeviceInfo(v, n_ai, n_ao, n_do, rate, wd, now,
                          payload[_INFO_V1.size:].decode("utf-8", "replace"))
    if len(payload) < _INFO.size:
        raise ValueError(f"INFO of protocol version {v} with a {len(payload)}-byte payload (at "
                         f"least {_INFO.size} needed)")
    v, n_ai, n_ao, n_do, flags, rate, wd, now, n_rig = _INFO.unpack_from(payload)
    end = _INFO.size + n_rig
    if end > len(payload):
        raise ValueError(f"INFO says its rig name is {n_rig} bytes long, "
                         f"{len(payload) - _INFO.size} follow")
    return DeviceInfo(v, n_ai, n_ao, n_do, rate, wd, now,
                      payload[end:].decode("utf-8", errors="replace"),
                      rig=payload[_INFO.size:end].decode("utf-8", errors="replace"),
                      emulated=bool(flags & EMULATED))


def parse_fixture(payload: bytes) -> tuple[str, float, int]:
    """(op, value, direction) of a FIXTURE payload; ValueError for an op code that is not one."""
    code, direction, value = _FIXTURE.unpack(payload)
    if code >= len(FIXTURE_OPS):
        raise ValueError(f"unknown FIXTURE op {code}")
    return FIXTURE_OPS[code], value, direction


def parse_ack(payload: bytes) -> tuple[int, int, int, str]:
    """(type acknowledged, result, next sample seq, why) of an ACK payload."""
    kind, result, seq = _ACK.unpack_from(payload)
    return kind, result, seq, payload[_ACK.size:].decode("utf-8", errors="replace")


def parse_command(payload: bytes) -> tuple[list[float], int]:
    n = (len(payload) - _CMD_HEAD.size) // 8
    (do,) = _CMD_HEAD.unpack_from(payload)
    return list(struct.unpack_from(f"<{n}d", payload, _CMD_HEAD.size)), do


def parse_sample(payload: bytes) -> tuple[int, float, int, int, tuple[float, ...]]:
    """(seq, t, status, di, ai volts) of a SAMPLE payload."""
    seq, t, status, di = _SAMPLE_HEAD.unpack_from(payload)
    n = (len(payload) - _SAMPLE_HEAD.size) // 8
    return seq, t, status, di, struct.unpack_from(f"<{n}d", payload, _SAMPLE_HEAD.size)


def _length_ok(kind: int, n: int) -> bool:
    if kind in (START, STOP):
        return n == 0
    if kind == HELLO:
        return n == _HELLO.size
    if kind == INFO:
        return n >= _INFO_V1.size   # the shortest layout (version 1); parse_info checks the rest
    if kind == FIXTURE:
        return n == _FIXTURE.size
    if kind == ACK:
        return n >= _ACK.size
    if kind == CMD:
        return n >= _CMD_HEAD.size and (n - _CMD_HEAD.size) % 8 == 0
    if kind == SAMPLE:
        return n >= _SAMPLE_HEAD.size and (n - _SAMPLE_HEAD.size) % 8 == 0
    return False


class FrameParser:
    """Reassembles frames from a byte stream of any chunking (see the module docstring).

    ``feed(data)`` appends; ``next()`` returns the next ``(type, payload)``, None when no whole
    frame is buffered yet, or raises :class:`FrameError` once per run of discarded bytes (the
    parser has already moved past them, so the next call continues with what follows).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0
        self.frames = 0          # valid frames returned
        self.errors = 0          # FrameErrors raised
        self.discarded = 0       # bytes thrown away

    def feed(self, data: bytes) -> None:
        if self._pos and self._pos >= len(self._buf) // 2:
            del self._buf[:self._pos]        # compact now and then, not on every frame
            self._pos = 0
        self._buf += data

    def clear(self) -> None:
        """Drop what is buffered (the counters stay: they count since the parser was made)."""
        self._buf.clear()
        self._pos = 0

    @property
    def buffered(self) -> int:
        return len(self._buf) - self._pos

    def drain(self, on_error: Callable[[FrameError], object] | None = None
              ) -> Iterator[tuple[int, bytes]]:
        """Every whole frame buffered, in order, until none is left. A run of discarded bytes is
        passed to ``on_error`` (which may raise it) and skipped; without one it is just skipped
        (it is counted in ``errors`` all the same)."""
        while True:
            try:
                fr = self.next()
            except FrameError as e:
                if on_error is not None:
                    on_error(e)
                continue
            if fr is None:
                return
            yield fr

    def next(self) -> tuple[int, bytes] | None:
        buf, pos = self._buf, self._pos
        end = len(buf)
        i = buf.find(SYNC, pos)
        if i < 0:
            self._discard(pos, self._resync_point(pos), "no frame sync")
            return None
        if i > pos:
            self._discard(pos, i, "no frame sync")
        if end - pos < HEADER:
            return None
        kind, n = buf[pos + 2], buf[pos + 3]
        if kind not in NAMES:
            self._discard(pos, self._resync_point(pos + 1), f"unknown frame type 0x{kind:02x}")
        if not _length_ok(kind, n):
            self._discard(pos, self._resync_point(pos + 1),
                          f"{NAMES[kind]} frame with a {n}-byte payload")
        stop = pos + HEADER + n + 2
        if stop > end:
            return None                                  # a frame still arriving
        body = bytes(buf[pos + 2:stop - 2])
        if _crc(body, 0) != buf[stop - 2] | (buf[stop - 1] << 8):
            self._discard(pos, self._resync_point(pos + 1), f"{NAMES[kind]} frame with a bad CRC")
        self._pos = stop
        self.frames += 1
        return kind, body[2:]

    def _resync_point(self, frm: int) -> int:
        """Where the bytes from ``frm`` on stop being garbage: the next sync, or the end of the
        buffer (keeping a last 0xA5, which may be the first half of a sync still arriving)."""
        buf = self._buf
        i = buf.find(SYNC, frm)
        if i >= 0:
            return i
        end = len(buf)
        return end - 1 if end > frm and buf[end - 1] == SYNC[0] else end

    def _discard(self, start: int, stop: int, why: str) -> None:
        if stop <= start:
            return
        data = bytes(self._buf[start:stop])
        self._pos = stop
        self.errors += 1
        self.discarded += len(data)
        raise FrameError(why, data)
