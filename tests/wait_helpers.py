"""Waiting on what another thread or process does, for tests: bounds, never timing claims."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any


def eventually(what: Callable[[], Any], timeout: float = 5.0, step: float = 0.002) -> Any:
    """Poll ``what()`` every ``step`` s until it is truthy or ``timeout`` s have passed; its last
    value (a frame crosses threads, a process starts or ends)."""
    deadline = time.monotonic() + timeout
    while True:
        got = what()
        if got or time.monotonic() > deadline:
            return got
        time.sleep(step)


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs: a zombie still answers kill(0), but it has exited all the
    same (and may be reaped meanwhile)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def end_by_signal(proc: Any, sig: int, timeout: float) -> tuple[Any, Any]:
    """Send ``sig`` to the ``subprocess.Popen`` ``proc`` and wait at most ``timeout`` s for it to
    end: its (stdout, stderr). One that does not end in time is killed before the
    ``TimeoutExpired`` goes on (a test that started a server stops it, whatever it asserts)."""
    import subprocess

    proc.send_signal(sig)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
