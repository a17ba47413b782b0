"""SLCAN (the Lawicel serial-line CAN protocol) read in bulk: :class:`FastSlcanBus`.

python-can 4.6.1's :class:`can.interfaces.slcan.slcanBus` reads its serial port one byte per
``read(1)`` call (python-can issue #2027; fixed by PR #2028, not in 4.6.1): two system calls per
byte (select and read) and the Python around them. At a 1 kHz CANopen cycle the host receives four
SLCAN lines a tick (TPDO1, TPDO2 and the adapter's ``z`` acknowledgements of SYNC and the RPDO,
~34 bytes). This subclass waits with ``select`` on the port's descriptor and reads whatever the
port holds in one call, then splits the lines itself; a ``recv`` deadline is kept to the
microsecond (the stock driver may overrun it by the port's 1 ms read timeout: a whole tick).

Replaced: the receive path (``_read``, ``_recv_internal``, ``flush``), and ``_write``, which every
command and frame goes through: one ``os.write``, without python-can's ``flush`` (tcdrain) after
each line — on a USB adapter that waits for the transfer to complete, three times a tick (SYNC and
two RPDOs). ``send`` writes python-can's line for the frame (the same bytes, formatted once as
bytes), and :meth:`FastSlcanBus.send_frames` writes several frames' lines in one ``os.write`` (a
tick's RPDOs and heartbeat: on a pty each write is a system call and a wake-up of the adapter's
reader). Opening, the bitrate commands and the ``V``/``N`` queries are python-can's. Behaviours
that differ on purpose:

* a line that is not a well-formed SLCAN frame or reply (a short line, a non-hex digit, a DLC above
  8, an identifier beyond 11/29 bits, data longer or shorter than the DLC, bytes that are not
  ASCII, a line longer than any frame) is counted in :attr:`FastSlcanBus.garbage` and skipped; the
  first one is logged as one warning line. The stock driver raises ``ValueError``/
  ``UnicodeDecodeError`` from ``recv`` on most of these, or silently takes extra digits;
* ``shutdown`` always releases the port: when the adapter is gone (the pty's other end closed, the
  USB device unplugged), writing the close command ``C`` fails; that is logged and the port is
  closed all the same. A second ``shutdown`` does nothing (the stock one writes ``C`` to the
  closed port and raises). An ``__init__`` that fails after the port was opened closes it.

Replies as the frames' place in the stream: an adapter answers every frame it takes for
transmission (``z``/``Z`` in Lawicel's protocol; a bare ``\r`` on some firmware, e.g. CANable 2;
BELL when it refuses one), in order with the frames it receives. :attr:`FastSlcanBus.unacked`
counts the frames written that have no reply yet, so a frame read while it is above 0 was taken
off the bus before the adapter took the last frame written: with the SYNC written last, a TPDO
read then answers an earlier SYNC. :meth:`FastSlcanBus.recv_cyclic` is the cyclic phase's read on
that basis: the cyclic PDOs' lines decoded straight to their data (no Message, no regex), every
other line as ``recv`` has it. Whether the adapter replies to frames at all is
:attr:`FastSlcanBus.replies_to_frames` (more replies than the commands written: python-can's open
writes five, each answered).

A read error (the adapter gone) is a :class:`can.CanOperationError` naming the channel.
"""

from __future__ import annotations

import collections
import logging
import os
import re
import select
import termios
import threading
import time
from collections.abc import Iterable
from contextlib import suppress
from typing import Any

import serial
from can import CanOperationError, Message, typechecking
from can.interfaces.slcan import slcanBus
from can.util import CAN_FD_DLC, len2dlc

logger = logging.getLogger(__name__)

# No SLCAN line is longer: 'D' + 8 id digits + DLC digit + 64 data bytes as hex + '\r' = 139. A
# longer run of bytes without a terminator is noise, dropped up to the next terminator.
MAX_LINE = 160
# Bytes of a skipped line kept for the warning and for :attr:`FastSlcanBus.last_garbage`.
SHOW_BYTES = 40

_BELL = 0x07
# Frames as the Lawicel protocol writes them: a type letter, the identifier in hex (3 digits
# standard, at most 0x7FF; 8 extended, at most 0x1FFFFFFF), one DLC digit, the data in hex.
# Upper or lower case hex (adapters differ); nothing else on the line. Matched after the letter.
_STD = re.compile(rb"([0-7][0-9A-Fa-f]{2})([0-9A-Fa-f])([0-9A-Fa-f]*)")
_EXT = re.compile(rb"([01][0-9A-Fa-f]{7})([0-9A-Fa-f])([0-9A-Fa-f]*)")
# The letter → (pattern, extended, remote, FD, bit-rate switch); 'x' is CANDapter's 'T'.
_KINDS = {
    ord("t"): (_STD, False, False, False, False),
    ord("T"): (_EXT, True, False, False, False),
    ord("x"): (_EXT, True, False, False, False),
    ord("r"): (_STD, False, True, False, False),
    ord("R"): (_EXT, True, True, False, False),
    ord("d"): (_STD, False, False, True, False),
    ord("D"): (_EXT, True, False, True, False),
    ord("b"): (_STD, False, False, True, True),
    ord("B"): (_EXT, True, False, True, True),
}
# Replies that carry no frame: 'z'/'Z' (a frame taken for transmission), 'V'/'v'/'N' (version,
# serial number: ``get_version``/``get_serial_number`` read those through ``_read``), 'F' (status
# flags). The rest of a reply is printable ASCII without spaces.
_REPLY = re.compile(rb"[zZ]|[VvN][\x21-\x7e]{1,40}|F[0-9A-Fa-f]{2}")


def _min_one(fd: int) -> bool:
    """VMIN 1 on the port (pyserial sets 0: a non-blocking read of nothing then returns b"", as a
    hang-up does); with 1 it raises EAGAIN, so a look at the port is one read. pyserial itself
    reads only after select, which VMIN does not change. False if it cannot be set (not a tty)."""
    try:
        attrs = termios.tcgetattr(fd)
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 1, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
        return not os.get_blocking(fd)
    except (termios.error, OSError):
        return False


class FastSlcanBus(slcanBus):
    """python-can's ``slcan`` interface with a bulk-reading receive path (see the module doc).

    Takes every argument of :class:`can.interfaces.slcan.slcanBus`; pass ``sleep_after_open=0``
    for an emulated adapter on a pty (python-can waits 2 s after opening for a USB adapter).

    Counters: :attr:`garbage` (lines skipped), :attr:`nacks` (BELL replies: the adapter refused a
    command, e.g. a frame sent while its channel is closed or its transmit FIFO is full)."""

    def __init__(self, channel: typechecking.ChannelStr, *args: Any, **kwargs: Any) -> None:
        self._lines: collections.deque[bytes] = collections.deque()
        self._skipping = False            # inside an overlong line: drop to the next terminator
        self._stamp = 0.0                 # time.time() of the read that completed self._lines
        self._fd: int | None = None
        self.garbage = 0
        self.nacks = 0
        self.last_garbage = b""
        self.unacked = 0                  # frames written without their reply yet (>= 0)
        self.frames_out = 0               # frames written ('t'/'T'/'r'/'R'/FD lines)
        self.commands_out = 0             # command lines written (open, close, bitrate, V, N)
        self.replies = 0                  # reply lines read: z, Z, empty (OK), BELL
        self._acct = threading.Lock()     # the counts above: a sender and a reader thread
        self._channel = channel
        self._where = f"slcan {channel}"
        try:
            super().__init__(channel, *args, **kwargs)
        except BaseException:
            port = getattr(self, "serialPortOrig", None)
            if port is not None:          # opened, then the bitrate or open command failed
                with suppress(Exception):
                    port.close()
            raise
        try:
            self._fd = int(self.serialPortOrig.fileno())
        except Exception:                 # a URL handler without a descriptor (socket://, ...)
            self._fd = None
        self._look = False                # a read of nothing is EAGAIN, not b"" (see _min_one)
        if self._fd is not None:
            self._look = _min_one(self._fd)

    # -- reading ----------------------------------------------------------------------------------

    def _fill(self, deadline: float | None, look_first: bool = False) -> bool:
        """Read what the port holds (waiting until ``deadline``, monotonic s; None: no limit) and
        split it into lines. False: the deadline passed with nothing read (see :meth:`_take`)."""
        data = self._take(deadline, look_first)
        if data is None:
            return False
        self._stamp = time.time()
        self._split(data)
        return True

    def _take(self, deadline: float | None, look_first: bool = False) -> bytes | None:
        """The bytes the port holds, waiting until ``deadline`` (monotonic s; None: no limit) for
        some; None: the deadline passed with nothing read.

        On a port with a descriptor: ``select`` (µs deadlines) and one ``os.read`` of everything
        waiting — two system calls, where pyserial's ``read(max(1, in_waiting))`` makes five
        (ioctl, select, ioctl, select, read). Elsewhere (``socket://`` and other URL handlers)
        pyserial's ``read(max(1, in_waiting))``, bounded by the port's own read timeout.
        ``look_first``: one read before any wait (no select when the bytes are there already)."""
        fd = self._fd
        try:
            if fd is not None and self._look and deadline is not None and (
                    look_first or deadline <= time.monotonic()):
                # A look, not a wait (a drain before SYNC): one read, no select.
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    if not look_first:
                        return None
                    return self._take(deadline)     # nothing there yet: wait for it
                if not data:
                    raise CanOperationError(f"{self._where}: the port hung up")
            elif fd is not None:
                while True:
                    left = None if deadline is None else max(0.0, deadline - time.monotonic())
                    if not select.select((fd,), (), (), left)[0]:
                        return None
                    try:
                        data = os.read(fd, 65536)
                    except BlockingIOError:   # readable, then taken: wait on
                        continue
                    if not data:              # readable with nothing to read: the end
                        raise CanOperationError(f"{self._where}: the port hung up")
                    break
            else:
                port = self.serialPortOrig
                while True:
                    n = port.in_waiting
                    if not n and deadline is not None and time.monotonic() >= deadline:
                        return None
                    data = port.read(max(1, n))
                    if data:
                        break
        except (OSError, serial.SerialException) as e:
            raise CanOperationError(f"{self._where}: read failed: {e}") from e
        return data

    def _split(self, data: bytes) -> None:
        """Complete lines into ``self._lines``, without their '\\r' (a line ended by BELL keeps
        its '\\a'); the incomplete rest stays in ``self._buffer``."""
        if self._skipping:                # the tail of an overlong line, counted already
            ends = [i for i in (data.find(b"\r"), data.find(b"\a")) if i >= 0]
            if not ends:
                return
            data = data[min(ends) + 1:]
            self._skipping = False
        buf = self._buffer
        buf += data
        if b"\a" not in buf:              # the usual chunk: split in C
            parts = bytes(buf).split(b"\r")
            rest = parts.pop()
            self._lines.extend(parts)
            buf[:] = rest
        else:                             # a BELL reply (or noise) somewhere: line by line
            start, end = 0, len(buf)
            lines, find = self._lines, buf.find
            while start < end:
                i = find(b"\r", start)
                j = find(b"\a", start, end if i < 0 else i)
                if j >= 0:
                    lines.append(bytes(buf[start:j + 1]))
                    start = j + 1
                elif i >= 0:
                    lines.append(bytes(buf[start:i]))
                    start = i + 1
                else:
                    break
            del buf[:start]
        if len(buf) > MAX_LINE:
            self._skip(bytes(buf), "a line longer than any SLCAN frame")
            buf.clear()
            self._skipping = True

    def _next_line(self, deadline: float | None) -> bytes | None:
        lines = self._lines
        while not lines:
            if not self._fill(deadline):
                return None
        return lines.popleft()

    def _read(self, timeout: float | None) -> str | None:
        """The next line, terminator included, as python-can's ``_read`` returns it (for
        ``get_version``/``get_serial_number``); latin-1, so no byte can fail to decode."""
        deadline = None if timeout is None else time.monotonic() + timeout
        line = self._next_line(deadline)
        if line is None:
            return None
        return line.decode("latin-1") + ("" if line[-1:] == b"\a" else "\r")

    def flush(self) -> None:
        self._lines.clear()
        self._skipping = False
        super().flush()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if self._queue.qsize():        # lines put back by get_version/get_serial_number
                line = self._queue.get_nowait().encode("latin-1")
                if line[-1:] == b"\r":
                    line = line[:-1]
                stamp = time.time()
            else:
                got = self._next_line(deadline)
                if got is None:
                    return None, False
                line, stamp = got, self._stamp
            msg = self._parse(line, stamp)
            if msg is not None:
                return msg, False

    def recv_arrived(self) -> list[Message]:
        """Every frame that has arrived, without waiting: what is buffered, and one look at the
        port (one read where ``recv(0.0)`` until None makes two: the second finds nothing).
        Replies are consumed as ``recv`` does; python-can's receive filters are not applied (its
        ``recv`` applies them: a caller with filters uses that)."""
        if self._queue.qsize():            # lines put back by get_version: recv's own path
            out = []
            while (msg := self.recv(0.0)) is not None:
                out.append(msg)
            return out
        lines = self._lines
        if not lines or self._look:
            self._fill(0.0 if self._look else time.monotonic())
        stamp, parse = self._stamp, self._parse
        out = [m for m in map(lambda line: parse(line, stamp), lines) if m is not None]
        lines.clear()
        return out

    def _reply(self) -> None:
        """A reply line: the oldest frame (or command) written has its answer."""
        self._replied(1)

    def _replied(self, n: int) -> None:
        """``n`` reply lines in a row: the ``n`` oldest frames (or commands) written have their
        answers (counted under the lock once)."""
        with self._acct:
            self.replies += n
            self.unacked = max(0, self.unacked - n)

    @property
    def replies_to_frames(self) -> bool:
        """The adapter answers frames (``z``, ``\\r`` or BELL each): more replies than commands
        written, once frames have been written and answered (python-can's open writes five
        commands, each answered with ``\\r``: those replies may come while frames wait for
        theirs, which is why :attr:`unacked` is clamped at 0 and exact again once every frame
        written has been answered)."""
        return self.frames_out > 0 and self.replies > self.commands_out

    def recv_cyclic(self, heads: dict[bytes, int], got: list[bytes | None],
                    deadline: float, other: Any) -> int:
        """Read until every slot of ``got`` holds the data of a frame that came after the reply
        to the last frame written (its place in the stream: see the module doc), or until
        ``deadline`` (monotonic s). ``heads`` maps a cyclic frame's first four line bytes
        (``b"t285"``: a standard data frame and its identifier) to its slot; such a frame's data
        goes to its slot (the later of two after the reply), and one read while frames still
        wait for their reply is counted and dropped (returned: how many). Every other frame goes
        to ``other`` as a Message, as ``recv`` makes it; replies and garbage are as in ``recv``.
        python-can's receive filters are not applied."""
        lines = self._lines
        queued = self._queue
        while queued.qsize():              # lines put back by get_version: in front, in order
            lines.appendleft(queued.get_nowait().encode("latin-1").rstrip(b"\r"))
        need = got.count(None)
        stale = 0
        taken = 0                          # "z" replies not yet counted (see _replied)
        look_first = True                  # the replies to the last tick's frames wait there
        while need:
            if not lines:
                data = self._take(deadline, look_first)
                look_first = False
                if data is None:
                    break
                if self._buffer or self._skipping:
                    self._stamp = time.time()
                    self._split(data)
                    continue
                # The usual chunk, decoded whole: a run of "z" replies, then nothing, or only
                # whole lines of the cyclic frames, each well formed. Anything else (another
                # frame, a BELL, an empty reply, a line cut by the read, a TPDO read while
                # frames wait for their replies) is split into lines and read one by one below,
                # from where this left it: the same counts and the same slots either way.
                rest = data.lstrip(b"z\r")
                nz = len(data) - len(rest)
                if nz and data[:nz] != b"z\r" * (nz >> 1):
                    rest, nz = data, 0         # not only replies: all of it line by line
                taken += nz >> 1
                if not rest:
                    continue
                if taken:
                    self._replied(taken)
                    taken = 0
                decoded = None if self.unacked else self._cyclic_lines(rest, heads)
                if decoded is None:
                    self._stamp = time.time()
                    self._split(rest)
                    continue
                for k, payload, end in decoded:
                    if got[k] is None:
                        need -= 1
                    got[k] = payload
                    if not need:               # as below: what follows waits for the next read
                        if end < len(rest):
                            self._stamp = time.time()
                            self._split(rest[end:])
                        break
                continue
            line = lines.popleft()
            if line == b"z":               # a frame taken (most lines of a cycle): as _parse does,
                taken += 1                 # counted once the run of replies ends
                continue
            if taken:
                self._replied(taken)
                taken = 0
            slot = heads.get(line[:4])
            if slot is not None:
                data = _frame_data(line)
                if data is None:
                    self._parse(line, self._stamp)     # malformed: counted as garbage
                elif self.unacked:
                    stale += 1
                else:
                    if got[slot] is None:
                        need -= 1
                    got[slot] = data
                continue
            msg = self._parse(line, self._stamp)
            if msg is not None:
                other(msg)
        if taken:
            self._replied(taken)
        return stale

    @staticmethod
    def _cyclic_lines(rest: bytes,
                      heads: dict[bytes, int]) -> list[tuple[int, bytes, int]] | None:
        """``rest`` (recv_cyclic's usual chunk) as whole lines of the cyclic frames only, each a
        head of ``heads`` and its data (:func:`_frame_data`), then '\\r': [(slot, data, where
        the next line starts)] in order; None if any byte is otherwise (the line-by-line read
        then takes all of it, as it would have)."""
        out = []
        pos, n = 0, len(rest)
        while pos < n:
            end = rest.find(b"\r", pos)
            if end < 0:
                return None
            line = rest[pos:end]
            slot = heads.get(line[:4])
            if slot is None:
                return None
            data = _frame_data(line)
            if data is None:
                return None
            pos = end + 1
            out.append((slot, data, pos))
        return out

    def take_lines(self, deadline: float) -> list[bytes]:
        """Every complete line that has arrived (without its '\\r'), oldest first: those already
        buffered, or else what one read of the port brings (a look when ``deadline``, monotonic
        s, has passed; a wait until it otherwise); [] if nothing came. For a reader that decodes
        its cyclic frames' lines itself (``CanOpenDAQ`` with the node producing SYNC); every other
        line goes to :meth:`parse_line`, which counts replies and garbage as ``recv`` does. The
        ``z`` replies (a frame taken: two or three lines a tick) are counted here and left out."""
        lines = self._lines
        queued = self._queue
        while queued.qsize():              # lines put back by get_version: in front, in order
            lines.appendleft(queued.get_nowait().encode("latin-1").rstrip(b"\r"))
        if not lines:
            self._fill(deadline)
        out = [line for line in lines if line != b"z"]
        if len(out) != len(lines):
            self._replied(len(lines) - len(out))
        lines.clear()
        return out

    def parse_line(self, line: bytes) -> Message | None:
        """A line of :meth:`take_lines` as ``recv`` makes it: a Message, or None for a reply
        (counted) or garbage (counted)."""
        return self._parse(line, self._stamp)

    # -- writing ----------------------------------------------------------------------------------

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """``msg`` to the adapter, as python-can's ``send`` writes it (``timeout``: the port's
        write timeout for what the descriptor does not take at once, None: wait)."""
        if timeout != self.serialPortOrig.write_timeout:
            self.serialPortOrig.write_timeout = timeout
        self.send_raw(_line(msg) + b"\r", 1)

    def send_frames(self, msgs: Iterable[Message], timeout: float | None = None) -> None:
        """Several frames, in order, in one write (see :meth:`send`); the adapter answers each
        as if it had come alone."""
        if timeout != self.serialPortOrig.write_timeout:
            self.serialPortOrig.write_timeout = timeout
        lines = [_line(m) + b"\r" for m in msgs]
        self.send_raw(b"".join(lines), len(lines))

    def send_raw(self, data: bytes, frames: int) -> None:
        """``frames`` frames' lines, already formatted (:func:`frame_line`), in one write: a
        caller's cyclic frames built once (the same bytes as :meth:`send_frames`). Every frame
        goes through here (``send``, ``send_frames``)."""
        # Counted before the write: the reply may be read (by another thread, canopen's Notifier
        # at open) before the write returns.
        with self._acct:
            self.frames_out += frames
            self.unacked += frames
        try:
            self._write_bytes(data)
        except BaseException:
            with self._acct:
                self.frames_out -= frames
                self.unacked = max(0, self.unacked - frames)
            raise

    def _write(self, string: str) -> None:
        """One command line (python-can's open, close, bitrate and queries) to the adapter."""
        self._write_bytes(string.encode() + self.LINE_TERMINATOR)
        self.commands_out += 1

    def _write_bytes(self, data: bytes) -> None:
        """Lines to the adapter: one ``os.write`` on the port's descriptor when it takes them all
        (the usual case), else pyserial's ``write`` for the rest (which waits, within the port's
        write timeout). No ``tcdrain``: the stock driver's ``flush`` after every line waits for a
        USB adapter's transfer to complete."""
        fd = self._fd
        try:
            if fd is not None:
                try:
                    n = os.write(fd, data)
                except BlockingIOError:
                    n = 0
                if n == len(data):
                    return
                data = data[n:]
            self.serialPortOrig.write(data)
        except (OSError, serial.SerialException) as e:
            raise CanOperationError(f"{self._where}: write failed: {e}") from e

    # -- parsing ----------------------------------------------------------------------------------

    def _parse(self, line: bytes, stamp: float) -> Message | None:
        """A frame line without its '\\r' (``t``/``T``/``x``/``r``/``R``, FD ``d``/``D``/``b``/
        ``B``) → a Message; a reply (OK, BELL, ``z``…) → None; anything else is counted as
        garbage → None."""
        if not line or line == b"z" or line == b"Z":
            self._reply()                  # OK, or a frame taken: what a cycle mostly reads
            return None
        spec = _KINDS.get(line[0])
        m = None if spec is None else spec[0].fullmatch(line, 1)
        if spec is None or m is None:
            if line[-1] == _BELL:
                if len(line) == 1:
                    self._reply()
                    self.nacks += 1
                    if self.nacks == 1:
                        logger.warning("%s: the adapter refused a command (BELL reply; further "
                                       "ones are counted)", self._where)
                    return None
                self._skip(line, "a line ended by BELL")
            elif _REPLY.fullmatch(line) is None:
                self._skip(line, "a line that is not an SLCAN frame")
            return None
        _, extended, remote, fd, brs = spec
        ident, code, hexdata = m.groups()
        size = int(code, 16)
        if fd:
            size = CAN_FD_DLC[size]
        elif size > 8:
            self._skip(line, f"a frame with DLC {size} (classic CAN: 0-8)")
            return None
        if len(hexdata) != (0 if remote else 2 * size):
            self._skip(line, f"a frame whose data is not the {size} bytes of its DLC")
            return None
        return Message(
            timestamp=stamp,
            arbitration_id=int(ident, 16),
            is_extended_id=extended,
            is_remote_frame=remote,
            is_fd=fd,
            bitrate_switch=brs,
            dlc=size,
            data=None if remote else bytes.fromhex(hexdata.decode("ascii")),
            channel=self._channel,
            is_rx=True,
        )

    def _skip(self, line: bytes, what: str) -> None:
        self.garbage += 1
        self.last_garbage = line[:SHOW_BYTES]
        if self.garbage == 1:
            more = "..." if len(line) > SHOW_BYTES else ""
            logger.warning("%s: skipped %s: %r%s (further ones are counted)", self._where, what,
                           line[:SHOW_BYTES], more)

    # -- closing ----------------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Close the adapter's channel (``C``) and the port; the port is released even when the
        adapter cannot take ``C`` any more (logged: one line)."""
        if self._is_shutdown:
            return
        try:
            super().shutdown()
        except CanOperationError as e:
            logger.warning("%s: the adapter did not take the close command (%s); port closed",
                           self._where, e.__cause__ or e)
            with suppress(Exception):
                self.serialPortOrig.close()
        finally:
            self._fd = None               # closed: its number may be another file's next


def _frame_data(line: bytes) -> bytes | None:
    """The data of a cyclic frame's line (without its '\\r'; its head, the letter and the
    identifier, matched by the caller): the DLC digit and as many hex byte pairs, decoded; None if
    the line is not that."""
    size = line[4] - 48 if len(line) > 4 else -1
    if not 0 <= size <= 8 or len(line) != 5 + 2 * size:
        return None
    try:
        data = bytes.fromhex(line[5:].decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        return None
    # fromhex skips whitespace: a line with some is shorter than its DLC says
    return data if len(data) == size else None


def frame_line(msg: Message) -> bytes:
    """The SLCAN line of ``msg`` with its ``\\r``: what :meth:`FastSlcanBus.send` writes."""
    return _line(msg) + b"\r"


def _line(msg: Message) -> bytes:
    """The SLCAN line of ``msg`` without its terminator, byte for byte what python-can 4.6.1's
    ``slcanBus.send`` writes (upper-case hex; FD lengths as their DLC code)."""
    ident = msg.arbitration_id
    if msg.is_remote_frame:
        return (b"R%08X%d" if msg.is_extended_id else b"r%03X%d") % (ident, msg.dlc)
    if msg.is_fd:
        if msg.bitrate_switch:
            head = b"B%08X%X" if msg.is_extended_id else b"b%03X%X"
        else:
            head = b"D%08X%X" if msg.is_extended_id else b"d%03X%X"
        return head % (ident, len2dlc(msg.dlc)) + msg.data.hex().upper().encode()
    head = b"T%08X%d" if msg.is_extended_id else b"t%03X%d"
    return head % (ident, msg.dlc) + msg.data.hex().upper().encode()
