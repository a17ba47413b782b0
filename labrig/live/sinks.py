"""The ``--rerun`` sinks: parsing a spec, and what each needs of the machine, checked before a run.

Sinks: ``spawn`` · ``connect[=URL]`` · ``serve[=PORT]`` (gRPC server bound to 127.0.0.1 only) ·
``save=FILE.rrd`` · ``off``. What a sink needs — a display for ``spawn``, a writable file for
``save``, a free port for ``serve`` — is checked before the run (:func:`check_sink`: one line,
exit 2), so a run never starts only to find its viewer impossible.
"""

from __future__ import annotations

import os
import socket
import sys
from urllib.parse import urlparse

from labrig.errors import BadInput

SINKS = ("spawn", "connect", "serve", "save", "off")
LOOPBACK = "127.0.0.1"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_SERVE_PORT = 9876


def has_display(env: dict | None = None) -> bool:
    """Whether a viewer window can open: on Linux, DISPLAY or WAYLAND_DISPLAY is set."""
    env = os.environ if env is None else env
    return (not sys.platform.startswith("linux")
            or bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")))


def default_sink(env: dict | None = None) -> str:
    """``off`` in CI or where there is no display; ``spawn`` otherwise."""
    env = os.environ if env is None else env
    if env.get("CI") or not has_display(env):
        return "off"
    return "spawn"


def sink_kind(spec: str | None, env: dict | None = None) -> str:
    """The kind of sink a ``--rerun`` value (None: the default) names."""
    return parse_sink(default_sink(env) if spec is None else spec)[0]


def parse_sink(spec: str) -> tuple[str, str | None]:
    """``"connect=URL"`` → ("connect", "URL"); raises BadInput on an unknown sink."""
    kind, sep, arg = str(spec).partition("=")
    kind = kind.strip().lower()
    if kind not in SINKS:
        raise BadInput(f"--rerun: unknown sink {spec!r} "
                       "(one of spawn, connect[=URL], serve[=PORT], save=FILE.rrd, off)")
    arg = arg.strip() if sep else None
    if kind == "save" and not arg:
        raise BadInput("--rerun save needs a file: save=FILE.rrd")
    if kind in ("spawn", "off") and arg:
        raise BadInput(f"--rerun {kind} takes no argument, got {spec!r}")
    if kind == "serve" and arg is not None:
        if not arg.isdigit() or not 0 < int(arg) < 65536:
            raise BadInput(f"--rerun serve=PORT needs a port number, got {arg!r}")
    if kind == "connect" and arg is not None:
        u = urlparse(arg)
        if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
            raise BadInput(f"--rerun connect=URL needs a rerun URL like {DEFAULT_CONNECT_URL}, "
                           f"got {arg!r}")
    return kind, arg


def check_sink(spec: str | None, *, who: str = "--rerun",
               env: dict | None = None) -> tuple[str, str | None]:
    """The sink a ``--rerun`` value resolves to, with what it needs of the machine checked before
    a run: a display for spawn, a file that can be written for save, a free 127.0.0.1 port for
    serve. Raises BadInput (one line starting with ``who``)."""
    kind, arg = parse_sink(default_sink(env) if spec is None else spec)
    if kind == "spawn" and not has_display(env):
        raise BadInput(f"{who} spawn: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY "
                       "are unset); use save=FILE.rrd, or serve[=PORT] and a viewer where there "
                       "is a display")
    if kind == "save":
        check_writable_file(arg, who=f"{who} save")
    if kind == "serve":
        check_port_free(int(arg) if arg else DEFAULT_SERVE_PORT, who=f"{who} serve")
    return kind, arg


def check_writable_file(path, *, who: str) -> None:
    """Refuse (BadInput, one line) a file that cannot be written: its directory missing, a
    directory in its place, no permission. Tried for real (opened, then the probe removed), not by
    the permission bits, which root passes; an existing file is opened without truncating it."""
    from labrig.record import shown_path

    p = os.fspath(path)
    shown = f"{who} {shown_path(p)}"
    if os.path.isdir(p):
        raise BadInput(f"{shown}: is a directory, not a file")
    parent = os.path.dirname(p) or "."
    if not os.path.isdir(parent):
        why = "is not a directory" if os.path.lexists(parent) else "does not exist"
        raise BadInput(f"{shown}: the directory {shown_path(parent)} {why}")
    try:
        if os.path.lexists(p):
            os.close(os.open(p, os.O_WRONLY | os.O_APPEND))
        else:
            os.close(os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            os.unlink(p)
    except OSError as exc:
        raise BadInput(f"{shown}: cannot be written: {exc.strerror}") from None


def check_port_free(port: int, *, who: str) -> None:
    """Refuse (BadInput, one line) a port that a server cannot listen on at 127.0.0.1 (in use,
    or not allowed). The probe binds as the server will (SO_REUSEADDR: a port whose old
    connections linger in TIME_WAIT is free), then lets go."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, int(port)))
        except OSError as exc:
            raise BadInput(f"{who}={port}: cannot listen on {LOOPBACK}:{port}: "
                           f"{exc.strerror}") from None
