"""Calibration files: one YAML file per rig and date, written atomically.

A file holds the rig id, the date and time, the method of each procedure, every raw point, the
fits, their standard errors and the software versions — enough to redo the fit or audit a run.
This module only reads, writes and finds files; what a valid file contains is checked by the
application (``labrig.calib_cmd``), which knows the rig.
"""

from __future__ import annotations

import datetime as _dt
import os
import tempfile
from pathlib import Path

import yaml

from calibration.procedures import CalibrationError

FORMAT = 1
SUFFIX = ".yaml"


class CalibrationFileError(CalibrationError):
    """A calibration file that is missing, unreadable or not a calibration."""


def file_name(rig: str, date: _dt.date) -> str:
    """``<rig>-<YYYY-MM-DD>.yaml``: one file per rig and date (a later run that day replaces it)."""
    return f"{rig}-{date.isoformat()}{SUFFIX}"


def _dump(data: dict, fh) -> None:
    yaml.safe_dump(data, fh, sort_keys=False, default_flow_style=None, width=110)


def write_atomic(path: Path, data: dict) -> Path:
    """Write ``data`` as YAML to ``path`` via a temporary file in the same directory and an atomic
    rename: a crash or an error at any point leaves the previous file as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            _dump(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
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


def read(path: Path) -> dict:
    """The parsed mapping of a calibration file; CalibrationFileError (one line) if it cannot be."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationFileError(f"{path}: no such calibration file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"{path}: cannot be read ({exc.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise CalibrationFileError(f"{path}: is not valid YAML{where} (corrupt calibration file)") from None
    if not isinstance(data, dict):
        raise CalibrationFileError(f"{path}: is not a calibration file (expected a mapping, got "
                                   f"{type(data).__name__})")
    return data


def candidates(directory: Path, rig: str) -> list[Path]:
    """The files in ``directory`` named for ``rig``, newest date first."""
    d = Path(directory)
    if not d.is_dir():
        return []
    files = [p for p in d.glob(f"{rig}-*{SUFFIX}") if p.is_file() and not p.name.startswith(".")]
    return sorted(files, key=lambda p: p.name, reverse=True)
