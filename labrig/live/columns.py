"""Arrow columns for ``send_columns`` built straight from numpy (ArrowColumns)."""

from __future__ import annotations

import numpy as np


class _Column:
    """rerun's component-column interface (what ``send_columns`` reads: a descriptor and an arrow
    list array, one list per row) over an array built here."""

    __slots__ = ("descriptor", "array")

    def __init__(self, descriptor, array) -> None:
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self):
        return self.array


class ArrowColumns:
    """Scalars and LineStrips2D columns built straight from numpy as arrow arrays of the exact
    types rerun's own ``Scalars.columns`` / ``LineStrips2D.columns(...).partition`` build (checked
    against them in tests/test_live.py). Why: those builders run rerun's generic archetype
    machinery (attrs, converters, validation) on every batch, for arrays whose shape is known
    here; building the arrays directly spares the streamer that work on every batch
    (benchmarks/live.py, docs/benchmarks.md)."""

    def __init__(self, rr) -> None:
        import pyarrow as pa

        self.pa = pa
        self.d_scalars = rr.Scalars.descriptor_scalars()
        self.d_strips = rr.LineStrips2D.descriptor_strips()
        self.t_scalars = pa.list_(pa.float64())
        # the strips' nested type, taken from rerun's own builder: list<strip: list<[f32; 2]>>
        (ref,) = list(rr.LineStrips2D.columns(strips=np.zeros((1, 2, 2))).partition([1]))
        self.t_strips = ref.as_arrow_array().type
        self.t_strip = self.t_strips.value_type
        self.t_point = self.t_strip.value_type

    def _steps(self, n: int, step: int):
        """int32 offsets 0, step, .., n·step (an arrow array)."""
        return self.pa.array(np.arange(0, (n + 1) * step, step, dtype=np.int32))

    def scalars(self, v: np.ndarray) -> list[_Column]:
        """(k, m) → k rows of m scalars (a (k,) array: one scalar per row)."""
        v = np.ascontiguousarray(v, dtype=np.float64)
        k, m = (v.shape[0], 1) if v.ndim == 1 else v.shape
        pa = self.pa
        arr = pa.ListArray.from_arrays(self._steps(k, m), pa.array(v.reshape(-1)),
                                       type=self.t_scalars)
        return [_Column(self.d_scalars, arr)]

    def strips(self, pts: np.ndarray) -> list[_Column]:
        """(k, p, 2) → k rows of one line strip of p points each."""
        pa = self.pa
        k, p, _ = pts.shape
        xy = pa.array(np.ascontiguousarray(pts, dtype=np.float32).reshape(-1))
        points = pa.FixedSizeListArray.from_arrays(xy, type=self.t_point)
        strip = pa.ListArray.from_arrays(self._steps(k, p), points, type=self.t_strip)
        arr = pa.ListArray.from_arrays(self._steps(k, 1), strip, type=self.t_strips)
        return [_Column(self.d_strips, arr)]
