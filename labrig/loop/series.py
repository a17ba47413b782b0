"""A growable column of floats, preallocated: the loop's per-tick series (angle, strains, timing).

While armed the loop keeps the garbage collector off. A Python list of floats grows the heap by a
float object per value, and each fresh heap page costs a page fault inside some tick, which then
takes several times its usual CPU (docs/benchmarks.md). A column written into a numpy array
touched up front allocates nothing per tick.
"""

from __future__ import annotations

import numpy as np


class Column:
    """``append`` values; ``np.asarray(column)`` (or ``values``) is the filled part, a view."""

    __slots__ = ("_a", "_n")

    def __init__(self, capacity: int = 1024) -> None:
        self._a = np.full(max(1, int(capacity)), np.nan)   # np.full writes every page now
        self._n = 0

    def append(self, x: float) -> None:
        n = self._n
        if n == self._a.size:                              # past the expected run: double
            a = np.full(2 * n, np.nan)
            a[:n] = self._a
            self._a = a
        self._a[n] = x
        self._n = n + 1

    def reserve(self, capacity: int) -> None:
        """Make room for ``capacity`` values in all (before arming: no growth inside a tick)."""
        if capacity > self._a.size:
            a = np.full(int(capacity), np.nan)
            a[:self._n] = self._a[:self._n]
            self._a = a

    @property
    def values(self) -> np.ndarray:
        return self._a[:self._n]

    def __len__(self) -> int:
        return self._n

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        v = self._a[:self._n]
        if dtype is not None and np.dtype(dtype) != v.dtype:
            return v.astype(dtype)
        return v.copy() if copy else v
