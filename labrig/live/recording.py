"""A run's rerun RecordingStream and its sink (spawn, connect, serve, save) attached to it."""

from __future__ import annotations

import socket
from urllib.parse import urlparse

from labrig.live import viewer
from labrig.live.sinks import DEFAULT_CONNECT_URL, DEFAULT_SERVE_PORT, LOOPBACK

APP_ID = "labrig"


def new_recording(name: str | None = None):
    import rerun as rr

    rec = rr.RecordingStream(APP_ID)            # a fresh recording id per stream (per run)
    if name:
        rec.send_recording_name(name)
    return rec


def attach_sink(rec, kind: str, arg: str | None, bp) -> str | None:
    """Attach the sink; returns what went wrong if the viewer cannot be reached (rec then stays
    unused).

    ``spawn``: ``arg`` is the URL of the viewer :func:`~labrig.live.viewer.spawn_viewer` started
    (None: start one here), waited for until it listens (at most VIEWER_START_S). ``serve``:
    returns once the server listens."""
    import rerun as rr

    start_s = viewer.VIEWER_START_S
    if kind == "save":
        rec.set_sinks(rr.FileSink(arg), default_blueprint=bp)
    elif kind == "serve":
        port = int(arg) if arg else DEFAULT_SERVE_PORT
        rec.set_sinks(rr.GrpcServerSink(bind_ip=LOOPBACK, port=port), default_blueprint=bp)
        if not viewer.wait_listening(port, start_s):
            return f"the rerun gRPC server did not listen on {LOOPBACK}:{port}"
    elif kind == "spawn":
        # looked up in its module at each call, so one stand-in there replaces every viewer start
        url, proc = (arg, None) if arg else viewer._spawn_viewer()
        if not viewer.wait_listening(urlparse(url).port, start_s, proc=proc):
            if proc is not None and proc.poll() is not None:
                return (f"the rerun viewer exited (status {proc.returncode}) before it listened "
                        f"at {url} (no usable display?)")
            return (f"the rerun viewer spawned at {url} did not listen within {start_s:g} s "
                    "(no usable display?)")
        rec.set_sinks(rr.GrpcSink(url), default_blueprint=bp)
    elif kind == "connect":
        url = arg or DEFAULT_CONNECT_URL
        u = urlparse(url)
        port = u.port or (443 if u.scheme == "rerun+https" else 9876)
        try:
            socket.create_connection((u.hostname, port), timeout=0.5).close()
        except OSError as exc:
            return f"rerun viewer at {url} not reachable ({exc.__class__.__name__}: {exc})"
        rec.set_sinks(rr.GrpcSink(url), default_blueprint=bp)
    return None
