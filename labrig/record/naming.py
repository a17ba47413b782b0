"""Where runs go: a fresh directory per run under the recording root, and the root's check
before anything is connected or armed."""

from __future__ import annotations

import datetime as _dt
import os
import re
import threading
from pathlib import Path

from labrig.errors import RecordingError
from labrig.record.messages import shown_path


def new_run_dir(
    root: str | os.PathLike[str],
    rig_name: str,
    *,
    now: _dt.datetime | None = None,
) -> Path:
    """Create and return a fresh ``root/YYYYmmdd-HHMMSS-<rig>`` directory (UTC stamp).

    UTC so names sort chronologically across DST changes; a collision within the same
    second gets ``-2``, ``-3``, … appended. ``now`` (naive = UTC) is for tests.
    """
    slug = re.sub(r"[^a-z0-9._-]+", "-", rig_name.strip().lower()).strip("-.") or "rig"
    when = now or _dt.datetime.now(_dt.timezone.utc)
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.timezone.utc)
    stamp = when.astimezone(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(root)
    check_root(base)
    for k in range(1, 10_000):
        path = base / (f"{stamp}-{slug}" if k == 1 else f"{stamp}-{slug}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise RecordingError(
                f"{shown_path(base)}: cannot create a run directory: {exc.strerror}"
            ) from None
        return path
    raise RecordingError(f"{base}: cannot create a unique run directory for {stamp}-{slug}")


def check_root(root: str | os.PathLike[str], what: str = "recording root") -> Path:
    """Make sure ``root`` can hold run directories, before anything is connected or armed.

    Creates ``root`` (and its parents) if missing, then creates and removes a probe directory in
    it: the very operation :func:`new_run_dir` performs, so a root that passes can take a run (a
    permission check alone would pass as root on a read-only mount or under /proc). Raises
    :class:`RecordingError` (one line: ``what``, the path, why) if a file is in the way, the
    directory cannot be created, or it is not writable.
    """
    base = Path(root)
    shown = f"{what} {shown_path(base)}"
    for p in (base, *base.parents):              # the nearest part of the path that exists
        if os.path.lexists(p):
            if not p.is_dir():
                where = "" if p == base else f" ({shown_path(p)})"
                raise RecordingError(f"{shown}: a file is in the way{where}, not a directory")
            break
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"{shown}: cannot be created: {exc.strerror}") from None
    try:
        probe = base / f".labrig-probe-{os.getpid()}-{threading.get_ident()}"
        probe.mkdir()
        probe.rmdir()
    except OSError as exc:
        raise RecordingError(f"{shown}: not writable: {exc.strerror}") from None
    return base
