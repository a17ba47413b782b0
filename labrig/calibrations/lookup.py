"""Which calibration is in force, and which may arm what.

* Which is in force (:func:`newest_valid`): every ``*.yaml`` of the directories
  (``labrig.calibrations.store.calibration_dirs``) is read and checked; the newest by its
  validated ``created`` that may be used on the backend wins — never by a file's name or mtime.
  Files of other rigs are passed over in silence; invalid or unusable files of this rig newer than
  the one chosen are named in the note (the slew warns with it: text, ``--json`` ``warnings`` and
  the run's events).
* Which may arm what (:func:`unusable`): a calibration of the simulated rig (made on a simulated
  backend of ``labrig.backends``: ``sim``, ``emulator``) serves only the simulated backends; one
  made over the serial link (``serial``) serves only ``serial``, and only the same kind of device
  (an emulated device's arms an emulated device, hardware's arms hardware: the device says which
  in its INFO; a file that records no device was made on hardware); on hardware c_p and c_s must
  have been fitted (not the rig file's nominal values).
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any

from drivers.faults import LinkProtocol
from labrig.backends.registry import is_simulated, takes
from labrig.calibrations.schema import FITTED, aware, device_record, one_line, plain, utc_now
from labrig.calibrations.store import calibration_dirs, load_calibration, parse
from labrig.errors import BadInput, clip

MAX_SKIPPED_SHOWN = 2        # skipped files named in a lookup's message (the rest counted)


def _rig_arg(cfg: Any) -> str:
    """What ``--rig`` takes for this rig: its name if it is a shipped rig, else its file."""
    from labrig.config import RIGS_DIR

    src = str(getattr(cfg, "source", "") or "")
    if not src or src.startswith("<") or (os.sep not in src and (RIGS_DIR / src).is_file()):
        return cfg.name
    return src


def fix_command(cfg: Any, backend: str, port: str | None = None) -> str:
    """The command that makes a calibration for ``backend`` (a sim calibration serves the
    emulator too)."""
    rig = _rig_arg(cfg)
    if is_simulated(backend):
        return f"labrig calibrate --rig {rig} --yes"
    if takes(backend, "port"):
        return f"labrig calibrate --rig {rig} --backend {backend} --port {port or 'PATH'}"
    return f"labrig calibrate --rig {rig} --backend {backend}"


def _created(cal: dict) -> _dt.datetime:
    return aware(cal["created"])


def _age_days(cal: dict, now: _dt.datetime) -> float:
    return (now - _created(cal)).total_seconds() / 86400.0


def unusable(cal: dict, backend: str, *, device: dict | None = None,
             fitted: bool = True) -> str | None:
    """Why calibration ``cal`` (a ``check``-ed mapping) may not be used on ``backend`` (None: it
    may).

    A calibration of the simulated rig (made on ``sim`` or ``emulator``) never arms hardware, nor
    the reverse: its constants are the simulation's, whatever the rig's name. One made on hardware
    serves its backend only (``serial``, ``can``: another DAQ measures other offsets), on the same
    kind of device (``device``: the INFO of the device the slew will drive; None: not known, not
    checked; a file without a device was made on hardware). On hardware (``fitted``) c_p and c_s
    must have been fitted, not left at the rig file's nominal values (a ``--sensor zero`` run)."""
    p, made_on = cal.get("file", "<calibration>"), cal["backend"]
    if is_simulated(made_on) != is_simulated(backend):
        return (f"{p} was made on {'the simulated rig' if is_simulated(made_on) else 'hardware'} "
                f"(backend {made_on!r}), not {backend!r}")
    if is_simulated(backend):
        return None
    if made_on != backend:
        # Another DAQ's converters: the offsets, and the volts c_p and c_s were fitted to, are its.
        return f"{p} was made through backend {made_on!r}, not {backend!r}"
    if device is not None:
        made = bool((cal.get("device") or {}).get("emulated", False))
        if made != bool(device.get("emulated")):
            now = "an emulator" if device.get("emulated") else "hardware"
            return (f"{p} was made on {'an emulated device' if made else 'hardware'}, the device "
                    f"now attached is {now} ({clip(str(device.get('name')), 40)})")
    if fitted:
        sources = cal["result"].get("sources") or {}
        missing = [k for k in FITTED if sources.get(k, "nominal") == "nominal"]
        if missing:
            return f"{p} did not fit {' and '.join(missing)} (nominal in its result.sources)"
    return None


def _shown(items: list[str]) -> str:
    """The first MAX_SKIPPED_SHOWN items (each at most 200 characters), and how many more."""
    out = [clip(i, 200) for i in items[:MAX_SKIPPED_SHOWN]]
    if len(items) > MAX_SKIPPED_SHOWN:
        out.append(f"{len(items) - MAX_SKIPPED_SHOWN} more")
    return "; ".join(out)


def _raw_claim(path: Path, cfg: Any) -> tuple[bool, _dt.datetime | None]:
    """Whether an invalid file is (as far as can be told) a calibration of this rig, and its
    ``created`` if it can be read: its ``rig`` if it has one, else its name (a hint for the
    warning only — a name never makes a file valid or chooses one)."""
    from calibration import results

    try:
        data = results.read(path, parse=parse)
    except (results.CalibrationFileError, ValueError):
        return path.name.startswith(results.safe_stem(cfg.name) + "-"), None
    rig = data.get("rig")
    if isinstance(rig, str):
        if rig != cfg.name:
            return False, None
    elif not path.name.startswith(results.safe_stem(cfg.name) + "-"):
        return False, None
    try:
        return True, aware(str(plain(data.get("created"))))
    except (ValueError, TypeError):
        return True, None


def newest_valid(cfg: Any, backend: str, directory: str | Path | None = None,
                 now: _dt.datetime | None = None, *, device: dict | None = None,
                 port: str | None = None, fitted: bool = True) -> tuple[dict | None, str | None]:
    """The newest (by its validated ``created``) valid, fresh calibration of the rig that may be
    used on ``backend`` (:func:`unusable`) over :func:`calibration_dirs`, or (None, why not).

    Every ``*.yaml`` file there is read; files of other rigs are passed over. Invalid or unusable
    files of this rig newer than the one chosen (or whose date cannot be read) are named in the
    note. A calibration older than ``calibration.max_age_days`` is stale: None with a warning (the
    loop then uses the nominal constants on the simulated rig and refuses to arm on hardware).
    Every note without a calibration names the command that makes one (``port``: the serial
    port's)."""
    from calibration import results

    dirs = calibration_dirs(cfg, directory)
    now = utc_now(now)
    found: list[dict] = []
    # (created if readable, why) of this rig's invalid files
    broken: list[tuple[_dt.datetime | None, str]] = []
    for d in dirs:
        for p in results.listing(d):
            try:
                found.append(load_calibration(p, cfg, now))
            except BadInput as exc:
                ours, created = _raw_claim(p, cfg)
                if ours:
                    broken.append((created, str(exc)))
    found.sort(key=lambda c: (_created(c), c["file"]), reverse=True)
    skipped: list[str] = []
    for cal in found:
        why = unusable(cal, backend, device=device, fitted=fitted)
        if why is not None:
            skipped.append(why)
            continue
        chosen = _created(cal)
        skipped += [w for t, w in broken if t is None or t >= chosen]
        age = _age_days(cal, now)
        if age > cfg.calibration.max_age_days:
            return None, one_line(f"calibration {cal['file']} is stale ({age:.1f} days old; "
                                  f"calibration.max_age_days is {cfg.calibration.max_age_days:g})"
                                  + _nominal_note(cfg, backend, port))
        return cal, (one_line(f"newer calibration files are invalid or not for {backend!r}; "
                              f"skipped: {_shown(skipped)}") if skipped else None)
    skipped += [w for _, w in broken]
    where = " or ".join(f"{clip(str(d), 100)}/" for d in dirs)
    why = f"no valid calibration of {clip(cfg.name, 60)} in {where}"
    if skipped:
        why += f" (skipped: {_shown(skipped)})"
    return None, one_line(why + _nominal_note(cfg, backend, port))


def _nominal_note(cfg: Any, backend: str, port: str | None = None) -> str:
    if is_simulated(backend):
        return (f"; using the rig file's nominal constants (simulated rig): "
                f"`{fix_command(cfg, backend)}` calibrates it")
    return f"; run `{fix_command(cfg, backend, port)}` before arming hardware"


def slew_calibration(rig: Any, file: str | Path | None = None, port: str | None = None,
                     now: _dt.datetime | None = None) -> tuple[dict | None, str | None]:
    """The calibration ``labrig slew`` arms with, and the note to show (why there is none, files
    skipped): ``file`` (``--calibration``) if given — BadInput (one line) if it is not valid for
    this rig, its backend and its device, or stale — else :func:`newest_valid`. On the serial
    backend the device is asked who it is first (``Rig.identify``: nothing armed, nothing
    recorded): a port where nothing answers is BadInput, a device serving another rig (or not
    what the rig file says) is ``link_protocol``, exit 2."""
    cfg, backend = rig.cfg, rig.backend
    device = None
    if not is_simulated(backend):     # a device: asked which rig it serves, and its kind
        try:
            device = device_record(rig.identify())
        except LinkProtocol as exc:
            raise BadInput(f"link_protocol: {exc} (never armed)") from None
    if file is None:
        return newest_valid(cfg, backend, now=now, device=device, port=port)
    now = utc_now(now)
    cal = load_calibration(file, cfg, now)
    why = unusable(cal, backend, device=device)
    if why is None:
        age = _age_days(cal, now)
        if age > cfg.calibration.max_age_days:
            why = (f"is stale ({age:.1f} days old; calibration.max_age_days is "
                   f"{cfg.calibration.max_age_days:g})")
    if why is not None:
        why = why.removeprefix(str(file) + " ")
        raise BadInput(one_line(f"labrig slew: --calibration {file}: {why}; "
                                f"`{fix_command(cfg, backend, port)}` makes one"))
    return cal, None
