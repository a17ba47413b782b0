"""Reading samples.arrows: the complete prefix of the stream found and its tail classified (a torn
tail is dropped, anything else wrong is one error), every message checked against meta.json's
columns before pyarrow decodes it, then the columns as numpy arrays."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from labrig.errors import RecordingError, clip
from labrig.record.bounded import read_bounded
from labrig.record.flatbuf import (
    CONTINUATION,
    MSG_RECORD_BATCH,
    MSG_SCHEMA,
    PREFIX,
    Flat,
    Message,
    RecordBatch,
)
from labrig.record.layout import arrow_schema
from labrig.record.messages import first_line, shown_path

MAX_SAMPLES_BYTES = 4 << 30

# What pyarrow raises for bytes that are not what they claim (its IO errors are OSErrors, a name
# that is not UTF-8 a UnicodeDecodeError): after the checks of the scan, each is corrupt data.
_ARROW_ERRORS = (pa.ArrowException, OSError, ValueError, TypeError, IndexError, OverflowError,
                 MemoryError)


@dataclass
class StreamScan:
    end: int  # byte offset just past the last complete message
    eos: bool  # end-of-stream marker seen (the writer closed cleanly)
    torn: bool  # bytes after `end` that are an incomplete message (crash mid-write)


def batch_problem(fb: Flat, message: int, body_len: int,
                  layout: list[tuple[bool, int]]) -> str | None:
    """What is wrong with a record batch's header for this recording's columns (None: nothing).

    The recorder writes one layout only (no nulls, no compression, per column a validity buffer
    and a data buffer of the batch's length, inside the body), so anything else is corruption,
    refused here before pyarrow reads the batch: a flipped row count or buffer offset cannot send
    a reader past the message."""
    pos = fb.field(message, Message.HEADER)
    if pos is None:
        return "no record batch header"
    rb = fb.table(pos)
    n = fb.scalar(rb, RecordBatch.LENGTH, "<q")
    if n < 0:
        return f"a row count of {n}"
    if fb.field(rb, RecordBatch.COMPRESSION) is not None:
        return "compressed (the recorder never compresses)"
    nodes, n_nodes = fb.vector(rb, RecordBatch.NODES, RecordBatch.NODE_SIZE)
    buffers, n_buffers = fb.vector(rb, RecordBatch.BUFFERS, RecordBatch.BUFFER_SIZE)
    if n_nodes != len(layout) or n_buffers != 2 * len(layout):
        return f"{n_nodes} field nodes and {n_buffers} buffers for {len(layout)} columns"
    for j, (is_bool, itemsize) in enumerate(layout):
        node = nodes + RecordBatch.NODE_SIZE * j
        length, nulls = fb.get("<q", node), fb.get("<q", node + 8)
        if length != n or nulls != 0:
            return f"column {j} has {length} values ({nulls} null) in a batch of {n} rows"
        bits = (n + 7) // 8
        for k, need in ((0, bits), (1, bits if is_bool else n * itemsize)):
            at = buffers + RecordBatch.BUFFER_SIZE * (2 * j + k)
            off, size = fb.get("<q", at), fb.get("<q", at + 8)
            if off < 0 or size < 0 or off + size > body_len:
                return f"column {j}: a buffer outside the message body"
            if size < need and not (k == 0 and size == 0):
                return f"column {j}: a {size}-byte buffer for {n} rows"
    return None


def scan_stream(data: memoryview, path: Path, layout: list[tuple[bool, int]],
                check_schema: Any) -> StreamScan:
    """Walk the IPC framing, finding the complete prefix and classifying the tail. The schema
    message goes to ``check_schema`` (it raises if the columns are not meta.json's), then each
    complete record batch's header is checked against those columns (``batch_problem``)."""
    n = len(data)
    if n == 0:
        raise RecordingError(f"{path}: empty file, not an Arrow IPC stream")
    pos = 0
    index = 0
    while pos < n:
        remaining = n - pos
        if index > 0 and data[pos] == 0 and not np.frombuffer(data, np.uint8, offset=pos).any():
            # Zero fill past the last fsync is what some filesystems leave after a crash.
            return StreamScan(pos, eos=False, torn=True)
        if remaining < PREFIX:
            if index == 0:
                raise RecordingError(f"{path}: not an Arrow IPC stream (only {n} bytes)")
            return StreamScan(pos, eos=False, torn=True)
        cont, meta_len = struct.unpack_from("<Ii", data, pos)
        if cont != CONTINUATION:
            if index == 0:
                raise RecordingError(f"{path}: not an Arrow IPC stream")
            raise RecordingError(f"{path}: corrupt Arrow message framing at byte {pos}")
        if meta_len == 0:
            if index == 0:
                raise RecordingError(f"{path}: an Arrow IPC stream without a schema")
            if pos + PREFIX < n:
                raise RecordingError(
                    f"{path}: {n - pos - PREFIX} unexpected bytes after end of stream"
                )
            return StreamScan(pos + PREFIX, eos=True, torn=False)
        if meta_len < 0:
            raise RecordingError(f"{path}: corrupt Arrow message length at byte {pos}")
        if remaining - PREFIX < meta_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return StreamScan(pos, eos=False, torn=True)
        fb = Flat(data[pos + PREFIX : pos + PREFIX + meta_len])
        try:
            message = fb.table(0)
            header_type = fb.scalar(message, Message.HEADER_TYPE, "<B")
            body_len = fb.scalar(message, Message.BODY_LENGTH, "<q")
        except (ValueError, struct.error):
            what = "not an Arrow IPC stream" if index == 0 else f"corrupt message at byte {pos}"
            raise RecordingError(f"{path}: {what}") from None
        expected = MSG_SCHEMA if index == 0 else MSG_RECORD_BATCH
        if header_type != expected:
            what = "schema" if index == 0 else "record batch"
            raise RecordingError(
                f"{path}: expected an Arrow {what} at byte {pos}, found message type {header_type}"
            )
        if body_len < 0 or (index == 0 and body_len != 0):
            raise RecordingError(
                f"{path}: corrupt Arrow message body length {body_len} at byte {pos}"
            )
        if remaining - PREFIX - meta_len < body_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return StreamScan(pos, eos=False, torn=True)
        if index == 0:
            check_schema(data[pos : pos + PREFIX + meta_len])
        else:
            try:
                problem = batch_problem(fb, message, body_len, layout)
            except (ValueError, struct.error):
                problem = "its header does not parse"
            if problem is not None:
                raise RecordingError(f"{path}: corrupt record batch at byte {pos}: {problem}")
        pos += PREFIX + meta_len + body_len
        index += 1
    return StreamScan(pos, eos=False, torn=False)


def read_samples(path: Path, spec: dict[str, str]) -> tuple[dict[str, np.ndarray], StreamScan]:
    """The columns of ``spec`` (meta.json's) from samples.arrows, and how its stream ended."""
    raw = read_bounded(path, MAX_SAMPLES_BYTES)
    shown = shown_path(path)
    layout = [(d == "bool", np.dtype(d).itemsize) for d in spec.values()]
    expected = arrow_schema(spec)

    def check_schema(message: memoryview) -> None:
        try:
            schema = pa.ipc.read_schema(pa.py_buffer(message))
            same = schema.equals(expected)
            got = "" if same else clip(", ".join(f"{f.name}:{f.type}" for f in schema), 120)
        except _ARROW_ERRORS as exc:
            raise RecordingError(
                f"{shown}: corrupt Arrow schema: {clip(first_line(exc), 100)}"
            ) from None
        if not same:
            raise RecordingError(f"{shown}: columns ({got}) do not match meta.json")

    scan = scan_stream(memoryview(raw), Path(shown), layout, check_schema)
    buf = pa.py_buffer(raw).slice(0, scan.end)
    try:
        reader = pa.ipc.open_stream(pa.BufferReader(buf))
        schema = reader.schema
        if not schema.equals(expected):
            raise RecordingError(f"{shown}: columns do not match meta.json")
        batches = []
        for batch in reader:
            batch.validate(full=True)        # every buffer consistent with its declared length
            batches.append(batch)
        table = pa.Table.from_batches(batches, schema=schema)
    except RecordingError:
        raise
    except _ARROW_ERRORS as exc:
        raise RecordingError(f"{shown}: corrupt Arrow data: {clip(first_line(exc), 100)}") from None
    columns: dict[str, np.ndarray] = {}
    for name, dtype in spec.items():
        col = table.column(name)
        if col.null_count:
            raise RecordingError(f"{shown}: column {name!r} has {col.null_count} nulls")
        arr = np.asarray(col.to_numpy(), dtype=np.dtype(dtype))
        if not arr.flags.writeable:
            # Zero-copy views of the read buffer are read-only; callers expect plain arrays.
            arr = arr.copy()
        columns[name] = arr
    return columns, scan
