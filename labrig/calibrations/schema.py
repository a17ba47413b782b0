"""What a valid calibration file holds: its schema and the bounds of a calibration of a rig.

* :func:`check` validates a file's mapping against the rig (labrig.config.schema, then every field
  against what a calibration of this rig can be): BadInput, one line naming the file, the key and
  the value. The mapping it returns is what everything else reads — the lookup, ``unusable``,
  ``apply_calibration``, the display — so a key a file leaves out means the same everywhere
  (``backend`` is required: a file without it is invalid, never taken for hardware's nor the sim's).
* What a calibration of a rig can be (:func:`implausible`, the bounds below): c_p and each c_s
  within a factor ``CONSTANT_FACTOR`` of the rig file's nominal values, their standard errors at
  most ``MAX_RELATIVE_SE`` of them, the offsets and the pot's e_0 within ``MAX_OFFSET_FRACTION`` of
  the converter's range, the noise within ``MAX_NOISE_FRACTION`` of it, every number finite; the
  ``format`` one this software writes, ``date`` the day of ``created``, ``created`` not in the
  future, ``rig`` this rig's (and the recorded device's rig too). Universal, not per rig: they say
  whether a file is a calibration of this rig at all; how good a fit must be is the rig file's
  ``calibration:`` section (the procedures' residual limits).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from typing import Any

from labrig.backends.registry import is_simulated, names
from labrig.config.schema import build, spec
from labrig.errors import BadInput, ConfigError, clip, show

FORMAT = 1                   # the calibration-file format this software writes and reads
FITTED = ("c_p", "c_s")      # what a hardware calibration must have fitted (not nominal) to arm
SOURCE_KEYS = ("c_p", "c_s", "offsets_v")
LINE_CHARS = 1000            # one error or warning line at most (its parts are bounded too)

# What a calibration of a rig can be (module docstring). The simulated rigs' true constants are
# 2-5 % from nominal, their offsets ~0.03 V and noise ~1 mV on a ±10-V converter: these leave a
# wide margin for real hardware and none for a file that is not a calibration of this rig.
CONSTANT_FACTOR = 1.25       # c_p, c_s within [nominal / 1.25, nominal · 1.25]
MAX_RELATIVE_SE = 0.05       # a standard error above 5 % of its constant is no fit (fits: ~0.1 %)
MAX_OFFSET_FRACTION = 0.1    # |offset|, |e_0| at most 10 % of the converter's range (1 V of ±10 V)
MAX_NOISE_FRACTION = 0.01    # noise σ and the offsets' standard errors at most 1 % of the range
FUTURE_SLACK_S = 300.0       # `created` may be this far ahead of the clock (clocks of two machines)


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
    sources: dict = spec({}, doc="where each constant came from: this run, an earlier file, "
                                 "nominal")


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
    backend: str = spec(choices=names(),
                        doc="what it was made on; required (no default: see the module)")
    software: dict = spec({})
    method: dict = spec({})
    result: CalResult = spec()
    device: CalDevice | None = spec(None, doc="the device it was made over (a link backend)")
    zero: dict | None = spec(None)
    angle: dict | None = spec(None)
    # strain: a list of per-gauge mappings, checked by _check_audit (the schema has no list[dict])

    def validate(self, src: str, prefix: str) -> None:
        if self.format != FORMAT:
            raise ConfigError(src, "format",
                              f"is not a calibration-file format this labrig reads ({FORMAT})",
                              self.format)
        try:
            day = _dt.date.fromisoformat(self.date)
        except ValueError:
            raise ConfigError(src, "date", "must be an ISO date (YYYY-MM-DD)", self.date) from None
        try:
            created = _dt.datetime.fromisoformat(self.created)
        except ValueError:
            raise ConfigError(src, "created", "must be an ISO date and time",
                              self.created) from None
        if created.date() != day:
            raise ConfigError(src, "date", f"must be the day of created ({clip(self.created, 40)})",
                              self.date)


def one_line(text: str) -> str:
    return clip(text, LINE_CHARS)


def plain(value: Any) -> Any:
    """A YAML timestamp as the ISO string the schema reads (a hand-edited file may leave dates
    unquoted; the strict parser keeps them strings anyway)."""
    return value.isoformat() if isinstance(value, (_dt.date, _dt.datetime)) else value


def aware(created: str | _dt.datetime) -> _dt.datetime:
    """A time with its zone (a file's ``created`` without one is UTC, as labrig writes it)."""
    t = created if isinstance(created, _dt.datetime) else _dt.datetime.fromisoformat(created)
    return t if t.tzinfo is not None else t.replace(tzinfo=_dt.timezone.utc)


def utc_now(now: _dt.datetime | None) -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc) if now is None else aware(now)


def implausible(r: CalResult, cfg: Any) -> tuple[str, object, str] | None:
    """(key, value, what it must be) of the first constant of ``r`` that a calibration of rig
    ``cfg`` cannot have (the module's bounds), or None."""
    chain, name = cfg.signal_chain, clip(cfg.name, 60)
    f = CONSTANT_FACTOR
    span = chain.adc_range
    nominal = [("result.c_p", r.c_p, chain.c_p)] + [
        (f"result.c_s[{i}]", c, n) for i, (c, n) in enumerate(zip(r.c_s, chain.c_s))]
    for key, value, nom in nominal:
        if not nom / f <= value <= nom * f:
            return key, value, (f"must be within a factor {f:g} of the rig file's {nom:g} "
                                f"(a calibration of {name})")
    ses = [("result.c_p_se", r.c_p_se, r.c_p)] + [
        (f"result.c_s_se[{i}]", s, c) for i, (s, c) in enumerate(zip(r.c_s_se, r.c_s))]
    for key, se, value in ses:
        if se > MAX_RELATIVE_SE * value:
            return key, se, (f"must be at most {MAX_RELATIVE_SE:.0%} of its constant {value:g} "
                             "(a fit)")
    volts = [("result.pot_e0_v", r.pot_e0_v)] + [(f"result.offsets_v[{i}]", o)
                                                 for i, o in enumerate(r.offsets_v)]
    for key, v in volts:
        if abs(v) > MAX_OFFSET_FRACTION * span:
            return key, v, (f"must be within ±{MAX_OFFSET_FRACTION * span:g} V "
                            f"({MAX_OFFSET_FRACTION:.0%} of the converter's range: an offset of "
                            f"{name})")
    noise = ([(f"result.noise_v[{i}]", v) for i, v in enumerate(r.noise_v)] +
             [(f"result.offsets_se_v[{i}]", v) for i, v in enumerate(r.offsets_se_v)])
    for key, v in noise:
        if v > MAX_NOISE_FRACTION * span:
            return key, v, (f"must be at most {MAX_NOISE_FRACTION * span:g} V "
                            f"({MAX_NOISE_FRACTION:.0%} of the converter's range: a working "
                            "channel)")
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
    raw = {k: plain(v) for k, v in data.items()}
    strain = raw.pop("strain", None)
    raw.pop("file", None)
    f = build(CalFile, raw, "", src)
    if f.rig != cfg.name:
        raise BadInput(one_line(f"{src}: is a calibration of rig {show(f.rig, 60)}, "
                                f"not of {show(cfg.name, 60)}"))
    if f.device is not None:
        if f.device.rig != f.rig:
            raise ConfigError(src, "device.rig", f"must be the file's rig ({show(f.rig, 60)})",
                              f.device.rig)
        if is_simulated(f.backend) and not f.device.emulated:
            raise ConfigError(src, "device.emulated",
                              f"must be true for a calibration made on {f.backend!r} "
                              "(the simulated rig)", f.device.emulated)
    now = utc_now(now)
    created = aware(f.created)
    if (created - now).total_seconds() > FUTURE_SLACK_S:
        shown = now.replace(microsecond=0).isoformat()
        raise ConfigError(src, "created", f"is in the future (now {shown})", f.created)
    n_g = cfg.n_gauges
    r = f.result
    for key, want in (("c_s", n_g), ("offsets_v", 1 + n_g)):
        if len(getattr(r, key)) != want:
            what = ("one entry per gauge" if key == "c_s" else
                    f"{want} entries (pot, then each gauge)")
            raise ConfigError(src, f"result.{key}", f"must have {what} ({want})", getattr(r, key))
    for key, want in (("c_s_se", n_g), ("offsets_se_v", 1 + n_g), ("noise_v", 1 + n_g)):
        if len(getattr(r, key)) not in (0, want):
            raise ConfigError(src, f"result.{key}", f"must have {want} entries (or none)",
                              getattr(r, key))
    for k, v in r.sources.items():
        if k not in SOURCE_KEYS:
            raise ConfigError(src, f"result.sources.{clip(str(k), 40)}",
                              f"is not a known key (known: {', '.join(SOURCE_KEYS)})",
                              show_value=False)
        if not isinstance(v, str) or not v.isprintable() or len(v) > 1000:  # --show's table
            raise ConfigError(src, f"result.sources.{k}",
                              "must be one line of text (at most 1000 characters)", v)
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
               result={k: _copy(v) for k, v in dataclasses.asdict(r).items() if k in present})
    if f.device is None:
        out.pop("device", None)
    return out


def _copy(value: Any) -> Any:
    """A list or a mapping copied (one level), anything else as it is."""
    if isinstance(value, list):
        return list(value)
    return dict(value) if isinstance(value, dict) else value


def device_record(info: Any) -> dict | None:
    """A device's INFO as a calibration file records it (None: no device, the in-process sim)."""
    if info is None:
        return None
    return {"name": info.name, "rig": info.rig, "emulated": bool(info.emulated),
            "protocol": info.version}
