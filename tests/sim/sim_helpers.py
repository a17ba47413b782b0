"""Helpers of the simulated-rig tests: clean sim sections, a run loop, peaks of an oscillation.

A module of its own, with a name no other test folder uses: imported as ``conftest``, they
resolved to whichever folder's conftest came first when tests/sim and tests/drivers were
collected in one pytest run."""

from __future__ import annotations

import numpy as np

from labrig.rig import Rig, build_rig

# A clean simulated rig: no noise, offsets or nonlinearities (the schema defaults) and no
# quantization, so results can be compared with the linear model to rounding.
CLEAN = {"quantization": False}


def clean(**over) -> dict:
    """CLEAN with top-level keys replaced."""
    d = dict(CLEAN)
    d.update(over)
    return d


def drive(rig: Rig, volts, n: int, *, engineering: bool = True):
    """Write ``volts(k)`` (armature V) then read, n times; returns (samples, readings, truths)."""
    samples, readings, truths = [], [], []
    for k in range(n):
        rig.command(volts(k) if callable(volts) else volts)
        s = rig.read()
        samples.append(s)
        readings.append(rig.read_engineering(s) if engineering else None)
        truths.append(rig.sim.truth())
    return samples, readings, truths


def peaks(y: np.ndarray) -> np.ndarray:
    """Positive local maxima of a sampled oscillation, refined by a parabola through 3 points."""
    out = []
    for i in range(1, len(y) - 1):
        if y[i] > 0 and y[i] > y[i - 1] and y[i] >= y[i + 1]:
            y0, y1, y2 = y[i - 1], y[i], y[i + 1]
            d = (y0 - y2) / (2.0 * (y0 - 2.0 * y1 + y2))
            out.append(y1 - 0.25 * (y0 - y2) * d)
    return np.array(out)


__all__ = ["CLEAN", "build_rig", "clean", "drive", "peaks"]
