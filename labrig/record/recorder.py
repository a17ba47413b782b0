"""The Recorder: one run recorded crash-safe into its directory (the format: labrig.record)."""

from __future__ import annotations

import array
import json
import os
import queue
import struct
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from labrig.errors import RecordingError
from labrig.formats import jsonout
from labrig.record.arrow_writer import BatchEncoder
from labrig.record.durable import atomic_write_text, cut_back, fsync_dir, make_reserve, write_all
from labrig.record.flatbuf import EOS
from labrig.record.layout import (
    EVENTS_FILE,
    META_FILE,
    SAMPLES_FILE,
    arrow_schema,
    normalise_dtype,
)
from labrig.record.messages import first_line, shown_path
from labrig.record.meta import caller_meta, json_default, lenient_default, start_meta, utc_now_iso

# array.array type codes of the columns whose rows append stores through one (same size and byte
# order as the numpy dtype: checked per code when the buffers are made).
_ARRAY_CODES = {"float64": "d", "int64": "q", "uint32": "I"}


def _column_spec(columns: Mapping[str, Any], time_column: str) -> dict[str, str]:
    """Column name → dtype name, checked: non-empty str names, supported dtypes, a time column
    among them that is not bool."""
    if not columns:
        raise RecordingError("Recorder: at least one column is required")
    spec: dict[str, str] = {}
    for name, dtype in columns.items():
        if not isinstance(name, str) or not name:
            raise RecordingError(f"Recorder: column names must be non-empty str, got {name!r}")
        spec[name] = normalise_dtype(name, dtype)
    if time_column not in spec:
        raise RecordingError(
            f"Recorder: time column {time_column!r} is not among the columns "
            f"({', '.join(spec)})"
        )
    if spec[time_column] == "bool":
        raise RecordingError(f"Recorder: time column {time_column!r} cannot be bool")
    return spec


def _check_flush(flush_every_s: float, flush_every_rows: int) -> None:
    if not (flush_every_s > 0):
        raise RecordingError(f"Recorder: flush_every_s must be > 0, got {flush_every_s!r}")
    if int(flush_every_rows) < 1:
        raise RecordingError(
            f"Recorder: flush_every_rows must be >= 1, got {flush_every_rows!r}"
        )


@dataclass
class _Batch:
    """One encoded record-batch message handed from the control loop to the writer (thread)."""

    message: bytearray
    n: int
    t_last: float


class Recorder:
    """Record one run into ``run_dir`` (created if needed; must not already hold a run).

    ``columns`` maps column name → dtype (float64, int64, bool, uint32; numpy/pyarrow/str
    spellings accepted). ``meta`` is the caller's part of meta.json; by convention it holds
    ``rig`` (rig-file snapshot), ``calibration`` and ``gains`` (missing ones default to {}).

    Samples are buffered in preallocated numpy arrays and written as one Arrow record batch
    whenever the buffered rows span ``flush_every_s`` of ``time_column`` or reach
    ``flush_every_rows``, so after ``kill -9`` everything older than ~``flush_every_s``
    (plus one sample) is on disk.

    A flush encodes the buffered rows as one Arrow IPC message in the calling thread (copying
    only: :class:`BatchEncoder`). With ``background=False`` the write + fsync (the disk's
    latency) then runs inside the ``append`` that triggers it. With
    ``background=True`` the message is enqueued and a writer thread does only the I/O, whose
    system calls release the GIL, so the writer holds the GIL for a few bytecodes per flush
    and cannot keep the control loop off its deadline for long. The queue is
    unbounded by design: the recording never drops data, and if the disk stalls entirely a
    10-minute run at 1 kHz × 20 float64 columns queues at most ~96 MB. The durability bound
    then also depends on the writer keeping up; ``durable_t_s`` says how far it has got. With
    ``max_ahead=N`` a flush waits while N batches are still unwritten (never in real time: a
    control loop must not wait on its disk). A virtual-time run sets it: its loop can produce a
    10-s slew's rows in a fraction of a second, before a writer thread the machine starves runs
    at all, and a write failure would be heard only at ``close`` instead of within N batches.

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
        max_ahead: int | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self._spec = _column_spec(columns, time_column)
        _check_flush(flush_every_s, flush_every_rows)
        user_meta = caller_meta(meta)
        self.time_column = time_column
        self.flush_every_s = float(flush_every_s)
        self.flush_every_rows = int(flush_every_rows)
        self.background = bool(background)
        if max_ahead is not None and (isinstance(max_ahead, bool) or not isinstance(max_ahead, int)
                                      or max_ahead < 1):
            raise ValueError(f"Recorder: max_ahead must be an integer >= 1 or None, got "
                             f"{max_ahead!r}")
        self.max_ahead = max_ahead
        self._init_buffers()
        self._init_state(hold_bytes)
        self.meta = start_meta(self._spec, time_column, self.flush_every_s, self.flush_every_rows,
                               user_meta)
        meta_text = self._start_meta_text()
        self._size_reserve(reserve_bytes, meta_text)
        self._create_files(meta_text)
        if self.background:
            self._start_writer()

    # ---------------------------------------------------------------- start-up steps

    def _init_buffers(self) -> None:
        """The preallocated column buffers, the encoder bound to them, and the row loop's view."""
        self._names = list(self._spec)
        self._np_dtypes = [np.dtype(self._spec[n]) for n in self._names]
        self._schema = arrow_schema(self._spec)
        self._encoder = BatchEncoder(self._schema, self._np_dtypes)
        self._bufs, stores = self._new_buffers()
        self._encoder.bind(self._bufs)
        self._items = list(zip(self._names, stores))
        self._exact = list(zip(self._names, self._bufs))
        self._ncols = len(self._names)
        self._init_staging()

    def _init_staging(self) -> None:
        """``append_values``' pending rows: the callers' tuples themselves, converted into the
        column buffers once per batch (``_unstage``: a column a call)."""
        self._time_index = self._names.index(self.time_column)
        self._staged_from: int | None = None     # rows [this, _n) are pending, not yet stored
        self._pending: list[Sequence[Any]] = []
        self._pending_error: RecordingError | None = None    # a pending row no column took
        # Per column: the struct code its values are packed with, its item size, and the bytes
        # of its buffer they go to. struct packs a Python float (d) or int (q, I) as array.array
        # and numpy store it, without array.array's per-item argument parsing; a bool column's
        # value packs as its truth (?), 0 or 1, as numpy's bool conversion of it.
        codes = {"float64": "d", "int64": "q", "uint32": "I", "bool": "?"}
        self._unstage_to: list[tuple[str, int, memoryview]] | None = []
        for buf, d in zip(self._bufs, self._np_dtypes):
            code = codes.get(d.name)
            if code is None or struct.calcsize("=" + code) != d.itemsize:
                self._unstage_to = None
                break
            self._unstage_to.append((code, d.itemsize, memoryview(buf).cast("B")))

    def _init_state(self, hold_bytes: int | None) -> None:
        """The counters of rows and events, and what a failed write leaves to be held."""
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
        self._ahead: threading.BoundedSemaphore | None = None
        self._samples_path = self.run_dir / SAMPLES_FILE
        self._events_path = self.run_dir / EVENTS_FILE
        self._meta_path = self.run_dir / META_FILE
        self._samples_fd = -1
        self._events_fd = -1
        self._reserve_fd = -1

    def _start_meta_text(self) -> str:
        """meta.json's text at start. Fails now, before the run is armed, rather than at stop
        when the data is in."""
        try:
            return jsonout.dumps(self.meta, indent=2, default=json_default)
        except (TypeError, ValueError) as exc:
            raise RecordingError(
                f"{self.run_dir / META_FILE}: meta is not JSON-serialisable: {exc}"
            ) from None

    def _size_reserve(self, reserve_bytes: int | None, meta_text: str) -> None:
        if reserve_bytes is None:
            reserve_bytes = self.hold_bytes + len(meta_text) + self.META_ROOM
        self.reserve_bytes = min(max(0, int(reserve_bytes)), self.MAX_RESERVE)

    def _create_files(self, meta_text: str) -> None:
        """samples (schema fsynced) → events.jsonl → the reserve → meta.json, the commit of the
        start; on any failure what this recorder made, and nothing else, is removed."""
        created: list[Path] = []
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if self._meta_path.exists() or self._samples_path.exists():
                raise RecordingError(f"{self.run_dir}: already holds a recording")
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
            self._samples_fd = os.open(self._samples_path, flags, 0o644)
            created.append(self._samples_path)
            schema = self._schema.serialize()
            write_all(self._samples_fd, schema)
            os.fsync(self._samples_fd)
            self._samples_end = len(schema)
            self._events_fd = os.open(self._events_path, flags | os.O_APPEND, 0o644)
            created.append(self._events_path)
            os.fsync(self._events_fd)
            try:
                self._reserve_fd = make_reserve(self.run_dir, self.reserve_bytes)
            except OSError as exc:
                raise RecordingError(
                    f"{self.run_dir}: cannot start recording: no room for its "
                    f"{self.reserve_bytes}-byte reserve ({exc.strerror})"
                ) from None
            atomic_write_text(self._meta_path, meta_text)
            fsync_dir(self.run_dir.parent)
        except (RecordingError, OSError) as exc:
            self._close_fds()
            for path in created:
                try:
                    os.unlink(path)
                except OSError:
                    pass
            if isinstance(exc, RecordingError):
                raise
            where = exc.filename or self.run_dir
            raise RecordingError(f"{where}: cannot start recording: {exc.strerror}") from None

    def _start_writer(self) -> None:
        self._queue = queue.SimpleQueue()
        # max_ahead: a slot per batch the writer has not finished (taken here, given back by it)
        self._ahead = (threading.BoundedSemaphore(self.max_ahead) if self.max_ahead is not None
                       else None)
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
        if self._closed:
            raise RecordingError(f"{self.run_dir}: append after close")
        if self._staged_from is not None:
            self._unstage()
        if self._pending_error is not None:
            self._raise_pending()
        i = self._n
        # A length check is O(1) and, with the lookups below, catches extra and missing keys
        # without building sets per sample.
        if len(row) != self._ncols:
            self._bad_row(row)
        try:
            for name, buf in self._items:
                buf[i] = row[name]
        except KeyError:
            self._bad_row(row)
        except (TypeError, ValueError, OverflowError):
            # What an array.array refuses, numpy may convert (a float for an int column, a
            # numeric string): the row again through numpy's own element conversion, as before.
            try:
                for name, buf in self._exact:
                    buf[i] = row[name]
            except (TypeError, ValueError, OverflowError) as exc:
                raise RecordingError(
                    f"{self.run_dir}: row {self._n_rows}: {first_line(exc)}"
                ) from None
        t = float(row[self.time_column])
        self._counted(i, t)

    def append_values(self, values: Sequence[Any]) -> None:
        """``append(dict(zip(columns, values)))`` without the dict: one row's values in the
        columns' order (``columns``). The row is kept as given and converted with its batch
        (one conversion a column for all the batch's rows, the values ``append`` stores: a
        Python float or int as its double or integer, a bool as itself), so the tick pays a
        list append. A value no column conversion takes (``append`` would refuse it) is found
        then: that row and the batch's rows after it are dropped (``n_rows`` counts only what is
        kept), and the RecordingError naming it is raised by the next ``append``/
        ``append_values``."""
        i = self._n
        if self._closed:
            raise RecordingError(f"{self.run_dir}: append after close")
        if self._pending_error is not None:
            self._raise_pending()
        if len(values) != self._ncols:
            raise RecordingError(f"{self.run_dir}: row {self._n_rows}: {len(values)} values for "
                                 f"{self._ncols} columns")
        t = float(values[self._time_index])
        if self._staged_from is None:
            self._staged_from = i
        self._pending.append(values)
        self._counted(i, t)

    def _counted(self, i: int, t: float) -> None:
        """Row ``i`` of the batch (time ``t``) is in: the counts, and the batch flushed when it is
        full or old enough."""
        self._n = i + 1
        self._n_rows += 1
        self._t_last = t
        if i == 0:
            self._t0 = t
        if self._n >= self.flush_every_rows or t - self._t0 >= self.flush_every_s:
            self._flush_pending()

    def _raise_pending(self) -> None:
        exc, self._pending_error = self._pending_error, None
        assert exc is not None
        raise exc

    def _unstage(self) -> None:
        """The pending rows into the column buffers (before a batch is encoded, and before a
        row of ``append`` is stored after them), a column a call; a row whose value a column
        refuses (numpy then decides, row by row, as ``append``) ends the batch there (see
        ``append_values``)."""
        lo = self._staged_from
        if lo is None:
            return
        rows, self._pending, self._staged_from = self._pending, [], None
        n = lo + len(rows)
        try:
            if self._unstage_to is None:         # a column type without an array.array code
                raise TypeError
            # A column's values through array.array's C loop (a Python float or int as its
            # double or integer, a bool as 0/1 — what append's stores make of them), then one
            # copy into the buffer; numpy's discovery of a tuple of Python objects would cost
            # several times that per value.
            k = len(rows)
            for (code, size, dst), col in zip(self._unstage_to, zip(*rows)):
                dst[lo * size:n * size] = struct.pack(f"={k}{code}", *col)
            return
        except (struct.error, TypeError, ValueError, OverflowError):
            pass
        for r, row in enumerate(rows):               # find the row (and column) refused
            for name, buf, x in zip(self._names, self._bufs, row):
                try:
                    buf[lo + r] = x
                except (TypeError, ValueError, OverflowError) as exc:
                    dropped = len(rows) - r
                    self._n -= dropped
                    self._n_rows -= dropped
                    self._pending_error = RecordingError(
                        f"{self.run_dir}: row {self._n_rows}: {name}: {first_line(exc)} (it and "
                        f"the {dropped - 1} rows after it in its batch were not recorded)")
                    return

    def _bad_row(self, row: Mapping[str, Any]) -> None:
        missing = [n for n in self._names if n not in row]
        extra = [str(k) for k in row if k not in self._spec]
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if extra:
            parts.append(f"unknown {', '.join(extra)}")
        raise RecordingError(f"{self.run_dir}: row {self._n_rows}: {'; '.join(parts) or 'bad row'}")

    def _new_buffers(self) -> tuple[list[np.ndarray], list[Any]]:
        """The column buffers (numpy, what the encoder reads) and what ``append`` stores into: for
        the int and float columns an array.array over the same memory — it takes a Python int or
        float for a fraction of a numpy element store's cost (no index parsing, no scalar
        conversion machinery), the same bits — and for the others the numpy buffer itself."""
        bufs, stores = [], []
        for d in self._np_dtypes:
            code = _ARRAY_CODES.get(d.name)
            if code is not None and array.array(code).itemsize == d.itemsize:
                store: Any = array.array(code, bytes(d.itemsize * self.flush_every_rows))
                buf = np.frombuffer(store, dtype=d)
            else:
                store = buf = np.empty(self.flush_every_rows, dtype=d)
            bufs.append(buf)
            stores.append(store)
        return bufs, stores

    def _flush_pending(self, report: bool = True) -> None:
        """Encode the buffered rows as one record-batch message, here in the caller's thread (the
        buffers are then free again), and hand it to the writer (inline or via the queue); then,
        if ``report``, raise a write failure the caller has not been told of (the rows are taken
        first: a failure never loses the call's own data)."""
        self._unstage()
        n = self._n          # after it: a refused pending row is not in the batch
        if n:
            self._n = 0
            assert self._t_last is not None
            if self._encoder.ok:
                message = self._encoder.encode(n)
            else:
                message = BatchEncoder.pyarrow_message(self._schema, [b[:n] for b in self._bufs])
            batch = _Batch(message, n, self._t_last)
            if self._queue is not None:
                if self._ahead is not None:
                    self._wait_for_slot()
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
        write_all(self._samples_fd, batch.message)
        os.fsync(self._samples_fd)
        self._samples_end += len(batch.message)
        self._durable_t_s = batch.t_last

    def _write_event_line(self, line: bytes) -> None:
        write_all(self._events_fd, line)
        os.fsync(self._events_fd)
        self._events_end += len(line)

    def _fail(self, path: Path, exc: BaseException) -> None:
        if self._failure is None:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else first_line(exc)
            self._failure = RecordingError(f"{shown_path(path)}: write failed: {why}")

    def _put_batch(self, batch: _Batch) -> None:
        """Write a batch, or hold it: after a failure nothing is written until close."""
        if self._failure is None:
            try:
                self._write_batch(batch)
                return
            except Exception as exc:  # noqa: BLE001 - an OSError, or anything else: held, reported
                self._fail(self._samples_path, exc)
                cut_back(self._samples_fd, self._samples_end, seek=True)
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
                cut_back(self._events_fd, self._events_end, seek=False)
        if len(self._held_events) < 10_000:   # every event is in meta.json's list besides
            self._held_events.append(line)
        else:
            self._lost_events += 1

    def _wait_for_slot(self) -> None:
        # max_ahead batches unwritten: wait for the writer (a dead one never gives a slot back:
        # go on without one, as an unbounded queue would).
        assert self._ahead is not None and self._thread is not None
        while not self._ahead.acquire(timeout=0.5):
            if not self._thread.is_alive():
                return

    def _writer_main(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            kind = item[0]
            if kind == "batch":
                try:
                    self._put_batch(item[1])
                finally:
                    if self._ahead is not None:
                        self._ahead.release()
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
        record: dict[str, Any] = {"name": str(name), "t_s": float(t_s), "wall_time": utc_now_iso()}
        record.update(details)
        line = (jsonout.dumps(record, default=lenient_default) + "\n").encode("utf-8")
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
        cut_back(self._samples_fd, self._samples_end, seek=True)
        cut_back(self._events_fd, self._events_end, seek=False)
        final = dict(self.meta)
        final.update(
            finalised=True,
            stop_time=utc_now_iso(),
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
            room = len(jsonout.dumps(final, indent=2, default=lenient_default)) + (64 << 10)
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
            text = jsonout.dumps(final, indent=2, default=lenient_default)
            atomic_write_text(self._meta_path, text)
        except OSError as exc:
            self.meta = final
            raise RecordingError(
                f"{shown_path(self._meta_path)}: write failed: {exc.strerror} (not finalised; "
                f"the rows and events are in {SAMPLES_FILE} and {EVENTS_FILE})"
            ) from None
        self.meta = final
        if unreported:
            self._reported = True
            raise RecordingError(
                f"{self._failure} (meta.json finalised: {self._lost_rows} rows lost)"
            )

    def _land_held(self) -> None:
        """Write what was held since a failure: events first (small, and they name the cause),
        then the batches in order; one that still does not fit is cut back and counted lost,
        and the next (smaller: the last rows) is still tried."""
        for line in self._held_events:
            try:
                self._write_event_line(line)
            except OSError:
                cut_back(self._events_fd, self._events_end, seek=False)
                self._lost_events += 1
        for batch in self._held:
            try:
                self._write_batch(batch)
            except OSError:
                cut_back(self._samples_fd, self._samples_end, seek=True)
                self._lost_rows += batch.n
        self._held, self._held_events, self._held_bytes = [], [], 0

    def _write_eos(self) -> None:
        """The end-of-stream marker: the recorder closed the stream (after every batch it could
        land). Tried again with all of the reserve released if the first write fails."""
        for attempt in range(2):
            try:
                write_all(self._samples_fd, EOS)
                os.fsync(self._samples_fd)
                self._samples_end += len(EOS)
                return
            except OSError as exc:
                cut_back(self._samples_fd, self._samples_end, seek=True)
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
