"""``SerialDAQ``: the DAQ contract over a serial link, speaking :mod:`drivers.serial.frames`.

The device samples on its own clock and streams one SAMPLE frame per sample; the host sends one
CMD frame per write. pyserial opens and configures the port (raw mode, baud rate, an exclusive
lock); the per-tick path reads and writes the port's file descriptor directly, with ``select``
and a deadline (pyserial's ``timeout`` setter reconfigures the port with a system call, and its
``inter_byte_timeout`` does nothing on Linux).

Open: STOP (a device still streaming from an earlier session goes quiet), HELLO, wait for INFO,
check it against what the rig file says the device has (protocol version, the rig it serves,
channel counts, watchdog, sample rate; :class:`drivers.faults.LinkProtocol` if it differs), then
START: the device zeroes its outputs and streams from seq 0. ``identify()`` does the same without
the START (who is there, before anything is armed or recorded). ``fixture()`` sets a known
calibration point on an emulated device (FIXTURE, answered by ACK). The device clock is mapped
onto the host's ``time.monotonic`` once, at INFO (host receive time − the device's ``now``: the
offset includes one transfer, so sample times are at most that late); drift between the two
clocks is not tracked (over a 10-s slew at 50 ppm it is 0.5 ms, below the sample-age checks; a
long acquisition would need a tracked offset).

Faults: a corrupt frame (bad sync, CRC, type or length) raises ``LinkProtocol`` naming the bytes;
no frame within the read's timeout raises ``ReadTimeout``; a vanished port (EOF, EIO) raises
``Disconnected``. Close: zero CMD (by ``DAQ.close``), STOP, release the port.
"""

from __future__ import annotations

import io
import math
import os
import select
import struct
import time
from typing import TYPE_CHECKING

import numpy as np

import drivers.serial.frames as frames
from drivers.daq import DAQ, SampleCheck
from drivers.faults import Disconnected, LinkProtocol, ReadTimeout
from drivers.sample import Sample

if TYPE_CHECKING:  # pyserial is imported where the port is opened: drivers import without it
    from serial import Serial

_read, _write = os.read, os.write
_monotonic = time.monotonic
_SAMPLE = frames.SAMPLE
# How far ahead of the host clock a sample's mapped stamp may be (one transfer, and the offset's
# own error, are ~0.1 ms): beyond it the stamp is not the device's clock.
FUTURE_S = 0.05


def _printable(text: str, limit: int = 60) -> str:
    """A string the device sent, fit for a one-line message: what is not printable (a newline,
    a control character) escaped, so a device's name cannot break the line; cut to ``limit``."""
    shown = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                    for c in str(text)[:limit])
    return shown if len(text) <= limit else shown + "…"


class SerialDAQ(DAQ):
    """A labrig I/O device on a serial port (see the module docstring).

    port:            device path or pyserial URL (``/dev/ttyUSB0``, ``/dev/pts/7``)
    n_ai, n_ao, n_do, watchdog_s, sample_rate_hz:  what the rig file says the device has; the
                     device's INFO must agree (n_do: at least this many digital outputs)
    baudrate:        for a real UART (a pty ignores it)
    open_timeout:    how long to wait for the device's INFO, s
    rig:             the rig file's name: the device must say it serves this rig (None: not checked)
    """

    def __init__(self, port: str, *, n_ai: int, n_ao: int, n_do: int, watchdog_s: float,
                 sample_rate_hz: float | None = None, baudrate: int = 921600,
                 open_timeout: float = 2.0,
                 name: str = "serial rig", sample_check: SampleCheck | None = None,
                 rig: str | None = None) -> None:
        super().__init__(name=name, sample_check=sample_check, n_ai=int(n_ai), n_ao=int(n_ao),
                         n_do=int(n_do), watchdog_s=float(watchdog_s))
        self.port_name = str(port)
        self.rig = rig
        self._rate = None if sample_rate_hz is None else float(sample_rate_hz)
        self.baudrate = int(baudrate)
        self.open_timeout = float(open_timeout)
        self.info: frames.DeviceInfo | None = None
        self._port: Serial | None = None
        self._fd = -1
        self._poll = select.poll()           # replaced by one on the port's fd at open
        self._parser = frames.FrameParser()
        self._offset = 0.0                   # host monotonic − device clock, s
        self._seq_base = 0
        self._last_raw = -1
        self._last_t = -math.inf
        self._pending: Sample | None = None   # the newest sample, kept by skip_to_newest

    # ---- the contract's properties ---------------------------------------------------------

    @property
    def sample_clock_hz(self) -> float | None:
        return self.info.sample_rate_hz if self.info is not None else self._rate

    @property
    def streams(self) -> bool:
        """The device streams on its own sample clock (START … STOP)."""
        return True

    def next_sample_time(self) -> float | None:
        """When the device's next sample is due, on :meth:`now`'s timebase (None before the
        first)."""
        rate = self.sample_clock_hz
        return None if rate is None or self._last_t == -math.inf else self._last_t + 1.0 / rate

    def discard_buffered(self) -> int:
        """Read what has arrived and drop its samples (see ``DAQ.discard_buffered``); a corrupt
        frame among them still raises ``LinkProtocol``."""
        return self._drop_arrived(keep_newest=False)

    def skip_to_newest(self) -> int:
        """Keep only the newest sample that has arrived, for the next read
        (``DAQ.skip_to_newest``)."""
        return self._drop_arrived(keep_newest=True)

    def _drop_arrived(self, *, keep_newest: bool) -> int:
        """Drop the samples that have arrived, keeping for the next read the first with status bits
        (never dropped unseen: the read raises its DeviceFault) or else, if asked, the newest;
        returns how many were dropped. The sequence check starts afresh after a drop."""
        arrived = self._arrived()
        keep = next((a for a in arrived if a.status), None)
        if keep is None and keep_newest and arrived:
            keep = arrived[-1]
        self._pending = keep
        dropped = len(arrived) - (keep is not None)
        if dropped:
            self.sample_check.reset()
        return dropped

    def _arrived(self) -> list[Sample]:
        """Every sample that has arrived and not been read, oldest first (the one held back by
        ``skip_to_newest`` included)."""
        self._require_open("take the samples that arrived")
        out = [] if self._pending is None else [self._pending]
        self._pending = None
        while True:
            more = self._fill(0.0)
            for kind, payload in self._parser.drain(self._corrupt):
                if kind == _SAMPLE:
                    out.append(self._sample(payload))
            if not more:
                return out

    def _corrupt(self, e: frames.FrameError) -> None:
        raise LinkProtocol(f"{self.name}: {e} on {self.port_name}") from None

    @property
    def link_errors(self) -> int:
        """Runs of corrupt bytes discarded since the DAQ was built."""
        return self._parser.errors

    def fixture(self, op: str, value: float = 0.0, direction: int = 0, timeout: float = 1.0) -> int:
        """Put an emulated device's rig at a known calibration point (FIXTURE,
        ``frames.FIXTURE_OPS``) and wait for its ACK; returns the seq of the first sample taken
        under the new state.

        The samples that arrive before the ACK were taken before the point was set: they are dropped
        (one with status bits is kept for the next read, which raises its fault), and the sequence
        check starts afresh, so the next read is the first sample under the new state. The link
        stays fed while it waits (zero CMDs: 0 V, outputs low). Only for a device whose INFO says it
        is emulated (RuntimeError otherwise: FIXTURE is never sent to a real device); LinkProtocol
        if the device refuses the point or no ACK comes within ``timeout`` s."""
        self._require_open("set a fixture")
        info = self.info
        if info is None or not info.emulated:
            raise RuntimeError(f"{self.name}: the device on {self.port_name} is not an emulator: "
                               "it has no fixture")
        data = frames.fixture(op, value, direction)
        feed_every = self._watchdog_s / 5.0
        with self._io_lock:
            keep = self._pending if self._pending is not None and self._pending.status else None
            self._pending = None
            self._send(data)
            now = _monotonic()
            deadline, next_feed = now + timeout, now + feed_every
            while True:
                try:
                    fr = self._parser.next()
                except frames.FrameError as e:
                    raise LinkProtocol(f"{self.name}: {e} on {self.port_name}, awaiting the "
                                       "fixture's ACK") from None
                if fr is not None:
                    kind, payload = fr
                    if kind == _SAMPLE:
                        s = self._sample(payload)
                        if s.status and keep is None:
                            keep = s
                    elif kind == frames.ACK:
                        what, result, seq, why = frames.parse_ack(payload)
                        if what != frames.FIXTURE:
                            continue
                        if result:
                            raise LinkProtocol(f"{self.name}: the device on {self.port_name} "
                                               f"refused the fixture {op} {value:g} (result "
                                               f"{result}: {why[:80]})")
                        break
                    continue
                now = _monotonic()
                if now >= deadline:
                    raise LinkProtocol(f"{self.name}: no ACK of the fixture {op} {value:g} from "
                                       f"{self.port_name} within {timeout:g} s")
                if now >= next_feed:
                    self._write_zero()
                    next_feed = now + feed_every
                self._fill(min(deadline, next_feed) - now)
        self._pending = keep
        self.sample_check.reset()
        return self._seq_base + seq

    # ---- backend hooks -------------------------------------------------------------------------

    def _open(self) -> None:
        self._open_port()
        try:
            self._handshake()
            self._send(frames.frame(frames.START))
        except BaseException:
            self.info = None
            self._release()
            raise
        self._seq_base, self._last_raw, self._last_t, self._pending = 0, -1, -math.inf, None

    def identify(self) -> frames.DeviceInfo:
        """Who is on the port, without starting the stream: open the port, STOP, HELLO, the INFO
        checked as ``open`` checks it, release the port. The device is left stopped (0 V, outputs
        low). Raises what ``open`` raises (``Disconnected``: nothing answers; ``LinkProtocol``: not
        the device the rig file says)."""
        if self.is_open:
            raise RuntimeError(f"{self.name}: identify() is for a closed port (it is open)")
        try:
            self._open_port()
            try:
                return self._handshake()
            finally:
                self._release()
        except OSError as e:
            raise Disconnected(f"{self.name}: identify failed on {self.port_name}: {e}") from e

    def _open_port(self) -> None:
        import serial  # pyserial; here so that the drivers package imports without it

        try:
            port = serial.serial_for_url(self.port_name, baudrate=self.baudrate, timeout=0,
                                         write_timeout=1.0, exclusive=True)
        except (serial.SerialException, ValueError) as e:
            raise Disconnected(f"{self.name}: cannot open {self.port_name}: {e}") from None
        self._port = port
        try:
            self._fd = port.fileno()
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN | select.POLLPRI)
        except (AttributeError, OSError, ValueError, io.UnsupportedOperation) as e:
            self._release()
            raise Disconnected(f"{self.name}: cannot use {self.port_name}: no file descriptor to "
                               f"wait on ({e.__class__.__name__}: {e})") from None

    def _handshake(self) -> frames.DeviceInfo:
        """STOP, HELLO, the INFO awaited and checked (``self.info``, None if it fails)."""
        self.info = None
        if self._port is None:
            raise Disconnected(f"{self.name}: {self.port_name} is not open")
        self._port.reset_input_buffer()
        self._parser.clear()
        self._send(frames.frame(frames.STOP))
        self._send(frames.hello())
        info = self._await_info()
        self._check_info(info)
        self.info = info
        return info

    def _await_info(self) -> frames.DeviceInfo:
        deadline = _monotonic() + self.open_timeout
        garbage: frames.FrameError | None = None
        while True:
            try:
                fr = self._parser.next()
            except frames.FrameError as e:
                # Tolerated until the deadline: on a UART the input flush lands mid-frame of a
                # device still streaming, and that frame's tail is garbage before the INFO.
                garbage = e
                continue
            if fr is not None:
                kind, payload = fr
                if kind == frames.INFO:
                    rx = _monotonic()
                    try:
                        info = frames.parse_info(payload)
                    except (ValueError, struct.error) as e:
                        raise LinkProtocol(f"{self.name}: the device on {self.port_name} sent an "
                                           f"INFO that does not parse: {e}") from None
                    if info.version != frames.VERSION:
                        raise LinkProtocol(f"{self.name}: the device on {self.port_name} "
                                           f"({_printable(info.name)}) speaks protocol version "
                                           f"{info.version}, labrig speaks {frames.VERSION}")
                    for what, v in (("clock", info.device_now),
                                    ("sample rate", info.sample_rate_hz),
                                    ("watchdog", info.watchdog_s)):
                        if not math.isfinite(v) or (what != "clock" and v <= 0):
                            raise LinkProtocol(f"{self.name}: the device on {self.port_name} "
                                               f"reports a {what} of {v!r} in its INFO")
                    self._offset = rx - info.device_now
                    return info
                continue                     # samples of a stream that was still running
            left = deadline - _monotonic()
            if left <= 0 or not self._fill(left):
                if garbage is not None:
                    raise LinkProtocol(f"{self.name}: no labrig device on {self.port_name}: no "
                                       f"INFO within {self.open_timeout:g} s, only bytes that are "
                                       f"not frames: {garbage}")
                raise Disconnected(f"{self.name}: no labrig device answered on {self.port_name} "
                                   f"within {self.open_timeout:g} s")

    def _check_info(self, info: frames.DeviceInfo) -> None:
        where = f"{self.name}: the device on {self.port_name} ({_printable(info.name)})"
        if info.version != frames.VERSION:
            raise LinkProtocol(f"{where} speaks protocol version {info.version}, labrig speaks "
                               f"{frames.VERSION}")
        if self.rig is not None and info.rig != self.rig:
            serves = (f"serves rig {info.rig[:60]!r}" if info.rig
                      else "does not say which rig it serves")
            raise LinkProtocol(f"{where} {serves}, the rig file is {self.rig!r}")
        for what, got, want in (("analog inputs", info.n_ai, self._n_ai),
                                ("analog outputs", info.n_ao, self._n_ao)):
            if got != want:
                raise LinkProtocol(f"{where} has {got} {what}, the rig file's wiring needs {want}")
        if info.n_do < self._n_do:
            raise LinkProtocol(f"{where} has {info.n_do} digital outputs, the rig file's wiring "
                               f"needs {self._n_do}")
        if not math.isclose(info.watchdog_s, self._watchdog_s, rel_tol=1e-6):
            raise LinkProtocol(f"{where} has a {info.watchdog_s:g}-s watchdog, the rig file says "
                               f"wiring.watchdog = {self._watchdog_s:g} s")
        rate = self._rate
        if rate is not None and not math.isclose(info.sample_rate_hz, rate, rel_tol=1e-6):
            raise LinkProtocol(f"{where} samples at {info.sample_rate_hz:g} Hz, the host needs "
                               f"{rate:g} Hz (one sample per loop tick)")

    def _close(self) -> None:
        try:
            if self._fd >= 0:
                self._send(frames.frame(frames.STOP))
        finally:
            self._release()

    def _release(self) -> None:
        port, self._port, self._fd = self._port, None, -1
        if port is not None:
            port.close()

    def _read(self, timeout: float) -> Sample:
        if self._pending is not None:
            sample, self._pending = self._pending, None
            return sample
        parser = self._parser
        deadline = 0.0
        while True:
            try:
                fr = parser.next()
            except frames.FrameError as e:
                raise LinkProtocol(f"{self.name}: {e} on {self.port_name}, after sample seq "
                                   f"{self._seq_base + self._last_raw}") from None
            if fr is not None:
                if fr[0] == _SAMPLE:
                    return self._sample(fr[1])
                continue                     # nothing else is meant for a streaming host
            now = _monotonic()
            if not deadline:
                deadline = now + timeout
            if now >= deadline or not self._fill(0.0 if self.busy_wait else deadline - now):
                if self.busy_wait and now < deadline:
                    continue                 # nothing yet: poll again (DAQ.busy_wait)
                raise ReadTimeout(f"{self.name}: no sample from {self.port_name} within "
                                  f"{timeout:g} s", timeout_s=timeout)

    def _fill(self, wait: float) -> bool:
        """Wait up to ``wait`` s for bytes and feed what has arrived; False if none came.

        poll, not select: a hang-up (POLLHUP/POLLERR) is the link's end; an empty read is not
        (pyserial leaves the tty at VMIN=0, where a read that finds nothing returns b"")."""
        events = self._poll.poll(max(0.0, wait) * 1e3)
        if not events:
            return False
        ev = events[0][1]
        try:
            data = _read(self._fd, 65536)
        except BlockingIOError:
            data = b""
        if data:
            self._parser.feed(data)
            return True
        if ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL):
            raise Disconnected(f"{self.name}: {self.port_name} closed (hang-up)")
        return True                          # woken with nothing to read: the caller waits on

    def _sample(self, payload: bytes) -> Sample:
        seq, t, status, di, ai = frames.parse_sample(payload)
        if len(ai) != self._n_ai:
            raise LinkProtocol(f"{self.name}: SAMPLE with {len(ai)} analog inputs on "
                               f"{self.port_name}, expected {self._n_ai}")
        t_host = t + self._offset
        ahead = t_host - _monotonic()
        if not ahead <= FUTURE_S:
            # A stamp from the future (or not a number) is not the device's clock: a deadline put on
            # it would hold the armed loop that long.
            raise LinkProtocol(f"{self.name}: SAMPLE seq {seq} on {self.port_name} is stamped "
                               f"{t!r} s, {ahead:.6g} s ahead of the host clock")
        if not math.isfinite(sum(ai)):
            raise LinkProtocol(f"{self.name}: SAMPLE seq {seq} on {self.port_name} carries volts "
                               f"that are not numbers: {list(ai)}")
        if seq < self._last_raw - 0x80000000:     # the device's 32-bit counter wrapped
            self._seq_base += 0x100000000
        self._last_raw = seq
        self._last_t = t_host
        return Sample.from_floats(t_host, self._seq_base + seq, ai, di, status)

    def _write(self, ao_volts: np.ndarray, do: int) -> None:
        self._send(frames.command(ao_volts.tolist(), do))

    def _send(self, data: bytes) -> None:
        if self._fd < 0:
            raise Disconnected(f"{self.name}: {self.port_name} is not open")
        n = _write(self._fd, data)
        if n != len(data):   # a device that stopped draining its input: the link is not usable
            raise Disconnected(f"{self.name}: {self.port_name} took {n} of {len(data)} bytes")
