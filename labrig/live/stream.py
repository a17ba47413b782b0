"""LiveStream: the loop's live sink, a streamer that never blocks the loop.

The loop hands each recorded row to :meth:`LiveStream.put_nowait` (its streamed values copied
into a ring of preallocated numpy columns: O(1), never raises, never waits). A streamer wakes
``flush_hz`` times a second, takes every queued row as column slices and sends them with
``send_columns`` and explicit time columns (rerun's ``set_time`` is per thread, so none is used).
When the ring is full the *oldest* rows are overwritten — dropped for the viewer only: the
recording is written by the loop itself — and counted (:attr:`LiveStream.drops`). A viewer that
cannot be reached (or a sink that fails) is warned about once and the rows are then discarded;
the run goes on unchanged.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import Any

from labrig.errors import BadInput
from labrig.live import viewer
from labrig.live.child import ChildStreamer
from labrig.live.entities import stream_keys
from labrig.live.ring import Ring, SinkState
from labrig.live.sinks import default_sink, parse_sink
from labrig.live.thread import ThreadStreamer

log = logging.getLogger(__name__)


class LiveStream:
    """The loop's live sink: ``SlewOptions(stream=LiveStream(...))``; :meth:`close` after the run.

    ``sink`` is a ``--rerun`` spec (see :func:`~labrig.live.sinks.parse_sink`). ``recording`` lets
    a caller pass its own RecordingStream (e.g. with a memory sink) instead; then ``sink`` is
    ignored.

    The loop's side, :meth:`put_nowait`, copies the streamed values of a row into a ring of
    ``queue_size`` rows of preallocated float64 columns (:class:`~labrig.live.ring.Ring`; never
    blocks, never raises).

    Where the rerun work runs. For a sink (spawn, connect, serve, save) the rows are streamed by a
    child process (:mod:`labrig.live.child`; the ring is shared memory), because a rerun call in
    the loop's process holds the GIL for longer than the loop's free time per period. With a
    caller's ``recording`` (a RecordingStream cannot cross processes) they are streamed by a
    thread instead, in short pieces each fitted into a gap of the loop (:mod:`labrig.live.thread`).

    Warnings (a sink that fails, a streamer that does not finish) are given once, to ``warn`` if
    passed, else to this module's logger at WARNING; :attr:`warnings` collects them all.
    """

    def __init__(self, cfg, sink: str = "off", *, rate_hz: float = 1000.0,
                 torque_shaping: bool = False, queue_size: int = 20000, flush_hz: float = 5.0,
                 beam_hz: float = 50.0, recording: Any = None, name: str | None = None,
                 warn: Callable[[str], None] | None = None) -> None:
        self.kind, self.arg = ("custom", None) if recording is not None else parse_sink(sink)
        self.cfg, self.rate_hz = cfg, rate_hz
        self.torque_shaping, self.beam_hz = torque_shaping, beam_hz
        self.queue_size = int(queue_size)
        self.flush_hz = float(flush_hz)
        self.period = 1.0 / self.flush_hz
        self.keys = stream_keys(cfg, torque_shaping=torque_shaping)
        self._warnings: list[str] = []
        self._warn_fn = warn or log.warning
        self.rec = recording
        self._name = name
        self.enabled = self.kind != "off"
        if self.kind == "spawn" and self.arg is None:
            try:                                 # here: the viewer is started before the run begins
                self.arg = viewer.spawn_viewer()
            except BadInput as exc:
                self._warn(f"{exc}; live view off for this run")
                self.enabled = False
        self.process = self.enabled and recording is None   # stream from a child process
        self._events: list | None = None
        self._n_events = 0
        self.next_wake = math.inf        # when the loop next wants the GIL (set by SlewLoop)
        self.closed = False
        self._thread: ThreadStreamer | None = None
        self._child: ChildStreamer | None = None
        if self.process:
            self._ring = Ring.shared(self.keys, self.queue_size)
        else:
            self._ring = Ring.in_memory(self.keys, self.queue_size if self.enabled else 1)
        # What put_nowait touches on every row, one attribute away: the header, the columns (by
        # key), the rows put, and the thread mode's hand-over (the streamer sets _waiting before
        # it waits on _slot for the next row).
        self._hdr = self._ring.header
        self._items = [(k, self._ring.columns[j]) for j, k in enumerate(self.keys)]
        self._w = 0
        self._waiting = False
        self._slot = threading.Event()
        if self.process:
            self._child = ChildStreamer(self._ring, cfg, self.kind, self.arg, name,
                                        rate_hz=rate_hz, torque_shaping=torque_shaping,
                                        beam_hz=beam_hz, flush_hz=self.flush_hz, warn=self._warn)
        elif self.enabled:
            self._thread = ThreadStreamer(self, recording)

    # ---- the loop's side: never blocks, never raises ------------------------------------------

    def put_nowait(self, row: dict) -> None:
        if not self.enabled:
            return
        w = self._w
        i = w % self.queue_size                  # a full ring overwrites its oldest row
        try:
            for k, col in self._items:
                col[i] = row[k]
        except Exception:                        # noqa: BLE001 - an odd row is streamed as NaN
            self._put_slow(row, i)
        self._w = w + 1
        self._hdr.written = w + 1                # after the row: a reader sees it whole
        if self.process:
            ev = self._events
            if ev is not None and len(ev) > self._n_events:
                self._forward_events()
        elif self._waiting:
            self._waiting = False
            self._slot.set()

    def _put_slow(self, row, i: int) -> None:
        for k, col in self._items:
            try:
                col[i] = float(row[k])
            except Exception:                    # noqa: BLE001
                col[i] = math.nan

    def watch_events(self, events: list) -> None:
        """Stream the entries appended to ``events`` (e.g. ``SlewLoop.events``) as text logs."""
        self._events = events

    def _forward_events(self) -> None:
        ev = self._events
        n = len(ev)
        self._child.send_events(ev[self._n_events:n])
        self._n_events = n

    # ---- what the streamer did ----------------------------------------------------------------

    @property
    def drops(self) -> int:
        """Rows dropped for the viewer because the queue was full (or left over at close)."""
        return self._ring.dropped(self.closed) if self.enabled else 0

    @property
    def sent_rows(self) -> int:
        return self._ring.header.sent if self.enabled else 0

    @property
    def _live(self) -> bool:
        """The sink is attached and working."""
        if not self.enabled:
            return False
        if self._child is not None:
            self._child.poll()
        return self._ring.header.state == SinkState.LIVE

    @property
    def warnings(self) -> list[str]:
        if self._child is not None:
            self._child.poll()
        return self._warnings

    def _warn(self, text: str) -> None:
        if not self._warnings:                   # once
            self._warn_fn(text)
        self._warnings.append(text)

    def _streamer(self):
        return self._child if self._child is not None else self._thread

    @property
    def setup_cpu_s(self) -> float:
        """The streamer's CPU time attaching the sink, s (after close)."""
        s = self._streamer()
        return s.setup_cpu_s if s is not None else 0.0

    @property
    def stream_cpu_s(self) -> float:
        """The streamer's CPU time streaming, s (after close)."""
        s = self._streamer()
        return s.stream_cpu_s if s is not None else 0.0

    # the thread mode's gate (labrig.live.thread): pieces run, of which ended after the loop woke;
    # slots passed over; pieces run without a gap
    pieces = property(lambda self: self._thread.pieces if self._thread else 0)
    late_pieces = property(lambda self: self._thread.late_pieces if self._thread else 0)
    gate_waits = property(lambda self: self._thread.gate_waits if self._thread else 0)
    gate_timeouts = property(lambda self: self._thread.gate_timeouts if self._thread else 0)

    # ---- end --------------------------------------------------------------------------------

    def close(self, timeout: float = 5.0) -> int:
        """Send what is queued, flush and close the sink (bounded by ``timeout``); returns the
        drops."""
        if self.closed:
            return self.drops
        if not self.enabled:
            self.closed = True
            return 0
        if self._child is not None:
            if self._events is not None and len(self._events) > self._n_events:
                self._forward_events()
            self._child.close(timeout)
            self._items, self._hdr = [], None    # views of the shared memory: gone before it
            self._ring.close(unlink=True)
            self._hdr = self._ring.header        # a copy: the counts stay readable
        elif self._thread is not None:
            self._thread.close(timeout)
        self.closed = True
        return self.drops

    def __enter__(self) -> LiveStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_stream(spec: str | None, cfg, *, rate_hz: float = 1000.0, torque_shaping: bool = False,
                 name: str | None = None,
                 warn: Callable[[str], None] | None = None) -> LiveStream | None:
    """The CLI's helper: None for ``off`` (nothing is imported or started), else a LiveStream."""
    spec = default_sink() if spec is None else spec
    kind, _ = parse_sink(spec)
    if kind == "off":
        return None
    return LiveStream(cfg, spec, rate_hz=rate_hz, torque_shaping=torque_shaping, name=name,
                      warn=warn)
