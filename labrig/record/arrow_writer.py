"""The recorder's Arrow IPC record-batch messages, made from its numpy buffers without pyarrow.

On the control loop's hot path: a flush encodes here, in the loop thread, right after a tick.
"""

from __future__ import annotations

import struct
import sys

import numpy as np
import pyarrow as pa

from labrig.record.flatbuf import CONTINUATION, PREFIX, Flat, Message, RecordBatch


class BatchEncoder:
    """Arrow IPC record-batch messages made from the recorder's numpy buffers without pyarrow.

    Serialising through pyarrow (``pa.array`` per column, ``pa.RecordBatch.serialize``) is Python
    and C work with the GIL held per flush: done in a writer thread it keeps the control loop off
    the GIL at its deadlines, done in the loop it eats its slack. Here the message is assembled
    directly: for a batch of n rows the metadata flatbuffer differs from any other batch's of
    this schema only in its integers (body length, batch length, each column's (length, null
    count) node and its (offset, length) buffers), so one message serialised by pyarrow at
    start-up is the template and its integer fields are patched per n (cached per n); the body
    is each column's bytes (bools bit-packed, LSB first), 8-byte aligned, which is what pyarrow
    writes. The encoder checks itself against ``pa.RecordBatch.serialize`` byte for byte at
    start-up, for a few row counts and random data; if anything differs (another pyarrow, a
    big-endian host) it stays off and pyarrow is used. A flush is then only copying, cheap
    enough to do in the loop thread right after its tick, so the writer thread only does
    ``os.write`` + ``os.fsync`` (GIL released).
    """

    def __init__(self, schema: pa.Schema, dtypes: list[np.dtype]) -> None:
        self._schema = schema
        self._dtypes = dtypes
        self._bool = [d == np.dtype(bool) for d in dtypes]
        self._item = [d.itemsize for d in dtypes]
        self._meta: dict[int, tuple[bytes, list[tuple[int, int]], int]] = {}
        self.ok = False
        try:
            self._setup()
            self.ok = self._self_check()
        except Exception:  # noqa: BLE001 - any surprise: fall back to pyarrow
            self.ok = False

    @staticmethod
    def pyarrow_message(schema: pa.Schema, arrays: list[np.ndarray]) -> bytes:
        cols = [pa.array(a, type=t) for a, t in zip(arrays, schema.types)]
        return pa.RecordBatch.from_arrays(cols, schema=schema).serialize().to_pybytes()

    def _setup(self) -> None:
        """Find, in a message pyarrow serialised, the positions of the integers patched per n."""
        if sys.byteorder != "little":
            raise ValueError("big-endian host")
        n0 = 3
        msg = self.pyarrow_message(self._schema, [np.zeros(n0, dtype=d) for d in self._dtypes])
        cont, meta_len = struct.unpack_from("<Ii", msg, 0)
        if cont != CONTINUATION or meta_len <= 0:
            raise ValueError("unexpected framing")
        fb = Flat(msg[PREFIX : PREFIX + meta_len])
        message = fb.table(0)
        header = fb.field(message, Message.HEADER)
        if header is None:
            raise ValueError("no record batch header")
        rb = fb.table(header)
        if fb.field(rb, RecordBatch.COMPRESSION) is not None:
            raise ValueError("compressed batch")
        nodes, n_nodes = fb.vector(rb, RecordBatch.NODES, RecordBatch.NODE_SIZE)
        buffers, n_buffers = fb.vector(rb, RecordBatch.BUFFERS, RecordBatch.BUFFER_SIZE)
        body_len_at = fb.field(message, Message.BODY_LENGTH)
        length_at = fb.field(rb, RecordBatch.LENGTH)
        ncols = len(self._dtypes)
        if n_nodes != ncols or n_buffers != 2 * ncols or body_len_at is None or length_at is None:
            raise ValueError("unexpected layout")
        self._template = bytearray(msg[: PREFIX + meta_len])
        self._body_len_pos = PREFIX + body_len_at
        self._length_pos = PREFIX + length_at
        self._nodes_pos = PREFIX + nodes
        self._buffers_pos = PREFIX + buffers
        self._nodes = struct.Struct(f"<{2 * ncols}q")
        self._buffers = struct.Struct(f"<{4 * ncols}q")

    def _layout(self, n: int) -> tuple[bytes, list[tuple[int, int]], int]:
        got = self._meta.get(n)
        if got is None:
            spans, bufs, cur = [], [], 0
            for is_bool, size in zip(self._bool, self._item):
                nbytes = (n + 7) // 8 if is_bool else n * size
                bufs += (cur, 0, cur, nbytes)           # validity (none: no nulls), data
                spans.append((cur, nbytes))
                cur += (nbytes + 7) & ~7
            head = bytearray(self._template)
            struct.pack_into("<q", head, self._body_len_pos, cur)
            struct.pack_into("<q", head, self._length_pos, n)
            self._nodes.pack_into(head, self._nodes_pos, *([n, 0] * len(self._item)))
            self._buffers.pack_into(head, self._buffers_pos, *bufs)
            got = self._meta[n] = (bytes(head), spans, cur)
        return got

    def bind(self, arrays: list[np.ndarray]) -> None:
        """Encode from these column buffers (C-contiguous, one per column, reused) from now on."""
        self._src = [a if is_bool else memoryview(a).cast("B")
                     for a, is_bool in zip(arrays, self._bool)]

    def encode(self, n: int) -> bytearray:
        """The message of the first ``n`` rows of the bound buffers (the data is copied out)."""
        head, spans, body_len = self._layout(n)
        h = len(head)
        out = bytearray(h + body_len)
        out[:h] = head
        for src, is_bool, (off, nbytes) in zip(self._src, self._bool, spans):
            o = h + off
            if is_bool:
                out[o : o + nbytes] = memoryview(np.packbits(src[:n], bitorder="little"))
            else:
                out[o : o + nbytes] = src[:nbytes]
        return out

    def _self_check(self) -> bool:
        rng = np.random.default_rng(0)
        for n in (1, 5, 8, 9, 64, 101):
            arrays = []
            for d in self._dtypes:
                if d == np.dtype(bool):
                    arrays.append(rng.random(n) < 0.5)
                elif d.kind == "f":
                    arrays.append(rng.standard_normal(n).astype(d))
                else:
                    info = np.iinfo(d)
                    arrays.append(rng.integers(info.min, info.max, n, dtype=d, endpoint=True))
            self.bind(arrays)
            if bytes(self.encode(n)) != self.pyarrow_message(self._schema, arrays):
                self._meta.clear()
                return False
        self._meta.clear()
        self._src = []
        return True
