"""A small validator that turns parsed YAML into frozen dataclasses, one clear error per problem.

Why not a schema library: the errors must name file, dotted key and value in one line
(``steel-beam.yaml: motor.R_a must be > 0, got -3.7``), and the checks are physical
(positive, finite, within the beam), which is a few lines here.

A field declares its check in ``metadata``: ``{"check": "positive" | "nonneg" | "finite" |
"fraction", "choices": (...), "min_len": N}``, and its bounds: ``lo``/``hi`` for a number (or each
number of a list), ``max_len`` for a list or a string. Every size and count has a bound, stated in
the message that refuses it (``model.n_modes must be within [1, 30], got 2000``): a rig file's
numbers decide array sizes, loop lengths and the conditioning of the design, and an unbounded one
is a hang, an exhausted memory or a traceback instead of one line. Strings are one line of
printable characters (``multiline`` allows newlines and tabs) of at most ``max_len`` characters.
Types understood: float, int, bool, str, list[float], list[list[float]], nested dataclasses, and
``X | None`` with a default.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from typing import Any

from labrig.errors import ConfigError

_CHECKS = {
    "positive": (lambda v: v > 0, "must be > 0"),
    "nonneg": (lambda v: v >= 0, "must be >= 0"),
    "finite": (lambda v: True, ""),
    "fraction": (lambda v: 0.0 <= v <= 1.0, "must be within [0, 1]"),
    "negative": (lambda v: v < 0, "must be < 0"),
}


# A list or a string without its own max_len: far above any rig file's, far below a hang.
MAX_LEN = 256


def spec(default: Any = dataclasses.MISSING, *, check: str = "finite", choices: tuple = (),
         min_len: int = 0, max_len: int = MAX_LEN, lo: float | None = None, hi: float | None = None,
         item_len: int = MAX_LEN, why: str = "", multiline: bool = False, doc: str = "") -> Any:
    """A dataclass field with a validation rule (and a doc string shown in errors/docs).

    ``lo``/``hi`` bound a number (each entry of a list of numbers) inclusively; ``why`` is said
    after a bound's message. ``max_len`` bounds a list's entries or a string's characters;
    ``item_len`` the length of each entry of a list of lists or strings."""
    meta = {"check": check, "choices": choices, "min_len": min_len, "max_len": max_len, "lo": lo,
            "hi": hi, "item_len": item_len, "why": why, "multiline": multiline, "doc": doc}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


# YAML 1.1 reads 1:30 as 90 (base 60); the strict parser keeps it a string, and the schema says why.
_SEXAGESIMAL = re.compile(r"^[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?$")


def _number(value: Any, key: str, src: str, want_int: bool) -> float | int:
    # YAML gives bool for "true": a bool is never a valid number here.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        what = "must be an integer" if want_int else "must be a number"
        if isinstance(value, str) and _SEXAGESIMAL.match(value):
            what += " (base-60 times such as 1:30 are not read: write the plain number)"
        raise ConfigError(src, key, what, value)
    if want_int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(src, key, "must be an integer", value)
            value = int(value)
        return value
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(src, key, "must be finite", value)
    return value


def _bound_text(meta: dict) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    text = (f"must be within [{lo:g}, {hi:g}]" if lo is not None and hi is not None
            else f"must be >= {lo:g}" if lo is not None else f"must be <= {hi:g}")
    why = meta.get("why")
    return f"{text} ({why})" if why else text


def _check(value: Any, meta: dict, key: str, src: str) -> None:
    rule = meta.get("check", "finite")
    ok, text = _CHECKS[rule]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not ok(value):
            raise ConfigError(src, key, text, value)
        lo, hi = meta.get("lo"), meta.get("hi")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(src, key, _bound_text(meta), value)


def _text(value: str, meta: dict, key: str, src: str) -> None:
    """One line of printable text (or lines, for a ``multiline`` field), bounded in length."""
    max_len = meta.get("max_len", MAX_LEN)
    if len(value) > max_len:
        raise ConfigError(src, key, f"must be at most {max_len} characters long ({len(value)})",
                          show_value=False)
    allowed = "\n\t" if meta.get("multiline") else ""
    bad = next((c for c in value if not c.isprintable() and c not in allowed), None)
    if bad is not None:
        raise ConfigError(src, key,
                          f"must be printable text (it holds the control character {bad!r})", value)


def _convert(tp: Any, value: Any, key: str, src: str, meta: dict) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, key, src, meta)
    if _is_dataclass_type(tp):
        return build(tp, value, key, src)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(src, key, "must be true or false", value)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(src, key, "must be a string", value)
        _text(value, meta, key, src)
        choices = meta.get("choices") or ()
        if choices and value not in choices:
            raise ConfigError(src, key, f"must be one of {', '.join(choices)}", value)
        return value
    if tp in (int, float):
        out = _number(value, key, src, tp is int)
        _check(out, meta, key, src)
        return out
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(src, key, "must be a list", value)
        min_len, max_len = meta.get("min_len", 0), meta.get("max_len", MAX_LEN)
        if len(value) < min_len:
            raise ConfigError(src, key, f"must have at least {min_len} entries", value)
        if len(value) > max_len:
            raise ConfigError(src, key, f"must have at most {max_len} entries ({len(value)})",
                              value)
        (inner,) = typing.get_args(tp)[:1]
        # An entry's own length.
        item = {**meta, "min_len": 0, "max_len": meta.get("item_len", MAX_LEN)}
        return [_convert(inner, v, f"{key}[{i}]", src, item) for i, v in enumerate(value)]
    if tp is Any:
        return value  # validated by the owning dataclass's validate()
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(src, key, "must be a mapping", value)
        return value
    raise TypeError(f"schema: unsupported field type {tp!r} at {key}")  # a bug in the schema itself


def build(cls: type, data: Any, prefix: str, src: str) -> Any:
    """Validate mapping ``data`` against dataclass ``cls``; ``prefix`` is the dotted key so far."""
    where = prefix or "top level"
    if not isinstance(data, dict):
        raise ConfigError(src, where, "must be a mapping", data)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            dotted = f"{prefix}.{k}" if prefix else str(k)
            raise ConfigError(src, dotted, f"is not a known key (known: {', '.join(fields)})",
                              show_value=False)
    kwargs = {}
    for name, f in fields.items():
        dotted = f"{prefix}.{name}" if prefix else name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(src, dotted, "is missing", show_value=False)
            continue
        kwargs[name] = _convert(hints[name], data[name], dotted, src, dict(f.metadata))
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate(src, prefix)
    return obj


def to_dict(obj: Any) -> Any:
    """The plain-data form of a config dataclass (for JSON output and run metadata)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj
