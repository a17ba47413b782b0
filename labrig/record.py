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

Start-up order is samples (schema fsynced) → events.jsonl → the reserve (an unlinked file
of space kept for the last writes of a disk that fills; see Recorder) → meta.json; meta.json
is the "commit" of the start, so a directory that has it always has the other two files.
All JSON is strict (RFC 8259): a number that is not finite is written as null.

Reading (``load``) treats a recording as input: whatever its files hold — flipped bytes in
the Arrow metadata, wrong types or missing keys in meta.json, JSON nested without end, a
samples.arrows that is a link to a device or a FIFO, a file that keeps growing — ends in a
:class:`Run` or one RecordingError line, after reading at most ``MAX_*_BYTES`` per file.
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
import stat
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

from labrig import jsonout
from labrig.errors import clip, show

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
    half of one, even across a power cut. A write that fails (a full disk) removes its
    temporary file before the error goes on: nothing is left behind."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def _cut_back(fd: int, end: int, *, seek: bool) -> None:
    """Truncate the file at ``fd`` to ``end`` bytes (the end of its last whole message or line)
    if it is longer: a write that failed part-way leaves a torn tail, and the next write must
    follow a whole message. ``seek`` for a file written at its offset (not O_APPEND)."""
    try:
        if os.fstat(fd).st_size != end:
            os.ftruncate(fd, end)
        if seek:
            os.lseek(fd, end, os.SEEK_SET)
    except OSError:
        pass                      # a disk that fails this too: the reader drops a torn tail anyway


def _make_reserve(directory: Path, size: int) -> int:
    """An unlinked file of ``size`` bytes in ``directory``, written for real and fsynced; its
    descriptor is returned (-1 for size 0). It holds that much of the filesystem for the
    recording's last writes when the disk fills (see Recorder); unlinked at once, so that no
    path, not even a ``kill -9``, leaves it behind: its space returns when it is closed.
    The bytes are random, not zeros, so that a compressing filesystem stores all of them."""
    if size <= 0:
        return -1
    path = directory / f".reserve-{os.getpid()}-{threading.get_ident()}"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o600)
    try:
        os.unlink(path)
        chunk = os.urandom(min(size, 1 << 20))
        left = size
        while left > 0:
            _write_all(fd, memoryview(chunk)[: min(left, len(chunk))])
            left -= min(left, len(chunk))
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        raise
    return fd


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

    Not thread-safe: call every method from the one (control-loop) thread.

    A write that fails (the disk filled: ENOSPC, EDQUOT; or EIO) is raised once, as
    RecordingError, from the next ``append``/``event``/``flush`` hand-off (or from ``close`` if
    there was none), after that call's own data was taken. From the failure on the recorder
    writes nothing until ``close``: the torn tail is cut back to the last whole message, and the
    batch that failed and everything given afterwards (rows, events) are held in memory, at most
    ``hold_bytes`` of sample messages (beyond that the oldest held batches are dropped, counted in
    meta.json's ``lost_rows``). At start the recorder writes a reserve of ``reserve_bytes``
    (default: ``hold_bytes`` + the room a final meta.json needs) to an unlinked file on the
    recording's filesystem; ``close`` releases it in two steps — first what the held rows and
    events need, then the rest for meta.json — so that on a disk another process filled the
    recording still ends with the rows given before the failure that fit, those given after it
    (a controller's safe row), the events, the end of stream and a finalised meta.json naming
    the cause (``recording_error``). A disk too full for the reserve refuses the recording at
    start. No temporary file is left behind on any path the process lives through (a ``kill -9``
    in the middle of a meta.json write can leave ``.meta.json.tmp``, which ``load`` ignores).
    """

    HOLD_BYTES = 1 << 20      # ~5 s of a 1-kHz slew's rows; a loop stops within a hand-off or two
    META_ROOM = 256 << 10     # a final meta.json's growth past the start's: events, summary
    MAX_RESERVE = 64 << 20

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
        reserve_bytes: int | None = None,
        hold_bytes: int | None = None,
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
        # After a failed write (see the class docstring): its cause, whether the caller has been
        # told, and what is held for close. Set and filled by whichever thread writes.
        self._failure: RecordingError | None = None
        self._reported = False
        self.hold_bytes = self.HOLD_BYTES if hold_bytes is None else max(0, int(hold_bytes))
        self._held: list[_Batch] = []
        self._held_bytes = 0
        self._held_events: list[bytes] = []
        self._lost_rows = 0
        self._lost_events = 0
        self._samples_end = 0          # bytes of samples.arrows that are whole messages on disk
        self._events_end = 0           # bytes of events.jsonl that are whole lines on disk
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
            meta_text = jsonout.dumps(self.meta, indent=2, default=_json_default)
        except (TypeError, ValueError) as exc:
            raise RecordingError(
                f"{self.run_dir / META_FILE}: meta is not JSON-serialisable: {exc}"
            ) from None

        self._samples_path = self.run_dir / SAMPLES_FILE
        self._events_path = self.run_dir / EVENTS_FILE
        self._meta_path = self.run_dir / META_FILE
        self._samples_fd = -1
        self._events_fd = -1
        self._reserve_fd = -1
        if reserve_bytes is None:
            reserve_bytes = self.hold_bytes + len(meta_text) + self.META_ROOM
        self.reserve_bytes = min(max(0, int(reserve_bytes)), self.MAX_RESERVE)
        created: list[Path] = []
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if self._meta_path.exists() or self._samples_path.exists():
                raise RecordingError(f"{self.run_dir}: already holds a recording")
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
            self._samples_fd = os.open(self._samples_path, flags, 0o644)
            created.append(self._samples_path)
            schema = self._schema.serialize()
            _write_all(self._samples_fd, schema)
            os.fsync(self._samples_fd)
            self._samples_end = len(schema)
            self._events_fd = os.open(self._events_path, flags | os.O_APPEND, 0o644)
            created.append(self._events_path)
            os.fsync(self._events_fd)
            try:
                self._reserve_fd = _make_reserve(self.run_dir, self.reserve_bytes)
            except OSError as exc:
                raise RecordingError(f"{self.run_dir}: cannot start recording: no room for its "
                                     f"{self.reserve_bytes}-byte reserve ({exc.strerror})") from None
            _atomic_write_text(self._meta_path, meta_text)
            _fsync_dir(self.run_dir.parent)
        except (RecordingError, OSError) as exc:
            self._close_fds()
            for path in created:              # what this recorder made, and nothing else
                try:
                    os.unlink(path)
                except OSError:
                    pass
            if isinstance(exc, RecordingError):
                raise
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

    def _flush_pending(self, report: bool = True) -> None:
        """Encode the buffered rows as one record-batch message, here in the caller's thread (the
        buffers are then free again), and hand it to the writer (inline or via the queue); then,
        if ``report``, raise a write failure the caller has not been told of (the rows are taken
        first: a failure never loses the call's own data)."""
        n = self._n
        if n:
            self._n = 0
            assert self._t_last is not None
            if self._encoder.ok:
                message = self._encoder.encode(n)
            else:
                message = _BatchEncoder.pyarrow_message(self._schema, [b[:n] for b in self._bufs])
            batch = _Batch(message, n, self._t_last)
            if self._queue is not None:
                self._queue.put(("batch", batch))
            else:
                self._put_batch(batch)
        if report:
            self._report()

    def _report(self) -> None:
        """Raise the write failure once (the caller then stops; the recorder holds what follows)."""
        if self._failure is not None and not self._reported:
            self._reported = True
            raise RecordingError(str(self._failure)) from None

    # ---------------------------------------------------------------- I/O (either thread)

    def _write_batch(self, batch: _Batch) -> None:
        # Only system calls, which release the GIL: the writer thread needs it for a few
        # bytecodes around them, never for the encoding.
        _write_all(self._samples_fd, batch.message)
        os.fsync(self._samples_fd)
        self._samples_end += len(batch.message)
        self._durable_t_s = batch.t_last

    def _write_event_line(self, line: bytes) -> None:
        _write_all(self._events_fd, line)
        os.fsync(self._events_fd)
        self._events_end += len(line)

    def _fail(self, path: Path, exc: BaseException) -> None:
        if self._failure is None:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else _first_line(exc)
            self._failure = RecordingError(f"{shown_path(path)}: write failed: {why}")

    def _put_batch(self, batch: _Batch) -> None:
        """Write a batch, or hold it: after a failure nothing is written until close."""
        if self._failure is None:
            try:
                self._write_batch(batch)
                return
            except Exception as exc:  # noqa: BLE001 - an OSError, or anything else: held, reported
                self._fail(self._samples_path, exc)
                _cut_back(self._samples_fd, self._samples_end, seek=True)
        self._held.append(batch)
        self._held_bytes += len(batch.message)
        while self._held_bytes > self.hold_bytes and len(self._held) > 1:
            old = self._held.pop(0)           # the newest (a controller's safe row) are kept
            self._held_bytes -= len(old.message)
            self._lost_rows += old.n

    def _put_event(self, line: bytes) -> None:
        if self._failure is None:
            try:
                self._write_event_line(line)
                return
            except Exception as exc:  # noqa: BLE001 - as _put_batch
                self._fail(self._events_path, exc)
                _cut_back(self._events_fd, self._events_end, seek=False)
        if len(self._held_events) < 10_000:   # every event is in meta.json's list besides
            self._held_events.append(line)
        else:
            self._lost_events += 1

    def _writer_main(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            kind = item[0]
            if kind == "batch":
                self._put_batch(item[1])
            elif kind == "event":
                self._put_event(item[1])
            elif kind == "sync":
                item[1].set()
            elif kind == "stop":
                return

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
        self._flush_pending(report=False)
        self._sync_writer()
        self._report()

    def event(self, name: str, t_s: float, **details: Any) -> dict[str, Any]:
        """Record an event (interlock, warning, mode change) at loop time ``t_s``.

        Buffered samples are flushed first, so the data leading up to an interlock is on
        disk no later than the event itself. Returns the stored record.
        """
        if self._closed:
            raise RecordingError(f"{self.run_dir}: event after close")
        record: dict[str, Any] = {"name": str(name), "t_s": float(t_s), "wall_time": _utc_now_iso()}
        record.update(details)
        line = (jsonout.dumps(record, default=_lenient_default) + "\n").encode("utf-8")
        # Keep the in-memory copy identical to what is on disk (JSON-normalised).
        record = json.loads(line)
        self._events.append(record)
        self._flush_pending(report=False)
        if self._queue is not None:
            self._queue.put(("event", line))
        else:
            self._put_event(line)
        self._report()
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
        self._flush_pending(report=False)
        if self._queue is not None and self._thread is not None:
            self._queue.put(("stop",))
            self._thread.join()
        # One thread from here on. A write cut short (a failure, an interrupt) leaves no torn tail.
        _cut_back(self._samples_fd, self._samples_end, seek=True)
        _cut_back(self._events_fd, self._events_end, seek=False)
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
        if self._held or self._held_events:
            # The reserve's first step: all of it but the room the final meta.json needs (with
            # slack for its block rounding and the counts written below) goes to the held data.
            room = len(jsonout.dumps(final, indent=2, default=_lenient_default)) + (64 << 10)
            self._shrink_reserve(room)
            self._land_held()
        self._write_eos()
        self._close_fds()                # the reserve's second step: the rest, for meta.json
        unreported = self._failure is not None and not self._reported
        if self._failure is not None:
            # Finalised so that the run says what happened, never claiming it was fine.
            final["recording_error"] = str(self._failure)
            final["lost_rows"] = self._lost_rows
            final["lost_events"] = self._lost_events
            if unreported and final["exit_status"] == "ok":
                final["exit_status"], final["exit_code"] = "recording_failed", 2
        try:
            text = jsonout.dumps(final, indent=2, default=_lenient_default)
            _atomic_write_text(self._meta_path, text)
        except OSError as exc:
            self.meta = final
            raise RecordingError(f"{shown_path(self._meta_path)}: write failed: {exc.strerror} (not finalised; "
                                 f"the rows and events are in {SAMPLES_FILE} and {EVENTS_FILE})") from None
        self.meta = final
        if unreported:
            self._reported = True
            raise RecordingError(f"{self._failure} (meta.json finalised: {self._lost_rows} rows lost)")

    def _land_held(self) -> None:
        """Write what was held since a failure: events first (small, and they name the cause),
        then the batches in order; one that still does not fit is cut back and counted lost,
        and the next (smaller: the last rows) is still tried."""
        for line in self._held_events:
            try:
                self._write_event_line(line)
            except OSError:
                _cut_back(self._events_fd, self._events_end, seek=False)
                self._lost_events += 1
        for batch in self._held:
            try:
                self._write_batch(batch)
            except OSError:
                _cut_back(self._samples_fd, self._samples_end, seek=True)
                self._lost_rows += batch.n
        self._held, self._held_events, self._held_bytes = [], [], 0

    def _write_eos(self) -> None:
        """The end-of-stream marker: the recorder closed the stream (after every batch it could
        land). Tried again with all of the reserve released if the first write fails."""
        for attempt in range(2):
            try:
                _write_all(self._samples_fd, _EOS)
                os.fsync(self._samples_fd)
                self._samples_end += len(_EOS)
                return
            except OSError as exc:
                _cut_back(self._samples_fd, self._samples_end, seek=True)
                if attempt:
                    self._fail(self._samples_path, exc)
                self._shrink_reserve(0)

    def _shrink_reserve(self, keep: int) -> None:
        """Give back all of the reserve but ``keep`` bytes (0: all of it) to the filesystem."""
        fd = self._reserve_fd
        if fd < 0:
            return
        try:
            if keep <= 0:
                self._reserve_fd = -1
                os.close(fd)
            elif keep < self.reserve_bytes:
                os.ftruncate(fd, keep)
                self.reserve_bytes = keep
        except OSError:
            pass

    def _close_fds(self) -> None:
        for attr in ("_samples_fd", "_events_fd", "_reserve_fd"):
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


# Bounds on what load() reads. A recording is input like any other: a samples.arrows that is a
# link to /dev/zero, a file another process appends to without end, a meta.json of a million
# brackets must each end in one RecordingError, never a hang or an exhausted memory.
MAX_META_BYTES = 16 << 20
MAX_EVENTS_BYTES = 64 << 20
MAX_SAMPLES_BYTES = 4 << 30
MAX_JSON_DEPTH = 32          # nesting of meta.json or of one event (the recorder's own: under 10)
MAX_COLUMNS = 1024
MAX_COLUMN_NAME = 256

_NOT_REGULAR = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str | None:
    """What a file of ``mode`` is when it is not a regular file (None when it is)."""
    if stat.S_ISREG(mode):
        return None
    return next((k for test, k in _NOT_REGULAR if test(mode)), "a special file")


def _read_bounded(path: Path, limit: int, missing: str = "missing") -> bytearray:
    """The bytes of the regular file at ``path`` (a link to one is followed), at most ``limit``.

    Opened without blocking (the open of a FIFO would wait for a writer) and checked on the
    open descriptor, so what is read is what was checked: a device, FIFO, socket or directory
    is refused before a byte is read; a file past the bound — also one still growing — is
    refused once the bound is read, never read to its end.
    """
    shown = shown_path(path)
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise RecordingError(f"{shown}: {missing}") from None
    except OSError as exc:                       # a socket (ENXIO), a link loop (ELOOP), no permission
        try:
            kind = _not_regular(os.stat(path).st_mode)
        except OSError:
            kind = None
        why = f"{kind}, not a regular file" if kind else f"cannot read: {exc.strerror}"
        raise RecordingError(f"{shown}: {why}") from None
    try:
        st = os.fstat(fd)
        kind = _not_regular(st.st_mode)
    except OSError as exc:
        os.close(fd)
        raise RecordingError(f"{shown}: cannot read: {exc.strerror}") from None
    if kind:
        os.close(fd)
        raise RecordingError(f"{shown}: {kind}, not a regular file")
    with open(fd, "rb", buffering=0) as f:
        try:
            buf = bytearray(min(st.st_size, limit) + 1)
            n = 0
            with memoryview(buf) as view:
                while n < len(buf):
                    got = f.readinto(view[n:])
                    if not got:
                        break
                    n += got
            del buf[n:]
            while 0 < len(buf) <= limit and n == min(st.st_size, limit) + 1:
                chunk = f.read(min(1 << 20, limit + 1 - len(buf)))      # it grew since fstat
                if not chunk:
                    break
                buf += chunk
        except OSError as exc:
            raise RecordingError(f"{shown}: cannot read: {exc.strerror}") from None
    if len(buf) > limit:
        raise RecordingError(f"{shown}: larger than {limit} bytes, the bound for this file of a recording")
    return buf


def _json_depth(obj: Any, limit: int) -> bool:
    """True if ``obj`` nests objects and arrays at most ``limit`` deep (iteratively: any depth)."""
    stack = [(obj, 1)]
    while stack:
        o, depth = stack.pop()
        if isinstance(o, dict):
            children: Any = o.values()
        elif isinstance(o, list):
            children = o
        else:
            continue
        if depth > limit:
            return False
        stack.extend((c, depth + 1) for c in children)
    return True


def _parse_json(raw: bytes | bytearray, where: str) -> Any:
    """One JSON document; every way it can be bad (encoding, syntax, nesting, a number Python
    refuses) is one RecordingError naming ``where``."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{where}: not UTF-8 text (byte {exc.start})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{where}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise RecordingError(f"{where}: JSON nested too deeply") from None
    except ValueError as exc:        # e.g. an integer of more digits than Python converts
        raise RecordingError(f"{where}: not valid JSON ({clip(_first_line(exc), 80)})") from None
    if not _json_depth(obj, MAX_JSON_DEPTH):
        raise RecordingError(f"{where}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
    return obj


def _is_count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# meta.json's keys that load() or its readers use: the check each value must pass, and its words.
_META_FIELDS: tuple[tuple[str, Any, str], ...] = (
    ("finalised", lambda v: isinstance(v, bool), "true or false"),
    ("n_rows", _is_count, "a row count (an integer >= 0)"),
    ("lost_rows", _is_count, "a row count (an integer >= 0)"),
    ("lost_events", _is_count, "a count (an integer >= 0)"),
    ("exit_status", lambda v: v is None or isinstance(v, str), "a string"),
    ("exit_code", lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool)), "an integer"),
    ("summary", lambda v: isinstance(v, dict), "an object"),
    ("rig", lambda v: isinstance(v, dict), "an object"),
    ("calibration", lambda v: isinstance(v, dict), "an object"),
    ("gains", lambda v: isinstance(v, dict), "an object"),
)


def _check_events(events: Any, where: str) -> list[dict[str, Any]]:
    if not isinstance(events, list):
        raise RecordingError(f"{where}: 'events' must be a list, got {show(events)}")
    for k, ev in enumerate(events):
        _check_event(ev, f"{where}: event {k}")
    return events


def _check_event(ev: Any, where: str) -> None:
    if not isinstance(ev, dict):
        raise RecordingError(f"{where}: expected a JSON object, got {show(ev)}")
    if not isinstance(ev.get("name"), str):
        raise RecordingError(f"{where}: 'name' must be a string, got {show(ev.get('name'))}")
    if not (_is_number(ev.get("t_s")) or ev.get("t_s", 0) is None):   # null: a time that was not finite
        raise RecordingError(f"{where}: 't_s' must be a number, got {show(ev.get('t_s'))}")


def _read_meta(path: Path) -> dict[str, Any]:
    shown = shown_path(path)
    meta = _parse_json(_read_bounded(path, MAX_META_BYTES, "missing (not a labrig run directory?)"), shown)
    if not isinstance(meta, dict):
        raise RecordingError(f"{shown}: expected a JSON object, got {type(meta).__name__}")
    spec = meta.get("columns")
    if (not isinstance(spec, dict) or not 0 < len(spec) <= MAX_COLUMNS
            or any(not 0 < len(k) <= MAX_COLUMN_NAME for k in spec)
            or any(not isinstance(v, str) or v not in _ARROW_TYPES for v in spec.values())):
        raise RecordingError(f"{shown}: 'columns' must map 1 to {MAX_COLUMNS} column names (at most "
                             f"{MAX_COLUMN_NAME} characters) to {'/'.join(_ARROW_TYPES)}, got {show(spec)}")
    for key, ok, want in _META_FIELDS:
        if key in meta and not ok(meta[key]):
            raise RecordingError(f"{shown}: {key!r} must be {want}, got {show(meta[key])}")
    if "time_column" in meta and not (isinstance(meta["time_column"], str) and meta["time_column"] in spec):
        raise RecordingError(f"{shown}: 'time_column' must name one of the columns, got "
                             f"{show(meta['time_column'])}")
    return meta


def _read_events(path: Path) -> tuple[list[dict[str, Any]], bool]:
    """Events from events.jsonl; a torn final line (crash mid-append) is dropped."""
    raw = _read_bounded(path, MAX_EVENTS_BYTES)
    lines = bytes(raw).split(b"\n")
    torn = False
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        # Every complete record ends with "\n"; a tail without one was cut mid-write.
        lines.pop()
        torn = True
    shown = shown_path(path)
    events: list[dict[str, Any]] = []
    for number, line in enumerate(lines, start=1):
        obj = _parse_json(line, f"{shown}: line {number}")
        _check_event(obj, f"{shown}: line {number}")
        events.append(obj)
    return events, torn


@dataclass
class _StreamScan:
    end: int  # byte offset just past the last complete message
    eos: bool  # end-of-stream marker seen (the writer closed cleanly)
    torn: bool  # bytes after `end` that are an incomplete message (crash mid-write)


class _Flat:
    """Bounds-checked reading of one flatbuffer (an Arrow IPC message's metadata: Message.fbs):
    every offset followed is checked against the buffer and every count against what the buffer
    can hold, so corrupt metadata is a ValueError, never a read outside it nor a long loop."""

    def __init__(self, buf: memoryview) -> None:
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


def _batch_problem(fb: _Flat, message: int, body_len: int, layout: list[tuple[bool, int]]) -> str | None:
    """What is wrong with a record batch's header for this recording's columns (None: nothing).

    The recorder writes one layout only (no nulls, no compression, per column a validity buffer
    and a data buffer of the batch's length, inside the body), so anything else is corruption,
    refused here before pyarrow reads the batch: a flipped row count or buffer offset cannot send
    a reader past the message. (RecordBatch table, Message.fbs: 0 length, 1 nodes, 2 buffers,
    3 compression.)"""
    pos = fb.field(message, 2)
    if pos is None:
        return "no record batch header"
    rb = fb.table(pos)
    n = fb.scalar(rb, 0, "<q")
    if n < 0:
        return f"a row count of {n}"
    if fb.field(rb, 3) is not None:
        return "compressed (the recorder never compresses)"
    nodes, n_nodes = fb.vector(rb, 1, 16)
    buffers, n_buffers = fb.vector(rb, 2, 16)
    if n_nodes != len(layout) or n_buffers != 2 * len(layout):
        return f"{n_nodes} field nodes and {n_buffers} buffers for {len(layout)} columns"
    for j, (is_bool, itemsize) in enumerate(layout):
        length, nulls = fb.get("<q", nodes + 16 * j), fb.get("<q", nodes + 16 * j + 8)
        if length != n or nulls != 0:
            return f"column {j} has {length} values ({nulls} null) in a batch of {n} rows"
        bits = (n + 7) // 8
        for k, need in ((0, bits), (1, bits if is_bool else n * itemsize)):
            at = buffers + 16 * (2 * j + k)
            off, size = fb.get("<q", at), fb.get("<q", at + 8)
            if off < 0 or size < 0 or off + size > body_len:
                return f"column {j}: a buffer outside the message body"
            if size < need and not (k == 0 and size == 0):
                return f"column {j}: a {size}-byte buffer for {n} rows"
    return None


def _scan_stream(data: memoryview, path: Path, layout: list[tuple[bool, int]], check_schema: Any) -> _StreamScan:
    """Walk the IPC framing, finding the complete prefix and classifying the tail. The schema
    message goes to ``check_schema`` (it raises if the columns are not meta.json's), then each
    complete record batch's header is checked against those columns (``_batch_problem``)."""
    n = len(data)
    if n == 0:
        raise RecordingError(f"{path}: empty file, not an Arrow IPC stream")
    pos = 0
    index = 0
    while pos < n:
        remaining = n - pos
        if index > 0 and data[pos] == 0 and not np.frombuffer(data, np.uint8, offset=pos).any():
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
            if index == 0:
                raise RecordingError(f"{path}: an Arrow IPC stream without a schema")
            if pos + 8 < n:
                raise RecordingError(f"{path}: {n - pos - 8} unexpected bytes after end of stream")
            return _StreamScan(pos + 8, eos=True, torn=False)
        if meta_len < 0:
            raise RecordingError(f"{path}: corrupt Arrow message length at byte {pos}")
        if remaining - 8 < meta_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return _StreamScan(pos, eos=False, torn=True)
        fb = _Flat(data[pos + 8 : pos + 8 + meta_len])
        try:
            message = fb.table(0)
            # Message fields: 0 version, 1 header_type, 2 header, 3 bodyLength, 4 custom_metadata.
            header_type = fb.scalar(message, 1, "<B")
            body_len = fb.scalar(message, 3, "<q")
        except (ValueError, struct.error):
            what = "not an Arrow IPC stream" if index == 0 else f"corrupt message at byte {pos}"
            raise RecordingError(f"{path}: {what}") from None
        expected = _MSG_SCHEMA if index == 0 else _MSG_RECORD_BATCH
        if header_type != expected:
            what = "schema" if index == 0 else "record batch"
            raise RecordingError(
                f"{path}: expected an Arrow {what} at byte {pos}, found message type {header_type}"
            )
        if body_len < 0 or (index == 0 and body_len != 0):
            raise RecordingError(f"{path}: corrupt Arrow message body length {body_len} at byte {pos}")
        if remaining - 8 - meta_len < body_len:
            if index == 0:
                raise RecordingError(f"{path}: truncated inside the Arrow schema")
            return _StreamScan(pos, eos=False, torn=True)
        if index == 0:
            check_schema(data[pos : pos + 8 + meta_len])
        else:
            try:
                problem = _batch_problem(fb, message, body_len, layout)
            except (ValueError, struct.error):
                problem = "its header does not parse"
            if problem is not None:
                raise RecordingError(f"{path}: corrupt record batch at byte {pos}: {problem}")
        pos += 8 + meta_len + body_len
        index += 1
    return _StreamScan(pos, eos=False, torn=False)


# What pyarrow raises for bytes that are not what they claim (its IO errors are OSErrors, a name
# that is not UTF-8 a UnicodeDecodeError): after the checks above, each is corrupt data.
_ARROW_ERRORS = (pa.ArrowException, OSError, ValueError, TypeError, IndexError, OverflowError, MemoryError)


def _read_samples(path: Path, spec: dict[str, str]) -> tuple[dict[str, np.ndarray], _StreamScan]:
    raw = _read_bounded(path, MAX_SAMPLES_BYTES)
    shown = shown_path(path)
    layout = [(d == "bool", np.dtype(d).itemsize) for d in spec.values()]
    expected = pa.schema([(n, _ARROW_TYPES[d]) for n, d in spec.items()])

    def check_schema(message: memoryview) -> None:
        try:
            schema = pa.ipc.read_schema(pa.py_buffer(message))
            same = schema.equals(expected)
            got = "" if same else clip(", ".join(f"{f.name}:{f.type}" for f in schema), 120)
        except _ARROW_ERRORS as exc:
            raise RecordingError(f"{shown}: corrupt Arrow schema: {clip(_first_line(exc), 100)}") from None
        if not same:
            raise RecordingError(f"{shown}: columns ({got}) do not match meta.json")

    scan = _scan_stream(memoryview(raw), Path(shown), layout, check_schema)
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
        raise RecordingError(f"{shown}: corrupt Arrow data: {clip(_first_line(exc), 100)}") from None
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


def load(run_dir: str | os.PathLike[str]) -> Run:
    """Load a run directory, tolerating a crash at any point of the recording.

    ``meta['exit_status'] == 'incomplete'`` if the run was never closed (events then come
    from events.jsonl); ``meta['truncated']`` is True if a torn tail (samples or events)
    was dropped or a finalised run lost rows (a disk that filled: ``lost_rows``; or batches
    cut after the fact). Raises RecordingError (one line) on anything else: a recording is
    input, and whatever its files hold (flipped bytes, wrong types, deep nesting, links to
    devices or FIFOs, files without end) ends in a run or that error, after reading at most
    the bounds above.
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise RecordingError(f"{shown_path(d)}: no such run directory")
    meta = _read_meta(d / META_FILE)
    spec = {str(k): str(v) for k, v in meta["columns"].items()}
    columns, scan = _read_samples(d / SAMPLES_FILE, spec)
    n_rows = len(next(iter(columns.values())))
    truncated = scan.torn
    if meta.get("finalised"):
        events = _check_events(meta.get("events"), shown_path(d / META_FILE))
        if not isinstance(meta.get("exit_status"), str):     # a closed run says how it ended
            raise RecordingError(f"{shown_path(d / META_FILE)}: a finalised run needs 'exit_status' (a string), "
                                 f"got {show(meta.get('exit_status'))}")
        # A finalised run always ends with EOS; missing EOS or rows means the file was cut
        # after the fact (interrupted copy, disk trouble) or rows could not be written.
        expected_rows = meta.get("n_rows")
        if not scan.eos or (isinstance(expected_rows, int) and n_rows < expected_rows) or meta.get("lost_rows"):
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
