"""Crash-safe recording of every controller run.

A run directory holds three files::

    meta.json       written atomically at start (config snapshot, calibration, gains,
                    versions, start time, host, column spec) and again at stop (stop time,
                    exit status/code, events, summary, row count, ``finalised: true``).
    events.jsonl    one JSON object per line, appended and fsynced as each event happens,
                    so interlocks survive a crash even though meta.json is finalised only
                    at stop.
    samples.arrows  full-rate samples as an Arrow IPC *stream*: one schema message, then
                    one record batch per flush, then the end-of-stream marker at close.

Why a stream and not the Arrow *file* format: the file format needs a footer written at
close, so a ``kill -9`` would lose everything; a stream is readable up to its last complete
message. The recorder serialises each message itself (``Schema.serialize`` /
``RecordBatch.serialize``) and writes it with one ``os.write`` + ``os.fsync``, so there is no
library buffering between "flushed" and "on disk"; the bytes are exactly those pyarrow's own
stream writer produces, so any Arrow reader (``pyarrow.ipc.open_stream``, polars, arrow-rs)
can read a recording.

Start-up order is samples (schema fsynced) → events.jsonl → meta.json; meta.json is the
"commit" of the start, so a directory that has it always has the other two files.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import platform
import queue
import re
import socket
import struct
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa

from labrig.errors import BadInput

__all__ = [
    "FORMAT",
    "RecordingError",
    "Recorder",
    "Run",
    "check_root",
    "load",
    "new_run_dir",
    "shown_path",
]

FORMAT = "labrig-run/1"
META_FILE = "meta.json"
EVENTS_FILE = "events.jsonl"
SAMPLES_FILE = "samples.arrows"

# Arrow IPC framing: every encapsulated message starts with this continuation marker,
# followed by an int32 metadata length; a zero length is the end-of-stream marker.
_CONTINUATION = 0xFFFFFFFF
_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"
# org.apache.arrow.flatbuf.MessageHeader union tags (Message.fbs).
_MSG_SCHEMA = 1
_MSG_RECORD_BATCH = 3

# The column dtypes a recording may hold, numpy name → Arrow type. Kept deliberately small:
# these are what a DAQ loop produces (volts/physics, counters, sequence numbers, flags).
_ARROW_TYPES: dict[str, pa.DataType] = {
    "float64": pa.float64(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
    "uint32": pa.uint32(),
}

# Keys the recorder owns in meta.json; a caller supplying one would be silently overwritten.
_RESERVED_META_KEYS = frozenset(
    {
        "format", "software_version", "versions", "start_time", "stop_time", "host", "pid",
        "columns", "time_column", "flush_every_s", "flush_every_rows", "finalised",
        "exit_status", "exit_code", "exception", "events", "summary", "n_rows", "truncated",
    }
)


from labrig.errors import RecordingError  # noqa: E402,F401  (defined there; raised and caught as labrig.record's)


# --------------------------------------------------------------------------- helpers


def _utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


def _software_version() -> str:
    try:
        from labrig import __version__  # noqa: PLC0415 - tolerate odd import contexts

        return str(__version__)
    except Exception:  # pragma: no cover - only when labrig itself is broken
        return "unknown"


def _json_default(obj: Any) -> Any:
    """Make the things a lab config naturally contains (arrays, numpy scalars, paths,
    dataclasses of gains, datetimes) JSON-serialisable."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (_dt.datetime, _dt.date, _dt.time)):
        return obj.isoformat()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _lenient_default(obj: Any) -> Any:
    # Events and summaries are written mid-run or at exit: losing an interlock record
    # because one detail is an odd object would be far worse than storing its repr.
    try:
        return _json_default(obj)
    except TypeError:
        return repr(obj)


def _fsync_dir(path: Path) -> None:
    """Make a rename/creation in ``path`` durable (POSIX; a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write_text(path: Path, text: str) -> None:
    """temp file + fsync + os.replace + dir fsync: readers see the old or new file, never
    half of one, even across a power cut."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _write_all(fd: int, data: Any) -> None:
    view = memoryview(data).cast("B")
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _normalise_dtype(name: str, dtype: Any) -> str:
    if isinstance(dtype, pa.DataType):
        for key, typ in _ARROW_TYPES.items():
            if dtype == typ:
                return key
        np_name = str(dtype)
    else:
        try:
            np_name = np.dtype(dtype).name
        except TypeError:
            np_name = repr(dtype)
    if np_name not in _ARROW_TYPES:
        raise RecordingError(
            f"column {name!r}: unsupported dtype {np_name}; use one of {', '.join(_ARROW_TYPES)}"
        )
    return np_name


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- writing


@dataclass
class _Batch:
    """One encoded record-batch message handed from the control loop to the writer (thread)."""

    message: bytearray
    n: int
    t_last: float


def _fb_fields(buf: bytes, table: int) -> Any:
    """Absolute position of field ``i`` of the flatbuffer table at ``table`` (None if absent)."""
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    vt_size = struct.unpack_from("<H", buf, vtable)[0]

    def pos(i: int) -> int | None:
        slot = 4 + 2 * i
        if slot + 2 > vt_size:
            return None
        off = struct.unpack_from("<H", buf, vtable + slot)[0]
        return table + off if off else None

    return pos


def _fb_deref(buf: bytes, pos: int) -> int:
    return pos + struct.unpack_from("<I", buf, pos)[0]


class _BatchEncoder:
    """Arrow IPC record-batch messages made from the recorder's numpy buffers without pyarrow.

    Serialising through pyarrow (``pa.array`` per column, ``RecordBatch.serialize``) costs
    ~0.2-0.5 ms of Python and C work with the GIL held per flush; done in a writer thread it
    keeps the control loop off the GIL at its deadlines, done in the loop it eats its slack.
    Here the message is assembled directly: for a batch of n rows the metadata flatbuffer
    differs from any other batch's of this schema only in its integers (body length, batch
    length, each column's (length, null count) node and its (offset, length) buffers), so one
    message serialised by pyarrow at start-up is the template and its integer fields are
    patched per n (cached per n); the body is each column's bytes (bools bit-packed, LSB
    first), 8-byte aligned, which is what pyarrow writes. The encoder checks itself against
    ``RecordBatch.serialize`` byte for byte at start-up, for a few row counts and random data;
    if anything differs (another pyarrow, a big-endian host) it stays off and pyarrow is used.
    A flush is then a few tens of µs of copying, cheap enough to do in the loop thread right
    after its tick, so the writer thread only does ``os.write`` + ``os.fsync`` (GIL released).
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
        if sys.byteorder != "little":
            raise ValueError("big-endian host")
        n0 = 3
        msg = self.pyarrow_message(self._schema, [np.zeros(n0, dtype=d) for d in self._dtypes])
        cont, meta_len = struct.unpack_from("<Ii", msg, 0)
        if cont != _CONTINUATION or meta_len <= 0:
            raise ValueError("unexpected framing")
        meta = msg[8 : 8 + meta_len]
        msg_field = _fb_fields(meta, struct.unpack_from("<I", meta, 0)[0])
        header = _fb_deref(meta, msg_field(2))
        rb = _fb_fields(meta, header)
        if rb(3) is not None:
            raise ValueError("compressed batch")
        nodes = _fb_deref(meta, rb(1))
        buffers = _fb_deref(meta, rb(2))
        ncols = len(self._dtypes)
        if (struct.unpack_from("<I", meta, nodes)[0] != ncols
                or struct.unpack_from("<I", meta, buffers)[0] != 2 * ncols):
            raise ValueError("unexpected layout")
        self._template = bytearray(msg[: 8 + meta_len])
        self._body_len_pos = 8 + msg_field(3)
        self._length_pos = 8 + rb(0)
        self._nodes_pos = 8 + nodes + 4
        self._buffers_pos = 8 + buffers + 4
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
        self._src = [a if is_bool else memoryview(a).cast("B") for a, is_bool in zip(arrays, self._bool)]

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


class Recorder:
    """Record one run into ``run_dir`` (created if needed; must not already hold a run).

    ``columns`` maps column name → dtype (float64, int64, bool, uint32; numpy/pyarrow/str
    spellings accepted). ``meta`` is the caller's part of meta.json; by convention it holds
    ``rig`` (rig-file snapshot), ``calibration`` and ``gains`` (missing ones default to {}).

    Samples are buffered in preallocated numpy arrays and written as one Arrow record batch
    whenever the buffered rows span ``flush_every_s`` of ``time_column`` or reach
    ``flush_every_rows``, so after ``kill -9`` everything older than ~``flush_every_s``
    (plus one sample) is on disk.

    A flush encodes the buffered rows as one Arrow IPC message in the calling thread (tens of
    µs: :class:`_BatchEncoder`). With ``background=False`` the write + fsync (typically
    0.1-10 ms on a real disk) then runs inside the ``append`` that triggers it. With
    ``background=True`` the message is enqueued and a writer thread does only the I/O, whose
    system calls release the GIL, so the writer holds the GIL for a few bytecodes per flush
    and cannot keep the control loop off its deadline for long. The queue is
    unbounded by design: the recording never drops data, and if the disk stalls entirely a
    10-minute run at 1 kHz × 20 float64 columns queues at most ~96 MB. The durability bound
    then also depends on the writer keeping up; ``durable_t_s`` says how far it has got.

    Not thread-safe: call every method from the one (control-loop) thread. A writer-thread
    I/O error is re-raised as RecordingError at the next flush/append hand-off or at close.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike[str],
        columns: Mapping[str, Any],
        meta: Mapping[str, Any] | None = None,
        *,
        time_column: str = "t_s",
        flush_every_s: float = 0.1,
        flush_every_rows: int = 1024,
        background: bool = False,
    ) -> None:
        self.run_dir = Path(run_dir)
        if not columns:
            raise RecordingError("Recorder: at least one column is required")
        self._spec: dict[str, str] = {}
        for name, dtype in columns.items():
            if not isinstance(name, str) or not name:
                raise RecordingError(f"Recorder: column names must be non-empty str, got {name!r}")
            self._spec[name] = _normalise_dtype(name, dtype)
        if time_column not in self._spec:
            raise RecordingError(
                f"Recorder: time column {time_column!r} is not among the columns "
                f"({', '.join(self._spec)})"
            )
        if self._spec[time_column] == "bool":
            raise RecordingError(f"Recorder: time column {time_column!r} cannot be bool")
        if not (flush_every_s > 0):
            raise RecordingError(f"Recorder: flush_every_s must be > 0, got {flush_every_s!r}")
        if int(flush_every_rows) < 1:
            raise RecordingError(
                f"Recorder: flush_every_rows must be >= 1, got {flush_every_rows!r}"
            )
        user_meta = dict(meta or {})
        clash = sorted(_RESERVED_META_KEYS & user_meta.keys())
        if clash:
            raise RecordingError(
                f"Recorder: meta keys reserved for the recorder: {', '.join(clash)}"
            )

        self.time_column = time_column
        self.flush_every_s = float(flush_every_s)
        self.flush_every_rows = int(flush_every_rows)
        self.background = bool(background)
        self._names = list(self._spec)
        self._np_dtypes = [np.dtype(self._spec[n]) for n in self._names]
        self._schema = pa.schema([(n, _ARROW_TYPES[self._spec[n]]) for n in self._names])
        self._encoder = _BatchEncoder(self._schema, self._np_dtypes)
        self._bufs = self._new_buffers()
        self._encoder.bind(self._bufs)
        self._items = list(zip(self._names, self._bufs))
        self._ncols = len(self._names)
        self._n = 0  # rows in the current (unflushed) buffers
        self._t0 = 0.0  # time of the first buffered row
        self._t_last: float | None = None
        self._n_rows = 0
        self._durable_t_s: float | None = None
        self._events: list[dict[str, Any]] = []
        self._closed = False
        self._writer_error: BaseException | None = None
        self._queue: queue.SimpleQueue[tuple[Any, ...]] | None = None
        self._thread: threading.Thread | None = None

        self.meta: dict[str, Any] = {
            "format": FORMAT,
            "software_version": _software_version(),
            "versions": {
                "labrig": _software_version(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "pyarrow": pa.__version__,
            },
            "start_time": _utc_now_iso(),
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "columns": dict(self._spec),
            "time_column": time_column,
            "flush_every_s": self.flush_every_s,
            "flush_every_rows": self.flush_every_rows,
            "finalised": False,
            "exit_status": None,
            "exit_code": None,
            "stop_time": None,
        }
        for key in ("rig", "calibration", "gains"):
            user_meta.setdefault(key, {})
        self.meta.update(user_meta)
        # Fail now, before the run is armed, rather than at stop when the data is in.
        try:
            meta_text = json.dumps(self.meta, indent=2, default=_json_default)
        except (TypeError, ValueError) as exc:
            raise RecordingError(
                f"{self.run_dir / META_FILE}: meta is not JSON-serialisable: {exc}"
            ) from None

        self._samples_path = self.run_dir / SAMPLES_FILE
        self._events_path = self.run_dir / EVENTS_FILE
        self._meta_path = self.run_dir / META_FILE
        self._samples_fd = -1
        self._events_fd = -1
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if self._meta_path.exists() or self._samples_path.exists():
                raise RecordingError(f"{self.run_dir}: already holds a recording")
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
            self._samples_fd = os.open(self._samples_path, flags, 0o644)
            _write_all(self._samples_fd, self._schema.serialize())
            os.fsync(self._samples_fd)
            self._events_fd = os.open(self._events_path, flags | os.O_APPEND, 0o644)
            os.fsync(self._events_fd)
            _atomic_write_text(self._meta_path, meta_text)
            _fsync_dir(self.run_dir.parent)
        except RecordingError:
            self._close_fds()
            raise
        except OSError as exc:
            self._close_fds()
            where = exc.filename or self.run_dir
            raise RecordingError(f"{where}: cannot start recording: {exc.strerror}") from None

        if self.background:
            self._queue = queue.SimpleQueue()
            # Daemon: an un-closed recorder must not hang interpreter exit; what was not
            # flushed is then lost exactly as in a crash, and load() reports 'incomplete'.
            self._thread = threading.Thread(
                target=self._writer_main, name=f"labrig-recorder:{self.run_dir.name}", daemon=True
            )
            self._thread.start()

    # ---------------------------------------------------------------- properties

    @property
    def columns(self) -> dict[str, str]:
        """Column name → dtype name, in file order."""
        return dict(self._spec)

    @property
    def n_rows(self) -> int:
        """Rows appended so far (flushed or not)."""
        return self._n_rows

    @property
    def durable_t_s(self) -> float | None:
        """Time-column value of the last row known to be fsynced (None before the first)."""
        return self._durable_t_s

    @property
    def closed(self) -> bool:
        return self._closed

    # ---------------------------------------------------------------- hot path

    def append(self, row: Mapping[str, Any]) -> None:
        """Buffer one sample; every column must be present, no others. O(1) amortised."""
        i = self._n
        if self._closed:
            raise RecordingError(f"{self.run_dir}: append after close")
        # A length check is O(1) and, with the lookups below, catches extra and missing keys
        # without building sets per sample.
        if len(row) != self._ncols:
            self._bad_row(row)
        try:
            for name, buf in self._items:
                buf[i] = row[name]
        except KeyError:
            self._bad_row(row)
        except (TypeError, ValueError, OverflowError) as exc:
            raise RecordingError(
                f"{self.run_dir}: row {self._n_rows}: {_first_line(exc)}"
            ) from None
        t = float(row[self.time_column])
        self._n = i + 1
        self._n_rows += 1
        self._t_last = t
        if i == 0:
            self._t0 = t
        if self._n >= self.flush_every_rows or t - self._t0 >= self.flush_every_s:
            self._flush_pending()

    def _bad_row(self, row: Mapping[str, Any]) -> None:
        missing = [n for n in self._names if n not in row]
        extra = [str(k) for k in row if k not in self._spec]
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if extra:
            parts.append(f"unknown {', '.join(extra)}")
        raise RecordingError(f"{self.run_dir}: row {self._n_rows}: {'; '.join(parts) or 'bad row'}")

    def _new_buffers(self) -> list[np.ndarray]:
        return [np.empty(self.flush_every_rows, dtype=d) for d in self._np_dtypes]

    def _flush_pending(self) -> None:
        """Encode the buffered rows as one record-batch message, here in the caller's thread (the
        buffers are then free again), and hand it to the writer (inline or via the queue)."""
        n = self._n
        if n == 0:
            return
        self._n = 0
        assert self._t_last is not None
        if self._encoder.ok:
            message = self._encoder.encode(n)
        else:
            message = _BatchEncoder.pyarrow_message(self._schema, [b[:n] for b in self._bufs])
        batch = _Batch(message, n, self._t_last)
        if self._queue is not None:
            self._raise_writer_error()
            self._queue.put(("batch", batch))
        else:
            self._write_batch(batch)

    # ---------------------------------------------------------------- I/O (either thread)

    def _write_batch(self, batch: _Batch) -> None:
        # Only system calls, which release the GIL: the writer thread needs it for a few
        # bytecodes around them, never for the encoding.
        try:
            _write_all(self._samples_fd, batch.message)
            os.fsync(self._samples_fd)
        except OSError as exc:
            raise RecordingError(f"{self._samples_path}: write failed: {exc.strerror}") from None
        self._durable_t_s = batch.t_last

    def _write_event_line(self, line: bytes) -> None:
        try:
            _write_all(self._events_fd, line)
            os.fsync(self._events_fd)
        except OSError as exc:
            raise RecordingError(f"{self._events_path}: write failed: {exc.strerror}") from None

    def _writer_main(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            kind = item[0]
            if self._writer_error is None:
                try:
                    if kind == "batch":
                        self._write_batch(item[1])
                    elif kind == "event":
                        self._write_event_line(item[1])
                except BaseException as exc:  # noqa: BLE001 - surfaced in the loop thread
                    self._writer_error = exc
            if kind == "sync":
                item[1].set()
            elif kind == "stop":
                return

    def _raise_writer_error(self) -> None:
        err = self._writer_error
        if err is not None:
            if isinstance(err, RecordingError):
                raise RecordingError(str(err)) from None
            raise RecordingError(
                f"{self._samples_path}: writer thread failed: {_first_line(err)}"
            ) from None

    def _sync_writer(self) -> None:
        if self._queue is not None and self._thread is not None and self._thread.is_alive():
            done = threading.Event()
            self._queue.put(("sync", done))
            done.wait()

    # ---------------------------------------------------------------- public API

    def flush(self) -> None:
        """Write buffered rows now and wait until they (and queued events) are fsynced."""
        if self._closed:
            return
        self._flush_pending()
        self._sync_writer()
        self._raise_writer_error()

    def event(self, name: str, t_s: float, **details: Any) -> dict[str, Any]:
        """Record an event (interlock, warning, mode change) at loop time ``t_s``.

        Buffered samples are flushed first, so the data leading up to an interlock is on
        disk no later than the event itself. Returns the stored record.
        """
        if self._closed:
            raise RecordingError(f"{self.run_dir}: event after close")
        record: dict[str, Any] = {"name": str(name), "t_s": float(t_s), "wall_time": _utc_now_iso()}
        record.update(details)
        line = (json.dumps(record, default=_lenient_default) + "\n").encode("utf-8")
        # Keep the in-memory copy identical to what is on disk (JSON-normalised).
        record = json.loads(line)
        self._events.append(record)
        self._flush_pending()
        if self._queue is not None:
            self._queue.put(("event", line))
        else:
            self._write_event_line(line)
        return record

    @property
    def events(self) -> list[dict[str, Any]]:
        return list(self._events)

    def close(
        self,
        exit_status: str = "ok",
        exit_code: int = 0,
        summary: Mapping[str, Any] | None = None,
    ) -> None:
        """Flush everything, end the Arrow stream and finalise meta.json. Idempotent."""
        self._finish(exit_status, exit_code, summary, exception=None)

    def _finish(
        self,
        exit_status: str,
        exit_code: int,
        summary: Mapping[str, Any] | None,
        exception: str | None,
    ) -> None:
        if self._closed:
            return
        self._closed = True
        error: RecordingError | None = None
        try:
            self._flush_pending()
        except RecordingError as exc:
            error = exc
        if self._queue is not None and self._thread is not None:
            self._queue.put(("stop",))
            self._thread.join()
        if error is None and self._writer_error is not None:
            try:
                self._raise_writer_error()
            except RecordingError as exc:
                error = exc
        try:
            if error is None:
                # EOS only after every batch landed: its presence means "closed cleanly".
                _write_all(self._samples_fd, _EOS)
                os.fsync(self._samples_fd)
        except OSError as exc:
            error = RecordingError(f"{self._samples_path}: write failed: {exc.strerror}")
        finally:
            self._close_fds()

        final = dict(self.meta)
        final.update(
            finalised=True,
            stop_time=_utc_now_iso(),
            exit_status=str(exit_status),
            exit_code=int(exit_code),
            events=list(self._events),
            summary=dict(summary or {}),
            n_rows=self._n_rows,
        )
        if exception is not None:
            final["exception"] = exception
        if error is not None:
            # Still finalise so the run says what happened, but never claim it was fine.
            final["recording_error"] = str(error)
        try:
            text = json.dumps(final, indent=2, default=_lenient_default)
            _atomic_write_text(self._meta_path, text)
        except OSError as exc:
            error = error or RecordingError(f"{self._meta_path}: write failed: {exc.strerror}")
        self.meta = final
        if error is not None:
            raise error

    def _close_fds(self) -> None:
        for attr in ("_samples_fd", "_events_fd"):
            fd = getattr(self, attr, -1)
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, attr, -1)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        if exc_type is None:
            self._finish("ok", 0, None, exception=None)
        elif issubclass(exc_type, KeyboardInterrupt):
            # Matches the CLI's exit code for an interrupted run.
            self._finish("interrupted", 130, None, exception="KeyboardInterrupt")
        else:
            self._finish("exception", 1, None, exception=f"{exc_type.__name__}: {exc}")
        return False


# --------------------------------------------------------------------------- reading


@dataclass
class Run:
    """A loaded recording."""

    path: Path
    meta: dict[str, Any]
    columns: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            have = ", ".join(self.columns)
            raise KeyError(f"{self.path}: no column {name!r} (have {have})") from None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def to_pandas(self) -> Any:
        """The samples as a pandas DataFrame (pandas is optional; ImportError if absent)."""
        try:
            import pandas as pd  # noqa: PLC0415 - optional dependency
        except ImportError:
            raise ImportError("Run.to_pandas() needs pandas, which is not installed") from None
        return pd.DataFrame(self.columns)


@dataclass
class _StreamScan:
    end: int  # byte offset just past the last complete message
    eos: bool  # end-of-stream marker seen (the writer closed cleanly)
    torn: bool  # bytes after `end` that are an incomplete message (crash mid-write)


def _flatbuffer_message_header(meta: memoryview) -> tuple[int, int]:
    """(header_type, bodyLength) of an IPC ``Message`` flatbuffer (Message.fbs).

    Parsed by hand because pyarrow only reports a short read as an opaque error, and telling
    "torn by a crash" from "corrupt" needs the declared body length.
    """
    size = len(meta)

    def u16(off: int) -> int:
        if off < 0 or off + 2 > size:
            raise ValueError("offset out of range")
        return struct.unpack_from("<H", meta, off)[0]

    def i32(off: int) -> int:
        if off < 0 or off + 4 > size:
            raise ValueError("offset out of range")
        return struct.unpack_from("<i", meta, off)[0]

    table = i32(0)
    vtable = table - i32(table)
    vt_size = u16(vtable)

    def field_off(index: int) -> int:
        slot = 4 + 2 * index
        return u16(vtable + slot) if slot + 2 <= vt_size else 0

    # Message fields: 0 version, 1 header_type, 2 header, 3 bodyLength, 4 custom_metadata.
    off = field_off(1)
    header_type = meta[table + off] if off and table + off < size else 0
    off = field_off(3)
    body_len = 0
    if off:
        if table + off + 8 > size:
            raise ValueError("offset out of range")
        body_len = struct.unpack_from("<q", meta, table + off)[0]
    if body_len < 0:
        raise ValueError("negative body length")
    return header_type, body_len


def _scan_stream(data: memoryview, path: Path) -> _StreamScan:
    """Walk the IPC framing, finding the complete prefix and classifying the tail."""
    n = len(data)
    if n == 0:
        raise RecordingError(f"{path}: empty file, not an Arrow IPC stream")
    pos = 0
    index = 0
    while pos < n:
        remaining = n - pos
        if index > 0 and not any(data[pos:]):
            # Zero fill past the last fsync is what some filesystems leave after a crash.
            return _StreamScan(pos, eos=False, torn=True)
        if remaining < 8:
            if index == 0:
                raise RecordingError(f"{path}: not an Arrow IPC stream (only {n} bytes)")
            return _StreamScan(pos, eos=False, torn=True)
        cont, meta_len = struct.unpack_from("<Ii", data, pos)
        if cont != _CONTINUATION:
            if index == 0:
                raise RecordingError(f"{path}: not an Arrow IPC stream")
            raise RecordingError(f"{path}: corrupt Arrow message framing at byte {pos}")
        if meta_len == 0:
            if pos + 8 < n:
                raise RecordingError(f"{path}: {n - pos - 8} unexpected bytes after end of stream")
            return _StreamScan(pos + 8, eos=True, torn=False)
        if meta_len < 0:
            raise RecordingError(f"{path}: corrupt Arrow message length at byte {pos}")
        if remaining - 8 < meta_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return _StreamScan(pos, eos=False, torn=True)
        try:
            header_type, body_len = _flatbuffer_message_header(data[pos + 8 : pos + 8 + meta_len])
        except (ValueError, IndexError, struct.error):
            what = "not an Arrow IPC stream" if index == 0 else f"corrupt message at byte {pos}"
            raise RecordingError(f"{path}: {what}") from None
        expected = _MSG_SCHEMA if index == 0 else _MSG_RECORD_BATCH
        if header_type != expected:
            what = "schema" if index == 0 else "record batch"
            raise RecordingError(
                f"{path}: expected an Arrow {what} at byte {pos}, found message type {header_type}"
            )
        if remaining - 8 - meta_len < body_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return _StreamScan(pos, eos=False, torn=True)
        pos += 8 + meta_len + body_len
        index += 1
    return _StreamScan(pos, eos=False, torn=False)


def _read_meta(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (not a labrig run directory?)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: cannot read: {_first_line(exc)}") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        where = f"line {exc.lineno} column {exc.colno}"
        raise RecordingError(f"{path}: not valid JSON ({where}: {exc.msg})") from None
    if not isinstance(meta, dict):
        raise RecordingError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    spec = meta.get("columns")
    if not isinstance(spec, dict) or not spec or any(v not in _ARROW_TYPES for v in spec.values()):
        raise RecordingError(f"{path}: 'columns' must map column names to {'/'.join(_ARROW_TYPES)}")
    return meta


def _read_events(path: Path) -> tuple[list[dict[str, Any]], bool]:
    """Events from events.jsonl; a torn final line (crash mid-append) is dropped."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None
    lines = raw.split(b"\n")
    torn = False
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        # Every complete record ends with "\n"; a tail without one was cut mid-write.
        lines.pop()
        torn = True
    events: list[dict[str, Any]] = []
    for number, line in enumerate(lines, start=1):
        try:
            obj = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RecordingError(f"{path}: line {number}: not valid JSON") from None
        if not isinstance(obj, dict):
            raise RecordingError(f"{path}: line {number}: expected a JSON object")
        events.append(obj)
    return events, torn


def _read_samples(path: Path, spec: dict[str, str]) -> tuple[dict[str, np.ndarray], _StreamScan]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from None
    scan = _scan_stream(memoryview(raw), path)
    buf = pa.py_buffer(raw).slice(0, scan.end)
    try:
        reader = pa.ipc.open_stream(pa.BufferReader(buf))
        schema = reader.schema
        expected = pa.schema([(n, _ARROW_TYPES[d]) for n, d in spec.items()])
        if not schema.equals(expected):
            got = ", ".join(f"{f.name}:{f.type}" for f in schema)
            raise RecordingError(f"{path}: columns ({got}) do not match meta.json")
        table = pa.Table.from_batches(list(reader), schema=schema)
    except pa.ArrowException as exc:
        raise RecordingError(f"{path}: corrupt Arrow data: {_first_line(exc)}") from None
    columns: dict[str, np.ndarray] = {}
    for name, dtype in spec.items():
        col = table.column(name)
        if col.null_count:
            raise RecordingError(f"{path}: column {name!r} has {col.null_count} nulls")
        arr = np.asarray(col.to_numpy(), dtype=np.dtype(dtype))
        if not arr.flags.writeable:
            # Zero-copy views of the read buffer are read-only; callers expect plain arrays.
            arr = arr.copy()
        columns[name] = arr
    return columns, scan


def load(run_dir: str | os.PathLike[str]) -> Run:
    """Load a run directory, tolerating a crash at any point of the recording.

    ``meta['exit_status'] == 'incomplete'`` if the run was never closed (events then come
    from events.jsonl); ``meta['truncated']`` is True if a torn tail (samples or events)
    was dropped or a finalised run lost batches. Raises RecordingError on anything else.
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise RecordingError(f"{d}: no such run directory")
    meta = _read_meta(d / META_FILE)
    spec = {str(k): str(v) for k, v in meta["columns"].items()}
    columns, scan = _read_samples(d / SAMPLES_FILE, spec)
    n_rows = len(next(iter(columns.values())))
    truncated = scan.torn
    if meta.get("finalised"):
        events = meta.get("events")
        if not isinstance(events, list):
            raise RecordingError(f"{d / META_FILE}: 'events' must be a list")
        # A finalised run always ends with EOS; missing EOS or rows means the file was cut
        # after the fact (interrupted copy, disk trouble).
        expected_rows = meta.get("n_rows")
        if not scan.eos or (isinstance(expected_rows, int) and n_rows < expected_rows):
            truncated = True
    else:
        events, events_torn = _read_events(d / EVENTS_FILE)
        truncated = truncated or events_torn
        meta["exit_status"] = "incomplete"
        meta["events"] = events
    meta["truncated"] = truncated
    return Run(path=d, meta=meta, columns=columns, events=list(events))


# --------------------------------------------------------------------------- naming


def new_run_dir(
    root: str | os.PathLike[str],
    rig_name: str,
    *,
    now: _dt.datetime | None = None,
) -> Path:
    """Create and return a fresh ``root/YYYYmmdd-HHMMSS-<rig>`` directory (UTC stamp).

    UTC so names sort chronologically across DST changes; a collision within the same
    second gets ``-2``, ``-3``, … appended. ``now`` (naive = UTC) is for tests.
    """
    slug = re.sub(r"[^a-z0-9._-]+", "-", rig_name.strip().lower()).strip("-.") or "rig"
    when = now or _dt.datetime.now(_dt.timezone.utc)
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.timezone.utc)
    stamp = when.astimezone(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(root)
    check_root(base)
    for k in range(1, 10_000):
        path = base / (f"{stamp}-{slug}" if k == 1 else f"{stamp}-{slug}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise RecordingError(f"{shown_path(base)}: cannot create a run directory: {exc.strerror}") from None
        return path
    raise RecordingError(f"{base}: cannot create a unique run directory for {stamp}-{slug}")


def shown_path(path: str | os.PathLike[str], limit: int = 160) -> str:
    """A path for a one-line message: past ``limit`` characters it is cut in the middle."""
    text = os.fspath(path)
    if len(text) <= limit:
        return text
    return f"{text[:limit // 2 - 2]}...{text[-(limit // 2 - 1):]}"


def check_root(root: str | os.PathLike[str], what: str = "recording root") -> Path:
    """Make sure ``root`` can hold run directories, before anything is connected or armed.

    Creates ``root`` (and its parents) if missing, then creates and removes a probe directory in
    it: the very operation :func:`new_run_dir` performs, so a root that passes can take a run (a
    permission check alone would pass as root on a read-only mount or under /proc). Raises
    :class:`RecordingError` (one line: ``what``, the path, why) if a file is in the way, the
    directory cannot be created, or it is not writable.
    """
    base = Path(root)
    shown = f"{what} {shown_path(base)}"
    for p in (base, *base.parents):              # the nearest part of the path that exists
        if os.path.lexists(p):
            if not p.is_dir():
                where = "" if p == base else f" ({shown_path(p)})"
                raise RecordingError(f"{shown}: a file is in the way{where}, not a directory")
            break
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"{shown}: cannot be created: {exc.strerror}") from None
    try:
        probe = base / f".labrig-probe-{os.getpid()}-{threading.get_ident()}"
        probe.mkdir()
        probe.rmdir()
    except OSError as exc:
        raise RecordingError(f"{shown}: not writable: {exc.strerror}") from None
    return base
