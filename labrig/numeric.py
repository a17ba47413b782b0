"""Small numerical helpers shared by the model and the design.

Why not scipy.optimize.brentq: importing scipy.optimize would take a large share of the start-up
budget of `labrig design` (benchmarks/design.py, docs/benchmarks.md); the two scalar roots we need
(cantilever eigenvalues, the torque-shaping weight) are bracketed and smooth, so bisection is
enough.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


def bisect(f: Callable[[float], float], lo: float, hi: float, *, xtol: float = 1e-14,
           maxiter: int = 200) -> float:
    """A root of f in [lo, hi], given f(lo)·f(hi) ≤ 0; stops when the bracket is below
    xtol·(1+|x|)."""
    flo, fhi = f(lo), f(hi)
    if flo == 0.0:
        return lo
    if fhi == 0.0:
        return hi
    if flo * fhi > 0:
        raise ValueError(f"bisect: f({lo}) and f({hi}) have the same sign")
    for _ in range(maxiter):
        mid = 0.5 * (lo + hi)
        if hi - lo <= xtol * (1.0 + abs(mid)):
            return mid
        fm = f(mid)
        if fm == 0.0:
            return mid
        if (fm < 0) == (flo < 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def numpy_openblas() -> Path | None:
    """numpy's vendored OpenBLAS (``numpy.libs`` beside the package), if it is there: what the
    optional compiled kernels bind, so that their products are numpy's own (``labrig.sim.kernels``
    for the sim's step, ``labrig.control.law`` for the law's tick)."""
    import numpy as np

    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    try:
        found = sorted(libs.glob("libscipy_openblas64_*.so*"))
    except OSError:
        return None
    return found[0] if found else None
