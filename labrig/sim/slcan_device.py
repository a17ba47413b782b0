"""The adapter's side of an SLCAN link on a pseudo-terminal: :class:`SlcanDeviceBus`.

A USB SLCAN adapter (a CANable, say) is a serial port on the host and a CAN controller on the bus.
This module is that adapter for an emulated CANopen node: the host opens the pty's slave with
python-can's ``slcan`` interface (or :class:`drivers.can.slcan.FastSlcanBus`) exactly as it opens
``/dev/ttyACM0``, and the node sits on the master through a python-can :class:`can.BusABC` —
``send`` puts a frame on the "bus" (towards the host), ``recv`` returns what the host transmitted.
It runs in any process; ``on_new_pty`` makes the pty (the slave put in raw mode before anything is
written, and held open: a pty whose slave has no holder hangs up), or a spawning parent makes it
with :func:`labrig.sim.emulator.open_pty`, keeps the slave and hands the child the master.

The Lawicel commands are answered as python-can 4.6.1's driver expects (it sends ``C``, ``S8``, an
empty line and ``O`` twice to open at 1 Mbit/s, ``C`` to close, ``V``/``N`` only when asked):

* ``C``: closes the channel; ``\\r``.
* ``S0``–``S9``, ``sXXYY``: the bitrate, while closed (BELL when open); ``\\r``.
* an empty line (python-can's empty data-bitrate code): ``\\r``.
* ``O`` / ``L``: opens the channel, normal / listen-only (also when open: python-can sends ``O``
  twice); ``\\r``.
* ``V`` / ``N``: ``V1013\\r`` / ``N<serial>\\r``; ``F``: ``F00\\r`` when open (no error flags: the
  emulated bus has no errors).
* a ``t``/``T``/``r``/``R`` frame: delivered to ``recv``, answered ``z\\r`` / ``Z\\r`` (Lawicel's
  protocol; ``frame_reply=b"\\r"`` answers a bare ``\\r`` as CANable 2's firmware does, and
  ``frame_reply=b""`` nothing, for an adapter that does not acknowledge frames); BELL while
  closed or listen-only.
* anything else: BELL. A command well-formed but not emulated (``Y``, ``Z``, ``M``, ``m``, CAN FD
  frames) counts in ``refused``; a malformed one also in ``garbage``.

Frames the node sends while the host's channel is closed are not heard by anyone (counted in
``tx_closed``), as on a bus whose adapter is not open. Frames leave through the emulator's transmit
FIFO (:class:`labrig.sim.emulator._TxFifo`): a host that stops reading makes it overflow and lose
whole frames (``tx_dropped``), never tear one; ``send`` does not wait for the host unless given a
timeout (a device must not stall on its host: the node's own fail-safe timers keep running). The
host going away (the slave's last holder closed it: a killed host process) closes the channel, and
``recv`` keeps returning nothing until a host opens the pty again.
"""

from __future__ import annotations

import collections
import logging
import os
import re
import select
import threading
import time
from typing import Any

import can

from labrig.sim.emulator import _TxFifo, open_pty

logger = logging.getLogger(__name__)

BITRATES = {b"S0": 10_000, b"S1": 20_000, b"S2": 50_000, b"S3": 100_000, b"S4": 125_000,
            b"S5": 250_000, b"S6": 500_000, b"S7": 750_000, b"S8": 1_000_000, b"S9": 83_300}
VERSION = b"1013"            # hardware 10, software 13: what python-can's get_version parses
SERIAL = b"LR01"
MAX_LINE = 160               # the longest SLCAN line is 139 bytes: longer without '\r' is noise
TX_LIMIT = 32768             # bytes the transmit FIFO holds beyond the pty's own buffer
HUNG_UP_POLL_S = 0.05        # how often a hung-up pty is checked for a new host
COMMANDS_KEPT = 64           # the last command lines (not frames) kept in ``commands``

_OK, _BELL = b"\r", b"\a"
_STD = re.compile(rb"([tr])([0-7][0-9A-Fa-f]{2})([0-8])([0-9A-Fa-f]*)")
_EXT = re.compile(rb"([TR])([01][0-9A-Fa-f]{7})([0-8])([0-9A-Fa-f]*)")
_BTR = re.compile(rb"s[0-9A-Fa-f]{4}")
_NOT_EMULATED = re.compile(rb"Y[0-9]|Z[01]|[Mm][0-9A-Fa-f]{8}|[dDbB][0-9A-Fa-f]*")


class SlcanDeviceBus(can.BusABC):
    """The device side of an SLCAN link on the pty master ``fd`` (see the module doc).

    ``hold_fd``: the pty's slave, held open (and closed at shutdown) so that a host closing its
    end does not hang the pty up; ``port``: the slave's path, what the host opens."""

    def __init__(self, fd: int, *, hold_fd: int | None = None, port: str | None = None,
                 tx_limit: int = TX_LIMIT, serial_number: bytes = SERIAL,
                 coalesce: bool = False, frame_reply: bytes | None = None,
                 **kwargs: Any) -> None:
        os.set_blocking(fd, False)
        if frame_reply not in (None, b"\r", b""):
            raise ValueError(f"frame_reply must be None (z/Z), b'\\r' or b'', got {frame_reply!r}")
        self._frame_reply = frame_reply
        # A USB adapter hands the host what it has once per USB frame, not one write per CAN
        # frame: with ``coalesce`` the frames and replies made while the node works (a SYNC's
        # 'z' and its TPDOs) leave in one write when its thread next waits in recv. Only for a
        # node that sends from the thread that reads (CanOpenNode): another thread's frame would
        # wait for that thread's next wait.
        self._coalesce = bool(coalesce)
        self._pending = bytearray()
        self.fd, self.port = fd, port
        self._hold = hold_fd
        self._serial = bytes(serial_number)
        self._tx = _TxFifo(fd, tx_limit)
        self._tx_lock = threading.Lock()      # the node's threads send while its reader answers
        self._rx: collections.deque[can.Message] = collections.deque()
        self._buf = bytearray()
        self._skipping = False                # inside an overlong line: drop to the next '\r'
        self._hup = select.poll()             # sees the end of a hang-up (a new host)
        self._hup.register(fd, 0)
        self.is_open = False                  # the host's channel: 'O'/'L' … 'C'
        self.listen_only = False
        self.bitrate: int | None = None
        self.btr: str | None = None
        self.hung_up = False                  # the slave has no holder: no host
        self.received = 0                     # frames from the host, delivered to recv
        self.sent = 0                         # frames the node sent while the channel was open
        self.tx_closed = 0                    # frames the node sent while it was closed
        self.garbage = 0                      # lines that are no SLCAN command (BELL answered)
        self.refused = 0                      # commands answered BELL (garbage included)
        self.commands: collections.deque[bytes] = collections.deque(maxlen=COMMANDS_KEPT)
        self.channel_info = f"SLCAN device on {port or f'fd {fd}'}"
        super().__init__(channel=port or f"fd {fd}", **kwargs)

    @classmethod
    def on_new_pty(cls, **kwargs: Any) -> SlcanDeviceBus:
        """A device on a fresh pty, holding its slave; the host opens ``bus.port``."""
        master, slave, path = open_pty()
        try:
            return cls(master, hold_fd=slave, port=path, **kwargs)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise

    @property
    def tx_dropped(self) -> int:
        """Frames (and replies) lost to a full transmit FIFO: a host that stopped reading."""
        return self._tx.dropped

    # -- towards the host -------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the bus towards the host. ``timeout`` None: never wait (a full FIFO
        loses its oldest frames, as an adapter's does); else wait up to ``timeout`` s for room
        and raise :class:`can.CanOperationError` if there is none."""
        line = encode(msg)
        if not self.is_open:
            self._check_live()
            self.tx_closed += 1
            return
        with self._tx_lock:
            self._check_live()
            tx = self._tx
            try:
                if self._coalesce and timeout is None:
                    self._pending += line
                    self.sent += 1
                    return
                self._send_pending()
                if tx.queued:
                    tx.flush()
                if timeout is not None and tx.queued + len(line) > tx.limit:
                    self._wait_room(len(line), time.monotonic() + timeout)
                tx.send(line)
            except OSError as e:
                raise can.CanOperationError(f"{self.channel_info}: write failed: {e}") from e
            self.sent += 1

    def inject(self, raw: bytes) -> None:
        """Bytes to the host as they are (a fault: noise on the line), after what is queued."""
        self._answer(bytes(raw))

    def _check_live(self) -> None:
        if self._is_shutdown:    # its descriptor is closed: the number may be another file's now
            raise can.CanOperationError(f"{self.channel_info}: the bus is shut down")

    def _wait_room(self, size: int, deadline: float) -> None:
        tx = self._tx
        out = select.poll()
        out.register(self.fd, select.POLLOUT)
        while tx.queued + size > tx.limit:
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise can.CanOperationError(
                    f"{self.channel_info}: transmit FIFO full ({tx.queued} bytes): the host is "
                    "not reading")
            out.poll(left * 1e3)
            tx.flush()

    def _answer(self, data: bytes) -> None:
        with self._tx_lock:
            self._check_live()
            if self._coalesce:
                self._pending += data
                return
            try:
                self._tx.send(data)
            except OSError as e:
                raise can.CanOperationError(f"{self.channel_info}: write failed: {e}") from e

    def _send_pending(self) -> None:
        """What ``coalesce`` held, to the FIFO as one write (its frames stay whole: an overflow
        drops the group, never part of a line). Under ``_tx_lock``."""
        if self._pending:
            data = bytes(self._pending)
            self._pending.clear()
            self._tx.send(data)

    # -- from the host ----------------------------------------------------------------------------

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        rx, fd = self._rx, self.fd
        if not rx:
            self._check_live()
        while not rx:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                with self._tx_lock:
                    self._send_pending()
                    queued = self._tx.queued
                    if queued:
                        self._tx.flush()
                        queued = self._tx.queued
                if self.hung_up:
                    if left == 0.0:
                        return None, False
                    self._wait_host(left)
                    continue
                # select, not poll: microsecond timeouts. Writable matters only while the FIFO
                # holds bytes (woken when the host makes room); a hang-up shows as readable.
                r, w, _ = select.select((fd,), (fd,) if queued else (), (), left)
                if r:
                    self._read()
            except OSError as e:
                if self._is_shutdown:     # shut down by another thread meanwhile
                    return None, False
                raise can.CanOperationError(f"{self.channel_info}: {e}") from e
            if not (r or w) or (left == 0.0 and not rx):
                return None, False
        return rx.popleft(), False

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError:                  # EIO: no process holds the slave any more
            data = b""
        if not data:
            self._host_gone()
            return
        self._feed(data, time.time())

    def _host_gone(self) -> None:
        if not self.hung_up:
            logger.warning("%s: the host closed the port; the channel is closed",
                           self.channel_info)
        self.hung_up = True
        self.is_open = False
        self._buf.clear()
        self._skipping = False

    def _wait_host(self, left: float | None) -> None:
        """Hung up: POLLHUP holds until a host opens the slave again, so look now and then."""
        time.sleep(HUNG_UP_POLL_S if left is None else min(left, HUNG_UP_POLL_S))
        ev = self._hup.poll(0)
        if not (ev and ev[0][1] & select.POLLHUP):
            self.hung_up = False

    def _feed(self, data: bytes, stamp: float) -> None:
        if self._skipping:
            i = data.find(b"\r")
            if i < 0:
                return
            data = data[i + 1:]
            self._skipping = False
        buf = self._buf
        buf += data
        answers = bytearray()
        start = 0
        while (i := buf.find(b"\r", start)) >= 0:
            answers += self._command(bytes(buf[start:i]), stamp)
            start = i + 1
        del buf[:start]
        if len(buf) > MAX_LINE:
            self.garbage += 1
            self.refused += 1
            answers += _BELL
            buf.clear()
            self._skipping = True
        if answers:
            self._answer(bytes(answers))

    def _command(self, line: bytes, stamp: float) -> bytes:
        """The answer to one line (without its '\\r'); a frame goes to the receive queue."""
        kind = line[:1]
        if kind in (b"t", b"T", b"r", b"R"):
            msg = decode(line, stamp)
            if msg is None:
                return self._garbage()
            if not self.is_open or self.listen_only:
                self.refused += 1
                return _BELL
            self._rx.append(msg)
            self.received += 1
            if self._frame_reply is not None:
                return self._frame_reply
            return b"z\r" if kind in (b"t", b"r") else b"Z\r"
        self.commands.append(line)
        if line == b"":
            return _OK
        if line == b"C":
            self.is_open = False
            return _OK
        if line in (b"O", b"L"):
            self.is_open, self.listen_only = True, line == b"L"
            return _OK
        if line in BITRATES or _BTR.fullmatch(line):
            if self.is_open:
                self.refused += 1
                return _BELL
            if line in BITRATES:
                self.bitrate, self.btr = BITRATES[line], None
            else:
                self.bitrate, self.btr = None, line[1:].decode("ascii")
            return _OK
        if line == b"V":
            return b"V" + VERSION + _OK
        if line == b"N":
            return b"N" + self._serial + _OK
        if line == b"F":
            if not self.is_open:
                self.refused += 1
                return _BELL
            return b"F00" + _OK
        if _NOT_EMULATED.fullmatch(line):
            self.refused += 1
            return _BELL
        return self._garbage()

    def _garbage(self) -> bytes:
        self.garbage += 1
        self.refused += 1
        return _BELL

    # -- end --------------------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Stop the node's periodic sends, write what is queued if the host takes it now, close
        the master and the held slave."""
        if self._is_shutdown:
            return
        super().shutdown()
        with self._tx_lock:
            try:
                self._send_pending()
                self._tx.flush()
            except OSError:
                pass
            for fd in (self.fd, self._hold):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._hold = None
        self.is_open = False


def encode(msg: can.Message) -> bytes:
    """One classic CAN frame as an SLCAN line (Lawicel: ``tIIILDD…``, ``TIIIIIIIILDD…``, ``rIIIL``,
    ``RIIIIIIIIL``, upper-case hex, ``\\r``-terminated)."""
    if msg.is_fd or msg.is_error_frame:
        raise can.CanOperationError("SLCAN device: classic CAN data and remote frames only")
    ident, dlc = msg.arbitration_id, msg.dlc
    if msg.is_extended_id:
        if not 0 <= ident <= 0x1FFFFFFF:
            raise ValueError(f"extended identifier 0x{ident:X} is beyond 29 bits")
        head = b"R%08X%d" if msg.is_remote_frame else b"T%08X%d"
    else:
        if not 0 <= ident <= 0x7FF:
            raise ValueError(f"standard identifier 0x{ident:X} is beyond 11 bits")
        head = b"r%03X%d" if msg.is_remote_frame else b"t%03X%d"
    if not 0 <= dlc <= 8:
        raise ValueError(f"DLC {dlc} of a classic CAN frame (0-8)")
    if msg.is_remote_frame:
        return head % (ident, dlc) + _OK
    data = bytes(msg.data)
    if len(data) != dlc:
        raise ValueError(f"DLC {dlc} with {len(data)} data bytes")
    return head % (ident, dlc) + data.hex().upper().encode("ascii") + _OK


def decode(line: bytes, stamp: float = 0.0) -> can.Message | None:
    """A ``t``/``T``/``r``/``R`` line (without '\\r') → a Message; None if it is malformed (a
    non-hex digit, an identifier beyond 11/29 bits, a DLC above 8, data not of the DLC's length)."""
    m = (_STD if line[:1] in (b"t", b"r") else _EXT).fullmatch(line)
    if m is None:
        return None
    kind, ident, code, hexdata = m.groups()
    dlc = int(code)
    remote = kind in (b"r", b"R")
    if len(hexdata) != (0 if remote else 2 * dlc):
        return None
    return can.Message(timestamp=stamp, arbitration_id=int(ident, 16),
                       is_extended_id=len(ident) == 8, is_remote_frame=remote, dlc=dlc,
                       data=None if remote else bytes.fromhex(hexdata.decode("ascii")),
                       is_rx=True)
