"""The recorder's writes to the filesystem: whole, fsynced, atomic where a reader must never see
half a file, cut back to the last whole message when a write fails part-way, and the reserve of
space kept for the last writes of a disk that fills."""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any


def write_all(fd: int, data: Any) -> None:
    view = memoryview(data).cast("B")
    while view:
        n = os.write(fd, view)
        view = view[n:]


def fsync_dir(path: Path) -> None:
    """Make a rename/creation in ``path`` durable (POSIX; a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str) -> None:
    """temp file + fsync + os.replace + dir fsync: readers see the old or new file, never
    half of one, even across a power cut. A write that fails (a full disk) removes its
    temporary file before the error goes on: nothing is left behind."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(path.parent)


def cut_back(fd: int, end: int, *, seek: bool) -> None:
    """Truncate the file at ``fd`` to ``end`` bytes (the end of its last whole message or line)
    if it is longer: a write that failed part-way leaves a torn tail, and the next write must
    follow a whole message. ``seek`` for a file written at its offset (not O_APPEND)."""
    try:
        if os.fstat(fd).st_size != end:
            os.ftruncate(fd, end)
        if seek:
            os.lseek(fd, end, os.SEEK_SET)
    except OSError:
        pass                  # a disk that fails this too: the reader drops a torn tail anyway


def make_reserve(directory: Path, size: int) -> int:
    """An unlinked file of ``size`` bytes in ``directory``, written for real and fsynced; its
    descriptor is returned (-1 for size 0). It holds that much of the filesystem for the
    recording's last writes when the disk fills (see Recorder); unlinked at once, so that no
    path, not even a ``kill -9``, leaves it behind: its space returns when it is closed.
    The bytes are random, not zeros, so that a compressing filesystem stores all of them."""
    if size <= 0:
        return -1
    path = directory / f".reserve-{os.getpid()}-{threading.get_ident()}"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    fd = os.open(path, flags, 0o600)
    try:
        os.unlink(path)
        chunk = os.urandom(min(size, 1 << 20))
        left = size
        while left > 0:
            write_all(fd, memoryview(chunk)[: min(left, len(chunk))])
            left -= min(left, len(chunk))
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        raise
    return fd
