"""Strict JSON for everything labrig writes: what the commands print with ``--json``, a
recording's meta.json and events.jsonl.

NaN and ±Infinity are not JSON (RFC 8259): Python's ``json`` writes them as bare ``NaN`` /
``Infinity`` tokens that jq, JavaScript and most other parsers refuse. A number that is not
finite — a metric of a run that never armed, a settling time never reached — is written as
``null``, and ``allow_nan=False`` guards that nothing else slips through.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

__all__ = ["dumps", "numpy_default", "strict"]


def strict(obj: Any, default: Callable[[Any], Any] | None = None) -> Any:
    """``obj`` with every float that is not finite replaced by None (through dicts, lists and
    tuples). Objects JSON cannot hold go through ``default`` first (as ``json.dumps``'s
    ``default``: it returns something JSON can hold, or raises TypeError)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int)):
        return obj
    if isinstance(obj, dict):
        return {k: strict(v, default) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v, default) for v in obj]
    if default is None:
        raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")
    return strict(default(obj), default)


def numpy_default(obj: Any) -> Any:
    """numpy scalars and arrays as Python numbers and lists (duck-typed: no numpy import)."""
    if hasattr(obj, "dtype") and hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def dumps(obj: Any, *, default: Callable[[Any], Any] | None = numpy_default, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict` ``(obj)``: strict JSON, non-finite numbers as null."""
    return json.dumps(strict(obj, default), allow_nan=False, **kwargs)
