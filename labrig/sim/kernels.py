"""Which path steps the simulated rig: the compiled plain period (``labrig.sim._step``) or the numpy
reference (issue 18).

The compiled step does the numpy code's operations in its order, its products through the BLAS
routines numpy's ``ndarray.dot`` calls — found in numpy's own OpenBLAS, already loaded by numpy —
so it gives the same bits (tests/sim/test_sim_kernels.py holds it to the numpy path sample for
sample; the golden digests of tests/test_virtual_speed.py hold for both). It is used when:

* the extension was built (``pip install`` builds it when a C compiler is there; it is optional,
  so without one the package installs and runs on numpy alone);
* numpy's BLAS is the OpenBLAS of numpy's wheels (``scipy_cblas_dgemv64_``), bound at first use;
* a product through the binding equals numpy's own, bit for bit (checked once a process);
* ``LABRIG_SIM_KERNEL`` is not ``numpy`` (which forces the reference path).

``status()`` says which path runs and why; ``python -m labrig.sim.kernels`` prints it. Importing
this module costs a glob of numpy's library folder and one small product (well under a
millisecond); nothing is compiled at run time.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from labrig.numeric import numpy_openblas

ENV = "LABRIG_SIM_KERNEL"      # "numpy": the reference path, whatever is built

# numpy ≥ 2's wheels: OpenBLAS as scipy-openblas64 (ILP64, these names), vendored in numpy.libs
_GEMV, _DOT = "scipy_cblas_dgemv64_", "scipy_cblas_ddot64_"

_state: tuple[object | None, str] | None = None
_cd_ok = False     # the compiled C_d update agrees with numpy's here (_cd_check)
_forced = 0        # reference(): the numpy path for the sims built meanwhile


def _self_check(step) -> str | None:
    """A product and a dot through the binding against numpy's own: None if bit for bit, else what
    differed. Deterministic values of the sizes the sim uses (35 × 35, 12 × 35, 4 × 35; 2 × 35 and
    6 × 35: the event path's switching forms, Stepper._forms)."""
    for m, n in ((35, 35), (12, 35), (4, 35), (8, 12), (2, 35), (6, 35)):
        a = np.sin(np.arange(m * n, dtype=float) * 0.7311 + m).reshape(m, n) * 1e3
        x = np.cos(np.arange(n, dtype=float) * 1.913 + n) * 1e-2
        y = np.empty(m)
        step.gemv(a, m, n, x, y)
        if y.tobytes() != a.dot(x).tobytes():
            return f"a {m}x{n} product through the binding differs from numpy's"
        if step.dot(a[0], x) != float(a[0].dot(x)):
            return f"a {n}-vector dot through the binding differs from numpy's"
    return None


def _cd_check(step) -> bool:
    """The compiled C_d update (``kc_cd``) against TruthModel._update_cd's numpy expression on
    amplitudes over 30 decades, zero and infinity included: True if bit for bit. (numpy's power
    loop is libm's pow on most CPUs, a SIMD one on some: there the numpy update runs.)"""
    amp = np.concatenate([[0.0, np.inf, 1e-300, 5e-13], np.geomspace(1e-15, 1e15, 997),
                          np.sin(np.arange(500) * 0.61) ** 2 * 0.3])
    for a, w, lo, hi in ((2.0, 0.3, 1.2, 6.0), (8.5, 0.05, 2.0, 4.0), (1.0, 1.7, 0.0, 1e9)):
        kc = np.maximum(np.array(amp) * (2.0 * np.pi / w), 1e-12)
        want = np.minimum(np.maximum(a * kc ** (-1.0 / 3.0), lo), hi)
        got = np.empty_like(amp)
        if step.kc_cd(amp, got, a, 2.0 * np.pi / w, lo, hi) is not True:
            return False
        if got.tobytes() != want.tobytes():
            return False
    return True


def _load() -> tuple[object | None, str]:
    if os.environ.get(ENV, "").strip().lower() == "numpy":
        return None, f"numpy (the reference path: {ENV}=numpy)"
    try:
        from labrig.sim import _step
    except ImportError as exc:
        here = os.path.dirname(os.path.abspath(__file__))
        hint = ""
        if not here.startswith(os.path.abspath(sys.prefix)):
            # A source tree (python -m from a clone after `pip install .`): its labrig shadows
            # the installed one, whose extension is in the environment.
            hint = (f"; this labrig is the source tree at {os.path.dirname(os.path.dirname(here))}"
                    ", not the installed one: run from another directory, or install with"
                    " pip install -e .")
        return None, f"numpy (the compiled step is not built: {exc}{hint})"
    lib = numpy_openblas()
    if lib is None:
        return None, "numpy (numpy's BLAS is not the OpenBLAS of its wheels: nothing to bind)"
    try:
        _step.bind(str(lib), _GEMV, _DOT)
    except OSError as exc:
        return None, f"numpy (numpy's BLAS could not be bound: {exc})"
    bad = _self_check(_step)
    if bad is not None:
        return None, f"numpy ({bad})"
    # The state vectors' data read from their arrays' head (cheaper than a buffer export), if
    # that agrees with the buffer protocol here; else every array goes through the protocol.
    _step.layout(np.ndarray, np.dtype(np.float64), [np.zeros(35), np.empty(4), np.arange(3.0),
                                                    np.zeros((2, 8))[1]])
    global _cd_ok
    _cd_ok = _cd_check(_step)
    return _step, f"compiled ({Path(_step.__file__).name}, BLAS {lib.name})"


def step_module():
    """``labrig.sim._step`` bound to numpy's BLAS, or None: the numpy reference path runs. A sim
    asks once, when it is built."""
    global _state
    if _state is None:
        _state = _load()
    return None if _forced else _state[0]


def cd_kernel():
    """The compiled C_d update (``_step.kc_cd``: TruthModel._update_cd, the same bits), or None:
    the numpy expression runs (the reference path, or a power loop here that is not libm's)."""
    step = step_module()
    return step.kc_cd if step is not None and _cd_ok else None


@contextlib.contextmanager
def reference() -> Iterator[None]:
    """The numpy reference path for every sim built inside (a benchmark's baseline, a test's
    reference run), in this process, whatever is built."""
    global _forced
    _forced += 1
    try:
        yield
    finally:
        _forced -= 1


def status() -> str:
    """Which path steps the sim in this process, and why (e.g. ``compiled (...)``, ``numpy
    (...)``)."""
    step_module()
    assert _state is not None
    return "numpy (the reference path: kernels.reference())" if _forced else _state[1]


if __name__ == "__main__":
    print(status())
