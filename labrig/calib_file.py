"""Calibration files: what a valid one holds, which one is in force, and putting it into a rig.

* :func:`check` validates a file's mapping against the rig (labrig.schema, then every field
  against what a calibration of this rig can be): BadInput, one line naming the file, the key and
  the value. The mapping it returns is what everything else reads — the lookup, :func:`unusable`,
  :func:`apply_calibration`, the display — so a key a file leaves out means the same everywhere
  (``backend`` is required: a file without it is invalid, never taken for hardware's nor the sim's).
* What a calibration of a rig can be (:func:`implausible`, the bounds below): c_p and each c_s
  within a factor ``CONSTANT_FACTOR`` of the rig file's nominal values, their standard errors at
  most ``MAX_RELATIVE_SE`` of them, the offsets and the pot's e_0 within ``MAX_OFFSET_FRACTION`` of
  the converter's range, the noise within ``MAX_NOISE_FRACTION`` of it, every number finite; the
  ``format`` one this software writes, ``date`` the day of ``created``, ``created`` not in the
  future, ``rig`` this rig's (and the recorded device's rig too). Universal, not per rig: they say
  whether a file is a calibration of this rig at all; how good a fit must be is the rig file's
  ``calibration:`` section (the procedures' residual limits).
* Which is in force (:func:`newest_valid`): every ``*.yaml`` of the directories
  (:func:`calibration_dirs`) is read and checked; the newest by its validated ``created`` that may
  be used on the backend wins — never by a file's name or mtime. Files of other rigs are passed
  over in silence; invalid or unusable files of this rig newer than the one chosen are named in
  the note (the slew warns with it: text, ``--json`` ``warnings`` and the run's events).
* Which may arm what (:func:`unusable`): a calibration of the simulated rig (made on ``sim`` or
  ``emulator``) serves only the simulated backends; one made over the serial link (``serial``)
  serves only ``serial``, and only the same kind of device (an emulated device's arms an emulated
  device, hardware's arms hardware: the device says which in its INFO; a file that records no
  device was made on hardware); on hardware c_p and c_s must have been fitted (not the rig file's
  nominal values).
* Files are read by ``calibration.results.read`` through the strict YAML parser
  (``labrig.safe_yaml``: duplicate keys, alias bombs, deep nesting refused).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.faults import LinkProtocol
from labrig.errors import BadInput, ConfigError, clip, show
from labrig.rig import BACKENDS, SIMULATED
from labrig.schema import build, spec

FORMAT = 1                   # the calibration-file format this software writes and reads
FITTED = ("c_p", "c_s")      # what a hardware calibration must have fitted (not nominal) to arm
SOURCE_KEYS = ("c_p", "c_s", "offsets_v")
MAX_SKIPPED_SHOWN = 2        # skipped files named in a lookup's message (the rest counted)
LINE_CHARS = 1000            # one error or warning line at most (its parts are bounded on their own)

# What a calibration of a rig can be (module docstring). The simulated rigs' true constants are 2-5 %
# from nominal, their offsets ~0.03 V and noise ~1 mV on a ±10-V converter: these leave a wide
# margin for real hardware and none for a file that is not a calibration of this rig.
CONSTANT_FACTOR = 1.25       # c_p, c_s within [nominal / 1.25, nominal · 1.25]
MAX_RELATIVE_SE = 0.05       # a standard error above 5 % of its constant is no fit (they are ~0.1 %)
MAX_OFFSET_FRACTION = 0.1    # |offset|, |e_0| at most 10 % of the converter's range (1 V of ±10 V)
MAX_NOISE_FRACTION = 0.01    # noise σ and the offsets' standard errors at most 1 % of the range
FUTURE_SLACK_S = 300.0       # `created` may be this far ahead of the clock (clocks of two machines)


# ---- the calibration file's schema -------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class CalResult:
    """The constants in force. c_p in machine units per rad (as ``signal_chain.c_p``), c_s in V per
    strain at the bridge, offsets in V at the converter (pot, then the gauges)."""

    c_p: float = spec(check="positive")
    c_p_se: float = spec(0.0, check="nonneg")
    pot_e0_v: float = spec(0.0, doc="pot-fit intercept: converter volts at θ = 0")
    c_s: list[float] = spec(check="positive", min_len=1)
    c_s_se: list[float] = spec([], check="nonneg")
    offsets_v: list[float] = spec(min_len=2)
    offsets_se_v: list[float] = spec([], check="nonneg")
    noise_v: list[float] = spec([], check="nonneg")
    sources: dict = spec({}, doc="where each constant came from: this run, an earlier file, nominal")


@dataclass(frozen=True, kw_only=True)
class CalDevice:
    """The device a calibration was made over (a link backend), as its INFO said."""

    name: str = spec()
    rig: str = spec()
    emulated: bool = spec()
    protocol: int = spec(0, check="nonneg")


@dataclass(frozen=True, kw_only=True)
class CalFile:
    format: int = spec(check="positive")
    rig: str = spec()
    date: str = spec()
    created: str = spec()
    backend: str = spec(choices=BACKENDS, doc="what it was made on; required (no default: see the module)")
    software: dict = spec({})
    method: dict = spec({})
    result: CalResult = spec()
    device: CalDevice | None = spec(None, doc="the device it was made over (a link backend)")
    zero: dict | None = spec(None)
    angle: dict | None = spec(None)
    # strain: a list of per-gauge mappings, checked by _check_audit (the schema has no list[dict])

    def validate(self, src: str, prefix: str) -> None:
        if self.format != FORMAT:
            raise ConfigError(src, "format", f"is not a calibration-file format this labrig reads ({FORMAT})",
                              self.format)
        try:
            day = _dt.date.fromisoformat(self.date)
        except ValueError:
            raise ConfigError(src, "date", "must be an ISO date (YYYY-MM-DD)", self.date) from None
        try:
            created = _dt.datetime.fromisoformat(self.created)
        except ValueError:
            raise ConfigError(src, "created", "must be an ISO date and time", self.created) from None
        if created.date() != day:
            raise ConfigError(src, "date", f"must be the day of created ({clip(self.created, 40)})", self.date)


def _clip(text: str) -> str:
    return clip(text, LINE_CHARS)


def _plain(value: Any) -> Any:
    """A YAML timestamp as the ISO string the schema reads (a hand-edited file may leave dates
    unquoted; the strict parser keeps them strings anyway)."""
    return value.isoformat() if isinstance(value, (_dt.date, _dt.datetime)) else value


def _aware(created: str | _dt.datetime) -> _dt.datetime:
    """A time with its zone (a file's ``created`` without one is UTC, as labrig writes it)."""
    t = created if isinstance(created, _dt.datetime) else _dt.datetime.fromisoformat(created)
    return t if t.tzinfo is not None else t.replace(tzinfo=_dt.timezone.utc)


def _now(now: _dt.datetime | None) -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc) if now is None else _aware(now)


def implausible(r: CalResult, cfg: Any) -> tuple[str, object, str] | None:
    """(key, value, what it must be) of the first constant of ``r`` that a calibration of rig
    ``cfg`` cannot have (the module's bounds), or None."""
    chain, name = cfg.signal_chain, clip(cfg.name, 60)
    f = CONSTANT_FACTOR
    span = chain.adc_range
    nominal = [("result.c_p", r.c_p, chain.c_p)] + [(f"result.c_s[{i}]", c, n)
                                                    for i, (c, n) in enumerate(zip(r.c_s, chain.c_s))]
    for key, value, nom in nominal:
        if not nom / f <= value <= nom * f:
            return key, value, f"must be within a factor {f:g} of the rig file's {nom:g} (a calibration of {name})"
    ses = [("result.c_p_se", r.c_p_se, r.c_p)] + [(f"result.c_s_se[{i}]", s, c)
                                                   for i, (s, c) in enumerate(zip(r.c_s_se, r.c_s))]
    for key, se, value in ses:
        if se > MAX_RELATIVE_SE * value:
            return key, se, f"must be at most {MAX_RELATIVE_SE:.0%} of its constant {value:g} (a fit)"
    volts = [("result.pot_e0_v", r.pot_e0_v)] + [(f"result.offsets_v[{i}]", o) for i, o in enumerate(r.offsets_v)]
    for key, v in volts:
        if abs(v) > MAX_OFFSET_FRACTION * span:
            return key, v, (f"must be within ±{MAX_OFFSET_FRACTION * span:g} V ({MAX_OFFSET_FRACTION:.0%} of the "
                            f"converter's range: an offset of {name})")
    noise = ([(f"result.noise_v[{i}]", v) for i, v in enumerate(r.noise_v)] +
             [(f"result.offsets_se_v[{i}]", v) for i, v in enumerate(r.offsets_se_v)])
    for key, v in noise:
        if v > MAX_NOISE_FRACTION * span:
            return key, v, (f"must be at most {MAX_NOISE_FRACTION * span:g} V ({MAX_NOISE_FRACTION:.0%} of the "
                            "converter's range: a working channel)")
    return None


def _check_audit(strain: Any, angle: dict | None, src: str, n_g: int) -> None:
    """The audit sections' values that the display reads (the rest is free-form provenance)."""
    if strain is not None:
        if not (isinstance(strain, list) and all(isinstance(s, dict) for s in strain)):
            raise ConfigError(src, "strain", "must be a list of per-gauge mappings", strain)
        if len(strain) != n_g:
            raise ConfigError(src, "strain", f"must have one entry per gauge ({n_g})", strain)
        for i, s in enumerate(strain):
            _finite(s.get("spec_diff_percent"), f"strain[{i}].spec_diff_percent", src)
    if angle is not None:
        for key in ("hysteresis_rad", "max_residual_rad", "nonlinearity_percent"):
            _finite(angle.get(key), f"angle.{key}", src)
        detected = angle.get("hysteresis_detected")
        if not isinstance(detected, bool):
            raise ConfigError(src, "angle.hysteresis_detected", "must be true or false", detected)


def _finite(value: Any, key: str, src: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(src, key, "must be a finite number", value)


def check(data: dict, src: str, cfg: Any, now: _dt.datetime | None = None) -> dict:
    """``data`` (a calibration file's mapping) validated against rig ``cfg`` at time ``now``
    (default: the clock): the mapping that every reader uses, its ``backend``, ``device``,
    ``created``, ``date`` and ``result`` replaced by their validated values. BadInput, one line."""
    raw = {k: _plain(v) for k, v in data.items()}
    strain = raw.pop("strain", None)
    raw.pop("file", None)
    f = build(CalFile, raw, "", src)
    if f.rig != cfg.name:
        raise BadInput(_clip(f"{src}: is a calibration of rig {show(f.rig, 60)}, not of {show(cfg.name, 60)}"))
    if f.device is not None:
        if f.device.rig != f.rig:
            raise ConfigError(src, "device.rig", f"must be the file's rig ({show(f.rig, 60)})", f.device.rig)
        if f.backend in SIMULATED and not f.device.emulated:
            raise ConfigError(src, "device.emulated", f"must be true for a calibration made on {f.backend!r} "
                              "(the simulated rig)", f.device.emulated)
    now = _now(now)
    created = _aware(f.created)
    if (created - now).total_seconds() > FUTURE_SLACK_S:
        raise ConfigError(src, "created", f"is in the future (now {now.replace(microsecond=0).isoformat()})",
                          f.created)
    n_g = cfg.n_gauges
    r = f.result
    for key, want in (("c_s", n_g), ("offsets_v", 1 + n_g)):
        if len(getattr(r, key)) != want:
            what = "one entry per gauge" if key == "c_s" else f"{want} entries (pot, then each gauge)"
            raise ConfigError(src, f"result.{key}", f"must have {what} ({want})", getattr(r, key))
    for key, want in (("c_s_se", n_g), ("offsets_se_v", 1 + n_g), ("noise_v", 1 + n_g)):
        if len(getattr(r, key)) not in (0, want):
            raise ConfigError(src, f"result.{key}", f"must have {want} entries (or none)", getattr(r, key))
    for k, v in r.sources.items():
        if k not in SOURCE_KEYS:
            raise ConfigError(src, f"result.sources.{clip(str(k), 40)}", f"is not a known key (known: "
                              f"{', '.join(SOURCE_KEYS)})", show_value=False)
        if not isinstance(v, str) or not v.isprintable() or len(v) > 1000:   # shown in --show's table
            raise ConfigError(src, f"result.sources.{k}", "must be one line of text (at most 1000 characters)", v)
    bad = implausible(r, cfg)
    if bad is not None:
        key, value, why = bad
        raise ConfigError(src, key, why, value)
    _check_audit(strain, raw.get("angle"), src, n_g)
    out = dict(data)
    out.pop("file", None)
    present = data["result"]
    out.update(format=f.format, rig=f.rig, date=f.date, created=f.created, backend=f.backend,
               device=None if f.device is None else dataclasses.asdict(f.device),
               result={k: (list(v) if isinstance(v, list) else (dict(v) if isinstance(v, dict) else v))
                       for k, v in dataclasses.asdict(r).items() if k in present})
    if f.device is None:
        out.pop("device", None)
    return out


def _parse(text: str, src: str) -> Any:
    from labrig import safe_yaml

    return safe_yaml.parse(text, src)


def _read(path: Path) -> dict:
    from calibration import results

    try:
        return results.read(path, parse=_parse)
    except results.CalibrationFileError as exc:
        raise BadInput(_clip(str(exc))) from None


def load_calibration(path: str | Path, cfg: Any, now: _dt.datetime | None = None) -> dict:
    """A calibration file, validated against the rig (:func:`check`, at ``now``); BadInput (one
    line) if missing, not a regular file, corrupt, another rig's or not what a calibration of this
    rig can be. The mapping has ``file`` added."""
    out = check(_read(Path(path)), str(path), cfg, now)
    out["file"] = str(path)
    return out


# ---- where calibrations live -------------------------------------------------------------------

def user_data_dir() -> Path:
    """The per-user data directory: ``$LABRIG_DATA_DIR``, else ``$XDG_DATA_HOME/labrig`` (an absolute
    path, as the XDG spec requires), else ``~/.local/share/labrig``."""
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
    ``calibration.directory`` (relative to the working directory) and :func:`user_calibration_dir`."""
    if directory is not None:
        return [Path(directory)]
    dirs = [Path(cfg.calibration.directory)]
    try:
        user = user_calibration_dir()
        same = user.resolve() == dirs[0].resolve()
    except (RuntimeError, OSError):      # no home directory to be found, a loop of links: the rig file's only
        return dirs
    if not same:
        dirs.append(user)
    return dirs


def _rig_arg(cfg: Any) -> str:
    """What ``--rig`` takes for this rig: its name if it is a shipped rig, else its file."""
    from labrig.config import RIGS_DIR

    src = str(getattr(cfg, "source", "") or "")
    if not src or src.startswith("<") or (os.sep not in src and (RIGS_DIR / src).is_file()):
        return cfg.name
    return src


def fix_command(cfg: Any, backend: str, port: str | None = None) -> str:
    """The command that makes a calibration for ``backend`` (a sim calibration serves the emulator too)."""
    rig = _rig_arg(cfg)
    if backend in SIMULATED:
        return f"labrig calibrate --rig {rig} --yes"
    if backend == "serial":
        return f"labrig calibrate --rig {rig} --backend serial --port {port or 'PATH'}"
    return f"labrig calibrate --rig {rig} --backend {backend}"


def device_record(info: Any) -> dict | None:
    """A device's INFO as a calibration file records it (None: no device, the in-process sim)."""
    if info is None:
        return None
    return {"name": info.name, "rig": info.rig, "emulated": bool(info.emulated), "protocol": info.version}


# ---- which one is in force -----------------------------------------------------------------------

def _created(cal: dict) -> _dt.datetime:
    return _aware(cal["created"])


def _age_days(cal: dict, now: _dt.datetime) -> float:
    return (now - _created(cal)).total_seconds() / 86400.0


def unusable(cal: dict, backend: str, *, device: dict | None = None, fitted: bool = True) -> str | None:
    """Why calibration ``cal`` (a :func:`check`-ed mapping) may not be used on ``backend`` (None: it may).

    A calibration of the simulated rig (made on ``sim`` or ``emulator``) never arms hardware, nor
    the reverse: its constants are the simulation's, whatever the rig's name. One made over the
    serial link serves ``serial`` only, on the same kind of device (``device``: the INFO of the
    device the slew will drive; None: not known, not checked; a file without a device was made on
    hardware). On hardware (``fitted``) c_p and c_s must have been fitted, not left at the rig
    file's nominal values (a ``--sensor zero`` run)."""
    p, made_on = cal.get("file", "<calibration>"), cal["backend"]
    if (made_on in SIMULATED) != (backend in SIMULATED):
        return (f"{p} was made on {'the simulated rig' if made_on in SIMULATED else 'hardware'} "
                f"(backend {made_on!r}), not {backend!r}")
    if backend in SIMULATED:
        return None
    if device is not None:
        made = bool((cal.get("device") or {}).get("emulated", False))
        if made != bool(device.get("emulated")):
            return (f"{p} was made on {'an emulated device' if made else 'hardware'}, the device now attached is "
                    f"{'an emulator' if device.get('emulated') else 'hardware'} ({clip(str(device.get('name')), 40)})")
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
        data = results.read(path, parse=_parse)
    except (results.CalibrationFileError, ValueError):
        return path.name.startswith(results.safe_stem(cfg.name) + "-"), None
    rig = data.get("rig")
    if isinstance(rig, str):
        if rig != cfg.name:
            return False, None
    elif not path.name.startswith(results.safe_stem(cfg.name) + "-"):
        return False, None
    try:
        return True, _aware(str(_plain(data.get("created"))))
    except (ValueError, TypeError):
        return True, None


def newest_valid(cfg: Any, backend: str, directory: str | Path | None = None,
                 now: _dt.datetime | None = None, *, device: dict | None = None, port: str | None = None,
                 fitted: bool = True) -> tuple[dict | None, str | None]:
    """The newest (by its validated ``created``) valid, fresh calibration of the rig that may be
    used on ``backend`` (:func:`unusable`) over :func:`calibration_dirs`, or (None, why not).

    Every ``*.yaml`` file there is read; files of other rigs are passed over. Invalid or unusable
    files of this rig newer than the one chosen (or whose date cannot be read) are named in the
    note. A calibration older than ``calibration.max_age_days`` is stale: None with a warning (the
    loop then uses the nominal constants on the simulated rig and refuses to arm on hardware).
    Every note without a calibration names the command that makes one (``port``: the serial port's)."""
    from calibration import results

    dirs = calibration_dirs(cfg, directory)
    now = _now(now)
    found: list[dict] = []
    broken: list[tuple[_dt.datetime | None, str]] = []     # (created if readable, why) of this rig's invalid files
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
            return None, _clip(f"calibration {cal['file']} is stale ({age:.1f} days old; calibration.max_age_days "
                               f"is {cfg.calibration.max_age_days:g})" + _nominal_note(cfg, backend, port))
        return cal, (_clip(f"newer calibration files are invalid or not for {backend!r}; skipped: {_shown(skipped)}")
                     if skipped else None)
    skipped += [w for _, w in broken]
    why = f"no valid calibration of {clip(cfg.name, 60)} in {' or '.join(f'{clip(str(d), 100)}/' for d in dirs)}"
    if skipped:
        why += f" (skipped: {_shown(skipped)})"
    return None, _clip(why + _nominal_note(cfg, backend, port))


def _nominal_note(cfg: Any, backend: str, port: str | None = None) -> str:
    if backend in SIMULATED:
        return (f"; using the rig file's nominal constants (simulated rig): `{fix_command(cfg, backend)}` "
                "calibrates it")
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
    if backend == "serial":
        try:
            device = device_record(rig.identify())
        except LinkProtocol as exc:
            raise BadInput(f"link_protocol: {exc} (never armed)") from None
    if file is None:
        return newest_valid(cfg, backend, now=now, device=device, port=port)
    now = _now(now)
    cal = load_calibration(file, cfg, now)
    why = unusable(cal, backend, device=device)
    if why is None:
        age = _age_days(cal, now)
        if age > cfg.calibration.max_age_days:
            why = f"is stale ({age:.1f} days old; calibration.max_age_days is {cfg.calibration.max_age_days:g})"
    if why is not None:
        raise BadInput(_clip(f"labrig slew: --calibration {file}: {why.removeprefix(str(file) + ' ')}; "
                             f"`{fix_command(cfg, backend, port)}` makes one"))
    return cal, None


def apply_calibration(rig: Any, cal: dict) -> None:
    """Put a calibration (a :func:`check`-ed mapping, as :func:`load_calibration` returns) into the
    rig's pot and gauges: c_p and the pot's zero (the fit's e_0), c_s and the zero offset of each gauge."""
    r = cal["result"]
    chain = rig.cfg.signal_chain
    c_s, offsets = list(r["c_s"]), list(r["offsets_v"])
    if len(c_s) != len(rig.gauges) or len(offsets) != 1 + len(rig.gauges):
        raise BadInput(f"calibration {cal.get('file', '')}: does not match the rig's {len(rig.gauges)} gauges")
    from drivers.sensors import PotBridge

    pot = rig.pot
    pot_zero = float(r.get("pot_e0_v", offsets[0]))
    rig.pot = PotBridge.from_adc_cp(channel=dataclasses.replace(pot.channel, offset_v=pot_zero),
                                    c_p=float(r["c_p"]) * chain.machine_unit, theta_null=pot.theta_null,
                                    rail_fraction=pot.rail_fraction)
    rig.gauges = [dataclasses.replace(g, c_s=float(c), channel=dataclasses.replace(g.channel, offset_v=float(o)))
                  for g, c, o in zip(rig.gauges, c_s, offsets[1:])]
