"""Reading a file of a recording as input: at most a bound of bytes, from a regular file only, and
its JSON to a bounded depth. A samples.arrows that is a link to /dev/zero, a file another process
appends to without end, a meta.json of a million brackets must each end in one RecordingError,
never a hang or an exhausted memory. (Each file's bound is beside its reader.)"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from labrig.errors import RecordingError, clip
from labrig.record.messages import first_line, shown_path

MAX_JSON_DEPTH = 32          # nesting of meta.json or of one event (the recorder's own: under 10)

_NOT_REGULAR = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                (stat.S_ISSOCK, "a socket"))


def not_regular(mode: int) -> str | None:
    """What a file of ``mode`` is when it is not a regular file (None when it is)."""
    if stat.S_ISREG(mode):
        return None
    return next((k for test, k in _NOT_REGULAR if test(mode)), "a special file")


def read_bounded(path: Path, limit: int, missing: str = "missing") -> bytearray:
    """The bytes of the regular file at ``path`` (a link to one is followed), at most ``limit``.

    Opened without blocking (the open of a FIFO would wait for a writer) and checked on the
    open descriptor, so what is read is what was checked: a device, FIFO, socket or directory
    is refused before a byte is read; a file past the bound — also one still growing — is
    refused once the bound is read, never read to its end.
    """
    shown = shown_path(path)
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise RecordingError(f"{shown}: {missing}") from None
    except OSError as exc:              # a socket (ENXIO), a link loop (ELOOP), no permission
        try:
            kind = not_regular(os.stat(path).st_mode)
        except OSError:
            kind = None
        why = f"{kind}, not a regular file" if kind else f"cannot read: {exc.strerror}"
        raise RecordingError(f"{shown}: {why}") from None
    try:
        st = os.fstat(fd)
        kind = not_regular(st.st_mode)
    except OSError as exc:
        os.close(fd)
        raise RecordingError(f"{shown}: cannot read: {exc.strerror}") from None
    if kind:
        os.close(fd)
        raise RecordingError(f"{shown}: {kind}, not a regular file")
    with open(fd, "rb", buffering=0) as f:
        try:
            buf = bytearray(min(st.st_size, limit) + 1)
            n = 0
            with memoryview(buf) as view:
                while n < len(buf):
                    got = f.readinto(view[n:])
                    if not got:
                        break
                    n += got
            del buf[n:]
            while 0 < len(buf) <= limit and n == min(st.st_size, limit) + 1:
                chunk = f.read(min(1 << 20, limit + 1 - len(buf)))      # it grew since fstat
                if not chunk:
                    break
                buf += chunk
        except OSError as exc:
            raise RecordingError(f"{shown}: cannot read: {exc.strerror}") from None
    if len(buf) > limit:
        raise RecordingError(
            f"{shown}: larger than {limit} bytes, the bound for this file of a recording"
        )
    return buf


def json_depth(obj: Any, limit: int) -> bool:
    """True if ``obj`` nests objects and arrays at most ``limit`` deep (iteratively: any depth)."""
    stack = [(obj, 1)]
    while stack:
        o, depth = stack.pop()
        if isinstance(o, dict):
            children: Any = o.values()
        elif isinstance(o, list):
            children = o
        else:
            continue
        if depth > limit:
            return False
        stack.extend((c, depth + 1) for c in children)
    return True


def parse_json(raw: bytes | bytearray, where: str) -> Any:
    """One JSON document; every way it can be bad (encoding, syntax, nesting, a number Python
    refuses) is one RecordingError naming ``where``."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{where}: not UTF-8 text (byte {exc.start})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordingError(
            f"{where}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})"
        ) from None
    except RecursionError:
        raise RecordingError(f"{where}: JSON nested too deeply") from None
    except ValueError as exc:        # e.g. an integer of more digits than Python converts
        raise RecordingError(f"{where}: not valid JSON ({clip(first_line(exc), 80)})") from None
    if not json_depth(obj, MAX_JSON_DEPTH):
        raise RecordingError(f"{where}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
    return obj
