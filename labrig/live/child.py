"""The child-process mode: a sink streamed by a process of its own, fed through a shared ring.

Every rerun call holds the GIL for longer than a 1 kHz loop's free time per period
(docs/benchmarks.md), so a streamer in the loop's process would delay the loop; the child has its
own interpreter and shares nothing with the loop but memory. It is started with
``multiprocessing`` spawn (not fork: the parent has threads: pyarrow, rerun), runs at the lowest
scheduling priority, and exits when asked (close) or when the loop's process is gone.
"""

from __future__ import annotations

import os
import sys
import time

from labrig.live.batch import LATE, flush_failed, send_batch, sink_failed, start_logger
from labrig.live.blueprint import blueprint
from labrig.live.recording import attach_sink, new_recording
from labrig.live.ring import Ring, SinkState
from labrig.live.sinks import DEFAULT_SERVE_PORT
from labrig.live.viewer import viewer_url

CHILD_START_S = 60.0       # close() waits this long for a streaming process still starting up


class ChildStreamer:
    """The loop's handle on the streaming process of ``ring`` (a :meth:`Ring.shared` ring): its
    events go down a pipe, its warnings and CPU figures come back up another (``warn`` is called
    with each warning as it is read, :meth:`poll`)."""

    def __init__(self, ring: Ring, cfg, kind: str, arg: str | None, name: str | None, *,
                 rate_hz: float, torque_shaping: bool, beam_hz: float, flush_hz: float,
                 warn) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")            # not fork: the parent has threads (pyarrow, rerun)
        self.ring, self.warn = ring, warn
        self.setup_cpu_s = self.stream_cpu_s = 0.0   # the streamer's CPU: attaching, then streaming
        self._ev_recv, self._ev_send = ctx.Pipe(duplex=False)
        self._msg_recv, msg_send = ctx.Pipe(duplex=False)
        try:
            os.set_blocking(self._ev_send.fileno(), False)   # a dead child never blocks the loop
        except (AttributeError, OSError):                  # (not on every platform)
            pass
        self._proc = ctx.Process(
            target=main, name="labrig-live", daemon=True,
            args=(ring.name, cfg, ring.keys, ring.capacity, kind, arg, name, rate_hz,
                  torque_shaping, beam_hz, flush_hz, os.getpid(), self._ev_recv, msg_send))
        self._proc.start()
        msg_send.close()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def send_events(self, events: list) -> None:
        try:
            self._ev_send.send([e for e in events if isinstance(e, dict)])
        except Exception:  # noqa: BLE001 - a full pipe or a dead child: drop them
            pass

    def poll(self) -> None:
        """Read what the process has said so far: warnings (to ``warn``), its CPU when done."""
        recv = self._msg_recv
        if recv is None:
            return
        try:
            while recv.poll():
                kind, payload = recv.recv()
                if kind == "warn":
                    self.warn(payload)
                elif kind == "done":
                    self.setup_cpu_s = payload["setup_cpu_s"]
                    self.stream_cpu_s = payload["stream_cpu_s"]
        except (EOFError, OSError):
            self._msg_recv = None

    def close(self, timeout: float) -> None:
        """Ask the process to send what is queued and finish; wait for it (``timeout``, after its
        start-up), else stop it. The ring is left to its owner."""
        self.ring.header.stop = 1
        t_end = time.monotonic() + CHILD_START_S
        while (self.ring.header.state == SinkState.STARTING and self._proc.is_alive()
               and time.monotonic() < t_end):
            time.sleep(0.01)                 # still starting (spawn, import rerun): no timeout yet
        self._proc.join(timeout)
        if self._proc.is_alive():
            self.warn(LATE)
            self._proc.terminate()
            self._proc.join(1.0)
        self.poll()
        for conn in (self._ev_send, self._ev_recv, self._msg_recv):
            if conn is not None:
                conn.close()
        self._msg_recv = None


def _received(events) -> list:
    new = []
    try:
        while events.poll():
            new += events.recv()
    except Exception:  # noqa: BLE001 - a torn message: those events are lost
        pass
    return new


def _cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _lowest_priority() -> None:
    """Best effort, never in the loop's way: the kernel runs this process only on an otherwise idle
    CPU and preempts it at once when the loop wakes (SCHED_IDLE; else the lowest nice level)."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            pass


def main(shm_name: str, cfg, keys: list[str], cap: int, kind: str, arg: str | None,
         name: str | None, rate_hz: float, torque_shaping: bool, beam_hz: float, flush_hz: float,
         parent: int, events, out) -> None:
    """The streaming process: attach the sink, then every 1/flush_hz s send the rows the loop put
    in the shared ring (and its events), until asked to stop or the loop's process is gone."""
    _lowest_priority()
    ring = Ring.attach(shm_name, keys, cap)
    hdr = ring.header
    rec = logger = None
    try:
        import rerun  # noqa: F401

        rec = new_recording(name)
        problem = attach_sink(rec, kind, arg, blueprint(cfg.n_gauges))
        if problem:
            out.send(("warn", f"{problem}; live view off for this run"))
            hdr.state = SinkState.OFF
        else:
            if kind == "serve":                  # it listens now: say where (the loop may be armed)
                url = viewer_url(int(arg) if arg else DEFAULT_SERVE_PORT)
                print(f"live view served at {url}: open it with  rerun {url}", file=sys.stderr,
                      flush=True)
            logger = start_logger(rec, cfg, rate_hz=rate_hz, torque_shaping=torque_shaping,
                                  beam_hz=beam_hz)
            hdr.state = SinkState.LIVE
    except Exception as exc:  # noqa: BLE001 - a viewer problem never stops the run
        out.send(("warn", sink_failed(kind, exc)))
        hdr.state = SinkState.OFF
    cpu0 = _cpu()
    next_t = time.monotonic()
    while True:
        stop = bool(hdr.stop) or os.getppid() != parent
        if not stop:
            next_t += 1.0 / flush_hz
            while time.monotonic() < next_t and not hdr.stop:
                time.sleep(min(0.02, max(0.0, next_t - time.monotonic())))
            stop = bool(hdr.stop) or os.getppid() != parent
        # the newest row only when the loop is done (until then it may be mid-write)
        problem = send_batch(logger, ring, _received(events), newest=stop)
        if problem:
            logger = None
            out.send(("warn", problem))
        if stop:
            break
    cpu1 = _cpu()
    if rec is not None and logger is not None:
        try:
            rec.flush(timeout_sec=3.0)
            if kind in ("save", "serve", "connect", "spawn"):
                rec.disconnect()
        except Exception as exc:                 # noqa: BLE001
            out.send(("warn", flush_failed(exc)))
    out.send(("done", {"setup_cpu_s": cpu0, "stream_cpu_s": cpu1 - cpu0}))
    del hdr
    ring.close()
