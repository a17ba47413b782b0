"""Validation helpers for the drivers' config dataclasses: one line naming what, where and the
value.

Kept private to ``drivers`` on purpose: the layer must not import ``labrig``
(docs/architecture.md), so it cannot share ``labrig.config.schema``. A rig file is validated
there first; these checks catch the programmatic constructions (tests, calibration, the sim)
with the same one-line style.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np


def _is_number(value: Any) -> bool:
    # bool is an int subclass, but True is never a meaningful gain or range. numbers.Real also
    # admits numpy scalars, which backends decoding frames with numpy naturally produce.
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def show(value: Any) -> str:
    """``repr`` for messages, with numpy scalars shown as plain numbers (``nan``, not
    ``np.float64(nan)``)."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value)


def finite(owner: str, field: str, value: Any) -> float:
    """``value`` as a float, or ValueError if it is not a finite real number."""
    # Fast path for the common case (a plain float): the numbers.Real ABC check below costs
    # more than the rest of a 1 kHz tick's validation together.
    if type(value) is float and math.isfinite(value):
        return value
    if not _is_number(value) or not math.isfinite(value):
        raise ValueError(f"{owner}: {field} must be a finite number, got {show(value)}")
    return float(value)


def positive(owner: str, field: str, value: Any) -> float:
    """``value`` as a float, or ValueError unless it is finite and > 0."""
    v = finite(owner, field, value)
    if v <= 0.0:
        raise ValueError(f"{owner}: {field} must be > 0, got {show(value)}")
    return v


def nonzero(owner: str, field: str, value: Any) -> float:
    """``value`` as a float, or ValueError unless it is finite and != 0 (its sign is a polarity)."""
    v = finite(owner, field, value)
    if v == 0.0:
        raise ValueError(f"{owner}: {field} must be non-zero, got {show(value)}")
    return v


def fraction(owner: str, field: str, value: Any) -> float:
    """``value`` as a float, or ValueError unless 0 < value <= 1."""
    v = finite(owner, field, value)
    if not 0.0 < v <= 1.0:
        raise ValueError(f"{owner}: {field} must be within (0, 1], got {show(value)}")
    return v


def integer(owner: str, field: str, value: Any, *, lo: int | None = None,
            hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi], or ValueError."""
    if type(value) is int and (lo is None or value >= lo) and (hi is None or value <= hi):
        return value  # fast path: a plain int in range (bool is a subclass, so not this type)
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{owner}: {field} must be an integer, got {show(value)}")
    value = int(value)
    if lo is not None and value < lo:
        raise ValueError(f"{owner}: {field} must be >= {lo}, got {show(value)}")
    if hi is not None and value > hi:
        raise ValueError(f"{owner}: {field} must be <= {hi}, got {show(value)}")
    return value


def name(owner: str, field: str, value: Any) -> str:
    """A non-empty, single-line label (it appears inside one-line error messages)."""
    if not isinstance(value, str) or not value.strip() or "\n" in value:
        raise ValueError(f"{owner}: {field} must be a non-empty one-line string, got {show(value)}")
    return value


def finite_array(owner: str, what: str, x: Any) -> tuple[np.ndarray, bool]:
    """``x`` as a float64 array and whether it was a scalar; ValueError on NaN/inf.

    The conversions refuse non-finite input: a NaN turned into a plausible count, angle or
    strain would be a silent wrong number.
    """
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        bad = float(arr.reshape(-1)[~np.isfinite(arr.reshape(-1))][0])
        raise ValueError(f"{owner}: {what} must be finite, got {bad!r}")
    return arr, arr.ndim == 0


def all_finite(arr: np.ndarray) -> bool:
    """True if every element of the 1-D float64 array ``arr`` is finite (the caller, on False,
    finds and names the bad element).

    For the short vectors of one sample a Python sum is several times cheaper than
    ``np.isfinite(arr).all()``, and exact as a test: NaN and ±inf propagate through a sum, so a
    finite sum means every element is finite. Only a sum that overflows although its elements
    are finite (|volts| ~ 1e308) falls through to the element-wise check.
    """
    if arr.shape[0] <= 64 and math.isfinite(sum(arr.tolist())):
        return True
    return bool(np.isfinite(arr).all())


def unwrap(arr: np.ndarray, scalar: bool) -> Any:
    """A float for scalar input, the array otherwise (so floats in give floats out)."""
    return float(arr) if scalar else arr
