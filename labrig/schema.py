"""A small validator that turns parsed YAML into frozen dataclasses, one clear error per problem.

Why not a schema library: the errors must name file, dotted key and value in one line
(``steel-beam.yaml: motor.R_a must be > 0, got -3.7``), and the checks are physical
(positive, finite, within the beam), which is a few lines here.

A field declares its check in ``metadata``: ``{"check": "positive" | "nonneg" | "finite" |
"fraction", "choices": (...), "min_len": N}``. Types understood: float, int, bool, str,
list[float], list[list[float]], nested dataclasses, and ``X | None`` with a default.
"""

from __future__ import annotations

import dataclasses
import math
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


def spec(default: Any = dataclasses.MISSING, *, check: str = "finite", choices: tuple = (),
         min_len: int = 0, doc: str = "") -> Any:
    """A dataclass field with a validation rule (and a doc string shown in errors/docs)."""
    meta = {"check": check, "choices": choices, "min_len": min_len, "doc": doc}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _number(value: Any, key: str, src: str, want_int: bool) -> float | int:
    # YAML gives bool for "yes"/"true": a bool is never a valid number here.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(src, key, "must be an integer" if want_int else "must be a number", value)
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


def _check(value: Any, meta: dict, key: str, src: str) -> None:
    rule = meta.get("check", "finite")
    ok, text = _CHECKS[rule]
    if isinstance(value, (int, float)) and not isinstance(value, bool) and not ok(value):
        raise ConfigError(src, key, text, value)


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
        min_len = meta.get("min_len", 0)
        if len(value) < min_len:
            raise ConfigError(src, key, f"must have at least {min_len} entries", value)
        (inner,) = typing.get_args(tp)[:1]
        return [_convert(inner, v, f"{key}[{i}]", src, meta) for i, v in enumerate(value)]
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
