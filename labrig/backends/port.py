"""``--port`` checked before anything is built (one line, exit 2)."""

from __future__ import annotations

import os

from labrig.backends.registry import REGISTRY, takes
from labrig.errors import BadInput


def check_port(command: str, backend: str, port: str | None) -> None:
    """``--port`` as bad input (one line, exit 2) before anything is built: given for a backend
    that takes none, missing, or not a terminal device. pyserial URLs (``socket://``,
    ``rfc2217://``) pass; no port for a backend that needs one is its module's to refuse."""
    if port is not None and not takes(backend, "port"):
        which = " or ".join(b.name for b in REGISTRY.values() if "port" in b.takes)
        raise BadInput(f"{command}: --port is for --backend {which}, not {backend}")
    if not port or "://" in port:
        return
    if not os.path.exists(port):
        raise BadInput(f"{command}: --port {port}: no such device")
    try:
        fd = os.open(port, os.O_RDWR | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError as exc:
        raise BadInput(f"{command}: --port {port}: cannot be opened ({exc.strerror})") from None
    try:
        if not os.isatty(fd):
            raise BadInput(f"{command}: --port {port}: not a serial port (not a terminal device)")
    finally:
        os.close(fd)
