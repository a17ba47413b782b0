"""A growable column of floats, preallocated: the loop's per-tick series (angle, strains, timing).

While armed the loop keeps the garbage collector off. A Python list of floats grows the heap by a
float object per value, and each fresh heap page costs a page fault inside some tick, which then
takes several times its usual CPU (docs/benchmarks.md). A column written into an array of doubles
touched up front allocates nothing per tick. The doubles live in an ``array.array``: storing a
Python float there costs a fraction of a numpy element store (no index parsing, no scalar
conversion machinery); ``values`` and ``np.asarray(column)`` are numpy views of the same memory.
"""

from __future__ import annotations

import array
import math
import struct
from typing import Any

import numpy as np


def _filled(capacity: int) -> tuple[array.array, np.ndarray]:
    a = array.array("d", [math.nan]) * capacity            # every element written: pages touched
    return a, np.frombuffer(a, dtype=np.float64)


class Column:
    """``append`` values; ``np.asarray(column)`` (or ``values``) is the filled part, a view."""

    __slots__ = ("_a", "_v", "_n")

    def __init__(self, capacity: int = 1024) -> None:
        self._a, self._v = _filled(max(1, int(capacity)))
        self._n = 0

    def append(self, x: float) -> None:
        n = self._n
        try:
            self._a[n] = x           # n ≥ 0: past the end is an IndexError, never a wrap-around
        except IndexError:                                 # past the expected run: double
            self._grow(2 * n)
            self._v[n] = x
        except TypeError:            # what array.array refuses (a numeric string): numpy decides
            self._v[n] = x
        self._n = n + 1

    def _put(self, n: int, x: float) -> None:
        # append's rare paths (a full column, a value array.array refuses), for append_each
        self._n = n
        self.append(x)

    def _grow(self, capacity: int) -> None:
        # A new array, never a resize: numpy views handed out keep the old one alive.
        a, v = _filled(capacity)
        v[:self._n] = self._v[:self._n]
        self._a, self._v = a, v

    def reserve(self, capacity: int) -> None:
        """Make room for ``capacity`` values in all (before arming: no growth inside a tick)."""
        if capacity > len(self._a):
            self._grow(int(capacity))

    @property
    def values(self) -> np.ndarray:
        return self._v[:self._n]

    def __len__(self) -> int:
        return self._n

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        v = self._v[:self._n]
        if dtype is not None and np.dtype(dtype) != v.dtype:
            return v.astype(dtype)
        return v.copy() if copy else v


def append_each(pairs: tuple[tuple[str, Column], ...], row: dict) -> None:
    """``column.append(row[key])`` for each (key, column) of ``pairs``, in one call: the loop's
    per-tick series take a row's values at once, without a Python call per column."""
    for key, col in pairs:
        n = col._n
        x = row[key]
        try:
            col._a[n] = x
        except (IndexError, TypeError):
            col._put(n, x)
            continue
        col._n = n + 1


class Table:
    """Float columns of one length, filled a row at a time: ``put`` stores a row's values and
    moves the one shared length once. The rows are stored one after the other (row-major), so a
    row is one ``struct.pack_into`` of its doubles (the conversion a column's store makes:
    PyFloat_AsDouble), not a store per column. ``table[name]`` is a :class:`TableColumn`, read
    as a :class:`Column` is (``values``: a view, strided; ``len``; ``np.asarray``: a contiguous
    copy of the filled part, the same doubles)."""

    def __init__(self, names: tuple[str, ...] | list[str], capacity: int = 1024) -> None:
        self.names = tuple(names)
        self._n = 0
        self._row = struct.Struct(f"={len(self.names)}d")
        self._width = len(self.names)
        self._alloc(max(1, int(capacity)))
        self.columns = {name: TableColumn(self, k) for k, name in enumerate(self.names)}

    def _alloc(self, capacity: int) -> None:
        # every element written up front (NaN): the pages are touched before the run
        self._buf = array.array("d", [math.nan]) * (capacity * max(1, self._width))
        self._mat = np.frombuffer(self._buf, dtype=np.float64).reshape(capacity, -1)
        self._views = [self._mat[:, k] for k in range(self._width)]
        self._cap = capacity

    def __getitem__(self, name: str) -> TableColumn:
        return self.columns[name]

    def __len__(self) -> int:
        return self._n

    def put(self, values: tuple[Any, ...] | list[Any]) -> None:
        """One row: a value per column, in ``names``' order."""
        n = self._n
        if n < self._cap and len(values) == self._width:
            try:
                self._row.pack_into(self._buf, 8 * self._width * n, *values)
                self._n = n + 1
                return
            except struct.error:    # what a double's conversion refuses (a numeric string)
                pass
        self._put_slow(n, values)

    def _put_slow(self, n: int, values: tuple[Any, ...] | list[Any]) -> None:
        # put's rare paths: a full table (double it), a value array.array refuses (numpy
        # decides, as for a Column), a row of another length (refused).
        if len(values) != len(self.names):
            raise self._wrong_width(len(values))
        if n >= self._cap:
            self.reserve(2 * n)
        row = np.array(values, dtype=np.float64)      # numpy's conversions (and errors)
        for v, x in zip(self._views, row.tolist()):
            v[n] = x
        self._n = n + 1

    def put_many(self, values: tuple[float, ...], count: int) -> None:
        """``count`` rows, each ``values`` (floats, a value per column): the rows ``count`` calls
        of :meth:`put` would store, in one store (the virtual-time loop's timing rows, all
        zeros, are filled after its ticks)."""
        if len(values) != self._width:
            raise self._wrong_width(len(values))
        if count <= 0:
            return
        n = self._n
        if n + count > self._cap:
            self.reserve(max(2 * self._cap, n + count))
        w = self._width
        self._buf[w * n:w * (n + count)] = array.array("d", values) * count
        self._n = n + count

    def _wrong_width(self, n: int) -> ValueError:
        return ValueError(f"Table: a row of {n} values for the {len(self.names)} columns "
                          f"{', '.join(self.names)}")

    def reserve(self, capacity: int) -> None:
        """Make room for ``capacity`` rows in all (before arming: no growth inside a tick). New
        arrays, never a resize: numpy views handed out keep the old ones alive."""
        if capacity > self._cap:
            old, n = self._mat, self._n
            self._alloc(int(capacity))
            self._mat[:n] = old[:n]


class TableColumn:
    """One column of a :class:`Table`: ``values`` is the filled part, a (strided) view;
    ``np.asarray(column)`` is the filled part contiguous (a copy: what the summary's numerics
    take, the same doubles as a Column's contiguous view)."""

    __slots__ = ("_table", "_k")

    def __init__(self, table: Table, k: int) -> None:
        self._table, self._k = table, k

    @property
    def values(self) -> np.ndarray:
        t = self._table
        return t._views[self._k][:t._n]

    def __len__(self) -> int:
        return self._table._n

    def reserve(self, capacity: int) -> None:
        self._table.reserve(capacity)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        v = self.values
        contiguous = v.flags.c_contiguous
        if copy is False and not contiguous:
            raise ValueError("a Table column is strided: it cannot be had without a copy")
        if dtype is not None and np.dtype(dtype) != v.dtype:
            return v.astype(dtype)
        return v.copy() if copy or not contiguous else v
