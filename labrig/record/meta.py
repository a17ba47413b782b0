"""What the recorder writes to meta.json and events.jsonl: the start record, the keys it owns, and
strict JSON of the things a lab config and an event naturally hold."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
import platform
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from labrig.errors import RecordingError
from labrig.record.layout import FORMAT

# Keys the recorder owns in meta.json; a caller supplying one would be silently overwritten.
RESERVED_META_KEYS = frozenset(
    {
        "format", "software_version", "versions", "start_time", "stop_time", "host", "pid",
        "columns", "time_column", "flush_every_s", "flush_every_rows", "finalised",
        "exit_status", "exit_code", "exception", "events", "summary", "n_rows", "truncated",
    }
)


def utc_now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="microseconds")


def software_version() -> str:
    try:
        from labrig import __version__  # noqa: PLC0415 - tolerate odd import contexts

        return str(__version__)
    except Exception:  # pragma: no cover - only when labrig itself is broken
        return "unknown"


def json_default(obj: Any) -> Any:
    """Make the things a lab config naturally contains (arrays, numpy scalars, paths,
    dataclasses of gains, datetimes) JSON-serialisable."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, (_dt.datetime, _dt.date, _dt.time)):
        return obj.isoformat()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def lenient_default(obj: Any) -> Any:
    # Events and summaries are written mid-run or at exit: losing an interlock record
    # because one detail is an odd object would be far worse than storing its repr.
    try:
        return json_default(obj)
    except TypeError:
        return repr(obj)


def caller_meta(meta: Mapping[str, Any] | None) -> dict[str, Any]:
    """The caller's part of meta.json, refused if it names a key the recorder owns."""
    user_meta = dict(meta or {})
    clash = sorted(RESERVED_META_KEYS & user_meta.keys())
    if clash:
        raise RecordingError(
            f"Recorder: meta keys reserved for the recorder: {', '.join(clash)}"
        )
    return user_meta


def start_meta(
    spec: Mapping[str, str],
    time_column: str,
    flush_every_s: float,
    flush_every_rows: int,
    user_meta: Mapping[str, Any],
) -> dict[str, Any]:
    """meta.json as written at start: the recorder's keys, then the caller's (``rig``,
    ``calibration`` and ``gains`` default to {})."""
    meta: dict[str, Any] = {
        "format": FORMAT,
        "software_version": software_version(),
        "versions": {
            "labrig": software_version(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "pyarrow": pa.__version__,
        },
        "start_time": utc_now_iso(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "columns": dict(spec),
        "time_column": time_column,
        "flush_every_s": flush_every_s,
        "flush_every_rows": flush_every_rows,
        "finalised": False,
        "exit_status": None,
        "exit_code": None,
        "stop_time": None,
    }
    user = dict(user_meta)
    for key in ("rig", "calibration", "gains"):
        user.setdefault(key, {})
    meta.update(user)
    return meta
