"""The Arrow IPC stream layout both sides of a recording read: the message framing, the fields of
the Message and RecordBatch tables (Arrow's Message.fbs), and the one flatbuffer walker.

The writer reads a message pyarrow serialised to find the integers it patches per batch
(labrig.record.arrow_writer); the reader checks every message of a recording before pyarrow
decodes it (labrig.record.arrow_reader). Both use :class:`Flat`.

Why a walker of our own and not ``pyarrow.ipc.MessageReader`` on the read side: the reader must
tell a torn tail (a crash mid-write: the rows before it are kept) from corruption (one error),
and MessageReader does not. It ends the same way at an end-of-stream marker, at the end of the
bytes without one and at zero fill (a finalised run missing its marker or a crash's zeroed tail
would pass as whole); it reports a body cut short only in an OSError's text; and it leaves a
record batch's row count, nodes and buffers unchecked against the recording's columns (pyarrow's
decoder catches some of that later, in its own words, not the one-line errors ``load`` gives).
"""

from __future__ import annotations

import struct

# Every encapsulated message starts with this continuation marker, followed by an int32 metadata
# length; a zero length is the end-of-stream marker.
CONTINUATION = 0xFFFFFFFF
EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"
PREFIX = 8                     # the continuation marker and the metadata length

# MessageHeader union tags.
MSG_SCHEMA = 1
MSG_RECORD_BATCH = 3


class Message:
    """Fields of the Message table (0 version, 4 custom_metadata: not read)."""

    HEADER_TYPE = 1
    HEADER = 2
    BODY_LENGTH = 3


class RecordBatch:
    """Fields of the RecordBatch table, and the sizes of the structs in its vectors: a FieldNode
    is (length, null_count), a Buffer (offset, length), each two int64."""

    LENGTH = 0
    NODES = 1
    BUFFERS = 2
    COMPRESSION = 3
    NODE_SIZE = 16
    BUFFER_SIZE = 16


class Flat:
    """Bounds-checked reading of one flatbuffer (an Arrow IPC message's metadata): every offset
    followed is checked against the buffer and every count against what the buffer can hold, so
    corrupt metadata is a ValueError, never a read outside it nor a long loop."""

    def __init__(self, buf: memoryview | bytes) -> None:
        self.buf, self.size = buf, len(buf)

    def get(self, fmt: str, off: int) -> int:
        if off < 0 or off + struct.calcsize(fmt) > self.size:
            raise ValueError("offset out of range")
        return struct.unpack_from(fmt, self.buf, off)[0]

    def table(self, at: int) -> int:
        """The table whose offset is stored at ``at`` (0: the root table)."""
        pos = at + self.get("<I", at)
        vtable = pos - self.get("<i", pos)
        size = self.get("<H", vtable)
        if size < 4 or size % 2:
            raise ValueError("bad vtable")
        self.get("<H", vtable + size - 2)
        return pos

    def field(self, table: int, i: int) -> int | None:
        """Absolute position of field ``i`` of the table at ``table`` (None if absent)."""
        vtable = table - self.get("<i", table)
        slot = 4 + 2 * i
        if slot + 2 > self.get("<H", vtable):
            return None
        off = self.get("<H", vtable + slot)
        return table + off if off else None

    def scalar(self, table: int, i: int, fmt: str) -> int:
        pos = self.field(table, i)
        return 0 if pos is None else self.get(fmt, pos)

    def vector(self, table: int, i: int, item: int) -> tuple[int, int]:
        """(start, count) of a vector of ``item``-byte structs (0, 0 if absent)."""
        pos = self.field(table, i)
        if pos is None:
            return 0, 0
        vec = pos + self.get("<I", pos)
        count = self.get("<I", vec)
        if vec + 4 + count * item > self.size:
            raise ValueError("vector out of range")
        return vec + 4, count
