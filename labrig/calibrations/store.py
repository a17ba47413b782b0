"""Where calibration files live, and reading and writing them.

* Read (:func:`load_calibration`) by ``calibration.results.read`` through the strict YAML parser
  (``labrig.formats.safe_yaml``: duplicate keys, alias bombs, deep nesting refused), then checked
  against the rig (``labrig.calibrations.schema.check``).
* Where: ``labrig calibrate`` writes to the per-user data directory (:func:`user_calibration_dir`:
  ``$LABRIG_DATA_DIR``, else ``$XDG_DATA_HOME/labrig``, else ``~/.local/share/labrig``, then
  ``calibrations/``) unless ``--dir``/``--out`` say otherwise, under a file name built from the
  rig's name escaped (``calibration.results.safe_stem``: never a path, never a pattern). Only a
  regular file is written: the destination is checked before the procedure runs
  (:func:`check_destination`: not a device, FIFO, directory or link; a file can be created in its
  directory, probed for real), and a write that still fails at the end keeps the result in
  :func:`keep_elsewhere` and says where (exit 2), so an operator's points are never lost.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any

from labrig.calibrations.options import CalOptions
from labrig.calibrations.schema import check, one_line
from labrig.errors import BadInput, clip
from labrig.formats import safe_yaml


def parse(text: str, src: str) -> Any:
    return safe_yaml.parse(text, src)


def read(path: Path) -> dict:
    from calibration import results

    try:
        return results.read(path, parse=parse)
    except results.CalibrationFileError as exc:
        raise BadInput(one_line(str(exc))) from None


def load_calibration(path: str | Path, cfg: Any, now: _dt.datetime | None = None) -> dict:
    """A calibration file, validated against the rig (:func:`check`, at ``now``); BadInput (one
    line) if missing, not a regular file, corrupt, another rig's or not what a calibration of this
    rig can be. The mapping has ``file`` added."""
    out = check(read(Path(path)), str(path), cfg, now)
    out["file"] = str(path)
    return out


def user_data_dir() -> Path:
    """The per-user data directory: ``$LABRIG_DATA_DIR``, else ``$XDG_DATA_HOME/labrig`` (an
    absolute path, as the XDG spec requires), else ``~/.local/share/labrig``."""
    env = os.environ.get("LABRIG_DATA_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_DATA_HOME")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "labrig"
    return Path.home() / ".local" / "share" / "labrig"


def user_calibration_dir() -> Path:
    """Where ``labrig calibrate`` writes by default: ``calibrations/`` in :func:`user_data_dir`."""
    return user_data_dir() / "calibrations"


def calibration_dirs(cfg: Any, directory: str | Path | None = None) -> list[Path]:
    """The directories searched for calibrations: ``directory`` alone if given, else the rig file's
    ``calibration.directory`` (relative to the working directory) and
    :func:`user_calibration_dir`."""
    if directory is not None:
        return [Path(directory)]
    dirs = [Path(cfg.calibration.directory)]
    try:
        user = user_calibration_dir()
        same = user.resolve() == dirs[0].resolve()
    except (RuntimeError, OSError):      # no home directory, a loop of links: the rig file's only
        return dirs
    if not same:
        dirs.append(user)
    return dirs


def write(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    """Write ``doc`` to ``opts.out``, or ``<stem>-<date>.yaml`` in ``opts.directory`` (default:
    :func:`user_calibration_dir`), atomically, as a regular file only (``results.write_atomic``:
    CalibrationFileError for anything else; OSError from the filesystem)."""
    from calibration import results

    return results.write_atomic(Path(out_path(cfg, doc, opts)), doc, safe_yaml.dump)


def out_path(cfg: Any, doc: dict, opts: CalOptions) -> Path:
    """Where ``doc`` goes: ``opts.out``, or a file named from the rig's escaped name and the date
    inside the directory (never outside it, whatever the rig's name holds)."""
    from calibration import results

    if opts.out is not None:
        return Path(opts.out)
    if opts.directory is not None:
        d = Path(opts.directory)
    else:
        try:
            d = user_calibration_dir()
        except RuntimeError:          # Path.home(): no home directory to be found
            raise BadInput("labrig calibrate: no per-user data directory (no home directory, "
                           "LABRIG_DATA_DIR unset): pass --dir or --out") from None
    path = d / results.file_name(cfg.name, _dt.date.fromisoformat(doc["date"]))
    if path.parent != d:      # file_name has no separator: a bug, not an input
        raise AssertionError(f"calibration file name {path.name!r} leaves its directory")
    return path


def check_destination(cfg: Any, opts: CalOptions, today: _dt.date | None = None) -> Path:
    """Before any point is set: the file the result will be written to (today's name) must be a
    regular file or not exist yet, and its directory must take a new file (created if needed and
    probed for real: ``results.probe_dir``). BadInput (one line, exit 2) otherwise."""
    from calibration import results

    today = today or _dt.datetime.now(_dt.timezone.utc).date()
    path = out_path(cfg, {"date": today.isoformat()}, opts)
    why = results.not_regular(path)
    if why is not None:
        raise BadInput(clip(f"labrig calibrate: {path} {why} (a calibration is written only as a "
                            "regular file); nothing written", 600))
    try:
        results.probe_dir(path.parent)
    except OSError as exc:
        raise BadInput(clip(f"labrig calibrate: cannot write {path} ({exc.strerror or exc}); "
                            "nothing written", 600)) from None
    return path


def keep_elsewhere(doc: dict, failed: Path) -> Path | None:
    """Keep a result whose destination failed at the end: in a new directory under the per-user
    data directory's ``unsaved/`` (not searched by the lookup: it is not in force until moved
    into place), else under the system's temporary directory. The path, or None if neither works."""
    import tempfile

    from calibration import results

    bases: list[Path] = []
    try:
        bases.append(user_data_dir() / "unsaved")
    except RuntimeError:
        pass
    bases.append(Path(tempfile.gettempdir()))
    for base in bases:
        try:
            if base.resolve() == failed.parent.resolve():
                continue
            base.mkdir(parents=True, exist_ok=True)
            d = Path(tempfile.mkdtemp(prefix="labrig-calibration-", dir=base))
            return results.write_atomic(d / failed.name, doc, safe_yaml.dump)
        except (OSError, results.CalibrationFileError):
            continue
    return None
