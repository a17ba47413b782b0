"""rerun's native viewer as ``spawn`` starts it: its command line, the process, its port.

``spawn`` starts the viewer itself (:func:`viewer_command`), its server bound to 127.0.0.1:
``rr.spawn`` starts it with the viewer's default bind, 0.0.0.0, and blocks until it listens.
"""

from __future__ import annotations

import os
import socket
import sys
import time

from labrig.errors import BadInput
from labrig.live.sinks import LOOPBACK

VIEWER_PORT = 9876         # a spawned viewer's port (an already listening viewer there is reused)
VIEWER_START_S = 10.0      # how long a spawned viewer (or a server) may take to listen


def listening(port: int, host: str = LOOPBACK, timeout: float = 0.2) -> bool:
    """Something accepts TCP connections on host:port."""
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
        return True
    except OSError:
        return False


def wait_listening(port: int, within_s: float, host: str = LOOPBACK, proc=None) -> bool:
    """Poll until host:port accepts connections, at most ``within_s`` (and, given the process
    that is to listen, not after it exited)."""
    end = time.monotonic() + within_s
    while True:
        if listening(port, host):
            return True
        if time.monotonic() >= end or (proc is not None and proc.poll() is not None):
            return False
        time.sleep(0.05)


def viewer_url(port: int) -> str:
    return f"rerun+http://{LOOPBACK}:{int(port)}/proxy"


def viewer_executable() -> str | None:
    """rerun's native viewer: the binary rerun-sdk ships (rerun_cli/rerun), else ``rerun`` on PATH.
    The binary itself, not ``python -m rerun``: that would start an interpreter first, and with
    RERUN_APP_ONLY set (which spares the viewer its first-run analytics prompt) rerun-sdk 0.41's
    Python package does not import."""
    import importlib.util
    import shutil

    try:
        spec = importlib.util.find_spec("rerun_cli")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for folder in spec.submodule_search_locations:
            exe = os.path.join(folder, "rerun.exe" if sys.platform.startswith("win") else "rerun")
            if os.access(exe, os.X_OK):
                return exe
    return shutil.which("rerun")


def viewer_command(port: int | None = None, executable: str | None = None) -> list[str]:
    """The command line of the viewer that ``spawn`` starts: its gRPC server bound to 127.0.0.1
    only (the viewer's default bind, which ``rr.spawn`` keeps, is 0.0.0.0: every interface)."""
    exe = executable or viewer_executable()
    if exe is None:
        raise BadInput("the rerun viewer was not found (rerun-sdk's rerun_cli/rerun, or rerun on "
                       "PATH); pip install 'rerun-sdk>=0.41,<0.42'")
    port = VIEWER_PORT if port is None else int(port)
    return [exe, "--bind", LOOPBACK, "--port", str(port), "--memory-limit", "75%",
            "--expect-data-soon"]


_viewers: list = []        # the viewers started here (kept: a Popen collected while running warns)


def spawn_viewer(port: int | None = None) -> str:
    """Start a viewer listening on 127.0.0.1:port — or reuse one already listening there, as
    ``rr.spawn`` does — and return its URL at once; whoever streams to it waits for it to listen
    (:func:`wait_listening`). It runs detached, in a session of its own (a Ctrl-C in the terminal
    leaves it open, and it outlives labrig, as ``rr.spawn``'s does), its logs discarded."""
    return _spawn_viewer(port)[0]


def _spawn_viewer(port: int | None = None):
    """(URL, the viewer's Popen, or None when one was already listening)."""
    import subprocess

    port = VIEWER_PORT if port is None else int(port)
    if listening(port):
        return viewer_url(port), None
    cmd = viewer_command(port)
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True, close_fds=True,
                                env={**os.environ, "RERUN_APP_ONLY": "true"})
    except OSError as exc:
        raise BadInput(f"cannot start the rerun viewer {cmd[0]}: {exc.strerror}") from None
    _viewers.append(proc)
    return viewer_url(port), proc
