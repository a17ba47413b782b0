"""The options a backend takes (``Backend.takes``, declared in ``OPTIONS``), as the commands read
them and checked before anything is built (one line, exit 2)."""

from __future__ import annotations

import argparse
import os
from typing import Any

from labrig.backends.registry import OPTIONS, REGISTRY, takes
from labrig.errors import BadInput


def given(args: argparse.Namespace) -> dict[str, Any]:
    """The backend options of a command's arguments, by dest (``{"port": ...}``)."""
    return {dest: getattr(args, dest, None) for dest in OPTIONS}


def check_options(command: str, backend: str, values: dict[str, Any]) -> None:
    """Each option given (not None) must be one ``backend`` takes, and ``--port`` a terminal
    device (:func:`check_port`). BadInput, one line, before anything is built."""
    for dest, value in values.items():
        if value is not None and not takes(backend, dest):
            raise BadInput(f"{command}: {OPTIONS[dest].flag} is for --backend {_takers(dest)}, "
                           f"not {backend}")
    check_port(command, values.get("port"))


def _takers(dest: str) -> str:
    return " or ".join(b.name for b in REGISTRY.values() if dest in b.takes)


def check_port(command: str, port: str | None) -> None:
    """A given ``--port`` that is missing or not a terminal device, as bad input (one line,
    exit 2) before anything is built. pyserial URLs (``socket://``, ``rfc2217://``) pass; no port
    for a backend that needs one is its module's to refuse."""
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
