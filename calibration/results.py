"""Calibration files: one YAML file per rig and date, written atomically.

A file holds the rig id, the date and time, the method of each procedure, every raw point, the
fits, their standard errors and the software versions — enough to redo the fit or audit a run.
This module only reads, writes and lists files; what a valid file contains is checked by the
application (``labrig.calibrations``), which knows the rig, and it is that content (not a file's
name or mtime) that says which calibration is in force.

Files are read bounded (a regular file of at most ``MAX_BYTES``, a parsed tree of at most
``MAX_NODES`` nodes, ``MAX_DEPTH`` deep, strings of at most ``MAX_STRING`` characters): a FIFO, a
device, a huge file or an alias bomb is a one-line CalibrationFileError, never a hang. Files are
written only as regular files, under a name built from :func:`safe_stem` of the rig's name.
"""

from __future__ import annotations

import datetime as _dt
import errno
import os
import stat
import tempfile
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from calibration.procedures import CalibrationError

FORMAT = 1
SUFFIX = ".yaml"
MAX_BYTES = 1 << 20          # a calibration file is ~20 KB; anything near this is not one
MAX_NODES = 50_000           # parsed values (an alias is counted each time it is reached)
MAX_DEPTH = 16
MAX_STRING = 4096
MAX_STEM = 100               # characters of the escaped rig name in a file name
PROBE_BYTES = 4096           # one block: what a destination must take before a calibration runs


class CalibrationFileError(CalibrationError):
    """A calibration file that is missing, unreadable or not a calibration."""


def safe_stem(rig: str) -> str:
    """The rig's name as a file-name stem: every character outside ``[A-Za-z0-9_-]`` (a ``.`` too,
    so no stem is ``..`` or hidden; a ``/``, a glob character, a control character) percent-encoded,
    so distinct names give distinct stems; a stem longer than MAX_STEM is cut and ends with a hash
    of the whole name."""
    stem = urllib.parse.quote(str(rig), safe="-_").replace(".", "%2E").replace("~", "%7E")
    if len(stem) > MAX_STEM:
        import hashlib

        stem = stem[:MAX_STEM - 17] + "-" + hashlib.sha256(stem.encode()).hexdigest()[:16]
    return stem or "%00"


def file_name(rig: str, date: _dt.date) -> str:
    """``<stem>-<YYYY-MM-DD>.yaml`` (:func:`safe_stem`): one file per rig and date (a later run that
    day replaces it). Never a path: it has no separator and does not start with a dot."""
    return f"{safe_stem(rig)}-{date.isoformat()}{SUFFIX}"


def _dump(data: dict, fh, dumper=None) -> None:
    """``dumper``: a ``yaml.safe_dump``-like function (the application's, whose output its strict
    reader reads back unchanged); PyYAML's own by default."""
    (dumper or yaml.safe_dump)(data, fh, sort_keys=False, default_flow_style=None, width=110)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return name
    return "not a regular file"


def not_regular(path: Path) -> str | None:
    """Why ``path`` may not be written as a calibration file (None: it does not exist, or is a
    regular file). A symbolic link is refused whatever it points to: the atomic rename would
    replace the link, not its target."""
    try:
        st = os.lstat(path)
    except OSError:     # missing, or its directory is not one: the write itself says what is wrong
        return None
    if stat.S_ISREG(st.st_mode):
        return None
    return f"is {_kind(st.st_mode)}, not a regular file"


def write_atomic(path: Path, data: dict, dumper=None) -> Path:
    """Write ``data`` as YAML to ``path`` via a temporary file in the same directory and an atomic
    rename: a crash or an error at any point leaves the previous file as it was. Only a regular
    file is written or replaced (CalibrationFileError otherwise: the rename would replace a device
    node, a FIFO or a link with the file)."""
    path = Path(path)
    why = not_regular(path)
    if why is not None:
        raise CalibrationFileError(f"{path}: {why}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            _dump(data, fh, dumper)
            fh.flush()
            os.fsync(fh.fileno())
        why = not_regular(path)      # again, just before the rename: it may have changed meanwhile
        if why is not None:
            raise CalibrationFileError(f"{path}: {why}")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:    # make the rename durable (best effort: not every filesystem allows it)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path


def probe_dir(directory: Path) -> None:
    """Create ``directory`` if needed and prove a file can be written there: a temporary file of
    PROBE_BYTES written, synced and removed (for real, not by permission bits: root passes those,
    and a full or read-only filesystem passes nothing). Raises OSError."""
    d = Path(directory)
    if d.exists() and not d.is_dir():       # mkdir would say "File exists"
        raise NotADirectoryError(errno.ENOTDIR, f"{d} is not a directory")
    d.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".labrig-probe-", suffix=".tmp", dir=d)
    try:
        block = b"\0" * PROBE_BYTES
        done = 0
        while done < len(block):
            done += os.write(fd, block[done:])
        os.fsync(fd)
    finally:
        os.close(fd)
        os.unlink(tmp)


def _bounded(data: Any, path: Path) -> None:
    """CalibrationFileError unless the parsed tree is within MAX_NODES / MAX_DEPTH / MAX_STRING
    (counted without recursion; a shared node — a YAML alias — counts each time it is reached)."""
    stack = [(data, 1)]
    nodes = 0
    while stack:
        value, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise CalibrationFileError(f"{path}: holds more than {MAX_NODES} values (aliases "
                                       "counted as expanded): not a calibration file")
        if depth > MAX_DEPTH:
            raise CalibrationFileError(f"{path}: nests deeper than {MAX_DEPTH} levels: not a "
                                       "calibration file")
        if isinstance(value, str) and len(value) > MAX_STRING:
            raise CalibrationFileError(f"{path}: holds a string of {len(value)} characters "
                                       f"(at most {MAX_STRING}): not a calibration file")
        if isinstance(value, dict):
            stack.extend((v, depth + 1) for kv in value.items() for v in kv)
        elif isinstance(value, (list, tuple)):
            stack.extend((v, depth + 1) for v in value)


def _read_bytes(path: Path) -> bytes:
    # O_NONBLOCK: opening a FIFO must not wait for a writer; then only a regular file is read.
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise CalibrationFileError(f"{path}: no such calibration file") from None
    except OSError as exc:
        if exc.errno == errno.ENOENT:
            raise CalibrationFileError(f"{path}: no such calibration file") from None
        raise CalibrationFileError(f"{path}: cannot be read "
                                   f"({exc.strerror or exc.__class__.__name__})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise CalibrationFileError(f"{path}: is {_kind(st.st_mode)}, not a calibration file")
        if st.st_size > MAX_BYTES:
            raise CalibrationFileError(f"{path}: is {st.st_size} bytes (at most {MAX_BYTES}): "
                                       "not a calibration file")
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            size += len(chunk)
            if size > MAX_BYTES:
                raise CalibrationFileError(f"{path}: is more than {MAX_BYTES} bytes: not a "
                                           "calibration file")
            chunks.append(chunk)
        return b"".join(chunks)
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot be read "
                                   f"({exc.strerror or exc.__class__.__name__})") from None
    finally:
        os.close(fd)


def _safe_load(text: str, src: str) -> Any:
    return yaml.safe_load(text)


def read(path: Path, parse: Callable[[str, str], Any] | None = None) -> dict:
    """The parsed mapping of a calibration file; CalibrationFileError (one line) if it cannot be.
    ``parse``: (text, source name) → data (default ``yaml.safe_load``; the application passes its
    strict parser, whose one-line ValueError — a duplicate key, an alias bomb — is passed on)."""
    path = Path(path)
    raw = _read_bytes(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationFileError(f"{path}: cannot be read (not UTF-8 text at byte "
                                   f"{exc.start})") from None
    try:
        data = (parse or _safe_load)(text, str(path))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise CalibrationFileError(f"{path}: is not valid YAML{where} (corrupt calibration "
                                   "file)") from None
    except RecursionError:
        raise CalibrationFileError(f"{path}: nests too deep to parse: not a calibration "
                                   "file") from None
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        # the strict parser's refusal (it names the file), or safe_load's: an integer beyond
        # Python's digit limit, an impossible timestamp
        text = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        if not text.startswith(str(path)):
            text = f"{path}: is not valid YAML ({exc.__class__.__name__}: {text[:80]})"
        raise CalibrationFileError(text) from None
    if not isinstance(data, dict):
        raise CalibrationFileError(f"{path}: is not a calibration file (expected a mapping, got "
                                   f"{type(data).__name__})")
    _bounded(data, path)
    return data


def listing(directory: Path) -> list[Path]:
    """The ``*.yaml`` entries of ``directory`` that are not hidden, by name (no globbing: a name
    is never a pattern). Which is a calibration of which rig, and which is newest, is for their
    content to say. A directory that is missing or cannot be listed has none."""
    d = Path(directory)
    try:
        with os.scandir(d) as it:
            names = [e.name for e in it if e.name.endswith(SUFFIX) and not e.name.startswith(".")]
    except OSError:
        return []
    return [d / n for n in sorted(names, reverse=True)]
