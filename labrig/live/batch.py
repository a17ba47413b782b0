"""What both streaming modes (the thread, the child process) do with their sink: start its
Logger, then send it one batch at a time — written once here, so the two modes stream alike."""

from __future__ import annotations

from labrig.live.logger import Logger
from labrig.live.ring import Ring, SinkState


def start_logger(rec, cfg, *, rate_hz: float, torque_shaping: bool, beam_hz: float) -> Logger:
    """The Logger of an attached sink, the series' names sent (static)."""
    logger = Logger(rec, cfg, rate_hz=rate_hz, torque_shaping=torque_shaping, beam_hz=beam_hz)
    logger.send_static()
    return logger


def sink_failed(kind: str, exc: BaseException) -> str:
    """The warning when a sink could not be attached."""
    return (f"rerun sink {kind!r} failed ({exc.__class__.__name__}: {exc}); "
            "live view off for this run")


LATE = "rerun streaming did not finish in time; the rest of the live view is dropped"


def flush_failed(exc: BaseException) -> str:
    return f"rerun flush failed ({exc.__class__.__name__}: {exc})"


def send_batch(logger: Logger | None, ring: Ring, events: list | None, newest: bool) -> str | None:
    """Send every row put since the last batch (``newest``: up to the newest, see
    :meth:`Ring.take`), then ``events``, each piece after ``logger.gate()``. While the sink is not
    live the rows are taken and discarded. Returns the warning when sending failed (the sink is
    then off for the rest of the run), else None."""
    if logger is None or ring.header.state != SinkState.LIVE:
        ring.take(newest)
        return None
    try:
        logger.gate()
        cols = ring.take(newest)
        if cols is not None:
            logger.send(cols)
            ring.header.sent += len(cols["t_s"])
        if events:
            logger.gate()
            logger.send_events(events)
    except Exception as exc:  # noqa: BLE001 - a viewer problem never stops the run
        ring.header.state = SinkState.OFF
        return f"rerun streaming stopped ({exc.__class__.__name__}: {exc}); the run goes on"
    return None
