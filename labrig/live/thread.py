"""The thread mode: a caller's own RecordingStream streamed from a thread of the loop's process.

A RecordingStream cannot cross processes, so this streamer shares the GIL with the loop; it sends
each batch in short pieces (:meth:`labrig.live.logger.Logger.send`), and before each piece its
gate waits, GIL released, for a gap of the loop: right after the loop hands over a row, with at
least the piece's recent CPU time left before the loop next wakes (``next_wake``, a
``time.perf_counter()`` instant that a real-time SlewLoop sets on the LiveStream).
"""

from __future__ import annotations

import collections
import math
import threading
import time

from labrig.live.batch import LATE, flush_failed, send_batch, sink_failed, start_logger
from labrig.live.blueprint import blueprint
from labrig.live.ring import SinkState

GATE_NEED_S = 2e-4         # first guess of a streaming piece's CPU time (then: the recent ones')
GATE_MARGIN_S = 3e-5
GATE_NEED_MAX_S = 6e-4     # never ask the loop for a longer gap than this
GATE_IDLE_S = 5e-3         # no row for this long: no loop is feeding, stop waiting
GATE_MAX_S = 5e-2          # a piece waits at most this long for a gap
_now = time.perf_counter


class ThreadStreamer:
    """Streams ``stream``'s ring to the recording ``rec`` every ``stream.period`` s.

    The hand-over it waits for is the LiveStream's own (``_waiting``, ``_slot``, ``next_wake``):
    the loop's side reads and writes those on every row, so they stay attributes of the one
    object the loop holds. Diagnostics: ``pieces`` run, ``late_pieces`` of them ended after the
    loop woke, ``gate_waits`` slots passed over, ``gate_timeouts`` pieces run without a gap."""

    def __init__(self, stream, rec) -> None:
        self.stream, self.rec = stream, rec
        self.ring = stream._ring
        self.logger = None
        self.stop = threading.Event()
        self._n_events = 0
        self._piece_s: dict[int, collections.deque] = {}   # piece number in a batch → CPU times
        self._piece_no = 0
        self._piece_start: float | None = None
        self._piece_wake = math.inf
        self.gate_waits = self.gate_timeouts = 0
        self.pieces = self.late_pieces = 0
        self.setup_cpu_s = self.stream_cpu_s = 0.0         # attaching, then streaming
        self.thread = threading.Thread(target=self._run, name="labrig-live", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        s = self.stream
        try:
            import rerun as rr  # noqa: F401

            self.rec.send_blueprint(blueprint(s.cfg.n_gauges))
            self.logger = start_logger(self.rec, s.cfg, rate_hz=s.rate_hz,
                                       torque_shaping=s.torque_shaping, beam_hz=s.beam_hz)
            self.logger.gate = self._gate
            self.ring.header.state = SinkState.LIVE
        except Exception as exc:  # noqa: BLE001 - a viewer problem never stops the run
            self.ring.header.state = SinkState.OFF
            s._warn(sink_failed(s.kind, exc))
        self.setup_cpu_s = time.thread_time()
        while True:
            stopping = self.stop.wait(s.period)
            self._drain()
            if stopping:
                break
        self.stream_cpu_s = time.thread_time() - self.setup_cpu_s

    def _drain(self) -> None:
        ev = self.stream._events
        n = 0 if ev is None else len(ev)
        events = ev[self._n_events:n] if n > self._n_events else None
        self._piece_start, self._piece_no = None, 0
        problem = send_batch(self.logger, self.ring, events, newest=True)
        if problem:
            self.stream._warn(problem)
            return
        self._n_events = n
        self._end_piece()

    def _gate(self) -> None:
        """Wait (GIL released) for a gap of the loop: right after it hands over a row, with at least
        the coming piece's recent CPU time left before the loop next wakes (``next_wake``). Gives
        up waiting after ``GATE_IDLE_S`` without a row (no loop is feeding) or ``GATE_MAX_S`` in
        all; never waits when stopping."""
        self._end_piece()
        s = self.stream
        now = _now()
        recent = self._piece_s.get(self._piece_no)
        need = min(GATE_NEED_MAX_S, (max(recent) if recent else GATE_NEED_S) * 1.1 + GATE_MARGIN_S)
        give_up = now + GATE_MAX_S
        while not self.stop.is_set():
            s._slot.clear()
            s._waiting = True
            if not s._slot.wait(GATE_IDLE_S):
                s._waiting = False
                break
            now = _now()
            if s.next_wake - now >= need:
                break
            self.gate_waits += 1
            if now > give_up:
                self.gate_timeouts += 1
                break
        self._piece_wake = s.next_wake
        self._piece_start = time.thread_time()

    def _end_piece(self) -> None:
        """Book the piece that just ended: its CPU time (not its wall time, which would count the
        loop's turns with the GIL if the piece was preempted), for the next batch's gates."""
        if self._piece_start is not None:
            cost = time.thread_time() - self._piece_start
            self._piece_s.setdefault(self._piece_no, collections.deque(maxlen=8)).append(cost)
            self._piece_no += 1
            self.pieces += 1
            if _now() > self._piece_wake:
                self.late_pieces += 1
            self._piece_start = None

    def close(self, timeout: float) -> None:
        """Send what is queued and flush the recording, within ``timeout``."""
        s = self.stream
        self.stop.set()
        s._slot.set()
        t0 = time.monotonic()
        self.thread.join(timeout)
        if self.thread.is_alive():
            s._warn(LATE)
        elif self.ring.header.state == SinkState.LIVE and self.rec is not None:
            try:
                self.rec.flush(timeout_sec=max(0.1, timeout - (time.monotonic() - t0)))
            except Exception as exc:             # noqa: BLE001
                s._warn(flush_failed(exc))
